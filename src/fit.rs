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
//!
//! Least squares follows every pair, a mistyped one too: [`umeyama_robust`] finds the pairs that
//! agree by RANSAC (Fischler & Bolles 1981) over minimal sets of three pairs, each fitted by
//! Umeyama's method and scored by MSAC's truncated squared residuals (Torr & Zisserman 2000), then
//! fits the consensus by least squares until its inliers stop changing. Small sets are searched
//! exhaustively (every triple, so the result does not depend on a seed); larger ones by seeded
//! sampling. When every pair is an inlier of the least-squares fit of all of them, that fit is the
//! answer, bit for bit.

use nalgebra::{Matrix3, SVD, SymmetricEigen, Vector3};
use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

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

/// Probability that the sampled search has drawn at least one minimal set of inliers when it
/// stops early (the usual RANSAC confidence).
const RANSAC_CONFIDENCE: f64 = 0.999;

/// Least-squares refits of the consensus at most; it settles in two or three.
const MAX_REFINEMENTS: usize = 20;

/// How [`umeyama_robust`] tells inliers from outliers, and how hard it searches.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RobustConfig {
    /// A pair whose residual is at most this under a transform is one of its inliers, mm.
    pub inlier_threshold_mm: f64,
    /// Minimal sets tried at most. When the pairs have no more triples than this, every triple is
    /// tried, in order; else this many are drawn (fewer once [`RANSAC_CONFIDENCE`] is reached).
    pub max_hypotheses: usize,
    /// The seed of the draws.
    pub seed: u64,
}

/// The transform the inliers agree on.
#[derive(Clone, Debug, PartialEq)]
pub struct RobustFit {
    /// The least-squares fit of the inliers.
    pub transform: Similarity3,
    /// `|to − transform(from)|` of every pair, in input order, mm.
    pub residuals_mm: Vec<f64>,
    /// The indices of the pairs within the threshold of `transform`, ascending.
    pub inliers: Vec<usize>,
}

impl Similarity3 {
    /// `scale · rotation · from + translation_mm`.
    pub fn apply(&self, from: [f64; 3]) -> [f64; 3] {
        let rotation = Matrix3::from_fn(|r, c| self.rotation[r][c]);
        (self.scale * (rotation * Vector3::from(from)) + Vector3::from(self.translation_mm)).into()
    }

    /// `|to − apply(from)|` of every pair, mm.
    pub fn residuals_mm(&self, pairs: &[([f64; 3], [f64; 3])]) -> Vec<f64> {
        pairs
            .iter()
            .map(|(from, to)| (Vector3::from(*to) - Vector3::from(self.apply(*from))).norm())
            .collect()
    }
}

/// The indices of the residuals at most `threshold_mm`, ascending.
fn inliers_of(residuals_mm: &[f64], threshold_mm: f64) -> Vec<usize> {
    residuals_mm
        .iter()
        .enumerate()
        .filter(|(_, r)| **r <= threshold_mm)
        .map(|(i, _)| i)
        .collect()
}

/// The least-squares fit of the pairs at `indices`.
fn fit_subset(
    pairs: &[([f64; 3], [f64; 3])],
    indices: &[usize],
    is_scale_free: bool,
) -> Result<Similarity3, FitError> {
    let subset: Vec<([f64; 3], [f64; 3])> = indices.iter().map(|&i| pairs[i]).collect();
    umeyama(&subset, is_scale_free)
}

/// The number of triples of `n` things, saturating.
fn triples(n: usize) -> usize {
    let n = n as u128;
    let count = n * n.saturating_sub(1) * n.saturating_sub(2) / 6;
    usize::try_from(count).unwrap_or(usize::MAX)
}

/// The transform that most pairs agree on (see the module's text): RANSAC over minimal sets of
/// [`MIN_PAIRS`] pairs, then least squares over the consensus until its inliers stop changing.
/// Fails as [`umeyama`] does on too few pairs, a non-finite coordinate, or points that are
/// degenerate as a whole and in every minimal set.
pub fn umeyama_robust(
    pairs: &[([f64; 3], [f64; 3])],
    is_scale_free: bool,
    config: &RobustConfig,
) -> Result<RobustFit, FitError> {
    let threshold = config.inlier_threshold_mm;
    let whole = umeyama(pairs, is_scale_free);
    match &whole {
        Err(FitError::Degenerate { .. }) => {}
        Err(e) => return Err(e.clone()),
        Ok(transform) => {
            let residuals_mm = transform.residuals_mm(pairs);
            if residuals_mm.iter().all(|r| *r <= threshold) {
                return Ok(RobustFit {
                    transform: *transform,
                    inliers: (0..pairs.len()).collect(),
                    residuals_mm,
                });
            }
        }
    }
    // MSAC's cost: a pair costs its squared residual, at most the threshold's square.
    let cost = |transform: &Similarity3| -> f64 {
        transform
            .residuals_mm(pairs)
            .iter()
            .map(|r| r.min(threshold).powi(2))
            .sum()
    };
    let mut best: Option<(f64, Similarity3)> = None;
    let mut consider = |set: [usize; 3]| -> Option<usize> {
        let transform = fit_subset(pairs, &set, is_scale_free).ok()?;
        let c = cost(&transform);
        if best.is_none_or(|(b, _)| c < b) {
            best = Some((c, transform));
            Some(inliers_of(&transform.residuals_mm(pairs), threshold).len())
        } else {
            None
        }
    };
    let n = pairs.len();
    if triples(n) <= config.max_hypotheses {
        for i in 0..n {
            for j in i + 1..n {
                for k in j + 1..n {
                    consider([i, j, k]);
                }
            }
        }
    } else {
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let mut needed = config.max_hypotheses;
        let mut tried = 0;
        while tried < needed.min(config.max_hypotheses) {
            tried += 1;
            let i = rng.random_range(0..n);
            let j = rng.random_range(0..n);
            let k = rng.random_range(0..n);
            if i == j || j == k || i == k {
                continue;
            }
            if let Some(inliers) = consider([i, j, k]) {
                let w = inliers as f64 / n as f64;
                let draws = (1.0 - RANSAC_CONFIDENCE).ln() / (1.0 - w.powi(3)).ln();
                if draws.is_finite() && draws >= 0.0 {
                    needed = (draws.ceil() as usize).max(1);
                }
            }
        }
    }
    let Some((_, mut transform)) = best else {
        // No minimal set fixes a transform: the whole set's error says why.
        return match whole {
            Ok(transform) => Ok(RobustFit {
                residuals_mm: transform.residuals_mm(pairs),
                inliers: inliers_of(&transform.residuals_mm(pairs), threshold),
                transform,
            }),
            Err(e) => Err(e),
        };
    };
    let mut inliers = inliers_of(&transform.residuals_mm(pairs), threshold);
    for _ in 0..MAX_REFINEMENTS {
        if inliers.len() < MIN_PAIRS {
            break;
        }
        let Ok(refined) = fit_subset(pairs, &inliers, is_scale_free) else {
            break;
        };
        let refined_inliers = inliers_of(&refined.residuals_mm(pairs), threshold);
        transform = refined;
        if refined_inliers == inliers {
            break;
        }
        inliers = refined_inliers;
    }
    let residuals_mm = transform.residuals_mm(pairs);
    Ok(RobustFit {
        inliers: inliers_of(&residuals_mm, threshold),
        residuals_mm,
        transform,
    })
}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    const CONFIG: RobustConfig = RobustConfig {
        inlier_threshold_mm: 60.0,
        max_hypotheses: 10_000,
        seed: 1,
    };

    type Pair = ([f64; 3], [f64; 3]);

    /// `to = R · from + t` for a turned, tilted frame, with a few millimetres of fixed "noise".
    fn pairs(n: usize) -> (Similarity3, Vec<Pair>) {
        let rotation = Rotation3::from_euler_angles(0.01, -0.02, 0.9);
        let truth = Similarity3 {
            rotation: to_rows(rotation.matrix()),
            translation_mm: [-950.0, 2300.0, 15.0],
            scale: 1.0,
        };
        let pairs = (0..n)
            .map(|i| {
                let f = i as f64;
                let from = [
                    (f * 1777.0) % 6000.0,
                    (f * 911.0) % 3500.0,
                    if i % 3 == 0 { 1700.0 } else { 150.0 },
                ];
                let mut to = truth.apply(from);
                to[i % 3] += [4.0, -3.0, 2.5, -5.0][i % 4];
                (from, to)
            })
            .collect();
        (truth, pairs)
    }

    fn translation_error_mm(a: &Similarity3, b: &Similarity3) -> f64 {
        (Vector3::from(a.translation_mm) - Vector3::from(b.translation_mm)).norm()
    }

    #[test]
    fn without_outliers_the_robust_fit_is_the_least_squares_fit_bit_for_bit() {
        let (_, pairs) = pairs(12);
        let robust = umeyama_robust(&pairs, false, &CONFIG).unwrap();
        assert_eq!(robust.transform, umeyama(&pairs, false).unwrap());
        assert_eq!(robust.inliers, (0..12).collect::<Vec<_>>());
    }

    #[test]
    fn an_outlier_is_found_and_the_true_transform_recovered() {
        let (truth, mut clean) = pairs(12);
        let least_squares_clean = umeyama(&clean, false).unwrap();
        clean[5].1[1] -= 5000.0;
        let plain = umeyama(&clean, false).unwrap();
        assert!(translation_error_mm(&plain, &truth) > 100.0);
        for config in [
            CONFIG,
            // Too few hypotheses for every triple: the seeded draws find it too.
            RobustConfig {
                max_hypotheses: 100,
                ..CONFIG
            },
        ] {
            let robust = umeyama_robust(&clean, false, &config).unwrap();
            let expected: Vec<usize> = (0..12).filter(|&i| i != 5).collect();
            assert_eq!(robust.inliers, expected);
            assert!(robust.residuals_mm[5] > 4900.0, "{:?}", robust.residuals_mm);
            assert!(translation_error_mm(&robust.transform, &truth) < 10.0);
            let without: Vec<_> = expected.iter().map(|&i| clean[i]).collect();
            assert_eq!(robust.transform, umeyama(&without, false).unwrap());
            assert!(translation_error_mm(&robust.transform, &least_squares_clean) < 10.0);
        }
    }

    #[test]
    fn the_robust_fit_fails_as_the_plain_one_on_bad_sets() {
        let (_, pairs) = pairs(2);
        assert_eq!(
            umeyama_robust(&pairs, false, &CONFIG),
            Err(FitError::TooFewPairs {
                found: 2,
                needed: 3
            })
        );
        let line: Vec<_> = (0..5)
            .map(|i| {
                let p = [f64::from(i) * 1000.0, 0.0, 0.0];
                (p, p)
            })
            .collect();
        assert!(matches!(
            umeyama_robust(&line, true, &CONFIG),
            Err(FitError::Degenerate { .. })
        ));
    }
}
