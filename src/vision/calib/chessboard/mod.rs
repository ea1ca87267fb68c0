//! Chessboard inner-corner detection with sub-pixel refinement, for camera calibration (issue #7).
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

use std::collections::BTreeMap;

use image::GrayImage;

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

// ---------------------------------------------------------------------------------------------
// Candidates: verified X-junctions
// ---------------------------------------------------------------------------------------------

/// A verified X-junction on a search level.
#[derive(Debug, Clone, Copy)]
struct Candidate {
    /// Position, pixels of the search level.
    p: [f64; 2],
    /// Unit directions of the two board lines through it (signs arbitrary).
    lines: [[f64; 2]; 2],
    /// Saddle response at the maximum.
    strength: f64,
}

/// Saddle response `Ixy² − Ixx·Iyy` of a smoothed plane (zero on the outermost pixels).
fn saddle_response(plane: &Plane) -> Vec<f32> {
    let (w, h) = (plane.width, plane.height);
    let mut out = vec![0.0f32; w * h];
    if w < 3 || h < 3 {
        return out;
    }
    let d = &plane.data;
    let mut y = 1;
    while y < h - 1 {
        let mut i = y * w + 1;
        let end = y * w + w - 1;
        while i < end {
            let c = d[i];
            let ixx = d[i + 1] - 2.0 * c + d[i - 1];
            let iyy = d[i + w] - 2.0 * c + d[i - w];
            let ixy = 0.25 * (d[i + w + 1] - d[i + w - 1] - d[i - w + 1] + d[i - w - 1]);
            out[i] = ixy * ixy - ixx * iyy;
            i += 1;
        }
        y += 1;
    }
    out
}

/// Non-maximum suppressed saddle maxima of a smoothed plane, verified on the ring, strongest first.
fn detect_candidates(smooth: &Plane, min_contrast: f64) -> Vec<Candidate> {
    let (w, h) = (smooth.width, smooth.height);
    let response = saddle_response(smooth);
    // An ideal X-junction of contrast C smoothed by σ has Ixy = C/(πσ²) and Ixx = Iyy = 0.
    let ideal = min_contrast / (std::f64::consts::PI * SEARCH_SIGMA_PX * SEARCH_SIGMA_PX);
    let threshold = (SADDLE_THRESHOLD_FRACTION * ideal * ideal) as f32;
    let margin = (RING_RADIUS_PX.ceil() as usize + 2).max(NMS_RADIUS_PX + 1);
    let ring = Ring::new(RING_RADIUS_PX);
    let mut out = Vec::new();
    if w <= 2 * margin || h <= 2 * margin {
        return out;
    }
    let mut y = margin;
    while y < h - margin {
        let mut x = margin;
        while x < w - margin {
            let s = response[y * w + x];
            x += 1;
            if s <= threshold || !is_local_maximum(&response, w, x - 1, y, s) {
                continue;
            }
            let x = x - 1;
            let at = |xx: usize, yy: usize| f64::from(response[yy * w + xx]);
            let dx = peak_offset(at(x - 1, y), f64::from(s), at(x + 1, y));
            let dy = peak_offset(at(x, y - 1), f64::from(s), at(x, y + 1));
            let p = [x as f64 + dx, y as f64 + dy];
            if let Some(lines) = ring_lines(smooth, p, &ring, min_contrast) {
                out.push(Candidate {
                    p,
                    lines,
                    strength: f64::from(s),
                });
            }
        }
        y += 1;
    }
    out.sort_by(|a, b| b.strength.total_cmp(&a.strength));
    out
}

/// Whether `s` at `(x, y)` is the maximum of its window (ties: the first in raster order wins).
fn is_local_maximum(response: &[f32], w: usize, x: usize, y: usize, s: f32) -> bool {
    let r = NMS_RADIUS_PX;
    let centre = y * w + x;
    let mut yy = y - r;
    while yy <= y + r {
        let mut i = yy * w + x - r;
        let end = yy * w + x + r;
        while i <= end {
            let v = response[i];
            if v > s || (v == s && i < centre) {
                return false;
            }
            i += 1;
        }
        yy += 1;
    }
    true
}

/// Offset of a parabola's vertex through three samples at −1, 0, 1, within ±0.5.
fn peak_offset(left: f64, centre: f64, right: f64) -> f64 {
    let curvature = left - 2.0 * centre + right;
    if curvature < 0.0 {
        (0.5 * (left - right) / curvature).clamp(-0.5, 0.5)
    } else {
        0.0
    }
}

/// The offsets of the verification ring's samples.
struct Ring {
    offsets: [[f64; 2]; RING_SAMPLES],
}

impl Ring {
    fn new(radius: f64) -> Self {
        let mut offsets = [[0.0; 2]; RING_SAMPLES];
        for (k, offset) in offsets.iter_mut().enumerate() {
            let angle = k as f64 * std::f64::consts::TAU / RING_SAMPLES as f64;
            *offset = [radius * angle.cos(), radius * angle.sin()];
        }
        Self { offsets }
    }
}

/// Verifies an X-junction at `p` on a ring (of radius [`RING_RADIUS_PX`]) and returns the unit directions of
/// its two lines: exactly four dark/light transitions, pairwise opposite, point-symmetric samples,
/// and at least `min_contrast`.
fn ring_lines(
    smooth: &Plane,
    p: [f64; 2],
    ring: &Ring,
    min_contrast: f64,
) -> Option<[[f64; 2]; 2]> {
    let step = std::f64::consts::TAU / RING_SAMPLES as f64;
    let mut values = [0.0f64; RING_SAMPLES];
    // The two lowest and the two highest samples, in one pass.
    let (mut low, mut lowest) = (f64::INFINITY, f64::INFINITY);
    let (mut high, mut highest) = (f64::NEG_INFINITY, f64::NEG_INFINITY);
    for (v, offset) in values.iter_mut().zip(&ring.offsets) {
        *v = smooth.bilinear(p[0] + offset[0], p[1] + offset[1]);
        if *v < lowest {
            low = lowest;
            lowest = *v;
        } else if *v < low {
            low = *v;
        }
        if *v > highest {
            high = highest;
            highest = *v;
        } else if *v > high {
            high = *v;
        }
    }
    let contrast = high - low;
    if contrast < min_contrast {
        return None;
    }
    let half = RING_SAMPLES / 2;
    let asymmetry: f64 = (0..half)
        .map(|k| (values[k] - values[k + half]).abs())
        .sum::<f64>()
        / (half as f64 * contrast);
    if asymmetry > RING_MAX_ASYMMETRY {
        return None;
    }
    let middle = 0.5 * (low + high);
    let hysteresis = RING_HYSTERESIS * contrast;
    let class = |v: f64| {
        if v > middle + hysteresis {
            1i8
        } else if v < middle - hysteresis {
            -1
        } else {
            0
        }
    };
    let start = (0..RING_SAMPLES).find(|&k| class(values[k]) != 0)?;
    let mut last_sign = class(values[start]);
    let mut last_index = start;
    let mut transitions = Vec::with_capacity(4);
    for offset in 1..=RING_SAMPLES {
        let k = (start + offset) % RING_SAMPLES;
        let c = class(values[k]);
        if c == 0 {
            continue;
        }
        if c != last_sign {
            if transitions.len() == 4 {
                return None;
            }
            // The crossing of the middle between the last sample of the old sign and this one.
            let span = (k + RING_SAMPLES - last_index) % RING_SAMPLES;
            let mut angle = None;
            for j in 0..span {
                let a = (last_index + j) % RING_SAMPLES;
                let b = (a + 1) % RING_SAMPLES;
                let (va, vb) = (values[a] - middle, values[b] - middle);
                if va * vb <= 0.0 && va != vb {
                    let t = va / (va - vb);
                    angle = Some((last_index + j) as f64 * step + t * step);
                    break;
                }
            }
            transitions.push(angle?.rem_euclid(std::f64::consts::TAU));
        }
        last_sign = c;
        last_index = k;
    }
    if transitions.len() != 4 {
        return None;
    }
    transitions.sort_by(f64::total_cmp);
    let pi = std::f64::consts::PI;
    let opposed = |a: f64, b: f64| ((b - a) - pi).abs() <= RING_MAX_OPPOSITION_ERROR_RAD;
    if !opposed(transitions[0], transitions[2]) || !opposed(transitions[1], transitions[3]) {
        return None;
    }
    let line = |a: f64, b: f64| {
        let angle =
            0.5 * ((2.0 * a).sin() + (2.0 * b).sin()).atan2((2.0 * a).cos() + (2.0 * b).cos());
        [angle.cos(), angle.sin()]
    };
    let first = line(transitions[0], transitions[2]);
    let second = line(transitions[1], transitions[3]);
    if cross(first, second).abs() < MIN_LINE_ANGLE_RAD.sin() {
        return None;
    }
    Some([first, second])
}

// ---------------------------------------------------------------------------------------------
// Grid growth
// ---------------------------------------------------------------------------------------------

/// How far an attempt got, for the error of a failed search.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Rank {
    NoCorners,
    NoGrid,
    Incomplete,
    WrongSize,
    Folded,
    AtBorder,
}

#[derive(Debug, Clone, Copy)]
struct Attempt {
    rank: Rank,
    reason: NotFoundReason,
    candidates: usize,
    largest_grid: usize,
    size_of_best: usize,
}

impl Default for Attempt {
    fn default() -> Self {
        Self {
            rank: Rank::NoCorners,
            reason: NotFoundReason::NoCorners,
            candidates: 0,
            largest_grid: 0,
            size_of_best: 0,
        }
    }
}

impl Attempt {
    fn note(&mut self, rank: Rank, reason: NotFoundReason, corners: usize) {
        self.largest_grid = self.largest_grid.max(corners);
        if (rank, corners) > (self.rank, self.size_of_best) {
            self.rank = rank;
            self.reason = reason;
            self.size_of_best = corners;
        }
    }
}

/// A grown grid's cell: its candidate and the candidate's lines oriented along grid +i and +j.
#[derive(Debug, Clone, Copy)]
struct Cell {
    candidate: usize,
    u: [f64; 2],
    v: [f64; 2],
}

/// A complete grid of corners, `width × height`, `points[b · width + a]` at grid `(a, b)`, in
/// pixels of the level it was found on (of full resolution once refined).
#[derive(Debug, Clone)]
struct Grid {
    width: usize,
    height: usize,
    points: Vec<[f64; 2]>,
}

impl Grid {
    fn at(&self, a: usize, b: usize) -> [f64; 2] {
        self.points[b * self.width + a]
    }

    /// Whether the board's outer squares lie inside the image at least to
    /// [`OUTER_SQUARE_INSIDE_FRACTION`] of their width, extrapolated from the grid.
    fn outer_squares_inside(&self, width: u32, height: u32) -> bool {
        let (w, h) = (self.width, self.height);
        let max_x = f64::from(width) - 1.0;
        let max_y = f64::from(height) - 1.0;
        let inside = |p: [f64; 2]| p[0] >= 0.0 && p[1] >= 0.0 && p[0] <= max_x && p[1] <= max_y;
        let beyond = |edge: [f64; 2], inner: [f64; 2]| {
            add(edge, scale(sub(edge, inner), OUTER_SQUARE_INSIDE_FRACTION))
        };
        for a in 0..w {
            if !inside(beyond(self.at(a, 0), self.at(a, 1)))
                || !inside(beyond(self.at(a, h - 1), self.at(a, h - 2)))
            {
                return false;
            }
        }
        for b in 0..h {
            if !inside(beyond(self.at(0, b), self.at(1, b)))
                || !inside(beyond(self.at(w - 1, b), self.at(w - 2, b)))
            {
                return false;
            }
        }
        let corners = [
            (0, 0, 1, 1),
            (w - 1, 0, w - 2, 1),
            (0, h - 1, 1, h - 2),
            (w - 1, h - 1, w - 2, h - 2),
        ];
        corners
            .iter()
            .all(|&(a, b, c, d)| inside(beyond(self.at(a, b), self.at(c, d))))
    }

    /// Whether every square of the grid has the same orientation and a non-degenerate area.
    fn consistently_oriented(&self) -> bool {
        let mut sign = 0.0;
        for b in 0..self.height - 1 {
            for a in 0..self.width - 1 {
                let p = self.at(a, b);
                let along = sub(self.at(a + 1, b), p);
                let down = sub(self.at(a, b + 1), p);
                let diagonal = sub(self.at(a + 1, b + 1), p);
                let c1 = cross(along, diagonal);
                let c2 = cross(diagonal, down);
                let c = cross(along, down);
                if c == 0.0 || c1 * c <= 0.0 || c2 * c <= 0.0 {
                    return false;
                }
                if sign == 0.0 {
                    sign = c.signum();
                } else if sign != c.signum() {
                    return false;
                }
            }
        }
        true
    }
}

/// Spatial index of candidate positions.
struct Buckets {
    columns: usize,
    rows: usize,
    items: Vec<Vec<usize>>,
}

impl Buckets {
    fn new(width: usize, height: usize, candidates: &[Candidate]) -> Self {
        let columns = (width as f64 / BUCKET_SIDE_PX).ceil().max(1.0) as usize;
        let rows = (height as f64 / BUCKET_SIDE_PX).ceil().max(1.0) as usize;
        let mut items = vec![Vec::new(); columns * rows];
        for (i, c) in candidates.iter().enumerate() {
            let (bx, by) = Self::bucket(c.p, columns, rows);
            items[by * columns + bx].push(i);
        }
        Self {
            columns,
            rows,
            items,
        }
    }

    fn bucket(p: [f64; 2], columns: usize, rows: usize) -> (usize, usize) {
        let bx = (p[0] / BUCKET_SIDE_PX)
            .floor()
            .clamp(0.0, (columns - 1) as f64) as usize;
        let by = (p[1] / BUCKET_SIDE_PX)
            .floor()
            .clamp(0.0, (rows - 1) as f64) as usize;
        (bx, by)
    }

    /// Calls `visit` with every candidate index within the square of half side `radius`.
    fn for_each_near(&self, p: [f64; 2], radius: f64, mut visit: impl FnMut(usize)) {
        let lo = Self::bucket(sub(p, [radius, radius]), self.columns, self.rows);
        let hi = Self::bucket(add(p, [radius, radius]), self.columns, self.rows);
        for by in lo.1..=hi.1 {
            for bx in lo.0..=hi.0 {
                for &i in &self.items[by * self.columns + bx] {
                    visit(i);
                }
            }
        }
    }
}

/// The board search on one pyramid level.
struct Search<'a> {
    smooth: &'a Plane,
    candidates: &'a [Candidate],
    buckets: Buckets,
    /// The longest step to a seed's neighbour: the board's shorter side, `min(columns, rows) + 1`
    /// squares, spans at most [`SEED_MAX_BOARD_SPANS`] times the image's longer side.
    max_step: f64,
    min_contrast: f64,
}

impl<'a> Search<'a> {
    fn new(
        smooth: &'a Plane,
        candidates: &'a [Candidate],
        size: BoardSize,
        min_contrast: f64,
    ) -> Self {
        let longer = smooth.width.max(smooth.height) as f64;
        let squares = f64::from(size.columns.min(size.rows)) + 1.0;
        Self {
            smooth,
            candidates,
            buckets: Buckets::new(smooth.width, smooth.height, candidates),
            max_step: (SEED_MAX_BOARD_SPANS * longer / squares).min(longer / 2.0),
            min_contrast,
        }
    }

    /// Grows grids from seeds, strongest first, and returns the first complete grid of `size`.
    fn find_board(&self, size: BoardSize, best: &mut Attempt) -> Option<Grid> {
        if self.candidates.is_empty() {
            return None;
        }
        best.note(Rank::NoGrid, NotFoundReason::NoGrid, 0);
        let limit = size.corner_count().saturating_mul(4).saturating_add(64);
        let mut visited = vec![false; self.candidates.len()];
        let mut seeds = 0;
        for seed in 0..self.candidates.len() {
            if visited[seed] {
                continue;
            }
            if seeds == MAX_SEEDS_PER_LEVEL {
                break;
            }
            seeds += 1;
            let Some(cells) = self.grow(seed, limit) else {
                continue;
            };
            for cell in cells.values() {
                visited[cell.candidate] = true;
            }
            if let Some(grid) = self.judge(&cells, size, best) {
                return Some(grid);
            }
        }
        None
    }

    /// Checks a grown grid against the requested size, noting what went wrong.
    fn judge(
        &self,
        cells: &BTreeMap<(i32, i32), Cell>,
        size: BoardSize,
        best: &mut Attempt,
    ) -> Option<Grid> {
        let found = cells.len();
        let (mut i0, mut i1, mut j0, mut j1) = (i32::MAX, i32::MIN, i32::MAX, i32::MIN);
        for &(i, j) in cells.keys() {
            i0 = i0.min(i);
            i1 = i1.max(i);
            j0 = j0.min(j);
            j1 = j1.max(j);
        }
        let width = (i1 - i0 + 1) as usize;
        let height = (j1 - j0 + 1) as usize;
        let (columns, rows) = (size.columns as usize, size.rows as usize);
        // Sizes are reported the way round nearer the request.
        let straight = width.abs_diff(columns) + height.abs_diff(rows);
        let turned = height.abs_diff(columns) + width.abs_diff(rows);
        let (c, r) = if turned < straight {
            (height, width)
        } else {
            (width, height)
        };
        if width * height != found {
            best.note(
                Rank::Incomplete,
                NotFoundReason::Incomplete {
                    columns: c as u32,
                    rows: r as u32,
                    found,
                },
                found,
            );
            return None;
        }
        if !((width == columns && height == rows) || (width == rows && height == columns)) {
            best.note(
                Rank::WrongSize,
                NotFoundReason::WrongSize {
                    columns: c as u32,
                    rows: r as u32,
                },
                found,
            );
            return None;
        }
        let mut points = Vec::with_capacity(found);
        for j in j0..=j1 {
            for i in i0..=i1 {
                let cell = cells.get(&(i, j))?;
                points.push(self.candidates[cell.candidate].p);
            }
        }
        let grid = Grid {
            width,
            height,
            points,
        };
        if !grid.consistently_oriented() {
            best.note(Rank::Folded, NotFoundReason::Folded, found);
            return None;
        }
        Some(grid)
    }

    /// The dark/light balance of the diagonals at `p`: positive when the `u + v` diagonal is light.
    fn polarity(&self, p: [f64; 2], u: [f64; 2], v: [f64; 2]) -> f64 {
        let a = scale(unit(add(u, v)), RING_RADIUS_PX);
        let b = scale(unit(sub(u, v)), RING_RADIUS_PX);
        self.smooth.sample(add(p, a)) + self.smooth.sample(sub(p, a))
            - self.smooth.sample(add(p, b))
            - self.smooth.sample(sub(p, b))
    }

    /// The candidate's lines oriented along the neighbour's axes, if they match them.
    fn oriented_axes(
        &self,
        candidate: usize,
        u: [f64; 2],
        v: [f64; 2],
    ) -> Option<([f64; 2], [f64; 2])> {
        let [l0, l1] = self.candidates[candidate].lines;
        let straight = dot(l0, u).abs() + dot(l1, v).abs();
        let swapped = dot(l1, u).abs() + dot(l0, v).abs();
        let (lu, lv) = if straight >= swapped {
            (l0, l1)
        } else {
            (l1, l0)
        };
        let min_cos = MAX_AXIS_ANGLE_RAD.cos();
        if dot(lu, u).abs() < min_cos || dot(lv, v).abs() < min_cos {
            return None;
        }
        let lu = if dot(lu, u) < 0.0 {
            scale(lu, -1.0)
        } else {
            lu
        };
        let lv = if dot(lv, v) < 0.0 {
            scale(lv, -1.0)
        } else {
            lv
        };
        Some((lu, lv))
    }

    /// Whether a link from `from` to `to` runs along `axis` (unit) within the link angle.
    fn runs_along(from: [f64; 2], to: [f64; 2], axis: [f64; 2]) -> bool {
        let d = sub(to, from);
        let length = norm(d);
        length >= MIN_STEP_PX && dot(d, axis) >= MAX_LINK_ANGLE_RAD.cos() * length
    }

    /// The nearest candidate from `seed` along `direction` that could be its neighbour.
    fn seed_neighbour(&self, seed: usize, direction: [f64; 2]) -> Option<usize> {
        let origin = self.candidates[seed].p;
        let [l0, l1] = self.candidates[seed].lines;
        let max_radius = self.max_step;
        let mut radius = SEED_FIRST_RADIUS_PX.min(max_radius);
        loop {
            let mut best: Option<(f64, usize)> = None;
            self.buckets.for_each_near(origin, radius, |i| {
                if i == seed {
                    return;
                }
                let p = self.candidates[i].p;
                let distance = norm(sub(p, origin));
                if distance > radius || !Self::runs_along(origin, p, direction) {
                    return;
                }
                if best.is_some_and(|(d, _)| d <= distance) {
                    return;
                }
                let Some((cu, cv)) = self.oriented_axes(i, l0, l1) else {
                    return;
                };
                let along = if dot(cu, direction).abs() >= dot(cv, direction).abs() {
                    cu
                } else {
                    cv
                };
                let along = if dot(along, direction) < 0.0 {
                    scale(along, -1.0)
                } else {
                    along
                };
                if !Self::runs_along(origin, p, along) {
                    return;
                }
                best = Some((distance, i));
            });
            if let Some((_, i)) = best {
                return Some(i);
            }
            if radius >= max_radius {
                return None;
            }
            radius = (radius * 2.0).min(max_radius);
        }
    }

    /// Grows a grid from `seed`; `None` when the seed has no neighbour along one of its lines.
    fn grow(&self, seed: usize, limit: usize) -> Option<BTreeMap<(i32, i32), Cell>> {
        let [u0, v0] = self.candidates[seed].lines;
        let mut cells = BTreeMap::new();
        let mut used = vec![false; self.candidates.len()];
        cells.insert(
            (0, 0),
            Cell {
                candidate: seed,
                u: u0,
                v: v0,
            },
        );
        used[seed] = true;
        let seed_polarity = self.polarity(self.candidates[seed].p, u0, v0);
        if seed_polarity.abs() < self.min_contrast {
            return None;
        }
        let seed_sign = seed_polarity.signum();
        // The nearest neighbours along the seed's lines; one much farther than the others is
        // clutter beyond the board's edge, not the next corner.
        let mut found: Vec<((i32, i32), usize, f64)> = Vec::new();
        for (cell, direction) in [
            ((1, 0), u0),
            ((-1, 0), scale(u0, -1.0)),
            ((0, 1), v0),
            ((0, -1), scale(v0, -1.0)),
        ] {
            if let Some(n) = self.seed_neighbour(seed, direction) {
                let distance = norm(sub(self.candidates[n].p, self.candidates[seed].p));
                found.push((cell, n, distance));
            }
        }
        let axis_step = |on_u: bool| {
            found
                .iter()
                .filter(|(cell, _, _)| (cell.1 == 0) == on_u)
                .map(|&(_, _, d)| d)
                .fold(f64::INFINITY, f64::min)
        };
        let (step_u, step_v) = (axis_step(true), axis_step(false));
        let mut on_u = false;
        let mut on_v = false;
        for &(cell, n, distance) in &found {
            let (own, other) = if cell.1 == 0 {
                (step_u, step_v)
            } else {
                (step_v, step_u)
            };
            if distance > SEED_MAX_SIDE_RATIO * own || distance > SEED_MAX_AXIS_RATIO * other {
                continue;
            }
            if used[n] {
                continue;
            }
            let Some(accepted) = self.accept(&cells, cell, n, seed_sign) else {
                continue;
            };
            cells.insert(cell, accepted);
            used[n] = true;
            if cell.1 == 0 {
                on_u = true;
            } else {
                on_v = true;
            }
        }
        if !(on_u && on_v) {
            return None;
        }

        let mut tried: BTreeMap<(i32, i32), usize> = BTreeMap::new();
        loop {
            let mut frontier: Vec<(i32, i32)> = Vec::new();
            for &(i, j) in cells.keys() {
                for cell in [(i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)] {
                    if !cells.contains_key(&cell) && !frontier.contains(&cell) {
                        frontier.push(cell);
                    }
                }
            }
            frontier.sort_unstable();
            let mut grew = false;
            for cell in frontier {
                if cells.len() >= limit {
                    return Some(cells);
                }
                let Some((predicted, support, step)) = predict(&cells, self.candidates, cell)
                else {
                    continue;
                };
                if tried.get(&cell).is_some_and(|&s| s >= support) {
                    continue;
                }
                tried.insert(cell, support);
                let radius = PREDICTION_RADIUS_FRACTION * step;
                let mut nearest: Option<(f64, usize)> = None;
                self.buckets.for_each_near(predicted, radius, |i| {
                    if used[i] {
                        return;
                    }
                    let distance = norm(sub(self.candidates[i].p, predicted));
                    if distance <= radius && nearest.is_none_or(|(d, _)| distance < d) {
                        nearest = Some((distance, i));
                    }
                });
                let Some((_, n)) = nearest else {
                    continue;
                };
                let Some(accepted) = self.accept(&cells, cell, n, seed_sign) else {
                    continue;
                };
                cells.insert(cell, accepted);
                used[n] = true;
                grew = true;
            }
            if !grew {
                return Some(cells);
            }
        }
    }

    /// Checks candidate `n` for grid cell `cell` against its filled neighbours: matching lines,
    /// links along them, and the checkering's polarity.
    fn accept(
        &self,
        cells: &BTreeMap<(i32, i32), Cell>,
        cell: (i32, i32),
        n: usize,
        seed_sign: f64,
    ) -> Option<Cell> {
        let (i, j) = cell;
        let p = self.candidates[n].p;
        let neighbours = [
            ((i - 1, j), true, true),
            ((i + 1, j), true, false),
            ((i, j - 1), false, true),
            ((i, j + 1), false, false),
        ];
        let mut axes = None;
        for &(at, _, _) in &neighbours {
            if let Some(neighbour) = cells.get(&at) {
                axes = Some(self.oriented_axes(n, neighbour.u, neighbour.v)?);
                break;
            }
        }
        let (u, v) = axes?;
        for &(at, along_u, before) in &neighbours {
            let Some(neighbour) = cells.get(&at) else {
                continue;
            };
            self.oriented_axes(n, neighbour.u, neighbour.v)?;
            let q = self.candidates[neighbour.candidate].p;
            let (from, to) = if before { (q, p) } else { (p, q) };
            let (mine, theirs) = if along_u {
                (u, neighbour.u)
            } else {
                (v, neighbour.v)
            };
            if !Self::runs_along(from, to, mine) || !Self::runs_along(from, to, theirs) {
                return None;
            }
        }
        let polarity = self.polarity(p, u, v);
        let expected = if (i + j).rem_euclid(2) == 0 {
            seed_sign
        } else {
            -seed_sign
        };
        if polarity * expected < self.min_contrast {
            return None;
        }
        Some(Cell { candidate: n, u, v })
    }
}

/// The predicted position of `cell`: the mean of the extrapolations along its row and column
/// (from the last two corners) and of the parallelograms of its squares (from three corners),
/// with the number of predictions and the local step.
fn predict(
    cells: &BTreeMap<(i32, i32), Cell>,
    candidates: &[Candidate],
    cell: (i32, i32),
) -> Option<([f64; 2], usize, f64)> {
    let (i, j) = cell;
    let at = |c: (i32, i32)| cells.get(&c).map(|cell| candidates[cell.candidate].p);
    let mut sum = [0.0, 0.0];
    let mut count = 0usize;
    for (di, dj) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
        if let (Some(a), Some(b)) = (at((i - di, j - dj)), at((i - 2 * di, j - 2 * dj))) {
            sum = add(sum, sub(scale(a, 2.0), b));
            count += 1;
        }
    }
    for (di, dj) in [(1, 1), (1, -1), (-1, 1), (-1, -1)] {
        if let (Some(a), Some(b), Some(c)) =
            (at((i - di, j)), at((i, j - dj)), at((i - di, j - dj)))
        {
            sum = add(sum, sub(add(a, b), c));
            count += 1;
        }
    }
    if count == 0 {
        return None;
    }
    let predicted = scale(sum, 1.0 / count as f64);
    let step = [(i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1)]
        .iter()
        .filter_map(|&c| at(c))
        .map(|q| norm(sub(q, predicted)))
        .fold(f64::INFINITY, f64::min);
    step.is_finite().then_some((predicted, count, step))
}

// ---------------------------------------------------------------------------------------------
// Refinement and labeling
// ---------------------------------------------------------------------------------------------

/// Refines a level's grid down the pyramid to full resolution; returns full-resolution points.
///
/// On the coarser levels the window is a quarter of the local step (2 to 5 px); at full
/// resolution it is the caller's, narrowed to half the local step where the squares are smaller
/// than that, so that no window reaches the neighbouring corners.
fn refine_down(
    pyramid: &[Plane],
    level: usize,
    grid: &Grid,
    options: &SubPixOptions,
) -> Vec<[f64; 2]> {
    let mut points = grid.points.clone();
    let mut current = level;
    loop {
        let steps = local_steps(grid.width, grid.height, &points);
        if current == 0 {
            let halves: Vec<u32> = steps
                .iter()
                .map(|&step| {
                    let fits = (FINAL_WINDOW_STEP_FRACTION * step).floor().max(1.0) as u32;
                    options.half_window_px.min(fits)
                })
                .collect();
            refine_with_windows(&pyramid[0], &mut points, &halves, options);
            return points;
        }
        let halves: Vec<u32> = steps
            .iter()
            .map(|&step| {
                (CASCADE_WINDOW_STEP_FRACTION * step)
                    .floor()
                    .clamp(CASCADE_MIN_HALF_WINDOW_PX, CASCADE_MAX_HALF_WINDOW_PX)
                    as u32
            })
            .collect();
        let cascade = SubPixOptions {
            half_window_px: CASCADE_MAX_HALF_WINDOW_PX as u32,
            zero_zone_half_px: None,
            max_iterations: CASCADE_ITERATIONS,
            epsilon_px: CASCADE_EPSILON_PX,
        };
        refine_with_windows(&pyramid[current], &mut points, &halves, &cascade);
        for p in &mut points {
            *p = [2.0 * p[0] + 0.5, 2.0 * p[1] + 0.5];
        }
        current -= 1;
    }
}

/// `cornerSubPix` with a half window for each corner (the zero zone shrunk to fit).
fn refine_with_windows(
    plane: &Plane,
    points: &mut [[f64; 2]],
    halves: &[u32],
    options: &SubPixOptions,
) {
    let mut distinct = halves.to_vec();
    distinct.sort_unstable();
    distinct.dedup();
    for half in distinct {
        let mut subset: Vec<[f64; 2]> = Vec::new();
        for (p, &h) in points.iter().zip(halves) {
            if h == half {
                subset.push(*p);
            }
        }
        let narrowed = SubPixOptions {
            half_window_px: half,
            zero_zone_half_px: options.zero_zone_half_px.filter(|&zero| zero < half),
            ..*options
        };
        refine_on_plane(plane, &mut subset, &narrowed);
        let mut refined = subset.into_iter();
        for (p, &h) in points.iter_mut().zip(halves) {
            if h == half
                && let Some(q) = refined.next()
            {
                *p = q;
            }
        }
    }
}

/// For each grid point, the distance to its nearest grid neighbour.
fn local_steps(width: usize, height: usize, points: &[[f64; 2]]) -> Vec<f64> {
    let mut steps = vec![f64::INFINITY; points.len()];
    for b in 0..height {
        for a in 0..width {
            let i = b * width + a;
            for j in [
                (a + 1 < width).then(|| i + 1),
                (b + 1 < height).then(|| i + width),
            ]
            .into_iter()
            .flatten()
            {
                let d = norm(sub(points[j], points[i]));
                steps[i] = steps[i].min(d);
                steps[j] = steps[j].min(d);
            }
        }
    }
    steps
}

/// `cornerSubPix` on a plane; corners must be inside it.
fn refine_on_plane(
    plane: &Plane,
    corners: &mut [[f64; 2]],
    options: &SubPixOptions,
) -> RefineSummary {
    let half = options.half_window_px as usize;
    let side = 2 * half + 1;
    let h = f64::from(options.half_window_px);
    let mut mask = vec![0.0f64; side * side];
    for (i, row) in mask.chunks_mut(side).enumerate() {
        let y = (i as f64 - h) / h;
        let vy = (-y * y).exp();
        for (j, m) in row.iter_mut().enumerate() {
            let x = (j as f64 - h) / h;
            *m = vy * (-x * x).exp();
        }
    }
    if let Some(zero) = options.zero_zone_half_px {
        let zero = zero as usize;
        for i in half - zero..=half + zero {
            for j in half - zero..=half + zero {
                mask[i * side + j] = 0.0;
            }
        }
    }
    let max_iterations = options.max_iterations.min(SUBPIX_MAX_ITERATIONS);
    let epsilon2 = options.epsilon_px * options.epsilon_px;
    let (width, height) = (plane.width as f64, plane.height as f64);
    let patch_side = side + 2;
    let mut patch = vec![0.0f64; patch_side * patch_side];
    let mut summary = RefineSummary::default();
    for corner in corners.iter_mut() {
        let start = *corner;
        let mut c = start;
        let mut iterations = 0;
        let mut shift2 = f64::INFINITY;
        let mut abandoned = false;
        while iterations < max_iterations {
            // The window plus a one-pixel rim for the central differences.
            for (r, row) in patch.chunks_mut(patch_side).enumerate() {
                let y = c[1] + r as f64 - h - 1.0;
                for (q, value) in row.iter_mut().enumerate() {
                    *value = plane.bilinear(c[0] + q as f64 - h - 1.0, y);
                }
            }
            let (mut a, mut b, mut cc, mut bb1, mut bb2) = (0.0, 0.0, 0.0, 0.0, 0.0);
            for i in 0..side {
                let py = i as f64 - h;
                for j in 0..side {
                    let m = mask[i * side + j];
                    let centre = (i + 1) * patch_side + j + 1;
                    let gx = patch[centre + 1] - patch[centre - 1];
                    let gy = patch[centre + patch_side] - patch[centre - patch_side];
                    let gxx = gx * gx * m;
                    let gxy = gx * gy * m;
                    let gyy = gy * gy * m;
                    let px = j as f64 - h;
                    a += gxx;
                    b += gxy;
                    cc += gyy;
                    bb1 += gxx * px + gxy * py;
                    bb2 += gxy * px + gyy * py;
                }
            }
            let det = a * cc - b * b;
            if det.abs() <= f64::EPSILON * f64::EPSILON {
                abandoned = iterations == 0;
                break;
            }
            let next = [
                c[0] + (cc * bb1 - b * bb2) / det,
                c[1] + (a * bb2 - b * bb1) / det,
            ];
            shift2 = (next[0] - c[0]).powi(2) + (next[1] - c[1]).powi(2);
            c = next;
            iterations += 1;
            if c[0] < 0.0 || c[0] >= width || c[1] < 0.0 || c[1] >= height {
                abandoned = true;
                break;
            }
            if shift2 <= epsilon2 {
                break;
            }
        }
        if abandoned || (c[0] - start[0]).abs() > h || (c[1] - start[1]).abs() > h {
            *corner = start;
            summary.left_unchanged += 1;
        } else {
            *corner = c;
            if shift2 > epsilon2 {
                summary.not_converged += 1;
            }
        }
    }
    summary
}

/// Labels a full-resolution grid by the rules of [`find_chessboard_corners`]; `None` when the grid
/// folds.
fn label(grid: &Grid, size: BoardSize, full: &Plane) -> Option<Vec<[f64; 2]>> {
    if !grid.consistently_oriented() {
        return None;
    }
    let (w, h) = (grid.width, grid.height);
    // Which grid squares are dark: the balance of the diagonals at every corner, alternating.
    let mut balance = 0.0;
    for b in 0..h {
        for a in 0..w {
            let p = grid.at(a, b);
            let u = if a + 1 < w {
                sub(grid.at(a + 1, b), p)
            } else {
                sub(p, grid.at(a - 1, b))
            };
            let v = if b + 1 < h {
                sub(grid.at(a, b + 1), p)
            } else {
                sub(p, grid.at(a, b - 1))
            };
            let d1 = scale(add(u, v), COLOUR_SAMPLE_FRACTION);
            let d2 = scale(sub(u, v), COLOUR_SAMPLE_FRACTION);
            let q = full.sample(add(p, d1)) + full.sample(sub(p, d1))
                - full.sample(add(p, d2))
                - full.sample(sub(p, d2));
            balance += if (a + b) % 2 == 0 { q } else { -q };
        }
    }
    // Grid square (a, b) (corners (a, b) to (a + 1, b + 1)) is dark iff (a + b) is even == even_dark.
    let even_dark = balance < 0.0;

    let (columns, rows) = (size.columns as usize, size.rows as usize);
    struct Labelling {
        corners: Vec<[f64; 2]>,
        dark: bool,
    }
    let mut labellings = Vec::new();
    for transposed in [false, true] {
        let (span_c, span_r) = if transposed { (h, w) } else { (w, h) };
        if span_c != columns || span_r != rows {
            continue;
        }
        for flip_c in [false, true] {
            for flip_r in [false, true] {
                let to_grid = |c: usize, r: usize| {
                    let c = if flip_c { columns - 1 - c } else { c };
                    let r = if flip_r { rows - 1 - r } else { r };
                    if transposed { (r, c) } else { (c, r) }
                };
                let mut corners = Vec::with_capacity(columns * rows);
                for r in 0..rows {
                    for c in 0..columns {
                        let (a, b) = to_grid(c, r);
                        corners.push(grid.at(a, b));
                    }
                }
                let e_x = sub(corners[1], corners[0]);
                let e_y = sub(corners[columns], corners[0]);
                if cross(e_x, e_y) <= 0.0 {
                    continue;
                }
                let cells = [to_grid(0, 0), to_grid(1, 0), to_grid(0, 1), to_grid(1, 1)];
                let sa = cells.iter().map(|c| c.0).min().unwrap_or(0);
                let sb = cells.iter().map(|c| c.1).min().unwrap_or(0);
                let dark = ((sa + sb) % 2 == 0) == even_dark;
                labellings.push(Labelling { corners, dark });
            }
        }
    }
    let any_dark = labellings.iter().any(|l| l.dark);
    let any_light = labellings.iter().any(|l| !l.dark);
    let mut best: Option<(f64, Vec<[f64; 2]>)> = None;
    for l in labellings {
        if any_dark && any_light && !l.dark {
            continue;
        }
        let distance = norm(l.corners[0]);
        if best.as_ref().is_none_or(|(d, _)| distance < *d) {
            best = Some((distance, l.corners));
        }
    }
    best.map(|(_, corners)| corners)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests fail loudly on a broken fixture")]
mod tests {
    use super::*;
    use crate::vision::camera::{CameraModel, Distortion, Intrinsics};
    use nalgebra::{Matrix3, Rotation3, Vector3};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    const NINE_BY_SIX: BoardSize = BoardSize {
        columns: 9,
        rows: 6,
    };

    /// OpenCV's 26 sample views of its 9 × 6 board (tests/data/opencv/README.md).
    const OPENCV_VIEWS: [(&str, &[u8]); 26] = [
        (
            "left01",
            include_bytes!("../../../../tests/data/opencv/left01.jpg"),
        ),
        (
            "left02",
            include_bytes!("../../../../tests/data/opencv/left02.jpg"),
        ),
        (
            "left03",
            include_bytes!("../../../../tests/data/opencv/left03.jpg"),
        ),
        (
            "left04",
            include_bytes!("../../../../tests/data/opencv/left04.jpg"),
        ),
        (
            "left05",
            include_bytes!("../../../../tests/data/opencv/left05.jpg"),
        ),
        (
            "left06",
            include_bytes!("../../../../tests/data/opencv/left06.jpg"),
        ),
        (
            "left07",
            include_bytes!("../../../../tests/data/opencv/left07.jpg"),
        ),
        (
            "left08",
            include_bytes!("../../../../tests/data/opencv/left08.jpg"),
        ),
        (
            "left09",
            include_bytes!("../../../../tests/data/opencv/left09.jpg"),
        ),
        (
            "left11",
            include_bytes!("../../../../tests/data/opencv/left11.jpg"),
        ),
        (
            "left12",
            include_bytes!("../../../../tests/data/opencv/left12.jpg"),
        ),
        (
            "left13",
            include_bytes!("../../../../tests/data/opencv/left13.jpg"),
        ),
        (
            "left14",
            include_bytes!("../../../../tests/data/opencv/left14.jpg"),
        ),
        (
            "right01",
            include_bytes!("../../../../tests/data/opencv/right01.jpg"),
        ),
        (
            "right02",
            include_bytes!("../../../../tests/data/opencv/right02.jpg"),
        ),
        (
            "right03",
            include_bytes!("../../../../tests/data/opencv/right03.jpg"),
        ),
        (
            "right04",
            include_bytes!("../../../../tests/data/opencv/right04.jpg"),
        ),
        (
            "right05",
            include_bytes!("../../../../tests/data/opencv/right05.jpg"),
        ),
        (
            "right06",
            include_bytes!("../../../../tests/data/opencv/right06.jpg"),
        ),
        (
            "right07",
            include_bytes!("../../../../tests/data/opencv/right07.jpg"),
        ),
        (
            "right08",
            include_bytes!("../../../../tests/data/opencv/right08.jpg"),
        ),
        (
            "right09",
            include_bytes!("../../../../tests/data/opencv/right09.jpg"),
        ),
        (
            "right11",
            include_bytes!("../../../../tests/data/opencv/right11.jpg"),
        ),
        (
            "right12",
            include_bytes!("../../../../tests/data/opencv/right12.jpg"),
        ),
        (
            "right13",
            include_bytes!("../../../../tests/data/opencv/right13.jpg"),
        ),
        (
            "right14",
            include_bytes!("../../../../tests/data/opencv/right14.jpg"),
        ),
    ];

    /// OpenCV 5.1's corners of left01.jpg: `findChessboardCorners` then `cornerSubPix` with a
    /// (5, 5) window, no zero zone, 100 iterations and ε = 1e-5 px (converged), run on the pixels
    /// the `image` crate decodes (libjpeg differs by ±1 grey level in 0.7 % of the pixels).
    /// OpenCV's labeling of this view is the one of our rules.
    const LEFT01_OPENCV: [[f64; 2]; 54] = [
        [244.4269, 94.1644],
        [274.4156, 92.1930],
        [305.4703, 90.3436],
        [338.2988, 88.8940],
        [371.6703, 87.9113],
        [406.4744, 86.7771],
        [441.6205, 86.3192],
        [477.6333, 86.2984],
        [513.7899, 86.5475],
        [244.9056, 126.2445],
        [274.7749, 124.8997],
        [306.0701, 124.0425],
        [338.6103, 123.1627],
        [372.1825, 122.2314],
        [406.6304, 122.1892],
        [442.1039, 122.0842],
        [478.0167, 122.2024],
        [514.2389, 122.7930],
        [245.3699, 158.2778],
        [275.3085, 158.1280],
        [306.5194, 157.6294],
        [338.8930, 157.4408],
        [372.4009, 157.4035],
        [406.7912, 157.5177],
        [442.0804, 157.8143],
        [477.8287, 158.3651],
        [513.8748, 159.3828],
        [246.3794, 190.3617],
        [275.8157, 190.5652],
        [307.1617, 191.0358],
        [339.2752, 191.5572],
        [372.4866, 191.9940],
        [406.7203, 192.4494],
        [441.7342, 193.6496],
        [477.4264, 194.3466],
        [513.1277, 195.5744],
        [247.3751, 222.2631],
        [276.9103, 223.3993],
        [307.5421, 224.2985],
        [339.5146, 225.3755],
        [372.6703, 226.3360],
        [406.6016, 227.6149],
        [441.2706, 228.5936],
        [476.7088, 230.0595],
        [511.8209, 231.5565],
        [248.8259, 253.6115],
        [277.6197, 255.0913],
        [308.5101, 256.5588],
        [340.0391, 258.2705],
        [372.7088, 259.9221],
        [406.1904, 261.6561],
        [440.4958, 263.2231],
        [475.3164, 264.6566],
        [510.3770, 266.2281],
    ];

    fn decode(bytes: &[u8]) -> GrayImage {
        image::load_from_memory(bytes).unwrap().to_luma8()
    }

    fn find(image: &GrayImage, size: BoardSize) -> Result<Vec<[f64; 2]>, ChessboardError> {
        find_chessboard_corners(image, size, &DetectOptions::default())
    }

    fn largest_difference(a: &[[f64; 2]], b: &[[f64; 2]]) -> f64 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(p, q)| norm(sub(*p, *q)))
            .fold(0.0, f64::max)
    }

    /// Checks the labeling rules and that the corners form a regular grid: rows and columns
    /// without kinks, steps changing slowly, every square the same way round.
    fn assert_consistent_grid(corners: &[[f64; 2]], size: BoardSize, what: &str) {
        let (columns, rows) = (size.columns as usize, size.rows as usize);
        assert_eq!(corners.len(), columns * rows, "{what}");
        let at = |c: usize, r: usize| corners[r * columns + c];
        let e_x = sub(at(1, 0), at(0, 0));
        let e_y = sub(at(0, 1), at(0, 0));
        assert!(cross(e_x, e_y) > 0.0, "{what}: mirrored labeling");
        for r in 0..rows {
            for c in 0..columns {
                if c + 1 < columns && r + 1 < rows {
                    let along = sub(at(c + 1, r), at(c, r));
                    let down = sub(at(c, r + 1), at(c, r));
                    assert!(cross(along, down) > 0.0, "{what}: square ({c}, {r}) turned");
                }
                for (previous, next) in [
                    (
                        c.checked_sub(1).map(|c| at(c, r)),
                        (c + 1 < columns).then(|| at(c + 1, r)),
                    ),
                    (
                        r.checked_sub(1).map(|r| at(c, r)),
                        (r + 1 < rows).then(|| at(c, r + 1)),
                    ),
                ] {
                    let (Some(previous), Some(next)) = (previous, next) else {
                        continue;
                    };
                    let before = sub(at(c, r), previous);
                    let after = sub(next, at(c, r));
                    let ratio = norm(after) / norm(before);
                    let cos = dot(before, after) / (norm(before) * norm(after));
                    assert!(
                        (0.7..1.45).contains(&ratio),
                        "{what}: step ratio {ratio} at ({c}, {r})"
                    );
                    assert!(cos > 0.15_f64.cos(), "{what}: kink at ({c}, {r})");
                }
            }
        }
    }

    /// The mean grey level around the centre of the square whose corners are the four given.
    fn square_grey(image: &GrayImage, corners: [[f64; 2]; 4]) -> f64 {
        let plane = Plane::from_gray(image);
        let centre = scale(corners.iter().fold([0.0, 0.0], |s, p| add(s, *p)), 0.25);
        let mut sum = 0.0;
        for p in corners {
            sum += plane.sample(add(centre, scale(sub(p, centre), 0.3)));
        }
        sum / 4.0
    }

    /// Rule 2 on a 9 × 6 board: the square next to corner 0 (diagonally inwards, the same colour as
    /// the outward one) is darker than its neighbour along the first row.
    fn assert_corner_zero_dark(image: &GrayImage, corners: &[[f64; 2]], what: &str) {
        let first = square_grey(image, [corners[0], corners[1], corners[10], corners[9]]);
        let second = square_grey(image, [corners[1], corners[2], corners[11], corners[10]]);
        assert!(
            first < second,
            "{what}: square at corner 0 {first} not darker than {second}"
        );
    }

    #[test]
    fn left01_matches_opencv() {
        let image = decode(OPENCV_VIEWS[0].1);
        let corners = find(&image, NINE_BY_SIX).unwrap();
        // Same labels as OpenCV; within ε = 0.01 px of OpenCV's converged corners.
        let difference = largest_difference(&corners, &LEFT01_OPENCV);
        assert!(difference < 0.02, "largest difference {difference} px");
        // Converged like OpenCV's, the refinement agrees to float precision.
        let mut converged = corners.clone();
        let tight = SubPixOptions {
            max_iterations: 100,
            epsilon_px: 1e-5,
            ..SubPixOptions::default()
        };
        let summary = refine_corners(&image, &mut converged, &tight).unwrap();
        assert_eq!(summary, RefineSummary::default());
        let difference = largest_difference(&converged, &LEFT01_OPENCV);
        assert!(difference < 1e-3, "largest difference {difference} px");
    }

    fn check_opencv_views(views: &[(&str, &[u8])]) {
        for &(name, bytes) in views {
            let image = decode(bytes);
            let corners = find(&image, NINE_BY_SIX).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_consistent_grid(&corners, NINE_BY_SIX, name);
            assert_corner_zero_dark(&image, &corners, name);
        }
    }

    #[test]
    fn every_left_opencv_view_is_found() {
        check_opencv_views(&OPENCV_VIEWS[..13]);
    }

    #[test]
    fn every_right_opencv_view_is_found() {
        check_opencv_views(&OPENCV_VIEWS[13..]);
    }

    #[test]
    fn a_wrong_size_is_not_found_in_a_real_view() {
        let image = decode(OPENCV_VIEWS[0].1);
        for (columns, rows, found) in [
            (8, 6, (9, 6)),
            (9, 7, (9, 6)),
            (9, 5, (9, 6)),
            (5, 8, (6, 9)),
        ] {
            let error = find(&image, BoardSize { columns, rows }).unwrap_err();
            let ChessboardError::NotFound { reason, .. } = error else {
                panic!("{columns}×{rows}: {error}");
            };
            let (columns, rows) = found;
            assert_eq!(
                reason,
                NotFoundReason::WrongSize { columns, rows },
                "{error}"
            );
        }
        // 6 × 9 is the same board seen turned by a quarter: found, labelled the 6 × 9 way.
        let six_by_nine = BoardSize {
            columns: 6,
            rows: 9,
        };
        let corners = find(&image, six_by_nine).unwrap();
        assert_consistent_grid(&corners, six_by_nine, "6×9");
    }

    // ---- Synthetic views -----------------------------------------------------------------

    /// Grey level of the dark squares and of the paper.
    const DARK: f64 = 35.0;
    const LIGHT: f64 = 215.0;

    /// A printed board in front of a camera, and how its picture is spoiled.
    #[derive(Debug, Clone)]
    struct Scene {
        camera: CameraModel,
        size: BoardSize,
        square_mm: f64,
        /// Board frame → camera frame: `camera = rotation · board + translation` (board z = 0).
        rotation: Rotation3<f64>,
        translation_mm: Vector3<f64>,
        /// A wooden plate with rails behind the board instead of a flat grey.
        clutter: bool,
        /// Illumination gain at the left and at the right edge.
        light: (f64, f64),
        blur_sigma_px: f64,
        noise_sigma: f64,
        seed: u64,
    }

    impl Scene {
        /// A board whose centre is at `centre_mm` (camera frame), turned by `roll_deg` in its
        /// plane and then tilted by `tilt_x_deg` and `tilt_y_deg`.
        fn new(
            camera: CameraModel,
            size: BoardSize,
            square_mm: f64,
            centre_mm: [f64; 3],
            [roll_deg, tilt_x_deg, tilt_y_deg]: [f64; 3],
        ) -> Self {
            let rotation = Rotation3::from_axis_angle(&Vector3::y_axis(), tilt_y_deg.to_radians())
                * Rotation3::from_axis_angle(&Vector3::x_axis(), tilt_x_deg.to_radians())
                * Rotation3::from_axis_angle(&Vector3::z_axis(), roll_deg.to_radians());
            let middle = Vector3::new(
                f64::from(size.columns - 1) * square_mm / 2.0,
                f64::from(size.rows - 1) * square_mm / 2.0,
                0.0,
            );
            let translation_mm = Vector3::from(centre_mm) - rotation * middle;
            Self {
                camera,
                size,
                square_mm,
                rotation,
                translation_mm,
                clutter: false,
                light: (1.0, 1.0),
                blur_sigma_px: 0.7,
                noise_sigma: 2.0,
                seed: 1,
            }
        }

        fn pixel_of(&self, board_mm: [f64; 2]) -> Option<[f64; 2]> {
            let p =
                self.rotation * Vector3::new(board_mm[0], board_mm[1], 0.0) + self.translation_mm;
            self.camera.project([p.x, p.y, p.z])
        }

        /// The true inner corners, row-major.
        fn truth(&self) -> Vec<[f64; 2]> {
            let mut out = Vec::new();
            for r in 0..self.size.rows {
                for c in 0..self.size.columns {
                    let board = [f64::from(c) * self.square_mm, f64::from(r) * self.square_mm];
                    out.push(self.pixel_of(board).unwrap());
                }
            }
            out
        }

        /// The paper's grey level at a board point, `None` off the paper (one square of white
        /// margin around the squares).
        fn paper(&self, [x, y]: [f64; 2]) -> Option<f64> {
            let s = self.square_mm;
            let (columns, rows) = (f64::from(self.size.columns), f64::from(self.size.rows));
            if x < -2.0 * s || y < -2.0 * s || x >= (columns + 1.0) * s || y >= (rows + 1.0) * s {
                return None;
            }
            if x < -s || y < -s || x >= columns * s || y >= rows * s {
                return Some(LIGHT);
            }
            let a = (x / s).floor() as i64 + 1;
            let b = (y / s).floor() as i64 + 1;
            Some(if (a + b) % 2 == 0 { DARK } else { LIGHT })
        }

        /// The background's grey level: flat grey, or a wooden plate (a 256-pixel tile of grain)
        /// with two rails across it, each a bright head and a dark shadow.
        fn background(&self, width: usize, height: usize) -> Plane {
            let mut plane = Plane {
                width,
                height,
                data: vec![128.0; width * height],
            };
            if !self.clutter {
                return plane;
            }
            const TILE: usize = 256;
            let mut tile = vec![0.0f32; TILE * TILE];
            for (k, t) in tile.iter_mut().enumerate() {
                let (x, y) = ((k % TILE) as f64, (k / TILE) as f64);
                let grain = 0.8 * x + 0.6 * y + 9.0 * (0.011 * y + 0.004 * x).sin();
                *t = (125.0
                    + 22.0 * (std::f64::consts::TAU * grain / 19.0).sin()
                    + 8.0 * (0.37 * x + 0.23 * y).sin()) as f32;
            }
            for y in 0..height {
                let row = y * width;
                let tile_row = (y % TILE) * TILE;
                let mut x = 0;
                while x < width {
                    plane.data[row + x] = tile[tile_row + x % TILE];
                    x += 1;
                }
                // The rails: y = rail · height + 0.05 x, a head 8 px wide and a shadow below it.
                for rail in [0.3, 0.36] {
                    for (from, to, grey) in [(-4.0, 4.0, 205.0), (4.0, 9.0, 45.0)] {
                        let x_of = |d: f64| (y as f64 - d - rail * height as f64) / 0.05;
                        let lo = x_of(to).ceil().clamp(0.0, width as f64) as usize;
                        let hi = x_of(from).ceil().clamp(0.0, width as f64) as usize;
                        for v in &mut plane.data[row + lo..row + hi] {
                            *v = grey;
                        }
                    }
                }
            }
            plane
        }

        fn render(&self) -> GrayImage {
            let intrinsics = self.camera.intrinsics;
            let (width, height) = (intrinsics.width_px as usize, intrinsics.height_px as usize);
            let gain = |x: f64| self.light.0 + (self.light.1 - self.light.0) * x / width as f64;
            let mut plane = self.background(width, height);
            let gains: Vec<f32> = (0..width).map(|x| gain(x as f64) as f32).collect();
            let mut i = 0;
            while i < plane.data.len() {
                plane.data[i] *= gains[i % width];
                i += 1;
            }
            // The paper's bounding box in the image, from its outline.
            let s = self.square_mm;
            let (columns, rows) = (f64::from(self.size.columns), f64::from(self.size.rows));
            let (x0, y0, x1, y1) = (-2.0 * s, -2.0 * s, (columns + 1.0) * s, (rows + 1.0) * s);
            let mut lo = [f64::INFINITY; 2];
            let mut hi = [f64::NEG_INFINITY; 2];
            for k in 0..=64 {
                let t = f64::from(k) / 64.0;
                for board in [
                    [x0 + t * (x1 - x0), y0],
                    [x0 + t * (x1 - x0), y1],
                    [x0, y0 + t * (y1 - y0)],
                    [x1, y0 + t * (y1 - y0)],
                ] {
                    if let Some(p) = self.pixel_of(board) {
                        lo = [lo[0].min(p[0]), lo[1].min(p[1])];
                        hi = [hi[0].max(p[0]), hi[1].max(p[1])];
                    }
                }
            }
            let margin = 4.0 + 3.0 * self.blur_sigma_px;
            let bx0 = (lo[0] - margin).floor().clamp(0.0, width as f64) as usize;
            let by0 = (lo[1] - margin).floor().clamp(0.0, height as f64) as usize;
            let bx1 = (hi[0] + margin).ceil().clamp(0.0, width as f64) as usize;
            let by1 = (hi[1] + margin).ceil().clamp(0.0, height as f64) as usize;
            if bx1 > bx0 && by1 > by0 {
                self.render_paper(&mut plane, [bx0, by0, bx1, by1], &gain);
            }
            // Additive Gaussian noise (a table of normals indexed by xorshift), then 8 bits.
            let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
            let normals: Vec<f64> = (0..4096)
                .map(|_| {
                    let u1: f64 = 1.0 - rng.random::<f64>();
                    let u2: f64 = rng.random::<f64>();
                    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
                })
                .collect();
            let mut state = rng.random::<u64>() | 1;
            let mut bytes = vec![0u8; width * height];
            let mut i = 0;
            while i < bytes.len() {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                let noise = self.noise_sigma * normals[(state >> 52) as usize];
                bytes[i] = (f64::from(plane.data[i]) + noise + 0.5).clamp(0.0, 255.0) as u8;
                i += 1;
            }
            GrayImage::from_raw(width as u32, height as u32, bytes).unwrap()
        }

        /// Renders the paper into the box `[x0, y0, x1, y1)`: 64 samples a pixel with an edge, the lens
        /// inverted on a 4-pixel lattice and interpolated, then the blur inside the box.
        fn render_paper(
            &self,
            plane: &mut Plane,
            [x0, y0, x1, y1]: [usize; 4],
            gain: &dyn Fn(f64) -> f64,
        ) {
            const LATTICE_PX: usize = 4;
            const SAMPLES: usize = 64;
            let m = Matrix3::from_columns(&[
                self.rotation.matrix().column(0).into_owned(),
                self.rotation.matrix().column(1).into_owned(),
                self.translation_mm,
            ]);
            let g = m.try_inverse().unwrap();
            let g = [
                g[(0, 0)],
                g[(0, 1)],
                g[(0, 2)],
                g[(1, 0)],
                g[(1, 1)],
                g[(1, 2)],
                g[(2, 0)],
                g[(2, 1)],
                g[(2, 2)],
            ];
            let nx = (x1 - x0) / LATTICE_PX + 2;
            let ny = (y1 - y0) / LATTICE_PX + 2;
            let mut lattice = Vec::with_capacity(nx * ny);
            for j in 0..ny {
                for i in 0..nx {
                    let pixel = [(x0 + i * LATTICE_PX) as f64, (y0 + j * LATTICE_PX) as f64];
                    let normalised = self.camera.normalised_from_pixel(pixel);
                    lattice.push(self.camera.undistort(normalised).unwrap_or([f64::NAN; 2]));
                }
            }
            let (bw, bh) = (x1 - x0, y1 - y0);
            let mut patch = Plane {
                width: bw,
                height: bh,
                data: vec![0.0; bw * bh],
            };
            let step = 1.0 / SAMPLES as f64;
            let lattice_step = 1.0 / LATTICE_PX as f64;
            // The paper's grey at a point of the box, `None` off the paper.
            let paper_at = |qx: f64, qy: f64| {
                let lx = (qx * lattice_step).max(0.0);
                let ly = (qy * lattice_step).max(0.0);
                let (i, j) = ((lx as usize).min(nx - 2), (ly as usize).min(ny - 2));
                let (fx, fy) = (lx - i as f64, ly - j as f64);
                let (a, b) = (lattice[j * nx + i], lattice[j * nx + i + 1]);
                let (c, d) = (lattice[(j + 1) * nx + i], lattice[(j + 1) * nx + i + 1]);
                let w = [
                    (1.0 - fx) * (1.0 - fy),
                    fx * (1.0 - fy),
                    (1.0 - fx) * fy,
                    fx * fy,
                ];
                let n0 = w[0] * a[0] + w[1] * b[0] + w[2] * c[0] + w[3] * d[0];
                let n1 = w[0] * a[1] + w[1] * b[1] + w[2] * c[1] + w[3] * d[1];
                let vz = g[6] * n0 + g[7] * n1 + g[8];
                if vz > 0.0 {
                    let vx = g[0] * n0 + g[1] * n1 + g[2];
                    let vy = g[3] * n0 + g[4] * n1 + g[5];
                    self.paper([vx / vz, vy / vz])
                } else {
                    None
                }
            };
            for y in 0..bh {
                for x in 0..bw {
                    let gain_here = gain((x + x0) as f64);
                    let behind = f64::from(plane.data[(y + y0) * plane.width + x + x0]);
                    let grey = |paper: Option<f64>| paper.map_or(behind, |g| g * gain_here);
                    let (cx, cy) = (x as f64, y as f64);
                    // A pixel whose four corners agree holds no edge (the squares are much
                    // larger than a pixel): one value; otherwise 64 samples.
                    let corner = paper_at(cx - 0.5, cy - 0.5);
                    let uniform = [(0.5, -0.5), (-0.5, 0.5), (0.5, 0.5)]
                        .iter()
                        .all(|&(dx, dy)| paper_at(cx + dx, cy + dy) == corner);
                    let value = if uniform {
                        grey(corner)
                    } else {
                        let mut sum = 0.0;
                        let mut k = 0;
                        while k < SAMPLES {
                            // N-rooks: every sample on its own row and column of the pixel, so
                            // an edge along a pixel axis moves the value in steps of 1/SAMPLES.
                            let qx = cx + (k as f64 + 0.5) * step - 0.5;
                            let qy = cy + (((k * 39) % SAMPLES) as f64 + 0.5) * step - 0.5;
                            sum += grey(paper_at(qx, qy));
                            k += 1;
                        }
                        sum / SAMPLES as f64
                    };
                    patch.data[y * bw + x] = value as f32;
                }
            }
            if self.blur_sigma_px > 0.0 {
                patch = patch.gaussian(self.blur_sigma_px);
            }
            for y in 0..bh {
                let row = &patch.data[y * bw..][..bw];
                plane.data[(y + y0) * plane.width + x0..][..bw].copy_from_slice(row);
            }
        }
    }

    /// A 640 × 480 camera with a mildly barrel-distorting lens.
    fn vga_camera() -> CameraModel {
        CameraModel {
            intrinsics: Intrinsics {
                fx_px: 620.0,
                fy_px: 620.0,
                cx_px: 319.5,
                cy_px: 239.5,
                width_px: 640,
                height_px: 480,
            },
            distortion: Distortion::BrownConrady {
                k1: -0.12,
                k2: 0.02,
                p1: 0.0,
                p2: 0.0,
                k3: 0.0,
            },
        }
    }

    /// The lab's ceiling webcams (vision::camera's tests): 3840 × 2160, fx 1500 px, k1 = −0.3.
    fn lab_camera() -> CameraModel {
        CameraModel {
            intrinsics: Intrinsics {
                fx_px: 1500.0,
                fy_px: 1500.0,
                cx_px: 1919.5,
                cy_px: 1079.5,
                width_px: 3840,
                height_px: 2160,
            },
            distortion: Distortion::BrownConrady {
                k1: -0.3,
                k2: 0.09,
                p1: 0.0005,
                p2: -0.0003,
                k3: 0.0,
            },
        }
    }

    /// A 9 × 6 board of 25 mm squares about 700 mm in front of the VGA camera (squares of about
    /// 22 px).
    fn vga_scene(angles_deg: [f64; 3]) -> Scene {
        Scene::new(
            vga_camera(),
            NINE_BY_SIX,
            25.0,
            [10.0, -5.0, 700.0],
            angles_deg,
        )
    }

    /// RMS and largest distance between found and true corners.
    fn errors(found: &[[f64; 2]], truth: &[[f64; 2]]) -> (f64, f64) {
        assert_eq!(found.len(), truth.len());
        let squares: Vec<f64> = found
            .iter()
            .zip(truth)
            .map(|(f, t)| dot(sub(*f, *t), sub(*f, *t)))
            .collect();
        let rms = (squares.iter().sum::<f64>() / squares.len() as f64).sqrt();
        (rms, squares.iter().fold(0.0f64, |m, &s| m.max(s.sqrt())))
    }

    fn assert_accurate(scene: &Scene, what: &str) -> Vec<[f64; 2]> {
        let image = scene.render();
        let found = find(&image, scene.size).unwrap_or_else(|e| panic!("{what}: {e}"));
        let (rms, max) = errors(&found, &scene.truth());
        assert!(
            rms < 0.05 && max < 0.15,
            "{what}: RMS {rms:.4} px, max {max:.4} px"
        );
        found
    }

    #[test]
    fn a_tilted_distorted_noisy_board_is_found_accurately() {
        let mut scene = vga_scene([12.0, 25.0, -20.0]);
        scene.clutter = true;
        scene.light = (0.6, 1.15);
        assert_accurate(&scene, "tilted");
    }

    #[test]
    fn a_board_turned_half_a_turn_keeps_its_labels() {
        // 9 × 6: the colours decide, so corner 0 follows the board to the bottom right.
        let scene = vga_scene([192.0, -20.0, 15.0]);
        let found = assert_accurate(&scene, "turned");
        assert!(found[0][0] > found[53][0] && found[0][1] > found[53][1]);
    }

    #[test]
    fn a_board_turned_a_quarter_keeps_its_labels() {
        // The board's rows run down the image: the labeling turns with the board.
        for roll in [83.0, -97.0] {
            assert_accurate(&vga_scene([roll, 15.0, 10.0]), &format!("roll {roll}°"));
        }
    }

    #[test]
    fn an_odd_by_odd_board_starts_at_the_top_left() {
        // 7 × 5: a half turn keeps the colours, so corner 0 is the one nearer the image origin.
        let size = BoardSize {
            columns: 7,
            rows: 5,
        };
        for roll in [8.0, 188.0] {
            let scene = Scene::new(
                vga_camera(),
                size,
                30.0,
                [0.0, 0.0, 800.0],
                [roll, 10.0, 0.0],
            );
            let image = scene.render();
            let found = find(&image, size).unwrap();
            let mut truth = scene.truth();
            if roll > 90.0 {
                truth.reverse();
            }
            let (rms, max) = errors(&found, &truth);
            assert!(
                rms < 0.05 && max < 0.15,
                "roll {roll}: RMS {rms:.4}, max {max:.4}"
            );
            assert!(found[0][0] < found[34][0] && found[0][1] < found[34][1]);
        }
    }

    #[test]
    fn other_sizes_than_the_board_are_not_found() {
        let image = vga_scene([5.0, 10.0, 0.0]).render();
        for (columns, rows) in [(8, 6), (9, 7), (9, 5), (10, 6)] {
            let error = find(&image, BoardSize { columns, rows }).unwrap_err();
            let ChessboardError::NotFound { reason, .. } = error else {
                panic!("{columns}×{rows}: {error}");
            };
            assert_eq!(
                reason,
                NotFoundReason::WrongSize {
                    columns: 9,
                    rows: 6
                },
                "{columns}×{rows}"
            );
        }
    }

    #[test]
    fn blank_and_noise_images_have_no_board() {
        let blank = GrayImage::from_pixel(640, 480, image::Luma([128]));
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let noise = GrayImage::from_fn(640, 480, |_, _| image::Luma([rng.random::<u8>()]));
        let mut wood = vga_scene([0.0, 0.0, 0.0]);
        wood.clutter = true;
        wood.translation_mm = Vector3::new(5000.0, 0.0, 900.0);
        for (what, image) in [("blank", blank), ("noise", noise), ("wood", wood.render())] {
            let error = find(&image, NINE_BY_SIX).unwrap_err();
            assert!(
                matches!(error, ChessboardError::NotFound { .. }),
                "{what}: {error}"
            );
        }
    }

    #[test]
    fn a_board_cut_by_the_border_is_not_found() {
        // Half outside on the left, half at the bottom, the last column beyond the right edge.
        for shift_mm in [[-380.0, 0.0], [0.0, 260.0], [270.0, 0.0]] {
            let mut scene = vga_scene([4.0, 10.0, 5.0]);
            scene.translation_mm += Vector3::new(shift_mm[0], shift_mm[1], 0.0);
            let outside = scene
                .truth()
                .iter()
                .filter(|p| p[0] < 0.0 || p[1] < 0.0 || p[0] > 639.0 || p[1] > 479.0)
                .count();
            assert!(
                (3..=30).contains(&outside),
                "{shift_mm:?}: {outside} corners outside"
            );
            let error = find(&scene.render(), NINE_BY_SIX).unwrap_err();
            assert!(
                matches!(error, ChessboardError::NotFound { .. }),
                "{shift_mm:?}: {error}"
            );
        }
    }

    #[test]
    fn a_small_board_in_a_4k_lab_frame_is_found_accurately() {
        // The issue's case: a 400 × 280 mm board of 40 mm squares on the plate 2250 mm below the
        // camera (1.5 mm/px, squares of about 27 px), far off-centre where the lens bends lines,
        // on a wooden plate with rails, lit unevenly.
        let mut scene = Scene::new(
            lab_camera(),
            NINE_BY_SIX,
            40.0,
            [1500.0, 850.0, 2250.0],
            [20.0, 8.0, -5.0],
        );
        scene.clutter = true;
        scene.light = (1.1, 0.7);
        scene.blur_sigma_px = 1.0;
        scene.noise_sigma = 2.0;
        assert_accurate(&scene, "4K");
    }

    #[test]
    fn random_views_are_labelled_right_or_not_at_all() {
        // Seeded random poses, sizes, blur, noise, light and backgrounds: every whole board is
        // found with the true labels, every board with corners beyond the border is rejected.
        let mut rng = ChaCha8Rng::seed_from_u64(2024);
        let (mut whole, mut partial) = (0, 0);
        while whole < 5 || partial < 3 {
            let mut camera = vga_camera();
            camera.distortion = Distortion::BrownConrady {
                k1: -0.3 * rng.random::<f64>(),
                k2: 0.0,
                p1: 0.0,
                p2: 0.0,
                k3: 0.0,
            };
            let square_px = 16.0 + 24.0 * rng.random::<f64>();
            let z = camera.intrinsics.fx_px * 25.0 / square_px;
            let (u, v) = (640.0 * rng.random::<f64>(), 480.0 * rng.random::<f64>());
            let centre = [(u - 319.5) / 620.0 * z, (v - 239.5) / 620.0 * z, z];
            let angles = [
                360.0 * rng.random::<f64>(),
                70.0 * (rng.random::<f64>() - 0.5),
                70.0 * (rng.random::<f64>() - 0.5),
            ];
            let mut scene = Scene::new(camera, NINE_BY_SIX, 25.0, centre, angles);
            scene.clutter = rng.random::<f64>() < 0.5;
            scene.light = (
                0.5 + 0.7 * rng.random::<f64>(),
                0.5 + 0.7 * rng.random::<f64>(),
            );
            scene.blur_sigma_px = 0.6 + 0.9 * rng.random::<f64>();
            scene.noise_sigma = 3.0 * rng.random::<f64>();
            let truth = scene.truth();
            let inside = |p: &[f64; 2], m: f64| {
                p[0] >= m && p[1] >= m && p[0] <= 639.0 - m && p[1] <= 479.0 - m
            };
            let is_whole = truth.iter().all(|p| inside(p, square_px));
            let is_partial = truth.iter().any(|p| !inside(p, 0.0));
            let what = format!("{scene:?}");
            if is_whole && whole < 5 {
                whole += 1;
                let found =
                    find(&scene.render(), NINE_BY_SIX).unwrap_or_else(|e| panic!("{e}: {what}"));
                let (_, max) = errors(&found, &truth);
                assert!(max < 0.5, "{max} px off: {what}");
            } else if is_partial && partial < 3 {
                partial += 1;
                let error = find(&scene.render(), NINE_BY_SIX).unwrap_err();
                assert!(
                    matches!(error, ChessboardError::NotFound { .. }),
                    "{error}: {what}"
                );
            }
        }
    }

    #[test]
    fn the_pyramid_is_searched_coarse_to_fine() {
        assert_eq!(search_levels(640, 480, 4096), vec![1, 0]);
        assert_eq!(search_levels(3840, 2160, 4096), vec![3, 2, 1, 0]);
        assert_eq!(search_levels(3840, 2160, 2048), vec![3, 2, 1]);
        assert_eq!(search_levels(300, 150, 4096), vec![0]);
        assert_eq!(search_levels(3840, 2160, 100), vec![3]);
    }

    // ---- Refinement ----------------------------------------------------------------------

    #[test]
    fn refinement_rejects_corners_off_the_image_and_bad_options() {
        let image = GrayImage::from_pixel(40, 30, image::Luma([90]));
        for bad in [[-0.1, 3.0], [40.0, 3.0], [3.0, f64::NAN]] {
            let mut corners = [[10.0, 10.0], bad];
            let error =
                refine_corners(&image, &mut corners, &SubPixOptions::default()).unwrap_err();
            assert!(matches!(
                error,
                ChessboardError::CornerOutsideImage { index: 1, .. }
            ));
            assert_eq!(corners[0], [10.0, 10.0]);
        }
        let options = SubPixOptions {
            zero_zone_half_px: Some(5),
            ..SubPixOptions::default()
        };
        let error = refine_corners(&image, &mut [[3.0, 3.0]], &options).unwrap_err();
        assert!(matches!(error, ChessboardError::InvalidOptions { .. }));
    }

    /// An anti-aliased, blurred X-junction at `centre`, its lines at 20° and 100°.
    fn x_junction(width: u32, height: u32, centre: [f64; 2]) -> GrayImage {
        let (sin, cos) = 20.0_f64.to_radians().sin_cos();
        let mut plane = Plane {
            width: width as usize,
            height: height as usize,
            data: Vec::new(),
        };
        for y in 0..height {
            for x in 0..width {
                let mut sum = 0.0f64;
                for k in 0..64 {
                    let dx = f64::from(x) + (f64::from(k % 8) + 0.5) / 8.0 - 0.5 - centre[0];
                    let dy = f64::from(y) + (f64::from(k / 8) + 0.5) / 8.0 - 0.5 - centre[1];
                    let (along, across) = (cos * dx + sin * dy, -sin * dx + cos * dy);
                    sum += if (along > 0.0) == (across > 0.0) {
                        200.0
                    } else {
                        40.0
                    };
                }
                plane.data.push((sum / 64.0) as f32);
            }
        }
        let plane = plane.gaussian(1.0);
        let bytes = plane.data.iter().map(|v| v.round() as u8).collect();
        GrayImage::from_raw(width, height, bytes).unwrap()
    }

    #[test]
    fn refinement_finds_a_corner_and_survives_the_border() {
        let truth = [20.3, 15.6];
        let image = x_junction(40, 30, truth);
        let mut corners = [[21.5, 14.5], [0.0, 0.0], [39.5, 29.5], [2.0, 28.0]];
        let summary = refine_corners(&image, &mut corners, &SubPixOptions::default()).unwrap();
        let error = norm(sub(corners[0], truth));
        assert!(error < 0.03, "{:?}: {error} px off", corners[0]);
        // The flat corners of the image have no gradient: left where they were.
        assert_eq!(summary.left_unchanged, 3);
        assert_eq!(corners[1], [0.0, 0.0]);
        // A junction 2 px from the border: the window leaves the image, the border is replicated.
        let near = [2.4, 15.6];
        let image = x_junction(40, 30, near);
        let mut corners = [[3.0, 15.0]];
        refine_corners(&image, &mut corners, &SubPixOptions::default()).unwrap();
        assert!(norm(sub(corners[0], near)) < 1.0, "{:?}", corners[0]);
    }

    // ---- Arguments -----------------------------------------------------------------------

    #[test]
    fn bad_sizes_and_small_images_are_errors() {
        let image = GrayImage::from_pixel(640, 480, image::Luma([128]));
        let error = find(
            &image,
            BoardSize {
                columns: 1,
                rows: 6,
            },
        )
        .unwrap_err();
        assert_eq!(
            error,
            ChessboardError::InvalidBoardSize {
                columns: 1,
                rows: 6
            }
        );
        let small = GrayImage::from_pixel(50, 40, image::Luma([128]));
        let error = find(&small, NINE_BY_SIX).unwrap_err();
        assert!(
            matches!(error, ChessboardError::ImageTooSmall { .. }),
            "{error}"
        );
        let error = find(&GrayImage::new(0, 0), NINE_BY_SIX).unwrap_err();
        assert!(
            matches!(error, ChessboardError::ImageTooSmall { .. }),
            "{error}"
        );
    }
}
