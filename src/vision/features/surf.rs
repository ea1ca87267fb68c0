//! SURF, "Speeded-Up Robust Features" (Bay, Tuytelaars, Van Gool, ECCV 2006 and CVIU 2008):
//! a fast-Hessian blob detector on box filters over an integral image, Haar-wavelet orientation,
//! and the 64-value descriptor. It stands in for MATLAB's `detectSURFFeatures` and
//! `extractFeatures` of the seed system.
//!
//! # Frames and conventions
//!
//! - **Pixels** (OpenCV's): `(0, 0)` is the centre of the top-left pixel, `x` right, `y` down. The
//!   integral image is indexed by pixel *corners*: entry `(x, y)` holds the sum of the pixels in
//!   columns `0..x` and rows `0..y`.
//! - **Grey levels** are the 8-bit values `0..=255` of the input image, unscaled.
//! - **Scale** `s = 1.2 · filter_size / 9` px, the σ of the Gaussian that a filter approximates,
//!   as MATLAB's `SURFPoints.Scale`; [`Keypoint::scale_px`](super::Keypoint::scale_px)
//!   holds it. On a Gaussian blob of σ_b it reads about 0.7·σ_b: the per-box normalisation below
//!   favours small filters.
//! - **Orientation** from image `+x` towards `+y` (clockwise as shown), in `(−π, π]`.
//!
//! # Detector
//!
//! Filter sizes are the paper's: octave `o` (from 0), level `l` has lobe `L = 2^(o+1)·(l+1) + 1` and
//! size `3L` (9, 15, 21, 27; 15, 27, 39, 51; 27, 51, 75, 99; …), evaluated every `2^o` pixels.
//! Each box sum is divided by its own area (OpenCV's normalisation, which MATLAB inherits), so
//! `Dxx`, `Dyy` and `Dxy` are differences of mean grey levels, and the response is
//! `det = Dxx·Dyy − 0.81·Dxy²`. [`SurfOptions::hessian_threshold`] is therefore on the scale of
//! OpenCV's `hessianThreshold` and of MATLAB's `MetricThreshold` (MATLAB converts images to
//! `uint8` first). Maxima above their 26 neighbours in position and scale (of equal neighbours the
//! first in scan order) are refined by one Newton step on a 3D quadratic (Brown and Lowe 2002) and
//! dropped when the fit is singular or an offset exceeds one sample (OpenCV's bound: Brown and
//! Lowe's half a sample drops every maximum midway between two equal samples, and on graf1 →
//! graf3 a fifth of the correct matches). The sign of the Laplacian `Dxx + Dyy` is kept for
//! matching.
//!
//! # Orientation and descriptor
//!
//! Haar wavelets of size `4s` at the 113 points of the integer grid (step `s`) within radius `6s`,
//! weighted by a Gaussian of σ = `2s`; the orientation is that of the largest sum of responses in
//! any window of π/3 (an exact sliding window, not 5° steps). The descriptor samples a `20s` square
//! window turned to the orientation at 20 × 20 points (step `s`, symmetric about the keypoint),
//! takes axis-aligned Haar wavelets of size `2s` there and turns the responses into the keypoint's
//! frame, weights them by a Gaussian of σ = `3.3s`, and sums `(Σdx, Σdy, Σ|dx|, Σ|dy|)` over 4 × 4
//! subregions of 5 × 5 samples; the 64 values are scaled to unit length.
//!
//! **Image border:** a wavelet half that sticks out of the image is replaced by the mean of its
//! part inside times its full area (close to replicating the border, as OpenCV's resampling does),
//! and a half entirely outside makes that wavelet's response 0. Keypoints near the border are
//! therefore kept, with a descriptor computed from what the image holds.
//!
//! # Differences from OpenCV and MATLAB
//!
//! The paper divides each raw response by the filter's area and weights `Dxy` by 0.912; OpenCV's
//! per-box means, kept here for the threshold's sake, weigh `Dxy` relatively more. OpenCV sizes
//! octave `o` as `(9 + 6l)·2^o` (octave 2: 18, 30, 42, 54); the paper's sizes used here let the
//! octaves overlap (with four levels the detection sizes 15, 21 | 27, 39 | 51, 75 … do not
//! repeat; with more levels a blob may be found in two octaves). OpenCV weights orientation
//! samples with σ = 2.5s and searches in 5° steps, resamples the image for the descriptor rather
//! than turning axis-aligned wavelets, and keeps only strict maxima. Only the 64-value descriptor
//! is built (no `Extended` 128-value variant).
//!
//! # Implementation
//!
//! Determinant maps are `f32`, one octave's levels at a time; per sample row, three combinations
//! of integral-image rows reduce each response to a few look-ups. The hot loops index slices whose
//! lengths were checked just before, so the indexing cannot fail and the optimiser drops the
//! checks, and unoptimised test builds (which do not inline iterator adapters) stay quick.
//!
//! All code here is pure: no IO, no clock, no threads; nothing panics on any input, and the same
//! image gives the same output bit for bit.

use std::f64::consts::PI;

use image::GrayImage;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::vision::features::{FeatureExtractor, Features, Keypoint};

/// Values per SURF descriptor.
pub const DESCRIPTOR_DIMENSION: usize = 64;

/// Default of [`SurfOptions::hessian_threshold`]: MATLAB's `MetricThreshold`.
pub const DEFAULT_HESSIAN_THRESHOLD: f64 = 1000.0;

/// Default of [`SurfOptions::octaves`]: MATLAB's `NumOctaves`.
pub const DEFAULT_OCTAVES: u32 = 3;

/// Default of [`SurfOptions::scale_levels`]: MATLAB's `NumScaleLevels`, the paper's four filters
/// per octave.
pub const DEFAULT_SCALE_LEVELS: u32 = 4;

/// Largest accepted [`SurfOptions::octaves`]. With [`MAX_SCALE_LEVELS`] it bounds the largest
/// filter (size 1539 px), which keeps every box sum below 2³² (the integral image wraps).
pub const MAX_OCTAVES: u32 = 6;

/// Smallest accepted [`SurfOptions::scale_levels`]: a maximum needs a level above and below.
pub const MIN_SCALE_LEVELS: u32 = 3;

/// Largest accepted [`SurfOptions::scale_levels`].
pub const MAX_SCALE_LEVELS: u32 = 8;

/// Scale σ per pixel of filter size: the 9 × 9 filters approximate a Gaussian of σ = 1.2.
const SCALE_PER_FILTER_SIZE: f64 = 1.2 / 9.0;

/// Square of the relative weight 0.9 of `Dxy` in the determinant (the paper's 0.912, rounded as
/// OpenCV does).
const DXY_WEIGHT_SQUARED: f32 = 0.81;

/// Largest accepted interpolation offset, in samples, along position and scale: OpenCV's (and so
/// MATLAB's) bound. The stricter 0.5 of Brown and Lowe drops every maximum that lies midway
/// between two samples of equal response (a disc centred between pixels), and on graf1 → graf3
/// it lost a fifth of the correct matches at unchanged precision.
const MAX_INTERPOLATION_OFFSET: f64 = 1.0;

/// Radius, in units of `s`, of the disc of orientation samples.
const ORIENTATION_RADIUS_S: i32 = 6;

/// Orientation wavelet size in units of `s`.
const ORIENTATION_WAVELET_SIZE_S: f64 = 4.0;

/// σ, in units of `s`, of the Gaussian weighting the orientation samples.
const ORIENTATION_SIGMA_S: f64 = 2.0;

/// Width of the sliding orientation window.
const ORIENTATION_WINDOW_RAD: f64 = PI / 3.0;

/// Descriptor samples along one side of the window (step `s`, so the window is `20s` wide).
const DESCRIPTOR_SAMPLES_PER_SIDE: usize = 20;

/// Subregions along one side of the descriptor window.
const DESCRIPTOR_SUBREGIONS_PER_SIDE: usize = 4;

/// Samples along one side of a subregion.
const DESCRIPTOR_SAMPLES_PER_SUBREGION: usize =
    DESCRIPTOR_SAMPLES_PER_SIDE / DESCRIPTOR_SUBREGIONS_PER_SIDE;

/// Values per subregion: `Σdx, Σdy, Σ|dx|, Σ|dy|`.
const VALUES_PER_SUBREGION: usize = 4;

// The subregions tile the window, and their values fill the descriptor.
const _: () = assert!(
    DESCRIPTOR_SAMPLES_PER_SUBREGION * DESCRIPTOR_SUBREGIONS_PER_SIDE
        == DESCRIPTOR_SAMPLES_PER_SIDE
        && DESCRIPTOR_SUBREGIONS_PER_SIDE * DESCRIPTOR_SUBREGIONS_PER_SIDE * VALUES_PER_SUBREGION
            == DESCRIPTOR_DIMENSION
);

/// Descriptor wavelet size in units of `s`.
const DESCRIPTOR_WAVELET_SIZE_S: f64 = 2.0;

/// σ, in units of `s`, of the Gaussian weighting the descriptor samples.
const DESCRIPTOR_SIGMA_S: f64 = 3.3;

/// Pixel coordinates beyond this magnitude are treated as outside any image when rounded.
const COORDINATE_LIMIT_PX: f64 = 1e12;

/// Errors of [`Surf::new`].
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum SurfError {
    /// [`SurfOptions::octaves`] is 0 or above [`MAX_OCTAVES`].
    #[error("{octaves} octaves requested, 1 to {max} supported")]
    OctavesOutOfRange { octaves: u32, max: u32 },
    /// [`SurfOptions::scale_levels`] is outside [`MIN_SCALE_LEVELS`]`..=`[`MAX_SCALE_LEVELS`].
    #[error("{scale_levels} scale levels requested, {min} to {max} supported")]
    ScaleLevelsOutOfRange {
        scale_levels: u32,
        min: u32,
        max: u32,
    },
    /// [`SurfOptions::hessian_threshold`] is negative or not finite.
    #[error("Hessian threshold {threshold} is negative or not finite")]
    InvalidHessianThreshold { threshold: f64 },
}

/// Parameters of the SURF detector and descriptor; the defaults are MATLAB's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SurfOptions {
    /// Smallest determinant of the Hessian kept, on OpenCV's `hessianThreshold` and MATLAB's
    /// `MetricThreshold` scale for images in grey levels `0..=255` (see the module
    /// documentation). Lower it for more, weaker features.
    pub hessian_threshold: f64,
    /// Octaves of the scale space, each doubling the filter sizes and the sampling step.
    pub octaves: u32,
    /// Filter sizes per octave; maxima are searched on all but the first and last.
    pub scale_levels: u32,
    /// Skip the orientation: every keypoint gets orientation 0 and the descriptor is not rotation
    /// invariant (faster, and more distinctive when the cameras are not rotated).
    pub upright: bool,
    /// Keep at most this many of the strongest keypoints; `None` keeps all.
    pub max_features: Option<usize>,
}

impl Default for SurfOptions {
    fn default() -> Self {
        Self {
            hessian_threshold: DEFAULT_HESSIAN_THRESHOLD,
            octaves: DEFAULT_OCTAVES,
            scale_levels: DEFAULT_SCALE_LEVELS,
            upright: false,
            max_features: None,
        }
    }
}

/// The SURF extractor, with validated options; the default has [`SurfOptions::default`].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Surf {
    options: SurfOptions,
}

impl Surf {
    /// An extractor with `options`.
    ///
    /// # Errors
    ///
    /// [`SurfError::OctavesOutOfRange`], [`SurfError::ScaleLevelsOutOfRange`] or
    /// [`SurfError::InvalidHessianThreshold`] when an option is outside its range.
    pub fn new(options: SurfOptions) -> Result<Self, SurfError> {
        if options.octaves == 0 || options.octaves > MAX_OCTAVES {
            return Err(SurfError::OctavesOutOfRange {
                octaves: options.octaves,
                max: MAX_OCTAVES,
            });
        }
        if !(MIN_SCALE_LEVELS..=MAX_SCALE_LEVELS).contains(&options.scale_levels) {
            return Err(SurfError::ScaleLevelsOutOfRange {
                scale_levels: options.scale_levels,
                min: MIN_SCALE_LEVELS,
                max: MAX_SCALE_LEVELS,
            });
        }
        if !(options.hessian_threshold.is_finite() && options.hessian_threshold >= 0.0) {
            return Err(SurfError::InvalidHessianThreshold {
                threshold: options.hessian_threshold,
            });
        }
        Ok(Self { options })
    }

    /// The options in force.
    #[must_use]
    pub fn options(&self) -> &SurfOptions {
        &self.options
    }

    /// Keypoints of `image` with their orientations (0 when upright), strongest first; ties in
    /// response are ordered by `y`, then `x`, then scale.
    #[must_use]
    pub fn detect(&self, image: &GrayImage) -> Vec<Keypoint> {
        let integral = IntegralImage::new(image);
        self.detect_in(&integral)
    }

    fn detect_in(&self, integral: &IntegralImage) -> Vec<Keypoint> {
        let mut keypoints = detect_keypoints_unsorted(integral, &self.options);
        keypoints.sort_by(|a, b| {
            b.response
                .total_cmp(&a.response)
                .then(a.position_px[1].total_cmp(&b.position_px[1]))
                .then(a.position_px[0].total_cmp(&b.position_px[0]))
                .then(a.scale_px.total_cmp(&b.scale_px))
        });
        if let Some(max) = self.options.max_features {
            keypoints.truncate(max);
        }
        if !self.options.upright {
            let table = orientation_samples();
            let mut scratch = Vec::with_capacity(table.len());
            for keypoint in &mut keypoints {
                keypoint.orientation_rad = dominant_orientation(
                    integral,
                    keypoint.position_px,
                    keypoint.scale_px,
                    &table,
                    &mut scratch,
                );
            }
        }
        keypoints
    }
}

impl FeatureExtractor for Surf {
    fn name(&self) -> &'static str {
        "surf"
    }

    /// Detects and describes SURF features; keypoints strongest first as in [`Surf::detect`].
    /// A keypoint whose descriptor vanishes (no contrast in its window) is dropped.
    fn extract(&self, image: &GrayImage) -> Features {
        let integral = IntegralImage::new(image);
        let detected = self.detect_in(&integral);
        let weights = descriptor_weights();
        let mut keypoints = Vec::with_capacity(detected.len());
        let mut descriptors = Vec::with_capacity(detected.len() * DESCRIPTOR_DIMENSION);
        for keypoint in detected {
            if let Some(descriptor) = describe(&integral, &keypoint, &weights) {
                keypoints.push(keypoint);
                descriptors.extend_from_slice(&descriptor);
            }
        }
        Features::new(keypoints, descriptors, DESCRIPTOR_DIMENSION)
            .unwrap_or_else(|_| Features::empty(DESCRIPTOR_DIMENSION))
    }
}

/// Summed-area table of an 8-bit image, `(width + 1) × (height + 1)` corner entries.
///
/// Sums are kept modulo 2³² (wrapping `u32`): a box sum computed by wrapping subtraction is exact
/// whenever the true sum is below 2³², i.e. for any box of fewer than 16 843 009 pixels, whatever
/// the image size. The largest box used here is the whole `Dyy` or `Dxx` pattern of the largest
/// filter that [`MAX_OCTAVES`] and [`MAX_SCALE_LEVELS`] allow, 1025 × 1539 px, and the filter
/// responses combined from such sums stay below 2³¹ in magnitude, so they read exactly as `i32`.
struct IntegralImage {
    width_px: usize,
    height_px: usize,
    sums: Vec<u32>,
}

impl IntegralImage {
    fn new(image: &GrayImage) -> Self {
        let width_px = image.width() as usize;
        let height_px = image.height() as usize;
        let stride = width_px + 1;
        let mut sums = vec![0u32; stride * (height_px + 1)];
        let pixels = image.as_raw();
        for y in 0..height_px {
            let Some((done, rest)) = sums.split_at_mut_checked((y + 1) * stride) else {
                break;
            };
            let (Some(above), Some(row), Some(pixel_row)) = (
                done.get(y * stride..),
                rest.get_mut(..stride),
                pixels.get(y * width_px..(y + 1) * width_px),
            ) else {
                break;
            };
            if above.len() != stride {
                break;
            }
            let mut run = 0u32;
            for x in 0..width_px {
                run = run.wrapping_add(u32::from(pixel_row[x]));
                row[x + 1] = above[x + 1].wrapping_add(run);
            }
        }
        Self {
            width_px,
            height_px,
            sums,
        }
    }

    /// Corner rows `ys` (each in `0..=height`), `width + 1` entries each; `None` if one is past
    /// the end.
    fn rows<const K: usize>(&self, ys: [usize; K]) -> Option<[&[u32]; K]> {
        let stride = self.width_px + 1;
        let mut rows: [&[u32]; K] = [&[]; K];
        for (row, y) in rows.iter_mut().zip(ys) {
            *row = self.sums.get(y * stride..(y + 1) * stride)?;
        }
        Some(rows)
    }

    /// Sum and pixel count of the pixels in columns `x0..x1` and rows `y0..y1`, clipped to the
    /// image.
    fn box_sum_clipped(&self, x0: i64, y0: i64, x1: i64, y1: i64) -> (u32, u64) {
        let [x0, x1] = [x0, x1].map(|x| clamp_index(x, self.width_px));
        let [y0, y1] = [y0, y1].map(|y| clamp_index(y, self.height_px));
        if x1 <= x0 || y1 <= y0 {
            return (0, 0);
        }
        let at = |x: usize, y: usize| {
            self.sums
                .get(y * (self.width_px + 1) + x)
                .copied()
                .unwrap_or(0)
        };
        let sum = at(x1, y1)
            .wrapping_sub(at(x1, y0))
            .wrapping_sub(at(x0, y1))
            .wrapping_add(at(x0, y0));
        (sum, ((x1 - x0) * (y1 - y0)) as u64)
    }
}

/// `index` clamped into `0..=max`.
fn clamp_index(index: i64, max: usize) -> usize {
    if index <= 0 {
        0
    } else if index as u64 >= max as u64 {
        max
    } else {
        // 0 < index < max, so the conversion is exact.
        index as usize
    }
}

/// Nearest integer of a finite coordinate of moderate size.
fn round_to_i64(value: f64) -> Option<i64> {
    let rounded = value.round();
    (rounded.is_finite() && rounded.abs() < COORDINATE_LIMIT_PX).then_some(rounded as i64)
}

/// Half-size in pixels (at least 1) of a wavelet of size `size_px`, rounded to an even size.
fn wavelet_half_px(size_px: f64) -> i64 {
    round_to_i64(size_px / 2.0).map_or(1, |h| h.max(1))
}

/// Box-filter geometry of one scale level: the lobe `L` and derived half-widths.
#[derive(Debug, Clone, Copy)]
struct Level {
    /// Lobe length `L`; the filter is `3L` pixels wide.
    lobe: usize,
}

impl Level {
    fn of(octave: u32, level: u32) -> Self {
        Self {
            lobe: (2usize << octave) * (level as usize + 1) + 1,
        }
    }

    fn size_px(self) -> usize {
        3 * self.lobe
    }

    /// Pixels from the centre to the filter's edge: `(3L − 1) / 2`.
    fn half(self) -> usize {
        (self.size_px() - 1) / 2
    }

    /// Half-length of the central lobe across its long side: `(L − 1) / 2`.
    fn middle_half(self) -> usize {
        (self.lobe - 1) / 2
    }
}

/// Indices `k` of samples `k · step` whose filter of half-width `half` lies inside `0..extent`,
/// as an inclusive range.
fn valid_range(extent: usize, half: usize, step: usize) -> Option<(usize, usize)> {
    let last = extent.checked_sub(1)?.checked_sub(half)?;
    let first = half.div_ceil(step);
    let last = last / step;
    (first <= last).then_some((first, last))
}

/// Box-filter responses `(Dxx, Dyy, Dxy)` of `level` centred on pixel `(x, y)`, straight from
/// box sums (the scalar reference of [`fill_layer`], and the Laplacian sign of a keypoint).
fn hessian_at(integral: &IntegralImage, x: usize, y: usize, level: Level) -> [f32; 3] {
    let (x, y) = (x as i64, y as i64);
    let lobe = level.lobe as i64;
    let half = level.half() as i64;
    let middle = level.middle_half() as i64;
    let mean = |x0: i64, y0: i64, x1: i64, y1: i64| {
        let (sum, area) = integral.box_sum_clipped(x0, y0, x1, y1);
        if area == 0 {
            0.0
        } else {
            f64::from(sum) / area as f64
        }
    };
    // Boxes as half-open pixel ranges [x0, x1) × [y0, y1).
    let (across0, across1) = (x - (lobe - 1), x + lobe);
    let dyy = mean(across0, y - half, across1, y - half + lobe)
        - 2.0 * mean(across0, y - middle, across1, y + middle + 1)
        + mean(across0, y + half + 1 - lobe, across1, y + half + 1);
    let (down0, down1) = (y - (lobe - 1), y + lobe);
    let dxx = mean(x - half, down0, x - half + lobe, down1)
        - 2.0 * mean(x - middle, down0, x + middle + 1, down1)
        + mean(x + half + 1 - lobe, down0, x + half + 1, down1);
    let dxy = mean(x - lobe, y - lobe, x, y) + mean(x + 1, y + 1, x + lobe + 1, y + lobe + 1)
        - mean(x + 1, y - lobe, x + lobe + 1, y)
        - mean(x - lobe, y + 1, x, y + lobe + 1);
    [dxx as f32, dyy as f32, dxy as f32]
}

/// Determinant of the approximated Hessian.
fn determinant(dxx: f32, dyy: f32, dxy: f32) -> f32 {
    dxx * dyy - DXY_WEIGHT_SQUARED * dxy * dxy
}

/// Fills the determinant map of `level`, sampled every `step` pixels, into `out` (row-major,
/// `grid_cols` per row); samples whose filter leaves the image are not written.
///
/// Per sample row, three combinations of corner rows make each response a few look-ups: with
/// `V(c)` the column sums over a filter's rows, `Dyy = E(x+L) − E(x−L+1)` for
/// `E = V_outer − 3·V_middle`, `Dxx` from four entries of `V` over the `Dxx` rows, and
/// `Dxy = D(x) + D(x+1) − D(x−L) − D(x+L+1)` for `D = V_top − V_bottom`. All sums are modulo 2³²
/// and exact once reinterpreted as `i32` (see [`IntegralImage`]).
fn fill_layer(
    integral: &IntegralImage,
    level: Level,
    step: usize,
    grid_cols: usize,
    out: &mut [f32],
) {
    let (lobe, half, middle) = (level.lobe, level.half(), level.middle_half());
    let (Some((i_first, i_last)), Some((j_first, j_last))) = (
        valid_range(integral.height_px, half, step),
        valid_range(integral.width_px, half, step),
    ) else {
        return;
    };
    let inverse_lobe_area = 1.0 / (lobe * (2 * lobe - 1)) as f32;
    let inverse_xy_area = 1.0 / (lobe * lobe) as f32;
    let stride = integral.width_px + 1;
    let mut dyy_columns = vec![0u32; stride];
    let mut dxx_columns = vec![0u32; stride];
    let mut dxy_columns = vec![0u32; stride];
    let samples = j_last - j_first + 1;
    let span = (samples - 1) * step + 1;
    let x0 = j_first * step;
    for i in i_first..=i_last {
        let y = i * step;
        let Some(
            [
                outer_bottom,
                outer_top,
                middle_bottom,
                middle_top,
                across_bottom,
                across_top,
                centre,
                above_top,
                below_bottom,
                below_top,
            ],
        ) = integral.rows([
            y + half + 1,
            y - half,
            y + middle + 1,
            y - middle,
            y + lobe,
            y + 1 - lobe,
            y,
            y - lobe,
            y + lobe + 1,
            y + 1,
        ])
        else {
            continue;
        };
        for c in 0..stride {
            let outer = outer_bottom[c].wrapping_sub(outer_top[c]);
            let inner = middle_bottom[c].wrapping_sub(middle_top[c]);
            dyy_columns[c] = outer.wrapping_sub(inner.wrapping_mul(3));
            dxx_columns[c] = across_bottom[c].wrapping_sub(across_top[c]);
            let upper = centre[c].wrapping_sub(above_top[c]);
            let lower = below_bottom[c].wrapping_sub(below_top[c]);
            dxy_columns[c] = upper.wrapping_sub(lower);
        }
        let start = i * grid_cols + j_first;
        let window = |column, from| window_of(column, from, span);
        let (
            Some(out_row),
            Some(dyy_plus),
            Some(dyy_minus),
            Some(dxx_outer_plus),
            Some(dxx_outer_minus),
            Some(dxx_middle_plus),
            Some(dxx_middle_minus),
            Some(dxy_left_plus),
            Some(dxy_left_minus),
            Some(dxy_right_plus),
            Some(dxy_right_minus),
        ) = (
            out.get_mut(start..start + samples),
            window(&dyy_columns, x0 + lobe),
            window(&dyy_columns, x0 + 1 - lobe),
            window(&dxx_columns, x0 + half + 1),
            window(&dxx_columns, x0 - half),
            window(&dxx_columns, x0 + middle + 1),
            window(&dxx_columns, x0 - middle),
            window(&dxy_columns, x0),
            window(&dxy_columns, x0 - lobe),
            window(&dxy_columns, x0 + 1),
            window(&dxy_columns, x0 + lobe + 1),
        )
        else {
            continue;
        };
        let windows = RowWindows {
            dyy_plus,
            dyy_minus,
            dxx_outer_plus,
            dxx_outer_minus,
            dxx_middle_plus,
            dxx_middle_minus,
            dxy_left_plus,
            dxy_left_minus,
            dxy_right_plus,
            dxy_right_minus,
            inverse_lobe_area,
            inverse_xy_area,
        };
        if step == 1 {
            windows.determinants::<true>(out_row, step);
        } else {
            windows.determinants::<false>(out_row, step);
        }
    }
}

/// One sample row's views of the column combinations of [`fill_layer`], each starting at the
/// first sample's offset and holding `(samples − 1)·step + 1` entries.
struct RowWindows<'a> {
    dyy_plus: &'a [u32],
    dyy_minus: &'a [u32],
    dxx_outer_plus: &'a [u32],
    dxx_outer_minus: &'a [u32],
    dxx_middle_plus: &'a [u32],
    dxx_middle_minus: &'a [u32],
    dxy_left_plus: &'a [u32],
    dxy_left_minus: &'a [u32],
    dxy_right_plus: &'a [u32],
    dxy_right_minus: &'a [u32],
    inverse_lobe_area: f32,
    inverse_xy_area: f32,
}

impl RowWindows<'_> {
    /// Determinants of the row's samples into `out_row`. `UNIT_STEP` (octave 0, three quarters of
    /// all samples) lets the loop vectorise.
    fn determinants<const UNIT_STEP: bool>(&self, out_row: &mut [f32], step: usize) {
        for (k, out) in out_row.iter_mut().enumerate() {
            let x = if UNIT_STEP { k } else { k * step };
            let dyy = self.dyy_plus[x].wrapping_sub(self.dyy_minus[x]);
            let dxx_outer = self.dxx_outer_plus[x].wrapping_sub(self.dxx_outer_minus[x]);
            let dxx_middle = self.dxx_middle_plus[x].wrapping_sub(self.dxx_middle_minus[x]);
            let dxx = dxx_outer.wrapping_sub(dxx_middle.wrapping_mul(3));
            let dxy_left = self.dxy_left_plus[x].wrapping_sub(self.dxy_left_minus[x]);
            let dxy_right = self.dxy_right_plus[x].wrapping_sub(self.dxy_right_minus[x]);
            let dxy = dxy_left.wrapping_add(dxy_right);
            *out = determinant(
                dxx.cast_signed() as f32 * self.inverse_lobe_area,
                dyy.cast_signed() as f32 * self.inverse_lobe_area,
                dxy.cast_signed() as f32 * self.inverse_xy_area,
            );
        }
    }
}

/// `column[from..from + span]`, `None` past the end.
fn window_of(column: &[u32], from: usize, span: usize) -> Option<&[u32]> {
    column.get(from..from + span)
}

/// Scale-space maxima of every octave, unsorted, with orientation 0.
fn detect_keypoints_unsorted(integral: &IntegralImage, options: &SurfOptions) -> Vec<Keypoint> {
    let mut keypoints = Vec::new();
    let mut layers: Vec<Vec<f32>> = Vec::new();
    for octave in 0..options.octaves {
        let step = 1usize << octave;
        let grid_cols = integral.width_px.div_ceil(step);
        let grid_rows = integral.height_px.div_ceil(step);
        let levels: Vec<Level> = (0..options.scale_levels)
            .map(|level| Level::of(octave, level))
            .collect();
        // Larger octaves have larger filters: stop at the first whose largest filter does not fit.
        let top = Level::of(octave, options.scale_levels.saturating_sub(1));
        if valid_range(integral.width_px, top.half(), step).is_none()
            || valid_range(integral.height_px, top.half(), step).is_none()
        {
            break;
        }
        layers.resize_with(levels.len(), Vec::new);
        for (layer, &level) in layers.iter_mut().zip(&levels) {
            layer.clear();
            layer.resize(grid_cols * grid_rows, 0.0);
            fill_layer(integral, level, step, grid_cols, layer);
        }
        let octave_geometry = OctaveGrid {
            step,
            grid_cols,
            size_step_px: Level::of(octave, 1).size_px() - Level::of(octave, 0).size_px(),
        };
        for middle in 1..levels.len().saturating_sub(1) {
            find_maxima(
                integral,
                &layers,
                &levels,
                middle,
                &octave_geometry,
                options.hessian_threshold,
                &mut keypoints,
            );
        }
    }
    keypoints
}

/// Sampling of one octave's maps.
struct OctaveGrid {
    step: usize,
    grid_cols: usize,
    /// Difference of filter sizes between adjacent levels.
    size_step_px: usize,
}

/// Appends the interpolated maxima of level `middle` (which needs levels `middle ± 1`).
fn find_maxima(
    integral: &IntegralImage,
    layers: &[Vec<f32>],
    levels: &[Level],
    middle: usize,
    grid: &OctaveGrid,
    threshold: f64,
    keypoints: &mut Vec<Keypoint>,
) {
    let (Some(below), Some(here), Some(above)) = (
        layers.get(middle - 1),
        layers.get(middle),
        layers.get(middle + 1),
    ) else {
        return;
    };
    let (Some(&level), Some(&top)) = (levels.get(middle), levels.get(middle + 1)) else {
        return;
    };
    // The 3 × 3 neighbourhood must lie where the largest of the three filters fits.
    let (Some((i_first, i_last)), Some((j_first, j_last))) = (
        valid_range(integral.height_px, top.half(), grid.step),
        valid_range(integral.width_px, top.half(), grid.step),
    ) else {
        return;
    };
    let threshold = threshold.max(0.0);
    let cols = grid.grid_cols;
    for i in i_first + 1..i_last {
        let (Some(up), Some(row), Some(down)) = (
            here.get((i - 1) * cols..i * cols),
            here.get(i * cols..(i + 1) * cols),
            here.get((i + 1) * cols..(i + 2) * cols),
        ) else {
            continue;
        };
        // j + 1 < cols: the checked rows are indexed without failure.
        for j in j_first + 1..j_last.min(cols - 1) {
            let centre = row[j];
            // f32 → f64 is exact.
            if (centre as f64) <= threshold {
                continue;
            }
            // The same-level neighbours first: most samples above the threshold fail there.
            let beats_level = up[j - 1] < centre
                && up[j] < centre
                && up[j + 1] < centre
                && row[j - 1] < centre
                && row[j + 1] <= centre
                && down[j - 1] <= centre
                && down[j] <= centre
                && down[j + 1] <= centre;
            if !beats_level {
                continue;
            }
            let Some(cube) = neighbourhood([below, here, above], i, j, cols) else {
                continue;
            };
            // Strictly above the earlier neighbours (lower level, or earlier in the row-major
            // scan) and not below the later ones: of equal neighbours (a plateau, common in
            // synthetic images) exactly the first is kept.
            let is_maximum = cube
                .iter()
                .enumerate()
                .all(|(k, &v)| match k.cmp(&CUBE_CENTRE) {
                    std::cmp::Ordering::Less => v < centre,
                    std::cmp::Ordering::Equal => true,
                    std::cmp::Ordering::Greater => v <= centre,
                });
            if !is_maximum {
                continue;
            }
            let Some(offset) = interpolate_maximum(&cube) else {
                continue;
            };
            let (x, y) = (j * grid.step, i * grid.step);
            let step = grid.step as f64;
            let size_px = level.size_px() as f64 + offset[2] * grid.size_step_px as f64;
            let [dxx, dyy, _] = hessian_at(integral, x, y, level);
            keypoints.push(Keypoint {
                position_px: [x as f64 + offset[0] * step, y as f64 + offset[1] * step],
                scale_px: SCALE_PER_FILTER_SIZE * size_px,
                orientation_rad: 0.0,
                response: f64::from(centre),
                laplacian_positive: dxx + dyy > 0.0,
            });
        }
    }
}

/// Index of the centre in a 3 × 3 × 3 neighbourhood.
const CUBE_CENTRE: usize = 13;

/// The 27 samples around `(i, j)` of three layers, index `9·scale + 3·dy + dx` (the centre at
/// [`CUBE_CENTRE`]).
fn neighbourhood(layers: [&Vec<f32>; 3], i: usize, j: usize, cols: usize) -> Option<[f32; 27]> {
    let mut cube = [0.0f32; 27];
    let mut cube_rows = cube.chunks_exact_mut(3);
    for layer in layers {
        for row in i - 1..=i + 1 {
            let start = row * cols + j - 1;
            let source = layer.get(start..start + 3)?;
            for (cell, &value) in cube_rows.next()?.iter_mut().zip(source) {
                *cell = value;
            }
        }
    }
    Some(cube)
}

/// Offset `[x, y, scale]`, in samples, of the maximum of the quadratic through the 3 × 3 × 3
/// samples (one Newton step); `None` if the fit is singular or an offset exceeds
/// [`MAX_INTERPOLATION_OFFSET`].
fn interpolate_maximum(cube: &[f32; 27]) -> Option<[f64; 3]> {
    let v = |s: usize, y: usize, x: usize| f64::from(cube[9 * s + 3 * y + x]);
    let centre = v(1, 1, 1);
    let gradient = Vector3::new(
        (v(1, 1, 2) - v(1, 1, 0)) / 2.0,
        (v(1, 2, 1) - v(1, 0, 1)) / 2.0,
        (v(2, 1, 1) - v(0, 1, 1)) / 2.0,
    );
    let dxx = v(1, 1, 2) - 2.0 * centre + v(1, 1, 0);
    let dyy = v(1, 2, 1) - 2.0 * centre + v(1, 0, 1);
    let dss = v(2, 1, 1) - 2.0 * centre + v(0, 1, 1);
    let dxy = (v(1, 2, 2) - v(1, 2, 0) - v(1, 0, 2) + v(1, 0, 0)) / 4.0;
    let dxs = (v(2, 1, 2) - v(2, 1, 0) - v(0, 1, 2) + v(0, 1, 0)) / 4.0;
    let dys = (v(2, 2, 1) - v(2, 0, 1) - v(0, 2, 1) + v(0, 0, 1)) / 4.0;
    let hessian = Matrix3::new(dxx, dxy, dxs, dxy, dyy, dys, dxs, dys, dss);
    let offset = hessian.lu().solve(&(-gradient))?;
    offset
        .iter()
        .all(|o| o.is_finite() && o.abs() <= MAX_INTERPOLATION_OFFSET)
        .then_some([offset.x, offset.y, offset.z])
}

/// Axis-aligned Haar wavelet responses `[dx, dy]` (right minus left, bottom minus top) of size
/// `2·half` centred at the pixel corner nearest to `position_px`, with the border rule of the
/// module documentation.
fn haar_response(integral: &IntegralImage, position_px: [f64; 2], half: i64) -> [f64; 2] {
    // Corner (c, r) lies between pixels c − 1 and c, i.e. at pixel coordinate c − 0.5.
    let (Some(cx), Some(cy)) = (
        round_to_i64(position_px[0] + 0.5),
        round_to_i64(position_px[1] + 0.5),
    ) else {
        return [0.0, 0.0];
    };
    // The 3 × 3 corners of the wavelet, clamped into the table: both responses use them.
    let (width, height) = (integral.width_px, integral.height_px);
    let (x0, x1, x2) = (
        clamp_index(cx - half, width),
        clamp_index(cx, width),
        clamp_index(cx + half, width),
    );
    let (y0, y1, y2) = (
        clamp_index(cy - half, height),
        clamp_index(cy, height),
        clamp_index(cy + half, height),
    );
    let stride = width + 1;
    let (r0, r1, r2) = (y0 * stride, y1 * stride, y2 * stride);
    let sums = &integral.sums;
    // The corners grow along both axes, so the last one bounds every index.
    if r2 + x2 >= sums.len() {
        return [0.0, 0.0];
    }
    let (p00, p01, p02) = (sums[r0 + x0], sums[r0 + x1], sums[r0 + x2]);
    let (p10, p12) = (sums[r1 + x0], sums[r1 + x2]);
    let (p20, p21, p22) = (sums[r2 + x0], sums[r2 + x1], sums[r2 + x2]);
    let box_sum =
        |ul: u32, ur: u32, ll: u32, lr: u32| lr.wrapping_sub(ur).wrapping_sub(ll).wrapping_add(ul);
    let left = box_sum(p00, p01, p20, p21);
    let right = box_sum(p01, p02, p21, p22);
    let top = box_sum(p00, p02, p10, p12);
    let bottom = box_sum(p10, p12, p20, p22);
    let full_area = (2 * half * half) as f64;
    let total_height = y2 - y0;
    let total_width = x2 - x0;
    let dx = clipped_difference(
        [right, left],
        [(x2 - x1) * total_height, (x1 - x0) * total_height],
        full_area,
    );
    let dy = clipped_difference(
        [bottom, top],
        [total_width * (y2 - y1), total_width * (y1 - y0)],
        full_area,
    );
    [dx, dy]
}

/// `positive − negative` of two wavelet halves with their in-image areas: a clipped half stands
/// for its full area at its mean, and an empty one makes the response 0.
fn clipped_difference(sums: [u32; 2], areas_px: [usize; 2], full_area: f64) -> f64 {
    let [positive, negative] = sums;
    let [positive_area, negative_area] = areas_px;
    if positive_area == 0 || negative_area == 0 {
        return 0.0;
    }
    let (positive_area, negative_area) = (positive_area as f64, negative_area as f64);
    if positive_area == full_area && negative_area == full_area {
        return f64::from(positive) - f64::from(negative);
    }
    f64::from(positive) * (full_area / positive_area)
        - f64::from(negative) * (full_area / negative_area)
}

/// Orientation sample offsets `(i, j)` in units of `s` with their Gaussian weights.
fn orientation_samples() -> Vec<(f64, f64, f64)> {
    let r = ORIENTATION_RADIUS_S;
    let mut samples = Vec::new();
    for j in -r..=r {
        for i in -r..=r {
            let d2 = f64::from(i * i + j * j);
            if d2 <= f64::from(r * r) {
                let weight = (-d2 / (2.0 * ORIENTATION_SIGMA_S * ORIENTATION_SIGMA_S)).exp();
                samples.push((f64::from(i), f64::from(j), weight));
            }
        }
    }
    samples
}

/// One weighted Haar response of the orientation disc.
#[derive(Clone, Copy)]
struct OrientationSample {
    angle_rad: f64,
    dx: f64,
    dy: f64,
}

/// Dominant orientation: direction of the largest vector sum of responses within any window of
/// [`ORIENTATION_WINDOW_RAD`]; 0 when no response is non-zero.
fn dominant_orientation(
    integral: &IntegralImage,
    position_px: [f64; 2],
    scale_px: f64,
    table: &[(f64, f64, f64)],
    scratch: &mut Vec<OrientationSample>,
) -> f64 {
    let half = wavelet_half_px(ORIENTATION_WAVELET_SIZE_S * scale_px);
    scratch.clear();
    for &(i, j, weight) in table {
        let [dx, dy] = haar_response(
            integral,
            [position_px[0] + i * scale_px, position_px[1] + j * scale_px],
            half,
        );
        if dx != 0.0 || dy != 0.0 {
            let (dx, dy) = (weight * dx, weight * dy);
            scratch.push(OrientationSample {
                angle_rad: dy.atan2(dx),
                dx,
                dy,
            });
        }
    }
    scratch.sort_by(|a, b| a.angle_rad.total_cmp(&b.angle_rad));
    strongest_window_direction(scratch)
}

/// Direction of the largest vector sum over the samples whose angles fall in a window
/// `[θ_k, θ_k + π/3)` starting at a sample (the optimum over all window positions); `samples`
/// sorted by angle; 0 without samples.
fn strongest_window_direction(samples: &[OrientationSample]) -> f64 {
    let n = samples.len();
    let (mut best, mut best_x, mut best_y) = (0.0, 0.0, 0.0);
    // Running sums over [start, end) of the samples taken twice round the circle, so that a
    // window may wrap past π; `end − start ≤ n`.
    let (mut sum_x, mut sum_y) = (0.0, 0.0);
    let mut end = 0;
    for start in 0..n {
        let limit = samples[start].angle_rad + ORIENTATION_WINDOW_RAD;
        while end < start + n {
            let (sample, turn) = if end < n {
                (&samples[end], 0.0)
            } else {
                (&samples[end - n], 2.0 * PI)
            };
            if sample.angle_rad + turn >= limit {
                break;
            }
            sum_x += sample.dx;
            sum_y += sample.dy;
            end += 1;
        }
        let magnitude = sum_x * sum_x + sum_y * sum_y;
        if magnitude > best {
            (best, best_x, best_y) = (magnitude, sum_x, sum_y);
        }
        sum_x -= samples[start].dx;
        sum_y -= samples[start].dy;
    }
    if best == 0.0 {
        return 0.0;
    }
    let orientation: f64 = best_y.atan2(best_x);
    if orientation <= -PI { PI } else { orientation }
}

/// Gaussian weights of the 20 × 20 descriptor samples, row-major.
fn descriptor_weights() -> [f64; DESCRIPTOR_SAMPLES_PER_SIDE * DESCRIPTOR_SAMPLES_PER_SIDE] {
    let mut weights = [0.0; DESCRIPTOR_SAMPLES_PER_SIDE * DESCRIPTOR_SAMPLES_PER_SIDE];
    for (k, weight) in weights.iter_mut().enumerate() {
        let u = sample_offset_s(k % DESCRIPTOR_SAMPLES_PER_SIDE);
        let v = sample_offset_s(k / DESCRIPTOR_SAMPLES_PER_SIDE);
        *weight = (-(u * u + v * v) / (2.0 * DESCRIPTOR_SIGMA_S * DESCRIPTOR_SIGMA_S)).exp();
    }
    weights
}

/// Offset in units of `s` of descriptor sample `k` along one side: `k − 9.5`, symmetric.
fn sample_offset_s(k: usize) -> f64 {
    k as f64 - (DESCRIPTOR_SAMPLES_PER_SIDE as f64 - 1.0) / 2.0
}

/// The unit-length 64-value descriptor of `keypoint`; `None` if all its responses vanish.
fn describe(
    integral: &IntegralImage,
    keypoint: &Keypoint,
    weights: &[f64; DESCRIPTOR_SAMPLES_PER_SIDE * DESCRIPTOR_SAMPLES_PER_SIDE],
) -> Option<[f32; DESCRIPTOR_DIMENSION]> {
    let s = keypoint.scale_px;
    let (sin, cos) = keypoint.orientation_rad.sin_cos();
    let half = wavelet_half_px(DESCRIPTOR_WAVELET_SIZE_S * s);
    let [cx, cy] = keypoint.position_px;
    let mut sums = [0.0f64; DESCRIPTOR_DIMENSION];
    for (k, &weight) in weights.iter().enumerate() {
        let (ku, kv) = (
            k % DESCRIPTOR_SAMPLES_PER_SIDE,
            k / DESCRIPTOR_SAMPLES_PER_SIDE,
        );
        let (u, v) = (sample_offset_s(ku) * s, sample_offset_s(kv) * s);
        let [dx, dy] = haar_response(
            integral,
            [cx + cos * u - sin * v, cy + sin * u + cos * v],
            half,
        );
        let du = weight * (cos * dx + sin * dy);
        let dv = weight * (cos * dy - sin * dx);
        let cell = (kv / DESCRIPTOR_SAMPLES_PER_SUBREGION) * DESCRIPTOR_SUBREGIONS_PER_SIDE
            + ku / DESCRIPTOR_SAMPLES_PER_SUBREGION;
        // cell < 16, so the four values lie within the 64.
        let base = cell * VALUES_PER_SUBREGION;
        sums[base] += du;
        sums[base + 1] += dv;
        sums[base + 2] += du.abs();
        sums[base + 3] += dv.abs();
    }
    let norm = sums.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !(norm.is_finite() && norm > 0.0) {
        return None;
    }
    Some(sums.map(|v| (v / norm) as f32))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::features::{MatchOptions, match_features};
    use proptest::prelude::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use std::f64::consts::{FRAC_PI_2, TAU};

    /// Ground truth of the Oxford graffiti set, `graf3 ← graf1` (H1to3p).
    const GRAF_H1_TO_3: [[f64; 3]; 3] = [
        [7.6285898e-01, -2.9922929e-01, 2.2567123e+02],
        [3.3443473e-01, 1.0143901e+00, -7.6999973e+01],
        [3.4663091e-04, -1.4364524e-05, 1.0],
    ];

    fn random_image(seed: u64, width: u32, height: u32) -> GrayImage {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        GrayImage::from_fn(width, height, |_, _| image::Luma([rng.random::<u8>()]))
    }

    /// The graffiti pair (tests/data/opencv/), compiled in: pure modules read no files.
    const GRAF1_PNG: &[u8] = include_bytes!("../../../tests/data/opencv/graf1.png");
    const GRAF3_PNG: &[u8] = include_bytes!("../../../tests/data/opencv/graf3.png");

    fn graf(name: &str) -> GrayImage {
        let bytes = match name {
            "graf1.png" => GRAF1_PNG,
            "graf3.png" => GRAF3_PNG,
            other => panic!("no compiled-in image {other}"),
        };
        image::load_from_memory(bytes).unwrap().to_luma8()
    }

    /// A crop of graf1 whose width − 1 and height − 1 are multiples of 4, so that a 90° turn maps
    /// the sampling grid of all three default octaves onto itself.
    fn graf_crop() -> GrayImage {
        image::imageops::crop_imm(&graf("graf1.png"), 240, 160, 321, 257).to_image()
    }

    fn homography(h: &[[f64; 3]; 3], p: [f64; 2]) -> [f64; 2] {
        let w = h[2][0] * p[0] + h[2][1] * p[1] + h[2][2];
        [
            (h[0][0] * p[0] + h[0][1] * p[1] + h[0][2]) / w,
            (h[1][0] * p[0] + h[1][1] * p[1] + h[1][2]) / w,
        ]
    }

    fn distance(a: [f64; 2], b: [f64; 2]) -> f64 {
        (a[0] - b[0]).hypot(a[1] - b[1])
    }

    /// Matches of `a` to `b` whose positions agree with `map` within `tolerance_px`.
    fn correct_matches(
        a: &Features,
        b: &Features,
        map: impl Fn([f64; 2]) -> [f64; 2],
        tolerance_px: f64,
    ) -> (usize, usize) {
        let matches = match_features(a, b, MatchOptions::default()).unwrap();
        let correct = matches
            .iter()
            .filter(|m| {
                let p = map(a.keypoints()[m.query].position_px);
                distance(p, b.keypoints()[m.train].position_px) < tolerance_px
            })
            .count();
        (correct, matches.len())
    }

    /// σ of the Gaussian blob of [`blob`].
    const BLOB_SIGMA_PX: f64 = 4.0;
    /// Centre of the Gaussian blob of [`blob`], between pixels.
    const BLOB_CENTRE_PX: [f64; 2] = [31.3, 30.6];

    /// A Gaussian blob of contrast 150 on a 64 × 64 image.
    fn blob(dark_on_bright: bool) -> GrayImage {
        GrayImage::from_fn(64, 64, |x, y| {
            let d2 = (f64::from(x) - BLOB_CENTRE_PX[0]).powi(2)
                + (f64::from(y) - BLOB_CENTRE_PX[1]).powi(2);
            let bump = 150.0 * (-d2 / (2.0 * BLOB_SIGMA_PX * BLOB_SIGMA_PX)).exp();
            let grey = if dark_on_bright {
                200.0 - bump
            } else {
                50.0 + bump
            };
            image::Luma([grey.round() as u8])
        })
    }

    #[test]
    fn fast_layer_equals_scalar_reference() {
        let image = random_image(3, 61, 47);
        let integral = IntegralImage::new(&image);
        for octave in 0..2 {
            let step = 1usize << octave;
            let cols = 61usize.div_ceil(step);
            let rows = 47usize.div_ceil(step);
            for level in 0..4 {
                let level = Level::of(octave, level);
                let mut layer = vec![0.0f32; cols * rows];
                fill_layer(&integral, level, step, cols, &mut layer);
                let mut checked = 0;
                for i in 0..rows {
                    for j in 0..cols {
                        let (x, y) = (j * step, i * step);
                        let half = level.half();
                        let inside = x >= half && x + half < 61 && y >= half && y + half < 47;
                        let fast = layer[i * cols + j];
                        if inside {
                            let [dxx, dyy, dxy] = hessian_at(&integral, x, y, level);
                            let slow = determinant(dxx, dyy, dxy);
                            assert!(
                                (fast - slow).abs() <= 1e-3 * (1.0 + slow.abs()),
                                "octave {octave} lobe {} at ({x}, {y}): {fast} vs {slow}",
                                level.lobe
                            );
                            checked += 1;
                        } else {
                            assert_eq!(fast, 0.0);
                        }
                    }
                }
                assert_eq!(checked > 0, level.size_px() <= 47, "lobe {}", level.lobe);
            }
        }
    }

    #[test]
    fn filter_sizes_are_the_papers() {
        let sizes = |octave| {
            (0..4)
                .map(|l| Level::of(octave, l).size_px())
                .collect::<Vec<_>>()
        };
        assert_eq!(sizes(0), [9, 15, 21, 27]);
        assert_eq!(sizes(1), [15, 27, 39, 51]);
        assert_eq!(sizes(2), [27, 51, 75, 99]);
        assert_eq!(sizes(3), [51, 99, 147, 195]);
    }

    #[test]
    fn wrapped_sums_give_exact_box_sums() {
        // Sums are kept modulo 2³²: shifting every entry by a constant near the wrap (as an
        // image of more than 16.8 Mpx does) leaves every box sum unchanged.
        let image = random_image(5, 23, 17);
        let exact = IntegralImage::new(&image);
        let mut shifted = IntegralImage::new(&image);
        for sum in &mut shifted.sums {
            *sum = sum.wrapping_add(u32::MAX - 1000);
        }
        for (x0, y0, x1, y1) in [
            (0, 0, 23, 17),
            (3, 4, 20, 9),
            (-5, -5, 7, 30),
            (10, 2, 11, 3),
        ] {
            assert_eq!(
                shifted.box_sum_clipped(x0, y0, x1, y1),
                exact.box_sum_clipped(x0, y0, x1, y1)
            );
        }
        assert_eq!(exact.box_sum_clipped(0, 0, 23, 17).1, 23 * 17);
    }

    #[test]
    fn invalid_options_are_rejected() {
        let with = |f: fn(&mut SurfOptions)| {
            let mut options = SurfOptions::default();
            f(&mut options);
            Surf::new(options)
        };
        assert_eq!(
            with(|o| o.octaves = 0),
            Err(SurfError::OctavesOutOfRange {
                octaves: 0,
                max: MAX_OCTAVES
            })
        );
        assert!(matches!(
            with(|o| o.octaves = 7),
            Err(SurfError::OctavesOutOfRange { .. })
        ));
        assert!(matches!(
            with(|o| o.scale_levels = 2),
            Err(SurfError::ScaleLevelsOutOfRange {
                scale_levels: 2,
                ..
            })
        ));
        assert!(matches!(
            with(|o| o.scale_levels = 9),
            Err(SurfError::ScaleLevelsOutOfRange { .. })
        ));
        for threshold in [-1.0, f64::NAN, f64::INFINITY] {
            let options = SurfOptions {
                hessian_threshold: threshold,
                ..SurfOptions::default()
            };
            assert!(matches!(
                Surf::new(options),
                Err(SurfError::InvalidHessianThreshold { .. })
            ));
        }
        assert_eq!(with(|_| ()), Ok(Surf::default()));
        assert_eq!(Surf::default().name(), "surf");
    }

    #[test]
    fn blank_and_tiny_images_give_no_keypoints() {
        let surf = Surf::default();
        let all_zero = Surf::new(SurfOptions {
            hessian_threshold: 0.0,
            ..SurfOptions::default()
        })
        .unwrap();
        for (width, height) in [
            (0, 0),
            (0, 50),
            (50, 0),
            (1, 1),
            (10, 10),
            (26, 200),
            (200, 26),
        ] {
            let image = random_image(u64::from(width * 1000 + height), width, height);
            assert!(surf.extract(&image).is_empty(), "{width}×{height}");
            assert!(all_zero.extract(&image).is_empty(), "{width}×{height}");
        }
        for grey in [0, 128, 255] {
            let blank = GrayImage::from_pixel(120, 90, image::Luma([grey]));
            assert!(all_zero.extract(&blank).is_empty(), "grey {grey}");
        }
    }

    #[test]
    fn a_blob_is_found_at_its_centre_with_its_contrast_sign() {
        let surf = Surf::default();
        for dark_on_bright in [true, false] {
            let features = surf.extract(&blob(dark_on_bright));
            let strongest = features.keypoints()[0];
            assert!(
                distance(strongest.position_px, BLOB_CENTRE_PX) < 0.25,
                "{:?}",
                strongest.position_px
            );
            // The per-box mean normalisation favours small filters: scales read about 0.7 σ.
            let ratio = strongest.scale_px / BLOB_SIGMA_PX;
            assert!(
                (0.55..0.85).contains(&ratio),
                "scale {} px",
                strongest.scale_px
            );
            assert_eq!(strongest.laplacian_positive, dark_on_bright);
        }
    }

    #[test]
    fn extraction_is_deterministic() {
        let image = image::imageops::crop_imm(&graf_crop(), 40, 30, 200, 160).to_image();
        let bits = |f: &Features| {
            f.iter()
                .map(|(k, d)| {
                    let mut v = vec![
                        k.position_px[0].to_bits(),
                        k.position_px[1].to_bits(),
                        k.scale_px.to_bits(),
                        k.orientation_rad.to_bits(),
                        k.response.to_bits(),
                        u64::from(k.laplacian_positive),
                    ];
                    v.extend(d.iter().map(|x| u64::from(x.to_bits())));
                    v
                })
                .collect::<Vec<_>>()
        };
        let surf = Surf::default();
        let first = surf.extract(&image);
        assert!(first.len() > 50, "{} keypoints", first.len());
        assert_eq!(bits(&first), bits(&surf.extract(&image)));
        assert_eq!(bits(&first), bits(&Surf::default().extract(&image.clone())));
    }

    #[test]
    fn keypoints_are_sorted_and_max_features_keeps_the_strongest() {
        let image = graf_crop();
        let all = Surf::default().extract(&image);
        assert!(
            all.keypoints()
                .windows(2)
                .all(|w| w[0].response >= w[1].response)
        );
        let limited = Surf::new(SurfOptions {
            max_features: Some(50),
            ..SurfOptions::default()
        })
        .unwrap()
        .extract(&image);
        assert_eq!(limited.len(), 50);
        for ((k, d), (l, e)) in limited.iter().zip(all.iter()) {
            assert_eq!((k, d), (l, e));
        }
        for (k, d) in all.iter() {
            let norm = d.iter().map(|v| v * v).sum::<f32>().sqrt();
            assert!((norm - 1.0).abs() < 1e-5);
            assert!(k.response > DEFAULT_HESSIAN_THRESHOLD);
            assert!(k.orientation_rad > -PI && k.orientation_rad <= PI);
        }
    }

    #[test]
    fn a_quarter_turn_moves_keypoints_and_keeps_descriptors() {
        let image = graf_crop();
        let turned = image::imageops::rotate90(&image);
        let last_row = f64::from(image.height() - 1);
        let turn = |p: [f64; 2]| [last_row - p[1], p[0]];
        let surf = Surf::default();
        let (a, b) = (surf.extract(&image), surf.extract(&turned));
        let partners: Vec<(&Keypoint, &Keypoint)> = a
            .keypoints()
            .iter()
            .filter_map(|k| {
                let p = turn(k.position_px);
                let q = b
                    .keypoints()
                    .iter()
                    .find(|q| distance(p, q.position_px) < 1.5)?;
                Some((k, q))
            })
            .collect();
        let repeated = partners.len();
        // The turn adds π/2 to every orientation (image y points down, so clockwise is positive).
        let turned_orientations = partners
            .iter()
            .filter(|(k, q)| {
                let error = (q.orientation_rad - k.orientation_rad - FRAC_PI_2).rem_euclid(TAU);
                error.min(TAU - error) < 0.05
            })
            .count();
        assert!(
            turned_orientations as f64 >= 0.9 * repeated as f64,
            "{turned_orientations}"
        );
        let (correct, matched) = correct_matches(&a, &b, turn, 1.5);
        eprintln!(
            "quarter turn: {} / {} keypoints, {repeated} repeated, {correct} of {matched} matches correct",
            a.len(),
            b.len()
        );
        assert!(repeated as f64 >= 0.8 * a.len() as f64);
        assert!(correct as f64 >= 0.8 * a.len() as f64);
        assert!(correct as f64 >= 0.95 * matched as f64);

        let upright = Surf::new(SurfOptions {
            upright: true,
            ..SurfOptions::default()
        })
        .unwrap();
        let (a, b) = (upright.extract(&image), upright.extract(&turned));
        let (upright_correct, upright_matched) = correct_matches(&a, &b, turn, 1.5);
        eprintln!("upright quarter turn: {upright_correct} of {upright_matched} matches correct");
        assert!(upright_correct * 10 < correct);
    }

    #[test]
    fn half_size_image_matches_the_original() {
        let image = image::imageops::crop_imm(&graf("graf1.png"), 160, 120, 480, 400).to_image();
        let half = GrayImage::from_fn(image.width() / 2, image.height() / 2, |x, y| {
            let sum: u32 = [(0, 0), (1, 0), (0, 1), (1, 1)]
                .iter()
                .map(|(dx, dy)| u32::from(image.get_pixel(2 * x + dx, 2 * y + dy)[0]))
                .sum();
            image::Luma([((sum + 2) / 4) as u8])
        });
        // Pixel x of the half-size image averages pixels 2x and 2x + 1.
        let shrink = |p: [f64; 2]| [(p[0] - 0.5) / 2.0, (p[1] - 0.5) / 2.0];
        let surf = Surf::default();
        let (a, b) = (surf.extract(&image), surf.extract(&half));
        let (correct, matched) = correct_matches(&a, &b, shrink, 1.5);
        eprintln!(
            "half size: {} / {} keypoints, {correct} of {matched} matches correct",
            a.len(),
            b.len()
        );
        assert!(correct >= 100);
        assert!(correct as f64 >= 0.8 * matched as f64);
    }

    #[test]
    fn graffiti_viewpoint_change_matches_mostly_correctly() {
        let (a, b) = (graf("graf1.png"), graf("graf3.png"));
        let surf = Surf::default();
        let (fa, fb) = (surf.extract(&a), surf.extract(&b));
        let (correct, matched) = correct_matches(&fa, &fb, |p| homography(&GRAF_H1_TO_3, p), 3.0);
        eprintln!(
            "graf1 → graf3: {} / {} keypoints, {correct} of {matched} matches within 3 px",
            fa.len(),
            fb.len()
        );
        assert!(correct >= 110);
        assert!(correct as f64 >= 0.5 * matched as f64);
    }

    proptest! {
        #[test]
        fn box_sums_equal_brute_force(
            seed in any::<u64>(),
            width in 0u32..20,
            height in 0u32..20,
            x0 in -5i64..25, y0 in -5i64..25, x1 in -5i64..25, y1 in -5i64..25,
        ) {
            let image = random_image(seed, width, height);
            let integral = IntegralImage::new(&image);
            let (mut sum, mut area) = (0u32, 0u64);
            for y in y0.max(0)..y1.min(i64::from(height)) {
                for x in x0.max(0)..x1.min(i64::from(width)) {
                    sum += u32::from(image.get_pixel(x as u32, y as u32)[0]);
                    area += 1;
                }
            }
            prop_assert_eq!(integral.box_sum_clipped(x0, y0, x1, y1), (sum, area));
        }

        #[test]
        fn any_small_image_gives_valid_features(
            seed in any::<u64>(), width in 0u32..64, height in 0u32..64, threshold in 0.0f64..2000.0,
        ) {
            let image = random_image(seed, width, height);
            let surf = Surf::new(SurfOptions { hessian_threshold: threshold, ..SurfOptions::default() }).unwrap();
            let features = surf.extract(&image);
            for (k, d) in features.iter() {
                prop_assert!(k.position_px[0] >= 0.0 && k.position_px[0] <= f64::from(width) - 1.0);
                prop_assert!(k.position_px[1] >= 0.0 && k.position_px[1] <= f64::from(height) - 1.0);
                prop_assert!(k.scale_px > 0.0 && k.response > threshold);
                let norm = d.iter().map(|v| v * v).sum::<f32>().sqrt();
                prop_assert!((norm - 1.0).abs() < 1e-5);
            }
        }
    }
}
