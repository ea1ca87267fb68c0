//! How a simulated run ends, as the binary says it: a scenario that can never run is refused before
//! it starts (exit 2); a run whose moves cannot all run ends unfinished with each reason in its
//! summary and in `refusals`, exit 3; a run stopped on purpose (a duration, a signal) exits 0 with
//! `"finished": false` and says what stopped it.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use crate::common::{scratch_dir, stderr, stdout_json, yardmaster};

const DEFAULT: &str = include_str!("../../layout/scenarios/default.toml");

/// `text` written as a scenario file in a scratch folder of its own.
fn scenario_file(name: &str, text: &str) -> PathBuf {
    let path = scratch_dir(&format!("run-end-{name}")).join("scenario.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn run(scenario: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "run",
        "--scenario",
        scenario.to_str().unwrap(),
        "--no-camera",
        "--no-marvelmind",
    ];
    args.extend_from_slice(extra);
    yardmaster(&args)
}

/// The default scenario cut to its first move (loco 1 into the dead-end), with loco 2 standing
/// where that move ends: the planner finds the route, the interlocking never grants it.
fn blocked_scenario() -> String {
    let first_move = DEFAULT.find("\n[[move]]").unwrap();
    let second_move = first_move + 1 + DEFAULT[first_move + 1..].find("\n[[move]]").unwrap();
    DEFAULT[..second_move].replace("start = \"class-2-stop\"", "start = \"dead-end-stop\"")
}

#[test]
fn a_scenario_whose_move_cannot_be_planned_is_refused_before_it_runs() {
    // A waiting wagon long enough to reach over the harp's switches into loco 1's way out.
    let fouling = DEFAULT.replacen(
        "at = \"arrival-3-stop\"\nlength_mm = 300.0",
        "at = \"arrival-3-stop\"\nlength_mm = 2000.0",
        1,
    );
    assert_ne!(fouling, DEFAULT);
    let path = scenario_file("fouling", &fouling);
    let output = run(&path, &["--json"]);
    let stderr = stderr(&output);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    assert!(output.stdout.is_empty(), "nothing runs");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    let line = DEFAULT[..=DEFAULT.find("\n[[move]]").unwrap()]
        .lines()
        .count()
        + 1;
    assert_eq!(
        stderr.trim_end(),
        format!(
            "error: {}:{line}: move 1 (loco 1): the route from arrival-2@949.8 to dead-end-stop \
             runs through wagon \"timber-1\" (and no reversal avoids it)",
            path.display()
        )
    );
}

#[test]
fn a_kilometre_long_locomotive_is_refused_with_its_plausible_range() {
    let path = scenario_file(
        "long",
        &DEFAULT.replacen("length_mm = 420.0", "length_mm = 1000000.0", 1),
    );
    let output = run(&path, &[]);
    let stderr = stderr(&output);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("loco 1: length_mm = 1000000: must be within 50 to 2000 mm"),
        "{stderr}"
    );
    let path = scenario_file(
        "fast",
        &DEFAULT.replacen("speed_mm_per_s = 250.0", "speed_mm_per_s = 1e308", 1),
    );
    let fast = crate::common::stderr(&run(&path, &[]));
    assert!(
        fast.contains(
            "move 1 (loco 1): speed_mm_per_s = 1e308: must be more than 0 and at most 2000 mm/s"
        ),
        "{fast}"
    );
}

#[test]
fn a_run_stuck_for_good_ends_unfinished_with_its_reasons_and_exit_status_3() {
    let path = scenario_file("blocked", &blocked_scenario());
    let output = run(&path, &["--json"]);
    assert_eq!(output.status.code(), Some(3), "{}", stderr(&output));
    assert_eq!(
        stderr(&output).trim_end(),
        "error: the run did not finish: stuck: moves left that cannot run (0 of 1 moves ran, 2 \
         refusals in the report)"
    );
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(report["finished"], false);
    assert_eq!(report["ended_by"], "stuck");
    assert_eq!(report["moves_completed"], 0);
    let refusals = report["refusals"].as_array().unwrap();
    let dispatcher = &refusals[0];
    assert_eq!(dispatcher["by"], "dispatcher");
    assert_eq!(
        dispatcher["reason"],
        "the order for loco 1 is refused: loco 2 holds edge dead-end-2 from 212 to 422 mm"
    );
    let controller = &refusals[1];
    assert_eq!(controller["by"], "controller");
    assert_eq!(
        controller["reason"],
        "the yard stood still with moves left: its next order stays refused"
    );
    // A minute beyond the move's 3 s dwell, not the hour's limit.
    let ended = report["sim_duration_s"].as_f64().unwrap();
    assert!((60.0..70.0).contains(&ended), "{ended} s");

    let summary = run(&path, &[]);
    assert_eq!(summary.status.code(), Some(3));
    let table = String::from_utf8_lossy(&summary.stdout);
    assert!(
        table.contains("0/1 moves · stuck: moves left that cannot run"),
        "{table}"
    );
    assert!(
        table.contains("dispatcher  the order for loco 1 is refused: loco 2 holds edge dead-end-2"),
        "{table}"
    );
}

#[test]
fn a_run_stopped_by_its_duration_exits_0_unfinished_and_says_so() {
    let json = stdout_json(&yardmaster(&[
        "run",
        "--no-camera",
        "--no-marvelmind",
        "--duration-s",
        "5",
        "--json",
    ]));
    assert_eq!(json["finished"], false);
    assert_eq!(json["ended_by"], "duration");
    assert_eq!(json["sim_duration_s"], 5.0);
    assert_eq!(json["refusals"], serde_json::json!([]));
    let done = stdout_json(&yardmaster(&[
        "run",
        "--scenario",
        "tiny-switch",
        "--no-camera",
        "--json",
    ]));
    assert_eq!(done["finished"], true);
    assert_eq!(done["ended_by"], "finished");
}

/// Whether process `pid` catches SIGTERM yet (its handler is installed).
fn catches_sigterm(pid: u32) -> bool {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("SigCgt:"))
        .and_then(|mask| u64::from_str_radix(mask.trim(), 16).ok())
        .is_some_and(|mask| mask & (1 << (15 - 1)) != 0)
}

#[test]
fn a_run_stopped_by_sigterm_exits_0_unfinished_and_says_so() {
    let child = Command::new(env!("CARGO_BIN_EXE_yardmaster"))
        .args([
            "run",
            "--no-camera",
            "--no-marvelmind",
            "--realtime",
            "--json",
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    while !catches_sigterm(child.id()) {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let killed = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let output = child.wait_with_output().unwrap();
    assert_eq!(output.status.code(), Some(0), "{}", stderr(&output));
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(report["finished"], false);
    assert_eq!(report["ended_by"], "signal");
}

#[test]
fn recording_frames_without_mjpeg_frames_is_a_usage_error() {
    let output = yardmaster(&[
        "run",
        "--record",
        "/tmp/never.mcap",
        "--record-frames-every",
        "3",
    ]);
    assert_eq!(output.status.code(), Some(2));
    assert!(
        stderr(&output).contains("--camera-mjpeg"),
        "{}",
        stderr(&output)
    );
    assert!(!Path::new("/tmp/never.mcap").exists());
}

/// Off a terminal the progress bar is hidden, so a long run says how far it is on a plain line
/// every five seconds of wall time, by default.
#[test]
fn a_run_off_a_terminal_says_its_progress_every_few_seconds() {
    let output = yardmaster(&[
        "run",
        "--realtime",
        "--no-camera",
        "--duration-s",
        "6",
        "--json",
    ]);
    assert_eq!(output.status.code(), Some(0), "{}", stderr(&output));
    let log = stderr(&output);
    let line = log
        .lines()
        .find(|l| l.contains(" INFO progress: run: "))
        .unwrap_or_else(|| panic!("no progress line in:\n{log}"));
    assert!(line.contains(" moves · t = "), "{line}");
}
