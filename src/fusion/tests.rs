#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::collections::BTreeMap;
use std::sync::Arc;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::measure::SensorId;
use crate::noise::standard_normal;
use crate::plan::{LegPosition, Route, SwitchId, builtin_layout};

/// Switch positions as a test sets them.
#[derive(Default)]
struct Switches(BTreeMap<SwitchId, LegPosition>);

impl SwitchState for Switches {
    fn position(&self, switch: SwitchId) -> Option<LegPosition> {
        self.0.get(&switch).copied()
    }
    fn is_locked(&self, _: SwitchId) -> bool {
        false
    }
}

fn tiny_switch() -> Arc<TrackGraph> {
    Arc::new(builtin_layout("tiny-switch").unwrap().unwrap())
}

fn at(graph: &TrackGraph, edge: &str, s_mm: f64) -> TrackPos {
    TrackPos {
        edge: graph.edge_named(edge).unwrap(),
        s_mm,
    }
}

/// A run from the stem onto `leg` ("straight" or "branch") at 200 mm/s after a 1 s ramp.
struct Drive {
    route: Route,
    duration_s: f64,
}

impl Drive {
    fn onto(graph: &TrackGraph, leg: &str) -> Self {
        let route = graph
            .route(at(graph, "stem", 100.0), at(graph, leg, 700.0))
            .unwrap();
        let duration_s = 1.0 + (route.length_mm - 100.0) / 200.0;
        Self { route, duration_s }
    }

    fn distance_mm(&self, t_s: f64) -> f64 {
        if t_s < 1.0 {
            100.0 * t_s * t_s
        } else {
            100.0 + 200.0 * (t_s - 1.0)
        }
    }

    fn speed_mm_per_s(&self, t_s: f64) -> f64 {
        if t_s < 1.0 { 200.0 * t_s } else { 200.0 }
    }

    fn truth(&self, graph: &TrackGraph, t_s: f64) -> (TrackPos, YardPoint) {
        let pos = self
            .route
            .pos_at(graph, self.distance_mm(t_s).min(self.route.length_mm))
            .pos;
        (pos, graph.pose_at(pos).at)
    }

    /// Camera fixes at 25 Hz (σ 2 mm), wheel speed at 20 Hz (σ 2 mm/s), Marvelmind at 100 Hz (each
    /// ~16 Hz fix's 12 mm error held over six samples), in capture order; arrival 30 ms later.
    fn measurements(&self, graph: &TrackGraph, seed: u64) -> Vec<Measurement> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut out = Vec::new();
        let steps = (self.duration_s * 100.0) as i64;
        let mut marvelmind_error = Vec2::new(0.0, 0.0);
        for k in 1..=steps {
            let t = Timestamp::from_ms(k * 10);
            let t_s = t.as_secs_f64();
            let (_, xy) = self.truth(graph, t_s);
            let mut push = |system, instance, kind| {
                out.push(Measurement {
                    loco: LocoId(1),
                    sensor: SensorId { system, instance },
                    t_capture: t,
                    t_arrival: t + Duration::from_ms(30),
                    kind,
                })
            };
            if k % 4 == 0 {
                let noisy = xy
                    + Vec2::new(
                        2.0 * standard_normal(&mut rng),
                        2.0 * standard_normal(&mut rng),
                    );
                push(
                    SensorSystem::Camera,
                    0,
                    MeasurementKind::Fix2d {
                        xy: noisy,
                        cov: Cov2::isotropic(2.0),
                    },
                );
            }
            if k % 5 == 0 {
                push(
                    SensorSystem::Odometry,
                    1,
                    MeasurementKind::Odometry {
                        speed_mm_per_s: self.speed_mm_per_s(t_s) + 2.0 * standard_normal(&mut rng),
                        ds_mm: 0.0,
                    },
                );
            }
            if k % 6 == 0 {
                marvelmind_error = Vec2::new(
                    12.0 * standard_normal(&mut rng),
                    12.0 * standard_normal(&mut rng),
                );
            }
            push(
                SensorSystem::Marvelmind,
                7,
                MeasurementKind::Fix2d {
                    xy: xy + marvelmind_error,
                    cov: Cov2::isotropic(12.0),
                },
            );
        }
        out
    }
}

fn started(graph: &Arc<TrackGraph>, config: FusionConfig) -> Fusion {
    let mut fusion = Fusion::new(Arc::clone(graph), config);
    fusion.place(
        LocoId(1),
        Timestamp::ZERO,
        at(graph, "stem", 100.0),
        Direction::Increasing,
    );
    fusion
}

/// Feeds `measurements` in arrival order, with `now` their arrival time; returns the fused state
/// every 10 ms with the truth at that time.
fn run(
    fusion: &mut Fusion,
    drive: &Drive,
    measurements: &[Measurement],
    switches: &dyn SwitchState,
) -> Vec<(FusedState, TrackPos, YardPoint)> {
    let graph = Arc::clone(fusion.graph());
    let mut by_arrival = measurements.to_vec();
    by_arrival.sort_by_key(|m| m.t_arrival);
    let mut next = 0;
    let mut out = Vec::new();
    let steps = (drive.duration_s * 100.0) as i64;
    for k in 1..=steps + 3 {
        let t = Timestamp::from_ms(k * 10);
        while let Some(m) = by_arrival.get(next).filter(|m| m.t_arrival <= t) {
            fusion.push(m, t, switches).unwrap();
            next += 1;
        }
        let state = fusion.state(LocoId(1), t, switches).unwrap();
        let (pos, xy) = drive.truth(&graph, t.as_secs_f64());
        out.push((state, pos, xy));
    }
    out
}

fn along_errors_mm(graph: &TrackGraph, out: &[(FusedState, TrackPos, YardPoint)]) -> Vec<f64> {
    out.iter()
        .map(|(state, pos, xy)| {
            let tangent = Vec2::from_angle(graph.pose_at(*pos).heading_rad);
            (state.xy - *xy).dot(tangent).abs()
        })
        .collect()
}

#[test]
fn a_run_onto_the_branch_is_tracked_to_a_few_millimetres_and_on_the_right_leg() {
    let graph = tiny_switch();
    let drive = Drive::onto(&graph, "branch");
    let switch = drive.route.switches[0];
    let switches = Switches([switch].into_iter().collect());
    let mut fusion = started(&graph, FusionConfig::default());
    let out = run(
        &mut fusion,
        &drive,
        &drive.measurements(&graph, 1),
        &switches,
    );
    let errors = along_errors_mm(&graph, &out);
    let max = errors.iter().copied().fold(0.0, f64::max);
    assert!(max < 6.0, "max along-track error {max} mm");
    let branch = graph.edge_named("branch").unwrap();
    for (state, pos, _) in &out {
        // At a node the two edges meet; either names the place.
        let length = graph.edge(pos.edge).length_mm();
        if pos.s_mm > 10.0 && pos.s_mm < length - 10.0 {
            assert_eq!(state.edge, pos.edge, "at {:?}", state.t);
        }
        if state.edge == branch {
            assert!(state.branch_probs[0].prob > 0.9, "{:?}", state.branch_probs);
        }
    }
    let last = &out.last().unwrap().0;
    assert!((last.s_mm - 700.0).abs() < 6.0, "{last:?}");
    assert!(last.speed_mm_per_s > 150.0);
    assert_eq!(last.facing, Direction::Increasing);
}

#[test]
fn without_the_switch_prior_the_fixes_find_the_leg() {
    let graph = tiny_switch();
    let config = FusionConfig {
        use_switch_prior: false,
        ..FusionConfig::default()
    };
    for leg in ["branch", "straight"] {
        let drive = Drive::onto(&graph, leg);
        let mut fusion = started(&graph, config);
        let out = run(
            &mut fusion,
            &drive,
            &drive.measurements(&graph, 2),
            &Switches::default(),
        );
        let leg_id = graph.edge_named(leg).unwrap();
        // Right after the switch the legs still overlap; 150 mm on they are told apart.
        let decided = out
            .iter()
            .filter(|(_, pos, _)| pos.edge == leg_id && pos.s_mm > 150.0);
        let mut count = 0;
        for (state, _, _) in decided {
            assert_eq!(state.edge, leg_id, "{leg}: {:?}", state.branch_probs);
            count += 1;
        }
        assert!(count > 100);
    }
}

#[test]
fn a_wrong_switch_prior_is_overturned_by_the_evidence() {
    let graph = tiny_switch();
    let drive = Drive::onto(&graph, "straight");
    let (switch, _) = drive.route.switches[0];
    // The interlocking claims the branch; the locomotive runs straight.
    let wrong = Switches([(switch, LegPosition::Left)].into_iter().collect());
    let mut fusion = started(&graph, FusionConfig::default());
    let out = run(&mut fusion, &drive, &drive.measurements(&graph, 3), &wrong);
    let straight = graph.edge_named("straight").unwrap();
    let last = &out.last().unwrap().0;
    assert_eq!(last.edge, straight, "{:?}", last.branch_probs);
}

#[test]
fn the_state_is_the_same_whatever_the_arrival_order_within_the_window() {
    let graph = tiny_switch();
    let drive = Drive::onto(&graph, "branch");
    let switches = Switches(drive.route.switches.iter().copied().collect());
    let in_order = drive.measurements(&graph, 4);
    // The same measurements arriving with latencies of 0–400 ms, so their order is shuffled.
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let shuffled: Vec<Measurement> = in_order
        .iter()
        .map(|m| Measurement {
            t_arrival: m.t_capture
                + Duration::from_ms((standard_normal(&mut rng).abs() * 150.0) as i64 % 400),
            ..*m
        })
        .collect();
    let end = Timestamp::from_secs_f64(drive.duration_s + 1.0);
    let mut a = started(&graph, FusionConfig::default());
    let mut b = started(&graph, FusionConfig::default());
    run(&mut a, &drive, &in_order, &switches);
    let mut late: Vec<_> = shuffled.clone();
    late.sort_by_key(|m| m.t_arrival);
    assert_ne!(
        late.iter().map(|m| m.t_capture).collect::<Vec<_>>(),
        in_order.iter().map(|m| m.t_capture).collect::<Vec<_>>(),
        "the test must shuffle"
    );
    for m in &late {
        b.push(m, m.t_arrival, &switches).unwrap();
    }
    let sa = a.state(LocoId(1), end, &switches).unwrap();
    let sb = b.state(LocoId(1), end, &switches).unwrap();
    assert_eq!(
        serde_json::to_string(&sa).unwrap(),
        serde_json::to_string(&sb).unwrap()
    );
    assert_eq!(a.counts(), b.counts());
}

/// A camera fix at `x` on the tiny switch's stem (y = 250), captured at `t_ms` and arriving
/// `latency_ms` later.
fn stem_fix(t_ms: i64, latency_ms: i64, x: f64) -> Measurement {
    Measurement {
        loco: LocoId(1),
        sensor: SensorId {
            system: SensorSystem::Camera,
            instance: 0,
        },
        t_capture: Timestamp::from_ms(t_ms),
        t_arrival: Timestamp::from_ms(t_ms + latency_ms),
        kind: MeasurementKind::Fix2d {
            xy: YardPoint::new(x, 250.0),
            cov: Cov2::isotropic(2.0),
        },
    }
}

#[test]
fn bad_measurements_are_refused_and_counted() {
    let graph = tiny_switch();
    let mut fusion = started(&graph, FusionConfig::default());
    let switches = Switches::default();
    let fix = |t_ms: i64, x: f64| stem_fix(t_ms, 10, x);
    let now = Timestamp::from_ms(2000);
    assert_eq!(fusion.push(&fix(1000, 300.0), now, &switches), Ok(()));
    assert_eq!(
        fusion.push(&fix(1100, f64::NAN), now, &switches),
        Err(Rejection::Invalid(MeasurementFault::NotFinite))
    );
    assert_eq!(
        fusion.push(&fix(5000, 300.0), now, &switches),
        Err(Rejection::AbsurdTime)
    );
    assert_eq!(
        fusion.push(&fix(400, 300.0), now, &switches),
        Err(Rejection::TooLate)
    );
    let mut stranger = fix(1200, 300.0);
    stranger.loco = LocoId(9);
    assert_eq!(
        fusion.push(&stranger, now, &switches),
        Err(Rejection::UnknownLoco)
    );
    let counts = fusion.counts();
    assert_eq!(
        counts.rejected,
        RejectionCounts {
            invalid: 1,
            absurd_time: 1,
            too_late: 1,
            unknown_loco: 1
        }
    );
    assert_eq!(counts.by_sensor["camera"].accepted, 1);
}

#[test]
fn an_outlier_is_gated_and_a_run_of_them_restarts_the_filter_where_they_are() {
    let graph = tiny_switch();
    let mut fusion = started(&graph, FusionConfig::default());
    let switches = Switches::default();
    let fix = |t_ms: i64, x: f64| stem_fix(t_ms, 0, x);
    // Standing at stem 100 (x = 300): fixes there, one 200 mm off.
    for k in 1..=10 {
        fusion
            .push(&fix(k * 40, 300.0), Timestamp::from_ms(k * 40), &switches)
            .unwrap();
    }
    fusion
        .push(&fix(440, 500.0), Timestamp::from_ms(440), &switches)
        .unwrap();
    let state = fusion
        .state(LocoId(1), Timestamp::from_ms(450), &switches)
        .unwrap();
    assert!((state.s_mm - 100.0).abs() < 2.0, "{state:?}");
    assert_eq!(fusion.counts().by_sensor["camera"].gated, 1);
    // The locomotive was really moved (set down by hand): after half a second of consistent fixes
    // the filter follows.
    for k in 12..=40 {
        fusion
            .push(&fix(k * 40, 500.0), Timestamp::from_ms(k * 40), &switches)
            .unwrap();
    }
    let state = fusion
        .state(LocoId(1), Timestamp::from_ms(1600), &switches)
        .unwrap();
    assert!((state.s_mm - 300.0).abs() < 3.0, "{state:?}");
    assert_eq!(fusion.counts().reinitialised, 1);
}

#[test]
fn the_normalised_innovations_match_their_degrees_of_freedom() {
    let graph = tiny_switch();
    let drive = Drive::onto(&graph, "straight");
    let switches = Switches(drive.route.switches.iter().copied().collect());
    let mut fusion = started(&graph, FusionConfig::default());
    run(
        &mut fusion,
        &drive,
        &drive.measurements(&graph, 5),
        &switches,
    );
    let counts = fusion.counts();
    let camera = counts.by_sensor["camera"];
    let mean = camera.nis_sum / camera.accepted as f64;
    // Two degrees of freedom for a consistent filter; the process noise, sized for braking, is
    // conservative on this steady run, so the innovations fall inside their covariance.
    assert!((0.5..3.0).contains(&mean), "camera NIS mean {mean}");
    let marvelmind = counts.by_sensor["marvelmind"];
    let mean = marvelmind.nis_sum / marvelmind.accepted as f64;
    // Inflated for the interpolated stream, the 100 Hz samples are conservative (below 2).
    assert!((0.05..2.5).contains(&mean), "Marvelmind NIS mean {mean}");
}
