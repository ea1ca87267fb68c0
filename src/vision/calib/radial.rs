//! The start of calibration that is blind to radial distortion, for wide-angle lenses: Tsai's
//! radial alignment constraint for each view's rotation and in-plane translation, Scaramuzza's
//! linear fit of a ray polynomial for the focal length, the lowest distortion terms and the depths.

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

use crate::vision::calib::refine::{RigidJacobian, pose_parameters};
use crate::vision::calib::zhang::{homography_dlt, null_vector, pose_from_homography};
use crate::vision::calib::{
    BoardView, CENTRAL_STAGE_COEFFICIENTS, ImageSize, POSE_PARAMETER_COUNT, RAY_FIT_SAMPLES, Stage,
    check_plausible,
};
use crate::vision::camera::{CameraModel, DistortionModel, Intrinsics};
use crate::vision::geometry::rotation::{isometry_from_parts, nearest_rotation};

/// Powers of the ray polynomial `w(ρ) = Σ aₖ·ρᵏ` of [`radial_initialisation`].
pub(super) const RAY_POLYNOMIAL_POWERS: [i32; 4] = [0, 2, 4, 6];

/// A start for the refinement: the global parameters and every view's pose.
pub(super) struct Start {
    pub(super) global: Vec<f64>,
    pub(super) poses: Vec<[f64; POSE_PARAMETER_COUNT]>,
}

/// One view's radial alignment: the first two rows of `[r1 r2 t]` in the normalised board frame,
/// and the two candidates for `(r31, r32)`.
pub(super) struct RadialAlignment {
    /// `[r11, r12, r21, r22, t1, t2]`.
    pub(super) rows: [f64; 6],
    /// `(r31, r32)`, up to a common sign.
    pub(super) third_row: [f64; 2],
    /// Scaled pixels relative to the centre.
    pub(super) scaled_px: Vec<[f64; 2]>,
}

/// A linear start that is blind to radial distortion, for lenses that bend small boards' images
/// too much for Zhang's closed form: with the principal point at the image centre and square
/// pixels, Tsai's (1987) radial alignment constraint gives each view's rotation and in-plane
/// translation (the direction of a pixel from the centre does not depend on the lens), and
/// Scaramuzza's (2006) linear system gives the ray polynomial `w(ρ)` (the ray of the scaled pixel
/// `[u, v]` at `ρ = ‖[u, v]‖` is `[u, v, w(ρ)]`) together with each view's depth. `a0` is the focal
/// length; the model's coefficients are a least-squares fit to `w` over the observed radii.
/// `None` when a linear system is singular.
pub(super) fn radial_initialisation(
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
pub(super) struct CentredBoard {
    pub(super) points: Vec<[f64; 2]>,
    pub(super) centre: [f64; 2],
    pub(super) scale: f64,
}

/// [`CentredBoard`] of the board points, `None` when they all coincide (or are not finite).
pub(super) fn centred_board(plane_mm: &[[f64; 2]]) -> Option<CentredBoard> {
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
pub(super) fn radial_pose(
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
pub(super) fn radial_alignment(
    board: &[[f64; 2]],
    scaled_px: Vec<[f64; 2]>,
) -> Option<RadialAlignment> {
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
pub(super) fn depth_rows(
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
pub(super) fn accumulate(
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
pub(super) fn ray_polynomial_coefficients(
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
