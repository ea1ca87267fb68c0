//! Fusion on the track plan: every locomotive's position from all its sensors, constrained to the
//! track (DESIGN.md § Fusion).
//!
//! Per locomotive a set of route hypotheses ([`track`]), each a 1-D along-track Kalman filter
//! ([`kalman`]); 2-D fixes (cameras, Marvelmind) are fused through the track curve, the wheel
//! encoders' speed as a measurement of `v`. Each sensor has its own noise: the fix's own covariance,
//! scaled for the Marvelmind system's 100 Hz stream, which the hedge interpolates between its
//! ~16 Hz ultrasonic fixes — consecutive samples share the same fix's error, so each counts as
//! [`FusionConfig::marvelmind_inflation`] independent samples' worth less (the information per
//! second stays that of the fresh fixes). Every measurement is gated at the 99 % χ² bound of its
//! degrees of freedom; the normalised innovations of the accepted ones are summed per sensor so a
//! run can check the noise models (their mean should be the degrees of freedom).
//!
//! Measurements arrive out of capture order (the systems' latencies differ). Each locomotive keeps
//! the measurements of the last [`FusionConfig::reorder_window`] with the state after each; a
//! measurement captured before the newest is inserted in capture order and the ones after it are
//! fused again from the state before it. The state after a set of measurements is therefore the same
//! whatever order they arrived in, provided they arrive within the window; one older than the window
//! is refused and counted. The output ([`FusedState`], 100 Hz in the runtime) is the state predicted
//! to the output time.

pub mod kalman;
pub mod odometry;
pub mod run;
pub mod track;

#[cfg(test)]
mod tests;

use std::collections::{BTreeMap, VecDeque};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::geom::{Vec2, YardPoint};
use crate::measure::{Cov2, LocoId, Measurement, MeasurementFault, MeasurementKind, SensorSystem};
use crate::orders::SwitchState;
use crate::plan::{Direction, EdgeId, TrackGraph, TrackPos};
use crate::time::{Duration, Timestamp};
use track::{LocoTrack, Outcome, SensorTally, yard_covariance};

/// The 99 % point of χ² with two degrees of freedom (a 2-D fix's gate).
pub const CHI2_99_2DOF: f64 = 9.210_340_371_976_182;
/// The 99 % point of χ² with one degree of freedom (a speed's gate).
pub const CHI2_99_1DOF: f64 = 6.634_896_601_021_214;

/// The filter's settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FusionConfig {
    /// Spectral density of the white acceleration noise driving the model, mm²/s³.
    pub accel_noise_mm2_per_s3: f64,
    /// Gate of a 2-D fix on the normalised innovation squared.
    pub gate_fix_nis: f64,
    /// Gate of a speed measurement.
    pub gate_speed_nis: f64,
    /// Fixes gated out in a row, over at least `reinit_span`, before the filter restarts from the
    /// newest of them.
    pub reinit_after: u32,
    pub reinit_span: Duration,
    /// Measurements are re-ordered by capture time within this window.
    pub reorder_window: Duration,
    /// Prior probability of the leg the interlocking has set, at a switch passed from its stem.
    pub switch_prior: f64,
    /// Use the interlocking's switch positions as priors (off: every leg is equally likely).
    pub use_switch_prior: bool,
    /// Hypotheses less probable than this are dropped.
    pub prune_below: f64,
    pub max_hypotheses: usize,
    /// Hypotheses on one edge closer than this are one.
    pub merge_within_mm: f64,
    /// Hypotheses whose points lie closer than this to the best one's are never dropped (the
    /// sensors' biases cannot tell them apart yet).
    pub undecided_within_mm: f64,
    /// Factor on the Marvelmind 100 Hz stream's covariance (its rate over the fresh fixes' rate).
    pub marvelmind_inflation: f64,
    /// Added to every fix's variance per axis, mm² (what a sensor's covariance leaves out: the
    /// registration, the mounting of a hedge).
    pub camera_floor_mm2: f64,
    pub marvelmind_floor_mm2: f64,
    /// Standard deviation of the wheel encoders' speed, mm/s.
    pub odometry_sigma_mm_per_s: f64,
    /// The same when the encoders report a stand: a locomotive whose wheels do not turn does not
    /// move (a zero-velocity update), so the fixes average instead of wandering.
    pub standstill_sigma_mm_per_s: f64,
    /// Standard deviations of a placed locomotive.
    pub initial_sigma_mm: f64,
    pub initial_sigma_mm_per_s: f64,
    /// Speed uncertainty after a restart from a fix.
    pub reinit_sigma_mm_per_s: f64,
    /// Below this speed a locomotive stands (its direction of travel is kept).
    pub standstill_mm_per_s: f64,
}

impl Default for FusionConfig {
    fn default() -> Self {
        Self {
            // About 200 mm/s² of unmodelled acceleration over a 10 ms step, the service brake's
            // order of magnitude.
            accel_noise_mm2_per_s3: 4.0e4,
            gate_fix_nis: CHI2_99_2DOF,
            gate_speed_nis: CHI2_99_1DOF,
            reinit_after: 10,
            reinit_span: Duration::from_ms(500),
            reorder_window: Duration::from_ms(500),
            switch_prior: 0.98,
            use_switch_prior: true,
            prune_below: 1e-4,
            max_hypotheses: 8,
            merge_within_mm: 1.0,
            // A few times the cameras' lateral bias (up to 5 mm in the simulated lab).
            undecided_within_mm: 15.0,
            // 100 Hz interpolated from ~16 Hz fixes.
            marvelmind_inflation: 100.0 / 16.0,
            // The calibration's bias, about 2 mm per axis, which the pipeline's covariance leaves out.
            camera_floor_mm2: 4.0,
            marvelmind_floor_mm2: 25.0,
            odometry_sigma_mm_per_s: 3.0,
            standstill_sigma_mm_per_s: 0.1,
            initial_sigma_mm: 5.0,
            initial_sigma_mm_per_s: 5.0,
            reinit_sigma_mm_per_s: 100.0,
            standstill_mm_per_s: firmware_bridge::ato::STANDSTILL_MM_PER_S,
        }
    }
}

/// The probability of the locomotive being on one edge.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct BranchProb {
    pub edge: EdgeId,
    pub prob: f64,
}

/// One locomotive's fused state at one instant.
///
/// Serialised (JSON in recordings), not deserialised: its edge ids index into the graph that made it.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct FusedState {
    pub t: Timestamp,
    pub loco: LocoId,
    /// On the most probable hypothesis.
    pub edge: EdgeId,
    pub s_mm: f64,
    /// Direction of travel along `edge` (of the last motion, when standing).
    pub direction: Direction,
    /// Which way along `edge` the front faces.
    pub facing: Direction,
    /// Speed, never negative (it runs in `direction`), mm/s.
    pub speed_mm_per_s: f64,
    pub xy: YardPoint,
    /// Covariance of (s, v): mm², mm²/s, mm²/s².
    pub cov_along: [[f64; 2]; 2],
    /// The along-track variance in the yard frame (degenerate across the track).
    pub cov_xy: Cov2,
    /// Every edge a hypothesis is on, with its probability, most probable first.
    pub branch_probs: Vec<BranchProb>,
    /// Newest capture time among the measurements fused (the output's age is `t − t_newest`).
    pub t_newest: Timestamp,
}

impl FusedState {
    pub fn pos(&self) -> TrackPos {
        TrackPos {
            edge: self.edge,
            s_mm: self.s_mm,
        }
    }

    /// One standard deviation along the track, mm.
    pub fn sigma_along_mm(&self) -> f64 {
        self.cov_along[0][0].max(0.0).sqrt()
    }
}

/// Why a measurement was not fused.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum Rejection {
    #[error("invalid measurement: {0}")]
    Invalid(#[from] MeasurementFault),
    #[error("its time is absurd (captured after the run's present, or arriving far in the future)")]
    AbsurdTime,
    #[error("captured before the re-ordering window")]
    TooLate,
    #[error("no such locomotive is being tracked")]
    UnknownLoco,
}

/// Measurements refused before they reached a locomotive's filter.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RejectionCounts {
    pub invalid: u64,
    pub absurd_time: u64,
    pub too_late: u64,
    pub unknown_loco: u64,
}

/// The filter's tallies over every locomotive.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FusionCounts {
    pub rejected: RejectionCounts,
    /// Per sensor system (`camera`, `marvelmind`, `odometry`).
    pub by_sensor: BTreeMap<String, SensorTally>,
    pub reinitialised: u64,
}

/// A measurement arriving further ahead of the caller's present than this is absurd.
const MAX_FUTURE: Duration = Duration::from_ms(1000);

#[derive(Clone, Debug)]
struct Entry {
    key: OrderKey,
    measurement: Measurement,
    after: LocoTrack,
}

/// Total order of measurements: capture time, then sensor, then value bits, so equal capture
/// times never depend on the arrival order.
type OrderKey = (Timestamp, crate::measure::SensorId, [u64; 3]);

fn order_key(m: &Measurement) -> OrderKey {
    let bits = match m.kind {
        MeasurementKind::Fix2d { xy, cov } => [
            xy.x_mm.to_bits(),
            xy.y_mm.to_bits(),
            cov.xx_mm2.to_bits() ^ cov.yy_mm2.to_bits(),
        ],
        MeasurementKind::Odometry {
            speed_mm_per_s,
            ds_mm,
        } => [speed_mm_per_s.to_bits(), ds_mm.to_bits(), u64::MAX],
    };
    (m.t_capture, m.sensor, bits)
}

#[derive(Clone, Debug)]
struct LocoFusion {
    /// The state before the oldest buffered measurement.
    base: LocoTrack,
    entries: VecDeque<Entry>,
}

impl LocoFusion {
    fn latest(&self) -> &LocoTrack {
        self.entries.back().map_or(&self.base, |e| &e.after)
    }
}

/// The fusion of every locomotive.
#[derive(Clone, Debug)]
pub struct Fusion {
    graph: Arc<TrackGraph>,
    config: FusionConfig,
    locos: BTreeMap<LocoId, LocoFusion>,
    rejected: RejectionCounts,
}

impl Fusion {
    pub fn new(graph: Arc<TrackGraph>, config: FusionConfig) -> Self {
        Self {
            graph,
            config,
            locos: BTreeMap::new(),
            rejected: RejectionCounts::default(),
        }
    }

    pub fn config(&self) -> &FusionConfig {
        &self.config
    }

    pub fn graph(&self) -> &Arc<TrackGraph> {
        &self.graph
    }

    /// Starts (or restarts) tracking `loco`, standing at `pos` with its front facing `facing`.
    pub fn place(&mut self, loco: LocoId, t: Timestamp, pos: TrackPos, facing: Direction) {
        self.locos.insert(
            loco,
            LocoFusion {
                base: LocoTrack::placed(t, pos, facing, &self.config),
                entries: VecDeque::new(),
            },
        );
    }

    /// Fuses `m`, which the caller received by `now`; `switches` are the interlocking's positions.
    pub fn push(
        &mut self,
        m: &Measurement,
        now: Timestamp,
        switches: &dyn SwitchState,
    ) -> Result<(), Rejection> {
        let result = self.try_push(m, now, switches);
        if let Err(rejection) = result {
            let counts = &mut self.rejected;
            match rejection {
                Rejection::Invalid(_) => counts.invalid += 1,
                Rejection::AbsurdTime => counts.absurd_time += 1,
                Rejection::TooLate => counts.too_late += 1,
                Rejection::UnknownLoco => counts.unknown_loco += 1,
            }
        }
        result
    }

    fn try_push(
        &mut self,
        m: &Measurement,
        now: Timestamp,
        switches: &dyn SwitchState,
    ) -> Result<(), Rejection> {
        m.check()?;
        if m.t_capture > now || m.t_arrival > now + MAX_FUTURE {
            return Err(Rejection::AbsurdTime);
        }
        // Borrowed apart: the graph and settings alongside the locomotive's state.
        let Self {
            graph,
            config,
            locos,
            ..
        } = self;
        let window = config.reorder_window;
        let switches = config.use_switch_prior.then_some(switches);
        let loco = locos.get_mut(&m.loco).ok_or(Rejection::UnknownLoco)?;
        let newest = loco.latest().t_newest.max(m.t_capture);
        if m.t_capture < loco.base.t || newest - m.t_capture > window {
            return Err(Rejection::TooLate);
        }
        let key = order_key(m);
        let at = loco.entries.partition_point(|e| e.key <= key);
        let mut state = match at.checked_sub(1).and_then(|i| loco.entries.get(i)) {
            Some(before) => before.after.clone(),
            None => loco.base.clone(),
        };
        fuse(&mut state, m, graph, switches, config);
        let entry = Entry {
            key,
            measurement: *m,
            after: state,
        };
        loco.entries.insert(at, entry);
        // Fuse the later ones again, in order, from the new state.
        for i in at + 1..loco.entries.len() {
            let mut state = loco.entries[i - 1].after.clone();
            let measurement = loco.entries[i].measurement;
            fuse(&mut state, &measurement, graph, switches, config);
            loco.entries[i].after = state;
        }
        // The window moves on: what falls out of it becomes the base.
        while loco
            .entries
            .front()
            .is_some_and(|front| newest - front.key.0 > window)
            && let Some(front) = loco.entries.pop_front()
        {
            loco.base = front.after;
        }
        Ok(())
    }

    /// The fused state of `loco` predicted to `t` (no earlier than its newest measurement).
    pub fn state(
        &self,
        loco: LocoId,
        t: Timestamp,
        switches: &dyn SwitchState,
    ) -> Option<FusedState> {
        let switches = self.config.use_switch_prior.then_some(switches);
        let mut track = self.locos.get(&loco)?.latest().clone();
        track.predict_to(&self.graph, t.max(track.t), switches, &self.config);
        fused_state(
            &self.graph,
            self.config.standstill_mm_per_s,
            loco,
            t.max(track.t),
            &track,
        )
    }

    /// Every tracked locomotive's state at `t`, by id.
    pub fn states(&self, t: Timestamp, switches: &dyn SwitchState) -> Vec<FusedState> {
        self.locos
            .keys()
            .filter_map(|&loco| self.state(loco, t, switches))
            .collect()
    }

    /// The tallies so far.
    pub fn counts(&self) -> FusionCounts {
        let mut by_sensor: BTreeMap<String, SensorTally> = BTreeMap::new();
        let mut reinitialised = 0;
        for loco in self.locos.values() {
            let latest = loco.latest();
            reinitialised += latest.reinitialised;
            for (system, tally) in SYSTEMS.iter().zip(&latest.tallies) {
                let sum = by_sensor.entry(system.name().to_owned()).or_default();
                sum.accepted += tally.accepted;
                sum.gated += tally.gated;
                sum.nis_sum += tally.nis_sum;
            }
        }
        FusionCounts {
            rejected: self.rejected,
            by_sensor,
            reinitialised,
        }
    }
}

/// The sensor systems in the order of [`LocoTrack::tallies`].
const SYSTEMS: [SensorSystem; 3] = [
    SensorSystem::Camera,
    SensorSystem::Marvelmind,
    SensorSystem::Odometry,
];

fn tally_index(system: SensorSystem) -> usize {
    match system {
        SensorSystem::Camera => 0,
        SensorSystem::Marvelmind => 1,
        SensorSystem::Odometry => 2,
    }
}

/// Predicts `state` to `m`'s capture time and fuses it.
fn fuse(
    state: &mut LocoTrack,
    m: &Measurement,
    graph: &TrackGraph,
    switches: Option<&dyn SwitchState>,
    config: &FusionConfig,
) {
    state.predict_to(graph, m.t_capture, switches, config);
    let outcome = match m.kind {
        MeasurementKind::Fix2d { xy, cov } => {
            let (scale, floor) = match m.sensor.system {
                SensorSystem::Marvelmind => {
                    (config.marvelmind_inflation, config.marvelmind_floor_mm2)
                }
                _ => (1.0, config.camera_floor_mm2),
            };
            let r = [
                [cov.xx_mm2 * scale + floor, cov.xy_mm2 * scale],
                [cov.xy_mm2 * scale, cov.yy_mm2 * scale + floor],
            ];
            state.update_fix(graph, xy, r, switches, config)
        }
        MeasurementKind::Odometry { speed_mm_per_s, .. } => {
            let sigma = if speed_mm_per_s.abs() <= config.standstill_mm_per_s {
                config.standstill_sigma_mm_per_s
            } else {
                config.odometry_sigma_mm_per_s
            };
            let r = sigma * sigma;
            state.update_speed(graph, speed_mm_per_s, r, switches, config)
        }
    };
    let tally = &mut state.tallies[tally_index(m.sensor.system)];
    match outcome {
        Outcome::Accepted(innovation) => {
            tally.accepted += 1;
            tally.nis_sum += innovation.nis;
            state.t_newest = state.t_newest.max(m.t_capture);
        }
        Outcome::Gated | Outcome::Reinitialised => tally.gated += 1,
    }
}

fn fused_state(
    graph: &TrackGraph,
    standstill_mm_per_s: f64,
    loco: LocoId,
    t: Timestamp,
    track: &LocoTrack,
) -> Option<FusedState> {
    let best = track.best()?;
    let pos = TrackPos {
        edge: best.edge,
        s_mm: best.x.s_mm,
    };
    let pose = graph.pose_at(pos);
    let tangent = Vec2::from_angle(pose.heading_rad);
    let mut branch_probs: Vec<BranchProb> = Vec::new();
    for h in &track.hypotheses {
        match branch_probs.iter_mut().find(|b| b.edge == h.edge) {
            Some(b) => b.prob += h.weight,
            None => branch_probs.push(BranchProb {
                edge: h.edge,
                prob: h.weight,
            }),
        }
    }
    branch_probs.sort_by(|a, b| b.prob.total_cmp(&a.prob).then(a.edge.cmp(&b.edge)));
    let direction = if best.x.v_mm_per_s.abs() > standstill_mm_per_s {
        if best.x.v_mm_per_s > 0.0 {
            Direction::Increasing
        } else {
            Direction::Decreasing
        }
    } else {
        track.last_travel
    };
    Some(FusedState {
        t,
        loco,
        edge: best.edge,
        s_mm: best.x.s_mm,
        direction,
        facing: best.facing,
        speed_mm_per_s: best.x.v_mm_per_s.abs(),
        xy: pose.at,
        cov_along: best.x.p,
        cov_xy: yard_covariance(tangent, best.x.p[0][0]),
        branch_probs,
        t_newest: track.t_newest,
    })
}
