//! The bridge's IO shell: TCP sessions, the Arduino's serial port and the 100 Hz tick around a
//! [`BridgeNode`], on one tokio task. Used by the `loco-bridge` binary and by the loopback tests.
//!
//! Everything that decides lives in the node; this module only moves bytes and reads the clock:
//! - every accepted TCP connection becomes a node session; a reader task forwards what arrives, a
//!   writer task writes what the node has to say; a session the node closes (failed handshake, a
//!   newer controller) has its connection closed, and a connection that goes away has its session
//!   closed. At most [`MAX_SESSIONS`] are open at once; a session that sends nothing for
//!   [`SESSION_IDLE_NS`] is closed, so half-open or stalled connections cannot pile up;
//! - the Arduino is an [`ArduinoLink`]: on the Pi a serial port read on a thread of its own (and
//!   written on another), reopened with back-off after an unplug like the controller's serial
//!   readers; in tests an in-memory pair ([`ArduinoLink::in_memory`]);
//! - the node ticks every [`TICK_PERIOD`] on the host's monotonic clock ([`MonotonicClock`]), and
//!   its motor command goes to the Arduino;
//! - on shutdown the Arduino is told to brake at once ([`MotorCommand::EmergencyBrake`]): with
//!   no bridge running, nothing would supervise the locomotive.

use std::collections::BTreeMap;
use std::future::Future;
use std::io::ErrorKind;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration as StdDuration;

use anyhow::Context;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle as TaskHandle;
use tokio::time::MissedTickBehavior;

use crate::arduino::{MotorCommand, encode_line};
use crate::config::ArduinoConfig;
use crate::node::{BridgeNode, NodeCounters, SessionId};
use crate::protocol::LocoStatus;

/// The control period: the node ticks at 100 Hz.
pub const TICK_PERIOD: StdDuration = StdDuration::from_millis(10);
/// Sessions open at once at most; a further connection is closed on arrival. The controller and
/// an emergency-stop tool or two need far fewer.
pub const MAX_SESSIONS: usize = 16;
/// A session that sends nothing for this long is closed (the controller speaks at 20 Hz, a tool's
/// session lasts a round trip), ns.
pub const SESSION_IDLE_NS: i64 = 5_000_000_000;
/// Bytes read from a connection or the serial port per call at most.
const READ_BUFFER: usize = 4096;
/// Chunks from the connections queued for the node at most; a reader waits when it is full.
const NET_QUEUE: usize = 256;
/// Chunks from the Arduino queued for the node at most; further ones are dropped and counted.
const ARDUINO_QUEUE: usize = 1024;
/// Commands queued for the Arduino at most; further ones are dropped (the next tick repeats).
const COMMAND_QUEUE: usize = 64;
/// How long a serial read waits before the reader checks whether it should stop.
const SERIAL_READ_TIMEOUT: StdDuration = StdDuration::from_millis(100);
/// How long a serial write may take: a few lines at 115200 Bd take well under a millisecond.
const SERIAL_WRITE_TIMEOUT: StdDuration = StdDuration::from_millis(50);
/// Back-off between attempts to reopen the serial port, doubling from the first to the last.
const SERIAL_BACKOFF_INITIAL: StdDuration = StdDuration::from_millis(100);
const SERIAL_BACKOFF_MAX: StdDuration = StdDuration::from_secs(3);
/// Pause after a failed accept (out of file descriptors, say) before the next.
const ACCEPT_BACKOFF: StdDuration = StdDuration::from_millis(100);

/// The host's monotonic clock in nanoseconds since the bridge started: the node's `now_ns`.
#[derive(Clone, Copy, Debug)]
pub struct MonotonicClock {
    origin: std::time::Instant,
}

impl MonotonicClock {
    /// A clock whose zero is now.
    #[allow(
        clippy::disallowed_methods,
        reason = "the bridge's one reading of the live clock; everything else takes now_ns"
    )]
    pub fn start() -> Self {
        Self {
            origin: std::time::Instant::now(),
        }
    }

    /// Nanoseconds since [`MonotonicClock::start`].
    #[allow(
        clippy::disallowed_methods,
        reason = "the bridge's one reading of the live clock; everything else takes now_ns"
    )]
    pub fn now_ns(&self) -> i64 {
        i64::try_from(self.origin.elapsed().as_nanos()).unwrap_or(i64::MAX)
    }
}

/// What the Arduino's side reports.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ArduinoEvent {
    /// The port is open (first time, or again after an outage).
    Connected { device: String },
    /// Bytes read from it.
    Bytes(Vec<u8>),
    /// The port failed or cannot be opened; the reader keeps trying.
    Outage { reason: String },
}

/// The bridge's end of the Arduino link: events from it, bytes to it.
pub struct ArduinoLink {
    events: mpsc::Receiver<ArduinoEvent>,
    sink: ArduinoSink,
}

/// The writing side of an [`ArduinoLink`], and the serial threads' handles.
struct ArduinoSink {
    commands: mpsc::Sender<Vec<u8>>,
    threads: Option<SerialThreads>,
}

/// The far end of an in-memory Arduino link, for tests and simulations: play the Arduino. Keep
/// reading `commands` until it ends: on shutdown the bridge waits for room for its last command.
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
        (
            ArduinoLink {
                events,
                sink: ArduinoSink {
                    commands,
                    threads: None,
                },
            },
            FakeArduino {
                events: event_tx,
                commands: command_rx,
            },
        )
    }

    /// The serial port `config.port`, read and written on threads of their own and reopened after
    /// an outage with back-off.
    pub fn serial(config: &ArduinoConfig) -> std::io::Result<ArduinoLink> {
        let (event_tx, events) = mpsc::channel(ARDUINO_QUEUE);
        let (commands, command_rx) = mpsc::channel(COMMAND_QUEUE);
        let shared = Arc::new(SerialShared::default());
        let reader = SerialReader {
            path: config.port.clone(),
            baud: config.baud,
            events: event_tx,
            shared: Arc::clone(&shared),
        };
        let reader = std::thread::Builder::new()
            .name("arduino-reader".to_owned())
            .spawn(move || reader.run())?;
        let writer_shared = Arc::clone(&shared);
        let writer = std::thread::Builder::new()
            .name("arduino-writer".to_owned())
            .spawn(move || write_commands(command_rx, &writer_shared))?;
        Ok(ArduinoLink {
            events,
            sink: ArduinoSink {
                commands,
                threads: Some(SerialThreads {
                    shared,
                    reader: Some(reader),
                    writer: Some(writer),
                }),
            },
        })
    }

    /// Arduino chunks dropped because the node fell behind (serial links only).
    pub fn dropped_chunks(&self) -> u64 {
        self.sink
            .threads
            .as_ref()
            .map_or(0, |t| t.shared.dropped.load(Ordering::Relaxed))
    }
}

impl ArduinoSink {
    /// Queues `bytes` for the Arduino; dropped when the queue is full (the next tick repeats).
    fn send(&self, bytes: Vec<u8>) {
        if !bytes.is_empty() {
            // A full queue or a stopped writer loses one tick's command; the next one follows.
            let _ = self.commands.try_send(bytes);
        }
    }

    /// Sends the last bytes (waiting for room in the queue), then stops the serial threads (if
    /// any) and waits for them. Runs off the async runtime.
    fn finish(self, last: Vec<u8>) {
        // Only fails when the far end is gone; then there is nobody to tell.
        let _ = self.commands.blocking_send(last);
        let ArduinoSink { commands, threads } = self;
        // Dropping the only sender lets the writer drain the queue and end; dropping the threads
        // stops the reader and waits for both.
        drop(commands);
        drop(threads);
    }
}

/// State shared by the serial reader and writer threads.
#[derive(Default)]
struct SerialShared {
    stop: AtomicBool,
    dropped: AtomicU64,
    /// A handle for writing to the open port; `None` while it is closed.
    port: std::sync::Mutex<Option<Box<dyn serialport::SerialPort>>>,
}

impl SerialShared {
    fn set_port(&self, port: Option<Box<dyn serialport::SerialPort>>) {
        if let Ok(mut slot) = self.port.lock() {
            *slot = port;
        }
    }
}

struct SerialThreads {
    shared: Arc<SerialShared>,
    reader: Option<JoinHandle<()>>,
    writer: Option<JoinHandle<()>>,
}

impl SerialThreads {
    fn join(&mut self) {
        // The writer first: it ends once the command queue is drained and closed.
        if let Some(writer) = self.writer.take() {
            // A panicked thread has nothing left to clean up.
            let _ = writer.join();
        }
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(reader) = self.reader.take() {
            let _ = reader.join();
        }
    }
}

impl Drop for SerialThreads {
    fn drop(&mut self) {
        // Not `stop` first: the reader would close the port under the writer, and the queue's
        // last command (the shutdown's emergency brake) would be lost. `join` stops the reader
        // once the writer has drained the queue.
        self.join();
    }
}

/// Writes each queued command to the open port; commands while it is closed are lost.
fn write_commands(mut commands: mpsc::Receiver<Vec<u8>>, shared: &SerialShared) {
    while let Some(bytes) = commands.blocking_recv() {
        let Ok(mut slot) = shared.port.lock() else {
            return;
        };
        if let Some(port) = slot.as_mut()
            && port.write_all(&bytes).and_then(|()| port.flush()).is_err()
        {
            // The reader sees the failure too and reopens; until then nothing is written.
            *slot = None;
        }
    }
}

/// Opens the serial port, reads it until it fails, reopens it with back-off.
struct SerialReader {
    path: PathBuf,
    baud: u32,
    events: mpsc::Sender<ArduinoEvent>,
    shared: Arc<SerialShared>,
}

impl SerialReader {
    fn stopping(&self) -> bool {
        self.shared.stop.load(Ordering::Relaxed)
    }

    /// Sends an event; a full queue drops it (counted). False once the bridge is gone.
    fn send(&self, event: ArduinoEvent) -> bool {
        match self.events.try_send(event) {
            Ok(()) => true,
            Err(mpsc::error::TrySendError::Full(_)) => {
                self.shared.dropped.fetch_add(1, Ordering::Relaxed);
                true
            }
            Err(mpsc::error::TrySendError::Closed(_)) => false,
        }
    }

    fn run(self) {
        let mut backoff = SERIAL_BACKOFF_INITIAL;
        let mut reported_outage = false;
        while !self.stopping() {
            match self.open() {
                Ok((mut port, writer)) => {
                    backoff = SERIAL_BACKOFF_INITIAL;
                    self.shared.set_port(Some(writer));
                    let device = self.path.display().to_string();
                    if !self.send(ArduinoEvent::Connected { device }) {
                        return;
                    }
                    let reason = self.read_until_failure(port.as_mut());
                    self.shared.set_port(None);
                    if self.stopping() || !self.send(ArduinoEvent::Outage { reason }) {
                        return;
                    }
                    reported_outage = true;
                }
                Err(e) => {
                    // The first failed open of an outage is reported, not every retry.
                    if !reported_outage {
                        reported_outage = true;
                        let reason = format!("cannot open {}: {e}", self.path.display());
                        if !self.send(ArduinoEvent::Outage { reason }) {
                            return;
                        }
                    }
                    self.sleep(backoff);
                    backoff = (backoff * 2).min(SERIAL_BACKOFF_MAX);
                }
            }
        }
    }

    /// The port for reading and a second handle on it for writing.
    #[allow(
        clippy::type_complexity,
        reason = "two handles on one port, read here and written by the writer thread"
    )]
    fn open(
        &self,
    ) -> serialport::Result<(
        Box<dyn serialport::SerialPort>,
        Box<dyn serialport::SerialPort>,
    )> {
        let port = serialport::new(self.path.to_string_lossy(), self.baud)
            .timeout(SERIAL_READ_TIMEOUT)
            .open()?;
        let mut writer = port.try_clone()?;
        writer.set_timeout(SERIAL_WRITE_TIMEOUT)?;
        Ok((port, writer))
    }

    /// Reads until the port fails or the bridge stops; returns why it stopped.
    fn read_until_failure(&self, port: &mut dyn serialport::SerialPort) -> String {
        let mut buffer = [0u8; READ_BUFFER];
        while !self.stopping() {
            match port.read(&mut buffer) {
                Ok(0) => return "the device closed the stream".to_owned(),
                Ok(n) => {
                    let bytes = buffer.get(..n).unwrap_or_default().to_vec();
                    if !self.send(ArduinoEvent::Bytes(bytes)) {
                        return "the bridge is gone".to_owned();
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

/// What the connection tasks report to the serve loop.
enum NetEvent {
    Bytes(SessionId, Vec<u8>),
    /// The peer closed the connection, or it failed.
    Gone(SessionId),
}

/// One accepted connection's tasks.
struct Connection {
    peer: String,
    /// Bytes for the writer task; dropping it closes the connection once they are written.
    output: mpsc::UnboundedSender<Vec<u8>>,
    reader: TaskHandle<()>,
    last_heard_ns: i64,
}

impl Drop for Connection {
    fn drop(&mut self) {
        self.reader.abort();
    }
}

/// The bridge's serve loop around a [`BridgeNode`].
pub struct Server {
    node: BridgeNode,
    clock: MonotonicClock,
    status: watch::Sender<LocoStatus>,
    connections: BTreeMap<SessionId, Connection>,
}

impl Server {
    /// A server for `node`, whose time is `clock`'s.
    pub fn new(node: BridgeNode, clock: MonotonicClock) -> Self {
        let (status, _) = watch::channel(node.status(clock.now_ns()));
        Self {
            node,
            clock,
            status,
            connections: BTreeMap::new(),
        }
    }

    /// The locomotive's status, updated every tick.
    pub fn status(&self) -> watch::Receiver<LocoStatus> {
        self.status.subscribe()
    }

    /// Serves sessions on `listener` and drives the Arduino on `arduino` until `shutdown`
    /// completes; then brakes, closes every session and returns what the node counted.
    pub async fn run(
        mut self,
        listener: TcpListener,
        arduino: ArduinoLink,
        shutdown: impl Future<Output = ()>,
    ) -> anyhow::Result<NodeCounters> {
        let local = listener
            .local_addr()
            .context("the listener has no local address")?;
        log(&format!(
            "locomotive {} listening on {local}",
            self.node.loco()
        ));
        let ArduinoLink {
            events: mut arduino_events,
            sink: arduino,
        } = arduino;
        let (net_tx, mut net_rx) = mpsc::channel(NET_QUEUE);
        let mut ticker = tokio::time::interval(TICK_PERIOD);
        ticker.set_missed_tick_behavior(MissedTickBehavior::Delay);
        tokio::pin!(shutdown);
        loop {
            tokio::select! {
                biased;
                () = &mut shutdown => break,
                _ = ticker.tick() => self.tick(&arduino),
                Some(event) = arduino_events.recv() => self.arduino_event(event),
                Some(event) = net_rx.recv() => self.net_event(event),
                accepted = listener.accept() => match accepted {
                    Ok((stream, peer)) => self.accept(stream, peer.to_string(), &net_tx),
                    Err(e) => {
                        log(&format!("accept failed: {e}"));
                        tokio::time::sleep(ACCEPT_BACKOFF).await;
                    }
                },
            }
            self.flush();
        }
        log("shutting down: emergency brake, sessions closed");
        let brake = encode_line(&MotorCommand::EmergencyBrake);
        let ids: Vec<SessionId> = self.connections.keys().copied().collect();
        for id in ids {
            self.close(id, "the bridge is shutting down");
        }
        let counters = self.node.counters();
        // The serial threads are joined off the runtime: a read may take its timeout to notice.
        drop(arduino_events);
        tokio::task::spawn_blocking(move || arduino.finish(brake))
            .await
            .context("the Arduino link's threads did not stop cleanly")?;
        Ok(counters)
    }

    fn tick(&mut self, arduino: &ArduinoSink) {
        let now_ns = self.clock.now_ns();
        arduino.send(self.node.tick(now_ns));
        self.status.send_replace(self.node.status(now_ns));
        let idle: Vec<SessionId> = self
            .connections
            .iter()
            .filter(|(_, c)| now_ns.saturating_sub(c.last_heard_ns) > SESSION_IDLE_NS)
            .map(|(&id, _)| id)
            .collect();
        for id in idle {
            self.close(id, "silent for too long");
        }
    }

    fn arduino_event(&mut self, event: ArduinoEvent) {
        match event {
            ArduinoEvent::Bytes(bytes) => self.node.arduino_bytes(self.clock.now_ns(), &bytes),
            ArduinoEvent::Connected { device } => log(&format!("Arduino connected on {device}")),
            ArduinoEvent::Outage { reason } => log(&format!("Arduino lost: {reason}")),
        }
    }

    fn net_event(&mut self, event: NetEvent) {
        match event {
            NetEvent::Bytes(id, bytes) => {
                let now_ns = self.clock.now_ns();
                if let Some(connection) = self.connections.get_mut(&id) {
                    connection.last_heard_ns = now_ns;
                    self.node.session_bytes(id, now_ns, &bytes);
                }
            }
            NetEvent::Gone(id) => self.close(id, "the peer closed the connection"),
        }
    }

    fn accept(&mut self, stream: TcpStream, peer: String, net: &mpsc::Sender<NetEvent>) {
        if self.connections.len() >= MAX_SESSIONS {
            log(&format!(
                "refused {peer}: {MAX_SESSIONS} sessions are open already"
            ));
            return;
        }
        // Small frames (acks, statuses) go out at once rather than waiting to fill a segment.
        let _ = stream.set_nodelay(true);
        let now_ns = self.clock.now_ns();
        let id = self.node.open_session(now_ns);
        let (read_half, write_half) = stream.into_split();
        let (output, output_rx) = mpsc::unbounded_channel();
        let reader = tokio::spawn(read_connection(id, read_half, net.clone()));
        tokio::spawn(write_connection(write_half, output_rx));
        log(&format!("session {id} opened from {peer}"));
        self.connections.insert(
            id,
            Connection {
                peer,
                output,
                reader,
                last_heard_ns: now_ns,
            },
        );
    }

    /// Hands every session's pending bytes to its writer; closes the sessions the node ended.
    fn flush(&mut self) {
        let mut ended = Vec::new();
        for (&id, connection) in &self.connections {
            let bytes = self.node.session_output(id);
            if !bytes.is_empty() {
                // A writer that is gone has its reader report the connection soon.
                let _ = connection.output.send(bytes);
            }
            if self.node.session_closed(id) {
                ended.push(id);
            }
        }
        for id in ended {
            self.close(id, "the session ended (failed handshake or replaced)");
        }
    }

    fn close(&mut self, id: SessionId, why: &str) {
        self.node.close_session(id);
        if let Some(connection) = self.connections.remove(&id) {
            log(&format!(
                "session {id} from {} closed: {why}",
                connection.peer
            ));
        }
    }
}

/// Forwards what arrives on a connection to the serve loop until it closes.
async fn read_connection(id: SessionId, mut read: OwnedReadHalf, net: mpsc::Sender<NetEvent>) {
    let mut buffer = vec![0u8; READ_BUFFER];
    loop {
        match read.read(&mut buffer).await {
            Ok(0) | Err(_) => break,
            Ok(n) => {
                let bytes = buffer.get(..n).unwrap_or_default().to_vec();
                if net.send(NetEvent::Bytes(id, bytes)).await.is_err() {
                    return;
                }
            }
        }
    }
    // The loop may be gone already; then nobody needs to know.
    let _ = net.send(NetEvent::Gone(id)).await;
}

/// Writes the node's bytes to a connection; closes it when the serve loop lets go.
async fn write_connection(mut write: OwnedWriteHalf, mut output: mpsc::UnboundedReceiver<Vec<u8>>) {
    while let Some(bytes) = output.recv().await {
        if write.write_all(&bytes).await.is_err() {
            return;
        }
    }
    // Best effort: the peer may have gone already.
    let _ = write.shutdown().await;
}

/// One line on stderr.
pub fn log(message: &str) {
    eprintln!("loco-bridge: {message}");
}
