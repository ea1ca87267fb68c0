//! What the views show, folded from the snapshots and replies as they come: the newest snapshot,
//! each system's recent fixes as trails, the event log, the emergency stop's acknowledgements and
//! the operator's orders. Pure: the app feeds it, the tests feed it.

use std::collections::{BTreeMap, VecDeque};
use std::sync::Arc;

use crate::io::control_port::OrderReply;
use crate::measure::{LocoId, SensorSystem};
use crate::runtime::RuntimeSnapshot;
use crate::runtime::snapshot::{FixMark, SnapshotDetail};
use crate::time::{Duration, Timestamp};

use super::{GuiReply, OrderPreview};
use crate::runtime::control::RecordingChange;

/// How long a system's fixes stay on the map as a trail.
pub const TRAIL: Duration = Duration::from_ms(3000);
/// The event log keeps this many lines.
pub const LOG_LINES: usize = 500;

/// The emergency stop as the operator sees it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EstopState {
    /// Pressed and not released.
    pub active: bool,
    /// Each locomotive's answer so far: its bridge's acknowledgement, or why not, and after how
    /// long (ms).
    pub answers: BTreeMap<LocoId, (String, Result<(), String>, f64)>,
}

impl EstopState {
    /// Whether every locomotive that answered acknowledged, and at least one did.
    pub fn all_acknowledged(&self) -> bool {
        !self.answers.is_empty() && self.answers.values().all(|(_, r, _)| r.is_ok())
    }
}

/// The yard as the views show it.
#[derive(Clone, Debug, Default)]
pub struct YardState {
    pub snapshot: Option<Arc<RuntimeSnapshot>>,
    /// The newest detail seen (a snapshot without one keeps the last).
    pub detail: Option<Arc<SnapshotDetail>>,
    /// Each system's fixes of the last [`TRAIL`], per locomotive, oldest first.
    pub trails: BTreeMap<(SensorSystem, LocoId), VecDeque<FixMark>>,
    /// The event log, oldest first, at most [`LOG_LINES`].
    pub log: VecDeque<(Timestamp, String)>,
    pub estop: EstopState,
    /// The latest preview the backend answered.
    pub preview: Option<Result<OrderPreview, String>>,
    /// The latest answer to a dispatch, in words.
    pub order_answer: Option<String>,
    /// The latest answer to the Record button, in words.
    pub recording_answer: Option<String>,
    /// What the run prepares before its first snapshot, and how far it has got.
    pub setup: Option<(String, usize, usize)>,
    /// How many snapshots the window has taken (the runtime publishes more when the window is slow).
    pub snapshots_seen: u64,
}

impl YardState {
    /// The time the views show.
    pub fn t(&self) -> Option<Timestamp> {
        self.snapshot.as_ref().map(|s| s.t)
    }

    /// Takes a newer snapshot. One from earlier than the last (a replay's seek back) starts the
    /// trails and the log afresh.
    pub fn take_snapshot(&mut self, snapshot: Arc<RuntimeSnapshot>) {
        if self.t().is_some_and(|t| snapshot.t < t) {
            self.trails.clear();
            self.log.clear();
        }
        self.snapshots_seen += 1;
        self.setup = None;
        if let Some(detail) = &snapshot.detail {
            for fix in &detail.fixes {
                self.trails
                    .entry((fix.sensor.system, fix.loco))
                    .or_default()
                    .push_back(*fix);
            }
            for line in &detail.events {
                self.log.push_back(line.clone());
            }
            while self.log.len() > LOG_LINES {
                self.log.pop_front();
            }
            self.detail = Some(Arc::clone(detail));
        }
        let horizon = snapshot.t - TRAIL;
        for trail in self.trails.values_mut() {
            while trail.front().is_some_and(|f| f.t_capture < horizon) {
                trail.pop_front();
            }
        }
        self.trails.retain(|_, trail| !trail.is_empty());
        self.snapshot = Some(snapshot);
    }

    /// Takes one of the backend's replies.
    pub fn take_reply(&mut self, reply: GuiReply) {
        match reply {
            GuiReply::Preview { preview, .. } => self.preview = Some(preview),
            GuiReply::Order { command, reply } => {
                self.order_answer = Some(match reply {
                    OrderReply::Accepted { order, moves } => format!(
                        "loco {} to {}: order {order} under way ({moves} move{})",
                        command.loco,
                        command.to,
                        if moves == 1 { "" } else { "s" }
                    ),
                    OrderReply::Refused { reason } => {
                        format!("loco {} to {}: refused: {reason}", command.loco, command.to)
                    }
                });
            }
            GuiReply::Estop {
                loco,
                name,
                outcome,
                after_ms,
            } => {
                self.estop.active = true;
                self.estop.answers.insert(loco, (name, outcome, after_ms));
            }
            GuiReply::Released => self.estop = EstopState::default(),
            GuiReply::Setup { what, done, total } => {
                if self.snapshot.is_none() {
                    self.setup = Some((what, done, total));
                }
            }
            GuiReply::Cancelled { loco, outcome } => {
                self.order_answer = Some(match outcome {
                    Ok(()) => format!(
                        "loco {}: order cancelled: braking to a stand, the route ahead is freed \
                         once it stands",
                        loco.0
                    ),
                    Err(reason) => format!("loco {}: not cancelled: {reason}", loco.0),
                });
            }
            GuiReply::Recording(change) => {
                self.recording_answer = Some(match change {
                    Ok(RecordingChange::Started { file }) => format!("started recording {file}"),
                    Ok(RecordingChange::Finished { file }) => format!("recorded {file}"),
                    Err(reason) => format!("recording: {reason}"),
                });
            }
        }
    }

    /// The operator pressed the emergency stop: shown as stopping until the answers come.
    pub fn estop_pressed(&mut self) {
        self.estop.active = true;
        self.estop.answers.clear();
    }
}
