//! The emergency stop on sessions of its own: for each locomotive, a tool's session to its bridge
//! (the Noise handshake with its key, a tool's hello, [`ToLoco::EmergencyStop`]) and the bridge's
//! acknowledgement, all locomotives at once, each within [`ESTOP_TIMEOUT`], whether a controller
//! runs or not. `yardmaster estop` and the GUI's stop button in the lab both stop this way.
//!
//! [`ToLoco::EmergencyStop`]: firmware_bridge::protocol::ToLoco::EmergencyStop

use std::net::SocketAddr;
use std::time::Duration as StdDuration;

use firmware_bridge::config::read_key_file;
use firmware_bridge::tool::emergency_stop;

use crate::config::{LocoConfig, LocoLink};

/// How long one locomotive's bridge has to acknowledge, connection and handshake included.
pub const ESTOP_TIMEOUT: StdDuration = StdDuration::from_secs(2);

/// One locomotive's outcome.
#[derive(Clone, Debug, PartialEq)]
pub struct EstopOutcome {
    pub loco: u16,
    pub name: String,
    pub address: Option<SocketAddr>,
    /// Acknowledged, or why it is not known to be stopped.
    pub result: Result<(), String>,
}

/// Stops every locomotive at once, the session named `tool` and the stop giving `reason`;
/// `done` sees each outcome as it comes; the outcomes are returned in the order given.
pub async fn stop_all(
    locos: Vec<LocoConfig>,
    tool: &str,
    reason: &str,
    done: &mut dyn FnMut(&EstopOutcome),
) -> Vec<EstopOutcome> {
    let mut tasks = tokio::task::JoinSet::new();
    for (i, loco) in locos.iter().enumerate() {
        let (link, tool, reason) = (loco.link.clone(), tool.to_owned(), reason.to_owned());
        tasks.spawn(async move { (i, stop_one(link, &tool, &reason).await) });
    }
    let mut results: Vec<Option<Result<(), String>>> = vec![None; locos.len()];
    while let Some(joined) = tasks.join_next().await {
        // A task only fails by panicking; its locomotive is then not known to be stopped (and
        // is reported below with the rest that have no result).
        let Ok((i, result)) = joined else { continue };
        let outcome = outcome_of(&locos[i], result.clone());
        done(&outcome);
        results[i] = Some(result);
    }
    locos
        .iter()
        .zip(results)
        .map(|(loco, result)| {
            outcome_of(
                loco,
                result.unwrap_or_else(|| Err("the stop task failed".to_owned())),
            )
        })
        .collect()
}

fn outcome_of(loco: &LocoConfig, result: Result<(), String>) -> EstopOutcome {
    EstopOutcome {
        loco: loco.id.0,
        name: loco.name.clone(),
        address: loco.link.as_ref().map(|l| l.address),
        result,
    }
}

/// One locomotive's emergency stop, acknowledged within [`ESTOP_TIMEOUT`].
async fn stop_one(link: Option<LocoLink>, tool: &str, reason: &str) -> Result<(), String> {
    let link = link.ok_or("lab.toml gives it no address and key_file")?;
    let psk = read_key_file(&link.key_file).map_err(|e| e.to_string())?;
    let stop = emergency_stop(link.address, &psk, tool, reason);
    match tokio::time::timeout(ESTOP_TIMEOUT, stop).await {
        Ok(result) => result.map_err(|e| e.to_string()),
        Err(_) => Err(format!(
            "no acknowledgement within {} ms",
            ESTOP_TIMEOUT.as_millis()
        )),
    }
}
