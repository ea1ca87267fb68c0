//! The planner: from a request ("loco 1: from arrival-2 to hump-1") to the moves of an order.
//!
//! A move is one route without reversing ([`TrackGraph::route`], Dijkstra over directed edges). When
//! no such route exists — or the only one runs through a parked wagon — the planner reverses once:
//! the train runs trailing through a switch onto its stem side, stands there clear of the switch's
//! points, and comes back through the switch onto another leg. Every switch of the plan is a
//! candidate (a dead-end is the usual one, but any stub that takes the train will do); the shortest
//! pair of routes wins.
//!
//! Conventions (shared with the scenario and the ATO):
//! - the locomotive's reference point is its centre, like the scenario's positions; a move's
//!   `stop_mm` is where that centre stops, measured along the move's route from its start (the
//!   centre where the move begins), so `along_mm` of the bridge's status means the same;
//! - wagons already coupled hang behind the locomotive on the order's first move (it pulls them),
//!   so after a reversal it pushes them; [`TrainReach`] says how far the train reaches ahead and
//!   behind its reference point on each move;
//! - a parked wagon's position is its centre, its length runs half each way.
//!
//! The speed profile is the move's line speed, lowered to [`DIVERGING_SPEED_MM_PER_S`] while any
//! part of the train is between a diverging leg's switch node and its fouling point, and to the
//! approach speed over the last stretch of a coupling approach.

use firmware_bridge::protocol::{
    Heading, Leg, Move, MoveKind, Obstacle, Order, RouteStep, SpeedSection, SwitchSetting,
};

use super::footprint::{
    FOULING_POINT_MM, LockItem, LockUnit, Part, Span, StepSpan, TrainReach, fouling_zones,
    positions_ahead, route_spans, step_spans, walk,
};
use crate::measure::LocoId;
use crate::plan::{
    Direction, EdgeEndKind, LegPosition, LocationError, Route, SwitchId, TrackGraph, TrackPos,
};
use crate::sim::{ResolvedMove, ResolvedScenario, ResolvedWagon};
use crate::source::FileError;
use crate::time::Duration;

/// Speed limit over a switch's diverging leg, mm/s: the field's R600 legs are ridden at this
/// speed in the lab (G-gauge practice for 600 mm radius points); the straight leg is not limited.
pub const DIVERGING_SPEED_MM_PER_S: f64 = 200.0;

/// Speed of a coupling approach's last stretch, mm/s: slow enough that the couplers engage
/// without pushing the wagon away.
pub const APPROACH_SPEED_MM_PER_S: f64 = 40.0;

/// Length of a coupling approach's slow stretch before the stopping point, mm.
pub const APPROACH_LENGTH_MM: f64 = 250.0;

/// How far beyond a switch's node on its stem side a reversing train's rear stands, mm: clear of
/// the points, with room for the stopping error.
pub const STEM_CLEARANCE_MM: f64 = 50.0;

/// Room left between a reversing train's front and the end of the track (a buffer stop), mm.
pub const BUFFER_CLEARANCE_MM: f64 = 50.0;

/// How far beyond a move's stopping point its end of authority lies when the whole route is
/// locked, mm (ETCS calls it the overlap). The ATO's own EoA margin must be smaller, so that the
/// stopping point, not the authority, decides where the train stops.
pub const AUTHORITY_OVERLAP_MM: f64 = 50.0;

/// Shortest move worth sending, mm: below it the train is already there.
const MIN_MOVE_MM: f64 = 1.0;

/// How closely a route must end at the depth a reversal stand was measured at, mm.
const STAND_TOLERANCE_MM: f64 = 1e-3;

/// How far a wagon's centre may lie off a route step's span and still count as on it, mm.
const ON_EDGE_TOLERANCE_MM: f64 = 1e-6;

/// The planner's tunables.
#[derive(Clone, Debug, PartialEq)]
pub struct PlanConfig {
    pub diverging_speed_mm_per_s: f64,
    pub approach_speed_mm_per_s: f64,
    pub approach_length_mm: f64,
    pub stem_clearance_mm: f64,
    pub buffer_clearance_mm: f64,
    /// Stand at a reversal point before driving back (the switch is thrown meanwhile).
    pub reversal_dwell: Duration,
}

impl Default for PlanConfig {
    fn default() -> Self {
        Self {
            diverging_speed_mm_per_s: DIVERGING_SPEED_MM_PER_S,
            approach_speed_mm_per_s: APPROACH_SPEED_MM_PER_S,
            approach_length_mm: APPROACH_LENGTH_MM,
            stem_clearance_mm: STEM_CLEARANCE_MM,
            buffer_clearance_mm: BUFFER_CLEARANCE_MM,
            reversal_dwell: Duration::from_ms(REVERSAL_DWELL_MS),
        }
    }
}

/// Default stand at a reversal point, ms: long enough for a switch motor to throw and report.
const REVERSAL_DWELL_MS: i64 = 2000;

/// A wagon standing on the track, not coupled to the locomotive.
#[derive(Clone, Debug, PartialEq)]
pub struct ParkedWagon {
    pub name: String,
    /// Its centre.
    pub pos: TrackPos,
    pub length_mm: f64,
}

impl From<&ResolvedWagon> for ParkedWagon {
    /// A scenario's wagon where it stands.
    fn from(wagon: &ResolvedWagon) -> Self {
        Self {
            name: wagon.spec.id.clone(),
            pos: wagon.pos,
            length_mm: wagon.spec.length_mm,
        }
    }
}

/// Where a request starts.
#[derive(Clone, Debug, PartialEq)]
pub enum Origin {
    /// A place, track or `TRACK@S_MM`; the locomotive is taken to face the way it first drives.
    Place(String),
    /// A position, with the direction along its edge that the locomotive's front faces.
    At { pos: TrackPos, facing: Direction },
}

/// A shunting request for one locomotive.
#[derive(Clone, Debug, PartialEq)]
pub struct OrderRequest {
    pub loco: LocoId,
    pub loco_length_mm: f64,
    /// Total length of the wagons already coupled (pulled on the first move), mm.
    pub coupled_length_mm: f64,
    pub from: Origin,
    /// A place, track or `TRACK@S_MM`; with `couple`, also a parked wagon's name.
    pub to: String,
    /// Couple to the first wagon met on the way to `to` (or to the wagon `to` names).
    pub couple: bool,
    /// Line speed, mm/s.
    pub speed_mm_per_s: f64,
    /// Stand at the end before the locomotive's next order may start.
    pub dwell: Duration,
}

/// One planned move without reversing: one route from the move's start to its target.
#[derive(Clone, Debug, PartialEq)]
pub struct MoveRequest {
    pub from: TrackPos,
    pub to: TrackPos,
    /// The target's name, for the run report.
    pub target: String,
    /// The direction the locomotive's front faces at `from`; `None`: the way it drives.
    pub facing: Option<Direction>,
    /// `Couple`: stop against the first wagon on the route; otherwise stop at `to`.
    pub kind: MoveKind,
    pub reach: TrainReach,
    pub speed_mm_per_s: f64,
    pub dwell: Duration,
}

/// A switch passed by a move.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlannedSwitch {
    pub switch: SwitchId,
    pub leg: LegPosition,
    /// Where along the route the switch's node is, mm.
    pub node_mm: f64,
    /// Where along the route its fouling point is passed, mm: [`FOULING_POINT_MM`] beyond the node
    /// when met from the stem (facing), as far before it when met from a leg (trailing); never
    /// below 0.
    pub at_mm: f64,
    /// Met from the stem.
    pub facing: bool,
}

/// A parked wagon on a move's route.
#[derive(Clone, Debug, PartialEq)]
pub struct PlannedObstacle {
    pub name: String,
    /// Its near end, mm along the route.
    pub from_mm: f64,
    pub length_mm: f64,
}

/// One move of a planned order.
#[derive(Clone, Debug, PartialEq)]
pub struct PlannedMove {
    pub kind: MoveKind,
    pub heading: Heading,
    /// The target's name, for the run report.
    pub target: String,
    pub route: Route,
    /// The length of each route step that the route uses (the first and last possibly in part), mm.
    pub step_lengths_mm: Vec<f64>,
    /// In driving order.
    pub switches: Vec<PlannedSwitch>,
    /// Rising `from_mm`, the first at 0.
    pub speed_profile: Vec<SpeedSection>,
    /// Where the locomotive's centre stops, mm along the route.
    pub stop_mm: f64,
    /// Sorted by `from_mm`.
    pub obstacles: Vec<PlannedObstacle>,
    pub approach_mm_per_s: Option<f64>,
    /// Stand after arriving before the next move starts.
    pub dwell: Duration,
    pub reach: TrainReach,
    /// What the move locks, sorted by `needed_from_mm` (progressive authority locks a prefix).
    pub units: Vec<LockUnit>,
    /// What the train stands on once arrived.
    pub standing_at_stop: Vec<LockUnit>,
}

/// An order: the moves of one locomotive, in order.
#[derive(Clone, Debug, PartialEq)]
pub struct PlannedOrder {
    pub loco: LocoId,
    pub moves: Vec<PlannedMove>,
}

/// Why a request cannot be planned.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error("cannot place \"{text}\": {source}")]
    Location {
        text: String,
        #[source]
        source: LocationError,
    },
    #[error("{what} must be a positive number of mm or mm/s, got {value}")]
    NotPositive { what: &'static str, value: f64 },
    #[error(
        "no route from {from} to {to}, not even reversing once on a stub that takes the \
         {train_length_mm:.0} mm train"
    )]
    NoRoute {
        from: String,
        to: String,
        train_length_mm: f64,
    },
    #[error(
        "the route from {from} to {to} runs through wagon \"{wagon}\" (and no reversal avoids it)"
    )]
    ThroughWagon {
        from: String,
        to: String,
        wagon: String,
    },
    #[error("no wagon to couple to on the way from {from} to {to}")]
    NoWagonToCouple { from: String, to: String },
    #[error("already at {to} (a {length_mm:.1} mm move)")]
    AlreadyThere { to: String, length_mm: f64 },
}

impl PlannedMove {
    /// The end of authority once the first `locked` units are locked, mm along the route: the front
    /// stays short of the first unit not locked, and the whole route locked gives the stop plus
    /// [`AUTHORITY_OVERLAP_MM`]. −∞ when not even the train's standing track is locked.
    pub fn end_of_authority_mm(&self, locked: usize) -> f64 {
        let full = self.stop_mm + AUTHORITY_OVERLAP_MM;
        match self.units.get(locked) {
            None => full,
            Some(unit) => (unit.needed_from_mm - self.reach.front_mm).min(full),
        }
    }

    /// The move as sent to the bridge, numbered `index` in its order.
    pub fn to_wire(&self, index: u32) -> Move {
        let route = self
            .route
            .steps
            .iter()
            .zip(&self.step_lengths_mm)
            .filter(|(_, length_mm)| **length_mm >= MIN_MOVE_MM)
            .map(|(d, length_mm)| RouteStep {
                edge: d.edge.0,
                reversed: d.direction == Direction::Decreasing,
                length_mm: *length_mm,
            })
            .collect();
        Move {
            index,
            kind: self.kind,
            heading: self.heading,
            route,
            switches: self
                .switches
                .iter()
                .map(|s| SwitchSetting {
                    switch: s.switch.0,
                    leg: wire_leg(s.leg),
                    at_mm: s.at_mm,
                })
                .collect(),
            speed_profile: self.speed_profile.clone(),
            stop_mm: self.stop_mm,
            obstacles: self
                .obstacles
                .iter()
                // The bridge supervises its reference point (the locomotive's centre): a wagon is
                // met when the centre is the front reach short of the wagon's near end.
                .map(|o| Obstacle {
                    name: o.name.clone(),
                    from_mm: o.from_mm - self.reach.front_mm,
                    length_mm: o.length_mm,
                })
                .collect(),
            approach_mm_per_s: self.approach_mm_per_s,
        }
    }
}

impl PlannedOrder {
    /// The order as sent to the bridge.
    pub fn to_wire(&self, id: u32) -> Order {
        Order {
            id,
            loco: self.loco.0,
            moves: self
                .moves
                .iter()
                .zip(0u32..)
                .map(|(m, i)| m.to_wire(i))
                .collect(),
        }
    }
}

/// The wire's name for a switch position.
pub fn wire_leg(leg: LegPosition) -> Leg {
    match leg {
        LegPosition::Left => Leg::Left,
        LegPosition::Straight => Leg::Straight,
        LegPosition::Right => Leg::Right,
    }
}

/// The reach of a locomotive of `loco_length_mm` pulling `coupled_length_mm` of wagons.
pub fn pulling_reach(loco_length_mm: f64, coupled_length_mm: f64) -> TrainReach {
    TrainReach {
        front_mm: loco_length_mm / 2.0,
        rear_mm: loco_length_mm / 2.0 + coupled_length_mm,
    }
}

/// What a train standing at `pos` holds: its body, front towards `facing`.
pub fn standing_units(
    graph: &TrackGraph,
    pos: TrackPos,
    facing: Direction,
    reach: TrainReach,
) -> Vec<LockUnit> {
    let mut units = Vec::new();
    for (direction, distance_mm) in [(facing, reach.front_mm), (facing.reversed(), reach.rear_mm)] {
        push_walk(
            graph,
            &mut units,
            walk(graph, pos, direction, distance_mm),
            Part::BodyAtStop,
            f64::NEG_INFINITY,
            f64::INFINITY,
        );
    }
    units
}

/// Plans one move without reversing; the scenario's moves are planned this way.
pub fn plan_move(
    graph: &TrackGraph,
    request: &MoveRequest,
    wagons: &[ParkedWagon],
    config: &PlanConfig,
) -> Result<PlannedMove, PlanError> {
    check_positive("the line speed", request.speed_mm_per_s)?;
    check_positive("the train's length", request.reach.length_mm())?;
    let route = graph
        .route(request.from, request.to)
        .ok_or_else(|| PlanError::NoRoute {
            from: describe(graph, request.from),
            to: request.target.clone(),
            train_length_mm: request.reach.length_mm(),
        })?;
    let heading = heading_for(&route, request.facing);
    build_move(
        graph,
        MoveShape {
            route,
            kind: request.kind,
            heading,
            target: request.target.clone(),
            reach: request.reach,
            speed_mm_per_s: request.speed_mm_per_s,
            dwell: request.dwell,
        },
        wagons,
        config,
    )
}

/// A scenario move as the controller requests it: a drive from `from`, where the locomotive of
/// `loco_length_mm` stands with its front towards `facing`, to the move's target.
pub fn scenario_request(
    loco_length_mm: f64,
    from: TrackPos,
    facing: Direction,
    next: &ResolvedMove,
) -> MoveRequest {
    MoveRequest {
        from,
        to: next.target,
        target: next.spec.to.clone(),
        facing: Some(facing),
        kind: MoveKind::Drive,
        reach: pulling_reach(loco_length_mm, 0.0),
        speed_mm_per_s: next.spec.speed_mm_per_s,
        dwell: Duration::from_secs_f64(next.spec.dwell_s),
    }
}

/// Where a locomotive stands once its centre is `along_mm` along `planned`'s route, and which way
/// its front faces there.
pub fn standing_after(
    graph: &TrackGraph,
    planned: &PlannedMove,
    along_mm: f64,
) -> (TrackPos, Direction) {
    let at = planned.route.pos_at(graph, along_mm);
    let facing = match planned.heading {
        Heading::FrontFirst => at.direction,
        Heading::RearFirst => at.direction.reversed(),
    };
    (at.pos, facing)
}

/// A scenario move the planner cannot plan, named by the scenario's file, line and element.
pub type UnplannableMove = FileError<PlanError>;

/// Plans every move of `scenario` as the controller will, each from where the one before stops
/// (every locomotive starts facing increasing s), around the parked wagons: the first move that
/// cannot be planned — a route fouled by a wagon, a train too long for any stub — is named, so a
/// scenario that could never run is refused before it starts. Whether the interlocking grants the
/// moves depends on where the other locomotives are at the time; that is the run's to find.
pub fn check_scenario(
    graph: &TrackGraph,
    scenario: &ResolvedScenario,
    config: &PlanConfig,
) -> Result<(), Box<UnplannableMove>> {
    let wagons: Vec<ParkedWagon> = scenario.wagons.iter().map(ParkedWagon::from).collect();
    for loco in &scenario.locos {
        let (mut standing, mut facing) = (loco.start, Direction::Increasing);
        for next in &loco.moves {
            let request = scenario_request(loco.spec.length_mm, standing, facing, next);
            let planned = plan_move(graph, &request, &wagons, config).map_err(|problem| {
                Box::new(FileError {
                    file: scenario.file.clone(),
                    line: next.spec.line,
                    element: next.spec.element(),
                    problem,
                })
            })?;
            (standing, facing) = standing_after(graph, &planned, planned.stop_mm);
        }
    }
    Ok(())
}

/// Plans an order: one move when a route without reversing exists and is clear of wagons,
/// otherwise two, reversing on the stem side of a switch (the shortest such pair).
pub fn plan_order(
    graph: &TrackGraph,
    request: &OrderRequest,
    wagons: &[ParkedWagon],
    config: &PlanConfig,
) -> Result<PlannedOrder, PlanError> {
    check_positive("the line speed", request.speed_mm_per_s)?;
    check_positive("the locomotive's length", request.loco_length_mm)?;
    if request.coupled_length_mm.is_nan() || request.coupled_length_mm < 0.0 {
        return Err(PlanError::NotPositive {
            what: "the coupled wagons' length",
            value: request.coupled_length_mm,
        });
    }
    let (start, facing, from_name) = match &request.from {
        Origin::Place(name) => (locate(graph, name)?, None, name.clone()),
        Origin::At { pos, facing } => (*pos, Some(*facing), describe(graph, *pos)),
    };
    let target = match wagons
        .iter()
        .find(|w| request.couple && w.name == request.to)
    {
        Some(wagon) => wagon.pos,
        None => locate(graph, &request.to)?,
    };
    let kind = if request.couple {
        MoveKind::Couple
    } else {
        MoveKind::Drive
    };
    let reach = pulling_reach(request.loco_length_mm, request.coupled_length_mm);
    let last_shape = |route: Route, heading: Heading, reach: TrainReach| MoveShape {
        route,
        kind,
        heading,
        target: request.to.clone(),
        reach,
        speed_mm_per_s: request.speed_mm_per_s,
        dwell: request.dwell,
    };

    let mut blocked: Option<PlanError> = None;
    if let Some(route) = graph.route(start, target) {
        let heading = heading_for(&route, facing);
        match build_move(graph, last_shape(route, heading, reach), wagons, config) {
            Ok(only) => {
                return Ok(PlannedOrder {
                    loco: request.loco,
                    moves: vec![only],
                });
            }
            Err(e @ PlanError::ThroughWagon { .. }) => blocked = Some(e),
            Err(e) => return Err(e),
        }
    }

    let mut best: Option<(f64, Vec<PlannedMove>)> = None;
    for stand in reversal_stands(graph, reach, config) {
        let Some(out) = graph.route(start, stand.pos) else {
            continue;
        };
        if !runs_through_the_stub(
            graph,
            &out,
            &stand,
            config.stem_clearance_mm + reach.rear_mm,
        ) {
            continue;
        }
        let Some(back) = graph.route_leaving(stand.pos, target, Some(stand.direction.reversed()))
        else {
            continue;
        };
        let total_mm = out.length_mm + back.length_mm;
        if best.as_ref().is_some_and(|(b, _)| total_mm >= *b) {
            continue;
        }
        let heading = heading_for(&out, facing);
        let first = MoveShape {
            route: out,
            kind: MoveKind::Drive,
            heading,
            target: format!("reversal beyond {}", graph.switch(stand.switch).name),
            reach,
            speed_mm_per_s: request.speed_mm_per_s,
            dwell: config.reversal_dwell,
        };
        let back_reach = TrainReach {
            front_mm: reach.rear_mm,
            rear_mm: reach.front_mm,
        };
        let moves = build_move(graph, first, wagons, config).and_then(|first| {
            build_move(
                graph,
                last_shape(back, flipped(heading), back_reach),
                wagons,
                config,
            )
            .map(|second| vec![first, second])
        });
        match moves {
            Ok(moves) => best = Some((total_mm, moves)),
            Err(e @ PlanError::ThroughWagon { .. }) => {
                blocked.get_or_insert(e);
            }
            Err(PlanError::NoWagonToCouple { .. } | PlanError::AlreadyThere { .. }) => {}
            Err(e) => return Err(e),
        }
    }
    match (best, blocked) {
        (Some((_, moves)), _) => Ok(PlannedOrder {
            loco: request.loco,
            moves,
        }),
        (None, Some(e)) => Err(e),
        (None, None) => Err(PlanError::NoRoute {
            from: from_name,
            to: request.to.clone(),
            train_length_mm: reach.length_mm(),
        }),
    }
}

fn check_positive(what: &'static str, value: f64) -> Result<(), PlanError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(PlanError::NotPositive { what, value })
    }
}

fn locate(graph: &TrackGraph, text: &str) -> Result<TrackPos, PlanError> {
    graph
        .locate(text)
        .map(|l| l.pos)
        .map_err(|source| PlanError::Location {
            text: text.to_owned(),
            source,
        })
}

fn describe(graph: &TrackGraph, pos: TrackPos) -> String {
    format!("{}@{:.1}", graph.edge(pos.edge).name, pos.s_mm)
}

fn heading_for(route: &Route, facing: Option<Direction>) -> Heading {
    match (facing, route.steps.first()) {
        (Some(f), Some(first)) if f != first.direction => Heading::RearFirst,
        _ => Heading::FrontFirst,
    }
}

fn flipped(heading: Heading) -> Heading {
    match heading {
        Heading::FrontFirst => Heading::RearFirst,
        Heading::RearFirst => Heading::FrontFirst,
    }
}

/// Where a train may stand to reverse through a switch.
#[derive(Clone, Copy, Debug, PartialEq)]
struct ReversalStand {
    switch: SwitchId,
    pos: TrackPos,
    /// The direction of travel arriving there (away from the switch).
    direction: Direction,
}

/// Every stand on the stem side of a switch where the train's rear is clear of the points and its
/// front short of the end of the track.
fn reversal_stands(
    graph: &TrackGraph,
    reach: TrainReach,
    config: &PlanConfig,
) -> Vec<ReversalStand> {
    let mut out = Vec::new();
    for (index, switch) in graph.switches().iter().enumerate() {
        let Ok(index) = u32::try_from(index) else {
            break;
        };
        let (entry_s_mm, direction) = match switch.stem.end {
            EdgeEndKind::Start => (0.0, Direction::Increasing),
            EdgeEndKind::End => (
                graph.edge(switch.stem.edge).length_mm(),
                Direction::Decreasing,
            ),
        };
        let at_points = TrackPos {
            edge: switch.stem.edge,
            s_mm: entry_s_mm,
        };
        let distance_mm = config.stem_clearance_mm + reach.rear_mm;
        for (pos, d) in positions_ahead(graph, at_points, direction, distance_mm) {
            let room_mm = reach.front_mm + config.buffer_clearance_mm;
            if !positions_ahead(graph, pos, d, room_mm).is_empty() {
                out.push(ReversalStand {
                    switch: SwitchId(index),
                    pos,
                    direction: d,
                });
            }
        }
    }
    out
}

/// Whether `route` arrives at the stand trailing through its switch with the switch's node the
/// stub's depth before the end, so the train stands where the stub was measured.
fn runs_through_the_stub(
    graph: &TrackGraph,
    route: &Route,
    stand: &ReversalStand,
    depth_mm: f64,
) -> bool {
    if route.steps.last().map(|d| d.direction) != Some(stand.direction) {
        return false;
    }
    let steps = step_spans(graph, route);
    switches_on(graph, route, &steps).iter().any(|s| {
        s.switch == stand.switch
            && !s.facing
            && (s.node_mm - (route.length_mm - depth_mm)).abs() < STAND_TOLERANCE_MM
    })
}

/// The parts of a move the planner decides before the geometry is worked out.
struct MoveShape {
    route: Route,
    kind: MoveKind,
    heading: Heading,
    target: String,
    reach: TrainReach,
    speed_mm_per_s: f64,
    dwell: Duration,
}

fn build_move(
    graph: &TrackGraph,
    shape: MoveShape,
    wagons: &[ParkedWagon],
    config: &PlanConfig,
) -> Result<PlannedMove, PlanError> {
    let MoveShape {
        route,
        kind,
        heading,
        target,
        reach,
        speed_mm_per_s,
        dwell,
    } = shape;
    let steps = step_spans(graph, &route);
    let obstacles = obstacles_on(&steps, route.length_mm, wagons);
    let from_name = describe(graph, route.start);
    let (stop_mm, approach_mm_per_s) = if kind == MoveKind::Couple {
        let Some(wagon) = obstacles.iter().find(|o| o.from_mm > reach.front_mm) else {
            return Err(PlanError::NoWagonToCouple {
                from: from_name,
                to: target,
            });
        };
        // The couplers meet where the train's front touches the wagon's near end.
        (
            wagon.from_mm - reach.front_mm,
            Some(config.approach_speed_mm_per_s),
        )
    } else {
        (route.length_mm, None)
    };
    if stop_mm < MIN_MOVE_MM {
        return Err(PlanError::AlreadyThere {
            to: target,
            length_mm: stop_mm,
        });
    }
    if let Some(wagon) = first_wagon_swept(graph, &route, &steps, reach, stop_mm, wagons) {
        return Err(PlanError::ThroughWagon {
            from: from_name,
            to: target,
            wagon: wagon.to_owned(),
        });
    }
    let switches = switches_on(graph, &route, &steps);
    let speed_profile = speed_profile(
        &switches,
        reach,
        speed_mm_per_s,
        stop_mm,
        approach_mm_per_s,
        config,
    );
    let units = lock_units(graph, &route, &steps, &switches, reach, stop_mm);
    let standing_at_stop = standing_at(graph, &route, &steps, &switches, reach, stop_mm);
    Ok(PlannedMove {
        kind,
        heading,
        target,
        step_lengths_mm: steps.iter().map(StepSpan::length_mm).collect(),
        route,
        switches,
        speed_profile,
        stop_mm,
        obstacles,
        approach_mm_per_s,
        dwell,
        reach,
        units,
        standing_at_stop,
    })
}

/// Parked wagons whose centre lies on the route's edges (or just beyond its ends, with the wagon
/// reaching onto the route), sorted by their near end along the route.
fn obstacles_on(
    steps: &[StepSpan],
    length_mm: f64,
    wagons: &[ParkedWagon],
) -> Vec<PlannedObstacle> {
    let last = steps.len().saturating_sub(1);
    let mut out: Vec<PlannedObstacle> = wagons
        .iter()
        .filter_map(|w| {
            let half = w.length_mm / 2.0;
            steps.iter().enumerate().find_map(|(i, st)| {
                if st.step.edge != w.pos.edge {
                    return None;
                }
                let centre_mm =
                    st.entry_along_mm + (w.pos.s_mm - st.entry_s_mm) * st.step.direction.sign();
                let low = if i == 0 {
                    st.entry_along_mm - half
                } else {
                    st.entry_along_mm - ON_EDGE_TOLERANCE_MM
                };
                let high = if i == last {
                    st.exit_along_mm() + half
                } else {
                    st.exit_along_mm() + ON_EDGE_TOLERANCE_MM
                };
                let on_route = (low..=high).contains(&centre_mm)
                    && centre_mm + half > 0.0
                    && centre_mm - half < length_mm;
                on_route.then(|| PlannedObstacle {
                    name: w.name.clone(),
                    from_mm: centre_mm - half,
                    length_mm: w.length_mm,
                })
            })
        })
        .collect();
    out.sort_by(|a, b| a.from_mm.total_cmp(&b.from_mm));
    out
}

/// The first wagon (by the order given) whose track overlaps what the train's front sweeps from its
/// start to its stop.
fn first_wagon_swept<'w>(
    graph: &TrackGraph,
    route: &Route,
    steps: &[StepSpan],
    reach: TrainReach,
    stop_mm: f64,
    wagons: &'w [ParkedWagon],
) -> Option<&'w str> {
    let front_at_stop_mm = stop_mm + reach.front_mm;
    let mut swept: Vec<Span> = route_spans(steps, reach.front_mm, front_at_stop_mm)
        .into_iter()
        .map(|r| r.span)
        .collect();
    if front_at_stop_mm > route.length_mm
        && let Some(last) = route.steps.last()
    {
        swept.extend(
            walk(
                graph,
                route.end,
                last.direction,
                front_at_stop_mm - route.length_mm,
            )
            .spans,
        );
    }
    wagons
        .iter()
        .find(|w| {
            let half = w.length_mm / 2.0;
            [Direction::Increasing, Direction::Decreasing]
                .into_iter()
                .flat_map(|d| walk(graph, w.pos, d, half).spans)
                .any(|ws| swept.iter().any(|s| s.overlaps(&ws)))
        })
        .map(|w| w.name.as_str())
}

fn switches_on(graph: &TrackGraph, route: &Route, steps: &[StepSpan]) -> Vec<PlannedSwitch> {
    steps
        .windows(2)
        .filter_map(|pair| {
            let (before, after) = (pair[0], pair[1]);
            let continuation = graph
                .continuations(before.step)
                .into_iter()
                .find(|c| c.next == after.step)?;
            let (switch, leg) = continuation.switch?;
            let (_, arriving, _) = graph.exit_of(before.step);
            let facing = graph.switch(switch).stem == arriving;
            let node_mm = before.exit_along_mm();
            let at_mm = if facing {
                node_mm + FOULING_POINT_MM
            } else {
                (node_mm - FOULING_POINT_MM).max(0.0)
            };
            Some(PlannedSwitch {
                switch,
                leg,
                node_mm,
                at_mm,
                facing,
            })
        })
        .filter(|s| s.node_mm <= route.length_mm)
        .collect()
}

/// A stretch with a lower speed limit, for the reference point.
#[derive(Clone, Copy, Debug)]
struct Slow {
    from_mm: f64,
    to_mm: f64,
    limit_mm_per_s: f64,
}

fn speed_profile(
    switches: &[PlannedSwitch],
    reach: TrainReach,
    line_mm_per_s: f64,
    stop_mm: f64,
    approach_mm_per_s: Option<f64>,
    config: &PlanConfig,
) -> Vec<SpeedSection> {
    let mut slow: Vec<Slow> = switches
        .iter()
        .filter(|s| s.leg != LegPosition::Straight)
        .map(|s| {
            // The zone between node and fouling point, widened so the whole train is slow in it.
            let (zone_from, zone_to) = if s.facing {
                (s.node_mm, s.at_mm)
            } else {
                (s.at_mm, s.node_mm)
            };
            Slow {
                from_mm: zone_from - reach.front_mm,
                to_mm: zone_to + reach.rear_mm,
                limit_mm_per_s: config.diverging_speed_mm_per_s,
            }
        })
        .collect();
    if let Some(approach) = approach_mm_per_s {
        slow.push(Slow {
            from_mm: stop_mm - config.approach_length_mm,
            to_mm: f64::INFINITY,
            limit_mm_per_s: approach,
        });
    }
    let limit_at = |along_mm: f64| {
        slow.iter()
            .filter(|s| s.from_mm <= along_mm && along_mm < s.to_mm)
            .fold(line_mm_per_s, |v, s| v.min(s.limit_mm_per_s))
    };
    let mut breaks: Vec<f64> = std::iter::once(0.0)
        .chain(slow.iter().flat_map(|s| [s.from_mm, s.to_mm]))
        .filter(|b| b.is_finite() && *b >= 0.0)
        .collect();
    breaks.sort_by(f64::total_cmp);
    breaks.dedup();
    let mut profile: Vec<SpeedSection> = Vec::new();
    for from_mm in breaks {
        let limit_mm_per_s = limit_at(from_mm);
        if profile
            .last()
            .is_none_or(|last| last.limit_mm_per_s != limit_mm_per_s)
        {
            profile.push(SpeedSection {
                from_mm,
                limit_mm_per_s,
            });
        }
    }
    profile
}

/// Pushes a walk's spans and switches as units.
fn push_walk(
    graph: &TrackGraph,
    units: &mut Vec<LockUnit>,
    found: super::footprint::Footprint,
    part: Part,
    needed_from_mm: f64,
    clear_mm: f64,
) {
    for span in found.spans {
        units.push(LockUnit {
            item: LockItem::Track(span),
            part,
            needed_from_mm,
            clear_mm,
        });
    }
    for (switch, leg) in found.switches {
        units.push(LockUnit {
            item: LockItem::Switch {
                switch,
                leg,
                fouling_zones: fouling_zones(graph, switch, leg),
            },
            part,
            needed_from_mm,
            clear_mm,
        });
    }
}

fn switch_unit(
    graph: &TrackGraph,
    s: &PlannedSwitch,
    part: Part,
    needed_from_mm: f64,
    clear_mm: f64,
) -> LockUnit {
    LockUnit {
        item: LockItem::Switch {
            switch: s.switch,
            leg: s.leg,
            fouling_zones: fouling_zones(graph, s.switch, s.leg),
        },
        part,
        needed_from_mm,
        clear_mm,
    }
}

/// The units a move locks, sorted by where the front needs them.
fn lock_units(
    graph: &TrackGraph,
    route: &Route,
    steps: &[StepSpan],
    switches: &[PlannedSwitch],
    reach: TrainReach,
    stop_mm: f64,
) -> Vec<LockUnit> {
    let mut units = Vec::new();
    let (Some(first), Some(last)) = (route.steps.first(), route.steps.last()) else {
        return units;
    };
    // Behind the start: free once the rear has reached the start.
    push_walk(
        graph,
        &mut units,
        walk(
            graph,
            route.start,
            first.direction.reversed(),
            reach.rear_mm,
        ),
        Part::BodyAtStart,
        f64::NEG_INFINITY,
        0.0,
    );
    let reach_end_mm = (stop_mm + reach.front_mm + AUTHORITY_OVERLAP_MM).min(route.length_mm);
    // Switches first: at equal need, a switch is locked before the track beyond it.
    for s in switches.iter().filter(|s| s.node_mm < reach_end_mm) {
        let needed_mm = if s.facing { s.node_mm } else { s.at_mm };
        let under_body = needed_mm < reach.front_mm;
        let clear_mm = if s.facing { s.at_mm } else { s.node_mm };
        units.push(switch_unit(
            graph,
            s,
            if under_body {
                Part::BodyAtStart
            } else {
                Part::Route
            },
            if under_body {
                f64::NEG_INFINITY
            } else {
                needed_mm
            },
            clear_mm,
        ));
    }
    for stretch in route_spans(steps, 0.0, reach_end_mm) {
        let under_body = stretch.from_mm < reach.front_mm;
        units.push(LockUnit {
            item: LockItem::Track(stretch.span),
            part: if under_body {
                Part::BodyAtStart
            } else {
                Part::Route
            },
            needed_from_mm: if under_body {
                f64::NEG_INFINITY
            } else {
                stretch.from_mm
            },
            clear_mm: stretch.to_mm,
        });
    }
    let beyond_mm = stop_mm + reach.front_mm + AUTHORITY_OVERLAP_MM - route.length_mm;
    if beyond_mm > 0.0 {
        push_walk(
            graph,
            &mut units,
            walk(graph, route.end, last.direction, beyond_mm),
            Part::BodyAtStop,
            route.length_mm,
            f64::INFINITY,
        );
    }
    units.sort_by(|a, b| a.needed_from_mm.total_cmp(&b.needed_from_mm));
    units
}

/// What the train stands on at its stop.
fn standing_at(
    graph: &TrackGraph,
    route: &Route,
    steps: &[StepSpan],
    switches: &[PlannedSwitch],
    reach: TrainReach,
    stop_mm: f64,
) -> Vec<LockUnit> {
    let mut units = Vec::new();
    let (Some(first), Some(last)) = (route.steps.first(), route.steps.last()) else {
        return units;
    };
    let (rear_mm, front_mm) = (stop_mm - reach.rear_mm, stop_mm + reach.front_mm);
    for stretch in route_spans(steps, rear_mm, front_mm) {
        units.push(LockUnit {
            item: LockItem::Track(stretch.span),
            part: Part::BodyAtStop,
            needed_from_mm: f64::NEG_INFINITY,
            clear_mm: f64::INFINITY,
        });
    }
    for s in switches
        .iter()
        .filter(|s| (rear_mm..=front_mm).contains(&s.node_mm))
    {
        units.push(switch_unit(
            graph,
            s,
            Part::BodyAtStop,
            f64::NEG_INFINITY,
            f64::INFINITY,
        ));
    }
    if front_mm > route.length_mm {
        push_walk(
            graph,
            &mut units,
            walk(graph, route.end, last.direction, front_mm - route.length_mm),
            Part::BodyAtStop,
            f64::NEG_INFINITY,
            f64::INFINITY,
        );
    }
    if rear_mm < 0.0 {
        push_walk(
            graph,
            &mut units,
            walk(graph, route.start, first.direction.reversed(), -rear_mm),
            Part::BodyAtStop,
            f64::NEG_INFINITY,
            f64::INFINITY,
        );
    }
    units
}
