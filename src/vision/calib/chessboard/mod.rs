//! Chessboard inner-corner detection with sub-pixel refinement, for camera calibration.
//!
//! [`find_chessboard_corners`] finds the `columns × rows` inner corners of a printed chessboard
//! and labels them; [`refine_corners`] is OpenCV's `cornerSubPix`.
//!
//! # Conventions
//!
//! - **Pixels** (OpenCV's, as in [`crate::vision::camera`]): `(0, 0)` is the centre of the top-left
//!   pixel, `x` to the right, `y` down.
//! - **Board size** ([`BoardSize`]): inner corners, in the order of OpenCV's `patternSize`: `(9, 6)`
//!   is 9 corners along a row and 6 rows, a board of 10 × 7 squares.
//! - **Labels**: the corners come row-major, index `row · columns + column` being the board point
//!   `(column · square, row · square, 0)`. See [`find_chessboard_corners`] for which corner is 0.
//!
//! # Method
//!
//! 1. An image pyramid of 2 × 2 means. The board is searched on the levels whose longer side is at
//!    most [`DetectOptions::max_search_side_px`] (and whose shorter side is at least
//!    [`MIN_SEARCH_SIDE_PX`]), coarse to fine, until one level yields the board.
//! 2. On a level: Gaussian smoothing, the saddle response `Ixy² − Ixx·Iyy` (minus the Hessian's
//!    determinant, large at an X-junction, near zero on edges), non-maximum suppression.
//! 3. Each maximum is verified on a ring of samples around it: an X-junction shows exactly four
//!    dark/light transitions, point-symmetric (the value at θ and θ + π agree), with enough
//!    contrast. The transitions give the directions of the two board lines through the corner.
//! 4. A grid grows from seeds (strongest first): a seed's nearest verified neighbours along its
//!    two lines, then cell by cell, each next corner predicted from the last two of its row or
//!    column or from three corners of a square (which tolerates perspective and lens distortion),
//!    accepted only if its lines match its neighbours', the link to each neighbour runs along their
//!    lines, and its dark diagonal alternates with the grid's checkering.
//! 5. The grown grid must be complete, exactly `columns × rows` (either way round), consistently
//!    oriented, and its outer squares must lie inside the image: a partial board, a board cut by
//!    the image border and a board of another size are rejected ([`ChessboardError::NotFound`]).
//! 6. The corners are refined down the pyramid and finally at full resolution with OpenCV's
//!    `cornerSubPix` ([`refine_corners`]) and the caller's [`SubPixOptions`] (the window narrowed
//!    where the squares are smaller than it), then labelled by the rules of
//!    [`find_chessboard_corners`].
//!
//! On OpenCV's 26 sample views (tests/data/opencv/) every board is found, with OpenCV's labels,
//! within 0.015 px of OpenCV 5.1's corners refined with the same criteria.
//!
//! All code here is pure: no IO, no clock, no threads; nothing panics on any input.

mod candidates;
mod grid;
mod refinement;

#[cfg(test)]
mod tests;

use image::GrayImage;

use crate::vision::calib::chessboard::candidates::detect_candidates;
use crate::vision::calib::chessboard::grid::{Attempt, Grid, Rank, Search, label};
use crate::vision::calib::chessboard::refinement::{refine_down, refine_on_plane};

/// Gaussian σ, in pixels of the search level, of the smoothing before the saddle response.
const SEARCH_SIGMA_PX: f64 = 1.0;

/// Radius, in pixels of the search level, of the ring that verifies an X-junction.
const RING_RADIUS_PX: f64 = 3.5;

/// Samples on the verification ring.
const RING_SAMPLES: usize = 32;

/// Hysteresis of the ring's dark/light classification, as a fraction of the ring's contrast.
const RING_HYSTERESIS: f64 = 0.15;

/// Largest mean difference between ring samples half a turn apart, as a fraction of the ring's
/// contrast, of an X-junction (whose two lines both pass through the centre).
const RING_MAX_ASYMMETRY: f64 = 0.25;

/// Largest deviation, in radians, of a transition from being opposite its partner on the ring.
const RING_MAX_OPPOSITION_ERROR_RAD: f64 = 0.6;

/// Smallest angle, in radians, between the two board lines through a corner.
const MIN_LINE_ANGLE_RAD: f64 = 0.3;

/// Half-width, in pixels, of the non-maximum suppression window of the saddle response.
const NMS_RADIUS_PX: usize = 2;

/// Fraction of an ideal X-junction's saddle response (of the minimal contrast, at the smoothing σ)
/// below which maxima are not considered.
const SADDLE_THRESHOLD_FRACTION: f64 = 0.25;

/// Smallest shorter side, in pixels, of a pyramid level searched for corners.
pub const MIN_SEARCH_SIDE_PX: u32 = 200;

/// Fraction of the width of the board's outer squares, from the grid outwards, that must lie
/// inside the image (OpenCV's own sample images have boards whose outer squares the border cuts).
const OUTER_SQUARE_INSIDE_FRACTION: f64 = 0.5;

/// Smallest square side, in pixels, a board of the requested size must be able to have.
const MIN_SQUARE_PX: u32 = 6;

/// Largest angle, in radians, between a link to a neighbour and the board line it runs along.
const MAX_LINK_ANGLE_RAD: f64 = 0.35;

/// Largest angle, in radians, between the lines of two neighbouring corners.
const MAX_AXIS_ANGLE_RAD: f64 = 0.45;

/// Shortest link, in pixels of the search level, between neighbouring corners.
const MIN_STEP_PX: f64 = 4.0;

/// Radius around a predicted corner, as a fraction of the local step, searched for the corner.
const PREDICTION_RADIUS_FRACTION: f64 = 0.35;

/// Largest ratio of a seed's two steps along one line (its neighbours on either side).
const SEED_MAX_SIDE_RATIO: f64 = 1.6;

/// Largest ratio of a seed's steps along its two lines (foreshortening of a tilted board).
const SEED_MAX_AXIS_RATIO: f64 = 4.0;

/// Seeds tried per pyramid level.
const MAX_SEEDS_PER_LEVEL: usize = 200;

/// Side, in pixels of the search level, of the buckets of the candidates' spatial index.
const BUCKET_SIDE_PX: f64 = 16.0;

/// Levels of the image pyramid at most (a 65536-pixel side).
const MAX_PYRAMID_LEVELS: u32 = 16;

/// How many times the image's longer side the board's shorter side may span along a seed's line.
const SEED_MAX_BOARD_SPANS: f64 = 2.0;

/// Radius, in pixels of the search level, of the first search for a seed's neighbours (doubled
/// until one is found or the longest step is reached).
const SEED_FIRST_RADIUS_PX: f64 = 64.0;

/// Half window of the intermediate refinements, as a fraction of the distance to the nearest
/// neighbour (within the two bounds below).
const CASCADE_WINDOW_STEP_FRACTION: f64 = 0.25;

/// Smallest half window of the intermediate refinements.
const CASCADE_MIN_HALF_WINDOW_PX: f64 = 2.0;

/// Largest half window of the intermediate refinements.
const CASCADE_MAX_HALF_WINDOW_PX: f64 = 5.0;

/// Largest half window of the final refinement, as a fraction of the distance to the nearest
/// neighbour: the window never reaches the neighbouring corners.
const FINAL_WINDOW_STEP_FRACTION: f64 = 0.5;

/// Where the colours are sampled around a corner: this fraction of its two diagonals (to the
/// next corner along the grid's diagonals), inside the four squares.
const COLOUR_SAMPLE_FRACTION: f64 = 0.25;

/// Iterations of the intermediate refinements on the coarser pyramid levels.
const CASCADE_ITERATIONS: u32 = 10;

/// Shift, in pixels, ending the intermediate refinements on the coarser pyramid levels.
const CASCADE_EPSILON_PX: f64 = 0.05;

/// Largest half window of [`SubPixOptions`].
pub const MAX_HALF_WINDOW_PX: u32 = 100;

/// OpenCV's upper bound on `cornerSubPix` iterations.
const SUBPIX_MAX_ITERATIONS: u32 = 100;

/// Size of a chessboard in *inner* corners, OpenCV's `patternSize` order: `(9, 6)` is 9 corners
/// per row and 6 rows (a board of 10 × 7 squares). Both must be at least 2.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct BoardSize {
    /// Inner corners along a row.
    pub columns: u32,
    /// Rows of inner corners.
    pub rows: u32,
}

impl BoardSize {
    /// The number of inner corners, `columns × rows`.
    #[must_use]
    pub fn corner_count(&self) -> usize {
        self.columns as usize * self.rows as usize
    }

    /// Checks that both dimensions are at least 2.
    ///
    /// # Errors
    /// [`ChessboardError::InvalidBoardSize`] otherwise.
    pub fn validate(&self) -> Result<(), ChessboardError> {
        if self.columns < 2 || self.rows < 2 {
            return Err(ChessboardError::InvalidBoardSize {
                columns: self.columns,
                rows: self.rows,
            });
        }
        Ok(())
    }
}

/// Options of [`refine_corners`], with OpenCV `cornerSubPix` semantics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SubPixOptions {
    /// Half side of the search window: OpenCV's `winSize`; 5 is OpenCV's `(5, 5)`, an 11 × 11
    /// window. 1 to [`MAX_HALF_WINDOW_PX`].
    pub half_window_px: u32,
    /// Half side of the dead zone in the middle of the window that is left out of the sums
    /// (OpenCV's `zeroZone`); `None` (OpenCV's `(-1, -1)`) for none. Must be smaller than
    /// `half_window_px`.
    pub zero_zone_half_px: Option<u32>,
    /// Iterations at most per corner (OpenCV caps them at 100).
    pub max_iterations: u32,
    /// An iteration that moves the corner by less than this ends the refinement of that corner.
    pub epsilon_px: f64,
}

impl Default for SubPixOptions {
    /// OpenCV's `(5, 5)` window, no zero zone, 30 iterations, 0.01 px.
    fn default() -> Self {
        Self {
            half_window_px: 5,
            zero_zone_half_px: None,
            max_iterations: 30,
            epsilon_px: 0.01,
        }
    }
}

impl SubPixOptions {
    fn validate(&self) -> Result<(), ChessboardError> {
        let problem = if self.half_window_px == 0 || self.half_window_px > MAX_HALF_WINDOW_PX {
            Some("the half window must be 1 to 100 pixels")
        } else if self
            .zero_zone_half_px
            .is_some_and(|zero| zero >= self.half_window_px)
        {
            Some("the zero zone must be smaller than the half window")
        } else if self.max_iterations == 0 {
            Some("at least one iteration is needed")
        } else if !(self.epsilon_px.is_finite() && self.epsilon_px >= 0.0) {
            Some("epsilon must be finite and not negative")
        } else {
            None
        };
        match problem {
            Some(problem) => Err(ChessboardError::InvalidOptions { problem }),
            None => Ok(()),
        }
    }
}

/// Options of [`find_chessboard_corners`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectOptions {
    /// The final sub-pixel refinement at full resolution. Where the board's squares are smaller
    /// than the window, a corner's half window is narrowed to half the distance to its nearest
    /// neighbour, so that it never takes in the neighbouring corners.
    pub subpix: SubPixOptions,
    /// Smallest difference, in grey levels, between a corner's dark and light squares.
    pub min_contrast: f64,
    /// Largest longer side, in pixels, of a pyramid level searched for corners. The levels are
    /// searched coarse to fine until one yields the board: with the default 4096 a 3840 × 2160
    /// image is searched at 480 × 270, 960 × 540, 1920 × 1080 and, only if those fail, at full
    /// resolution. A level finds squares of about 8 px and more; lower it (2048 skips the full
    /// resolution of a 4K image) to give up sooner on frames without a board.
    pub max_search_side_px: u32,
}

impl Default for DetectOptions {
    fn default() -> Self {
        Self {
            subpix: SubPixOptions::default(),
            min_contrast: 10.0,
            max_search_side_px: 4096,
        }
    }
}

/// Why no board was found, the best attempt on any level.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NotFoundReason {
    /// No X-junction passed verification on any searched level.
    NoCorners,
    /// X-junctions were found, but none with verified neighbours along both of its lines.
    NoGrid,
    /// The largest grid grown has holes in its bounding box: `found` of `columns × rows` corners.
    Incomplete {
        columns: u32,
        rows: u32,
        found: usize,
    },
    /// A complete grid of another size was found.
    WrongSize { columns: u32, rows: u32 },
    /// The grid of the right size folds over itself (inconsistent orientation of its squares).
    Folded,
    /// The board's outer squares reach beyond the image: the board may be cut by the border.
    AtImageBorder,
}

impl std::fmt::Display for NotFoundReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::NoCorners => write!(f, "no X-junction passed verification"),
            Self::NoGrid => write!(f, "no X-junction has verified neighbours along both lines"),
            Self::Incomplete {
                columns,
                rows,
                found,
            } => write!(
                f,
                "the largest grid has holes: {found} of its {columns}×{rows} corners found"
            ),
            Self::WrongSize { columns, rows } => {
                write!(
                    f,
                    "a complete grid of {columns}×{rows} inner corners was found"
                )
            }
            Self::Folded => write!(f, "the grid of the right size folds over itself"),
            Self::AtImageBorder => write!(
                f,
                "the board's outer squares reach beyond the image (cut by the border?)"
            ),
        }
    }
}

/// Errors of chessboard detection and corner refinement.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ChessboardError {
    /// A board dimension below 2 inner corners.
    #[error("invalid board size {columns}×{rows}: both need at least 2 inner corners")]
    InvalidBoardSize { columns: u32, rows: u32 },
    /// The image cannot hold the board with squares of at least a few pixels.
    #[error(
        "image {width_px}×{height_px} is too small for a {columns}×{rows} board: it needs at least {min_width_px}×{min_height_px} pixels (either way round)"
    )]
    ImageTooSmall {
        width_px: u32,
        height_px: u32,
        columns: u32,
        rows: u32,
        min_width_px: u32,
        min_height_px: u32,
    },
    /// Options out of range.
    #[error("invalid options: {problem}")]
    InvalidOptions { problem: &'static str },
    /// The board was not found; `reason` is the best attempt on any level.
    #[error(
        "no {columns}×{rows} chessboard found: {reason} (most verified X-junctions on a level: {candidates}, largest grid: {largest_grid} corners)"
    )]
    NotFound {
        columns: u32,
        rows: u32,
        reason: NotFoundReason,
        candidates: usize,
        largest_grid: usize,
    },
    /// A corner handed to [`refine_corners`] is not finite or not inside the image.
    #[error("corner {index} at [{x_px}, {y_px}] is not inside the {width_px}×{height_px} image")]
    CornerOutsideImage {
        index: usize,
        x_px: f64,
        y_px: f64,
        width_px: u32,
        height_px: u32,
    },
}

/// What [`refine_corners`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RefineSummary {
    /// Corners whose last shift was still at least `epsilon_px` when the iterations ran out.
    pub not_converged: usize,
    /// Corners left where they started: the solve was singular at the start, the corner left the
    /// image, or it moved by more than the half window (OpenCV's rule).
    pub left_unchanged: usize,
}

/// Finds the `size.columns × size.rows` inner corners of a chessboard and returns them refined to
/// sub-pixel accuracy, in pixels (`(0, 0)` the centre of the top-left pixel).
///
/// The corners are row-major: index `row · columns + column` is the board point
/// `(column · square, row · square, 0)`. The labeling is chosen among the grid's symmetries by
/// these rules, in order:
/// 1. **Never mirrored**: with `e_x = corner[1] − corner[0]` and `e_y = corner[columns] −
///    corner[0]`, the cross product `e_x.x · e_y.y − e_x.y · e_y.x` is positive (image y down),
///    the labeling of a board seen from its front.
/// 2. **Colour**: where the colouring tells the candidates apart, corner 0 is a corner whose
///    diagonally outward square (the board's corner square next to it) is *dark*. That decides
///    alone when one of `columns`, `rows` is even and the other odd (9 × 6: a 180° turn swaps
///    the colours of the corner squares), and halves the four turns of an odd square board.
/// 3. **Top-left**: of the labelings left (both dimensions odd, or both even), corner 0 is the
///    one nearest the image's origin, the top-left pixel (the first in the order of the
///    candidates on an exact tie).
///
/// The inner corners must all be in the image and the board's outer squares at least half in it
/// (a larger board cut by the border to exactly the requested size cannot be told apart).
/// Squares must be at least about 8 px on some searched pyramid level (see
/// [`DetectOptions::max_search_side_px`]).
///
/// # Errors
/// [`ChessboardError::InvalidBoardSize`], [`ChessboardError::InvalidOptions`],
/// [`ChessboardError::ImageTooSmall`], and [`ChessboardError::NotFound`] with the best attempt
/// when no board of exactly this size is seen whole (blank images, partial boards, boards of
/// another size).
pub fn find_chessboard_corners(
    image: &GrayImage,
    size: BoardSize,
    options: &DetectOptions,
) -> Result<Vec<[f64; 2]>, ChessboardError> {
    size.validate()?;
    options.subpix.validate()?;
    if !(options.min_contrast.is_finite() && options.min_contrast > 0.0) {
        return Err(ChessboardError::InvalidOptions {
            problem: "the minimal contrast must be finite and positive",
        });
    }
    check_image_size(image, size)?;

    let full = Plane::from_gray(image);
    let levels = search_levels(image.width(), image.height(), options.max_search_side_px);
    let coarsest = levels.first().copied().unwrap_or(0);
    let mut pyramid = vec![full];
    for _ in 0..coarsest {
        let next = pyramid.last().map(Plane::half);
        if let Some(next) = next {
            pyramid.push(next);
        }
    }

    let mut best = Attempt::default();
    for &level in &levels {
        let Some(plane) = pyramid.get(level) else {
            continue;
        };
        let smooth = plane.gaussian(SEARCH_SIGMA_PX);
        let candidates = detect_candidates(&smooth, options.min_contrast);
        best.candidates = best.candidates.max(candidates.len());
        let search = Search::new(&smooth, &candidates, size, options.min_contrast);
        let found = search.find_board(size, &mut best);
        let grid = match found {
            Some(grid) => grid,
            None => continue,
        };
        let corners = refine_down(&pyramid, level, &grid, &options.subpix);
        let grid = Grid {
            points: corners,
            ..grid
        };
        if !grid.outer_squares_inside(image.width(), image.height()) {
            best.note(
                Rank::AtBorder,
                NotFoundReason::AtImageBorder,
                grid.points.len(),
            );
            continue;
        }
        if let Some(labelled) = label(&grid, size, &pyramid[0]) {
            return Ok(labelled);
        }
        best.note(Rank::Folded, NotFoundReason::Folded, grid.points.len());
    }
    Err(ChessboardError::NotFound {
        columns: size.columns,
        rows: size.rows,
        reason: best.reason,
        candidates: best.candidates,
        largest_grid: best.largest_grid,
    })
}

/// Refines corners in place with OpenCV's `cornerSubPix`: each corner moves to the point `q`
/// that best satisfies `∇I(p) · (p − q) = 0` over the window around it (the image gradient at
/// a point on an edge through the corner is orthogonal to the edge), the sums weighted by
/// OpenCV's Gaussian `exp(−(dx² + dy²)/h²)` (h the half window) and leaving out the zero zone;
/// the window is sampled bilinearly, replicating the image border where it leaves the image.
/// It iterates until the shift is below `epsilon_px` or `max_iterations` are done; a corner that
/// leaves the image or moves by more than the half window stays where it started (OpenCV's rule).
///
/// # Errors
/// [`ChessboardError::InvalidOptions`], or [`ChessboardError::CornerOutsideImage`] for a corner
/// that is not finite or not in `[0, width) × [0, height)` (then no corner is changed).
pub fn refine_corners(
    image: &GrayImage,
    corners: &mut [[f64; 2]],
    options: &SubPixOptions,
) -> Result<RefineSummary, ChessboardError> {
    options.validate()?;
    let (width, height) = image.dimensions();
    for (index, &[x, y]) in corners.iter().enumerate() {
        let inside = x.is_finite()
            && y.is_finite()
            && x >= 0.0
            && y >= 0.0
            && x < f64::from(width)
            && y < f64::from(height);
        if !inside {
            return Err(ChessboardError::CornerOutsideImage {
                index,
                x_px: x,
                y_px: y,
                width_px: width,
                height_px: height,
            });
        }
    }
    let plane = Plane::from_gray(image);
    Ok(refine_on_plane(&plane, corners, options))
}

fn check_image_size(image: &GrayImage, size: BoardSize) -> Result<(), ChessboardError> {
    let short = size
        .columns
        .min(size.rows)
        .saturating_add(1)
        .saturating_mul(MIN_SQUARE_PX);
    let long = size
        .columns
        .max(size.rows)
        .saturating_add(1)
        .saturating_mul(MIN_SQUARE_PX);
    let (width, height) = image.dimensions();
    if width.min(height) < short || width.max(height) < long {
        return Err(ChessboardError::ImageTooSmall {
            width_px: width,
            height_px: height,
            columns: size.columns,
            rows: size.rows,
            min_width_px: long,
            min_height_px: short,
        });
    }
    Ok(())
}

/// The pyramid levels to search, coarse to fine.
fn search_levels(width: u32, height: u32, max_side: u32) -> Vec<usize> {
    let mut levels = Vec::new();
    let mut level: u32 = 0;
    loop {
        let (w, h) = (width >> level, height >> level);
        if level > 0 && w.min(h) < MIN_SEARCH_SIDE_PX {
            break;
        }
        if w.max(h) <= max_side {
            levels.push(level as usize);
        }
        level += 1;
        if level >= MAX_PYRAMID_LEVELS {
            break;
        }
    }
    if levels.is_empty() {
        levels.push(level.saturating_sub(1) as usize);
    }
    levels.reverse();
    levels
}

// ---------------------------------------------------------------------------------------------
// Float images
// ---------------------------------------------------------------------------------------------

/// A grey image of `f32` values, row-major.
#[derive(Debug, Clone)]
struct Plane {
    width: usize,
    height: usize,
    data: Vec<f32>,
}

impl Plane {
    // The per-pixel loops below are plain index loops: they stay quick in unoptimised (test)
    // builds, where iterator adapters cost a call per element.

    fn from_gray(image: &GrayImage) -> Self {
        let raw = image.as_raw();
        let mut data = vec![0.0f32; raw.len()];
        let mut i = 0;
        while i < raw.len() {
            data[i] = f32::from(raw[i]);
            i += 1;
        }
        Self {
            width: image.width() as usize,
            height: image.height() as usize,
            data,
        }
    }

    /// The next pyramid level: means of 2 × 2 blocks (pixel `k` covers pixels `2k`, `2k + 1`).
    fn half(&self) -> Self {
        let (width, height) = (self.width / 2, self.height / 2);
        let mut data = vec![0.0f32; width * height];
        let d = &self.data;
        let mut y = 0;
        while y < height {
            let top = 2 * y * self.width;
            let bottom = top + self.width;
            let out = y * width;
            let mut x = 0;
            while x < width {
                let (t, b) = (top + 2 * x, bottom + 2 * x);
                data[out + x] = 0.25 * (d[t] + d[t + 1] + d[b] + d[b + 1]);
                x += 1;
            }
            y += 1;
        }
        Self {
            width,
            height,
            data,
        }
    }

    /// Separable Gaussian smoothing (kernel truncated at 2 σ), replicating the border.
    fn gaussian(&self, sigma: f64) -> Self {
        let radius = (2.0 * sigma).ceil().max(1.0) as usize;
        let taps = 2 * radius + 1;
        let mut kernel = vec![0.0f32; taps];
        let mut sum = 0.0f64;
        for (i, k) in kernel.iter_mut().enumerate() {
            let d = i as f64 - radius as f64;
            let value = (-0.5 * d * d / (sigma * sigma)).exp();
            *k = value as f32;
            sum += value;
        }
        for k in &mut kernel {
            *k = (f64::from(*k) / sum) as f32;
        }
        let (w, h) = (self.width, self.height);
        let src = &self.data;
        let mut horizontal = vec![0.0f32; w * h];
        let mut y = 0;
        while y < h {
            let row = y * w;
            let mut x = 0;
            while x < w {
                let mut acc = 0.0f32;
                let mut i = 0;
                if x >= radius && x + radius < w {
                    let base = row + x - radius;
                    while i < taps {
                        acc += kernel[i] * src[base + i];
                        i += 1;
                    }
                } else {
                    while i < taps {
                        let sx = (x + i).saturating_sub(radius).min(w - 1);
                        acc += kernel[i] * src[row + sx];
                        i += 1;
                    }
                }
                horizontal[row + x] = acc;
                x += 1;
            }
            y += 1;
        }
        let mut data = vec![0.0f32; w * h];
        let mut y = 0;
        while y < h {
            let row = y * w;
            let mut i = 0;
            while i < taps {
                let k = kernel[i];
                let source = (y + i).saturating_sub(radius).min(h - 1) * w;
                let mut x = 0;
                while x < w {
                    data[row + x] += k * horizontal[source + x];
                    x += 1;
                }
                i += 1;
            }
            y += 1;
        }
        Self {
            width: w,
            height: h,
            data,
        }
    }

    /// Bilinear sample at `(x, y)`, replicating the border.
    fn bilinear(&self, x: f64, y: f64) -> f64 {
        let max_x = (self.width - 1) as f64;
        let max_y = (self.height - 1) as f64;
        let x = x.clamp(0.0, max_x);
        let y = y.clamp(0.0, max_y);
        let x0 = x.floor();
        let y0 = y.floor();
        let fx = x - x0;
        let fy = y - y0;
        let (x0, y0) = (x0 as usize, y0 as usize);
        let x1 = (x0 + 1).min(self.width - 1);
        let y1 = (y0 + 1).min(self.height - 1);
        let at = |xx: usize, yy: usize| f64::from(self.data[yy * self.width + xx]);
        let top = at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx;
        let bottom = at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx;
        top * (1.0 - fy) + bottom * fy
    }

    fn sample(&self, p: [f64; 2]) -> f64 {
        self.bilinear(p[0], p[1])
    }
}

// ---------------------------------------------------------------------------------------------
// Small vector helpers
// ---------------------------------------------------------------------------------------------

fn add(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] + b[0], a[1] + b[1]]
}

fn sub(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

fn scale(a: [f64; 2], s: f64) -> [f64; 2] {
    [a[0] * s, a[1] * s]
}

fn dot(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

fn cross(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}

fn norm(a: [f64; 2]) -> f64 {
    dot(a, a).sqrt()
}

fn unit(a: [f64; 2]) -> [f64; 2] {
    let n = norm(a);
    if n > 0.0 {
        scale(a, 1.0 / n)
    } else {
        [0.0, 0.0]
    }
}
