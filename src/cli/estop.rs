//! `yardmaster estop [--lab lab.toml] [--loco ID] [--json]`: stops locomotives on their own bridges.
//!
//! Independent of whether the controller runs: for each locomotive lab.toml names (or only
//! `--loco`), a session of its own to the bridge — the Noise handshake with the locomotive's key, a
//! tool's hello, [`ToLoco::EmergencyStop`] — and the bridge's acknowledgement, all locomotives at
//! once, each within [`ESTOP_TIMEOUT`] (`yardmaster::io::estop`, which the GUI's stop button in the
//! lab uses too). A locomotive counts as stopped only once its bridge has
//! acknowledged; every other outcome (no link in lab.toml, an unreadable key, no connection, a
//! refusal, the timeout) is printed with its reason and makes the command fail.
//!
//! [`ToLoco::EmergencyStop`]: firmware_bridge::protocol::ToLoco::EmergencyStop
//! [`ESTOP_TIMEOUT`]: yardmaster::io::estop::ESTOP_TIMEOUT

use std::path::PathBuf;

use anyhow::{Context, anyhow};
use clap::Args;
use serde::Serialize;

use crate::cli::{Failure, InputContext};
use yardmaster::config::LocoConfig;
use yardmaster::io::estop::{EstopOutcome as Outcome, stop_all};
use yardmaster::io::lab_files::read_lab;

/// The session's name in the bridge's log.
const TOOL_NAME: &str = "yardmaster estop";
/// The reason the bridge records.
const REASON: &str = "yardmaster estop";

#[derive(Debug, Args)]
pub struct EstopArgs {
    /// The lab set-up naming each locomotive's bridge (address, key file).
    #[arg(long, default_value = "lab.toml")]
    lab: PathBuf,
    /// Stop only this locomotive (its id in lab.toml); all of them otherwise.
    #[arg(long)]
    loco: Option<u16>,
    /// Print the outcomes as JSON (`{"locos": [{"loco", "name", "address", "stopped", "reason"}],
    /// "stopped", "not_stopped"}`) instead of a line per locomotive; the exit status is the same.
    #[arg(long)]
    json: bool,
}

/// An outcome as `--json` prints it.
#[derive(Serialize)]
struct OutcomeJson<'a> {
    loco: u16,
    name: &'a str,
    address: Option<String>,
    stopped: bool,
    /// Why it is not known to be stopped.
    reason: Option<&'a str>,
}

/// What `--json` prints.
#[derive(Serialize)]
struct EstopJson<'a> {
    locos: Vec<OutcomeJson<'a>>,
    stopped: usize,
    not_stopped: usize,
}

pub fn run(args: EstopArgs) -> Result<(), Failure> {
    let (lab, _) = read_lab(&args.lab).input()?;
    let targets: Vec<LocoConfig> = match args.loco {
        None => lab.locos,
        Some(id) => {
            let loco = lab
                .locos
                .into_iter()
                .find(|l| l.id.0 == id)
                .ok_or_else(|| anyhow!("{} names no locomotive {id}", args.lab.display()))
                .input()?;
            vec![loco]
        }
    };
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the tokio runtime")
        .map_err(Failure::Other)?;
    let outcomes = runtime.block_on(stop_all(targets, TOOL_NAME, REASON, &mut |_| {}));
    let failed = outcomes.iter().filter(|o| o.result.is_err()).count();
    if args.json {
        let report = EstopJson {
            locos: outcomes.iter().map(OutcomeJson::from).collect(),
            stopped: outcomes.len() - failed,
            not_stopped: failed,
        };
        let text = serde_json::to_string_pretty(&report)
            .context("cannot write the outcomes")
            .map_err(Failure::Other)?;
        println!("{text}");
    } else {
        for outcome in &outcomes {
            println!("{}", describe(outcome));
        }
    }
    if failed == 0 {
        Ok(())
    } else {
        Err(Failure::Other(anyhow!(
            "{failed} of {} locomotives not confirmed stopped",
            outcomes.len()
        )))
    }
}

impl<'a> From<&'a Outcome> for OutcomeJson<'a> {
    fn from(outcome: &'a Outcome) -> Self {
        Self {
            loco: outcome.loco,
            name: &outcome.name,
            address: outcome.address.map(|a| a.to_string()),
            stopped: outcome.result.is_ok(),
            reason: outcome.result.as_ref().err().map(String::as_str),
        }
    }
}

/// One locomotive's line: `loco 1 (BR 80) at 10.0.0.21:7401: stopped`, or NOT STOPPED and why.
fn describe(outcome: &Outcome) -> String {
    let at = outcome
        .address
        .map_or_else(String::new, |a| format!(" at {a}"));
    match &outcome.result {
        Ok(()) => format!("loco {} ({}){at}: stopped", outcome.loco, outcome.name),
        Err(e) => format!(
            "loco {} ({}){at}: NOT STOPPED: {e}",
            outcome.loco, outcome.name
        ),
    }
}
