//! `yardmaster marvelmind register PAIRS.csv [--kind similarity|rigid] [--out FILE] [--force]
//! [--json]`, or `--sim` for the simulated lab.
//!
//! The fit is robust (outliers are left out and listed) and gated: a registration whose inliers'
//! RMS residual, number or share of the pairs is beyond the thresholds of
//! docs/marvelmind-registration.md is neither written nor printed unless `--force`. The result is
//! printed unless `--out` names a file, which is written whole and never over an existing one
//! without `--force`.

use std::path::PathBuf;

use anyhow::anyhow;
use clap::{Args, ValueEnum};
use serde::Serialize;
use tracing::warn;

use crate::cli::{Failure, InputContext, read_input};
use yardmaster::io::files::{Overwrite, write_atomic};
use yardmaster::plan::builtin_layout;
use yardmaster::sim::marvelmind::sim_survey;
use yardmaster::sim::{BUILTIN_WORLDS, World};
use yardmaster::ultrasonic::registration::{
    CsvPair, Registration, RegistrationKind, read_pairs_csv_lines,
};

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
    /// Where to save the registration (default: print it).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write (or print) it although the quality gate refuses it, and over an existing --out.
    #[arg(long)]
    force: bool,
    /// Print the fit as JSON: the registration, each pair's residual and whether it was left out,
    /// the gate's refusal (with --force) and the file written, if any.
    #[arg(long)]
    json: bool,
}

/// What `--json` prints.
#[derive(Serialize)]
struct RegisterJson<'a> {
    registration: &'a Registration,
    pairs: Vec<PairJson>,
    inliers: usize,
    /// Why the quality gate refuses the fit, when --force wrote it anyway.
    gate_refusal: Option<String>,
    /// The file written (`--out`), else the registration is only here.
    written: Option<String>,
}

/// One survey pair in `--json`.
#[derive(Serialize)]
struct PairJson {
    /// "pair 5 (line 7)", as in the messages.
    pair: String,
    residual_mm: f64,
    outlier: bool,
}

/// The survey's pairs and where each came from, for the messages.
struct Survey {
    pairs: Vec<CsvPair>,
    /// The pairs file, or `None` for the simulated lab.
    file: Option<PathBuf>,
}

impl Survey {
    /// "pair 5 (line 7)" for a file's pair, "pair 5" for the simulated lab's (1-based).
    fn name(&self, index: usize) -> String {
        match (&self.file, self.pairs.get(index)) {
            (Some(_), Some(pair)) => format!("pair {} (line {})", index + 1, pair.line),
            _ => format!("pair {}", index + 1),
        }
    }

    fn source(&self) -> String {
        self.file.as_ref().map_or_else(
            || "the simulated survey".to_owned(),
            |f| f.display().to_string(),
        )
    }
}

pub fn run(args: RegisterArgs) -> Result<(), Failure> {
    let kind = match args.kind {
        Kind::Similarity => RegistrationKind::Similarity,
        Kind::Rigid => RegistrationKind::Rigid,
    };
    let survey = match &args.pairs {
        Some(path) => {
            let text = read_input(path)?;
            let pairs = read_pairs_csv_lines(&text)
                .map_err(|e| anyhow!("{}: {e}", path.display()))
                .input()?;
            Survey {
                pairs,
                file: Some(path.clone()),
            }
        }
        None => Survey {
            pairs: sim_pairs()?
                .into_iter()
                .map(|pair| CsvPair { line: 0, pair })
                .collect(),
            file: None,
        },
    };
    let pairs: Vec<_> = survey.pairs.iter().map(|p| p.pair).collect();
    let registration = Registration::fit(&pairs, kind)
        .map_err(|e| anyhow!("{}: {e}", survey.source()))
        .input()?;
    if !args.json {
        for (i, r) in registration.residuals_mm.iter().enumerate() {
            let outlier = if registration.outliers.contains(&i) {
                "  outlier, left out"
            } else {
                ""
            };
            eprintln!("{}: residual {r:.2} mm{outlier}", survey.name(i));
        }
        eprintln!(
            "RMS {:.2} mm over {} inliers of {} pairs",
            registration.rms_mm,
            registration.inliers(),
            pairs.len()
        );
    }
    let outlier_names: Vec<String> = registration
        .outliers
        .iter()
        .map(|&i| {
            format!(
                "{}: {:.1} mm",
                survey.name(i),
                registration
                    .residuals_mm
                    .get(i)
                    .copied()
                    .unwrap_or(f64::NAN)
            )
        })
        .collect();
    let outliers = if outlier_names.is_empty() {
        String::new()
    } else {
        format!("; outliers: {}", outlier_names.join("; "))
    };
    // A registration no file may hold is refused whatever --force says: it could not be read.
    registration
        .validate()
        .map_err(|e| anyhow!("{}: the fit is implausible: {e}{outliers}", survey.source()))
        .input()?;
    let mut gate_refusal = None;
    match registration.gate() {
        Ok(()) => {}
        Err(refusal) if args.force => {
            warn!("the quality gate refuses it ({refusal}); written anyway (--force)");
            gate_refusal = Some(refusal.to_string());
        }
        Err(refusal) => {
            return Err(anyhow!(
                "{}: not written: {refusal}{outliers} (docs/marvelmind-registration.md; \
                 --force writes it anyway)",
                survey.source()
            ))
            .input();
        }
    }
    if !outlier_names.is_empty() && !args.json {
        eprintln!("left out as outliers: {}", outlier_names.join("; "));
    }
    let text = registration.to_toml_string();
    if let Some(path) = &args.out {
        write_atomic(path, text.as_bytes(), Overwrite::when(args.force))?;
        if !args.json {
            eprintln!("wrote {}", path.display());
        }
    }
    if args.json {
        let report = RegisterJson {
            registration: &registration,
            pairs: (registration.residuals_mm.iter().enumerate())
                .map(|(i, &residual_mm)| PairJson {
                    pair: survey.name(i),
                    residual_mm,
                    outlier: registration.outliers.contains(&i),
                })
                .collect(),
            inliers: registration.inliers(),
            gate_refusal,
            written: args.out.as_ref().map(|p| p.display().to_string()),
        };
        let json = serde_json::to_string_pretty(&report)
            .map_err(|e| Failure::Other(anyhow!("cannot write the fit: {e}")))?;
        println!("{json}");
    } else if args.out.is_none() {
        print!("{text}");
    }
    Ok(())
}

/// The simulated lab's survey: the beacons, and a hedge held on every place of the test field,
/// from the built-in world and plan (nothing is read from the working directory).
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
