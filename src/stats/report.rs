//! The run report behind `yardmaster run --json` (documented field by field in docs/run-json.md).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::PositioningSystem;
use super::metrics::{self, Percentiles, RunSample};

/// Everything a headless run reports.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunReport {
    pub seed: u64,
    pub scenario: String,
    pub layout: String,
    /// Full-scale length = model length × scale.
    pub scale: f64,
    pub sim_duration_s: f64,
    pub wall_s: f64,
    /// Whether every move ran to its end before the run stopped.
    pub finished: bool,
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

/// Something refused: an order the dispatcher's interlocking would not accept (asked again later),
/// or a message a bridge would not take.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RefusalReport {
    pub t_s: f64,
    pub loco: u16,
    /// `dispatcher` or `bridge`.
    pub by: String,
    pub reason: String,
}

/// One positioning system's figures (docs/lab.md § Metrics); `None` where a figure does not apply.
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
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dropped_frames: Option<u64>,
    /// Share of the fused outputs on the edge the locomotive truly is on (`fused` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub correct_edge: Option<f64>,
    /// Share of the facing switches passed after which the fused state was on the leg taken,
    /// judged 150 mm past the switch (`fused` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub correct_after_switches: Option<f64>,
    /// Mean normalised innovation squared of each sensor's accepted measurements (`fused` only):
    /// about 2 for a fix, 1 for a speed, when the noise models are right.
    #[serde(default, skip_serializing_if = "Option::is_none")]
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
    /// (capture, output) times for latency.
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
