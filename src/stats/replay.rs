//! A replay's figures: each positioning system's fixes from a replayed recording set against the
//! recorded ground truth (when there is one) and a lateral reference — the plan, or the room's scan
//! with the plan fitted to it — for `replay --json` and the replay's report files.

use std::collections::BTreeMap;

use super::PositioningSystem;
use super::document::{PlotSample, SystemSamples};
use super::fused::{add_fused_figures, fused_figures, fused_fixes, output_ages};
use super::metrics;
use super::report::{SystemReport, SystemSeries};
use super::sensor::{camera_rejected, marvelmind_rejected};
use super::series::{Fix, Journey, StandingRuns, TruthIndex, fix_series, fixes_of, journey_runs};
use crate::fusion::{FusedState, FusionCounts};
use crate::geom::{Vec2, YardPoint};
use crate::measure::{LocoId, Measurement, SensorSystem};
use crate::plan::TrackGraph;
use crate::plan::scan::{ScanFit, ScanReference};
use crate::sim::TruthSample;
use crate::time::Timestamp;
use crate::ultrasonic::prefilter::Rejections;

/// What a sample's lateral deviation is measured against.
pub enum LateralReference {
    Plan(TrackGraph),
    /// The scan's polylines, in the scan's frame: a fix goes through the fit's transform first.
    Scan {
        plan: TrackGraph,
        fit: Box<ScanFit>,
        reference: ScanReference,
    },
}

impl LateralReference {
    /// The plan the fixes are projected on.
    pub fn plan(&self) -> &TrackGraph {
        match self {
            Self::Plan(plan) | Self::Scan { plan, .. } => plan,
        }
    }

    /// The lateral deviation of `xy` from the reference.
    pub fn lateral_mm(&self, xy: YardPoint) -> Option<f64> {
        match self {
            Self::Plan(plan) => plan.project(xy).map(|p| p.lateral_mm),
            Self::Scan { fit, reference, .. } => reference
                .lateral_mm(fit.scan_from_plan.apply(xy))
                .map(|(_, lateral)| lateral),
        }
    }
}

/// What a replay gave, as the figures read it.
#[derive(Clone, Copy, Debug)]
pub struct ReplayedSystems<'a> {
    /// The recording's own plan, on which the fused states and the truth name their edges.
    pub graph: &'a TrackGraph,
    /// The replay's fused states, in tick order.
    pub fused: &'a [FusedState],
    pub marvelmind_fixes: &'a [Measurement],
    pub camera_fixes: &'a [Measurement],
    /// The recorded ground truth (none for a live run's recording), on [`Self::graph`].
    pub truth: &'a [TruthSample],
    /// The recording's span on the run clock.
    pub end: Timestamp,
    /// What the replay counted beside the fixes.
    pub counts: &'a ReplayedCounts,
}

/// What a replay counts beside the fixes, for the figures a run reports beside them.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ReplayedCounts {
    /// The replay's fusion's tallies.
    pub fusion: FusionCounts,
    /// Per sensor system, (capture, first fused state that includes it) on the run's clock.
    pub latency_pairs: BTreeMap<SensorSystem, Vec<(i64, i64)>>,
    /// The Marvelmind pre-filter's refusals, when the replay decoded the bytes.
    pub marvelmind_rejections: Option<Rejections>,
    /// Camera frames that did not decode, when the frames went through the detection again.
    pub corrupt_frames: Option<u64>,
    /// Camera frames missing from the recorded frame times, when every frame was recorded.
    pub dropped_frames: Option<u64>,
    /// The moves from one stopping point to the next, from the recorded events.
    pub journeys: Vec<Journey>,
}

/// The systems' fixes of a replay set against a reference and the recorded truth.
pub struct ReplayJudge<'a> {
    replayed: ReplayedSystems<'a>,
    reference: &'a LateralReference,
    index: TruthIndex,
    /// The locomotives of the truth, sorted.
    locos: Vec<LocoId>,
    /// Each system's fixes in time order: Marvelmind's and the cameras' (each only if there are
    /// any), the fused states'.
    systems: Vec<(PositioningSystem, Vec<Fix>)>,
}

impl<'a> ReplayJudge<'a> {
    pub fn new(replayed: ReplayedSystems<'a>, reference: &'a LateralReference) -> Self {
        let mut locos: Vec<LocoId> = replayed.truth.iter().map(|t| t.loco).collect();
        locos.sort();
        locos.dedup();
        Self {
            index: TruthIndex::new(replayed.truth),
            locos,
            systems: system_fixes(&replayed),
            replayed,
            reference,
        }
    }

    /// Every system's figures over the recording, field for field those of a run: the sensors'
    /// latency to fusion and the fused system's outputs' age, the refusals, the fused system's
    /// shares and NIS, the cameras' corrupt and dropped frames.
    pub fn figures(&self) -> BTreeMap<PositioningSystem, SystemReport> {
        let counts = self.replayed.counts;
        let latency = |system: SensorSystem| {
            counts
                .latency_pairs
                .get(&system)
                .and_then(|pairs| metrics::latency_ms(pairs).percentiles)
        };
        self.systems
            .iter()
            .map(|(system, fixes)| {
                let mut series = if self.locos.is_empty() {
                    series_without_truth(self.reference, self.replayed.fused, fixes)
                } else {
                    let plan = self.reference.plan();
                    let mut series = fix_series(plan, &self.index, &self.locos, fixes);
                    relateral(&mut series, self.reference, &self.index, fixes);
                    series.runs = journey_runs(plan, &self.index, &counts.journeys, fixes);
                    series
                };
                if *system == PositioningSystem::Fused {
                    series.latency_pairs = output_ages(self.replayed.fused);
                }
                let mut report = SystemReport::from_series(&series, 0, self.replayed.end.t_ns);
                match system {
                    PositioningSystem::Fused => {
                        let figures = fused_figures(
                            self.replayed.fused,
                            counts.fusion.clone(),
                            self.replayed.graph,
                            self.replayed.truth,
                        );
                        add_fused_figures(&mut report, &figures);
                    }
                    PositioningSystem::Marvelmind => {
                        report.latency_ms = latency(SensorSystem::Marvelmind);
                        report.rejected = counts.marvelmind_rejections.map(marvelmind_rejected);
                    }
                    PositioningSystem::Camera | PositioningSystem::CameraStitched => {
                        report.latency_ms = latency(SensorSystem::Camera);
                        report.rejected = camera_rejected(counts.corrupt_frames);
                        report.dropped_frames = counts.dropped_frames;
                    }
                }
                (*system, report)
            })
            .collect()
    }

    /// Every system's samples for the report's plots: the fixes the truth covers and the
    /// reference measures.
    pub fn plot_samples(&self) -> Vec<SystemSamples> {
        self.systems
            .iter()
            .map(|(system, fixes)| SystemSamples {
                system: *system,
                samples: fixes
                    .iter()
                    .filter_map(|f| {
                        let at = self.index.at(f.loco, f.t)?;
                        Some(PlotSample {
                            loco: f.loco,
                            xy: f.xy,
                            lateral_mm: self.reference.lateral_mm(f.xy)?,
                            along_track_mm: at.odometer_mm,
                            error_mm: Some((f.xy - at.xy).dot(Vec2::from_angle(at.heading_rad))),
                            moving: at.moving,
                        })
                    })
                    .collect(),
            })
            .collect()
    }

    pub fn reference(&self) -> &LateralReference {
        self.reference
    }

    /// How far every system's fixes lie from the reference's plan (see [`PlanFit`]).
    pub fn plan_fit(&self) -> PlanFit {
        let mut lateral_mm: Vec<f64> = self
            .systems
            .iter()
            .flat_map(|(_, fixes)| fixes)
            .map(|fix| {
                self.reference
                    .plan()
                    .project(fix.xy)
                    .map_or(f64::INFINITY, |p| p.lateral_mm.abs())
            })
            .collect();
        lateral_mm.sort_by(f64::total_cmp);
        PlanFit {
            fixes: lateral_mm.len(),
            far: lateral_mm
                .iter()
                .filter(|&&d| d > WRONG_PLAN_LATERAL_MM)
                .count(),
            median_lateral_mm: lateral_mm.get(lateral_mm.len() / 2).copied(),
        }
    }
}

/// The lateral distance from a plan beyond which a fix is far from it: 100 mm, a track spacing's
/// worth and ten times the worst lateral error of a system on its own plan.
pub const WRONG_PLAN_LATERAL_MM: f64 = 100.0;

/// How far a replay's fixes (every system's) lie from a plan: a plan they mostly miss is probably
/// not the one the recording was made on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlanFit {
    pub fixes: usize,
    /// Fixes more than [`WRONG_PLAN_LATERAL_MM`] from the plan, or beyond the projection's bound.
    pub far: usize,
    /// The median lateral distance (infinite when most lie beyond the projection's bound).
    pub median_lateral_mm: Option<f64>,
}

impl PlanFit {
    /// Whether most fixes lie far from the plan: the median beyond [`WRONG_PLAN_LATERAL_MM`].
    pub fn probably_wrong(&self) -> bool {
        self.median_lateral_mm
            .is_some_and(|median| median > WRONG_PLAN_LATERAL_MM)
    }
}

/// Each system's fixes in time order: Marvelmind's as the replay decoded them and the cameras' as
/// recorded (each only if there are any), the replay's fused states.
fn system_fixes(replayed: &ReplayedSystems<'_>) -> Vec<(PositioningSystem, Vec<Fix>)> {
    let fixes_of = |measurements: &[Measurement]| {
        let mut fixes = fixes_of(measurements);
        fixes.sort_by_key(|f| (f.t, f.loco));
        fixes
    };
    let mut systems = Vec::new();
    for (system, measurements) in [
        (PositioningSystem::Marvelmind, replayed.marvelmind_fixes),
        (PositioningSystem::Camera, replayed.camera_fixes),
    ] {
        if !measurements.is_empty() {
            systems.push((system, fixes_of(measurements)));
        }
    }
    systems.push((PositioningSystem::Fused, fused_fixes(replayed.fused)));
    systems
}

/// A system's series without a recorded truth (a live run's recording): whether a locomotive moved
/// at a fix is the fused speed's word at the fix's time (the newest state by then), so the lateral
/// deviation of the moving fixes against the reference and the spread of the standing ones are
/// measured; the along-track error, which needs the truth, is not.
fn series_without_truth(
    reference: &LateralReference,
    fused: &[FusedState],
    fixes: &[Fix],
) -> SystemSeries {
    let mut by_loco: BTreeMap<LocoId, Vec<&FusedState>> = BTreeMap::new();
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
fn relateral(
    series: &mut SystemSeries,
    reference: &LateralReference,
    index: &TruthIndex,
    fixes: &[Fix],
) {
    if let LateralReference::Scan { .. } = reference {
        series.lateral_mm = fixes
            .iter()
            .filter(|f| index.at(f.loco, f.t).is_some_and(|at| at.moving))
            .filter_map(|f| reference.lateral_mm(f.xy))
            .collect();
    }
}
