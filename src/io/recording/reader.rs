//! [`RecordingReader`]: reads a recording linearly, stopping cleanly where it is cut short or
//! corrupt.
//!
//! The reader walks the file's top-level records itself (opcode, little-endian u64 length, body;
//! MCAP spec §Records), so it knows the byte offset of each, and leaves the bodies to the mcap
//! crate: `mcap::parse_record` for plain records, its sans-IO `LinearReader` to decompress a chunk
//! and check its CRC. Index and summary records are skipped (they only speed up seeking), as are
//! records of unknown opcodes, as the spec asks; but every CRC the file carries is checked: each
//! attachment's, each chunk's (of its uncompressed records), the data section's (in the data end
//! record, over every byte before it) and the summary section's (in the footer, over the summary
//! and the footer's offsets). Bodies are read into memory one at a time and the input is never read
//! ahead of the record being read, so a recording of any length reads in the memory of its largest
//! chunk ([`RecordingReader::buffer_capacity_bytes`]).

use std::collections::{BTreeMap, VecDeque};
use std::fs::File;
use std::io::{BufReader, ErrorKind, Read};
use std::path::Path;

use foxglove::schemas::{CompressedImage, FrameTransform, PoseInFrame, Quaternion};
use mcap::McapError;
use mcap::records::{Record, op};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use prost::Message as _;

use super::codec::{self, ChannelKind, JPEG_FORMAT, RawBytes};
use super::recorded::{
    Damage, DamageReason, Entry, ImageMessage, JsonMessage, OtherMessage, PoseMessage, RawMessage,
    Recorded, RecordedAttachment, RecordedMetadata, Recording, TransformMessage,
};
use super::{HEADER_METADATA_NAME, RecordingError, RecordingHeader};
use crate::io::files::open_regular;
use crate::time::Timestamp;

/// The longest record (or decompressed chunk) the reader accepts. Ours stay far below it: a chunk
/// is about 1 MiB plus at most one message, and a 4K JPEG frame is a few MiB. A longer length is
/// taken for corruption rather than allocated.
const MAX_RECORD_BYTES: u64 = 256 * 1024 * 1024;
/// Bytes of a record's opcode and length prefix.
const RECORD_PREFIX_BYTES: usize = 9;
/// Bytes of an attachment body before its name: log time and create time.
const ATTACHMENT_TIMES_BYTES: usize = 16;
/// Bytes of a length prefix of a string in a record.
const STRING_LENGTH_BYTES: usize = 4;
/// Bytes of the length prefix of an attachment's data.
const DATA_LENGTH_BYTES: usize = 8;
/// Bytes of an attachment's trailing CRC.
const CRC_BYTES: usize = 4;
/// Bytes of the footer's fields the summary CRC covers: the summary's start and its offsets' start.
const FOOTER_OFFSETS_BYTES: usize = 16;

impl Recording {
    /// Reads a recording held in memory.
    pub fn from_bytes(bytes: &[u8]) -> Recording {
        RecordingReader::new(bytes).into_recording()
    }

    /// Reads a recording file whole into memory (tests and tools; a replay streams the file
    /// through [`RecordingReader::open`]); only failing to open it is an error, a damaged file
    /// reads up to the damage.
    pub fn read_file(path: &Path) -> Result<Recording, RecordingError> {
        Ok(RecordingReader::open(path)?.into_recording())
    }
}

impl RecordingReader<BufReader<File>> {
    /// A reader of the recording file at `path`, from its start: a regular file (a folder, a
    /// device or a pipe is refused before it is read) of any length, read as a stream.
    pub fn open(path: &Path) -> Result<Self, RecordingError> {
        let file = open_regular(path, u64::MAX)?;
        Ok(Self::new(BufReader::new(file)))
    }
}

/// What a recording holds before its first message — its header, attachments and metadata, as a
/// recorder writes them first — read without reading the rest ([`RecordingReader::read_head`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RecordingHead {
    pub header: RecordingHeader,
    pub attachments: Vec<RecordedAttachment>,
    /// Except the header's metadata, which is in [`Self::header`].
    pub metadata: Vec<RecordedMetadata>,
    /// Where reading stopped at damage, if it did before it was asked to stop.
    pub damage: Option<Damage>,
}

impl RecordingHead {
    /// The first attachment named `name`.
    pub fn attachment(&self, name: &str) -> Option<&RecordedAttachment> {
        self.attachments.iter().find(|a| a.name == name)
    }

    /// The first metadata record named `name`.
    pub fn metadata(&self, name: &str) -> Option<&RecordedMetadata> {
        self.metadata.iter().find(|m| m.name == name)
    }
}

impl Recording {
    /// The head of a recording read whole: its header, attachments and metadata (all of them,
    /// wherever they are in the file), and its damage if it has no message.
    pub fn head(&self) -> RecordingHead {
        RecordingHead {
            header: self.header.clone(),
            attachments: self.attachments.clone(),
            metadata: self.metadata.clone(),
            damage: self.damage.clone().filter(|d| d.messages_read == 0),
        }
    }
}

/// The part of the file being read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Stage {
    Magic,
    Header,
    Data,
    /// After the data end record: only the footer matters.
    Summary,
    Done,
}

/// What follows a top-level record.
enum Flow {
    Continue,
    /// The footer: the end magic.
    Footer,
}

/// A schema as channels need it.
struct SchemaInfo {
    name: String,
}

/// A channel as messages need it.
struct ChannelInfo {
    topic: String,
    schema_name: String,
    message_encoding: String,
    kind: Option<ChannelKind>,
}

/// Reads a recording from the start, yielding its messages, attachments and metadata in file
/// order; stops at the end of the file or at the first record it cannot use ([`Self::damage`]).
pub struct RecordingReader<R> {
    input: R,
    stage: Stage,
    offset_bytes: u64,
    messages_read: u64,
    header: RecordingHeader,
    schemas: BTreeMap<u16, SchemaInfo>,
    channels: BTreeMap<u16, ChannelInfo>,
    /// Entries of the last record read, not yet yielded.
    pending: VecDeque<Entry>,
    damage: Option<Damage>,
    /// Reused record body buffer.
    body: Vec<u8>,
    /// CRC of every byte of the data section read so far (from the magic to the data end record).
    data_crc: crc32fast::Hasher,
    /// CRC of every byte after the data end record read so far.
    summary_crc: crc32fast::Hasher,
    /// Where the summary section starts: just after the data end record.
    summary_start_bytes: u64,
}

impl<R: Read> RecordingReader<R> {
    /// A reader of the recording `input` holds from its start.
    pub fn new(input: R) -> Self {
        Self {
            input,
            stage: Stage::Magic,
            offset_bytes: 0,
            messages_read: 0,
            header: RecordingHeader::default(),
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            pending: VecDeque::new(),
            damage: None,
            body: Vec::new(),
            data_crc: crc32fast::Hasher::new(),
            summary_crc: crc32fast::Hasher::new(),
            summary_start_bytes: 0,
        }
    }

    /// Bytes of the input read so far: the offset of the next record.
    pub fn offset_bytes(&self) -> u64 {
        self.offset_bytes
    }

    /// The capacity of the reader's record buffer: what it holds of the file at a time, as large
    /// as the largest record read so far (and at most twice that), whatever the file's length.
    pub fn buffer_capacity_bytes(&self) -> usize {
        self.body.capacity()
    }

    /// The recording's header; complete once the first entry is read, as a recorder writes it
    /// before anything else.
    pub fn header(&self) -> &RecordingHeader {
        &self.header
    }

    /// Where and why reading stopped, once it has.
    pub fn damage(&self) -> Option<&Damage> {
        self.damage.as_ref()
    }

    /// Reads the rest of the recording.
    pub fn into_recording(mut self) -> Recording {
        let mut messages = Vec::new();
        let mut attachments = Vec::new();
        let mut metadata = Vec::new();
        for entry in self.by_ref() {
            match entry {
                Entry::Message(message) => messages.push(message),
                Entry::Attachment(attachment) => attachments.push(attachment),
                Entry::Metadata(record) => metadata.push(record),
            }
        }
        Recording {
            header: self.header,
            messages,
            attachments,
            metadata,
            damage: self.damage,
        }
    }

    /// Reads what a recorder writes before the first message (the header, attachments and
    /// metadata), then the messages as long as `more` asks for the one after each; the messages are
    /// dropped (a replay reads them again from the start). Stops at the first damage, which the
    /// head then holds.
    pub fn read_head(&mut self, mut more: impl FnMut(&Recorded) -> bool) -> RecordingHead {
        let mut attachments = Vec::new();
        let mut metadata = Vec::new();
        for entry in self.by_ref() {
            match entry {
                Entry::Message(message) => {
                    if !more(&message) {
                        break;
                    }
                }
                Entry::Attachment(attachment) => attachments.push(attachment),
                Entry::Metadata(record) => metadata.push(record),
            }
        }
        RecordingHead {
            header: self.header.clone(),
            attachments,
            metadata,
            damage: self.damage.clone(),
        }
    }

    /// Reads one record (or the magic), queueing its entries; on failure records the damage.
    fn step(&mut self) {
        if let Err(reason) = self.try_step() {
            self.damage = Some(Damage {
                offset_bytes: self.offset_bytes,
                messages_read: self.messages_read,
                reason,
            });
            self.stage = Stage::Done;
        }
    }

    fn try_step(&mut self) -> Result<(), DamageReason> {
        match self.stage {
            Stage::Magic => {
                self.expect_magic(|available_bytes| DamageReason::TruncatedMagic {
                    available_bytes,
                })?;
                self.stage = Stage::Header;
                Ok(())
            }
            Stage::Header | Stage::Data | Stage::Summary => {
                let mut body = std::mem::take(&mut self.body);
                let taken = self.read_record(&mut body).and_then(|record| match record {
                    Some((prefix, len_bytes)) => {
                        let opcode = prefix[0];
                        self.hash_record(&prefix, &body);
                        let flow = self.take_record(opcode, &body)?;
                        self.offset_bytes += len_bytes;
                        match flow {
                            Flow::Continue => Ok(()),
                            Flow::Footer => self.expect_end(),
                        }
                    }
                    None => Err(DamageReason::Unfinished),
                });
                self.body = body;
                taken
            }
            Stage::Done => Ok(()),
        }
    }

    /// Adds a record read whole to the CRC of its section: the data section's up to (not including)
    /// the data end record, the summary section's after it, up to the footer's offsets.
    fn hash_record(&mut self, prefix: &[u8], body: &[u8]) {
        let opcode = prefix[0];
        match self.stage {
            Stage::Magic | Stage::Done => {}
            Stage::Header | Stage::Data if opcode == op::DATA_END => {}
            Stage::Header | Stage::Data => {
                self.data_crc.update(prefix);
                self.data_crc.update(body);
            }
            Stage::Summary => {
                self.summary_crc.update(prefix);
                if opcode == op::FOOTER {
                    self.summary_crc
                        .update(body.get(..FOOTER_OFFSETS_BYTES).unwrap_or(body));
                } else {
                    self.summary_crc.update(body);
                }
            }
        }
    }

    /// Reads the next record into `body`: its opcode and length prefix and its total length, or
    /// `None` at the end of the file.
    fn read_record(
        &mut self,
        body: &mut Vec<u8>,
    ) -> Result<Option<([u8; RECORD_PREFIX_BYTES], u64)>, DamageReason> {
        let mut prefix = [0u8; RECORD_PREFIX_BYTES];
        let available_bytes = read_up_to(&mut self.input, &mut prefix)?;
        if available_bytes == 0 {
            return Ok(None);
        }
        if available_bytes < RECORD_PREFIX_BYTES {
            return Err(DamageReason::TruncatedRecordPrefix { available_bytes });
        }
        let [opcode, len @ ..] = prefix;
        let len_bytes = u64::from_le_bytes(len);
        if len_bytes > MAX_RECORD_BYTES {
            return Err(DamageReason::RecordTooLarge {
                opcode,
                len_bytes,
                limit_bytes: MAX_RECORD_BYTES,
            });
        }
        body.clear();
        // `take` grows the buffer as bytes arrive: a corrupt length cannot allocate more than the
        // file holds.
        (&mut self.input)
            .take(len_bytes)
            .read_to_end(body)
            .map_err(io_damage)?;
        let available_bytes = body.len() as u64;
        if available_bytes < len_bytes {
            return Err(DamageReason::TruncatedRecord {
                opcode,
                len_bytes,
                available_bytes,
            });
        }
        Ok(Some((prefix, RECORD_PREFIX_BYTES as u64 + len_bytes)))
    }

    /// Handles a top-level record.
    fn take_record(&mut self, opcode: u8, body: &[u8]) -> Result<Flow, DamageReason> {
        match (self.stage, opcode) {
            (Stage::Header, op::HEADER) => {
                if let Record::Header(header) = parse(opcode, body)? {
                    self.header.library = header.library;
                }
                self.stage = Stage::Data;
                Ok(())
            }
            (Stage::Header, _) => Err(DamageReason::NoHeader { opcode }),
            (Stage::Data, op::CHUNK) => self.take_chunk(opcode, body),
            (Stage::Data, op::SCHEMA | op::CHANNEL | op::MESSAGE) => {
                let mut entries = Vec::new();
                self.take_data_record(opcode, body, &mut entries)?;
                self.commit(entries);
                Ok(())
            }
            (Stage::Data, op::ATTACHMENT) => {
                let attachment = read_attachment(opcode, body)?;
                self.pending.push_back(Entry::Attachment(attachment));
                Ok(())
            }
            (Stage::Data, op::METADATA) => {
                if let Record::Metadata(record) = parse(opcode, body)? {
                    if record.name == HEADER_METADATA_NAME {
                        self.header.metadata = record.metadata;
                    } else {
                        self.pending.push_back(Entry::Metadata(RecordedMetadata {
                            name: record.name,
                            entries: record.metadata,
                        }));
                    }
                }
                Ok(())
            }
            (Stage::Data, op::DATA_END) => {
                if let Record::DataEnd(end) = parse(opcode, body)? {
                    let calculated = self.data_crc.clone().finalize();
                    if end.data_section_crc != 0 && end.data_section_crc != calculated {
                        return Err(DamageReason::DataSectionCrc {
                            end_bytes: self.offset_bytes,
                            saved: end.data_section_crc,
                            calculated,
                        });
                    }
                }
                self.stage = Stage::Summary;
                self.summary_start_bytes =
                    self.offset_bytes + RECORD_PREFIX_BYTES as u64 + body.len() as u64;
                Ok(())
            }
            (Stage::Data, op::FOOTER) => Err(DamageReason::NoDataEnd),
            (Stage::Summary, op::FOOTER) => {
                if let Record::Footer(footer) = parse(opcode, body)? {
                    let calculated = self.summary_crc.clone().finalize();
                    if footer.summary_crc != 0 && footer.summary_crc != calculated {
                        return Err(DamageReason::SummaryCrc {
                            start_bytes: self.summary_start_bytes,
                            end_bytes: self.offset_bytes,
                            saved: footer.summary_crc,
                            calculated,
                        });
                    }
                }
                return Ok(Flow::Footer);
            }
            // Indexes, statistics, summary repeats and unknown records: nothing to read in them.
            _ => Ok(()),
        }?;
        Ok(Flow::Continue)
    }

    /// Checks the end magic after the footer, and that nothing follows it.
    fn expect_end(&mut self) -> Result<(), DamageReason> {
        self.expect_magic(|_| DamageReason::BadEndMagic)?;
        let mut more = [0u8; 1];
        if read_up_to(&mut self.input, &mut more)? > 0 {
            return Err(DamageReason::TrailingBytes);
        }
        self.stage = Stage::Done;
        Ok(())
    }

    /// Decompresses a chunk, checks its CRC, and handles its records; queues its messages only if all
    /// of it reads.
    fn take_chunk(&mut self, opcode: u8, body: &[u8]) -> Result<(), DamageReason> {
        let Record::Chunk {
            header,
            data: records,
        } = parse(opcode, body)?
        else {
            return Ok(());
        };
        if header.compression.is_empty() && !uncompressed_records_fit(&records) {
            return Err(DamageReason::BadChunk {
                why: "a record overruns the uncompressed chunk".to_owned(),
            });
        }
        if header.uncompressed_size > MAX_RECORD_BYTES {
            return Err(DamageReason::RecordTooLarge {
                opcode,
                len_bytes: header.uncompressed_size,
                limit_bytes: MAX_RECORD_BYTES,
            });
        }
        let prefix = chunk_prefix(body);
        let mut input = prefix.as_slice().chain(body);
        let mut chunk = LinearReader::new_with_options(
            LinearReaderOptions::default()
                .with_skip_start_magic(true)
                .with_skip_end_magic(true)
                .with_prevalidate_chunk_crcs(true)
                .with_record_length_limit(usize::try_from(MAX_RECORD_BYTES).unwrap_or(usize::MAX)),
        );
        let mut entries = Vec::new();
        while let Some(event) = chunk.next_event() {
            match event.map_err(chunk_damage)? {
                LinearReadEvent::ReadRequest(want_bytes) => {
                    let read_bytes = input.read(chunk.insert(want_bytes)).map_err(io_damage)?;
                    chunk.notify_read(read_bytes);
                }
                LinearReadEvent::Record {
                    opcode: inner_opcode,
                    data,
                } => self.take_data_record(inner_opcode, data, &mut entries)?,
            }
        }
        self.commit(entries);
        Ok(())
    }

    /// Handles a schema, channel or message record, inside a chunk or not.
    fn take_data_record(
        &mut self,
        opcode: u8,
        body: &[u8],
        entries: &mut Vec<Entry>,
    ) -> Result<(), DamageReason> {
        match opcode {
            op::SCHEMA | op::CHANNEL | op::MESSAGE => {}
            // A chunk holds nothing else of use.
            _ => return Ok(()),
        }
        match parse(opcode, body)? {
            Record::Schema { header, .. } => {
                self.schemas
                    .insert(header.id, SchemaInfo { name: header.name });
            }
            Record::Channel(channel) => {
                let schema_name = match channel.schema_id {
                    0 => String::new(),
                    id => self
                        .schemas
                        .get(&id)
                        .map(|schema| schema.name.clone())
                        .ok_or(DamageReason::UnknownSchema { schema_id: id })?,
                };
                let kind = ChannelKind::classify(&channel.message_encoding, &schema_name);
                self.channels.insert(
                    channel.id,
                    ChannelInfo {
                        topic: channel.topic,
                        schema_name,
                        message_encoding: channel.message_encoding,
                        kind,
                    },
                );
            }
            Record::Message { header, data } => {
                let channel =
                    self.channels
                        .get(&header.channel_id)
                        .ok_or(DamageReason::UnknownChannel {
                            channel_id: header.channel_id,
                        })?;
                let message = decode_message(channel, header.log_time, &data)?;
                entries.push(Entry::Message(message));
            }
            _ => {}
        }
        Ok(())
    }

    /// Queues the entries of a record read whole.
    fn commit(&mut self, entries: Vec<Entry>) {
        for entry in entries {
            if matches!(entry, Entry::Message(_)) {
                self.messages_read += 1;
            }
            self.pending.push_back(entry);
        }
    }

    /// Reads the 8 magic bytes, failing with `truncated(bytes read)` if the file ends first.
    fn expect_magic(
        &mut self,
        truncated: impl FnOnce(usize) -> DamageReason,
    ) -> Result<(), DamageReason> {
        let mut magic = [0u8; 8];
        let available_bytes = read_up_to(&mut self.input, &mut magic)?;
        if available_bytes < magic.len() {
            return Err(truncated(available_bytes));
        }
        if magic != mcap::MAGIC {
            return Err(match self.stage {
                Stage::Magic => DamageReason::BadMagic,
                _ => DamageReason::BadEndMagic,
            });
        }
        if self.stage == Stage::Magic {
            self.data_crc.update(&magic);
        }
        self.offset_bytes += magic.len() as u64;
        Ok(())
    }
}

impl<R: Read> Iterator for RecordingReader<R> {
    type Item = Entry;

    fn next(&mut self) -> Option<Entry> {
        loop {
            if let Some(entry) = self.pending.pop_front() {
                return Some(entry);
            }
            if self.stage == Stage::Done {
                return None;
            }
            self.step();
        }
    }
}

/// Parses an attachment record.
fn read_attachment(opcode: u8, body: &[u8]) -> Result<RecordedAttachment, DamageReason> {
    let bad = |why: String| DamageReason::BadRecord { opcode, why };
    if !attachment_fits(body) {
        return Err(bad("the attachment's fields overrun the record".to_owned()));
    }
    let record = mcap::parse_record(opcode, body).map_err(|error| match error {
        McapError::BadAttachmentCrc { saved, calculated } => DamageReason::AttachmentCrc {
            name: attachment_name(body),
            saved,
            calculated,
        },
        other => bad(other.to_string()),
    })?;
    let Record::Attachment { header, data, .. } = record else {
        return Err(bad("not an attachment".to_owned()));
    };
    Ok(RecordedAttachment {
        t: run_time(header.log_time)
            .ok_or_else(|| bad(format!("log time {} ns out of range", header.log_time)))?,
        name: header.name,
        media_type: header.media_type,
        data: data.into_owned(),
    })
}

/// Decodes a message of `channel` logged at `log_time_ns`.
fn decode_message(
    channel: &ChannelInfo,
    log_time_ns: u64,
    data: &[u8],
) -> Result<Recorded, DamageReason> {
    let topic = channel.topic.clone();
    let t = run_time(log_time_ns).ok_or_else(|| DamageReason::TimeOutOfRange {
        topic: topic.clone(),
        log_time_ns,
    })?;
    let Some(kind) = &channel.kind else {
        return Ok(other_message(channel, t, data));
    };
    let bad = |why: String| DamageReason::BadMessage {
        topic: channel.topic.clone(),
        kind: kind.describe(),
        why,
    };
    Ok(match kind {
        // Only Foxglove reads these; `ChannelKind::classify` leaves them to `OtherMessage`.
        ChannelKind::Scene | ChannelKind::CameraCalibration | ChannelKind::Log => {
            other_message(channel, t, data)
        }
        ChannelKind::Image => {
            let image = CompressedImage::decode(data).map_err(|e| bad(e.to_string()))?;
            if image.format != JPEG_FORMAT {
                return Ok(other_message(channel, t, data));
            }
            Recorded::Image(ImageMessage {
                topic,
                frame_id: image.frame_id,
                t,
                jpeg: image.data.to_vec(),
            })
        }
        ChannelKind::Raw => Recorded::Raw(RawMessage {
            topic,
            t,
            bytes: RawBytes::decode(data).map_err(|e| bad(e.to_string()))?.data,
        }),
        ChannelKind::Json { schema_name } => Recorded::Json(JsonMessage {
            topic,
            schema_name: schema_name.clone(),
            t,
            value: serde_json::from_slice(data).map_err(|e| bad(e.to_string()))?,
        }),
        ChannelKind::Pose => {
            let message = PoseInFrame::decode(data).map_err(|e| bad(e.to_string()))?;
            let pose = message.pose.unwrap_or_default();
            let position_m = pose.position.unwrap_or_default();
            let heading = codec::rotation(&pose.orientation.unwrap_or_else(identity));
            Recorded::Pose(PoseMessage {
                topic,
                frame_id: message.frame_id,
                t,
                x_mm: position_m.x * codec::MM_PER_M,
                y_mm: position_m.y * codec::MM_PER_M,
                heading_rad: heading.euler_angles().2,
            })
        }
        ChannelKind::Transform => {
            let message = FrameTransform::decode(data).map_err(|e| bad(e.to_string()))?;
            Recorded::Transform(TransformMessage {
                topic,
                parent_frame_id: message.parent_frame_id,
                child_frame_id: message.child_frame_id,
                t,
                parent_from_child_mm: codec::isometry_mm(
                    &message.translation.unwrap_or_default(),
                    &message.rotation.unwrap_or_else(identity),
                ),
            })
        }
    })
}

fn other_message(channel: &ChannelInfo, t: Timestamp, data: &[u8]) -> Recorded {
    Recorded::Other(OtherMessage {
        topic: channel.topic.clone(),
        schema_name: channel.schema_name.clone(),
        message_encoding: channel.message_encoding.clone(),
        t,
        data: data.to_vec(),
    })
}

/// The rotation a missing quaternion field stands for.
fn identity() -> Quaternion {
    Quaternion {
        x: 0.0,
        y: 0.0,
        z: 0.0,
        w: 1.0,
    }
}

/// A run-clock time from an MCAP log time, if it fits.
fn run_time(log_time_ns: u64) -> Option<Timestamp> {
    i64::try_from(log_time_ns).ok().map(Timestamp::from_ns)
}

/// Parses a record body with the mcap crate.
fn parse(opcode: u8, body: &[u8]) -> Result<Record<'_>, DamageReason> {
    mcap::parse_record(opcode, body).map_err(|e| DamageReason::BadRecord {
        opcode,
        why: e.to_string(),
    })
}

/// The name of the attachment whose body is `body` (which [`attachment_fits`]), as far as it is
/// text.
fn attachment_name(body: &[u8]) -> String {
    let name_at = ATTACHMENT_TIMES_BYTES + STRING_LENGTH_BYTES;
    let len = body
        .get(ATTACHMENT_TIMES_BYTES..name_at)
        .and_then(|field| field.try_into().ok())
        .map_or(0, u32::from_le_bytes);
    let name = usize::try_from(len)
        .ok()
        .and_then(|len| body.get(name_at..name_at.checked_add(len)?))
        .unwrap_or_default();
    String::from_utf8_lossy(name).into_owned()
}

/// Whether an attachment body is long enough for `mcap::parse_record`, which slices it assuming
/// so (mcap 0.26 panics on a body that ends within 4 bytes after the data length field).
fn attachment_fits(body: &[u8]) -> bool {
    let string_end = |start: usize| -> Option<usize> {
        let len_field = body.get(start..start.checked_add(STRING_LENGTH_BYTES)?)?;
        let len = u32::from_le_bytes(len_field.try_into().ok()?);
        start
            .checked_add(STRING_LENGTH_BYTES)?
            .checked_add(usize::try_from(len).ok()?)
    };
    string_end(ATTACHMENT_TIMES_BYTES)
        .and_then(string_end)
        .and_then(|media_type_end| media_type_end.checked_add(DATA_LENGTH_BYTES + CRC_BYTES))
        .is_some_and(|needed| needed <= body.len())
}

/// Whether the records of an uncompressed chunk each end within it. The mcap crate's reader
/// assumes so (mcap 0.26 overflows a subtraction on a record that overruns the chunk).
fn uncompressed_records_fit(records: &[u8]) -> bool {
    let mut rest = records;
    while !rest.is_empty() {
        let Some((prefix, after_prefix)) = rest.split_first_chunk::<RECORD_PREFIX_BYTES>() else {
            return false;
        };
        let [_opcode, len @ ..] = *prefix;
        let fits = usize::try_from(u64::from_le_bytes(len))
            .ok()
            .and_then(|len| after_prefix.get(len..));
        match fits {
            Some(after_record) => rest = after_record,
            None => return false,
        }
    }
    true
}

/// The opcode and length prefix of a chunk record with `body`, to feed the sans-IO reader.
fn chunk_prefix(body: &[u8]) -> [u8; RECORD_PREFIX_BYTES] {
    let mut prefix = [0u8; RECORD_PREFIX_BYTES];
    prefix[0] = op::CHUNK;
    prefix[1..].copy_from_slice(&(body.len() as u64).to_le_bytes());
    prefix
}

/// The damage a chunk decoding error stands for.
fn chunk_damage(error: McapError) -> DamageReason {
    match error {
        McapError::BadChunkCrc { saved, calculated } => {
            DamageReason::ChunkCrc { saved, calculated }
        }
        McapError::DecompressionError(why) => DamageReason::Decompression { why },
        McapError::Io(error) => DamageReason::Decompression {
            why: error.to_string(),
        },
        McapError::UnsupportedCompression(compression) => {
            DamageReason::UnsupportedCompression { compression }
        }
        other => DamageReason::BadChunk {
            why: other.to_string(),
        },
    }
}

fn io_damage(error: std::io::Error) -> DamageReason {
    DamageReason::Io {
        why: error.to_string(),
    }
}

/// Reads until `buf` is full or the input ends; the number of bytes read.
fn read_up_to(input: &mut impl Read, buf: &mut [u8]) -> Result<usize, DamageReason> {
    let mut filled = 0;
    while let Some(rest) = buf.get_mut(filled..).filter(|rest| !rest.is_empty()) {
        match input.read(rest) {
            Ok(0) => break,
            Ok(n) => filled += n,
            Err(error) if error.kind() == ErrorKind::Interrupted => {}
            Err(error) => return Err(io_damage(error)),
        }
    }
    Ok(filled)
}

/// Fuzz body: reads arbitrary bytes as a recording — its head (header, attachments, metadata)
/// with the attachments looked up by name as a replay does, then all of it through the summary
/// and footer, its CRCs checked — and its JSON messages as maps. Must never panic, and the head
/// must agree with the whole read; returns whether the bytes are an undamaged recording.
pub fn fuzz_recording(data: &[u8]) -> bool {
    let mut reader = RecordingReader::new(data);
    let head = reader.read_head(|_| false);
    for attachment in &head.attachments {
        let found = head.attachment(&attachment.name).map(|a| a.name.as_str());
        assert_eq!(found, Some(attachment.name.as_str()));
        let _ = std::str::from_utf8(&attachment.data);
    }
    let recording = Recording::from_bytes(data);
    assert!(
        recording.attachments.starts_with(&head.attachments),
        "the head's attachments are the file's first"
    );
    if let Some(damage) = &head.damage {
        assert_eq!(
            recording.damage.as_ref(),
            Some(damage),
            "the head stops where the file does"
        );
    }
    for message in &recording.messages {
        if let Recorded::Json(json) = message {
            let _ = json.deserialize::<BTreeMap<String, serde_json::Value>>();
        }
    }
    recording.damage.is_none()
}
