//! What the two-view models ([`super::homography`], [`super::essential`]) share: the
//! [`Correspondence`] of a point in image A with a point in image B, the errors of two-view
//! estimation, checks of the input, inlier selection, and bounded singular-value decompositions.
//!
//! Pure: no IO, no clock, no threads; every decomposition is bounded; non-finite input is an error,
//! never a panic.

use nalgebra::{DMatrix, Matrix3};
use serde::{Deserialize, Serialize};

use crate::vision::geometry::lm::LmError;
use crate::vision::geometry::ransac::{RansacError, RansacResult};

/// `√(λ_min/λ_max)` of the normalised points' scatter matrix below which the points of one image
/// count as collinear.
pub(super) const COLLINEAR_SPREAD_RATIO_MIN: f64 = 1e-9;

/// Second-smallest over largest singular value of the DLT design matrix below which the
/// homography is not unique.
pub(super) const DLT_NULL_SPACE_RATIO_MIN: f64 = 1e-10;

/// Smallest over largest singular value of the normalised homography below which it is singular.
pub(super) const HOMOGRAPHY_CONDITION_MIN: f64 = 1e-8;

/// Upper bound on the implicit-shift iterations of one SVD.
pub(super) const SVD_MAX_ITERATIONS: usize = 1000;

/// Columns of the DLT and epipolar design matrices: the entries of a 3×3 matrix.
pub(super) const MATRIX3_ENTRIES: usize = 9;

/// Rounds of "fit on inliers, refine, recompute the inliers" after RANSAC, at most.
pub(super) const FINAL_REFINEMENT_ROUNDS: usize = 3;

/// One of the two images.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum View {
    /// Image A, the source of [`Correspondence::a`].
    A,
    /// Image B, the source of [`Correspondence::b`].
    B,
}

impl std::fmt::Display for View {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::A => "A",
            Self::B => "B",
        })
    }
}

/// A point in image A matched with a point in image B (pixels for the homography, normalised
/// coordinates for the essential matrix).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Correspondence {
    /// The point in image A.
    pub a: [f64; 2],
    /// The point in image B.
    pub b: [f64; 2],
}

/// Errors of two-view estimation.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum GeometryError {
    /// Fewer correspondences than the problem needs.
    #[error("{given} correspondences given, at least {needed} needed")]
    TooFewCorrespondences { given: usize, needed: usize },
    /// A correspondence has a NaN or infinite coordinate.
    #[error("correspondence {index} is not finite: a = {a:?}, b = {b:?}")]
    NonFiniteCorrespondence {
        index: usize,
        a: [f64; 2],
        b: [f64; 2],
    },
    /// All points of one image coincide.
    #[error(
        "all points in image {view} coincide (mean distance {mean_distance} from the centroid)"
    )]
    CoincidentPoints { view: View, mean_distance: f64 },
    /// All points of one image lie on one line.
    #[error(
        "the points in image {view} are collinear (spread ratio {spread_ratio:e}, minimum {COLLINEAR_SPREAD_RATIO_MIN:e})"
    )]
    CollinearPoints { view: View, spread_ratio: f64 },
    /// The correspondences leave a family of homographies (e.g. three of four points collinear).
    #[error(
        "the correspondences do not determine a unique homography (singular value ratio {singular_value_ratio:e}, minimum {DLT_NULL_SPACE_RATIO_MIN:e})"
    )]
    UnderdeterminedHomography { singular_value_ratio: f64 },
    /// The homography is singular: it maps the plane onto a line or a point.
    #[error(
        "the homography is singular (condition ratio {condition_ratio:e}, minimum {HOMOGRAPHY_CONDITION_MIN:e})"
    )]
    SingularHomography { condition_ratio: f64 },
    /// A matrix given or formed has a NaN or infinite entry.
    #[error("a matrix has a non-finite entry")]
    NonFiniteMatrix,
    /// The matrix is zero and cannot be an essential matrix.
    #[error("not an essential matrix: singular values {singular_values:?}")]
    NotEssential { singular_values: [f64; 3] },
    /// An SVD did not converge.
    #[error("an SVD did not converge within {iterations} iterations")]
    SvdNotConverged { iterations: usize },
    /// No correspondence triangulates in front of both cameras under any of the four poses.
    #[error(
        "none of {correspondences} correspondences triangulates in front of both cameras under any of the four poses"
    )]
    NoPointInFront { correspondences: usize },
    /// The robust search failed.
    #[error("robust estimation failed: {0}")]
    Ransac(#[from] RansacError),
    /// The refinement could not start.
    #[error("refinement failed: {0}")]
    Refinement(#[from] LmError),
}

pub(super) fn validate(
    correspondences: &[Correspondence],
    needed: usize,
) -> Result<(), GeometryError> {
    if correspondences.len() < needed {
        return Err(GeometryError::TooFewCorrespondences {
            given: correspondences.len(),
            needed,
        });
    }
    for (index, c) in correspondences.iter().enumerate() {
        if !c.a.iter().chain(&c.b).all(|v| v.is_finite()) {
            return Err(GeometryError::NonFiniteCorrespondence {
                index,
                a: c.a,
                b: c.b,
            });
        }
    }
    Ok(())
}

pub(super) fn is_finite3(m: &Matrix3<f64>) -> bool {
    m.iter().all(|v| v.is_finite())
}

/// Entry `index` (row-major) of a 3×3 matrix.
pub(super) fn row_major(m: &Matrix3<f64>, index: usize) -> f64 {
    m[(index / 3, index % 3)]
}

// ---------------------------------------------------------------------------------------------
// Decompositions
// ---------------------------------------------------------------------------------------------

/// Singular values in descending order with their right singular vectors.
pub(super) struct RightSingular {
    pub(super) values: Vec<f64>,
    pub(super) vectors: Vec<Vec<f64>>,
}

/// The right singular vectors of `matrix` (rows padded with zeros up to the column count, so all
/// of them, the null space included, are returned).
pub(super) fn right_singular(matrix: DMatrix<f64>) -> Result<RightSingular, GeometryError> {
    if !matrix.iter().all(|v| v.is_finite()) {
        return Err(GeometryError::NonFiniteMatrix);
    }
    let columns = matrix.ncols();
    let matrix = if matrix.nrows() < columns {
        matrix.resize_vertically(columns, 0.0)
    } else {
        matrix
    };
    let not_converged = GeometryError::SvdNotConverged {
        iterations: SVD_MAX_ITERATIONS,
    };
    let svd = matrix
        .try_svd_unordered(false, true, f64::EPSILON, SVD_MAX_ITERATIONS)
        .ok_or(not_converged)?;
    let v_t = svd.v_t.ok_or(not_converged)?;
    let mut order: Vec<usize> = (0..svd.singular_values.len()).collect();
    order.sort_by(|&i, &j| svd.singular_values[j].total_cmp(&svd.singular_values[i]));
    Ok(RightSingular {
        values: order.iter().map(|&i| svd.singular_values[i]).collect(),
        vectors: order
            .iter()
            .map(|&i| v_t.row(i).iter().copied().collect())
            .collect(),
    })
}

/// SVD of a 3×3 matrix with the singular values in descending order.
pub(super) struct Svd3 {
    pub(super) u: Matrix3<f64>,
    pub(super) singular_values: [f64; 3],
    pub(super) v: Matrix3<f64>,
}

pub(super) fn svd3(m: &Matrix3<f64>) -> Result<Svd3, GeometryError> {
    if !is_finite3(m) {
        return Err(GeometryError::NonFiniteMatrix);
    }
    let not_converged = GeometryError::SvdNotConverged {
        iterations: SVD_MAX_ITERATIONS,
    };
    let svd = m
        .try_svd_unordered(true, true, f64::EPSILON, SVD_MAX_ITERATIONS)
        .ok_or(not_converged)?;
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(not_converged);
    };
    let s = svd.singular_values;
    let mut order = [0, 1, 2];
    order.sort_by(|&i, &j| s[j].total_cmp(&s[i]));
    let mut sorted_u = Matrix3::zeros();
    let mut sorted_v = Matrix3::zeros();
    for (k, &i) in order.iter().enumerate() {
        sorted_u.set_column(k, &u.column(i));
        sorted_v.set_column(k, &v_t.row(i).transpose());
    }
    Ok(Svd3 {
        u: sorted_u,
        singular_values: [s[order[0]], s[order[1]], s[order[2]]],
        v: sorted_v,
    })
}

/// Indices (sorted) of the correspondences whose residual under `residual` is below `threshold`.
pub(super) fn inliers_below(
    correspondences: &[Correspondence],
    threshold: f64,
    residual: impl Fn(&Correspondence) -> f64,
) -> Vec<usize> {
    correspondences
        .iter()
        .enumerate()
        .filter(|(_, c)| residual(c) < threshold)
        .map(|(i, _)| i)
        .collect()
}

/// RANSAC's model refitted on its inliers: up to [`FINAL_REFINEMENT_ROUNDS`] rounds of `refit` on
/// the current inliers and a new inlier set under `residual`, stopping when the set no longer
/// changes, when a refit fails, or when it would leave fewer than `needed` inliers.
pub(super) fn refine_on_inliers<M: Copy>(
    correspondences: &[Correspondence],
    threshold: f64,
    needed: usize,
    found: RansacResult<M>,
    refit: impl Fn(&M, &[Correspondence]) -> Option<M>,
    residual: impl Fn(&M, &Correspondence) -> f64,
) -> RansacResult<M> {
    let mut model = found.model;
    let mut inliers = found.inliers;
    for _ in 0..FINAL_REFINEMENT_ROUNDS {
        let fit_set = subset(correspondences, &inliers);
        let Some(refined) = refit(&model, &fit_set) else {
            break;
        };
        let refined_inliers = inliers_below(correspondences, threshold, |c| residual(&refined, c));
        if refined_inliers.len() < needed {
            break;
        }
        let unchanged = refined_inliers == inliers;
        model = refined;
        inliers = refined_inliers;
        if unchanged {
            break;
        }
    }
    let residuals = inliers
        .iter()
        .map(|&i| residual(&model, &correspondences[i]))
        .collect();
    RansacResult {
        model,
        inliers,
        residuals,
        iterations: found.iterations,
    }
}

pub(super) fn subset(correspondences: &[Correspondence], indices: &[usize]) -> Vec<Correspondence> {
    indices
        .iter()
        .filter_map(|&i| correspondences.get(i).copied())
        .collect()
}
