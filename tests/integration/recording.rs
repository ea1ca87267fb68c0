//! Recording and replay: a replayed recording gives the run's fused states bit for bit, a recording
//! cut short (by SIGKILL, or truncated) reads up to its damage, SIGTERM finishes the file.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use crate::common;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use yardmaster::time::{Clock, MonotonicClock};

use yardmaster::io::recording::Recording;
use yardmaster::plan::builtin_layout;
use yardmaster::runtime::recording::{
    CameraSource, RecordOptions, ReplayOptions, RunSources, replay, replay_file,
};
use yardmaster::runtime::{SimRun, SimRunOptions, Unobserved, run_simulated};
use yardmaster::sim::{BUILTIN_SCENARIOS, BUILTIN_WORLDS, Scenario, World};

fn temp_file(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("yardmaster-recording-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn builtin(list: &[(&'static str, &'static str)], name: &str) -> String {
    list.iter()
        .find(|(n, _)| *n == name)
        .map(|(_, t)| (*t).to_owned())
        .unwrap_or_else(|| panic!("no built-in {name}"))
}

/// Runs the built-in `scenario` (with the cameras for `camera_s` seconds when given, recording every
/// `frames_every`-th frame time) and records it.
fn recorded_run(
    scenario_name: &str,
    camera_s: Option<f64>,
    frames_every: u32,
    path: &Path,
) -> SimRun {
    let scenario_toml = builtin(BUILTIN_SCENARIOS, scenario_name);
    let scenario = Scenario::parse(scenario_name, &scenario_toml).unwrap();
    let layout_toml = builtin(yardmaster::plan::BUILTIN_LAYOUTS, &scenario.layout);
    let world_toml = builtin(BUILTIN_WORLDS, &scenario.world);
    let graph = Arc::new(builtin_layout(&scenario.layout).unwrap().unwrap());
    let resolved = scenario.resolve(&graph).unwrap();
    let world = World::parse(&scenario.world, &world_toml).unwrap();
    let options = SimRunOptions {
        seed: 3,
        duration_s: camera_s,
        realtime: false,
        scale: 32.0,
        scenario_name: scenario.name.clone(),
        marvelmind: true,
        camera: camera_s.map(|_| yardmaster::runtime::camera::CameraOptions {
            scale: 0.125,
            mjpeg: true,
            ..yardmaster::runtime::camera::CameraOptions::default()
        }),
        link_cut: None,
        fusion: yardmaster::fusion::FusionConfig::default(),
        record: Some(RecordOptions {
            path: path.to_owned(),
            sources: RunSources {
                layout_toml,
                scenario_toml,
                world_toml,
            },
            frames_every,
        }),
        stop: None,
    };
    run_simulated(graph, &resolved, &world, &options, &mut Unobserved).unwrap()
}

fn as_json(states: &[yardmaster::fusion::FusedState]) -> Vec<serde_json::Value> {
    states
        .iter()
        .map(|s| serde_json::to_value(s).unwrap())
        .collect()
}

#[test]
fn a_replay_gives_the_runs_fused_states_bit_for_bit() {
    let path = temp_file("tiny-switch.mcap");
    let run = recorded_run("tiny-switch", None, 1, &path);
    let replayed = replay_file(&path, &ReplayOptions::default()).unwrap();
    assert!(replayed.damage.is_none(), "{:?}", replayed.damage);
    assert!(run.fused.len() > 1000, "{}", run.fused.len());
    assert_eq!(
        replayed.mismatched, 0,
        "first at {:?}",
        replayed.first_mismatch
    );
    assert_eq!(as_json(&replayed.fused), as_json(&run.fused));
    assert!(!replayed.marvelmind_fixes.is_empty());
    // The events say how far the scenario got.
    assert!(replayed.moves_planned > 0);
    assert_eq!(replayed.moves_completed, run.report.moves_completed);
}

/// The default scenario runs more than a second on the wall clock even optimised, so a chunk flush
/// timed by the wall would fall at different messages in the two files.
#[test]
fn the_same_seed_records_the_same_bytes() {
    let (a, b) = (temp_file("same-seed-a.mcap"), temp_file("same-seed-b.mcap"));
    let run_a = recorded_run("default", None, 1, &a);
    let run_b = recorded_run("default", None, 1, &b);
    assert!(run_a.report.finished && run_b.report.finished);
    let (bytes_a, bytes_b) = (std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    assert!(bytes_a.len() > 1_000_000, "{} bytes", bytes_a.len());
    let first_difference = bytes_a.iter().zip(&bytes_b).position(|(x, y)| x != y);
    assert_eq!(
        (bytes_a.len(), first_difference),
        (bytes_b.len(), None),
        "the two recordings differ"
    );
}

#[test]
fn a_replay_derives_the_odometry_from_the_recorded_orders_and_statuses() {
    let path = temp_file("link.mcap");
    recorded_run("tiny-switch", None, 1, &path);
    let recording = Recording::read_file(&path).unwrap();
    let json_on = |topic: &str| -> Vec<serde_json::Value> {
        recording
            .messages
            .iter()
            .filter_map(|m| match m {
                yardmaster::io::recording::Recorded::Json(j) if j.topic == topic => {
                    // Link messages are recorded in an envelope naming the locomotive.
                    Some(
                        j.value
                            .get("message")
                            .cloned()
                            .unwrap_or_else(|| j.value.clone()),
                    )
                }
                _ => None,
            })
            .collect()
    };
    // The link, both ways: the orders and authority as sent, each status as received.
    let sent = json_on("/loco/1/to");
    assert!(
        sent.iter().any(|m| m.get("Order").is_some()),
        "no order sent"
    );
    assert!(sent.iter().any(|m| m.get("Authority").is_some()));
    assert!(sent.iter().all(|m| m.get("Heartbeat").is_none()));
    let received = json_on("/loco/1/from");
    let statuses = received
        .iter()
        .filter(|m| m.get("Status").is_some())
        .count();
    // A status every 100 ms over a run of tens of seconds.
    assert!(statuses > 100, "{statuses} statuses");
    // What the run derived and what the replay derives from those messages are the same.
    let replayed = replay_file(&path, &ReplayOptions::default()).unwrap();
    let derived: Vec<serde_json::Value> = replayed
        .odometry
        .iter()
        .map(|m| serde_json::to_value(m).unwrap())
        .collect();
    assert_eq!(derived.len(), statuses);
    assert_eq!(derived, json_on("/loco/odometry"));
    assert!(
        replayed.odometry.iter().any(|m| matches!(
            m.kind,
            yardmaster::measure::MeasurementKind::Odometry { speed_mm_per_s, .. } if speed_mm_per_s > 50.0
        )),
        "the locomotive never drove"
    );
}

#[test]
fn a_replay_runs_the_recorded_frames_through_the_detection_again_bit_for_bit() {
    let path = temp_file("frames.mcap");
    let run = recorded_run("default", Some(3.0), 1, &path);
    let replayed = replay_file(&path, &ReplayOptions::default()).unwrap();
    // Every frame recorded, the backgrounds' training frames first: both cameras, 25 Hz for 3 s.
    let recording = Recording::read_file(&path).unwrap();
    let on = |suffix: &str| {
        recording
            .messages
            .iter()
            .filter(|m| m.topic().starts_with("/camera/") && m.topic().ends_with(suffix))
            .count() as u64
    };
    let training = u64::from(yardmaster::vision::detect::background::DEFAULT_TRAINING_FRAMES);
    assert_eq!(on("/training"), 2 * training);
    assert_eq!(on("/image"), 2 * 75);
    let expected_frames = on("/training") + on("/image");
    assert_eq!(
        replayed.camera,
        CameraSource::Frames {
            frames: expected_frames,
            corrupt_frames: 0,
            mismatched_fixes: 0
        }
    );
    assert!(run.camera_measurements.len() > 50);
    assert_eq!(replayed.camera_fixes, run.camera_measurements);
    assert_eq!(replayed.mismatched, 0);
    assert_eq!(as_json(&replayed.fused), as_json(&run.fused));
    // Asked not to, the replay takes the recorded fixes, and comes to the same.
    let quick = replay_file(&path, &ReplayOptions { frames: false }).unwrap();
    assert!(matches!(quick.camera, CameraSource::RecordedFixes { .. }));
    assert_eq!(as_json(&quick.fused), as_json(&run.fused));
}

#[test]
fn a_replay_with_the_cameras_is_bit_for_bit_too() {
    let path = temp_file("cameras.mcap");
    let run = recorded_run("default", Some(4.0), 4, &path);
    let replayed = replay_file(&path, &ReplayOptions::default()).unwrap();
    assert!(!replayed.camera_fixes.is_empty());
    // Every fourth frame cannot be detected again: the recorded fixes stand in, and say why.
    match &replayed.camera {
        CameraSource::RecordedFixes { why } => {
            assert!(why.contains("one frame time in 4,"), "{why}")
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(as_json(&replayed.fused), as_json(&run.fused));
    // Every fourth frame time's MJPEG frames, as delivered, both cameras.
    let recording = Recording::read_file(&path).unwrap();
    let frames: Vec<_> = recording
        .messages
        .iter()
        .filter_map(|m| match m {
            yardmaster::io::recording::Recorded::Image(image) => Some(image),
            _ => None,
        })
        .collect();
    assert!(frames.len() >= 20, "{}", frames.len());
    assert!(frames.iter().any(|f| f.topic == "/camera/1/image"));
    for frame in &frames {
        assert!(
            yardmaster::vision::jpeg::decode_gray(
                &frame.jpeg,
                yardmaster::vision::jpeg::DecodeScale::Full
            )
            .is_ok()
        );
    }
    assert!(
        recording
            .attachments
            .iter()
            .any(|a| a.name == "calibration/ceiling-west.toml")
    );
}

#[test]
fn a_truncated_recording_replays_up_to_its_damage_and_says_where() {
    let path = temp_file("truncated.mcap");
    let run = recorded_run("tiny-switch", None, 1, &path);
    let bytes = std::fs::read(&path).unwrap();
    let cut = bytes.len() * 3 / 5;
    let recording = Recording::from_bytes(&bytes[..cut]);
    let damage = recording.damage.clone().unwrap();
    assert!(damage.offset_bytes <= cut as u64, "{damage}");
    assert!(damage.offset_bytes > 0);
    let replayed = replay(&recording, &ReplayOptions::default()).unwrap();
    assert!(!replayed.fused.is_empty());
    // What the prefix held replays as the run computed it (the last half second may have lost
    // late measurements with the cut).
    let whole = as_json(&run.fused);
    let prefix = as_json(&replayed.fused);
    let sure = prefix.len().saturating_sub(200);
    assert!(sure > 100);
    assert_eq!(prefix[..sure], whole[..sure]);
    // Garbage is no recording, and says so.
    let garbage = Recording::from_bytes(b"this is not an MCAP file at all");
    assert!(garbage.damage.unwrap().to_string().contains("MCAP"));
}

/// Starts `yardmaster run --record` in real time and waits until the file holds a flushed chunk.
fn recording_child(path: &Path) -> std::process::Child {
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_yardmaster"))
        .args([
            "run",
            "--scenario",
            "tiny-switch",
            "--no-camera",
            "--realtime",
        ])
        .args(["--duration-s", "60", "--json", "--record"])
        .arg(path)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let clock = MonotonicClock::start();
    while Recording::read_file(path).map_or(0, |r| r.messages.len()) < 100 {
        assert!(clock.now().as_secs_f64() < 60.0, "nothing flushed");
        std::thread::sleep(Duration::from_millis(200));
    }
    child
}

#[test]
fn a_recorder_killed_with_sigkill_leaves_a_file_that_reads_to_its_last_chunk() {
    let path = temp_file("killed.mcap");
    let mut child = recording_child(&path);
    std::thread::sleep(Duration::from_millis(1500));
    child.kill().unwrap();
    child.wait().unwrap();
    let recording = Recording::read_file(&path).unwrap();
    let damage = recording.damage.clone().unwrap();
    assert!(damage.to_string().contains("stops at byte"), "{damage}");
    assert!(recording.messages.len() >= 100);
    let replayed = replay(&recording, &ReplayOptions::default()).unwrap();
    assert!(!replayed.fused.is_empty());
}

#[test]
fn sigterm_ends_the_run_and_finishes_the_recording() {
    let path = temp_file("terminated.mcap");
    let child = recording_child(&path);
    let status = std::process::Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let output = child.wait_with_output().unwrap();
    assert!(output.status.success());
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(report["finished"], false);
    let recording = Recording::read_file(&path).unwrap();
    assert_eq!(recording.damage, None);
    let replayed = replay(&recording, &ReplayOptions::default()).unwrap();
    assert_eq!(replayed.mismatched, 0);
}

#[test]
fn replay_on_the_command_line_reports_a_reproduction() {
    let path = temp_file("cli.mcap");
    let output = common::yardmaster(&[
        "run",
        "--scenario",
        "tiny-switch",
        "--no-camera",
        "--json",
        "--record",
        path.to_str().unwrap(),
    ]);
    common::stdout_json(&output);
    let report = common::stdout_json(&common::yardmaster(&[
        "replay",
        path.to_str().unwrap(),
        "--json",
    ]));
    assert_eq!(report["reproduced"], true);
    assert!(report["fused_replayed"].as_u64().unwrap() > 1000);
    assert!(
        report["systems"]["fused"]["along_track_mm"]["p95"]
            .as_f64()
            .unwrap()
            < 10.0
    );
    let missing = common::yardmaster(&["replay", "/nonexistent.mcap"]);
    assert_eq!(missing.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&missing.stderr).contains("no such recording"));
}

#[test]
fn replay_against_the_scan_writes_the_report() {
    let path = temp_file("scan.mcap");
    let dir = temp_file("report");
    common::stdout_json(&common::yardmaster(&[
        "run",
        "--no-camera",
        "--duration-s",
        "20",
        "--json",
        "--record",
        path.to_str().unwrap(),
    ]));
    let report = common::stdout_json(&common::yardmaster(&[
        "replay",
        path.to_str().unwrap(),
        "--scan",
        "layout/scans/test-field.csv",
        "--report",
        dir.to_str().unwrap(),
        "--json",
    ]));
    assert_eq!(report["reproduced"], true);
    // Against the scan (1.5 mm of scan noise), the fused states lie within a few mm laterally.
    let lateral = report["systems"]["fused"]["lateral_mm"]["max"]
        .as_f64()
        .unwrap();
    assert!(lateral > 0.0 && lateral < 8.0, "{lateral}");
    for name in [
        "report.md",
        "report.json",
        "plan-fused.png",
        "lateral-fused.png",
        "plan-marvelmind.png",
        "histograms.png",
    ] {
        let file = dir.join(name);
        assert!(std::fs::metadata(&file).unwrap().len() > 100, "{name}");
    }
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(md.contains("fused") && md.contains("marvelmind"));
    // A scan of another yard: the tracks without points are named.
    let tiny = temp_file("tiny.mcap");
    common::stdout_json(&common::yardmaster(&[
        "run",
        "--scenario",
        "tiny-switch",
        "--no-camera",
        "--duration-s",
        "2",
        "--json",
        "--record",
        tiny.to_str().unwrap(),
    ]));
    let wrong = common::yardmaster(&[
        "replay",
        tiny.to_str().unwrap(),
        "--scan",
        "layout/scans/test-field.csv",
    ]);
    assert_eq!(wrong.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&wrong.stderr);
    assert!(stderr.contains("no scan point lies near track"), "{stderr}");
}
