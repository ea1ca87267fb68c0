//! `yardmaster capture [--lab lab.toml] [--camera NAME[,NAME]] --count N --out DIR [--chessboard
//! 9x6] [--interval-s S]`: frames of the lab's cameras taken at one instant
//! (`yardmaster::runtime::capture`), written as delivered to `DIR/<camera>/NNN.jpg` with
//! `DIR/captures.csv`; with `--chessboard`, only shots in which every camera sees the whole board
//! are kept, each attempt's finding printed, so that `calibrate intrinsics`, `stereo` and `plate`
//! run on the files.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::anyhow;
use clap::Args;

use crate::cli::calibrate::parse_board_size;
use crate::cli::{Failure, InputContext};
use yardmaster::config::LabCamera;
use yardmaster::io::files::{Overwrite, write_atomic};
use yardmaster::io::lab_files::read_lab;
use yardmaster::runtime::capture::CaptureSession;
use yardmaster::time::{Clock, Duration, MonotonicClock};
use yardmaster::vision::calib::chessboard::{BoardSize, DetectOptions, find_chessboard_corners};

/// How long a shot may take to come before the capture gives up.
const SHOT_PATIENCE: Duration = Duration::from_ms(5000);

#[derive(Debug, Args)]
pub struct CaptureArgs {
    /// The lab set-up, whose `[[camera]]` sections name the cameras.
    #[arg(long, default_value = "lab.toml")]
    lab: PathBuf,
    /// The cameras, by name, comma-separated (default: every camera of lab.toml).
    #[arg(long, value_delimiter = ',')]
    camera: Vec<String>,
    /// Shots to keep.
    #[arg(long)]
    count: u32,
    /// The folder to write into: DIR/<camera>/NNN.jpg and DIR/captures.csv.
    #[arg(long)]
    out: PathBuf,
    /// Keep only shots in which every camera sees this board whole (inner corners per row ×
    /// rows, e.g. 9x6).
    #[arg(long, value_parser = parse_board_size)]
    chessboard: Option<BoardSize>,
    /// Seconds between shots: time to move the board.
    #[arg(long, default_value_t = 1.0)]
    interval_s: f64,
    /// With --chessboard: attempts before giving up (default 10 × --count).
    #[arg(long)]
    max_attempts: Option<u32>,
    /// Write into a folder that holds a capture already (its files are replaced).
    #[arg(long)]
    force: bool,
}

pub fn run(args: CaptureArgs) -> Result<(), Failure> {
    if !(1..=10_000).contains(&args.count) {
        return Err(Failure::Input(anyhow!(
            "--count {}: must be 1 to 10000",
            args.count
        )));
    }
    if !(args.interval_s.is_finite() && (0.0..=3600.0).contains(&args.interval_s)) {
        return Err(Failure::Input(anyhow!(
            "--interval-s {}: must be 0 to 3600",
            args.interval_s
        )));
    }
    let (lab, _) = read_lab(&args.lab).input()?;
    let cameras: Vec<LabCamera> = if args.camera.is_empty() {
        lab.cameras.clone()
    } else {
        args.camera
            .iter()
            .map(|name| {
                lab.cameras
                    .iter()
                    .find(|c| c.name == *name)
                    .cloned()
                    .ok_or_else(|| {
                        let known: Vec<&str> =
                            lab.cameras.iter().map(|c| c.name.as_str()).collect();
                        anyhow!(
                            "{} has no camera \"{name}\" (its cameras: {})",
                            args.lab.display(),
                            if known.is_empty() {
                                "none".to_owned()
                            } else {
                                known.join(", ")
                            }
                        )
                    })
            })
            .collect::<Result<_, _>>()
            .input()?
    };
    if cameras.is_empty() {
        return Err(Failure::Input(anyhow!(
            "{} has no [[camera]] section",
            args.lab.display()
        )));
    }
    let overwrite = if args.force {
        Overwrite::Replace
    } else {
        Overwrite::Refuse
    };
    let csv_path = args.out.join("captures.csv");
    let first_shots = cameras
        .iter()
        .map(|c| args.out.join(&c.name).join("001.jpg"));
    if !args.force && (csv_path.exists() || first_shots.clone().any(|p| p.exists())) {
        return Err(Failure::Input(anyhow!(
            "{} holds a capture already; --force replaces its files",
            args.out.display()
        )));
    }
    for camera in &cameras {
        std::fs::create_dir_all(args.out.join(&camera.name))
            .map_err(|e| Failure::Other(anyhow!("{}: {e}", args.out.display())))?;
    }
    let clock = Arc::new(MonotonicClock::start());
    let origin = yardmaster::io::clock_monotonic_ns() - clock.now().t_ns;
    let mut session = CaptureSession::open(&cameras, Arc::clone(&clock), origin)
        .map_err(|e| Failure::Other(e.into()))?;
    let max_attempts = match args.chessboard {
        Some(_) => args.max_attempts.unwrap_or(args.count.saturating_mul(10)),
        None => args.count,
    };
    let interval = Duration::from_secs_f64(args.interval_s);
    let mut csv = String::from("shot,camera,file,t_capture_s,spread_ms,board_corners\n");
    let mut kept = 0_u32;
    let mut attempts = 0_u32;
    let mut not_before = clock.now();
    while kept < args.count && attempts < max_attempts {
        attempts += 1;
        let shot = match session.next_shot(not_before, SHOT_PATIENCE) {
            Ok(shot) => shot,
            Err(e) => {
                // The shots kept so far stay described.
                let _ = write_atomic(&csv_path, csv.as_bytes(), Overwrite::Replace);
                return Err(Failure::Other(anyhow!(
                    "{e}; {kept} shots kept, described in {}",
                    csv_path.display()
                )));
            }
        };
        not_before = shot
            .frames
            .iter()
            .map(|f| f.t_capture)
            .max()
            .unwrap_or(not_before)
            + interval.max(Duration::from_ns(1));
        let corners: Vec<Result<usize, String>> = shot
            .frames
            .iter()
            .map(|frame| match args.chessboard {
                None => Ok(0),
                Some(size) => board_in(&frame.data, size),
            })
            .collect();
        let mut line = format!(
            "attempt {attempts}: {:.2} s, {:.1} ms apart:",
            shot.frames[0].t_capture.as_secs_f64(),
            shot.spread.as_secs_f64() * 1000.0
        );
        for (camera, found) in cameras.iter().zip(&corners) {
            match (args.chessboard, found) {
                (None, _) => {}
                (Some(_), Ok(n)) => {
                    let _ = write!(line, " {} board ({n} corners)", camera.name);
                }
                (Some(_), Err(why)) => {
                    let _ = write!(line, " {} {why}", camera.name);
                }
            }
        }
        if corners.iter().any(Result::is_err) {
            println!("{line}; not kept");
            continue;
        }
        kept += 1;
        for ((camera, frame), found) in cameras.iter().zip(&shot.frames).zip(&corners) {
            let file = format!("{}/{kept:03}.jpg", camera.name);
            write_atomic(&args.out.join(&file), &frame.data, overwrite)
                .map_err(|e| Failure::Other(e.into()))?;
            let _ = writeln!(
                csv,
                "{kept},{},{file},{:.6},{:.3},{}",
                camera.name,
                frame.t_capture.as_secs_f64(),
                shot.spread.as_secs_f64() * 1000.0,
                found.as_ref().map_or(0, |n| *n)
            );
        }
        println!("{line} kept as shot {kept} of {}", args.count);
    }
    write_atomic(&csv_path, csv.as_bytes(), Overwrite::Replace)
        .map_err(|e| Failure::Other(e.into()))?;
    let names: Vec<&str> = cameras.iter().map(|c| c.name.as_str()).collect();
    if kept < args.count {
        return Err(Failure::Unfinished(anyhow!(
            "{kept} of {} shots kept in {attempts} attempts (each needs the board whole in {}); \
             {} written",
            args.count,
            names.join(" and "),
            csv_path.display()
        )));
    }
    println!(
        "{kept} shots of {} in {} ({})",
        names.join(" and "),
        args.out.display(),
        csv_path.display()
    );
    Ok(())
}

/// The inner corners of a `size` board found in the JPEG `jpeg`, or why not.
fn board_in(jpeg: &[u8], size: BoardSize) -> Result<usize, String> {
    let image = yardmaster::vision::image_file::decode_gray(jpeg)
        .map_err(|e| format!("frame does not decode ({e})"))?;
    find_chessboard_corners(&image, size, &DetectOptions::default())
        .map(|corners| corners.len())
        .map_err(|_| "no board".to_owned())
}
