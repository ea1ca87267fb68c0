//! A serial port kept open by a thread of its own: opened by its path (a `/dev/serial/by-id/…`
//! symlink follows the device to its new node after an unplug), read until it fails, reopened
//! with back-off doubling from [`PortSettings::backoff_initial`] to [`PortSettings::backoff_max`].
//! The bridge keeps its Arduino's port with it and yardmaster its Marvelmind modem's; what each
//! does with the port and its bytes is its [`PortOwner`].
//!
//! The first failed open of an outage is reported, not every retry; a port that fails while
//! open is always reported.

use std::io::ErrorKind;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use serialport::SerialPort;

/// Bytes read per system call at most.
const READ_BUFFER: usize = 4096;
/// How often a sleeping keeper checks whether it should stop.
const STOP_POLL: Duration = Duration::from_millis(20);

/// How to reach a serial device and how hard to try.
#[derive(Clone, Debug, PartialEq)]
pub struct PortSettings {
    /// The device, or a stable symlink to it.
    pub path: PathBuf,
    pub baud: u32,
    /// How long one read waits before the keeper checks whether it should stop.
    pub read_timeout: Duration,
    pub backoff_initial: Duration,
    pub backoff_max: Duration,
}

impl PortSettings {
    /// `path` at `baud`: reads wait 100 ms, reopening backs off from 100 ms to 3 s (the
    /// Marvelmind vendor's reader retries every 3 s).
    pub fn new(path: impl Into<PathBuf>, baud: u32) -> Self {
        Self {
            path: path.into(),
            baud,
            read_timeout: Duration::from_millis(100),
            backoff_initial: Duration::from_millis(100),
            backoff_max: Duration::from_secs(3),
        }
    }
}

/// Whether the keeper goes on.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// Keep the port (or keep trying to open it).
    Go,
    /// Close this port and reopen it after the back-off, reported as an outage with this reason.
    Reopen(String),
    /// End the keeper: its owner is gone.
    Stop,
}

/// What the keeper tells the port's owner, and what the owner asks of it.
pub trait PortOwner {
    /// The port is open on `device` (the path's target). The owner may clone it for writing.
    fn opened(&mut self, port: &mut dyn SerialPort, device: &str) -> Verdict;
    /// Bytes read from it.
    fn bytes(&mut self, bytes: &[u8]) -> Verdict;
    /// The port failed, or cannot be opened; the keeper keeps trying unless told to stop.
    fn outage(&mut self, reason: String) -> Verdict;
    /// The port the owner was given by [`PortOwner::opened`] is closed (it failed, or the keeper
    /// stops): a write handle cloned from it must be let go.
    fn closed(&mut self) {}
    /// Asked between reads: give the port up and reopen it, with this reason (a write that
    /// failed, say).
    fn reopen_wanted(&mut self) -> Option<String> {
        None
    }
}

/// Keeps `settings.path` open for `owner` until `stop` is set or the owner says stop.
pub fn keep_port(settings: &PortSettings, stop: &AtomicBool, owner: &mut dyn PortOwner) {
    let stopping = || stop.load(Ordering::Relaxed);
    let mut backoff = settings.backoff_initial;
    let mut in_outage = false;
    while !stopping() {
        let opened = serialport::new(settings.path.to_string_lossy(), settings.baud)
            .timeout(settings.read_timeout)
            .open();
        let reason = match opened {
            Ok(mut port) => {
                let (reason, refused) =
                    match owner.opened(port.as_mut(), &resolved_name(&settings.path)) {
                        Verdict::Go => {
                            backoff = settings.backoff_initial;
                            (read_until_failure(port.as_mut(), stop, owner), false)
                        }
                        Verdict::Reopen(reason) => (Some(reason), true),
                        Verdict::Stop => (None, false),
                    };
                owner.closed();
                drop(port);
                let Some(reason) = reason.filter(|_| !stopping()) else {
                    return;
                };
                if refused {
                    // The owner could not use the port it was given: back off as for a failed
                    // open instead of reopening at once.
                    in_outage = true;
                    if owner.outage(reason) == Verdict::Stop {
                        return;
                    }
                    sleep_unless_stopped(backoff, stop);
                    backoff = (backoff * 2).min(settings.backoff_max);
                    continue;
                }
                reason
            }
            Err(e) => {
                let first = !in_outage;
                in_outage = true;
                let reason = format!("cannot open {}: {e}", settings.path.display());
                if first && owner.outage(reason) == Verdict::Stop {
                    return;
                }
                sleep_unless_stopped(backoff, stop);
                backoff = (backoff * 2).min(settings.backoff_max);
                continue;
            }
        };
        in_outage = true;
        if owner.outage(reason) == Verdict::Stop {
            return;
        }
    }
}

/// Reads until the port fails or the owner asks for a reopen (`Some(why)`), or until the keeper
/// stops or its owner is gone (`None`).
fn read_until_failure(
    port: &mut dyn SerialPort,
    stop: &AtomicBool,
    owner: &mut dyn PortOwner,
) -> Option<String> {
    let mut buffer = [0u8; READ_BUFFER];
    while !stop.load(Ordering::Relaxed) {
        if let Some(reason) = owner.reopen_wanted() {
            return Some(reason);
        }
        match port.read(&mut buffer) {
            Ok(0) => return Some("the device closed the stream".to_owned()),
            Ok(n) => match owner.bytes(buffer.get(..n).unwrap_or_default()) {
                Verdict::Go => {}
                Verdict::Reopen(reason) => return Some(reason),
                Verdict::Stop => return None,
            },
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted
                ) => {}
            Err(e) => return Some(format!("read failed: {e}")),
        }
    }
    None
}

/// Sleeps `total`, waking early when `stop` is set.
pub fn sleep_unless_stopped(total: Duration, stop: &AtomicBool) {
    let mut slept = Duration::ZERO;
    while slept < total && !stop.load(Ordering::Relaxed) {
        let step = STOP_POLL.min(total - slept);
        std::thread::sleep(step);
        slept += step;
    }
}

/// The device a path leads to (a by-id symlink resolved), for the log.
pub fn resolved_name(path: &Path) -> String {
    std::fs::canonicalize(path)
        .unwrap_or_else(|_| path.to_path_buf())
        .display()
        .to_string()
}
