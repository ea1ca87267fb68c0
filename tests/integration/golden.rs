//! Golden run reports: a seeded run's report is pinned as an insta snapshot
//! (tests/integration/snapshots/), so any change to the plan, the scenarios or the simulated yard
//! shows up as a reviewed diff. Update with `INSTA_UPDATE=always cargo test --test integration
//! golden::` (TESTING.md).

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use crate::common;

use yardmaster::plan::builtin_layout;
use yardmaster::stats::report::{RunReport, WallFigures};

fn report(name: &str, seed: u64) -> RunReport {
    let mut report = common::run_builtin(name, seed).report;
    report.wall = WallFigures::default(); // the one part that is not reproducible
    report
}

#[test]
fn default_scenario_report() {
    insta::assert_json_snapshot!(report("default", 1));
}

#[test]
fn tiny_switch_report() {
    insta::assert_json_snapshot!(report("tiny-switch", 1));
}

#[test]
fn test_field_summary() {
    insta::assert_json_snapshot!(builtin_layout("test-field").unwrap().unwrap().summary());
}
