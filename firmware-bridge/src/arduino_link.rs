//! The bridge's link to its motor and encoder Arduino, and the emergency brake that ends every
//! supervision.
//!
//! On the Pi the link is a serial port kept open by a reader thread ([`crate::serial`]: reopened
//! with back-off after an unplug) and written by a writer thread from a bounded queue of the
//! ticks' commands (a full queue drops a command; the next tick repeats it). In tests it is an
//! in-memory pair ([`ArduinoLink::in_memory`]).
//!
//! The emergency brake (`X`) is never left to the queue when supervision ends:
//! - **every open** of the port, the first and each after an outage, writes `X` and drains it
//!   (`tcdrain`) before any queued command may follow, so an Arduino that kept an old demand
//!   through a bridge restart or an unplug stops first and the ATO decides afresh;
//! - **shutdown** ([`ArduinoLink::brake_and_close`]): the writer stops and its queue is discarded,
//!   then the shutdown itself writes `X` and drains the port, retrying — reopening the port if it
//!   must — until [`SHUTDOWN_BRAKE_DEADLINE`], saying loudly what failed; only then are the reader
//!   and the port closed;
//! - **a link dropped without its shutdown** (the serve loop panicked and unwound, its task was
//!   aborted) brakes the same way from `Drop`, within [`UNWIND_BRAKE_DEADLINE`];
//! - **a write that fails** closes the port and has the reader reopen it (so, brake first).
//!
//! The last line is the Arduino's own: with no command for
//! [`crate::arduino::ARDUINO_COMMAND_TIMEOUT_MS`] its firmware brakes by itself (the simulated
//! Arduino models it), which covers a bridge killed outright or a Pi that lost power.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration as StdDuration;

use serialport::SerialPort;
use tokio::sync::mpsc;

use crate::arduino::{MotorCommand, encode_line};
use crate::clock::MonotonicClock;
use crate::config::ArduinoConfig;
use crate::serial::{PortOwner, PortSettings, Verdict, keep_port, sleep_unless_stopped};
use tracing::{error, info, warn};

use crate::logging::LIFECYCLE;

/// How long the shutdown keeps trying to deliver the emergency brake.
pub const SHUTDOWN_BRAKE_DEADLINE: StdDuration = StdDuration::from_secs(2);
/// How long a link dropped without its shutdown (a panic unwinding) tries to brake.
pub const UNWIND_BRAKE_DEADLINE: StdDuration = StdDuration::from_millis(500);
/// Pause between two attempts to deliver the brake.
const BRAKE_RETRY: StdDuration = StdDuration::from_millis(10);
/// Chunks from the Arduino queued for the node at most; further ones are dropped and counted.
const ARDUINO_QUEUE: usize = 1024;
/// Commands queued for the Arduino at most; further ones are dropped (the next tick repeats).
const COMMAND_QUEUE: usize = 64;
/// How long a serial write (and its drain) may take: a few lines at 115200 Bd take well under a
/// millisecond.
const SERIAL_WRITE_TIMEOUT: StdDuration = StdDuration::from_millis(50);

/// What the Arduino's side reports.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ArduinoEvent {
    /// The port is open (first time, or again after an outage), and braked.
    Connected { device: String },
    /// Bytes read from it.
    Bytes(Vec<u8>),
    /// The port failed or cannot be opened; the reader keeps trying.
    Outage { reason: String },
}

/// Delays injected into the serial threads, to force their interleavings in tests.
#[derive(Clone, Copy, Debug, Default)]
pub struct SerialDelays {
    /// Before the writer writes each queued command.
    pub before_write: StdDuration,
    /// After the reader has read each chunk, before it hands it on.
    pub after_read: StdDuration,
}

/// The emergency brake could not be delivered before the deadline.
#[derive(Debug, thiserror::Error)]
#[error(
    "the emergency brake did not reach the Arduino on {port} in {attempts} attempts over {deadline_ms} ms: {reason}"
)]
pub struct BrakeNotDelivered {
    pub port: String,
    pub attempts: u32,
    pub deadline_ms: u128,
    pub reason: String,
}

/// The bridge's end of the Arduino link: events from it, bytes to it.
pub struct ArduinoLink {
    events: mpsc::Receiver<ArduinoEvent>,
    sink: ArduinoSink,
}

/// The writing side of an [`ArduinoLink`].
pub struct ArduinoSink {
    /// `None` once the link is closed.
    commands: Option<mpsc::Sender<Vec<u8>>>,
    /// The serial threads; `None` for an in-memory link.
    serial: Option<SerialThreads>,
    /// Whether the shutdown's brake has run (else `Drop` brakes).
    closed: bool,
}

/// The far end of an in-memory Arduino link, for tests and simulations: play the Arduino. Keep
/// reading `commands` until it ends: on shutdown the bridge waits for room for its brake.
pub struct FakeArduino {
    /// Send what the Arduino "reads out" (`T` and `F` lines as [`ArduinoEvent::Bytes`]).
    pub events: mpsc::Sender<ArduinoEvent>,
    /// What the bridge wrote to the Arduino, a tick's bytes at a time.
    pub commands: mpsc::Receiver<Vec<u8>>,
}

impl ArduinoLink {
    /// An in-memory link and its far end.
    pub fn in_memory() -> (ArduinoLink, FakeArduino) {
        let (event_tx, events) = mpsc::channel(ARDUINO_QUEUE);
        let (commands, command_rx) = mpsc::channel(COMMAND_QUEUE);
        let sink = ArduinoSink {
            commands: Some(commands),
            serial: None,
            closed: false,
        };
        let fake = FakeArduino {
            events: event_tx,
            commands: command_rx,
        };
        (ArduinoLink { events, sink }, fake)
    }

    /// The serial port `config.port`, read and written on threads of their own, reopened after
    /// an outage with back-off, braked on every open.
    pub fn serial(config: &ArduinoConfig) -> std::io::Result<ArduinoLink> {
        Self::serial_with(config, SerialDelays::default())
    }

    /// As [`ArduinoLink::serial`], with `delays` injected into the serial threads.
    pub fn serial_with(
        config: &ArduinoConfig,
        delays: SerialDelays,
    ) -> std::io::Result<ArduinoLink> {
        let (event_tx, events) = mpsc::channel(ARDUINO_QUEUE);
        let (commands, command_rx) = mpsc::channel(COMMAND_QUEUE);
        let settings = PortSettings::new(config.port.clone(), config.baud);
        let shared = Arc::new(SerialShared {
            settings,
            delays,
            stop: AtomicBool::new(false),
            closing: AtomicBool::new(false),
            reopen: Mutex::new(None),
            dropped: AtomicU64::new(0),
            port: Mutex::new(None),
        });
        let mut owner = ReaderOwner {
            events: event_tx,
            shared: Arc::clone(&shared),
        };
        let reader_shared = Arc::clone(&shared);
        let reader = std::thread::Builder::new()
            .name("arduino-reader".to_owned())
            .spawn(move || keep_port(&reader_shared.settings, &reader_shared.stop, &mut owner))?;
        let writer_shared = Arc::clone(&shared);
        let writer = std::thread::Builder::new()
            .name("arduino-writer".to_owned())
            .spawn(move || write_commands(command_rx, &writer_shared))?;
        let sink = ArduinoSink {
            commands: Some(commands),
            serial: Some(SerialThreads {
                shared,
                reader: Some(reader),
                writer: Some(writer),
            }),
            closed: false,
        };
        Ok(ArduinoLink { events, sink })
    }

    /// Arduino chunks dropped because the node fell behind (serial links only).
    pub fn dropped_chunks(&self) -> u64 {
        self.sink.dropped_chunks()
    }

    /// The link's two halves: what the Arduino reports, and the sink for commands.
    pub fn split(self) -> (mpsc::Receiver<ArduinoEvent>, ArduinoSink) {
        (self.events, self.sink)
    }
}

impl ArduinoSink {
    /// Queues `bytes` for the Arduino; dropped when the queue is full (the next tick repeats).
    pub fn send(&self, bytes: Vec<u8>) {
        if let Some(commands) = &self.commands
            && !bytes.is_empty()
        {
            // A full queue or a stopped writer loses one tick's command; the next one follows.
            let _ = commands.try_send(bytes);
        }
    }

    /// Arduino chunks dropped because the node fell behind (serial links only).
    pub fn dropped_chunks(&self) -> u64 {
        self.serial
            .as_ref()
            .map_or(0, |s| s.shared.dropped.load(Ordering::Relaxed))
    }

    /// Ends supervision: discards the queued commands, delivers the emergency brake (written and
    /// drained, retried until `deadline`), then closes the port and stops the serial threads.
    /// Blocks: run it off the async runtime.
    pub fn brake_and_close(mut self, deadline: StdDuration) -> Result<u32, BrakeNotDelivered> {
        self.closed = true;
        self.close(deadline, Delivery::Wait)
    }

    fn close(
        &mut self,
        deadline: StdDuration,
        delivery: Delivery,
    ) -> Result<u32, BrakeNotDelivered> {
        let commands = self.commands.take();
        let Some(serial) = self.serial.as_mut() else {
            return brake_in_memory(commands, delivery);
        };
        let shared = Arc::clone(&serial.shared);
        // The queue's commands are superseded by the brake: the writer discards what is left and
        // ends once the queue is closed.
        shared.closing.store(true, Ordering::Relaxed);
        drop(commands);
        serial.join_writer();
        let outcome = shared.brake(deadline);
        // Only now may the port close: the reader stops and lets go of it.
        shared.stop.store(true, Ordering::Relaxed);
        serial.join_reader();
        shared.set_port(None);
        outcome
    }
}

impl Drop for ArduinoSink {
    fn drop(&mut self) {
        if self.closed {
            return;
        }
        error!(
            "the Arduino link is dropped without a shutdown (the serve loop panicked?): emergency brake"
        );
        match self.close(UNWIND_BRAKE_DEADLINE, Delivery::NoWait) {
            Ok(_) => info!(target: LIFECYCLE, "emergency brake delivered to the Arduino"),
            Err(e) => error!("EMERGENCY BRAKE FAILED: {e}"),
        }
    }
}

/// Whether the in-memory link's brake may wait for room in the queue (not inside the runtime).
#[derive(Clone, Copy)]
enum Delivery {
    Wait,
    NoWait,
}

fn brake_in_memory(
    commands: Option<mpsc::Sender<Vec<u8>>>,
    delivery: Delivery,
) -> Result<u32, BrakeNotDelivered> {
    let brake = encode_line(&MotorCommand::EmergencyBrake);
    let sent = commands.is_some_and(|commands| match delivery {
        Delivery::Wait => commands.blocking_send(brake).is_ok(),
        Delivery::NoWait => commands.try_send(brake).is_ok(),
    });
    if sent {
        Ok(1)
    } else {
        Err(BrakeNotDelivered {
            port: "the in-memory Arduino".to_owned(),
            attempts: 1,
            deadline_ms: 0,
            reason: "its far end is gone or its queue is full".to_owned(),
        })
    }
}

/// State shared by the serial reader and writer threads and the shutdown.
struct SerialShared {
    settings: PortSettings,
    delays: SerialDelays,
    /// The reader stops (and closes the port) once set.
    stop: AtomicBool,
    /// Set at shutdown: the writer discards what is queued.
    closing: AtomicBool,
    /// Why the reader should give the port up and reopen it (a failed write).
    reopen: Mutex<Option<String>>,
    dropped: AtomicU64,
    /// A handle for writing to the open port; `None` while it is closed.
    port: Mutex<Option<Box<dyn SerialPort>>>,
}

impl SerialShared {
    fn set_port(&self, port: Option<Box<dyn SerialPort>>) {
        if let Ok(mut slot) = self.port.lock() {
            *slot = port;
        }
    }

    fn ask_reopen(&self, reason: String) {
        if let Ok(mut slot) = self.reopen.lock() {
            slot.get_or_insert(reason);
        }
    }

    /// Writes and drains the emergency brake until it is delivered or `deadline` has passed;
    /// opens the port itself while the reader has none. Returns the attempts it took.
    fn brake(&self, deadline: StdDuration) -> Result<u32, BrakeNotDelivered> {
        let clock = MonotonicClock::start();
        let deadline_ns = i64::try_from(deadline.as_nanos()).unwrap_or(i64::MAX);
        let port_name = self.settings.path.display().to_string();
        let mut attempts = 0u32;
        loop {
            attempts += 1;
            let reason = match self.port.lock() {
                Ok(mut slot) => {
                    if slot.is_none() {
                        *slot = open_for_writing(&self.settings).ok();
                    }
                    match slot.as_mut() {
                        Some(port) => match write_brake(port.as_mut()) {
                            Ok(()) => return Ok(attempts),
                            Err(e) => {
                                *slot = None;
                                format!("write failed: {e}")
                            }
                        },
                        None => format!("{port_name} cannot be opened"),
                    }
                }
                Err(_) => "the port's lock is poisoned".to_owned(),
            };
            if clock.now_ns() >= deadline_ns {
                return Err(BrakeNotDelivered {
                    port: port_name,
                    attempts,
                    deadline_ms: deadline.as_millis(),
                    reason,
                });
            }
            if attempts == 1 {
                warn!(
                    "emergency brake not delivered yet ({reason}); retrying for up to {} ms",
                    deadline.as_millis()
                );
            }
            std::thread::sleep(BRAKE_RETRY);
        }
    }
}

/// The port opened by the shutdown itself, for its brake.
fn open_for_writing(settings: &PortSettings) -> serialport::Result<Box<dyn SerialPort>> {
    serialport::new(settings.path.to_string_lossy(), settings.baud)
        .timeout(SERIAL_WRITE_TIMEOUT)
        .open()
}

/// `X`, written whole and drained to the device (`tcdrain`).
fn write_brake(port: &mut dyn SerialPort) -> std::io::Result<()> {
    port.write_all(&encode_line(&MotorCommand::EmergencyBrake))?;
    port.flush()
}

struct SerialThreads {
    shared: Arc<SerialShared>,
    reader: Option<JoinHandle<()>>,
    writer: Option<JoinHandle<()>>,
}

impl SerialThreads {
    /// Waits for the writer; it ends once the command queue is closed.
    fn join_writer(&mut self) {
        if let Some(writer) = self.writer.take() {
            // A panicked thread has nothing left to clean up.
            let _ = writer.join();
        }
    }

    /// Waits for the reader; it ends within its read timeout once `stop` is set.
    fn join_reader(&mut self) {
        if let Some(reader) = self.reader.take() {
            let _ = reader.join();
        }
    }
}

/// Writes each queued command to the open port; commands while it is closed are lost (the
/// reader's next open brakes first). Discards what is queued once the link is closing.
fn write_commands(mut commands: mpsc::Receiver<Vec<u8>>, shared: &SerialShared) {
    while let Some(bytes) = commands.blocking_recv() {
        std::thread::sleep(shared.delays.before_write);
        if shared.closing.load(Ordering::Relaxed) {
            continue;
        }
        let Ok(mut slot) = shared.port.lock() else {
            return;
        };
        if let Some(port) = slot.as_mut()
            && let Err(e) = port.write_all(&bytes).and_then(|()| port.flush())
        {
            // The port is not to be trusted: closed here, reopened (and braked) by the reader.
            *slot = None;
            shared.ask_reopen(format!("write failed: {e}"));
        }
    }
}

/// The reader's side: the port's bytes to the node, a write handle for the writer.
struct ReaderOwner {
    events: mpsc::Sender<ArduinoEvent>,
    shared: Arc<SerialShared>,
}

impl ReaderOwner {
    /// Hands an event to the node; a full queue drops it (counted). A node that is gone is
    /// shutting down: the port stays open for its brake until the reader is stopped.
    fn send(&self, event: ArduinoEvent) {
        if let Err(mpsc::error::TrySendError::Full(_)) = self.events.try_send(event) {
            self.shared.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

impl PortOwner for ReaderOwner {
    fn opened(&mut self, port: &mut dyn SerialPort, device: &str) -> Verdict {
        let writer = port.try_clone().and_then(|mut writer| {
            writer.set_timeout(SERIAL_WRITE_TIMEOUT)?;
            Ok(writer)
        });
        let mut writer = match writer {
            Ok(writer) => writer,
            Err(e) => return Verdict::Reopen(format!("cannot clone the port for writing: {e}")),
        };
        if let Err(e) = write_brake(writer.as_mut()) {
            return Verdict::Reopen(format!("cannot brake on {device}: {e}"));
        }
        if let Ok(mut reopen) = self.shared.reopen.lock() {
            *reopen = None;
        }
        self.shared.set_port(Some(writer));
        self.send(ArduinoEvent::Connected {
            device: device.to_owned(),
        });
        Verdict::Go
    }

    fn bytes(&mut self, bytes: &[u8]) -> Verdict {
        sleep_unless_stopped(self.shared.delays.after_read, &self.shared.stop);
        self.send(ArduinoEvent::Bytes(bytes.to_vec()));
        Verdict::Go
    }

    fn outage(&mut self, reason: String) -> Verdict {
        self.send(ArduinoEvent::Outage { reason });
        Verdict::Go
    }

    fn closed(&mut self) {
        // Not at shutdown: the shutdown's brake owns the port until it stops the reader.
        if !self.shared.closing.load(Ordering::Relaxed) {
            self.shared.set_port(None);
        }
    }

    fn reopen_wanted(&mut self) -> Option<String> {
        self.shared.reopen.lock().ok().and_then(|mut r| r.take())
    }
}
