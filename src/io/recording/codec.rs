//! The message kinds of a recording: their channels' encodings and schemas, the protobuf messages
//! they are written as, and the conversions between the yard's units (mm, heading) and Foxglove's
//! (metres, quaternions), shared by the writer and the reader.

use std::borrow::Cow;

use foxglove::Encode;
use foxglove::schemas::{
    CameraCalibration, CompressedImage, FrameTransform, Log, PoseInFrame, Quaternion, SceneUpdate,
    Vector3,
};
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
    Json {
        schema_name: String,
    },
    Pose,
    Transform,
    /// `foxglove.SceneUpdate`: the plan, the locomotives and the fixes drawn in 3-D.
    Scene,
    CameraCalibration,
    /// `foxglove.Log`: the events as log lines.
    Log,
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
            ChannelKind::Scene => "foxglove.SceneUpdate".to_owned(),
            ChannelKind::CameraCalibration => "foxglove.CameraCalibration".to_owned(),
            ChannelKind::Log => "foxglove.Log".to_owned(),
        }
    }

    /// The channel's message encoding.
    pub fn message_encoding(&self) -> &'static str {
        match self {
            ChannelKind::Json { .. } => JSON_ENCODING,
            _ => PROTOBUF_ENCODING,
        }
    }

    /// The schema of a protobuf channel (a JSON channel's is its messages' type's, [`json_schema`]).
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
            ChannelKind::Scene => foxglove_schema::<SceneUpdate>("foxglove.SceneUpdate"),
            ChannelKind::CameraCalibration => {
                foxglove_schema::<CameraCalibration>("foxglove.CameraCalibration")
            }
            ChannelKind::Log => foxglove_schema::<Log>("foxglove.Log"),
            // The type of a JSON channel's messages gives its schema ([`json_schema`]); its kind
            // alone does not.
            ChannelKind::Json { .. } => Err(RecordingError::NoSchema {
                type_name: "a JSON channel, without its message type",
            }),
        }
    }

    /// The kind of a channel read from a file, from its message encoding and schema name; `None`
    /// for channels read as [`super::OtherMessage`]s: those this module did not write, and the
    /// scene, camera calibration and log channels, which only Foxglove reads.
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

/// The JSON Schema (draft 7) of `T` as it serialises, every subschema written in place: the
/// schema record of a JSON channel, which Foxglove reads the fields from and a validator checks
/// the messages against.
pub(super) fn json_schema<T: schemars::JsonSchema + ?Sized>(schema_name: &str) -> SchemaRecord {
    let generator = schemars::generate::SchemaSettings::draft07()
        .with(|settings| {
            settings.inline_subschemas = true;
            settings.contract = schemars::generate::Contract::Serialize;
        })
        .into_generator();
    let mut schema = generator.into_root_schema_for::<T>().to_value();
    foxglove_readable(&mut schema);
    SchemaRecord {
        name: schema_name.to_owned(),
        encoding: JSON_SCHEMA_ENCODING,
        data: Cow::Owned(schema.to_string().into_bytes()),
    }
}

/// Rewrites a JSON Schema, without changing what it admits, into the subset Foxglove's JSON
/// Schema reader takes (it names a field's type from its `type` alone, refuses a `oneOf` but of
/// numbers, a field without a `type` and arrays of arrays, and leaves out a field of several types):
/// - a `oneOf` of strings (an enum of unit variants with doc comments) becomes one string `enum`;
/// - a `oneOf` of an externally tagged enum's variants (each an object of its own single required
///   key, or a distinct string) becomes an `anyOf` (the same, as they exclude each other) with
///   the `type`s of the variants and, for the object variants, every variant's key among the
///   `properties`, so Foxglove shows each variant's fields;
/// - `anyOf [X, null]` (an `Option`) becomes X with `null` among its types;
/// - an array of arrays is typed `["array", "boolean"]` and `not` boolean, which Foxglove leaves
///   out as a field of several types while a validator still admits only the arrays.
pub(super) fn foxglove_readable(schema: &mut serde_json::Value) {
    use serde_json::{Value, json};
    let Value::Object(node) = schema else {
        return;
    };
    for key in ["oneOf", "anyOf"] {
        if let Some(Value::Array(alternatives)) = node.get_mut(key) {
            alternatives.iter_mut().for_each(foxglove_readable);
        }
    }
    if let Some(Value::Object(properties)) = node.get_mut("properties") {
        properties.values_mut().for_each(foxglove_readable);
    }
    for key in ["items", "additionalProperties"] {
        if let Some(sub) = node.get_mut(key) {
            foxglove_readable(sub);
        }
    }
    let optional = match node.get("anyOf") {
        Some(Value::Array(alternatives))
            if !node.contains_key("type") && alternatives.len() == 2 =>
        {
            alternatives
                .iter()
                .position(|a| *a == json!({"type": "null"}))
                .and_then(|null_at| match &alternatives[1 - null_at] {
                    Value::Object(inner) => match inner.get("type") {
                        Some(Value::String(_)) => Some(inner.clone()),
                        _ => None,
                    },
                    _ => None,
                })
        }
        _ => None,
    };
    if let Some(inner) = optional {
        node.remove("anyOf");
        let inner_type = inner.get("type").cloned().unwrap_or(Value::Null);
        for (k, v) in inner {
            node.entry(k).or_insert(v);
        }
        node.insert("type".to_owned(), json!([inner_type, "null"]));
    }
    if let Some(Value::Array(alternatives)) = node.get("oneOf").cloned() {
        let strings: Option<Vec<Value>> = alternatives
            .iter()
            .map(|a| {
                (a.get("type") == Some(&json!("string")))
                    .then(|| a.get("const").cloned().map(|c| vec![c]))
                    .flatten()
                    .or_else(|| a.get("enum").and_then(Value::as_array).cloned())
            })
            .collect::<Option<Vec<Vec<Value>>>>()
            .map(|v| v.into_iter().flatten().collect());
        if let Some(values) = strings {
            node.remove("oneOf");
            node.insert("type".to_owned(), json!("string"));
            node.insert("enum".to_owned(), Value::Array(values));
        } else if let Some((types, properties)) = tagged_variants(&alternatives) {
            node.remove("oneOf");
            node.insert("anyOf".to_owned(), Value::Array(alternatives));
            node.insert(
                "type".to_owned(),
                if types.len() == 1 {
                    json!(types[0])
                } else {
                    json!(types)
                },
            );
            if !properties.is_empty() {
                node.insert("properties".to_owned(), Value::Object(properties));
            }
        }
    }
    let is_array = node.get("type") == Some(&json!("array"));
    let items_are_arrays = node
        .get("items")
        .and_then(|items| items.get("type"))
        .is_some_and(|t| *t == json!("array"));
    if is_array && items_are_arrays {
        node.insert("type".to_owned(), json!(["array", "boolean"]));
        node.insert("not".to_owned(), json!({"type": "boolean"}));
    }
}

/// The types (`"object"`, `"string"`, sorted) and the merged properties of an externally tagged
/// enum's variants; `None` unless the variants exclude each other: each an object with exactly
/// one property, required, and no others, or a string constant, all keys and constants distinct.
fn tagged_variants(
    alternatives: &[serde_json::Value],
) -> Option<(
    Vec<&'static str>,
    serde_json::Map<String, serde_json::Value>,
)> {
    use serde_json::Value;
    let mut properties = serde_json::Map::new();
    let mut constants = Vec::new();
    for alternative in alternatives {
        match alternative.get("type")?.as_str()? {
            "string" => {
                let values = match (alternative.get("const"), alternative.get("enum")) {
                    (Some(c), _) => vec![c.clone()],
                    (None, Some(Value::Array(values))) => values.clone(),
                    _ => return None,
                };
                for value in values {
                    if constants.contains(&value) {
                        return None;
                    }
                    constants.push(value);
                }
            }
            "object" => {
                let Some(Value::Object(own)) = alternative.get("properties") else {
                    return None;
                };
                let (key, sub) = own.iter().next().filter(|_| own.len() == 1)?;
                let closed = alternative.get("additionalProperties") == Some(&Value::Bool(false));
                let required = alternative.get("required") == Some(&serde_json::json!([key]));
                if !closed || !required || properties.contains_key(key) {
                    return None;
                }
                properties.insert(key.clone(), sub.clone());
            }
            _ => return None,
        }
    }
    let mut types = Vec::new();
    if !properties.is_empty() {
        types.push("object");
    }
    if !constants.is_empty() {
        types.push("string");
    }
    Some((types, properties))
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
