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
use yardmaster::ultrasonic::codec::{Counters, Decoded, Decoder};

#[derive(Debug, Args)]
pub struct DecodeArgs {
    /// A capture of the raw serial stream.
    file: PathBuf,
    /// One JSON object per frame (else a line of text per frame), then the counts.
    #[arg(long)]
    json: bool,
}

/// The decoder's counts, the last line of `decode --json` and `read --json`.
#[derive(Debug, Serialize)]
pub(super) struct Totals {
    frames: u64,
    crc_errors: u64,
    skipped_bytes: u64,
    unknown_codes: u64,
    bad_lengths: u64,
    user_data_frames: u64,
    by_code: BTreeMap<String, u64>,
}

pub(super) fn totals(c: &Counters) -> Totals {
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

/// One frame of `decode --json` and `read --json`.
#[derive(Debug, Serialize)]
pub(super) struct FrameOut<'a> {
    /// When the reader took the frame's last chunk from the port, on the command's clock (`read`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub t_arrival_s: Option<f64>,
    pub offset: u64,
    pub code: String,
    #[serde(flatten)]
    pub packet: &'a yardmaster::ultrasonic::packet::Packet,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub position: Option<yardmaster::ultrasonic::packet::HedgePosition>,
}

impl<'a> FrameOut<'a> {
    /// A decoded frame as printed; `t_arrival_s` only for a live port.
    pub(super) fn new(frame: &'a Decoded, t_arrival_s: Option<f64>) -> Self {
        Self {
            t_arrival_s,
            offset: frame.stream_offset,
            code: format!("0x{:04X}", frame.packet.code()),
            packet: &frame.packet,
            position: frame.packet.hedge_position(),
        }
    }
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
            writeln!(
                out,
                "{}",
                serde_json::to_string(&FrameOut::new(&frame, None))?
            )?;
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
                None => writeln!(out, "{:>7} {code} {}", frame.stream_offset, frame.packet)?,
            }
        }
    }
    Ok(())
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
