//! OpenCV's FileStorage YAML for one camera: a sans-IO parser for the subset OpenCV writes (block
//! and flow mappings and sequences, block scalars, `!!opencv-matrix` nodes), the mapping of
//! `camera_matrix` and `distortion_coefficients` onto a camera model, and the writer that formats
//! numbers as OpenCV does.

use std::fmt::Write as _;

use super::{
    CalibrationFileError, CalibrationProblem, IntrinsicsField, MAX_YAML_DEPTH,
    NO_DISTORTION_COEFFICIENTS, OPENCV_DEPTHS, OPENCV_INTEGRAL_LIMIT, OPENCV_MATRIX_TAG,
    OPENCV_YAML_HEADER, OpenCvCalibration, OpenCvLens, YAML_DATA_CONTINUATION,
    YAML_DATA_LINE_WIDTH, check_intrinsics,
};
use crate::source::{BadValue, FileError, FirstLines};
use crate::vision::camera::{CameraModel, Distortion, DistortionModel, Intrinsics};

// ---------------------------------------------------------------------------------------------
// OpenCV FileStorage YAML: a sans-IO parser for the subset OpenCV writes.

/// One non-blank line of the document, comment stripped.
#[derive(Clone, Copy, Debug)]
pub(super) struct YamlLine<'a> {
    /// 1-based.
    pub(super) number: usize,
    /// Leading spaces.
    pub(super) indent: usize,
    /// The line after its indentation, not empty.
    pub(super) text: &'a str,
}

#[derive(Clone, Debug, PartialEq)]
pub(super) struct YamlNode {
    /// 1-based line where the node starts.
    pub(super) line: usize,
    /// E.g. `!!opencv-matrix`.
    pub(super) tag: Option<String>,
    pub(super) value: YamlValue,
}

#[derive(Clone, Debug, PartialEq)]
pub(super) enum YamlValue {
    Null,
    /// A scalar's text; `quoted` for quoted and block scalars, which are strings.
    Scalar {
        text: String,
        quoted: bool,
    },
    Seq(Vec<YamlNode>),
    Map(Vec<YamlEntry>),
}

#[derive(Clone, Debug, PartialEq)]
pub(super) struct YamlEntry {
    pub(super) key: String,
    pub(super) line: usize,
    pub(super) node: YamlNode,
}

impl YamlValue {
    /// What the value is, for messages.
    pub(super) fn describe(&self) -> String {
        match self {
            Self::Null => "nothing".to_owned(),
            Self::Scalar {
                text,
                quoted: false,
            } => text.clone(),
            Self::Scalar { text, quoted: true } => format!("{text:?}"),
            Self::Seq(_) => "a sequence".to_owned(),
            Self::Map(_) => "a mapping".to_owned(),
        }
    }
}

pub(super) fn yaml_error(
    file: &str,
    line: usize,
    element: &str,
    problem: CalibrationProblem,
) -> CalibrationFileError {
    FileError {
        file: file.to_owned(),
        line,
        element: element.to_owned(),
        problem,
    }
}

/// `line` up to a comment (`#` at the start or after white space, outside quotes), trimmed at
/// the end.
pub(super) fn strip_comment(line: &str) -> &str {
    let mut quote: Option<char> = None;
    let mut escaped = false;
    let mut previous: Option<char> = None;
    let mut previous_significant: Option<char> = None;
    let mut chars = line.char_indices().peekable();
    while let Some((index, c)) = chars.next() {
        match quote {
            Some('"') => {
                if escaped {
                    escaped = false;
                } else if c == '\\' {
                    escaped = true;
                } else if c == '"' {
                    quote = None;
                }
            }
            Some(_) => {
                if c == '\'' {
                    if chars.peek().map(|&(_, next)| next) == Some('\'') {
                        chars.next();
                    } else {
                        quote = None;
                    }
                }
            }
            None => {
                if c == '#' && previous.is_none_or(char::is_whitespace) {
                    return line[..index].trim_end();
                }
                // A quote opens a string only where a value can start.
                if (c == '"' || c == '\'')
                    && matches!(
                        previous_significant,
                        None | Some(':' | '-' | '[' | '{' | ',' | '?')
                    )
                {
                    quote = Some(c);
                }
            }
        }
        previous = Some(c);
        if !c.is_whitespace() {
            previous_significant = Some(c);
        }
    }
    line.trim_end()
}

pub(super) fn is_seq_item(text: &str) -> bool {
    text == "-" || text.starts_with("- ") || text.starts_with("-\t")
}

/// `key: rest` of a block mapping line (plain keys only).
pub(super) fn split_key(text: &str) -> Option<(&str, &str)> {
    if is_seq_item(text)
        || text.starts_with([
            '[', '{', '"', '\'', '!', '&', '*', '|', '>', '#', '%', '@', '`', ':',
        ])
    {
        return None;
    }
    let bytes = text.as_bytes();
    for (index, &b) in bytes.iter().enumerate() {
        let separates = bytes
            .get(index + 1)
            .is_none_or(|&next| next == b' ' || next == b'\t');
        if b == b':' && separates {
            let key = text[..index].trim_end();
            return (!key.is_empty()).then(|| (key, text[index + 1..].trim_start()));
        }
    }
    None
}

/// A leading tag (`!!opencv-matrix`) and the text after it.
pub(super) fn split_tag(text: &str) -> (Option<String>, &str) {
    if !text.starts_with('!') {
        return (None, text);
    }
    let end = text.find([' ', '\t']).unwrap_or(text.len());
    (Some(text[..end].to_owned()), text[end..].trim_start())
}

/// Where a plain scalar inside a flow collection ends.
pub(super) fn flow_plain_end(text: &str) -> usize {
    let bytes = text.as_bytes();
    for (index, &b) in bytes.iter().enumerate() {
        match b {
            b',' | b'[' | b']' | b'{' | b'}' => return index,
            b':' if bytes
                .get(index + 1)
                .is_none_or(|n| matches!(n, b' ' | b'\t' | b',' | b']' | b'}')) =>
            {
                return index;
            }
            _ => {}
        }
    }
    text.len()
}

/// A quoted scalar at the start of `text`: its value and the text after it.
pub(super) fn quoted(text: &str) -> Result<(String, &str), &'static str> {
    const UNTERMINATED: &str = "a quoted string that is not closed on its line";
    let mut chars = text.char_indices();
    let Some((_, quote)) = chars.next() else {
        return Err(UNTERMINATED);
    };
    let mut out = String::new();
    if quote == '\'' {
        while let Some((index, c)) = chars.next() {
            if c != '\'' {
                out.push(c);
            } else if text[index + 1..].starts_with('\'') {
                chars.next();
                out.push('\'');
            } else {
                return Ok((out, &text[index + 1..]));
            }
        }
        return Err(UNTERMINATED);
    }
    while let Some((index, c)) = chars.next() {
        match c {
            '"' => return Ok((out, &text[index + 1..])),
            '\\' => {
                let Some((_, escape)) = chars.next() else {
                    break;
                };
                let digits = match escape {
                    'x' => 2,
                    'u' => 4,
                    'U' => 8,
                    _ => 0,
                };
                let unescaped = if digits > 0 {
                    let mut code = 0_u32;
                    for _ in 0..digits {
                        let digit = chars
                            .next()
                            .and_then(|(_, d)| d.to_digit(16))
                            .ok_or("a bad hexadecimal escape in a string")?;
                        code = code * 16 + digit;
                    }
                    char::from_u32(code).ok_or("an escape that is not a character")?
                } else {
                    match escape {
                        'n' => '\n',
                        't' | '\t' => '\t',
                        'r' => '\r',
                        '0' => '\0',
                        'a' => '\u{7}',
                        'b' => '\u{8}',
                        'e' => '\u{1b}',
                        'f' => '\u{c}',
                        'v' => '\u{b}',
                        '\\' | '"' | '/' | ' ' => escape,
                        _ => return Err("an unknown escape in a string"),
                    }
                };
                out.push(unescaped);
            }
            c => out.push(c),
        }
    }
    Err(UNTERMINATED)
}

/// The document's lines, directives and the `---` marker dropped, ending at `...`.
pub(super) fn yaml_lines<'a>(
    file: &str,
    text: &'a str,
) -> Result<Vec<YamlLine<'a>>, CalibrationFileError> {
    let syntax = |line: usize, message: &str| {
        yaml_error(
            file,
            line,
            "",
            CalibrationProblem::YamlSyntax {
                message: message.to_owned(),
            },
        )
    };
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut lines = Vec::new();
    let mut in_document = false;
    for (index, raw) in text.lines().enumerate() {
        let number = index + 1;
        let content = strip_comment(raw);
        let body = content.trim_start_matches(' ');
        if body.is_empty() {
            continue;
        }
        if body.starts_with('\t') {
            return Err(syntax(
                number,
                "a tab in the indentation (YAML indents with spaces)",
            ));
        }
        let indent = content.len() - body.len();
        if indent == 0 {
            if body.starts_with('%') {
                if in_document {
                    return Err(syntax(number, "a directive inside the document"));
                }
                continue;
            }
            if body == "---" {
                if in_document {
                    return Err(syntax(number, "a second document (one is read)"));
                }
                in_document = true;
                continue;
            }
            if body == "..." {
                break;
            }
        }
        in_document = true;
        lines.push(YamlLine {
            number,
            indent,
            text: body,
        });
    }
    Ok(lines)
}

/// The remaining text of the flow collection being read, and its line.
pub(super) struct FlowCursor<'a> {
    pub(super) text: &'a str,
    pub(super) line: usize,
}

/// A recursive-descent parser over the document's lines.
pub(super) struct YamlParser<'a> {
    pub(super) file: &'a str,
    pub(super) lines: Vec<YamlLine<'a>>,
    /// The next line to read.
    pub(super) next: usize,
}

impl<'a> YamlParser<'a> {
    pub(super) fn error(&self, line: usize, message: &str) -> CalibrationFileError {
        yaml_error(
            self.file,
            line,
            "",
            CalibrationProblem::YamlSyntax {
                message: message.to_owned(),
            },
        )
    }

    pub(super) fn check_depth(
        &self,
        depth: usize,
        line: usize,
    ) -> Result<(), CalibrationFileError> {
        if depth > MAX_YAML_DEPTH {
            return Err(yaml_error(
                self.file,
                line,
                "",
                CalibrationProblem::TooDeep {
                    max_depth: MAX_YAML_DEPTH,
                },
            ));
        }
        Ok(())
    }

    /// The top-level mapping.
    pub(super) fn document(mut self) -> Result<Vec<YamlEntry>, CalibrationFileError> {
        let Some(&first) = self.lines.first() else {
            return Ok(Vec::new());
        };
        if split_key(first.text).is_none() {
            return Err(self.error(
                first.number,
                "the document must be a mapping of keys to values",
            ));
        }
        let entries = self.block_map(first.indent, 0)?;
        match self.lines.get(self.next) {
            Some(line) => Err(self.error(line.number, "unexpected indentation")),
            None => Ok(entries),
        }
    }

    pub(super) fn block_map(
        &mut self,
        indent: usize,
        depth: usize,
    ) -> Result<Vec<YamlEntry>, CalibrationFileError> {
        let mut entries = Vec::new();
        while let Some(&line) = self.lines.get(self.next) {
            if line.indent < indent {
                break;
            }
            self.check_depth(depth, line.number)?;
            if line.indent > indent {
                return Err(self.error(line.number, "unexpected indentation"));
            }
            let Some((key, rest)) = split_key(line.text) else {
                return Err(self.error(line.number, "expected `key: value`"));
            };
            self.next += 1;
            let node = self.value(rest, line.number, indent, true, depth + 1)?;
            entries.push(YamlEntry {
                key: key.to_owned(),
                line: line.number,
                node,
            });
        }
        Ok(entries)
    }

    pub(super) fn block_seq(
        &mut self,
        indent: usize,
        depth: usize,
    ) -> Result<Vec<YamlNode>, CalibrationFileError> {
        let mut items = Vec::new();
        while let Some(&line) = self.lines.get(self.next) {
            if line.indent < indent || (line.indent == indent && !is_seq_item(line.text)) {
                break;
            }
            self.check_depth(depth, line.number)?;
            if line.indent > indent {
                return Err(self.error(line.number, "unexpected indentation"));
            }
            let rest = line.text[1..].trim_start();
            if is_seq_item(rest) || split_key(rest).is_some() {
                // `- key: value` or `- - item`: the rest of the line opens a block at its column.
                let inner_indent = indent + (line.text.len() - rest.len());
                if let Some(slot) = self.lines.get_mut(self.next) {
                    *slot = YamlLine {
                        number: line.number,
                        indent: inner_indent,
                        text: rest,
                    };
                }
                let value = if is_seq_item(rest) {
                    YamlValue::Seq(self.block_seq(inner_indent, depth + 1)?)
                } else {
                    YamlValue::Map(self.block_map(inner_indent, depth + 1)?)
                };
                items.push(YamlNode {
                    line: line.number,
                    tag: None,
                    value,
                });
            } else {
                self.next += 1;
                items.push(self.value(rest, line.number, indent, false, depth + 1)?);
            }
        }
        Ok(items)
    }

    /// The value after `key:` (`in_map`) or `- ` on line `number`, whose parent block lies at
    /// `indent`.
    pub(super) fn value(
        &mut self,
        rest: &'a str,
        number: usize,
        indent: usize,
        in_map: bool,
        depth: usize,
    ) -> Result<YamlNode, CalibrationFileError> {
        self.check_depth(depth, number)?;
        let (tag, rest) = split_tag(rest);
        let value = if rest.is_empty() {
            match self.lines.get(self.next).copied() {
                Some(next) if next.indent > indent => {
                    if is_seq_item(next.text) {
                        YamlValue::Seq(self.block_seq(next.indent, depth + 1)?)
                    } else if split_key(next.text).is_some() {
                        YamlValue::Map(self.block_map(next.indent, depth + 1)?)
                    } else {
                        // The value itself starts on the next line.
                        self.next += 1;
                        self.value(next.text, next.number, indent, false, depth + 1)?
                            .value
                    }
                }
                Some(next) if in_map && next.indent == indent && is_seq_item(next.text) => {
                    YamlValue::Seq(self.block_seq(indent, depth + 1)?)
                }
                _ => YamlValue::Null,
            }
        } else if rest.starts_with(['[', '{']) {
            let mut cursor = FlowCursor {
                text: rest,
                line: number,
            };
            let node = self.flow_node(&mut cursor, depth + 1)?;
            if !cursor.text.trim().is_empty() {
                return Err(self.error(cursor.line, "unexpected text after a flow collection"));
            }
            node.value
        } else if rest.starts_with(['"', '\'']) {
            let (text, after) = quoted(rest).map_err(|message| self.error(number, message))?;
            if !after.trim().is_empty() {
                return Err(self.error(number, "unexpected text after a quoted string"));
            }
            YamlValue::Scalar { text, quoted: true }
        } else if rest.starts_with(['|', '>']) {
            YamlValue::Scalar {
                text: self.block_scalar(indent),
                quoted: true,
            }
        } else {
            YamlValue::Scalar {
                text: rest.to_owned(),
                quoted: false,
            }
        };
        Ok(YamlNode {
            line: number,
            tag,
            value,
        })
    }

    /// The lines of a literal or folded block scalar (`|`, `>`), joined by new lines.
    pub(super) fn block_scalar(&mut self, indent: usize) -> String {
        let mut lines = Vec::new();
        while let Some(line) = self.lines.get(self.next).filter(|l| l.indent > indent) {
            lines.push(line.text);
            self.next += 1;
        }
        lines.join("\n")
    }

    /// Skips white space, continuing on the next lines; `false` at the end of the document.
    pub(super) fn flow_space(&mut self, cursor: &mut FlowCursor<'a>) -> bool {
        loop {
            cursor.text = cursor.text.trim_start();
            if !cursor.text.is_empty() {
                return true;
            }
            let Some(&next) = self.lines.get(self.next) else {
                return false;
            };
            self.next += 1;
            *cursor = FlowCursor {
                text: next.text,
                line: next.number,
            };
        }
    }

    pub(super) fn flow_node(
        &mut self,
        cursor: &mut FlowCursor<'a>,
        depth: usize,
    ) -> Result<YamlNode, CalibrationFileError> {
        const END: &str = "the document ends inside a flow collection";
        self.check_depth(depth, cursor.line)?;
        if !self.flow_space(cursor) {
            return Err(self.error(cursor.line, END));
        }
        let line = cursor.line;
        let mut tag = None;
        if cursor.text.starts_with('!') {
            let end = cursor
                .text
                .find([' ', '\t', ',', ']', '}'])
                .unwrap_or(cursor.text.len());
            tag = Some(cursor.text[..end].to_owned());
            cursor.text = &cursor.text[end..];
            if !self.flow_space(cursor) {
                return Err(self.error(cursor.line, END));
            }
        }
        let value = if let Some(after) = cursor.text.strip_prefix('[') {
            cursor.text = after;
            YamlValue::Seq(self.flow_seq(cursor, line, depth)?)
        } else if let Some(after) = cursor.text.strip_prefix('{') {
            cursor.text = after;
            YamlValue::Map(self.flow_map(cursor, line, depth)?)
        } else if cursor.text.starts_with(['"', '\'']) {
            let (text, after) =
                quoted(cursor.text).map_err(|message| self.error(cursor.line, message))?;
            cursor.text = after;
            YamlValue::Scalar { text, quoted: true }
        } else {
            let end = flow_plain_end(cursor.text);
            let text = cursor.text[..end].trim_end();
            if text.is_empty() {
                return Err(self.error(line, "expected a value"));
            }
            cursor.text = &cursor.text[end..];
            YamlValue::Scalar {
                text: text.to_owned(),
                quoted: false,
            }
        };
        Ok(YamlNode { line, tag, value })
    }

    pub(super) fn flow_seq(
        &mut self,
        cursor: &mut FlowCursor<'a>,
        opened: usize,
        depth: usize,
    ) -> Result<Vec<YamlNode>, CalibrationFileError> {
        const UNCLOSED: &str = "a `[` that is not closed";
        let mut items = Vec::new();
        loop {
            if !self.flow_space(cursor) {
                return Err(self.error(opened, UNCLOSED));
            }
            if let Some(after) = cursor.text.strip_prefix(']') {
                cursor.text = after;
                return Ok(items);
            }
            items.push(self.flow_node(cursor, depth + 1)?);
            if !self.flow_space(cursor) {
                return Err(self.error(opened, UNCLOSED));
            }
            if let Some(after) = cursor.text.strip_prefix(',') {
                cursor.text = after;
            } else if let Some(after) = cursor.text.strip_prefix(']') {
                cursor.text = after;
                return Ok(items);
            } else {
                return Err(self.error(cursor.line, "expected `,` or `]`"));
            }
        }
    }

    pub(super) fn flow_map(
        &mut self,
        cursor: &mut FlowCursor<'a>,
        opened: usize,
        depth: usize,
    ) -> Result<Vec<YamlEntry>, CalibrationFileError> {
        const UNCLOSED: &str = "a `{` that is not closed";
        let mut entries = Vec::new();
        loop {
            if !self.flow_space(cursor) {
                return Err(self.error(opened, UNCLOSED));
            }
            if let Some(after) = cursor.text.strip_prefix('}') {
                cursor.text = after;
                return Ok(entries);
            }
            let line = cursor.line;
            let key = match self.flow_node(cursor, depth + 1)?.value {
                YamlValue::Scalar { text, .. } => text,
                _ => return Err(self.error(line, "a flow mapping's key must be a scalar")),
            };
            if !self.flow_space(cursor) {
                return Err(self.error(opened, UNCLOSED));
            }
            let mut node = YamlNode {
                line,
                tag: None,
                value: YamlValue::Null,
            };
            if let Some(after) = cursor.text.strip_prefix(':') {
                cursor.text = after;
                if !self.flow_space(cursor) {
                    return Err(self.error(opened, UNCLOSED));
                }
                if !cursor.text.starts_with([',', '}']) {
                    node = self.flow_node(cursor, depth + 1)?;
                }
            }
            entries.push(YamlEntry { key, line, node });
            if !self.flow_space(cursor) {
                return Err(self.error(opened, UNCLOSED));
            }
            if let Some(after) = cursor.text.strip_prefix(',') {
                cursor.text = after;
            } else if let Some(after) = cursor.text.strip_prefix('}') {
                cursor.text = after;
                return Ok(entries);
            } else {
                return Err(self.error(cursor.line, "expected `,` or `}`"));
            }
        }
    }
}

/// Parses the YAML subset into its top-level entries.
pub(super) fn parse_yaml(file: &str, text: &str) -> Result<Vec<YamlEntry>, CalibrationFileError> {
    YamlParser {
        file,
        lines: yaml_lines(file, text)?,
        next: 0,
    }
    .document()
}

// ---------------------------------------------------------------------------------------------
// OpenCV FileStorage YAML: reading a camera model from the parsed entries.

/// A YAML number as OpenCV writes it: decimal (`1.`, `.5`, `1e-3`, `-2.6e-01`) or `.Nan`,
/// `.Inf`, `-.Inf`.
pub(super) fn yaml_number(text: &str) -> Option<f64> {
    match text {
        ".nan" | ".NaN" | ".NAN" | ".Nan" => return Some(f64::NAN),
        ".inf" | ".Inf" | ".INF" | "+.inf" | "+.Inf" | "+.INF" => return Some(f64::INFINITY),
        "-.inf" | "-.Inf" | "-.INF" => return Some(f64::NEG_INFINITY),
        _ => {}
    }
    let decimal = text
        .bytes()
        .all(|b| b.is_ascii_digit() || b"+-.eE".contains(&b))
        && text.bytes().any(|b| b.is_ascii_digit());
    if !decimal {
        return None;
    }
    text.parse().ok()
}

/// Reads one document's entries, each located.
pub(super) struct YamlReader<'a> {
    pub(super) file: &'a str,
}

impl YamlReader<'_> {
    pub(super) fn fail(
        &self,
        line: usize,
        element: &str,
        problem: CalibrationProblem,
    ) -> CalibrationFileError {
        yaml_error(self.file, line, element, problem)
    }

    pub(super) fn unique_keys(
        &self,
        element: &str,
        entries: &[YamlEntry],
    ) -> Result<(), CalibrationFileError> {
        let mut first_lines = FirstLines::new("key");
        for entry in entries {
            first_lines
                .register(&entry.key, entry.line)
                .map_err(|d| self.fail(entry.line, element, d.into()))?;
        }
        Ok(())
    }

    pub(super) fn required<'e>(
        &self,
        entries: &'e [YamlEntry],
        key: &'static str,
        line: usize,
        element: &str,
    ) -> Result<&'e YamlEntry, CalibrationFileError> {
        find_entry(entries, key)
            .ok_or_else(|| self.fail(line, element, CalibrationProblem::MissingKey { key }))
    }

    /// The entry `key`, or `alias` (with the name it has); both is an error.
    pub(super) fn aliased<'e>(
        &self,
        entries: &'e [YamlEntry],
        key: &'static str,
        alias: &'static str,
    ) -> Result<(&'static str, &'e YamlEntry), CalibrationFileError> {
        match (find_entry(entries, key), find_entry(entries, alias)) {
            (Some(entry), None) => Ok((key, entry)),
            (None, Some(entry)) => Ok((alias, entry)),
            (Some(_), Some(entry)) => Err(self.fail(
                entry.line,
                alias,
                CalibrationProblem::AliasConflict { key, alias },
            )),
            (None, None) => Err(self.fail(1, "", CalibrationProblem::MissingKey { key })),
        }
    }

    pub(super) fn unsigned(
        &self,
        element: &str,
        key: &'static str,
        node: &YamlNode,
    ) -> Result<u32, CalibrationFileError> {
        match &node.value {
            YamlValue::Scalar {
                text,
                quoted: false,
            } if text.bytes().all(|b| b.is_ascii_digit()) => text.parse().ok(),
            _ => None,
        }
        .ok_or_else(|| {
            self.fail(
                node.line,
                element,
                CalibrationProblem::NotAnInteger {
                    key,
                    found: node.value.describe(),
                },
            )
        })
    }

    pub(super) fn number(
        &self,
        element: &str,
        key: &'static str,
        node: &YamlNode,
    ) -> Result<f64, CalibrationFileError> {
        match &node.value {
            YamlValue::Scalar {
                text,
                quoted: false,
            } => yaml_number(text),
            _ => None,
        }
        .ok_or_else(|| {
            self.fail(
                node.line,
                element,
                CalibrationProblem::NotANumber {
                    key,
                    found: node.value.describe(),
                },
            )
        })
    }

    pub(super) fn text<'n>(
        &self,
        element: &str,
        key: &'static str,
        node: &'n YamlNode,
    ) -> Result<&'n str, CalibrationFileError> {
        match &node.value {
            YamlValue::Scalar { text, .. } => Ok(text),
            other => Err(self.fail(
                node.line,
                element,
                CalibrationProblem::YamlSyntax {
                    message: format!("{key} is {}, expected text", other.describe()),
                },
            )),
        }
    }

    /// A positive image dimension.
    pub(super) fn dimension(
        &self,
        entry: &YamlEntry,
        key: &'static str,
    ) -> Result<u32, CalibrationFileError> {
        let value = self.unsigned("", key, &entry.node)?;
        super::range::image_side_px(key, f64::from(value))
            .map_err(|e| self.fail(entry.node.line, "", e.into()))?;
        Ok(value)
    }

    /// An `!!opencv-matrix` of finite numbers.
    pub(super) fn matrix(
        &self,
        key: &'static str,
        entry: &YamlEntry,
    ) -> Result<YamlMatrix, CalibrationFileError> {
        let not_a_matrix = || self.fail(entry.line, key, CalibrationProblem::NotAMatrix { key });
        if entry.node.tag.as_deref() != Some(OPENCV_MATRIX_TAG) {
            return Err(not_a_matrix());
        }
        let YamlValue::Map(fields) = &entry.node.value else {
            return Err(not_a_matrix());
        };
        self.unique_keys(key, fields)?;
        let rows_entry = self.required(fields, "rows", entry.line, key)?;
        let rows = self.unsigned(key, "rows", &rows_entry.node)?;
        let cols_entry = self.required(fields, "cols", entry.line, key)?;
        let cols = self.unsigned(key, "cols", &cols_entry.node)?;
        let dt_entry = self.required(fields, "dt", entry.line, key)?;
        let dt = self.text(key, "dt", &dt_entry.node)?;
        if !(dt.len() == 1 && OPENCV_DEPTHS.contains(dt)) {
            return Err(self.fail(
                dt_entry.node.line,
                key,
                CalibrationProblem::UnsupportedMatrixType { dt: dt.to_owned() },
            ));
        }
        let data_entry = self.required(fields, "data", entry.line, key)?;
        let YamlValue::Seq(items) = &data_entry.node.value else {
            return Err(self.fail(
                data_entry.node.line,
                key,
                CalibrationProblem::YamlSyntax {
                    message: format!(
                        "data is {}, expected a sequence",
                        data_entry.node.value.describe()
                    ),
                },
            ));
        };
        let expected = u64::from(rows) * u64::from(cols);
        if items.len() as u64 != expected {
            return Err(self.fail(
                data_entry.node.line,
                key,
                CalibrationProblem::MatrixDataCount {
                    rows,
                    cols,
                    found: items.len(),
                },
            ));
        }
        let mut values = Vec::with_capacity(items.len());
        for item in items {
            let value = self.number(key, "data", item)?;
            BadValue::finite("data", value).map_err(|e| self.fail(item.line, key, e.into()))?;
            values.push((value, item.line));
        }
        Ok(YamlMatrix { rows, cols, values })
    }
}

pub(super) fn find_entry<'e>(entries: &'e [YamlEntry], key: &str) -> Option<&'e YamlEntry> {
    entries.iter().find(|e| e.key == key)
}

/// An OpenCV matrix read: its shape and its values, row-major, each with its line.
pub(super) struct YamlMatrix {
    pub(super) rows: u32,
    pub(super) cols: u32,
    pub(super) values: Vec<(f64, usize)>,
}

/// Reads OpenCV FileStorage YAML as written by OpenCV's calibration tools (the `calibration`
/// sample, `cv::FileStorage << "camera_matrix" << K`, OpenCV 4's `%YAML:1.0` and OpenCV 5's
/// `%YAML 1.2`). The distortion model comes from a `distortion_model` key when there is one (this
/// module's exports have it), else from the number of coefficients as [`OpenCvLens::Pinhole`].
///
/// Keys read: `image_width`, `image_height`, `camera_matrix` (or `K`), `distortion_coefficients`
/// (or `D`), optionally `avg_reprojection_error` and `distortion_model`. Every other key is parsed
/// and ignored.
///
/// The YAML read is the subset OpenCV writes: block mappings and sequences, tags, plain, quoted
/// and block scalars, flow sequences and mappings spanning lines, `#` comments, `%` directives
/// and `---`. Not read: anchors and aliases, multi-line plain or quoted scalars, complex keys,
/// several documents; a matrix's values are read as `f64` whatever its `dt`.
///
/// # Errors
///
/// A [`CalibrationFileError`] at the line at fault: YAML outside the subset, duplicate or missing
/// keys, a key that is not a matrix or a number, a matrix of the wrong shape or count or type, a
/// camera matrix with skew, focal lengths or principal point out of range, or a distortion vector
/// whose length fits no model (12 and 14 coefficients, the thin-prism and tilted models, are not
/// supported).
pub fn opencv_yaml_from_str(
    file: &str,
    text: &str,
) -> Result<OpenCvCalibration, CalibrationFileError> {
    read_opencv_yaml(file, text, None)
}

/// As [`opencv_yaml_from_str`], for a file written by the calibration `lens` names: with
/// [`OpenCvLens::Fisheye`] four coefficients are Kannala–Brandt.
///
/// # Errors
///
/// As [`opencv_yaml_from_str`], and [`CalibrationProblem::DistortionModelConflict`] when the
/// file's `distortion_model` is not of `lens`.
pub fn opencv_yaml_from_str_with_lens(
    file: &str,
    text: &str,
    lens: OpenCvLens,
) -> Result<OpenCvCalibration, CalibrationFileError> {
    read_opencv_yaml(file, text, Some(lens))
}

pub(super) fn read_opencv_yaml(
    file: &str,
    text: &str,
    lens: Option<OpenCvLens>,
) -> Result<OpenCvCalibration, CalibrationFileError> {
    let entries = parse_yaml(file, text)?;
    let reader = YamlReader { file };
    reader.unique_keys("", &entries)?;
    let width_px = reader.dimension(
        reader.required(&entries, "image_width", 1, "")?,
        "image_width",
    )?;
    let height_px = reader.dimension(
        reader.required(&entries, "image_height", 1, "")?,
        "image_height",
    )?;

    let (k_key, k_entry) = reader.aliased(&entries, "camera_matrix", "K")?;
    let k = reader.matrix(k_key, k_entry)?;
    if (k.rows, k.cols) != (3, 3) {
        return Err(reader.fail(
            k_entry.line,
            k_key,
            CalibrationProblem::MatrixShape {
                rows: k.rows,
                cols: k.cols,
                expected: "3×3",
            },
        ));
    }
    let k_at = |index: usize| {
        k.values
            .get(index)
            .copied()
            .unwrap_or((f64::NAN, k_entry.line))
    };
    // Skew, and the last row, of K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]].
    for (index, expected) in [(1, 0.0), (3, 0.0), (6, 0.0), (7, 0.0), (8, 1.0)] {
        let (value, line) = k_at(index);
        if value != expected {
            return Err(reader.fail(
                line,
                k_key,
                CalibrationProblem::NotACameraMatrix {
                    row: index / 3,
                    col: index % 3,
                    value,
                    expected,
                },
            ));
        }
    }
    let intrinsics = Intrinsics {
        fx_px: k_at(0).0,
        fy_px: k_at(4).0,
        cx_px: k_at(2).0,
        cy_px: k_at(5).0,
        width_px,
        height_px,
    };
    check_intrinsics(&intrinsics).map_err(|(field, problem)| {
        let index = match field {
            IntrinsicsField::Fx => 0,
            IntrinsicsField::Fy => 4,
            IntrinsicsField::Cx => 2,
            IntrinsicsField::Cy => 5,
        };
        reader.fail(k_at(index).1, k_key, problem)
    })?;

    let (d_key, d_entry) = reader.aliased(&entries, "distortion_coefficients", "D")?;
    let d = reader.matrix(d_key, d_entry)?;
    if d.rows != 1 && d.cols != 1 {
        return Err(reader.fail(
            d_entry.line,
            d_key,
            CalibrationProblem::MatrixShape {
                rows: d.rows,
                cols: d.cols,
                expected: "1×n or n×1",
            },
        ));
    }
    let coefficients: Vec<f64> = d.values.iter().map(|&(value, _)| value).collect();
    let file_model = find_entry(&entries, "distortion_model")
        .map(|entry| {
            let name = reader.text("distortion_model", "distortion_model", &entry.node)?;
            let model = DistortionModel::from_name(name).ok_or_else(|| {
                reader.fail(
                    entry.node.line,
                    "distortion_model",
                    CalibrationProblem::UnknownDistortionModel {
                        found: name.to_owned(),
                    },
                )
            })?;
            Ok((model, entry.node.line))
        })
        .transpose()?;
    let distortion = yaml_distortion(&coefficients, file_model.map(|(m, _)| m), lens).map_err(
        |problem| match (&problem, file_model) {
            (CalibrationProblem::DistortionModelConflict { .. }, Some((_, line))) => {
                reader.fail(line, "distortion_model", problem)
            }
            _ => reader.fail(d_entry.line, d_key, problem),
        },
    )?;
    super::check_distortion(&distortion).map_err(|e| reader.fail(d_entry.line, d_key, e.into()))?;

    let avg_reprojection_error_px = find_entry(&entries, "avg_reprojection_error")
        .map(|entry| {
            let value = reader.number("", "avg_reprojection_error", &entry.node)?;
            BadValue::non_negative("avg_reprojection_error", value)
                .map_err(|e| reader.fail(entry.node.line, "", e.into()))
        })
        .transpose()?;
    Ok(OpenCvCalibration {
        camera: CameraModel {
            intrinsics,
            distortion,
        },
        avg_reprojection_error_px,
    })
}

/// The distortion of an OpenCV coefficient vector: the file's model if it names one, else the
/// lens asked for, else by count as [`OpenCvLens::Pinhole`].
pub(super) fn yaml_distortion(
    coefficients: &[f64],
    file_model: Option<DistortionModel>,
    lens: Option<OpenCvLens>,
) -> Result<Distortion, CalibrationProblem> {
    let found = coefficients.len();
    if let (Some(model), Some(lens)) = (file_model, lens)
        && (model == DistortionModel::KannalaBrandt) != (lens == OpenCvLens::Fisheye)
    {
        return Err(CalibrationProblem::DistortionModelConflict {
            in_file: model.name(),
            requested: lens.name(),
        });
    }
    let model = match (file_model, lens) {
        (Some(model), _) => model,
        (None, Some(OpenCvLens::Fisheye)) => DistortionModel::KannalaBrandt,
        (None, _) => match found {
            4 | 5 => DistortionModel::BrownConrady,
            8 => DistortionModel::Rational,
            _ => {
                return Err(CalibrationProblem::DistortionCount {
                    model: "OpenCV's pinhole calibration",
                    found,
                    expected: "4 or 5 (brown_conrady) or 8 (rational); 12 and 14 (thin prism, \
                               tilted sensor) are not supported",
                });
            }
        },
    };
    let count_error = |expected| CalibrationProblem::DistortionCount {
        model: model.name(),
        found,
        expected,
    };
    match model {
        DistortionModel::None => {
            if let Some((index, &value)) = coefficients.iter().enumerate().find(|(_, v)| **v != 0.0)
            {
                return Err(CalibrationProblem::NonZeroDistortion { index, value });
            }
            Ok(Distortion::None)
        }
        DistortionModel::BrownConrady => match *coefficients {
            [k1, k2, p1, p2] => Ok(Distortion::BrownConrady {
                k1,
                k2,
                p1,
                p2,
                k3: 0.0,
            }),
            _ => model.build(coefficients).ok_or(count_error("4 or 5")),
        },
        DistortionModel::Rational => model.build(coefficients).ok_or(count_error("8")),
        DistortionModel::KannalaBrandt => model.build(coefficients).ok_or(count_error("4")),
    }
}

// ---------------------------------------------------------------------------------------------
// OpenCV FileStorage YAML: writing.

/// A double as OpenCV's FileStorage writes it (`icvDoubleToString`): integral values in `int`
/// range as `3.`, others as `%.16e` (`5.3591573396163199e+02`), `.Nan`, `.Inf`, `-.Inf`. Both
/// forms read back to the same `f64`.
pub(super) fn opencv_f64(value: f64) -> String {
    if value.is_nan() {
        return ".Nan".to_owned();
    }
    if value.is_infinite() {
        return if value > 0.0 { ".Inf" } else { "-.Inf" }.to_owned();
    }
    if value.fract() == 0.0 && value.abs() < OPENCV_INTEGRAL_LIMIT {
        // Exact: an integer below 2³¹ in magnitude.
        return format!("{}.", value as i64);
    }
    let rust = format!("{value:.16e}");
    match rust.split_once('e') {
        Some((mantissa, exponent)) => {
            let (sign, digits) = match exponent.strip_prefix('-') {
                Some(digits) => ('-', digits),
                None => ('+', exponent),
            };
            format!("{mantissa}e{sign}{digits:0>2}")
        }
        None => rust,
    }
}

/// Appends one `!!opencv-matrix` of doubles, its data wrapped as OpenCV wraps it.
pub(super) fn write_opencv_matrix(
    out: &mut String,
    key: &str,
    rows: usize,
    cols: usize,
    values: &[f64],
) {
    let _ = write!(
        out,
        "{key}: {OPENCV_MATRIX_TAG}\n   rows: {rows}\n   cols: {cols}\n   dt: d\n   data: ["
    );
    let mut column = "   data: [".len();
    for (index, &value) in values.iter().enumerate() {
        let text = opencv_f64(value);
        let separator = if index + 1 == values.len() { " ]" } else { "," };
        if index > 0 && column + 1 + text.len() + separator.len() > YAML_DATA_LINE_WIDTH {
            out.push('\n');
            out.push_str(YAML_DATA_CONTINUATION);
            column = YAML_DATA_CONTINUATION.len();
        } else {
            out.push(' ');
            column += 1;
        }
        out.push_str(&text);
        out.push_str(separator);
        column += text.len() + separator.len();
    }
    if values.is_empty() {
        out.push_str(" ]");
    }
    out.push('\n');
}

/// `camera` as OpenCV FileStorage YAML (OpenCV 4's `%YAML:1.0` dialect, which OpenCV 4 and 5
/// read): `image_width`, `image_height`, `camera_matrix` and `distortion_coefficients` (`dt: d`,
/// numbers as OpenCV formats them), `avg_reprojection_error` when given, and `distortion_model`
/// naming the model, which OpenCV ignores and [`opencv_yaml_from_str`] reads. [`Distortion::None`]
/// is written as five zero coefficients.
///
/// `opencv_yaml_from_str(opencv_yaml_to_string(c, e)) == OpenCvCalibration { c, e }` exactly.
#[must_use]
pub fn opencv_yaml_to_string(
    camera: &CameraModel,
    avg_reprojection_error_px: Option<f64>,
) -> String {
    let i = &camera.intrinsics;
    let mut out = String::new();
    let _ = writeln!(out, "{OPENCV_YAML_HEADER}\n---");
    out.push_str("# yardmaster camera model: OpenCV's pixel convention and distortion formulas.\n");
    let _ = writeln!(
        out,
        "image_width: {}\nimage_height: {}",
        i.width_px, i.height_px
    );
    let k = [i.fx_px, 0.0, i.cx_px, 0.0, i.fy_px, i.cy_px, 0.0, 0.0, 1.0];
    write_opencv_matrix(&mut out, "camera_matrix", 3, 3, &k);
    let mut coefficients = Distortion::coefficients(&camera.distortion);
    if coefficients.is_empty() {
        coefficients = NO_DISTORTION_COEFFICIENTS.to_vec();
    }
    write_opencv_matrix(
        &mut out,
        "distortion_coefficients",
        coefficients.len(),
        1,
        &coefficients,
    );
    if let Some(error_px) = avg_reprojection_error_px {
        let _ = writeln!(out, "avg_reprojection_error: {}", opencv_f64(error_px));
    }
    let _ = writeln!(
        out,
        "distortion_model: {}",
        camera.distortion.model().name()
    );
    out
}
