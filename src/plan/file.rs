//! The track plan file as written (docs/layout-format.md), before validation.
//!
//! Every element keeps its span in the source so validation errors can name the line.

use serde::Deserialize;
use toml::Spanned;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct LayoutFile {
    pub layout: LayoutMeta,
    pub plate: OutlineDef,
    pub room: OutlineDef,
    #[serde(default)]
    pub node: Vec<Spanned<NodeDef>>,
    #[serde(default)]
    pub edge: Vec<Spanned<EdgeDef>>,
    #[serde(default)]
    pub switch: Vec<Spanned<SwitchDef>>,
    #[serde(default)]
    pub buffer_stop: Vec<Spanned<BufferStopDef>>,
    #[serde(default)]
    pub track: Vec<Spanned<TrackDef>>,
    #[serde(default)]
    pub place: Vec<Spanned<PlaceDef>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct LayoutMeta {
    pub name: String,
    #[serde(default)]
    pub description: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct OutlineDef {
    pub outline: Spanned<Vec<[f64; 2]>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct NodeDef {
    pub id: String,
    pub x_mm: f64,
    pub y_mm: f64,
    pub heading_deg: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct EdgeDef {
    pub id: String,
    pub from: String,
    pub to: String,
    #[serde(default)]
    pub from_reversed: bool,
    pub segments: Vec<SegmentDef>,
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub(crate) enum SegmentDef {
    Straight {
        length_mm: f64,
    },
    Arc {
        radius_mm: f64,
        angle_deg: f64,
    },
    Clothoid {
        length_mm: f64,
        start_radius_mm: f64,
        end_radius_mm: f64,
    },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct SwitchDef {
    pub id: String,
    pub node: String,
    pub legs: LegsDef,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct LegsDef {
    pub left: Option<String>,
    pub straight: Option<String>,
    pub right: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct BufferStopDef {
    pub node: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct TrackDef {
    pub name: String,
    pub edges: Vec<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct PlaceDef {
    pub name: String,
    pub track: String,
    pub s_mm: f64,
}
