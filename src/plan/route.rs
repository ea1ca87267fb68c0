//! Routes: directed paths between two track positions through switches, without reversing.
//!
//! The search is Dijkstra's over directed edges; a train passes a switch from its stem to a leg or
//! from a leg to its stem, never from leg to leg, so no route reverses through a frog. A shunting move
//! that must reverse is a sequence of routes.

use std::cmp::Ordering;
use std::collections::{BTreeMap, BinaryHeap};

use serde::Serialize;

use super::graph::{DirectedEdge, Direction, LegPosition, SwitchId, TrackGraph, TrackPos};
use super::index::Projection;
use crate::geom::YardPoint;

/// A directed path from `start` to `end`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Route {
    pub start: TrackPos,
    pub end: TrackPos,
    /// The edges in driving order, the first and last possibly in part.
    pub steps: Vec<DirectedEdge>,
    pub length_mm: f64,
    /// The switches passed and the positions they must be in, in driving order.
    pub switches: Vec<(SwitchId, LegPosition)>,
}

/// A position along a route.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct RoutePos {
    pub pos: TrackPos,
    pub direction: Direction,
    /// Index into [`Route::steps`].
    pub step: usize,
}

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum RouteError {
    #[error("no route from {from} to {to} without reversing")]
    NoRoute { from: String, to: String },
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct Queued {
    cost_mm: f64,
    state: DirectedEdge,
}

impl Eq for Queued {}

impl Ord for Queued {
    /// Reversed so `BinaryHeap` pops the cheapest; ties broken by the state so the search is
    /// deterministic.
    fn cmp(&self, other: &Self) -> Ordering {
        other
            .cost_mm
            .total_cmp(&self.cost_mm)
            .then_with(|| other.state.cmp(&self.state))
    }
}

impl PartialOrd for Queued {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl Route {
    /// Length of `step` that the route uses, mm.
    fn step_span(&self, graph: &TrackGraph, step: usize) -> (f64, f64) {
        let d = self.steps[step];
        let length = graph.edge(d.edge).length_mm();
        let (entry, exit) = match d.direction {
            Direction::Increasing => (0.0, length),
            Direction::Decreasing => (length, 0.0),
        };
        let entry = if step == 0 { self.start.s_mm } else { entry };
        let exit = if step + 1 == self.steps.len() {
            self.end.s_mm
        } else {
            exit
        };
        (entry, exit)
    }

    /// The position `distance_mm` along the route from its start (clamped to the route).
    pub fn pos_at(&self, graph: &TrackGraph, distance_mm: f64) -> RoutePos {
        if distance_mm >= self.length_mm
            && let Some(&last) = self.steps.last()
        {
            return RoutePos {
                pos: self.end,
                direction: last.direction,
                step: self.steps.len() - 1,
            };
        }
        let mut remaining = distance_mm.max(0.0);
        for (i, d) in self.steps.iter().enumerate() {
            let (entry, exit) = self.step_span(graph, i);
            let span = (exit - entry).abs();
            if remaining <= span || i + 1 == self.steps.len() {
                let s_mm = entry + d.direction.sign() * remaining.min(span);
                return RoutePos {
                    pos: TrackPos { edge: d.edge, s_mm },
                    direction: d.direction,
                    step: i,
                };
            }
            remaining -= span;
        }
        RoutePos {
            pos: self.end,
            direction: Direction::Increasing,
            step: 0,
        }
    }

    /// The nearest point of the route to `q`, and its distance along the route.
    pub fn project(&self, graph: &TrackGraph, q: YardPoint) -> (f64, Projection) {
        let mut travelled = 0.0;
        let mut best: Option<(f64, Projection)> = None;
        for (i, d) in self.steps.iter().enumerate() {
            let (entry, exit) = self.step_span(graph, i);
            let foot =
                graph
                    .edge(d.edge)
                    .geometry
                    .project_within(q, entry.min(exit), entry.max(exit));
            let along = travelled + (foot.s_mm - entry).abs();
            if best
                .as_ref()
                .is_none_or(|(_, b)| foot.distance_mm < b.distance_mm)
            {
                best = Some((along, Projection::on_edge(d.edge, foot)));
            }
            travelled += (exit - entry).abs();
        }
        best.unwrap_or_else(|| {
            let pose = graph.pose_at(self.start);
            (
                0.0,
                Projection {
                    pos: self.start,
                    foot: pose.at,
                    lateral_mm: 0.0,
                    distance_mm: q.distance_to(pose.at),
                },
            )
        })
    }
}

impl TrackGraph {
    /// The shortest route from `from` to `to` that does not reverse, leaving `from` either way.
    pub fn route(&self, from: TrackPos, to: TrackPos) -> Option<Route> {
        self.route_leaving(from, to, None)
    }

    /// The shortest route from `from` to `to`, leaving `from` in `direction` if given.
    pub fn route_leaving(
        &self,
        from: TrackPos,
        to: TrackPos,
        direction: Option<Direction>,
    ) -> Option<Route> {
        let directions = match direction {
            Some(d) => vec![d],
            None => vec![Direction::Increasing, Direction::Decreasing],
        };
        let mut best: Option<(f64, Vec<DirectedEdge>)> = None;
        // Both on one edge, in the direction of travel.
        if from.edge == to.edge {
            for &d in &directions {
                let along = (to.s_mm - from.s_mm) * d.sign();
                if along >= 0.0 && best.as_ref().is_none_or(|(c, _)| along < *c) {
                    best = Some((
                        along,
                        vec![DirectedEdge {
                            edge: from.edge,
                            direction: d,
                        }],
                    ));
                }
            }
        }
        if best.is_none() {
            best = self.search(from, to, &directions);
        }
        let (length_mm, steps) = best?;
        let switches = steps
            .windows(2)
            .filter_map(|pair| {
                self.continuations(pair[0])
                    .into_iter()
                    .find(|c| c.next == pair[1])
                    .and_then(|c| c.switch)
            })
            .collect();
        Some(Route {
            start: from,
            end: to,
            steps,
            length_mm,
            switches,
        })
    }

    fn search(
        &self,
        from: TrackPos,
        to: TrackPos,
        directions: &[Direction],
    ) -> Option<(f64, Vec<DirectedEdge>)> {
        let length = |d: DirectedEdge| self.edge(d.edge).length_mm();
        // Costs are the distance driven up to the far end of the state's edge.
        let mut cost_to: BTreeMap<DirectedEdge, f64> = BTreeMap::new();
        let mut previous: BTreeMap<DirectedEdge, DirectedEdge> = BTreeMap::new();
        let mut heap = BinaryHeap::new();
        for &direction in directions {
            let state = DirectedEdge {
                edge: from.edge,
                direction,
            };
            let cost_mm = match direction {
                Direction::Increasing => length(state) - from.s_mm,
                Direction::Decreasing => from.s_mm,
            };
            cost_to.insert(state, cost_mm);
            heap.push(Queued { cost_mm, state });
        }
        // (total length, last full state, the target's directed edge)
        let mut best: Option<(f64, DirectedEdge, DirectedEdge)> = None;
        while let Some(Queued { cost_mm, state }) = heap.pop() {
            if cost_to.get(&state).is_some_and(|&c| cost_mm > c) {
                continue;
            }
            if best.is_some_and(|(c, _, _)| cost_mm >= c) {
                break;
            }
            for continuation in self.continuations(state) {
                let next = continuation.next;
                if next.edge == to.edge {
                    let into = match next.direction {
                        Direction::Increasing => to.s_mm,
                        Direction::Decreasing => length(next) - to.s_mm,
                    };
                    let total = cost_mm + into;
                    if best.is_none_or(|(c, _, _)| total < c) {
                        best = Some((total, state, next));
                    }
                }
                let next_cost = cost_mm + length(next);
                if cost_to.get(&next).is_none_or(|&c| next_cost < c) {
                    cost_to.insert(next, next_cost);
                    previous.insert(next, state);
                    heap.push(Queued {
                        cost_mm: next_cost,
                        state: next,
                    });
                }
            }
        }
        let (total, last, target) = best?;
        let mut steps = vec![target, last];
        let mut current = last;
        while let Some(&before) = previous.get(&current) {
            steps.push(before);
            current = before;
        }
        steps.reverse();
        Some((total, steps))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::builtin_layout;

    fn plan(name: &str) -> TrackGraph {
        builtin_layout(name).unwrap().unwrap()
    }

    #[test]
    fn through_a_switch_from_the_stem_to_a_leg() {
        let graph = plan("tiny-switch");
        let from = graph.locate("stem-stop").unwrap().pos;
        let to = graph.locate("branch-stop").unwrap().pos;
        let route = graph.route(from, to).unwrap();
        assert_eq!(route.switches.len(), 1);
        assert_eq!(route.switches[0].1, LegPosition::Left);
        // And back, trailing through the switch set to the same leg.
        let back = graph.route(to, from).unwrap();
        assert_eq!(back.switches, route.switches);
        assert!((back.length_mm - route.length_mm).abs() < 1e-9);
    }

    #[test]
    fn never_from_leg_to_leg() {
        let graph = plan("tiny-switch");
        let straight = graph.locate("straight-stop").unwrap().pos;
        let branch = graph.locate("branch-stop").unwrap().pos;
        assert_eq!(graph.route(straight, branch), None);
    }

    #[test]
    fn on_one_edge_in_either_direction() {
        let graph = plan("tiny-straight");
        let a = graph.locate("main@200").unwrap().pos;
        let b = graph.locate("main@1500").unwrap().pos;
        let forward = graph.route(a, b).unwrap();
        assert_eq!(forward.steps.len(), 1);
        assert!((forward.length_mm - 1300.0).abs() < 1e-9);
        let backward = graph.route(b, a).unwrap();
        assert_eq!(
            backward.steps[0].direction,
            forward.steps[0].direction.reversed()
        );
        let halfway = forward.pos_at(&graph, 650.0);
        assert!(
            (graph
                .pose_at(halfway.pos)
                .at
                .distance_to(graph.pose_at(a).at)
                - 650.0)
                .abs()
                < 1e-9
        );
    }

    #[test]
    fn around_a_loop_to_a_point_behind() {
        let graph = plan("tiny-loop");
        let a = graph.locate("loop-south@500").unwrap();
        let b = graph.locate("loop-south@400").unwrap();
        // Leaving forward along the track, the point behind is a whole lap away less 100 mm.
        let route = graph
            .route_leaving(a.pos, b.pos, Some(a.track_direction))
            .unwrap();
        assert!(
            (route.length_mm - (graph.total_length_mm() - 100.0)).abs() < 1e-6,
            "{}",
            route.length_mm
        );
        assert_eq!(
            route.steps.first().map(|d| d.edge),
            route.steps.last().map(|d| d.edge)
        );
        // The shortest way is straight back.
        assert!((graph.route(a.pos, b.pos).unwrap().length_mm - 100.0).abs() < 1e-9);
    }

    #[test]
    fn projection_onto_a_route_measures_along_it() {
        let graph = plan("tiny-switch");
        let from = graph.locate("stem-stop").unwrap().pos;
        let to = graph.locate("branch-stop").unwrap().pos;
        let route = graph.route(from, to).unwrap();
        for along in [0.0, 123.4, route.length_mm / 2.0, route.length_mm] {
            let p = graph.pose_at(route.pos_at(&graph, along).pos).at;
            let (found, projection) = route.project(&graph, p);
            assert!((found - along).abs() < 1e-6, "{found} vs {along}");
            assert!(projection.distance_mm < 1e-6);
        }
    }
}
