//! A simulated run's files, resolved: the scenario (a file, or a built-in scenario by name), its
//! plan and its world — each a path relative to the scenario file, the file of that name in the
//! layout folders beside it, or a built-in one — with their texts for the recording.

use std::path::{Path, PathBuf};

use super::files::{self, FileError};
use crate::plan::{BUILTIN_LAYOUTS, PlanError, TrackGraph, parse_layout};
use crate::sim::{BUILTIN_SCENARIOS, BUILTIN_WORLDS, Scenario, ScenarioError, World, WorldError};

/// The built-in scenario of a run when none is given.
pub const DEFAULT_SCENARIO: &str = "default";

/// Why a run's files could not be resolved.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioFilesError {
    #[error(transparent)]
    File(#[from] FileError),
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error(transparent)]
    Layout(#[from] PlanError),
    #[error(transparent)]
    World(#[from] WorldError),
    #[error("{file}: unknown layout \"{layout}\" (neither a file nor a built-in plan)")]
    UnknownLayout { file: String, layout: String },
    #[error("{file}: unknown world \"{world}\"")]
    UnknownWorld { file: String, world: String },
}

/// A scenario as read, with the file it came from (none for a built-in one) and its text.
#[derive(Clone, Debug)]
pub struct ScenarioSource {
    pub scenario: Scenario,
    pub file: Option<PathBuf>,
    pub toml: String,
}

impl ScenarioSource {
    /// The scenario at `arg`, or the built-in scenario of that name when there is no such file;
    /// [`DEFAULT_SCENARIO`] when `arg` is `None`.
    pub fn load(arg: Option<&Path>) -> Result<Self, ScenarioFilesError> {
        let arg = arg.unwrap_or(Path::new(DEFAULT_SCENARIO));
        if !arg.exists()
            && let Some(name) = arg.to_str()
            && let Some((name, text)) = BUILTIN_SCENARIOS.iter().find(|(n, _)| *n == name)
        {
            let file = format!("layout/scenarios/{name}.toml");
            let scenario = Scenario::parse(&file, text)?;
            return Ok(Self {
                scenario,
                file: None,
                toml: (*text).to_owned(),
            });
        }
        let text = read(arg)?;
        let scenario = Scenario::parse(&arg.display().to_string(), &text)?;
        Ok(Self {
            scenario,
            file: Some(arg.to_path_buf()),
            toml: text,
        })
    }

    /// The scenario's plan and its text: a path relative to the scenario file, the plan beside
    /// the scenario folder, or a built-in plan.
    pub fn plan(&self) -> Result<(TrackGraph, String), ScenarioFilesError> {
        let layout = &self.scenario.layout;
        if let Some(folder) = self.folder() {
            let candidates = [
                folder.join(layout),
                folder.join("..").join(format!("{layout}.toml")),
            ];
            if let Some(path) = candidates.iter().find(|p| p.is_file()) {
                let text = read(path)?;
                let graph = parse_layout(&path.display().to_string(), &text)?;
                return Ok((graph, text));
            }
        }
        let (name, text) = BUILTIN_LAYOUTS
            .iter()
            .find(|(n, _)| n == layout)
            .ok_or_else(|| ScenarioFilesError::UnknownLayout {
                file: self.scenario.file.clone(),
                layout: layout.clone(),
            })?;
        let graph = parse_layout(&format!("layout/{name}.toml"), text)?;
        Ok((graph, (*text).to_owned()))
    }

    /// The scenario's simulated world and its text, found like its plan (in a `worlds/` folder
    /// beside the scenarios).
    pub fn world(&self) -> Result<(World, String), ScenarioFilesError> {
        let world = &self.scenario.world;
        if let Some(folder) = self.folder() {
            let candidates = [
                folder.join(world),
                folder.join("../worlds").join(format!("{world}.toml")),
            ];
            if let Some(path) = candidates.iter().find(|p| p.is_file()) {
                let text = read(path)?;
                let parsed = World::parse(&path.display().to_string(), &text)?;
                return Ok((parsed, text));
            }
        }
        let (name, text) = BUILTIN_WORLDS
            .iter()
            .find(|(n, _)| n == world)
            .ok_or_else(|| ScenarioFilesError::UnknownWorld {
                file: self.scenario.file.clone(),
                world: world.clone(),
            })?;
        let parsed = World::parse(&format!("layout/worlds/{name}.toml"), text)?;
        Ok((parsed, (*text).to_owned()))
    }

    /// The folder of the scenario file (none for a built-in scenario).
    fn folder(&self) -> Option<PathBuf> {
        self.file.as_deref().map(|file| {
            file.parent()
                .map_or_else(|| PathBuf::from("."), Path::to_path_buf)
        })
    }
}

/// The plan at `path_or_name` and its text, or the built-in plan of that name when there is no
/// such file.
pub fn plan_source(path_or_name: &Path) -> Result<(TrackGraph, String), ScenarioFilesError> {
    if !path_or_name.exists()
        && let Some(name) = path_or_name.to_str()
        && let Some((name, text)) = BUILTIN_LAYOUTS.iter().find(|(n, _)| *n == name)
    {
        let graph = parse_layout(&format!("layout/{name}.toml"), text)?;
        return Ok((graph, (*text).to_owned()));
    }
    let text = read(path_or_name)?;
    let graph = parse_layout(&path_or_name.display().to_string(), &text)?;
    Ok((graph, text))
}

/// The text of the file at `path`, read within [`files::MAX_TEXT_FILE_BYTES`] (see
/// [`files::read_text`]).
pub fn read(path: &Path) -> Result<String, ScenarioFilesError> {
    Ok(files::read_text(path)?)
}
