//! Replays every committed fuzz corpus (fuzz/corpus/<target>/) through its target's body, so the
//! corpora run as plain tests on stable Rust.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::path::Path;

use yardmaster::fuzzing;

type Target = fn(&[u8]) -> bool;

const TARGETS: &[(&str, Target)] = &[
    ("plan_parse", fuzzing::plan_parse),
    ("scenario_parse", fuzzing::scenario_parse),
    ("lab_config_parse", fuzzing::lab_config_parse),
    ("world_parse", fuzzing::world_parse),
    ("marvelmind_decode", fuzzing::marvelmind_decode),
    ("opencv_yaml_parse", fuzzing::opencv_yaml_parse),
    ("calibration_toml_parse", fuzzing::calibration_toml_parse),
    ("mjpeg_headers", fuzzing::mjpeg_headers),
    ("image_decode", fuzzing::image_decode),
    ("link_frames", firmware_bridge::link::fuzz_one),
    ("arduino_lines", firmware_bridge::arduino::fuzz_one),
    ("recording_read", yardmaster::io::recording::fuzz_recording),
    ("scan_parse", yardmaster::plan::scan::fuzz_scan),
    ("registration_parse", fuzzing::registration_parse),
    ("frame_stream", yardmaster::hardware::frame_stream::fuzz_one),
];

#[test]
fn every_corpus_input_runs_without_panicking() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus");
    for (name, target) in TARGETS {
        let dir = root.join(name);
        let mut inputs: Vec<_> = std::fs::read_dir(&dir)
            .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
            .map(|e| e.unwrap().path())
            .collect();
        inputs.sort();
        assert!(!inputs.is_empty(), "{name} has an empty corpus");
        let accepted = inputs
            .iter()
            .filter(|p| target(&std::fs::read(p).unwrap()))
            .count();
        // Each corpus holds valid seeds as well as broken ones.
        assert!(accepted > 0, "{name}: no input of the corpus is accepted");
    }
}

#[test]
fn the_image_corpus_is_what_its_generator_makes() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus/image_decode");
    let write = std::env::var_os("YARDMASTER_WRITE_IMAGE_CORPUS").is_some();
    for (name, bytes, decodes) in fuzzing::image_decode_corpus() {
        let path = dir.join(name);
        if write {
            std::fs::create_dir_all(&dir).unwrap();
            std::fs::write(&path, &bytes).unwrap();
        }
        assert_eq!(
            std::fs::read(&path).unwrap(),
            bytes,
            "{name} differs: YARDMASTER_WRITE_IMAGE_CORPUS=1 rewrites the corpus"
        );
        assert_eq!(fuzzing::image_decode(&bytes), decodes, "{name}");
    }
}
