//! A serial device read on its own thread: the Marvelmind modem or hedge (USB CDC, /dev/ttyACM*).
//!
//! The reader never writes (a request would stop the device streaming for 5 s). It stamps each chunk
//! with the runtime's clock as it arrives, and survives unplug and sleep: on an error it reports the
//! outage, reopens the port by its configured path — a `/dev/serial/by-id/…` symlink follows the
//! device to its new node — with back-off from [`SerialConfig::backoff_initial`] doubling up to
//! [`SerialConfig::backoff_max`], and reports when it is back; the decoder resynchronises on its own.
//!
//! Events travel over a bounded channel of [`EVENT_QUEUE`] entries. When the consumer falls that far
//! behind, new chunks are dropped and counted ([`SerialReader::dropped_chunks`]); the decoder loses
//! only the frames in them.

use std::io::ErrorKind;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;
use std::time::Duration as StdDuration;

use crate::hardware::{ByteChunk, ByteSource, SeamError};
use crate::time::{Clock, Timestamp};

/// Events the consumer may fall behind by before chunks are dropped.
pub const EVENT_QUEUE: usize = 4096;
/// Bytes read per system call at most.
const READ_BUFFER: usize = 4096;
/// Marvelmind's UART default; the rate has no effect on USB CDC devices.
pub const DEFAULT_BAUD: u32 = 500_000;

/// How to reach and keep a serial device.
#[derive(Clone, Debug, PartialEq)]
pub struct SerialConfig {
    /// The device, or a stable symlink to it (`/dev/serial/by-id/usb-Marvelmind_…`).
    pub path: PathBuf,
    pub baud: u32,
    /// How long one read waits before the thread checks whether it should stop.
    pub read_timeout: StdDuration,
    pub backoff_initial: StdDuration,
    /// The vendor's reader retries every 3 s; so does this one at most.
    pub backoff_max: StdDuration,
}

impl SerialConfig {
    pub fn new(path: impl Into<PathBuf>) -> Self {
        Self {
            path: path.into(),
            baud: DEFAULT_BAUD,
            read_timeout: StdDuration::from_millis(100),
            backoff_initial: StdDuration::from_millis(100),
            backoff_max: StdDuration::from_secs(3),
        }
    }
}

/// What the reader thread reports.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum SerialEvent {
    /// The port is open (first time or again after an outage).
    Connected {
        t: Timestamp,
        device: String,
    },
    Chunk(ByteChunk),
    /// The port failed or could not be opened; the reader keeps trying.
    Outage {
        t: Timestamp,
        reason: String,
    },
}

/// A serial port read on a thread of its own, as a [`ByteSource`].
pub struct SerialReader {
    events: Receiver<SerialEvent>,
    stop: Arc<AtomicBool>,
    dropped: Arc<AtomicU64>,
    thread: Option<JoinHandle<()>>,
}

impl SerialReader {
    /// Starts reading `config.path`; arrivals are stamped with `clock`.
    pub fn spawn(config: SerialConfig, clock: Arc<dyn Clock>) -> std::io::Result<Self> {
        let (sender, events) = sync_channel(EVENT_QUEUE);
        let stop = Arc::new(AtomicBool::new(false));
        let dropped = Arc::new(AtomicU64::new(0));
        let worker = Worker {
            config,
            clock,
            sender,
            stop: Arc::clone(&stop),
            dropped: Arc::clone(&dropped),
        };
        let thread = std::thread::Builder::new()
            .name("serial-reader".to_owned())
            .spawn(move || worker.run())?;
        Ok(Self {
            events,
            stop,
            dropped,
            thread: Some(thread),
        })
    }

    /// The next event if one is waiting.
    pub fn try_event(&self) -> Option<SerialEvent> {
        self.events.try_recv().ok()
    }

    /// The next event, waiting up to `timeout`.
    pub fn event_timeout(&self, timeout: StdDuration) -> Option<SerialEvent> {
        self.events.recv_timeout(timeout).ok()
    }

    /// Chunks dropped because the consumer fell [`EVENT_QUEUE`] events behind.
    pub fn dropped_chunks(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

impl Drop for SerialReader {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            // A panicked reader thread has nothing left to clean up.
            let _ = thread.join();
        }
    }
}

impl ByteSource for SerialReader {
    fn poll_bytes(&mut self) -> Result<Option<ByteChunk>, SeamError> {
        loop {
            match self.try_event() {
                None => return Ok(None),
                Some(SerialEvent::Chunk(chunk)) => return Ok(Some(chunk)),
                Some(SerialEvent::Connected { .. }) => continue,
                Some(SerialEvent::Outage { reason, .. }) => {
                    return Err(SeamError::Disconnected { reason });
                }
            }
        }
    }
}

struct Worker {
    config: SerialConfig,
    clock: Arc<dyn Clock>,
    sender: SyncSender<SerialEvent>,
    stop: Arc<AtomicBool>,
    dropped: Arc<AtomicU64>,
}

impl Worker {
    fn stopping(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// Sends an event; a chunk that finds the queue full is dropped and counted. Returns false
    /// once the consumer is gone.
    fn send(&self, event: SerialEvent) -> bool {
        match self.sender.try_send(event) {
            Ok(()) => true,
            Err(TrySendError::Full(_)) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
                true
            }
            Err(TrySendError::Disconnected(_)) => false,
        }
    }

    fn run(self) {
        let mut backoff = self.config.backoff_initial;
        let mut in_outage = false;
        while !self.stopping() {
            match self.open() {
                Ok(mut port) => {
                    backoff = self.config.backoff_initial;
                    let device = resolved_name(&self.config.path);
                    if !self.send(SerialEvent::Connected {
                        t: self.clock.now(),
                        device,
                    }) {
                        return;
                    }
                    let reason = self.read_until_failure(port.as_mut());
                    if self.stopping() {
                        return;
                    }
                    in_outage = true;
                    if !self.send(SerialEvent::Outage {
                        t: self.clock.now(),
                        reason,
                    }) {
                        return;
                    }
                }
                Err(e) => {
                    // Report the first failed open of an outage, not every retry.
                    if !in_outage {
                        in_outage = true;
                        let reason = format!("cannot open {}: {e}", self.config.path.display());
                        if !self.send(SerialEvent::Outage {
                            t: self.clock.now(),
                            reason,
                        }) {
                            return;
                        }
                    }
                    self.sleep(backoff);
                    backoff = (backoff * 2).min(self.config.backoff_max);
                }
            }
        }
    }

    fn open(&self) -> serialport::Result<Box<dyn serialport::SerialPort>> {
        serialport::new(self.config.path.to_string_lossy(), self.config.baud)
            .timeout(self.config.read_timeout)
            .open()
    }

    /// Reads until the port fails or the reader is asked to stop; returns why it stopped.
    fn read_until_failure(&self, port: &mut dyn serialport::SerialPort) -> String {
        let mut buffer = [0u8; READ_BUFFER];
        while !self.stopping() {
            match port.read(&mut buffer) {
                Ok(0) => return "the device closed the stream".to_owned(),
                Ok(n) => {
                    let chunk = ByteChunk {
                        t_arrival: self.clock.now(),
                        bytes: buffer[..n].to_vec(),
                    };
                    if !self.send(SerialEvent::Chunk(chunk)) {
                        return "the consumer is gone".to_owned();
                    }
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted
                    ) => {}
                Err(e) => return format!("read failed: {e}"),
            }
        }
        "stopped".to_owned()
    }

    /// Sleeps `total`, waking early when asked to stop.
    fn sleep(&self, total: StdDuration) {
        let step = StdDuration::from_millis(20);
        let mut slept = StdDuration::ZERO;
        while slept < total && !self.stopping() {
            std::thread::sleep(step);
            slept += step;
        }
    }
}

/// The device a path leads to (a by-id symlink resolved), for the log.
fn resolved_name(path: &Path) -> String {
    std::fs::canonicalize(path)
        .unwrap_or_else(|_| path.to_path_buf())
        .display()
        .to_string()
}
