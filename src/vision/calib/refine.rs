//! The refinements of calibration by *variable projection*: a [`BlockProblem`] has global
//! parameters (the camera's, or the stereo extrinsics) and one pose per block (view); every
//! evaluation solves each block's pose, and the outer Jacobian is the pose-projected one
//! (Kaufman's). Also the poses as parameter vectors (rotation vector and translation) with their
//! analytic derivatives, and the reprojection residuals of a camera's views.

use std::cell::Cell;

use nalgebra::{DMatrix, DVector, Isometry3, Matrix3, Rotation3, Vector3};

use crate::vision::calib::{
    CalibrationError, CalibrationOptions, INTRINSIC_PARAMETER_COUNT, ImageSize,
    POSE_PARAMETER_COUNT, SMALL_ROTATION_RAD,
};
use crate::vision::camera::lens_jacobian::{LensJacobian, lens_jacobian};
use crate::vision::camera::{CameraModel, DistortionModel, Intrinsics};
use crate::vision::geometry::lm::{self, LeastSquares, LmOptions, Termination};

pub(super) fn pose_array(values: &[f64]) -> [f64; POSE_PARAMETER_COUNT] {
    let mut pose = [0.0; POSE_PARAMETER_COUNT];
    for (target, value) in pose.iter_mut().zip(values) {
        *target = *value;
    }
    pose
}

pub(super) fn pose_parameters(isometry: &Isometry3<f64>) -> [f64; POSE_PARAMETER_COUNT] {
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

pub(super) fn pose_isometry(pose: &[f64; POSE_PARAMETER_COUNT]) -> Isometry3<f64> {
    Isometry3::new(
        Vector3::new(pose[3], pose[4], pose[5]),
        Vector3::new(pose[0], pose[1], pose[2]),
    )
}

/// A 3×3 matrix as rows, for the per-point arithmetic (plain arrays: the tests build this crate
/// at opt-level 0, where nalgebra's generic small-matrix code is slow).
pub(super) type Rows3 = [[f64; 3]; 3];

pub(super) fn rows_of(matrix: &Matrix3<f64>) -> Rows3 {
    std::array::from_fn(|r| std::array::from_fn(|c| matrix[(r, c)]))
}

pub(super) fn times(matrix: &Rows3, v: &[f64; 3]) -> [f64; 3] {
    std::array::from_fn(|r| matrix[r][0] * v[0] + matrix[r][1] * v[1] + matrix[r][2] * v[2])
}

/// A rotation, its derivatives by the rotation vector's components, and a translation.
pub(super) struct RigidJacobian {
    pub(super) rotation: Rows3,
    pub(super) d_rotation: [Rows3; 3],
    pub(super) translation: [f64; 3],
}

impl RigidJacobian {
    /// Gallego & Yezzi (2015): `∂R/∂ωᵢ = (ωᵢ·[ω]ₓ + [ω × (I − R)·eᵢ]ₓ)·R / ‖ω‖²`.
    pub(super) fn new(pose: &[f64; POSE_PARAMETER_COUNT]) -> Self {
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

    pub(super) fn apply(&self, point: &[f64; 3]) -> [f64; 3] {
        let rotated = times(&self.rotation, point);
        std::array::from_fn(|r| rotated[r] + self.translation[r])
    }

    /// `∂(R·p + t)/∂[ω, t]` at `p`, as 3 rows of 6.
    pub(super) fn d_point(&self, point: &[f64; 3]) -> [[f64; POSE_PARAMETER_COUNT]; 3] {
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

/// A camera's parameter vector `[fx, fy, cx, cy, coefficients…]`.
pub(super) fn camera_parameters(camera: &CameraModel) -> Vec<f64> {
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
pub(super) trait BlockProblem {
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
pub(super) struct PoseProblem<'a, P> {
    pub(super) problem: &'a P,
    pub(super) global: &'a [f64],
    pub(super) block: usize,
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
pub(super) struct PoseSet {
    pub(super) global: Vec<f64>,
    pub(super) poses: Vec<[f64; POSE_PARAMETER_COUNT]>,
    pub(super) cost: f64,
    /// Per block, `∂pose/∂global` (6 × globals) at `global` to first order, once the Jacobian
    /// there is known: the warm start of a solve at other global parameters moves along it.
    pub(super) sensitivities: Vec<DMatrix<f64>>,
}

/// The outer problem of variable projection: global parameters only.
pub(super) struct ReducedProblem<'a, P> {
    pub(super) problem: &'a P,
    pub(super) pose_options: LmOptions,
    pub(super) residual_count: usize,
    /// The poses of the lowest-cost evaluation so far (warm starts of the next).
    pub(super) best: Cell<PoseSet>,
    /// The poses of the latest evaluation (reused by the Jacobian at the same parameters).
    pub(super) latest: Cell<PoseSet>,
}

impl<P: BlockProblem> ReducedProblem<'_, P> {
    pub(super) fn solve_poses(&self, global: &[f64]) -> Option<Vec<[f64; POSE_PARAMETER_COUNT]>> {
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

    pub(super) fn block_offsets(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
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
pub(super) struct ScaledProblem<'a, P> {
    pub(super) problem: &'a P,
    pub(super) scale: DVector<f64>,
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
pub(super) struct Refined {
    pub(super) cost: f64,
    pub(super) global: DVector<f64>,
    pub(super) poses: Vec<[f64; POSE_PARAMETER_COUNT]>,
    pub(super) iterations: u32,
    pub(super) termination: Termination,
}

pub(super) fn refine<P: BlockProblem>(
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
pub(super) fn set_entry(data: &mut [f64], rows: usize, row: usize, column: usize, value: f64) {
    if let Some(entry) = data.get_mut(column * rows + row) {
        *entry = value;
    }
}

/// Writes a 2×6 block at `row` of a column-major matrix with `rows` rows.
pub(super) fn set_rows(
    data: &mut [f64],
    rows: usize,
    row: usize,
    block: &[[f64; POSE_PARAMETER_COUNT]; 2],
) {
    for (offset, values) in block.iter().enumerate() {
        for (column, value) in values.iter().enumerate() {
            set_entry(data, rows, row + offset, column, *value);
        }
    }
}

/// `a·b` for a 2×3 `a` and a 3×6 `b`.
pub(super) fn times_2x3_3x6(
    a: &[[f64; 3]; 2],
    b: &[[f64; POSE_PARAMETER_COUNT]; 3],
) -> [[f64; POSE_PARAMETER_COUNT]; 2] {
    a.map(|row| std::array::from_fn(|c| row[0] * b[0][c] + row[1] * b[1][c] + row[2] * b[2][c]))
}

/// `a·b` for a 2×3 `a` and a 3×3 `b`.
pub(super) fn times_2x3_3x3(a: &[[f64; 3]; 2], b: &Rows3) -> [[f64; 3]; 2] {
    a.map(|row| std::array::from_fn(|c| row[0] * b[0][c] + row[1] * b[1][c] + row[2] * b[2][c]))
}

/// Writes `projected − measured` for every camera-frame point seen through `camera`.
pub(super) fn write_reprojection_residuals(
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
pub(super) fn pixel_jacobian(
    camera: &CameraModel,
    point: &[f64; 3],
) -> Option<([[f64; 3]; 2], LensJacobian)> {
    let lens = lens_jacobian(&camera.distortion, point)?;
    let [row_x, row_y] = lens.d_point;
    let d_pixel = [
        row_x.map(|v| v * camera.intrinsics.fx_px),
        row_y.map(|v| v * camera.intrinsics.fy_px),
    ];
    Some((d_pixel, lens))
}

/// Views of known object points by one camera; global parameters `[fx, fy, cx, cy, c…]` with the
/// first `coefficient_count` coefficients of the model free and the others zero.
#[derive(Clone)]
pub(super) struct ViewsProblem<'a> {
    pub(super) model: DistortionModel,
    pub(super) coefficient_count: usize,
    pub(super) image_size: ImageSize,
    pub(super) object_points_mm: &'a [[f64; 3]],
    pub(super) views: Vec<&'a [[f64; 2]]>,
}

impl ViewsProblem<'_> {
    pub(super) fn camera(&self, global: &[f64]) -> CameraModel {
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
