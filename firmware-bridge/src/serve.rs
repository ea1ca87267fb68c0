//! The bridge's IO shell: TCP sessions, the Arduino's link and the 100 Hz tick around a
//! [`BridgeNode`], on one tokio task. Used by the `loco-bridge` binary and by the loopback tests.
//!
//! Everything that decides lives in the node; this module only moves bytes and reads the clock:
//! - every accepted TCP connection becomes a node session; a reader task forwards what arrives, a
//!   writer task writes what the node has to say; a session the node closes (failed handshake, a
//!   newer controller) has its connection closed, and a connection that goes away has its session
//!   closed. At most [`MAX_SESSIONS`] are open at once; a session whose handshake is not done in
//!   2 s ([`crate::node::HANDSHAKE_DEADLINE_NS`]) or that sends nothing for [`SESSION_IDLE_NS`]
//!   is closed, so half-open or stalled connections cannot pile up;
//! - the Arduino is an [`ArduinoLink`] (a serial port on the Pi, in memory in tests);
//! - the node ticks every [`TICK_PERIOD`] on the host's monotonic clock ([`MonotonicClock`]), and
//!   its motor command goes to the Arduino;
//! - shutdown is first of all the emergency brake, delivered and drained before the port closes
//!   ([`crate::arduino_link::ArduinoSink::brake_and_close`]): with no bridge running, nothing
//!   would supervise the locomotive. A run that fails to deliver it returns the error; a loop that
//!   panics brakes as it unwinds.

use std::collections::BTreeMap;
use std::future::Future;
use std::time::Duration as StdDuration;

use anyhow::Context;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle as TaskHandle;
use tokio::time::MissedTickBehavior;
use tracing::{error, info, warn};

use crate::arduino_link::{ArduinoEvent, ArduinoLink, ArduinoSink, SHUTDOWN_BRAKE_DEADLINE};
use crate::clock::MonotonicClock;
use crate::logging::LIFECYCLE;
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
/// Bytes read from a connection per call at most.
const READ_BUFFER: usize = 4096;
/// Chunks from the connections queued for the node at most; a reader waits when it is full.
const NET_QUEUE: usize = 256;
/// Pause after a failed accept (out of file descriptors, say) before the next.
const ACCEPT_BACKOFF: StdDuration = StdDuration::from_millis(100);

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
        info!(target: LIFECYCLE, "locomotive {} listening on {local}", self.node.loco());
        let (mut arduino_events, arduino) = arduino.split();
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
                        warn!("accept failed: {e}");
                        tokio::time::sleep(ACCEPT_BACKOFF).await;
                    }
                },
            }
            self.flush();
        }
        info!(target: LIFECYCLE, "shutting down: emergency brake");
        // Off the runtime: the brake is written and drained synchronously, retried until its
        // deadline. Dropped unfinished (this future cancelled, a panic), the sink brakes itself.
        let brake =
            tokio::task::spawn_blocking(move || arduino.brake_and_close(SHUTDOWN_BRAKE_DEADLINE))
                .await
                .context("the Arduino link's shutdown did not finish")?;
        match &brake {
            Ok(attempts) => info!(
                target: LIFECYCLE,
                "emergency brake delivered to the Arduino ({attempts} attempt{})",
                if *attempts == 1 { "" } else { "s" }
            ),
            Err(e) => error!("EMERGENCY BRAKE FAILED: {e}"),
        }
        drop(arduino_events);
        let ids: Vec<SessionId> = self.connections.keys().copied().collect();
        for id in ids {
            self.close(id, "the bridge is shutting down");
        }
        info!(target: LIFECYCLE, "sessions closed");
        brake.map_err(anyhow::Error::from)?;
        Ok(self.node.counters())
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
            ArduinoEvent::Connected { device } => {
                info!(target: LIFECYCLE, "Arduino connected on {device}");
            }
            ArduinoEvent::Outage { reason } => warn!("Arduino lost: {reason}"),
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
            warn!("refused {peer}: {MAX_SESSIONS} sessions are open already");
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
        info!("session {id} opened from {peer}");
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
            self.close(
                id,
                "the session ended (its handshake failed or was not done in 2 s, or a newer \
                 controller took over)",
            );
        }
    }

    fn close(&mut self, id: SessionId, why: &str) {
        self.node.close_session(id);
        if let Some(connection) = self.connections.remove(&id) {
            info!("session {id} from {} closed: {why}", connection.peer);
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
