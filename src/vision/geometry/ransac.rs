//! Random sample consensus: a generic robust estimator with MSAC or plain RANSAC scoring and the
//! adaptive stopping rule.
//!
//! # Algorithm
//!
//! Each trial draws [`RansacModel::SAMPLE_SIZE`] distinct data (sampling without replacement, from a
//! [`ChaCha8Rng`] seeded with [`RansacOptions::seed`], so a run is a pure function of its inputs),
//! skips the sample when [`RansacModel::is_degenerate`] says so, fits the candidate models (a minimal
//! solver may return several, Nistér's five-point solver up to ten) and scores each on all data
//! with the residuals `r` of [`RansacModel::residual`] and the threshold `t`:
//!
//! - [`Scoring::Msac`] (the default, as MATLAB's `estimateGeometricTransform2D` and
//!   `estimateEssentialMatrix`): cost `Σ min(r², t²)`, lower is better.
//! - [`Scoring::Ransac`]: the number of inliers `r < t`, more is better; ties go to the lower
//!   `Σ r²` over the inliers.
//!
//! A datum is an inlier when `r < t`; a NaN residual makes an outlier. After each improvement the
//! number of trials needed is recomputed from the best model's inlier ratio `w` as
//! `N = ⌈log(1 − p) / log(1 − wˢ)⌉` ([`required_iterations`]), bounded by
//! [`RansacOptions::max_iterations`]; the search stops when that many trials have run.
//!
//! The result is the best model as the solver returned it, with its inliers and their residuals;
//! a final fit on all inliers is the caller's business (see `geometry2view`).
//!
//! Pure: no IO, no clock, no threads; every loop is bounded; nothing panics on any input.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Default [`RansacOptions::confidence`]: the probability that at least one all-inlier sample is
/// drawn. MATLAB's default `Confidence` is 99 (%); 0.999 (OpenCV's default) costs 1.5× the trials
/// for a tenfold lower failure rate.
pub const DEFAULT_CONFIDENCE: f64 = 0.999;

/// Default [`RansacOptions::max_iterations`]: MATLAB's `MaxNumTrials` of
/// `estimateGeometricTransform2D`. With
/// [`DEFAULT_CONFIDENCE`] the stopping rule, not this cap, ends the search down to inlier ratios of
/// 0.29 for four-point samples and 0.37 for five-point samples; typical runs stop after tens of
/// trials.
pub const DEFAULT_MAX_ITERATIONS: u32 = 1000;

/// Default [`RansacOptions::seed`].
pub const DEFAULT_SEED: u64 = 0;

/// Degenerate samples skipped per allowed trial before the search gives up: bounds the loop when
/// (nearly) every sample is degenerate, such as all points on one line.
const SKIPPED_SAMPLES_PER_ITERATION: u32 = 10;

/// Errors of [`ransac`].
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum RansacError {
    /// Fewer data than one sample needs: no model can be fitted, so none is returned.
    #[error("RANSAC needs at least {needed} data for one sample, {given} given")]
    TooFewData { given: usize, needed: usize },
    /// The threshold is not a positive finite number.
    #[error("RANSAC threshold {threshold} is not a positive finite number")]
    InvalidThreshold { threshold: f64 },
    /// The confidence is not strictly between 0 and 1.
    #[error("RANSAC confidence {confidence} is not strictly between 0 and 1")]
    InvalidConfidence { confidence: f64 },
    /// `max_iterations` is zero.
    #[error("RANSAC needs at least one iteration, max_iterations is 0")]
    ZeroIterations,
    /// No trial produced a model: every sample was degenerate or the solver found no solution.
    #[error(
        "RANSAC found no model in {iterations} trials ({skipped_samples} degenerate samples skipped)"
    )]
    NoModel {
        iterations: u32,
        skipped_samples: u32,
    },
    /// The best model has fewer inliers than required (the larger of the sample size and
    /// [`RansacOptions::min_inliers`]).
    #[error("the best model has {found} inliers, at least {needed} are required")]
    TooFewInliers { found: usize, needed: usize },
}

/// How candidate models are ranked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Scoring {
    /// Inlier count (ties broken by the inliers' sum of squared residuals).
    Ransac,
    /// M-estimator sample consensus: `Σ min(r², t²)`, as MATLAB.
    #[default]
    Msac,
}

/// Options of [`ransac`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RansacOptions {
    /// Inlier threshold on [`RansacModel::residual`], in the residual's unit (pixels for the
    /// homography, normalised image units for the essential matrix).
    pub threshold: f64,
    /// Probability, in (0, 1), that the search draws at least one all-inlier sample.
    pub confidence: f64,
    /// Upper bound on the trials (non-degenerate samples).
    pub max_iterations: u32,
    /// Seed of the sampling [`ChaCha8Rng`].
    pub seed: u64,
    /// How candidates are ranked.
    pub scoring: Scoring,
    /// Inliers the result must have; the sample size is required in any case.
    pub min_inliers: usize,
}

impl RansacOptions {
    /// Options with the given threshold and the defaults: [`DEFAULT_CONFIDENCE`],
    /// [`DEFAULT_MAX_ITERATIONS`], [`DEFAULT_SEED`], [`Scoring::Msac`], no extra inlier minimum.
    #[must_use]
    pub fn new(threshold: f64) -> Self {
        Self {
            threshold,
            confidence: DEFAULT_CONFIDENCE,
            max_iterations: DEFAULT_MAX_ITERATIONS,
            seed: DEFAULT_SEED,
            scoring: Scoring::Msac,
            min_inliers: 0,
        }
    }

    fn validate(&self) -> Result<(), RansacError> {
        if !(self.threshold.is_finite() && self.threshold > 0.0) {
            return Err(RansacError::InvalidThreshold {
                threshold: self.threshold,
            });
        }
        if !is_open_probability(self.confidence) {
            return Err(RansacError::InvalidConfidence {
                confidence: self.confidence,
            });
        }
        if self.max_iterations == 0 {
            return Err(RansacError::ZeroIterations);
        }
        Ok(())
    }
}

/// A model that RANSAC can estimate from minimal samples.
pub trait RansacModel: Sized {
    /// One datum, such as a point correspondence.
    type Datum;

    /// Data in one minimal sample.
    const SAMPLE_SIZE: usize;

    /// The candidate models through `sample` (exactly [`Self::SAMPLE_SIZE`] data): none when the
    /// solver finds no solution, several when the minimal problem has several.
    fn fit(sample: &[&Self::Datum]) -> Vec<Self>;

    /// The residual of `datum` under this model, non-negative; NaN counts as an outlier.
    fn residual(&self, datum: &Self::Datum) -> f64;

    /// Whether `sample` is degenerate and should be skipped without fitting.
    fn is_degenerate(_sample: &[&Self::Datum]) -> bool {
        false
    }
}

/// The outcome of [`ransac`].
#[derive(Debug, Clone, PartialEq)]
pub struct RansacResult<M> {
    /// The best model.
    pub model: M,
    /// Indices of the inliers (`residual < threshold`), sorted ascending.
    pub inliers: Vec<usize>,
    /// Residuals of the inliers, in the order of [`RansacResult::inliers`].
    pub residuals: Vec<f64>,
    /// Trials run (degenerate samples not counted).
    pub iterations: u32,
}

impl<M> RansacResult<M> {
    /// The same result with the model converted by `convert`.
    #[must_use]
    pub fn map<N>(self, convert: impl FnOnce(M) -> N) -> RansacResult<N> {
        RansacResult {
            model: convert(self.model),
            inliers: self.inliers,
            residuals: self.residuals,
            iterations: self.iterations,
        }
    }
}

/// Whether `p` lies strictly between 0 and 1 (false for NaN).
fn is_open_probability(p: f64) -> bool {
    p > 0.0 && p < 1.0
}

/// Trials needed to draw, with probability `confidence`, at least one sample of `sample_size`
/// inliers when a fraction `inlier_ratio` of the data are inliers:
/// `⌈log(1 − p) / log(1 − wˢ)⌉`, saturated at `u32::MAX`. Zero when every datum is an inlier;
/// `u32::MAX` when none is or the arguments are out of range.
#[must_use]
pub fn required_iterations(inlier_ratio: f64, sample_size: usize, confidence: f64) -> u32 {
    if !is_open_probability(confidence) || inlier_ratio.is_nan() || inlier_ratio <= 0.0 {
        return u32::MAX;
    }
    if inlier_ratio >= 1.0 {
        return 0;
    }
    let exponent = i32::try_from(sample_size).unwrap_or(i32::MAX);
    let all_inlier_probability = inlier_ratio.powi(exponent);
    // ln_1p keeps log(1 − wˢ) accurate when wˢ is tiny.
    let per_trial = (-all_inlier_probability).ln_1p();
    if per_trial >= 0.0 {
        return u32::MAX;
    }
    let trials = ((-confidence).ln_1p() / per_trial).ceil();
    if trials.is_finite() && trials < f64::from(u32::MAX) {
        // In range and non-negative: the cast is exact.
        trials as u32
    } else {
        u32::MAX
    }
}

/// Score of one candidate on all data.
#[derive(Debug, Clone, Copy)]
struct Score {
    inlier_count: usize,
    cost: f64,
}

impl Score {
    fn is_better_than(&self, other: &Self, scoring: Scoring) -> bool {
        match scoring {
            Scoring::Msac => self.cost < other.cost,
            Scoring::Ransac => {
                self.inlier_count > other.inlier_count
                    || (self.inlier_count == other.inlier_count && self.cost < other.cost)
            }
        }
    }
}

fn score<M: RansacModel>(model: &M, data: &[M::Datum], options: &RansacOptions) -> Score {
    let threshold = options.threshold;
    let threshold_squared = threshold * threshold;
    let mut inlier_count = 0;
    let mut cost = 0.0;
    for datum in data {
        let residual = model.residual(datum);
        let is_inlier = residual < threshold;
        if is_inlier {
            inlier_count += 1;
        }
        cost += match (options.scoring, is_inlier) {
            (_, true) => residual * residual,
            (Scoring::Msac, false) => threshold_squared,
            (Scoring::Ransac, false) => 0.0,
        };
    }
    Score { inlier_count, cost }
}

/// Draws `count` distinct indices below `n` into `out` (Floyd's algorithm: `count` draws, no
/// rejection). Requires `count <= n`.
fn sample_distinct(rng: &mut ChaCha8Rng, n: usize, count: usize, out: &mut Vec<usize>) {
    out.clear();
    for upper in (n - count)..n {
        let candidate = rng.random_range(0..=upper);
        if out.contains(&candidate) {
            out.push(upper);
        } else {
            out.push(candidate);
        }
    }
}

/// Runs RANSAC (see the module documentation) over `data`.
///
/// # Errors
///
/// [`RansacError::TooFewData`] when `data` holds fewer than one sample;
/// [`RansacError::InvalidThreshold`], [`RansacError::InvalidConfidence`] or
/// [`RansacError::ZeroIterations`] for bad options; [`RansacError::NoModel`] when no trial gave a
/// model; [`RansacError::TooFewInliers`] when the best model has fewer inliers than required.
pub fn ransac<M: RansacModel>(
    data: &[M::Datum],
    options: &RansacOptions,
) -> Result<RansacResult<M>, RansacError> {
    options.validate()?;
    let sample_size = M::SAMPLE_SIZE.max(1);
    let n = data.len();
    if n < sample_size {
        return Err(RansacError::TooFewData {
            given: n,
            needed: sample_size,
        });
    }

    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let skip_limit = options
        .max_iterations
        .saturating_mul(SKIPPED_SAMPLES_PER_ITERATION);
    let mut required = options.max_iterations;
    let mut iterations = 0_u32;
    let mut skipped_samples = 0_u32;
    let mut best: Option<(M, Score)> = None;
    let mut indices = Vec::with_capacity(sample_size);
    let mut sample: Vec<&M::Datum> = Vec::with_capacity(sample_size);

    while iterations < required {
        sample_distinct(&mut rng, n, sample_size, &mut indices);
        sample.clear();
        sample.extend(indices.iter().filter_map(|&i| data.get(i)));
        if M::is_degenerate(&sample) {
            skipped_samples += 1;
            if skipped_samples >= skip_limit {
                break;
            }
            continue;
        }
        iterations += 1;
        for model in M::fit(&sample) {
            let candidate = score(&model, data, options);
            let improves = best
                .as_ref()
                .is_none_or(|(_, incumbent)| candidate.is_better_than(incumbent, options.scoring));
            if improves {
                let inlier_ratio = candidate.inlier_count as f64 / n as f64;
                required = required_iterations(inlier_ratio, sample_size, options.confidence)
                    .min(options.max_iterations);
                best = Some((model, candidate));
            }
        }
    }

    let Some((model, _)) = best else {
        return Err(RansacError::NoModel {
            iterations,
            skipped_samples,
        });
    };
    let (inliers, residuals): (Vec<usize>, Vec<f64>) = data
        .iter()
        .enumerate()
        .map(|(i, datum)| (i, model.residual(datum)))
        .filter(|&(_, residual)| residual < options.threshold)
        .unzip();
    let needed = sample_size.max(options.min_inliers);
    if inliers.len() < needed {
        return Err(RansacError::TooFewInliers {
            found: inliers.len(),
            needed,
        });
    }
    Ok(RansacResult {
        model,
        inliers,
        residuals,
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The line `n·p = d` with unit normal `n`.
    #[derive(Debug, Clone, Copy, PartialEq)]
    struct Line {
        normal: [f64; 2],
        offset: f64,
    }

    impl RansacModel for Line {
        type Datum = [f64; 2];
        const SAMPLE_SIZE: usize = 2;

        fn fit(sample: &[&[f64; 2]]) -> Vec<Self> {
            let (p, q) = (sample[0], sample[1]);
            let direction = [q[0] - p[0], q[1] - p[1]];
            let length = direction[0].hypot(direction[1]);
            if length == 0.0 {
                return Vec::new();
            }
            let normal = [-direction[1] / length, direction[0] / length];
            vec![Line {
                normal,
                offset: normal[0] * p[0] + normal[1] * p[1],
            }]
        }

        fn residual(&self, p: &[f64; 2]) -> f64 {
            (self.normal[0] * p[0] + self.normal[1] * p[1] - self.offset).abs()
        }

        fn is_degenerate(sample: &[&[f64; 2]]) -> bool {
            sample[0] == sample[1]
        }
    }

    /// Points on `y = 0.5·x + 2` with uniform noise of ±`noise`, every `outlier_every`-th one (if
    /// any) replaced by a point far off the line.
    fn line_data(
        count: usize,
        noise: f64,
        outlier_every: Option<usize>,
    ) -> (Vec<[f64; 2]>, Vec<bool>) {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut points = Vec::new();
        let mut is_inlier = Vec::new();
        for i in 0..count {
            let x = rng.random::<f64>() * 100.0;
            if outlier_every.is_some_and(|k| i % k == 0) {
                // At least 5 off the line.
                let off = 5.0 + rng.random::<f64>() * 50.0;
                let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
                points.push([x, 0.5 * x + 2.0 + sign * off]);
                is_inlier.push(false);
            } else {
                let e = (rng.random::<f64>() * 2.0 - 1.0) * noise;
                points.push([x, 0.5 * x + 2.0 + e]);
                is_inlier.push(true);
            }
        }
        (points, is_inlier)
    }

    #[test]
    fn finds_a_line_among_half_outliers() {
        let (points, is_inlier) = line_data(200, 0.2, Some(2));
        for scoring in [Scoring::Msac, Scoring::Ransac] {
            let options = RansacOptions {
                scoring,
                ..RansacOptions::new(1.0)
            };
            let result = ransac::<Line>(&points, &options).unwrap();
            let truth: Vec<usize> = (0..points.len()).filter(|&i| is_inlier[i]).collect();
            assert_eq!(result.inliers, truth, "{scoring:?}");
            assert_eq!(result.residuals.len(), result.inliers.len());
            for (&i, &r) in result.inliers.iter().zip(&result.residuals) {
                assert_eq!(r, result.model.residual(&points[i]));
                assert!(r < 1.0);
            }
            // Slope 0.5: the normal is ±[−0.5, 1]/‖·‖.
            let slope = -result.model.normal[0] / result.model.normal[1];
            assert!((slope - 0.5).abs() < 0.01, "{slope}");
            // w = 0.5, s = 2, p = 0.999 needs 25 trials; the stopping rule ends well before 1000.
            assert!(result.iterations <= 40, "{}", result.iterations);
        }
    }

    #[test]
    fn stops_after_a_handful_of_iterations_without_outliers() {
        let (points, _) = line_data(100, 0.01, None);
        let result = ransac::<Line>(&points, &RansacOptions::new(0.5)).unwrap();
        assert_eq!(result.inliers.len(), 100);
        assert!(result.iterations <= 3, "{}", result.iterations);
    }

    #[test]
    fn too_few_data_says_how_many() {
        let points = [[1.0, 2.0]];
        let err = ransac::<Line>(&points, &RansacOptions::new(1.0)).unwrap_err();
        assert_eq!(
            err,
            RansacError::TooFewData {
                given: 1,
                needed: 2
            }
        );
        assert_eq!(
            err.to_string(),
            "RANSAC needs at least 2 data for one sample, 1 given"
        );
        let err = ransac::<Line>(&[], &RansacOptions::new(1.0)).unwrap_err();
        assert_eq!(
            err,
            RansacError::TooFewData {
                given: 0,
                needed: 2
            }
        );
    }

    #[test]
    fn the_same_seed_gives_the_same_result_and_another_seed_may_differ() {
        let (points, _) = line_data(150, 0.3, Some(3));
        let options = RansacOptions {
            seed: 42,
            ..RansacOptions::new(1.0)
        };
        let first = ransac::<Line>(&points, &options).unwrap();
        let second = ransac::<Line>(&points, &options).unwrap();
        assert_eq!(first, second);
        let other = ransac::<Line>(
            &points,
            &RansacOptions {
                seed: 43,
                ..options
            },
        )
        .unwrap();
        // Both find the line; the minimal sample that won almost surely differs.
        assert_eq!(first.inliers.len(), other.inliers.len());
        assert_ne!(first.model, other.model);
    }

    #[test]
    fn bad_options_and_hopeless_data_are_errors() {
        let (points, _) = line_data(20, 0.0, None);
        for threshold in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let err = ransac::<Line>(&points, &RansacOptions::new(threshold)).unwrap_err();
            assert!(matches!(err, RansacError::InvalidThreshold { .. }), "{err}");
        }
        for confidence in [0.0, 1.0, f64::NAN] {
            let options = RansacOptions {
                confidence,
                ..RansacOptions::new(1.0)
            };
            let err = ransac::<Line>(&points, &options).unwrap_err();
            assert!(
                matches!(err, RansacError::InvalidConfidence { .. }),
                "{err}"
            );
        }
        let options = RansacOptions {
            max_iterations: 0,
            ..RansacOptions::new(1.0)
        };
        assert_eq!(
            ransac::<Line>(&points, &options).unwrap_err(),
            RansacError::ZeroIterations
        );

        // All points identical: every sample is degenerate.
        let same = vec![[3.0, 4.0]; 10];
        let options = RansacOptions {
            max_iterations: 5,
            ..RansacOptions::new(1.0)
        };
        assert_eq!(
            ransac::<Line>(&same, &options).unwrap_err(),
            RansacError::NoModel {
                iterations: 0,
                skipped_samples: 50
            }
        );

        // NaN data are outliers, never inliers, and do not panic.
        let mut with_nan = points.clone();
        with_nan.push([f64::NAN, 1.0]);
        with_nan.push([f64::INFINITY, f64::NEG_INFINITY]);
        let result = ransac::<Line>(&with_nan, &RansacOptions::new(0.1)).unwrap();
        assert_eq!(result.inliers, (0..20).collect::<Vec<_>>());

        let options = RansacOptions {
            min_inliers: 21,
            ..RansacOptions::new(0.1)
        };
        assert_eq!(
            ransac::<Line>(&points, &options).unwrap_err(),
            RansacError::TooFewInliers {
                found: 20,
                needed: 21
            }
        );
    }

    #[test]
    fn required_iterations_follows_the_formula() {
        // log(0.001) / log(1 − 0.5²) = 24.01…
        assert_eq!(required_iterations(0.5, 2, 0.999), 25);
        // log(0.01) / log(1 − 0.6⁴) = 33.0…
        assert_eq!(required_iterations(0.6, 4, 0.99), 34);
        assert_eq!(required_iterations(1.0, 4, 0.99), 0);
        assert_eq!(required_iterations(0.0, 4, 0.99), u32::MAX);
        assert_eq!(required_iterations(f64::NAN, 4, 0.99), u32::MAX);
        assert_eq!(required_iterations(1e-30, 8, 0.99), u32::MAX);
        assert_eq!(required_iterations(0.5, 2, 1.0), u32::MAX);
    }

    #[test]
    fn samples_are_distinct_and_cover_the_range() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut seen = [0_u32; 6];
        let mut out = Vec::new();
        for _ in 0..600 {
            sample_distinct(&mut rng, 6, 3, &mut out);
            let mut sorted = out.clone();
            sorted.sort_unstable();
            sorted.dedup();
            assert_eq!(sorted.len(), 3);
            for &i in &out {
                seen[i] += 1;
            }
        }
        // Each index is in half the samples: 300 expected.
        assert!(seen.iter().all(|&c| (240..360).contains(&c)), "{seen:?}");
        sample_distinct(&mut rng, 4, 4, &mut out);
        out.sort_unstable();
        assert_eq!(out, vec![0, 1, 2, 3]);
    }
}
