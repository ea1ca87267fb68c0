//! `yardmaster estop` as the operator meets it: a lab with two locomotives, one bridge running on
//! loopback and one not; the running one is stopped and says so, the other is reported with its
//! reason, and the command fails.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use firmware_bridge::protocol::{AtoState, StopCause};
use firmware_bridge::secure::Psk;

use crate::common;
use common::bridge::{LoopbackBridge, free_port, lab_dir, wait_until, write_key};
use common::yardmaster;

#[test]
fn estop_stops_the_running_bridge_and_reports_the_other() {
    let psk = Psk::from_hex(&"7e".repeat(32)).unwrap();
    let bridge = LoopbackBridge::start(1, &psk, 5);
    let address = bridge.address;
    let status = bridge.status.clone();
    let silent = free_port();

    let dir = lab_dir("estop");
    write_key(&dir.join("keys/loco-1.key"), &psk);
    write_key(&dir.join("keys/loco-2.key"), &psk);
    let lab = include_str!("../../lab.example.toml")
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

    // As JSON: the same outcomes, and the same exit status.
    let json = yardmaster(&["estop", "--lab", lab_arg, "--json"]);
    assert_eq!(json.status.code(), Some(1), "{json:?}");
    let report: serde_json::Value = serde_json::from_slice(&json.stdout).unwrap();
    assert_eq!(report["stopped"], 1);
    assert_eq!(report["not_stopped"], 1);
    let locos = report["locos"].as_array().unwrap();
    assert_eq!(locos[0]["loco"], 1);
    assert_eq!(locos[0]["address"], address.to_string());
    assert_eq!(locos[0]["stopped"], true);
    assert_eq!(locos[0]["reason"], serde_json::Value::Null);
    assert_eq!(locos[1]["stopped"], false);
    assert!(
        locos[1]["reason"]
            .as_str()
            .unwrap()
            .starts_with("cannot connect"),
        "{report}"
    );

    let counters = bridge.stop();
    assert_eq!(counters.sessions_opened, 3);
    assert_eq!(counters.handshakes_failed, 0);
    std::fs::remove_dir_all(&dir).unwrap();
}
