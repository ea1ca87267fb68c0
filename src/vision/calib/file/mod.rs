//! The calibration files of the ceiling cameras (pure): one TOML file per camera, the stereo pair,
//! the stitch of the two views, and import and export of OpenCV's FileStorage YAML. This module
//! owns the files' types, the checks both readers share and the fuzz bodies; [`toml_text`] reads
//! and writes the TOML, [`opencv_yaml`] the YAML.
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

pub mod opencv_yaml;
pub mod toml_text;

#[cfg(test)]
mod tests;

use nalgebra::{IsometryMatrix3, Matrix3, Rotation3};

use crate::source::{BadValue, Duplicate, FileError};
use crate::vision::calib::file::opencv_yaml::{
    opencv_yaml_from_str, opencv_yaml_to_string, read_opencv_yaml,
};
use crate::vision::camera::{CameraModel, Intrinsics, Pose};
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
// Plausible ranges: every number of the files lies within one, or the file is refused with the
// range in the message (docs/calibration-format.md § Ranges has the table).

/// Defines a check that `value` is finite and within `min ..= max`, the range in its message.
macro_rules! plausible {
    ($(#[$doc:meta])* $name:ident, $min:literal ..= $max:literal $unit:literal) => {
        $(#[$doc])*
        pub(super) fn $name(field: &'static str, value: f64) -> Result<f64, BadValue> {
            BadValue::within(field, value, Plausible::new($min, $max, $unit))
        }
    };
}

/// Plausible ranges of the calibration files' numbers.
pub(super) mod range {
    use crate::source::{BadValue, Plausible};

    plausible!(
        /// An image's width or height: the still images' bound
        /// ([`crate::vision::image_file::MAX_IMAGE_SIDE_PX`]).
        image_side_px, 1.0 ..= 16384.0 "px"
    );
    plausible!(
        /// A panorama's width or height: [`crate::vision::stitch::MAX_PANORAMA_SIDE_PX`].
        panorama_side_px, 1.0 ..= 30000.0 "px"
    );
    plausible!(
        /// A focal length: from a fisheye on a tiny sensor to a narrow lens on a 16K one.
        focal_length_px, 10.0 ..= 100000.0 "px"
    );
    plausible!(
        /// A radial coefficient (k1–k6) or a fisheye one (Kannala–Brandt k1–k4).
        radial_coefficient, -1000.0 ..= 1000.0 "(a radial distortion coefficient)"
    );
    plausible!(
        /// A tangential coefficient (p1, p2): decentring is a small correction.
        tangential_coefficient, -1.0 ..= 1.0 "(a tangential distortion coefficient)"
    );
    plausible!(
        /// A reprojection or transfer error (RMS, per image, epipolar).
        error_px, 0.0 ..= 1000.0 "px"
    );
    plausible!(
        /// An error on the plate.
        error_mm, 0.0 ..= 10000.0 "mm"
    );
    plausible!(
        /// A chessboard square's side.
        square_mm, 1.0 ..= 1000.0 "mm"
    );
    plausible!(
        /// Inner corners along a chessboard's side.
        board_corners, 2.0 ..= 100.0 "corners"
    );
    plausible!(
        /// A coordinate of a translation (a camera's place, a stereo baseline), of a panorama's
        /// origin: within 100 m.
        position_mm, -100000.0 ..= 100000.0 "mm"
    );
    plausible!(
        /// A panorama's scale.
        mm_per_px, 0.01 ..= 100.0 "mm/px"
    );
    plausible!(
        /// The height of the panorama's plane.
        plane_z_mm, -10000.0 ..= 10000.0 "mm"
    );

    /// The check of the distortion coefficient `name`.
    pub(super) fn coefficient(name: &str) -> super::toml_text::Check {
        match name {
            "p1" | "p2" => tangential_coefficient,
            _ => radial_coefficient,
        }
    }
}

/// Every coefficient of `distortion` within its range.
fn check_distortion(distortion: &crate::vision::camera::Distortion) -> Result<(), BadValue> {
    let names = distortion.model().coefficient_names();
    for (name, value) in names.iter().zip(distortion.coefficients()) {
        range::coefficient(name)(name, value)?;
    }
    Ok(())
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

/// Focal lengths within [`range::focal_length_px`], the principal point finite and inside the
/// image.
fn check_intrinsics(i: &Intrinsics) -> Result<(), (IntrinsicsField, CalibrationProblem)> {
    range::focal_length_px("fx_px", i.fx_px).map_err(|e| (IntrinsicsField::Fx, e.into()))?;
    range::focal_length_px("fy_px", i.fy_px).map_err(|e| (IntrinsicsField::Fy, e.into()))?;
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
