//! The root crate's integration tests as one binary: one crate to compile and one executable to link
//! against the library instead of one per file, and the tests of every module share the test
//! threads. Each module is what a file of tests/ used to be; `common` is what several share. Run one
//! module with `cargo test --test integration <module>::`, e.g. `cargo test --test integration
//! golden::`.
//!
//! tests/scan_file.rs stays a binary of its own: the shipped scan's header and the generator's
//! messages name its command, `YARDMASTER_WRITE_SCAN=1 cargo test --test scan_file`.

// Each file that declared `mod common;` allowed this for its whole crate, the helpers included.
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
mod common;

mod camera_hardware;
mod camera_run;
mod cameras;
mod capture;
mod cli;
mod closed_loop_tcp;
mod damaged_images;
mod determinism;
mod estop_cli;
mod foxglove_scene;
mod fuzz_corpus;
mod golden;
#[cfg(feature = "gui")]
mod gui;
#[cfg(feature = "gui")]
mod gui_comparison;
#[cfg(feature = "gui")]
mod gui_replay;
#[cfg(feature = "gui")]
mod gui_views;
mod lab_check;
mod layers;
mod live_lab;
mod marvelmind_capture;
mod marvelmind_cli;
mod marvelmind_sim;
mod plan_errors;
mod recording;
mod report_json;
mod run_end;
mod serial_pty;
mod test_field;
