//! `yardmaster marvelmind register PAIRS.csv [--kind similarity|rigid] [--out FILE]`, or `--sim` for
//! the simulated lab.

use std::path::PathBuf;

use anyhow::{Context, anyhow};
use clap::{Args, ValueEnum};

use crate::cli::{Failure, InputContext, read_input};
use yardmaster::plan::builtin_layout;
use yardmaster::sim::marvelmind::sim_survey;
use yardmaster::sim::{BUILTIN_WORLDS, World};
use yardmaster::ultrasonic::registration::{Registration, RegistrationKind, read_pairs_csv};

/// Where `--sim` writes the simulated lab's registration.
const SIM_REGISTRATION_FILE: &str = "calibration/sim/marvelmind.toml";

#[derive(Clone, Copy, Debug, ValueEnum)]
enum Kind {
    /// Rotation, translation and scale.
    Similarity,
    /// Rotation and translation only.
    Rigid,
}

#[derive(Debug, Args)]
pub struct RegisterArgs {
    /// Point pairs: marvelmind_x_mm,marvelmind_y_mm,marvelmind_z_mm,yard_x_mm,yard_y_mm,yard_z_mm.
    #[arg(required_unless_present = "sim")]
    pairs: Option<PathBuf>,
    /// Register the simulated lab: its beacons and the test field's places as surveyed marks.
    #[arg(long, conflicts_with = "pairs")]
    sim: bool,
    #[arg(long, value_enum, default_value = "rigid")]
    kind: Kind,
    /// Where to save the registration (default: print it; with --sim, calibration/sim/marvelmind.toml).
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn run(args: RegisterArgs) -> Result<(), Failure> {
    let kind = match args.kind {
        Kind::Similarity => RegistrationKind::Similarity,
        Kind::Rigid => RegistrationKind::Rigid,
    };
    let pairs = match &args.pairs {
        Some(path) => {
            let text = read_input(path)?;
            read_pairs_csv(&text)
                .with_context(|| format!("{}", path.display()))
                .input()?
        }
        None => sim_pairs()?,
    };
    let registration = Registration::fit(&pairs, kind).input()?;
    for (i, r) in registration.residuals_mm.iter().enumerate() {
        eprintln!("pair {:>2}: residual {r:.2} mm", i + 1);
    }
    eprintln!(
        "RMS {:.2} mm over {} pairs",
        registration.rms_mm,
        pairs.len()
    );
    let text = registration.to_toml_string();
    let out = args
        .out
        .or_else(|| args.sim.then(|| PathBuf::from(SIM_REGISTRATION_FILE)));
    match out {
        Some(path) => {
            std::fs::write(&path, text)
                .with_context(|| format!("cannot write {}", path.display()))
                .input()?;
            eprintln!("wrote {}", path.display());
        }
        None => print!("{text}"),
    }
    Ok(())
}

/// The simulated lab's survey: the beacons, and a hedge held on every place of the test field.
fn sim_pairs() -> Result<Vec<yardmaster::ultrasonic::registration::PointPair>, Failure> {
    let Some((name, text)) = BUILTIN_WORLDS.first() else {
        return Err(Failure::Other(anyhow!("no simulated world is built in")));
    };
    let world = World::parse(&format!("layout/worlds/{name}.toml"), text).input()?;
    let graph = builtin_layout(&world.layout)
        .ok_or_else(|| {
            Failure::Other(anyhow!("the world's plan {} is not built in", world.layout))
        })?
        .input()?;
    Ok(sim_survey(&world, &graph))
}
