//! The link over real TCP on loopback: a tiny responder that answers like a bridge (an `Ack` for
//! every message, a `Status` for every `Hello` and `Heartbeat`), a controller that talks to it, a
//! reconnecting client that survives the server's restart, and the byte-level accept loop the
//! `loco-bridge` binary uses.
//!
//! Every test runs under a generous overall timeout so a bug hangs nothing; none asserts a time.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::net::SocketAddr;
use std::time::Duration;

use firmware_bridge::link::LocoEndpoint;
use firmware_bridge::protocol::{AtoState, Envelope, FromLoco, LocoStatus, PeerRole, ToLoco};
use firmware_bridge::secure::{CloseReason, Entropy, Psk};
use firmware_bridge::tcp::{
    Backoff, ClientConfig, ClientEvent, ConnectionEvent, TcpLink, TcpLinkError, accept_connections,
    run_client,
};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::mpsc;

/// Guard against a hang; far above what any of these tests needs.
const TEST_TIMEOUT: Duration = Duration::from_secs(20);

fn psk() -> Psk {
    Psk::from_hex("3a5f0c7e1b9d2f4a6c8e0b1d3f5a7c9e2b4d6f8a0c1e3b5d7f9a2c4e6b8d0f13").unwrap()
}

fn status(t_ns: i64) -> LocoStatus {
    LocoStatus {
        loco: 3,
        t_ns,
        state: AtoState::Idle,
        order: None,
        move_index: None,
        along_mm: 0.0,
        speed_mm_per_s: 0.0,
        odometer_mm: 1234.5,
        encoder_ticks: 987,
        eoa_mm: 0.0,
        faults: Vec::new(),
        clock_offset_ns: None,
    }
}

/// What the tiny bridge answers to one message.
fn answers(envelope: &Envelope<ToLoco>) -> Vec<FromLoco> {
    let mut out = vec![FromLoco::Ack { seq: envelope.seq }];
    match envelope.message {
        ToLoco::Hello { .. } => out.push(FromLoco::Status(status(0))),
        ToLoco::Heartbeat { t_ns } => out.push(FromLoco::Status(status(t_ns))),
        _ => {}
    }
    out
}

/// Serves connections one after the other until aborted.
async fn serve(listener: TcpListener) {
    loop {
        let Ok((stream, _)) = listener.accept().await else {
            return;
        };
        let Ok(mut link) =
            TcpLink::<_, FromLoco, ToLoco>::respond(stream, &psk(), Entropy::Os).await
        else {
            continue;
        };
        while let Ok(envelope) = link.next_message().await {
            for answer in answers(&envelope) {
                if link.send(answer).await.is_err() {
                    break;
                }
            }
        }
    }
}

async fn listener() -> (TcpListener, SocketAddr) {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    (listener, addr)
}

fn hello() -> ToLoco {
    ToLoco::Hello {
        role: PeerRole::Controller,
        name: "test".to_owned(),
    }
}

#[tokio::test(flavor = "current_thread")]
async fn a_controller_talks_to_a_bridge_over_loopback() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let (listener, addr) = listener().await;
        let server = tokio::spawn(serve(listener));
        let stream = TcpStream::connect(addr).await.unwrap();
        let mut link = TcpLink::<_, ToLoco, FromLoco>::initiate(stream, &psk(), Entropy::Os)
            .await
            .unwrap();
        assert_eq!(link.send(hello()).await.unwrap(), 0);
        assert_eq!(
            link.next_message().await.unwrap().message,
            FromLoco::Ack { seq: 0 }
        );
        assert_eq!(
            link.next_message().await.unwrap().message,
            FromLoco::Status(status(0))
        );
        link.send(ToLoco::Heartbeat { t_ns: 42 }).await.unwrap();
        let replies = [
            link.next_message().await.unwrap(),
            link.next_message().await.unwrap(),
        ];
        assert_eq!(replies[0], Envelope::new(2, FromLoco::Ack { seq: 1 }));
        assert_eq!(replies[1], Envelope::new(3, FromLoco::Status(status(42))));
        assert_eq!(link.counters().dropped(), 0);
        server.abort();
    })
    .await
    .unwrap();
}

#[tokio::test(flavor = "current_thread")]
async fn a_forger_is_turned_away() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let (listener, addr) = listener().await;
        let server = tokio::spawn(serve(listener));
        let stream = TcpStream::connect(addr).await.unwrap();
        let forged = TcpLink::<_, ToLoco, FromLoco>::initiate(
            stream,
            &Psk::from_bytes([0; 32]),
            Entropy::Os,
        )
        .await;
        assert!(matches!(forged, Err(TcpLinkError::PeerClosed)));
        // The server goes on serving honest peers.
        let stream = TcpStream::connect(addr).await.unwrap();
        let mut link = TcpLink::<_, ToLoco, FromLoco>::initiate(stream, &psk(), Entropy::Os)
            .await
            .unwrap();
        link.send(hello()).await.unwrap();
        assert_eq!(
            link.next_message().await.unwrap().message,
            FromLoco::Ack { seq: 0 }
        );
        server.abort();
    })
    .await
    .unwrap();
}

/// The next event that is not a message received or sent, skipping those.
async fn next_connection_event(
    events: &mut mpsc::Receiver<ClientEvent<FromLoco>>,
) -> ClientEvent<FromLoco> {
    loop {
        let event = events.recv().await.unwrap();
        if !matches!(event, ClientEvent::Message(_) | ClientEvent::Sent { .. }) {
            return event;
        }
    }
}

#[tokio::test(flavor = "current_thread")]
async fn the_client_reconnects_after_the_bridge_restarts() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let (listener, addr) = listener().await;
        let server = tokio::spawn(serve(listener));
        let config = ClientConfig {
            addr,
            psk: psk(),
            entropy: Entropy::Os,
            greeting: vec![hello()],
            backoff: Backoff {
                initial_ms: 10,
                max_ms: 40,
            },
            connect_timeout_ms: 2_000,
        };
        let (to_bridge, outgoing) = mpsc::channel(16);
        let (events_tx, mut events) = mpsc::channel(16);
        let clock = firmware_bridge::clock::MonotonicClock::start();
        let client = tokio::spawn(run_client(config, outgoing, events_tx, move || {
            clock.now_ns()
        }));

        assert_eq!(
            events.recv().await.unwrap(),
            ClientEvent::Connected { attempt: 1 }
        );
        // The greeting's answers.
        assert_eq!(
            events.recv().await.unwrap(),
            ClientEvent::Message(Envelope::new(0, FromLoco::Ack { seq: 0 }))
        );
        assert_eq!(
            events.recv().await.unwrap(),
            ClientEvent::Message(Envelope::new(1, FromLoco::Status(status(0))))
        );
        // The heartbeat goes out as seq 1 (the greeting was 0), and its acknowledgement names it.
        to_bridge.send(ToLoco::Heartbeat { t_ns: 7 }).await.unwrap();
        assert!(matches!(
            events.recv().await.unwrap(),
            ClientEvent::Sent { seq: 1, .. }
        ));
        assert_eq!(
            events.recv().await.unwrap(),
            ClientEvent::Message(Envelope::new(2, FromLoco::Ack { seq: 1 }))
        );

        // The bridge goes away: the session ends, and attempts fail until it is back.
        server.abort();
        let _ = server.await;
        let ClientEvent::Disconnected { retry_in_ms, .. } =
            next_connection_event(&mut events).await
        else {
            panic!("expected a disconnection");
        };
        assert_eq!(retry_in_ms, 10);
        let restarted = TcpListener::bind(addr).await.unwrap();
        let server = tokio::spawn(serve(restarted));
        let attempt = loop {
            match next_connection_event(&mut events).await {
                ClientEvent::Connected { attempt } => break attempt,
                ClientEvent::Disconnected { retry_in_ms, .. } => {
                    assert!((10..=40).contains(&retry_in_ms));
                }
                ClientEvent::Message(_) | ClientEvent::Sent { .. } => unreachable!(),
            }
        };
        assert!(attempt >= 2);
        // A new session: sequence numbers start again, the greeting went first.
        assert_eq!(
            events.recv().await.unwrap(),
            ClientEvent::Message(Envelope::new(0, FromLoco::Ack { seq: 0 }))
        );
        assert_eq!(
            events.recv().await.unwrap(),
            ClientEvent::Message(Envelope::new(1, FromLoco::Status(status(0))))
        );
        to_bridge.send(ToLoco::Heartbeat { t_ns: 8 }).await.unwrap();
        assert!(matches!(
            events.recv().await.unwrap(),
            ClientEvent::Sent { seq: 1, .. }
        ));
        assert_eq!(
            events.recv().await.unwrap(),
            ClientEvent::Message(Envelope::new(2, FromLoco::Ack { seq: 1 }))
        );
        assert_eq!(
            events.recv().await.unwrap(),
            ClientEvent::Message(Envelope::new(3, FromLoco::Status(status(8))))
        );

        // Dropping the sender ends the client.
        drop(to_bridge);
        client.await.unwrap();
        server.abort();
    })
    .await
    .unwrap();
}

#[tokio::test(flavor = "current_thread")]
async fn the_accept_loop_hands_raw_bytes_to_the_session_owner() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let (listener, addr) = listener().await;
        let (events_tx, mut events) = mpsc::channel(16);
        let acceptor = tokio::spawn(accept_connections(listener, events_tx));
        let controller = tokio::spawn(async move {
            let stream = TcpStream::connect(addr).await.unwrap();
            let mut link = TcpLink::<_, ToLoco, FromLoco>::initiate(stream, &psk(), Entropy::Os)
                .await
                .unwrap();
            link.send(hello()).await.unwrap();
            let ack = link.next_message().await.unwrap();
            link.shutdown().await.unwrap();
            ack
        });

        // The session owner: one responder endpoint per connection, fed raw bytes.
        let ConnectionEvent::Opened { id, writer, .. } = events.recv().await.unwrap() else {
            panic!("expected a connection");
        };
        assert_eq!(id, 0);
        let mut loco = LocoEndpoint::responder(&psk(), Entropy::Os).unwrap();
        let mut hellos = 0;
        loop {
            match events.recv().await.unwrap() {
                ConnectionEvent::Bytes { id: 0, bytes } => {
                    loco.receive(&bytes);
                    while let Some(envelope) = loco.next_message() {
                        assert_eq!(envelope.message, hello());
                        hellos += 1;
                        loco.send(FromLoco::Ack { seq: envelope.seq }).unwrap();
                    }
                    writer.send(loco.take_output()).await.unwrap();
                }
                ConnectionEvent::Closed { id: 0 } => break,
                other => panic!("unexpected {other:?}"),
            }
        }
        assert_eq!(hellos, 1);
        assert_eq!(
            controller.await.unwrap(),
            Envelope::new(0, FromLoco::Ack { seq: 0 })
        );
        assert!(!matches!(
            loco.state(),
            firmware_bridge::link::SessionState::Closed(CloseReason::HandshakeFailed)
        ));
        drop(events);
        acceptor.await.unwrap().unwrap();
    })
    .await
    .unwrap();
}
