//! From a blob in a ceiling camera's image to a position in the yard (pure).
//!
//! # Method
//!
//! - **Ray and plane** ([`yard_at_height`]): the centroid is undistorted and unprojected to a ray,
//!   which meets the horizontal plane `z = h` of the marker height ([`Pose::ray_to_plane`]).
//! - **Covariance** ([`yard_covariance`]): the centroid's pixel noise goes through the Jacobian
//!   `J = ∂(x, y)/∂(u, v)` of that mapping, taken by central differences of
//!   [`JACOBIAN_STEP_PX`]; the calibration adds an isotropic term:
//!
//!   ```text
//!   Σ = σ_px² · J·Jᵀ + σ_cal² · I₂,   J[:, k] = (P(p + δ·e_k) − P(p − δ·e_k)) / (2δ)
//!   ```
//!
//!   with `P` pixel → yard at the height, `σ_px` the centroid's standard deviation and `σ_cal` the
//!   plate fit's RMS error on the plate (`fit_rms_mm`) or a configured value ([`FixNoise`]).
//! - **Silhouette correction** ([`locate_body`]): a locomotive is a box body ([`BodyBox`]). Seen
//!   from an oblique ray its silhouette holds its sides as well as its roof, and the sides lie
//!   towards the camera's nadir, so the blob's centroid is not the image of the body's centre at
//!   the marker height: it drifts towards the image centre, more so towards the image edges. The
//!   forward model ([`predicted_silhouette_centroid`]) projects points sampled densely along the
//!   box's 12 edges through the lens (distortion bends straight edges, so corners alone do not
//!   do), takes their convex hull and its area centroid by the shoelace formula. Gauss–Newton on
//!   the centre (numeric 2×2 Jacobian, mm → px) then makes the predicted centroid equal the
//!   measured one, from the start `yard_at_height(centroid, (bottom + top)/2)`; the map is close
//!   to affine, so it converges to [`LOCATE_TOLERANCE_PX`] in two or three steps. The inverse of
//!   that Jacobian at the solution carries the centroid's noise into the fix's covariance. On the
//!   simulated lab's west camera (test `located_bodies_match_the_truth_across_the_image`: a
//!   320 × 95 mm body 15–130 mm high, silhouettes rasterised with 4×4 samples per pixel) the
//!   located centre is within 0.02 mm of the truth in one or two steps anywhere in the image,
//!   while the plain roof-height ray through the centroid is off by 0.1 mm at the image centre
//!   and 34–62 mm towards the edges and corners (mid-height ray: 0.4–33 mm).
//! - **Track corridor** ([`corridor_cells`]): which cells of the reduced image grid can see track
//!   at all: the cell's ray between the two heights, tested against the plan's projection index.
//!   Foreground outside the corridor is not a locomotive.
//! - **Association** ([`associate`]): a candidate on a known wagon is that wagon; otherwise each
//!   locomotive takes a candidate within its gate, the assignment chosen to match the most
//!   locomotives and then to minimise the summed distance (exhaustive over the few locomotives of
//!   the lab, greedy by distance beyond [`ASSIGNMENT_SEARCH_BUDGET`]); the rest are new objects.
//!
//! Sources: Hartley & Zisserman, *Multiple View Geometry* (2nd ed.), § 6.2 (back-projection) and
//! § 5.2 (first-order propagation of covariance); Bashein & Detmer, "Centroid of a polygon",
//! *Graphics Gems IV* (the shoelace centroid); Andrew's monotone chain (de Berg et al.,
//! *Computational Geometry*, § 1.1) for the hull.

use crate::geom::{Vec2, YardPoint};
use crate::measure::{Cov2, LocoId};
use crate::plan::TrackGraph;
use crate::vision::calib::file::PlatePose;
use crate::vision::camera::{CameraModel, Pose};
use crate::vision::detect::blobs::{BlobError, Mask};

/// Half the central-difference step of the pixel → yard Jacobian, px. Half a pixel keeps the
/// truncation error of the lens's curvature far below the noise while staying clear of the
/// undistortion's tolerance.
pub const JACOBIAN_STEP_PX: f64 = 0.5;

/// Residual, px, at which [`locate_body`] stops.
pub const LOCATE_TOLERANCE_PX: f64 = 0.01;

/// Gauss–Newton steps [`locate_body`] tries before giving up on the tolerance.
const LOCATE_MAX_ITERATIONS: u32 = 12;

/// Half the central-difference step of the centre → silhouette-centroid Jacobian, mm.
const LOCATE_JACOBIAN_STEP_MM: f64 = 0.5;

/// Jacobian determinant (px²/mm²) below which [`locate_body`] counts its step as singular.
const LOCATE_DETERMINANT_MIN: f64 = 1e-12;

/// Points sampled along each of the box's edges, ends included; the chord between two of them
/// deviates from the lens's bent image of the edge by 1/23² of the whole edge's deviation.
const EDGE_SAMPLES: usize = 24;

/// Twice the area, px², below which a silhouette counts as degenerate.
const POLYGON_DOUBLE_AREA_MIN_PX2: f64 = 1e-9;

/// Smallest advance, mm, of the corridor's march along a cell's ray: a miss is possible only
/// where the ray passes within half of it outside the corridor.
const CORRIDOR_MIN_ADVANCE_MM: f64 = 1.0;

/// Largest number of assignments [`associate`] enumerates before it falls back to the greedy
/// choice.
pub const ASSIGNMENT_SEARCH_BUDGET: usize = 100_000;

/// Distance, mm, beyond a known wagon's half length that still counts as the wagon: the blob's
/// centroid of a wagon wanders by about this much with the view and the couplings.
pub const WAGON_MARGIN_MM: f64 = 30.0;

/// Errors of [`corridor_cells`].
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum PositionError {
    #[error("the corridor grid's step must be at least one pixel")]
    ZeroStep,
    #[error("corridor half width {half_width_mm} mm must be positive and finite")]
    BadHalfWidth { half_width_mm: f64 },
    #[error("corridor heights {heights_mm:?} mm must be finite")]
    BadHeights { heights_mm: [f64; 2] },
    #[error("corridor grid: {0}")]
    Grid(#[from] BlobError),
}

/// Where the ray through `centroid_px` meets the plane `z = height_mm`; `None` when the pixel
/// does not unproject or the ray does not reach the plane in front of the camera.
#[must_use]
pub fn yard_at_height(
    model: &CameraModel,
    pose: &Pose,
    centroid_px: [f64; 2],
    height_mm: f64,
) -> Option<YardPoint> {
    let [x_mm, y_mm, _] = pose.ray_to_plane(model, centroid_px, height_mm)?;
    Some(YardPoint::new(x_mm, y_mm))
}

/// A 2×2 matrix, row-major: `[[a, b], [c, d]]`.
pub type Matrix2 = [[f64; 2]; 2];

/// `∂(x, y)/∂(u, v)` of [`yard_at_height`] at a pixel (mm per px), by central differences of
/// [`JACOBIAN_STEP_PX`].
#[must_use]
pub fn yard_from_pixel_jacobian(
    model: &CameraModel,
    pose: &Pose,
    pixel: [f64; 2],
    height_mm: f64,
) -> Option<Matrix2> {
    let at =
        |du: f64, dv: f64| yard_at_height(model, pose, [pixel[0] + du, pixel[1] + dv], height_mm);
    let h = JACOBIAN_STEP_PX;
    let (u_plus, u_minus) = (at(h, 0.0)?, at(-h, 0.0)?);
    let (v_plus, v_minus) = (at(0.0, h)?, at(0.0, -h)?);
    let column_u = (u_plus - u_minus) * (0.5 / h);
    let column_v = (v_plus - v_minus) * (0.5 / h);
    Some([[column_u.x, column_v.x], [column_u.y, column_v.y]])
}

/// The two noise sources of a camera fix.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FixNoise {
    /// Standard deviation of the blob centroid along each image axis, px.
    pub centroid_sigma_px: f64,
    /// Isotropic standard deviation of the calibration on the plate, mm.
    pub calibration_sigma_mm: f64,
}

impl FixNoise {
    /// The calibration term from the plate pose's `fit_rms_mm` when the calibration has one,
    /// `configured_sigma_mm` otherwise.
    #[must_use]
    pub fn from_plate_pose(
        centroid_sigma_px: f64,
        plate_pose: Option<&PlatePose>,
        configured_sigma_mm: f64,
    ) -> Self {
        Self {
            centroid_sigma_px,
            calibration_sigma_mm: plate_pose
                .and_then(|p| p.fit_rms_mm)
                .unwrap_or(configured_sigma_mm),
        }
    }
}

/// `Σ = σ_px² · J·Jᵀ + σ_cal² · I₂` for the Jacobian `J` (mm per px) of a fix.
#[must_use]
pub fn covariance_from_jacobian(yard_from_pixel: &Matrix2, noise: &FixNoise) -> Cov2 {
    let [[a, b], [c, d]] = *yard_from_pixel;
    let pixel_var = noise.centroid_sigma_px * noise.centroid_sigma_px;
    let calibration_var = noise.calibration_sigma_mm * noise.calibration_sigma_mm;
    Cov2 {
        xx_mm2: pixel_var * (a * a + b * b) + calibration_var,
        xy_mm2: pixel_var * (a * c + b * d),
        yy_mm2: pixel_var * (c * c + d * d) + calibration_var,
    }
}

/// The covariance of [`yard_at_height`] at a centroid (the module's formula).
#[must_use]
pub fn yard_covariance(
    model: &CameraModel,
    pose: &Pose,
    centroid_px: [f64; 2],
    height_mm: f64,
    noise: &FixNoise,
) -> Option<Cov2> {
    let jacobian = yard_from_pixel_jacobian(model, pose, centroid_px, height_mm)?;
    Some(covariance_from_jacobian(&jacobian, noise))
}

/// A locomotive's body as a box: footprint `length × width` about its centre, from `bottom_mm` to
/// `top_mm` above the plate (the top is the marker height).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyBox {
    pub length_mm: f64,
    pub width_mm: f64,
    pub bottom_mm: f64,
    pub top_mm: f64,
}

impl BodyBox {
    /// Half way between bottom and top, mm: where [`locate_body`] starts.
    #[must_use]
    pub fn mid_height_mm(&self) -> f64 {
        0.5 * (self.bottom_mm + self.top_mm)
    }

    /// The eight corners in the yard, bottom four then top four, each ring counter-clockwise.
    fn corners(&self, centre: YardPoint, heading_rad: f64) -> [[f64; 3]; 8] {
        let along = Vec2::from_angle(heading_rad) * (0.5 * self.length_mm);
        let across = Vec2::from_angle(heading_rad).left_normal() * (0.5 * self.width_mm);
        let ring = [
            centre - along - across,
            centre + along - across,
            centre + along + across,
            centre - along + across,
        ];
        let mut corners = [[0.0; 3]; 8];
        for (i, p) in ring.iter().enumerate() {
            if let Some(c) = corners.get_mut(i) {
                *c = [p.x_mm, p.y_mm, self.bottom_mm];
            }
            if let Some(c) = corners.get_mut(i + 4) {
                *c = [p.x_mm, p.y_mm, self.top_mm];
            }
        }
        corners
    }
}

/// The box's 12 edges as corner index pairs: bottom ring, top ring, uprights.
const BOX_EDGES: [[usize; 2]; 12] = [
    [0, 1],
    [1, 2],
    [2, 3],
    [3, 0],
    [4, 5],
    [5, 6],
    [6, 7],
    [7, 4],
    [0, 4],
    [1, 5],
    [2, 6],
    [3, 7],
];

/// The silhouette of the body in the image: the convex hull (counter-clockwise in the image's
/// `u`-right, `v`-down axes as drawn, i.e. positive shoelace area) of [`EDGE_SAMPLES`] points
/// along each edge. `None` when a point has no image.
#[must_use]
pub fn silhouette_polygon(
    model: &CameraModel,
    pose: &Pose,
    body: &BodyBox,
    centre: YardPoint,
    heading_rad: f64,
) -> Option<Vec<[f64; 2]>> {
    let corners = body.corners(centre, heading_rad);
    let mut points = Vec::with_capacity(BOX_EDGES.len() * EDGE_SAMPLES);
    let last = (EDGE_SAMPLES - 1) as f64;
    for [from, to] in BOX_EDGES {
        let (a, b) = (corners.get(from)?, corners.get(to)?);
        for k in 0..EDGE_SAMPLES {
            let t = k as f64 / last;
            let point = [
                a[0] + t * (b[0] - a[0]),
                a[1] + t * (b[1] - a[1]),
                a[2] + t * (b[2] - a[2]),
            ];
            points.push(pose.pixel_from_yard(model, point)?);
        }
    }
    Some(convex_hull(points))
}

/// Where the body's silhouette has its area centroid in the image, px.
#[must_use]
pub fn predicted_silhouette_centroid(
    model: &CameraModel,
    pose: &Pose,
    body: &BodyBox,
    centre: YardPoint,
    heading_rad: f64,
) -> Option<[f64; 2]> {
    polygon_centroid(&silhouette_polygon(model, pose, body, centre, heading_rad)?)
}

/// Area centroid of a simple polygon by the shoelace formula:
/// `A = ½·Σ (xᵢ·yᵢ₊₁ − xᵢ₊₁·yᵢ)`, `c = Σ (pᵢ + pᵢ₊₁)·(xᵢ·yᵢ₊₁ − xᵢ₊₁·yᵢ) / (6A)`, taken about
/// the first vertex to keep the products small. `None` for a degenerate polygon.
#[must_use]
pub fn polygon_centroid(polygon: &[[f64; 2]]) -> Option<[f64; 2]> {
    let origin = *polygon.first()?;
    let mut double_area = 0.0;
    let mut moment = [0.0, 0.0];
    for (i, p) in polygon.iter().enumerate() {
        let q = polygon.get(i + 1).unwrap_or(&origin);
        let (px, py) = (p[0] - origin[0], p[1] - origin[1]);
        let (qx, qy) = (q[0] - origin[0], q[1] - origin[1]);
        let cross = px * qy - qx * py;
        double_area += cross;
        moment[0] += (px + qx) * cross;
        moment[1] += (py + qy) * cross;
    }
    if !(double_area.abs() > POLYGON_DOUBLE_AREA_MIN_PX2 && double_area.is_finite()) {
        return None;
    }
    let scale = 1.0 / (3.0 * double_area);
    Some([origin[0] + moment[0] * scale, origin[1] + moment[1] * scale])
}

/// Andrew's monotone chain: the convex hull with positive shoelace area, collinear points
/// dropped. Non-finite points are dropped first.
fn convex_hull(mut points: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    points.retain(|p| p[0].is_finite() && p[1].is_finite());
    points.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    points.dedup();
    if points.len() < 3 {
        return points;
    }
    let turn = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(2 * points.len());
    let chain = |hull: &mut Vec<[f64; 2]>, p: [f64; 2], floor: usize| {
        while hull.len() >= floor + 2 {
            let (Some(&o), Some(&a)) = (hull.get(hull.len() - 2), hull.last()) else {
                break;
            };
            if turn(o, a, p) > 0.0 {
                break;
            }
            hull.pop();
        }
        hull.push(p);
    };
    for &p in &points {
        chain(&mut hull, p, 0);
    }
    let lower_len = hull.len() - 1;
    for &p in points.iter().rev().skip(1) {
        chain(&mut hull, p, lower_len);
    }
    hull.pop(); // the first point again
    hull
}

/// A body located from its silhouette.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyFix {
    /// The body's centre.
    pub xy: YardPoint,
    /// Gauss–Newton steps taken.
    pub iterations: u32,
    /// Distance between the predicted and the measured centroid at `xy`, px.
    pub residual_px: f64,
    /// `∂(centre)/∂(centroid)` at the solution (mm per px): the inverse of the forward model's
    /// Jacobian, for [`BodyFix::covariance`].
    pub yard_from_pixel: Matrix2,
}

impl BodyFix {
    /// Whether the residual reached [`LOCATE_TOLERANCE_PX`].
    #[must_use]
    pub fn is_converged(&self) -> bool {
        self.residual_px <= LOCATE_TOLERANCE_PX
    }

    /// The fix's covariance (the module's formula with this fix's Jacobian).
    #[must_use]
    pub fn covariance(&self, noise: &FixNoise) -> Cov2 {
        covariance_from_jacobian(&self.yard_from_pixel, noise)
    }
}

/// The body centre whose predicted silhouette centroid is `measured_centroid_px`, by
/// Gauss–Newton from `initial` or, without one, from the centroid's ray at the body's mid height.
/// The fix is returned after [`LOCATE_TOLERANCE_PX`] or the last allowed step, with its
/// residual (see [`BodyFix::is_converged`]). `None` when the forward model fails (a corner with no
/// image) or its Jacobian is singular.
#[must_use]
pub fn locate_body(
    model: &CameraModel,
    pose: &Pose,
    body: &BodyBox,
    measured_centroid_px: [f64; 2],
    heading_rad: f64,
    initial: Option<YardPoint>,
) -> Option<BodyFix> {
    let predict = |c: YardPoint| predicted_silhouette_centroid(model, pose, body, c, heading_rad);
    let mut centre = match initial {
        Some(c) => c,
        None => yard_at_height(model, pose, measured_centroid_px, body.mid_height_mm())?,
    };
    let mut iterations = 0;
    loop {
        let predicted = predict(centre)?;
        let residual = [
            measured_centroid_px[0] - predicted[0],
            measured_centroid_px[1] - predicted[1],
        ];
        let residual_px = residual[0].hypot(residual[1]);
        let pixel_from_yard = centroid_jacobian(&predict, centre)?;
        let yard_from_pixel = inverse(&pixel_from_yard)?;
        if residual_px <= LOCATE_TOLERANCE_PX || iterations >= LOCATE_MAX_ITERATIONS {
            return Some(BodyFix {
                xy: centre,
                iterations,
                residual_px,
                yard_from_pixel,
            });
        }
        let [[a, b], [c, d]] = yard_from_pixel;
        centre = centre
            + Vec2::new(
                a * residual[0] + b * residual[1],
                c * residual[0] + d * residual[1],
            );
        iterations += 1;
    }
}

/// `∂(centroid)/∂(centre)` (px per mm) by central differences.
fn centroid_jacobian(
    predict: &impl Fn(YardPoint) -> Option<[f64; 2]>,
    centre: YardPoint,
) -> Option<Matrix2> {
    let h = LOCATE_JACOBIAN_STEP_MM;
    let x_plus = predict(centre + Vec2::new(h, 0.0))?;
    let x_minus = predict(centre - Vec2::new(h, 0.0))?;
    let y_plus = predict(centre + Vec2::new(0.0, h))?;
    let y_minus = predict(centre - Vec2::new(0.0, h))?;
    let scale = 0.5 / h;
    Some([
        [
            (x_plus[0] - x_minus[0]) * scale,
            (y_plus[0] - y_minus[0]) * scale,
        ],
        [
            (x_plus[1] - x_minus[1]) * scale,
            (y_plus[1] - y_minus[1]) * scale,
        ],
    ])
}

fn inverse(m: &Matrix2) -> Option<Matrix2> {
    let [[a, b], [c, d]] = *m;
    let determinant = a * d - b * c;
    if !(determinant.abs() > LOCATE_DETERMINANT_MIN && determinant.is_finite()) {
        return None;
    }
    let k = 1.0 / determinant;
    Some([[d * k, -b * k], [-c * k, a * k]])
}

/// Which cells of a reduced image grid see track: cell `(column, row)` is the pixel
/// `(column·step, row·step)`, row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CorridorCells {
    /// Pixels between neighbouring cells.
    pub step_px: u32,
    /// Cells per row: `⌈width_px / step_px⌉`.
    pub columns: usize,
    /// Rows: `⌈height_px / step_px⌉`.
    pub rows: usize,
    /// Row-major, `columns·rows` of them: whether the cell sees track.
    pub inside: Vec<bool>,
}

impl CorridorCells {
    /// Whether cell `(column, row)` sees track; `false` outside the grid.
    #[must_use]
    pub fn at(&self, column: usize, row: usize) -> bool {
        column < self.columns
            && self
                .inside
                .get(row * self.columns + column)
                .copied()
                .unwrap_or(false)
    }

    /// The corridor as a [`Mask`] of the same grid (to AND with a foreground mask).
    ///
    /// # Errors
    ///
    /// Only if the grid's fields were changed by hand to disagree.
    pub fn to_mask(&self) -> Result<Mask, BlobError> {
        Mask::from_data(self.columns, self.rows, self.inside.clone())
    }
}

/// For every cell of the image grid of `step_px`, whether its ray meets the plane at some height
/// in `heights_mm` within `half_width_mm` of a track centreline.
///
/// Between the two heights the ray's ground track is a straight segment. The march along it
/// checks the plan's projection at each point and advances by the distance's excess over the
/// half width (the distance to the track changes no faster than the point moves), at least
/// [`CORRIDOR_MIN_ADVANCE_MM`], ending at the far height; so both heights are always checked
/// and nothing between is skipped. Cells whose pixel does not unproject are outside.
///
/// # Errors
///
/// [`PositionError`] for a zero step, a half width that is not positive and finite, non-finite
/// heights, or a grid too large to hold.
pub fn corridor_cells(
    model: &CameraModel,
    pose: &Pose,
    graph: &TrackGraph,
    step_px: u32,
    half_width_mm: f64,
    heights_mm: [f64; 2],
) -> Result<CorridorCells, PositionError> {
    if step_px == 0 {
        return Err(PositionError::ZeroStep);
    }
    if !(half_width_mm > 0.0 && half_width_mm.is_finite()) {
        return Err(PositionError::BadHalfWidth { half_width_mm });
    }
    if !heights_mm.iter().all(|h| h.is_finite()) {
        return Err(PositionError::BadHeights { heights_mm });
    }
    let columns = usize::try_from(model.intrinsics.width_px.div_ceil(step_px)).unwrap_or(0);
    let rows = usize::try_from(model.intrinsics.height_px.div_ceil(step_px)).unwrap_or(0);
    let cells = columns.checked_mul(rows).ok_or(BlobError::TooLarge {
        width: columns,
        height: rows,
    })?;
    let step = f64::from(step_px);
    let mut inside = Vec::with_capacity(cells);
    for row in 0..rows {
        for column in 0..columns {
            let pixel = [column as f64 * step, row as f64 * step];
            inside.push(ray_sees_track(
                model,
                pose,
                graph,
                pixel,
                half_width_mm,
                heights_mm,
            ));
        }
    }
    Ok(CorridorCells {
        step_px,
        columns,
        rows,
        inside,
    })
}

/// The march of [`corridor_cells`] for one pixel.
fn ray_sees_track(
    model: &CameraModel,
    pose: &Pose,
    graph: &TrackGraph,
    pixel: [f64; 2],
    half_width_mm: f64,
    heights_mm: [f64; 2],
) -> bool {
    let (Some(near), Some(far)) = (
        yard_at_height(model, pose, pixel, heights_mm[0]),
        yard_at_height(model, pose, pixel, heights_mm[1]),
    ) else {
        return false;
    };
    let segment = far - near;
    let length_mm = segment.norm();
    let distance_at = |t_mm: f64| {
        let at = if length_mm > 0.0 {
            near + segment * (t_mm / length_mm)
        } else {
            near
        };
        graph.project(at).map_or(f64::INFINITY, |p| p.distance_mm)
    };
    let mut t_mm = 0.0;
    loop {
        let distance_mm = distance_at(t_mm);
        if distance_mm <= half_width_mm {
            return true;
        }
        if t_mm >= length_mm || !distance_mm.is_finite() {
            return false;
        }
        t_mm = (t_mm + (distance_mm - half_width_mm).max(CORRIDOR_MIN_ADVANCE_MM)).min(length_mm);
    }
}

/// Something seen in the yard that may be a locomotive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    /// Where it is (a located body or a plain fix).
    pub xy: YardPoint,
}

/// Where fusion expects a locomotive, and how far from there it accepts one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    pub loco: LocoId,
    pub xy: YardPoint,
    /// Largest distance of a candidate taken for this locomotive, mm.
    pub gate_mm: f64,
}

/// A wagon where the yard knows it stands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KnownObstacle {
    pub xy: YardPoint,
    /// Half the wagon's length over buffers, mm; with [`WAGON_MARGIN_MM`] the radius of its
    /// footprint.
    pub half_length_mm: f64,
}

/// What a candidate was taken for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Assignment {
    /// The locomotive `loco`, `distance_mm` from its prediction.
    Loco {
        candidate: usize,
        loco: LocoId,
        distance_mm: f64,
    },
    /// The known wagon with index `wagon`.
    Wagon { candidate: usize, wagon: usize },
    /// Nothing known: a new object.
    New { candidate: usize },
}

impl Assignment {
    /// Index of the candidate this is about.
    #[must_use]
    pub fn candidate(&self) -> usize {
        match *self {
            Self::Loco { candidate, .. }
            | Self::Wagon { candidate, .. }
            | Self::New { candidate } => candidate,
        }
    }
}

/// One assignment per candidate, in the candidates' order (see the module's method).
#[must_use]
pub fn associate(
    candidates: &[Candidate],
    locos: &[Prediction],
    wagons: &[KnownObstacle],
) -> Vec<Assignment> {
    let wagon_of: Vec<Option<usize>> = candidates
        .iter()
        .map(|c| nearest_wagon(c, wagons))
        .collect();
    // For each locomotive, the free candidates within its gate, nearest first.
    let options: Vec<Vec<(usize, f64)>> = locos
        .iter()
        .map(|loco| {
            let mut within: Vec<(usize, f64)> = candidates
                .iter()
                .enumerate()
                .filter(|(i, _)| wagon_of.get(*i).is_some_and(Option::is_none))
                .map(|(i, c)| (i, c.xy.distance_to(loco.xy)))
                .filter(|&(_, d)| d <= loco.gate_mm)
                .collect();
            within.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
            within
        })
        .collect();
    let choice = if search_size(&options) <= ASSIGNMENT_SEARCH_BUDGET {
        optimal_choice(&options, candidates.len())
    } else {
        greedy_choice(&options, candidates.len())
    };
    let mut assignments: Vec<Assignment> = (0..candidates.len())
        .map(
            |candidate| match wagon_of.get(candidate).copied().flatten() {
                Some(wagon) => Assignment::Wagon { candidate, wagon },
                None => Assignment::New { candidate },
            },
        )
        .collect();
    for (loco, picked) in locos.iter().zip(&choice) {
        if let Some((candidate, distance_mm)) = *picked
            && let Some(slot) = assignments.get_mut(candidate)
        {
            *slot = Assignment::Loco {
                candidate,
                loco: loco.loco,
                distance_mm,
            };
        }
    }
    assignments
}

/// The nearest wagon whose footprint (half length + [`WAGON_MARGIN_MM`]) holds the candidate.
fn nearest_wagon(candidate: &Candidate, wagons: &[KnownObstacle]) -> Option<usize> {
    wagons
        .iter()
        .enumerate()
        .map(|(i, w)| (i, candidate.xy.distance_to(w.xy), w.half_length_mm))
        .filter(|&(_, d, half_length_mm)| d <= half_length_mm + WAGON_MARGIN_MM)
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(i, _, _)| i)
}

/// Number of assignments the exhaustive search would visit: `Π (options + 1)`, saturating.
fn search_size(options: &[Vec<(usize, f64)>]) -> usize {
    options
        .iter()
        .fold(1usize, |size, o| size.saturating_mul(o.len() + 1))
}

/// Per locomotive, its candidate and distance, or `None`.
type Choice = Vec<Option<(usize, f64)>>;

/// The assignment with the most locomotives matched, then the least summed distance; ties go to
/// the first found (locomotives in order, nearer candidates first).
fn optimal_choice(options: &[Vec<(usize, f64)>], candidate_count: usize) -> Choice {
    struct Search<'a> {
        options: &'a [Vec<(usize, f64)>],
        taken: Vec<bool>,
        current: Choice,
        best: Choice,
        best_score: (usize, f64),
    }
    impl Search<'_> {
        fn visit(&mut self, loco: usize, matched: usize, cost_mm: f64) {
            let Some(options) = self.options.get(loco) else {
                let better = matched > self.best_score.0
                    || (matched == self.best_score.0 && cost_mm < self.best_score.1);
                if better {
                    self.best_score = (matched, cost_mm);
                    self.best.clone_from(&self.current);
                }
                return;
            };
            for &(candidate, distance_mm) in options {
                if self.taken.get(candidate).copied().unwrap_or(true) {
                    continue;
                }
                set(&mut self.taken, candidate, true);
                set(&mut self.current, loco, Some((candidate, distance_mm)));
                self.visit(loco + 1, matched + 1, cost_mm + distance_mm);
                set(&mut self.taken, candidate, false);
                set(&mut self.current, loco, None);
            }
            self.visit(loco + 1, matched, cost_mm);
        }
    }
    let mut search = Search {
        options,
        taken: vec![false; candidate_count],
        current: vec![None; options.len()],
        best: vec![None; options.len()],
        best_score: (0, f64::INFINITY),
    };
    search.visit(0, 0, 0.0);
    search.best
}

/// Pairs taken in order of distance, each locomotive and candidate at most once.
fn greedy_choice(options: &[Vec<(usize, f64)>], candidate_count: usize) -> Choice {
    let mut pairs: Vec<(usize, usize, f64)> = options
        .iter()
        .enumerate()
        .flat_map(|(loco, o)| o.iter().map(move |&(c, d)| (loco, c, d)))
        .collect();
    pairs.sort_by(|a, b| a.2.total_cmp(&b.2).then(a.0.cmp(&b.0)).then(a.1.cmp(&b.1)));
    let mut taken = vec![false; candidate_count];
    let mut choice: Choice = vec![None; options.len()];
    for (loco, candidate, distance_mm) in pairs {
        let loco_free = choice.get(loco).is_some_and(Option::is_none);
        let candidate_free = taken.get(candidate).is_some_and(|t| !t);
        if loco_free && candidate_free {
            set(&mut taken, candidate, true);
            set(&mut choice, loco, Some((candidate, distance_mm)));
        }
    }
    choice
}

fn set<T>(slice: &mut [T], index: usize, value: T) {
    if let Some(slot) = slice.get_mut(index) {
        *slot = value;
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::plan::builtin_layout;
    use crate::vision::camera::{Distortion, Intrinsics};
    use crate::vision::detect::blobs::{Roi, weighted_shape};

    /// An ideal pinhole looking straight down from `position`: image x along yard +x, image y
    /// along yard −y.
    fn pinhole_down(position_mm: [f64; 3]) -> (CameraModel, Pose) {
        let model = CameraModel {
            intrinsics: Intrinsics {
                fx_px: 1000.0,
                fy_px: 1000.0,
                cx_px: 960.0,
                cy_px: 540.0,
                width_px: 1920,
                height_px: 1080,
            },
            distortion: Distortion::None,
        };
        (
            model,
            Pose::from_yaw_pitch_roll_deg(position_mm, 0.0, 0.0, 0.0),
        )
    }

    /// The simulated lab's west ceiling camera (layout/worlds/test-field.toml).
    fn lab_camera() -> (CameraModel, Pose) {
        let model = CameraModel {
            intrinsics: Intrinsics {
                fx_px: 1500.0,
                fy_px: 1500.8,
                cx_px: 1926.4,
                cy_px: 1074.9,
                width_px: 3840,
                height_px: 2160,
            },
            distortion: Distortion::BrownConrady {
                k1: -0.305,
                k2: 0.092,
                p1: 0.00041,
                p2: -0.00027,
                k3: -0.0012,
            },
        };
        let pose = Pose::from_yaw_pitch_roll_deg([1320.0, 1805.0, 2250.0], 90.42, 0.35, -0.27);
        (model, pose)
    }

    /// A G-gauge locomotive's body (1:32): 320 × 95 mm, 15 mm to 130 mm above the plate.
    const LOCO_BODY: BodyBox = BodyBox {
        length_mm: 320.0,
        width_mm: 95.0,
        bottom_mm: 15.0,
        top_mm: 130.0,
    };

    fn close(a: f64, b: f64, tolerance: f64) -> bool {
        (a - b).abs() <= tolerance
    }

    #[test]
    fn ray_meets_the_plane_where_the_pose_says() {
        // Straight down from (1000, 500, 2000): pixel (1060, 590) is normalised (0.1, 0.05), the
        // ray (0.1, −0.05, −1) in the yard, and 1900 mm down to z = 100 it has gone 190 and −95.
        let (model, pose) = pinhole_down([1000.0, 500.0, 2000.0]);
        let p = yard_at_height(&model, &pose, [1060.0, 590.0], 100.0).unwrap();
        assert!(
            close(p.x_mm, 1190.0, 1e-9) && close(p.y_mm, 405.0, 1e-9),
            "{p:?}"
        );
        // Pitched by 30° about yard y, the optical axis meets z = 0 at x = 1000 − 2000·tan 30°.
        let tilted = Pose::from_yaw_pitch_roll_deg([1000.0, 500.0, 2000.0], 0.0, 30.0, 0.0);
        let p = yard_at_height(&model, &tilted, [960.0, 540.0], 0.0).unwrap();
        let expected_x = 1000.0 - 2000.0 * 30.0_f64.to_radians().tan();
        assert!(
            close(p.x_mm, expected_x, 1e-9) && close(p.y_mm, 500.0, 1e-9),
            "{p:?}"
        );
        // A plane above the camera is behind it.
        assert_eq!(yard_at_height(&model, &pose, [960.0, 540.0], 2500.0), None);
    }

    #[test]
    fn covariance_is_pixel_noise_scaled_by_ground_sampling_plus_calibration() {
        // Straight down, (H − h)/f mm per pixel along both axes, image y against yard y.
        let (model, pose) = pinhole_down([1000.0, 500.0, 2000.0]);
        let jacobian = yard_from_pixel_jacobian(&model, &pose, [1300.0, 200.0], 100.0).unwrap();
        let scale = 1900.0 / 1000.0;
        assert!(close(jacobian[0][0], scale, 1e-6) && close(jacobian[1][1], -scale, 1e-6));
        assert!(close(jacobian[0][1], 0.0, 1e-6) && close(jacobian[1][0], 0.0, 1e-6));
        let plate_pose = PlatePose {
            yard_from_camera: nalgebra::IsometryMatrix3::identity(),
            fit_rms_px: None,
            fit_rms_mm: Some(1.5),
        };
        let noise = FixNoise::from_plate_pose(0.3, Some(&plate_pose), 4.0);
        assert_eq!(noise.calibration_sigma_mm, 1.5);
        assert_eq!(
            FixNoise::from_plate_pose(0.3, None, 4.0).calibration_sigma_mm,
            4.0
        );
        let cov = yard_covariance(&model, &pose, [1300.0, 200.0], 100.0, &noise).unwrap();
        let expected = (0.3 * scale).powi(2) + 1.5 * 1.5;
        assert!(close(cov.xx_mm2, expected, 1e-6) && close(cov.yy_mm2, expected, 1e-6));
        assert!(close(cov.xy_mm2, 0.0, 1e-6));
        assert!(cov.is_valid());
    }

    #[test]
    fn hull_and_shoelace_centroid_of_known_shapes() {
        // A unit-spaced 3×3 grid of points: hull is the square, centroid its centre.
        let points: Vec<[f64; 2]> = (0..9)
            .map(|i| [f64::from(i % 3), f64::from(i / 3)])
            .collect();
        let hull = convex_hull(points);
        assert_eq!(hull.len(), 4);
        assert_eq!(polygon_centroid(&hull), Some([1.0, 1.0]));
        // A right triangle's centroid is the mean of its corners.
        let c = polygon_centroid(&[[10.0, 10.0], [40.0, 10.0], [10.0, 70.0]]).unwrap();
        assert!(close(c[0], 20.0, 1e-12) && close(c[1], 30.0, 1e-12));
        assert_eq!(
            polygon_centroid(&[[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]),
            None
        );
    }

    #[test]
    fn body_below_a_downward_camera_shows_only_its_roof() {
        // Directly below, the sides are hidden: the silhouette is the roof, centred on the image
        // of the centre at top height.
        let (model, pose) = pinhole_down([1000.0, 500.0, 2000.0]);
        let centre = YardPoint::new(1000.0, 500.0);
        let centroid =
            predicted_silhouette_centroid(&model, &pose, &LOCO_BODY, centre, 0.3).unwrap();
        assert!(close(centroid[0], 960.0, 1e-9) && close(centroid[1], 540.0, 1e-9));
        let fix = locate_body(&model, &pose, &LOCO_BODY, centroid, 0.3, None).unwrap();
        assert!(fix.is_converged());
        assert!(fix.xy.distance_to(centre) < 1e-3, "{fix:?}");
    }

    /// Coverage of a convex polygon on the pixel grid with 4×4 samples per pixel: the ROI around
    /// it and the membership.
    fn rasterise(polygon: &[[f64; 2]]) -> (Roi, Vec<f32>) {
        const SAMPLES: usize = 4;
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in polygon {
            lo = [lo[0].min(p[0]), lo[1].min(p[1])];
            hi = [hi[0].max(p[0]), hi[1].max(p[1])];
        }
        let x0 = lo[0].floor() as usize - 1;
        let y0 = lo[1].floor() as usize - 1;
        let width = hi[0].ceil() as usize + 2 - x0;
        let height = hi[1].ceil() as usize + 2 - y0;
        let mut membership = vec![0.0_f32; width * height];
        let offset = |k: usize| (k as f64 + 0.5) / SAMPLES as f64 - 0.5;
        for row in 0..height {
            for sy in 0..SAMPLES {
                let y = (y0 + row) as f64 + offset(sy);
                // The polygon's span on this sample row: its edges crossing y.
                let (mut left, mut right) = (f64::INFINITY, f64::NEG_INFINITY);
                for (i, p) in polygon.iter().enumerate() {
                    let q = polygon[(i + 1) % polygon.len()];
                    if (p[1] <= y) != (q[1] <= y) {
                        let x = p[0] + (y - p[1]) * (q[0] - p[0]) / (q[1] - p[1]);
                        left = left.min(x);
                        right = right.max(x);
                    }
                }
                for column in 0..width {
                    for sx in 0..SAMPLES {
                        let x = (x0 + column) as f64 + offset(sx);
                        if x >= left && x <= right {
                            membership[row * width + column] += 1.0 / (SAMPLES * SAMPLES) as f32;
                        }
                    }
                }
            }
        }
        let roi = Roi {
            x0_px: x0,
            y0_px: y0,
            width_px: width,
            height_px: height,
        };
        (roi, membership)
    }

    #[test]
    fn located_bodies_match_the_truth_across_the_image() {
        let (model, pose) = lab_camera();
        let (width, height) = (3840.0, 2160.0);
        // Pixels where the body's centre (at its top) is put: centre, edge middles, corners.
        let places: [([f64; 2], f64); 9] = [
            ([1920.0, 1080.0], 0.0),
            ([450.0, 1080.0], 0.4),
            ([3400.0, 1080.0], 1.2),
            ([1920.0, 250.0], 2.0),
            ([1920.0, 1900.0], -0.7),
            ([500.0, 300.0], 0.0),
            ([3350.0, 300.0], 1.57),
            ([500.0, 1850.0], 2.6),
            ([3350.0, 1850.0], -1.0),
        ];
        let mut worst_plain_top_mm: f64 = 0.0;
        let mut centre_plain_top_mm = f64::NAN;
        println!("pixel        heading  located_mm  iter  plain_top_mm  plain_mid_mm");
        for (pixel, heading_rad) in places {
            let truth = yard_at_height(&model, &pose, pixel, LOCO_BODY.top_mm).unwrap();
            let polygon =
                silhouette_polygon(&model, &pose, &LOCO_BODY, truth, heading_rad).unwrap();
            assert!(
                polygon
                    .iter()
                    .all(|p| p[0] > 0.0 && p[1] > 0.0 && p[0] < width - 1.0 && p[1] < height - 1.0)
            );
            let (roi, membership) = rasterise(&polygon);
            let measured = weighted_shape(roi, &membership).unwrap().unwrap().centroid;
            let fix = locate_body(&model, &pose, &LOCO_BODY, measured, heading_rad, None).unwrap();
            assert!(fix.is_converged(), "{fix:?}");
            assert!(fix.iterations <= 4, "{fix:?}");
            let located_mm = fix.xy.distance_to(truth);
            let plain_top = yard_at_height(&model, &pose, measured, LOCO_BODY.top_mm).unwrap();
            let plain_mid =
                yard_at_height(&model, &pose, measured, LOCO_BODY.mid_height_mm()).unwrap();
            let plain_top_mm = plain_top.distance_to(truth);
            let plain_mid_mm = plain_mid.distance_to(truth);
            println!(
                "{:>4.0},{:>4.0}  {heading_rad:>6.2}  {located_mm:>10.3}  {:>4}  {plain_top_mm:>12.1}  {plain_mid_mm:>12.1}",
                pixel[0], pixel[1], fix.iterations
            );
            assert!(located_mm < 0.5, "{pixel:?}: {located_mm} mm");
            worst_plain_top_mm = worst_plain_top_mm.max(plain_top_mm);
            if pixel == [1920.0, 1080.0] {
                centre_plain_top_mm = plain_top_mm;
            }
            let cov = fix.covariance(&FixNoise {
                centroid_sigma_px: 0.2,
                calibration_sigma_mm: 1.0,
            });
            assert!(cov.is_valid());
        }
        // Without the correction the roof-height ray is off by far more towards the edges.
        assert!(centre_plain_top_mm < 1.0, "{centre_plain_top_mm}");
        assert!(worst_plain_top_mm > 10.0, "{worst_plain_top_mm}");
    }

    #[test]
    fn corridor_covers_the_track_and_nothing_far_from_it() {
        let graph = builtin_layout("test-field").unwrap().unwrap();
        let (model, pose) = lab_camera();
        let (step_px, half_width_mm, heights_mm) = (16, 60.0, [0.0, 130.0]);
        let corridor =
            corridor_cells(&model, &pose, &graph, step_px, half_width_mm, heights_mm).unwrap();
        assert_eq!((corridor.columns, corridor.rows), (240, 135));
        assert_eq!(corridor.inside.len(), 240 * 135);
        let cell_of = |p: YardPoint, z_mm: f64| {
            let pixel = pose.pixel_from_yard(&model, [p.x_mm, p.y_mm, z_mm])?;
            let step = f64::from(step_px);
            let (column, row) = ((pixel[0] / step).round(), (pixel[1] / step).round());
            let inside = column >= 0.0
                && row >= 0.0
                && column < corridor.columns as f64
                && row < corridor.rows as f64;
            inside.then_some((column as usize, row as usize))
        };
        // Points on the centrelines in view: their cells are in the corridor.
        let mut on_track = 0;
        for edge in graph.edge_ids() {
            let geometry = &graph.edge(edge).geometry;
            let mut s_mm = 0.0;
            while s_mm <= geometry.length_mm() {
                let at = geometry.pose_at(s_mm).at;
                if let Some((column, row)) = cell_of(at, 0.0) {
                    assert!(corridor.at(column, row), "{at:?} in cell {column},{row}");
                    on_track += 1;
                }
                s_mm += 250.0;
            }
        }
        assert!(on_track > 20, "only {on_track} track points in view");
        // Cells whose whole ray stays far from every track are not.
        let mut far = 0;
        for row in 0..corridor.rows {
            for column in 0..corridor.columns {
                let pixel = [
                    f64::from(step_px) * column as f64,
                    f64::from(step_px) * row as f64,
                ];
                let distance_at = |z_mm| {
                    let p = yard_at_height(&model, &pose, pixel, z_mm).unwrap();
                    graph.project(p).unwrap().distance_mm
                };
                // The ground track is at most ~200 mm long here: 400 mm clear at one end is far.
                if distance_at(0.0) > 400.0 {
                    assert!(!corridor.at(column, row), "cell {column},{row}");
                    far += 1;
                }
            }
        }
        assert!(far > 100, "only {far} far cells");
        assert!(corridor.to_mask().unwrap().count_set() > 0);
        assert_eq!(
            corridor_cells(&model, &pose, &graph, 0, half_width_mm, heights_mm),
            Err(PositionError::ZeroStep)
        );
        assert!(matches!(
            corridor_cells(&model, &pose, &graph, 8, -1.0, heights_mm),
            Err(PositionError::BadHalfWidth { .. })
        ));
    }

    fn candidate(x_mm: f64, y_mm: f64) -> Candidate {
        Candidate {
            xy: YardPoint::new(x_mm, y_mm),
        }
    }

    fn prediction(loco: u16, x_mm: f64, gate_mm: f64) -> Prediction {
        Prediction {
            loco: LocoId(loco),
            xy: YardPoint::new(x_mm, 0.0),
            gate_mm,
        }
    }

    #[test]
    fn each_locomotive_takes_its_nearest_candidate_within_the_gate() {
        let candidates = [
            candidate(50.0, 0.0),
            candidate(20.0, 0.0),
            candidate(900.0, 0.0),
        ];
        let assignments = associate(&candidates, &[prediction(1, 0.0, 100.0)], &[]);
        assert_eq!(
            assignments,
            vec![
                Assignment::New { candidate: 0 },
                Assignment::Loco {
                    candidate: 1,
                    loco: LocoId(1),
                    distance_mm: 20.0
                },
                Assignment::New { candidate: 2 },
            ]
        );
        // Outside every gate, everything is new.
        let lonely = associate(&candidates, &[prediction(1, 5000.0, 100.0)], &[]);
        assert!(lonely.iter().all(|a| matches!(a, Assignment::New { .. })));
        assert!(associate(&[], &[prediction(1, 0.0, 100.0)], &[]).is_empty());
    }

    #[test]
    fn a_candidate_on_a_wagon_is_the_wagon() {
        let wagons = [
            KnownObstacle {
                xy: YardPoint::new(2000.0, 0.0),
                half_length_mm: 150.0,
            },
            KnownObstacle {
                xy: YardPoint::new(30.0, 0.0),
                half_length_mm: 100.0,
            },
        ];
        // Inside the second wagon's footprint (100 + 30 mm) though within the locomotive's gate.
        let candidates = [
            candidate(150.0, 0.0),
            candidate(-60.0, 0.0),
            candidate(2170.0, 0.0),
        ];
        let assignments = associate(&candidates, &[prediction(3, 0.0, 200.0)], &wagons);
        assert_eq!(
            assignments,
            vec![
                Assignment::Wagon {
                    candidate: 0,
                    wagon: 1
                },
                Assignment::Wagon {
                    candidate: 1,
                    wagon: 1
                },
                Assignment::Wagon {
                    candidate: 2,
                    wagon: 0
                },
            ]
        );
        // Just beyond the footprint the locomotive takes it.
        let beyond = associate(
            &[candidate(161.0, 0.0)],
            &[prediction(3, 0.0, 200.0)],
            &wagons,
        );
        assert!(matches!(
            beyond[0],
            Assignment::Loco {
                loco: LocoId(3),
                ..
            }
        ));
    }

    #[test]
    fn the_assignment_matches_every_locomotive_it_can() {
        // Greedy by distance would give c0 to loco 2 (45 mm) and leave loco 1 without any; the
        // search gives c0 to loco 1 (55 mm) and c1 to loco 2 (70 mm).
        let candidates = [candidate(55.0, 0.0), candidate(170.0, 0.0)];
        let locos = [prediction(1, 0.0, 70.0), prediction(2, 100.0, 80.0)];
        let assignments = associate(&candidates, &locos, &[]);
        assert_eq!(
            assignments,
            vec![
                Assignment::Loco {
                    candidate: 0,
                    loco: LocoId(1),
                    distance_mm: 55.0
                },
                Assignment::Loco {
                    candidate: 1,
                    loco: LocoId(2),
                    distance_mm: 70.0
                },
            ]
        );
        let options = vec![vec![(0, 55.0)], vec![(0, 45.0), (1, 70.0)]];
        assert_eq!(greedy_choice(&options, 2), vec![None, Some((0, 45.0))]);
        // With equal counts the smaller summed distance wins.
        let crossing = [candidate(10.0, 0.0), candidate(90.0, 0.0)];
        let locos = [prediction(1, 0.0, 200.0), prediction(2, 100.0, 200.0)];
        let assignments = associate(&crossing, &locos, &[]);
        assert!(matches!(
            assignments[0],
            Assignment::Loco {
                loco: LocoId(1),
                ..
            }
        ));
        assert!(matches!(
            assignments[1],
            Assignment::Loco {
                loco: LocoId(2),
                ..
            }
        ));
    }
}
