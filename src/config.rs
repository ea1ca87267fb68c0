//! `lab.toml`: the live set-up of the lab, validated with errors that name the file and line.
//!
//! lab.example.toml shows every section. Each sensor's issue adds its section here (cameras,
//! Marvelmind, the locomotive link); the foundation holds the lab, the plan, calibration and the
//! locomotives.
//!
//! The locomotive link: a `[[loco]]` with an `address` and a `key_file` can be reached on its
//! bridge (`loco-bridge` on its Raspberry Pi) by the controller and by `yardmaster estop`. Both are
//! optional — a locomotive not yet on the link has neither — but one without the other is refused.

use core::net::SocketAddr;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use toml::Spanned;

use crate::measure::LocoId;
use crate::source::{BadValue, Duplicate, FileError, FirstLines, SourceText};

/// The plausible ranges of the lab's physical quantities at model scale, shared by lab.toml, the
/// scenarios and the simulated worlds (docs/layout-format.md § Plausible values lists them): a
/// value outside its range is a typo or a wrong unit, refused with the range in the message.
pub mod plausible {
    use crate::source::{BadValue, Plausible};

    /// A locomotive's own numbers, as lab.toml and a scenario give them: its length, top speed and
    /// marker height.
    pub fn locomotive(
        length_mm: f64,
        max_speed_mm_per_s: f64,
        marker_height_mm: f64,
    ) -> Result<(), BadValue> {
        BadValue::within("length_mm", length_mm, VEHICLE_LENGTH_MM)?;
        BadValue::positive_within("max_speed_mm_per_s", max_speed_mm_per_s, SPEED_MM_PER_S)?;
        BadValue::within("marker_height_mm", marker_height_mm, HEIGHT_ABOVE_RAIL_MM)?;
        Ok(())
    }

    /// A locomotive or a wagon, buffer to buffer: a G-gauge vehicle is 150–800 mm.
    pub const VEHICLE_LENGTH_MM: Plausible = Plausible::new(50.0, 2000.0, "mm");
    /// A speed on the test field: G-gauge top speeds are about 1 m/s (115 km/h at 1:32).
    pub const SPEED_MM_PER_S: Plausible = Plausible::new(0.0, 2000.0, "mm/s");
    /// An acceleration or a service deceleration: 5 m/s² is half a g, far beyond adhesion.
    pub const ACCELERATION_MM_PER_S2: Plausible = Plausible::new(0.0, 5000.0, "mm/s²");
    /// A marker's or hedge's height above the rail head.
    pub const HEIGHT_ABOVE_RAIL_MM: Plausible = Plausible::new(0.0, 1000.0, "mm");
    /// A hedge's offset from its locomotive's reference point, along or across.
    pub const ON_BOARD_OFFSET_MM: Plausible = Plausible::new(-1000.0, 1000.0, "mm");
    /// A model-to-full-scale factor: from 1:1 to Z gauge's 1:220 and beyond.
    pub const SCALE: Plausible = Plausible::new(1.0, 1000.0, "");
    /// A dwell at a stop.
    pub const DWELL_S: Plausible = Plausible::new(0.0, 3600.0, "s");
    /// A run's duration: up to a day.
    pub const RUN_DURATION_S: Plausible = Plausible::new(0.0, 86_400.0, "s");
    /// A place in the yard's plane (x or y): the room is 6.2 m × 3.6 m, a lab hall 40 m.
    pub const YARD_COORDINATE_MM: Plausible = Plausible::new(-20_000.0, 20_000.0, "mm");
    /// A height in the room above the plate (beacons, cameras).
    pub const HEIGHT_IN_ROOM_MM: Plausible = Plausible::new(0.0, 10_000.0, "mm");
    /// An angle of a pose.
    pub const ANGLE_DEG: Plausible = Plausible::new(-360.0, 360.0, "°");
    /// An image's width or height: 16384 px is four times a 4K frame's width.
    pub const IMAGE_SIDE_PX: Plausible = Plausible::new(1.0, 16_384.0, "px");
    /// A focal length: a 4K webcam's is about 2500 px, a telephoto's 20000.
    pub const FOCAL_LENGTH_PX: Plausible = Plausible::new(0.0, 100_000.0, "px");
    /// A radial distortion coefficient (k1, k2, k3): fisheye lenses reach a few units.
    pub const RADIAL_DISTORTION: Plausible = Plausible::new(-100.0, 100.0, "");
    /// A tangential distortion coefficient (p1, p2): a decentred lens is at 1e-3.
    pub const TANGENTIAL_DISTORTION: Plausible = Plausible::new(-1.0, 1.0, "");
    /// A sensor's rate.
    pub const SENSOR_RATE_HZ: Plausible = Plausible::new(0.0, 1000.0, "Hz");
    /// A sensor's noise or error, one sigma or an extra range: a metre is a broken sensor.
    pub const SENSOR_ERROR_MM: Plausible = Plausible::new(0.0, 1000.0, "mm");
    /// A distance within the room (a zone, a jump).
    pub const ROOM_DISTANCE_MM: Plausible = Plausible::new(0.0, 20_000.0, "mm");
    /// A latency: ten seconds is a dead link.
    pub const LATENCY_MS: Plausible = Plausible::new(0.0, 10_000.0, "ms");
    /// A period between a sensor's occasional reports.
    pub const REPORT_PERIOD_S: Plausible = Plausible::new(0.0, 3600.0, "s");
    /// An error of the air's temperature as the speed of sound is computed from it.
    pub const TEMPERATURE_ERROR_C: Plausible = Plausible::new(-50.0, 50.0, "°C");
}

/// Model-to-full-scale factor used when nothing says otherwise (1:32, standard gauge on 45 mm).
pub const DEFAULT_SCALE: f64 = 32.0;

/// Where the live controller takes orders (`yardmaster order --lab`) when lab.toml does not say:
/// this machine only.
pub const DEFAULT_CONTROL_ADDRESS: &str = "127.0.0.1:7400";

/// The validated lab set-up.
#[derive(Clone, Debug, PartialEq)]
pub struct LabConfig {
    pub name: String,
    /// Full-scale length = model length × `scale`.
    pub scale: f64,
    /// The track plan, resolved against the config file's folder.
    pub layout: PathBuf,
    /// The calibration folder, resolved against the config file's folder.
    pub calibration: PathBuf,
    /// Where the live controller listens for orders (`[lab] control`).
    pub control: SocketAddr,
    /// Sorted by id.
    pub locos: Vec<LocoConfig>,
    pub marvelmind: Option<MarvelmindConfig>,
    /// The ceiling cameras (`[[camera]]`), in the file's order.
    pub cameras: Vec<LabCamera>,
    /// `[recording] split_mb`: a live recording that has grown this long (bytes) is finished and
    /// goes on in a new part; `None` never splits.
    pub recording_split_bytes: Option<u64>,
}

/// The smallest and largest `[recording] split_mb`.
pub const RECORDING_SPLIT_MB: crate::source::Plausible =
    crate::source::Plausible::new(0.1, 1_000_000.0, "MB");

/// A `[[camera]]` section: one ceiling camera of the live run.
#[derive(Clone, Debug, PartialEq)]
pub struct LabCamera {
    /// Its calibration's name (`calibration/<name>.toml`), its topics' and the log's.
    pub name: String,
    /// A V4L2 node, best its `/dev/v4l/by-id/…` link, or `tcp://HOST:PORT`, a frame stream
    /// (docs/frame-stream.md: the emulated lab's cameras); resolved against lab.toml's folder
    /// when it is a relative path.
    pub device: PathBuf,
    pub width_px: u32,
    pub height_px: u32,
    pub rate_hz: u32,
    /// Run at a lower rate than `rate_hz` if that is all the driver grants.
    pub accept_lower_rate: bool,
    /// A folder of JPEGs of the empty plate, the background's training frames; `None`: the first
    /// live frames train it (the locomotives standing then are learnt as background).
    pub empty_plate: Option<PathBuf>,
    /// The recording keeps every frame at the preview size and every n-th at full size; 0 keeps
    /// no full-size frame.
    pub full_frame_every: u32,
}

impl LabCamera {
    /// The factor from a calibration made at `calibrated_width_px` × `calibrated_height_px` to this
    /// camera's resolution: the same aspect (within a pixel), not larger; `None` when it is not.
    pub fn scale_of(&self, calibrated_width_px: u32, calibrated_height_px: u32) -> Option<f64> {
        let scale = f64::from(self.width_px) / f64::from(calibrated_width_px.max(1));
        let height = f64::from(calibrated_height_px) * scale;
        (scale <= 1.0 && (height - f64::from(self.height_px)).abs() <= 1.0).then_some(scale)
    }
}

/// Full-size frames the recording keeps by default: one a second at 30 Hz.
pub const DEFAULT_FULL_FRAME_EVERY: u32 = 30;

/// The `[marvelmind]` section: the modem, its stream, and which hedges ride on which locomotive.
#[derive(Clone, Debug, PartialEq)]
pub struct MarvelmindConfig {
    /// The modem's port, best a stable `/dev/serial/by-id/…` name.
    pub port: PathBuf,
    pub family: MarvelmindFamily,
    pub stream: MarvelmindStream,
    /// `yard_from_marvelmind`, resolved against the config file's folder.
    pub registration: PathBuf,
    /// Sorted by address.
    pub hedges: Vec<HedgeConfig>,
}

/// The packet family the system streams.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MarvelmindFamily {
    #[default]
    Realtime,
    Old,
}

/// The position stream the pipeline follows.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MarvelmindStream {
    #[default]
    FusedImu,
    Ultrasonic,
}

/// A hedge on a locomotive.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HedgeConfig {
    pub address: u8,
    pub loco: u16,
    /// Towards the locomotive's front from its reference point, mm.
    pub along_mm: f64,
    /// To the left, mm.
    #[serde(default)]
    pub across_mm: f64,
}

#[derive(Clone, Debug, PartialEq)]
pub struct LocoConfig {
    pub id: LocoId,
    pub name: String,
    pub length_mm: f64,
    /// Height of the locomotive's roof marker above the rail head: the plane camera rays meet.
    pub marker_height_mm: f64,
    pub max_speed_mm_per_s: f64,
    /// Where its bridge listens and its key; `None` for a locomotive not on the link.
    pub link: Option<LocoLink>,
    /// The service deceleration its bridge brakes with (the bridge's `[limits]`), for the
    /// controller's braking distances; `None` when lab.toml does not say.
    pub service_decel_mm_per_s2: Option<f64>,
}

/// How the controller and the tools reach a locomotive's bridge.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LocoLink {
    /// The bridge's listening address, e.g. `10.0.0.11:7401`.
    pub address: SocketAddr,
    /// The locomotive's pre-shared key file (64 hex digits), resolved against lab.toml's folder.
    pub key_file: PathBuf,
}

/// A lab set-up that could not be loaded.
pub type ConfigError = FileError<ConfigProblem>;

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ConfigProblem {
    #[error("invalid TOML: {message}")]
    Syntax { message: String },
    #[error(transparent)]
    BadValue(#[from] BadValue),
    #[error("{field} is empty")]
    Empty { field: &'static str },
    #[error(transparent)]
    Duplicate(#[from] Duplicate),
    #[error("no locomotive is configured")]
    NoLocos,
    #[error("hedge {address} names locomotive {loco}, which is not configured")]
    UnknownLoco { address: u8, loco: u16 },
    #[error("locomotive {loco} has {count} hedges; it needs two (front and rear) or none")]
    HedgeCount { loco: u16, count: usize },
    #[error(
        "{field} = \"{value}\" is not an IP address and port like \"10.0.0.11:7401\" ({reason})"
    )]
    BadAddress {
        field: &'static str,
        value: String,
        reason: String,
    },
    #[error("{field} = {value} is not an integer from {min} to {max}{unit}")]
    BadInteger {
        field: &'static str,
        value: i64,
        min: u32,
        max: u32,
        unit: &'static str,
    },
    #[error("camera \"{other}\" reads {device} already")]
    SharedDevice { other: String, device: String },
    #[error("{present} is given but {missing} is not; the link needs both (or neither)")]
    HalfLink {
        present: &'static str,
        missing: &'static str,
    },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LabFile {
    lab: Spanned<LabSection>,
    #[serde(default)]
    loco: Vec<Spanned<LocoSection>>,
    marvelmind: Option<Spanned<MarvelmindSection>>,
    #[serde(default)]
    camera: Vec<Spanned<CameraSection>>,
    recording: Option<Spanned<RecordingSection>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RecordingSection {
    split_mb: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraSection {
    name: String,
    device: String,
    width_px: i64,
    height_px: i64,
    rate_hz: i64,
    #[serde(default)]
    accept_lower_rate: bool,
    empty_plate: Option<String>,
    full_frame_every: Option<i64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct MarvelmindSection {
    port: String,
    #[serde(default)]
    family: MarvelmindFamily,
    #[serde(default)]
    stream: MarvelmindStream,
    registration: String,
    #[serde(default)]
    hedge: Vec<Spanned<HedgeConfig>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LabSection {
    name: String,
    #[serde(default = "default_scale")]
    scale: f64,
    layout: String,
    calibration: String,
    control: Option<String>,
}

fn default_scale() -> f64 {
    DEFAULT_SCALE
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LocoSection {
    id: u16,
    name: String,
    length_mm: f64,
    marker_height_mm: f64,
    max_speed_mm_per_s: f64,
    address: Option<String>,
    key_file: Option<String>,
    service_decel_mm_per_s2: Option<f64>,
}

impl LabConfig {
    /// Parses `text`, the contents of the file `file`; relative paths resolve against `base_dir`.
    pub fn parse(file: &str, text: &str, base_dir: &Path) -> Result<LabConfig, ConfigError> {
        let source = SourceText::new(file, text);
        let error = |span: std::ops::Range<usize>, element: String, problem| {
            source.error(&span, element, problem)
        };
        let raw: LabFile = source.parse_toml(|message| ConfigProblem::Syntax { message })?;
        let lab_span = raw.lab.span();
        let lab = raw.lab.into_inner();
        let element = "[lab]".to_owned();
        if lab.name.trim().is_empty() {
            return Err(error(
                lab_span,
                element,
                ConfigProblem::Empty { field: "name" },
            ));
        }
        BadValue::within("scale", lab.scale, plausible::SCALE)
            .map_err(|p| error(lab_span.clone(), element.clone(), p.into()))?;
        for (field, value) in [("layout", &lab.layout), ("calibration", &lab.calibration)] {
            if value.trim().is_empty() {
                return Err(error(
                    lab_span.clone(),
                    element.clone(),
                    ConfigProblem::Empty { field },
                ));
            }
        }
        if raw.loco.is_empty() {
            return Err(error(lab_span, element, ConfigProblem::NoLocos));
        }
        let mut loco_lines = FirstLines::new("locomotive");
        let mut locos = Vec::with_capacity(raw.loco.len());
        for def in raw.loco {
            let span = def.span();
            let l = def.into_inner();
            let element = format!("loco {}", l.id);
            let fail = |p: ConfigProblem| error(span.clone(), element.clone(), p);
            loco_lines
                .register(&l.id.to_string(), source.line_of(span.start))
                .map_err(|d| fail(d.into()))?;
            if l.name.trim().is_empty() {
                return Err(fail(ConfigProblem::Empty { field: "name" }));
            }
            plausible::locomotive(l.length_mm, l.max_speed_mm_per_s, l.marker_height_mm)
                .map_err(|p| fail(p.into()))?;
            if let Some(decel) = l.service_decel_mm_per_s2 {
                BadValue::positive_within(
                    "service_decel_mm_per_s2",
                    decel,
                    plausible::ACCELERATION_MM_PER_S2,
                )
                .map_err(|p| fail(p.into()))?;
            }
            let link = loco_link(l.address, l.key_file, base_dir).map_err(fail)?;
            locos.push(LocoConfig {
                id: LocoId(l.id),
                name: l.name,
                length_mm: l.length_mm,
                marker_height_mm: l.marker_height_mm,
                max_speed_mm_per_s: l.max_speed_mm_per_s,
                link,
                service_decel_mm_per_s2: l.service_decel_mm_per_s2,
            });
        }
        locos.sort_by_key(|l| l.id);
        let marvelmind = match raw.marvelmind {
            None => None,
            Some(section) => {
                let span = section.span();
                let m = section.into_inner();
                let element = "[marvelmind]".to_owned();
                for (field, value) in [("port", &m.port), ("registration", &m.registration)] {
                    if value.trim().is_empty() {
                        return Err(error(
                            span.clone(),
                            element.clone(),
                            ConfigProblem::Empty { field },
                        ));
                    }
                }
                let mut hedge_lines = FirstLines::new("hedge");
                let mut hedges = Vec::with_capacity(m.hedge.len());
                for def in m.hedge {
                    let span = def.span();
                    let h = def.into_inner();
                    let element = format!("hedge {}", h.address);
                    let fail = |p: ConfigProblem| error(span.clone(), element.clone(), p);
                    hedge_lines
                        .register(&h.address.to_string(), source.line_of(span.start))
                        .map_err(|d| fail(d.into()))?;
                    if !locos.iter().any(|l| l.id.0 == h.loco) {
                        return Err(fail(ConfigProblem::UnknownLoco {
                            address: h.address,
                            loco: h.loco,
                        }));
                    }
                    for (field, value) in [("along_mm", h.along_mm), ("across_mm", h.across_mm)] {
                        BadValue::within(field, value, plausible::ON_BOARD_OFFSET_MM)
                            .map_err(|p| fail(p.into()))?;
                    }
                    hedges.push(h);
                }
                for loco in &locos {
                    let count = hedges.iter().filter(|h| h.loco == loco.id.0).count();
                    if count != 0 && count != 2 {
                        return Err(error(
                            span.clone(),
                            element.clone(),
                            ConfigProblem::HedgeCount {
                                loco: loco.id.0,
                                count,
                            },
                        ));
                    }
                }
                hedges.sort_by_key(|h| h.address);
                Some(MarvelmindConfig {
                    port: PathBuf::from(m.port),
                    family: m.family,
                    stream: m.stream,
                    registration: base_dir.join(m.registration),
                    hedges,
                })
            }
        };
        let control_text = lab
            .control
            .clone()
            .unwrap_or_else(|| DEFAULT_CONTROL_ADDRESS.to_owned());
        let control = control_text.trim().parse::<SocketAddr>().map_err(|e| {
            error(
                lab_span.clone(),
                "[lab]".to_owned(),
                ConfigProblem::BadAddress {
                    field: "control",
                    reason: e.to_string(),
                    value: control_text.clone(),
                },
            )
        })?;
        let cameras = lab_cameras(&source, raw.camera, base_dir)?;
        let recording_split_bytes = match raw.recording {
            None => None,
            Some(section) => {
                let span = section.span();
                match section.into_inner().split_mb {
                    None => None,
                    Some(mb) => {
                        BadValue::within("split_mb", mb, RECORDING_SPLIT_MB)
                            .map_err(|p| source.error(&span, "[recording]".to_owned(), p.into()))?;
                        Some((mb * 1e6) as u64)
                    }
                }
            }
        };
        Ok(LabConfig {
            cameras,
            recording_split_bytes,
            name: lab.name,
            scale: lab.scale,
            control,
            layout: base_dir.join(lab.layout),
            calibration: base_dir.join(lab.calibration),
            locos,
            marvelmind,
        })
    }
}

/// The `[[camera]]` sections: names unique, devices not shared, sizes and rates in range.
fn lab_cameras(
    source: &SourceText<'_>,
    sections: Vec<Spanned<CameraSection>>,
    base_dir: &Path,
) -> Result<Vec<LabCamera>, ConfigError> {
    let side = plausible::IMAGE_SIDE_PX;
    let mut names = FirstLines::new("camera");
    let mut cameras: Vec<LabCamera> = Vec::with_capacity(sections.len());
    for def in sections {
        let span = def.span();
        let c = def.into_inner();
        let element = format!("camera \"{}\"", c.name);
        let fail = |p: ConfigProblem| source.error(&span, element.clone(), p);
        names
            .register(c.name.trim(), source.line_of(span.start))
            .map_err(|d| fail(d.into()))?;
        if c.name.trim().is_empty() {
            return Err(fail(ConfigProblem::Empty { field: "name" }));
        }
        if c.device.trim().is_empty() {
            return Err(fail(ConfigProblem::Empty { field: "device" }));
        }
        let integer = |field: &'static str, value: i64, min: u32, max: u32, unit: &'static str| {
            u32::try_from(value)
                .ok()
                .filter(|v| (min..=max).contains(v))
                .ok_or(ConfigProblem::BadInteger {
                    field,
                    value,
                    min,
                    max,
                    unit,
                })
        };
        let max_side = side.max as u32;
        let width_px = integer("width_px", c.width_px, 1, max_side, " px").map_err(fail)?;
        let height_px = integer("height_px", c.height_px, 1, max_side, " px").map_err(fail)?;
        let rate_hz = integer("rate_hz", c.rate_hz, 1, 240, " Hz").map_err(fail)?;
        let full_frame_every = match c.full_frame_every {
            Some(n) => integer("full_frame_every", n, 0, 100_000, "").map_err(fail)?,
            None => DEFAULT_FULL_FRAME_EVERY,
        };
        let device_text = c.device.trim();
        let device = if device_text.starts_with("tcp://") {
            PathBuf::from(device_text)
        } else {
            base_dir.join(device_text)
        };
        if let Some(other) = cameras.iter().find(|o| o.device == device) {
            return Err(fail(ConfigProblem::SharedDevice {
                other: other.name.clone(),
                device: device.display().to_string(),
            }));
        }
        let empty_plate = match c.empty_plate.as_deref().map(str::trim) {
            Some("") => {
                return Err(fail(ConfigProblem::Empty {
                    field: "empty_plate",
                }));
            }
            Some(folder) => Some(base_dir.join(folder)),
            None => None,
        };
        cameras.push(LabCamera {
            name: c.name.trim().to_owned(),
            device,
            width_px,
            height_px,
            rate_hz,
            accept_lower_rate: c.accept_lower_rate,
            empty_plate,
            full_frame_every,
        });
    }
    Ok(cameras)
}

/// A locomotive's link from its optional `address` and `key_file`: both or neither.
fn loco_link(
    address: Option<String>,
    key_file: Option<String>,
    base_dir: &Path,
) -> Result<Option<LocoLink>, ConfigProblem> {
    match (address, key_file) {
        (None, None) => Ok(None),
        (Some(_), None) => Err(ConfigProblem::HalfLink {
            present: "address",
            missing: "key_file",
        }),
        (None, Some(_)) => Err(ConfigProblem::HalfLink {
            present: "key_file",
            missing: "address",
        }),
        (Some(address), Some(key_file)) => {
            let address =
                address
                    .trim()
                    .parse::<SocketAddr>()
                    .map_err(|e| ConfigProblem::BadAddress {
                        field: "address",
                        reason: e.to_string(),
                        value: address,
                    })?;
            if key_file.trim().is_empty() {
                return Err(ConfigProblem::Empty { field: "key_file" });
            }
            Ok(Some(LocoLink {
                address,
                key_file: base_dir.join(key_file.trim()),
            }))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = include_str!("../lab.example.toml");

    fn parse(text: &str) -> Result<LabConfig, ConfigError> {
        LabConfig::parse("lab.toml", text, Path::new("/lab"))
    }

    #[test]
    fn the_example_parses() {
        let lab = parse(EXAMPLE).unwrap();
        assert_eq!(lab.scale, 32.0);
        assert_eq!(lab.layout, Path::new("/lab/layout/test-field.toml"));
        assert_eq!(lab.locos.len(), 2);
        assert!(lab.locos.windows(2).all(|w| w[0].id < w[1].id));
    }

    #[test]
    fn errors_name_the_line_and_the_problem() {
        let dup = EXAMPLE.replacen("id = 2", "id = 1", 1);
        let e = parse(&dup).unwrap_err();
        assert!(
            e.to_string()
                .contains("duplicate locomotive \"1\" (first defined on line"),
            "{e}"
        );
        assert!(e.to_string().starts_with("lab.toml:"), "{e}");

        let bad = EXAMPLE.replacen("marker_height_mm = 150.0", "marker_height_mm = -5.0", 1);
        let e = parse(&bad).unwrap_err();
        assert!(
            e.to_string()
                .contains("marker_height_mm = -5: must be within 0 to 1000 mm"),
            "{e}"
        );

        let typo = EXAMPLE.replacen("length_mm", "lenght_mm", 1);
        let e = parse(&typo).unwrap_err();
        assert!(e.to_string().contains("unknown field `lenght_mm`"), "{e}");

        let scale = EXAMPLE.replacen("scale = 32.0", "scale = 0.5", 1);
        assert!(
            parse(&scale)
                .unwrap_err()
                .to_string()
                .contains("scale = 0.5")
        );

        let stray = EXAMPLE.replacen("loco = 2", "loco = 7", 1);
        let e = parse(&stray).unwrap_err().to_string();
        assert!(
            e.contains("hedge 21: hedge 21 names locomotive 7, which is not configured"),
            "{e}"
        );

        let three = EXAMPLE.replacen("address = 21\nloco = 2", "address = 21\nloco = 1", 1);
        let e = parse(&three).unwrap_err().to_string();
        assert!(e.contains("[marvelmind]: locomotive 1 has 3 hedges"), "{e}");

        let twice = EXAMPLE.replacen("address = 12", "address = 11", 1);
        let e = parse(&twice).unwrap_err().to_string();
        assert!(e.contains("duplicate hedge \"11\""), "{e}");
    }

    #[test]
    fn the_ceiling_cameras() {
        let lab = parse(EXAMPLE).unwrap();
        let [west, east] = lab.cameras.as_slice() else {
            panic!("{:?}", lab.cameras);
        };
        assert_eq!(west.name, "ceiling-west");
        assert_eq!(
            west.device,
            Path::new("/dev/v4l/by-id/usb-046d_Logitech_BRIO_WEST-video-index0")
        );
        assert_eq!(
            (west.width_px, west.height_px, west.rate_hz),
            (3840, 2160, 30)
        );
        assert_eq!(
            west.empty_plate.as_deref(),
            Some(Path::new("/lab/calibration/empty/ceiling-west/"))
        );
        assert_eq!(west.full_frame_every, 30);
        assert_eq!(east.full_frame_every, DEFAULT_FULL_FRAME_EVERY);
        assert!(!east.accept_lower_rate);
        assert_eq!(west.scale_of(3840, 2160), Some(1.0));
        assert_eq!(west.scale_of(7680, 4320), Some(0.5));
        assert_eq!(
            west.scale_of(1920, 1080),
            None,
            "larger than its calibration"
        );
        assert_eq!(west.scale_of(3840, 2880), None, "another aspect");

        // A frame stream is kept as written; a relative device path resolves beside lab.toml.
        let streamed = EXAMPLE
            .replacen(
                "\"/dev/v4l/by-id/usb-046d_Logitech_BRIO_WEST-video-index0\"",
                "\"tcp://127.0.0.1:7410\"",
                1,
            )
            .replacen(
                "\"/dev/v4l/by-id/usb-046d_Logitech_BRIO_EAST-video-index0\"",
                "\"dev/video2\"",
                1,
            );
        let lab = parse(&streamed).unwrap();
        assert_eq!(lab.cameras[0].device, Path::new("tcp://127.0.0.1:7410"));
        assert_eq!(lab.cameras[1].device, Path::new("/lab/dev/video2"));

        let twice = EXAMPLE.replacen("name = \"ceiling-east\"", "name = \"ceiling-west\"", 1);
        let e = parse(&twice).unwrap_err().to_string();
        assert!(e.contains("duplicate camera \"ceiling-west\""), "{e}");

        let shared = EXAMPLE.replacen("BRIO_EAST", "BRIO_WEST", 1);
        let e = parse(&shared).unwrap_err().to_string();
        assert!(
            e.contains("camera \"ceiling-east\": camera \"ceiling-west\" reads /dev/v4l/by-id/"),
            "{e}"
        );

        let zero = EXAMPLE.replacen("height_px = 2160", "height_px = 0", 1);
        let e = parse(&zero).unwrap_err().to_string();
        assert!(
            e.contains(
                "camera \"ceiling-west\": height_px = 0 is not an integer from 1 to 16384 px"
            ),
            "{e}"
        );
        let rate = EXAMPLE.replacen("rate_hz = 30", "rate_hz = -5", 1);
        let e = parse(&rate).unwrap_err().to_string();
        assert!(
            e.contains("rate_hz = -5 is not an integer from 1 to 240 Hz"),
            "{e}"
        );
        let empty = EXAMPLE.replacen("\"calibration/empty/ceiling-east/\"", "\" \"", 1);
        let e = parse(&empty).unwrap_err().to_string();
        assert!(
            e.contains("camera \"ceiling-east\": empty_plate is empty"),
            "{e}"
        );
        assert_eq!(
            parse(EXAMPLE).unwrap().recording_split_bytes,
            Some(4_000_000_000)
        );
        let tiny = EXAMPLE.replacen("split_mb = 4000", "split_mb = 0.01", 1);
        let e = parse(&tiny).unwrap_err().to_string();
        assert!(e.contains("[recording]: split_mb = 0.01"), "{e}");
        let unknown = EXAMPLE.replacen("rate_hz = 30\n", "rate_hz = 30\nfps = 30\n", 1);
        let e = parse(&unknown).unwrap_err().to_string();
        assert!(e.contains("unknown field `fps`"), "{e}");
    }

    #[test]
    fn the_locomotive_link() {
        let lab = parse(EXAMPLE).unwrap();
        let link = lab.locos[0].link.as_ref().unwrap();
        assert_eq!(
            link.address,
            "10.0.0.11:7401".parse::<SocketAddr>().unwrap()
        );
        assert_eq!(link.key_file, Path::new("/lab/keys/loco-1.key"));
        assert_eq!(lab.locos[0].service_decel_mm_per_s2, Some(180.0));
        assert_eq!(
            lab.locos[1].link.as_ref().unwrap().address,
            "10.0.0.12:7401".parse::<SocketAddr>().unwrap()
        );

        // A locomotive without the link (every lab file before the link existed) still parses.
        let without: String = EXAMPLE
            .lines()
            .filter(|l| {
                !(l.starts_with("address = \"10.")
                    || l.starts_with("key_file")
                    || l.starts_with("service_decel"))
            })
            .map(|l| format!("{l}\n"))
            .collect();
        let lab = parse(&without).unwrap();
        assert!(lab.locos.iter().all(|l| l.link.is_none()));
        assert!(
            lab.locos
                .iter()
                .all(|l| l.service_decel_mm_per_s2.is_none())
        );

        let port = EXAMPLE.replacen("\"10.0.0.11:7401\"", "\"10.0.0.11\"", 1);
        let e = parse(&port).unwrap_err().to_string();
        assert!(
            e.contains("loco 1: address = \"10.0.0.11\" is not an IP address and port"),
            "{e}"
        );
        assert!(e.starts_with("lab.toml:15:"), "{e}"); // the [[loco]] line

        let control = EXAMPLE.replacen("\"127.0.0.1:7400\"", "\"localhost\"", 1);
        let e = parse(&control).unwrap_err().to_string();
        assert!(
            e.contains("[lab]: control = \"localhost\" is not an IP address and port"),
            "{e}"
        );
        assert_eq!(
            parse(EXAMPLE).unwrap().control,
            DEFAULT_CONTROL_ADDRESS.parse::<SocketAddr>().unwrap()
        );

        let half = EXAMPLE.replacen("key_file = \"keys/loco-2.key\"\n", "", 1);
        let e = parse(&half).unwrap_err().to_string();
        assert!(
            e.contains("loco 2: address is given but key_file is not"),
            "{e}"
        );

        let empty = EXAMPLE.replacen("\"keys/loco-1.key\"", "\" \"", 1);
        let e = parse(&empty).unwrap_err().to_string();
        assert!(e.contains("loco 1: key_file is empty"), "{e}");

        let decel = EXAMPLE.replacen(
            "service_decel_mm_per_s2 = 180.0",
            "service_decel_mm_per_s2 = 0.0",
            1,
        );
        let e = parse(&decel).unwrap_err().to_string();
        assert!(
            e.contains("service_decel_mm_per_s2 = 0: must be more than 0 and at most 5000 mm/s²"),
            "{e}"
        );
    }

    #[test]
    fn values_beyond_a_lab_are_refused_with_their_range() {
        let cases = [
            (
                "length_mm = 420.0",
                "length_mm = 1e6",
                "length_mm = 1000000: must be within 50 to 2000 mm",
            ),
            (
                "max_speed_mm_per_s = 350.0",
                "max_speed_mm_per_s = 1e308",
                "max_speed_mm_per_s = 1e308: must be more than 0 and at most 2000 mm/s",
            ),
            (
                "scale = 32.0",
                "scale = 1e308",
                "[lab]: scale = 1e308: must be within 1 to 1000",
            ),
            (
                "along_mm = 130.0",
                "along_mm = -5e4",
                "hedge 11: along_mm = -50000: must be within -1000 to 1000 mm",
            ),
        ];
        for (good, bad, message) in cases {
            assert!(EXAMPLE.contains(good), "{good}");
            let e = parse(&EXAMPLE.replacen(good, bad, 1))
                .unwrap_err()
                .to_string();
            assert!(e.contains(message), "{e}");
        }
    }

    #[test]
    fn the_marvelmind_section() {
        let m = parse(EXAMPLE).unwrap().marvelmind.unwrap();
        assert_eq!(m.family, MarvelmindFamily::Realtime);
        assert_eq!(m.stream, MarvelmindStream::FusedImu);
        assert_eq!(
            m.registration,
            Path::new("/lab/calibration/marvelmind.toml")
        );
        let addresses: Vec<u8> = m.hedges.iter().map(|h| h.address).collect();
        assert_eq!(addresses, [11, 12, 21, 22]);
        let without = EXAMPLE.split("[marvelmind]").next().unwrap();
        assert_eq!(parse(without).unwrap().marvelmind, None);
    }
}
