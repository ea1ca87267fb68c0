//! A camera's intrinsics and lens from views of a chessboard ([`calibrate_intrinsics`]), with outlier
//! views left out ([`calibrate_intrinsics_without_outliers`]).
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

use std::cell::Cell;

use nalgebra::{DMatrix, DVector, Isometry3, Matrix3};

use crate::vision::calib::radial::{Start, radial_initialisation, radial_pose};
use crate::vision::calib::refine::{
    BlockProblem, PoseSet, ReducedProblem, Refined, ViewsProblem, pose_isometry, pose_parameters,
    refine,
};
use crate::vision::calib::zhang::{homography_dlt, pose_from_homography, zhang_intrinsics};
use crate::vision::calib::{
    Board, BoardView, CENTRAL_REACH_FRACTION, CENTRAL_STAGE_COEFFICIENTS, CalibrationError,
    CalibrationOptions, Conditioning, FOCAL_UNCERTAINTY_MAX, INTRINSIC_PARAMETER_COUNT, ImageSize,
    MIN_VIEWS, START_FOCAL_UNCERTAINTY_MAX, Stage, absurd_camera, check_plausible, check_view,
    rms_of,
};
use crate::vision::camera::{CameraModel, Distortion, DistortionModel, Intrinsics};
use crate::vision::geometry::lm::{LeastSquares, LmOptions, Termination};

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

/// Zhang's start: the closed-form intrinsics, no distortion, each view's pose from its
/// homography.
pub(super) fn zhang_start(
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
pub(super) fn view_reaches(views: &[BoardView], image_size: ImageSize) -> Vec<f64> {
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
pub(super) fn focal_uncertainty(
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
pub(super) fn views_within(
    views: &[BoardView],
    image_size: ImageSize,
    fraction: f64,
) -> Vec<usize> {
    view_reaches(views, image_size)
        .iter()
        .enumerate()
        .filter(|(_, reach)| **reach <= fraction)
        .map(|(index, _)| index)
        .collect()
}

/// Indices of the views whose corners all lie within [`CENTRAL_REACH_FRACTION`] of the
/// half-diagonal from the image centre, in input order; at least the [`MIN_VIEWS`] most central.
pub(super) fn central_views(views: &[BoardView], image_size: ImageSize) -> Vec<usize> {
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
pub(super) const MIN_INTRINSIC_VIEWS_AFTER_REJECTION: usize = 3;
