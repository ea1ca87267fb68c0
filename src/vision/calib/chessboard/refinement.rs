//! Sub-pixel refinement of the corners: down the pyramid with windows sized to the local grid step,
//! and OpenCV's `cornerSubPix` iteration on a plane.

use super::grid::Grid;
use crate::vision::calib::chessboard::{
    CASCADE_EPSILON_PX, CASCADE_ITERATIONS, CASCADE_MAX_HALF_WINDOW_PX, CASCADE_MIN_HALF_WINDOW_PX,
    CASCADE_WINDOW_STEP_FRACTION, FINAL_WINDOW_STEP_FRACTION, Plane, RefineSummary,
    SUBPIX_MAX_ITERATIONS, SubPixOptions, norm, sub,
};

// ---------------------------------------------------------------------------------------------
// Refinement and labeling
// ---------------------------------------------------------------------------------------------

/// Refines a level's grid down the pyramid to full resolution; returns full-resolution points.
///
/// On the coarser levels the window is a quarter of the local step (2 to 5 px); at full
/// resolution it is the caller's, narrowed to half the local step where the squares are smaller
/// than that, so that no window reaches the neighbouring corners.
pub(super) fn refine_down(
    pyramid: &[Plane],
    level: usize,
    grid: &Grid,
    options: &SubPixOptions,
) -> Vec<[f64; 2]> {
    let mut points = grid.points.clone();
    let mut current = level;
    loop {
        let steps = local_steps(grid.width, grid.height, &points);
        if current == 0 {
            let halves: Vec<u32> = steps
                .iter()
                .map(|&step| {
                    let fits = (FINAL_WINDOW_STEP_FRACTION * step).floor().max(1.0) as u32;
                    options.half_window_px.min(fits)
                })
                .collect();
            refine_with_windows(&pyramid[0], &mut points, &halves, options);
            return points;
        }
        let halves: Vec<u32> = steps
            .iter()
            .map(|&step| {
                (CASCADE_WINDOW_STEP_FRACTION * step)
                    .floor()
                    .clamp(CASCADE_MIN_HALF_WINDOW_PX, CASCADE_MAX_HALF_WINDOW_PX)
                    as u32
            })
            .collect();
        let cascade = SubPixOptions {
            half_window_px: CASCADE_MAX_HALF_WINDOW_PX as u32,
            zero_zone_half_px: None,
            max_iterations: CASCADE_ITERATIONS,
            epsilon_px: CASCADE_EPSILON_PX,
        };
        refine_with_windows(&pyramid[current], &mut points, &halves, &cascade);
        for p in &mut points {
            *p = [2.0 * p[0] + 0.5, 2.0 * p[1] + 0.5];
        }
        current -= 1;
    }
}

/// `cornerSubPix` with a half window for each corner (the zero zone shrunk to fit).
pub(super) fn refine_with_windows(
    plane: &Plane,
    points: &mut [[f64; 2]],
    halves: &[u32],
    options: &SubPixOptions,
) {
    let mut distinct = halves.to_vec();
    distinct.sort_unstable();
    distinct.dedup();
    for half in distinct {
        let mut subset: Vec<[f64; 2]> = Vec::new();
        for (p, &h) in points.iter().zip(halves) {
            if h == half {
                subset.push(*p);
            }
        }
        let narrowed = SubPixOptions {
            half_window_px: half,
            zero_zone_half_px: options.zero_zone_half_px.filter(|&zero| zero < half),
            ..*options
        };
        refine_on_plane(plane, &mut subset, &narrowed);
        let mut refined = subset.into_iter();
        for (p, &h) in points.iter_mut().zip(halves) {
            if h == half
                && let Some(q) = refined.next()
            {
                *p = q;
            }
        }
    }
}

/// For each grid point, the distance to its nearest grid neighbour.
pub(super) fn local_steps(width: usize, height: usize, points: &[[f64; 2]]) -> Vec<f64> {
    let mut steps = vec![f64::INFINITY; points.len()];
    for b in 0..height {
        for a in 0..width {
            let i = b * width + a;
            for j in [
                (a + 1 < width).then(|| i + 1),
                (b + 1 < height).then(|| i + width),
            ]
            .into_iter()
            .flatten()
            {
                let d = norm(sub(points[j], points[i]));
                steps[i] = steps[i].min(d);
                steps[j] = steps[j].min(d);
            }
        }
    }
    steps
}

/// `cornerSubPix` on a plane; corners must be inside it.
pub(super) fn refine_on_plane(
    plane: &Plane,
    corners: &mut [[f64; 2]],
    options: &SubPixOptions,
) -> RefineSummary {
    let half = options.half_window_px as usize;
    let side = 2 * half + 1;
    let h = f64::from(options.half_window_px);
    let mut mask = vec![0.0f64; side * side];
    for (i, row) in mask.chunks_mut(side).enumerate() {
        let y = (i as f64 - h) / h;
        let vy = (-y * y).exp();
        for (j, m) in row.iter_mut().enumerate() {
            let x = (j as f64 - h) / h;
            *m = vy * (-x * x).exp();
        }
    }
    if let Some(zero) = options.zero_zone_half_px {
        let zero = zero as usize;
        for i in half - zero..=half + zero {
            for j in half - zero..=half + zero {
                mask[i * side + j] = 0.0;
            }
        }
    }
    let max_iterations = options.max_iterations.min(SUBPIX_MAX_ITERATIONS);
    let epsilon2 = options.epsilon_px * options.epsilon_px;
    let (width, height) = (plane.width as f64, plane.height as f64);
    let patch_side = side + 2;
    let mut patch = vec![0.0f64; patch_side * patch_side];
    let mut summary = RefineSummary::default();
    for corner in corners.iter_mut() {
        let start = *corner;
        let mut c = start;
        let mut iterations = 0;
        let mut shift2 = f64::INFINITY;
        let mut abandoned = false;
        while iterations < max_iterations {
            // The window plus a one-pixel rim for the central differences.
            for (r, row) in patch.chunks_mut(patch_side).enumerate() {
                let y = c[1] + r as f64 - h - 1.0;
                for (q, value) in row.iter_mut().enumerate() {
                    *value = plane.bilinear(c[0] + q as f64 - h - 1.0, y);
                }
            }
            let (mut a, mut b, mut cc, mut bb1, mut bb2) = (0.0, 0.0, 0.0, 0.0, 0.0);
            for i in 0..side {
                let py = i as f64 - h;
                for j in 0..side {
                    let m = mask[i * side + j];
                    let centre = (i + 1) * patch_side + j + 1;
                    let gx = patch[centre + 1] - patch[centre - 1];
                    let gy = patch[centre + patch_side] - patch[centre - patch_side];
                    let gxx = gx * gx * m;
                    let gxy = gx * gy * m;
                    let gyy = gy * gy * m;
                    let px = j as f64 - h;
                    a += gxx;
                    b += gxy;
                    cc += gyy;
                    bb1 += gxx * px + gxy * py;
                    bb2 += gxy * px + gyy * py;
                }
            }
            let det = a * cc - b * b;
            if det.abs() <= f64::EPSILON * f64::EPSILON {
                abandoned = iterations == 0;
                break;
            }
            let next = [
                c[0] + (cc * bb1 - b * bb2) / det,
                c[1] + (a * bb2 - b * bb1) / det,
            ];
            shift2 = (next[0] - c[0]).powi(2) + (next[1] - c[1]).powi(2);
            c = next;
            iterations += 1;
            if c[0] < 0.0 || c[0] >= width || c[1] < 0.0 || c[1] >= height {
                abandoned = true;
                break;
            }
            if shift2 <= epsilon2 {
                break;
            }
        }
        if abandoned || (c[0] - start[0]).abs() > h || (c[1] - start[1]).abs() > h {
            *corner = start;
            summary.left_unchanged += 1;
        } else {
            *corner = c;
            if shift2 > epsilon2 {
                summary.not_converged += 1;
            }
        }
    }
    summary
}
