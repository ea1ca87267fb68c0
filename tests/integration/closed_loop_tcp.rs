//! The closed loop over real TCP: each locomotive's bridge reached through its own connection on the
//! loopback interface, as `run --realtime` does (here without keeping pace with the clock).

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::sync::Arc;

use yardmaster::plan::builtin_layout;
use yardmaster::runtime::{ClosedLoop, SimLinks};
use yardmaster::sim::{BUILTIN_SCENARIOS, Scenario, YardEvent};
use yardmaster::time::Timestamp;

#[test]
fn the_tiny_switch_scenario_runs_over_loopback_tcp_to_its_stopping_points() {
    let (_, text) = BUILTIN_SCENARIOS
        .iter()
        .find(|(n, _)| *n == "tiny-switch")
        .unwrap();
    let scenario = Scenario::parse("tiny-switch", text).unwrap();
    let graph = Arc::new(builtin_layout(&scenario.layout).unwrap().unwrap());
    let resolved = scenario.resolve(&graph).unwrap();
    let moves: usize = resolved.locos.iter().map(|l| l.moves.len()).sum();
    let mut sim = ClosedLoop::with_links(graph, &resolved, 1, None, SimLinks::TcpLoopback).unwrap();
    let mut truth = Vec::new();
    let mut events = Vec::new();
    let mut t = Timestamp::ZERO;
    while !sim.is_finished() && t < Timestamp::from_secs_f64(600.0) {
        t = t + yardmaster::runtime::closed_loop::LINK_PERIOD;
        events.extend(sim.advance_to(t, &mut truth));
        // Let the kernel carry what was written before the other end polls (the run loop of a
        // `--realtime` run sleeps here).
        std::thread::sleep(std::time::Duration::from_micros(200));
    }
    assert!(sim.is_finished(), "{:?}", sim.controller().statuses());
    let stops: Vec<_> = events
        .iter()
        .filter_map(|e| match e {
            YardEvent::Stopped(s) => Some(s),
            _ => None,
        })
        .collect();
    assert_eq!(stops.len(), moves, "{events:?}");
    for stop in stops {
        assert!(stop.error_mm.abs() <= 10.0, "{stop:?}");
        assert!(stop.eoa_margin_mm > 0.0, "{stop:?}");
    }
    assert!(
        !events
            .iter()
            .any(|e| matches!(e, YardEvent::FailSafe { .. })),
        "{events:?}"
    );
}
