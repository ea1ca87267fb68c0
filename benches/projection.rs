//! Projection of yard points onto the test field: the R-tree query against the scan of every edge
//! (its oracle), on points near the track as sensors report them (±60 mm off the centreline).

use criterion::{Criterion, criterion_group, criterion_main};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;

use yardmaster::geom::YardPoint;
use yardmaster::plan::{TrackGraph, TrackPos, builtin_layout};

/// Points per batch.
const QUERIES: usize = 1000;
/// Largest lateral offset of a query point.
const OFFSET_MM: f64 = 60.0;

fn queries(graph: &TrackGraph) -> Vec<YardPoint> {
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let edges: Vec<_> = graph.edge_ids().collect();
    (0..QUERIES)
        .map(|_| {
            let edge = edges[rng.random_range(0..edges.len())];
            let s_mm = rng.random_range(0.0..graph.edge(edge).length_mm());
            let pose = graph.pose_at(TrackPos { edge, s_mm });
            pose.at + pose.tangent().left_normal() * rng.random_range(-OFFSET_MM..OFFSET_MM)
        })
        .collect()
}

fn projection(c: &mut Criterion) {
    let graph = match builtin_layout("test-field") {
        Some(Ok(graph)) => graph,
        _ => panic!("the built-in test field does not load"),
    };
    let points = queries(&graph);
    let mut group = c.benchmark_group("projection/test-field");
    group.throughput(criterion::Throughput::Elements(QUERIES as u64));
    group.bench_function("rtree", |b| {
        b.iter(|| {
            for &q in &points {
                black_box(graph.project(black_box(q)));
            }
        })
    });
    group.bench_function("scan-every-edge", |b| {
        b.iter(|| {
            for &q in &points {
                black_box(graph.project_by_scan(black_box(q)));
            }
        })
    });
    group.finish();
}

criterion_group!(benches, projection);
criterion_main!(benches);
