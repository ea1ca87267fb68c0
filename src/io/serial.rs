//! A serial device read on its own thread: the Marvelmind modem or hedge (USB CDC, /dev/ttyACM*).
//!
//! The reader never writes (a request would stop the device streaming for 5 s). It stamps each chunk
//! with the runtime's clock as it arrives, and survives unplug and sleep: the port is kept by the
//! bridge crate's [`firmware_bridge::serial::keep_port`] — on an error it reports the outage,
//! reopens the port by its configured path (a `/dev/serial/by-id/…` symlink follows the device to
//! its new node) with back-off, and reports when it is back; the decoder resynchronises on its own.
//!
//! Events travel over a bounded channel of [`EVENT_QUEUE`] entries. When the consumer falls that far
//! behind, new chunks are dropped and counted ([`SerialReader::dropped_chunks`]); the decoder loses
//! only the frames in them.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;
use std::time::Duration as StdDuration;

use firmware_bridge::serial::{PortOwner, PortSettings, Verdict, keep_port};
use serialport::SerialPort;

use crate::hardware::{ByteChunk, ByteSource, SeamError};
use crate::time::{Clock, Timestamp};

/// Events the consumer may fall behind by before chunks are dropped.
pub const EVENT_QUEUE: usize = 4096;
/// Marvelmind's UART default; the rate has no effect on USB CDC devices.
pub const DEFAULT_BAUD: u32 = 500_000;

/// A Marvelmind device's port: [`DEFAULT_BAUD`], reads waiting 100 ms, reopening backing off from
/// 100 ms to 3 s (as the vendor's reader does).
pub fn marvelmind_port(path: impl Into<PathBuf>) -> PortSettings {
    PortSettings::new(path, DEFAULT_BAUD)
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
    /// Starts reading `settings.path`; arrivals are stamped with `clock`.
    pub fn spawn(settings: PortSettings, clock: Arc<dyn Clock>) -> std::io::Result<Self> {
        let (sender, events) = sync_channel(EVENT_QUEUE);
        let stop = Arc::new(AtomicBool::new(false));
        let dropped = Arc::new(AtomicU64::new(0));
        let mut owner = Stamper {
            clock,
            sender,
            dropped: Arc::clone(&dropped),
        };
        let stopping = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("serial-reader".to_owned())
            .spawn(move || keep_port(&settings, &stopping, &mut owner))?;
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

/// The reader thread's side: stamps what the port gives and queues it.
struct Stamper {
    clock: Arc<dyn Clock>,
    sender: SyncSender<SerialEvent>,
    dropped: Arc<AtomicU64>,
}

impl Stamper {
    /// Queues an event; one that finds the queue full is dropped and counted. Stops the reader
    /// once the consumer is gone.
    fn send(&self, event: SerialEvent) -> Verdict {
        match self.sender.try_send(event) {
            Ok(()) => Verdict::Go,
            Err(TrySendError::Full(_)) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
                Verdict::Go
            }
            Err(TrySendError::Disconnected(_)) => Verdict::Stop,
        }
    }
}

impl PortOwner for Stamper {
    fn opened(&mut self, _port: &mut dyn SerialPort, device: &str) -> Verdict {
        self.send(SerialEvent::Connected {
            t: self.clock.now(),
            device: device.to_owned(),
        })
    }

    fn bytes(&mut self, bytes: &[u8]) -> Verdict {
        self.send(SerialEvent::Chunk(ByteChunk {
            t_arrival: self.clock.now(),
            bytes: bytes.to_vec(),
        }))
    }

    fn outage(&mut self, reason: String) -> Verdict {
        self.send(SerialEvent::Outage {
            t: self.clock.now(),
            reason,
        })
    }
}
