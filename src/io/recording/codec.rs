//! The message kinds of a recording: their channels' encodings and schemas, the protobuf messages
//! they are written as, and the conversions between the yard's units (mm, heading) and Foxglove's
//! (metres, quaternions), shared by the writer and the reader.

use std::borrow::Cow;

use foxglove::Encode;
use foxglove::schemas::{CompressedImage, FrameTransform, PoseInFrame, Quaternion, Vector3};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use prost::Message as _;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet};

use super::RecordingError;
use crate::time::{NS_PER_S, Timestamp};

/// Millimetres per metre: the yard works in mm, Foxglove in m.
pub(super) const MM_PER_M: f64 = 1000.0;
/// The `format` of a JPEG `foxglove.CompressedImage`.
pub(super) const JPEG_FORMAT: &str = "jpeg";
/// Message encoding of the protobuf channels.
const PROTOBUF_ENCODING: &str = "protobuf";
/// Message encoding of the JSON channels.
pub(super) const JSON_ENCODING: &str = "json";
/// Schema encoding of the JSON channels.
const JSON_SCHEMA_ENCODING: &str = "jsonschema";
/// The JSON channels' schema: any object. Foxglove needs one; it infers the fields from the data.
const JSON_OBJECT_SCHEMA: &[u8] = br#"{"type":"object"}"#;
/// Protobuf package of the message types defined here.
const PROTO_PACKAGE: &str = "yardmaster";
/// Fully qualified name of the raw sensor bytes message.
pub(super) const RAW_BYTES_SCHEMA_NAME: &str = "yardmaster.RawBytes";
/// The latest run-clock time a Foxglove `Timestamp` holds: `u32::MAX` seconds and change.
pub(super) const MAX_TIME_NS: i64 = (u32::MAX as i64 + 1) * NS_PER_S - 1;

/// What a channel carries; fixed by the first message on its topic.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(super) enum ChannelKind {
    Image,
    Raw,
    Json { schema_name: String },
    Pose,
    Transform,
}

/// A channel's schema as it is written.
pub(super) struct SchemaRecord {
    pub name: String,
    pub encoding: &'static str,
    pub data: Cow<'static, [u8]>,
}

impl ChannelKind {
    /// How this kind reads in error messages.
    pub fn describe(&self) -> String {
        match self {
            ChannelKind::Image => "foxglove.CompressedImage".to_owned(),
            ChannelKind::Raw => RAW_BYTES_SCHEMA_NAME.to_owned(),
            ChannelKind::Json { schema_name } => format!("JSON '{schema_name}'"),
            ChannelKind::Pose => "foxglove.PoseInFrame".to_owned(),
            ChannelKind::Transform => "foxglove.FrameTransform".to_owned(),
        }
    }

    /// The channel's message encoding.
    pub fn message_encoding(&self) -> &'static str {
        match self {
            ChannelKind::Json { .. } => JSON_ENCODING,
            _ => PROTOBUF_ENCODING,
        }
    }

    /// The channel's schema.
    pub fn schema(&self) -> Result<SchemaRecord, RecordingError> {
        match self {
            ChannelKind::Image => foxglove_schema::<CompressedImage>("foxglove.CompressedImage"),
            ChannelKind::Pose => foxglove_schema::<PoseInFrame>("foxglove.PoseInFrame"),
            ChannelKind::Transform => foxglove_schema::<FrameTransform>("foxglove.FrameTransform"),
            ChannelKind::Raw => Ok(SchemaRecord {
                name: RAW_BYTES_SCHEMA_NAME.to_owned(),
                encoding: PROTOBUF_ENCODING,
                data: Cow::Owned(raw_bytes_descriptor_set()),
            }),
            ChannelKind::Json { schema_name } => Ok(SchemaRecord {
                name: schema_name.clone(),
                encoding: JSON_SCHEMA_ENCODING,
                data: Cow::Borrowed(JSON_OBJECT_SCHEMA),
            }),
        }
    }

    /// The kind of a channel read from a file, from its message encoding and schema name; `None`
    /// for channels this module did not write (they are read as [`super::OtherMessage`]s).
    pub fn classify(message_encoding: &str, schema_name: &str) -> Option<ChannelKind> {
        if message_encoding == JSON_ENCODING {
            return Some(ChannelKind::Json {
                schema_name: schema_name.to_owned(),
            });
        }
        if message_encoding != PROTOBUF_ENCODING {
            return None;
        }
        match schema_name {
            "foxglove.CompressedImage" => Some(ChannelKind::Image),
            "foxglove.PoseInFrame" => Some(ChannelKind::Pose),
            "foxglove.FrameTransform" => Some(ChannelKind::Transform),
            RAW_BYTES_SCHEMA_NAME => Some(ChannelKind::Raw),
            _ => None,
        }
    }
}

fn foxglove_schema<T: Encode>(type_name: &'static str) -> Result<SchemaRecord, RecordingError> {
    let schema = T::get_schema().ok_or(RecordingError::NoSchema { type_name })?;
    Ok(SchemaRecord {
        name: schema.name,
        encoding: PROTOBUF_ENCODING,
        data: schema.data,
    })
}

/// Raw sensor bytes as they arrived: `yardmaster.RawBytes { bytes data = 1; }`.
#[derive(Clone, PartialEq, prost::Message)]
pub(super) struct RawBytes {
    #[prost(bytes = "vec", tag = "1")]
    pub data: Vec<u8>,
}

/// The serialized `FileDescriptorSet` of [`RawBytes`]: the schema data of a protobuf channel.
fn raw_bytes_descriptor_set() -> Vec<u8> {
    let data_field = FieldDescriptorProto {
        name: Some("data".to_owned()),
        number: Some(1),
        label: Some(Label::Optional as i32),
        r#type: Some(Type::Bytes as i32),
        json_name: Some("data".to_owned()),
        ..Default::default()
    };
    let file = FileDescriptorProto {
        name: Some("yardmaster/RawBytes.proto".to_owned()),
        package: Some(PROTO_PACKAGE.to_owned()),
        message_type: vec![DescriptorProto {
            name: Some("RawBytes".to_owned()),
            field: vec![data_field],
            ..Default::default()
        }],
        syntax: Some("proto3".to_owned()),
        ..Default::default()
    };
    FileDescriptorSet { file: vec![file] }.encode_to_vec()
}

/// The MCAP log time of `t`: unsigned nanoseconds.
pub(super) fn log_time_ns(
    t: Timestamp,
    what: impl FnOnce() -> String,
) -> Result<u64, RecordingError> {
    u64::try_from(t.t_ns).map_err(|_| RecordingError::TimeOutOfRange {
        what: what(),
        t_ns: t.t_ns,
        max_ns: MAX_TIME_NS,
    })
}

/// The Foxglove `timestamp` field of `t`.
pub(super) fn foxglove_time(
    t: Timestamp,
    what: impl Fn() -> String,
) -> Result<foxglove::schemas::Timestamp, RecordingError> {
    let out_of_range = || RecordingError::TimeOutOfRange {
        what: what(),
        t_ns: t.t_ns,
        max_ns: MAX_TIME_NS,
    };
    if t.t_ns < 0 {
        return Err(out_of_range());
    }
    let sec = u32::try_from(t.t_ns / NS_PER_S).map_err(|_| out_of_range())?;
    let nsec = u32::try_from(t.t_ns % NS_PER_S).map_err(|_| out_of_range())?;
    foxglove::schemas::Timestamp::new_checked(sec, nsec).ok_or_else(out_of_range)
}

/// A Foxglove vector in metres from one in millimetres.
pub(super) fn vector_m(x_mm: f64, y_mm: f64, z_mm: f64) -> Vector3 {
    Vector3 {
        x: x_mm / MM_PER_M,
        y: y_mm / MM_PER_M,
        z: z_mm / MM_PER_M,
    }
}

/// A Foxglove quaternion from a rotation.
pub(super) fn quaternion(rotation: &UnitQuaternion<f64>) -> Quaternion {
    Quaternion {
        x: rotation.i,
        y: rotation.j,
        z: rotation.k,
        w: rotation.w,
    }
}

/// The rotation a Foxglove quaternion stands for, normalised (a zero quaternion gives NaNs).
pub(super) fn rotation(q: &Quaternion) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z))
}

/// A rigid transform in millimetres from a Foxglove translation (metres) and rotation.
pub(super) fn isometry_mm(translation_m: &Vector3, rotation_q: &Quaternion) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(
            translation_m.x * MM_PER_M,
            translation_m.y * MM_PER_M,
            translation_m.z * MM_PER_M,
        ),
        rotation(rotation_q),
    )
}
