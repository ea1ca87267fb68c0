//! Binary masks, their morphology, connected components and blob statistics (pure).
//!
//! The foreground of a ceiling camera arrives as a [`Mask`] of cells: the reduced grid of the
//! whole image (up to 960×540 cells, one cell per 4×4 pixels of the 4K frame) or a small
//! full-resolution region of interest around a locomotive. This module cleans it and cuts it into
//! blobs.
//!
//! # Method
//!
//! - **Morphology** ([`Mask::open`], [`Mask::close`]) with the square `(2r+1)×(2r+1)` structuring
//!   element. A square is separable, so erosion and dilation are a horizontal pass followed by a
//!   vertical one; each pass keeps a running count of set cells in its window, so the cost per
//!   cell is constant whatever `r` (the binary case of van Herk / Gil–Werman). The window is
//!   clipped at the mask's border, which is OpenCV's default (`morphologyDefaultBorderValue`):
//!   the border neither erodes nor dilates anything.
//! - **Connected components** ([`components`]) in 8-connectivity from runs: every row is cut into
//!   runs of set cells, a run joins the runs of the row above that overlap it or touch it at a
//!   corner, and a union–find over runs (path halving, union by smaller index) gives the labels.
//!   One pass over the cells, one over the runs (Haralick & Shapiro, *Computer and Robot Vision*
//!   I, § 2.3).
//! - **Statistics** per blob: area, bounding box, centroid and the second central moments. Each
//!   cell counts as a unit square of uniform density, so the covariance is that of the sampled
//!   cells plus `1/12` on the diagonal; an axis-aligned `n×m` rectangle then has exactly the
//!   variances `n²/12`, `m²/12`. The [`OrientedBox`] is the rectangle with the same second
//!   moments: sides `√(12·λ)` for the eigenvalues `λ₁ ≥ λ₂` of the covariance, the long side at
//!   `θ = ½·atan2(2·μ₁₁, μ₂₀ − μ₀₂)` (Hu 1962; Jähne, *Digital Image Processing*, § 19.3). Sums
//!   are exact integers (`i128`) per run, so nothing cancels before the final division.
//! - **Weighted statistics** ([`weighted_shape`]) from a soft membership in `0..=1` over a
//!   region of interest: the same moments with each pixel weighted by its membership. When the
//!   membership is the area coverage of a shape (anti-aliasing), the centroid is that of the
//!   shape to within `c·(1 − c)/2` per partially covered pixel and exactly when opposite edges
//!   leave complementary coverages.
//!
//! Coordinates are those of the mask: integer coordinates at cell centres, `(0, 0)` the centre of
//! the top-left cell, x to the right, y down (the pixel convention of
//! [`crate::vision::camera`]).

use std::f64::consts::FRAC_PI_2;

use image::GrayImage;

/// Variance that a unit square of uniform density adds along each axis: `∫₋½^½ t² dt`.
const UNIT_CELL_VARIANCE: f64 = 1.0 / 12.0;

/// Ratio of a uniform rectangle's side squared to its variance along that side: `L² = 12·σ²`.
const RECTANGLE_SIDE2_PER_VARIANCE: f64 = 12.0;

/// Memberships at or below this count as outside the blob in [`weighted_shape`].
const MEMBERSHIP_ZERO: f32 = 0.0;

/// Errors of the mask and blob functions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum BlobError {
    /// The mask's cell values do not fill its size.
    #[error("mask of {width}×{height} cells needs {expected} values, got {actual}")]
    MaskSizeMismatch {
        width: usize,
        height: usize,
        expected: usize,
        actual: usize,
    },
    /// The membership does not fill its region of interest.
    #[error(
        "region of interest of {width}×{height} pixels needs {expected} memberships, got {actual}"
    )]
    MembershipSizeMismatch {
        width: usize,
        height: usize,
        expected: usize,
        actual: usize,
    },
    /// The cell count overflows `usize`.
    #[error("a mask of {width}×{height} cells is too large to hold")]
    TooLarge { width: usize, height: usize },
    /// Two masks combined cell by cell differ in size.
    #[error(
        "masks differ in size: {left_width}×{left_height} against {right_width}×{right_height}"
    )]
    MasksDiffer {
        left_width: usize,
        left_height: usize,
        right_width: usize,
        right_height: usize,
    },
}

/// A binary image, row-major, one flag per cell: the foreground of a background model (per
/// pixel for [`crate::vision::detect::foreground`], per grid cell for
/// [`crate::vision::detect::background`]), a track corridor, or a crop of any of them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mask {
    width: usize,
    height: usize,
    cells: Vec<bool>,
}

impl Mask {
    /// An all-clear mask.
    ///
    /// # Errors
    ///
    /// [`BlobError::TooLarge`] when `width·height` overflows.
    pub fn new(width: usize, height: usize) -> Result<Self, BlobError> {
        let cells = cell_count(width, height)?;
        Ok(Self {
            width,
            height,
            cells: vec![false; cells],
        })
    }

    /// A mask from its row-major cells.
    ///
    /// # Errors
    ///
    /// [`BlobError::MaskSizeMismatch`] when `cells` does not hold `width·height` values,
    /// [`BlobError::TooLarge`] when that product overflows.
    pub fn from_data(width: usize, height: usize, cells: Vec<bool>) -> Result<Self, BlobError> {
        let expected = cell_count(width, height)?;
        if cells.len() != expected {
            return Err(BlobError::MaskSizeMismatch {
                width,
                height,
                expected,
                actual: cells.len(),
            });
        }
        Ok(Self {
            width,
            height,
            cells,
        })
    }

    /// A mask whose cell `(x, y)` is `is_set(x, y)`.
    ///
    /// # Errors
    ///
    /// [`BlobError::TooLarge`] when `width·height` overflows.
    pub fn from_fn(
        width: usize,
        height: usize,
        mut is_set: impl FnMut(usize, usize) -> bool,
    ) -> Result<Self, BlobError> {
        let mut mask = Self::new(width, height)?;
        for (index, cell) in mask.cells.iter_mut().enumerate() {
            *cell = is_set(index % width, index / width);
        }
        Ok(mask)
    }

    /// Width in cells.
    #[must_use]
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in cells.
    #[must_use]
    pub fn height(&self) -> usize {
        self.height
    }

    /// The cells, row-major.
    #[must_use]
    pub fn as_slice(&self) -> &[bool] {
        &self.cells
    }

    /// The cells, row-major, to be written.
    pub fn as_mut_slice(&mut self) -> &mut [bool] {
        &mut self.cells
    }

    /// Whether cell `(x, y)` is set; `false` outside the mask.
    #[must_use]
    pub fn get(&self, x: usize, y: usize) -> bool {
        self.index(x, y)
            .and_then(|index| self.cells.get(index))
            .copied()
            .unwrap_or(false)
    }

    /// Sets or clears cell `(x, y)`; ignored outside the mask.
    pub fn set(&mut self, x: usize, y: usize, value: bool) {
        if let Some(index) = self.index(x, y)
            && let Some(cell) = self.cells.get_mut(index)
        {
            *cell = value;
        }
    }

    /// Row-major index of cell `(x, y)`, `None` outside the mask.
    fn index(&self, x: usize, y: usize) -> Option<usize> {
        (x < self.width && y < self.height).then(|| y * self.width + x)
    }

    /// Number of set cells.
    #[must_use]
    pub fn count_set(&self) -> usize {
        self.cells.iter().filter(|&&set| set).count()
    }

    /// The mask as an image: 255 set, 0 clear; empty when a side exceeds `u32`.
    #[must_use]
    pub fn to_gray_image(&self) -> GrayImage {
        let (Ok(width_px), Ok(height_px)) = (u32::try_from(self.width), u32::try_from(self.height))
        else {
            return GrayImage::new(0, 0);
        };
        let pixels = self
            .cells
            .iter()
            .map(|&set| if set { u8::MAX } else { 0 })
            .collect();
        GrayImage::from_raw(width_px, height_px, pixels)
            .unwrap_or_else(|| GrayImage::new(width_px, height_px))
    }

    /// Cell-wise AND with a mask of the same size (e.g. the foreground within the track corridor).
    ///
    /// # Errors
    ///
    /// [`BlobError::MasksDiffer`] when the sizes differ.
    pub fn and(&self, other: &Mask) -> Result<Mask, BlobError> {
        if self.width != other.width || self.height != other.height {
            return Err(BlobError::MasksDiffer {
                left_width: self.width,
                left_height: self.height,
                right_width: other.width,
                right_height: other.height,
            });
        }
        Ok(Mask {
            width: self.width,
            height: self.height,
            cells: self
                .cells
                .iter()
                .zip(&other.cells)
                .map(|(&a, &b)| a & b)
                .collect(),
        })
    }

    /// Erosion by the `(2r+1)×(2r+1)` square: a cell stays set when every cell of its window
    /// (clipped to the mask) is set.
    #[must_use]
    pub fn erode(&self, radius: usize) -> Mask {
        self.separable(radius, WindowRule::All)
    }

    /// Dilation by the `(2r+1)×(2r+1)` square: a cell becomes set when any cell of its window is.
    #[must_use]
    pub fn dilate(&self, radius: usize) -> Mask {
        self.separable(radius, WindowRule::Any)
    }

    /// Opening (erosion, then dilation) by the `(2r+1)×(2r+1)` square: removes specks and
    /// strands narrower than `2r+1` cells, keeps larger shapes as they were (up to their corners).
    #[must_use]
    pub fn open(&self, radius: usize) -> Mask {
        self.erode(radius).dilate(radius)
    }

    /// Closing (dilation, then erosion) by the `(2r+1)×(2r+1)` square: fills holes and gaps
    /// narrower than `2r+1` cells.
    #[must_use]
    pub fn close(&self, radius: usize) -> Mask {
        self.dilate(radius).erode(radius)
    }

    fn separable(&self, radius: usize, rule: WindowRule) -> Mask {
        if radius == 0 || self.cells.is_empty() {
            return self.clone();
        }
        let horizontal = self.horizontal_pass(radius, rule);
        horizontal.vertical_pass(radius, rule)
    }

    /// Each row through a prefix count: the window `[x − r, x + r]` clipped to the row holds
    /// `prefix[hi] − prefix[lo]` set cells.
    fn horizontal_pass(&self, radius: usize, rule: WindowRule) -> Mask {
        let width = self.width;
        let mut prefix = vec![0u32; width + 1];
        let mut out = vec![false; self.cells.len()];
        for (row, out_row) in self
            .cells
            .chunks_exact(width)
            .zip(out.chunks_exact_mut(width))
        {
            let mut running = 0u32;
            for (p, &v) in prefix.iter_mut().skip(1).zip(row) {
                running += u32::from(v);
                *p = running;
            }
            let count_in = |lo: usize, hi: usize| {
                prefix.get(hi).copied().unwrap_or(0) - prefix.get(lo).copied().unwrap_or(0)
            };
            for (x, out_cell) in out_row.iter_mut().enumerate() {
                let lo = x.saturating_sub(radius);
                let hi = (x + radius + 1).min(width);
                *out_cell = rule.holds(count_in(lo, hi), hi - lo);
            }
        }
        Mask {
            width,
            height: self.height,
            cells: out,
        }
    }

    /// Each column through a running count over rows `[y − r, y + r]`, kept for all columns at
    /// once so the pass reads rows in order.
    fn vertical_pass(&self, radius: usize, rule: WindowRule) -> Mask {
        let rows: Vec<&[bool]> = self.cells.chunks_exact(self.width).collect();
        let last = self.height - 1;
        let mut counts = vec![0u32; self.width];
        for row in rows.iter().take(radius.min(last) + 1) {
            for (count, &v) in counts.iter_mut().zip(row.iter()) {
                *count += u32::from(v);
            }
        }
        let mut out = vec![false; self.cells.len()];
        for (y, out_row) in out.chunks_exact_mut(self.width).enumerate() {
            let window = (y + radius).min(last) + 1 - y.saturating_sub(radius);
            for (out_cell, &count) in out_row.iter_mut().zip(counts.iter()) {
                *out_cell = rule.holds(count, window);
            }
            if let Some(entering) = rows.get(y + radius + 1) {
                for (count, &v) in counts.iter_mut().zip(entering.iter()) {
                    *count += u32::from(v);
                }
            }
            if y >= radius
                && let Some(leaving) = rows.get(y - radius)
            {
                for (count, &v) in counts.iter_mut().zip(leaving.iter()) {
                    *count -= u32::from(v);
                }
            }
        }
        Mask {
            width: self.width,
            height: self.height,
            cells: out,
        }
    }
}

fn cell_count(width: usize, height: usize) -> Result<usize, BlobError> {
    width
        .checked_mul(height)
        .ok_or(BlobError::TooLarge { width, height })
}

/// What a running window count must satisfy for the output cell to be set.
#[derive(Debug, Clone, Copy)]
enum WindowRule {
    /// Every cell of the window set (erosion).
    All,
    /// Some cell of the window set (dilation).
    Any,
}

impl WindowRule {
    fn holds(self, count: u32, window: usize) -> bool {
        match self {
            Self::All => usize::try_from(count).is_ok_and(|c| c == window),
            Self::Any => count > 0,
        }
    }
}

/// Axis-aligned bounds of a blob, inclusive, in cells.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BoundingBox {
    pub x_min: usize,
    pub y_min: usize,
    pub x_max: usize,
    pub y_max: usize,
}

impl BoundingBox {
    /// Width in cells (`x_max − x_min + 1`).
    #[must_use]
    pub fn width_cells(&self) -> usize {
        self.x_max - self.x_min + 1
    }

    /// Height in cells (`y_max − y_min + 1`).
    #[must_use]
    pub fn height_cells(&self) -> usize {
        self.y_max - self.y_min + 1
    }
}

/// The rectangle with a blob's second moments.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrientedBox {
    /// Long side, `√(12·λ₁)`, cells.
    pub length_cells: f64,
    /// Short side, `√(12·λ₂)`, cells.
    pub width_cells: f64,
    /// Direction of the long side from +x towards +y (down in the image), in `(−π/2, π/2]`.
    pub angle_rad: f64,
}

impl OrientedBox {
    /// Long side over short side, at least 1 (infinite for a shape with no width).
    #[must_use]
    pub fn elongation(&self) -> f64 {
        if self.width_cells > 0.0 {
            self.length_cells / self.width_cells
        } else {
            f64::INFINITY
        }
    }
}

/// Mass, centroid and second central moments of a (possibly weighted) shape.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shape {
    /// Number of cells, or the sum of the memberships.
    pub mass: f64,
    /// Centre of mass `[x, y]`, cells.
    pub centroid: [f64; 2],
    /// Covariance `[μ₂₀, μ₁₁, μ₀₂]` (normalised by the mass, unit-square cells), cells².
    pub covariance_cells2: [f64; 3],
    /// The rectangle with these moments.
    pub oriented: OrientedBox,
}

impl Shape {
    /// From raw sums `Σw, Σw·x, Σw·y, Σw·x², Σw·x·y, Σw·y²`; `None` for zero mass.
    fn from_sums(sums: &Sums) -> Option<Self> {
        let mass = sums.mass;
        if !(mass > 0.0 && mass.is_finite()) {
            return None;
        }
        let cx = sums.x / mass;
        let cy = sums.y / mass;
        let mu20 = (sums.xx / mass - cx * cx).max(0.0) + UNIT_CELL_VARIANCE;
        let mu02 = (sums.yy / mass - cy * cy).max(0.0) + UNIT_CELL_VARIANCE;
        let mu11 = sums.xy / mass - cx * cy;
        Some(Self::from_moments(mass, [cx, cy], [mu20, mu11, mu02]))
    }

    fn from_moments(mass: f64, centroid: [f64; 2], covariance_cells2: [f64; 3]) -> Self {
        let [mu20, mu11, mu02] = covariance_cells2;
        let half_trace = 0.5 * (mu20 + mu02);
        let half_gap = (0.5 * (mu20 - mu02)).hypot(mu11);
        let major = half_trace + half_gap;
        let minor = (half_trace - half_gap).max(0.0);
        let mut angle_rad = 0.5 * (2.0 * mu11).atan2(mu20 - mu02);
        if angle_rad <= -FRAC_PI_2 {
            angle_rad += std::f64::consts::PI;
        }
        Self {
            mass,
            centroid,
            covariance_cells2,
            oriented: OrientedBox {
                length_cells: (RECTANGLE_SIDE2_PER_VARIANCE * major).sqrt(),
                width_cells: (RECTANGLE_SIDE2_PER_VARIANCE * minor).sqrt(),
                angle_rad,
            },
        }
    }
}

/// Raw moment sums of a shape.
#[derive(Debug, Clone, Copy, Default)]
struct Sums {
    mass: f64,
    x: f64,
    y: f64,
    xx: f64,
    xy: f64,
    yy: f64,
}

/// One connected component of a mask.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blob {
    /// Set cells in the component.
    pub area_cells: usize,
    pub bbox: BoundingBox,
    /// Centroid, second moments and oriented box of the cells.
    pub shape: Shape,
}

/// The 8-connected components of a mask, in raster order of their first cell (top row first,
/// then leftmost).
#[must_use]
pub fn components(mask: &Mask) -> Vec<Blob> {
    let runs = runs_of(mask);
    let mut parents: Vec<usize> = (0..runs.len()).collect();
    link_rows(&runs, &mut parents);
    // Exact integer sums per root; labels in the order the roots first appear.
    let mut label_of_root = vec![usize::MAX; runs.len()];
    let mut accumulators: Vec<RunSums> = Vec::new();
    for (index, run) in runs.iter().enumerate() {
        let root = find(&mut parents, index);
        let label = match label_of_root.get(root).copied() {
            Some(label) if label != usize::MAX => label,
            _ => {
                let label = accumulators.len();
                if let Some(slot) = label_of_root.get_mut(root) {
                    *slot = label;
                }
                accumulators.push(RunSums::new(run));
                label
            }
        };
        if let Some(acc) = accumulators.get_mut(label) {
            acc.add(run);
        }
    }
    accumulators.iter().filter_map(RunSums::blob).collect()
}

/// A horizontal run of set cells: row `y`, cells `x_start..x_end`.
#[derive(Debug, Clone, Copy)]
struct Run {
    y: usize,
    x_start: usize,
    x_end: usize,
}

/// Runs of the mask, row by row, left to right.
fn runs_of(mask: &Mask) -> Vec<Run> {
    let mut runs = Vec::new();
    if mask.width == 0 {
        return runs;
    }
    for (y, row) in mask.cells.chunks_exact(mask.width).enumerate() {
        let mut x = 0;
        while x < row.len() {
            if row.get(x).is_some_and(|&set| set) {
                let x_start = x;
                while row.get(x).is_some_and(|&set| set) {
                    x += 1;
                }
                runs.push(Run {
                    y,
                    x_start,
                    x_end: x,
                });
            } else {
                x += 1;
            }
        }
    }
    runs
}

/// Joins every run with the runs of the row above that it touches in 8-connectivity: overlap
/// after widening by one cell on each side, `a.start ≤ b.end ∧ b.start ≤ a.end` (ends exclusive).
fn link_rows(runs: &[Run], parents: &mut [usize]) {
    let mut row_start = 0;
    let mut previous_row: Option<(usize, usize)> = None;
    while row_start < runs.len() {
        let y = runs.get(row_start).map_or(0, |r| r.y);
        let row_end = runs
            .iter()
            .skip(row_start)
            .position(|r| r.y != y)
            .map_or(runs.len(), |n| row_start + n);
        if let Some((above_start, above_end)) = previous_row
            && runs.get(above_start).is_some_and(|r| r.y + 1 == y)
        {
            let mut above = above_start;
            for current in row_start..row_end {
                let Some(&run) = runs.get(current) else { break };
                // Skip runs above that end before this one can touch them.
                while runs
                    .get(above)
                    .is_some_and(|a| above < above_end && a.x_end < run.x_start)
                {
                    above += 1;
                }
                let mut candidate = above;
                while let Some(a) = runs.get(candidate) {
                    if candidate >= above_end || a.x_start > run.x_end {
                        break;
                    }
                    union(parents, current, candidate);
                    candidate += 1;
                }
            }
        }
        previous_row = Some((row_start, row_end));
        row_start = row_end;
    }
}

/// Root of `index`, halving the path on the way.
fn find(parents: &mut [usize], mut index: usize) -> usize {
    while let Some(&parent) = parents.get(index) {
        if parent == index {
            break;
        }
        let grandparent = parents.get(parent).copied().unwrap_or(parent);
        if let Some(slot) = parents.get_mut(index) {
            *slot = grandparent;
        }
        index = grandparent;
    }
    index
}

/// Joins the sets of `a` and `b`; the smaller root index becomes the root.
fn union(parents: &mut [usize], a: usize, b: usize) {
    let root_a = find(parents, a);
    let root_b = find(parents, b);
    let (low, high) = (root_a.min(root_b), root_a.max(root_b));
    if low != high
        && let Some(slot) = parents.get_mut(high)
    {
        *slot = low;
    }
}

/// Exact integer moment sums of the runs of one component.
#[derive(Debug, Clone, Copy)]
struct RunSums {
    area: i128,
    x: i128,
    y: i128,
    xx: i128,
    xy: i128,
    yy: i128,
    bbox: BoundingBox,
}

impl RunSums {
    fn new(run: &Run) -> Self {
        Self {
            area: 0,
            x: 0,
            y: 0,
            xx: 0,
            xy: 0,
            yy: 0,
            bbox: BoundingBox {
                x_min: run.x_start,
                y_min: run.y,
                x_max: run.x_end.saturating_sub(1),
                y_max: run.y,
            },
        }
    }

    /// Adds a run's cells with the closed forms `Σx = n·(a+b)/2`, `Σx² = S(b) − S(a−1)`,
    /// `S(k) = k(k+1)(2k+1)/6`, for the cells `a..=b`.
    fn add(&mut self, run: &Run) {
        let (Ok(first), Ok(last_exclusive), Ok(y)) = (
            i128::try_from(run.x_start),
            i128::try_from(run.x_end),
            i128::try_from(run.y),
        ) else {
            return;
        };
        let last = last_exclusive - 1;
        let n = last_exclusive - first;
        let sum_x = n * (first + last) / 2;
        let square_sum = |k: i128| k * (k + 1) * (2 * k + 1) / 6;
        let sum_xx = square_sum(last) - square_sum(first - 1);
        self.area += n;
        self.x += sum_x;
        self.y += n * y;
        self.xx += sum_xx;
        self.xy += sum_x * y;
        self.yy += n * y * y;
        self.bbox.x_min = self.bbox.x_min.min(run.x_start);
        self.bbox.x_max = self.bbox.x_max.max(run.x_end.saturating_sub(1));
        self.bbox.y_min = self.bbox.y_min.min(run.y);
        self.bbox.y_max = self.bbox.y_max.max(run.y);
    }

    fn blob(&self) -> Option<Blob> {
        // Central sums `n²·μ = n·Σx² − (Σx)²` are exact in integers; one division at the end.
        let n = self.area;
        if n <= 0 {
            return None;
        }
        let n_f = n as f64;
        let n2_f = n_f * n_f;
        let mu20 = (n * self.xx - self.x * self.x) as f64 / n2_f + UNIT_CELL_VARIANCE;
        let mu02 = (n * self.yy - self.y * self.y) as f64 / n2_f + UNIT_CELL_VARIANCE;
        let mu11 = (n * self.xy - self.x * self.y) as f64 / n2_f;
        let centroid = [self.x as f64 / n_f, self.y as f64 / n_f];
        Some(Blob {
            area_cells: usize::try_from(n).ok()?,
            bbox: self.bbox,
            shape: Shape::from_moments(n_f, centroid, [mu20, mu11, mu02]),
        })
    }
}

/// A rectangle of the image: origin and size, pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Roi {
    pub x0_px: usize,
    pub y0_px: usize,
    pub width_px: usize,
    pub height_px: usize,
}

/// Weighted moments of a soft membership (`0..=1`, row-major over `roi`), in image pixel
/// coordinates (the ROI's origin added). Memberships at or below zero and non-finite ones count
/// as outside; `None` when nothing is inside.
///
/// # Errors
///
/// [`BlobError::MembershipSizeMismatch`] when `membership` does not hold `width·height` values,
/// [`BlobError::TooLarge`] when that product overflows.
pub fn weighted_shape(roi: Roi, membership: &[f32]) -> Result<Option<Shape>, BlobError> {
    let expected = cell_count(roi.width_px, roi.height_px)?;
    if membership.len() != expected {
        return Err(BlobError::MembershipSizeMismatch {
            width: roi.width_px,
            height: roi.height_px,
            expected,
            actual: membership.len(),
        });
    }
    if expected == 0 {
        return Ok(None);
    }
    // Moments about the ROI's origin, shifted to the image at the end, keep the sums small.
    let mut sums = Sums::default();
    for (y, row) in membership.chunks_exact(roi.width_px).enumerate() {
        let y_f = y as f64;
        for (x, &w) in row.iter().enumerate() {
            if !(w > MEMBERSHIP_ZERO && w.is_finite()) {
                continue;
            }
            let w = f64::from(w);
            let x_f = x as f64;
            sums.mass += w;
            sums.x += w * x_f;
            sums.y += w * y_f;
            sums.xx += w * x_f * x_f;
            sums.xy += w * x_f * y_f;
            sums.yy += w * y_f * y_f;
        }
    }
    Ok(Shape::from_sums(&sums).map(|mut shape| {
        shape.centroid[0] += roi.x0_px as f64;
        shape.centroid[1] += roi.y0_px as f64;
        shape
    }))
}

/// Which blobs may be a locomotive (or a wagon): size and shape limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlobLimits {
    /// Fewest cells.
    pub min_area_cells: usize,
    /// Most cells.
    pub max_area_cells: usize,
    /// Largest long-over-short side of the [`OrientedBox`].
    pub max_elongation: f64,
    /// Narrowest short side of the [`OrientedBox`], cells (rejects rail glints and cables).
    pub min_width_cells: f64,
}

impl BlobLimits {
    /// Whether `blob` lies within every limit.
    #[must_use]
    pub fn accepts(&self, blob: &Blob) -> bool {
        let oriented = &blob.shape.oriented;
        blob.area_cells >= self.min_area_cells
            && blob.area_cells <= self.max_area_cells
            && oriented.elongation() <= self.max_elongation
            && oriented.width_cells >= self.min_width_cells
    }

    /// The blobs within the limits, in their order.
    #[must_use]
    pub fn filter(&self, blobs: &[Blob]) -> Vec<Blob> {
        blobs.iter().filter(|b| self.accepts(b)).copied().collect()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn rectangle(width: usize, height: usize, x: [usize; 2], y: [usize; 2]) -> Mask {
        Mask::from_fn(width, height, |cx, cy| {
            (x[0]..x[1]).contains(&cx) && (y[0]..y[1]).contains(&cy)
        })
        .unwrap()
    }

    fn close(a: f64, b: f64, tolerance: f64) -> bool {
        (a - b).abs() <= tolerance
    }

    #[test]
    fn rectangle_has_its_area_centroid_and_sides() {
        // Cells 10..50 × 20..30: 40 × 10 cells, centre at (29.5, 24.5).
        let blobs = components(&rectangle(64, 48, [10, 50], [20, 30]));
        assert_eq!(blobs.len(), 1);
        let blob = blobs[0];
        assert_eq!(blob.area_cells, 400);
        assert_eq!(
            blob.bbox,
            BoundingBox {
                x_min: 10,
                y_min: 20,
                x_max: 49,
                y_max: 29
            }
        );
        assert_eq!(blob.shape.centroid, [29.5, 24.5]);
        let [mu20, mu11, mu02] = blob.shape.covariance_cells2;
        assert!(close(mu20, 40.0 * 40.0 / 12.0, 1e-12), "{mu20}");
        assert!(close(mu02, 10.0 * 10.0 / 12.0, 1e-12), "{mu02}");
        assert_eq!(mu11, 0.0);
        assert!(close(blob.shape.oriented.length_cells, 40.0, 1e-12));
        assert!(close(blob.shape.oriented.width_cells, 10.0, 1e-12));
        assert_eq!(blob.shape.oriented.angle_rad, 0.0);
        // The same rectangle standing up points along y.
        let standing = components(&rectangle(64, 64, [20, 30], [5, 45]))[0];
        assert!(close(standing.shape.oriented.angle_rad, FRAC_PI_2, 1e-12));
    }

    #[test]
    fn rotated_ellipse_has_its_analytic_axes_and_angle() {
        // A filled ellipse of semi-axes a, b at angle θ has variances a²/4, b²/4 along its axes;
        // the equivalent rectangle's sides are √12·a/2 = √3·a and √3·b.
        let (a, b, theta) = (60.0_f64, 25.0_f64, 30.0_f64.to_radians());
        let (centre_x, centre_y) = (100.3, 90.7);
        let (sin, cos) = theta.sin_cos();
        let mask = Mask::from_fn(200, 180, |x, y| {
            let dx = x as f64 - centre_x;
            let dy = y as f64 - centre_y;
            let along = dx * cos + dy * sin;
            let across = -dx * sin + dy * cos;
            (along / a).powi(2) + (across / b).powi(2) <= 1.0
        })
        .unwrap();
        let blobs = components(&mask);
        assert_eq!(blobs.len(), 1);
        let shape = blobs[0].shape;
        let area = std::f64::consts::PI * a * b;
        assert!(close(blobs[0].area_cells as f64, area, 0.005 * area));
        // Digitising the outline moves the centroid by a few hundredths of a cell.
        assert!(close(shape.centroid[0], centre_x, 0.05));
        assert!(close(shape.centroid[1], centre_y, 0.05));
        assert!(close(shape.oriented.angle_rad, theta, 1e-3));
        let sqrt3 = 3.0_f64.sqrt();
        assert!(close(shape.oriented.length_cells, sqrt3 * a, 0.005 * a));
        assert!(close(shape.oriented.width_cells, sqrt3 * b, 0.01 * b));
    }

    #[test]
    fn opening_removes_a_speck_and_closing_fills_a_hole() {
        let mut mask = rectangle(40, 30, [5, 25], [5, 20]);
        mask.set(33, 3, true); // a one-cell speck
        mask.set(34, 3, true); // … two cells wide
        mask.set(15, 12, false); // a one-cell hole
        let opened = mask.open(1);
        assert!(!opened.get(33, 3) && !opened.get(34, 3), "speck survived");
        assert_eq!(components(&opened).len(), 1);
        let closed = mask.close(1);
        assert!(closed.get(15, 12), "hole not filled");
        // Neither changes the rectangle itself away from the hole and speck.
        let clean = rectangle(40, 30, [5, 25], [5, 20]);
        assert_eq!(clean.open(1), clean);
        assert_eq!(clean.close(1), clean);
        assert_eq!(clean.open(2).count_set(), clean.count_set());
    }

    #[test]
    fn morphology_matches_the_direct_definition() {
        // A deterministic scatter, against erosion/dilation written from the definition.
        let mask = Mask::from_fn(23, 17, |x, y| (x * 7 + y * 13 + x * y) % 5 < 3).unwrap();
        for radius in [1usize, 2, 4] {
            let direct = |all: bool| {
                Mask::from_fn(23, 17, |x, y| {
                    let mut any = false;
                    let mut every = true;
                    for wy in y.saturating_sub(radius)..=(y + radius).min(16) {
                        for wx in x.saturating_sub(radius)..=(x + radius).min(22) {
                            let v = mask.get(wx, wy);
                            any |= v;
                            every &= v;
                        }
                    }
                    if all { every } else { any }
                })
                .unwrap()
            };
            assert_eq!(mask.erode(radius), direct(true), "erode r={radius}");
            assert_eq!(mask.dilate(radius), direct(false), "dilate r={radius}");
        }
    }

    #[test]
    fn squares_touching_at_a_corner_are_one_component() {
        let mut mask = rectangle(20, 20, [2, 6], [2, 6]);
        for y in 6..10 {
            for x in 6..10 {
                mask.set(x, y, true);
            }
        }
        let blobs = components(&mask);
        assert_eq!(blobs.len(), 1);
        assert_eq!(blobs[0].area_cells, 32);
        assert_eq!(blobs[0].shape.centroid, [5.5, 5.5]);
        // One cell apart they are two, in raster order.
        let apart = Mask::from_fn(20, 20, |x, y| {
            ((2..6).contains(&x) && (2..6).contains(&y))
                || ((7..11).contains(&x) && (7..11).contains(&y))
        })
        .unwrap();
        let blobs = components(&apart);
        assert_eq!(blobs.len(), 2);
        assert_eq!(blobs[0].shape.centroid, [3.5, 3.5]);
        assert_eq!(blobs[1].shape.centroid, [8.5, 8.5]);
    }

    #[test]
    fn u_shape_merges_into_one_component() {
        // Two arms that meet only at the bottom: labels must merge across rows.
        let mask = Mask::from_fn(12, 10, |x, y| x == 1 || x == 9 || y == 8).unwrap();
        let blobs = components(&mask);
        assert_eq!(blobs.len(), 1);
        assert_eq!(blobs[0].area_cells, 10 + 10 + 12 - 2);
    }

    #[test]
    fn weighted_centroid_of_an_antialiased_square_is_subpixel_exact() {
        // A 20×12 px square at x ∈ [10.3, 30.3], y ∈ [5.6, 17.6]; membership = area coverage.
        let coverage = |lo: f64, hi: f64, pixel: usize| {
            let p = pixel as f64;
            ((p + 0.5).min(hi) - (p - 0.5).max(lo)).max(0.0)
        };
        let roi = Roi {
            x0_px: 100,
            y0_px: 200,
            width_px: 40,
            height_px: 24,
        };
        let membership: Vec<f32> = (0..roi.height_px)
            .flat_map(|y| {
                (0..roi.width_px)
                    .map(move |x| (coverage(10.3, 30.3, x) * coverage(5.6, 17.6, y)) as f32)
            })
            .collect();
        let shape = weighted_shape(roi, &membership).unwrap().unwrap();
        assert!(close(shape.mass, 240.0, 1e-4), "{}", shape.mass);
        assert!(
            close(shape.centroid[0], 100.0 + 20.3, 1e-5),
            "{:?}",
            shape.centroid
        );
        assert!(
            close(shape.centroid[1], 200.0 + 11.6, 1e-5),
            "{:?}",
            shape.centroid
        );
        // Thresholding at one half loses the fraction: the binary centroid is off by 0.2 px.
        let binary = Mask::from_data(
            roi.width_px,
            roi.height_px,
            membership.iter().map(|&w| w >= 0.5).collect(),
        )
        .unwrap();
        let blob = components(&binary)[0];
        assert!((blob.shape.centroid[0] - 20.3).abs() > 0.15);
    }

    #[test]
    fn empty_masks_have_no_blobs() {
        assert!(components(&Mask::new(30, 20).unwrap()).is_empty());
        assert!(components(&Mask::new(0, 0).unwrap()).is_empty());
        assert_eq!(Mask::new(0, 5).unwrap().open(2).count_set(), 0);
        let roi = Roi {
            x0_px: 0,
            y0_px: 0,
            width_px: 3,
            height_px: 2,
        };
        assert_eq!(weighted_shape(roi, &[0.0; 6]).unwrap(), None);
    }

    #[test]
    fn size_mismatches_are_errors() {
        assert_eq!(
            Mask::from_data(4, 3, vec![false; 11]),
            Err(BlobError::MaskSizeMismatch {
                width: 4,
                height: 3,
                expected: 12,
                actual: 11
            })
        );
        assert_eq!(
            Mask::new(usize::MAX, 2),
            Err(BlobError::TooLarge {
                width: usize::MAX,
                height: 2
            })
        );
        let roi = Roi {
            x0_px: 0,
            y0_px: 0,
            width_px: 3,
            height_px: 2,
        };
        assert!(matches!(
            weighted_shape(roi, &[1.0; 5]),
            Err(BlobError::MembershipSizeMismatch { expected: 6, .. })
        ));
        let a = Mask::new(3, 2).unwrap();
        let b = Mask::new(2, 3).unwrap();
        assert!(matches!(a.and(&b), Err(BlobError::MasksDiffer { .. })));
    }

    #[test]
    fn limits_filter_by_area_and_shape() {
        let mask = Mask::from_fn(100, 60, |x, y| {
            ((5..25).contains(&x) && (5..15).contains(&y)) // 200 cells, 2:1
                || ((40..90).contains(&x) && y == 30) // a 50×1 strand
                || (x == 95 && y == 50) // a speck
        })
        .unwrap();
        let limits = BlobLimits {
            min_area_cells: 20,
            max_area_cells: 1000,
            max_elongation: 5.0,
            min_width_cells: 2.0,
        };
        let kept = limits.filter(&components(&mask));
        assert_eq!(kept.len(), 1);
        assert_eq!(kept[0].area_cells, 200);
        let tight = BlobLimits {
            max_area_cells: 199,
            ..limits
        };
        assert!(tight.filter(&components(&mask)).is_empty());
    }
}
