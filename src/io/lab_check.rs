//! `yardmaster lab check`: each part of a lab set-up tried as the live run would use it, one item
//! each — the plan, the Marvelmind registration and modem (its port opened and listened to, the
//! bytes decoded), each locomotive's bridge (a tool's session: the key accepted, the ATO's state),
//! each calibration file and its age. The ceiling cameras join with the live lab's cameras.

use std::sync::Arc;
use std::time::Duration as StdDuration;

use firmware_bridge::protocol::{FromLoco, PeerRole};
use firmware_bridge::secure::Entropy;
use firmware_bridge::tool::PeerSession;
use serde::Serialize;

use super::files::read_text;
use super::lab_files::LabSource;
use super::serial::{SerialEvent, SerialReader, marvelmind_port};
use crate::config::{LocoConfig, MarvelmindConfig};
use crate::time::{Clock, MonotonicClock};
use crate::ultrasonic::codec::Decoder;
use crate::ultrasonic::registration::Registration;

/// How long a bridge has to take the session and say its state.
pub const BRIDGE_TIMEOUT: StdDuration = StdDuration::from_secs(2);
/// The session's name in the bridge's log.
const TOOL_NAME: &str = "yardmaster lab check";
/// Older than this, a calibration file is pointed out (it still passes).
const CALIBRATION_OLD: StdDuration = StdDuration::from_secs(30 * 24 * 3600);

/// One part of the set-up and how it fared.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CheckItem {
    /// What was checked, e.g. `loco 1 bridge 10.0.0.11:7401`.
    pub item: String,
    pub ok: bool,
    /// What was found, or why it failed.
    pub detail: String,
}

impl CheckItem {
    fn new(item: impl Into<String>, outcome: Result<String, String>) -> Self {
        let (ok, detail) = match outcome {
            Ok(detail) => (true, detail),
            Err(detail) => (false, detail),
        };
        Self {
            item: item.into(),
            ok,
            detail,
        }
    }
}

/// Every check of `source`, the modem listened to for `listen`.
pub fn check_lab(source: &LabSource, listen: StdDuration) -> Vec<CheckItem> {
    let graph = &source.graph;
    let mut items = vec![CheckItem::new(
        "plan",
        Ok(format!(
            "\"{}\": {} tracks, {} switches",
            graph.name(),
            graph.edge_ids().count(),
            graph.switch_ids().count()
        )),
    )];
    if let Some(m) = &source.lab.marvelmind {
        items.push(check_registration(m));
        items.push(check_modem(m, listen));
    }
    items.extend(check_bridges(&source.lab.locos));
    let folder = &source.lab.calibration;
    if !folder.exists() {
        items.push(CheckItem::new(
            format!("calibration folder {}", folder.display()),
            Ok("none yet: no camera calibration (a run without cameras needs none)".to_owned()),
        ));
    }
    items.extend(source.calibration_ages().into_iter().map(|(name, age)| {
        let outcome = age.map(|age| {
            let days = age.as_secs_f64() / 86_400.0;
            if age > CALIBRATION_OLD {
                format!("{days:.0} days old: older than 30 days, is it still right?")
            } else if days >= 1.0 {
                format!("{days:.0} days old")
            } else {
                format!("{:.1} h old", age.as_secs_f64() / 3600.0)
            }
        });
        CheckItem::new(format!("calibration {name}"), outcome)
    }));
    items
}

/// The registration file read and parsed as the live run reads it.
fn check_registration(m: &MarvelmindConfig) -> CheckItem {
    let outcome = read_text(&m.registration)
        .map_err(|e| crate::error_line(&e))
        .and_then(|text| Registration::from_toml_str(&text).map_err(|e| crate::error_line(&e)))
        .map(|r| {
            format!(
                "{} pairs, RMS residual {:.1} mm",
                r.residuals_mm.len(),
                r.rms_mm
            )
        });
    CheckItem::new(
        format!("marvelmind registration {}", m.registration.display()),
        outcome,
    )
}

/// The modem's port opened and read for `listen`: it passes once Marvelmind frames decode.
fn check_modem(m: &MarvelmindConfig, listen: StdDuration) -> CheckItem {
    let item = format!("marvelmind modem {}", m.port.display());
    let clock = Arc::new(MonotonicClock::start());
    let reader = match SerialReader::spawn(marvelmind_port(&m.port), clock.clone()) {
        Ok(reader) => reader,
        Err(e) => return CheckItem::new(item, Err(format!("cannot start the reader: {e}"))),
    };
    let mut decoder = Decoder::new();
    let mut bytes = 0_usize;
    let mut outage = None;
    while clock.now().as_secs_f64() < listen.as_secs_f64() {
        match reader.event_timeout(StdDuration::from_millis(50)) {
            Some(SerialEvent::Chunk(chunk)) => {
                bytes += chunk.bytes.len();
                decoder.push(&chunk.bytes);
                while decoder.next_frame().is_some() {}
            }
            Some(SerialEvent::Outage { reason, .. }) => outage = Some(reason),
            Some(SerialEvent::Connected { .. }) | None => {}
        }
    }
    let counters = decoder.counters();
    let listened = format!("in {:.1} s", listen.as_secs_f64());
    let outcome = if counters.frames() > 0 {
        Ok(format!(
            "{bytes} bytes, {} frames, {} CRC errors {listened}",
            counters.frames(),
            counters.crc_failures
        ))
    } else if bytes > 0 {
        Err(format!(
            "{bytes} bytes {listened} but no Marvelmind frame in them ({} CRC errors, {} bytes \
             skipped): another device, or the wrong baud rate?",
            counters.crc_failures, counters.bytes_skipped
        ))
    } else {
        Err(outage.map_or_else(
            || format!("no bytes {listened}: is the modem on and are the beacons awake?"),
            |reason| format!("cannot read it: {reason}"),
        ))
    };
    CheckItem::new(item, outcome)
}

/// Each locomotive's bridge tried at once, each within [`BRIDGE_TIMEOUT`].
fn check_bridges(locos: &[LocoConfig]) -> Vec<CheckItem> {
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(runtime) => runtime,
        Err(e) => {
            return vec![CheckItem::new(
                "bridges",
                Err(format!("cannot start the tokio runtime: {e}")),
            )];
        }
    };
    runtime.block_on(async {
        let mut checks = tokio::task::JoinSet::new();
        for (i, loco) in locos.iter().cloned().enumerate() {
            checks.spawn(async move { (i, check_bridge(loco).await) });
        }
        let mut items: Vec<(usize, CheckItem)> = Vec::new();
        while let Some(done) = checks.join_next().await {
            match done {
                Ok(item) => items.push(item),
                Err(e) => items.push((
                    usize::MAX,
                    CheckItem::new("bridges", Err(format!("a check failed: {e}"))),
                )),
            }
        }
        items.sort_by_key(|(i, _)| *i);
        items.into_iter().map(|(_, item)| item).collect()
    })
}

/// One bridge: its key read, a tool's session within [`BRIDGE_TIMEOUT`], the status it answers
/// the hello with.
async fn check_bridge(loco: LocoConfig) -> CheckItem {
    let Some(link) = &loco.link else {
        return CheckItem::new(
            format!("loco {} bridge", loco.id.0),
            Ok("no link in lab.toml: the run does not drive it".to_owned()),
        );
    };
    let item = format!("loco {} bridge {}", loco.id.0, link.address);
    let psk = match firmware_bridge::config::read_key_file(&link.key_file) {
        Ok(psk) => psk,
        Err(e) => return CheckItem::new(item, Err(crate::error_line(&e))),
    };
    let session = async {
        let mut session =
            PeerSession::connect(link.address, &psk, Entropy::Os, PeerRole::Tool, TOOL_NAME)
                .await
                .map_err(|e| crate::error_line(&e))?;
        loop {
            match session.next_message().await {
                Ok(FromLoco::Status(status)) => return Ok(status),
                Ok(_) => {}
                Err(e) => return Err(crate::error_line(&e)),
            }
        }
    };
    let outcome = match tokio::time::timeout(BRIDGE_TIMEOUT, session).await {
        Ok(Ok(status)) => {
            let faults = if status.faults.is_empty() {
                String::new()
            } else {
                format!(", faults {:?}", status.faults)
            };
            Ok(format!(
                "key accepted, ATO {:?}, odometer {:.0} mm{faults}",
                status.state, status.odometer_mm
            ))
        }
        Ok(Err(e)) => Err(e),
        Err(_) => Err(format!(
            "no session and state within {} s",
            BRIDGE_TIMEOUT.as_secs()
        )),
    };
    CheckItem::new(item, outcome)
}
