//! A run's recording and its replay.
//!
//! A simulated run records (`run --record FILE.mcap`) what it needs to be replayed and what it
//! produced, on the topics of [`topic`]: the Marvelmind system's raw bytes as they arrived, the
//! fixes decoded from them, the cameras' fixes, the statuses' odometry, the switch positions fusion
//! was told, where fusion placed each locomotive, every fused state (JSON, and a
//! `foxglove.PoseInFrame` per locomotive for Foxglove's 3-D panel), the run's events and the ground
//! truth, the bridges' statuses, and with `--camera-mjpeg` the cameras' frames as delivered
//! (`foxglove.CompressedImage`, every n-th frame time); the layout, scenario and world files, the
//! Marvelmind registration and the cameras' calibration as attachments; the run's settings as
//! metadata.
//!
//! A replay ([`replay`]) rebuilds the plan, the scenario's locomotives and the Marvelmind pipeline
//! from the attachments, feeds the recorded bytes through the same decoder, registration and
//! pre-filter, the recorded camera fixes and odometry and switch positions through the same
//! [`FusionRun`], and compares what comes out with the recorded fused states: for a recording of
//! a simulated run they are the same, bit for bit. The recorded camera fixes stand in for the frames
//! (a run records no frames); a replay of the frames is left to the camera pipeline's replay of a
//! frame folder (`io::frames_dir`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use firmware_bridge::protocol::LocoStatus;

use super::camera::CapturedFrame;
use super::fusion_run::{FusionRun, SwitchSet};
use super::marvelmind::{MarvelmindSetupError, sim_pipeline};
use crate::fusion::{FusedState, FusionConfig};
use crate::geom::YardPoint;
use crate::hardware::ByteChunk;
use crate::io::recording::{
    Damage, Recorded, Recorder, Recording, RecordingError, RecordingHeader,
};
use crate::measure::{LocoId, Measurement};
use crate::plan::{Direction, PlanError, TrackGraph, TrackPos, parse_layout};
use crate::sim::marvelmind::Family;
use crate::sim::{Scenario, ScenarioError, TruthSample, World, WorldError};
use crate::time::Timestamp;

/// The topics of a run's recording.
pub mod topic {
    pub const MARVELMIND_RAW: &str = "/marvelmind/raw";
    pub const MARVELMIND_FIX: &str = "/marvelmind/fix";
    pub const CAMERA_FIX: &str = "/camera/fix";
    pub const ODOMETRY: &str = "/loco/odometry";
    pub const SWITCH: &str = "/interlocking/switch";
    pub const PLACEMENT: &str = "/fusion/placement";
    pub const FUSED: &str = "/fused/state";
    /// Followed by the locomotive's number.
    pub const FUSED_POSE: &str = "/fused/pose/loco-";
    pub const EVENTS: &str = "/yard/events";
    /// The bridges' statuses as the controller last had them, every 100 ms.
    pub const STATUS: &str = "/loco/status";
    /// `/camera/<index>/image`: the frames as the camera delivered them.
    pub fn camera_image(camera: usize) -> String {
        format!("/camera/{camera}/image")
    }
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
        let header = RecordingHeader {
            library: format!("yardmaster {}", env!("CARGO_PKG_VERSION")),
            metadata: BTreeMap::new(),
        };
        let mut recorder = Recorder::create(&options.path, header)?;
        let sources = &options.sources;
        for (name, text) in [
            (attachment::LAYOUT, &sources.layout_toml),
            (attachment::SCENARIO, &sources.scenario_toml),
            (attachment::WORLD, &sources.world_toml),
        ] {
            recorder.attach(name, TOML, text.as_bytes(), Timestamp::ZERO)?;
        }
        recorder.attach(
            attachment::MARVELMIND_REGISTRATION,
            TOML,
            super::SIM_REGISTRATION.as_bytes(),
            Timestamp::ZERO,
        )?;
        for (name, text) in super::calibration::SIM_CALIBRATION_FILES {
            recorder.attach(
                &format!("{}{name}", attachment::CALIBRATION),
                TOML,
                text.as_bytes(),
                Timestamp::ZERO,
            )?;
        }
        let mut settings = settings;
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

    pub fn marvelmind_bytes(&mut self, chunk: &ByteChunk) -> Result<(), RecordingError> {
        self.recorder
            .raw_bytes(topic::MARVELMIND_RAW, chunk.t_arrival, &chunk.bytes)
    }

    /// A measurement on `topic` (one of [`topic`]'s measurement topics), at its arrival.
    pub fn measurement(&mut self, topic: &str, m: &Measurement) -> Result<(), RecordingError> {
        self.recorder
            .json(topic, "yardmaster.Measurement", m.t_arrival, m)
    }

    pub fn frame(&mut self, frame: &CapturedFrame) -> Result<(), RecordingError> {
        self.recorder.compressed_image(
            &topic::camera_image(frame.camera),
            &format!("camera-{}", frame.camera),
            frame.t_capture,
            &frame.jpeg,
        )
    }

    pub fn status(&mut self, t: Timestamp, status: &LocoStatus) -> Result<(), RecordingError> {
        self.recorder
            .json(topic::STATUS, "yardmaster.LocoStatus", t, status)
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

    /// Ends the chunk and flushes the file once a second of `wall` time has passed.
    pub fn flush_if_due(&mut self, wall: Timestamp) -> Result<(), RecordingError> {
        self.recorder.flush_if_due(wall).map(|_| ())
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
    /// The Marvelmind fixes the replay decoded, and the camera fixes recorded.
    pub marvelmind_fixes: Vec<Measurement>,
    pub camera_fixes: Vec<Measurement>,
    pub truth: Vec<RecordedTruth>,
    pub messages: usize,
    /// The recording's span on the run clock.
    pub end: Timestamp,
    /// Where a damaged recording stopped.
    pub damage: Option<Damage>,
    pub settings: BTreeMap<String, String>,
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
pub fn replay_file(path: &Path) -> Result<Replay, ReplayError> {
    replay(&Recording::read_file(path)?)
}

/// Replays `recording` (see the module's documentation).
pub fn replay(recording: &Recording) -> Result<Replay, ReplayError> {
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
    let settings = recording
        .metadata
        .iter()
        .find(|m| m.name == RUN_METADATA)
        .map(|m| m.entries.clone())
        .unwrap_or_default();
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
    let config = match settings.get("fusion") {
        Some(json) => serde_json::from_str(json).map_err(ReplayError::FusionSettings)?,
        None => FusionConfig::default(),
    };
    let mut placements = Vec::new();
    let mut fusion: Option<FusionRun> = None;
    let mut replay = Replay {
        graph: Arc::clone(&graph),
        fused: Vec::new(),
        recorded_fused: Vec::new(),
        mismatched: 0,
        first_mismatch: None,
        marvelmind_fixes: Vec::new(),
        camera_fixes: Vec::new(),
        truth: Vec::new(),
        messages: recording.messages.len(),
        end: Timestamp::ZERO,
        damage: recording.damage.clone(),
        settings,
    };
    for message in &recording.messages {
        replay.end = replay.end.max(message.t());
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
                topic::PLACEMENT => {
                    let p: Placement = parse(json)?;
                    let edge =
                        graph
                            .edge_named(&p.edge)
                            .ok_or_else(|| ReplayError::UnknownName {
                                topic: json.topic.clone(),
                                name: p.edge.clone(),
                            })?;
                    placements.push((p.loco, TrackPos { edge, s_mm: p.s_mm }, p.facing));
                }
                topic::CAMERA_FIX | topic::ODOMETRY => {
                    let m: Measurement = parse(json)?;
                    if json.topic == topic::CAMERA_FIX {
                        replay.camera_fixes.push(m);
                    }
                    started(&mut fusion, &graph, config, &placements).measurement(m);
                }
                topic::SWITCH => {
                    let set: SwitchSet = parse(json)?;
                    started(&mut fusion, &graph, config, &placements)
                        .switch_set(&set)
                        .ok_or_else(|| ReplayError::UnknownName {
                            topic: json.topic.clone(),
                            name: set.switch.clone(),
                        })?;
                }
                topic::FUSED => replay.recorded_fused.push(json.value.clone()),
                topic::TRUTH => replay.truth.push(parse(json)?),
                _ => {}
            },
            _ => {}
        }
    }
    let last_tick = replay
        .recorded_fused
        .last()
        .and_then(|v| Timestamp::deserialize(&v["t"]).ok())
        .unwrap_or(replay.end);
    let fusion = started(&mut fusion, &graph, config, &placements);
    fusion.advance_to(last_tick);
    replay.fused = fusion.outputs().to_vec();
    compare(&mut replay);
    Ok(replay)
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
        let header = RecordingHeader {
            library: format!("yardmaster {}", env!("CARGO_PKG_VERSION")),
            metadata: BTreeMap::new(),
        };
        let mut recorder = Recorder::create(path, header)?;
        for (name, text) in attachments {
            recorder.attach(name, TOML, text.as_bytes(), Timestamp::ZERO)?;
        }
        let mut settings = settings;
        settings.insert("mode".to_owned(), "live".to_owned());
        settings.insert(
            "fusion".to_owned(),
            serde_json::to_string(fusion).unwrap_or_default(),
        );
        recorder.metadata(RUN_METADATA, settings)?;
        Ok(Self { recorder, graph })
    }

    // LEAD-STUB: remove
    /// A message a locomotive's bridge sent, as the controller received it at `t`.
    pub fn from_loco(
        &mut self,
        t: Timestamp,
        loco: LocoId,
        message: &firmware_bridge::protocol::FromLoco,
    ) -> Result<(), RecordingError> {
        let record = serde_json::json!({ "loco": loco, "message": message });
        self.recorder
            .json("/loco/link/from", "yardmaster.FromLoco", t, &record)
    }

    // LEAD-STUB: remove
    /// A message the controller sent to a locomotive's bridge at `t` (heartbeats are skipped).
    pub fn to_loco(
        &mut self,
        t: Timestamp,
        loco: LocoId,
        message: &firmware_bridge::protocol::ToLoco,
    ) -> Result<(), RecordingError> {
        if matches!(message, firmware_bridge::protocol::ToLoco::Heartbeat { .. }) {
            return Ok(());
        }
        let record = serde_json::json!({ "loco": loco, "message": message });
        self.recorder
            .json("/loco/link/to", "yardmaster.ToLoco", t, &record)
    }
}
