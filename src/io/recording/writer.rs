//! [`Recorder`]: the MCAP writer of a run.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use foxglove::schemas::{
    CameraCalibration, CompressedImage, FrameTransform, Log, Pose, PoseInFrame, SceneUpdate,
};
use mcap::records::{MessageHeader, Metadata};
use mcap::{Attachment, Compression, WriteOptions};
use nalgebra::{Isometry3, UnitQuaternion};
use serde::Serialize;

use super::codec::{self, ChannelKind, JPEG_FORMAT, RawBytes, SchemaRecord};
use super::{HEADER_METADATA_NAME, RecordingError, RecordingHeader};
use crate::io::files::{FileError, Overwrite};
use crate::time::{Duration, Timestamp};

/// The longest a written message waits in memory before [`Recorder::flush_if_due`] writes it out.
pub const FLUSH_INTERVAL: Duration = Duration::from_ms(1000);

/// Target uncompressed size of a chunk (the mcap crate's default): large enough that LZ4 and the
/// per-chunk index cost little, small enough to hold a few frames in memory.
const CHUNK_SIZE_BYTES: u64 = 1024 * 1024;

/// An open channel: what it carries, its MCAP id and the sequence number of its next message.
struct OpenChannel {
    kind: ChannelKind,
    id: u16,
    next_sequence: u32,
}

/// Writes a run as an MCAP file to any seekable writer (the writer itself never seeks: chunks are
/// assembled in memory and written whole).
///
/// Every method takes the time of what it records as an argument. Call [`Self::flush_if_due`] with
/// the clock's now regularly (every loop iteration is fine); call [`Self::finish`] at the end.
/// Dropping the recorder finishes the file too, ignoring errors.
pub struct Recorder<W: Write + Seek> {
    mcap: mcap::Writer<W>,
    channels: BTreeMap<String, OpenChannel>,
    last_flush: Option<Timestamp>,
    /// Reused encoding buffer: one allocation for the whole run, not one per message.
    scratch: Vec<u8>,
}

impl Recorder<BufWriter<File>> {
    /// Creates the file at `path` and starts a recording in it. A file already there is refused
    /// ([`FileError::Exists`]) unless `overwrite` is [`Overwrite::Replace`], which truncates it;
    /// the check and the creation are one step, so a file that appears meanwhile is not replaced.
    pub fn create(
        path: &Path,
        overwrite: Overwrite,
        header: RecordingHeader,
    ) -> Result<Self, RecordingError> {
        let mut options = std::fs::OpenOptions::new();
        options.write(true);
        match overwrite {
            Overwrite::Refuse => options.create_new(true),
            Overwrite::Replace => options.create(true).truncate(true),
        };
        let file = options.open(path).map_err(|source| {
            if source.kind() == std::io::ErrorKind::AlreadyExists {
                RecordingError::File(FileError::Exists {
                    path: path.to_owned(),
                })
            } else {
                RecordingError::Create {
                    path: path.to_owned(),
                    source,
                }
            }
        })?;
        Self::new(BufWriter::new(file), header)
    }
}

impl<W: Write + Seek> Recorder<W> {
    /// Starts a recording: writes the MCAP magic, the header, and the header's metadata record.
    pub fn new(writer: W, header: RecordingHeader) -> Result<Self, RecordingError> {
        let options = WriteOptions::new()
            .compression(Some(Compression::Lz4))
            .library(header.library.clone())
            .chunk_size(Some(CHUNK_SIZE_BYTES))
            .disable_seeking(true);
        let mcap = options
            .create(writer)
            .map_err(|source| RecordingError::Write {
                what: "the file header".to_owned(),
                source,
            })?;
        let mut recorder = Self {
            mcap,
            channels: BTreeMap::new(),
            last_flush: None,
            scratch: Vec::new(),
        };
        recorder.write_metadata(HEADER_METADATA_NAME, header.metadata)?;
        Ok(recorder)
    }

    /// Attaches a file, e.g. the layout TOML or a camera calibration, logged at `t`.
    pub fn attach(
        &mut self,
        name: &str,
        media_type: &str,
        bytes: &[u8],
        t: Timestamp,
    ) -> Result<(), RecordingError> {
        let what = || format!("the attachment '{name}'");
        let t_ns = codec::log_time_ns(t, what)?;
        let attachment = Attachment {
            log_time: t_ns,
            create_time: t_ns,
            name: name.to_owned(),
            media_type: media_type.to_owned(),
            data: bytes.into(),
        };
        self.mcap
            .attach(&attachment)
            .map_err(|source| RecordingError::Write {
                what: what(),
                source,
            })
    }

    /// Writes a metadata record: named key-value pairs about the run.
    pub fn metadata(
        &mut self,
        name: &str,
        entries: BTreeMap<String, String>,
    ) -> Result<(), RecordingError> {
        if name == HEADER_METADATA_NAME {
            return Err(RecordingError::ReservedMetadataName {
                name: name.to_owned(),
            });
        }
        self.write_metadata(name, entries)
    }

    /// Records a JPEG camera frame as a `foxglove.CompressedImage` logged at its capture time.
    pub fn compressed_image(
        &mut self,
        topic: &str,
        frame_id: &str,
        t_capture: Timestamp,
        jpeg: &[u8],
    ) -> Result<(), RecordingError> {
        let message = CompressedImage {
            timestamp: Some(codec::foxglove_time(t_capture, || on_topic(topic))?),
            frame_id: frame_id.to_owned(),
            data: foxglove::bytes::Bytes::copy_from_slice(jpeg),
            format: JPEG_FORMAT.to_owned(),
        };
        self.write_protobuf(topic, ChannelKind::Image, t_capture, &message)
    }

    /// Records sensor bytes exactly as they arrived (e.g. a Marvelmind serial chunk), logged at
    /// their arrival time.
    pub fn raw_bytes(
        &mut self,
        topic: &str,
        t_arrival: Timestamp,
        bytes: &[u8],
    ) -> Result<(), RecordingError> {
        let message = RawBytes {
            data: bytes.to_vec(),
        };
        self.write_protobuf(topic, ChannelKind::Raw, t_arrival, &message)
    }

    /// Records any value that serializes to a JSON object, logged at `t_log`, on a channel whose
    /// schema is named `schema_name` (e.g. `yardmaster.Measurement`) and holds `T`'s JSON Schema
    /// (written with the channel, when its first message is).
    ///
    /// Floats are written in their shortest exact form, so they read back bit for bit.
    pub fn json<T: Serialize + schemars::JsonSchema + ?Sized>(
        &mut self,
        topic: &str,
        schema_name: &str,
        t_log: Timestamp,
        value: &T,
    ) -> Result<(), RecordingError> {
        let kind = ChannelKind::Json {
            schema_name: schema_name.to_owned(),
        };
        let mut data = std::mem::take(&mut self.scratch);
        data.clear();
        let encoded = serde_json::to_writer(&mut data, value)
            .map_err(|source| RecordingError::Json {
                topic: topic.to_owned(),
                source,
            })
            .and_then(|()| match data.first() {
                Some(b'{') => Ok(()),
                _ => Err(RecordingError::JsonNotObject {
                    topic: topic.to_owned(),
                }),
            });
        let written = encoded.and_then(|()| {
            self.write_message(topic, kind, t_log, &data, || {
                Ok(codec::json_schema::<T>(schema_name))
            })
        });
        self.scratch = data;
        written
    }

    /// Records a pose on the yard floor as a `foxglove.PoseInFrame` in frame `frame_id`: position
    /// in metres (z = 0), heading as a rotation about +z.
    pub fn pose(
        &mut self,
        topic: &str,
        frame_id: &str,
        t: Timestamp,
        x_mm: f64,
        y_mm: f64,
        heading_rad: f64,
    ) -> Result<(), RecordingError> {
        let heading = UnitQuaternion::from_euler_angles(0.0, 0.0, heading_rad);
        let message = PoseInFrame {
            timestamp: Some(codec::foxglove_time(t, || on_topic(topic))?),
            frame_id: frame_id.to_owned(),
            pose: Some(Pose {
                position: Some(codec::vector_m(x_mm, y_mm, 0.0)),
                orientation: Some(codec::quaternion(&heading)),
            }),
        };
        self.write_protobuf(topic, ChannelKind::Pose, t, &message)
    }

    /// Records where frame `child_frame_id` is in frame `parent_frame_id` (e.g. a camera in the
    /// yard) as a `foxglove.FrameTransform`; the translation of `parent_from_child_mm` is in mm.
    pub fn frame_transform(
        &mut self,
        topic: &str,
        parent_frame_id: &str,
        child_frame_id: &str,
        t: Timestamp,
        parent_from_child_mm: &Isometry3<f64>,
    ) -> Result<(), RecordingError> {
        let translation_mm = &parent_from_child_mm.translation.vector;
        let message = FrameTransform {
            timestamp: Some(codec::foxglove_time(t, || on_topic(topic))?),
            parent_frame_id: parent_frame_id.to_owned(),
            child_frame_id: child_frame_id.to_owned(),
            translation: Some(codec::vector_m(
                translation_mm.x,
                translation_mm.y,
                translation_mm.z,
            )),
            rotation: Some(codec::quaternion(&parent_from_child_mm.rotation)),
        };
        self.write_protobuf(topic, ChannelKind::Transform, t, &message)
    }

    /// Records a `foxglove.SceneUpdate` (entities drawn in Foxglove's 3-D panel; its geometry in
    /// metres, as Foxglove expects), logged at `t`.
    pub fn scene_update(
        &mut self,
        topic: &str,
        t: Timestamp,
        update: &SceneUpdate,
    ) -> Result<(), RecordingError> {
        self.write_protobuf(topic, ChannelKind::Scene, t, update)
    }

    /// Records a camera's intrinsics as a `foxglove.CameraCalibration`, logged at `t` (its
    /// `frame_id` names the frame its images are in).
    pub fn camera_calibration(
        &mut self,
        topic: &str,
        t: Timestamp,
        calibration: &CameraCalibration,
    ) -> Result<(), RecordingError> {
        self.write_protobuf(topic, ChannelKind::CameraCalibration, t, calibration)
    }

    /// Records a line of text as a `foxglove.Log` at `level` from `name`, logged at `t`.
    pub fn log(
        &mut self,
        topic: &str,
        t: Timestamp,
        level: foxglove::schemas::log::Level,
        name: &str,
        text: &str,
    ) -> Result<(), RecordingError> {
        let message = Log {
            timestamp: Some(codec::foxglove_time(t, || on_topic(topic))?),
            level: level as i32,
            message: text.to_owned(),
            name: name.to_owned(),
            file: String::new(),
            line: 0,
        };
        self.write_protobuf(topic, ChannelKind::Log, t, &message)
    }

    /// Ends the current chunk and flushes the writer if [`FLUSH_INTERVAL`] has passed since the last
    /// flush (or there has been none); says whether it flushed.
    pub fn flush_if_due(&mut self, now: Timestamp) -> Result<bool, RecordingError> {
        let due = self
            .last_flush
            .is_none_or(|last| now - last >= FLUSH_INTERVAL);
        if due {
            self.flush(now)?;
        }
        Ok(due)
    }

    /// Ends the current chunk and flushes the writer now: everything recorded so far is then in the
    /// file (in the operating system's hands; not necessarily on the disk).
    pub fn flush(&mut self, now: Timestamp) -> Result<(), RecordingError> {
        self.mcap
            .flush()
            .map_err(|source| RecordingError::Flush { source })?;
        self.last_flush = Some(now);
        Ok(())
    }

    /// Writes the summary section and footer, flushes, and hands back the writer.
    pub fn finish(mut self) -> Result<W, RecordingError> {
        self.mcap
            .finish()
            .map_err(|source| RecordingError::Finish { source })?;
        let mut writer = self.mcap.into_inner();
        writer
            .flush()
            .map_err(|source| RecordingError::FinalFlush { source })?;
        Ok(writer)
    }

    fn write_metadata(
        &mut self,
        name: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<(), RecordingError> {
        let record = Metadata {
            name: name.to_owned(),
            metadata,
        };
        self.mcap
            .write_metadata(&record)
            .map_err(|source| RecordingError::Write {
                what: format!("the metadata '{name}'"),
                source,
            })
    }

    fn write_protobuf(
        &mut self,
        topic: &str,
        kind: ChannelKind,
        t: Timestamp,
        message: &impl prost::Message,
    ) -> Result<(), RecordingError> {
        let mut data = std::mem::take(&mut self.scratch);
        data.clear();
        let written = message
            .encode(&mut data)
            .map_err(|source| RecordingError::Protobuf {
                topic: topic.to_owned(),
                source,
            })
            .and_then(|()| {
                let schema_kind = kind.clone();
                self.write_message(topic, kind, t, &data, move || schema_kind.schema())
            });
        self.scratch = data;
        written
    }

    fn write_message(
        &mut self,
        topic: &str,
        kind: ChannelKind,
        t: Timestamp,
        data: &[u8],
        schema: impl FnOnce() -> Result<SchemaRecord, RecordingError>,
    ) -> Result<(), RecordingError> {
        let t_ns = codec::log_time_ns(t, || on_topic(topic))?;
        let (channel_id, sequence) = self.next_on_channel(topic, kind, schema)?;
        let header = MessageHeader {
            channel_id,
            sequence,
            log_time: t_ns,
            publish_time: t_ns,
        };
        self.mcap
            .write_to_known_channel(&header, data)
            .map_err(|source| RecordingError::Write {
                what: on_topic(topic),
                source,
            })
    }

    /// The channel id of `topic` and the sequence number of its next message; opens the channel
    /// (and writes its `schema`, if new) on first use.
    fn next_on_channel(
        &mut self,
        topic: &str,
        kind: ChannelKind,
        schema: impl FnOnce() -> Result<SchemaRecord, RecordingError>,
    ) -> Result<(u16, u32), RecordingError> {
        if let Some(channel) = self.channels.get_mut(topic) {
            if channel.kind != kind {
                return Err(RecordingError::TopicConflict {
                    topic: topic.to_owned(),
                    registered: channel.kind.describe(),
                    requested: kind.describe(),
                });
            }
            let sequence = channel.next_sequence;
            // Sequence numbers only order a channel's messages; after 2^32 of them they start over.
            channel.next_sequence = sequence.wrapping_add(1);
            return Ok((channel.id, sequence));
        }
        let id = open_channel(&mut self.mcap, topic, &kind, &schema()?)?;
        self.channels.insert(
            topic.to_owned(),
            OpenChannel {
                kind,
                id,
                next_sequence: 1,
            },
        );
        Ok((id, 0))
    }
}

/// Writes the channel record of `topic`, after its schema record unless that is already written.
fn open_channel<W: Write + Seek>(
    mcap: &mut mcap::Writer<W>,
    topic: &str,
    kind: &ChannelKind,
    schema: &SchemaRecord,
) -> Result<u16, RecordingError> {
    let write_error = |source| RecordingError::Write {
        what: format!("the channel of topic '{topic}'"),
        source,
    };
    // The mcap writer writes a schema once and hands back its id on later calls.
    let schema_id = mcap
        .add_schema(&schema.name, schema.encoding, &schema.data)
        .map_err(write_error)?;
    mcap.add_channel(schema_id, topic, kind.message_encoding(), &BTreeMap::new())
        .map_err(write_error)
}

/// The Foxglove `timestamp` of `t`, for a message on `topic` built outside this module (e.g. a
/// scene entity's); a time outside what Foxglove stores is an error naming the topic.
pub fn foxglove_time(
    topic: &str,
    t: Timestamp,
) -> Result<foxglove::schemas::Timestamp, RecordingError> {
    codec::foxglove_time(t, || on_topic(topic))
}

fn on_topic(topic: &str) -> String {
    format!("the message on topic '{topic}'")
}
