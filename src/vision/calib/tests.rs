use std::collections::BTreeMap;
use std::f64::consts::PI;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use super::*;
use crate::noise::standard_normal;
use crate::vision::calib::intrinsics::*;
use crate::vision::calib::pnp::*;
use crate::vision::calib::refine::*;
use crate::vision::calib::stereo::*;
use crate::vision::camera::lens_jacobian::*;
use crate::vision::camera::{CameraModel, Distortion, DistortionModel, Intrinsics, Pose};
use crate::vision::geometry::rotation::*;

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
        point[0] += noise_px * standard_normal(rng);
        point[1] += noise_px * standard_normal(rng);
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
const LEFT_CORNERS_JSON: &str = include_str!("../../../tests/data/opencv/left-corners-opencv.json");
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
    let parameters =
        INTRINSIC_PARAMETER_COUNT + model.coefficient_count() + POSE_PARAMETER_COUNT * views.len();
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
                let turn =
                    Rotation3::from_axis_angle(&Vector3::z_axis(), 2.0 * PI * rng.random::<f64>());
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
