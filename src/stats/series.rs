//! A positioning system's fixes set against the track plan and the ground truth: the series the
//! metrics of [`super::metrics`] read. Shared by every system (Marvelmind, cameras, fusion).

use std::collections::BTreeMap;

use super::metrics::MIN_STATIONARY_SAMPLES;
use super::report::SystemSeries;
use crate::geom::{Vec2, YardPoint};
use crate::measure::LocoId;
use crate::plan::TrackGraph;
use crate::sim::TruthSample;
use crate::time::Timestamp;

/// One fix of one locomotive, as a system reports it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fix {
    pub loco: LocoId,
    /// Capture time on the run's clock.
    pub t: Timestamp,
    pub xy: YardPoint,
    /// When the fix reached the fused state (latency); `None` until fusion exists.
    pub t_output: Option<Timestamp>,
}

/// The true state of a locomotive between samples, interpolated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TruthAt {
    pub xy: YardPoint,
    /// Heading of travel, rad.
    pub heading_rad: f64,
    pub moving: bool,
}

/// Ground truth by locomotive, for look-ups at any time.
#[derive(Clone, Debug, Default)]
pub struct TruthIndex {
    by_loco: BTreeMap<LocoId, Vec<TruthSample>>,
}

impl TruthIndex {
    /// `truth` in time order (as the simulated yard records it).
    pub fn new(truth: &[TruthSample]) -> Self {
        let mut by_loco: BTreeMap<LocoId, Vec<TruthSample>> = BTreeMap::new();
        for sample in truth {
            by_loco.entry(sample.loco).or_default().push(*sample);
        }
        Self { by_loco }
    }

    /// The truth of `loco` at `t`, linear between the samples around it; `None` outside them.
    pub fn at(&self, loco: LocoId, t: Timestamp) -> Option<TruthAt> {
        let samples = self.by_loco.get(&loco)?;
        let i = samples.partition_point(|s| s.t < t);
        let after = samples.get(i)?;
        if after.t == t || i == 0 {
            return (after.t == t).then_some(TruthAt {
                xy: after.xy,
                heading_rad: after.heading_rad,
                moving: after.moving,
            });
        }
        let before = &samples[i - 1];
        let frac = (t - before.t).as_secs_f64() / (after.t - before.t).as_secs_f64();
        Some(TruthAt {
            xy: before.xy + (after.xy - before.xy) * frac,
            heading_rad: if frac < 0.5 {
                before.heading_rad
            } else {
                after.heading_rad
            },
            moving: before.moving || after.moving,
        })
    }
}

/// The series of `fixes` (in time order) against the plan and the truth: lateral deviation of moving
/// fixes from the nearest centreline, along-track error against the truth, stationary windows (runs
/// of fixes while the locomotive truly stands), capture times and latencies.
/// Every locomotive of `locos` gets a stream, so one that never got a fix shows as a gap.
pub fn fix_series(
    graph: &TrackGraph,
    truth: &TruthIndex,
    locos: &[LocoId],
    fixes: &[Fix],
) -> SystemSeries {
    let mut series = SystemSeries::default();
    let mut standing: BTreeMap<LocoId, Vec<[f64; 2]>> = BTreeMap::new();
    let mut streams: BTreeMap<LocoId, Vec<i64>> = locos.iter().map(|&l| (l, Vec::new())).collect();
    let close_window = |series: &mut SystemSeries, window: Vec<[f64; 2]>| {
        if window.len() >= MIN_STATIONARY_SAMPLES {
            series.stationary_windows.push(window);
        }
    };
    for fix in fixes {
        streams.entry(fix.loco).or_default().push(fix.t.t_ns);
        if let Some(t_output) = fix.t_output {
            series.latency_pairs.push((fix.t.t_ns, t_output.t_ns));
        }
        let Some(at) = truth.at(fix.loco, fix.t) else {
            continue;
        };
        series
            .along_track_error_mm
            .push((fix.xy - at.xy).dot(Vec2::from_angle(at.heading_rad)));
        if at.moving {
            if let Some(projection) = graph.project(fix.xy) {
                series.lateral_mm.push(projection.lateral_mm);
            }
            if let Some(window) = standing.remove(&fix.loco) {
                close_window(&mut series, window);
            }
        } else {
            standing
                .entry(fix.loco)
                .or_default()
                .push([fix.xy.x_mm, fix.xy.y_mm]);
        }
    }
    for window in standing.into_values() {
        close_window(&mut series, window);
    }
    series.stream_t_ns = streams.into_values().collect();
    series
}
