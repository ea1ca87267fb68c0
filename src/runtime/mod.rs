//! The wiring: sources → detectors → fusion → dispatcher → sinks, in timestamp order.
//!
//! The runtime owns the clock (virtual for simulation and replay, monotonic for live runs) and hands
//! it to the io adapters. Its state is observable: an [`Observer`] sees a [`RuntimeSnapshot`] every
//! [`SNAPSHOT_PERIOD`] and every event as it happens, which is how the progress bar, and later the
//! GUI, attach.

pub mod calibration;
pub mod camera;
pub mod camera_bench;
pub mod closed_loop;
pub mod live;
pub mod live_sensors;
pub mod recording;
mod simulated;

pub use closed_loop::{ClosedLoop, ClosedLoopError, LinkCut, SimLinks};
pub use simulated::{RunError, SimRun, SimRunOptions, run_simulated};

use crate::sim::{TruthSample, YardEvent};
use crate::time::{Duration, Timestamp};

/// How often observers are shown the runtime's state.
pub const SNAPSHOT_PERIOD: Duration = Duration::from_ms(100);

/// The runtime's state at one instant, as observers see it.
#[derive(Clone, Debug, PartialEq)]
pub struct RuntimeSnapshot {
    pub t: Timestamp,
    /// The run stops here at the latest.
    pub end: Timestamp,
    pub moves_total: usize,
    pub moves_completed: usize,
    /// Ground truth of every locomotive (simulation only), sorted by id.
    pub truth: Vec<TruthSample>,
    /// The latest status each locomotive's bridge reported, sorted by id.
    pub bridges: Vec<firmware_bridge::protocol::LocoStatus>,
}

/// Something that watches a run: a progress bar, a GUI, a test.
pub trait Observer {
    /// A step of the set-up before the run's time 0 (the cameras' background training at 4K takes
    /// seconds), so that a long start is not silent.
    fn setup(&mut self, _step: &SetupStep) {}
    fn snapshot(&mut self, _snapshot: &RuntimeSnapshot) {}
    fn event(&mut self, _event: &YardEvent) {}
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
