//! The cameras' calibration as a run uses it ([`CameraSetCalibration`]): calibration/'s files read
//! from a folder, from a recording's attachments, or the simulated lab's, compiled in.

use std::path::Path;

use crate::io::files;

use crate::vision::calib::file::{
    self as calibration_file, CalibrationFileError, CameraCalibration, StitchCalibration,
};

/// The calibration files of the simulated lab, compiled in (`yardmaster calibrate sim` writes them).
pub const SIM_CALIBRATION_FILES: &[(&str, &str)] = &[
    (
        "ceiling-west.toml",
        include_str!("../../calibration/sim/ceiling-west.toml"),
    ),
    (
        "ceiling-east.toml",
        include_str!("../../calibration/sim/ceiling-east.toml"),
    ),
    (
        calibration_file::STEREO_FILE_NAME,
        include_str!("../../calibration/sim/stereo.toml"),
    ),
    (
        calibration_file::STITCH_FILE_NAME,
        include_str!("../../calibration/sim/stitch.toml"),
    ),
];

/// The cameras' calibration as a run uses it.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraSetCalibration {
    /// In stitch.toml's order: the `from` camera, then the `to` camera (the panorama's reference).
    pub cameras: Vec<CameraCalibration>,
    pub stereo: Option<calibration_file::StereoCalibration>,
    pub stitch: StitchCalibration,
}

/// Why the cameras' calibration could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationLoadError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error(transparent)]
    Unreadable(#[from] files::FileError),
    #[error(transparent)]
    File(#[from] CalibrationFileError),
    #[error("{file} is for camera \"{found}\", but stitch.toml names \"{expected}\"")]
    WrongCamera {
        file: String,
        expected: String,
        found: String,
    },
    #[error("camera \"{camera}\" has no plate pose: run `yardmaster calibrate plate` for it")]
    NoPlatePose { camera: String },
}

impl CameraSetCalibration {
    /// Parses the calibration from its files' texts; `read(name)` gives a file's text by name,
    /// `None` when there is no such file (only stereo.toml is optional).
    ///
    /// # Errors
    ///
    /// [`CalibrationLoadError`] for a missing or bad file, a camera file that names another
    /// camera, or a camera without its plate pose.
    pub fn parse(
        mut read: impl FnMut(&str) -> Result<Option<String>, CalibrationLoadError>,
    ) -> Result<Self, CalibrationLoadError> {
        let mut required = |name: &str| -> Result<String, CalibrationLoadError> {
            read(name)?.ok_or_else(|| CalibrationLoadError::Read {
                path: name.to_owned(),
                source: std::io::Error::from(std::io::ErrorKind::NotFound),
            })
        };
        let stitch_text = required(calibration_file::STITCH_FILE_NAME)?;
        let stitch =
            StitchCalibration::from_toml_str(calibration_file::STITCH_FILE_NAME, &stitch_text)?;
        let mut cameras = Vec::new();
        for id in [&stitch.from_camera_id, &stitch.to_camera_id] {
            let file = format!("{id}.toml");
            let camera = CameraCalibration::from_toml_str(&file, &required(&file)?)?;
            if &camera.camera_id != id {
                return Err(CalibrationLoadError::WrongCamera {
                    file,
                    expected: id.clone(),
                    found: camera.camera_id,
                });
            }
            if camera.plate_pose.is_none() {
                return Err(CalibrationLoadError::NoPlatePose {
                    camera: camera.camera_id,
                });
            }
            cameras.push(camera);
        }
        let stereo = match read(calibration_file::STEREO_FILE_NAME)? {
            Some(text) => Some(calibration_file::StereoCalibration::from_toml_str(
                calibration_file::STEREO_FILE_NAME,
                &text,
            )?),
            None => None,
        };
        Ok(Self {
            cameras,
            stereo,
            stitch,
        })
    }

    /// Loads the calibration from a folder (the lab's calibration/).
    ///
    /// # Errors
    ///
    /// As [`CameraSetCalibration::parse`], with the path of a file that cannot be read (a folder,
    /// a device or a file over [`files::MAX_TEXT_FILE_BYTES`] is refused before it is read).
    pub fn load_dir(dir: &Path) -> Result<Self, CalibrationLoadError> {
        Self::parse(|name| {
            let path = dir.join(name);
            // Only stereo.toml may be missing; every other file is read within the text bound.
            if name == calibration_file::STEREO_FILE_NAME && path.symlink_metadata().is_err() {
                return Ok(None);
            }
            Ok(Some(files::read_text(&path)?))
        })
    }

    /// The simulated lab's calibration, as compiled in.
    ///
    /// # Errors
    ///
    /// As [`CameraSetCalibration::parse`] (a test keeps the compiled-in files valid).
    pub fn builtin_sim() -> Result<Self, CalibrationLoadError> {
        Self::parse(|name| {
            Ok(SIM_CALIBRATION_FILES
                .iter()
                .find(|(file, _)| *file == name)
                .map(|(_, text)| (*text).to_owned()))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_compiled_in_calibration_loads() {
        let calibration = CameraSetCalibration::builtin_sim().unwrap();
        assert_eq!(calibration.cameras.len(), 2);
        assert!(calibration.stereo.is_some());
    }
}
