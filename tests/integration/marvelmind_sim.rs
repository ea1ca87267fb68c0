//! The emulated Marvelmind system end to end: its bytes decode with the live decoder, the run
//! reports the system's figures, and the committed registration of the simulated lab is what the
//! survey gives.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use crate::common;

use yardmaster::plan::builtin_layout;
use yardmaster::sim::marvelmind::sim_survey;
use yardmaster::sim::marvelmind_lab::SIM_REGISTRATION;
use yardmaster::sim::{BUILTIN_WORLDS, World};
use yardmaster::ultrasonic::registration::{Registration, RegistrationKind};

#[test]
fn the_committed_registration_is_the_surveys() {
    let (_, text) = BUILTIN_WORLDS[0];
    let world = World::parse("test-field", text).unwrap();
    let graph = builtin_layout(&world.layout).unwrap().unwrap();
    let fitted = Registration::fit(&sim_survey(&world, &graph), RegistrationKind::Rigid).unwrap();
    assert_eq!(
        fitted.to_toml_string(),
        SIM_REGISTRATION,
        "calibration/sim/marvelmind.toml is stale: run `yardmaster marvelmind register --sim --out calibration/sim/marvelmind.toml --force`"
    );
    assert!(fitted.rms_mm < 15.0, "{}", fitted.rms_mm);
}

#[test]
fn the_default_run_reports_the_marvelmind_system() {
    let run = common::run_builtin("default", 1);
    let m = &run.report.systems["marvelmind"];
    // The published figures (docs/lab.md): ~20 mm mean dynamic error, 60 mm dynamic lateral max
    // for the seed's filtered stream at ~85 Hz; the emulator is built to those.
    assert!(m.rate_hz.unwrap() > 85.0, "{m:?}");
    let lateral = m.lateral_mm.unwrap();
    assert!(lateral.rms < 20.0 && lateral.max < 80.0, "{lateral:?}");
    let along = m.along_track_mm.unwrap();
    assert!(along.p95 < 30.0, "{along:?}");
    assert!(
        m.stationary_mm.is_some(),
        "the scenario dwells long enough for stationary windows"
    );
    let rejected = m.rejected.as_ref().unwrap();
    for reason in ["no_fix", "outside_plate", "jump"] {
        assert!(rejected.contains_key(reason), "{reason}");
    }
    assert!(
        rejected["jump"] > 0,
        "the emulator's jumps and reflections are caught"
    );
}

#[test]
fn without_marvelmind_only_fusion_reports_on_odometry_alone() {
    let run = common::run_builtin_with("tiny-switch", 1, false);
    let systems: Vec<&str> = run.report.systems.keys().map(|s| s.name()).collect();
    assert_eq!(systems, ["fused"]);
    // Dead reckoning from the placement and the wheel speed keeps the fused state on the track.
    let fused = &run.report.systems["fused"];
    assert!(fused.samples > 0);
    assert_eq!(fused.correct_edge, Some(1.0));
}
