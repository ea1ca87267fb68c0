//! What several integration tests share: running a built-in scenario, running the binary, a bridge
//! on loopback, the emulated Marvelmind modem on a pseudo-terminal.

pub mod bridge;
pub mod marvelmind;

use std::sync::Arc;

use yardmaster::plan::builtin_layout;
use yardmaster::runtime::{SimRun, SimRunOptions, Unobserved, run_simulated};
use yardmaster::sim::{BUILTIN_SCENARIOS, BUILTIN_WORLDS, Scenario, World};

/// Runs the built-in scenario `name` with `seed` at 1:32, unobserved, with the Marvelmind system.
#[allow(dead_code, reason = "not every test file uses every helper")]
pub fn run_builtin(name: &str, seed: u64) -> SimRun {
    run_builtin_with(name, seed, true)
}

/// Runs the built-in scenario `name`, with or without the Marvelmind system.
#[allow(dead_code, reason = "not every test file uses every helper")]
pub fn run_builtin_with(name: &str, seed: u64, marvelmind: bool) -> SimRun {
    run_builtin_full(name, seed, marvelmind, None)
}

/// Runs the built-in scenario `name` with the chosen sensors.
#[allow(dead_code, reason = "not every test file uses every helper")]
pub fn run_builtin_full(
    name: &str,
    seed: u64,
    marvelmind: bool,
    camera: Option<yardmaster::runtime::camera::CameraOptions>,
) -> SimRun {
    let Some((_, text)) = BUILTIN_SCENARIOS.iter().find(|(n, _)| *n == name) else {
        panic!("no built-in scenario {name}");
    };
    let scenario = Scenario::parse(name, text).unwrap_or_else(|e| panic!("{e}"));
    let graph = match builtin_layout(&scenario.layout) {
        Some(Ok(graph)) => Arc::new(graph),
        _ => panic!("scenario {name} names no built-in plan"),
    };
    let resolved = scenario.resolve(&graph).unwrap_or_else(|e| panic!("{e}"));
    let options = SimRunOptions {
        seed,
        duration_s: None,
        realtime: false,
        scale: 32.0,
        scenario_name: scenario.name.clone(),
        marvelmind,
        camera,
        link_cut: None,
        fusion: yardmaster::fusion::FusionConfig::default(),
        record: None,
        stop: None,
    };
    let (_, world_text) = BUILTIN_WORLDS
        .iter()
        .find(|(n, _)| *n == scenario.world)
        .unwrap_or_else(|| panic!("no world {}", scenario.world));
    let world = World::parse(&scenario.world, world_text).unwrap_or_else(|e| panic!("{e}"));
    run_simulated(graph, &resolved, &world, &options, &mut Unobserved)
        .unwrap_or_else(|e| panic!("{e}"))
}

/// Runs the built binary in the repository's root.
#[allow(dead_code, reason = "not every test file uses every helper")]
pub fn yardmaster(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_yardmaster"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap_or_else(|e| panic!("cannot run yardmaster: {e}"))
}

/// The JSON a successful command printed.
#[allow(dead_code, reason = "not every test file uses every helper")]
pub fn stdout_json(output: &std::process::Output) -> serde_json::Value {
    assert!(
        output.status.success(),
        "failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).unwrap_or_else(|e| panic!("not JSON: {e}"))
}
