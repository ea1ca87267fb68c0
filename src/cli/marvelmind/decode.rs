//! `yardmaster marvelmind decode FILE [--json]`

use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, anyhow};
use clap::Args;
use serde::Serialize;

use crate::cli::{Failure, InputContext};
use yardmaster::ultrasonic::codec::{Counters, Decoder};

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
    let bytes = std::fs::read(&args.file)
        .with_context(|| format!("cannot read {}", args.file.display()))
        .input()?;
    let mut decoder = Decoder::new();
    decoder.push(&bytes);
    decoder.finish();
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    match write_frames(&mut out, &mut decoder, args.json) {
        Ok(()) => {}
        // A reader that stops early (`| head`) is not a failure.
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => return Ok(()),
        Err(e) => return Err(Failure::Other(anyhow!("cannot write to stdout: {e}"))),
    }
    if decoder.counters().frames() == 0 && !bytes.is_empty() {
        return Err(Failure::Input(anyhow!(
            "{}: no Marvelmind frame in {} bytes; is it a capture of the serial stream?",
            args.file.display(),
            bytes.len()
        )));
    }
    Ok(())
}

/// Every frame, then the totals.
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
                None => writeln!(out, "{:>7} {code} {:?}", frame.stream_offset, frame.packet)?,
            }
        }
    }
    let totals = totals(decoder.counters());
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
