//! Growing the board's grid from candidate corners: seeds, the search along a seed's axes with
//! predictions from the corners found so far, attempts ranked for the error of a failed search,
//! and the labels of a complete grid (never mirrored, decided by the squares' colours).

use std::collections::BTreeMap;

use super::candidates::Candidate;
use crate::vision::calib::BoardSize;
use crate::vision::calib::chessboard::{
    BUCKET_SIDE_PX, COLOUR_SAMPLE_FRACTION, MAX_AXIS_ANGLE_RAD, MAX_LINK_ANGLE_RAD,
    MAX_SEEDS_PER_LEVEL, MIN_STEP_PX, NotFoundReason, OUTER_SQUARE_INSIDE_FRACTION,
    PREDICTION_RADIUS_FRACTION, Plane, RING_RADIUS_PX, SEED_FIRST_RADIUS_PX, SEED_MAX_AXIS_RATIO,
    SEED_MAX_BOARD_SPANS, SEED_MAX_SIDE_RATIO, add, cross, dot, norm, scale, sub, unit,
};

// ---------------------------------------------------------------------------------------------
// Grid growth
// ---------------------------------------------------------------------------------------------

/// How far an attempt got, for the error of a failed search.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub(super) enum Rank {
    NoCorners,
    NoGrid,
    Incomplete,
    WrongSize,
    Folded,
    AtBorder,
}

#[derive(Debug, Clone, Copy)]
pub(super) struct Attempt {
    pub(super) rank: Rank,
    pub(super) reason: NotFoundReason,
    pub(super) candidates: usize,
    pub(super) largest_grid: usize,
    pub(super) size_of_best: usize,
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
    pub(super) fn note(&mut self, rank: Rank, reason: NotFoundReason, corners: usize) {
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
pub(super) struct Cell {
    pub(super) candidate: usize,
    pub(super) u: [f64; 2],
    pub(super) v: [f64; 2],
}

/// A complete grid of corners, `width × height`, `points[b · width + a]` at grid `(a, b)`, in
/// pixels of the level it was found on (of full resolution once refined).
#[derive(Debug, Clone)]
pub(super) struct Grid {
    pub(super) width: usize,
    pub(super) height: usize,
    pub(super) points: Vec<[f64; 2]>,
}

impl Grid {
    pub(super) fn at(&self, a: usize, b: usize) -> [f64; 2] {
        self.points[b * self.width + a]
    }

    /// Whether the board's outer squares lie inside the image at least to
    /// [`OUTER_SQUARE_INSIDE_FRACTION`] of their width, extrapolated from the grid.
    pub(super) fn outer_squares_inside(&self, width: u32, height: u32) -> bool {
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
    pub(super) fn consistently_oriented(&self) -> bool {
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
pub(super) struct Buckets {
    pub(super) columns: usize,
    pub(super) rows: usize,
    pub(super) items: Vec<Vec<usize>>,
}

impl Buckets {
    pub(super) fn new(width: usize, height: usize, candidates: &[Candidate]) -> Self {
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

    pub(super) fn bucket(p: [f64; 2], columns: usize, rows: usize) -> (usize, usize) {
        let bx = (p[0] / BUCKET_SIDE_PX)
            .floor()
            .clamp(0.0, (columns - 1) as f64) as usize;
        let by = (p[1] / BUCKET_SIDE_PX)
            .floor()
            .clamp(0.0, (rows - 1) as f64) as usize;
        (bx, by)
    }

    /// Calls `visit` with every candidate index within the square of half side `radius`.
    pub(super) fn for_each_near(&self, p: [f64; 2], radius: f64, mut visit: impl FnMut(usize)) {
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
pub(super) struct Search<'a> {
    pub(super) smooth: &'a Plane,
    pub(super) candidates: &'a [Candidate],
    pub(super) buckets: Buckets,
    /// The longest step to a seed's neighbour: the board's shorter side, `min(columns, rows) + 1`
    /// squares, spans at most [`SEED_MAX_BOARD_SPANS`] times the image's longer side.
    pub(super) max_step: f64,
    pub(super) min_contrast: f64,
}

impl<'a> Search<'a> {
    pub(super) fn new(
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
    pub(super) fn find_board(&self, size: BoardSize, best: &mut Attempt) -> Option<Grid> {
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
    pub(super) fn judge(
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
    pub(super) fn polarity(&self, p: [f64; 2], u: [f64; 2], v: [f64; 2]) -> f64 {
        let a = scale(unit(add(u, v)), RING_RADIUS_PX);
        let b = scale(unit(sub(u, v)), RING_RADIUS_PX);
        self.smooth.sample(add(p, a)) + self.smooth.sample(sub(p, a))
            - self.smooth.sample(add(p, b))
            - self.smooth.sample(sub(p, b))
    }

    /// The candidate's lines oriented along the neighbour's axes, if they match them.
    pub(super) fn oriented_axes(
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
    pub(super) fn runs_along(from: [f64; 2], to: [f64; 2], axis: [f64; 2]) -> bool {
        let d = sub(to, from);
        let length = norm(d);
        length >= MIN_STEP_PX && dot(d, axis) >= MAX_LINK_ANGLE_RAD.cos() * length
    }

    /// The nearest candidate from `seed` along `direction` that could be its neighbour.
    pub(super) fn seed_neighbour(&self, seed: usize, direction: [f64; 2]) -> Option<usize> {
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
    pub(super) fn grow(&self, seed: usize, limit: usize) -> Option<BTreeMap<(i32, i32), Cell>> {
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
    pub(super) fn accept(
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
pub(super) fn predict(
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

/// Labels a full-resolution grid by the rules of [`find_chessboard_corners`]; `None` when the grid
/// folds.
pub(super) fn label(grid: &Grid, size: BoardSize, full: &Plane) -> Option<Vec<[f64; 2]>> {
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
