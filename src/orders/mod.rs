//! Shunting orders (pure): the planner, the interlocking and the dispatcher.
//!
//! - [`plan`] turns a request ("loco 1: from arrival-2 to hump-1") into the moves of an order —
//!   routes, switch settings, a speed profile, stopping points and the wagons in the way —
//!   reversing on a stub when no route without reversing exists.
//! - [`interlocking`] locks what a move needs (track, switches in position, their fouling zones)
//!   and refuses a lock that conflicts with another locomotive's, saying whose and what.
//! - [`dispatcher`] runs the orders of every locomotive: it sends them to the bridges, grants and
//!   extends movement authority as the routes lock, releases behind the trains and records the
//!   stops.
//! - [`session`] is the controller's end of one locomotive's link session (the Noise handshake,
//!   the `Hello`, then the dispatcher's messages out and the statuses in) over any datagram
//!   transport.
//!
//! The model is ETCS-style automatic train operation: the trackside gives the journey and a
//! movement authority, the train supervises itself and never passes its end of authority.

pub mod dispatcher;
pub mod footprint;
pub mod interlocking;
pub mod plan;
pub mod session;

pub use dispatcher::{CancelError, Cancelled, DispatchError, Dispatcher, StopRecord};
pub use footprint::{FOULING_POINT_MM, LockItem, LockUnit, Part, Span, TrainReach};
pub use interlocking::{Conflict, Interlocking, SwitchState};
pub use plan::{
    MoveRequest, OrderRequest, Origin, ParkedWagon, PlanConfig, PlanError, PlannedMove,
    PlannedObstacle, PlannedOrder, PlannedSwitch, UnplannableMove, check_scenario, plan_move,
    plan_order, pulling_reach, scenario_request, standing_after, standing_units,
};

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
mod tests;
