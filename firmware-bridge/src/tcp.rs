//! The link over TCP (tokio): thin async loops around the sans-IO [`Endpoint`].
//!
//! Two levels, for the two kinds of user:
//! - [`TcpLink`] owns a stream and an endpoint: [`TcpLink::initiate`] / [`TcpLink::respond`] run
//!   the handshake, [`TcpLink::send`] encrypts and writes, [`TcpLink::next_message`] reads until an
//!   authenticated envelope arrives. [`run_link`] pumps a link between two bounded channels until it
//!   ends (yardmaster's link client, the emergency-stop tool, tests).
//! - [`accept_connections`] hands raw bytes of every accepted connection to one task that owns the
//!   sessions (the `loco-bridge` binary, where `BridgeNode` holds one responder endpoint per
//!   connection and decides everything without IO).
//!
//! The stream type is generic (`AsyncRead + AsyncWrite`), so tests can also run over
//! `tokio::io::duplex`. Nothing here reads a clock: handshake and silence timeouts are the caller's
//! (`tokio::time::timeout` around these futures).

use std::io;
use std::net::SocketAddr;

use serde::Serialize;
use serde::de::DeserializeOwned;
use thiserror::Error;
use tokio::io::{AsyncRead, AsyncReadExt as _, AsyncWrite, AsyncWriteExt as _};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::mpsc;

use crate::link::{Endpoint, LinkCounters, LinkError, SessionState};
use crate::protocol::Envelope;
use crate::secure::{CloseReason, Entropy, Psk};

/// Bytes read from the socket at a time: a few frames of the link's usual size.
pub const READ_CHUNK_LEN: usize = 4096;

/// Why a link over a stream ended or could not start.
#[derive(Debug, Error)]
pub enum TcpLinkError {
    #[error("link I/O failed: {0}")]
    Io(#[from] io::Error),
    #[error(transparent)]
    Link(#[from] LinkError),
    #[error("the peer closed the connection")]
    PeerClosed,
    #[error("the session closed: {0}")]
    SessionClosed(CloseReason),
    #[error("the other end of the link's channel is gone")]
    ChannelClosed,
}

/// An [`Endpoint`] driven over a byte stream.
pub struct TcpLink<S, Out, In> {
    stream: S,
    endpoint: Endpoint<Out, In>,
    read_buffer: Vec<u8>,
}

impl<S, Out, In> TcpLink<S, Out, In>
where
    S: AsyncRead + AsyncWrite + Unpin,
    Out: Serialize,
    In: DeserializeOwned,
{
    /// Opens a session as the initiator over `stream` and completes the handshake.
    pub async fn initiate(stream: S, psk: &Psk, entropy: Entropy) -> Result<Self, TcpLinkError> {
        let endpoint = Endpoint::initiator(psk, entropy)?;
        Self::handshake(stream, endpoint).await
    }

    /// Answers a session as the responder over `stream` and completes the handshake.
    pub async fn respond(stream: S, psk: &Psk, entropy: Entropy) -> Result<Self, TcpLinkError> {
        let endpoint = Endpoint::responder(psk, entropy)?;
        Self::handshake(stream, endpoint).await
    }

    async fn handshake(stream: S, endpoint: Endpoint<Out, In>) -> Result<Self, TcpLinkError> {
        let mut link = Self {
            stream,
            endpoint,
            read_buffer: vec![0; READ_CHUNK_LEN],
        };
        loop {
            link.flush().await?;
            match link.endpoint.state() {
                SessionState::Established => return Ok(link),
                SessionState::Closed(reason) => return Err(TcpLinkError::SessionClosed(reason)),
                SessionState::Handshaking => link.read_some().await?,
            }
        }
    }

    /// Encrypts `message`, writes it, and returns its sequence number.
    pub async fn send(&mut self, message: Out) -> Result<u32, TcpLinkError> {
        let seq = self.endpoint.send(message)?;
        self.flush().await?;
        Ok(seq)
    }

    /// The next authenticated envelope; reads the stream until one arrives. Cancel-safe: a read
    /// cut short loses no bytes, so it can race other futures in `tokio::select!`.
    pub async fn next_message(&mut self) -> Result<Envelope<In>, TcpLinkError> {
        loop {
            if let Some(envelope) = self.endpoint.next_message() {
                return Ok(envelope);
            }
            if let SessionState::Closed(reason) = self.endpoint.state() {
                return Err(TcpLinkError::SessionClosed(reason));
            }
            self.read_some().await?;
            // Received bytes can call for an answer (none today after the handshake).
            self.flush().await?;
        }
    }

    /// One read from the stream into the endpoint.
    async fn read_some(&mut self) -> Result<(), TcpLinkError> {
        let n = self.stream.read(&mut self.read_buffer).await?;
        if n == 0 {
            return Err(TcpLinkError::PeerClosed);
        }
        self.endpoint
            .receive(self.read_buffer.get(..n).unwrap_or_default());
        Ok(())
    }

    async fn flush(&mut self) -> Result<(), TcpLinkError> {
        if self.endpoint.has_output() {
            let bytes = self.endpoint.take_output();
            self.stream.write_all(&bytes).await?;
            self.stream.flush().await?;
        }
        Ok(())
    }

    pub fn counters(&self) -> LinkCounters {
        self.endpoint.counters()
    }

    pub fn endpoint(&self) -> &Endpoint<Out, In> {
        &self.endpoint
    }

    /// Shuts the stream down (a TCP FIN) and closes the session.
    pub async fn shutdown(mut self) -> Result<(), TcpLinkError> {
        self.endpoint.close();
        self.stream.shutdown().await?;
        Ok(())
    }
}

/// Pumps an established link: messages from `outgoing` are sent, envelopes received go to
/// `incoming`, until the peer, the session or a channel ends. Returns why it ended.
///
/// `incoming` is bounded and awaited: when its reader lags, the socket is not read, and TCP's flow
/// control holds the peer back (no message is dropped here). Dropping `outgoing`'s sender ends the
/// link with [`TcpLinkError::ChannelClosed`].
pub async fn run_link<S, Out, In>(
    link: &mut TcpLink<S, Out, In>,
    outgoing: &mut mpsc::Receiver<Out>,
    incoming: &mpsc::Sender<Envelope<In>>,
) -> TcpLinkError
where
    S: AsyncRead + AsyncWrite + Unpin,
    Out: Serialize,
    In: DeserializeOwned,
{
    pump(link, outgoing, incoming, std::convert::identity, &|_| None).await
}

/// Sends what `outgoing` yields and hands every envelope received, wrapped by `wrap`, to
/// `incoming` — and after each message sent, what `sent` makes of its sequence number, if
/// anything (called as soon as it is written) — until something ends.
async fn pump<S, Out, In, T>(
    link: &mut TcpLink<S, Out, In>,
    outgoing: &mut mpsc::Receiver<Out>,
    incoming: &mpsc::Sender<T>,
    wrap: fn(Envelope<In>) -> T,
    sent: &(dyn Fn(u32) -> Option<T> + Sync),
) -> TcpLinkError
where
    S: AsyncRead + AsyncWrite + Unpin,
    Out: Serialize,
    In: DeserializeOwned,
{
    loop {
        let step = tokio::select! {
            message = outgoing.recv() => match message {
                Some(message) => match link.send(message).await {
                    Ok(seq) => match sent(seq) {
                        Some(event) => incoming
                            .send(event)
                            .await
                            .map_err(|_| TcpLinkError::ChannelClosed),
                        None => Ok(()),
                    },
                    Err(e) => Err(e),
                },
                None => Err(TcpLinkError::ChannelClosed),
            },
            envelope = link.next_message() => match envelope {
                Ok(envelope) => incoming
                    .send(wrap(envelope))
                    .await
                    .map_err(|_| TcpLinkError::ChannelClosed),
                Err(e) => Err(e),
            },
        };
        if let Err(e) = step {
            return e;
        }
    }
}

/// A connection accepted by [`accept_connections`], numbered from 0 in the order accepted.
pub type ConnectionId = u64;

/// Frames of bytes queued to one connection's writer before the session owner waits.
pub const CONNECTION_QUEUE_LEN: usize = 64;

/// What happens on the accepted connections.
#[derive(Debug)]
pub enum ConnectionEvent {
    /// A new connection; bytes sent into `writer` are written to it, and dropping `writer` closes
    /// it.
    Opened {
        id: ConnectionId,
        peer: SocketAddr,
        writer: mpsc::Sender<Vec<u8>>,
    },
    /// Bytes read from the connection, in order.
    Bytes { id: ConnectionId, bytes: Vec<u8> },
    /// The connection is gone (peer closed, error, or its writer was dropped).
    Closed { id: ConnectionId },
}

/// Accepts connections on `listener` for ever, each pumped by its own task into `events`.
///
/// Ends (with `Ok`) when `events`' receiver is dropped, or with the listener's error.
pub async fn accept_connections(
    listener: TcpListener,
    events: mpsc::Sender<ConnectionEvent>,
) -> io::Result<()> {
    let mut next_id: ConnectionId = 0;
    loop {
        let (stream, peer) = tokio::select! {
            accepted = listener.accept() => accepted?,
            () = events.closed() => return Ok(()),
        };
        let id = next_id;
        next_id += 1;
        let (writer, to_write) = mpsc::channel(CONNECTION_QUEUE_LEN);
        if events
            .send(ConnectionEvent::Opened { id, peer, writer })
            .await
            .is_err()
        {
            return Ok(());
        }
        tokio::spawn(pump_connection(id, stream, to_write, events.clone()));
    }
}

/// Copies one connection's bytes to `events` and `to_write`'s bytes to it, until either side ends.
async fn pump_connection(
    id: ConnectionId,
    mut stream: TcpStream,
    mut to_write: mpsc::Receiver<Vec<u8>>,
    events: mpsc::Sender<ConnectionEvent>,
) {
    let mut buffer = vec![0; READ_CHUNK_LEN];
    loop {
        tokio::select! {
            read = stream.read(&mut buffer) => match read {
                Ok(0) | Err(_) => break,
                Ok(n) => {
                    let bytes = buffer.get(..n).unwrap_or_default().to_vec();
                    if events.send(ConnectionEvent::Bytes { id, bytes }).await.is_err() {
                        break;
                    }
                }
            },
            bytes = to_write.recv() => match bytes {
                Some(bytes) => {
                    if stream.write_all(&bytes).await.is_err() {
                        break;
                    }
                }
                None => break,
            },
        }
    }
    let _ = stream.shutdown().await;
    let _ = events.send(ConnectionEvent::Closed { id }).await;
}

/// The first wait before reconnecting, ms.
pub const BACKOFF_INITIAL_MS: u64 = 100;

/// The longest wait between reconnection attempts, ms.
pub const BACKOFF_MAX_MS: u64 = 3_000;

/// How long a connection attempt (TCP connect and handshake) may take by default, ms.
pub const CONNECT_TIMEOUT_MS: u64 = 2_000;

/// Waits between connection attempts: doubling from `initial_ms` up to `max_ms`, back to
/// `initial_ms` after a session that came up.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Backoff {
    pub initial_ms: u64,
    pub max_ms: u64,
}

impl Default for Backoff {
    fn default() -> Self {
        Self {
            initial_ms: BACKOFF_INITIAL_MS,
            max_ms: BACKOFF_MAX_MS,
        }
    }
}

impl Backoff {
    /// The wait after `failures` consecutive failed attempts (1 = the first failure), ms.
    pub fn delay_ms(&self, failures: u32) -> u64 {
        let doublings = failures.saturating_sub(1).min(u64::BITS - 1);
        self.initial_ms
            .saturating_mul(1_u64 << doublings)
            .min(self.max_ms)
    }
}

/// A reconnecting initiator's settings.
#[derive(Clone, Debug)]
pub struct ClientConfig<Out> {
    pub addr: SocketAddr,
    pub psk: Psk,
    /// `Os` for real links; `Seeded(s)` gives attempt `n` the seed `s + n` (tests only).
    pub entropy: Entropy,
    /// Sent first on every new session (the `Hello`).
    pub greeting: Vec<Out>,
    pub backoff: Backoff,
    pub connect_timeout_ms: u64,
}

/// What a reconnecting client reports.
#[derive(Clone, Debug, PartialEq)]
pub enum ClientEvent<In> {
    /// A session is up (handshake done, greeting sent). `attempt` counts connection attempts from 1.
    Connected { attempt: u64 },
    /// An authenticated envelope from the peer.
    Message(Envelope<In>),
    /// A message from `outgoing` was written with this sequence number (the greeting's are not
    /// reported) at `t_ns` on the client's clock, read as soon as it was written: the peer's
    /// acknowledgement names it, which gives the round trip.
    Sent { seq: u32, t_ns: i64 },
    /// The session (or an attempt) ended; the next attempt follows after `retry_in_ms`.
    Disconnected { reason: String, retry_in_ms: u64 },
}

/// Keeps a session to `config.addr` up until `outgoing`'s sender or `events`' receiver is dropped:
/// connects, handshakes, sends the greeting, pumps messages both ways, and on any failure waits
/// (see [`Backoff`]) and starts again.
///
/// Messages queued in `outgoing` while no session is up are dropped when the next session starts:
/// a stale authority must never reach the locomotive late. Resend what is needed after
/// [`ClientEvent::Connected`]. `now_ns` reads the clock each [`ClientEvent::Sent`] is stamped
/// with.
pub async fn run_client<Out, In>(
    config: ClientConfig<Out>,
    mut outgoing: mpsc::Receiver<Out>,
    events: mpsc::Sender<ClientEvent<In>>,
    now_ns: impl Fn() -> i64 + Send + Sync,
) where
    Out: Serialize + Clone,
    In: DeserializeOwned,
{
    let mut failures: u32 = 0;
    let mut attempt: u64 = 0;
    loop {
        attempt += 1;
        let reason = match connect_once(&config, attempt).await {
            Ok(mut link) => {
                failures = 0;
                while outgoing.try_recv().is_ok() {}
                if events
                    .send(ClientEvent::Connected { attempt })
                    .await
                    .is_err()
                {
                    return;
                }
                let sent = |seq| {
                    let t_ns = now_ns();
                    Some(ClientEvent::Sent { seq, t_ns })
                };
                match pump(
                    &mut link,
                    &mut outgoing,
                    &events,
                    ClientEvent::Message,
                    &sent,
                )
                .await
                {
                    TcpLinkError::ChannelClosed => return,
                    ended => ended.to_string(),
                }
            }
            Err(e) => e.to_string(),
        };
        failures = failures.saturating_add(1);
        let retry_in_ms = config.backoff.delay_ms(failures);
        let event = ClientEvent::Disconnected {
            reason,
            retry_in_ms,
        };
        if events.send(event).await.is_err() {
            return;
        }
        tokio::select! {
            () = tokio::time::sleep(std::time::Duration::from_millis(retry_in_ms)) => {}
            () = events.closed() => return,
        }
    }
}

/// One connection attempt: TCP connect, handshake and greeting, within the connect timeout.
async fn connect_once<Out, In>(
    config: &ClientConfig<Out>,
    attempt: u64,
) -> Result<TcpLink<TcpStream, Out, In>, TcpLinkError>
where
    Out: Serialize + Clone,
    In: DeserializeOwned,
{
    let entropy = match config.entropy {
        Entropy::Os => Entropy::Os,
        Entropy::Seeded(seed) => Entropy::Seeded(seed.wrapping_add(attempt)),
    };
    let timeout = std::time::Duration::from_millis(config.connect_timeout_ms);
    let connect = async {
        let stream = TcpStream::connect(config.addr).await?;
        stream.set_nodelay(true)?;
        let mut link = TcpLink::initiate(stream, &config.psk, entropy).await?;
        for message in &config.greeting {
            link.send(message.clone()).await?;
        }
        Ok(link)
    };
    tokio::time::timeout(timeout, connect)
        .await
        .unwrap_or_else(|_| {
            Err(TcpLinkError::Io(io::Error::new(
                io::ErrorKind::TimedOut,
                format!(
                    "no session with {} within {} ms",
                    config.addr, config.connect_timeout_ms
                ),
            )))
        })
}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
mod tests {
    use super::*;
    use crate::protocol::{FromLoco, ToLoco};

    fn psk() -> Psk {
        Psk::from_bytes([9; 32])
    }

    #[test]
    fn the_backoff_doubles_up_to_its_limit() {
        let backoff = Backoff::default();
        let delays: Vec<u64> = (1..=7).map(|n| backoff.delay_ms(n)).collect();
        assert_eq!(delays, [100, 200, 400, 800, 1600, 3000, 3000]);
        assert_eq!(backoff.delay_ms(0), 100);
        assert_eq!(backoff.delay_ms(u32::MAX), 3000);
    }

    #[tokio::test(flavor = "current_thread")]
    async fn a_session_runs_over_an_in_memory_stream() {
        let (a, b) = tokio::io::duplex(64);
        let key = psk();
        let (controller, loco) = tokio::join!(
            TcpLink::<_, ToLoco, FromLoco>::initiate(a, &key, Entropy::Seeded(1)),
            TcpLink::<_, FromLoco, ToLoco>::respond(b, &key, Entropy::Seeded(2)),
        );
        let (mut controller, mut loco) = (controller.unwrap(), loco.unwrap());
        controller
            .send(ToLoco::Heartbeat { t_ns: 5 })
            .await
            .unwrap();
        assert_eq!(
            loco.next_message().await.unwrap(),
            Envelope::new(0, ToLoco::Heartbeat { t_ns: 5 })
        );
        loco.send(FromLoco::Ack { seq: 0 }).await.unwrap();
        assert_eq!(
            controller.next_message().await.unwrap(),
            Envelope::new(0, FromLoco::Ack { seq: 0 })
        );
        controller.shutdown().await.unwrap();
        assert!(matches!(
            loco.next_message().await,
            Err(TcpLinkError::PeerClosed)
        ));
    }

    #[tokio::test(flavor = "current_thread")]
    async fn a_wrong_key_fails_the_handshake_on_both_sides() {
        let (a, b) = tokio::io::duplex(64);
        let (wrong, key) = (Psk::from_bytes([1; 32]), psk());
        let (controller, loco) = tokio::join!(
            TcpLink::<_, ToLoco, FromLoco>::initiate(a, &wrong, Entropy::Os),
            async {
                let result = TcpLink::<_, FromLoco, ToLoco>::respond(b, &key, Entropy::Os).await;
                // Dropping the responder's stream is what the initiator sees.
                result.map(|_| ())
            },
        );
        assert!(matches!(
            loco,
            Err(TcpLinkError::SessionClosed(CloseReason::HandshakeFailed))
        ));
        assert!(matches!(controller, Err(TcpLinkError::PeerClosed)));
    }
}
