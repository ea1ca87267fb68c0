//! The line protocol between the Raspberry Pi and the motor/encoder Arduino, sans-IO, both ways.
//!
//! ASCII lines, each ended by `\n` (a `\r` before it is tolerated, as the Arduino's `Serial.println`
//! sends `\r\n`), one message per line, fields separated by one space:
//!
//! | direction      | line                 | meaning                                                   |
//! |----------------|----------------------|-----------------------------------------------------------|
//! | Pi → Arduino   | `M <deci_mm_per_s2>` | demand this acceleration, integer 0.1 mm/s² (negative brakes) |
//! | Pi → Arduino   | `H`                  | brake and hold at a stand                                 |
//! | Pi → Arduino   | `X`                  | emergency brake                                           |
//! | Arduino → Pi   | `T <ticks> <t_us>`   | cumulative encoder ticks and the Arduino's `micros()` of the reading |
//! | Arduino → Pi   | `F <text>`           | a fault, in words                                         |
//!
//! Both ends use the same [`LineDecoder`]: it is fed whatever bytes the serial port delivered
//! ([`LineDecoder::push`]), in any chunking, and hands out the messages of the complete lines
//! ([`LineDecoder::next_message`]). A line longer than [`MAX_LINE_LEN`] is discarded up to its
//! newline, a line that does not parse is skipped; both are counted ([`LineCounters`]) and the last
//! reason kept, so a noisy serial line degrades to missed readings (which the ATO's Arduino watchdog
//! notices) and never to a panic or an unbounded buffer. The Pi decodes [`FromArduino`] and encodes
//! [`MotorCommand`]; the (simulated) Arduino decodes [`MotorCommand`] and encodes [`FromArduino`].
//! The pattern is the sans-IO codec of smoltcp's wire layer and the mcap crate's linear reader.
//!
//! The Pi sends a command every control period (10 ms). The Arduino's firmware keeps the last
//! one, and with no command for [`ARDUINO_COMMAND_TIMEOUT_MS`] it brakes by itself as for `X`:
//! the last line of defence when the bridge cannot brake (killed outright, a Pi without power, a
//! cut USB cable). The bridge itself writes `X` on every open of the port and at every shutdown
//! ([`crate::arduino_link`]).

use std::collections::VecDeque;
use std::fmt::Write as _;
use std::marker::PhantomData;

/// The Arduino firmware's watchdog: no command from the Pi for this long, and it brakes the motor
/// by itself, ms (25 control periods).
pub const ARDUINO_COMMAND_TIMEOUT_MS: u32 = 250;

/// Longest line either end accepts, without its `\n` (a `T` line at the largest numbers is 42).
pub const MAX_LINE_LEN: usize = 80;

/// Acceleration units on the wire per mm/s²: the `M` line carries tenths of a mm/s².
const DECI_PER_MM_PER_S2: f64 = 10.0;

/// The largest acceleration magnitude an `M` line carries, 0.1 mm/s² (100 m/s², far beyond any
/// locomotive: a larger demand is clamped to it when encoded).
pub const MAX_ACCEL_DECI_MM_PER_S2: i32 = 1_000_000;

/// What the Pi asks of the motor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MotorCommand {
    /// Demand this acceleration, mm/s² (negative brakes); sent in steps of 0.1 mm/s².
    Accelerate { mm_per_s2: f64 },
    /// Apply the brake and hold at a stand.
    Hold,
    /// Brake at the emergency deceleration.
    EmergencyBrake,
}

/// One encoder reading of the Arduino.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EncoderReading {
    /// Ticks counted since the Arduino started.
    pub ticks: u64,
    /// The Arduino's `micros()` when it read the counter.
    pub t_us: u64,
}

/// What the Arduino tells the Pi.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum FromArduino {
    Encoder(EncoderReading),
    /// A fault the Arduino noticed, in its own words (printable ASCII).
    Fault(String),
}

/// Why a line was skipped.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum LineError {
    #[error("a line of {len} bytes or more, the limit is {MAX_LINE_LEN}")]
    Overlong { len: usize },
    #[error("a line with a byte outside printable ASCII: 0x{byte:02x}")]
    NotAscii { byte: u8 },
    #[error("an empty line")]
    Empty,
    #[error("unknown line kind {kind:?} (this end expects {expected})")]
    UnknownKind {
        kind: String,
        expected: &'static str,
    },
    #[error("line {kind}: field {field} is {text:?}, not a number in range")]
    BadNumber {
        kind: char,
        field: &'static str,
        text: String,
    },
    #[error("line {kind}: {got} fields, expected {expected}")]
    FieldCount {
        kind: char,
        got: usize,
        expected: usize,
    },
}

/// A message that travels as one line.
pub trait Line: Sized {
    /// The line kinds this message type decodes, for error messages.
    const KINDS: &'static str;
    /// Parses one line (printable ASCII, without its line ending).
    fn parse(line: &str) -> Result<Self, LineError>;
    /// Appends the message's line, `\n` included.
    fn encode(&self, out: &mut Vec<u8>);
}

impl MotorCommand {
    /// The `M` line's integer: tenths of a mm/s², rounded and clamped to the line's range; `None`
    /// for a demand that is not a number.
    fn deci_mm_per_s2(mm_per_s2: f64) -> Option<i32> {
        if !mm_per_s2.is_finite() {
            return None;
        }
        let limit = f64::from(MAX_ACCEL_DECI_MM_PER_S2);
        let deci = (mm_per_s2 * DECI_PER_MM_PER_S2)
            .round()
            .clamp(-limit, limit);
        // In range after the clamp, so the conversion is exact.
        Some(deci as i32)
    }

    /// The command as the Arduino will read it: the acceleration rounded to the line's 0.1 mm/s².
    pub fn quantised(&self) -> Self {
        match *self {
            Self::Accelerate { mm_per_s2 } => match Self::deci_mm_per_s2(mm_per_s2) {
                Some(deci) => Self::Accelerate {
                    mm_per_s2: f64::from(deci) / DECI_PER_MM_PER_S2,
                },
                None => Self::EmergencyBrake,
            },
            other => other,
        }
    }
}

impl Line for MotorCommand {
    const KINDS: &'static str = "M, H or X";

    fn parse(line: &str) -> Result<Self, LineError> {
        let (kind, fields) = split(line, Self::KINDS)?;
        match kind {
            'M' => {
                let [value] = exactly(kind, &fields)?;
                let deci = number::<i32>(kind, "acceleration", value)?;
                if deci.unsigned_abs() > MAX_ACCEL_DECI_MM_PER_S2.unsigned_abs() {
                    return Err(bad_number(kind, "acceleration", value));
                }
                Ok(Self::Accelerate {
                    mm_per_s2: f64::from(deci) / DECI_PER_MM_PER_S2,
                })
            }
            'H' => exactly::<0>(kind, &fields).map(|[]| Self::Hold),
            'X' => exactly::<0>(kind, &fields).map(|[]| Self::EmergencyBrake),
            _ => Err(unknown(line, Self::KINDS)),
        }
    }

    /// A demand that is not a number is sent as an emergency brake: it can only come from a bug,
    /// and braking is the safe side.
    fn encode(&self, out: &mut Vec<u8>) {
        let text = match self.quantised() {
            Self::Accelerate { mm_per_s2 } => {
                let deci = Self::deci_mm_per_s2(mm_per_s2).unwrap_or(0);
                format!("M {deci}\n")
            }
            Self::Hold => "H\n".to_owned(),
            Self::EmergencyBrake => "X\n".to_owned(),
        };
        out.extend_from_slice(text.as_bytes());
    }
}

impl FromArduino {
    /// A fault line's text as it travels: characters outside printable ASCII become `?`, and the
    /// text is cut to fit [`MAX_LINE_LEN`].
    pub fn fault(text: &str) -> Self {
        let clean: String = text
            .chars()
            .map(|c| if is_printable(c) { c } else { '?' })
            .take(MAX_LINE_LEN - "F ".len())
            .collect();
        Self::Fault(clean)
    }
}

impl Line for FromArduino {
    const KINDS: &'static str = "T or F";

    fn parse(line: &str) -> Result<Self, LineError> {
        let Some(kind) = line.chars().next() else {
            return Err(LineError::Empty);
        };
        match kind {
            'T' => {
                let (kind, fields) = split(line, Self::KINDS)?;
                let [ticks, t_us] = exactly(kind, &fields)?;
                Ok(Self::Encoder(EncoderReading {
                    ticks: number(kind, "ticks", ticks)?,
                    t_us: number(kind, "t_us", t_us)?,
                }))
            }
            'F' => match line.len() {
                1 => Ok(Self::Fault(String::new())),
                _ => match line.strip_prefix("F ") {
                    Some(text) => Ok(Self::Fault(text.to_owned())),
                    None => Err(unknown(line, Self::KINDS)),
                },
            },
            _ => Err(unknown(line, Self::KINDS)),
        }
    }

    fn encode(&self, out: &mut Vec<u8>) {
        let mut text = String::new();
        match self {
            Self::Encoder(r) => {
                let _ = writeln!(text, "T {} {}", r.ticks, r.t_us);
            }
            Self::Fault(words) => {
                let Self::Fault(clean) = Self::fault(words) else {
                    return;
                };
                let _ = writeln!(text, "F {clean}");
            }
        }
        out.extend_from_slice(text.as_bytes());
    }
}

/// Counts of what a [`LineDecoder`] has seen.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LineCounters {
    /// Lines decoded into a message.
    pub lines: u64,
    /// Lines skipped because they did not parse (overlong ones included).
    pub bad_lines: u64,
    /// Of the bad lines, those longer than [`MAX_LINE_LEN`].
    pub overlong_lines: u64,
}

/// Splits a byte stream into lines and decodes them as `M`, skipping (and counting) bad ones.
#[derive(Clone, Debug)]
pub struct LineDecoder<M> {
    /// The line being received, up to [`MAX_LINE_LEN`] bytes.
    partial: Vec<u8>,
    /// Whether the line being received has overrun the limit (its bytes are being discarded).
    overrun: bool,
    /// The length of the overrunning line so far.
    overrun_len: usize,
    complete: VecDeque<Result<Vec<u8>, LineError>>,
    counters: LineCounters,
    last_error: Option<LineError>,
    _message: PhantomData<M>,
}

/// The Pi's decoder of the Arduino's lines.
pub type FromArduinoDecoder = LineDecoder<FromArduino>;
/// The Arduino's (or the simulated Arduino's) decoder of the Pi's lines.
pub type MotorCommandDecoder = LineDecoder<MotorCommand>;

impl<M> Default for LineDecoder<M> {
    fn default() -> Self {
        Self {
            partial: Vec::with_capacity(MAX_LINE_LEN),
            overrun: false,
            overrun_len: 0,
            complete: VecDeque::new(),
            counters: LineCounters::default(),
            last_error: None,
            _message: PhantomData,
        }
    }
}

impl<M: Line> LineDecoder<M> {
    pub fn new() -> Self {
        Self::default()
    }

    /// Takes bytes as they came off the serial line, in any chunking.
    pub fn push(&mut self, bytes: &[u8]) {
        for &byte in bytes {
            if byte == b'\n' {
                self.end_line();
            } else if self.overrun {
                self.overrun_len = self.overrun_len.saturating_add(1);
            } else if self.partial.len() < MAX_LINE_LEN + 1 {
                // One byte of slack for the `\r` of a `\r\n` ending.
                self.partial.push(byte);
            } else {
                self.overrun = true;
                self.overrun_len = self.partial.len().saturating_add(1);
                self.partial.clear();
            }
        }
    }

    fn end_line(&mut self) {
        let line = if self.overrun {
            Err(LineError::Overlong {
                len: self.overrun_len,
            })
        } else {
            let mut line = std::mem::take(&mut self.partial);
            if line.last() == Some(&b'\r') {
                line.pop();
            }
            if line.len() > MAX_LINE_LEN {
                Err(LineError::Overlong { len: line.len() })
            } else {
                Ok(line)
            }
        };
        self.partial.clear();
        self.overrun = false;
        self.overrun_len = 0;
        self.complete.push_back(line);
    }

    /// The next message of the complete lines received, skipping lines that do not parse.
    pub fn next_message(&mut self) -> Option<M> {
        while let Some(line) = self.complete.pop_front() {
            match line.and_then(|bytes| parse_line::<M>(&bytes)) {
                Ok(message) => {
                    self.counters.lines += 1;
                    return Some(message);
                }
                Err(error) => {
                    self.counters.bad_lines += 1;
                    if matches!(error, LineError::Overlong { .. }) {
                        self.counters.overlong_lines += 1;
                    }
                    self.last_error = Some(error);
                }
            }
        }
        None
    }

    pub fn counters(&self) -> LineCounters {
        self.counters
    }

    /// Why the last bad line was skipped.
    pub fn last_error(&self) -> Option<&LineError> {
        self.last_error.as_ref()
    }
}

/// Encodes one message as its line, `\n` included.
pub fn encode_line<M: Line>(message: &M) -> Vec<u8> {
    let mut out = Vec::with_capacity(MAX_LINE_LEN);
    message.encode(&mut out);
    out
}

fn parse_line<M: Line>(bytes: &[u8]) -> Result<M, LineError> {
    if let Some(&byte) = bytes.iter().find(|&&b| !is_printable(char::from(b))) {
        return Err(LineError::NotAscii { byte });
    }
    // Printable ASCII is UTF-8.
    let text = std::str::from_utf8(bytes).map_err(|_| LineError::NotAscii { byte: 0 })?;
    if text.is_empty() {
        return Err(LineError::Empty);
    }
    M::parse(text)
}

fn is_printable(c: char) -> bool {
    (' '..='~').contains(&c)
}

/// The line's kind letter and its space-separated fields.
fn split<'a>(line: &'a str, expected: &'static str) -> Result<(char, Vec<&'a str>), LineError> {
    let mut parts = line.split(' ');
    let head = parts.next().unwrap_or_default();
    let mut chars = head.chars();
    match (chars.next(), chars.next()) {
        (Some(kind), None) => Ok((kind, parts.collect())),
        (None, _) => Err(LineError::Empty),
        (Some(_), Some(_)) => Err(unknown(line, expected)),
    }
}

fn exactly<'a, const N: usize>(kind: char, fields: &[&'a str]) -> Result<[&'a str; N], LineError> {
    <[&str; N]>::try_from(fields).map_err(|_| LineError::FieldCount {
        kind,
        got: fields.len(),
        expected: N,
    })
}

/// A decimal integer: an optional `-` and digits only (no `+`, no spaces, no leading zeros rules).
fn number<T: std::str::FromStr>(
    kind: char,
    field: &'static str,
    text: &str,
) -> Result<T, LineError> {
    let digits = text.strip_prefix('-').unwrap_or(text);
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return Err(bad_number(kind, field, text));
    }
    text.parse().map_err(|_| bad_number(kind, field, text))
}

fn bad_number(kind: char, field: &'static str, text: &str) -> LineError {
    LineError::BadNumber {
        kind,
        field,
        text: text.to_owned(),
    }
}

fn unknown(line: &str, expected: &'static str) -> LineError {
    LineError::UnknownKind {
        kind: line.split(' ').next().unwrap_or_default().to_owned(),
        expected,
    }
}

/// The fuzz target's body (fuzz/fuzz_targets/arduino_lines.rs): arbitrary bytes through both
/// decoders, whole and byte by byte; every decoded message must encode to a line that decodes to
/// the same message. Returns whether any line decoded.
pub fn fuzz_one(bytes: &[u8]) -> bool {
    let whole_commands = decode_all::<MotorCommand>(&[bytes]);
    let whole_readings = decode_all::<FromArduino>(&[bytes]);
    let singles: Vec<&[u8]> = bytes.chunks(1).collect();
    assert_eq!(decode_all::<MotorCommand>(&singles), whole_commands);
    assert_eq!(decode_all::<FromArduino>(&singles), whole_readings);
    for command in &whole_commands {
        assert_eq!(
            decode_all::<MotorCommand>(&[&encode_line(command)]),
            [*command]
        );
    }
    for reading in &whole_readings {
        assert_eq!(
            decode_all::<FromArduino>(&[&encode_line(reading)]),
            std::slice::from_ref(reading)
        );
    }
    !whole_commands.is_empty() || !whole_readings.is_empty()
}

fn decode_all<M: Line>(chunks: &[&[u8]]) -> Vec<M> {
    let mut decoder = LineDecoder::<M>::new();
    let mut out = Vec::new();
    for chunk in chunks {
        decoder.push(chunk);
        while let Some(message) = decoder.next_message() {
            out.push(message);
        }
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A recorded-style exchange: readings, a `\r\n` ending, a fault, garbage, a bad number.
    const ARDUINO_BYTES: &[u8] = b"T 0 1000\nT 3 11000\r\nF motor driver overtemperature\n\
        garbage\nT 12 x\nT 1 2 3\n\nT 18446744073709551615 18446744073709551615\n";

    #[test]
    fn decodes_the_arduinos_lines_and_skips_bad_ones() {
        let mut decoder = FromArduinoDecoder::new();
        decoder.push(ARDUINO_BYTES);
        let mut got = Vec::new();
        while let Some(m) = decoder.next_message() {
            got.push(m);
        }
        assert_eq!(
            got,
            vec![
                FromArduino::Encoder(EncoderReading {
                    ticks: 0,
                    t_us: 1000
                }),
                FromArduino::Encoder(EncoderReading {
                    ticks: 3,
                    t_us: 11_000
                }),
                FromArduino::Fault("motor driver overtemperature".to_owned()),
                FromArduino::Encoder(EncoderReading {
                    ticks: u64::MAX,
                    t_us: u64::MAX
                }),
            ]
        );
        assert_eq!(
            decoder.counters(),
            LineCounters {
                lines: 4,
                bad_lines: 4,
                overlong_lines: 0
            }
        );
        assert_eq!(decoder.last_error(), Some(&LineError::Empty));
    }

    #[test]
    fn encodes_the_pis_commands() {
        let line = |c: MotorCommand| String::from_utf8(encode_line(&c)).unwrap();
        assert_eq!(
            line(MotorCommand::Accelerate { mm_per_s2: -180.04 }),
            "M -1800\n"
        );
        assert_eq!(
            line(MotorCommand::Accelerate { mm_per_s2: 12.36 }),
            "M 124\n"
        );
        assert_eq!(line(MotorCommand::Hold), "H\n");
        assert_eq!(line(MotorCommand::EmergencyBrake), "X\n");
        assert_eq!(
            line(MotorCommand::Accelerate {
                mm_per_s2: f64::NAN
            }),
            "X\n"
        );
        assert_eq!(
            line(MotorCommand::Accelerate { mm_per_s2: 1e12 }),
            "M 1000000\n"
        );
    }

    #[test]
    fn the_arduino_decodes_commands_and_refuses_malformed_ones() {
        let mut decoder = MotorCommandDecoder::new();
        decoder.push(b"M -1800\nH\nX\nM +5\nM 1000001\nM\nH 1\nT 1 2\nMM 3\n");
        let mut got = Vec::new();
        while let Some(m) = decoder.next_message() {
            got.push(m);
        }
        assert_eq!(
            got,
            vec![
                MotorCommand::Accelerate { mm_per_s2: -180.0 },
                MotorCommand::Hold,
                MotorCommand::EmergencyBrake
            ]
        );
        assert_eq!(decoder.counters().bad_lines, 6);
    }

    #[test]
    fn an_overlong_line_is_skipped_and_the_next_one_decodes() {
        let mut decoder = FromArduinoDecoder::new();
        let mut bytes = vec![b'F'; 5000];
        bytes.extend_from_slice(b"\nT 5 6\n");
        decoder.push(&bytes);
        assert_eq!(
            decoder.next_message(),
            Some(FromArduino::Encoder(EncoderReading { ticks: 5, t_us: 6 }))
        );
        assert_eq!(decoder.counters().overlong_lines, 1);
        assert_eq!(
            decoder.last_error(),
            Some(&LineError::Overlong { len: 5000 })
        );
        // Nothing of the long line was kept.
        assert!(decoder.partial.capacity() <= 2 * MAX_LINE_LEN);
    }

    #[test]
    fn a_fault_text_is_cleaned_to_fit_a_line() {
        let long = "é".repeat(200);
        let line = encode_line(&FromArduino::Fault(long));
        assert_eq!(line.len(), MAX_LINE_LEN + 1);
        let mut decoder = FromArduinoDecoder::new();
        decoder.push(&line);
        assert_eq!(
            decoder.next_message(),
            Some(FromArduino::Fault("?".repeat(MAX_LINE_LEN - 2)))
        );
    }

    #[test]
    fn the_seed_corpus_decodes() {
        assert!(fuzz_one(ARDUINO_BYTES));
        assert!(fuzz_one(b"M 5\nH\r\nX\n"));
        assert!(!fuzz_one(b"\xff\xfe\n\n\r\n"));
    }

    /// The fuzz target's seed corpus (fuzz/corpus/arduino_lines/) as plain tests.
    #[test]
    fn the_fuzz_corpus_runs_and_decodes_what_is_valid() {
        let corpus: [(&[u8], bool); 7] = [
            (
                include_bytes!("../../fuzz/corpus/arduino_lines/encoder-readings.txt"),
                true,
            ),
            (
                include_bytes!("../../fuzz/corpus/arduino_lines/arduino-println-crlf.txt"),
                true,
            ),
            (
                include_bytes!("../../fuzz/corpus/arduino_lines/pi-commands.txt"),
                true,
            ),
            (
                include_bytes!("../../fuzz/corpus/arduino_lines/number-limits.txt"),
                true,
            ),
            (
                include_bytes!("../../fuzz/corpus/arduino_lines/malformed-lines.txt"),
                true,
            ),
            (
                include_bytes!("../../fuzz/corpus/arduino_lines/overlong-then-valid.txt"),
                true,
            ),
            (
                include_bytes!("../../fuzz/corpus/arduino_lines/non-ascii.bin"),
                true,
            ),
        ];
        for (bytes, decodes) in corpus {
            assert_eq!(fuzz_one(bytes), decodes);
        }
        let mut decoder = FromArduinoDecoder::new();
        decoder.push(corpus[3].0);
        assert_eq!(
            decoder.next_message(),
            Some(FromArduino::Encoder(EncoderReading {
                ticks: u64::MAX,
                t_us: u64::MAX
            }))
        );
        assert_eq!(decoder.next_message(), None);
        assert_eq!(decoder.counters().bad_lines, 4);
        let mut decoder = MotorCommandDecoder::new();
        decoder.push(corpus[3].0);
        assert_eq!(
            decoder.next_message(),
            Some(MotorCommand::Accelerate {
                mm_per_s2: 100_000.0
            })
        );
        assert_eq!(decoder.next_message(), None);
        // Of the malformed lines only the bare `F` and `F ` (empty faults) decode.
        let mut decoder = FromArduinoDecoder::new();
        decoder.push(corpus[4].0);
        assert_eq!(
            decoder.next_message(),
            Some(FromArduino::Fault(String::new()))
        );
        assert_eq!(
            decoder.next_message(),
            Some(FromArduino::Fault(String::new()))
        );
        assert_eq!(decoder.next_message(), None);
    }

    fn command() -> impl Strategy<Value = MotorCommand> {
        prop_oneof![
            (-MAX_ACCEL_DECI_MM_PER_S2..=MAX_ACCEL_DECI_MM_PER_S2).prop_map(|deci| {
                MotorCommand::Accelerate {
                    mm_per_s2: f64::from(deci) / DECI_PER_MM_PER_S2,
                }
            }),
            Just(MotorCommand::Hold),
            Just(MotorCommand::EmergencyBrake),
        ]
    }

    fn from_arduino() -> impl Strategy<Value = FromArduino> {
        prop_oneof![
            (any::<u64>(), any::<u64>())
                .prop_map(|(ticks, t_us)| FromArduino::Encoder(EncoderReading { ticks, t_us })),
            "[ -~]{0,78}".prop_map(FromArduino::Fault),
        ]
    }

    /// Splits `bytes` at the given cut points.
    fn chunked(bytes: &[u8], cuts: &[usize]) -> Vec<Vec<u8>> {
        let mut points: Vec<usize> = cuts.iter().map(|c| c % (bytes.len() + 1)).collect();
        points.sort_unstable();
        let mut out = Vec::new();
        let mut start = 0;
        for p in points {
            out.push(bytes[start..p].to_vec());
            start = p;
        }
        out.push(bytes[start..].to_vec());
        out
    }

    fn decode_chunks<M: Line>(chunks: &[Vec<u8>]) -> Vec<M> {
        let slices: Vec<&[u8]> = chunks.iter().map(Vec::as_slice).collect();
        decode_all(&slices)
    }

    proptest! {
        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
            fuzz_one(&bytes);
        }

        #[test]
        fn commands_round_trip_whatever_the_chunking(
            commands in proptest::collection::vec(command(), 0..20),
            cuts in proptest::collection::vec(any::<usize>(), 0..10),
        ) {
            let bytes: Vec<u8> = commands.iter().flat_map(encode_line).collect();
            prop_assert_eq!(decode_chunks::<MotorCommand>(&chunked(&bytes, &cuts)), commands);
        }

        #[test]
        fn readings_round_trip_whatever_the_chunking(
            messages in proptest::collection::vec(from_arduino(), 0..20),
            cuts in proptest::collection::vec(any::<usize>(), 0..10),
            garbage in "[a-z]{0,200}",
        ) {
            // A bad line in front must not disturb what follows.
            let mut bytes = garbage.into_bytes();
            bytes.push(b'\n');
            bytes.extend(messages.iter().flat_map(encode_line));
            prop_assert_eq!(decode_chunks::<FromArduino>(&chunked(&bytes, &cuts)), messages);
        }

        #[test]
        fn any_demand_encodes_to_its_quantised_value(mm_per_s2 in -1.0e5f64..1.0e5) {
            let command = MotorCommand::Accelerate { mm_per_s2 };
            let mut decoder = MotorCommandDecoder::new();
            decoder.push(&encode_line(&command));
            let got = decoder.next_message();
            prop_assert_eq!(got, Some(command.quantised()));
            if let Some(MotorCommand::Accelerate { mm_per_s2: back }) = got {
                prop_assert!((back - mm_per_s2).abs() <= 0.05 + 1e-9);
            }
        }
    }
}
