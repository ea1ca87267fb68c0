//! The reference foreground detector: a per-pixel Gaussian-mixture background model with the
//! semantics of MATLAB's `vision.ForegroundDetector` (Computer Vision Toolbox), on greyscale frames.
//!
//! # Method
//!
//! MATLAB's detector follows KaewTraKulPong & Bowden (2001), *An improved adaptive background
//! mixture model for real-time tracking with shadow detection* (AVBS 2001), as does OpenCV's
//! `bgsegm::BackgroundSubtractorMOG`. Every pixel keeps up to `K` Gaussians `(w, μ, σ²)` sorted by
//! `w/σ` (most probable and tightest first). For each frame, with learning rate `a`:
//!
//! 1. **Match**: the first component (in `w/σ` order) with `|x − μ| < 2.5σ` is the match.
//! 2. **Update**: every component decays, `w ← (1 − a)·w`; the matched one then gains
//!    `w ← w + a` (together `w ← w + a(1 − w)`), and with `ρ = a / w` (the *updated* weight)
//!    `μ ← μ + ρ(x − μ)` and `σ² ← σ² + ρ((x − μ_old)² − σ²)`, floored at
//!    [`ForegroundDetectorOptions::minimum_variance_gray2`].
//! 3. **No match**: after the decay the weakest component (the last in `w/σ` order, an empty slot
//!    while one is left) is replaced by `(`[`INITIAL_WEIGHT`]`, x, InitialVariance)`.
//! 4. The weights are renormalised to sum to 1 and the components re-sorted by `w/σ`.
//! 5. **Background**: the first `B` components, `B` the smallest count whose cumulative weight
//!    exceeds `MinimumBackgroundRatio`. The pixel is foreground if it matched none of them (so
//!    always when it matched nothing).
//!
//! `ρ = a / w` is KaewTraKulPong's form, not OpenCV's (`ρ = a`). It is what makes the training
//! phase exact: during the first `NumTrainingFrames` frames `a = 1/N` (`N` the frame number from
//! 1; MATLAB's `AdaptLearningRate`), the paper's *expected sufficient statistics* update. The
//! weight is then the fraction of frames the component matched, and `ρ = 1/(its match count)`, so
//! its mean is exactly the sample mean of the values it matched. After training `a` is the fixed
//! `LearningRate` (the paper's *L-recent window*), and `ρ = a/w` lets a young, light component
//! converge quickly while a heavy one moves slowly. Since the updated `w ≥ a`, `ρ ≤ 1`.
//!
//! # Choices MATLAB does not document
//!
//! - The replacement weight, [`INITIAL_WEIGHT`] = 0.05, is OpenCV's (`defaultInitialWeight`).
//! - MATLAB's `InitialVariance` default is `(30/255)²` on images scaled to `[0, 1]`; grey levels
//!   here are `0..=255`, so the default is `30² = 900` grey². (OpenCV's MOG uses the same value:
//!   `(2·noiseSigma)²` with its default `noiseSigma` of 15.)
//! - A variance floor is needed: on a noiseless (rendered) pixel `σ²` would shrink to 0 and one
//!   grey level of change would be foreground. OpenCV floors at `noiseSigma² = 225`; the default
//!   here, [`DEFAULT_MINIMUM_VARIANCE_GRAY2`] = 8² grey², makes the match band `2.5σ ≥ 20` grey
//!   levels, the fast model's minimum contrast (`vision::detect::background`), so the two agree.
//! - A component whose weight decays below [`EMPTY_WEIGHT`] is emptied (weight 0), as OpenCV skips
//!   them; this also keeps denormal floats out of the loop.
//! - During training the mask is computed by the same rule and returned, as MATLAB does. The first
//!   frame is therefore all foreground: nothing can match an empty model.
//!
//! # Layout
//!
//! Struct of arrays in `f32`: `weight`, `mean_gray`, `variance_gray2`, each `K` entries per pixel,
//! pixel-major (`pixel·K + k`), every pixel's components kept sorted. This is the correctness
//! oracle for the fast model, meant for small frames; it costs a few ten nanoseconds per pixel.

use super::blobs::Mask;
use image::GrayImage;

/// MATLAB's default `NumGaussians`.
pub const DEFAULT_NUM_GAUSSIANS: usize = 5;
/// MATLAB's default `NumTrainingFrames`.
pub const DEFAULT_NUM_TRAINING_FRAMES: u32 = 150;
/// MATLAB's default `LearningRate` (after training).
pub const DEFAULT_LEARNING_RATE: f32 = 0.005;
/// MATLAB's default `MinimumBackgroundRatio`.
pub const DEFAULT_MINIMUM_BACKGROUND_RATIO: f32 = 0.7;
/// MATLAB's default `InitialVariance`, `(30/255)²` on `[0, 1]`, in grey² on `0..=255`.
pub const DEFAULT_INITIAL_VARIANCE_GRAY2: f32 = 30.0 * 30.0;
/// Default variance floor, grey²: `2.5σ` = 20 grey levels (see the module doc).
pub const DEFAULT_MINIMUM_VARIANCE_GRAY2: f32 = 8.0 * 8.0;
/// A value matches a component within this many standard deviations (KaewTraKulPong & Bowden).
pub const MATCH_THRESHOLD_SIGMA: f32 = 2.5;
/// Weight of a component created for an unmatched value, before renormalisation (OpenCV's).
pub const INITIAL_WEIGHT: f32 = 0.05;
/// Components lighter than this are empty (OpenCV skips weights below `FLT_EPSILON`).
pub const EMPTY_WEIGHT: f32 = f32::EPSILON;

/// The detector's parameters, named as MATLAB's properties; grey levels on `0..=255`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForegroundDetectorOptions {
    /// `NumGaussians`: components per pixel, at least 1.
    pub num_gaussians: usize,
    /// `NumTrainingFrames`: frames updated with the rate `1/N`.
    pub num_training_frames: u32,
    /// `LearningRate` after training, in `(0, 1]`.
    pub learning_rate: f32,
    /// `MinimumBackgroundRatio`, in `(0, 1)`.
    pub minimum_background_ratio: f32,
    /// `InitialVariance` of a new component, grey².
    pub initial_variance_gray2: f32,
    /// Floor of every component's variance, grey², positive and at most the initial variance.
    pub minimum_variance_gray2: f32,
}

impl Default for ForegroundDetectorOptions {
    fn default() -> Self {
        Self {
            num_gaussians: DEFAULT_NUM_GAUSSIANS,
            num_training_frames: DEFAULT_NUM_TRAINING_FRAMES,
            learning_rate: DEFAULT_LEARNING_RATE,
            minimum_background_ratio: DEFAULT_MINIMUM_BACKGROUND_RATIO,
            initial_variance_gray2: DEFAULT_INITIAL_VARIANCE_GRAY2,
            minimum_variance_gray2: DEFAULT_MINIMUM_VARIANCE_GRAY2,
        }
    }
}

/// Errors of building the detector and of feeding it frames.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ForegroundError {
    /// The image size has a zero side, or the model would not fit in memory's address space.
    #[error(
        "a {width_px}×{height_px} image with {num_gaussians} Gaussians per pixel cannot be modelled (each side at least 1 px, the model addressable)"
    )]
    BadSize {
        width_px: u32,
        height_px: u32,
        num_gaussians: usize,
    },
    /// An option is outside its range.
    #[error("option {name} = {value} is outside its range {range}")]
    BadOption {
        name: &'static str,
        value: f64,
        range: &'static str,
    },
    /// A frame's size differs from the model's.
    #[error(
        "frame is {actual_width_px}×{actual_height_px} px, the model was built for {width_px}×{height_px} px"
    )]
    FrameSize {
        width_px: u32,
        height_px: u32,
        actual_width_px: u32,
        actual_height_px: u32,
    },
}

/// One Gaussian of a pixel's mixture.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GaussianComponent {
    /// Prior weight; a pixel's weights sum to 1.
    pub weight: f32,
    /// Mean, grey level.
    pub mean_gray: f32,
    /// Variance, grey².
    pub variance_gray2: f32,
}

/// The per-frame constants of the pixel update.
#[derive(Debug, Clone, Copy)]
struct UpdateParams {
    learning_rate: f32,
    match_threshold2: f32,
    initial_variance_gray2: f32,
    minimum_variance_gray2: f32,
    minimum_background_ratio: f32,
}

/// A pixel's components: `K`-long slices of the model's arrays.
struct PixelMixture<'a> {
    weight: &'a mut [f32],
    mean_gray: &'a mut [f32],
    variance_gray2: &'a mut [f32],
}

impl PixelMixture<'_> {
    /// Feeds one value; returns whether it is foreground.
    fn update(&mut self, x_gray: f32, params: &UpdateParams) -> bool {
        let a = params.learning_rate;
        let matched = self.first_match(x_gray, params.match_threshold2);
        for w in self.weight.iter_mut() {
            *w *= 1.0 - a;
            if *w < EMPTY_WEIGHT {
                *w = 0.0;
            }
        }
        let hit = match matched {
            Some(k) => {
                self.learn(k, x_gray, params);
                k
            }
            None => self.replace_weakest(x_gray, params),
        };
        self.renormalise();
        let hit_rank = self.sort_tracking(hit);
        let background_count = self.background_count(params.minimum_background_ratio);
        matched.is_none() || hit_rank >= background_count
    }

    /// The first non-empty component within the match band.
    fn first_match(&self, x_gray: f32, match_threshold2: f32) -> Option<usize> {
        (0..self.weight.len()).find(|&k| {
            let d = x_gray - self.mean_gray[k];
            self.weight[k] > 0.0 && d * d < match_threshold2 * self.variance_gray2[k]
        })
    }

    /// The matched component's update, after the decay of all weights.
    fn learn(&mut self, k: usize, x_gray: f32, params: &UpdateParams) {
        let a = params.learning_rate;
        self.weight[k] += a;
        // The updated weight is at least `a`, so `rho <= 1`; `min` guards rounding.
        let rho = (a / self.weight[k]).min(1.0);
        let d = x_gray - self.mean_gray[k];
        self.mean_gray[k] += rho * d;
        let variance = self.variance_gray2[k] + rho * (d * d - self.variance_gray2[k]);
        self.variance_gray2[k] = variance.max(params.minimum_variance_gray2);
    }

    /// Replaces the last (weakest, or an empty) component by one centred on `x_gray`.
    fn replace_weakest(&mut self, x_gray: f32, params: &UpdateParams) -> usize {
        let k = self.weight.len() - 1;
        self.weight[k] = INITIAL_WEIGHT;
        self.mean_gray[k] = x_gray;
        self.variance_gray2[k] = params.initial_variance_gray2;
        k
    }

    fn renormalise(&mut self) {
        let sum: f32 = self.weight.iter().sum();
        if sum > 0.0 {
            let scale = 1.0 / sum;
            self.weight.iter_mut().for_each(|w| *w *= scale);
        }
    }

    /// Insertion sort by `w/σ`, descending (compared as `w²/σ²`); returns where `tracked` went.
    fn sort_tracking(&mut self, mut tracked: usize) -> usize {
        let key = |w: f32, v: f32| w * w / v;
        for i in 1..self.weight.len() {
            let mut j = i;
            while j > 0
                && key(self.weight[j], self.variance_gray2[j])
                    > key(self.weight[j - 1], self.variance_gray2[j - 1])
            {
                self.weight.swap(j, j - 1);
                self.mean_gray.swap(j, j - 1);
                self.variance_gray2.swap(j, j - 1);
                if tracked == j {
                    tracked = j - 1;
                } else if tracked == j - 1 {
                    tracked = j;
                }
                j -= 1;
            }
        }
        tracked
    }

    /// `B`: the smallest count of leading components whose weights sum to more than the ratio.
    fn background_count(&self, minimum_background_ratio: f32) -> usize {
        let mut cumulative = 0.0;
        for (k, w) in self.weight.iter().enumerate() {
            cumulative += w;
            if cumulative > minimum_background_ratio {
                return k + 1;
            }
        }
        self.weight.len()
    }
}

/// The Gaussian-mixture background model of a fixed-size greyscale video.
#[derive(Debug, Clone)]
pub struct ForegroundDetector {
    options: ForegroundDetectorOptions,
    width_px: u32,
    height_px: u32,
    frames_seen: u64,
    weight: Vec<f32>,
    mean_gray: Vec<f32>,
    variance_gray2: Vec<f32>,
    /// The last frame's foreground, per pixel.
    mask: Mask,
}

impl ForegroundDetector {
    /// An empty model for `width_px × height_px` frames.
    pub fn new(
        width_px: u32,
        height_px: u32,
        options: ForegroundDetectorOptions,
    ) -> Result<Self, ForegroundError> {
        check_options(&options)?;
        let bad_size = ForegroundError::BadSize {
            width_px,
            height_px,
            num_gaussians: options.num_gaussians,
        };
        if width_px == 0 || height_px == 0 {
            return Err(bad_size);
        }
        let mask =
            Mask::new(width_px as usize, height_px as usize).map_err(|_| bad_size.clone())?;
        let len = usize::try_from(width_px)
            .ok()
            .zip(usize::try_from(height_px).ok())
            .and_then(|(w, h)| w.checked_mul(h))
            .and_then(|n| n.checked_mul(options.num_gaussians))
            .ok_or(bad_size)?;
        Ok(Self {
            options,
            width_px,
            height_px,
            frames_seen: 0,
            weight: vec![0.0; len],
            mean_gray: vec![0.0; len],
            variance_gray2: vec![options.initial_variance_gray2; len],
            mask,
        })
    }

    /// The options the model was built with.
    pub fn options(&self) -> &ForegroundDetectorOptions {
        &self.options
    }

    /// Frames fed so far.
    pub fn frames_seen(&self) -> u64 {
        self.frames_seen
    }

    /// Whether the next frame is still a training frame (learning rate `1/N`).
    pub fn is_training(&self) -> bool {
        self.frames_seen < u64::from(self.options.num_training_frames)
    }

    /// The learning rate of frame number `n` (from 1): `1/n` during training, then the option's.
    pub fn learning_rate_of_frame(&self, n: u64) -> f32 {
        if n <= u64::from(self.options.num_training_frames) {
            // Frame numbers beyond f32's exact integers only occur after training.
            1.0 / n.max(1) as f32
        } else {
            self.options.learning_rate
        }
    }

    /// Updates the model with `frame` and returns its foreground mask: one cell per pixel,
    /// row-major, set for foreground.
    pub fn apply(&mut self, frame: &GrayImage) -> Result<&Mask, ForegroundError> {
        if frame.width() != self.width_px || frame.height() != self.height_px {
            return Err(ForegroundError::FrameSize {
                width_px: self.width_px,
                height_px: self.height_px,
                actual_width_px: frame.width(),
                actual_height_px: frame.height(),
            });
        }
        self.frames_seen += 1;
        let params = UpdateParams {
            learning_rate: self.learning_rate_of_frame(self.frames_seen),
            match_threshold2: MATCH_THRESHOLD_SIGMA * MATCH_THRESHOLD_SIGMA,
            initial_variance_gray2: self.options.initial_variance_gray2,
            minimum_variance_gray2: self.options.minimum_variance_gray2,
            minimum_background_ratio: self.options.minimum_background_ratio,
        };
        let k = self.options.num_gaussians;
        let pixels = frame
            .as_raw()
            .iter()
            .zip(self.weight.chunks_exact_mut(k))
            .zip(self.mean_gray.chunks_exact_mut(k))
            .zip(self.variance_gray2.chunks_exact_mut(k));
        for (foreground, (((&x, weight), mean_gray), variance_gray2)) in
            self.mask.as_mut_slice().iter_mut().zip(pixels)
        {
            *foreground = PixelMixture {
                weight,
                mean_gray,
                variance_gray2,
            }
            .update(f32::from(x), &params);
        }
        Ok(&self.mask)
    }

    /// Pixel `(x, y)`'s non-empty components in `w/σ` order; `None` outside the image.
    pub fn pixel_model(&self, x_px: u32, y_px: u32) -> Option<Vec<GaussianComponent>> {
        if x_px >= self.width_px || y_px >= self.height_px {
            return None;
        }
        let k = self.options.num_gaussians;
        let start = (y_px as usize * self.width_px as usize + x_px as usize) * k;
        let range = start..start + k;
        let components = self
            .weight
            .get(range.clone())?
            .iter()
            .zip(self.mean_gray.get(range.clone())?)
            .zip(self.variance_gray2.get(range)?)
            .filter(|((w, _), _)| **w > 0.0)
            .map(
                |((&weight, &mean_gray), &variance_gray2)| GaussianComponent {
                    weight,
                    mean_gray,
                    variance_gray2,
                },
            )
            .collect();
        Some(components)
    }
}

fn check_options(options: &ForegroundDetectorOptions) -> Result<(), ForegroundError> {
    let bad = |name, value: f64, range| Err(ForegroundError::BadOption { name, value, range });
    let ForegroundDetectorOptions {
        num_gaussians,
        learning_rate,
        minimum_background_ratio,
        initial_variance_gray2,
        minimum_variance_gray2,
        num_training_frames: _,
    } = *options;
    if num_gaussians == 0 {
        return bad("num_gaussians", 0.0, "1 or more");
    }
    if !(learning_rate > 0.0 && learning_rate <= 1.0) {
        return bad("learning_rate", f64::from(learning_rate), "(0, 1]");
    }
    if !(minimum_background_ratio > 0.0 && minimum_background_ratio < 1.0) {
        return bad(
            "minimum_background_ratio",
            f64::from(minimum_background_ratio),
            "(0, 1)",
        );
    }
    if !(initial_variance_gray2.is_finite() && initial_variance_gray2 > 0.0) {
        return bad(
            "initial_variance_gray2",
            f64::from(initial_variance_gray2),
            "positive and finite",
        );
    }
    if !(minimum_variance_gray2 > 0.0 && minimum_variance_gray2 <= initial_variance_gray2) {
        return bad(
            "minimum_variance_gray2",
            f64::from(minimum_variance_gray2),
            "(0, initial_variance_gray2]",
        );
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests")]
mod tests {
    use super::*;
    use image::Luma;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn one_pixel_detector() -> ForegroundDetector {
        ForegroundDetector::new(1, 1, ForegroundDetectorOptions::default()).unwrap()
    }

    /// Feeds a one-pixel series; returns the mask value of each frame.
    fn run_series(detector: &mut ForegroundDetector, values: &[u8]) -> Vec<bool> {
        values
            .iter()
            .map(|&v| {
                let frame = GrayImage::from_pixel(1, 1, Luma([v]));
                detector.apply(&frame).unwrap().get(0, 0)
            })
            .collect()
    }

    #[test]
    fn constant_pixel_is_background_after_its_first_frame() {
        let mut detector = one_pixel_detector();
        let mask = run_series(&mut detector, &[120; 400]);
        assert!(mask[0], "the first frame matches nothing");
        assert!(mask[1..].iter().all(|&f| !f));
        let model = detector.pixel_model(0, 0).unwrap();
        assert_eq!(model.len(), 1);
        assert_eq!(model[0].weight, 1.0);
        assert_eq!(model[0].mean_gray, 120.0);
        assert_eq!(model[0].variance_gray2, DEFAULT_MINIMUM_VARIANCE_GRAY2);
    }

    #[test]
    fn training_rate_makes_the_mean_the_sample_mean() {
        let values = [100u8, 104, 97, 110, 95, 101, 99, 108, 103, 96];
        let mut detector = one_pixel_detector();
        let mask = run_series(&mut detector, &values);
        assert!(
            mask[1..].iter().all(|&f| !f),
            "all values match one component"
        );
        let model = detector.pixel_model(0, 0).unwrap();
        assert_eq!(model.len(), 1);
        let sample_mean = values.iter().map(|&v| f32::from(v)).sum::<f32>() / values.len() as f32;
        assert!((model[0].mean_gray - sample_mean).abs() < 1e-4);
        assert!((model[0].weight - 1.0).abs() < 1e-6);
    }

    #[test]
    fn learning_rate_is_one_over_n_during_training_then_the_option() {
        let detector = one_pixel_detector();
        assert_eq!(detector.learning_rate_of_frame(1), 1.0);
        assert_eq!(detector.learning_rate_of_frame(4), 0.25);
        assert_eq!(detector.learning_rate_of_frame(150), 1.0 / 150.0);
        assert_eq!(detector.learning_rate_of_frame(151), DEFAULT_LEARNING_RATE);
    }

    /// After training on `before`, a step to `after`: the new component becomes background once
    /// the old one's weight `w₀(1 − a)ʲ` no longer exceeds the ratio on its own.
    #[test]
    fn step_change_is_absorbed_after_the_computed_number_of_frames() {
        let (before, after) = (60u8, 200u8);
        let options = ForegroundDetectorOptions::default();
        let mut detector = one_pixel_detector();
        run_series(
            &mut detector,
            &vec![before; options.num_training_frames as usize],
        );
        let mask = run_series(&mut detector, &[after; 300]);

        let a = f64::from(options.learning_rate);
        let ratio = f64::from(options.minimum_background_ratio);
        // The step frame: the old weight decays, the new component enters at INITIAL_WEIGHT.
        let old_weight = (1.0 - a) / ((1.0 - a) + f64::from(INITIAL_WEIGHT));
        let expected = ((ratio / old_weight).ln() / (1.0 - a).ln()).ceil() as usize;
        assert_eq!(expected, 62, "the analytic count for the defaults");

        let first_background = mask.iter().position(|&f| !f).unwrap();
        assert_eq!(
            first_background, expected,
            "frames until the step is background"
        );
        assert!(mask[first_background..].iter().all(|&f| !f));
    }

    #[test]
    fn bimodal_flicker_becomes_two_background_components() {
        let values: Vec<u8> = (0..600)
            .map(|i| if i % 2 == 0 { 50 } else { 150 })
            .collect();
        let mut detector = one_pixel_detector();
        let mask = run_series(&mut detector, &values);
        let trained = DEFAULT_NUM_TRAINING_FRAMES as usize;
        assert!(mask[trained..].iter().all(|&f| !f));
        let model = detector.pixel_model(0, 0).unwrap();
        assert_eq!(model.len(), 2);
        let mut means: Vec<f32> = model.iter().map(|c| c.mean_gray).collect();
        means.sort_by(f32::total_cmp);
        assert!((means[0] - 50.0).abs() < 0.5 && (means[1] - 150.0).abs() < 0.5);
        for component in &model {
            assert!((component.weight - 0.5).abs() < 0.05, "{component:?}");
        }
    }

    #[test]
    fn noise_within_the_match_band_stays_background() {
        // Uniform noise of half-width 15 has σ = 15/√3 ≈ 8.7 grey, so 2.5σ ≈ 21.7 > 15.
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let values: Vec<u8> = (0..3000)
            .map(|_| (100.0 + 30.0 * (rng.random::<f64>() - 0.5)).round() as u8)
            .collect();
        let mut detector = one_pixel_detector();
        let mask = run_series(&mut detector, &values);
        let trained = DEFAULT_NUM_TRAINING_FRAMES as usize;
        assert!(mask[trained..].iter().all(|&f| !f));
        let model = detector.pixel_model(0, 0).unwrap();
        assert!((model[0].variance_gray2 - 75.0).abs() < 15.0, "{model:?}");
    }

    #[test]
    fn weights_sum_to_one_and_components_stay_sorted() {
        let (width, height) = (4, 3);
        let mut detector =
            ForegroundDetector::new(width, height, ForegroundDetectorOptions::default()).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..400 {
            let frame = GrayImage::from_fn(width, height, |_, _| Luma([rng.random::<u8>()]));
            detector.apply(&frame).unwrap();
            for (x, y) in (0..width).flat_map(|x| (0..height).map(move |y| (x, y))) {
                let model = detector.pixel_model(x, y).unwrap();
                let sum: f32 = model.iter().map(|c| c.weight).sum();
                assert!((sum - 1.0).abs() < 1e-5, "weights sum to {sum}");
                assert!(model.len() <= DEFAULT_NUM_GAUSSIANS);
                for pair in model.windows(2) {
                    let key = |c: &GaussianComponent| c.weight / c.variance_gray2.sqrt();
                    assert!(key(&pair[0]) >= key(&pair[1]));
                }
                for c in &model {
                    assert!((0.0..=255.0).contains(&c.mean_gray));
                    assert!(c.variance_gray2 >= DEFAULT_MINIMUM_VARIANCE_GRAY2);
                }
            }
        }
    }

    #[test]
    fn moving_square_is_exactly_the_mask() {
        let (width, height) = (40, 24);
        let texture = |x: u32, y: u32| Luma([(40 + (x * 7 + y * 13) % 50) as u8]);
        let mut detector =
            ForegroundDetector::new(width, height, ForegroundDetectorOptions::default()).unwrap();
        let background = GrayImage::from_fn(width, height, texture);
        for _ in 0..DEFAULT_NUM_TRAINING_FRAMES {
            detector.apply(&background).unwrap();
        }
        let side = 6;
        for step in 0..30 {
            let (x0, y0) = (2 + step, 9);
            let inside =
                |x: u32, y: u32| (x0..x0 + side).contains(&x) && (y0..y0 + side).contains(&y);
            let frame = GrayImage::from_fn(width, height, |x, y| {
                if inside(x, y) {
                    Luma([230])
                } else {
                    texture(x, y)
                }
            });
            let mask = detector.apply(&frame).unwrap();
            for (x, y, _) in frame.enumerate_pixels() {
                assert_eq!(
                    mask.get(x as usize, y as usize),
                    inside(x, y),
                    "({x}, {y}) at step {step}"
                );
            }
        }
    }

    #[test]
    fn bad_sizes_and_options_are_refused() {
        let defaults = ForegroundDetectorOptions::default();
        assert!(matches!(
            ForegroundDetector::new(0, 5, defaults),
            Err(ForegroundError::BadSize { .. })
        ));
        let bad_options = [
            ForegroundDetectorOptions {
                num_gaussians: 0,
                ..defaults
            },
            ForegroundDetectorOptions {
                learning_rate: 0.0,
                ..defaults
            },
            ForegroundDetectorOptions {
                learning_rate: 1.5,
                ..defaults
            },
            ForegroundDetectorOptions {
                minimum_background_ratio: 1.0,
                ..defaults
            },
            ForegroundDetectorOptions {
                initial_variance_gray2: f32::NAN,
                ..defaults
            },
            ForegroundDetectorOptions {
                minimum_variance_gray2: 1000.0,
                ..defaults
            },
        ];
        for options in bad_options {
            assert!(
                matches!(
                    ForegroundDetector::new(4, 4, options),
                    Err(ForegroundError::BadOption { .. })
                ),
                "{options:?}"
            );
        }
        let mut detector = ForegroundDetector::new(4, 4, defaults).unwrap();
        assert_eq!(
            detector.apply(&GrayImage::new(4, 5)),
            Err(ForegroundError::FrameSize {
                width_px: 4,
                height_px: 4,
                actual_width_px: 4,
                actual_height_px: 5
            })
        );
    }

    #[test]
    fn mask_image_is_0_or_255() {
        let mut detector =
            ForegroundDetector::new(2, 1, ForegroundDetectorOptions::default()).unwrap();
        let mask = detector.apply(&GrayImage::new(2, 1)).unwrap();
        assert_eq!(mask.count_set(), 2);
        assert_eq!(mask.to_gray_image().as_raw(), &vec![255, 255]);
    }
}
