//! The still-image reader through the binary: a decompression bomb refused in bounded memory (the
//! binary run under `ulimit -v`), damaged JPEGs skipped and listed by `calibrate intrinsics` and
//! refused by `stitch homography`, images read by their content whatever their names, and a
//! homography between unrelated images refused by its quality gate.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::path::{Path, PathBuf};
use std::process::Output;

use crate::common;
use common::{assert_input_error, scratch_dir, stderr, stdout_json, yardmaster};

const OPENCV: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/opencv");

/// The binary under a 1 GB address-space limit: an allocation for a 20000×20000 RGB image
/// (1.2 GB) would abort it.
fn yardmaster_within_1_gb(args: &[&str]) -> Output {
    let mut script = String::from("ulimit -v 1000000; exec \"$0\"");
    for i in 1..=args.len() {
        script.push_str(&format!(" \"${i}\""));
    }
    std::process::Command::new("sh")
        .arg("-c")
        .arg(script)
        .arg(env!("CARGO_BIN_EXE_yardmaster"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap()
}

#[test]
fn a_decompression_bomb_is_refused_in_bounded_memory() {
    let dir = scratch_dir("images-bomb");
    let bomb = dir.join("bomb.png");
    std::fs::write(
        &bomb,
        yardmaster::fuzzing::png_header_claiming(20_000, 20_000),
    )
    .unwrap();
    let bomb = bomb.to_str().unwrap();
    let claims = "the PNG header claims 20000×20000 px; an image read has at most 16384 px a side \
                  and 33554432 px in all";
    let stitch = yardmaster_within_1_gb(&["stitch", "homography", bomb, bomb]);
    assert_input_error(&stitch, &format!("cannot read the image {bomb}: {claims}"));
    // A command over many images names it, leaves it out, and has nothing left.
    let calibrate = yardmaster_within_1_gb(&[
        "calibrate",
        "intrinsics",
        "--board",
        "9x6",
        "--square-mm",
        "25",
        bomb,
    ]);
    let text = stderr(&calibrate);
    assert_eq!(calibrate.status.code(), Some(2), "{text}");
    assert!(
        text.contains(&format!("cannot read the image {bomb}: {claims}; left out")),
        "{text}"
    );
    assert!(
        text.contains("error: none of the 1 images given could be read"),
        "{text}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// left01.jpg cut in half, and with one bit flipped in its entropy-coded data (the first flip from a
/// third of the way in that breaks the code stream: one that only changes a coefficient's value
/// is a valid JPEG, which no reader can refuse).
fn damaged_jpegs(dir: &Path) -> [PathBuf; 2] {
    let jpeg = std::fs::read(format!("{OPENCV}/left01.jpg")).unwrap();
    let half = dir.join("left01-half.jpg");
    std::fs::write(&half, &jpeg[..jpeg.len() / 2]).unwrap();
    let flipped = yardmaster::fuzzing::flip_breaking_the_code_stream(&jpeg);
    assert_ne!(flipped, jpeg);
    let flipped_path = dir.join("left01-flipped.jpg");
    std::fs::write(&flipped_path, flipped).unwrap();
    [half, flipped_path]
}

#[test]
fn damaged_jpegs_are_left_out_by_calibrate_and_refused_by_stitch() {
    let dir = scratch_dir("images-damaged");
    let damaged = damaged_jpegs(&dir);
    let out = dir.join("left.toml");
    let mut args: Vec<String> = [
        "calibrate",
        "intrinsics",
        "--board",
        "9x6",
        "--square-mm",
        "25",
        "--json",
        "--out",
        out.to_str().unwrap(),
    ]
    .iter()
    .map(|s| (*s).to_owned())
    .collect();
    args.extend(
        [1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 12, 13, 14]
            .iter()
            .map(|i| format!("{OPENCV}/left{i:02}.jpg")),
    );
    args.extend(damaged.iter().map(|p| p.display().to_string()));
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    let output = yardmaster(&refs);
    let json = stdout_json(&output);
    assert_eq!(json["images_used"], 13, "{json}");
    let left_out = json["left_out"].as_array().unwrap();
    assert_eq!(left_out.len(), 2, "{json}");
    for (entry, path) in left_out.iter().zip(&damaged) {
        assert_eq!(entry["image"], path.display().to_string());
        let reason = entry["reason"].as_str().unwrap();
        assert!(
            reason.starts_with(&format!(
                "cannot read the image {}: damaged or unsupported JPEG: JPEG decoder: ",
                path.display()
            )),
            "{reason}"
        );
    }
    let text = stderr(&output);
    for path in &damaged {
        assert!(
            text.contains(&format!("{}: damaged", path.display())),
            "{text}"
        );
    }
    // A fixed pair cannot leave one out.
    for path in &damaged {
        let stitch = yardmaster(&[
            "stitch",
            "homography",
            path.to_str().unwrap(),
            &format!("{OPENCV}/left02.jpg"),
        ]);
        assert_input_error(
            &stitch,
            &format!(
                "cannot read the image {}: damaged or unsupported JPEG: JPEG decoder: ",
                path.display()
            ),
        );
    }
    // Written once, the calibration is not replaced without --force.
    let again = yardmaster(&refs);
    assert_eq!(again.status.code(), Some(2));
    assert!(
        stderr(&again).trim_end().ends_with(&format!(
            "error: {} exists; --force replaces it",
            out.display()
        )),
        "{}",
        stderr(&again)
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn images_are_read_by_content_whatever_their_names_in_every_format() {
    let dir = scratch_dir("images-content");
    let graf1 = image::open(format!("{OPENCV}/graf1.png")).unwrap();
    let graf3 = image::open(format!("{OPENCV}/graf3.png")).unwrap();
    // A PNG named .jpg.
    let misnamed = dir.join("graf1.jpg");
    std::fs::copy(format!("{OPENCV}/graf1.png"), &misnamed).unwrap();
    let pgm = dir.join("graf3.pgm");
    graf3.to_luma8().save(&pgm).unwrap();
    let bmp = dir.join("graf1.bmp");
    graf1.to_luma8().save(&bmp).unwrap();
    let tiff = dir.join("graf3.tif");
    graf3.to_luma8().save(&tiff).unwrap();
    for (a, b) in [(&misnamed, &pgm), (&bmp, &tiff)] {
        let json = stdout_json(&yardmaster(&[
            "stitch",
            "homography",
            a.to_str().unwrap(),
            b.to_str().unwrap(),
            "--json",
        ]));
        assert!(json["inliers"].as_u64().unwrap() >= 40, "{json}");
    }
    // Not an image at all, whatever its name.
    let text = dir.join("notes.png");
    std::fs::write(&text, "not an image\n").unwrap();
    assert_input_error(
        &yardmaster(&[
            "stitch",
            "homography",
            text.to_str().unwrap(),
            bmp.to_str().unwrap(),
        ]),
        "not an image read here (PNG, JPEG, PGM/PPM, BMP or TIFF, recognised by their first bytes)",
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn unrelated_images_give_no_homography_unless_forced() {
    let a = format!("{OPENCV}/graf1.png");
    let b = format!("{OPENCV}/left01.jpg");
    let output = yardmaster(&["stitch", "homography", &a, &b]);
    assert_input_error(&output, &format!("{a} and {b}: no overlap homography: "));
    assert!(stderr(&output).contains("an overlap homography needs"));
    let forced = yardmaster(&["stitch", "homography", &a, &b, "--force", "--json"]);
    let json = stdout_json(&forced);
    assert!(
        !json["gate_failures"].as_array().unwrap().is_empty(),
        "{json}"
    );
}
