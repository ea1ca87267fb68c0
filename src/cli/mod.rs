//! The sub-commands, one file each. The exit status says whose fault a failure is: 0 done; 1 the
//! world failed (a device, a port, a write); 2 bad input (usage, a missing, unreadable, damaged or
//! invalid file, an unknown name, a point outside the room), reported in one line; 3 the command ran
//! but did not achieve what it was asked (a run whose moves were refused or got stuck, a replay that
//! stopped at damage or whose fused states differ from the recording's).

mod bench;
mod calibrate;
mod capture;
mod estop;
#[cfg(feature = "gui")]
mod gui;
mod lab;
mod marvelmind;
mod order;
mod plan;
mod progress;
mod replay;
mod run;
mod stitch;

use std::path::{Path, PathBuf};

use clap::{Parser, Subcommand};

use yardmaster::io::files::FileError;
use yardmaster::io::scenario_files::plan_source;
use yardmaster::plan::TrackGraph;

/// Exit status for bad input.
const EXIT_INPUT: u8 = 2;
/// Exit status for a failure that is not the input's fault.
const EXIT_FAILURE: u8 = 1;
/// Exit status for a command that ran to its end without achieving what it was asked.
const EXIT_UNFINISHED: u8 = 3;

#[derive(Debug, Parser)]
#[command(
    name = "yardmaster",
    version,
    about = "Control application of the G-gauge ATO shunting test field"
)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the yard headless: the simulated test field unless --lab names the live set-up.
    Run(run::RunArgs),
    /// Replay a recording (`run --record`) through the same pipelines and fusion, compare, report.
    Replay(replay::ReplayArgs),
    /// Check, query and draw track plans.
    Plan {
        #[command(subcommand)]
        command: plan::PlanCommand,
    },
    /// The Marvelmind ultrasonic system: decode captures, read a port, register to the yard.
    Marvelmind {
        #[command(subcommand)]
        command: marvelmind::MarvelmindCommand,
    },
    /// Calibrate the ceiling cameras from chessboard images (or the simulated lab from renders).
    Calibrate {
        #[command(subcommand)]
        command: calibrate::CalibrateCommand,
    },
    /// The overlap homography of two views, and the stitched panorama of a frame pair.
    Stitch {
        #[command(subcommand)]
        command: stitch::StitchCommand,
    },
    /// Time the camera pipeline on rendered frames (and both cameras in real time).
    Bench {
        #[command(subcommand)]
        command: bench::BenchCommand,
    },
    /// Plan a shunting order and print it (routes, switches, speeds, stopping point, authority).
    Order(order::OrderArgs),
    /// Emergency-stop the locomotives on their own bridges, whether the controller runs or not.
    Estop(estop::EstopArgs),
    /// Take frames of the lab's cameras at one instant (for the calibration), showing the board.
    Capture(capture::CaptureArgs),
    /// Bring up the live lab: check each part of lab.toml (modem, bridges, calibration files).
    Lab {
        #[command(subcommand)]
        command: lab::LabCommand,
    },
    #[cfg(feature = "gui")]
    Gui(gui::GuiArgs),
}

/// Why a command failed.
#[derive(Debug)]
pub enum Failure {
    /// The user's input is wrong: exit status 2.
    Input(anyhow::Error),
    /// Something else went wrong: exit status 1.
    Other(anyhow::Error),
    /// The command ran but did not achieve what it was asked: exit status 3.
    Unfinished(anyhow::Error),
}

impl Failure {
    pub fn error(&self) -> &anyhow::Error {
        match self {
            Failure::Input(e) | Failure::Other(e) | Failure::Unfinished(e) => e,
        }
    }

    pub fn exit_code(&self) -> u8 {
        match self {
            Failure::Input(_) => EXIT_INPUT,
            Failure::Other(_) => EXIT_FAILURE,
            Failure::Unfinished(_) => EXIT_UNFINISHED,
        }
    }
}

/// Marks an error as the input's fault.
trait InputContext<T> {
    fn input(self) -> Result<T, Failure>;
}

impl<T, E: Into<anyhow::Error>> InputContext<T> for Result<T, E> {
    fn input(self) -> Result<T, Failure> {
        self.map_err(|e| Failure::Input(e.into()))
    }
}

pub fn run(cli: Cli) -> Result<(), Failure> {
    match cli.command {
        Command::Run(args) => run::run(args),
        Command::Replay(args) => replay::run(args),
        Command::Plan { command } => plan::run(command),
        Command::Marvelmind { command } => marvelmind::run(command),
        Command::Calibrate { command } => calibrate::run(command),
        Command::Stitch { command } => stitch::run(command),
        Command::Bench { command } => bench::run(command),
        Command::Order(args) => order::run(args),
        Command::Estop(args) => estop::run(args),
        Command::Lab { command } => lab::run(command),
        Command::Capture(args) => capture::run(args),
        #[cfg(feature = "gui")]
        Command::Gui(args) => gui::run(args),
    }
}

impl From<FileError> for Failure {
    /// A file that cannot be read, or would be overwritten, is the input's fault; a write that
    /// fails is the world's.
    fn from(error: FileError) -> Self {
        if error.is_input() {
            Failure::Input(error.into())
        } else {
            Failure::Other(error.into())
        }
    }
}

/// Reads a file the user named, with the path in the error.
fn read_input(path: &Path) -> Result<String, Failure> {
    yardmaster::io::scenario_files::read(path).input()
}

/// Loads a track plan from a file, or a built-in plan by name when no such file exists.
fn load_plan(path_or_name: &Path) -> Result<TrackGraph, Failure> {
    plan_source(path_or_name).map(|(graph, _)| graph).input()
}

/// A route's edges in driving order, each name with `+` for increasing s and `-` for decreasing.
fn route_edges(graph: &TrackGraph, route: &yardmaster::plan::Route) -> Vec<String> {
    route
        .steps
        .iter()
        .map(|d| {
            let sign = match d.direction {
                yardmaster::plan::Direction::Increasing => '+',
                yardmaster::plan::Direction::Decreasing => '-',
            };
            format!("{}{sign}", graph.edge(d.edge).name)
        })
        .collect()
}

/// `base`'s folder, for resolving paths written inside it.
fn folder_of(base: &Path) -> PathBuf {
    base.parent()
        .map_or_else(|| PathBuf::from("."), Path::to_path_buf)
}
