//! `yardmaster replay FILE.mcap [--plan FILE.toml] [--scan FILE] [--report DIR] [--json] [--no-frames]`
//!
//! Replays a recording of `yardmaster run --record`: the recorded Marvelmind bytes through the same
//! decoder, registration and pre-filter, the recorded camera frames through the same detection
//! (when the run recorded every frame; `--no-frames`, or a decimated recording, takes the recorded
//! camera fixes instead), the orders and statuses through the same odometry, all of it and the
//! switch positions through the same fusion; says whether the fused states came out as recorded, bit for bit, how
//! fast the replay ran, and the positioning systems' figures against the recorded ground truth and
//! the reference: the plan (`--plan` names another), or the room's scan (`--scan`, CSV or PLY of
//! track-centre points), to which the plan is fitted first, per-track residuals printed, and whose
//! polylines then measure the lateral deviation. `--report DIR` writes report.md, report.json and
//! the plots. A damaged recording replays up to the damage, and the replay says where it stopped.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, anyhow};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use crate::cli::{Failure, InputContext, load_plan};
use yardmaster::config::DEFAULT_SCALE;
use yardmaster::geom::{Vec2, YardPoint};
use yardmaster::measure::{LocoId, Measurement, MeasurementKind};
use yardmaster::plan::scan::{
    FitOptions, ScanFit, ScanReference, fit_layout, parse_scan_csv, parse_scan_ply,
};
use yardmaster::plan::{Direction, TrackGraph, TrackPos};
use yardmaster::runtime::fusion_run::{fused_fixes, output_ages};
use yardmaster::runtime::recording::{
    CameraSource, RecordedTruth, Replay, ReplayOptions, ReplayProgress, replay_file_observed,
};
use yardmaster::sim::TruthSample;
use yardmaster::stats::document::{PlotSample, ReportInput, SystemSamples, report_files};
use yardmaster::stats::report::{RunReport, SystemReport, SystemSeries};
use yardmaster::stats::series::{Fix, StandingRuns, TruthIndex, fix_series};
use yardmaster::time::{Clock, MonotonicClock};

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The recording (`yardmaster run --record FILE.mcap`).
    file: PathBuf,
    /// The reference plan for the lateral deviation (default: the recording's own layout).
    #[arg(long, value_name = "FILE.toml")]
    plan: Option<PathBuf>,
    /// The room's scan (track-centre points, CSV x,y,z mm or PLY) as the lateral reference.
    #[arg(long, value_name = "FILE")]
    scan: Option<PathBuf>,
    /// Write report.md, report.json and the PNG plots into this folder.
    #[arg(long, value_name = "DIR")]
    report: Option<PathBuf>,
    /// Print the replay's report as one JSON object on stdout.
    #[arg(long)]
    json: bool,
    /// Use the recorded camera fixes instead of running the recorded frames through the cameras'
    /// detection again (much faster; the default when the run did not record every frame).
    #[arg(long)]
    no_frames: bool,
}

/// What a sample's lateral deviation is measured against.
enum Reference {
    Plan(TrackGraph),
    /// The scan's polylines, in the scan's frame: a fix goes through the fit's transform first.
    Scan {
        plan: TrackGraph,
        fit: Box<ScanFit>,
        reference: ScanReference,
    },
}

impl Reference {
    fn plan(&self) -> &TrackGraph {
        match self {
            Reference::Plan(plan) | Reference::Scan { plan, .. } => plan,
        }
    }

    fn lateral_mm(&self, xy: YardPoint) -> Option<f64> {
        match self {
            Reference::Plan(plan) => plan.project(xy).map(|p| p.lateral_mm),
            Reference::Scan { fit, reference, .. } => reference
                .lateral_mm(fit.scan_from_plan.apply(xy))
                .map(|(_, lateral)| lateral),
        }
    }
}

/// What `replay --json` prints.
#[derive(Debug, Serialize)]
pub struct ReplayReport {
    pub file: String,
    pub messages: usize,
    /// Where a damaged recording stopped, and why; null for a whole file.
    pub damage: Option<String>,
    pub fused_recorded: usize,
    pub fused_replayed: usize,
    /// Whether every recorded fused state came out of the replay bit for bit.
    pub reproduced: bool,
    pub mismatched: usize,
    pub first_mismatch_t_s: Option<f64>,
    /// Where the camera fixes came from: the frames through the detection, or as recorded.
    pub camera: CameraSource,
    /// The recording's span on the run clock, s.
    pub span_s: f64,
    pub wall_s: f64,
    /// Span over wall time.
    pub speed_x: f64,
    pub systems: BTreeMap<String, SystemReport>,
}

pub fn run(args: ReplayArgs) -> Result<(), Failure> {
    let wall = MonotonicClock::start();
    if !args.file.is_file() {
        return Err(Failure::Input(anyhow!(
            "{}: no such recording",
            args.file.display()
        )));
    }
    let options = ReplayOptions {
        frames: !args.no_frames,
    };
    // A progress bar on stderr while the replay runs (hidden when stderr is not a terminal).
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template("{spinner} [{bar:30}] {pos}/{len} messages · {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let replay = replay_file_observed(&args.file, &options, &mut |p: ReplayProgress| {
        bar.set_length(p.messages as u64);
        bar.set_position(p.messages_done as u64);
        bar.set_message(format!("t = {:.1} s", p.t.as_secs_f64()));
    });
    bar.finish_and_clear();
    let replay = replay
        .with_context(|| format!("{}", args.file.display()))
        .input()?;
    let wall_s = wall.now().as_secs_f64();
    let plan = match &args.plan {
        Some(path) => load_plan(path)?,
        None => (*replay.graph).clone(),
    };
    let reference = match &args.scan {
        Some(path) => {
            let (fit, reference) = fit_scan(&plan, path)?;
            if !args.json {
                print!("{}", fit_summary(path, &fit));
            }
            Reference::Scan {
                plan,
                fit: Box::new(fit),
                reference,
            }
        }
        None => Reference::Plan(plan),
    };
    let truth = truth_samples(&replay);
    let judged = Judged {
        index: TruthIndex::new(&truth),
        locos: locos_of(&truth),
        reference: &reference,
    };
    let systems = system_fixes(&replay);
    let report = report(&args.file, &replay, &judged, &systems, wall_s);
    if let Some(dir) = &args.report {
        write_report(dir, &replay, &judged, &systems, &report)?;
        if !args.json {
            println!("wrote the report to {}", dir.display());
        }
    }
    if args.json {
        let json = serde_json::to_string(&report)
            .context("cannot write JSON")
            .map_err(Failure::Other)?;
        println!("{json}");
    } else {
        print!("{}", summary(&report));
    }
    if let Some(damage) = &replay.damage {
        eprintln!("{}: {damage}", args.file.display());
    }
    Ok(())
}

/// The scan at `path` and the plan fitted to it; a track without scan points near it is an error
/// naming the track.
fn fit_scan(plan: &TrackGraph, path: &Path) -> Result<(ScanFit, ScanReference), Failure> {
    let bytes = std::fs::read(path)
        .with_context(|| format!("cannot read {}", path.display()))
        .input()?;
    let is_ply = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("ply"));
    let scan = if is_ply {
        parse_scan_ply(&bytes)
    } else {
        let text = std::str::from_utf8(&bytes)
            .map_err(|_| {
                anyhow!(
                    "{}: not text; a scan is CSV (x,y,z in mm) or PLY (.ply)",
                    path.display()
                )
            })
            .input()?;
        parse_scan_csv(text)
    }
    .with_context(|| format!("{}", path.display()))
    .input()?;
    let fit = fit_layout(plan, &scan, FitOptions::default())
        .with_context(|| format!("{}: the plan does not fit the scan", path.display()))
        .input()?;
    let reference = ScanReference::from_fit(&fit);
    Ok((fit, reference))
}

fn fit_summary(path: &Path, fit: &ScanFit) -> String {
    use std::fmt::Write as _;
    let t = fit.scan_from_plan;
    let mut out = format!(
        "plan fitted to {}: shift ({:.2}, {:.2}) mm, rotation {:.3} mrad, {} iterations, {} outliers\n",
        path.display(),
        t.dx_mm,
        t.dy_mm,
        t.rotation_mrad,
        fit.iterations,
        fit.outliers
    );
    let _ = writeln!(
        out,
        "  {:<20} {:>7} {:>12} {:>12}",
        "track", "points", "rms before", "rms after"
    );
    for track in &fit.tracks {
        let rms = |r: Option<yardmaster::plan::scan::Residuals>| {
            r.map_or_else(|| "–".to_owned(), |r| format!("{:.2} mm", r.rms_mm))
        };
        let _ = writeln!(
            out,
            "  {:<20} {:>7} {:>12} {:>12}",
            track.name,
            track.points(),
            rms(track.before),
            rms(track.after)
        );
    }
    out
}

/// report.md, report.json and the plots of every system into `dir`.
fn write_report(
    dir: &Path,
    replay: &Replay,
    judged: &Judged<'_>,
    systems: &[(&'static str, Vec<Fix>)],
    report: &ReplayReport,
) -> Result<(), Failure> {
    let systems = systems
        .iter()
        .map(|(name, fixes)| SystemSamples {
            name: (*name).to_owned(),
            samples: fixes
                .iter()
                .filter_map(|f| {
                    let at = judged.index.at(f.loco, f.t)?;
                    Some(PlotSample {
                        xy: f.xy,
                        lateral_mm: judged.reference.lateral_mm(f.xy)?,
                        along_track_mm: at.odometer_mm,
                        error_mm: Some((f.xy - at.xy).dot(Vec2::from_angle(at.heading_rad))),
                        moving: at.moving,
                    })
                })
                .collect(),
        })
        .collect();
    let run = RunReport {
        seed: replay
            .settings
            .get("seed")
            .and_then(|s| s.parse().ok())
            .unwrap_or(0),
        scenario: replay.settings.get("scenario").cloned().unwrap_or_default(),
        layout: replay.graph.name().to_owned(),
        scale: DEFAULT_SCALE,
        sim_duration_s: report.span_s,
        wall_s: report.wall_s,
        finished: replay.damage.is_none(),
        moves_planned: replay.moves_planned,
        moves_completed: replay.moves_completed,
        truth_samples: replay.truth.len(),
        locos: Vec::new(),
        systems: report.systems.clone(),
        stops: Vec::new(),
        refusals: Vec::new(),
    };
    let files = report_files(&ReportInput {
        graph: judged.reference.plan(),
        run: &run,
        systems,
    })
    .context("cannot draw the report")
    .map_err(Failure::Other)?;
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create {}", dir.display()))
        .map_err(Failure::Other)?;
    for file in files {
        let path = dir.join(&file.name);
        std::fs::write(&path, &file.bytes)
            .with_context(|| format!("cannot write {}", path.display()))
            .map_err(Failure::Other)?;
    }
    Ok(())
}

fn report(
    file: &Path,
    replay: &Replay,
    judged: &Judged<'_>,
    systems: &[(&'static str, Vec<Fix>)],
    wall_s: f64,
) -> ReplayReport {
    let span_s = replay.end.as_secs_f64();
    let first_mismatch_t_s = replay.first_mismatch.and_then(|i| {
        replay.fused.get(i).map(|s| s.t.as_secs_f64()).or_else(|| {
            replay.recorded_fused.get(i)?["t"]
                .as_i64()
                .map(|ns| ns as f64 * 1e-9)
        })
    });
    ReplayReport {
        file: file.display().to_string(),
        messages: replay.messages,
        damage: replay.damage.as_ref().map(ToString::to_string),
        fused_recorded: replay.recorded_fused.len(),
        fused_replayed: replay.fused.len(),
        reproduced: replay.mismatched == 0,
        mismatched: replay.mismatched,
        first_mismatch_t_s,
        camera: replay.camera.clone(),
        span_s,
        wall_s,
        speed_x: if wall_s > 0.0 { span_s / wall_s } else { 0.0 },
        systems: figures(replay, judged, systems),
    }
}

fn truth_samples(replay: &Replay) -> Vec<TruthSample> {
    replay
        .truth
        .iter()
        .filter_map(|t| truth_sample(&replay.graph, t))
        .collect()
}

/// What the samples are judged against: the recorded truth and the lateral reference.
struct Judged<'a> {
    index: TruthIndex,
    /// The locomotives of the truth, sorted.
    locos: Vec<LocoId>,
    reference: &'a Reference,
}

fn locos_of(truth: &[TruthSample]) -> Vec<LocoId> {
    let mut locos: Vec<LocoId> = truth.iter().map(|t| t.loco).collect();
    locos.sort();
    locos.dedup();
    locos
}

/// Each system's fixes in time order: Marvelmind's as the replay decoded them and the cameras' as
/// recorded (each only if there are any), the replay's fused states.
fn system_fixes(replay: &Replay) -> Vec<(&'static str, Vec<Fix>)> {
    let fixes_of = |measurements: &[Measurement]| {
        let mut fixes: Vec<Fix> = measurements
            .iter()
            .filter_map(|m| match m.kind {
                MeasurementKind::Fix2d { xy, .. } => Some(Fix {
                    loco: m.loco,
                    t: m.t_capture,
                    xy,
                    t_output: None,
                }),
                MeasurementKind::Odometry { .. } => None,
            })
            .collect();
        fixes.sort_by_key(|f| (f.t, f.loco));
        fixes
    };
    let mut systems = Vec::new();
    for (name, measurements) in [
        ("marvelmind", &replay.marvelmind_fixes),
        ("camera", &replay.camera_fixes),
    ] {
        if !measurements.is_empty() {
            systems.push((name, fixes_of(measurements)));
        }
    }
    systems.push(("fused", fused_fixes(&replay.fused)));
    systems
}

/// Every system's figures over the recording, against the reference and the recorded truth; the
/// fused system's latency is its outputs' age.
fn figures(
    replay: &Replay,
    judged: &Judged<'_>,
    systems: &[(&'static str, Vec<Fix>)],
) -> BTreeMap<String, SystemReport> {
    systems
        .iter()
        .map(|(name, fixes)| {
            let mut series = if judged.locos.is_empty() {
                series_without_truth(judged.reference, &replay.fused, fixes)
            } else {
                let mut series =
                    fix_series(judged.reference.plan(), &judged.index, &judged.locos, fixes);
                relateral(&mut series, judged.reference, &judged.index, fixes);
                series
            };
            if *name == "fused" {
                series.latency_pairs = output_ages(&replay.fused);
            }
            let report = SystemReport::from_series(&series, 0, replay.end.t_ns);
            ((*name).to_owned(), report)
        })
        .collect()
}

/// A system's series without a recorded truth (a live run's recording): whether a locomotive moved
/// at a fix is the fused speed's word at the fix's time (the newest state by then), so the lateral
/// deviation of the moving fixes against the reference and the spread of the standing ones are
/// measured; the along-track error, which needs the truth, is not.
fn series_without_truth(
    reference: &Reference,
    fused: &[yardmaster::fusion::FusedState],
    fixes: &[Fix],
) -> SystemSeries {
    let mut by_loco: BTreeMap<LocoId, Vec<&yardmaster::fusion::FusedState>> = BTreeMap::new();
    for state in fused {
        by_loco.entry(state.loco).or_default().push(state);
    }
    let moving_at = |fix: &Fix| -> Option<bool> {
        let states = by_loco.get(&fix.loco)?;
        let after = states.partition_point(|s| s.t <= fix.t);
        let state = states.get(after.checked_sub(1)?)?;
        Some(state.speed_mm_per_s.abs() > firmware_bridge::ato::STANDSTILL_MM_PER_S)
    };
    let mut series = SystemSeries::default();
    let mut streams: BTreeMap<LocoId, Vec<i64>> = BTreeMap::new();
    let mut standing = StandingRuns::default();
    for fix in fixes {
        streams.entry(fix.loco).or_default().push(fix.t.t_ns);
        match moving_at(fix) {
            Some(true) => {
                series.lateral_mm.extend(reference.lateral_mm(fix.xy));
                standing.moving(fix.loco);
            }
            Some(false) => standing.standing(fix),
            // Before fusion placed the locomotive: nothing to say whether it moved.
            None => {}
        }
    }
    series.stationary_windows = standing.windows();
    series.stream_t_ns = streams.into_values().collect();
    series
}

/// With the scan as the reference, the lateral deviations of the moving fixes against its
/// polylines instead of the plan's centrelines.
fn relateral(series: &mut SystemSeries, reference: &Reference, index: &TruthIndex, fixes: &[Fix]) {
    if let Reference::Scan { .. } = reference {
        series.lateral_mm = fixes
            .iter()
            .filter(|f| index.at(f.loco, f.t).is_some_and(|at| at.moving))
            .filter_map(|f| reference.lateral_mm(f.xy))
            .collect();
    }
}

/// A recorded truth sample on the recording's plan (the direction of travel and acceleration are
/// not recorded; the figures do not use them).
fn truth_sample(graph: &TrackGraph, t: &RecordedTruth) -> Option<TruthSample> {
    Some(TruthSample {
        t: t.t,
        loco: t.loco,
        pos: TrackPos {
            edge: graph.edge_named(&t.edge)?,
            s_mm: t.s_mm,
        },
        travel: Direction::Increasing,
        speed_mm_per_s: t.speed_mm_per_s,
        accel_mm_per_s2: 0.0,
        xy: t.xy,
        heading_rad: t.heading_rad,
        front_heading_rad: t.heading_rad,
        moving: t.moving,
        odometer_mm: t.odometer_mm,
    })
}

fn summary(report: &ReplayReport) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    let _ = writeln!(out, "replay of {}", report.file);
    let _ = writeln!(
        out,
        "  {} messages, {:.1} s of run in {:.2} s ({:.0}× real time)",
        report.messages, report.span_s, report.wall_s, report.speed_x
    );
    if let Some(damage) = &report.damage {
        let _ = writeln!(out, "  damaged: {damage}");
    }
    let verdict = if report.reproduced {
        "every one reproduced bit for bit".to_owned()
    } else {
        format!(
            "{} differ, the first at {:.3} s",
            report.mismatched,
            report.first_mismatch_t_s.unwrap_or(f64::NAN)
        )
    };
    let _ = writeln!(
        out,
        "  fused states: {} recorded, {} replayed; {verdict}",
        report.fused_recorded, report.fused_replayed
    );
    match &report.camera {
        CameraSource::None => {}
        CameraSource::RecordedFixes { why } => {
            let _ = writeln!(out, "  cameras: the recorded fixes, not the frames: {why}");
        }
        CameraSource::Frames {
            frames,
            corrupt_frames,
            mismatched_fixes,
        } => {
            let fixes = match mismatched_fixes {
                0 => "every recorded fix detected again bit for bit".to_owned(),
                n => format!("{n} recorded fixes not detected again exactly"),
            };
            let _ = writeln!(
                out,
                "  cameras: {frames} frames through the detection again ({corrupt_frames} corrupt); {fixes}"
            );
        }
    }
    let _ = writeln!(
        out,
        "  {:<12} {:>8} {:>9} {:>14} {:>14} {:>14}",
        "system", "samples", "rate Hz", "along p95 mm", "lateral max", "stationary max"
    );
    let cell = |v: Option<f64>| v.map_or_else(|| "–".to_owned(), |v| format!("{v:.2}"));
    for (name, s) in &report.systems {
        let _ = writeln!(
            out,
            "  {:<12} {:>8} {:>9} {:>14} {:>14} {:>14}",
            name,
            s.samples,
            cell(s.rate_hz),
            cell(s.along_track_mm.map(|p| p.p95)),
            cell(s.lateral_mm.map(|l| l.max)),
            cell(s.stationary_mm.map(|st| st.max)),
        );
    }
    out
}
