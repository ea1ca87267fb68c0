//! The derivatives of a lens: distorted normalised coordinates of a camera-frame point with their
//! Jacobians with respect to the point and to the distortion coefficients (OpenCV's pinhole
//! models and the Kannala–Brandt fisheye), for the analytic Jacobians of calibration.

use crate::vision::camera::{DISTORTION_COEFFICIENT_NAMES, Distortion};

/// Most coefficients of any lens model (the rational one's).
const MAX_DISTORTION_COEFFICIENTS: usize = DISTORTION_COEFFICIENT_NAMES.len();

/// Off-axis angle below which the Kannala–Brandt derivative uses its series (error ~θ², where the
/// exact expression loses ~ε/θ² to cancellation).
const FISHEYE_SERIES_ANGLE_RAD: f64 = 1e-3;

/// Distorted normalised coordinates of a camera-frame point and their derivatives.
pub(crate) struct LensJacobian {
    pub(crate) distorted: [f64; 2],
    /// `∂(x', y')/∂(X, Y, Z)`, two rows.
    pub(crate) d_point: [[f64; 3]; 2],
    /// `∂(x', y')/∂coefficient`, columns in [`DistortionModel`]'s order; unused columns zero.
    pub(crate) d_coefficients: [[f64; MAX_DISTORTION_COEFFICIENTS]; 2],
}

/// The formulas of [`Distortion`], differentiated; `None` where [`CameraModel::project`] has no
/// image.
pub(crate) fn lens_jacobian(distortion: &Distortion, point: &[f64; 3]) -> Option<LensJacobian> {
    match *distortion {
        Distortion::None => pinhole_lens_jacobian([0.0; 6], [0.0; 2], point),
        Distortion::BrownConrady { k1, k2, p1, p2, k3 } => {
            pinhole_lens_jacobian([k1, k2, k3, 0.0, 0.0, 0.0], [p1, p2], point)
        }
        Distortion::Rational {
            k1,
            k2,
            p1,
            p2,
            k3,
            k4,
            k5,
            k6,
        } => pinhole_lens_jacobian([k1, k2, k3, k4, k5, k6], [p1, p2], point),
        Distortion::KannalaBrandt { k1, k2, k3, k4 } => {
            fisheye_lens_jacobian([k1, k2, k3, k4], point)
        }
    }
}

/// The pinhole family with radial coefficients `[k1, k2, k3, k4, k5, k6]` and tangential
/// `[p1, p2]`; coefficient columns in the rational model's order `k1, k2, p1, p2, k3, k4, k5, k6`
/// (whose first five are Brown–Conrady's).
pub(crate) fn pinhole_lens_jacobian(
    radial: [f64; 6],
    tangential: [f64; 2],
    point: &[f64; 3],
) -> Option<LensJacobian> {
    let [k1, k2, k3, k4, k5, k6] = radial;
    let [p1, p2] = tangential;
    let [big_x, big_y, big_z] = *point;
    if !(big_z > 0.0 && big_z.is_finite()) {
        return None;
    }
    let (x, y) = (big_x / big_z, big_y / big_z);
    let r2 = x * x + y * y;
    let numerator = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
    let denominator = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6));
    let factor = numerator / denominator;
    let d_numerator = k1 + r2 * (2.0 * k2 + 3.0 * r2 * k3);
    let d_denominator = k4 + r2 * (2.0 * k5 + 3.0 * r2 * k6);
    let d_factor = (d_numerator * denominator - numerator * d_denominator) / denominator.powi(2);
    let distorted = [
        x * factor + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
        y * factor + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
    ];
    let cross = 2.0 * x * y * d_factor + 2.0 * p1 * x + 2.0 * p2 * y;
    // ∂(x', y')/∂(x, y), then ∂(x, y)/∂(X, Y, Z) = [[1/Z, 0, −x/Z], [0, 1/Z, −y/Z]].
    let d_normalised = [
        [
            factor + 2.0 * x * x * d_factor + 2.0 * p1 * y + 6.0 * p2 * x,
            cross,
        ],
        [
            cross,
            factor + 2.0 * y * y * d_factor + 6.0 * p1 * y + 2.0 * p2 * x,
        ],
    ];
    let inverse_z = 1.0 / big_z;
    let d_point =
        d_normalised.map(|[a, b]| [a * inverse_z, b * inverse_z, -(a * x + b * y) * inverse_z]);
    let (r4, r6) = (r2 * r2, r2 * r2 * r2);
    let numerator_scale = 1.0 / denominator;
    let denominator_scale = -numerator / denominator.powi(2);
    let radial_columns = [
        (0, r2 * numerator_scale),
        (1, r4 * numerator_scale),
        (4, r6 * numerator_scale),
        (5, r2 * denominator_scale),
        (6, r4 * denominator_scale),
        (7, r6 * denominator_scale),
    ];
    let mut d_coefficients = [[0.0; MAX_DISTORTION_COEFFICIENTS]; 2];
    for (column, scale) in radial_columns {
        d_coefficients[0][column] = x * scale;
        d_coefficients[1][column] = y * scale;
    }
    d_coefficients[0][2] = 2.0 * x * y;
    d_coefficients[1][2] = r2 + 2.0 * y * y;
    d_coefficients[0][3] = r2 + 2.0 * x * x;
    d_coefficients[1][3] = 2.0 * x * y;
    Some(LensJacobian {
        distorted,
        d_point,
        d_coefficients,
    })
}

/// Kannala–Brandt: `x' = X·g`, `y' = Y·g` with `g = θd(θ)/ρ`, `ρ = √(X² + Y²)`,
/// `θ = atan2(ρ, Z)`. With `w = (∂g/∂ρ)/ρ`: `∂x'/∂X = g + X²·w`, `∂x'/∂Y = X·Y·w`,
/// `∂x'/∂Z = −X·θd'(θ)/(ρ² + Z²)`, and likewise for `y'`.
pub(crate) fn fisheye_lens_jacobian(
    coefficients: [f64; 4],
    point: &[f64; 3],
) -> Option<LensJacobian> {
    let [k1, k2, k3, k4] = coefficients;
    let [big_x, big_y, big_z] = *point;
    let rho = big_x.hypot(big_y);
    if !(rho.is_finite() && big_z.is_finite()) || (rho == 0.0 && big_z <= 0.0) {
        return None;
    }
    let range_squared = rho * rho + big_z * big_z;
    let theta = rho.atan2(big_z);
    let theta2 = theta * theta;
    let polynomial = 1.0 + theta2 * (k1 + theta2 * (k2 + theta2 * (k3 + theta2 * k4)));
    let d_theta_d =
        1.0 + theta2 * (3.0 * k1 + theta2 * (5.0 * k2 + theta2 * (7.0 * k3 + theta2 * 9.0 * k4)));
    // θ/ρ, its limit 1/Z on the axis.
    let theta_per_rho = if rho > 0.0 { theta / rho } else { 1.0 / big_z };
    let g = polynomial * theta_per_rho;
    let w = if theta < FISHEYE_SERIES_ANGLE_RAD {
        (2.0 * k1 - 2.0 / 3.0) / range_squared.powf(1.5)
    } else {
        (d_theta_d * big_z / range_squared - g) / (rho * rho)
    };
    let d_z = -d_theta_d / range_squared;
    let d_point = [
        [g + big_x * big_x * w, big_x * big_y * w, big_x * d_z],
        [big_x * big_y * w, g + big_y * big_y * w, big_y * d_z],
    ];
    let mut d_coefficients = [[0.0; MAX_DISTORTION_COEFFICIENTS]; 2];
    let mut power = theta2;
    let [x_row, y_row] = &mut d_coefficients;
    for (x_entry, y_entry) in x_row.iter_mut().zip(y_row.iter_mut()).take(4) {
        *x_entry = big_x * theta_per_rho * power;
        *y_entry = big_y * theta_per_rho * power;
        power *= theta2;
    }
    Some(LensJacobian {
        distorted: [big_x * g, big_y * g],
        d_point,
        d_coefficients,
    })
}
