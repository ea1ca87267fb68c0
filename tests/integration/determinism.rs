//! A simulated run is a function of its scenario and seed: the same seed gives the same ground truth
//! bit for bit, a different seed changes what the seed controls (the plant's disturbance).

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use crate::common;

use common::run_builtin as run;
use yardmaster::sim::TruthSample;

/// Every bit of every float of the truth, so "equal" means bit for bit.
fn bits(truth: &[TruthSample]) -> Vec<u64> {
    truth
        .iter()
        .flat_map(|t| {
            [
                t.t.t_ns as u64,
                t.pos.edge.index() as u64,
                t.pos.s_mm.to_bits(),
                t.speed_mm_per_s.to_bits(),
                t.accel_mm_per_s2.to_bits(),
                t.xy.x_mm.to_bits(),
                t.xy.y_mm.to_bits(),
                t.heading_rad.to_bits(),
                t.front_heading_rad.to_bits(),
                t.odometer_mm.to_bits(),
            ]
        })
        .collect()
}

#[test]
fn the_same_seed_gives_identical_ground_truth() {
    for scenario in ["default", "tiny-switch"] {
        let a = run(scenario, 7);
        let b = run(scenario, 7);
        assert!(a.report.finished, "{scenario} did not finish");
        assert!(!a.truth.is_empty());
        assert_eq!(bits(&a.truth), bits(&b.truth), "{scenario}");
        assert_eq!(a.events, b.events, "{scenario}");
    }
}

#[test]
fn a_different_seed_changes_the_disturbance_only() {
    let a = run("default", 7);
    let b = run("default", 8);
    assert_ne!(bits(&a.truth), bits(&b.truth));
    // The seed moves the plant, not the plan: the same moves end at the same places.
    assert_eq!(a.report.moves_completed, b.report.moves_completed);
    for (x, y) in a.report.stops.iter().zip(&b.report.stops) {
        assert_eq!(x.target, y.target);
        assert!((x.error_mm - y.error_mm).abs() < 5.0, "{x:?} vs {y:?}");
    }
}
