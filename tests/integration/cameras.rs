//! Camera calibration and stitching end to end: OpenCV's real chessboard images through the
//! detector and the calibration (against OpenCV's own result), real photographs through SURF and
//! RANSAC (against known homographies), rendered chessboards through a known wide-angle lens, the
//! CLI's JSON, and the simulated lab's committed calibration against the simulated truth.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::path::{Path, PathBuf};

use crate::common;
use common::{stdout_json, yardmaster};

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use yardmaster::plan::builtin_layout;
use yardmaster::runtime::calibration::CameraSetCalibration;
use yardmaster::sim::lab_calibration::CHECK_MARKER_HEIGHT_MM;
use yardmaster::sim::render::{
    CameraRenderer, ChessboardTarget, PlateTexture, RenderOptions, Scene,
};
use yardmaster::sim::{BUILTIN_WORLDS, World};
use yardmaster::vision::calib::chessboard::{BoardSize, DetectOptions, find_chessboard_corners};
use yardmaster::vision::calib::intrinsics::calibrate_intrinsics;
use yardmaster::vision::calib::{Board, BoardView, CalibrationOptions, ImageSize};
use yardmaster::vision::camera::DistortionModel;
use yardmaster::vision::camera::{CameraModel, Distortion, Intrinsics, Pose};
use yardmaster::vision::features::surf::Surf;
use yardmaster::vision::features::{FeatureExtractor, MatchOptions, match_features};
use yardmaster::vision::geometry::homography::{apply_homography, estimate_homography};
use yardmaster::vision::geometry::ransac::RansacOptions;
use yardmaster::vision::geometry::two_view::Correspondence;

const OPENCV: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/opencv");

/// OpenCV's test_calibration.py: its RMS and camera matrix for left01–left14 with flags = 0.
const OPENCV_RMS_PX: f64 = 0.196_334_638_034;
const OPENCV_FX: f64 = 532.809_921_89;
const OPENCV_FY: f64 = 532.933_464_22;
const OPENCV_CX: f64 = 342.495_218_6;
const OPENCV_CY: f64 = 233.887_929_2;

fn left_images() -> Vec<PathBuf> {
    [1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 12, 13, 14]
        .iter()
        .map(|i| Path::new(OPENCV).join(format!("left{i:02}.jpg")))
        .collect()
}

#[test]
fn opencv_chessboards_calibrate_as_opencv_does() {
    let board = Board {
        size: BoardSize {
            columns: 9,
            rows: 6,
        },
        square_mm: 1.0,
    };
    let mut views = Vec::new();
    for path in left_images() {
        let image = image::open(&path).unwrap().to_luma8();
        let corners_px = find_chessboard_corners(&image, board.size, &DetectOptions::default())
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        views.push(BoardView {
            name: path.display().to_string(),
            corners_px,
        });
    }
    assert_eq!(views.len(), 13, "all 13 boards are found");
    let calibration = calibrate_intrinsics(
        &board,
        &views,
        ImageSize {
            width_px: 640,
            height_px: 480,
        },
        DistortionModel::BrownConrady,
        &CalibrationOptions::default(),
    )
    .unwrap();
    let k = calibration.camera.intrinsics;
    assert!(
        calibration.rms_px <= OPENCV_RMS_PX + 0.02,
        "RMS {}",
        calibration.rms_px
    );
    for (name, ours, theirs) in [
        ("fx", k.fx_px, OPENCV_FX),
        ("fy", k.fy_px, OPENCV_FY),
        ("cx", k.cx_px, OPENCV_CX),
        ("cy", k.cy_px, OPENCV_CY),
    ] {
        assert!(
            (ours - theirs).abs() < 1.0,
            "{name}: {ours} against OpenCV's {theirs}"
        );
    }
}

#[test]
fn calibrate_intrinsics_prints_the_issues_json_and_writes_the_file() {
    let out =
        std::env::temp_dir().join(format!("yardmaster-intrinsics-{}.toml", std::process::id()));
    let mut args = vec![
        "calibrate".to_owned(),
        "intrinsics".to_owned(),
        "--board".to_owned(),
        "9x6".to_owned(),
        "--square-mm".to_owned(),
        "25".to_owned(),
        "--json".to_owned(),
        "--camera-id".to_owned(),
        "opencv-left".to_owned(),
        "--out".to_owned(),
        out.display().to_string(),
    ];
    args.extend(left_images().iter().map(|p| p.display().to_string()));
    // A picture without a board is named and left out.
    let no_board =
        std::env::temp_dir().join(format!("yardmaster-no-board-{}.png", std::process::id()));
    image::GrayImage::from_fn(640, 480, |u, v| {
        image::Luma([((u * 7 + v * 13) % 251) as u8])
    })
    .save(&no_board)
    .unwrap();
    args.push(no_board.display().to_string());
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    let output = yardmaster(&refs);
    let json = stdout_json(&output);
    for key in [
        "rms_px",
        "fx",
        "fy",
        "cx",
        "cy",
        "dist",
        "images_used",
        "per_image_rms_px",
    ] {
        assert!(json.get(key).is_some(), "missing {key}");
    }
    assert_eq!(json["images_used"], 13);
    assert_eq!(json["dist"].as_array().unwrap().len(), 5);
    assert_eq!(json["per_image_rms_px"].as_array().unwrap().len(), 13);
    assert!((json["fx"].as_f64().unwrap() - OPENCV_FX).abs() < 1.0);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("no-board") && stderr.contains("no board found"),
        "{stderr}"
    );
    std::fs::remove_file(&no_board).unwrap();
    let text = std::fs::read_to_string(&out).unwrap();
    let file =
        yardmaster::vision::calib::file::CameraCalibration::from_toml_str("out", &text).unwrap();
    assert_eq!(file.camera_id, "opencv-left");
    std::fs::remove_file(&out).unwrap();
}

#[test]
fn too_few_boards_and_unreadable_files_are_clear_errors() {
    let few = yardmaster(&[
        "calibrate",
        "intrinsics",
        "--board",
        "9x6",
        "--square-mm",
        "25",
        &format!("{OPENCV}/left01.jpg"),
        &format!("{OPENCV}/left02.jpg"),
    ]);
    assert_eq!(few.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&few.stderr);
    assert!(stderr.contains("3"), "{stderr}");
    assert!(!stderr.contains("panicked"));

    let missing = yardmaster(&[
        "calibrate",
        "intrinsics",
        "--board",
        "9x6",
        "--square-mm",
        "25",
        "no-such-image.png",
    ]);
    assert_eq!(missing.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&missing.stderr).contains("no-such-image.png"));

    let bad_board = yardmaster(&[
        "calibrate",
        "intrinsics",
        "--board",
        "9by6",
        "--square-mm",
        "25",
        "x.png",
    ]);
    assert_eq!(bad_board.status.code(), Some(2));
}

/// The graffiti pair's ground truth: graf1 pixels to graf3 pixels (tests/data/opencv/H1to3p.xml).
fn graf_truth() -> Matrix3<f64> {
    Matrix3::new(
        7.628_589_8e-01,
        -2.992_292_9e-01,
        2.256_712_3e+02,
        3.344_347_3e-01,
        1.014_390_1e+00,
        -7.699_997_3e+01,
        3.466_309_1e-04,
        -1.436_452_4e-05,
        1.0,
    )
}

#[test]
fn stitch_homography_recovers_the_graffiti_walls_ground_truth() {
    let json = stdout_json(&yardmaster(&[
        "stitch",
        "homography",
        &format!("{OPENCV}/graf1.png"),
        &format!("{OPENCV}/graf3.png"),
        "--json",
    ]));
    let rows = json["h"].as_array().unwrap();
    let h = Matrix3::from_fn(|r, c| rows[r][c].as_f64().unwrap());
    assert!(json["inliers"].as_u64().unwrap() >= 40, "{json}");
    assert!(json["matches"].as_u64().unwrap() >= json["inliers"].as_u64().unwrap());
    // The image corners land within 2 px of where the truth puts them.
    for corner in [
        [0.0, 0.0],
        [799.0, 0.0],
        [0.0, 639.0],
        [799.0, 639.0],
        [400.0, 320.0],
    ] {
        let ours = apply_homography(&h, corner).unwrap();
        let truth = apply_homography(&graf_truth(), corner).unwrap();
        let error = (ours[0] - truth[0]).hypot(ours[1] - truth[1]);
        assert!(error < 2.0, "corner {corner:?}: {error} px from the truth");
    }
}

#[test]
fn a_photograph_warped_by_a_known_homography_is_recovered() {
    let original = image::open(format!("{OPENCV}/graf1.png"))
        .unwrap()
        .to_luma8();
    // A perspective warp: rotation, scale, shear and a little perspective.
    let truth = Matrix3::new(0.92, -0.21, 60.0, 0.17, 0.88, 25.0, 1.2e-4, -0.8e-4, 1.0);
    let inverse = truth.try_inverse().unwrap();
    let (width, height) = original.dimensions();
    let warped = image::GrayImage::from_fn(width, height, |u, v| {
        let Some([x, y]) = apply_homography(&inverse, [f64::from(u), f64::from(v)]) else {
            return image::Luma([0]);
        };
        // Bilinear sample of the original.
        if x < 0.0 || y < 0.0 || x >= f64::from(width - 1) || y >= f64::from(height - 1) {
            return image::Luma([0]);
        }
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let at =
            |dx: u32, dy: u32| f64::from(original.get_pixel(x0 as u32 + dx, y0 as u32 + dy).0[0]);
        let value = (at(0, 0) * (1.0 - fx) + at(1, 0) * fx) * (1.0 - fy)
            + (at(0, 1) * (1.0 - fx) + at(1, 1) * fx) * fy;
        image::Luma([value.round() as u8])
    });
    let surf = Surf::default();
    let a = surf.extract(&original);
    let b = surf.extract(&warped);
    let matches = match_features(&a, &b, MatchOptions::default()).unwrap();
    let correspondences: Vec<Correspondence> = matches
        .iter()
        .map(|m| Correspondence {
            a: a.keypoint(m.query).unwrap().position_px,
            b: b.keypoint(m.train).unwrap().position_px,
        })
        .collect();
    let estimate = estimate_homography(&correspondences, &RansacOptions::new(1.5)).unwrap();
    assert!(
        estimate.inliers.len() > 100,
        "{} inliers",
        estimate.inliers.len()
    );
    for corner in [[0.0, 0.0], [799.0, 0.0], [0.0, 639.0], [799.0, 639.0]] {
        let ours = apply_homography(&estimate.model, corner).unwrap();
        let expected = apply_homography(&truth, corner).unwrap();
        let error = (ours[0] - expected[0]).hypot(ours[1] - expected[1]);
        assert!(error < 0.5, "corner {corner:?}: {error} px");
    }
}

#[test]
fn ransac_with_too_few_matches_says_so() {
    let blank = std::env::temp_dir().join(format!("yardmaster-blank-{}.png", std::process::id()));
    image::GrayImage::from_pixel(64, 64, image::Luma([128]))
        .save(&blank)
        .unwrap();
    let output = yardmaster(&[
        "stitch",
        "homography",
        blank.to_str().unwrap(),
        blank.to_str().unwrap(),
    ]);
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("0 matches") || stderr.contains("needs"),
        "{stderr}"
    );
    std::fs::remove_file(&blank).unwrap();
}

/// A wide-angle camera of 1280 × 720 (55° from the axis at the corners) with the lab lenses' strong
/// barrel distortion, looking down from 1.2 m.
fn wide_angle_truth() -> (CameraModel, Pose) {
    let model = CameraModel {
        intrinsics: Intrinsics {
            fx_px: 600.0,
            fy_px: 601.5,
            cx_px: 643.2,
            cy_px: 357.9,
            width_px: 1280,
            height_px: 720,
        },
        distortion: Distortion::BrownConrady {
            k1: -0.30,
            k2: 0.09,
            p1: 0.0006,
            p2: -0.0004,
            k3: -0.002,
        },
    };
    (
        model,
        Pose::from_yaw_pitch_roll_deg([0.0, 0.0, 1200.0], 0.0, 0.0, 0.0),
    )
}

#[test]
fn rendered_chessboards_through_a_strong_wide_angle_lens_recover_it() {
    let (truth, pose) = wide_angle_truth();
    let renderer = CameraRenderer::with_model(truth, pose).unwrap();
    let graph = builtin_layout("tiny-straight").unwrap().unwrap();
    let plate = PlateTexture::of_plan(&graph, 5);
    let board = Board {
        size: BoardSize {
            columns: 9,
            rows: 6,
        },
        square_mm: 40.0,
    };
    let background = renderer.plate_albedo(&plate);
    let options = RenderOptions {
        noise_gray: 2.0,
        ..RenderOptions::default()
    };
    let mut views = Vec::new();
    let mut detection_errors = Vec::new();
    // 25 tilted boards over a 5 × 5 grid of the image, 1 m below the camera.
    for k in 0..25_u32 {
        let (i, j) = (f64::from(k % 5), f64::from(k / 5));
        let pixel = [(i + 0.5) * 1280.0 / 5.0, (j + 0.5) * 720.0 / 5.0];
        let [x, y, _] = pose.ray_to_plane(&truth, pixel, 0.0).unwrap();
        let tilt_axis = nalgebra::Unit::new_normalize(Vector3::new(
            (f64::from(k) * 1.7).cos(),
            (f64::from(k) * 1.7).sin(),
            0.0,
        ));
        let rotation =
            Rotation3::from_axis_angle(&tilt_axis, (20.0 + f64::from(k % 4) * 6.0).to_radians())
                * Rotation3::from_axis_angle(&Vector3::z_axis(), f64::from(k) * 0.4)
                * Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        // Shrink towards the centre until the board fits, as a person would.
        let mut placed = None;
        for step in 0..20 {
            let pull = f64::from(step) / 20.0;
            let centre = Vector3::new(x * (1.0 - pull), y * (1.0 - pull), 150.0);
            let translation = centre - rotation * Vector3::new(160.0, 100.0, 0.0);
            let target = ChessboardTarget {
                board,
                border_mm: 20.0,
                yard_from_board: Isometry3::from_parts(
                    Translation3::from(translation),
                    UnitQuaternion::from_rotation_matrix(&rotation),
                ),
            };
            let inside = target.outline_yard().iter().all(|p| {
                pose.pixel_from_yard(&truth, [p.x, p.y, p.z])
                    .is_some_and(|[u, v]| u > 10.0 && v > 10.0 && u < 1269.0 && v < 709.0)
            });
            if inside {
                placed = Some(target);
                break;
            }
        }
        let Some(target) = placed else { continue };
        let image = renderer.render_over(
            &background,
            &Scene {
                plate: &plate,
                boards: &[target],
            },
            &RenderOptions {
                seed: u64::from(k),
                ..options
            },
        );
        let Ok(corners_px) = find_chessboard_corners(&image, board.size, &DetectOptions::default())
        else {
            continue;
        };
        for (found, object) in corners_px.iter().zip(board.object_points_mm()) {
            let p = target.yard_from_board * Point3::new(object[0], object[1], object[2]);
            let expected = pose.pixel_from_yard(&truth, [p.x, p.y, p.z]).unwrap();
            detection_errors
                .push((found[0] - expected[0]).powi(2) + (found[1] - expected[1]).powi(2));
        }
        views.push(BoardView {
            name: format!("view {k}"),
            corners_px,
        });
    }
    assert!(views.len() >= 22, "{} of 25 boards found", views.len());
    let calibration = calibrate_intrinsics(
        &board,
        &views,
        ImageSize {
            width_px: 1280,
            height_px: 720,
        },
        DistortionModel::BrownConrady,
        &CalibrationOptions::default(),
    )
    .unwrap();
    let k = calibration.camera.intrinsics;
    let t = truth.intrinsics;
    assert!(
        (k.fx_px / t.fx_px - 1.0).abs() < 0.002,
        "fx {} against {}",
        k.fx_px,
        t.fx_px
    );
    assert!(
        (k.fy_px / t.fy_px - 1.0).abs() < 0.002,
        "fy {} against {}",
        k.fy_px,
        t.fy_px
    );
    assert!(
        (k.cx_px - t.cx_px).abs() < 1.0,
        "cx {} against {}",
        k.cx_px,
        t.cx_px
    );
    assert!(
        (k.cy_px - t.cy_px).abs() < 1.0,
        "cy {} against {}",
        k.cy_px,
        t.cy_px
    );
    // The rendering noise, as the detector sees it: its corners against the true projections.
    let noise_rms_px =
        (detection_errors.iter().sum::<f64>() / detection_errors.len() as f64).sqrt();
    assert!(
        (calibration.rms_px - noise_rms_px).abs() < 0.05,
        "calibration RMS {} px, detection noise {} px",
        calibration.rms_px,
        noise_rms_px
    );
}

fn world() -> World {
    World::parse("test-field.toml", BUILTIN_WORLDS[0].1).unwrap()
}

#[test]
fn the_simulated_labs_calibration_is_close_to_its_truth() {
    let calibration = CameraSetCalibration::builtin_sim().unwrap();
    let world = world();
    let graph = builtin_layout("test-field").unwrap().unwrap();
    let (min, max) = graph.plate().bounds().unwrap();
    for file in &calibration.cameras {
        let truth = world
            .cameras
            .iter()
            .find(|c| c.id == file.camera_id)
            .unwrap();
        let (true_model, true_pose) = (truth.model(), truth.pose());
        let k = file.camera.intrinsics;
        assert!(
            (k.fx_px / truth.fx_px - 1.0).abs() < 0.002,
            "{}: fx {}",
            file.camera_id,
            k.fx_px
        );
        assert!(
            (k.fy_px / truth.fy_px - 1.0).abs() < 0.002,
            "{}: fy {}",
            file.camera_id,
            k.fy_px
        );
        assert!(
            (k.cx_px - truth.cx_px).abs() < 1.0,
            "{}: cx {}",
            file.camera_id,
            k.cx_px
        );
        assert!(
            (k.cy_px - truth.cy_px).abs() < 1.0,
            "{}: cy {}",
            file.camera_id,
            k.cy_px
        );
        // A marker seen by the true camera, back through the estimates onto its plane.
        let pose = file.plate_pose.as_ref().unwrap().pose();
        let mut worst: f64 = 0.0;
        let mut x = min.x_mm;
        while x <= max.x_mm {
            let mut y = min.y_mm;
            while y <= max.y_mm {
                if let Some(pixel) = true_pose
                    .pixel_from_yard(&true_model, [x, y, CHECK_MARKER_HEIGHT_MM])
                    .filter(|[u, v]| {
                        *u >= 0.0
                            && *v >= 0.0
                            && *u < f64::from(k.width_px)
                            && *v < f64::from(k.height_px)
                    })
                {
                    let [ex, ey, _] = pose
                        .ray_to_plane(&file.camera, pixel, CHECK_MARKER_HEIGHT_MM)
                        .unwrap();
                    worst = worst.max((ex - x).hypot(ey - y));
                }
                y += 200.0;
            }
            x += 200.0;
        }
        assert!(
            worst < 5.0,
            "{}: calibration alone moves a marker by up to {worst} mm",
            file.camera_id
        );
    }
}

#[test]
fn calibrate_sim_runs_the_whole_procedure_at_half_resolution() {
    let out = std::env::temp_dir().join(format!("yardmaster-calibrate-sim-{}", std::process::id()));
    let json = stdout_json(&yardmaster(&[
        "calibrate",
        "sim",
        "--image-scale",
        "0.5",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]));
    let cameras = json["cameras"].as_array().unwrap();
    assert_eq!(cameras.len(), 2);
    for camera in cameras {
        // Half the resolution: squares of ~23 px, looser than the 4K files' figures.
        assert!(camera["views_used"].as_u64().unwrap() >= 12, "{camera}");
        assert!(
            camera["fx_error_percent"].as_f64().unwrap().abs() < 0.6,
            "{camera}"
        );
        assert!(
            camera["plate_error_mm"]["max"].as_f64().unwrap() < 10.0,
            "{camera}"
        );
    }
    assert!(
        json["stereo"]["pairs_used"].as_u64().unwrap() >= 6,
        "{json}"
    );
    assert!(json["stitch"]["inliers"].as_u64().unwrap() >= 12, "{json}");
    // What it wrote is what a run loads.
    let calibration = CameraSetCalibration::load_dir(&out).unwrap();
    assert_eq!(calibration.cameras.len(), 2);
    assert!(calibration.stereo.is_some());
    std::fs::remove_dir_all(&out).unwrap();
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("yardmaster-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn calibrate_stereo_on_opencvs_pair_finds_its_baseline() {
    let dir = temp_dir("stereo");
    for side in ["left", "right"] {
        let mut args: Vec<String> = [
            "calibrate",
            "intrinsics",
            "--board",
            "9x6",
            "--square-mm",
            "25",
            "--camera-id",
            side,
            "--out",
        ]
        .iter()
        .map(|s| (*s).to_owned())
        .collect();
        args.push(dir.join(format!("{side}.toml")).display().to_string());
        args.extend(
            [1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 12, 13, 14]
                .iter()
                .map(|i| format!("{OPENCV}/{side}{i:02}.jpg")),
        );
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        let output = yardmaster(&refs);
        assert!(
            output.status.success(),
            "{}",
            String::from_utf8_lossy(&output.stderr)
        );
    }
    let images = |side: &str| -> Vec<String> {
        [1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 12, 13, 14]
            .iter()
            .map(|i| format!("{OPENCV}/{side}{i:02}.jpg"))
            .collect()
    };
    let left_toml = dir.join("left.toml").display().to_string();
    let right_toml = dir.join("right.toml").display().to_string();
    let mut args = vec![
        "calibrate",
        "stereo",
        "--board",
        "9x6",
        "--square-mm",
        "25",
        "--left",
        &left_toml,
        "--right",
        &right_toml,
        "--json",
        "--left-images",
    ];
    let left_images = images("left");
    let right_images = images("right");
    args.extend(left_images.iter().map(String::as_str));
    args.push("--right-images");
    args.extend(right_images.iter().map(String::as_str));
    let json = stdout_json(&yardmaster(&args));
    assert_eq!(json["pairs_used"], 13);
    // OpenCV's stereo sample: the cameras stand about 3.3 squares apart (82 mm at 25 mm squares).
    let baseline = json["baseline_mm"].as_f64().unwrap();
    assert!((70.0..95.0).contains(&baseline), "baseline {baseline} mm");
    assert!(json["epipolar_rms_px"].as_f64().unwrap() < 0.5, "{json}");
    let stereo = std::fs::read_to_string(dir.join("stereo.toml")).unwrap();
    let file =
        yardmaster::vision::calib::file::StereoCalibration::from_toml_str("stereo.toml", &stereo)
            .unwrap();
    assert_eq!(
        (file.left_camera_id.as_str(), file.right_camera_id.as_str()),
        ("left", "right")
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn calibrate_plate_from_marked_points_recovers_a_cameras_place() {
    let dir = temp_dir("plate");
    // The simulated lab's west camera with its estimated intrinsics, and marks seen by the truth.
    let world = world();
    let truth = &world.cameras[0];
    let file = dir.join("ceiling-west.toml");
    std::fs::copy(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("calibration/sim/ceiling-west.toml"),
        &file,
    )
    .unwrap();
    let mut csv = String::from("x_mm,y_mm,z_mm,u_px,v_px\n");
    for (x, y) in [
        (600.0, 600.0),
        (2000.0, 700.0),
        (2200.0, 2900.0),
        (500.0, 3000.0),
        (1300.0, 1800.0),
        (2600.0, 1500.0),
    ] {
        let [u, v] = truth
            .pose()
            .pixel_from_yard(&truth.model(), [x, y, 0.0])
            .unwrap();
        csv.push_str(&format!("{x},{y},0,{u},{v}\n"));
    }
    let points = dir.join("marks.csv");
    std::fs::write(&points, csv).unwrap();
    let args = [
        "calibrate",
        "plate",
        "--calibration",
        file.to_str().unwrap(),
        "--points",
        points.to_str().unwrap(),
        "--json",
    ];
    // The committed file has a plate pose already: it is replaced only when told.
    let refused = yardmaster(&args);
    assert_eq!(refused.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&refused.stderr)
            .contains("already has a plate pose; --force replaces it"),
        "{}",
        String::from_utf8_lossy(&refused.stderr)
    );
    let mut forced = args.to_vec();
    forced.push("--force");
    let json = stdout_json(&yardmaster(&forced));
    let t = &json["yard_from_camera"]["translation_mm"];
    let error = (t[0].as_f64().unwrap() - truth.x_mm)
        .hypot(t[1].as_f64().unwrap() - truth.y_mm)
        .hypot(t[2].as_f64().unwrap() - truth.z_mm);
    assert!(
        error < 15.0,
        "the camera comes out {error} mm from where it is"
    );
    assert!(json["rms_px"].as_f64().unwrap() < 1.0, "{json}");
    let text = std::fs::read_to_string(&file).unwrap();
    let written =
        yardmaster::vision::calib::file::CameraCalibration::from_toml_str("f", &text).unwrap();
    assert!(written.plate_pose.is_some());
    // Three marks cannot place a camera.
    std::fs::write(
        &points,
        "600,600,0,100,100\n2000,700,0,900,120\n2200,2900,0,950,800\n",
    )
    .unwrap();
    let output = yardmaster(&[
        "calibrate",
        "plate",
        "--calibration",
        file.to_str().unwrap(),
        "--points",
        points.to_str().unwrap(),
    ]);
    assert_eq!(
        output.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn stitch_panorama_shows_the_plate_where_the_plan_puts_it() {
    let dir = temp_dir("panorama");
    let world = world();
    let graph = builtin_layout("test-field").unwrap().unwrap();
    let plate = PlateTexture::of_plan(&graph, 9);
    let calibration = CameraSetCalibration::builtin_sim().unwrap();
    // stitch.toml's `from` camera first (A), then its `to` camera (B).
    let mut frames = Vec::new();
    for camera in &calibration.cameras {
        let truth = world
            .cameras
            .iter()
            .find(|c| c.id == camera.camera_id)
            .unwrap();
        let renderer = CameraRenderer::new(truth).unwrap();
        let frame = renderer.render(
            &Scene {
                plate: &plate,
                boards: &[],
            },
            &RenderOptions::default(),
        );
        let path = dir.join(format!("{}.png", camera.camera_id));
        frame.save(&path).unwrap();
        frames.push(path.display().to_string());
    }
    let out = dir.join("panorama.png");
    let output = yardmaster(&[
        "stitch",
        "panorama",
        "--calibration",
        "calibration/sim",
        &frames[0],
        &frames[1],
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    // Swapped frames agree worse in the overlap than as calibrated: refused, the order named.
    let swapped = yardmaster(&[
        "stitch",
        "panorama",
        "--calibration",
        "calibration/sim",
        &frames[1],
        &frames[0],
        "--out",
        dir.join("swapped.png").to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&swapped.stderr);
    assert_eq!(swapped.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains(&format!("{} and {} look swapped", frames[1], frames[0]))
            && stderr.contains(
                "give stitch.toml's `from` camera (ceiling-east) first, then its `to` camera (ceiling-west)"
            ),
        "{stderr}"
    );
    assert!(!dir.join("swapped.png").exists());
    let panorama = image::open(&out).unwrap().to_luma8();
    let grid = &calibration.stitch.panorama;
    assert_eq!(panorama.dimensions(), (grid.width_px, grid.height_px));
    // Rails are bright and the gap between them darker, at the plan's own coordinates.
    let mut rail_brighter = 0;
    let mut checked = 0;
    for edge in graph.edges().iter().step_by(3) {
        let pose = edge.geometry.pose_at(edge.length_mm() / 2.0 + 18.0);
        let normal = pose.tangent().left_normal();
        let gray_at = |across: f64| {
            let [u, v] = grid.px_from_yard_mm([
                pose.at.x_mm + normal.x * across,
                pose.at.y_mm + normal.y * across,
            ]);
            f64::from(panorama.get_pixel(u.round() as u32, v.round() as u32).0[0])
        };
        checked += 1;
        if gray_at(24.0) > gray_at(0.0) && gray_at(-24.0) > gray_at(0.0) {
            rail_brighter += 1;
        }
    }
    assert!(
        rail_brighter * 10 >= checked * 8,
        "{rail_brighter} of {checked} edges show their rails"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn export_opencv_writes_yaml_that_reads_back_to_the_same_camera() {
    let output = yardmaster(&[
        "calibrate",
        "export-opencv",
        "calibration/sim/ceiling-west.toml",
    ]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let text = String::from_utf8(output.stdout).unwrap();
    assert!(text.starts_with("%YAML"), "{text}");
    let imported =
        yardmaster::vision::calib::file::opencv_yaml::opencv_yaml_from_str("exported.yml", &text)
            .unwrap();
    let calibration = CameraSetCalibration::builtin_sim().unwrap();
    let west = calibration
        .cameras
        .iter()
        .find(|c| c.camera_id == "ceiling-west")
        .unwrap();
    assert_eq!(imported.camera, west.camera);
}

#[test]
fn import_opencv_makes_a_camera_file_from_opencvs_yaml() {
    let dir = temp_dir("import");
    let out = dir.join("left.toml");
    let output = yardmaster(&[
        "calibrate",
        "import-opencv",
        &format!("{OPENCV}/left_intrinsics.yml"),
        "--camera-id",
        "left",
        "--board",
        "9x6",
        "--square-mm",
        "25",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let text = std::fs::read_to_string(&out).unwrap();
    let file =
        yardmaster::vision::calib::file::CameraCalibration::from_toml_str("left.toml", &text)
            .unwrap();
    // The file's values, as its decimal text gives them.
    assert_eq!(
        file.camera.intrinsics.fx_px,
        "5.3591573396163199e+02".parse::<f64>().unwrap()
    );
    assert_eq!(
        file.camera.intrinsics.cy_px,
        "2.3557082909788173e+02".parse::<f64>().unwrap()
    );
    assert_eq!(
        file.quality.rms_px,
        "3.9259098975581364e-01".parse::<f64>().unwrap()
    );
    assert_eq!(file.quality.images_used, 0);
    // A file without its error needs --rms-px.
    let bare = dir.join("bare.yml");
    std::fs::write(
        &bare,
        "%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 500., 0., 320., 0., 500., 240., 0., 0., 1. ]\ndistortion_coefficients: !!opencv-matrix\n   rows: 5\n   cols: 1\n   dt: d\n   data: [ -0.2, 0.05, 0., 0., 0. ]\n",
    )
    .unwrap();
    let args = [
        "calibrate",
        "import-opencv",
        bare.to_str().unwrap(),
        "--camera-id",
        "bare",
        "--board",
        "9x6",
        "--square-mm",
        "25",
        "--out",
        out.to_str().unwrap(),
    ];
    let output = yardmaster(&args);
    assert_eq!(output.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&output.stderr).contains("--rms-px"));
    let mut with_rms = args.to_vec();
    with_rms.extend(["--rms-px", "0.3"]);
    // left.toml was written above: it is replaced only when told.
    let refused = yardmaster(&with_rms);
    assert_eq!(refused.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&refused.stderr).contains("exists; --force replaces it"));
    with_rms.push("--force");
    assert!(yardmaster(&with_rms).status.success());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The marks of the west camera's plate pose as its true model sees them, as CSV lines.
fn true_marks(world: &World, marks: &[(f64, f64)]) -> Vec<String> {
    let truth = &world.cameras[0];
    marks
        .iter()
        .map(|&(x, y)| {
            let [u, v] = truth
                .pose()
                .pixel_from_yard(&truth.model(), [x, y, 0.0])
                .unwrap();
            format!("{x},{y},0,{u},{v}")
        })
        .collect()
}

#[test]
fn a_plate_pose_with_a_wrong_mark_leaves_it_out_and_is_gated() {
    let dir = temp_dir("plate-outlier");
    let world = world();
    let committed = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("calibration/sim/ceiling-west.toml"),
    )
    .unwrap();
    // The camera without its plate pose, as `calibrate intrinsics` leaves it.
    let without_pose = committed[..committed.rfind("\n[yard_from_camera]").unwrap() + 1].to_owned();
    let file = dir.join("ceiling-west.toml");
    let marks = true_marks(
        &world,
        &[
            (600.0, 600.0),
            (2000.0, 700.0),
            (2200.0, 2900.0),
            (500.0, 3000.0),
            (1300.0, 1800.0),
            (2600.0, 1500.0),
        ],
    );
    let plate = |lines: &[String], extra: &[&str]| {
        std::fs::write(&file, &without_pose).unwrap();
        let points = dir.join("marks.csv");
        std::fs::write(
            &points,
            format!("x_mm,y_mm,z_mm,u_px,v_px\n{}\n", lines.join("\n")),
        )
        .unwrap();
        let mut args = vec![
            "calibrate",
            "plate",
            "--calibration",
            file.to_str().unwrap(),
            "--points",
            points.to_str().unwrap(),
            "--json",
        ];
        args.extend_from_slice(extra);
        (yardmaster(&args), points)
    };
    // One mark clicked 4000 px off among six: left out, named, the pose from the five.
    let mut one_wrong = marks.clone();
    one_wrong[2] = "2200,2900,0,3900.5,100.25".to_owned();
    let (output, points) = plate(&one_wrong, &[]);
    let json = stdout_json(&output);
    assert_eq!(json["inliers"], 5, "{json}");
    assert_eq!(
        json["outliers"][0]["point"],
        format!("{}:4", points.display())
    );
    assert!(
        json["outliers"][0]["error_px"].as_f64().unwrap() > 1000.0,
        "{json}"
    );
    assert!(json["rms_px"].as_f64().unwrap() < 1.0, "{json}");
    let text = String::from_utf8_lossy(&output.stderr);
    assert!(
        text.contains(&format!("{}:4: ", points.display())) && text.contains("left out"),
        "{text}"
    );
    // Among five, four inliers are too few to check the pose: refused, the file untouched.
    let (refused, _) = plate(&one_wrong[1..], &[]);
    let text = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(2), "{text}");
    assert!(
        text.contains("error: the plate pose of ceiling-west not written: 4 inliers, fewer than the 5 a plate pose needs (--force writes it anyway)"),
        "{text}"
    );
    assert_eq!(std::fs::read_to_string(&file).unwrap(), without_pose);
    // With --force it is written, and says so.
    let (forced, _) = plate(&one_wrong[1..], &["--force"]);
    let json = stdout_json(&forced);
    assert_eq!(json["inliers"], 4, "{json}");
    assert!(String::from_utf8_lossy(&forced.stderr).contains("written anyway (--force)"));
    let written = std::fs::read_to_string(&file).unwrap();
    assert!(
        yardmaster::vision::calib::file::CameraCalibration::from_toml_str("f", &written)
            .unwrap()
            .plate_pose
            .is_some()
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn absurd_or_mismatched_calibrations_are_refused_with_the_range() {
    let dir = temp_dir("absurd");
    let committed = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("calibration/sim/ceiling-west.toml"),
    )
    .unwrap();
    let wide = dir.join("wide.toml");
    std::fs::write(
        &wide,
        committed.replace("width_px = 3840", "width_px = 4000000000"),
    )
    .unwrap();
    let output = yardmaster(&["calibrate", "export-opencv", wide.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{text}");
    assert!(
        text.contains("width_px = 4e9: must be within 1 to 16384 px"),
        "{text}"
    );
    let focal = dir.join("focal.toml");
    std::fs::write(
        &focal,
        committed.replace("fx_px = 1498.9271271374985", "fx_px = 4e9"),
    )
    .unwrap();
    let output = yardmaster(&["calibrate", "export-opencv", focal.to_str().unwrap()]);
    assert!(
        String::from_utf8_lossy(&output.stderr)
            .contains("fx_px = 4e9: must be within 10 to 100000 px"),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    // A 640×480 image for a camera calibrated at 3840×2160.
    let camera = dir.join("ceiling-west.toml");
    std::fs::write(&camera, &committed).unwrap();
    let output = yardmaster(&[
        "calibrate",
        "plate",
        "--calibration",
        camera.to_str().unwrap(),
        "--board",
        "9x6",
        "--square-mm",
        "25",
        "--board-at",
        "1000,1000,0",
        "--image",
        &format!("{OPENCV}/left01.jpg"),
    ]);
    let text = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{text}");
    assert!(
        text.contains(&format!(
            "{OPENCV}/left01.jpg is 640×480 px, camera ceiling-west is calibrated at 3840×2160 px"
        )),
        "{text}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn calibrate_sim_needs_its_folder_and_refuses_files_there() {
    let dir = temp_dir("sim-existing");
    std::fs::write(dir.join("stitch.toml"), "kept").unwrap();
    let output = yardmaster(&["calibrate", "sim", "--out", dir.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{text}");
    assert!(
        text.contains(&format!(
            "{} exists; --force replaces the calibration files in {}",
            dir.join("stitch.toml").display(),
            dir.display()
        )),
        "{text}"
    );
    assert_eq!(
        std::fs::read_to_string(dir.join("stitch.toml")).unwrap(),
        "kept"
    );
    let no_out = yardmaster(&["calibrate", "sim"]);
    assert_eq!(no_out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&no_out.stderr).contains("--out"));
    std::fs::remove_dir_all(&dir).unwrap();
}
