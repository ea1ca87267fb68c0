//! The calibration files as TOML text: their raw shapes with spans (so that every error names its
//! line), the checked conversion into [`CameraCalibration`], [`StereoCalibration`] and
//! [`StitchCalibration`], and the hand-written writer whose floats read back bit for bit.

use std::fmt::{self, Write as _};
use std::ops::Range;

use nalgebra::{IsometryMatrix3, Matrix3};
use serde::Deserialize;
use toml::Spanned;

use super::range;
use super::{
    CalibrationFileError, CalibrationProblem, CalibrationQuality, CameraCalibration,
    DEFAULT_MM_PER_PX, HOMOGRAPHY_MIN_RELATIVE_DETERMINANT, IntrinsicsField, MAX_CAMERA_ID_LEN,
    MIN_HOMOGRAPHY_INLIERS, Panorama, PlatePose, StereoCalibration, StitchCalibration,
    TOML_FLOATS_PER_LINE, check_intrinsics, is_valid_camera_id, proper_rotation,
    relative_determinant,
};
use crate::source::{BadValue, SourceText};
use crate::vision::camera::{
    CameraModel, DISTORTION_COEFFICIENT_NAMES, Distortion, DistortionModel, Intrinsics,
};

// ---------------------------------------------------------------------------------------------
// TOML: the files' raw shapes, with spans for messages.

pub(super) type SpannedFloats = Spanned<Vec<Spanned<f64>>>;
pub(super) type SpannedMatrix = Spanned<Vec<Spanned<Vec<Spanned<f64>>>>>;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct CameraFile {
    pub(super) camera_id: Spanned<String>,
    pub(super) width_px: Spanned<u32>,
    pub(super) height_px: Spanned<u32>,
    pub(super) intrinsics: IntrinsicsTable,
    pub(super) distortion: DistortionTable,
    pub(super) quality: QualityTable,
    pub(super) yard_from_camera: Option<PlatePoseTable>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct IntrinsicsTable {
    pub(super) fx_px: Spanned<f64>,
    pub(super) fy_px: Spanned<f64>,
    pub(super) cx_px: Spanned<f64>,
    pub(super) cy_px: Spanned<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct DistortionTable {
    pub(super) model: Spanned<String>,
    pub(super) k1: Option<Spanned<f64>>,
    pub(super) k2: Option<Spanned<f64>>,
    pub(super) p1: Option<Spanned<f64>>,
    pub(super) p2: Option<Spanned<f64>>,
    pub(super) k3: Option<Spanned<f64>>,
    pub(super) k4: Option<Spanned<f64>>,
    pub(super) k5: Option<Spanned<f64>>,
    pub(super) k6: Option<Spanned<f64>>,
}

impl DistortionTable {
    pub(super) fn coefficient(&self, name: &str) -> Option<&Spanned<f64>> {
        match name {
            "k1" => self.k1.as_ref(),
            "k2" => self.k2.as_ref(),
            "p1" => self.p1.as_ref(),
            "p2" => self.p2.as_ref(),
            "k3" => self.k3.as_ref(),
            "k4" => self.k4.as_ref(),
            "k5" => self.k5.as_ref(),
            "k6" => self.k6.as_ref(),
            _ => None,
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct QualityTable {
    pub(super) rms_px: Spanned<f64>,
    pub(super) images_used: Spanned<u32>,
    pub(super) per_image_rms_px: SpannedFloats,
    pub(super) board_inner_corners: Spanned<Vec<Spanned<u32>>>,
    pub(super) square_mm: Spanned<f64>,
    pub(super) source: Option<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct PlatePoseTable {
    pub(super) translation_mm: SpannedFloats,
    pub(super) rotation: SpannedMatrix,
    pub(super) fit_rms_px: Option<Spanned<f64>>,
    pub(super) fit_rms_mm: Option<Spanned<f64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct StereoFile {
    pub(super) left_camera_id: Spanned<String>,
    pub(super) right_camera_id: Spanned<String>,
    pub(super) rms_px: Spanned<f64>,
    pub(super) epipolar_rms_px: Spanned<f64>,
    pub(super) pairs_used: Spanned<u32>,
    pub(super) right_from_left: RigidTable,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RigidTable {
    pub(super) translation_mm: SpannedFloats,
    pub(super) rotation: SpannedMatrix,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct StitchFile {
    pub(super) from: Spanned<String>,
    pub(super) to: Spanned<String>,
    pub(super) inliers: Spanned<u32>,
    pub(super) matches: Spanned<u32>,
    pub(super) rms_px: Spanned<f64>,
    pub(super) h: SpannedMatrix,
    pub(super) panorama: PanoramaTable,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct PanoramaTable {
    pub(super) mm_per_px: Option<Spanned<f64>>,
    pub(super) origin_mm: SpannedFloats,
    pub(super) width_px: Spanned<u32>,
    pub(super) height_px: Spanned<u32>,
    pub(super) plane_z_mm: Spanned<f64>,
}

/// The fields of one TOML table, to turn values into checked ones with located errors.
#[derive(Clone, Copy)]
pub(super) struct Table<'a> {
    pub(super) source: SourceText<'a>,
    /// The table as messages name it, e.g. `[intrinsics]`; empty at the top level.
    pub(super) element: &'static str,
}

pub(super) type Check = fn(&'static str, f64) -> Result<f64, BadValue>;

impl<'a> Table<'a> {
    pub(super) fn new(source: SourceText<'a>, element: &'static str) -> Self {
        Self { source, element }
    }

    pub(super) fn fail(
        &self,
        span: &Range<usize>,
        problem: impl Into<CalibrationProblem>,
    ) -> CalibrationFileError {
        self.source.error(span, self.element, problem.into())
    }

    pub(super) fn number(
        &self,
        field: &'static str,
        value: &Spanned<f64>,
        check: Check,
    ) -> Result<f64, CalibrationFileError> {
        check(field, *value.get_ref()).map_err(|e| self.fail(&value.span(), e))
    }

    pub(super) fn optional_number(
        &self,
        field: &'static str,
        value: Option<&Spanned<f64>>,
        check: Check,
    ) -> Result<Option<f64>, CalibrationFileError> {
        value.map(|v| self.number(field, v, check)).transpose()
    }

    /// An integer within `check`'s range.
    pub(super) fn ranged_count(
        &self,
        field: &'static str,
        value: &Spanned<u32>,
        check: Check,
    ) -> Result<u32, CalibrationFileError> {
        let count = *value.get_ref();
        check(field, f64::from(count)).map_err(|e| self.fail(&value.span(), e))?;
        Ok(count)
    }

    /// A count that must be positive.
    pub(super) fn count(
        &self,
        field: &'static str,
        value: &Spanned<u32>,
    ) -> Result<u32, CalibrationFileError> {
        let count = *value.get_ref();
        BadValue::positive(field, f64::from(count)).map_err(|e| self.fail(&value.span(), e))?;
        Ok(count)
    }

    pub(super) fn camera_id(
        &self,
        value: &Spanned<String>,
    ) -> Result<String, CalibrationFileError> {
        let id = value.get_ref();
        if !is_valid_camera_id(id) {
            return Err(self.fail(
                &value.span(),
                CalibrationProblem::BadCameraId {
                    id: id.clone(),
                    max_len: MAX_CAMERA_ID_LEN,
                },
            ));
        }
        Ok(id.clone())
    }

    pub(super) fn length<T>(
        &self,
        field: &'static str,
        values: &Spanned<Vec<T>>,
        expected: usize,
    ) -> Result<(), CalibrationFileError> {
        let found = values.get_ref().len();
        if found != expected {
            return Err(self.fail(
                &values.span(),
                CalibrationProblem::WrongLength {
                    field,
                    found,
                    expected,
                },
            ));
        }
        Ok(())
    }

    /// Exactly `N` finite numbers.
    pub(super) fn floats<const N: usize>(
        &self,
        field: &'static str,
        values: &SpannedFloats,
    ) -> Result<[f64; N], CalibrationFileError> {
        self.length(field, values, N)?;
        let mut out = [0.0; N];
        for (slot, value) in out.iter_mut().zip(values.get_ref()) {
            *slot = self.number(field, value, BadValue::finite)?;
        }
        Ok(out)
    }

    /// A 3×3 matrix of finite numbers, row-major.
    pub(super) fn matrix3(
        &self,
        field: &'static str,
        rows: &SpannedMatrix,
    ) -> Result<Matrix3<f64>, CalibrationFileError> {
        self.length(field, rows, 3)?;
        let mut m = Matrix3::zeros();
        for (r, row) in rows.get_ref().iter().enumerate() {
            self.length(field, row, 3)?;
            for (c, value) in row.get_ref().iter().enumerate() {
                m[(r, c)] = self.number(field, value, BadValue::finite)?;
            }
        }
        Ok(m)
    }

    /// `translation_mm` and `rotation` as `b_from_a`.
    pub(super) fn rigid(
        &self,
        translation_mm: &SpannedFloats,
        rotation: &SpannedMatrix,
    ) -> Result<IsometryMatrix3<f64>, CalibrationFileError> {
        let [x_mm, y_mm, z_mm] = self.floats::<3>("translation_mm", translation_mm)?;
        self.length("translation_mm", translation_mm, 3)?;
        for value in translation_mm.get_ref() {
            self.number("translation_mm", value, range::position_mm)?;
        }
        let m = self.matrix3("rotation", rotation)?;
        let rotation = proper_rotation(m).map_err(|e| self.fail(&rotation.span(), e))?;
        Ok(IsometryMatrix3::from_parts(
            nalgebra::Translation3::new(x_mm, y_mm, z_mm),
            rotation,
        ))
    }
}

pub(super) fn parse_toml<T: serde::de::DeserializeOwned>(
    source: &SourceText<'_>,
) -> Result<T, CalibrationFileError> {
    source.parse_toml(|message| CalibrationProblem::Syntax { message })
}

impl IntrinsicsTable {
    pub(super) fn parse(
        &self,
        table: Table<'_>,
        width_px: u32,
        height_px: u32,
    ) -> Result<Intrinsics, CalibrationFileError> {
        let intrinsics = Intrinsics {
            fx_px: *self.fx_px.get_ref(),
            fy_px: *self.fy_px.get_ref(),
            cx_px: *self.cx_px.get_ref(),
            cy_px: *self.cy_px.get_ref(),
            width_px,
            height_px,
        };
        check_intrinsics(&intrinsics).map_err(|(field, problem)| {
            let span = match field {
                IntrinsicsField::Fx => self.fx_px.span(),
                IntrinsicsField::Fy => self.fy_px.span(),
                IntrinsicsField::Cx => self.cx_px.span(),
                IntrinsicsField::Cy => self.cy_px.span(),
            };
            table.fail(&span, problem)
        })?;
        Ok(intrinsics)
    }
}

impl DistortionTable {
    pub(super) fn parse(&self, table: Table<'_>) -> Result<Distortion, CalibrationFileError> {
        let model_name = self.model.get_ref();
        let model = DistortionModel::from_name(model_name).ok_or_else(|| {
            table.fail(
                &self.model.span(),
                CalibrationProblem::UnknownDistortionModel {
                    found: model_name.clone(),
                },
            )
        })?;
        let names = model.coefficient_names();
        for name in DISTORTION_COEFFICIENT_NAMES {
            if let Some(value) = self.coefficient(name)
                && !names.contains(&name)
            {
                return Err(table.fail(
                    &value.span(),
                    CalibrationProblem::UnexpectedCoefficient {
                        model: model.name(),
                        coefficient: name,
                    },
                ));
            }
        }
        let coefficient = |name: &'static str| {
            let value = self.coefficient(name).ok_or_else(|| {
                table.fail(
                    &self.model.span(),
                    CalibrationProblem::MissingCoefficient {
                        model: model.name(),
                        coefficient: name,
                    },
                )
            })?;
            table.number(name, value, range::coefficient(name))
        };
        Ok(match model {
            DistortionModel::None => Distortion::None,
            DistortionModel::BrownConrady => Distortion::BrownConrady {
                k1: coefficient("k1")?,
                k2: coefficient("k2")?,
                p1: coefficient("p1")?,
                p2: coefficient("p2")?,
                k3: coefficient("k3")?,
            },
            DistortionModel::Rational => Distortion::Rational {
                k1: coefficient("k1")?,
                k2: coefficient("k2")?,
                p1: coefficient("p1")?,
                p2: coefficient("p2")?,
                k3: coefficient("k3")?,
                k4: coefficient("k4")?,
                k5: coefficient("k5")?,
                k6: coefficient("k6")?,
            },
            DistortionModel::KannalaBrandt => Distortion::KannalaBrandt {
                k1: coefficient("k1")?,
                k2: coefficient("k2")?,
                k3: coefficient("k3")?,
                k4: coefficient("k4")?,
            },
        })
    }
}

impl QualityTable {
    pub(super) fn parse(
        self,
        table: Table<'_>,
    ) -> Result<CalibrationQuality, CalibrationFileError> {
        let rms_px = table.number("rms_px", &self.rms_px, range::error_px)?;
        // 0 when the images are not known: a calibration imported from OpenCV or MATLAB.
        let images_used = *self.images_used.get_ref();
        let per_image_rms_px = self
            .per_image_rms_px
            .get_ref()
            .iter()
            .map(|v| table.number("per_image_rms_px", v, range::error_px))
            .collect::<Result<Vec<f64>, _>>()?;
        if per_image_rms_px.len() != images_used as usize {
            return Err(table.fail(
                &self.per_image_rms_px.span(),
                CalibrationProblem::PerImageCountMismatch {
                    found: per_image_rms_px.len(),
                    images_used,
                },
            ));
        }
        table.length("board_inner_corners", &self.board_inner_corners, 2)?;
        let mut board_inner_corners = [0; 2];
        for (slot, value) in board_inner_corners
            .iter_mut()
            .zip(self.board_inner_corners.get_ref())
        {
            *slot = table.ranged_count("board_inner_corners", value, range::board_corners)?;
        }
        Ok(CalibrationQuality {
            rms_px,
            images_used,
            per_image_rms_px,
            board_inner_corners,
            square_mm: table.number("square_mm", &self.square_mm, range::square_mm)?,
            source: self.source,
        })
    }
}

impl PlatePoseTable {
    pub(super) fn parse(&self, table: Table<'_>) -> Result<PlatePose, CalibrationFileError> {
        Ok(PlatePose {
            yard_from_camera: table.rigid(&self.translation_mm, &self.rotation)?,
            fit_rms_px: table.optional_number(
                "fit_rms_px",
                self.fit_rms_px.as_ref(),
                range::error_px,
            )?,
            fit_rms_mm: table.optional_number(
                "fit_rms_mm",
                self.fit_rms_mm.as_ref(),
                range::error_mm,
            )?,
        })
    }
}

// ---------------------------------------------------------------------------------------------
// TOML: writing.

/// A TOML float that parses back to the same `f64`; TOML's `nan`/`inf` for the others, which
/// the readers then refuse with a clear message.
pub(super) struct TomlFloat(f64);

impl fmt::Display for TomlFloat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let v = self.0;
        if v.is_nan() {
            f.write_str("nan")
        } else if v.is_infinite() {
            f.write_str(if v > 0.0 { "inf" } else { "-inf" })
        } else {
            // `{:?}` always has a point or an exponent (`1.0`, `1e16`), so TOML reads a float.
            write!(f, "{v:?}")
        }
    }
}

/// A TOML basic string.
pub(super) fn toml_string(value: &str) -> String {
    let mut out = String::with_capacity(value.len() + 2);
    out.push('"');
    for c in value.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\t' => out.push_str("\\t"),
            '\r' => out.push_str("\\r"),
            c if c.is_control() => {
                let _ = write!(out, "\\u{:04X}", u32::from(c));
            }
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// A TOML document being written line by line.
#[derive(Default)]
pub(super) struct TomlText {
    pub(super) text: String,
}

impl TomlText {
    pub(super) fn line(&mut self, line: fmt::Arguments<'_>) {
        // Writing to a `String` does not fail.
        let _ = self.text.write_fmt(line);
        self.text.push('\n');
    }

    pub(super) fn comment(&mut self, comment: &str) {
        self.line(format_args!("# {comment}"));
    }

    pub(super) fn table(&mut self, name: &str) {
        self.line(format_args!("\n[{name}]"));
    }

    pub(super) fn string(&mut self, key: &str, value: &str) {
        self.line(format_args!("{key} = {}", toml_string(value)));
    }

    pub(super) fn float(&mut self, key: &str, value: f64) {
        self.line(format_args!("{key} = {}", TomlFloat(value)));
    }

    pub(super) fn integer(&mut self, key: &str, value: u32) {
        self.line(format_args!("{key} = {value}"));
    }

    pub(super) fn floats(&mut self, key: &str, values: &[f64]) {
        let joined = |values: &[f64]| {
            values
                .iter()
                .map(|&v| TomlFloat(v).to_string())
                .collect::<Vec<_>>()
                .join(", ")
        };
        if values.len() <= TOML_FLOATS_PER_LINE {
            self.line(format_args!("{key} = [{}]", joined(values)));
        } else {
            self.line(format_args!("{key} = ["));
            for chunk in values.chunks(TOML_FLOATS_PER_LINE) {
                self.line(format_args!("    {},", joined(chunk)));
            }
            self.line(format_args!("]"));
        }
    }

    pub(super) fn matrix(&mut self, key: &str, m: &Matrix3<f64>) {
        self.line(format_args!("{key} = ["));
        for r in 0..3 {
            self.line(format_args!(
                "    [{}, {}, {}],",
                TomlFloat(m[(r, 0)]),
                TomlFloat(m[(r, 1)]),
                TomlFloat(m[(r, 2)])
            ));
        }
        self.line(format_args!("]"));
    }

    pub(super) fn rigid(&mut self, transform: &IsometryMatrix3<f64>) {
        let t = &transform.translation.vector;
        self.floats("translation_mm", &[t.x, t.y, t.z]);
        self.matrix("rotation", transform.rotation.matrix());
    }
}

// ---------------------------------------------------------------------------------------------
// The three TOML files.

impl CameraCalibration {
    /// The file's name in `calibration/`: `<camera-id>.toml`.
    #[must_use]
    pub fn file_name(&self) -> String {
        format!("{}.toml", self.camera_id)
    }

    /// The calibration as `calibration/<camera-id>.toml`: a comment header stating the
    /// conventions, then the tables. `from_toml_str(to_toml_string(c)) == c` exactly.
    #[must_use]
    pub fn to_toml_string(&self) -> String {
        let mut out = TomlText::default();
        out.comment("yardmaster camera calibration, calibration/<camera-id>.toml");
        out.comment("(docs/calibration-format.md).");
        out.comment(
            "Pixels are OpenCV's: (0, 0) is the centre of the top-left pixel, u right, v down;",
        );
        out.comment("K = [[fx_px, 0, cx_px], [0, fy_px, cy_px], [0, 0, 1]]. Distortion: OpenCV's");
        out.comment(
            "formulas and coefficients for the model named. Camera frame: x right, y down,",
        );
        out.comment(
            "z forward along the optical axis, mm. [yard_from_camera] maps camera-frame mm",
        );
        out.comment(
            "to yard mm: p_yard = rotation · p_camera + translation_mm; rotation row-major.",
        );
        out.line(format_args!(""));
        let intrinsics = &self.camera.intrinsics;
        out.string("camera_id", &self.camera_id);
        out.integer("width_px", intrinsics.width_px);
        out.integer("height_px", intrinsics.height_px);

        out.table("intrinsics");
        out.float("fx_px", intrinsics.fx_px);
        out.float("fy_px", intrinsics.fy_px);
        out.float("cx_px", intrinsics.cx_px);
        out.float("cy_px", intrinsics.cy_px);

        out.table("distortion");
        let model = self.camera.distortion.model();
        out.string("model", model.name());
        for (name, value) in model
            .coefficient_names()
            .iter()
            .zip(Distortion::coefficients(&self.camera.distortion))
        {
            out.float(name, value);
        }

        let quality = &self.quality;
        out.table("quality");
        out.float("rms_px", quality.rms_px);
        out.integer("images_used", quality.images_used);
        out.floats("per_image_rms_px", &quality.per_image_rms_px);
        let [per_row, per_column] = quality.board_inner_corners;
        out.line(format_args!(
            "board_inner_corners = [{per_row}, {per_column}]"
        ));
        out.float("square_mm", quality.square_mm);
        if let Some(source) = &quality.source {
            out.string("source", source);
        }

        if let Some(plate_pose) = &self.plate_pose {
            out.table("yard_from_camera");
            out.rigid(&plate_pose.yard_from_camera);
            if let Some(rms_px) = plate_pose.fit_rms_px {
                out.float("fit_rms_px", rms_px);
            }
            if let Some(rms_mm) = plate_pose.fit_rms_mm {
                out.float("fit_rms_mm", rms_mm);
            }
        }
        out.text
    }

    /// Reads a camera calibration file; `file` names it in messages.
    ///
    /// # Errors
    ///
    /// A [`CalibrationFileError`] at the line at fault: TOML syntax, missing or unknown keys and
    /// wrong types ([`CalibrationProblem::Syntax`]); a bad camera id; a non-positive size, focal
    /// length, count or square; a principal point outside the image; an unknown distortion model,
    /// or coefficients missing from or foreign to it; a non-finite or negative error; arrays of
    /// the wrong length; `per_image_rms_px` not of `images_used` entries; a rotation that is not
    /// one.
    pub fn from_toml_str(file: &str, text: &str) -> Result<Self, CalibrationFileError> {
        let source = SourceText::new(file, text);
        let raw: CameraFile = parse_toml(&source)?;
        let top = Table::new(source, "");
        let camera_id = top.camera_id(&raw.camera_id)?;
        let width_px = top.ranged_count("width_px", &raw.width_px, range::image_side_px)?;
        let height_px = top.ranged_count("height_px", &raw.height_px, range::image_side_px)?;
        let intrinsics =
            raw.intrinsics
                .parse(Table::new(source, "[intrinsics]"), width_px, height_px)?;
        let distortion = raw.distortion.parse(Table::new(source, "[distortion]"))?;
        let quality = raw.quality.parse(Table::new(source, "[quality]"))?;
        let plate_pose = raw
            .yard_from_camera
            .map(|t| t.parse(Table::new(source, "[yard_from_camera]")))
            .transpose()?;
        Ok(Self {
            camera_id,
            camera: CameraModel {
                intrinsics,
                distortion,
            },
            quality,
            plate_pose,
        })
    }
}

impl StereoCalibration {
    /// The pair as `calibration/stereo.toml`. `from_toml_str(to_toml_string(s)) == s` exactly.
    #[must_use]
    pub fn to_toml_string(&self) -> String {
        let mut out = TomlText::default();
        out.comment("yardmaster stereo calibration, calibration/stereo.toml");
        out.comment("(docs/calibration-format.md).");
        out.comment(
            "[right_from_left] maps left-camera mm to right-camera mm (OpenCV stereoCalibrate's",
        );
        out.comment("R and T, T in mm): p_right = rotation · p_left + translation_mm; rotation");
        out.comment("row-major. Camera frames: x right, y down, z forward along the optical axis.");
        out.line(format_args!(""));
        out.string("left_camera_id", &self.left_camera_id);
        out.string("right_camera_id", &self.right_camera_id);
        out.float("rms_px", self.rms_px);
        out.float("epipolar_rms_px", self.epipolar_rms_px);
        out.integer("pairs_used", self.pairs_used);
        out.table("right_from_left");
        out.rigid(&self.right_from_left);
        out.text
    }

    /// Reads a stereo calibration file; `file` names it in messages.
    ///
    /// # Errors
    ///
    /// As [`CameraCalibration::from_toml_str`], and [`CalibrationProblem::SameCamera`] when left
    /// and right are one camera.
    pub fn from_toml_str(file: &str, text: &str) -> Result<Self, CalibrationFileError> {
        let source = SourceText::new(file, text);
        let raw: StereoFile = parse_toml(&source)?;
        let top = Table::new(source, "");
        let left_camera_id = top.camera_id(&raw.left_camera_id)?;
        let right_camera_id = top.camera_id(&raw.right_camera_id)?;
        if left_camera_id == right_camera_id {
            return Err(top.fail(
                &raw.right_camera_id.span(),
                CalibrationProblem::SameCamera {
                    id: right_camera_id,
                },
            ));
        }
        let rms_px = top.number("rms_px", &raw.rms_px, range::error_px)?;
        let epipolar_rms_px =
            top.number("epipolar_rms_px", &raw.epipolar_rms_px, range::error_px)?;
        let pairs_used = top.count("pairs_used", &raw.pairs_used)?;
        let right_from_left = Table::new(source, "[right_from_left]").rigid(
            &raw.right_from_left.translation_mm,
            &raw.right_from_left.rotation,
        )?;
        Ok(Self {
            left_camera_id,
            right_camera_id,
            right_from_left,
            rms_px,
            epipolar_rms_px,
            pairs_used,
        })
    }
}

impl StitchCalibration {
    /// The stitch as `calibration/stitch.toml`. `from_toml_str(to_toml_string(s)) == s` exactly.
    #[must_use]
    pub fn to_toml_string(&self) -> String {
        let mut out = TomlText::default();
        out.comment("yardmaster stitch calibration, calibration/stitch.toml");
        out.comment("(docs/calibration-format.md).");
        out.comment(
            "h maps UNDISTORTED pixels of `from` (its image undistorted with its own K) to",
        );
        out.comment(
            "undistorted pixels of `to`: [u_to, v_to, 1] ~ h · [u_from, v_from, 1]; row-major.",
        );
        out.comment(
            "Pixels are OpenCV's: (0, 0) is the centre of the top-left pixel, u right, v down.",
        );
        out.comment("[panorama]: a top view of the plane z = plane_z_mm; pixel [u, v] is yard");
        out.comment("[origin_mm[0] + u · mm_per_px, origin_mm[1] − v · mm_per_px].");
        out.line(format_args!(""));
        out.string("from", &self.from_camera_id);
        out.string("to", &self.to_camera_id);
        out.integer("inliers", self.inliers);
        out.integer("matches", self.matches);
        out.float("rms_px", self.rms_px);
        out.matrix("h", &self.to_from_from);
        let panorama = &self.panorama;
        out.table("panorama");
        out.float("mm_per_px", panorama.mm_per_px);
        out.floats("origin_mm", &panorama.origin_mm);
        out.integer("width_px", panorama.width_px);
        out.integer("height_px", panorama.height_px);
        out.float("plane_z_mm", panorama.plane_z_mm);
        out.text
    }

    /// Reads a stitch calibration file; `file` names it in messages.
    ///
    /// # Errors
    ///
    /// As [`CameraCalibration::from_toml_str`], and [`CalibrationProblem::SameCamera`],
    /// [`CalibrationProblem::InliersExceedMatches`], [`CalibrationProblem::TooFewInliers`] and
    /// [`CalibrationProblem::SingularHomography`].
    pub fn from_toml_str(file: &str, text: &str) -> Result<Self, CalibrationFileError> {
        let source = SourceText::new(file, text);
        let raw: StitchFile = parse_toml(&source)?;
        let top = Table::new(source, "");
        let from_camera_id = top.camera_id(&raw.from)?;
        let to_camera_id = top.camera_id(&raw.to)?;
        if from_camera_id == to_camera_id {
            return Err(top.fail(
                &raw.to.span(),
                CalibrationProblem::SameCamera { id: to_camera_id },
            ));
        }
        let (inliers, matches) = (*raw.inliers.get_ref(), *raw.matches.get_ref());
        if inliers < MIN_HOMOGRAPHY_INLIERS {
            return Err(top.fail(
                &raw.inliers.span(),
                CalibrationProblem::TooFewInliers {
                    inliers,
                    min: MIN_HOMOGRAPHY_INLIERS,
                },
            ));
        }
        if inliers > matches {
            return Err(top.fail(
                &raw.matches.span(),
                CalibrationProblem::InliersExceedMatches { inliers, matches },
            ));
        }
        let rms_px = top.number("rms_px", &raw.rms_px, range::error_px)?;
        let to_from_from = top.matrix3("h", &raw.h)?;
        let relative_determinant = relative_determinant(&to_from_from);
        // A NaN (from an overflowing norm) is refused too.
        if relative_determinant.is_nan()
            || relative_determinant < HOMOGRAPHY_MIN_RELATIVE_DETERMINANT
        {
            return Err(top.fail(
                &raw.h.span(),
                CalibrationProblem::SingularHomography {
                    relative_determinant,
                    min: HOMOGRAPHY_MIN_RELATIVE_DETERMINANT,
                },
            ));
        }
        let table = Table::new(source, "[panorama]");
        let raw_panorama = &raw.panorama;
        let mm_per_px = table
            .optional_number(
                "mm_per_px",
                raw_panorama.mm_per_px.as_ref(),
                range::mm_per_px,
            )?
            .unwrap_or(DEFAULT_MM_PER_PX);
        let panorama = Panorama {
            mm_per_px,
            origin_mm: {
                let origin_mm = table.floats::<2>("origin_mm", &raw_panorama.origin_mm)?;
                for value in raw_panorama.origin_mm.get_ref() {
                    table.number("origin_mm", value, range::position_mm)?;
                }
                origin_mm
            },
            width_px: table.ranged_count(
                "width_px",
                &raw_panorama.width_px,
                range::panorama_side_px,
            )?,
            height_px: table.ranged_count(
                "height_px",
                &raw_panorama.height_px,
                range::panorama_side_px,
            )?,
            plane_z_mm: table.number("plane_z_mm", &raw_panorama.plane_z_mm, range::plane_z_mm)?,
        };
        Ok(Self {
            from_camera_id,
            to_camera_id,
            to_from_from,
            inliers,
            matches,
            rms_px,
            panorama,
        })
    }
}
