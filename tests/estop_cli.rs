//! `yardmaster estop` as the operator meets it: a lab with two locomotives, one bridge running on
//! loopback and one not; the running one is stopped and says so, the other is reported with its
//! reason, and the command fails.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::io::Write;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use firmware_bridge::config::BridgeConfig;
use firmware_bridge::node::BridgeNode;
use firmware_bridge::protocol::{AtoState, StopCause};
use firmware_bridge::secure::{Entropy, Psk};
use firmware_bridge::serve::{ArduinoLink, MonotonicClock, Server};

mod common;
use common::yardmaster;

const PATIENCE: Duration = Duration::from_secs(10);

/// A fresh folder for this test's lab.
fn lab_dir() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("yardmaster-estop-{}", std::process::id()));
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

/// Waits until `done` holds or the patience runs out.
fn wait_until(mut done: impl FnMut() -> bool) -> bool {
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

#[test]
fn estop_stops_the_running_bridge_and_reports_the_other() {
    let psk = Psk::from_hex(&"7e".repeat(32)).unwrap();
    let text = include_str!("../firmware-bridge/loco-bridge.example.toml");
    let config = BridgeConfig::parse("loco-bridge.toml", text, Path::new(".")).unwrap();
    let node = BridgeNode::new(1, psk.clone(), config.ato_config(), Entropy::Seeded(5));
    let server = Server::new(node, MonotonicClock::start());
    let status = server.status();
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    listener.set_nonblocking(true).unwrap();
    let address = listener.local_addr().unwrap();
    // A port nothing listens on: bound, then closed again.
    let silent = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    // The bridge runs on a thread of its own while the binary runs.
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
                tokio::spawn(async move { while fake.commands.recv().await.is_some() {} });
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
    let lab = include_str!("../lab.example.toml")
        .replacen("10.0.0.11:7401", &address.to_string(), 1)
        .replacen("10.0.0.12:7401", &silent.to_string(), 1);
    let lab_path = dir.join("lab.toml");
    std::fs::write(&lab_path, lab).unwrap();
    let lab_arg = lab_path.to_str().unwrap();

    assert_eq!(status.borrow().state, AtoState::Idle);
    let output = yardmaster(&["estop", "--lab", lab_arg]);
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stdout.contains(&format!("loco 1 (loco-1) at {address}: stopped")),
        "{stdout}"
    );
    assert!(
        stdout.contains(&format!(
            "loco 2 (loco-2) at {silent}: NOT STOPPED: cannot connect"
        )),
        "{stdout}"
    );
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("1 of 2 locomotives not confirmed stopped"),
        "{stderr}"
    );
    assert!(wait_until(
        || status.borrow().state == AtoState::Stopping(StopCause::EmergencyStop)
    ));

    // Only loco 1: it acknowledges again, and the command succeeds.
    let only = yardmaster(&["estop", "--lab", lab_arg, "--loco", "1"]);
    assert_eq!(only.status.code(), Some(0), "{only:?}");
    let unknown = yardmaster(&["estop", "--lab", lab_arg, "--loco", "9"]);
    assert_eq!(unknown.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&unknown.stderr).contains("names no locomotive 9"));

    stop.send(()).unwrap();
    let counters = bridge.join().unwrap();
    assert_eq!(counters.sessions_opened, 2);
    assert_eq!(counters.handshakes_failed, 0);
    std::fs::remove_dir_all(&dir).unwrap();
}
