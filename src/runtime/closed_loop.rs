//! The controller's side of the closed loop: the scenario's moves become shunting orders, the
//! dispatcher grants authority through the interlocking, and each locomotive's bridge is reached
//! over its own authenticated link.
//!
//! Every [`LINK_PERIOD`] the controller reads what each bridge said (its status, acknowledgements and
//! refusals), asks the dispatcher for orders and authority, sends them with a heartbeat, and plans a
//! locomotive's next move once it stands at the end of its last one. A move is planned from where
//! the controller believes the locomotive stands — its last route at the distance its status
//! reports — not from where the scenario meant it to stop, so stopping errors do not add up from move
//! to move. The simulated yard is told the route of every move it will see driven (the interlocking
//! has set the switches for it).

use std::collections::VecDeque;
use std::sync::Arc;

use firmware_bridge::ato::STANDSTILL_MM_PER_S;
use firmware_bridge::protocol::{
    AtoState, FromLoco, LocoStatus, MoveKind, PositionUpdate, Refusal, ToLoco,
};
use firmware_bridge::secure::Entropy;

use crate::fusion::FusedState;
use crate::fusion::odometry::StatusOdometry;
use crate::geom::YardPoint;
use crate::hardware::{CutSwitch, CuttableLink, LinkTransport, MemoryLink};
use crate::io::control_port::{OrderCommand, OrderReply};
use crate::io::tcp_transport::TcpTransport;
use crate::measure::{Cov2, LocoId, Measurement, MeasurementKind};
use crate::orders::session::{SessionError, SessionLink};
use crate::orders::{
    DispatchError, Dispatcher, MoveRequest, ParkedWagon, PlanConfig, PlannedMove, PlannedOrder,
    plan_move, pulling_reach, scenario_request, standing_after, standing_units,
};
use crate::plan::{Direction, TrackGraph, TrackPos};
use crate::runtime::control::{GuiCommand, GuiReply, MovePreview, OrderPreview};
use crate::runtime::snapshot::{ControlledLoco, ControllerView, LinkState, SnapshotDetail};
use crate::sim::{
    CONTROL_PERIOD, ExpectedMove, ResolvedMove, ResolvedScenario, SimYard, TruthSample, YardEvent,
    sim_link_key,
};
use crate::time::{Duration, Timestamp};

/// How often the controller talks to the bridges (20 Hz).
pub const LINK_PERIOD: Duration = Duration::from_ms(50);

/// A bridge not heard for longer than this shows its link as down (the bridge itself stops after
/// 300 ms without its controller).
pub const LINK_SILENCE: Duration = Duration::from_ms(500);

/// A message a bridge refused, as the run reports it.
#[derive(Clone, Debug, PartialEq)]
pub struct BridgeRefusal {
    pub t: Timestamp,
    pub loco: LocoId,
    pub reason: Refusal,
}

/// An order the dispatcher refused (another locomotive's route was in the way); the controller
/// asks again later.
#[derive(Clone, Debug, PartialEq)]
pub struct OrderRefusal {
    pub t: Timestamp,
    pub loco: LocoId,
    pub reason: String,
}

/// A message on a locomotive's link as the controller sent or received it, for the recording
/// (heartbeats are left out: they say nothing but the time).
#[derive(Clone, Debug, PartialEq)]
pub enum LinkMessage {
    Sent {
        t: Timestamp,
        loco: LocoId,
        message: ToLoco,
    },
    Received {
        t: Timestamp,
        loco: LocoId,
        message: FromLoco,
    },
}

/// A locomotive as the controller sees it.
struct Controlled {
    id: LocoId,
    name: String,
    length_mm: f64,
    link: SessionLink<Box<dyn LinkTransport + Send>>,
    /// The scenario's moves not yet ordered.
    pending: VecDeque<ResolvedMove>,
    /// Moves ordered so far.
    ordered: usize,
    /// Where it stands (or last stood) and which way its front faces.
    standing: TrackPos,
    facing: Direction,
    /// The move last ordered: its order id and plan.
    current: Option<(u32, PlannedMove)>,
    status: Option<LocoStatus>,
    /// The last order refusal, so a standing refusal is reported once.
    refused: Option<String>,
    /// The latest position fix, and whether it has gone to the bridge.
    fix: Option<PositionFix>,
    fix_sent: bool,
    /// The emergency stop sent and not yet answered: its sequence number and when it went.
    estop_sent: Option<(u32, Timestamp)>,
    /// When its bridge was last heard, and the longest it went unheard.
    heard: Option<Timestamp>,
    longest_silence: Duration,
}

impl Controlled {
    /// A move the dispatcher took as order `id`: the yard is told to expect it, and it is the
    /// locomotive's current move.
    fn ordered_move(&mut self, id: u32, planned: PlannedMove, exchange: &mut Exchange) {
        exchange.expected.push((
            self.id,
            ExpectedMove {
                order: id,
                move_index: 0,
                run_index: self.ordered,
                route: planned.route.clone(),
                heading: planned.heading,
                stop_mm: planned.stop_mm,
                target: planned.target.clone(),
            },
        ));
        self.ordered += 1;
        self.current = Some((id, planned));
        self.refused = None;
    }
}

/// A position fix of a locomotive, as the controller last had it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct PositionFix {
    pub(super) t_capture: Timestamp,
    pub(super) xy: YardPoint,
    pub(super) cov: Cov2,
}

impl PositionFix {
    /// A fused state as a fix: its tick, its position and its covariance.
    pub(super) fn fused(state: &FusedState) -> Self {
        Self {
            t_capture: state.t,
            xy: state.xy,
            cov: state.cov_xy,
        }
    }
}

/// The controller of the simulated run.
pub struct Controller {
    graph: Arc<TrackGraph>,
    dispatcher: Dispatcher,
    locos: Vec<Controlled>,
    wagons: Vec<ParkedWagon>,
    plan_config: PlanConfig,
    bridge_refusals: Vec<BridgeRefusal>,
    order_refusals: Vec<OrderRefusal>,
    /// The statuses' odometry, from the orders sent and the statuses received.
    status_odometry: StatusOdometry,
    /// The wheel encoders' speeds from the statuses received, not yet taken by fusion.
    odometry: Vec<Measurement>,
    /// The link messages not yet taken, when they are logged.
    link_log: Option<Vec<LinkMessage>>,
    /// The operator's commands not yet taken (they are taken at the next exchange).
    commands: Vec<GuiCommand>,
    /// The answers to the operator's commands, not yet taken.
    replies: Vec<GuiReply>,
}

/// What one exchange with the bridges produced for the rest of the run.
#[derive(Debug, Default)]
pub struct Exchange {
    /// Moves ordered now: the yard sets the track for them.
    pub expected: Vec<(LocoId, ExpectedMove)>,
    pub events: Vec<YardEvent>,
}

impl Controller {
    /// A controller for `scenario`'s locomotives, each reached over the transport `links` gives
    /// (the other end is its bridge), with the simulated link keys of `seed`.
    pub fn new(
        graph: Arc<TrackGraph>,
        scenario: &ResolvedScenario,
        seed: u64,
        mut links: impl FnMut(LocoId) -> Box<dyn LinkTransport + Send>,
    ) -> Result<Self, SessionError> {
        let mut dispatcher = Dispatcher::new(&graph);
        let mut locos = Vec::with_capacity(scenario.locos.len());
        for l in &scenario.locos {
            let id = l.spec.id;
            let reach = pulling_reach(l.spec.length_mm, 0.0);
            // Placing the locomotives where the scenario says cannot conflict: the scenario checks
            // they stand apart.
            let _ = dispatcher.place(
                id,
                &standing_units(&graph, l.start, Direction::Increasing, reach),
            );
            let entropy = Entropy::Seeded(seed ^ 0x636F_6E74 ^ u64::from(id.0));
            locos.push(Controlled {
                id,
                name: l.spec.name.clone(),
                length_mm: l.spec.length_mm,
                link: SessionLink::open(id, &sim_link_key(seed, id), entropy, links(id))?,
                pending: l.moves.iter().cloned().collect(),
                ordered: 0,
                standing: l.start,
                facing: Direction::Increasing,
                current: None,
                status: None,
                refused: None,
                fix: None,
                fix_sent: false,
                estop_sent: None,
                heard: None,
                longest_silence: Duration::ZERO,
            });
        }
        let wagons = scenario.wagons.iter().map(ParkedWagon::from).collect();
        Ok(Self {
            graph,
            dispatcher,
            locos,
            wagons,
            plan_config: PlanConfig::default(),
            bridge_refusals: Vec::new(),
            order_refusals: Vec::new(),
            status_odometry: StatusOdometry::new(),
            odometry: Vec::new(),
            link_log: None,
            commands: Vec::new(),
            replies: Vec::new(),
        })
    }

    /// Where each locomotive stands at the start and which way its front faces, for fusion.
    pub fn placements(&self) -> Vec<(LocoId, TrackPos, Direction)> {
        self.locos
            .iter()
            .map(|l| (l.id, l.standing, l.facing))
            .collect()
    }

    /// The odometry measurements of the statuses received since the last call.
    pub fn take_odometry(&mut self) -> Vec<Measurement> {
        std::mem::take(&mut self.odometry)
    }

    /// Keeps every link message from now on for [`Self::take_link_log`].
    pub fn log_links(&mut self) {
        self.link_log.get_or_insert_with(Vec::new);
    }

    /// The link messages since the last call, in the order they were sent and received.
    pub fn take_link_log(&mut self) -> Vec<LinkMessage> {
        self.link_log
            .as_mut()
            .map(std::mem::take)
            .unwrap_or_default()
    }

    /// One exchange at `now`: read the bridges, plan and dispatch, send.
    pub fn exchange(&mut self, now: Timestamp) -> Exchange {
        let mut exchange = Exchange::default();
        for loco in &mut self.locos {
            for message in loco.link.poll() {
                if let Some(heard) = loco.heard {
                    loco.longest_silence = loco.longest_silence.max(now - heard);
                }
                loco.heard = Some(now);
                if let Some(log) = self.link_log.as_mut() {
                    log.push(LinkMessage::Received {
                        t: now,
                        loco: loco.id,
                        message: message.clone(),
                    });
                }
                match message {
                    FromLoco::Status(status) => {
                        self.odometry
                            .push(self.status_odometry.received(loco.id, &status, now));
                        loco.status = Some(status);
                    }
                    FromLoco::Refused { seq, reason } => {
                        if let Some((_, sent)) = loco.estop_sent.take_if(|(s, _)| *s == seq) {
                            self.replies.push(estop_reply(
                                loco,
                                now - sent,
                                Err(reason.to_string()),
                            ));
                        }
                        self.bridge_refusals.push(BridgeRefusal {
                            t: now,
                            loco: loco.id,
                            reason,
                        });
                    }
                    FromLoco::Ack { seq } => {
                        if let Some((_, sent)) = loco.estop_sent.take_if(|(s, _)| *s == seq) {
                            self.replies.push(estop_reply(loco, now - sent, Ok(())));
                        }
                    }
                }
            }
        }
        for command in std::mem::take(&mut self.commands) {
            self.operate(command, now, &mut exchange);
        }
        for i in 0..self.locos.len() {
            self.order_next(i, now, &mut exchange);
        }
        let statuses: Vec<(LocoId, LocoStatus)> = self
            .locos
            .iter()
            .filter_map(|l| l.status.clone().map(|s| (l.id, s)))
            .collect();
        for (loco, message) in self.dispatcher.step(now, &statuses) {
            if let Some(i) = self.locos.iter().position(|l| l.id == loco) {
                self.send(i, now, message);
            }
        }
        for cancelled in self.dispatcher.take_cancelled() {
            // Where it stands, unless its bridge restarted (it keeps what it had locked).
            if let Some(loco) = self.locos.iter_mut().find(|l| l.id == cancelled.loco)
                && let Some((id, last)) = &loco.current
                && *id == cancelled.order
                && let Some(along_mm) = cancelled.along_mm
            {
                (loco.standing, loco.facing) = standing_after(&self.graph, last, along_mm);
            }
        }
        for i in 0..self.locos.len() {
            if let Some(update) = position_update_of(&self.graph, &self.locos[i]) {
                self.send(i, now, ToLoco::Position(update));
                self.locos[i].fix_sent = true;
            }
            self.send(i, now, ToLoco::Heartbeat { t_ns: now.t_ns });
        }
        exchange
    }

    /// Sends `message` to locomotive `i`'s bridge, and tells the odometry and the log.
    fn send(&mut self, i: usize, now: Timestamp, message: ToLoco) {
        let Some(loco) = self.locos.get_mut(i) else {
            return;
        };
        self.status_odometry.sent(loco.id, &message);
        if let Some(log) = self.link_log.as_mut()
            && !matches!(message, ToLoco::Heartbeat { .. })
        {
            log.push(LinkMessage::Sent {
                t: now,
                loco: loco.id,
                message: message.clone(),
            });
        }
        loco.link.send(message);
    }

    /// Takes one of the operator's commands; it is carried out at the next exchange.
    pub fn command(&mut self, command: GuiCommand) {
        self.commands.push(command);
    }

    /// The answers to the operator's commands since the last call.
    pub fn take_replies(&mut self) -> Vec<GuiReply> {
        std::mem::take(&mut self.replies)
    }

    /// Carries out one of the operator's commands at `now`.
    fn operate(&mut self, command: GuiCommand, now: Timestamp, exchange: &mut Exchange) {
        match command {
            GuiCommand::Preview(command) => {
                let preview = self.operator_move(&command).map(|(i, planned)| {
                    let conflict = planned
                        .units
                        .iter()
                        .find_map(|u| {
                            self.dispatcher
                                .interlocking()
                                .check(self.locos[i].id, u)
                                .err()
                        })
                        .map(|c| c.to_string());
                    OrderPreview {
                        loco: self.locos[i].id,
                        moves: vec![move_preview(&self.graph, &planned)],
                        conflict,
                    }
                });
                self.replies.push(GuiReply::Preview { command, preview });
            }
            GuiCommand::Dispatch(command) => {
                let reply = self.dispatch_operator(&command, exchange);
                self.replies.push(GuiReply::Order { command, reply });
            }
            GuiCommand::Cancel(loco) => {
                let outcome = self.dispatcher.cancel(loco).map(|_| ());
                if outcome.is_ok()
                    && let Some(l) = self.locos.iter_mut().find(|l| l.id == loco)
                {
                    // Under the operator's orders from now on, as after an operator's order.
                    l.pending.clear();
                }
                self.replies.push(GuiReply::Cancelled {
                    loco,
                    outcome: outcome.map_err(|e| e.to_string()),
                });
            }
            GuiCommand::EmergencyStop => {
                for i in 0..self.locos.len() {
                    let seq = self.locos[i].link.send(ToLoco::EmergencyStop {
                        reason: OPERATOR_STOP.to_owned(),
                    });
                    let loco = &mut self.locos[i];
                    match seq {
                        Some(seq) => loco.estop_sent = Some((seq, now)),
                        None => self.replies.push(estop_reply(
                            loco,
                            Duration::ZERO,
                            Err("its link is not up: the stop goes out when it is".to_owned()),
                        )),
                    }
                }
            }
            GuiCommand::Release => {
                for i in 0..self.locos.len() {
                    self.send(i, now, ToLoco::Resume);
                }
                self.replies.push(GuiReply::Released);
            }
            // The run records, not the controller; a replay's commands are the player's.
            GuiCommand::Record(_)
            | GuiCommand::Seek(_)
            | GuiCommand::Speed(_)
            | GuiCommand::Step => {}
        }
    }

    /// An operator's order planned as one move from where the locomotive stands (or from the
    /// place the command names); the locomotive's index and the move.
    fn operator_move(&self, command: &OrderCommand) -> Result<(usize, PlannedMove), String> {
        let Some(i) = self.locos.iter().position(|l| l.id.0 == command.loco) else {
            return Err(format!("there is no loco {} in this yard", command.loco));
        };
        let loco = &self.locos[i];
        let (mut from, mut facing) = (loco.standing, loco.facing);
        if let Some((id, last)) = &loco.current {
            // Arrived at the end of its move: its status says where, or (its bridge ended the
            // order since, a cancel crossing the arrival) the stop the dispatcher recorded.
            let arrived_mm = loco
                .status
                .as_ref()
                .filter(|s| s.state == AtoState::Arrived && s.order == Some(*id))
                .map(|s| s.along_mm)
                .or_else(|| {
                    self.dispatcher
                        .stops()
                        .iter()
                        .rev()
                        .find(|s| s.loco == loco.id && s.order == *id)
                        .map(|s| s.along_mm)
                });
            if let Some(along_mm) = arrived_mm {
                (from, facing) = standing_after(&self.graph, last, along_mm);
            }
        }
        if !command.from.is_empty() {
            from = self
                .graph
                .locate(&command.from)
                .map_err(|e| e.to_string())?
                .pos;
        }
        let to = self.graph.locate(&command.to).map_err(|e| e.to_string())?;
        let request = MoveRequest {
            from,
            to: to.pos,
            target: command.to.clone(),
            facing: Some(facing),
            kind: if command.couple {
                MoveKind::Couple
            } else {
                MoveKind::Drive
            },
            reach: pulling_reach(loco.length_mm, 0.0),
            speed_mm_per_s: command.speed_mm_per_s,
            dwell: Duration::ZERO,
        };
        plan_move(&self.graph, &request, &self.wagons, &self.plan_config)
            .map(|planned| (i, planned))
            .map_err(|e| e.to_string())
    }

    /// Plans and dispatches an operator's order; the locomotive's scenario moves not yet ordered
    /// are dropped (it is under the operator's orders from now on).
    fn dispatch_operator(&mut self, command: &OrderCommand, exchange: &mut Exchange) -> OrderReply {
        let (i, planned) = match self.operator_move(command) {
            Ok(planned) => planned,
            Err(reason) => return OrderReply::Refused { reason },
        };
        let loco = &mut self.locos[i];
        let order = PlannedOrder {
            loco: loco.id,
            moves: vec![planned.clone()],
        };
        match self.dispatcher.request(order) {
            Ok(id) => {
                if let Some((id, last)) = &loco.current
                    && let Some(status) = loco.status.as_ref().filter(|s| s.order == Some(*id))
                {
                    (loco.standing, loco.facing) =
                        standing_after(&self.graph, last, status.along_mm);
                }
                loco.pending.clear();
                loco.ordered_move(id, planned, exchange);
                OrderReply::Accepted {
                    order: id,
                    moves: 1,
                }
            }
            Err(e) => OrderReply::Refused {
                reason: e.to_string(),
            },
        }
    }

    /// A position fix of a locomotive (its two hedges combined, or a camera's fix): the newest
    /// goes to its bridge at the next exchange, which checks it against its dead reckoning.
    ///
    /// Until the fused state exists this is the controller's estimate: the latest fix, projected
    /// onto the route the locomotive runs.
    pub fn observe(&mut self, measurement: &Measurement) {
        let MeasurementKind::Fix2d { xy, cov } = measurement.kind else {
            return;
        };
        if let Some(loco) = self.locos.iter_mut().find(|l| l.id == measurement.loco)
            && loco.fix.is_none_or(|f| f.t_capture < measurement.t_capture)
        {
            loco.fix = Some(PositionFix {
                t_capture: measurement.t_capture,
                xy,
                cov,
            });
            loco.fix_sent = false;
        }
    }

    /// The fused state of a locomotive: the newest goes to its bridge at the next exchange, as a
    /// fix with the state's along-track covariance.
    pub fn observe_fused(&mut self, state: &FusedState) {
        if let Some(loco) = self.locos.iter_mut().find(|l| l.id == state.loco)
            && loco.fix.is_none_or(|f| f.t_capture < state.t)
        {
            loco.fix = Some(PositionFix::fused(state));
            loco.fix_sent = false;
        }
    }

    /// Whether every scenario move has been ordered and run.
    pub fn is_done(&self) -> bool {
        self.locos
            .iter()
            .all(|l| l.pending.is_empty() && self.dispatcher.is_idle(l.id))
    }

    /// Every locomotive with moves left or an order under way, and what it waits for: its next
    /// order, refused (the reason is among the refusals), or its bridge's state.
    pub fn waiting(&self) -> Vec<(LocoId, String)> {
        self.locos
            .iter()
            .filter(|l| !l.pending.is_empty() || !self.dispatcher.is_idle(l.id))
            .map(|l| {
                let reason = match (&l.refused, &l.status) {
                    (Some(_), _) => "its next order stays refused".to_owned(),
                    (None, Some(status)) => match status.state {
                        AtoState::WaitingForAuthority => format!(
                            "it waits for movement authority at {:.0} mm along order {}",
                            status.along_mm,
                            status.order.unwrap_or_default()
                        ),
                        AtoState::Stopping(cause) => format!("its bridge stopped it: {cause}"),
                        state => format!("its bridge stands {state} with moves left"),
                    },
                    (None, None) => "its bridge has not reported".to_owned(),
                };
                (l.id, reason)
            })
            .collect()
    }

    /// The latest status of every locomotive that has reported, sorted by id.
    pub fn statuses(&self) -> Vec<LocoStatus> {
        self.locos.iter().filter_map(|l| l.status.clone()).collect()
    }

    pub fn dispatcher(&self) -> &Dispatcher {
        &self.dispatcher
    }

    /// The switches, locks, locomotives and wagons of a snapshot's detail at `now`.
    pub fn detail(&self, now: Timestamp, detail: &mut SnapshotDetail) {
        let view = ControllerView {
            graph: &self.graph,
            dispatcher: &self.dispatcher,
            wagons: &self.wagons,
        };
        view.detail(
            self.locos.iter().map(|l| ControlledLoco {
                loco: l.id,
                name: &l.name,
                length_mm: l.length_mm,
                status: l.status.as_ref(),
                link: match l.heard {
                    None => LinkState::Connecting,
                    Some(heard) if now - heard > LINK_SILENCE => LinkState::Down,
                    Some(_) => LinkState::Up,
                },
                round_trip: None,
                longest_silence: l.heard.map_or(l.longest_silence, |heard| {
                    l.longest_silence.max(now - heard)
                }),
            }),
            detail,
        );
    }

    pub fn bridge_refusals(&self) -> &[BridgeRefusal] {
        &self.bridge_refusals
    }

    pub fn order_refusals(&self) -> &[OrderRefusal] {
        &self.order_refusals
    }

    /// Orders locomotive `i`'s next scenario move once it stands at the end of its last one.
    fn order_next(&mut self, i: usize, now: Timestamp, exchange: &mut Exchange) {
        let loco = &mut self.locos[i];
        if loco.pending.is_empty() || !self.dispatcher.is_idle(loco.id) {
            return;
        }
        if let Some((id, last)) = &loco.current {
            let Some(status) = loco.status.as_ref().filter(|s| {
                // The bridge takes a new order at a stand, once its speed estimate settles.
                s.state == AtoState::Arrived
                    && s.order == Some(*id)
                    && s.speed_mm_per_s <= STANDSTILL_MM_PER_S
            }) else {
                return;
            };
            (loco.standing, loco.facing) = standing_after(&self.graph, last, status.along_mm);
        }
        let Some(next) = loco.pending.front() else {
            return;
        };
        let request = scenario_request(loco.length_mm, loco.standing, loco.facing, next);
        let planned = match plan_move(&self.graph, &request, &self.wagons, &self.plan_config) {
            Ok(planned) => planned,
            Err(e) => {
                exchange.events.push(YardEvent::Stuck {
                    t: now,
                    loco: loco.id,
                    move_index: loco.ordered,
                    target: next.spec.to.clone(),
                    reason: e.to_string(),
                });
                loco.pending.clear();
                return;
            }
        };
        let order = PlannedOrder {
            loco: loco.id,
            moves: vec![planned.clone()],
        };
        match self.dispatcher.request(order) {
            Ok(id) => {
                loco.pending.pop_front();
                loco.ordered_move(id, planned, exchange);
            }
            Err(DispatchError::Busy { .. }) => {}
            Err(e) => {
                let reason = e.to_string();
                if loco.refused.as_ref() != Some(&reason) {
                    self.order_refusals.push(OrderRefusal {
                        t: now,
                        loco: loco.id,
                        reason: reason.clone(),
                    });
                    loco.refused = Some(reason);
                }
            }
        }
    }
}

/// The reason an operator's emergency stop gives the bridges.
const OPERATOR_STOP: &str = "the operator's emergency stop";

/// A locomotive's answer to the operator's emergency stop.
fn estop_reply(loco: &Controlled, after: Duration, outcome: Result<(), String>) -> GuiReply {
    GuiReply::Estop {
        loco: loco.id,
        name: loco.name.clone(),
        outcome,
        after_ms: after.as_secs_f64() * 1e3,
    }
}

/// A planned move as the order form previews it.
pub fn move_preview(graph: &TrackGraph, planned: &PlannedMove) -> MovePreview {
    let length = planned.route.length_mm;
    let count = (length / 50.0).ceil().max(1.0) as usize;
    MovePreview {
        target: planned.target.clone(),
        length_mm: planned.stop_mm,
        path: (0..=count)
            .map(|k| {
                planned
                    .route
                    .pos_at(graph, length * k as f64 / count as f64)
                    .pos
            })
            .collect(),
        switches: planned
            .switches
            .iter()
            .map(|s| (graph.switch(s.switch).name.clone(), s.leg))
            .collect(),
        speed_profile: planned
            .speed_profile
            .iter()
            .map(|s| (s.from_mm, s.limit_mm_per_s))
            .collect(),
    }
}

/// The position update for `loco`'s bridge from its newest fix, if there is a fix it has not had
/// and a move under way to place it on: the distance along the move's route, with the fix's
/// standard deviation along the track.
fn position_update_of(graph: &TrackGraph, loco: &Controlled) -> Option<PositionUpdate> {
    if loco.fix_sent {
        return None;
    }
    let fix = loco.fix?;
    let (order, planned) = loco.current.as_ref()?;
    position_update(graph, &fix, *order, 0, planned, loco.status.as_ref()?)
}

/// The position update for a bridge whose `status` shows it running move `move_index`
/// (`planned`) of order `order`: `fix` placed on the move's route, with its standard deviation
/// along the track. `None` while the bridge runs another order or is not under way.
pub(super) fn position_update(
    graph: &TrackGraph,
    fix: &PositionFix,
    order: u32,
    move_index: u32,
    planned: &PlannedMove,
    status: &LocoStatus,
) -> Option<PositionUpdate> {
    if status.order != Some(order) {
        return None;
    }
    if !matches!(
        status.state,
        AtoState::Driving | AtoState::Arrived | AtoState::WaitingForAuthority
    ) {
        return None;
    }
    let (along_mm, _) = planned.route.project(graph, fix.xy);
    let heading = graph
        .pose_at(planned.route.pos_at(graph, along_mm).pos)
        .heading_rad;
    let (c, s) = (heading.cos(), heading.sin());
    let along_var = c * c * fix.cov.xx_mm2 + 2.0 * c * s * fix.cov.xy_mm2 + s * s * fix.cov.yy_mm2;
    Some(PositionUpdate {
        order,
        move_index,
        t_ns: fix.t_capture.t_ns,
        along_mm,
        speed_mm_per_s: status.speed_mm_per_s,
        sigma_mm: along_var.max(0.0).sqrt(),
    })
}

/// A locomotive's link cut at an instant: from then on nothing passes either way.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinkCut {
    pub loco: LocoId,
    pub at: Timestamp,
}

/// The simulated yard and its controller, stepped together by virtual time: the default run's
/// closed loop, over in-memory links.
pub struct ClosedLoop {
    controller: Controller,
    yard: SimYard,
    cut: CutSwitch,
    link_cut: Option<LinkCut>,
    next_exchange: Timestamp,
    /// The last instant a locomotive moved or an order was accepted.
    last_progress: Timestamp,
    /// How long nothing may happen, moves left, before the run counts as stuck for good.
    stall_after: Duration,
}

/// How long a run may stand still with moves left before it counts as stuck for good, beyond the
/// scenario's longest dwell: the dispatcher retries a refused order every exchange and the
/// bridges ask for authority as they wait, so a minute without either moving anything is a yard
/// that will not move again.
pub const STALL_AFTER: Duration = Duration::from_ms(60_000);

/// What carries each locomotive's link in a simulated run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum SimLinks {
    /// In-memory links stepped with the virtual clock: the default run, reproducible bit for bit.
    #[default]
    Memory,
    /// A real TCP connection on the loopback interface per locomotive (`--realtime`).
    TcpLoopback,
}

/// Why a closed loop could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum ClosedLoopError {
    #[error(transparent)]
    Session(#[from] SessionError),
    #[error("a loopback TCP connection for {loco}'s link: {source}")]
    Loopback {
        loco: LocoId,
        #[source]
        source: std::io::Error,
    },
}

type Transport = Box<dyn LinkTransport + Send>;

impl ClosedLoop {
    /// `scenario` on `graph` at its start over in-memory links; with `link_cut`, that locomotive's
    /// link dies then.
    pub fn new(
        graph: Arc<TrackGraph>,
        scenario: &ResolvedScenario,
        seed: u64,
        link_cut: Option<LinkCut>,
    ) -> Result<Self, ClosedLoopError> {
        Self::with_links(graph, scenario, seed, link_cut, SimLinks::Memory)
    }

    /// As [`ClosedLoop::new`], the links carried by `links`.
    pub fn with_links(
        graph: Arc<TrackGraph>,
        scenario: &ResolvedScenario,
        seed: u64,
        link_cut: Option<LinkCut>,
        links: SimLinks,
    ) -> Result<Self, ClosedLoopError> {
        let cut = CutSwitch::default();
        let mut pairs: Vec<(LocoId, Transport, Transport)> = Vec::new();
        for l in &scenario.locos {
            let loco = l.spec.id;
            let (controller_end, loco_end): (Transport, Transport) = match links {
                SimLinks::Memory => {
                    let (a, b) = MemoryLink::pair();
                    (Box::new(a), Box::new(b))
                }
                SimLinks::TcpLoopback => {
                    let (a, b) = TcpTransport::loopback_pair()
                        .map_err(|source| ClosedLoopError::Loopback { loco, source })?;
                    (Box::new(a), Box::new(b))
                }
            };
            let controller_end: Transport = match link_cut {
                Some(c) if c.loco == loco => {
                    Box::new(CuttableLink::new(controller_end, cut.clone()))
                }
                _ => controller_end,
            };
            pairs.push((loco, controller_end, loco_end));
        }
        let mut controller_ends = Vec::new();
        let mut loco_ends = Vec::new();
        for (loco, c, l) in pairs {
            controller_ends.push((loco, c));
            loco_ends.push((loco, l));
        }
        let take = |ends: &mut Vec<(LocoId, Transport)>, loco: LocoId| -> Transport {
            match ends.iter().position(|(l, _)| *l == loco) {
                Some(i) => ends.swap_remove(i).1,
                // Every locomotive of the scenario has both ends; an unpaired one hears nothing.
                None => Box::new(MemoryLink::pair().0),
            }
        };
        let controller = Controller::new(Arc::clone(&graph), scenario, seed, |loco| {
            take(&mut controller_ends, loco)
        })?;
        let yard = SimYard::new(graph, scenario, seed, |loco| take(&mut loco_ends, loco));
        let longest_dwell_s = scenario
            .locos
            .iter()
            .flat_map(|l| &l.moves)
            .map(|m| m.spec.dwell_s)
            .fold(0.0, f64::max);
        Ok(Self {
            controller,
            yard,
            cut,
            link_cut,
            next_exchange: Timestamp::ZERO,
            last_progress: Timestamp::ZERO,
            stall_after: STALL_AFTER + Duration::from_secs_f64(longest_dwell_s),
        })
    }

    /// Advances to `t` (in whole control periods), the controller talking to the bridges every
    /// [`LINK_PERIOD`]; returns what happened, in time order.
    pub fn advance_to(&mut self, t: Timestamp, truth: &mut Vec<TruthSample>) -> Vec<YardEvent> {
        let mut events = Vec::new();
        while self.yard.now() + CONTROL_PERIOD <= t {
            if self.yard.now() >= self.next_exchange {
                if self.link_cut.is_some_and(|c| self.yard.now() >= c.at) {
                    self.cut.cut();
                }
                let exchange = self.controller.exchange(self.yard.now());
                if !exchange.expected.is_empty() {
                    self.last_progress = self.yard.now();
                }
                for (loco, expected) in exchange.expected {
                    self.yard.expect_move(loco, expected);
                }
                events.extend(exchange.events);
                self.next_exchange = self.next_exchange + LINK_PERIOD;
            }
            events.extend(self.yard.advance_to(self.next_exchange.min(t), truth));
            if !self.yard.all_standing() {
                self.last_progress = self.yard.now();
            }
        }
        events
    }

    /// When the yard has stood still for [`STALL_AFTER`] (plus the longest dwell) with moves
    /// left: what each locomotive with work left waits for. `None` while the run can go on.
    pub fn stalled(&self) -> Option<Vec<(LocoId, String)>> {
        if self.is_finished() || self.now() - self.last_progress < self.stall_after {
            return None;
        }
        Some(self.controller.waiting())
    }

    /// Whether every move has been ordered and run, and every locomotive stands.
    pub fn is_finished(&self) -> bool {
        self.controller.is_done() && self.yard.all_standing()
    }

    pub fn now(&self) -> Timestamp {
        self.yard.now()
    }

    /// A position fix for the controller to pass on (see [`Controller::observe`]).
    pub fn observe(&mut self, measurement: &Measurement) {
        self.controller.observe(measurement);
    }

    /// A fused state for the controller to pass on (see [`Controller::observe_fused`]).
    pub fn observe_fused(&mut self, state: &FusedState) {
        self.controller.observe_fused(state);
    }

    pub fn controller_mut(&mut self) -> &mut Controller {
        &mut self.controller
    }

    pub fn truth_now(&self) -> Vec<TruthSample> {
        self.yard.truth_now()
    }

    pub fn yard(&self) -> &SimYard {
        &self.yard
    }

    pub fn controller(&self) -> &Controller {
        &self.controller
    }
}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
mod tests {
    use super::*;
    use crate::plan::builtin_layout;
    use crate::sim::{BUILTIN_SCENARIOS, Scenario};

    pub(crate) fn closed_loop(name: &str, seed: u64) -> ClosedLoop {
        let (_, text) = BUILTIN_SCENARIOS.iter().find(|(n, _)| *n == name).unwrap();
        let scenario = Scenario::parse(name, text).unwrap();
        let graph = Arc::new(builtin_layout(&scenario.layout).unwrap().unwrap());
        let resolved = scenario.resolve(&graph).unwrap();
        ClosedLoop::new(graph, &resolved, seed, None).unwrap()
    }

    /// Runs `sim` to its end (at most `limit_s`), returning the truth and events.
    pub(crate) fn run_to_end(
        sim: &mut ClosedLoop,
        limit_s: f64,
    ) -> (Vec<TruthSample>, Vec<YardEvent>) {
        let mut truth = Vec::new();
        let mut events = Vec::new();
        let limit = Timestamp::from_secs_f64(limit_s);
        while !sim.is_finished() && sim.now() < limit {
            let next = sim.now() + LINK_PERIOD;
            events.extend(sim.advance_to(next, &mut truth));
        }
        (truth, events)
    }

    fn stops(events: &[YardEvent]) -> Vec<&crate::sim::TrueStop> {
        events
            .iter()
            .filter_map(|e| match e {
                YardEvent::Stopped(s) => Some(s),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn the_default_shunting_sequence_runs_in_closed_loop_to_every_stopping_point() {
        let mut sim = closed_loop("default", 1);
        let (truth, events) = run_to_end(&mut sim, 600.0);
        assert!(sim.is_finished(), "{:?}", sim.controller().statuses());
        let stops = stops(&events);
        assert_eq!(stops.len(), 6, "{events:?}");
        for stop in &stops {
            assert!(stop.error_mm.abs() <= 10.0, "{stop:?}");
            assert!(stop.eoa_margin_mm > 0.0, "{stop:?}");
        }
        // The order of loco 1's stops is the scenario's.
        let loco1: Vec<_> = stops
            .iter()
            .filter(|s| s.loco == LocoId(1))
            .map(|s| s.target.as_str())
            .collect();
        assert_eq!(
            loco1,
            [
                "dead-end-stop",
                "hump-1-end",
                "dead-end-stop",
                "arrival-2-stop"
            ]
        );
        assert!(
            truth
                .iter()
                .all(|t| t.speed_mm_per_s <= 350.0 && t.xy.is_finite())
        );
        // Nothing refused by the dispatcher, no fail-safe stops.
        assert!(sim.controller().order_refusals().is_empty());
        assert!(
            !events
                .iter()
                .any(|e| matches!(e, YardEvent::FailSafe { .. })),
            "{events:?}"
        );
    }

    #[test]
    fn positions_move_continuously_across_moves_and_reversals() {
        let mut sim = closed_loop("default", 5);
        let (truth, _) = run_to_end(&mut sim, 600.0);
        for loco in [LocoId(1), LocoId(2)] {
            let own: Vec<_> = truth.iter().filter(|t| t.loco == loco).collect();
            for pair in own.windows(2) {
                let step = pair[0].xy.distance_to(pair[1].xy);
                // 350 mm/s for 10 ms is 3.5 mm; allow for the chord of a curve.
                assert!(step <= 3.6, "{step} mm at {:?}", pair[1].t);
            }
        }
    }

    #[test]
    fn a_link_cut_mid_move_brings_the_locomotive_to_a_stand_within_its_braking_distance() {
        let (_, text) = BUILTIN_SCENARIOS
            .iter()
            .find(|(n, _)| *n == "default")
            .unwrap();
        let scenario = Scenario::parse("default", text).unwrap();
        let graph = Arc::new(builtin_layout(&scenario.layout).unwrap().unwrap());
        let resolved = scenario.resolve(&graph).unwrap();
        let spec = resolved.locos[0].spec.clone();
        // Ten seconds in, loco 1 runs through the harp's switches at their 200 mm/s.
        let cut_at = Timestamp::from_secs_f64(10.0);
        let cut = LinkCut {
            loco: spec.id,
            at: cut_at,
        };
        let mut sim = ClosedLoop::new(Arc::clone(&graph), &resolved, 1, Some(cut)).unwrap();
        let mut truth = Vec::new();
        let events = sim.advance_to(Timestamp::from_secs_f64(30.0), &mut truth);
        let own: Vec<_> = truth.iter().filter(|t| t.loco == spec.id).collect();
        let at_cut = own.iter().find(|t| t.t >= cut_at).unwrap();
        assert!(at_cut.speed_mm_per_s > 150.0, "{at_cut:?}");
        let last = own.last().unwrap();
        assert!(!last.moving, "{last:?}");
        let v = at_cut.speed_mm_per_s;
        let b = spec.service_decel_mm_per_s2;
        // The watchdog's 300 ms at speed, then the service brake through the motor's lag (which
        // acts as if the brake came on one time constant late).
        let allowed_mm = v * v / (2.0 * b) + v * (0.3 + crate::sim::plant::MOTOR_LAG_S) + 5.0;
        let ran_mm = last.odometer_mm - at_cut.odometer_mm;
        assert!(
            ran_mm <= allowed_mm,
            "ran {ran_mm:.1} mm, allowed {allowed_mm:.1} mm"
        );
        assert!(
            ran_mm >= v * 0.3,
            "stopped before the watchdog ran out: {ran_mm:.1} mm"
        );
        assert!(
            events.iter().any(|e| matches!(
                e,
                YardEvent::FailSafe {
                    loco,
                    state: AtoState::Stopping(firmware_bridge::protocol::StopCause::LinkSilent),
                    ..
                } if *loco == spec.id
            )),
            "{events:?}"
        );
        // The other locomotive carries on: its first move ends at its stopping point.
        assert!(events.iter().any(|e| matches!(
            e,
            YardEvent::Stopped(s) if s.loco == LocoId(2)
        )));
    }

    /// A fix of `sample`'s locomotive where `sample` says it is, captured then.
    fn fix_at(sample: &TruthSample, sigma_mm: f64) -> Measurement {
        Measurement {
            loco: sample.loco,
            sensor: crate::measure::SensorId {
                system: crate::measure::SensorSystem::Marvelmind,
                instance: 0,
            },
            t_capture: sample.t,
            t_arrival: sample.t,
            kind: MeasurementKind::Fix2d {
                xy: sample.xy,
                cov: Cov2::isotropic(sigma_mm),
            },
        }
    }

    #[test]
    fn positions_that_agree_are_checked_without_a_stop_and_one_that_disagrees_stops_the_locomotive()
    {
        let mut sim = closed_loop("default", 2);
        let mut truth = Vec::new();
        let mut events = Vec::new();
        // Every 50 ms each locomotive's true position, 60 ms late, as fixes with σ = 5 mm.
        while sim.now() < Timestamp::from_secs_f64(12.0) {
            let next = sim.now() + LINK_PERIOD;
            events.extend(sim.advance_to(next, &mut truth));
            let late = sim.now() - Duration::from_ms(60);
            for sample in truth.iter().rev().filter(|t| t.t == late) {
                sim.observe(&fix_at(sample, 5.0));
            }
        }
        assert!(
            !events
                .iter()
                .any(|e| matches!(e, YardEvent::FailSafe { .. })),
            "{events:?}"
        );
        assert!(sim.controller().bridge_refusals().is_empty());
        // Now a fix of loco 1 where it was a second ago: some 200 mm behind its dead reckoning.
        let second_ago = sim.now() - Duration::from_ms(1000);
        let stale = *truth
            .iter()
            .find(|t| t.loco == LocoId(1) && t.t == second_ago)
            .unwrap();
        let mut moved = stale;
        moved.t = sim.now();
        sim.observe(&fix_at(&moved, 5.0));
        let until = sim.now() + Duration::from_ms(3000);
        while sim.now() < until {
            let next = sim.now() + LINK_PERIOD;
            events.extend(sim.advance_to(next, &mut truth));
        }
        let stopped =
            AtoState::Stopping(firmware_bridge::protocol::StopCause::PositionDisagreement);
        assert!(
            events.iter().any(|e| matches!(
                e,
                YardEvent::FailSafe { loco, state, .. } if *loco == LocoId(1) && *state == stopped
            )),
            "{events:?}"
        );
        let status = sim
            .controller()
            .statuses()
            .into_iter()
            .find(|s| s.loco == 1)
            .unwrap();
        assert_eq!(status.state, stopped);
        assert!(status.faults.iter().any(|f| matches!(
            f,
            firmware_bridge::protocol::Fault::PositionDisagreement { difference_mm } if difference_mm.abs() > 100.0
        )), "{status:?}");
        let last = truth.iter().rev().find(|t| t.loco == LocoId(1)).unwrap();
        assert!(!last.moving, "{last:?}");
    }

    #[test]
    fn a_run_is_reproducible_bit_for_bit() {
        let run = |seed| {
            let mut sim = closed_loop("tiny-switch", seed);
            run_to_end(&mut sim, 300.0)
        };
        let (a, ea) = run(7);
        let (b, eb) = run(7);
        assert_eq!(a, b);
        assert_eq!(ea, eb);
        let (c, _) = run(8);
        assert_ne!(a, c);
    }
}
