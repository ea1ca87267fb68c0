//! The simulated yard: locomotives driving their scenario's moves on the track plan, in virtual time.
//!
//! Stepped by the runtime with `advance_to(t)`; every [`CONTROL_PERIOD`] the driver decides and the
//! plant integrates in [`PLANT_SUBSTEPS`] substeps. Each locomotive has its own random source seeded
//! from the run's seed and its id, so adding a locomotive does not change another's noise. The truth
//! is a stream of [`TruthSample`]s, one per locomotive per control period.

use std::collections::VecDeque;
use std::sync::Arc;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::driver::{DriverCommand, drive};
use super::plant::{LocoPlant, PlantParams};
use super::scenario::{LocoSpec, ResolvedMove, ResolvedScenario, ResolvedWagon};
use crate::geom::YardPoint;
use crate::measure::LocoId;
use crate::plan::{Direction, Route, TrackGraph, TrackPos};
use crate::time::{Duration, Timestamp};

/// The simulation's control period (100 Hz, the rate of the ground truth).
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

/// A locomotive came to a stand at the end of a move.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StopRecord {
    pub t: Timestamp,
    pub loco: LocoId,
    /// Index of the move among this locomotive's moves.
    pub move_index: usize,
    /// The stopping point as the scenario names it.
    pub target: String,
    /// Signed along the route: positive beyond the stopping point, mm.
    pub error_mm: f64,
    pub route_length_mm: f64,
}

/// Something a locomotive did, reported as it happens.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub enum YardEvent {
    MoveStarted {
        t: Timestamp,
        loco: LocoId,
        move_index: usize,
        target: String,
        length_mm: f64,
    },
    Stopped(StopRecord),
    /// No route from where the locomotive stands to its next target: it stays put.
    Stuck {
        t: Timestamp,
        loco: LocoId,
        move_index: usize,
        target: String,
    },
}

#[derive(Clone, Debug)]
enum Activity {
    Dwelling { until: Timestamp },
    Driving { route: Route, travelled_mm: f64 },
    Done,
}

#[derive(Clone, Debug)]
struct SimLoco {
    spec: LocoSpec,
    plant: LocoPlant,
    rng: ChaCha8Rng,
    pos: TrackPos,
    travel: Direction,
    /// Which way along the current edge the front end faces.
    front: Direction,
    /// Whether the current move runs front first.
    forward: bool,
    pending: VecDeque<ResolvedMove>,
    current: Option<(usize, ResolvedMove)>,
    next_index: usize,
    activity: Activity,
}

/// The simulated yard.
#[derive(Clone, Debug)]
pub struct SimYard {
    graph: Arc<TrackGraph>,
    t: Timestamp,
    locos: Vec<SimLoco>,
    wagons: Vec<ResolvedWagon>,
    moves_total: usize,
}

/// The seed of one locomotive's random source.
fn loco_seed(seed: u64, loco: LocoId) -> u64 {
    seed ^ u64::from(loco.0).wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

impl SimYard {
    pub fn new(graph: Arc<TrackGraph>, scenario: &ResolvedScenario, seed: u64) -> Self {
        let locos = scenario
            .locos
            .iter()
            .map(|l| SimLoco {
                plant: LocoPlant::new(PlantParams::with_limits(
                    l.spec.max_speed_mm_per_s,
                    l.spec.max_accel_mm_per_s2,
                    l.spec.service_decel_mm_per_s2,
                )),
                rng: ChaCha8Rng::seed_from_u64(loco_seed(seed, l.spec.id)),
                spec: l.spec.clone(),
                pos: l.start,
                travel: Direction::Increasing,
                front: Direction::Increasing,
                forward: true,
                pending: l.moves.iter().cloned().collect(),
                current: None,
                next_index: 0,
                activity: Activity::Dwelling {
                    until: Timestamp::ZERO,
                },
            })
            .collect();
        Self {
            graph,
            t: Timestamp::ZERO,
            locos,
            wagons: scenario.wagons.clone(),
            moves_total: scenario.locos.iter().map(|l| l.moves.len()).sum(),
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

    pub fn moves_total(&self) -> usize {
        self.moves_total
    }

    /// Whether every locomotive has finished its moves (or is stuck) and stands.
    pub fn is_finished(&self) -> bool {
        self.locos
            .iter()
            .all(|l| matches!(l.activity, Activity::Done))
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

    fn step_loco(&mut self, i: usize, events: &mut Vec<YardEvent>) {
        let t = self.t;
        let graph = Arc::clone(&self.graph);
        let loco = &mut self.locos[i];
        if let Activity::Dwelling { until } = loco.activity
            && t >= until
        {
            loco.activity = match loco.pending.pop_front() {
                None => Activity::Done,
                Some(next) => {
                    let index = loco.next_index;
                    loco.next_index += 1;
                    match graph.route(loco.pos, next.target) {
                        Some(route) => {
                            events.push(YardEvent::MoveStarted {
                                t,
                                loco: loco.spec.id,
                                move_index: index,
                                target: next.spec.to.clone(),
                                length_mm: route.length_mm,
                            });
                            loco.current = Some((index, next));
                            loco.forward = route
                                .steps
                                .first()
                                .is_none_or(|d| d.direction == loco.front);
                            Activity::Driving {
                                route,
                                travelled_mm: 0.0,
                            }
                        }
                        None => {
                            events.push(YardEvent::Stuck {
                                t,
                                loco: loco.spec.id,
                                move_index: index,
                                target: next.spec.to.clone(),
                            });
                            loco.pending.clear();
                            Activity::Done
                        }
                    }
                }
            };
        }
        let Activity::Driving {
            route,
            travelled_mm,
        } = &mut loco.activity
        else {
            return;
        };
        let Some((index, current)) = &loco.current else {
            return;
        };
        let remaining = route.length_mm - *travelled_mm;
        let params = loco.plant.params;
        let speed_limit = current.spec.speed_mm_per_s;
        let command = drive(&params, remaining, loco.plant.speed_mm_per_s, speed_limit);
        let dt_s = CONTROL_PERIOD.as_secs_f64() / f64::from(PLANT_SUBSTEPS);
        match command {
            DriverCommand::Hold => loco.plant.hold(),
            DriverCommand::Accelerate { mm_per_s2 } => {
                for _ in 0..PLANT_SUBSTEPS {
                    *travelled_mm += loco.plant.step(mm_per_s2, dt_s, &mut loco.rng);
                }
            }
        }
        let (pos, travel) = position_along(&graph, route, *travelled_mm);
        loco.pos = pos;
        loco.travel = travel;
        loco.front = if loco.forward {
            travel
        } else {
            travel.reversed()
        };
        let remaining = route.length_mm - *travelled_mm;
        // Arrived once the driver holds at the stopping point, or stands past it.
        let arrived =
            command == DriverCommand::Hold || (loco.plant.is_standing() && remaining <= 0.0);
        if arrived {
            let record = StopRecord {
                t,
                loco: loco.spec.id,
                move_index: *index,
                target: current.spec.to.clone(),
                error_mm: -remaining,
                route_length_mm: route.length_mm,
            };
            let dwell = Duration::from_secs_f64(current.spec.dwell_s);
            events.push(YardEvent::Stopped(record));
            loco.current = None;
            loco.activity = Activity::Dwelling { until: t + dwell };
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::builtin_layout;
    use crate::sim::Scenario;
    use crate::sim::scenario::BUILTIN_SCENARIOS;

    fn yard(name: &str, seed: u64) -> SimYard {
        let (_, text) = BUILTIN_SCENARIOS.iter().find(|(n, _)| *n == name).unwrap();
        let scenario = Scenario::parse(name, text).unwrap();
        let graph = Arc::new(builtin_layout(&scenario.layout).unwrap().unwrap());
        let resolved = scenario.resolve(&graph).unwrap();
        SimYard::new(graph, &resolved, seed)
    }

    #[test]
    fn every_move_ends_at_a_stand_at_its_stopping_point() {
        let mut yard = yard("default", 11);
        let mut truth = Vec::new();
        let events = yard.advance_to(Timestamp::from_secs_f64(600.0), &mut truth);
        assert!(yard.is_finished());
        let stops: Vec<_> = events
            .iter()
            .filter_map(|e| match e {
                YardEvent::Stopped(s) => Some(s),
                _ => None,
            })
            .collect();
        assert_eq!(stops.len(), yard.moves_total());
        for stop in stops {
            assert!(stop.error_mm.abs() < 2.0, "{stop:?}");
        }
        // Truth every control period per locomotive, in time order, within the speed limits.
        assert!(truth.windows(2).all(|w| w[0].t <= w[1].t));
        assert!(
            truth
                .iter()
                .all(|t| t.speed_mm_per_s <= 350.0 && t.xy.is_finite())
        );
    }

    #[test]
    fn positions_move_continuously() {
        let mut yard = yard("tiny-switch", 5);
        let mut truth = Vec::new();
        yard.advance_to(Timestamp::from_secs_f64(120.0), &mut truth);
        for pair in truth.windows(2) {
            let step = pair[0].xy.distance_to(pair[1].xy);
            // 350 mm/s for 10 ms is 3.5 mm; allow for the chord of a curve.
            assert!(
                step <= 3.6,
                "{step} mm between {:?} and {:?}",
                pair[0].t,
                pair[1].t
            );
        }
    }
}
