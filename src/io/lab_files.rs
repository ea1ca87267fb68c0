//! A live run's files, resolved: lab.toml, the plan it names (a file, or a built-in plan), the
//! Marvelmind registration and the calibration folder's files — their texts for the recording —
//! and where the run records when not told.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::scenario_files::{ScenarioFilesError, plan_source, read};
use crate::config::{ConfigError, LabConfig};
use crate::plan::TrackGraph;

/// The folder beside lab.toml that a live run records into when not told where.
pub const RECORDINGS_DIR: &str = "recordings";

/// Why a live run's files could not be resolved.
#[derive(Debug, thiserror::Error)]
pub enum LabFilesError {
    #[error(transparent)]
    Files(Box<ScenarioFilesError>),
    #[error(transparent)]
    Lab(#[from] ConfigError),
    #[error("cannot read the calibration folder {}", .folder.display())]
    CalibrationFolder {
        folder: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot make {}", .folder.display())]
    RecordingsFolder {
        folder: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

impl From<ScenarioFilesError> for LabFilesError {
    fn from(error: ScenarioFilesError) -> Self {
        Self::Files(Box::new(error))
    }
}

/// A lab set-up as read: lab.toml's path and text, the set-up, and its plan with the plan's text.
#[derive(Clone, Debug)]
pub struct LabSource {
    pub path: PathBuf,
    pub toml: String,
    pub lab: LabConfig,
    pub graph: Arc<TrackGraph>,
    pub layout_toml: String,
}

impl LabSource {
    /// Reads lab.toml at `path` (its relative paths resolve beside it) and the plan it names.
    pub fn load(path: &Path) -> Result<Self, LabFilesError> {
        let (lab, toml) = read_lab(path)?;
        let (graph, layout_toml) = plan_source(&lab.layout)?;
        Ok(Self {
            path: path.to_path_buf(),
            toml,
            lab,
            graph: Arc::new(graph),
            layout_toml,
        })
    }

    /// The folder lab.toml is in.
    pub fn folder(&self) -> PathBuf {
        folder_of(&self.path)
    }

    /// The texts a recording of the run attaches: the plan, lab.toml, the Marvelmind registration
    /// (when the set-up has the system) and every `*.toml` of the calibration folder by file name,
    /// sorted (none while there is no folder yet).
    pub fn recording_texts(&self) -> Result<RecordingTexts, LabFilesError> {
        let registration = match &self.lab.marvelmind {
            Some(m) => Some(read(&m.registration)?),
            None => None,
        };
        Ok(RecordingTexts {
            layout: self.layout_toml.clone(),
            lab: self.toml.clone(),
            registration,
            calibration: calibration_files(&self.lab.calibration)?,
        })
    }

    /// The calibration files the set-up uses, by name — the Marvelmind registration (when the
    /// set-up has the system), then every `*.toml` of the calibration folder as
    /// `calibration/<file>`, sorted — and how long ago each last changed (or why that is unknown);
    /// a calibration folder that is there but cannot be read is one item that says why.
    pub fn calibration_ages(&self) -> Vec<(String, Result<std::time::Duration, String>)> {
        let mut ages = Vec::new();
        if let Some(m) = &self.lab.marvelmind {
            let name = m.registration.file_name().map_or_else(
                || m.registration.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            );
            ages.push((name, super::files::age_of_file(&m.registration)));
        }
        let folder = &self.lab.calibration;
        let entries = match std::fs::read_dir(folder) {
            Ok(entries) => entries,
            // No folder yet: no camera calibration, which a run without cameras does not need.
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return ages,
            Err(e) => {
                let why = format!("cannot read the folder {}: {e}", folder.display());
                ages.push(("calibration/".to_owned(), Err(why)));
                return ages;
            }
        };
        let mut files: Vec<PathBuf> = entries
            .flatten()
            .map(|entry| entry.path())
            .filter(|path| path.is_file() && path.extension().is_some_and(|e| e == "toml"))
            .collect();
        files.sort();
        for path in files {
            let name = path.file_name().map(|n| n.to_string_lossy().into_owned());
            let name = format!("calibration/{}", name.unwrap_or_default());
            ages.push((name, super::files::age_of_file(&path)));
        }
        ages
    }

    /// Where the run records when not told (see [`next_live_recording`]).
    pub fn next_recording(&self) -> Result<PathBuf, LabFilesError> {
        next_live_recording(&self.folder())
    }
}

/// The texts a live run's recording attaches.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RecordingTexts {
    pub layout: String,
    pub lab: String,
    pub registration: Option<String>,
    /// Every `*.toml` of the calibration folder, by file name, sorted.
    pub calibration: Vec<(String, String)>,
}

/// The lab set-up at `path` (its relative paths resolve beside it) and its text.
pub fn read_lab(path: &Path) -> Result<(LabConfig, String), LabFilesError> {
    let toml = read(path)?;
    let lab = LabConfig::parse(&path.display().to_string(), &toml, &folder_of(path))?;
    Ok((lab, toml))
}

/// Which run a numbered recording comes from: its file names' prefix.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RecordingKind {
    /// `live-NNN.mcap`: a live run's (`run --lab`, `gui --lab`).
    Live,
    /// `sim-NNN.mcap`: a simulated yard's, recorded from the window (`gui`'s Record).
    Simulated,
}

impl RecordingKind {
    fn prefix(self) -> &'static str {
        match self {
            Self::Live => "live",
            Self::Simulated => "sim",
        }
    }
}

/// The file name of the `number`-th recording of `kind`: `live-001.mcap` and up.
pub fn recording_name(kind: RecordingKind, number: u32) -> String {
    format!("{}-{number:03}.mcap", kind.prefix())
}

/// The first recording number of `kind` from 1 up whose name `taken` does not hold.
pub fn first_free_recording(kind: RecordingKind, taken: &BTreeSet<String>) -> u32 {
    (1..=u32::MAX)
        .find(|&n| !taken.contains(&recording_name(kind, n)))
        .unwrap_or(u32::MAX)
}

/// Where a live run of the lab set-up in `lab_folder` records when not told:
/// `recordings/live-NNN.mcap` beside lab.toml (see [`next_recording`]).
pub fn next_live_recording(lab_folder: &Path) -> Result<PathBuf, LabFilesError> {
    next_recording(lab_folder, RecordingKind::Live)
}

/// The next numbered recording of `kind` in `folder`'s `recordings/`: NNN the first free number
/// (the folder is made). Two runs that pick the same name at once are kept apart by the recorder,
/// which never replaces a file it did not make.
pub fn next_recording(folder: &Path, kind: RecordingKind) -> Result<PathBuf, LabFilesError> {
    let folder = folder.join(RECORDINGS_DIR);
    let next = || -> std::io::Result<PathBuf> {
        std::fs::create_dir_all(&folder)?;
        let mut taken = BTreeSet::new();
        for entry in std::fs::read_dir(&folder)? {
            taken.insert(entry?.file_name().to_string_lossy().into_owned());
        }
        Ok(folder.join(recording_name(kind, first_free_recording(kind, &taken))))
    };
    next().map_err(|source| LabFilesError::RecordingsFolder {
        folder: folder.clone(),
        source,
    })
}

/// Every `*.toml` in `folder`, by file name, sorted; none if there is no folder yet.
fn calibration_files(folder: &Path) -> Result<Vec<(String, String)>, LabFilesError> {
    let Ok(entries) = std::fs::read_dir(folder) else {
        return Ok(Vec::new());
    };
    let unreadable = |source| LabFilesError::CalibrationFolder {
        folder: folder.to_path_buf(),
        source,
    };
    let mut files = Vec::new();
    for entry in entries {
        let path = entry.map_err(unreadable)?.path();
        if path.is_file() && path.extension().is_some_and(|e| e == "toml") {
            let name = path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            files.push((name, read(&path)?));
        }
    }
    files.sort();
    Ok(files)
}

/// The folder of the file at `path`, relative as `path` is (`.` for a bare root).
fn folder_of(path: &Path) -> PathBuf {
    path.parent()
        .map_or_else(|| PathBuf::from("."), Path::to_path_buf)
}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
mod tests {
    use super::*;

    #[test]
    fn recordings_are_numbered_from_001() {
        assert_eq!(recording_name(RecordingKind::Live, 1), "live-001.mcap");
        assert_eq!(recording_name(RecordingKind::Live, 42), "live-042.mcap");
        assert_eq!(recording_name(RecordingKind::Live, 1234), "live-1234.mcap");
        assert_eq!(recording_name(RecordingKind::Simulated, 7), "sim-007.mcap");
    }

    #[test]
    fn the_first_free_number_fills_a_gap_and_ignores_other_files() {
        let taken = |names: &[&str]| names.iter().map(|n| (*n).to_owned()).collect();
        assert_eq!(first_free_recording(RecordingKind::Live, &taken(&[])), 1);
        assert_eq!(
            first_free_recording(
                RecordingKind::Live,
                &taken(&["live-001.mcap", "live-002.mcap"])
            ),
            3
        );
        assert_eq!(
            first_free_recording(
                RecordingKind::Live,
                &taken(&["live-001.mcap", "live-003.mcap"])
            ),
            2
        );
        assert_eq!(
            first_free_recording(
                RecordingKind::Live,
                &taken(&["live-1.mcap", "notes.txt", "live-001.mcap.tmp"])
            ),
            1
        );
        assert_eq!(
            first_free_recording(RecordingKind::Simulated, &taken(&["live-001.mcap"])),
            1
        );
    }

    #[test]
    fn the_calibration_files_ages_are_the_registration_then_the_folders_toml_files() {
        let lab = std::env::temp_dir().join(format!("yardmaster-ages-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&lab);
        std::fs::create_dir_all(lab.join("calibration")).unwrap();
        for name in ["ceiling-west.toml", "ceiling-east.toml", "notes.txt"] {
            std::fs::write(lab.join("calibration").join(name), "").unwrap();
        }
        let plan = Path::new(env!("CARGO_MANIFEST_DIR")).join("layout/test-field.toml");
        let example = include_str!("../../lab.example.toml").replacen(
            "\"layout/test-field.toml\"",
            &format!("{plan:?}"),
            1,
        );
        std::fs::write(lab.join("lab.toml"), example).unwrap();
        // The example names a registration beside it that is not there: its age is unknown.
        let source = LabSource::load(&lab.join("lab.toml")).unwrap();
        let ages = source.calibration_ages();
        let names: Vec<&str> = ages.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(
            names,
            [
                "marvelmind.toml",
                "calibration/ceiling-east.toml",
                "calibration/ceiling-west.toml"
            ]
        );
        assert!(ages[0].1.is_err(), "{:?}", ages[0].1);
        for (name, age) in &ages[1..] {
            let age = age.as_ref().unwrap();
            assert!(age.as_secs() < 3600, "{name}: {age:?}");
        }
        std::fs::remove_dir_all(&lab).unwrap();
    }

    #[test]
    fn the_next_recording_is_made_in_the_recordings_folder_beside_the_lab_file() {
        let lab =
            std::env::temp_dir().join(format!("yardmaster-live-names-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&lab);
        std::fs::create_dir_all(&lab).unwrap();
        let first = next_live_recording(&lab).unwrap();
        assert_eq!(first, lab.join("recordings/live-001.mcap"));
        assert!(lab.join(RECORDINGS_DIR).is_dir());
        std::fs::write(&first, b"").unwrap();
        std::fs::write(lab.join("recordings/live-002.mcap"), b"").unwrap();
        assert_eq!(
            next_live_recording(&lab).unwrap(),
            lab.join("recordings/live-003.mcap")
        );
        std::fs::remove_dir_all(&lab).unwrap();
    }
}
