//! `yardmaster marvelmind register` and `decode` as a user meets them on bad input: a survey with
//! an outlier (left out and listed, or refused by the quality gate with nothing written unless
//! `--force`), coordinates beyond the room, an existing output, `--sim` from any folder (it
//! writes nothing tracked), and captures streamed in bounded memory (a device refused, a large
//! capture decoded in chunks exactly as a whole).

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::path::Path;
use std::process::Output;

use crate::common::{scratch_dir, stderr, yardmaster};
use yardmaster::sim::marvelmind_lab::SIM_REGISTRATION;
use yardmaster::ultrasonic::codec::decode_all;
use yardmaster::ultrasonic::registration::Registration;

const HEADER: &str =
    "marvelmind_x_mm,marvelmind_y_mm,marvelmind_z_mm,yard_x_mm,yard_y_mm,yard_z_mm\n";

/// Surveyed points: three beacons up high, hedges on the plate.
const POINTS: [[f64; 3]; 8] = [
    [0.0, 0.0, 1700.0],
    [6000.0, 200.0, 1700.0],
    [3000.0, 3500.0, 1700.0],
    [500.0, 3000.0, 150.0],
    [5800.0, 3300.0, 150.0],
    [3100.0, 1800.0, 150.0],
    [1500.0, 600.0, 150.0],
    [4400.0, 900.0, 150.0],
];

/// A pairs CSV of the first `n` points under yard = Rz(90°) · marvelmind + (1000, 500, 0), a few
/// millimetres off, the pair at `outlier` (0-based) misread by five metres in yard y.
fn survey(n: usize, outlier: usize) -> String {
    let mut text = HEADER.to_owned();
    for (i, [x, y, z]) in POINTS.iter().take(n).enumerate() {
        let off = [3.0, -2.0, 4.0, -3.0][i % 4];
        let yard_y = 500.0 + x + if i == outlier { -5000.0 } else { off };
        text += &format!("{x},{y},{z},{},{yard_y},{z}\n", 1000.0 - y + off);
    }
    text
}

/// Exit status 2 and one line on stderr: `error: ` and exactly `message`.
fn assert_refused(output: &Output, message: &str) {
    let stderr = stderr(output);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    let last = stderr.trim_end().lines().last().unwrap_or_default();
    assert_eq!(last, format!("error: {message}"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

fn register(args: &[&str]) -> Output {
    yardmaster(&[&["marvelmind", "register"], args].concat())
}

#[test]
fn an_outlier_is_left_out_and_listed_and_the_registration_written() {
    let dir = scratch_dir("mm-outlier");
    let csv = dir.join("pairs.csv");
    std::fs::write(&csv, survey(8, 4)).unwrap();
    let out = dir.join("marvelmind.toml");
    let output = register(&[csv.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    let log = stderr(&output);
    assert!(output.status.success(), "{log}");
    // Pair 5 is line 6 of the file (the header is line 1), about five metres off.
    let line = log
        .lines()
        .find(|l| l.starts_with("pair 5 (line 6): residual "))
        .unwrap_or_else(|| panic!("{log}"));
    assert!(line.ends_with(" mm  outlier, left out"), "{line}");
    let residual: f64 = line["pair 5 (line 6): residual ".len()..]
        .split(' ')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!((residual - 5000.0).abs() < 20.0, "{line}");
    assert_eq!(log.matches("outlier, left out").count(), 1, "{log}");
    assert!(log.contains("over 7 inliers of 8 pairs"), "{log}");
    assert!(
        log.contains("left out as outliers: pair 5 (line 6): "),
        "{log}"
    );
    let saved = Registration::from_toml_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(saved.outliers, vec![4]);
    assert!(saved.rms_mm < 10.0, "{}", saved.rms_mm);
    // The true transform, despite the outlier.
    let [x, y, z] = saved.apply([2000.0, 1000.0, 150.0]);
    assert!(
        (x - 0.0).abs() < 10.0 && (y - 2500.0).abs() < 10.0 && (z - 150.0).abs() < 10.0,
        "{x} {y} {z}"
    );
    // The file is there now: not replaced without --force.
    let again = register(&[csv.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_refused(
        &again,
        &format!("{} exists; --force replaces it", out.display()),
    );
    // As JSON: the same fit, each pair's residual, nothing else on stderr.
    let json = register(&[csv.to_str().unwrap(), "--json"]);
    assert!(json.status.success(), "{}", stderr(&json));
    assert_eq!(stderr(&json), "");
    let report: serde_json::Value = serde_json::from_slice(&json.stdout).unwrap();
    let printed: Registration = serde_json::from_value(report["registration"].clone()).unwrap();
    assert_eq!(printed, saved);
    let pairs = report["pairs"].as_array().unwrap();
    assert_eq!(pairs.len(), 8);
    assert_eq!(pairs[4]["pair"], "pair 5 (line 6)");
    assert_eq!(pairs[4]["outlier"], true);
    assert_eq!(pairs.iter().filter(|p| p["outlier"] == true).count(), 1);
    assert_eq!(report["inliers"], 7);
    assert_eq!(report["gate_refusal"], serde_json::Value::Null);
    assert_eq!(report["written"], serde_json::Value::Null);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_survey_the_gate_refuses_writes_nothing_unless_forced() {
    let dir = scratch_dir("mm-gate");
    let csv = dir.join("pairs.csv");
    // Four pairs, one of them wrong: three inliers are too few to check the transform.
    std::fs::write(&csv, survey(4, 3)).unwrap();
    let out = dir.join("marvelmind.toml");
    let refused = register(&[csv.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    let log = stderr(&refused);
    assert_eq!(refused.status.code(), Some(2), "{log}");
    let last = log.trim_end().lines().last().unwrap();
    assert!(
        last.starts_with(&format!(
            "error: {}: not written: 3 inliers, at least 4 are needed; outliers: pair 4 (line 5): ",
            csv.display()
        )),
        "{log}"
    );
    assert!(
        last.ends_with(" mm (docs/marvelmind-registration.md; --force writes it anyway)"),
        "{log}"
    );
    assert!(!out.exists());
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1, "only the CSV");
    // Nor is it printed.
    let printed = register(&[csv.to_str().unwrap()]);
    assert_eq!(printed.status.code(), Some(2));
    assert!(printed.stdout.is_empty());

    let forced = register(&[
        csv.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--force",
    ]);
    let log = stderr(&forced);
    assert!(forced.status.success(), "{log}");
    assert!(
        log.contains(
            "the quality gate refuses it (3 inliers, at least 4 are needed); written anyway (--force)"
        ),
        "{log}"
    );
    let saved = Registration::from_toml_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(saved.outliers, vec![3]);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn pairs_beyond_the_room_are_refused_with_the_range() {
    let dir = scratch_dir("mm-bounds");
    let csv = dir.join("pairs.csv");
    // The case: one coordinate of −1e9.
    let text = survey(8, 99);
    assert_eq!(text.lines().nth(4), Some("500,3000,150,-2003,997,150"));
    std::fs::write(&csv, text.replacen("997,150", "997,-1e9", 1)).unwrap();
    let out = dir.join("marvelmind.toml");
    assert_refused(
        &register(&[csv.to_str().unwrap(), "--out", out.to_str().unwrap()]),
        &format!(
            "{}: line 5, column 6 (yard_z_mm): -1000000000 mm is outside ±100000 mm (±100 m)",
            csv.display()
        ),
    );
    assert!(!out.exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn register_sim_prints_from_any_folder_and_writes_only_where_told() {
    let dir = scratch_dir("mm-sim");
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_yardmaster"))
        .args(["marvelmind", "register", "--sim"])
        .current_dir(&dir)
        .output()
        .unwrap();
    assert!(output.status.success(), "{}", stderr(&output));
    // The committed registration is what the documented command makes, and nothing was written.
    assert_eq!(String::from_utf8_lossy(&output.stdout), SIM_REGISTRATION);
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0);

    let out = Path::new("calibration/sim/marvelmind.toml");
    let regenerate = |force: bool| {
        let mut args = vec![
            "marvelmind",
            "register",
            "--sim",
            "--out",
            out.to_str().unwrap(),
        ];
        if force {
            args.push("--force");
        }
        std::process::Command::new(env!("CARGO_BIN_EXE_yardmaster"))
            .args(args)
            .current_dir(&dir)
            .output()
            .unwrap()
    };
    let written = regenerate(false);
    assert!(written.status.success(), "{}", stderr(&written));
    assert_eq!(
        std::fs::read_to_string(dir.join(out)).unwrap(),
        SIM_REGISTRATION
    );
    assert_refused(
        &regenerate(false),
        "calibration/sim/marvelmind.toml exists; --force replaces it",
    );
    let replaced = regenerate(true);
    assert!(replaced.status.success(), "{}", stderr(&replaced));
    assert_eq!(
        std::fs::read_to_string(dir.join(out)).unwrap(),
        SIM_REGISTRATION
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn decode_refuses_a_device_and_streams_a_large_capture_as_it_decodes_the_whole() {
    assert_refused(
        &yardmaster(&["marvelmind", "decode", "/dev/zero"]),
        "cannot read /dev/zero: not a regular file (a device)",
    );
    let empty = scratch_dir("mm-empty").join("empty.bin");
    std::fs::write(&empty, b"").unwrap();
    assert_refused(
        &yardmaster(&["marvelmind", "decode", empty.to_str().unwrap()]),
        &format!(
            "{}: the file is empty; a capture holds the serial stream's bytes",
            empty.display()
        ),
    );
    let capture = std::fs::read(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/marvelmind/hedge-stream-2016.bin"),
    )
    .unwrap();
    // 3274 bytes × 400: about 1.3 MB, twenty 64 KiB reads that cut frames anywhere.
    let large: Vec<u8> = capture
        .iter()
        .copied()
        .cycle()
        .take(capture.len() * 400)
        .collect();
    let dir = scratch_dir("mm-decode");
    let path = dir.join("large.bin");
    std::fs::write(&path, &large).unwrap();
    let output = yardmaster(&["marvelmind", "decode", path.to_str().unwrap(), "--json"]);
    assert!(output.status.success(), "{}", stderr(&output));
    let stdout = String::from_utf8_lossy(&output.stdout);
    let lines: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let (frames, counters) = decode_all(&large);
    assert_eq!(frames.len(), 143 * 400);
    assert_eq!(
        lines.len(),
        frames.len() + 1,
        "every frame, then the totals"
    );
    for (line, frame) in lines.iter().zip(&frames) {
        assert_eq!(line["offset"], frame.stream_offset);
        assert_eq!(line["code"], format!("0x{:04X}", frame.packet.code()));
    }
    let totals = lines.last().unwrap();
    assert_eq!(totals["frames"], counters.frames());
    assert_eq!(totals["crc_errors"], counters.crc_failures);
    assert_eq!(totals["skipped_bytes"], counters.bytes_skipped);
    assert_eq!(totals["by_code"]["0x0001"], 142 * 400);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `marvelmind read --json` on a real pseudo-terminal: once the reader logs its connection, the
/// real capture is written to the port; every frame comes out as a JSON line with its arrival
/// time, then the counts, and the log on stderr is one line per event.
#[test]
fn read_json_prints_every_frame_of_a_live_port_then_the_counts() {
    use std::io::{BufRead, BufReader, Write};
    use std::process::{Command, Stdio};

    use serialport::SerialPort as _;

    const CAPTURE: &[u8] = include_bytes!("../data/marvelmind/hedge-stream-2016.bin");
    let (mut master, slave) = serialport::TTYPort::pair().unwrap();
    let port = slave.name().unwrap();
    drop(slave);
    let mut child = Command::new(env!("CARGO_BIN_EXE_yardmaster"))
        .args([
            "marvelmind",
            "read",
            "--port",
            &port,
            "--duration-s",
            "3",
            "--json",
        ])
        .env_remove("RUST_LOG")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut log = BufReader::new(child.stderr.take().unwrap());
    let mut first = String::new();
    log.read_line(&mut first).unwrap();
    assert!(
        first.contains(" INFO lifecycle: ") && first.contains(&format!("connected to {port}")),
        "{first}"
    );
    master.write_all(CAPTURE).unwrap();
    master.flush().unwrap();
    let output = child.wait_with_output().unwrap();
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut log, &mut rest).unwrap();
    assert!(output.status.success(), "{first}{rest}");
    assert_eq!(rest, "", "nothing but the connection is logged by default");

    let stdout = String::from_utf8(output.stdout).unwrap();
    let lines: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let (frames, _) = decode_all(CAPTURE);
    let (totals, printed) = lines.split_last().unwrap();
    assert_eq!(printed.len(), frames.len());
    for (line, frame) in printed.iter().zip(&frames) {
        assert_eq!(line["offset"], frame.stream_offset);
        assert!(line["t_arrival_s"].as_f64().unwrap() > 0.0, "{line}");
        assert_eq!(
            line.get("position").is_some(),
            frame.packet.hedge_position().is_some()
        );
    }
    assert_eq!(totals["frames"], frames.len());
    assert_eq!(totals["crc_errors"], 0);
    assert_eq!(totals["dropped_chunks"], 0);
}
