//! The simulated lab's camera calibration, made the way the real one is (`yardmaster calibrate
//! sim`), and compared with the truth.
//!
//! The simulated world holds the cameras' *true* models and poses; the pipeline may only use
//! estimates, made exactly as in the lab from rendered frames:
//!
//! 1. **Intrinsics**, per camera: 25 rendered views of a 9 × 6 board held at plate height
//!    (sim::boards), inner corners found by the detector, Zhang + Levenberg–Marquardt with the
//!    Brown–Conrady model.
//! 2. **Plate pose**, per camera: boards lying on the plate at known places; their corners are
//!    marked yard points for PnP with the estimated intrinsics.
//! 3. **Stereo**: boards both cameras see, calibrated with both intrinsics fixed.
//! 4. **Stitch**: a rendered view of the bare plate from each camera, SURF features in the strip
//!    both see (predicted from the plate poses), matched, the overlap homography between the
//!    undistorted views by RANSAC.
//!
//! Every step is seeded, so the same seed gives the same files. [`SimCalibrationReport`] compares
//! each estimate with the truth, which only the simulation can do.

use serde::Serialize;

use super::World;
use super::boards::{corner_points_yard, intrinsic_views, plate_views, stereo_views};
use super::frames::scaled_camera;
use super::render::{
    AlbedoImage, CameraRenderer, ChessboardTarget, PlateTexture, RenderOptions, Scene,
};
use super::world::TrueCamera;
use crate::plan::TrackGraph;
use crate::vision::calib::chessboard::{BoardSize, DetectOptions, find_chessboard_corners};
use crate::vision::calib::file::{
    self as calibration_file, CalibrationQuality, CameraCalibration, Panorama, StitchCalibration,
};
use crate::vision::calib::intrinsics::calibrate_intrinsics_without_outliers;
use crate::vision::calib::pnp::plate_pose_from_points;
use crate::vision::calib::stereo::calibrate_stereo;
use crate::vision::calib::{
    Board, BoardView, CalibrationError, CalibrationOptions, ImageSize, StereoView,
};
use crate::vision::camera::DistortionModel;
use crate::vision::camera::remap::remap_gray8;
use crate::vision::camera::{CameraModel, Intrinsics, Pose};
use crate::vision::features::surf::{Surf, SurfOptions};
use crate::vision::features::{FeatureExtractor, MatchOptions, match_features};
use crate::vision::geometry::homography::{apply_homography, estimate_homography};
use crate::vision::geometry::ransac::RansacOptions;
use crate::vision::geometry::rotation::isometry_matrix;
use crate::vision::geometry::two_view::{Correspondence, GeometryError};
use crate::vision::stitch::PanoramaGrid;

/// The board the simulated lab is calibrated with: 9 × 6 inner corners, 40 mm squares.
pub const SIM_BOARD: Board = Board {
    size: BoardSize {
        columns: 9,
        rows: 6,
    },
    square_mm: 40.0,
};

/// Panorama scale written to stitch.toml.
pub const PANORAMA_MM_PER_PX: f64 = 3.0;
/// Margin of the panorama around the plate.
const PANORAMA_MARGIN_MM: f64 = 100.0;
/// RANSAC threshold of the overlap homography, in undistorted pixels (MATLAB's default).
const STITCH_RANSAC_THRESHOLD_PX: f64 = 1.5;
/// Spacing of the yard grid that finds the strip both cameras see.
const OVERLAP_GRID_MM: f64 = 20.0;
/// SURF's metric threshold for the overlap: lower than MATLAB's 1000, for the plate's faint grain.
const STITCH_HESSIAN_THRESHOLD: f64 = 150.0;
/// How far outside the other image a feature may lie and still count as in the overlap.
const OVERLAP_MARGIN_PX: f64 = 40.0;
/// Spacing of the plate points on which the calibration is checked against the truth.
const CHECK_GRID_MM: f64 = 100.0;
/// Height of the locomotives' roof markers above the plate, for the check against the truth.
pub const CHECK_MARKER_HEIGHT_MM: f64 = 150.0;

/// Options of [`calibrate_simulated_lab`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimCalibrationOptions {
    pub seed: u64,
    /// Scale of the rendered images against the world's cameras (1 = their 4K).
    pub image_scale: f64,
    pub board: Board,
}

impl Default for SimCalibrationOptions {
    fn default() -> Self {
        Self {
            seed: 1,
            image_scale: 1.0,
            board: SIM_BOARD,
        }
    }
}

/// What [`calibrate_simulated_lab`] is doing, for a progress display.
#[derive(Debug, Clone, PartialEq)]
pub enum SimCalibrationStep {
    /// Rendering and searching `view` of `views` for `camera` (`purpose`: intrinsics, plate, stereo).
    View {
        camera: String,
        purpose: &'static str,
        view: usize,
        views: usize,
    },
    /// A view is left out: no board found in it, or an outlier.
    BoardNotFound { view: String, reason: String },
    /// Fitting: `what`.
    Fitting { what: String },
}

/// Why the simulated lab could not be calibrated.
#[derive(Debug, thiserror::Error)]
pub enum SimCalibrationError {
    #[error("the world has {found} cameras; the simulated lab's calibration needs two")]
    CameraCount { found: usize },
    #[error("camera \"{camera}\": {source}")]
    Render {
        camera: String,
        source: crate::sim::render::LensError,
    },
    #[error("camera \"{camera}\", {step}: {source}")]
    Calibration {
        camera: String,
        step: &'static str,
        source: CalibrationError,
    },
    #[error("stitch: {0}")]
    Stitch(#[from] GeometryError),
    #[error("stitch: {0}")]
    Features(String),
    #[error("the plan has no plate outline")]
    NoPlate,
}

/// How the estimates compare with the simulated world's truth.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SimCalibrationReport {
    pub seed: u64,
    pub image_scale: f64,
    pub cameras: Vec<CameraReport>,
    pub stereo: StereoReport,
    pub stitch: StitchReport,
}

/// One camera's calibration against the truth.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CameraReport {
    pub camera: String,
    pub views_used: usize,
    pub views_rendered: usize,
    pub rms_px: f64,
    pub fx_error_percent: f64,
    pub fy_error_percent: f64,
    pub cx_error_px: f64,
    pub cy_error_px: f64,
    pub plate_views_used: usize,
    pub plate_fit_rms_px: f64,
    /// A plate point seen by the true camera, back through the estimated camera onto the plate:
    /// the yard error due to calibration alone, over a 100 mm grid of the view.
    pub plate_error_mm: ErrorFigures,
    /// The same at the locomotives' marker height.
    pub marker_error_mm: ErrorFigures,
}

/// Error figures over a set of points.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ErrorFigures {
    pub points: usize,
    pub rms: f64,
    pub max: f64,
}

impl ErrorFigures {
    fn of(errors: &[f64]) -> Self {
        let points = errors.len();
        let rms = if points == 0 {
            0.0
        } else {
            (errors.iter().map(|e| e * e).sum::<f64>() / points as f64).sqrt()
        };
        Self {
            points,
            rms,
            max: errors.iter().copied().fold(0.0, f64::max),
        }
    }
}

/// The stereo calibration against the truth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StereoReport {
    pub pairs_used: usize,
    pub rms_px: f64,
    pub epipolar_rms_px: f64,
    pub baseline_mm: f64,
    pub baseline_error_mm: f64,
    pub rotation_error_deg: f64,
}

/// The overlap homography.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StitchReport {
    pub features_from: usize,
    pub features_to: usize,
    pub matches: usize,
    pub inliers: usize,
    pub rms_px: f64,
    /// Plate points of the strip both true cameras see, undistorted by the estimated lenses: the
    /// distance between where the homography sends the `from` camera's view of a point and where
    /// the `to` camera sees it, in undistorted pixels of `to`.
    pub overlap_error_px: ErrorFigures,
}

/// The simulated lab's calibration: the files and the comparison with the truth.
#[derive(Debug, Clone, PartialEq)]
pub struct SimCalibration {
    pub cameras: Vec<CameraCalibration>,
    pub stereo: calibration_file::StereoCalibration,
    pub stitch: StitchCalibration,
    pub report: SimCalibrationReport,
}

/// One camera of the simulated lab, ready to render.
struct SimCamera {
    truth: TrueCamera,
    renderer: CameraRenderer,
    background: AlbedoImage,
}

impl SimCamera {
    fn render(
        &self,
        plate: &PlateTexture,
        boards: &[ChessboardTarget],
        seed: u64,
    ) -> image::GrayImage {
        let options = RenderOptions {
            seed,
            ..RenderOptions::default()
        };
        self.renderer
            .render_over(&self.background, &Scene { plate, boards }, &options)
    }
}

/// Calibrates the simulated lab (see the module documentation). `progress` hears each step.
///
/// # Errors
///
/// [`SimCalibrationError`] when the world does not have two cameras, a lens cannot be rendered,
/// a calibration step fails (too few boards found, ill-conditioned views) or the stitch finds no
/// homography.
pub fn calibrate_simulated_lab(
    world: &World,
    graph: &TrackGraph,
    options: &SimCalibrationOptions,
    progress: &mut dyn FnMut(&SimCalibrationStep),
) -> Result<SimCalibration, SimCalibrationError> {
    if world.cameras.len() != 2 {
        return Err(SimCalibrationError::CameraCount {
            found: world.cameras.len(),
        });
    }
    let plate = PlateTexture::of_plan(graph, options.seed);
    let mut cameras = Vec::new();
    for truth in &world.cameras {
        let truth = scaled_camera(truth, options.image_scale);
        let renderer =
            CameraRenderer::new(&truth).map_err(|source| SimCalibrationError::Render {
                camera: truth.id.clone(),
                source,
            })?;
        let background = renderer.plate_albedo(&plate);
        cameras.push(SimCamera {
            truth,
            renderer,
            background,
        });
    }
    let board = &options.board;
    let detect = DetectOptions::default();
    let mut seed = options.seed.wrapping_mul(1_000_003);
    let mut next_seed = || {
        seed = seed.wrapping_add(1);
        seed
    };

    // Finds the board in a rendered view, or reports the view and leaves it out.
    let find =
        |image: &image::GrayImage, name: String, progress: &mut dyn FnMut(&SimCalibrationStep)| {
            match find_chessboard_corners(image, board.size, &detect) {
                Ok(corners_px) => Some(BoardView { name, corners_px }),
                Err(e) => {
                    progress(&SimCalibrationStep::BoardNotFound {
                        view: name,
                        reason: e.to_string(),
                    });
                    None
                }
            }
        };

    let mut files = Vec::new();
    let mut reports = Vec::new();
    for (index, camera) in cameras.iter().enumerate() {
        let id = camera.truth.id.clone();
        let calibration_error = |step: &'static str| {
            let camera = id.clone();
            move |source| SimCalibrationError::Calibration {
                camera,
                step,
                source,
            }
        };
        // 1. Intrinsics.
        let targets = intrinsic_views(&camera.renderer, board, options.seed ^ (index as u64 + 1));
        let views_rendered = targets.len();
        let mut views = Vec::new();
        for (k, target) in targets.iter().enumerate() {
            progress(&SimCalibrationStep::View {
                camera: id.clone(),
                purpose: "intrinsics",
                view: k + 1,
                views: targets.len(),
            });
            let image = camera.render(&plate, std::slice::from_ref(target), next_seed());
            if let Some(view) = find(&image, format!("{id} intrinsics {:02}", k + 1), progress) {
                views.push(view);
            }
        }
        progress(&SimCalibrationStep::Fitting {
            what: format!("{id}: intrinsics from {} views", views.len()),
        });
        let size = ImageSize {
            width_px: camera.truth.width_px,
            height_px: camera.truth.height_px,
        };
        let (intrinsic, outliers) = calibrate_intrinsics_without_outliers(
            board,
            views,
            size,
            DistortionModel::BrownConrady,
            &CalibrationOptions::default(),
        )
        .map_err(calibration_error("intrinsics"))?;
        for outlier in outliers {
            progress(&SimCalibrationStep::BoardNotFound {
                view: outlier.name,
                reason: format!(
                    "an outlier at {:.3} px RMS (median {:.3} px); left out",
                    outlier.rms_px, outlier.median_rms_px
                ),
            });
        }

        // 2. The plate pose from boards lying at known places.
        let targets = plate_views(&camera.renderer, board, options.seed ^ (index as u64 + 101));
        let mut yard_points = Vec::new();
        let mut pixels = Vec::new();
        let mut plate_views_used = 0;
        for (k, target) in targets.iter().enumerate() {
            progress(&SimCalibrationStep::View {
                camera: id.clone(),
                purpose: "plate",
                view: k + 1,
                views: targets.len(),
            });
            let image = camera.render(&plate, std::slice::from_ref(target), next_seed());
            if let Some(view) = find(&image, format!("{id} plate {:02}", k + 1), progress) {
                yard_points.extend(corner_points_yard(target));
                pixels.extend(view.corners_px);
                plate_views_used += 1;
            }
        }
        progress(&SimCalibrationStep::Fitting {
            what: format!("{id}: plate pose from {plate_views_used} boards"),
        });
        let plate_pose = plate_pose_from_points(&intrinsic.camera, &yard_points, &pixels)
            .map_err(calibration_error("plate pose"))?;
        let fit_errors_mm: Vec<f64> = yard_points
            .iter()
            .zip(&pixels)
            .filter_map(|(yard, &pixel)| {
                let [x, y, _] = plate_pose
                    .pose
                    .ray_to_plane(&intrinsic.camera, pixel, yard[2])?;
                Some((x - yard[0]).hypot(y - yard[1]))
            })
            .collect();

        files.push(CameraCalibration {
            camera_id: id.clone(),
            camera: intrinsic.camera,
            quality: CalibrationQuality {
                rms_px: intrinsic.rms_px,
                images_used: u32::try_from(intrinsic.views_used).unwrap_or(u32::MAX),
                per_image_rms_px: intrinsic.views.iter().map(|v| v.rms_px).collect(),
                board_inner_corners: [board.size.columns, board.size.rows],
                square_mm: board.square_mm,
                source: Some(format!(
                    "yardmaster calibrate sim, seed {}, image scale {}",
                    options.seed, options.image_scale
                )),
            },
            plate_pose: Some(calibration_file::PlatePose {
                yard_from_camera: isometry_matrix(&plate_pose.pose.yard_from_camera),
                fit_rms_px: Some(plate_pose.rms_px),
                fit_rms_mm: Some(ErrorFigures::of(&fit_errors_mm).rms),
            }),
        });
        let truth_model = camera.truth.model();
        let estimate = &intrinsic.camera.intrinsics;
        reports.push(CameraReport {
            camera: id.clone(),
            views_used: intrinsic.views_used,
            views_rendered,
            rms_px: intrinsic.rms_px,
            fx_error_percent: 100.0 * (estimate.fx_px / truth_model.intrinsics.fx_px - 1.0),
            fy_error_percent: 100.0 * (estimate.fy_px / truth_model.intrinsics.fy_px - 1.0),
            cx_error_px: estimate.cx_px - truth_model.intrinsics.cx_px,
            cy_error_px: estimate.cy_px - truth_model.intrinsics.cy_px,
            plate_views_used,
            plate_fit_rms_px: plate_pose.rms_px,
            plate_error_mm: yard_errors(graph, camera, &intrinsic.camera, &plate_pose.pose, 0.0),
            marker_error_mm: yard_errors(
                graph,
                camera,
                &intrinsic.camera,
                &plate_pose.pose,
                CHECK_MARKER_HEIGHT_MM,
            ),
        });
    }
    // 3. Stereo: the first camera is the left one.
    let [left, right] = [&cameras[0], &cameras[1]];
    let targets = stereo_views(
        &left.renderer,
        &right.renderer,
        board,
        options.seed ^ 0x57E7,
    );
    let mut pairs = Vec::new();
    for (k, target) in targets.iter().enumerate() {
        progress(&SimCalibrationStep::View {
            camera: format!("{} + {}", left.truth.id, right.truth.id),
            purpose: "stereo",
            view: k + 1,
            views: targets.len(),
        });
        let left_image = left.render(&plate, std::slice::from_ref(target), next_seed());
        let right_image = right.render(&plate, std::slice::from_ref(target), next_seed());
        let left_view = find(
            &left_image,
            format!("{} stereo {:02}", left.truth.id, k + 1),
            progress,
        );
        let right_view = find(
            &right_image,
            format!("{} stereo {:02}", right.truth.id, k + 1),
            progress,
        );
        if let (Some(left), Some(right)) = (left_view, right_view) {
            pairs.push(StereoView { left, right });
        }
    }
    progress(&SimCalibrationStep::Fitting {
        what: format!("stereo from {} pairs", pairs.len()),
    });
    let stereo = calibrate_stereo(
        board,
        &files[0].camera,
        &files[1].camera,
        &pairs,
        &CalibrationOptions::default(),
    )
    .map_err(|source| SimCalibrationError::Calibration {
        camera: format!("{} + {}", left.truth.id, right.truth.id),
        step: "stereo",
        source,
    })?;
    let true_right_from_left =
        right.truth.pose().camera_from_yard() * left.truth.pose().yard_from_camera;
    let stereo_report = StereoReport {
        pairs_used: stereo.pairs_used,
        rms_px: stereo.rms_px,
        epipolar_rms_px: stereo.epipolar_rms_px,
        baseline_mm: stereo.right_from_left.translation.vector.norm(),
        baseline_error_mm: (stereo.right_from_left.translation.vector
            - true_right_from_left.translation.vector)
            .norm(),
        rotation_error_deg: stereo
            .right_from_left
            .rotation
            .angle_to(&true_right_from_left.rotation)
            .to_degrees(),
    };

    // 4. Stitch: the second camera's undistorted pixels to the first's.
    progress(&SimCalibrationStep::Fitting {
        what: "stitch: SURF in the overlap, RANSAC homography".to_owned(),
    });
    let (stitch, stitch_report) =
        stitch_calibration(graph, &cameras, &files, &plate, next_seed(), next_seed())?;

    Ok(SimCalibration {
        cameras: files,
        stereo: calibration_file::StereoCalibration {
            left_camera_id: left.truth.id.clone(),
            right_camera_id: right.truth.id.clone(),
            right_from_left: isometry_matrix(&stereo.right_from_left),
            rms_px: stereo.rms_px,
            epipolar_rms_px: stereo.epipolar_rms_px,
            pairs_used: u32::try_from(stereo.pairs_used).unwrap_or(u32::MAX),
        },
        stitch,
        report: SimCalibrationReport {
            seed: options.seed,
            image_scale: options.image_scale,
            cameras: reports,
            stereo: stereo_report,
            stitch: stitch_report,
        },
    })
}

/// Yard errors of the estimated camera against the truth, over the plate points (at height
/// `z_mm`) on a grid that the true camera sees.
fn yard_errors(
    graph: &TrackGraph,
    camera: &SimCamera,
    model: &CameraModel,
    pose: &Pose,
    z_mm: f64,
) -> ErrorFigures {
    let Some((min, max)) = graph.plate().bounds() else {
        return ErrorFigures::of(&[]);
    };
    let truth_model = camera.truth.model();
    let truth_pose = camera.truth.pose();
    let (width, height) = (
        f64::from(camera.truth.width_px) - 1.0,
        f64::from(camera.truth.height_px) - 1.0,
    );
    let mut errors = Vec::new();
    let mut y = min.y_mm;
    while y <= max.y_mm {
        let mut x = min.x_mm;
        while x <= max.x_mm {
            let seen = truth_pose
                .pixel_from_yard(&truth_model, [x, y, z_mm])
                .filter(|[u, v]| (0.0..=width).contains(u) && (0.0..=height).contains(v));
            if let Some(pixel) = seen
                && let Some([ex, ey, _]) = pose.ray_to_plane(model, pixel, z_mm)
            {
                errors.push((ex - x).hypot(ey - y));
            }
            x += CHECK_GRID_MM;
        }
        y += CHECK_GRID_MM;
    }
    ErrorFigures::of(&errors)
}

/// The part of a camera's frame that shows the plate strip the other camera also sees,
/// undistorted with the camera's own focal lengths, and the undistorted pixel (in the camera's own
/// K) of the view's top-left pixel. SURF is not invariant to the strong, opposite radial squeeze
/// the two wide-angle lenses put on the strip, so features are found in undistorted views, which
/// the plate relates by a homography.
fn overlap_view(
    graph: &TrackGraph,
    frame: &image::GrayImage,
    own: &CameraCalibration,
    other: &CameraCalibration,
) -> Result<(image::GrayImage, [f64; 2]), SimCalibrationError> {
    let (Some(own_pose), Some(other_pose)) = (&own.plate_pose, &other.plate_pose) else {
        return Err(SimCalibrationError::Features(
            "a camera has no plate pose".to_owned(),
        ));
    };
    let (own_pose, other_pose) = (own_pose.pose(), other_pose.pose());
    let (min, max) = graph.plate().bounds().ok_or(SimCalibrationError::NoPlate)?;
    let inside = |camera: &CameraModel, pixel: [f64; 2]| {
        let k = camera.intrinsics;
        pixel[0] >= 0.0
            && pixel[1] >= 0.0
            && pixel[0] <= f64::from(k.width_px) - 1.0
            && pixel[1] <= f64::from(k.height_px) - 1.0
    };
    let camera_from_yard = own_pose.camera_from_yard();
    let mut low = [f64::INFINITY; 2];
    let mut high = [f64::NEG_INFINITY; 2];
    let mut y = min.y_mm - PANORAMA_MARGIN_MM;
    while y <= max.y_mm + PANORAMA_MARGIN_MM {
        let mut x = min.x_mm - PANORAMA_MARGIN_MM;
        while x <= max.x_mm + PANORAMA_MARGIN_MM {
            let point = [x, y, 0.0];
            let seen_by_both = own_pose
                .pixel_from_yard(&own.camera, point)
                .is_some_and(|p| inside(&own.camera, p))
                && other_pose
                    .pixel_from_yard(&other.camera, point)
                    .is_some_and(|p| inside(&other.camera, p));
            let in_camera = camera_from_yard * nalgebra::Point3::new(x, y, 0.0);
            if seen_by_both && in_camera.z > 0.0 {
                let undistorted = own
                    .camera
                    .intrinsics
                    .pixel_from_normalised([in_camera.x / in_camera.z, in_camera.y / in_camera.z]);
                for axis in 0..2 {
                    low[axis] = low[axis].min(undistorted[axis]);
                    high[axis] = high[axis].max(undistorted[axis]);
                }
            }
            x += OVERLAP_GRID_MM;
        }
        y += OVERLAP_GRID_MM;
    }
    if !(low[0] < high[0] && low[1] < high[1]) {
        return Err(SimCalibrationError::Features(format!(
            "cameras \"{}\" and \"{}\" see no common part of the plate",
            own.camera_id, other.camera_id
        )));
    }
    let origin = [
        (low[0] - OVERLAP_MARGIN_PX).floor(),
        (low[1] - OVERLAP_MARGIN_PX).floor(),
    ];
    let size =
        |axis: usize| ((high[axis] + OVERLAP_MARGIN_PX).ceil() - origin[axis]).max(1.0) as u32;
    let k = own.camera.intrinsics;
    let target = Intrinsics {
        cx_px: k.cx_px - origin[0],
        cy_px: k.cy_px - origin[1],
        width_px: size(0),
        height_px: size(1),
        ..k
    };
    let table = own.camera.undistortion_map(&target);
    let pixels = remap_gray8(frame.as_raw(), frame.width(), frame.height(), &table)
        .map_err(|e| SimCalibrationError::Features(e.to_string()))?;
    let view =
        image::GrayImage::from_raw(target.width_px, target.height_px, pixels).ok_or_else(|| {
            SimCalibrationError::Features("the undistorted view has the wrong size".to_owned())
        })?;
    Ok((view, origin))
}

fn stitch_calibration(
    graph: &TrackGraph,
    cameras: &[SimCamera],
    files: &[CameraCalibration],
    plate: &PlateTexture,
    seed_to: u64,
    seed_from: u64,
) -> Result<(StitchCalibration, StitchReport), SimCalibrationError> {
    // The panorama's reference ("to") is the first camera; the homography maps the second's
    // undistorted pixels to the first's.
    let (to, from) = (&files[0], &files[1]);
    let surf = Surf::new(SurfOptions {
        hessian_threshold: STITCH_HESSIAN_THRESHOLD,
        ..SurfOptions::default()
    })
    .map_err(|e| SimCalibrationError::Features(e.to_string()))?;
    let image_to = cameras[0].render(plate, &[], seed_to);
    let image_from = cameras[1].render(plate, &[], seed_from);
    let (view_to, origin_to) = overlap_view(graph, &image_to, to, from)?;
    let (view_from, origin_from) = overlap_view(graph, &image_from, from, to)?;
    let features_to = surf.extract(&view_to);
    let features_from = surf.extract(&view_from);
    let matches = match_features(&features_from, &features_to, MatchOptions::default())
        .map_err(|e| SimCalibrationError::Features(e.to_string()))?;
    let shifted = |p: [f64; 2], origin: [f64; 2]| [p[0] + origin[0], p[1] + origin[1]];
    let correspondences: Vec<Correspondence> = matches
        .iter()
        .filter_map(|m| {
            Some(Correspondence {
                a: shifted(features_from.keypoint(m.query)?.position_px, origin_from),
                b: shifted(features_to.keypoint(m.train)?.position_px, origin_to),
            })
        })
        .collect();
    let mut ransac = RansacOptions::new(STITCH_RANSAC_THRESHOLD_PX);
    ransac.seed = seed_to;
    let estimate = estimate_homography(&correspondences, &ransac)?;
    let h = estimate.model;
    let rms_px = if estimate.residuals.is_empty() {
        0.0
    } else {
        (estimate.residuals.iter().map(|r| r * r).sum::<f64>() / estimate.residuals.len() as f64)
            .sqrt()
    };

    // Against the truth: plate points of the strip as the true cameras see them, undistorted by
    // the estimated lenses; where h sends the `from` camera's view of a point against where the
    // `to` camera sees it.
    let (min, max) = graph.plate().bounds().ok_or(SimCalibrationError::NoPlate)?;
    let seen_undistorted = |camera: &SimCamera, estimate: &CameraModel, point: [f64; 3]| {
        let pixel = camera
            .truth
            .pose()
            .pixel_from_yard(&camera.truth.model(), point)?;
        let k = camera.truth.model().intrinsics;
        let inside = pixel[0] >= 0.0
            && pixel[1] >= 0.0
            && pixel[0] <= f64::from(k.width_px) - 1.0
            && pixel[1] <= f64::from(k.height_px) - 1.0;
        let normalised = estimate
            .undistort(estimate.normalised_from_pixel(pixel))
            .ok()?;
        inside.then(|| estimate.intrinsics.pixel_from_normalised(normalised))
    };
    let mut overlap_errors = Vec::new();
    let mut y = min.y_mm;
    while y <= max.y_mm {
        let mut x = min.x_mm;
        while x <= max.x_mm {
            let point = [x, y, 0.0];
            if let (Some(a), Some(b)) = (
                seen_undistorted(&cameras[1], &from.camera, point),
                seen_undistorted(&cameras[0], &to.camera, point),
            ) && let Some(mapped) = apply_homography(&h, a)
            {
                overlap_errors.push((mapped[0] - b[0]).hypot(mapped[1] - b[1]));
            }
            x += OVERLAP_GRID_MM;
        }
        y += OVERLAP_GRID_MM;
    }
    let overlap_error_px = ErrorFigures::of(&overlap_errors);

    let grid = PanoramaGrid::covering(
        [min.x_mm - PANORAMA_MARGIN_MM, min.y_mm - PANORAMA_MARGIN_MM],
        [max.x_mm + PANORAMA_MARGIN_MM, max.y_mm + PANORAMA_MARGIN_MM],
        PANORAMA_MM_PER_PX,
        0.0,
    );
    let stitch = StitchCalibration {
        from_camera_id: from.camera_id.clone(),
        to_camera_id: to.camera_id.clone(),
        to_from_from: h,
        inliers: u32::try_from(estimate.inliers.len()).unwrap_or(u32::MAX),
        matches: u32::try_from(correspondences.len()).unwrap_or(u32::MAX),
        rms_px,
        panorama: Panorama {
            mm_per_px: grid.mm_per_px,
            origin_mm: grid.origin_yard_mm,
            width_px: grid.width_px,
            height_px: grid.height_px,
            plane_z_mm: grid.plane_z_mm,
        },
    };
    let report = StitchReport {
        features_from: features_from.len(),
        features_to: features_to.len(),
        matches: correspondences.len(),
        inliers: estimate.inliers.len(),
        rms_px,
        overlap_error_px,
    };
    Ok((stitch, report))
}

#[cfg(test)]
mod tests {
    #[test]
    fn scaling_a_camera_keeps_pixel_centres() {
        let camera = crate::sim::World::parse("test-field.toml", crate::sim::BUILTIN_WORLDS[0].1)
            .unwrap()
            .cameras[0]
            .clone();
        let half = crate::sim::frames::scaled_camera(&camera, 0.5);
        assert_eq!((half.width_px, half.height_px), (1920, 1080));
        // The left edge of the image (u = −0.5) stays the left edge.
        assert!(((camera.cx_px + 0.5) * 0.5 - (half.cx_px + 0.5)).abs() < 1e-12);
        let point = [1500.0, 1200.0, 0.0];
        let full = camera
            .pose()
            .pixel_from_yard(&camera.model(), point)
            .unwrap();
        let scaled_px = half.pose().pixel_from_yard(&half.model(), point).unwrap();
        assert!(((full[0] + 0.5) * 0.5 - 0.5 - scaled_px[0]).abs() < 1e-9);
        assert!(((full[1] + 0.5) * 0.5 - 0.5 - scaled_px[1]).abs() < 1e-9);
    }
}
