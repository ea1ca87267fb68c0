//! Tests of the planner, the interlocking and the dispatcher on the test field.

use firmware_bridge::protocol::{AtoState, Heading, LocoStatus, MoveKind, ToLoco};

use super::footprint::{LockItem, TrainReach};
use super::interlocking::{Conflict, Interlocking, SwitchState};
use super::plan::{
    AUTHORITY_OVERLAP_MM, MoveRequest, OrderRequest, Origin, ParkedWagon, PlanConfig, PlanError,
    PlannedMove, PlannedOrder, STEM_CLEARANCE_MM, plan_move, plan_order, pulling_reach,
    standing_units,
};
use super::{CancelError, Cancelled, DispatchError, Dispatcher, FOULING_POINT_MM};
use crate::measure::LocoId;
use crate::plan::{Direction, EdgeId, LegPosition, SwitchId, TrackGraph, TrackPos, builtin_layout};
use crate::time::{Duration, Timestamp};

const LOCO_LENGTH_MM: f64 = 420.0;
const LINE_SPEED_MM_PER_S: f64 = 250.0;
const TOLERANCE_MM: f64 = 1e-6;

fn field() -> TrackGraph {
    builtin_layout("test-field").unwrap().unwrap()
}

fn reach() -> TrainReach {
    pulling_reach(LOCO_LENGTH_MM, 0.0)
}

fn pos(graph: &TrackGraph, name: &str) -> TrackPos {
    graph.locate(name).unwrap().pos
}

fn edge(graph: &TrackGraph, name: &str) -> EdgeId {
    graph.edge_named(name).unwrap()
}

fn switch(graph: &TrackGraph, name: &str) -> SwitchId {
    let i = graph
        .switches()
        .iter()
        .position(|s| s.name == name)
        .unwrap();
    SwitchId(u32::try_from(i).unwrap())
}

fn request(from: &str, to: &str, couple: bool) -> OrderRequest {
    OrderRequest {
        loco: LocoId(1),
        loco_length_mm: LOCO_LENGTH_MM,
        coupled_length_mm: 0.0,
        from: Origin::Place(from.to_owned()),
        to: to.to_owned(),
        couple,
        speed_mm_per_s: LINE_SPEED_MM_PER_S,
        dwell: Duration::ZERO,
    }
}

fn drive(graph: &TrackGraph, from: &str, to: &str) -> PlannedMove {
    plan_move(
        graph,
        &MoveRequest {
            from: pos(graph, from),
            to: pos(graph, to),
            target: to.to_owned(),
            facing: None,
            kind: MoveKind::Drive,
            reach: reach(),
            speed_mm_per_s: LINE_SPEED_MM_PER_S,
            dwell: Duration::ZERO,
        },
        &[],
        &PlanConfig::default(),
    )
    .unwrap()
}

fn switch_names(graph: &TrackGraph, mv: &PlannedMove) -> Vec<(String, LegPosition, bool)> {
    mv.switches
        .iter()
        .map(|s| (graph.switch(s.switch).name.clone(), s.leg, s.facing))
        .collect()
}

fn flat_1(graph: &TrackGraph) -> ParkedWagon {
    ParkedWagon {
        name: "flat-1".to_owned(),
        pos: pos(graph, "hump-2@600"),
        length_mm: 300.0,
    }
}

mod planner {
    use super::*;

    #[test]
    fn a_direct_route_is_one_move_with_its_switches_and_slow_sections() {
        let graph = field();
        let order = plan_order(
            &graph,
            &request("arrival-2-stop", "dead-end-stop", false),
            &[],
            &PlanConfig::default(),
        )
        .unwrap();
        assert_eq!(order.moves.len(), 1);
        let mv = &order.moves[0];
        let expected = graph
            .route(pos(&graph, "arrival-2-stop"), pos(&graph, "dead-end-stop"))
            .unwrap();
        assert_eq!(mv.route, expected);
        assert_eq!(mv.kind, MoveKind::Drive);
        assert!((mv.stop_mm - expected.length_mm).abs() < TOLERANCE_MM);
        use LegPosition::{Left, Right, Straight};
        let s = |n: &str, l, f| (n.to_owned(), l, f);
        assert_eq!(
            switch_names(&graph, mv),
            vec![
                s("W8", Left, false),
                s("W7", Straight, false),
                s("W6", Right, false),
                s("W10", Left, true),
                s("W11", Straight, false),
                s("W12", Straight, true),
            ]
        );
        // Fouling points: before the node when trailing, beyond it when facing.
        let w10 = mv.switches[3];
        assert!((w10.at_mm - w10.node_mm - super::super::FOULING_POINT_MM).abs() < TOLERANCE_MM);
        let w7 = mv.switches[1];
        assert!((w7.node_mm - w7.at_mm - super::super::FOULING_POINT_MM).abs() < TOLERANCE_MM);
        // Diverging legs (W8 left, W6 right, W10 left) are slow; the line speed in between.
        let wire = mv.to_wire(0);
        assert_eq!(wire.check(), Ok(()));
        // Slow from W8's fouling point less the front's reach: 949.8 − 370 − 210 mm.
        assert_eq!(wire.limit_at(0.0), LINE_SPEED_MM_PER_S);
        assert!((wire.speed_profile[1].from_mm - 369.8).abs() < TOLERANCE_MM);
        assert_eq!(wire.limit_at(mv.switches[0].node_mm), 200.0);
        assert_eq!(wire.limit_at(w10.node_mm), 200.0);
        let between = (mv.switches[2].node_mm + w10.node_mm) / 2.0;
        assert_eq!(wire.limit_at(between), LINE_SPEED_MM_PER_S);
        assert_eq!(wire.limit_at(mv.stop_mm - 1.0), LINE_SPEED_MM_PER_S);
        // Edge and switch indices reach the wire unchanged.
        assert_eq!(wire.route[0].edge, edge(&graph, "arrival-2").0);
        assert_eq!(wire.switches[3].switch, switch(&graph, "W10").0);
    }

    #[test]
    fn arrival_2_to_hump_1_reverses_beyond_w11_in_the_dead_end() {
        let graph = field();
        let order = plan_order(
            &graph,
            &request("arrival-2-stop", "hump-1", false),
            &[],
            &PlanConfig::default(),
        )
        .unwrap();
        assert_eq!(order.moves.len(), 2, "{:?}", order.moves);
        let (out, back) = (&order.moves[0], &order.moves[1]);
        assert_eq!(out.target, "reversal beyond W11");
        assert_eq!(back.target, "hump-1");
        assert_eq!(out.heading, Heading::FrontFirst);
        assert_eq!(back.heading, Heading::RearFirst);
        // The train's rear stands the stem clearance beyond W11's node, on the dead-end.
        let w11 = out
            .switches
            .iter()
            .find(|s| s.switch == switch(&graph, "W11"))
            .unwrap();
        let rear_mm = out.stop_mm - out.reach.rear_mm;
        assert!((rear_mm - w11.node_mm - STEM_CLEARANCE_MM).abs() < TOLERANCE_MM);
        assert_eq!(out.route.end.edge, edge(&graph, "dead-end-2"));
        // 150 mm of dead-end-1, then 260 − 150 = 110 mm into dead-end-2.
        assert!((out.route.end.s_mm - 110.0).abs() < TOLERANCE_MM);
        assert_eq!(back.route.start, out.route.end);
        assert_eq!(back.route.end, pos(&graph, "hump-1"));
        use LegPosition::{Right, Straight};
        let s = |n: &str, l, f| (n.to_owned(), l, f);
        assert_eq!(
            switch_names(&graph, back),
            vec![
                s("W12", Straight, false),
                s("W11", Right, true),
                s("W14", Straight, true),
                s("W15", Straight, true),
            ]
        );
        assert_eq!(order.to_wire(9).check(), Ok(()));
    }

    #[test]
    fn coupling_stops_so_the_couplers_meet() {
        let graph = field();
        let wagon = flat_1(&graph);
        let order = plan_order(
            &graph,
            &request("hump-lead@1500", "flat-1", true),
            std::slice::from_ref(&wagon),
            &PlanConfig::default(),
        )
        .unwrap();
        assert_eq!(order.moves.len(), 1);
        let mv = &order.moves[0];
        assert_eq!(mv.kind, MoveKind::Couple);
        let to_centre_mm = graph
            .route(pos(&graph, "hump-lead@1500"), wagon.pos)
            .unwrap()
            .length_mm;
        let near_end_mm = to_centre_mm - wagon.length_mm / 2.0;
        assert_eq!(mv.obstacles.len(), 1);
        assert!((mv.obstacles[0].from_mm - near_end_mm).abs() < TOLERANCE_MM);
        assert!((mv.stop_mm - (near_end_mm - LOCO_LENGTH_MM / 2.0)).abs() < TOLERANCE_MM);
        let wire = mv.to_wire(0);
        // On the wire the wagon is where the locomotive's centre meets it: the stopping point.
        assert!((wire.obstacles[0].from_mm - mv.stop_mm).abs() < TOLERANCE_MM);
        assert_eq!(wire.approach_mm_per_s, Some(40.0));
        assert_eq!(wire.limit_at(mv.stop_mm - 10.0), 40.0);
        assert_eq!(wire.check(), Ok(()));
    }

    #[test]
    fn a_wagon_in_the_way_is_avoided_by_reversing_or_refused() {
        let graph = field();
        let wagons = [flat_1(&graph)];
        // Beyond the wagon on hump-2: round through hump-1, reverse beyond W16, back into hump-2.
        let order = plan_order(
            &graph,
            &request("hump-lead@1500", "hump-2-crest", false),
            &wagons,
            &PlanConfig::default(),
        )
        .unwrap();
        assert_eq!(order.moves.len(), 2);
        assert_eq!(order.moves[0].target, "reversal beyond W16");
        // Inside the wagon: no way at all.
        let e = plan_order(
            &graph,
            &request("hump-lead@1500", "hump-2@650", false),
            &wagons,
            &PlanConfig::default(),
        )
        .unwrap_err();
        assert!(
            matches!(e, PlanError::ThroughWagon { ref wagon, .. } if wagon == "flat-1"),
            "{e}"
        );
    }

    #[test]
    fn an_unknown_place_is_named() {
        let graph = field();
        let e = plan_order(
            &graph,
            &request("arrival-2-stop", "nowhere", false),
            &[],
            &PlanConfig::default(),
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "cannot place \"nowhere\": unknown place or track \"nowhere\""
        );
    }

    #[test]
    fn a_train_too_long_for_every_stub_cannot_reverse() {
        let graph = field();
        let mut long = request("arrival-2-stop", "hump-1", false);
        long.coupled_length_mm = 5000.0;
        let e = plan_order(&graph, &long, &[], &PlanConfig::default()).unwrap_err();
        assert!(
            e.to_string()
                .contains("not even reversing once on a stub that takes the 5420 mm train"),
            "{e}"
        );
    }

    #[test]
    fn plan_move_keeps_the_scenario_routes() {
        let graph = field();
        let scenario = crate::sim::scenario::Scenario::parse(
            "default.toml",
            include_str!("../../layout/scenarios/default.toml"),
        )
        .unwrap()
        .resolve(&graph)
        .unwrap();
        for loco in &scenario.locos {
            let mut from = loco.start;
            for m in &loco.moves {
                let mv = plan_move(
                    &graph,
                    &MoveRequest {
                        from,
                        to: m.target,
                        target: m.spec.to.clone(),
                        facing: None,
                        kind: MoveKind::Drive,
                        reach: pulling_reach(loco.spec.length_mm, 0.0),
                        speed_mm_per_s: m.spec.speed_mm_per_s,
                        dwell: Duration::from_secs_f64(m.spec.dwell_s),
                    },
                    &[],
                    &PlanConfig::default(),
                )
                .unwrap();
                assert_eq!(mv.route, m.planned_route);
                assert_eq!(mv.to_wire(0).check(), Ok(()));
                from = m.target;
            }
        }
    }
}

mod interlocking {
    use super::*;

    fn locked(graph: &TrackGraph, loco: u16, mv: &PlannedMove, il: &mut Interlocking) {
        il.lock_route(LocoId(loco), mv).unwrap();
        assert!(il.find_conflict().is_none());
        let _ = graph;
    }

    #[test]
    fn a_shared_edge_is_refused_naming_the_holder() {
        let graph = field();
        let mut il = Interlocking::new(&graph);
        locked(
            &graph,
            1,
            &drive(&graph, "arrival-2-stop", "dead-end-stop"),
            &mut il,
        );
        let other = drive(&graph, "main@6000", "main@7500");
        let e = il.lock_route(LocoId(2), &other).unwrap_err();
        assert!(
            matches!(e, Conflict::Track { holder: LocoId(1), ref edge_name, .. } if edge_name == "main-5"),
            "{e}"
        );
        assert!(e.to_string().starts_with("loco 1 holds edge main-5"), "{e}");
        assert!(il.held_by(LocoId(2)).is_empty());
    }

    #[test]
    fn a_switch_in_another_position_is_refused() {
        let graph = field();
        let mut il = Interlocking::new(&graph);
        let mv = drive(&graph, "arrival-2-stop", "dead-end-stop");
        locked(&graph, 1, &mv, &mut il);
        // The rear just past W10's node: main-5 is free, W10 stays locked to the fouling point.
        let w10 = mv.switches[3];
        il.release_behind(LocoId(1), w10.node_mm + 1.0);
        assert!(il.holders_of_edge(edge(&graph, "main-5")).is_empty());
        let other = drive(&graph, "main@7000", "main@9000");
        let e = il.lock_route(LocoId(2), &other).unwrap_err();
        assert_eq!(
            e.to_string(),
            "switch W10 is locked left for loco 1; the route needs it straight"
        );
    }

    #[test]
    fn standing_within_the_fouling_point_blocks_the_other_leg() {
        let graph = field();
        let mv = drive(&graph, "arrival-2-stop", "dead-end-stop");
        // x-dead-end runs W13 → W12 (706.8 mm): at s = 400 the body reaches 610 mm, inside W12's
        // fouling zone on that leg (from 336.8 mm).
        let near = standing_units(
            &graph,
            pos(&graph, "crossover-dead-end@400"),
            Direction::Increasing,
            reach(),
        );
        let mut il = Interlocking::new(&graph);
        il.stand(LocoId(2), &near).unwrap();
        let e = il.lock_route(LocoId(1), &mv).unwrap_err();
        assert_eq!(
            e.to_string(),
            "loco 2 and the route meet within the fouling point of switch W12 on edge x-dead-end"
        );
        // At s = 100 it is clear (body up to 310 mm).
        let clear = standing_units(
            &graph,
            pos(&graph, "crossover-dead-end@100"),
            Direction::Increasing,
            reach(),
        );
        let mut il = Interlocking::new(&graph);
        il.stand(LocoId(2), &clear).unwrap();
        il.lock_route(LocoId(1), &mv).unwrap();
    }

    #[test]
    fn release_behind_frees_exactly_what_the_rear_has_passed() {
        let graph = field();
        let mut il = Interlocking::new(&graph);
        let mv = drive(&graph, "arrival-2-stop", "dead-end-stop");
        locked(&graph, 1, &mv, &mut il);
        let w6 = mv.switches[2];
        let before = il.held_by(LocoId(1)).len();
        let rear_mm = w6.node_mm + 10.0;
        let passed = mv.units.iter().filter(|u| u.clear_mm <= rear_mm).count();
        assert_eq!(il.release_behind(LocoId(1), rear_mm), passed);
        assert_eq!(il.held_by(LocoId(1)).len(), before - passed);
        for name in ["arrival-2", "ladder-2", "ladder-1"] {
            assert!(il.holders_of_edge(edge(&graph, name)).is_empty(), "{name}");
        }
        for name in ["main-5", "dead-end-lead", "dead-end-2"] {
            assert_eq!(
                il.holders_of_edge(edge(&graph, name)),
                vec![LocoId(1)],
                "{name}"
            );
        }
        for name in ["W8", "W7", "W6"] {
            assert!(!il.is_locked(switch(&graph, name)), "{name}");
        }
        assert!(il.is_locked(switch(&graph, "W10")));
        // A released switch keeps its position.
        assert_eq!(il.position(switch(&graph, "W6")), Some(LegPosition::Right));
        assert!(il.held_by(LocoId(1)).iter().all(|u| u.clear_mm > rear_mm
            && !matches!(u.item, LockItem::Switch { switch, .. } if switch == w6.switch)));
    }
}

mod dispatcher {
    use super::*;

    fn status(
        order: u32,
        move_index: u32,
        state: AtoState,
        along_mm: f64,
        eoa_mm: f64,
    ) -> LocoStatus {
        LocoStatus {
            loco: 0,
            t_ns: 0,
            state,
            order: Some(order),
            move_index: Some(move_index),
            along_mm,
            speed_mm_per_s: 0.0,
            odometer_mm: 0.0,
            encoder_ticks: 0,
            eoa_mm,
            faults: Vec::new(),
            clock_offset_ns: None,
        }
    }

    /// A bridge's status once its order is over: Idle, naming no order, at `odometer_mm`.
    fn no_order(odometer_mm: f64, speed_mm_per_s: f64) -> LocoStatus {
        LocoStatus {
            order: None,
            move_index: None,
            odometer_mm,
            speed_mm_per_s,
            ..status(0, 0, AtoState::Idle, 0.0, 0.0)
        }
    }

    /// The one order cancelled since the last look.
    fn only_cancelled(d: &mut Dispatcher) -> Cancelled {
        match &d.take_cancelled()[..] {
            [cancelled] => cancelled.clone(),
            other => panic!("not one cancelled order: {other:?}"),
        }
    }

    fn authority(out: &[(LocoId, ToLoco)], loco: LocoId) -> Option<(u32, f64)> {
        out.iter().find_map(|(l, m)| match m {
            ToLoco::Authority(a) if *l == loco => Some((a.move_index, a.eoa_mm)),
            _ => None,
        })
    }

    fn place(d: &mut Dispatcher, graph: &TrackGraph, loco: u16, at: &str, facing: Direction) {
        d.place(
            LocoId(loco),
            &standing_units(graph, pos(graph, at), facing, reach()),
        )
        .unwrap();
    }

    fn order(graph: &TrackGraph, loco: u16, from: &str, to: &str) -> PlannedOrder {
        let mut r = request(from, to, false);
        r.loco = LocoId(loco);
        plan_order(graph, &r, &[], &PlanConfig::default()).unwrap()
    }

    fn t(ms: i64) -> Timestamp {
        Timestamp::from_ms(ms)
    }

    #[test]
    fn sends_the_order_then_grants_each_move_after_the_dwell() {
        let graph = field();
        let mut d = Dispatcher::new(&graph);
        place(&mut d, &graph, 1, "arrival-2-stop", Direction::Decreasing);
        let planned = order(&graph, 1, "arrival-2-stop", "hump-1");
        let (stop0, stop1) = (planned.moves[0].stop_mm, planned.moves[1].stop_mm);
        let dwell = planned.moves[0].dwell;
        let id = d.request(planned).unwrap();
        let loco = LocoId(1);

        let out = d.step(t(0), &[]);
        assert!(
            matches!(&out[..], [(LocoId(1), ToLoco::Order(o))] if o.id == id && o.moves.len() == 2)
        );
        let waiting = status(id, 0, AtoState::WaitingForAuthority, 0.0, 0.0);
        let out = d.step(t(50), &[(loco, waiting)]);
        assert_eq!(
            authority(&out, loco),
            Some((0, stop0 + AUTHORITY_OVERLAP_MM))
        );

        let arrived = status(
            id,
            0,
            AtoState::Arrived,
            stop0 - 2.0,
            stop0 + AUTHORITY_OVERLAP_MM,
        );
        assert!(authority(&d.step(t(10_000), &[(loco, arrived.clone())]), loco).is_none());
        assert_eq!(d.stops().len(), 1);
        assert_eq!(d.stops()[0].target, "reversal beyond W11");
        assert!((d.stops()[0].error_mm() + 2.0).abs() < TOLERANCE_MM);
        let before_dwell = t(10_000) + Duration::from_ms(dwell.as_ms_f64() as i64 - 100);
        assert!(authority(&d.step(before_dwell, &[(loco, arrived.clone())]), loco).is_none());
        let after_dwell = t(10_000) + dwell;
        let out = d.step(after_dwell, &[(loco, arrived)]);
        assert_eq!(
            authority(&out, loco),
            Some((1, stop1 + AUTHORITY_OVERLAP_MM))
        );
        assert_eq!(d.stops().len(), 1, "an arrival is recorded once");
    }

    #[test]
    fn conflicting_requests_refuse_the_second_with_the_reason() {
        let graph = field();
        let mut d = Dispatcher::new(&graph);
        place(&mut d, &graph, 1, "arrival-2-stop", Direction::Decreasing);
        place(&mut d, &graph, 2, "main@4000", Direction::Increasing);
        d.request(order(&graph, 1, "arrival-2-stop", "dead-end-stop"))
            .unwrap();
        let e = d
            .request(order(&graph, 2, "main@4000", "main@7000"))
            .unwrap_err();
        assert!(
            matches!(&e, DispatchError::Refused { loco: LocoId(2), conflict } if conflict.holder() == LocoId(1)),
            "{e}"
        );
        assert_eq!(
            e.to_string(),
            "the order for loco 2 is refused: loco 1 and the route meet within the fouling point \
             of switch W6 on edge main-4"
        );
        // Nothing is sent for the refused order.
        let out = d.step(t(0), &[]);
        assert!(out.iter().all(|(l, _)| *l == LocoId(1)));
    }

    #[test]
    fn a_cancelled_order_frees_the_route_ahead_once_its_bridge_ends_it_standing() {
        let graph = field();
        let one = LocoId(1);
        let mut d = Dispatcher::new(&graph);
        place(&mut d, &graph, 1, "arrival-2-stop", Direction::Decreasing);
        place(&mut d, &graph, 2, "main@4000", Direction::Increasing);
        let planned = order(&graph, 1, "arrival-2-stop", "dead-end-stop");
        let mv = planned.moves[0].clone();
        let id = d.request(planned).unwrap();
        // Loco 2's route meets loco 1's within W6's fouling point (the test above): refused.
        let crossing = || order(&graph, 2, "main@4000", "main@7000");
        assert!(d.request(crossing()).is_err());
        assert_eq!(d.step(t(0), &[]).len(), 1, "the order");

        // Under way at 250 mm/s, short of W6 and its fouling point, the operator cancels.
        let w6 = mv
            .switches
            .iter()
            .find(|s| s.switch == switch(&graph, "W6"))
            .unwrap();
        let stand_mm = w6.node_mm - FOULING_POINT_MM - mv.reach.front_mm - 100.0;
        assert!(stand_mm > 200.0, "W6 is {:.0} mm along", w6.node_mm);
        let origin_mm = 5000.0;
        let on_move = |along_mm: f64, speed_mm_per_s: f64| LocoStatus {
            odometer_mm: origin_mm + along_mm,
            speed_mm_per_s,
            ..status(id, 0, AtoState::Driving, along_mm, 0.0)
        };
        assert!(authority(&d.step(t(50), &[(one, on_move(0.0, 0.0))]), one).is_some());
        d.step(t(1000), &[(one, on_move(stand_mm - 200.0, 250.0))]);
        assert_eq!(d.cancel(one), Ok(id));
        assert!(d.is_cancelling(one));
        let cancel = vec![(one, ToLoco::Cancel { order: id })];
        assert_eq!(
            d.step(t(1050), &[(one, on_move(stand_mm - 180.0, 240.0))]),
            cancel
        );
        // Braking, its status still names the order: nothing is freed, no authority is granted,
        // and the cancel goes again after RESEND_AFTER_MS.
        assert!(
            d.step(t(1300), &[(one, on_move(stand_mm - 40.0, 100.0))])
                .is_empty()
        );
        assert!(d.request(crossing()).is_err());
        assert!(d.take_cancelled().is_empty());
        assert_eq!(
            d.step(t(1600), &[(one, on_move(stand_mm - 1.0, 3.0))]),
            cancel
        );
        let held_before = d.interlocking().held_by(one).len();

        // The bridge ended the order standing at `stand_mm` (its odometer says where).
        let ended = no_order(origin_mm + stand_mm, 0.0);
        assert!(d.step(t(1650), &[(one, ended.clone())]).is_empty());
        let cancelled = only_cancelled(&mut d);
        assert_eq!(
            (cancelled.loco, cancelled.order, cancelled.move_index),
            (one, id, 0)
        );
        assert!(
            cancelled
                .along_mm
                .is_some_and(|a| (a - stand_mm).abs() < TOLERANCE_MM),
            "{cancelled:?}"
        );
        assert!(d.is_idle(one) && !d.is_cancelling(one));
        assert_eq!(
            d.cancel(one),
            Err(CancelError::NothingToCancel { loco: one })
        );
        assert!(d.step(t(2500), &[(one, ended)]).is_empty());
        // It holds what it stands on (the route's units under its body among them) and the
        // overlap; loco 2 may cross ahead of it now.
        let front_mm = stand_mm + mv.reach.front_mm + AUTHORITY_OVERLAP_MM;
        let held = d.interlocking().held_by(one);
        assert!(held.len() < held_before, "{} of {held_before}", held.len());
        assert!(held.iter().any(|u| u.needed_from_mm.is_finite()));
        assert!(held.iter().all(|u| u.needed_from_mm <= front_mm));
        d.request(crossing()).unwrap();
        assert!(d.interlocking().find_conflict().is_none());
    }

    #[test]
    fn an_order_cancelled_before_its_bridge_named_it_ends_where_the_train_stands() {
        let graph = field();
        let one = LocoId(1);
        let mut d = Dispatcher::new(&graph);
        place(&mut d, &graph, 1, "arrival-2-stop", Direction::Decreasing);
        let id = d
            .request(order(&graph, 1, "arrival-2-stop", "dead-end-stop"))
            .unwrap();
        d.step(t(0), &[]);
        d.cancel(one).unwrap();
        let idle = no_order(0.0, 0.0);
        // The cancel goes out behind the order, and then the job ends at the move's start.
        assert_eq!(
            d.step(t(50), &[(one, idle.clone())]),
            vec![(one, ToLoco::Cancel { order: id })]
        );
        assert!(d.step(t(100), &[(one, idle)]).is_empty());
        let cancelled = only_cancelled(&mut d);
        assert_eq!(cancelled.along_mm, Some(0.0));
        assert!(d.is_idle(one));
    }

    #[test]
    fn an_order_its_bridge_never_named_ends_on_a_status_of_the_previous_one() {
        let graph = field();
        let one = LocoId(1);
        let mut d = Dispatcher::new(&graph);
        place(&mut d, &graph, 1, "arrival-2-stop", Direction::Decreasing);
        let id = d
            .request(order(&graph, 1, "arrival-2-stop", "dead-end-stop"))
            .unwrap();
        d.cancel(one).unwrap();
        // The bridge still stands Arrived at the end of an older order (it refused this one, or
        // never got it): the cancel goes out, and the job ends without authority ever granted.
        let old = status(id.wrapping_sub(1), 0, AtoState::Arrived, 900.0, 950.0);
        let out = d.step(t(0), &[(one, old.clone())]);
        assert_eq!(out, vec![(one, ToLoco::Cancel { order: id })]);
        assert!(d.step(t(50), &[(one, old)]).is_empty());
        let cancelled = only_cancelled(&mut d);
        assert_eq!(cancelled.along_mm, Some(0.0));
        assert!(d.is_idle(one));
    }

    #[test]
    fn a_cancel_after_an_arrival_measures_the_next_move_from_where_it_arrived() {
        let graph = field();
        let one = LocoId(1);
        let mut d = Dispatcher::new(&graph);
        place(&mut d, &graph, 1, "arrival-2-stop", Direction::Decreasing);
        let planned = order(&graph, 1, "arrival-2-stop", "hump-1");
        let stop0 = planned.moves[0].stop_mm;
        let dwell = planned.moves[0].dwell;
        let id = d.request(planned).unwrap();
        d.step(t(0), &[]);
        let at = |move_index: u32, state: AtoState, along_mm: f64, odometer_mm: f64| LocoStatus {
            odometer_mm,
            ..status(id, move_index, state, along_mm, 0.0)
        };
        d.step(
            t(50),
            &[(one, at(0, AtoState::WaitingForAuthority, 0.0, 5000.0))],
        );
        let arrived = at(0, AtoState::Arrived, stop0, 5000.0 + stop0);
        d.step(t(10_000), &[(one, arrived.clone())]);
        let out = d.step(t(10_000) + dwell, &[(one, arrived.clone())]);
        assert!(authority(&out, one).is_some_and(|(index, _)| index == 1));
        // Move 1 sets off and is cancelled before any status names it; statuses naming move 0
        // still come, then the order's end 150 mm into move 1.
        d.cancel(one).unwrap();
        d.step(t(10_100) + dwell, &[(one, arrived)]);
        let ended = no_order(5000.0 + stop0 + 150.0, 0.0);
        d.step(t(10_200) + dwell, &[(one, ended)]);
        let cancelled = only_cancelled(&mut d);
        assert_eq!(cancelled.move_index, 1);
        assert!(
            cancelled
                .along_mm
                .is_some_and(|a| (a - 150.0).abs() < TOLERANCE_MM),
            "{cancelled:?}"
        );
    }

    #[test]
    fn a_bridge_that_restarted_during_a_cancel_keeps_everything_it_had_locked() {
        let graph = field();
        let one = LocoId(1);
        let mut d = Dispatcher::new(&graph);
        place(&mut d, &graph, 1, "arrival-2-stop", Direction::Decreasing);
        let id = d
            .request(order(&graph, 1, "arrival-2-stop", "dead-end-stop"))
            .unwrap();
        d.step(t(0), &[]);
        let driving = LocoStatus {
            odometer_mm: 5300.0,
            encoder_ticks: 3400,
            speed_mm_per_s: 250.0,
            ..status(id, 0, AtoState::Driving, 300.0, 0.0)
        };
        d.step(t(50), &[(one, driving.clone())]);
        d.cancel(one).unwrap();
        d.step(t(100), &[(one, driving)]);
        let held = d.interlocking().held_by(one).len();
        // Restarted with its Arduino, the bridge names no order and its encoder counts from 0;
        // rolling, it is waited for.
        let restarted = LocoStatus {
            encoder_ticks: 8,
            ..no_order(12.0, 40.0)
        };
        d.step(t(150), &[(one, restarted.clone())]);
        assert!(d.is_cancelling(one));
        let standing = LocoStatus {
            speed_mm_per_s: 0.0,
            ..restarted
        };
        d.step(t(200), &[(one, standing)]);
        let cancelled = only_cancelled(&mut d);
        assert_eq!(cancelled.along_mm, None);
        assert_eq!(d.interlocking().held_by(one).len(), held);
        assert!(d.is_idle(one));
    }

    #[test]
    fn authority_stops_short_of_another_locos_route_and_extends_when_it_clears() {
        let graph = field();
        let (one, two) = (LocoId(1), LocoId(2));
        let mut d = Dispatcher::new(&graph);
        place(&mut d, &graph, 1, "arrival-2-stop", Direction::Decreasing);
        place(&mut d, &graph, 2, "hump-lead@1200", Direction::Increasing);
        let planned = order(&graph, 1, "arrival-2-stop", "hump-1");
        let hump_move = planned.moves[1].clone();
        let id1 = d.request(planned).unwrap();
        let escape = order(&graph, 2, "hump-lead@1200", "hump-escape-stop");
        let escape_stop = escape.moves[0].stop_mm;
        let id2 = d.request(escape).unwrap();

        // Loco 1 reaches the reversal point; loco 2 has not moved yet.
        let stop0 = d.current_move(one).unwrap().2.stop_mm;
        let full0 = stop0 + AUTHORITY_OVERLAP_MM;
        let two_waiting = status(id2, 0, AtoState::WaitingForAuthority, 0.0, 0.0);
        d.step(
            t(0),
            &[
                (one, status(id1, 0, AtoState::WaitingForAuthority, 0.0, 0.0)),
                (two, two_waiting.clone()),
            ],
        );
        let one_arrived = status(id1, 0, AtoState::Arrived, stop0, full0);
        d.step(
            t(20_000),
            &[(one, one_arrived.clone()), (two, two_waiting.clone())],
        );
        let out = d.step(t(30_000), &[(one, one_arrived.clone()), (two, two_waiting)]);

        // Move 1 of loco 1 gets authority only up to loco 2's track on hump-lead-2 (from W14).
        let w14 = hump_move
            .switches
            .iter()
            .find(|s| s.switch == switch(&graph, "W14"))
            .unwrap();
        let (index, eoa_mm) = authority(&out, one).unwrap();
        assert_eq!(index, 1);
        assert!(
            (eoa_mm - (w14.node_mm - LOCO_LENGTH_MM / 2.0)).abs() < TOLERANCE_MM,
            "{eoa_mm}"
        );
        assert!(
            matches!(d.waiting_for(one), Some(Conflict::Track { holder, edge_name, .. }) if *holder == two && edge_name == "hump-lead-2"),
            "{:?}",
            d.waiting_for(one)
        );
        // Loco 2 drives off into hump-escape and arrives: its route is released behind it.
        let one_waiting = status(id1, 1, AtoState::Driving, 100.0, eoa_mm);
        let two_arrived = status(
            id2,
            0,
            AtoState::Arrived,
            escape_stop,
            escape_stop + AUTHORITY_OVERLAP_MM,
        );
        let out = d.step(t(60_000), &[(one, one_waiting), (two, two_arrived)]);
        assert_eq!(
            authority(&out, one),
            Some((1, hump_move.stop_mm + AUTHORITY_OVERLAP_MM))
        );
        assert!(d.waiting_for(one).is_none());
        assert!(d.interlocking().find_conflict().is_none());
    }
}

mod properties {
    use proptest::prelude::*;

    use super::*;

    /// Places the random requests pick from.
    const PLACES: &[&str] = &[
        "arrival-1-stop",
        "arrival-2-stop",
        "arrival-3-stop",
        "arrival-4-stop",
        "dead-end-stop",
        "hump-1-end",
        "loco-spur-stop",
        "hump-escape-stop",
        "class-lead-stop",
        "class-2-stop",
        "class-3-stop",
        "class-4-stop",
        "main-west-stop",
        "main@4000",
        "main@7000",
        "repair-siding-stop",
    ];

    struct Train {
        at: TrackPos,
        current: Option<(PlannedMove, usize)>,
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn no_two_locomotives_ever_hold_conflicting_locks(
            ops in proptest::collection::vec((0usize..3, 0u8..3, 0usize..PLACES.len(), 0.0f64..1.0), 1..60)
        ) {
            let graph = field();
            let mut il = Interlocking::new(&graph);
            let starts = ["arrival-2-stop", "class-2-stop", "main-west-stop"];
            let mut trains: Vec<Train> = starts
                .iter()
                .enumerate()
                .map(|(i, name)| {
                    let at = pos(&graph, name);
                    let units = standing_units(&graph, at, Direction::Increasing, reach());
                    il.stand(LocoId(u16::try_from(i).unwrap()), &units).unwrap();
                    Train { at, current: None }
                })
                .collect();
            prop_assert!(il.find_conflict().is_none());
            for (who, what, place, fraction) in ops {
                let loco = LocoId(u16::try_from(who).unwrap());
                let train = &mut trains[who];
                match (what, train.current.take()) {
                    (0, None) => {
                        let target = pos(&graph, PLACES[place]);
                        let planned = plan_move(&graph, &MoveRequest {
                            from: train.at,
                            to: target,
                            target: PLACES[place].to_owned(),
                            facing: None,
                            kind: MoveKind::Drive,
                            reach: reach(),
                            speed_mm_per_s: LINE_SPEED_MM_PER_S,
                            dwell: Duration::ZERO,
                        }, &[], &PlanConfig::default());
                        if let Ok(mv) = planned {
                            let (n, _) = il.lock_move_prefix(loco, &mv, 0);
                            train.current = Some((mv, n));
                        }
                    }
                    (1, Some((mv, n))) => {
                        let (n, _) = il.lock_move_prefix(loco, &mv, n);
                        let eoa_mm = mv.end_of_authority_mm(n);
                        if eoa_mm > 0.0 {
                            let along_mm = (fraction * mv.stop_mm).min(eoa_mm);
                            il.release_behind(loco, along_mm - mv.reach.rear_mm);
                        }
                        train.current = Some((mv, n));
                    }
                    (2, Some((mv, n))) if n == mv.units.len() => {
                        il.arrive(loco, &mv);
                        train.at = mv.route.end;
                    }
                    (_, current) => train.current = current,
                }
                prop_assert!(il.find_conflict().is_none(), "{:?}", il.find_conflict());
            }
        }
    }
}
