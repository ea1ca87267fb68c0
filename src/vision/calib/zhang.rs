//! Zhang's closed form (2000): each view's board homography (the normalised DLT of
//! [`crate::vision::geometry::homography`]), the intrinsics from the `v_ij` constraints on
//! `B = K⁻ᵀK⁻¹` (zero skew imposed, solved by SVD, its singular values checked), and a plane's
//! pose from its homography. Also the bounded SVD and null vector the closed forms share.

use nalgebra::{DMatrix, DVector, Isometry3, Matrix3};

use crate::vision::calib::{
    CalibrationError, Conditioning, ImageSize, MIN_COPLANAR_POINTS, SVD_MAX_ITERATIONS,
    ZHANG_CONDITION_MIN,
};
use crate::vision::camera::Intrinsics;
use crate::vision::geometry::homography::homography_dlt as correspondence_homography;
use crate::vision::geometry::rotation::{isometry_from_parts, nearest_rotation};
use crate::vision::geometry::two_view::Correspondence;

/// SVD with an iteration bound; `None` for non-finite input or no convergence.
pub(super) fn bounded_svd(
    matrix: DMatrix<f64>,
) -> Option<nalgebra::SVD<f64, nalgebra::Dyn, nalgebra::Dyn>> {
    if !matrix.iter().all(|v| v.is_finite()) {
        return None;
    }
    nalgebra::SVD::try_new(matrix, true, true, f64::EPSILON, SVD_MAX_ITERATIONS)
}

/// The right singular vector of the smallest singular value of `matrix` (rows ≥ columns), with the
/// singular values in descending order.
pub(super) fn null_vector(matrix: DMatrix<f64>) -> Option<(DVector<f64>, Vec<f64>)> {
    let columns = matrix.ncols();
    // A wide matrix's SVD has too few right singular vectors: pad with zero rows.
    let matrix = if matrix.nrows() < columns {
        let mut padded = DMatrix::zeros(columns, columns);
        padded
            .view_mut((0, 0), (matrix.nrows(), columns))
            .copy_from(&matrix);
        padded
    } else {
        matrix
    };
    let svd = bounded_svd(matrix)?;
    let v_t = svd.v_t.as_ref()?;
    let (smallest, _) = svd
        .singular_values
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let mut values: Vec<f64> = svd.singular_values.iter().copied().collect();
    values.sort_by(|a, b| b.total_cmp(a));
    Some((v_t.row(smallest).transpose(), values))
}

/// The homography `H` with `[u, v, 1] ~ H·[x, y, 1]` from at least four point pairs (the normalised
/// DLT of [`crate::vision::geometry::homography`]), scaled to unit Frobenius norm.
pub(super) fn homography_dlt(source: &[[f64; 2]], target: &[[f64; 2]]) -> Option<Matrix3<f64>> {
    if source.len() != target.len() || source.len() < MIN_COPLANAR_POINTS {
        return None;
    }
    let correspondences: Vec<Correspondence> = source
        .iter()
        .zip(target)
        .map(|(&a, &b)| Correspondence { a, b })
        .collect();
    let homography = correspondence_homography(&correspondences).ok()?;
    let norm = homography.norm();
    (norm > 0.0 && norm.is_finite()).then(|| homography / norm)
}

/// Zhang's closed-form intrinsics and the singular-value ratio of his system.
pub(super) struct ClosedForm {
    pub(super) intrinsics: Intrinsics,
    pub(super) ratio: f64,
}

/// Zhang's `v_ij` row: `h_iᵀ·B·h_j = v_ijᵀ·b` with `b = [B11, B12, B22, B13, B23, B33]`.
pub(super) fn zhang_row(h: &Matrix3<f64>, i: usize, j: usize) -> [f64; 6] {
    let (a, b) = (h.column(i), h.column(j));
    [
        a[0] * b[0],
        a[0] * b[1] + a[1] * b[0],
        a[1] * b[1],
        a[2] * b[0] + a[0] * b[2],
        a[2] * b[1] + a[1] * b[2],
        a[2] * b[2],
    ]
}

/// Zhang (2000), section 3.1 and appendix B, with zero skew imposed as an extra equation
/// `B12 = 0`. Pixels are first mapped by `N` (centre to the origin, scale `2/(w + h)`) for
/// conditioning, and `K = N⁻¹·K'`.
pub(super) fn zhang_intrinsics(
    homographies: &[Matrix3<f64>],
    image_size: ImageSize,
) -> Result<ClosedForm, CalibrationError> {
    let width = f64::from(image_size.width_px);
    let height = f64::from(image_size.height_px);
    let scale = 2.0 / (width + height);
    let (centre_u, centre_v) = ((width - 1.0) / 2.0, (height - 1.0) / 2.0);
    let conditioning = Matrix3::new(
        scale,
        0.0,
        -scale * centre_u,
        0.0,
        scale,
        -scale * centre_v,
        0.0,
        0.0,
        1.0,
    );
    let mut system = DMatrix::zeros(2 * homographies.len() + 1, 6);
    for (view, homography) in homographies.iter().enumerate() {
        let h = conditioning * homography;
        let h = h / h.norm();
        let v12 = zhang_row(&h, 0, 1);
        let v11 = zhang_row(&h, 0, 0);
        let v22 = zhang_row(&h, 1, 1);
        let difference: [f64; 6] = std::array::from_fn(|k| v11[k] - v22[k]);
        for (offset, row) in [v12, difference].iter().enumerate() {
            let norm = row.iter().map(|v| v * v).sum::<f64>().sqrt();
            let norm = if norm > 0.0 { norm } else { 1.0 };
            for (column, value) in row.iter().enumerate() {
                system[(2 * view + offset, column)] = value / norm;
            }
        }
    }
    // Zero skew: B12 = 0.
    system[(2 * homographies.len(), 1)] = 1.0;
    let failed = CalibrationError::IllConditioned {
        measure: Conditioning::ZhangRatio,
        value: 0.0,
        threshold: ZHANG_CONDITION_MIN,
    };
    let (b, singular_values) = null_vector(system).ok_or(failed)?;
    let ratio = match singular_values.as_slice() {
        [largest, .., second_smallest, _] if *largest > 0.0 => second_smallest / largest,
        _ => 0.0,
    };
    if ratio.is_nan() || ratio < ZHANG_CONDITION_MIN {
        return Err(CalibrationError::IllConditioned {
            measure: Conditioning::ZhangRatio,
            value: ratio,
            threshold: ZHANG_CONDITION_MIN,
        });
    }
    let sign = if b[0] < 0.0 { -1.0 } else { 1.0 };
    let [b11, b12, b22, b13, b23, b33] = std::array::from_fn(|k| sign * b[k]);
    let denominator = b11 * b22 - b12 * b12;
    let v0 = (b12 * b13 - b11 * b23) / denominator;
    let lambda = b33 - (b13 * b13 + v0 * (b12 * b13 - b11 * b23)) / b11;
    let alpha = (lambda / b11).sqrt();
    let beta = (lambda * b11 / denominator).sqrt();
    let gamma = -b12 * alpha * alpha * beta / lambda;
    let u0 = gamma * v0 / beta - b13 * alpha * alpha / lambda;
    Ok(ClosedForm {
        intrinsics: Intrinsics {
            fx_px: alpha / scale,
            fy_px: beta / scale,
            cx_px: u0 / scale + centre_u,
            cy_px: v0 / scale + centre_v,
            width_px: image_size.width_px,
            height_px: image_size.height_px,
        },
        ratio,
    })
}

/// The plane's pose from its homography `H ~ K·[r1 r2 t]` (Zhang's section 3.1), with the plane in
/// front of the camera and `R` orthonormalised.
pub(super) fn pose_from_homography(
    k_inverse: &Matrix3<f64>,
    homography: &Matrix3<f64>,
) -> Option<Isometry3<f64>> {
    let a = k_inverse * homography;
    let (a1, a2, a3) = (a.column(0), a.column(1), a.column(2));
    let norms = a1.norm() + a2.norm();
    if !(norms > 0.0 && norms.is_finite()) {
        return None;
    }
    let mut lambda = 2.0 / norms;
    if a3.z < 0.0 {
        lambda = -lambda;
    }
    let r1 = a1 * lambda;
    let r2 = a2 * lambda;
    let r3 = r1.cross(&r2);
    let rotation = nearest_rotation(&Matrix3::from_columns(&[r1, r2, r3]))?;
    Some(isometry_from_parts(&rotation, a3 * lambda))
}
