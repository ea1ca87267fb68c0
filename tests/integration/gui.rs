//! The operator's window driven as the operator drives it, by label and role (egui_kittest), over
//! a real simulated yard in real time on a thread of its own (its links on loopback TCP): the
//! emergency stop button and its shortcut reach every bridge and their acknowledgements appear;
//! an order is previewed, dispatched and shown under way; a conflicting order shows the
//! interlocking's reason and cannot be dispatched.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;
use firmware_bridge::protocol::AtoState;
use yardmaster::gui::app::{ESTOP_LABEL, RELEASE_LABEL};
use yardmaster::gui::views::health;
use yardmaster::gui::views::orders::{OrderForm, cancel_label};
use yardmaster::gui::{GuiCommand, GuiSource, OrderPreview, YardmasterApp, gui_link};
use yardmaster::plan::builtin_layout;
use yardmaster::runtime::recording::{ReplayOptions, replay_file};
use yardmaster::runtime::snapshot::{CalibrationAge, LinkState};
use yardmaster::runtime::{SimRunOptions, run_simulated};
use yardmaster::sim::{BUILTIN_WORLDS, Scenario, World};
use yardmaster::time::{Clock, MonotonicClock};

/// Two locomotives on the tiny switch that drive nothing until they are ordered: loco 1 on the
/// stem, loco 2 standing on the branch.
const TWO_STANDING: &str = r#"
[scenario]
name = "two-standing"
description = "loco 1 on the stem, loco 2 on the branch, no moves: the operator orders"
layout = "tiny-switch"
world = "test-field"

[[loco]]
id = 1
name = "loco-1"
start = "stem-stop"
length_mm = 420.0
max_speed_mm_per_s = 350.0
max_accel_mm_per_s2 = 120.0
service_decel_mm_per_s2 = 180.0
marker_height_mm = 150.0

[[loco]]
id = 2
name = "loco-2"
start = "branch-stop"
length_mm = 420.0
max_speed_mm_per_s = 350.0
max_accel_mm_per_s2 = 120.0
service_decel_mm_per_s2 = 180.0
marker_height_mm = 150.0
"#;

/// How long the tests wait for the yard to answer (it answers within a few link periods).
const PATIENCE: Duration = Duration::from_secs(20);

/// The simulated yard behind a window: the run's thread, and the flag that ends it.
struct Yard {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Drop for Yard {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// The window over the two-standing yard in real time.
fn window() -> (YardmasterApp, Yard) {
    let scenario = Scenario::parse("two-standing", TWO_STANDING).unwrap_or_else(|e| panic!("{e}"));
    let graph = match builtin_layout(&scenario.layout) {
        Some(Ok(graph)) => Arc::new(graph),
        _ => panic!("no built-in plan {}", scenario.layout),
    };
    let resolved = scenario.resolve(&graph).unwrap_or_else(|e| panic!("{e}"));
    let (_, world_text) = BUILTIN_WORLDS
        .iter()
        .find(|(n, _)| *n == scenario.world)
        .unwrap_or_else(|| panic!("no world {}", scenario.world));
    let world = World::parse(&scenario.world, world_text).unwrap_or_else(|e| panic!("{e}"));
    let stop = Arc::new(AtomicBool::new(false));
    let options = SimRunOptions {
        seed: 1,
        duration_s: Some(300.0),
        realtime: true,
        scale: 32.0,
        scenario_name: scenario.name.clone(),
        marvelmind: true,
        camera: None,
        link_cut: None,
        fusion: yardmaster::fusion::FusionConfig::default(),
        record: None,
        stop: Some(Arc::clone(&stop)),
        operated: true,
        recordings: None,
    };
    let (gui, mut runtime) = gui_link();
    let run_graph = Arc::clone(&graph);
    let thread = std::thread::Builder::new()
        .name("simulated yard".to_owned())
        .spawn(move || {
            run_simulated(run_graph, &resolved, &world, &options, &mut runtime)
                .unwrap_or_else(|e| panic!("{e}"));
        })
        .unwrap_or_else(|e| panic!("{e}"));
    let app = YardmasterApp::new(
        GuiSource::Simulated {
            scenario: "two-standing".to_owned(),
        },
        graph,
        gui,
    );
    (
        app,
        Yard {
            stop,
            thread: Some(thread),
        },
    )
}

fn harness<'a>(app: YardmasterApp) -> Harness<'a, YardmasterApp> {
    Harness::builder()
        .with_size(egui::Vec2::new(1440.0, 900.0))
        .build_ui_state(|ui, app: &mut YardmasterApp| app.frame(ui), app)
}

/// Steps the window (the yard runs meanwhile) until `done` holds, or fails after [`PATIENCE`]
/// saying `what` it waited for.
fn wait_for(
    harness: &mut Harness<'_, YardmasterApp>,
    what: &str,
    done: impl Fn(&Harness<'_, YardmasterApp>) -> bool,
) {
    let clock = MonotonicClock::start();
    while !done(harness) {
        assert!(
            clock.now().as_secs_f64() < PATIENCE.as_secs_f64(),
            "waited {PATIENCE:?} for {what}"
        );
        std::thread::sleep(Duration::from_millis(20));
        harness.step();
    }
}

/// Fills the order form with `form`, presses Preview and waits for the backend's plan.
fn preview(harness: &mut Harness<'_, YardmasterApp>, form: OrderForm) -> OrderPreview {
    harness.state_mut().ui.form = form;
    harness.state_mut().state.preview = None;
    harness.step();
    harness.get_by_label("Preview").click();
    harness.step();
    wait_for(harness, "the preview", |h| {
        h.state().state.preview.is_some()
    });
    harness.step();
    match &harness.state().state.preview {
        Some(Ok(preview)) => preview.clone(),
        other => panic!("no preview: {other:?}"),
    }
}

/// Presses `button` and steps the window until the orders panel's answer says `expected`; fails
/// after [`PATIENCE`] showing the answer it has.
fn press_for_answer(harness: &mut Harness<'_, YardmasterApp>, button: &str, expected: &str) {
    harness.get_by_label(button).click();
    harness.step();
    let clock = MonotonicClock::start();
    loop {
        let answer = harness
            .state()
            .state
            .order_answer
            .clone()
            .unwrap_or_default();
        if answer.contains(expected) {
            return;
        }
        assert!(
            clock.now().as_secs_f64() < PATIENCE.as_secs_f64(),
            "waited {PATIENCE:?} for an answer saying {expected:?}: the answer is {answer:?}"
        );
        std::thread::sleep(Duration::from_millis(20));
        harness.step();
    }
}

/// Presses `button` and steps the window until the recording's answer in Health says `expected`;
/// fails after [`PATIENCE`] showing the answer it has.
fn press_until(harness: &mut Harness<'_, YardmasterApp>, button: &str, expected: &str) {
    harness.get_by_label(button).click();
    harness.step();
    wait_for(harness, expected, |h| {
        h.state()
            .state
            .recording_answer
            .as_deref()
            .is_some_and(|a| a.contains(expected))
    });
}

/// Waits until every locomotive's link is up and its bridge has reported.
fn wait_for_links(harness: &mut Harness<'_, YardmasterApp>) {
    wait_for(harness, "both links up", |h| {
        h.state().state.detail.as_ref().is_some_and(|d| {
            d.locos.len() == 2
                && d.locos
                    .iter()
                    .all(|l| l.link == LinkState::Up && l.ato.is_some())
        })
    });
}

#[test]
fn the_emergency_stop_button_stops_every_locomotive_and_shows_each_acknowledgement() {
    let (app, _yard) = window();
    let mut harness = harness(app);
    wait_for_links(&mut harness);
    harness.get_by_label(ESTOP_LABEL).click();
    harness.step();
    assert_eq!(harness.state().sent, vec![GuiCommand::EmergencyStop]);
    wait_for(&mut harness, "both acknowledgements", |h| {
        h.query_all_by_label_contains("stop acknowledged").count() == 2
    });
    for loco in ["loco 1 loco-1", "loco 2 loco-2"] {
        assert!(
            harness
                .query_by_label_contains(&format!("{loco}: stop acknowledged"))
                .is_some(),
            "{loco}"
        );
    }
    assert!(harness.query_by_label("STOPPED").is_some());
    // The bridges stand in their emergency stop until released.
    wait_for(&mut harness, "the bridges' emergency stop", |h| {
        h.state().state.detail.as_ref().is_some_and(|d| {
            d.locos.iter().all(|l| {
                l.ato
                    .is_some_and(|a| a.to_string().contains("emergency stop"))
            })
        })
    });
    harness.get_by_label(RELEASE_LABEL).click();
    harness.step();
    wait_for(&mut harness, "the release", |h| {
        !h.state().state.estop.active
    });
    assert!(harness.query_by_label("STOPPED").is_none());
}

#[test]
fn the_escape_key_is_the_emergency_stop() {
    let (app, _yard) = window();
    let mut harness = harness(app);
    wait_for_links(&mut harness);
    harness.key_press(egui::Key::Escape);
    harness.step();
    assert_eq!(harness.state().sent, vec![GuiCommand::EmergencyStop]);
    wait_for(&mut harness, "both acknowledgements", |h| {
        h.query_all_by_label_contains("stop acknowledged").count() == 2
    });
}

#[test]
fn an_order_is_previewed_then_dispatched_and_shown_under_way() {
    let (app, _yard) = window();
    let mut harness = harness(app);
    wait_for_links(&mut harness);
    let preview = preview(
        &mut harness,
        OrderForm {
            loco: 1,
            to: "straight-stop".to_owned(),
            ..OrderForm::default()
        },
    );
    assert_eq!(preview.conflict, None);
    let mv = &preview.moves[0];
    assert_eq!(mv.switches.len(), 1, "{mv:?}");
    assert!(
        harness
            .query_by_label_contains("move 1 to straight-stop")
            .is_some()
    );
    assert!(harness.query_by_label_contains("speeds: ").is_some());
    press_for_answer(&mut harness, "Dispatch", "under way");
    // The order appears under way: its destination in the locomotive's row, and it drives.
    wait_for(&mut harness, "loco 1 under way", |h| {
        h.state().state.detail.as_ref().is_some_and(|d| {
            d.locos.iter().any(|l| {
                l.loco.0 == 1
                    && l.destination.as_deref() == Some("straight-stop")
                    && l.speed_mm_per_s.is_some_and(|v| v > 10.0)
            })
        })
    });
    harness.step();
    assert!(harness.query_by_label("straight-stop").is_some());
}

#[test]
fn an_order_under_way_is_cancelled_and_the_next_is_planned_from_where_it_stopped() {
    let (app, _yard) = window();
    let mut harness = harness(app);
    wait_for_links(&mut harness);
    let form = OrderForm {
        loco: 1,
        to: "straight-stop".to_owned(),
        ..OrderForm::default()
    };
    let first = preview(&mut harness, form.clone());
    harness.get_by_label("Dispatch").click();
    harness.step();
    wait_for(&mut harness, "loco 1 at speed", |h| {
        h.state().state.detail.as_ref().is_some_and(|d| {
            d.locos
                .iter()
                .any(|l| l.loco.0 == 1 && l.speed_mm_per_s.is_some_and(|v| v > 100.0))
        })
    });
    harness.step();
    let order = harness
        .state()
        .state
        .detail
        .as_ref()
        .and_then(|d| d.locos.iter().find(|l| l.loco.0 == 1))
        .and_then(|l| l.order)
        .unwrap_or_else(|| panic!("loco 1 has no order under way"));
    press_for_answer(&mut harness, &cancel_label(order), "order cancelled");
    assert!(
        harness
            .state()
            .sent
            .contains(&GuiCommand::Cancel(yardmaster::measure::LocoId(1)))
    );
    // It brakes to a stand short of its destination, and the order is over.
    wait_for(&mut harness, "loco 1 standing with no order", |h| {
        h.state().state.detail.as_ref().is_some_and(|d| {
            d.locos.iter().any(|l| {
                l.loco.0 == 1
                    && l.order.is_none()
                    && l.ato == Some(AtoState::Idle)
                    && l.speed_mm_per_s.is_some_and(|v| v.abs() < 2.0)
            })
        })
    });
    harness.step();
    assert!(harness.query_by_label(&cancel_label(order)).is_none());
    // The next order starts where it stands: a shorter way to the same stop, and it is taken.
    let second = preview(&mut harness, form);
    let (before, after) = (first.moves[0].length_mm, second.moves[0].length_mm);
    assert!(after < before - 100.0, "{before:.0} mm then {after:.0} mm");
    assert_eq!(second.conflict, None);
    press_for_answer(&mut harness, "Dispatch", "under way");
}

#[test]
fn a_conflicting_order_shows_the_interlockings_reason_and_is_not_dispatched() {
    let (app, _yard) = window();
    let mut harness = harness(app);
    wait_for_links(&mut harness);
    // Loco 2 stands on the branch: loco 1 cannot be routed onto it.
    let preview = preview(
        &mut harness,
        OrderForm {
            loco: 1,
            to: "branch-stop".to_owned(),
            ..OrderForm::default()
        },
    );
    let conflict = preview.conflict.unwrap_or_else(|| panic!("no conflict"));
    assert!(conflict.contains("loco 2"), "{conflict}");
    assert!(
        harness
            .query_by_label_contains(&format!("Conflict: {conflict}"))
            .is_some()
    );
    harness.get_by_label("Dispatch").click();
    harness.step();
    assert!(
        !harness
            .state()
            .sent
            .iter()
            .any(|c| matches!(c, GuiCommand::Dispatch(_))),
        "a conflicting order was dispatched: {:?}",
        harness.state().sent
    );
}

/// The lab's emergency stop: two bridges on loopback, no controller at all; the window's button
/// reaches both on sessions of their own and shows each acknowledgement, with the time from the
/// click to it (the budget's figure: `cargo test --test integration gui::in_the_lab -- --nocapture`).
#[test]
fn in_the_lab_the_emergency_stop_reaches_every_bridge_without_the_controller() {
    use firmware_bridge::protocol::StopCause;
    use firmware_bridge::secure::Psk;
    use std::sync::mpsc::sync_channel;
    use yardmaster::runtime::lab_gui::route_lab_commands;

    use crate::common::bridge::{LoopbackBridge, lab_dir, wait_until, write_key};

    let psk = Psk::from_hex(&"7e".repeat(32)).unwrap_or_else(|e| panic!("{e}"));
    let bridges = [
        LoopbackBridge::start(1, &psk, 5),
        LoopbackBridge::start(2, &psk, 6),
    ];
    let dir = lab_dir("gui-estop");
    write_key(&dir.join("keys/loco-1.key"), &psk);
    write_key(&dir.join("keys/loco-2.key"), &psk);
    let lab = include_str!("../../lab.example.toml")
        .replacen("10.0.0.11:7401", &bridges[0].address.to_string(), 1)
        .replacen("10.0.0.12:7401", &bridges[1].address.to_string(), 1);
    let lab_path = dir.join("lab.toml");
    std::fs::write(&lab_path, lab).unwrap_or_else(|e| panic!("{e}"));
    let (lab, _) = yardmaster::io::lab_files::read_lab(&lab_path).unwrap_or_else(|e| panic!("{e}"));
    let graph = match builtin_layout("test-field") {
        Some(Ok(graph)) => Arc::new(graph),
        _ => panic!("no test field"),
    };
    let (gui, runtime) = gui_link();
    // The controller's end of the router is never read: there is no controller.
    let (to_controller, _no_controller) = sync_channel(8);
    let stop = Arc::new(AtomicBool::new(false));
    let router_stop = Arc::clone(&stop);
    let locos = lab.locos.clone();
    let router = std::thread::Builder::new()
        .name("gui commands".to_owned())
        .spawn(move || route_lab_commands(&runtime, &to_controller, locos, &router_stop))
        .unwrap_or_else(|e| panic!("{e}"));
    let app = YardmasterApp::new(
        GuiSource::Lab {
            lab: lab_path.display().to_string(),
        },
        graph,
        gui,
    );
    let mut harness = harness(app);
    let clock = MonotonicClock::start();
    harness.get_by_label(ESTOP_LABEL).click();
    harness.step();
    wait_for(&mut harness, "both acknowledgements", |h| {
        h.state().state.estop.answers.len() == 2
    });
    // The window's frames are 20 ms apart here: the figure is within that of the truth.
    println!(
        "click to both acknowledgements shown: {:.0} ms",
        clock.now().as_secs_f64() * 1e3
    );
    harness.step();
    let answers = harness.state().state.estop.answers.clone();
    for (loco, (name, outcome, after_ms)) in &answers {
        assert_eq!(outcome, &Ok(()), "{loco:?} {name}");
        println!(
            "loco {} {name}: acknowledged {after_ms:.1} ms after the stop left the router",
            loco.0
        );
        assert!(
            harness
                .query_by_label_contains(&format!("loco {} {name}: stop acknowledged", loco.0))
                .is_some()
        );
    }
    for bridge in &bridges {
        let status = bridge.status.clone();
        assert!(wait_until(
            || status.borrow().state == AtoState::Stopping(StopCause::EmergencyStop)
        ));
    }
    stop.store(true, Ordering::Relaxed);
    router
        .join()
        .unwrap_or_else(|_| panic!("the router panicked"));
}

/// A scenario, lab.toml or recording that cannot be read: the window opens with the error in it
/// (the command said it on the terminal too), and the emergency stop is still there.
#[test]
fn a_file_that_cannot_be_read_is_shown_in_the_window() {
    let app = YardmasterApp::failed(
        GuiSource::Lab {
            lab: "missing/lab.toml".to_owned(),
        },
        "cannot read missing/lab.toml: No such file or directory (os error 2)".to_owned(),
    );
    let harness = harness(app);
    assert!(
        harness
            .query_by_label("yardmaster could not start")
            .is_some()
    );
    assert!(
        harness
            .query_by_label_contains("cannot read missing/lab.toml")
            .is_some()
    );
    assert!(harness.query_by_label(ESTOP_LABEL).is_some());
}

/// The window over the live controller (`gui --lab`): a bridge on loopback, the controller on a
/// thread of its own observed by the window; an order previewed on the lab's plan, dispatched
/// through the router to the controller, and the bridge gets it.
#[test]
fn the_live_controller_behind_the_window_previews_dispatches_and_cancels_an_order() {
    use firmware_bridge::secure::Psk;
    use std::sync::mpsc::sync_channel;
    use yardmaster::gui::channel::CHANNEL_BOUND;
    use yardmaster::io::lab_files::LabSource;
    use yardmaster::runtime::lab_gui::{ControllerObserver, route_lab_commands};
    use yardmaster::runtime::live::LiveController;

    use crate::common::bridge::{
        LoopbackBridge, free_port, lab_dir, lab_toml, wait_until, write_key,
    };

    let psk = Psk::from_hex(&"5a".repeat(32)).unwrap_or_else(|e| panic!("{e}"));
    let bridge = LoopbackBridge::start(1, &psk, 9);
    let dir = lab_dir("gui-live");
    write_key(&dir.join("keys/loco-1.key"), &psk);
    write_key(&dir.join("keys/loco-2.key"), &psk);
    // No Marvelmind modem: an outage the run goes on through; loco 2's bridge nowhere.
    let no_modem = dir.join("no-modem").display().to_string();
    let lab = lab_toml(free_port(), bridge.address, &dir, &no_modem);
    let lab_path = dir.join("lab.toml");
    std::fs::write(&lab_path, lab).unwrap_or_else(|e| panic!("{e}"));
    let source = LabSource::load(&lab_path).unwrap_or_else(|e| panic!("{e}"));
    let mut controller = LiveController::start(
        &source.lab,
        Arc::clone(&source.graph),
        yardmaster::fusion::FusionConfig::default(),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    controller.lab_files(source.clone());
    let (gui, runtime) = gui_link();
    let (to_controller, controller_commands) = sync_channel(CHANNEL_BOUND);
    let mut observer = ControllerObserver {
        snapshots: runtime.snapshots.clone(),
        commands: controller_commands,
        replies: runtime.replier(),
    };
    let stop = Arc::new(AtomicBool::new(false));
    let (controller_stop, router_stop) = (Arc::clone(&stop), Arc::clone(&stop));
    let controller_thread = std::thread::Builder::new()
        .name("live controller".to_owned())
        .spawn(move || {
            controller.run_observed(None, &controller_stop, &mut |_| {}, &mut observer);
        })
        .unwrap_or_else(|e| panic!("{e}"));
    let locos = source.lab.locos.clone();
    let router = std::thread::Builder::new()
        .name("gui commands".to_owned())
        .spawn(move || route_lab_commands(&runtime, &to_controller, locos, &router_stop))
        .unwrap_or_else(|e| panic!("{e}"));
    let app = YardmasterApp::new(
        GuiSource::Lab {
            lab: lab_path.display().to_string(),
        },
        Arc::clone(&source.graph),
        gui,
    );
    let mut harness = harness(app);
    wait_for(&mut harness, "loco 1's link up", |h| {
        h.state().state.detail.as_ref().is_some_and(|d| {
            d.locos
                .iter()
                .any(|l| l.loco.0 == 1 && l.link == LinkState::Up && l.ato.is_some())
        })
    });
    // Health's round trip: each message sent to the bridge's answer naming it.
    wait_for(&mut harness, "loco 1's round trip", |h| {
        h.state().state.detail.as_ref().is_some_and(|d| {
            d.locos
                .iter()
                .any(|l| l.loco.0 == 1 && l.round_trip.is_some())
        })
    });
    let detail = harness.state().state.detail.clone().unwrap_or_default();
    // The set-up's calibration files and their ages: the Marvelmind registration, and the
    // calibration folder's *.toml (here the lab's own folder, so lab.toml is one).
    let names: Vec<&str> = detail.calibration.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(names, ["marvelmind.toml", "calibration/lab.toml"]);
    assert!(
        detail
            .calibration
            .iter()
            .all(|f| matches!(f.age, CalibrationAge::Since(_)))
    );
    for l in &detail.locos {
        let round_trip = l.round_trip.map(|d| d.as_ms_f64());
        println!("loco {}: link round trip {round_trip:?} ms", l.loco.0);
        match l.loco.0 {
            1 => assert!(round_trip.is_some_and(|ms| (0.0..1000.0).contains(&ms))),
            // Its bridge is nowhere: nothing sent was answered.
            _ => assert_eq!(round_trip, None),
        }
    }
    let preview = preview(
        &mut harness,
        OrderForm {
            loco: 1,
            from: "arrival-2-stop".to_owned(),
            to: "dead-end-stop".to_owned(),
            ..OrderForm::default()
        },
    );
    assert_eq!(preview.conflict, None);
    assert!(!preview.moves.is_empty());
    press_for_answer(&mut harness, "Dispatch", "order 1 under way");
    let status = bridge.status.clone();
    assert!(wait_until(|| status.borrow().order == Some(1)));
    // Cancelled from the window, the bridge ends the order (it stands: at once).
    wait_for(&mut harness, "order 1 under way in the window", |h| {
        h.state()
            .state
            .detail
            .as_ref()
            .is_some_and(|d| d.locos.iter().any(|l| l.order == Some(1)))
    });
    harness.step();
    // Recorded from the window while the order runs: loco 1 placed where fusion has it.
    let file = dir.join("recordings/live-001.mcap").display().to_string();
    press_until(
        &mut harness,
        health::RECORD_LABEL,
        &format!("started recording {file}"),
    );
    press_for_answer(&mut harness, &cancel_label(1), "order cancelled");
    assert!(wait_until(|| status.borrow().order.is_none()));
    wait_for(&mut harness, "no order under way in the window", |h| {
        h.state()
            .state
            .detail
            .as_ref()
            .is_some_and(|d| d.locos.iter().all(|l| l.order.is_none()))
    });
    wait_for(&mut harness, "the recording in Health", |h| {
        h.state()
            .state
            .detail
            .as_ref()
            .and_then(|d| d.recording.clone())
            == Some(file.clone())
    });
    press_until(
        &mut harness,
        health::STOP_RECORDING_LABEL,
        &format!("recorded {file}"),
    );
    let replay = replay_file(std::path::Path::new(&file), &ReplayOptions::default())
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(replay.damage.is_none(), "{:?}", replay.damage);
    assert!(replay.recorded_from.is_some());
    assert!(!replay.recorded_fused.is_empty());
    assert_eq!(replay.fused.len(), replay.recorded_fused.len());
    stop.store(true, Ordering::Relaxed);
    controller_thread
        .join()
        .unwrap_or_else(|_| panic!("the controller panicked"));
    router
        .join()
        .unwrap_or_else(|_| panic!("the router panicked"));
}
