//! The operator's commands to a running yard and the yard's answers: what the GUI sends over its
//! bounded channel (`gui::channel`) and what the backend (a simulated run, the live controller, a
//! replay) answers. The commands reach a run through its [`super::Observer`].

use crate::io::control_port::{OrderCommand, OrderReply};
use crate::measure::LocoId;
use crate::plan::{LegPosition, TrackPos};

/// What the operator asks of the backend.
#[derive(Clone, Debug, PartialEq)]
pub enum GuiCommand {
    /// Plan an order without dispatching it: the backend answers [`GuiReply::Preview`].
    Preview(OrderCommand),
    /// Plan, lock and dispatch an order: the backend answers [`GuiReply::Order`].
    Dispatch(OrderCommand),
    /// Cancel a locomotive's order under way: its bridge brakes to a stand at the service
    /// deceleration, and the route ahead of it is freed once it stands.
    Cancel(LocoId),
    /// Stop every locomotive now; the backend answers [`GuiReply::Estop`] per locomotive.
    EmergencyStop,
    /// Release the emergency stop: the locomotives wait for authority again.
    Release,
    /// Start (`true`) or stop (`false`) recording the run: the backend answers
    /// [`GuiReply::Recording`].
    Record(bool),
    /// Replay: go to this time on the recording's clock.
    Seek(crate::time::Timestamp),
    /// Replay: play at this speed (0 pauses).
    Speed(f64),
    /// Replay: one frame time on, and pause.
    Step,
}

/// What the backend answers.
#[derive(Clone, Debug, PartialEq)]
pub enum GuiReply {
    Preview {
        command: OrderCommand,
        preview: Result<OrderPreview, String>,
    },
    Order {
        command: OrderCommand,
        reply: OrderReply,
    },
    /// One locomotive's answer to the emergency stop: its bridge's acknowledgement, or why not.
    Estop {
        loco: LocoId,
        name: String,
        outcome: Result<(), String>,
        /// From the command to this answer, on the wall clock, ms.
        after_ms: f64,
    },
    /// The emergency stop was released.
    Released,
    /// The run is still preparing (the cameras' background training at start-up).
    Setup {
        what: String,
        done: usize,
        total: usize,
    },
    /// A cancel went through, or why not.
    Cancelled {
        loco: LocoId,
        outcome: Result<(), String>,
    },
    /// What became of a [`GuiCommand::Record`], or why it could not be done.
    Recording(Result<RecordingChange, String>),
}

/// A recording started or finished from the window, its file as the run names it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum RecordingChange {
    Started {
        file: String,
    },
    /// Written to its end: a replay reads it whole.
    Finished {
        file: String,
    },
}

/// An order as planned, before it is dispatched.
#[derive(Clone, Debug, PartialEq)]
pub struct OrderPreview {
    pub loco: LocoId,
    pub moves: Vec<MovePreview>,
    /// Why the interlocking would refuse it now (another locomotive's lock, named), if it would.
    pub conflict: Option<String>,
}

/// One move of a previewed order.
#[derive(Clone, Debug, PartialEq)]
pub struct MovePreview {
    pub target: String,
    pub length_mm: f64,
    /// The route as points on the track, from the start to the stop, every 50 mm or so.
    pub path: Vec<TrackPos>,
    /// The switches in driving order, with the leg each is set to.
    pub switches: Vec<(String, LegPosition)>,
    /// The permitted speed from each distance along the move, mm and mm/s.
    pub speed_profile: Vec<(f64, f64)>,
}
