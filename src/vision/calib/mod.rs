//! Camera calibration (pure): chessboard corners in an image ([`chessboard`]), a camera's
//! intrinsics and lens from board views ([`intrinsics`], started by [`zhang`] or [`radial`] and
//! refined with the poses eliminated by [`refine`]), the stereo pair's extrinsics ([`stereo`]), a
//! camera's pose from known points and over the plate ([`pnp`], [`board_orientation`]), and the
//! calibration files that hold the results ([`file`]). This module holds what they share: the
//! board and its views, the options, the errors and the limits of calibration.
//!
//! # Frames and conventions
//!
//! - **Camera frame and pixels**: [`crate::vision::camera`]'s (OpenCV's): +x right, +y down, +z
//!   along the optical axis; pixel `(0, 0)` is the centre of the top-left pixel. Lengths in mm.
//! - **Board frame**: origin at the first inner corner, +x along a row of corners (increasing
//!   column), +y from row to row, +z = x × y (away from a camera that sees the board's front with
//!   the first corner top left). Corner `(column, row)` lies at `(column·square, row·square, 0)`;
//!   corners are listed row-major, index `row·columns + column`, as the chessboard detector
//!   returns them.
//! - `camera_from_board` maps board points to camera points; `right_from_left` maps left-camera
//!   points to right-camera points (OpenCV's `stereoCalibrate` `R`, `T`).
//! - Rotations in parameter vectors are rotation vectors (axis × angle, radians), OpenCV's
//!   `rvec`; a pose vector is `[ωx, ωy, ωz, tx, ty, tz]`.
//!
//! RMS figures are OpenCV's: `sqrt(Σ‖e_i‖² / N)` over the `N` points, `e_i` the 2-D pixel error.
//!
//! All code here is pure: no IO, no clock, no threads; every solve is bounded; nothing panics.

pub mod board_orientation;
pub mod chessboard;
pub mod file;
pub mod gates;
pub mod intrinsics;
pub mod pnp;
pub mod radial;
pub mod refine;
pub mod stereo;
pub mod zhang;

#[cfg(test)]
mod tests;

use nalgebra::{Isometry3, Vector3};

use crate::vision::calib::chessboard::BoardSize;
use crate::vision::camera::{CameraModel, Intrinsics, UndistortError};
use crate::vision::geometry::lm::{LmError, LmOptions};

/// Fewest views [`calibrate_intrinsics`] accepts. Each view gives Zhang's system two equations in
/// the five unknowns of `B` (up to scale, one fewer with zero skew); three views over-determine it.
pub const MIN_VIEWS: usize = 3;

/// Fewest board pairs [`calibrate_stereo`] accepts (OpenCV's minimum too): one pair of 54 corners
/// already determines the six parameters of `right_from_left`.
pub const MIN_STEREO_PAIRS: usize = 1;

/// Fewest points of a coplanar PnP set (a homography needs four).
pub const MIN_COPLANAR_POINTS: usize = 4;

/// Fewest points of a general PnP set (the DLT of a 3×4 projection needs six).
pub const MIN_NON_PLANAR_POINTS: usize = 6;

/// Smallest accepted ratio of the second-smallest to the largest singular value of Zhang's
/// (row-normalised, 6-column) constraint matrix. Below it the null space is more than
/// one-dimensional to within noise: the boards are parallel to each other (only translated) or
/// fronto-parallel, and `K` is not determined. Tilted views give 0.15–0.6 (OpenCV's 13-view sample
/// 0.16, 25 views tilted ±30° 0.39, three of them 0.37); five parallel boards seen by a pinhole
/// with 0.1 px noise give 4·10⁻⁴. A strong lens can lift parallel boards above it;
/// [`FOCAL_UNCERTAINTY_MAX`] catches those after the refinement.
pub const ZHANG_CONDITION_MIN: f64 = 1e-3;

/// Largest accepted standard deviation of the refined focal lengths per pixel of corner noise,
/// relative to them (the Gauss–Newton covariance at the solution). 25 views tilted towards the
/// camera give 1.1 %, 25 boards held near the plate 3.6 %, three tilted views 5.6 %, OpenCV's
/// 13-view sample 0.6 %; five parallel boards under a strong lens, which pass Zhang's test
/// because the lens makes their homographies differ, give 10⁴ and more.
pub const FOCAL_UNCERTAINTY_MAX: f64 = 0.1;

/// [`FOCAL_UNCERTAINTY_MAX`] for the central views at the start, before the refinement: 100 %.
/// Sets that calibrate give 0.9–4.3 % there, five parallel boards under a strong lens 1300 %.
pub const START_FOCAL_UNCERTAINTY_MAX: f64 = 1.0;

/// A point set whose smallest spread (singular value of the centred points) is below this fraction
/// of its largest is treated as coplanar by [`solve_pnp`]'s initialisation.
pub const COPLANAR_RATIO_MAX: f64 = 1e-2;

/// A point set whose second-largest spread is below this fraction of its largest is collinear:
/// [`solve_pnp`] refuses it.
pub const COLLINEAR_RATIO_MAX: f64 = 1e-4;

/// How far, as a fraction of the image size, the principal point may lie outside the image before
/// a model counts as absurd.
pub const PRINCIPAL_POINT_MARGIN_FRACTION: f64 = 0.5;

/// Views whose corners all lie within this fraction of the half-diagonal from the image centre
/// are *central*: they give the ray polynomial of [`Initialisation::RadialAlignment`], choose
/// between the starts, and are refined alone first. A strong lens bends the outer field into
/// shapes that the start's few terms fit only by moving the focal length.
pub const CENTRAL_REACH_FRACTION: f64 = 0.6;

/// Distortion coefficients refined on the central views (the first two of every model: its
/// two lowest radial terms).
const CENTRAL_STAGE_COEFFICIENTS: usize = 2;

/// Radii sampled when the ray polynomial of [`radial_initialisation`] is turned into the
/// requested model's coefficients.
const RAY_FIT_SAMPLES: usize = 50;

/// Rotation-vector norm below which `∂R/∂ω` is taken at ω = 0 (error of the order of the norm).
const SMALL_ROTATION_RAD: f64 = 1e-7;

/// Iteration bound of every SVD.
const SVD_MAX_ITERATIONS: usize = 1000;

/// Parameters of a rigid pose: rotation vector and translation.
const POSE_PARAMETER_COUNT: usize = 6;

/// `fx, fy, cx, cy`.
const INTRINSIC_PARAMETER_COUNT: usize = 4;

/// Largest iteration count of the refinement by default.
const DEFAULT_REFINEMENT_MAX_ITERATIONS: u32 = 100;

/// Relative cost decrease below which the solves stop by default. The refinement's cost is only
/// as exact as its pose solves, and a step that lowers the cost by less than this changes no
/// parameter by more than a small fraction of its uncertainty.
const DEFAULT_COST_TOLERANCE: f64 = 1e-10;

/// Relative step below which the solves stop by default.
const DEFAULT_STEP_TOLERANCE: f64 = 1e-10;

/// Largest iteration count of one pose solve by default.
const DEFAULT_POSE_MAX_ITERATIONS: u32 = 50;

/// Errors of calibration and pose estimation.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    /// Fewer views (or stereo pairs) than the method needs.
    #[error("{views} views given, at least {minimum} needed")]
    TooFewViews { views: usize, minimum: usize },
    /// A view does not hold one corner per inner corner of the board.
    #[error("view {view:?} has {corners} corners, the board has {expected}")]
    CornerCountMismatch {
        view: String,
        corners: usize,
        expected: usize,
    },
    /// A corner of a view is NaN or infinite.
    #[error("corner {corner} of view {view:?} is not finite")]
    NonFiniteCorner { view: String, corner: usize },
    /// The board has fewer than 2 × 2 inner corners or a square size that is not positive.
    #[error("board of {columns}×{rows} inner corners with {square_mm} mm squares is unusable")]
    InvalidBoard {
        columns: u32,
        rows: u32,
        square_mm: f64,
    },
    /// The image size is zero.
    #[error("image size {width_px}×{height_px} px is empty")]
    EmptyImage { width_px: u32, height_px: u32 },
    /// A view's homography could not be estimated or decomposed (its corners are degenerate).
    #[error("view {view:?} is degenerate: no homography or board pose from its corners")]
    DegenerateView { view: String },
    /// The views do not determine the camera: boards parallel to each other or fronto-parallel,
    /// or too few tilted views. `measure` says how it showed.
    #[error(
        "the views do not determine the intrinsics: {measure} is {value:e}, the limit {threshold:e} \
         (boards parallel to each other or fronto-parallel? tilt the board differently between \
         views)"
    )]
    IllConditioned {
        measure: Conditioning,
        value: f64,
        threshold: f64,
    },
    /// The closed form or the refinement produced a camera that cannot be right: a focal length
    /// that is not positive and finite, a principal point more than
    /// [`PRINCIPAL_POINT_MARGIN_FRACTION`] of the image outside it, or non-finite distortion.
    #[error(
        "{stage} gave an absurd camera: fx {fx_px} px, fy {fy_px} px, principal point \
         ({cx_px}, {cy_px}) px for a {width_px}×{height_px} px image"
    )]
    AbsurdCamera {
        stage: Stage,
        fx_px: f64,
        fy_px: f64,
        cx_px: f64,
        cy_px: f64,
        width_px: u32,
        height_px: u32,
    },
    /// The object and image point lists differ in length.
    #[error("{object_points} object points but {image_points} image points")]
    LengthMismatch {
        object_points: usize,
        image_points: usize,
    },
    /// Too few points for the pose.
    #[error("{points} points given, at least {minimum} needed")]
    TooFewPoints { points: usize, minimum: usize },
    /// An object point or pixel is NaN or infinite.
    #[error("point {index} is not finite")]
    NonFinitePoint { index: usize },
    /// The object points are (nearly) collinear or coincide: the pose about their line is free.
    #[error("the object points are collinear: spread ratio {ratio:e}, below {threshold:e}")]
    DegeneratePoints { ratio: f64, threshold: f64 },
    /// The pose puts an object point at or behind the camera.
    #[error("point {index} lies at depth {depth_mm} mm, not in front of the camera")]
    PointBehindCamera { index: usize, depth_mm: f64 },
    /// A pixel could not be undistorted.
    #[error("pixel {index} does not undistort: {source}")]
    Undistort {
        index: usize,
        source: UndistortError,
    },
    /// The Levenberg–Marquardt solve refused its start.
    #[error("refinement failed: {0}")]
    Refinement(#[from] LmError),
}

/// How [`CalibrationError::IllConditioned`] showed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Conditioning {
    /// Zhang's singular-value ratio fell below [`ZHANG_CONDITION_MIN`].
    ZhangRatio,
    /// The refined focal length's standard deviation per pixel of corner noise, relative to it,
    /// exceeded [`FOCAL_UNCERTAINTY_MAX`].
    FocalUncertainty,
}

impl std::fmt::Display for Conditioning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::ZhangRatio => "Zhang's singular-value ratio",
            Self::FocalUncertainty => "the focal length's relative uncertainty per pixel of noise",
        })
    }
}

/// Which step of [`calibrate_intrinsics`] an [`CalibrationError::AbsurdCamera`] comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Zhang's closed form.
    ClosedForm,
    /// The Levenberg–Marquardt refinement.
    Refinement,
}

impl std::fmt::Display for Stage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::ClosedForm => "Zhang's closed form",
            Self::Refinement => "the refinement",
        })
    }
}

/// A planar chessboard target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Board {
    /// Inner corners per row and rows of inner corners.
    pub size: BoardSize,
    /// Edge of one square, in mm.
    pub square_mm: f64,
}

impl Board {
    /// Number of inner corners, `columns × rows`.
    #[must_use]
    pub fn corner_count(&self) -> usize {
        self.size.columns as usize * self.size.rows as usize
    }

    /// The inner corners in the board frame (mm), row-major: index `row·columns + column` is
    /// `(column·square, row·square, 0)`.
    #[must_use]
    pub fn object_points_mm(&self) -> Vec<[f64; 3]> {
        (0..self.size.rows)
            .flat_map(|row| {
                (0..self.size.columns).map(move |column| {
                    [
                        f64::from(column) * self.square_mm,
                        f64::from(row) * self.square_mm,
                        0.0,
                    ]
                })
            })
            .collect()
    }

    fn validate(&self) -> Result<(), CalibrationError> {
        if self.size.columns < 2
            || self.size.rows < 2
            || !(self.square_mm.is_finite() && self.square_mm > 0.0)
        {
            return Err(CalibrationError::InvalidBoard {
                columns: self.size.columns,
                rows: self.size.rows,
                square_mm: self.square_mm,
            });
        }
        Ok(())
    }
}

/// Image size in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageSize {
    /// Image width in pixels.
    pub width_px: u32,
    /// Image height in pixels.
    pub height_px: u32,
}

/// One image's detected board corners, row-major as [`Board::object_points_mm`].
#[derive(Debug, Clone, PartialEq)]
pub struct BoardView {
    /// Where the view comes from (the image name), for error messages.
    pub name: String,
    /// The corners in pixels.
    pub corners_px: Vec<[f64; 2]>,
}

/// One board pose seen by both cameras of a stereo pair.
#[derive(Debug, Clone, PartialEq)]
pub struct StereoView {
    /// The board in the left camera's image.
    pub left: BoardView,
    /// The same board pose in the right camera's image.
    pub right: BoardView,
}

/// Settings of the solves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrationOptions {
    /// The refinement of the camera (intrinsics and distortion) or of `right_from_left`.
    pub refinement: LmOptions,
    /// Every pose solve: each board pose inside the refinement, and [`solve_pnp`]'s.
    pub pose: LmOptions,
}

impl Default for CalibrationOptions {
    fn default() -> Self {
        Self {
            refinement: LmOptions {
                max_iterations: DEFAULT_REFINEMENT_MAX_ITERATIONS,
                cost_tolerance: DEFAULT_COST_TOLERANCE,
                step_tolerance: DEFAULT_STEP_TOLERANCE,
                ..LmOptions::default()
            },
            pose: LmOptions {
                max_iterations: DEFAULT_POSE_MAX_ITERATIONS,
                cost_tolerance: DEFAULT_COST_TOLERANCE,
                step_tolerance: DEFAULT_STEP_TOLERANCE,
                ..LmOptions::default()
            },
        }
    }
}

fn check_view(board: &Board, view: &BoardView) -> Result<(), CalibrationError> {
    if view.corners_px.len() != board.corner_count() {
        return Err(CalibrationError::CornerCountMismatch {
            view: view.name.clone(),
            corners: view.corners_px.len(),
            expected: board.corner_count(),
        });
    }
    if let Some(corner) = view
        .corners_px
        .iter()
        .position(|c| !(c[0].is_finite() && c[1].is_finite()))
    {
        return Err(CalibrationError::NonFiniteCorner {
            view: view.name.clone(),
            corner,
        });
    }
    Ok(())
}

fn check_in_front(
    camera_from_object: &Isometry3<f64>,
    object_points_mm: &[[f64; 3]],
) -> Result<(), CalibrationError> {
    for (index, point) in object_points_mm.iter().enumerate() {
        let depth_mm = (camera_from_object * nalgebra::Point3::from(*point)).z;
        if depth_mm.is_nan() || depth_mm <= 0.0 {
            return Err(CalibrationError::PointBehindCamera { index, depth_mm });
        }
    }
    Ok(())
}

fn absurd_camera(intrinsics: &Intrinsics, stage: Stage) -> CalibrationError {
    CalibrationError::AbsurdCamera {
        stage,
        fx_px: intrinsics.fx_px,
        fy_px: intrinsics.fy_px,
        cx_px: intrinsics.cx_px,
        cy_px: intrinsics.cy_px,
        width_px: intrinsics.width_px,
        height_px: intrinsics.height_px,
    }
}

fn check_plausible(intrinsics: &Intrinsics, stage: Stage) -> Result<(), CalibrationError> {
    let within = |value: f64, size_px: u32| {
        let size = f64::from(size_px);
        let margin = PRINCIPAL_POINT_MARGIN_FRACTION * size;
        value.is_finite() && value >= -margin && value <= size + margin
    };
    let focal_ok = |f: f64| f.is_finite() && f > 0.0;
    if focal_ok(intrinsics.fx_px)
        && focal_ok(intrinsics.fy_px)
        && within(intrinsics.cx_px, intrinsics.width_px)
        && within(intrinsics.cy_px, intrinsics.height_px)
    {
        Ok(())
    } else {
        Err(absurd_camera(intrinsics, stage))
    }
}

fn rms_of(squared_sum: f64, points: usize) -> f64 {
    if points == 0 {
        0.0
    } else {
        (squared_sum / points as f64).sqrt()
    }
}

/// `K·[x, y, 1]` of the undistorted normalised coordinates of a pixel.
fn undistorted_pixel(
    camera: &CameraModel,
    pixel: [f64; 2],
    index: usize,
) -> Result<Vector3<f64>, CalibrationError> {
    let [x, y] = camera
        .undistort(camera.normalised_from_pixel(pixel))
        .map_err(|source| CalibrationError::Undistort { index, source })?;
    let [u, v] = camera.pixel_from_normalised([x, y]);
    Ok(Vector3::new(u, v, 1.0))
}

// ---------------------------------------------------------------------------------------------
// Poses as parameter vectors.
