use super::opencv_yaml::*;
use super::*;
use nalgebra::{Point3, Translation3, Vector3};
use proptest::prelude::*;
use std::collections::BTreeSet;
use std::fmt;

use crate::vision::camera::Distortion;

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
const LEFT_INTRINSICS_YML: &str = include_str!("../../../../tests/data/opencv/left_intrinsics.yml");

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
        "c.toml:10: width_px = 0: must be within 1 to 16384 px",
    ),
    (
        "fx_px = 1500.25",
        "fx_px = -1500.25",
        "c.toml:14: [intrinsics]: fx_px = -1500.25: must be within 10 to 100000 px",
    ),
    (
        "fy_px = 1499.75",
        "fy_px = nan",
        "c.toml:15: [intrinsics]: fy_px = NaN: must be within 10 to 100000 px",
    ),
    (
        "fx_px = 1500.25",
        "fx_px = inf",
        "c.toml:14: [intrinsics]: fx_px = inf: must be within 10 to 100000 px",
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
        "c.toml:22: [distortion]: k2 = -inf: must be within -1000 to 1000 (a radial distortion coefficient)",
    ),
    (
        "k3 = -0.0031",
        "k7 = 1.0",
        "c.toml:25: invalid TOML: unknown field `k7`",
    ),
    (
        "rms_px = 0.231",
        "rms_px = -0.231",
        "c.toml:28: [quality]: rms_px = -0.231: must be within 0 to 1000 px",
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
        "c.toml:32: [quality]: per_image_rms_px = -0.18: must be within 0 to 1000 px",
    ),
    (
        "[9, 6]",
        "[9, 6, 4]",
        "c.toml:34: [quality]: board_inner_corners has 3 entries, expected 2",
    ),
    (
        "[9, 6]",
        "[9, 0]",
        "c.toml:34: [quality]: board_inner_corners = 0: must be within 2 to 100 corners",
    ),
    (
        "square_mm = 25.0",
        "square_mm = 0.0",
        "c.toml:35: [quality]: square_mm = 0: must be within 1 to 1000 mm",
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
        "c.toml:45: [yard_from_camera]: fit_rms_px = -0.4: must be within 0 to 1000 px",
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
        "s.toml:10: epipolar_rms_px = -0.12: must be within 0 to 1000 px",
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
        "h.toml:13: rms_px = inf: must be within 0 to 1000 px",
    ),
    (
        "mm_per_px = 3.0",
        "mm_per_px = 0.0",
        "h.toml:21: [panorama]: mm_per_px = 0: must be within 0.01 to 100 mm/px",
    ),
    (
        "origin_mm = [-150.0, 3150.0]",
        "origin_mm = [-150.0, 3150.0, 0.0]",
        "h.toml:22: [panorama]: origin_mm has 3 entries, expected 2",
    ),
    (
        "height_px = 1100",
        "height_px = 0",
        "h.toml:24: [panorama]: height_px = 0: must be within 1 to 30000 px",
    ),
    (
        "plane_z_mm = 45.0",
        "plane_z_mm = nan",
        "h.toml:25: [panorama]: plane_z_mm = NaN: must be within -10000 to 10000 mm",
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
    let written = opencv_yaml_to_string(&calibration.camera, calibration.avg_reprojection_error_px);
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
        "f.yml:3: image_width = 0: must be within 1 to 16384 px",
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
        "f.yml:9: camera_matrix: fx_px = -500: must be within 10 to 100000 px",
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
    assert!(matches!(small.camera.distortion, Distortion::BrownConrady { k3, .. } if k3 == 0.0));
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

/// A number within `min ..= max` (a plausible range of the files): its ends, any value between,
/// and random bits that fall within it (subnormals near a zero end).
fn within(min: f64, max: f64) -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(min),
        Just(max),
        min..=max,
        // Random bits folded into the range: subnormals and long mantissas survive near a zero end.
        finite().prop_map(move |v| if (min..=max).contains(&v) {
            v
        } else {
            (min + v.abs() % (max - min)).clamp(min, max)
        }),
    ]
}

fn camera_id() -> impl Strategy<Value = String> {
    "[A-Za-z0-9_-]{1,24}"
}

fn intrinsics() -> impl Strategy<Value = Intrinsics> {
    (
        1..=16_384_u32,
        1..=16_384_u32,
        within(10.0, 100_000.0),
        within(10.0, 100_000.0),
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
        (
            prop::array::uniform3(within(-1000.0, 1000.0)),
            prop::array::uniform2(within(-1.0, 1.0))
        )
            .prop_map(|([k1, k2, k3], [p1, p2])| {
                Distortion::BrownConrady { k1, k2, p1, p2, k3 }
            }),
        (
            prop::array::uniform6(within(-1000.0, 1000.0)),
            prop::array::uniform2(within(-1.0, 1.0))
        )
            .prop_map(|([k1, k2, k3, k4, k5, k6], [p1, p2])| {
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
        prop::array::uniform4(within(-1000.0, 1000.0))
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
        prop::array::uniform3(within(-100_000.0, 100_000.0)),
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
        within(0.0, 1000.0),
        prop::collection::vec(within(0.0, 1000.0), 1..40),
        prop::array::uniform2(2..=100_u32),
        within(1.0, 1000.0),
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
            prop::option::of(within(0.0, 1000.0)),
            prop::option::of(within(0.0, 10_000.0)),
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
        within(0.0, 1000.0),
        within(0.0, 1000.0),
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
        within(0.01, 100.0),
        prop::array::uniform2(within(-100_000.0, 100_000.0)),
        1..=30_000_u32,
        1..=30_000_u32,
        within(-10_000.0, 10_000.0),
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
        within(0.0, 1000.0),
        panorama,
    )
        .prop_filter("two cameras", |(from, to, ..)| from != to)
        .prop_map(
            |(from_camera_id, to_camera_id, to_from_from, inliers, outliers, rms_px, panorama)| {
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
