//! The comparison report of a run as files: `report.md`, `report.json` and PNG plots, returned as
//! bytes (writing them is the caller's business).
//!
//! The report sets each positioning system's figures ([`RunReport::systems`], docs/metrics.md)
//! beside the seed's (docs/metrics.md § "The seed's figures", from the seed paper
//! scaled-ato-camera-positioning), in the seed's table shape: stationary, dynamic lateral max,
//! consistency, rate, latency. The plots follow the seed's Figs. 7 and 8:
//!
//! - `plan-<system>.png`: the track plan ([`super::plot::render_plan_png`]) with the system's moving
//!   samples as dots coloured by |lateral deviation| on a fixed scale, 0 to
//!   [`LATERAL_SCALE_MAX_MM`] (the seed's Marvelmind maximum), so pictures of different runs and
//!   systems compare by eye. Larger deviations are drawn last, on top, so outliers stay visible.
//! - `lateral-<system>.png`: signed lateral deviation against along-track position, same colours,
//!   with the seed's maxima as reference lines.
//! - `histograms.png`: the distributions of along-track error (where there is ground truth) and of
//!   lateral deviation, one bar series per system, as a share of that system's samples so systems
//!   of different rates compare. Values beyond a panel's range are counted in its end bins.
//!
//! A system without samples gets a "no samples" line in `report.md` and no plots of its own.

use std::collections::{BTreeMap, BTreeSet};
use std::ops::Range;

use image::ImageEncoder;
use plotters::coord::Shift;
use plotters::prelude::*;

use serde::Serialize;

use super::PositioningSystem;
use super::metrics::percentile;
use super::plot::{
    FONT_FAMILY, MARGIN_MM, PlotError, draw_error, draw_plan_legend, legend_height_px, plan_map,
    register_bundled_font,
};
use super::report::{RunReport, SystemReport, full_scale_m};
use crate::geom::YardPoint;
use crate::measure::LocoId;
use crate::plan::TrackGraph;

/// Width of every picture: enough to read a 45 mm gauge on the 6 m plan, small enough that a
/// report stays a few MB.
pub const IMAGE_WIDTH_PX: u32 = 1600;
/// Top of the fixed |lateral deviation| colour scale: the seed's Marvelmind dynamic maximum.
/// Larger deviations take the top colour.
pub const LATERAL_SCALE_MAX_MM: f64 = 60.0;
/// Scale the seed converts its model figures with (1:32).
pub const SEED_SCALE: f64 = 32.0;

/// Where the seed figures and the metric definitions are written down, in the repository.
const SEED_SOURCE: &str = "docs/metrics.md § The seed's figures, from the seed paper \
                           scaled-ato-camera-positioning (§ 3 Results, Figs. 7 and 8)";
const DEFINITIONS_SOURCE: &str = "docs/metrics.md";

/// The figures in a sentence each, for the reader of report.md; docs/metrics.md has them whole.
const METRIC_SUMMARY: &str = "\
- **Stationary deviation**: each sample's distance from the mean of its window of at least 100
  samples while the locomotive stands; max and RMS.
- **Lateral deviation**: each moving sample's signed distance from the reference centreline; max |d|,
  RMS, p95 of |d|.
- **Consistency**: over repeated journeys of one route, the largest spread across journeys of the
  mean lateral deviation in 20 mm along-track bins; \"–\" with a single journey.
- **Rate**: samples per second after the system's own filter; the longest gap.
- **Latency**: capture to the first fused state that includes it, on the run's clock (for fused: each
  output's age); p50 / p95 / max.
- **Along-track error**: the offset from the true position along the direction of travel (needs a
  truth); **correct track after switches**: the share of facing switches after which the fused
  state is on the leg taken.";

/// Shown where a figure does not apply (`None`), as in the seed's table.
const MISSING: &str = "–";

/// The bundled font of [`super::plot`] (DejaVu Sans Mono, Bitstream Vera licence:
/// fonts/DejaVu-LICENSE.txt), registered under the family plotters' defaults use.
const TITLE_FONT_PX: u32 = 28;
const LABEL_FONT_PX: u32 = 20;
const AXIS_DESC_FONT_PX: u32 = 22;

/// Strip above the plan for its title.
const PLAN_TITLE_STRIP_PX: u32 = 60;
const PLAN_TITLE_TOP_PX: i32 = 15;
/// Strip below the plan for the colour bar and its labels.
const COLOUR_BAR_STRIP_PX: u32 = 110;
const COLOUR_BAR_LEFT_PX: i32 = 60;
const COLOUR_BAR_WIDTH_PX: i32 = 1000;
const COLOUR_BAR_TOP_PX: i32 = 15;
const COLOUR_BAR_HEIGHT_PX: i32 = 30;
const COLOUR_BAR_TICK_MM: f64 = 10.0;
const COLOUR_BAR_TICK_PX: i32 = 8;
/// Tick labels: left of the tick by about a digit and a half, below it with a small gap.
const COLOUR_BAR_LABEL_OFFSET_PX: (i32, i32) = (-10, 12);
/// Gap between the bar's right end and its caption.
const COLOUR_BAR_CAPTION_GAP_PX: i32 = 30;
/// Line spacing of the bar's caption.
const COLOUR_BAR_CAPTION_LINE_PX: i32 = 28;
/// Radius of a sample's dot on the plan.
const PLAN_DOT_RADIUS_PX: u32 = 3;
/// Radius of a sample's dot on the lateral plot.
const LATERAL_DOT_RADIUS_PX: u32 = 2;

const LATERAL_PLOT_HEIGHT_PX: u32 = 700;
/// Space around a chart, and for its axis labels.
const CHART_MARGIN_PX: u32 = 20;
const X_LABEL_AREA_PX: u32 = 60;
const Y_LABEL_AREA_PX: u32 = 80;
/// Half the side of a legend's colour swatch.
const LEGEND_SWATCH_HALF_PX: i32 = 7;
/// The lateral plot's y range is at least ±this, grown in steps of [`LATERAL_RANGE_STEP_MM`].
const LATERAL_RANGE_STEP_MM: f64 = 10.0;
/// The seed's dynamic maxima, drawn as reference lines on the lateral plots.
const SEED_LATERAL_MAXIMA_MM: [(f64, &str); 2] = [(60.0, "Marvelmind"), (37.0, "cameras")];
const SEED_LINE: RGBColor = RGBColor(150, 150, 150);
const MM_PER_M: f64 = 1000.0;

const HISTOGRAM_PANEL_HEIGHT_PX: u32 = 600;
const HISTOGRAM_BINS: usize = 30;
/// Share of a bin's width its bars fill, so neighbouring bins stay apart.
const HISTOGRAM_BAR_FILL: f64 = 0.85;
/// The along-track panel spans at least ±[`LATERAL_SCALE_MAX_MM`] and grows to cover this
/// quantile of |error| over every system, in steps of [`ALONG_TRACK_RANGE_STEP_MM`]: a few
/// outliers land in the end bins instead of squeezing the rest into the middle.
const ALONG_TRACK_RANGE_QUANTILE: f64 = 0.99;
const ALONG_TRACK_RANGE_STEP_MM: f64 = 20.0;
/// Head room above the highest bar.
const HISTOGRAM_HEADROOM: f64 = 1.1;
const PERCENT: f64 = 100.0;

/// Colours of the systems' series, in the order of [`ReportInput::systems`] (cycled).
const SYSTEM_COLOURS: [RGBColor; 5] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// The |lateral deviation| colour scale from 0 to [`LATERAL_SCALE_MAX_MM`], evenly spaced stops
/// (a diverging blue–yellow–red ramp, dark at both ends so dots show on the beige plate).
const DEVIATION_STOPS: [RGBColor; 5] = [
    RGBColor(33, 102, 172),
    RGBColor(67, 176, 143),
    RGBColor(222, 187, 30),
    RGBColor(244, 109, 67),
    RGBColor(165, 0, 38),
];

/// What a report is made of.
#[derive(Clone, Debug)]
pub struct ReportInput<'a> {
    /// The reference track plan the samples were set against.
    pub graph: &'a TrackGraph,
    pub run: &'a RunReport,
    /// The samples to plot, one entry per system, each system once.
    pub systems: Vec<SystemSamples>,
    /// Whether the lateral reference is the plan fusion ran on: then the fused states lie on it
    /// by construction, their lateral deviation is zero, and the fused system gets no lateral plot
    /// and no lateral histogram.
    pub fused_on_reference: bool,
}

/// One positioning system's samples over the run.
#[derive(Clone, Debug, PartialEq)]
pub struct SystemSamples {
    /// The system (the key of [`RunReport::systems`]); its name names the files.
    pub system: PositioningSystem,
    pub samples: Vec<PlotSample>,
}

/// One sample of a system, set against the reference and (where there is one) the truth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlotSample {
    /// The locomotive the sample is of: each has a lateral plot of its own.
    pub loco: LocoId,
    pub xy: YardPoint,
    /// Signed distance to the reference centreline (plan or scan).
    pub lateral_mm: f64,
    /// The distance the locomotive had run since the run's start (the truth's odometer) when the
    /// sample was taken, the x of its lateral plot.
    pub along_track_mm: f64,
    /// Along-track error against ground truth; `None` without truth.
    pub error_mm: Option<f64>,
    /// Whether the locomotive was moving: only moving samples have a lateral deviation to show.
    pub moving: bool,
}

/// One file of the report.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ReportFile {
    /// File name without a directory (`report.md`, `plan-camera.png`, …).
    pub name: String,
    pub bytes: Vec<u8>,
}

#[derive(Debug, thiserror::Error)]
pub enum DocumentError {
    #[error(transparent)]
    Plot(#[from] PlotError),
    #[error("the plan picture could not be decoded: {0}")]
    PlanDecode(#[from] image::ImageError),
    #[error(
        "the plan picture is {actual_px:?} px but its frame gives {expected_px:?} px: \
         the plan frame of stats::document no longer matches stats::plot's"
    )]
    PlanFrame {
        expected_px: (u32, u32),
        actual_px: (u32, u32),
    },
    #[error("the system {system} is given twice")]
    DuplicateSystem { system: PositioningSystem },
    #[error("the run report could not be written as JSON: {0}")]
    Json(#[from] serde_json::Error),
}

/// One of the seed's figures: the number where it gives one (model scale), and its words.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SeedFigure {
    pub value: Option<f64>,
    pub as_published: &'static str,
}

/// One row of the seed's results table.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SeedRow {
    pub system: &'static str,
    pub stationary_mm: SeedFigure,
    pub dynamic_lateral_max_mm: SeedFigure,
    pub consistency_mm: SeedFigure,
    pub rate_hz: SeedFigure,
    pub latency_ms: SeedFigure,
}

/// The seed's results (docs/metrics.md § The seed's figures). The Marvelmind latency is the
/// product's published figure; the seed measured none.
pub const SEED_ROWS: [SeedRow; 2] = [
    SeedRow {
        system: "Marvelmind",
        stationary_mm: SeedFigure {
            value: None,
            as_published: MISSING,
        },
        dynamic_lateral_max_mm: SeedFigure {
            value: Some(60.0),
            as_published: "60 mm (1.92 m full scale)",
        },
        consistency_mm: SeedFigure {
            value: Some(15.0),
            as_published: "15 mm (0.48 m)",
        },
        rate_hz: SeedFigure {
            value: Some(85.0),
            as_published: "~85 Hz after filter",
        },
        latency_ms: SeedFigure {
            value: Some(60.0),
            as_published: "~60 ms at 16 Hz (published by Marvelmind)",
        },
    },
    SeedRow {
        system: "cameras (MATLAB)",
        stationary_mm: SeedFigure {
            value: None,
            as_published: "no deviation seen",
        },
        dynamic_lateral_max_mm: SeedFigure {
            value: Some(37.0),
            as_published: "37 mm",
        },
        consistency_mm: SeedFigure {
            value: Some(12.0),
            as_published: "12 mm",
        },
        rate_hz: SeedFigure {
            value: None,
            as_published: "not real-time",
        },
        latency_ms: SeedFigure {
            value: None,
            as_published: "not real-time",
        },
    },
];

/// The seed's figures as `report.json` carries them.
#[derive(Clone, Copy, Debug, Serialize)]
struct SeedFigures {
    source: &'static str,
    scale: f64,
    rows: &'static [SeedRow],
}

#[derive(Serialize)]
struct JsonDocument<'a> {
    run: &'a RunReport,
    seed: SeedFigures,
}

/// The report's files: `report.md`, `report.json`, then `plan-<system>.png` and
/// `lateral-<system>.png` for each system with samples (in the order given), then
/// `histograms.png`.
pub fn report_files(input: &ReportInput) -> Result<Vec<ReportFile>, DocumentError> {
    check_system_names(&input.systems)?;
    register_bundled_font();
    let mut files = vec![
        ReportFile {
            name: "report.md".into(),
            bytes: report_markdown(input).into_bytes(),
        },
        ReportFile {
            name: "report.json".into(),
            bytes: report_json(input.run)?,
        },
    ];
    for system in &input.systems {
        if system.samples.is_empty() {
            continue;
        }
        files.push(ReportFile {
            name: plan_file_name(system.system.name()),
            bytes: plan_png(input.graph, input.run, system)?,
        });
        if has_lateral_plot(input, system.system) {
            files.push(ReportFile {
                name: lateral_file_name(system.system.name()),
                bytes: lateral_png(system)?,
            });
        }
    }
    files.push(ReportFile {
        name: HISTOGRAMS_FILE.into(),
        bytes: histograms_png(&input.systems, input.fused_on_reference)?,
    });
    Ok(files)
}

const HISTOGRAMS_FILE: &str = "histograms.png";

/// Whether `system` gets a lateral plot: not the fused system on its own plan, where its lateral
/// deviation is zero by construction.
fn has_lateral_plot(input: &ReportInput, system: PositioningSystem) -> bool {
    !(system == PositioningSystem::Fused && input.fused_on_reference)
}

/// What report.md says in place of the fused system's lateral plot and histogram.
const FUSED_ON_PLAN: &str = "fused: no lateral plot and no lateral histogram: fusion's states lie \
                             on the plan's centrelines by construction (it estimates a position \
                             along the track), so their lateral deviation from the plan is zero.";

fn plan_file_name(system: &str) -> String {
    format!("plan-{system}.png")
}

fn lateral_file_name(system: &str) -> String {
    format!("lateral-{system}.png")
}

fn check_system_names(systems: &[SystemSamples]) -> Result<(), DocumentError> {
    let mut seen = BTreeSet::new();
    for samples in systems {
        if !seen.insert(samples.system) {
            return Err(DocumentError::DuplicateSystem {
                system: samples.system,
            });
        }
    }
    Ok(())
}

fn system_colour(index: usize) -> RGBColor {
    SYSTEM_COLOURS[index % SYSTEM_COLOURS.len()]
}

// ---------------------------------------------------------------------------------------------
// report.json
// ---------------------------------------------------------------------------------------------

fn report_json(run: &RunReport) -> Result<Vec<u8>, DocumentError> {
    let document = JsonDocument {
        run,
        seed: SeedFigures {
            source: SEED_SOURCE,
            scale: SEED_SCALE,
            rows: &SEED_ROWS,
        },
    };
    let mut bytes = serde_json::to_vec_pretty(&document)?;
    bytes.push(b'\n');
    Ok(bytes)
}

// ---------------------------------------------------------------------------------------------
// report.md
// ---------------------------------------------------------------------------------------------

/// Systems in report order: the seed's comparison first, then any others by name.
fn systems_in_report_order(run: &RunReport) -> Vec<(PositioningSystem, &SystemReport)> {
    let mut systems: Vec<(PositioningSystem, &SystemReport)> =
        run.systems.iter().map(|(n, r)| (*n, r)).collect();
    systems.sort_by_key(|(system, _)| system.report_rank());
    systems
}

fn report_markdown(input: &ReportInput) -> String {
    let run = input.run;
    let mut md = String::new();
    md.push_str(&format!(
        "# Positioning comparison: {} (seed {})\n\n",
        run.scenario, run.seed
    ));
    push_run_facts(&mut md, run);
    push_comparison_table(&mut md, run);
    push_detail_table(&mut md, run);
    push_definitions(&mut md);
    push_plots(&mut md, input);
    push_stops(&mut md, run);
    push_refusals(&mut md, run);
    md
}

fn push_run_facts(md: &mut String, run: &RunReport) {
    md.push_str("## Run\n\n");
    md.push_str(&format!("- scenario: {}\n", run.scenario));
    md.push_str(&format!("- seed: {}\n", run.seed));
    md.push_str(&format!("- layout: {}\n", run.layout));
    md.push_str(&format!("- scale: 1:{}\n", run.scale));
    md.push_str(&format!(
        "- simulated duration: {:.1} s\n",
        run.sim_duration_s
    ));
    md.push_str(&format!(
        "- moves: {} of {} completed{}\n",
        run.moves_completed,
        run.moves_planned,
        if run.finished {
            ""
        } else {
            " (the run stopped before every move ended)"
        }
    ));
    md.push_str(&format!("- ground-truth samples: {}\n", run.truth_samples));
    for loco in &run.locos {
        md.push_str(&format!(
            "- locomotive {} ({}): {:.0} mm driven ({:.1} m full scale), top speed {:.0} mm/s \
             ({:.1} km/h full scale)\n",
            loco.id,
            loco.name,
            loco.distance_mm,
            loco.distance_full_scale_m,
            loco.max_speed_mm_per_s,
            loco.max_speed_full_scale_km_per_h
        ));
    }
    md.push('\n');
}

/// The comparison table's header, in the seed's shape.
const TABLE_HEADER: &str = "\
| system | samples | stationary | dynamic lateral max | consistency | rate | latency |
|---|---|---|---|---|---|---|
";

fn push_comparison_table(md: &mut String, run: &RunReport) {
    md.push_str("## Against the seed\n\n");
    md.push_str(&format!(
        "Model millimetres; full-scale figures in brackets at this run's 1:{}, the seed's at \
         1:{SEED_SCALE}. Stationary: max, RMS of the distance from each window's mean. Latency: \
         p50 / p95 / max. Seed rows from {SEED_SOURCE}.\n\n",
        run.scale
    ));
    md.push_str(TABLE_HEADER);
    let mut silent = Vec::new();
    for (name, system) in systems_in_report_order(run) {
        md.push_str(&system_row(name, system, run.scale));
        if system.samples == 0 {
            silent.push(name);
        }
    }
    for seed in &SEED_ROWS {
        md.push_str(&seed_row(seed));
    }
    md.push('\n');
    for name in &silent {
        md.push_str(&format!("{name}: no samples, so no figures.\n"));
    }
    if !silent.is_empty() {
        md.push('\n');
    }
}

fn system_row(name: PositioningSystem, system: &SystemReport, scale: f64) -> String {
    let stationary = system
        .stationary_mm
        .map(|s| format!("max {:.1}, RMS {:.1} mm", s.max, s.rms));
    let lateral_max = system.lateral_mm.map(|l| with_full_scale(l.max, scale));
    let consistency = system.consistency_mm.map(|c| with_full_scale(c, scale));
    let rate = system.rate_hz.map(|r| format!("{r:.1} Hz"));
    let latency = system
        .latency_ms
        .map(|l| format!("{:.1} / {:.1} / {:.1} ms", l.p50, l.p95, l.max));
    format!(
        "| {} (this run) | {} | {} | {} | {} | {} | {} |\n",
        name.display_name(),
        system.samples,
        or_missing(stationary),
        or_missing(lateral_max),
        or_missing(consistency),
        or_missing(rate),
        or_missing(latency),
    )
}

fn seed_row(seed: &SeedRow) -> String {
    format!(
        "| {} (seed) | {MISSING} | {} | {} | {} | {} | {} |\n",
        seed.system,
        seed.stationary_mm.as_published,
        seed.dynamic_lateral_max_mm.as_published,
        seed.consistency_mm.as_published,
        seed.rate_hz.as_published,
        seed.latency_ms.as_published,
    )
}

fn with_full_scale(model_mm: f64, scale: f64) -> String {
    format!("{model_mm:.1} mm ({:.2} m)", full_scale_m(model_mm, scale))
}

fn or_missing(figure: Option<String>) -> String {
    figure.unwrap_or_else(|| MISSING.to_string())
}

fn push_detail_table(md: &mut String, run: &RunReport) {
    md.push_str("## More figures\n\n");
    md.push_str(
        "| system | lateral RMS / p95 | along-track \\|error\\| p50 / p95 / max | longest gap | \
         correct track after switches | rejected | dropped frames |\n\
         |---|---|---|---|---|---|---|\n",
    );
    for (name, system) in systems_in_report_order(run) {
        let lateral = system
            .lateral_mm
            .map(|l| format!("{:.1} / {:.1} mm", l.rms, l.p95));
        let along_track = system
            .along_track_mm
            .map(|a| format!("{:.1} / {:.1} / {:.1} mm", a.p50, a.p95, a.max));
        let gap = system.longest_gap_ms.map(|g| format!("{g:.0} ms"));
        let correct_after_switches = system
            .correct_after_switches
            .map(|share| format!("{:.1} %", share * PERCENT));
        let rejected = system.rejected.as_ref().map(|by_reason| {
            if by_reason.is_empty() {
                "none".to_string()
            } else {
                by_reason
                    .iter()
                    .map(|(reason, count)| format!("{reason} {count}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            }
        });
        md.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} |\n",
            name.display_name(),
            or_missing(lateral),
            or_missing(along_track),
            or_missing(gap),
            or_missing(correct_after_switches),
            or_missing(rejected),
            or_missing(system.dropped_frames.map(|d| d.to_string())),
        ));
    }
    md.push('\n');
}

fn push_definitions(md: &mut String) {
    md.push_str("## Definitions\n\n");
    md.push_str(METRIC_SUMMARY);
    md.push_str(&format!(
        "\n\nEach figure is defined in full in {DEFINITIONS_SOURCE} in the yardmaster repository.\n\n"
    ));
}

fn push_plots(md: &mut String, input: &ReportInput) {
    let systems = &input.systems;
    md.push_str("## Plots\n\n");
    md.push_str(&format!(
        "Moving samples coloured by |lateral deviation| from 0 to {LATERAL_SCALE_MAX_MM:.0} mm \
         (the seed's Marvelmind maximum; beyond it the top colour), as the seed's Figs. 7 and 8.\n\n"
    ));
    for system in systems {
        md.push_str(&format!("### {}\n\n", system.system.display_name()));
        if system.samples.is_empty() {
            md.push_str(&format!("{}: no samples, so no plots.\n\n", system.system));
            continue;
        }
        let moving = system.samples.iter().filter(|s| s.moving).count();
        md.push_str(&format!(
            "{} samples, {moving} of them moving.\n\n",
            system.samples.len()
        ));
        md.push_str(&format!(
            "![{} on the plan]({})\n\n",
            system.system.name(),
            plan_file_name(system.system.name()),
        ));
        if has_lateral_plot(input, system.system) {
            md.push_str(&format!(
                "Lateral deviation per locomotive against the distance it had run since the \
                 run's start (the truth's odometer).\n\n![{} lateral deviation]({})\n\n",
                system.system.name(),
                lateral_file_name(system.system.name())
            ));
        } else {
            md.push_str(FUSED_ON_PLAN);
            md.push_str("\n\n");
        }
    }
    md.push_str(&format!(
        "### Distributions\n\n![error histograms]({HISTOGRAMS_FILE})\n\n"
    ));
}

fn push_stops(md: &mut String, run: &RunReport) {
    md.push_str("## Stops\n\n");
    if run.stops.is_empty() {
        md.push_str("No stops.\n\n");
        return;
    }
    let worst_error_mm = run
        .stops
        .iter()
        .map(|s| s.error_mm.abs())
        .fold(0.0, f64::max);
    let least_margin_mm = run
        .stops
        .iter()
        .map(|s| s.eoa_margin_mm)
        .fold(f64::INFINITY, f64::min);
    md.push_str(&format!(
        "Stops: {}; largest |stopping error| {worst_error_mm:.1} mm, least margin to the end of \
         authority {least_margin_mm:.1} mm{}.\n\n",
        run.stops.len(),
        if least_margin_mm < 0.0 {
            " (an end of authority was passed)"
        } else {
            ""
        }
    ));
    md.push_str("| loco | target | error (mm) | EoA margin (mm) |\n|---|---|---|---|\n");
    for stop in &run.stops {
        md.push_str(&format!(
            "| {} | {} | {:.1} | {:.1} |\n",
            stop.loco, stop.target, stop.error_mm, stop.eoa_margin_mm
        ));
    }
    md.push('\n');
}

fn push_refusals(md: &mut String, run: &RunReport) {
    md.push_str("## Refusals\n\n");
    if run.refusals.is_empty() {
        md.push_str("No refusals.\n");
        return;
    }
    let mut by_cause: BTreeMap<(&str, &str), (usize, f64)> = BTreeMap::new();
    for refusal in &run.refusals {
        let entry = by_cause
            .entry((refusal.by.as_str(), refusal.reason.as_str()))
            .or_insert((0, refusal.t_s));
        entry.0 += 1;
    }
    md.push_str(&format!("Refusals: {}.\n\n", run.refusals.len()));
    md.push_str("| by | reason | count | first at (s) |\n|---|---|---|---|\n");
    for ((by, reason), (count, first_t_s)) in by_cause {
        md.push_str(&format!("| {by} | {reason} | {count} | {first_t_s:.2} |\n"));
    }
}

// ---------------------------------------------------------------------------------------------
// Colours
// ---------------------------------------------------------------------------------------------

/// The colour of a |lateral deviation| on the fixed scale; at or beyond
/// [`LATERAL_SCALE_MAX_MM`] the top colour.
fn deviation_colour(abs_mm: f64) -> RGBColor {
    let last_stop = DEVIATION_STOPS.len() - 1;
    let ratio = abs_mm / LATERAL_SCALE_MAX_MM;
    let ratio = if ratio.is_nan() {
        0.0
    } else {
        ratio.clamp(0.0, 1.0)
    };
    let position = ratio * last_stop as f64;
    let below = (position.floor() as usize).min(last_stop);
    let above = (below + 1).min(last_stop);
    let frac = position - below as f64;
    let mix = |a: u8, b: u8| (f64::from(a) + (f64::from(b) - f64::from(a)) * frac).round() as u8;
    let (RGBColor(r0, g0, b0), RGBColor(r1, g1, b1)) =
        (DEVIATION_STOPS[below], DEVIATION_STOPS[above]);
    RGBColor(mix(r0, r1), mix(g0, g1), mix(b0, b1))
}

/// Moving samples with a finite position and deviation, smallest |deviation| first so the
/// largest are drawn on top.
fn moving_samples_by_deviation(samples: &[PlotSample]) -> Vec<PlotSample> {
    let mut moving: Vec<PlotSample> = samples
        .iter()
        .copied()
        .filter(|s| {
            s.moving && s.lateral_mm.is_finite() && s.xy.x_mm.is_finite() && s.xy.y_mm.is_finite()
        })
        .collect();
    moving.sort_by(|a, b| a.lateral_mm.abs().total_cmp(&b.lateral_mm.abs()));
    moving
}

fn encode_png(rgb: &[u8], width_px: u32, height_px: u32) -> Result<Vec<u8>, PlotError> {
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png).write_image(
        rgb,
        width_px,
        height_px,
        image::ExtendedColorType::Rgb8,
    )?;
    Ok(png)
}

fn text_style(font_px: u32, colour: &'static RGBColor) -> TextStyle<'static> {
    TextStyle::from((FONT_FAMILY, font_px).into_font()).color(colour)
}

// ---------------------------------------------------------------------------------------------
// plan-<system>.png
// ---------------------------------------------------------------------------------------------

/// The yard rectangle [`render_plan_png`] maps onto its picture: the room with its margin.
fn plan_frame(graph: &TrackGraph) -> Option<(Range<f64>, Range<f64>)> {
    let (lo, hi) = graph.room().bounds()?;
    Some((
        lo.x_mm - MARGIN_MM..hi.x_mm + MARGIN_MM,
        lo.y_mm - MARGIN_MM..hi.y_mm + MARGIN_MM,
    ))
}

fn plan_png(
    graph: &TrackGraph,
    run: &RunReport,
    system: &SystemSamples,
) -> Result<Vec<u8>, DocumentError> {
    let map = plan_map(graph, IMAGE_WIDTH_PX)?;
    let (plan_width_px, plan_height_px) = (map.width_px, map.height_px);
    let (x_range, y_range) = plan_frame(graph).ok_or(PlotError::Size {
        width_px: IMAGE_WIDTH_PX,
        height_px: 0,
    })?;
    let expected_height_px = (f64::from(plan_width_px) * (y_range.end - y_range.start)
        / (x_range.end - x_range.start))
        .round() as u32;
    if (plan_width_px, plan_height_px) != (IMAGE_WIDTH_PX, expected_height_px) {
        return Err(DocumentError::PlanFrame {
            expected_px: (IMAGE_WIDTH_PX, expected_height_px),
            actual_px: (plan_width_px, plan_height_px),
        });
    }
    let legend_px = legend_height_px(&map.left_out, plan_width_px);
    let height_px = PLAN_TITLE_STRIP_PX + plan_height_px + COLOUR_BAR_STRIP_PX + legend_px;
    let row_bytes = plan_width_px as usize * 3;
    let mut rgb = vec![u8::MAX; row_bytes * height_px as usize];
    let plan_start = row_bytes * PLAN_TITLE_STRIP_PX as usize;
    rgb[plan_start..plan_start + map.rgb.len()].copy_from_slice(&map.rgb);
    let moving = moving_samples_by_deviation(&system.samples);
    {
        let root =
            BitMapBackend::with_buffer(&mut rgb, (plan_width_px, height_px)).into_drawing_area();
        root.draw(&Text::new(
            format!(
                "{}: {} moving samples coloured by |lateral deviation| ({}, seed {})",
                system.system.display_name(),
                moving.len(),
                run.scenario,
                run.seed
            ),
            (COLOUR_BAR_LEFT_PX, PLAN_TITLE_TOP_PX),
            text_style(TITLE_FONT_PX, &BLACK),
        ))
        .map_err(draw_error)?;
        let plan_area = root
            .clone()
            .shrink((0, PLAN_TITLE_STRIP_PX), (plan_width_px, plan_height_px));
        let mut chart = ChartBuilder::on(&plan_area)
            .build_cartesian_2d(x_range, y_range)
            .map_err(draw_error)?;
        chart
            .draw_series(moving.iter().map(|s| {
                Circle::new(
                    (s.xy.x_mm, s.xy.y_mm),
                    PLAN_DOT_RADIUS_PX,
                    deviation_colour(s.lateral_mm.abs()).filled(),
                )
            }))
            .map_err(draw_error)?;
        let bar_area = root.clone().shrink(
            (0, PLAN_TITLE_STRIP_PX + plan_height_px),
            (plan_width_px, COLOUR_BAR_STRIP_PX),
        );
        draw_colour_bar(&bar_area)?;
        let legend_area = root.clone().shrink(
            (
                0,
                PLAN_TITLE_STRIP_PX + plan_height_px + COLOUR_BAR_STRIP_PX,
            ),
            (plan_width_px, legend_px),
        );
        draw_plan_legend(&legend_area, map.px_per_mm, &map.left_out)?;
        root.present().map_err(draw_error)?;
    }
    Ok(encode_png(&rgb, plan_width_px, height_px)?)
}

/// The colour scale as a horizontal bar with ticks every [`COLOUR_BAR_TICK_MM`].
fn draw_colour_bar(area: &DrawingArea<BitMapBackend<'_>, Shift>) -> Result<(), PlotError> {
    let bottom_px = COLOUR_BAR_TOP_PX + COLOUR_BAR_HEIGHT_PX;
    for dx_px in 0..COLOUR_BAR_WIDTH_PX {
        let abs_mm = LATERAL_SCALE_MAX_MM * f64::from(dx_px) / f64::from(COLOUR_BAR_WIDTH_PX - 1);
        let x_px = COLOUR_BAR_LEFT_PX + dx_px;
        area.draw(&Rectangle::new(
            [(x_px, COLOUR_BAR_TOP_PX), (x_px + 1, bottom_px)],
            deviation_colour(abs_mm).filled(),
        ))
        .map_err(draw_error)?;
    }
    area.draw(&Rectangle::new(
        [
            (COLOUR_BAR_LEFT_PX, COLOUR_BAR_TOP_PX),
            (COLOUR_BAR_LEFT_PX + COLOUR_BAR_WIDTH_PX, bottom_px),
        ],
        BLACK.stroke_width(1),
    ))
    .map_err(draw_error)?;
    let ticks = (LATERAL_SCALE_MAX_MM / COLOUR_BAR_TICK_MM).round() as i32;
    for tick in 0..=ticks {
        let x_px = COLOUR_BAR_LEFT_PX + tick * (COLOUR_BAR_WIDTH_PX - 1) / ticks.max(1);
        area.draw(&PathElement::new(
            vec![(x_px, bottom_px), (x_px, bottom_px + COLOUR_BAR_TICK_PX)],
            BLACK.stroke_width(1),
        ))
        .map_err(draw_error)?;
        let value_mm = f64::from(tick) * COLOUR_BAR_TICK_MM;
        let label = if tick == ticks {
            format!("≥{value_mm:.0}")
        } else {
            format!("{value_mm:.0}")
        };
        area.draw(&Text::new(
            label,
            (
                x_px + COLOUR_BAR_LABEL_OFFSET_PX.0,
                bottom_px + COLOUR_BAR_TICK_PX + COLOUR_BAR_LABEL_OFFSET_PX.1,
            ),
            text_style(LABEL_FONT_PX, &BLACK),
        ))
        .map_err(draw_error)?;
    }
    let caption = [
        "|lateral deviation| (mm)".to_string(),
        format!("{LATERAL_SCALE_MAX_MM:.0} mm: the seed's Marvelmind max"),
    ];
    let caption_x_px = COLOUR_BAR_LEFT_PX + COLOUR_BAR_WIDTH_PX + COLOUR_BAR_CAPTION_GAP_PX;
    for (line, text) in (0..).zip(caption) {
        area.draw(&Text::new(
            text,
            (
                caption_x_px,
                COLOUR_BAR_TOP_PX + line * COLOUR_BAR_CAPTION_LINE_PX,
            ),
            text_style(LABEL_FONT_PX, &BLACK),
        ))
        .map_err(draw_error)?;
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// lateral-<system>.png
// ---------------------------------------------------------------------------------------------

/// Smallest multiple of `step` at or above `value`, at least `floor`.
fn rounded_up(value: f64, step: f64, floor: f64) -> f64 {
    if value.is_finite() {
        ((value / step).ceil() * step).max(floor)
    } else {
        floor
    }
}

/// `lateral-<system>.png`: one panel per locomotive, its moving samples' signed lateral deviation
/// against the distance it had run, with the seed's maxima as reference lines.
fn lateral_png(system: &SystemSamples) -> Result<Vec<u8>, PlotError> {
    register_bundled_font();
    let mut by_loco: BTreeMap<LocoId, Vec<PlotSample>> = BTreeMap::new();
    for sample in moving_samples_by_deviation(&system.samples) {
        by_loco.entry(sample.loco).or_default().push(sample);
    }
    let panels = by_loco.len().max(1) as u32;
    let (width_px, height_px) = (IMAGE_WIDTH_PX, LATERAL_PLOT_HEIGHT_PX * panels);
    let mut rgb = vec![u8::MAX; width_px as usize * height_px as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (width_px, height_px)).into_drawing_area();
        let areas = root.split_evenly((panels as usize, 1));
        for (area, (loco, moving)) in areas.iter().zip(&by_loco) {
            draw_lateral_panel(area, system.system, *loco, moving)?;
        }
        root.present().map_err(draw_error)?;
    }
    encode_png(&rgb, width_px, height_px)
}

/// One locomotive's panel of [`lateral_png`].
fn draw_lateral_panel(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    system: PositioningSystem,
    loco: LocoId,
    moving: &[PlotSample],
) -> Result<(), PlotError> {
    let s_m: Vec<f64> = moving
        .iter()
        .map(|s| s.along_track_mm / MM_PER_M)
        .filter(|s| s.is_finite())
        .collect();
    let (s_lo_m, s_hi_m) = match (
        s_m.iter().copied().reduce(f64::min),
        s_m.iter().copied().reduce(f64::max),
    ) {
        (Some(lo), Some(hi)) if hi > lo => (lo, hi),
        (Some(lo), _) => (lo - 1.0, lo + 1.0),
        _ => (0.0, 1.0),
    };
    let max_abs_mm = moving
        .iter()
        .map(|s| s.lateral_mm.abs())
        .fold(0.0, f64::max);
    let half_range_mm = rounded_up(max_abs_mm, LATERAL_RANGE_STEP_MM, LATERAL_SCALE_MAX_MM);
    let mut chart = ChartBuilder::on(area)
        .caption(
            format!(
                "{}, loco {}: lateral deviation of {} moving samples",
                system.display_name(),
                loco.0,
                moving.len()
            ),
            text_style(TITLE_FONT_PX, &BLACK),
        )
        .margin(CHART_MARGIN_PX)
        .x_label_area_size(X_LABEL_AREA_PX)
        .y_label_area_size(Y_LABEL_AREA_PX)
        .build_cartesian_2d(s_lo_m..s_hi_m, -half_range_mm..half_range_mm)
        .map_err(draw_error)?;
    chart
        .configure_mesh()
        .x_desc(format!(
            "distance loco {} had run since the run's start, by the truth's odometer (m)",
            loco.0
        ))
        .y_desc("lateral deviation (mm)")
        .label_style(text_style(LABEL_FONT_PX, &BLACK))
        .axis_desc_style(text_style(AXIS_DESC_FONT_PX, &BLACK))
        .draw()
        .map_err(draw_error)?;
    for (max_mm, seed_system) in SEED_LATERAL_MAXIMA_MM {
        for sign in [1.0, -1.0] {
            chart
                .draw_series(LineSeries::new(
                    [(s_lo_m, sign * max_mm), (s_hi_m, sign * max_mm)],
                    SEED_LINE.stroke_width(1),
                ))
                .map_err(draw_error)?;
        }
        chart
            .draw_series(std::iter::once(Text::new(
                format!("seed {seed_system} max {max_mm:.0} mm"),
                (s_lo_m, max_mm),
                text_style(LABEL_FONT_PX, &SEED_LINE),
            )))
            .map_err(draw_error)?;
    }
    chart
        .draw_series(moving.iter().map(|s| {
            Circle::new(
                (s.along_track_mm / MM_PER_M, s.lateral_mm),
                LATERAL_DOT_RADIUS_PX,
                deviation_colour(s.lateral_mm.abs()).filled(),
            )
        }))
        .map_err(draw_error)?;
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// histograms.png
// ---------------------------------------------------------------------------------------------

/// Counts of `values` in `bins` equal bins over `lo..hi`; values beyond go to the end bins,
/// non-finite values are left out. Empty for no bins or an empty range.
fn histogram(values: &[f64], lo: f64, hi: f64, bins: usize) -> Vec<usize> {
    let width = (hi - lo) / bins as f64;
    let Some(last_bin) = bins.checked_sub(1) else {
        return Vec::new();
    };
    if !width.is_finite() || width <= 0.0 {
        return Vec::new();
    }
    let mut counts = vec![0; bins];
    for value in values.iter().filter(|v| v.is_finite()) {
        let bin = ((value - lo) / width).floor().clamp(0.0, last_bin as f64) as usize;
        if let Some(count) = counts.get_mut(bin) {
            *count += 1;
        }
    }
    counts
}

/// One panel of `histograms.png`: each system's values over `±half_range_mm`.
struct HistogramPanel<'a> {
    title: String,
    x_desc: &'a str,
    /// What the panel says when no system has a value.
    empty_note: &'a str,
    half_range_mm: f64,
    /// (system, colour, values).
    series: Vec<(PositioningSystem, RGBColor, Vec<f64>)>,
}

/// `histograms.png`: along-track error and lateral deviation, each system a bar series (not the
/// fused system's lateral deviation when `fused_on_reference`: it is zero by construction).
fn histograms_png(
    systems: &[SystemSamples],
    fused_on_reference: bool,
) -> Result<Vec<u8>, PlotError> {
    let coloured = || {
        systems
            .iter()
            .enumerate()
            .map(|(index, system)| (system, system_colour(index)))
    };
    let errors: Vec<(PositioningSystem, RGBColor, Vec<f64>)> = coloured()
        .map(|(system, colour)| {
            let values = system
                .samples
                .iter()
                .filter_map(|s| s.error_mm)
                .filter(|e| e.is_finite())
                .collect();
            (system.system, colour, values)
        })
        .filter(|(_, _, values): &(_, _, Vec<f64>)| !values.is_empty())
        .collect();
    let laterals: Vec<(PositioningSystem, RGBColor, Vec<f64>)> = coloured()
        .filter(|(system, _)| !(fused_on_reference && system.system == PositioningSystem::Fused))
        .map(|(system, colour)| {
            let values = moving_samples_by_deviation(&system.samples)
                .iter()
                .map(|s| s.lateral_mm)
                .collect();
            (system.system, colour, values)
        })
        .filter(|(_, _, values): &(_, _, Vec<f64>)| !values.is_empty())
        .collect();
    let mut abs_errors_mm: Vec<f64> = errors
        .iter()
        .flat_map(|(_, _, values)| values.iter().map(|e| e.abs()))
        .collect();
    abs_errors_mm.sort_by(f64::total_cmp);
    let error_half_range_mm = rounded_up(
        percentile(&abs_errors_mm, ALONG_TRACK_RANGE_QUANTILE).unwrap_or(0.0),
        ALONG_TRACK_RANGE_STEP_MM,
        LATERAL_SCALE_MAX_MM,
    );
    let panels = [
        HistogramPanel {
            title: "along-track error against ground truth".into(),
            x_desc: "along-track error (mm); end bins hold the values beyond",
            empty_note: "no along-track error: the run has no ground truth",
            half_range_mm: error_half_range_mm,
            series: errors,
        },
        HistogramPanel {
            title: if fused_on_reference {
                "lateral deviation of moving samples (not fused: zero on its own plan)".into()
            } else {
                "lateral deviation of moving samples".into()
            },
            x_desc: "lateral deviation (mm); end bins hold the values beyond",
            empty_note: "no moving samples",
            half_range_mm: LATERAL_SCALE_MAX_MM,
            series: laterals,
        },
    ];
    let (width_px, height_px) = (IMAGE_WIDTH_PX, HISTOGRAM_PANEL_HEIGHT_PX * 2);
    let mut rgb = vec![u8::MAX; width_px as usize * height_px as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (width_px, height_px)).into_drawing_area();
        let (top, bottom) = root.split_vertically(HISTOGRAM_PANEL_HEIGHT_PX);
        for (area, panel) in [top, bottom].iter().zip(&panels) {
            draw_histogram_panel(area, panel)?;
        }
        root.present().map_err(draw_error)?;
    }
    encode_png(&rgb, width_px, height_px)
}

fn draw_histogram_panel(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    panel: &HistogramPanel,
) -> Result<(), PlotError> {
    let (lo, hi) = (-panel.half_range_mm, panel.half_range_mm);
    let bin_width = (hi - lo) / HISTOGRAM_BINS as f64;
    let shares_percent: Vec<Vec<f64>> = panel
        .series
        .iter()
        .map(|(_, _, values)| {
            let total = values.len().max(1) as f64;
            histogram(values, lo, hi, HISTOGRAM_BINS)
                .into_iter()
                .map(|count| count as f64 / total * PERCENT)
                .collect()
        })
        .collect();
    let top_percent =
        shares_percent.iter().flatten().copied().fold(1.0, f64::max) * HISTOGRAM_HEADROOM;
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, text_style(TITLE_FONT_PX, &BLACK))
        .margin(CHART_MARGIN_PX)
        .x_label_area_size(X_LABEL_AREA_PX)
        .y_label_area_size(Y_LABEL_AREA_PX)
        .build_cartesian_2d(lo..hi, 0.0..top_percent)
        .map_err(draw_error)?;
    chart
        .configure_mesh()
        .x_desc(panel.x_desc)
        .y_desc("share of the system's samples (%)")
        .label_style(text_style(LABEL_FONT_PX, &BLACK))
        .axis_desc_style(text_style(AXIS_DESC_FONT_PX, &BLACK))
        .draw()
        .map_err(draw_error)?;
    if panel.series.is_empty() {
        chart
            .draw_series(std::iter::once(Text::new(
                panel.empty_note.to_string(),
                (lo + bin_width, top_percent / 2.0),
                text_style(TITLE_FONT_PX, &BLACK),
            )))
            .map_err(draw_error)?;
        return Ok(());
    }
    let bar_width = bin_width * HISTOGRAM_BAR_FILL / panel.series.len() as f64;
    let gap = bin_width * (1.0 - HISTOGRAM_BAR_FILL) / 2.0;
    for (index, ((name, colour, _), shares)) in panel.series.iter().zip(&shares_percent).enumerate()
    {
        let colour = *colour;
        let offset = gap + bar_width * index as f64;
        chart
            .draw_series(shares.iter().enumerate().map(|(bin, share)| {
                let x0 = lo + bin_width * bin as f64 + offset;
                Rectangle::new([(x0, 0.0), (x0 + bar_width, *share)], colour.filled())
            }))
            .map_err(draw_error)?
            .label(name.display_name().to_string())
            .legend(move |(x, y)| {
                Rectangle::new(
                    [
                        (x, y - LEGEND_SWATCH_HALF_PX),
                        (x + 2 * LEGEND_SWATCH_HALF_PX, y + LEGEND_SWATCH_HALF_PX),
                    ],
                    colour.filled(),
                )
            });
    }
    chart
        .configure_series_labels()
        .label_font(text_style(LABEL_FONT_PX, &BLACK))
        .background_style(WHITE)
        .border_style(BLACK)
        .draw()
        .map_err(draw_error)?;
    Ok(())
}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a None or an Err in a test is a test failure"
)]
mod tests {
    use super::*;
    use crate::plan::builtin_layout;
    use crate::stats::metrics::Percentiles;
    use crate::stats::report::{
        LateralFigures, LocoReport, RefusalReport, StationaryFigures, StopReport, WallFigures,
    };

    const LAYOUT: &str = "tiny-loop";
    /// A deviation beyond the colour scale's top.
    const BEYOND_SCALE_MM: f64 = 80.0;
    const WHITE_RGB: [u8; 3] = [u8::MAX; 3];

    fn graph() -> TrackGraph {
        builtin_layout(LAYOUT).unwrap().unwrap()
    }

    fn hand_made_run() -> RunReport {
        let marvelmind = SystemReport {
            samples: 8500,
            rate_hz: Some(84.72),
            longest_gap_ms: Some(130.0),
            lateral_mm: Some(LateralFigures {
                max: 41.25,
                rms: 12.5,
                p95: 30.0,
            }),
            along_track_mm: Some(Percentiles {
                p50: 10.0,
                p95: 35.5,
                max: 60.25,
            }),
            stationary_mm: Some(StationaryFigures {
                max: 3.25,
                rms: 1.125,
            }),
            consistency_mm: Some(9.5),
            rejected: Some(BTreeMap::from([("jump".to_string(), 12)])),
            ..SystemReport::default()
        };
        let camera = SystemReport {
            samples: 0,
            ..SystemReport::default()
        };
        let fused = SystemReport {
            samples: 10_000,
            rate_hz: Some(100.0),
            longest_gap_ms: Some(10.0),
            lateral_mm: Some(LateralFigures {
                max: 8.0,
                rms: 2.0,
                p95: 5.0,
            }),
            latency_ms: Some(Percentiles {
                p50: 20.0,
                p95: 35.25,
                max: 50.0,
            }),
            correct_after_switches: Some(0.975),
            ..SystemReport::default()
        };
        RunReport {
            seed: 7,
            scenario: "loop-twice".into(),
            layout: LAYOUT.into(),
            scale: 32.0,
            sim_duration_s: 100.0,
            wall: WallFigures::new(3.5, 100.0),
            finished: true,
            ended_by: None,
            moves_planned: 2,
            moves_completed: 2,
            truth_samples: 10_000,
            locos: vec![LocoReport {
                id: 1,
                name: "V60".into(),
                distance_mm: 20_000.0,
                distance_full_scale_m: 640.0,
                moves_planned: 2,
                moves_completed: 2,
                max_speed_mm_per_s: 250.0,
                max_speed_full_scale_km_per_h: 28.8,
            }],
            systems: BTreeMap::from([
                (PositioningSystem::Marvelmind, marvelmind),
                (PositioningSystem::Camera, camera),
                (PositioningSystem::Fused, fused),
            ]),
            stops: vec![StopReport {
                loco: 1,
                target: "north".into(),
                error_mm: -4.5,
                eoa_margin_mm: 95.5,
            }],
            refusals: vec![
                RefusalReport {
                    t_s: 1.5,
                    loco: 1,
                    by: "dispatcher".into(),
                    reason: "route occupied".into(),
                },
                RefusalReport {
                    t_s: 2.5,
                    loco: 1,
                    by: "dispatcher".into(),
                    reason: "route occupied".into(),
                },
            ],
        }
    }

    /// Samples along every edge of the plan, with `lateral_mm` cycling through the colour
    /// scale (and beyond it); every fourth stands still.
    fn samples_along_the_plan(
        graph: &TrackGraph,
        lateral_of: impl Fn(usize) -> f64,
    ) -> Vec<PlotSample> {
        let mut along_mm = 0.0;
        let mut samples = Vec::new();
        for edge in graph.edges() {
            for (s_mm, pose) in edge.geometry.sample(50.0) {
                let index = samples.len();
                samples.push(PlotSample {
                    // Two locomotives, taking turns.
                    loco: LocoId(1 + u16::from(index % 2 == 1)),
                    xy: pose.at,
                    lateral_mm: lateral_of(index),
                    along_track_mm: along_mm + s_mm,
                    error_mm: Some((index % 21) as f64 - 10.0),
                    moving: index % 4 != 3,
                });
            }
            along_mm += edge.length_mm();
        }
        samples
    }

    fn three_systems(graph: &TrackGraph) -> Vec<SystemSamples> {
        let cycle = |i: usize| [0.0, 15.0, -30.0, BEYOND_SCALE_MM][i % 4];
        vec![
            SystemSamples {
                system: PositioningSystem::Marvelmind,
                samples: samples_along_the_plan(graph, cycle),
            },
            SystemSamples {
                system: PositioningSystem::Camera,
                samples: samples_along_the_plan(graph, |i| cycle(i) / 4.0),
            },
            SystemSamples {
                system: PositioningSystem::Fused,
                samples: samples_along_the_plan(graph, |i| cycle(i) / 2.0),
            },
        ]
    }

    fn file<'f>(files: &'f [ReportFile], name: &str) -> &'f ReportFile {
        files.iter().find(|f| f.name == name).unwrap()
    }

    fn markdown(files: &[ReportFile]) -> String {
        String::from_utf8(file(files, "report.md").bytes.clone()).unwrap()
    }

    fn pixel(image: &image::RgbImage, (x, y): (i32, i32)) -> [u8; 3] {
        image
            .get_pixel(u32::try_from(x).unwrap(), u32::try_from(y).unwrap())
            .0
    }

    fn rgb(colour: RGBColor) -> [u8; 3] {
        [colour.0, colour.1, colour.2]
    }

    #[test]
    fn the_files_have_the_expected_names() {
        let graph = graph();
        let run = hand_made_run();
        let input = ReportInput {
            graph: &graph,
            run: &run,
            systems: three_systems(&graph),
            fused_on_reference: false,
        };
        let names: Vec<String> = report_files(&input)
            .unwrap()
            .into_iter()
            .map(|f| f.name)
            .collect();
        assert_eq!(
            names,
            [
                "report.md",
                "report.json",
                "plan-marvelmind.png",
                "lateral-marvelmind.png",
                "plan-camera.png",
                "lateral-camera.png",
                "plan-fused.png",
                "lateral-fused.png",
                "histograms.png",
            ]
        );
    }

    #[test]
    fn the_fused_system_on_its_own_plan_has_no_lateral_plot_and_says_why() {
        let graph = graph();
        let run = hand_made_run();
        let files = report_files(&ReportInput {
            graph: &graph,
            run: &run,
            systems: three_systems(&graph),
            fused_on_reference: true,
        })
        .unwrap();
        assert!(files.iter().all(|f| f.name != "lateral-fused.png"));
        assert!(files.iter().any(|f| f.name == "lateral-camera.png"));
        let md = markdown(&files);
        assert!(md.contains(FUSED_ON_PLAN), "{md}");
        assert!(!md.contains("](lateral-fused.png)"));
        assert!(md.contains("against the distance it had run since the run's start"));
    }

    #[test]
    fn a_lateral_plot_has_a_panel_per_locomotive() {
        let graph = graph();
        let one = SystemSamples {
            system: PositioningSystem::Marvelmind,
            samples: samples_along_the_plan(&graph, |_| 5.0)
                .into_iter()
                .filter(|s| s.loco == LocoId(1))
                .collect(),
        };
        let both = SystemSamples {
            system: PositioningSystem::Marvelmind,
            samples: samples_along_the_plan(&graph, |_| 5.0),
        };
        let height = |system: &SystemSamples| {
            image::load_from_memory(&lateral_png(system).unwrap())
                .unwrap()
                .height()
        };
        assert_eq!(height(&one), LATERAL_PLOT_HEIGHT_PX);
        assert_eq!(height(&both), 2 * LATERAL_PLOT_HEIGHT_PX);
    }

    #[test]
    fn the_plan_png_shows_the_plan_and_the_scale_extremes_at_the_samples() {
        let graph = graph();
        let run = hand_made_run();
        let samples = samples_along_the_plan(&graph, |i| [0.0, BEYOND_SCALE_MM][i % 2]);
        let system = SystemSamples {
            system: PositioningSystem::Marvelmind,
            samples: samples.clone(),
        };
        let png = plan_png(&graph, &run, &system).unwrap();
        let image = image::load_from_memory(&png).unwrap().to_rgb8();
        let map = plan_map(&graph, IMAGE_WIDTH_PX).unwrap();
        let legend_px = legend_height_px(&map.left_out, IMAGE_WIDTH_PX);
        let plan = image::RgbImage::from_raw(map.width_px, map.height_px, map.rgb).unwrap();
        assert_eq!(
            image.dimensions(),
            (
                IMAGE_WIDTH_PX,
                PLAN_TITLE_STRIP_PX + plan.height() + COLOUR_BAR_STRIP_PX + legend_px
            )
        );
        // The plan lies under the title strip: a pixel the dots leave alone is the plan's.
        let corner = (5, 5);
        assert_eq!(
            image.get_pixel(corner.0, corner.1 + PLAN_TITLE_STRIP_PX),
            plan.get_pixel(corner.0, corner.1)
        );
        // Where each moving sample lies, the dot has its exact colour at the centre.
        let mut frame_buffer = vec![0; plan.as_raw().len()];
        let area =
            BitMapBackend::with_buffer(&mut frame_buffer, plan.dimensions()).into_drawing_area();
        let (x_range, y_range) = plan_frame(&graph).unwrap();
        let chart = ChartBuilder::on(&area)
            .build_cartesian_2d(x_range, y_range)
            .unwrap();
        let low = rgb(deviation_colour(0.0));
        let high = rgb(deviation_colour(LATERAL_SCALE_MAX_MM));
        let (mut lows, mut highs) = (0, 0);
        for sample in samples.iter().filter(|s| s.moving) {
            let (x, y) = chart.backend_coord(&(sample.xy.x_mm, sample.xy.y_mm));
            let at = pixel(&image, (x, y + PLAN_TITLE_STRIP_PX as i32));
            if sample.lateral_mm == 0.0 && at == low {
                lows += 1;
            }
            if sample.lateral_mm == BEYOND_SCALE_MM && at == high {
                highs += 1;
            }
        }
        // A dot drawn later may cover a neighbour's centre; most must show.
        let moving = samples.iter().filter(|s| s.moving).count();
        assert!(
            lows + highs > moving * 3 / 4,
            "{lows} + {highs} of {moving}"
        );
        assert!(lows > 0 && highs > 0);
        // The colour bar shows both ends of the scale.
        let bar_y = (PLAN_TITLE_STRIP_PX + plan.height()) as i32 + COLOUR_BAR_TOP_PX + 5;
        assert_eq!(pixel(&image, (COLOUR_BAR_LEFT_PX + 1, bar_y)), low);
        assert_eq!(
            pixel(
                &image,
                (COLOUR_BAR_LEFT_PX + COLOUR_BAR_WIDTH_PX - 2, bar_y)
            ),
            high
        );
    }

    #[test]
    fn the_lateral_and_histogram_pngs_decode_with_their_sizes_and_are_not_blank() {
        let graph = graph();
        let run = hand_made_run();
        let systems = three_systems(&graph);
        let files = report_files(&ReportInput {
            graph: &graph,
            run: &run,
            systems,
            fused_on_reference: false,
        })
        .unwrap();
        let lateral = image::load_from_memory(&file(&files, "lateral-camera.png").bytes)
            .unwrap()
            .to_rgb8();
        // A panel for each of the samples' two locomotives.
        assert_eq!(
            lateral.dimensions(),
            (IMAGE_WIDTH_PX, 2 * LATERAL_PLOT_HEIGHT_PX)
        );
        let low = rgb(deviation_colour(0.0));
        assert!(lateral.pixels().filter(|p| p.0 == low).count() > 100);
        let histograms = image::load_from_memory(&file(&files, HISTOGRAMS_FILE).bytes)
            .unwrap()
            .to_rgb8();
        assert_eq!(
            histograms.dimensions(),
            (IMAGE_WIDTH_PX, 2 * HISTOGRAM_PANEL_HEIGHT_PX)
        );
        for index in 0..3 {
            let colour = rgb(system_colour(index));
            let bars = histograms.pixels().filter(|p| p.0 == colour).count();
            assert!(bars > 1000, "system {index}: {bars} pixels");
        }
        let non_white = histograms.pixels().filter(|p| p.0 != WHITE_RGB).count();
        assert!(non_white > 10_000);
        let total_bytes: usize = files.iter().map(|f| f.bytes.len()).sum();
        assert!(total_bytes < 5_000_000, "{total_bytes} bytes");
    }

    #[test]
    fn report_md_has_the_seed_table_and_a_row_per_system() {
        let graph = graph();
        let run = hand_made_run();
        let files = report_files(&ReportInput {
            graph: &graph,
            run: &run,
            systems: three_systems(&graph),
            fused_on_reference: false,
        })
        .unwrap();
        let md = markdown(&files);
        assert!(md.starts_with("# Positioning comparison: loop-twice (seed 7)\n"));
        for fact in [
            "- scenario: loop-twice",
            "- seed: 7",
            "- layout: tiny-loop",
            "- scale: 1:32",
        ] {
            assert!(md.contains(fact), "{fact}");
        }
        assert!(md.contains("- simulated duration: 100.0 s"));
        let table = md.split_once(TABLE_HEADER).unwrap().1;
        let rows: Vec<&str> = table.lines().take_while(|l| l.starts_with('|')).collect();
        assert_eq!(
            rows,
            [
                "| Marvelmind (this run) | 8500 | max 3.2, RMS 1.1 mm | 41.2 mm (1.32 m) | \
                 9.5 mm (0.30 m) | 84.7 Hz | – |",
                "| camera (this run) | 0 | – | – | – | – | – |",
                "| fused (this run) | 10000 | – | 8.0 mm (0.26 m) | – | 100.0 Hz | \
                 20.0 / 35.2 / 50.0 ms |",
                "| Marvelmind (seed) | – | – | 60 mm (1.92 m full scale) | 15 mm (0.48 m) | \
                 ~85 Hz after filter | ~60 ms at 16 Hz (published by Marvelmind) |",
                "| cameras (MATLAB) (seed) | – | no deviation seen | 37 mm | 12 mm | \
                 not real-time | not real-time |",
            ]
        );
        assert!(md.contains(
            "| Marvelmind | 12.5 / 30.0 mm | 10.0 / 35.5 / 60.2 mm | 130 ms | – | jump 12 | – |"
        ));
        assert!(md.contains("| fused | 2.0 / 5.0 mm | – | 10 ms | 97.5 % | – | – |"));
        assert!(md.contains("- **Consistency**: over repeated journeys of one route"));
        assert!(md.contains("defined in full in docs/metrics.md"));
        assert!(md.contains("![marvelmind on the plan](plan-marvelmind.png)"));
        assert!(md.contains("![fused lateral deviation](lateral-fused.png)"));
        assert!(md.contains("![error histograms](histograms.png)"));
        assert!(md.contains("Stops: 1; largest |stopping error| 4.5 mm"));
        assert!(md.contains("| 1 | north | -4.5 | 95.5 |"));
        assert!(md.contains("| dispatcher | route occupied | 2 | 1.50 |"));
    }

    #[test]
    fn report_json_round_trips_the_run_and_carries_the_seed() {
        let run = hand_made_run();
        let json: serde_json::Value = serde_json::from_slice(&report_json(&run).unwrap()).unwrap();
        let back: RunReport = serde_json::from_value(json["run"].clone()).unwrap();
        assert_eq!(back, run);
        assert_eq!(json["seed"]["scale"], SEED_SCALE);
        assert_eq!(json["seed"]["rows"][0]["system"], "Marvelmind");
        assert_eq!(
            json["seed"]["rows"][0]["dynamic_lateral_max_mm"]["value"],
            60.0
        );
        assert_eq!(json["seed"]["rows"][1]["consistency_mm"]["value"], 12.0);
        assert!(json["seed"]["rows"][1]["rate_hz"]["value"].is_null());
    }

    #[test]
    fn a_system_without_samples_says_so_and_gets_no_plots() {
        let graph = graph();
        let run = hand_made_run();
        let mut systems = three_systems(&graph);
        systems[1].samples.clear();
        let files = report_files(&ReportInput {
            graph: &graph,
            run: &run,
            systems,
            fused_on_reference: false,
        })
        .unwrap();
        let md = markdown(&files);
        assert!(md.contains("camera: no samples, so no figures."));
        assert!(md.contains("camera: no samples, so no plots."));
        assert!(!md.contains("plan-camera.png"));
        assert!(files.iter().all(|f| !f.name.ends_with("-camera.png")));
        assert!(files.iter().any(|f| f.name == HISTOGRAMS_FILE));
    }

    #[test]
    fn no_samples_and_no_truth_at_all_still_give_a_report() {
        let graph = graph();
        let run = hand_made_run();
        let systems = vec![SystemSamples {
            system: PositioningSystem::Marvelmind,
            samples: Vec::new(),
        }];
        let files = report_files(&ReportInput {
            graph: &graph,
            run: &run,
            systems,
            fused_on_reference: false,
        })
        .unwrap();
        let names: Vec<&str> = files.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names, ["report.md", "report.json", HISTOGRAMS_FILE]);
        assert!(image::load_from_memory(&file(&files, HISTOGRAMS_FILE).bytes).is_ok());
    }

    #[test]
    fn a_system_given_twice_is_refused() {
        let graph = graph();
        let run = hand_made_run();
        let samples = |system| SystemSamples {
            system,
            samples: Vec::new(),
        };
        let input = ReportInput {
            graph: &graph,
            run: &run,
            systems: vec![
                samples(PositioningSystem::Camera),
                samples(PositioningSystem::Camera),
            ],
            fused_on_reference: false,
        };
        assert!(matches!(
            report_files(&input),
            Err(DocumentError::DuplicateSystem {
                system: PositioningSystem::Camera
            })
        ));
    }

    #[test]
    fn histogram_counts_outliers_in_the_end_bins_and_skips_nan() {
        let values = [-100.0, -10.0, -0.5, 0.0, 9.99, 10.0, 1e9, f64::NAN];
        assert_eq!(histogram(&values, -10.0, 10.0, 4), vec![2, 1, 1, 3]);
        assert!(histogram(&values, 0.0, 0.0, 4).is_empty());
        assert!(histogram(&values, -1.0, 1.0, 0).is_empty());
    }

    #[test]
    fn the_colour_scale_runs_from_its_first_to_its_last_stop() {
        assert_eq!(deviation_colour(0.0), DEVIATION_STOPS[0]);
        assert_eq!(
            deviation_colour(LATERAL_SCALE_MAX_MM / 2.0),
            DEVIATION_STOPS[2]
        );
        assert_eq!(deviation_colour(LATERAL_SCALE_MAX_MM), DEVIATION_STOPS[4]);
        assert_eq!(deviation_colour(1e9), DEVIATION_STOPS[4]);
        assert_eq!(deviation_colour(f64::NAN), DEVIATION_STOPS[0]);
    }
}
