//! The fast background model of the static lab: foreground on a reduced grid in a small fraction
//! of a 4K JPEG decode, and full-resolution soft membership inside regions of interest for the
//! sub-pixel centroids of the blob stage. `vision::detect::foreground` (MATLAB's Gaussian mixture) is its
//! reference: on rendered runs both flag the same cells.
//!
//! # Coarse pass ([`FastBackground::apply`])
//!
//! - **Grid**: one cell every `step_px` pixels in each direction; cell `(cx, cy)` stands for the
//!   pixels `[cx·step, (cx+1)·step) × [cy·step, (cy+1)·step)` and samples the one at its centre,
//!   `(cx·step + ⌊step/2⌋, cy·step + ⌊step/2⌋)` (clamped into the image). One pixel, not a box
//!   mean: a box would read the whole frame and cost more than the rest of the pass; the
//!   full-resolution stage below recovers what the sampling loses. An object is sure to cover a
//!   sample only if it is at least `step_px` wide and high.
//! - **Model**: per cell a single Gaussian `(μ, σ²)` in `f32`, in the units of the training
//!   illumination (gain 1). The lab's background is unimodal (no trees, no water); the mixture of
//!   the reference is what handles multimodal ones.
//! - **Training**: the first `training_frames` frames give the exact sample mean and variance
//!   (Welford's update, rate `1/N`); they output no foreground.
//! - **Illumination gain**: lamps drift and daylight changes, smoothly across the image. Each frame
//!   the gain field `g(x, y) = g₀ + gₓ·x + g_y·y` (pixels) is estimated before testing: the cells
//!   are grouped in tiles of [`GAIN_TILE_CELLS`]² cells; every [`GAIN_SAMPLE_STRIDE_CELLS`]-th cell
//!   in each direction contributes the ratio `x/μ` (modelled cells, background in the previous
//!   frame, outside the caller's boxes, `μ ≥` [`MIN_GAIN_MEAN_GRAY`] where the ratio is not
//!   noise); each tile gives its median; a plane is fitted by least squares to the tile medians,
//!   twice, the second time without the tiles off the first fit by more than
//!   [`GAIN_OUTLIER_MADS`] robust standard deviations (an object covering whole tiles).
//!   [`GainField::Uniform`] uses the median of the tile medians instead.
//! - **Test**: a cell is foreground if `|x − g·μ| > max(k·g·σ, min_contrast_gray)`. The floor
//!   `min_contrast_gray` (default [`DEFAULT_MIN_CONTRAST_GRAY`] = 20) keeps a noiseless rendered
//!   cell (σ ≈ 0) from flagging a one-level change, and equals the reference's `2.5σ` floor.
//! - **Selective update**: only background cells outside the caller's `keep_foreground` boxes
//!   learn, `μ ← μ + a(x/g − μ)`, `σ² ← σ² + a((x/g − μ)² − σ²)`: a locomotive standing still is
//!   never absorbed, and the model stays in training illumination while `g` follows the light.
//!
//! # Full resolution ([`FastBackground::foreground_in`])
//!
//! A full-resolution background image in 8.8 fixed point (`u16`): the mean of the training frames,
//! then updated in a rotating stripe of `stripe_rows` rows per frame towards `x/g`, except inside
//! the caller's boxes and near foreground cells (the 3×3 cells around each). Each row is visited
//! once every `P = ⌈height/stripe_rows⌉` frames with the rate `1 − (1 − a)^P`, so it forgets at
//! the coarse model's pace.
//!
//! In a region of interest, with `b = g·background` and `x` the frame:
//! 1. *core* pixels are those with `|x − b| > min_contrast_gray`; *interior* pixels are core
//!    pixels whose 8 neighbours are all core; the object's grey `o` is the median of `x` over the
//!    interior (over the core if it has no interior);
//! 2. membership is 1 on the interior, `clamp((x − b)/(o − b), 0, 1)` on the other core pixels and
//!    their 8 neighbours (the edge band), 0 elsewhere; where `|o − b|` is itself below
//!    `min_contrast_gray` the ratio is meaningless and the band pixel counts 1 if core, else 0.
//!
//! An edge pixel covered to a fraction `f` by an object of grey `o` reads `x = (1 − f)·b + f·o`,
//! so its membership is exactly `f`, whatever the background's texture: the membership-weighted
//! centroid is the object's centroid to sub-pixel accuracy. An object of two tones (dark and
//! bright parts against the background) keeps its interior, but the edge of the tone opposite to
//! the median's counts 0.
//!
//! Pixel coordinates follow `vision::camera`: integers at pixel centres.
//!
//! # Cost
//!
//! At 3840×2160 with step 4 (518 400 cells) one frame costs about 2.2 ms on one core for the
//! coarse pass (gain 0.4 ms, test and update 1.3 ms, near the memory bandwidth of the model's
//! 4 MB of means and variances, read and written) and 0.3 ms for a 32-row stripe. The loops run
//! over slices of equal length without branches so that the compiler vectorises them; the
//! stripe rounds to `u16` by a bit trick (`round_to_u16`), since a float `as` cast is scalar.

use super::blobs::Mask;
use image::GrayImage;

/// Default grid step: 4 at 4K gives a 960×540 grid.
pub const DEFAULT_STEP_PX: u32 = 4;
/// Default learning rate of background cells per frame (MATLAB's `LearningRate` default).
pub const DEFAULT_LEARNING_RATE: f32 = 0.005;
/// Default threshold, in standard deviations of the cell's background.
pub const DEFAULT_K_SIGMA: f32 = 2.5;
/// Default floor of the threshold, grey levels: the reference's `2.5 × 8`.
pub const DEFAULT_MIN_CONTRAST_GRAY: f32 = 20.0;
/// Default number of training frames (one second at 30 fps).
pub const DEFAULT_TRAINING_FRAMES: u32 = 30;
/// Default rows of the full-resolution background updated per frame (2160 rows: every 68 frames).
pub const DEFAULT_STRIPE_ROWS: u32 = 32;
/// Side of a gain tile, in cells.
pub const GAIN_TILE_CELLS: usize = 16;
/// Every this many cells in each direction contributes to the gain (16 cells per full tile).
pub const GAIN_SAMPLE_STRIDE_CELLS: usize = 4;
/// Tiles with fewer samples do not enter the gain fit.
const MIN_TILE_SAMPLES: usize = 4;
/// Cells darker than this (grey) do not enter the gain: their ratio is mostly noise.
pub const MIN_GAIN_MEAN_GRAY: f32 = 16.0;
/// Tiles off the first plane by more than this many robust standard deviations are dropped.
pub const GAIN_OUTLIER_MADS: f64 = 3.0;
/// Smallest outlier distance in gain, so that a noiseless fit does not drop every tile.
const GAIN_OUTLIER_FLOOR: f64 = 0.02;
/// The median absolute deviation of a normal distribution times this is its standard deviation.
const MAD_TO_SIGMA: f64 = 1.4826;
/// Range the gain is clamped to: beyond it the lights are off or the camera is blinded.
const GAIN_RANGE: (f32, f32) = (0.25, 4.0);
/// Largest image side: column indices stay exact in `f32` and `i32` arithmetic.
pub const MAX_SIDE_PX: u32 = 1 << 16;
/// Most training frames: their full-resolution sum of grey levels stays within `u32`.
pub const MAX_TRAINING_FRAMES: u32 = 1 << 16;
/// One grey level in the full-resolution background's fixed point.
const FIXED_POINT_ONE: f32 = 256.0;

/// How the illumination gain may vary across the image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum GainField {
    /// One gain for the whole image.
    Uniform,
    /// A plane in pixel coordinates: a lighting gradient.
    #[default]
    Plane,
}

/// Parameters of [`FastBackground`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FastBackgroundOptions {
    /// Grid step, pixels, at least 1.
    pub step_px: u32,
    /// Learning rate of background cells per frame, in `(0, 1]`.
    pub learning_rate: f32,
    /// Threshold in standard deviations, positive.
    pub k_sigma: f32,
    /// Floor of the threshold, grey levels, non-negative.
    pub min_contrast_gray: f32,
    /// Training frames, 1 to [`MAX_TRAINING_FRAMES`].
    pub training_frames: u32,
    /// How the gain varies across the image.
    pub gain_field: GainField,
    /// Full-resolution background rows updated per frame, at least 1.
    pub stripe_rows: u32,
}

impl Default for FastBackgroundOptions {
    fn default() -> Self {
        Self {
            step_px: DEFAULT_STEP_PX,
            learning_rate: DEFAULT_LEARNING_RATE,
            k_sigma: DEFAULT_K_SIGMA,
            min_contrast_gray: DEFAULT_MIN_CONTRAST_GRAY,
            training_frames: DEFAULT_TRAINING_FRAMES,
            gain_field: GainField::Plane,
            stripe_rows: DEFAULT_STRIPE_ROWS,
        }
    }
}

/// Errors of building the model and of feeding it frames.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BackgroundError {
    /// The image has a zero side or a side beyond [`MAX_SIDE_PX`].
    #[error("a {width_px}×{height_px} image cannot be modelled (each side 1 to {max_side_px} px)")]
    BadSize {
        width_px: u32,
        height_px: u32,
        max_side_px: u32,
    },
    /// The grid step is 0.
    #[error("the grid step must be at least 1 px")]
    ZeroStep,
    /// An option is outside its range.
    #[error("option {name} = {value} is outside its range {range}")]
    BadOption {
        name: &'static str,
        value: f64,
        range: &'static str,
    },
    /// The cell mask does not have one entry per cell.
    #[error(
        "the cell mask has {actual_len} entries, the {cols}×{rows} grid (step {step_px} px) has {expected_len}"
    )]
    CellMaskLength {
        cols: u32,
        rows: u32,
        step_px: u32,
        expected_len: usize,
        actual_len: usize,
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
    /// Full-resolution membership needs the training to be over.
    #[error("the background is still training ({frames_seen} of {training_frames} frames seen)")]
    NotTrained {
        frames_seen: u64,
        training_frames: u32,
    },
}

/// A rectangle of pixels: columns `x_px .. x_px + width_px`, rows `y_px .. y_px + height_px`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PixelRect {
    /// Left column.
    pub x_px: u32,
    /// Top row.
    pub y_px: u32,
    /// Width; 0 is empty.
    pub width_px: u32,
    /// Height; 0 is empty.
    pub height_px: u32,
}

impl PixelRect {
    /// One past the right column (saturating).
    pub fn x_end_px(&self) -> u32 {
        self.x_px.saturating_add(self.width_px)
    }

    /// One past the bottom row (saturating).
    pub fn y_end_px(&self) -> u32 {
        self.y_px.saturating_add(self.height_px)
    }

    /// Whether the rectangle holds no pixel.
    pub fn is_empty(&self) -> bool {
        self.width_px == 0 || self.height_px == 0
    }

    /// The part inside a `width_px × height_px` image.
    pub fn clamped(&self, width_px: u32, height_px: u32) -> PixelRect {
        let x_px = self.x_px.min(width_px);
        let y_px = self.y_px.min(height_px);
        PixelRect {
            x_px,
            y_px,
            width_px: self.x_end_px().min(width_px) - x_px,
            height_px: self.y_end_px().min(height_px) - y_px,
        }
    }
}

/// The illumination gain field `g(x, y) = offset + per_x_px·x + per_y_px·y` (pixels).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GainPlane {
    /// Gain at pixel (0, 0).
    pub offset: f32,
    /// Change of gain per pixel to the right.
    pub per_x_px: f32,
    /// Change of gain per pixel down.
    pub per_y_px: f32,
}

impl GainPlane {
    /// Gain 1 everywhere.
    pub const UNITY: GainPlane = GainPlane {
        offset: 1.0,
        per_x_px: 0.0,
        per_y_px: 0.0,
    };

    /// The gain at a pixel.
    pub fn at(&self, x_px: f32, y_px: f32) -> f32 {
        self.offset + self.per_x_px * x_px + self.per_y_px * y_px
    }
}

/// The coarse pass's result: foreground per grid cell, and the gain it used.
#[derive(Debug, Clone, PartialEq)]
pub struct CoarseMask {
    step_px: u32,
    cells: Mask,
    gain: GainPlane,
    trained: bool,
}

impl CoarseMask {
    /// Grid step, pixels.
    pub fn step_px(&self) -> u32 {
        self.step_px
    }

    /// Foreground per grid cell (`cols × rows` cells, [`FastBackground::grid_size`]), row-major.
    pub fn cells(&self) -> &Mask {
        &self.cells
    }

    /// The gain field of the frame (unity during training).
    pub fn gain(&self) -> GainPlane {
        self.gain
    }

    /// Whether the model was trained when the frame was tested (no foreground before).
    pub fn is_trained(&self) -> bool {
        self.trained
    }

    /// The pixels cell `(cx, cy)` stands for (empty outside the grid).
    pub fn cell_rect(&self, cx: u32, cy: u32) -> PixelRect {
        if cx as usize >= self.cells.width() || cy as usize >= self.cells.height() {
            return PixelRect::default();
        }
        PixelRect {
            x_px: cx * self.step_px,
            y_px: cy * self.step_px,
            width_px: self.step_px,
            height_px: self.step_px,
        }
    }
}

/// Full-resolution membership in a rectangle: row-major values in `0..=1`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SoftMembership {
    /// The rectangle, clamped into the image.
    pub rect: PixelRect,
    /// Membership per pixel of `rect`, row-major.
    pub values: Vec<f32>,
    /// The object's grey level the edge memberships are relative to; 0 when nothing was found.
    pub object_gray: f32,
}

impl SoftMembership {
    /// Sum of the memberships: the object's area in pixels.
    pub fn mass(&self) -> f64 {
        self.values.iter().map(|&m| f64::from(m)).sum()
    }

    /// The membership-weighted centroid `[x, y]` in pixels (centres at integers); `None` if empty.
    pub fn centroid_px(&self) -> Option<[f64; 2]> {
        let width = self.rect.width_px as usize;
        if width == 0 {
            return None;
        }
        let (mut mass, mut sum_x, mut sum_y) = (0.0, 0.0, 0.0);
        for (i, &m) in self.values.iter().enumerate() {
            let m = f64::from(m);
            mass += m;
            sum_x += m * (i % width) as f64;
            sum_y += m * (i / width) as f64;
        }
        (mass > 0.0).then(|| {
            [
                f64::from(self.rect.x_px) + sum_x / mass,
                f64::from(self.rect.y_px) + sum_y / mass,
            ]
        })
    }
}

/// The grid geometry: where each cell samples the frame.
#[derive(Debug, Clone)]
struct CellGrid {
    step_px: u32,
    cols: usize,
    rows: usize,
    sample_x_px: Vec<usize>,
    sample_y_px: Vec<usize>,
}

impl CellGrid {
    fn new(width_px: u32, height_px: u32, step_px: u32) -> Self {
        let samples = |side_px: u32| -> Vec<usize> {
            (0..side_px.div_ceil(step_px))
                // c·step ≤ side − 1, so only the half step can overflow.
                .map(|c| (c * step_px).saturating_add(step_px / 2).min(side_px - 1) as usize)
                .collect()
        };
        let sample_x_px = samples(width_px);
        let sample_y_px = samples(height_px);
        Self {
            step_px,
            cols: sample_x_px.len(),
            rows: sample_y_px.len(),
            sample_x_px,
            sample_y_px,
        }
    }

    fn len(&self) -> usize {
        self.cols * self.rows
    }

    /// The cells (column range, row range) whose pixels meet a clamped rectangle.
    fn cells_of(&self, rect: &PixelRect) -> (std::ops::Range<usize>, std::ops::Range<usize>) {
        if rect.is_empty() {
            return (0..0, 0..0);
        }
        let step = self.step_px as usize;
        let cols = rect.x_px as usize / step..(rect.x_end_px() as usize).div_ceil(step);
        let rows = rect.y_px as usize / step..(rect.y_end_px() as usize).div_ceil(step);
        (
            cols.start..cols.end.min(self.cols),
            rows.start..rows.end.min(self.rows),
        )
    }
}

/// The gain samples of one tile, gathered row by row. The ratios are non-negative and finite,
/// so their bit patterns sort as the values do, and integers sort faster.
#[derive(Debug, Clone, Default)]
struct TileSamples {
    ratio_bits: Vec<u32>,
    sum_x_px: f64,
    sum_y_px: f64,
}

impl TileSamples {
    fn clear(&mut self) {
        self.ratio_bits.clear();
        self.sum_x_px = 0.0;
        self.sum_y_px = 0.0;
    }
}

/// A tile's median gain at the mean position of its samples.
#[derive(Debug, Clone, Copy)]
struct TileGain {
    x_px: f64,
    y_px: f64,
    gain: f64,
}

/// The full-resolution background, 8.8 fixed point, and its stripe schedule.
#[derive(Debug, Clone)]
struct FullBackground {
    fixed: Vec<u16>,
    training_sum: Vec<u32>,
    next_row: usize,
    visit_rate: f32,
}

/// The fast background model of a fixed-size greyscale video.
#[derive(Debug, Clone)]
pub struct FastBackground {
    options: FastBackgroundOptions,
    width_px: u32,
    height_px: u32,
    grid: CellGrid,
    frames_seen: u64,
    modelled: Vec<bool>,
    mean_gray: Vec<f32>,
    variance_gray2: Vec<f32>,
    /// Cells inside this frame's `keep_foreground` boxes; all `false` between frames.
    frozen: Vec<bool>,
    mask: CoarseMask,
    full: FullBackground,
    row_samples: Vec<f32>,
    tile_samples: Vec<TileSamples>,
    tiles: Vec<TileGain>,
}

impl FastBackground {
    /// An untrained model of `width_px × height_px` frames; `cell_mask`, one entry per cell
    /// (row-major, [`FastBackground::grid_size`]), limits the model to the `true` cells.
    pub fn new(
        width_px: u32,
        height_px: u32,
        options: FastBackgroundOptions,
        cell_mask: Option<Vec<bool>>,
    ) -> Result<Self, BackgroundError> {
        check_options(&options)?;
        let sides = 1..=MAX_SIDE_PX;
        if !sides.contains(&width_px) || !sides.contains(&height_px) {
            return Err(BackgroundError::BadSize {
                width_px,
                height_px,
                max_side_px: MAX_SIDE_PX,
            });
        }
        // At most 2³²: addressable on the 64-bit targets the lab runs on.
        let pixels = width_px as usize * height_px as usize;
        let grid = CellGrid::new(width_px, height_px, options.step_px);
        let cells = grid.len();
        let modelled = match cell_mask {
            None => vec![true; cells],
            Some(mask) if mask.len() == cells => mask,
            Some(mask) => {
                return Err(BackgroundError::CellMaskLength {
                    cols: u32::try_from(grid.cols).unwrap_or(u32::MAX),
                    rows: u32::try_from(grid.rows).unwrap_or(u32::MAX),
                    step_px: options.step_px,
                    expected_len: cells,
                    actual_len: mask.len(),
                });
            }
        };
        let frames_per_visit = height_px.div_ceil(options.stripe_rows);
        let visit_rate = 1.0 - (1.0 - options.learning_rate).powf(frames_per_visit as f32);
        Ok(Self {
            options,
            width_px,
            height_px,
            frames_seen: 0,
            modelled,
            mean_gray: vec![0.0; cells],
            variance_gray2: vec![0.0; cells],
            frozen: vec![false; cells],
            mask: CoarseMask {
                step_px: options.step_px,
                cells: Mask::new(grid.cols, grid.rows).map_err(|_| BackgroundError::BadSize {
                    width_px,
                    height_px,
                    max_side_px: MAX_SIDE_PX,
                })?,
                gain: GainPlane::UNITY,
                trained: false,
            },
            full: FullBackground {
                fixed: vec![0; pixels],
                training_sum: vec![0; pixels],
                next_row: 0,
                visit_rate,
            },
            row_samples: vec![0.0; grid.cols],
            tile_samples: Vec::new(),
            tiles: Vec::new(),
            grid,
        })
    }

    /// The grid's `(cols, rows)`: a cell mask has `cols·rows` entries.
    pub fn grid_size(&self) -> (u32, u32) {
        (
            self.width_px.div_ceil(self.grid.step_px),
            self.height_px.div_ceil(self.grid.step_px),
        )
    }

    /// The options the model was built with.
    pub fn options(&self) -> &FastBackgroundOptions {
        &self.options
    }

    /// Whether the training frames are over.
    pub fn is_trained(&self) -> bool {
        self.frames_seen >= u64::from(self.options.training_frames)
    }

    /// Frames fed so far.
    pub fn frames_seen(&self) -> u64 {
        self.frames_seen
    }

    /// The last frame's coarse mask.
    pub fn mask(&self) -> &CoarseMask {
        &self.mask
    }

    /// Updates the model with `frame` and returns its coarse mask. Cells meeting a
    /// `keep_foreground` box (the boxes of current detections) are tested but do not learn, and
    /// the full-resolution background is not updated inside the boxes.
    pub fn apply(
        &mut self,
        frame: &GrayImage,
        keep_foreground: &[PixelRect],
    ) -> Result<&CoarseMask, BackgroundError> {
        self.check_frame(frame)?;
        self.frames_seen += 1;
        if self.frames_seen <= u64::from(self.options.training_frames) {
            self.train(frame);
            return Ok(&self.mask);
        }
        let boxes: Vec<PixelRect> = keep_foreground
            .iter()
            .map(|r| r.clamped(self.width_px, self.height_px))
            .filter(|r| !r.is_empty())
            .collect();
        self.set_frozen(&boxes, true);
        let gain = self.estimate_gain(frame);
        self.test_and_learn(frame, gain);
        self.set_frozen(&boxes, false);
        self.mask.gain = gain;
        self.mask.trained = true;
        self.update_stripe(frame, &boxes);
        Ok(&self.mask)
    }

    /// Full-resolution soft membership of `frame` (the one last given to [`Self::apply`]) in
    /// `rect`, written into `out`; see the module doc.
    pub fn foreground_in(
        &self,
        frame: &GrayImage,
        rect: PixelRect,
        out: &mut SoftMembership,
    ) -> Result<(), BackgroundError> {
        self.check_frame(frame)?;
        if !self.is_trained() {
            return Err(BackgroundError::NotTrained {
                frames_seen: self.frames_seen,
                training_frames: self.options.training_frames,
            });
        }
        let rect = rect.clamped(self.width_px, self.height_px);
        out.rect = rect;
        out.values.clear();
        out.object_gray = 0.0;
        let (w, h) = (rect.width_px as usize, rect.height_px as usize);
        if w == 0 || h == 0 {
            return Ok(());
        }
        let (pixels, backgrounds) = self.patch(frame, &rect);
        let min_contrast = self.options.min_contrast_gray;
        let core: Vec<u8> = pixels
            .iter()
            .zip(&backgrounds)
            .map(|(x, b)| u8::from((x - b).abs() > min_contrast))
            .collect();
        let core_around = neighbourhood_counts(&core, w, h);
        let interior: Vec<bool> = core_around.iter().map(|&n| n == NEIGHBOURHOOD).collect();
        let is_core: Vec<bool> = core.iter().map(|&c| c == 1).collect();
        let Some(object_gray) = object_gray(&pixels, &is_core, &interior) else {
            out.values.resize(w * h, 0.0);
            return Ok(());
        };
        out.object_gray = object_gray;
        let differences: Vec<f32> = pixels
            .iter()
            .zip(&backgrounds)
            .map(|(x, b)| x - b)
            .collect();
        let memberships = (0..w * h).map(|i| {
            if interior[i] {
                return 1.0;
            }
            if core_around[i] == 0 {
                return 0.0;
            }
            let contrast = object_gray - backgrounds[i];
            let d = differences[i];
            if d * contrast > 0.0 && contrast.abs() > min_contrast {
                // The object's own tone: the exact coverage fraction.
                (d / contrast).clamp(0.0, 1.0)
            } else {
                // Another tone of the body (darker sides of a light roof, say).
                edge_membership(&differences, &is_core, w, h, i)
            }
        });
        out.values.extend(memberships);
        Ok(())
    }

    /// The frame's pixels and the gain-scaled full-resolution background in a clamped rectangle.
    fn patch(&self, frame: &GrayImage, rect: &PixelRect) -> (Vec<f32>, Vec<f32>) {
        let gain = self.mask.gain;
        let width = self.width_px as usize;
        let raw = frame.as_raw();
        let mut pixels = Vec::new();
        let mut backgrounds = Vec::new();
        for y in rect.y_px..rect.y_end_px() {
            let start = y as usize * width + rect.x_px as usize;
            let end = start + rect.width_px as usize;
            let (Some(row), Some(background)) =
                (raw.get(start..end), self.full.fixed.get(start..end))
            else {
                continue;
            };
            pixels.extend(row.iter().map(|&v| f32::from(v)));
            backgrounds.extend(
                background
                    .iter()
                    .zip(rect.x_px..)
                    .map(|(&b, x)| gain.at(x as f32, y as f32) * f32::from(b) / FIXED_POINT_ONE),
            );
        }
        (pixels, backgrounds)
    }

    fn check_frame(&self, frame: &GrayImage) -> Result<(), BackgroundError> {
        if frame.width() != self.width_px || frame.height() != self.height_px {
            return Err(BackgroundError::FrameSize {
                width_px: self.width_px,
                height_px: self.height_px,
                actual_width_px: frame.width(),
                actual_height_px: frame.height(),
            });
        }
        Ok(())
    }

    /// One training frame: Welford's running mean and variance per cell, the full-resolution
    /// sum; the mean image at the last one.
    fn train(&mut self, frame: &GrayImage) {
        let n = self.frames_seen as f32;
        let raw = frame.as_raw();
        let width = self.width_px as usize;
        for (cy, &y) in self.grid.sample_y_px.iter().enumerate() {
            let row = &raw[y * width..(y + 1) * width];
            let cells = cy * self.grid.cols..(cy + 1) * self.grid.cols;
            for ((&x, mean), variance) in self
                .grid
                .sample_x_px
                .iter()
                .zip(&mut self.mean_gray[cells.clone()])
                .zip(&mut self.variance_gray2[cells])
            {
                let x = f32::from(row[x]);
                let old_mean = *mean;
                *mean += (x - old_mean) / n;
                *variance += ((x - old_mean) * (x - *mean) - *variance) / n;
            }
        }
        for (sum, &x) in self.full.training_sum.iter_mut().zip(raw) {
            *sum += u32::from(x);
        }
        if self.frames_seen == u64::from(self.options.training_frames) {
            let frames = u64::from(self.options.training_frames);
            for (fixed, &sum) in self.full.fixed.iter_mut().zip(&self.full.training_sum) {
                let mean = (u64::from(sum) * 256 + frames / 2) / frames;
                *fixed = u16::try_from(mean).unwrap_or(u16::MAX);
            }
            self.full.training_sum = Vec::new();
        }
    }

    fn set_frozen(&mut self, boxes: &[PixelRect], frozen: bool) {
        for rect in boxes {
            let (cols, rows) = self.grid.cells_of(rect);
            for cy in rows {
                let row = cy * self.grid.cols;
                self.frozen[row + cols.start..row + cols.end].fill(frozen);
            }
        }
    }

    /// The gain field of this frame, from tile medians of `x/μ` (module doc). The sampled
    /// cells are visited row by row, in memory order.
    fn estimate_gain(&mut self, frame: &GrayImage) -> GainPlane {
        let raw = frame.as_raw();
        let width = self.width_px as usize;
        let (cols, rows) = (self.grid.cols, self.grid.rows);
        let tiles_x = cols.div_ceil(GAIN_TILE_CELLS);
        let offset = GAIN_SAMPLE_STRIDE_CELLS / 2;
        self.tiles.clear();
        self.tile_samples.resize_with(tiles_x, TileSamples::default);
        for tile_y in (0..rows).step_by(GAIN_TILE_CELLS) {
            self.tile_samples.iter_mut().for_each(TileSamples::clear);
            let tile_rows = tile_y + offset..(tile_y + GAIN_TILE_CELLS).min(rows);
            for cy in tile_rows.step_by(GAIN_SAMPLE_STRIDE_CELLS) {
                let y = self.grid.sample_y_px[cy];
                let row = &raw[y * width..(y + 1) * width];
                for cx in (offset..cols).step_by(GAIN_SAMPLE_STRIDE_CELLS) {
                    let cell = cy * cols + cx;
                    let mean = self.mean_gray[cell];
                    let usable = self.modelled[cell]
                        && !self.mask.cells.as_slice()[cell]
                        && !self.frozen[cell]
                        && mean >= MIN_GAIN_MEAN_GRAY;
                    if usable {
                        let x = self.grid.sample_x_px[cx];
                        let tile = &mut self.tile_samples[cx / GAIN_TILE_CELLS];
                        tile.ratio_bits.push((f32::from(row[x]) / mean).to_bits());
                        tile.sum_x_px += x as f64;
                        tile.sum_y_px += y as f64;
                    }
                }
            }
            for tile in &mut self.tile_samples {
                let count = tile.ratio_bits.len();
                if count >= MIN_TILE_SAMPLES
                    && let Some(gain) = median_of_bits(&mut tile.ratio_bits)
                {
                    self.tiles.push(TileGain {
                        x_px: tile.sum_x_px / count as f64,
                        y_px: tile.sum_y_px / count as f64,
                        gain: f64::from(gain),
                    });
                }
            }
        }
        let fitted = match self.options.gain_field {
            GainField::Uniform => uniform_gain(&self.tiles),
            GainField::Plane => fit_gain_plane(&mut self.tiles),
        };
        fitted.unwrap_or(self.mask.gain)
    }

    /// The test of every modelled cell and the selective update of the background ones.
    fn test_and_learn(&mut self, frame: &GrayImage, gain: GainPlane) {
        let raw = frame.as_raw();
        let width = self.width_px as usize;
        let cols = self.grid.cols;
        let k2 = self.options.k_sigma * self.options.k_sigma;
        let min_contrast2 = self.options.min_contrast_gray * self.options.min_contrast_gray;
        let rate = self.options.learning_rate;
        let gain_x: Vec<f32> = self
            .grid
            .sample_x_px
            .iter()
            .map(|&x| gain.per_x_px * x as f32)
            .collect();
        for (cy, &y) in self.grid.sample_y_px.iter().enumerate() {
            let row = &raw[y * width..(y + 1) * width];
            for (sample, &x) in self.row_samples.iter_mut().zip(&self.grid.sample_x_px) {
                *sample = f32::from(row[x]);
            }
            let gain_row = gain.offset + gain.per_y_px * y as f32;
            let cells = cy * cols..(cy + 1) * cols;
            let means = &mut self.mean_gray[cells.clone()];
            let variances = &mut self.variance_gray2[cells.clone()];
            let modelled = &self.modelled[cells.clone()];
            let frozen = &self.frozen[cells.clone()];
            let foreground = &mut self.mask.cells.as_mut_slice()[cells];
            let samples = &self.row_samples[..cols];
            let gain_x = &gain_x[..cols];
            // Equal lengths let the compiler drop the bounds checks and vectorise.
            for i in 0..cols {
                let (x, mean, variance) = (samples[i], means[i], variances[i]);
                let g = (gain_row + gain_x[i]).clamp(GAIN_RANGE.0, GAIN_RANGE.1);
                let d = x - g * mean;
                let threshold2 = (k2 * g * g * variance).max(min_contrast2);
                let is_foreground = modelled[i] & (d * d > threshold2);
                let learns = modelled[i] & !is_foreground & !frozen[i];
                let a = if learns { rate } else { 0.0 };
                let d_normalised = d / g;
                means[i] = mean + a * d_normalised;
                variances[i] = variance + a * (d_normalised * d_normalised - variance);
                foreground[i] = is_foreground;
            }
        }
    }

    /// Updates this frame's stripe of the full-resolution background.
    fn update_stripe(&mut self, frame: &GrayImage, boxes: &[PixelRect]) {
        let raw = frame.as_raw();
        let (width, height) = (self.width_px as usize, self.height_px as usize);
        let rate = self.full.visit_rate;
        let gain = self.mask.gain;
        let mut blocked = vec![false; width];
        for _ in 0..self.options.stripe_rows.min(self.height_px) {
            let y = self.full.next_row;
            self.full.next_row = (y + 1) % height;
            self.blocked_pixels(y, boxes, &mut blocked);
            let start = y * width;
            let gain_row = gain.offset + gain.per_y_px * y as f32;
            let row = &raw[start..start + width];
            let fixed = &mut self.full.fixed[start..start + width];
            let blocked = &blocked[..width];
            // Equal lengths drop the bounds checks; the i32 column converts to f32 in vector
            // registers (exact: the width is at most MAX_SIDE_PX).
            for i in 0..width {
                let column = i as i32 as f32;
                let g = (gain_row + gain.per_x_px * column).clamp(GAIN_RANGE.0, GAIN_RANGE.1);
                let background = f32::from(fixed[i]);
                let target = f32::from(row[i]) * FIXED_POINT_ONE / g;
                let updated = background + rate * (target - background);
                let updated = round_to_u16(updated);
                fixed[i] = if blocked[i] { fixed[i] } else { updated };
            }
        }
    }

    /// Marks the pixels of row `y` that must not learn: inside a box, or in the 3×3 cells
    /// around a foreground cell.
    fn blocked_pixels(&self, y: usize, boxes: &[PixelRect], blocked: &mut [bool]) {
        let step = self.grid.step_px as usize;
        let (cols, rows) = (self.grid.cols, self.grid.rows);
        let cy = (y / step).min(rows - 1);
        let mut near_rows = vec![false; cols];
        for r in cy.saturating_sub(1)..(cy + 2).min(rows) {
            let foreground = &self.mask.cells.as_slice()[r * cols..(r + 1) * cols];
            near_rows
                .iter_mut()
                .zip(foreground)
                .for_each(|(n, &f)| *n |= f);
        }
        for (cx, pixels) in blocked.chunks_mut(step).enumerate() {
            let near = cx.saturating_sub(1)..(cx + 2).min(cols);
            pixels.fill(near_rows.get(near).is_some_and(|n| n.contains(&true)));
        }
        for rect in boxes {
            if (rect.y_px as usize..rect.y_end_px() as usize).contains(&y) {
                blocked[rect.x_px as usize..rect.x_end_px() as usize].fill(true);
            }
        }
    }
}

/// `2²³`: adding it to a float in `[0, 2²³)` leaves the value rounded to an integer in the low
/// mantissa bits.
const ROUNDING_MAGIC: f32 = 8_388_608.0;

/// Rounds to the nearest integer (ties to even), saturating into `0..=u16::MAX`, in bit
/// operations the compiler vectorises (`as` from a float is a saturating scalar conversion).
fn round_to_u16(value: f32) -> u16 {
    let clamped = value.clamp(0.0, f32::from(u16::MAX));
    let bits = (clamped + ROUNDING_MAGIC).to_bits() - ROUNDING_MAGIC.to_bits();
    // `bits` is at most u16::MAX: the truncation keeps it whole.
    bits as u16
}

/// Pixels in a 3×3 neighbourhood.
const NEIGHBOURHOOD: u8 = 9;

/// For each pixel of a `w × h` patch of 0/1 values, the sum over its 3×3 neighbourhood within
/// the patch: only pixels off the patch border can reach [`NEIGHBOURHOOD`].
fn neighbourhood_counts(values: &[u8], w: usize, h: usize) -> Vec<u8> {
    let mut row_sums = vec![0u8; w * h];
    for (sums, row) in row_sums.chunks_exact_mut(w).zip(values.chunks_exact(w)) {
        for (x, sum) in sums.iter_mut().enumerate() {
            *sum = row[x.saturating_sub(1)..(x + 2).min(w)].iter().sum();
        }
    }
    let mut counts = vec![0u8; w * h];
    for (y, row) in counts.chunks_exact_mut(w).enumerate() {
        for r in y.saturating_sub(1)..(y + 2).min(h) {
            let above = &row_sums[r * w..(r + 1) * w];
            row.iter_mut().zip(above).for_each(|(c, &s)| *c += s);
        }
    }
    counts
}

/// Membership of a pixel on the object's edge: its difference from the background over that of
/// the strongest core neighbour of the same sign, the face it is a mix with. A body of several
/// tones (a light roof, darker sides, one of them darker than the plate) keeps every face's edge;
/// a core pixel without a stronger neighbour counts whole.
fn edge_membership(differences: &[f32], core: &[bool], w: usize, h: usize, i: usize) -> f32 {
    let (x, y) = (i % w, i / w);
    let d = differences[i];
    let mut strongest = 0.0_f32;
    for ny in y.saturating_sub(1)..(y + 2).min(h) {
        for nx in x.saturating_sub(1)..(x + 2).min(w) {
            let j = ny * w + nx;
            let dj = differences[j];
            if j != i && core[j] && dj * d > 0.0 && dj.abs() > strongest.abs() {
                strongest = dj;
            }
        }
    }
    if strongest.abs() > d.abs() {
        (d / strongest).clamp(0.0, 1.0)
    } else {
        f32::from(u8::from(core[i]))
    }
}

/// The object's grey: the median of the frame over the interior, else over the core.
fn object_gray(pixels: &[f32], core: &[bool], interior: &[bool]) -> Option<f32> {
    let select = |set: &[bool]| -> Vec<f32> {
        pixels
            .iter()
            .zip(set)
            .filter(|&(_, &s)| s)
            .map(|(&x, _)| x)
            .collect()
    };
    let mut values = select(interior);
    if values.is_empty() {
        values = select(core);
    }
    median(&mut values)
}

/// The median (the mean of the middle two of an even count); reorders `values`.
fn median(values: &mut [f32]) -> Option<f32> {
    if values.is_empty() {
        return None;
    }
    let (len, middle) = (values.len(), values.len() / 2);
    let (below, &mut upper, _) = values.select_nth_unstable_by(middle, f32::total_cmp);
    if len % 2 == 1 {
        return Some(upper);
    }
    let lower = below
        .iter()
        .copied()
        .max_by(f32::total_cmp)
        .unwrap_or(upper);
    Some(0.5 * (lower + upper))
}

/// The median of non-negative finite `f32`s given as bit patterns; reorders `bits`.
fn median_of_bits(bits: &mut [u32]) -> Option<f32> {
    bits.sort_unstable();
    let len = bits.len();
    let upper = f32::from_bits(*bits.get(len / 2)?);
    if len % 2 == 1 {
        return Some(upper);
    }
    let lower = f32::from_bits(*bits.get(len / 2 - 1)?);
    Some(0.5 * (lower + upper))
}

fn clamp_gain(gain: f64) -> f32 {
    (gain as f32).clamp(GAIN_RANGE.0, GAIN_RANGE.1)
}

/// The median of the tile gains as a uniform field.
fn uniform_gain(tiles: &[TileGain]) -> Option<GainPlane> {
    let mut gains: Vec<f32> = tiles.iter().map(|t| t.gain as f32).collect();
    median(&mut gains).map(|g| GainPlane {
        offset: clamp_gain(f64::from(g)),
        per_x_px: 0.0,
        per_y_px: 0.0,
    })
}

/// The least-squares plane through the tile gains, refitted without the outliers of the first
/// fit; the uniform median when the tiles do not determine a plane.
fn fit_gain_plane(tiles: &mut Vec<TileGain>) -> Option<GainPlane> {
    let Some(first) = least_squares_plane(tiles) else {
        return uniform_gain(tiles);
    };
    let mut deviations: Vec<f32> = tiles
        .iter()
        .map(|t| (t.gain - first.at(t.x_px, t.y_px)).abs() as f32)
        .collect();
    let mad = median(&mut deviations).map_or(0.0, f64::from);
    let limit = (GAIN_OUTLIER_MADS * MAD_TO_SIGMA * mad).max(GAIN_OUTLIER_FLOOR);
    tiles.retain(|t| (t.gain - first.at(t.x_px, t.y_px)).abs() <= limit);
    let plane = least_squares_plane(tiles).unwrap_or(first);
    Some(GainPlane {
        offset: clamp_gain(plane.offset),
        per_x_px: plane.per_x_px as f32,
        per_y_px: plane.per_y_px as f32,
    })
}

/// A plane in `f64`, for fitting.
#[derive(Debug, Clone, Copy)]
struct Plane64 {
    offset: f64,
    per_x_px: f64,
    per_y_px: f64,
}

impl Plane64 {
    fn at(&self, x_px: f64, y_px: f64) -> f64 {
        self.offset + self.per_x_px * x_px + self.per_y_px * y_px
    }
}

/// Smallest determinant (of the centred normal equations, relative to their scale) of a plane fit.
const PLANE_CONDITION_FLOOR: f64 = 1e-9;

/// The least-squares plane through the tile gains, in coordinates centred on their mean.
fn least_squares_plane(tiles: &[TileGain]) -> Option<Plane64> {
    const MIN_TILES_FOR_PLANE: usize = 3;
    if tiles.len() < MIN_TILES_FOR_PLANE {
        return None;
    }
    let n = tiles.len() as f64;
    let mean_x = tiles.iter().map(|t| t.x_px).sum::<f64>() / n;
    let mean_y = tiles.iter().map(|t| t.y_px).sum::<f64>() / n;
    let mean_g = tiles.iter().map(|t| t.gain).sum::<f64>() / n;
    let (mut sxx, mut sxy, mut syy, mut sxg, mut syg) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for t in tiles {
        let (dx, dy, dg) = (t.x_px - mean_x, t.y_px - mean_y, t.gain - mean_g);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
        sxg += dx * dg;
        syg += dy * dg;
    }
    let determinant = sxx * syy - sxy * sxy;
    if determinant <= PLANE_CONDITION_FLOOR * (sxx * syy).max(f64::MIN_POSITIVE) {
        return None;
    }
    let per_x_px = (syy * sxg - sxy * syg) / determinant;
    let per_y_px = (sxx * syg - sxy * sxg) / determinant;
    Some(Plane64 {
        offset: mean_g - per_x_px * mean_x - per_y_px * mean_y,
        per_x_px,
        per_y_px,
    })
}

fn check_options(options: &FastBackgroundOptions) -> Result<(), BackgroundError> {
    let bad = |name, value: f64, range| Err(BackgroundError::BadOption { name, value, range });
    if options.step_px == 0 {
        return Err(BackgroundError::ZeroStep);
    }
    let rate = options.learning_rate;
    if !(rate > 0.0 && rate <= 1.0) {
        return bad("learning_rate", f64::from(rate), "(0, 1]");
    }
    if !(options.k_sigma.is_finite() && options.k_sigma > 0.0) {
        return bad("k_sigma", f64::from(options.k_sigma), "positive and finite");
    }
    let contrast = options.min_contrast_gray;
    if !(contrast.is_finite() && contrast >= 0.0) {
        return bad(
            "min_contrast_gray",
            f64::from(contrast),
            "0 or more, finite",
        );
    }
    if !(1..=MAX_TRAINING_FRAMES).contains(&options.training_frames) {
        return bad(
            "training_frames",
            f64::from(options.training_frames),
            "1 to 65536",
        );
    }
    if options.stripe_rows == 0 {
        return bad("stripe_rows", 0.0, "1 or more");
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

    const WIDTH: u32 = 160;
    const HEIGHT: u32 = 120;
    /// Half-width of the uniform sensor noise of the synthetic frames, grey levels.
    const NOISE_GRAY: f64 = 3.0;

    /// A static texture, 70..=130 grey, that changes from pixel to pixel.
    fn texture(x: u32, y: u32) -> f64 {
        70.0 + f64::from((x * 37 + y * 91 + (x * y) % 7) % 61)
    }

    /// Renders `texture` scaled by `gain(x, y)` with noise, and `objects` (rectangle, grey) on top.
    fn render(
        rng: &mut ChaCha8Rng,
        gain: impl Fn(u32, u32) -> f64,
        objects: &[(PixelRect, u8)],
    ) -> GrayImage {
        GrayImage::from_fn(WIDTH, HEIGHT, |x, y| {
            let object = objects.iter().find(|(r, _)| {
                (r.x_px..r.x_end_px()).contains(&x) && (r.y_px..r.y_end_px()).contains(&y)
            });
            let value = match object {
                Some(&(_, grey)) => f64::from(grey),
                None => texture(x, y) * gain(x, y),
            };
            let noise = NOISE_GRAY * (2.0 * rng.random::<f64>() - 1.0);
            Luma([(value + noise).round().clamp(0.0, 255.0) as u8])
        })
    }

    fn unity(_: u32, _: u32) -> f64 {
        1.0
    }

    fn trained(options: FastBackgroundOptions, rng: &mut ChaCha8Rng) -> FastBackground {
        let mut model = FastBackground::new(WIDTH, HEIGHT, options, None).unwrap();
        for _ in 0..options.training_frames {
            let mask = model.apply(&render(rng, unity, &[]), &[]).unwrap();
            assert!(!mask.is_trained() && mask.cells().count_set() == 0);
        }
        assert!(model.is_trained());
        model
    }

    /// The cells whose sample pixel lies in one of the rectangles.
    fn expected_cells(model: &FastBackground, rects: &[PixelRect]) -> Vec<bool> {
        let grid = &model.grid;
        (0..grid.len())
            .map(|i| {
                let (x, y) = (
                    grid.sample_x_px[i % grid.cols],
                    grid.sample_y_px[i / grid.cols],
                );
                rects.iter().any(|r| {
                    (r.x_px as usize..r.x_end_px() as usize).contains(&x)
                        && (r.y_px as usize..r.y_end_px() as usize).contains(&y)
                })
            })
            .collect()
    }

    fn rect(x_px: u32, y_px: u32, width_px: u32, height_px: u32) -> PixelRect {
        PixelRect {
            x_px,
            y_px,
            width_px,
            height_px,
        }
    }

    #[test]
    fn static_noisy_sequence_has_no_foreground() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let options = FastBackgroundOptions {
            step_px: 2,
            ..FastBackgroundOptions::default()
        };
        let mut model = trained(options, &mut rng);
        assert_eq!(model.frames_seen(), u64::from(DEFAULT_TRAINING_FRAMES));
        for _ in 0..300 {
            let mask = model.apply(&render(&mut rng, unity, &[]), &[]).unwrap();
            assert!(mask.is_trained());
            assert_eq!(mask.cells().count_set(), 0);
            let gain = mask.gain();
            for (x, y) in [(0.0, 0.0), (160.0, 0.0), (0.0, 120.0), (160.0, 120.0)] {
                assert!((gain.at(x, y) - 1.0).abs() < 0.02, "{gain:?}");
            }
        }
    }

    #[test]
    fn moving_rectangles_are_found_at_their_cells() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut model = trained(FastBackgroundOptions::default(), &mut rng);
        for t in 0..60 {
            let dark = rect(5 + 2 * t, 20, 14, 10);
            let bright = rect(120 - t, 70 + t / 2, 11, 17);
            let frame = render(&mut rng, unity, &[(dark, 25), (bright, 235)]);
            let expected = expected_cells(&model, &[dark, bright]);
            let mask = model.apply(&frame, &[]).unwrap();
            assert_eq!(mask.cells().as_slice(), expected.as_slice(), "frame {t}");
        }
    }

    #[test]
    fn global_drift_step_and_gradient_give_no_foreground() {
        type Gain = Box<dyn Fn(u32) -> Box<dyn Fn(u32, u32) -> f64>>;
        let cases: [(&str, Gain); 4] = [
            (
                "drift +20%",
                Box::new(|t| Box::new(move |_, _| 1.0 + 0.2 * f64::from(t) / 200.0)),
            ),
            (
                "drift -20%",
                Box::new(|t| Box::new(move |_, _| 1.0 - 0.2 * f64::from(t) / 200.0)),
            ),
            (
                "step ±15%",
                Box::new(|t| Box::new(move |_, _| if t % 80 < 40 { 1.15 } else { 0.85 })),
            ),
            (
                "gradient ±15%",
                Box::new(|t| {
                    Box::new(move |x, y| {
                        let across = (f64::from(x) / f64::from(WIDTH) - 0.5)
                            + 0.5 * (f64::from(y) / f64::from(HEIGHT) - 0.5);
                        1.0 + 0.3 * across * f64::from(t) / 200.0
                    })
                }),
            ),
        ];
        for (name, gain_at) in cases {
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            let mut model = trained(FastBackgroundOptions::default(), &mut rng);
            for t in 0..=200 {
                let frame = render(&mut rng, gain_at(t), &[]);
                let mask = model.apply(&frame, &[]).unwrap();
                assert_eq!(
                    mask.cells().count_set(),
                    0,
                    "{name}: frame {t}, gain {:?}",
                    mask.gain()
                );
            }
        }
    }

    #[test]
    fn rectangle_standing_still_stays_foreground() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut model = trained(FastBackgroundOptions::default(), &mut rng);
        let standing = rect(50, 40, 30, 14);
        let expected = expected_cells(&model, &[standing]);
        for t in 0..1000 {
            let frame = render(&mut rng, unity, &[(standing, 200)]);
            let mask = model.apply(&frame, &[]).unwrap();
            assert_eq!(mask.cells().as_slice(), expected.as_slice(), "frame {t}");
        }
        // Nor was the full-resolution background absorbed: the membership is the rectangle's.
        let frame = render(&mut rng, unity, &[(standing, 200)]);
        model.apply(&frame, &[]).unwrap();
        let mut membership = SoftMembership::default();
        model
            .foreground_in(&frame, rect(40, 30, 50, 34), &mut membership)
            .unwrap();
        let [x, y] = membership.centroid_px().unwrap();
        assert!(
            (x - 64.5).abs() < 0.05 && (y - 46.5).abs() < 0.05,
            "({x}, {y})"
        );
        assert!(
            (membership.mass() - 420.0).abs() < 5.0,
            "{}",
            membership.mass()
        );
    }

    #[test]
    fn keep_foreground_boxes_do_not_learn() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let options = FastBackgroundOptions {
            learning_rate: 0.2,
            ..FastBackgroundOptions::default()
        };
        let mut model = trained(options, &mut rng);
        // A patch 12% brighter (at most 16 grey levels, below the threshold) would be learnt
        // within a few frames at rate 0.2; inside a kept box it is not, and shows at 40%.
        let patch = rect(20, 20, 24, 24);
        let keep = [rect(16, 16, 32, 32)];
        let brightened = |factor: f64| {
            move |x: u32, y: u32| {
                let inside = (patch.x_px..patch.x_end_px()).contains(&x)
                    && (patch.y_px..patch.y_end_px()).contains(&y);
                if inside { factor } else { 1.0 }
            }
        };
        for _ in 0..50 {
            let frame = render(&mut rng, brightened(1.12), &[]);
            assert_eq!(model.apply(&frame, &keep).unwrap().cells().count_set(), 0);
        }
        let frame = render(&mut rng, brightened(1.4), &[]);
        let expected = expected_cells(&model, &[patch]);
        let mask = model.apply(&frame, &keep).unwrap();
        assert_eq!(mask.cells().as_slice(), expected.as_slice());
    }

    #[test]
    fn uniform_gain_cannot_follow_the_gradient_the_plane_follows() {
        let gradient = |x: u32, _: u32| 1.0 + 0.4 * (f64::from(x) / f64::from(WIDTH) - 0.5);
        let mut counts = Vec::new();
        for gain_field in [GainField::Plane, GainField::Uniform] {
            let mut rng = ChaCha8Rng::seed_from_u64(11);
            let options = FastBackgroundOptions {
                gain_field,
                ..FastBackgroundOptions::default()
            };
            let mut model = trained(options, &mut rng);
            let frame = render(&mut rng, gradient, &[]);
            counts.push(model.apply(&frame, &[]).unwrap().cells().count_set());
        }
        assert_eq!(counts[0], 0, "the plane follows a ±20% gradient");
        assert!(
            counts[1] > 100,
            "one gain leaves the sides: {} cells",
            counts[1]
        );
    }

    #[test]
    fn rounding_to_u16_is_to_nearest_and_saturates() {
        assert_eq!(round_to_u16(-3.0), 0);
        assert_eq!(round_to_u16(0.49), 0);
        assert_eq!(round_to_u16(0.51), 1);
        assert_eq!(round_to_u16(1234.7), 1235);
        assert_eq!(round_to_u16(65534.6), 65535);
        assert_eq!(round_to_u16(1e9), u16::MAX);
    }

    #[test]
    fn rectangles_clamp_into_the_image() {
        assert_eq!(
            rect(150, 110, 40, 40).clamped(160, 120),
            rect(150, 110, 10, 10)
        );
        assert!(rect(200, 0, 5, 5).clamped(160, 120).is_empty());
        assert_eq!(rect(u32::MAX - 1, 0, 9, 1).x_end_px(), u32::MAX);
    }

    #[test]
    fn cell_mask_excludes_cells() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let options = FastBackgroundOptions::default();
        let (cols, rows) = FastBackground::new(WIDTH, HEIGHT, options, None)
            .unwrap()
            .grid_size();
        let left_half: Vec<bool> = (0..cols * rows).map(|i| i % cols < cols / 2).collect();
        let mut model = FastBackground::new(WIDTH, HEIGHT, options, Some(left_half)).unwrap();
        for _ in 0..options.training_frames {
            model.apply(&render(&mut rng, unity, &[]), &[]).unwrap();
        }
        let (left, right) = (rect(10, 10, 20, 20), rect(110, 60, 20, 20));
        let frame = render(&mut rng, unity, &[(left, 230), (right, 230)]);
        let expected = expected_cells(&model, &[left]);
        let mask = model.apply(&frame, &[]).unwrap();
        assert_eq!(mask.cells().as_slice(), expected.as_slice());
        assert_eq!(mask.cells().count_set(), 25);
    }

    /// Renders an axis-aligned rectangle with sub-pixel edges by its exact area coverage; pixel
    /// `i` covers `[i − ½, i + ½]`.
    fn coverage(low: f64, high: f64, i: u32) -> f64 {
        let (a, b) = (f64::from(i) - 0.5, f64::from(i) + 0.5);
        (high.min(b) - low.max(a)).max(0.0)
    }

    #[test]
    fn full_resolution_membership_gives_the_sub_pixel_centroid() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let mut model = trained(FastBackgroundOptions::default(), &mut rng);
        let warm_up = render(&mut rng, unity, &[]);
        model.apply(&warm_up, &[]).unwrap();
        for (x0, x1, y0, y1, grey) in [
            (40.3, 71.85, 30.6, 52.15, 225.0),
            (90.55, 101.1, 70.2, 91.7, 15.0),
            (12.9, 33.4, 88.35, 97.05, 240.0),
        ] {
            let frame = GrayImage::from_fn(WIDTH, HEIGHT, |x, y| {
                let f = coverage(x0, x1, x) * coverage(y0, y1, y);
                let value = (1.0 - f) * texture(x, y) + f * grey;
                let noise = NOISE_GRAY * (2.0 * rng.random::<f64>() - 1.0);
                Luma([(value + noise).round().clamp(0.0, 255.0) as u8])
            });
            let mask = model.apply(&frame, &[]).unwrap();
            assert!(mask.cells().count_set() > 0);
            let roi = rect(
                x0 as u32 - 6,
                y0 as u32 - 6,
                (x1 - x0) as u32 + 12,
                (y1 - y0) as u32 + 12,
            );
            let mut membership = SoftMembership::default();
            model.foreground_in(&frame, roi, &mut membership).unwrap();
            let [x, y] = membership.centroid_px().unwrap();
            let (true_x, true_y) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
            assert!(
                (x - true_x).abs() < 0.05 && (y - true_y).abs() < 0.05,
                "centroid ({x:.3}, {y:.3}), true ({true_x:.3}, {true_y:.3})"
            );
            let area = (x1 - x0) * (y1 - y0);
            assert!(
                (membership.mass() - area).abs() < 0.02 * area,
                "{} vs {area}",
                membership.mass()
            );
        }
    }

    #[test]
    fn membership_of_an_empty_region_is_zero() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut model = trained(FastBackgroundOptions::default(), &mut rng);
        let frame = render(&mut rng, unity, &[]);
        model.apply(&frame, &[]).unwrap();
        let mut membership = SoftMembership::default();
        model
            .foreground_in(&frame, rect(150, 110, 40, 40), &mut membership)
            .unwrap();
        assert_eq!(membership.rect, rect(150, 110, 10, 10));
        assert_eq!(membership.values.len(), 100);
        assert_eq!(membership.mass(), 0.0);
        assert_eq!(membership.centroid_px(), None);
    }

    #[test]
    fn bad_sizes_options_and_masks_are_refused() {
        let defaults = FastBackgroundOptions::default();
        assert_eq!(
            FastBackground::new(0, 10, defaults, None).err(),
            Some(BackgroundError::BadSize {
                width_px: 0,
                height_px: 10,
                max_side_px: MAX_SIDE_PX
            })
        );
        assert_eq!(
            FastBackground::new(
                10,
                10,
                FastBackgroundOptions {
                    step_px: 0,
                    ..defaults
                },
                None
            )
            .err(),
            Some(BackgroundError::ZeroStep)
        );
        for options in [
            FastBackgroundOptions {
                learning_rate: 0.0,
                ..defaults
            },
            FastBackgroundOptions {
                k_sigma: f32::INFINITY,
                ..defaults
            },
            FastBackgroundOptions {
                min_contrast_gray: -1.0,
                ..defaults
            },
            FastBackgroundOptions {
                training_frames: 0,
                ..defaults
            },
            FastBackgroundOptions {
                stripe_rows: 0,
                ..defaults
            },
        ] {
            assert!(matches!(
                FastBackground::new(10, 10, options, None),
                Err(BackgroundError::BadOption { .. })
            ));
        }
        assert_eq!(
            FastBackground::new(10, 9, defaults, Some(vec![true; 3])).err(),
            Some(BackgroundError::CellMaskLength {
                cols: 3,
                rows: 3,
                step_px: 4,
                expected_len: 9,
                actual_len: 3
            })
        );
        let mut model = FastBackground::new(10, 9, defaults, None).unwrap();
        assert!(matches!(
            model.apply(&GrayImage::new(9, 9), &[]),
            Err(BackgroundError::FrameSize { .. })
        ));
        let frame = GrayImage::new(10, 9);
        model.apply(&frame, &[]).unwrap();
        assert_eq!(
            model.foreground_in(&frame, rect(0, 0, 5, 5), &mut SoftMembership::default()),
            Err(BackgroundError::NotTrained {
                frames_seen: 1,
                training_frames: 30
            })
        );
    }

    /// The fast model flags the cells the reference mixture flags at the cells' sample pixels.
    #[test]
    fn agrees_with_the_reference_mixture_on_a_moving_rectangle() {
        use crate::vision::detect::foreground::{ForegroundDetector, ForegroundDetectorOptions};
        let mut rng = ChaCha8Rng::seed_from_u64(10);
        let options = FastBackgroundOptions::default();
        let mut fast = FastBackground::new(WIDTH, HEIGHT, options, None).unwrap();
        let reference_options = ForegroundDetectorOptions::default();
        let mut reference = ForegroundDetector::new(WIDTH, HEIGHT, reference_options).unwrap();
        for _ in 0..reference_options.num_training_frames {
            let frame = render(&mut rng, unity, &[]);
            fast.apply(&frame, &[]).unwrap();
            reference.apply(&frame).unwrap();
        }
        for t in 0..40 {
            let moving = rect(10 + 3 * t, 40 + t / 3, 24, 12);
            let frame = render(&mut rng, unity, &[(moving, 215)]);
            let cells = fast.apply(&frame, &[]).unwrap().cells().clone();
            let pixels = reference.apply(&frame).unwrap();
            let (cols, rows) = fast.grid_size();
            for (cx, cy) in (0..rows).flat_map(|cy| (0..cols).map(move |cx| (cx, cy))) {
                let (cx, cy) = (cx as usize, cy as usize);
                let (x, y) = (fast.grid.sample_x_px[cx], fast.grid.sample_y_px[cy]);
                assert_eq!(
                    cells.get(cx, cy),
                    pixels.get(x, y),
                    "cell ({cx}, {cy}) at {t}"
                );
            }
            assert!(cells.count_set() > 0);
        }
    }
}
