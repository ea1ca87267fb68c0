//! Scenarios: which locomotives and wagons stand where, and the moves the locomotives make.
//!
//! A scenario is a TOML file (layout/scenarios/); [`Scenario::parse`] checks its values, and
//! [`Scenario::resolve`] places everything on a track plan and plans each move's route, so a
//! scenario that resolves can be run to its end.

use serde::Deserialize;
use toml::Spanned;

use crate::config::plausible;
use crate::measure::LocoId;
use crate::plan::{Route, TrackGraph, TrackPos};
use crate::source::{BadValue, Duplicate, FileError, FirstLines, SourceText};

/// The scenarios built into the binary, by name; `shunting` (default.toml) is the default run.
pub const BUILTIN_SCENARIOS: &[(&str, &str)] = &[
    (
        "default",
        include_str!("../../layout/scenarios/default.toml"),
    ),
    (
        "stationary",
        include_str!("../../layout/scenarios/stationary.toml"),
    ),
    (
        "repeated",
        include_str!("../../layout/scenarios/repeated.toml"),
    ),
    (
        "tiny-straight",
        include_str!("../../layout/scenarios/tiny-straight.toml"),
    ),
    (
        "tiny-switch",
        include_str!("../../layout/scenarios/tiny-switch.toml"),
    ),
];

/// A parsed scenario, not yet placed on a plan.
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    pub file: String,
    pub name: String,
    pub description: String,
    /// The plan, by built-in name or as a path relative to the scenario file.
    pub layout: String,
    /// The simulated world, by built-in name or path.
    pub world: String,
    /// Stop the run here even if moves remain.
    pub duration_s: Option<f64>,
    pub locos: Vec<LocoSpec>,
    pub wagons: Vec<WagonSpec>,
    pub moves: Vec<MoveSpec>,
}

/// A locomotive and its longitudinal limits.
#[derive(Clone, Debug, PartialEq)]
pub struct LocoSpec {
    pub id: LocoId,
    pub name: String,
    pub start: String,
    pub length_mm: f64,
    pub max_speed_mm_per_s: f64,
    pub max_accel_mm_per_s2: f64,
    pub service_decel_mm_per_s2: f64,
    pub marker_height_mm: f64,
    pub line: usize,
}

#[derive(Clone, Debug, PartialEq)]
pub struct WagonSpec {
    pub id: String,
    pub at: String,
    pub length_mm: f64,
    pub line: usize,
}

#[derive(Clone, Debug, PartialEq)]
pub struct MoveSpec {
    /// The move's place among the scenario's moves, from 1.
    pub number: usize,
    pub loco: LocoId,
    pub to: String,
    pub speed_mm_per_s: f64,
    pub dwell_s: f64,
    pub line: usize,
}

pub type ScenarioError = FileError<ScenarioProblem>;

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ScenarioProblem {
    #[error("invalid TOML: {message}")]
    Syntax { message: String },
    #[error(transparent)]
    BadValue(#[from] BadValue),
    #[error(transparent)]
    Duplicate(#[from] Duplicate),
    #[error("unknown locomotive {id}")]
    UnknownLoco { id: u16 },
    #[error("no locomotive is defined")]
    NoLocos,
    #[error("{0}")]
    Location(#[from] crate::plan::LocationError),
    #[error("no route from {from} to {to} without reversing (reverse in a move of its own)")]
    NoRoute { from: String, to: String },
    #[error("the route to {to} runs through wagon \"{wagon}\"")]
    ThroughWagon { to: String, wagon: String },
    #[error("the scenario is for layout \"{scenario}\" but the plan is \"{plan}\"")]
    WrongLayout { scenario: String, plan: String },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ScenarioFile {
    scenario: ScenarioSection,
    #[serde(default)]
    loco: Vec<Spanned<LocoDef>>,
    #[serde(default)]
    wagon: Vec<Spanned<WagonDef>>,
    #[serde(default, rename = "move")]
    moves: Vec<Spanned<MoveDef>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ScenarioSection {
    name: String,
    #[serde(default)]
    description: String,
    layout: String,
    world: Option<String>,
    duration_s: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LocoDef {
    id: u16,
    name: Option<String>,
    start: String,
    length_mm: f64,
    max_speed_mm_per_s: f64,
    max_accel_mm_per_s2: f64,
    service_decel_mm_per_s2: f64,
    marker_height_mm: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct WagonDef {
    id: String,
    at: String,
    length_mm: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct MoveDef {
    loco: u16,
    to: String,
    speed_mm_per_s: f64,
    #[serde(default)]
    dwell_s: f64,
}

impl Scenario {
    pub fn parse(file: &str, text: &str) -> Result<Scenario, ScenarioError> {
        let source = SourceText::new(file, text);
        let raw: ScenarioFile = source.parse_toml(|message| ScenarioProblem::Syntax { message })?;
        if let Some(d) = raw.scenario.duration_s {
            BadValue::positive_within("duration_s", d, plausible::RUN_DURATION_S)
                .map_err(|p| source.error(&(0..0), "[scenario]", p.into()))?;
        }
        let mut loco_lines = FirstLines::new("locomotive");
        let mut locos = Vec::with_capacity(raw.loco.len());
        for def in raw.loco {
            let span = def.span();
            let line = source.line_of(span.start);
            let l = def.into_inner();
            let element = format!("loco {}", l.id);
            loco_lines
                .register(&l.id.to_string(), line)
                .map_err(|d| source.error(&span, element.clone(), d.into()))?;
            let checked =
                plausible::locomotive(l.length_mm, l.max_speed_mm_per_s, l.marker_height_mm)
                    .and_then(|()| {
                        for (field, value) in [
                            ("max_accel_mm_per_s2", l.max_accel_mm_per_s2),
                            ("service_decel_mm_per_s2", l.service_decel_mm_per_s2),
                        ] {
                            BadValue::positive_within(
                                field,
                                value,
                                plausible::ACCELERATION_MM_PER_S2,
                            )?;
                        }
                        Ok(())
                    });
            checked.map_err(|p| source.error(&span, element.clone(), p.into()))?;
            locos.push(LocoSpec {
                id: LocoId(l.id),
                name: l.name.unwrap_or_else(|| format!("loco-{}", l.id)),
                start: l.start,
                length_mm: l.length_mm,
                max_speed_mm_per_s: l.max_speed_mm_per_s,
                max_accel_mm_per_s2: l.max_accel_mm_per_s2,
                service_decel_mm_per_s2: l.service_decel_mm_per_s2,
                marker_height_mm: l.marker_height_mm,
                line,
            });
        }
        if locos.is_empty() {
            return Err(source.error(&(0..0), "", ScenarioProblem::NoLocos));
        }
        locos.sort_by_key(|l| l.id);
        let mut wagon_lines = FirstLines::new("wagon");
        let mut wagons = Vec::with_capacity(raw.wagon.len());
        for def in raw.wagon {
            let span = def.span();
            let line = source.line_of(span.start);
            let w = def.into_inner();
            let element = format!("wagon \"{}\"", w.id);
            wagon_lines
                .register(&w.id, line)
                .map_err(|d| source.error(&span, element.clone(), d.into()))?;
            BadValue::within("length_mm", w.length_mm, plausible::VEHICLE_LENGTH_MM)
                .map_err(|p| source.error(&span, element, p.into()))?;
            wagons.push(WagonSpec {
                id: w.id,
                at: w.at,
                length_mm: w.length_mm,
                line,
            });
        }
        let mut moves = Vec::with_capacity(raw.moves.len());
        for (i, def) in raw.moves.into_iter().enumerate() {
            let span = def.span();
            let line = source.line_of(span.start);
            let m = def.into_inner();
            let element = move_element(i + 1, m.loco);
            if loco_lines.line_of(&m.loco.to_string()).is_none() {
                return Err(source.error(
                    &span,
                    element,
                    ScenarioProblem::UnknownLoco { id: m.loco },
                ));
            }
            BadValue::positive_within(
                "speed_mm_per_s",
                m.speed_mm_per_s,
                plausible::SPEED_MM_PER_S,
            )
            .map_err(|p| source.error(&span, element.clone(), p.into()))?;
            BadValue::within("dwell_s", m.dwell_s, plausible::DWELL_S)
                .map_err(|p| source.error(&span, element, p.into()))?;
            moves.push(MoveSpec {
                number: i + 1,
                loco: LocoId(m.loco),
                to: m.to,
                speed_mm_per_s: m.speed_mm_per_s,
                dwell_s: m.dwell_s,
                line,
            });
        }
        Ok(Scenario {
            file: file.to_owned(),
            name: raw.scenario.name,
            description: raw.scenario.description,
            world: raw
                .scenario
                .world
                .unwrap_or_else(|| raw.scenario.layout.clone()),
            layout: raw.scenario.layout,
            duration_s: raw.scenario.duration_s,
            locos,
            wagons,
            moves,
        })
    }

    fn error_at(&self, line: usize, element: String, problem: ScenarioProblem) -> ScenarioError {
        FileError {
            file: self.file.clone(),
            line,
            element,
            problem,
        }
    }

    /// Places the scenario on `graph` and plans every move's route from where the previous one ends.
    pub fn resolve(&self, graph: &TrackGraph) -> Result<ResolvedScenario, ScenarioError> {
        let layout_name = self.layout.trim_end_matches(".toml");
        let layout_name = layout_name.rsplit('/').next().unwrap_or(layout_name);
        if layout_name != graph.name() {
            return Err(self.error_at(
                1,
                "[scenario]".to_owned(),
                ScenarioProblem::WrongLayout {
                    scenario: self.layout.clone(),
                    plan: graph.name().to_owned(),
                },
            ));
        }
        let mut wagons = Vec::with_capacity(self.wagons.len());
        for w in &self.wagons {
            let located = graph
                .locate(&w.at)
                .map_err(|e| self.error_at(w.line, format!("wagon \"{}\"", w.id), e.into()))?;
            wagons.push(ResolvedWagon {
                spec: w.clone(),
                pos: located.pos,
            });
        }
        let mut locos = Vec::with_capacity(self.locos.len());
        for l in &self.locos {
            let located = graph
                .locate(&l.start)
                .map_err(|e| self.error_at(l.line, format!("loco {}", l.id.0), e.into()))?;
            locos.push(ResolvedLoco {
                spec: l.clone(),
                start: located.pos,
                moves: Vec::new(),
            });
        }
        for m in &self.moves {
            let element = m.element();
            let target = graph
                .locate(&m.to)
                .map_err(|e| self.error_at(m.line, element.clone(), e.into()))?;
            let Some(loco) = locos.iter_mut().find(|l| l.spec.id == m.loco) else {
                return Err(self.error_at(
                    m.line,
                    element,
                    ScenarioProblem::UnknownLoco { id: m.loco.0 },
                ));
            };
            let (from, from_name) = match loco.moves.last() {
                Some(previous) => (previous.target, previous.spec.to.clone()),
                None => (loco.start, loco.spec.start.clone()),
            };
            let route = graph.route(from, target.pos).ok_or_else(|| {
                self.error_at(
                    m.line,
                    element.clone(),
                    ScenarioProblem::NoRoute {
                        from: from_name,
                        to: m.to.clone(),
                    },
                )
            })?;
            if let Some(wagon) = wagons.iter().find(|w| runs_through(graph, &route, w.pos)) {
                return Err(self.error_at(
                    m.line,
                    element,
                    ScenarioProblem::ThroughWagon {
                        to: m.to.clone(),
                        wagon: wagon.spec.id.clone(),
                    },
                ));
            }
            loco.moves.push(ResolvedMove {
                spec: m.clone(),
                target: target.pos,
                planned_route: route,
            });
        }
        Ok(ResolvedScenario {
            file: self.file.clone(),
            name: self.name.clone(),
            duration_s: self.duration_s,
            locos,
            wagons,
        })
    }
}

impl MoveSpec {
    /// How errors name the move: "move 3 (loco 1)".
    pub fn element(&self) -> String {
        move_element(self.number, self.loco.0)
    }
}

fn move_element(number: usize, loco: u16) -> String {
    format!("move {number} (loco {loco})")
}

/// Distance under which a wagon counts as standing on a route, mm.
const ON_ROUTE_MM: f64 = 1.0;

/// Whether a wagon standing at `wagon` lies on the route strictly between its ends.
fn runs_through(graph: &TrackGraph, route: &Route, wagon: TrackPos) -> bool {
    let (along, projection) = route.project(graph, graph.pose_at(wagon).at);
    projection.distance_mm < ON_ROUTE_MM && along > 0.0 && along < route.length_mm
}

/// A scenario placed on a plan.
#[derive(Clone, Debug, PartialEq)]
pub struct ResolvedScenario {
    /// The scenario's file, as its errors name it.
    pub file: String,
    pub name: String,
    pub duration_s: Option<f64>,
    /// Sorted by id.
    pub locos: Vec<ResolvedLoco>,
    pub wagons: Vec<ResolvedWagon>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct ResolvedLoco {
    pub spec: LocoSpec,
    pub start: TrackPos,
    /// This locomotive's moves, in order.
    pub moves: Vec<ResolvedMove>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct ResolvedMove {
    pub spec: MoveSpec,
    pub target: TrackPos,
    /// The route from where the previous move was planned to end.
    pub planned_route: Route,
}

#[derive(Clone, Debug, PartialEq)]
pub struct ResolvedWagon {
    pub spec: WagonSpec,
    pub pos: TrackPos,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::builtin_layout;

    const TINY: &str = r#"[scenario]
name = "t"
layout = "tiny-switch"

[[loco]]
id = 1
start = "stem-stop"
length_mm = 400.0
max_speed_mm_per_s = 300.0
max_accel_mm_per_s2 = 120.0
service_decel_mm_per_s2 = 180.0
marker_height_mm = 150.0

[[move]]
loco = 1
to = "branch-stop"
speed_mm_per_s = 200.0
"#;

    fn resolve(text: &str) -> Result<ResolvedScenario, ScenarioError> {
        let graph = builtin_layout("tiny-switch").unwrap().unwrap();
        Scenario::parse("t.toml", text)?.resolve(&graph)
    }

    #[test]
    fn a_scenario_resolves_with_its_routes() {
        let resolved = resolve(TINY).unwrap();
        assert_eq!(resolved.locos[0].moves.len(), 1);
        assert_eq!(resolved.locos[0].moves[0].planned_route.switches.len(), 1);
        assert_eq!(
            Scenario::parse("t.toml", TINY).unwrap().world,
            "tiny-switch"
        );
    }

    #[test]
    fn errors_name_the_line() {
        let e = resolve(&TINY.replace("to = \"branch-stop\"", "to = \"nowhere\"")).unwrap_err();
        assert_eq!(
            e.to_string(),
            "t.toml:14: move 1 (loco 1): unknown place or track \"nowhere\""
        );
        let e = resolve(&TINY.replace("loco = 1", "loco = 9")).unwrap_err();
        assert_eq!(
            e.to_string(),
            "t.toml:14: move 1 (loco 9): unknown locomotive 9"
        );
        let e =
            resolve(&TINY.replace("speed_mm_per_s = 200.0", "speed_mm_per_s = -1.0")).unwrap_err();
        assert!(
            e.to_string()
                .contains("speed_mm_per_s = -1: must be more than 0 and at most 2000 mm/s"),
            "{e}"
        );
        let e = resolve(&TINY.replace("layout = \"tiny-switch\"", "layout = \"test-field\""))
            .unwrap_err();
        assert!(
            e.to_string().contains("is for layout \"test-field\""),
            "{e}"
        );
    }

    #[test]
    fn a_move_that_must_reverse_is_refused() {
        let text =
            format!("{TINY}\n[[move]]\nloco = 1\nto = \"straight-stop\"\nspeed_mm_per_s = 200.0\n");
        let e = resolve(&text).unwrap_err();
        assert!(
            e.to_string()
                .contains("no route from branch-stop to straight-stop without reversing"),
            "{e}"
        );
    }

    #[test]
    fn a_move_through_a_parked_wagon_is_refused() {
        let text = TINY.replace(
            "[[move]]",
            "[[wagon]]\nid = \"flat-1\"\nat = \"branch@200\"\nlength_mm = 300.0\n\n[[move]]",
        );
        let e = resolve(&text).unwrap_err();
        assert!(
            e.to_string().contains("runs through wagon \"flat-1\""),
            "{e}"
        );
    }
}
