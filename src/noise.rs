//! Gaussian noise for the simulation and the synthetic test data, from the caller's seeded
//! `ChaCha8Rng`: Box–Muller's transform of two uniform draws (Box & Muller 1958).
//!
//! The draws are part of the determinism contract (a seed gives the same run, the same golden
//! figures, the same shipped synthetic scan), so each helper draws exactly two uniforms per call, in
//! the order written here. The two helpers keep `u1` away from 0 differently (`1 − U`, or `U`
//! clamped to the smallest positive number), which gives different samples from the same stream:
//! a caller keeps the one its recorded figures were made with.

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

/// A standard normal sample: `u1 = 1 − U` in (0, 1], `u2 = U`, the cosine branch.
pub fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Two independent normal samples of standard deviation `sigma`, the cosine branch first:
/// `u1 = U` clamped to `f64::MIN_POSITIVE`, `u2 = U`.
pub fn normal_pair(rng: &mut ChaCha8Rng, sigma: f64) -> [f64; 2] {
    let u1 = rng.random::<f64>().max(f64::MIN_POSITIVE);
    let u2 = rng.random::<f64>();
    let r = (-2.0 * u1.ln()).sqrt() * sigma;
    let (sin, cos) = (std::f64::consts::TAU * u2).sin_cos();
    [r * cos, r * sin]
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::*;

    fn moments(samples: &[f64]) -> (f64, f64) {
        let n = samples.len() as f64;
        let mean = samples.iter().sum::<f64>() / n;
        let variance = samples.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        (mean, variance)
    }

    #[test]
    fn standard_normal_has_unit_variance() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let n = 20_000;
        let samples: Vec<f64> = (0..n).map(|_| standard_normal(&mut rng)).collect();
        let mean = samples.iter().sum::<f64>() / n as f64;
        let var = samples.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.05,
            "{mean} {var}"
        );
    }

    #[test]
    fn both_helpers_give_unit_normals() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let singles: Vec<f64> = (0..40_000).map(|_| standard_normal(&mut rng)).collect();
        let pairs: Vec<f64> = (0..20_000)
            .flat_map(|_| normal_pair(&mut rng, 1.0))
            .collect();
        for samples in [singles, pairs] {
            let (mean, variance) = moments(&samples);
            assert!(mean.abs() < 0.02, "{mean}");
            assert!((variance - 1.0).abs() < 0.03, "{variance}");
        }
    }

    #[test]
    fn each_sample_draws_two_uniforms() {
        let mut a = ChaCha8Rng::seed_from_u64(3);
        let mut b = ChaCha8Rng::seed_from_u64(3);
        standard_normal(&mut a);
        normal_pair(&mut a, 2.0);
        for _ in 0..4 {
            b.random::<f64>();
        }
        assert_eq!(a.random::<u64>(), b.random::<u64>());
    }

    #[test]
    fn the_pair_scales_by_sigma_and_its_cosine_branch_is_the_standard_sample_of_its_draws() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let u1 = rng.random::<f64>().max(f64::MIN_POSITIVE);
        let u2 = rng.random::<f64>();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let [cos_branch, _] = normal_pair(&mut rng, 1.0);
        assert_eq!(
            cos_branch,
            (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
        );
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let [scaled, _] = normal_pair(&mut rng, 3.0);
        assert!((scaled - 3.0 * cos_branch).abs() < 1e-12);
    }
}
