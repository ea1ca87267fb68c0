//! The GUI's replay on a 10-minute recording (issue #18's budget: a seek within 200 ms): the
//! `repeated` scenario's shuttles four times over, run simulated for 600 s with the Marvelmind
//! system and no cameras, recorded; then the index built once (timed on the wall clock, printed)
//! and 1000 seeded random seeks (`snapshot_at`, the player's work after a seek) timed one by one,
//! their median, 95th percentile and maximum printed; criterion times a seek and a 20× playing
//! step (`snapshot_after` one second on) as well.
//!
//! `cargo bench --bench gui_replay`

use std::hint::black_box;
use std::path::PathBuf;
use std::sync::Arc;

use criterion::{Criterion, criterion_group, criterion_main};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use yardmaster::gui::replay::{ReplayIndex, open_replay};
use yardmaster::io::files::Overwrite;
use yardmaster::plan::builtin_layout;
use yardmaster::runtime::recording::{RecordOptions, RunSources};
use yardmaster::runtime::{SimRunOptions, Unobserved, run_simulated};
use yardmaster::sim::{BUILTIN_SCENARIOS, BUILTIN_WORLDS, Scenario, World};
use yardmaster::time::{Clock, Duration, MonotonicClock, Timestamp};

/// The recording's length on the run clock, s.
const RECORDING_S: f64 = 600.0;
/// How many times the `repeated` scenario's moves are run over (each round takes 195 s).
const ROUNDS: usize = 4;
const SEEKS: usize = 1000;

fn builtin(list: &[(&'static str, &'static str)], name: &str) -> String {
    match list.iter().find(|(n, _)| *n == name) {
        Some((_, text)) => (*text).to_owned(),
        None => panic!("no built-in {name}"),
    }
}

/// The `repeated` scenario with its moves (which end where they start) `ROUNDS` times over.
fn long_scenario() -> String {
    let text = builtin(BUILTIN_SCENARIOS, "repeated");
    let Some(first_move) = text.find("\n[[move]]") else {
        panic!("the repeated scenario has no moves");
    };
    let (head, moves) = text.split_at(first_move);
    let moves = format!("{}\n", moves.trim_end());
    format!("{head}{}", moves.repeat(ROUNDS))
}

/// Runs and records the 10-minute run; the recording's path.
fn record() -> PathBuf {
    let path = std::env::temp_dir().join(format!(
        "yardmaster-gui-replay-bench-{}.mcap",
        std::process::id()
    ));
    let scenario_toml = long_scenario();
    let scenario = match Scenario::parse("repeated-long", &scenario_toml) {
        Ok(scenario) => scenario,
        Err(e) => panic!("{e}"),
    };
    let graph = match builtin_layout(&scenario.layout) {
        Some(Ok(graph)) => Arc::new(graph),
        _ => panic!("no built-in plan {}", scenario.layout),
    };
    let resolved = match scenario.resolve(&graph) {
        Ok(resolved) => resolved,
        Err(e) => panic!("{e}"),
    };
    let world_toml = builtin(BUILTIN_WORLDS, &scenario.world);
    let world = match World::parse(&scenario.world, &world_toml) {
        Ok(world) => world,
        Err(e) => panic!("{e}"),
    };
    let options = SimRunOptions {
        seed: 1,
        duration_s: Some(RECORDING_S),
        realtime: false,
        scale: 32.0,
        scenario_name: scenario.name.clone(),
        marvelmind: true,
        camera: None,
        link_cut: None,
        fusion: yardmaster::fusion::FusionConfig::default(),
        record: Some(RecordOptions {
            path: path.clone(),
            overwrite: Overwrite::Replace,
            sources: RunSources {
                layout_toml: builtin(yardmaster::plan::BUILTIN_LAYOUTS, &scenario.layout),
                scenario_toml,
                world_toml,
            },
            frames_every: 0,
        }),
        stop: None,
        operated: false,
        recordings: None,
    };
    let clock = MonotonicClock::start();
    if let Err(e) = run_simulated(graph, &resolved, &world, &options, &mut Unobserved) {
        panic!("{e}");
    }
    let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
    println!(
        "recorded {:.0} s of the run in {:.1} s: {:.1} MB",
        RECORDING_S,
        clock.now().as_secs_f64(),
        bytes as f64 / 1e6
    );
    path
}

/// The `q`-quantile of sorted `ns`, in ms.
fn quantile_ms(sorted_ns: &[i64], q: f64) -> f64 {
    let i = ((sorted_ns.len() - 1) as f64 * q).round() as usize;
    sorted_ns[i] as f64 / 1e6
}

fn index_and_seek(c: &mut Criterion) {
    let path = record();
    let clock = MonotonicClock::start();
    let index: ReplayIndex = match open_replay(&path) {
        Ok(index) => index,
        Err(e) => panic!("{e}"),
    };
    let built = clock.now();
    println!(
        "index: {:.0} s of recording, {} messages, {} fused states, {} events, built in {:.2} s",
        index.duration().as_secs_f64(),
        index.messages(),
        index.fused_states(),
        index.events().len(),
        built.as_secs_f64()
    );
    let mut rng = ChaCha8Rng::seed_from_u64(18);
    let end_ns = index.end().t_ns;
    let mut seek_ns: Vec<i64> = (0..SEEKS)
        .map(|_| {
            let t = Timestamp::from_ns(rng.random_range(0..=end_ns));
            let before = clock.now();
            black_box(index.snapshot_at(t));
            (clock.now() - before).ns
        })
        .collect();
    seek_ns.sort_unstable();
    println!(
        "seek ({SEEKS} random, snapshot_at): p50 {:.3} ms, p95 {:.3} ms, max {:.3} ms",
        quantile_ms(&seek_ns, 0.5),
        quantile_ms(&seek_ns, 0.95),
        quantile_ms(&seek_ns, 1.0)
    );
    let _ = std::fs::remove_file(&path);

    c.bench_function("gui_replay seek (10-minute recording)", |b| {
        b.iter(|| {
            let t = Timestamp::from_ns(rng.random_range(0..=end_ns));
            black_box(index.snapshot_at(t))
        });
    });
    let second = Duration::from_ms(1000);
    c.bench_function("gui_replay 20x step (1 s on)", |b| {
        b.iter(|| {
            let t = Timestamp::from_ns(rng.random_range(second.ns..=end_ns));
            black_box(index.snapshot_after(t, t - second, None))
        });
    });
}

criterion_group!(benches, index_and_seek);
criterion_main!(benches);
