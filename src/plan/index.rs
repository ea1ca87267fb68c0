//! Orthogonal projection of yard points onto the track, through an R-tree of short edge chunks.
//!
//! Each edge is cut into chunks of at most [`CHUNK_MM`]; the tree holds their bounding boxes. A query
//! visits chunks in order of box distance (a lower bound of the true distance) and stops as soon as
//! that bound exceeds the best foot found, so it projects onto a handful of chunks, not every edge.

use rstar::{AABB, PointDistance, RTree, RTreeObject};

use super::geometry::{EdgeFoot, EdgeGeometry};
use super::graph::{EdgeId, TrackGraph, TrackPos};
use crate::geom::YardPoint;

/// Longest stretch of an edge under one bounding box.
pub const CHUNK_MM: f64 = 100.0;
/// Spacing of the poses sampled to bound a chunk.
const BOUND_STEP_MM: f64 = 10.0;

/// The nearest track position to a yard point.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Projection {
    pub pos: TrackPos,
    pub foot: YardPoint,
    /// Signed distance, positive to the left when facing increasing s, mm.
    pub lateral_mm: f64,
    pub distance_mm: f64,
}

impl Projection {
    /// The projection onto `edge` at the foot `foot` found on it.
    pub fn on_edge(edge: EdgeId, foot: EdgeFoot) -> Self {
        Projection {
            pos: TrackPos {
                edge,
                s_mm: foot.s_mm,
            },
            foot: foot.foot,
            lateral_mm: foot.lateral_mm,
            distance_mm: foot.distance_mm,
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
struct Chunk {
    edge: EdgeId,
    s_lo_mm: f64,
    s_hi_mm: f64,
    bounds: AABB<[f64; 2]>,
}

impl RTreeObject for Chunk {
    type Envelope = AABB<[f64; 2]>;
    fn envelope(&self) -> Self::Envelope {
        self.bounds
    }
}

impl PointDistance for Chunk {
    /// The squared distance to the chunk's box: a lower bound of the distance to the track in it.
    fn distance_2(&self, point: &[f64; 2]) -> f64 {
        self.bounds.distance_2(point)
    }
}

/// The spatial index of a track plan's edges.
#[derive(Clone, Debug)]
pub struct ProjectionIndex {
    tree: RTree<Chunk>,
}

impl ProjectionIndex {
    pub(crate) fn build<'a>(edges: impl Iterator<Item = (EdgeId, &'a EdgeGeometry)>) -> Self {
        let mut chunks = Vec::new();
        for (edge, geometry) in edges {
            let length = geometry.length_mm();
            let count = (length / CHUNK_MM).ceil().max(1.0) as usize;
            for i in 0..count {
                let s_lo = length * i as f64 / count as f64;
                let s_hi = length * (i + 1) as f64 / count as f64;
                chunks.push(Chunk {
                    edge,
                    s_lo_mm: s_lo,
                    s_hi_mm: s_hi,
                    bounds: chunk_bounds(geometry, s_lo, s_hi),
                });
            }
        }
        Self {
            tree: RTree::bulk_load(chunks),
        }
    }
}

/// A box that holds the edge between `s_lo` and `s_hi`: sampled poses grown by the largest sagitta
/// between samples.
fn chunk_bounds(geometry: &EdgeGeometry, s_lo: f64, s_hi: f64) -> AABB<[f64; 2]> {
    let steps = ((s_hi - s_lo) / BOUND_STEP_MM).ceil().max(1.0) as usize;
    let step = (s_hi - s_lo) / steps as f64;
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    let mut max_curvature: f64 = 0.0;
    for i in 0..=steps {
        let s = s_lo + step * i as f64;
        let p = geometry.pose_at(s).at;
        lo = [lo[0].min(p.x_mm), lo[1].min(p.y_mm)];
        hi = [hi[0].max(p.x_mm), hi[1].max(p.y_mm)];
        max_curvature = max_curvature.max(geometry.curvature_at(s).abs());
    }
    let margin = step * step * max_curvature / 8.0 + 1e-6;
    AABB::from_corners(
        [lo[0] - margin, lo[1] - margin],
        [hi[0] + margin, hi[1] + margin],
    )
}

impl TrackGraph {
    /// The nearest track position to `q`, over the whole plan.
    pub fn project(&self, q: YardPoint) -> Option<Projection> {
        let mut best: Option<(EdgeId, EdgeFoot)> = None;
        for (chunk, bound_d2) in self
            .index
            .tree
            .nearest_neighbor_iter_with_distance_2([q.x_mm, q.y_mm])
        {
            if let Some((_, foot)) = &best
                && bound_d2 > foot.distance_mm * foot.distance_mm
            {
                break;
            }
            let foot =
                self.edge(chunk.edge)
                    .geometry
                    .project_within(q, chunk.s_lo_mm, chunk.s_hi_mm);
            if best
                .as_ref()
                .is_none_or(|(_, b)| foot.distance_mm < b.distance_mm)
            {
                best = Some((chunk.edge, foot));
            }
        }
        best.map(|(edge, foot)| Projection::on_edge(edge, foot))
    }

    /// The nearest position to `q` on one edge.
    pub fn project_on_edge(&self, edge: EdgeId, q: YardPoint) -> Projection {
        Projection::on_edge(edge, self.edge(edge).geometry.project(q))
    }

    /// The scan of every edge that [`TrackGraph::project`] avoids; the oracle of its tests and bench.
    pub fn project_by_scan(&self, q: YardPoint) -> Option<Projection> {
        self.edge_ids()
            .map(|edge| self.project_on_edge(edge, q))
            .min_by(|a, b| a.distance_mm.total_cmp(&b.distance_mm))
    }
}
