//! The scanned track plan: track-centre points picked by hand from a 3-D scan of the room, fitted to
//! the plan, and a lateral reference made of them.
//!
//! A scan is a list of yard points in mm ([`Scan`]); the parts: `read` (CSV and PLY in, CSV
//! out), `fit` (the plan's rigid misplacement found by ICP, residuals per track),
//! `reference` (per track a polyline through its points, the lateral reference of replays) and
//! `synthetic` (scans made from the plan with a known misplacement and seeded noise). This file
//! holds what they share: the scan, the plane's rigid transform, the one error type, and where a
//! point lies on a named track.

mod fit;
mod read;
mod reference;
mod synthetic;

pub use fit::*;
pub use read::*;
pub use reference::*;
pub use synthetic::*;

use serde::Serialize;

use crate::fit::FitError;
use crate::geom::{Vec2, YardPoint, YardPoint3};
use crate::plan::graph::{Direction, Track, TrackGraph, TrackId, TrackPos};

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

/// Why a scan could not be read or fitted. Lines count from 1, PLY rows and vertices from 0.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ScanError {
    #[error("the scan holds no points")]
    Empty,
    #[error("not text; a scan is CSV (x,y,z in mm) or PLY (.ply)")]
    CsvNotText,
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
        fit::name_list(bare_tracks)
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
    Fit(FitError),
}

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

#[cfg(test)]
#[allow(clippy::unwrap_used)]
pub(crate) mod test_support {
    use super::*;
    use crate::plan::parse_layout;

    pub(crate) const TEST_FIELD: &str = include_str!("../../../layout/test-field.toml");
    pub(crate) const SHIPPED_SCAN: &str = include_str!("../../../layout/scans/test-field.csv");

    pub(crate) fn test_field() -> TrackGraph {
        parse_layout("layout/test-field.toml", TEST_FIELD).unwrap()
    }

    pub(crate) fn noise_free(scan_from_plan: RigidTransform2) -> SyntheticScanOptions {
        SyntheticScanOptions {
            noise_mm: 0.0,
            scan_from_plan,
            ..TEST_FIELD_SCAN_OPTIONS
        }
    }

    pub(crate) fn track_id(graph: &TrackGraph, name: &str) -> TrackId {
        graph.track_named(name).unwrap()
    }
}
