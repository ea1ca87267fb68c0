//! Recording and replay: a replayed recording gives the run's fused states bit for bit, a recording
//! cut short (by SIGKILL, or truncated) reads up to its damage, SIGTERM finishes the file.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use crate::common;
use crate::common::BuiltinRun;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use yardmaster::time::{Clock, MonotonicClock};

use yardmaster::io::recording::Recording;
use yardmaster::runtime::control::{GuiCommand, GuiReply, RecordingChange};
use yardmaster::runtime::recording::{
    CameraSource, RecordOptions, ReplayOptions, replay, replay_file,
};
use yardmaster::runtime::{
    Observer, RecordingPlace, RuntimeSnapshot, SimRun, SimRunOptions, Unobserved,
};

fn temp_file(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("yardmaster-recording-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// Runs the built-in `scenario` (with the cameras for `camera_s` seconds when given, recording every
/// `frames_every`-th frame time) and records it.
fn recorded_run(
    scenario_name: &str,
    camera_s: Option<f64>,
    frames_every: u32,
    path: &Path,
) -> SimRun {
    let mut run = BuiltinRun::new(scenario_name, 3);
    run.options = SimRunOptions {
        duration_s: camera_s,
        camera: camera_s.map(|_| yardmaster::runtime::camera::CameraOptions {
            scale: 0.125,
            mjpeg: true,
            ..yardmaster::runtime::camera::CameraOptions::default()
        }),
        record: Some(RecordOptions {
            path: path.to_owned(),
            overwrite: yardmaster::io::files::Overwrite::Replace,
            sources: run.sources.clone(),
            frames_every,
        }),
        ..run.options.clone()
    };
    run.run(&mut Unobserved)
}

/// The operator's Record pressed at `start_s` (twice: the second is refused) and Stop at `stop_s`
/// on the run's clock; the run's answers.
struct RecordButton {
    start_s: f64,
    stop_s: f64,
    now_s: f64,
    pressed: usize,
    answers: Vec<GuiReply>,
}

impl Observer for RecordButton {
    fn snapshot(&mut self, snapshot: &RuntimeSnapshot) {
        self.now_s = snapshot.t.as_secs_f64();
    }

    fn commands(&mut self) -> Vec<GuiCommand> {
        if self.pressed == 0 && self.now_s >= self.start_s {
            self.pressed = 2;
            vec![GuiCommand::Record(true), GuiCommand::Record(true)]
        } else if self.pressed == 2 && self.now_s >= self.stop_s {
            self.pressed = 3;
            vec![GuiCommand::Record(false)]
        } else {
            Vec::new()
        }
    }

    fn answer(&mut self, reply: GuiReply) {
        self.answers.push(reply);
    }
}

/// What a window showed of the track's holders at each snapshot.
#[derive(Default)]
struct HeldWatcher {
    shown: Vec<(yardmaster::time::Timestamp, Held)>,
    health: Vec<Vec<yardmaster::runtime::snapshot::SystemHealth>>,
}

/// Locks, ends of authority and wagons, as the map draws them.
type Held = (
    Vec<yardmaster::runtime::snapshot::LockedStretch>,
    Vec<(
        yardmaster::measure::LocoId,
        Option<yardmaster::plan::TrackPos>,
    )>,
    Vec<yardmaster::runtime::snapshot::WagonMark>,
);

fn held(detail: &yardmaster::runtime::SnapshotDetail) -> Held {
    (
        detail.locks.clone(),
        detail
            .locos
            .iter()
            .map(|l| (l.loco, l.end_of_authority))
            .collect(),
        detail.wagons.clone(),
    )
}

impl Observer for HeldWatcher {
    fn wants_detail(&self) -> bool {
        true
    }

    fn snapshot(&mut self, snapshot: &RuntimeSnapshot) {
        if let Some(detail) = &snapshot.detail {
            self.shown.push((snapshot.t, held(detail)));
            self.health.push(detail.health.clone());
        }
    }
}

#[test]
fn the_windows_replay_shows_the_locks_ends_of_authority_wagons_and_health_the_run_showed() {
    let path = temp_file("held.mcap");
    let mut run = BuiltinRun::new("default", 3);
    run.options.record = Some(RecordOptions {
        path: path.clone(),
        overwrite: yardmaster::io::files::Overwrite::Replace,
        sources: run.sources.clone(),
        frames_every: 0,
    });
    let mut watcher = HeldWatcher::default();
    run.run(&mut watcher);
    let index = yardmaster::gui::replay::open_replay(&path).unwrap();
    let mut moving = 0;
    let mut same_health = 0;
    for ((t, shown), health) in watcher.shown.iter().zip(&watcher.health) {
        let replayed = index.snapshot_at(*t);
        let detail = replayed.detail.unwrap();
        assert_eq!(&held(&detail), shown, "at {t:?}");
        moving += usize::from(!shown.0.is_empty() && shown.1.iter().any(|(_, e)| e.is_some()));
        // The health as recorded once a second: the window's at those instants.
        assert!(!detail.health.is_empty());
        same_health += usize::from(&detail.health == health);
    }
    let seconds = watcher.shown.last().unwrap().0.as_secs_f64();
    assert!(
        same_health as f64 >= seconds.floor(),
        "{same_health} snapshots of {seconds} s with the window's health"
    );
    // The default scenario has wagons, and moves whose routes are locked with an authority.
    assert!(!watcher.shown[0].1.2.is_empty());
    assert!(moving > 100, "{moving} snapshots with a move under way");
}

/// What a window showed of the cameras at each snapshot.
#[derive(Default)]
struct CameraWatcher {
    shown: Vec<(
        yardmaster::time::Timestamp,
        Vec<yardmaster::runtime::snapshot::CameraDetail>,
    )>,
}

impl Observer for CameraWatcher {
    fn wants_detail(&self) -> bool {
        true
    }

    fn snapshot(&mut self, snapshot: &RuntimeSnapshot) {
        if let Some(detail) = &snapshot.detail {
            self.shown.push((snapshot.t, detail.cameras.clone()));
        }
    }
}

#[test]
fn the_windows_replay_shows_the_recorded_frames_as_the_live_window_previewed_them() {
    let path = temp_file("camera-previews.mcap");
    let mut run = BuiltinRun::new("default", 3);
    run.options.duration_s = Some(3.0);
    run.options.camera = Some(yardmaster::runtime::camera::CameraOptions {
        scale: 0.125,
        mjpeg: true,
        ..yardmaster::runtime::camera::CameraOptions::default()
    });
    run.options.record = Some(RecordOptions {
        path: path.clone(),
        overwrite: yardmaster::io::files::Overwrite::Replace,
        sources: run.sources.clone(),
        frames_every: 1,
    });
    let mut watcher = CameraWatcher::default();
    run.run(&mut watcher);
    let index = yardmaster::gui::replay::open_replay(&path).unwrap();
    assert_eq!(index.frames_over_budget(), 0);
    let mut same_preview = 0;
    for (t, live) in &watcher.shown {
        let replayed = index.snapshot_at(*t).detail.unwrap().cameras.clone();
        let names = |c: &[yardmaster::runtime::snapshot::CameraDetail]| {
            c.iter()
                .map(|c| (c.name.clone(), c.width_px, c.height_px, c.frames))
                .collect::<Vec<_>>()
        };
        // Both cameras, their frame size and the frames delivered so far.
        assert_eq!(names(&replayed), names(live), "at {t:?}");
        for (r, l) in replayed.iter().zip(live) {
            assert_eq!(
                (r.preview.width_px, r.preview.height_px),
                (l.preview.width_px, l.preview.height_px)
            );
            assert!(r.mask.is_none() && r.blobs.is_empty());
            same_preview += usize::from(r.preview == l.preview);
        }
    }
    // A kept frame (one every 250 ms) that is also the newest at a snapshot is the same picture.
    println!(
        "{same_preview} of {} previews the same",
        2 * watcher.shown.len()
    );
    assert!(same_preview >= 8, "{same_preview}");
}

#[test]
fn a_recording_begun_from_the_window_replays_from_where_the_run_stood() {
    let folder = temp_file("window");
    let _ = std::fs::remove_dir_all(&folder);
    let mut run = BuiltinRun::new("default", 3);
    let unrecorded = run.run(&mut Unobserved);
    run.options.recordings = Some(RecordingPlace {
        folder: folder.clone(),
        sources: run.sources.clone(),
    });
    let mut button = RecordButton {
        start_s: 10.0,
        stop_s: 40.0,
        now_s: 0.0,
        pressed: 0,
        answers: Vec::new(),
    };
    let recorded = run.run(&mut button);
    // Recording does not change the run.
    assert_eq!(as_json(&recorded.fused), as_json(&unrecorded.fused));
    let file = folder.join("recordings/sim-001.mcap");
    // The same button presses on the same seed record the same bytes.
    let again = temp_file("window-again");
    let _ = std::fs::remove_dir_all(&again);
    run.options.recordings = Some(RecordingPlace {
        folder: again.clone(),
        sources: run.sources.clone(),
    });
    run.run(&mut RecordButton {
        start_s: 10.0,
        stop_s: 40.0,
        now_s: 0.0,
        pressed: 0,
        answers: Vec::new(),
    });
    assert!(
        std::fs::read(&file).unwrap()
            == std::fs::read(again.join("recordings/sim-001.mcap")).unwrap(),
        "two recordings of the same presses differ"
    );
    let name = file.display().to_string();
    assert_eq!(
        button.answers,
        vec![
            GuiReply::Recording(Ok(RecordingChange::Started { file: name.clone() })),
            GuiReply::Recording(Err(format!("already recording to {name}"))),
            GuiReply::Recording(Ok(RecordingChange::Finished { file: name })),
        ]
    );

    let replay = replay_file(&file, &ReplayOptions::default()).unwrap();
    assert!(replay.damage.is_none(), "{:?}", replay.damage);
    let from = replay.recorded_from.unwrap().as_secs_f64();
    assert!((9.9..=10.1).contains(&from), "recorded from {from} s");
    // The states of the recording's span, each against the run's at the same tick.
    let in_run: BTreeMap<_, _> = recorded.fused.iter().map(|s| ((s.t, s.loco), s)).collect();
    let mut apart: Vec<f64> = replay
        .fused
        .iter()
        .map(|s| {
            let r = in_run[&(s.t, s.loco)];
            (s.xy.x_mm - r.xy.x_mm).hypot(s.xy.y_mm - r.xy.y_mm)
        })
        .collect();
    assert_eq!(replay.recorded_fused.len(), replay.fused.len());
    assert!(apart.len() > 1000, "{} states", apart.len());
    apart.sort_by(f64::total_cmp);
    let (median, max) = (apart[apart.len() / 2], apart[apart.len() - 1]);
    println!(
        "mid-run recording: {} states replayed from {from:.2} s; apart from the run's: median \
         {median:.2} mm, max {max:.2} mm",
        apart.len()
    );
    assert!(
        median < 5.0 && max < 100.0,
        "median {median} mm, max {max} mm"
    );

    // The window's replay shows it from where it began.
    let index = yardmaster::gui::replay::open_replay(&file).unwrap();
    assert!(index.damage().is_none());
    let shown = index.snapshot_at(index.start() + yardmaster::time::Duration::from_ms(500));
    let detail = shown.detail.unwrap();
    assert_eq!(detail.fused.len(), 2, "{:?}", detail.fused);

    // On the command line: not reproduced, as expected of it, so no failure (exit 0).
    let (code, stdout, stderr) = replayed(&file, &[]);
    assert_eq!(code, Some(0), "{stderr}");
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(report["recorded_from_s"].as_f64(), Some(from));
    assert_eq!(report["reproduced"], false);
    let summary = common::yardmaster(&["replay", file.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&summary.stdout);
    assert!(
        text.contains(&format!("the recording began {from:.3} s into the run")),
        "{text}"
    );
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
    // On each camera's topic by its calibration's name, its frame id that name too.
    for camera in ["ceiling-west", "ceiling-east"] {
        let topic = format!("/camera/{camera}/image");
        assert!(
            frames
                .iter()
                .any(|f| f.topic == topic && f.frame_id == camera),
            "no frame on {topic}"
        );
    }
    assert!(frames.iter().all(|f| !f.frame_id.starts_with("camera-")));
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
    assert!(
        damage.to_string().starts_with("the recording ends at byte"),
        "{damage}"
    );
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

/// `yardmaster run --record` of `seconds` of the tiny-switch scenario into `path`.
fn recorded_tiny(path: &Path, seconds: &str) {
    let _ = std::fs::remove_file(path);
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
}

/// `yardmaster replay FILE --json` and more: the exit status, stdout and stderr.
fn replayed(path: &Path, more: &[&str]) -> (Option<i32>, String, String) {
    let mut args = vec!["replay", path.to_str().unwrap(), "--json"];
    args.extend_from_slice(more);
    let output = common::yardmaster(&args);
    (
        output.status.code(),
        String::from_utf8_lossy(&output.stdout).into_owned(),
        String::from_utf8_lossy(&output.stderr).into_owned(),
    )
}

/// The offset and body length of the first top-level record of `opcode` in an MCAP file.
fn record_of(bytes: &[u8], opcode: u8) -> (usize, usize) {
    let mut at = 8;
    while at + 9 <= bytes.len() {
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        if bytes[at] == opcode {
            return (at, len);
        }
        at += 9 + len;
    }
    panic!("no record {opcode:#04x}");
}

#[test]
fn replay_refuses_what_is_no_yardmaster_recording_with_exit_2() {
    let refused = |path: &Path| {
        let (code, stdout, stderr) = replayed(path, &[]);
        assert_eq!(code, Some(2), "{stderr}");
        assert_eq!(stdout, "");
        stderr
    };
    let empty = temp_file("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    assert_eq!(
        refused(&empty),
        format!(
            "error: {}: not an MCAP file: the file is empty\n",
            empty.display()
        )
    );
    let random = temp_file("random.mcap");
    let bytes: Vec<u8> = (0..5000u32)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
        .collect();
    std::fs::write(&random, &bytes).unwrap();
    assert_eq!(
        refused(&random),
        format!(
            "error: {}: not an MCAP file: it does not start with the MCAP magic\n",
            random.display()
        )
    );
    let folder = temp_file("folder.mcap");
    std::fs::create_dir_all(&folder).unwrap();
    assert!(refused(&folder).contains("not a regular file"));
    // A valid MCAP file another program wrote.
    let foreign = temp_file("foreign.mcap");
    let mut recorder = yardmaster::io::recording::Recorder::create(
        &foreign,
        yardmaster::io::files::Overwrite::Replace,
        yardmaster::io::recording::RecordingHeader {
            library: "someone else 1.0".to_owned(),
            metadata: Default::default(),
        },
    )
    .unwrap();
    recorder
        .raw_bytes("/serial", yardmaster::time::Timestamp::ZERO, b"hello")
        .unwrap();
    recorder.finish().unwrap();
    assert_eq!(
        refused(&foreign),
        format!(
            "error: {}: an MCAP file, but not a yardmaster recording: it has neither the \
             attachment 'layout.toml' nor the metadata 'run' that `yardmaster run --record` \
             writes (its header names the library 'someone else 1.0')\n",
            foreign.display()
        )
    );
    // A recording whose layout attachment has a bit flipped: damaged before its first message.
    let tiny = temp_file("flipped-attachment.mcap");
    recorded_tiny(&tiny, "1");
    let mut bytes = std::fs::read(&tiny).unwrap();
    let (at, len) = record_of(&bytes, 0x09);
    let stored_crc = u32::from_le_bytes(bytes[at + 9 + len - 4..at + 9 + len].try_into().unwrap());
    bytes[at + 9 + len - 10] ^= 0x04;
    let computed = crc32fast_hash(&bytes[at + 9..at + 9 + len - 4]);
    std::fs::write(&tiny, &bytes).unwrap();
    assert_eq!(
        refused(&tiny),
        format!(
            "error: {}: the recording is damaged at byte {at}, after 0 messages: the attachment \
             'layout.toml' does not match its CRC (stored {stored_crc:#010x}, computed \
             {computed:#010x})\n",
            tiny.display()
        )
    );
}

/// CRC-32 (IEEE), as MCAP's.
fn crc32fast_hash(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &byte in bytes {
        crc ^= u32::from(byte);
        for _ in 0..8 {
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// Writes `recording` anew to `path`, each message through `edit` first.
fn rewritten(
    recording: &Recording,
    path: &Path,
    mut edit: impl FnMut(&mut yardmaster::io::recording::Recorded),
) {
    use yardmaster::io::recording::{Recorded, Recorder};
    let mut recorder = Recorder::create(
        path,
        yardmaster::io::files::Overwrite::Replace,
        recording.header.clone(),
    )
    .unwrap();
    for a in &recording.attachments {
        recorder
            .attach(&a.name, &a.media_type, &a.data, a.t)
            .unwrap();
    }
    for m in &recording.metadata {
        recorder.metadata(&m.name, m.entries.clone()).unwrap();
    }
    for message in &recording.messages {
        let mut message = message.clone();
        edit(&mut message);
        match &message {
            Recorded::Raw(m) => recorder.raw_bytes(&m.topic, m.t, &m.bytes),
            Recorded::Json(m) => recorder.json(&m.topic, &m.schema_name, m.t, &m.value),
            Recorded::Image(m) => recorder.compressed_image(&m.topic, &m.frame_id, m.t, &m.jpeg),
            Recorded::Pose(m) => {
                recorder.pose(&m.topic, &m.frame_id, m.t, m.x_mm, m.y_mm, m.heading_rad)
            }
            Recorded::Transform(_) | Recorded::Other(_) => Ok(()),
        }
        .unwrap();
    }
    recorder.finish().unwrap();
}

#[test]
fn a_replay_that_stops_at_damage_or_differs_exits_3_with_its_figures() {
    let path = temp_file("exit-3.mcap");
    recorded_tiny(&path, "3");
    let bytes = std::fs::read(&path).unwrap();
    let (code, stdout, stderr) = replayed(&path, &[]);
    assert_eq!(code, Some(0), "{stderr}");
    assert_eq!(
        serde_json::from_str::<serde_json::Value>(&stdout).unwrap()["damage"],
        serde_json::Value::Null
    );

    // Cut short: replayed up to the cut, the figures out, exit 3 naming where it stopped.
    let cut = temp_file("exit-3-cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 3 / 5]).unwrap();
    let (code, stdout, stderr) = replayed(&cut, &[]);
    assert_eq!(code, Some(3), "{stderr}");
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert!(report["fused_replayed"].as_u64().unwrap() > 0);
    let damage = report["damage"].as_str().unwrap();
    assert!(
        damage.starts_with("the recording is damaged at byte "),
        "{damage}"
    );
    // Inside a record, or inside a record's 9-byte opcode and length: where 3/5 falls.
    assert!(damage.contains(": the file ends "), "{damage}");
    assert_eq!(
        stderr,
        format!(
            "error: {}: {damage}; the replay stopped there\n",
            cut.display()
        )
    );

    // A bit of the data end record's CRC: every message replays, bit for bit, and the damage
    // still exits 3.
    let flipped = temp_file("exit-3-data-end.mcap");
    let mut damaged = bytes.clone();
    let (data_end_at, _) = record_of(&damaged, 0x0F);
    damaged[data_end_at + 9] ^= 1;
    std::fs::write(&flipped, &damaged).unwrap();
    let (code, stdout, stderr) = replayed(&flipped, &[]);
    assert_eq!(code, Some(3), "{stderr}");
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(report["reproduced"], true);
    let damage = report["damage"].as_str().unwrap();
    assert!(
        damage.starts_with(&format!(
            "the recording is damaged at byte {data_end_at}, after {} messages: the data \
             section, bytes 0 to {data_end_at}, does not match the CRC of its data end record",
            report["messages"]
        )),
        "{damage}"
    );

    // One recorded fused state changed: the replay differs, exit 3.
    let recording = Recording::read_file(&path).unwrap();
    let differing = temp_file("exit-3-differs.mcap");
    let mut changed = false;
    rewritten(&recording, &differing, |message| {
        if let yardmaster::io::recording::Recorded::Json(json) = message
            && json.topic == "/fused/state"
            && !changed
        {
            json.value["s_mm"] = serde_json::json!(json.value["s_mm"].as_f64().unwrap() + 1.0);
            changed = true;
        }
    });
    assert!(changed);
    let (code, stdout, stderr) = replayed(&differing, &[]);
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(code, Some(3), "{stderr}");
    assert_eq!(report["reproduced"], false);
    assert_eq!(report["mismatched"], 1);
    assert_eq!(
        stderr,
        format!(
            "error: {}: 1 of {} recorded fused states came out differently in the replay\n",
            differing.display(),
            report["fused_recorded"]
        )
    );
}

#[test]
fn replay_warns_of_a_plan_the_fixes_miss() {
    let path = temp_file("wrong-plan.mcap");
    recorded_tiny(&path, "3");
    let (code, stdout, stderr) = replayed(&path, &["--plan", "test-field"]);
    assert_eq!(code, Some(0), "{stderr}");
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let warnings = report["warnings"].as_array().unwrap();
    assert_eq!(warnings.len(), 1, "{warnings:?}");
    let warning = warnings[0].as_str().unwrap();
    assert!(
        warning.starts_with("test-field is probably not the plan this recording was made on: ")
            && warning.contains(" fixes lie more than 100 mm from its tracks (median "),
        "{warning}"
    );
    // Logged once, as one warning line (off a terminal: time, level, target, message).
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains(" WARN ") && stderr.trim_end().ends_with(warning),
        "{stderr}"
    );
    // Its own plan: no warning.
    let (code, stdout, stderr) = replayed(&path, &["--plan", "tiny-switch"]);
    assert_eq!(code, Some(0), "{stderr}");
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(report["warnings"], serde_json::json!([]));
    assert_eq!(stderr, "");
}

#[test]
fn an_existing_recording_or_report_is_replaced_only_with_force() {
    let path = temp_file("existing.mcap");
    recorded_tiny(&path, "1");
    let before = std::fs::read(&path).unwrap();
    let run = |force: bool| {
        let mut args = vec![
            "run",
            "--scenario",
            "tiny-switch",
            "--no-camera",
            "--duration-s",
            "2",
            "--json",
            "--record",
            path.to_str().unwrap(),
        ];
        if force {
            args.push("--force");
        }
        common::yardmaster(&args)
    };
    let refused = run(false);
    assert_eq!(refused.status.code(), Some(2));
    assert_eq!(
        String::from_utf8_lossy(&refused.stderr),
        format!(
            "error: recording: {} exists; --force replaces it\n",
            path.display()
        )
    );
    assert_eq!(std::fs::read(&path).unwrap(), before, "left as it was");
    common::stdout_json(&run(true));
    assert_ne!(std::fs::read(&path).unwrap(), before);

    let dir = temp_file("existing-report");
    let _ = std::fs::remove_dir_all(&dir);
    let report = |force: bool| {
        let mut more = vec!["--report", dir.to_str().unwrap()];
        if force {
            more.push("--force");
        }
        replayed(&path, &more)
    };
    assert_eq!(report(false).0, Some(0));
    let (code, _, stderr) = report(false);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(
        stderr.starts_with(&format!("error: {}/", dir.display()))
            && stderr.ends_with(" exists; --force replaces it\n"),
        "{stderr}"
    );
    assert_eq!(report(true).0, Some(0));
}
