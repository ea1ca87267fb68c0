//! The controller's TCP link to one locomotive's bridge, on a thread of its own.
//!
//! A [`LinkClient`] keeps a Noise session (the locomotive's pre-shared key, pattern
//! `Noise_NNpsk0_25519_ChaChaPoly_BLAKE2s`, see `firmware_bridge::secure`) to the bridge's address
//! up: it connects over TCP, completes the handshake, introduces itself with
//! `Hello { role, name }`, and after any failure reconnects with back-off, 100 ms doubling to 3 s
//! (`firmware_bridge::tcp::run_client`). The runtime sends [`ToLoco`] messages with
//! [`LinkClient::send`] and reads [`LinkEvent`]s, stamped with the clock it handed in on arrival
//! (and each message's going out, [`LinkEvent::Sent`], by the same clock as it is written, so that
//! its acknowledgement gives the round trip).
//!
//! Threading: the client runs a current-thread tokio runtime on a `std::thread::Builder` thread.
//! Both queues are bounded. Outgoing: [`OUTGOING_QUEUE`] messages; `send` fails when full (the
//! runtime resends at 20 Hz anyway), and messages queued while no session is up are dropped when
//! the next one starts, so a stale authority never arrives late. Incoming: [`EVENT_QUEUE`] events;
//! when the consumer falls that far behind, new events are dropped and counted
//! ([`LinkClient::dropped_events`]).

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;
use std::time::Duration as StdDuration;

use firmware_bridge::protocol::{Envelope, FromLoco, PeerRole, ToLoco};
use firmware_bridge::secure::{Entropy, Psk};
use firmware_bridge::tcp::{
    BACKOFF_INITIAL_MS, BACKOFF_MAX_MS, Backoff, CONNECT_TIMEOUT_MS, ClientConfig, ClientEvent,
    run_client,
};
use tokio::sync::{mpsc, oneshot};

use crate::measure::LocoId;
use crate::time::{Clock, Timestamp};

/// Messages the runtime may queue ahead of the link thread before `send` fails.
pub const OUTGOING_QUEUE: usize = 64;
/// Events the consumer may fall behind by before new ones are dropped.
pub const EVENT_QUEUE: usize = 1024;

/// How to reach one locomotive's bridge.
#[derive(Clone, Debug)]
pub struct LinkConfig {
    pub addr: SocketAddr,
    pub psk: Psk,
    /// `Controller` for yardmaster's runtime, `Tool` for an emergency-stop session.
    pub role: PeerRole,
    /// The name sent in the `Hello` (shown in the bridge's log).
    pub name: String,
    pub backoff_initial_ms: u64,
    pub backoff_max_ms: u64,
    /// How long a TCP connect plus handshake may take before the attempt counts as failed.
    pub connect_timeout_ms: u64,
}

impl LinkConfig {
    /// A controller session to `addr` with the default back-off and timeout.
    pub fn controller(addr: SocketAddr, psk: Psk) -> Self {
        Self {
            addr,
            psk,
            role: PeerRole::Controller,
            name: "yardmaster".to_owned(),
            backoff_initial_ms: BACKOFF_INITIAL_MS,
            backoff_max_ms: BACKOFF_MAX_MS,
            connect_timeout_ms: CONNECT_TIMEOUT_MS,
        }
    }
}

/// What the link thread reports, stamped on arrival.
#[derive(Clone, Debug, PartialEq)]
pub enum LinkEvent {
    /// A session is up and the `Hello` sent; `attempt` counts connection attempts from 1.
    Connected { t: Timestamp, attempt: u64 },
    /// An authenticated envelope from the locomotive.
    Message {
        t: Timestamp,
        envelope: Envelope<FromLoco>,
    },
    /// A message [`LinkClient::send`] queued went out with sequence number `seq` (numbered from
    /// the greeting's 0 in each session); the bridge's `Ack` or `Refused` names it back, so the
    /// two stamps give the link's round trip.
    Sent { t: Timestamp, seq: u32 },
    /// The session or an attempt failed; the next attempt follows in `retry_in_ms`.
    Disconnected {
        t: Timestamp,
        reason: String,
        retry_in_ms: u64,
    },
}

/// Messages sent and not yet answered that [`RoundTrips`] remembers (a bridge answers each within
/// a link period; 64 is three seconds of the controller's 20 Hz).
pub const UNANSWERED: usize = 64;
/// The round trips [`RoundTrips::median`] is taken over: the last second's at 20 Hz.
pub const ROUND_TRIPS: usize = 20;

/// A link's round trips, from its events: each [`LinkEvent::Sent`] to the `Ack` or `Refused`
/// naming its sequence number. Sequence numbers restart with each session, so a session's start
/// or end forgets what is unanswered, and the round trips measured.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RoundTrips {
    /// Sent and not answered yet, oldest first.
    unanswered: std::collections::VecDeque<(u32, Timestamp)>,
    /// The newest round trips, oldest first.
    recent: std::collections::VecDeque<crate::time::Duration>,
}

impl RoundTrips {
    pub fn observe(&mut self, event: &LinkEvent) {
        match event {
            // A session's end forgets its round trips too: Health shows none while it is down.
            LinkEvent::Connected { .. } | LinkEvent::Disconnected { .. } => {
                self.unanswered.clear();
                self.recent.clear();
            }
            LinkEvent::Sent { t, seq } => {
                if self.unanswered.len() == UNANSWERED {
                    self.unanswered.pop_front();
                }
                self.unanswered.push_back((*seq, *t));
            }
            LinkEvent::Message { t, envelope } => {
                let (FromLoco::Ack { seq } | FromLoco::Refused { seq, .. }) = envelope.message
                else {
                    return;
                };
                let Some(at) = self.unanswered.iter().position(|(s, _)| *s == seq) else {
                    return;
                };
                // The bridge answers in order: anything older went unanswered for good.
                let Some((_, sent)) = self.unanswered.drain(..=at).next_back() else {
                    return;
                };
                if self.recent.len() == ROUND_TRIPS {
                    self.recent.pop_front();
                }
                self.recent.push_back(*t - sent);
            }
        }
    }

    /// The median of the last [`ROUND_TRIPS`] round trips; `None` before the first.
    pub fn median(&self) -> Option<crate::time::Duration> {
        let mut sorted: Vec<_> = self.recent.iter().copied().collect();
        sorted.sort();
        sorted.get(sorted.len() / 2).copied()
    }
}

/// Why a message could not be queued.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum LinkSendError {
    #[error("{loco}: the link's outgoing queue of {OUTGOING_QUEUE} messages is full")]
    QueueFull { loco: LocoId },
    #[error("{loco}: the link thread has stopped")]
    Stopped { loco: LocoId },
}

/// The controller's link to one locomotive, run on its own thread.
pub struct LinkClient {
    loco: LocoId,
    outgoing: mpsc::Sender<ToLoco>,
    events: Receiver<LinkEvent>,
    dropped: Arc<AtomicU64>,
    stop: Option<oneshot::Sender<()>>,
    thread: Option<JoinHandle<()>>,
}

impl LinkClient {
    /// Starts the link thread for `loco`; arrivals are stamped with `clock`.
    pub fn spawn(loco: LocoId, config: LinkConfig, clock: Arc<dyn Clock>) -> std::io::Result<Self> {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_io()
            .enable_time()
            .build()?;
        let (outgoing, outgoing_rx) = mpsc::channel(OUTGOING_QUEUE);
        let (event_tx, events) = sync_channel(EVENT_QUEUE);
        let (stop, stop_rx) = oneshot::channel();
        let dropped = Arc::new(AtomicU64::new(0));
        let forwarder = Forwarder {
            clock,
            sender: event_tx,
            dropped: Arc::clone(&dropped),
        };
        let client_config = ClientConfig {
            addr: config.addr,
            psk: config.psk,
            entropy: Entropy::Os,
            greeting: vec![ToLoco::Hello {
                role: config.role,
                name: config.name,
            }],
            backoff: Backoff {
                initial_ms: config.backoff_initial_ms,
                max_ms: config.backoff_max_ms,
            },
            connect_timeout_ms: config.connect_timeout_ms,
        };
        let thread = std::thread::Builder::new()
            .name(format!("link-{loco}"))
            .spawn(move || {
                runtime.block_on(run(client_config, outgoing_rx, forwarder, stop_rx));
            })?;
        Ok(Self {
            loco,
            outgoing,
            events,
            dropped,
            stop: Some(stop),
            thread: Some(thread),
        })
    }

    pub fn loco(&self) -> LocoId {
        self.loco
    }

    /// Queues a message for the current session (see the module docs for what happens while
    /// disconnected).
    pub fn send(&self, message: ToLoco) -> Result<(), LinkSendError> {
        self.outgoing.try_send(message).map_err(|e| match e {
            mpsc::error::TrySendError::Full(_) => LinkSendError::QueueFull { loco: self.loco },
            mpsc::error::TrySendError::Closed(_) => LinkSendError::Stopped { loco: self.loco },
        })
    }

    /// The next event if one is waiting.
    pub fn try_event(&self) -> Option<LinkEvent> {
        self.events.try_recv().ok()
    }

    /// The next event, waiting up to `timeout`.
    pub fn event_timeout(&self, timeout: StdDuration) -> Option<LinkEvent> {
        self.events.recv_timeout(timeout).ok()
    }

    /// Events dropped because the consumer fell [`EVENT_QUEUE`] events behind.
    pub fn dropped_events(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

impl Drop for LinkClient {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            // The thread may have ended already; then there is nobody to tell.
            let _ = stop.send(());
        }
        if let Some(thread) = self.thread.take() {
            // A panicked link thread has nothing left to clean up.
            let _ = thread.join();
        }
    }
}

/// Stamps the client's events and hands them to the consumer's bounded queue.
struct Forwarder {
    clock: Arc<dyn Clock>,
    sender: SyncSender<LinkEvent>,
    dropped: Arc<AtomicU64>,
}

impl Forwarder {
    /// Returns false once the consumer is gone.
    fn forward(&self, event: ClientEvent<FromLoco>) -> bool {
        let t = self.clock.now();
        let event = match event {
            ClientEvent::Connected { attempt } => LinkEvent::Connected { t, attempt },
            ClientEvent::Message(envelope) => LinkEvent::Message { t, envelope },
            ClientEvent::Sent { seq, t_ns } => LinkEvent::Sent {
                t: Timestamp::from_ns(t_ns),
                seq,
            },
            ClientEvent::Disconnected {
                reason,
                retry_in_ms,
            } => LinkEvent::Disconnected {
                t,
                reason,
                retry_in_ms,
            },
        };
        match self.sender.try_send(event) {
            Ok(()) => true,
            Err(TrySendError::Full(_)) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
                true
            }
            Err(TrySendError::Disconnected(_)) => false,
        }
    }
}

/// The link thread's task: the reconnecting client, its events forwarded, until told to stop.
/// A message's going out is stamped by the client as it is written; the rest as forwarded, which
/// is once the client's task yields (after at most a few more messages written).
async fn run(
    config: ClientConfig<ToLoco>,
    outgoing: mpsc::Receiver<ToLoco>,
    forwarder: Forwarder,
    stop: oneshot::Receiver<()>,
) {
    let (client_events, mut client_rx) = mpsc::channel(OUTGOING_QUEUE);
    let clock = Arc::clone(&forwarder.clock);
    let now_ns = move || clock.now().t_ns;
    let forward = async {
        while let Some(event) = client_rx.recv().await {
            if !forwarder.forward(event) {
                return;
            }
        }
    };
    tokio::select! {
        () = run_client(config, outgoing, client_events, now_ns) => {}
        () = forward => {}
        _ = stop => {}
    }
}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
mod tests {
    use super::*;
    use crate::time::VirtualClock;
    use firmware_bridge::protocol::{AtoState, LocoStatus};
    use firmware_bridge::tcp::TcpLink;
    use tokio::net::TcpListener;

    /// Far longer than any event here takes; only a bug waits this long.
    const PATIENCE: StdDuration = StdDuration::from_secs(10);

    fn psk() -> Psk {
        Psk::from_bytes([0x5c; 32])
    }

    fn status() -> LocoStatus {
        LocoStatus {
            loco: 1,
            t_ns: 0,
            state: AtoState::Idle,
            order: None,
            move_index: None,
            along_mm: 0.0,
            speed_mm_per_s: 0.0,
            odometer_mm: 0.0,
            encoder_ticks: 0,
            eoa_mm: 0.0,
            faults: Vec::new(),
            clock_offset_ns: None,
        }
    }

    /// A bridge stand-in on its own thread: answers every message with an `Ack`, and a `Hello`
    /// also with a `Status`; serves `sessions` connections, then stops.
    fn bridge(sessions: usize) -> (SocketAddr, std::thread::JoinHandle<Vec<ToLoco>>) {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let listener = runtime.block_on(TcpListener::bind("127.0.0.1:0")).unwrap();
        let addr = listener.local_addr().unwrap();
        let thread = std::thread::Builder::new()
            .name("test-bridge".to_owned())
            .spawn(move || {
                runtime.block_on(async move {
                    let mut received = Vec::new();
                    for _ in 0..sessions {
                        let (stream, _) = listener.accept().await.unwrap();
                        let mut link =
                            TcpLink::<_, FromLoco, ToLoco>::respond(stream, &psk(), Entropy::Os)
                                .await
                                .unwrap();
                        // One session: the hello and one more message, then hang up.
                        for _ in 0..2 {
                            let envelope = link.next_message().await.unwrap();
                            link.send(FromLoco::Ack { seq: envelope.seq })
                                .await
                                .unwrap();
                            if matches!(envelope.message, ToLoco::Hello { .. }) {
                                link.send(FromLoco::Status(status())).await.unwrap();
                            }
                            received.push(envelope.message);
                        }
                        link.shutdown().await.unwrap();
                    }
                    received
                })
            })
            .unwrap();
        (addr, thread)
    }

    fn next_event(client: &LinkClient) -> LinkEvent {
        client.event_timeout(PATIENCE).unwrap()
    }

    #[test]
    fn the_client_greets_talks_and_reconnects() {
        let (addr, bridge) = bridge(2);
        let clock = Arc::new(VirtualClock::new(Timestamp::from_ms(5)));
        let mut config = LinkConfig::controller(addr, psk());
        config.backoff_initial_ms = 10;
        let client = LinkClient::spawn(LocoId(1), config, clock.clone()).unwrap();
        for session in 0..2_u64 {
            let LinkEvent::Connected { t, attempt } = next_event(&client) else {
                panic!("expected a session");
            };
            assert_eq!(t, Timestamp::from_ms(5 + 2 * session as i64));
            assert_eq!(attempt, session + 1);
            let replies: Vec<FromLoco> = (0..2)
                .map(|_| match next_event(&client) {
                    LinkEvent::Message { envelope, .. } => envelope.message,
                    other => panic!("unexpected {other:?}"),
                })
                .collect();
            assert_eq!(
                replies,
                [FromLoco::Ack { seq: 0 }, FromLoco::Status(status())]
            );
            // The heartbeat goes out as seq 1 (the hello was 0), stamped, and its ack names it.
            clock.advance_to(Timestamp::from_ms(7));
            client.send(ToLoco::Heartbeat { t_ns: 9 }).unwrap();
            let sent = next_event(&client);
            assert_eq!(
                sent,
                LinkEvent::Sent {
                    t: Timestamp::from_ms(7),
                    seq: 1
                }
            );
            let LinkEvent::Message { envelope, .. } = next_event(&client) else {
                panic!("expected the heartbeat's ack");
            };
            assert_eq!(envelope.message, FromLoco::Ack { seq: 1 });
            // The bridge hangs up after two messages.
            let LinkEvent::Disconnected { retry_in_ms, .. } = next_event(&client) else {
                panic!("expected the hang-up");
            };
            assert_eq!(retry_in_ms, 10);
        }
        let hello = ToLoco::Hello {
            role: PeerRole::Controller,
            name: "yardmaster".to_owned(),
        };
        let heartbeat = ToLoco::Heartbeat { t_ns: 9 };
        assert_eq!(
            bridge.join().unwrap(),
            [hello.clone(), heartbeat.clone(), hello, heartbeat]
        );
        assert_eq!(client.dropped_events(), 0);
        drop(client);
    }

    #[test]
    fn round_trips_pair_each_message_sent_with_the_answer_naming_it() {
        let ms = Timestamp::from_ms;
        let answer = |t, message| LinkEvent::Message {
            t: ms(t),
            envelope: Envelope::new(0, message),
        };
        let mut trips = RoundTrips::default();
        assert_eq!(trips.median(), None);
        for event in [
            LinkEvent::Connected {
                t: ms(0),
                attempt: 1,
            },
            LinkEvent::Sent { t: ms(10), seq: 1 },
            LinkEvent::Sent { t: ms(11), seq: 2 },
            // A status is no answer; an ack of nothing sent is ignored.
            answer(12, FromLoco::Status(status())),
            answer(13, FromLoco::Ack { seq: 9 }),
            answer(14, FromLoco::Ack { seq: 1 }),
            answer(
                17,
                FromLoco::Refused {
                    seq: 2,
                    reason: firmware_bridge::protocol::Refusal::Moving,
                },
            ),
        ] {
            trips.observe(&event);
        }
        // 4 ms and 6 ms: the median of two is the upper.
        assert_eq!(trips.median(), Some(crate::time::Duration::from_ms(6)));
        // Seq 4 is answered before seq 3: 3 went unanswered, and is not paired later.
        trips.observe(&LinkEvent::Sent { t: ms(20), seq: 3 });
        trips.observe(&LinkEvent::Sent { t: ms(21), seq: 4 });
        trips.observe(&answer(22, FromLoco::Ack { seq: 4 }));
        trips.observe(&answer(23, FromLoco::Ack { seq: 3 }));
        assert_eq!(trips.median(), Some(crate::time::Duration::from_ms(4)));
        // A session's end forgets the round trips, and a new session numbers from 0 again: what
        // was unanswered is forgotten.
        trips.observe(&LinkEvent::Sent { t: ms(30), seq: 5 });
        trips.observe(&LinkEvent::Disconnected {
            t: ms(31),
            reason: "gone".to_owned(),
            retry_in_ms: 100,
        });
        assert_eq!(trips.median(), None);
        trips.observe(&answer(40, FromLoco::Ack { seq: 5 }));
        assert_eq!(trips.median(), None);
        // Only the newest ROUND_TRIPS count.
        for i in 0..ROUND_TRIPS as u32 {
            let t = 100 + 10 * i64::from(i);
            trips.observe(&LinkEvent::Sent { t: ms(t), seq: i });
            trips.observe(&answer(t + 2, FromLoco::Ack { seq: i }));
        }
        assert_eq!(trips.median(), Some(crate::time::Duration::from_ms(2)));
    }

    #[test]
    fn an_unreachable_bridge_is_retried_with_growing_waits() {
        // A port nobody listens on: bind, note the address, close.
        let addr = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap();
        let clock = Arc::new(VirtualClock::new(Timestamp::ZERO));
        let mut config = LinkConfig::controller(addr, psk());
        config.backoff_initial_ms = 1;
        config.backoff_max_ms = 4;
        let client = LinkClient::spawn(LocoId(2), config, clock).unwrap();
        let waits: Vec<u64> = (0..4)
            .map(|_| match next_event(&client) {
                LinkEvent::Disconnected { retry_in_ms, .. } => retry_in_ms,
                other => panic!("unexpected {other:?}"),
            })
            .collect();
        assert_eq!(waits, [1, 2, 4, 4]);
        assert!(matches!(
            client.send(ToLoco::Resume),
            Ok(()) | Err(LinkSendError::QueueFull { .. })
        ));
    }
}
