//! `yardmaster replay FILE.mcap [--plan FILE.toml] [--scan FILE] [--report DIR] [--force] [--json] [--no-frames]`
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
//! the plots (refusing to replace report files already there without `--force`). The recording is
//! read as a stream. One that is no MCAP file, is damaged before its first message or is not a
//! yardmaster recording is refused (exit 2); a damaged one replays up to the damage, says where it
//! stopped and exits 3, as does a replay whose fused states or camera fixes differ from the
//! recording's. A `--plan` that most fixes miss by more than 100 mm is warned of as probably the
//! wrong one.

use std::path::{Path, PathBuf};

use anyhow::{Context, anyhow};
use clap::Args;
use tracing::warn;

use super::run::Column;
use crate::cli::progress::{Progress, Unit};
use crate::cli::{Failure, InputContext, load_plan};
use yardmaster::io::files::{MAX_SCAN_FILE_BYTES, Overwrite, read_bytes, write_atomic};
use yardmaster::io::recording::RecordingError;
use yardmaster::plan::TrackGraph;
use yardmaster::plan::scan::{
    FitOptions, ScanFit, ScanFormat, ScanReference, fit_layout, parse_scan,
};
use yardmaster::runtime::recording::{
    CameraSource, Replay, ReplayError, ReplayOptions, ReplayProgress, ReplayReport,
    replay_file_observed,
};
use yardmaster::stats::document::{ReportInput, report_files};
use yardmaster::stats::replay::{
    LateralReference, PlanFit, ReplayJudge, ReplayedSystems, WRONG_PLAN_LATERAL_MM,
};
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
    /// Replace report files already in the --report folder.
    #[arg(long)]
    force: bool,
    /// Print the replay's report as one JSON object on stdout.
    #[arg(long)]
    json: bool,
    /// Use the recorded camera fixes instead of running the recorded frames through the cameras'
    /// detection again (much faster; the default when the run did not record every frame).
    #[arg(long)]
    no_frames: bool,
}

pub fn run(args: ReplayArgs) -> Result<(), Failure> {
    let wall = MonotonicClock::start();
    if !args.file.exists() {
        return Err(Failure::Input(anyhow!(
            "{}: no such recording",
            args.file.display()
        )));
    }
    let options = ReplayOptions {
        frames: !args.no_frames,
    };
    // A bar on a terminal, else a line every few seconds.
    let mut progress = Progress::new(
        "replay",
        Unit::Bytes,
        "{spinner} [{bar:30}] {bytes}/{total_bytes} · {msg}",
    );
    let replay = replay_file_observed(&args.file, &options, &mut |p: ReplayProgress| {
        progress.update(
            p.bytes_done,
            p.bytes_total,
            format!(
                "{} messages, t = {:.1} s",
                p.messages_done,
                p.t.as_secs_f64()
            ),
        );
    });
    progress.finish();
    // A file that cannot be opened names itself; anything found inside it is named by the file.
    let replay = replay
        .map_err(|e| match e {
            ReplayError::File(_) | ReplayError::Open(RecordingError::File(_)) => {
                anyhow::Error::from(e)
            }
            e => anyhow::Error::from(e).context(args.file.display().to_string()),
        })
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
            LateralReference::Scan {
                plan,
                fit: Box::new(fit),
                reference,
            }
        }
        None => LateralReference::Plan(plan),
    };
    let truth = replay.truth_samples();
    let judge = ReplayJudge::new(
        ReplayedSystems {
            graph: &replay.graph,
            fused: &replay.fused,
            marvelmind_fixes: &replay.marvelmind_fixes,
            camera_fixes: &replay.camera_fixes,
            truth: &truth,
            end: replay.end,
            counts: &replay.counts,
        },
        &reference,
    );
    let mut report = replay.report(&args.file, &judge, wall_s);
    if let (Some(path), LateralReference::Plan(_)) = (&args.plan, &reference) {
        let fit = judge.plan_fit();
        if fit.probably_wrong() {
            let warning = wrong_plan(path, &fit);
            warn!("{warning}");
            report.warnings.push(warning);
        }
    }
    if let Some(dir) = &args.report {
        // Without --plan or --scan the fused states are judged on the plan they were fused on.
        let fused_on_reference = args.plan.is_none() && args.scan.is_none();
        write_report(
            dir,
            &replay,
            &judge,
            &report,
            fused_on_reference,
            Overwrite::when(args.force),
        )?;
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
    verdict(&args.file, &replay, &report)
}

/// The warning of a `--plan` at `path` that most fixes miss.
fn wrong_plan(path: &Path, fit: &PlanFit) -> String {
    let median = fit.median_lateral_mm.filter(|m| m.is_finite()).map_or_else(
        || "beyond the projection's reach".to_owned(),
        |m| format!("{m:.0} mm"),
    );
    format!(
        "{} is probably not the plan this recording was made on: {} of {} fixes lie more than \
         {WRONG_PLAN_LATERAL_MM:.0} mm from its tracks (median {median})",
        path.display(),
        fit.far,
        fit.fixes
    )
}

/// Exit status 3 for a replay that stopped at damage or did not reproduce the recording, after
/// its figures are out.
fn verdict(file: &Path, replay: &Replay, report: &ReplayReport) -> Result<(), Failure> {
    if let Some(damage) = &replay.damage {
        return Err(Failure::Unfinished(anyhow!(
            "{}: {damage}; the replay stopped there",
            file.display()
        )));
    }
    // A recording begun mid-run is not expected to reproduce (the summary says why).
    if !report.reproduced && report.recorded_from_s.is_none() {
        return Err(Failure::Unfinished(anyhow!(
            "{}: {} of {} recorded fused states came out differently in the replay",
            file.display(),
            report.mismatched,
            report.fused_recorded
        )));
    }
    if let CameraSource::Frames {
        mismatched_fixes, ..
    } = report.camera
        && mismatched_fixes > 0
    {
        return Err(Failure::Unfinished(anyhow!(
            "{}: {mismatched_fixes} recorded camera fixes were not detected again exactly",
            file.display()
        )));
    }
    Ok(())
}

/// The scan at `path` and the plan fitted to it; a track without scan points near it is an error
/// naming the track.
fn fit_scan(plan: &TrackGraph, path: &Path) -> Result<(ScanFit, ScanReference), Failure> {
    let bytes = read_bytes(path, MAX_SCAN_FILE_BYTES).input()?;
    let scan = parse_scan(&bytes, ScanFormat::of_path(path))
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

/// report.md, report.json and the plots of every system into `dir`, each written whole; a report
/// file already there is refused before any is written, unless `overwrite` replaces them.
fn write_report(
    dir: &Path,
    replay: &Replay,
    judge: &ReplayJudge<'_>,
    report: &ReplayReport,
    fused_on_reference: bool,
    overwrite: Overwrite,
) -> Result<(), Failure> {
    let run = replay.run_report(report);
    let files = report_files(&ReportInput {
        graph: judge.reference().plan(),
        run: &run,
        systems: judge.plot_samples(),
        fused_on_reference,
    })
    .context("cannot draw the report")
    .map_err(Failure::Other)?;
    if overwrite == Overwrite::Refuse
        && let Some(existing) = files
            .iter()
            .map(|file| dir.join(&file.name))
            .find(|path| path.symlink_metadata().is_ok())
    {
        return Err(yardmaster::io::files::FileError::Exists { path: existing }.into());
    }
    for file in files {
        write_atomic(&dir.join(&file.name), &file.bytes, overwrite)?;
    }
    Ok(())
}

fn summary(report: &ReplayReport) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    let _ = writeln!(out, "replay of {}", report.file);
    let _ = writeln!(
        out,
        "  {} messages, {:.1} s of run in {:.2} s ({:.0}× real time)",
        report.messages, report.span_s, report.wall.duration_s, report.wall.speed_x
    );
    if let Some(damage) = &report.damage {
        let _ = writeln!(out, "  damaged: {damage}");
    }
    let verdict = if report.reproduced {
        "every one reproduced bit for bit".to_owned()
    } else if let Some(from_s) = report.recorded_from_s {
        format!(
            "{} differ: the recording began {from_s:.3} s into the run (from the window), so the \
             replay's fusion started there from the run's fused positions, without its filters' \
             history",
            report.mismatched
        )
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
    let cell = |v: Option<f64>| v.map_or_else(|| "–".to_owned(), |v| format!("{v:.2}"));
    let rows: Vec<Vec<String>> = report
        .systems
        .iter()
        .map(|(name, s)| {
            vec![
                name.to_string(),
                s.samples.to_string(),
                cell(s.rate_hz),
                cell(s.along_track_mm.map(|p| p.p95)),
                cell(s.lateral_mm.map(|l| l.max)),
                cell(s.stationary_mm.map(|st| st.max)),
                cell(s.latency_ms.map(|l| l.p95)),
            ]
        })
        .collect();
    let table = super::run::table(
        &[
            Column::left("system"),
            Column::right("samples"),
            Column::right("rate Hz"),
            Column::right("along-track p95 mm"),
            Column::right("lateral max mm"),
            Column::right("stationary max mm"),
            Column::right("latency p95 ms"),
        ],
        &rows,
    );
    for line in table.lines() {
        let _ = writeln!(out, "  {line}");
    }
    out
}
