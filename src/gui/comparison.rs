//! The Comparison view's figures, folded from the snapshots as they come (pure: the app feeds it,
//! the tests feed it).
//!
//! Per positioning system (Marvelmind, the cameras, fusion's states) every fix is judged once, when
//! its snapshot arrives: whether its locomotive moved at the capture, its lateral deviation from
//! the plan ([`TrackGraph::project`]) and the distance the locomotive had run. The seed's table
//! (stationary, dynamic lateral max, consistency, rate, latency: docs/metrics.md) is then computed
//! from the judged fixes by the report's own code, [`SystemReport::from_series`] over the formulas
//! of [`crate::stats::metrics`], so a figure here means what it means in `run --json`.
//!
//! Where the GUI sees less than the report, the figures are defined as follows:
//! - **Moving**: the truth the snapshots carry (simulation only, one sample per locomotive per
//!   snapshot, interpolated to the capture by [`TruthIndex`]); without it, as the report of a live
//!   recording, the newest fused state by the capture faster than the bridge's standstill
//!   threshold. A fix neither can judge counts for the rate and latency only.
//! - **Latency**: for a sensor (Marvelmind, camera), from its capture to the `t` of the snapshot that
//!   brought it: fusion takes a fix at the first tick at or after its arrival, which is no later
//!   than that snapshot, so this is the report's capture-to-fusion latency plus at most one
//!   snapshot period (the snapshots do not say when fusion took a fix). For `fused`, as the report:
//!   each state's age, its time minus the newest capture it includes.
//! - **Fused samples**: the newest state of each locomotive in each snapshot (one per 100 ms), not
//!   fusion's every 10 ms output: the fused rate reads about 10 Hz.
//! - **Consistency** needs the truth's odometer, as in the report; the journeys are the
//!   controller's moves as the snapshots show them (a move under way starts one, its end ends it).
//! - Only the snapshots the GUI took count: a GUI that falls behind drops snapshots, and their
//!   fixes with them; [`Comparison::missed`] says how much of the run's time that was.
//!
//! Memory is bounded: fixes are kept for the last [`WINDOW`] of the run's clock (and at most
//! [`MAX_FIXES_PER_SYSTEM`] per system), the figures cover that window; the plots keep one point per
//! [`PLOT_BUCKET`] per system and locomotive (the largest |lateral deviation| in it, so outliers
//! stay visible); the truth and fused states are kept for [`LOOK_BACK`]; the moves for
//! [`MAX_JOURNEY_MARKS`] starts and ends. The table is recomputed every
//! [`TABLE_EVERY_SNAPSHOTS`] snapshots, not every frame.

use std::collections::{BTreeMap, BTreeSet, VecDeque};

use firmware_bridge::ato::STANDSTILL_MM_PER_S;

use crate::measure::{LocoId, SensorSystem};
use crate::plan::TrackGraph;
use crate::runtime::SNAPSHOT_PERIOD;
use crate::runtime::snapshot::{LocoDetail, RuntimeSnapshot};
use crate::sim::TruthSample;
use crate::stats::PositioningSystem;
use crate::stats::metrics::{MIN_STATIONARY_SAMPLES, RunSample};
use crate::stats::report::{SystemReport, SystemSeries};
use crate::stats::series::{Fix, Journey, JourneyMark, TruthIndex, journeys_of, most_repeated};
use crate::time::{Duration, Timestamp};

/// The span of the run's clock the figures and plots cover: the last ten minutes.
pub const WINDOW: Duration = Duration::from_ms(600_000);
/// At most this many fixes are kept per system, whatever the rate (the Marvelmind pipeline gives
/// 100 Hz per locomotive: two locomotives over the [`WINDOW`] are 120,000).
pub const MAX_FIXES_PER_SYSTEM: usize = 250_000;
/// The truth and the fused states are kept this long, to judge fixes captured before their
/// snapshot (the Marvelmind fixes arrive ~60 ms after their capture).
pub const LOOK_BACK: Duration = Duration::from_ms(2_000);
/// The plots keep one point per this much capture time per system and locomotive.
pub const PLOT_BUCKET: Duration = Duration::from_ms(250);
/// At most this many starts and ends of moves are kept for the journeys (about 2,000 moves).
pub const MAX_JOURNEY_MARKS: usize = 4_096;
/// The table is recomputed once this many snapshots have come since it last was.
pub const TABLE_EVERY_SNAPSHOTS: u64 = 10;
/// The systems compared, in the seed's table order: the sensors first, fusion last.
pub const SYSTEMS: [PositioningSystem; 3] = [
    PositioningSystem::Marvelmind,
    PositioningSystem::Camera,
    PositioningSystem::Fused,
];

/// A gap between snapshots beyond this is snapshots the GUI did not take.
const MISSED_GAP: Duration = Duration::from_ns(SNAPSHOT_PERIOD.ns * 3 / 2);

/// How far a locomotive had run by a fix's capture.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RunDistance {
    pub mm: f64,
    /// The truth's odometer; otherwise fusion's speed integrated over its states.
    pub from_truth: bool,
}

/// One fix as the comparison judged it when its snapshot came.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JudgedFix {
    /// The locomotive, the capture time (a fused state's own time) and where.
    pub fix: Fix,
    /// Whether its locomotive moved at the capture; `None` when nothing says.
    pub moving: Option<bool>,
    /// Its signed lateral deviation from the plan, for a moving fix the projection reaches, mm.
    pub lateral_mm: Option<f64>,
    pub run: Option<RunDistance>,
    /// (capture, output) on the run's clock, ns: the latency's pair (see the module's doc).
    pub latency_pair: (i64, i64),
}

/// One point of the lateral plots: a moving fix's lateral deviation, when and where it was taken.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LateralPoint {
    pub t: Timestamp,
    pub run: Option<RunDistance>,
    pub lateral_mm: f64,
}

/// The seed's table as it stands.
#[derive(Clone, Debug, PartialEq)]
pub struct ComparisonTable {
    /// The span the figures cover, on the run's clock.
    pub from: Timestamp,
    pub to: Timestamp,
    /// One row per system of [`SYSTEMS`], in that order.
    pub rows: Vec<(PositioningSystem, SystemReport)>,
}

impl ComparisonTable {
    /// The figures of `system`, if it is one of [`SYSTEMS`].
    pub fn row(&self, system: PositioningSystem) -> Option<&SystemReport> {
        self.rows
            .iter()
            .find(|(s, _)| *s == system)
            .map(|(_, report)| report)
    }
}

/// A fused state as kept for judging the fixes around it.
#[derive(Clone, Copy, Debug, PartialEq)]
struct FusedMark {
    t: Timestamp,
    speed_mm_per_s: f64,
    /// Fusion's speed integrated over the states seen, mm.
    run_mm: f64,
}

/// A start or end of a move, with the truth's odometer at a start.
#[derive(Clone, Debug, PartialEq)]
struct MoveMark {
    mark: JourneyMark,
    start_run_mm: Option<f64>,
}

/// The comparison's state: the judged fixes of the [`WINDOW`], the plots' points and the table.
#[derive(Clone, Debug, Default)]
pub struct Comparison {
    systems: BTreeMap<PositioningSystem, SystemFixes>,
    plots: BTreeMap<(PositioningSystem, LocoId), VecDeque<LateralPoint>>,
    /// The snapshots' truth of the last [`LOOK_BACK`], in time order.
    truth: VecDeque<TruthSample>,
    fused: BTreeMap<LocoId, VecDeque<FusedMark>>,
    /// Every locomotive seen: each gets a stream, so one without fixes shows as a gap.
    locos: BTreeSet<LocoId>,
    /// Each locomotive's move under way (order, move), as the last snapshot showed it.
    moves: BTreeMap<LocoId, (u32, u32)>,
    marks: VecDeque<MoveMark>,
    /// Where the figures' span begins: the first snapshot's period's start.
    first: Option<Timestamp>,
    t: Option<Timestamp>,
    missed: Duration,
    truth_seen: bool,
    since_table: u64,
    table: Option<ComparisonTable>,
}

impl Comparison {
    /// The time of the newest snapshot taken.
    pub fn t(&self) -> Option<Timestamp> {
        self.t
    }

    /// The run's time whose snapshots the GUI did not take (their fixes are not in the figures).
    pub fn missed(&self) -> Duration {
        self.missed
    }

    /// Whether any snapshot carried the truth (a simulated run): then moving is the truth's word.
    pub fn truth_seen(&self) -> bool {
        self.truth_seen
    }

    /// The table as last computed (every [`TABLE_EVERY_SNAPSHOTS`] snapshots): what the view
    /// shows.
    pub fn table(&self) -> Option<&ComparisonTable> {
        self.table.as_ref()
    }

    /// The table computed now, from every fix taken so far; `None` before the first snapshot.
    pub fn table_now(&self) -> Option<ComparisonTable> {
        self.t.map(|t| self.compute_table(t))
    }

    /// The judged fixes of `system` in the window, in arrival order.
    pub fn fixes(&self, system: PositioningSystem) -> impl Iterator<Item = &JudgedFix> {
        self.systems
            .get(&system)
            .into_iter()
            .flat_map(|s| s.fixes.iter())
    }

    /// The plots' points per system and locomotive, oldest first.
    pub fn plots(
        &self,
    ) -> impl Iterator<Item = (PositioningSystem, LocoId, &VecDeque<LateralPoint>)> {
        self.plots
            .iter()
            .map(|((system, loco), points)| (*system, *loco, points))
    }

    /// Takes the next snapshot; `graph` is the plan the lateral deviation is measured from. One
    /// from earlier than the last (a replay's seek back) starts everything afresh.
    pub fn take_snapshot(&mut self, graph: &TrackGraph, snapshot: &RuntimeSnapshot) {
        if self.t.is_some_and(|t| snapshot.t < t) {
            *self = Self::default();
        }
        match self.t {
            Some(last) if snapshot.t - last > MISSED_GAP => {
                self.missed =
                    self.missed + Duration::from_ns((snapshot.t - last).ns - SNAPSHOT_PERIOD.ns);
            }
            Some(_) => {}
            None => self.first = Some(snapshot.t - SNAPSHOT_PERIOD),
        }
        self.t = Some(snapshot.t);
        self.take_truth(&snapshot.truth, snapshot.t);
        let index = TruthIndex::new(self.truth.make_contiguous());
        match &snapshot.detail {
            Some(detail) => {
                for state in &detail.fused {
                    self.locos.insert(state.loco);
                    if self.take_fused(state.loco, state.t, state.speed_mm_per_s) {
                        let fix = Fix {
                            loco: state.loco,
                            t: state.t,
                            xy: state.xy,
                        };
                        let pair = (state.t_newest.t_ns, state.t.t_ns);
                        self.judge(graph, &index, PositioningSystem::Fused, fix, pair);
                    }
                }
                for mark in &detail.fixes {
                    let system = match mark.sensor.system {
                        SensorSystem::Marvelmind => PositioningSystem::Marvelmind,
                        SensorSystem::Camera => PositioningSystem::Camera,
                        SensorSystem::Odometry => continue,
                    };
                    self.locos.insert(mark.loco);
                    let fix = Fix {
                        loco: mark.loco,
                        t: mark.t_capture,
                        xy: mark.xy,
                    };
                    let pair = (mark.t_capture.t_ns, snapshot.t.t_ns);
                    self.judge(graph, &index, system, fix, pair);
                }
                self.take_moves(&detail.locos, snapshot.t);
            }
            // Its fixes are not known: as good as a snapshot not taken.
            None => self.missed = self.missed + SNAPSHOT_PERIOD,
        }
        self.forget_before(snapshot.t - WINDOW);
        self.since_table += 1;
        if self.table.is_none() || self.since_table >= TABLE_EVERY_SNAPSHOTS {
            self.table = Some(self.compute_table(snapshot.t));
            self.since_table = 0;
        }
    }

    fn take_truth(&mut self, truth: &[TruthSample], t: Timestamp) {
        for sample in truth {
            self.locos.insert(sample.loco);
            self.truth_seen = true;
            self.truth.push_back(*sample);
        }
        let horizon = t - LOOK_BACK;
        while self.truth.front().is_some_and(|s| s.t < horizon) {
            self.truth.pop_front();
        }
    }

    /// Keeps `loco`'s fused state at `t` if it is newer than the last kept; whether it was.
    fn take_fused(&mut self, loco: LocoId, t: Timestamp, speed_mm_per_s: f64) -> bool {
        let marks = self.fused.entry(loco).or_default();
        let run_mm = match marks.back() {
            Some(last) if t <= last.t => return false,
            Some(last) => {
                last.run_mm
                    + 0.5 * (last.speed_mm_per_s + speed_mm_per_s) * (t - last.t).as_secs_f64()
            }
            None => 0.0,
        };
        marks.push_back(FusedMark {
            t,
            speed_mm_per_s,
            run_mm,
        });
        let horizon = t - LOOK_BACK;
        // The newest stays: the fixes that follow are judged by it.
        while marks.len() > 1 && marks.front().is_some_and(|m| m.t < horizon) {
            marks.pop_front();
        }
        true
    }

    /// The newest fused state of `loco` at or before `t`.
    fn fused_by(&self, loco: LocoId, t: Timestamp) -> Option<&FusedMark> {
        let marks = self.fused.get(&loco)?;
        marks.iter().rev().find(|m| m.t <= t)
    }

    fn judge(
        &mut self,
        graph: &TrackGraph,
        index: &TruthIndex,
        system: PositioningSystem,
        fix: Fix,
        latency_pair: (i64, i64),
    ) {
        let truth = index.at(fix.loco, fix.t);
        let fused = self.fused_by(fix.loco, fix.t);
        let moving = truth
            .map(|at| at.moving)
            .or_else(|| fused.map(|m| m.speed_mm_per_s > STANDSTILL_MM_PER_S));
        let run = truth
            .map(|at| RunDistance {
                mm: at.odometer_mm,
                from_truth: true,
            })
            .or_else(|| {
                fused.map(|m| RunDistance {
                    mm: m.run_mm + m.speed_mm_per_s * (fix.t - m.t).as_secs_f64(),
                    from_truth: false,
                })
            });
        let lateral_mm = if moving == Some(true) {
            graph.project(fix.xy).map(|p| p.lateral_mm)
        } else {
            None
        };
        let judged = JudgedFix {
            fix,
            moving,
            lateral_mm,
            run,
            latency_pair,
        };
        if let Some(lateral_mm) = lateral_mm {
            self.plot(system, &judged, lateral_mm);
        }
        self.systems.entry(system).or_default().push(judged);
    }

    /// Adds a moving fix to its plot: the larger |deviation| of its bucket stays.
    fn plot(&mut self, system: PositioningSystem, judged: &JudgedFix, lateral_mm: f64) {
        let point = LateralPoint {
            t: judged.fix.t,
            run: judged.run,
            lateral_mm,
        };
        let bucket = |t: Timestamp| t.t_ns.div_euclid(PLOT_BUCKET.ns);
        let points = self.plots.entry((system, judged.fix.loco)).or_default();
        match points.back_mut() {
            Some(last) if bucket(last.t) == bucket(point.t) => {
                if lateral_mm.abs() > last.lateral_mm.abs() {
                    *last = point;
                }
            }
            _ => points.push_back(point),
        }
    }

    /// A move under way that changed ends a journey and starts the next.
    fn take_moves(&mut self, locos: &[LocoDetail], t: Timestamp) {
        for loco in locos {
            self.locos.insert(loco.loco);
            let now = loco.order.zip(loco.move_index);
            let before = self.moves.get(&loco.loco).copied();
            if now == before {
                continue;
            }
            if before.is_some() {
                self.push_mark(MoveMark {
                    mark: JourneyMark::Stopped { t, loco: loco.loco },
                    start_run_mm: None,
                });
            }
            match now {
                Some((order, index)) => {
                    self.moves.insert(loco.loco, (order, index));
                    let target = loco
                        .destination
                        .clone()
                        .unwrap_or_else(|| format!("order {order} move {index}"));
                    let start_run_mm = self
                        .truth
                        .iter()
                        .rev()
                        .find(|s| s.loco == loco.loco && s.t == t)
                        .map(|s| s.odometer_mm);
                    self.push_mark(MoveMark {
                        mark: JourneyMark::Started {
                            t,
                            loco: loco.loco,
                            target,
                        },
                        start_run_mm,
                    });
                }
                None => {
                    self.moves.remove(&loco.loco);
                }
            }
        }
    }

    fn push_mark(&mut self, mark: MoveMark) {
        self.marks.push_back(mark);
        if self.marks.len() > MAX_JOURNEY_MARKS {
            self.marks.pop_front();
        }
    }

    fn forget_before(&mut self, horizon: Timestamp) {
        for system in self.systems.values_mut() {
            system.forget_before(horizon);
        }
        for points in self.plots.values_mut() {
            while points.front().is_some_and(|p| p.t < horizon) {
                points.pop_front();
            }
        }
        self.plots.retain(|_, points| !points.is_empty());
    }

    fn compute_table(&self, to: Timestamp) -> ComparisonTable {
        let from = self.first.unwrap_or(to).max(to - WINDOW);
        let journeys = journeys_of(self.marks.iter().map(|m| m.mark.clone()));
        let repeated = most_repeated(&journeys);
        let start_run_mm: BTreeMap<(LocoId, Timestamp), f64> = self
            .marks
            .iter()
            .filter_map(|m| match (&m.mark, m.start_run_mm) {
                (JourneyMark::Started { t, loco, .. }, Some(mm)) => Some(((*loco, *t), mm)),
                _ => None,
            })
            .collect();
        let silent = SystemFixes::default();
        let rows = SYSTEMS
            .iter()
            .map(|&system| {
                let fixes = self.systems.get(&system).unwrap_or(&silent);
                let mut series = fixes.series(&self.locos);
                series.runs = repeated
                    .iter()
                    .map(|journey| {
                        let start = start_run_mm.get(&(journey.loco, journey.start)).copied();
                        journey_run(journey, start, &fixes.fixes)
                    })
                    .collect();
                (
                    system,
                    SystemReport::from_series(&series, from.t_ns, to.t_ns),
                )
            })
            .collect();
        ComparisonTable { from, to, rows }
    }
}

/// One system's judged fixes of the window, with what the figures read of them kept as they come
/// (each locomotive's capture times, the standing runs), so a table costs copies and the
/// metrics' sorts rather than a pass over every fix.
#[derive(Clone, Debug, Default)]
struct SystemFixes {
    /// In arrival order.
    fixes: VecDeque<JudgedFix>,
    /// Each locomotive's capture times, ns.
    streams: BTreeMap<LocoId, VecDeque<i64>>,
    /// Each locomotive's run of standing fixes under way: (capture ns, x, y mm).
    standing: BTreeMap<LocoId, VecDeque<(i64, [f64; 2])>>,
    /// The runs of standing fixes its locomotive's moving again ended, long enough to count, with
    /// the capture of their last fix (ns).
    windows: VecDeque<(i64, Vec<[f64; 2]>)>,
}

impl SystemFixes {
    fn push(&mut self, judged: JudgedFix) {
        let Fix { loco, t, xy } = judged.fix;
        self.streams.entry(loco).or_default().push_back(t.t_ns);
        match judged.moving {
            Some(true) => {
                if let Some(run) = self.standing.remove(&loco)
                    && run.len() >= MIN_STATIONARY_SAMPLES
                {
                    let last_t_ns = run.back().map_or(t.t_ns, |(t_ns, _)| *t_ns);
                    let window = run.into_iter().map(|(_, xy)| xy).collect();
                    self.windows.push_back((last_t_ns, window));
                }
            }
            Some(false) => self
                .standing
                .entry(loco)
                .or_default()
                .push_back((t.t_ns, [xy.x_mm, xy.y_mm])),
            None => {}
        }
        self.fixes.push_back(judged);
        if self.fixes.len() > MAX_FIXES_PER_SYSTEM
            && let Some(oldest) = self.fixes.get(self.fixes.len() - MAX_FIXES_PER_SYSTEM)
        {
            let horizon = oldest.fix.t;
            self.forget_before(horizon);
        }
    }

    /// Forgets what was captured before `horizon`.
    fn forget_before(&mut self, horizon: Timestamp) {
        let h = horizon.t_ns;
        while self.fixes.front().is_some_and(|f| f.fix.t < horizon) {
            self.fixes.pop_front();
        }
        for times in self.streams.values_mut() {
            while times.front().is_some_and(|t_ns| *t_ns < h) {
                times.pop_front();
            }
        }
        for run in self.standing.values_mut() {
            while run.front().is_some_and(|(t_ns, _)| *t_ns < h) {
                run.pop_front();
            }
        }
        while self.windows.front().is_some_and(|(t_ns, _)| *t_ns < h) {
            self.windows.pop_front();
        }
    }

    /// The series the report's figures read; every one of `locos` gets a stream.
    fn series(&self, locos: &BTreeSet<LocoId>) -> SystemSeries {
        let stream = |loco: &LocoId| -> Vec<i64> {
            self.streams
                .get(loco)
                .map(|times| times.iter().copied().collect())
                .unwrap_or_default()
        };
        let standing = self
            .standing
            .values()
            .filter(|run| run.len() >= MIN_STATIONARY_SAMPLES)
            .map(|run| run.iter().map(|(_, xy)| *xy).collect());
        SystemSeries {
            stream_t_ns: locos.iter().map(stream).collect(),
            lateral_mm: self
                .fixes
                .iter()
                .filter(|f| f.moving == Some(true))
                .filter_map(|f| f.lateral_mm)
                .collect(),
            stationary_windows: self
                .windows
                .iter()
                .map(|(_, window)| window.clone())
                .chain(standing)
                .collect(),
            latency_pairs: self.fixes.iter().map(|f| f.latency_pair).collect(),
            ..SystemSeries::default()
        }
    }
}

/// One journey's moving fixes as a consistency run: the truth's distance since the journey's start
/// (`start_run_mm`, the odometer then) and the lateral deviation. Empty without the truth.
fn journey_run(
    journey: &Journey,
    start_run_mm: Option<f64>,
    fixes: &VecDeque<JudgedFix>,
) -> Vec<RunSample> {
    let Some(start_run_mm) = start_run_mm else {
        return Vec::new();
    };
    fixes
        .iter()
        .filter(|j| {
            j.fix.loco == journey.loco && j.fix.t >= journey.start && j.fix.t <= journey.end
        })
        .filter_map(|j| {
            let run = j.run.filter(|r| r.from_truth)?;
            Some(RunSample {
                s_mm: run.mm - start_run_mm,
                lateral_mm: j.lateral_mm?,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::fusion::FusedState;
    use crate::geom::YardPoint;
    use crate::measure::{Cov2, SensorId};
    use crate::plan::{Direction, EdgeId, TrackPos, builtin_layout};
    use crate::runtime::snapshot::{FixMark, LinkState, SnapshotDetail};
    use crate::stats::series::fix_series;

    const TOLERANCE: f64 = 1e-9;
    /// The tiny straight's centreline: y = 300 mm, x from 200 to 2200 mm, increasing s eastwards.
    const TRACK_Y_MM: f64 = 300.0;
    const TRACK_X0_MM: f64 = 200.0;
    const LOCO: LocoId = LocoId(1);
    const OTHER: LocoId = LocoId(2);
    /// A fix every 10 ms: ten per snapshot.
    const FIX_PERIOD_MS: i64 = 10;
    const SNAPSHOT_MS: i64 = 100;

    fn graph() -> TrackGraph {
        builtin_layout("tiny-straight").unwrap().unwrap()
    }

    fn assert_close(actual: f64, expected: f64) {
        assert!(
            (actual - expected).abs() < TOLERANCE,
            "{actual} != {expected}"
        );
    }

    /// Where a locomotive truly is at `t_ms`.
    #[derive(Clone, Copy)]
    struct Truth {
        x_mm: f64,
        speed_mm_per_s: f64,
        odometer_mm: f64,
    }

    fn truth_sample(graph: &TrackGraph, loco: LocoId, t_ms: i64, truth: Truth) -> TruthSample {
        let pos = TrackPos {
            edge: EdgeId(0),
            s_mm: truth.x_mm - TRACK_X0_MM,
        };
        let mut sample = TruthSample::standing(graph, loco, pos, Timestamp::from_ms(t_ms));
        sample.speed_mm_per_s = truth.speed_mm_per_s;
        sample.moving = truth.speed_mm_per_s > 0.0;
        sample.odometer_mm = truth.odometer_mm;
        sample
    }

    fn marvelmind(loco: LocoId, t_ms: i64, xy: YardPoint) -> FixMark {
        FixMark {
            loco,
            sensor: SensorId {
                system: SensorSystem::Marvelmind,
                instance: 0,
            },
            t_capture: Timestamp::from_ms(t_ms),
            xy,
            cov: Cov2::isotropic(20.0),
        }
    }

    fn fused(graph: &TrackGraph, loco: LocoId, t_ms: i64, x_mm: f64, speed: f64) -> FusedState {
        let pos = TrackPos {
            edge: EdgeId(0),
            s_mm: x_mm - TRACK_X0_MM,
        };
        FusedState {
            t: Timestamp::from_ms(t_ms),
            loco,
            edge: pos.edge,
            s_mm: pos.s_mm,
            direction: Direction::Increasing,
            facing: Direction::Increasing,
            speed_mm_per_s: speed,
            xy: graph.pose_at(pos).at,
            cov_along: [[1.0, 0.0], [0.0, 1.0]],
            cov_xy: Cov2::isotropic(1.0),
            branch_probs: Vec::new(),
            t_newest: Timestamp::from_ms(t_ms - 30),
        }
    }

    fn loco_detail(loco: LocoId, order: Option<(u32, &str)>) -> LocoDetail {
        LocoDetail {
            loco,
            name: format!("loco {}", loco.0),
            length_mm: 300.0,
            width_mm: 110.0,
            order: order.map(|(o, _)| o),
            move_index: order.map(|_| 0),
            cancelling: false,
            destination: order.map(|(_, to)| to.to_owned()),
            ato: None,
            speed_mm_per_s: None,
            end_of_authority: None,
            to_go_mm: None,
            last_stop_error_mm: None,
            link: LinkState::Up,
            round_trip: None,
            longest_silence: Duration::ZERO,
        }
    }

    fn snapshot(t_ms: i64, truth: Vec<TruthSample>, detail: SnapshotDetail) -> RuntimeSnapshot {
        RuntimeSnapshot {
            t: Timestamp::from_ms(t_ms),
            end: Timestamp::from_ms(3_600_000),
            moves_total: 0,
            moves_completed: 0,
            truth,
            bridges: Vec::new(),
            detail: Some(Arc::new(detail)),
        }
    }

    /// What a test run fed the comparison, for the report's code to judge the same fixes.
    #[derive(Default)]
    struct Fed {
        truth: Vec<TruthSample>,
        fixes: Vec<Fix>,
    }

    /// Feeds snapshots every 100 ms from 100 ms to `end_ms`; the first carries only the truth,
    /// every later one ten Marvelmind fixes of its period at the truth plus `offset(i)` for the
    /// i-th fix of the run (x, y mm).
    fn feed(
        comparison: &mut Comparison,
        graph: &TrackGraph,
        end_ms: i64,
        truth: impl Fn(i64) -> Truth,
        offset: impl Fn(usize) -> (f64, f64),
    ) -> Fed {
        let mut fed = Fed::default();
        for t_ms in (SNAPSHOT_MS..=end_ms).step_by(SNAPSHOT_MS as usize) {
            let mut detail = SnapshotDetail::default();
            if t_ms > SNAPSHOT_MS {
                for capture_ms in (t_ms - SNAPSHOT_MS + FIX_PERIOD_MS..=t_ms).step_by(10) {
                    let (dx, dy) = offset(fed.fixes.len());
                    let xy = YardPoint::new(truth(capture_ms).x_mm + dx, TRACK_Y_MM + dy);
                    let mark = marvelmind(LOCO, capture_ms, xy);
                    fed.fixes.push(Fix {
                        loco: LOCO,
                        t: mark.t_capture,
                        xy,
                    });
                    detail.fixes.push(mark);
                }
            }
            let sample = truth_sample(graph, LOCO, t_ms, truth(t_ms));
            fed.truth.push(sample);
            comparison.take_snapshot(graph, &snapshot(t_ms, vec![sample], detail));
        }
        fed
    }

    fn row(comparison: &Comparison, system: PositioningSystem) -> SystemReport {
        comparison.table_now().unwrap().row(system).unwrap().clone()
    }

    /// Moving east at 200 mm/s from x = 400 mm.
    fn driving(t_ms: i64) -> Truth {
        Truth {
            x_mm: 400.0 + 0.2 * t_ms as f64,
            speed_mm_per_s: 200.0,
            odometer_mm: 0.2 * t_ms as f64,
        }
    }

    /// Standing at x = 1000 mm.
    fn standing(_t_ms: i64) -> Truth {
        Truth {
            x_mm: 1000.0,
            speed_mm_per_s: 0.0,
            odometer_mm: 0.0,
        }
    }

    /// +3, −4, 0, 0 mm to the left of the track, over and over.
    fn lateral_pattern(i: usize) -> (f64, f64) {
        (0.0, [3.0, -4.0, 0.0, 0.0][i % 4])
    }

    #[test]
    fn a_moving_locomotive_s_fixes_give_their_lateral_figures_rate_and_latency() {
        let graph = graph();
        let mut comparison = Comparison::default();
        // 30 snapshots of ten fixes after the first: 300 fixes, captured 110 ms to 3.1 s.
        let end_ms = 3_100;
        feed(&mut comparison, &graph, end_ms, driving, lateral_pattern);
        assert_eq!(comparison.t(), Some(Timestamp::from_ms(end_ms)));
        let marvelmind = row(&comparison, PositioningSystem::Marvelmind);
        assert_eq!(marvelmind.samples, 300);
        let lateral = marvelmind.lateral_mm.unwrap();
        assert_close(lateral.max, 4.0);
        assert_close(lateral.rms, 2.5);
        // The span is [0, 3.1 s]: the first snapshot's period starts it.
        assert_close(marvelmind.rate_hz.unwrap(), 300.0 / 3.1);
        assert_close(marvelmind.longest_gap_ms.unwrap(), 110.0);
        // Each snapshot brings fixes captured 0, 10, …, 90 ms before it.
        let latency = marvelmind.latency_ms.unwrap();
        assert_close(latency.p50, 45.0);
        assert_close(latency.max, 90.0);
        assert_eq!(marvelmind.stationary_mm, None);
        assert_eq!(marvelmind.consistency_mm, None);
        // No camera and no fused states: their rows say so, the locomotive's silence a gap.
        let camera = row(&comparison, PositioningSystem::Camera);
        assert_eq!(camera.samples, 0);
        assert_eq!(camera.lateral_mm, None);
        assert_close(camera.longest_gap_ms.unwrap(), 3100.0);
        let rows: Vec<PositioningSystem> = comparison
            .table_now()
            .unwrap()
            .rows
            .iter()
            .map(|(s, _)| *s)
            .collect();
        assert_eq!(rows, SYSTEMS);
    }

    #[test]
    fn a_standing_locomotive_s_fixes_give_the_stationary_figures_and_no_lateral() {
        let graph = graph();
        let mut comparison = Comparison::default();
        // 120 fixes, 1 mm east and west, 3 mm north and south of the locomotive: their mean is
        // where it stands, so the distances from it are 1, 1, 3, 3 mm.
        let spread = |i: usize| [(1.0, 0.0), (-1.0, 0.0), (0.0, 3.0), (0.0, -3.0)][i % 4];
        feed(&mut comparison, &graph, 1_300, standing, spread);
        let marvelmind = row(&comparison, PositioningSystem::Marvelmind);
        assert_eq!(marvelmind.samples, 120);
        let stationary = marvelmind.stationary_mm.unwrap();
        assert_close(stationary.max, 3.0);
        assert_close(stationary.rms, 5.0_f64.sqrt());
        assert_eq!(marvelmind.lateral_mm, None);
        assert!(
            comparison.plots().next().is_none(),
            "standing fixes are not plotted"
        );
    }

    #[test]
    fn the_figures_are_the_report_s_for_the_same_fixes() {
        let graph = graph();
        let mut comparison = Comparison::default();
        // Standing for 1.5 s (a stationary window of 140 fixes), then driving for 2 s.
        let stand_then_drive = |t_ms: i64| {
            if t_ms <= 1_500 {
                standing(t_ms)
            } else {
                let mut truth = driving(t_ms - 1_500);
                truth.x_mm += 600.0;
                truth
            }
        };
        let noise = |i: usize| {
            let (_, dy) = lateral_pattern(i);
            ((i % 7) as f64 - 3.0, dy + (i % 5) as f64 * 0.5)
        };
        let end_ms = 3_500;
        let fed = feed(&mut comparison, &graph, end_ms, stand_then_drive, noise);
        let index = TruthIndex::new(&fed.truth);
        let series = fix_series(&graph, &index, &[LOCO], &fed.fixes);
        let report = SystemReport::from_series(&series, 0, Timestamp::from_ms(end_ms).t_ns);
        let live = row(&comparison, PositioningSystem::Marvelmind);
        assert_eq!(live.samples, report.samples);
        assert_eq!(live.rate_hz, report.rate_hz);
        assert_eq!(live.longest_gap_ms, report.longest_gap_ms);
        assert_eq!(live.lateral_mm, report.lateral_mm);
        assert_eq!(live.stationary_mm, report.stationary_mm);
        assert!(live.lateral_mm.is_some() && live.stationary_mm.is_some());
    }

    #[test]
    fn without_truth_the_fused_speed_says_who_moved_and_fused_states_are_a_system() {
        let graph = graph();
        let mut comparison = Comparison::default();
        for k in 1..=20 {
            let t_ms = k * SNAPSHOT_MS;
            let x_mm = 400.0 + 0.2 * t_ms as f64;
            let mut detail = SnapshotDetail {
                fused: vec![fused(&graph, LOCO, t_ms - 10, x_mm, 200.0)],
                ..SnapshotDetail::default()
            };
            // Captured after the fused state: it is the newest by then.
            let lateral_mm = if k % 2 == 0 { 5.0 } else { -2.0 };
            detail.fixes.push(marvelmind(
                LOCO,
                t_ms - 5,
                YardPoint::new(x_mm + 1.0, TRACK_Y_MM + lateral_mm),
            ));
            comparison.take_snapshot(&graph, &snapshot(t_ms, Vec::new(), detail));
        }
        assert!(!comparison.truth_seen());
        let marvelmind = row(&comparison, PositioningSystem::Marvelmind);
        assert_eq!(marvelmind.samples, 20);
        assert_close(marvelmind.lateral_mm.unwrap().max, 5.0);
        // Each fix 5 ms after its capture… to the snapshot's time.
        assert_close(marvelmind.latency_ms.unwrap().max, 5.0);
        let fused_row = row(&comparison, PositioningSystem::Fused);
        assert_eq!(fused_row.samples, 20);
        // The fused states lie on the plan; their age is 30 ms.
        assert!(fused_row.lateral_mm.unwrap().max < 1e-6);
        assert_close(fused_row.latency_ms.unwrap().p50, 30.0);
        // The distance run is fusion's: 200 mm/s from its first state on.
        let last = comparison
            .fixes(PositioningSystem::Marvelmind)
            .last()
            .unwrap();
        let run = last.run.unwrap();
        assert!(!run.from_truth);
        assert_close(run.mm, 0.2 * (2_000.0 - 5.0 - 90.0));
        // Without truth no consistency, as in the report.
        assert_eq!(marvelmind.consistency_mm, None);
    }

    #[test]
    fn repeated_journeys_give_the_consistency() {
        let graph = graph();
        let mut comparison = Comparison::default();
        // Both locomotives run from their start to main-east-stop, at the same speed over the
        // same stretch: one 2.5 mm further left than the other.
        let target = Some((1, "main-east-stop"));
        for k in 1..=30 {
            let t_ms = k * SNAPSHOT_MS;
            let under_way = (2..=25).contains(&k);
            let run_ms = (t_ms - 200).clamp(0, 2_300);
            let truth_of = |loco| {
                let mut truth = driving(run_ms);
                if !under_way {
                    truth.speed_mm_per_s = 0.0;
                }
                truth_sample(&graph, loco, t_ms, truth)
            };
            let mut detail = SnapshotDetail {
                locos: vec![
                    loco_detail(LOCO, target.filter(|_| under_way)),
                    loco_detail(OTHER, target.filter(|_| under_way)),
                ],
                ..SnapshotDetail::default()
            };
            if under_way && k > 2 {
                for (loco, lateral_mm) in [(LOCO, 1.0), (OTHER, 3.5)] {
                    let x_mm = driving(run_ms - 50).x_mm;
                    let xy = YardPoint::new(x_mm, TRACK_Y_MM + lateral_mm);
                    detail.fixes.push(marvelmind(loco, t_ms - 50, xy));
                }
            }
            let truth = vec![truth_of(LOCO), truth_of(OTHER)];
            comparison.take_snapshot(&graph, &snapshot(t_ms, truth, detail));
        }
        let marvelmind = row(&comparison, PositioningSystem::Marvelmind);
        assert_close(marvelmind.consistency_mm.unwrap(), 2.5);
    }

    #[test]
    fn the_plots_keep_the_largest_deviation_of_each_bucket() {
        let graph = graph();
        let mut comparison = Comparison::default();
        feed(&mut comparison, &graph, 1_100, driving, lateral_pattern);
        let (system, loco, points) = comparison.plots().next().unwrap();
        assert_eq!((system, loco), (PositioningSystem::Marvelmind, LOCO));
        // 100 moving fixes from 110 ms to 1.1 s in 250 ms buckets: [0, 250) … [1000, 1250).
        assert_eq!(points.len(), 5);
        for point in points {
            assert_close(point.lateral_mm.abs(), 4.0);
            assert!(point.run.unwrap().from_truth);
        }
    }

    #[test]
    fn memory_is_bounded_by_the_window_and_a_seek_back_starts_afresh() {
        let graph = graph();
        let mut comparison = Comparison::default();
        let window_ms = WINDOW.ns / 1_000_000;
        let end_ms = window_ms + 60_000;
        for t_ms in (SNAPSHOT_MS..=end_ms).step_by(SNAPSHOT_MS as usize) {
            let detail = SnapshotDetail {
                fixes: vec![marvelmind(
                    LOCO,
                    t_ms,
                    YardPoint::new(1000.0, TRACK_Y_MM + 1.0),
                )],
                ..SnapshotDetail::default()
            };
            let truth = vec![truth_sample(&graph, LOCO, t_ms, driving(t_ms % 5_000))];
            comparison.take_snapshot(&graph, &snapshot(t_ms, truth, detail));
        }
        let kept: Vec<&JudgedFix> = comparison.fixes(PositioningSystem::Marvelmind).collect();
        assert_eq!(kept.len(), (window_ms / SNAPSHOT_MS + 1) as usize);
        assert_eq!(kept[0].fix.t, Timestamp::from_ms(end_ms - window_ms));
        let (_, _, points) = comparison.plots().next().unwrap();
        assert!(points.len() <= (window_ms / (PLOT_BUCKET.ns / 1_000_000)) as usize + 1);
        let table = comparison.table_now().unwrap();
        assert_eq!(table.from, Timestamp::from_ms(end_ms - window_ms));
        assert_close(
            row(&comparison, PositioningSystem::Marvelmind)
                .rate_hz
                .unwrap(),
            10.0 + 1.0 / 600.0,
        );
        comparison.take_snapshot(
            &graph,
            &snapshot(SNAPSHOT_MS, Vec::new(), SnapshotDetail::default()),
        );
        assert_eq!(comparison.fixes(PositioningSystem::Marvelmind).count(), 0);
        assert_eq!(comparison.t(), Some(Timestamp::from_ms(SNAPSHOT_MS)));
    }

    #[test]
    fn the_table_the_view_shows_is_recomputed_every_few_snapshots() {
        let graph = graph();
        let mut comparison = Comparison::default();
        let samples = |c: &Comparison| {
            c.table()
                .and_then(|t| t.row(PositioningSystem::Marvelmind))
                .map(|r| r.samples)
        };
        let every = TABLE_EVERY_SNAPSHOTS as i64;
        for k in 1..=2 * every + 1 {
            let detail = SnapshotDetail {
                fixes: vec![marvelmind(
                    LOCO,
                    k * SNAPSHOT_MS,
                    YardPoint::new(900.0, TRACK_Y_MM),
                )],
                ..SnapshotDetail::default()
            };
            comparison.take_snapshot(&graph, &snapshot(k * SNAPSHOT_MS, Vec::new(), detail));
            // Computed at the first snapshot, then at every TABLE_EVERY_SNAPSHOTS-th after it.
            let computed_at = 1 + (k - 1) / every * every;
            assert_eq!(
                samples(&comparison),
                Some(computed_at as usize),
                "snapshot {k}"
            );
        }
    }

    #[test]
    fn snapshots_not_taken_are_counted_as_missed() {
        let graph = graph();
        let mut comparison = Comparison::default();
        for t_ms in [100, 200, 500, 600] {
            comparison.take_snapshot(
                &graph,
                &snapshot(t_ms, Vec::new(), SnapshotDetail::default()),
            );
        }
        assert_eq!(comparison.missed(), Duration::from_ms(200));
        let mut bare = snapshot(700, Vec::new(), SnapshotDetail::default());
        bare.detail = None;
        comparison.take_snapshot(&graph, &bare);
        assert_eq!(comparison.missed(), Duration::from_ms(300));
    }
}
