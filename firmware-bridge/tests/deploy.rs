//! The systemd unit of docs/pi.md against the binary it starts: its command line is one the
//! `loco-bridge` binary takes (a missing config is the config's error, not a usage error), it stops
//! the bridge with SIGTERM (the signal the bridge brakes on) and gives it longer than the brake's
//! drain deadline, restarts it whatever the exit, and runs it unprivileged in the serial group.
#![allow(clippy::unwrap_used, reason = "tests fail loudly")]

use std::collections::BTreeMap;
use std::process::Command;

use firmware_bridge::arduino_link::SHUTDOWN_BRAKE_DEADLINE;

const UNIT: &str = include_str!("../deploy/loco-bridge.service");

/// `key=value` lines by key (a key given twice keeps the last), comments and sections left out.
fn settings(unit: &str) -> BTreeMap<&str, &str> {
    unit.lines()
        .map(str::trim)
        .filter(|l| !l.starts_with('#') && !l.starts_with('['))
        .filter_map(|l| l.split_once('='))
        .collect()
}

#[test]
fn the_unit_runs_the_bridge_as_the_bridge_expects() {
    let unit = settings(UNIT);
    let exec: Vec<&str> = unit["ExecStart"].split_whitespace().collect();
    assert_eq!(exec[0], "/usr/local/bin/loco-bridge");
    assert_eq!(exec[1], "--config");
    // The binary takes that command line: with a config that is not there, it is the config's
    // error it reports (exit 1), not clap's usage error (exit 2).
    let missing = std::env::temp_dir().join(format!("no-such-bridge-{}.toml", std::process::id()));
    let output = Command::new(env!("CARGO_BIN_EXE_loco-bridge"))
        .args([exec[1], missing.to_str().unwrap()])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains(&missing.display().to_string()), "{stderr}");

    assert_eq!(unit["KillSignal"], "SIGTERM");
    let stop_s: u64 = unit["TimeoutStopSec"].parse().unwrap();
    assert!(
        std::time::Duration::from_secs(stop_s) > SHUTDOWN_BRAKE_DEADLINE,
        "systemd must wait longer than the brake's drain"
    );
    assert_eq!(unit["Restart"], "always");
    assert_eq!(unit["StartLimitIntervalSec"], "0");
    assert_ne!(unit["User"], "root");
    assert_eq!(unit["SupplementaryGroups"], "dialout");
    assert!(unit["ReadOnlyPaths"].contains("/etc/loco-bridge"));
}
