//! The scanned track plan: track-centre points picked by hand from a 3-D scan of the room, fitted to
//! the plan, and a lateral reference made of them.
//!
//! **Import.** A scan is a list of yard points in mm, from a CSV file (`x,y,z`, an optional header
//! line, `#` comments) or a PLY point cloud (Turk's format as written by scanners and CloudCompare:
//! `ascii` or `binary_little_endian`, a `vertex` element with `float`/`double` `x`, `y`, `z` among
//! other properties, other elements skipped). Both parsers take the whole text or bytes (the caller
//! reads the file) and answer malformed input with a [`ScanError`] naming the line or element, never
//! a panic ([`fuzz_scan`] is their fuzz target).
//!
//! **Fit.** The plan is laid out by hand, so the real track sits a few millimetres off it. The fit
//! finds the rigid transform `scan_from_plan` (rotation about the yard origin, then translation) by
//! iterative closest points (Besl & McKay 1992, "A method for registration of 3-D shapes") against
//! the centrelines: each scan point, mapped into the plan by the current transform, is assigned to
//! the nearest track within [`FitOptions::max_distance_mm`] (farther points are outliers), paired with
//! its foot point on that track, and Umeyama's least-squares fit
//! ([`crate::ultrasonic::registration`], rigid, in the plane z = 0) of foot points to scan points gives
//! the next transform; it stops when no foot point moves by more than
//! [`FitOptions::tolerance_mm`]. Re-pairing every round lets the pairs slide along the tracks; the
//! iteration converges linearly (each round removes about a sixth of the remaining error on the
//! test field: some 25 rounds to 0.01 mm, which leaves about 0.05 mm) from any misplacement well
//! inside the assignment distance. Per track it reports the points and the RMS and largest distance to the centreline,
//! before (plan as drawn) and after the fit. A track with fewer than
//! [`FitOptions::min_points_per_track`] points is uncovered: an error naming it, or listed.
//!
//! **Lateral reference.** [`ScanReference`] joins each track's scan points, in the order of their arc
//! length along the track, into a polyline (in the scan's frame, the room as built) and measures a
//! position's signed distance to the nearest one, positive to the left facing increasing s like
//! [`super::Projection::lateral_mm`]. Replays with a scan use it instead of the plan's centreline.
//!
//! **Synthetic scans.** [`synthetic_scan`] samples every track's centreline, misplaces the whole
//! layout by a known transform and adds seeded Gaussian noise (Box–Muller over `ChaCha8Rng`): the
//! known answer of the fit's tests, and `layout/scans/test-field.csv` ([`test_field_scan_csv`]).
//! A unit test fails when the shipped file is stale; `YARDMASTER_WRITE_SCAN=1 cargo test --test
//! scan_file` rewrites it.

use std::fmt::Write as _;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::graph::{Direction, Track, TrackGraph, TrackId, TrackPos};
use crate::geom::{Vec2, YardPoint, YardPoint3};
use crate::ultrasonic::registration::{
    MIN_PAIRS, PointPair, Registration, RegistrationError, RegistrationKind,
};

/// Default largest distance of a scan point from a track's centreline for it to count as that
/// track's, mm: half the 45 mm gauge plus 7.5 mm for picking and laying errors, so a point off the
/// rails is an outlier.
pub const DEFAULT_MAX_DISTANCE_MM: f64 = 30.0;
/// Default convergence threshold of the fit: the largest movement of a foot point between two
/// iterations, mm (far below what a scan resolves).
pub const DEFAULT_TOLERANCE_MM: f64 = 0.01;
/// Default iteration limit of the fit; from a few millimetres off it takes about 25 rounds.
pub const DEFAULT_MAX_ITERATIONS: usize = 100;
/// Default fewest points a track needs to count as scanned. A single stray point is not enough:
/// beside a switch the diverging leg runs within scan noise of the other leg for a few centimetres,
/// so a point or two of the neighbour can land on a track the scan missed.
pub const DEFAULT_MIN_POINTS_PER_TRACK: usize = 3;

/// The header line of a scan CSV as [`scan_to_csv`] writes it.
pub const SCAN_CSV_HEADER: &str = "x_mm,y_mm,z_mm";
/// Decimals of the coordinates [`scan_to_csv`] writes: micrometres.
const CSV_DECIMALS: usize = 3;
/// The axis names of the CSV columns and PLY properties, in order.
const AXES: [&str; 3] = ["x", "y", "z"];

/// The recipe of `layout/scans/test-field.csv`: 100 mm spacing, 1.5 mm scan noise, the layout
/// 3 mm / −2 mm / 0.5 mrad off the plan, seed 1.
pub const TEST_FIELD_SCAN_OPTIONS: SyntheticScanOptions = SyntheticScanOptions {
    spacing_mm: 100.0,
    noise_mm: 1.5,
    scan_from_plan: RigidTransform2 {
        dx_mm: 3.0,
        dy_mm: -2.0,
        rotation_mrad: 0.5,
    },
    seed: 1,
};

/// Intervals per track at most in a synthetic scan, against a spacing of almost nothing.
const MAX_SYNTHETIC_INTERVALS: f64 = 1.0e6;
/// Segments of a lateral-reference polyline shorter than this are skipped, mm (duplicate points).
const MIN_SEGMENT_MM: f64 = 1e-6;

/// A scan: track-centre points in the yard frame, mm, in file order.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Scan {
    pub points: Vec<YardPoint3>,
}

impl Scan {
    /// The points on the plate (without their height), in file order.
    pub fn xy(&self) -> impl Iterator<Item = YardPoint> + '_ {
        self.points.iter().map(|p| YardPoint::new(p.x_mm, p.y_mm))
    }
}

/// A rigid motion of the plane: rotation by `rotation_mrad` (counter-clockwise) about the yard
/// origin, then translation by (`dx_mm`, `dy_mm`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct RigidTransform2 {
    pub dx_mm: f64,
    pub dy_mm: f64,
    pub rotation_mrad: f64,
}

impl RigidTransform2 {
    /// No motion.
    pub const IDENTITY: RigidTransform2 = RigidTransform2 {
        dx_mm: 0.0,
        dy_mm: 0.0,
        rotation_mrad: 0.0,
    };

    fn rotation_rad(&self) -> f64 {
        self.rotation_mrad * 1e-3
    }

    /// `R·p + t`.
    pub fn apply(&self, p: YardPoint) -> YardPoint {
        let (sin, cos) = self.rotation_rad().sin_cos();
        YardPoint::new(
            cos * p.x_mm - sin * p.y_mm + self.dx_mm,
            sin * p.x_mm + cos * p.y_mm + self.dy_mm,
        )
    }

    /// `Rᵀ·(p − t)`: the inverse of [`Self::apply`].
    pub fn apply_inverse(&self, p: YardPoint) -> YardPoint {
        let (sin, cos) = self.rotation_rad().sin_cos();
        let x = p.x_mm - self.dx_mm;
        let y = p.y_mm - self.dy_mm;
        YardPoint::new(cos * x + sin * y, -sin * x + cos * y)
    }

    /// How far the transform moves `p`: `apply(p) − p`.
    pub fn shift_at(&self, p: YardPoint) -> Vec2 {
        self.apply(p) - p
    }

    /// A direction turned by the rotation.
    pub fn rotate(&self, v: Vec2) -> Vec2 {
        let (sin, cos) = self.rotation_rad().sin_cos();
        Vec2::new(cos * v.x - sin * v.y, sin * v.x + cos * v.y)
    }
}

/// What [`fit_layout`] does with a track that has too few scan points near it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum UncoveredTracks {
    /// Fail with [`ScanError::NoPointsNearTrack`] naming the first such track (plan order).
    Fail,
    /// Fit without them and list them in [`ScanFit::uncovered`].
    Report,
}

/// How [`fit_layout`] assigns points and when it stops.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct FitOptions {
    /// Largest distance of a point from its track's centreline; farther points are outliers, mm.
    pub max_distance_mm: f64,
    /// The fit stops once no foot point moves by more than this between iterations, mm.
    pub tolerance_mm: f64,
    /// Iterations allowed before [`ScanError::NoConvergence`].
    pub max_iterations: usize,
    /// Fewest points a track needs to count as scanned.
    pub min_points_per_track: usize,
    pub uncovered: UncoveredTracks,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            max_distance_mm: DEFAULT_MAX_DISTANCE_MM,
            tolerance_mm: DEFAULT_TOLERANCE_MM,
            max_iterations: DEFAULT_MAX_ITERATIONS,
            min_points_per_track: DEFAULT_MIN_POINTS_PER_TRACK,
            uncovered: UncoveredTracks::Fail,
        }
    }
}

/// Distances of a set of scan points to their track's centreline.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Residuals {
    /// At least one.
    pub points: usize,
    pub rms_mm: f64,
    pub max_mm: f64,
}

impl Residuals {
    /// The residuals of `distances_mm`; `None` when there are none.
    fn of(distances_mm: impl Iterator<Item = f64>) -> Option<Self> {
        let (points, sum_squares, max_mm) = distances_mm
            .fold((0_usize, 0.0, 0.0_f64), |(n, sum, max), d| {
                (n + 1, sum + d * d, max.max(d))
            });
        (points > 0).then(|| Residuals {
            points,
            rms_mm: (sum_squares / points as f64).sqrt(),
            max_mm,
        })
    }
}

/// One track's share of a fit.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TrackFit {
    pub track: TrackId,
    pub name: String,
    pub length_mm: f64,
    /// The points nearest this track with the plan as drawn; `None` when there are none.
    pub before: Option<Residuals>,
    /// The points nearest this track with the plan fitted; `None` when there are none.
    pub after: Option<Residuals>,
}

impl TrackFit {
    /// The scan points assigned to the track after the fit.
    pub fn points(&self) -> usize {
        self.after.map_or(0, |r| r.points)
    }
}

/// A scan point with the track it was assigned to after the fit.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct AssignedPoint {
    /// The point's index in [`Scan::points`].
    pub index: usize,
    /// The point as scanned (scan frame), mm.
    pub scan_xy: YardPoint,
    pub track: TrackId,
    /// Arc length of its foot point along the track, mm.
    pub s_mm: f64,
    /// Signed distance to the fitted centreline, positive to the left facing increasing s, mm.
    pub lateral_mm: f64,
}

/// The plan fitted to a scan.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ScanFit {
    /// Maps plan coordinates to where the scan found the track.
    pub scan_from_plan: RigidTransform2,
    /// Assignment-and-fit rounds run.
    pub iterations: usize,
    /// The centroid of the assigned points' feet on the plan. The translation about the yard origin
    /// is correlated with the rotation through the lever arm to the layout; the shift here,
    /// `scan_from_plan.shift_at(plan_centroid)`, is not, and is what "the layout moved by" means.
    pub plan_centroid: YardPoint,
    /// Every track of the plan, in plan order.
    pub tracks: Vec<TrackFit>,
    /// All assigned points with the plan as drawn.
    pub overall_before: Option<Residuals>,
    /// All assigned points with the plan fitted.
    pub overall_after: Option<Residuals>,
    /// Points farther than the assignment distance from every track after the fit.
    pub outliers: usize,
    /// Names of the tracks with too few points, in plan order (empty unless
    /// [`UncoveredTracks::Report`]).
    pub uncovered: Vec<String>,
    /// The assigned points after the fit, in scan order.
    #[serde(skip)]
    pub assigned: Vec<AssignedPoint>,
}

/// Options of [`synthetic_scan`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SyntheticScanOptions {
    /// Largest distance between neighbouring points along a track, mm; each track is cut into equal
    /// intervals no longer than this, both ends included.
    pub spacing_mm: f64,
    /// Standard deviation of the Gaussian noise added to every coordinate, mm.
    pub noise_mm: f64,
    /// The misplacement of the whole layout: the true track is this transform of the plan.
    pub scan_from_plan: RigidTransform2,
    pub seed: u64,
}

/// Why a scan could not be read or fitted. Lines count from 1, PLY rows and vertices from 0.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ScanError {
    #[error("the scan holds no points")]
    Empty,
    #[error("line {line}: {found} columns, expected 3 (x,y,z in mm)")]
    CsvColumns { line: usize, found: usize },
    #[error("line {line}: header \"{found}\", expected x,y,z (optionally with units, e.g. x_mm)")]
    CsvHeader { line: usize, found: String },
    #[error("line {line}, column {column} ({axis}): \"{text}\" is not a finite number")]
    CsvNumber {
        line: usize,
        column: usize,
        axis: &'static str,
        text: String,
    },
    #[error("not a PLY file: the first line is not \"ply\"")]
    PlyMagic,
    #[error("PLY header line {line} is not text")]
    PlyHeaderNotText { line: usize },
    #[error("the PLY header has no end_header line")]
    PlyNoEndHeader,
    #[error("the PLY header has no format line")]
    PlyNoFormat,
    #[error(
        "PLY header line {line}: format \"{found}\" is not supported (ascii 1.0 or binary_little_endian 1.0)"
    )]
    PlyFormat { line: usize, found: String },
    #[error("PLY header line {line}: unknown keyword \"{keyword}\"")]
    PlyKeyword { line: usize, keyword: String },
    #[error("PLY header line {line}: \"{found}\", expected \"{expected}\"")]
    PlyHeaderLine {
        line: usize,
        found: String,
        expected: &'static str,
    },
    #[error("PLY header line {line}: unknown type \"{found}\"")]
    PlyType { line: usize, found: String },
    #[error("PLY header line {line}: a list count must be an integer type, not \"{found}\"")]
    PlyListCountType { line: usize, found: String },
    #[error("PLY header line {line}: property before any element")]
    PlyPropertyOutsideElement { line: usize },
    #[error("PLY header line {line}: {what} \"{name}\" appears twice")]
    PlyDuplicate {
        line: usize,
        what: &'static str,
        name: String,
    },
    #[error("the PLY file has no vertex element")]
    PlyNoVertices,
    #[error("the PLY vertex element has no property \"{axis}\"")]
    PlyMissingCoordinate { axis: &'static str },
    #[error("PLY vertex property \"{axis}\" is {found}; coordinates must be float or double")]
    PlyCoordinateType { axis: &'static str, found: String },
    #[error("the PLY body is not text at line {line} (format ascii)")]
    PlyBodyNotText { line: usize },
    #[error("the PLY data ends in element \"{element}\" row {row}, property \"{property}\"")]
    PlyTruncated {
        element: String,
        row: usize,
        property: String,
    },
    #[error(
        "line {line}: \"{text}\" is not a valid {type_name} (element \"{element}\" row {row}, property \"{property}\")"
    )]
    PlyValue {
        line: usize,
        text: String,
        type_name: &'static str,
        element: String,
        row: usize,
        property: String,
    },
    #[error(
        "PLY element \"{element}\" row {row}, property \"{property}\": list count {count} is negative"
    )]
    PlyListCount {
        element: String,
        row: usize,
        property: String,
        count: f64,
    },
    #[error("PLY vertex {vertex}: {axis} is not a finite number")]
    PlyNonFinite { vertex: usize, axis: &'static str },
    #[error("{found} after the last PLY element")]
    PlyTrailingData { found: String },
    #[error("{name} = {value}: {requirement}")]
    BadOption {
        name: &'static str,
        value: f64,
        requirement: &'static str,
    },
    #[error(
        "track \"{track}\": {found} scan points lie nearest it within {max_distance_mm} mm, at least \
         {needed} needed (the scan misses the track, or it lies elsewhere)"
    )]
    NoPointsNearTrack {
        track: String,
        found: usize,
        needed: usize,
        max_distance_mm: f64,
    },
    #[error(
        "{found} scan points lie within {max_distance_mm} mm of a track, at least {needed} are needed \
         for a fit; no scan point lies near {} (a scan of another place, or in another frame)",
        name_list(bare_tracks)
    )]
    TooFewPointsNearTracks {
        found: usize,
        needed: usize,
        max_distance_mm: f64,
        /// The tracks no scan point lies near, in plan order.
        bare_tracks: Vec<String>,
    },
    #[error(
        "the scan points near the tracks lie along one line (spread across it {spread_mm:.3} mm, at \
         least {min_mm} mm needed): they do not fix the rotation"
    )]
    Degenerate { spread_mm: f64, min_mm: f64 },
    #[error(
        "the fit did not converge in {iterations} iterations: the last moved a foot point by \
         {change_mm:.4} mm (tolerance {tolerance_mm} mm)"
    )]
    NoConvergence {
        iterations: usize,
        change_mm: f64,
        tolerance_mm: f64,
    },
    #[error("the rigid fit failed: {0}")]
    Registration(RegistrationError),
}

// ------------------------------------------------------------------------------------------------
// CSV
// ------------------------------------------------------------------------------------------------

/// Reads a scan CSV: one `x,y,z` point per line in mm, an optional header line (`x,y,z` or with
/// units, e.g. `x_mm,y_mm,z_mm`) before the first point, `#` starting a comment, blank lines ignored.
pub fn parse_scan_csv(text: &str) -> Result<Scan, ScanError> {
    let mut points = Vec::new();
    let mut seen_content = false;
    for (index, raw) in text.lines().enumerate() {
        let line = index + 1;
        let content = raw.split('#').next().unwrap_or("").trim();
        if content.is_empty() {
            continue;
        }
        let fields: Vec<&str> = content.split(',').map(str::trim).collect();
        let is_first_content = !seen_content;
        seen_content = true;
        if fields.len() != AXES.len() {
            return Err(ScanError::CsvColumns {
                line,
                found: fields.len(),
            });
        }
        if is_first_content && fields.iter().all(|f| f.parse::<f64>().is_err()) {
            check_csv_header(line, content, &fields)?;
            continue;
        }
        points.push(csv_point(line, &fields)?);
    }
    if points.is_empty() {
        return Err(ScanError::Empty);
    }
    Ok(Scan { points })
}

/// A header names the axes in order; anything may follow the axis letter (`x_mm`, `X (mm)`).
fn check_csv_header(line: usize, content: &str, fields: &[&str]) -> Result<(), ScanError> {
    let names_axes = fields
        .iter()
        .zip(AXES)
        .all(|(field, axis)| field.to_ascii_lowercase().starts_with(axis));
    if names_axes {
        Ok(())
    } else {
        Err(ScanError::CsvHeader {
            line,
            found: content.to_string(),
        })
    }
}

fn csv_point(line: usize, fields: &[&str]) -> Result<YardPoint3, ScanError> {
    let mut xyz = [0.0; 3];
    for (column, ((value, text), axis)) in xyz.iter_mut().zip(fields).zip(AXES).enumerate() {
        *value = text
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| ScanError::CsvNumber {
                line,
                column: column + 1,
                axis,
                text: text.to_string(),
            })?;
    }
    let [x_mm, y_mm, z_mm] = xyz;
    Ok(YardPoint3 { x_mm, y_mm, z_mm })
}

/// The scan as CSV: `comment` as `#` lines (one per line of it), the header, one point per line
/// to the micrometre. [`parse_scan_csv`] reads it back.
pub fn scan_to_csv(scan: &Scan, comment: &str) -> String {
    let mut out = String::new();
    for line in comment.lines() {
        let _ = writeln!(out, "{}", format!("# {line}").trim_end());
    }
    let _ = writeln!(out, "{SCAN_CSV_HEADER}");
    for p in &scan.points {
        let _ = writeln!(
            out,
            "{:.d$},{:.d$},{:.d$}",
            p.x_mm,
            p.y_mm,
            p.z_mm,
            d = CSV_DECIMALS
        );
    }
    out
}

// ------------------------------------------------------------------------------------------------
// PLY
// ------------------------------------------------------------------------------------------------

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum PlyFormat {
    Ascii,
    BinaryLittleEndian,
}

/// The scalar types of PLY, by both their old and their sized names.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum PlyScalar {
    Int8,
    Uint8,
    Int16,
    Uint16,
    Int32,
    Uint32,
    Float32,
    Float64,
}

impl PlyScalar {
    fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => PlyScalar::Int8,
            "uchar" | "uint8" => PlyScalar::Uint8,
            "short" | "int16" => PlyScalar::Int16,
            "ushort" | "uint16" => PlyScalar::Uint16,
            "int" | "int32" => PlyScalar::Int32,
            "uint" | "uint32" => PlyScalar::Uint32,
            "float" | "float32" => PlyScalar::Float32,
            "double" | "float64" => PlyScalar::Float64,
            _ => return None,
        })
    }

    fn name(self) -> &'static str {
        match self {
            PlyScalar::Int8 => "char",
            PlyScalar::Uint8 => "uchar",
            PlyScalar::Int16 => "short",
            PlyScalar::Uint16 => "ushort",
            PlyScalar::Int32 => "int",
            PlyScalar::Uint32 => "uint",
            PlyScalar::Float32 => "float",
            PlyScalar::Float64 => "double",
        }
    }

    fn size_bytes(self) -> usize {
        match self {
            PlyScalar::Int8 | PlyScalar::Uint8 => 1,
            PlyScalar::Int16 | PlyScalar::Uint16 => 2,
            PlyScalar::Int32 | PlyScalar::Uint32 | PlyScalar::Float32 => 4,
            PlyScalar::Float64 => 8,
        }
    }

    fn is_float(self) -> bool {
        matches!(self, PlyScalar::Float32 | PlyScalar::Float64)
    }

    /// The value of `bytes` (little endian); `None` unless it holds exactly one value.
    fn read_le(self, bytes: &[u8]) -> Option<f64> {
        Some(match self {
            PlyScalar::Int8 => f64::from(i8::from_le_bytes(bytes.try_into().ok()?)),
            PlyScalar::Uint8 => f64::from(u8::from_le_bytes(bytes.try_into().ok()?)),
            PlyScalar::Int16 => f64::from(i16::from_le_bytes(bytes.try_into().ok()?)),
            PlyScalar::Uint16 => f64::from(u16::from_le_bytes(bytes.try_into().ok()?)),
            PlyScalar::Int32 => f64::from(i32::from_le_bytes(bytes.try_into().ok()?)),
            PlyScalar::Uint32 => f64::from(u32::from_le_bytes(bytes.try_into().ok()?)),
            PlyScalar::Float32 => f64::from(f32::from_le_bytes(bytes.try_into().ok()?)),
            PlyScalar::Float64 => f64::from_le_bytes(bytes.try_into().ok()?),
        })
    }

    /// The value of an ASCII token: integers for the integer types, any number for the floats.
    fn parse_text(self, text: &str) -> Option<f64> {
        if self.is_float() {
            text.parse::<f64>().ok()
        } else {
            // Every PLY integer (at most 32 bits) fits an i64 and converts to f64 exactly.
            text.parse::<i64>().ok().map(|v| v as f64)
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum PlyPropertyKind {
    Scalar(PlyScalar),
    List { count: PlyScalar, item: PlyScalar },
}

impl PlyPropertyKind {
    fn describe(self) -> String {
        match self {
            PlyPropertyKind::Scalar(t) => t.name().to_string(),
            PlyPropertyKind::List { count, item } => {
                format!("a list of {} (counted by {})", item.name(), count.name())
            }
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
struct PlyProperty {
    name: String,
    kind: PlyPropertyKind,
}

#[derive(Clone, Debug, PartialEq)]
struct PlyElement {
    name: String,
    count: usize,
    properties: Vec<PlyProperty>,
}

#[derive(Clone, Debug, PartialEq)]
struct PlyHeader {
    format: PlyFormat,
    elements: Vec<PlyElement>,
    /// Where the body starts in the file, bytes.
    body_start: usize,
    /// Lines of the header, `end_header` included.
    lines: usize,
}

/// The name of the element holding the points.
const PLY_VERTEX: &str = "vertex";

/// Reads a PLY point cloud: the `x`, `y`, `z` properties (float or double, mm) of every row of the
/// `vertex` element. Formats `ascii 1.0` and `binary_little_endian 1.0`.
pub fn parse_scan_ply(bytes: &[u8]) -> Result<Scan, ScanError> {
    let header = parse_ply_header(bytes)?;
    let layout = VertexLayout::of(&header.elements)?;
    let body = bytes.get(header.body_start..).unwrap_or_default();
    let points = match header.format {
        PlyFormat::Ascii => {
            let text = std::str::from_utf8(body).map_err(|e| ScanError::PlyBodyNotText {
                line: header.lines + 1 + count_newlines(body.get(..e.valid_up_to())),
            })?;
            let mut reader = AsciiBody {
                rest: text,
                line: header.lines + 1,
                last_line: header.lines + 1,
            };
            let points = read_ply_body(&mut reader, &header.elements, &layout)?;
            reader.finish()?;
            points
        }
        PlyFormat::BinaryLittleEndian => {
            let mut reader = BinaryBody { rest: body };
            let points = read_ply_body(&mut reader, &header.elements, &layout)?;
            reader.finish()?;
            points
        }
    };
    if points.is_empty() {
        return Err(ScanError::Empty);
    }
    Ok(Scan { points })
}

fn count_newlines(bytes: Option<&[u8]>) -> usize {
    bytes
        .unwrap_or_default()
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
}

/// The next line of `bytes` from `offset` (without its `\n` or `\r\n`) and the offset after it.
fn next_line(bytes: &[u8], offset: usize) -> Option<(&[u8], usize)> {
    let rest = bytes.get(offset..).filter(|r| !r.is_empty())?;
    let (line, next) = match rest.iter().position(|&b| b == b'\n') {
        Some(end) => (rest.get(..end).unwrap_or_default(), offset + end + 1),
        None => (rest, bytes.len()),
    };
    Some((line.strip_suffix(b"\r").unwrap_or(line), next))
}

fn parse_ply_header(bytes: &[u8]) -> Result<PlyHeader, ScanError> {
    let Some((first, mut offset)) = next_line(bytes, 0) else {
        return Err(ScanError::PlyMagic);
    };
    if first.trim_ascii() != b"ply" {
        return Err(ScanError::PlyMagic);
    }
    let mut line = 1;
    let mut format = None;
    let mut elements: Vec<PlyElement> = Vec::new();
    loop {
        let Some((raw, next)) = next_line(bytes, offset) else {
            return Err(ScanError::PlyNoEndHeader);
        };
        offset = next;
        line += 1;
        let text = std::str::from_utf8(raw).map_err(|_| ScanError::PlyHeaderNotText { line })?;
        let words: Vec<&str> = text.split_ascii_whitespace().collect();
        match words.first().copied() {
            None | Some("comment" | "obj_info") => {}
            Some("format") => {
                if format.is_some() {
                    return Err(ScanError::PlyDuplicate {
                        line,
                        what: "line",
                        name: "format".to_string(),
                    });
                }
                format = Some(parse_ply_format(line, &words)?);
            }
            Some("element") => {
                let element = parse_ply_element(line, &words)?;
                if elements.iter().any(|e| e.name == element.name) {
                    return Err(ScanError::PlyDuplicate {
                        line,
                        what: "element",
                        name: element.name,
                    });
                }
                elements.push(element);
            }
            Some("property") => {
                let property = parse_ply_property(line, &words)?;
                let element = elements
                    .last_mut()
                    .ok_or(ScanError::PlyPropertyOutsideElement { line })?;
                if element.properties.iter().any(|p| p.name == property.name) {
                    return Err(ScanError::PlyDuplicate {
                        line,
                        what: "property",
                        name: property.name,
                    });
                }
                element.properties.push(property);
            }
            Some("end_header") => break,
            Some(keyword) => {
                return Err(ScanError::PlyKeyword {
                    line,
                    keyword: keyword.to_string(),
                });
            }
        }
    }
    Ok(PlyHeader {
        format: format.ok_or(ScanError::PlyNoFormat)?,
        elements,
        body_start: offset,
        lines: line,
    })
}

fn parse_ply_format(line: usize, words: &[&str]) -> Result<PlyFormat, ScanError> {
    let unsupported = || ScanError::PlyFormat {
        line,
        found: words.get(1..).unwrap_or_default().join(" "),
    };
    let [_, format, "1.0"] = words else {
        return Err(unsupported());
    };
    match *format {
        "ascii" => Ok(PlyFormat::Ascii),
        "binary_little_endian" => Ok(PlyFormat::BinaryLittleEndian),
        _ => Err(unsupported()),
    }
}

fn parse_ply_element(line: usize, words: &[&str]) -> Result<PlyElement, ScanError> {
    let bad = || ScanError::PlyHeaderLine {
        line,
        found: words.join(" "),
        expected: "element <name> <count>",
    };
    let [_, name, count] = words else {
        return Err(bad());
    };
    Ok(PlyElement {
        name: (*name).to_string(),
        count: count.parse::<usize>().map_err(|_| bad())?,
        properties: Vec::new(),
    })
}

fn parse_ply_property(line: usize, words: &[&str]) -> Result<PlyProperty, ScanError> {
    let scalar = |name: &str| {
        PlyScalar::parse(name).ok_or_else(|| ScanError::PlyType {
            line,
            found: name.to_string(),
        })
    };
    match words {
        [_, "list", count, item, name] => {
            let count_type = scalar(count)?;
            if count_type.is_float() {
                return Err(ScanError::PlyListCountType {
                    line,
                    found: (*count).to_string(),
                });
            }
            Ok(PlyProperty {
                name: (*name).to_string(),
                kind: PlyPropertyKind::List {
                    count: count_type,
                    item: scalar(item)?,
                },
            })
        }
        [_, type_name, name] if *type_name != "list" => Ok(PlyProperty {
            name: (*name).to_string(),
            kind: PlyPropertyKind::Scalar(scalar(type_name)?),
        }),
        _ => Err(ScanError::PlyHeaderLine {
            line,
            found: words.join(" "),
            expected: "property <type> <name> or property list <count type> <item type> <name>",
        }),
    }
}

/// Where the coordinates sit in a row of the vertex element.
struct VertexLayout {
    element: usize,
    /// The property index of x, y and z.
    axes: [usize; 3],
}

impl VertexLayout {
    fn of(elements: &[PlyElement]) -> Result<Self, ScanError> {
        let element = elements
            .iter()
            .position(|e| e.name == PLY_VERTEX)
            .ok_or(ScanError::PlyNoVertices)?;
        let properties = elements
            .get(element)
            .map(|e| e.properties.as_slice())
            .unwrap_or_default();
        let mut axes = [0; 3];
        for (slot, axis) in axes.iter_mut().zip(AXES) {
            let (index, property) = properties
                .iter()
                .enumerate()
                .find(|(_, p)| p.name == axis)
                .ok_or(ScanError::PlyMissingCoordinate { axis })?;
            if !matches!(property.kind, PlyPropertyKind::Scalar(t) if t.is_float()) {
                return Err(ScanError::PlyCoordinateType {
                    axis,
                    found: property.kind.describe(),
                });
            }
            *slot = index;
        }
        Ok(Self { element, axes })
    }
}

/// Where a value is being read, for errors.
struct PlyAt<'a> {
    element: &'a str,
    row: usize,
    property: &'a str,
}

impl PlyAt<'_> {
    fn truncated(&self) -> ScanError {
        ScanError::PlyTruncated {
            element: self.element.to_string(),
            row: self.row,
            property: self.property.to_string(),
        }
    }
}

/// A source of PLY body values: the ASCII tokens or the little-endian bytes.
trait PlyBody {
    fn scalar(&mut self, scalar: PlyScalar, at: &PlyAt<'_>) -> Result<f64, ScanError>;
    fn skip(&mut self, scalar: PlyScalar, count: usize, at: &PlyAt<'_>) -> Result<(), ScanError>;
    /// Fails when anything but whitespace follows the last element.
    fn finish(self) -> Result<(), ScanError>;
}

/// Reads every row of every element in order, keeping the vertices' coordinates. Each property
/// consumes at least one token or byte, so the loops end with the input whatever the counts say.
fn read_ply_body(
    body: &mut impl PlyBody,
    elements: &[PlyElement],
    layout: &VertexLayout,
) -> Result<Vec<YardPoint3>, ScanError> {
    let mut points = Vec::new();
    for (element_index, element) in elements.iter().enumerate() {
        if element.properties.is_empty() {
            continue;
        }
        let is_vertex = element_index == layout.element;
        for row in 0..element.count {
            let mut xyz = [0.0; 3];
            for (property_index, property) in element.properties.iter().enumerate() {
                let at = PlyAt {
                    element: &element.name,
                    row,
                    property: &property.name,
                };
                match property.kind {
                    PlyPropertyKind::Scalar(scalar) => {
                        let value = body.scalar(scalar, &at)?;
                        if is_vertex
                            && let Some(axis) =
                                layout.axes.iter().position(|&i| i == property_index)
                            && let Some(slot) = xyz.get_mut(axis)
                        {
                            *slot = value;
                        }
                    }
                    PlyPropertyKind::List { count, item } => {
                        let n = body.scalar(count, &at)?;
                        if n < 0.0 {
                            return Err(ScanError::PlyListCount {
                                element: element.name.clone(),
                                row,
                                property: property.name.clone(),
                                count: n,
                            });
                        }
                        // A whole number of at most 32 bits: exact in usize.
                        body.skip(item, n as usize, &at)?;
                    }
                }
            }
            if is_vertex {
                points.push(vertex_point(row, xyz)?);
            }
        }
    }
    Ok(points)
}

fn vertex_point(vertex: usize, xyz: [f64; 3]) -> Result<YardPoint3, ScanError> {
    if let Some((_, axis)) = xyz.iter().zip(AXES).find(|(v, _)| !v.is_finite()) {
        return Err(ScanError::PlyNonFinite { vertex, axis });
    }
    let [x_mm, y_mm, z_mm] = xyz;
    Ok(YardPoint3 { x_mm, y_mm, z_mm })
}

struct AsciiBody<'a> {
    rest: &'a str,
    /// The line `rest` starts on.
    line: usize,
    /// The line of the last token read.
    last_line: usize,
}

impl<'a> AsciiBody<'a> {
    fn token(&mut self) -> Option<&'a str> {
        let start = self.rest.find(|c: char| !c.is_ascii_whitespace())?;
        let (skipped, from) = self.rest.split_at(start);
        self.line += skipped.matches('\n').count();
        let end = from
            .find(|c: char| c.is_ascii_whitespace())
            .unwrap_or(from.len());
        let (token, rest) = from.split_at(end);
        self.rest = rest;
        self.last_line = self.line;
        Some(token)
    }
}

impl PlyBody for AsciiBody<'_> {
    fn scalar(&mut self, scalar: PlyScalar, at: &PlyAt<'_>) -> Result<f64, ScanError> {
        let token = self.token().ok_or_else(|| at.truncated())?;
        scalar.parse_text(token).ok_or_else(|| ScanError::PlyValue {
            line: self.last_line,
            text: token.to_string(),
            type_name: scalar.name(),
            element: at.element.to_string(),
            row: at.row,
            property: at.property.to_string(),
        })
    }

    fn skip(&mut self, scalar: PlyScalar, count: usize, at: &PlyAt<'_>) -> Result<(), ScanError> {
        for _ in 0..count {
            self.scalar(scalar, at)?;
        }
        Ok(())
    }

    fn finish(mut self) -> Result<(), ScanError> {
        match self.token() {
            None => Ok(()),
            Some(token) => Err(ScanError::PlyTrailingData {
                found: format!("line {}: \"{token}\"", self.last_line),
            }),
        }
    }
}

struct BinaryBody<'a> {
    rest: &'a [u8],
}

impl BinaryBody<'_> {
    fn take(&mut self, bytes: usize) -> Option<&[u8]> {
        if bytes > self.rest.len() {
            return None;
        }
        let (taken, rest) = self.rest.split_at(bytes);
        self.rest = rest;
        Some(taken)
    }
}

impl PlyBody for BinaryBody<'_> {
    fn scalar(&mut self, scalar: PlyScalar, at: &PlyAt<'_>) -> Result<f64, ScanError> {
        self.take(scalar.size_bytes())
            .and_then(|bytes| scalar.read_le(bytes))
            .ok_or_else(|| at.truncated())
    }

    fn skip(&mut self, scalar: PlyScalar, count: usize, at: &PlyAt<'_>) -> Result<(), ScanError> {
        count
            .checked_mul(scalar.size_bytes())
            .and_then(|bytes| self.take(bytes))
            .map(|_| ())
            .ok_or_else(|| at.truncated())
    }

    fn finish(self) -> Result<(), ScanError> {
        if self.rest.is_empty() {
            Ok(())
        } else {
            Err(ScanError::PlyTrailingData {
                found: format!("{} bytes", self.rest.len()),
            })
        }
    }
}

/// The fuzz target of the scan parsers: both must return, whatever the bytes. Returns whether
/// either accepted them.
pub fn fuzz_scan(data: &[u8]) -> bool {
    let csv = std::str::from_utf8(data).is_ok_and(|text| parse_scan_csv(text).is_ok());
    let ply = parse_scan_ply(data).is_ok();
    csv || ply
}

// ------------------------------------------------------------------------------------------------
// Projection onto named tracks
// ------------------------------------------------------------------------------------------------

/// The nearest point of one track to a plan point.
#[derive(Clone, Copy, Debug, PartialEq)]
struct TrackFoot {
    foot: YardPoint,
    /// Arc length along the track, mm.
    s_mm: f64,
    /// Positive to the left facing increasing track s, mm.
    lateral_mm: f64,
    distance_mm: f64,
}

/// The nearest point of `track` to `q` (plan frame), over all its edges.
fn project_on_track(graph: &TrackGraph, track: &Track, q: YardPoint) -> Option<TrackFoot> {
    let mut offset_mm = 0.0;
    let mut best: Option<TrackFoot> = None;
    for step in &track.path {
        let length_mm = graph.edge(step.edge).length_mm();
        let p = graph.project_on_edge(step.edge, q);
        let along_mm = match step.direction {
            Direction::Increasing => p.pos.s_mm,
            Direction::Decreasing => length_mm - p.pos.s_mm,
        };
        let foot = TrackFoot {
            foot: p.foot,
            s_mm: offset_mm + along_mm,
            lateral_mm: p.lateral_mm * step.direction.sign(),
            distance_mm: p.distance_mm,
        };
        if best.is_none_or(|b| foot.distance_mm < b.distance_mm) {
            best = Some(foot);
        }
        offset_mm += length_mm;
    }
    best
}

/// The plan point at arc length `s_mm` along `track` (clamped to it).
fn point_on_track(graph: &TrackGraph, track: &Track, s_mm: f64) -> Option<YardPoint> {
    let mut offset_mm = 0.0;
    let last = track.path.len().checked_sub(1)?;
    for (i, step) in track.path.iter().enumerate() {
        let length_mm = graph.edge(step.edge).length_mm();
        if s_mm <= offset_mm + length_mm || i == last {
            let along_mm = (s_mm - offset_mm).clamp(0.0, length_mm);
            let edge_s_mm = match step.direction {
                Direction::Increasing => along_mm,
                Direction::Decreasing => length_mm - along_mm,
            };
            return Some(
                graph
                    .pose_at(TrackPos {
                        edge: step.edge,
                        s_mm: edge_s_mm,
                    })
                    .at,
            );
        }
        offset_mm += length_mm;
    }
    None
}

/// A scan point's nearest track.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Nearest {
    track: TrackId,
    foot: TrackFoot,
}

/// Each scan point's nearest track within `max_distance_mm` under `scan_from_plan`, in scan order.
fn assign(
    graph: &TrackGraph,
    points: &[YardPoint],
    scan_from_plan: RigidTransform2,
    max_distance_mm: f64,
) -> Vec<Option<Nearest>> {
    points
        .iter()
        .map(|&p| {
            let q = scan_from_plan.apply_inverse(p);
            let mut best: Option<Nearest> = None;
            for (index, track) in graph.tracks().iter().enumerate() {
                let Some(foot) = project_on_track(graph, track, q) else {
                    continue;
                };
                if best.is_none_or(|b| foot.distance_mm < b.foot.distance_mm) {
                    best = Some(Nearest {
                        track: TrackId(u32::try_from(index).unwrap_or(u32::MAX)),
                        foot,
                    });
                }
            }
            best.filter(|b| b.foot.distance_mm <= max_distance_mm)
        })
        .collect()
}

// ------------------------------------------------------------------------------------------------
// Fit
// ------------------------------------------------------------------------------------------------

fn check_options(options: &FitOptions) -> Result<(), ScanError> {
    let positive = |name: &'static str, value: f64| {
        if value.is_finite() && value > 0.0 {
            Ok(())
        } else {
            Err(ScanError::BadOption {
                name,
                value,
                requirement: "must be a positive finite number",
            })
        }
    };
    positive("max_distance_mm", options.max_distance_mm)?;
    positive("tolerance_mm", options.tolerance_mm)?;
    if options.max_iterations == 0 {
        return Err(ScanError::BadOption {
            name: "max_iterations",
            value: 0.0,
            requirement: "must be at least 1",
        });
    }
    Ok(())
}

/// Tracks named in an error before the rest are counted.
const NAMES_SHOWN: usize = 4;

/// `names` for a message: `track "a"`, or `tracks "a", "b" and 3 more`.
fn name_list(names: &[String]) -> String {
    let quoted: Vec<String> = names
        .iter()
        .take(NAMES_SHOWN)
        .map(|n| format!("{n:?}"))
        .collect();
    match names.len() {
        0 => "no track".to_owned(),
        1 => format!("track {}", quoted.join("")),
        n if n <= NAMES_SHOWN => format!("tracks {}", quoted.join(", ")),
        n => format!("tracks {} and {} more", quoted.join(", "), n - NAMES_SHOWN),
    }
}

/// The rigid `scan_from_plan` that best maps the foot points onto their scan points (Umeyama).
fn fit_pairs(
    graph: &TrackGraph,
    points: &[YardPoint],
    assignment: &[Option<Nearest>],
    max_distance_mm: f64,
) -> Result<RigidTransform2, ScanError> {
    let pairs: Vec<PointPair> = points
        .iter()
        .zip(assignment)
        .filter_map(|(p, a)| {
            a.map(|a| {
                PointPair::new(
                    [a.foot.foot.x_mm, a.foot.foot.y_mm, 0.0],
                    [p.x_mm, p.y_mm, 0.0],
                )
            })
        })
        .collect();
    if pairs.len() < MIN_PAIRS {
        let bare_tracks = graph
            .tracks()
            .iter()
            .enumerate()
            .filter(|(index, _)| {
                !assignment
                    .iter()
                    .flatten()
                    .any(|a| usize::try_from(a.track.0).is_ok_and(|t| t == *index))
            })
            .map(|(_, track)| track.name.clone())
            .collect();
        return Err(ScanError::TooFewPointsNearTracks {
            found: pairs.len(),
            needed: MIN_PAIRS,
            max_distance_mm,
            bare_tracks,
        });
    }
    let registration = Registration::fit(&pairs, RegistrationKind::Rigid).map_err(|e| match e {
        RegistrationError::Degenerate {
            singular_value_mm,
            min_mm,
            ..
        } => ScanError::Degenerate {
            spread_mm: singular_value_mm,
            min_mm,
        },
        other => ScanError::Registration(other),
    })?;
    let [[r00, _, _], [r10, _, _], _] = registration.rotation;
    let [dx_mm, dy_mm, _] = registration.translation_mm;
    Ok(RigidTransform2 {
        dx_mm,
        dy_mm,
        rotation_mrad: r10.atan2(r00) * 1e3,
    })
}

/// The largest distance the assigned foot points move between two transforms, mm.
fn largest_move_mm(
    assignment: &[Option<Nearest>],
    from: RigidTransform2,
    to: RigidTransform2,
) -> f64 {
    assignment
        .iter()
        .flatten()
        .map(|a| from.apply(a.foot.foot).distance_to(to.apply(a.foot.foot)))
        .fold(0.0, f64::max)
}

/// The mean of `points`; the origin when there are none.
fn centroid(points: impl Iterator<Item = YardPoint>) -> YardPoint {
    let (n, sum) = points.fold((0_usize, Vec2::default()), |(n, sum), p| {
        (n + 1, sum + (p - YardPoint::default()))
    });
    if n == 0 {
        YardPoint::default()
    } else {
        YardPoint::default() + sum * (1.0 / n as f64)
    }
}

fn residuals_of_track(assignment: &[Option<Nearest>], track: TrackId) -> Option<Residuals> {
    Residuals::of(
        assignment
            .iter()
            .flatten()
            .filter(|a| a.track == track)
            .map(|a| a.foot.distance_mm),
    )
}

/// Fits the plan to a scan: the rigid transform `scan_from_plan` and each track's residuals before
/// and after (see the module documentation for the method).
pub fn fit_layout(
    graph: &TrackGraph,
    scan: &Scan,
    options: FitOptions,
) -> Result<ScanFit, ScanError> {
    check_options(&options)?;
    if scan.points.is_empty() {
        return Err(ScanError::Empty);
    }
    let points: Vec<YardPoint> = scan.xy().collect();
    let before = assign(
        graph,
        &points,
        RigidTransform2::IDENTITY,
        options.max_distance_mm,
    );
    let mut transform = RigidTransform2::IDENTITY;
    let mut assignment = before.clone();
    let mut iterations = 0;
    let mut change_mm = f64::INFINITY;
    while change_mm > options.tolerance_mm {
        if iterations == options.max_iterations {
            return Err(ScanError::NoConvergence {
                iterations,
                change_mm,
                tolerance_mm: options.tolerance_mm,
            });
        }
        iterations += 1;
        let next = fit_pairs(graph, &points, &assignment, options.max_distance_mm)?;
        change_mm = largest_move_mm(&assignment, transform, next);
        transform = next;
        assignment = assign(graph, &points, transform, options.max_distance_mm);
    }

    let mut tracks = Vec::with_capacity(graph.tracks().len());
    let mut uncovered = Vec::new();
    for (index, track) in graph.tracks().iter().enumerate() {
        let id = TrackId(u32::try_from(index).unwrap_or(u32::MAX));
        let fit = TrackFit {
            track: id,
            name: track.name.clone(),
            length_mm: track.length_mm,
            before: residuals_of_track(&before, id),
            after: residuals_of_track(&assignment, id),
        };
        if fit.points() < options.min_points_per_track {
            match options.uncovered {
                UncoveredTracks::Fail => {
                    return Err(ScanError::NoPointsNearTrack {
                        track: track.name.clone(),
                        found: fit.points(),
                        needed: options.min_points_per_track,
                        max_distance_mm: options.max_distance_mm,
                    });
                }
                UncoveredTracks::Report => uncovered.push(track.name.clone()),
            }
        }
        tracks.push(fit);
    }
    let assigned: Vec<AssignedPoint> = assignment
        .iter()
        .zip(&points)
        .enumerate()
        .filter_map(|(index, (a, &scan_xy))| {
            a.map(|a| AssignedPoint {
                index,
                scan_xy,
                track: a.track,
                s_mm: a.foot.s_mm,
                lateral_mm: a.foot.lateral_mm,
            })
        })
        .collect();
    Ok(ScanFit {
        scan_from_plan: transform,
        iterations,
        plan_centroid: centroid(assignment.iter().flatten().map(|a| a.foot.foot)),
        tracks,
        overall_before: Residuals::of(before.iter().flatten().map(|a| a.foot.distance_mm)),
        overall_after: Residuals::of(assignment.iter().flatten().map(|a| a.foot.distance_mm)),
        outliers: points.len() - assigned.len(),
        uncovered,
        assigned,
    })
}

// ------------------------------------------------------------------------------------------------
// Lateral reference
// ------------------------------------------------------------------------------------------------

/// One track's scanned centreline: its scan points in order of arc length (scan frame).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ScanPolyline {
    pub track: TrackId,
    pub name: String,
    /// At least two, the first and last extended to the track's ends along the end segments.
    pub vertices: Vec<YardPoint>,
}

/// The nearest point of a polyline to a query point.
#[derive(Clone, Copy, Debug, PartialEq)]
struct PolylineFoot {
    distance_mm: f64,
    lateral_mm: f64,
}

impl ScanPolyline {
    /// Joins `points` (track arc length, scan position), sorted here, into the polyline of a track
    /// of length `length_mm`; `None` with fewer than two distinct points.
    fn new(
        track: TrackId,
        name: &str,
        length_mm: f64,
        mut points: Vec<(f64, YardPoint)>,
    ) -> Option<Self> {
        points.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut vertices: Vec<YardPoint> = Vec::with_capacity(points.len() + 2);
        for &(_, p) in &points {
            if vertices
                .last()
                .is_none_or(|&last| last.distance_to(p) > MIN_SEGMENT_MM)
            {
                vertices.push(p);
            }
        }
        let (&(s_first, _), &(s_last, _)) = (points.first()?, points.last()?);
        let [first, second, ..] = vertices.as_slice() else {
            return None;
        };
        let [.., before_last, last] = vertices.as_slice() else {
            return None;
        };
        // Picked points rarely sit at the very ends: extend along the end segments to the track's.
        let start = *first + unit(*first - *second) * s_first.max(0.0);
        let end = *last + unit(*last - *before_last) * (length_mm - s_last).max(0.0);
        if let Some(v) = vertices.first_mut() {
            *v = start;
        }
        if let Some(v) = vertices.last_mut() {
            *v = end;
        }
        Some(Self {
            track,
            name: name.to_string(),
            vertices,
        })
    }

    /// The signed distance of `q` to the polyline, positive to its left. At a vertex the side is
    /// taken against the bisector of the two segments meeting there.
    fn foot(&self, q: YardPoint) -> Option<PolylineFoot> {
        let segments: Vec<(YardPoint, Vec2)> = self
            .vertices
            .windows(2)
            .filter_map(|w| match w {
                [a, b] => Some((*a, *b - *a)),
                _ => None,
            })
            .filter(|(_, ab)| ab.norm() > MIN_SEGMENT_MM)
            .collect();
        let mut best: Option<(f64, usize, f64)> = None;
        for (i, &(a, ab)) in segments.iter().enumerate() {
            let t = ((q - a).dot(ab) / ab.norm_squared()).clamp(0.0, 1.0);
            let d = q.distance_to(a + ab * t);
            if best.is_none_or(|(bd, _, _)| d < bd) {
                best = Some((d, i, t));
            }
        }
        let (distance_mm, i, t) = best?;
        let (a, ab) = *segments.get(i)?;
        let neighbour = if t <= 0.0 {
            i.checked_sub(1).and_then(|j| segments.get(j))
        } else if t >= 1.0 {
            segments.get(i + 1)
        } else {
            None
        };
        let direction = match neighbour {
            Some(&(_, other)) => unit(ab) + unit(other),
            None => ab,
        };
        let side = direction.cross(q - (a + ab * t));
        Some(PolylineFoot {
            distance_mm,
            lateral_mm: if side < 0.0 {
                -distance_mm
            } else {
                distance_mm
            },
        })
    }
}

fn unit(v: Vec2) -> Vec2 {
    let n = v.norm();
    if n > 0.0 { v * (1.0 / n) } else { v }
}

/// The lateral reference of a scanned layout: each track's scan points joined into a polyline.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ScanReference {
    /// The tracks with at least two points, in plan order.
    pub polylines: Vec<ScanPolyline>,
}

impl ScanReference {
    /// The reference of a fit: per track, its assigned points ordered by arc length along it.
    pub fn from_fit(fit: &ScanFit) -> Self {
        let polylines = fit
            .tracks
            .iter()
            .filter_map(|track| {
                let points: Vec<(f64, YardPoint)> = fit
                    .assigned
                    .iter()
                    .filter(|a| a.track == track.track)
                    .map(|a| (a.s_mm, a.scan_xy))
                    .collect();
                ScanPolyline::new(track.track, &track.name, track.length_mm, points)
            })
            .collect();
        Self { polylines }
    }

    /// The nearest track polyline to `xy` and the signed distance to it, positive to the left facing
    /// increasing s, mm; `None` when the reference has no track.
    pub fn lateral_mm(&self, xy: YardPoint) -> Option<(TrackId, f64)> {
        self.polylines
            .iter()
            .filter_map(|p| p.foot(xy).map(|f| (p.track, f)))
            .min_by(|a, b| a.1.distance_mm.total_cmp(&b.1.distance_mm))
            .map(|(track, foot)| (track, foot.lateral_mm))
    }

    /// The polyline of one track, if it has one.
    pub fn polyline(&self, track: TrackId) -> Option<&ScanPolyline> {
        self.polylines.iter().find(|p| p.track == track)
    }
}

// ------------------------------------------------------------------------------------------------
// Synthetic scans
// ------------------------------------------------------------------------------------------------

/// A standard normal sample (Box–Muller), from the caller's seeded source.
fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>(); // in (0, 1]
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A scan of the layout as built: every track sampled along its centreline, both ends included,
/// the whole moved by `options.scan_from_plan`, each coordinate (z from 0) with Gaussian noise.
/// Tracks come in plan order; a spacing that is not a positive number gives the ends only.
pub fn synthetic_scan(graph: &TrackGraph, options: SyntheticScanOptions) -> Scan {
    synthetic_scan_of(graph, options, |_| true)
}

/// [`synthetic_scan`] of the tracks `include` accepts (the random draws differ from the full scan).
fn synthetic_scan_of(
    graph: &TrackGraph,
    options: SyntheticScanOptions,
    include: impl Fn(&Track) -> bool,
) -> Scan {
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let mut points = Vec::new();
    for track in graph.tracks().iter().filter(|t| include(t)) {
        let intervals = (track.length_mm / options.spacing_mm).ceil();
        // A whole number in [1, MAX_SYNTHETIC_INTERVALS]: exact in usize.
        let intervals = if intervals.is_finite() && intervals >= 1.0 {
            intervals.min(MAX_SYNTHETIC_INTERVALS) as usize
        } else {
            1
        };
        for i in 0..=intervals {
            let s_mm = track.length_mm * i as f64 / intervals as f64;
            let Some(plan) = point_on_track(graph, track, s_mm) else {
                continue;
            };
            let p = options.scan_from_plan.apply(plan);
            points.push(YardPoint3 {
                x_mm: p.x_mm + options.noise_mm * gaussian(&mut rng),
                y_mm: p.y_mm + options.noise_mm * gaussian(&mut rng),
                z_mm: options.noise_mm * gaussian(&mut rng),
            });
        }
    }
    Scan { points }
}

/// The text of `layout/scans/test-field.csv`: [`synthetic_scan`] of the test field with
/// [`TEST_FIELD_SCAN_OPTIONS`] and a header saying how it was made.
pub fn test_field_scan_csv(graph: &TrackGraph) -> String {
    let o = TEST_FIELD_SCAN_OPTIONS;
    let comment = format!(
        "GENERATED -- do not edit by hand. A synthetic scan of layout/test-field.toml made by\n\
         yardmaster::plan::scan::synthetic_scan (TEST_FIELD_SCAN_OPTIONS): track-centre points every\n\
         <= {} mm along every track, the layout moved by scan_from_plan dx = {} mm, dy = {} mm,\n\
         rotation = {} mrad (about the yard origin), Gaussian noise sigma = {} mm on x, y and z,\n\
         ChaCha8 seed {}. Regenerate: YARDMASTER_WRITE_SCAN=1 cargo test --test scan_file",
        o.spacing_mm,
        o.scan_from_plan.dx_mm,
        o.scan_from_plan.dy_mm,
        o.scan_from_plan.rotation_mrad,
        o.noise_mm,
        o.seed
    );
    scan_to_csv(&synthetic_scan(graph, o), &comment)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::plan::parse_layout;

    const TEST_FIELD: &str = include_str!("../../layout/test-field.toml");
    const SHIPPED_SCAN: &str = include_str!("../../layout/scans/test-field.csv");

    fn test_field() -> TrackGraph {
        parse_layout("layout/test-field.toml", TEST_FIELD).unwrap()
    }

    fn noise_free(scan_from_plan: RigidTransform2) -> SyntheticScanOptions {
        SyntheticScanOptions {
            noise_mm: 0.0,
            scan_from_plan,
            ..TEST_FIELD_SCAN_OPTIONS
        }
    }

    fn track_id(graph: &TrackGraph, name: &str) -> TrackId {
        graph.track_named(name).unwrap()
    }

    // ---- CSV ----------------------------------------------------------------------------------

    #[test]
    fn csv_reads_points_with_header_comments_and_blank_lines() {
        let text = "# a scan\n\nx_mm, y_mm, z_mm\n1,2,3\n  4.5 , -6e1 ,0 # picked twice\n\n";
        let scan = parse_scan_csv(text).unwrap();
        assert_eq!(
            scan.points,
            vec![
                YardPoint3 {
                    x_mm: 1.0,
                    y_mm: 2.0,
                    z_mm: 3.0
                },
                YardPoint3 {
                    x_mm: 4.5,
                    y_mm: -60.0,
                    z_mm: 0.0
                },
            ]
        );
        // Without a header, and with CRLF line ends.
        assert_eq!(
            parse_scan_csv("1,2,3\r\n4.5,-60,0\r\n").unwrap(),
            scan,
            "headerless"
        );
    }

    #[test]
    fn csv_errors_name_the_line_and_the_problem() {
        let cases: [(&str, ScanError); 6] = [
            (
                "x,y,z\n1,2,3\n1,2\n",
                ScanError::CsvColumns { line: 3, found: 2 },
            ),
            (
                "# c\n1,2,3\n4,five,6\n",
                ScanError::CsvNumber {
                    line: 3,
                    column: 2,
                    axis: "y",
                    text: "five".to_string(),
                },
            ),
            (
                "1,2,NaN\n",
                ScanError::CsvNumber {
                    line: 1,
                    column: 3,
                    axis: "z",
                    text: "NaN".to_string(),
                },
            ),
            (
                "y,x,z\n1,2,3\n",
                ScanError::CsvHeader {
                    line: 1,
                    found: "y,x,z".to_string(),
                },
            ),
            // A header after the first point is a bad number, not a header.
            (
                "1,2,3\nx,y,z\n",
                ScanError::CsvNumber {
                    line: 2,
                    column: 1,
                    axis: "x",
                    text: "x".to_string(),
                },
            ),
            ("# nothing\nx,y,z\n", ScanError::Empty),
        ];
        for (text, expected) in cases {
            assert_eq!(parse_scan_csv(text), Err(expected), "{text:?}");
        }
        assert_eq!(
            ScanError::CsvNumber {
                line: 3,
                column: 2,
                axis: "y",
                text: "five".to_string()
            }
            .to_string(),
            "line 3, column 2 (y): \"five\" is not a finite number"
        );
    }

    #[test]
    fn csv_round_trips_to_the_micrometre() {
        let scan = synthetic_scan(&test_field(), TEST_FIELD_SCAN_OPTIONS);
        let back = parse_scan_csv(&scan_to_csv(&scan, "two\nlines")).unwrap();
        assert_eq!(back.points.len(), scan.points.len());
        for (a, b) in scan.points.iter().zip(&back.points) {
            assert!((a.x_mm - b.x_mm).abs() <= 5e-4 && (a.y_mm - b.y_mm).abs() <= 5e-4);
            assert!((a.z_mm - b.z_mm).abs() <= 5e-4);
        }
    }

    // ---- PLY ----------------------------------------------------------------------------------

    /// A camera element before the vertices, colour between the coordinates in the order z, x, y,
    /// and a face element with a list after them: all but the coordinates must be skipped.
    fn ply_header(format: &str, coordinate: &str, vertices: usize) -> String {
        format!(
            "ply\nformat {format} 1.0\ncomment made by the scan tests\nobj_info picked by hand\n\
             element camera 1\nproperty float view_px\nproperty list uchar int tags\n\
             element vertex {vertices}\nproperty {coordinate} z\nproperty uchar red\n\
             property {coordinate} x\nproperty {coordinate} y\nproperty ushort label\n\
             element face 2\nproperty list uchar int vertex_indices\nend_header\n"
        )
    }

    fn ply_ascii(scan: &Scan) -> Vec<u8> {
        let mut text = ply_header("ascii", "double", scan.points.len());
        text.push_str("640.5 2 7 -9\n");
        for (i, p) in scan.points.iter().enumerate() {
            let _ = writeln!(
                text,
                "{:.3} {} {:.3}\n  {:.3} {}",
                p.z_mm,
                i % 256,
                p.x_mm,
                p.y_mm,
                i % 65536
            );
        }
        text.push_str("3 0 1 2\n3 2 3 0\n");
        text.into_bytes()
    }

    fn ply_binary(scan: &Scan, single: bool) -> Vec<u8> {
        let coordinate = if single { "float" } else { "double" };
        let mut bytes =
            ply_header("binary_little_endian", coordinate, scan.points.len()).into_bytes();
        bytes.extend(640.5_f32.to_le_bytes());
        bytes.push(2);
        bytes.extend(7_i32.to_le_bytes());
        bytes.extend((-9_i32).to_le_bytes());
        let coordinate_bytes = |bytes: &mut Vec<u8>, v: f64| {
            if single {
                bytes.extend((v as f32).to_le_bytes());
            } else {
                bytes.extend(v.to_le_bytes());
            }
        };
        for (i, p) in scan.points.iter().enumerate() {
            coordinate_bytes(&mut bytes, p.z_mm);
            bytes.push(u8::try_from(i % 256).unwrap());
            coordinate_bytes(&mut bytes, p.x_mm);
            coordinate_bytes(&mut bytes, p.y_mm);
            bytes.extend(u16::try_from(i % 65536).unwrap().to_le_bytes());
        }
        for face in [[0_i32, 1, 2], [2, 3, 0]] {
            bytes.push(3);
            for v in face {
                bytes.extend(v.to_le_bytes());
            }
        }
        bytes
    }

    /// The shipped scan's first points, as read from the CSV.
    fn small_scan() -> Scan {
        let mut scan = parse_scan_csv(SHIPPED_SCAN).unwrap();
        scan.points.truncate(40);
        scan
    }

    #[test]
    fn ply_ascii_and_binary_read_the_same_points_as_the_csv() {
        let csv = small_scan();
        assert_eq!(parse_scan_ply(&ply_ascii(&csv)).unwrap(), csv, "ascii");
        assert_eq!(
            parse_scan_ply(&ply_binary(&csv, false)).unwrap(),
            csv,
            "binary double"
        );
        let single = parse_scan_ply(&ply_binary(&csv, true)).unwrap();
        assert_eq!(single.points.len(), csv.points.len());
        for (a, b) in single.points.iter().zip(&csv.points) {
            // float's 24-bit mantissa at up to 8 m: 0.5 µm.
            assert!((a.x_mm - b.x_mm).abs() < 1e-3 && (a.y_mm - b.y_mm).abs() < 1e-3);
            assert!((a.z_mm - b.z_mm).abs() < 1e-3);
        }
        // CRLF header lines as written on Windows.
        let crlf = String::from_utf8(ply_ascii(&csv))
            .unwrap()
            .replace('\n', "\r\n");
        assert_eq!(parse_scan_ply(crlf.as_bytes()).unwrap(), csv, "crlf");
    }

    #[test]
    fn ply_errors_are_specific() {
        let csv = small_scan();
        let ascii = String::from_utf8(ply_ascii(&csv)).unwrap();
        let binary = ply_binary(&csv, false);
        let cases: Vec<(Vec<u8>, ScanError)> = vec![
            (b"PLY\n".to_vec(), ScanError::PlyMagic),
            (Vec::new(), ScanError::PlyMagic),
            (
                ascii
                    .replace("ascii 1.0", "binary_big_endian 1.0")
                    .into_bytes(),
                ScanError::PlyFormat {
                    line: 2,
                    found: "binary_big_endian 1.0".to_string(),
                },
            ),
            (
                ascii.replace("double x", "double u").into_bytes(),
                ScanError::PlyMissingCoordinate { axis: "x" },
            ),
            (
                ascii.replace("double y", "int y").into_bytes(),
                ScanError::PlyCoordinateType {
                    axis: "y",
                    found: "int".to_string(),
                },
            ),
            (
                ascii
                    .replace("element vertex", "element point")
                    .into_bytes(),
                ScanError::PlyNoVertices,
            ),
            (
                ascii
                    .get(..ascii.find("end_header").unwrap())
                    .unwrap()
                    .into(),
                ScanError::PlyNoEndHeader,
            ),
            (
                ascii
                    .replace("property uchar red", "property colour red")
                    .into_bytes(),
                ScanError::PlyType {
                    line: 10,
                    found: "colour".to_string(),
                },
            ),
            (
                ascii.replace("obj_info", "material").into_bytes(),
                ScanError::PlyKeyword {
                    line: 4,
                    keyword: "material".to_string(),
                },
            ),
            (
                binary.get(..binary.len() - 1).unwrap().to_vec(),
                ScanError::PlyTruncated {
                    element: "face".to_string(),
                    row: 1,
                    property: "vertex_indices".to_string(),
                },
            ),
            (
                [binary.as_slice(), b"junk"].concat(),
                ScanError::PlyTrailingData {
                    found: "4 bytes".to_string(),
                },
            ),
        ];
        for (bytes, expected) in cases {
            assert_eq!(
                parse_scan_ply(&bytes),
                Err(expected),
                "{:?}",
                String::from_utf8_lossy(bytes.get(..60).unwrap_or(&bytes))
            );
        }
        // A bad value names its line: line 18 holds the first vertex's z, red and x.
        let mut lines: Vec<&str> = ascii.lines().collect();
        lines[17] = "1.0 red 2.0";
        let error = parse_scan_ply(lines.join("\n").as_bytes()).unwrap_err();
        assert_eq!(
            error.to_string(),
            "line 18: \"red\" is not a valid uchar (element \"vertex\" row 0, property \"red\")"
        );
    }

    #[test]
    fn scan_parsers_reject_every_truncation_and_survive_corruption() {
        let csv = small_scan();
        let ascii = ply_ascii(&csv);
        let binary = ply_binary(&csv, false);
        assert!(fuzz_scan(&ascii) && fuzz_scan(&binary) && fuzz_scan(SHIPPED_SCAN.as_bytes()));
        // The body must be complete: every proper prefix of the binary file is refused.
        for end in 0..binary.len() {
            assert!(parse_scan_ply(binary.get(..end).unwrap()).is_err(), "{end}");
        }
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for input in [&ascii, &binary] {
            for _ in 0..2000 {
                let mut corrupted = input.clone();
                for _ in 0..4 {
                    let at = rng.random_range(0..corrupted.len());
                    corrupted[at] = rng.random::<u8>();
                }
                let _ = fuzz_scan(&corrupted);
            }
        }
        // Counts far beyond the data end with an error, not a hang or an allocation.
        let huge = "ply\nformat binary_little_endian 1.0\nelement vertex 18446744073709551615\n\
                    property double x\nproperty double y\nproperty double z\n\
                    property list uint uchar n\nend_header\n";
        let mut bytes = huge.as_bytes().to_vec();
        bytes.extend([0_u8; 24]);
        bytes.extend(u32::MAX.to_le_bytes());
        assert!(matches!(
            parse_scan_ply(&bytes),
            Err(ScanError::PlyTruncated { row: 0, .. })
        ));
    }

    // ---- fit ----------------------------------------------------------------------------------

    /// The fit moves the layout's centre within 0.3 mm of where the true misplacement does, and
    /// turns it within 0.2 mrad. (About the yard origin, 3.4 m from the centre, the translation
    /// carries the rotation's error, σ ≈ 0.07 mrad at 1.5 mm noise, times that lever arm.)
    fn assert_recovers(fit: &ScanFit, expected: RigidTransform2) {
        let found = fit.scan_from_plan;
        let miss = found.shift_at(fit.plan_centroid) - expected.shift_at(fit.plan_centroid);
        assert!(
            miss.norm() < 0.3 && (found.rotation_mrad - expected.rotation_mrad).abs() < 0.2,
            "found {found:?}, expected {expected:?}: {miss:?} off at {:?}",
            fit.plan_centroid
        );
    }

    #[test]
    fn fit_recovers_the_synthetic_misplacement() {
        let graph = test_field();
        let scan = parse_scan_csv(SHIPPED_SCAN).unwrap();
        let fit = fit_layout(&graph, &scan, FitOptions::default()).unwrap();
        assert_recovers(&fit, TEST_FIELD_SCAN_OPTIONS.scan_from_plan);
        assert!(fit.iterations <= 40, "{} iterations", fit.iterations);
        assert_eq!(fit.outliers, 0);
        assert!(fit.uncovered.is_empty());
        // Noise-free, the fit converges on the misplacement itself: to 0.1 mm at the default
        // tolerance (the iteration converges linearly, so it stops a few steps short), and to
        // 0.002 mm at a tolerance of 0.1 µm.
        let offset = RigidTransform2 {
            dx_mm: -8.0,
            dy_mm: 5.0,
            rotation_mrad: -1.5,
        };
        let clean = synthetic_scan(&graph, noise_free(offset));
        for (tolerance_mm, close_mm) in [(DEFAULT_TOLERANCE_MM, 0.1), (1e-4, 0.002)] {
            let options = FitOptions {
                tolerance_mm,
                ..FitOptions::default()
            };
            let exact = fit_layout(&graph, &clean, options).unwrap();
            let found = exact.scan_from_plan;
            assert!(
                (found.dx_mm - offset.dx_mm).abs() < close_mm
                    && (found.dy_mm - offset.dy_mm).abs() < close_mm
                    && (found.rotation_mrad - offset.rotation_mrad).abs() < close_mm / 3.0,
                "tolerance {tolerance_mm}: {found:?}"
            );
            assert!(exact.overall_after.unwrap().max_mm < close_mm);
        }
    }

    #[test]
    fn residuals_after_the_fit_are_the_scan_noise() {
        let graph = test_field();
        let scan = parse_scan_csv(SHIPPED_SCAN).unwrap();
        let fit = fit_layout(&graph, &scan, FitOptions::default()).unwrap();
        let noise_mm = TEST_FIELD_SCAN_OPTIONS.noise_mm;
        let before = fit.overall_before.unwrap();
        let after = fit.overall_after.unwrap();
        assert_eq!(after.points, scan.points.len());
        // Across the track only: the along-track noise slides along it.
        assert!(
            (after.rms_mm - noise_mm).abs() < 0.1 * noise_mm,
            "{after:?}"
        );
        // The misplacement adds about 1.3 mm RMS across the tracks before the fit.
        assert!(before.rms_mm > 1.2 * after.rms_mm, "{before:?} {after:?}");
        assert_eq!(fit.tracks.len(), graph.tracks().len());
        for track in &fit.tracks {
            let after = track.after.unwrap();
            let before = track.before.unwrap();
            assert!(
                after.points >= DEFAULT_MIN_POINTS_PER_TRACK,
                "{}: {after:?}",
                track.name
            );
            assert!(after.rms_mm < 2.0 * noise_mm, "{}: {after:?}", track.name);
            assert!(after.max_mm < 5.0 * noise_mm, "{}: {after:?}", track.name);
            assert!(before.rms_mm > 0.0, "{}: {before:?}", track.name);
        }
    }

    #[test]
    fn a_scan_without_a_track_names_it() {
        let graph = test_field();
        let scan = synthetic_scan_of(&graph, TEST_FIELD_SCAN_OPTIONS, |t| t.name != "arrival-3");
        let error = fit_layout(&graph, &scan, FitOptions::default()).unwrap_err();
        assert!(
            matches!(&error, ScanError::NoPointsNearTrack { track, needed: 3, .. } if track == "arrival-3"),
            "{error}"
        );
        assert!(
            error.to_string().starts_with("track \"arrival-3\": "),
            "{error}"
        );
        let reported = fit_layout(
            &graph,
            &scan,
            FitOptions {
                uncovered: UncoveredTracks::Report,
                ..FitOptions::default()
            },
        )
        .unwrap();
        assert_eq!(reported.uncovered, vec!["arrival-3".to_string()]);
        assert_recovers(&reported, TEST_FIELD_SCAN_OPTIONS.scan_from_plan);
    }

    #[test]
    fn far_points_are_outliers_and_bad_options_are_refused() {
        let graph = test_field();
        let mut scan = parse_scan_csv(SHIPPED_SCAN).unwrap();
        let n = scan.points.len();
        // A tripod leg in the middle of the U and a wall point.
        scan.points.push(YardPoint3 {
            x_mm: 3100.0,
            y_mm: 2500.0,
            z_mm: 0.0,
        });
        scan.points.push(YardPoint3 {
            x_mm: -900.0,
            y_mm: 1000.0,
            z_mm: 1200.0,
        });
        let fit = fit_layout(&graph, &scan, FitOptions::default()).unwrap();
        assert_eq!(fit.outliers, 2);
        assert_eq!(fit.assigned.len(), n);
        assert_recovers(&fit, TEST_FIELD_SCAN_OPTIONS.scan_from_plan);
        let bad = FitOptions {
            max_distance_mm: -1.0,
            ..FitOptions::default()
        };
        assert_eq!(
            fit_layout(&graph, &scan, bad).unwrap_err().to_string(),
            "max_distance_mm = -1: must be a positive finite number"
        );
        let far = Scan {
            points: vec![YardPoint3::default(); 5],
        };
        let error = fit_layout(&graph, &far, FitOptions::default()).unwrap_err();
        assert!(
            matches!(&error, ScanError::TooFewPointsNearTracks { found: 0, bare_tracks, .. } if bare_tracks.len() == graph.tracks().len()),
            "{error:?}"
        );
        let first = &graph.tracks()[0].name;
        assert!(
            error
                .to_string()
                .contains(&format!("no scan point lies near tracks {first:?}")),
            "{error}"
        );
        assert!(error.to_string().ends_with(&format!(
            "and {} more (a scan of another place, or in another frame)",
            graph.tracks().len() - NAMES_SHOWN
        )));
    }

    // ---- lateral reference --------------------------------------------------------------------

    #[test]
    fn lateral_mm_of_a_point_left_of_a_track_is_its_offset() {
        let graph = test_field();
        let offset = TEST_FIELD_SCAN_OPTIONS.scan_from_plan;
        let clean = synthetic_scan(&graph, noise_free(offset));
        let reference =
            ScanReference::from_fit(&fit_layout(&graph, &clean, FitOptions::default()).unwrap());
        assert_eq!(reference.polylines.len(), graph.tracks().len());
        let main = track_id(&graph, "main");
        let track = graph.track(main);
        // s = 200 mm is on main-1, a straight: the polyline is the centreline there.
        for (s_mm, tolerance_mm) in [(200.0, 0.02), (1500.0, 1.1)] {
            let plan = point_on_track(&graph, track, s_mm).unwrap();
            let ahead = point_on_track(&graph, track, s_mm + 1.0).unwrap();
            let left = offset.rotate(unit(ahead - plan).left_normal());
            let on_scan = offset.apply(plan);
            for side_mm in [5.0, -5.0] {
                let (found, lateral_mm) = reference.lateral_mm(on_scan + left * side_mm).unwrap();
                assert_eq!(found, main);
                assert!(
                    (lateral_mm - side_mm).abs() < tolerance_mm,
                    "s = {s_mm}: {lateral_mm} for {side_mm}"
                );
            }
        }
        // On the noisy shipped scan, 5 mm left of the true centreline averages 5 mm (away from
        // switches, where another track runs within a few mm).
        let scan = parse_scan_csv(SHIPPED_SCAN).unwrap();
        let noisy =
            ScanReference::from_fit(&fit_layout(&graph, &scan, FitOptions::default()).unwrap());
        let clear_of_other_tracks =
            |plan: YardPoint| {
                graph.tracks().iter().filter(|t| t.name != "main").all(|t| {
                    project_on_track(&graph, t, plan).is_some_and(|f| f.distance_mm > 20.0)
                })
            };
        let samples: Vec<f64> = (1..95)
            .filter_map(|i| {
                let s_mm = f64::from(i) * 103.0;
                let plan = point_on_track(&graph, track, s_mm).unwrap();
                let ahead = point_on_track(&graph, track, s_mm + 1.0).unwrap();
                let left = offset.rotate(unit(ahead - plan).left_normal());
                clear_of_other_tracks(plan).then(|| {
                    let (found, lateral_mm) =
                        noisy.lateral_mm(offset.apply(plan) + left * 5.0).unwrap();
                    assert_eq!(found, main, "s = {s_mm}");
                    lateral_mm
                })
            })
            .collect();
        assert!(samples.len() > 60, "{} samples", samples.len());
        let mean_mm = samples.iter().sum::<f64>() / samples.len() as f64;
        assert!((mean_mm - 5.0).abs() < 0.5, "mean {mean_mm}");
        assert!(
            ScanReference { polylines: vec![] }
                .lateral_mm(YardPoint::default())
                .is_none()
        );
    }

    #[test]
    fn polyline_extends_to_the_track_ends_in_arc_length_order() {
        let points = vec![
            (300.0, YardPoint::new(300.0, 1.0)),
            (100.0, YardPoint::new(100.0, 1.0)),
            (200.0, YardPoint::new(200.0, 1.0)),
        ];
        let line = ScanPolyline::new(TrackId(0), "t", 500.0, points).unwrap();
        assert_eq!(
            line.vertices,
            vec![
                YardPoint::new(0.0, 1.0),
                YardPoint::new(200.0, 1.0),
                YardPoint::new(500.0, 1.0)
            ]
        );
        let foot = line.foot(YardPoint::new(450.0, 4.0)).unwrap();
        assert!((foot.lateral_mm - 3.0).abs() < 1e-12);
        assert!(
            ScanPolyline::new(TrackId(0), "t", 500.0, vec![(1.0, YardPoint::default())]).is_none()
        );
    }

    // ---- the shipped scan ---------------------------------------------------------------------

    #[test]
    fn shipped_test_field_scan_is_current() {
        let expected_text = test_field_scan_csv(&test_field());
        let expected = parse_scan_csv(&expected_text).unwrap();
        let shipped = parse_scan_csv(SHIPPED_SCAN).unwrap();
        let comments = |text: &str| -> Vec<String> {
            text.lines()
                .filter(|l| l.starts_with('#'))
                .map(str::to_string)
                .collect()
        };
        // Coordinates within the last printed digit, so a last-bit difference of the platform's
        // sin/cos/ln cannot fail the comparison.
        let same_points = expected.points.len() == shipped.points.len()
            && expected.points.iter().zip(&shipped.points).all(|(a, b)| {
                (a.x_mm - b.x_mm).abs() <= 2e-3
                    && (a.y_mm - b.y_mm).abs() <= 2e-3
                    && (a.z_mm - b.z_mm).abs() <= 2e-3
            });
        assert!(
            same_points && comments(&expected_text) == comments(SHIPPED_SCAN),
            "layout/scans/test-field.csv is stale (the test field or the synthetic scan changed): \
             rewrite it with `YARDMASTER_WRITE_SCAN=1 cargo test --test scan_file` and commit it"
        );
    }
}
