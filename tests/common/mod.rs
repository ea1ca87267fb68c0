//! What several integration tests share: running a built-in scenario.

use std::sync::Arc;

use yardmaster::plan::builtin_layout;
use yardmaster::runtime::{SimRun, SimRunOptions, Unobserved, run_simulated};
use yardmaster::sim::{BUILTIN_SCENARIOS, Scenario};

/// Runs the built-in scenario `name` with `seed` at 1:32, unobserved.
pub fn run_builtin(name: &str, seed: u64) -> SimRun {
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
    };
    run_simulated(graph, &resolved, &options, &mut Unobserved)
}
