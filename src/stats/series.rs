//! A positioning system's fixes set against the track plan and the ground truth: the series the
//! metrics of [`super::metrics`] read. Shared by every system (Marvelmind, cameras, fusion).

use std::collections::BTreeMap;

use super::metrics::{MIN_STATIONARY_SAMPLES, RunSample};
use super::report::SystemSeries;
use crate::geom::{Vec2, YardPoint};
use crate::measure::{LocoId, Measurement, MeasurementKind};
use crate::plan::TrackGraph;
use crate::sim::{TruthSample, YardEvent};
use crate::time::Timestamp;

/// One fix of one locomotive, as a system reports it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fix {
    pub loco: LocoId,
    /// Capture time on the run's clock.
    pub t: Timestamp,
    pub xy: YardPoint,
}

/// The true state of a locomotive between samples, interpolated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TruthAt {
    pub xy: YardPoint,
    /// Heading of travel, rad.
    pub heading_rad: f64,
    pub moving: bool,
    /// Distance the locomotive has run, mm.
    pub odometer_mm: f64,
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
                odometer_mm: after.odometer_mm,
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
            odometer_mm: before.odometer_mm + (after.odometer_mm - before.odometer_mm) * frac,
        })
    }
}

/// The series of `fixes` (in time order) against the plan and the truth: lateral deviation of moving
/// fixes from the nearest centreline, along-track error against the truth, stationary windows (runs
/// of fixes while the locomotive truly stands) and capture times; the latencies are fusion's to
/// give.
/// Every locomotive of `locos` gets a stream, so one that never got a fix shows as a gap.
pub fn fix_series(
    graph: &TrackGraph,
    truth: &TruthIndex,
    locos: &[LocoId],
    fixes: &[Fix],
) -> SystemSeries {
    let mut series = SystemSeries::default();
    let mut standing = StandingRuns::default();
    let mut streams: BTreeMap<LocoId, Vec<i64>> = locos.iter().map(|&l| (l, Vec::new())).collect();
    for fix in fixes {
        streams.entry(fix.loco).or_default().push(fix.t.t_ns);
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
            standing.moving(fix.loco);
        } else {
            standing.standing(fix);
        }
    }
    series.stationary_windows = standing.windows();
    series.stream_t_ns = streams.into_values().collect();
    series
}

/// Each locomotive's runs of standing fixes, each ended by its moving again: the stationary
/// windows (docs/metrics.md, stationary deviation) of those long enough to judge.
#[derive(Clone, Debug, Default)]
pub struct StandingRuns {
    open: BTreeMap<LocoId, Vec<[f64; 2]>>,
    windows: Vec<Vec<[f64; 2]>>,
}

impl StandingRuns {
    /// A fix taken while its locomotive stood.
    pub fn standing(&mut self, fix: &Fix) {
        self.open
            .entry(fix.loco)
            .or_default()
            .push([fix.xy.x_mm, fix.xy.y_mm]);
    }

    /// `loco` moved: its run of standing fixes, if any, ends.
    pub fn moving(&mut self, loco: LocoId) {
        if let Some(window) = self.open.remove(&loco) {
            self.close(window);
        }
    }

    fn close(&mut self, window: Vec<[f64; 2]>) {
        if window.len() >= MIN_STATIONARY_SAMPLES {
            self.windows.push(window);
        }
    }

    /// The windows of at least [`MIN_STATIONARY_SAMPLES`], in the order they ended (the runs
    /// still open last, by locomotive).
    pub fn windows(mut self) -> Vec<Vec<[f64; 2]>> {
        for window in std::mem::take(&mut self.open).into_values() {
            self.close(window);
        }
        self.windows
    }
}

/// The position fixes among `measurements` (odometry left out), in their order.
pub fn fixes_of(measurements: &[Measurement]) -> Vec<Fix> {
    measurements
        .iter()
        .filter_map(|m| match m.kind {
            MeasurementKind::Fix2d { xy, .. } => Some(Fix {
                loco: m.loco,
                t: m.t_capture,
                xy,
            }),
            MeasurementKind::Odometry { .. } => None,
        })
        .collect()
}

/// One journey of a locomotive: a move from one stopping point to the next.
#[derive(Clone, Debug, PartialEq)]
pub struct Journey {
    pub loco: LocoId,
    /// The journey's route by its ends, e.g. `"siding-1 → hump-1"`: journeys with the same key
    /// are repetitions.
    pub key: String,
    pub start: Timestamp,
    pub end: Timestamp,
}

/// A move's start or end, as the run's events (or a recording's) tell it: what the journeys are
/// made of.
#[derive(Clone, Debug, PartialEq)]
pub enum JourneyMark {
    Started {
        t: Timestamp,
        loco: LocoId,
        target: String,
    },
    Stopped {
        t: Timestamp,
        loco: LocoId,
    },
}

impl JourneyMark {
    /// The mark of a yard event, if it starts or ends a move.
    pub fn of_event(event: &YardEvent) -> Option<Self> {
        match event {
            YardEvent::MoveStarted {
                t, loco, target, ..
            } => Some(Self::Started {
                t: *t,
                loco: *loco,
                target: target.clone(),
            }),
            YardEvent::Stopped(stop) => Some(Self::Stopped {
                t: stop.t,
                loco: stop.loco,
            }),
            _ => None,
        }
    }
}

/// The run's journeys from its events: each move from its start to its stop, keyed by where it
/// came from and where it went.
pub fn journeys(events: &[YardEvent]) -> Vec<Journey> {
    journeys_of(events.iter().filter_map(JourneyMark::of_event))
}

/// The journeys of `marks`, in the order they happened (see [`journeys`]).
pub fn journeys_of(marks: impl IntoIterator<Item = JourneyMark>) -> Vec<Journey> {
    let mut started: BTreeMap<LocoId, (Timestamp, String)> = BTreeMap::new();
    let mut last_target: BTreeMap<LocoId, String> = BTreeMap::new();
    let mut journeys = Vec::new();
    for mark in marks {
        match mark {
            JourneyMark::Started { t, loco, target } => {
                started.insert(loco, (t, target));
            }
            JourneyMark::Stopped { t, loco } => {
                if let Some((start, target)) = started.remove(&loco) {
                    let from = last_target
                        .insert(loco, target.clone())
                        .unwrap_or_else(|| "start".to_owned());
                    journeys.push(Journey {
                        loco,
                        key: format!("{from} → {target}"),
                        start,
                        end: t,
                    });
                }
            }
        }
    }
    journeys
}

/// The journeys of the route journeyed most often (the first of those by key when several are),
/// if it was journeyed at least twice (docs/metrics.md, consistency); empty otherwise.
pub fn most_repeated(journeys: &[Journey]) -> Vec<&Journey> {
    let mut by_key: BTreeMap<&str, Vec<&Journey>> = BTreeMap::new();
    for journey in journeys {
        by_key
            .entry(journey.key.as_str())
            .or_default()
            .push(journey);
    }
    by_key
        .into_values()
        .filter(|js| js.len() >= 2)
        .reduce(|best, js| if js.len() > best.len() { js } else { best })
        .unwrap_or_default()
}

/// The fixes of the most repeated route's journeys (docs/metrics.md, consistency), one run per
/// journey: each moving fix's distance along the journey (the true odometer since its start) and its
/// lateral deviation from the plan. Empty when no route was journeyed twice.
pub fn journey_runs(
    graph: &TrackGraph,
    truth: &TruthIndex,
    journeys: &[Journey],
    fixes: &[Fix],
) -> Vec<Vec<RunSample>> {
    most_repeated(journeys)
        .iter()
        .map(|journey| {
            let Some(start) = truth.at(journey.loco, journey.start) else {
                return Vec::new();
            };
            fixes
                .iter()
                .filter(|f| f.loco == journey.loco && f.t >= journey.start && f.t <= journey.end)
                .filter_map(|f| {
                    let at = truth.at(f.loco, f.t)?;
                    let projection = graph.project(f.xy)?;
                    at.moving.then_some(RunSample {
                        s_mm: at.odometer_mm - start.odometer_mm,
                        lateral_mm: projection.lateral_mm,
                    })
                })
                .collect()
        })
        .collect()
}
