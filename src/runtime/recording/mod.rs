//! A run's recording, and (in [`replay`]) its replay.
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
//! A live run (`run --lab`) records the same topics but the truth and the frames, with lab.toml in
//! place of the scenario and world, and marks on [`topic::FUSION_CLOCK`] when its fusion started
//! and how far each step (on the wall clock) ran it.
//!
//! The operator's window can begin a recording mid-run (its Record): that one has no frames, says
//! when it began ([`RECORDED_FROM_NS`]: fusion's last tick) and places each locomotive there where
//! the run's fusion had it; a replay starts its fusion from those placements (close to the run's
//! states, not bit for bit: the run's filters had a history).
//!
//! [`replay`] reads both back.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use firmware_bridge::protocol::{FromLoco, ToLoco};

use super::camera::{CameraMode, CameraOptions, CapturedFrame};
use super::closed_loop::LinkMessage;
use super::snapshot::{SnapshotDetail, SystemHealth};
use crate::config::{LabConfig, MarvelmindFamily};
use crate::fusion::run::SwitchSet;
use crate::fusion::{FusedState, FusionConfig};
use crate::geom::YardPoint;
use crate::hardware::ByteChunk;
use crate::io::files::Overwrite;
use crate::io::lab_files::RecordingTexts;
use crate::io::recording::{Recorder, RecordingError, RecordingHeader, foxglove_time};
use crate::measure::{LocoId, Measurement};
use crate::plan::{Direction, TrackGraph, TrackPos};
use crate::sim::marvelmind::Family;
use crate::sim::marvelmind_lab::SIM_REGISTRATION;
use crate::sim::scenario::Scenario;
use crate::sim::{TruthSample, YardEvent};
use crate::time::{Duration, Timestamp};

mod replay;
pub mod scene;

pub use replay::{
    CameraSource, Input, LIVE_MODE, RecordedInputs, Replay, ReplayError, ReplayOptions,
    ReplayProgress, ReplayReport, replay, replay_file, replay_file_observed, replay_observed,
    truth_sample,
};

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
    /// What holds the track (locks, ends of authority, wagons), whenever it changes.
    pub const OCCUPANCY: &str = "/yard/occupancy";
    /// The positioning systems' health, once a second (a simulated run's).
    pub const HEALTH: &str = "/yard/health";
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
    /// `/camera/<name>/image`: the frames as the camera delivered them; the camera named as its
    /// calibration names it (e.g. `ceiling-west`).
    pub fn camera_image(camera: &str) -> String {
        format!("{CAMERA}{camera}{IMAGE}")
    }
    /// `/camera/<name>/training`: the empty yard's frames the background trained on before the
    /// run's time 0 (logged at 0, in order), recorded with every frame so the detection replays.
    pub fn camera_training(camera: &str) -> String {
        format!("{CAMERA}{camera}{TRAINING}")
    }
    /// `/camera/<name>/preview`: a live run's frames at the preview's size (at most 480 px wide),
    /// every frame, beside every n-th whole on [`camera_image`].
    pub fn camera_preview(camera: &str) -> String {
        format!("{CAMERA}{camera}/preview")
    }
    /// The camera whose previews a topic of [`camera_preview`] records.
    pub fn preview_of(topic: &str) -> Option<&str> {
        let name = topic.strip_prefix(CAMERA)?.strip_suffix("/preview")?;
        (!name.is_empty() && !name.contains('/')).then_some(name)
    }
    /// The camera whose frames a topic of [`camera_image`] or [`camera_training`] records, and
    /// whether they are training frames.
    pub fn frames_of(topic: &str) -> Option<(&str, bool)> {
        let rest = topic.strip_prefix(CAMERA)?;
        let (name, training) = match rest.strip_suffix(IMAGE) {
            Some(name) => (name, false),
            None => (rest.strip_suffix(TRAINING)?, true),
        };
        (!name.is_empty() && !name.contains('/')).then_some((name, training))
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

/// The run setting of a recording begun mid-run (from the window's Record): the instant, ns on the
/// run's clock, of fusion's last tick before it. The recording places each locomotive there where
/// the run's fusion had it, and a replay starts its own fusion from those placements; a recording
/// made from the run's start has no such setting.
pub const RECORDED_FROM_NS: &str = "recorded_from_ns";

/// When a recording with `settings` began mid-run ([`RECORDED_FROM_NS`]); `None` from the run's
/// start, `Err` with the setting's text if it is no instant.
pub fn recorded_from(settings: &BTreeMap<String, String>) -> Result<Option<Timestamp>, String> {
    settings
        .get(RECORDED_FROM_NS)
        .map(|ns| {
            ns.parse::<i64>()
                .ok()
                .filter(|ns| *ns >= 0)
                .map(Timestamp::from_ns)
                .ok_or_else(|| ns.clone())
        })
        .transpose()
}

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
    /// Whether a file already at `path` is replaced (`run --force`) or refused.
    pub overwrite: Overwrite,
    pub sources: RunSources,
    /// Record every n-th frame time's camera frames (MJPEG runs: the JPEG as delivered); 0 records
    /// none.
    pub frames_every: u32,
}

/// Where fusion placed a locomotive at the start.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Placement {
    pub loco: LocoId,
    pub edge: String,
    pub s_mm: f64,
    pub facing: Direction,
}

/// What holds the track at one instant, recorded whenever it changes (by name: a recording
/// outlives the graph's ids) for the window's replay: each locomotive's locked stretches and end of
/// authority, and the wagons. A replay of the run does not read it.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Occupancy {
    pub locks: Vec<RecordedStretch>,
    pub ends_of_authority: Vec<RecordedEnd>,
    pub wagons: Vec<RecordedWagon>,
}

/// A stretch of one edge a locomotive holds locked.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct RecordedStretch {
    pub loco: LocoId,
    pub edge: String,
    pub lo_s_mm: f64,
    pub hi_s_mm: f64,
}

/// A locomotive's end of authority on the track.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct RecordedEnd {
    pub loco: LocoId,
    pub edge: String,
    pub s_mm: f64,
}

/// A wagon where it stands (its centre).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct RecordedWagon {
    pub name: String,
    pub edge: String,
    pub s_mm: f64,
    pub length_mm: f64,
}

impl Occupancy {
    /// The locks, ends of authority and wagons of a snapshot's `detail` on `graph`.
    pub fn of(graph: &TrackGraph, detail: &SnapshotDetail) -> Self {
        let edge = |id| graph.edge(id).name.clone();
        Self {
            locks: detail
                .locks
                .iter()
                .map(|l| RecordedStretch {
                    loco: l.loco,
                    edge: edge(l.edge),
                    lo_s_mm: l.lo_s_mm,
                    hi_s_mm: l.hi_s_mm,
                })
                .collect(),
            ends_of_authority: detail
                .locos
                .iter()
                .filter_map(|l| {
                    l.end_of_authority.map(|pos| RecordedEnd {
                        loco: l.loco,
                        edge: edge(pos.edge),
                        s_mm: pos.s_mm,
                    })
                })
                .collect(),
            wagons: detail
                .wagons
                .iter()
                .map(|w| RecordedWagon {
                    name: w.name.clone(),
                    edge: edge(w.pos.edge),
                    s_mm: w.pos.s_mm,
                    length_mm: w.length_mm,
                })
                .collect(),
        }
    }
}

/// The positioning systems' health at one instant, as the window showed it (an object: a JSON
/// channel takes no bare list).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct HealthRecord {
    pub systems: Vec<SystemHealth>,
}

/// Fusion's clock in a live run's recording.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub enum FusionClock {
    /// Fusion started at `t`: its ticks count from here.
    Started { t: Timestamp },
    /// A step ran fusion's ticks up to `t`, with every input recorded before it.
    AdvancedTo { t: Timestamp },
}

/// A link message as recorded: an object (a message without fields, such as `Resume`, serialises
/// to a bare string, which a JSON channel does not take) naming its locomotive.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct LinkRecord<M> {
    pub loco: LocoId,
    pub message: M,
}

/// A ground-truth sample as recorded (by edge name: a recording outlives the graph's ids).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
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

/// One step of a run as it is fused and recorded, simulated or live: the inputs the step read,
/// what fusion made of them, and what the yard did. [`RunRecorder::step`] writes it in one fixed
/// order — the inputs in the order fusion took them ([`Self::measurements`]), then the outputs —
/// which is the order a replay reads the file in, so the replay feeds its fusion as the run fed its
/// own. The events are the yard's ([`YardEvent`]) in a simulated run, the live run's own in the lab.
#[derive(Clone, Debug)]
pub struct RunStep<E = YardEvent> {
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
    /// The switch positions fusion was told.
    pub switches: Vec<SwitchSet>,
    /// What holds the track at the step's end, when it changed.
    pub occupancy: Option<Occupancy>,
    /// The positioning systems' health at the step's end, when it is taken (once a second).
    pub health: Option<Vec<SystemHealth>>,
    /// How far the step ran fusion's ticks, when the replay cannot tell it from the run's own
    /// clock (a live run's; a simulated run's replay ticks to the last recorded state).
    pub fusion_clock: Option<FusionClock>,
    /// The fused states of the step's ticks.
    pub fused: Vec<FusedState>,
    /// The ground truth (simulation only) and the events of the step.
    pub truth: Vec<TruthSample>,
    pub events: Vec<E>,
}

impl<E> Default for RunStep<E> {
    fn default() -> Self {
        Self {
            marvelmind_bytes: Vec::new(),
            marvelmind_fixes: Vec::new(),
            frames: Vec::new(),
            camera_fixes: Vec::new(),
            link: Vec::new(),
            odometry: Vec::new(),
            switches: Vec::new(),
            occupancy: None,
            health: None,
            fusion_clock: None,
            fused: Vec::new(),
            truth: Vec::new(),
            events: Vec::new(),
        }
    }
}

impl<E> RunStep<E> {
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
    /// The cameras' names in the calibration's order (a frame's camera index): its topics and
    /// frame ids.
    cameras: Vec<String>,
    /// What Foxglove's 3-D panel shows ([`scene`]).
    scene: scene::Scene,
    /// The file written, as the user named it.
    file_name: String,
    path: std::path::PathBuf,
    /// The file's length at the last flush.
    flushed_bytes: u64,
}

impl RunRecorder {
    /// Creates the file at `options.path` (refusing one already there unless
    /// `options.overwrite` replaces it) and writes the run's sources and settings.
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
            (attachment::MARVELMIND_REGISTRATION, SIM_REGISTRATION),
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
        // The scenario was read before the run started; one that does not parse here draws its
        // locomotives at the default size.
        let sizes = Scenario::parse(attachment::SCENARIO, &sources.scenario_toml)
            .map(|scenario| {
                scenario
                    .locos
                    .iter()
                    .map(|l| {
                        let size = scene::LocoSize {
                            length_mm: l.length_mm,
                            height_mm: l.marker_height_mm,
                        };
                        (l.id, size)
                    })
                    .collect()
            })
            .unwrap_or_default();
        Self::open(
            &options.path,
            options.overwrite,
            graph,
            &attachments,
            settings,
            fusion,
            sizes,
        )
    }

    /// Creates the file at `path` with the TOML `attachments` (name, text) and the metadata of
    /// `settings` and the fusion settings, then what Foxglove shows from the start (logged at 0):
    /// the plan's scene, and each calibrated camera's pose in the yard and intrinsics (at the
    /// scale its frames are delivered at, `settings`' camera scale).
    fn open(
        path: &Path,
        overwrite: Overwrite,
        graph: Arc<TrackGraph>,
        attachments: &[(String, String)],
        mut settings: BTreeMap<String, String>,
        fusion: &FusionConfig,
        sizes: BTreeMap<LocoId, scene::LocoSize>,
    ) -> Result<Self, RecordingError> {
        let header = RecordingHeader {
            library: format!("yardmaster {}", env!("CARGO_PKG_VERSION")),
            metadata: BTreeMap::new(),
        };
        let calibration = calibration_of(attachments);
        let cameras = calibration
            .as_ref()
            .map(|c| c.cameras.iter().map(|c| c.camera_id.clone()).collect())
            .unwrap_or_default();
        let scale = settings
            .get(camera_key::SCALE)
            .and_then(|s| s.parse::<f64>().ok())
            .filter(|s| s.is_finite() && *s > 0.0)
            .unwrap_or(1.0);
        let mut recorder = Recorder::create(path, overwrite, header)?;
        for (name, text) in attachments {
            recorder.attach(name, TOML, text.as_bytes(), Timestamp::ZERO)?;
        }
        settings.insert(
            "fusion".to_owned(),
            serde_json::to_string(fusion).unwrap_or_default(),
        );
        recorder.metadata(RUN_METADATA, settings)?;
        let scene = scene::Scene::new(sizes);
        scene.write_plan(&mut recorder, &graph, Timestamp::ZERO)?;
        for camera in calibration.iter().flat_map(|c| &c.cameras) {
            let name = &camera.camera_id;
            if let Some(plate_pose) = &camera.plate_pose {
                recorder.frame_transform(
                    &scene::camera_transform_topic(name),
                    scene::YARD_FRAME,
                    name,
                    Timestamp::ZERO,
                    &plate_pose.pose().yard_from_camera,
                )?;
            }
            let topic = scene::camera_calibration_topic(name);
            let stamp = foxglove_time(&topic, Timestamp::ZERO)?;
            let intrinsics = scene::camera_calibration(&camera.camera.scaled(scale), name, stamp);
            recorder.camera_calibration(&topic, Timestamp::ZERO, &intrinsics)?;
        }
        Ok(Self {
            recorder,
            graph,
            cameras,
            scene,
            file_name: path.display().to_string(),
            path: path.to_owned(),
            flushed_bytes: 0,
        })
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// How long the file was at its last flush (at least every second): what a split by size
    /// goes by.
    pub fn flushed_bytes(&self) -> u64 {
        self.flushed_bytes
    }

    /// The file written, as the user named it.
    pub fn file_name(&self) -> &str {
        &self.file_name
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

    /// Records one step of a run (see [`RunStep`]); its fusion clock mark and its events are logged
    /// at `t`, the step's end.
    pub fn step<E: Serialize + schemars::JsonSchema + std::fmt::Display>(
        &mut self,
        t: Timestamp,
        step: &RunStep<E>,
    ) -> Result<(), RecordingError> {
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
        if let Some(occupancy) = &step.occupancy {
            self.recorder
                .json(topic::OCCUPANCY, "yardmaster.Occupancy", t, occupancy)?;
        }
        if let Some(systems) = &step.health {
            let health = HealthRecord {
                systems: systems.clone(),
            };
            self.recorder
                .json(topic::HEALTH, "yardmaster.Health", t, &health)?;
        }
        if let Some(mark) = &step.fusion_clock {
            self.fusion_clock(t, mark)?;
        }
        for state in &step.fused {
            self.fused(state)?;
        }
        for tick in step.fused.chunk_by(|a, b| a.t == b.t) {
            let states: Vec<&FusedState> = tick.iter().collect();
            if let Some(first) = states.first() {
                self.scene
                    .write_locos(&mut self.recorder, &self.graph, first.t, &states)?;
            }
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

    /// A measurement on `topic` (one of [`topic`]'s measurement topics), at its arrival; a fix
    /// also as a sphere on its system's [`scene::fixes_topic`] and its lateral deviation on
    /// [`scene::lateral_topic`].
    pub fn measurement(&mut self, topic: &str, m: &Measurement) -> Result<(), RecordingError> {
        self.recorder
            .json(topic, "yardmaster.Measurement", m.t_arrival, m)?;
        let system = m.sensor.system;
        let fixes = scene::fixes_topic(system);
        let stamp = foxglove_time(&fixes, m.t_capture)?;
        if let Some(entity) = scene::fix_entity(m, stamp) {
            let update = foxglove::schemas::SceneUpdate {
                deletions: Vec::new(),
                entities: vec![entity],
            };
            self.recorder.scene_update(&fixes, m.t_arrival, &update)?;
        }
        if let Some(lateral) = scene::lateral_deviation(&self.graph, m) {
            self.recorder.json(
                &scene::lateral_topic(system),
                "yardmaster.LateralDeviation",
                m.t_arrival,
                &lateral,
            )?;
        }
        Ok(())
    }

    /// A camera frame as delivered, on its camera's topic by the calibration's name (its frame
    /// id too); a training frame (before time 0) is logged at 0.
    pub fn frame(&mut self, frame: &CapturedFrame) -> Result<(), RecordingError> {
        let name = self
            .cameras
            .get(frame.camera)
            .cloned()
            .unwrap_or_else(|| frame.camera.to_string());
        let (topic, t) = if frame.training {
            (topic::camera_training(&name), Timestamp::ZERO)
        } else if frame.preview {
            (topic::camera_preview(&name), frame.t_capture)
        } else {
            (topic::camera_image(&name), frame.t_capture)
        };
        self.recorder
            .compressed_image(&topic, &name, t, &frame.jpeg)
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

    /// A switch position fusion was told; when it changes the switch, the plan's scene again.
    pub fn switch(&mut self, set: &SwitchSet) -> Result<(), RecordingError> {
        self.recorder
            .json(topic::SWITCH, "yardmaster.SwitchSet", set.t, set)?;
        if let Some(id) = self.graph.switch_named(&set.switch)
            && self.scene.set_switch(id, set.position)
        {
            self.scene
                .write_plan(&mut self.recorder, &self.graph, set.t)?;
        }
        Ok(())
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

    /// An event, as JSON and as a `foxglove.Log` line (the event in words).
    pub fn event<T: Serialize + schemars::JsonSchema + std::fmt::Display>(
        &mut self,
        t: Timestamp,
        event: &T,
    ) -> Result<(), RecordingError> {
        self.recorder
            .json(topic::EVENTS, "yardmaster.YardEvent", t, event)?;
        self.recorder.log(
            scene::LOG_TOPIC,
            t,
            foxglove::schemas::log::Level::Info,
            "yardmaster",
            &event.to_string(),
        )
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
        if self.recorder.flush_if_due(now)? {
            // The length as the file system has it: what is on disk (or in its cache) now.
            self.flushed_bytes =
                std::fs::metadata(&self.path).map_or(self.flushed_bytes, |m| m.len());
        }
        Ok(())
    }

    /// Writes the summary and footer.
    pub fn finish(self) -> Result<(), RecordingError> {
        self.recorder.finish().map(|_| ())
    }
}

/// The live lab's recording (`run --lab`): the same topics as a simulated run's, without the
/// ground truth, plus every link message; the lab's files as attachments.
impl RunRecorder {
    /// The attachment name of the lab set-up a live run came from.
    pub const LAB_ATTACHMENT: &'static str = "lab.toml";

    /// Creates the file at `path` for a live run of `lab` and writes its sources — the plan,
    /// lab.toml, the Marvelmind registration, the calibration files — and its settings (the
    /// set-up's name, locomotives and Marvelmind system, `mode = "live"`, the fusion settings, and
    /// [`RECORDED_FROM_NS`] for a recording begun mid-run at `recorded_from`).
    pub fn create_live(
        path: &Path,
        overwrite: Overwrite,
        graph: Arc<TrackGraph>,
        lab: &LabConfig,
        texts: &RecordingTexts,
        fusion: &FusionConfig,
        recorded_from: Option<Timestamp>,
    ) -> Result<Self, RecordingError> {
        let mut attachments = vec![
            (attachment::LAYOUT.to_owned(), texts.layout.clone()),
            (Self::LAB_ATTACHMENT.to_owned(), texts.lab.clone()),
        ];
        if let Some(text) = &texts.registration {
            attachments.push((attachment::MARVELMIND_REGISTRATION.to_owned(), text.clone()));
        }
        for (name, text) in &texts.calibration {
            let name = format!("{}{name}", attachment::CALIBRATION);
            if !attachments.iter().any(|(n, _)| *n == name) {
                attachments.push((name, text.clone()));
            }
        }
        let locos: Vec<String> = lab.locos.iter().map(|l| l.id.0.to_string()).collect();
        let mut settings: BTreeMap<String, String> = [
            ("lab", lab.name.clone()),
            ("locos", locos.join(",")),
            ("marvelmind", lab.marvelmind.is_some().to_string()),
            ("mode", LIVE_MODE.to_owned()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_owned(), v))
        .collect();
        if let Some(m) = &lab.marvelmind {
            let family = match m.family {
                MarvelmindFamily::Realtime => Family::Realtime,
                MarvelmindFamily::Old => Family::Old,
            };
            settings.insert("marvelmind_family".to_owned(), family.name().to_owned());
            settings.insert("marvelmind_port".to_owned(), m.port.display().to_string());
        }
        if let Some(t) = recorded_from {
            settings.insert(RECORDED_FROM_NS.to_owned(), t.t_ns.to_string());
        }
        let sizes = lab
            .locos
            .iter()
            .map(|l| {
                let size = scene::LocoSize {
                    length_mm: l.length_mm,
                    height_mm: l.marker_height_mm,
                };
                (l.id, size)
            })
            .collect();
        Self::open(
            path,
            overwrite,
            graph,
            &attachments,
            settings,
            fusion,
            sizes,
        )
    }
}

/// The cameras' calibration among `attachments`; `None` when it is not there or does not load
/// (then a run has no cameras either).
fn calibration_of(
    attachments: &[(String, String)],
) -> Option<super::calibration::CameraSetCalibration> {
    super::calibration::CameraSetCalibration::parse(|name| {
        let wanted = format!("{}{name}", attachment::CALIBRATION);
        Ok(attachments
            .iter()
            .find(|(n, _)| *n == wanted)
            .map(|(_, text)| text.clone()))
    })
    .ok()
}

/// The cameras' names in the order of the calibration among `attachments` (a frame's camera
/// index); none when it is not there or does not load.
#[cfg(test)]
fn camera_names(attachments: &[(String, String)]) -> Vec<String> {
    calibration_of(attachments)
        .map(|calibration| {
            calibration
                .cameras
                .into_iter()
                .map(|camera| camera.camera_id)
                .collect()
        })
        .unwrap_or_default()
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
        for camera in ["ceiling-west", "ceiling-east", "7"] {
            assert_eq!(
                topic::frames_of(&topic::camera_image(camera)),
                Some((camera, false))
            );
            assert_eq!(
                topic::frames_of(&topic::camera_training(camera)),
                Some((camera, true))
            );
        }
        for other in [
            topic::CAMERA_FIX,
            "/camera//image",
            "/camera/a/b/image",
            "/camera/1/video",
        ] {
            assert_eq!(topic::frames_of(other), None, "{other}");
        }
    }

    /// The simulated lab's recording names its cameras as the calibration does, in its order.
    #[test]
    fn a_recording_names_the_cameras_as_their_calibration_does() {
        let attachments: Vec<(String, String)> = super::super::calibration::SIM_CALIBRATION_FILES
            .iter()
            .map(|(name, text)| {
                (
                    format!("{}{name}", attachment::CALIBRATION),
                    (*text).to_owned(),
                )
            })
            .collect();
        let names = camera_names(&attachments);
        let calibration = super::super::calibration::CameraSetCalibration::builtin_sim();
        let expected: Vec<String> = calibration
            .map(|c| c.cameras.into_iter().map(|c| c.camera_id).collect())
            .unwrap_or_default();
        assert_eq!(names, expected);
        assert!(names.iter().any(|n| n == "ceiling-west"), "{names:?}");
        assert!(names.iter().any(|n| n == "ceiling-east"), "{names:?}");
        assert_eq!(camera_names(&[]), Vec::<String>::new());
    }
}
