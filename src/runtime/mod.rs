//! The wiring: sources → detectors → fusion → dispatcher → sinks, in timestamp order.
//!
//! The runtime owns the clock (virtual for simulation and replay, monotonic for live runs) and hands
//! it to the io adapters. Its state is observable: an [`Observer`] sees a [`RuntimeSnapshot`] every
//! [`SNAPSHOT_PERIOD`] and every event as it happens, which is how the progress bar, and later the
//! GUI, attach.

pub mod calibration;
pub mod camera;
pub mod camera_bench;
pub mod capture;
pub mod closed_loop;
pub mod control;
pub mod health;
#[cfg(feature = "gui")]
pub mod lab_gui;
pub mod live;
pub mod live_cameras;
pub mod live_sensors;
pub mod recording;
mod simulated;
pub mod snapshot;

pub use closed_loop::{ClosedLoop, ClosedLoopError, LinkCut, SimLinks};
pub use simulated::{RecordingPlace, RunError, SimRun, SimRunOptions, run_simulated};
pub use snapshot::{RuntimeSnapshot, SnapshotDetail};

use crate::sim::YardEvent;
use crate::time::Duration;

/// How often observers are shown the runtime's state.
pub const SNAPSHOT_PERIOD: Duration = Duration::from_ms(100);

/// Something that watches a run: a progress bar, a GUI, a test.
pub trait Observer {
    /// A step of the set-up before the run's time 0 (the cameras' background training at 4K takes
    /// seconds), so that a long start is not silent.
    fn setup(&mut self, _step: &SetupStep) {}
    fn snapshot(&mut self, _snapshot: &RuntimeSnapshot) {}
    /// Whether the snapshots should carry the yard in full ([`SnapshotDetail`]), as a GUI needs;
    /// building it costs a little at every snapshot, so only an observer that shows it asks.
    fn wants_detail(&self) -> bool {
        false
    }
    fn event(&mut self, _event: &YardEvent) {}
    /// The operator's commands since the last call (a GUI's orders, emergency stop, …); a run
    /// takes them at each step.
    fn commands(&mut self) -> Vec<control::GuiCommand> {
        Vec::new()
    }
    /// The run's answer to one of [`Self::commands`].
    fn answer(&mut self, _reply: control::GuiReply) {}
}

/// What the run is preparing, and how far it has got: `done` of `total`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SetupStep {
    pub what: &'static str,
    pub done: usize,
    pub total: usize,
}

/// An observer that watches nothing.
#[derive(Clone, Copy, Debug, Default)]
pub struct Unobserved;

impl Observer for Unobserved {}
