//! A run's recording and its replay.
//!
//! A simulated run records (`run --record FILE.mcap`) what it needs to be replayed and what it
//! produced, on the topics of [`topic`]: the Marvelmind system's raw bytes as they arrived and the
//! fixes decoded from them; with `--camera-mjpeg` the cameras' frames as delivered
//! (`foxglove.CompressedImage`, every n-th frame time; with every frame also the backgrounds'
//! training frames of the empty yard) and always their fixes; every message on each locomotive's
//! link, both ways, as the controller sent and received it (not the heartbeats), and the odometry
//! it derived from them; the switch positions fusion was told, where fusion placed each
//! locomotive, every fused state (JSON, and a `foxglove.PoseInFrame` per locomotive for Foxglove's
//! 3-D panel), the run's events and the ground truth; the layout, scenario and world files, the
//! Marvelmind registration and the cameras' calibration as attachments; the run's settings as
//! metadata.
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
//! A live run (`run --lab`) records the same topics but the truth and the frames, with lab.toml in
//! place of the scenario and world, and marks on [`topic::FUSION_CLOCK`] when its fusion started
//! and how far each step (on the wall clock) ran it. Its replay builds the modem's feed from
//! lab.toml and the registration and repeats those steps: the same fused states, bit for bit.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use firmware_bridge::protocol::{FromLoco, ToLoco};

use super::calibration::CameraSetCalibration;
use super::camera::{
    CameraMode, CameraOptions, CameraSetupError, CapturedFrame, FrameReplay, training_time,
};
use super::closed_loop::LinkMessage;
use super::live_sensors::MarvelmindFeed;
use super::marvelmind::{MarvelmindSetupError, sim_pipeline};
use crate::config::LabConfig;
use crate::fusion::odometry::StatusOdometry;
use crate::fusion::run::{FusionRun, SwitchSet};
use crate::fusion::{FusedState, FusionConfig};
use crate::geom::YardPoint;
use crate::hardware::ByteChunk;
use crate::io::recording::{
    Damage, Recorded, Recorder, Recording, RecordingError, RecordingHeader,
};
use crate::measure::{LocoId, Measurement};
use crate::plan::{Direction, PlanError, TrackGraph, TrackPos, parse_layout};
use crate::sim::marvelmind::Family;
use crate::sim::{Scenario, ScenarioError, TruthSample, World, WorldError, YardEvent};
use crate::time::{Duration, Timestamp};
use crate::ultrasonic::registration::Registration;

/// The topics of a run's recording.
pub mod topic {
    use crate::measure::LocoId;

    pub const MARVELMIND_RAW: &str = "/marvelmind/raw";
    pub const MARVELMIND_FIX: &str = "/marvelmind/fix";
    pub const CAMERA_FIX: &str = "/camera/fix";
    /// The odometry the controller derived from each status (for plots: a replay derives its own
    /// from the link's messages).
    pub const ODOMETRY: &str = "/loco/odometry";
    pub const SWITCH: &str = "/interlocking/switch";
    pub const PLACEMENT: &str = "/fusion/placement";
    /// When fusion started and how far each step ran its ticks (live runs: their steps follow the
    /// wall clock, so a replay repeats them from here).
    pub const FUSION_CLOCK: &str = "/fusion/clock";
    pub const FUSED: &str = "/fused/state";
    /// Followed by the locomotive's number.
    pub const FUSED_POSE: &str = "/fused/pose/loco-";
    pub const EVENTS: &str = "/yard/events";
    /// `/loco/<number>/to`: what the controller sent the locomotive's bridge (orders, authority,
    /// positions; not the heartbeats), as it sent it.
    pub fn to_loco(loco: LocoId) -> String {
        format!("{LOCO}{}{TO}", loco.0)
    }
    /// `/loco/<number>/from`: what the bridge said (each status, acknowledgement and refusal), as
    /// the controller received it.
    pub fn from_loco(loco: LocoId) -> String {
        format!("{LOCO}{}{FROM}", loco.0)
    }
    /// The locomotive whose link a topic of [`to_loco`] or [`from_loco`] records, and whether it
    /// is the sent direction.
    pub fn link_of(topic: &str) -> Option<(LocoId, bool)> {
        let rest = topic.strip_prefix(LOCO)?;
        let (number, sent) = match rest.strip_suffix(TO) {
            Some(number) => (number, true),
            None => (rest.strip_suffix(FROM)?, false),
        };
        Some((LocoId(number.parse().ok()?), sent))
    }
    const LOCO: &str = "/loco/";
    const TO: &str = "/to";
    const FROM: &str = "/from";
    /// `/camera/<index>/image`: the frames as the camera delivered them.
    pub fn camera_image(camera: usize) -> String {
        format!("{CAMERA}{camera}{IMAGE}")
    }
    /// `/camera/<index>/training`: the empty yard's frames the background trained on before the
    /// run's time 0 (logged at 0, in order), recorded with every frame so the detection replays.
    pub fn camera_training(camera: usize) -> String {
        format!("{CAMERA}{camera}{TRAINING}")
    }
    /// The camera whose frames a topic of [`camera_image`] or [`camera_training`] records, and
    /// whether they are training frames.
    pub fn frames_of(topic: &str) -> Option<(usize, bool)> {
        let rest = topic.strip_prefix(CAMERA)?;
        let (number, training) = match rest.strip_suffix(IMAGE) {
            Some(number) => (number, false),
            None => (rest.strip_suffix(TRAINING)?, true),
        };
        Some((number.parse().ok()?, training))
    }
    const CAMERA: &str = "/camera/";
    const IMAGE: &str = "/image";
    const TRAINING: &str = "/training";
    pub const TRUTH: &str = "/sim/truth";
}

/// Attachment names.
pub mod attachment {
    pub const LAYOUT: &str = "layout.toml";
    pub const SCENARIO: &str = "scenario.toml";
    pub const WORLD: &str = "world.toml";
    pub const MARVELMIND_REGISTRATION: &str = "calibration/marvelmind.toml";
    /// Followed by the calibration file's name.
    pub const CALIBRATION: &str = "calibration/";
}

/// The metadata record of the run's settings.
pub const RUN_METADATA: &str = "run";

/// The settings' names for the cameras.
mod camera_key {
    pub const MODE: &str = "camera_mode";
    pub const SCALE: &str = "camera_scale";
    pub const MJPEG: &str = "camera_mjpeg";
    pub const PERIOD_NS: &str = "camera_period_ns";
    pub const FRAMES_EVERY: &str = "frames_every";
}

/// The cameras' settings for the recording's metadata: what a replay needs to build the same
/// pipelines and to know whether the frames are all there.
pub(super) fn camera_settings(options: &CameraOptions, period: Duration) -> Vec<(String, String)> {
    let mode = match options.mode {
        CameraMode::PerCamera => "per-camera",
        CameraMode::Stitched => "stitched",
        CameraMode::Both => "both",
    };
    [
        (camera_key::MODE, mode.to_owned()),
        (camera_key::SCALE, options.scale.to_string()),
        (camera_key::MJPEG, options.mjpeg.to_string()),
        (camera_key::PERIOD_NS, period.ns.to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_owned(), v))
    .collect()
}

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
const TOML: &str = "application/toml";

/// The files a run came from, for the recording's attachments.
#[derive(Clone, Debug, PartialEq)]
pub struct RunSources {
    pub layout_toml: String,
    pub scenario_toml: String,
    pub world_toml: String,
}

/// What `run --record` asks for.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordOptions {
    pub path: PathBuf,
    pub sources: RunSources,
    /// Record every n-th frame time's camera frames (MJPEG runs: the JPEG as delivered); 0 records
    /// none.
    pub frames_every: u32,
}

/// Where fusion placed a locomotive at the start.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Placement {
    pub loco: LocoId,
    pub edge: String,
    pub s_mm: f64,
    pub facing: Direction,
}

/// Fusion's clock in a live run's recording.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum FusionClock {
    /// Fusion started at `t`: its ticks count from here.
    Started { t: Timestamp },
    /// A step ran fusion's ticks up to `t`, with every input recorded before it.
    AdvancedTo { t: Timestamp },
}

/// A link message as recorded: an object (a message without fields, such as `Resume`, serialises
/// to a bare string, which a JSON channel does not take) naming its locomotive.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LinkRecord<M> {
    pub loco: LocoId,
    pub message: M,
}

/// A ground-truth sample as recorded (by edge name: a recording outlives the graph's ids).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RecordedTruth {
    pub t: Timestamp,
    pub loco: LocoId,
    pub edge: String,
    pub s_mm: f64,
    pub xy: YardPoint,
    pub heading_rad: f64,
    pub speed_mm_per_s: f64,
    pub moving: bool,
    pub odometer_mm: f64,
}

/// One step of a simulated run as it is fused and recorded: the inputs the step read, what fusion
/// made of them, and what the yard did. [`RunRecorder::step`] writes it in one fixed order — the
/// inputs in the order fusion took them ([`Self::measurements`]), then the outputs — which is the
/// order a replay reads the file in, so the replay feeds its fusion as the run fed its own.
#[derive(Clone, Debug, Default)]
pub struct RunStep {
    /// The Marvelmind system's bytes as they arrived, and the fixes decoded from them.
    pub marvelmind_bytes: Vec<ByteChunk>,
    pub marvelmind_fixes: Vec<Measurement>,
    /// The cameras' frames as delivered (only those kept for the recording), and their fixes.
    pub frames: Vec<CapturedFrame>,
    pub camera_fixes: Vec<Measurement>,
    /// Every message on the locomotives' links (recorded without the heartbeats), and the
    /// odometry derived from them.
    pub link: Vec<LinkMessage>,
    pub odometry: Vec<Measurement>,
    /// The switch positions fusion was told, and the fused states of the step's ticks.
    pub switches: Vec<SwitchSet>,
    pub fused: Vec<FusedState>,
    /// The ground truth and the yard's events of the step.
    pub truth: Vec<TruthSample>,
    pub events: Vec<YardEvent>,
}

impl RunStep {
    /// The step's measurements in the order fusion takes them: Marvelmind's, the cameras', the
    /// odometry.
    pub fn measurements(&self) -> impl Iterator<Item = &Measurement> {
        self.marvelmind_fixes
            .iter()
            .chain(&self.camera_fixes)
            .chain(&self.odometry)
    }
}

/// A simulated run's recorder.
pub struct RunRecorder {
    recorder: Recorder<std::io::BufWriter<std::fs::File>>,
    graph: Arc<TrackGraph>,
}

impl RunRecorder {
    /// Creates the file and writes the run's sources and settings.
    pub fn create(
        options: &RecordOptions,
        graph: Arc<TrackGraph>,
        settings: BTreeMap<String, String>,
        fusion: &FusionConfig,
    ) -> Result<Self, RecordingError> {
        let sources = &options.sources;
        let mut attachments: Vec<(String, String)> = [
            (attachment::LAYOUT, sources.layout_toml.as_str()),
            (attachment::SCENARIO, &sources.scenario_toml),
            (attachment::WORLD, &sources.world_toml),
            (attachment::MARVELMIND_REGISTRATION, super::SIM_REGISTRATION),
        ]
        .into_iter()
        .map(|(name, text)| (name.to_owned(), text.to_owned()))
        .collect();
        for (name, text) in super::calibration::SIM_CALIBRATION_FILES {
            attachments.push((
                format!("{}{name}", attachment::CALIBRATION),
                (*text).to_owned(),
            ));
        }
        Self::open(&options.path, graph, &attachments, settings, fusion)
    }

    /// Creates the file at `path` with the TOML `attachments` (name, text) and the metadata of
    /// `settings` and the fusion settings.
    fn open(
        path: &Path,
        graph: Arc<TrackGraph>,
        attachments: &[(String, String)],
        mut settings: BTreeMap<String, String>,
        fusion: &FusionConfig,
    ) -> Result<Self, RecordingError> {
        let header = RecordingHeader {
            library: format!("yardmaster {}", env!("CARGO_PKG_VERSION")),
            metadata: BTreeMap::new(),
        };
        let mut recorder = Recorder::create(path, header)?;
        for (name, text) in attachments {
            recorder.attach(name, TOML, text.as_bytes(), Timestamp::ZERO)?;
        }
        settings.insert(
            "fusion".to_owned(),
            serde_json::to_string(fusion).unwrap_or_default(),
        );
        recorder.metadata(RUN_METADATA, settings)?;
        Ok(Self { recorder, graph })
    }

    pub fn placements(
        &mut self,
        t: Timestamp,
        placements: &[(LocoId, TrackPos, Direction)],
    ) -> Result<(), RecordingError> {
        for &(loco, pos, facing) in placements {
            let placement = Placement {
                loco,
                edge: self.graph.edge(pos.edge).name.clone(),
                s_mm: pos.s_mm,
                facing,
            };
            self.recorder
                .json(topic::PLACEMENT, "yardmaster.Placement", t, &placement)?;
        }
        Ok(())
    }

    /// Records one step of a simulated run (see [`RunStep`]), its events logged at `t`, the step's
    /// end.
    pub fn step(&mut self, t: Timestamp, step: &RunStep) -> Result<(), RecordingError> {
        for chunk in &step.marvelmind_bytes {
            self.marvelmind_bytes(chunk)?;
        }
        for fix in &step.marvelmind_fixes {
            self.measurement(topic::MARVELMIND_FIX, fix)?;
        }
        for frame in &step.frames {
            self.frame(frame)?;
        }
        for fix in &step.camera_fixes {
            self.measurement(topic::CAMERA_FIX, fix)?;
        }
        for message in &step.link {
            self.link(message)?;
        }
        for odometry in &step.odometry {
            self.measurement(topic::ODOMETRY, odometry)?;
        }
        for set in &step.switches {
            self.switch(set)?;
        }
        for state in &step.fused {
            self.fused(state)?;
        }
        for sample in &step.truth {
            self.truth(sample)?;
        }
        for event in &step.events {
            self.event(t, event)?;
        }
        Ok(())
    }

    pub fn marvelmind_bytes(&mut self, chunk: &ByteChunk) -> Result<(), RecordingError> {
        self.recorder
            .raw_bytes(topic::MARVELMIND_RAW, chunk.t_arrival, &chunk.bytes)
    }

    /// A measurement on `topic` (one of [`topic`]'s measurement topics), at its arrival.
    pub fn measurement(&mut self, topic: &str, m: &Measurement) -> Result<(), RecordingError> {
        self.recorder
            .json(topic, "yardmaster.Measurement", m.t_arrival, m)
    }

    /// A camera frame as delivered; a training frame (before time 0) is logged at 0.
    pub fn frame(&mut self, frame: &CapturedFrame) -> Result<(), RecordingError> {
        let (topic, t) = if frame.training {
            (topic::camera_training(frame.camera), Timestamp::ZERO)
        } else {
            (topic::camera_image(frame.camera), frame.t_capture)
        };
        self.recorder
            .compressed_image(&topic, &format!("camera-{}", frame.camera), t, &frame.jpeg)
    }

    /// A message on a locomotive's link, on its topic of [`topic::to_loco`] or
    /// [`topic::from_loco`].
    pub fn link(&mut self, message: &LinkMessage) -> Result<(), RecordingError> {
        match message {
            LinkMessage::Sent { t, loco, message } => self.to_loco(*t, *loco, message),
            LinkMessage::Received { t, loco, message } => self.from_loco(*t, *loco, message),
        }
    }

    /// A message the controller sent `loco`'s bridge at `t` (a heartbeat is not recorded).
    pub fn to_loco(
        &mut self,
        t: Timestamp,
        loco: LocoId,
        message: &ToLoco,
    ) -> Result<(), RecordingError> {
        if matches!(message, ToLoco::Heartbeat { .. }) {
            return Ok(());
        }
        let record = LinkRecord { loco, message };
        self.recorder
            .json(&topic::to_loco(loco), "yardmaster.ToLoco", t, &record)
    }

    /// A message the controller received from `loco`'s bridge at `t`.
    pub fn from_loco(
        &mut self,
        t: Timestamp,
        loco: LocoId,
        message: &FromLoco,
    ) -> Result<(), RecordingError> {
        let record = LinkRecord { loco, message };
        self.recorder
            .json(&topic::from_loco(loco), "yardmaster.FromLoco", t, &record)
    }

    /// A mark of fusion's clock, logged at `t`.
    pub fn fusion_clock(&mut self, t: Timestamp, mark: &FusionClock) -> Result<(), RecordingError> {
        self.recorder
            .json(topic::FUSION_CLOCK, "yardmaster.FusionClock", t, mark)
    }

    pub fn switch(&mut self, set: &SwitchSet) -> Result<(), RecordingError> {
        self.recorder
            .json(topic::SWITCH, "yardmaster.SwitchSet", set.t, set)
    }

    pub fn fused(&mut self, state: &FusedState) -> Result<(), RecordingError> {
        self.recorder
            .json(topic::FUSED, "yardmaster.FusedState", state.t, state)?;
        let heading_rad = self.graph.pose_at(state.pos()).heading_rad;
        self.recorder.pose(
            &format!("{}{}", topic::FUSED_POSE, state.loco.0),
            "yard",
            state.t,
            state.xy.x_mm,
            state.xy.y_mm,
            heading_rad,
        )
    }

    pub fn event<T: Serialize>(&mut self, t: Timestamp, event: &T) -> Result<(), RecordingError> {
        self.recorder
            .json(topic::EVENTS, "yardmaster.YardEvent", t, event)
    }

    pub fn truth(&mut self, sample: &TruthSample) -> Result<(), RecordingError> {
        let recorded = RecordedTruth {
            t: sample.t,
            loco: sample.loco,
            edge: self.graph.edge(sample.pos.edge).name.clone(),
            s_mm: sample.pos.s_mm,
            xy: sample.xy,
            heading_rad: sample.heading_rad,
            speed_mm_per_s: sample.speed_mm_per_s,
            moving: sample.moving,
            odometer_mm: sample.odometer_mm,
        };
        self.recorder
            .json(topic::TRUTH, "yardmaster.Truth", sample.t, &recorded)
    }

    /// Ends the chunk and flushes the file once a second has passed on the clock `now` comes from:
    /// a simulated run's virtual clock (so its bytes depend on nothing measured on the wall), a
    /// live run's wall clock.
    pub fn flush_if_due(&mut self, now: Timestamp) -> Result<(), RecordingError> {
        self.recorder.flush_if_due(now).map(|_| ())
    }

    /// Writes the summary and footer.
    pub fn finish(self) -> Result<(), RecordingError> {
        self.recorder.finish().map(|_| ())
    }
}

/// Why a recording cannot be replayed.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(transparent)]
    Open(#[from] RecordingError),
    #[error("the recording has no attachment '{0}': it was not made by `yardmaster run --record`")]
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
    LiveSensors(super::live_sensors::LiveSensorError),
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
    /// The fused states the run recorded, as JSON.
    pub recorded_fused: Vec<serde_json::Value>,
    /// Recorded states the replay computed differently (or did not compute): their count and the
    /// first one's index.
    pub mismatched: usize,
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
    pub messages: usize,
    /// The recording's span on the run clock.
    pub end: Timestamp,
    /// Where a damaged recording stopped.
    pub damage: Option<Damage>,
    pub settings: BTreeMap<String, String>,
}

impl Replay {
    /// A replay of `recording` on `graph` about to read its first message.
    fn started(
        graph: &Arc<TrackGraph>,
        recording: &Recording,
        settings: BTreeMap<String, String>,
    ) -> Self {
        Self {
            graph: Arc::clone(graph),
            fused: Vec::new(),
            recorded_fused: Vec::new(),
            mismatched: 0,
            first_mismatch: None,
            marvelmind_fixes: Vec::new(),
            camera_fixes: Vec::new(),
            camera: CameraSource::None,
            odometry: Vec::new(),
            truth: Vec::new(),
            moves_planned: 0,
            moves_completed: 0,
            messages: recording.messages.len(),
            end: Timestamp::ZERO,
            damage: recording.damage.clone(),
            settings,
        }
    }

    /// The `done`-th message is read: the span grows, and `progress` hears every thousandth.
    fn read(&mut self, done: usize, message: &Recorded, progress: &mut dyn FnMut(ReplayProgress)) {
        self.end = self.end.max(message.t());
        if done.is_multiple_of(PROGRESS_EVERY) {
            progress(ReplayProgress {
                messages_done: done,
                messages: self.messages,
                t: self.end,
            });
        }
    }

    /// The recorded ground truth on the recording's plan (the direction of travel and the
    /// acceleration are not recorded; the figures do not use them); a sample on an edge the plan
    /// lacks is left out.
    pub fn truth_samples(&self) -> Vec<TruthSample> {
        self.truth
            .iter()
            .filter_map(|t| {
                Some(TruthSample {
                    t: t.t,
                    loco: t.loco,
                    pos: TrackPos {
                        edge: self.graph.edge_named(&t.edge)?,
                        s_mm: t.s_mm,
                    },
                    travel: Direction::Increasing,
                    speed_mm_per_s: t.speed_mm_per_s,
                    accel_mm_per_s2: 0.0,
                    xy: t.xy,
                    heading_rad: t.heading_rad,
                    front_heading_rad: t.heading_rad,
                    moving: t.moving,
                    odometer_mm: t.odometer_mm,
                })
            })
            .collect()
    }

    /// Every message is read.
    fn read_all(&self, progress: &mut dyn FnMut(ReplayProgress)) {
        progress(ReplayProgress {
            messages_done: self.messages,
            messages: self.messages,
            t: self.end,
        });
    }
}

fn text_attachment<'a>(
    recording: &'a Recording,
    name: &'static str,
) -> Result<&'a str, ReplayError> {
    let attachment = recording
        .attachments
        .iter()
        .find(|a| a.name == name)
        .ok_or(ReplayError::MissingAttachment(name))?;
    std::str::from_utf8(&attachment.data).map_err(|_| ReplayError::NotText { name })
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

/// Replays the recording at `path` (see the module's documentation).
pub fn replay_file(path: &Path, options: &ReplayOptions) -> Result<Replay, ReplayError> {
    replay(&Recording::read_file(path)?, options)
}

/// [`replay_file`] with [`replay_observed`]'s progress.
pub fn replay_file_observed(
    path: &Path,
    options: &ReplayOptions,
    progress: &mut dyn FnMut(ReplayProgress),
) -> Result<Replay, ReplayError> {
    replay_observed(&Recording::read_file(path)?, options, progress)
}

/// Replays `recording` (see the module's documentation).
pub fn replay(recording: &Recording, options: &ReplayOptions) -> Result<Replay, ReplayError> {
    replay_observed(recording, options, &mut |_| {})
}

/// How far a replay has got, for a progress bar.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReplayProgress {
    pub messages_done: usize,
    pub messages: usize,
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
    let settings = recording
        .metadata
        .iter()
        .find(|m| m.name == RUN_METADATA)
        .map(|m| m.entries.clone())
        .unwrap_or_default();
    if settings.get("mode").map(String::as_str) == Some(LIVE_MODE) {
        return replay_live(recording, settings, progress);
    }
    let layout = text_attachment(recording, attachment::LAYOUT)?;
    let graph = Arc::new(parse_layout(attachment::LAYOUT, layout)?);
    let scenario = Scenario::parse(
        attachment::SCENARIO,
        text_attachment(recording, attachment::SCENARIO)?,
    )?;
    let mut world = World::parse(
        attachment::WORLD,
        text_attachment(recording, attachment::WORLD)?,
    )?;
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
    let mut cameras = frame_detection(recording, &graph, &resolved, &settings, options)?;
    let mut placements = Vec::new();
    let mut fusion: Option<FusionRun> = None;
    let mut odometry = StatusOdometry::new();
    let mut recorded_camera_fixes = Vec::new();
    let mut replay = Replay::started(&graph, recording, settings);
    replay.moves_planned = resolved.locos.iter().map(|l| l.moves.len()).sum();
    for (done, message) in recording.messages.iter().enumerate() {
        replay.read(done, message, progress);
        if let Detection::Frames(frames) = &mut cameras {
            let measurements = match message {
                Recorded::Image(image) => frames.push(image),
                _ => frames.flush(),
            };
            for m in measurements {
                replay.camera_fixes.push(m);
                started(&mut fusion, &graph, config, &placements).measurement(m);
            }
        }
        match message {
            Recorded::Raw(raw) if raw.topic == topic::MARVELMIND_RAW => {
                let chunk = ByteChunk {
                    t_arrival: raw.t,
                    bytes: raw.bytes.clone(),
                };
                let fusion = started(&mut fusion, &graph, config, &placements);
                for output in pipeline.push(&chunk) {
                    replay.marvelmind_fixes.push(output.measurement);
                    fusion.measurement(output.measurement);
                }
            }
            Recorded::Json(json) => match json.topic.as_str() {
                topic::PLACEMENT => placements.push(recorded_placement(&graph, json)?),
                topic::CAMERA_FIX => {
                    let m: Measurement = parse(json)?;
                    if matches!(cameras, Detection::Frames(_)) {
                        recorded_camera_fixes.push(m);
                    } else {
                        replay.camera_fixes.push(m);
                        started(&mut fusion, &graph, config, &placements).measurement(m);
                    }
                }
                topic::SWITCH => {
                    recorded_switch(started(&mut fusion, &graph, config, &placements), json)?;
                }
                topic::FUSED => replay.recorded_fused.push(json.value.clone()),
                topic::TRUTH => replay.truth.push(parse(json)?),
                topic::EVENTS => {
                    replay.moves_completed += usize::from(json.value.get("Stopped").is_some());
                }
                _ => {
                    if let Some(m) = link_odometry(json, &mut odometry, StatusTime::Bridge)? {
                        replay.odometry.push(m);
                        started(&mut fusion, &graph, config, &placements).measurement(m);
                    }
                }
            },
            _ => {}
        }
    }
    replay.read_all(progress);
    if let Detection::Frames(frames) = &mut cameras {
        for m in frames.flush() {
            replay.camera_fixes.push(m);
            started(&mut fusion, &graph, config, &placements).measurement(m);
        }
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
        .and_then(|v| Timestamp::deserialize(&v["t"]).ok())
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
    let fusion = started(&mut fusion, &graph, config, &placements);
    fusion.advance_to(last_tick);
    replay.fused = fusion.outputs().to_vec();
    compare(&mut replay);
    Ok(replay)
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
    /// The bridge's own (the lab's): the status counts as captured when it arrived.
    Arrival,
}

/// A recorded link message through the odometry, as the run did: an order sent is remembered, a
/// status received gives a measurement.
fn link_odometry(
    json: &crate::io::recording::JsonMessage,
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
                StatusTime::Arrival => odometry.received_on_arrival(loco, &status, json.t),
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
    recording: &Recording,
    settings: BTreeMap<String, String>,
    progress: &mut dyn FnMut(ReplayProgress),
) -> Result<Replay, ReplayError> {
    let layout = text_attachment(recording, attachment::LAYOUT)?;
    let graph = Arc::new(parse_layout(attachment::LAYOUT, layout)?);
    let lab = LabConfig::parse(
        RunRecorder::LAB_ATTACHMENT,
        text_attachment(recording, RunRecorder::LAB_ATTACHMENT)?,
        Path::new("."),
    )
    .map_err(ReplayError::Lab)?;
    let mut feed = match &lab.marvelmind {
        Some(marvelmind) => {
            let registration = Registration::from_toml_str(text_attachment(
                recording,
                attachment::MARVELMIND_REGISTRATION,
            )?)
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
    let mut replay = Replay::started(&graph, recording, settings);
    for (done, message) in recording.messages.iter().enumerate() {
        replay.read(done, message, progress);
        let json = match message {
            Recorded::Raw(raw) if raw.topic == topic::MARVELMIND_RAW => {
                let Some(feed) = feed.as_mut() else {
                    continue;
                };
                let chunk = ByteChunk {
                    t_arrival: raw.t,
                    bytes: raw.bytes.clone(),
                };
                let fusion = live_fusion(&mut fusion, &raw.topic)?;
                for fix in feed.push(chunk).fixes {
                    replay.marvelmind_fixes.push(fix);
                    fusion.measurement(fix);
                }
                continue;
            }
            Recorded::Json(json) => json,
            _ => continue,
        };
        match json.topic.as_str() {
            topic::FUSION_CLOCK => match parse::<FusionClock>(json)? {
                FusionClock::Started { t } => {
                    if fusion.is_some() {
                        return Err(clock_error(json, "fusion starts a second time"));
                    }
                    fusion = Some(FusionRun::new(Arc::clone(&graph), config, t, &[]));
                    fusion_time = t;
                }
                FusionClock::AdvancedTo { t } => {
                    if t < fusion_time || t > json.t || t - fusion_time > MAX_FUSION_STEP {
                        return Err(clock_error(
                            json,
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
                    fusion.forget_history();
                }
            },
            topic::PLACEMENT => {
                let (loco, pos, facing) = recorded_placement(&graph, json)?;
                live_fusion(&mut fusion, &json.topic)?.place(loco, json.t, pos, facing);
            }
            topic::SWITCH => recorded_switch(live_fusion(&mut fusion, &json.topic)?, json)?,
            topic::FUSED => replay.recorded_fused.push(json.value.clone()),
            _ => {
                if let Some(m) = link_odometry(json, &mut odometry, StatusTime::Arrival)? {
                    replay.odometry.push(m);
                    live_fusion(&mut fusion, &json.topic)?.measurement(m);
                }
            }
        }
    }
    replay.read_all(progress);
    compare(&mut replay);
    Ok(replay)
}

/// A recorded placement on the recording's plan.
fn recorded_placement(
    graph: &TrackGraph,
    json: &crate::io::recording::JsonMessage,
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
fn recorded_switch(
    fusion: &mut FusionRun,
    json: &crate::io::recording::JsonMessage,
) -> Result<(), ReplayError> {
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
fn clock_error(json: &crate::io::recording::JsonMessage, why: &str) -> ReplayError {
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
enum Detection<'a> {
    Recorded { why: String },
    Frames(FrameGroups<'a>),
}

/// The cameras' detection for a replay of `recording`: the frames through the pipelines when the
/// options ask for it and the recording holds them all, else the recorded fixes (and why).
fn frame_detection<'a>(
    recording: &'a Recording,
    graph: &Arc<TrackGraph>,
    scenario: &crate::sim::ResolvedScenario,
    settings: &BTreeMap<String, String>,
    options: &ReplayOptions,
) -> Result<Detection<'a>, ReplayError> {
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
        Ok(recording
            .attachments
            .iter()
            .find(|a| a.name == wanted)
            .and_then(|a| String::from_utf8(a.data.clone()).ok()))
    })
    .map_err(|e| ReplayError::Cameras(CameraSetupError::Calibration(e)))?;
    let detection =
        FrameReplay::new(graph, scenario, &calibration, scale).map_err(ReplayError::Cameras)?;
    // The training frames' times are not recorded (they are before 0): each camera's frames stand
    // a period apart, the last a period before 0, as in the run.
    let mut training = vec![0u32; detection.cameras()];
    for message in &recording.messages {
        if let Recorded::Image(image) = message
            && let Some((camera, true)) = topic::frames_of(&image.topic)
            && let Some(count) = training.get_mut(camera)
        {
            *count += 1;
        }
    }
    Ok(Detection::Frames(FrameGroups {
        detection,
        period,
        training_frames: training.into_iter().max().unwrap_or(0),
        trained: 0,
        pending: None,
    }))
}

/// The recorded frames gathered into the run's frame times (one frame per camera, consecutive in
/// the file) and read by the detection a frame time at a time.
struct FrameGroups<'a> {
    detection: FrameReplay,
    period: Duration,
    training_frames: u32,
    /// Training frame times read so far.
    trained: u32,
    pending: Option<PendingFrames<'a>>,
}

/// One frame time's frames, as far as they have been read.
struct PendingFrames<'a> {
    t: Timestamp,
    training: bool,
    /// The recording's JPEGs, borrowed.
    jpegs: Vec<(usize, &'a [u8])>,
}

impl<'a> FrameGroups<'a> {
    /// A recorded image: the measurements of the frame time it completes (if it starts the next).
    fn push(&mut self, image: &'a crate::io::recording::ImageMessage) -> Vec<Measurement> {
        let Some((camera, training)) = topic::frames_of(&image.topic) else {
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
            .push((camera, image.jpeg.as_slice()));
        done
    }

    /// The pending frame time through the detection: its measurements (none for training).
    fn flush(&mut self) -> Vec<Measurement> {
        let Some(pending) = self.pending.take() else {
            return Vec::new();
        };
        if pending.training {
            let t = training_time(self.period, self.training_frames, self.trained);
            self.trained += 1;
            // As in the run: the backgrounds learn, nothing is reported.
            self.detection.frame_time(t, &pending.jpegs);
            return Vec::new();
        }
        self.detection.frame_time(pending.t, &pending.jpegs)
    }
}

/// How many of `recorded` are not in `replayed` exactly, in order.
fn mismatched_measurements(recorded: &[Measurement], replayed: &[Measurement]) -> usize {
    let n = recorded.len().max(replayed.len());
    (0..n)
        .filter(|&i| recorded.get(i) != replayed.get(i))
        .count()
}

/// Fusion, started from the placements once the first input needs it.
fn started<'a>(
    fusion: &'a mut Option<FusionRun>,
    graph: &Arc<TrackGraph>,
    config: FusionConfig,
    placements: &[(LocoId, TrackPos, Direction)],
) -> &'a mut FusionRun {
    fusion.get_or_insert_with(|| {
        FusionRun::new(Arc::clone(graph), config, Timestamp::ZERO, placements)
    })
}

/// Counts the recorded states the replay did not reproduce exactly.
fn compare(replay: &mut Replay) {
    let n = replay.recorded_fused.len().max(replay.fused.len());
    for i in 0..n {
        let same = match (replay.recorded_fused.get(i), replay.fused.get(i)) {
            (Some(recorded), Some(state)) => {
                serde_json::to_value(state).is_ok_and(|value| &value == recorded)
            }
            _ => false,
        };
        if !same {
            replay.mismatched += 1;
            replay.first_mismatch.get_or_insert(i);
        }
    }
}

/// The live lab's recording (`run --lab`): the same topics as a simulated run's, without the
/// ground truth, plus every link message; the lab's files as attachments.
impl RunRecorder {
    /// The attachment name of the lab set-up a live run came from.
    pub const LAB_ATTACHMENT: &'static str = "lab.toml";

    /// Creates the file at `path` for a live run on `graph` and writes its sources and settings:
    /// `attachments` are (name, text) pairs — [`attachment::LAYOUT`], [`Self::LAB_ATTACHMENT`],
    /// [`attachment::MARVELMIND_REGISTRATION`] and every calibration file as
    /// [`attachment::CALIBRATION`]`<name>`; `settings` go to the [`RUN_METADATA`] record with
    /// `mode = "live"` and the fusion settings added.
    pub fn create_live(
        path: &Path,
        graph: Arc<TrackGraph>,
        attachments: &[(String, String)],
        settings: BTreeMap<String, String>,
        fusion: &FusionConfig,
    ) -> Result<Self, RecordingError> {
        let mut settings = settings;
        settings.insert("mode".to_owned(), LIVE_MODE.to_owned());
        Self::open(path, graph, attachments, settings, fusion)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_link_topic_names_its_locomotive_and_direction() {
        for loco in [LocoId(1), LocoId(42), LocoId(u16::MAX)] {
            assert_eq!(topic::link_of(&topic::to_loco(loco)), Some((loco, true)));
            assert_eq!(topic::link_of(&topic::from_loco(loco)), Some((loco, false)));
        }
        for other in [
            topic::ODOMETRY,
            "/loco/x/to",
            "/loco//from",
            "/loco/70000/to",
            "/loco/1/sideways",
            "",
        ] {
            assert_eq!(topic::link_of(other), None, "{other}");
        }
    }

    #[test]
    fn a_frame_topic_names_its_camera_and_whether_it_trained_the_background() {
        for camera in [0, 1, 7] {
            assert_eq!(
                topic::frames_of(&topic::camera_image(camera)),
                Some((camera, false))
            );
            assert_eq!(
                topic::frames_of(&topic::camera_training(camera)),
                Some((camera, true))
            );
        }
        for other in [topic::CAMERA_FIX, "/camera/-1/image", "/camera/1/video"] {
            assert_eq!(topic::frames_of(other), None, "{other}");
        }
    }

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
        let lab = include_str!("../../lab.example.toml");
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
                    include_str!("../../layout/test-field.toml"),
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
