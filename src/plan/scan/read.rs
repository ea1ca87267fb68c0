//! Reading a scan: CSV (`x,y,z` mm, an optional header line, `#` comments) and PLY point clouds
//! (Turk's format as written by scanners and CloudCompare: `ascii` or `binary_little_endian`, a
//! `vertex` element with `float`/`double` `x`, `y`, `z` among other properties, other elements
//! skipped), and writing the CSV. Both parsers take the whole text or bytes (the caller reads the
//! file) and answer malformed input with a [`ScanError`] naming the line or element, never a panic
//! ([`fuzz_scan`] is their fuzz target).

use std::fmt::Write as _;

use super::{Scan, ScanError};
use crate::geom::YardPoint3;

/// The header line of a scan CSV as [`scan_to_csv`] writes it.
pub const SCAN_CSV_HEADER: &str = "x_mm,y_mm,z_mm";
/// Decimals of the coordinates [`scan_to_csv`] writes: micrometres.
const CSV_DECIMALS: usize = 3;
/// The axis names of the CSV columns and PLY properties, in order.
const AXES: [&str; 3] = ["x", "y", "z"];

/// A scan file's format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScanFormat {
    /// `x,y,z` text in mm ([`parse_scan_csv`]).
    Csv,
    /// A PLY point cloud ([`parse_scan_ply`]).
    Ply,
}

impl ScanFormat {
    /// The format of the file at `path` by its name: `.ply` (any case) is PLY, anything else CSV.
    pub fn of_path(path: &std::path::Path) -> Self {
        if path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("ply"))
        {
            Self::Ply
        } else {
            Self::Csv
        }
    }
}

/// Reads a scan file's `bytes` in `format`; a CSV must be UTF-8 text.
pub fn parse_scan(bytes: &[u8], format: ScanFormat) -> Result<Scan, ScanError> {
    match format {
        ScanFormat::Ply => parse_scan_ply(bytes),
        ScanFormat::Csv => {
            let text = std::str::from_utf8(bytes).map_err(|_| ScanError::CsvNotText)?;
            parse_scan_csv(text)
        }
    }
}

/// Reads a scan CSV: one `x,y,z` point per line in mm, an optional header line (`x,y,z` or with
/// units, e.g. `x_mm,y_mm,z_mm`) before the first point, `#` starting a comment, blank lines ignored.
pub fn parse_scan_csv(text: &str) -> Result<Scan, ScanError> {
    let mut points = Vec::new();
    let mut seen_content = false;
    for (index, raw) in text.lines().enumerate() {
        let line = index + 1;
        let content = raw.split('#').next().unwrap_or("").trim();
        if content.is_empty() {
            continue;
        }
        let fields: Vec<&str> = content.split(',').map(str::trim).collect();
        let is_first_content = !seen_content;
        seen_content = true;
        if fields.len() != AXES.len() {
            return Err(ScanError::CsvColumns {
                line,
                found: fields.len(),
            });
        }
        if is_first_content && fields.iter().all(|f| f.parse::<f64>().is_err()) {
            check_csv_header(line, content, &fields)?;
            continue;
        }
        points.push(csv_point(line, &fields)?);
    }
    if points.is_empty() {
        return Err(ScanError::Empty);
    }
    Ok(Scan { points })
}

/// A header names the axes in order; anything may follow the axis letter (`x_mm`, `X (mm)`).
fn check_csv_header(line: usize, content: &str, fields: &[&str]) -> Result<(), ScanError> {
    let names_axes = fields
        .iter()
        .zip(AXES)
        .all(|(field, axis)| field.to_ascii_lowercase().starts_with(axis));
    if names_axes {
        Ok(())
    } else {
        Err(ScanError::CsvHeader {
            line,
            found: content.to_string(),
        })
    }
}

fn csv_point(line: usize, fields: &[&str]) -> Result<YardPoint3, ScanError> {
    let mut xyz = [0.0; 3];
    for (column, ((value, text), axis)) in xyz.iter_mut().zip(fields).zip(AXES).enumerate() {
        *value = text
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| ScanError::CsvNumber {
                line,
                column: column + 1,
                axis,
                text: text.to_string(),
            })?;
    }
    let [x_mm, y_mm, z_mm] = xyz;
    Ok(YardPoint3 { x_mm, y_mm, z_mm })
}

/// The scan as CSV: `comment` as `#` lines (one per line of it), the header, one point per line
/// to the micrometre. [`parse_scan_csv`] reads it back.
pub fn scan_to_csv(scan: &Scan, comment: &str) -> String {
    let mut out = String::new();
    for line in comment.lines() {
        let _ = writeln!(out, "{}", format!("# {line}").trim_end());
    }
    let _ = writeln!(out, "{SCAN_CSV_HEADER}");
    for p in &scan.points {
        let _ = writeln!(
            out,
            "{:.d$},{:.d$},{:.d$}",
            p.x_mm,
            p.y_mm,
            p.z_mm,
            d = CSV_DECIMALS
        );
    }
    out
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum PlyFormat {
    Ascii,
    BinaryLittleEndian,
}

/// The scalar types of PLY, by both their old and their sized names.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum PlyScalar {
    Int8,
    Uint8,
    Int16,
    Uint16,
    Int32,
    Uint32,
    Float32,
    Float64,
}

impl PlyScalar {
    fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => PlyScalar::Int8,
            "uchar" | "uint8" => PlyScalar::Uint8,
            "short" | "int16" => PlyScalar::Int16,
            "ushort" | "uint16" => PlyScalar::Uint16,
            "int" | "int32" => PlyScalar::Int32,
            "uint" | "uint32" => PlyScalar::Uint32,
            "float" | "float32" => PlyScalar::Float32,
            "double" | "float64" => PlyScalar::Float64,
            _ => return None,
        })
    }

    fn name(self) -> &'static str {
        match self {
            PlyScalar::Int8 => "char",
            PlyScalar::Uint8 => "uchar",
            PlyScalar::Int16 => "short",
            PlyScalar::Uint16 => "ushort",
            PlyScalar::Int32 => "int",
            PlyScalar::Uint32 => "uint",
            PlyScalar::Float32 => "float",
            PlyScalar::Float64 => "double",
        }
    }

    fn size_bytes(self) -> usize {
        match self {
            PlyScalar::Int8 | PlyScalar::Uint8 => 1,
            PlyScalar::Int16 | PlyScalar::Uint16 => 2,
            PlyScalar::Int32 | PlyScalar::Uint32 | PlyScalar::Float32 => 4,
            PlyScalar::Float64 => 8,
        }
    }

    fn is_float(self) -> bool {
        matches!(self, PlyScalar::Float32 | PlyScalar::Float64)
    }

    /// The value of `bytes` (little endian); `None` unless it holds exactly one value.
    fn read_le(self, bytes: &[u8]) -> Option<f64> {
        Some(match self {
            PlyScalar::Int8 => f64::from(i8::from_le_bytes(bytes.try_into().ok()?)),
            PlyScalar::Uint8 => f64::from(u8::from_le_bytes(bytes.try_into().ok()?)),
            PlyScalar::Int16 => f64::from(i16::from_le_bytes(bytes.try_into().ok()?)),
            PlyScalar::Uint16 => f64::from(u16::from_le_bytes(bytes.try_into().ok()?)),
            PlyScalar::Int32 => f64::from(i32::from_le_bytes(bytes.try_into().ok()?)),
            PlyScalar::Uint32 => f64::from(u32::from_le_bytes(bytes.try_into().ok()?)),
            PlyScalar::Float32 => f64::from(f32::from_le_bytes(bytes.try_into().ok()?)),
            PlyScalar::Float64 => f64::from_le_bytes(bytes.try_into().ok()?),
        })
    }

    /// The value of an ASCII token: integers for the integer types, any number for the floats.
    fn parse_text(self, text: &str) -> Option<f64> {
        if self.is_float() {
            text.parse::<f64>().ok()
        } else {
            // Every PLY integer (at most 32 bits) fits an i64 and converts to f64 exactly.
            text.parse::<i64>().ok().map(|v| v as f64)
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum PlyPropertyKind {
    Scalar(PlyScalar),
    List { count: PlyScalar, item: PlyScalar },
}

impl PlyPropertyKind {
    fn describe(self) -> String {
        match self {
            PlyPropertyKind::Scalar(t) => t.name().to_string(),
            PlyPropertyKind::List { count, item } => {
                format!("a list of {} (counted by {})", item.name(), count.name())
            }
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
struct PlyProperty {
    name: String,
    kind: PlyPropertyKind,
}

#[derive(Clone, Debug, PartialEq)]
struct PlyElement {
    name: String,
    count: usize,
    properties: Vec<PlyProperty>,
}

#[derive(Clone, Debug, PartialEq)]
struct PlyHeader {
    format: PlyFormat,
    elements: Vec<PlyElement>,
    /// Where the body starts in the file, bytes.
    body_start: usize,
    /// Lines of the header, `end_header` included.
    lines: usize,
}

/// The name of the element holding the points.
const PLY_VERTEX: &str = "vertex";

/// Reads a PLY point cloud: the `x`, `y`, `z` properties (float or double, mm) of every row of the
/// `vertex` element. Formats `ascii 1.0` and `binary_little_endian 1.0`.
pub fn parse_scan_ply(bytes: &[u8]) -> Result<Scan, ScanError> {
    let header = parse_ply_header(bytes)?;
    let layout = VertexLayout::of(&header.elements)?;
    let body = bytes.get(header.body_start..).unwrap_or_default();
    let points = match header.format {
        PlyFormat::Ascii => {
            let text = std::str::from_utf8(body).map_err(|e| ScanError::PlyBodyNotText {
                line: header.lines + 1 + count_newlines(body.get(..e.valid_up_to())),
            })?;
            let mut reader = AsciiBody {
                rest: text,
                line: header.lines + 1,
                last_line: header.lines + 1,
            };
            let points = read_ply_body(&mut reader, &header.elements, &layout)?;
            reader.finish()?;
            points
        }
        PlyFormat::BinaryLittleEndian => {
            let mut reader = BinaryBody { rest: body };
            let points = read_ply_body(&mut reader, &header.elements, &layout)?;
            reader.finish()?;
            points
        }
    };
    if points.is_empty() {
        return Err(ScanError::Empty);
    }
    Ok(Scan { points })
}

fn count_newlines(bytes: Option<&[u8]>) -> usize {
    bytes
        .unwrap_or_default()
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
}

/// The next line of `bytes` from `offset` (without its `\n` or `\r\n`) and the offset after it.
fn next_line(bytes: &[u8], offset: usize) -> Option<(&[u8], usize)> {
    let rest = bytes.get(offset..).filter(|r| !r.is_empty())?;
    let (line, next) = match rest.iter().position(|&b| b == b'\n') {
        Some(end) => (rest.get(..end).unwrap_or_default(), offset + end + 1),
        None => (rest, bytes.len()),
    };
    Some((line.strip_suffix(b"\r").unwrap_or(line), next))
}

fn parse_ply_header(bytes: &[u8]) -> Result<PlyHeader, ScanError> {
    let Some((first, mut offset)) = next_line(bytes, 0) else {
        return Err(ScanError::PlyMagic);
    };
    if first.trim_ascii() != b"ply" {
        return Err(ScanError::PlyMagic);
    }
    let mut line = 1;
    let mut format = None;
    let mut elements: Vec<PlyElement> = Vec::new();
    loop {
        let Some((raw, next)) = next_line(bytes, offset) else {
            return Err(ScanError::PlyNoEndHeader);
        };
        offset = next;
        line += 1;
        let text = std::str::from_utf8(raw).map_err(|_| ScanError::PlyHeaderNotText { line })?;
        let words: Vec<&str> = text.split_ascii_whitespace().collect();
        match words.first().copied() {
            None | Some("comment" | "obj_info") => {}
            Some("format") => {
                if format.is_some() {
                    return Err(ScanError::PlyDuplicate {
                        line,
                        what: "line",
                        name: "format".to_string(),
                    });
                }
                format = Some(parse_ply_format(line, &words)?);
            }
            Some("element") => {
                let element = parse_ply_element(line, &words)?;
                if elements.iter().any(|e| e.name == element.name) {
                    return Err(ScanError::PlyDuplicate {
                        line,
                        what: "element",
                        name: element.name,
                    });
                }
                elements.push(element);
            }
            Some("property") => {
                let property = parse_ply_property(line, &words)?;
                let element = elements
                    .last_mut()
                    .ok_or(ScanError::PlyPropertyOutsideElement { line })?;
                if element.properties.iter().any(|p| p.name == property.name) {
                    return Err(ScanError::PlyDuplicate {
                        line,
                        what: "property",
                        name: property.name,
                    });
                }
                element.properties.push(property);
            }
            Some("end_header") => break,
            Some(keyword) => {
                return Err(ScanError::PlyKeyword {
                    line,
                    keyword: keyword.to_string(),
                });
            }
        }
    }
    Ok(PlyHeader {
        format: format.ok_or(ScanError::PlyNoFormat)?,
        elements,
        body_start: offset,
        lines: line,
    })
}

fn parse_ply_format(line: usize, words: &[&str]) -> Result<PlyFormat, ScanError> {
    let unsupported = || ScanError::PlyFormat {
        line,
        found: words.get(1..).unwrap_or_default().join(" "),
    };
    let [_, format, "1.0"] = words else {
        return Err(unsupported());
    };
    match *format {
        "ascii" => Ok(PlyFormat::Ascii),
        "binary_little_endian" => Ok(PlyFormat::BinaryLittleEndian),
        _ => Err(unsupported()),
    }
}

fn parse_ply_element(line: usize, words: &[&str]) -> Result<PlyElement, ScanError> {
    let bad = || ScanError::PlyHeaderLine {
        line,
        found: words.join(" "),
        expected: "element <name> <count>",
    };
    let [_, name, count] = words else {
        return Err(bad());
    };
    Ok(PlyElement {
        name: (*name).to_string(),
        count: count.parse::<usize>().map_err(|_| bad())?,
        properties: Vec::new(),
    })
}

fn parse_ply_property(line: usize, words: &[&str]) -> Result<PlyProperty, ScanError> {
    let scalar = |name: &str| {
        PlyScalar::parse(name).ok_or_else(|| ScanError::PlyType {
            line,
            found: name.to_string(),
        })
    };
    match words {
        [_, "list", count, item, name] => {
            let count_type = scalar(count)?;
            if count_type.is_float() {
                return Err(ScanError::PlyListCountType {
                    line,
                    found: (*count).to_string(),
                });
            }
            Ok(PlyProperty {
                name: (*name).to_string(),
                kind: PlyPropertyKind::List {
                    count: count_type,
                    item: scalar(item)?,
                },
            })
        }
        [_, type_name, name] if *type_name != "list" => Ok(PlyProperty {
            name: (*name).to_string(),
            kind: PlyPropertyKind::Scalar(scalar(type_name)?),
        }),
        _ => Err(ScanError::PlyHeaderLine {
            line,
            found: words.join(" "),
            expected: "property <type> <name> or property list <count type> <item type> <name>",
        }),
    }
}

/// Where the coordinates sit in a row of the vertex element.
struct VertexLayout {
    element: usize,
    /// The property index of x, y and z.
    axes: [usize; 3],
}

impl VertexLayout {
    fn of(elements: &[PlyElement]) -> Result<Self, ScanError> {
        let element = elements
            .iter()
            .position(|e| e.name == PLY_VERTEX)
            .ok_or(ScanError::PlyNoVertices)?;
        let properties = elements
            .get(element)
            .map(|e| e.properties.as_slice())
            .unwrap_or_default();
        let mut axes = [0; 3];
        for (slot, axis) in axes.iter_mut().zip(AXES) {
            let (index, property) = properties
                .iter()
                .enumerate()
                .find(|(_, p)| p.name == axis)
                .ok_or(ScanError::PlyMissingCoordinate { axis })?;
            if !matches!(property.kind, PlyPropertyKind::Scalar(t) if t.is_float()) {
                return Err(ScanError::PlyCoordinateType {
                    axis,
                    found: property.kind.describe(),
                });
            }
            *slot = index;
        }
        Ok(Self { element, axes })
    }
}

/// Where a value is being read, for errors.
struct PlyAt<'a> {
    element: &'a str,
    row: usize,
    property: &'a str,
}

impl PlyAt<'_> {
    fn truncated(&self) -> ScanError {
        ScanError::PlyTruncated {
            element: self.element.to_string(),
            row: self.row,
            property: self.property.to_string(),
        }
    }
}

/// A source of PLY body values: the ASCII tokens or the little-endian bytes.
trait PlyBody {
    fn scalar(&mut self, scalar: PlyScalar, at: &PlyAt<'_>) -> Result<f64, ScanError>;
    fn skip(&mut self, scalar: PlyScalar, count: usize, at: &PlyAt<'_>) -> Result<(), ScanError>;
    /// Fails when anything but whitespace follows the last element.
    fn finish(self) -> Result<(), ScanError>;
}

/// Reads every row of every element in order, keeping the vertices' coordinates. Each property
/// consumes at least one token or byte, so the loops end with the input whatever the counts say.
fn read_ply_body(
    body: &mut impl PlyBody,
    elements: &[PlyElement],
    layout: &VertexLayout,
) -> Result<Vec<YardPoint3>, ScanError> {
    let mut points = Vec::new();
    for (element_index, element) in elements.iter().enumerate() {
        if element.properties.is_empty() {
            continue;
        }
        let is_vertex = element_index == layout.element;
        for row in 0..element.count {
            let mut xyz = [0.0; 3];
            for (property_index, property) in element.properties.iter().enumerate() {
                let at = PlyAt {
                    element: &element.name,
                    row,
                    property: &property.name,
                };
                match property.kind {
                    PlyPropertyKind::Scalar(scalar) => {
                        let value = body.scalar(scalar, &at)?;
                        if is_vertex
                            && let Some(axis) =
                                layout.axes.iter().position(|&i| i == property_index)
                            && let Some(slot) = xyz.get_mut(axis)
                        {
                            *slot = value;
                        }
                    }
                    PlyPropertyKind::List { count, item } => {
                        let n = body.scalar(count, &at)?;
                        if n < 0.0 {
                            return Err(ScanError::PlyListCount {
                                element: element.name.clone(),
                                row,
                                property: property.name.clone(),
                                count: n,
                            });
                        }
                        // A whole number of at most 32 bits: exact in usize.
                        body.skip(item, n as usize, &at)?;
                    }
                }
            }
            if is_vertex {
                points.push(vertex_point(row, xyz)?);
            }
        }
    }
    Ok(points)
}

fn vertex_point(vertex: usize, xyz: [f64; 3]) -> Result<YardPoint3, ScanError> {
    if let Some((_, axis)) = xyz.iter().zip(AXES).find(|(v, _)| !v.is_finite()) {
        return Err(ScanError::PlyNonFinite { vertex, axis });
    }
    let [x_mm, y_mm, z_mm] = xyz;
    Ok(YardPoint3 { x_mm, y_mm, z_mm })
}

struct AsciiBody<'a> {
    rest: &'a str,
    /// The line `rest` starts on.
    line: usize,
    /// The line of the last token read.
    last_line: usize,
}

impl<'a> AsciiBody<'a> {
    fn token(&mut self) -> Option<&'a str> {
        let start = self.rest.find(|c: char| !c.is_ascii_whitespace())?;
        let (skipped, from) = self.rest.split_at(start);
        self.line += skipped.matches('\n').count();
        let end = from
            .find(|c: char| c.is_ascii_whitespace())
            .unwrap_or(from.len());
        let (token, rest) = from.split_at(end);
        self.rest = rest;
        self.last_line = self.line;
        Some(token)
    }
}

impl PlyBody for AsciiBody<'_> {
    fn scalar(&mut self, scalar: PlyScalar, at: &PlyAt<'_>) -> Result<f64, ScanError> {
        let token = self.token().ok_or_else(|| at.truncated())?;
        scalar.parse_text(token).ok_or_else(|| ScanError::PlyValue {
            line: self.last_line,
            text: token.to_string(),
            type_name: scalar.name(),
            element: at.element.to_string(),
            row: at.row,
            property: at.property.to_string(),
        })
    }

    fn skip(&mut self, scalar: PlyScalar, count: usize, at: &PlyAt<'_>) -> Result<(), ScanError> {
        for _ in 0..count {
            self.scalar(scalar, at)?;
        }
        Ok(())
    }

    fn finish(mut self) -> Result<(), ScanError> {
        match self.token() {
            None => Ok(()),
            Some(token) => Err(ScanError::PlyTrailingData {
                found: format!("line {}: \"{token}\"", self.last_line),
            }),
        }
    }
}

struct BinaryBody<'a> {
    rest: &'a [u8],
}

impl BinaryBody<'_> {
    fn take(&mut self, bytes: usize) -> Option<&[u8]> {
        if bytes > self.rest.len() {
            return None;
        }
        let (taken, rest) = self.rest.split_at(bytes);
        self.rest = rest;
        Some(taken)
    }
}

impl PlyBody for BinaryBody<'_> {
    fn scalar(&mut self, scalar: PlyScalar, at: &PlyAt<'_>) -> Result<f64, ScanError> {
        self.take(scalar.size_bytes())
            .and_then(|bytes| scalar.read_le(bytes))
            .ok_or_else(|| at.truncated())
    }

    fn skip(&mut self, scalar: PlyScalar, count: usize, at: &PlyAt<'_>) -> Result<(), ScanError> {
        count
            .checked_mul(scalar.size_bytes())
            .and_then(|bytes| self.take(bytes))
            .map(|_| ())
            .ok_or_else(|| at.truncated())
    }

    fn finish(self) -> Result<(), ScanError> {
        if self.rest.is_empty() {
            Ok(())
        } else {
            Err(ScanError::PlyTrailingData {
                found: format!("{} bytes", self.rest.len()),
            })
        }
    }
}

/// The fuzz target of the scan parsers: both must return, whatever the bytes. Returns whether
/// either accepted them.
pub fn fuzz_scan(data: &[u8]) -> bool {
    let csv = std::str::from_utf8(data).is_ok_and(|text| parse_scan_csv(text).is_ok());
    let ply = parse_scan_ply(data).is_ok();
    csv || ply
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::plan::scan::test_support::*;
    use crate::plan::scan::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    // ---- CSV ----------------------------------------------------------------------------------

    #[test]
    fn csv_reads_points_with_header_comments_and_blank_lines() {
        let text = "# a scan\n\nx_mm, y_mm, z_mm\n1,2,3\n  4.5 , -6e1 ,0 # picked twice\n\n";
        let scan = parse_scan_csv(text).unwrap();
        assert_eq!(
            scan.points,
            vec![
                YardPoint3 {
                    x_mm: 1.0,
                    y_mm: 2.0,
                    z_mm: 3.0
                },
                YardPoint3 {
                    x_mm: 4.5,
                    y_mm: -60.0,
                    z_mm: 0.0
                },
            ]
        );
        // Without a header, and with CRLF line ends.
        assert_eq!(
            parse_scan_csv("1,2,3\r\n4.5,-60,0\r\n").unwrap(),
            scan,
            "headerless"
        );
    }

    #[test]
    fn csv_errors_name_the_line_and_the_problem() {
        let cases: [(&str, ScanError); 6] = [
            (
                "x,y,z\n1,2,3\n1,2\n",
                ScanError::CsvColumns { line: 3, found: 2 },
            ),
            (
                "# c\n1,2,3\n4,five,6\n",
                ScanError::CsvNumber {
                    line: 3,
                    column: 2,
                    axis: "y",
                    text: "five".to_string(),
                },
            ),
            (
                "1,2,NaN\n",
                ScanError::CsvNumber {
                    line: 1,
                    column: 3,
                    axis: "z",
                    text: "NaN".to_string(),
                },
            ),
            (
                "y,x,z\n1,2,3\n",
                ScanError::CsvHeader {
                    line: 1,
                    found: "y,x,z".to_string(),
                },
            ),
            // A header after the first point is a bad number, not a header.
            (
                "1,2,3\nx,y,z\n",
                ScanError::CsvNumber {
                    line: 2,
                    column: 1,
                    axis: "x",
                    text: "x".to_string(),
                },
            ),
            ("# nothing\nx,y,z\n", ScanError::Empty),
        ];
        for (text, expected) in cases {
            assert_eq!(parse_scan_csv(text), Err(expected), "{text:?}");
        }
        assert_eq!(
            ScanError::CsvNumber {
                line: 3,
                column: 2,
                axis: "y",
                text: "five".to_string()
            }
            .to_string(),
            "line 3, column 2 (y): \"five\" is not a finite number"
        );
    }

    #[test]
    fn csv_round_trips_to_the_micrometre() {
        let scan = synthetic_scan(&test_field(), TEST_FIELD_SCAN_OPTIONS);
        let back = parse_scan_csv(&scan_to_csv(&scan, "two\nlines")).unwrap();
        assert_eq!(back.points.len(), scan.points.len());
        for (a, b) in scan.points.iter().zip(&back.points) {
            assert!((a.x_mm - b.x_mm).abs() <= 5e-4 && (a.y_mm - b.y_mm).abs() <= 5e-4);
            assert!((a.z_mm - b.z_mm).abs() <= 5e-4);
        }
    }

    // ---- PLY ----------------------------------------------------------------------------------

    /// A camera element before the vertices, colour between the coordinates in the order z, x, y,
    /// and a face element with a list after them: all but the coordinates must be skipped.
    fn ply_header(format: &str, coordinate: &str, vertices: usize) -> String {
        format!(
            "ply\nformat {format} 1.0\ncomment made by the scan tests\nobj_info picked by hand\n\
             element camera 1\nproperty float view_px\nproperty list uchar int tags\n\
             element vertex {vertices}\nproperty {coordinate} z\nproperty uchar red\n\
             property {coordinate} x\nproperty {coordinate} y\nproperty ushort label\n\
             element face 2\nproperty list uchar int vertex_indices\nend_header\n"
        )
    }

    fn ply_ascii(scan: &Scan) -> Vec<u8> {
        let mut text = ply_header("ascii", "double", scan.points.len());
        text.push_str("640.5 2 7 -9\n");
        for (i, p) in scan.points.iter().enumerate() {
            let _ = writeln!(
                text,
                "{:.3} {} {:.3}\n  {:.3} {}",
                p.z_mm,
                i % 256,
                p.x_mm,
                p.y_mm,
                i % 65536
            );
        }
        text.push_str("3 0 1 2\n3 2 3 0\n");
        text.into_bytes()
    }

    fn ply_binary(scan: &Scan, single: bool) -> Vec<u8> {
        let coordinate = if single { "float" } else { "double" };
        let mut bytes =
            ply_header("binary_little_endian", coordinate, scan.points.len()).into_bytes();
        bytes.extend(640.5_f32.to_le_bytes());
        bytes.push(2);
        bytes.extend(7_i32.to_le_bytes());
        bytes.extend((-9_i32).to_le_bytes());
        let coordinate_bytes = |bytes: &mut Vec<u8>, v: f64| {
            if single {
                bytes.extend((v as f32).to_le_bytes());
            } else {
                bytes.extend(v.to_le_bytes());
            }
        };
        for (i, p) in scan.points.iter().enumerate() {
            coordinate_bytes(&mut bytes, p.z_mm);
            bytes.push(u8::try_from(i % 256).unwrap());
            coordinate_bytes(&mut bytes, p.x_mm);
            coordinate_bytes(&mut bytes, p.y_mm);
            bytes.extend(u16::try_from(i % 65536).unwrap().to_le_bytes());
        }
        for face in [[0_i32, 1, 2], [2, 3, 0]] {
            bytes.push(3);
            for v in face {
                bytes.extend(v.to_le_bytes());
            }
        }
        bytes
    }

    /// The shipped scan's first points, as read from the CSV.
    fn small_scan() -> Scan {
        let mut scan = parse_scan_csv(SHIPPED_SCAN).unwrap();
        scan.points.truncate(40);
        scan
    }

    #[test]
    fn ply_ascii_and_binary_read_the_same_points_as_the_csv() {
        let csv = small_scan();
        assert_eq!(parse_scan_ply(&ply_ascii(&csv)).unwrap(), csv, "ascii");
        assert_eq!(
            parse_scan_ply(&ply_binary(&csv, false)).unwrap(),
            csv,
            "binary double"
        );
        let single = parse_scan_ply(&ply_binary(&csv, true)).unwrap();
        assert_eq!(single.points.len(), csv.points.len());
        for (a, b) in single.points.iter().zip(&csv.points) {
            // float's 24-bit mantissa at up to 8 m: 0.5 µm.
            assert!((a.x_mm - b.x_mm).abs() < 1e-3 && (a.y_mm - b.y_mm).abs() < 1e-3);
            assert!((a.z_mm - b.z_mm).abs() < 1e-3);
        }
        // CRLF header lines as written on Windows.
        let crlf = String::from_utf8(ply_ascii(&csv))
            .unwrap()
            .replace('\n', "\r\n");
        assert_eq!(parse_scan_ply(crlf.as_bytes()).unwrap(), csv, "crlf");
    }

    #[test]
    fn ply_errors_are_specific() {
        let csv = small_scan();
        let ascii = String::from_utf8(ply_ascii(&csv)).unwrap();
        let binary = ply_binary(&csv, false);
        let cases: Vec<(Vec<u8>, ScanError)> = vec![
            (b"PLY\n".to_vec(), ScanError::PlyMagic),
            (Vec::new(), ScanError::PlyMagic),
            (
                ascii
                    .replace("ascii 1.0", "binary_big_endian 1.0")
                    .into_bytes(),
                ScanError::PlyFormat {
                    line: 2,
                    found: "binary_big_endian 1.0".to_string(),
                },
            ),
            (
                ascii.replace("double x", "double u").into_bytes(),
                ScanError::PlyMissingCoordinate { axis: "x" },
            ),
            (
                ascii.replace("double y", "int y").into_bytes(),
                ScanError::PlyCoordinateType {
                    axis: "y",
                    found: "int".to_string(),
                },
            ),
            (
                ascii
                    .replace("element vertex", "element point")
                    .into_bytes(),
                ScanError::PlyNoVertices,
            ),
            (
                ascii
                    .get(..ascii.find("end_header").unwrap())
                    .unwrap()
                    .into(),
                ScanError::PlyNoEndHeader,
            ),
            (
                ascii
                    .replace("property uchar red", "property colour red")
                    .into_bytes(),
                ScanError::PlyType {
                    line: 10,
                    found: "colour".to_string(),
                },
            ),
            (
                ascii.replace("obj_info", "material").into_bytes(),
                ScanError::PlyKeyword {
                    line: 4,
                    keyword: "material".to_string(),
                },
            ),
            (
                binary.get(..binary.len() - 1).unwrap().to_vec(),
                ScanError::PlyTruncated {
                    element: "face".to_string(),
                    row: 1,
                    property: "vertex_indices".to_string(),
                },
            ),
            (
                [binary.as_slice(), b"junk"].concat(),
                ScanError::PlyTrailingData {
                    found: "4 bytes".to_string(),
                },
            ),
        ];
        for (bytes, expected) in cases {
            assert_eq!(
                parse_scan_ply(&bytes),
                Err(expected),
                "{:?}",
                String::from_utf8_lossy(bytes.get(..60).unwrap_or(&bytes))
            );
        }
        // A bad value names its line: line 18 holds the first vertex's z, red and x.
        let mut lines: Vec<&str> = ascii.lines().collect();
        lines[17] = "1.0 red 2.0";
        let error = parse_scan_ply(lines.join("\n").as_bytes()).unwrap_err();
        assert_eq!(
            error.to_string(),
            "line 18: \"red\" is not a valid uchar (element \"vertex\" row 0, property \"red\")"
        );
    }

    #[test]
    fn scan_parsers_reject_every_truncation_and_survive_corruption() {
        let csv = small_scan();
        let ascii = ply_ascii(&csv);
        let binary = ply_binary(&csv, false);
        assert!(fuzz_scan(&ascii) && fuzz_scan(&binary) && fuzz_scan(SHIPPED_SCAN.as_bytes()));
        // The body must be complete: every proper prefix of the binary file is refused.
        for end in 0..binary.len() {
            assert!(parse_scan_ply(binary.get(..end).unwrap()).is_err(), "{end}");
        }
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for input in [&ascii, &binary] {
            for _ in 0..2000 {
                let mut corrupted = input.clone();
                for _ in 0..4 {
                    let at = rng.random_range(0..corrupted.len());
                    corrupted[at] = rng.random::<u8>();
                }
                let _ = fuzz_scan(&corrupted);
            }
        }
        // Counts far beyond the data end with an error, not a hang or an allocation.
        let huge = "ply\nformat binary_little_endian 1.0\nelement vertex 18446744073709551615\n\
                    property double x\nproperty double y\nproperty double z\n\
                    property list uint uchar n\nend_header\n";
        let mut bytes = huge.as_bytes().to_vec();
        bytes.extend([0_u8; 24]);
        bytes.extend(u32::MAX.to_le_bytes());
        assert!(matches!(
            parse_scan_ply(&bytes),
            Err(ScanError::PlyTruncated { row: 0, .. })
        ));
    }
}
