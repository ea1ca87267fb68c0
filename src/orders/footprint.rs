//! What a train occupies or needs: stretches of edges and switch positions, and how they are found.
//!
//! Interlocking works on [`LockUnit`]s: a stretch of one edge ([`Span`]) or a switch held in one
//! position together with its fouling zones. The planner turns a move into units ordered along the
//! route, each with the front position from which the train needs it and the rear position behind
//! which it is free again; a standing train holds the units under its body.
//!
//! Walking off a route (behind a standing train, beyond a stopping point) follows every way on at a
//! switch met from its stem, because which leg the body sits on is not known there: the footprint
//! is then larger than the train, never smaller.

use crate::plan::{
    DirectedEdge, Direction, EdgeEndKind, EdgeId, LegPosition, Route, SwitchId, TrackGraph,
    TrackPos,
};

/// The fouling point of a switch: how far beyond the switch's node (on each leg) a vehicle standing
/// on one leg is clear of vehicles on the other, mm. It is the clearance point where track centres
/// are 3.5 m apart at full size, 109 mm at 1:32; on the test field's R600 30° switch legs
/// (600 mm arc of 30° then straight) that spacing is reached about 370 mm beyond the node.
pub const FOULING_POINT_MM: f64 = 370.0;

/// Deepest walk off a route, in edges: far more than any train spans on the field's plans, and a
/// bound that keeps a malformed call from recursing without end.
const MAX_WALK_EDGES: usize = 64;

/// A stretch of one edge, `lo_s_mm..hi_s_mm` in the edge's own arc length.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Span {
    pub edge: EdgeId,
    pub lo_s_mm: f64,
    pub hi_s_mm: f64,
}

impl Span {
    /// Whether two spans share track (touching ends do not).
    pub fn overlaps(&self, other: &Span) -> bool {
        self.edge == other.edge && self.lo_s_mm < other.hi_s_mm && other.lo_s_mm < self.hi_s_mm
    }
}

/// What a lock unit holds.
#[derive(Clone, Debug, PartialEq)]
pub enum LockItem {
    /// Track: nobody else may hold an overlapping stretch.
    Track(Span),
    /// A switch set to `leg`; nobody else may hold it in another position, nor stand or run within
    /// its fouling zones (the first [`FOULING_POINT_MM`] of its other legs).
    Switch {
        switch: SwitchId,
        leg: LegPosition,
        fouling_zones: Vec<Span>,
    },
}

/// Which part of a move a unit belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Part {
    /// Under the train where the move starts.
    BodyAtStart,
    /// Swept by the move.
    Route,
    /// Beyond the route's end, under the train at its stop (and the overlap).
    BodyAtStop,
}

/// One thing to lock for a move, with where along the move it is needed and freed.
#[derive(Clone, Debug, PartialEq)]
pub struct LockUnit {
    pub item: LockItem,
    pub part: Part,
    /// The train's front position along the move from which it needs the unit, mm
    /// (−∞ for what it stands on); the end of authority stays this far minus the front's reach.
    pub needed_from_mm: f64,
    /// The train's rear position along the move from which the unit is free again, mm
    /// (+∞ for what it stands on at the stop).
    pub clear_mm: f64,
}

/// Where a train reaches from its reference point (the locomotive's centre), mm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrainReach {
    /// Ahead, in the driving direction.
    pub front_mm: f64,
    /// Behind.
    pub rear_mm: f64,
}

impl TrainReach {
    /// The whole train's length, mm.
    pub fn length_mm(&self) -> f64 {
        self.front_mm + self.rear_mm
    }
}

/// Entry and exit arc lengths of a route's step, and the distance along the route at its entry.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct StepSpan {
    pub step: DirectedEdge,
    pub entry_s_mm: f64,
    pub exit_s_mm: f64,
    pub entry_along_mm: f64,
}

impl StepSpan {
    /// The length of the edge the route uses, mm.
    pub fn length_mm(&self) -> f64 {
        (self.exit_s_mm - self.entry_s_mm).abs()
    }

    /// The distance along the route at the step's exit, mm.
    pub fn exit_along_mm(&self) -> f64 {
        self.entry_along_mm + self.length_mm()
    }

    /// The edge arc length at `along_mm` (clamped to the step).
    pub fn s_at(&self, along_mm: f64) -> f64 {
        let into = (along_mm - self.entry_along_mm).clamp(0.0, self.length_mm());
        self.entry_s_mm + self.step.direction.sign() * into
    }
}

/// The steps of a route with their arc-length spans, in driving order.
pub(crate) fn step_spans(graph: &TrackGraph, route: &Route) -> Vec<StepSpan> {
    let last = route.steps.len().saturating_sub(1);
    let mut along_mm = 0.0;
    let mut out = Vec::with_capacity(route.steps.len());
    for (i, &step) in route.steps.iter().enumerate() {
        let length = graph.edge(step.edge).length_mm();
        let (mut entry_s_mm, mut exit_s_mm) = match step.direction {
            Direction::Increasing => (0.0, length),
            Direction::Decreasing => (length, 0.0),
        };
        if i == 0 {
            entry_s_mm = route.start.s_mm;
        }
        if i == last {
            exit_s_mm = route.end.s_mm;
        }
        let span = StepSpan {
            step,
            entry_s_mm,
            exit_s_mm,
            entry_along_mm: along_mm,
        };
        along_mm = span.exit_along_mm();
        out.push(span);
    }
    out
}

/// A stretch of a route: the span of one edge, and where along the route it lies.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct RouteSpan {
    pub span: Span,
    pub from_mm: f64,
    pub to_mm: f64,
}

/// The spans a route covers between `from_mm` and `to_mm` along it (clipped to the route), in
/// driving order.
pub(crate) fn route_spans(steps: &[StepSpan], from_mm: f64, to_mm: f64) -> Vec<RouteSpan> {
    steps
        .iter()
        .filter_map(|st| {
            let a = from_mm.max(st.entry_along_mm);
            let b = to_mm.min(st.exit_along_mm());
            (b > a).then(|| {
                let (sa, sb) = (st.s_at(a), st.s_at(b));
                RouteSpan {
                    span: Span {
                        edge: st.step.edge,
                        lo_s_mm: sa.min(sb),
                        hi_s_mm: sa.max(sb),
                    },
                    from_mm: a,
                    to_mm: b,
                }
            })
        })
        .collect()
}

/// Track and switch positions found by walking off a route.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Footprint {
    pub spans: Vec<Span>,
    /// Switches passed where the way on was the only one (trailing from a leg), in their position.
    pub switches: Vec<(SwitchId, LegPosition)>,
}

/// Walks `distance_mm` from `from` in `direction`, every way on at facing switches.
pub fn walk(
    graph: &TrackGraph,
    from: TrackPos,
    direction: Direction,
    distance_mm: f64,
) -> Footprint {
    let mut out = Footprint::default();
    walk_into(
        graph,
        DirectedEdge {
            edge: from.edge,
            direction,
        },
        from.s_mm,
        distance_mm,
        0,
        &mut out,
    );
    out
}

fn walk_into(
    graph: &TrackGraph,
    d: DirectedEdge,
    entry_s_mm: f64,
    remaining_mm: f64,
    depth: usize,
    out: &mut Footprint,
) {
    if remaining_mm <= 0.0 || depth > MAX_WALK_EDGES {
        return;
    }
    let length = graph.edge(d.edge).length_mm();
    let available_mm = match d.direction {
        Direction::Increasing => length - entry_s_mm,
        Direction::Decreasing => entry_s_mm,
    }
    .max(0.0);
    let take_mm = remaining_mm.min(available_mm);
    if take_mm > 0.0 {
        let other = entry_s_mm + d.direction.sign() * take_mm;
        out.spans.push(Span {
            edge: d.edge,
            lo_s_mm: entry_s_mm.min(other),
            hi_s_mm: entry_s_mm.max(other),
        });
    }
    if remaining_mm <= available_mm {
        return;
    }
    let onward = graph.continuations(d);
    let only_way = onward.len() == 1;
    for c in onward {
        if only_way && let Some(switch) = c.switch {
            out.switches.push(switch);
        }
        walk_into(
            graph,
            c.next,
            entry_of(graph, c.next),
            remaining_mm - available_mm,
            depth + 1,
            out,
        );
    }
}

/// The arc length at which a directed edge is entered.
pub(crate) fn entry_of(graph: &TrackGraph, d: DirectedEdge) -> f64 {
    match d.direction {
        Direction::Increasing => 0.0,
        Direction::Decreasing => graph.edge(d.edge).length_mm(),
    }
}

/// Every position `distance_mm` away from `from` in `direction`, one per way on, with the
/// direction of travel there; ways that end at a buffer stop first are left out.
pub(crate) fn positions_ahead(
    graph: &TrackGraph,
    from: TrackPos,
    direction: Direction,
    distance_mm: f64,
) -> Vec<(TrackPos, Direction)> {
    let mut out = Vec::new();
    positions_into(
        graph,
        DirectedEdge {
            edge: from.edge,
            direction,
        },
        from.s_mm,
        distance_mm,
        0,
        &mut out,
    );
    out
}

fn positions_into(
    graph: &TrackGraph,
    d: DirectedEdge,
    entry_s_mm: f64,
    remaining_mm: f64,
    depth: usize,
    out: &mut Vec<(TrackPos, Direction)>,
) {
    if depth > MAX_WALK_EDGES {
        return;
    }
    let length = graph.edge(d.edge).length_mm();
    let available_mm = match d.direction {
        Direction::Increasing => length - entry_s_mm,
        Direction::Decreasing => entry_s_mm,
    }
    .max(0.0);
    if remaining_mm <= available_mm {
        out.push((
            TrackPos {
                edge: d.edge,
                s_mm: entry_s_mm + d.direction.sign() * remaining_mm,
            },
            d.direction,
        ));
        return;
    }
    for c in graph.continuations(d) {
        positions_into(
            graph,
            c.next,
            entry_of(graph, c.next),
            remaining_mm - available_mm,
            depth + 1,
            out,
        );
    }
}

/// The fouling zones of `switch` for a train using leg `leg`: the first [`FOULING_POINT_MM`] from
/// the node of each other leg (clamped to the leg's edge).
pub(crate) fn fouling_zones(graph: &TrackGraph, switch: SwitchId, leg: LegPosition) -> Vec<Span> {
    graph
        .switch(switch)
        .legs
        .iter()
        .filter(|(position, _)| *position != leg)
        .map(|(_, end)| {
            let length = graph.edge(end.edge).length_mm();
            let reach = FOULING_POINT_MM.min(length);
            match end.end {
                EdgeEndKind::Start => Span {
                    edge: end.edge,
                    lo_s_mm: 0.0,
                    hi_s_mm: reach,
                },
                EdgeEndKind::End => Span {
                    edge: end.edge,
                    lo_s_mm: length - reach,
                    hi_s_mm: length,
                },
            }
        })
        .collect()
}
