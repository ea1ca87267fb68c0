//! The calibration files of the ceiling cameras (pure): one TOML file per camera, the stereo pair,
//! the stitch of the two views, and import and export of OpenCV's FileStorage YAML.
//!
//! docs/calibration-format.md describes every file key by key.
//!
//! - `calibration/<camera-id>.toml` ([`CameraCalibration`]): image size, intrinsics, distortion,
//!   the quality of the fit, and optionally the plate pose `yard_from_camera`.
//! - `calibration/stereo.toml` ([`StereoCalibration`]): `right_from_left` of a stereo pair.
//! - `calibration/stitch.toml` ([`StitchCalibration`]): the overlap homography between the two
//!   ceiling views and the panorama they are stitched into.
//! - OpenCV's FileStorage YAML ([`opencv_yaml_from_str`], [`opencv_yaml_to_string`]): the
//!   `camera_matrix` and `distortion_coefficients` that `cv::calibrateCamera`'s tools write.
//!
//! # Frames and conventions
//!
//! Those of [`crate::vision::camera`]: pixels are OpenCV's (`(0, 0)` the centre of the top-left
//! pixel, `u` right, `v` down, so an image spans −0.5 … width − 0.5 px); the camera frame has x
//! right, y down, z forward along the optical axis, in mm; `b_from_a` maps points of frame `a` to
//! frame `b`: `p_b = rotation · p_a + translation_mm`.
//!
//! Rotations are stored as 3×3 row-major matrices, checked orthonormal with determinant +1 within
//! [`ROTATION_TOLERANCE`]. One within [`ROTATION_KEPT_EXACTLY_TOLERANCE`] — what every rotation
//! computed in double precision is — is kept bit for bit, so a written file reads back exactly;
//! one further off (say, typed with seven digits) is replaced by the nearest rotation.
//!
//! # Numbers
//!
//! TOML floats are written with Rust's `{:?}`, the shortest text that parses back to the same
//! `f64`, so `from_toml_str(to_toml_string(x)) == x` exactly. The YAML export writes numbers as
//! OpenCV does (`%.16e`, integral values as `3.`), which also reads back exactly.
//!
//! Everything here is pure: parsers take the text and the file's name (for messages); writers
//! return a `String`. Nothing panics on any input; the fuzz bodies [`fuzz_opencv_yaml`] and
//! [`fuzz_calibration_toml`] check that.

use std::fmt::{self, Write as _};
use std::ops::Range;

use nalgebra::{IsometryMatrix3, Matrix3, Rotation3};
use serde::Deserialize;
use toml::Spanned;

use crate::source::{BadValue, Duplicate, FileError, FirstLines, SourceText};
use crate::vision::camera::{
    CameraModel, DISTORTION_COEFFICIENT_NAMES, Distortion, DistortionModel, Intrinsics, Pose,
};
use crate::vision::geometry::rotation::{isometry_of_matrix, nearest_rotation};

/// Largest deviation of `RᵀR` from the identity (largest element), and of `det R` from 1,
/// accepted in a stored rotation.
pub const ROTATION_TOLERANCE: f64 = 1e-6;

/// Deviation (as [`ROTATION_TOLERANCE`]) up to which a stored rotation is kept bit for bit. A
/// rotation computed in double precision is orthonormal to a few 1e-16; a looser one is replaced
/// by the nearest rotation, which then lies within this bound, so re-reading it keeps it.
pub const ROTATION_KEPT_EXACTLY_TOLERANCE: f64 = 1e-12;

/// From a pixel's centre to its edge: an image of `n` pixels spans −0.5 … n − 0.5 px.
const HALF_PIXEL_PX: f64 = 0.5;

/// The panorama's scale when `stitch.toml` does not give `mm_per_px`.
pub const DEFAULT_MM_PER_PX: f64 = 3.0;

/// Point matches a homography needs at least.
pub const MIN_HOMOGRAPHY_INLIERS: u32 = 4;

/// Smallest `|det h| / |h|³` (Frobenius norm) of a stored homography: below it `h` is singular to
/// rounding and maps the plane onto a line. Scale-free, as a homography is.
pub const HOMOGRAPHY_MIN_RELATIVE_DETERMINANT: f64 = 1e-12;

/// Longest camera id. Ids name files (`calibration/<camera-id>.toml`), so they are short and use
/// only letters, digits, `-` and `_`.
pub const MAX_CAMERA_ID_LEN: usize = 64;

/// The stereo file's name in `calibration/`.
pub const STEREO_FILE_NAME: &str = "stereo.toml";

/// The stitch file's name in `calibration/`.
pub const STITCH_FILE_NAME: &str = "stitch.toml";

/// Deepest nesting of YAML collections read; deeper input is refused rather than recursed into.
const MAX_YAML_DEPTH: usize = 32;

/// The first line of the YAML this module writes: OpenCV 4's, which OpenCV 4 and 5 read.
const OPENCV_YAML_HEADER: &str = "%YAML:1.0";

/// The tag of an OpenCV matrix.
const OPENCV_MATRIX_TAG: &str = "!!opencv-matrix";

/// Magnitude below which OpenCV writes an integral value as an `int` with a point (`3.`): the
/// range of a C `int`.
const OPENCV_INTEGRAL_LIMIT: f64 = 2_147_483_648.0;

/// Column after which the YAML export breaks a matrix's `data` line, as OpenCV does.
const YAML_DATA_LINE_WIDTH: usize = 78;

/// Indentation of a continued `data` line in the YAML export (OpenCV's).
const YAML_DATA_CONTINUATION: &str = "       ";

/// Depth characters of single-channel OpenCV matrices: 8U, 8S, 16U, 16S, 32S, 32F, 64F, 16F.
const OPENCV_DEPTHS: &str = "ucwsifdh";

/// Floats per line of a long TOML array.
const TOML_FLOATS_PER_LINE: usize = 6;

/// Coefficients the YAML export writes for [`Distortion::None`]: OpenCV's five, all zero.
const NO_DISTORTION_COEFFICIENTS: [f64; 5] = [0.0; 5];

/// A calibration file's error: file, line, element, problem.
pub type CalibrationFileError = FileError<CalibrationProblem>;

/// What is wrong in a calibration file.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CalibrationProblem {
    /// The TOML does not parse, or does not have the file's shape (missing or unknown key, wrong
    /// type): toml's message.
    #[error("invalid TOML: {message}")]
    Syntax { message: String },
    /// The YAML is outside the subset read (see [`opencv_yaml_from_str`]).
    #[error("invalid YAML: {message}")]
    YamlSyntax { message: String },
    /// YAML collections nested deeper than the parser follows.
    #[error("collections nested deeper than {max_depth} levels")]
    TooDeep { max_depth: usize },
    #[error(transparent)]
    BadValue(#[from] BadValue),
    #[error(transparent)]
    Duplicate(#[from] Duplicate),
    #[error("camera id \"{id}\": must be 1 to {max_len} letters, digits, '-' or '_'")]
    BadCameraId { id: String, max_len: usize },
    #[error("{field} = {value_px} px lies outside the image, which spans -0.5 to {max_px} px")]
    PrincipalPointOutsideImage {
        field: &'static str,
        value_px: f64,
        max_px: f64,
    },
    #[error("{field} has {found} entries, expected {expected}")]
    WrongLength {
        field: &'static str,
        found: usize,
        expected: usize,
    },
    #[error(
        "unknown distortion model \"{found}\"; the models are none, brown_conrady, rational and \
         kannala_brandt"
    )]
    UnknownDistortionModel { found: String },
    #[error("distortion model {model} needs coefficient {coefficient}")]
    MissingCoefficient {
        model: &'static str,
        coefficient: &'static str,
    },
    #[error("distortion model {model} has no coefficient {coefficient}")]
    UnexpectedCoefficient {
        model: &'static str,
        coefficient: &'static str,
    },
    #[error(
        "not a proper rotation: |RᵀR − I| = {orthogonality_error:e}, det = {determinant} \
         (tolerance {tolerance:e})"
    )]
    NotARotation {
        orthogonality_error: f64,
        determinant: f64,
        tolerance: f64,
    },
    #[error("per_image_rms_px has {found} entries, but images_used = {images_used}")]
    PerImageCountMismatch { found: usize, images_used: u32 },
    #[error("both cameras are \"{id}\"")]
    SameCamera { id: String },
    #[error("inliers = {inliers} exceeds matches = {matches}")]
    InliersExceedMatches { inliers: u32, matches: u32 },
    #[error("inliers = {inliers}: a homography needs at least {min}")]
    TooFewInliers { inliers: u32, min: u32 },
    #[error("h is singular: |det h| / |h|³ = {relative_determinant:e}, at least {min:e} is needed")]
    SingularHomography { relative_determinant: f64, min: f64 },
    #[error("missing key {key}")]
    MissingKey { key: &'static str },
    #[error("both {key} and its alias {alias} are given")]
    AliasConflict {
        key: &'static str,
        alias: &'static str,
    },
    /// The element names the key.
    #[error("not an !!opencv-matrix")]
    NotAMatrix { key: &'static str },
    #[error("{key} = {found}: not a whole number")]
    NotAnInteger { key: &'static str, found: String },
    #[error("{key} = {found}: not a number")]
    NotANumber { key: &'static str, found: String },
    #[error("dt = {dt}: only single-channel matrices (dt one of u, c, w, s, i, f, d, h) are read")]
    UnsupportedMatrixType { dt: String },
    #[error("{found} data values for a {rows}×{cols} matrix")]
    MatrixDataCount { rows: u32, cols: u32, found: usize },
    #[error("{rows}×{cols}, expected {expected}")]
    MatrixShape {
        rows: u32,
        cols: u32,
        expected: &'static str,
    },
    #[error(
        "element ({row}, {col}) = {value}, expected {expected}: a camera matrix is \
         [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew)"
    )]
    NotACameraMatrix {
        row: usize,
        col: usize,
        value: f64,
        expected: f64,
    },
    #[error("{found} distortion coefficients; {model} takes {expected}")]
    DistortionCount {
        model: &'static str,
        found: usize,
        expected: &'static str,
    },
    #[error("distortion_model {in_file} contradicts the {requested} lens asked for")]
    DistortionModelConflict {
        in_file: &'static str,
        requested: &'static str,
    },
    #[error("coefficient {index} = {value}: distortion_model none has every coefficient zero")]
    NonZeroDistortion { index: usize, value: f64 },
}

// ---------------------------------------------------------------------------------------------
// The files' contents.

/// One camera's calibration: `calibration/<camera-id>.toml`.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraCalibration {
    /// The camera's id (letters, digits, `-`, `_`; at most [`MAX_CAMERA_ID_LEN`]).
    pub camera_id: String,
    /// Intrinsics (with the image size) and lens distortion.
    pub camera: CameraModel,
    pub quality: CalibrationQuality,
    /// Where the camera is in the yard, once fitted to the plate.
    pub plate_pose: Option<PlatePose>,
}

/// How well the intrinsics fit their chessboard views.
#[derive(Clone, Debug, PartialEq)]
pub struct CalibrationQuality {
    /// RMS reprojection error over all corners of all images used, px.
    pub rms_px: f64,
    /// Chessboard images the fit used.
    pub images_used: u32,
    /// RMS reprojection error of each image used, px; `images_used` of them.
    pub per_image_rms_px: Vec<f64>,
    /// Inner corners of the chessboard `[per row, per column]` (OpenCV's `Size(9, 6)`).
    pub board_inner_corners: [u32; 2],
    /// Side of one chessboard square, mm.
    pub square_mm: f64,
    /// Free text on where the calibration came from, e.g. "yardmaster calibrate sim, seed 1".
    pub source: Option<String>,
}

/// The camera's pose fitted to the plate.
#[derive(Clone, Debug, PartialEq)]
pub struct PlatePose {
    /// Maps camera-frame points (mm) to yard points (mm). From an [`Isometry3`] `iso`:
    /// `IsometryMatrix3::from_parts(iso.translation, iso.rotation.to_rotation_matrix())`.
    pub yard_from_camera: IsometryMatrix3<f64>,
    /// RMS reprojection error of the plate fit, px, if known.
    pub fit_rms_px: Option<f64>,
    /// RMS error of the plate fit on the plate, mm, if known.
    pub fit_rms_mm: Option<f64>,
}

impl PlatePose {
    /// The pose as [`crate::vision::camera`] uses it.
    #[must_use]
    pub fn pose(&self) -> Pose {
        Pose {
            yard_from_camera: isometry_of_matrix(&self.yard_from_camera),
        }
    }
}

/// A stereo pair's extrinsics: `calibration/stereo.toml`.
#[derive(Clone, Debug, PartialEq)]
pub struct StereoCalibration {
    pub left_camera_id: String,
    pub right_camera_id: String,
    /// Maps left-camera points (mm) to right-camera points (mm): OpenCV `stereoCalibrate`'s `R`
    /// and `T`, with `T` in mm.
    pub right_from_left: IsometryMatrix3<f64>,
    /// RMS reprojection error over both views, px.
    pub rms_px: f64,
    /// RMS distance of the corners from their epipolar lines, px.
    pub epipolar_rms_px: f64,
    /// Image pairs the fit used.
    pub pairs_used: u32,
}

/// The stitch of the two ceiling views: `calibration/stitch.toml`.
#[derive(Clone, Debug, PartialEq)]
pub struct StitchCalibration {
    /// The camera whose pixels `to_from_from` maps.
    pub from_camera_id: String,
    /// The camera whose pixels `to_from_from` maps to.
    pub to_camera_id: String,
    /// The overlap homography (the file's `h`): maps *undistorted* pixels of `from` — pixels of
    /// its image undistorted with its own K — to undistorted pixels of `to`:
    /// `[u_to, v_to, 1]ᵀ ∝ h · [u_from, v_from, 1]ᵀ`. Not normalised.
    pub to_from_from: Matrix3<f64>,
    /// Matches consistent with `h`.
    pub inliers: u32,
    /// Feature matches `h` was fitted to.
    pub matches: u32,
    /// RMS transfer error of the inliers in `to`'s undistorted pixels.
    pub rms_px: f64,
    pub panorama: Panorama,
}

impl StitchCalibration {
    /// The undistorted pixel of `to` that `h` maps undistorted pixel `from_px` of `from` to;
    /// `None` when it maps to infinity.
    #[must_use]
    pub fn to_px_from_from_px(&self, from_px: [f64; 2]) -> Option<[f64; 2]> {
        let mapped = self.to_from_from * nalgebra::Vector3::new(from_px[0], from_px[1], 1.0);
        let [u, v] = [mapped.x / mapped.z, mapped.y / mapped.z];
        (u.is_finite() && v.is_finite()).then_some([u, v])
    }
}

/// The panorama the two views are stitched into: a top view of the horizontal plane
/// `z = plane_z_mm` of the yard, with yard +x to the right and yard +y up (rows run along −y, as a
/// camera at yaw 0 sees the plate).
#[derive(Clone, Debug, PartialEq)]
pub struct Panorama {
    /// Yard millimetres per panorama pixel (default [`DEFAULT_MM_PER_PX`]).
    pub mm_per_px: f64,
    /// Yard `[x, y]` of the centre of the top-left pixel, mm.
    pub origin_mm: [f64; 2],
    pub width_px: u32,
    pub height_px: u32,
    /// Height of the imaged plane in the yard (the plate), mm.
    pub plane_z_mm: f64,
}

impl Panorama {
    /// Yard `[x, y]` (mm) of panorama pixel `[u, v]` (OpenCV's pixel convention):
    /// `x = origin_x + u · mm_per_px`, `y = origin_y − v · mm_per_px`.
    #[must_use]
    pub fn yard_mm_from_px(&self, pixel: [f64; 2]) -> [f64; 2] {
        [
            self.origin_mm[0] + pixel[0] * self.mm_per_px,
            self.origin_mm[1] - pixel[1] * self.mm_per_px,
        ]
    }

    /// Panorama pixel of yard `[x, y]` (mm): the inverse of [`Panorama::yard_mm_from_px`].
    #[must_use]
    pub fn px_from_yard_mm(&self, yard_mm: [f64; 2]) -> [f64; 2] {
        [
            (yard_mm[0] - self.origin_mm[0]) / self.mm_per_px,
            (self.origin_mm[1] - yard_mm[1]) / self.mm_per_px,
        ]
    }
}

/// A camera model read from OpenCV's FileStorage YAML.
#[derive(Clone, Debug, PartialEq)]
pub struct OpenCvCalibration {
    pub camera: CameraModel,
    /// The file's `avg_reprojection_error`, px, if it has one.
    pub avg_reprojection_error_px: Option<f64>,
}

/// Which OpenCV calibration wrote a distortion vector: its length alone cannot tell four
/// Brown–Conrady coefficients from four fisheye ones.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum OpenCvLens {
    /// `cv::calibrateCamera`: 4 or 5 coefficients are Brown–Conrady (`k3 = 0` when 4), 8 rational.
    #[default]
    Pinhole,
    /// `cv::fisheye::calibrate`: 4 coefficients, Kannala–Brandt.
    Fisheye,
}

impl OpenCvLens {
    fn name(self) -> &'static str {
        match self {
            Self::Pinhole => "pinhole",
            Self::Fisheye => "fisheye",
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Checks shared by the TOML and YAML readers.

/// A field of the intrinsics, to place an error of [`check_intrinsics`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum IntrinsicsField {
    Fx,
    Fy,
    Cx,
    Cy,
}

/// Focal lengths positive and finite, the principal point finite and inside the image.
fn check_intrinsics(i: &Intrinsics) -> Result<(), (IntrinsicsField, CalibrationProblem)> {
    BadValue::positive("fx_px", i.fx_px).map_err(|e| (IntrinsicsField::Fx, e.into()))?;
    BadValue::positive("fy_px", i.fy_px).map_err(|e| (IntrinsicsField::Fy, e.into()))?;
    principal_point_in_image("cx_px", i.cx_px, i.width_px).map_err(|e| (IntrinsicsField::Cx, e))?;
    principal_point_in_image("cy_px", i.cy_px, i.height_px)
        .map_err(|e| (IntrinsicsField::Cy, e))?;
    Ok(())
}

fn principal_point_in_image(
    field: &'static str,
    value_px: f64,
    size_px: u32,
) -> Result<(), CalibrationProblem> {
    BadValue::finite(field, value_px)?;
    let max_px = f64::from(size_px) - HALF_PIXEL_PX;
    if value_px < -HALF_PIXEL_PX || value_px > max_px {
        return Err(CalibrationProblem::PrincipalPointOutsideImage {
            field,
            value_px,
            max_px,
        });
    }
    Ok(())
}

fn is_valid_camera_id(id: &str) -> bool {
    !id.is_empty()
        && id.len() <= MAX_CAMERA_ID_LEN
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
}

/// Largest element of `|RᵀR − I|`, and `|det R − 1|`.
fn rotation_deviation(m: &Matrix3<f64>) -> (f64, f64) {
    let orthogonality_error = (m.transpose() * m - Matrix3::identity()).amax();
    (orthogonality_error, (m.determinant() - 1.0).abs())
}

/// `m` as a proper rotation: refused beyond [`ROTATION_TOLERANCE`], kept as it is within
/// [`ROTATION_KEPT_EXACTLY_TOLERANCE`], replaced by the nearest rotation in between.
fn proper_rotation(m: Matrix3<f64>) -> Result<Rotation3<f64>, CalibrationProblem> {
    let (orthogonality_error, determinant_error) = rotation_deviation(&m);
    let within =
        |tolerance: f64| orthogonality_error <= tolerance && determinant_error <= tolerance;
    if !within(ROTATION_TOLERANCE) {
        return Err(CalibrationProblem::NotARotation {
            orthogonality_error,
            determinant: m.determinant(),
            tolerance: ROTATION_TOLERANCE,
        });
    }
    if within(ROTATION_KEPT_EXACTLY_TOLERANCE) {
        return Ok(Rotation3::from_matrix_unchecked(m));
    }
    Ok(Rotation3::from_matrix_unchecked(
        nearest_rotation(&m).unwrap_or(m),
    ))
}

/// `|det h| / |h|³`, Frobenius norm: how far from singular `h` is, whatever its scale.
fn relative_determinant(h: &Matrix3<f64>) -> f64 {
    let norm = h.norm();
    h.determinant().abs() / (norm * norm * norm)
}

// ---------------------------------------------------------------------------------------------
// TOML: the files' raw shapes, with spans for messages.

type SpannedFloats = Spanned<Vec<Spanned<f64>>>;
type SpannedMatrix = Spanned<Vec<Spanned<Vec<Spanned<f64>>>>>;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraFile {
    camera_id: Spanned<String>,
    width_px: Spanned<u32>,
    height_px: Spanned<u32>,
    intrinsics: IntrinsicsTable,
    distortion: DistortionTable,
    quality: QualityTable,
    yard_from_camera: Option<PlatePoseTable>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct IntrinsicsTable {
    fx_px: Spanned<f64>,
    fy_px: Spanned<f64>,
    cx_px: Spanned<f64>,
    cy_px: Spanned<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct DistortionTable {
    model: Spanned<String>,
    k1: Option<Spanned<f64>>,
    k2: Option<Spanned<f64>>,
    p1: Option<Spanned<f64>>,
    p2: Option<Spanned<f64>>,
    k3: Option<Spanned<f64>>,
    k4: Option<Spanned<f64>>,
    k5: Option<Spanned<f64>>,
    k6: Option<Spanned<f64>>,
}

impl DistortionTable {
    fn coefficient(&self, name: &str) -> Option<&Spanned<f64>> {
        match name {
            "k1" => self.k1.as_ref(),
            "k2" => self.k2.as_ref(),
            "p1" => self.p1.as_ref(),
            "p2" => self.p2.as_ref(),
            "k3" => self.k3.as_ref(),
            "k4" => self.k4.as_ref(),
            "k5" => self.k5.as_ref(),
            "k6" => self.k6.as_ref(),
            _ => None,
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct QualityTable {
    rms_px: Spanned<f64>,
    images_used: Spanned<u32>,
    per_image_rms_px: SpannedFloats,
    board_inner_corners: Spanned<Vec<Spanned<u32>>>,
    square_mm: Spanned<f64>,
    source: Option<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PlatePoseTable {
    translation_mm: SpannedFloats,
    rotation: SpannedMatrix,
    fit_rms_px: Option<Spanned<f64>>,
    fit_rms_mm: Option<Spanned<f64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct StereoFile {
    left_camera_id: Spanned<String>,
    right_camera_id: Spanned<String>,
    rms_px: Spanned<f64>,
    epipolar_rms_px: Spanned<f64>,
    pairs_used: Spanned<u32>,
    right_from_left: RigidTable,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RigidTable {
    translation_mm: SpannedFloats,
    rotation: SpannedMatrix,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct StitchFile {
    from: Spanned<String>,
    to: Spanned<String>,
    inliers: Spanned<u32>,
    matches: Spanned<u32>,
    rms_px: Spanned<f64>,
    h: SpannedMatrix,
    panorama: PanoramaTable,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PanoramaTable {
    mm_per_px: Option<Spanned<f64>>,
    origin_mm: SpannedFloats,
    width_px: Spanned<u32>,
    height_px: Spanned<u32>,
    plane_z_mm: Spanned<f64>,
}

/// The fields of one TOML table, to turn values into checked ones with located errors.
#[derive(Clone, Copy)]
struct Table<'a> {
    source: SourceText<'a>,
    /// The table as messages name it, e.g. `[intrinsics]`; empty at the top level.
    element: &'static str,
}

type Check = fn(&'static str, f64) -> Result<f64, BadValue>;

impl<'a> Table<'a> {
    fn new(source: SourceText<'a>, element: &'static str) -> Self {
        Self { source, element }
    }

    fn fail(
        &self,
        span: &Range<usize>,
        problem: impl Into<CalibrationProblem>,
    ) -> CalibrationFileError {
        self.source.error(span, self.element, problem.into())
    }

    fn number(
        &self,
        field: &'static str,
        value: &Spanned<f64>,
        check: Check,
    ) -> Result<f64, CalibrationFileError> {
        check(field, *value.get_ref()).map_err(|e| self.fail(&value.span(), e))
    }

    fn optional_number(
        &self,
        field: &'static str,
        value: Option<&Spanned<f64>>,
        check: Check,
    ) -> Result<Option<f64>, CalibrationFileError> {
        value.map(|v| self.number(field, v, check)).transpose()
    }

    /// A count that must be positive.
    fn count(
        &self,
        field: &'static str,
        value: &Spanned<u32>,
    ) -> Result<u32, CalibrationFileError> {
        let count = *value.get_ref();
        BadValue::positive(field, f64::from(count)).map_err(|e| self.fail(&value.span(), e))?;
        Ok(count)
    }

    fn camera_id(&self, value: &Spanned<String>) -> Result<String, CalibrationFileError> {
        let id = value.get_ref();
        if !is_valid_camera_id(id) {
            return Err(self.fail(
                &value.span(),
                CalibrationProblem::BadCameraId {
                    id: id.clone(),
                    max_len: MAX_CAMERA_ID_LEN,
                },
            ));
        }
        Ok(id.clone())
    }

    fn length<T>(
        &self,
        field: &'static str,
        values: &Spanned<Vec<T>>,
        expected: usize,
    ) -> Result<(), CalibrationFileError> {
        let found = values.get_ref().len();
        if found != expected {
            return Err(self.fail(
                &values.span(),
                CalibrationProblem::WrongLength {
                    field,
                    found,
                    expected,
                },
            ));
        }
        Ok(())
    }

    /// Exactly `N` finite numbers.
    fn floats<const N: usize>(
        &self,
        field: &'static str,
        values: &SpannedFloats,
    ) -> Result<[f64; N], CalibrationFileError> {
        self.length(field, values, N)?;
        let mut out = [0.0; N];
        for (slot, value) in out.iter_mut().zip(values.get_ref()) {
            *slot = self.number(field, value, BadValue::finite)?;
        }
        Ok(out)
    }

    /// A 3×3 matrix of finite numbers, row-major.
    fn matrix3(
        &self,
        field: &'static str,
        rows: &SpannedMatrix,
    ) -> Result<Matrix3<f64>, CalibrationFileError> {
        self.length(field, rows, 3)?;
        let mut m = Matrix3::zeros();
        for (r, row) in rows.get_ref().iter().enumerate() {
            self.length(field, row, 3)?;
            for (c, value) in row.get_ref().iter().enumerate() {
                m[(r, c)] = self.number(field, value, BadValue::finite)?;
            }
        }
        Ok(m)
    }

    /// `translation_mm` and `rotation` as `b_from_a`.
    fn rigid(
        &self,
        translation_mm: &SpannedFloats,
        rotation: &SpannedMatrix,
    ) -> Result<IsometryMatrix3<f64>, CalibrationFileError> {
        let [x_mm, y_mm, z_mm] = self.floats::<3>("translation_mm", translation_mm)?;
        let m = self.matrix3("rotation", rotation)?;
        let rotation = proper_rotation(m).map_err(|e| self.fail(&rotation.span(), e))?;
        Ok(IsometryMatrix3::from_parts(
            nalgebra::Translation3::new(x_mm, y_mm, z_mm),
            rotation,
        ))
    }
}

fn parse_toml<T: serde::de::DeserializeOwned>(
    source: &SourceText<'_>,
) -> Result<T, CalibrationFileError> {
    source.parse_toml(|message| CalibrationProblem::Syntax { message })
}

impl IntrinsicsTable {
    fn parse(
        &self,
        table: Table<'_>,
        width_px: u32,
        height_px: u32,
    ) -> Result<Intrinsics, CalibrationFileError> {
        let intrinsics = Intrinsics {
            fx_px: *self.fx_px.get_ref(),
            fy_px: *self.fy_px.get_ref(),
            cx_px: *self.cx_px.get_ref(),
            cy_px: *self.cy_px.get_ref(),
            width_px,
            height_px,
        };
        check_intrinsics(&intrinsics).map_err(|(field, problem)| {
            let span = match field {
                IntrinsicsField::Fx => self.fx_px.span(),
                IntrinsicsField::Fy => self.fy_px.span(),
                IntrinsicsField::Cx => self.cx_px.span(),
                IntrinsicsField::Cy => self.cy_px.span(),
            };
            table.fail(&span, problem)
        })?;
        Ok(intrinsics)
    }
}

impl DistortionTable {
    fn parse(&self, table: Table<'_>) -> Result<Distortion, CalibrationFileError> {
        let model_name = self.model.get_ref();
        let model = DistortionModel::from_name(model_name).ok_or_else(|| {
            table.fail(
                &self.model.span(),
                CalibrationProblem::UnknownDistortionModel {
                    found: model_name.clone(),
                },
            )
        })?;
        let names = model.coefficient_names();
        for name in DISTORTION_COEFFICIENT_NAMES {
            if let Some(value) = self.coefficient(name)
                && !names.contains(&name)
            {
                return Err(table.fail(
                    &value.span(),
                    CalibrationProblem::UnexpectedCoefficient {
                        model: model.name(),
                        coefficient: name,
                    },
                ));
            }
        }
        let coefficient = |name: &'static str| {
            let value = self.coefficient(name).ok_or_else(|| {
                table.fail(
                    &self.model.span(),
                    CalibrationProblem::MissingCoefficient {
                        model: model.name(),
                        coefficient: name,
                    },
                )
            })?;
            table.number(name, value, BadValue::finite)
        };
        Ok(match model {
            DistortionModel::None => Distortion::None,
            DistortionModel::BrownConrady => Distortion::BrownConrady {
                k1: coefficient("k1")?,
                k2: coefficient("k2")?,
                p1: coefficient("p1")?,
                p2: coefficient("p2")?,
                k3: coefficient("k3")?,
            },
            DistortionModel::Rational => Distortion::Rational {
                k1: coefficient("k1")?,
                k2: coefficient("k2")?,
                p1: coefficient("p1")?,
                p2: coefficient("p2")?,
                k3: coefficient("k3")?,
                k4: coefficient("k4")?,
                k5: coefficient("k5")?,
                k6: coefficient("k6")?,
            },
            DistortionModel::KannalaBrandt => Distortion::KannalaBrandt {
                k1: coefficient("k1")?,
                k2: coefficient("k2")?,
                k3: coefficient("k3")?,
                k4: coefficient("k4")?,
            },
        })
    }
}

impl QualityTable {
    fn parse(self, table: Table<'_>) -> Result<CalibrationQuality, CalibrationFileError> {
        let rms_px = table.number("rms_px", &self.rms_px, BadValue::non_negative)?;
        // 0 when the images are not known: a calibration imported from OpenCV or MATLAB.
        let images_used = *self.images_used.get_ref();
        let per_image_rms_px = self
            .per_image_rms_px
            .get_ref()
            .iter()
            .map(|v| table.number("per_image_rms_px", v, BadValue::non_negative))
            .collect::<Result<Vec<f64>, _>>()?;
        if per_image_rms_px.len() != images_used as usize {
            return Err(table.fail(
                &self.per_image_rms_px.span(),
                CalibrationProblem::PerImageCountMismatch {
                    found: per_image_rms_px.len(),
                    images_used,
                },
            ));
        }
        table.length("board_inner_corners", &self.board_inner_corners, 2)?;
        let mut board_inner_corners = [0; 2];
        for (slot, value) in board_inner_corners
            .iter_mut()
            .zip(self.board_inner_corners.get_ref())
        {
            *slot = table.count("board_inner_corners", value)?;
        }
        Ok(CalibrationQuality {
            rms_px,
            images_used,
            per_image_rms_px,
            board_inner_corners,
            square_mm: table.number("square_mm", &self.square_mm, BadValue::positive)?,
            source: self.source,
        })
    }
}

impl PlatePoseTable {
    fn parse(&self, table: Table<'_>) -> Result<PlatePose, CalibrationFileError> {
        Ok(PlatePose {
            yard_from_camera: table.rigid(&self.translation_mm, &self.rotation)?,
            fit_rms_px: table.optional_number(
                "fit_rms_px",
                self.fit_rms_px.as_ref(),
                BadValue::non_negative,
            )?,
            fit_rms_mm: table.optional_number(
                "fit_rms_mm",
                self.fit_rms_mm.as_ref(),
                BadValue::non_negative,
            )?,
        })
    }
}

// ---------------------------------------------------------------------------------------------
// TOML: writing.

/// A TOML float that parses back to the same `f64`; TOML's `nan`/`inf` for the others, which
/// the readers then refuse with a clear message.
struct TomlFloat(f64);

impl fmt::Display for TomlFloat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let v = self.0;
        if v.is_nan() {
            f.write_str("nan")
        } else if v.is_infinite() {
            f.write_str(if v > 0.0 { "inf" } else { "-inf" })
        } else {
            // `{:?}` always has a point or an exponent (`1.0`, `1e16`), so TOML reads a float.
            write!(f, "{v:?}")
        }
    }
}

/// A TOML basic string.
fn toml_string(value: &str) -> String {
    let mut out = String::with_capacity(value.len() + 2);
    out.push('"');
    for c in value.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\t' => out.push_str("\\t"),
            '\r' => out.push_str("\\r"),
            c if c.is_control() => {
                let _ = write!(out, "\\u{:04X}", u32::from(c));
            }
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// A TOML document being written line by line.
#[derive(Default)]
struct TomlText {
    text: String,
}

impl TomlText {
    fn line(&mut self, line: fmt::Arguments<'_>) {
        // Writing to a `String` does not fail.
        let _ = self.text.write_fmt(line);
        self.text.push('\n');
    }

    fn comment(&mut self, comment: &str) {
        self.line(format_args!("# {comment}"));
    }

    fn table(&mut self, name: &str) {
        self.line(format_args!("\n[{name}]"));
    }

    fn string(&mut self, key: &str, value: &str) {
        self.line(format_args!("{key} = {}", toml_string(value)));
    }

    fn float(&mut self, key: &str, value: f64) {
        self.line(format_args!("{key} = {}", TomlFloat(value)));
    }

    fn integer(&mut self, key: &str, value: u32) {
        self.line(format_args!("{key} = {value}"));
    }

    fn floats(&mut self, key: &str, values: &[f64]) {
        let joined = |values: &[f64]| {
            values
                .iter()
                .map(|&v| TomlFloat(v).to_string())
                .collect::<Vec<_>>()
                .join(", ")
        };
        if values.len() <= TOML_FLOATS_PER_LINE {
            self.line(format_args!("{key} = [{}]", joined(values)));
        } else {
            self.line(format_args!("{key} = ["));
            for chunk in values.chunks(TOML_FLOATS_PER_LINE) {
                self.line(format_args!("    {},", joined(chunk)));
            }
            self.line(format_args!("]"));
        }
    }

    fn matrix(&mut self, key: &str, m: &Matrix3<f64>) {
        self.line(format_args!("{key} = ["));
        for r in 0..3 {
            self.line(format_args!(
                "    [{}, {}, {}],",
                TomlFloat(m[(r, 0)]),
                TomlFloat(m[(r, 1)]),
                TomlFloat(m[(r, 2)])
            ));
        }
        self.line(format_args!("]"));
    }

    fn rigid(&mut self, transform: &IsometryMatrix3<f64>) {
        let t = &transform.translation.vector;
        self.floats("translation_mm", &[t.x, t.y, t.z]);
        self.matrix("rotation", transform.rotation.matrix());
    }
}

// ---------------------------------------------------------------------------------------------
// The three TOML files.

impl CameraCalibration {
    /// The file's name in `calibration/`: `<camera-id>.toml`.
    #[must_use]
    pub fn file_name(&self) -> String {
        format!("{}.toml", self.camera_id)
    }

    /// The calibration as `calibration/<camera-id>.toml`: a comment header stating the
    /// conventions, then the tables. `from_toml_str(to_toml_string(c)) == c` exactly.
    #[must_use]
    pub fn to_toml_string(&self) -> String {
        let mut out = TomlText::default();
        out.comment("yardmaster camera calibration, calibration/<camera-id>.toml");
        out.comment("(docs/calibration-format.md).");
        out.comment(
            "Pixels are OpenCV's: (0, 0) is the centre of the top-left pixel, u right, v down;",
        );
        out.comment("K = [[fx_px, 0, cx_px], [0, fy_px, cy_px], [0, 0, 1]]. Distortion: OpenCV's");
        out.comment(
            "formulas and coefficients for the model named. Camera frame: x right, y down,",
        );
        out.comment(
            "z forward along the optical axis, mm. [yard_from_camera] maps camera-frame mm",
        );
        out.comment(
            "to yard mm: p_yard = rotation · p_camera + translation_mm; rotation row-major.",
        );
        out.line(format_args!(""));
        let intrinsics = &self.camera.intrinsics;
        out.string("camera_id", &self.camera_id);
        out.integer("width_px", intrinsics.width_px);
        out.integer("height_px", intrinsics.height_px);

        out.table("intrinsics");
        out.float("fx_px", intrinsics.fx_px);
        out.float("fy_px", intrinsics.fy_px);
        out.float("cx_px", intrinsics.cx_px);
        out.float("cy_px", intrinsics.cy_px);

        out.table("distortion");
        let model = self.camera.distortion.model();
        out.string("model", model.name());
        for (name, value) in model
            .coefficient_names()
            .iter()
            .zip(Distortion::coefficients(&self.camera.distortion))
        {
            out.float(name, value);
        }

        let quality = &self.quality;
        out.table("quality");
        out.float("rms_px", quality.rms_px);
        out.integer("images_used", quality.images_used);
        out.floats("per_image_rms_px", &quality.per_image_rms_px);
        let [per_row, per_column] = quality.board_inner_corners;
        out.line(format_args!(
            "board_inner_corners = [{per_row}, {per_column}]"
        ));
        out.float("square_mm", quality.square_mm);
        if let Some(source) = &quality.source {
            out.string("source", source);
        }

        if let Some(plate_pose) = &self.plate_pose {
            out.table("yard_from_camera");
            out.rigid(&plate_pose.yard_from_camera);
            if let Some(rms_px) = plate_pose.fit_rms_px {
                out.float("fit_rms_px", rms_px);
            }
            if let Some(rms_mm) = plate_pose.fit_rms_mm {
                out.float("fit_rms_mm", rms_mm);
            }
        }
        out.text
    }

    /// Reads a camera calibration file; `file` names it in messages.
    ///
    /// # Errors
    ///
    /// A [`CalibrationFileError`] at the line at fault: TOML syntax, missing or unknown keys and
    /// wrong types ([`CalibrationProblem::Syntax`]); a bad camera id; a non-positive size, focal
    /// length, count or square; a principal point outside the image; an unknown distortion model,
    /// or coefficients missing from or foreign to it; a non-finite or negative error; arrays of
    /// the wrong length; `per_image_rms_px` not of `images_used` entries; a rotation that is not
    /// one.
    pub fn from_toml_str(file: &str, text: &str) -> Result<Self, CalibrationFileError> {
        let source = SourceText::new(file, text);
        let raw: CameraFile = parse_toml(&source)?;
        let top = Table::new(source, "");
        let camera_id = top.camera_id(&raw.camera_id)?;
        let width_px = top.count("width_px", &raw.width_px)?;
        let height_px = top.count("height_px", &raw.height_px)?;
        let intrinsics =
            raw.intrinsics
                .parse(Table::new(source, "[intrinsics]"), width_px, height_px)?;
        let distortion = raw.distortion.parse(Table::new(source, "[distortion]"))?;
        let quality = raw.quality.parse(Table::new(source, "[quality]"))?;
        let plate_pose = raw
            .yard_from_camera
            .map(|t| t.parse(Table::new(source, "[yard_from_camera]")))
            .transpose()?;
        Ok(Self {
            camera_id,
            camera: CameraModel {
                intrinsics,
                distortion,
            },
            quality,
            plate_pose,
        })
    }
}

impl StereoCalibration {
    /// The pair as `calibration/stereo.toml`. `from_toml_str(to_toml_string(s)) == s` exactly.
    #[must_use]
    pub fn to_toml_string(&self) -> String {
        let mut out = TomlText::default();
        out.comment("yardmaster stereo calibration, calibration/stereo.toml");
        out.comment("(docs/calibration-format.md).");
        out.comment(
            "[right_from_left] maps left-camera mm to right-camera mm (OpenCV stereoCalibrate's",
        );
        out.comment("R and T, T in mm): p_right = rotation · p_left + translation_mm; rotation");
        out.comment("row-major. Camera frames: x right, y down, z forward along the optical axis.");
        out.line(format_args!(""));
        out.string("left_camera_id", &self.left_camera_id);
        out.string("right_camera_id", &self.right_camera_id);
        out.float("rms_px", self.rms_px);
        out.float("epipolar_rms_px", self.epipolar_rms_px);
        out.integer("pairs_used", self.pairs_used);
        out.table("right_from_left");
        out.rigid(&self.right_from_left);
        out.text
    }

    /// Reads a stereo calibration file; `file` names it in messages.
    ///
    /// # Errors
    ///
    /// As [`CameraCalibration::from_toml_str`], and [`CalibrationProblem::SameCamera`] when left
    /// and right are one camera.
    pub fn from_toml_str(file: &str, text: &str) -> Result<Self, CalibrationFileError> {
        let source = SourceText::new(file, text);
        let raw: StereoFile = parse_toml(&source)?;
        let top = Table::new(source, "");
        let left_camera_id = top.camera_id(&raw.left_camera_id)?;
        let right_camera_id = top.camera_id(&raw.right_camera_id)?;
        if left_camera_id == right_camera_id {
            return Err(top.fail(
                &raw.right_camera_id.span(),
                CalibrationProblem::SameCamera {
                    id: right_camera_id,
                },
            ));
        }
        let rms_px = top.number("rms_px", &raw.rms_px, BadValue::non_negative)?;
        let epipolar_rms_px = top.number(
            "epipolar_rms_px",
            &raw.epipolar_rms_px,
            BadValue::non_negative,
        )?;
        let pairs_used = top.count("pairs_used", &raw.pairs_used)?;
        let right_from_left = Table::new(source, "[right_from_left]").rigid(
            &raw.right_from_left.translation_mm,
            &raw.right_from_left.rotation,
        )?;
        Ok(Self {
            left_camera_id,
            right_camera_id,
            right_from_left,
            rms_px,
            epipolar_rms_px,
            pairs_used,
        })
    }
}

impl StitchCalibration {
    /// The stitch as `calibration/stitch.toml`. `from_toml_str(to_toml_string(s)) == s` exactly.
    #[must_use]
    pub fn to_toml_string(&self) -> String {
        let mut out = TomlText::default();
        out.comment("yardmaster stitch calibration, calibration/stitch.toml");
        out.comment("(docs/calibration-format.md).");
        out.comment(
            "h maps UNDISTORTED pixels of `from` (its image undistorted with its own K) to",
        );
        out.comment(
            "undistorted pixels of `to`: [u_to, v_to, 1] ~ h · [u_from, v_from, 1]; row-major.",
        );
        out.comment(
            "Pixels are OpenCV's: (0, 0) is the centre of the top-left pixel, u right, v down.",
        );
        out.comment("[panorama]: a top view of the plane z = plane_z_mm; pixel [u, v] is yard");
        out.comment("[origin_mm[0] + u · mm_per_px, origin_mm[1] − v · mm_per_px].");
        out.line(format_args!(""));
        out.string("from", &self.from_camera_id);
        out.string("to", &self.to_camera_id);
        out.integer("inliers", self.inliers);
        out.integer("matches", self.matches);
        out.float("rms_px", self.rms_px);
        out.matrix("h", &self.to_from_from);
        let panorama = &self.panorama;
        out.table("panorama");
        out.float("mm_per_px", panorama.mm_per_px);
        out.floats("origin_mm", &panorama.origin_mm);
        out.integer("width_px", panorama.width_px);
        out.integer("height_px", panorama.height_px);
        out.float("plane_z_mm", panorama.plane_z_mm);
        out.text
    }

    /// Reads a stitch calibration file; `file` names it in messages.
    ///
    /// # Errors
    ///
    /// As [`CameraCalibration::from_toml_str`], and [`CalibrationProblem::SameCamera`],
    /// [`CalibrationProblem::InliersExceedMatches`], [`CalibrationProblem::TooFewInliers`] and
    /// [`CalibrationProblem::SingularHomography`].
    pub fn from_toml_str(file: &str, text: &str) -> Result<Self, CalibrationFileError> {
        let source = SourceText::new(file, text);
        let raw: StitchFile = parse_toml(&source)?;
        let top = Table::new(source, "");
        let from_camera_id = top.camera_id(&raw.from)?;
        let to_camera_id = top.camera_id(&raw.to)?;
        if from_camera_id == to_camera_id {
            return Err(top.fail(
                &raw.to.span(),
                CalibrationProblem::SameCamera { id: to_camera_id },
            ));
        }
        let (inliers, matches) = (*raw.inliers.get_ref(), *raw.matches.get_ref());
        if inliers < MIN_HOMOGRAPHY_INLIERS {
            return Err(top.fail(
                &raw.inliers.span(),
                CalibrationProblem::TooFewInliers {
                    inliers,
                    min: MIN_HOMOGRAPHY_INLIERS,
                },
            ));
        }
        if inliers > matches {
            return Err(top.fail(
                &raw.matches.span(),
                CalibrationProblem::InliersExceedMatches { inliers, matches },
            ));
        }
        let rms_px = top.number("rms_px", &raw.rms_px, BadValue::non_negative)?;
        let to_from_from = top.matrix3("h", &raw.h)?;
        let relative_determinant = relative_determinant(&to_from_from);
        // A NaN (from an overflowing norm) is refused too.
        if relative_determinant.is_nan()
            || relative_determinant < HOMOGRAPHY_MIN_RELATIVE_DETERMINANT
        {
            return Err(top.fail(
                &raw.h.span(),
                CalibrationProblem::SingularHomography {
                    relative_determinant,
                    min: HOMOGRAPHY_MIN_RELATIVE_DETERMINANT,
                },
            ));
        }
        let table = Table::new(source, "[panorama]");
        let raw_panorama = &raw.panorama;
        let mm_per_px = table
            .optional_number(
                "mm_per_px",
                raw_panorama.mm_per_px.as_ref(),
                BadValue::positive,
            )?
            .unwrap_or(DEFAULT_MM_PER_PX);
        let panorama = Panorama {
            mm_per_px,
            origin_mm: table.floats::<2>("origin_mm", &raw_panorama.origin_mm)?,
            width_px: table.count("width_px", &raw_panorama.width_px)?,
            height_px: table.count("height_px", &raw_panorama.height_px)?,
            plane_z_mm: table.number("plane_z_mm", &raw_panorama.plane_z_mm, BadValue::finite)?,
        };
        Ok(Self {
            from_camera_id,
            to_camera_id,
            to_from_from,
            inliers,
            matches,
            rms_px,
            panorama,
        })
    }
}

// ---------------------------------------------------------------------------------------------
// OpenCV FileStorage YAML: a sans-IO parser for the subset OpenCV writes.

/// One non-blank line of the document, comment stripped.
#[derive(Clone, Copy, Debug)]
struct YamlLine<'a> {
    /// 1-based.
    number: usize,
    /// Leading spaces.
    indent: usize,
    /// The line after its indentation, not empty.
    text: &'a str,
}

#[derive(Clone, Debug, PartialEq)]
struct YamlNode {
    /// 1-based line where the node starts.
    line: usize,
    /// E.g. `!!opencv-matrix`.
    tag: Option<String>,
    value: YamlValue,
}

#[derive(Clone, Debug, PartialEq)]
enum YamlValue {
    Null,
    /// A scalar's text; `quoted` for quoted and block scalars, which are strings.
    Scalar {
        text: String,
        quoted: bool,
    },
    Seq(Vec<YamlNode>),
    Map(Vec<YamlEntry>),
}

#[derive(Clone, Debug, PartialEq)]
struct YamlEntry {
    key: String,
    line: usize,
    node: YamlNode,
}

impl YamlValue {
    /// What the value is, for messages.
    fn describe(&self) -> String {
        match self {
            Self::Null => "nothing".to_owned(),
            Self::Scalar {
                text,
                quoted: false,
            } => text.clone(),
            Self::Scalar { text, quoted: true } => format!("{text:?}"),
            Self::Seq(_) => "a sequence".to_owned(),
            Self::Map(_) => "a mapping".to_owned(),
        }
    }
}

fn yaml_error(
    file: &str,
    line: usize,
    element: &str,
    problem: CalibrationProblem,
) -> CalibrationFileError {
    FileError {
        file: file.to_owned(),
        line,
        element: element.to_owned(),
        problem,
    }
}

/// `line` up to a comment (`#` at the start or after white space, outside quotes), trimmed at
/// the end.
fn strip_comment(line: &str) -> &str {
    let mut quote: Option<char> = None;
    let mut escaped = false;
    let mut previous: Option<char> = None;
    let mut previous_significant: Option<char> = None;
    let mut chars = line.char_indices().peekable();
    while let Some((index, c)) = chars.next() {
        match quote {
            Some('"') => {
                if escaped {
                    escaped = false;
                } else if c == '\\' {
                    escaped = true;
                } else if c == '"' {
                    quote = None;
                }
            }
            Some(_) => {
                if c == '\'' {
                    if chars.peek().map(|&(_, next)| next) == Some('\'') {
                        chars.next();
                    } else {
                        quote = None;
                    }
                }
            }
            None => {
                if c == '#' && previous.is_none_or(char::is_whitespace) {
                    return line[..index].trim_end();
                }
                // A quote opens a string only where a value can start.
                if (c == '"' || c == '\'')
                    && matches!(
                        previous_significant,
                        None | Some(':' | '-' | '[' | '{' | ',' | '?')
                    )
                {
                    quote = Some(c);
                }
            }
        }
        previous = Some(c);
        if !c.is_whitespace() {
            previous_significant = Some(c);
        }
    }
    line.trim_end()
}

fn is_seq_item(text: &str) -> bool {
    text == "-" || text.starts_with("- ") || text.starts_with("-\t")
}

/// `key: rest` of a block mapping line (plain keys only).
fn split_key(text: &str) -> Option<(&str, &str)> {
    if is_seq_item(text)
        || text.starts_with([
            '[', '{', '"', '\'', '!', '&', '*', '|', '>', '#', '%', '@', '`', ':',
        ])
    {
        return None;
    }
    let bytes = text.as_bytes();
    for (index, &b) in bytes.iter().enumerate() {
        let separates = bytes
            .get(index + 1)
            .is_none_or(|&next| next == b' ' || next == b'\t');
        if b == b':' && separates {
            let key = text[..index].trim_end();
            return (!key.is_empty()).then(|| (key, text[index + 1..].trim_start()));
        }
    }
    None
}

/// A leading tag (`!!opencv-matrix`) and the text after it.
fn split_tag(text: &str) -> (Option<String>, &str) {
    if !text.starts_with('!') {
        return (None, text);
    }
    let end = text.find([' ', '\t']).unwrap_or(text.len());
    (Some(text[..end].to_owned()), text[end..].trim_start())
}

/// Where a plain scalar inside a flow collection ends.
fn flow_plain_end(text: &str) -> usize {
    let bytes = text.as_bytes();
    for (index, &b) in bytes.iter().enumerate() {
        match b {
            b',' | b'[' | b']' | b'{' | b'}' => return index,
            b':' if bytes
                .get(index + 1)
                .is_none_or(|n| matches!(n, b' ' | b'\t' | b',' | b']' | b'}')) =>
            {
                return index;
            }
            _ => {}
        }
    }
    text.len()
}

/// A quoted scalar at the start of `text`: its value and the text after it.
fn quoted(text: &str) -> Result<(String, &str), &'static str> {
    const UNTERMINATED: &str = "a quoted string that is not closed on its line";
    let mut chars = text.char_indices();
    let Some((_, quote)) = chars.next() else {
        return Err(UNTERMINATED);
    };
    let mut out = String::new();
    if quote == '\'' {
        while let Some((index, c)) = chars.next() {
            if c != '\'' {
                out.push(c);
            } else if text[index + 1..].starts_with('\'') {
                chars.next();
                out.push('\'');
            } else {
                return Ok((out, &text[index + 1..]));
            }
        }
        return Err(UNTERMINATED);
    }
    while let Some((index, c)) = chars.next() {
        match c {
            '"' => return Ok((out, &text[index + 1..])),
            '\\' => {
                let Some((_, escape)) = chars.next() else {
                    break;
                };
                let digits = match escape {
                    'x' => 2,
                    'u' => 4,
                    'U' => 8,
                    _ => 0,
                };
                let unescaped = if digits > 0 {
                    let mut code = 0_u32;
                    for _ in 0..digits {
                        let digit = chars
                            .next()
                            .and_then(|(_, d)| d.to_digit(16))
                            .ok_or("a bad hexadecimal escape in a string")?;
                        code = code * 16 + digit;
                    }
                    char::from_u32(code).ok_or("an escape that is not a character")?
                } else {
                    match escape {
                        'n' => '\n',
                        't' | '\t' => '\t',
                        'r' => '\r',
                        '0' => '\0',
                        'a' => '\u{7}',
                        'b' => '\u{8}',
                        'e' => '\u{1b}',
                        'f' => '\u{c}',
                        'v' => '\u{b}',
                        '\\' | '"' | '/' | ' ' => escape,
                        _ => return Err("an unknown escape in a string"),
                    }
                };
                out.push(unescaped);
            }
            c => out.push(c),
        }
    }
    Err(UNTERMINATED)
}

/// The document's lines, directives and the `---` marker dropped, ending at `...`.
fn yaml_lines<'a>(file: &str, text: &'a str) -> Result<Vec<YamlLine<'a>>, CalibrationFileError> {
    let syntax = |line: usize, message: &str| {
        yaml_error(
            file,
            line,
            "",
            CalibrationProblem::YamlSyntax {
                message: message.to_owned(),
            },
        )
    };
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut lines = Vec::new();
    let mut in_document = false;
    for (index, raw) in text.lines().enumerate() {
        let number = index + 1;
        let content = strip_comment(raw);
        let body = content.trim_start_matches(' ');
        if body.is_empty() {
            continue;
        }
        if body.starts_with('\t') {
            return Err(syntax(
                number,
                "a tab in the indentation (YAML indents with spaces)",
            ));
        }
        let indent = content.len() - body.len();
        if indent == 0 {
            if body.starts_with('%') {
                if in_document {
                    return Err(syntax(number, "a directive inside the document"));
                }
                continue;
            }
            if body == "---" {
                if in_document {
                    return Err(syntax(number, "a second document (one is read)"));
                }
                in_document = true;
                continue;
            }
            if body == "..." {
                break;
            }
        }
        in_document = true;
        lines.push(YamlLine {
            number,
            indent,
            text: body,
        });
    }
    Ok(lines)
}

/// The remaining text of the flow collection being read, and its line.
struct FlowCursor<'a> {
    text: &'a str,
    line: usize,
}

/// A recursive-descent parser over the document's lines.
struct YamlParser<'a> {
    file: &'a str,
    lines: Vec<YamlLine<'a>>,
    /// The next line to read.
    next: usize,
}

impl<'a> YamlParser<'a> {
    fn error(&self, line: usize, message: &str) -> CalibrationFileError {
        yaml_error(
            self.file,
            line,
            "",
            CalibrationProblem::YamlSyntax {
                message: message.to_owned(),
            },
        )
    }

    fn check_depth(&self, depth: usize, line: usize) -> Result<(), CalibrationFileError> {
        if depth > MAX_YAML_DEPTH {
            return Err(yaml_error(
                self.file,
                line,
                "",
                CalibrationProblem::TooDeep {
                    max_depth: MAX_YAML_DEPTH,
                },
            ));
        }
        Ok(())
    }

    /// The top-level mapping.
    fn document(mut self) -> Result<Vec<YamlEntry>, CalibrationFileError> {
        let Some(&first) = self.lines.first() else {
            return Ok(Vec::new());
        };
        if split_key(first.text).is_none() {
            return Err(self.error(
                first.number,
                "the document must be a mapping of keys to values",
            ));
        }
        let entries = self.block_map(first.indent, 0)?;
        match self.lines.get(self.next) {
            Some(line) => Err(self.error(line.number, "unexpected indentation")),
            None => Ok(entries),
        }
    }

    fn block_map(
        &mut self,
        indent: usize,
        depth: usize,
    ) -> Result<Vec<YamlEntry>, CalibrationFileError> {
        let mut entries = Vec::new();
        while let Some(&line) = self.lines.get(self.next) {
            if line.indent < indent {
                break;
            }
            self.check_depth(depth, line.number)?;
            if line.indent > indent {
                return Err(self.error(line.number, "unexpected indentation"));
            }
            let Some((key, rest)) = split_key(line.text) else {
                return Err(self.error(line.number, "expected `key: value`"));
            };
            self.next += 1;
            let node = self.value(rest, line.number, indent, true, depth + 1)?;
            entries.push(YamlEntry {
                key: key.to_owned(),
                line: line.number,
                node,
            });
        }
        Ok(entries)
    }

    fn block_seq(
        &mut self,
        indent: usize,
        depth: usize,
    ) -> Result<Vec<YamlNode>, CalibrationFileError> {
        let mut items = Vec::new();
        while let Some(&line) = self.lines.get(self.next) {
            if line.indent < indent || (line.indent == indent && !is_seq_item(line.text)) {
                break;
            }
            self.check_depth(depth, line.number)?;
            if line.indent > indent {
                return Err(self.error(line.number, "unexpected indentation"));
            }
            let rest = line.text[1..].trim_start();
            if is_seq_item(rest) || split_key(rest).is_some() {
                // `- key: value` or `- - item`: the rest of the line opens a block at its column.
                let inner_indent = indent + (line.text.len() - rest.len());
                if let Some(slot) = self.lines.get_mut(self.next) {
                    *slot = YamlLine {
                        number: line.number,
                        indent: inner_indent,
                        text: rest,
                    };
                }
                let value = if is_seq_item(rest) {
                    YamlValue::Seq(self.block_seq(inner_indent, depth + 1)?)
                } else {
                    YamlValue::Map(self.block_map(inner_indent, depth + 1)?)
                };
                items.push(YamlNode {
                    line: line.number,
                    tag: None,
                    value,
                });
            } else {
                self.next += 1;
                items.push(self.value(rest, line.number, indent, false, depth + 1)?);
            }
        }
        Ok(items)
    }

    /// The value after `key:` (`in_map`) or `- ` on line `number`, whose parent block lies at
    /// `indent`.
    fn value(
        &mut self,
        rest: &'a str,
        number: usize,
        indent: usize,
        in_map: bool,
        depth: usize,
    ) -> Result<YamlNode, CalibrationFileError> {
        self.check_depth(depth, number)?;
        let (tag, rest) = split_tag(rest);
        let value = if rest.is_empty() {
            match self.lines.get(self.next).copied() {
                Some(next) if next.indent > indent => {
                    if is_seq_item(next.text) {
                        YamlValue::Seq(self.block_seq(next.indent, depth + 1)?)
                    } else if split_key(next.text).is_some() {
                        YamlValue::Map(self.block_map(next.indent, depth + 1)?)
                    } else {
                        // The value itself starts on the next line.
                        self.next += 1;
                        self.value(next.text, next.number, indent, false, depth + 1)?
                            .value
                    }
                }
                Some(next) if in_map && next.indent == indent && is_seq_item(next.text) => {
                    YamlValue::Seq(self.block_seq(indent, depth + 1)?)
                }
                _ => YamlValue::Null,
            }
        } else if rest.starts_with(['[', '{']) {
            let mut cursor = FlowCursor {
                text: rest,
                line: number,
            };
            let node = self.flow_node(&mut cursor, depth + 1)?;
            if !cursor.text.trim().is_empty() {
                return Err(self.error(cursor.line, "unexpected text after a flow collection"));
            }
            node.value
        } else if rest.starts_with(['"', '\'']) {
            let (text, after) = quoted(rest).map_err(|message| self.error(number, message))?;
            if !after.trim().is_empty() {
                return Err(self.error(number, "unexpected text after a quoted string"));
            }
            YamlValue::Scalar { text, quoted: true }
        } else if rest.starts_with(['|', '>']) {
            YamlValue::Scalar {
                text: self.block_scalar(indent),
                quoted: true,
            }
        } else {
            YamlValue::Scalar {
                text: rest.to_owned(),
                quoted: false,
            }
        };
        Ok(YamlNode {
            line: number,
            tag,
            value,
        })
    }

    /// The lines of a literal or folded block scalar (`|`, `>`), joined by new lines.
    fn block_scalar(&mut self, indent: usize) -> String {
        let mut lines = Vec::new();
        while let Some(line) = self.lines.get(self.next).filter(|l| l.indent > indent) {
            lines.push(line.text);
            self.next += 1;
        }
        lines.join("\n")
    }

    /// Skips white space, continuing on the next lines; `false` at the end of the document.
    fn flow_space(&mut self, cursor: &mut FlowCursor<'a>) -> bool {
        loop {
            cursor.text = cursor.text.trim_start();
            if !cursor.text.is_empty() {
                return true;
            }
            let Some(&next) = self.lines.get(self.next) else {
                return false;
            };
            self.next += 1;
            *cursor = FlowCursor {
                text: next.text,
                line: next.number,
            };
        }
    }

    fn flow_node(
        &mut self,
        cursor: &mut FlowCursor<'a>,
        depth: usize,
    ) -> Result<YamlNode, CalibrationFileError> {
        const END: &str = "the document ends inside a flow collection";
        self.check_depth(depth, cursor.line)?;
        if !self.flow_space(cursor) {
            return Err(self.error(cursor.line, END));
        }
        let line = cursor.line;
        let mut tag = None;
        if cursor.text.starts_with('!') {
            let end = cursor
                .text
                .find([' ', '\t', ',', ']', '}'])
                .unwrap_or(cursor.text.len());
            tag = Some(cursor.text[..end].to_owned());
            cursor.text = &cursor.text[end..];
            if !self.flow_space(cursor) {
                return Err(self.error(cursor.line, END));
            }
        }
        let value = if let Some(after) = cursor.text.strip_prefix('[') {
            cursor.text = after;
            YamlValue::Seq(self.flow_seq(cursor, line, depth)?)
        } else if let Some(after) = cursor.text.strip_prefix('{') {
            cursor.text = after;
            YamlValue::Map(self.flow_map(cursor, line, depth)?)
        } else if cursor.text.starts_with(['"', '\'']) {
            let (text, after) =
                quoted(cursor.text).map_err(|message| self.error(cursor.line, message))?;
            cursor.text = after;
            YamlValue::Scalar { text, quoted: true }
        } else {
            let end = flow_plain_end(cursor.text);
            let text = cursor.text[..end].trim_end();
            if text.is_empty() {
                return Err(self.error(line, "expected a value"));
            }
            cursor.text = &cursor.text[end..];
            YamlValue::Scalar {
                text: text.to_owned(),
                quoted: false,
            }
        };
        Ok(YamlNode { line, tag, value })
    }

    fn flow_seq(
        &mut self,
        cursor: &mut FlowCursor<'a>,
        opened: usize,
        depth: usize,
    ) -> Result<Vec<YamlNode>, CalibrationFileError> {
        const UNCLOSED: &str = "a `[` that is not closed";
        let mut items = Vec::new();
        loop {
            if !self.flow_space(cursor) {
                return Err(self.error(opened, UNCLOSED));
            }
            if let Some(after) = cursor.text.strip_prefix(']') {
                cursor.text = after;
                return Ok(items);
            }
            items.push(self.flow_node(cursor, depth + 1)?);
            if !self.flow_space(cursor) {
                return Err(self.error(opened, UNCLOSED));
            }
            if let Some(after) = cursor.text.strip_prefix(',') {
                cursor.text = after;
            } else if let Some(after) = cursor.text.strip_prefix(']') {
                cursor.text = after;
                return Ok(items);
            } else {
                return Err(self.error(cursor.line, "expected `,` or `]`"));
            }
        }
    }

    fn flow_map(
        &mut self,
        cursor: &mut FlowCursor<'a>,
        opened: usize,
        depth: usize,
    ) -> Result<Vec<YamlEntry>, CalibrationFileError> {
        const UNCLOSED: &str = "a `{` that is not closed";
        let mut entries = Vec::new();
        loop {
            if !self.flow_space(cursor) {
                return Err(self.error(opened, UNCLOSED));
            }
            if let Some(after) = cursor.text.strip_prefix('}') {
                cursor.text = after;
                return Ok(entries);
            }
            let line = cursor.line;
            let key = match self.flow_node(cursor, depth + 1)?.value {
                YamlValue::Scalar { text, .. } => text,
                _ => return Err(self.error(line, "a flow mapping's key must be a scalar")),
            };
            if !self.flow_space(cursor) {
                return Err(self.error(opened, UNCLOSED));
            }
            let mut node = YamlNode {
                line,
                tag: None,
                value: YamlValue::Null,
            };
            if let Some(after) = cursor.text.strip_prefix(':') {
                cursor.text = after;
                if !self.flow_space(cursor) {
                    return Err(self.error(opened, UNCLOSED));
                }
                if !cursor.text.starts_with([',', '}']) {
                    node = self.flow_node(cursor, depth + 1)?;
                }
            }
            entries.push(YamlEntry { key, line, node });
            if !self.flow_space(cursor) {
                return Err(self.error(opened, UNCLOSED));
            }
            if let Some(after) = cursor.text.strip_prefix(',') {
                cursor.text = after;
            } else if let Some(after) = cursor.text.strip_prefix('}') {
                cursor.text = after;
                return Ok(entries);
            } else {
                return Err(self.error(cursor.line, "expected `,` or `}`"));
            }
        }
    }
}

/// Parses the YAML subset into its top-level entries.
fn parse_yaml(file: &str, text: &str) -> Result<Vec<YamlEntry>, CalibrationFileError> {
    YamlParser {
        file,
        lines: yaml_lines(file, text)?,
        next: 0,
    }
    .document()
}

// ---------------------------------------------------------------------------------------------
// OpenCV FileStorage YAML: reading a camera model from the parsed entries.

/// A YAML number as OpenCV writes it: decimal (`1.`, `.5`, `1e-3`, `-2.6e-01`) or `.Nan`,
/// `.Inf`, `-.Inf`.
fn yaml_number(text: &str) -> Option<f64> {
    match text {
        ".nan" | ".NaN" | ".NAN" | ".Nan" => return Some(f64::NAN),
        ".inf" | ".Inf" | ".INF" | "+.inf" | "+.Inf" | "+.INF" => return Some(f64::INFINITY),
        "-.inf" | "-.Inf" | "-.INF" => return Some(f64::NEG_INFINITY),
        _ => {}
    }
    let decimal = text
        .bytes()
        .all(|b| b.is_ascii_digit() || b"+-.eE".contains(&b))
        && text.bytes().any(|b| b.is_ascii_digit());
    if !decimal {
        return None;
    }
    text.parse().ok()
}

/// Reads one document's entries, each located.
struct YamlReader<'a> {
    file: &'a str,
}

impl YamlReader<'_> {
    fn fail(
        &self,
        line: usize,
        element: &str,
        problem: CalibrationProblem,
    ) -> CalibrationFileError {
        yaml_error(self.file, line, element, problem)
    }

    fn unique_keys(
        &self,
        element: &str,
        entries: &[YamlEntry],
    ) -> Result<(), CalibrationFileError> {
        let mut first_lines = FirstLines::new("key");
        for entry in entries {
            first_lines
                .register(&entry.key, entry.line)
                .map_err(|d| self.fail(entry.line, element, d.into()))?;
        }
        Ok(())
    }

    fn required<'e>(
        &self,
        entries: &'e [YamlEntry],
        key: &'static str,
        line: usize,
        element: &str,
    ) -> Result<&'e YamlEntry, CalibrationFileError> {
        find_entry(entries, key)
            .ok_or_else(|| self.fail(line, element, CalibrationProblem::MissingKey { key }))
    }

    /// The entry `key`, or `alias` (with the name it has); both is an error.
    fn aliased<'e>(
        &self,
        entries: &'e [YamlEntry],
        key: &'static str,
        alias: &'static str,
    ) -> Result<(&'static str, &'e YamlEntry), CalibrationFileError> {
        match (find_entry(entries, key), find_entry(entries, alias)) {
            (Some(entry), None) => Ok((key, entry)),
            (None, Some(entry)) => Ok((alias, entry)),
            (Some(_), Some(entry)) => Err(self.fail(
                entry.line,
                alias,
                CalibrationProblem::AliasConflict { key, alias },
            )),
            (None, None) => Err(self.fail(1, "", CalibrationProblem::MissingKey { key })),
        }
    }

    fn unsigned(
        &self,
        element: &str,
        key: &'static str,
        node: &YamlNode,
    ) -> Result<u32, CalibrationFileError> {
        match &node.value {
            YamlValue::Scalar {
                text,
                quoted: false,
            } if text.bytes().all(|b| b.is_ascii_digit()) => text.parse().ok(),
            _ => None,
        }
        .ok_or_else(|| {
            self.fail(
                node.line,
                element,
                CalibrationProblem::NotAnInteger {
                    key,
                    found: node.value.describe(),
                },
            )
        })
    }

    fn number(
        &self,
        element: &str,
        key: &'static str,
        node: &YamlNode,
    ) -> Result<f64, CalibrationFileError> {
        match &node.value {
            YamlValue::Scalar {
                text,
                quoted: false,
            } => yaml_number(text),
            _ => None,
        }
        .ok_or_else(|| {
            self.fail(
                node.line,
                element,
                CalibrationProblem::NotANumber {
                    key,
                    found: node.value.describe(),
                },
            )
        })
    }

    fn text<'n>(
        &self,
        element: &str,
        key: &'static str,
        node: &'n YamlNode,
    ) -> Result<&'n str, CalibrationFileError> {
        match &node.value {
            YamlValue::Scalar { text, .. } => Ok(text),
            other => Err(self.fail(
                node.line,
                element,
                CalibrationProblem::YamlSyntax {
                    message: format!("{key} is {}, expected text", other.describe()),
                },
            )),
        }
    }

    /// A positive image dimension.
    fn dimension(&self, entry: &YamlEntry, key: &'static str) -> Result<u32, CalibrationFileError> {
        let value = self.unsigned("", key, &entry.node)?;
        BadValue::positive(key, f64::from(value))
            .map_err(|e| self.fail(entry.node.line, "", e.into()))?;
        Ok(value)
    }

    /// An `!!opencv-matrix` of finite numbers.
    fn matrix(
        &self,
        key: &'static str,
        entry: &YamlEntry,
    ) -> Result<YamlMatrix, CalibrationFileError> {
        let not_a_matrix = || self.fail(entry.line, key, CalibrationProblem::NotAMatrix { key });
        if entry.node.tag.as_deref() != Some(OPENCV_MATRIX_TAG) {
            return Err(not_a_matrix());
        }
        let YamlValue::Map(fields) = &entry.node.value else {
            return Err(not_a_matrix());
        };
        self.unique_keys(key, fields)?;
        let rows_entry = self.required(fields, "rows", entry.line, key)?;
        let rows = self.unsigned(key, "rows", &rows_entry.node)?;
        let cols_entry = self.required(fields, "cols", entry.line, key)?;
        let cols = self.unsigned(key, "cols", &cols_entry.node)?;
        let dt_entry = self.required(fields, "dt", entry.line, key)?;
        let dt = self.text(key, "dt", &dt_entry.node)?;
        if !(dt.len() == 1 && OPENCV_DEPTHS.contains(dt)) {
            return Err(self.fail(
                dt_entry.node.line,
                key,
                CalibrationProblem::UnsupportedMatrixType { dt: dt.to_owned() },
            ));
        }
        let data_entry = self.required(fields, "data", entry.line, key)?;
        let YamlValue::Seq(items) = &data_entry.node.value else {
            return Err(self.fail(
                data_entry.node.line,
                key,
                CalibrationProblem::YamlSyntax {
                    message: format!(
                        "data is {}, expected a sequence",
                        data_entry.node.value.describe()
                    ),
                },
            ));
        };
        let expected = u64::from(rows) * u64::from(cols);
        if items.len() as u64 != expected {
            return Err(self.fail(
                data_entry.node.line,
                key,
                CalibrationProblem::MatrixDataCount {
                    rows,
                    cols,
                    found: items.len(),
                },
            ));
        }
        let mut values = Vec::with_capacity(items.len());
        for item in items {
            let value = self.number(key, "data", item)?;
            BadValue::finite("data", value).map_err(|e| self.fail(item.line, key, e.into()))?;
            values.push((value, item.line));
        }
        Ok(YamlMatrix { rows, cols, values })
    }
}

fn find_entry<'e>(entries: &'e [YamlEntry], key: &str) -> Option<&'e YamlEntry> {
    entries.iter().find(|e| e.key == key)
}

/// An OpenCV matrix read: its shape and its values, row-major, each with its line.
struct YamlMatrix {
    rows: u32,
    cols: u32,
    values: Vec<(f64, usize)>,
}

/// Reads OpenCV FileStorage YAML as written by OpenCV's calibration tools (the `calibration`
/// sample, `cv::FileStorage << "camera_matrix" << K`, OpenCV 4's `%YAML:1.0` and OpenCV 5's
/// `%YAML 1.2`). The distortion model comes from a `distortion_model` key when there is one (this
/// module's exports have it), else from the number of coefficients as [`OpenCvLens::Pinhole`].
///
/// Keys read: `image_width`, `image_height`, `camera_matrix` (or `K`), `distortion_coefficients`
/// (or `D`), optionally `avg_reprojection_error` and `distortion_model`. Every other key is parsed
/// and ignored.
///
/// The YAML read is the subset OpenCV writes: block mappings and sequences, tags, plain, quoted
/// and block scalars, flow sequences and mappings spanning lines, `#` comments, `%` directives
/// and `---`. Not read: anchors and aliases, multi-line plain or quoted scalars, complex keys,
/// several documents; a matrix's values are read as `f64` whatever its `dt`.
///
/// # Errors
///
/// A [`CalibrationFileError`] at the line at fault: YAML outside the subset, duplicate or missing
/// keys, a key that is not a matrix or a number, a matrix of the wrong shape or count or type, a
/// camera matrix with skew, focal lengths or principal point out of range, or a distortion vector
/// whose length fits no model (12 and 14 coefficients, the thin-prism and tilted models, are not
/// supported).
pub fn opencv_yaml_from_str(
    file: &str,
    text: &str,
) -> Result<OpenCvCalibration, CalibrationFileError> {
    read_opencv_yaml(file, text, None)
}

/// As [`opencv_yaml_from_str`], for a file written by the calibration `lens` names: with
/// [`OpenCvLens::Fisheye`] four coefficients are Kannala–Brandt.
///
/// # Errors
///
/// As [`opencv_yaml_from_str`], and [`CalibrationProblem::DistortionModelConflict`] when the
/// file's `distortion_model` is not of `lens`.
pub fn opencv_yaml_from_str_with_lens(
    file: &str,
    text: &str,
    lens: OpenCvLens,
) -> Result<OpenCvCalibration, CalibrationFileError> {
    read_opencv_yaml(file, text, Some(lens))
}

fn read_opencv_yaml(
    file: &str,
    text: &str,
    lens: Option<OpenCvLens>,
) -> Result<OpenCvCalibration, CalibrationFileError> {
    let entries = parse_yaml(file, text)?;
    let reader = YamlReader { file };
    reader.unique_keys("", &entries)?;
    let width_px = reader.dimension(
        reader.required(&entries, "image_width", 1, "")?,
        "image_width",
    )?;
    let height_px = reader.dimension(
        reader.required(&entries, "image_height", 1, "")?,
        "image_height",
    )?;

    let (k_key, k_entry) = reader.aliased(&entries, "camera_matrix", "K")?;
    let k = reader.matrix(k_key, k_entry)?;
    if (k.rows, k.cols) != (3, 3) {
        return Err(reader.fail(
            k_entry.line,
            k_key,
            CalibrationProblem::MatrixShape {
                rows: k.rows,
                cols: k.cols,
                expected: "3×3",
            },
        ));
    }
    let k_at = |index: usize| {
        k.values
            .get(index)
            .copied()
            .unwrap_or((f64::NAN, k_entry.line))
    };
    // Skew, and the last row, of K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]].
    for (index, expected) in [(1, 0.0), (3, 0.0), (6, 0.0), (7, 0.0), (8, 1.0)] {
        let (value, line) = k_at(index);
        if value != expected {
            return Err(reader.fail(
                line,
                k_key,
                CalibrationProblem::NotACameraMatrix {
                    row: index / 3,
                    col: index % 3,
                    value,
                    expected,
                },
            ));
        }
    }
    let intrinsics = Intrinsics {
        fx_px: k_at(0).0,
        fy_px: k_at(4).0,
        cx_px: k_at(2).0,
        cy_px: k_at(5).0,
        width_px,
        height_px,
    };
    check_intrinsics(&intrinsics).map_err(|(field, problem)| {
        let index = match field {
            IntrinsicsField::Fx => 0,
            IntrinsicsField::Fy => 4,
            IntrinsicsField::Cx => 2,
            IntrinsicsField::Cy => 5,
        };
        reader.fail(k_at(index).1, k_key, problem)
    })?;

    let (d_key, d_entry) = reader.aliased(&entries, "distortion_coefficients", "D")?;
    let d = reader.matrix(d_key, d_entry)?;
    if d.rows != 1 && d.cols != 1 {
        return Err(reader.fail(
            d_entry.line,
            d_key,
            CalibrationProblem::MatrixShape {
                rows: d.rows,
                cols: d.cols,
                expected: "1×n or n×1",
            },
        ));
    }
    let coefficients: Vec<f64> = d.values.iter().map(|&(value, _)| value).collect();
    let file_model = find_entry(&entries, "distortion_model")
        .map(|entry| {
            let name = reader.text("distortion_model", "distortion_model", &entry.node)?;
            let model = DistortionModel::from_name(name).ok_or_else(|| {
                reader.fail(
                    entry.node.line,
                    "distortion_model",
                    CalibrationProblem::UnknownDistortionModel {
                        found: name.to_owned(),
                    },
                )
            })?;
            Ok((model, entry.node.line))
        })
        .transpose()?;
    let distortion = yaml_distortion(&coefficients, file_model.map(|(m, _)| m), lens).map_err(
        |problem| match (&problem, file_model) {
            (CalibrationProblem::DistortionModelConflict { .. }, Some((_, line))) => {
                reader.fail(line, "distortion_model", problem)
            }
            _ => reader.fail(d_entry.line, d_key, problem),
        },
    )?;

    let avg_reprojection_error_px = find_entry(&entries, "avg_reprojection_error")
        .map(|entry| {
            let value = reader.number("", "avg_reprojection_error", &entry.node)?;
            BadValue::non_negative("avg_reprojection_error", value)
                .map_err(|e| reader.fail(entry.node.line, "", e.into()))
        })
        .transpose()?;
    Ok(OpenCvCalibration {
        camera: CameraModel {
            intrinsics,
            distortion,
        },
        avg_reprojection_error_px,
    })
}

/// The distortion of an OpenCV coefficient vector: the file's model if it names one, else the
/// lens asked for, else by count as [`OpenCvLens::Pinhole`].
fn yaml_distortion(
    coefficients: &[f64],
    file_model: Option<DistortionModel>,
    lens: Option<OpenCvLens>,
) -> Result<Distortion, CalibrationProblem> {
    let found = coefficients.len();
    if let (Some(model), Some(lens)) = (file_model, lens)
        && (model == DistortionModel::KannalaBrandt) != (lens == OpenCvLens::Fisheye)
    {
        return Err(CalibrationProblem::DistortionModelConflict {
            in_file: model.name(),
            requested: lens.name(),
        });
    }
    let model = match (file_model, lens) {
        (Some(model), _) => model,
        (None, Some(OpenCvLens::Fisheye)) => DistortionModel::KannalaBrandt,
        (None, _) => match found {
            4 | 5 => DistortionModel::BrownConrady,
            8 => DistortionModel::Rational,
            _ => {
                return Err(CalibrationProblem::DistortionCount {
                    model: "OpenCV's pinhole calibration",
                    found,
                    expected: "4 or 5 (brown_conrady) or 8 (rational); 12 and 14 (thin prism, \
                               tilted sensor) are not supported",
                });
            }
        },
    };
    let count_error = |expected| CalibrationProblem::DistortionCount {
        model: model.name(),
        found,
        expected,
    };
    match model {
        DistortionModel::None => {
            if let Some((index, &value)) = coefficients.iter().enumerate().find(|(_, v)| **v != 0.0)
            {
                return Err(CalibrationProblem::NonZeroDistortion { index, value });
            }
            Ok(Distortion::None)
        }
        DistortionModel::BrownConrady => match *coefficients {
            [k1, k2, p1, p2] => Ok(Distortion::BrownConrady {
                k1,
                k2,
                p1,
                p2,
                k3: 0.0,
            }),
            _ => model.build(coefficients).ok_or(count_error("4 or 5")),
        },
        DistortionModel::Rational => model.build(coefficients).ok_or(count_error("8")),
        DistortionModel::KannalaBrandt => model.build(coefficients).ok_or(count_error("4")),
    }
}

// ---------------------------------------------------------------------------------------------
// OpenCV FileStorage YAML: writing.

/// A double as OpenCV's FileStorage writes it (`icvDoubleToString`): integral values in `int`
/// range as `3.`, others as `%.16e` (`5.3591573396163199e+02`), `.Nan`, `.Inf`, `-.Inf`. Both
/// forms read back to the same `f64`.
fn opencv_f64(value: f64) -> String {
    if value.is_nan() {
        return ".Nan".to_owned();
    }
    if value.is_infinite() {
        return if value > 0.0 { ".Inf" } else { "-.Inf" }.to_owned();
    }
    if value.fract() == 0.0 && value.abs() < OPENCV_INTEGRAL_LIMIT {
        // Exact: an integer below 2³¹ in magnitude.
        return format!("{}.", value as i64);
    }
    let rust = format!("{value:.16e}");
    match rust.split_once('e') {
        Some((mantissa, exponent)) => {
            let (sign, digits) = match exponent.strip_prefix('-') {
                Some(digits) => ('-', digits),
                None => ('+', exponent),
            };
            format!("{mantissa}e{sign}{digits:0>2}")
        }
        None => rust,
    }
}

/// Appends one `!!opencv-matrix` of doubles, its data wrapped as OpenCV wraps it.
fn write_opencv_matrix(out: &mut String, key: &str, rows: usize, cols: usize, values: &[f64]) {
    let _ = write!(
        out,
        "{key}: {OPENCV_MATRIX_TAG}\n   rows: {rows}\n   cols: {cols}\n   dt: d\n   data: ["
    );
    let mut column = "   data: [".len();
    for (index, &value) in values.iter().enumerate() {
        let text = opencv_f64(value);
        let separator = if index + 1 == values.len() { " ]" } else { "," };
        if index > 0 && column + 1 + text.len() + separator.len() > YAML_DATA_LINE_WIDTH {
            out.push('\n');
            out.push_str(YAML_DATA_CONTINUATION);
            column = YAML_DATA_CONTINUATION.len();
        } else {
            out.push(' ');
            column += 1;
        }
        out.push_str(&text);
        out.push_str(separator);
        column += text.len() + separator.len();
    }
    if values.is_empty() {
        out.push_str(" ]");
    }
    out.push('\n');
}

/// `camera` as OpenCV FileStorage YAML (OpenCV 4's `%YAML:1.0` dialect, which OpenCV 4 and 5
/// read): `image_width`, `image_height`, `camera_matrix` and `distortion_coefficients` (`dt: d`,
/// numbers as OpenCV formats them), `avg_reprojection_error` when given, and `distortion_model`
/// naming the model, which OpenCV ignores and [`opencv_yaml_from_str`] reads. [`Distortion::None`]
/// is written as five zero coefficients.
///
/// `opencv_yaml_from_str(opencv_yaml_to_string(c, e)) == OpenCvCalibration { c, e }` exactly.
#[must_use]
pub fn opencv_yaml_to_string(
    camera: &CameraModel,
    avg_reprojection_error_px: Option<f64>,
) -> String {
    let i = &camera.intrinsics;
    let mut out = String::new();
    let _ = writeln!(out, "{OPENCV_YAML_HEADER}\n---");
    out.push_str("# yardmaster camera model: OpenCV's pixel convention and distortion formulas.\n");
    let _ = writeln!(
        out,
        "image_width: {}\nimage_height: {}",
        i.width_px, i.height_px
    );
    let k = [i.fx_px, 0.0, i.cx_px, 0.0, i.fy_px, i.cy_px, 0.0, 0.0, 1.0];
    write_opencv_matrix(&mut out, "camera_matrix", 3, 3, &k);
    let mut coefficients = Distortion::coefficients(&camera.distortion);
    if coefficients.is_empty() {
        coefficients = NO_DISTORTION_COEFFICIENTS.to_vec();
    }
    write_opencv_matrix(
        &mut out,
        "distortion_coefficients",
        coefficients.len(),
        1,
        &coefficients,
    );
    if let Some(error_px) = avg_reprojection_error_px {
        let _ = writeln!(out, "avg_reprojection_error: {}", opencv_f64(error_px));
    }
    let _ = writeln!(
        out,
        "distortion_model: {}",
        camera.distortion.model().name()
    );
    out
}

// ---------------------------------------------------------------------------------------------
// Fuzz bodies.

/// Fuzz body for the OpenCV YAML reader: arbitrary bytes; whatever parses (as the file says, and
/// as a fisheye file) must re-emit to YAML that parses back to the same calibration. A mismatch
/// panics, which is the fuzzer's signal. Returns whether the input parsed.
pub fn fuzz_opencv_yaml(data: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(data) else {
        return false;
    };
    let mut accepted = false;
    for lens in [None, Some(OpenCvLens::Fisheye)] {
        let Ok(calibration) = read_opencv_yaml("fuzz.yml", text, lens) else {
            continue;
        };
        accepted = true;
        let written =
            opencv_yaml_to_string(&calibration.camera, calibration.avg_reprojection_error_px);
        let reread = opencv_yaml_from_str("fuzz.yml", &written);
        assert_eq!(
            reread.as_ref(),
            Ok(&calibration),
            "the YAML export does not read back:\n{written}"
        );
    }
    accepted
}

/// Fuzz body for the three TOML readers: arbitrary bytes, tried as a camera, a stereo and a
/// stitch file; whatever parses must re-emit to TOML that parses back to the same value. A
/// mismatch panics. Returns whether any reader accepted the input.
pub fn fuzz_calibration_toml(data: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(data) else {
        return false;
    };
    let mut accepted = false;
    if let Ok(camera) = CameraCalibration::from_toml_str("fuzz.toml", text) {
        accepted = true;
        let written = camera.to_toml_string();
        let reread = CameraCalibration::from_toml_str("fuzz.toml", &written);
        assert_eq!(
            reread.as_ref(),
            Ok(&camera),
            "does not read back:\n{written}"
        );
    }
    if let Ok(stereo) = StereoCalibration::from_toml_str("fuzz.toml", text) {
        accepted = true;
        let written = stereo.to_toml_string();
        let reread = StereoCalibration::from_toml_str("fuzz.toml", &written);
        assert_eq!(
            reread.as_ref(),
            Ok(&stereo),
            "does not read back:\n{written}"
        );
    }
    if let Ok(stitch) = StitchCalibration::from_toml_str("fuzz.toml", text) {
        accepted = true;
        let written = stitch.to_toml_string();
        let reread = StitchCalibration::from_toml_str("fuzz.toml", &written);
        assert_eq!(
            reread.as_ref(),
            Ok(&stitch),
            "does not read back:\n{written}"
        );
    }
    accepted
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Translation3, Vector3};
    use proptest::prelude::*;
    use std::collections::BTreeSet;

    // -----------------------------------------------------------------------------------------
    // Fixtures.

    /// `camera_fixture().to_toml_string()`, verbatim.
    const CAMERA_TOML: &str = r#"# yardmaster camera calibration, calibration/<camera-id>.toml
# (docs/calibration-format.md).
# Pixels are OpenCV's: (0, 0) is the centre of the top-left pixel, u right, v down;
# K = [[fx_px, 0, cx_px], [0, fy_px, cy_px], [0, 0, 1]]. Distortion: OpenCV's
# formulas and coefficients for the model named. Camera frame: x right, y down,
# z forward along the optical axis, mm. [yard_from_camera] maps camera-frame mm
# to yard mm: p_yard = rotation · p_camera + translation_mm; rotation row-major.

camera_id = "ceiling-left"
width_px = 3840
height_px = 2160

[intrinsics]
fx_px = 1500.25
fy_px = 1499.75
cx_px = 1919.5
cy_px = 1079.5

[distortion]
model = "brown_conrady"
k1 = -0.21
k2 = 0.043
p1 = 0.0004
p2 = -0.0002
k3 = -0.0031

[quality]
rms_px = 0.231
images_used = 8
per_image_rms_px = [
    0.2, 0.25, 0.19, 0.3, 0.22, 0.21,
    0.24, 0.18,
]
board_inner_corners = [9, 6]
square_mm = 25.0
source = "yardmaster calibrate sim, seed 1"

[yard_from_camera]
translation_mm = [1000.0, 2000.0, 2500.0]
rotation = [
    [0.8660254037844387, 0.49999999999999994, 0.0],
    [0.49999999999999994, -0.8660254037844387, 0.0],
    [0.0, 0.0, -1.0],
]
fit_rms_px = 0.4
"#;

    /// `stereo_fixture().to_toml_string()`, verbatim.
    const STEREO_TOML: &str = r#"# yardmaster stereo calibration, calibration/stereo.toml
# (docs/calibration-format.md).
# [right_from_left] maps left-camera mm to right-camera mm (OpenCV stereoCalibrate's
# R and T, T in mm): p_right = rotation · p_left + translation_mm; rotation
# row-major. Camera frames: x right, y down, z forward along the optical axis.

left_camera_id = "left"
right_camera_id = "right"
rms_px = 0.41
epipolar_rms_px = 0.12
pairs_used = 13

[right_from_left]
translation_mm = [-99.5, 0.25, 1.5]
rotation = [
    [1.0, 0.0, 0.0],
    [0.0, 1.0, 0.0],
    [0.0, 0.0, 1.0],
]
"#;

    /// `stitch_fixture().to_toml_string()`, verbatim.
    const STITCH_TOML: &str = r#"# yardmaster stitch calibration, calibration/stitch.toml
# (docs/calibration-format.md).
# h maps UNDISTORTED pixels of `from` (its image undistorted with its own K) to
# undistorted pixels of `to`: [u_to, v_to, 1] ~ h · [u_from, v_from, 1]; row-major.
# Pixels are OpenCV's: (0, 0) is the centre of the top-left pixel, u right, v down.
# [panorama]: a top view of the plane z = plane_z_mm; pixel [u, v] is yard
# [origin_mm[0] + u · mm_per_px, origin_mm[1] − v · mm_per_px].

from = "ceiling-left"
to = "ceiling-right"
inliers = 412
matches = 530
rms_px = 0.8
h = [
    [1.0, 0.0, -1800.0],
    [0.0, 1.0, 4.5],
    [0.0, 0.0, 1.0],
]

[panorama]
mm_per_px = 3.0
origin_mm = [-150.0, 3150.0]
width_px = 2400
height_px = 1100
plane_z_mm = 45.0
"#;

    /// A small OpenCV 4 style file; the error tests edit it line by line.
    const SMALL_YML: &str = "%YAML:1.0
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 500., 0., 319.5, 0.,
       500., 239.5, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ -0.25, 0.07, 0.001, -0.0005, 0. ]
avg_reprojection_error: 0.3
";

    /// Written by python cv2 5.1.0's FileStorage: `%YAML 1.2`, `%.17g` numbers, a string, nested
    /// mappings, block sequences, a long flow sequence, a two-channel matrix, an nd-matrix, a
    /// comment, NaN and infinity.
    const OPENCV5_YML: &str = r#"%YAML 1.2
---
calibration_time: "Mon 01 Jan 2024 10:00:00"
image_width: 1920
image_height: 1080
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 1500.1234567890001, 0., 959.5, 0., 1499.9000000000001, 539.5,
       0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 8
   cols: 1
   dt: d
   data: [ -0.10000000000000001, 0.01, 0.0001, -0.00020000000000000001,
       0.001, 0.20000000000000001, -0.029999999999999999,
       0.0040000000000000001 ]
avg_reprojection_error: 0.25
flags: 16384
nested:
   a: 1
   b: two words
   seq:
      - 1.5
      - 2
list:
   - 3
   - x
   -
      k: 5
flowseq: [ 0., 1.1000000000000001, 2.2000000000000002,
    3.3000000000000003, 4.4000000000000004, 5.5, 6.6000000000000005,
    7.7000000000000011, 8.8000000000000007, 9.9000000000000004, 11. ]
nd: !!opencv-matrix
   rows: 2
   cols: 2
   dt: "2f"
   data: [ 0., 0., 0., 0., 0., 0., 0., 0. ]
per_view: !!opencv-nd-matrix
   sizes: [ 3 ]
   dt: f
   data: [ 0.100000001, 0.200000003, 0.300000012 ]
# a comment
neg: 0.
nan: .Nan
inf: -.Inf
big: 1.0000000000000001e+300
intlike: 3.
"#;

    /// Written by python cv2 5.1.0 the way `cv::fisheye` users store a calibration: `K` and `D`.
    const OPENCV5_FISHEYE_YML: &str = "%YAML 1.2
---
K: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 1500.1234567890001, 0., 959.5, 0., 1499.9000000000001, 539.5,
       0., 0., 1. ]
D: !!opencv-matrix
   rows: 4
   cols: 1
   dt: d
   data: [ 0.01, -0.002, 0.00029999999999999997, -4.0000000000000003e-05 ]
image_width: 1920
image_height: 1080
";

    /// OpenCV's own FileStorage file of its sample left camera (tests/data/opencv/).
    const LEFT_INTRINSICS_YML: &str =
        include_str!("../../../../tests/data/opencv/left_intrinsics.yml");

    fn rz_30_deg() -> Rotation3<f64> {
        Rotation3::from_matrix_unchecked(Matrix3::new(
            0.8660254037844387,
            0.49999999999999994,
            0.0,
            0.49999999999999994,
            -0.8660254037844387,
            0.0,
            0.0,
            0.0,
            -1.0,
        ))
    }

    fn camera_fixture() -> CameraCalibration {
        CameraCalibration {
            camera_id: "ceiling-left".to_owned(),
            camera: CameraModel {
                intrinsics: Intrinsics {
                    fx_px: 1500.25,
                    fy_px: 1499.75,
                    cx_px: 1919.5,
                    cy_px: 1079.5,
                    width_px: 3840,
                    height_px: 2160,
                },
                distortion: Distortion::BrownConrady {
                    k1: -0.21,
                    k2: 0.043,
                    p1: 0.0004,
                    p2: -0.0002,
                    k3: -0.0031,
                },
            },
            quality: CalibrationQuality {
                rms_px: 0.231,
                images_used: 8,
                per_image_rms_px: vec![0.2, 0.25, 0.19, 0.3, 0.22, 0.21, 0.24, 0.18],
                board_inner_corners: [9, 6],
                square_mm: 25.0,
                source: Some("yardmaster calibrate sim, seed 1".to_owned()),
            },
            plate_pose: Some(PlatePose {
                yard_from_camera: IsometryMatrix3::from_parts(
                    Translation3::new(1000.0, 2000.0, 2500.0),
                    rz_30_deg(),
                ),
                fit_rms_px: Some(0.4),
                fit_rms_mm: None,
            }),
        }
    }

    fn stereo_fixture() -> StereoCalibration {
        StereoCalibration {
            left_camera_id: "left".to_owned(),
            right_camera_id: "right".to_owned(),
            right_from_left: IsometryMatrix3::from_parts(
                Translation3::new(-99.5, 0.25, 1.5),
                Rotation3::identity(),
            ),
            rms_px: 0.41,
            epipolar_rms_px: 0.12,
            pairs_used: 13,
        }
    }

    fn stitch_fixture() -> StitchCalibration {
        StitchCalibration {
            from_camera_id: "ceiling-left".to_owned(),
            to_camera_id: "ceiling-right".to_owned(),
            to_from_from: Matrix3::new(1.0, 0.0, -1800.0, 0.0, 1.0, 4.5, 0.0, 0.0, 1.0),
            inliers: 412,
            matches: 530,
            rms_px: 0.8,
            panorama: Panorama {
                mm_per_px: 3.0,
                origin_mm: [-150.0, 3150.0],
                width_px: 2400,
                height_px: 1100,
                plane_z_mm: 45.0,
            },
        }
    }

    /// `text` with the first `from` replaced by `to`, which must be there.
    fn edited(text: &str, from: &str, to: &str) -> String {
        assert!(text.contains(from), "the fixture has no {from:?}");
        text.replacen(from, to, 1)
    }

    /// The variant's name: an exhaustive match, so a new variant must be added to the error tests.
    fn variant_name(problem: &CalibrationProblem) -> &'static str {
        use CalibrationProblem as P;
        match problem {
            P::Syntax { .. } => "Syntax",
            P::YamlSyntax { .. } => "YamlSyntax",
            P::TooDeep { .. } => "TooDeep",
            P::BadValue(_) => "BadValue",
            P::Duplicate(_) => "Duplicate",
            P::BadCameraId { .. } => "BadCameraId",
            P::PrincipalPointOutsideImage { .. } => "PrincipalPointOutsideImage",
            P::WrongLength { .. } => "WrongLength",
            P::UnknownDistortionModel { .. } => "UnknownDistortionModel",
            P::MissingCoefficient { .. } => "MissingCoefficient",
            P::UnexpectedCoefficient { .. } => "UnexpectedCoefficient",
            P::NotARotation { .. } => "NotARotation",
            P::PerImageCountMismatch { .. } => "PerImageCountMismatch",
            P::SameCamera { .. } => "SameCamera",
            P::InliersExceedMatches { .. } => "InliersExceedMatches",
            P::TooFewInliers { .. } => "TooFewInliers",
            P::SingularHomography { .. } => "SingularHomography",
            P::MissingKey { .. } => "MissingKey",
            P::AliasConflict { .. } => "AliasConflict",
            P::NotAMatrix { .. } => "NotAMatrix",
            P::NotAnInteger { .. } => "NotAnInteger",
            P::NotANumber { .. } => "NotANumber",
            P::UnsupportedMatrixType { .. } => "UnsupportedMatrixType",
            P::MatrixDataCount { .. } => "MatrixDataCount",
            P::MatrixShape { .. } => "MatrixShape",
            P::NotACameraMatrix { .. } => "NotACameraMatrix",
            P::DistortionCount { .. } => "DistortionCount",
            P::DistortionModelConflict { .. } => "DistortionModelConflict",
            P::NonZeroDistortion { .. } => "NonZeroDistortion",
        }
    }

    const VARIANT_COUNT: usize = 29;

    // -----------------------------------------------------------------------------------------
    // The TOML files.

    #[test]
    fn camera_file_reads_and_writes_back_verbatim() {
        let camera = CameraCalibration::from_toml_str("ceiling-left.toml", CAMERA_TOML).unwrap();
        assert_eq!(camera, camera_fixture());
        assert_eq!(camera.to_toml_string(), CAMERA_TOML);
        assert_eq!(camera.file_name(), "ceiling-left.toml");
    }

    #[test]
    fn stereo_file_reads_and_writes_back_verbatim() {
        let stereo = StereoCalibration::from_toml_str(STEREO_FILE_NAME, STEREO_TOML).unwrap();
        assert_eq!(stereo, stereo_fixture());
        assert_eq!(stereo.to_toml_string(), STEREO_TOML);
    }

    #[test]
    fn stitch_file_reads_and_writes_back_verbatim() {
        let stitch = StitchCalibration::from_toml_str(STITCH_FILE_NAME, STITCH_TOML).unwrap();
        assert_eq!(stitch, stitch_fixture());
        assert_eq!(stitch.to_toml_string(), STITCH_TOML);
    }

    #[test]
    fn a_hand_written_camera_file_reads() {
        // Integers for floats, comments, no plate pose, no source, an undistorted lens.
        let text = "camera_id = \"bench_1\"  # the bench camera
width_px = 640
height_px = 480
[intrinsics]
fx_px = 500
fy_px = 500
cx_px = 319.5
cy_px = 239.5
[distortion]
model = \"none\"
[quality]
rms_px = 0
images_used = 1
per_image_rms_px = [0]
board_inner_corners = [9, 6]
square_mm = 25
";
        let camera = CameraCalibration::from_toml_str("bench_1.toml", text).unwrap();
        assert_eq!(camera.camera.distortion, Distortion::None);
        assert_eq!(camera.camera.intrinsics.fx_px, 500.0);
        assert_eq!(camera.quality.source, None);
        assert_eq!(camera.plate_pose, None);
        let back = CameraCalibration::from_toml_str("bench_1.toml", &camera.to_toml_string());
        assert_eq!(back, Ok(camera));
    }

    #[test]
    fn the_plate_pose_is_the_cameras_pose() {
        let plate_pose = camera_fixture().plate_pose.unwrap();
        let pose = plate_pose.pose();
        // Rz(30°) · diag(1, −1, −1): the world file's yaw 30°.
        let expected = Pose::from_yaw_pitch_roll_deg([1000.0, 2000.0, 2500.0], 30.0, 0.0, 0.0);
        for point in [
            [0.0, 0.0, 0.0],
            [100.0, -50.0, 2400.0],
            [-300.0, 200.0, 10.0],
        ] {
            let p = Point3::from(point);
            let by_matrix = plate_pose.yard_from_camera * p;
            assert!((pose.yard_from_camera * p - by_matrix).norm() < 1e-9);
            assert!((expected.yard_from_camera * p - by_matrix).norm() < 1e-9);
        }
    }

    #[test]
    fn a_rotation_typed_with_seven_digits_is_replaced_by_the_nearest_rotation() {
        let typed = edited(
            &edited(
                CAMERA_TOML,
                "[0.8660254037844387, 0.49999999999999994, 0.0]",
                "[0.8660254, 0.5, 0.0]",
            ),
            "[0.49999999999999994, -0.8660254037844387, 0.0]",
            "[0.5, -0.8660254, 0.0]",
        );
        let camera = CameraCalibration::from_toml_str("c.toml", &typed).unwrap();
        let rotation = camera
            .plate_pose
            .as_ref()
            .unwrap()
            .yard_from_camera
            .rotation;
        let (orthogonality_error, determinant_error) = rotation_deviation(rotation.matrix());
        assert!(orthogonality_error < 1e-15, "{orthogonality_error:e}");
        assert!(determinant_error < 1e-15, "{determinant_error:e}");
        assert_ne!(
            rotation.matrix()[(0, 0)],
            0.8660254,
            "not re-orthonormalised"
        );
        let change = (rotation.matrix() - rz_30_deg().matrix()).amax();
        assert!(change < 1e-7, "{change:e}");
        // The re-orthonormalised rotation is then kept exactly.
        let written = camera.to_toml_string();
        assert_eq!(
            CameraCalibration::from_toml_str("c.toml", &written),
            Ok(camera)
        );
    }

    #[test]
    fn the_panorama_scale_defaults_to_3_mm_per_px() {
        let text = edited(STITCH_TOML, "mm_per_px = 3.0\n", "");
        let stitch = StitchCalibration::from_toml_str("stitch.toml", &text).unwrap();
        assert_eq!(stitch.panorama.mm_per_px, DEFAULT_MM_PER_PX);
        let text = edited(STITCH_TOML, "mm_per_px = 3.0", "mm_per_px = 2.5");
        let stitch = StitchCalibration::from_toml_str("stitch.toml", &text).unwrap();
        assert_eq!(stitch.panorama.mm_per_px, 2.5);
    }

    #[test]
    fn panorama_pixels_are_a_top_view_of_the_yard() {
        let panorama = stitch_fixture().panorama;
        assert_eq!(panorama.yard_mm_from_px([0.0, 0.0]), [-150.0, 3150.0]);
        // Right is yard +x, down is yard −y.
        assert_eq!(panorama.yard_mm_from_px([10.0, 0.0]), [-120.0, 3150.0]);
        assert_eq!(panorama.yard_mm_from_px([0.0, 10.0]), [-150.0, 3120.0]);
        let yard_mm = [1234.5, 678.25];
        let back = panorama.yard_mm_from_px(panorama.px_from_yard_mm(yard_mm));
        assert!((back[0] - yard_mm[0]).abs() < 1e-9 && (back[1] - yard_mm[1]).abs() < 1e-9);
    }

    #[test]
    fn the_homography_maps_undistorted_pixels_of_from_to_to() {
        let mut stitch = stitch_fixture();
        assert_eq!(
            stitch.to_px_from_from_px([2000.0, 100.0]),
            Some([200.0, 104.5])
        );
        // A projective h, scaled by 2: the same map.
        stitch.to_from_from = Matrix3::new(2.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.002, 0.0, 2.0);
        assert_eq!(
            stitch.to_px_from_from_px([1000.0, 500.0]),
            Some([500.0, 250.0])
        );
        // w = 0.002·u + 2 vanishes at u = −1000: the point maps to infinity.
        assert_eq!(stitch.to_px_from_from_px([-1000.0, 500.0]), None);
    }

    /// `(edit from, edit to, the error message)` on [`CAMERA_TOML`], named `c.toml`.
    const CAMERA_ERRORS: &[(&str, &str, &str)] = &[
        (
            "fx_px = 1500.25",
            "fx_px = 1500.25.",
            "c.toml:14: invalid TOML: ",
        ),
        (
            "fy_px = 1499.75\n",
            "",
            "c.toml:13: invalid TOML: missing field `fy_px`",
        ),
        (
            "square_mm = 25.0",
            "square_mm = 25.0\nsquare_cm = 2.5",
            "c.toml:36: invalid TOML: unknown field `square_cm`",
        ),
        (
            "images_used = 8",
            "images_used = 8.5",
            "c.toml:29: invalid TOML: ",
        ),
        (
            "width_px = 3840",
            "width_px = -1",
            "c.toml:10: invalid TOML: ",
        ),
        (
            "camera_id = \"ceiling-left\"",
            "camera_id = \"ceiling left\"",
            "c.toml:9: camera id \"ceiling left\": must be 1 to 64 letters, digits, '-' or '_'",
        ),
        (
            "camera_id = \"ceiling-left\"",
            "camera_id = \"../etc\"",
            "c.toml:9: camera id \"../etc\": must be 1 to 64",
        ),
        (
            "width_px = 3840",
            "width_px = 0",
            "c.toml:10: width_px = 0: must be positive and finite",
        ),
        (
            "fx_px = 1500.25",
            "fx_px = -1500.25",
            "c.toml:14: [intrinsics]: fx_px = -1500.25: must be positive and finite",
        ),
        (
            "fy_px = 1499.75",
            "fy_px = nan",
            "c.toml:15: [intrinsics]: fy_px = NaN: must be positive and finite",
        ),
        (
            "fx_px = 1500.25",
            "fx_px = inf",
            "c.toml:14: [intrinsics]: fx_px = inf: must be positive and finite",
        ),
        (
            "cx_px = 1919.5",
            "cx_px = 3840.0",
            "c.toml:16: [intrinsics]: cx_px = 3840 px lies outside the image, which spans -0.5 to \
             3839.5 px",
        ),
        (
            "cy_px = 1079.5",
            "cy_px = -1",
            "c.toml:17: [intrinsics]: cy_px = -1 px lies outside the image, which spans -0.5 to \
             2159.5 px",
        ),
        (
            "model = \"brown_conrady\"",
            "model = \"plumb_bob\"",
            "c.toml:20: [distortion]: unknown distortion model \"plumb_bob\"; the models are none, \
             brown_conrady, rational and kannala_brandt",
        ),
        (
            "model = \"brown_conrady\"",
            "model = \"rational\"",
            "c.toml:20: [distortion]: distortion model rational needs coefficient k4",
        ),
        (
            "model = \"brown_conrady\"",
            "model = \"kannala_brandt\"",
            "c.toml:23: [distortion]: distortion model kannala_brandt has no coefficient p1",
        ),
        (
            "k2 = 0.043",
            "k2 = -inf",
            "c.toml:22: [distortion]: k2 = -inf: must be a finite number",
        ),
        (
            "k3 = -0.0031",
            "k7 = 1.0",
            "c.toml:25: invalid TOML: unknown field `k7`",
        ),
        (
            "rms_px = 0.231",
            "rms_px = -0.231",
            "c.toml:28: [quality]: rms_px = -0.231: must be zero or more and finite",
        ),
        (
            "images_used = 8",
            "images_used = 0",
            "c.toml:30: [quality]: per_image_rms_px has 8 entries, but images_used = 0",
        ),
        (
            "images_used = 8",
            "images_used = 9",
            "c.toml:30: [quality]: per_image_rms_px has 8 entries, but images_used = 9",
        ),
        (
            "0.24, 0.18,",
            "0.24, -0.18,",
            "c.toml:32: [quality]: per_image_rms_px = -0.18: must be zero or more and finite",
        ),
        (
            "[9, 6]",
            "[9, 6, 4]",
            "c.toml:34: [quality]: board_inner_corners has 3 entries, expected 2",
        ),
        (
            "[9, 6]",
            "[9, 0]",
            "c.toml:34: [quality]: board_inner_corners = 0: must be positive and finite",
        ),
        (
            "square_mm = 25.0",
            "square_mm = 0.0",
            "c.toml:35: [quality]: square_mm = 0: must be positive and finite",
        ),
        (
            "[1000.0, 2000.0, 2500.0]",
            "[1000.0, 2000.0]",
            "c.toml:39: [yard_from_camera]: translation_mm has 2 entries, expected 3",
        ),
        (
            "[1000.0, 2000.0, 2500.0]",
            "[1000.0, 2000.0, nan]",
            "c.toml:39: [yard_from_camera]: translation_mm = NaN: must be a finite number",
        ),
        (
            "    [0.0, 0.0, -1.0],\n",
            "",
            "c.toml:40: [yard_from_camera]: rotation has 2 entries, expected 3",
        ),
        (
            "[0.0, 0.0, -1.0]",
            "[0.0, 0.0]",
            "c.toml:43: [yard_from_camera]: rotation has 2 entries, expected 3",
        ),
        (
            "[0.0, 0.0, -1.0]",
            "[0.0, 0.0, 1.0]",
            "c.toml:40: [yard_from_camera]: not a proper rotation: ",
        ),
        (
            "[0.0, 0.0, -1.0]",
            "[0.0, 0.0, -1.001]",
            "c.toml:40: [yard_from_camera]: not a proper rotation: |RᵀR − I| = 2.000999",
        ),
        (
            "fit_rms_px = 0.4",
            "fit_rms_px = -0.4",
            "c.toml:45: [yard_from_camera]: fit_rms_px = -0.4: must be zero or more and finite",
        ),
    ];

    /// As [`CAMERA_ERRORS`], on [`STEREO_TOML`] named `s.toml`.
    const STEREO_ERRORS: &[(&str, &str, &str)] = &[
        (
            "pairs_used = 13\n",
            "",
            "s.toml:1: invalid TOML: missing field `pairs_used`",
        ),
        (
            "left_camera_id = \"left\"",
            "left_camera_id = \"\"",
            "s.toml:7: camera id \"\": must be 1 to 64 letters, digits, '-' or '_'",
        ),
        (
            "right_camera_id = \"right\"",
            "right_camera_id = \"left\"",
            "s.toml:8: both cameras are \"left\"",
        ),
        (
            "epipolar_rms_px = 0.12",
            "epipolar_rms_px = -0.12",
            "s.toml:10: epipolar_rms_px = -0.12: must be zero or more and finite",
        ),
        (
            "pairs_used = 13",
            "pairs_used = 0",
            "s.toml:11: pairs_used = 0: must be positive and finite",
        ),
        (
            "[1.0, 0.0, 0.0]",
            "[1.0, 0.1, 0.0]",
            "s.toml:15: [right_from_left]: not a proper rotation: |RᵀR − I| = 1e-1, det = 1 \
             (tolerance 1e-6)",
        ),
        (
            "[0.0, 1.0, 0.0]",
            "[0.0, nan, 0.0]",
            "s.toml:17: [right_from_left]: rotation = NaN: must be a finite number",
        ),
    ];

    /// As [`CAMERA_ERRORS`], on [`STITCH_TOML`] named `h.toml`.
    const STITCH_ERRORS: &[(&str, &str, &str)] = &[
        (
            "to = \"ceiling-right\"",
            "to = \"ceiling-left\"",
            "h.toml:10: both cameras are \"ceiling-left\"",
        ),
        (
            "inliers = 412",
            "inliers = 3",
            "h.toml:11: inliers = 3: a homography needs at least 4",
        ),
        (
            "matches = 530",
            "matches = 400",
            "h.toml:12: inliers = 412 exceeds matches = 400",
        ),
        (
            "    [0.0, 0.0, 1.0],",
            "    [0.0, 0.0, 0.0],",
            "h.toml:14: h is singular: |det h| / |h|³ = 0e0, at least 1e-12 is needed",
        ),
        (
            "[0.0, 1.0, 4.5]",
            "[0.0, 1.0]",
            "h.toml:16: h has 2 entries, expected 3",
        ),
        (
            "rms_px = 0.8",
            "rms_px = inf",
            "h.toml:13: rms_px = inf: must be zero or more and finite",
        ),
        (
            "mm_per_px = 3.0",
            "mm_per_px = 0.0",
            "h.toml:21: [panorama]: mm_per_px = 0: must be positive and finite",
        ),
        (
            "origin_mm = [-150.0, 3150.0]",
            "origin_mm = [-150.0, 3150.0, 0.0]",
            "h.toml:22: [panorama]: origin_mm has 3 entries, expected 2",
        ),
        (
            "height_px = 1100",
            "height_px = 0",
            "h.toml:24: [panorama]: height_px = 0: must be positive and finite",
        ),
        (
            "plane_z_mm = 45.0",
            "plane_z_mm = nan",
            "h.toml:25: [panorama]: plane_z_mm = NaN: must be a finite number",
        ),
    ];

    /// Runs a table of edits through `parse`; returns the errors.
    fn run_error_table<T: fmt::Debug>(
        name: &str,
        fixture: &str,
        table: &[(&str, &str, &str)],
        parse: impl Fn(&str, &str) -> Result<T, CalibrationFileError>,
    ) -> Vec<CalibrationFileError> {
        table
            .iter()
            .map(|&(from, to, expected)| {
                let text = edited(fixture, from, to);
                let error = parse(name, &text).unwrap_err();
                let message = error.to_string();
                assert!(
                    message.starts_with(expected),
                    "{from:?} → {to:?}:\n  got      {message}\n  expected {expected}"
                );
                error
            })
            .collect()
    }

    fn toml_errors() -> Vec<CalibrationFileError> {
        let mut errors = run_error_table("c.toml", CAMERA_TOML, CAMERA_ERRORS, |f, t| {
            CameraCalibration::from_toml_str(f, t)
        });
        errors.extend(run_error_table(
            "s.toml",
            STEREO_TOML,
            STEREO_ERRORS,
            StereoCalibration::from_toml_str,
        ));
        errors.extend(run_error_table(
            "h.toml",
            STITCH_TOML,
            STITCH_ERRORS,
            StitchCalibration::from_toml_str,
        ));
        errors
    }

    #[test]
    fn toml_errors_name_the_line_the_table_and_the_problem() {
        let errors = toml_errors();
        assert_eq!(
            errors.len(),
            CAMERA_ERRORS.len() + STEREO_ERRORS.len() + STITCH_ERRORS.len()
        );
        // The improper rotation reports its determinant.
        assert!(errors.iter().any(|e| matches!(
            e.problem,
            CalibrationProblem::NotARotation { determinant, .. } if (determinant + 1.0).abs() < 1e-12
        )));
    }

    // -----------------------------------------------------------------------------------------
    // OpenCV YAML.

    #[test]
    #[allow(
        clippy::excessive_precision,
        reason = "the digits as OpenCV wrote them"
    )]
    fn the_real_opencv_file_reads() {
        let text = LEFT_INTRINSICS_YML.to_owned();
        let calibration = opencv_yaml_from_str("left_intrinsics.yml", &text).unwrap();
        assert_eq!(
            calibration,
            OpenCvCalibration {
                camera: CameraModel {
                    intrinsics: Intrinsics {
                        fx_px: 535.91573396163199,
                        fy_px: 535.91573396163199,
                        cx_px: 342.28315473308373,
                        cy_px: 235.57082909788173,
                        width_px: 640,
                        height_px: 480,
                    },
                    distortion: Distortion::BrownConrady {
                        k1: -0.26637260909660682,
                        k2: -0.038588898922304653,
                        p1: 0.0017831947042852964,
                        p2: -0.00028122100441115472,
                        k3: 0.23839153080878486,
                    },
                },
                avg_reprojection_error_px: Some(0.39259098975581364),
            }
        );
    }

    #[test]
    fn the_export_of_the_real_file_repeats_its_matrices_verbatim() {
        let text = LEFT_INTRINSICS_YML.to_owned();
        let calibration = opencv_yaml_from_str("left_intrinsics.yml", &text).unwrap();
        let written =
            opencv_yaml_to_string(&calibration.camera, calibration.avg_reprojection_error_px);
        // From `camera_matrix:` to `avg_reprojection_error: …` the export is OpenCV's own text.
        let start = text.find("camera_matrix:").unwrap();
        let end = text.find("per_view_reprojection_errors:").unwrap();
        assert!(written.contains(&text[start..end]), "{written}");
        assert!(written.starts_with("%YAML:1.0\n---\n"));
        let reread = opencv_yaml_from_str("written.yml", &written);
        assert_eq!(reread, Ok(calibration));
    }

    #[test]
    fn the_export_is_opencv_filestorage_text() {
        let camera = CameraModel {
            intrinsics: Intrinsics {
                fx_px: 500.0,
                fy_px: 500.5,
                cx_px: 319.5,
                cy_px: 239.25,
                width_px: 640,
                height_px: 480,
            },
            distortion: Distortion::KannalaBrandt {
                k1: 0.1,
                k2: -0.01,
                k3: 0.0,
                k4: 1e-5,
            },
        };
        let expected = "%YAML:1.0
---
# yardmaster camera model: OpenCV's pixel convention and distortion formulas.
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 500., 0., 3.1950000000000000e+02, 0., 5.0050000000000000e+02,
       2.3925000000000000e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 4
   cols: 1
   dt: d
   data: [ 1.0000000000000001e-01, -1.0000000000000000e-02, 0.,
       1.0000000000000001e-05 ]
distortion_model: kannala_brandt
";
        assert_eq!(opencv_yaml_to_string(&camera, None), expected);
        let reread = opencv_yaml_from_str("fisheye.yml", expected).unwrap();
        assert_eq!(reread.camera, camera);
        assert_eq!(reread.avg_reprojection_error_px, None);
    }

    #[test]
    #[allow(
        clippy::excessive_precision,
        reason = "the digits as OpenCV wrote them"
    )]
    fn numbers_are_formatted_as_opencv_formats_them() {
        for (value, text) in [
            (535.91573396163199, "5.3591573396163199e+02"),
            (-0.26637260909660682, "-2.6637260909660682e-01"),
            (0.1, "1.0000000000000001e-01"),
            (0.0, "0."),
            (-0.0, "0."),
            (1.0, "1."),
            (-3.0, "-3."),
            (2_147_483_647.0, "2147483647."),
            (2_147_483_648.0, "2.1474836480000000e+09"),
            (1e300, "1.0000000000000001e+300"),
            (5e-324, "4.9406564584124654e-324"),
            (f64::NAN, ".Nan"),
            (f64::INFINITY, ".Inf"),
            (f64::NEG_INFINITY, "-.Inf"),
        ] {
            assert_eq!(opencv_f64(value), text);
            let back = yaml_number(text).unwrap();
            assert!(back == value || (back.is_nan() && value.is_nan()), "{text}");
        }
    }

    #[test]
    fn an_opencv_5_file_with_every_kind_of_node_reads() {
        let calibration = opencv_yaml_from_str("opencv5.yml", OPENCV5_YML).unwrap();
        assert_eq!(
            calibration.camera.intrinsics,
            Intrinsics {
                fx_px: 1500.123456789,
                fy_px: 1499.9,
                cx_px: 959.5,
                cy_px: 539.5,
                width_px: 1920,
                height_px: 1080,
            }
        );
        assert_eq!(
            calibration.camera.distortion,
            Distortion::Rational {
                k1: -0.1,
                k2: 0.01,
                p1: 0.0001,
                p2: -0.0002,
                k3: 0.001,
                k4: 0.2,
                k5: -0.03,
                k6: 0.004,
            }
        );
        assert_eq!(calibration.avg_reprojection_error_px, Some(0.25));
    }

    #[test]
    fn the_yaml_parser_builds_the_tree_opencv_wrote() {
        let entries = parse_yaml("opencv5.yml", OPENCV5_YML).unwrap();
        let keys: Vec<&str> = entries.iter().map(|e| e.key.as_str()).collect();
        assert_eq!(
            keys,
            [
                "calibration_time",
                "image_width",
                "image_height",
                "camera_matrix",
                "distortion_coefficients",
                "avg_reprojection_error",
                "flags",
                "nested",
                "list",
                "flowseq",
                "nd",
                "per_view",
                "neg",
                "nan",
                "inf",
                "big",
                "intlike",
            ]
        );
        let scalar = |text: &str, quoted: bool| YamlValue::Scalar {
            text: text.to_owned(),
            quoted,
        };
        let node = |line, value| YamlNode {
            line,
            tag: None,
            value,
        };
        let entry = |key: &str, line, value| YamlEntry {
            key: key.to_owned(),
            line,
            node: node(line, value),
        };
        let get = |key: &str| find_entry(&entries, key).unwrap();
        assert_eq!(
            get("calibration_time").node.value,
            scalar("Mon 01 Jan 2024 10:00:00", true)
        );
        assert_eq!(
            get("nested").node.value,
            YamlValue::Map(vec![
                entry("a", 22, scalar("1", false)),
                entry("b", 23, scalar("two words", false)),
                entry(
                    "seq",
                    24,
                    YamlValue::Seq(vec![
                        node(25, scalar("1.5", false)),
                        node(26, scalar("2", false)),
                    ])
                ),
            ])
        );
        assert_eq!(
            get("list").node.value,
            YamlValue::Seq(vec![
                node(28, scalar("3", false)),
                node(29, scalar("x", false)),
                node(30, YamlValue::Map(vec![entry("k", 31, scalar("5", false))])),
            ])
        );
        let YamlValue::Seq(flow) = &get("flowseq").node.value else {
            panic!("{:?}", get("flowseq"));
        };
        assert_eq!(flow.len(), 11);
        assert_eq!(flow[10], node(34, scalar("11.", false)));
        assert_eq!(get("nd").node.tag.as_deref(), Some("!!opencv-matrix"));
        assert_eq!(
            get("per_view").node.tag.as_deref(),
            Some("!!opencv-nd-matrix")
        );
        assert_eq!(get("intlike").node, node(49, scalar("3.", false)));
    }

    #[test]
    fn the_yaml_parser_reads_flow_mappings_block_scalars_and_inline_sequences() {
        let text = "# a comment first
a: { x: 1, 'y z': [ 2, 3 ], w: }
b: |
   two
   lines
c:
- - 1
  - 2
- k: v
  l: w
d:
   [ 4 ]
e: \"tab\\there \\u00e9\" # comment
f: it's # an apostrophe is not a quote
...
ignored after the end: [
";
        let entries = parse_yaml("misc.yml", text).unwrap();
        let scalar = |text: &str, quoted: bool| YamlValue::Scalar {
            text: text.to_owned(),
            quoted,
        };
        let value = |key: &str| find_entry(&entries, key).unwrap().node.value.clone();
        let YamlValue::Map(a) = value("a") else {
            panic!("{:?}", value("a"));
        };
        assert_eq!(
            a.iter().map(|e| e.key.as_str()).collect::<Vec<_>>(),
            ["x", "y z", "w"]
        );
        assert_eq!(a[2].node.value, YamlValue::Null);
        assert_eq!(value("b"), scalar("two\nlines", true));
        let YamlValue::Seq(c) = value("c") else {
            panic!("{:?}", value("c"));
        };
        assert_eq!(c.len(), 2);
        assert!(matches!(&c[0].value, YamlValue::Seq(inner) if inner.len() == 2));
        assert!(matches!(&c[1].value, YamlValue::Map(inner) if inner.len() == 2));
        assert!(matches!(value("d"), YamlValue::Seq(items) if items.len() == 1));
        assert_eq!(value("e"), scalar("tab\there é", true));
        assert_eq!(value("f"), scalar("it's", false));
        assert_eq!(entries.len(), 6);
    }

    #[test]
    fn a_fisheye_file_needs_its_lens_named() {
        // Four coefficients read as Brown–Conrady by count…
        let by_count = opencv_yaml_from_str("fisheye.yml", OPENCV5_FISHEYE_YML).unwrap();
        assert_eq!(
            by_count.camera.distortion,
            Distortion::BrownConrady {
                k1: 0.01,
                k2: -0.002,
                p1: 0.0003,
                p2: -0.00004,
                k3: 0.0,
            }
        );
        // … and as Kannala–Brandt when the lens is named, from `K` and `D`.
        let fisheye =
            opencv_yaml_from_str_with_lens("fisheye.yml", OPENCV5_FISHEYE_YML, OpenCvLens::Fisheye)
                .unwrap();
        assert_eq!(
            fisheye.camera.distortion,
            Distortion::KannalaBrandt {
                k1: 0.01,
                k2: -0.002,
                k3: 0.0003,
                k4: -0.00004,
            }
        );
        assert_eq!(fisheye.camera.intrinsics, by_count.camera.intrinsics);
        // The export names its model, so it reads back as fisheye without being told.
        let written = opencv_yaml_to_string(&fisheye.camera, None);
        assert_eq!(opencv_yaml_from_str("w.yml", &written), Ok(fisheye));
    }

    /// `(edit from, edit to, message)` on [`SMALL_YML`], named `f.yml`, read by count.
    const YAML_ERRORS: &[(&str, &str, &str)] = &[
        (
            "   rows: 3",
            "\trows: 3",
            "f.yml:6: invalid YAML: a tab in the indentation (YAML indents with spaces)",
        ),
        (
            "image_height: 480",
            "  image_height: 480",
            "f.yml:4: invalid YAML: unexpected indentation",
        ),
        (
            "image_height: 480",
            "image_height 480",
            "f.yml:4: invalid YAML: expected `key: value`",
        ),
        (
            "0., 0., 1. ]",
            "0., 0., 1.",
            "f.yml:11: invalid YAML: expected `,` or `]`",
        ),
        (
            "0.001, -0.0005, 0. ]\navg_reprojection_error: 0.3\n",
            "0.001,\n",
            "f.yml:15: invalid YAML: a `[` that is not closed",
        ),
        (
            "0.3\n",
            "0.3\n---\nx: 1\n",
            "f.yml:17: invalid YAML: a second document (one is read)",
        ),
        (
            "0.3\n",
            "0.3\n%TAG ! x\n",
            "f.yml:17: invalid YAML: a directive inside the document",
        ),
        (
            "dt: d",
            "dt: \"d",
            "f.yml:8: invalid YAML: a quoted string that is not closed on its line",
        ),
        (
            "dt: d",
            "dt: \"\\q\"",
            "f.yml:8: invalid YAML: an unknown escape in a string",
        ),
        (
            "dt: d",
            "dt: \"d\" d",
            "f.yml:8: invalid YAML: unexpected text after a quoted string",
        ),
        (
            "1. ]",
            "1. ] x",
            "f.yml:10: invalid YAML: unexpected text after a flow collection",
        ),
        (
            "[ 500.,",
            "[ 500.,,",
            "f.yml:9: invalid YAML: expected a value",
        ),
        (
            "dt: d",
            "dt: { [1]: 2 }",
            "f.yml:8: invalid YAML: a flow mapping's key must be a scalar",
        ),
        (
            "dt: d",
            "dt: { a: 1 ]",
            "f.yml:8: invalid YAML: expected `,` or `}`",
        ),
        (
            "avg_reprojection_error: 0.3",
            "deep: [[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]",
            "f.yml:16: collections nested deeper than 32 levels",
        ),
        (
            "0.3\n",
            "0.3\nimage_width: 640\n",
            "f.yml:17: duplicate key \"image_width\" (first defined on line 3)",
        ),
        (
            "   cols: 3\n",
            "   cols: 3\n   cols: 3\n",
            "f.yml:8: camera_matrix: duplicate key \"cols\" (first defined on line 7)",
        ),
        (
            "image_height: 480\n",
            "",
            "f.yml:1: missing key image_height",
        ),
        (
            "camera_matrix:",
            "camera_matrx:",
            "f.yml:1: missing key camera_matrix",
        ),
        ("   dt: d\n", "", "f.yml:5: camera_matrix: missing key dt"),
        (
            "0.3\n",
            "0.3\nK: 1\n",
            "f.yml:17: K: both camera_matrix and its alias K are given",
        ),
        (
            "camera_matrix: !!opencv-matrix",
            "camera_matrix: !!opencv-nd-matrix",
            "f.yml:5: camera_matrix: not an !!opencv-matrix",
        ),
        (
            "rows: 3",
            "rows: 3.5",
            "f.yml:6: camera_matrix: rows = 3.5: not a whole number",
        ),
        (
            "image_width: 640",
            "image_width: -640",
            "f.yml:3: image_width = -640: not a whole number",
        ),
        (
            "image_width: 640",
            "image_width: 0",
            "f.yml:3: image_width = 0: must be positive and finite",
        ),
        (
            "500., 239.5",
            "500., abc",
            "f.yml:10: camera_matrix: data = abc: not a number",
        ),
        (
            "avg_reprojection_error: 0.3",
            "avg_reprojection_error: \"0.3\"",
            "f.yml:16: avg_reprojection_error = \"0.3\": not a number",
        ),
        (
            "avg_reprojection_error: 0.3",
            "avg_reprojection_error: -0.3",
            "f.yml:16: avg_reprojection_error = -0.3: must be zero or more and finite",
        ),
        (
            "[ -0.25,",
            "[ .Nan,",
            "f.yml:15: distortion_coefficients: data = NaN: must be a finite number",
        ),
        (
            "dt: d",
            "dt: \"2d\"",
            "f.yml:8: camera_matrix: dt = 2d: only single-channel matrices",
        ),
        (
            "dt: d",
            "dt: [d]",
            "f.yml:8: camera_matrix: invalid YAML: dt is a sequence, expected text",
        ),
        (
            "data: [ -0.25, 0.07, 0.001, -0.0005, 0. ]",
            "data: 5",
            "f.yml:15: distortion_coefficients: invalid YAML: data is 5, expected a sequence",
        ),
        (
            "rows: 5",
            "rows: 6",
            "f.yml:15: distortion_coefficients: 5 data values for a 6×1 matrix",
        ),
        (
            "rows: 3\n   cols: 3",
            "rows: 1\n   cols: 9",
            "f.yml:5: camera_matrix: 1×9, expected 3×3",
        ),
        (
            "[ 500., 0., 319.5,",
            "[ 500., 0.5, 319.5,",
            "f.yml:9: camera_matrix: element (0, 1) = 0.5, expected 0: a camera matrix is [[fx, 0, \
             cx], [0, fy, cy], [0, 0, 1]] (no skew)",
        ),
        (
            "0., 0., 1. ]",
            "0., 0., 2. ]",
            "f.yml:10: camera_matrix: element (2, 2) = 2, expected 1",
        ),
        (
            "[ 500., 0.,",
            "[ -500., 0.,",
            "f.yml:9: camera_matrix: fx_px = -500: must be positive and finite",
        ),
        (
            "319.5",
            "640.",
            "f.yml:9: camera_matrix: cx_px = 640 px lies outside the image, which spans -0.5 to \
             639.5 px",
        ),
        (
            "0.3\n",
            "0.3\ndistortion_model: plumb_bob\n",
            "f.yml:17: distortion_model: unknown distortion model \"plumb_bob\"",
        ),
        (
            "0.3\n",
            "0.3\ndistortion_model: none\n",
            "f.yml:11: distortion_coefficients: coefficient 0 = -0.25: distortion_model none has \
             every coefficient zero",
        ),
        (
            "0.3\n",
            "0.3\ndistortion_model: rational\n",
            "f.yml:11: distortion_coefficients: 5 distortion coefficients; rational takes 8",
        ),
        (
            "rows: 5\n   cols: 1\n   dt: d\n   data: [ -0.25, 0.07, 0.001, -0.0005, 0. ]",
            "rows: 2\n   cols: 3\n   dt: d\n   data: [ -0.25, 0.07, 0.001, -0.0005, 0., 0. ]",
            "f.yml:11: distortion_coefficients: 2×3, expected 1×n or n×1",
        ),
        (
            "rows: 5\n   cols: 1\n   dt: d\n   data: [ -0.25, 0.07, 0.001, -0.0005, 0. ]",
            "rows: 1\n   cols: 14\n   dt: d\n   data: [ 0., 0., 0., 0., 0., 0., 0., 0., 0., 0., 0., 0., 0., 0. ]",
            "f.yml:11: distortion_coefficients: 14 distortion coefficients; OpenCV's pinhole \
             calibration takes 4 or 5 (brown_conrady) or 8 (rational); 12 and 14 (thin prism, \
             tilted sensor) are not supported",
        ),
        (
            "image_width: 640\n",
            "- 1\n",
            "f.yml:3: invalid YAML: the document must be a mapping",
        ),
    ];

    /// As [`YAML_ERRORS`], read with [`OpenCvLens::Fisheye`].
    const YAML_FISHEYE_ERRORS: &[(&str, &str, &str)] = &[
        (
            "0.3\n",
            "0.3\n",
            "f.yml:11: distortion_coefficients: 5 distortion coefficients; kannala_brandt takes 4",
        ),
        (
            "0.3\n",
            "0.3\ndistortion_model: brown_conrady\n",
            "f.yml:17: distortion_model: distortion_model brown_conrady contradicts the fisheye lens \
             asked for",
        ),
    ];

    fn yaml_errors() -> Vec<CalibrationFileError> {
        let mut errors = run_error_table("f.yml", SMALL_YML, YAML_ERRORS, opencv_yaml_from_str);
        errors.extend(run_error_table(
            "f.yml",
            SMALL_YML,
            YAML_FISHEYE_ERRORS,
            |f, t| opencv_yaml_from_str_with_lens(f, t, OpenCvLens::Fisheye),
        ));
        errors
    }

    #[test]
    fn yaml_errors_name_the_line_the_key_and_the_problem() {
        let errors = yaml_errors();
        assert_eq!(errors.len(), YAML_ERRORS.len() + YAML_FISHEYE_ERRORS.len());
        // The unedited fixture reads, by count as Brown–Conrady.
        let small = opencv_yaml_from_str("f.yml", SMALL_YML).unwrap();
        assert!(
            matches!(small.camera.distortion, Distortion::BrownConrady { k3, .. } if k3 == 0.0)
        );
    }

    #[test]
    fn every_error_variant_is_reached_by_a_bad_file() {
        let reached: BTreeSet<&str> = toml_errors()
            .iter()
            .chain(&yaml_errors())
            .map(|e| variant_name(&e.problem))
            .collect();
        assert_eq!(reached.len(), VARIANT_COUNT, "reached only {reached:?}");
    }

    #[test]
    fn four_pinhole_coefficients_are_brown_conrady_with_k3_zero() {
        let text = edited(
            &edited(SMALL_YML, "rows: 5", "rows: 4"),
            "-0.0005, 0. ]",
            "-0.0005 ]",
        );
        let calibration = opencv_yaml_from_str("four.yml", &text).unwrap();
        assert_eq!(
            calibration.camera.distortion,
            Distortion::BrownConrady {
                k1: -0.25,
                k2: 0.07,
                p1: 0.001,
                p2: -0.0005,
                k3: 0.0,
            }
        );
    }

    #[test]
    fn a_file_without_distortion_reads_back_as_none() {
        let camera = CameraModel {
            distortion: Distortion::None,
            ..opencv_yaml_from_str("f.yml", SMALL_YML).unwrap().camera
        };
        let written = opencv_yaml_to_string(&camera, Some(0.0));
        assert!(
            written.contains("data: [ 0., 0., 0., 0., 0. ]"),
            "{written}"
        );
        let reread = opencv_yaml_from_str("none.yml", &written).unwrap();
        assert_eq!(reread.camera, camera);
        assert_eq!(reread.avg_reprojection_error_px, Some(0.0));
    }

    // -----------------------------------------------------------------------------------------
    // Fuzz bodies and their corpus.

    #[test]
    fn the_fuzz_bodies_accept_the_fixtures_and_refuse_junk() {
        let real = LEFT_INTRINSICS_YML.as_bytes().to_vec();
        for accepted in [
            real.as_slice(),
            SMALL_YML.as_bytes(),
            OPENCV5_YML.as_bytes(),
            OPENCV5_FISHEYE_YML.as_bytes(),
        ] {
            assert!(fuzz_opencv_yaml(accepted));
        }
        for accepted in [CAMERA_TOML, STEREO_TOML, STITCH_TOML] {
            assert!(fuzz_calibration_toml(accepted.as_bytes()));
        }
        for junk in [&b"\xff\xfe"[..], b"", b"key: [", CAMERA_TOML.as_bytes()] {
            assert!(!fuzz_opencv_yaml(junk));
        }
        assert!(!fuzz_calibration_toml(SMALL_YML.as_bytes()));
        assert!(!fuzz_calibration_toml(b"\xff"));
    }

    // -----------------------------------------------------------------------------------------
    // Properties.

    /// Any finite `f64`, from random bits: subnormals, huge exponents and negative zero too.
    fn finite() -> impl Strategy<Value = f64> {
        any::<u64>()
            .prop_map(f64::from_bits)
            .prop_filter("finite", |v| v.is_finite())
    }

    fn non_negative() -> impl Strategy<Value = f64> {
        finite().prop_map(f64::abs)
    }

    fn positive() -> impl Strategy<Value = f64> {
        non_negative().prop_filter("positive", |v| *v > 0.0)
    }

    fn camera_id() -> impl Strategy<Value = String> {
        "[A-Za-z0-9_-]{1,24}"
    }

    fn intrinsics() -> impl Strategy<Value = Intrinsics> {
        (
            1..=20_000_u32,
            1..=20_000_u32,
            positive(),
            positive(),
            0.0..=1.0_f64,
            0.0..=1.0_f64,
        )
            .prop_map(|(width_px, height_px, fx_px, fy_px, u, v)| Intrinsics {
                fx_px,
                fy_px,
                cx_px: -HALF_PIXEL_PX + u * f64::from(width_px),
                cy_px: -HALF_PIXEL_PX + v * f64::from(height_px),
                width_px,
                height_px,
            })
    }

    fn distortion() -> impl Strategy<Value = Distortion> {
        prop_oneof![
            Just(Distortion::None),
            prop::array::uniform5(finite()).prop_map(|[k1, k2, p1, p2, k3]| {
                Distortion::BrownConrady { k1, k2, p1, p2, k3 }
            }),
            prop::array::uniform8(finite()).prop_map(|[k1, k2, p1, p2, k3, k4, k5, k6]| {
                Distortion::Rational {
                    k1,
                    k2,
                    p1,
                    p2,
                    k3,
                    k4,
                    k5,
                    k6,
                }
            }),
            prop::array::uniform4(finite())
                .prop_map(|[k1, k2, k3, k4]| Distortion::KannalaBrandt { k1, k2, k3, k4 }),
        ]
    }

    fn camera_model() -> impl Strategy<Value = CameraModel> {
        (intrinsics(), distortion()).prop_map(|(intrinsics, distortion)| CameraModel {
            intrinsics,
            distortion,
        })
    }

    fn rigid() -> impl Strategy<Value = IsometryMatrix3<f64>> {
        let angle = -std::f64::consts::PI..std::f64::consts::PI;
        (
            angle.clone(),
            angle.clone(),
            angle,
            prop::array::uniform3(finite()),
        )
            .prop_map(|(roll, pitch, yaw, [x, y, z])| {
                IsometryMatrix3::from_parts(
                    Translation3::new(x, y, z),
                    Rotation3::from_euler_angles(roll, pitch, yaw),
                )
            })
    }

    fn camera_calibration() -> impl Strategy<Value = CameraCalibration> {
        let quality = (
            non_negative(),
            prop::collection::vec(non_negative(), 1..40),
            prop::array::uniform2(1..=40_u32),
            positive(),
            prop::option::of(any::<String>()),
        )
            .prop_map(
                |(rms_px, per_image_rms_px, board_inner_corners, square_mm, source)| {
                    CalibrationQuality {
                        rms_px,
                        images_used: u32::try_from(per_image_rms_px.len()).unwrap(),
                        per_image_rms_px,
                        board_inner_corners,
                        square_mm,
                        source,
                    }
                },
            );
        let plate_pose = prop::option::of(
            (
                rigid(),
                prop::option::of(non_negative()),
                prop::option::of(non_negative()),
            )
                .prop_map(|(yard_from_camera, fit_rms_px, fit_rms_mm)| PlatePose {
                    yard_from_camera,
                    fit_rms_px,
                    fit_rms_mm,
                }),
        );
        (camera_id(), camera_model(), quality, plate_pose).prop_map(
            |(camera_id, camera, quality, plate_pose)| CameraCalibration {
                camera_id,
                camera,
                quality,
                plate_pose,
            },
        )
    }

    fn stereo_calibration() -> impl Strategy<Value = StereoCalibration> {
        (
            camera_id(),
            camera_id(),
            rigid(),
            non_negative(),
            non_negative(),
            1..=u32::MAX,
        )
            .prop_filter("two cameras", |(left, right, ..)| left != right)
            .prop_map(
                |(
                    left_camera_id,
                    right_camera_id,
                    right_from_left,
                    rms_px,
                    epipolar_rms_px,
                    pairs_used,
                )| {
                    StereoCalibration {
                        left_camera_id,
                        right_camera_id,
                        right_from_left,
                        rms_px,
                        epipolar_rms_px,
                        pairs_used,
                    }
                },
            )
    }

    fn stitch_calibration() -> impl Strategy<Value = StitchCalibration> {
        let homography = prop::array::uniform9(-1e4..1e4_f64)
            .prop_map(|h| Matrix3::from_row_slice(&h))
            .prop_filter("regular", |h| {
                relative_determinant(h) >= HOMOGRAPHY_MIN_RELATIVE_DETERMINANT
            });
        let panorama = (
            positive(),
            prop::array::uniform2(finite()),
            1..=u32::MAX,
            1..=u32::MAX,
            finite(),
        )
            .prop_map(
                |(mm_per_px, origin_mm, width_px, height_px, plane_z_mm)| Panorama {
                    mm_per_px,
                    origin_mm,
                    width_px,
                    height_px,
                    plane_z_mm,
                },
            );
        (
            camera_id(),
            camera_id(),
            homography,
            MIN_HOMOGRAPHY_INLIERS..=100_000,
            0..=100_000_u32,
            non_negative(),
            panorama,
        )
            .prop_filter("two cameras", |(from, to, ..)| from != to)
            .prop_map(
                |(
                    from_camera_id,
                    to_camera_id,
                    to_from_from,
                    inliers,
                    outliers,
                    rms_px,
                    panorama,
                )| {
                    StitchCalibration {
                        from_camera_id,
                        to_camera_id,
                        to_from_from,
                        inliers,
                        matches: inliers + outliers,
                        rms_px,
                        panorama,
                    }
                },
            )
    }

    /// `text` with a few bytes replaced, inserted or removed where `edits` say.
    fn mutated(text: &str, edits: &[(usize, u8, u8)]) -> Vec<u8> {
        let mut bytes = text.as_bytes().to_vec();
        for &(at, kind, byte) in edits {
            let at = at % (bytes.len() + 1);
            match kind % 3 {
                0 if at < bytes.len() => bytes[at] = byte,
                1 => bytes.insert(at, byte),
                _ if at < bytes.len() => {
                    bytes.remove(at);
                }
                _ => {}
            }
        }
        bytes
    }

    /// Bytes the mutations draw from: the formats' own punctuation, mostly.
    fn syntax_byte() -> impl Strategy<Value = u8> {
        prop::sample::select(b" \n\t:-[]{},#'\"!.%|>=0123456789e+aknx_".to_vec())
    }

    proptest! {
        #[test]
        fn camera_calibrations_round_trip_exactly(calibration in camera_calibration()) {
            let text = calibration.to_toml_string();
            prop_assert_eq!(CameraCalibration::from_toml_str("c.toml", &text), Ok(calibration));
        }

        #[test]
        fn stereo_calibrations_round_trip_exactly(calibration in stereo_calibration()) {
            let text = calibration.to_toml_string();
            prop_assert_eq!(StereoCalibration::from_toml_str("s.toml", &text), Ok(calibration));
        }

        #[test]
        fn stitch_calibrations_round_trip_exactly(calibration in stitch_calibration()) {
            let text = calibration.to_toml_string();
            prop_assert_eq!(StitchCalibration::from_toml_str("h.toml", &text), Ok(calibration));
        }

        #[test]
        fn opencv_yaml_round_trips_exactly(
            camera in camera_model(),
            avg_reprojection_error_px in prop::option::of(non_negative()),
        ) {
            let text = opencv_yaml_to_string(&camera, avg_reprojection_error_px);
            prop_assert_eq!(
                opencv_yaml_from_str("x.yml", &text),
                Ok(OpenCvCalibration { camera, avg_reprojection_error_px })
            );
        }

        #[test]
        fn rotations_off_by_rounding_are_restored_and_then_kept(
            rotation in rigid(),
            noise in prop::array::uniform9(-1e-7..1e-7_f64),
        ) {
            let noisy = rotation.rotation.matrix() + Matrix3::from_row_slice(&noise);
            let restored = proper_rotation(noisy).unwrap();
            let (orthogonality_error, determinant_error) = rotation_deviation(restored.matrix());
            prop_assert!(orthogonality_error <= ROTATION_KEPT_EXACTLY_TOLERANCE);
            prop_assert!(determinant_error <= ROTATION_KEPT_EXACTLY_TOLERANCE);
            prop_assert!((restored.matrix() - rotation.rotation.matrix()).amax() < 1e-6);
            prop_assert_eq!(proper_rotation(*restored.matrix()), Ok(restored));
        }

        #[test]
        fn the_yaml_fuzz_body_survives_yaml_like_text(
            text in "[ \\n\\t:\\-\\[\\]{},#'\"!.%|>a-z0-9]{0,300}",
        ) {
            let _ = fuzz_opencv_yaml(text.as_bytes());
        }

        #[test]
        fn the_yaml_fuzz_body_survives_mutated_files(
            edits in prop::collection::vec((any::<usize>(), any::<u8>(), syntax_byte()), 1..6),
        ) {
            let _ = fuzz_opencv_yaml(&mutated(SMALL_YML, &edits));
            let _ = fuzz_opencv_yaml(&mutated(OPENCV5_YML, &edits));
        }

        #[test]
        fn the_toml_fuzz_body_survives_mutated_files(
            edits in prop::collection::vec((any::<usize>(), any::<u8>(), syntax_byte()), 1..6),
        ) {
            for fixture in [CAMERA_TOML, STEREO_TOML, STITCH_TOML] {
                let _ = fuzz_calibration_toml(&mutated(fixture, &edits));
            }
        }
    }

    #[test]
    fn the_fixture_rotation_is_kept_bit_for_bit() {
        let rotation = camera_fixture()
            .plate_pose
            .unwrap()
            .yard_from_camera
            .rotation;
        assert_eq!(proper_rotation(*rotation.matrix()), Ok(rotation));
        // And it is what nalgebra makes of the world file's yaw 30°.
        let pose = Pose::from_yaw_pitch_roll_deg([0.0; 3], 30.0, 0.0, 0.0);
        let from_pose = pose.yard_from_camera.rotation.to_rotation_matrix();
        assert!((from_pose.matrix() - rotation.matrix()).amax() < 1e-15);
        assert_eq!(
            Vector3::z(),
            rotation.transpose() * (rotation * Vector3::z())
        );
    }
}
