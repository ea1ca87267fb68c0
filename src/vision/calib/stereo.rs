//! The extrinsics of a stereo pair of calibrated cameras from board views both see
//! ([`calibrate_stereo`]).
//!
//! Both cameras stay fixed (OpenCV's `CALIB_FIX_INTRINSIC`); the start is the per-pair PnP poses
//! (medoid rotation, median translation), and `right_from_left` is refined with the left board
//! poses eliminated by variable projection ([`super::refine`]). The result carries the epipolar
//! figures, `E` and `F`.

use nalgebra::{DMatrix, Isometry3, Matrix3, Translation3, UnitQuaternion};

use crate::vision::calib::pnp::solve_pnp_with;
use crate::vision::calib::refine::{
    BlockProblem, RigidJacobian, pixel_jacobian, pose_array, pose_isometry, pose_parameters,
    refine, set_rows, times_2x3_3x3, times_2x3_3x6, write_reprojection_residuals,
};
use crate::vision::calib::{
    Board, CalibrationError, CalibrationOptions, MIN_STEREO_PAIRS, POSE_PARAMETER_COUNT,
    StereoView, check_view, rms_of, undistorted_pixel,
};
use crate::vision::camera::CameraModel;
use crate::vision::geometry::lm::Termination;

/// The result of [`calibrate_stereo`].
#[derive(Debug, Clone, PartialEq)]
pub struct StereoSolution {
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
) -> Result<StereoSolution, CalibrationError> {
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
    Ok(StereoSolution {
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

/// The rotation with the least total angle to the others (medoid) and the component-wise median
/// translation.
pub(super) fn robust_mean_isometry(isometries: &[Isometry3<f64>]) -> Isometry3<f64> {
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

/// One pair's corners.
pub(super) struct StereoCorners<'a> {
    pub(super) left: &'a [[f64; 2]],
    pub(super) right: &'a [[f64; 2]],
}

/// Board pairs seen by two fixed cameras; global parameters `right_from_left` as a pose vector,
/// block poses `left_from_board`; residuals of a block: the left image's, then the right's.
pub(super) struct StereoProblem<'a> {
    pub(super) left: CameraModel,
    pub(super) right: CameraModel,
    pub(super) object_points_mm: &'a [[f64; 3]],
    pub(super) pairs: Vec<StereoCorners<'a>>,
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
