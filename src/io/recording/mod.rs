//! Recording a run to an [MCAP](https://mcap.dev/spec) file, and reading one back, even cut short.
//!
//! The [`Recorder`] writes the run's inputs and outputs as MCAP messages that Foxglove shows as they
//! are: camera frames as `foxglove.CompressedImage`, locomotive poses as `foxglove.PoseInFrame`,
//! camera poses as `foxglove.FrameTransform`, scenes as `foxglove.SceneUpdate`, cameras'
//! intrinsics as `foxglove.CameraCalibration`, log lines as `foxglove.Log` (protobuf encodings and
//! schemas from the `foxglove` crate's well-known types, in metres and quaternions as Foxglove
//! expects), the sensors' raw bytes as they arrived, and any serde value as JSON with its type's
//! JSON Schema (`schemars`, in the subset Foxglove's reader takes). The layout and
//! calibration files go in as attachments, the run's settings as metadata. Each topic gets its
//! channel when first written; a schema is written once however many channels use it.
//!
//! **Crash safety.** Messages go into LZ4-compressed chunks, buffered in memory and written whole
//! (the writer never seeks back into the file). [`Recorder::flush_if_due`] ends the chunk and
//! flushes the writer once [`FLUSH_INTERVAL`] of its caller's clock has passed, so a killed process
//! leaves a file that reads back up to its last flushed chunk: at most a second of data is lost.
//! Only [`Recorder::finish`] (or dropping the recorder) writes the summary section and footer.
//!
//! **Reading** never needs the summary: [`RecordingReader`] walks the records from the start as a
//! stream (the memory of one record at a time, whatever the file's length), decodes each chunk
//! whole (checking its CRC) before yielding any of its messages, checks every other CRC the file
//! carries (attachments, the data section's, the summary's), and stops at the first record it
//! cannot use, saying where and why in a [`Damage`]: "not an MCAP file", or "damaged at byte N"
//! with what is wrong there. [`RecordingReader::read_head`] reads only what a recorder writes
//! first (attachments, metadata), which a replay needs before its first message. A truncated or corrupt file
//! therefore yields a prefix of what was written, and never a panic; [`fuzz_recording`] checks that.
//! Messages come in file order, which is the order they were written in (their log times need not
//! increase across topics: a frame is stamped at capture, a serial chunk at arrival).
//!
//! **Times** are the run clock's [`Timestamp`]s, written as MCAP log and publish times (unsigned
//! nanoseconds, so a time before the clock's zero is an error) and as the Foxglove messages'
//! `timestamp` fields. The header metadata can carry the run's wall-clock start to relate them to
//! calendar time.
//!
//! **Raw bytes** (e.g. Marvelmind serial chunks) are a one-field protobuf message,
//! `yardmaster.RawBytes { bytes data = 1; }`, whose schema descriptor is built here: Foxglove decodes
//! and shows protobuf without extra configuration, where a schema-less channel with a custom
//! encoding would only show as undecodable. The bytes and arrival time come back exactly.
//!
//! Compression is LZ4 rather than Zstandard: most bytes are JPEG frames, which neither compresses,
//! so the cheaper-per-byte codec costs the least CPU on a machine that also runs the vision.

mod codec;
mod reader;
mod recorded;
mod writer;

#[cfg(test)]
mod tests;

use std::collections::BTreeMap;
use std::path::PathBuf;

pub use reader::{RecordingHead, RecordingReader, fuzz_recording};
pub use recorded::{
    Damage, DamageReason, Entry, ImageMessage, JsonMessage, OtherMessage, PoseMessage, RawMessage,
    Recorded, RecordedAttachment, RecordedMetadata, Recording, TransformMessage,
};
pub use writer::{FLUSH_INTERVAL, Recorder, foxglove_time};

#[cfg(doc)]
use crate::time::Timestamp;

/// Name of the metadata record that holds [`RecordingHeader::metadata`].
pub const HEADER_METADATA_NAME: &str = "yardmaster.recording";

/// What a recording says about itself, written at its start.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RecordingHeader {
    /// The writing program and its version (the MCAP header's `library`), e.g. `yardmaster 0.1.0`.
    pub library: String,
    /// Free-form facts about the run (wall-clock start, git revision, lab file), written as the
    /// metadata record [`HEADER_METADATA_NAME`].
    pub metadata: BTreeMap<String, String>,
}

/// A failure to write a recording, or to open one for reading.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("cannot create the recording file {path}: {source}")]
    Create {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The file cannot be opened for reading, or exists and is not to be replaced.
    #[error(transparent)]
    File(#[from] crate::io::files::FileError),
    #[error("writing {what} to the recording failed: {source}")]
    Write {
        /// What was being written, e.g. `the message on topic '/camera/0'`.
        what: String,
        source: mcap::McapError,
    },
    #[error("flushing the recording failed: {source}")]
    Flush { source: mcap::McapError },
    #[error("finishing the recording (summary and footer) failed: {source}")]
    Finish { source: mcap::McapError },
    #[error("flushing the finished recording to its file failed: {source}")]
    FinalFlush { source: std::io::Error },
    #[error(
        "the time of {what}, {t_ns} ns, is outside what MCAP and Foxglove can store \
         (0 to {max_ns} ns on the run clock)"
    )]
    TimeOutOfRange {
        what: String,
        t_ns: i64,
        max_ns: i64,
    },
    #[error(
        "topic '{topic}' already carries {registered} messages, it cannot also carry {requested} \
         messages: use another topic"
    )]
    TopicConflict {
        topic: String,
        registered: String,
        requested: String,
    },
    #[error("the message for topic '{topic}' does not serialize to JSON: {source}")]
    Json {
        topic: String,
        source: serde_json::Error,
    },
    #[error(
        "the message for topic '{topic}' serializes to JSON that is not an object; \
         Foxglove needs one object per message"
    )]
    JsonNotObject { topic: String },
    #[error("the message for topic '{topic}' does not encode as protobuf: {source}")]
    Protobuf {
        topic: String,
        source: prost::EncodeError,
    },
    #[error("the foxglove crate has no schema for {type_name}")]
    NoSchema { type_name: &'static str },
    #[error("metadata name '{name}' is reserved for the recording header")]
    ReservedMetadataName { name: String },
}

impl RecordingError {
    /// Whether the fault is the input's (a file that cannot be read, or exists and is not to be
    /// replaced), not the world's (a disk that fails a write).
    pub fn is_input(&self) -> bool {
        matches!(self, RecordingError::File(error) if error.is_input())
    }
}
