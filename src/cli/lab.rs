//! `yardmaster lab check lab.toml [--json] [--listen-s S]`: bring-up of the live lab, each part of
//! the set-up tried as the live run would use it (`yardmaster::io::lab_check`), one line per item;
//! exit status 1 when any fails.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::anyhow;
use clap::{Args, Subcommand};
use serde::Serialize;

use crate::cli::{Failure, InputContext};
use yardmaster::io::lab_check::{CheckItem, check_lab};
use yardmaster::io::lab_files::LabSource;

#[derive(Debug, Subcommand)]
pub enum LabCommand {
    /// Try each part of lab.toml: the plan, the Marvelmind registration and modem, each bridge,
    /// the calibration files; one line each, exit 1 when any fails.
    Check(CheckArgs),
}

#[derive(Debug, Args)]
pub struct CheckArgs {
    /// The lab set-up.
    #[arg(default_value = "lab.toml")]
    lab: PathBuf,
    /// Print `{"items": [{"item", "ok", "detail"}], "passed", "failed"}` instead of lines; the exit
    /// status is the same.
    #[arg(long)]
    json: bool,
    /// How long the Marvelmind modem is listened to, seconds.
    #[arg(long, default_value_t = 2.0)]
    listen_s: f64,
}

/// What `--json` prints.
#[derive(Serialize)]
struct CheckJson<'a> {
    items: &'a [CheckItem],
    passed: usize,
    failed: usize,
}

pub fn run(command: LabCommand) -> Result<(), Failure> {
    let LabCommand::Check(args) = command;
    if !(args.listen_s.is_finite() && (0.1..=60.0).contains(&args.listen_s)) {
        return Err(Failure::Input(anyhow!(
            "--listen-s {}: must be between 0.1 and 60",
            args.listen_s
        )));
    }
    let source = LabSource::load(&args.lab).input()?;
    let items = check_lab(&source, Duration::from_secs_f64(args.listen_s));
    let failed = items.iter().filter(|i| !i.ok).count();
    let passed = items.len() - failed;
    if args.json {
        let json = CheckJson {
            items: &items,
            passed,
            failed,
        };
        let text = serde_json::to_string_pretty(&json)
            .map_err(|e| Failure::Other(anyhow!("cannot write the checks: {e}")))?;
        println!("{text}");
    } else {
        for item in &items {
            let mark = if item.ok { "ok  " } else { "FAIL" };
            println!("{mark}  {}: {}", item.item, item.detail);
        }
        println!("{passed} of {} checks pass", items.len());
    }
    if failed > 0 {
        return Err(Failure::Other(anyhow!(
            "{}: {failed} of {} checks failed",
            args.lab.display(),
            items.len()
        )));
    }
    Ok(())
}
