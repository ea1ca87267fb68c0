//! The Comparison view over a real simulated run: the snapshots of `tiny-straight` with the
//! Marvelmind system fed to the comparison as the GUI feeds it, its live figures against the run's
//! report, and the view drawn headless (egui_kittest) with the systems' rows and a figure found by
//! label.

use std::sync::Arc;

use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;
use yardmaster::gui::comparison::Comparison;
use yardmaster::gui::views::comparison::{row_cells, show_figures};
use yardmaster::plan::{TrackGraph, builtin_layout};
use yardmaster::runtime::{Observer, RuntimeSnapshot};
use yardmaster::stats::PositioningSystem;

use super::common::run_builtin_observed;

/// Feeds every snapshot to the comparison, as the GUI's app does with those it takes.
struct Feed {
    graph: TrackGraph,
    comparison: Comparison,
    snapshots: usize,
}

impl Observer for Feed {
    fn snapshot(&mut self, snapshot: &RuntimeSnapshot) {
        self.snapshots += 1;
        self.comparison.take_snapshot(&self.graph, snapshot);
    }

    fn wants_detail(&self) -> bool {
        true
    }
}

fn fed_run() -> (Feed, yardmaster::runtime::SimRun) {
    let mut feed = Feed {
        graph: match builtin_layout("tiny-straight") {
            Some(Ok(graph)) => graph,
            _ => panic!("no built-in plan tiny-straight"),
        },
        comparison: Comparison::default(),
        snapshots: 0,
    };
    let run = run_builtin_observed("tiny-straight", 7, true, None, &mut feed);
    (feed, run)
}

#[test]
fn the_live_figures_of_a_simulated_run_are_its_report_s() {
    let (feed, run) = fed_run();
    assert!(feed.snapshots > 100, "{} snapshots", feed.snapshots);
    assert_eq!(feed.comparison.missed().ns, 0);
    assert!(feed.comparison.truth_seen());
    let table = feed.comparison.table_now().unwrap();
    let live = table.row(PositioningSystem::Marvelmind).unwrap();
    let report = &run.report.systems[&PositioningSystem::Marvelmind];
    // Every fix came through the snapshots, over the same span: the same count, rate and gap.
    assert_eq!(live.samples, report.samples);
    assert!(live.samples > 1000, "{} fixes", live.samples);
    assert_eq!(table.from.t_ns, 0);
    let (live_rate, report_rate) = (live.rate_hz.unwrap(), report.rate_hz.unwrap());
    assert!(
        (live_rate - report_rate).abs() < 1e-9,
        "{live_rate} vs {report_rate}"
    );
    assert_eq!(live.longest_gap_ms, report.longest_gap_ms);
    // Moving is judged on the snapshots' truth (every 100 ms) instead of the truth at 100 Hz:
    // the fixes at the starts and stops may count differently, the deviations are the same.
    let (live_lateral, report_lateral) = (live.lateral_mm.unwrap(), report.lateral_mm.unwrap());
    assert!(
        (live_lateral.rms - report_lateral.rms).abs() < 0.05 * report_lateral.rms,
        "{live_lateral:?} vs {report_lateral:?}"
    );
    assert!(live_lateral.max >= report_lateral.max - 1e-9);
    // The sensor's latency is capture to the snapshot that brought the fix: never below the
    // report's capture to fusion, and at most a snapshot period (100 ms) above it.
    let (live_latency, report_latency) = (live.latency_ms.unwrap(), report.latency_ms.unwrap());
    assert!(live_latency.p50 >= report_latency.p50 - 1e-9);
    assert!(live_latency.max <= report_latency.max + 100.0 + 1e-9);
    // The moving fixes are on the plots, placed by the truth's odometer.
    let (_, _, points) = feed
        .comparison
        .plots()
        .find(|(system, _, _)| *system == PositioningSystem::Marvelmind)
        .unwrap();
    assert!(!points.is_empty());
    assert!(points.iter().all(|p| p.run.is_some_and(|r| r.from_truth)));
    let fused = table.row(PositioningSystem::Fused).unwrap();
    assert!(
        fused.samples >= feed.snapshots - 1,
        "{} fused states",
        fused.samples
    );
}

#[test]
fn the_view_shows_a_row_per_system_with_its_figures_and_the_seed_s_rows() {
    let (feed, _) = fed_run();
    let comparison = Arc::new(feed.comparison);
    let table = comparison.table().unwrap().clone();
    let drawn = Arc::clone(&comparison);
    let mut harness = Harness::new_ui(move |ui| show_figures(ui, &drawn));
    harness.run();
    for system in ["marvelmind", "camera", "fused"] {
        harness.get_by_label(system);
    }
    harness.get_by_label("dynamic lateral max");
    harness.get_by_label("Marvelmind (seed)");
    harness.get_by_label("60 mm (1.92 m full scale)");
    let (system, report) = &table.rows[0];
    assert_eq!(*system, PositioningSystem::Marvelmind);
    let cells = row_cells(*system, report);
    assert!(cells[3].ends_with(" mm"), "lateral max {}", cells[3]);
    assert!(cells[5].ends_with(" Hz"), "rate {}", cells[5]);
    // The Marvelmind row's lateral maximum and rate, as the table gives them.
    harness.get_by_label(&cells[3]);
    harness.get_by_label(&cells[5]);
    // No camera in this run: its row says so rather than a figure.
    let camera = table.row(PositioningSystem::Camera).unwrap();
    assert_eq!(camera.samples, 0);
    assert_eq!(row_cells(PositioningSystem::Camera, camera)[3], "–");
}
