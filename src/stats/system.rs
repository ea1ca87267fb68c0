//! [`PositioningSystem`]: the names of the positioning systems a run or a replay reports on.
//!
//! The snake-case name is the key of `systems` in `run --json`, `replay --json` and report.json
//! (docs/run-json.md), and names the report's plot files.

use std::borrow::Borrow;
use std::fmt;

use serde::{Deserialize, Serialize};
/// A positioning system whose figures a report holds.
///
/// The variants are declared in the alphabetical order of their names, so that a map keyed by
/// them iterates (and serialises) in the same order as one keyed by the names, and [`Borrow<str>`]
/// is consistent with [`Ord`]: `report.systems["fused"]` looks a system up by its name.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PositioningSystem {
    /// The ceiling cameras, each camera's frame through its own pipeline.
    Camera,
    /// The ceiling cameras through the stitched panorama (`--camera-mode both` reports it beside
    /// [`Self::Camera`]; `stitched` reports it as [`Self::Camera`]).
    CameraStitched,
    /// Fusion's output.
    Fused,
    /// The Marvelmind ultrasonic system.
    Marvelmind,
}

impl PositioningSystem {
    /// Every system, in the order of their names.
    pub const ALL: [Self; 4] = [
        Self::Camera,
        Self::CameraStitched,
        Self::Fused,
        Self::Marvelmind,
    ];

    /// The order of the seed's comparison tables: the sensors first, fusion last.
    pub const REPORT_ORDER: [Self; 4] = [
        Self::Marvelmind,
        Self::Camera,
        Self::CameraStitched,
        Self::Fused,
    ];

    /// The name in JSON and in file names (`camera_stitched`).
    pub const fn name(self) -> &'static str {
        match self {
            Self::Camera => "camera",
            Self::CameraStitched => "camera_stitched",
            Self::Fused => "fused",
            Self::Marvelmind => "marvelmind",
        }
    }

    /// The system named `name`, if any.
    pub fn named(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.name() == name)
    }

    /// How the report's tables and plots name it.
    pub const fn display_name(self) -> &'static str {
        match self {
            Self::Marvelmind => "Marvelmind",
            other => other.name(),
        }
    }

    /// Its place in [`Self::REPORT_ORDER`].
    pub fn report_rank(self) -> usize {
        Self::REPORT_ORDER
            .iter()
            .position(|s| *s == self)
            .unwrap_or(Self::REPORT_ORDER.len())
    }
}

impl fmt::Display for PositioningSystem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.pad(self.name())
    }
}

impl Borrow<str> for PositioningSystem {
    fn borrow(&self) -> &str {
        self.name()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_order_of_the_systems_is_the_order_of_their_names() {
        let mut names: Vec<&str> = PositioningSystem::ALL.iter().map(|s| s.name()).collect();
        names.sort_unstable();
        let in_order: Vec<&str> = PositioningSystem::ALL.iter().map(|s| s.name()).collect();
        assert_eq!(names, in_order);
        let mut sorted = PositioningSystem::ALL;
        sorted.sort();
        assert_eq!(sorted, PositioningSystem::ALL);
    }

    #[test]
    fn a_system_serialises_as_its_name_also_as_a_map_key() {
        for system in PositioningSystem::ALL {
            let json = serde_json::to_string(&system).unwrap_or_default();
            assert_eq!(json, format!("\"{}\"", system.name()));
            assert_eq!(PositioningSystem::named(system.name()), Some(system));
            let map = std::collections::BTreeMap::from([(system, 1)]);
            let json = serde_json::to_string(&map).unwrap_or_default();
            assert_eq!(json, format!("{{\"{}\":1}}", system.name()));
            let back: std::collections::BTreeMap<PositioningSystem, i32> =
                serde_json::from_str(&json).unwrap_or_default();
            assert_eq!(back, map);
        }
        assert_eq!(PositioningSystem::named("Camera"), None);
    }
}
