//! Errors of loading a track plan: each names the file, the line, the element and what is wrong.

use crate::source::{BadValue, Duplicate, FileError};

/// A track plan that could not be loaded.
pub type PlanError = FileError<PlanProblem>;

/// What is wrong with a track plan.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PlanProblem {
    #[error("invalid TOML: {message}")]
    Syntax { message: String },
    #[error("unknown {kind} \"{id}\"")]
    UnknownReference { kind: &'static str, id: String },
    #[error(transparent)]
    Duplicate(#[from] Duplicate),
    #[error(transparent)]
    BadValue(#[from] BadValue),
    #[error("has no segments")]
    NoSegments,
    #[error("ends {gap_mm:.3} mm from node \"{node}\" (the limit is {limit_mm} mm)")]
    Gap {
        node: String,
        gap_mm: f64,
        limit_mm: f64,
    },
    #[error(
        "meets node \"{node}\" at {angle_rad:.4} rad to its axis, a kink (the limit is {limit_rad} rad)"
    )]
    Kink {
        node: String,
        angle_rad: f64,
        limit_rad: f64,
    },
    #[error("has {count} edge ends on its {side} side but is not a switch")]
    NotASwitch { side: char, count: usize },
    #[error("leg \"{position}\" names edge \"{edge}\", which has no end at node \"{node}\"")]
    LegNotAtNode {
        position: &'static str,
        edge: String,
        node: String,
    },
    #[error("legs \"{first}\" and \"{second}\" leave the node on different sides")]
    LegsOnBothSides {
        first: &'static str,
        second: &'static str,
    },
    #[error(
        "needs {legs} legs' worth of ends on the legs' side and one stem opposite; found {legs_side} and {stem_side}"
    )]
    SwitchEnds {
        legs: usize,
        legs_side: usize,
        stem_side: usize,
    },
    #[error("has {count} legs; a switch has two (two-way) or three (three-way)")]
    LegCount { count: usize },
    #[error("is a switch point and has a buffer stop")]
    SwitchWithBufferStop,
    #[error("is a track end without a buffer stop")]
    LooseEnd,
    #[error("has a buffer stop but {ends} edge ends (a buffer stop sits at a track end)")]
    BufferStopNotAtEnd { ends: usize },
    #[error("has no edge ends")]
    IsolatedNode,
    #[error("lists no edges")]
    EmptyTrack,
    #[error("edges \"{from}\" and \"{to}\" do not follow one another through a node")]
    TrackBreak { from: String, to: String },
    #[error("s_mm = {s_mm} lies outside its track \"{track}\" (0 to {length_mm:.1} mm)")]
    PlaceOutsideTrack {
        track: String,
        s_mm: f64,
        length_mm: f64,
    },
    #[error("outline has {points} points; at least 3 are needed")]
    Outline { points: usize },
}
