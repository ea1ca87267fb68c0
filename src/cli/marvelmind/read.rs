//! `yardmaster marvelmind read --port PATH [--duration-s S] [--json]`: the live fixes of a modem or
//! hedge, decoded as they arrive; the port's connections and outages are logged.

use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::anyhow;
use clap::Args;
use firmware_bridge::logging::LIFECYCLE;
use serde::Serialize;
use tracing::{info, warn};

use super::decode::{FrameOut, Totals, totals};
use crate::cli::Failure;
use yardmaster::io::serial::{SerialEvent, SerialReader, marvelmind_port};
use yardmaster::time::{Clock, MonotonicClock};
use yardmaster::ultrasonic::codec::{Decoded, Decoder};

#[derive(Debug, Args)]
pub struct ReadArgs {
    /// The modem or hedge: /dev/ttyACM0, or better a /dev/serial/by-id/… name.
    #[arg(long)]
    port: PathBuf,
    /// Stop after this many seconds (default: until interrupted).
    #[arg(long)]
    duration_s: Option<f64>,
    /// One JSON object per frame as it arrives (every packet, a position with its converted
    /// `position`; `t_arrival_s` on the command's clock), then the counts; else a line of text per
    /// hedge position, and the counts on stderr.
    #[arg(long)]
    json: bool,
}

/// The last line of `read --json`: the decoder's counts and the chunks the reader dropped.
#[derive(Debug, Serialize)]
struct ReadTotals {
    #[serde(flatten)]
    decoder: Totals,
    dropped_chunks: u64,
}

pub fn run(args: ReadArgs) -> Result<(), Failure> {
    let limit_s = match args.duration_s {
        None => f64::INFINITY,
        Some(s) if s.is_finite() && s > 0.0 => s,
        Some(s) => {
            return Err(Failure::Input(anyhow!(
                "--duration-s {s} is not a positive duration"
            )));
        }
    };
    let clock = Arc::new(MonotonicClock::start());
    let reader = SerialReader::spawn(marvelmind_port(&args.port), clock.clone())
        .map_err(|e| Failure::Other(anyhow!("cannot start the serial reader: {e}")))?;
    let mut decoder = Decoder::new();
    let mut out = std::io::stdout().lock();
    let write_failed = |e: std::io::Error| Failure::Other(anyhow!("cannot write the fixes: {e}"));
    while clock.now().as_secs_f64() < limit_s {
        let Some(event) = reader.event_timeout(Duration::from_millis(200)) else {
            continue;
        };
        match event {
            SerialEvent::Connected { t, device } => {
                info!(target: LIFECYCLE, "{t}: connected to {device}");
            }
            SerialEvent::Outage { t, reason } => warn!("{t}: outage: {reason}; retrying"),
            SerialEvent::Chunk(chunk) => {
                decoder.push(&chunk.bytes);
                while let Some(frame) = decoder.next_frame() {
                    write_frame(&mut out, &frame, chunk.t_arrival.as_secs_f64(), args.json)
                        .map_err(write_failed)?;
                }
            }
        }
    }
    let counters = decoder.counters();
    if args.json {
        let line = ReadTotals {
            decoder: totals(counters),
            dropped_chunks: reader.dropped_chunks(),
        };
        let text = serde_json::to_string(&line)
            .map_err(|e| Failure::Other(anyhow!("cannot write the counts: {e}")))?;
        writeln!(out, "{text}").map_err(write_failed)?;
    } else {
        eprintln!(
            "{} frames, {} CRC errors, {} bytes skipped, {} chunks dropped",
            counters.frames(),
            counters.crc_failures,
            counters.bytes_skipped,
            reader.dropped_chunks()
        );
    }
    out.flush().map_err(write_failed)
}

/// A frame as `read` prints it: as JSON, every frame; as text, the hedge positions.
fn write_frame(
    out: &mut impl Write,
    frame: &Decoded,
    t_arrival_s: f64,
    json: bool,
) -> std::io::Result<()> {
    if json {
        let line = serde_json::to_string(&FrameOut::new(frame, Some(t_arrival_s)))?;
        return writeln!(out, "{line}");
    }
    let Some(p) = frame.packet.hedge_position() else {
        return Ok(());
    };
    writeln!(
        out,
        "{t_arrival_s:10.3} s hedge {:>3} x {:>8.0} y {:>8.0} z {:>8.0} mm{}",
        p.address,
        p.x_mm,
        p.y_mm,
        p.z_mm,
        if p.fix_available { "" } else { "  (no fix)" }
    )
}
