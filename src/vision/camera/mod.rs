//! Camera model of the ceiling webcams: pinhole intrinsics with a selectable lens distortion,
//! projection and unprojection, the camera's pose in the yard, and undistortion maps.
//!
//! # Frames and conventions
//!
//! - **Camera frame** (OpenCV's): origin at the optical centre, +z along the optical axis (out of
//!   the lens), +x to the right in the image, +y down in the image. Lengths in millimetres.
//! - **Normalised coordinates** `[x, y]`: the pinhole image at unit focal length, `x = X/Z`,
//!   `y = Y/Z` for a camera-frame point `[X, Y, Z]`. *Distorted* normalised coordinates `[x', y']`
//!   are what the lens makes of them; [`Intrinsics`] maps those to pixels.
//! - **Pixels** (OpenCV's): integer coordinates at pixel centres, `(0, 0)` the centre of the top-left
//!   pixel, `u` to the right, `v` down. `u = fx·x' + cx`, `v = fy·y' + cy`.
//! - **Yard frame**: the world file's frame, +z up; [`Pose`] holds `yard_from_camera`.
//!
//! All code here is pure: no IO, no clock, no threads. Every iterative solve is bounded and reports
//! its residual when it does not converge; nothing panics on any input.

pub(crate) mod lens_jacobian;
pub mod remap;

use std::f64::consts::{FRAC_PI_2, PI};

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::vision::camera::remap::RemapTable;

/// Residual, in pixels, below which [`CameraModel::undistort`] accepts a solution.
pub const UNDISTORT_TOLERANCE_PX: f64 = 1e-4;

/// Newton iterations tried before falling back to fixed-point iteration.
const NEWTON_MAX_ITERATIONS: u32 = 50;

/// Step halvings of the backtracking line search inside one Newton iteration.
const BACKTRACK_MAX_HALVINGS: u32 = 30;

/// Fixed-point iterations of the fallback (OpenCV's `cvUndistortPoints` scheme).
const FIXED_POINT_MAX_ITERATIONS: u32 = 500;

/// Relative step of the central finite differences that form the Newton Jacobian.
const JACOBIAN_RELATIVE_STEP: f64 = 1e-7;

/// Jacobian determinant below which the Newton step is considered singular.
const JACOBIAN_DETERMINANT_MIN: f64 = 1e-12;

/// Largest angle from the optical axis that pinhole (normalised) coordinates can express.
const PINHOLE_DOMAIN_LIMIT_RAD: f64 = FRAC_PI_2;

/// Largest angle from the optical axis that the Kannala–Brandt model accepts.
const FISHEYE_DOMAIN_LIMIT_RAD: f64 = PI;

/// Ray direction z-component (of a unit ray, in the yard frame) below which a ray counts as
/// parallel to a horizontal plane.
const RAY_PARALLEL_TO_PLANE_MIN: f64 = 1e-12;

/// The flip `diag(1, −1, −1)` of the world file's pose convention: at yaw = pitch = roll = 0 the
/// camera looks straight down with image x along yard +x and image y along yard −y.
const CAMERA_DOWN_FLIP_DIAGONAL: [f64; 3] = [1.0, -1.0, -1.0];

/// Errors of undistortion and unprojection.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum UndistortError {
    /// The point to undistort has a NaN or infinite coordinate.
    #[error("distorted point [{x}, {y}] is not finite")]
    NonFiniteInput { x: f64, y: f64 },
    /// Neither Newton's method nor the fixed-point fallback reached [`UNDISTORT_TOLERANCE_PX`].
    #[error(
        "undistortion did not converge: best residual {residual_px} px after {iterations} iterations"
    )]
    NotConverged { residual_px: f64, iterations: u32 },
    /// The solution is a ray beyond what the requested output can express (90° for normalised
    /// pinhole coordinates, 180° for a Kannala–Brandt ray).
    #[error("ray at {angle_deg}° from the optical axis is beyond the limit of {limit_deg}°")]
    OutsideDomain { angle_deg: f64, limit_deg: f64 },
}

/// Pinhole intrinsics in OpenCV's pixel convention (see the module documentation).
///
/// The camera matrix is `K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]` (no skew).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length along image x, in pixels.
    pub fx_px: f64,
    /// Focal length along image y, in pixels.
    pub fy_px: f64,
    /// Principal point, image x, in pixels (pixel centres at integers).
    pub cx_px: f64,
    /// Principal point, image y, in pixels (pixel centres at integers).
    pub cy_px: f64,
    /// Image width in pixels.
    pub width_px: u32,
    /// Image height in pixels.
    pub height_px: u32,
}

impl Intrinsics {
    /// The camera matrix `K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`.
    #[must_use]
    pub fn camera_matrix(&self) -> Matrix3<f64> {
        Matrix3::new(
            self.fx_px, 0.0, self.cx_px, 0.0, self.fy_px, self.cy_px, 0.0, 0.0, 1.0,
        )
    }

    /// Pixel of (distorted) normalised coordinates: `u = fx·x' + cx`, `v = fy·y' + cy`.
    #[must_use]
    pub fn pixel_from_normalised(&self, normalised: [f64; 2]) -> [f64; 2] {
        [
            self.fx_px * normalised[0] + self.cx_px,
            self.fy_px * normalised[1] + self.cy_px,
        ]
    }

    /// (Distorted) normalised coordinates of a pixel: the inverse of
    /// [`Intrinsics::pixel_from_normalised`].
    #[must_use]
    pub fn normalised_from_pixel(&self, pixel: [f64; 2]) -> [f64; 2] {
        [
            (pixel[0] - self.cx_px) / self.fx_px,
            (pixel[1] - self.cy_px) / self.fy_px,
        ]
    }
}

/// Lens distortion, with exactly OpenCV's formulas.
///
/// For the pinhole family ([`Distortion::None`], [`Distortion::BrownConrady`],
/// [`Distortion::Rational`]), with undistorted normalised `[x, y]` and `r² = x² + y²`
/// (`cv::projectPoints`):
///
/// ```text
/// radial = (1 + k1·r² + k2·r⁴ + k3·r⁶) / (1 + k4·r² + k5·r⁴ + k6·r⁶)
/// x' = x·radial + 2·p1·x·y + p2·(r² + 2·x²)
/// y' = y·radial + p1·(r² + 2·y²) + 2·p2·x·y
/// ```
///
/// Brown–Conrady is the five-coefficient model (`k4 = k5 = k6 = 0`); `Rational` is
/// `CALIB_RATIONAL_MODEL` with OpenCV's coefficient order `(k1, k2, p1, p2, k3, k4, k5, k6)`.
///
/// For [`Distortion::KannalaBrandt`] (`cv::fisheye`), with θ the angle of the ray from the optical
/// axis (`θ = atan(r)` for a point in front of the camera) and `[a, b]` the unit direction of
/// `[x, y]`:
///
/// ```text
/// θd = θ·(1 + k1·θ² + k2·θ⁴ + k3·θ⁶ + k4·θ⁸)
/// x' = θd·a,  y' = θd·b
/// ```
///
/// The fisheye model is evaluated from θ directly, so rays at 90° and beyond (up to 180°) project
/// and unproject; only the conversion to normalised pinhole coordinates is limited to θ < 90°.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "model", rename_all = "snake_case")]
pub enum Distortion {
    /// An ideal pinhole: `x' = x`, `y' = y`.
    None,
    /// OpenCV's default five-coefficient model.
    BrownConrady {
        k1: f64,
        k2: f64,
        p1: f64,
        p2: f64,
        k3: f64,
    },
    /// OpenCV's `CALIB_RATIONAL_MODEL`.
    Rational {
        k1: f64,
        k2: f64,
        p1: f64,
        p2: f64,
        k3: f64,
        k4: f64,
        k5: f64,
        k6: f64,
    },
    /// OpenCV's fisheye (Kannala–Brandt) model.
    KannalaBrandt { k1: f64, k2: f64, k3: f64, k4: f64 },
}

/// Coefficients of the pinhole family, with unused ones zero.
struct PinholeCoefficients {
    radial_numerator: [f64; 3],
    radial_denominator: [f64; 3],
    p1: f64,
    p2: f64,
}

impl Distortion {
    /// The coefficients in OpenCV's order for the model: `(k1, k2, p1, p2, k3)` for
    /// Brown–Conrady, `(k1, k2, p1, p2, k3, k4, k5, k6)` for the rational model, `(k1, k2, k3, k4)`
    /// for the fisheye model, none for an ideal pinhole.
    #[must_use]
    pub fn coefficients(&self) -> Vec<f64> {
        match *self {
            Self::None => Vec::new(),
            Self::BrownConrady { k1, k2, p1, p2, k3 } => vec![k1, k2, p1, p2, k3],
            Self::Rational {
                k1,
                k2,
                p1,
                p2,
                k3,
                k4,
                k5,
                k6,
            } => vec![k1, k2, p1, p2, k3, k4, k5, k6],
            Self::KannalaBrandt { k1, k2, k3, k4 } => vec![k1, k2, k3, k4],
        }
    }

    /// The model of this distortion, without its coefficients.
    #[must_use]
    pub fn model(&self) -> DistortionModel {
        match self {
            Self::None => DistortionModel::None,
            Self::BrownConrady { .. } => DistortionModel::BrownConrady,
            Self::Rational { .. } => DistortionModel::Rational,
            Self::KannalaBrandt { .. } => DistortionModel::KannalaBrandt,
        }
    }

    fn pinhole_coefficients(&self) -> Option<PinholeCoefficients> {
        match *self {
            Self::None => Some(PinholeCoefficients {
                radial_numerator: [0.0; 3],
                radial_denominator: [0.0; 3],
                p1: 0.0,
                p2: 0.0,
            }),
            Self::BrownConrady { k1, k2, p1, p2, k3 } => Some(PinholeCoefficients {
                radial_numerator: [k1, k2, k3],
                radial_denominator: [0.0; 3],
                p1,
                p2,
            }),
            Self::Rational {
                k1,
                k2,
                p1,
                p2,
                k3,
                k4,
                k5,
                k6,
            } => Some(PinholeCoefficients {
                radial_numerator: [k1, k2, k3],
                radial_denominator: [k4, k5, k6],
                p1,
                p2,
            }),
            Self::KannalaBrandt { .. } => None,
        }
    }

    /// The lens as `forward(s) = s·radial(s) + tangential(s)` in the solver's coordinates `s`:
    /// undistorted normalised `[x, y]` for the pinhole family, the angle vector `θ·[a, b]` for the
    /// fisheye model (whose radial factor is `θd/θ`, tangential part zero).
    fn radial_and_tangential(&self, s: [f64; 2]) -> (f64, [f64; 2]) {
        let [x, y] = s;
        let r2 = x * x + y * y;
        match self.pinhole_coefficients() {
            Some(c) => {
                let [k1, k2, k3] = c.radial_numerator;
                let [k4, k5, k6] = c.radial_denominator;
                let numerator = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
                let denominator = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6));
                let tangential = [
                    2.0 * c.p1 * x * y + c.p2 * (r2 + 2.0 * x * x),
                    c.p1 * (r2 + 2.0 * y * y) + 2.0 * c.p2 * x * y,
                ];
                (numerator / denominator, tangential)
            }
            None => {
                let radial = match *self {
                    Self::KannalaBrandt { k1, k2, k3, k4 } => {
                        // r2 here is θ².
                        1.0 + r2 * (k1 + r2 * (k2 + r2 * (k3 + r2 * k4)))
                    }
                    _ => 1.0,
                };
                (radial, [0.0, 0.0])
            }
        }
    }

    fn forward(&self, s: [f64; 2]) -> [f64; 2] {
        let (radial, tangential) = self.radial_and_tangential(s);
        [s[0] * radial + tangential[0], s[1] * radial + tangential[1]]
    }

    fn is_fisheye(&self) -> bool {
        matches!(self, Self::KannalaBrandt { .. })
    }
}

/// A lens model without its coefficients: what the calibration estimates
/// ([`crate::vision::calib::intrinsics::calibrate_intrinsics`]) and what the calibration files name
/// (the names of [`Distortion`]'s serde tag).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DistortionModel {
    /// An ideal pinhole: no coefficients.
    None,
    /// `k1, k2, p1, p2, k3`: OpenCV's `calibrateCamera` with `flags = 0`.
    BrownConrady,
    /// `k1, k2, p1, p2, k3, k4, k5, k6`: OpenCV's `CALIB_RATIONAL_MODEL`.
    Rational,
    /// `k1, k2, k3, k4` of `cv::fisheye`.
    KannalaBrandt,
}

/// Every coefficient name a distortion may hold, in OpenCV's order.
pub const DISTORTION_COEFFICIENT_NAMES: [&str; 8] =
    ["k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"];

impl DistortionModel {
    /// Every model.
    pub const ALL: [Self; 4] = [
        Self::None,
        Self::BrownConrady,
        Self::Rational,
        Self::KannalaBrandt,
    ];

    /// Number of coefficients the model has.
    #[must_use]
    pub fn coefficient_count(self) -> usize {
        self.coefficient_names().len()
    }

    /// The model's name in the files.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::BrownConrady => "brown_conrady",
            Self::Rational => "rational",
            Self::KannalaBrandt => "kannala_brandt",
        }
    }

    /// The model of a name in the files.
    #[must_use]
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.name() == name)
    }

    /// The model's coefficients in OpenCV's order.
    #[must_use]
    pub fn coefficient_names(self) -> &'static [&'static str] {
        match self {
            Self::None => &[],
            Self::BrownConrady => &DISTORTION_COEFFICIENT_NAMES[..5],
            Self::Rational => &DISTORTION_COEFFICIENT_NAMES,
            Self::KannalaBrandt => &["k1", "k2", "k3", "k4"],
        }
    }

    /// The model of a distortion and its coefficients in OpenCV's order.
    #[must_use]
    pub fn of(distortion: &Distortion) -> (Self, Vec<f64>) {
        (distortion.model(), distortion.coefficients())
    }

    /// The distortion with `coefficients` in OpenCV's order, missing ones zero and extra ones
    /// ignored.
    #[must_use]
    pub fn distortion(self, coefficients: &[f64]) -> Distortion {
        let at = |index: usize| coefficients.get(index).copied().unwrap_or(0.0);
        match self {
            Self::None => Distortion::None,
            Self::BrownConrady => Distortion::BrownConrady {
                k1: at(0),
                k2: at(1),
                p1: at(2),
                p2: at(3),
                k3: at(4),
            },
            Self::Rational => Distortion::Rational {
                k1: at(0),
                k2: at(1),
                p1: at(2),
                p2: at(3),
                k3: at(4),
                k4: at(5),
                k5: at(6),
                k6: at(7),
            },
            Self::KannalaBrandt => Distortion::KannalaBrandt {
                k1: at(0),
                k2: at(1),
                k3: at(2),
                k4: at(3),
            },
        }
    }

    /// The distortion with exactly the model's coefficients `c` in OpenCV's order; `None` for a
    /// wrong count.
    #[must_use]
    pub fn build(self, c: &[f64]) -> Option<Distortion> {
        Some(match (self, c) {
            (Self::None, []) => Distortion::None,
            (Self::BrownConrady, &[k1, k2, p1, p2, k3]) => {
                Distortion::BrownConrady { k1, k2, p1, p2, k3 }
            }
            (Self::Rational, &[k1, k2, p1, p2, k3, k4, k5, k6]) => Distortion::Rational {
                k1,
                k2,
                p1,
                p2,
                k3,
                k4,
                k5,
                k6,
            },
            (Self::KannalaBrandt, &[k1, k2, k3, k4]) => {
                Distortion::KannalaBrandt { k1, k2, k3, k4 }
            }
            _ => return None,
        })
    }
}

/// A calibrated camera: intrinsics and lens distortion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraModel {
    pub intrinsics: Intrinsics,
    pub distortion: Distortion,
}

impl CameraModel {
    /// The same camera read out at `scale` times its resolution (a webcam's reduced mode, or a
    /// reduced decode): focal lengths scale, the principal point keeps OpenCV's pixel-centre
    /// convention (`c' = (c + ½)·s − ½`), the lens — a function of normalised coordinates — is
    /// unchanged. The size rounds to whole pixels, so `scale` should divide it (½, ¼, …).
    #[must_use]
    pub fn scaled(&self, scale: f64) -> CameraModel {
        let size = |px: u32| ((f64::from(px) * scale).round().max(1.0)) as u32;
        let centre = |c: f64| (c + 0.5) * scale - 0.5;
        let i = &self.intrinsics;
        CameraModel {
            intrinsics: Intrinsics {
                fx_px: i.fx_px * scale,
                fy_px: i.fy_px * scale,
                cx_px: centre(i.cx_px),
                cy_px: centre(i.cy_px),
                width_px: size(i.width_px),
                height_px: size(i.height_px),
            },
            distortion: self.distortion,
        }
    }

    /// Distorted normalised coordinates of undistorted normalised `[x, y]` (the formulas on
    /// [`Distortion`]). For the fisheye model, `θ = atan(√(x² + y²))`.
    #[must_use]
    pub fn distort(&self, normalised: [f64; 2]) -> [f64; 2] {
        if self.distortion.is_fisheye() {
            let r = normalised[0].hypot(normalised[1]);
            let angle_per_radius = if r > 0.0 { r.atan() / r } else { 1.0 };
            self.distortion.forward([
                normalised[0] * angle_per_radius,
                normalised[1] * angle_per_radius,
            ])
        } else {
            self.distortion.forward(normalised)
        }
    }

    /// Undistorted normalised coordinates of distorted normalised `[x', y']`: the inverse of
    /// [`CameraModel::distort`].
    ///
    /// Newton's method on the 2×2 Jacobian (central finite differences, backtracking line search),
    /// falling back to OpenCV's fixed-point iteration; accepted once the residual of `distort`,
    /// measured in pixels, is below [`UNDISTORT_TOLERANCE_PX`].
    ///
    /// # Errors
    ///
    /// [`UndistortError::NonFiniteInput`], [`UndistortError::NotConverged`] with the best residual
    /// and the iterations spent, or, for the fisheye model, [`UndistortError::OutsideDomain`] when
    /// the ray is 90° or more off the axis and so has no pinhole coordinates.
    pub fn undistort(&self, distorted: [f64; 2]) -> Result<[f64; 2], UndistortError> {
        let s = self.solve_lens(distorted)?;
        if !self.distortion.is_fisheye() {
            return Ok(s);
        }
        let angle_rad = s[0].hypot(s[1]);
        if angle_rad >= PINHOLE_DOMAIN_LIMIT_RAD {
            return Err(UndistortError::OutsideDomain {
                angle_deg: angle_rad.to_degrees(),
                limit_deg: PINHOLE_DOMAIN_LIMIT_RAD.to_degrees(),
            });
        }
        let radius_per_angle = if angle_rad > 0.0 {
            angle_rad.tan() / angle_rad
        } else {
            1.0
        };
        Ok([s[0] * radius_per_angle, s[1] * radius_per_angle])
    }

    /// Pixel of a camera-frame point, or `None` when it has no image.
    ///
    /// Pinhole family: `None` for `z ≤ 0` (at or behind the camera). Kannala–Brandt: the angle
    /// `θ = atan2(√(X² + Y²), Z)` is used, so points beside and behind the image plane (`z ≤ 0`, up
    /// to but excluding 180°) project; `None` only on the optical axis behind the camera and at the
    /// origin. The pixel is not checked against the image bounds, nor against the region where the
    /// distortion polynomial is monotonic.
    #[must_use]
    pub fn project(&self, point_camera_mm: [f64; 3]) -> Option<[f64; 2]> {
        let [x_mm, y_mm, z_mm] = point_camera_mm;
        let s = if self.distortion.is_fisheye() {
            let off_axis_mm = x_mm.hypot(y_mm);
            if off_axis_mm > 0.0 {
                let angle_rad = off_axis_mm.atan2(z_mm);
                [
                    x_mm * angle_rad / off_axis_mm,
                    y_mm * angle_rad / off_axis_mm,
                ]
            } else if z_mm > 0.0 {
                [0.0, 0.0]
            } else {
                return None;
            }
        } else {
            if z_mm <= 0.0 || !z_mm.is_finite() {
                return None;
            }
            [x_mm / z_mm, y_mm / z_mm]
        };
        let distorted = self.distortion.forward(s);
        Some(self.pixel_from_normalised(distorted))
    }

    /// Unit ray in the camera frame through a pixel: the inverse of [`CameraModel::project`].
    ///
    /// # Errors
    ///
    /// As [`CameraModel::undistort`]; for the fisheye model [`UndistortError::OutsideDomain`] only
    /// beyond 180°.
    pub fn unproject(&self, pixel: [f64; 2]) -> Result<[f64; 3], UndistortError> {
        let s = self.solve_lens(self.normalised_from_pixel(pixel))?;
        if self.distortion.is_fisheye() {
            let angle_rad = s[0].hypot(s[1]);
            if angle_rad > FISHEYE_DOMAIN_LIMIT_RAD {
                return Err(UndistortError::OutsideDomain {
                    angle_deg: angle_rad.to_degrees(),
                    limit_deg: FISHEYE_DOMAIN_LIMIT_RAD.to_degrees(),
                });
            }
            let sin_per_angle = if angle_rad > 0.0 {
                angle_rad.sin() / angle_rad
            } else {
                1.0
            };
            Ok([s[0] * sin_per_angle, s[1] * sin_per_angle, angle_rad.cos()])
        } else {
            let norm = (s[0] * s[0] + s[1] * s[1] + 1.0).sqrt();
            Ok([s[0] / norm, s[1] / norm, 1.0 / norm])
        }
    }

    /// See [`Intrinsics::pixel_from_normalised`] (distorted normalised coordinates).
    #[must_use]
    pub fn pixel_from_normalised(&self, normalised: [f64; 2]) -> [f64; 2] {
        self.intrinsics.pixel_from_normalised(normalised)
    }

    /// See [`Intrinsics::normalised_from_pixel`] (distorted normalised coordinates).
    #[must_use]
    pub fn normalised_from_pixel(&self, pixel: [f64; 2]) -> [f64; 2] {
        self.intrinsics.normalised_from_pixel(pixel)
    }

    /// For every pixel of an undistorted pinhole image with intrinsics `target` (row-major), the
    /// pixel of this camera's distorted image that sees the same ray. Rays this camera cannot image
    /// get `[NaN, NaN]`, which [`remap_gray8`] treats as outside the image.
    #[must_use]
    pub fn undistortion_map(&self, target: &Intrinsics) -> RemapTable {
        let pixel_count = target.width_px as usize * target.height_px as usize;
        let mut source_px = Vec::with_capacity(pixel_count);
        for row in 0..target.height_px {
            for column in 0..target.width_px {
                let [x, y] = target.normalised_from_pixel([f64::from(column), f64::from(row)]);
                let source = self
                    .project([x, y, 1.0])
                    .map_or([f32::NAN, f32::NAN], |[u, v]| [u as f32, v as f32]);
                source_px.push(source);
            }
        }
        RemapTable {
            width_px: target.width_px,
            height_px: target.height_px,
            source_px,
        }
    }

    /// Inverts the lens in the solver's coordinates (see `Distortion::radial_and_tangential`).
    fn solve_lens(&self, target: [f64; 2]) -> Result<[f64; 2], UndistortError> {
        if !(target[0].is_finite() && target[1].is_finite()) {
            return Err(UndistortError::NonFiniteInput {
                x: target[0],
                y: target[1],
            });
        }
        let residual_px = |s: [f64; 2]| {
            let distorted = self.distortion.forward(s);
            let error_px = [
                (distorted[0] - target[0]) * self.intrinsics.fx_px,
                (distorted[1] - target[1]) * self.intrinsics.fy_px,
            ];
            let norm_px = error_px[0].hypot(error_px[1]);
            if norm_px.is_nan() {
                f64::INFINITY
            } else {
                norm_px
            }
        };

        let mut best = (target, residual_px(target));
        let mut iterations = 0_u32;

        // Newton's method from s = target, the solution for a lens without distortion.
        let mut s = target;
        let mut residual = best.1;
        while iterations < NEWTON_MAX_ITERATIONS {
            if residual < UNDISTORT_TOLERANCE_PX {
                return Ok(s);
            }
            iterations += 1;
            let Some(step) = self.newton_step(s, target) else {
                break;
            };
            let mut step_fraction = 1.0;
            let mut accepted = None;
            for _ in 0..BACKTRACK_MAX_HALVINGS {
                let candidate = [
                    s[0] + step_fraction * step[0],
                    s[1] + step_fraction * step[1],
                ];
                let candidate_residual = residual_px(candidate);
                if candidate_residual < residual {
                    accepted = Some((candidate, candidate_residual));
                    break;
                }
                step_fraction *= 0.5;
            }
            let Some((next, next_residual)) = accepted else {
                break;
            };
            s = next;
            residual = next_residual;
            if residual < best.1 {
                best = (s, residual);
            }
        }
        if residual < UNDISTORT_TOLERANCE_PX {
            return Ok(s);
        }

        // Fixed-point fallback: s ← (target − tangential(s)) / radial(s).
        let mut s = target;
        for _ in 0..FIXED_POINT_MAX_ITERATIONS {
            let residual = residual_px(s);
            if residual < best.1 {
                best = (s, residual);
            }
            if residual < UNDISTORT_TOLERANCE_PX {
                return Ok(s);
            }
            iterations += 1;
            let (radial, tangential) = self.distortion.radial_and_tangential(s);
            if !(radial.is_finite() && radial > 0.0) {
                break;
            }
            s = [
                (target[0] - tangential[0]) / radial,
                (target[1] - tangential[1]) / radial,
            ];
        }
        if best.1 < UNDISTORT_TOLERANCE_PX {
            return Ok(best.0);
        }
        Err(UndistortError::NotConverged {
            residual_px: best.1,
            iterations,
        })
    }

    /// Newton step `J⁻¹·(target − forward(s))`, or `None` where the Jacobian is singular.
    fn newton_step(&self, s: [f64; 2], target: [f64; 2]) -> Option<[f64; 2]> {
        let forward = |p: [f64; 2]| self.distortion.forward(p);
        let step_x = JACOBIAN_RELATIVE_STEP * s[0].abs().max(1.0);
        let step_y = JACOBIAN_RELATIVE_STEP * s[1].abs().max(1.0);
        let plus_x = forward([s[0] + step_x, s[1]]);
        let minus_x = forward([s[0] - step_x, s[1]]);
        let plus_y = forward([s[0], s[1] + step_y]);
        let minus_y = forward([s[0], s[1] - step_y]);
        // Columns: ∂forward/∂s_x and ∂forward/∂s_y.
        let a = (plus_x[0] - minus_x[0]) / (2.0 * step_x);
        let c = (plus_x[1] - minus_x[1]) / (2.0 * step_x);
        let b = (plus_y[0] - minus_y[0]) / (2.0 * step_y);
        let d = (plus_y[1] - minus_y[1]) / (2.0 * step_y);
        let determinant = a * d - b * c;
        if !determinant.is_finite() || determinant.abs() < JACOBIAN_DETERMINANT_MIN {
            return None;
        }
        let current = forward(s);
        let error = [target[0] - current[0], target[1] - current[1]];
        let step = [
            (d * error[0] - b * error[1]) / determinant,
            (a * error[1] - c * error[0]) / determinant,
        ];
        (step[0].is_finite() && step[1].is_finite()).then_some(step)
    }
}

/// Where a camera is in the yard.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Maps camera-frame points (mm) to yard-frame points (mm).
    pub yard_from_camera: Isometry3<f64>,
}

impl Pose {
    /// The world file's convention: `yard_from_camera = T(position) · Rz(yaw) · Ry(pitch) · Rx(roll)
    /// · diag(1, −1, −1)`, rotations about the yard's axes, angles in degrees. At yaw = pitch =
    /// roll = 0 the camera looks straight down (−z of the yard), image x along yard +x, image y
    /// along yard −y; at yaw 90° image x runs along yard +y and image y along yard +x.
    #[must_use]
    pub fn from_yaw_pitch_roll_deg(
        position_yard_mm: [f64; 3],
        yaw_deg: f64,
        pitch_deg: f64,
        roll_deg: f64,
    ) -> Self {
        let [flip_x, flip_y, flip_z] = CAMERA_DOWN_FLIP_DIAGONAL;
        let camera_down_flip = Rotation3::from_matrix_unchecked(Matrix3::from_diagonal(
            &Vector3::new(flip_x, flip_y, flip_z),
        ));
        let rotation = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians())
            * Rotation3::from_axis_angle(&Vector3::y_axis(), pitch_deg.to_radians())
            * Rotation3::from_axis_angle(&Vector3::x_axis(), roll_deg.to_radians())
            * camera_down_flip;
        let [x_mm, y_mm, z_mm] = position_yard_mm;
        Self {
            yard_from_camera: Isometry3::from_parts(
                Translation3::new(x_mm, y_mm, z_mm),
                UnitQuaternion::from_rotation_matrix(&rotation),
            ),
        }
    }

    /// Maps yard-frame points (mm) to camera-frame points (mm).
    #[must_use]
    pub fn camera_from_yard(&self) -> Isometry3<f64> {
        self.yard_from_camera.inverse()
    }

    /// Pixel of a yard-frame point, as [`CameraModel::project`].
    #[must_use]
    pub fn pixel_from_yard(
        &self,
        camera: &CameraModel,
        point_yard_mm: [f64; 3],
    ) -> Option<[f64; 2]> {
        let [x_mm, y_mm, z_mm] = point_yard_mm;
        let point_camera_mm = self.camera_from_yard() * Point3::new(x_mm, y_mm, z_mm);
        camera.project([point_camera_mm.x, point_camera_mm.y, point_camera_mm.z])
    }

    /// Yard point (mm) where the ray through `pixel` meets the horizontal plane `z = plane_z_mm` of
    /// the yard frame (the marker height). `None` when the pixel does not unproject, the ray runs
    /// parallel to the plane, or the plane lies behind the camera along the ray.
    #[must_use]
    pub fn ray_to_plane(
        &self,
        camera: &CameraModel,
        pixel: [f64; 2],
        plane_z_mm: f64,
    ) -> Option<[f64; 3]> {
        let [x, y, z] = camera.unproject(pixel).ok()?;
        let ray_yard = self.yard_from_camera.rotation * Vector3::new(x, y, z);
        let origin_yard_mm = self.yard_from_camera.translation.vector;
        if ray_yard.z.abs() < RAY_PARALLEL_TO_PLANE_MIN {
            return None;
        }
        let distance_mm = (plane_z_mm - origin_yard_mm.z) / ray_yard.z;
        if !(distance_mm > 0.0 && distance_mm.is_finite()) {
            return None;
        }
        let point_yard_mm = origin_yard_mm + ray_yard * distance_mm;
        Some([point_yard_mm.x, point_yard_mm.y, point_yard_mm.z])
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests fail loudly on a broken fixture")]
mod tests {
    use super::*;
    use crate::vision::camera::remap::remap_gray8;
    use proptest::prelude::*;

    /// Round-trip tolerance of the issue, in pixels.
    const ROUND_TRIP_TOLERANCE_PX: f64 = 0.01;

    /// The lab's ceiling webcams: 3840×2160 with fx ≈ 1500 px.
    fn lab_intrinsics() -> Intrinsics {
        Intrinsics {
            fx_px: 1500.0,
            fy_px: 1500.0,
            cx_px: 1919.5,
            cy_px: 1079.5,
            width_px: 3840,
            height_px: 2160,
        }
    }

    fn lab_camera(distortion: Distortion) -> CameraModel {
        CameraModel {
            intrinsics: lab_intrinsics(),
            distortion,
        }
    }

    fn lab_brown_conrady() -> Distortion {
        Distortion::BrownConrady {
            k1: -0.3,
            k2: 0.09,
            p1: 0.0005,
            p2: -0.0003,
            k3: 0.0,
        }
    }

    fn lab_rational() -> Distortion {
        Distortion::Rational {
            k1: -0.25,
            k2: 0.05,
            p1: 0.0005,
            p2: -0.0003,
            k3: 0.001,
            k4: 0.05,
            k5: 0.002,
            k6: 0.0001,
        }
    }

    fn lab_kannala_brandt() -> Distortion {
        Distortion::KannalaBrandt {
            k1: 0.05,
            k2: -0.01,
            k3: 0.002,
            k4: -0.0003,
        }
    }

    /// Every model, each at the lab's strength.
    fn lab_models() -> [CameraModel; 4] {
        [
            lab_camera(Distortion::None),
            lab_camera(lab_brown_conrady()),
            lab_camera(lab_rational()),
            lab_camera(lab_kannala_brandt()),
        ]
    }

    /// A grid over the whole image, every 60 px, including the four corner pixels and the edges.
    fn image_grid_px(intrinsics: &Intrinsics) -> Vec<[f64; 2]> {
        const GRID_STEP_PX: usize = 60;
        let last_u = f64::from(intrinsics.width_px - 1);
        let last_v = f64::from(intrinsics.height_px - 1);
        let mut us: Vec<f64> = (0..intrinsics.width_px)
            .step_by(GRID_STEP_PX)
            .map(f64::from)
            .collect();
        us.push(last_u);
        let mut vs: Vec<f64> = (0..intrinsics.height_px)
            .step_by(GRID_STEP_PX)
            .map(f64::from)
            .collect();
        vs.push(last_v);
        vs.iter()
            .flat_map(|&v| us.iter().map(move |&u| [u, v]))
            .collect()
    }

    fn distance_px(a: [f64; 2], b: [f64; 2]) -> f64 {
        (a[0] - b[0]).hypot(a[1] - b[1])
    }

    fn angle_between_rad(a: [f64; 3], b: [f64; 3]) -> f64 {
        let a = Vector3::new(a[0], a[1], a[2]);
        let b = Vector3::new(b[0], b[1], b[2]);
        a.angle(&b)
    }

    #[test]
    fn a_scaled_camera_sees_the_same_ray_at_the_scaled_pixel() {
        let full = lab_camera(Distortion::BrownConrady {
            k1: -0.3,
            k2: 0.09,
            k3: 0.0,
            p1: 0.0004,
            p2: -0.0003,
        });
        let quarter = full.scaled(0.25);
        assert_eq!(
            (quarter.intrinsics.width_px, quarter.intrinsics.height_px),
            (full.intrinsics.width_px / 4, full.intrinsics.height_px / 4)
        );
        for pixel in [
            [0.0, 0.0],
            [1919.5, 1079.5],
            [3839.0, 2159.0],
            [100.0, 2000.0],
        ] {
            // The full-resolution pixel (u, v) covers the quarter-resolution point (u + ½)/4 − ½.
            let small = [(pixel[0] + 0.5) / 4.0 - 0.5, (pixel[1] + 0.5) / 4.0 - 0.5];
            let a = full.unproject(pixel).unwrap();
            let b = quarter.unproject(small).unwrap();
            for axis in 0..3 {
                assert!((a[axis] / a[2] - b[axis] / b[2]).abs() < 1e-9, "{pixel:?}");
            }
        }
    }

    #[test]
    fn brown_conrady_matches_opencv_formula_by_hand() {
        let camera = lab_camera(Distortion::BrownConrady {
            k1: -0.3,
            k2: 0.09,
            p1: 0.001,
            p2: -0.002,
            k3: 0.01,
        });
        // [100, 200, 1000] mm → x = 0.1, y = 0.2; r² = 0.05, r⁴ = 0.0025, r⁶ = 0.000125.
        // radial = 1 − 0.3·0.05 + 0.09·0.0025 + 0.01·0.000125 = 0.98522625
        // x' = 0.1·0.98522625 + 2·0.001·0.1·0.2 + (−0.002)·(0.05 + 2·0.01)
        //    = 0.098522625 + 0.00004 − 0.00014 = 0.098422625
        // y' = 0.2·0.98522625 + 0.001·(0.05 + 2·0.04) + 2·(−0.002)·0.1·0.2
        //    = 0.19704525 + 0.00013 − 0.00008 = 0.19709525
        // u = 1500·0.098422625 + 1919.5 = 2067.1339375, v = 1500·0.19709525 + 1079.5 = 1375.142875
        let pixel = camera.project([100.0, 200.0, 1000.0]).unwrap();
        assert!((pixel[0] - 2067.1339375).abs() < 1e-9, "{pixel:?}");
        assert!((pixel[1] - 1375.142875).abs() < 1e-9, "{pixel:?}");
    }

    #[test]
    fn rational_matches_opencv_formula_by_hand() {
        let camera = lab_camera(Distortion::Rational {
            k1: -0.3,
            k2: 0.09,
            p1: 0.001,
            p2: -0.002,
            k3: 0.01,
            k4: 0.1,
            k5: 0.01,
            k6: 0.001,
        });
        // x = 0.1, y = 0.2, numerator 0.98522625 as in the Brown–Conrady case;
        // denominator = 1 + 0.1·0.05 + 0.01·0.0025 + 0.001·0.000125 = 1.005025125;
        // radial = 0.98522625 / 1.005025125 = 0.980300119362688
        // x' = 0.1·radial + 0.00004 − 0.00014 = 0.0979300119362688
        // y' = 0.2·radial + 0.00013 − 0.00008 = 0.1961100238725376
        // u = 1500·x' + 1919.5 = 2066.395017904403, v = 1500·y' + 1079.5 = 1373.665035808806
        let pixel = camera.project([100.0, 200.0, 1000.0]).unwrap();
        assert!((pixel[0] - 2066.395017904403).abs() < 1e-9, "{pixel:?}");
        assert!((pixel[1] - 1373.665035808806).abs() < 1e-9, "{pixel:?}");
    }

    #[test]
    fn kannala_brandt_matches_opencv_formula_by_hand() {
        let camera = lab_camera(lab_kannala_brandt());
        // [300, 400, 1000] mm → a = 0.3, b = 0.4, r = 0.5, θ = atan(0.5) = 0.4636476090008061;
        // θd = θ·(1 + 0.05·θ² − 0.01·θ⁴ + 0.002·θ⁶ − 0.0003·θ⁸) = 0.4684257598645169
        // x' = θd/r·a = 0.2810554559187101, y' = θd/r·b = 0.3747406078916136
        // u = 1500·x' + 1919.5 = 2341.083183878065, v = 1500·y' + 1079.5 = 1641.610911837420
        let pixel = camera.project([300.0, 400.0, 1000.0]).unwrap();
        assert!((pixel[0] - 2341.083183878065).abs() < 1e-9, "{pixel:?}");
        assert!((pixel[1] - 1641.61091183742).abs() < 1e-9, "{pixel:?}");
        // distort() from normalised coordinates agrees with project().
        let distorted = camera.distort([0.3, 0.4]);
        assert!((distorted[0] - 0.281_055_455_918_710_1).abs() < 1e-12);
        assert!((distorted[1] - 0.374_740_607_891_613_6).abs() < 1e-12);
    }

    #[test]
    fn no_distortion_is_the_pinhole() {
        let camera = lab_camera(Distortion::None);
        // u = 1500·(−250/500) + 1919.5 = 1169.5, v = 1500·(100/500) + 1079.5 = 1379.5
        let pixel = camera.project([-250.0, 100.0, 500.0]).unwrap();
        assert_eq!(pixel, [1169.5, 1379.5]);
        assert_eq!(camera.distort([0.3, -0.7]), [0.3, -0.7]);
    }

    #[test]
    fn distort_undistort_round_trip_over_the_whole_image_for_every_model() {
        for camera in lab_models() {
            for pixel in image_grid_px(&camera.intrinsics) {
                let distorted = camera.normalised_from_pixel(pixel);
                let undistorted = camera.undistort(distorted).unwrap_or_else(|error| {
                    panic!("{:?} at {pixel:?}: {error}", camera.distortion)
                });
                let back_px = camera.pixel_from_normalised(camera.distort(undistorted));
                assert!(
                    distance_px(back_px, pixel) < ROUND_TRIP_TOLERANCE_PX,
                    "{:?} at {pixel:?} came back at {back_px:?}",
                    camera.distortion
                );
            }
        }
    }

    #[test]
    fn project_unproject_round_trip_on_a_grid_including_corners() {
        for camera in lab_models() {
            let grid = image_grid_px(&camera.intrinsics);
            let corners = [[0.0, 0.0], [3839.0, 0.0], [0.0, 2159.0], [3839.0, 2159.0]];
            for pixel in grid.into_iter().chain(corners) {
                let ray = camera.unproject(pixel).unwrap();
                let norm = Vector3::new(ray[0], ray[1], ray[2]).norm();
                assert!((norm - 1.0).abs() < 1e-12, "ray {ray:?} is not unit");
                let back_px = camera.project(ray).unwrap();
                assert!(
                    distance_px(back_px, pixel) < ROUND_TRIP_TOLERANCE_PX,
                    "{:?} at {pixel:?} came back at {back_px:?}",
                    camera.distortion
                );
            }
        }
    }

    #[test]
    fn pinhole_models_have_no_image_behind_the_camera() {
        for camera in &lab_models()[..3] {
            assert_eq!(camera.project([10.0, 20.0, 0.0]), None);
            assert_eq!(camera.project([10.0, 20.0, -5.0]), None);
        }
    }

    #[test]
    fn kannala_brandt_projects_and_unprojects_beyond_100_degrees() {
        // fx = 1000 px puts the image corners at θd ≈ 2.2 rad, about 125° off axis.
        let camera = CameraModel {
            intrinsics: Intrinsics {
                fx_px: 1000.0,
                fy_px: 1000.0,
                ..lab_intrinsics()
            },
            distortion: lab_kannala_brandt(),
        };
        for angle_deg in [0.0, 30.0, 60.0, 89.0, 90.0, 100.0, 110.0, 120.0] {
            for azimuth_deg in [0.0, 45.0, 135.0, 200.0, 300.0] {
                let (angle_rad, azimuth_rad) =
                    (f64::to_radians(angle_deg), f64::to_radians(azimuth_deg));
                let ray = [
                    angle_rad.sin() * azimuth_rad.cos(),
                    angle_rad.sin() * azimuth_rad.sin(),
                    angle_rad.cos(),
                ];
                let pixel = camera.project(ray).unwrap();
                let back = camera.unproject(pixel).unwrap();
                assert!(
                    angle_between_rad(ray, back) < 1e-7,
                    "{angle_deg}° at azimuth {azimuth_deg}°: {ray:?} came back as {back:?}"
                );
            }
        }
        // A ray at 110° has z < 0 and no pinhole coordinates.
        let ray_110_deg = [
            f64::to_radians(110.0).sin(),
            0.0,
            f64::to_radians(110.0).cos(),
        ];
        let pixel = camera.project(ray_110_deg).unwrap();
        let error = camera
            .undistort(camera.normalised_from_pixel(pixel))
            .unwrap_err();
        assert!(
            matches!(error, UndistortError::OutsideDomain { angle_deg, limit_deg }
                if (angle_deg - 110.0).abs() < 1e-6 && limit_deg == 90.0),
            "{error:?}"
        );
        // Straight behind the camera there is no image.
        assert_eq!(camera.project([0.0, 0.0, -1.0]), None);
        assert_eq!(camera.project([0.0, 0.0, 0.0]), None);
    }

    #[test]
    fn undistort_reports_non_finite_input() {
        let camera = lab_camera(lab_brown_conrady());
        assert!(matches!(
            camera.undistort([f64::NAN, 0.0]),
            Err(UndistortError::NonFiniteInput { .. })
        ));
        assert!(matches!(
            camera.unproject([0.0, f64::INFINITY]),
            Err(UndistortError::NonFiniteInput { .. })
        ));
    }

    #[test]
    fn undistort_beyond_the_lens_range_fails_with_its_residual() {
        // r·(1 − r²) never exceeds 2/(3√3) ≈ 0.385: a distorted radius of 1 has no preimage.
        let camera = lab_camera(Distortion::BrownConrady {
            k1: -1.0,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        });
        let error = camera.undistort([1.0, 0.0]).unwrap_err();
        let UndistortError::NotConverged {
            residual_px,
            iterations,
        } = error
        else {
            panic!("{error:?}");
        };
        assert!(residual_px > 1.0, "{residual_px}");
        assert!(iterations <= NEWTON_MAX_ITERATIONS + FIXED_POINT_MAX_ITERATIONS);
    }

    fn looking_down_pose(yaw_deg: f64) -> Pose {
        Pose::from_yaw_pitch_roll_deg([1000.0, 2000.0, 2500.0], yaw_deg, 0.0, 0.0)
    }

    #[test]
    fn a_yard_point_straight_below_projects_to_the_principal_point() {
        let camera = lab_camera(lab_brown_conrady());
        for yaw_deg in [0.0, 37.0, 90.0, 180.0] {
            let pixel = looking_down_pose(yaw_deg)
                .pixel_from_yard(&camera, [1000.0, 2000.0, 0.0])
                .unwrap();
            assert!(distance_px(pixel, [1919.5, 1079.5]) < 1e-9, "{pixel:?}");
        }
    }

    #[test]
    fn yard_plus_x_is_plus_u_at_yaw_0_and_plus_v_at_yaw_90() {
        let camera = lab_camera(Distortion::None);
        let below = [1000.0, 2000.0, 0.0];
        let east = [1100.0, 2000.0, 0.0];
        let north = [1000.0, 2100.0, 0.0];

        let yaw_0 = looking_down_pose(0.0);
        let centre = yaw_0.pixel_from_yard(&camera, below).unwrap();
        let moved = yaw_0.pixel_from_yard(&camera, east).unwrap();
        // 100 mm at 2500 mm below with fx = 1500 px: 60 px.
        assert!((moved[0] - centre[0] - 60.0).abs() < 1e-9, "{moved:?}");
        assert!((moved[1] - centre[1]).abs() < 1e-9, "{moved:?}");
        // Image y runs along yard −y.
        let moved = yaw_0.pixel_from_yard(&camera, north).unwrap();
        assert!((moved[1] - centre[1] + 60.0).abs() < 1e-9, "{moved:?}");

        let yaw_90 = looking_down_pose(90.0);
        let moved = yaw_90.pixel_from_yard(&camera, east).unwrap();
        assert!((moved[0] - centre[0]).abs() < 1e-9, "{moved:?}");
        assert!((moved[1] - centre[1] - 60.0).abs() < 1e-9, "{moved:?}");
        // Image x runs along yard +y at yaw 90°.
        let moved = yaw_90.pixel_from_yard(&camera, north).unwrap();
        assert!((moved[0] - centre[0] - 60.0).abs() < 1e-9, "{moved:?}");
    }

    #[test]
    fn camera_from_yard_inverts_yard_from_camera() {
        let pose = Pose::from_yaw_pitch_roll_deg([500.0, -300.0, 2400.0], 30.0, 10.0, -5.0);
        let point = Point3::new(123.0, 456.0, 78.0);
        let back = pose.camera_from_yard() * (pose.yard_from_camera * point);
        assert!((back - point).norm() < 1e-9);
        // The optical axis (camera +z) points down into the yard while pitch and roll are small.
        let axis_yard = pose.yard_from_camera.rotation * Vector3::z();
        assert!(axis_yard.z < -0.9, "{axis_yard:?}");
    }

    #[test]
    fn ray_to_plane_recovers_the_yard_point_from_its_projection() {
        let marker_height_mm = 45.0;
        let pose = Pose::from_yaw_pitch_roll_deg([1500.0, 800.0, 2600.0], 25.0, 8.0, -4.0);
        for camera in lab_models() {
            for point_yard_mm in [
                [1500.0, 800.0, marker_height_mm],
                [2900.0, 1500.0, marker_height_mm],
                [100.0, -500.0, marker_height_mm],
            ] {
                let pixel = pose.pixel_from_yard(&camera, point_yard_mm).unwrap();
                let recovered = pose.ray_to_plane(&camera, pixel, marker_height_mm).unwrap();
                let error_mm = Vector3::from(recovered) - Vector3::from(point_yard_mm);
                assert!(
                    error_mm.norm() < 0.01,
                    "{:?}: {point_yard_mm:?} came back at {recovered:?}",
                    camera.distortion
                );
            }
        }
    }

    #[test]
    fn ray_to_plane_is_none_for_a_plane_behind_the_camera() {
        let camera = lab_camera(Distortion::None);
        let pose = looking_down_pose(0.0);
        assert_eq!(pose.ray_to_plane(&camera, [1919.5, 1079.5], 3000.0), None);
    }

    /// The lab camera at a quarter of its resolution (960×540, fx = 375 px): the same field of
    /// view, and few enough pixels to unproject every one of them in a test.
    fn quarter_scale_camera(distortion: Distortion) -> CameraModel {
        CameraModel {
            intrinsics: Intrinsics {
                fx_px: 375.0,
                fy_px: 375.0,
                cx_px: 479.5,
                cy_px: 269.5,
                width_px: 960,
                height_px: 540,
            },
            distortion,
        }
    }

    #[test]
    fn undistortion_map_sends_each_target_pixel_to_the_source_pixel_of_the_same_ray() {
        let target = Intrinsics {
            width_px: 96,
            height_px: 54,
            fx_px: 25.0,
            fy_px: 25.0,
            cx_px: 47.5,
            cy_px: 26.5,
        };
        let pinhole = CameraModel {
            intrinsics: target,
            distortion: Distortion::None,
        };
        for camera in lab_models() {
            let table = camera.undistortion_map(&target);
            assert_eq!(table.source_px.len(), 96 * 54);
            for row in 0..target.height_px {
                for column in 0..target.width_px {
                    let target_pixel = [f64::from(column), f64::from(row)];
                    let target_ray = pinhole.unproject(target_pixel).unwrap();
                    let [u, v] = table.source_px_at(column, row).unwrap();
                    let source_ray = camera.unproject([f64::from(u), f64::from(v)]).unwrap();
                    // f32 storage: about 2e-4 px at 3840 px, 1.5e-7 rad at 1500 px focal length.
                    assert!(
                        angle_between_rad(target_ray, source_ray) < 1e-6,
                        "{:?} at {target_pixel:?}",
                        camera.distortion
                    );
                }
            }
            assert_eq!(table.source_px_at(96, 0), None);
        }
    }

    #[test]
    fn a_straight_line_stays_straight_in_the_remapped_image() {
        // The world line x/z = LINE_NORMALISED_X (normalised), drawn in the distorted image by
        // marking every source pixel whose ray lies within half a target pixel of it.
        const LINE_NORMALISED_X: f64 = 0.9;
        const BRIGHT: u8 = 255;
        // A pinhole with a shorter focal length keeps most of the distorted field of view.
        let target = Intrinsics {
            fx_px: 250.0,
            fy_px: 250.0,
            ..quarter_scale_camera(Distortion::None).intrinsics
        };
        let half_width_normalised = 1.5 / target.fx_px;
        for camera in [
            quarter_scale_camera(lab_brown_conrady()),
            quarter_scale_camera(lab_kannala_brandt()),
        ] {
            let (width, height) = (camera.intrinsics.width_px, camera.intrinsics.height_px);
            let mut source = vec![0_u8; width as usize * height as usize];
            for row in 0..height {
                for column in 0..width {
                    let ray = camera
                        .unproject([f64::from(column), f64::from(row)])
                        .unwrap();
                    if ray[2] > 0.0
                        && (ray[0] / ray[2] - LINE_NORMALISED_X).abs() < half_width_normalised
                    {
                        source[row as usize * width as usize + column as usize] = BRIGHT;
                    }
                }
            }
            let table = camera.undistortion_map(&target);
            let remapped = remap_gray8(&source, width, height, &table).unwrap();
            let line_u_px = target.pixel_from_normalised([LINE_NORMALISED_X, 0.0])[0];
            let mut rows_checked = 0;
            for row in 0..target.height_px as usize {
                let start = row * target.width_px as usize;
                let line = &remapped[start..start + target.width_px as usize];
                let (weight, weighted_u) = line.iter().enumerate().fold(
                    (0.0, 0.0),
                    |(weight, weighted_u), (column, &gray)| {
                        let gray = f64::from(gray);
                        (weight + gray, weighted_u + gray * column as f64)
                    },
                );
                if weight == 0.0 {
                    continue;
                }
                rows_checked += 1;
                let centroid_u_px = weighted_u / weight;
                assert!(
                    (centroid_u_px - line_u_px).abs() < 1.0,
                    "{:?}: row {row} centroid {centroid_u_px} px, line at {line_u_px} px",
                    camera.distortion
                );
            }
            assert!(rows_checked > 250, "only {rows_checked} rows show the line");
        }
    }

    fn any_lab_model() -> impl Strategy<Value = CameraModel> {
        prop::sample::select(lab_models().to_vec())
    }

    proptest! {
        #[test]
        fn project_of_unproject_is_the_pixel(
            camera in any_lab_model(),
            u in 0.0..3839.0f64,
            v in 0.0..2159.0f64,
        ) {
            let ray = camera.unproject([u, v]).unwrap();
            let back_px = camera.project(ray).unwrap();
            prop_assert!(distance_px(back_px, [u, v]) < ROUND_TRIP_TOLERANCE_PX);
        }

        #[test]
        fn unproject_of_project_is_the_ray(
            camera in any_lab_model(),
            x_mm in -1500.0..1500.0f64,
            y_mm in -800.0..800.0_f64,
            z_mm in 500.0..3000.0f64,
        ) {
            let pixel = camera.project([x_mm, y_mm, z_mm]).unwrap();
            let ray = camera.unproject(pixel).unwrap();
            prop_assert!(angle_between_rad([x_mm, y_mm, z_mm], ray) < 1e-7);
        }

        #[test]
        fn undistort_never_panics(
            camera in any_lab_model(),
            x in -1e6..1e6_f64,
            y in -1e6..1e6_f64,
        ) {
            // Any outcome but a panic or a hang; a success must satisfy its own tolerance.
            if let Ok(undistorted) = camera.undistort([x, y]) {
                let back_px = camera.pixel_from_normalised(camera.distort(undistorted));
                prop_assert!(distance_px(back_px, camera.pixel_from_normalised([x, y])) < 1e-3);
            }
        }
    }
}
