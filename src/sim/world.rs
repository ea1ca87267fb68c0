//! The simulated world: the *true* set-up of the sensors (beacon positions, camera models and
//! poses). The pipeline never reads it; it uses the estimates in calibration/, as in the lab.

use serde::Deserialize;
use toml::Spanned;

use crate::config::plausible;
use crate::geom::YardPoint3;
use crate::source::{BadValue, Duplicate, FileError, FirstLines, Plausible, SourceText};
use crate::vision::camera::{CameraModel, Distortion, Intrinsics, Pose};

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
    pub marvelmind: MarvelmindWorld,
}

/// The Marvelmind system as it truly is in the simulated world.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MarvelmindWorld {
    #[serde(default)]
    pub frame: MarvelmindFrame,
    #[serde(default)]
    pub emulator: crate::sim::marvelmind::EmulatorConfig,
}

/// The system's own map frame: `marvelmind = Rz(yaw)ᵀ · (yard − origin)`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MarvelmindFrame {
    pub origin_x_mm: f64,
    pub origin_y_mm: f64,
    pub yaw_deg: f64,
}

impl MarvelmindFrame {
    /// A yard point in the system's frame (z is shared).
    pub fn marvelmind_from_yard(&self, p: YardPoint3) -> YardPoint3 {
        let (sin, cos) = self.yaw_deg.to_radians().sin_cos();
        let dx = p.x_mm - self.origin_x_mm;
        let dy = p.y_mm - self.origin_y_mm;
        YardPoint3 {
            x_mm: cos * dx + sin * dy,
            y_mm: -sin * dx + cos * dy,
            z_mm: p.z_mm,
        }
    }
}

pub type WorldError = FileError<WorldProblem>;

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum WorldProblem {
    #[error("invalid TOML: {message}")]
    Syntax { message: String },
    #[error(transparent)]
    BadValue(#[from] BadValue),
    #[error(transparent)]
    Duplicate(#[from] Duplicate),
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct WorldFile {
    world: Spanned<WorldSection>,
    #[serde(default)]
    beacon: Vec<Spanned<BeaconDef>>,
    #[serde(default)]
    camera: Vec<Spanned<TrueCamera>>,
    marvelmind: Option<Spanned<MarvelmindWorld>>,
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

impl TrueCamera {
    /// The camera's true lens and intrinsics, as [`crate::vision::camera`] models them.
    pub fn model(&self) -> CameraModel {
        CameraModel {
            intrinsics: Intrinsics {
                fx_px: self.fx_px,
                fy_px: self.fy_px,
                cx_px: self.cx_px,
                cy_px: self.cy_px,
                width_px: self.width_px,
                height_px: self.height_px,
            },
            distortion: Distortion::BrownConrady {
                k1: self.k1,
                k2: self.k2,
                p1: self.p1,
                p2: self.p2,
                k3: self.k3,
            },
        }
    }

    /// The camera's true place in the yard.
    pub fn pose(&self) -> Pose {
        Pose::from_yaw_pitch_roll_deg(
            [self.x_mm, self.y_mm, self.z_mm],
            self.yaw_deg,
            self.pitch_deg,
            self.roll_deg,
        )
    }

    /// Every number within its plausible range (`config::plausible`), the principal point on the
    /// image.
    fn check(&self) -> Result<(), BadValue> {
        BadValue::positive_within("fx_px", self.fx_px, plausible::FOCAL_LENGTH_PX)?;
        BadValue::positive_within("fy_px", self.fy_px, plausible::FOCAL_LENGTH_PX)?;
        BadValue::positive_within("z_mm", self.z_mm, plausible::HEIGHT_IN_ROOM_MM)?;
        let width = BadValue::within(
            "width_px",
            f64::from(self.width_px),
            plausible::IMAGE_SIDE_PX,
        )?;
        let height = BadValue::within(
            "height_px",
            f64::from(self.height_px),
            plausible::IMAGE_SIDE_PX,
        )?;
        let checks = [
            ("x_mm", self.x_mm, plausible::YARD_COORDINATE_MM),
            ("y_mm", self.y_mm, plausible::YARD_COORDINATE_MM),
            ("yaw_deg", self.yaw_deg, plausible::ANGLE_DEG),
            ("pitch_deg", self.pitch_deg, plausible::ANGLE_DEG),
            ("roll_deg", self.roll_deg, plausible::ANGLE_DEG),
            (
                "cx_px",
                self.cx_px,
                Plausible::new(0.0, width, "px (on the image)"),
            ),
            (
                "cy_px",
                self.cy_px,
                Plausible::new(0.0, height, "px (on the image)"),
            ),
            ("k1", self.k1, plausible::RADIAL_DISTORTION),
            ("k2", self.k2, plausible::RADIAL_DISTORTION),
            ("p1", self.p1, plausible::TANGENTIAL_DISTORTION),
            ("p2", self.p2, plausible::TANGENTIAL_DISTORTION),
            ("k3", self.k3, plausible::RADIAL_DISTORTION),
        ];
        for (field, value, range) in checks {
            BadValue::within(field, value, range)?;
        }
        Ok(())
    }
}

impl World {
    pub fn parse(file: &str, text: &str) -> Result<World, WorldError> {
        let source = SourceText::new(file, text);
        let raw: WorldFile = source.parse_toml(|message| WorldProblem::Syntax { message })?;
        let world_span = raw.world.span();
        let section = raw.world.into_inner();
        BadValue::within(
            "plate_height_mm",
            section.plate_height_mm,
            plausible::HEIGHT_IN_ROOM_MM,
        )
        .map_err(|p| source.error(&world_span, "[world]", p.into()))?;
        let mut beacon_lines = FirstLines::new("beacon");
        let mut beacons = Vec::with_capacity(raw.beacon.len());
        for def in &raw.beacon {
            let span = def.span();
            let b = def.get_ref();
            let element = format!("beacon {}", b.address);
            let fail = |p: WorldProblem| source.error(&span, element.clone(), p);
            beacon_lines
                .register(&b.address.to_string(), source.line_of(span.start))
                .map_err(|d| fail(d.into()))?;
            for (field, value, range) in [
                ("x_mm", b.x_mm, plausible::YARD_COORDINATE_MM),
                ("y_mm", b.y_mm, plausible::YARD_COORDINATE_MM),
                ("z_mm", b.z_mm, plausible::HEIGHT_IN_ROOM_MM),
            ] {
                BadValue::within(field, value, range).map_err(|p| fail(p.into()))?;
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
        let mut camera_lines = FirstLines::new("camera");
        let mut cameras = Vec::with_capacity(raw.camera.len());
        for def in raw.camera {
            let span = def.span();
            let camera = def.into_inner();
            let element = format!("camera \"{}\"", camera.id);
            let fail = |p: WorldProblem| source.error(&span, element.clone(), p);
            camera_lines
                .register(&camera.id, source.line_of(span.start))
                .map_err(|d| fail(d.into()))?;
            camera.check().map_err(|p| fail(p.into()))?;
            cameras.push(camera);
        }
        let (marvelmind_span, marvelmind) = match raw.marvelmind {
            Some(m) => (m.span(), m.into_inner()),
            None => (0..0, MarvelmindWorld::default()),
        };
        marvelmind
            .emulator
            .check()
            .map_err(|p| source.error(&marvelmind_span, "[marvelmind.emulator]", p.into()))?;
        Ok(World {
            layout: section.layout,
            plate_height_mm: section.plate_height_mm,
            beacons,
            cameras,
            marvelmind,
        })
    }
}

/// The simulated worlds built into the binary, by name.
pub const BUILTIN_WORLDS: &[(&str, &str)] = &[(
    "test-field",
    include_str!("../../layout/worlds/test-field.toml"),
)];

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
mod tests {
    use super::*;

    const TEST_FIELD: &str = include_str!("../../layout/worlds/test-field.toml");

    #[test]
    fn the_test_field_world_parses() {
        let world = World::parse("test-field.toml", TEST_FIELD).unwrap();
        assert_eq!(world.cameras.len(), 2);
        assert!(!world.beacons.is_empty());
    }

    #[test]
    fn values_beyond_a_lab_are_refused_with_their_range() {
        let cases = [
            (
                "z_mm = 1700.0",
                "z_mm = 1e9",
                "z_mm = 1e9: must be within 0 to 10000 mm",
            ),
            (
                "cx_px = 1926.4",
                "cx_px = 5000.0",
                "cx_px = 5000: must be within 0 to 3840 px (on the image)",
            ),
            (
                "width_px = 3840",
                "width_px = 4000000000",
                "width_px = 4e9: must be within 1 to 16384 px",
            ),
            (
                "k1 = -0.305",
                "k1 = 1e300",
                "k1 = 1e300: must be within -100 to 100",
            ),
            (
                "latency_ms = 60.0",
                "latency_ms = 1e12",
                "latency_ms = 1e12: must be within 0 to 10000 ms",
            ),
        ];
        for (good, bad, message) in cases {
            assert!(TEST_FIELD.contains(good), "{good}");
            let e = World::parse("w.toml", &TEST_FIELD.replacen(good, bad, 1))
                .unwrap_err()
                .to_string();
            assert!(e.contains(message), "{e}");
        }
    }
}
