//! The live controller as the operator meets it: `yardmaster run --lab` links to a bridge running on
//! loopback, `yardmaster order --lab` hands it a request on the control port, the bridge receives
//! the order and is granted authority; a second order while the first runs is refused with the
//! reason.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::path::Path;

use firmware_bridge::protocol::AtoState;
use firmware_bridge::secure::Psk;

mod common;
use common::bridge::{LoopbackBridge, free_port, lab_dir, wait_until, write_key};
use common::yardmaster;

#[test]
fn run_lab_takes_an_order_from_the_control_port_and_dispatches_it_to_the_bridge() {
    let psk = Psk::from_hex(&"3c".repeat(32)).unwrap();
    let bridge = LoopbackBridge::start(1, &psk, 9);
    let address = bridge.address;
    let status = bridge.status.clone();

    let dir = lab_dir("live");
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
    bridge.stop();
    std::fs::remove_dir_all(&dir).unwrap();
}
