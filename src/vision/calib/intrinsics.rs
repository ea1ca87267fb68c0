//! Camera calibration from chessboard views: intrinsics and lens distortion (Zhang's closed form,
//! refined by Levenberg–Marquardt), stereo extrinsics of two calibrated cameras, and the pose of a
//! calibrated camera from known points (PnP), which places a ceiling camera over the plate.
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
//! # Method
//!
//! [`calibrate_intrinsics`] refines `fx, fy, cx, cy` (no skew), the model's distortion
//! coefficients and every board pose by Levenberg–Marquardt ([`lm::minimise`]) on the reprojection
//! error in pixels. It starts as Zhang (2000) does: a homography per view (normalised DLT), the
//! closed form `B = K⁻ᵀK⁻¹` from the `v_ij` constraints (zero skew imposed, solved by SVD, its
//! singular values checked: [`ZHANG_CONDITION_MIN`]), `K`, and each view's pose from its homography
//! (`R` orthonormalised), distortion zero. A wide-angle lens defeats that start: the 9×6 boards of
//! the lab are small in a 4K image, and their homographies show the lens more than perspective
//! (Zhang's `fx` comes out at 820 px for a 1500 px camera with `k1 = −0.3`). So a second start is
//! built that is blind to radial distortion — Tsai's radial alignment constraint for each view's
//! rotation and in-plane translation, Scaramuzza's linear fit of a ray polynomial for the focal
//! length, the lowest distortion terms and the depths ([`Initialisation::RadialAlignment`]) — and
//! the start that fits the *central* views ([`CENTRAL_REACH_FRACTION`]) better wins. The
//! refinement then runs in two stages: the central views with the model's two lowest radial
//! terms, whose field they determine without extrapolating wildly; then, the outer views' poses
//! re-derived with that lens, every view with the full model. Distortion coefficients are OpenCV's
//! (flags 0 ↔ Brown–Conrady, `CALIB_RATIONAL_MODEL` ↔ rational, `cv::fisheye` ↔ Kannala–Brandt),
//! and on OpenCV's sample the result agrees with `cv2.calibrateCamera` to 10⁻⁶ px.
//!
//! Every refinement eliminates the poses by *variable projection*: the outer problem's parameters
//! are the camera's (or the stereo extrinsics); every evaluation solves each view's pose (six
//! parameters, a small LM warm-started from the best evaluation so far and moved along the pose's
//! first-order sensitivity), and the outer Jacobian is the pose-projected one (Kaufman's),
//! `J_c − J_p·(J_pᵀJ_p)⁻¹·J_pᵀJ_c` per view. Its minimum is the joint minimum over camera and poses,
//! its Gauss–Newton step the joint problem's Schur-complement step. The reason is cost:
//! [`lm::minimise`] forms `JᵀJ` densely, which for 25 views × 54 corners and all 159 joint
//! parameters takes 3 s per iteration in a debug build; with the camera's 9–12 parameters it takes
//! milliseconds. The outer parameters are Jacobi-scaled (each in units of its first effect on the
//! residuals) so that lm.rs's step criterion means the same for a focal length and a sixth-order
//! coefficient. All Jacobians are analytic.
//!
//! A set that fits but does not determine the camera is refused by the Gauss–Newton covariance of
//! the focal lengths ([`FOCAL_UNCERTAINTY_MAX`], [`START_FOCAL_UNCERTAINTY_MAX`]): parallel boards
//! under a strong lens pass Zhang's test, the lens making their homographies differ, and then fit
//! any focal length.
//!
//! [`calibrate_stereo`] keeps both cameras fixed (OpenCV's `CALIB_FIX_INTRINSIC`), starts from the
//! per-pair PnP poses (medoid rotation, median translation), and refines `right_from_left` with the
//! left board poses eliminated the same way. [`solve_pnp`] undistorts the pixels, starts from a
//! homography decomposition (coplanar points) or a DLT (general points) and refines the pose.
//!
//! RMS figures are OpenCV's: `sqrt(Σ‖e_i‖² / N)` over the `N` points, `e_i` the 2-D pixel error.
//!
//! All code here is pure: no IO, no clock, no threads; every solve is bounded; nothing panics.

use std::cell::Cell;

use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, Matrix4, Rotation3, SMatrix, Translation3,
    UnitQuaternion, Vector3,
};

use crate::vision::calib::chessboard::BoardSize;
use crate::vision::camera::{CameraModel, Distortion, Intrinsics, Pose, UndistortError};
use crate::vision::geometry::lm::{self, LeastSquares, LmError, LmOptions, Termination};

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

/// Off-axis angle below which the Kannala–Brandt derivative uses its series (error ~θ², where the
/// exact expression loses ~ε/θ² to cancellation).
const FISHEYE_SERIES_ANGLE_RAD: f64 = 1e-3;

/// Iteration bound of every SVD.
const SVD_MAX_ITERATIONS: usize = 1000;

/// Most distortion coefficients of any model (the rational one).
const MAX_DISTORTION_COEFFICIENTS: usize = 8;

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

/// Which distortion coefficients [`calibrate_intrinsics`] estimates.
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

impl DistortionModel {
    /// Number of coefficients the model estimates.
    #[must_use]
    pub fn coefficient_count(self) -> usize {
        match self {
            Self::None => 0,
            Self::BrownConrady => 5,
            Self::Rational => MAX_DISTORTION_COEFFICIENTS,
            Self::KannalaBrandt => 4,
        }
    }

    /// The distortion with `coefficients` in OpenCV's order (missing ones zero).
    fn distortion(self, coefficients: &[f64]) -> Distortion {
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

    /// The model of a distortion and its coefficients in OpenCV's order.
    fn of(distortion: &Distortion) -> (Self, Vec<f64>) {
        let model = match distortion {
            Distortion::None => Self::None,
            Distortion::BrownConrady { .. } => Self::BrownConrady,
            Distortion::Rational { .. } => Self::Rational,
            Distortion::KannalaBrandt { .. } => Self::KannalaBrandt,
        };
        (model, distortion.coefficients())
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

/// One view of an intrinsic calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibratedView {
    /// [`BoardView::name`].
    pub name: String,
    /// The board's pose in the camera.
    pub camera_from_board: Isometry3<f64>,
    /// RMS reprojection error of the view's corners (OpenCV's per-view error).
    pub rms_px: f64,
}

/// The starts [`calibrate_intrinsics`] tries; it refines the one with the lower reprojection
/// error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Initialisation {
    /// Zhang's closed form, no distortion.
    ClosedForm,
    /// The radial alignment constraint with a linear ray polynomial, blind to radial
    /// distortion (see the module documentation).
    RadialAlignment,
}

/// The result of [`calibrate_intrinsics`].
#[derive(Debug, Clone, PartialEq)]
pub struct IntrinsicCalibration {
    /// The calibrated camera.
    pub camera: CameraModel,
    /// RMS reprojection error over all corners (OpenCV's `calibrateCamera` return value).
    pub rms_px: f64,
    /// Every view, in input order.
    pub views: Vec<CalibratedView>,
    /// Views that entered the solve (all of them: none is rejected).
    pub views_used: usize,
    /// Iterations of the refinement, both stages.
    pub iterations: u32,
    /// Why the refinement's last stage stopped.
    pub termination: Termination,
    /// Zhang's closed-form estimate.
    pub closed_form: Intrinsics,
    /// Which start the refinement took.
    pub initialisation: Initialisation,
    /// Zhang's singular-value ratio (see [`ZHANG_CONDITION_MIN`]).
    pub closed_form_ratio: f64,
}

/// The result of [`calibrate_stereo`].
#[derive(Debug, Clone, PartialEq)]
pub struct StereoCalibration {
    /// Maps left-camera points (mm) to right-camera points (mm).
    pub right_from_left: Isometry3<f64>,
    /// RMS reprojection error over the corners of both images (OpenCV's `stereoCalibrate` value).
    pub rms_px: f64,
    /// RMS distance of each right undistorted corner (pixels of the right camera's `K`) from the
    /// epipolar line of its left mate.
    pub epipolar_rms_px: f64,
    /// `E = [t]ₓ·R` of `right_from_left` (`t` in mm): `x_rᵀ·E·x_l = 0` for undistorted normalised
    /// coordinates.
    pub essential: Matrix3<f64>,
    /// `F = K_r⁻ᵀ·E·K_l⁻¹`, scaled to unit Frobenius norm with its largest entry positive:
    /// `p_rᵀ·F·p_l = 0` for undistorted pixels.
    pub fundamental: Matrix3<f64>,
    /// The board's pose in the left camera, one per pair.
    pub left_from_board: Vec<Isometry3<f64>>,
    /// Pairs that entered the solve (all of them).
    pub pairs_used: usize,
    /// Iterations of the refinement.
    pub iterations: u32,
    /// Why the refinement stopped.
    pub termination: Termination,
}

/// The result of [`solve_pnp`].
#[derive(Debug, Clone, PartialEq)]
pub struct PnpSolution {
    /// Maps object points (mm) to camera points (mm).
    pub camera_from_object: Isometry3<f64>,
    /// RMS reprojection error.
    pub rms_px: f64,
    /// Reprojection error of each point, projected minus measured.
    pub residuals_px: Vec<[f64; 2]>,
}

/// Where a ceiling camera is over the plate, from [`plate_pose_from_board`] or
/// [`plate_pose_from_points`].
#[derive(Debug, Clone, PartialEq)]
pub struct PlatePose {
    /// The camera's pose in the yard.
    pub pose: Pose,
    /// RMS reprojection error.
    pub rms_px: f64,
    /// Reprojection error of each point, projected minus measured.
    pub residuals_px: Vec<[f64; 2]>,
}

/// Calibrates one camera from views of a board (see the module documentation).
///
/// # Errors
///
/// [`CalibrationError::TooFewViews`] below [`MIN_VIEWS`]; [`CalibrationError::InvalidBoard`],
/// [`CalibrationError::EmptyImage`]; [`CalibrationError::CornerCountMismatch`] and
/// [`CalibrationError::NonFiniteCorner`] naming the view; [`CalibrationError::DegenerateView`];
/// [`CalibrationError::IllConditioned`] when the views do not determine `K`;
/// [`CalibrationError::AbsurdCamera`] from the closed form or the refinement;
/// [`CalibrationError::Refinement`].
pub fn calibrate_intrinsics(
    board: &Board,
    views: &[BoardView],
    image_size: ImageSize,
    model: DistortionModel,
    options: &CalibrationOptions,
) -> Result<IntrinsicCalibration, CalibrationError> {
    if views.len() < MIN_VIEWS {
        return Err(CalibrationError::TooFewViews {
            views: views.len(),
            minimum: MIN_VIEWS,
        });
    }
    board.validate()?;
    if image_size.width_px == 0 || image_size.height_px == 0 {
        return Err(CalibrationError::EmptyImage {
            width_px: image_size.width_px,
            height_px: image_size.height_px,
        });
    }
    for view in views {
        check_view(board, view)?;
    }
    let object_points_mm = board.object_points_mm();
    let plane_mm: Vec<[f64; 2]> = object_points_mm.iter().map(|p| [p[0], p[1]]).collect();
    let homographies = views
        .iter()
        .map(|view| {
            homography_dlt(&plane_mm, &view.corners_px).ok_or_else(|| {
                CalibrationError::DegenerateView {
                    view: view.name.clone(),
                }
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    // Zhang's system also tells whether the views determine K at all.
    let closed_form = zhang_intrinsics(&homographies, image_size)?;
    let closed_form_intrinsics = closed_form.intrinsics;
    let zhang_start = check_plausible(&closed_form_intrinsics, Stage::ClosedForm)
        .and_then(|()| zhang_start(&closed_form_intrinsics, model, views, &homographies));
    let central = central_views(views, image_size);
    let radial_start = radial_initialisation(&plane_mm, views, image_size, model, &central);

    let problem = ViewsProblem {
        model,
        coefficient_count: model.coefficient_count(),
        image_size,
        object_points_mm: &object_points_mm,
        views: views
            .iter()
            .map(|view| view.corners_px.as_slice())
            .collect(),
    };
    // Stage 1 refines the central views with the two lowest radial terms only: the central
    // field cannot pin the others down, and they would extrapolate wildly to the outer views.
    let low_order = model.coefficient_count().min(CENTRAL_STAGE_COEFFICIENTS);
    let central_problem = ViewsProblem {
        coefficient_count: low_order,
        views: central
            .iter()
            .filter_map(|&index| views.get(index))
            .map(|view| view.corners_px.as_slice())
            .collect(),
        ..problem.clone()
    };
    let low_order_global = |start: &Start| -> Vec<f64> {
        start
            .global
            .iter()
            .take(INTRINSIC_PARAMETER_COUNT + low_order)
            .copied()
            .collect()
    };
    let mut candidates = Vec::new();
    match zhang_start {
        Ok(start) => candidates.push((Initialisation::ClosedForm, start)),
        Err(error) if radial_start.is_none() => return Err(error),
        Err(_) => {}
    }
    if let Some(start) = radial_start {
        candidates.push((Initialisation::RadialAlignment, start));
    }
    // It begins from the start that fits the central views better (their poses solved).
    let mut best: Option<(Initialisation, Start, Refined)> = None;
    for (initialisation, start) in candidates {
        let central_poses = central
            .iter()
            .filter_map(|&index| start.poses.get(index).copied())
            .collect();
        let probe = CalibrationOptions {
            refinement: LmOptions {
                max_iterations: 0,
                ..options.refinement
            },
            ..*options
        };
        let Ok(solved) = refine(
            &central_problem,
            low_order_global(&start),
            central_poses,
            &probe,
        ) else {
            continue;
        };
        if best
            .as_ref()
            .is_none_or(|(_, _, best_solved)| solved.cost < best_solved.cost)
        {
            best = Some((initialisation, start, solved));
        }
    }
    let Some((initialisation, mut start, solved)) = best else {
        return Err(absurd_camera(&closed_form_intrinsics, Stage::ClosedForm));
    };
    // Degenerate sets are plain at the start already; the refinement would only wander.
    let early_uncertainty = focal_uncertainty(&central_problem, &solved, options);
    if early_uncertainty.is_nan() || early_uncertainty > START_FOCAL_UNCERTAINTY_MAX {
        return Err(CalibrationError::IllConditioned {
            measure: Conditioning::FocalUncertainty,
            value: early_uncertainty,
            threshold: START_FOCAL_UNCERTAINTY_MAX,
        });
    }
    let first = refine(
        &central_problem,
        low_order_global(&start),
        solved.poses,
        options,
    )?;
    for (value, refined) in start.global.iter_mut().zip(first.global.iter()) {
        *value = *refined;
    }
    for value in start
        .global
        .iter_mut()
        .skip(INTRINSIC_PARAMETER_COUNT + low_order)
    {
        *value = 0.0;
    }
    for (&index, pose) in central.iter().zip(&first.poses) {
        if let Some(target) = start.poses.get_mut(index) {
            *target = *pose;
        }
    }
    // The outer views' poses anew with the central fit: rotation from the radial alignment about
    // its principal point, depth from its lens.
    let first_camera = problem.camera(&start.global);
    for (index, view) in views.iter().enumerate() {
        if central.contains(&index) {
            continue;
        }
        if let (Some(pose), Some(target)) = (
            radial_pose(&plane_mm, &view.corners_px, &first_camera),
            start.poses.get_mut(index),
        ) {
            *target = pose;
        }
    }
    // Then every view with the full model.
    let refined = refine(&problem, start.global, start.poses, options)?;
    let camera = problem.camera(refined.global.as_slice());
    check_plausible(&camera.intrinsics, Stage::Refinement)?;
    let absurd_distortion = match camera.distortion {
        Distortion::None => false,
        distortion => DistortionModel::of(&distortion)
            .1
            .iter()
            .any(|c| !c.is_finite()),
    };
    if absurd_distortion {
        return Err(absurd_camera(&camera.intrinsics, Stage::Refinement));
    }
    // A perfect fit can still be one of many: parallel boards under a strong lens pass Zhang's
    // test (the lens makes their homographies differ) and fit any focal length.
    let focal_uncertainty = focal_uncertainty(&problem, &refined, options);
    if focal_uncertainty.is_nan() || focal_uncertainty > FOCAL_UNCERTAINTY_MAX {
        return Err(CalibrationError::IllConditioned {
            measure: Conditioning::FocalUncertainty,
            value: focal_uncertainty,
            threshold: FOCAL_UNCERTAINTY_MAX,
        });
    }

    let mut squared_sum = 0.0;
    let mut point_count = 0;
    let calibrated_views = views
        .iter()
        .zip(&refined.poses)
        .enumerate()
        .map(|(index, (view, pose))| {
            let mut residuals = vec![0.0; problem.block_residual_count(index)];
            problem.block_residuals(refined.global.as_slice(), index, pose, &mut residuals);
            let view_squared: f64 = residuals.iter().map(|r| r * r).sum();
            squared_sum += view_squared;
            point_count += view.corners_px.len();
            CalibratedView {
                name: view.name.clone(),
                camera_from_board: pose_isometry(pose),
                rms_px: rms_of(view_squared, view.corners_px.len()),
            }
        })
        .collect();
    Ok(IntrinsicCalibration {
        camera,
        rms_px: rms_of(squared_sum, point_count),
        views: calibrated_views,
        views_used: views.len(),
        iterations: first.iterations + refined.iterations,
        termination: refined.termination,
        closed_form: closed_form_intrinsics,
        closed_form_ratio: closed_form.ratio,
        initialisation,
    })
}

/// Calibrates the extrinsics of two calibrated cameras from board poses seen by both, the cameras'
/// intrinsics and distortion fixed (see the module documentation).
///
/// # Errors
///
/// [`CalibrationError::TooFewViews`] below [`MIN_STEREO_PAIRS`]; [`CalibrationError::InvalidBoard`];
/// [`CalibrationError::CornerCountMismatch`] and [`CalibrationError::NonFiniteCorner`] naming the
/// view; the errors of [`solve_pnp`] for a pair's initial poses; [`CalibrationError::Undistort`]
/// for the epipolar figure; [`CalibrationError::Refinement`].
pub fn calibrate_stereo(
    board: &Board,
    left: &CameraModel,
    right: &CameraModel,
    pairs: &[StereoView],
    options: &CalibrationOptions,
) -> Result<StereoCalibration, CalibrationError> {
    if pairs.len() < MIN_STEREO_PAIRS {
        return Err(CalibrationError::TooFewViews {
            views: pairs.len(),
            minimum: MIN_STEREO_PAIRS,
        });
    }
    board.validate()?;
    for pair in pairs {
        check_view(board, &pair.left)?;
        check_view(board, &pair.right)?;
    }
    let object_points_mm = board.object_points_mm();
    let mut left_poses = Vec::with_capacity(pairs.len());
    let mut right_from_left_per_pair = Vec::with_capacity(pairs.len());
    for pair in pairs {
        let left_from_board = solve_pnp_with(
            left,
            &object_points_mm,
            &pair.left.corners_px,
            &options.pose,
        )?
        .camera_from_object;
        let right_from_board = solve_pnp_with(
            right,
            &object_points_mm,
            &pair.right.corners_px,
            &options.pose,
        )?
        .camera_from_object;
        left_poses.push(pose_parameters(&left_from_board));
        right_from_left_per_pair.push(right_from_board * left_from_board.inverse());
    }
    let initial = robust_mean_isometry(&right_from_left_per_pair);

    let problem = StereoProblem {
        left: *left,
        right: *right,
        object_points_mm: &object_points_mm,
        pairs: pairs
            .iter()
            .map(|pair| StereoCorners {
                left: &pair.left.corners_px,
                right: &pair.right.corners_px,
            })
            .collect(),
    };
    let refined = refine(
        &problem,
        pose_parameters(&initial).to_vec(),
        left_poses,
        options,
    )?;
    let global = refined.global.as_slice();
    let mut squared_sum = 0.0;
    for (index, pose) in refined.poses.iter().enumerate() {
        let mut residuals = vec![0.0; problem.block_residual_count(index)];
        problem.block_residuals(global, index, pose, &mut residuals);
        squared_sum += residuals.iter().map(|r| r * r).sum::<f64>();
    }
    let observations = 2 * pairs.len() * object_points_mm.len();

    let right_from_left = pose_isometry(&pose_array(global));
    let rotation = right_from_left.rotation.to_rotation_matrix().into_inner();
    let essential = right_from_left.translation.vector.cross_matrix() * rotation;
    let left_k = left.intrinsics.camera_matrix();
    let right_k = right.intrinsics.camera_matrix();
    let left_k_inverse = left_k.try_inverse().unwrap_or_else(Matrix3::zeros);
    let right_k_inverse = right_k.try_inverse().unwrap_or_else(Matrix3::zeros);
    let fundamental_raw = right_k_inverse.transpose() * essential * left_k_inverse;
    // Unit Frobenius norm, the entry of largest magnitude positive.
    let largest = fundamental_raw
        .iter()
        .copied()
        .max_by(|a, b| a.abs().total_cmp(&b.abs()))
        .unwrap_or(0.0);
    let norm = fundamental_raw.norm();
    let fundamental = if norm > 0.0 {
        fundamental_raw * (largest.signum() / norm)
    } else {
        fundamental_raw
    };

    let mut epipolar_squared = 0.0;
    for pair in pairs {
        for (index, (left_px, right_px)) in pair
            .left
            .corners_px
            .iter()
            .zip(&pair.right.corners_px)
            .enumerate()
        {
            let left_point = undistorted_pixel(left, *left_px, index)?;
            let right_point = undistorted_pixel(right, *right_px, index)?;
            let line = fundamental * left_point;
            let line_norm = line.x.hypot(line.y);
            if line_norm > 0.0 {
                epipolar_squared += (right_point.dot(&line) / line_norm).powi(2);
            }
        }
    }
    let point_pairs = pairs.len() * object_points_mm.len();
    Ok(StereoCalibration {
        right_from_left,
        rms_px: rms_of(squared_sum, observations),
        epipolar_rms_px: rms_of(epipolar_squared, point_pairs),
        essential,
        fundamental,
        left_from_board: refined.poses.iter().map(pose_isometry).collect(),
        pairs_used: pairs.len(),
        iterations: refined.iterations,
        termination: refined.termination,
    })
}

/// The pose of a calibrated camera from object points and their pixels: undistortion, then a
/// homography decomposition (coplanar points, at least [`MIN_COPLANAR_POINTS`]) or a DLT (general
/// points, at least [`MIN_NON_PLANAR_POINTS`]), refined by Levenberg–Marquardt on the reprojection
/// error with [`CalibrationOptions::default`]'s pose settings.
///
/// # Errors
///
/// [`CalibrationError::LengthMismatch`], [`CalibrationError::NonFinitePoint`],
/// [`CalibrationError::TooFewPoints`], [`CalibrationError::DegeneratePoints`] (collinear or
/// coincident points), [`CalibrationError::Undistort`], [`CalibrationError::PointBehindCamera`],
/// [`CalibrationError::Refinement`].
pub fn solve_pnp(
    camera: &CameraModel,
    object_points_mm: &[[f64; 3]],
    image_points_px: &[[f64; 2]],
) -> Result<PnpSolution, CalibrationError> {
    solve_pnp_with(
        camera,
        object_points_mm,
        image_points_px,
        &CalibrationOptions::default().pose,
    )
}

/// The camera's pose in the yard from a board lying on the plate at a known place.
///
/// # Errors
///
/// [`CalibrationError::InvalidBoard`], and those of [`solve_pnp`] (a corner list of the wrong
/// length is [`CalibrationError::LengthMismatch`]).
pub fn plate_pose_from_board(
    camera: &CameraModel,
    board: &Board,
    corners_px: &[[f64; 2]],
    yard_from_board: Isometry3<f64>,
) -> Result<PlatePose, CalibrationError> {
    board.validate()?;
    let solution = solve_pnp(camera, &board.object_points_mm(), corners_px)?;
    Ok(PlatePose {
        pose: Pose {
            yard_from_camera: yard_from_board * solution.camera_from_object.inverse(),
        },
        rms_px: solution.rms_px,
        residuals_px: solution.residuals_px,
    })
}

/// The camera's pose in the yard from marked yard points (at least [`MIN_COPLANAR_POINTS`] when
/// they are coplanar, [`MIN_NON_PLANAR_POINTS`] otherwise) and their pixels.
///
/// # Errors
///
/// Those of [`solve_pnp`].
pub fn plate_pose_from_points(
    camera: &CameraModel,
    yard_points_mm: &[[f64; 3]],
    pixels_px: &[[f64; 2]],
) -> Result<PlatePose, CalibrationError> {
    let solution = solve_pnp(camera, yard_points_mm, pixels_px)?;
    Ok(PlatePose {
        pose: Pose {
            yard_from_camera: solution.camera_from_object.inverse(),
        },
        rms_px: solution.rms_px,
        residuals_px: solution.residuals_px,
    })
}

fn solve_pnp_with(
    camera: &CameraModel,
    object_points_mm: &[[f64; 3]],
    image_points_px: &[[f64; 2]],
    options: &LmOptions,
) -> Result<PnpSolution, CalibrationError> {
    if object_points_mm.len() != image_points_px.len() {
        return Err(CalibrationError::LengthMismatch {
            object_points: object_points_mm.len(),
            image_points: image_points_px.len(),
        });
    }
    let finite = |values: &[f64]| values.iter().all(|v| v.is_finite());
    if let Some(index) = object_points_mm
        .iter()
        .zip(image_points_px)
        .position(|(object, pixel)| !(finite(object) && finite(pixel)))
    {
        return Err(CalibrationError::NonFinitePoint { index });
    }
    if object_points_mm.len() < MIN_COPLANAR_POINTS {
        return Err(CalibrationError::TooFewPoints {
            points: object_points_mm.len(),
            minimum: MIN_COPLANAR_POINTS,
        });
    }
    let shape = PointSetShape::of(object_points_mm).ok_or(CalibrationError::DegeneratePoints {
        ratio: 0.0,
        threshold: COLLINEAR_RATIO_MAX,
    })?;
    let collinear_ratio = shape.spread[1] / shape.spread[0];
    if collinear_ratio.is_nan() || collinear_ratio < COLLINEAR_RATIO_MAX {
        return Err(CalibrationError::DegeneratePoints {
            ratio: collinear_ratio,
            threshold: COLLINEAR_RATIO_MAX,
        });
    }
    let coplanar = shape.spread[2] / shape.spread[0] < COPLANAR_RATIO_MAX;
    if !coplanar && object_points_mm.len() < MIN_NON_PLANAR_POINTS {
        return Err(CalibrationError::TooFewPoints {
            points: object_points_mm.len(),
            minimum: MIN_NON_PLANAR_POINTS,
        });
    }
    let normalised = image_points_px
        .iter()
        .enumerate()
        .map(|(index, pixel)| {
            camera
                .undistort(camera.normalised_from_pixel(*pixel))
                .map_err(|source| CalibrationError::Undistort { index, source })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let degenerate = CalibrationError::DegeneratePoints {
        ratio: collinear_ratio,
        threshold: COLLINEAR_RATIO_MAX,
    };
    let initial = if coplanar {
        coplanar_pose(&shape, object_points_mm, &normalised)
    } else {
        dlt_pose(object_points_mm, &normalised)
    }
    .ok_or(degenerate)?;
    check_in_front(&initial, object_points_mm)?;

    let (model, _) = DistortionModel::of(&camera.distortion);
    let problem = ViewsProblem {
        model,
        coefficient_count: model.coefficient_count(),
        image_size: ImageSize {
            width_px: camera.intrinsics.width_px,
            height_px: camera.intrinsics.height_px,
        },
        object_points_mm,
        views: vec![image_points_px],
    };
    let global = camera_parameters(camera);
    let pose_problem = PoseProblem {
        problem: &problem,
        global: &global,
        block: 0,
    };
    let solution = lm::minimise(
        &pose_problem,
        DVector::from_column_slice(&pose_parameters(&initial)),
        options,
    )?;
    let camera_from_object = pose_isometry(&pose_array(solution.parameters.as_slice()));
    check_in_front(&camera_from_object, object_points_mm)?;
    let residuals_px: Vec<[f64; 2]> = solution
        .residuals
        .as_slice()
        .chunks_exact(2)
        .map(|r| [r[0], r[1]])
        .collect();
    Ok(PnpSolution {
        camera_from_object,
        rms_px: rms_of(solution.residuals.norm_squared(), residuals_px.len()),
        residuals_px,
    })
}

/// Zhang's start: the closed-form intrinsics, no distortion, each view's pose from its
/// homography.
fn zhang_start(
    intrinsics: &Intrinsics,
    model: DistortionModel,
    views: &[BoardView],
    homographies: &[Matrix3<f64>],
) -> Result<Start, CalibrationError> {
    let k_inverse = intrinsics
        .camera_matrix()
        .try_inverse()
        .ok_or_else(|| absurd_camera(intrinsics, Stage::ClosedForm))?;
    let poses = views
        .iter()
        .zip(homographies)
        .map(|(view, homography)| {
            pose_from_homography(&k_inverse, homography)
                .map(|pose| pose_parameters(&pose))
                .ok_or_else(|| CalibrationError::DegenerateView {
                    view: view.name.clone(),
                })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let mut global = vec![
        intrinsics.fx_px,
        intrinsics.fy_px,
        intrinsics.cx_px,
        intrinsics.cy_px,
    ];
    global.resize(INTRINSIC_PARAMETER_COUNT + model.coefficient_count(), 0.0);
    Ok(Start { global, poses })
}

/// The largest distance of each view's corners from the image centre, as a fraction of the
/// half-diagonal.
fn view_reaches(views: &[BoardView], image_size: ImageSize) -> Vec<f64> {
    let width = f64::from(image_size.width_px);
    let height = f64::from(image_size.height_px);
    let centre = [(width - 1.0) / 2.0, (height - 1.0) / 2.0];
    let half_diagonal = 0.5 * width.hypot(height);
    views
        .iter()
        .map(|view| {
            view.corners_px
                .iter()
                .map(|c| (c[0] - centre[0]).hypot(c[1] - centre[1]) / half_diagonal)
                .fold(0.0, f64::max)
        })
        .collect()
}

/// The larger of `σ(fx)/fx` and `σ(fy)/fy` per pixel of corner noise at the solution: the
/// Gauss–Newton covariance `(JᵀJ)⁻¹` of the reduced problem (the poses' uncertainty included).
/// Infinite when `JᵀJ` is singular.
fn focal_uncertainty(
    problem: &ViewsProblem<'_>,
    refined: &Refined,
    options: &CalibrationOptions,
) -> f64 {
    let residual_count = (0..problem.block_count())
        .map(|block| problem.block_residual_count(block))
        .sum();
    let reduced = ReducedProblem {
        problem,
        pose_options: options.pose,
        residual_count,
        best: Cell::new(PoseSet {
            global: Vec::new(),
            poses: refined.poses.clone(),
            cost: f64::INFINITY,
            sensitivities: Vec::new(),
        }),
        latest: Cell::new(PoseSet::default()),
    };
    let mut residuals = DVector::zeros(residual_count);
    reduced.residuals(&refined.global, &mut residuals);
    let mut jacobian = DMatrix::zeros(residual_count, refined.global.len());
    reduced.jacobian(&refined.global, &mut jacobian);
    let normal = jacobian.transpose() * &jacobian;
    let Some(covariance) = normal.cholesky().map(|c| c.inverse()) else {
        return f64::INFINITY;
    };
    [0, 1]
        .iter()
        .map(|&i| {
            let focal = refined.global.get(i).copied().unwrap_or(f64::NAN);
            covariance[(i, i)].max(0.0).sqrt() / focal.abs()
        })
        .fold(0.0, |worst: f64, value| {
            if value.is_nan() {
                f64::INFINITY
            } else {
                worst.max(value)
            }
        })
}

/// Indices of the views whose corners all lie within `fraction` of the half-diagonal from the
/// image centre, in input order.
fn views_within(views: &[BoardView], image_size: ImageSize, fraction: f64) -> Vec<usize> {
    view_reaches(views, image_size)
        .iter()
        .enumerate()
        .filter(|(_, reach)| **reach <= fraction)
        .map(|(index, _)| index)
        .collect()
}

/// Indices of the views whose corners all lie within [`CENTRAL_REACH_FRACTION`] of the
/// half-diagonal from the image centre, in input order; at least the [`MIN_VIEWS`] most central.
fn central_views(views: &[BoardView], image_size: ImageSize) -> Vec<usize> {
    let reaches = view_reaches(views, image_size);
    let mut central = views_within(views, image_size, CENTRAL_REACH_FRACTION);
    if central.len() < MIN_VIEWS {
        let mut order: Vec<usize> = (0..views.len()).collect();
        order.sort_by(|&a, &b| reaches[a].total_cmp(&reaches[b]).then(a.cmp(&b)));
        central = order.into_iter().take(MIN_VIEWS).collect();
        central.sort_unstable();
    }
    central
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

fn pose_array(values: &[f64]) -> [f64; POSE_PARAMETER_COUNT] {
    let mut pose = [0.0; POSE_PARAMETER_COUNT];
    for (target, value) in pose.iter_mut().zip(values) {
        *target = *value;
    }
    pose
}

fn pose_parameters(isometry: &Isometry3<f64>) -> [f64; POSE_PARAMETER_COUNT] {
    let rotation = isometry.rotation.scaled_axis();
    let translation = isometry.translation.vector;
    [
        rotation.x,
        rotation.y,
        rotation.z,
        translation.x,
        translation.y,
        translation.z,
    ]
}

fn pose_isometry(pose: &[f64; POSE_PARAMETER_COUNT]) -> Isometry3<f64> {
    Isometry3::new(
        Vector3::new(pose[3], pose[4], pose[5]),
        Vector3::new(pose[0], pose[1], pose[2]),
    )
}

/// A 3×3 matrix as rows, for the per-point arithmetic (plain arrays: the tests build this crate
/// at opt-level 0, where nalgebra's generic small-matrix code is slow).
type Rows3 = [[f64; 3]; 3];

fn rows_of(matrix: &Matrix3<f64>) -> Rows3 {
    std::array::from_fn(|r| std::array::from_fn(|c| matrix[(r, c)]))
}

fn times(matrix: &Rows3, v: &[f64; 3]) -> [f64; 3] {
    std::array::from_fn(|r| matrix[r][0] * v[0] + matrix[r][1] * v[1] + matrix[r][2] * v[2])
}

/// A rotation, its derivatives by the rotation vector's components, and a translation.
struct RigidJacobian {
    rotation: Rows3,
    d_rotation: [Rows3; 3],
    translation: [f64; 3],
}

impl RigidJacobian {
    /// Gallego & Yezzi (2015): `∂R/∂ωᵢ = (ωᵢ·[ω]ₓ + [ω × (I − R)·eᵢ]ₓ)·R / ‖ω‖²`.
    fn new(pose: &[f64; POSE_PARAMETER_COUNT]) -> Self {
        let omega = Vector3::new(pose[0], pose[1], pose[2]);
        let rotation = Rotation3::new(omega).into_inner();
        let norm_squared = omega.norm_squared();
        let d_rotation = std::array::from_fn(|i| {
            let axis = Vector3::ith(i, 1.0);
            let derivative = if norm_squared.sqrt() < SMALL_ROTATION_RAD {
                axis.cross_matrix() * rotation
            } else {
                let column = (Matrix3::identity() - rotation) * axis;
                (omega.cross_matrix() * omega[i] + omega.cross(&column).cross_matrix()) * rotation
                    / norm_squared
            };
            rows_of(&derivative)
        });
        Self {
            rotation: rows_of(&rotation),
            d_rotation,
            translation: [pose[3], pose[4], pose[5]],
        }
    }

    fn apply(&self, point: &[f64; 3]) -> [f64; 3] {
        let rotated = times(&self.rotation, point);
        std::array::from_fn(|r| rotated[r] + self.translation[r])
    }

    /// `∂(R·p + t)/∂[ω, t]` at `p`, as 3 rows of 6.
    fn d_point(&self, point: &[f64; 3]) -> [[f64; POSE_PARAMETER_COUNT]; 3] {
        let columns = self.d_rotation.each_ref().map(|d| times(d, point));
        std::array::from_fn(|r| {
            let mut row = [0.0; POSE_PARAMETER_COUNT];
            for (c, column) in columns.iter().enumerate() {
                row[c] = column[r];
            }
            row[3 + r] = 1.0;
            row
        })
    }
}

/// The rotation with the least total angle to the others (medoid) and the component-wise median
/// translation.
fn robust_mean_isometry(isometries: &[Isometry3<f64>]) -> Isometry3<f64> {
    let total_angle = |a: &Isometry3<f64>| -> f64 {
        isometries
            .iter()
            .map(|b| a.rotation.angle_to(&b.rotation))
            .sum()
    };
    let medoid = isometries
        .iter()
        .map(|isometry| (isometry, total_angle(isometry)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map_or_else(UnitQuaternion::identity, |(isometry, _)| isometry.rotation);
    let median = |axis: usize| {
        let mut values: Vec<f64> = isometries
            .iter()
            .map(|isometry| isometry.translation.vector[axis])
            .collect();
        values.sort_by(f64::total_cmp);
        let middle = values.len() / 2;
        match values.len() {
            0 => 0.0,
            len if len % 2 == 1 => values[middle],
            _ => 0.5 * (values[middle - 1] + values[middle]),
        }
    };
    Isometry3::from_parts(Translation3::new(median(0), median(1), median(2)), medoid)
}

// ---------------------------------------------------------------------------------------------
// Lens derivatives.

/// Distorted normalised coordinates of a camera-frame point and their derivatives.
struct LensJacobian {
    distorted: [f64; 2],
    /// `∂(x', y')/∂(X, Y, Z)`, two rows.
    d_point: [[f64; 3]; 2],
    /// `∂(x', y')/∂coefficient`, columns in [`DistortionModel`]'s order; unused columns zero.
    d_coefficients: [[f64; MAX_DISTORTION_COEFFICIENTS]; 2],
}

/// The formulas of [`Distortion`], differentiated; `None` where [`CameraModel::project`] has no
/// image.
fn lens_jacobian(distortion: &Distortion, point: &[f64; 3]) -> Option<LensJacobian> {
    match *distortion {
        Distortion::None => pinhole_lens_jacobian([0.0; 6], [0.0; 2], point),
        Distortion::BrownConrady { k1, k2, p1, p2, k3 } => {
            pinhole_lens_jacobian([k1, k2, k3, 0.0, 0.0, 0.0], [p1, p2], point)
        }
        Distortion::Rational {
            k1,
            k2,
            p1,
            p2,
            k3,
            k4,
            k5,
            k6,
        } => pinhole_lens_jacobian([k1, k2, k3, k4, k5, k6], [p1, p2], point),
        Distortion::KannalaBrandt { k1, k2, k3, k4 } => {
            fisheye_lens_jacobian([k1, k2, k3, k4], point)
        }
    }
}

/// The pinhole family with radial coefficients `[k1, k2, k3, k4, k5, k6]` and tangential
/// `[p1, p2]`; coefficient columns in the rational model's order `k1, k2, p1, p2, k3, k4, k5, k6`
/// (whose first five are Brown–Conrady's).
fn pinhole_lens_jacobian(
    radial: [f64; 6],
    tangential: [f64; 2],
    point: &[f64; 3],
) -> Option<LensJacobian> {
    let [k1, k2, k3, k4, k5, k6] = radial;
    let [p1, p2] = tangential;
    let [big_x, big_y, big_z] = *point;
    if !(big_z > 0.0 && big_z.is_finite()) {
        return None;
    }
    let (x, y) = (big_x / big_z, big_y / big_z);
    let r2 = x * x + y * y;
    let numerator = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
    let denominator = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6));
    let factor = numerator / denominator;
    let d_numerator = k1 + r2 * (2.0 * k2 + 3.0 * r2 * k3);
    let d_denominator = k4 + r2 * (2.0 * k5 + 3.0 * r2 * k6);
    let d_factor = (d_numerator * denominator - numerator * d_denominator) / denominator.powi(2);
    let distorted = [
        x * factor + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
        y * factor + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
    ];
    let cross = 2.0 * x * y * d_factor + 2.0 * p1 * x + 2.0 * p2 * y;
    // ∂(x', y')/∂(x, y), then ∂(x, y)/∂(X, Y, Z) = [[1/Z, 0, −x/Z], [0, 1/Z, −y/Z]].
    let d_normalised = [
        [
            factor + 2.0 * x * x * d_factor + 2.0 * p1 * y + 6.0 * p2 * x,
            cross,
        ],
        [
            cross,
            factor + 2.0 * y * y * d_factor + 6.0 * p1 * y + 2.0 * p2 * x,
        ],
    ];
    let inverse_z = 1.0 / big_z;
    let d_point =
        d_normalised.map(|[a, b]| [a * inverse_z, b * inverse_z, -(a * x + b * y) * inverse_z]);
    let (r4, r6) = (r2 * r2, r2 * r2 * r2);
    let numerator_scale = 1.0 / denominator;
    let denominator_scale = -numerator / denominator.powi(2);
    let radial_columns = [
        (0, r2 * numerator_scale),
        (1, r4 * numerator_scale),
        (4, r6 * numerator_scale),
        (5, r2 * denominator_scale),
        (6, r4 * denominator_scale),
        (7, r6 * denominator_scale),
    ];
    let mut d_coefficients = [[0.0; MAX_DISTORTION_COEFFICIENTS]; 2];
    for (column, scale) in radial_columns {
        d_coefficients[0][column] = x * scale;
        d_coefficients[1][column] = y * scale;
    }
    d_coefficients[0][2] = 2.0 * x * y;
    d_coefficients[1][2] = r2 + 2.0 * y * y;
    d_coefficients[0][3] = r2 + 2.0 * x * x;
    d_coefficients[1][3] = 2.0 * x * y;
    Some(LensJacobian {
        distorted,
        d_point,
        d_coefficients,
    })
}

/// Kannala–Brandt: `x' = X·g`, `y' = Y·g` with `g = θd(θ)/ρ`, `ρ = √(X² + Y²)`,
/// `θ = atan2(ρ, Z)`. With `w = (∂g/∂ρ)/ρ`: `∂x'/∂X = g + X²·w`, `∂x'/∂Y = X·Y·w`,
/// `∂x'/∂Z = −X·θd'(θ)/(ρ² + Z²)`, and likewise for `y'`.
fn fisheye_lens_jacobian(coefficients: [f64; 4], point: &[f64; 3]) -> Option<LensJacobian> {
    let [k1, k2, k3, k4] = coefficients;
    let [big_x, big_y, big_z] = *point;
    let rho = big_x.hypot(big_y);
    if !(rho.is_finite() && big_z.is_finite()) || (rho == 0.0 && big_z <= 0.0) {
        return None;
    }
    let range_squared = rho * rho + big_z * big_z;
    let theta = rho.atan2(big_z);
    let theta2 = theta * theta;
    let polynomial = 1.0 + theta2 * (k1 + theta2 * (k2 + theta2 * (k3 + theta2 * k4)));
    let d_theta_d =
        1.0 + theta2 * (3.0 * k1 + theta2 * (5.0 * k2 + theta2 * (7.0 * k3 + theta2 * 9.0 * k4)));
    // θ/ρ, its limit 1/Z on the axis.
    let theta_per_rho = if rho > 0.0 { theta / rho } else { 1.0 / big_z };
    let g = polynomial * theta_per_rho;
    let w = if theta < FISHEYE_SERIES_ANGLE_RAD {
        (2.0 * k1 - 2.0 / 3.0) / range_squared.powf(1.5)
    } else {
        (d_theta_d * big_z / range_squared - g) / (rho * rho)
    };
    let d_z = -d_theta_d / range_squared;
    let d_point = [
        [g + big_x * big_x * w, big_x * big_y * w, big_x * d_z],
        [big_x * big_y * w, g + big_y * big_y * w, big_y * d_z],
    ];
    let mut d_coefficients = [[0.0; MAX_DISTORTION_COEFFICIENTS]; 2];
    let mut power = theta2;
    let [x_row, y_row] = &mut d_coefficients;
    for (x_entry, y_entry) in x_row.iter_mut().zip(y_row.iter_mut()).take(4) {
        *x_entry = big_x * theta_per_rho * power;
        *y_entry = big_y * theta_per_rho * power;
        power *= theta2;
    }
    Some(LensJacobian {
        distorted: [big_x * g, big_y * g],
        d_point,
        d_coefficients,
    })
}

/// A camera's parameter vector `[fx, fy, cx, cy, coefficients…]`.
fn camera_parameters(camera: &CameraModel) -> Vec<f64> {
    let (_, coefficients) = DistortionModel::of(&camera.distortion);
    let intrinsics = camera.intrinsics;
    let mut global = vec![
        intrinsics.fx_px,
        intrinsics.fy_px,
        intrinsics.cx_px,
        intrinsics.cy_px,
    ];
    global.extend(coefficients);
    global
}

// ---------------------------------------------------------------------------------------------
// Variable projection.

/// A least-squares problem whose parameters are global ones and one pose per block, each block's
/// residuals depending on the global parameters and its own pose only.
trait BlockProblem {
    fn global_count(&self) -> usize;
    fn block_count(&self) -> usize;
    fn block_residual_count(&self, block: usize) -> usize;
    /// Writes the residuals of `block`; a point without an image gets NaN.
    fn block_residuals(
        &self,
        global: &[f64],
        block: usize,
        pose: &[f64; POSE_PARAMETER_COUNT],
        residuals: &mut [f64],
    );
    /// Writes `∂r/∂pose` (block residuals × 6) and, when asked, `∂r/∂global`.
    fn block_jacobians(
        &self,
        global: &[f64],
        block: usize,
        pose: &[f64; POSE_PARAMETER_COUNT],
        d_pose: &mut DMatrix<f64>,
        d_global: Option<&mut DMatrix<f64>>,
    );
}

/// One block's pose at fixed global parameters.
struct PoseProblem<'a, P> {
    problem: &'a P,
    global: &'a [f64],
    block: usize,
}

impl<P: BlockProblem> LeastSquares for PoseProblem<'_, P> {
    fn parameter_count(&self) -> usize {
        POSE_PARAMETER_COUNT
    }

    fn residual_count(&self) -> usize {
        self.problem.block_residual_count(self.block)
    }

    fn residuals(&self, parameters: &DVector<f64>, residuals: &mut DVector<f64>) {
        self.problem.block_residuals(
            self.global,
            self.block,
            &pose_array(parameters.as_slice()),
            residuals.as_mut_slice(),
        );
    }

    fn jacobian(&self, parameters: &DVector<f64>, jacobian: &mut DMatrix<f64>) {
        self.problem.block_jacobians(
            self.global,
            self.block,
            &pose_array(parameters.as_slice()),
            jacobian,
            None,
        );
    }
}

/// Poses solved at some global parameters.
#[derive(Default)]
struct PoseSet {
    global: Vec<f64>,
    poses: Vec<[f64; POSE_PARAMETER_COUNT]>,
    cost: f64,
    /// Per block, `∂pose/∂global` (6 × globals) at `global` to first order, once the Jacobian
    /// there is known: the warm start of a solve at other global parameters moves along it.
    sensitivities: Vec<DMatrix<f64>>,
}

/// The outer problem of variable projection: global parameters only.
struct ReducedProblem<'a, P> {
    problem: &'a P,
    pose_options: LmOptions,
    residual_count: usize,
    /// The poses of the lowest-cost evaluation so far (warm starts of the next).
    best: Cell<PoseSet>,
    /// The poses of the latest evaluation (reused by the Jacobian at the same parameters).
    latest: Cell<PoseSet>,
}

impl<P: BlockProblem> ReducedProblem<'_, P> {
    fn solve_poses(&self, global: &[f64]) -> Option<Vec<[f64; POSE_PARAMETER_COUNT]>> {
        let best = self.best.take();
        let change = (best.global.len() == global.len()).then(|| {
            DVector::from_iterator(
                global.len(),
                global.iter().zip(&best.global).map(|(new, old)| new - old),
            )
        });
        let result = best
            .poses
            .iter()
            .enumerate()
            .map(|(block, pose)| {
                let mut start = DVector::from_column_slice(pose);
                if let (Some(change), Some(sensitivity)) =
                    (change.as_ref(), best.sensitivities.get(block))
                    && sensitivity.ncols() == change.len()
                {
                    start += sensitivity * change;
                }
                let problem = PoseProblem {
                    problem: self.problem,
                    global,
                    block,
                };
                lm::minimise(&problem, start, &self.pose_options)
                    .ok()
                    .map(|solution| pose_array(solution.parameters.as_slice()))
            })
            .collect();
        self.best.set(best);
        result
    }

    fn block_offsets(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        (0..self.problem.block_count()).scan(0, |offset, block| {
            let start = *offset;
            *offset += self.problem.block_residual_count(block);
            Some((block, start))
        })
    }
}

impl<P: BlockProblem> LeastSquares for ReducedProblem<'_, P> {
    fn parameter_count(&self) -> usize {
        self.problem.global_count()
    }

    fn residual_count(&self) -> usize {
        self.residual_count
    }

    fn residuals(&self, parameters: &DVector<f64>, residuals: &mut DVector<f64>) {
        let global = parameters.as_slice();
        let Some(poses) = self.solve_poses(global) else {
            residuals.fill(f64::NAN);
            self.latest.set(PoseSet::default());
            return;
        };
        for (block, offset) in self.block_offsets() {
            let count = self.problem.block_residual_count(block);
            if let (Some(pose), Some(target)) = (
                poses.get(block),
                residuals.as_mut_slice().get_mut(offset..offset + count),
            ) {
                self.problem.block_residuals(global, block, pose, target);
            }
        }
        let cost = 0.5 * residuals.norm_squared();
        let evaluation = PoseSet {
            global: global.to_vec(),
            poses,
            cost,
            sensitivities: Vec::new(),
        };
        let best = self.best.take();
        if cost.is_finite() && cost < best.cost {
            self.best.set(PoseSet {
                global: evaluation.global.clone(),
                poses: evaluation.poses.clone(),
                cost,
                sensitivities: Vec::new(),
            });
        } else {
            self.best.set(best);
        }
        self.latest.set(evaluation);
    }

    fn jacobian(&self, parameters: &DVector<f64>, jacobian: &mut DMatrix<f64>) {
        let global = parameters.as_slice();
        let latest = self.latest.take();
        let poses = if latest.global.as_slice() == global {
            Some(latest.poses.clone())
        } else {
            self.solve_poses(global)
        };
        self.latest.set(latest);
        jacobian.fill(0.0);
        let Some(poses) = poses else {
            return;
        };
        let global_count = self.problem.global_count();
        let mut sensitivities = Vec::with_capacity(self.problem.block_count());
        for (block, offset) in self.block_offsets() {
            let Some(pose) = poses.get(block) else {
                continue;
            };
            let count = self.problem.block_residual_count(block);
            let mut d_pose = DMatrix::zeros(count, POSE_PARAMETER_COUNT);
            let mut d_global = DMatrix::zeros(count, global_count);
            self.problem
                .block_jacobians(global, block, pose, &mut d_pose, Some(&mut d_global));
            let pose_normal = d_pose.transpose() * &d_pose;
            let reduced = match pose_normal.cholesky() {
                Some(cholesky) => {
                    let coupling = d_pose.transpose() * &d_global;
                    let pose_step = cholesky.solve(&coupling);
                    let reduced = &d_global - &d_pose * &pose_step;
                    sensitivities.push(-pose_step);
                    reduced
                }
                None => {
                    sensitivities.push(DMatrix::zeros(POSE_PARAMETER_COUNT, global_count));
                    d_global
                }
            };
            jacobian
                .view_mut((offset, 0), (count, global_count))
                .copy_from(&reduced);
        }
        let mut best = self.best.take();
        if best.global.as_slice() == global {
            best.sensitivities = sensitivities;
        }
        self.best.set(best);
    }
}

/// A problem seen through parameter scaling: `p = p_scaled ⊙ scale`.
struct ScaledProblem<'a, P> {
    problem: &'a P,
    scale: DVector<f64>,
}

impl<P: LeastSquares> LeastSquares for ScaledProblem<'_, P> {
    fn parameter_count(&self) -> usize {
        self.problem.parameter_count()
    }

    fn residual_count(&self) -> usize {
        self.problem.residual_count()
    }

    fn residuals(&self, parameters: &DVector<f64>, residuals: &mut DVector<f64>) {
        self.problem
            .residuals(&parameters.component_mul(&self.scale), residuals);
    }

    fn jacobian(&self, parameters: &DVector<f64>, jacobian: &mut DMatrix<f64>) {
        self.problem
            .jacobian(&parameters.component_mul(&self.scale), jacobian);
        for (mut column, scale) in jacobian.column_iter_mut().zip(self.scale.iter()) {
            column *= *scale;
        }
    }
}

/// The refined global parameters and the poses at them.
struct Refined {
    cost: f64,
    global: DVector<f64>,
    poses: Vec<[f64; POSE_PARAMETER_COUNT]>,
    iterations: u32,
    termination: Termination,
}

fn refine<P: BlockProblem>(
    problem: &P,
    initial_global: Vec<f64>,
    initial_poses: Vec<[f64; POSE_PARAMETER_COUNT]>,
    options: &CalibrationOptions,
) -> Result<Refined, CalibrationError> {
    let residual_count = (0..problem.block_count())
        .map(|block| problem.block_residual_count(block))
        .sum();
    let reduced = ReducedProblem {
        problem,
        pose_options: options.pose,
        residual_count,
        best: Cell::new(PoseSet {
            global: Vec::new(),
            poses: initial_poses,
            cost: f64::INFINITY,
            sensitivities: Vec::new(),
        }),
        latest: Cell::new(PoseSet::default()),
    };
    // Jacobi scaling: the solve sees every parameter in units of its initial effect on the
    // residuals, so that lm.rs's step criterion `‖δ‖ < tol·‖p‖` means the same for a focal
    // length in pixels and a sixth-order coefficient.
    let initial = DVector::from_vec(initial_global);
    let mut residuals = DVector::zeros(residual_count);
    reduced.residuals(&initial, &mut residuals);
    let mut jacobian = DMatrix::zeros(residual_count, initial.len());
    reduced.jacobian(&initial, &mut jacobian);
    let scale: Vec<f64> = jacobian
        .column_iter()
        .map(|column| {
            let norm = column.norm();
            if norm > 0.0 && norm.is_finite() {
                1.0 / norm
            } else {
                1.0
            }
        })
        .collect();
    let scaled = ScaledProblem {
        problem: &reduced,
        scale: DVector::from_vec(scale),
    };
    let scaled_initial = initial.component_div(&scaled.scale);
    let mut solution = lm::minimise(&scaled, scaled_initial, &options.refinement)?;
    solution.parameters.component_mul_assign(&scaled.scale);
    let poses = reduced
        .solve_poses(solution.parameters.as_slice())
        .unwrap_or_else(|| reduced.best.take().poses);
    Ok(Refined {
        cost: solution.cost,
        global: solution.parameters,
        poses,
        iterations: solution.iterations,
        termination: solution.termination,
    })
}

// ---------------------------------------------------------------------------------------------
// The camera's views and the stereo pairs as block problems.

/// Sets entry `(row, column)` of a column-major matrix's data with `rows` rows.
fn set_entry(data: &mut [f64], rows: usize, row: usize, column: usize, value: f64) {
    if let Some(entry) = data.get_mut(column * rows + row) {
        *entry = value;
    }
}

/// Writes a 2×6 block at `row` of a column-major matrix with `rows` rows.
fn set_rows(data: &mut [f64], rows: usize, row: usize, block: &[[f64; POSE_PARAMETER_COUNT]; 2]) {
    for (offset, values) in block.iter().enumerate() {
        for (column, value) in values.iter().enumerate() {
            set_entry(data, rows, row + offset, column, *value);
        }
    }
}

/// `a·b` for a 2×3 `a` and a 3×6 `b`.
fn times_2x3_3x6(
    a: &[[f64; 3]; 2],
    b: &[[f64; POSE_PARAMETER_COUNT]; 3],
) -> [[f64; POSE_PARAMETER_COUNT]; 2] {
    a.map(|row| std::array::from_fn(|c| row[0] * b[0][c] + row[1] * b[1][c] + row[2] * b[2][c]))
}

/// `a·b` for a 2×3 `a` and a 3×3 `b`.
fn times_2x3_3x3(a: &[[f64; 3]; 2], b: &Rows3) -> [[f64; 3]; 2] {
    a.map(|row| std::array::from_fn(|c| row[0] * b[0][c] + row[1] * b[1][c] + row[2] * b[2][c]))
}

/// Views of known object points by one camera; global parameters `[fx, fy, cx, cy, c…]` with the
/// first `coefficient_count` coefficients of the model free and the others zero.
#[derive(Clone)]
struct ViewsProblem<'a> {
    model: DistortionModel,
    coefficient_count: usize,
    image_size: ImageSize,
    object_points_mm: &'a [[f64; 3]],
    views: Vec<&'a [[f64; 2]]>,
}

impl ViewsProblem<'_> {
    fn camera(&self, global: &[f64]) -> CameraModel {
        let at = |index: usize| global.get(index).copied().unwrap_or(f64::NAN);
        CameraModel {
            intrinsics: Intrinsics {
                fx_px: at(0),
                fy_px: at(1),
                cx_px: at(2),
                cy_px: at(3),
                width_px: self.image_size.width_px,
                height_px: self.image_size.height_px,
            },
            distortion: self
                .model
                .distortion(global.get(INTRINSIC_PARAMETER_COUNT..).unwrap_or(&[])),
        }
    }
}

/// Writes `projected − measured` for every camera-frame point seen through `camera`.
fn write_reprojection_residuals(
    camera: &CameraModel,
    camera_points_mm: impl Iterator<Item = [f64; 3]>,
    measured_px: &[[f64; 2]],
    residuals: &mut [f64],
) {
    for ((point, measured), residual) in camera_points_mm
        .zip(measured_px)
        .zip(residuals.chunks_exact_mut(2))
    {
        match camera.project(point) {
            Some(pixel) => {
                residual[0] = pixel[0] - measured[0];
                residual[1] = pixel[1] - measured[1];
            }
            None => residual.fill(f64::NAN),
        }
    }
}

/// `∂pixel/∂(camera point)` (two rows) and the lens Jacobian, or `None` where the point has no
/// image.
fn pixel_jacobian(camera: &CameraModel, point: &[f64; 3]) -> Option<([[f64; 3]; 2], LensJacobian)> {
    let lens = lens_jacobian(&camera.distortion, point)?;
    let [row_x, row_y] = lens.d_point;
    let d_pixel = [
        row_x.map(|v| v * camera.intrinsics.fx_px),
        row_y.map(|v| v * camera.intrinsics.fy_px),
    ];
    Some((d_pixel, lens))
}

impl BlockProblem for ViewsProblem<'_> {
    fn global_count(&self) -> usize {
        INTRINSIC_PARAMETER_COUNT + self.coefficient_count
    }

    fn block_count(&self) -> usize {
        self.views.len()
    }

    fn block_residual_count(&self, _block: usize) -> usize {
        2 * self.object_points_mm.len()
    }

    fn block_residuals(
        &self,
        global: &[f64],
        block: usize,
        pose: &[f64; POSE_PARAMETER_COUNT],
        residuals: &mut [f64],
    ) {
        let camera = self.camera(global);
        let rigid = RigidJacobian::new(pose);
        let measured = self.views.get(block).copied().unwrap_or(&[]);
        write_reprojection_residuals(
            &camera,
            self.object_points_mm.iter().map(|p| rigid.apply(p)),
            measured,
            residuals,
        );
    }

    fn block_jacobians(
        &self,
        global: &[f64],
        _block: usize,
        pose: &[f64; POSE_PARAMETER_COUNT],
        d_pose: &mut DMatrix<f64>,
        mut d_global: Option<&mut DMatrix<f64>>,
    ) {
        let camera = self.camera(global);
        let rigid = RigidJacobian::new(pose);
        let rows = d_pose.nrows();
        d_pose.fill(0.0);
        if let Some(d_global) = d_global.as_deref_mut() {
            d_global.fill(0.0);
        }
        let (fx, fy) = (camera.intrinsics.fx_px, camera.intrinsics.fy_px);
        for (index, object) in self.object_points_mm.iter().enumerate() {
            let point = rigid.apply(object);
            let Some((d_pixel, lens)) = pixel_jacobian(&camera, &point) else {
                continue;
            };
            let row = 2 * index;
            let block = times_2x3_3x6(&d_pixel, &rigid.d_point(object));
            set_rows(d_pose.as_mut_slice(), rows, row, &block);
            if let Some(d_global) = d_global.as_deref_mut() {
                let data = d_global.as_mut_slice();
                set_entry(data, rows, row, 0, lens.distorted[0]);
                set_entry(data, rows, row, 2, 1.0);
                set_entry(data, rows, row + 1, 1, lens.distorted[1]);
                set_entry(data, rows, row + 1, 3, 1.0);
                for column in 0..self.coefficient_count {
                    let target = INTRINSIC_PARAMETER_COUNT + column;
                    let [d_x, d_y] = [lens.d_coefficients[0], lens.d_coefficients[1]]
                        .map(|d| d.get(column).copied().unwrap_or(0.0));
                    set_entry(data, rows, row, target, fx * d_x);
                    set_entry(data, rows, row + 1, target, fy * d_y);
                }
            }
        }
    }
}

/// One pair's corners.
struct StereoCorners<'a> {
    left: &'a [[f64; 2]],
    right: &'a [[f64; 2]],
}

/// Board pairs seen by two fixed cameras; global parameters `right_from_left` as a pose vector,
/// block poses `left_from_board`; residuals of a block: the left image's, then the right's.
struct StereoProblem<'a> {
    left: CameraModel,
    right: CameraModel,
    object_points_mm: &'a [[f64; 3]],
    pairs: Vec<StereoCorners<'a>>,
}

impl BlockProblem for StereoProblem<'_> {
    fn global_count(&self) -> usize {
        POSE_PARAMETER_COUNT
    }

    fn block_count(&self) -> usize {
        self.pairs.len()
    }

    fn block_residual_count(&self, _block: usize) -> usize {
        4 * self.object_points_mm.len()
    }

    fn block_residuals(
        &self,
        global: &[f64],
        block: usize,
        pose: &[f64; POSE_PARAMETER_COUNT],
        residuals: &mut [f64],
    ) {
        let Some(pair) = self.pairs.get(block) else {
            residuals.fill(f64::NAN);
            return;
        };
        let left_from_board = RigidJacobian::new(pose);
        let right_from_left = RigidJacobian::new(&pose_array(global));
        let half = residuals.len() / 2;
        let (left_residuals, right_residuals) = residuals.split_at_mut(half);
        let left_points = self
            .object_points_mm
            .iter()
            .map(|p| left_from_board.apply(p));
        write_reprojection_residuals(&self.left, left_points, pair.left, left_residuals);
        let right_points = self
            .object_points_mm
            .iter()
            .map(|p| right_from_left.apply(&left_from_board.apply(p)));
        write_reprojection_residuals(&self.right, right_points, pair.right, right_residuals);
    }

    fn block_jacobians(
        &self,
        global: &[f64],
        _block: usize,
        pose: &[f64; POSE_PARAMETER_COUNT],
        d_pose: &mut DMatrix<f64>,
        mut d_global: Option<&mut DMatrix<f64>>,
    ) {
        let left_from_board = RigidJacobian::new(pose);
        let right_from_left = RigidJacobian::new(&pose_array(global));
        let right_offset = 2 * self.object_points_mm.len();
        let rows = d_pose.nrows();
        d_pose.fill(0.0);
        if let Some(d_global) = d_global.as_deref_mut() {
            d_global.fill(0.0);
        }
        for (index, object) in self.object_points_mm.iter().enumerate() {
            let left_point = left_from_board.apply(object);
            let d_left_point = left_from_board.d_point(object);
            if let Some((d_pixel, _)) = pixel_jacobian(&self.left, &left_point) {
                let block = times_2x3_3x6(&d_pixel, &d_left_point);
                set_rows(d_pose.as_mut_slice(), rows, 2 * index, &block);
            }
            let right_point = right_from_left.apply(&left_point);
            if let Some((d_pixel, _)) = pixel_jacobian(&self.right, &right_point) {
                let row = right_offset + 2 * index;
                let through_rotation = times_2x3_3x3(&d_pixel, &right_from_left.rotation);
                let block = times_2x3_3x6(&through_rotation, &d_left_point);
                set_rows(d_pose.as_mut_slice(), rows, row, &block);
                if let Some(d_global) = d_global.as_deref_mut() {
                    let block = times_2x3_3x6(&d_pixel, &right_from_left.d_point(&left_point));
                    set_rows(d_global.as_mut_slice(), rows, row, &block);
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Closed forms: homographies, Zhang, pose initialisations.

/// SVD with an iteration bound; `None` for non-finite input or no convergence.
fn bounded_svd(matrix: DMatrix<f64>) -> Option<nalgebra::SVD<f64, nalgebra::Dyn, nalgebra::Dyn>> {
    if !matrix.iter().all(|v| v.is_finite()) {
        return None;
    }
    nalgebra::SVD::try_new(matrix, true, true, f64::EPSILON, SVD_MAX_ITERATIONS)
}

/// The right singular vector of the smallest singular value of `matrix` (rows ≥ columns), with the
/// singular values in descending order.
fn null_vector(matrix: DMatrix<f64>) -> Option<(DVector<f64>, Vec<f64>)> {
    let columns = matrix.ncols();
    // A wide matrix's SVD has too few right singular vectors: pad with zero rows.
    let matrix = if matrix.nrows() < columns {
        let mut padded = DMatrix::zeros(columns, columns);
        padded
            .view_mut((0, 0), (matrix.nrows(), columns))
            .copy_from(&matrix);
        padded
    } else {
        matrix
    };
    let svd = bounded_svd(matrix)?;
    let v_t = svd.v_t.as_ref()?;
    let (smallest, _) = svd
        .singular_values
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let mut values: Vec<f64> = svd.singular_values.iter().copied().collect();
    values.sort_by(|a, b| b.total_cmp(a));
    Some((v_t.row(smallest).transpose(), values))
}

/// Hartley's normalisation: translate the centroid to the origin and scale the mean distance to
/// √2. `None` when the points coincide.
fn hartley_normalisation(points: &[[f64; 2]]) -> Option<Matrix3<f64>> {
    let count = points.len() as f64;
    let centroid = points
        .iter()
        .fold([0.0, 0.0], |sum, p| [sum[0] + p[0], sum[1] + p[1]]);
    let centroid = [centroid[0] / count, centroid[1] / count];
    let mean_distance = points
        .iter()
        .map(|p| (p[0] - centroid[0]).hypot(p[1] - centroid[1]))
        .sum::<f64>()
        / count;
    if !(mean_distance > 0.0 && mean_distance.is_finite()) {
        return None;
    }
    let scale = std::f64::consts::SQRT_2 / mean_distance;
    Some(Matrix3::new(
        scale,
        0.0,
        -scale * centroid[0],
        0.0,
        scale,
        -scale * centroid[1],
        0.0,
        0.0,
        1.0,
    ))
}

fn apply_homography(h: &Matrix3<f64>, p: [f64; 2]) -> [f64; 2] {
    let q = h * Vector3::new(p[0], p[1], 1.0);
    [q.x / q.z, q.y / q.z]
}

/// The homography `H` with `[u, v, 1] ~ H·[x, y, 1]` from at least four point pairs (normalised
/// DLT), scaled to unit Frobenius norm.
fn homography_dlt(source: &[[f64; 2]], target: &[[f64; 2]]) -> Option<Matrix3<f64>> {
    if source.len() != target.len() || source.len() < MIN_COPLANAR_POINTS {
        return None;
    }
    let source_normalisation = hartley_normalisation(source)?;
    let target_normalisation = hartley_normalisation(target)?;
    let mut system = DMatrix::zeros(2 * source.len(), 9);
    for (i, (s, t)) in source.iter().zip(target).enumerate() {
        let [x, y] = apply_homography(&source_normalisation, *s);
        let [u, v] = apply_homography(&target_normalisation, *t);
        let rows = [
            [-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u],
            [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v],
        ];
        for (offset, row) in rows.iter().enumerate() {
            for (column, value) in row.iter().enumerate() {
                system[(2 * i + offset, column)] = *value;
            }
        }
    }
    let (h, _) = null_vector(system)?;
    let normalised = Matrix3::from_row_slice(h.as_slice());
    let homography = target_normalisation.try_inverse()? * normalised * source_normalisation;
    let norm = homography.norm();
    (norm > 0.0 && norm.is_finite()).then(|| homography / norm)
}

/// Powers of the ray polynomial `w(ρ) = Σ aₖ·ρᵏ` of [`radial_initialisation`].
const RAY_POLYNOMIAL_POWERS: [i32; 4] = [0, 2, 4, 6];

/// A start for the refinement: the global parameters and every view's pose.
struct Start {
    global: Vec<f64>,
    poses: Vec<[f64; POSE_PARAMETER_COUNT]>,
}

/// One view's radial alignment: the first two rows of `[r1 r2 t]` in the normalised board frame,
/// and the two candidates for `(r31, r32)`.
struct RadialAlignment {
    /// `[r11, r12, r21, r22, t1, t2]`.
    rows: [f64; 6],
    /// `(r31, r32)`, up to a common sign.
    third_row: [f64; 2],
    /// Scaled pixels relative to the centre.
    scaled_px: Vec<[f64; 2]>,
}

/// A linear start that is blind to radial distortion, for lenses that bend small boards' images
/// too much for Zhang's closed form: with the principal point at the image centre and square
/// pixels, Tsai's (1987) radial alignment constraint gives each view's rotation and in-plane
/// translation (the direction of a pixel from the centre does not depend on the lens), and
/// Scaramuzza's (2006) linear system gives the ray polynomial `w(ρ)` (the ray of the scaled pixel
/// `[u, v]` at `ρ = ‖[u, v]‖` is `[u, v, w(ρ)]`) together with each view's depth. `a0` is the focal
/// length; the model's coefficients are a least-squares fit to `w` over the observed radii.
/// `None` when a linear system is singular.
fn radial_initialisation(
    plane_mm: &[[f64; 2]],
    views: &[BoardView],
    image_size: ImageSize,
    model: DistortionModel,
    central: &[usize],
) -> Option<Start> {
    let width = f64::from(image_size.width_px);
    let height = f64::from(image_size.height_px);
    let centre = [(width - 1.0) / 2.0, (height - 1.0) / 2.0];
    let half_diagonal = 0.5 * width.hypot(height);
    let CentredBoard {
        points: board,
        centre: board_centre,
        scale: board_scale,
    } = centred_board(plane_mm)?;

    let alignments = views
        .iter()
        .map(|view| {
            let scaled_px: Vec<[f64; 2]> = view
                .corners_px
                .iter()
                .map(|c| {
                    [
                        (c[0] - centre[0]) / half_diagonal,
                        (c[1] - centre[1]) / half_diagonal,
                    ]
                })
                .collect();
            radial_alignment(&board, scaled_px)
        })
        .collect::<Option<Vec<_>>>()?;

    // Each view's sign of (r31, r32): the one whose own linear system fits with a0 > 0 and a
    // positive depth, and the smaller residual.
    let powers = RAY_POLYNOMIAL_POWERS.len();
    let signs: Vec<f64> = alignments
        .iter()
        .map(|alignment| {
            let fit = |sign: f64| {
                let mut normal = DMatrix::zeros(powers + 1, powers + 1);
                let mut right = DVector::zeros(powers + 1);
                let mut constant = 0.0;
                depth_rows(&board, alignment, sign, |row, target| {
                    accumulate(&mut normal, &mut right, &row, powers, powers, target);
                    constant += target * target;
                });
                let solution = normal.clone().cholesky()?.solve(&right);
                let residual = constant - solution.dot(&right);
                let valid = solution[0] > 0.0 && solution[powers] > 0.0;
                Some((valid, residual))
            };
            match (fit(1.0), fit(-1.0)) {
                (Some(plus), Some(minus)) => {
                    let plus_better = match (plus.0, minus.0) {
                        (true, false) => true,
                        (false, true) => false,
                        _ => plus.1 <= minus.1,
                    };
                    if plus_better { 1.0 } else { -1.0 }
                }
                (None, Some(_)) => -1.0,
                _ => 1.0,
            }
        })
        .collect();

    // The ray polynomial from the central views: the outer field of a strong lens bends w(ρ)
    // into shapes that a few terms fit only by moving a0.
    let unknowns = powers + central.len();
    let mut normal = DMatrix::zeros(unknowns, unknowns);
    let mut right = DVector::zeros(unknowns);
    for (slot, &view) in central.iter().enumerate() {
        let (Some(alignment), Some(sign)) = (alignments.get(view), signs.get(view)) else {
            return None;
        };
        depth_rows(&board, alignment, *sign, |row, target| {
            accumulate(&mut normal, &mut right, &row, powers, powers + slot, target);
        });
    }
    let solution = normal.cholesky()?.solve(&right);
    let coefficients_a: Vec<f64> = solution.iter().take(powers).copied().collect();
    let a0 = *coefficients_a.first()?;
    if !(a0 > 0.0 && a0.is_finite()) {
        return None;
    }
    // Every view's depth with the polynomial fixed: one unknown each.
    let depths: Vec<f64> = alignments
        .iter()
        .zip(&signs)
        .map(|(alignment, sign)| {
            let (mut weight, mut weighted) = (0.0, 0.0);
            depth_rows(&board, alignment, *sign, |row, target| {
                let known: f64 = row.iter().zip(&coefficients_a).map(|(r, a)| r * a).sum();
                let own = row.get(powers).copied().unwrap_or(0.0);
                weight += own * own;
                weighted += own * (target - known);
            });
            weighted / weight
        })
        .collect();
    let focal_px = a0 * half_diagonal;
    let largest_rho = central
        .iter()
        .filter_map(|&view| alignments.get(view))
        .flat_map(|a| a.scaled_px.iter())
        .map(|p| p[0].hypot(p[1]))
        .fold(0.0, f64::max);
    let ray = |rho: f64| -> f64 {
        coefficients_a
            .iter()
            .zip(RAY_POLYNOMIAL_POWERS)
            .map(|(a, power)| a * rho.powi(power))
            .sum()
    };
    let intrinsics = Intrinsics {
        fx_px: focal_px,
        fy_px: focal_px,
        cx_px: centre[0],
        cy_px: centre[1],
        width_px: image_size.width_px,
        height_px: image_size.height_px,
    };
    let mut global = vec![focal_px, focal_px, centre[0], centre[1]];
    global.extend(ray_polynomial_coefficients(model, a0, largest_rho, &ray));

    let poses = alignments
        .iter()
        .zip(&signs)
        .enumerate()
        .map(|(view, (alignment, sign))| {
            let [r11, r12, r21, r22, t1, t2] = alignment.rows;
            let [r31, r32] = alignment.third_row.map(|r| r * sign);
            let depth = depths.get(view).copied().unwrap_or(f64::NAN);
            let first = Vector3::new(r11, r21, r31);
            let second = Vector3::new(r12, r22, r32);
            let rotation = nearest_rotation(&Matrix3::from_columns(&[
                first,
                second,
                first.cross(&second),
            ]))?;
            // Normalised-board units to mm, and the origin back at the board's first corner.
            let translation = Vector3::new(t1, t2, depth) / board_scale
                - rotation * Vector3::new(board_centre[0], board_centre[1], 0.0);
            if depth > 0.0 && translation.iter().all(|v| v.is_finite()) {
                Some(pose_parameters(&isometry_from_parts(
                    &rotation,
                    translation,
                )))
            } else {
                // The extrapolated polynomial gives no depth here: the homography's pose.
                let k_inverse = intrinsics.camera_matrix().try_inverse()?;
                let homography = homography_dlt(plane_mm, &views.get(view)?.corners_px)?;
                pose_from_homography(&k_inverse, &homography).map(|pose| pose_parameters(&pose))
            }
        })
        .collect::<Option<Vec<_>>>()?;
    check_plausible(&intrinsics, Stage::ClosedForm).ok()?;
    Some(Start { global, poses })
}

/// Board points moved to their centroid and scaled to a mean distance of √2 from it (Hartley's
/// conditioning), with the centre and scale to undo it.
struct CentredBoard {
    points: Vec<[f64; 2]>,
    centre: [f64; 2],
    scale: f64,
}

/// [`CentredBoard`] of the board points, `None` when they all coincide (or are not finite).
fn centred_board(plane_mm: &[[f64; 2]]) -> Option<CentredBoard> {
    let count = plane_mm.len() as f64;
    let centre = plane_mm.iter().fold([0.0, 0.0], |s, p| {
        [s[0] + p[0] / count, s[1] + p[1] / count]
    });
    let spread = plane_mm
        .iter()
        .map(|p| (p[0] - centre[0]).hypot(p[1] - centre[1]))
        .sum::<f64>()
        / count;
    if spread.is_nan() || spread <= 0.0 {
        return None;
    }
    let scale = std::f64::consts::SQRT_2 / spread;
    let points = plane_mm
        .iter()
        .map(|p| [(p[0] - centre[0]) * scale, (p[1] - centre[1]) * scale])
        .collect();
    Some(CentredBoard {
        points,
        centre,
        scale,
    })
}

/// One view's pose with a known camera, robust to its lens being known only roughly: the radial
/// alignment constraint about the principal point (in distorted normalised coordinates) gives
/// the rotation and in-plane translation; each corner's undistorted radius then gives the depth
/// (their median). Of the two signs of the rotation's third row, the one with the lower
/// reprojection error wins. `None` when no corner undistorts.
fn radial_pose(
    plane_mm: &[[f64; 2]],
    corners_px: &[[f64; 2]],
    camera: &CameraModel,
) -> Option<[f64; POSE_PARAMETER_COUNT]> {
    let CentredBoard {
        points: board,
        centre: board_centre,
        scale: board_scale,
    } = centred_board(plane_mm)?;
    let distorted: Vec<[f64; 2]> = corners_px
        .iter()
        .map(|c| camera.normalised_from_pixel(*c))
        .collect();
    let undistorted: Vec<Option<[f64; 2]>> = distorted
        .iter()
        .map(|d| camera.undistort(*d).ok())
        .collect();
    let alignment = radial_alignment(&board, distorted)?;
    let [r11, r12, r21, r22, t1, t2] = alignment.rows;
    let object_points: Vec<[f64; 3]> = plane_mm.iter().map(|p| [p[0], p[1], 0.0]).collect();
    let mut best: Option<([f64; POSE_PARAMETER_COUNT], f64)> = None;
    for sign in [1.0, -1.0] {
        let [r31, r32] = alignment.third_row.map(|r| r * sign);
        let mut depths: Vec<f64> = board
            .iter()
            .zip(&undistorted)
            .filter_map(|(x, undistorted)| {
                let [xn, yn] = (*undistorted)?;
                let radius = xn.hypot(yn);
                let x_c = r11 * x[0] + r12 * x[1] + t1;
                let y_c = r21 * x[0] + r22 * x[1] + t2;
                (radius > f64::EPSILON).then(|| x_c.hypot(y_c) / radius - (r31 * x[0] + r32 * x[1]))
            })
            .filter(|depth| depth.is_finite())
            .collect();
        if depths.is_empty() {
            continue;
        }
        depths.sort_by(f64::total_cmp);
        let depth = depths[depths.len() / 2];
        let first = Vector3::new(r11, r21, r31);
        let second = Vector3::new(r12, r22, r32);
        let Some(rotation) = nearest_rotation(&Matrix3::from_columns(&[
            first,
            second,
            first.cross(&second),
        ])) else {
            continue;
        };
        let translation = Vector3::new(t1, t2, depth) / board_scale
            - rotation * Vector3::new(board_centre[0], board_centre[1], 0.0);
        let pose = pose_parameters(&isometry_from_parts(&rotation, translation));
        let rigid = RigidJacobian::new(&pose);
        let cost: f64 = object_points
            .iter()
            .zip(corners_px)
            .map(|(p, c)| {
                camera.project(rigid.apply(p)).map_or(f64::INFINITY, |q| {
                    (q[0] - c[0]).powi(2) + (q[1] - c[1]).powi(2)
                })
            })
            .sum();
        if cost.is_finite() && best.is_none_or(|(_, best_cost)| cost < best_cost) {
            best = Some((pose, cost));
        }
    }
    best.map(|(pose, _)| pose)
}

/// Tsai's radial alignment constraint `u·y_c − v·x_c = 0` for the scaled pixels of one view,
/// solved for `[r11, r12, r21, r22, t1, t2]` and normalised to a rotation (Scaramuzza's
/// completion of the first two columns).
fn radial_alignment(board: &[[f64; 2]], scaled_px: Vec<[f64; 2]>) -> Option<RadialAlignment> {
    let mut system = DMatrix::zeros(board.len(), 6);
    for (i, (x, p)) in board.iter().zip(&scaled_px).enumerate() {
        let [u, v] = *p;
        let row = [-v * x[0], -v * x[1], u * x[0], u * x[1], -v, u];
        for (column, value) in row.iter().enumerate() {
            system[(i, column)] = *value;
        }
    }
    let (solution, _) = null_vector(system)?;
    let [r11, r12, r21, r22, t1, t2]: [f64; 6] = std::array::from_fn(|k| solution[k]);
    // Columns of a rotation: r11·r12 + r21·r22 + r31·r32 = 0 and equal norms.
    let product = -(r11 * r12 + r21 * r22);
    let difference = (r12 * r12 + r22 * r22) - (r11 * r11 + r21 * r21);
    let r31_squared = 0.5 * (difference + difference.hypot(2.0 * product));
    let r31 = r31_squared.max(0.0).sqrt();
    let r32 = if r31 > f64::EPSILON {
        product / r31
    } else {
        (-difference).max(0.0).sqrt()
    };
    let norm = (r11 * r11 + r21 * r21 + r31 * r31).sqrt();
    if !(norm > 0.0 && norm.is_finite()) {
        return None;
    }
    let mut rows = [r11, r12, r21, r22, t1, t2].map(|r| r / norm);
    let mut third_row = [r31 / norm, r32 / norm];
    // The board projects along +[u, v], not −[u, v].
    let agreement: f64 = board
        .iter()
        .zip(&scaled_px)
        .map(|(x, p)| {
            let x_c = rows[0] * x[0] + rows[1] * x[1] + rows[4];
            let y_c = rows[2] * x[0] + rows[3] * x[1] + rows[5];
            x_c * p[0] + y_c * p[1]
        })
        .sum();
    if agreement < 0.0 {
        rows = rows.map(|r| -r);
        third_row = third_row.map(|r| -r);
    }
    Some(RadialAlignment {
        rows,
        third_row,
        scaled_px,
    })
}

/// Scaramuzza's two rows per point, `v·z_c − w(ρ)·y_c = 0` and `w(ρ)·x_c − u·z_c = 0` with
/// `z_c = r31·x + r32·y + t3`, linear in the polynomial's coefficients and the depth `t3`: calls
/// `row(coefficients of [a…, t3], target)`.
fn depth_rows(
    board: &[[f64; 2]],
    alignment: &RadialAlignment,
    sign: f64,
    mut row: impl FnMut([f64; RAY_POLYNOMIAL_POWERS.len() + 1], f64),
) {
    let [r11, r12, r21, r22, t1, t2] = alignment.rows;
    let [r31, r32] = alignment.third_row.map(|r| r * sign);
    for (x, p) in board.iter().zip(&alignment.scaled_px) {
        let [u, v] = *p;
        let rho = u.hypot(v);
        let x_c = r11 * x[0] + r12 * x[1] + t1;
        let y_c = r21 * x[0] + r22 * x[1] + t2;
        let z_partial = r31 * x[0] + r32 * x[1];
        let mut first = [0.0; RAY_POLYNOMIAL_POWERS.len() + 1];
        let mut second = [0.0; RAY_POLYNOMIAL_POWERS.len() + 1];
        for (k, power) in RAY_POLYNOMIAL_POWERS.iter().enumerate() {
            let rho_power = rho.powi(*power);
            first[k] = -y_c * rho_power;
            second[k] = x_c * rho_power;
        }
        first[RAY_POLYNOMIAL_POWERS.len()] = v;
        second[RAY_POLYNOMIAL_POWERS.len()] = -u;
        row(first, -v * z_partial);
        row(second, u * z_partial);
    }
}

/// Adds one row (shared columns `0..shared`, then the last entry at column `own`) to normal
/// equations.
fn accumulate(
    normal: &mut DMatrix<f64>,
    right: &mut DVector<f64>,
    row: &[f64],
    shared: usize,
    own: usize,
    target: f64,
) {
    let columns: Vec<(usize, f64)> = row
        .iter()
        .take(shared)
        .copied()
        .enumerate()
        .chain(row.get(shared).map(|value| (own, *value)))
        .collect();
    for &(i, a) in &columns {
        right[i] += a * target;
        for &(j, b) in &columns {
            normal[(i, j)] += a * b;
        }
    }
}

/// The model's two lowest radial coefficients fitted to a ray polynomial `w` with focal length
/// `a0` (both in scaled pixels), over `0 < ρ ≤ largest_rho`: for the pinhole family
/// `w/a0 − 1 = k1·r² + k2·r⁴` at the undistorted radius `r = ρ/w`; for Kannala–Brandt
/// `θd/θ − 1 = k1·θ² + k2·θ⁴` with `θ = atan2(ρ, w)`, `θd = ρ/a0`. The others stay zero.
fn ray_polynomial_coefficients(
    model: DistortionModel,
    a0: f64,
    largest_rho: f64,
    ray: &dyn Fn(f64) -> f64,
) -> Vec<f64> {
    let mut coefficients = vec![0.0; model.coefficient_count()];
    // The two lowest radial terms, which the staged refinement frees first (the first two
    // coefficients of every model).
    let targets: &[usize] = match model {
        DistortionModel::None => return coefficients,
        _ => &[0, 1],
    };
    let powers = targets.len().min(CENTRAL_STAGE_COEFFICIENTS);
    let fisheye = model == DistortionModel::KannalaBrandt;
    let mut normal = DMatrix::zeros(powers, powers);
    let mut right = DVector::zeros(powers);
    let mut used = 0;
    for sample in 1..=RAY_FIT_SAMPLES {
        let rho = largest_rho * sample as f64 / RAY_FIT_SAMPLES as f64;
        let w = ray(rho);
        let (variable, target) = if fisheye {
            let theta = rho.atan2(w);
            (theta, rho / a0 / theta - 1.0)
        } else if w > 0.0 {
            (rho / w, w / a0 - 1.0)
        } else {
            continue;
        };
        if !(variable.is_finite() && target.is_finite() && variable > 0.0) {
            continue;
        }
        let squared = variable * variable;
        let basis: Vec<f64> = (1..=powers)
            .map(|k| squared.powi(i32::try_from(k).unwrap_or(1)))
            .collect();
        accumulate(&mut normal, &mut right, &basis, powers, powers, target);
        used += 1;
    }
    if used < powers {
        return coefficients;
    }
    let Some(cholesky) = normal.cholesky() else {
        return coefficients;
    };
    let solution = cholesky.solve(&right);
    for (&index, value) in targets.iter().zip(solution.iter()) {
        if let Some(slot) = coefficients.get_mut(index)
            && value.is_finite()
        {
            *slot = *value;
        }
    }
    coefficients
}

/// Zhang's closed-form intrinsics and the singular-value ratio of his system.
struct ClosedForm {
    intrinsics: Intrinsics,
    ratio: f64,
}

/// Zhang's `v_ij` row: `h_iᵀ·B·h_j = v_ijᵀ·b` with `b = [B11, B12, B22, B13, B23, B33]`.
fn zhang_row(h: &Matrix3<f64>, i: usize, j: usize) -> [f64; 6] {
    let (a, b) = (h.column(i), h.column(j));
    [
        a[0] * b[0],
        a[0] * b[1] + a[1] * b[0],
        a[1] * b[1],
        a[2] * b[0] + a[0] * b[2],
        a[2] * b[1] + a[1] * b[2],
        a[2] * b[2],
    ]
}

/// Zhang (2000), section 3.1 and appendix B, with zero skew imposed as an extra equation
/// `B12 = 0`. Pixels are first mapped by `N` (centre to the origin, scale `2/(w + h)`) for
/// conditioning, and `K = N⁻¹·K'`.
fn zhang_intrinsics(
    homographies: &[Matrix3<f64>],
    image_size: ImageSize,
) -> Result<ClosedForm, CalibrationError> {
    let width = f64::from(image_size.width_px);
    let height = f64::from(image_size.height_px);
    let scale = 2.0 / (width + height);
    let (centre_u, centre_v) = ((width - 1.0) / 2.0, (height - 1.0) / 2.0);
    let conditioning = Matrix3::new(
        scale,
        0.0,
        -scale * centre_u,
        0.0,
        scale,
        -scale * centre_v,
        0.0,
        0.0,
        1.0,
    );
    let mut system = DMatrix::zeros(2 * homographies.len() + 1, 6);
    for (view, homography) in homographies.iter().enumerate() {
        let h = conditioning * homography;
        let h = h / h.norm();
        let v12 = zhang_row(&h, 0, 1);
        let v11 = zhang_row(&h, 0, 0);
        let v22 = zhang_row(&h, 1, 1);
        let difference: [f64; 6] = std::array::from_fn(|k| v11[k] - v22[k]);
        for (offset, row) in [v12, difference].iter().enumerate() {
            let norm = row.iter().map(|v| v * v).sum::<f64>().sqrt();
            let norm = if norm > 0.0 { norm } else { 1.0 };
            for (column, value) in row.iter().enumerate() {
                system[(2 * view + offset, column)] = value / norm;
            }
        }
    }
    // Zero skew: B12 = 0.
    system[(2 * homographies.len(), 1)] = 1.0;
    let failed = CalibrationError::IllConditioned {
        measure: Conditioning::ZhangRatio,
        value: 0.0,
        threshold: ZHANG_CONDITION_MIN,
    };
    let (b, singular_values) = null_vector(system).ok_or(failed)?;
    let ratio = match singular_values.as_slice() {
        [largest, .., second_smallest, _] if *largest > 0.0 => second_smallest / largest,
        _ => 0.0,
    };
    if ratio.is_nan() || ratio < ZHANG_CONDITION_MIN {
        return Err(CalibrationError::IllConditioned {
            measure: Conditioning::ZhangRatio,
            value: ratio,
            threshold: ZHANG_CONDITION_MIN,
        });
    }
    let sign = if b[0] < 0.0 { -1.0 } else { 1.0 };
    let [b11, b12, b22, b13, b23, b33] = std::array::from_fn(|k| sign * b[k]);
    let denominator = b11 * b22 - b12 * b12;
    let v0 = (b12 * b13 - b11 * b23) / denominator;
    let lambda = b33 - (b13 * b13 + v0 * (b12 * b13 - b11 * b23)) / b11;
    let alpha = (lambda / b11).sqrt();
    let beta = (lambda * b11 / denominator).sqrt();
    let gamma = -b12 * alpha * alpha * beta / lambda;
    let u0 = gamma * v0 / beta - b13 * alpha * alpha / lambda;
    Ok(ClosedForm {
        intrinsics: Intrinsics {
            fx_px: alpha / scale,
            fy_px: beta / scale,
            cx_px: u0 / scale + centre_u,
            cy_px: v0 / scale + centre_v,
            width_px: image_size.width_px,
            height_px: image_size.height_px,
        },
        ratio,
    })
}

/// The nearest rotation (Frobenius) to a 3×3 matrix, via its SVD.
fn nearest_rotation(matrix: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    if !matrix.iter().all(|v| v.is_finite()) {
        return None;
    }
    let svd = nalgebra::SVD::try_new(*matrix, true, true, f64::EPSILON, SVD_MAX_ITERATIONS)?;
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut rotation = u * v_t;
    if rotation.determinant() < 0.0 {
        let flip = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0));
        rotation = u * flip * v_t;
    }
    Some(rotation)
}

fn isometry_from_parts(rotation: &Matrix3<f64>, translation: Vector3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(translation),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*rotation)),
    )
}

/// The plane's pose from its homography `H ~ K·[r1 r2 t]` (Zhang's section 3.1), with the plane in
/// front of the camera and `R` orthonormalised.
fn pose_from_homography(
    k_inverse: &Matrix3<f64>,
    homography: &Matrix3<f64>,
) -> Option<Isometry3<f64>> {
    let a = k_inverse * homography;
    let (a1, a2, a3) = (a.column(0), a.column(1), a.column(2));
    let norms = a1.norm() + a2.norm();
    if !(norms > 0.0 && norms.is_finite()) {
        return None;
    }
    let mut lambda = 2.0 / norms;
    if a3.z < 0.0 {
        lambda = -lambda;
    }
    let r1 = a1 * lambda;
    let r2 = a2 * lambda;
    let r3 = r1.cross(&r2);
    let rotation = nearest_rotation(&Matrix3::from_columns(&[r1, r2, r3]))?;
    Some(isometry_from_parts(&rotation, a3 * lambda))
}

/// Centroid and principal axes of a point set.
struct PointSetShape {
    centroid: Vector3<f64>,
    /// Principal axes as columns, the first the longest; a right-handed frame.
    axes: Matrix3<f64>,
    /// Singular values of the centred points, descending.
    spread: [f64; 3],
}

impl PointSetShape {
    /// `None` when the points coincide or the SVD fails.
    fn of(points: &[[f64; 3]]) -> Option<Self> {
        let count = points.len() as f64;
        let centroid = points
            .iter()
            .fold(Vector3::zeros(), |sum, p| sum + Vector3::from(*p))
            / count;
        let mut scatter = Matrix3::zeros();
        for p in points {
            let d = Vector3::from(*p) - centroid;
            scatter += d * d.transpose();
        }
        let svd = nalgebra::SVD::try_new(scatter, true, false, f64::EPSILON, SVD_MAX_ITERATIONS)?;
        let u = svd.u?;
        let mut order = [0, 1, 2];
        order.sort_by(|&a, &b| svd.singular_values[b].total_cmp(&svd.singular_values[a]));
        let spread = order.map(|i| svd.singular_values[i].max(0.0).sqrt());
        if !(spread[0] > 0.0 && spread[0].is_finite()) {
            return None;
        }
        let first = u.column(order[0]).into_owned();
        let second = u.column(order[1]).into_owned();
        let axes = Matrix3::from_columns(&[first, second, first.cross(&second)]);
        Some(Self {
            centroid,
            axes,
            spread,
        })
    }
}

/// PnP initialisation for coplanar points: a homography from plane coordinates to undistorted
/// normalised coordinates, decomposed.
fn coplanar_pose(
    shape: &PointSetShape,
    object_points_mm: &[[f64; 3]],
    normalised: &[[f64; 2]],
) -> Option<Isometry3<f64>> {
    let object_from_plane = isometry_from_parts(&shape.axes, shape.centroid);
    let plane_from_object = object_from_plane.inverse();
    let plane_mm: Vec<[f64; 2]> = object_points_mm
        .iter()
        .map(|p| {
            let q = plane_from_object * nalgebra::Point3::from(*p);
            [q.x, q.y]
        })
        .collect();
    let homography = homography_dlt(&plane_mm, normalised)?;
    let camera_from_plane = pose_from_homography(&Matrix3::identity(), &homography)?;
    Some(camera_from_plane * plane_from_object)
}

/// PnP initialisation for general points: the DLT of `[R | t]` from normalised coordinates.
fn dlt_pose(object_points_mm: &[[f64; 3]], normalised: &[[f64; 2]]) -> Option<Isometry3<f64>> {
    let count = object_points_mm.len() as f64;
    let centroid = object_points_mm
        .iter()
        .fold(Vector3::zeros(), |sum, p| sum + Vector3::from(*p))
        / count;
    let mean_distance = object_points_mm
        .iter()
        .map(|p| (Vector3::from(*p) - centroid).norm())
        .sum::<f64>()
        / count;
    if mean_distance.is_nan() || mean_distance <= 0.0 {
        return None;
    }
    let object_scale = 3.0_f64.sqrt() / mean_distance;
    let mut object_normalisation = Matrix4::identity() * object_scale;
    object_normalisation[(3, 3)] = 1.0;
    for axis in 0..3 {
        object_normalisation[(axis, 3)] = -object_scale * centroid[axis];
    }
    let image_normalisation = hartley_normalisation(normalised)?;
    let mut system = DMatrix::zeros(2 * object_points_mm.len(), 12);
    for (i, (object, image)) in object_points_mm.iter().zip(normalised).enumerate() {
        let o = Vector3::from(*object);
        let o = (o - centroid) * object_scale;
        let [u, v] = apply_homography(&image_normalisation, *image);
        let homogeneous = [o.x, o.y, o.z, 1.0];
        for k in 0..4 {
            system[(2 * i, k)] = homogeneous[k];
            system[(2 * i, 8 + k)] = -u * homogeneous[k];
            system[(2 * i + 1, 4 + k)] = homogeneous[k];
            system[(2 * i + 1, 8 + k)] = -v * homogeneous[k];
        }
    }
    let (p, _) = null_vector(system)?;
    let normalised_projection = SMatrix::<f64, 3, 4>::from_row_slice(p.as_slice());
    let projection =
        image_normalisation.try_inverse()? * normalised_projection * object_normalisation;
    let mut left = projection.fixed_view::<3, 3>(0, 0).into_owned();
    let mut last = projection.column(3).into_owned();
    if left.determinant() < 0.0 {
        left = -left;
        last = -last;
    }
    let svd = nalgebra::SVD::try_new(left, false, false, f64::EPSILON, SVD_MAX_ITERATIONS)?;
    let scale = svd.singular_values.mean();
    let rotation = nearest_rotation(&left)?;
    (scale > 0.0 && scale.is_finite()).then(|| isometry_from_parts(&rotation, last / scale))
}

/// A view whose RMS exceeds this many times the median view's is an outlier (a corner the
/// detector placed on the wrong saddle spoils every estimate) ...
pub const OUTLIER_VIEW_FACTOR: f64 = 4.0;
/// ... provided its RMS also exceeds this.
pub const OUTLIER_VIEW_MIN_RMS_PX: f64 = 0.5;

/// A view [`calibrate_intrinsics_without_outliers`] left out.
#[derive(Debug, Clone, PartialEq)]
pub struct OutlierView {
    pub name: String,
    /// Its RMS in the calibration that found it out.
    pub rms_px: f64,
    /// The median view's RMS in that calibration.
    pub median_rms_px: f64,
}

/// [`calibrate_intrinsics`], then again without the views whose error marks them as outliers
/// ([`OUTLIER_VIEW_FACTOR`], [`OUTLIER_VIEW_MIN_RMS_PX`]), until none is left or fewer than three
/// views would remain. Returns the calibration and the views left out, in the order found.
///
/// # Errors
///
/// As [`calibrate_intrinsics`].
pub fn calibrate_intrinsics_without_outliers(
    board: &Board,
    mut views: Vec<BoardView>,
    image_size: ImageSize,
    model: DistortionModel,
    options: &CalibrationOptions,
) -> Result<(IntrinsicCalibration, Vec<OutlierView>), CalibrationError> {
    let mut left_out = Vec::new();
    loop {
        let calibration = calibrate_intrinsics(board, &views, image_size, model, options)?;
        let mut errors: Vec<f64> = calibration.views.iter().map(|v| v.rms_px).collect();
        errors.sort_by(f64::total_cmp);
        let median_rms_px = errors.get(errors.len() / 2).copied().unwrap_or(0.0);
        let limit = (median_rms_px * OUTLIER_VIEW_FACTOR).max(OUTLIER_VIEW_MIN_RMS_PX);
        let outliers: Vec<OutlierView> = calibration
            .views
            .iter()
            .filter(|v| v.rms_px > limit)
            .map(|v| OutlierView {
                name: v.name.clone(),
                rms_px: v.rms_px,
                median_rms_px,
            })
            .collect();
        if outliers.is_empty() || views.len() < outliers.len() + MIN_INTRINSIC_VIEWS_AFTER_REJECTION
        {
            return Ok((calibration, left_out));
        }
        views.retain(|v| !outliers.iter().any(|o| o.name == v.name));
        left_out.extend(outliers);
    }
}

/// Fewest views an outlier rejection may leave.
const MIN_INTRINSIC_VIEWS_AFTER_REJECTION: usize = 3;

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;
    use std::f64::consts::PI;

    use nalgebra::Point3;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    /// Pixel noise of the synthetic views (per coordinate).
    const NOISE_SIGMA_PX: f64 = 0.1;

    /// Margin, in pixels, that the synthetic boards keep from the image border.
    const BOARD_MARGIN_PX: f64 = 8.0;

    /// The lab's ceiling webcams: 3840×2160, fx ≈ 1500 px, principal point off centre.
    fn lab_intrinsics() -> Intrinsics {
        Intrinsics {
            fx_px: 1500.0,
            fy_px: 1503.0,
            cx_px: 1931.2,
            cy_px: 1071.7,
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

    /// A wide-angle lens (the issue's figures).
    fn lab_brown_conrady() -> Distortion {
        Distortion::BrownConrady {
            k1: -0.30,
            k2: 0.09,
            p1: 0.0005,
            p2: -0.0003,
            k3: -0.005,
        }
    }

    /// `camera.rs`'s lab rational lens.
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

    /// `camera.rs`'s lab fisheye lens.
    fn lab_kannala_brandt() -> Distortion {
        Distortion::KannalaBrandt {
            k1: 0.05,
            k2: -0.01,
            k3: 0.002,
            k4: -0.0003,
        }
    }

    /// The 9×6 board with 40 mm squares.
    fn lab_board() -> Board {
        Board {
            size: BoardSize {
                columns: 9,
                rows: 6,
            },
            square_mm: 40.0,
        }
    }

    /// OpenCV's sample board: 9×6, unit squares.
    fn opencv_board() -> Board {
        Board {
            size: BoardSize {
                columns: 9,
                rows: 6,
            },
            square_mm: 1.0,
        }
    }

    fn image_size(camera: &CameraModel) -> ImageSize {
        ImageSize {
            width_px: camera.intrinsics.width_px,
            height_px: camera.intrinsics.height_px,
        }
    }

    fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
        let u1: f64 = 1.0 - rng.random::<f64>();
        let u2: f64 = rng.random::<f64>();
        (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()
    }

    fn rotation_xyz_deg(x_deg: f64, y_deg: f64, z_deg: f64) -> Matrix3<f64> {
        (Rotation3::from_axis_angle(&Vector3::x_axis(), x_deg.to_radians())
            * Rotation3::from_axis_angle(&Vector3::y_axis(), y_deg.to_radians())
            * Rotation3::from_axis_angle(&Vector3::z_axis(), z_deg.to_radians()))
        .into_inner()
    }

    fn board_centre_mm(board: &Board) -> Vector3<f64> {
        Vector3::new(
            f64::from(board.size.columns - 1) * board.square_mm / 2.0,
            f64::from(board.size.rows - 1) * board.square_mm / 2.0,
            0.0,
        )
    }

    /// A board pose whose centre lies `distance_mm` along the ray of `pixel`, facing the camera
    /// along that ray, then tilted about its own x and y axes and spun about its normal.
    fn board_pose_at(
        camera: &CameraModel,
        board: &Board,
        pixel: [f64; 2],
        distance_mm: f64,
        [tilt_x_deg, tilt_y_deg, spin_deg]: [f64; 3],
    ) -> Isometry3<f64> {
        let ray = Vector3::from(camera.unproject(pixel).unwrap());
        let x = (Vector3::x() - ray * ray.x).normalize();
        let facing = Matrix3::from_columns(&[x, ray.cross(&x), ray]);
        let rotation = facing * rotation_xyz_deg(tilt_x_deg, tilt_y_deg, spin_deg);
        isometry_from_parts(
            &rotation,
            ray * distance_mm - rotation * board_centre_mm(board),
        )
    }

    fn image_points(
        camera: &CameraModel,
        camera_from_object: &Isometry3<f64>,
        object_points_mm: &[[f64; 3]],
    ) -> Vec<[f64; 2]> {
        object_points_mm
            .iter()
            .map(|p| {
                let q = camera_from_object * Point3::from(*p);
                camera.project([q.x, q.y, q.z]).unwrap()
            })
            .collect()
    }

    /// Whether every corner of the board at `pose` images `BOARD_MARGIN_PX` inside the image.
    fn board_inside(camera: &CameraModel, board: &Board, pose: &Isometry3<f64>) -> bool {
        let (width, height) = (
            f64::from(camera.intrinsics.width_px),
            f64::from(camera.intrinsics.height_px),
        );
        board.object_points_mm().iter().all(|p| {
            let q = pose * Point3::from(*p);
            camera.project([q.x, q.y, q.z]).is_some_and(|[u, v]| {
                (BOARD_MARGIN_PX..width - 1.0 - BOARD_MARGIN_PX).contains(&u)
                    && (BOARD_MARGIN_PX..height - 1.0 - BOARD_MARGIN_PX).contains(&v)
            })
        })
    }

    /// 25 board poses at ~2.2 m (±150 mm), facing the camera, tilted up to ±30° about both board
    /// axes and spun up to ±20°, on a 5×5 grid over the whole image: the outer ones pulled in
    /// from the border only as far as it takes to keep the board in the image.
    fn lab_board_poses(camera: &CameraModel, board: &Board) -> Vec<Isometry3<f64>> {
        const TILTS_DEG: [f64; 5] = [-30.0, -15.0, 0.0, 15.0, 30.0];
        const PULL_STEP: f64 = 0.01;
        let (width, height) = (
            f64::from(camera.intrinsics.width_px),
            f64::from(camera.intrinsics.height_px),
        );
        let centre = [(width - 1.0) / 2.0, (height - 1.0) / 2.0];
        let mut poses = Vec::new();
        for row in 0..5 {
            for column in 0..5 {
                let target = [width * column as f64 / 4.0, height * row as f64 / 4.0];
                let distance_mm = 2200.0 + 150.0 * (((row + column) % 3) as f64 - 1.0);
                let angles_deg = [
                    TILTS_DEG[(column + 2 * row) % 5],
                    TILTS_DEG[(2 * column + row + 1) % 5],
                    10.0 * (((3 * column + row) % 5) as f64 - 2.0),
                ];
                let pose_at = |pull: f64| {
                    let pixel = [
                        target[0] + (centre[0] - target[0]) * pull,
                        target[1] + (centre[1] - target[1]) * pull,
                    ];
                    board_pose_at(camera, board, pixel, distance_mm, angles_deg)
                };
                let pull = (0..100)
                    .map(|step| f64::from(step) * PULL_STEP)
                    .find(|&pull| board_inside(camera, board, &pose_at(pull)))
                    .unwrap();
                poses.push(pose_at(pull));
            }
        }
        poses
    }

    fn add_noise(points: &mut [[f64; 2]], noise_px: f64, rng: &mut ChaCha8Rng) {
        for point in points {
            point[0] += noise_px * gaussian(rng);
            point[1] += noise_px * gaussian(rng);
        }
    }

    fn synthetic_views(
        camera: &CameraModel,
        board: &Board,
        poses: &[Isometry3<f64>],
        noise_px: f64,
        seed: u64,
    ) -> Vec<BoardView> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let object_points = board.object_points_mm();
        poses
            .iter()
            .enumerate()
            .map(|(index, pose)| {
                let mut corners_px = image_points(camera, pose, &object_points);
                add_noise(&mut corners_px, noise_px, &mut rng);
                BoardView {
                    name: format!("view{index:02}"),
                    corners_px,
                }
            })
            .collect()
    }

    /// The RMS of the residuals that noise `σ` leaves after a fit of `parameters` to `points`
    /// 2-D points: `σ·√((2N − P)/N)` (each fitted parameter absorbs one σ² of the sum of
    /// squares), a little below the `σ·√2` of the noise itself.
    fn expected_noise_rms_px(points: usize, parameters: usize) -> f64 {
        NOISE_SIGMA_PX * ((2 * points - parameters) as f64 / points as f64).sqrt()
    }

    fn relative_error(estimate: f64, truth: f64) -> f64 {
        (estimate - truth).abs() / truth.abs()
    }

    fn coefficients(distortion: &Distortion) -> Vec<f64> {
        DistortionModel::of(distortion).1
    }

    /// OpenCV's corners of its sample views (tests/data/opencv/), compiled in: pure modules read
    /// no files, not even in tests.
    const LEFT_CORNERS_JSON: &str =
        include_str!("../../../tests/data/opencv/left-corners-opencv.json");
    const RIGHT_CORNERS_JSON: &str =
        include_str!("../../../tests/data/opencv/right-corners-opencv.json");

    fn load_opencv_views(file: &str) -> Vec<BoardView> {
        let text = match file {
            "left-corners-opencv.json" => LEFT_CORNERS_JSON,
            "right-corners-opencv.json" => RIGHT_CORNERS_JSON,
            other => panic!("no compiled-in fixture {other}"),
        };
        let corners: BTreeMap<String, Vec<[f64; 2]>> = serde_json::from_str(text).unwrap();
        corners
            .into_iter()
            .map(|(name, corners_px)| BoardView { name, corners_px })
            .collect()
    }

    fn opencv_size() -> ImageSize {
        ImageSize {
            width_px: 640,
            height_px: 480,
        }
    }

    fn angle_deg(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
        a.rotation.angle_to(&b.rotation).to_degrees()
    }

    fn distance_mm(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
        (a.translation.vector - b.translation.vector).norm()
    }

    // ---- Board and models -------------------------------------------------------------------

    #[test]
    fn board_points_are_row_major_in_mm() {
        let points = lab_board().object_points_mm();
        assert_eq!(points.len(), 54);
        assert_eq!(points[0], [0.0, 0.0, 0.0]);
        assert_eq!(points[1], [40.0, 0.0, 0.0]);
        assert_eq!(points[9], [0.0, 40.0, 0.0]);
        assert_eq!(points[53], [320.0, 200.0, 0.0]);
    }

    #[test]
    fn distortion_models_round_trip_their_coefficients() {
        for distortion in [
            Distortion::None,
            lab_brown_conrady(),
            lab_rational(),
            lab_kannala_brandt(),
        ] {
            let (model, values) = DistortionModel::of(&distortion);
            assert_eq!(values.len(), model.coefficient_count());
            assert_eq!(model.distortion(&values), distortion);
        }
    }

    // ---- Derivatives ------------------------------------------------------------------------

    #[test]
    fn lens_jacobian_matches_finite_differences_of_project() {
        const STEP: f64 = 1e-6;
        let points = [
            [300.0, -200.0, 1000.0],
            [-1200.0, 700.0, 900.0],
            [1e-4, -2e-4, 1500.0],
            [0.0, 0.0, 800.0],
        ];
        for distortion in [
            Distortion::None,
            lab_brown_conrady(),
            lab_rational(),
            lab_kannala_brandt(),
        ] {
            let (model, values) = DistortionModel::of(&distortion);
            let unit = CameraModel {
                intrinsics: Intrinsics {
                    fx_px: 1.0,
                    fy_px: 1.0,
                    cx_px: 0.0,
                    cy_px: 0.0,
                    ..lab_intrinsics()
                },
                distortion,
            };
            for point in &points {
                let lens = lens_jacobian(&distortion, point).unwrap();
                let value = unit.project(*point).unwrap();
                assert!(
                    (lens.distorted[0] - value[0]).abs() < 1e-14,
                    "{distortion:?}"
                );
                assert!(
                    (lens.distorted[1] - value[1]).abs() < 1e-14,
                    "{distortion:?}"
                );
                let step = STEP * Vector3::from(*point).norm();
                for axis in 0..3 {
                    let (mut plus, mut minus) = (*point, *point);
                    plus[axis] += step;
                    minus[axis] -= step;
                    let (plus, minus) = (unit.project(plus).unwrap(), unit.project(minus).unwrap());
                    for row in 0..2 {
                        let numeric = (plus[row] - minus[row]) / (2.0 * step);
                        let analytic = lens.d_point[row][axis];
                        assert!(
                            (numeric - analytic).abs() < 1e-7 / point[2],
                            "{distortion:?} {point:?} ∂{row}/∂{axis}: {numeric} vs {analytic}"
                        );
                    }
                }
                for column in 0..model.coefficient_count() {
                    let probe = |delta: f64| {
                        let mut changed = values.clone();
                        changed[column] += delta;
                        let camera = CameraModel {
                            distortion: model.distortion(&changed),
                            ..unit
                        };
                        camera.project(*point).unwrap()
                    };
                    let (plus, minus) = (probe(STEP), probe(-STEP));
                    for row in 0..2 {
                        let numeric = (plus[row] - minus[row]) / (2.0 * STEP);
                        let analytic = lens.d_coefficients[row][column];
                        assert!(
                            (numeric - analytic).abs() < 1e-8,
                            "{distortion:?} {point:?} ∂{row}/∂c{column}: {numeric} vs {analytic}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn rotation_derivatives_match_finite_differences() {
        const STEP: f64 = 1e-6;
        for omega in [[0.3, -0.2, 0.9], [1e-9, 0.0, -2e-9], [0.0, 3.0, 0.1]] {
            let pose = [omega[0], omega[1], omega[2], 1.0, 2.0, 3.0];
            let rigid = RigidJacobian::new(&pose);
            for i in 0..3 {
                let (mut plus, mut minus) = (pose, pose);
                plus[i] += STEP;
                minus[i] -= STEP;
                let (plus, minus) = (
                    RigidJacobian::new(&plus).rotation,
                    RigidJacobian::new(&minus).rotation,
                );
                for r in 0..3 {
                    for c in 0..3 {
                        let numeric = (plus[r][c] - minus[r][c]) / (2.0 * STEP);
                        assert!(
                            (numeric - rigid.d_rotation[i][r][c]).abs() < 1e-8,
                            "{omega:?} ∂R/∂ω{i}"
                        );
                    }
                }
            }
        }
    }

    // ---- Intrinsic calibration, synthetic ---------------------------------------------------

    /// Noise-free views of `truth` fitted with its own model give it back exactly.
    fn check_exact_recovery(truth: &CameraModel) {
        let board = lab_board();
        let poses = lab_board_poses(truth, &board);
        let views = synthetic_views(truth, &board, &poses, 0.0, 1);
        let (model, expected) = DistortionModel::of(&truth.distortion);
        let result = calibrate_intrinsics(
            &board,
            &views,
            image_size(truth),
            model,
            &CalibrationOptions::default(),
        )
        .unwrap();
        let (i, t) = (result.camera.intrinsics, truth.intrinsics);
        for (estimate, truth) in [
            (i.fx_px, t.fx_px),
            (i.fy_px, t.fy_px),
            (i.cx_px, t.cx_px),
            (i.cy_px, t.cy_px),
        ] {
            assert!(relative_error(estimate, truth) < 1e-6, "{result:#?}");
        }
        for (e, x) in coefficients(&result.camera.distortion)
            .iter()
            .zip(&expected)
        {
            assert!((e - x).abs() < 1e-6, "{result:#?}");
        }
        assert!(result.rms_px < 1e-6, "{}", result.rms_px);
        for (view, pose) in result.views.iter().zip(&poses) {
            assert!(
                distance_mm(&view.camera_from_board, pose) < 1e-3,
                "{}",
                view.name
            );
            assert!(
                angle_deg(&view.camera_from_board, pose) < 1e-6,
                "{}",
                view.name
            );
        }
        assert_eq!(result.views_used, 25);
    }

    #[test]
    fn noise_free_brown_conrady_views_give_the_camera_back() {
        check_exact_recovery(&lab_camera(lab_brown_conrady()));
    }

    #[test]
    fn noise_free_rational_views_give_the_camera_back() {
        check_exact_recovery(&lab_camera(lab_rational()));
    }

    #[test]
    fn noise_free_kannala_brandt_views_give_the_camera_back() {
        check_exact_recovery(&lab_camera(lab_kannala_brandt()));
    }

    /// Tolerances of [`check_noisy_recovery`].
    struct Tolerances {
        focal_relative: f64,
        principal_point_px: f64,
    }

    /// The issue's tolerances: focal lengths within 0.2 %, principal point within 1 px.
    const ISSUE_TOLERANCES: Tolerances = Tolerances {
        focal_relative: 2e-3,
        principal_point_px: 1.0,
    };

    /// Calibrates views of `truth` with 0.1 px noise and checks: intrinsics within `tolerances`,
    /// the RMS within 0.01 px of the noise's expectation, every view's RMS within 0.05 px of it,
    /// and the fitted camera with its poses reproducing the noise-free corners within 0.2 px.
    fn check_noisy_recovery(truth: &CameraModel, seed: u64, tolerances: &Tolerances) {
        let board = lab_board();
        let poses = lab_board_poses(truth, &board);
        let views = synthetic_views(truth, &board, &poses, NOISE_SIGMA_PX, seed);
        let (model, _) = DistortionModel::of(&truth.distortion);
        let result = calibrate_intrinsics(
            &board,
            &views,
            image_size(truth),
            model,
            &CalibrationOptions::default(),
        )
        .unwrap();
        let (i, t) = (result.camera.intrinsics, truth.intrinsics);
        assert!(
            relative_error(i.fx_px, t.fx_px) < tolerances.focal_relative,
            "{i:?}"
        );
        assert!(
            relative_error(i.fy_px, t.fy_px) < tolerances.focal_relative,
            "{i:?}"
        );
        assert!(
            (i.cx_px - t.cx_px).abs() < tolerances.principal_point_px,
            "{i:?}"
        );
        assert!(
            (i.cy_px - t.cy_px).abs() < tolerances.principal_point_px,
            "{i:?}"
        );

        let points = views.len() * board.corner_count();
        let parameters = INTRINSIC_PARAMETER_COUNT
            + model.coefficient_count()
            + POSE_PARAMETER_COUNT * views.len();
        let expected = expected_noise_rms_px(points, parameters);
        assert!(
            (result.rms_px - expected).abs() < 0.01,
            "rms {} px, expected {expected} px",
            result.rms_px
        );
        assert_eq!(result.views.len(), views.len());
        for view in &result.views {
            assert!((view.rms_px - expected).abs() < 0.05, "{view:?}");
        }

        let object_points = board.object_points_mm();
        let mut worst_px: f64 = 0.0;
        for (view, pose) in result.views.iter().zip(&poses) {
            let fitted = image_points(&result.camera, &view.camera_from_board, &object_points);
            let exact = image_points(truth, pose, &object_points);
            for (a, b) in fitted.iter().zip(&exact) {
                worst_px = worst_px.max((a[0] - b[0]).hypot(a[1] - b[1]));
            }
        }
        assert!(
            worst_px < 0.2,
            "noise-free corners reproduced within {worst_px} px"
        );
    }

    #[test]
    fn noisy_brown_conrady_views_recover_the_camera() {
        check_noisy_recovery(&lab_camera(lab_brown_conrady()), 7, &ISSUE_TOLERANCES);
    }

    #[test]
    fn noisy_rational_views_recover_the_camera() {
        check_noisy_recovery(&lab_camera(lab_rational()), 7, &ISSUE_TOLERANCES);
    }

    #[test]
    fn noisy_kannala_brandt_views_recover_the_camera() {
        // The fisheye's principal point is weakly determined by small boards: a shift of it
        // nearly equals a rotation of the camera under the equidistant projection. Its standard
        // deviation here is 1.8 px (σ²·(JᵀJ)⁻¹ of the reduced problem), the focal lengths' 2.2 px
        // (0.15 %); the tolerance is three of them.
        let tolerances = Tolerances {
            focal_relative: 2e-3,
            principal_point_px: 5.5,
        };
        check_noisy_recovery(&lab_camera(lab_kannala_brandt()), 7, &tolerances);
    }

    // ---- Intrinsic calibration, OpenCV's sample ---------------------------------------------

    /// `cv2.calibrateCamera(flags=0)` (OpenCV 5.1) on the corners of the fixture, which are
    /// OpenCV's own: `findChessboardCorners` then `cornerSubPix((5, 5), (-1, -1), EPS+COUNT 30
    /// 0.1)` on `left01.jpg` … `left14.jpg` (no 10), square 1.0. The fixture was written with
    /// ```text
    /// c = cv2.cornerSubPix(img, cv2.findChessboardCorners(img, (9, 6))[1], (5, 5), (-1, -1),
    ///                      (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.1))
    /// json: image name → c.reshape(-1, 2) (float32 values, exact in f64)
    /// ```
    const OPENCV_LEFT_RMS_PX: f64 = 0.196_235_113_252_572_6;
    const OPENCV_LEFT_INTRINSICS_PX: [f64; 4] = [
        532.788_864_211_600_6,
        532.913_513_318_058_2,
        342.481_088_234_839_7,
        233.913_161_521_308_18,
    ];
    const OPENCV_LEFT_DISTORTION: [f64; 5] = [
        -0.281_102_053_949_404_35,
        0.027_264_572_037_441_506,
        0.001_217_764_094_371_204_5,
        -0.000_129_731_959_486_299_12,
        0.158_508_592_862_916_94,
    ];
    /// The same for the right images.
    const OPENCV_RIGHT_INTRINSICS_PX: [f64; 4] = [
        537.429_903_562_286_1,
        536.946_021_939_906_5,
        327.610_860_733_860_53,
        248.894_424_780_058_7,
    ];
    const OPENCV_RIGHT_DISTORTION: [f64; 5] = [
        -0.297_494_457_279_187_2,
        0.149_677_272_173_523_28,
        -0.000_762_551_636_998_23,
        0.000_318_175_435_153_24,
        -0.066_314_701_206_498_2,
    ];

    fn opencv_camera(intrinsics: [f64; 4], distortion: [f64; 5]) -> CameraModel {
        let [fx_px, fy_px, cx_px, cy_px] = intrinsics;
        CameraModel {
            intrinsics: Intrinsics {
                fx_px,
                fy_px,
                cx_px,
                cy_px,
                width_px: 640,
                height_px: 480,
            },
            distortion: DistortionModel::BrownConrady.distortion(&distortion),
        }
    }

    #[test]
    fn calibration_of_opencvs_corners_reproduces_opencv() {
        let views = load_opencv_views("left-corners-opencv.json");
        assert_eq!(views.len(), 13);
        let result = calibrate_intrinsics(
            &opencv_board(),
            &views,
            opencv_size(),
            DistortionModel::BrownConrady,
            &CalibrationOptions::default(),
        )
        .unwrap();
        assert!(
            (result.rms_px - OPENCV_LEFT_RMS_PX).abs() < 0.001,
            "{}",
            result.rms_px
        );
        let i = result.camera.intrinsics;
        for (estimate, opencv) in [i.fx_px, i.fy_px, i.cx_px, i.cy_px]
            .iter()
            .zip(OPENCV_LEFT_INTRINSICS_PX)
        {
            assert!((estimate - opencv).abs() < 0.05, "{i:?}");
        }
        for (estimate, opencv) in coefficients(&result.camera.distortion)
            .iter()
            .zip(OPENCV_LEFT_DISTORTION)
        {
            assert!((estimate - opencv).abs() < 1e-4, "{:?}", result.camera);
        }
        // Per-view errors are OpenCV's definition too; their RMS is the total's.
        let total: f64 = result.views.iter().map(|v| v.rms_px.powi(2)).sum::<f64>() / 13.0;
        assert!((total.sqrt() - result.rms_px).abs() < 1e-12);
        assert_eq!(result.views[0].name, "left01.jpg");
    }

    // ---- Stereo -----------------------------------------------------------------------------

    /// `cv2.stereoCalibrate(flags=CALIB_FIX_INTRINSIC)` (OpenCV 5.1, criteria COUNT+EPS 1000
    /// 1e-15) of the fixtures' corners with each camera's `calibrateCamera` result above:
    /// `R` as a rotation vector, `T`, and the RMS.
    const OPENCV_STEREO_ROTATION: [f64; 3] = [
        0.006_760_941_612_340_534_5,
        0.003_843_521_662_141_932_3,
        -0.003_752_816_543_121_657,
    ];
    const OPENCV_STEREO_TRANSLATION: [f64; 3] = [
        -3.328_124_298_956_774_8,
        0.037_360_868_066_094_86,
        0.014_812_539_984_979_14,
    ];
    const OPENCV_STEREO_RMS_PX: f64 = 0.217_547_215_868_488_2;

    fn stereo_pairs(left: Vec<BoardView>, right: Vec<BoardView>) -> Vec<StereoView> {
        left.into_iter()
            .zip(right)
            .map(|(left, right)| StereoView { left, right })
            .collect()
    }

    #[test]
    fn stereo_calibration_of_opencvs_corners_reproduces_opencv() {
        let pairs = stereo_pairs(
            load_opencv_views("left-corners-opencv.json"),
            load_opencv_views("right-corners-opencv.json"),
        );
        assert_eq!(pairs.len(), 13);
        let left = opencv_camera(OPENCV_LEFT_INTRINSICS_PX, OPENCV_LEFT_DISTORTION);
        let right = opencv_camera(OPENCV_RIGHT_INTRINSICS_PX, OPENCV_RIGHT_DISTORTION);
        let result = calibrate_stereo(
            &opencv_board(),
            &left,
            &right,
            &pairs,
            &CalibrationOptions::default(),
        )
        .unwrap();
        let opencv = Isometry3::new(
            Vector3::from(OPENCV_STEREO_TRANSLATION),
            Vector3::from(OPENCV_STEREO_ROTATION),
        );
        assert!(
            angle_deg(&result.right_from_left, &opencv) < 0.01,
            "{result:?}"
        );
        let length = opencv.translation.vector.norm();
        assert!(
            distance_mm(&result.right_from_left, &opencv) < 1e-3 * length,
            "{result:?}"
        );
        assert!(
            (result.rms_px - OPENCV_STEREO_RMS_PX).abs() < 0.005,
            "{}",
            result.rms_px
        );
        assert_eq!(result.pairs_used, 13);
        // E = [t]ₓR; OpenCV's E[1][2] = 3.3280803958232199 with the same R, T.
        assert!((result.essential[(1, 2)] - 3.328_080_395_823_22).abs() < 1e-6);
        // The corners lie on their epipolar lines to about the corner noise.
        assert!(result.epipolar_rms_px > 0.0 && result.epipolar_rms_px < 0.3);
    }

    /// A right camera 250 mm to the right of the left one, turned 2° towards it, of another
    /// make (fisheye), and the board poses that both see.
    fn synthetic_stereo_rig() -> (
        CameraModel,
        CameraModel,
        Isometry3<f64>,
        Vec<Isometry3<f64>>,
    ) {
        let left = lab_camera(lab_brown_conrady());
        let right = CameraModel {
            intrinsics: Intrinsics {
                fx_px: 1480.0,
                fy_px: 1482.0,
                cx_px: 1905.0,
                cy_px: 1090.0,
                ..lab_intrinsics()
            },
            distortion: lab_kannala_brandt(),
        };
        let right_from_left = Isometry3::new(
            Vector3::new(-250.0, 4.0, -6.0),
            Vector3::new(
                0.3_f64.to_radians(),
                -2.0_f64.to_radians(),
                0.5_f64.to_radians(),
            ),
        );
        let board = lab_board();
        let poses = lab_board_poses(&left, &board)
            .into_iter()
            .filter(|pose| board_inside(&right, &board, &(right_from_left * pose)))
            .collect();
        (left, right, right_from_left, poses)
    }

    fn synthetic_pairs(
        left: &CameraModel,
        right: &CameraModel,
        right_from_left: &Isometry3<f64>,
        poses: &[Isometry3<f64>],
        noise_px: f64,
    ) -> Vec<StereoView> {
        let board = lab_board();
        let right_poses: Vec<_> = poses.iter().map(|pose| right_from_left * pose).collect();
        stereo_pairs(
            synthetic_views(left, &board, poses, noise_px, 11),
            synthetic_views(right, &board, &right_poses, noise_px, 12),
        )
    }

    #[test]
    fn stereo_calibration_recovers_a_synthetic_rig() {
        let (left, right, right_from_left, poses) = synthetic_stereo_rig();
        assert!(poses.len() >= 10, "{} poses", poses.len());
        let options = CalibrationOptions::default();
        let exact = synthetic_pairs(&left, &right, &right_from_left, &poses, 0.0);
        let result = calibrate_stereo(&lab_board(), &left, &right, &exact, &options).unwrap();
        assert!(angle_deg(&result.right_from_left, &right_from_left) < 1e-7);
        assert!(distance_mm(&result.right_from_left, &right_from_left) < 1e-5);
        // The epipolar figure goes through camera.rs's undistortion (1e-4 px tolerance).
        assert!(
            result.rms_px < 1e-6 && result.epipolar_rms_px < 1e-4,
            "{result:?}"
        );
        for (fitted, pose) in result.left_from_board.iter().zip(&poses) {
            assert!(distance_mm(fitted, pose) < 1e-4);
        }

        let noisy = synthetic_pairs(&left, &right, &right_from_left, &poses, NOISE_SIGMA_PX);
        let result = calibrate_stereo(&lab_board(), &left, &right, &noisy, &options).unwrap();
        assert!(
            angle_deg(&result.right_from_left, &right_from_left) < 0.01,
            "{result:?}"
        );
        assert!(
            distance_mm(&result.right_from_left, &right_from_left) < 1.0,
            "{result:?}"
        );
        let points = 2 * poses.len() * 54;
        let expected = expected_noise_rms_px(points, 6 + 6 * poses.len());
        assert!(
            (result.rms_px - expected).abs() < 0.01,
            "{} vs {expected}",
            result.rms_px
        );
    }

    #[test]
    fn stereo_calibration_rejects_bad_input() {
        let (left, right, right_from_left, poses) = synthetic_stereo_rig();
        let options = CalibrationOptions::default();
        assert_eq!(
            calibrate_stereo(&lab_board(), &left, &right, &[], &options),
            Err(CalibrationError::TooFewViews {
                views: 0,
                minimum: 1
            })
        );
        let mut pairs = synthetic_pairs(&left, &right, &right_from_left, &poses[..2], 0.0);
        pairs[1].right.corners_px.truncate(50);
        assert_eq!(
            calibrate_stereo(&lab_board(), &left, &right, &pairs, &options),
            Err(CalibrationError::CornerCountMismatch {
                view: "view01".to_string(),
                corners: 50,
                expected: 54
            })
        );
    }

    // ---- PnP and the plate pose -------------------------------------------------------------

    fn noisy_image_points(
        camera: &CameraModel,
        camera_from_object: &Isometry3<f64>,
        object_points_mm: &[[f64; 3]],
        seed: u64,
    ) -> Vec<[f64; 2]> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut pixels = image_points(camera, camera_from_object, object_points_mm);
        add_noise(&mut pixels, NOISE_SIGMA_PX, &mut rng);
        pixels
    }

    fn tilted_pose_at(
        centre_mm: [f64; 3],
        angles_deg: [f64; 3],
        object_centre_mm: Vector3<f64>,
    ) -> Isometry3<f64> {
        let rotation = rotation_xyz_deg(angles_deg[0], angles_deg[1], angles_deg[2]);
        isometry_from_parts(
            &rotation,
            Vector3::from(centre_mm) - rotation * object_centre_mm,
        )
    }

    #[test]
    fn pnp_recovers_the_pose_of_a_noisy_planar_set() {
        let camera = lab_camera(lab_brown_conrady());
        let object: Vec<[f64; 3]> = (0..6)
            .flat_map(|row| {
                (0..6).map(move |column| [150.0 * f64::from(column), 150.0 * f64::from(row), 0.0])
            })
            .collect();
        let truth = tilted_pose_at(
            [100.0, -50.0, 2000.0],
            [20.0, -10.0, 30.0],
            Vector3::new(375.0, 375.0, 0.0),
        );
        let pixels = noisy_image_points(&camera, &truth, &object, 21);
        let solution = solve_pnp(&camera, &object, &pixels).unwrap();
        assert!(
            angle_deg(&solution.camera_from_object, &truth) < 0.05,
            "{solution:?}"
        );
        assert!(
            distance_mm(&solution.camera_from_object, &truth) < 1.0,
            "{solution:?}"
        );
        assert_eq!(solution.residuals_px.len(), 36);
        assert!((solution.rms_px - expected_noise_rms_px(36, 6)).abs() < 0.05);
    }

    #[test]
    fn pnp_recovers_the_pose_of_a_noisy_general_set() {
        let camera = lab_camera(lab_kannala_brandt());
        let mut rng = ChaCha8Rng::seed_from_u64(22);
        let object: Vec<[f64; 3]> = (0..20)
            .map(|_| std::array::from_fn(|_| 1000.0 * rng.random::<f64>()))
            .collect();
        let truth = tilted_pose_at(
            [-200.0, 150.0, 2000.0],
            [-15.0, 25.0, 100.0],
            Vector3::new(500.0, 500.0, 500.0),
        );
        let pixels = noisy_image_points(&camera, &truth, &object, 23);
        let solution = solve_pnp(&camera, &object, &pixels).unwrap();
        assert!(
            angle_deg(&solution.camera_from_object, &truth) < 0.05,
            "{solution:?}"
        );
        assert!(
            distance_mm(&solution.camera_from_object, &truth) < 1.0,
            "{solution:?}"
        );
    }

    #[test]
    fn pnp_rejects_degenerate_input() {
        let camera = lab_camera(Distortion::None);
        let pose = Isometry3::translation(0.0, 0.0, 2000.0);
        let square = [
            [0.0, 0.0, 0.0],
            [100.0, 0.0, 0.0],
            [100.0, 100.0, 0.0],
            [0.0, 100.0, 0.0],
        ];
        let pixels = image_points(&camera, &pose, &square);
        assert_eq!(
            solve_pnp(&camera, &square[..3], &pixels[..3]),
            Err(CalibrationError::TooFewPoints {
                points: 3,
                minimum: 4
            })
        );
        assert_eq!(
            solve_pnp(&camera, &square, &pixels[..3]),
            Err(CalibrationError::LengthMismatch {
                object_points: 4,
                image_points: 3
            })
        );
        let line: Vec<[f64; 3]> = (0..8)
            .map(|i| [50.0 * f64::from(i), 20.0 * f64::from(i), 0.0])
            .collect();
        let line_pixels = image_points(&camera, &pose, &line);
        assert!(matches!(
            solve_pnp(&camera, &line, &line_pixels),
            Err(CalibrationError::DegeneratePoints { ratio, threshold })
                if ratio < threshold
        ));
        // Five points off a plane: too few for the DLT.
        let tent = [
            [0.0, 0.0, 0.0],
            [300.0, 0.0, 0.0],
            [0.0, 300.0, 0.0],
            [300.0, 300.0, 0.0],
            [150.0, 150.0, 200.0],
        ];
        let tent_pixels = image_points(&camera, &pose, &tent);
        assert_eq!(
            solve_pnp(&camera, &tent, &tent_pixels),
            Err(CalibrationError::TooFewPoints {
                points: 5,
                minimum: 6
            })
        );
        let mut bad = pixels.clone();
        bad[2][1] = f64::INFINITY;
        assert_eq!(
            solve_pnp(&camera, &square, &bad),
            Err(CalibrationError::NonFinitePoint { index: 2 })
        );
    }

    #[test]
    fn pnp_rejects_points_behind_the_camera() {
        // Pinhole pixels of points straddling the camera's plane: the DLT finds the true pose,
        // which puts some of them behind the camera.
        let camera = lab_camera(Distortion::None);
        let object = [
            [-300.0, -200.0, 500.0],
            [250.0, -150.0, 800.0],
            [100.0, 300.0, 1200.0],
            [-200.0, 100.0, -600.0],
            [300.0, 250.0, -900.0],
            [-100.0, -300.0, 1500.0],
            [50.0, 50.0, -1200.0],
        ];
        let pixels: Vec<[f64; 2]> = object
            .iter()
            .map(|[x, y, z]| camera.pixel_from_normalised([x / z, y / z]))
            .collect();
        assert!(matches!(
            solve_pnp(&camera, &object, &pixels),
            Err(CalibrationError::PointBehindCamera { depth_mm, .. }) if depth_mm < 0.0
        ));
    }

    /// The lab camera 2.5 m above the plate, looking down, turned 30° and slightly tipped.
    fn ceiling_pose() -> Pose {
        Pose::from_yaw_pitch_roll_deg([1000.0, 2000.0, 2500.0], 30.0, 5.0, -3.0)
    }

    #[test]
    fn plate_pose_from_a_board_on_the_plate_recovers_the_camera() {
        let camera = lab_camera(lab_brown_conrady());
        let board = lab_board();
        let pose = ceiling_pose();
        // Face up, corner rows along yard −y (board z down, away from the camera), turned 15°.
        let yard_from_board = Isometry3::from_parts(
            Translation3::new(850.0, 2100.0, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 15.0_f64.to_radians())
                * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI),
        );
        let camera_from_board = pose.camera_from_yard() * yard_from_board;
        let corners = image_points(&camera, &camera_from_board, &board.object_points_mm());
        let plate = plate_pose_from_board(&camera, &board, &corners, yard_from_board).unwrap();
        assert!(distance_mm(&plate.pose.yard_from_camera, &pose.yard_from_camera) < 1e-6);
        assert!(angle_deg(&plate.pose.yard_from_camera, &pose.yard_from_camera) < 1e-8);
        assert!(plate.rms_px < 1e-8);
        assert_eq!(
            plate_pose_from_board(&camera, &board, &corners[..40], yard_from_board),
            Err(CalibrationError::LengthMismatch {
                object_points: 54,
                image_points: 40
            })
        );
    }

    #[test]
    fn plate_pose_from_marked_points_recovers_the_camera() {
        let camera = lab_camera(lab_brown_conrady());
        let pose = ceiling_pose();
        // Marks on the plate and on two 45 mm markers.
        let yard_points = [
            [200.0, 1300.0, 0.0],
            [1800.0, 1300.0, 0.0],
            [1800.0, 2700.0, 0.0],
            [200.0, 2700.0, 0.0],
            [1000.0, 1500.0, 0.0],
            [600.0, 2200.0, 45.0],
            [1400.0, 2300.0, 45.0],
            [1100.0, 2600.0, 0.0],
        ];
        let pixels = noisy_image_points(&camera, &pose.camera_from_yard(), &yard_points, 24);
        let plate = plate_pose_from_points(&camera, &yard_points, &pixels).unwrap();
        assert!(angle_deg(&plate.pose.yard_from_camera, &pose.yard_from_camera) < 0.05);
        assert!(distance_mm(&plate.pose.yard_from_camera, &pose.yard_from_camera) < 1.0);
        assert_eq!(plate.residuals_px.len(), 8);
    }

    // ---- Degenerate sets and bad input ------------------------------------------------------

    #[test]
    fn parallel_fronto_parallel_boards_are_ill_conditioned() {
        let truth = lab_camera(lab_brown_conrady());
        let board = lab_board();
        let poses: Vec<Isometry3<f64>> = [
            [-400.0, -200.0],
            [0.0, 0.0],
            [300.0, 150.0],
            [-200.0, 250.0],
            [350.0, -250.0],
        ]
        .iter()
        .map(|[x, y]| Isometry3::translation(x - 160.0, y - 100.0, 2200.0))
        .collect();
        for noise_px in [0.0, NOISE_SIGMA_PX] {
            let views = synthetic_views(&truth, &board, &poses, noise_px, 3);
            let error = calibrate_intrinsics(
                &board,
                &views,
                image_size(&truth),
                DistortionModel::BrownConrady,
                &CalibrationOptions::default(),
            )
            .unwrap_err();
            assert!(
                matches!(error, CalibrationError::IllConditioned { .. }),
                "{error}"
            );
        }
    }

    #[test]
    fn two_views_are_too_few() {
        let truth = lab_camera(lab_brown_conrady());
        let board = lab_board();
        let poses = lab_board_poses(&truth, &board);
        let views = synthetic_views(&truth, &board, &poses[..2], 0.0, 1);
        assert_eq!(
            calibrate_intrinsics(
                &board,
                &views,
                image_size(&truth),
                DistortionModel::BrownConrady,
                &CalibrationOptions::default(),
            ),
            Err(CalibrationError::TooFewViews {
                views: 2,
                minimum: 3
            })
        );
    }

    #[test]
    fn bad_views_are_named() {
        let truth = lab_camera(lab_brown_conrady());
        let board = lab_board();
        let poses = lab_board_poses(&truth, &board);
        let mut views = synthetic_views(&truth, &board, &poses[..4], 0.0, 1);
        let options = CalibrationOptions::default();
        let size = image_size(&truth);
        views[2].corners_px.pop();
        assert_eq!(
            calibrate_intrinsics(&board, &views, size, DistortionModel::None, &options),
            Err(CalibrationError::CornerCountMismatch {
                view: "view02".to_string(),
                corners: 53,
                expected: 54
            })
        );
        views[2].corners_px.push([1.0, f64::NAN]);
        assert_eq!(
            calibrate_intrinsics(&board, &views, size, DistortionModel::None, &options),
            Err(CalibrationError::NonFiniteCorner {
                view: "view02".to_string(),
                corner: 53
            })
        );
        let flat = Board {
            square_mm: 0.0,
            ..board
        };
        assert!(matches!(
            calibrate_intrinsics(&flat, &views, size, DistortionModel::None, &options),
            Err(CalibrationError::InvalidBoard { .. })
        ));
    }
    /// Boards held near the plate under a downward camera, as `sim/boards.rs` places them: centres
    /// on a jittered 5×5 grid of the image at 2.13–2.25 m depth, tilted 15°–40° about a random
    /// axis of the plate and turned at random.
    fn plate_held_poses(camera: &CameraModel, board: &Board, seed: u64) -> Vec<Isometry3<f64>> {
        const ATTEMPTS: u32 = 400;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let i = camera.intrinsics;
        let cell = [f64::from(i.width_px) / 5.0, f64::from(i.height_px) / 5.0];
        let mut poses = Vec::new();
        for row in 0..5 {
            for column in 0..5 {
                for attempt in 0..ATTEMPTS {
                    let shrink = f64::from(attempt) / f64::from(ATTEMPTS);
                    let jitter = [rng.random::<f64>() - 0.5, rng.random::<f64>() - 0.5];
                    let mut pixel = [
                        (f64::from(column) + 0.5 + 0.6 * jitter[0]) * cell[0],
                        (f64::from(row) + 0.5 + 0.6 * jitter[1]) * cell[1],
                    ];
                    pixel[0] += (i.cx_px - pixel[0]) * shrink * 0.5;
                    pixel[1] += (i.cy_px - pixel[1]) * shrink * 0.5;
                    let ray = Vector3::from(camera.unproject(pixel).unwrap());
                    let depth_mm = 2245.0 - 120.0 * rng.random::<f64>();
                    let turn = Rotation3::from_axis_angle(
                        &Vector3::z_axis(),
                        2.0 * PI * rng.random::<f64>(),
                    );
                    let axis_angle = 2.0 * PI * rng.random::<f64>();
                    let axis = nalgebra::Unit::new_normalize(Vector3::new(
                        axis_angle.cos(),
                        axis_angle.sin(),
                        0.0,
                    ));
                    let tilt = (15.0 + 25.0 * (1.0 - shrink) * rng.random::<f64>()).to_radians();
                    let rotation = (Rotation3::from_axis_angle(&axis, tilt) * turn).into_inner();
                    let pose = isometry_from_parts(
                        &rotation,
                        ray * (depth_mm / ray.z) - rotation * board_centre_mm(board),
                    );
                    if board_inside(camera, board, &pose) {
                        poses.push(pose);
                        break;
                    }
                }
            }
        }
        poses
    }

    #[test]
    fn boards_held_near_the_plate_recover_the_lab_camera() {
        // Boards parallel to the plate and far out in the corners: a weaker geometry than
        // boards facing the camera (σ of fx 4.3 px, of the principal point 0.6–0.9 px).
        let truth = lab_camera(lab_brown_conrady());
        let board = lab_board();
        let poses = plate_held_poses(&truth, &board, 2);
        assert_eq!(poses.len(), 25);
        let views = synthetic_views(&truth, &board, &poses, NOISE_SIGMA_PX, 102);
        let result = calibrate_intrinsics(
            &board,
            &views,
            image_size(&truth),
            DistortionModel::BrownConrady,
            &CalibrationOptions::default(),
        )
        .unwrap();
        let expected = expected_noise_rms_px(25 * 54, 9 + 6 * 25);
        assert!((result.rms_px - expected).abs() < 0.01, "{result:#?}");
        let (i, t) = (result.camera.intrinsics, truth.intrinsics);
        assert!(relative_error(i.fx_px, t.fx_px) < 0.01, "{i:?}");
        assert!(relative_error(i.fy_px, t.fy_px) < 0.01, "{i:?}");
        assert!(
            (i.cx_px - t.cx_px).abs() < 3.0 && (i.cy_px - t.cy_px).abs() < 3.0,
            "{i:?}"
        );
    }

    #[test]
    fn an_outlier_view_is_left_out_and_named() {
        let views = load_opencv_views("left-corners-opencv.json");
        let board = Board {
            size: BoardSize {
                columns: 9,
                rows: 6,
            },
            square_mm: 1.0,
        };
        let size = ImageSize {
            width_px: 640,
            height_px: 480,
        };
        let (clean, none) = calibrate_intrinsics_without_outliers(
            &board,
            views.clone(),
            size,
            DistortionModel::BrownConrady,
            &CalibrationOptions::default(),
        )
        .unwrap();
        assert!(none.is_empty());
        // One view with two corners swapped: a detector's wrong saddle.
        let mut spoiled = views;
        let victim = spoiled[4].name.clone();
        spoiled[4].corners_px.swap(10, 30);
        let (calibration, outliers) = calibrate_intrinsics_without_outliers(
            &board,
            spoiled,
            size,
            DistortionModel::BrownConrady,
            &CalibrationOptions::default(),
        )
        .unwrap();
        assert_eq!(outliers.len(), 1, "{outliers:?}");
        assert_eq!(outliers[0].name, victim);
        assert_eq!(calibration.views_used, clean.views_used - 1);
        assert!((calibration.camera.intrinsics.fx_px - clean.camera.intrinsics.fx_px).abs() < 2.0);
    }
}
