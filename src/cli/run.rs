//! `yardmaster run [--scenario FILE] [--seed N] [--duration-s S] [--realtime] [--json] [--record FILE.mcap]`
//! and `yardmaster run --lab lab.toml [--duration-s S] [--record FILE.mcap]`

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, anyhow};
use clap::Args;
use yardmaster::runtime::camera::{CameraMode, CameraOptions, DEFAULT_CAMERA_RATE_HZ};

use crate::cli::bench::DecoderArg;
use crate::cli::progress::{Progress, Unit};
use crate::cli::{Failure, InputContext};
use firmware_bridge::logging::LIFECYCLE;
use tracing::{info, warn};
use yardmaster::config::{DEFAULT_SCALE, plausible};
use yardmaster::fusion::FusionConfig;
use yardmaster::io::files::{FileError, Overwrite};
use yardmaster::io::lab_files::LabSource;
use yardmaster::io::scenario_files::ScenarioSource;
use yardmaster::orders::{PlanConfig, check_scenario};
use yardmaster::plan::TrackGraph;
use yardmaster::runtime::live::{LiveController, LiveEvent, OrderReply};
use yardmaster::runtime::live_sensors::MarvelmindEvent;
use yardmaster::runtime::recording::{RecordOptions, RunRecorder, RunSources};
use yardmaster::runtime::{
    Observer, RunError, RuntimeSnapshot, SetupStep, SimRunOptions, run_simulated,
};
use yardmaster::sim::marvelmind::Family;
use yardmaster::sim::{ResolvedScenario, Scenario, World, YardEvent};
use yardmaster::source::BadValue;
use yardmaster::stats::report::{RunEnd, RunReport};
use yardmaster::time::Duration;

/// The seed of a run when none is given.
pub(super) const DEFAULT_SEED: u64 = 1;

#[derive(Debug, Args)]
pub struct RunArgs {
    /// Scenario file, or the name of a built-in scenario (default, stationary, repeated, tiny-straight,
    /// tiny-switch).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Seed of the simulation's random sources.
    #[arg(long, default_value_t = DEFAULT_SEED)]
    seed: u64,
    /// Stop after this many simulated seconds even if moves remain.
    #[arg(long, allow_negative_numbers = true)]
    duration_s: Option<f64>,
    /// Keep pace with the wall clock instead of running as fast as possible.
    #[arg(long)]
    realtime: bool,
    /// Run the real lab described by this set-up instead of the simulated yard.
    #[arg(long)]
    lab: Option<PathBuf>,
    /// Print the run report as one JSON object on stdout (docs/run-json.md).
    #[arg(long)]
    json: bool,
    /// Leave the emulated Marvelmind system out.
    #[arg(long)]
    no_marvelmind: bool,
    /// The packet family the emulated Marvelmind system streams (default: the world file's).
    #[arg(long, value_enum)]
    marvelmind_family: Option<FamilyArg>,
    /// Leave the rendered ceiling cameras out.
    #[arg(long)]
    no_camera: bool,
    /// Where the camera pipeline looks: each camera's frame, the stitched panorama (the seed's
    /// way), or both (reported as `camera` and `camera_stitched`).
    #[arg(long, value_enum, default_value_t = CameraModeArg::PerCamera)]
    camera_mode: CameraModeArg,
    /// Resolution of the rendered camera frames.
    #[arg(long, value_enum, default_value_t = CameraResArg::R540p)]
    camera_res: CameraResArg,
    /// Frame rate of the rendered cameras, Hz.
    #[arg(long, default_value_t = DEFAULT_CAMERA_RATE_HZ)]
    camera_rate_hz: f64,
    /// Send every rendered frame through MJPEG encoding and decoding, as a webcam delivers it.
    #[arg(long)]
    camera_mjpeg: bool,
    /// With --camera-mjpeg, the library that decodes the frames: zune (pure Rust, every build) or
    /// turbojpeg (only in a build with `--features turbojpeg`, refused otherwise). A replay decodes
    /// with zune.
    #[arg(long, value_enum, default_value_t = DecoderArg::Zune, requires = "camera_mjpeg")]
    camera_decoder: DecoderArg,
    /// Fusion ignores the interlocking's switch positions: every leg of a switch is equally likely
    /// until the sensors tell them apart.
    #[arg(long)]
    no_switch_prior: bool,
    /// Record the run to this MCAP file (replay a simulated run's with `yardmaster replay`);
    /// Ctrl-C or SIGTERM ends the run early and finishes the file. A live run (--lab) always
    /// records: without this flag to recordings/live-NNN.mcap beside lab.toml.
    #[arg(long, value_name = "FILE.mcap")]
    record: Option<PathBuf>,
    /// With --record and --camera-mjpeg, record the cameras' frames (the JPEG as delivered) every
    /// N-th frame time; 0 records none [default: 1].
    #[arg(long, value_name = "N", requires_all = ["record", "camera_mjpeg"])]
    record_frames_every: Option<u32>,
    /// Replace an existing --record file.
    #[arg(long)]
    force: bool,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum CameraModeArg {
    PerCamera,
    Stitched,
    Both,
}

/// Frame sizes of the cameras' 3840×2160 sensor.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub(super) enum CameraResArg {
    /// 3840×2160, full size.
    #[value(name = "4k")]
    R4k,
    /// 1920×1080.
    #[value(name = "1080p")]
    R1080p,
    /// 960×540, the default: the run stays quick.
    #[value(name = "540p")]
    R540p,
    /// 480×270.
    #[value(name = "270p")]
    R270p,
}

impl CameraResArg {
    pub(super) fn scale(self) -> f64 {
        match self {
            CameraResArg::R4k => 1.0,
            CameraResArg::R1080p => 0.5,
            CameraResArg::R540p => 0.25,
            CameraResArg::R270p => 0.125,
        }
    }
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum FamilyArg {
    /// 0x0081/0x0085 with Unix-ms timestamps (firmware v7.200 and later).
    Realtime,
    /// 0x0011/0x0005 with hedge-local timestamps.
    Old,
}

pub fn run(args: RunArgs) -> Result<(), Failure> {
    if let Some(d) = args.duration_s {
        BadValue::positive_within("--duration-s", d, plausible::RUN_DURATION_S).input()?;
    }
    if !(args.camera_rate_hz.is_finite()
        && args.camera_rate_hz > 0.0
        && args.camera_rate_hz <= 100.0)
    {
        return Err(Failure::Input(anyhow!(
            "--camera-rate-hz {}: must be more than 0 and at most 100 (the truth's rate)",
            args.camera_rate_hz
        )));
    }
    if let Some(lab) = &args.lab {
        return run_lab(
            lab,
            args.duration_s,
            args.record.as_deref(),
            Overwrite::when(args.force),
        );
    }
    let Simulated {
        graph,
        layout_toml,
        mut world,
        world_toml,
        scenario,
        scenario_toml,
        resolved,
    } = Simulated::load(args.scenario.as_deref())?;
    if let Some(family) = args.marvelmind_family {
        world.marvelmind.emulator.family = match family {
            FamilyArg::Realtime => Family::Realtime,
            FamilyArg::Old => Family::Old,
        };
    }
    let options = SimRunOptions {
        seed: args.seed,
        duration_s: args.duration_s,
        realtime: args.realtime,
        scale: DEFAULT_SCALE,
        scenario_name: scenario.name.clone(),
        marvelmind: !args.no_marvelmind,
        fusion: FusionConfig {
            use_switch_prior: !args.no_switch_prior,
            ..FusionConfig::default()
        },
        camera: (!args.no_camera).then_some(CameraOptions {
            mode: match args.camera_mode {
                CameraModeArg::PerCamera => CameraMode::PerCamera,
                CameraModeArg::Stitched => CameraMode::Stitched,
                CameraModeArg::Both => CameraMode::Both,
            },
            scale: args.camera_res.scale(),
            rate_hz: args.camera_rate_hz,
            mjpeg: args.camera_mjpeg,
            decoder: args.camera_decoder.kind("--camera-decoder")?,
        }),
        link_cut: None,
        record: args.record.clone().map(|path| RecordOptions {
            path,
            overwrite: Overwrite::when(args.force),
            sources: RunSources {
                layout_toml,
                scenario_toml,
                world_toml,
            },
            frames_every: args.record_frames_every.unwrap_or(1),
        }),
        stop: None,
        operated: false,
        recordings: None,
    };
    let mut options = options;
    options.stop = Some(stop_on_signal().map_err(Failure::Other)?);
    let mut progress = RunProgress::new(resolved.locos.iter().map(|l| l.moves.len()).sum());
    let outcome = run_simulated(
        Arc::clone(&graph),
        &resolved,
        &world,
        &options,
        &mut progress,
    )
    .map_err(|e| match &e {
        // Its cause said once: the message already holds the file's.
        RunError::Recording(recording) if recording.is_input() => Failure::Input(anyhow!("{e}")),
        _ => Failure::Other(e.into()),
    })?;
    progress.finish();
    if let Some(path) = &args.record {
        eprintln!("recorded {}", path.display());
    }
    if args.json {
        let json = serde_json::to_string(&outcome.report)
            .context("cannot write JSON")
            .map_err(Failure::Other)?;
        println!("{json}");
    } else {
        print!("{}", summary_table(&outcome.report, &world));
    }
    match outcome.report.ended_by {
        Some(end) if !end.as_asked() => Err(Failure::Unfinished(anyhow!(
            "the run did not finish: {} ({} of {} moves ran{})",
            end.describe(),
            outcome.report.moves_completed,
            outcome.report.moves_planned,
            match outcome.report.refusals.len() {
                0 => String::new(),
                n => format!(", {n} refusals in the report"),
            }
        ))),
        _ => Ok(()),
    }
}

/// A simulated yard's files, read and checked: its plan, world and scenario, resolved on the plan.
pub(super) struct Simulated {
    pub graph: Arc<TrackGraph>,
    pub layout_toml: String,
    pub world: World,
    pub world_toml: String,
    pub scenario: Scenario,
    pub scenario_toml: String,
    pub resolved: ResolvedScenario,
}

impl Simulated {
    /// The scenario at `path`, or the built-in default one.
    pub fn load(path: Option<&Path>) -> Result<Self, Failure> {
        let source = ScenarioSource::load(path).input()?;
        let (graph, layout_toml) = source.plan().input()?;
        let graph = Arc::new(graph);
        let (world, world_toml) = source.world().input()?;
        let ScenarioSource {
            scenario,
            toml: scenario_toml,
            ..
        } = source;
        let resolved = scenario.resolve(&graph).input()?;
        check_scenario(&graph, &resolved, &PlanConfig::default()).input()?;
        Ok(Self {
            graph,
            layout_toml,
            world,
            world_toml,
            scenario,
            scenario_toml,
            resolved,
        })
    }
}

/// A flag set when the process gets SIGINT (Ctrl-C) or SIGTERM, watched by a thread of its own.
pub(super) fn stop_on_signal() -> anyhow::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_io()
        .build()
        .context("cannot start the signal watcher")?;
    // Registered here, before the run starts, so a signal from the first instant is caught.
    let mut terminate = runtime
        .block_on(async {
            tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        })
        .context("cannot watch SIGTERM")?;
    let mut interrupt = runtime
        .block_on(async {
            tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())
        })
        .context("cannot watch SIGINT")?;
    std::thread::Builder::new()
        .name("signals".to_owned())
        .spawn(move || {
            runtime.block_on(async {
                tokio::select! {
                    _ = terminate.recv() => {}
                    _ = interrupt.recv() => {}
                }
            });
            flag.store(true, Ordering::Relaxed);
        })
        .context("cannot start the signal watcher")?;
    Ok(stop)
}

/// The live lab: the controller with a link to every locomotive's bridge, taking orders on its
/// control port (`yardmaster order --lab`), fusing the Marvelmind stream, until `duration_s` or
/// until SIGINT/SIGTERM; recorded to `record` or to recordings/live-NNN.mcap beside lab.toml. The
/// set-up's camera calibration is checked and reported (the live cameras are not wired yet).
fn run_lab(
    path: &Path,
    duration_s: Option<f64>,
    record: Option<&Path>,
    overwrite: Overwrite,
) -> Result<(), Failure> {
    // A recording the user named and would lose is refused before the lab starts; one that fails
    // later is reported and the run goes on.
    if let Some(file) = record
        && overwrite == Overwrite::Refuse
        && file.symlink_metadata().is_ok()
    {
        return Err(FileError::Exists {
            path: file.to_path_buf(),
        }
        .into());
    }
    let source = LabSource::load(path).input()?;
    let lab = &source.lab;
    let graph = Arc::clone(&source.graph);
    let cameras = if lab.cameras.is_empty() {
        "no ceiling camera ([[camera]] in lab.toml)".to_owned()
    } else {
        let names: Vec<String> = lab
            .cameras
            .iter()
            .map(|c| {
                format!(
                    "{} ({}x{} at {} Hz from {})",
                    c.name,
                    c.width_px,
                    c.height_px,
                    c.rate_hz,
                    c.device.display()
                )
            })
            .collect();
        format!("cameras {}", names.join(", "))
    };
    let until = match duration_s {
        Some(s) if s.is_finite() && s > 0.0 => Some(Duration::from_secs_f64(s)),
        Some(s) => return Err(anyhow!("--duration-s {s} is not a positive duration")).input(),
        None => None,
    };
    let stop = stop_on_signal().map_err(Failure::Other)?;
    let fusion = FusionConfig::default();
    let mut controller = LiveController::start(lab, Arc::clone(&graph), fusion).input()?;
    // Its files, for a recording split by lab.toml's [recording] split_mb.
    controller.lab_files(source.clone());
    let sensors = match &lab.marvelmind {
        Some(m) => format!("Marvelmind on {}", m.port.display()),
        None => "no Marvelmind system (the bridges run on their dead reckoning)".to_owned(),
    };
    info!(
        target: LIFECYCLE,
        "{}: plan \"{}\", {} locomotives, {cameras}, {sensors}; orders on {} (`yardmaster order \
         --lab {}`)",
        lab.name,
        graph.name(),
        lab.locos.len(),
        lab.control,
        path.display()
    );
    let record = record.map(|file| (file, overwrite));
    let recording = match live_recorder(&source, record, &fusion).and_then(|(file, recorder)| {
        controller.record(recorder)?;
        Ok(file)
    }) {
        Ok(file) => {
            info!(target: LIFECYCLE, "recording to {}", file.display());
            Some(file)
        }
        Err(e) => {
            warn!("cannot record the run ({e:#}); it goes on without a recording");
            None
        }
    };
    let finished = controller.run(until, &stop, &mut log_live);
    if let Some(file) = recording
        && finished
    {
        // The last part, when lab.toml's [recording] split_mb split it.
        let last = controller.recording_path().unwrap_or(&file);
        info!(target: LIFECYCLE, "recorded {}", last.display());
    }
    Ok(())
}

/// The live run's recorder: at `record`, or the next recordings/live-NNN.mcap beside lab.toml,
/// with the plan, lab.toml, the Marvelmind registration and the calibration folder's files attached.
fn live_recorder(
    source: &LabSource,
    record: Option<(&Path, Overwrite)>,
    fusion: &FusionConfig,
) -> anyhow::Result<(PathBuf, RunRecorder)> {
    let (file, overwrite) = match record {
        Some((file, overwrite)) => (file.to_path_buf(), overwrite),
        // The first free number: nothing to replace.
        None => (source.next_recording()?, Overwrite::Refuse),
    };
    let texts = source.recording_texts()?;
    let recorder = RunRecorder::create_live(
        &file,
        overwrite,
        Arc::clone(&source.graph),
        &source.lab,
        &texts,
        fusion,
        None,
    )?;
    Ok((file, recorder))
}

/// Logs what happened in the live run: what the operator must look into (a link lost, a refusal, an
/// outage, a failed recording) as a warning; a link or the modem coming up as a start-up line
/// ([`LIFECYCLE`], shown by default); the rest, orders taken and locomotives placed, as
/// information (`RUST_LOG=info`).
fn log_live(event: &LiveEvent) {
    let line = event.to_string();
    match event {
        LiveEvent::Disconnected { .. }
        | LiveEvent::Refused { .. }
        | LiveEvent::RecordingFailed { .. }
        | LiveEvent::Marvelmind(
            MarvelmindEvent::Outage { .. } | MarvelmindEvent::NoRealtimeClock { .. },
        )
        | LiveEvent::Camera { warning: true, .. }
        | LiveEvent::Order {
            reply: OrderReply::Refused { .. },
            ..
        } => warn!("{line}"),
        LiveEvent::Connected { .. }
        | LiveEvent::RecordingSplit { .. }
        | LiveEvent::Camera { warning: false, .. }
        | LiveEvent::Marvelmind(
            MarvelmindEvent::Connected { .. } | MarvelmindEvent::ClockPlaced { .. },
        ) => info!(target: LIFECYCLE, "{line}"),
        LiveEvent::Placed { .. }
        | LiveEvent::Held { .. }
        | LiveEvent::Order { .. }
        | LiveEvent::Cancelled { .. } => {
            info!("{line}");
        }
    }
}

/// The scenario, and the file it came from (none for a built-in).
pub(super) fn load_scenario(arg: Option<&Path>) -> Result<(Scenario, Option<PathBuf>), Failure> {
    let source = ScenarioSource::load(arg).input()?;
    Ok((source.scenario, source.file))
}

/// The run's progress: the moves done and the run's time, after the set-up's steps.
struct RunProgress {
    progress: Progress,
    moves: u64,
}

impl RunProgress {
    fn new(moves: usize) -> Self {
        Self {
            progress: Progress::new(
                "run",
                Unit::Items("moves"),
                "{spinner} [{bar:30}] {pos}/{len} moves · {msg}",
            ),
            moves: moves as u64,
        }
    }

    fn finish(&self) {
        self.progress.finish();
    }
}

impl Observer for RunProgress {
    fn setup(&mut self, step: &SetupStep) {
        let of = if step.total > 1 {
            format!(" {}/{}", step.done, step.total)
        } else {
            String::new()
        };
        self.progress
            .update(0, self.moves, format!("{}{of}", step.what));
    }

    fn snapshot(&mut self, snapshot: &RuntimeSnapshot) {
        self.progress.update(
            snapshot.moves_completed as u64,
            self.moves,
            format!("t = {:.1} s", snapshot.t.as_secs_f64()),
        );
    }

    fn event(&mut self, event: &YardEvent) {
        if let YardEvent::Stuck {
            loco,
            target,
            reason,
            ..
        } = event
        {
            self.progress.warn(&format!(
                "loco {}: the move to {target} cannot be planned ({reason}); it stays where it is",
                loco.0
            ));
        }
    }
}

/// The human summary printed at the end of a run.
fn summary_table(report: &RunReport, world: &World) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "yardmaster run · scenario {} · plan {} · seed {} · scale 1:{}",
        report.scenario, report.layout, report.seed, report.scale
    );
    let _ = writeln!(
        out,
        "simulated {:.1} s in {:.2} s of wall time ({:.0}× real time) · {}/{} moves · {}",
        report.sim_duration_s,
        report.wall.duration_s,
        report.wall.speed_x,
        report.moves_completed,
        report.moves_planned,
        report.ended_by.map_or(
            if report.finished {
                "finished"
            } else {
                "stopped before the end"
            },
            RunEnd::describe
        )
    );
    if !report.refusals.is_empty() {
        let _ = writeln!(out);
        let rows: Vec<Vec<String>> = report
            .refusals
            .iter()
            .map(|r| {
                vec![
                    format!("{:.1}", r.t_s),
                    r.loco.to_string(),
                    r.by.clone(),
                    r.reason.clone(),
                ]
            })
            .collect();
        out.push_str(&table(
            &[
                Column::right("t s"),
                Column::right("loco"),
                Column::left("refused by"),
                Column::left("reason"),
            ],
            &rows,
        ));
    }
    let _ = writeln!(out);
    let rows: Vec<Vec<String>> = report
        .locos
        .iter()
        .map(|l| {
            vec![
                l.id.to_string(),
                l.name.clone(),
                format!("{:.0}", l.distance_mm),
                format!("{:.1}", l.distance_full_scale_m),
                format!("{}/{}", l.moves_completed, l.moves_planned),
                format!("{:.0}", l.max_speed_mm_per_s),
                format!("{:.1}", l.max_speed_full_scale_km_per_h),
            ]
        })
        .collect();
    out.push_str(&table(
        &[
            Column::right("loco"),
            Column::left("name"),
            Column::right("distance mm"),
            Column::right("full scale m"),
            Column::right("moves done/planned"),
            Column::right("top speed mm/s"),
            Column::right("full scale km/h"),
        ],
        &rows,
    ));
    if !report.stops.is_empty() {
        let _ = writeln!(out);
        let rows: Vec<Vec<String>> = report
            .stops
            .iter()
            .map(|s| {
                vec![
                    s.loco.to_string(),
                    s.target.clone(),
                    format!("{:+.2}", s.error_mm),
                    format!("{:.1}", s.eoa_margin_mm),
                ]
            })
            .collect();
        out.push_str(&table(
            &[
                Column::right("loco"),
                Column::left("stopped at"),
                Column::right("error mm"),
                Column::right("margin to EoA mm"),
            ],
            &rows,
        ));
    }
    let _ = writeln!(out);
    if report.systems.is_empty() {
        let _ = writeln!(
            out,
            "positioning systems: none simulated (world: {} beacons, {} cameras)",
            world.beacons.len(),
            world.cameras.len()
        );
        return out;
    }
    let one = |v: Option<f64>| v.map_or_else(|| "–".to_owned(), |v| format!("{v:.1}"));
    let three = |v: Option<[f64; 3]>| {
        v.map_or_else(
            || "–".to_owned(),
            |[a, b, c]| format!("{a:.1} / {b:.1} / {c:.1}"),
        )
    };
    let rows: Vec<Vec<String>> = report
        .systems
        .iter()
        .map(|(name, s)| {
            vec![
                name.to_string(),
                s.samples.to_string(),
                one(s.rate_hz),
                one(s.longest_gap_ms),
                three(s.lateral_mm.map(|l| [l.max, l.rms, l.p95])),
                three(s.along_track_mm.map(|a| [a.p50, a.p95, a.max])),
                s.stationary_mm.map_or_else(
                    || "–".to_owned(),
                    |st| format!("{:.1} / {:.1}", st.max, st.rms),
                ),
                three(s.latency_ms.map(|l| [l.p50, l.p95, l.max])),
            ]
        })
        .collect();
    out.push_str(&table(
        &[
            Column::left("system"),
            Column::right("samples"),
            Column::right("rate Hz"),
            Column::right("longest gap ms"),
            Column::right("lateral max / RMS / p95 mm"),
            Column::right("along-track p50 / p95 / max mm"),
            Column::right("stationary max / RMS mm"),
            Column::right("latency p50 / p95 / max ms"),
        ],
        &rows,
    ));
    for (name, s) in &report.systems {
        if let Some(rejected) = &s.rejected {
            let reasons: Vec<String> = rejected.iter().map(|(k, v)| format!("{k} {v}")).collect();
            let _ = writeln!(out, "{name} refused: {}", reasons.join(", "));
        }
    }
    for (name, p) in &report.wall.camera_processing_ms {
        let _ = writeln!(
            out,
            "{name} processing per frame (wall clock): p50 {:.1} / p95 {:.1} / max {:.1} ms",
            p.p50, p.p95, p.max
        );
    }
    let _ = writeln!(
        out,
        "(mm at model scale; lateral against the plan's centreline, along-track against the truth; \
         latency from capture to fusion on the run's clock; docs/metrics.md defines each figure)"
    );
    out
}

/// A column of [`table`]: its heading, and whether its cells stand to the right.
pub(super) struct Column {
    heading: &'static str,
    right: bool,
}

impl Column {
    pub(super) fn left(heading: &'static str) -> Self {
        Self {
            heading,
            right: false,
        }
    }

    pub(super) fn right(heading: &'static str) -> Self {
        Self {
            heading,
            right: true,
        }
    }
}

/// `rows` under `columns`, each column as wide as its widest cell or heading, two spaces apart,
/// the last column not padded: aligned whatever the values.
pub(super) fn table(columns: &[Column], rows: &[Vec<String>]) -> String {
    let width = |i: usize| {
        rows.iter()
            .filter_map(|row| row.get(i))
            .map(|cell| cell.chars().count())
            .chain([columns[i].heading.chars().count()])
            .max()
            .unwrap_or(0)
    };
    let widths: Vec<usize> = (0..columns.len()).map(width).collect();
    let line = |cells: Vec<&str>| {
        let mut text = String::new();
        for (i, (cell, column)) in cells.iter().zip(columns).enumerate() {
            let pad = widths[i].saturating_sub(cell.chars().count());
            let last = i + 1 == columns.len();
            if i > 0 {
                text.push_str("  ");
            }
            if column.right {
                text.push_str(&" ".repeat(pad));
                text.push_str(cell);
            } else {
                text.push_str(cell);
                if !last {
                    text.push_str(&" ".repeat(pad));
                }
            }
        }
        text.push('\n');
        text
    };
    let mut out = line(columns.iter().map(|c| c.heading).collect());
    for row in rows {
        out.push_str(&line(row.iter().map(String::as_str).collect()));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_table_stays_aligned_whatever_its_values() {
        let rows = vec![
            vec!["marvelmind".to_owned(), "1.0 / 2.0 / 3.0".to_owned()],
            vec!["fused".to_owned(), "12345.6 / 7.0 / 123456.7".to_owned()],
        ];
        let text = table(
            &[
                Column::left("system"),
                Column::right("lateral max / RMS / p95 mm"),
            ],
            &rows,
        );
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 3);
        // Every line is as long as the widest cell makes it, the right column ending flush.
        let ends: Vec<usize> = lines.iter().map(|l| l.chars().count()).collect();
        assert!(ends.iter().all(|&n| n == ends[0]), "{text}");
        assert!(lines[2].starts_with("fused       "), "{text}");
        assert!(lines[1].ends_with("  1.0 / 2.0 / 3.0"), "{text}");
    }
}
