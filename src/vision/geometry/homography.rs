//! The plane-induced homography between two images: the normalised DLT (the one in the crate; the
//! calibration's Zhang start uses it too), the transfer error, least-squares refinement with
//! [`lm::minimise`], and robust estimation with [`ransac`].
//!
//! # Frames and conventions
//!
//! - A [`Correspondence`] pairs a point `a` in image A with a point `b` in image B.
//! - **Homography** `H = b_from_a`: `b ~ H·[a; 1]`, both in pixels (OpenCV's convention, see
//!   `camera`). Returned normalised so that `h33 = 1`, or to unit Frobenius norm when `h33` is
//!   (nearly) zero. Its residual is the **transfer error in image B**, `‖π(H·a) − b‖` in pixels
//!   (one-sided, as MATLAB's `estimateGeometricTransform2D` and OpenCV's `findHomography`); the
//!   refinement minimises the sum of its squares, so image A is taken as exact.
//!
//! # Solver
//!
//! The normalised DLT (Hartley): both point sets are translated to their centroid and scaled to
//! mean distance √2, `H` is the right singular vector of the smallest singular value of the 2n×9
//! design matrix, then de-normalised.
//!
//! Pure: no IO, no clock, no threads; every decomposition is bounded; non-finite input is an error,
//! never a panic.

use nalgebra::{DMatrix, DVector, Matrix3};

use crate::vision::geometry::lm::{self, LeastSquares, LmOptions};
use crate::vision::geometry::ransac::{self, RansacModel, RansacOptions, RansacResult};
use crate::vision::geometry::two_view::{
    COLLINEAR_SPREAD_RATIO_MIN, Correspondence, DLT_NULL_SPACE_RATIO_MIN, GeometryError,
    HOMOGRAPHY_CONDITION_MIN, MATRIX3_ENTRIES, View, is_finite3, refine_on_inliers, right_singular,
    row_major, svd3, validate,
};

/// Correspondences in a minimal homography sample.
pub const HOMOGRAPHY_SAMPLE_SIZE: usize = 4;

/// MATLAB's default `MaxDistance` of `estimateGeometricTransform2D`, in pixels: a reasonable
/// homography threshold for features located to a few tenths of a pixel.
pub const HOMOGRAPHY_DEFAULT_THRESHOLD_PX: f64 = 1.5;

/// Mean distance of the normalised points from their centroid (Hartley's √2).
const NORMALISED_MEAN_DISTANCE: f64 = std::f64::consts::SQRT_2;

/// Mean distance from the centroid, relative to `1 + |centroid|`, below which the points of one
/// image count as coincident.
const COINCIDENT_RELATIVE_MAX: f64 = 1e-12;

/// Twice a triangle's area over its longest side squared, below which three points of a minimal
/// homography sample count as collinear and the sample is skipped.
const SAMPLE_COLLINEAR_RATIO_MIN: f64 = 1e-3;

/// `|h33|` relative to `‖H‖_F` above which a homography is scaled to `h33 = 1`.
const H33_RELATIVE_MIN: f64 = 1e-10;

/// `|w|` relative to `|h31·x| + |h32·y| + |h33|` at or below which a point maps to the line at
/// infinity.
const HOMOGENEOUS_W_RELATIVE_MIN: f64 = 1e-12;

// ---------------------------------------------------------------------------------------------
// Homography
// ---------------------------------------------------------------------------------------------

/// Hartley's normalising similarity of one image's points: `p ↦ s·(p − c)`.
struct Normalisation {
    centroid: [f64; 2],
    scale: f64,
}

impl Normalisation {
    /// The normalisation of the points `pick(c)`; rejects coincident and collinear sets.
    fn of(
        correspondences: &[&Correspondence],
        pick: fn(&Correspondence) -> [f64; 2],
        view: View,
    ) -> Result<Self, GeometryError> {
        let n = correspondences.len() as f64;
        let mut centroid = [0.0, 0.0];
        for c in correspondences {
            let p = pick(c);
            centroid[0] += p[0] / n;
            centroid[1] += p[1] / n;
        }
        let mean_distance = correspondences
            .iter()
            .map(|c| {
                let p = pick(c);
                (p[0] - centroid[0]).hypot(p[1] - centroid[1])
            })
            .sum::<f64>()
            / n;
        let centroid_norm = centroid[0].hypot(centroid[1]);
        if mean_distance.is_nan()
            || mean_distance <= COINCIDENT_RELATIVE_MAX * (1.0 + centroid_norm)
        {
            return Err(GeometryError::CoincidentPoints {
                view,
                mean_distance,
            });
        }
        let normalisation = Self {
            centroid,
            scale: NORMALISED_MEAN_DISTANCE / mean_distance,
        };
        let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
        for c in correspondences {
            let [x, y] = normalisation.apply(pick(c));
            sxx += x * x;
            sxy += x * y;
            syy += y * y;
        }
        let half_trace = 0.5 * (sxx + syy);
        let half_gap = (0.5 * (sxx - syy)).hypot(sxy);
        let largest = half_trace + half_gap;
        let smallest = (half_trace - half_gap).max(0.0);
        let spread_ratio = (smallest / largest).sqrt();
        if spread_ratio.is_nan() || spread_ratio < COLLINEAR_SPREAD_RATIO_MIN {
            return Err(GeometryError::CollinearPoints { view, spread_ratio });
        }
        Ok(normalisation)
    }

    fn apply(&self, p: [f64; 2]) -> [f64; 2] {
        [
            (p[0] - self.centroid[0]) * self.scale,
            (p[1] - self.centroid[1]) * self.scale,
        ]
    }

    fn matrix(&self) -> Matrix3<f64> {
        let s = self.scale;
        Matrix3::new(
            s,
            0.0,
            -s * self.centroid[0],
            0.0,
            s,
            -s * self.centroid[1],
            0.0,
            0.0,
            1.0,
        )
    }

    fn inverse_matrix(&self) -> Matrix3<f64> {
        let r = 1.0 / self.scale;
        Matrix3::new(
            r,
            0.0,
            self.centroid[0],
            0.0,
            r,
            self.centroid[1],
            0.0,
            0.0,
            1.0,
        )
    }
}

/// Scales `h` to `h33 = 1`, or to unit Frobenius norm when `h33` is (nearly) zero.
fn normalise_homography(h: &Matrix3<f64>) -> Matrix3<f64> {
    let norm = h.norm();
    let h33 = h[(2, 2)];
    if h33.abs() > H33_RELATIVE_MIN * norm {
        h / h33
    } else if norm > 0.0 {
        h / norm
    } else {
        *h
    }
}

/// The normalised DLT on validated (finite, at least four) correspondences.
fn dlt(correspondences: &[&Correspondence]) -> Result<Matrix3<f64>, GeometryError> {
    let n = correspondences.len();
    if n < HOMOGRAPHY_SAMPLE_SIZE {
        return Err(GeometryError::TooFewCorrespondences {
            given: n,
            needed: HOMOGRAPHY_SAMPLE_SIZE,
        });
    }
    let from_a = Normalisation::of(correspondences, |c| c.a, View::A)?;
    let from_b = Normalisation::of(correspondences, |c| c.b, View::B)?;
    let mut design = DMatrix::zeros((2 * n).max(MATRIX3_ENTRIES), MATRIX3_ENTRIES);
    for (i, c) in correspondences.iter().enumerate() {
        let [x, y] = from_a.apply(c.a);
        let [u, v] = from_b.apply(c.b);
        let rows = [
            [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v],
            [x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y, -u],
        ];
        for (k, row) in rows.iter().enumerate() {
            for (j, &value) in row.iter().enumerate() {
                design[(2 * i + k, j)] = value;
            }
        }
    }
    let svd = right_singular(design)?;
    let singular_value_ratio = svd.values[MATRIX3_ENTRIES - 2] / svd.values[0];
    if singular_value_ratio.is_nan() || singular_value_ratio < DLT_NULL_SPACE_RATIO_MIN {
        return Err(GeometryError::UnderdeterminedHomography {
            singular_value_ratio,
        });
    }
    let normalised = Matrix3::from_row_slice(&svd.vectors[MATRIX3_ENTRIES - 1]);
    let s = svd3(&normalised)?.singular_values;
    let condition_ratio = s[2] / s[0];
    if condition_ratio.is_nan() || condition_ratio < HOMOGRAPHY_CONDITION_MIN {
        return Err(GeometryError::SingularHomography { condition_ratio });
    }
    let h = from_b.inverse_matrix() * normalised * from_a.matrix();
    if !is_finite3(&h) {
        return Err(GeometryError::NonFiniteMatrix);
    }
    Ok(normalise_homography(&h))
}

/// The homography `b_from_a` through the correspondences (pixels) by the normalised DLT, exact
/// for four correspondences, algebraic least squares for more. Normalised to `h33 = 1` when
/// possible, else to unit Frobenius norm.
///
/// # Errors
///
/// [`GeometryError::TooFewCorrespondences`] below four, [`GeometryError::NonFiniteCorrespondence`],
/// [`GeometryError::CoincidentPoints`] or [`GeometryError::CollinearPoints`] when the points of
/// one image are all equal or all on a line, [`GeometryError::UnderdeterminedHomography`] when
/// the correspondences leave a family of solutions (three of four points collinear, duplicates),
/// [`GeometryError::SingularHomography`] when the solution maps the plane onto a line.
pub fn homography_dlt(correspondences: &[Correspondence]) -> Result<Matrix3<f64>, GeometryError> {
    validate(correspondences, HOMOGRAPHY_SAMPLE_SIZE)?;
    let refs: Vec<&Correspondence> = correspondences.iter().collect();
    dlt(&refs)
}

/// The image of the pixel `p` under `h`: `π(H·[p; 1])`. `None` when `p` maps to the line at
/// infinity (or the result is not finite).
#[must_use]
pub fn apply_homography(h: &Matrix3<f64>, p: [f64; 2]) -> Option<[f64; 2]> {
    let [x, y] = p;
    let w = h[(2, 0)] * x + h[(2, 1)] * y + h[(2, 2)];
    let w_scale = (h[(2, 0)] * x).abs() + (h[(2, 1)] * y).abs() + h[(2, 2)].abs();
    if w.is_nan() || w.abs() <= HOMOGENEOUS_W_RELATIVE_MIN * w_scale {
        return None;
    }
    let u = (h[(0, 0)] * x + h[(0, 1)] * y + h[(0, 2)]) / w;
    let v = (h[(1, 0)] * x + h[(1, 1)] * y + h[(1, 2)]) / w;
    (u.is_finite() && v.is_finite()).then_some([u, v])
}

/// The transfer error in image B, `‖π(H·a) − b‖`, in pixels; infinite when `a` maps to the line
/// at infinity.
#[must_use]
pub fn transfer_error_px(h: &Matrix3<f64>, correspondence: &Correspondence) -> f64 {
    match apply_homography(h, correspondence.a) {
        Some([u, v]) => (u - correspondence.b[0]).hypot(v - correspondence.b[1]),
        None => f64::INFINITY,
    }
}

/// Transfer errors in image B as least squares over the eight entries of `H` other than the one
/// held at 1 (used on Hartley-normalised coordinates, see [`refine_homography`]).
struct TransferErrorProblem<'a> {
    correspondences: &'a [Correspondence],
    fixed_entry: usize,
}

impl TransferErrorProblem<'_> {
    fn homography(&self, parameters: &DVector<f64>) -> Matrix3<f64> {
        let mut entries = [1.0; MATRIX3_ENTRIES];
        let mut free = parameters.iter();
        for (i, entry) in entries.iter_mut().enumerate() {
            if i != self.fixed_entry {
                *entry = free.next().copied().unwrap_or(f64::NAN);
            }
        }
        Matrix3::from_row_slice(&entries)
    }
}

impl LeastSquares for TransferErrorProblem<'_> {
    fn parameter_count(&self) -> usize {
        MATRIX3_ENTRIES - 1
    }

    fn residual_count(&self) -> usize {
        2 * self.correspondences.len()
    }

    fn residuals(&self, parameters: &DVector<f64>, residuals: &mut DVector<f64>) {
        let h = self.homography(parameters);
        for (i, c) in self.correspondences.iter().enumerate() {
            let [x, y] = c.a;
            let w = h[(2, 0)] * x + h[(2, 1)] * y + h[(2, 2)];
            residuals[2 * i] = (h[(0, 0)] * x + h[(0, 1)] * y + h[(0, 2)]) / w - c.b[0];
            residuals[2 * i + 1] = (h[(1, 0)] * x + h[(1, 1)] * y + h[(1, 2)]) / w - c.b[1];
        }
    }

    fn jacobian(&self, parameters: &DVector<f64>, jacobian: &mut DMatrix<f64>) {
        let h = self.homography(parameters);
        for (i, c) in self.correspondences.iter().enumerate() {
            let [x, y] = c.a;
            let w = h[(2, 0)] * x + h[(2, 1)] * y + h[(2, 2)];
            let u = (h[(0, 0)] * x + h[(0, 1)] * y + h[(0, 2)]) / w;
            let v = (h[(1, 0)] * x + h[(1, 1)] * y + h[(1, 2)]) / w;
            // ∂(row-major entries) of u and v.
            let du = [
                x / w,
                y / w,
                1.0 / w,
                0.0,
                0.0,
                0.0,
                -u * x / w,
                -u * y / w,
                -u / w,
            ];
            let dv = [
                0.0,
                0.0,
                0.0,
                x / w,
                y / w,
                1.0 / w,
                -v * x / w,
                -v * y / w,
                -v / w,
            ];
            let mut column = 0;
            for entry in 0..MATRIX3_ENTRIES {
                if entry == self.fixed_entry {
                    continue;
                }
                jacobian[(2 * i, column)] = du[entry];
                jacobian[(2 * i + 1, column)] = dv[entry];
                column += 1;
            }
        }
    }
}

/// Refines `h` by Levenberg–Marquardt on the transfer error in image B (one-sided: the points in
/// image A are taken as exact). Returns the refined homography (normalised as
/// [`homography_dlt`]'s) and the root-mean-square transfer error `√(Σ‖π(H·a) − b‖² / n)` in
/// pixels.
///
/// The solve runs in Hartley-normalised coordinates of both images, over the eight entries of the
/// normalised homography other than its largest one, which is held fixed: the residuals are the
/// pixel transfer errors times the constant scale of image B's normalisation, so the minimiser is
/// the same, while parameters and Jacobian are of order one (pixel-scaled entries span ten orders
/// of magnitude and stall the damping).
///
/// # Errors
///
/// [`GeometryError::TooFewCorrespondences`] below four, [`GeometryError::NonFiniteCorrespondence`],
/// [`GeometryError::CoincidentPoints`] or [`GeometryError::CollinearPoints`] for a degenerate
/// point set, [`GeometryError::NonFiniteMatrix`] for a non-finite `h`,
/// [`GeometryError::SingularHomography`] for a zero `h`, [`GeometryError::Refinement`] when a
/// correspondence maps to infinity under `h`.
pub fn refine_homography(
    h: &Matrix3<f64>,
    correspondences: &[Correspondence],
) -> Result<(Matrix3<f64>, f64), GeometryError> {
    validate(correspondences, HOMOGRAPHY_SAMPLE_SIZE)?;
    if !is_finite3(h) {
        return Err(GeometryError::NonFiniteMatrix);
    }
    let refs: Vec<&Correspondence> = correspondences.iter().collect();
    let from_a = Normalisation::of(&refs, |c| c.a, View::A)?;
    let from_b = Normalisation::of(&refs, |c| c.b, View::B)?;
    let normalised_set: Vec<Correspondence> = correspondences
        .iter()
        .map(|c| Correspondence {
            a: from_a.apply(c.a),
            b: from_b.apply(c.b),
        })
        .collect();
    let h_normalised = from_b.matrix() * h * from_a.inverse_matrix();
    let fixed_entry = (0..MATRIX3_ENTRIES)
        .max_by(|&i, &j| {
            row_major(&h_normalised, i)
                .abs()
                .total_cmp(&row_major(&h_normalised, j).abs())
        })
        .unwrap_or(MATRIX3_ENTRIES - 1);
    let pivot = row_major(&h_normalised, fixed_entry);
    if pivot == 0.0 || !pivot.is_finite() {
        return Err(GeometryError::SingularHomography {
            condition_ratio: 0.0,
        });
    }
    let initial = DVector::from_iterator(
        MATRIX3_ENTRIES - 1,
        (0..MATRIX3_ENTRIES)
            .filter(|&i| i != fixed_entry)
            .map(|i| row_major(&h_normalised, i) / pivot),
    );
    let problem = TransferErrorProblem {
        correspondences: &normalised_set,
        fixed_entry,
    };
    let solution = lm::minimise(&problem, initial, &LmOptions::default())?;
    let refined =
        from_b.inverse_matrix() * problem.homography(&solution.parameters) * from_a.matrix();
    if !is_finite3(&refined) {
        return Err(GeometryError::NonFiniteMatrix);
    }
    let rms_px = (2.0 * solution.cost / correspondences.len() as f64).sqrt() / from_b.scale;
    Ok((normalise_homography(&refined), rms_px))
}

/// RANSAC candidate of [`estimate_homography`].
struct HomographyCandidate {
    b_from_a: Matrix3<f64>,
}

/// Whether three points are (nearly) collinear: twice the triangle's area over its longest side
/// squared is below [`SAMPLE_COLLINEAR_RATIO_MIN`]. Coincident points count as collinear.
fn nearly_collinear(p: [f64; 2], q: [f64; 2], r: [f64; 2]) -> bool {
    let d1 = [q[0] - p[0], q[1] - p[1]];
    let d2 = [r[0] - p[0], r[1] - p[1]];
    let d3 = [r[0] - q[0], r[1] - q[1]];
    let cross = d1[0] * d2[1] - d1[1] * d2[0];
    let longest_squared = [d1, d2, d3]
        .iter()
        .map(|d| d[0] * d[0] + d[1] * d[1])
        .fold(0.0, f64::max);
    cross.is_nan() || cross.abs() <= SAMPLE_COLLINEAR_RATIO_MIN * longest_squared
}

impl RansacModel for HomographyCandidate {
    type Datum = Correspondence;
    const SAMPLE_SIZE: usize = HOMOGRAPHY_SAMPLE_SIZE;

    fn fit(sample: &[&Correspondence]) -> Vec<Self> {
        dlt(sample)
            .map(|b_from_a| Self { b_from_a })
            .into_iter()
            .collect()
    }

    fn residual(&self, datum: &Correspondence) -> f64 {
        transfer_error_px(&self.b_from_a, datum)
    }

    fn is_degenerate(sample: &[&Correspondence]) -> bool {
        let n = sample.len();
        for i in 0..n {
            for j in (i + 1)..n {
                for k in (j + 1)..n {
                    let (p, q, r) = (sample[i], sample[j], sample[k]);
                    if nearly_collinear(p.a, q.a, r.a) || nearly_collinear(p.b, q.b, r.b) {
                        return true;
                    }
                }
            }
        }
        false
    }
}

/// Robust homography `b_from_a` (pixels): RANSAC/MSAC over four-point DLT samples (samples with
/// three collinear points in either image are skipped) with the transfer error in image B as
/// residual, then, up to three rounds while the inlier set changes: DLT on all inliers,
/// [`refine_homography`] on them, inliers recomputed. The result holds the refined homography,
/// its inliers and their transfer errors in pixels.
///
/// # Errors
///
/// [`GeometryError::TooFewCorrespondences`] below four, [`GeometryError::NonFiniteCorrespondence`],
/// [`GeometryError::Ransac`] when no model is found (for instance all points collinear), the
/// options are invalid, or the inliers are fewer than required.
pub fn estimate_homography(
    correspondences: &[Correspondence],
    options: &RansacOptions,
) -> Result<RansacResult<Matrix3<f64>>, GeometryError> {
    validate(correspondences, HOMOGRAPHY_SAMPLE_SIZE)?;
    let found = ransac::ransac::<HomographyCandidate>(correspondences, options)?;
    let needed = HOMOGRAPHY_SAMPLE_SIZE.max(options.min_inliers);
    let found = found.map(|candidate| candidate.b_from_a);
    Ok(refine_on_inliers(
        correspondences,
        options.threshold,
        needed,
        found,
        |h, fit_set| {
            let initial = homography_dlt(fit_set).unwrap_or(*h);
            refine_homography(&initial, fit_set)
                .or_else(|_| refine_homography(h, fit_set))
                .ok()
                .map(|(refined, _)| refined)
        },
        transfer_error_px,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::noise::standard_normal;
    use crate::vision::geometry::two_view::subset;
    use proptest::prelude::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Ground truth of the Oxford "graf" pair 1 → 3 (800×640 images).
    fn graf() -> Matrix3<f64> {
        Matrix3::new(
            7.6285898e-01,
            -2.9922929e-01,
            2.2567123e+02,
            3.3443473e-01,
            1.0143901e+00,
            -7.6999973e+01,
            3.4663091e-04,
            -1.4364524e-05,
            1.0,
        )
    }

    const GRAF_WIDTH_PX: f64 = 800.0;
    const GRAF_HEIGHT_PX: f64 = 640.0;

    fn corners() -> [[f64; 2]; 4] {
        [
            [0.0, 0.0],
            [GRAF_WIDTH_PX - 1.0, 0.0],
            [GRAF_WIDTH_PX - 1.0, GRAF_HEIGHT_PX - 1.0],
            [0.0, GRAF_HEIGHT_PX - 1.0],
        ]
    }

    fn max_corner_error_px(estimate: &Matrix3<f64>, truth: &Matrix3<f64>) -> f64 {
        corners()
            .iter()
            .map(|&p| {
                let e = apply_homography(estimate, p).unwrap();
                let t = apply_homography(truth, p).unwrap();
                (e[0] - t[0]).hypot(e[1] - t[1])
            })
            .fold(0.0, f64::max)
    }

    fn random_pixel(rng: &mut ChaCha8Rng) -> [f64; 2] {
        [
            rng.random::<f64>() * GRAF_WIDTH_PX,
            rng.random::<f64>() * GRAF_HEIGHT_PX,
        ]
    }

    fn exact_graf_correspondences(count: usize, seed: u64) -> Vec<Correspondence> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..count)
            .map(|_| {
                let a = random_pixel(&mut rng);
                Correspondence {
                    a,
                    b: apply_homography(&graf(), a).unwrap(),
                }
            })
            .collect()
    }

    #[test]
    fn exact_correspondences_give_the_exact_homography() {
        for count in [4, 5, 20, 200] {
            let correspondences = exact_graf_correspondences(count, count as u64);
            let h = homography_dlt(&correspondences).unwrap();
            assert!(max_corner_error_px(&h, &graf()) < 1e-9, "{count}: {h}");
            assert!((h - graf()).norm() / graf().norm() < 1e-12, "{count}: {h}");
            assert_eq!(h[(2, 2)], 1.0);
        }
        let correspondences = exact_graf_correspondences(50, 9);
        let result = estimate_homography(&correspondences, &RansacOptions::new(1.0)).unwrap();
        assert_eq!(result.inliers, (0..50).collect::<Vec<_>>());
        assert!(max_corner_error_px(&result.model, &graf()) < 1e-9);
        assert!(result.residuals.iter().all(|&r| r < 1e-9));
    }

    #[test]
    fn robust_homography_under_noise_and_forty_percent_outliers() {
        const NOISE_PX: f64 = 0.5;
        const THRESHOLD_PX: f64 = 3.0;
        let mut rng = ChaCha8Rng::seed_from_u64(2024);
        let mut correspondences = Vec::new();
        let mut truth = Vec::new();
        for i in 0..300 {
            let a = random_pixel(&mut rng);
            let b = apply_homography(&graf(), a).unwrap();
            if i % 5 < 2 {
                // A gross outlier: anywhere in image B at least 10 px from the true match.
                let mut wrong = random_pixel(&mut rng);
                while (wrong[0] - b[0]).hypot(wrong[1] - b[1]) < 10.0 {
                    wrong = random_pixel(&mut rng);
                }
                correspondences.push(Correspondence { a, b: wrong });
            } else {
                truth.push(i);
                let noisy = |p: [f64; 2], rng: &mut ChaCha8Rng| {
                    [
                        p[0] + NOISE_PX * standard_normal(rng),
                        p[1] + NOISE_PX * standard_normal(rng),
                    ]
                };
                let a_noisy = noisy(a, &mut rng);
                let b_noisy = noisy(b, &mut rng);
                correspondences.push(Correspondence {
                    a: a_noisy,
                    b: b_noisy,
                });
            }
        }
        let result =
            estimate_homography(&correspondences, &RansacOptions::new(THRESHOLD_PX)).unwrap();
        let corner_error = max_corner_error_px(&result.model, &graf());
        assert!(corner_error < 1.0, "corner error {corner_error} px");
        let true_positives = result
            .inliers
            .iter()
            .filter(|i| truth.binary_search(i).is_ok())
            .count();
        let recall = true_positives as f64 / truth.len() as f64;
        let precision = true_positives as f64 / result.inliers.len() as f64;
        assert!(recall >= 0.98, "recall {recall}");
        assert!(precision >= 0.99, "precision {precision}");
        assert!(result.inliers.windows(2).all(|w| w[0] < w[1]));
        assert_eq!(result.residuals.len(), result.inliers.len());
        for (&i, &r) in result.inliers.iter().zip(&result.residuals) {
            assert!(r < THRESHOLD_PX);
            assert_eq!(r, transfer_error_px(&result.model, &correspondences[i]));
        }

        // LM on the transfer error beats the algebraic DLT on the same inliers.
        let inliers = subset(&correspondences, &result.inliers);
        let dlt_only = homography_dlt(&inliers).unwrap();
        let rms = |h: &Matrix3<f64>| {
            (inliers
                .iter()
                .map(|c| transfer_error_px(h, c).powi(2))
                .sum::<f64>()
                / inliers.len() as f64)
                .sqrt()
        };
        let (refined, refined_rms) = refine_homography(&dlt_only, &inliers).unwrap();
        assert!((refined_rms - rms(&refined)).abs() < 1e-9);
        assert!(
            refined_rms < rms(&dlt_only),
            "{refined_rms} vs {}",
            rms(&dlt_only)
        );
        assert!(
            rms(&dlt_only) - refined_rms > 1e-4,
            "{refined_rms} vs {}",
            rms(&dlt_only)
        );
        // The noise is √(0.5² + (0.5·scale)²) ≈ 0.7 px per coordinate, about 1 px per point.
        assert!(refined_rms < 1.2, "{refined_rms}");
    }

    #[test]
    fn refinement_converges_from_a_perturbed_start_to_the_exact_homography() {
        let correspondences = exact_graf_correspondences(40, 17);
        let mut start = graf();
        start[(0, 2)] += 6.0;
        start[(1, 1)] *= 1.03;
        start[(2, 0)] *= 1.2;
        assert!(max_corner_error_px(&start, &graf()) > 10.0);
        let (refined, rms_px) = refine_homography(&start, &correspondences).unwrap();
        assert!(rms_px < 1e-9, "{rms_px}");
        assert!(max_corner_error_px(&refined, &graf()) < 1e-7, "{refined}");
        assert_eq!(refined[(2, 2)], 1.0);
    }

    #[test]
    fn degenerate_homography_input_is_an_error_not_a_model() {
        let exact = exact_graf_correspondences(10, 3);
        assert_eq!(
            homography_dlt(&exact[..3]).unwrap_err(),
            GeometryError::TooFewCorrespondences {
                given: 3,
                needed: 4
            }
        );
        assert!(matches!(
            estimate_homography(&exact[..3], &RansacOptions::new(1.0)),
            Err(GeometryError::TooFewCorrespondences {
                given: 3,
                needed: 4
            })
        ));

        // All points of image A on one line.
        let collinear: Vec<Correspondence> = (0..10)
            .map(|i| {
                let t = f64::from(i);
                Correspondence {
                    a: [10.0 + 7.0 * t, 20.0 + 3.0 * t],
                    b: [5.0 * t, t * t],
                }
            })
            .collect();
        assert!(matches!(
            homography_dlt(&collinear),
            Err(GeometryError::CollinearPoints { view: View::A, .. })
        ));
        assert!(estimate_homography(&collinear, &RansacOptions::new(1.0)).is_err());

        // Three of four collinear: no unique homography.
        let mut three_collinear = exact[..4].to_vec();
        three_collinear[2].a = [
            0.5 * (three_collinear[0].a[0] + three_collinear[1].a[0]),
            0.5 * (three_collinear[0].a[1] + three_collinear[1].a[1]),
        ];
        assert!(homography_dlt(&three_collinear).is_err());

        // All identical; duplicates; NaN and infinity.
        let identical = vec![exact[0]; 6];
        assert!(matches!(
            homography_dlt(&identical),
            Err(GeometryError::CoincidentPoints { view: View::A, .. })
        ));
        assert!(estimate_homography(&identical, &RansacOptions::new(1.0)).is_err());
        let duplicated = vec![exact[0], exact[0], exact[1], exact[2]];
        assert!(homography_dlt(&duplicated).is_err());
        let mut with_nan = exact.clone();
        with_nan[4].b[1] = f64::NAN;
        assert!(matches!(
            homography_dlt(&with_nan),
            Err(GeometryError::NonFiniteCorrespondence { index: 4, .. })
        ));
        assert!(matches!(
            estimate_homography(&with_nan, &RansacOptions::new(1.0)),
            Err(GeometryError::NonFiniteCorrespondence { index: 4, .. })
        ));
        with_nan[4].b[1] = f64::INFINITY;
        assert!(refine_homography(&graf(), &with_nan).is_err());
        assert_eq!(
            refine_homography(&Matrix3::from_element(f64::NAN), &exact).unwrap_err(),
            GeometryError::NonFiniteMatrix
        );
        assert!(refine_homography(&Matrix3::zeros(), &exact).is_err());
        // Huge but finite coordinates do not panic.
        let huge: Vec<Correspondence> = exact
            .iter()
            .map(|c| Correspondence {
                a: [c.a[0] * 1e300, c.a[1]],
                b: c.b,
            })
            .collect();
        let _ = homography_dlt(&huge);
        let _ = estimate_homography(&huge, &RansacOptions::new(1.0));
    }

    #[test]
    fn apply_homography_is_none_on_the_line_at_infinity() {
        // w = x − 100 vanishes on x = 100.
        let h = Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, -100.0);
        assert_eq!(apply_homography(&h, [100.0, 5.0]), None);
        assert_eq!(apply_homography(&h, [f64::NAN, 5.0]), None);
        assert_eq!(apply_homography(&h, [200.0, 50.0]), Some([2.0, 0.5]));
        assert_eq!(
            transfer_error_px(
                &h,
                &Correspondence {
                    a: [100.0, 0.0],
                    b: [0.0, 0.0]
                }
            ),
            f64::INFINITY
        );
        // h33 = 0: normalised to unit Frobenius norm instead.
        let h = Matrix3::new(2.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0);
        let n = normalise_homography(&h);
        assert!((n.norm() - 1.0).abs() < 1e-15);
    }

    fn sine_of_triangle(p: [f64; 2], q: [f64; 2], r: [f64; 2]) -> f64 {
        let d1 = [q[0] - p[0], q[1] - p[1]];
        let d2 = [r[0] - p[0], r[1] - p[1]];
        let cross = d1[0] * d2[1] - d1[1] * d2[0];
        cross.abs() / (d1[0].hypot(d1[1]) * d2[0].hypot(d2[1]))
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn dlt_reproduces_a_random_homography_from_exact_points(
            entries in proptest::array::uniform8(-0.3_f64..0.3),
            perspective in proptest::array::uniform2(-5e-4_f64..5e-4),
            points in proptest::collection::vec(
                (0.0_f64..GRAF_WIDTH_PX, 0.0_f64..GRAF_HEIGHT_PX), 4..12),
        ) {
            let truth = Matrix3::new(
                1.0 + entries[0], entries[1], 300.0 * entries[2],
                entries[3], 1.0 + entries[4], 300.0 * entries[5],
                perspective[0], perspective[1], 1.0,
            );
            let s = svd3(&truth).unwrap().singular_values;
            prop_assume!(s[2] / s[0] > 1e-4);
            let a: Vec<[f64; 2]> = points.iter().map(|&(x, y)| [x, y]).collect();
            for i in 0..4 {
                for j in (i + 1)..4 {
                    for k in (j + 1)..4 {
                        prop_assume!(sine_of_triangle(a[i], a[j], a[k]) > 0.05);
                    }
                }
            }
            let mut correspondences = Vec::new();
            for &p in &a {
                let w = truth[(2, 0)] * p[0] + truth[(2, 1)] * p[1] + truth[(2, 2)];
                prop_assume!(w > 0.1);
                correspondences.push(Correspondence { a: p, b: apply_homography(&truth, p).unwrap() });
            }
            let b: Vec<[f64; 2]> = correspondences.iter().map(|c| c.b).collect();
            for i in 0..4 {
                for j in (i + 1)..4 {
                    for k in (j + 1)..4 {
                        prop_assume!(sine_of_triangle(b[i], b[j], b[k]) > 0.05);
                    }
                }
            }
            let h = homography_dlt(&correspondences).unwrap();
            for c in &correspondences {
                let p = apply_homography(&h, c.a).unwrap();
                prop_assert!((p[0] - c.b[0]).hypot(p[1] - c.b[1]) < 1e-7, "{h} vs {truth}");
            }
            prop_assert!((h - truth).norm() / truth.norm() < 1e-9, "{h} vs {truth}");
        }
    }
}
