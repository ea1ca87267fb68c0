//! The replay of a recording.
//!
//! A replay ([`replay`]) rebuilds the plan, the scenario's locomotives, the Marvelmind pipeline and
//! the cameras' pipelines from the attachments and feeds the raw data through the same code as the
//! run: the bytes through the decoder, registration and pre-filter; the frames, a frame time at a
//! time with the same hints, through the detection ([`FrameReplay`]); the orders and statuses
//! through the same [`StatusOdometry`]; all of it and the switch positions through the same
//! [`FusionRun`]. It compares what comes out with the recorded fused states (and camera fixes):
//! for a recording of a simulated run they are the same, bit for bit. The detection needs every
//! frame from the first training frame on; when the run recorded fewer, or the replay is asked not
//! to (`--no-frames`, much faster), the recorded camera fixes stand in and [`CameraSource`] says
//! why.
//!
//! A live run's replay builds the modem's feed from lab.toml and the registration and repeats
//! the steps its fusion-clock marks record: the same fused states, bit for bit.
//!
//! A file replays as a stream ([`replay_file`]), read twice from its start: its head (the
//! attachments, the settings and the training frames, all before the run's first instant), then
//! every message, one at a time. A file that is no MCAP file, is damaged before its first message,
//! or is another program's MCAP file is refused before anything is replayed; one damaged further on
//! replays up to the damage, which [`Replay::damage`] says.

use std::collections::BTreeMap;
use std::hash::{Hash as _, Hasher as _};
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use firmware_bridge::protocol::{FromLoco, ToLoco};

use super::super::calibration::CameraSetCalibration;
use super::super::camera::{CameraSetupError, FrameReplay, training_time};
use super::super::live_sensors::MarvelmindFeed;
use crate::config::LabConfig;
use crate::fusion::odometry::StatusOdometry;
use crate::fusion::run::{FusionRun, SwitchSet};
use crate::fusion::{FusedState, FusionConfig};
use crate::hardware::ByteChunk;
use crate::io::files::FileError;
use crate::io::recording::{
    Damage, Entry, ImageMessage, JsonMessage, Recorded, Recording, RecordingError, RecordingHead,
    RecordingReader,
};
use crate::measure::{LocoId, Measurement};
use crate::plan::{Direction, PlanError, TrackGraph, TrackPos, parse_layout};
use crate::sim::marvelmind::Family;
use crate::sim::marvelmind_lab::{MarvelmindSetupError, sim_pipeline};
use crate::sim::{Scenario, ScenarioError, TruthSample, World, WorldError};
use crate::time::{Duration, Timestamp};
use crate::ultrasonic::registration::Registration;

use super::{
    FusionClock, LinkRecord, Placement, RECORDED_FROM_NS, RUN_METADATA, RecordedTruth, RunRecorder,
    attachment, camera_key, recorded_from, topic,
};
use crate::config::DEFAULT_SCALE;
use crate::measure::SensorSystem;
use crate::stats::PositioningSystem;
use crate::stats::replay::{ReplayJudge, ReplayedCounts};
use crate::stats::report::{RunReport, SystemReport, WallFigures};
use crate::stats::series::{JourneyMark, journeys_of};

/// Why a recording's frames cannot go through the detection again, when they cannot.
fn frames_unreplayable(settings: &BTreeMap<String, String>) -> Option<String> {
    let get = |key: &str| settings.get(key).map(String::as_str);
    if get(camera_key::MJPEG) != Some("true") {
        return Some("the run had no MJPEG frames (`run --camera-mjpeg`)".to_owned());
    }
    if get(camera_key::FRAMES_EVERY) != Some("1") {
        return Some(format!(
            "the run recorded one frame time in {}, not every one (`--record-frames-every 1`)",
            get(camera_key::FRAMES_EVERY).unwrap_or("?")
        ));
    }
    if get(camera_key::MODE) == Some("stitched") {
        return Some(
            "the run's cameras fed fusion through the panorama (`--camera-mode stitched`)"
                .to_owned(),
        );
    }
    None
}

/// Where a replay's camera fixes come from.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "source", rename_all = "snake_case")]
pub enum CameraSource {
    /// The run had no cameras.
    None,
    /// The fixes the run recorded, and why not the frames.
    RecordedFixes { why: String },
    /// The recorded frames through the detection again.
    Frames {
        frames: u64,
        corrupt_frames: u64,
        /// Recorded camera fixes the detection did not give again exactly (or did not give).
        mismatched_fixes: usize,
    },
}

/// How to replay.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ReplayOptions {
    /// Run the recorded frames through the cameras' detection again, when they are all there;
    /// otherwise the recorded camera fixes stand in for them.
    pub frames: bool,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        Self { frames: true }
    }
}
/// A recorded message by what [`RunRecorder::step`] and its siblings wrote it as: how both replays
/// and the GUI's (`gui::replay`) read a recording.
pub enum Input {
    MarvelmindBytes(ByteChunk),
    /// A fix the run decoded from the Marvelmind bytes (a replay decodes its own; the GUI shows
    /// these).
    MarvelmindFix(JsonMessage),
    /// A camera frame (training or delivered), for the detection.
    Frame(ImageMessage),
    CameraFix(JsonMessage),
    /// A message on a locomotive's link, sent or received.
    Link(JsonMessage),
    Placement(JsonMessage),
    Switch(JsonMessage),
    /// What held the track (for the window's replay; a replay of the run does not read it).
    Occupancy(JsonMessage),
    /// The positioning systems' health (for the window's replay too).
    Health(JsonMessage),
    FusionClock(JsonMessage),
    Fused(JsonMessage),
    Truth(JsonMessage),
    Event(JsonMessage),
    /// An event in words, as the run logged it for Foxglove (`foxglove.Log`).
    LogLine {
        t: Timestamp,
        text: String,
    },
    /// What the run derived and a replay derives again (the odometry), the fused poses for
    /// Foxglove, and anything a replay does not read.
    Derived,
}

impl Input {
    /// What `message` was recorded as.
    pub fn of(message: Recorded) -> Self {
        match message {
            Recorded::Raw(raw) if raw.topic == topic::MARVELMIND_RAW => {
                Self::MarvelmindBytes(ByteChunk {
                    t_arrival: raw.t,
                    bytes: raw.bytes,
                })
            }
            Recorded::Image(image) => Self::Frame(image),
            Recorded::Json(json) => match json.topic.as_str() {
                topic::MARVELMIND_FIX => Self::MarvelmindFix(json),
                topic::CAMERA_FIX => Self::CameraFix(json),
                topic::PLACEMENT => Self::Placement(json),
                topic::SWITCH => Self::Switch(json),
                topic::OCCUPANCY => Self::Occupancy(json),
                topic::HEALTH => Self::Health(json),
                topic::FUSION_CLOCK => Self::FusionClock(json),
                topic::FUSED => Self::Fused(json),
                topic::TRUTH => Self::Truth(json),
                topic::EVENTS => Self::Event(json),
                other if topic::link_of(other).is_some() => Self::Link(json),
                _ => Self::Derived,
            },
            Recorded::Other(other) if other.topic == super::scene::LOG_TOPIC => {
                match <foxglove::schemas::Log as prost::Message>::decode(other.data.as_slice()) {
                    Ok(log) => Self::LogLine {
                        t: other.t,
                        text: log.message,
                    },
                    Err(_) => Self::Derived,
                }
            }
            _ => Self::Derived,
        }
    }
}

/// A recording file checked and opened: its head read (refused when it is no MCAP file, is
/// damaged before its first message or is not a yardmaster recording), then its messages as
/// [`Input`]s in file order, read as a stream from its start.
pub struct RecordedInputs {
    head: Head,
    source: Streamed<std::io::BufReader<std::fs::File>>,
}

impl RecordedInputs {
    /// Opens the recording at `path` and reads its head.
    pub fn open(path: &Path) -> Result<Self, ReplayError> {
        let mut file = crate::io::files::open_regular(path, u64::MAX)?;
        let read_error = |source| FileError::Read {
            path: path.to_owned(),
            source,
        };
        let len_bytes = file.metadata().map_err(read_error)?.len();
        let head = Head::read(&mut RecordingReader::new(std::io::BufReader::new(
            &mut file,
        )));
        head.check()?;
        file.seek(SeekFrom::Start(0)).map_err(read_error)?;
        let source = Streamed {
            reader: RecordingReader::new(std::io::BufReader::new(file)),
            len_bytes,
        };
        Ok(Self { head, source })
    }

    /// What comes before the first message: attachments, metadata.
    pub fn head(&self) -> &RecordingHead {
        &self.head.head
    }

    /// The run's settings.
    pub fn settings(&self) -> BTreeMap<String, String> {
        self.head.settings()
    }

    /// The text of the attachment `name`.
    pub fn text(&self, name: &'static str) -> Result<&str, ReplayError> {
        self.head.text(name)
    }

    /// Where the recording is damaged, once the messages have run out.
    pub fn damage(&self) -> Option<Damage> {
        self.source.damage()
    }

    /// How far into the file, and its length.
    pub fn bytes(&self) -> (u64, u64) {
        self.source.bytes()
    }
}

impl Iterator for RecordedInputs {
    type Item = Input;

    fn next(&mut self) -> Option<Input> {
        self.source.next_message().map(Input::of)
    }
}

/// Where a replay's messages come from: a recording file read as a stream, or one in memory.
trait Messages {
    /// The next message in file order; `None` at the end or at damage.
    fn next_message(&mut self) -> Option<Recorded>;
    /// Where the recording is damaged, once the messages have run out.
    fn damage(&self) -> Option<Damage>;
    /// How far into the file, and its length (0 and 0 for a recording in memory).
    fn bytes(&self) -> (u64, u64);
}

/// A recording file's messages, read as a stream.
struct Streamed<R> {
    reader: RecordingReader<R>,
    len_bytes: u64,
}

impl<R: Read> Messages for Streamed<R> {
    fn next_message(&mut self) -> Option<Recorded> {
        self.reader.by_ref().find_map(|entry| match entry {
            Entry::Message(message) => Some(message),
            Entry::Attachment(_) | Entry::Metadata(_) => None,
        })
    }

    fn damage(&self) -> Option<Damage> {
        self.reader.damage().cloned()
    }

    fn bytes(&self) -> (u64, u64) {
        (self.reader.offset_bytes(), self.len_bytes)
    }
}

/// A recording's messages in memory.
struct InMemory<'a> {
    messages: std::slice::Iter<'a, Recorded>,
    damage: Option<&'a Damage>,
}

impl Messages for InMemory<'_> {
    fn next_message(&mut self) -> Option<Recorded> {
        self.messages.next().cloned()
    }

    fn damage(&self) -> Option<Damage> {
        self.damage.cloned()
    }

    fn bytes(&self) -> (u64, u64) {
        (0, 0)
    }
}

/// What a replay knows before its first message: the recording's head, and how many training
/// frames each camera (by name) has.
struct Head {
    head: RecordingHead,
    training_frames: BTreeMap<String, u32>,
}

impl Head {
    /// Reads the head of a recording file: what comes before the first message, and the messages
    /// logged at 0 after it, which hold the training frames.
    fn read<R: Read>(reader: &mut RecordingReader<R>) -> Self {
        let mut training_frames = BTreeMap::new();
        let head = reader.read_head(|message| count_training(&mut training_frames, message));
        Self {
            head,
            training_frames,
        }
    }

    /// The head of a recording in memory.
    fn of(recording: &Recording) -> Self {
        let mut training_frames = BTreeMap::new();
        for message in &recording.messages {
            count_training(&mut training_frames, message);
        }
        Self {
            head: recording.head(),
            training_frames,
        }
    }

    /// The text of the attachment `name`.
    fn text(&self, name: &'static str) -> Result<&str, ReplayError> {
        let attachment = self
            .head
            .attachment(name)
            .ok_or(ReplayError::MissingAttachment(name))?;
        std::str::from_utf8(&attachment.data).map_err(|_| ReplayError::NotText { name })
    }

    /// The run's settings.
    fn settings(&self) -> BTreeMap<String, String> {
        self.head
            .metadata(RUN_METADATA)
            .map(|m| m.entries.clone())
            .unwrap_or_default()
    }

    /// Refuses a recording that is no MCAP file, is damaged before its first message, or is an
    /// MCAP file another program wrote.
    fn check(&self) -> Result<(), ReplayError> {
        if let Some(damage) = &self.head.damage
            && damage.messages_read == 0
        {
            return Err(ReplayError::Damaged(damage.clone()));
        }
        if self.head.attachment(attachment::LAYOUT).is_none()
            && self.head.metadata(RUN_METADATA).is_none()
        {
            return Err(ReplayError::NotYardmaster {
                library: self.head.header.library.clone(),
            });
        }
        Ok(())
    }
}

/// Counts `message` if it is a training frame; whether the training frames may go on after it:
/// they are logged at 0, before any frame of the run, so a later message or a delivered frame
/// ends them.
fn count_training(counts: &mut BTreeMap<String, u32>, message: &Recorded) -> bool {
    match message {
        Recorded::Image(image) => match topic::frames_of(&image.topic) {
            Some((camera, true)) => {
                *counts.entry(camera.to_owned()).or_default() += 1;
                true
            }
            _ => false,
        },
        other => other.t() <= Timestamp::ZERO,
    }
}

/// Why a recording cannot be replayed.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(transparent)]
    Open(#[from] RecordingError),
    #[error(transparent)]
    File(#[from] FileError),
    /// No MCAP file, or one damaged before its first message: nothing to replay.
    #[error(transparent)]
    Damaged(Damage),
    #[error(
        "an MCAP file, but not a yardmaster recording: it has neither the attachment '{}' nor \
         the metadata '{}' that `yardmaster run --record` writes (its header names the library \
         '{library}')",
        attachment::LAYOUT,
        RUN_METADATA
    )]
    NotYardmaster { library: String },
    #[error("the recording has no attachment '{0}', which `yardmaster run --record` writes")]
    MissingAttachment(&'static str),
    #[error("the recording's attachment '{name}' is not UTF-8 text")]
    NotText { name: &'static str },
    #[error("the recording's layout: {0}")]
    Layout(#[from] PlanError),
    #[error("the recording's scenario: {0}")]
    Scenario(#[from] ScenarioError),
    #[error("the recording's world: {0}")]
    World(#[from] WorldError),
    #[error("the recording's Marvelmind set-up: {0}")]
    Marvelmind(#[from] MarvelmindSetupError),
    #[error("the recording's fusion settings do not parse: {0}")]
    FusionSettings(serde_json::Error),
    #[error("a message on {topic} at {t_s:.3} s does not parse: {why}")]
    BadMessage {
        topic: String,
        t_s: f64,
        why: String,
    },
    #[error("a message on {topic} names '{name}', which the recording's layout does not have")]
    UnknownName { topic: String, name: String },
    #[error("the recording's settings lack '{0}', which a replay of its frames needs")]
    MissingSetting(&'static str),
    #[error("the recording's setting {key} = '{value}' does not parse")]
    BadSetting { key: &'static str, value: String },
    #[error("the recording's cameras: {0}")]
    Cameras(CameraSetupError),
    #[error("the recording's lab set-up: {0}")]
    Lab(crate::config::ConfigError),
    #[error("the recording's Marvelmind registration: {0}")]
    Registration(crate::ultrasonic::registration::RegistrationFileError),
    #[error("the recording's Marvelmind set-up: {0}")]
    LiveSensors(super::super::live_sensors::LiveSensorError),
    #[error(
        "a message on {topic} comes before the recording says when fusion started (a live \
         recording's first message)"
    )]
    NoFusionStart { topic: String },
    #[error("fusion's clock at {t_s:.3} s: {why}")]
    FusionClock { t_s: f64, why: String },
}

/// What a replay produced.
#[derive(Clone, Debug)]
pub struct Replay {
    pub graph: Arc<TrackGraph>,
    /// The fused states the replay computed, in tick order.
    pub fused: Vec<FusedState>,
    /// The fused states the run recorded, each as its time and the digest of its JSON (the
    /// JSON itself is not kept: an hour's states would take a gigabyte).
    pub recorded_fused: Vec<RecordedState>,
    /// Recorded states the replay computed differently (or did not compute): their count and the
    /// first one's index.
    pub mismatched: usize,
    /// When a recording begun mid-run (from the window) began; `None` for one from the run's
    /// start. Its replay's fusion starts there from the run's fused positions, without the
    /// history the run's filters had: its states are compared but not expected to match.
    pub recorded_from: Option<Timestamp>,
    pub first_mismatch: Option<usize>,
    /// The Marvelmind fixes the replay decoded, and the camera fixes (detected again from the
    /// frames, or as recorded: see [`Self::camera`]).
    pub marvelmind_fixes: Vec<Measurement>,
    pub camera_fixes: Vec<Measurement>,
    pub camera: CameraSource,
    /// The odometry the replay derived from the recorded link messages.
    pub odometry: Vec<Measurement>,
    pub truth: Vec<RecordedTruth>,
    /// The scenario's moves, and the moves the recorded events show run to a stop.
    pub moves_planned: usize,
    pub moves_completed: usize,
    /// Messages read.
    pub messages: usize,
    /// The recording's span on the run clock.
    pub end: Timestamp,
    /// Where a damaged recording stopped.
    pub damage: Option<Damage>,
    pub settings: BTreeMap<String, String>,
    /// What the replay counted beside the fixes (fusion's tallies and latencies, the refusals,
    /// the frames, the journeys), for the figures.
    pub counts: ReplayedCounts,
    /// The wall time each recorded frame took through its camera's pipeline again, ns.
    pub camera_processing_ns: Vec<i64>,
}

/// A fused state as the run recorded it, for the comparison.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RecordedState {
    /// Its tick, if the JSON has one.
    pub t: Option<Timestamp>,
    /// A 64-bit digest of its JSON value.
    pub digest: u64,
}

impl RecordedState {
    fn of(value: &serde_json::Value) -> Self {
        Self {
            t: Timestamp::deserialize(&value["t"]).ok(),
            digest: json_digest(value),
        }
    }
}

/// The digest of a JSON value: of its text, whose object keys serde_json writes in one order for
/// equal values.
fn json_digest(value: &serde_json::Value) -> u64 {
    let mut hasher = std::hash::DefaultHasher::new();
    value.to_string().hash(&mut hasher);
    hasher.finish()
}

impl Replay {
    /// A replay on `graph` about to read its first message.
    fn started(graph: &Arc<TrackGraph>, settings: BTreeMap<String, String>) -> Self {
        Self {
            graph: Arc::clone(graph),
            fused: Vec::new(),
            recorded_fused: Vec::new(),
            mismatched: 0,
            recorded_from: None,
            first_mismatch: None,
            marvelmind_fixes: Vec::new(),
            camera_fixes: Vec::new(),
            camera: CameraSource::None,
            odometry: Vec::new(),
            truth: Vec::new(),
            moves_planned: 0,
            moves_completed: 0,
            messages: 0,
            end: Timestamp::ZERO,
            damage: None,
            settings,
            counts: ReplayedCounts::default(),
            camera_processing_ns: Vec::new(),
        }
    }

    /// The next message from `source`: the span grows, and `progress` hears every thousandth.
    fn next(
        &mut self,
        source: &mut dyn Messages,
        progress: &mut dyn FnMut(ReplayProgress),
    ) -> Option<Recorded> {
        let message = source.next_message()?;
        self.end = self.end.max(message.t());
        if self.messages.is_multiple_of(PROGRESS_EVERY) {
            progress(self.progress(source));
        }
        self.messages += 1;
        Some(message)
    }

    fn progress(&self, source: &dyn Messages) -> ReplayProgress {
        let (bytes_done, bytes_total) = source.bytes();
        ReplayProgress {
            messages_done: self.messages,
            bytes_done,
            bytes_total,
            t: self.end,
        }
    }

    /// The recorded ground truth on the recording's plan; a sample on an edge the plan lacks is
    /// left out. The direction of travel along the edge is the heading of travel's (recorded)
    /// against the edge's at the position; the acceleration is not recorded, and the figures do
    /// not use it.
    pub fn truth_samples(&self) -> Vec<TruthSample> {
        self.truth
            .iter()
            .filter_map(|t| truth_sample(&self.graph, t))
            .collect()
    }

    /// Every message is read: the damage, if any, is known.
    fn read_all(&mut self, source: &dyn Messages, progress: &mut dyn FnMut(ReplayProgress)) {
        self.damage = source.damage();
        progress(self.progress(source));
    }
}

/// A recorded ground-truth sample on `graph` (see [`Replay::truth_samples`]); `None` on an edge
/// the plan lacks.
pub fn truth_sample(graph: &TrackGraph, t: &RecordedTruth) -> Option<TruthSample> {
    let pos = TrackPos {
        edge: graph.edge_named(&t.edge)?,
        s_mm: t.s_mm,
    };
    let along_edge_rad = graph.pose_at(pos).heading_rad;
    Some(TruthSample {
        t: t.t,
        loco: t.loco,
        pos,
        travel: if (t.heading_rad - along_edge_rad).cos() >= 0.0 {
            Direction::Increasing
        } else {
            Direction::Decreasing
        },
        speed_mm_per_s: t.speed_mm_per_s,
        accel_mm_per_s2: 0.0,
        xy: t.xy,
        heading_rad: t.heading_rad,
        front_heading_rad: t.heading_rad,
        moving: t.moving,
        odometer_mm: t.odometer_mm,
    })
}

fn parse<T: serde::de::DeserializeOwned>(
    message: &crate::io::recording::JsonMessage,
) -> Result<T, ReplayError> {
    message.deserialize().map_err(|e| ReplayError::BadMessage {
        topic: message.topic.clone(),
        t_s: message.t.as_secs_f64(),
        why: e.to_string(),
    })
}

/// Replays the recording at `path` (see the module's documentation), reading it as a stream: in
/// the memory of its largest chunk and the replay's results, whatever its length.
pub fn replay_file(path: &Path, options: &ReplayOptions) -> Result<Replay, ReplayError> {
    replay_file_observed(path, options, &mut |_| {})
}

/// [`replay_file`] with [`replay_observed`]'s progress. The file is read twice from its start:
/// its head (attachments, settings, training frames) first, then every message.
pub fn replay_file_observed(
    path: &Path,
    options: &ReplayOptions,
    progress: &mut dyn FnMut(ReplayProgress),
) -> Result<Replay, ReplayError> {
    let mut inputs = RecordedInputs::open(path)?;
    replay_source(&inputs.head, &mut inputs.source, options, progress)
}

/// Replays `recording` (see the module's documentation).
pub fn replay(recording: &Recording, options: &ReplayOptions) -> Result<Replay, ReplayError> {
    replay_observed(recording, options, &mut |_| {})
}

/// How far a replay has got, for a progress bar.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReplayProgress {
    pub messages_done: usize,
    /// How far into the file, and its length (both 0 for a recording in memory).
    pub bytes_done: u64,
    pub bytes_total: u64,
    /// The run clock at the message just replayed.
    pub t: Timestamp,
}

/// Messages replayed between two reports of [`ReplayProgress`].
const PROGRESS_EVERY: usize = 1000;

/// [`replay`], telling `progress` how far it has got every thousand messages and at the end.
pub fn replay_observed(
    recording: &Recording,
    options: &ReplayOptions,
    progress: &mut dyn FnMut(ReplayProgress),
) -> Result<Replay, ReplayError> {
    let head = Head::of(recording);
    head.check()?;
    let mut source = InMemory {
        messages: recording.messages.iter(),
        damage: recording.damage.as_ref(),
    };
    replay_source(&head, &mut source, options, progress)
}

/// Replays the messages of `source`, whose head is `head`: a live run's or a simulated run's.
fn replay_source(
    head: &Head,
    source: &mut dyn Messages,
    options: &ReplayOptions,
    progress: &mut dyn FnMut(ReplayProgress),
) -> Result<Replay, ReplayError> {
    let settings = head.settings();
    if settings.get("mode").map(String::as_str) == Some(LIVE_MODE) {
        return replay_live(head, source, settings, progress);
    }
    let layout = head.text(attachment::LAYOUT)?;
    let graph = Arc::new(parse_layout(attachment::LAYOUT, layout)?);
    let scenario = Scenario::parse(attachment::SCENARIO, head.text(attachment::SCENARIO)?)?;
    let mut world = World::parse(attachment::WORLD, head.text(attachment::WORLD)?)?;
    // The run may have streamed another packet family than its world file names.
    if let Some(family) = settings
        .get("marvelmind_family")
        .and_then(|name| Family::named(name))
    {
        world.marvelmind.emulator.family = family;
    }
    let resolved = scenario.resolve(&graph)?;
    let specs: Vec<_> = resolved.locos.iter().map(|l| l.spec.clone()).collect();
    let mut pipeline = sim_pipeline(&graph, &specs, &world)?;
    let config = fusion_settings(&settings)?;
    let mut cameras = frame_detection(head, &graph, &resolved, &settings, options)?;
    let mut placements = Vec::new();
    let mut fusion: Option<FusionRun> = None;
    let mut odometry = StatusOdometry::new();
    let mut recorded_camera_fixes = Vec::new();
    let mut journey_marks = Vec::new();
    let marvelmind_on = settings.get("marvelmind").map(String::as_str) == Some("true");
    // A recording begun mid-run starts its fusion where the run's stood then.
    let from = replay_from(&settings)?;
    let mut replay = Replay::started(&graph, settings);
    replay.recorded_from = (from > Timestamp::ZERO).then_some(from);
    replay.moves_planned = resolved.locos.iter().map(|l| l.moves.len()).sum();
    while let Some(message) = replay.next(source, progress) {
        let mut input = Input::of(message);
        if let Detection::Frames(frames) = &mut cameras {
            let measurements = match input {
                Input::Frame(image) => {
                    let measurements = frames.push(image);
                    input = Input::Derived;
                    measurements
                }
                _ => frames.flush(),
            };
            for m in measurements {
                replay.camera_fixes.push(m);
                started(&mut fusion, &graph, config, from, &placements).measurement(m);
            }
        }
        match input {
            Input::MarvelmindBytes(chunk) => {
                let fusion = started(&mut fusion, &graph, config, from, &placements);
                for output in pipeline.push(&chunk) {
                    replay.marvelmind_fixes.push(output.measurement);
                    fusion.measurement(output.measurement);
                }
            }
            Input::Placement(json) => placements.push(recorded_placement(&graph, &json)?),
            Input::CameraFix(json) => {
                let m: Measurement = parse(&json)?;
                if matches!(cameras, Detection::Frames(_)) {
                    recorded_camera_fixes.push(m);
                } else {
                    replay.camera_fixes.push(m);
                    started(&mut fusion, &graph, config, from, &placements).measurement(m);
                }
            }
            Input::Switch(json) => {
                recorded_switch(
                    started(&mut fusion, &graph, config, from, &placements),
                    &json,
                )?;
            }
            Input::Fused(json) => replay.recorded_fused.push(RecordedState::of(&json.value)),
            Input::Truth(json) => replay.truth.push(parse(&json)?),
            Input::Event(json) => {
                replay.moves_completed += usize::from(json.value.get("Stopped").is_some());
                journey_marks.extend(journey_mark(&json.value));
            }
            Input::Link(json) => {
                if let Some(m) = link_odometry(&json, &mut odometry, StatusTime::Bridge)? {
                    replay.odometry.push(m);
                    started(&mut fusion, &graph, config, from, &placements).measurement(m);
                }
            }
            // A simulated run's steps tick fusion on its own clock; the frames went to the
            // detection above; the Marvelmind fixes are decoded again from the bytes; what held
            // the track is the window's.
            Input::FusionClock(_)
            | Input::Occupancy(_)
            | Input::Health(_)
            | Input::Frame(_)
            | Input::MarvelmindFix(_)
            | Input::LogLine { .. }
            | Input::Derived => {}
        }
    }
    replay.read_all(source, progress);
    if let Detection::Frames(frames) = &mut cameras {
        for m in frames.flush() {
            replay.camera_fixes.push(m);
            started(&mut fusion, &graph, config, from, &placements).measurement(m);
        }
    }
    if let Detection::Frames(frames) = &mut cameras {
        replay.counts.corrupt_frames = Some(frames.detection.corrupt_frames);
        replay.counts.dropped_frames = Some(frames.dropped());
        replay.camera_processing_ns = std::mem::take(&mut frames.detection.processing_ns);
    }
    replay.camera = match cameras {
        Detection::Frames(frames) => CameraSource::Frames {
            frames: frames.detection.frames,
            corrupt_frames: frames.detection.corrupt_frames,
            mismatched_fixes: mismatched_measurements(&recorded_camera_fixes, &replay.camera_fixes),
        },
        Detection::Recorded { why } if !replay.camera_fixes.is_empty() => {
            CameraSource::RecordedFixes { why }
        }
        Detection::Recorded { .. } => CameraSource::None,
    };
    let last_tick = replay
        .recorded_fused
        .last()
        .and_then(|state| state.t)
        .unwrap_or(replay.end);
    if last_tick > replay.end || last_tick - Timestamp::ZERO > MAX_SIMULATED_SPAN {
        return Err(ReplayError::FusionClock {
            t_s: last_tick.as_secs_f64(),
            why: format!(
                "the last fused state is after the recording's last message ({:.3} s) or beyond \
                 a simulated run's {} h",
                replay.end.as_secs_f64(),
                MAX_SIMULATED_SPAN.as_secs_f64() / 3600.0
            ),
        });
    }
    let fusion = started(&mut fusion, &graph, config, from, &placements);
    fusion.advance_to(last_tick);
    replay.fused = fusion.outputs().to_vec();
    keep_latencies(&mut replay.counts, fusion);
    replay.counts.fusion = fusion.counts();
    replay.counts.marvelmind_rejections = marvelmind_on.then(|| pipeline.counts().rejections);
    replay.counts.journeys = journeys_of(journey_marks);
    compare(&mut replay);
    Ok(replay)
}

/// Keeps `fusion`'s sensors' latency pairs so far (before a live replay's fusion forgets them).
fn keep_latencies(counts: &mut ReplayedCounts, fusion: &FusionRun) {
    for system in [SensorSystem::Marvelmind, SensorSystem::Camera] {
        let pairs = fusion.latency_pairs(system);
        if !pairs.is_empty() {
            counts
                .latency_pairs
                .entry(system)
                .or_default()
                .extend_from_slice(pairs);
        }
    }
}

/// A recorded yard event as the start or end of a move, if it is one (a live run's events are
/// not).
fn journey_mark(value: &serde_json::Value) -> Option<JourneyMark> {
    #[derive(Deserialize)]
    struct Mark {
        t: Timestamp,
        loco: LocoId,
        #[serde(default)]
        target: String,
    }
    if let Some(started) = value.get("MoveStarted") {
        let Mark { t, loco, target } = Mark::deserialize(started).ok()?;
        return Some(JourneyMark::Started { t, loco, target });
    }
    let Mark { t, loco, .. } = Mark::deserialize(value.get("Stopped")?).ok()?;
    Some(JourneyMark::Stopped { t, loco })
}

/// The `mode` setting of a live run's recording.
pub const LIVE_MODE: &str = "live";

/// The fusion settings the run recorded (the defaults if it recorded none).
fn fusion_settings(settings: &BTreeMap<String, String>) -> Result<FusionConfig, ReplayError> {
    match settings.get("fusion") {
        Some(json) => serde_json::from_str(json).map_err(ReplayError::FusionSettings),
        None => Ok(FusionConfig::default()),
    }
}

/// Whose clock a recorded status's time is on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum StatusTime {
    /// The run's: a simulated bridge runs on the virtual clock.
    Bridge,
    /// The bridge's own (the lab's): placed on the run's by the offset the status reports.
    BridgeOwn,
}

/// A recorded link message through the odometry, as the run did: an order sent is remembered, a
/// status received gives a measurement.
fn link_odometry(
    json: &JsonMessage,
    odometry: &mut StatusOdometry,
    time: StatusTime,
) -> Result<Option<Measurement>, ReplayError> {
    match topic::link_of(&json.topic) {
        Some((loco, true)) => {
            odometry.sent(loco, &parse::<LinkRecord<ToLoco>>(json)?.message);
            Ok(None)
        }
        Some((loco, false)) => match parse::<LinkRecord<FromLoco>>(json)?.message {
            FromLoco::Status(status) => Ok(Some(match time {
                StatusTime::Bridge => odometry.received(loco, &status, json.t),
                StatusTime::BridgeOwn => odometry.received_on_bridge_clock(loco, &status, json.t),
            })),
            FromLoco::Ack { .. } | FromLoco::Refused { .. } => Ok(None),
        },
        None => Ok(None),
    }
}

/// Replays a live run's recording: the plan, lab.toml and the registration from its attachments;
/// the modem's bytes through the same feed (decoder, modem-clock placement, registration,
/// pre-filter), the orders and statuses through the same odometry, the placements, switch positions
/// and those into a [`FusionRun`] started where the run's started and advanced where the run's
/// steps advanced it. No truth: the figures are the systems' against the plan or the scan.
fn replay_live(
    head: &Head,
    source: &mut dyn Messages,
    settings: BTreeMap<String, String>,
    progress: &mut dyn FnMut(ReplayProgress),
) -> Result<Replay, ReplayError> {
    let layout = head.text(attachment::LAYOUT)?;
    let graph = Arc::new(parse_layout(attachment::LAYOUT, layout)?);
    let lab = LabConfig::parse(
        RunRecorder::LAB_ATTACHMENT,
        head.text(RunRecorder::LAB_ATTACHMENT)?,
        Path::new("."),
    )
    .map_err(ReplayError::Lab)?;
    let mut feed = match &lab.marvelmind {
        Some(marvelmind) => {
            let registration =
                Registration::from_toml_str(head.text(attachment::MARVELMIND_REGISTRATION)?)
                    .map_err(ReplayError::Registration)?;
            Some(
                MarvelmindFeed::new(&graph, &lab, marvelmind, registration)
                    .map_err(ReplayError::LiveSensors)?,
            )
        }
        None => None,
    };
    let config = fusion_settings(&settings)?;
    let mut fusion: Option<FusionRun> = None;
    // How far the run's steps have run fusion's ticks.
    let mut fusion_time = Timestamp::ZERO;
    let mut odometry = StatusOdometry::new();
    let from = replay_from(&settings)?;
    let mut replay = Replay::started(&graph, settings);
    replay.recorded_from = (from > Timestamp::ZERO).then_some(from);
    while let Some(message) = replay.next(source, progress) {
        match Input::of(message) {
            Input::MarvelmindBytes(chunk) => {
                let Some(feed) = feed.as_mut() else {
                    continue;
                };
                let fusion = live_fusion(&mut fusion, topic::MARVELMIND_RAW)?;
                for fix in feed.push(chunk).fixes {
                    replay.marvelmind_fixes.push(fix);
                    fusion.measurement(fix);
                }
            }
            Input::FusionClock(json) => match parse::<FusionClock>(&json)? {
                FusionClock::Started { t } => {
                    if fusion.is_some() {
                        return Err(clock_error(&json, "fusion starts a second time"));
                    }
                    fusion = Some(FusionRun::new(Arc::clone(&graph), config, t, &[]));
                    fusion_time = t;
                }
                FusionClock::AdvancedTo { t } => {
                    if t < fusion_time || t > json.t || t - fusion_time > MAX_FUSION_STEP {
                        return Err(clock_error(
                            &json,
                            &format!(
                                "a step to {:.3} s from {:.3} s (steps go forward, by at most \
                                 {} s, and never past their own record)",
                                t.as_secs_f64(),
                                fusion_time.as_secs_f64(),
                                MAX_FUSION_STEP.as_secs_f64()
                            ),
                        ));
                    }
                    fusion_time = t;
                    let fusion = live_fusion(&mut fusion, &json.topic)?;
                    replay.fused.extend_from_slice(fusion.advance_to(t));
                    keep_latencies(&mut replay.counts, fusion);
                    fusion.forget_history();
                }
            },
            Input::Placement(json) => {
                let (loco, pos, facing) = recorded_placement(&graph, &json)?;
                live_fusion(&mut fusion, &json.topic)?.place(loco, json.t, pos, facing);
            }
            Input::Switch(json) => {
                recorded_switch(live_fusion(&mut fusion, &json.topic)?, &json)?;
            }
            Input::Fused(json) => replay.recorded_fused.push(RecordedState::of(&json.value)),
            Input::Link(json) => {
                if let Some(m) = link_odometry(&json, &mut odometry, StatusTime::BridgeOwn)? {
                    replay.odometry.push(m);
                    live_fusion(&mut fusion, &json.topic)?.measurement(m);
                }
            }
            // A live run's camera fixes are fused as recorded: its frames are not all kept
            // whole (and never the background's training), so the detection cannot run again.
            Input::CameraFix(json) => {
                let m: Measurement = parse(&json)?;
                replay.camera_fixes.push(m);
                live_fusion(&mut fusion, &json.topic)?.measurement(m);
            }
            // A live run records no truth.
            Input::Frame(_)
            | Input::Occupancy(_)
            | Input::Health(_)
            | Input::Truth(_)
            | Input::Event(_)
            | Input::MarvelmindFix(_)
            | Input::LogLine { .. }
            | Input::Derived => {}
        }
    }
    replay.read_all(source, progress);
    if let Some(fusion) = &fusion {
        replay.counts.fusion = fusion.counts();
    }
    if !replay.camera_fixes.is_empty() {
        replay.camera = CameraSource::RecordedFixes {
            why: "a live run keeps its frames at the preview's size and every n-th whole, not \
                  the background's training: its camera fixes replay as recorded"
                .to_owned(),
        };
    }
    compare(&mut replay);
    Ok(replay)
}

/// A recorded placement on the recording's plan.
fn recorded_placement(
    graph: &TrackGraph,
    json: &JsonMessage,
) -> Result<(LocoId, TrackPos, Direction), ReplayError> {
    let p: Placement = parse(json)?;
    let edge = graph
        .edge_named(&p.edge)
        .ok_or_else(|| ReplayError::UnknownName {
            topic: json.topic.clone(),
            name: p.edge.clone(),
        })?;
    Ok((p.loco, TrackPos { edge, s_mm: p.s_mm }, p.facing))
}

/// A recorded switch position, told to `fusion`.
fn recorded_switch(fusion: &mut FusionRun, json: &JsonMessage) -> Result<(), ReplayError> {
    let set: SwitchSet = parse(json)?;
    fusion
        .switch_set(&set)
        .ok_or_else(|| ReplayError::UnknownName {
            topic: json.topic.clone(),
            name: set.switch.clone(),
        })
}

/// The longest step a live run's fusion may have taken: the controller steps it every 50 ms, so a
/// longer one is a stalled host; an hour is no run's. A bound keeps a damaged mark from running
/// fusion's 10 ms ticks for ever.
const MAX_FUSION_STEP: Duration = Duration::from_ms(3_600_000);
/// The longest simulated run a replay runs fusion for (a scenario runs minutes).
const MAX_SIMULATED_SPAN: Duration = Duration::from_ms(24 * 3_600_000);
/// The longest frame period a replay takes from a recording's settings (1 Hz cameras).
const MAX_FRAME_PERIOD: Duration = Duration::from_ms(1000);

/// A mark on fusion's clock the replay cannot follow.
fn clock_error(json: &JsonMessage, why: &str) -> ReplayError {
    ReplayError::FusionClock {
        t_s: json.t.as_secs_f64(),
        why: why.to_owned(),
    }
}

/// A live recording's fusion, once its start is read.
fn live_fusion<'a>(
    fusion: &'a mut Option<FusionRun>,
    topic: &str,
) -> Result<&'a mut FusionRun, ReplayError> {
    fusion.as_mut().ok_or_else(|| ReplayError::NoFusionStart {
        topic: topic.to_owned(),
    })
}

/// Where the replay's camera fixes come from.
enum Detection {
    Recorded { why: String },
    Frames(FrameGroups),
}

/// The cameras' detection for a replay of `recording`: the frames through the pipelines when the
/// options ask for it and the recording holds them all, else the recorded fixes (and why).
fn frame_detection(
    head: &Head,
    graph: &Arc<TrackGraph>,
    scenario: &crate::sim::ResolvedScenario,
    settings: &BTreeMap<String, String>,
    options: &ReplayOptions,
) -> Result<Detection, ReplayError> {
    if !options.frames {
        return Ok(Detection::Recorded {
            why: "`--no-frames` asked for the recorded fixes".to_owned(),
        });
    }
    if let Some(why) = frames_unreplayable(settings) {
        return Ok(Detection::Recorded { why });
    }
    let setting = |key: &'static str| -> Result<&str, ReplayError> {
        settings
            .get(key)
            .map(String::as_str)
            .ok_or(ReplayError::MissingSetting(key))
    };
    let bad = |key: &'static str| ReplayError::BadSetting {
        key,
        value: settings.get(key).cloned().unwrap_or_default(),
    };
    let scale: f64 = setting(camera_key::SCALE)?
        .parse()
        .map_err(|_| bad(camera_key::SCALE))?;
    let period = Duration::from_ns(
        setting(camera_key::PERIOD_NS)?
            .parse()
            .map_err(|_| bad(camera_key::PERIOD_NS))?,
    );
    if period <= Duration::ZERO || period > MAX_FRAME_PERIOD {
        return Err(bad(camera_key::PERIOD_NS));
    }
    let calibration = CameraSetCalibration::parse(|name| {
        let wanted = format!("{}{name}", attachment::CALIBRATION);
        Ok(head
            .head
            .attachment(&wanted)
            .and_then(|a| String::from_utf8(a.data.clone()).ok()))
    })
    .map_err(|e| ReplayError::Cameras(CameraSetupError::Calibration(e)))?;
    let detection =
        FrameReplay::new(graph, scenario, &calibration, scale).map_err(ReplayError::Cameras)?;
    let cameras: Vec<String> = calibration
        .cameras
        .iter()
        .map(|c| c.camera_id.clone())
        .collect();
    // The training frames' times are not recorded (they are before 0): each camera's frames stand
    // a period apart, the last a period before 0, as in the run.
    let training_frames = cameras
        .iter()
        .filter_map(|name| head.training_frames.get(name))
        .copied()
        .max()
        .unwrap_or(0);
    Ok(Detection::Frames(FrameGroups {
        detection,
        cameras,
        period,
        training_frames,
        trained: 0,
        pending: None,
        delivered: BTreeMap::new(),
    }))
}

/// The recorded frames gathered into the run's frame times (one frame per camera, consecutive in
/// the file) and read by the detection a frame time at a time.
struct FrameGroups {
    detection: FrameReplay,
    /// The cameras by the calibration's names, in its order (the detection's camera indices).
    cameras: Vec<String>,
    period: Duration,
    training_frames: u32,
    /// Training frame times read so far.
    trained: u32,
    pending: Option<PendingFrames>,
    /// Per camera index, its first and last delivered frame's times and how many it delivered.
    delivered: BTreeMap<usize, (Timestamp, Timestamp, u64)>,
}

/// One frame time's frames, as far as they have been read.
struct PendingFrames {
    t: Timestamp,
    training: bool,
    /// The JPEGs by camera index.
    jpegs: Vec<(usize, Vec<u8>)>,
}

impl FrameGroups {
    /// A recorded image: the measurements of the frame time it completes (if it starts the next).
    /// A frame of a camera the calibration does not name ends the frame time and is left out.
    fn push(&mut self, image: ImageMessage) -> Vec<Measurement> {
        let Some((camera, training)) = topic::frames_of(&image.topic)
            .and_then(|(name, training)| Some((self.camera_index(name)?, training)))
        else {
            return self.flush();
        };
        let next_time = self.pending.as_ref().is_some_and(|p| {
            p.training != training || p.t != image.t || p.jpegs.iter().any(|(c, _)| *c == camera)
        });
        let done = if next_time { self.flush() } else { Vec::new() };
        self.pending
            .get_or_insert_with(|| PendingFrames {
                t: image.t,
                training,
                jpegs: Vec::new(),
            })
            .jpegs
            .push((camera, image.jpeg));
        done
    }

    /// The index of the camera named `name` in the calibration's order.
    fn camera_index(&self, name: &str) -> Option<usize> {
        self.cameras.iter().position(|c| c == name)
    }

    /// The pending frame time through the detection: its measurements (none for training).
    fn flush(&mut self) -> Vec<Measurement> {
        let Some(pending) = self.pending.take() else {
            return Vec::new();
        };
        let jpegs: Vec<(usize, &[u8])> = pending
            .jpegs
            .iter()
            .map(|(camera, jpeg)| (*camera, jpeg.as_slice()))
            .collect();
        if pending.training {
            let t = training_time(self.period, self.training_frames, self.trained);
            self.trained += 1;
            // As in the run: the backgrounds learn, nothing is reported.
            self.detection.frame_time(t, &jpegs);
            return Vec::new();
        }
        for (camera, _) in &jpegs {
            let (_, last, count) = self
                .delivered
                .entry(*camera)
                .or_insert((pending.t, pending.t, 0));
            *last = pending.t;
            *count += 1;
        }
        self.detection.frame_time(pending.t, &jpegs)
    }

    /// The frame times between each camera's first and last delivered frame, a period apart,
    /// that the recording holds no frame of that camera for.
    fn dropped(&self) -> u64 {
        self.delivered
            .values()
            .map(|&(first, last, count)| {
                let times = ((last - first).ns as f64 / self.period.ns as f64).round() as u64 + 1;
                times.saturating_sub(count)
            })
            .sum()
    }
}

/// How many of `recorded` are not in `replayed` exactly, in order.
fn mismatched_measurements(recorded: &[Measurement], replayed: &[Measurement]) -> usize {
    let n = recorded.len().max(replayed.len());
    (0..n)
        .filter(|&i| recorded.get(i) != replayed.get(i))
        .count()
}

/// Fusion, started at `from` from the placements once the first input needs it.
fn started<'a>(
    fusion: &'a mut Option<FusionRun>,
    graph: &Arc<TrackGraph>,
    config: FusionConfig,
    from: Timestamp,
    placements: &[(LocoId, TrackPos, Direction)],
) -> &'a mut FusionRun {
    fusion.get_or_insert_with(|| FusionRun::new(Arc::clone(graph), config, from, placements))
}

/// Where a recording's fusion starts: the run's start, or where a recording begun mid-run says
/// ([`RECORDED_FROM_NS`]).
fn replay_from(settings: &BTreeMap<String, String>) -> Result<Timestamp, ReplayError> {
    let from = recorded_from(settings).map_err(|value| ReplayError::BadSetting {
        key: RECORDED_FROM_NS,
        value,
    })?;
    Ok(from.unwrap_or(Timestamp::ZERO))
}

/// Counts the recorded states the replay did not reproduce exactly.
fn compare(replay: &mut Replay) {
    let n = replay.recorded_fused.len().max(replay.fused.len());
    for i in 0..n {
        let same = match (replay.recorded_fused.get(i), replay.fused.get(i)) {
            (Some(recorded), Some(state)) => serde_json::to_value(state)
                .is_ok_and(|value| json_digest(&value) == recorded.digest),
            _ => false,
        };
        if !same {
            replay.mismatched += 1;
            replay.first_mismatch.get_or_insert(i);
        }
    }
}

/// What `replay --json` prints: how far the recording reproduced, how fast the replay ran, and the
/// positioning systems' figures.
#[derive(Clone, Debug, Serialize)]
pub struct ReplayReport {
    pub file: String,
    pub messages: usize,
    /// Where a damaged recording stopped, and why; null for a whole file.
    pub damage: Option<String>,
    pub fused_recorded: usize,
    pub fused_replayed: usize,
    /// Whether every recorded fused state came out of the replay bit for bit.
    pub reproduced: bool,
    pub mismatched: usize,
    pub first_mismatch_t_s: Option<f64>,
    /// When a recording begun mid-run (from the window) began, s on the run's clock; null for one
    /// from the run's start. Only a recording from the start is expected to reproduce: the other's
    /// fusion starts from the run's fused positions without the filters' history.
    pub recorded_from_s: Option<f64>,
    /// Where the camera fixes came from: the frames through the detection, or as recorded.
    pub camera: CameraSource,
    /// The recording's span on the run clock, s.
    pub span_s: f64,
    /// What the replay measured on the wall clock: its duration, its speed, and the cameras'
    /// processing time per frame when the frames went through the detection again.
    pub wall: WallFigures,
    pub systems: BTreeMap<PositioningSystem, SystemReport>,
    /// What the replay warns of, one sentence each (e.g. a `--plan` most fixes miss).
    pub warnings: Vec<String>,
}

impl Replay {
    /// The report of this replay of `file`, which took `wall_s` on the wall clock, with the
    /// systems' figures as `judge` finds them.
    pub fn report(&self, file: &Path, judge: &ReplayJudge<'_>, wall_s: f64) -> ReplayReport {
        let span_s = self.end.as_secs_f64();
        let first_mismatch_t_s = self.first_mismatch.and_then(|i| {
            self.fused
                .get(i)
                .map(|s| s.t)
                .or_else(|| self.recorded_fused.get(i)?.t)
                .map(Timestamp::as_secs_f64)
        });
        let mut wall = WallFigures::new(wall_s, span_s);
        if let CameraSource::Frames { .. } = self.camera {
            wall.add_camera_processing(PositioningSystem::Camera, &self.camera_processing_ns);
        }
        ReplayReport {
            file: file.display().to_string(),
            messages: self.messages,
            damage: self.damage.as_ref().map(ToString::to_string),
            fused_recorded: self.recorded_fused.len(),
            fused_replayed: self.fused.len(),
            reproduced: self.mismatched == 0,
            mismatched: self.mismatched,
            first_mismatch_t_s,
            recorded_from_s: self.recorded_from.map(Timestamp::as_secs_f64),
            camera: self.camera.clone(),
            span_s,
            wall,
            systems: judge.figures(),
            warnings: Vec::new(),
        }
    }

    /// The replay as a run report (for the report files): the recorded run's seed, scenario and
    /// moves, the replay's span and `report`'s figures.
    pub fn run_report(&self, report: &ReplayReport) -> RunReport {
        RunReport {
            seed: self
                .settings
                .get("seed")
                .and_then(|s| s.parse().ok())
                .unwrap_or(0),
            scenario: self.settings.get("scenario").cloned().unwrap_or_default(),
            layout: self.graph.name().to_owned(),
            scale: DEFAULT_SCALE,
            sim_duration_s: report.span_s,
            wall: report.wall.clone(),
            finished: self.damage.is_none(),
            ended_by: None,
            moves_planned: self.moves_planned,
            moves_completed: self.moves_completed,
            truth_samples: self.truth.len(),
            locos: Vec::new(),
            systems: report.systems.clone(),
            stops: Vec::new(),
            refusals: Vec::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::recording::RecordingHeader;
    use crate::runtime::recording::TOML;

    #[test]
    fn frames_replay_only_when_every_mjpeg_frame_was_recorded_per_camera() {
        let settings = |mjpeg: &str, every: &str, mode: &str| -> BTreeMap<String, String> {
            [
                (camera_key::MJPEG, mjpeg),
                (camera_key::FRAMES_EVERY, every),
                (camera_key::MODE, mode),
            ]
            .into_iter()
            .map(|(k, v)| (k.to_owned(), v.to_owned()))
            .collect()
        };
        assert_eq!(
            frames_unreplayable(&settings("true", "1", "per-camera")),
            None
        );
        assert_eq!(frames_unreplayable(&settings("true", "1", "both")), None);
        let why = |s| frames_unreplayable(&s).unwrap_or_default();
        assert!(why(settings("false", "1", "per-camera")).contains("--camera-mjpeg"));
        assert!(why(settings("true", "3", "per-camera")).contains("one frame time in 3,"));
        assert!(why(settings("true", "1", "stitched")).contains("panorama"));
        assert!(why(BTreeMap::new()).contains("--camera-mjpeg"));
    }

    /// A live recording of the test field with no Marvelmind section and `clock` marks.
    fn live_recording(marks: &[(i64, FusionClock)]) -> Recording {
        let lab = include_str!("../../../lab.example.toml");
        let lab = &lab[..lab.find("[marvelmind]").unwrap_or(lab.len())];
        let attachment = |name: &str, text: &str| crate::io::recording::RecordedAttachment {
            name: name.to_owned(),
            media_type: TOML.to_owned(),
            t: Timestamp::ZERO,
            data: text.as_bytes().to_vec(),
        };
        Recording {
            header: RecordingHeader {
                library: "test".to_owned(),
                metadata: BTreeMap::new(),
            },
            messages: marks
                .iter()
                .map(|(t_ns, mark)| {
                    Recorded::Json(crate::io::recording::JsonMessage {
                        topic: topic::FUSION_CLOCK.to_owned(),
                        schema_name: "yardmaster.FusionClock".to_owned(),
                        t: Timestamp::from_ns(*t_ns),
                        value: serde_json::to_value(mark).unwrap_or_default(),
                    })
                })
                .collect(),
            attachments: vec![
                attachment(
                    attachment::LAYOUT,
                    include_str!("../../../layout/test-field.toml"),
                ),
                attachment(RunRecorder::LAB_ATTACHMENT, lab),
            ],
            metadata: vec![crate::io::recording::RecordedMetadata {
                name: RUN_METADATA.to_owned(),
                entries: [("mode".to_owned(), LIVE_MODE.to_owned())].into(),
            }],
            damage: None,
        }
    }

    #[test]
    fn a_live_recording_whose_fusion_clock_runs_away_is_refused_not_followed() {
        let start = FusionClock::Started {
            t: Timestamp::from_ns(5),
        };
        let step = |t_ns| FusionClock::AdvancedTo {
            t: Timestamp::from_ns(t_ns),
        };
        // A step of 50 ms, as the controller takes them: followed.
        let fine = live_recording(&[(10, start), (50_000_010, step(50_000_000))]);
        let replayed = replay(&fine, &ReplayOptions::default());
        assert!(replayed.is_ok(), "{:?}", replayed.err());
        // A step past its own record, a step back, a step of a day, a second start: refused.
        let day_ns = 86_400 * 1_000_000_000;
        for marks in [
            vec![(10, start), (1_000, step(2_000))],
            vec![(10, start), (1_000, step(900)), (2_000, step(800))],
            vec![(10, start), (day_ns + 10, step(day_ns))],
            vec![(10, start), (20, start)],
        ] {
            let error = replay(&live_recording(&marks), &ReplayOptions::default())
                .err()
                .map(|e| e.to_string())
                .unwrap_or_default();
            assert!(error.starts_with("fusion's clock at"), "{marks:?}: {error}");
        }
        // A mark before fusion starts is named.
        let error = replay(&live_recording(&[(10, step(5))]), &ReplayOptions::default())
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            error.contains("before the recording says when fusion started"),
            "{error}"
        );
    }
}
