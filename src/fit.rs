//! Least-squares fits of one point set onto another, for every layer that registers one frame
//! onto another: Umeyama's closed form (1991, "Least-squares estimation of transformation
//! parameters between two point patterns") of the rotation, translation and optional uniform scale
//! that best map `from` points onto `to` points. `ultrasonic::registration` fits
//! `yard_from_marvelmind` with it; `plan::scan` fits the layout to a scan with it in each ICP round.
//!
//! It minimises `Σ |to_i − (scale · R · from_i + t)|²`: the SVD of the cross-covariance
//! `Σxy = U D Vᵀ` gives `R = U S Vᵀ`, where `S = diag(1, 1, −1)` when `det U · det V < 0` (the
//! reflection fix) and the identity otherwise, so `R` is a proper rotation even for coplanar points.
//! Collinear or coincident points do not fix the rotation about their line and are refused.

use nalgebra::{Matrix3, SVD, SymmetricEigen, Vector3};

/// Pairs a fit needs at least: three non-collinear points fix a rotation.
pub const MIN_PAIRS: usize = 3;

/// Smallest RMS spread of a point set across its main axis for a fit, mm. Points closer to a line
/// than this leave the rotation about that line undetermined: it is half the ±20 mm ranging accuracy
/// of docs/lab.md, so such points carry no usable information about it.
pub const MIN_SPREAD_MM: f64 = 10.0;

/// Iterations allowed to the SVD and eigen decompositions (3×3: they converge in a handful).
const MAX_ITERATIONS: usize = 1000;

/// Which of the two point sets of a fit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    From,
    To,
}

/// Why no transform could be fitted.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum FitError {
    #[error("{found} point pairs; at least {needed} are needed")]
    TooFewPairs { found: usize, needed: usize },
    #[error("point pair {index} (0-based) has a coordinate that is not a finite number")]
    NonFinite { index: usize },
    #[error(
        "the {side:?} points are collinear or coincident: their spread across their main axis \
         (second singular value) is {singular_value_mm:.3} mm, at least {min_mm} mm is needed"
    )]
    Degenerate {
        side: Side,
        /// The second-largest singular value of the centred points divided by √n: their RMS spread
        /// across their main axis. The smallest (third) may be zero: coplanar points are fine.
        singular_value_mm: f64,
        min_mm: f64,
    },
    #[error("the singular value decomposition did not converge in {iterations} iterations")]
    NoConvergence { iterations: usize },
}

/// `to = scale · rotation · from + translation_mm`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Similarity3 {
    /// A proper rotation (orthonormal, determinant +1), row-major.
    pub rotation: [[f64; 3]; 3],
    pub translation_mm: [f64; 3],
    /// 1 unless the scale was free.
    pub scale: f64,
}

/// The centroid of `points` (not empty).
pub(crate) fn centroid(points: &[Vector3<f64>]) -> Vector3<f64> {
    points.iter().sum::<Vector3<f64>>() / points.len() as f64
}

/// The second-largest singular value of the centred points over √n: the RMS spread across the
/// points' main axis, mm.
pub(crate) fn spread_across_main_axis_mm(
    centred: &[Vector3<f64>],
    side: Side,
) -> Result<f64, FitError> {
    let covariance = centred
        .iter()
        .map(|p| p * p.transpose())
        .sum::<Matrix3<f64>>()
        / centred.len() as f64;
    let eigen = SymmetricEigen::try_new(covariance, f64::EPSILON, MAX_ITERATIONS).ok_or(
        FitError::NoConvergence {
            iterations: MAX_ITERATIONS,
        },
    )?;
    let mut variances_mm2: Vec<f64> = eigen.eigenvalues.iter().map(|v| v.max(0.0)).collect();
    variances_mm2.sort_by(|a, b| b.total_cmp(a));
    let singular_value_mm = variances_mm2[1].sqrt();
    if singular_value_mm < MIN_SPREAD_MM {
        return Err(FitError::Degenerate {
            side,
            singular_value_mm,
            min_mm: MIN_SPREAD_MM,
        });
    }
    Ok(singular_value_mm)
}

fn to_rows(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|r| [0, 1, 2].map(|c| m[(r, c)]))
}

/// The transform that best maps each `pairs[i].0` (from) onto `pairs[i].1` (to), by Umeyama's
/// method; with `is_scale_free` a uniform scale too, else scale 1.
pub fn umeyama(
    pairs: &[([f64; 3], [f64; 3])],
    is_scale_free: bool,
) -> Result<Similarity3, FitError> {
    if pairs.len() < MIN_PAIRS {
        return Err(FitError::TooFewPairs {
            found: pairs.len(),
            needed: MIN_PAIRS,
        });
    }
    if let Some(index) = pairs
        .iter()
        .position(|(from, to)| !from.iter().chain(to).all(|v| v.is_finite()))
    {
        return Err(FitError::NonFinite { index });
    }
    let from: Vec<Vector3<f64>> = pairs.iter().map(|p| Vector3::from(p.0)).collect();
    let to: Vec<Vector3<f64>> = pairs.iter().map(|p| Vector3::from(p.1)).collect();
    let mean_from = centroid(&from);
    let mean_to = centroid(&to);
    let from_centred: Vec<Vector3<f64>> = from.iter().map(|p| p - mean_from).collect();
    let to_centred: Vec<Vector3<f64>> = to.iter().map(|p| p - mean_to).collect();
    spread_across_main_axis_mm(&from_centred, Side::From)?;
    spread_across_main_axis_mm(&to_centred, Side::To)?;

    let n = pairs.len() as f64;
    let cross_covariance = from_centred
        .iter()
        .zip(&to_centred)
        .map(|(x, y)| y * x.transpose())
        .sum::<Matrix3<f64>>()
        / n;
    let no_convergence = FitError::NoConvergence {
        iterations: MAX_ITERATIONS,
    };
    // `try_new` sorts the singular values in descending order: the last is the smallest.
    let svd = SVD::try_new(cross_covariance, true, true, f64::EPSILON, MAX_ITERATIONS)
        .ok_or(no_convergence.clone())?;
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(no_convergence);
    };
    let reflection = if u.determinant() * v_t.determinant() < 0.0 {
        -1.0
    } else {
        1.0
    };
    let s = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, reflection));
    let rotation = u * s * v_t;
    let scale = if is_scale_free {
        let variance_from_mm2 = from_centred.iter().map(|p| p.norm_squared()).sum::<f64>() / n;
        let d = svd.singular_values;
        (d[0] + d[1] + reflection * d[2]) / variance_from_mm2
    } else {
        1.0
    };
    let translation = mean_to - scale * rotation * mean_from;
    Ok(Similarity3 {
        rotation: to_rows(&rotation),
        translation_mm: translation.into(),
        scale,
    })
}
