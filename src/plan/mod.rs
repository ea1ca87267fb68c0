//! The track plan: file format, validated graph, geometry, projection and routes (pure).

mod error;
mod file;
pub mod geometry;
mod graph;
mod index;
mod location;
mod parse;
mod route;
pub mod scan;

pub use error::{PlanError, PlanProblem};
pub use geometry::{EdgeFoot, EdgeGeometry, Segment};
pub use graph::{
    Continuation, DirectedEdge, Direction, Edge, EdgeEnd, EdgeEndKind, EdgeId, LegPosition, Node,
    NodeId, Place, PlanSummary, Side, Switch, SwitchId, SwitchKind, Track, TrackGraph, TrackId,
    TrackPos,
};
pub use index::{CHUNK_MM, Projection};
pub use location::{Located, LocationError};
pub use parse::{JOINT_GAP_LIMIT_MM, JOINT_KINK_LIMIT_RAD, parse_layout};
pub use route::{Route, RouteError, RoutePos};

/// The track plans built into the binary, by name, so the default run needs no files.
pub const BUILTIN_LAYOUTS: &[(&str, &str)] = &[
    ("test-field", include_str!("../../layout/test-field.toml")),
    (
        "tiny-straight",
        include_str!("../../layout/tiny-straight.toml"),
    ),
    ("tiny-loop", include_str!("../../layout/tiny-loop.toml")),
    ("tiny-switch", include_str!("../../layout/tiny-switch.toml")),
];

/// A built-in plan by name, parsed; the name in errors is `layout/<name>.toml`.
pub fn builtin_layout(name: &str) -> Option<Result<TrackGraph, PlanError>> {
    BUILTIN_LAYOUTS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(n, text)| parse_layout(&format!("layout/{n}.toml"), text))
}
