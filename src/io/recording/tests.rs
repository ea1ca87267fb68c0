#![allow(clippy::unwrap_used, reason = "tests")]

use std::collections::BTreeMap;
use std::io::{BufWriter, Cursor, Seek, SeekFrom, Write};
use std::sync::{Arc, Mutex};

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::*;
use crate::io::files::Overwrite;
use crate::time::{Duration, Timestamp};

/// Bytes of the MCAP magic.
const MAGIC_BYTES: usize = 8;
/// Bytes of a record's opcode and length prefix.
const PREFIX_BYTES: usize = 9;

/// A serde value with floats that only an exact round trip keeps.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
struct Sample {
    name: String,
    x_mm: f64,
    values: Vec<f64>,
}

fn awkward_sample() -> Sample {
    Sample {
        name: "µ-loco \"7\"".to_owned(),
        x_mm: 0.1 + 0.2,
        values: vec![
            1e-300,
            f64::MAX,
            f64::MIN_POSITIVE,
            5e-324,
            -0.0,
            std::f64::consts::PI,
            123_456_789.012_345_67,
        ],
    }
}

fn header() -> RecordingHeader {
    RecordingHeader {
        library: "yardmaster test".to_owned(),
        metadata: BTreeMap::from([("run".to_owned(), "42".to_owned())]),
    }
}

fn t_ms(ms: i64) -> Timestamp {
    Timestamp::from_ms(ms)
}

fn camera_pose() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(1250.5, -300.25, 2800.0),
        UnitQuaternion::from_euler_angles(3.0, 0.1, -1.2),
    )
}

/// Writes one message of every kind (and an attachment and metadata) to `recorder`.
fn record_every_kind<W: Write + Seek>(recorder: &mut Recorder<W>) {
    recorder
        .attach("layout.toml", "application/toml", b"[track]\n", t_ms(0))
        .unwrap();
    recorder
        .metadata(
            "lab",
            BTreeMap::from([("cameras".to_owned(), "4".to_owned())]),
        )
        .unwrap();
    recorder
        .compressed_image(
            "/camera/0",
            "camera_0",
            t_ms(10),
            &[0xFF, 0xD8, 0, 1, 0xFF, 0xD9],
        )
        .unwrap();
    recorder
        .raw_bytes("/marvelmind/raw", t_ms(11), &[0xFF, 0x47, 0x11, 0x00, 0x16])
        .unwrap();
    recorder
        .json(
            "/fusion/sample",
            "yardmaster.Sample",
            t_ms(12),
            &awkward_sample(),
        )
        .unwrap();
    recorder
        .pose("/loco/7/pose", "yard", t_ms(13), 1234.5, -678.25, 2.5)
        .unwrap();
    recorder
        .frame_transform("/tf", "yard", "camera_0", t_ms(14), &camera_pose())
        .unwrap();
}

fn finished_every_kind() -> Vec<u8> {
    let mut recorder = Recorder::new(Cursor::new(Vec::new()), header()).unwrap();
    record_every_kind(&mut recorder);
    recorder.finish().unwrap().into_inner()
}

/// A writer whose bytes the test can look at while a recorder owns it.
#[derive(Clone, Default)]
struct SharedBuffer(Arc<Mutex<Cursor<Vec<u8>>>>);

impl SharedBuffer {
    fn bytes(&self) -> Vec<u8> {
        self.0.lock().unwrap().get_ref().clone()
    }
}

impl Write for SharedBuffer {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().write(buf)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Seek for SharedBuffer {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.0.lock().unwrap().seek(pos)
    }
}

/// The top-level records after the magic: (offset, opcode, body length).
fn top_level_records(bytes: &[u8]) -> Vec<(usize, u8, usize)> {
    let mut records = Vec::new();
    let mut at = MAGIC_BYTES;
    while at + PREFIX_BYTES <= bytes.len() {
        let len = u64::from_le_bytes(bytes[at + 1..at + PREFIX_BYTES].try_into().unwrap());
        let len = usize::try_from(len).unwrap();
        records.push((at, bytes[at], len));
        at += PREFIX_BYTES + len;
    }
    records
}

#[test]
fn every_kind_round_trips_exactly() {
    let recording = Recording::from_bytes(&finished_every_kind());

    assert_eq!(recording.damage, None);
    assert_eq!(recording.header, header());
    assert_eq!(
        recording.attachments,
        vec![RecordedAttachment {
            name: "layout.toml".to_owned(),
            media_type: "application/toml".to_owned(),
            t: t_ms(0),
            data: b"[track]\n".to_vec(),
        }]
    );
    assert_eq!(
        recording.metadata,
        vec![RecordedMetadata {
            name: "lab".to_owned(),
            entries: BTreeMap::from([("cameras".to_owned(), "4".to_owned())]),
        }]
    );
    let [image, raw, json, pose, transform] = recording.messages.as_slice() else {
        panic!("expected 5 messages, got {:?}", recording.messages);
    };
    assert_eq!(
        image,
        &Recorded::Image(ImageMessage {
            topic: "/camera/0".to_owned(),
            frame_id: "camera_0".to_owned(),
            t: t_ms(10),
            jpeg: vec![0xFF, 0xD8, 0, 1, 0xFF, 0xD9],
        })
    );
    assert_eq!(
        raw,
        &Recorded::Raw(RawMessage {
            topic: "/marvelmind/raw".to_owned(),
            t: t_ms(11),
            bytes: vec![0xFF, 0x47, 0x11, 0x00, 0x16],
        })
    );
    let Recorded::Json(json) = json else {
        panic!("expected JSON, got {json:?}");
    };
    assert_eq!(json.schema_name, "yardmaster.Sample");
    assert_eq!(json.t, t_ms(12));
    let sample: Sample = json.deserialize().unwrap();
    let expected = awkward_sample();
    assert_eq!(sample.x_mm.to_bits(), expected.x_mm.to_bits());
    let bits = |values: &[f64]| values.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&sample.values), bits(&expected.values));
    assert_eq!(sample.name, expected.name);

    let Recorded::Pose(pose) = pose else {
        panic!("expected a pose, got {pose:?}");
    };
    assert_eq!(
        (pose.topic.as_str(), pose.frame_id.as_str()),
        ("/loco/7/pose", "yard")
    );
    assert_eq!(pose.t, t_ms(13));
    assert!((pose.x_mm - 1234.5).abs() < 1e-9, "{}", pose.x_mm);
    assert!((pose.y_mm + 678.25).abs() < 1e-9, "{}", pose.y_mm);
    assert!(
        (pose.heading_rad - 2.5).abs() < 1e-12,
        "{}",
        pose.heading_rad
    );

    let Recorded::Transform(transform) = transform else {
        panic!("expected a transform, got {transform:?}");
    };
    assert_eq!(transform.parent_frame_id, "yard");
    assert_eq!(transform.child_frame_id, "camera_0");
    assert_eq!(transform.t, t_ms(14));
    let error = transform.parent_from_child_mm.inverse() * camera_pose();
    assert!(error.translation.vector.norm() < 1e-9);
    assert!(error.rotation.angle() < 1e-12);
}

#[test]
fn file_is_valid_mcap_for_the_mcap_crate() {
    let mut recorder = Recorder::new(Cursor::new(Vec::new()), header()).unwrap();
    record_every_kind(&mut recorder);
    // A second camera topic: a second channel, but no second schema.
    recorder
        .compressed_image("/camera/1", "camera_1", t_ms(20), &[0xFF, 0xD8, 0xFF, 0xD9])
        .unwrap();
    let bytes = recorder.finish().unwrap().into_inner();

    let topics: Vec<String> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|message| message.unwrap().channel.topic.clone())
        .collect();
    assert_eq!(
        topics,
        [
            "/camera/0",
            "/marvelmind/raw",
            "/fusion/sample",
            "/loco/7/pose",
            "/tf",
            "/camera/1"
        ]
    );

    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let stats = summary.stats.unwrap();
    assert_eq!(stats.message_count, 6);
    assert_eq!(stats.channel_count, 6);
    assert_eq!(stats.schema_count, 5);
    assert_eq!(stats.attachment_count, 1);
    assert_eq!(stats.metadata_count, 2, "the header's and the 'lab' record");
    assert_eq!(
        (stats.message_start_time, stats.message_end_time),
        (10_000_000, 20_000_000)
    );

    let schema_of = |topic: &str| {
        let channel = summary
            .channels
            .values()
            .find(|channel| channel.topic == topic)
            .unwrap();
        let schema = channel.schema.as_ref().unwrap();
        (
            channel.message_encoding.clone(),
            schema.name.clone(),
            schema.encoding.clone(),
            schema.data.to_vec(),
        )
    };
    let (encoding, name, schema_encoding, _) = schema_of("/camera/0");
    assert_eq!(
        (encoding.as_str(), name.as_str()),
        ("protobuf", "foxglove.CompressedImage")
    );
    assert_eq!(schema_encoding, "protobuf");
    assert_eq!(schema_of("/loco/7/pose").1, "foxglove.PoseInFrame");
    assert_eq!(schema_of("/tf").1, "foxglove.FrameTransform");
    let (encoding, name, schema_encoding, data) = schema_of("/fusion/sample");
    assert_eq!(
        (encoding.as_str(), name.as_str(), schema_encoding.as_str()),
        ("json", "yardmaster.Sample", "jsonschema")
    );
    // The JSON Schema of the recorded type: its fields, their types, all required.
    let schema: serde_json::Value = serde_json::from_slice(&data).unwrap();
    assert_eq!(schema["type"], "object");
    assert_eq!(schema["properties"]["x_mm"]["type"], "number");
    assert_eq!(schema["properties"]["values"]["items"]["type"], "number");
    assert_eq!(
        schema["required"],
        serde_json::json!(["name", "x_mm", "values"])
    );

    // The raw bytes schema is a valid descriptor set of a message with one bytes field.
    let (encoding, name, schema_encoding, data) = schema_of("/marvelmind/raw");
    assert_eq!(
        (encoding.as_str(), name.as_str(), schema_encoding.as_str()),
        ("protobuf", "yardmaster.RawBytes", "protobuf")
    );
    let descriptors =
        <prost_types::FileDescriptorSet as prost::Message>::decode(&data[..]).unwrap();
    let file = &descriptors.file[0];
    assert_eq!(file.package.as_deref(), Some("yardmaster"));
    let message = &file.message_type[0];
    assert_eq!(message.name.as_deref(), Some("RawBytes"));
    assert_eq!(message.field[0].name.as_deref(), Some("data"));
    assert_eq!(
        message.field[0].r#type,
        Some(prost_types::field_descriptor_proto::Type::Bytes as i32)
    );
}

#[test]
fn flush_if_due_writes_out_everything_so_far_once_a_second() {
    let buffer = SharedBuffer::default();
    // A large buffered writer: nothing reaches the buffer unless the recorder flushes it.
    let writer = BufWriter::with_capacity(1 << 20, buffer.clone());
    let mut recorder = Recorder::new(writer, header()).unwrap();
    let t0 = t_ms(5_000);

    assert!(recorder.flush_if_due(t0).unwrap(), "the first call flushes");
    recorder.raw_bytes("/serial", t0, b"abc").unwrap();
    let half_second = t0 + Duration::from_ms(500);
    assert!(!recorder.flush_if_due(half_second).unwrap());
    let unflushed = Recording::from_bytes(&buffer.bytes());
    assert!(unflushed.messages.is_empty(), "{unflushed:?}");

    recorder.raw_bytes("/serial", half_second, b"def").unwrap();
    let one_second = t0 + FLUSH_INTERVAL;
    assert!(recorder.flush_if_due(one_second).unwrap());

    let flushed = buffer.bytes();
    let recording = Recording::from_bytes(&flushed);
    let bytes: Vec<(Timestamp, Vec<u8>)> = recording
        .messages
        .iter()
        .map(|message| match message {
            Recorded::Raw(raw) => (raw.t, raw.bytes.clone()),
            other => panic!("unexpected {other:?}"),
        })
        .collect();
    assert_eq!(
        bytes,
        [(t0, b"abc".to_vec()), (half_second, b"def".to_vec())]
    );
    assert_eq!(recording.header, header());
    assert_eq!(
        recording.damage,
        Some(Damage {
            offset_bytes: flushed.len() as u64,
            messages_read: 2,
            reason: DamageReason::Unfinished,
        })
    );
}

#[test]
fn every_prefix_reads_back_a_prefix_up_to_its_last_complete_chunk() {
    let buffer = SharedBuffer::default();
    let mut recorder = Recorder::new(buffer.clone(), header()).unwrap();
    // (bytes written, messages written) at each flush.
    let mut flushes = vec![(buffer.bytes().len(), 0)];
    let mut written = 0;
    let mut snapshots = Vec::new();
    for second in 0..4 {
        let t = t_ms(second * 1000);
        recorder
            .compressed_image(
                "/camera/0",
                "camera_0",
                t,
                &[0xFF, 0xD8, 7, 7, 7, 0xFF, 0xD9],
            )
            .unwrap();
        recorder
            .raw_bytes("/serial", t, &[second as u8; 5])
            .unwrap();
        recorder
            .json("/fusion/sample", "yardmaster.Sample", t, &awkward_sample())
            .unwrap();
        recorder
            .pose("/loco/7/pose", "yard", t, 1.0, 2.0, 0.5)
            .unwrap();
        written += 4;
        if second == 1 {
            recorder
                .attach("calibration.toml", "application/toml", b"fx = 1.0", t)
                .unwrap();
        }
        assert!(recorder.flush_if_due(t).unwrap());
        let flushed = buffer.bytes();
        snapshots.push(flushed.clone());
        flushes.push((flushed.len(), written));
    }
    recorder.finish().unwrap();
    let file = buffer.bytes();
    let complete = Recording::from_bytes(&file);
    assert_eq!(complete.damage, None);
    assert_eq!(complete.messages.len(), written);
    // The writer only appends: what a flush wrote out is how the finished file starts.
    for snapshot in &snapshots {
        assert!(file.starts_with(snapshot));
    }

    for len in 0..file.len() {
        let prefix = Recording::from_bytes(&file[..len]);
        let read = prefix.messages.len();
        assert_eq!(prefix.messages, complete.messages[..read], "prefix {len}");
        let damage = prefix.damage.as_ref().unwrap();
        assert!(damage.offset_bytes <= len as u64, "prefix {len}: {damage}");
        assert_eq!(damage.messages_read, read as u64, "prefix {len}");
        // At least everything flushed within the prefix, at most what was flushed next.
        let floor = flushes.iter().filter(|f| f.0 <= len).map(|f| f.1).max();
        let ceiling = flushes.iter().find(|f| f.0 >= len).map_or(written, |f| f.1);
        assert!(
            floor.unwrap_or(0) <= read && read <= ceiling,
            "prefix {len}: {read}"
        );
        if let Some(&(flushed_len, _)) = flushes.iter().find(|f| f.0 == len) {
            assert_eq!(damage.reason, DamageReason::Unfinished, "prefix {len}");
            assert_eq!(damage.offset_bytes, flushed_len as u64);
        }
    }
}

#[test]
fn a_corrupt_byte_in_a_chunk_stops_reading_at_that_chunk() {
    let mut recorder = Recorder::new(Cursor::new(Vec::new()), header()).unwrap();
    recorder
        .raw_bytes("/serial", t_ms(0), b"first chunk")
        .unwrap();
    recorder.flush(t_ms(0)).unwrap();
    for i in 0..20u8 {
        recorder.raw_bytes("/serial", t_ms(1000), &[i; 32]).unwrap();
    }
    let file = recorder.finish().unwrap().into_inner();
    let chunks: Vec<_> = top_level_records(&file)
        .into_iter()
        .filter(|&(_, opcode, _)| opcode == mcap::records::op::CHUNK)
        .collect();
    let &[_, (second_offset, _, second_len)] = chunks.as_slice() else {
        panic!("expected two chunks, got {chunks:?}");
    };

    // Corrupt each byte of the second chunk's compressed records, which follow its header: start
    // and end times, uncompressed size, CRC, compression name, compressed size.
    let body_start = second_offset + PREFIX_BYTES;
    let name_len_at = body_start + 28;
    let name_len = u32::from_le_bytes(file[name_len_at..name_len_at + 4].try_into().unwrap());
    let records_start = name_len_at + 4 + name_len as usize + 8;
    let body_end = body_start + second_len;
    assert_eq!(&file[name_len_at + 4..records_start - 8], b"lz4");
    let mut crc_mismatches = 0;
    let complete = Recording::from_bytes(&file).messages;
    for corrupt_at in records_start..body_end {
        let mut damaged = file.clone();
        damaged[corrupt_at] ^= 0x5A;
        let recording = Recording::from_bytes(&damaged);
        let damage = recording.damage.unwrap();
        if let DamageReason::DataSectionCrc { .. } = damage.reason {
            // A longer final match of the run of equal bytes still decompresses to the same
            // records (the reader stops at the chunk's uncompressed size): nothing is lost, and
            // the data section's CRC finds the byte.
            assert_eq!(recording.messages, complete, "byte {corrupt_at}");
            continue;
        }
        assert_eq!(
            damage.offset_bytes, second_offset as u64,
            "byte {corrupt_at}"
        );
        assert_eq!(damage.messages_read, 1);
        assert_eq!(recording.messages.len(), 1);
        match damage.reason {
            DamageReason::ChunkCrc { .. } => crc_mismatches += 1,
            DamageReason::Decompression { .. } => {}
            other => panic!("byte {corrupt_at}: {other}"),
        }
    }
    assert!(crc_mismatches > 0);
}

#[test]
fn a_recording_file_round_trips_through_create_and_read_file() {
    let path = std::env::temp_dir().join(format!(
        "yardmaster-recording-test-{}.mcap",
        std::process::id()
    ));
    let _ = std::fs::remove_file(&path);
    let mut recorder = Recorder::create(&path, Overwrite::Refuse, header()).unwrap();
    record_every_kind(&mut recorder);
    recorder.finish().unwrap();
    let from_file = Recording::read_file(&path).unwrap();
    // The file is there now: refused, unless told to replace it.
    let refused = Recorder::create(&path, Overwrite::Refuse, header())
        .err()
        .unwrap();
    assert!(refused.is_input(), "{refused}");
    assert_eq!(
        refused.to_string(),
        format!("{} exists; --force replaces it", path.display())
    );
    assert_eq!(Recording::read_file(&path).unwrap(), from_file);
    Recorder::create(&path, Overwrite::Replace, header())
        .unwrap()
        .finish()
        .unwrap();
    assert!(Recording::read_file(&path).unwrap().messages.is_empty());
    std::fs::remove_file(&path).unwrap();

    assert_eq!(from_file, Recording::from_bytes(&finished_every_kind()));
    assert_eq!(from_file.messages.len(), 5);
}

#[test]
fn a_missing_file_is_an_error_naming_it() {
    let path = std::env::temp_dir().join("yardmaster-no-such-recording.mcap");
    let error = Recording::read_file(&path).unwrap_err();
    assert!(
        error
            .to_string()
            .contains("yardmaster-no-such-recording.mcap"),
        "{error}"
    );
}

#[test]
fn a_topic_keeps_its_first_kind() {
    let mut recorder = Recorder::new(Cursor::new(Vec::new()), header()).unwrap();
    recorder.raw_bytes("/serial", t_ms(0), b"x").unwrap();
    let error = recorder
        .json("/serial", "yardmaster.Sample", t_ms(1), &awkward_sample())
        .unwrap_err();
    assert!(
        matches!(&error, RecordingError::TopicConflict { topic, .. } if topic == "/serial"),
        "{error}"
    );
    // Another JSON schema on a JSON topic is a conflict too.
    recorder
        .json("/a", "A", t_ms(2), &awkward_sample())
        .unwrap();
    let error = recorder
        .json("/a", "B", t_ms(3), &awkward_sample())
        .unwrap_err();
    assert!(
        matches!(error, RecordingError::TopicConflict { .. }),
        "{error}"
    );
}

#[test]
fn times_before_the_clock_zero_are_errors() {
    let mut recorder = Recorder::new(Cursor::new(Vec::new()), header()).unwrap();
    let error = recorder
        .pose("/pose", "yard", Timestamp::from_ns(-1), 0.0, 0.0, 0.0)
        .unwrap_err();
    assert!(
        matches!(error, RecordingError::TimeOutOfRange { t_ns: -1, .. }),
        "{error}"
    );
    let error = recorder
        .raw_bytes("/serial", Timestamp::from_ns(-5), b"x")
        .unwrap_err();
    assert!(
        matches!(error, RecordingError::TimeOutOfRange { t_ns: -5, .. }),
        "{error}"
    );
}

#[test]
fn json_must_be_an_object() {
    let mut recorder = Recorder::new(Cursor::new(Vec::new()), header()).unwrap();
    let error = recorder.json("/n", "N", t_ms(0), &1.5).unwrap_err();
    assert!(
        matches!(error, RecordingError::JsonNotObject { .. }),
        "{error}"
    );
    // The failed message leaves the recorder usable.
    recorder
        .json("/n", "N", t_ms(1), &awkward_sample())
        .unwrap();
    let recording = Recording::from_bytes(&recorder.finish().unwrap().into_inner());
    assert_eq!(recording.messages.len(), 1);
}

#[test]
fn the_header_metadata_name_is_reserved() {
    let mut recorder = Recorder::new(Cursor::new(Vec::new()), header()).unwrap();
    let error = recorder
        .metadata(HEADER_METADATA_NAME, BTreeMap::new())
        .unwrap_err();
    assert!(
        matches!(error, RecordingError::ReservedMetadataName { .. }),
        "{error}"
    );
}

#[test]
fn inputs_that_are_not_recordings_say_why() {
    let said = |bytes: &[u8]| Recording::from_bytes(bytes).damage.unwrap().to_string();
    assert_eq!(said(b""), "not an MCAP file: the file is empty");
    assert_eq!(
        said(b"\x89MCA"),
        "not an MCAP file: the file holds 4 bytes, fewer than the 8 of the MCAP magic"
    );
    let mut rng = ChaCha8Rng::seed_from_u64(16);
    let random: Vec<u8> = (0..4096).map(|_| rng.random::<u8>()).collect();
    assert_eq!(
        said(&random),
        "not an MCAP file: it does not start with the MCAP magic"
    );
    assert!(Recording::from_bytes(&random).damage.unwrap().is_not_mcap());
    let reason = |bytes: &[u8]| Recording::from_bytes(bytes).damage.unwrap().reason;
    assert_eq!(
        reason(b""),
        DamageReason::TruncatedMagic { available_bytes: 0 }
    );
    assert_eq!(
        reason(b"\x89MCA"),
        DamageReason::TruncatedMagic { available_bytes: 4 }
    );
    assert_eq!(reason(b"PK\x03\x04 not an mcap"), DamageReason::BadMagic);
    let mut no_header = mcap::MAGIC.to_vec();
    no_header.extend_from_slice(&[mcap::records::op::MESSAGE, 0, 0, 0, 0, 0, 0, 0, 0]);
    assert_eq!(reason(&no_header), DamageReason::NoHeader { opcode: 0x05 });
    let mut huge = finished_every_kind()[..MAGIC_BYTES].to_vec();
    huge.extend_from_slice(&[0x01, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF]);
    assert!(matches!(reason(&huge), DamageReason::RecordTooLarge { .. }));
    let mut trailing = finished_every_kind();
    trailing.push(0);
    assert_eq!(reason(&trailing), DamageReason::TrailingBytes);
}

/// Regression: mcap 0.26's `parse_record` slices past the end of an attachment body that ends
/// inside its CRC field; the reader checks the length first.
#[test]
fn an_attachment_cut_inside_its_crc_is_damage_not_a_panic() {
    let file = finished_every_kind();
    let (offset, _, len) = top_level_records(&file)
        .into_iter()
        .find(|&(_, opcode, _)| opcode == mcap::records::op::ATTACHMENT)
        .unwrap();
    let body = &file[offset + PREFIX_BYTES..offset + PREFIX_BYTES + len];
    // The body without its data and 2 of its 4 CRC bytes, with the data length set to 0.
    let data_len_at = len - 4 - b"[track]\n".len() - 8;
    let mut short_body = body[..data_len_at].to_vec();
    short_body.extend_from_slice(&0u64.to_le_bytes());
    short_body.extend_from_slice(&[0, 0]);
    let mut damaged = file[..offset].to_vec();
    damaged.push(mcap::records::op::ATTACHMENT);
    damaged.extend_from_slice(&(short_body.len() as u64).to_le_bytes());
    damaged.extend_from_slice(&short_body);

    let damage = Recording::from_bytes(&damaged).damage.unwrap();
    assert_eq!(damage.offset_bytes, offset as u64);
    assert!(
        matches!(damage.reason, DamageReason::BadRecord { opcode: 0x09, .. }),
        "{damage}"
    );
}

#[test]
fn random_corruption_never_panics_and_yields_a_prefix() {
    let file = finished_every_kind();
    let complete = Recording::from_bytes(&file).messages;
    let mut rng = ChaCha8Rng::seed_from_u64(0x5EED);
    for _ in 0..3000 {
        let mut damaged = file.clone();
        let flips = rng.random_range(1..=4);
        for _ in 0..flips {
            let at = rng.random_range(0..damaged.len());
            damaged[at] = rng.random::<u8>();
        }
        let cut = rng.random_range(0..=damaged.len());
        damaged.truncate(cut);
        let _ = fuzz_recording(&damaged);
        let recording = Recording::from_bytes(&damaged);
        // Corruption outside chunks can change what a message says (a topic in a channel record
        // is not CRC-checked), never how many come before the damage.
        assert!(recording.messages.len() <= complete.len());
    }
}

mod properties {
    use proptest::prelude::*;

    use super::*;

    proptest! {
        #[test]
        fn raw_bytes_and_json_floats_round_trip(
            chunks in proptest::collection::vec(
                (0i64..1_000_000_000_000, proptest::collection::vec(any::<u8>(), 0..64)),
                0..12,
            ),
            x in any::<f64>().prop_filter("JSON has no NaN or infinity", |x| x.is_finite()),
        ) {
            let mut recorder = Recorder::new(Cursor::new(Vec::new()), header()).unwrap();
            for (t_ns, bytes) in &chunks {
                recorder.raw_bytes("/serial", Timestamp::from_ns(*t_ns), bytes).unwrap();
            }
            let sample = Sample { name: String::new(), x_mm: x, values: vec![x, -x] };
            recorder.json("/sample", "S", t_ms(0), &sample).unwrap();
            let recording = Recording::from_bytes(&recorder.finish().unwrap().into_inner());

            prop_assert_eq!(recording.damage, None);
            let (raw, json) = recording.messages.split_at(chunks.len());
            for ((t_ns, bytes), message) in chunks.iter().zip(raw) {
                let Recorded::Raw(raw) = message else {
                    return Err(TestCaseError::fail(format!("{message:?}")));
                };
                prop_assert_eq!(raw.t.t_ns, *t_ns);
                prop_assert_eq!(&raw.bytes, bytes);
            }
            let [Recorded::Json(json)] = json else {
                return Err(TestCaseError::fail(format!("{json:?}")));
            };
            let back: Sample = json.deserialize().unwrap();
            prop_assert_eq!(back.x_mm.to_bits(), x.to_bits());
            prop_assert_eq!(back.values[1].to_bits(), (-x).to_bits());
        }
    }
}

/// A file of CRC-less chunks, which the reader cannot check, written by the mcap crate with our
/// channels' schemas: corruption reaches the records inside.
fn crc_less_file(compression: Option<mcap::Compression>) -> Vec<u8> {
    // Without the data section's CRC too: mcap 0.26's seeking writer leaves the chunks' data out
    // of it when it computes no chunk CRCs.
    let mut writer = mcap::WriteOptions::new()
        .compression(compression)
        .calculate_chunk_crcs(false)
        .calculate_data_section_crc(false)
        .create(Cursor::new(Vec::new()))
        .unwrap();
    let no_metadata = BTreeMap::new();
    let pose_schema = writer
        .add_schema("foxglove.PoseInFrame", "protobuf", b"")
        .unwrap();
    let pose = writer
        .add_channel(pose_schema, "/pose", "protobuf", &no_metadata)
        .unwrap();
    let json_schema = writer.add_schema("S", "jsonschema", b"{}").unwrap();
    let json = writer
        .add_channel(json_schema, "/json", "json", &no_metadata)
        .unwrap();
    for sequence in 0..5 {
        let header = |channel_id| mcap::records::MessageHeader {
            channel_id,
            sequence,
            log_time: 5,
            publish_time: 5,
        };
        // PoseInFrame { frame_id: "a" }
        writer
            .write_to_known_channel(&header(pose), &[0x12, 0x01, b'a'])
            .unwrap();
        writer
            .write_to_known_channel(&header(json), br#"{"a":1.5}"#)
            .unwrap();
    }
    writer.finish().unwrap();
    writer.into_inner().into_inner()
}

/// Regression: mcap 0.26's sans-IO reader overflows a subtraction on a record that overruns an
/// uncompressed chunk; the reader checks the records fit first.
#[test]
fn corrupt_records_inside_unchecked_chunks_are_damage_not_panics() {
    for compression in [None, Some(mcap::Compression::Lz4)] {
        let file = crc_less_file(compression);
        let complete = Recording::from_bytes(&file);
        assert_eq!(complete.damage, None);
        assert_eq!(complete.messages.len(), 10);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..20_000 {
            let mut damaged = file.clone();
            for _ in 0..rng.random_range(1..=3) {
                let at = rng.random_range(0..damaged.len());
                damaged[at] = rng.random::<u8>();
            }
            let recording = Recording::from_bytes(&damaged);
            assert!(recording.messages.len() <= complete.messages.len());
        }
    }
}

/// The offset and body length of the first top-level record of `opcode`.
fn first_record(bytes: &[u8], opcode: u8) -> (usize, usize) {
    top_level_records(bytes)
        .into_iter()
        .find(|&(_, op, _)| op == opcode)
        .map(|(offset, _, len)| (offset, len))
        .unwrap_or_else(|| panic!("no record {opcode:#04x}"))
}

/// What reading `bytes` with one bit flipped at `at` says.
fn flipped(bytes: &[u8], at: usize, bit: u8) -> (String, Recording) {
    let mut damaged = bytes.to_vec();
    damaged[at] ^= 1 << bit;
    let recording = Recording::from_bytes(&damaged);
    let said = recording
        .damage
        .as_ref()
        .map(ToString::to_string)
        .unwrap_or_else(|| panic!("a bit flipped at {at} went unnoticed"));
    (said, recording)
}

/// One flipped bit anywhere — the magic, a record's length, a chunk, an attachment, an index the
/// reader skips, the data end record, the summary — is found, named with its byte offset.
#[test]
fn a_flipped_bit_is_named_with_its_byte_offset() {
    use mcap::records::op;
    let file = finished_every_kind();
    let crc = |at: usize| u32::from_le_bytes(file[at..at + 4].try_into().unwrap());

    let (said, _) = flipped(&file, 0, 3);
    assert_eq!(
        said,
        "not an MCAP file: it does not start with the MCAP magic"
    );

    // A record's length: its highest bit makes the length absurd.
    let (chunk_at, chunk_len) = first_record(&file, op::CHUNK);
    let (said, recording) = flipped(&file, chunk_at + 8, 7);
    let claimed = chunk_len as u64 | 1 << 63;
    assert_eq!(
        said,
        format!(
            "the recording is damaged at byte {chunk_at}, after 0 messages: a record (opcode \
             0x06) claims {claimed} bytes, over the 268435456 limit"
        )
    );
    assert_eq!(recording.attachments.len(), 1, "what comes before is read");

    // A chunk: its stored CRC of the uncompressed records (after the start and end times and
    // the uncompressed size).
    let crc_at = chunk_at + PREFIX_BYTES + 24;
    let (said, recording) = flipped(&file, crc_at, 0);
    assert_eq!(
        said,
        format!(
            "the recording is damaged at byte {chunk_at}, after 0 messages: a chunk's records do \
             not match its CRC (stored {:#010x}, computed {:#010x})",
            crc(crc_at) ^ 1,
            crc(crc_at)
        )
    );
    assert!(recording.messages.is_empty());

    // An attachment: a bit of its data.
    let (attachment_at, attachment_len) = first_record(&file, op::ATTACHMENT);
    let body_end = attachment_at + PREFIX_BYTES + attachment_len;
    let data_at = body_end - CRC_LEN - b"[track]\n".len();
    let mut damaged = file.clone();
    damaged[data_at] ^= 0x20;
    let computed = crc32fast::hash(&damaged[attachment_at + PREFIX_BYTES..body_end - CRC_LEN]);
    let (said, recording) = flipped(&file, data_at, 5);
    assert_eq!(
        said,
        format!(
            "the recording is damaged at byte {attachment_at}, after 0 messages: the attachment \
             'layout.toml' does not match its CRC (stored {:#010x}, computed {computed:#010x})",
            crc(body_end - CRC_LEN)
        )
    );
    assert!(recording.attachments.is_empty());

    // A message index, which the reader skips: the data section's CRC finds it, all messages
    // read.
    let (data_end_at, _) = first_record(&file, op::DATA_END);
    let stored_data_crc = crc(data_end_at + PREFIX_BYTES);
    let (index_at, _) = first_record(&file, op::MESSAGE_INDEX);
    let mut damaged = file.clone();
    damaged[index_at + PREFIX_BYTES] ^= 1;
    let computed = crc32fast::hash(&damaged[..data_end_at]);
    let (said, recording) = flipped(&file, index_at + PREFIX_BYTES, 0);
    let data_section = |stored: u32, computed: u32| {
        format!(
            "the recording is damaged at byte {data_end_at}, after 5 messages: the data section, \
             bytes 0 to {data_end_at}, does not match the CRC of its data end record (stored \
             {stored:#010x}, computed {computed:#010x})"
        )
    };
    assert_eq!(said, data_section(stored_data_crc, computed));
    assert_eq!(recording.messages.len(), 5);

    // The data end record's CRC itself.
    let (said, _) = flipped(&file, data_end_at + PREFIX_BYTES + 2, 4);
    assert_eq!(
        said,
        data_section(stored_data_crc ^ 1 << 20, stored_data_crc)
    );

    // The summary: a bit of its statistics record.
    let summary_at = data_end_at + PREFIX_BYTES + 4;
    let (footer_at, _) = first_record(&file, op::FOOTER);
    let stored_summary_crc = crc(footer_at + PREFIX_BYTES + 16);
    let (statistics_at, _) = first_record(&file, op::STATISTICS);
    let mut damaged = file.clone();
    damaged[statistics_at + PREFIX_BYTES] ^= 1 << 6;
    let computed = crc32fast::hash(&damaged[summary_at..footer_at + PREFIX_BYTES + 16]);
    let (said, recording) = flipped(&file, statistics_at + PREFIX_BYTES, 6);
    assert_eq!(
        said,
        format!(
            "the recording is damaged at byte {footer_at}, after 5 messages: the summary \
             section, bytes {summary_at} to {footer_at}, does not match the footer's CRC (stored \
             {stored_summary_crc:#010x}, computed {computed:#010x})"
        )
    );
    assert_eq!(recording.messages.len(), 5);
}

/// Bytes of a CRC field.
const CRC_LEN: usize = 4;

/// A reader that counts the bytes read through it.
struct CountingReader<R> {
    inner: R,
    read_bytes: std::rc::Rc<std::cell::Cell<u64>>,
}

impl<R: std::io::Read> std::io::Read for CountingReader<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.read_bytes.set(self.read_bytes.get() + n as u64);
        Ok(n)
    }
}

/// A recording of 24 MiB of frames reads as a stream: the reader never reads ahead of the record
/// it yields from, and holds at most its largest record (a 256 KiB chunk) at a time; its head (the
/// attachment before the first message) reads from the first kilobytes.
#[test]
fn a_long_recording_reads_in_the_memory_of_its_largest_record() {
    const FRAMES: usize = 384;
    const FRAME_BYTES: usize = 64 * 1024;
    const FRAMES_PER_CHUNK: usize = 4;
    let path = std::env::temp_dir().join(format!(
        "yardmaster-recording-long-{}.mcap",
        std::process::id()
    ));
    let mut recorder = Recorder::create(&path, Overwrite::Replace, header()).unwrap();
    recorder
        .attach("layout.toml", "application/toml", b"[track]\n", t_ms(0))
        .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(24);
    let mut frame = vec![0u8; FRAME_BYTES];
    for i in 0..FRAMES {
        // Incompressible, as JPEG is.
        rng.fill(&mut frame[..]);
        let t = t_ms(40 * i as i64);
        recorder
            .compressed_image("/camera/ceiling-west/image", "ceiling-west", t, &frame)
            .unwrap();
        if (i + 1) % FRAMES_PER_CHUNK == 0 {
            recorder.flush(t).unwrap();
        }
    }
    recorder.finish().unwrap();
    let file_bytes = std::fs::metadata(&path).unwrap().len();
    assert!(file_bytes > (FRAMES * FRAME_BYTES) as u64, "{file_bytes}");

    let read_bytes = std::rc::Rc::new(std::cell::Cell::new(0));
    let counting = || CountingReader {
        inner: std::fs::File::open(&path).unwrap(),
        read_bytes: std::rc::Rc::clone(&read_bytes),
    };
    let mut head_reader = RecordingReader::new(counting());
    let head = head_reader.read_head(|_| false);
    assert_eq!(head.damage, None);
    assert!(head.attachment("layout.toml").is_some());
    // The head and the first chunk (whose first message ends it), nothing further.
    let chunk_bytes = (FRAMES_PER_CHUNK * FRAME_BYTES) as u64;
    assert!(read_bytes.get() < 2 * chunk_bytes, "{}", read_bytes.get());

    read_bytes.set(0);
    let mut reader = RecordingReader::new(counting());
    let bound_bytes = 2 * chunk_bytes as usize;
    let mut messages = 0;
    let mut peak_buffer_bytes = 0;
    while let Some(entry) = reader.next() {
        messages += usize::from(matches!(entry, Entry::Message(_)));
        // Everything read so far is the records before the next one: no read-ahead.
        assert_eq!(read_bytes.get(), reader.offset_bytes());
        peak_buffer_bytes = peak_buffer_bytes.max(reader.buffer_capacity_bytes());
    }
    assert_eq!(reader.damage(), None);
    assert_eq!(messages, FRAMES);
    assert_eq!(read_bytes.get(), file_bytes);
    assert!(
        peak_buffer_bytes < bound_bytes,
        "{peak_buffer_bytes} bytes buffered for a file of {file_bytes}"
    );
    std::fs::remove_file(&path).unwrap();
}

/// The recording_read fuzz corpus's inputs made here: a small valid recording of every kind, and
/// it with one bit flipped at each place a CRC or a length guards, empty and cut before its end.
/// Each is named for the damage it holds and read with the reason the name says.
/// `UPDATE_RECORDING_CORPUS=1 cargo test --lib recording::tests::the_fuzz_corpus` rewrites them.
#[test]
fn the_fuzz_corpus_holds_a_valid_recording_and_each_damage() {
    use mcap::records::op;
    let file = finished_every_kind();
    let flip = |at: usize, bit: u8| {
        let mut damaged = file.clone();
        damaged[at] ^= 1 << bit;
        damaged
    };
    let (chunk_at, _) = first_record(&file, op::CHUNK);
    let (attachment_at, attachment_len) = first_record(&file, op::ATTACHMENT);
    let (data_end_at, _) = first_record(&file, op::DATA_END);
    let (statistics_at, _) = first_record(&file, op::STATISTICS);
    type Check = fn(&DamageReason) -> bool;
    let inputs: [(&str, Vec<u8>, Option<Check>); 9] = [
        ("valid-every-kind.mcap", file.clone(), None),
        (
            "empty.mcap",
            Vec::new(),
            Some(|r| matches!(r, DamageReason::TruncatedMagic { .. })),
        ),
        (
            "flipped-magic.mcap",
            flip(3, 0),
            Some(|r| *r == DamageReason::BadMagic),
        ),
        (
            "flipped-record-length.mcap",
            flip(chunk_at + 8, 7),
            Some(|r| matches!(r, DamageReason::RecordTooLarge { .. })),
        ),
        (
            "flipped-chunk-crc.mcap",
            flip(chunk_at + PREFIX_BYTES + 24, 0),
            Some(|r| matches!(r, DamageReason::ChunkCrc { .. })),
        ),
        (
            "flipped-attachment.mcap",
            flip(
                attachment_at + PREFIX_BYTES + attachment_len - CRC_LEN - 2,
                1,
            ),
            Some(|r| matches!(r, DamageReason::AttachmentCrc { .. })),
        ),
        (
            "flipped-data-end.mcap",
            flip(data_end_at + PREFIX_BYTES, 2),
            Some(|r| matches!(r, DamageReason::DataSectionCrc { .. })),
        ),
        (
            "flipped-summary.mcap",
            flip(statistics_at + PREFIX_BYTES, 6),
            Some(|r| matches!(r, DamageReason::SummaryCrc { .. })),
        ),
        (
            "no-footer.mcap",
            file[..data_end_at].to_vec(),
            Some(|r| *r == DamageReason::Unfinished),
        ),
    ];
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus/recording_read");
    for (name, bytes, check) in &inputs {
        let path = dir.join(name);
        if std::env::var_os("UPDATE_RECORDING_CORPUS").is_some() {
            std::fs::write(&path, bytes).unwrap();
        }
        let committed = std::fs::read(&path).unwrap();
        assert!(committed.len() < 8192, "{name}: {} bytes", committed.len());
        let damage = Recording::from_bytes(&committed).damage;
        match (check, &damage) {
            (None, None) => assert!(fuzz_recording(&committed), "{name}"),
            (Some(check), Some(damage)) => {
                assert!(check(&damage.reason), "{name}: {damage}");
                assert!(!fuzz_recording(&committed), "{name}");
            }
            _ => panic!("{name}: {damage:?}"),
        }
    }
}

/// The schema of `T` as a JSON channel's schema record holds it.
fn channel_schema<T: schemars::JsonSchema>() -> serde_json::Value {
    serde_json::from_slice(&codec::json_schema::<T>("yardmaster.Test").data).unwrap()
}

/// A unit-only enum with doc comments: schemars writes a `oneOf` of constants, Foxglove takes only
/// one string enum.
#[derive(Serialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
#[allow(dead_code, reason = "only the schema is looked at")]
enum Documented {
    /// The first.
    First,
    /// The second.
    Second,
}

/// An externally tagged enum with fields, a unit variant among them.
#[derive(Serialize, schemars::JsonSchema)]
#[allow(dead_code, reason = "only the schema is looked at")]
enum Tagged {
    Moved { along_mm: f64 },
    Stood(Standing),
    Resumed,
}

#[derive(Serialize, schemars::JsonSchema)]
struct Standing {
    since_ns: i64,
}

#[derive(Serialize, schemars::JsonSchema)]
struct Holder {
    documented: Documented,
    tagged: Tagged,
    maybe_mm: Option<f64>,
    maybe_standing: Option<Standing>,
    cov: [[f64; 2]; 2],
}

#[test]
fn a_json_channels_schema_is_its_types_in_what_foxglove_reads() {
    let schema = channel_schema::<Holder>();
    let text = schema.to_string();
    assert!(
        !text.contains("$ref") && !text.contains("\"oneOf\""),
        "{text}"
    );
    assert_eq!(schema["type"], "object");
    let fields = &schema["properties"];
    assert_eq!(fields["documented"]["type"], "string");
    assert_eq!(
        fields["documented"]["enum"],
        serde_json::json!(["first", "second"])
    );
    // The variants stay exact (anyOf of alternatives that exclude each other), and their keys
    // are the fields Foxglove shows.
    let tagged = &fields["tagged"];
    assert_eq!(tagged["type"], serde_json::json!(["object", "string"]));
    assert_eq!(tagged["anyOf"].as_array().unwrap().len(), 3);
    assert_eq!(
        tagged["properties"]["Moved"]["properties"]["along_mm"]["type"],
        "number"
    );
    assert_eq!(
        tagged["properties"]["Stood"]["properties"]["since_ns"]["type"],
        "integer"
    );
    assert_eq!(
        fields["maybe_mm"]["type"],
        serde_json::json!(["number", "null"])
    );
    assert_eq!(
        fields["maybe_standing"]["type"],
        serde_json::json!(["object", "null"])
    );
    assert_eq!(
        fields["maybe_standing"]["properties"]["since_ns"]["type"],
        "integer"
    );
    // An array of arrays: several types (Foxglove leaves the field out), `not` keeping them to
    // arrays.
    assert_eq!(
        fields["cov"]["type"],
        serde_json::json!(["array", "boolean"])
    );
    assert_eq!(fields["cov"]["not"], serde_json::json!({"type": "boolean"}));
    assert_eq!(fields["cov"]["items"]["items"]["type"], "number");
}

#[test]
fn a_json_channel_holds_its_types_schema_and_a_protobuf_channel_its_descriptors() {
    let mut recorder = Recorder::new(Cursor::new(Vec::new()), RecordingHeader::default()).unwrap();
    recorder
        .json(
            "/holder/a",
            "yardmaster.Standing",
            t_ms(0),
            &Standing { since_ns: 5 },
        )
        .unwrap();
    recorder
        .log(
            "/log",
            t_ms(1),
            foxglove::schemas::log::Level::Info,
            "test",
            "hello",
        )
        .unwrap();
    let bytes = recorder.finish().unwrap().into_inner();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let mut schemas: Vec<(String, String, Vec<u8>)> = summary
        .channels
        .values()
        .map(|c| {
            let s = c.schema.as_ref().unwrap();
            (c.topic.clone(), s.encoding.clone(), s.data.to_vec())
        })
        .collect();
    schemas.sort();
    assert_eq!(schemas[0].0, "/holder/a");
    assert_eq!(schemas[0].1, "jsonschema");
    let schema: serde_json::Value = serde_json::from_slice(&schemas[0].2).unwrap();
    assert_eq!(schema["properties"]["since_ns"]["type"], "integer");
    assert_eq!(schema["required"], serde_json::json!(["since_ns"]));
    assert_eq!(
        (schemas[1].0.as_str(), schemas[1].1.as_str()),
        ("/log", "protobuf")
    );
}
