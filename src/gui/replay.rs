//! The GUI's replay backend (`yardmaster gui --replay FILE.mcap`): a recording indexed once into
//! time-ordered series of what the views show, "the yard at time t" answered from them by binary
//! search, and a player thread that plays it on the wall clock.
//!
//! [`open_replay`] reads the file once as a stream, through the same classification of its messages
//! as `yardmaster replay` ([`RecordedInputs`], [`Input`]), and keeps the light messages: the fused
//! states, the Marvelmind and camera fixes, each bridge's statuses, the orders and authorities sent,
//! the switch positions, what held the track and the health (as the run recorded them), the events
//! (in words, as the run logged them) and the truth. Of the camera frames it keeps one per camera
//! every [`FRAME_KEEP_PERIOD`] within [`FRAME_BUDGET_BYTES`], as JPEG, previewed when shown (the
//! reader decodes a chunk whole, so a frame has no offset of its own to seek back to); the raw
//! Marvelmind bytes, the odometry and Foxglove's scenes are left out, which the views do not show. A file refused by `yardmaster replay` (no
//! MCAP file, damaged before its first message, not a yardmaster recording) is refused here with
//! the same [`ReplayError`]; one damaged further on is indexed up to the damage
//! ([`ReplayIndex::damage`]).
//!
//! [`ReplayIndex::snapshot_at`] builds a [`RuntimeSnapshot`] with its [`SnapshotDetail`] at any
//! time: per locomotive the newest fused state, truth and status at or before `t` (one binary
//! search each), the switches as last set, the fixes of the trail before `t`, the events up to `t`:
//! O(log n) plus what it returns. [`spawn_player`] runs [`Player`] on its own thread.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use std::thread::JoinHandle;

use serde::Deserialize;

use firmware_bridge::protocol::{FromLoco, LocoStatus, MovementAuthority, Order, ToLoco};

use crate::fusion::run::SwitchSet;
use crate::fusion::{BranchProb, FusedState};
use crate::io::recording::ImageMessage;
use crate::io::recording::{Damage, JsonMessage};
use crate::measure::{Cov2, LocoId, Measurement};
use crate::plan::{Direction, EdgeId, LegPosition, SwitchId, TrackGraph, TrackPos, parse_layout};
use crate::runtime::camera::PREVIEW_MAX_WIDTH_PX;
use crate::runtime::recording::{
    HealthRecord, Input, LinkRecord, Occupancy, RECORDED_FROM_NS, RecordedInputs, RecordedTruth,
    ReplayError, attachment, recorded_from, topic, truth_sample,
};
use crate::runtime::snapshot::{
    CameraDetail, FixMark, GrayPreview, LOCO_WIDTH_MM, LinkState, LockedStretch, LocoDetail,
    Playback, SystemHealth, Timeline, WagonMark,
};
use crate::runtime::{RuntimeSnapshot, SnapshotDetail};
use crate::sim::{Scenario, TruthSample};
use crate::time::{Clock, Duration, MonotonicClock, Timestamp};
use crate::vision::jpeg::segments::read_header;
use crate::vision::jpeg::{DecodeScale, decode_gray};

use super::GuiCommand;
use super::channel::RuntimeLink;
use super::state::{LOG_LINES, TRAIL};

/// The slowest and fastest a replay plays, recording seconds per wall second.
pub const MIN_SPEED: f64 = 0.25;
pub const MAX_SPEED: f64 = 20.0;
/// How often the player publishes a snapshot while playing, on the wall clock.
pub const PUBLISH_PERIOD: Duration = Duration::from_ms(50);
/// How often the player looks for the GUI's commands: a seek is shown within this and the time
/// one snapshot takes.
pub const POLL_PERIOD: Duration = Duration::from_ms(10);
/// A step when the recording has no cameras (whose frame time is a step otherwise).
pub const DEFAULT_STEP: Duration = Duration::from_ms(100);
/// The longest frame time taken from a recording's settings as a step (1 Hz cameras).
const MAX_STEP: Duration = Duration::from_ms(1000);
/// A locomotive's link shows as down when its bridge's last status is older than this (bridges
/// report at 20 Hz).
pub const LINK_SILENCE: Duration = Duration::from_ms(1000);
/// The length a locomotive the recording names no size for is drawn with, mm.
pub const UNKNOWN_LOCO_LENGTH_MM: f64 = 300.0;
/// The run setting that holds the cameras' frame period (`runtime::recording`'s camera settings).
const CAMERA_PERIOD_NS: &str = "camera_period_ns";

/// A recording's messages of one kind, sorted by time (equal times in file order).
#[derive(Clone, Debug)]
struct Series<T> {
    items: Vec<(Timestamp, T)>,
}

impl<T> Default for Series<T> {
    fn default() -> Self {
        Self { items: Vec::new() }
    }
}

impl<T> Series<T> {
    fn push(&mut self, t: Timestamp, item: T) {
        self.items.push((t, item));
    }

    /// Sorts by time, keeping equal times in file order (messages of different topics need not
    /// come in time order).
    fn sort(&mut self) {
        self.items.sort_by_key(|(t, _)| *t);
    }

    /// How many items are at or before `t`.
    fn count_upto(&self, t: Timestamp) -> usize {
        self.items.partition_point(|(u, _)| *u <= t)
    }

    /// The newest item at or before `t`, with its time.
    fn latest(&self, t: Timestamp) -> Option<(Timestamp, &T)> {
        let i = self.count_upto(t).checked_sub(1)?;
        self.items.get(i).map(|(u, item)| (*u, item))
    }

    /// The items after `after` (exclusive) up to `upto` (inclusive), oldest first.
    fn between(&self, after: Timestamp, upto: Timestamp) -> &[(Timestamp, T)] {
        let from = self.items.partition_point(|(u, _)| *u <= after);
        let to = self.count_upto(upto).max(from);
        &self.items[from..to]
    }
}

/// What the index keeps of one locomotive.
#[derive(Clone, Debug, Default)]
struct LocoSeries {
    name: Option<String>,
    length_mm: f64,
    fused: Series<FusedState>,
    truth: Series<TruthSample>,
    statuses: Series<LocoStatus>,
    orders: Series<Order>,
    authorities: Series<MovementAuthority>,
    /// Where each move started went, from the `MoveStarted` events.
    destinations: Series<String>,
    /// Each stop's error against its stopping point, from the `Stopped` events, mm.
    stop_errors: Series<f64>,
}

impl LocoSeries {
    fn sort(&mut self) {
        self.fused.sort();
        self.truth.sort();
        self.statuses.sort();
        self.orders.sort();
        self.authorities.sort();
        self.destinations.sort();
        self.stop_errors.sort();
    }
}

/// A recording indexed for the GUI: every light message by time. See the module's documentation.
#[derive(Clone, Debug)]
pub struct ReplayIndex {
    graph: Arc<TrackGraph>,
    /// The file as the window names it.
    file: String,
    timeline: Arc<Timeline>,
    step: Duration,
    moves_total: usize,
    /// When each move ended in a stop.
    stops: Series<()>,
    locos: BTreeMap<LocoId, LocoSeries>,
    switches: BTreeMap<SwitchId, Series<LegPosition>>,
    /// Every system's position fixes, by arrival.
    fixes: Series<FixMark>,
    /// What held the track, as the run recorded it when it changed (none in a recording made
    /// before it was recorded: then the ends of authority come from the orders and authorities).
    held: Series<HeldTrack>,
    /// The positioning systems' health, as the run recorded it once a second.
    health: Series<Vec<SystemHealth>>,
    /// Each camera's recorded frames, by name in the order they first appear.
    cameras: Vec<RecordedCamera>,
    /// Recorded frames left out of the index once [`FRAME_BUDGET_BYTES`] were kept.
    frames_over_budget: u64,
    /// The newest preview made of each camera's kept frames: the frame's time, the preview, and
    /// the frame's full size (a preview is made once per frame, not once per snapshot).
    previews: PreviewCache,
    damage: Option<Damage>,
    messages: usize,
}

/// A replay keeps one of a camera's recorded frames at most this often: the Cameras view shows the
/// newest kept at or before the time shown.
pub const FRAME_KEEP_PERIOD: Duration = Duration::from_ms(250);
/// The most JPEG bytes a replay keeps of the recorded frames; the frames past it are left out
/// and counted ([`ReplayIndex::frames_over_budget`]).
pub const FRAME_BUDGET_BYTES: usize = 256 << 20;
/// The frames the Cameras view's rate is taken over.
const FRAME_RATE_WINDOW: Duration = Duration::from_ms(2000);

/// A recorded frame previewed as the live Cameras view previews it (at most
/// [`PREVIEW_MAX_WIDTH_PX`] wide: decoded at the largest reduced scale that fits), and its full
/// size; a frame that does not decode is an empty preview of size 0.
fn jpeg_preview(jpeg: &[u8]) -> (GrayPreview, (u32, u32)) {
    let Ok(header) = read_header(jpeg) else {
        return (GrayPreview::default(), (0, 0));
    };
    let scale = DecodeScale::ALL
        .into_iter()
        .find(|s| s.scaled_px(header.width_px) <= PREVIEW_MAX_WIDTH_PX)
        .unwrap_or(DecodeScale::Eighth);
    let size = (header.width_px, header.height_px);
    match decode_gray(jpeg, scale) {
        Ok(image) => {
            let preview = GrayPreview {
                width_px: image.width(),
                height_px: image.height(),
                scale: 1.0 / f64::from(scale.divisor()),
                pixels: image.into_raw(),
            };
            (preview, size)
        }
        Err(_) => (GrayPreview::default(), size),
    }
}

/// Each camera's newest preview: its frame's time, the preview, the frame's full size. A clone
/// starts empty (it is a cache).
#[derive(Debug, Default)]
struct PreviewCache(std::sync::Mutex<BTreeMap<String, CachedPreview>>);

/// A kept frame's time, its preview and its full size.
type CachedPreview = (Timestamp, GrayPreview, (u32, u32));

impl Clone for PreviewCache {
    fn clone(&self) -> Self {
        Self::default()
    }
}

/// One camera's frames in a recording: every one's capture time, and the JPEGs kept.
#[derive(Clone, Debug, Default)]
struct RecordedCamera {
    name: String,
    delivered: Series<()>,
    kept: Series<Arc<Vec<u8>>>,
    /// The last frame time one was due to be kept (kept, or left out for the budget).
    last_due: Option<Timestamp>,
    /// A live recording's camera: every frame is on its preview topic, and the whole frames
    /// (every n-th) are not shown.
    has_previews: bool,
}

/// What held the track at one instant, on the recording's plan.
#[derive(Clone, Debug, Default)]
struct HeldTrack {
    locks: Vec<LockedStretch>,
    ends_of_authority: BTreeMap<LocoId, TrackPos>,
    wagons: Vec<WagonMark>,
}

impl HeldTrack {
    /// A recorded [`Occupancy`] on `graph`, or the replay's error naming an edge it lacks.
    fn of(graph: &TrackGraph, json: &JsonMessage) -> Result<Self, ReplayError> {
        let occupancy: Occupancy = parse(json)?;
        let edge = |name: &str| {
            graph
                .edge_named(name)
                .ok_or_else(|| ReplayError::UnknownName {
                    topic: json.topic.clone(),
                    name: name.to_owned(),
                })
        };
        let mut held = Self::default();
        for l in &occupancy.locks {
            held.locks.push(LockedStretch {
                loco: l.loco,
                edge: edge(&l.edge)?,
                lo_s_mm: l.lo_s_mm,
                hi_s_mm: l.hi_s_mm,
            });
        }
        for e in &occupancy.ends_of_authority {
            let pos = TrackPos {
                edge: edge(&e.edge)?,
                s_mm: e.s_mm,
            };
            held.ends_of_authority.insert(e.loco, pos);
        }
        for w in &occupancy.wagons {
            held.wagons.push(WagonMark {
                name: w.name.clone(),
                pos: TrackPos {
                    edge: edge(&w.edge)?,
                    s_mm: w.s_mm,
                },
                length_mm: w.length_mm,
            });
        }
        Ok(held)
    }
}

/// A fused state as recorded (JSON): its edge ids are checked against the recording's plan before
/// they become [`EdgeId`]s (`FusedState` is not `Deserialize` for that reason).
#[derive(Deserialize)]
struct RecordedFused {
    t: Timestamp,
    loco: LocoId,
    edge: u32,
    s_mm: f64,
    direction: Direction,
    facing: Direction,
    speed_mm_per_s: f64,
    xy: crate::geom::YardPoint,
    cov_along: [[f64; 2]; 2],
    cov_xy: Cov2,
    branch_probs: Vec<RecordedBranch>,
    t_newest: Timestamp,
}

#[derive(Deserialize)]
struct RecordedBranch {
    edge: u32,
    prob: f64,
}

/// Opens the recording at `path` and indexes it (see the module's documentation).
pub fn open_replay(path: &Path) -> Result<ReplayIndex, ReplayError> {
    let inputs = RecordedInputs::open(path)?;
    ReplayIndex::build(inputs, path.display().to_string())
}

/// The message's JSON as a `T`, or the replay's error naming the topic and time.
fn parse<T: serde::de::DeserializeOwned>(json: &JsonMessage) -> Result<T, ReplayError> {
    json.deserialize().map_err(|e| ReplayError::BadMessage {
        topic: json.topic.clone(),
        t_s: json.t.as_secs_f64(),
        why: e.to_string(),
    })
}

/// The id of the edge numbered `index` on the recording's plan.
fn edge_id(edges: &[EdgeId], json: &JsonMessage, index: u32) -> Result<EdgeId, ReplayError> {
    usize::try_from(index)
        .ok()
        .and_then(|i| edges.get(i).copied())
        .ok_or_else(|| ReplayError::UnknownName {
            topic: json.topic.clone(),
            name: format!("edge {index}"),
        })
}

impl ReplayIndex {
    /// Reads every message of `inputs` once.
    fn build(mut inputs: RecordedInputs, file: String) -> Result<Self, ReplayError> {
        let graph = Arc::new(parse_layout(
            attachment::LAYOUT,
            inputs.text(attachment::LAYOUT)?,
        )?);
        let settings = inputs.settings();
        let step = settings
            .get(CAMERA_PERIOD_NS)
            .and_then(|ns| ns.parse::<i64>().ok())
            .map(Duration::from_ns)
            .filter(|d| *d > Duration::ZERO && *d <= MAX_STEP)
            .unwrap_or(DEFAULT_STEP);
        // A recording begun mid-run (from the window) starts there; the rest at the run's 0.
        let start = recorded_from(&settings)
            .map_err(|value| ReplayError::BadSetting {
                key: RECORDED_FROM_NS,
                value,
            })?
            .unwrap_or(Timestamp::ZERO);
        let edges: Vec<EdgeId> = graph.edge_ids().collect();
        let mut index = Self {
            graph: Arc::clone(&graph),
            file,
            timeline: Arc::new(Timeline::default()),
            step,
            moves_total: 0,
            stops: Series::default(),
            locos: BTreeMap::new(),
            switches: BTreeMap::new(),
            fixes: Series::default(),
            held: Series::default(),
            health: Series::default(),
            cameras: Vec::new(),
            frames_over_budget: 0,
            previews: PreviewCache::default(),
            damage: None,
            messages: 0,
        };
        // The scenario's locomotives and moves (a simulated run's); a live run names its own in
        // lab.toml, and a locomotive the recording only mentions is drawn at the default size.
        if let Ok(text) = inputs.text(attachment::SCENARIO)
            && let Ok(scenario) = Scenario::parse(attachment::SCENARIO, text)
            && let Ok(resolved) = scenario.resolve(&graph)
        {
            index.moves_total = resolved.locos.iter().map(|l| l.moves.len()).sum();
            for l in &resolved.locos {
                let series = index.locos.entry(l.spec.id).or_default();
                series.name = Some(l.spec.name.clone());
                series.length_mm = l.spec.length_mm;
            }
        }
        let mut marks = Vec::new();
        let mut end = start;
        let mut kept_bytes = 0;
        for input in inputs.by_ref() {
            index.messages += 1;
            match input {
                Input::Fused(json) => {
                    let state = fused_state(&edges, &json)?;
                    index.loco(state.loco).fused.push(state.t, state);
                    end = end.max(json.t);
                }
                Input::Truth(json) => {
                    let recorded: RecordedTruth = parse(&json)?;
                    let sample = truth_sample(&graph, &recorded).ok_or_else(|| {
                        ReplayError::UnknownName {
                            topic: json.topic.clone(),
                            name: recorded.edge.clone(),
                        }
                    })?;
                    index.loco(sample.loco).truth.push(sample.t, sample);
                    end = end.max(json.t);
                }
                Input::MarvelmindFix(json) | Input::CameraFix(json) => {
                    let m: Measurement = parse(&json)?;
                    if let Some(fix) = FixMark::of(&m) {
                        index.fixes.push(m.t_arrival, fix);
                    }
                    end = end.max(json.t);
                }
                Input::Link(json) => {
                    index.link(&json)?;
                    end = end.max(json.t);
                }
                Input::Switch(json) => {
                    let set: SwitchSet = parse(&json)?;
                    let id = graph.switch_named(&set.switch).ok_or_else(|| {
                        ReplayError::UnknownName {
                            topic: json.topic.clone(),
                            name: set.switch.clone(),
                        }
                    })?;
                    index
                        .switches
                        .entry(id)
                        .or_default()
                        .push(set.t, set.position);
                    end = end.max(json.t);
                }
                Input::Event(json) => {
                    index.event(&json);
                    end = end.max(json.t);
                }
                Input::Occupancy(json) => {
                    index.held.push(json.t, HeldTrack::of(&graph, &json)?);
                    end = end.max(json.t);
                }
                Input::Health(json) => {
                    let health: HealthRecord = parse(&json)?;
                    index.health.push(json.t, health.systems);
                    end = end.max(json.t);
                }
                Input::LogLine { t, text } => {
                    marks.push((t, text));
                    end = end.max(t);
                }
                Input::MarvelmindBytes(chunk) => end = end.max(chunk.t_arrival),
                Input::Frame(image) => {
                    end = end.max(image.t);
                    index.frame(image, &mut kept_bytes);
                }
                Input::Placement(json) | Input::FusionClock(json) => end = end.max(json.t),
                Input::Derived => {}
            }
        }
        index.damage = inputs.damage();
        marks.sort_by_key(|(t, _)| *t);
        index.timeline = Arc::new(Timeline { start, end, marks });
        index.stops.sort();
        index.fixes.sort();
        index.held.sort();
        index.health.sort();
        for camera in &mut index.cameras {
            camera.delivered.sort();
            camera.kept.sort();
        }
        for series in index.switches.values_mut() {
            series.sort();
        }
        for series in index.locos.values_mut() {
            series.sort();
        }
        Ok(index)
    }

    /// A recorded frame: counted, and kept when its camera's last kept one is
    /// [`FRAME_KEEP_PERIOD`] older and the budget allows (training frames are the detection's, not
    /// shown).
    fn frame(&mut self, image: ImageMessage, kept_bytes: &mut usize) {
        let (name, is_preview) = match topic::frames_of(&image.topic) {
            Some((name, false)) => (name, false),
            Some((_, true)) => return,
            None => match topic::preview_of(&image.topic) {
                Some(name) => (name, true),
                None => return,
            },
        };
        let at = match self.cameras.iter().position(|c| c.name == name) {
            Some(at) => at,
            None => {
                self.cameras.push(RecordedCamera {
                    name: name.to_owned(),
                    ..RecordedCamera::default()
                });
                self.cameras.len() - 1
            }
        };
        let camera = &mut self.cameras[at];
        // A frame's preview is recorded before the frame itself.
        camera.has_previews |= is_preview;
        if camera.has_previews && !is_preview {
            return;
        }
        camera.delivered.push(image.t, ());
        let due = camera
            .last_due
            .is_none_or(|t| image.t - t >= FRAME_KEEP_PERIOD);
        if !due {
            return;
        }
        camera.last_due = Some(image.t);
        if *kept_bytes + image.jpeg.len() > FRAME_BUDGET_BYTES {
            self.frames_over_budget += 1;
            return;
        }
        *kept_bytes += image.jpeg.len();
        camera.kept.push(image.t, Arc::new(image.jpeg));
    }

    /// Recorded frames the index left out once [`FRAME_BUDGET_BYTES`] were kept.
    pub fn frames_over_budget(&self) -> u64 {
        self.frames_over_budget
    }

    /// Each camera at `t`: the newest kept frame at or before it, previewed (no mask or blobs: the
    /// detection does not run again), its frames so far and their rate.
    fn cameras_at(&self, t: Timestamp) -> Vec<CameraDetail> {
        let mut previews = match self.previews.0.lock() {
            Ok(previews) => previews,
            Err(poisoned) => poisoned.into_inner(),
        };
        let mut details = Vec::new();
        for camera in &self.cameras {
            let Some((frame_t, jpeg)) = camera.kept.latest(t) else {
                continue;
            };
            let cached = previews
                .get(&camera.name)
                .filter(|(at, _, _)| *at == frame_t);
            let (preview, size) = match cached {
                Some((_, preview, size)) => (preview.clone(), *size),
                None => {
                    let (preview, size) = jpeg_preview(jpeg);
                    previews.insert(camera.name.clone(), (frame_t, preview.clone(), size));
                    (preview, size)
                }
            };
            let frames = camera.delivered.count_upto(t);
            let recent = camera.delivered.between(t - FRAME_RATE_WINDOW, t).len();
            details.push(CameraDetail {
                name: camera.name.clone(),
                preview,
                mask: None,
                blobs: Vec::new(),
                width_px: size.0,
                height_px: size.1,
                frames: frames as u64,
                dropped: 0,
                rate_hz: recent as f64 / FRAME_RATE_WINDOW.as_secs_f64(),
                processing: Duration::ZERO,
            });
        }
        details
    }

    fn loco(&mut self, loco: LocoId) -> &mut LocoSeries {
        self.locos.entry(loco).or_default()
    }

    /// A message on a locomotive's link: an order or authority sent, a status received.
    fn link(&mut self, json: &JsonMessage) -> Result<(), ReplayError> {
        match topic::link_of(&json.topic) {
            Some((loco, true)) => match parse::<LinkRecord<ToLoco>>(json)?.message {
                ToLoco::Order(order) => self.loco(loco).orders.push(json.t, order),
                ToLoco::Authority(authority) => {
                    self.loco(loco).authorities.push(json.t, authority);
                }
                ToLoco::Hello { .. }
                | ToLoco::Position(_)
                | ToLoco::Heartbeat { .. }
                | ToLoco::EmergencyStop { .. }
                | ToLoco::Resume
                | ToLoco::Cancel { .. } => {}
            },
            Some((loco, false)) => match parse::<LinkRecord<FromLoco>>(json)?.message {
                FromLoco::Status(status) => self.loco(loco).statuses.push(json.t, status),
                FromLoco::Ack { .. } | FromLoco::Refused { .. } => {}
            },
            None => {}
        }
        Ok(())
    }

    /// A recorded event: a move started (its destination) or ended in a stop (its error). The
    /// words come from the log line recorded beside it.
    fn event(&mut self, json: &JsonMessage) {
        let loco_of = |value: &serde_json::Value| {
            value
                .get("loco")
                .and_then(serde_json::Value::as_u64)
                .and_then(|n| u16::try_from(n).ok())
                .map(LocoId)
        };
        if let Some(started) = json.value.get("MoveStarted")
            && let Some(loco) = loco_of(started)
            && let Some(target) = started.get("target").and_then(serde_json::Value::as_str)
        {
            self.loco(loco).destinations.push(json.t, target.to_owned());
        }
        if let Some(stopped) = json.value.get("Stopped") {
            self.stops.push(json.t, ());
            if let Some(loco) = loco_of(stopped)
                && let Some(error_mm) = stopped.get("error_mm").and_then(serde_json::Value::as_f64)
            {
                self.loco(loco).stop_errors.push(json.t, error_mm);
            }
        }
    }

    /// The recording's plan.
    pub fn graph(&self) -> Arc<TrackGraph> {
        Arc::clone(&self.graph)
    }

    /// The recording's first instant: the run's 0, or where a recording begun mid-run began.
    pub fn start(&self) -> Timestamp {
        self.timeline.start
    }

    /// The recording's last message.
    pub fn end(&self) -> Timestamp {
        self.timeline.end
    }

    /// From the start to the last message.
    pub fn duration(&self) -> Duration {
        self.timeline.end - self.timeline.start
    }

    /// Every event in words, sorted by time.
    pub fn events(&self) -> &[(Timestamp, String)] {
        &self.timeline.marks
    }

    /// The recording's span and events, as every snapshot's detail carries them.
    pub fn timeline(&self) -> Arc<Timeline> {
        Arc::clone(&self.timeline)
    }

    /// One step: the cameras' frame time, or [`DEFAULT_STEP`] without cameras.
    pub fn step(&self) -> Duration {
        self.step
    }

    /// Where a damaged recording stopped (it is indexed up to there).
    pub fn damage(&self) -> Option<&Damage> {
        self.damage.as_ref()
    }

    /// Messages read.
    pub fn messages(&self) -> usize {
        self.messages
    }

    /// Fused states indexed, every locomotive's.
    pub fn fused_states(&self) -> usize {
        self.locos.values().map(|l| l.fused.items.len()).sum()
    }

    /// `t` within the recording.
    pub fn clamp(&self, t: Timestamp) -> Timestamp {
        t.clamp(self.timeline.start, self.timeline.end)
    }

    /// The yard at `t` (clamped to the recording), as a window shows it after a seek: the fixes of
    /// the last [`TRAIL`] before `t`, the last [`LOG_LINES`] events up to it.
    pub fn snapshot_at(&self, t: Timestamp) -> RuntimeSnapshot {
        self.snapshot(t, None, None)
    }

    /// The yard at `t` following one shown at `previous` (earlier): only the fixes and events
    /// since, which the window adds to its trails and log. A `previous` at or after `t` (a seek
    /// back) gives [`Self::snapshot_at`]'s.
    pub fn snapshot_after(
        &self,
        t: Timestamp,
        previous: Timestamp,
        playback: Option<Playback>,
    ) -> RuntimeSnapshot {
        self.snapshot(t, Some(previous), playback)
    }

    fn snapshot(
        &self,
        t: Timestamp,
        previous: Option<Timestamp>,
        playback: Option<Playback>,
    ) -> RuntimeSnapshot {
        let t = self.clamp(t);
        let before_start = self.timeline.start - Duration::from_ns(1);
        // A seek back starts the window's trails and log afresh; a snapshot at the same time adds
        // nothing.
        let since = previous.filter(|p| *p <= t).unwrap_or(before_start);
        let fixes = self
            .fixes
            .between(since.max(t - TRAIL), t)
            .iter()
            .map(|(_, fix)| *fix)
            .collect();
        let marks = &self.timeline.marks;
        let from = marks.partition_point(|(u, _)| *u <= since);
        let to = marks.partition_point(|(u, _)| *u <= t).max(from);
        let events = marks[from.max(to.saturating_sub(LOG_LINES))..to].to_vec();
        let switches = self
            .switches
            .iter()
            .filter_map(|(id, series)| series.latest(t).map(|(_, leg)| (*id, *leg)))
            .collect();
        let mut fused = Vec::new();
        let mut truth = Vec::new();
        let mut bridges = Vec::new();
        let mut locos = Vec::new();
        let held = self.held.latest(t).map(|(_, h)| h);
        for (&loco, series) in &self.locos {
            fused.extend(series.fused.latest(t).map(|(_, s)| s.clone()));
            truth.extend(series.truth.latest(t).map(|(_, s)| *s));
            let status = series.statuses.latest(t);
            bridges.extend(status.map(|(_, s)| s.clone()));
            let mut detail = self.loco_detail(loco, series, t, status);
            if !self.held.items.is_empty() {
                detail.end_of_authority =
                    held.and_then(|h| h.ends_of_authority.get(&loco).copied());
            }
            locos.push(detail);
        }
        let detail = SnapshotDetail {
            fused,
            fixes,
            switches,
            locks: held.map(|h| h.locks.clone()).unwrap_or_default(),
            wagons: held.map(|h| h.wagons.clone()).unwrap_or_default(),
            health: self
                .health
                .latest(t)
                .map(|(_, h)| h.clone())
                .unwrap_or_default(),
            cameras: self.cameras_at(t),
            locos,
            events,
            recording: Some(self.file.clone()),
            timeline: Some(Arc::clone(&self.timeline)),
            playback,
            ..SnapshotDetail::default()
        };
        RuntimeSnapshot {
            t,
            end: self.timeline.end,
            moves_total: self.moves_total,
            moves_completed: self.stops.count_upto(t),
            truth,
            bridges,
            detail: Some(Arc::new(detail)),
        }
    }

    /// One locomotive at `t`: its order and move, ATO state and speed from its newest status, the
    /// destination of the move it started last, its end of authority where the route tells it.
    fn loco_detail(
        &self,
        loco: LocoId,
        series: &LocoSeries,
        t: Timestamp,
        status: Option<(Timestamp, &LocoStatus)>,
    ) -> LocoDetail {
        let current = status.and_then(|(_, s)| s.order.zip(s.move_index));
        let order = current.and_then(|(id, _)| {
            series
                .orders
                .items
                .get(..series.orders.count_upto(t))?
                .iter()
                .rev()
                .find(|(_, o)| o.id == id)
                .map(|(_, o)| o)
        });
        let mv = order
            .zip(current)
            .and_then(|(o, (_, index))| o.moves.iter().find(|m| m.index == index));
        let eoa_mm = series
            .authorities
            .latest(t)
            .filter(|(_, a)| current == Some((a.order, a.move_index)))
            .map(|(_, a)| a.eoa_mm);
        let link = match status {
            None => LinkState::Connecting,
            Some((heard, _)) if t - heard <= LINK_SILENCE => LinkState::Up,
            Some(_) => LinkState::Down,
        };
        LocoDetail {
            loco,
            name: series
                .name
                .clone()
                .unwrap_or_else(|| format!("loco {}", loco.0)),
            length_mm: if series.length_mm > 0.0 {
                series.length_mm
            } else {
                UNKNOWN_LOCO_LENGTH_MM
            },
            width_mm: LOCO_WIDTH_MM,
            order: current.map(|(order, _)| order),
            move_index: current.map(|(_, index)| index),
            // A recording says the cancel was sent, not the dispatcher's state: not shown.
            cancelling: false,
            destination: current
                .and(series.destinations.latest(t))
                .map(|(_, d)| d.clone()),
            ato: status.map(|(_, s)| s.state),
            speed_mm_per_s: status.map(|(_, s)| s.speed_mm_per_s),
            end_of_authority: mv
                .zip(eoa_mm)
                .and_then(|(mv, eoa)| position_along(&self.graph, &mv.route, eoa)),
            to_go_mm: mv
                .zip(status)
                .map(|(mv, (_, s))| (mv.stop_mm - s.along_mm).max(0.0)),
            last_stop_error_mm: series.stop_errors.latest(t).map(|(_, e)| *e),
            link,
            round_trip: None,
            longest_silence: Duration::ZERO,
        }
    }
}

/// The fused state a recorded JSON holds, its edges checked against the plan.
fn fused_state(edges: &[EdgeId], json: &JsonMessage) -> Result<FusedState, ReplayError> {
    let r: RecordedFused = parse(json)?;
    let branch_probs = r
        .branch_probs
        .iter()
        .map(|b| {
            Ok(BranchProb {
                edge: edge_id(edges, json, b.edge)?,
                prob: b.prob,
            })
        })
        .collect::<Result<_, ReplayError>>()?;
    Ok(FusedState {
        t: r.t,
        loco: r.loco,
        edge: edge_id(edges, json, r.edge)?,
        s_mm: r.s_mm,
        direction: r.direction,
        facing: r.facing,
        speed_mm_per_s: r.speed_mm_per_s,
        xy: r.xy,
        cov_along: r.cov_along,
        cov_xy: r.cov_xy,
        branch_probs,
        t_newest: r.t_newest,
    })
}

/// The point `along_mm` along a move's route on the plan, when the route fixes where it starts: a
/// route of several edges leaves its first at that edge's end. A route within one edge does not
/// say where on it it starts.
fn position_along(
    graph: &TrackGraph,
    route: &[firmware_bridge::protocol::RouteStep],
    along_mm: f64,
) -> Option<TrackPos> {
    if route.len() < 2 || !along_mm.is_finite() {
        return None;
    }
    let edges: Vec<EdgeId> = graph.edge_ids().collect();
    let mut remaining = along_mm.max(0.0);
    for (i, step) in route.iter().enumerate() {
        let edge = *edges.get(usize::try_from(step.edge).ok()?)?;
        let length = graph.edge(edge).length_mm();
        // Where the step enters its edge: the first step's part ends at the edge's end.
        let entry = match (i, step.reversed) {
            (0, false) => length - step.length_mm,
            (0, true) => step.length_mm,
            (_, false) => 0.0,
            (_, true) => length,
        };
        if remaining <= step.length_mm || i + 1 == route.len() {
            let along = remaining.min(step.length_mm);
            let s_mm = if step.reversed {
                entry - along
            } else {
                entry + along
            };
            return Some(TrackPos {
                edge,
                s_mm: s_mm.clamp(0.0, length),
            });
        }
        remaining -= step.length_mm;
    }
    None
}

/// The replay's clock and controls: where it is in the recording and how it plays. Pure: the
/// player thread hands it the wall time and the GUI's commands.
#[derive(Clone, Debug, PartialEq)]
pub struct Player {
    /// The recording's time shown.
    pub t: Timestamp,
    pub speed: f64,
    pub playing: bool,
    /// The wall time the position was last advanced at.
    wall: Timestamp,
    start: Timestamp,
    end: Timestamp,
    step: Duration,
}

impl Player {
    /// A player at the start of `index`'s recording, playing at 1×, on the wall clock at `now`.
    pub fn new(index: &ReplayIndex, now: Timestamp) -> Self {
        Self {
            t: index.start(),
            speed: 1.0,
            playing: true,
            wall: now,
            start: index.start(),
            end: index.end(),
            step: index.step(),
        }
    }

    /// Moves the position on by the wall time since the last call at the speed, while playing;
    /// at the end it pauses.
    pub fn advance(&mut self, now: Timestamp) {
        let wall = now - self.wall;
        self.wall = now;
        if !self.playing || wall <= Duration::ZERO {
            return;
        }
        let played = Duration::from_secs_f64(wall.as_secs_f64() * self.speed);
        self.t = (self.t + played).min(self.end);
        if self.t >= self.end {
            self.playing = false;
        }
    }

    /// Takes one of the GUI's commands; whether it moved the position (the GUI should see it at
    /// once). Order commands, the emergency stop and its release mean nothing to a replay and are
    /// ignored.
    pub fn command(&mut self, command: GuiCommand) -> bool {
        match command {
            GuiCommand::Seek(t) => {
                self.t = t.clamp(self.start, self.end);
                true
            }
            GuiCommand::Speed(speed) if speed > 0.0 => {
                self.speed = speed.clamp(MIN_SPEED, MAX_SPEED);
                if !self.playing && self.t >= self.end {
                    self.t = self.start;
                }
                self.playing = true;
                true
            }
            // 0, a negative or not-a-number speed pauses.
            GuiCommand::Speed(_) => {
                self.playing = false;
                true
            }
            GuiCommand::Step => {
                self.playing = false;
                self.t = (self.t + self.step).min(self.end);
                true
            }
            GuiCommand::Preview(_)
            | GuiCommand::Dispatch(_)
            | GuiCommand::Cancel(_)
            | GuiCommand::EmergencyStop
            | GuiCommand::Release
            | GuiCommand::Record(_) => false,
        }
    }

    /// How it plays, for the snapshot.
    pub fn playback(&self) -> Playback {
        Playback {
            speed: self.speed,
            playing: self.playing,
        }
    }
}

/// Plays `index` to `link` on its own thread (see [`play`]) until the GUI closes.
pub fn spawn_player(index: ReplayIndex, link: RuntimeLink) -> std::io::Result<JoinHandle<()>> {
    std::thread::Builder::new()
        .name("replay-player".to_owned())
        .spawn(move || play(&index, &link, &MonotonicClock::start()))
}

/// Plays `index` on `clock` (the wall): publishes a snapshot every [`PUBLISH_PERIOD`] while
/// playing and at once after each command that moves it, takes [`GuiCommand::Seek`],
/// [`GuiCommand::Speed`] (0 pauses; clamped to [`MIN_SPEED`]..[`MAX_SPEED`]) and
/// [`GuiCommand::Step`] (one frame time on, paused), and returns when the GUI has closed. A replay
/// sends no replies: the other commands are ignored.
pub fn play(index: &ReplayIndex, link: &RuntimeLink, clock: &dyn Clock) {
    let mut player = Player::new(index, clock.now());
    // The recording's time and the wall time of the last snapshot published.
    let mut published: Option<(Timestamp, Timestamp)> = None;
    while let Some(commands) = link.commands() {
        let now = clock.now();
        player.advance(now);
        let mut moved = false;
        for command in commands {
            moved |= player.command(command);
        }
        let due = match published {
            None => true,
            Some((t, wall)) => moved || (t != player.t && now - wall >= PUBLISH_PERIOD),
        };
        if due {
            let snapshot = match published {
                Some((previous, _)) => {
                    index.snapshot_after(player.t, previous, Some(player.playback()))
                }
                None => index.snapshot(player.t, None, Some(player.playback())),
            };
            link.snapshots.publish(Arc::new(snapshot));
            published = Some((player.t, now));
        }
        std::thread::sleep(std::time::Duration::from_nanos(
            POLL_PERIOD.ns.unsigned_abs(),
        ));
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;
    use std::path::PathBuf;

    use firmware_bridge::protocol::AtoState;

    use super::*;
    use crate::fusion::FusionConfig;
    use crate::io::files::Overwrite;
    use crate::measure::{MeasurementKind, SensorId, SensorSystem};
    use crate::runtime::closed_loop::LinkMessage;
    use crate::runtime::recording::{RecordOptions, RunRecorder, RunSources, RunStep};
    use crate::sim::TrueStop;
    use crate::sim::{BUILTIN_SCENARIOS, BUILTIN_WORLDS, YardEvent};

    const LOCO: LocoId = LocoId(1);
    /// The hand-made recording's steps: every 100 ms up to 2 s.
    const STEPS: i64 = 20;

    fn builtin(list: &[(&'static str, &'static str)], name: &str) -> String {
        list.iter()
            .find(|(n, _)| *n == name)
            .map(|(_, text)| (*text).to_owned())
            .unwrap()
    }

    fn temp_file(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("yardmaster-gui-replay-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    fn state(graph: &TrackGraph, t: Timestamp) -> FusedState {
        let edge = graph.edge_ids().next().unwrap();
        let s_mm = t.as_ms_f64();
        FusedState {
            t,
            loco: LOCO,
            edge,
            s_mm,
            direction: Direction::Increasing,
            facing: Direction::Increasing,
            speed_mm_per_s: 100.0,
            xy: graph.pose_at(TrackPos { edge, s_mm }).at,
            cov_along: [[4.0, 0.0], [0.0, 1.0]],
            cov_xy: Cov2::default(),
            branch_probs: vec![BranchProb { edge, prob: 1.0 }],
            t_newest: t,
        }
    }

    fn status(t: Timestamp) -> LocoStatus {
        LocoStatus {
            loco: LOCO.0,
            t_ns: t.t_ns,
            state: AtoState::Driving,
            order: Some(7),
            move_index: Some(0),
            along_mm: t.as_ms_f64(),
            speed_mm_per_s: t.as_ms_f64() / 10.0,
            odometer_mm: t.as_ms_f64(),
            encoder_ticks: 0,
            eoa_mm: 3000.0,
            faults: Vec::new(),
            clock_offset_ns: None,
        }
    }

    /// A recording of tiny-switch written step by step: every 100 ms a fused state (at s = t in
    /// ms), a status and a Marvelmind fix; the switch set left at 0.5 s and straight at 1.5 s; a
    /// move started at 0.3 s and stopped at 1.0 s.
    fn hand_made(name: &str) -> (PathBuf, Arc<TrackGraph>) {
        let scenario_toml = builtin(BUILTIN_SCENARIOS, "tiny-switch");
        let layout_toml = builtin(crate::plan::BUILTIN_LAYOUTS, "tiny-switch");
        let graph = Arc::new(parse_layout("tiny-switch", &layout_toml).unwrap());
        let path = temp_file(name);
        let options = RecordOptions {
            path: path.clone(),
            overwrite: Overwrite::Replace,
            sources: RunSources {
                layout_toml,
                scenario_toml,
                world_toml: builtin(BUILTIN_WORLDS, "test-field"),
            },
            frames_every: 0,
        };
        let mut recorder = RunRecorder::create(
            &options,
            Arc::clone(&graph),
            BTreeMap::new(),
            &FusionConfig::default(),
        )
        .unwrap();
        let switch = graph
            .switch(graph.switch_ids().next().unwrap())
            .name
            .clone();
        for i in 1..=STEPS {
            let t = Timestamp::from_ms(100 * i);
            let mut step = RunStep::<YardEvent> {
                fused: vec![state(&graph, t)],
                link: vec![LinkMessage::Received {
                    t,
                    loco: LOCO,
                    message: FromLoco::Status(status(t)),
                }],
                marvelmind_fixes: vec![Measurement {
                    loco: LOCO,
                    sensor: SensorId {
                        system: SensorSystem::Marvelmind,
                        instance: 0,
                    },
                    t_capture: t - Duration::from_ms(20),
                    t_arrival: t,
                    kind: MeasurementKind::Fix2d {
                        xy: crate::geom::YardPoint {
                            x_mm: t.as_ms_f64(),
                            y_mm: 0.0,
                        },
                        cov: Cov2::default(),
                    },
                }],
                ..RunStep::default()
            };
            for (at_ms, position) in [(500, LegPosition::Left), (1500, LegPosition::Straight)] {
                if 100 * i == at_ms {
                    step.switches.push(SwitchSet {
                        t,
                        switch: switch.clone(),
                        position,
                    });
                }
            }
            if i == 3 {
                step.events.push(YardEvent::MoveStarted {
                    t,
                    loco: LOCO,
                    move_index: 0,
                    target: "branch-stop".to_owned(),
                    length_mm: 1200.0,
                });
            }
            if i == 10 {
                step.events.push(YardEvent::Stopped(TrueStop {
                    t,
                    loco: LOCO,
                    move_index: 0,
                    target: "branch-stop".to_owned(),
                    error_mm: 4.5,
                    eoa_margin_mm: 100.0,
                    route_length_mm: 1200.0,
                }));
            }
            recorder.step(t, &step).unwrap();
        }
        recorder.finish().unwrap();
        (path, graph)
    }

    fn fused_s_mm(snapshot: &RuntimeSnapshot) -> f64 {
        snapshot.detail.as_ref().unwrap().fused[0].s_mm
    }

    #[test]
    fn a_seek_gives_the_state_recorded_at_or_just_before_it() {
        let (path, _) = hand_made("seek.mcap");
        let index = open_replay(&path).unwrap();
        assert_eq!(index.end(), Timestamp::from_ms(2000));
        assert_eq!(index.duration(), Duration::from_ms(2000));
        assert_eq!(index.fused_states(), STEPS as usize);
        assert_eq!(index.step(), DEFAULT_STEP);
        assert!(index.damage().is_none());
        // Exactly at a tick, between ticks, back and forth.
        for (t_ms, s_mm) in [
            (500, 500.0),
            (550, 500.0),
            (1999, 1900.0),
            (250, 200.0),
            (1000, 1000.0),
            (100, 100.0),
        ] {
            let snapshot = index.snapshot_at(Timestamp::from_ms(t_ms));
            assert_eq!(snapshot.t, Timestamp::from_ms(t_ms));
            assert_eq!(fused_s_mm(&snapshot), s_mm, "at {t_ms} ms");
            assert_eq!(snapshot.bridges[0].along_mm, s_mm, "at {t_ms} ms");
        }
        // Before the first state: none yet.
        let first = index.snapshot_at(Timestamp::from_ms(50));
        assert!(first.detail.as_ref().unwrap().fused.is_empty());
        assert!(first.bridges.is_empty());
        // Beyond the end: clamped to it, with the newest state.
        let beyond = index.snapshot_at(Timestamp::from_ms(100_000));
        assert_eq!(beyond.t, Timestamp::from_ms(2000));
        assert_eq!(fused_s_mm(&beyond), 2000.0);
    }

    #[test]
    fn switches_events_and_locomotives_stand_as_recorded_at_the_time() {
        let (path, graph) = hand_made("detail.mcap");
        let index = open_replay(&path).unwrap();
        let switch = graph.switch_ids().next().unwrap();
        let switches_at = |t_ms| {
            index
                .snapshot_at(Timestamp::from_ms(t_ms))
                .detail
                .unwrap()
                .switches
                .clone()
        };
        assert_eq!(switches_at(400), vec![]);
        assert_eq!(switches_at(500), vec![(switch, LegPosition::Left)]);
        assert_eq!(switches_at(1499), vec![(switch, LegPosition::Left)]);
        assert_eq!(switches_at(1600), vec![(switch, LegPosition::Straight)]);
        assert_eq!(switches_at(700), vec![(switch, LegPosition::Left)]);

        let words: Vec<String> = index.events().iter().map(|(_, w)| w.clone()).collect();
        assert_eq!(words.len(), 2, "{words:?}");
        assert_eq!(index.events()[0].0, Timestamp::from_ms(300));
        assert_eq!(index.events()[1].0, Timestamp::from_ms(1000));
        let at = index.snapshot_at(Timestamp::from_ms(1200));
        let detail = at.detail.as_ref().unwrap();
        assert_eq!(detail.events, index.events());
        assert_eq!(at.moves_completed, 1);
        assert_eq!(at.moves_total, 2);
        let timeline = detail.timeline.as_ref().unwrap();
        assert_eq!(timeline.end, Timestamp::from_ms(2000));
        assert_eq!(timeline.marks.len(), 2);
        // Following a snapshot at 0.35 s: only what came since.
        let after = index.snapshot_after(Timestamp::from_ms(1200), Timestamp::from_ms(350), None);
        let detail = after.detail.as_ref().unwrap();
        assert_eq!(detail.events, index.events()[1..]);
        let arrivals: Vec<i64> = detail
            .fixes
            .iter()
            .map(|f| f.t_capture.t_ns / 1_000_000)
            .collect();
        assert_eq!(arrivals, (4..=12).map(|i| 100 * i - 20).collect::<Vec<_>>());
        // The same time again adds nothing; a time before it is a fresh view.
        let same = index.snapshot_after(Timestamp::from_ms(1200), Timestamp::from_ms(1200), None);
        assert!(same.detail.as_ref().unwrap().fixes.is_empty());
        assert!(same.detail.as_ref().unwrap().events.is_empty());
        let back = index.snapshot_after(Timestamp::from_ms(500), Timestamp::from_ms(1200), None);
        assert_eq!(back.detail.as_ref().unwrap().events, index.events()[..1]);
        assert_eq!(back.detail.as_ref().unwrap().fixes.len(), 5);

        let loco = &index
            .snapshot_at(Timestamp::from_ms(800))
            .detail
            .unwrap()
            .locos[0];
        assert_eq!(loco.name, "loco-1");
        assert_eq!(loco.length_mm, 420.0);
        assert_eq!(loco.ato, Some(AtoState::Driving));
        assert_eq!(loco.speed_mm_per_s, Some(80.0));
        assert_eq!(loco.order, Some(7));
        assert_eq!(loco.destination.as_deref(), Some("branch-stop"));
        assert_eq!(loco.link, LinkState::Up);
        assert_eq!(loco.last_stop_error_mm, None);
        let later = &index
            .snapshot_at(Timestamp::from_ms(1100))
            .detail
            .unwrap()
            .locos[0];
        assert_eq!(later.last_stop_error_mm, Some(4.5));
    }

    #[test]
    fn the_player_plays_at_its_speed_seeks_steps_and_pauses_at_the_end() {
        let (path, _) = hand_made("player.mcap");
        let index = open_replay(&path).unwrap();
        let wall = |ms: i64| Timestamp::from_ms(10_000 + ms);
        let mut player = Player::new(&index, wall(0));
        assert_eq!((player.t, player.playing), (Timestamp::ZERO, true));
        player.advance(wall(100));
        assert_eq!(player.t, Timestamp::from_ms(100));
        assert!(player.command(GuiCommand::Speed(5.0)));
        player.advance(wall(200));
        assert_eq!(player.t, Timestamp::from_ms(600));
        // Clamped to 20×, and to ¼×.
        player.command(GuiCommand::Speed(100.0));
        assert_eq!(player.speed, MAX_SPEED);
        player.command(GuiCommand::Speed(0.01));
        assert_eq!(player.speed, MIN_SPEED);
        // 0 pauses: the wall time passes, the recording's does not.
        player.command(GuiCommand::Speed(0.0));
        player.advance(wall(1200));
        assert_eq!((player.t, player.playing), (Timestamp::from_ms(600), false));
        assert!(player.command(GuiCommand::Seek(Timestamp::from_ms(1234))));
        assert_eq!(player.t, Timestamp::from_ms(1234));
        player.command(GuiCommand::Step);
        assert_eq!(
            (player.t, player.playing),
            (Timestamp::from_ms(1334), false)
        );
        assert!(player.command(GuiCommand::Seek(Timestamp::from_ms(-5000))));
        assert_eq!(player.t, Timestamp::ZERO);
        assert!(!player.command(GuiCommand::EmergencyStop));
        // Played past the end: it stands at the end, paused; playing again starts over.
        player.command(GuiCommand::Seek(Timestamp::from_ms(1900)));
        player.command(GuiCommand::Speed(1.0));
        player.advance(wall(2000));
        assert_eq!((player.t, player.playing), (index.end(), false));
        player.command(GuiCommand::Speed(2.0));
        assert_eq!((player.t, player.playing), (Timestamp::ZERO, true));
    }

    #[test]
    fn what_is_no_yardmaster_recording_is_refused_with_the_replays_error() {
        let text = temp_file("text.mcap");
        std::fs::write(&text, b"not an mcap file at all").unwrap();
        let error = open_replay(&text).unwrap_err();
        assert!(matches!(error, ReplayError::Damaged(_)), "{error}");
        assert!(error.to_string().contains("not an MCAP file"), "{error}");
        let missing = temp_file("missing.mcap");
        assert!(matches!(
            open_replay(&missing).unwrap_err(),
            ReplayError::File(_)
        ));
    }
}
