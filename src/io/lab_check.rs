//! `yardmaster lab check`: each part of a lab set-up tried as the live run would use it, one item
//! each — the plan, the Marvelmind registration and modem (its port opened and listened to, the
//! bytes decoded), each locomotive's bridge (a tool's session: the key accepted, the ATO's state),
//! each ceiling camera (its MJPEG sizes, the configured mode granted, a frame read and decoded;
//! its calibration present and of its resolution), each calibration file and its age.

use std::sync::Arc;
use std::time::Duration as StdDuration;

use firmware_bridge::protocol::{FromLoco, PeerRole};
use firmware_bridge::secure::Entropy;
use firmware_bridge::tool::PeerSession;
use serde::Serialize;

use super::camera::{FormatRequest, VideoFormat, mjpeg_sizes};
use super::camera_stream::{open_device, stream_address};
use super::files::read_text;
use super::lab_files::LabSource;
use super::serial::{SerialEvent, SerialReader, marvelmind_port};
use crate::config::{LabCamera, LocoConfig, MarvelmindConfig};
use crate::time::{Clock, MonotonicClock};
use crate::ultrasonic::codec::Decoder;
use crate::ultrasonic::registration::Registration;
use crate::vision::calib::file::CameraCalibration;

/// How long a bridge has to take the session and say its state.
pub const BRIDGE_TIMEOUT: StdDuration = StdDuration::from_secs(2);
/// How long a camera has to deliver its first frame once its mode is granted.
pub const CAMERA_TIMEOUT: StdDuration = StdDuration::from_secs(3);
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
    for camera in &source.lab.cameras {
        items.push(check_camera(camera));
        items.push(check_camera_calibration(camera, &source.lab.calibration));
    }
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

/// One camera opened as the live run opens it (a V4L2 node's MJPEG sizes listed first), its
/// configured mode asked for, a frame read within [`CAMERA_TIMEOUT`] and decoded.
fn check_camera(camera: &LabCamera) -> CheckItem {
    let item = format!("camera {} {}", camera.name, camera.device.display());
    let outcome = (|| {
        let mut device = open_device(&camera.device).map_err(|e| crate::error_line(&e))?;
        let offered = if stream_address(&camera.device).is_none() {
            let sizes = mjpeg_sizes(&camera.device).map_err(|e| crate::error_line(&e))?;
            if !sizes.offers(camera.width_px, camera.height_px) {
                return Err(format!(
                    "MJPEG {}x{} is not offered; the camera offers {sizes}",
                    camera.width_px, camera.height_px
                ));
            }
            format!("; MJPEG sizes offered: {sizes}")
        } else {
            String::new()
        };
        let request = FormatRequest {
            format: VideoFormat::mjpeg(camera.width_px, camera.height_px, camera.rate_hz),
            accept_lower_rate: camera.accept_lower_rate,
        };
        let negotiated = device.open(&request).map_err(|e| crate::error_line(&e))?;
        let clock = MonotonicClock::start();
        let frame = loop {
            if clock.now().as_secs_f64() > CAMERA_TIMEOUT.as_secs_f64() {
                device.close();
                return Err(format!(
                    "{} granted, but no frame within {} s",
                    negotiated.granted,
                    CAMERA_TIMEOUT.as_secs()
                ));
            }
            match device.next_frame(StdDuration::from_millis(100)) {
                Ok(Some(frame)) => break frame,
                Ok(None) => {}
                Err(e) => return Err(crate::error_line(&e)),
            }
        };
        let waited_ms = clock.now().as_secs_f64() * 1000.0;
        device.close();
        let decoded = crate::vision::image_file::decode_gray(&frame.data).map_err(|e| {
            format!(
                "{} granted, but its frame does not decode: {e}",
                negotiated.granted
            )
        })?;
        if decoded.dimensions() != (camera.width_px, camera.height_px) {
            return Err(format!(
                "{} granted, but its frame decodes to {}x{} px",
                negotiated.granted,
                decoded.width(),
                decoded.height()
            ));
        }
        let shortfall = negotiated
            .rate_shortfall()
            .map_or_else(String::new, |s| format!(" ({s})"));
        Ok(format!(
            "{} granted{shortfall}; a frame in {waited_ms:.0} ms, {} kB{offered}",
            negotiated.granted,
            frame.data.len() / 1000
        ))
    })();
    CheckItem::new(item, outcome)
}

/// A camera's calibration file (`<folder>/<name>.toml`) read, with a plate pose, at a resolution
/// the camera's is a scaled copy of.
fn check_camera_calibration(camera: &LabCamera, folder: &std::path::Path) -> CheckItem {
    let file = folder.join(format!("{}.toml", camera.name));
    let item = format!("camera {} calibration {}", camera.name, file.display());
    let outcome = read_text(&file)
        .map_err(|e| crate::error_line(&e))
        .and_then(|text| {
            CameraCalibration::from_toml_str(&file.display().to_string(), &text)
                .map_err(|e| crate::error_line(&e))
        })
        .and_then(|calibration| {
            let (w, h) = (
                calibration.camera.intrinsics.width_px,
                calibration.camera.intrinsics.height_px,
            );
            if calibration.plate_pose.is_none() {
                return Err("no plate pose: run `yardmaster calibrate plate` for it".to_owned());
            }
            match camera.scale_of(w, h) {
                Some(1.0) => Ok(format!("made at {w}x{h}, the camera's")),
                Some(scale) => Ok(format!(
                    "made at {w}x{h}; the camera's {}x{} is {scale:.3} of it",
                    camera.width_px, camera.height_px
                )),
                None => Err(format!(
                    "made at {w}x{h}; the camera's {}x{} is not that scaled (same aspect, at \
                     most as large)",
                    camera.width_px, camera.height_px
                )),
            }
        });
    CheckItem::new(item, outcome)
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
