//! Track plan file → validated [`TrackGraph`] (parse, don't validate: nothing downstream re-checks).

use std::collections::BTreeMap;
use std::ops::Range;

use toml::Spanned;

use super::error::{PlanError, PlanProblem};
use super::file::{LayoutFile, OutlineDef, SegmentDef};
use super::geometry::{EdgeGeometry, Segment};
use super::graph::{
    DirectedEdge, Direction, Edge, EdgeEnd, EdgeEndKind, EdgeId, LegPosition, Node, NodeId, Place,
    Side, Switch, SwitchId, SwitchKind, Track, TrackGraph, TrackId,
};
use super::index::ProjectionIndex;
use crate::geom::{Outline, Pose2, YardPoint, axis_angle_between};
use crate::source::{BadValue, Duplicate, SourceText};

/// Largest distance between an edge's computed end and its `to` node.
pub const JOINT_GAP_LIMIT_MM: f64 = 0.1;
/// Largest angle between an edge's end and its `to` node's axis.
pub const JOINT_KINK_LIMIT_RAD: f64 = 0.01;

/// Parses and validates the track plan in `text`; `file` names it in errors.
pub fn parse_layout(file: &str, text: &str) -> Result<TrackGraph, PlanError> {
    let source = SourceText::new(file, text);
    let raw: LayoutFile = source.parse_toml(|message| PlanProblem::Syntax { message })?;
    Builder { source }.build(raw)
}

struct Builder<'a> {
    source: SourceText<'a>,
}

type Ids<T> = BTreeMap<String, (T, usize)>;

impl Builder<'_> {
    fn error(&self, span: &Range<usize>, element: String, problem: PlanProblem) -> PlanError {
        self.source.error(span, element, problem)
    }

    fn line(&self, span: &Range<usize>) -> usize {
        self.source.line_of(span.start)
    }

    /// Registers `id`, refusing a second element of the same kind with it.
    fn register<T: Copy>(
        &self,
        ids: &mut Ids<T>,
        kind: &'static str,
        id: &str,
        value: T,
        span: &Range<usize>,
    ) -> Result<(), PlanError> {
        if let Some((_, first_line)) = ids.get(id) {
            return Err(self.error(
                span,
                format!("{kind} \"{id}\""),
                PlanProblem::Duplicate(Duplicate {
                    kind,
                    id: id.to_owned(),
                    first_line: *first_line,
                }),
            ));
        }
        ids.insert(id.to_owned(), (value, self.line(span)));
        Ok(())
    }

    fn lookup<T: Copy>(
        &self,
        ids: &Ids<T>,
        kind: &'static str,
        id: &str,
        span: &Range<usize>,
        element: &str,
    ) -> Result<T, PlanError> {
        ids.get(id).map(|(v, _)| *v).ok_or_else(|| {
            self.error(
                span,
                element.to_owned(),
                PlanProblem::UnknownReference {
                    kind,
                    id: id.to_owned(),
                },
            )
        })
    }

    fn outline(&self, def: &OutlineDef, element: &str) -> Result<Outline, PlanError> {
        let points = def.outline.get_ref();
        let span = def.outline.span();
        if points.len() < 3 {
            return Err(self.error(
                &span,
                element.to_owned(),
                PlanProblem::Outline {
                    points: points.len(),
                },
            ));
        }
        for p in points {
            for &value in p {
                BadValue::finite("outline", value)
                    .map_err(|problem| self.error(&span, element.to_owned(), problem.into()))?;
            }
        }
        Ok(Outline {
            vertices: points.iter().map(|p| YardPoint::new(p[0], p[1])).collect(),
        })
    }

    fn build(&self, raw: LayoutFile) -> Result<TrackGraph, PlanError> {
        let plate = self.outline(&raw.plate, "plate")?;
        let room = self.outline(&raw.room, "room")?;

        let mut node_ids: Ids<NodeId> = BTreeMap::new();
        let mut nodes = Vec::with_capacity(raw.node.len());
        for def in &raw.node {
            let span = def.span();
            let n = def.get_ref();
            let element = format!("node \"{}\"", n.id);
            for (field, value) in [
                ("x_mm", n.x_mm),
                ("y_mm", n.y_mm),
                ("heading_deg", n.heading_deg),
            ] {
                BadValue::finite(field, value)
                    .map_err(|p| self.error(&span, element.clone(), p.into()))?;
            }
            self.register(
                &mut node_ids,
                "node",
                &n.id,
                NodeId(nodes.len() as u32),
                &span,
            )?;
            nodes.push(Node {
                name: n.id.clone(),
                pose: Pose2::new(YardPoint::new(n.x_mm, n.y_mm), n.heading_deg.to_radians()),
                plus: Vec::new(),
                minus: Vec::new(),
                switch: None,
                has_buffer_stop: false,
            });
        }

        let mut edge_ids: Ids<EdgeId> = BTreeMap::new();
        let mut edges = Vec::with_capacity(raw.edge.len());
        for def in &raw.edge {
            let span = def.span();
            let e = def.get_ref();
            let element = format!("edge \"{}\"", e.id);
            self.register(
                &mut edge_ids,
                "edge",
                &e.id,
                EdgeId(edges.len() as u32),
                &span,
            )?;
            let from = self.lookup(&node_ids, "node", &e.from, &span, &element)?;
            let to = self.lookup(&node_ids, "node", &e.to, &span, &element)?;
            if e.segments.is_empty() {
                return Err(self.error(&span, element, PlanProblem::NoSegments));
            }
            let segments = e
                .segments
                .iter()
                .map(segment)
                .collect::<Result<Vec<_>, _>>()
                .map_err(|p| self.error(&span, element.clone(), p))?;
            let from_pose = nodes[from.index()].pose;
            let (start_heading, from_side) = if e.from_reversed {
                (from_pose.heading_rad + std::f64::consts::PI, Side::Minus)
            } else {
                (from_pose.heading_rad, Side::Plus)
            };
            let geometry = EdgeGeometry::new(Pose2::new(from_pose.at, start_heading), &segments);
            let to_node = &nodes[to.index()];
            let end = geometry.end_pose();
            let gap_mm = end.at.distance_to(to_node.pose.at);
            if gap_mm > JOINT_GAP_LIMIT_MM {
                return Err(self.error(
                    &span,
                    element,
                    PlanProblem::Gap {
                        node: e.to.clone(),
                        gap_mm,
                        limit_mm: JOINT_GAP_LIMIT_MM,
                    },
                ));
            }
            let angle_rad = axis_angle_between(end.heading_rad, to_node.pose.heading_rad);
            if angle_rad > JOINT_KINK_LIMIT_RAD {
                return Err(self.error(
                    &span,
                    element,
                    PlanProblem::Kink {
                        node: e.to.clone(),
                        angle_rad,
                        limit_rad: JOINT_KINK_LIMIT_RAD,
                    },
                ));
            }
            // The end leaves the `to` node pointing back along the edge.
            let away = -end.tangent();
            let to_side = if away.dot(to_node.pose.tangent()) > 0.0 {
                Side::Plus
            } else {
                Side::Minus
            };
            let id = EdgeId(edges.len() as u32);
            attach(
                &mut nodes[from.index()],
                from_side,
                EdgeEnd {
                    edge: id,
                    end: EdgeEndKind::Start,
                },
            );
            attach(
                &mut nodes[to.index()],
                to_side,
                EdgeEnd {
                    edge: id,
                    end: EdgeEndKind::End,
                },
            );
            edges.push(Edge {
                name: e.id.clone(),
                from,
                from_side,
                to,
                to_side,
                geometry,
            });
        }

        let switches = self.switches(&raw.switch, &node_ids, &edge_ids, &mut nodes)?;
        self.buffer_stops(&raw.buffer_stop, &node_ids, &mut nodes)?;
        self.check_nodes(&raw.node, &nodes)?;

        let index = ProjectionIndex::build(
            edges
                .iter()
                .enumerate()
                .map(|(i, e)| (EdgeId(i as u32), &e.geometry)),
        );
        let mut graph = TrackGraph {
            name: raw.layout.name.clone(),
            description: raw.layout.description.clone(),
            plate,
            room,
            nodes,
            edges,
            switches,
            tracks: Vec::new(),
            places: Vec::new(),
            edge_by_name: edge_ids.iter().map(|(k, (v, _))| (k.clone(), *v)).collect(),
            track_by_name: BTreeMap::new(),
            place_by_name: BTreeMap::new(),
            index,
        };
        self.tracks(&raw, &edge_ids, &mut graph)?;
        self.places(&raw, &mut graph)?;
        Ok(graph)
    }

    fn switches(
        &self,
        defs: &[Spanned<super::file::SwitchDef>],
        node_ids: &Ids<NodeId>,
        edge_ids: &Ids<EdgeId>,
        nodes: &mut [Node],
    ) -> Result<Vec<Switch>, PlanError> {
        let mut switch_ids: Ids<SwitchId> = BTreeMap::new();
        let mut switch_at_node: Ids<SwitchId> = BTreeMap::new();
        let mut switches = Vec::with_capacity(defs.len());
        for def in defs {
            let span = def.span();
            let w = def.get_ref();
            let element = format!("switch \"{}\"", w.id);
            let id = SwitchId(switches.len() as u32);
            self.register(&mut switch_ids, "switch", &w.id, id, &span)?;
            let node_id = self.lookup(node_ids, "node", &w.node, &span, &element)?;
            self.register(&mut switch_at_node, "switch at node", &w.node, id, &span)?;
            let named_legs: Vec<(LegPosition, &String)> = [
                (LegPosition::Left, &w.legs.left),
                (LegPosition::Straight, &w.legs.straight),
                (LegPosition::Right, &w.legs.right),
            ]
            .into_iter()
            .filter_map(|(p, e)| e.as_ref().map(|e| (p, e)))
            .collect();
            let kind = match named_legs.len() {
                2 => SwitchKind::TwoWay,
                3 => SwitchKind::ThreeWay,
                count => return Err(self.error(&span, element, PlanProblem::LegCount { count })),
            };
            let node = &nodes[node_id.index()];
            let mut legs = Vec::with_capacity(named_legs.len());
            let mut legs_side: Option<(Side, LegPosition)> = None;
            for (position, edge_name) in named_legs {
                let edge = self.lookup(edge_ids, "edge", edge_name, &span, &element)?;
                let found = [Side::Plus, Side::Minus].into_iter().find_map(|side| {
                    node.ends(side)
                        .iter()
                        .find(|end| end.edge == edge)
                        .map(|&end| (side, end))
                });
                let Some((side, end)) = found else {
                    return Err(self.error(
                        &span,
                        element,
                        PlanProblem::LegNotAtNode {
                            position: position.name(),
                            edge: edge_name.clone(),
                            node: w.node.clone(),
                        },
                    ));
                };
                match legs_side {
                    Some((first_side, first)) if first_side != side => {
                        return Err(self.error(
                            &span,
                            element,
                            PlanProblem::LegsOnBothSides {
                                first: first.name(),
                                second: position.name(),
                            },
                        ));
                    }
                    _ => legs_side = Some((side, position)),
                }
                legs.push((position, end));
            }
            let Some((side, _)) = legs_side else {
                return Err(self.error(&span, element, PlanProblem::LegCount { count: 0 }));
            };
            let stem_ends = node.ends(side.opposite());
            if stem_ends.len() != 1 || node.ends(side).len() != legs.len() {
                return Err(self.error(
                    &span,
                    element,
                    PlanProblem::SwitchEnds {
                        legs: legs.len(),
                        legs_side: node.ends(side).len(),
                        stem_side: stem_ends.len(),
                    },
                ));
            }
            let stem = stem_ends[0];
            nodes[node_id.index()].switch = Some(id);
            switches.push(Switch {
                name: w.id.clone(),
                node: node_id,
                kind,
                stem,
                legs,
            });
        }
        Ok(switches)
    }

    fn buffer_stops(
        &self,
        defs: &[Spanned<super::file::BufferStopDef>],
        node_ids: &Ids<NodeId>,
        nodes: &mut [Node],
    ) -> Result<(), PlanError> {
        let mut seen: Ids<()> = BTreeMap::new();
        for def in defs {
            let span = def.span();
            let b = def.get_ref();
            let element = format!("buffer stop at node \"{}\"", b.node);
            let node_id = self.lookup(node_ids, "node", &b.node, &span, &element)?;
            self.register(&mut seen, "buffer stop", &b.node, (), &span)?;
            let node = &mut nodes[node_id.index()];
            if node.switch.is_some() {
                return Err(self.error(&span, element, PlanProblem::SwitchWithBufferStop));
            }
            let ends = node.plus.len() + node.minus.len();
            if ends != 1 {
                return Err(self.error(&span, element, PlanProblem::BufferStopNotAtEnd { ends }));
            }
            node.has_buffer_stop = true;
        }
        Ok(())
    }

    fn check_nodes(
        &self,
        defs: &[Spanned<super::file::NodeDef>],
        nodes: &[Node],
    ) -> Result<(), PlanError> {
        for (def, node) in defs.iter().zip(nodes) {
            let span = def.span();
            let element = format!("node \"{}\"", node.name);
            let ends = node.plus.len() + node.minus.len();
            if ends == 0 {
                return Err(self.error(&span, element, PlanProblem::IsolatedNode));
            }
            if node.switch.is_none() {
                for side in [Side::Plus, Side::Minus] {
                    let count = node.ends(side).len();
                    if count > 1 {
                        return Err(self.error(
                            &span,
                            element,
                            PlanProblem::NotASwitch {
                                side: side.symbol(),
                                count,
                            },
                        ));
                    }
                }
            }
            if ends == 1 && !node.has_buffer_stop {
                return Err(self.error(&span, element, PlanProblem::LooseEnd));
            }
        }
        Ok(())
    }

    fn tracks(
        &self,
        raw: &LayoutFile,
        edge_ids: &Ids<EdgeId>,
        graph: &mut TrackGraph,
    ) -> Result<(), PlanError> {
        let mut track_ids: Ids<TrackId> = BTreeMap::new();
        for def in &raw.track {
            let span = def.span();
            let t = def.get_ref();
            let element = format!("track \"{}\"", t.name);
            let id = TrackId(graph.tracks.len() as u32);
            self.register(&mut track_ids, "track", &t.name, id, &span)?;
            let edges = t
                .edges
                .iter()
                .map(|name| self.lookup(edge_ids, "edge", name, &span, &element))
                .collect::<Result<Vec<_>, _>>()?;
            let Some(&first) = edges.first() else {
                return Err(self.error(&span, element, PlanProblem::EmptyTrack));
            };
            let follows = |d: DirectedEdge, next: EdgeId| {
                graph
                    .continuations(d)
                    .into_iter()
                    .find(|c| c.next.edge == next)
                    .map(|c| c.next)
            };
            let first_direction = match edges.get(1) {
                Some(&second)
                    if follows(
                        DirectedEdge {
                            edge: first,
                            direction: Direction::Decreasing,
                        },
                        second,
                    )
                    .is_some()
                        && follows(
                            DirectedEdge {
                                edge: first,
                                direction: Direction::Increasing,
                            },
                            second,
                        )
                        .is_none() =>
                {
                    Direction::Decreasing
                }
                _ => Direction::Increasing,
            };
            let mut path = vec![DirectedEdge {
                edge: first,
                direction: first_direction,
            }];
            for (i, &next) in edges.iter().enumerate().skip(1) {
                let current = path[path.len() - 1];
                let Some(step) = follows(current, next) else {
                    return Err(self.error(
                        &span,
                        element,
                        PlanProblem::TrackBreak {
                            from: t.edges[i - 1].clone(),
                            to: t.edges[i].clone(),
                        },
                    ));
                };
                path.push(step);
            }
            let length_mm = path.iter().map(|d| graph.edge(d.edge).length_mm()).sum();
            graph.tracks.push(Track {
                name: t.name.clone(),
                path,
                length_mm,
            });
        }
        graph.track_by_name = track_ids.into_iter().map(|(k, (v, _))| (k, v)).collect();
        Ok(())
    }

    fn places(&self, raw: &LayoutFile, graph: &mut TrackGraph) -> Result<(), PlanError> {
        let mut place_ids: Ids<usize> = BTreeMap::new();
        let track_ids: Ids<TrackId> = graph
            .track_by_name
            .iter()
            .map(|(k, v)| (k.clone(), (*v, 0)))
            .collect();
        for def in &raw.place {
            let span = def.span();
            let p = def.get_ref();
            let element = format!("place \"{}\"", p.name);
            if graph.track_named(&p.name).is_some() {
                return Err(self.error(
                    &span,
                    element,
                    PlanProblem::Duplicate(Duplicate {
                        kind: "name (a track has it)",
                        id: p.name.clone(),
                        first_line: raw
                            .track
                            .iter()
                            .find(|t| t.get_ref().name == p.name)
                            .map_or(0, |t| self.line(&t.span())),
                    }),
                ));
            }
            self.register(&mut place_ids, "place", &p.name, graph.places.len(), &span)?;
            let track = self.lookup(&track_ids, "track", &p.track, &span, &element)?;
            let length_mm = graph.track(track).length_mm;
            if !(p.s_mm.is_finite() && (0.0..=length_mm).contains(&p.s_mm)) {
                return Err(self.error(
                    &span,
                    element,
                    PlanProblem::PlaceOutsideTrack {
                        track: p.track.clone(),
                        s_mm: p.s_mm,
                        length_mm,
                    },
                ));
            }
            graph.places.push(Place {
                name: p.name.clone(),
                track,
                s_mm: p.s_mm,
            });
        }
        graph.place_by_name = place_ids.into_iter().map(|(k, (v, _))| (k, v)).collect();
        Ok(())
    }
}

fn attach(node: &mut Node, side: Side, end: EdgeEnd) {
    let ends = match side {
        Side::Plus => &mut node.plus,
        Side::Minus => &mut node.minus,
    };
    ends.push(end);
    ends.sort();
}

/// 1 / radius, with ±∞ meaning straight.
fn curvature(radius_mm: f64, field: &'static str) -> Result<f64, PlanProblem> {
    if radius_mm.is_infinite() {
        return Ok(0.0);
    }
    if radius_mm.is_nan() || radius_mm == 0.0 {
        return Err(BadValue {
            field,
            value: radius_mm,
            expected: "must be a non-zero radius, or inf for straight".into(),
        }
        .into());
    }
    Ok(1.0 / radius_mm)
}

fn segment(def: &SegmentDef) -> Result<Segment, PlanProblem> {
    Ok(match *def {
        SegmentDef::Straight { length_mm } => Segment::Straight {
            length_mm: BadValue::positive("length_mm", length_mm)?,
        },
        SegmentDef::Arc {
            radius_mm,
            angle_deg,
        } => {
            let angle_deg = BadValue::finite("angle_deg", angle_deg)?;
            if angle_deg == 0.0 || angle_deg.abs() > 360.0 {
                return Err(BadValue {
                    field: "angle_deg",
                    value: angle_deg,
                    expected: "must be non-zero and at most 360 in size".into(),
                }
                .into());
            }
            Segment::Arc {
                radius_mm: BadValue::positive("radius_mm", radius_mm)?,
                angle_rad: angle_deg.to_radians(),
            }
        }
        SegmentDef::Clothoid {
            length_mm,
            start_radius_mm,
            end_radius_mm,
        } => Segment::Clothoid {
            length_mm: BadValue::positive("length_mm", length_mm)?,
            start_curvature_per_mm: curvature(start_radius_mm, "start_radius_mm")?,
            end_curvature_per_mm: curvature(end_radius_mm, "end_radius_mm")?,
        },
    })
}
