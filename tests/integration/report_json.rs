//! `run --json` and `replay --json` as a user diffs them (docs/run-json.md): everything measured on
//! the wall clock under `wall`, the rest the same for the same seed with or without `--record`, and
//! a replay's systems reporting the run's fields, computed from the recording.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use serde_json::Value;

use crate::common::{self, stdout_json, yardmaster};

/// A short seeded run of the tiny switch with both sensors, the cameras' frames through MJPEG.
const RUN: [&str; 11] = [
    "run",
    "--scenario",
    "tiny-switch",
    "--seed",
    "7",
    "--duration-s",
    "6",
    "--camera-res",
    "270p",
    "--camera-mjpeg",
    "--json",
];

/// `report` without its `wall` key, which must be there with the wall's figures.
fn without_wall(mut report: Value) -> Value {
    let wall = report
        .as_object_mut()
        .unwrap()
        .remove("wall")
        .unwrap_or_else(|| panic!("the report has no `wall` key"));
    assert!(wall["duration_s"].as_f64().unwrap() > 0.0, "{wall}");
    assert!(wall["speed_x"].as_f64().unwrap() > 0.0, "{wall}");
    report
}

/// The keys of `system`, and those of its figures that are not null.
fn keys(system: &Value) -> (Vec<&String>, Vec<&String>) {
    let object = system.as_object().unwrap();
    (
        object.keys().collect(),
        object
            .iter()
            .filter(|(_, v)| !v.is_null())
            .map(|(k, _)| k)
            .collect(),
    )
}

#[test]
fn a_run_diffs_clean_once_wall_is_removed_and_its_replay_reports_the_same_fields() {
    let dir = common::scratch_dir("report-json");
    let recording = dir.join("run.mcap");
    let first = stdout_json(&yardmaster(&RUN));
    let second = stdout_json(&yardmaster(&RUN));
    let mut recorded_args = RUN.to_vec();
    recorded_args.extend(["--record", recording.to_str().unwrap()]);
    let recorded = stdout_json(&yardmaster(&recorded_args));

    // The wall clock's figures, and only they, sit under `wall`.
    assert!(first.get("wall_s").is_none(), "wall_s moved under wall");
    let processing = &first["wall"]["camera_processing_ms"]["camera"];
    assert!(processing["p50"].as_f64().unwrap() > 0.0, "{processing}");
    assert!(processing["max"].as_f64() >= processing["p95"].as_f64());
    // The camera's latency is capture to fusion on the run's clock: a simulated camera's fix
    // arrives at its capture, and is fused at that tick (frames and ticks share the 10 ms grid).
    let camera = &first["systems"]["camera"];
    assert_eq!(camera["latency_ms"]["max"], 0.0, "{camera}");
    assert!(
        first["systems"]["marvelmind"]["latency_ms"]["p50"]
            .as_f64()
            .unwrap()
            > 10.0
    );

    let run = without_wall(first);
    assert_eq!(run, without_wall(second), "the same seed twice");
    assert_eq!(run, without_wall(recorded), "the same seed with --record");

    // The replay, the frames through the detection again: every field of every system the run
    // reports, with the run's values (the replay reproduces the run bit for bit).
    let replay = stdout_json(&yardmaster(&[
        "replay",
        recording.to_str().unwrap(),
        "--json",
    ]));
    assert_eq!(replay["reproduced"], true, "{replay}");
    assert_eq!(replay["camera"]["source"], "frames");
    assert!(
        replay["wall"]["camera_processing_ms"]["camera"]["p95"]
            .as_f64()
            .unwrap()
            > 0.0
    );
    let run_systems = run["systems"].as_object().unwrap();
    let replay_systems = replay["systems"].as_object().unwrap();
    assert_eq!(
        run_systems.keys().collect::<Vec<_>>(),
        replay_systems.keys().collect::<Vec<_>>()
    );
    for (name, system) in run_systems {
        assert_eq!(keys(system), keys(&replay_systems[name]), "systems.{name}");
        assert_eq!(system, &replay_systems[name], "systems.{name}");
    }
    for key in [
        "correct_edge",
        "correct_after_switches",
        "nis_mean",
        "rejected",
    ] {
        assert!(!replay_systems["fused"][key].is_null(), "fused.{key}");
    }

    // From the recorded fixes instead of the frames: the same keys; what only the frames can tell
    // (corrupt and dropped frames) is null, as docs/run-json.md says.
    let fixes_only = stdout_json(&yardmaster(&[
        "replay",
        recording.to_str().unwrap(),
        "--json",
        "--no-frames",
    ]));
    assert_eq!(fixes_only["camera"]["source"], "recorded_fixes");
    assert_eq!(
        fixes_only["wall"]["camera_processing_ms"],
        serde_json::json!({})
    );
    for (name, system) in run_systems {
        let replayed = &fixes_only["systems"][name.as_str()];
        assert_eq!(keys(system).0, keys(replayed).0, "systems.{name}");
    }
    let camera = &fixes_only["systems"]["camera"];
    assert!(camera["dropped_frames"].is_null() && camera["rejected"].is_null());
    assert_eq!(camera["samples"], run["systems"]["camera"]["samples"]);
    assert_eq!(camera["latency_ms"], run["systems"]["camera"]["latency_ms"]);
    let _ = std::fs::remove_dir_all(&dir);
}
