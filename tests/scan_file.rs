//! `layout/scans/test-field.csv`, the synthetic scan of the test field, against its generator
//! (`yardmaster::plan::scan::test_field_scan_csv`). `YARDMASTER_WRITE_SCAN=1 cargo test --test
//! scan_file` rewrites the file first; without it the test only compares.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::path::Path;

use yardmaster::plan::builtin_layout;
use yardmaster::plan::scan::{parse_scan_csv, test_field_scan_csv};

/// Set to 1 to rewrite the shipped scan from the generator.
const WRITE_VAR: &str = "YARDMASTER_WRITE_SCAN";

#[test]
fn shipped_scan_matches_its_generator() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("layout/scans/test-field.csv");
    let graph = builtin_layout("test-field").unwrap().unwrap();
    let expected = test_field_scan_csv(&graph);
    if std::env::var(WRITE_VAR).is_ok_and(|v| v == "1") {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, &expected).unwrap();
    }
    let shipped = std::fs::read_to_string(&path).unwrap();
    let (expected_scan, shipped_scan) = (
        parse_scan_csv(&expected).unwrap(),
        parse_scan_csv(&shipped).unwrap(),
    );
    assert_eq!(
        expected_scan.points.len(),
        shipped_scan.points.len(),
        "{} is stale: run `{WRITE_VAR}=1 cargo test --test scan_file`",
        path.display()
    );
    for (a, b) in expected_scan.points.iter().zip(&shipped_scan.points) {
        assert!(
            (a.x_mm - b.x_mm).abs() <= 2e-3
                && (a.y_mm - b.y_mm).abs() <= 2e-3
                && (a.z_mm - b.z_mm).abs() <= 2e-3,
            "{} is stale at {b:?} (expected {a:?}): run `{WRITE_VAR}=1 cargo test --test scan_file`",
            path.display()
        );
    }
}
