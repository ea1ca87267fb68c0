//! The lab operator's application (`yardmaster gui`): the yard live, the cameras, orders, the
//! emergency stop, health, comparison and replay.
//!
//! The runtime runs on its own threads exactly as headless. The GUI reads its snapshots through a
//! [`channel::SnapshotSlot`] (the newest wins; the lock is held only to swap a pointer, never across
//! a frame) and sends [`GuiCommand`]s over a bounded channel; the backend answers with
//! [`GuiReply`]s. Views are functions of a snapshot plus UI state: no IO and no clock in them, so
//! they are tested without a window (tests/integration/gui.rs, egui_kittest).

pub mod app;
pub mod channel;
pub mod comparison;
pub mod replay;
pub mod state;
pub mod views;

pub use app::{GuiSource, YardmasterApp};
pub use channel::{GuiLink, RuntimeLink, SnapshotSlot, gui_link};

pub use crate::runtime::control::{GuiCommand, GuiReply, MovePreview, OrderPreview};
