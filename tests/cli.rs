//! The binary as a user meets it: the README's commands, JSON outputs, and one-line errors with exit
//! status 2 on bad input.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::path::Path;
use std::process::{Command, Output};

fn yardmaster(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_yardmaster"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap()
}

fn stdout_json(output: &Output) -> serde_json::Value {
    assert!(
        output.status.success(),
        "failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).unwrap()
}

/// A bad-input failure: exit status 2, one line on stderr, the expected words in it, no panic.
fn assert_input_error(output: &Output, words: &str) {
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "stderr: {stderr}");
    assert!(stderr.starts_with("error: "), "{stderr}");
    assert_eq!(
        stderr.trim_end().lines().count(),
        1,
        "not one line: {stderr}"
    );
    assert!(stderr.contains(words), "{stderr:?} lacks {words:?}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn plan_check_reports_the_test_field() {
    let json = stdout_json(&yardmaster(&[
        "plan",
        "check",
        "layout/test-field.toml",
        "--json",
    ]));
    assert_eq!(json["switches"], 17);
    assert_eq!(json["three_way_switches"], 2);
    let length_m = json["track_length_mm"].as_f64().unwrap() / 1000.0;
    assert!((31.0..=37.0).contains(&length_m), "{length_m} m");
    for key in ["edges", "tracks"] {
        assert!(json[key].as_u64().unwrap() > 0, "{key}");
    }
}

#[test]
fn run_json_runs_the_default_scenario_to_the_end() {
    let json = stdout_json(&yardmaster(&["run", "--json"]));
    for key in [
        "seed",
        "scenario",
        "scale",
        "sim_duration_s",
        "wall_s",
        "locos",
        "systems",
        "stops",
    ] {
        assert!(json.get(key).is_some(), "missing {key}");
    }
    assert_eq!(json["finished"], true);
    assert_eq!(json["moves_completed"], json["moves_planned"]);
    assert!(json["locos"][0]["distance_mm"].as_f64().unwrap() > 1000.0);
    assert!(json["systems"].as_object().unwrap().is_empty());
}

#[test]
fn run_prints_a_summary_table() {
    let output = yardmaster(&["run", "--scenario", "tiny-switch", "--seed", "3"]);
    assert!(output.status.success());
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        stdout.contains("scenario") && stdout.contains("seed 3"),
        "{stdout}"
    );
    assert!(
        stdout.contains("loco") && stdout.contains("stopped at"),
        "{stdout}"
    );
}

#[test]
fn plan_project_prints_the_foot_point() {
    let graph = yardmaster::plan::builtin_layout("tiny-straight")
        .unwrap()
        .unwrap();
    let track = graph.track(graph.track_named("main").unwrap());
    let edge = graph.edge(track.path[0].edge);
    let pose = edge.geometry.pose_at(500.0);
    let q = pose.at + pose.tangent().left_normal() * 12.5;
    let output = yardmaster(&[
        "plan",
        "project",
        "layout/tiny-straight.toml",
        &q.x_mm.to_string(),
        &q.y_mm.to_string(),
    ]);
    let json = stdout_json(&output);
    assert_eq!(json["edge"], edge.name.as_str());
    assert!((json["s_mm"].as_f64().unwrap() - 500.0).abs() < 1e-6);
    assert!((json["lateral_mm"].as_f64().unwrap() - 12.5).abs() < 1e-6);
    assert!((json["x_mm"].as_f64().unwrap() - pose.at.x_mm).abs() < 1e-6);
}

#[test]
fn plan_route_through_a_switch() {
    let output = yardmaster(&[
        "plan",
        "route",
        "layout/tiny-switch.toml",
        "stem",
        "branch",
        "--json",
    ]);
    let json = stdout_json(&output);
    let leg = &json[0];
    assert!(leg["length_mm"].as_f64().unwrap() > 0.0);
    assert_eq!(leg["switches"].as_array().unwrap().len(), 1);
    let text = yardmaster(&["plan", "route", "layout/tiny-switch.toml", "stem", "branch"]);
    assert!(String::from_utf8_lossy(&text.stdout).contains("switches"));
}

#[test]
fn plan_render_writes_a_png() {
    let out = std::env::temp_dir().join(format!("yardmaster-render-{}.png", std::process::id()));
    let output = yardmaster(&[
        "plan",
        "render",
        "layout/test-field.toml",
        "--out",
        out.to_str().unwrap(),
        "--width-px",
        "1200",
    ]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let bytes = std::fs::read(&out).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    std::fs::remove_file(&out).unwrap();
}

#[test]
fn bad_input_is_one_line_and_exit_status_2() {
    assert_input_error(
        &yardmaster(&["plan", "check", "no/such/plan.toml"]),
        "cannot read no/such/plan.toml",
    );
    assert_input_error(
        &yardmaster(&["plan", "project", "layout/tiny-straight.toml", "99999", "5"]),
        "outside the room",
    );
    assert_input_error(
        &yardmaster(&[
            "plan",
            "route",
            "layout/tiny-switch.toml",
            "stem",
            "nowhere",
        ]),
        "unknown place or track \"nowhere\"",
    );
    assert_input_error(
        &yardmaster(&["run", "--scenario", "no-such-scenario.toml"]),
        "cannot read no-such-scenario.toml",
    );
    assert_input_error(&yardmaster(&["run", "--duration-s", "-3"]), "--duration-s");
    assert_input_error(
        &yardmaster(&["run", "--lab", "missing-lab.toml"]),
        "cannot read missing-lab.toml",
    );

    let dir = std::env::temp_dir().join(format!("yardmaster-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let broken = dir.join("broken.toml");
    std::fs::write(
        &broken,
        "[layout]\nname = \"x\"\n[plate]\noutline = [[0, 0]]\n",
    )
    .unwrap();
    assert_input_error(
        &yardmaster(&["plan", "check", broken.to_str().unwrap()]),
        "broken.toml:",
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_lab_example_is_valid_but_live_runs_are_not_built_yet() {
    assert!(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("lab.example.toml")
            .is_file()
    );
    let output = yardmaster(&["run", "--lab", "lab.example.toml"]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("is valid") && stderr.contains("not built yet"),
        "{stderr}"
    );
}
