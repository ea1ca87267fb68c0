//! The serial reader against real pseudo-terminals: the capture streams into a port reached through a
//! symlink (as `/dev/serial/by-id/…` is); the port vanishes mid-stream; the symlink is pointed at a
//! fresh pty, as when the device comes back on a new node; everything sent after the reader is back
//! arrives.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::io::Write;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use serialport::{SerialPort, TTYPort};
use yardmaster::io::serial::{SerialEvent, SerialReader, marvelmind_port};
use yardmaster::time::{Clock, MonotonicClock};
use yardmaster::ultrasonic::codec::decode_all;

const CAPTURE: &[u8] = include_bytes!("../data/marvelmind/hedge-stream-2016.bin");
const PATIENCE: Duration = Duration::from_secs(10);

/// A pty whose slave end is closed again, so only the reader opens it (by path); returns the master.
fn fresh_pty() -> (TTYPort, String) {
    let (master, slave) = TTYPort::pair().unwrap();
    let name = slave.name().unwrap();
    drop(slave);
    (master, name)
}

/// Points `link` at `target`, replacing it atomically.
fn point(link: &Path, target: &str) {
    let tmp = link.with_extension("new");
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(target, &tmp).unwrap();
    std::fs::rename(&tmp, link).unwrap();
}

fn wait_for(
    reader: &SerialReader,
    what: &str,
    mut done: impl FnMut(&SerialEvent) -> bool,
) -> Vec<SerialEvent> {
    let clock = MonotonicClock::start();
    let mut seen = Vec::new();
    while clock.now().as_secs_f64() < PATIENCE.as_secs_f64() {
        if let Some(event) = reader.event_timeout(Duration::from_millis(50)) {
            let finished = done(&event);
            seen.push(event);
            if finished {
                return seen;
            }
        }
    }
    panic!("gave up waiting for {what}; saw {seen:?}");
}

fn bytes_of(events: &[SerialEvent]) -> Vec<u8> {
    events
        .iter()
        .filter_map(|e| match e {
            SerialEvent::Chunk(c) => Some(c.bytes.clone()),
            _ => None,
        })
        .flatten()
        .collect()
}

#[test]
fn survives_unplug_and_reads_everything_after_it_is_back() {
    let dir = std::env::temp_dir().join(format!("yardmaster-pty-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let link = dir.join("usb-Marvelmind_Modem-if00");
    let (mut master, slave) = fresh_pty();
    point(&link, &slave);

    let mut config = marvelmind_port(&link);
    config.backoff_max = Duration::from_millis(200);
    let reader = SerialReader::spawn(config, Arc::new(MonotonicClock::start())).unwrap();
    wait_for(&reader, "the first connection", |e| {
        matches!(e, SerialEvent::Connected { .. })
    });

    let (first, second) = CAPTURE.split_at(CAPTURE.len() / 2);
    master.write_all(first).unwrap();
    master.flush().unwrap();
    let mut got = Vec::new();
    let events = wait_for(&reader, "the first half", |e| {
        if let SerialEvent::Chunk(c) = e {
            got.extend_from_slice(&c.bytes);
        }
        got.len() >= first.len()
    });
    assert_eq!(bytes_of(&events), first);

    // Unplug: the device node vanishes; the reader reports the outage.
    drop(master);
    wait_for(&reader, "the outage", |e| {
        matches!(e, SerialEvent::Outage { .. })
    });

    // Plug in again: a new node, the stable name follows it.
    let (mut master, slave) = fresh_pty();
    point(&link, &slave);
    wait_for(&reader, "the reconnection", |e| {
        matches!(e, SerialEvent::Connected { .. })
    });
    master.write_all(second).unwrap();
    master.flush().unwrap();
    let mut got = Vec::new();
    let events = wait_for(&reader, "the second half", |e| {
        if let SerialEvent::Chunk(c) = e {
            got.extend_from_slice(&c.bytes);
        }
        got.len() >= second.len()
    });
    let received = bytes_of(&events);
    assert_eq!(
        received, second,
        "every byte sent after the reader was back arrives"
    );
    // And so every frame: the decoder finds in what arrived each frame that was sent whole.
    let (sent_frames, _) = decode_all(second);
    let (read_frames, counters) = decode_all(&received);
    assert!(sent_frames.len() > 60, "{}", sent_frames.len());
    assert_eq!(read_frames.len(), sent_frames.len());
    assert_eq!(counters.crc_failures, 0);
    assert_eq!(reader.dropped_chunks(), 0);
    drop(reader);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_missing_port_is_an_outage_not_a_failure() {
    let config = marvelmind_port("/dev/serial/by-id/no-such-device");
    let reader = SerialReader::spawn(config, Arc::new(MonotonicClock::start())).unwrap();
    let events = wait_for(&reader, "the outage", |e| {
        matches!(e, SerialEvent::Outage { .. })
    });
    let Some(SerialEvent::Outage { reason, .. }) = events.last() else {
        unreachable!()
    };
    assert!(
        reason.contains("cannot open /dev/serial/by-id/no-such-device"),
        "{reason}"
    );
}
