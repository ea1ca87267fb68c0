//! Comparison: the seed's table shape (stationary / dynamic lateral max / consistency / rate /
//! latency per system, as in the report) updated live, and plots of the lateral deviation along
//! the track and over time.
//!
//! A function of the [`Comparison`] the app folds the snapshots into (src/gui/comparison.rs says
//! what each figure is and what the window holds); the seed's rows are the report's
//! ([`SEED_ROWS`]).

use egui::{Color32, RichText, Ui};
use egui_plot::{HLine, Legend, LineStyle, Plot, PlotPoints, Points};

use crate::measure::SensorSystem;
use crate::stats::PositioningSystem;
use crate::stats::document::SEED_ROWS;
use crate::stats::report::SystemReport;

use super::super::comparison::{Comparison, ComparisonTable, LateralPoint};
use super::palette;

/// The table's columns, in the seed's shape (report.md's "Against the seed").
pub const COLUMNS: [&str; 7] = [
    "system",
    "samples",
    "stationary",
    "dynamic lateral max",
    "consistency",
    "rate",
    "latency",
];
/// Shown where a figure does not apply or could not be measured, as in the report.
pub const MISSING: &str = "–";
/// The fused system's colour on the plots (the palette's are the sensors').
pub const FUSED: Color32 = Color32::from_rgb(0, 140, 140);
/// The along-track plot's id (its zoom and pan live in egui's memory under it).
pub const ALONG_PLOT_ID: &str = "comparison-along-track";
/// The over-time plot's id.
pub const TIME_PLOT_ID: &str = "comparison-over-time";

const POINT_RADIUS: f32 = 1.5;
const SEED_LINE: Color32 = Color32::from_rgb(150, 150, 150);
const MM_PER_M: f64 = 1000.0;
/// Share of the height below the table each plot takes.
const PLOT_SHARE: f32 = 0.5;
/// The plots are never shorter than this, points.
const MIN_PLOT_HEIGHT: f32 = 120.0;

/// The Comparison view before the app holds a [`Comparison`]: the heading and what is missing.
/// The app replaces this call with [`show_figures`] once it feeds one.
/// The Comparison view. The app feeds `comparison` every snapshot it takes
/// ([`Comparison::take_snapshot`]) and calls this when the view is shown.
pub fn show_figures(ui: &mut Ui, comparison: &Comparison) {
    ui.heading("Comparison");
    let Some(table) = comparison.table() else {
        ui.label("waiting for the run's first snapshot…");
        return;
    };
    ui.label(format!(
        "Model millimetres, over {:.0} s of the run's clock ({:.1} s to {:.1} s); moving by {}.",
        (table.to - table.from).as_secs_f64(),
        table.from.as_secs_f64(),
        table.to.as_secs_f64(),
        if comparison.truth_seen() {
            "the simulation's truth"
        } else {
            "the fused speed (no truth)"
        },
    ));
    if comparison.missed().ns > 0 {
        ui.label(
            RichText::new(format!(
                "the window skipped {:.1} s of snapshots: their fixes are not in these figures",
                comparison.missed().as_secs_f64()
            ))
            .color(palette::WARNING),
        );
    }
    table_grid(ui, table);
    ui.label(
        "Stationary: max, RMS of the distance from each standing window's mean. Latency: p50 / \
         p95 / max; the sensors' from capture to the snapshot that brought the fix, fused: each \
         state's age. Fused: the snapshots' newest states, on the plan by construction.",
    );
    ui.separator();
    let height = (ui.available_height() * PLOT_SHARE - ui.spacing().item_spacing.y * 4.0)
        .max(MIN_PLOT_HEIGHT);
    ui.label("Lateral deviation along the track (distance run, m)");
    lateral_plot(ui, comparison, ALONG_PLOT_ID, height, |p| {
        p.run.map(|run| run.mm / MM_PER_M)
    });
    ui.label("Lateral deviation over time (s)");
    lateral_plot(ui, comparison, TIME_PLOT_ID, height, |p| {
        Some(p.t.as_secs_f64())
    });
}

fn table_grid(ui: &mut Ui, table: &ComparisonTable) {
    egui::Grid::new("comparison-table")
        .striped(true)
        .num_columns(COLUMNS.len())
        .show(ui, |ui| {
            for column in COLUMNS {
                ui.label(RichText::new(column).strong());
            }
            ui.end_row();
            for (system, report) in &table.rows {
                for cell in row_cells(*system, report) {
                    ui.label(cell);
                }
                ui.end_row();
            }
            for seed in &SEED_ROWS {
                ui.label(format!("{} (seed)", seed.system));
                ui.label(MISSING);
                for figure in [
                    seed.stationary_mm,
                    seed.dynamic_lateral_max_mm,
                    seed.consistency_mm,
                    seed.rate_hz,
                    seed.latency_ms,
                ] {
                    ui.label(figure.as_published);
                }
                ui.end_row();
            }
        });
}

/// One system's row: its name as the reports key it, then its figures in [`COLUMNS`]' order.
pub fn row_cells(system: PositioningSystem, report: &SystemReport) -> [String; 7] {
    let or_missing = |figure: Option<String>| figure.unwrap_or_else(|| MISSING.to_owned());
    [
        system.name().to_owned(),
        report.samples.to_string(),
        or_missing(
            report
                .stationary_mm
                .map(|s| format!("max {:.1}, RMS {:.1} mm", s.max, s.rms)),
        ),
        or_missing(report.lateral_mm.map(|l| format!("{:.1} mm", l.max))),
        or_missing(report.consistency_mm.map(|c| format!("{c:.1} mm"))),
        or_missing(report.rate_hz.map(|r| format!("{r:.1} Hz"))),
        or_missing(
            report
                .latency_ms
                .map(|l| format!("{:.1} / {:.1} / {:.1} ms", l.p50, l.p95, l.max)),
        ),
    ]
}

/// A system's colour on the plots: the palette's for a sensor, [`FUSED`] for fusion.
pub fn colour(system: PositioningSystem) -> Color32 {
    match system {
        PositioningSystem::Marvelmind => palette::system(SensorSystem::Marvelmind),
        PositioningSystem::Camera | PositioningSystem::CameraStitched => {
            palette::system(SensorSystem::Camera)
        }
        PositioningSystem::Fused => FUSED,
    }
}

/// The lateral deviation of every system's moving fixes against `x` (points without one are
/// left out), one series per system and locomotive, with the seed's dynamic maxima as lines.
fn lateral_plot(
    ui: &mut Ui,
    comparison: &Comparison,
    id: &str,
    height: f32,
    x: impl Fn(&LateralPoint) -> Option<f64>,
) {
    let series: Vec<(String, Color32, Vec<[f64; 2]>)> = comparison
        .plots()
        .map(|(system, loco, points)| {
            let xy = points
                .iter()
                .filter_map(|p| Some([x(p)?, p.lateral_mm]))
                .collect();
            (format!("{system} · loco {}", loco.0), colour(system), xy)
        })
        .collect();
    Plot::new(id)
        .height(height)
        .legend(Legend::default())
        .y_axis_label("lateral mm")
        .show(ui, |plot_ui| {
            for seed in &SEED_ROWS {
                if let Some(max_mm) = seed.dynamic_lateral_max_mm.value {
                    let name = format!("seed {} max", seed.system);
                    for y in [max_mm, -max_mm] {
                        plot_ui.hline(
                            HLine::new(name.clone(), y)
                                .color(SEED_LINE)
                                .style(LineStyle::dashed_loose()),
                        );
                    }
                }
            }
            for (name, colour, xy) in series {
                plot_ui.points(
                    Points::new(name, PlotPoints::from(xy))
                        .color(colour)
                        .radius(POINT_RADIUS),
                );
            }
        });
}
