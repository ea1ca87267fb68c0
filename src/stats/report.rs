//! The run report behind `yardmaster run --json` (documented field by field in docs/run-json.md).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::PositioningSystem;
use super::metrics::{self, Percentiles, RunSample};
use crate::sim::{ResolvedScenario, TrueStop, TruthSample, YardEvent};
use crate::time::Timestamp;

/// Everything a headless run reports.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunReport {
    pub seed: u64,
    pub scenario: String,
    pub layout: String,
    /// Full-scale length = model length × scale.
    pub scale: f64,
    pub sim_duration_s: f64,
    /// Everything measured on the wall clock, the one part of the report that differs between two
    /// runs of the same seed.
    pub wall: WallFigures,
    /// Whether every move ran to its end before the run stopped.
    pub finished: bool,
    /// What ended the run (`null` for a replay, which ends with its recording).
    pub ended_by: Option<RunEnd>,
    pub moves_planned: usize,
    pub moves_completed: usize,
    /// Ground-truth samples recorded (100 Hz per locomotive).
    pub truth_samples: usize,
    /// Sorted by id.
    pub locos: Vec<LocoReport>,
    /// Per positioning system; empty until a sensor is running.
    pub systems: BTreeMap<PositioningSystem, SystemReport>,
    /// In the order they happened.
    pub stops: Vec<StopReport>,
    /// Orders and messages refused, in the order they happened.
    pub refusals: Vec<RefusalReport>,
}

/// What a run or a replay measured on the wall clock: how long it took and how long the cameras'
/// pipelines took per frame. Everything else in a report is on the run's own clock.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct WallFigures {
    /// Wall-clock time the run (or the replay) took, s.
    pub duration_s: f64,
    /// Run-clock time covered per wall-clock second (0 when no wall time passed).
    pub speed_x: f64,
    /// Per camera system, its pipeline's time per frame, from the frame (its JPEG, in an MJPEG run)
    /// to the positions; empty when no frame went through a pipeline.
    pub camera_processing_ms: BTreeMap<PositioningSystem, Percentiles>,
}

impl WallFigures {
    /// The wall figures of a run or replay that covered `span_s` of the run's clock in
    /// `duration_s` of the wall's, with no camera processing time (yet).
    pub fn new(duration_s: f64, span_s: f64) -> Self {
        Self {
            duration_s,
            speed_x: if duration_s > 0.0 {
                span_s / duration_s
            } else {
                0.0
            },
            camera_processing_ms: BTreeMap::new(),
        }
    }

    /// Adds `system`'s processing times per frame, ns; nothing when there are none.
    pub fn add_camera_processing(&mut self, system: PositioningSystem, per_frame_ns: &[i64]) {
        let ms: Vec<f64> = per_frame_ns.iter().map(|&ns| ns as f64 / 1e6).collect();
        if let Some(p) = metrics::percentiles(&ms) {
            self.camera_processing_ms.insert(system, p);
        }
    }
}

/// What ended a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunEnd {
    /// Every move ran to its end.
    Finished,
    /// A move could not be planned from where its locomotive stood, or the yard stood still with
    /// moves left (each reason in `refusals`).
    Stuck,
    /// The duration asked for ran out (`--duration-s`, or the scenario's `duration_s`).
    Duration,
    /// The run's time limit ran out with moves left.
    TimeLimit,
    /// SIGINT (Ctrl-C) or SIGTERM.
    Signal,
}

impl RunEnd {
    /// Whether the run did what it was asked: it ran every move, or it was stopped on purpose
    /// (a duration, a signal) before the end.
    pub fn as_asked(self) -> bool {
        matches!(self, RunEnd::Finished | RunEnd::Duration | RunEnd::Signal)
    }

    /// In words, for the summary.
    pub fn describe(self) -> &'static str {
        match self {
            RunEnd::Finished => "every move ran",
            RunEnd::Stuck => "stuck: moves left that cannot run",
            RunEnd::Duration => "stopped at the duration asked for",
            RunEnd::TimeLimit => "stopped at the time limit with moves left",
            RunEnd::Signal => "stopped by a signal",
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LocoReport {
    pub id: u16,
    pub name: String,
    pub distance_mm: f64,
    pub distance_full_scale_m: f64,
    pub moves_planned: usize,
    pub moves_completed: usize,
    pub max_speed_mm_per_s: f64,
    pub max_speed_full_scale_km_per_h: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StopReport {
    pub loco: u16,
    pub target: String,
    /// Signed distance from the stopping point, positive beyond it, mm.
    pub error_mm: f64,
    /// Distance left to the end of authority at the stand, mm (negative had it been passed).
    pub eoa_margin_mm: f64,
}

/// Something refused: a move the planner could not plan from where its locomotive stood, an order
/// the dispatcher's interlocking would not accept (asked again later), a message a bridge would
/// not take, or, when the yard stood still for good, what each locomotive waited for.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RefusalReport {
    pub t_s: f64,
    pub loco: u16,
    /// `planner`, `dispatcher`, `bridge` or `controller` (what a locomotive waited for when the
    /// yard stood still for good).
    pub by: String,
    pub reason: String,
}

/// One positioning system's figures (docs/metrics.md); `None` where a figure does not apply or
/// could not be measured. Every field is written, `null` when `None`, so that every system's
/// object has the same keys in a run's report and in a replay's.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SystemReport {
    pub samples: usize,
    pub rate_hz: Option<f64>,
    pub longest_gap_ms: Option<f64>,
    pub lateral_mm: Option<LateralFigures>,
    pub along_track_mm: Option<Percentiles>,
    pub stationary_mm: Option<StationaryFigures>,
    pub consistency_mm: Option<f64>,
    pub latency_ms: Option<Percentiles>,
    /// Samples the system's pre-filter refused, by reason; `None` for a system without one.
    pub rejected: Option<BTreeMap<String, u64>>,
    /// Frames lost between capture and the pipeline (a camera system only).
    #[serde(default)]
    pub dropped_frames: Option<u64>,
    /// Share of the fused outputs on the edge the locomotive truly is on (`fused` only).
    #[serde(default)]
    pub correct_edge: Option<f64>,
    /// Share of the facing switches passed after which the fused state was on the leg taken,
    /// judged 150 mm past the switch (`fused` only).
    #[serde(default)]
    pub correct_after_switches: Option<f64>,
    /// Mean normalised innovation squared of each sensor's accepted measurements (`fused` only):
    /// about 2 for a fix, 1 for a speed, when the noise models are right.
    #[serde(default)]
    pub nis_mean: Option<BTreeMap<String, f64>>,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LateralFigures {
    pub max: f64,
    pub rms: f64,
    pub p95: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StationaryFigures {
    pub max: f64,
    pub rms: f64,
}

/// The samples of one system over a run, gathered by whoever runs the system.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SystemSeries {
    /// Capture times of the valid samples, per stream (one stream per locomotive): the rate is per
    /// stream, the longest gap the longest of any stream.
    pub stream_t_ns: Vec<Vec<i64>>,
    /// Signed lateral deviation of each moving sample from the reference centreline.
    pub lateral_mm: Vec<f64>,
    /// Along-track error against ground truth, where there is truth.
    pub along_track_error_mm: Vec<f64>,
    /// Stationary windows, each a list of (x, y).
    pub stationary_windows: Vec<Vec<[f64; 2]>>,
    /// Repeated journeys along one route, for consistency.
    pub runs: Vec<Vec<RunSample>>,
    /// (capture, first fused state that includes it) times for latency, on the run's clock.
    pub latency_pairs: Vec<(i64, i64)>,
}

impl SystemReport {
    /// The figures of `series` over the span `[start_t_ns, end_t_ns]`.
    pub fn from_series(series: &SystemSeries, start_t_ns: i64, end_t_ns: i64) -> SystemReport {
        let rates: Vec<_> = series
            .stream_t_ns
            .iter()
            .filter_map(|t| metrics::rate(t, start_t_ns, end_t_ns))
            .collect();
        let rate_hz = (!rates.is_empty())
            .then(|| rates.iter().map(|r| r.rate_hz).sum::<f64>() / rates.len() as f64);
        let longest_gap_ms = rates.iter().map(|r| r.longest_gap_ms).reduce(f64::max);
        let windows: Vec<&[[f64; 2]]> = series
            .stationary_windows
            .iter()
            .map(Vec::as_slice)
            .collect();
        let runs: Vec<&[RunSample]> = series.runs.iter().map(Vec::as_slice).collect();
        SystemReport {
            samples: series.stream_t_ns.iter().map(Vec::len).sum(),
            rate_hz,
            longest_gap_ms,
            lateral_mm: metrics::lateral_deviation(&series.lateral_mm).map(|l| LateralFigures {
                max: l.max_abs_mm,
                rms: l.rms_mm,
                p95: l.p95_abs_mm,
            }),
            along_track_mm: metrics::along_track_error_mm(&series.along_track_error_mm),
            stationary_mm: metrics::stationary_deviation(&windows).map(|s| StationaryFigures {
                max: s.max_mm,
                rms: s.rms_mm,
            }),
            consistency_mm: metrics::consistency_mm(&runs),
            latency_ms: metrics::latency_ms(&series.latency_pairs).percentiles,
            rejected: None,
            dropped_frames: None,
            correct_edge: None,
            correct_after_switches: None,
            nis_mean: None,
        }
    }
}

/// What a simulated run's report is made of.
#[derive(Clone, Copy, Debug)]
pub struct SimulatedRun<'a> {
    pub seed: u64,
    /// The name the report gives the scenario.
    pub scenario_name: &'a str,
    pub scenario: &'a ResolvedScenario,
    pub layout: &'a str,
    /// Full-scale factor.
    pub scale: f64,
    /// The ground truth, per control period per locomotive, in time order.
    pub truth: &'a [TruthSample],
    /// Each locomotive's truth when the run stopped.
    pub final_truth: &'a [TruthSample],
    pub events: &'a [YardEvent],
    /// Where the run stopped on its clock.
    pub end: Timestamp,
    /// What stopped it.
    pub ended_by: RunEnd,
    /// Wall-clock time the run took, s.
    pub wall_s: f64,
}

impl RunReport {
    /// The report of a simulated run: its locomotives, moves and stops, the moves the planner
    /// could not plan; no systems yet, and not the controller's refusals (the run adds those).
    pub fn of_simulated_run(run: &SimulatedRun<'_>) -> Self {
        let stops: Vec<&TrueStop> = run
            .events
            .iter()
            .filter_map(|e| match e {
                YardEvent::Stopped(stop) => Some(stop),
                _ => None,
            })
            .collect();
        let locos = run
            .scenario
            .locos
            .iter()
            .map(|l| {
                let distance_mm = run
                    .final_truth
                    .iter()
                    .find(|t| t.loco == l.spec.id)
                    .map_or(0.0, |t| t.odometer_mm);
                let max_speed = run
                    .truth
                    .iter()
                    .filter(|t| t.loco == l.spec.id)
                    .map(|t| t.speed_mm_per_s)
                    .fold(0.0, f64::max);
                LocoReport {
                    id: l.spec.id.0,
                    name: l.spec.name.clone(),
                    distance_mm,
                    distance_full_scale_m: full_scale_m(distance_mm, run.scale),
                    moves_planned: l.moves.len(),
                    moves_completed: stops.iter().filter(|s| s.loco == l.spec.id).count(),
                    max_speed_mm_per_s: max_speed,
                    max_speed_full_scale_km_per_h: full_scale_km_per_h(max_speed, run.scale),
                }
            })
            .collect();
        Self {
            seed: run.seed,
            scenario: run.scenario_name.to_owned(),
            layout: run.layout.to_owned(),
            scale: run.scale,
            sim_duration_s: run.end.as_secs_f64(),
            wall: WallFigures::new(run.wall_s, run.end.as_secs_f64()),
            finished: run.ended_by == RunEnd::Finished,
            ended_by: Some(run.ended_by),
            moves_planned: run.scenario.locos.iter().map(|l| l.moves.len()).sum(),
            moves_completed: stops.len(),
            truth_samples: run.truth.len(),
            locos,
            systems: BTreeMap::new(),
            stops: stops
                .iter()
                .map(|s| StopReport {
                    loco: s.loco.0,
                    target: s.target.clone(),
                    error_mm: s.error_mm,
                    eoa_margin_mm: s.eoa_margin_mm,
                })
                .collect(),
            refusals: run
                .events
                .iter()
                .filter_map(|e| match e {
                    YardEvent::Stuck {
                        t,
                        loco,
                        target,
                        reason,
                        ..
                    } => Some(RefusalReport {
                        t_s: t.as_secs_f64(),
                        loco: loco.0,
                        by: "planner".to_owned(),
                        reason: format!("the move to {target} cannot be planned: {reason}"),
                    }),
                    _ => None,
                })
                .collect(),
        }
    }
}

/// Full-scale metres from model millimetres.
pub fn full_scale_m(model_mm: f64, scale: f64) -> f64 {
    model_mm * scale / 1000.0
}

/// Full-scale km/h from model mm/s.
pub fn full_scale_km_per_h(model_mm_per_s: f64, scale: f64) -> f64 {
    model_mm_per_s * scale * 3.6e-3
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn figures_that_do_not_apply_are_null() {
        let silent = SystemSeries {
            stream_t_ns: vec![Vec::new()],
            ..SystemSeries::default()
        };
        let report = SystemReport::from_series(&silent, 0, 1_000_000_000);
        let json = serde_json::to_value(&report).unwrap();
        assert_eq!(json["samples"], 0);
        assert!(json["lateral_mm"].is_null());
        assert!(json["consistency_mm"].is_null());
        assert_eq!(json["longest_gap_ms"], 1000.0);
    }

    #[test]
    fn a_series_fills_its_figures() {
        let series = SystemSeries {
            stream_t_ns: vec![
                (0..100).map(|i| i * 10_000_000).collect(),
                (0..50).map(|i| i * 20_000_000).collect(),
            ],
            lateral_mm: vec![3.0, -4.0, 0.0, 0.0],
            along_track_error_mm: vec![1.0, -2.0, 3.0],
            latency_pairs: vec![(0, 20_000_000), (10, 40_000_010)],
            ..SystemSeries::default()
        };
        let report = SystemReport::from_series(&series, 0, 1_000_000_000);
        assert_eq!(report.samples, 150);
        assert_eq!(report.rate_hz, Some(75.0));
        assert_eq!(report.longest_gap_ms, Some(20.0));
        assert_eq!(report.lateral_mm.map(|l| l.max), Some(4.0));
        assert_eq!(report.along_track_mm.map(|p| p.max), Some(3.0));
        assert_eq!(report.latency_ms.map(|p| p.max), Some(40.0));
        assert_eq!(report.consistency_mm, None);
    }

    #[test]
    fn full_scale_conversions() {
        assert_eq!(full_scale_m(1000.0, 32.0), 32.0);
        assert!((full_scale_km_per_h(250.0, 32.0) - 28.8).abs() < 1e-9);
    }
}
