//! A locomotive's bridge on loopback for the command-line tests: the real `loco-bridge` server
//! (`firmware_bridge::serve`) on a thread of its own, with an in-memory Arduino that answers every
//! command with the encoder of a standing locomotive; a tap that reads what the controller sends
//! it; and the lab folder the binary reads.

#![allow(dead_code, reason = "not every test file uses every helper")]

use std::io::{Read, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use firmware_bridge::arduino::{EncoderReading, FromArduino, encode_line};
use firmware_bridge::arduino_link::{ArduinoEvent, ArduinoLink};
use firmware_bridge::clock::MonotonicClock;
use firmware_bridge::config::BridgeConfig;
use firmware_bridge::link::LocoEndpoint;
use firmware_bridge::node::{BridgeNode, NodeCounters};
use firmware_bridge::protocol::{LocoStatus, ToLoco};
use firmware_bridge::secure::{Entropy, Psk};
use firmware_bridge::serve::Server;

/// How long a test waits for something that should happen at once.
pub const PATIENCE: Duration = Duration::from_secs(20);

/// The Arduino's reading period, µs.
const ENCODER_PERIOD_US: u64 = 10_000;

/// A bridge listening on a loopback port.
pub struct LoopbackBridge {
    pub address: std::net::SocketAddr,
    pub status: tokio::sync::watch::Receiver<LocoStatus>,
    stop: tokio::sync::oneshot::Sender<()>,
    thread: std::thread::JoinHandle<NodeCounters>,
}

impl LoopbackBridge {
    /// Locomotive `loco`'s bridge with key `psk`, configured as loco-bridge.example.toml says.
    pub fn start(loco: u16, psk: &Psk, seed: u64) -> Self {
        Self::start_on(
            loco,
            psk,
            seed,
            std::net::SocketAddr::from(([127, 0, 0, 1], 0)),
        )
    }

    /// The same bridge listening on `address` (port 0: any free one).
    pub fn start_on(loco: u16, psk: &Psk, seed: u64, address: std::net::SocketAddr) -> Self {
        let text = include_str!("../../../firmware-bridge/loco-bridge.example.toml");
        let config = BridgeConfig::parse("loco-bridge.toml", text, Path::new(".")).unwrap();
        let node = BridgeNode::new(
            loco,
            psk.clone(),
            config.ato_config(),
            Entropy::Seeded(seed),
        );
        let server = Server::new(node, MonotonicClock::start());
        let status = server.status();
        let listener = std::net::TcpListener::bind(address).unwrap();
        listener.set_nonblocking(true).unwrap();
        let address = listener.local_addr().unwrap();
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let thread = std::thread::Builder::new()
            .name("bridge".to_owned())
            .spawn(move || {
                let runtime = tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                    .unwrap();
                runtime.block_on(async move {
                    let listener = tokio::net::TcpListener::from_std(listener).unwrap();
                    let (link, mut fake) = ArduinoLink::in_memory();
                    tokio::spawn(async move {
                        let mut t_us = 0u64;
                        while fake.commands.recv().await.is_some() {
                            t_us += ENCODER_PERIOD_US;
                            let reading = EncoderReading { ticks: 0, t_us };
                            let line = encode_line(&FromArduino::Encoder(reading));
                            let _ = fake.events.try_send(ArduinoEvent::Bytes(line));
                        }
                    });
                    let shutdown = async {
                        let _ = stopped.await;
                    };
                    server.run(listener, link, shutdown).await.unwrap()
                })
            })
            .unwrap();
        Self {
            address,
            status,
            stop,
            thread,
        }
    }

    /// Shuts the bridge down; what it counted.
    pub fn stop(self) -> NodeCounters {
        self.stop.send(()).unwrap();
        self.thread.join().unwrap()
    }
}

/// A fresh folder for one test's lab, with its `keys/`.
pub fn lab_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("yardmaster-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("keys")).unwrap();
    dir
}

/// Writes `psk` as a key file only its owner may read.
pub fn write_key(path: &Path, psk: &Psk) {
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .unwrap();
    writeln!(file, "{}", psk.to_hex().as_str()).unwrap();
}

/// Waits until `done` holds or [`PATIENCE`] runs out; whether it held.
pub fn wait_until(mut done: impl FnMut() -> bool) -> bool {
    let step = Duration::from_millis(10);
    let mut waited = Duration::ZERO;
    while !done() {
        if waited > PATIENCE {
            return false;
        }
        std::thread::sleep(step);
        waited += step;
    }
    true
}

/// A loopback port nothing listens on (bound, then closed again).
pub fn free_port() -> std::net::SocketAddr {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
}

/// A tap on a locomotive's link: a loopback port in front of its bridge that passes the bytes both
/// ways and reads what the controller sends with a twin of the bridge's first session.
///
/// The twin is the responder the bridge's node opens for its first connection: the same key and
/// the same seeded entropy (a node's session 0 draws from the node's seed itself), so fed the
/// controller's bytes it answers the handshake as the bridge does, derives the same session keys
/// and opens every message the bridge opens. Later connections pass untapped.
pub struct LinkTap {
    pub address: std::net::SocketAddr,
    received: Arc<Mutex<Vec<ToLoco>>>,
}

impl LinkTap {
    /// A tap in front of the bridge at `bridge`, whose node has key `psk` and seed `seed`.
    pub fn start(bridge: std::net::SocketAddr, psk: &Psk, seed: u64) -> Self {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let address = listener.local_addr().unwrap();
        let received = Arc::new(Mutex::new(Vec::new()));
        let seen = Arc::clone(&received);
        let psk = psk.clone();
        std::thread::Builder::new()
            .name("link-tap".to_owned())
            .spawn(move || {
                let mut twin = Some(LocoEndpoint::responder(&psk, Entropy::Seeded(seed)).unwrap());
                for controller in listener.incoming() {
                    let Ok(controller) = controller else {
                        return;
                    };
                    let Ok(bridge) = std::net::TcpStream::connect(bridge) else {
                        return;
                    };
                    pass(
                        bridge.try_clone().unwrap(),
                        controller.try_clone().unwrap(),
                        None,
                    );
                    pass(
                        controller,
                        bridge,
                        twin.take().map(|t| (t, Arc::clone(&seen))),
                    );
                }
            })
            .unwrap();
        Self { address, received }
    }

    /// Every message the controller sent on the tapped session so far.
    pub fn received(&self) -> Vec<ToLoco> {
        self.received.lock().unwrap().clone()
    }
}

/// Copies `from` to `to` on a thread of its own until either end closes; with a twin, opens what
/// passes and keeps the messages.
fn pass(
    mut from: std::net::TcpStream,
    mut to: std::net::TcpStream,
    mut twin: Option<(LocoEndpoint, Arc<Mutex<Vec<ToLoco>>>)>,
) {
    std::thread::Builder::new()
        .name("link-tap-pass".to_owned())
        .spawn(move || {
            let mut buffer = [0u8; 4096];
            loop {
                let n = match from.read(&mut buffer) {
                    Ok(0) | Err(_) => break,
                    Ok(n) => n,
                };
                let bytes = &buffer[..n];
                if let Some((endpoint, seen)) = twin.as_mut() {
                    endpoint.receive(bytes);
                    // The twin's own answers are the bridge's, which the bridge sends itself.
                    let _ = endpoint.take_output();
                    while let Some(envelope) = endpoint.next_message() {
                        seen.lock().unwrap().push(envelope.message);
                    }
                }
                if to.write_all(bytes).is_err() {
                    break;
                }
            }
            let _ = to.shutdown(std::net::Shutdown::Both);
            let _ = from.shutdown(std::net::Shutdown::Both);
        })
        .unwrap();
}

/// Where lab.example.toml's `[[camera]]` sections begin.
pub const CAMERAS_MARKER: &str = "# The ceiling cameras, one section each";

/// lab.example.toml pointed at this repository's plan and `calibration`, the control port
/// `control`, locomotive 1's bridge at `bridge`, locomotive 2's nowhere, the Marvelmind modem at
/// `port` with the simulated lab's registration.
pub fn lab_toml(
    control: std::net::SocketAddr,
    bridge: std::net::SocketAddr,
    calibration: &Path,
    port: &str,
) -> String {
    lab_toml_with(control, [bridge, free_port()], calibration, port)
}

/// [`lab_toml`] with loco 2's bridge at `bridges[1]` too.
pub fn lab_toml_with(
    control: std::net::SocketAddr,
    bridges: [std::net::SocketAddr; 2],
    calibration: &Path,
    port: &str,
) -> String {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let example = include_str!("../../../lab.example.toml");
    // Without the ceiling cameras, which these labs do not have.
    let example = example
        .split_once(CAMERAS_MARKER)
        .map_or(example, |(before, _)| before);
    example
        .replacen("127.0.0.1:7400", &control.to_string(), 1)
        .replacen(
            "\"layout/test-field.toml\"",
            &format!("{:?}", repo.join("layout/test-field.toml")),
            1,
        )
        .replacen(
            "\"calibration/marvelmind.toml\"",
            &format!("{:?}", repo.join("calibration/sim/marvelmind.toml")),
            1,
        )
        .replacen("\"calibration/\"", &format!("{calibration:?}"), 1)
        .replacen(
            "\"/dev/serial/by-id/usb-Marvelmind_Robotics_Marvelmind_Modem-if00\"",
            &format!("{port:?}"),
            1,
        )
        .replacen("10.0.0.11:7401", &bridges[0].to_string(), 1)
        .replacen("10.0.0.12:7401", &bridges[1].to_string(), 1)
}
