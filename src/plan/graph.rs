//! The validated track graph: nodes, edges, switches, buffer stops, named tracks and places.
//!
//! A `TrackGraph` is only made by [`crate::plan::parse_layout`], which checks every reference, so
//! the ids it hands out always index into it and nothing downstream re-checks them.

use std::collections::BTreeMap;
use std::fmt;

use serde::{Deserialize, Serialize};

use super::geometry::EdgeGeometry;
use super::index::ProjectionIndex;
use crate::geom::{Outline, Pose2};

macro_rules! index_id {
    ($(#[$meta:meta])* $name:ident) => {
        $(#[$meta])*
        ///
        /// Only a `TrackGraph` hands these out (it is not `Deserialize`), so one always indexes
        /// into the graph that made it.
        #[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, schemars::JsonSchema)]
        #[serde(transparent)]
        pub struct $name(pub(crate) u32);

        impl $name {
            pub fn index(self) -> usize {
                self.0 as usize
            }
        }
    };
}

index_id!(
    /// A node of a [`TrackGraph`].
    NodeId
);
index_id!(
    /// An edge of a [`TrackGraph`].
    EdgeId
);
index_id!(
    /// A switch of a [`TrackGraph`].
    SwitchId
);
index_id!(
    /// A named track of a [`TrackGraph`].
    TrackId
);

/// Which side of a node's axis an edge end attaches to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum Side {
    /// The edge leaves the node along the node's heading.
    Plus,
    /// The edge leaves the node against the node's heading.
    Minus,
}

impl Side {
    pub fn opposite(self) -> Side {
        match self {
            Side::Plus => Side::Minus,
            Side::Minus => Side::Plus,
        }
    }

    pub fn symbol(self) -> char {
        match self {
            Side::Plus => '+',
            Side::Minus => '-',
        }
    }
}

/// One of the two ends of an edge.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum EdgeEndKind {
    /// s = 0.
    Start,
    /// s = length.
    End,
}

/// An edge end as seen from its node.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
pub struct EdgeEnd {
    pub edge: EdgeId,
    pub end: EdgeEndKind,
}

/// Travel along an edge, with or against increasing s.
#[derive(
    Clone,
    Copy,
    Debug,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
)]
pub enum Direction {
    #[serde(rename = "increasing")]
    Increasing,
    #[serde(rename = "decreasing")]
    Decreasing,
}

impl std::fmt::Display for Direction {
    /// `increasing s` or `decreasing s`: the way along its edge, in the words of the plan's files.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Direction::Increasing => "increasing s",
            Direction::Decreasing => "decreasing s",
        })
    }
}

impl Direction {
    pub fn reversed(self) -> Direction {
        match self {
            Direction::Increasing => Direction::Decreasing,
            Direction::Decreasing => Direction::Increasing,
        }
    }

    /// +1 for increasing s, −1 for decreasing.
    pub fn sign(self) -> f64 {
        match self {
            Direction::Increasing => 1.0,
            Direction::Decreasing => -1.0,
        }
    }
}

/// An edge travelled in one direction.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
pub struct DirectedEdge {
    pub edge: EdgeId,
    pub direction: Direction,
}

/// A position on the track: an edge and the arc length from its start.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TrackPos {
    pub edge: EdgeId,
    pub s_mm: f64,
}

/// The position of a switch: the leg it is set to.
#[derive(
    Clone,
    Copy,
    Debug,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum LegPosition {
    Left,
    Straight,
    Right,
}

impl LegPosition {
    pub const ALL: [LegPosition; 3] =
        [LegPosition::Left, LegPosition::Straight, LegPosition::Right];

    pub fn name(self) -> &'static str {
        match self {
            LegPosition::Left => "left",
            LegPosition::Straight => "straight",
            LegPosition::Right => "right",
        }
    }
}

impl fmt::Display for LegPosition {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SwitchKind {
    TwoWay,
    ThreeWay,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Node {
    pub name: String,
    pub pose: Pose2,
    /// Edge ends on the + side, sorted.
    pub plus: Vec<EdgeEnd>,
    /// Edge ends on the − side, sorted.
    pub minus: Vec<EdgeEnd>,
    pub switch: Option<SwitchId>,
    pub has_buffer_stop: bool,
}

impl Node {
    pub fn ends(&self, side: Side) -> &[EdgeEnd] {
        match side {
            Side::Plus => &self.plus,
            Side::Minus => &self.minus,
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Edge {
    pub name: String,
    pub from: NodeId,
    pub from_side: Side,
    pub to: NodeId,
    pub to_side: Side,
    pub geometry: EdgeGeometry,
}

impl Edge {
    pub fn length_mm(&self) -> f64 {
        self.geometry.length_mm()
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Switch {
    pub name: String,
    pub node: NodeId,
    pub kind: SwitchKind,
    pub stem: EdgeEnd,
    /// The legs by position, sorted left, straight, right.
    pub legs: Vec<(LegPosition, EdgeEnd)>,
}

impl Switch {
    pub fn leg(&self, position: LegPosition) -> Option<EdgeEnd> {
        self.legs
            .iter()
            .find(|(p, _)| *p == position)
            .map(|(_, end)| *end)
    }

    pub fn position_of(&self, end: EdgeEnd) -> Option<LegPosition> {
        self.legs.iter().find(|(_, e)| *e == end).map(|(p, _)| *p)
    }
}

/// A named track: consecutive edges, with s running from the first edge's entry.
#[derive(Clone, Debug, PartialEq)]
pub struct Track {
    pub name: String,
    pub path: Vec<DirectedEdge>,
    pub length_mm: f64,
}

/// A named point along a track.
#[derive(Clone, Debug, PartialEq)]
pub struct Place {
    pub name: String,
    pub track: TrackId,
    pub s_mm: f64,
}

/// One way on from the end of a directed edge.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Continuation {
    pub next: DirectedEdge,
    /// The switch passed and the position it must be in, if the node is a switch.
    pub switch: Option<(SwitchId, LegPosition)>,
}

/// The validated track plan.
#[derive(Clone, Debug)]
pub struct TrackGraph {
    pub(crate) name: String,
    pub(crate) description: String,
    pub(crate) plate: Outline,
    pub(crate) room: Outline,
    pub(crate) nodes: Vec<Node>,
    pub(crate) edges: Vec<Edge>,
    pub(crate) switches: Vec<Switch>,
    pub(crate) tracks: Vec<Track>,
    pub(crate) places: Vec<Place>,
    pub(crate) edge_by_name: BTreeMap<String, EdgeId>,
    pub(crate) track_by_name: BTreeMap<String, TrackId>,
    pub(crate) place_by_name: BTreeMap<String, usize>,
    pub(crate) index: ProjectionIndex,
}

/// Counts of a plan, as `yardmaster plan check --json` prints them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanSummary {
    pub name: String,
    pub nodes: usize,
    pub edges: usize,
    /// Two-way switches only.
    pub switches: usize,
    pub three_way_switches: usize,
    pub buffer_stops: usize,
    pub track_length_mm: f64,
    pub tracks: usize,
    pub places: usize,
}

impl TrackGraph {
    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn description(&self) -> &str {
        &self.description
    }

    pub fn plate(&self) -> &Outline {
        &self.plate
    }

    pub fn room(&self) -> &Outline {
        &self.room
    }

    pub fn nodes(&self) -> &[Node] {
        &self.nodes
    }

    pub fn edges(&self) -> &[Edge] {
        &self.edges
    }

    pub fn switches(&self) -> &[Switch] {
        &self.switches
    }

    pub fn tracks(&self) -> &[Track] {
        &self.tracks
    }

    pub fn places(&self) -> &[Place] {
        &self.places
    }

    pub fn node(&self, id: NodeId) -> &Node {
        &self.nodes[id.index()]
    }

    pub fn edge(&self, id: EdgeId) -> &Edge {
        &self.edges[id.index()]
    }

    pub fn switch(&self, id: SwitchId) -> &Switch {
        &self.switches[id.index()]
    }

    pub fn track(&self, id: TrackId) -> &Track {
        &self.tracks[id.index()]
    }

    pub fn edge_ids(&self) -> impl Iterator<Item = EdgeId> + '_ {
        (0..self.edges.len() as u32).map(EdgeId)
    }

    pub fn switch_ids(&self) -> impl Iterator<Item = SwitchId> + '_ {
        (0..self.switches.len() as u32).map(SwitchId)
    }

    pub fn switch_named(&self, name: &str) -> Option<SwitchId> {
        self.switch_ids().find(|&id| self.switch(id).name == name)
    }

    pub fn edge_named(&self, name: &str) -> Option<EdgeId> {
        self.edge_by_name.get(name).copied()
    }

    pub fn track_named(&self, name: &str) -> Option<TrackId> {
        self.track_by_name.get(name).copied()
    }

    pub fn place_named(&self, name: &str) -> Option<&Place> {
        self.place_by_name.get(name).map(|&i| &self.places[i])
    }

    pub fn total_length_mm(&self) -> f64 {
        self.edges.iter().map(Edge::length_mm).sum()
    }

    pub fn summary(&self) -> PlanSummary {
        let three_way = self
            .switches
            .iter()
            .filter(|s| s.kind == SwitchKind::ThreeWay)
            .count();
        PlanSummary {
            name: self.name.clone(),
            nodes: self.nodes.len(),
            edges: self.edges.len(),
            switches: self.switches.len() - three_way,
            three_way_switches: three_way,
            buffer_stops: self.nodes.iter().filter(|n| n.has_buffer_stop).count(),
            track_length_mm: self.total_length_mm(),
            tracks: self.tracks.len(),
            places: self.places.len(),
        }
    }

    /// Pose at a track position; the heading is that of increasing s.
    pub fn pose_at(&self, pos: TrackPos) -> Pose2 {
        self.edge(pos.edge).geometry.pose_at(pos.s_mm)
    }

    /// Signed curvature at a track position, per mm (positive turns left facing increasing s).
    pub fn curvature_at(&self, pos: TrackPos) -> f64 {
        self.edge(pos.edge).geometry.curvature_at(pos.s_mm)
    }

    /// The node a directed edge runs into, and the side of it the edge arrives on.
    pub fn exit_of(&self, d: DirectedEdge) -> (NodeId, EdgeEnd, Side) {
        let edge = self.edge(d.edge);
        match d.direction {
            Direction::Increasing => (
                edge.to,
                EdgeEnd {
                    edge: d.edge,
                    end: EdgeEndKind::End,
                },
                edge.to_side,
            ),
            Direction::Decreasing => (
                edge.from,
                EdgeEnd {
                    edge: d.edge,
                    end: EdgeEndKind::Start,
                },
                edge.from_side,
            ),
        }
    }

    /// Where a train can go on after running to the end of `d`, sorted.
    pub fn continuations(&self, d: DirectedEdge) -> Vec<Continuation> {
        let (node_id, arriving, side) = self.exit_of(d);
        let node = self.node(node_id);
        let onward = node.ends(side.opposite());
        let leave = |end: EdgeEnd| DirectedEdge {
            edge: end.edge,
            direction: match end.end {
                EdgeEndKind::Start => Direction::Increasing,
                EdgeEndKind::End => Direction::Decreasing,
            },
        };
        match node.switch {
            None => onward
                .iter()
                .map(|&end| Continuation {
                    next: leave(end),
                    switch: None,
                })
                .collect(),
            Some(switch_id) => {
                let switch = self.switch(switch_id);
                if arriving == switch.stem {
                    switch
                        .legs
                        .iter()
                        .map(|&(position, end)| Continuation {
                            next: leave(end),
                            switch: Some((switch_id, position)),
                        })
                        .collect()
                } else {
                    // Trailing from a leg: only to the stem, with the switch set to this leg.
                    switch
                        .position_of(arriving)
                        .map(|position| Continuation {
                            next: leave(switch.stem),
                            switch: Some((switch_id, position)),
                        })
                        .into_iter()
                        .collect()
                }
            }
        }
    }
}
