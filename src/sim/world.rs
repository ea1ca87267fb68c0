//! The simulated world: the *true* set-up of the sensors (beacon positions, camera models and
//! poses). The pipeline never reads it; it uses the estimates in calibration/, as in the lab.

use std::collections::BTreeMap;

use serde::Deserialize;
use toml::Spanned;

use crate::geom::YardPoint3;
use crate::source::{FileError, SourceText};

/// A stationary Marvelmind beacon, where it truly is.
#[derive(Clone, Debug, PartialEq)]
pub struct TrueBeacon {
    pub address: u8,
    pub at: YardPoint3,
}

/// A ceiling camera as it truly is: pinhole with OpenCV Brown–Conrady distortion.
///
/// Orientation (as layout/worlds/test-field.toml states it): `yard_from_camera = Rz(yaw) · Ry(pitch) ·
/// Rx(roll) · diag(1, −1, −1)`, rotations about the yard's axes. At yaw = pitch = roll = 0 the camera
/// looks straight down, image x along yard +x and image y along yard −y. Pixel coordinates are
/// OpenCV's: integers at pixel centres, (0, 0) the top-left pixel.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrueCamera {
    pub id: String,
    pub width_px: u32,
    pub height_px: u32,
    pub x_mm: f64,
    pub y_mm: f64,
    pub z_mm: f64,
    pub yaw_deg: f64,
    pub pitch_deg: f64,
    pub roll_deg: f64,
    pub fx_px: f64,
    pub fy_px: f64,
    pub cx_px: f64,
    pub cy_px: f64,
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
    pub k3: f64,
}

#[derive(Clone, Debug, PartialEq)]
pub struct World {
    /// The layout the world is built around, by name.
    pub layout: String,
    pub plate_height_mm: f64,
    /// Sorted by address.
    pub beacons: Vec<TrueBeacon>,
    pub cameras: Vec<TrueCamera>,
}

pub type WorldError = FileError<WorldProblem>;

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum WorldProblem {
    #[error("invalid TOML: {message}")]
    Syntax { message: String },
    #[error("{field} = {value}: {expected}")]
    BadValue {
        field: &'static str,
        value: f64,
        expected: &'static str,
    },
    #[error("duplicate {kind} \"{id}\" (first defined on line {first_line})")]
    Duplicate {
        kind: &'static str,
        id: String,
        first_line: usize,
    },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct WorldFile {
    world: WorldSection,
    #[serde(default)]
    beacon: Vec<Spanned<BeaconDef>>,
    #[serde(default)]
    camera: Vec<Spanned<TrueCamera>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct WorldSection {
    layout: String,
    plate_height_mm: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct BeaconDef {
    address: u8,
    x_mm: f64,
    y_mm: f64,
    z_mm: f64,
}

fn check(
    field: &'static str,
    value: f64,
    ok: bool,
    expected: &'static str,
) -> Result<(), WorldProblem> {
    if ok && value.is_finite() {
        Ok(())
    } else {
        Err(WorldProblem::BadValue {
            field,
            value,
            expected,
        })
    }
}

impl World {
    pub fn parse(file: &str, text: &str) -> Result<World, WorldError> {
        let source = SourceText::new(file, text);
        let raw: WorldFile = source.parse_toml(|message| WorldProblem::Syntax { message })?;
        let mut first_line: BTreeMap<String, usize> = BTreeMap::new();
        let mut register = |kind: &'static str, id: String, span: &std::ops::Range<usize>| {
            let line = source.line_of(span.start);
            match first_line.insert(format!("{kind}:{id}"), line) {
                Some(first_line) => Err(source.error(
                    span,
                    format!("{kind} {id}"),
                    WorldProblem::Duplicate {
                        kind,
                        id,
                        first_line,
                    },
                )),
                None => Ok(()),
            }
        };
        let mut beacons = Vec::with_capacity(raw.beacon.len());
        for def in &raw.beacon {
            let span = def.span();
            let b = def.get_ref();
            register("beacon", b.address.to_string(), &span)?;
            for (field, value) in [("x_mm", b.x_mm), ("y_mm", b.y_mm), ("z_mm", b.z_mm)] {
                check(field, value, true, "must be finite")
                    .map_err(|p| source.error(&span, format!("beacon {}", b.address), p))?;
            }
            beacons.push(TrueBeacon {
                address: b.address,
                at: YardPoint3 {
                    x_mm: b.x_mm,
                    y_mm: b.y_mm,
                    z_mm: b.z_mm,
                },
            });
        }
        beacons.sort_by_key(|b| b.address);
        let mut cameras = Vec::with_capacity(raw.camera.len());
        for def in raw.camera {
            let span = def.span();
            let c = def.into_inner();
            register("camera", c.id.clone(), &span)?;
            let element = format!("camera \"{}\"", c.id);
            let checks = [
                ("fx_px", c.fx_px, c.fx_px > 0.0, "must be positive"),
                ("fy_px", c.fy_px, c.fy_px > 0.0, "must be positive"),
                ("z_mm", c.z_mm, c.z_mm > 0.0, "must be above the plate"),
                (
                    "width_px",
                    f64::from(c.width_px),
                    c.width_px > 0,
                    "must be positive",
                ),
                (
                    "height_px",
                    f64::from(c.height_px),
                    c.height_px > 0,
                    "must be positive",
                ),
            ];
            for (field, value, ok, expected) in checks {
                check(field, value, ok, expected)
                    .map_err(|p| source.error(&span, element.clone(), p))?;
            }
            let rest = [
                ("x_mm", c.x_mm),
                ("y_mm", c.y_mm),
                ("yaw_deg", c.yaw_deg),
                ("pitch_deg", c.pitch_deg),
                ("roll_deg", c.roll_deg),
                ("cx_px", c.cx_px),
                ("cy_px", c.cy_px),
                ("k1", c.k1),
                ("k2", c.k2),
                ("p1", c.p1),
                ("p2", c.p2),
                ("k3", c.k3),
            ];
            for (field, value) in rest {
                check(field, value, true, "must be finite")
                    .map_err(|p| source.error(&span, element.clone(), p))?;
            }
            cameras.push(c);
        }
        check(
            "plate_height_mm",
            raw.world.plate_height_mm,
            raw.world.plate_height_mm >= 0.0,
            "must be zero or more",
        )
        .map_err(|p| source.error(&(0..0), "[world]", p))?;
        Ok(World {
            layout: raw.world.layout,
            plate_height_mm: raw.world.plate_height_mm,
            beacons,
            cameras,
        })
    }
}

/// The simulated worlds built into the binary, by name.
pub const BUILTIN_WORLDS: &[(&str, &str)] = &[(
    "test-field",
    include_str!("../../layout/worlds/test-field.toml"),
)];
