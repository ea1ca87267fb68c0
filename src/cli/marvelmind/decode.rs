//! `yardmaster marvelmind decode FILE [--json]`: the capture streamed through the sans-IO decoder
//! in chunks, each frame written as it is found, then the counts.

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::path::PathBuf;

use anyhow::anyhow;
use clap::Args;
use serde::Serialize;

use crate::cli::Failure;
use yardmaster::io::files::{FileError, open_regular};
use yardmaster::ultrasonic::codec::{Counters, Decoder};
use yardmaster::ultrasonic::packet::{Packet, SensorTime};

#[derive(Debug, Args)]
pub struct DecodeArgs {
    /// A capture of the raw serial stream.
    file: PathBuf,
    /// One JSON object per frame (else a line of text per frame), then the counts.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Serialize)]
struct Totals {
    frames: u64,
    crc_errors: u64,
    skipped_bytes: u64,
    unknown_codes: u64,
    bad_lengths: u64,
    user_data_frames: u64,
    by_code: BTreeMap<String, u64>,
}

fn totals(c: &Counters) -> Totals {
    Totals {
        frames: c.frames(),
        crc_errors: c.crc_failures,
        skipped_bytes: c.bytes_skipped,
        unknown_codes: c.unknown_codes,
        bad_lengths: c.bad_lengths,
        user_data_frames: c.user_data_frames,
        by_code: c
            .frames_by_code
            .iter()
            .map(|(code, n)| (format!("0x{code:04X}"), *n))
            .collect(),
    }
}

#[derive(Debug, Serialize)]
struct FrameOut<'a> {
    offset: u64,
    code: String,
    #[serde(flatten)]
    packet: &'a yardmaster::ultrasonic::packet::Packet,
    #[serde(skip_serializing_if = "Option::is_none")]
    position: Option<yardmaster::ultrasonic::packet::HedgePosition>,
}

pub fn run(args: DecodeArgs) -> Result<(), Failure> {
    // Streamed: a capture of any length is decoded in bounded memory (the decoder keeps less
    // than a frame between chunks), so no size limit applies; a device or pipe is refused.
    let file = open_regular(&args.file, u64::MAX)?;
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let read = match decode_stream(file, &mut out, args.json) {
        Ok(read) => read,
        // A reader that stops early (`| head`) is not a failure.
        Err(StreamError::Write(e)) if e.kind() == std::io::ErrorKind::BrokenPipe => return Ok(()),
        Err(StreamError::Write(e)) => {
            return Err(Failure::Other(anyhow!("cannot write to stdout: {e}")));
        }
        Err(StreamError::Read(source)) => {
            return Err(FileError::Read {
                path: args.file.clone(),
                source,
            }
            .into());
        }
    };
    if read.bytes == 0 {
        return Err(Failure::Input(anyhow!(
            "{}: the file is empty; a capture holds the serial stream's bytes",
            args.file.display()
        )));
    }
    if read.frames == 0 {
        return Err(Failure::Input(anyhow!(
            "{}: no Marvelmind frame in {} bytes; is it a capture of the serial stream?",
            args.file.display(),
            read.bytes
        )));
    }
    Ok(())
}

/// Bytes read from the capture at a time.
const CHUNK_LEN: usize = 64 << 10;

/// What a decoded stream held.
struct StreamRead {
    bytes: u64,
    frames: u64,
}

/// Why a stream could not be decoded to its end.
enum StreamError {
    Read(std::io::Error),
    Write(std::io::Error),
}

/// Decodes `capture` chunk by chunk, writing every frame as it is found, then the totals.
fn decode_stream(
    mut capture: impl Read,
    out: &mut impl Write,
    json: bool,
) -> Result<StreamRead, StreamError> {
    let mut decoder = Decoder::new();
    let mut chunk = vec![0u8; CHUNK_LEN];
    let mut bytes = 0u64;
    loop {
        let n = match capture.read(&mut chunk) {
            Ok(0) => break,
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(StreamError::Read(e)),
        };
        bytes += n as u64;
        decoder.push(chunk.get(..n).unwrap_or_default());
        write_frames(out, &mut decoder, json).map_err(StreamError::Write)?;
    }
    decoder.finish();
    write_frames(out, &mut decoder, json).map_err(StreamError::Write)?;
    write_totals(out, decoder.counters(), json).map_err(StreamError::Write)?;
    Ok(StreamRead {
        bytes,
        frames: decoder.counters().frames(),
    })
}

/// Every frame the decoder has found.
fn write_frames(out: &mut impl Write, decoder: &mut Decoder, json: bool) -> std::io::Result<()> {
    while let Some(frame) = decoder.next_frame() {
        let code = format!("0x{:04X}", frame.packet.code());
        if json {
            let line = FrameOut {
                offset: frame.stream_offset,
                code,
                packet: &frame.packet,
                position: frame.packet.hedge_position(),
            };
            writeln!(out, "{}", serde_json::to_string(&line)?)?;
        } else {
            match frame.packet.hedge_position() {
                Some(p) => writeln!(
                    out,
                    "{:>7} {code} hedge {:>3} t {:>12.1} ms  x {:>8.0} y {:>8.0} z {:>8.0} mm{}",
                    frame.stream_offset,
                    p.address,
                    p.sensor_time_ms,
                    p.x_mm,
                    p.y_mm,
                    p.z_mm,
                    if p.fix_available { "" } else { "  (no fix)" }
                )?,
                None => writeln!(
                    out,
                    "{:>7} {code} {}",
                    frame.stream_offset,
                    describe_packet(&frame.packet)
                )?,
            }
        }
    }
    Ok(())
}

/// A packet that is not a hedge position, in words.
fn describe_packet(packet: &Packet) -> String {
    let beacons = |list: Vec<(u8, [f64; 3])>| {
        if list.is_empty() {
            return "no beacons".to_owned();
        }
        list.iter()
            .map(|(address, [x, y, z])| format!("{address} at ({x:.0}, {y:.0}, {z:.0})"))
            .collect::<Vec<_>>()
            .join(", ")
            + " mm"
    };
    let time = |t: &SensorTime| match t {
        SensorTime::HedgeMs(ms) => format!("hedge time {ms} ms"),
        SensorTime::UnixMs(ms) => format!("Unix time {ms} ms"),
    };
    match packet {
        Packet::BeaconsCm(list) => format!(
            "beacon positions: {}",
            beacons(
                list.iter()
                    .map(|b| {
                        let mm = |cm: i16| f64::from(cm) * 10.0;
                        (b.address, [mm(b.x_cm), mm(b.y_cm), mm(b.z_cm)])
                    })
                    .collect()
            )
        ),
        Packet::BeaconsMm(list) => format!(
            "beacon positions: {}",
            beacons(
                list.iter()
                    .map(|b| {
                        let mm = f64::from;
                        (b.address, [mm(b.x_mm), mm(b.y_mm), mm(b.z_mm)])
                    })
                    .collect()
            )
        ),
        Packet::RawImu(p) => format!(
            "raw IMU of hedge {}, {}: accel {:?} mg, gyro {:?} × 0.0175 °/s, compass {:?}",
            p.address,
            time(&p.timestamp),
            p.accel,
            p.gyro,
            p.compass
        ),
        Packet::FusedImu(p) => format!(
            "IMU-fused position of hedge {}, {}: x {} y {} z {} mm",
            p.address,
            time(&p.timestamp),
            p.x_mm,
            p.y_mm,
            p.z_mm
        ),
        Packet::RawDistances(p) => {
            let distances: Vec<String> = p
                .items
                .iter()
                .filter(|item| item.beacon != 0)
                .map(|item| format!("beacon {} {} mm", item.beacon, item.distance_mm))
                .collect();
            format!(
                "distances of hedge {}, {}: {}",
                p.hedge,
                time(&p.timestamp),
                if distances.is_empty() {
                    "none".to_owned()
                } else {
                    distances.join(", ")
                }
            )
        }
        Packet::Telemetry(t) => format!(
            "telemetry of hedge {}: battery {} mV, RSSI {} dBm",
            t.address, t.battery_mv, t.rssi_dbm
        ),
        Packet::Quality(q) => format!(
            "quality of hedge {}: {} %{}",
            q.address,
            q.quality_percent,
            match q.geofence_alarm {
                0 => String::new(),
                zone => format!(", geofence alarm in zone {zone}"),
            }
        ),
        Packet::PositionCm(_) | Packet::PositionMm(_) | Packet::PositionMmRealtime(_) => {
            "hedge position".to_owned()
        }
    }
}

/// The totals line.
fn write_totals(out: &mut impl Write, counters: &Counters, json: bool) -> std::io::Result<()> {
    let totals = totals(counters);
    if json {
        writeln!(out, "{}", serde_json::to_string(&totals)?)?;
    } else {
        writeln!(
            out,
            "{} frames, {} CRC errors, {} bytes skipped, {} unknown codes",
            totals.frames, totals.crc_errors, totals.skipped_bytes, totals.unknown_codes
        )?;
    }
    out.flush()
}

#[cfg(test)]
mod tests {
    use super::*;
    use yardmaster::ultrasonic::packet::{BeaconCm, Telemetry};

    #[test]
    fn a_packet_that_is_no_position_is_said_in_words_not_its_debug_name() {
        assert_eq!(
            describe_packet(&Packet::BeaconsCm(Vec::new())),
            "beacon positions: no beacons"
        );
        let beacon = BeaconCm {
            address: 2,
            x_cm: 150,
            y_cm: -20,
            z_cm: 250,
            reserved: 0,
        };
        assert_eq!(
            describe_packet(&Packet::BeaconsCm(vec![beacon])),
            "beacon positions: 2 at (1500, -200, 2500) mm"
        );
        let telemetry = Packet::Telemetry(Telemetry {
            battery_mv: 3900,
            rssi_dbm: -60,
            address: 11,
        });
        assert_eq!(
            describe_packet(&telemetry),
            "telemetry of hedge 11: battery 3900 mV, RSSI -60 dBm"
        );
    }
}
