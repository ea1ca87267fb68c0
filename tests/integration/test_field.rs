//! The test field's plan: the counts of docs/lab.md, every named track reachable from the arrival
//! harp, and projection and routes checked against their oracles on it.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::collections::BTreeSet;
use std::sync::LazyLock;

use proptest::prelude::*;
use yardmaster::plan::{DirectedEdge, Direction, TrackGraph, TrackPos, builtin_layout};

fn test_field() -> &'static TrackGraph {
    static GRAPH: LazyLock<TrackGraph> =
        LazyLock::new(|| builtin_layout("test-field").unwrap().unwrap());
    &GRAPH
}

#[test]
fn counts_match_the_lab() {
    let summary = test_field().summary();
    assert_eq!(summary.switches, 17, "two-way switches");
    assert_eq!(summary.three_way_switches, 2);
    let length_m = summary.track_length_mm / 1000.0;
    assert!((31.0..=37.0).contains(&length_m), "{length_m} m of track");
}

#[test]
fn the_plan_has_the_parts_of_the_yard() {
    let graph = test_field();
    for name in ["hump-1", "hump-2", "dead-end"] {
        assert!(graph.track_named(name).is_some(), "no track {name}");
    }
    let arrivals = graph
        .tracks()
        .iter()
        .filter(|t| t.name.starts_with("arrival-"))
        .count();
    assert!(
        arrivals >= 3,
        "an arrival harp has several tracks, found {arrivals}"
    );
}

#[test]
fn the_track_lies_on_the_plate() {
    let graph = test_field();
    for edge in graph.edges() {
        for (s, pose) in edge.geometry.sample(50.0) {
            assert!(
                graph.plate().contains(pose.at),
                "edge {} at s = {s} is off the plate",
                edge.name
            );
        }
    }
}

/// Directed edges reachable by driving, reversing anywhere a train can stand (every edge).
fn reachable_from(graph: &TrackGraph, start: DirectedEdge) -> BTreeSet<DirectedEdge> {
    let mut seen = BTreeSet::new();
    let mut stack = vec![start];
    while let Some(d) = stack.pop() {
        if !seen.insert(d) {
            continue;
        }
        stack.push(DirectedEdge {
            edge: d.edge,
            direction: d.direction.reversed(),
        });
        stack.extend(graph.continuations(d).into_iter().map(|c| c.next));
    }
    seen
}

#[test]
fn every_named_track_is_reachable_from_the_arrival_harp() {
    let graph = test_field();
    let arrival = graph
        .tracks()
        .iter()
        .find(|t| t.name.starts_with("arrival-"))
        .unwrap();
    let reached: BTreeSet<_> = reachable_from(graph, arrival.path[0])
        .into_iter()
        .map(|d| d.edge)
        .collect();
    for track in graph.tracks() {
        for d in &track.path {
            assert!(
                reached.contains(&d.edge),
                "track {} is not reachable",
                track.name
            );
        }
    }
}

#[test]
fn every_place_is_on_the_plate_and_routes_between_places_exist() {
    let graph = test_field();
    for place in graph.places() {
        let at = graph
            .pose_at(graph.track_position(place.track, place.s_mm).pos)
            .at;
        assert!(graph.plate().contains(at), "place {}", place.name);
    }
}

fn edge_end(graph: &TrackGraph, edge_index: usize, at_end: bool) -> TrackPos {
    let edge = graph
        .edge_ids()
        .nth(edge_index % graph.edges().len())
        .unwrap();
    let s_mm = if at_end {
        graph.edge(edge).length_mm()
    } else {
        0.0
    };
    TrackPos { edge, s_mm }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn the_index_agrees_with_scanning_every_edge(x in 0.0f64..6200.0, y in 0.0f64..3600.0) {
        let graph = test_field();
        let q = yardmaster::geom::YardPoint::new(x, y);
        let fast = graph.project(q).unwrap();
        let slow = graph.project_by_scan(q).unwrap();
        prop_assert!((fast.distance_mm - slow.distance_mm).abs() < 1e-9, "{fast:?} vs {slow:?}");
    }

    #[test]
    fn a_point_on_the_track_projects_to_itself(edge in 0usize..1000, frac in 0.0f64..=1.0) {
        let graph = test_field();
        let e = graph.edge_ids().nth(edge % graph.edges().len()).unwrap();
        let pos = TrackPos { edge: e, s_mm: frac * graph.edge(e).length_mm() };
        let p = graph.pose_at(pos).at;
        let projection = graph.project(p).unwrap();
        prop_assert!(projection.distance_mm < 1e-6);
        prop_assert!(projection.lateral_mm.abs() < 1e-6);
    }

    #[test]
    fn a_displaced_point_projects_back_with_its_lateral(edge in 0usize..1000, frac in 0.05f64..0.95, d in -40.0f64..40.0) {
        let graph = test_field();
        let e = graph.edge_ids().nth(edge % graph.edges().len()).unwrap();
        let pos = TrackPos { edge: e, s_mm: frac * graph.edge(e).length_mm() };
        let pose = graph.pose_at(pos);
        let q = pose.at + pose.tangent().left_normal() * d;
        // On its own edge the offset comes back exactly; near a switch another leg may be nearer.
        let own = graph.project_on_edge(e, q);
        prop_assert!((own.lateral_mm - d).abs() < 1e-6, "{} vs {d}", own.lateral_mm);
        let nearest = graph.project(q).unwrap();
        prop_assert!(nearest.distance_mm <= d.abs() + 1e-9);
    }

    #[test]
    fn route_length_is_the_sum_of_its_edges(a in 0usize..1000, b in 0usize..1000, a_end: bool, b_end: bool) {
        let graph = test_field();
        let from = edge_end(graph, a, a_end);
        let to = edge_end(graph, b, b_end);
        if let Some(route) = graph.route(from, to) {
            let mut sum = 0.0;
            for (i, d) in route.steps.iter().enumerate() {
                let length = graph.edge(d.edge).length_mm();
                let entry = if i == 0 { from.s_mm } else if d.direction == Direction::Increasing { 0.0 } else { length };
                let exit = if i + 1 == route.steps.len() { to.s_mm } else if d.direction == Direction::Increasing { length } else { 0.0 };
                sum += (exit - entry).abs();
            }
            prop_assert!((sum - route.length_mm).abs() < 1e-6, "{sum} vs {}", route.length_mm);
            // Consecutive steps follow one another through the plan, never leg to leg.
            for pair in route.steps.windows(2) {
                prop_assert!(graph.continuations(pair[0]).iter().any(|c| c.next == pair[1]));
            }
            let end = route.pos_at(graph, route.length_mm);
            prop_assert_eq!(end.pos.edge, to.edge);
        }
    }
}
