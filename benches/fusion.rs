//! Fusion updates: a locomotive driving along the test field's longest edge at 200 mm/s, a second
//! of camera fixes (the 2-D update through the track curve) and wheel speeds at 100 Hz each pushed
//! into a filter that has run for a second (its re-ordering window full), timed per update; and the
//! 100 Hz output (the state predicted to the output time).

use std::hint::black_box;
use std::sync::Arc;

use criterion::{Criterion, criterion_group, criterion_main};

use yardmaster::fusion::{Fusion, FusionConfig};
use yardmaster::geom::YardPoint;
use yardmaster::measure::{Cov2, LocoId, Measurement, MeasurementKind, SensorId, SensorSystem};
use yardmaster::orders::Interlocking;
use yardmaster::plan::{Direction, TrackGraph, TrackPos, builtin_layout};
use yardmaster::time::{Duration, Timestamp};

const SPEED_MM_PER_S: f64 = 200.0;

fn fix(graph: &TrackGraph, pos: TrackPos, t: Timestamp) -> Measurement {
    let at = graph.pose_at(pos).at;
    Measurement {
        loco: LocoId(1),
        sensor: SensorId {
            system: SensorSystem::Camera,
            instance: 0,
        },
        t_capture: t,
        t_arrival: t,
        kind: MeasurementKind::Fix2d {
            xy: YardPoint::new(at.x_mm + 0.7, at.y_mm - 0.4),
            cov: Cov2::isotropic(1.5),
        },
    }
}

fn speed(t: Timestamp) -> Measurement {
    Measurement {
        loco: LocoId(1),
        sensor: SensorId {
            system: SensorSystem::Odometry,
            instance: 1,
        },
        t_capture: t,
        t_arrival: t,
        kind: MeasurementKind::Odometry {
            speed_mm_per_s: SPEED_MM_PER_S,
            ds_mm: 2.0,
        },
    }
}

fn fusion_update(c: &mut Criterion) {
    let graph = match builtin_layout("test-field") {
        Some(Ok(graph)) => Arc::new(graph),
        _ => panic!("the built-in test field does not load"),
    };
    let interlocking = Interlocking::new(&graph);
    let edge = graph
        .edge_ids()
        .max_by(|a, b| {
            graph
                .edge(*a)
                .length_mm()
                .total_cmp(&graph.edge(*b).length_mm())
        })
        .unwrap_or_else(|| panic!("the test field has edges"));
    let start = TrackPos { edge, s_mm: 100.0 };
    let mut fusion = Fusion::new(Arc::clone(&graph), FusionConfig::default());
    fusion.place(LocoId(1), Timestamp::ZERO, start, Direction::Increasing);
    let step = Duration::from_ms(10);
    let mut t = Timestamp::ZERO;
    for _ in 0..100 {
        t = t + step;
        let s_mm = 100.0 + SPEED_MM_PER_S * t.as_secs_f64();
        let m = fix(&graph, TrackPos { edge, s_mm }, t);
        let _ = fusion.push(&m, t, &interlocking);
        let _ = fusion.push(&speed(t), t, &interlocking);
    }
    // The next second: a camera fix and a wheel speed every 10 ms, pushed in order into the filter
    // (warm, as in a run), timed per update.
    let next_second: Vec<Measurement> = (1..=100)
        .flat_map(|k| {
            let t_k = t + step * k;
            let s_mm = 100.0 + SPEED_MM_PER_S * t_k.as_secs_f64();
            [fix(&graph, TrackPos { edge, s_mm }, t_k), speed(t_k)]
        })
        .collect();
    let t_output = t + step * 101;
    let mut group = c.benchmark_group("fusion");
    group.throughput(criterion::Throughput::Elements(next_second.len() as u64));
    group.bench_function("update", |b| {
        b.iter_batched_ref(
            || fusion.clone(),
            |f| {
                for m in &next_second {
                    let _ = black_box(f.push(black_box(m), m.t_arrival, &interlocking));
                }
            },
            criterion::BatchSize::LargeInput,
        )
    });
    group.throughput(criterion::Throughput::Elements(1));
    group.bench_function("output", |b| {
        b.iter(|| black_box(fusion.state(LocoId(1), black_box(t_output), &interlocking)))
    });
    group.finish();
}

criterion_group!(benches, fusion_update);
criterion_main!(benches);
