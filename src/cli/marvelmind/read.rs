//! `yardmaster marvelmind read --port PATH [--duration-s S]`

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::anyhow;
use clap::Args;

use crate::cli::Failure;
use yardmaster::io::serial::{SerialEvent, SerialReader, marvelmind_port};
use yardmaster::time::{Clock, MonotonicClock};
use yardmaster::ultrasonic::codec::Decoder;

#[derive(Debug, Args)]
pub struct ReadArgs {
    /// The modem or hedge: /dev/ttyACM0, or better a /dev/serial/by-id/… name.
    #[arg(long)]
    port: PathBuf,
    /// Stop after this many seconds (default: until interrupted).
    #[arg(long)]
    duration_s: Option<f64>,
}

pub fn run(args: ReadArgs) -> Result<(), Failure> {
    let clock = Arc::new(MonotonicClock::start());
    let reader = SerialReader::spawn(marvelmind_port(&args.port), clock.clone())
        .map_err(|e| Failure::Other(anyhow!("cannot start the serial reader: {e}")))?;
    let mut decoder = Decoder::new();
    let limit_s = args.duration_s.unwrap_or(f64::INFINITY);
    while clock.now().as_secs_f64() < limit_s {
        let Some(event) = reader.event_timeout(Duration::from_millis(200)) else {
            continue;
        };
        match event {
            SerialEvent::Connected { t, device } => eprintln!("{t}: connected to {device}"),
            SerialEvent::Outage { t, reason } => eprintln!("{t}: outage: {reason}; retrying"),
            SerialEvent::Chunk(chunk) => {
                decoder.push(&chunk.bytes);
                while let Some(frame) = decoder.next_frame() {
                    if let Some(p) = frame.packet.hedge_position() {
                        println!(
                            "{} hedge {:>3} x {:>8.0} y {:>8.0} z {:>8.0} mm{}",
                            chunk.t_arrival,
                            p.address,
                            p.x_mm,
                            p.y_mm,
                            p.z_mm,
                            if p.fix_available { "" } else { "  (no fix)" }
                        );
                    }
                }
            }
        }
    }
    let c = decoder.counters();
    eprintln!(
        "{} frames, {} CRC errors, {} bytes skipped, {} chunks dropped",
        c.frames(),
        c.crc_failures,
        c.bytes_skipped,
        reader.dropped_chunks()
    );
    Ok(())
}
