//! Every end of supervision brakes the Arduino: the serve loop on a real pty, its serial threads
//! delayed to force the interleavings that once lost the shutdown's brake (the reader let go of
//! the port when the loop stopped listening, before the writer had written `X`); hundreds of
//! shutdowns at seeded points with seeded delays; a panicking loop; a reopened port; a tool's
//! emergency stop; the binary on SIGTERM and SIGINT.
#![allow(clippy::unwrap_used, reason = "tests fail loudly")]

use std::io::{ErrorKind, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Duration;

use serialport::{SerialPort, TTYPort};
use tokio::net::TcpListener;
use tokio::sync::oneshot;

use firmware_bridge::arduino_link::{ArduinoLink, SerialDelays};
use firmware_bridge::clock::MonotonicClock;
use firmware_bridge::config::{ArduinoConfig, BridgeConfig};
use firmware_bridge::node::BridgeNode;
use firmware_bridge::protocol::{AtoState, StopCause};
use firmware_bridge::secure::{Entropy, Psk};
use firmware_bridge::serve::Server;
use firmware_bridge::tool::emergency_stop;

/// The fake Arduino's reporting period: the bridge's reader gets a chunk this often.
const PERIOD: Duration = Duration::from_millis(10);
/// A guard against a hang, not a timing requirement.
const PATIENCE: Duration = Duration::from_secs(10);
/// How long one read of the fake waits.
const READ_TIMEOUT: Duration = Duration::from_millis(2);
/// Reads that find nothing (50 ms) before the fake answers a sync.
const SYNC_QUIET_READS: u32 = 25;
/// The fake's answer to a sync: every line before it has been handed on.
const SYNC: &str = "<sync>";

/// A fake Arduino on a pty's master: reports a standing encoder every [`PERIOD`] and hands on
/// every line the bridge writes.
struct PtyArduino {
    port: String,
    /// Held so that the pty stays open while the bridge reopens its side.
    _slave: TTYPort,
    lines: mpsc::Receiver<String>,
    /// Asks for [`SYNC`] once the line has been quiet for [`SYNC_QUIET_READS`] reads.
    sync: mpsc::Sender<()>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl PtyArduino {
    fn start() -> Self {
        let (mut master, slave) = TTYPort::pair().unwrap();
        let port = slave.name().unwrap();
        let (line_tx, lines) = mpsc::channel();
        let (sync, sync_rx) = mpsc::channel::<()>();
        let stop = Arc::new(AtomicBool::new(false));
        let stopping = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("fake-arduino".to_owned())
            .spawn(move || {
                master.set_timeout(READ_TIMEOUT).unwrap();
                let (mut pending, mut buffer, mut t_us) = (Vec::new(), [0u8; 256], 0u64);
                let (mut since_report, mut quiet_reads, mut syncing) = (Duration::ZERO, 0, false);
                while !stopping.load(Ordering::Relaxed) {
                    syncing |= sync_rx.try_recv().is_ok();
                    match master.read(&mut buffer) {
                        Ok(n) => {
                            pending.extend_from_slice(&buffer[..n]);
                            quiet_reads = 0;
                        }
                        Err(e) if e.kind() == ErrorKind::TimedOut => {
                            since_report += READ_TIMEOUT;
                            quiet_reads += 1;
                        }
                        Err(_) => std::thread::sleep(READ_TIMEOUT),
                    }
                    while let Some(end) = pending.iter().position(|&b| b == b'\n') {
                        let line: Vec<u8> = pending.drain(..=end).collect();
                        let _ = line_tx.send(String::from_utf8_lossy(&line).trim().to_owned());
                    }
                    if syncing && quiet_reads >= SYNC_QUIET_READS {
                        syncing = false;
                        let _ = line_tx.send(SYNC.to_owned());
                    }
                    if since_report >= PERIOD {
                        since_report = Duration::ZERO;
                        t_us += 10_000;
                        let _ = master.write_all(format!("T 0 {t_us}\n").as_bytes());
                    }
                }
            })
            .unwrap();
        Self {
            port,
            _slave: slave,
            lines,
            sync,
            stop,
            thread: Some(thread),
        }
    }

    /// Every line received so far: once the bridge has stopped writing, everything it wrote.
    fn lines_until_sync(&self) -> Vec<String> {
        self.sync.send(()).unwrap();
        let mut lines = Vec::new();
        loop {
            let line = self.lines.recv_timeout(PATIENCE).unwrap();
            if line == SYNC {
                return lines;
            }
            lines.push(line);
        }
    }

    /// Waits until the bridge has braked on opening the port and ticked `ticks` times since.
    fn wait_for_ticks(&self, ticks: usize) -> Vec<String> {
        let mut lines = Vec::new();
        while lines.iter().skip_while(|l| *l != "X").count() <= ticks {
            lines.push(self.lines.recv_timeout(PATIENCE).unwrap());
        }
        lines
    }
}

impl Drop for PtyArduino {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

fn bridge_config(arduino: &PtyArduino) -> BridgeConfig {
    let text = include_str!("../loco-bridge.example.toml");
    let mut config = BridgeConfig::parse("loco-bridge.toml", text, Path::new(".")).unwrap();
    config.arduino = ArduinoConfig {
        port: arduino.port.clone().into(),
        baud: config.arduino.baud,
    };
    config
}

fn psk() -> Psk {
    Psk::from_hex(&"3c".repeat(32)).unwrap()
}

/// A bridge's serve loop on `config`'s Arduino, on a loopback port.
async fn server(config: &BridgeConfig, delays: SerialDelays) -> (Server, TcpListener, ArduinoLink) {
    let node = BridgeNode::new(config.loco, psk(), config.ato_config(), Entropy::Seeded(9));
    let server = Server::new(node, MonotonicClock::start());
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let link = ArduinoLink::serial_with(&config.arduino, delays).unwrap();
    (server, listener, link)
}

/// Runs a bridge on `arduino`'s pty for `run_for`, then shuts it down; returns the lines the
/// Arduino received.
async fn run_and_shut_down(
    arduino: &PtyArduino,
    delays: SerialDelays,
    run_for: Duration,
) -> Vec<String> {
    let (server, listener, link) = server(&bridge_config(arduino), delays).await;
    server
        .run(listener, link, tokio::time::sleep(run_for))
        .await
        .unwrap();
    arduino.lines_until_sync()
}

/// The brake is the last thing the Arduino received, and nothing came after it.
fn assert_braked_last(lines: &[String], what: &str) {
    assert_eq!(
        lines.last().map(String::as_str),
        Some("X"),
        "{what}: the last line is not the brake: {lines:?}"
    );
}

/// The interleaving that lost the brake: the writer is slower than the Arduino's next report.
/// Before the fix this failed every time; the brake no longer goes through the writer.
#[tokio::test]
async fn a_slow_writer_still_delivers_the_shutdown_brake() {
    let arduino = PtyArduino::start();
    let delays = SerialDelays {
        before_write: Duration::from_millis(40),
        after_read: Duration::ZERO,
    };
    let lines = run_and_shut_down(&arduino, delays, Duration::from_millis(300)).await;
    assert_braked_last(&lines, "a slow writer");
}

#[tokio::test]
async fn a_slow_reader_still_delivers_the_shutdown_brake() {
    let arduino = PtyArduino::start();
    let delays = SerialDelays {
        before_write: Duration::ZERO,
        after_read: Duration::from_millis(40),
    };
    let lines = run_and_shut_down(&arduino, delays, Duration::from_millis(300)).await;
    assert_braked_last(&lines, "a slow reader");
}

/// A small seeded generator (SplitMix64): the stress test's points and delays.
struct SplitMix(u64);

impl SplitMix {
    fn below_ms(&mut self, limit_ms: u64) -> Duration {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        Duration::from_millis((z ^ (z >> 31)) % limit_ms)
    }
}

/// Shutdowns at seeded points of the loop (from before the port has opened to well into the
/// ticks), with the writer and the reader each delayed by a seeded amount: the brake every time.
#[tokio::test]
async fn every_one_of_many_shutdowns_brakes() {
    const SHUTDOWNS: usize = 200;
    let mut rng = SplitMix(25);
    let arduino = PtyArduino::start();
    for i in 0..SHUTDOWNS {
        let delays = SerialDelays {
            before_write: rng.below_ms(15),
            after_read: rng.below_ms(15),
        };
        let run_for = rng.below_ms(60);
        let lines = run_and_shut_down(&arduino, delays, run_for).await;
        assert_braked_last(
            &lines,
            &format!("shutdown {i} after {run_for:?} with {delays:?}"),
        );
    }
}

/// A panic inside the serve loop unwinds through it: the link, dropped unfinished, brakes.
#[tokio::test]
async fn a_panicking_loop_brakes_as_it_unwinds() {
    let arduino = PtyArduino::start();
    let (server, listener, link) = server(&bridge_config(&arduino), SerialDelays::default()).await;
    let shutdown = async {
        tokio::time::sleep(Duration::from_millis(200)).await;
        panic!("injected into the serve loop");
    };
    let task = tokio::spawn(server.run(listener, link, shutdown));
    let outcome = tokio::time::timeout(PATIENCE, task).await.unwrap();
    assert!(outcome.is_err_and(|e| e.is_panic()));
    let lines = arduino.lines_until_sync();
    // The open's brake, the ticks' holds, the unwinding's brake.
    assert!(lines.len() > 2, "no tick before the panic: {lines:?}");
    assert_braked_last(&lines, "a panic");
}

/// A bridge on a thread of its own (so that the test may block), until `stop` is sent.
struct BridgeThread {
    address: std::net::SocketAddr,
    status: tokio::sync::watch::Receiver<firmware_bridge::protocol::LocoStatus>,
    stop: oneshot::Sender<()>,
    thread: JoinHandle<anyhow::Result<firmware_bridge::node::NodeCounters>>,
}

impl BridgeThread {
    fn start(config: &BridgeConfig, delays: SerialDelays) -> Self {
        let runtime = runtime();
        let (server, listener, link) = runtime.block_on(server(config, delays));
        let address = listener.local_addr().unwrap();
        let status = server.status();
        let (stop, stopped) = oneshot::channel::<()>();
        let thread = std::thread::Builder::new()
            .name("bridge".to_owned())
            .spawn(move || {
                runtime.block_on(server.run(listener, link, async {
                    let _ = stopped.await;
                }))
            })
            .unwrap();
        Self {
            address,
            status,
            stop,
            thread,
        }
    }

    fn shut_down(self) {
        self.stop.send(()).unwrap();
        self.thread.join().unwrap().unwrap();
    }
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
}

/// Unplugged and plugged in again (the port's symlink pointed at a fresh pty): the bridge's
/// first words on the new port are the brake, before any tick's command.
#[test]
fn a_reopened_port_is_braked_first() {
    let first = PtyArduino::start();
    let link_path = temp_path("reopen-link");
    let _ = std::fs::remove_file(&link_path);
    std::os::unix::fs::symlink(&first.port, &link_path).unwrap();
    let mut config = bridge_config(&first);
    config.arduino.port = link_path.clone();
    let bridge = BridgeThread::start(&config, SerialDelays::default());
    let lines = first.wait_for_ticks(5);
    assert_eq!(lines.first().map(String::as_str), Some("X"), "{lines:?}");
    // Unplugged: the pty goes away, the symlink now leads to another.
    drop(first);
    let second = PtyArduino::start();
    std::fs::remove_file(&link_path).unwrap();
    std::os::unix::fs::symlink(&second.port, &link_path).unwrap();
    let lines = second.wait_for_ticks(3);
    assert_eq!(lines.first().map(String::as_str), Some("X"), "{lines:?}");
    bridge.shut_down();
    assert_braked_last(&second.lines_until_sync(), "after the reopen");
    std::fs::remove_file(&link_path).unwrap();
}

/// A tool's emergency stop reaches a slow serial line as `X`, repeated every tick.
#[test]
fn a_tools_emergency_stop_reaches_a_slow_line() {
    let arduino = PtyArduino::start();
    let delays = SerialDelays {
        before_write: Duration::from_millis(5),
        after_read: Duration::from_millis(5),
    };
    let mut bridge = BridgeThread::start(&bridge_config(&arduino), delays);
    arduino.wait_for_ticks(2);
    let runtime = runtime();
    runtime.block_on(async {
        tokio::time::timeout(
            PATIENCE,
            emergency_stop(bridge.address, &psk(), "test tool", "test"),
        )
        .await
        .unwrap()
        .unwrap();
        tokio::time::timeout(
            PATIENCE,
            bridge
                .status
                .wait_for(|s| s.state == AtoState::Stopping(StopCause::EmergencyStop)),
        )
        .await
        .unwrap()
        .unwrap();
    });
    let mut brakes = 0;
    while brakes < 5 {
        if arduino.lines.recv_timeout(PATIENCE).unwrap() == "X" {
            brakes += 1;
        }
    }
    bridge.shut_down();
    assert_braked_last(&arduino.lines_until_sync(), "after the emergency stop");
}

/// A path in the system's temporary folder, unique to this process and `what`.
fn temp_path(what: &str) -> PathBuf {
    std::env::temp_dir().join(format!("loco-bridge-{}-{what}", std::process::id()))
}

/// The binary on `signal`: it brakes, says so, and exits 0.
fn the_binary_brakes_on(signal: &str) {
    let arduino = PtyArduino::start();
    let folder = temp_path(&format!("binary-{signal}"));
    std::fs::create_dir_all(&folder).unwrap();
    firmware_bridge::config::write_new_key_file(&folder.join("loco-1.key")).unwrap();
    let text = include_str!("../loco-bridge.example.toml")
        .replace("\"0.0.0.0:7401\"", "\"127.0.0.1:0\"")
        .replace("\"/dev/ttyACM0\"", &format!("{:?}", arduino.port));
    std::fs::write(folder.join("loco-bridge.toml"), text).unwrap();
    let child = Command::new(env!("CARGO_BIN_EXE_loco-bridge"))
        .arg("--config")
        .arg(folder.join("loco-bridge.toml"))
        .env_remove("RUST_LOG")
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    arduino.wait_for_ticks(5);
    let killed = Command::new("kill")
        .arg(format!("-{signal}"))
        .arg(child.id().to_string())
        .status()
        .unwrap();
    assert!(killed.success());
    let output = child.wait_with_output().unwrap();
    let log = String::from_utf8_lossy(&output.stderr);
    assert!(
        output.status.success(),
        "{signal}: {:?}\n{log}",
        output.status
    );
    assert!(log.contains("emergency brake delivered"), "{log}");
    assert_logged_as_lines(&log);
    assert_braked_last(&arduino.lines_until_sync(), signal);
    std::fs::remove_dir_all(&folder).unwrap();
}

#[test]
fn the_binary_brakes_on_sigterm() {
    the_binary_brakes_on("TERM");
}

#[test]
fn the_binary_brakes_on_sigint() {
    the_binary_brakes_on("INT");
}

/// The bridge's default log on a pipe: one line per event, each with its UTC time, level and
/// target; the start-up and shut-down lines are there without `RUST_LOG`.
fn assert_logged_as_lines(log: &str) {
    for line in log.lines() {
        let mut words = line.split_whitespace();
        let (time, level) = (words.next().unwrap_or(""), words.next().unwrap_or(""));
        assert!(
            time.len() >= 20 && time.ends_with('Z') && time.as_bytes()[10] == b'T',
            "not a UTC time: {line}"
        );
        assert!(["INFO", "WARN", "ERROR"].contains(&level), "{line}");
        assert!(
            words.next().is_some_and(|t| t.ends_with(':')),
            "no target: {line}"
        );
    }
    for lifecycle in [
        "listening on",
        "shutting down: emergency brake",
        "stopped; ",
    ] {
        assert!(
            log.lines()
                .any(|l| l.contains(" INFO lifecycle: ") && l.contains(lifecycle)),
            "no lifecycle line with {lifecycle:?}:\n{log}"
        );
    }
}
