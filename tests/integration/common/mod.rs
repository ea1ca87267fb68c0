//! What several integration tests share: running a built-in scenario, running the binary, a bridge
//! on loopback, the emulated Marvelmind modem on a pseudo-terminal.

pub mod bridge;
pub mod cameras;
pub mod marvelmind;

use std::sync::Arc;

use yardmaster::plan::builtin_layout;
use yardmaster::runtime::{Observer, SimRun, SimRunOptions, Unobserved, run_simulated};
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
    run_builtin_observed(name, seed, marvelmind, camera, &mut Unobserved)
}

/// Runs the built-in scenario `name` with the chosen sensors, `observer` watching.
#[allow(dead_code, reason = "not every test file uses every helper")]
pub fn run_builtin_observed(
    name: &str,
    seed: u64,
    marvelmind: bool,
    camera: Option<yardmaster::runtime::camera::CameraOptions>,
    observer: &mut dyn Observer,
) -> SimRun {
    let mut run = BuiltinRun::new(name, seed);
    run.options.marvelmind = marvelmind;
    run.options.camera = camera;
    run.run(observer)
}

/// A built-in scenario as a run takes it: the plan, the scenario resolved on it, the world, the
/// files' texts (for a recording), and the run's options — virtual time, 1:32, the Marvelmind
/// system on, no cameras, recording nothing — for the test to change before [`Self::run`].
#[allow(dead_code, reason = "not every test file uses every helper")]
pub struct BuiltinRun {
    pub graph: Arc<yardmaster::plan::TrackGraph>,
    pub resolved: yardmaster::sim::ResolvedScenario,
    pub world: World,
    pub sources: yardmaster::runtime::recording::RunSources,
    pub options: SimRunOptions,
}

#[allow(dead_code, reason = "not every test file uses every helper")]
impl BuiltinRun {
    pub fn new(name: &str, seed: u64) -> Self {
        let text = |list: &[(&str, &'static str)], what: &str| {
            list.iter()
                .find(|(n, _)| *n == what)
                .map(|(_, t)| (*t).to_owned())
                .unwrap_or_else(|| panic!("no built-in {what}"))
        };
        let scenario_toml = text(BUILTIN_SCENARIOS, name);
        let scenario = Scenario::parse(name, &scenario_toml).unwrap_or_else(|e| panic!("{e}"));
        let layout_toml = text(yardmaster::plan::BUILTIN_LAYOUTS, &scenario.layout);
        let world_toml = text(BUILTIN_WORLDS, &scenario.world);
        let graph = match builtin_layout(&scenario.layout) {
            Some(Ok(graph)) => Arc::new(graph),
            _ => panic!("scenario {name} names no built-in plan"),
        };
        let resolved = scenario.resolve(&graph).unwrap_or_else(|e| panic!("{e}"));
        let world = World::parse(&scenario.world, &world_toml).unwrap_or_else(|e| panic!("{e}"));
        let options = SimRunOptions {
            seed,
            duration_s: None,
            realtime: false,
            scale: 32.0,
            scenario_name: scenario.name.clone(),
            marvelmind: true,
            camera: None,
            link_cut: None,
            fusion: yardmaster::fusion::FusionConfig::default(),
            record: None,
            stop: None,
            operated: false,
            recordings: None,
        };
        Self {
            graph,
            resolved,
            world,
            sources: yardmaster::runtime::recording::RunSources {
                layout_toml,
                scenario_toml,
                world_toml,
            },
            options,
        }
    }

    pub fn run(&self, observer: &mut dyn Observer) -> SimRun {
        run_simulated(
            Arc::clone(&self.graph),
            &self.resolved,
            &self.world,
            &self.options,
            observer,
        )
        .unwrap_or_else(|e| panic!("{e}"))
    }
}

/// Runs the built binary in the repository's root.
#[allow(dead_code, reason = "not every test file uses every helper")]
pub fn yardmaster(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_yardmaster"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        // The default log, whatever the caller's environment says.
        .env_remove("RUST_LOG")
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

/// An empty scratch folder of the calling test's own, `name` telling it from the others'.
#[allow(dead_code, reason = "not every test file uses every helper")]
pub fn scratch_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("yardmaster-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("cannot make {}: {e}", dir.display()));
    dir
}

/// What a command printed on stderr.
#[allow(dead_code, reason = "not every test file uses every helper")]
pub fn stderr(output: &std::process::Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

/// A bad-input failure: exit status 2, one line on stderr starting `error: `, `words` in it, each
/// cause said once, no panic and no aborted allocation.
#[allow(dead_code, reason = "not every test file uses every helper")]
pub fn assert_input_error(output: &std::process::Output, words: &str) {
    let text = stderr(output);
    assert_eq!(output.status.code(), Some(2), "stderr: {text}");
    assert!(text.starts_with("error: "), "{text}");
    assert_eq!(text.trim_end().lines().count(), 1, "not one line: {text}");
    assert!(text.contains(words), "{text:?} lacks {words:?}");
    assert!(
        !text.contains("panicked") && !text.contains("memory allocation"),
        "{text}"
    );
    let parts: Vec<&str> = text.trim_end().split(": ").collect();
    for (i, part) in parts.iter().enumerate() {
        assert!(
            part.len() < 12 || !parts[i + 1..].contains(part),
            "a cause said twice: {text}"
        );
    }
}
