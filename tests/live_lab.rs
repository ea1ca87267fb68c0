//! The live controller as the operator meets it: `yardmaster run --lab` links to a bridge running on
//! loopback, `yardmaster order --lab` hands it a request on the control port, the bridge receives
//! the order and is granted authority; a second order while the first runs is refused with the
//! reason.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::io::Write;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use firmware_bridge::arduino::{EncoderReading, FromArduino, encode_line};
use firmware_bridge::config::BridgeConfig;
use firmware_bridge::node::BridgeNode;
use firmware_bridge::protocol::AtoState;
use firmware_bridge::secure::{Entropy, Psk};
use firmware_bridge::serve::{ArduinoEvent, ArduinoLink, MonotonicClock, Server};

mod common;
use common::yardmaster;

const PATIENCE: Duration = Duration::from_secs(20);

fn lab_dir() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("yardmaster-live-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("keys")).unwrap();
    dir
}

fn write_key(path: &Path, psk: &Psk) {
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .unwrap();
    writeln!(file, "{}", psk.to_hex()).unwrap();
}

fn wait_until(mut done: impl FnMut() -> bool) -> bool {
    let step = Duration::from_millis(20);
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

/// A port nothing listens on (bound, then closed again).
fn free_port() -> std::net::SocketAddr {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
}

#[test]
fn run_lab_takes_an_order_from_the_control_port_and_dispatches_it_to_the_bridge() {
    let psk = Psk::from_hex(&"3c".repeat(32)).unwrap();
    let text = include_str!("../firmware-bridge/loco-bridge.example.toml");
    let config = BridgeConfig::parse("loco-bridge.toml", text, Path::new(".")).unwrap();
    let node = BridgeNode::new(1, psk.clone(), config.ato_config(), Entropy::Seeded(9));
    let server = Server::new(node, MonotonicClock::start());
    let status = server.status();
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    listener.set_nonblocking(true).unwrap();
    let address = listener.local_addr().unwrap();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let bridge = std::thread::Builder::new()
        .name("bridge".to_owned())
        .spawn(move || {
            let runtime = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .unwrap();
            runtime.block_on(async move {
                let listener = tokio::net::TcpListener::from_std(listener).unwrap();
                let (link, mut fake) = ArduinoLink::in_memory();
                // A standing locomotive's Arduino: every command answered with its encoder.
                tokio::spawn(async move {
                    let mut t_us = 0u64;
                    while fake.commands.recv().await.is_some() {
                        t_us += 10_000;
                        let line =
                            encode_line(&FromArduino::Encoder(EncoderReading { ticks: 0, t_us }));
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

    let dir = lab_dir();
    write_key(&dir.join("keys/loco-1.key"), &psk);
    write_key(&dir.join("keys/loco-2.key"), &psk);
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let control = free_port();
    let lab = include_str!("../lab.example.toml")
        .replacen("127.0.0.1:7400", &control.to_string(), 1)
        .replacen(
            "\"layout/test-field.toml\"",
            &format!("{:?}", repo.join("layout/test-field.toml")),
            1,
        )
        .replacen(
            "\"calibration/\"",
            &format!("{:?}", repo.join("calibration")),
            1,
        )
        .replacen("10.0.0.11:7401", &address.to_string(), 1)
        .replacen("10.0.0.12:7401", &free_port().to_string(), 1);
    let lab_path = dir.join("lab.toml");
    std::fs::write(&lab_path, lab).unwrap();
    let lab_arg = lab_path.to_str().unwrap();

    let mut controller = std::process::Command::new(env!("CARGO_BIN_EXE_yardmaster"))
        .args(["run", "--lab", lab_arg, "--duration-s", "30"])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    assert!(
        wait_until(|| std::net::TcpStream::connect(control).is_ok()),
        "the controller never opened its control port"
    );
    let order = [
        "order",
        "--lab",
        lab_arg,
        "--loco",
        "1",
        "--from",
        "arrival-2-stop",
        "--to",
        "dead-end-stop",
    ];
    let sent = yardmaster(&order);
    let stderr = String::from_utf8_lossy(&sent.stderr);
    assert!(sent.status.success(), "{stderr}");
    assert!(
        stderr.contains("sent: the controller took it as order 1 (1 moves)"),
        "{stderr}"
    );
    // The bridge has the order and the authority to run it.
    assert!(
        wait_until(|| {
            let s = status.borrow();
            s.order == Some(1) && s.state == AtoState::Driving && s.eoa_mm > 1000.0
        }),
        "{:?}",
        status.borrow()
    );
    // A second order while the first runs is refused, with the reason.
    let again = yardmaster(&order);
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert_eq!(again.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("refused it") && stderr.contains("still running order 1"),
        "{stderr}"
    );
    controller.kill().unwrap();
    let log = controller.wait_with_output().unwrap();
    let log = String::from_utf8_lossy(&log.stderr);
    assert!(log.contains("loco 1: link up"), "{log}");
    assert!(log.contains("accepted as order 1"), "{log}");
    stop.send(()).unwrap();
    bridge.join().unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
}
