//! The binary as a user meets it: the README's commands, JSON outputs, and one-line errors with exit
//! status 2 on bad input.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::path::Path;

use crate::common;
use common::{assert_input_error, stdout_json, yardmaster};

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
        "wall",
        "locos",
        "systems",
        "stops",
    ] {
        assert!(json.get(key).is_some(), "missing {key}");
    }
    assert_eq!(json["finished"], true);
    assert_eq!(json["moves_completed"], json["moves_planned"]);
    assert!(json["locos"][0]["distance_mm"].as_f64().unwrap() > 1000.0);
    // Every stop is the bridge's, under the dispatcher's authority: near the stopping point, short
    // of the end of authority.
    for stop in json["stops"].as_array().unwrap() {
        assert!(stop["error_mm"].as_f64().unwrap().abs() <= 10.0, "{stop}");
        assert!(stop["eoa_margin_mm"].as_f64().unwrap() > 0.0, "{stop}");
    }
    assert!(json["refusals"].is_array());
    let marvelmind = &json["systems"]["marvelmind"];
    for key in [
        "samples",
        "rate_hz",
        "longest_gap_ms",
        "lateral_mm",
        "along_track_mm",
        "stationary_mm",
        "consistency_mm",
        "latency_ms",
        "rejected",
    ] {
        assert!(
            marvelmind.get(key).is_some(),
            "systems.marvelmind lacks {key}"
        );
    }
    assert!(
        marvelmind["consistency_mm"].is_null(),
        "one run has no consistency"
    );
    for reason in ["no_fix", "outside_plate", "jump"] {
        assert!(marvelmind["rejected"][reason].is_u64(), "{reason}");
    }
}

#[test]
fn order_plans_a_reversal_through_the_dead_end() {
    let output = yardmaster(&[
        "order",
        "--loco",
        "1",
        "--from",
        "arrival-2-stop",
        "--to",
        "hump-1-end",
    ]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let text = String::from_utf8_lossy(&output.stdout);
    assert!(
        text.starts_with("order for loco 1: arrival-2-stop → hump-1-end, 2 move(s)"),
        "{text}"
    );
    assert!(
        text.contains("move 1: drive to hump-1-end, rear first"),
        "{text}"
    );
    let json = stdout_json(&yardmaster(&[
        "order",
        "--loco",
        "1",
        "--from",
        "arrival-2-stop",
        "--to",
        "hump-1-end",
        "--json",
    ]));
    let moves = json["wire"]["moves"].as_array().unwrap();
    assert_eq!(moves.len(), 2);
    assert_eq!(moves[0]["heading"], "FrontFirst");
    assert_eq!(moves[1]["heading"], "RearFirst");
    assert!(
        json["moves"][1]["switches"]
            .as_array()
            .unwrap()
            .iter()
            .any(|s| s.as_str().unwrap().starts_with("W11 right"))
    );
    assert_input_error(
        &yardmaster(&[
            "order",
            "--loco",
            "1",
            "--from",
            "arrival-2-stop",
            "--to",
            "nowhere",
        ]),
        "nowhere",
    );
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
        "error: cannot read no/such/plan.toml: No such file or directory (os error 2)\n",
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
fn marvelmind_decode_counts_the_capture() {
    let output = yardmaster(&[
        "marvelmind",
        "decode",
        "tests/data/marvelmind/hedge-stream-2016.bin",
        "--json",
    ]);
    assert!(output.status.success());
    let stdout = String::from_utf8_lossy(&output.stdout);
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 144, "143 frames and the totals");
    let first: serde_json::Value = serde_json::from_str(lines[0]).unwrap();
    assert_eq!(first["code"], "0x0001");
    assert_eq!(first["position"]["x_mm"], 70.0);
    let totals: serde_json::Value = serde_json::from_str(lines[143]).unwrap();
    assert_eq!(totals["frames"], 143);
    assert_eq!(totals["crc_errors"], 0);
    assert_eq!(totals["skipped_bytes"], 0);
    assert_eq!(totals["by_code"]["0x0001"], 142);
    assert_eq!(totals["by_code"]["0x0002"], 1);
    assert_input_error(
        &yardmaster(&["marvelmind", "decode", "Cargo.toml"]),
        "no Marvelmind frame",
    );
}

#[test]
fn marvelmind_register_fits_pairs_from_csv() {
    let dir = std::env::temp_dir().join(format!("yardmaster-pairs-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let csv = dir.join("pairs.csv");
    // yard = Rz(90°) · marvelmind + (1000, 500, 0), exactly.
    let mut text =
        "marvelmind_x_mm,marvelmind_y_mm,marvelmind_z_mm,yard_x_mm,yard_y_mm,yard_z_mm\n"
            .to_owned();
    for [x, y, z] in [
        [0.0, 0.0, 1700.0],
        [4000.0, 0.0, 1700.0],
        [0.0, 3000.0, 1700.0],
        [2000.0, 1000.0, 150.0],
    ] {
        text += &format!("{x},{y},{z},{},{},{z}\n", 1000.0 - y, 500.0 + x);
    }
    std::fs::write(&csv, text).unwrap();
    let out = dir.join("marvelmind.toml");
    let output = yardmaster(&[
        "marvelmind",
        "register",
        csv.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let saved = std::fs::read_to_string(&out).unwrap();
    let registration =
        yardmaster::ultrasonic::registration::Registration::from_toml_str(&saved).unwrap();
    assert!(registration.rms_mm < 1e-6);
    std::fs::write(&csv, "marvelmind_x_mm,oops\n").unwrap();
    assert_input_error(
        &yardmaster(&["marvelmind", "register", csv.to_str().unwrap()]),
        "pairs.csv",
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_lab_example_needs_its_locomotives_key_files_for_a_live_run() {
    assert!(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("lab.example.toml")
            .is_file()
    );
    // The example names key files that are not in the repository (keys are made on each Pi).
    assert_input_error(
        &yardmaster(&["run", "--lab", "lab.example.toml"]),
        "loco-1.key",
    );
}

#[test]
fn an_endless_or_special_file_is_refused_before_it_is_read() {
    for args in [
        &["run", "--scenario", "/dev/zero"][..],
        &["run", "--lab", "/dev/zero"],
        &["plan", "check", "/dev/zero"],
        &["estop", "--lab", "/dev/zero"],
    ] {
        assert_input_error(&yardmaster(args), "/dev/zero: not a regular file");
    }
}
