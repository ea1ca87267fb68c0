//! The serve loop driving a fake Arduino on a pseudo-terminal: the bridge opens the pty's slave as
//! its serial port, the fake Arduino on the master integrates the commanded acceleration and
//! answers with `T` lines; a controller's order and authority make the bridge send `M` lines that
//! accelerate; a silent link brakes it to a stand, and its shutdown ends with an emergency brake.
#![allow(clippy::unwrap_used, reason = "tests fail loudly")]

use std::io::{ErrorKind, Read, Write};
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::Duration;

use serialport::{SerialPort, TTYPort};
use tokio::net::TcpListener;
use tokio::sync::oneshot;

use firmware_bridge::arduino_link::ArduinoLink;
use firmware_bridge::clock::MonotonicClock;
use firmware_bridge::config::{ArduinoConfig, BridgeConfig};
use firmware_bridge::node::BridgeNode;
use firmware_bridge::protocol::{
    Heading, MoveKind, MovementAuthority, Order, PeerRole, RouteStep, SpeedSection, ToLoco,
};
use firmware_bridge::secure::{Entropy, Psk};
use firmware_bridge::serve::Server;
use firmware_bridge::tool::PeerSession;

/// A guard against a hang, not a timing requirement.
const PATIENCE: Duration = Duration::from_secs(10);
/// The fake Arduino's reporting period.
const PERIOD: Duration = Duration::from_millis(10);
const PERIOD_US: u64 = 10_000;

/// The fake Arduino: a point mass that follows the commanded acceleration, reported in ticks.
/// Sends every command line it reads to `lines`.
fn fake_arduino(
    mut master: TTYPort,
    mm_per_tick: f64,
    lines: mpsc::Sender<String>,
    stop: Arc<AtomicBool>,
) {
    master.set_timeout(PERIOD).unwrap();
    let (mut t_us, mut speed_mm_per_s, mut along_mm) = (0u64, 0.0f64, 0.0f64);
    let mut accel_mm_per_s2 = 0.0;
    let mut pending = Vec::new();
    let mut buffer = [0u8; 256];
    while !stop.load(Ordering::Relaxed) {
        match master.read(&mut buffer) {
            Ok(n) => pending.extend_from_slice(&buffer[..n]),
            Err(e) if e.kind() == ErrorKind::TimedOut => {}
            // The slave side is not open yet (or again): keep trying.
            Err(_) => std::thread::sleep(PERIOD),
        }
        while let Some(end) = pending.iter().position(|&b| b == b'\n') {
            let line: Vec<u8> = pending.drain(..=end).collect();
            let line = String::from_utf8_lossy(&line).trim().to_owned();
            accel_mm_per_s2 = match line.split_once(' ') {
                Some(("M", tenths)) => tenths.parse::<f64>().unwrap_or(0.0) / 10.0,
                _ => -1000.0,
            };
            let _ = lines.send(line);
        }
        let dt_s = PERIOD_US as f64 * 1e-6;
        speed_mm_per_s = (speed_mm_per_s + accel_mm_per_s2 * dt_s).max(0.0);
        along_mm += speed_mm_per_s * dt_s;
        t_us += PERIOD_US;
        let ticks = (along_mm / mm_per_tick).floor() as u64;
        let _ = master.write_all(format!("T {ticks} {t_us}\n").as_bytes());
    }
}

#[tokio::test]
async fn the_bridge_drives_an_arduino_on_a_pty() {
    let (master, slave) = TTYPort::pair().unwrap();
    let slave_path = slave.name().unwrap();
    let text = include_str!("../loco-bridge.example.toml");
    let mut config = BridgeConfig::parse("loco-bridge.toml", text, Path::new(".")).unwrap();
    config.arduino = ArduinoConfig {
        port: slave_path.into(),
        baud: config.arduino.baud,
    };

    let (line_tx, line_rx) = mpsc::channel();
    let stop_fake = Arc::new(AtomicBool::new(false));
    let fake = {
        let stop = Arc::clone(&stop_fake);
        let mm_per_tick = config.wheels.mm_per_tick();
        std::thread::Builder::new()
            .name("fake-arduino".to_owned())
            .spawn(move || fake_arduino(master, mm_per_tick, line_tx, stop))
            .unwrap()
    };

    let psk = Psk::from_hex(&"3c".repeat(32)).unwrap();
    let node = BridgeNode::new(
        config.loco,
        psk.clone(),
        config.ato_config(),
        Entropy::Seeded(9),
    );
    let server = Server::new(node, MonotonicClock::start());
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let address = listener.local_addr().unwrap();
    let arduino = ArduinoLink::serial(&config.arduino).unwrap();
    let (stop, stopped) = oneshot::channel::<()>();
    let bridge = tokio::spawn(async move {
        let shutdown = async {
            let _ = stopped.await;
        };
        server.run(listener, arduino, shutdown).await.unwrap()
    });

    let mut controller = tokio::time::timeout(
        PATIENCE,
        PeerSession::connect(
            address,
            &psk,
            Entropy::Seeded(1),
            PeerRole::Controller,
            "yard",
        ),
    )
    .await
    .unwrap()
    .unwrap();
    let order = Order {
        id: 1,
        loco: config.loco,
        moves: vec![firmware_bridge::protocol::Move {
            index: 0,
            kind: MoveKind::Drive,
            heading: Heading::FrontFirst,
            route: vec![RouteStep {
                edge: 0,
                reversed: false,
                length_mm: 3000.0,
            }],
            switches: vec![],
            speed_profile: vec![SpeedSection {
                from_mm: 0.0,
                limit_mm_per_s: 200.0,
            }],
            stop_mm: 2500.0,
            obstacles: vec![],
            approach_mm_per_s: None,
        }],
    };
    controller.request(ToLoco::Order(order)).await.unwrap();
    controller
        .request(ToLoco::Authority(MovementAuthority {
            order: 1,
            move_index: 0,
            eoa_mm: 3000.0,
        }))
        .await
        .unwrap();

    // Heartbeats keep the link alive until the bridge has asked for acceleration a few times.
    let mut accelerating = 0;
    let mut seen = Vec::new();
    let mut t_ns = 0;
    while accelerating < 5 {
        t_ns += 50_000_000;
        tokio::time::timeout(PATIENCE, controller.request(ToLoco::Heartbeat { t_ns }))
            .await
            .unwrap()
            .unwrap();
        tokio::time::sleep(Duration::from_millis(50)).await;
        for line in line_rx.try_iter() {
            if line
                .strip_prefix("M ")
                .is_some_and(|v| v.parse::<i64>().unwrap() > 0)
            {
                accelerating += 1;
            }
            seen.push(line);
        }
        assert!(seen.len() < 10_000, "no acceleration in {seen:?}");
    }
    // The port's open is braked first; then the ticks' holds and demands.
    assert_eq!(seen.first().map(String::as_str), Some("X"), "{seen:?}");
    assert!(
        seen.iter().skip(1).all(|l| l == "H" || l.starts_with("M ")),
        "{seen:?}"
    );

    // The controller falls silent: after the link timeout the bridge brakes the running
    // locomotive to a stand on its own, and holds it (a running one would see only `M` lines
    // for seconds yet: its stopping point is 2.5 m away).
    let mut held = false;
    for _ in 0..100 {
        tokio::time::sleep(Duration::from_millis(50)).await;
        held |= line_rx.try_iter().any(|l| l == "H");
        if held {
            break;
        }
    }
    assert!(held, "no hold within 5 s of a silent link");

    drop(controller);
    stop.send(()).unwrap();
    let counters = tokio::time::timeout(PATIENCE, bridge)
        .await
        .unwrap()
        .unwrap();
    assert_eq!(counters.arduino_bad_lines, 0);
    // The last command is the shutdown's emergency brake.
    let last =
        std::iter::from_fn(|| line_rx.recv_timeout(Duration::from_secs(3)).ok()).find(|l| l == "X");
    assert_eq!(last.as_deref(), Some("X"));
    stop_fake.store(true, Ordering::Relaxed);
    fake.join().unwrap();
    drop(slave);
}
