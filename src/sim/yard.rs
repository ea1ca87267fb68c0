//! The simulated yard: locomotives on the track plan, each driven by its own firmware bridge, in
//! virtual time.
//!
//! Every locomotive carries the bridge's core ([`BridgeNode`]) exactly as the Raspberry Pi runs it:
//! the ATO controller talks to a simulated Arduino over the Arduino line protocol, and the Arduino
//! drives the one locomotive plant ([`LocoPlant`]) and reports its encoder. The controller reaches the
//! bridge over a [`LinkTransport`] (an in-memory link in the default run), through the same framing
//! and Noise session as in the lab.
//!
//! Stepped by the runtime with `advance_to(t)`; every [`CONTROL_PERIOD`] each locomotive reads its
//! encoder, takes what arrived on its link, lets its ATO decide, and integrates the plant in
//! [`PLANT_SUBSTEPS`] substeps. The track is set for the moves the runtime announces with
//! [`SimYard::expect_move`] (the interlocking sets the switches, and the simulated locomotive follows
//! them). Each locomotive has its own random source seeded from the run's seed and its id, so adding
//! a locomotive does not change another's noise. The truth is a stream of [`TruthSample`]s, one per
//! locomotive per control period.

use std::collections::BTreeMap;
use std::sync::Arc;

use firmware_bridge::ato::AtoConfig;
use firmware_bridge::node::{BridgeNode, SessionId};
use firmware_bridge::protocol::{AtoState, Heading};
use firmware_bridge::secure::{Entropy, Psk};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::arduino::{SimArduino, SimMotor};
use super::plant::{LocoPlant, PlantParams};
use super::scenario::{LocoSpec, ResolvedScenario, ResolvedWagon};
use crate::geom::YardPoint;
use crate::hardware::LinkTransport;
use crate::measure::LocoId;
use crate::plan::{Direction, Route, TrackGraph, TrackPos};
use crate::time::{Duration, Timestamp};

/// The simulation's control period (100 Hz: the bridge's control rate and the ground truth's).
pub const CONTROL_PERIOD: Duration = Duration::from_ms(10);
/// Plant integration steps per control period.
pub const PLANT_SUBSTEPS: u32 = 10;

/// The true state of one locomotive at one instant.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TruthSample {
    pub t: Timestamp,
    pub loco: LocoId,
    pub pos: TrackPos,
    /// Direction of travel along the edge (the last one, when standing).
    pub travel: Direction,
    pub speed_mm_per_s: f64,
    pub accel_mm_per_s2: f64,
    pub xy: YardPoint,
    /// Heading of travel, rad.
    pub heading_rad: f64,
    /// Heading the locomotive's front end faces, rad (against the travel when it runs backwards).
    pub front_heading_rad: f64,
    pub moving: bool,
    pub odometer_mm: f64,
}

impl TruthSample {
    /// `loco` standing at `pos` (its reference point) at `t`, its front along the edge's
    /// increasing s, nothing run yet.
    pub fn standing(graph: &TrackGraph, loco: LocoId, pos: TrackPos, t: Timestamp) -> Self {
        let pose = graph.pose_at(pos);
        Self {
            t,
            loco,
            pos,
            travel: Direction::Increasing,
            speed_mm_per_s: 0.0,
            accel_mm_per_s2: 0.0,
            xy: pose.at,
            heading_rad: pose.heading_rad,
            front_heading_rad: pose.heading_rad,
            moving: false,
            odometer_mm: 0.0,
        }
    }
}

/// A locomotive came to a stand at the end of a move, as the truth has it (the dispatcher keeps its
/// own [`crate::orders::StopRecord`] from the bridge's word).
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct TrueStop {
    pub t: Timestamp,
    pub loco: LocoId,
    /// Index of the move among this locomotive's moves.
    pub move_index: usize,
    /// The stopping point as the order names it.
    pub target: String,
    /// Signed along the route, from the truth: positive beyond the stopping point, mm.
    pub error_mm: f64,
    /// What was left to the end of authority at the stand (negative if it was passed), mm.
    pub eoa_margin_mm: f64,
    pub route_length_mm: f64,
}

/// Something a locomotive did, reported as it happens.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub enum YardEvent {
    MoveStarted {
        t: Timestamp,
        loco: LocoId,
        move_index: usize,
        target: String,
        length_mm: f64,
    },
    Stopped(TrueStop),
    /// The locomotive's next move cannot be planned from where it stands: it stays put, and its
    /// remaining moves are dropped.
    Stuck {
        t: Timestamp,
        loco: LocoId,
        move_index: usize,
        target: String,
        reason: String,
    },
    /// The bridge stopped on its own (link silent, emergency stop, position disagreement, …).
    FailSafe {
        t: Timestamp,
        loco: LocoId,
        state: AtoState,
    },
}

impl YardEvent {
    /// When it happened, on the run's clock.
    pub fn t(&self) -> Timestamp {
        match self {
            YardEvent::MoveStarted { t, .. }
            | YardEvent::Stuck { t, .. }
            | YardEvent::FailSafe { t, .. } => *t,
            YardEvent::Stopped(stop) => stop.t,
        }
    }
}

/// One line in words, its time on the run's clock first: the recording's `foxglove.Log` text.
impl std::fmt::Display for YardEvent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            YardEvent::MoveStarted {
                t,
                loco,
                move_index,
                target,
                length_mm,
            } => write!(
                f,
                "{t}: {loco} starts move {move_index} to {target} ({length_mm:.0} mm)"
            ),
            YardEvent::Stopped(stop) => write!(
                f,
                "{}: {} stands at {} (move {}), {:+.1} mm from the stopping point, {:.0} mm \
                 short of its end of authority",
                stop.t, stop.loco, stop.target, stop.move_index, stop.error_mm, stop.eoa_margin_mm
            ),
            YardEvent::Stuck {
                t,
                loco,
                move_index,
                target,
                reason,
            } => write!(
                f,
                "{t}: {loco}: move {move_index} to {target} cannot be planned ({reason}); it \
                 stays where it is"
            ),
            YardEvent::FailSafe { t, loco, state } => {
                write!(f, "{t}: {loco}: its bridge is {state}")
            }
        }
    }
}

/// A move the track is set for: the route a locomotive follows when its bridge runs that move.
#[derive(Clone, Debug, PartialEq)]
pub struct ExpectedMove {
    pub order: u32,
    pub move_index: u32,
    /// Index of the move among all of this locomotive's moves in the run.
    pub run_index: usize,
    pub route: Route,
    pub heading: Heading,
    pub stop_mm: f64,
    pub target: String,
}

/// The move a locomotive is running, and how far along it truly is.
#[derive(Clone, Debug)]
struct Running {
    expected: ExpectedMove,
    travelled_mm: f64,
    arrived: bool,
}

struct SimLoco {
    spec: LocoSpec,
    plant: LocoPlant,
    rng: ChaCha8Rng,
    arduino: SimArduino,
    node: BridgeNode,
    session: SessionId,
    link: Box<dyn LinkTransport + Send>,
    pos: TrackPos,
    travel: Direction,
    /// Which way along the current edge the front end faces.
    front: Direction,
    expected: BTreeMap<(u32, u32), ExpectedMove>,
    running: Option<Running>,
    last_state: AtoState,
}

impl std::fmt::Debug for SimLoco {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimLoco")
            .field("loco", &self.spec.id)
            .field("pos", &self.pos)
            .finish_non_exhaustive()
    }
}

/// The simulated yard.
#[derive(Debug)]
pub struct SimYard {
    graph: Arc<TrackGraph>,
    t: Timestamp,
    locos: Vec<SimLoco>,
    wagons: Vec<ResolvedWagon>,
}

/// The seed of one locomotive's random source.
fn loco_seed(seed: u64, loco: LocoId) -> u64 {
    seed ^ u64::from(loco.0).wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

/// The pre-shared link key of a simulated locomotive: drawn from the run's seed, so the controller
/// side of the simulation can know it and nobody else need.
pub fn sim_link_key(seed: u64, loco: LocoId) -> Psk {
    let mut rng = ChaCha8Rng::seed_from_u64(loco_seed(seed, loco) ^ 0x6B65_795F_6C69_6E6B);
    let mut key = [0u8; 32];
    for byte in &mut key {
        *byte = rng.random::<u8>();
    }
    Psk::from_bytes(key)
}

/// The bridge configuration of a simulated locomotive: its scenario limits on the plant's wheels.
pub fn sim_ato_config(spec: &LocoSpec) -> AtoConfig {
    let plant = plant_params(spec);
    AtoConfig {
        max_speed_mm_per_s: spec.max_speed_mm_per_s,
        max_accel_mm_per_s2: spec.max_accel_mm_per_s2,
        service_decel_mm_per_s2: spec.service_decel_mm_per_s2,
        emergency_decel_mm_per_s2: spec.service_decel_mm_per_s2 * super::plant::BRAKE_HEADROOM,
        wheel_diameter_mm: plant.wheel_diameter_mm,
        encoder_ticks_per_rev: plant.encoder_ticks_per_rev,
        motor_lag_s: super::plant::MOTOR_LAG_S,
        ..AtoConfig::default()
    }
}

fn plant_params(spec: &LocoSpec) -> PlantParams {
    PlantParams::with_limits(
        spec.max_speed_mm_per_s,
        spec.max_accel_mm_per_s2,
        spec.service_decel_mm_per_s2,
    )
}

impl SimYard {
    /// The yard with every locomotive of `scenario` at its start, at a stand, its bridge listening
    /// on the link end `links` gives for it (the controller holds the other end).
    pub fn new(
        graph: Arc<TrackGraph>,
        scenario: &ResolvedScenario,
        seed: u64,
        mut links: impl FnMut(LocoId) -> Box<dyn LinkTransport + Send>,
    ) -> Self {
        let locos = scenario
            .locos
            .iter()
            .map(|l| {
                let id = l.spec.id;
                let mut node = BridgeNode::new(
                    id.0,
                    sim_link_key(seed, id),
                    sim_ato_config(&l.spec),
                    Entropy::Seeded(loco_seed(seed, id)),
                );
                let session = node.open_session(0);
                SimLoco {
                    plant: LocoPlant::new(plant_params(&l.spec)),
                    rng: ChaCha8Rng::seed_from_u64(loco_seed(seed, id)),
                    arduino: SimArduino::default(),
                    node,
                    session,
                    link: links(id),
                    spec: l.spec.clone(),
                    pos: l.start,
                    travel: Direction::Increasing,
                    front: Direction::Increasing,
                    expected: BTreeMap::new(),
                    running: None,
                    last_state: AtoState::Idle,
                }
            })
            .collect();
        Self {
            graph,
            t: Timestamp::ZERO,
            locos,
            wagons: scenario.wagons.clone(),
        }
    }

    pub fn now(&self) -> Timestamp {
        self.t
    }

    pub fn graph(&self) -> &Arc<TrackGraph> {
        &self.graph
    }

    pub fn wagons(&self) -> &[ResolvedWagon] {
        &self.wagons
    }

    /// Where locomotive `loco` stands now (its reference point), if it is in the yard.
    pub fn position_of(&self, loco: LocoId) -> Option<TrackPos> {
        self.locos.iter().find(|l| l.spec.id == loco).map(|l| l.pos)
    }

    /// Sets the track for a move: when `loco`'s bridge runs move `move_index` of order `order`, the
    /// locomotive follows `route`.
    pub fn expect_move(&mut self, loco: LocoId, expected: ExpectedMove) {
        if let Some(l) = self.locos.iter_mut().find(|l| l.spec.id == loco) {
            l.expected
                .insert((expected.order, expected.move_index), expected);
        }
    }

    /// Whether every locomotive stands.
    pub fn all_standing(&self) -> bool {
        self.locos.iter().all(|l| l.plant.is_standing())
    }

    /// The bridge of `loco` (for its status and counters).
    pub fn bridge(&self, loco: LocoId) -> Option<&BridgeNode> {
        self.locos
            .iter()
            .find(|l| l.spec.id == loco)
            .map(|l| &l.node)
    }

    /// Advances to `t` in whole control periods; returns what happened, in time order.
    pub fn advance_to(&mut self, t: Timestamp, truth: &mut Vec<TruthSample>) -> Vec<YardEvent> {
        let mut events = Vec::new();
        while self.t + CONTROL_PERIOD <= t {
            self.t = self.t + CONTROL_PERIOD;
            for i in 0..self.locos.len() {
                self.step_loco(i, &mut events);
                truth.push(self.truth_of(i));
            }
        }
        events
    }

    /// The true state of every locomotive now, sorted by id.
    pub fn truth_now(&self) -> Vec<TruthSample> {
        (0..self.locos.len()).map(|i| self.truth_of(i)).collect()
    }

    fn truth_of(&self, i: usize) -> TruthSample {
        let loco = &self.locos[i];
        let pose = self.graph.pose_at(loco.pos);
        let heading_along = |d: Direction| match d {
            Direction::Increasing => pose.heading_rad,
            Direction::Decreasing => pose.heading_rad + std::f64::consts::PI,
        };
        let heading_rad = heading_along(loco.travel);
        let front_heading_rad = heading_along(loco.front);
        TruthSample {
            t: self.t,
            loco: loco.spec.id,
            pos: loco.pos,
            travel: loco.travel,
            speed_mm_per_s: loco.plant.speed_mm_per_s,
            accel_mm_per_s2: loco.plant.accel_mm_per_s2,
            xy: pose.at,
            heading_rad: crate::geom::wrap_angle(heading_rad),
            front_heading_rad: crate::geom::wrap_angle(front_heading_rad),
            moving: !loco.plant.is_standing(),
            odometer_mm: loco.plant.odometer_mm,
        }
    }

    /// One control period of locomotive `i`: encoder → bridge, link → bridge, the bridge decides,
    /// the Arduino drives the plant, bridge → link.
    fn step_loco(&mut self, i: usize, events: &mut Vec<YardEvent>) {
        let t = self.t;
        let now_ns = t.t_ns;
        let graph = Arc::clone(&self.graph);
        let loco = &mut self.locos[i];
        let reading = loco.arduino.encoder_line(loco.plant.encoder_ticks, now_ns);
        loco.node.arduino_bytes(now_ns, &reading);
        // A link that fails is a cut cable: the bridge hears nothing more, and its watchdog acts.
        while let Ok(Some(datagram)) = loco.link.poll_recv() {
            loco.node.session_bytes(loco.session, now_ns, &datagram);
        }
        let to_arduino = loco.node.tick(now_ns);
        loco.arduino.receive(now_ns, &to_arduino);
        let status = loco.node.status(now_ns);
        if status.state != loco.last_state {
            if matches!(status.state, AtoState::Stopping(_)) {
                events.push(YardEvent::FailSafe {
                    t,
                    loco: loco.spec.id,
                    state: status.state,
                });
            }
            loco.last_state = status.state;
        }
        let key = status.order.zip(status.move_index);
        let is_new = key.is_some_and(|k| {
            loco.running
                .as_ref()
                .is_none_or(|r| (r.expected.order, r.expected.move_index) != k)
        });
        if is_new
            && status.state == AtoState::Driving
            && let Some(expected) = key.and_then(|k| loco.expected.get(&k))
        {
            events.push(YardEvent::MoveStarted {
                t,
                loco: loco.spec.id,
                move_index: expected.run_index,
                target: expected.target.clone(),
                length_mm: expected.route.length_mm,
            });
            loco.running = Some(Running {
                expected: expected.clone(),
                travelled_mm: 0.0,
                arrived: false,
            });
        }
        let dt_s = CONTROL_PERIOD.as_secs_f64() / f64::from(PLANT_SUBSTEPS);
        let mut driven_mm = 0.0;
        for _ in 0..PLANT_SUBSTEPS {
            driven_mm += match loco.arduino.command(now_ns) {
                // The brake holds a standing locomotive; a moving one it brakes as hard as it can.
                SimMotor::Hold if loco.plant.is_standing() => {
                    loco.plant.hold();
                    0.0
                }
                SimMotor::Hold => loco.plant.step(f64::NEG_INFINITY, dt_s, &mut loco.rng),
                SimMotor::Accelerate { mm_per_s2 } => {
                    loco.plant.step(mm_per_s2, dt_s, &mut loco.rng)
                }
            };
        }
        let out = loco.node.session_output(loco.session);
        if !out.is_empty() {
            // A failed link drops what the bridge says, as a cut cable would.
            let _ = loco.link.send(&out);
        }
        let Some(running) = loco.running.as_mut() else {
            return;
        };
        running.travelled_mm += driven_mm;
        let (pos, travel) = position_along(&graph, &running.expected.route, running.travelled_mm);
        loco.pos = pos;
        loco.travel = travel;
        loco.front = match running.expected.heading {
            Heading::FrontFirst => travel,
            Heading::RearFirst => travel.reversed(),
        };
        let arrived_now = status.state == AtoState::Arrived
            && key == Some((running.expected.order, running.expected.move_index));
        if arrived_now && !running.arrived {
            running.arrived = true;
            events.push(YardEvent::Stopped(TrueStop {
                t,
                loco: loco.spec.id,
                move_index: running.expected.run_index,
                target: running.expected.target.clone(),
                error_mm: running.travelled_mm - running.expected.stop_mm,
                eoa_margin_mm: status.eoa_mm - running.travelled_mm,
                route_length_mm: running.expected.route.length_mm,
            }));
        }
    }
}

/// The position `travelled_mm` along `route`; past its end, on along the last edge as far as it goes.
fn position_along(graph: &TrackGraph, route: &Route, travelled_mm: f64) -> (TrackPos, Direction) {
    let at = route.pos_at(graph, travelled_mm);
    let beyond = travelled_mm - route.length_mm;
    if beyond <= 0.0 {
        return (at.pos, at.direction);
    }
    let length = graph.edge(at.pos.edge).length_mm();
    let s_mm = (at.pos.s_mm + at.direction.sign() * beyond).clamp(0.0, length);
    (
        TrackPos {
            edge: at.pos.edge,
            s_mm,
        },
        at.direction,
    )
}
