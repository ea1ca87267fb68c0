//! A simulated run's files, resolved: the scenario (a file, or a built-in scenario by name), its
//! plan and its world — each a path relative to the scenario file, the file of that name in the
//! layout folders beside it, or a built-in one — with their texts for the recording.

use std::path::{Path, PathBuf};

use crate::plan::{BUILTIN_LAYOUTS, PlanError, TrackGraph, parse_layout};
use crate::sim::{BUILTIN_SCENARIOS, BUILTIN_WORLDS, Scenario, ScenarioError, World, WorldError};

/// The built-in scenario of a run when none is given.
pub const DEFAULT_SCENARIO: &str = "default";

/// Why a run's files could not be resolved.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioFilesError {
    #[error("cannot read {}", .path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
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

/// The largest text file a run reads (a scenario, a plan, a world, lab.toml, a registration or a
/// calibration file): 16 MiB, far beyond any real one.
pub const MAX_TEXT_FILE_BYTES: u64 = 16 << 20;

/// The text of the file at `path`: a regular file of at most [`MAX_TEXT_FILE_BYTES`] in UTF-8.
/// A device, a folder or a pipe (`/dev/zero`, say) is refused before it is read, and a file that
/// grows past the limit while it is read is refused at the limit.
pub fn read(path: &Path) -> Result<String, ScenarioFilesError> {
    let bytes = read_bytes(path, MAX_TEXT_FILE_BYTES)?;
    String::from_utf8(bytes).map_err(|_| ScenarioFilesError::Read {
        path: path.to_owned(),
        source: std::io::Error::new(std::io::ErrorKind::InvalidData, "not UTF-8 text"),
    })
}

/// The bytes of the regular file at `path`, at most `limit` of them (see [`read`]).
pub fn read_bytes(path: &Path, limit: u64) -> Result<Vec<u8>, ScenarioFilesError> {
    use std::io::{Error, ErrorKind, Read as _};
    let refused = |source| ScenarioFilesError::Read {
        path: path.to_owned(),
        source,
    };
    let metadata = std::fs::metadata(path).map_err(refused)?;
    if !metadata.is_file() {
        return Err(refused(Error::new(
            ErrorKind::InvalidInput,
            "not a regular file (a folder, a device or a pipe)",
        )));
    }
    let too_large = || {
        refused(Error::new(
            ErrorKind::InvalidData,
            format!("larger than the {} MiB such a file may have", limit >> 20),
        ))
    };
    if metadata.len() > limit {
        return Err(too_large());
    }
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|file| file.take(limit + 1).read_to_end(&mut bytes))
        .map_err(refused)?;
    if bytes.len() as u64 > limit {
        return Err(too_large());
    }
    Ok(bytes)
}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
mod tests {
    use super::*;

    fn refusal(path: &Path) -> String {
        format!("{:#}", anyhow::Error::from(read(path).unwrap_err()))
    }

    #[test]
    fn a_device_a_folder_an_oversized_or_binary_file_is_refused_before_it_is_read() {
        assert!(refusal(Path::new("/dev/zero")).contains("not a regular file"));
        assert!(refusal(Path::new(".")).contains("not a regular file"));
        let dir = std::env::temp_dir().join(format!("yardmaster-read-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let large = dir.join("large.toml");
        // Sparse: the size is what counts, nothing is written.
        std::fs::File::create(&large)
            .unwrap()
            .set_len(MAX_TEXT_FILE_BYTES + 1)
            .unwrap();
        assert!(refusal(&large).contains("larger than the 16 MiB"));
        let binary = dir.join("binary.toml");
        std::fs::write(&binary, [0xff, 0xfe, 0x00, 0x80]).unwrap();
        assert!(refusal(&binary).contains("not UTF-8 text"));
        let empty = dir.join("empty.toml");
        std::fs::write(&empty, b"").unwrap();
        assert_eq!(read(&empty).unwrap(), "");
        assert!(refusal(&dir.join("missing.toml")).contains("cannot read"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
