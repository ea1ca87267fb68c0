//! Errors in the files people write (track plans, scenarios, lab set-ups): file, line, element,
//! problem.

use std::collections::BTreeMap;
use std::fmt;

/// A problem `P` found in a file, at a line, in an element.
#[derive(Clone, Debug, PartialEq)]
pub struct FileError<P> {
    /// The file as the user named it.
    pub file: String,
    /// 1-based line of the element at fault.
    pub line: usize,
    /// The element at fault, e.g. `edge "e4"`; empty for file-level problems.
    pub element: String,
    pub problem: P,
}

impl<P: fmt::Display> fmt::Display for FileError<P> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}: ", self.file, self.line)?;
        if !self.element.is_empty() {
            write!(f, "{}: ", self.element)?;
        }
        write!(f, "{}", self.problem)
    }
}

impl<P: fmt::Debug + fmt::Display> std::error::Error for FileError<P> {}

/// Where errors of one file are made: knows the file's name and text to turn spans into lines.
#[derive(Clone, Copy, Debug)]
pub struct SourceText<'a> {
    pub file: &'a str,
    pub text: &'a str,
}

impl<'a> SourceText<'a> {
    pub fn new(file: &'a str, text: &'a str) -> Self {
        Self { file, text }
    }

    /// The 1-based line holding byte `offset`.
    pub fn line_of(&self, offset: usize) -> usize {
        let end = offset.min(self.text.len());
        1 + self.text.as_bytes()[..end]
            .iter()
            .filter(|&&b| b == b'\n')
            .count()
    }

    /// An error at the element spanning `span`.
    pub fn error<P>(
        &self,
        span: &std::ops::Range<usize>,
        element: impl Into<String>,
        problem: P,
    ) -> FileError<P> {
        FileError {
            file: self.file.to_owned(),
            line: self.line_of(span.start),
            element: element.into(),
            problem,
        }
    }

    /// Parses TOML into `T`, turning a syntax or shape error into `syntax(message)` at its line.
    pub fn parse_toml<T: serde::de::DeserializeOwned, P>(
        &self,
        syntax: impl FnOnce(String) -> P,
    ) -> Result<T, FileError<P>> {
        toml::from_str(self.text).map_err(|e| {
            self.error(
                &e.span().unwrap_or(0..0),
                String::new(),
                syntax(e.message().trim().to_owned()),
            )
        })
    }
}

/// A number out of its range.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{field} = {}: {expected}", Compact(*.value))]
pub struct BadValue {
    pub field: &'static str,
    pub value: f64,
    pub expected: String,
}

/// The plausible range of a physical quantity in the lab: a value outside it is a typo or a wrong
/// unit (a locomotive is not a kilometre long). Each file format's documentation lists its ranges.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plausible {
    pub min: f64,
    pub max: f64,
    /// The unit, as the message shows it ("mm", "mm/s", "s").
    pub unit: &'static str,
}

impl Plausible {
    pub const fn new(min: f64, max: f64, unit: &'static str) -> Self {
        Self { min, max, unit }
    }

    pub fn contains(&self, value: f64) -> bool {
        value.is_finite() && value >= self.min && value <= self.max
    }

    /// The unit after a number: " mm", or nothing for a plain factor.
    fn suffix(&self) -> String {
        if self.unit.is_empty() {
            String::new()
        } else {
            format!(" {}", self.unit)
        }
    }
}

/// A number as a user would write it: 1e308 stays 1e308, not 309 digits.
struct Compact(f64);

impl fmt::Display for Compact {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let v = self.0;
        if v != 0.0 && v.is_finite() && !(1e-4..1e9).contains(&v.abs()) {
            write!(f, "{v:e}")
        } else {
            write!(f, "{v}")
        }
    }
}

impl BadValue {
    fn unless(
        ok: bool,
        field: &'static str,
        value: f64,
        expected: impl Into<String>,
    ) -> Result<f64, BadValue> {
        if ok {
            Ok(value)
        } else {
            Err(BadValue {
                field,
                value,
                expected: expected.into(),
            })
        }
    }

    /// `value` within `range` (which also makes it finite): "must be within 50 to 2000 mm".
    pub fn within(field: &'static str, value: f64, range: Plausible) -> Result<f64, BadValue> {
        let expected = format!(
            "must be within {} to {}{}",
            range.min,
            range.max,
            range.suffix()
        );
        Self::unless(range.contains(value), field, value, expected)
    }

    /// `value` above zero and at most `range.max` (a range whose `min` is an open zero).
    pub fn positive_within(
        field: &'static str,
        value: f64,
        range: Plausible,
    ) -> Result<f64, BadValue> {
        let expected = format!(
            "must be more than 0 and at most {}{}",
            range.max,
            range.suffix()
        );
        Self::unless(range.contains(value) && value > 0.0, field, value, expected)
    }

    pub fn finite(field: &'static str, value: f64) -> Result<f64, BadValue> {
        Self::unless(value.is_finite(), field, value, "must be a finite number")
    }

    pub fn positive(field: &'static str, value: f64) -> Result<f64, BadValue> {
        Self::unless(
            value.is_finite() && value > 0.0,
            field,
            value,
            "must be positive and finite",
        )
    }

    pub fn non_negative(field: &'static str, value: f64) -> Result<f64, BadValue> {
        Self::unless(
            value.is_finite() && value >= 0.0,
            field,
            value,
            "must be zero or more and finite",
        )
    }
}

/// A second element with the id of an earlier one.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("duplicate {kind} \"{id}\" (first defined on line {first_line})")]
pub struct Duplicate {
    pub kind: &'static str,
    pub id: String,
    pub first_line: usize,
}

/// The line each id of one kind was first defined on, to refuse duplicates.
#[derive(Clone, Debug)]
pub struct FirstLines {
    kind: &'static str,
    lines: BTreeMap<String, usize>,
}

impl FirstLines {
    pub fn new(kind: &'static str) -> Self {
        Self {
            kind,
            lines: BTreeMap::new(),
        }
    }

    /// Records `id` at `line`, or says where it was first defined.
    pub fn register(&mut self, id: &str, line: usize) -> Result<(), Duplicate> {
        match self.lines.get(id) {
            Some(&first_line) => Err(Duplicate {
                kind: self.kind,
                id: id.to_owned(),
                first_line,
            }),
            None => {
                self.lines.insert(id.to_owned(), line);
                Ok(())
            }
        }
    }

    pub fn line_of(&self, id: &str) -> Option<usize> {
        self.lines.get(id).copied()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_are_counted_from_one() {
        let src = SourceText::new("f.toml", "a = 1\nb = 2\n\nc = 3");
        assert_eq!(src.line_of(0), 1);
        assert_eq!(src.line_of(6), 2);
        assert_eq!(src.line_of(14), 4);
        assert_eq!(src.line_of(999), 4);
        let e = src.error(&(6..7), "key b", "is wrong");
        assert_eq!(e.to_string(), "f.toml:2: key b: is wrong");
    }

    #[test]
    fn values_and_duplicates() {
        assert_eq!(BadValue::positive("length_mm", 3.0), Ok(3.0));
        let e = BadValue::positive("length_mm", -3.0).unwrap_err();
        assert_eq!(e.to_string(), "length_mm = -3: must be positive and finite");
        assert!(BadValue::finite("x_mm", f64::NAN).is_err());
        assert_eq!(BadValue::non_negative("dwell_s", 0.0), Ok(0.0));
        let mut ids = FirstLines::new("wagon");
        ids.register("flat-1", 4).unwrap();
        let e = ids.register("flat-1", 9).unwrap_err();
        assert_eq!(
            e.to_string(),
            "duplicate wagon \"flat-1\" (first defined on line 4)"
        );
        assert_eq!(ids.line_of("flat-1"), Some(4));
    }
}
