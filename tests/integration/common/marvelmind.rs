//! The Marvelmind modem for the live tests: the emulator (`sim::marvelmind::Emulator`) of the test
//! field's world streaming one standing locomotive's hedges, written at the wall clock's pace into
//! a pseudo-terminal that the lab's `[marvelmind] port` names.
//!
//! The emulator's random faults are turned off (no ranging noise, wrong air temperature,
//! reflections, shadowing, jumps or latency jitter): what is left of the fixes' error is the
//! installation's own, the system's map of its beacons, which the committed registration
//! (calibration/sim/marvelmind.toml) was fitted to.

#![allow(dead_code, reason = "not every test file uses every helper")]

use std::io::Write;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration as StdDuration;

use serialport::{SerialPort, TTYPort};
use yardmaster::geom::YardPoint;
use yardmaster::measure::LocoId;
use yardmaster::plan::{TrackGraph, TrackPos};
use yardmaster::sim::marvelmind::{Emulator, SimHedge};
use yardmaster::sim::{BUILTIN_WORLDS, TruthSample, World};
use yardmaster::time::{Clock, MonotonicClock, NS_PER_MS, Timestamp};

/// The emulator's truth step (its IMU-fused stream's period).
const TRUTH_STEP_MS: i64 = 10;

/// The test field's simulated world.
pub fn test_field_world() -> World {
    let (_, text) = BUILTIN_WORLDS
        .iter()
        .find(|(n, _)| *n == "test-field")
        .unwrap_or_else(|| panic!("no built-in world test-field"));
    World::parse("test-field", text).unwrap_or_else(|e| panic!("{e}"))
}

/// Loco 1 standing at `place` of the test field under the emulated modem, its hedges 11 and 12 as
/// lab.example.toml mounts them (130 mm either side of its reference point, 150 mm up): the
/// modem, the plan, and where it stands.
pub fn loco_1_standing_at(place: &str) -> (StandingModem, Arc<TrackGraph>, TrackPos) {
    let graph = Arc::new(
        yardmaster::plan::parse_layout(
            "test-field.toml",
            include_str!("../../../layout/test-field.toml"),
        )
        .unwrap_or_else(|e| panic!("{e}")),
    );
    let pos = graph.locate(place).unwrap_or_else(|e| panic!("{e}")).pos;
    let modem = StandingModem::new(
        Arc::clone(&graph),
        LocoId(1),
        pos,
        &[(11, 130.0), (12, -130.0)],
        150.0,
    );
    (modem, graph, pos)
}

/// The emulated modem of one standing locomotive.
pub struct StandingModem {
    emulator: Emulator,
    graph: Arc<TrackGraph>,
    loco: LocoId,
    pos: TrackPos,
    before: TruthSample,
}

impl StandingModem {
    /// `loco` standing at `pos` on `graph`, its hedges `(address, along_mm)` on its roof at
    /// `height_mm`.
    pub fn new(
        graph: Arc<TrackGraph>,
        loco: LocoId,
        pos: TrackPos,
        hedges: &[(u8, f64)],
        height_mm: f64,
    ) -> Self {
        let world = test_field_world();
        let config = world.marvelmind.emulator.without_faults();
        let hedges = hedges
            .iter()
            .map(|&(address, along_mm)| SimHedge {
                loco,
                address,
                along_mm,
                across_mm: 0.0,
                height_mm,
            })
            .collect();
        let emulator = Emulator::new(
            config,
            world.marvelmind.frame,
            world.beacons.clone(),
            hedges,
            graph.room().clone(),
            1,
        );
        let before = TruthSample::standing(&graph, loco, pos, Timestamp::ZERO);
        Self {
            emulator,
            graph,
            loco,
            pos,
            before,
        }
    }

    /// Where the locomotive's reference point truly stands.
    pub fn xy(&self) -> YardPoint {
        self.before.xy
    }

    /// The bytes that have arrived by `t` on the emulator's clock since the last call.
    pub fn bytes_until(&mut self, t: Timestamp) -> Vec<u8> {
        let step = TRUTH_STEP_MS * NS_PER_MS;
        while self.before.t.t_ns + step <= t.t_ns {
            let next = Timestamp::from_ns(self.before.t.t_ns + step);
            let after = TruthSample::standing(&self.graph, self.loco, self.pos, next);
            self.emulator.step(
                std::slice::from_ref(&self.before),
                std::slice::from_ref(&after),
            );
            self.before = after;
        }
        self.emulator
            .drain_arrived(t)
            .into_iter()
            .flat_map(|c| c.bytes)
            .collect()
    }
}

/// A pseudo-terminal whose slave end only the reader opens (by path): the master and the slave's
/// path.
pub fn modem_pty() -> (TTYPort, String) {
    let (master, slave) = TTYPort::pair().unwrap_or_else(|e| panic!("no pty pair: {e}"));
    let name = slave
        .name()
        .unwrap_or_else(|| panic!("the pty's slave end has no name"));
    drop(slave);
    (master, name)
}

/// The modem streaming into a pty's master at the wall clock's pace, on a thread of its own.
pub struct Streaming {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<u64>>,
}

impl Streaming {
    /// Starts writing `modem`'s bytes into `master` as they arrive, the emulator's t = 0 now.
    pub fn start(mut modem: StandingModem, mut master: TTYPort) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let stopping = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("modem".to_owned())
            .spawn(move || {
                let clock = MonotonicClock::start();
                let mut written = 0u64;
                while !stopping.load(Ordering::Relaxed) {
                    let bytes = modem.bytes_until(clock.now());
                    if !bytes.is_empty() && master.write_all(&bytes).is_ok() {
                        let _ = master.flush();
                        written += bytes.len() as u64;
                    }
                    std::thread::sleep(StdDuration::from_millis(5));
                }
                written
            })
            .unwrap_or_else(|e| panic!("cannot start the modem thread: {e}"));
        Self {
            stop,
            thread: Some(thread),
        }
    }

    /// Stops streaming; the bytes written.
    pub fn stop(mut self) -> u64 {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().map_or(0, |t| {
            t.join()
                .unwrap_or_else(|_| panic!("the modem thread panicked"))
        })
    }
}
