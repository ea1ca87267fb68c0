//! `yardmaster estop [--lab lab.toml] [--loco ID] [--json]`: stops locomotives on their own bridges.
//!
//! Independent of whether the controller runs: for each locomotive lab.toml names (or only
//! `--loco`), a session of its own to the bridge — the Noise handshake with the locomotive's key, a
//! tool's hello, [`ToLoco::EmergencyStop`] — and the bridge's acknowledgement, all locomotives at
//! once, each within [`ESTOP_TIMEOUT`]. A locomotive counts as stopped only once its bridge has
//! acknowledged; every other outcome (no link in lab.toml, an unreadable key, no connection, a
//! refusal, the timeout) is printed with its reason and makes the command fail.
//!
//! [`ToLoco::EmergencyStop`]: firmware_bridge::protocol::ToLoco::EmergencyStop

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration as StdDuration;

use anyhow::{Context, anyhow};
use clap::Args;
use serde::Serialize;

use crate::cli::{Failure, InputContext};
use firmware_bridge::config::read_key_file;
use firmware_bridge::tool::emergency_stop;
use yardmaster::config::{LocoConfig, LocoLink};
use yardmaster::io::lab_files::read_lab;

/// How long one locomotive's bridge has to acknowledge, connection and handshake included.
pub const ESTOP_TIMEOUT: StdDuration = StdDuration::from_secs(2);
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

/// One locomotive's outcome.
struct Outcome {
    loco: u16,
    name: String,
    address: Option<SocketAddr>,
    result: Result<(), String>,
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
    let outcomes = runtime.block_on(stop_all(targets));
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

/// Stops every locomotive at once; the outcomes in the order given.
async fn stop_all(locos: Vec<LocoConfig>) -> Vec<Outcome> {
    let tasks: Vec<_> = locos
        .into_iter()
        .map(|loco| {
            let task = tokio::spawn(stop_one(loco.link.clone()));
            (loco, task)
        })
        .collect();
    let mut outcomes = Vec::with_capacity(tasks.len());
    for (loco, task) in tasks {
        let result = task
            .await
            // A task only fails by panicking; its locomotive is then not known to be stopped.
            .unwrap_or_else(|e| Err(format!("the stop task failed: {e}")));
        outcomes.push(Outcome {
            loco: loco.id.0,
            name: loco.name,
            address: loco.link.map(|l| l.address),
            result,
        });
    }
    outcomes
}

/// One locomotive's emergency stop, acknowledged within [`ESTOP_TIMEOUT`].
async fn stop_one(link: Option<LocoLink>) -> Result<(), String> {
    let link = link.ok_or("lab.toml gives it no address and key_file")?;
    let psk = read_key_file(&link.key_file).map_err(|e| e.to_string())?;
    let stop = emergency_stop(link.address, &psk, TOOL_NAME, REASON);
    match tokio::time::timeout(ESTOP_TIMEOUT, stop).await {
        Ok(result) => result.map_err(|e| e.to_string()),
        Err(_) => Err(format!(
            "no acknowledgement within {} ms",
            ESTOP_TIMEOUT.as_millis()
        )),
    }
}
