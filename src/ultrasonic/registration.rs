//! The registration `yard_from_marvelmind`: the transform from the Marvelmind beacon frame to the
//! yard frame, estimated from point pairs by Umeyama's least-squares method ([`crate::fit`]).
//!
//! Umeyama (1991, "Least-squares estimation of transformation parameters between two point
//! patterns") minimises `Σ |yard_i − (scale · R · marvelmind_i + t)|²` in closed form: the SVD of
//! the cross-covariance `Σxy = U D Vᵀ` gives `R = U S Vᵀ`, where `S = diag(1, 1, −1)` when
//! `det U · det V < 0` (the reflection fix) and the identity otherwise. The fix makes `R` a proper
//! rotation even when the points are coplanar: then the smallest singular value is zero, its singular
//! vectors' signs are arbitrary, and without the fix half the fits would be mirror images. That case
//! is the lab's, not a corner case: the three stationary beacons hang at one height (docs/lab.md), so
//! a fit from beacon points alone is planar. Collinear or coincident points do not fix the rotation
//! about their line and are refused.
//!
//! A similarity fit (free scale) absorbs the Marvelmind system's scale error: a wrong air
//! temperature scales every range by about 0.17 %/°C. A rigid fit keeps scale 1.
//!
//! A survey holds mistakes (a mark misread, a hedge held on the wrong place): the fit is robust
//! ([`crate::fit::umeyama_robust`], RANSAC over minimal sets of three pairs), a pair farther than
//! [`INLIER_THRESHOLD_MM`] from the transform its fellows agree on is an outlier, left out and
//! listed ([`Registration::outliers`]), and [`Registration::gate`] says whether the result is good
//! enough to be used: the inliers' RMS residual, their number and their share of the pairs
//! (docs/marvelmind-registration.md gives the thresholds and their reasons).
//!
//! The result is stored in `calibration/` as TOML ([`Registration::to_toml_string`]); the pairs come
//! from a CSV file ([`read_pairs_csv`]). Both are strings here: the caller reads and writes files.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::fit::{FitError, RobustConfig, Side, umeyama_robust};
use crate::geom::YardPoint;

/// Largest deviation of `RᵀR` from the identity, and of `det R` from 1, accepted in a stored
/// registration. The fit's own output is orthonormal to about 1e-15.
pub const ROTATION_TOLERANCE: f64 = 1e-6;

/// The largest coordinate a pair or a stored translation may have, mm: ±100 m, far beyond any
/// room the Marvelmind system covers (its beacons reach about 30 m).
pub const MAX_COORDINATE_MM: f64 = 100_000.0;

/// The most pairs a survey may hold: a real one has tens; the robust fit's search grows with them.
pub const MAX_PAIRS: usize = 10_000;

/// A pair farther than this from the transform the others agree on is an outlier, mm: three times
/// the ±20 mm ranging accuracy of docs/lab.md. A good survey's residuals stay within it (the
/// simulated lab's largest is 21 mm); a misread mark or a wrong place is metres off.
pub const INLIER_THRESHOLD_MM: f64 = 60.0;

/// The largest RMS residual of the inliers [`Registration::gate`] passes, mm: a Marvelmind survey
/// is good to about 20 mm (the simulated lab's is 9.8 mm), so 30 mm leaves room for a real one.
pub const MAX_RMS_MM: f64 = 30.0;

/// The smallest share of the pairs that must be inliers: a survey with more than one mistake in
/// four is not one to trust, whatever the rest agree on.
pub const MIN_INLIER_RATIO: f64 = 0.75;

/// The fewest inliers of a rigid fit [`Registration::gate`] passes: three fix the transform, the
/// fourth is the first that checks it.
pub const MIN_INLIERS_RIGID: usize = 4;

/// The fewest inliers of a similarity fit (one unknown more than a rigid one).
pub const MIN_INLIERS_SIMILARITY: usize = 5;

/// The scales a similarity registration may have: a wrong air temperature scales the ranges by
/// about 0.17 %/°C, so ±10 % is far beyond any real error (a scale of 0.001 or 1000 is a survey in
/// the wrong unit).
pub const SCALE_RANGE: std::ops::RangeInclusive<f64> = 0.9..=1.1;

/// Minimal sets the robust fit tries at most (every triple of up to 40 pairs).
const MAX_HYPOTHESES: usize = 10_000;

/// The seed of the robust fit's draws, for surveys of more than 40 pairs: fixed, so a survey
/// always gives the same registration.
const RANSAC_SEED: u64 = 0x5EED_0F4E_61FE;

/// The header of the pairs CSV, column by column.
pub const PAIRS_CSV_HEADER: [&str; 6] = [
    "marvelmind_x_mm",
    "marvelmind_y_mm",
    "marvelmind_z_mm",
    "yard_x_mm",
    "yard_y_mm",
    "yard_z_mm",
];

/// One point seen in both frames, mm.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PointPair {
    pub marvelmind_mm: [f64; 3],
    pub yard_mm: [f64; 3],
}

impl PointPair {
    pub const fn new(marvelmind_mm: [f64; 3], yard_mm: [f64; 3]) -> Self {
        Self {
            marvelmind_mm,
            yard_mm,
        }
    }

    pub fn is_finite(&self) -> bool {
        self.marvelmind_mm
            .iter()
            .chain(&self.yard_mm)
            .all(|v| v.is_finite())
    }
}

/// Which transforms the fit may choose from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RegistrationKind {
    /// Rotation, translation and a uniform scale.
    Similarity,
    /// Rotation and translation; scale 1.
    Rigid,
}

/// One of the two point sets of a fit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PointSet {
    Marvelmind,
    Yard,
}

impl std::fmt::Display for PointSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            PointSet::Marvelmind => "Marvelmind",
            PointSet::Yard => "yard",
        })
    }
}

/// Why no registration could be fitted.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum RegistrationError {
    #[error("{found} point pairs; at least {needed} are needed")]
    TooFewPairs { found: usize, needed: usize },
    #[error("point pair {index} (0-based) has a coordinate that is not a finite number")]
    NonFinite { index: usize },
    #[error(
        "point pair {index} (0-based) has a coordinate of {value_mm} mm, outside ±{limit_mm} mm"
    )]
    OutOfRange {
        index: usize,
        value_mm: f64,
        limit_mm: f64,
    },
    #[error("{found} point pairs; at most {limit} are taken")]
    TooManyPairs { found: usize, limit: usize },
    #[error(
        "the {points} points are collinear or coincident: their spread across their main axis \
         (second singular value) is {singular_value_mm:.3} mm, at least {min_mm} mm is needed"
    )]
    Degenerate {
        points: PointSet,
        /// The second-largest singular value of the centred points divided by √n: their RMS spread
        /// across their main axis. The smallest (third) may be zero: coplanar points are fine.
        singular_value_mm: f64,
        min_mm: f64,
    },
    #[error("the singular value decomposition did not converge in {iterations} iterations")]
    NoConvergence { iterations: usize },
}

/// The transform `yard_from_marvelmind`: `yard = scale · rotation · marvelmind + translation_mm`,
/// with the residuals of the fit that produced it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Registration {
    /// A proper rotation (orthonormal, determinant +1), row-major.
    pub rotation: [[f64; 3]; 3],
    pub translation_mm: [f64; 3],
    /// 1 for a rigid registration.
    pub scale: f64,
    pub kind: RegistrationKind,
    /// `|yard − apply(marvelmind)|` of each pair, in input order, mm.
    pub residuals_mm: Vec<f64>,
    /// Root mean square of the inliers' residuals, mm.
    pub rms_mm: f64,
    /// The pairs the fit left out as outliers (0-based, ascending): farther than
    /// [`INLIER_THRESHOLD_MM`] from the transform the others agree on.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub outliers: Vec<usize>,
}

/// One reason a fitted registration is not good enough to be used.
#[derive(Clone, Debug, PartialEq)]
pub enum QualityProblem {
    /// The inliers' RMS residual is above [`MAX_RMS_MM`].
    Rms { rms_mm: f64, max_mm: f64 },
    /// Fewer inliers than the kind needs to be checked.
    TooFewInliers { inliers: usize, min: usize },
    /// Too small a share of the pairs agree.
    InlierRatio {
        inliers: usize,
        pairs: usize,
        min_ratio: f64,
    },
}

impl std::fmt::Display for QualityProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            QualityProblem::Rms { rms_mm, max_mm } => write!(
                f,
                "the inliers' RMS residual is {rms_mm:.1} mm, more than the {max_mm} mm allowed"
            ),
            QualityProblem::TooFewInliers { inliers, min } => {
                write!(f, "{inliers} inliers, at least {min} are needed")
            }
            QualityProblem::InlierRatio {
                inliers,
                pairs,
                min_ratio,
            } => write!(
                f,
                "{inliers} of {pairs} pairs are inliers ({:.0} %), at least {:.0} % are needed",
                100.0 * *inliers as f64 / *pairs as f64,
                100.0 * min_ratio
            ),
        }
    }
}

/// Why [`Registration::gate`] refuses a registration: every problem found, in one line.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{}", .problems.iter().map(ToString::to_string).collect::<Vec<_>>().join("; "))]
pub struct QualityRefusal {
    pub problems: Vec<QualityProblem>,
}

/// The TOML file: one table named after the transform.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RegistrationFile {
    yard_from_marvelmind: Registration,
}

/// Why a stored registration could not be read.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum RegistrationFileError {
    #[error("line {line}: invalid TOML: {message}")]
    Syntax { line: usize, message: String },
    #[error("{field} = {value}: must be a finite number")]
    NonFinite { field: &'static str, value: f64 },
    #[error("scale = {scale}: must be within {} to {}", SCALE_RANGE.start(), SCALE_RANGE.end())]
    ScaleOutOfRange { scale: f64 },
    #[error("translation_mm = {value}: must be within ±{MAX_COORDINATE_MM} mm")]
    TranslationOutOfRange { value: f64 },
    #[error("rms_mm = {value}: must be zero or more")]
    NegativeRms { value: f64 },
    #[error(
        "outliers = {outliers:?}: must be ascending pair indices below {pairs} (the residuals')"
    )]
    BadOutliers { outliers: Vec<usize>, pairs: usize },
    #[error("scale = {scale}: a rigid registration has scale 1")]
    RigidWithScale { scale: f64 },
    #[error("residuals_mm[{index}] = {value}: must be zero or more")]
    NegativeResidual { index: usize, value: f64 },
    #[error(
        "rotation is not a proper rotation: |RᵀR − I| = {orthogonality_error:e}, det = {determinant} \
         (tolerance {tolerance:e})"
    )]
    NotARotation {
        orthogonality_error: f64,
        determinant: f64,
        tolerance: f64,
    },
}

/// Why a pairs CSV could not be read. Lines and columns count from 1.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PairsCsvError {
    #[error("no header line; expected \"{}\"", PAIRS_CSV_HEADER.join(","))]
    MissingHeader,
    #[error("line {line}, column {column}: header \"{found}\", expected \"{expected}\"")]
    BadHeader {
        line: usize,
        column: usize,
        found: String,
        expected: &'static str,
    },
    #[error("line {line}: {found} columns, expected {expected}")]
    ColumnCount {
        line: usize,
        found: usize,
        expected: usize,
    },
    #[error("line {line}, column {column} ({name}): \"{text}\" is not a finite number")]
    BadNumber {
        line: usize,
        column: usize,
        name: &'static str,
        text: String,
    },
    #[error(
        "line {line}, column {column} ({name}): {value} mm is outside ±{MAX_COORDINATE_MM} mm \
         (±100 m)"
    )]
    OutOfRange {
        line: usize,
        column: usize,
        name: &'static str,
        value: f64,
    },
    #[error("line {line}: more than {MAX_PAIRS} point pairs; a survey has tens")]
    TooManyPairs { line: usize },
}

/// A pair of the CSV with the line it was read from (1-based).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CsvPair {
    pub line: usize,
    pub pair: PointPair,
}

fn from_rows(rows: &[[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::from_fn(|r, c| rows[r][c])
}

impl Registration {
    /// Fits `yard_from_marvelmind` to `pairs` by Umeyama's method, robustly: the pairs farther
    /// than [`INLIER_THRESHOLD_MM`] from what the others agree on are left out and listed in
    /// [`Self::outliers`]; without any, this is the least-squares fit of all pairs.
    pub fn fit(pairs: &[PointPair], kind: RegistrationKind) -> Result<Self, RegistrationError> {
        if pairs.len() > MAX_PAIRS {
            return Err(RegistrationError::TooManyPairs {
                found: pairs.len(),
                limit: MAX_PAIRS,
            });
        }
        for (index, pair) in pairs.iter().enumerate() {
            if let Some(&value_mm) = pair
                .marvelmind_mm
                .iter()
                .chain(&pair.yard_mm)
                .find(|v| v.is_finite() && v.abs() > MAX_COORDINATE_MM)
            {
                return Err(RegistrationError::OutOfRange {
                    index,
                    value_mm,
                    limit_mm: MAX_COORDINATE_MM,
                });
            }
        }
        let pairs_mm: Vec<([f64; 3], [f64; 3])> =
            pairs.iter().map(|p| (p.marvelmind_mm, p.yard_mm)).collect();
        let config = RobustConfig {
            inlier_threshold_mm: INLIER_THRESHOLD_MM,
            max_hypotheses: MAX_HYPOTHESES,
            seed: RANSAC_SEED,
        };
        let fit = umeyama_robust(&pairs_mm, kind == RegistrationKind::Similarity, &config)
            .map_err(|e| match e {
                FitError::TooFewPairs { found, needed } => {
                    RegistrationError::TooFewPairs { found, needed }
                }
                FitError::NonFinite { index } => RegistrationError::NonFinite { index },
                FitError::Degenerate {
                    side,
                    singular_value_mm,
                    min_mm,
                } => RegistrationError::Degenerate {
                    points: match side {
                        Side::From => PointSet::Marvelmind,
                        Side::To => PointSet::Yard,
                    },
                    singular_value_mm,
                    min_mm,
                },
                FitError::NoConvergence { iterations } => {
                    RegistrationError::NoConvergence { iterations }
                }
            })?;
        let transform = fit.transform;
        let mut registration = Registration {
            rotation: transform.rotation,
            translation_mm: transform.translation_mm,
            scale: transform.scale,
            kind,
            residuals_mm: Vec::new(),
            rms_mm: 0.0,
            outliers: (0..pairs.len())
                .filter(|i| fit.inliers.binary_search(i).is_err())
                .collect(),
        };
        registration.residuals_mm = pairs
            .iter()
            .map(|p| distance(registration.apply(p.marvelmind_mm), p.yard_mm))
            .collect();
        registration.rms_mm = registration.inlier_rms_mm();
        Ok(registration)
    }

    /// The RMS of the residuals of the pairs not in [`Self::outliers`], mm (0 without any).
    fn inlier_rms_mm(&self) -> f64 {
        let inliers: Vec<f64> = self
            .residuals_mm
            .iter()
            .enumerate()
            .filter(|(i, _)| self.outliers.binary_search(i).is_err())
            .map(|(_, r)| r * r)
            .collect();
        if inliers.is_empty() {
            return 0.0;
        }
        (inliers.iter().sum::<f64>() / inliers.len() as f64).sqrt()
    }

    /// The number of pairs the fit kept.
    pub fn inliers(&self) -> usize {
        self.residuals_mm.len().saturating_sub(self.outliers.len())
    }

    /// Whether the registration is good enough to be saved and used: the inliers' RMS residual
    /// at most [`MAX_RMS_MM`], at least [`MIN_INLIERS_RIGID`] (rigid) or
    /// [`MIN_INLIERS_SIMILARITY`] inliers, and at least [`MIN_INLIER_RATIO`] of the pairs.
    pub fn gate(&self) -> Result<(), QualityRefusal> {
        let mut problems = Vec::new();
        if self.rms_mm > MAX_RMS_MM {
            problems.push(QualityProblem::Rms {
                rms_mm: self.rms_mm,
                max_mm: MAX_RMS_MM,
            });
        }
        let min = match self.kind {
            RegistrationKind::Rigid => MIN_INLIERS_RIGID,
            RegistrationKind::Similarity => MIN_INLIERS_SIMILARITY,
        };
        let inliers = self.inliers();
        if inliers < min {
            problems.push(QualityProblem::TooFewInliers { inliers, min });
        }
        let pairs = self.residuals_mm.len();
        if (inliers as f64) < MIN_INLIER_RATIO * pairs as f64 {
            problems.push(QualityProblem::InlierRatio {
                inliers,
                pairs,
                min_ratio: MIN_INLIER_RATIO,
            });
        }
        if problems.is_empty() {
            Ok(())
        } else {
            Err(QualityRefusal { problems })
        }
    }

    /// Whether the registration is one a registration file may hold (what [`Self::from_toml_str`]
    /// checks): a proper rotation, a plausible scale and translation, residuals and RMS not
    /// negative.
    pub fn validate(&self) -> Result<(), RegistrationFileError> {
        self.check()
    }

    /// The yard point of Marvelmind point `marvelmind_mm`, mm.
    pub fn apply(&self, marvelmind_mm: [f64; 3]) -> [f64; 3] {
        let rotated = from_rows(&self.rotation) * Vector3::from(marvelmind_mm);
        (self.scale * rotated + Vector3::from(self.translation_mm)).into()
    }

    /// The position on the plate of Marvelmind point `marvelmind_mm`: [`Self::apply`] without the
    /// height.
    pub fn apply_xy(&self, marvelmind_mm: [f64; 3]) -> YardPoint {
        let [x_mm, y_mm, _] = self.apply(marvelmind_mm);
        YardPoint::new(x_mm, y_mm)
    }

    /// The yard heading (counter-clockwise from yard +x) of a horizontal direction at
    /// `marvelmind_heading_rad` counter-clockwise from Marvelmind +x. The Marvelmind pair heading's
    /// zero direction is undocumented (docs/marvelmind-protocol.md): calibrate it before this.
    pub fn apply_heading_rad(&self, marvelmind_heading_rad: f64) -> f64 {
        let (sin, cos) = marvelmind_heading_rad.sin_cos();
        let d = from_rows(&self.rotation) * Vector3::new(cos, sin, 0.0);
        d.y.atan2(d.x)
    }

    /// The registration as a calibration file: a comment header and one `[yard_from_marvelmind]`
    /// table. `from_toml_str(to_toml_string(r)) == r` exactly.
    pub fn to_toml_string(&self) -> String {
        let kind = match self.kind {
            RegistrationKind::Similarity => "similarity",
            RegistrationKind::Rigid => "rigid",
        };
        let pairs = self.residuals_mm.len();
        let fitted_from = if self.outliers.is_empty() {
            format!("{pairs} point pairs; RMS residual {:.3} mm.", self.rms_mm)
        } else {
            format!(
                "{} of {pairs} point pairs (outliers = 0-based indices of the pairs left out); \
                 RMS residual of the inliers {:.3} mm.",
                self.inliers(),
                self.rms_mm
            )
        };
        let header = format!(
            "# yard_from_marvelmind: yard_mm = scale · rotation · marvelmind_mm + translation_mm\n\
             # Fitted by Umeyama's least-squares method ({kind}) from {fitted_from}\n\
             # rotation is row-major; residuals_mm are |yard − fitted| per pair, in the pairs \
             file's order.\n\n",
        );
        let file = RegistrationFile {
            yard_from_marvelmind: self.clone(),
        };
        // A struct of numbers, arrays and a unit enum always serialises to TOML.
        let body = toml::to_string(&file).unwrap_or_default();
        header + &body
    }

    /// Reads a registration written by [`Self::to_toml_string`], refusing one that is not a
    /// proper rotation with a positive scale.
    pub fn from_toml_str(text: &str) -> Result<Self, RegistrationFileError> {
        let file: RegistrationFile =
            toml::from_str(text).map_err(|e| RegistrationFileError::Syntax {
                line: line_of(text, e.span().map_or(0, |s| s.start)),
                message: e.message().trim().to_owned(),
            })?;
        let registration = file.yard_from_marvelmind;
        registration.check()?;
        Ok(registration)
    }

    fn check(&self) -> Result<(), RegistrationFileError> {
        let finite = |field: &'static str, value: f64| {
            if value.is_finite() {
                Ok(())
            } else {
                Err(RegistrationFileError::NonFinite { field, value })
            }
        };
        for &value in self.rotation.iter().flatten() {
            finite("rotation", value)?;
        }
        for &value in &self.translation_mm {
            finite("translation_mm", value)?;
        }
        finite("scale", self.scale)?;
        finite("rms_mm", self.rms_mm)?;
        for &value in &self.residuals_mm {
            finite("residuals_mm", value)?;
        }
        if self.kind == RegistrationKind::Rigid && self.scale != 1.0 {
            return Err(RegistrationFileError::RigidWithScale { scale: self.scale });
        }
        if !SCALE_RANGE.contains(&self.scale) {
            return Err(RegistrationFileError::ScaleOutOfRange { scale: self.scale });
        }
        if let Some(&value) = self
            .translation_mm
            .iter()
            .find(|v| v.abs() > MAX_COORDINATE_MM)
        {
            return Err(RegistrationFileError::TranslationOutOfRange { value });
        }
        if self.rms_mm < 0.0 {
            return Err(RegistrationFileError::NegativeRms { value: self.rms_mm });
        }
        let ascending = self.outliers.windows(2).all(|w| w[0] < w[1]);
        if !ascending
            || self
                .outliers
                .last()
                .is_some_and(|&i| i >= self.residuals_mm.len())
        {
            return Err(RegistrationFileError::BadOutliers {
                outliers: self.outliers.clone(),
                pairs: self.residuals_mm.len(),
            });
        }
        if let Some((index, &value)) = self
            .residuals_mm
            .iter()
            .enumerate()
            .find(|(_, r)| **r < 0.0)
        {
            return Err(RegistrationFileError::NegativeResidual { index, value });
        }
        let r = from_rows(&self.rotation);
        let orthogonality_error = (r.transpose() * r - Matrix3::identity()).amax();
        let determinant = r.determinant();
        if orthogonality_error > ROTATION_TOLERANCE
            || (determinant - 1.0).abs() > ROTATION_TOLERANCE
        {
            return Err(RegistrationFileError::NotARotation {
                orthogonality_error,
                determinant,
                tolerance: ROTATION_TOLERANCE,
            });
        }
        Ok(())
    }
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    (Vector3::from(a) - Vector3::from(b)).norm()
}

/// The 1-based line holding byte `offset` of `text`.
fn line_of(text: &str, offset: usize) -> usize {
    let end = offset.min(text.len());
    1 + text.as_bytes()[..end]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
}

/// Reads point pairs from CSV text: a header line [`PAIRS_CSV_HEADER`], then one pair per line.
/// Blank lines and lines starting with `#` are skipped anywhere; fields may be padded with spaces.
/// Every coordinate must be finite and within ±[`MAX_COORDINATE_MM`]; at most [`MAX_PAIRS`] pairs.
pub fn read_pairs_csv(text: &str) -> Result<Vec<PointPair>, PairsCsvError> {
    Ok(read_pairs_csv_lines(text)?
        .into_iter()
        .map(|p| p.pair)
        .collect())
}

/// [`read_pairs_csv`], each pair with its line.
pub fn read_pairs_csv_lines(text: &str) -> Result<Vec<CsvPair>, PairsCsvError> {
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, line)| (i + 1, line.trim()))
        .filter(|(_, line)| !line.is_empty() && !line.starts_with('#'));
    let (header_line, header) = lines.next().ok_or(PairsCsvError::MissingHeader)?;
    let names = fields(header_line, header)?;
    for (column, (found, expected)) in names.iter().zip(PAIRS_CSV_HEADER).enumerate() {
        if *found != expected {
            return Err(PairsCsvError::BadHeader {
                line: header_line,
                column: column + 1,
                found: (*found).to_owned(),
                expected,
            });
        }
    }
    let mut pairs = Vec::new();
    for (line, text) in lines {
        if pairs.len() == MAX_PAIRS {
            return Err(PairsCsvError::TooManyPairs { line });
        }
        let values = fields(line, text)?;
        let mut numbers = [0.0; 6];
        for (column, (number, field)) in numbers.iter_mut().zip(values).enumerate() {
            let name = PAIRS_CSV_HEADER[column];
            let value = field
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| PairsCsvError::BadNumber {
                    line,
                    column: column + 1,
                    name,
                    text: field.to_owned(),
                })?;
            if value.abs() > MAX_COORDINATE_MM {
                return Err(PairsCsvError::OutOfRange {
                    line,
                    column: column + 1,
                    name,
                    value,
                });
            }
            *number = value;
        }
        let [mx, my, mz, yx, yy, yz] = numbers;
        pairs.push(CsvPair {
            line,
            pair: PointPair::new([mx, my, mz], [yx, yy, yz]),
        });
    }
    Ok(pairs)
}

/// The trimmed fields of one CSV line, exactly six of them.
fn fields(line: usize, text: &str) -> Result<Vec<&str>, PairsCsvError> {
    let values: Vec<&str> = text.split(',').map(str::trim).collect();
    if values.len() != PAIRS_CSV_HEADER.len() {
        return Err(PairsCsvError::ColumnCount {
            line,
            found: values.len(),
            expected: PAIRS_CSV_HEADER.len(),
        });
    }
    Ok(values)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::fit::MIN_SPREAD_MM;
    use nalgebra::Rotation3;
    use proptest::prelude::*;

    /// A small deterministic generator for test noise.
    struct XorShift(u64);

    impl XorShift {
        fn next_unit(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }

        /// A normally distributed sample (Box–Muller).
        fn gaussian(&mut self, sigma: f64) -> f64 {
            let u1 = self.next_unit().max(f64::MIN_POSITIVE);
            let u2 = self.next_unit();
            sigma * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
        }
    }

    /// A known transform to recover.
    struct Truth {
        rotation: Rotation3<f64>,
        translation_mm: Vector3<f64>,
        scale: f64,
    }

    impl Truth {
        fn apply(&self, p: [f64; 3]) -> [f64; 3] {
            (self.scale * (self.rotation * Vector3::from(p)) + self.translation_mm).into()
        }

        fn pairs(&self, points: &[[f64; 3]]) -> Vec<PointPair> {
            points
                .iter()
                .map(|&p| PointPair::new(p, self.apply(p)))
                .collect()
        }

        /// The angle of the rotation taking the truth's rotation to `r`'s, degrees.
        fn rotation_error_deg(&self, r: &Registration) -> f64 {
            // atan2 of the skew and symmetric parts stays accurate near zero, unlike acos.
            let m = from_rows(&r.rotation) * self.rotation.matrix().transpose();
            let sin = Vector3::new(
                m[(2, 1)] - m[(1, 2)],
                m[(0, 2)] - m[(2, 0)],
                m[(1, 0)] - m[(0, 1)],
            )
            .norm()
                / 2.0;
            let cos = (m.trace() - 1.0) / 2.0;
            sin.atan2(cos).to_degrees()
        }

        fn translation_error_mm(&self, r: &Registration) -> f64 {
            (Vector3::from(r.translation_mm) - self.translation_mm).norm()
        }
    }

    /// Marvelmind frame: a tilted, turned frame with its origin off the plate, slightly scaled.
    fn similarity() -> Truth {
        Truth {
            rotation: Rotation3::from_euler_angles(0.02, -0.015, 1.1),
            translation_mm: Vector3::new(3100.0, -450.0, 12.0),
            scale: 1.0035,
        }
    }

    fn rigid() -> Truth {
        Truth {
            rotation: Rotation3::from_euler_angles(-0.01, 0.03, -2.4),
            translation_mm: Vector3::new(-820.0, 2650.0, -35.0),
            scale: 1.0,
        }
    }

    /// Eight points spread through the room: three beacons high up, hedges on the plate.
    const ROOM_POINTS: [[f64; 3]; 8] = [
        [0.0, 0.0, 1700.0],
        [6000.0, 200.0, 1700.0],
        [3000.0, 3500.0, 1700.0],
        [500.0, 3000.0, 120.0],
        [5800.0, 3300.0, 120.0],
        [3100.0, 1800.0, 120.0],
        [1500.0, 600.0, 120.0],
        [4400.0, 900.0, 400.0],
    ];

    /// Beacons and points all at the beacons' height: a planar set, as in the lab.
    const PLANAR_POINTS: [[f64; 3]; 5] = [
        [0.0, 0.0, 1700.0],
        [6000.0, 200.0, 1700.0],
        [3000.0, 3500.0, 1700.0],
        [1200.0, 2500.0, 1700.0],
        [4700.0, 1300.0, 1700.0],
    ];

    fn noisy(pairs: &[PointPair], sigma_mm: f64, seed: u64) -> Vec<PointPair> {
        let mut rng = XorShift(seed);
        pairs
            .iter()
            .map(|p| {
                PointPair::new(
                    p.marvelmind_mm,
                    p.yard_mm.map(|v| v + rng.gaussian(sigma_mm)),
                )
            })
            .collect()
    }

    fn assert_recovers(truth: &Truth, r: &Registration, tol_deg: f64, tol_mm: f64, tol_scale: f64) {
        let rotation_deg = truth.rotation_error_deg(r);
        let translation_mm = truth.translation_error_mm(r);
        let scale = (r.scale / truth.scale - 1.0).abs();
        assert!(rotation_deg < tol_deg, "rotation off by {rotation_deg}°");
        assert!(
            translation_mm < tol_mm,
            "translation off by {translation_mm} mm"
        );
        assert!(scale <= tol_scale, "scale off by {scale}");
        assert!((from_rows(&r.rotation).determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn recovers_a_similarity_exactly_without_noise() {
        let truth = similarity();
        let r =
            Registration::fit(&truth.pairs(&ROOM_POINTS), RegistrationKind::Similarity).unwrap();
        assert_recovers(&truth, &r, 1e-6, 1e-6, 1e-9);
        assert!(r.rms_mm < 1e-6);
        assert_eq!(r.kind, RegistrationKind::Similarity);
    }

    #[test]
    fn recovers_a_rigid_transform_exactly_without_noise() {
        let truth = rigid();
        let r = Registration::fit(&truth.pairs(&ROOM_POINTS), RegistrationKind::Rigid).unwrap();
        assert_recovers(&truth, &r, 1e-6, 1e-6, 0.0);
        assert_eq!(r.scale, 1.0);
        assert!(r.rms_mm < 1e-6);
    }

    #[test]
    fn recovers_a_similarity_from_noisy_pairs() {
        let truth = similarity();
        let pairs = noisy(&truth.pairs(&ROOM_POINTS), 3.0, 0x5eed_0001);
        let r = Registration::fit(&pairs, RegistrationKind::Similarity).unwrap();
        assert_recovers(&truth, &r, 0.2, 5.0, 0.002);
        assert!(r.rms_mm > 0.5 && r.rms_mm < 9.0, "rms {}", r.rms_mm);
    }

    #[test]
    fn recovers_a_rigid_transform_from_noisy_pairs() {
        let truth = rigid();
        let pairs = noisy(&truth.pairs(&ROOM_POINTS), 3.0, 0x5eed_0002);
        let r = Registration::fit(&pairs, RegistrationKind::Rigid).unwrap();
        assert_recovers(&truth, &r, 0.2, 5.0, 0.0);
    }

    #[test]
    fn coplanar_points_give_a_proper_rotation() {
        for (truth, kind) in [
            (similarity(), RegistrationKind::Similarity),
            (rigid(), RegistrationKind::Rigid),
        ] {
            let exact = Registration::fit(&truth.pairs(&PLANAR_POINTS), kind).unwrap();
            assert_recovers(&truth, &exact, 1e-6, 1e-6, 1e-9);
            let pairs = noisy(&truth.pairs(&PLANAR_POINTS), 3.0, 0x5eed_0003);
            let r = Registration::fit(&pairs, kind).unwrap();
            assert_recovers(&truth, &r, 0.2, 15.0, 0.002);
        }
    }

    #[test]
    fn the_three_beacons_alone_fix_the_transform() {
        let truth = similarity();
        let r = Registration::fit(
            &truth.pairs(&ROOM_POINTS[..3]),
            RegistrationKind::Similarity,
        )
        .unwrap();
        assert_recovers(&truth, &r, 1e-6, 1e-6, 1e-9);
    }

    #[test]
    fn a_mirrored_point_set_still_gives_a_proper_rotation() {
        let pairs: Vec<PointPair> = ROOM_POINTS
            .iter()
            .map(|&[x, y, z]| PointPair::new([x, y, z], [x, -y, z]))
            .collect();
        let r = Registration::fit(&pairs, RegistrationKind::Rigid).unwrap();
        assert!((from_rows(&r.rotation).determinant() - 1.0).abs() < 1e-12);
        // A reflection cannot be fitted: only the four points on the plate (one plane, which a
        // half turn about x mirrors) agree on a rotation, the rest are its outliers, and the gate
        // refuses the result.
        assert!(
            r.outliers.len() * 2 >= pairs.len(),
            "outliers {:?}, residuals {:?}",
            r.outliers,
            r.residuals_mm
        );
        assert!(r.gate().is_err());
    }

    #[test]
    fn too_few_pairs() {
        let truth = rigid();
        let e = Registration::fit(&truth.pairs(&ROOM_POINTS[..2]), RegistrationKind::Rigid)
            .unwrap_err();
        assert_eq!(
            e,
            RegistrationError::TooFewPairs {
                found: 2,
                needed: 3
            }
        );
        assert_eq!(e.to_string(), "2 point pairs; at least 3 are needed");
    }

    #[test]
    fn collinear_and_coincident_points_are_degenerate() {
        let truth = rigid();
        let line = [
            [0.0, 0.0, 1700.0],
            [1000.0, 500.0, 1700.0],
            [2000.0, 1000.0, 1700.0],
            [3000.0, 1500.0, 1700.0],
        ];
        match Registration::fit(&truth.pairs(&line), RegistrationKind::Rigid) {
            Err(RegistrationError::Degenerate {
                points: PointSet::Marvelmind,
                singular_value_mm,
                min_mm,
            }) => {
                assert!(singular_value_mm < 1e-6);
                assert_eq!(min_mm, MIN_SPREAD_MM);
            }
            other => panic!("expected degenerate, got {other:?}"),
        }
        let coincident: Vec<PointPair> = ROOM_POINTS
            .iter()
            .map(|&p| PointPair::new(p, [100.0, 200.0, 0.0]))
            .collect();
        assert!(matches!(
            Registration::fit(&coincident, RegistrationKind::Similarity),
            Err(RegistrationError::Degenerate {
                points: PointSet::Yard,
                ..
            })
        ));
    }

    #[test]
    fn non_finite_input_names_its_pair() {
        let mut pairs = rigid().pairs(&ROOM_POINTS);
        pairs[5].yard_mm[1] = f64::NAN;
        assert_eq!(
            Registration::fit(&pairs, RegistrationKind::Rigid),
            Err(RegistrationError::NonFinite { index: 5 })
        );
    }

    #[test]
    fn residuals_and_rms_on_a_hand_made_case() {
        // Two opposite points lifted by 5 mm and two lowered by 5 mm: by symmetry the best fit is
        // the identity, every residual is 5 mm and the centre point's is 0.
        let pairs = [
            PointPair::new([1000.0, 0.0, 0.0], [1000.0, 0.0, 5.0]),
            PointPair::new([0.0, 1000.0, 0.0], [0.0, 1000.0, -5.0]),
            PointPair::new([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]),
            PointPair::new([-1000.0, 0.0, 0.0], [-1000.0, 0.0, 5.0]),
            PointPair::new([0.0, -1000.0, 0.0], [0.0, -1000.0, -5.0]),
        ];
        let r = Registration::fit(&pairs, RegistrationKind::Rigid).unwrap();
        let expected = [5.0, 5.0, 0.0, 5.0, 5.0];
        for (got, want) in r.residuals_mm.iter().zip(expected) {
            assert!((got - want).abs() < 1e-9, "{:?}", r.residuals_mm);
        }
        assert!((r.rms_mm - 20.0_f64.sqrt()).abs() < 1e-9);
        assert!(r.translation_mm.iter().all(|t| t.abs() < 1e-9));
    }

    #[test]
    fn apply_xy_and_heading() {
        let r = Registration::fit(&rigid().pairs(&ROOM_POINTS), RegistrationKind::Rigid).unwrap();
        let p = [1234.0, 2345.0, 120.0];
        let [x, y, _] = r.apply(p);
        assert_eq!(r.apply_xy(p), YardPoint::new(x, y));
        // A heading maps to the direction between two transformed points at one height.
        let quarter = Registration {
            rotation: [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
            translation_mm: [10.0, 20.0, 0.0],
            scale: 1.0,
            kind: RegistrationKind::Rigid,
            residuals_mm: vec![],
            rms_mm: 0.0,
            outliers: vec![],
        };
        assert!(
            (quarter.apply_heading_rad(0.3) - (0.3 + std::f64::consts::FRAC_PI_2)).abs() < 1e-12
        );
        assert_eq!(quarter.apply([1.0, 0.0, 5.0]), [10.0, 21.0, 5.0]);
    }

    #[test]
    fn toml_round_trip_is_exact() {
        let pairs = noisy(&similarity().pairs(&ROOM_POINTS), 3.0, 7);
        let r = Registration::fit(&pairs, RegistrationKind::Similarity).unwrap();
        let text = r.to_toml_string();
        assert!(text.starts_with("# yard_from_marvelmind: "), "{text}");
        assert!(text.contains("from 8 point pairs"), "{text}");
        assert!(text.contains("[yard_from_marvelmind]"), "{text}");
        assert!(text.contains("kind = \"similarity\""), "{text}");
        assert!(text.contains("residuals_mm = ["), "{text}");
        assert_eq!(Registration::from_toml_str(&text).unwrap(), r);
    }

    #[test]
    fn stored_registrations_are_checked() {
        let r = Registration::fit(&rigid().pairs(&ROOM_POINTS), RegistrationKind::Rigid).unwrap();
        let mut skewed = r.clone();
        skewed.rotation[0][0] *= 1.01;
        assert!(matches!(
            Registration::from_toml_str(&skewed.to_toml_string()),
            Err(RegistrationFileError::NotARotation { .. })
        ));
        let mut scaled = r.clone();
        scaled.scale = 1.01;
        assert_eq!(
            Registration::from_toml_str(&scaled.to_toml_string()),
            Err(RegistrationFileError::RigidWithScale { scale: 1.01 })
        );
        let text = r.to_toml_string().replace("kind = ", "sort = ");
        match Registration::from_toml_str(&text) {
            Err(RegistrationFileError::Syntax { line, .. }) => assert!(line > 4, "line {line}"),
            other => panic!("expected a syntax error, got {other:?}"),
        }
    }

    #[test]
    fn an_outlier_is_left_out_listed_and_the_true_transform_recovered() {
        let truth = rigid();
        let mut pairs = noisy(&truth.pairs(&ROOM_POINTS), 5.0, 11);
        // A mark misread by five metres.
        pairs[4].yard_mm[1] -= 5000.0;
        let r = Registration::fit(&pairs, RegistrationKind::Rigid).unwrap();
        assert_eq!(r.outliers, vec![4]);
        assert_eq!(r.inliers(), 7);
        assert!(r.residuals_mm[4] > 4900.0, "{:?}", r.residuals_mm);
        assert!(r.rms_mm < 15.0, "{}", r.rms_mm);
        assert_recovers(&truth, &r, 0.5, 15.0, 0.0);
        assert_eq!(r.gate(), Ok(()));
        let text = r.to_toml_string();
        assert!(
            text.contains("from 7 of 8 point pairs (outliers = 0-based indices"),
            "{text}"
        );
        assert!(text.contains("outliers = [4]"), "{text}");
        assert_eq!(Registration::from_toml_str(&text).unwrap(), r);
        // The plain least-squares fit of the same pairs is pulled metres away.
        let pairs_mm: Vec<_> = pairs.iter().map(|p| (p.marvelmind_mm, p.yard_mm)).collect();
        let plain = crate::fit::umeyama(&pairs_mm, false).unwrap();
        let off = (Vector3::from(plain.translation_mm) - truth.translation_mm).norm();
        assert!(off > 300.0, "{off}");
    }

    #[test]
    fn the_gate_refuses_too_many_outliers_too_few_inliers_and_a_large_rms() {
        let truth = rigid();
        let mut pairs = truth.pairs(&ROOM_POINTS);
        for (i, pair) in pairs.iter_mut().enumerate().take(3) {
            pair.yard_mm[0] += 3000.0 * (i + 1) as f64;
        }
        let r = Registration::fit(&pairs, RegistrationKind::Rigid).unwrap();
        assert_eq!(r.outliers, vec![0, 1, 2]);
        assert_eq!(
            r.gate().unwrap_err().to_string(),
            "5 of 8 pairs are inliers (62 %), at least 75 % are needed"
        );
        let three =
            Registration::fit(&truth.pairs(&ROOM_POINTS[..3]), RegistrationKind::Rigid).unwrap();
        assert_eq!(
            three.gate().unwrap_err().problems,
            vec![QualityProblem::TooFewInliers { inliers: 3, min: 4 }]
        );
        let mut loose =
            Registration::fit(&truth.pairs(&ROOM_POINTS), RegistrationKind::Rigid).unwrap();
        loose.rms_mm = 41.0;
        assert_eq!(
            loose.gate().unwrap_err().to_string(),
            "the inliers' RMS residual is 41.0 mm, more than the 30 mm allowed"
        );
    }

    #[test]
    fn pairs_and_stored_registrations_beyond_their_bounds_are_refused_with_the_range() {
        let mut pairs = rigid().pairs(&ROOM_POINTS);
        pairs[2].marvelmind_mm[0] = -1e9;
        assert_eq!(
            Registration::fit(&pairs, RegistrationKind::Rigid)
                .unwrap_err()
                .to_string(),
            "point pair 2 (0-based) has a coordinate of -1000000000 mm, outside ±100000 mm"
        );
        let e = read_pairs_csv(&PAIRS_CSV.replace("3620", "-1e9")).unwrap_err();
        assert_eq!(
            e.to_string(),
            "line 7, column 5 (yard_y_mm): -1000000000 mm is outside ±100000 mm (±100 m)"
        );
        let r = Registration::fit(
            &similarity().pairs(&ROOM_POINTS),
            RegistrationKind::Similarity,
        )
        .unwrap();
        let reread = |r: &Registration| {
            Registration::from_toml_str(&r.to_toml_string())
                .unwrap_err()
                .to_string()
        };
        let mut scaled = r.clone();
        scaled.scale = 1.5;
        assert_eq!(reread(&scaled), "scale = 1.5: must be within 0.9 to 1.1");
        scaled.scale = -1.0;
        assert_eq!(reread(&scaled), "scale = -1: must be within 0.9 to 1.1");
        let mut far = r.clone();
        far.translation_mm[1] = 2e5;
        assert_eq!(
            reread(&far),
            "translation_mm = 200000: must be within ±100000 mm"
        );
        let mut negative = r.clone();
        negative.rms_mm = -0.5;
        assert_eq!(reread(&negative), "rms_mm = -0.5: must be zero or more");
        let mut outliers = r.clone();
        outliers.outliers = vec![3, 2];
        assert!(reread(&outliers).starts_with("outliers = [3, 2]: must be ascending"));
        outliers.outliers = vec![8];
        assert!(reread(&outliers).starts_with("outliers = [8]"));
    }

    const PAIRS_CSV: &str = "\
# Beacon positions read from the dashboard, yard positions from the scan.
marvelmind_x_mm,marvelmind_y_mm,marvelmind_z_mm,yard_x_mm,yard_y_mm,yard_z_mm
0,0,1700, 100.5,200,1712

# beacon 3
6000, 200 ,1700,6080,310,1705
3000,3500,1700,3050,3620,1698
";

    #[test]
    fn pairs_csv_with_comments_and_blank_lines() {
        let pairs = read_pairs_csv(PAIRS_CSV).unwrap();
        assert_eq!(
            pairs,
            vec![
                PointPair::new([0.0, 0.0, 1700.0], [100.5, 200.0, 1712.0]),
                PointPair::new([6000.0, 200.0, 1700.0], [6080.0, 310.0, 1705.0]),
                PointPair::new([3000.0, 3500.0, 1700.0], [3050.0, 3620.0, 1698.0]),
            ]
        );
        assert_eq!(
            read_pairs_csv(&PAIRS_CSV.replace('\n', "\r\n")).unwrap(),
            pairs
        );
    }

    #[test]
    fn pairs_csv_errors_name_line_and_column() {
        assert_eq!(
            read_pairs_csv("# only\n\n"),
            Err(PairsCsvError::MissingHeader)
        );
        assert_eq!(
            read_pairs_csv(&PAIRS_CSV.replace("yard_y_mm", "yard_y")),
            Err(PairsCsvError::BadHeader {
                line: 2,
                column: 5,
                found: "yard_y".into(),
                expected: "yard_y_mm"
            })
        );
        let e = read_pairs_csv(&PAIRS_CSV.replace("3620", "36x0")).unwrap_err();
        assert_eq!(
            e,
            PairsCsvError::BadNumber {
                line: 7,
                column: 5,
                name: "yard_y_mm",
                text: "36x0".into()
            }
        );
        assert_eq!(
            e.to_string(),
            "line 7, column 5 (yard_y_mm): \"36x0\" is not a finite number"
        );
        assert!(matches!(
            read_pairs_csv(&PAIRS_CSV.replace("6080", "inf")),
            Err(PairsCsvError::BadNumber {
                line: 6,
                column: 4,
                ..
            })
        ));
        assert_eq!(
            read_pairs_csv(&PAIRS_CSV.replace("310,1705", "310")),
            Err(PairsCsvError::ColumnCount {
                line: 6,
                found: 5,
                expected: 6
            })
        );
    }

    fn arb_point() -> impl Strategy<Value = [f64; 3]> {
        [-4000.0..4000.0, -4000.0..4000.0, -2000.0..2000.0]
    }

    proptest! {
        #[test]
        fn fit_recovers_the_transform_that_made_the_pairs(
            angles in [-3.1..3.1f64, -1.5..1.5f64, -3.1..3.1f64],
            translation in [-8000.0..8000.0f64, -8000.0..8000.0f64, -3000.0..3000.0f64],
            scale in 0.5..2.0f64,
            rigid in any::<bool>(),
            planar in any::<bool>(),
            points in proptest::collection::vec(arb_point(), 3..12),
        ) {
            let points: Vec<[f64; 3]> = if planar {
                points.iter().map(|&[x, y, _]| [x, y, 1700.0]).collect()
            } else {
                points
            };
            let centre = crate::fit::centroid(&points.iter().map(|&p| Vector3::from(p)).collect::<Vec<_>>());
            let centred: Vec<_> = points.iter().map(|&p| Vector3::from(p) - centre).collect();
            let spread = crate::fit::spread_across_main_axis_mm(&centred, crate::fit::Side::From);
            prop_assume!(spread.is_ok_and(|s| s > 200.0));
            let truth = Truth {
                rotation: Rotation3::from_euler_angles(angles[0], angles[1], angles[2]),
                translation_mm: Vector3::from(translation),
                scale: if rigid { 1.0 } else { scale },
            };
            let kind = if rigid { RegistrationKind::Rigid } else { RegistrationKind::Similarity };
            let r = Registration::fit(&truth.pairs(&points), kind).unwrap();
            prop_assert!(truth.rotation_error_deg(&r) < 1e-6);
            prop_assert!(truth.translation_error_mm(&r) < 1e-6);
            prop_assert!((r.scale - truth.scale).abs() < 1e-9);
            prop_assert!(r.rms_mm < 1e-6);
        }
    }
}
