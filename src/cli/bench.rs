//! `yardmaster bench camera [--frames N] [--res 4k|1080p|540p] [--json] [--write-frames DIR]
//! [--realtime] [--rates 30,25,20,15] [--seconds S] [--decode-scale full|half|quarter]
//! [--decoder zune|turbojpeg]`

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, anyhow};
use clap::{Args, Subcommand};
use serde::Serialize;
use yardmaster::plan::builtin_layout;
use yardmaster::runtime::camera_bench::{
    self, BenchRender, BenchSet, FrameTiming, RealtimeOutcome, bench_decode, bench_pipeline,
    bench_realtime, render_bench_set,
};
use yardmaster::sim::{BUILTIN_SCENARIOS, BUILTIN_WORLDS, Scenario, World};
use yardmaster::stats::metrics::percentile;
use yardmaster::time::MonotonicClock;
use yardmaster::vision::detect::pipeline::Stage;
use yardmaster::vision::jpeg::{DecodeScale, DecoderKind};

use crate::cli::progress::{Progress, Unit};
use crate::cli::{Failure, InputContext};

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// The per-frame camera pipeline on rendered MJPEG frames, one thread; with --realtime both
    /// cameras at a frame rate, as the live run reads them.
    Camera(CameraArgs),
}

#[derive(Debug, Args)]
pub struct CameraArgs {
    /// Frames timed (after the background's training frames).
    #[arg(long, default_value_t = 60)]
    frames: usize,
    /// Frame size.
    #[arg(long, value_enum, default_value_t = Res::R4k)]
    res: Res,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
    /// Also write the timed camera's frames as JPEGs into this folder (for benches/opencv_camera.py).
    #[arg(long)]
    write_frames: Option<PathBuf>,
    /// Run both cameras at the --rates, one pipeline thread each, and report drops and latency.
    #[arg(long)]
    realtime: bool,
    /// Frame rates tried with --realtime, Hz, highest first.
    #[arg(long, value_delimiter = ',', default_values_t = [30.0, 25.0, 20.0, 15.0])]
    rates: Vec<f64>,
    /// Seconds per rate with --realtime.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Decode the frames at this fraction of their size (the pipeline then reads them there). The
    /// turbojpeg decoder scales in its inverse DCT; zune decodes the full frame and averages each
    /// 2×2 or 4×4 block (close to the scaled DCT's image, at the full decode's cost).
    #[arg(long, value_enum, default_value_t = DecodeArg::Full)]
    decode_scale: DecodeArg,
    /// The library that decodes the MJPEG frames: zune (pure Rust, every build) or turbojpeg
    /// (libjpeg-turbo; only in a build with `--features turbojpeg`, refused otherwise). The JSON's
    /// `decode_ms_by_decoder` times the decode alone with every decoder the build has.
    #[arg(long, value_enum, default_value_t = DecoderArg::Zune)]
    decoder: DecoderArg,
    /// Seed of the rendered frames.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

/// The MJPEG decoder on the command line (`bench camera --decoder`, `run --camera-decoder`).
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub(crate) enum DecoderArg {
    /// zune-jpeg, pure Rust: in every build.
    Zune,
    /// libjpeg-turbo: only in a build with the `turbojpeg` feature.
    Turbojpeg,
}

impl DecoderArg {
    /// The decoder, or the input error (exit status 2) of one this build lacks.
    pub(crate) fn kind(self, flag: &str) -> Result<DecoderKind, Failure> {
        let kind = match self {
            DecoderArg::Zune => DecoderKind::Zune,
            DecoderArg::Turbojpeg => DecoderKind::TurboJpeg,
        };
        if kind.is_built() {
            Ok(kind)
        } else {
            Err(Failure::Input(anyhow!(
                "{flag} {kind}: this build has no {kind} decoder; build with `cargo build \
                 --release --features {kind}` (which needs cmake and nasm) or use {flag} zune"
            )))
        }
    }
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum DecodeArg {
    Full,
    Half,
    Quarter,
}

impl DecodeArg {
    fn scale(self) -> DecodeScale {
        match self {
            DecodeArg::Full => DecodeScale::Full,
            DecodeArg::Half => DecodeScale::Half,
            DecodeArg::Quarter => DecodeScale::Quarter,
        }
    }
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum Res {
    #[value(name = "4k")]
    R4k,
    #[value(name = "1080p")]
    R1080p,
    #[value(name = "540p")]
    R540p,
}

impl Res {
    fn scale(self) -> f64 {
        match self {
            Res::R4k => 1.0,
            Res::R1080p => 0.5,
            Res::R540p => 0.25,
        }
    }
}

#[derive(Serialize)]
struct P50 {
    p50: f64,
}

#[derive(Serialize)]
struct P50P95 {
    p50: f64,
    p95: f64,
}

#[derive(Serialize)]
struct RealtimeJson {
    rate_hz: f64,
    frames_offered: u64,
    frames_read: u64,
    dropped: u64,
    latency_ms: Option<P50P95Max>,
}

#[derive(Serialize)]
struct P50P95Max {
    p50: f64,
    p95: f64,
    max: f64,
}

#[derive(Serialize)]
struct CameraBenchJson {
    /// The decoder of `decode_ms`, the pipeline and the real-time runs.
    decoder: &'static str,
    frames: usize,
    width_px: u32,
    height_px: u32,
    jpeg_bytes: P50,
    decode_ms: P50,
    /// The decode alone of the same frames by every decoder this build has, by name.
    decode_ms_by_decoder: std::collections::BTreeMap<&'static str, P50>,
    pipeline_ms: P50P95,
    stages_ms: std::collections::BTreeMap<String, P50P95>,
    /// Pipeline over decode alone (the bound: 1.3).
    pipeline_over_decode: f64,
    fixes_per_frame: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    realtime: Option<Vec<RealtimeJson>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    highest_rate_without_drops_hz: Option<f64>,
}

pub fn run(command: BenchCommand) -> Result<(), Failure> {
    match command {
        BenchCommand::Camera(args) => camera(args),
    }
}

/// The `q`-th percentile (0–100) of unsorted values.
fn pct(values: &[f64], q: f64) -> Option<f64> {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    percentile(&sorted, q / 100.0)
}

/// The `q`-th percentile of nanoseconds, in milliseconds.
fn ms(ns: &[f64], q: f64) -> f64 {
    pct(ns, q).unwrap_or(f64::NAN) / 1e6
}

fn camera(args: CameraArgs) -> Result<(), Failure> {
    if args.frames == 0 {
        return Err(Failure::Input(anyhow!("--frames 0: nothing to time")));
    }
    if args.realtime
        && (args
            .rates
            .iter()
            .any(|r| !(r.is_finite() && *r > 0.0 && *r <= 120.0))
            || !(args.seconds.is_finite() && args.seconds > 0.0))
    {
        return Err(Failure::Input(anyhow!(
            "--rates must be in (0, 120] Hz and --seconds positive"
        )));
    }
    let (name, text) = BUILTIN_SCENARIOS
        .iter()
        .find(|(n, _)| *n == "default")
        .ok_or_else(|| Failure::Other(anyhow!("no built-in default scenario")))?;
    let scenario = Scenario::parse(name, text).map_err(|e| Failure::Other(e.into()))?;
    let graph = Arc::new(
        builtin_layout(&scenario.layout)
            .ok_or_else(|| Failure::Other(anyhow!("no built-in plan {}", scenario.layout)))?
            .map_err(|e| Failure::Other(e.into()))?,
    );
    let (_, world_text) = BUILTIN_WORLDS
        .iter()
        .find(|(n, _)| *n == scenario.world)
        .ok_or_else(|| Failure::Other(anyhow!("no built-in world {}", scenario.world)))?;
    let world = World::parse(&scenario.world, world_text).map_err(|e| Failure::Other(e.into()))?;
    let resolved = scenario
        .resolve(&graph)
        .map_err(|e| Failure::Other(e.into()))?;
    let decoder = args.decoder.kind("--decoder")?;

    let mut progress = Progress::new(
        "bench camera",
        Unit::Items("frames rendered"),
        "rendering frames {bar:30} {pos}/{len} {elapsed}",
    );
    let mut set = render_bench_set(
        &graph,
        &resolved,
        &world,
        &BenchRender {
            scale: args.res.scale(),
            decode: args.decode_scale.scale(),
            decoder,
            frames: args.frames,
            seed: args.seed,
        },
        &mut |done, total| progress.update(done as u64, total as u64, String::new()),
    )
    .map_err(|e| Failure::Other(e.into()))?;
    progress.finish();
    if let Some(dir) = &args.write_frames {
        write_frames(&set, dir)?;
    }
    let report = measure(&mut set, &args, decoder)?;
    if args.json {
        let json = serde_json::to_string(&report)
            .context("cannot write JSON")
            .map_err(Failure::Other)?;
        println!("{json}");
    } else {
        print_table(&report);
    }
    Ok(())
}

fn measure(
    set: &mut BenchSet,
    args: &CameraArgs,
    decoder: DecoderKind,
) -> Result<CameraBenchJson, Failure> {
    let clock = MonotonicClock::start();
    let (Some(camera), Some(frames)) = (
        set.cameras.get_mut(camera_bench::BENCH_CAMERA),
        set.frames.get(camera_bench::BENCH_CAMERA),
    ) else {
        return Err(Failure::Other(anyhow!("the simulated lab has no camera")));
    };
    let decode_scale = set.decode;
    let mut decode_ms_by_decoder = std::collections::BTreeMap::new();
    let mut decode = Vec::new();
    for kind in DecoderKind::built() {
        let ns: Vec<f64> = bench_decode(frames, decode_scale, kind, &clock)
            .map_err(|e| Failure::Other(e.into()))?
            .into_iter()
            .map(|ns| ns as f64)
            .collect();
        decode_ms_by_decoder.insert(kind.name(), P50 { p50: ms(&ns, 50.0) });
        if kind == decoder {
            decode = ns;
        }
    }
    let timings: Vec<FrameTiming> = bench_pipeline(camera, frames, decode_scale, &clock)
        .map_err(|e| Failure::Other(e.into()))?;
    let pipeline: Vec<f64> = timings.iter().map(|t| t.pipeline_ns() as f64).collect();
    let mut stages = std::collections::BTreeMap::new();
    for (slot, stage) in Stage::ALL.iter().enumerate() {
        let ns: Vec<f64> = timings.iter().map(|t| t.stage_ns[slot] as f64).collect();
        stages.insert(
            stage.name().to_owned(),
            P50P95 {
                p50: ms(&ns, 50.0),
                p95: ms(&ns, 95.0),
            },
        );
    }
    let sizes: Vec<f64> = frames.jpegs.iter().map(|j| j.len() as f64).collect();
    let intrinsics = &camera.pipeline.config().model.intrinsics;
    let (width_px, height_px) = (intrinsics.width_px, intrinsics.height_px);
    let mut report = CameraBenchJson {
        decoder: decoder.name(),
        frames: timings.len(),
        width_px,
        height_px,
        jpeg_bytes: P50 {
            p50: pct(&sizes, 50.0).unwrap_or(0.0),
        },
        decode_ms: P50 {
            p50: ms(&decode, 50.0),
        },
        decode_ms_by_decoder,
        pipeline_ms: P50P95 {
            p50: ms(&pipeline, 50.0),
            p95: ms(&pipeline, 95.0),
        },
        stages_ms: stages,
        pipeline_over_decode: ms(&pipeline, 50.0) / ms(&decode, 50.0),
        fixes_per_frame: timings.iter().map(|t| t.fixes as f64).sum::<f64>()
            / timings.len().max(1) as f64,
        realtime: None,
        highest_rate_without_drops_hz: None,
    };
    if args.realtime {
        camera_bench::train(&mut set.cameras, &set.frames).map_err(|e| Failure::Other(e.into()))?;
        let mut outcomes = Vec::new();
        for &rate in &args.rates {
            eprintln!(
                "real time: both cameras at {rate} Hz for {} s",
                args.seconds
            );
            let outcome = bench_realtime(
                &mut set.cameras,
                &set.frames,
                decode_scale,
                rate,
                args.seconds,
            );
            outcomes.push(outcome);
        }
        report.highest_rate_without_drops_hz = outcomes
            .iter()
            .filter(|o| o.dropped == 0)
            .map(|o| o.rate_hz)
            .reduce(f64::max);
        report.realtime = Some(outcomes.iter().map(realtime_json).collect());
    }
    Ok(report)
}

fn realtime_json(outcome: &RealtimeOutcome) -> RealtimeJson {
    let l = &outcome.latency_ms;
    RealtimeJson {
        rate_hz: outcome.rate_hz,
        frames_offered: outcome.frames_offered,
        frames_read: outcome.frames_read,
        dropped: outcome.dropped,
        latency_ms: (!l.is_empty()).then(|| P50P95Max {
            p50: pct(l, 50.0).unwrap_or(f64::NAN),
            p95: pct(l, 95.0).unwrap_or(f64::NAN),
            max: l.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        }),
    }
}

fn write_frames(set: &BenchSet, dir: &PathBuf) -> Result<(), Failure> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create {}", dir.display()))
        .input()?;
    let Some(frames) = set.frames.get(camera_bench::BENCH_CAMERA) else {
        return Ok(());
    };
    let mut index = 0;
    for jpeg in &frames.training_jpegs {
        write(dir, index, jpeg)?;
        index += 1;
    }
    for jpeg in &frames.jpegs {
        write(dir, index, jpeg)?;
        index += 1;
    }
    std::fs::write(
        dir.join("training.txt"),
        format!("{}\n", frames.training.len()),
    )
    .with_context(|| format!("cannot write {}", dir.display()))
    .map_err(Failure::Other)?;
    Ok(())
}

fn write(dir: &std::path::Path, index: usize, jpeg: &[u8]) -> Result<(), Failure> {
    let path = dir.join(format!("frame-{index:05}.jpg"));
    std::fs::write(&path, jpeg)
        .with_context(|| format!("cannot write {}", path.display()))
        .map_err(Failure::Other)
}

fn print_table(report: &CameraBenchJson) {
    println!(
        "{} frames {}x{} MJPEG ({:.0} kB), one thread, decoded by {}",
        report.frames,
        report.width_px,
        report.height_px,
        report.jpeg_bytes.p50 / 1e3,
        report.decoder
    );
    println!("  decode alone   p50 {:8.2} ms", report.decode_ms.p50);
    if report.decode_ms_by_decoder.len() > 1 {
        for (name, figures) in &report.decode_ms_by_decoder {
            println!("    {name:11}  p50 {:8.2} ms", figures.p50);
        }
    }
    println!(
        "  pipeline       p50 {:8.2} ms   p95 {:8.2} ms   ({:.2} x decode)",
        report.pipeline_ms.p50, report.pipeline_ms.p95, report.pipeline_over_decode
    );
    for (name, figures) in &report.stages_ms {
        println!(
            "    {name:11}  p50 {:8.2} ms   p95 {:8.2} ms",
            figures.p50, figures.p95
        );
    }
    println!("  fixes per frame {:.2}", report.fixes_per_frame);
    if let Some(realtime) = &report.realtime {
        for r in realtime {
            let latency = r.latency_ms.as_ref().map_or_else(
                || "no frame read".to_owned(),
                |l| {
                    format!(
                        "latency p50 {:.1} p95 {:.1} max {:.1} ms",
                        l.p50, l.p95, l.max
                    )
                },
            );
            println!(
                "  both cameras at {:5.1} Hz: {} of {} frames read, {} dropped, {latency}",
                r.rate_hz, r.frames_read, r.frames_offered, r.dropped
            );
        }
        match report.highest_rate_without_drops_hz {
            Some(rate) => println!("  highest rate without drops: {rate} Hz"),
            None => println!("  every rate tried dropped frames"),
        }
    }
}
