//! What a recording reads back as: its messages, attachments and metadata, and where and why
//! reading stopped.

use std::collections::BTreeMap;

use nalgebra::Isometry3;
use serde::de::DeserializeOwned;

use super::RecordingHeader;
use crate::time::Timestamp;

/// A camera frame: a JPEG `foxglove.CompressedImage`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ImageMessage {
    pub topic: String,
    pub frame_id: String,
    /// Capture time.
    pub t: Timestamp,
    pub jpeg: Vec<u8>,
}

/// Sensor bytes as they arrived.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RawMessage {
    pub topic: String,
    /// Arrival time.
    pub t: Timestamp,
    pub bytes: Vec<u8>,
}

/// A JSON message.
#[derive(Clone, Debug, PartialEq)]
pub struct JsonMessage {
    pub topic: String,
    /// The name of the channel's schema, as given to [`super::Recorder::json`].
    pub schema_name: String,
    pub t: Timestamp,
    pub value: serde_json::Value,
}

impl JsonMessage {
    /// The message as a `T` (floats come back bit for bit).
    pub fn deserialize<T: DeserializeOwned>(&self) -> Result<T, serde_json::Error> {
        T::deserialize(&self.value)
    }
}

/// A pose on the yard floor, from a `foxglove.PoseInFrame`.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseMessage {
    pub topic: String,
    pub frame_id: String,
    pub t: Timestamp,
    pub x_mm: f64,
    pub y_mm: f64,
    /// Rotation about +z, in (-π, π].
    pub heading_rad: f64,
}

/// Where one frame is in another, from a `foxglove.FrameTransform`.
#[derive(Clone, Debug, PartialEq)]
pub struct TransformMessage {
    pub topic: String,
    pub parent_frame_id: String,
    pub child_frame_id: String,
    pub t: Timestamp,
    /// Translation in mm.
    pub parent_from_child_mm: Isometry3<f64>,
}

/// A message on a channel of a kind this module does not write, as it is in the file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct OtherMessage {
    pub topic: String,
    pub schema_name: String,
    pub message_encoding: String,
    pub t: Timestamp,
    pub data: Vec<u8>,
}

/// A message read back from a recording.
#[derive(Clone, Debug, PartialEq)]
pub enum Recorded {
    Image(ImageMessage),
    Raw(RawMessage),
    Json(JsonMessage),
    Pose(PoseMessage),
    Transform(TransformMessage),
    Other(OtherMessage),
}

impl Recorded {
    /// The topic the message was recorded on.
    pub fn topic(&self) -> &str {
        match self {
            Recorded::Image(m) => &m.topic,
            Recorded::Raw(m) => &m.topic,
            Recorded::Json(m) => &m.topic,
            Recorded::Pose(m) => &m.topic,
            Recorded::Transform(m) => &m.topic,
            Recorded::Other(m) => &m.topic,
        }
    }

    /// The message's log time.
    pub fn t(&self) -> Timestamp {
        match self {
            Recorded::Image(m) => m.t,
            Recorded::Raw(m) => m.t,
            Recorded::Json(m) => m.t,
            Recorded::Pose(m) => m.t,
            Recorded::Transform(m) => m.t,
            Recorded::Other(m) => m.t,
        }
    }
}

/// An attached file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RecordedAttachment {
    pub name: String,
    pub media_type: String,
    pub t: Timestamp,
    pub data: Vec<u8>,
}

/// A metadata record.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RecordedMetadata {
    pub name: String,
    pub entries: BTreeMap<String, String>,
}

/// What [`super::RecordingReader`] yields, in file order.
#[derive(Clone, Debug, PartialEq)]
pub enum Entry {
    Message(Recorded),
    Attachment(RecordedAttachment),
    Metadata(RecordedMetadata),
}

/// Where and why reading stopped before the end of a well-formed file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Damage {
    /// Offset of the first record not read (for an unfinished file, its length).
    pub offset_bytes: u64,
    /// Messages read before it.
    pub messages_read: u64,
    pub reason: DamageReason,
}

impl Damage {
    /// Whether the file is no MCAP file at all: empty, too short for the magic, or not starting
    /// with it.
    pub fn is_not_mcap(&self) -> bool {
        self.offset_bytes == 0
            && matches!(
                self.reason,
                DamageReason::TruncatedMagic { .. } | DamageReason::BadMagic
            )
    }
}

impl std::fmt::Display for Damage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let Self {
            offset_bytes,
            messages_read,
            reason,
        } = self;
        if self.is_not_mcap() {
            write!(f, "{reason}")
        } else if *reason == DamageReason::Unfinished {
            write!(
                f,
                "the recording ends at byte {offset_bytes}, after {messages_read} messages, {reason}"
            )
        } else {
            write!(
                f,
                "the recording is damaged at byte {offset_bytes}, after {messages_read} messages: \
                 {reason}"
            )
        }
    }
}

impl std::error::Error for Damage {}

/// The text of a magic cut short after `available_bytes`.
fn truncated_magic(available_bytes: usize) -> String {
    match available_bytes {
        0 => "the file is empty".to_owned(),
        n => format!("the file holds {n} bytes, fewer than the 8 of the MCAP magic"),
    }
}

/// Why reading stopped.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum DamageReason {
    #[error("not an MCAP file: {}", truncated_magic(*available_bytes))]
    TruncatedMagic { available_bytes: usize },
    #[error("not an MCAP file: it does not start with the MCAP magic")]
    BadMagic,
    #[error("the file ends after {available_bytes} of the 9 bytes of a record's opcode and length")]
    TruncatedRecordPrefix { available_bytes: usize },
    #[error(
        "the file ends inside a record (opcode {opcode:#04x}): {available_bytes} of its \
         {len_bytes} bytes are there"
    )]
    TruncatedRecord {
        opcode: u8,
        len_bytes: u64,
        available_bytes: u64,
    },
    #[error(
        "a record (opcode {opcode:#04x}) claims {len_bytes} bytes, over the {limit_bytes} limit"
    )]
    RecordTooLarge {
        opcode: u8,
        len_bytes: u64,
        limit_bytes: u64,
    },
    #[error(
        "without a footer, after its last complete record: the writer did not finish it \
         (killed, or still writing)"
    )]
    Unfinished,
    #[error("the first record is opcode {opcode:#04x}, not the header")]
    NoHeader { opcode: u8 },
    #[error("a record (opcode {opcode:#04x}) does not parse: {why}")]
    BadRecord { opcode: u8, why: String },
    #[error(
        "a chunk's records do not match its CRC (stored {saved:#010x}, computed {calculated:#010x})"
    )]
    ChunkCrc { saved: u32, calculated: u32 },
    #[error(
        "the attachment '{name}' does not match its CRC (stored {saved:#010x}, computed \
         {calculated:#010x})"
    )]
    AttachmentCrc {
        name: String,
        saved: u32,
        calculated: u32,
    },
    #[error(
        "the data section, bytes 0 to {end_bytes}, does not match the CRC of its data end record \
         (stored {saved:#010x}, computed {calculated:#010x})"
    )]
    DataSectionCrc {
        end_bytes: u64,
        saved: u32,
        calculated: u32,
    },
    #[error(
        "the summary section, bytes {start_bytes} to {end_bytes}, does not match the footer's CRC \
         (stored {saved:#010x}, computed {calculated:#010x})"
    )]
    SummaryCrc {
        start_bytes: u64,
        end_bytes: u64,
        saved: u32,
        calculated: u32,
    },
    #[error("the footer comes without the data end record before it")]
    NoDataEnd,
    #[error("a chunk does not decompress: {why}")]
    Decompression { why: String },
    #[error("a chunk is compressed with '{compression}', which this build cannot read")]
    UnsupportedCompression { compression: String },
    #[error("a chunk is malformed: {why}")]
    BadChunk { why: String },
    #[error("a channel record names schema {schema_id}, which no record before it defines")]
    UnknownSchema { schema_id: u16 },
    #[error("a message is on channel {channel_id}, which no record before it defines")]
    UnknownChannel { channel_id: u16 },
    #[error("a message on topic '{topic}' does not decode as {kind}: {why}")]
    BadMessage {
        topic: String,
        kind: String,
        why: String,
    },
    #[error(
        "a message on topic '{topic}' has log time {log_time_ns} ns, past the run clock's range"
    )]
    TimeOutOfRange { topic: String, log_time_ns: u64 },
    #[error("the file does not end with the MCAP magic after its footer")]
    BadEndMagic,
    #[error("the file goes on after its end magic")]
    TrailingBytes,
    #[error("reading the file failed: {why}")]
    Io { why: String },
}

/// A recording read back: everything up to where it stops.
#[derive(Clone, Debug, PartialEq)]
pub struct Recording {
    pub header: RecordingHeader,
    /// In file order.
    pub messages: Vec<Recorded>,
    pub attachments: Vec<RecordedAttachment>,
    /// Except the header's metadata, which is in [`Self::header`].
    pub metadata: Vec<RecordedMetadata>,
    /// `None` for a finished, undamaged file.
    pub damage: Option<Damage>,
}
