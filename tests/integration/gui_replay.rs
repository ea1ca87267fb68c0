//! The GUI's replay: a recording made by `yardmaster run --record`, indexed and played by the
//! player thread into the operator's window driven headless (egui_kittest): the timeline seeks, the
//! buttons pause and step, and the top bar's clock follows; a broken file is refused with the
//! replay's own error, in the window too.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::path::{Path, PathBuf};

use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;

use yardmaster::gui::replay::{open_replay, spawn_player};
use yardmaster::gui::views::replay::{PAUSE_LABEL, PLAY_LABEL, STEP_LABEL, TIMELINE_LABEL};
use yardmaster::gui::{GuiSource, YardmasterApp, gui_link};
use yardmaster::runtime::recording::ReplayError;
use yardmaster::time::Timestamp;

use crate::common;
use crate::common::bridge::wait_until;

/// `yardmaster run --record` of `seconds` of the tiny-switch scenario, without cameras.
fn recorded_tiny(dir: &Path, seconds: &str) -> PathBuf {
    let path = dir.join("tiny.mcap");
    common::stdout_json(&common::yardmaster(&[
        "run",
        "--scenario",
        "tiny-switch",
        "--no-camera",
        "--duration-s",
        seconds,
        "--json",
        "--record",
        path.to_str().unwrap(),
    ]));
    path
}

/// Steps the window until `done` holds of it (the player answers on its own thread).
fn settle(harness: &mut Harness<'_, YardmasterApp>, done: impl Fn(&YardmasterApp) -> bool) {
    let settled = wait_until(|| {
        harness.step();
        done(harness.state())
    });
    assert!(settled, "the window never showed it");
}

fn shown_t(app: &YardmasterApp) -> Option<Timestamp> {
    app.state.t()
}

#[test]
fn the_timeline_seeks_and_the_buttons_pause_and_step_the_replay() {
    let dir = common::scratch_dir("gui-replay");
    let path = recorded_tiny(&dir, "20");
    let index = open_replay(&path).unwrap();
    assert_eq!(index.damage(), None);
    assert!(index.fused_states() > 1000, "{}", index.fused_states());
    assert!(!index.events().is_empty());
    let end = index.end();
    let step = index.step();
    let events = index.events().to_vec();
    let graph = index.graph();
    let (gui_end, runtime_end) = gui_link();
    let player = spawn_player(index, runtime_end).unwrap();
    let source = GuiSource::Replay {
        recording: path.display().to_string(),
    };
    let app = YardmasterApp::new(source, graph, gui_end);
    let mut harness = Harness::builder()
        .with_size(egui::Vec2::new(1400.0, 900.0))
        .build_ui_state(|ui, app: &mut YardmasterApp| app.frame(ui), app);
    settle(&mut harness, |app| shown_t(app).is_some());

    harness.get_by_label(PAUSE_LABEL).click();
    settle(&mut harness, |app| {
        app.state
            .detail
            .as_ref()
            .and_then(|d| d.playback)
            .is_some_and(|p| !p.playing)
    });
    harness.run();
    assert!(harness.query_by_label(PLAY_LABEL).is_some());

    // The timeline's middle is the recording's middle.
    harness.get_by_label(TIMELINE_LABEL).click();
    let middle = Timestamp::from_ns(end.t_ns / 2);
    let near = |a: Timestamp, b: Timestamp| (a.t_ns - b.t_ns).abs() <= end.t_ns / 500;
    settle(&mut harness, |app| {
        shown_t(app).is_some_and(|t| near(t, middle))
    });
    let sought = shown_t(harness.state()).unwrap();
    harness.run();
    let clock = format!(
        "t = {:.1} s of {:.0} s",
        sought.as_secs_f64(),
        end.as_secs_f64()
    );
    assert!(
        harness.query_by_label_contains(&clock).is_some(),
        "no top bar saying {clock}"
    );
    assert!(
        harness
            .state()
            .sent
            .iter()
            .any(|c| matches!(c, yardmaster::gui::GuiCommand::Seek(t) if near(*t, middle)))
    );
    // The map shows the locomotive as fused at that time.
    let fused = &harness.state().state.detail.as_ref().unwrap().fused;
    assert_eq!(fused.len(), 1);
    assert!(
        fused[0].t <= sought && sought - fused[0].t < step,
        "{:?}",
        fused[0].t
    );

    harness.get_by_label(STEP_LABEL).click();
    settle(&mut harness, |app| shown_t(app) == Some(sought + step));
    harness.run();
    let clock = format!("t = {:.1} s", (sought + step).as_secs_f64());
    assert!(harness.query_by_label_contains(&clock).is_some(), "{clock}");

    // Hovering an event's tick ahead of the time shown (so not yet in the log) shows its words.
    let shown = shown_t(harness.state()).unwrap();
    let (at, words) = events.iter().find(|(t, _)| *t > shown).unwrap().clone();
    assert!(
        !harness
            .state()
            .state
            .log
            .iter()
            .any(|(_, line)| *line == words)
    );
    let bar = harness.get_by_label(TIMELINE_LABEL).rect();
    let track_left = bar.left() + 8.0;
    let track_width = bar.width() - 16.0;
    let x = track_left + (at.as_secs_f64() / end.as_secs_f64()) as f32 * track_width;
    harness.hover_at(egui::Pos2::new(x, bar.center().y));
    harness.run_steps(40);
    assert!(
        harness.query_by_label(&words).is_some(),
        "hovering at {x} does not show {words:?}"
    );

    drop(harness);
    player.join().unwrap();
}

#[test]
fn a_broken_file_is_refused_with_the_replays_error_and_the_window_says_it() {
    let dir = common::scratch_dir("gui-replay-broken");
    let text = dir.join("notes.mcap");
    std::fs::write(&text, "these are notes, not a recording\n").unwrap();
    let error = open_replay(&text).unwrap_err();
    assert!(matches!(error, ReplayError::Damaged(_)), "{error}");
    let words = "not an MCAP file: it does not start with the MCAP magic";
    assert!(error.to_string().contains(words), "{error}");
    let source = GuiSource::Replay {
        recording: text.display().to_string(),
    };
    let app = YardmasterApp::failed(source, error.to_string());
    let mut harness = Harness::builder()
        .with_size(egui::Vec2::new(1000.0, 600.0))
        .build_ui_state(|ui, app: &mut YardmasterApp| app.frame(ui), app);
    harness.run();
    assert!(harness.query_by_label_contains(words).is_some());

    // A recording cut inside its head: damaged before its first message.
    let path = recorded_tiny(&dir, "1");
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..200]).unwrap();
    let error = open_replay(&cut).unwrap_err();
    assert!(matches!(error, ReplayError::Damaged(_)), "{error}");
    assert!(error.to_string().contains("damaged at byte"), "{error}");
}
