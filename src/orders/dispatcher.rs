//! The dispatcher: runs every locomotive's order against the interlocking.
//!
//! A locomotive's whole planned order goes to its bridge as one wire [`Order`] (the bridge refuses
//! a new order while moving, and runs the moves in index order, each once it has authority), so
//! the dispatcher's only lever during the order is the movement authority:
//! - a request is accepted only if the order's first move locks completely — otherwise it is
//!   refused with the conflict (which locomotive, which edge or switch);
//! - each later move locks progressively once the previous move's dwell has passed: unit by unit
//!   in the order the train's front needs them, up to the first that conflicts (say behind
//!   another locomotive's route), and its authority reaches as far as the locks do;
//! - the authority grows as more locks are taken, never shrinks, and is sent again if the
//!   locomotive's status shows it did not get it;
//! - from each status the units behind the train's rear are released, and a status saying
//!   Arrived records the stop ([`StopRecord`]) and leaves the train holding what it stands on;
//! - a cancelled order ([`Dispatcher::cancel`]) gets no more authority; its bridge brakes to a
//!   stand and ends it, and the first status naming no order, standing, frees what lies beyond
//!   the train's front and the overlap ([`Cancelled`] says where it stood).
//!
//! Orders are sent again until a status names them (or they are cancelled), and cancels until a
//! status shows the order over, at most every [`RESEND_AFTER_MS`].

use std::collections::BTreeMap;

use firmware_bridge::ato::STANDSTILL_MM_PER_S;
use firmware_bridge::protocol::{AtoState, LocoStatus, MovementAuthority, Order, ToLoco};

use super::footprint::LockUnit;
use super::interlocking::{Conflict, Interlocking};
use super::plan::{AUTHORITY_OVERLAP_MM, PlannedMove, PlannedOrder};
use crate::measure::LocoId;
use crate::plan::TrackGraph;
use crate::time::{Duration, Timestamp};

/// How long an order or an authority goes unconfirmed by the locomotive's status before it is sent
/// again, ms: a few status periods at the runtime's 20 Hz.
pub const RESEND_AFTER_MS: i64 = 500;

/// Authority growth below this is not worth a message, mm.
const EOA_STEP_MM: f64 = 0.5;

/// A completed stop, for the run report.
#[derive(Clone, Debug, PartialEq)]
pub struct StopRecord {
    pub loco: LocoId,
    pub order: u32,
    pub move_index: u32,
    /// The move's target.
    pub target: String,
    /// When the status said Arrived.
    pub t: Timestamp,
    /// Where the locomotive stands, mm along the move's route (its status's dead reckoning).
    pub along_mm: f64,
    /// Where it was to stop.
    pub stop_mm: f64,
    /// The end of authority it supervised.
    pub eoa_mm: f64,
}

impl StopRecord {
    /// Signed stopping error, mm: positive beyond the stopping point.
    pub fn error_mm(&self) -> f64 {
        self.along_mm - self.stop_mm
    }

    /// Distance left to the end of authority, mm.
    pub fn eoa_margin_mm(&self) -> f64 {
        self.eoa_mm - self.along_mm
    }
}

/// Where a cancelled order's train came to a stand.
#[derive(Clone, Debug, PartialEq)]
pub struct Cancelled {
    pub loco: LocoId,
    pub order: u32,
    /// The move it stood on, by index in the order.
    pub move_index: usize,
    /// Where it stands, mm along that move (0 when the move had not started); `None` when its
    /// encoder count went back since the order was last named (its Arduino restarted): the train
    /// then keeps every unit it had locked.
    pub along_mm: Option<f64>,
    pub t: Timestamp,
}

/// Why a cancel is not taken.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CancelError {
    #[error("{loco} has no order under way to cancel")]
    NothingToCancel { loco: LocoId },
}

/// Why a request is not accepted.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum DispatchError {
    #[error("{loco} is still running order {order}")]
    Busy { loco: LocoId, order: u32 },
    #[error("the order for {loco} has no moves")]
    Empty { loco: LocoId },
    #[error("the order for {loco} is refused: {conflict}")]
    Refused {
        loco: LocoId,
        #[source]
        conflict: Conflict,
    },
    #[error("the order for {loco} is inconsistent: {reason}")]
    BadOrder { loco: LocoId, reason: String },
}

/// One locomotive's order under way.
#[derive(Clone, Debug)]
struct Job {
    order: PlannedOrder,
    wire: Order,
    order_sent_at: Option<Timestamp>,
    /// The move being run (or waited for); `moves.len()` when done.
    current: usize,
    /// How many of the current move's units are locked.
    locked: usize,
    granted_eoa_mm: Option<f64>,
    authority_sent_at: Option<Timestamp>,
    /// When the previous move arrived.
    arrived_at: Option<Timestamp>,
    /// The first move may not start before this (the previous order's last dwell).
    not_before: Option<Timestamp>,
    blocked_by: Option<Conflict>,
    /// The current move's start on the locomotive's odometer, from the latest status naming the
    /// current move (or, after an arrival, where it arrived): where a cancelled train stands once
    /// its status names no order. `None` until a status named the order.
    move_origin: Option<MoveOrigin>,
    /// Set once the operator cancelled the order.
    cancel: Option<CancelState>,
}

/// Where a move started on the locomotive's odometer, and the encoder's count when last seen (a
/// count that went back is a restart, and the odometer means nothing any more).
#[derive(Clone, Copy, Debug)]
struct MoveOrigin {
    move_index: usize,
    odometer_mm: f64,
    encoder_ticks: u64,
}

#[derive(Clone, Copy, Debug)]
struct CancelState {
    /// When the cancel was last sent.
    sent_at: Option<Timestamp>,
}

impl Job {
    fn is_done(&self) -> bool {
        self.current >= self.order.moves.len()
    }

    fn may_start_current(&self, now: Timestamp) -> bool {
        let ready_at = match self.current.checked_sub(1) {
            None => self.not_before,
            Some(previous) => self
                .arrived_at
                .zip(self.order.moves.get(previous))
                .map(|(t, m)| t + m.dwell),
        };
        ready_at.is_none_or(|t| now >= t)
    }
}

/// Runs the orders of all locomotives.
#[derive(Clone, Debug)]
pub struct Dispatcher {
    interlocking: Interlocking,
    jobs: BTreeMap<LocoId, Job>,
    next_order_id: u32,
    stops: Vec<StopRecord>,
    cancelled: Vec<Cancelled>,
}

impl Dispatcher {
    /// No orders yet, for the plan `graph`.
    pub fn new(graph: &TrackGraph) -> Self {
        Self {
            interlocking: Interlocking::new(graph),
            jobs: BTreeMap::new(),
            next_order_id: 1,
            stops: Vec::new(),
            cancelled: Vec::new(),
        }
    }

    /// Places a standing locomotive (see [`super::plan::standing_units`]) before its first order.
    pub fn place(&mut self, loco: LocoId, units: &[LockUnit]) -> Result<(), Conflict> {
        self.interlocking.stand(loco, units)
    }

    /// Accepts an order if its first move locks now; returns the order's wire id.
    pub fn request(&mut self, order: PlannedOrder) -> Result<u32, DispatchError> {
        let loco = order.loco;
        if let Some(job) = self.jobs.get(&loco).filter(|j| !j.is_done()) {
            return Err(DispatchError::Busy {
                loco,
                order: job.wire.id,
            });
        }
        let Some(first) = order.moves.first() else {
            return Err(DispatchError::Empty { loco });
        };
        let id = self.next_order_id;
        let wire = order.to_wire(id);
        wire.check()
            .map_err(|reason| DispatchError::BadOrder { loco, reason })?;
        self.interlocking
            .lock_route(loco, first)
            .map_err(|conflict| DispatchError::Refused { loco, conflict })?;
        let not_before = self.jobs.get(&loco).and_then(|previous| {
            previous
                .arrived_at
                .zip(previous.order.moves.last())
                .map(|(t, m)| t + m.dwell)
        });
        let locked = first.units.len();
        self.next_order_id = self.next_order_id.wrapping_add(1);
        self.jobs.insert(
            loco,
            Job {
                order,
                wire,
                order_sent_at: None,
                current: 0,
                locked,
                granted_eoa_mm: None,
                authority_sent_at: None,
                arrived_at: None,
                not_before,
                blocked_by: None,
                move_origin: None,
                cancel: None,
            },
        );
        Ok(id)
    }

    /// Cancels `loco`'s order under way: no more authority is granted, [`ToLoco::Cancel`] goes
    /// out at the next [`Dispatcher::step`] (and again until the bridge's status shows the order
    /// ended), and once it stands what lies ahead of its front is freed. Returns the order's id.
    pub fn cancel(&mut self, loco: LocoId) -> Result<u32, CancelError> {
        let job = self
            .jobs
            .get_mut(&loco)
            .filter(|j| !j.is_done())
            .ok_or(CancelError::NothingToCancel { loco })?;
        job.cancel.get_or_insert(CancelState { sent_at: None });
        job.blocked_by = None;
        Ok(job.wire.id)
    }

    /// The cancelled orders whose trains have come to a stand since the last call.
    pub fn take_cancelled(&mut self) -> Vec<Cancelled> {
        std::mem::take(&mut self.cancelled)
    }

    /// One dispatcher cycle: reads the locomotives' latest statuses, releases behind the trains,
    /// records arrivals, takes more locks and returns the orders and authorities to send.
    pub fn step(
        &mut self,
        now: Timestamp,
        statuses: &[(LocoId, LocoStatus)],
    ) -> Vec<(LocoId, ToLoco)> {
        let resend_after = Duration::from_ms(RESEND_AFTER_MS);
        let mut out = Vec::new();
        // First every train's progress, so that what one releases is free for all in this cycle.
        for (&loco, job) in &mut self.jobs {
            if let Some(status) = latest_status(statuses, loco, job) {
                // Of the current move only: after an arrival the next move's origin is where it
                // arrived (set there) until a status names the next move.
                if status
                    .move_index
                    .is_some_and(|k| usize::try_from(k).is_ok_and(|k| k == job.current))
                {
                    job.move_origin = Some(MoveOrigin {
                        move_index: job.current,
                        odometer_mm: status.odometer_mm - status.along_mm,
                        encoder_ticks: status.encoder_ticks,
                    });
                }
                follow_progress(
                    &mut self.interlocking,
                    &mut self.stops,
                    loco,
                    job,
                    now,
                    status,
                );
            }
            if let Some(cancelled) = end_cancelled(&mut self.interlocking, loco, job, now, statuses)
            {
                self.cancelled.push(cancelled);
            }
        }
        for (&loco, job) in &mut self.jobs {
            if job.is_done() {
                continue;
            }
            if let Some(cancel) = job.cancel.as_mut() {
                if cancel.sent_at.is_none_or(|t| now - t >= resend_after) {
                    cancel.sent_at = Some(now);
                    out.push((loco, ToLoco::Cancel { order: job.wire.id }));
                }
                continue;
            }
            let Some(status) = latest_status(statuses, loco, job) else {
                if job.order_sent_at.is_none_or(|t| now - t >= resend_after) {
                    out.push((loco, ToLoco::Order(job.wire.clone())));
                    job.order_sent_at = Some(now);
                }
                continue;
            };
            if !job.may_start_current(now) {
                continue;
            }
            if let Some(message) = extend_authority(&mut self.interlocking, loco, job, now, status)
            {
                out.push((loco, message));
            }
        }
        out
    }

    /// The stops recorded so far, in the order they happened.
    pub fn stops(&self) -> &[StopRecord] {
        &self.stops
    }

    /// The locks, and the switch positions ([`super::SwitchState`]) for fusion.
    pub fn interlocking(&self) -> &Interlocking {
        &self.interlocking
    }

    /// Whether `loco` has no order under way.
    pub fn is_idle(&self, loco: LocoId) -> bool {
        self.jobs.get(&loco).is_none_or(Job::is_done)
    }

    /// Whether `loco`'s order is cancelled and its train not yet reported standing.
    pub fn is_cancelling(&self, loco: LocoId) -> bool {
        self.jobs
            .get(&loco)
            .is_some_and(|j| j.cancel.is_some() && !j.is_done())
    }

    /// Why `loco`'s current move cannot be given more authority, if something is in the way.
    pub fn waiting_for(&self, loco: LocoId) -> Option<&Conflict> {
        self.jobs.get(&loco).and_then(|j| j.blocked_by.as_ref())
    }

    /// The move `loco` runs or waits for: its order's wire id, its index and the move.
    pub fn current_move(&self, loco: LocoId) -> Option<(u32, u32, &PlannedMove)> {
        let job = self.jobs.get(&loco)?;
        let mv = job.order.moves.get(job.current)?;
        Some((job.wire.id, u32::try_from(job.current).ok()?, mv))
    }

    /// The authority granted on `loco`'s current move, mm along it.
    pub fn granted_eoa_mm(&self, loco: LocoId) -> Option<f64> {
        self.jobs.get(&loco).and_then(|j| j.granted_eoa_mm)
    }
}

/// The latest status of `loco` that names its current order.
fn latest_status<'s>(
    statuses: &'s [(LocoId, LocoStatus)],
    loco: LocoId,
    job: &Job,
) -> Option<&'s LocoStatus> {
    statuses
        .iter()
        .rev()
        .find(|(l, s)| *l == loco && s.order == Some(job.wire.id))
        .map(|(_, s)| s)
}

/// Releases behind the train and, on arrival, records the stop and moves on to the next move.
fn follow_progress(
    interlocking: &mut Interlocking,
    stops: &mut Vec<StopRecord>,
    loco: LocoId,
    job: &mut Job,
    now: Timestamp,
    status: &LocoStatus,
) {
    let running = status
        .move_index
        .is_some_and(|k| usize::try_from(k).is_ok_and(|k| k == job.current));
    if !running || job.granted_eoa_mm.is_none() {
        return;
    }
    let Some(mv) = job.order.moves.get(job.current) else {
        return;
    };
    interlocking.release_behind(loco, status.along_mm - mv.reach.rear_mm);
    if status.state != AtoState::Arrived {
        return;
    }
    stops.push(StopRecord {
        loco,
        order: job.wire.id,
        move_index: status.move_index.unwrap_or_default(),
        target: mv.target.clone(),
        t: now,
        along_mm: status.along_mm,
        stop_mm: mv.stop_mm,
        eoa_mm: status.eoa_mm,
    });
    interlocking.arrive(loco, mv);
    job.arrived_at = Some(now);
    job.current += 1;
    job.move_origin = Some(MoveOrigin {
        move_index: job.current,
        odometer_mm: status.odometer_mm,
        encoder_ticks: status.encoder_ticks,
    });
    job.locked = 0;
    job.granted_eoa_mm = None;
    job.authority_sent_at = None;
    job.blocked_by = None;
}

/// A cancelled job whose bridge ended the order (its newest status names no order and stands,
/// after the cancel went out): frees what lies beyond the train's front and the overlap and behind
/// its rear, and ends the job. Before any status named the order no authority was granted: the
/// train stands at the current move's start, and any status not naming the order ends it. An
/// encoder count that went back (its Arduino restarted) says nothing of where it stands: it keeps
/// everything.
fn end_cancelled(
    interlocking: &mut Interlocking,
    loco: LocoId,
    job: &mut Job,
    now: Timestamp,
    statuses: &[(LocoId, LocoStatus)],
) -> Option<Cancelled> {
    job.cancel.filter(|c| c.sent_at.is_some())?;
    let (_, status) = statuses.iter().rev().find(|(l, _)| *l == loco)?;
    let standing = status.state == AtoState::Idle && status.speed_mm_per_s <= STANDSTILL_MM_PER_S;
    // Never named, the order got no authority: whatever the bridge says of another order (it may
    // have refused this one, or never received it), the train is where the order found it.
    let never_named = job.move_origin.is_none();
    if job.is_done() || status.order == Some(job.wire.id) || !(standing || never_named) {
        return None;
    }
    let mv = job.order.moves.get(job.current)?;
    let along_mm = match job.move_origin {
        Some(o) if o.encoder_ticks > status.encoder_ticks => None,
        Some(o) if o.move_index == job.current => Some(status.odometer_mm - o.odometer_mm),
        _ => Some(0.0),
    };
    match along_mm {
        Some(along_mm) => {
            interlocking.release_behind(loco, along_mm - mv.reach.rear_mm);
            interlocking.halt(loco, along_mm + mv.reach.front_mm + AUTHORITY_OVERLAP_MM);
        }
        None => interlocking.halt(loco, f64::INFINITY),
    }
    let cancelled = Cancelled {
        loco,
        order: job.wire.id,
        move_index: job.current,
        along_mm,
        t: now,
    };
    job.current = job.order.moves.len();
    job.arrived_at = None;
    job.granted_eoa_mm = None;
    Some(cancelled)
}

/// Takes more locks for the current move; the authority to send, if it grew or was lost.
fn extend_authority(
    interlocking: &mut Interlocking,
    loco: LocoId,
    job: &mut Job,
    now: Timestamp,
    status: &LocoStatus,
) -> Option<ToLoco> {
    let mv = job.order.moves.get(job.current)?;
    let move_index = u32::try_from(job.current).ok()?;
    let (locked, conflict) = interlocking.lock_move_prefix(loco, mv, job.locked);
    job.locked = locked;
    job.blocked_by = conflict;
    let eoa_mm = mv.end_of_authority_mm(locked);
    let grown = eoa_mm > 0.0
        && job
            .granted_eoa_mm
            .is_none_or(|granted| eoa_mm > granted + EOA_STEP_MM);
    let lost = job.granted_eoa_mm.is_some_and(|granted| {
        status.move_index == Some(move_index)
            && status.eoa_mm + EOA_STEP_MM < granted
            && job
                .authority_sent_at
                .is_none_or(|t| now - t >= Duration::from_ms(RESEND_AFTER_MS))
    });
    if !grown && !lost {
        return None;
    }
    let eoa_mm = if grown {
        eoa_mm
    } else {
        job.granted_eoa_mm.unwrap_or(eoa_mm)
    };
    job.granted_eoa_mm = Some(eoa_mm);
    job.authority_sent_at = Some(now);
    Some(ToLoco::Authority(MovementAuthority {
        order: job.wire.id,
        move_index,
        eoa_mm,
    }))
}
