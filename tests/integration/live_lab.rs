//! The live controller as the operator meets it: `yardmaster run --lab` links to a bridge running on
//! loopback, `yardmaster order --lab` hands it a request on the control port, the bridge receives
//! the order and is granted authority; a second order while the first runs is refused with the
//! reason. With the Marvelmind modem streaming on a pseudo-terminal, the run fuses its fixes,
//! sends the bridge position updates and records all of it to MCAP.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use firmware_bridge::protocol::{AtoState, ToLoco};
use firmware_bridge::secure::Psk;
use yardmaster::io::recording::{Recorded, Recording};
use yardmaster::measure::{LocoId, Measurement};
use yardmaster::runtime::recording::{Placement, ReplayOptions, replay_file, topic};
use yardmaster::ultrasonic::codec::decode_all;
use yardmaster::ultrasonic::registration::Registration;

use crate::common;
use common::bridge::{
    LinkTap, LoopbackBridge, free_port, lab_dir, lab_toml, wait_until, write_key,
};
use common::cameras::StreamedCameras;
use common::marvelmind::{StandingModem, Streaming, loco_1_standing_at, modem_pty};
use common::stderr;
use common::yardmaster;

/// The seed of the loopback bridge's node (and so of its first session's keys).
const BRIDGE_SEED: u64 = 9;
/// Where the order starts, and so where the streamed locomotive stands.
const ORIGIN: &str = "arrival-2-stop";

/// A running `yardmaster run --lab`, its stderr collected line by line as it comes.
struct Controller {
    child: std::process::Child,
    log: Arc<Mutex<String>>,
}

impl Controller {
    fn start(args: &[&str]) -> Self {
        let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_yardmaster"))
            .args(args)
            // Every event: orders taken and placements are information, not shown by default.
            .env("RUST_LOG", "info")
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let stderr = child.stderr.take().unwrap();
        let log = Arc::new(Mutex::new(String::new()));
        let collected = Arc::clone(&log);
        std::thread::Builder::new()
            .name("controller-log".to_owned())
            .spawn(move || {
                for line in BufReader::new(stderr).lines() {
                    let Ok(line) = line else { break };
                    let mut log = collected.lock().unwrap();
                    log.push_str(&line);
                    log.push('\n');
                }
            })
            .unwrap();
        Self { child, log }
    }

    fn log(&self) -> String {
        self.log.lock().unwrap().clone()
    }

    fn wait_for_log(&self, what: &str) {
        assert!(
            wait_until(|| self.log().contains(what)),
            "the controller never logged \"{what}\":\n{}",
            self.log()
        );
    }

    /// Ends the run with SIGTERM, as a service manager does; whether it exited cleanly.
    fn terminate(mut self) -> (bool, String) {
        let pid = self.child.id().to_string();
        let kill = std::process::Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .unwrap();
        assert!(kill.success());
        let status = self.child.wait().unwrap();
        // The log thread ends with the pipe.
        assert!(
            wait_until(|| self.log().contains("recorded") || !status.success()),
            "{status}:\n{}",
            self.log()
        );
        (status.success(), self.log())
    }
}

fn order_args(lab: &str) -> [&str; 9] {
    [
        "order",
        "--lab",
        lab,
        "--loco",
        "1",
        "--from",
        ORIGIN,
        "--to",
        "dead-end-stop",
    ]
}

#[test]
fn run_lab_takes_an_order_from_the_control_port_and_dispatches_it_to_the_bridge() {
    let psk = Psk::from_hex(&"3c".repeat(32)).unwrap();
    let bridge = LoopbackBridge::start(1, &psk, BRIDGE_SEED);
    let status = bridge.status.clone();

    let dir = lab_dir("live");
    write_key(&dir.join("keys/loco-1.key"), &psk);
    write_key(&dir.join("keys/loco-2.key"), &psk);
    let control = free_port();
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    // No modem on this port: the run reports the outage and goes on.
    let lab = lab_toml(
        control,
        bridge.address,
        &repo.join("calibration"),
        "/dev/serial/by-id/no-such-modem",
    );
    let lab_path = dir.join("lab.toml");
    std::fs::write(&lab_path, lab).unwrap();
    let lab_arg = lab_path.to_str().unwrap();

    let controller = std::process::Command::new(env!("CARGO_BIN_EXE_yardmaster"))
        .args(["run", "--lab", lab_arg, "--duration-s", "30"])
        .env("RUST_LOG", "info")
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    assert!(
        wait_until(|| std::net::TcpStream::connect(control).is_ok()),
        "the controller never opened its control port"
    );
    let order = order_args(lab_arg);
    let sent = yardmaster(&order);
    let stderr = String::from_utf8_lossy(&sent.stderr);
    assert!(sent.status.success(), "{stderr}");
    assert!(
        stderr.contains("sent: the controller took it as order 1 (1 moves)"),
        "{stderr}"
    );
    // The bridge has the order and the authority to run it.
    assert!(
        wait_until(|| {
            let s = status.borrow();
            s.order == Some(1) && s.state == AtoState::Driving && s.eoa_mm > 1000.0
        }),
        "{:?}",
        status.borrow()
    );
    // A second order while the first runs is refused, with the reason.
    let again = yardmaster(&order);
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert_eq!(again.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("refused it") && stderr.contains("still running order 1"),
        "{stderr}"
    );
    // Loco 2's bridge is nowhere: after the wait, the order is refused with the link's state.
    let no_bridge = yardmaster(&[
        "order",
        "--lab",
        lab_arg,
        "--loco",
        "2",
        "--from",
        "class-2-stop",
        "--to",
        "class-lead-stop",
        "--wait-s",
        "1",
    ]);
    let stderr = String::from_utf8_lossy(&no_bridge.stderr);
    assert_eq!(no_bridge.status.code(), Some(1), "{stderr}");
    assert_eq!(stderr.trim_end().lines().count(), 1, "{stderr}");
    assert!(
        stderr.starts_with(
            "error: the controller refused it: loco 2's link is down (never connected; link I/O \
             failed: Connection refused"
        ),
        "{stderr}"
    );
    // SIGTERM, not SIGKILL: the controller answers the order before it logs the refusal, so a
    // kill at once could lose the line; on SIGTERM it ends its exchange and logs it first.
    let term = std::process::Command::new("kill")
        .args(["-TERM", &controller.id().to_string()])
        .status()
        .unwrap();
    assert!(term.success());
    let log = controller.wait_with_output().unwrap();
    let log = String::from_utf8_lossy(&log.stderr);
    assert!(log.contains("loco 1: link up"), "{log}");
    assert!(log.contains("accepted as order 1"), "{log}");
    assert!(
        log.contains(
            "order for loco 2 from class-2-stop to class-lead-stop: held up to 1 s for the link \
             (loco 2's link is down (never connected"
        ),
        "{log}"
    );
    assert!(
        log.contains("order for loco 2 from class-2-stop to class-lead-stop: refused: loco 2's link is down (never connected"),
        "{log}"
    );
    assert!(
        log.contains("Marvelmind: outage (cannot open /dev/serial/by-id/no-such-modem"),
        "{log}"
    );
    assert!(
        log.contains(&format!(
            "recording to {}",
            dir.join("recordings/live-001.mcap").display()
        )),
        "{log}"
    );
    bridge.stop();
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn an_order_sent_as_the_controller_starts_waits_for_the_link_and_is_accepted() {
    let psk = Psk::from_hex(&"7e".repeat(32)).unwrap();
    let dir = lab_dir("live-wait");
    write_key(&dir.join("keys/loco-1.key"), &psk);
    write_key(&dir.join("keys/loco-2.key"), &psk);
    let control = free_port();
    let bridge_address = free_port();
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let lab_path = dir.join("lab.toml");
    std::fs::write(
        &lab_path,
        lab_toml(
            control,
            bridge_address,
            &repo.join("calibration"),
            "/dev/serial/by-id/no-such-modem",
        ),
    )
    .unwrap();
    let lab_arg = lab_path.to_str().unwrap();
    let order = order_args(lab_arg);

    // No controller: a failure of the world, said once.
    let alone = yardmaster(&[&order[..], &["--wait-s", "0"]].concat());
    let stderr = String::from_utf8_lossy(&alone.stderr);
    assert_eq!(alone.status.code(), Some(1), "{stderr}");
    assert_eq!(stderr.trim_end().lines().count(), 1, "{stderr}");
    assert!(
        stderr.starts_with(&format!(
            "error: not sent: no controller answers on {control} (Connection refused"
        )),
        "{stderr}"
    );
    assert!(
        stderr
            .trim_end()
            .ends_with("start it with `yardmaster run --lab`"),
        "{stderr}"
    );

    // The order goes out as the controller starts, before its control port or the bridge is up.
    let controller = Controller::start(&["run", "--lab", lab_arg, "--duration-s", "120"]);
    // A generous wait: the machine may be busy; the test asserts no time.
    let waiting = std::process::Command::new(env!("CARGO_BIN_EXE_yardmaster"))
        .args([&order[..], &["--wait-s", "30"]].concat())
        .current_dir(repo)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    controller.wait_for_log("loco 1: link down");
    // Time for the order to reach the controller and be held there while the link is down (were
    // it not held, it would be refused now); the bridge then comes up.
    std::thread::sleep(std::time::Duration::from_secs(1));
    let bridge = LoopbackBridge::start_on(1, &psk, BRIDGE_SEED, bridge_address);
    let sent = waiting.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&sent.stderr);
    assert!(sent.status.success(), "{stderr}");
    assert!(
        stderr.contains("sent: the controller took it as order 1 (1 moves)"),
        "{stderr}"
    );
    controller.wait_for_log("accepted as order 1");
    let (_, log) = controller.terminate();
    let up = log
        .find("loco 1: link up")
        .unwrap_or_else(|| panic!("{log}"));
    let accepted = log.find("accepted as order 1").unwrap();
    assert!(up < accepted, "{log}");
    assert!(!log.contains(": refused:"), "{log}");
    bridge.stop();
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Whether `value` holds, at any depth, an object with the key `key`.
/// Loco 1 standing at the order's origin under the emulated modem (its hedges 11 and 12 as
/// lab.example.toml mounts them: 130 mm either side of its reference point, 150 mm up), the
/// modem's pseudo-terminal, and loco 1's bridge on loopback with its key.
struct StandingLab {
    graph: Arc<yardmaster::plan::TrackGraph>,
    origin: yardmaster::plan::TrackPos,
    modem: StandingModem,
    master: serialport::TTYPort,
    port: String,
    psk: Psk,
    bridge: LoopbackBridge,
}

impl StandingLab {
    fn start() -> Self {
        let (modem, graph, origin) = loco_1_standing_at(ORIGIN);
        let (master, port) = modem_pty();
        let psk = Psk::from_hex(&"5a".repeat(32)).unwrap();
        let bridge = LoopbackBridge::start(1, &psk, BRIDGE_SEED);
        Self {
            graph,
            origin,
            modem,
            master,
            port,
            psk,
            bridge,
        }
    }
}

/// A fresh lab folder `tag` with both locomotives' keys and a lab.toml whose loco 1 bridge is at
/// `bridge`, its modem on `port`, its calibration the simulated lab's (the registration and the
/// cameras' files); the folder and lab.toml's path.
fn modem_lab(tag: &str, bridge: std::net::SocketAddr, port: &str, psk: &Psk) -> (PathBuf, PathBuf) {
    let dir = lab_dir(tag);
    write_key(&dir.join("keys/loco-1.key"), psk);
    write_key(&dir.join("keys/loco-2.key"), psk);
    let calibration = Path::new(env!("CARGO_MANIFEST_DIR")).join("calibration/sim");
    let lab_path = dir.join("lab.toml");
    std::fs::write(&lab_path, lab_toml(free_port(), bridge, &calibration, port)).unwrap();
    (dir, lab_path)
}

fn has_key(value: &serde_json::Value, key: &str) -> bool {
    match value {
        serde_json::Value::Object(map) => {
            map.contains_key(key) || map.values().any(|v| has_key(v, key))
        }
        serde_json::Value::Array(items) => items.iter().any(|v| has_key(v, key)),
        _ => false,
    }
}

fn json_on<'a>(
    recording: &'a Recording,
    name: &str,
) -> Vec<&'a yardmaster::io::recording::JsonMessage> {
    recording
        .messages
        .iter()
        .filter_map(|m| match m {
            Recorded::Json(j) if j.topic == name => Some(j),
            _ => None,
        })
        .collect()
}

#[test]
fn run_lab_fuses_the_marvelmind_stream_sends_the_bridge_positions_and_records_the_run() {
    let StandingLab {
        graph,
        origin,
        modem,
        master,
        port,
        psk,
        bridge,
    } = StandingLab::start();
    let tap = LinkTap::start(bridge.address, &psk, BRIDGE_SEED);
    let (dir, lab_path) = modem_lab("live-fused", tap.address, &port, &psk);
    let lab_arg = lab_path.to_str().unwrap();

    let controller = Controller::start(&["run", "--lab", lab_arg]);
    let recording_path: PathBuf = dir.join("recordings/live-001.mcap");
    controller.wait_for_log(&format!("recording to {}", recording_path.display()));
    controller.wait_for_log("Marvelmind: connected");
    let streaming = Streaming::start(modem, master);
    controller.wait_for_log("Marvelmind: the modem's clock placed");

    let sent = yardmaster(&order_args(lab_arg));
    let stderr = String::from_utf8_lossy(&sent.stderr);
    assert!(sent.status.success(), "{stderr}");
    controller.wait_for_log("loco 1: placed in fusion at");
    // The bridge gets the fused state as position updates on the order's move.
    let positions = || {
        tap.received()
            .into_iter()
            .filter_map(|m| match m {
                ToLoco::Position(update) => Some(update),
                _ => None,
            })
            .collect::<Vec<_>>()
    };
    assert!(
        wait_until(|| positions().len() >= 20),
        "{} position updates; the controller said:\n{}",
        positions().len(),
        controller.log()
    );
    let (clean, log) = controller.terminate();
    let written = streaming.stop();
    assert!(clean, "{log}");
    assert!(written > 0);
    assert!(
        log.contains(&format!("recorded {}", recording_path.display())),
        "{log}"
    );

    // With the emulator's random faults off, what is left of the fixes' error where the
    // locomotive stands is the installation's, which the registration's RMS residual measures;
    // fusion, on the plan, does no worse.
    let registration =
        Registration::from_toml_str(include_str!("../../calibration/sim/marvelmind.toml")).unwrap();
    let tolerance_mm = registration.rms_mm;
    assert!((9.0..10.0).contains(&tolerance_mm), "{tolerance_mm}");
    for update in positions() {
        assert_eq!((update.order, update.move_index), (1, 0));
        // The order's move starts at the origin: the locomotive stands 0 mm along it.
        assert!(update.along_mm.abs() < tolerance_mm, "{update:?}");
        assert!(
            update.sigma_mm > 0.0 && update.sigma_mm < 100.0,
            "{update:?}"
        );
    }
    let received = tap.received();
    assert!(
        received
            .iter()
            .any(|m| matches!(m, ToLoco::Order(o) if o.id == 1)),
        "the bridge never got order 1"
    );

    let recording = Recording::read_file(&recording_path).unwrap();
    assert!(recording.damage.is_none(), "{:?}", recording.damage);
    let attachments: Vec<&str> = recording
        .attachments
        .iter()
        .map(|a| a.name.as_str())
        .collect();
    for name in [
        "layout.toml",
        "lab.toml",
        "calibration/marvelmind.toml",
        "calibration/ceiling-east.toml",
        "calibration/ceiling-west.toml",
        "calibration/stereo.toml",
        "calibration/stitch.toml",
    ] {
        assert_eq!(
            attachments.iter().filter(|a| **a == name).count(),
            1,
            "{name} in {attachments:?}"
        );
    }
    let settings = &recording
        .metadata
        .iter()
        .find(|m| m.name == "run")
        .unwrap()
        .entries;
    assert_eq!(settings["mode"], "live");
    assert_eq!(settings["lab"], "ATO shunting test field");
    assert_eq!(settings["locos"], "1,2");

    // The raw bytes, as they arrived: whole Marvelmind frames, none broken.
    let raw: Vec<u8> = recording
        .messages
        .iter()
        .filter_map(|m| match m {
            Recorded::Raw(r) if r.topic == topic::MARVELMIND_RAW => Some(r.bytes.clone()),
            _ => None,
        })
        .flatten()
        .collect();
    let (frames, counters) = decode_all(&raw);
    assert!(frames.len() > 100, "{} frames", frames.len());
    assert_eq!(counters.crc_failures, 0);
    // The decoded fixes: loco 1's, where it stands.
    let fixes: Vec<Measurement> = json_on(&recording, topic::MARVELMIND_FIX)
        .iter()
        .map(|j| j.deserialize().unwrap())
        .collect();
    assert!(fixes.len() > 50, "{} fixes", fixes.len());
    let at = graph.pose_at(origin).at;
    for fix in &fixes {
        assert_eq!(fix.loco, LocoId(1));
        let yardmaster::measure::MeasurementKind::Fix2d { xy, .. } = fix.kind else {
            panic!("{fix:?}");
        };
        let error_mm = (xy.x_mm - at.x_mm).hypot(xy.y_mm - at.y_mm);
        assert!(error_mm < tolerance_mm, "a fix {error_mm:.1} mm off");
    }
    // Placed once, at the origin, when the order was accepted.
    let placements: Vec<Placement> = json_on(&recording, topic::PLACEMENT)
        .iter()
        .map(|j| j.deserialize().unwrap())
        .collect();
    let [placement] = placements.as_slice() else {
        panic!("{placements:?}");
    };
    assert_eq!(placement.loco, LocoId(1));
    assert_eq!(placement.edge, graph.edge(origin.edge).name);
    assert!((placement.s_mm - origin.s_mm).abs() < 1e-9);
    let placed_at = json_on(&recording, topic::PLACEMENT)[0].t;
    // Fused states from the placement on, on the origin's edge within the fixes' error, and
    // with Marvelmind fixes in them.
    let fused = json_on(&recording, topic::FUSED);
    assert!(fused.len() > 50, "{} fused states", fused.len());
    let origin_edge = serde_json::to_value(origin.edge).unwrap();
    for state in &fused {
        assert!(state.t >= placed_at);
        assert_eq!(state.value["loco"], 1);
        assert_eq!(state.value["edge"], origin_edge, "{}", state.value);
        let s_mm = state.value["s_mm"].as_f64().unwrap();
        assert!(
            (s_mm - origin.s_mm).abs() < tolerance_mm,
            "fused {:.1} mm from the origin",
            s_mm - origin.s_mm
        );
    }
    let fixes_fused = fused
        .iter()
        .filter(|s| {
            serde_json::from_value::<yardmaster::time::Timestamp>(s.value["t_newest"].clone())
                .unwrap()
                > placed_at
        })
        .count();
    assert!(
        fixes_fused > 20,
        "{fixes_fused} fused states with a fix in them"
    );
    // The link both ways, on the locomotive's topics: the order, authority and position updates
    // sent (no heartbeats), the bridge's statuses received, and the odometry fused from them.
    let loco = yardmaster::measure::LocoId(1);
    let messages = |name: String| -> Vec<serde_json::Value> {
        json_on(&recording, &name)
            .iter()
            .map(|j| j.value["message"].clone())
            .collect()
    };
    let sent = messages(topic::to_loco(loco));
    for key in ["Order", "Authority", "Position"] {
        assert!(
            sent.iter().any(|m| m.get(key).is_some()),
            "no {key} message recorded"
        );
    }
    assert!(sent.iter().all(|m| m.get("Heartbeat").is_none()));
    let received = messages(topic::from_loco(loco));
    let statuses = received
        .iter()
        .filter(|m| m.get("Status").is_some())
        .count();
    assert!(statuses > 10, "{statuses} statuses recorded");
    assert_eq!(json_on(&recording, topic::ODOMETRY).len(), statuses);
    // The controller's events, the order among them.
    let events = json_on(&recording, topic::EVENTS);
    assert!(events.iter().any(|e| has_key(&e.value, "order")));
    assert!(events.iter().any(|e| has_key(&e.value, "placed")));

    // The replay: the same bytes through the same feed, the statuses through the same odometry,
    // fusion stepped where the run stepped it, give the run's fused states bit for bit.
    let replayed = replay_file(&recording_path, &ReplayOptions::default()).unwrap();
    assert!(replayed.recorded_fused.len() > 20);
    assert_eq!(replayed.fused.len(), replayed.recorded_fused.len());
    assert_eq!(
        replayed.mismatched, 0,
        "first at {:?}",
        replayed.first_mismatch
    );
    let fix_values: Vec<serde_json::Value> = json_on(&recording, topic::MARVELMIND_FIX)
        .iter()
        .map(|j| j.value.clone())
        .collect();
    let replayed_fixes: Vec<serde_json::Value> = replayed
        .marvelmind_fixes
        .iter()
        .map(|m| serde_json::to_value(m).unwrap())
        .collect();
    assert_eq!(replayed_fixes, fix_values);
    assert_eq!(replayed.odometry.len(), statuses);
    // And on the command line, with the figures against the plan (a live run has no truth).
    let cli = yardmaster(&["replay", recording_path.to_str().unwrap(), "--json"]);
    assert!(
        cli.status.success(),
        "{}",
        String::from_utf8_lossy(&cli.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&cli.stdout).unwrap();
    assert_eq!(report["reproduced"], true, "{report}");
    assert!(
        report["systems"]["fused"]["samples"].as_u64().unwrap() > 20,
        "{report}"
    );
    // No truth in the lab: the along-track error is not made up.
    assert!(
        report["systems"]["marvelmind"]["along_track_mm"].is_null(),
        "{report}"
    );
    assert_eq!(report["systems"]["marvelmind"]["samples"], fix_values.len());

    bridge.stop();
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn run_lab_fuses_the_ceiling_cameras_records_their_frames_and_rides_out_an_unplugged_one() {
    let StandingLab {
        graph,
        origin,
        modem,
        master,
        port,
        psk,
        bridge,
    } = StandingLab::start();
    let (dir, lab_path) = modem_lab("live-cameras", bridge.address, &port, &psk);
    let mut cameras = StreamedCameras::start(&graph, origin, &dir);
    let full_frame_every = 5;
    let mut lab = std::fs::read_to_string(&lab_path).unwrap();
    lab.push_str(&cameras.lab_sections(full_frame_every));
    std::fs::write(&lab_path, lab).unwrap();
    let lab_arg = lab_path.to_str().unwrap();

    let controller = Controller::start(&["run", "--lab", lab_arg]);
    let recording_path: PathBuf = dir.join("recordings/live-001.mcap");
    for camera in &cameras.cameras {
        controller.wait_for_log(&format!(
            "camera {}: streaming from tcp://{}, MJPG {}x{} at 10 Hz",
            camera.name, camera.address, camera.width_px, camera.height_px
        ));
    }
    controller.wait_for_log("Marvelmind: connected");
    let streaming = Streaming::start(modem, master);
    controller.wait_for_log("Marvelmind: the modem's clock placed");
    let sent = yardmaster(&order_args(lab_arg));
    assert!(sent.status.success(), "{}", stderr(&sent));
    controller.wait_for_log("loco 1: placed in fusion at");
    std::thread::sleep(std::time::Duration::from_secs(3));
    // Camera 0 unplugged for 2 s: logged, reopened with back-off, streaming again; the run goes
    // on.
    let unplugged = cameras.cameras[0].name.clone();
    cameras.unplug(0, std::time::Duration::from_secs(2));
    let streaming_line = format!("camera {unplugged}: streaming from");
    assert!(
        wait_until(|| controller.log().matches(&streaming_line).count() >= 2),
        "{unplugged} never came back:\n{}",
        controller.log()
    );
    std::thread::sleep(std::time::Duration::from_secs(2));
    let (clean, log) = controller.terminate();
    streaming.stop();
    let sent_per_camera = cameras.stop();
    assert!(clean, "{log}");
    assert!(
        log.contains(&format!("camera {unplugged}: frames lost"))
            || log.contains(&format!("camera {unplugged}: out")),
        "{log}"
    );
    assert!(!log.contains("no empty_plate"), "{log}");

    let recording = Recording::read_file(&recording_path).unwrap();
    assert!(recording.damage.is_none(), "{:?}", recording.damage);
    // The cameras' fixes of loco 1, where it stands: the calibration's error, a few mm.
    let at = graph.pose_at(origin).at;
    let fixes: Vec<Measurement> = json_on(&recording, topic::CAMERA_FIX)
        .iter()
        .map(|j| j.deserialize().unwrap())
        .collect();
    assert!(fixes.len() > 20, "{} camera fixes:\n{log}", fixes.len());
    let mut errors_mm: Vec<f64> = fixes
        .iter()
        .map(|fix| {
            assert_eq!(fix.loco, LocoId(1));
            assert!(fix.t_arrival >= fix.t_capture, "{fix:?}");
            let yardmaster::measure::MeasurementKind::Fix2d { xy, .. } = fix.kind else {
                panic!("{fix:?}");
            };
            (xy.x_mm - at.x_mm).hypot(xy.y_mm - at.y_mm)
        })
        .collect();
    errors_mm.sort_by(f64::total_cmp);
    let median_mm = errors_mm[errors_mm.len() / 2];
    let latencies_ms: Vec<f64> = fixes
        .iter()
        .map(|f| (f.t_arrival - f.t_capture).as_secs_f64() * 1000.0)
        .collect();
    eprintln!(
        "camera fixes: {}, error median {median_mm:.1} mm, max {:.1} mm; capture to the \
         controller median {:.1} ms; frames sent per camera {sent_per_camera:?}",
        fixes.len(),
        errors_mm[errors_mm.len() - 1],
        {
            let mut l = latencies_ms.clone();
            l.sort_by(f64::total_cmp);
            l[l.len() / 2]
        }
    );
    assert!(median_mm < 15.0, "median {median_mm:.1} mm");
    // Every frame at the preview's size, every 5th whole; every frame the streams wrote to the
    // controller's readers came through but those still in flight as it stopped.
    for (camera, sent) in cameras.cameras.iter().zip(&sent_per_camera) {
        let count = |topic: &str| {
            recording
                .messages
                .iter()
                .filter(|m| matches!(m, Recorded::Image(i) if i.topic == topic))
                .count()
        };
        let previews = count(&topic::camera_preview(&camera.name));
        let whole = count(&topic::camera_image(&camera.name));
        assert!(previews > 30, "{} previews of {}", previews, camera.name);
        let sent = usize::try_from(*sent).unwrap();
        assert!(
            previews <= sent && previews + 5 >= sent,
            "{previews} frames of {} recorded, {sent} sent",
            camera.name
        );
        let bytes = |topic: &str| -> usize {
            recording
                .messages
                .iter()
                .filter_map(|m| match m {
                    Recorded::Image(i) if i.topic == topic => Some(i.jpeg.len()),
                    _ => None,
                })
                .sum()
        };
        eprintln!(
            "{}: {previews} previews of {sent} frames sent, {} kB each; {whole} whole, {} kB each",
            camera.name,
            bytes(&topic::camera_preview(&camera.name)) / previews.max(1) / 1000,
            bytes(&topic::camera_image(&camera.name)) / whole.max(1) / 1000,
        );
        assert!(
            whole * full_frame_every as usize >= previews - full_frame_every as usize
                && whole * full_frame_every as usize <= previews + full_frame_every as usize,
            "{whole} whole frames of {previews} of {}",
            camera.name
        );
    }
    // The window's replay shows each camera's every frame, from its previews, at their rate.
    let last_preview = recording
        .messages
        .iter()
        .filter_map(|m| match m {
            Recorded::Image(i) if topic::preview_of(&i.topic).is_some() => Some(i.t),
            _ => None,
        })
        .max()
        .unwrap();
    let index = yardmaster::gui::replay::open_replay(&recording_path).unwrap();
    let shown = index.snapshot_at(last_preview);
    let detail = shown.detail.as_ref().unwrap();
    assert_eq!(detail.cameras.len(), 2);
    for camera in &detail.cameras {
        assert_eq!(
            (camera.width_px, camera.height_px),
            (480, 270),
            "{}",
            camera.name
        );
        assert!(
            camera.frames > 30,
            "{}: {} frames",
            camera.name,
            camera.frames
        );
        assert!(
            camera.rate_hz > 5.0,
            "{}: {} Hz",
            camera.name,
            camera.rate_hz
        );
    }
    // Fused with the cameras: states that took a camera fix.
    let fused = json_on(&recording, topic::FUSED);
    for state in &fused {
        let s_mm = state.value["s_mm"].as_f64().unwrap();
        assert!((s_mm - origin.s_mm).abs() < 15.0, "{}", state.value);
    }
    // The replay takes the recorded camera fixes into the same fusion: bit for bit.
    let replayed = replay_file(&recording_path, &ReplayOptions::default()).unwrap();
    assert_eq!(replayed.camera_fixes, fixes);
    assert!(replayed.recorded_fused.len() > 20);
    assert_eq!(
        replayed.mismatched, 0,
        "first at {:?}",
        replayed.first_mismatch
    );
    let camera_tally = &replayed.counts.fusion.by_sensor["camera"];
    assert!(camera_tally.accepted > 20, "{camera_tally:?}");
    bridge.stop();
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_live_recording_split_by_size_goes_on_in_parts_that_each_replay() {
    let StandingLab {
        graph,
        origin,
        modem,
        master,
        port,
        psk,
        bridge,
    } = StandingLab::start();
    let (dir, lab_path) = modem_lab("live-split", bridge.address, &port, &psk);
    let mut cameras = StreamedCameras::start(&graph, origin, &dir);
    let lab = std::fs::read_to_string(&lab_path).unwrap().replacen(
        "split_mb = 4000",
        "split_mb = 0.3",
        1,
    ) + &cameras.lab_sections(5);
    std::fs::write(&lab_path, lab).unwrap();
    let lab_arg = lab_path.to_str().unwrap();
    let controller = Controller::start(&["run", "--lab", lab_arg]);
    controller.wait_for_log("Marvelmind: connected");
    let streaming = Streaming::start(modem, master);
    controller.wait_for_log("Marvelmind: the modem's clock placed");
    let sent = yardmaster(&order_args(lab_arg));
    assert!(sent.status.success(), "{}", stderr(&sent));
    controller.wait_for_log("loco 1: placed in fusion at");
    let part = |n: u32| dir.join(format!("recordings/live-001-part{n}.mcap"));
    assert!(
        wait_until(|| part(3).exists()),
        "no third part:\n{}",
        controller.log()
    );
    let (clean, log) = controller.terminate();
    streaming.stop();
    cameras.stop();
    assert!(clean, "{log}");
    assert!(
        log.contains(&format!(
            "recording split: {} finished at",
            dir.join("recordings/live-001.mcap").display()
        )),
        "{log}"
    );
    let mut parts = vec![dir.join("recordings/live-001.mcap")];
    parts.extend((2..).map(part).take_while(|p| p.exists()));
    let last = parts.last().unwrap().clone();
    assert!(
        log.contains(&format!("recorded {}", last.display())),
        "{log}"
    );
    let mut fixes = 0;
    for (k, path) in parts.iter().enumerate() {
        let recording = Recording::read_file(path).unwrap();
        assert!(
            recording.damage.is_none(),
            "{}: {:?}",
            path.display(),
            recording.damage
        );
        let bytes = std::fs::metadata(path).unwrap().len();
        if *path != last {
            // Split at the first flush past the size: within a second's worth of it.
            assert!(
                (300_000..1_500_000).contains(&bytes),
                "{}: {bytes} bytes",
                path.display()
            );
        }
        // Every part carries the set-up, and from the second on says where it begins.
        let attachments: Vec<&str> = recording
            .attachments
            .iter()
            .map(|a| a.name.as_str())
            .collect();
        assert!(attachments.contains(&"lab.toml"), "{attachments:?}");
        let replayed = replay_file(path, &ReplayOptions::default()).unwrap();
        assert_eq!(
            replayed.recorded_from.is_some(),
            k > 0,
            "{}",
            path.display()
        );
        if k == 0 {
            // The first part is a recording from the start: bit for bit.
            assert!(!replayed.fused.is_empty());
            assert_eq!(
                replayed.mismatched, 0,
                "first at {:?}",
                replayed.first_mismatch
            );
        }
        fixes += replayed.camera_fixes.len();
        if k > 0 && *path != last {
            assert!(!replayed.fused.is_empty(), "{}", path.display());
        }
    }
    assert!(
        fixes >= 10,
        "{fixes} camera fixes over {} parts",
        parts.len()
    );
    bridge.stop();
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The live controller's snapshots, as a window takes them; once its link is up, the operator
/// orders loco 1 from where it stands (which places it in fusion).
struct Snapshots {
    shown: Arc<Mutex<Vec<yardmaster::runtime::RuntimeSnapshot>>>,
    ordered: bool,
}

impl yardmaster::runtime::Observer for Snapshots {
    fn wants_detail(&self) -> bool {
        true
    }

    fn snapshot(&mut self, snapshot: &yardmaster::runtime::RuntimeSnapshot) {
        self.shown.lock().unwrap().push(snapshot.clone());
    }

    fn commands(&mut self) -> Vec<yardmaster::runtime::control::GuiCommand> {
        let linked = self.shown.lock().unwrap().last().is_some_and(|s| {
            s.detail.as_ref().is_some_and(|d| {
                d.locos.iter().any(|l| {
                    l.loco.0 == 1 && l.link == yardmaster::runtime::snapshot::LinkState::Up
                })
            })
        });
        if self.ordered || !linked {
            return Vec::new();
        }
        self.ordered = true;
        vec![yardmaster::runtime::control::GuiCommand::Dispatch(
            yardmaster::runtime::live::OrderCommand {
                loco: 1,
                from: ORIGIN.to_owned(),
                to: "dead-end-stop".to_owned(),
                couple: false,
                speed_mm_per_s: 100.0,
                wait_for_link_ms: 0,
            },
        )]
    }
}

/// The live controller of a lab.toml run in-process, observed as a window observes it.
struct Observed {
    shown: Arc<Mutex<Vec<yardmaster::runtime::RuntimeSnapshot>>>,
    stop: Arc<std::sync::atomic::AtomicBool>,
    thread: std::thread::JoinHandle<()>,
}

impl Observed {
    fn start(lab_path: &Path) -> Self {
        let source = yardmaster::io::lab_files::LabSource::load(lab_path).unwrap();
        let mut controller = yardmaster::runtime::live::LiveController::start(
            &source.lab,
            Arc::clone(&source.graph),
            yardmaster::fusion::FusionConfig::default(),
        )
        .unwrap();
        let shown = Arc::new(Mutex::new(Vec::new()));
        let mut observer = Snapshots {
            shown: Arc::clone(&shown),
            ordered: false,
        };
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let stopping = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("live controller".to_owned())
            .spawn(move || {
                controller.run_observed(None, &stopping, &mut |_| {}, &mut observer);
            })
            .unwrap();
        Self {
            shown,
            stop,
            thread,
        }
    }

    fn stop(self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        self.thread.join().unwrap();
    }
}

#[test]
fn the_live_health_follows_the_marvelmind_stream_and_fusion() {
    let StandingLab {
        modem,
        master,
        port,
        psk,
        bridge,
        ..
    } = StandingLab::start();
    let (_, lab_path) = modem_lab("live-health", bridge.address, &port, &psk);
    let controller = Observed::start(&lab_path);
    let streaming = Streaming::start(modem, master);
    let shown = Arc::clone(&controller.shown);
    let newest_health = || {
        shown
            .lock()
            .unwrap()
            .last()
            .and_then(|s| s.detail.clone())
            .map(|d| d.health.clone())
            .unwrap_or_default()
    };
    let marvelmind_fixes = || {
        newest_health()
            .iter()
            .find(|h| h.system == "marvelmind")
            .map_or(0, |h| h.fixes)
    };
    let latency = || {
        newest_health()
            .iter()
            .find(|h| h.system == "marvelmind")
            .and_then(|h| h.latency)
    };
    let flowing = wait_until(|| marvelmind_fixes() >= 200 && latency().is_some());
    controller.stop();
    streaming.stop();
    assert!(flowing, "{:?}", newest_health());
    let health = newest_health();
    let systems: Vec<&str> = health.iter().map(|h| h.system.as_str()).collect();
    // The seed's table order; this lab has no cameras.
    assert_eq!(systems, ["marvelmind", "fused"]);
    let marvelmind = &health[0];
    println!("live health: {health:?}");
    assert!(marvelmind.rate_hz > 1.0, "{marvelmind:?}");
    // Capture to the fusion tick that took it: the modem's delay, the serial line, a tick.
    let latency_ms = marvelmind.latency.unwrap().as_ms_f64();
    assert!((0.0..1000.0).contains(&latency_ms), "{marvelmind:?}");
    assert!(
        marvelmind.longest_gap.as_ms_f64() < 1000.0,
        "{marvelmind:?}"
    );
    assert!(
        marvelmind
            .rejections
            .iter()
            .any(|(reason, _)| reason == "gated"),
        "{marvelmind:?}"
    );
    // Once the order placed loco 1, fusion fuses its fixes; its refusals are listed by reason
    // (how many fixes came before the placement depends on how soon the modem's clock was placed).
    let fused = &health[1];
    assert!(fused.fixes > 0, "{fused:?}");
    let reasons: Vec<&str> = fused.rejections.iter().map(|(r, _)| r.as_str()).collect();
    assert_eq!(
        reasons,
        [
            "invalid",
            "absurd_time",
            "too_late",
            "unknown_loco",
            "reinitialised"
        ],
        "{fused:?}"
    );
}

#[test]
fn the_window_sees_the_live_cameras_previews_and_health() {
    let StandingLab {
        graph,
        origin,
        modem,
        master,
        port,
        psk,
        bridge,
    } = StandingLab::start();
    let (dir, lab_path) = modem_lab("live-camera-window", bridge.address, &port, &psk);
    let mut cameras = StreamedCameras::start(&graph, origin, &dir);
    let mut lab = std::fs::read_to_string(&lab_path).unwrap();
    lab.push_str(&cameras.lab_sections(30));
    std::fs::write(&lab_path, lab).unwrap();
    let controller = Observed::start(&lab_path);
    let streaming = Streaming::start(modem, master);
    let shown = Arc::clone(&controller.shown);
    let newest = || shown.lock().unwrap().last().and_then(|s| s.detail.clone());
    let camera_fixes = || {
        newest().map_or(0, |d| {
            d.health
                .iter()
                .find(|h| h.system == "camera")
                .map_or(0, |h| h.fixes)
        })
    };
    let previews = || newest().map_or(0, |d| d.cameras.len());
    let seen = wait_until(|| camera_fixes() >= 20 && previews() == 2);
    controller.stop();
    streaming.stop();
    cameras.stop();
    let detail = newest().unwrap();
    assert!(seen, "{:?}", detail.health);
    let systems: Vec<&str> = detail.health.iter().map(|h| h.system.as_str()).collect();
    assert_eq!(systems, ["marvelmind", "camera", "fused"]);
    let camera = &detail.health[1];
    println!("live camera health: {camera:?}");
    assert!(camera.rate_hz > 3.0, "{camera:?}");
    assert!(camera.latency.is_some(), "{camera:?}");
    for preview in &detail.cameras {
        assert_eq!(
            (preview.width_px, preview.height_px),
            (960, 540),
            "{}",
            preview.name
        );
        assert_eq!(preview.preview.width_px, 480, "{}", preview.name);
        assert_eq!(preview.preview.pixels.len(), 480 * 270, "{}", preview.name);
        assert!(
            preview.mask.is_some(),
            "{}: the background trained",
            preview.name
        );
        assert!(
            preview.rate_hz > 5.0,
            "{}: {}",
            preview.name,
            preview.rate_hz
        );
    }
    // The locomotive stands where one camera sees it: its blob, taken for loco 1.
    assert!(
        detail
            .cameras
            .iter()
            .flat_map(|c| &c.blobs)
            .any(|b| b.loco == Some(LocoId(1))),
        "{:?}",
        detail.cameras.iter().map(|c| &c.blobs).collect::<Vec<_>>()
    );
    bridge.stop();
    std::fs::remove_dir_all(&dir).unwrap();
}
