//! The bridge's serve loop on a loopback TCP port with an in-memory Arduino: an emergency-stop
//! tool's session stops the locomotive; a session with the wrong key is closed and stops nothing;
//! a tool may not drive.
#![allow(clippy::unwrap_used, reason = "tests fail loudly")]

use std::net::SocketAddr;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::net::TcpListener;
use tokio::sync::{oneshot, watch};
use tokio::task::JoinHandle;

use firmware_bridge::arduino_link::{ArduinoEvent, ArduinoLink};
use firmware_bridge::clock::MonotonicClock;
use firmware_bridge::config::BridgeConfig;
use firmware_bridge::node::{BridgeNode, NodeCounters};
use firmware_bridge::protocol::{AtoState, LocoStatus, PeerRole, Refusal, StopCause, ToLoco};
use firmware_bridge::secure::{Entropy, Psk};
use firmware_bridge::serve::Server;
use firmware_bridge::tool::{PeerSession, ToolError, emergency_stop};

/// A guard against a hang, not a timing requirement.
const PATIENCE: Duration = Duration::from_secs(10);

fn psk() -> Psk {
    Psk::from_hex(&"5a".repeat(32)).unwrap()
}

struct Bridge {
    address: SocketAddr,
    status: watch::Receiver<LocoStatus>,
    /// Everything the bridge wrote to the Arduino.
    arduino: Arc<Mutex<String>>,
    collector: JoinHandle<()>,
    stop: oneshot::Sender<()>,
    task: JoinHandle<NodeCounters>,
}

impl Bridge {
    /// The example configuration's bridge on 127.0.0.1, an ephemeral port.
    async fn start() -> Bridge {
        let text = include_str!("../loco-bridge.example.toml");
        let config = BridgeConfig::parse("loco-bridge.toml", text, Path::new(".")).unwrap();
        let node = BridgeNode::new(config.loco, psk(), config.ato_config(), Entropy::Seeded(7));
        let server = Server::new(node, MonotonicClock::start());
        let status = server.status();
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let address = listener.local_addr().unwrap();
        let (link, mut fake) = ArduinoLink::in_memory();
        // A standing locomotive's Arduino: no ticks, a reading every 10 ms.
        let readings = fake.events.clone();
        tokio::spawn(async move {
            let mut period = tokio::time::interval(Duration::from_millis(10));
            for t_us in (0u64..).step_by(10_000) {
                period.tick().await;
                let line = format!("T 0 {t_us}\n").into_bytes();
                if readings.send(ArduinoEvent::Bytes(line)).await.is_err() {
                    return;
                }
            }
        });
        let arduino = Arc::new(Mutex::new(String::new()));
        let written = Arc::clone(&arduino);
        let collector = tokio::spawn(async move {
            while let Some(bytes) = fake.commands.recv().await {
                written
                    .lock()
                    .unwrap()
                    .push_str(&String::from_utf8(bytes).unwrap());
            }
        });
        let (stop, stopped) = oneshot::channel::<()>();
        let task = tokio::spawn(async move {
            let shutdown = async {
                let _ = stopped.await;
            };
            server.run(listener, link, shutdown).await.unwrap()
        });
        Bridge {
            address,
            status,
            arduino,
            collector,
            stop,
            task,
        }
    }

    /// Waits for a status with `state`.
    async fn wait_for_state(&mut self, state: AtoState) {
        tokio::time::timeout(PATIENCE, self.status.wait_for(|s| s.state == state))
            .await
            .unwrap()
            .unwrap();
    }

    /// Waits for `n` more ticks' statuses.
    async fn ticks(&mut self, n: usize) {
        for _ in 0..n {
            tokio::time::timeout(PATIENCE, self.status.changed())
                .await
                .unwrap()
                .unwrap();
        }
    }

    /// Everything written to the Arduino so far, as text.
    fn arduino_output(&self) -> String {
        self.arduino.lock().unwrap().clone()
    }

    /// Shuts the bridge down; its counters, and what it wrote to the Arduino on the way out.
    async fn shut_down(self) -> (NodeCounters, String) {
        let before = self.arduino_output().len();
        self.stop.send(()).unwrap();
        let counters = tokio::time::timeout(PATIENCE, self.task)
            .await
            .unwrap()
            .unwrap();
        tokio::time::timeout(PATIENCE, self.collector)
            .await
            .unwrap()
            .unwrap();
        let text = self.arduino.lock().unwrap().clone();
        (counters, text.get(before..).unwrap().to_owned())
    }
}

fn emergency_brake_lines(text: &str) -> usize {
    text.lines().filter(|l| *l == "X").count()
}

#[tokio::test]
async fn a_tool_session_stops_the_locomotive() {
    let mut bridge = Bridge::start().await;
    bridge.wait_for_state(AtoState::Idle).await;
    tokio::time::timeout(
        PATIENCE,
        emergency_stop(bridge.address, &psk(), "test tool", "test"),
    )
    .await
    .unwrap()
    .unwrap();
    bridge
        .wait_for_state(AtoState::Stopping(StopCause::EmergencyStop))
        .await;
    bridge.ticks(3).await;
    let output = bridge.arduino_output();
    assert!(emergency_brake_lines(&output) > 0, "{output}");
    let (counters, last) = bridge.shut_down().await;
    assert_eq!(counters.sessions_opened, 1);
    assert_eq!(counters.handshakes_failed, 0);
    assert_eq!(counters.refused, 0);
    // On the way out the bridge brakes too.
    assert!(last.ends_with("X\n"), "{last}");
}

#[tokio::test]
async fn a_session_with_the_wrong_key_is_closed_and_stops_nothing() {
    let mut bridge = Bridge::start().await;
    bridge.wait_for_state(AtoState::Idle).await;
    let wrong = Psk::from_hex(&"a5".repeat(32)).unwrap();
    let attempt = tokio::time::timeout(
        PATIENCE,
        PeerSession::connect(
            bridge.address,
            &wrong,
            Entropy::Seeded(3),
            PeerRole::Tool,
            "x",
        ),
    )
    .await
    .unwrap();
    assert!(
        matches!(attempt, Err(ToolError::HandshakeRefused)),
        "{:?}",
        attempt.err()
    );
    let e = tokio::time::timeout(
        PATIENCE,
        emergency_stop(
            bridge.address,
            &wrong,
            "intruder",
            "nobody else may stop it",
        ),
    )
    .await
    .unwrap()
    .unwrap_err();
    assert!(matches!(e, ToolError::HandshakeRefused), "{e}");
    bridge.ticks(5).await;
    assert_eq!(bridge.status.borrow().state, AtoState::Idle);
    let output = bridge.arduino_output();
    assert_eq!(emergency_brake_lines(&output), 0, "{output}");
    let (counters, _) = bridge.shut_down().await;
    assert_eq!(counters.sessions_opened, 2);
    assert_eq!(counters.handshakes_failed, 2);
}

#[tokio::test]
async fn a_tool_may_stop_but_not_drive() {
    let mut bridge = Bridge::start().await;
    let mut tool = tokio::time::timeout(
        PATIENCE,
        PeerSession::connect(
            bridge.address,
            &psk(),
            Entropy::Seeded(4),
            PeerRole::Tool,
            "panel",
        ),
    )
    .await
    .unwrap()
    .unwrap();
    let refused = tool.request(ToLoco::Resume).await.unwrap_err();
    assert!(
        matches!(refused, ToolError::Refused(Refusal::NotController(_))),
        "{refused}"
    );
    tool.request(ToLoco::EmergencyStop {
        reason: "panel button".to_owned(),
    })
    .await
    .unwrap();
    bridge
        .wait_for_state(AtoState::Stopping(StopCause::EmergencyStop))
        .await;
    drop(tool);
    let (counters, _) = bridge.shut_down().await;
    assert_eq!(counters.refused, 1);
}

#[tokio::test]
async fn a_connection_that_never_finishes_its_handshake_is_closed_as_overdue() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    let mut bridge = Bridge::start().await;
    bridge.wait_for_state(AtoState::Idle).await;
    // Half-open: a few bytes of nothing, then silence.
    let mut stream = tokio::net::TcpStream::connect(bridge.address)
        .await
        .unwrap();
    stream.write_all(&[0, 40, 1, 2]).await.unwrap();
    let mut buffer = [0u8; 64];
    // The bridge closes it (the read ends); the counters say why: overdue, not idle or failed.
    let read = tokio::time::timeout(PATIENCE, stream.read(&mut buffer))
        .await
        .unwrap();
    assert!(matches!(read, Ok(0) | Err(_)), "{read:?}");
    let (counters, _) = bridge.shut_down().await;
    assert_eq!(
        (counters.handshakes_overdue, counters.handshakes_failed),
        (1, 0),
        "{counters}"
    );
}
