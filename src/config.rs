//! `lab.toml`: the live set-up of the lab, validated with errors that name the file and line.
//!
//! lab.example.toml shows every section. Each sensor's issue adds its section here (cameras,
//! Marvelmind, the locomotive link); the foundation holds the lab, the plan, calibration and the
//! locomotives.

use std::path::{Path, PathBuf};

use serde::Deserialize;
use toml::Spanned;

use crate::measure::LocoId;
use crate::source::{BadValue, Duplicate, FileError, FirstLines, SourceText};

/// Model-to-full-scale factor used when nothing says otherwise (1:32, standard gauge on 45 mm).
pub const DEFAULT_SCALE: f64 = 32.0;

/// The validated lab set-up.
#[derive(Clone, Debug, PartialEq)]
pub struct LabConfig {
    pub name: String,
    /// Full-scale length = model length × `scale`.
    pub scale: f64,
    /// The track plan, resolved against the config file's folder.
    pub layout: PathBuf,
    /// The calibration folder, resolved against the config file's folder.
    pub calibration: PathBuf,
    /// Sorted by id.
    pub locos: Vec<LocoConfig>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct LocoConfig {
    pub id: LocoId,
    pub name: String,
    pub length_mm: f64,
    /// Height of the locomotive's roof marker above the rail head: the plane camera rays meet.
    pub marker_height_mm: f64,
    pub max_speed_mm_per_s: f64,
}

/// A lab set-up that could not be loaded.
pub type ConfigError = FileError<ConfigProblem>;

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ConfigProblem {
    #[error("invalid TOML: {message}")]
    Syntax { message: String },
    #[error(transparent)]
    BadValue(#[from] BadValue),
    #[error("{field} is empty")]
    Empty { field: &'static str },
    #[error(transparent)]
    Duplicate(#[from] Duplicate),
    #[error("no locomotive is configured")]
    NoLocos,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LabFile {
    lab: Spanned<LabSection>,
    #[serde(default)]
    loco: Vec<Spanned<LocoSection>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LabSection {
    name: String,
    #[serde(default = "default_scale")]
    scale: f64,
    layout: String,
    calibration: String,
}

fn default_scale() -> f64 {
    DEFAULT_SCALE
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LocoSection {
    id: u16,
    name: String,
    length_mm: f64,
    marker_height_mm: f64,
    max_speed_mm_per_s: f64,
}

impl LabConfig {
    /// Parses `text`, the contents of the file `file`; relative paths resolve against `base_dir`.
    pub fn parse(file: &str, text: &str, base_dir: &Path) -> Result<LabConfig, ConfigError> {
        let source = SourceText::new(file, text);
        let error = |span: std::ops::Range<usize>, element: String, problem| {
            source.error(&span, element, problem)
        };
        let raw: LabFile = source.parse_toml(|message| ConfigProblem::Syntax { message })?;
        let lab_span = raw.lab.span();
        let lab = raw.lab.into_inner();
        let element = "[lab]".to_owned();
        if lab.name.trim().is_empty() {
            return Err(error(
                lab_span,
                element,
                ConfigProblem::Empty { field: "name" },
            ));
        }
        if !(lab.scale.is_finite() && lab.scale >= 1.0) {
            return Err(error(
                lab_span,
                element,
                ConfigProblem::BadValue(BadValue {
                    field: "scale",
                    value: lab.scale,
                    expected: "must be a finite factor of at least 1 (32 for 1:32)",
                }),
            ));
        }
        for (field, value) in [("layout", &lab.layout), ("calibration", &lab.calibration)] {
            if value.trim().is_empty() {
                return Err(error(
                    lab_span.clone(),
                    element.clone(),
                    ConfigProblem::Empty { field },
                ));
            }
        }
        if raw.loco.is_empty() {
            return Err(error(lab_span, element, ConfigProblem::NoLocos));
        }
        let mut loco_lines = FirstLines::new("locomotive");
        let mut locos = Vec::with_capacity(raw.loco.len());
        for def in raw.loco {
            let span = def.span();
            let l = def.into_inner();
            let element = format!("loco {}", l.id);
            let fail = |p: ConfigProblem| error(span.clone(), element.clone(), p);
            loco_lines
                .register(&l.id.to_string(), source.line_of(span.start))
                .map_err(|d| fail(d.into()))?;
            if l.name.trim().is_empty() {
                return Err(fail(ConfigProblem::Empty { field: "name" }));
            }
            BadValue::positive("length_mm", l.length_mm).map_err(|p| fail(p.into()))?;
            BadValue::positive("max_speed_mm_per_s", l.max_speed_mm_per_s)
                .map_err(|p| fail(p.into()))?;
            if !(l.marker_height_mm.is_finite() && l.marker_height_mm >= 0.0) {
                return Err(fail(ConfigProblem::BadValue(BadValue {
                    field: "marker_height_mm",
                    value: l.marker_height_mm,
                    expected: "must be zero or more (mm above the rail head)",
                })));
            }
            locos.push(LocoConfig {
                id: LocoId(l.id),
                name: l.name,
                length_mm: l.length_mm,
                marker_height_mm: l.marker_height_mm,
                max_speed_mm_per_s: l.max_speed_mm_per_s,
            });
        }
        locos.sort_by_key(|l| l.id);
        Ok(LabConfig {
            name: lab.name,
            scale: lab.scale,
            layout: base_dir.join(lab.layout),
            calibration: base_dir.join(lab.calibration),
            locos,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = include_str!("../lab.example.toml");

    fn parse(text: &str) -> Result<LabConfig, ConfigError> {
        LabConfig::parse("lab.toml", text, Path::new("/lab"))
    }

    #[test]
    fn the_example_parses() {
        let lab = parse(EXAMPLE).unwrap();
        assert_eq!(lab.scale, 32.0);
        assert_eq!(lab.layout, Path::new("/lab/layout/test-field.toml"));
        assert_eq!(lab.locos.len(), 2);
        assert!(lab.locos.windows(2).all(|w| w[0].id < w[1].id));
    }

    #[test]
    fn errors_name_the_line_and_the_problem() {
        let dup = EXAMPLE.replacen("id = 2", "id = 1", 1);
        let e = parse(&dup).unwrap_err();
        assert!(
            e.to_string()
                .contains("duplicate locomotive \"1\" (first defined on line"),
            "{e}"
        );
        assert!(e.to_string().starts_with("lab.toml:"), "{e}");

        let bad = EXAMPLE.replacen("marker_height_mm = 150.0", "marker_height_mm = -5.0", 1);
        let e = parse(&bad).unwrap_err();
        assert!(
            e.to_string()
                .contains("marker_height_mm = -5: must be zero or more"),
            "{e}"
        );

        let typo = EXAMPLE.replacen("length_mm", "lenght_mm", 1);
        let e = parse(&typo).unwrap_err();
        assert!(e.to_string().contains("unknown field `lenght_mm`"), "{e}");

        let scale = EXAMPLE.replacen("scale = 32.0", "scale = 0.5", 1);
        assert!(
            parse(&scale)
                .unwrap_err()
                .to_string()
                .contains("scale = 0.5")
        );
    }
}
