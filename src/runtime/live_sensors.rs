//! The live lab's sensors: the Marvelmind modem's stream read from its serial port, through the
//! same pipeline as a simulated run's (decoder, registration, pre-filter, hedge pairs) into a
//! [`FusionRun`] with the interlocking's switch positions, a fused state per locomotive out.
//!
//! The split is the usual one: [`MarvelmindFeed`] is pure (chunks and their arrival times in,
//! measurements out) and is tested with the emulator's bytes; [`LiveSensors`] owns the serial
//! reader (`io::serial`, on a thread of its own, stamping arrivals with the controller's clock) and
//! fusion, and is stepped once per exchange by the live controller.
//!
//! The modem's clock. A real-time (v7.200+) modem stamps its packets with Unix milliseconds from
//! its own clock, which the Dashboard sets and nothing keeps in step with this host's. The feed
//! therefore places that clock on the run's by the stream itself, as the pipeline places an
//! old-family hedge's clock ([`SensorClock::HedgeLocal`]): every packet arrives after its capture,
//! so `Unix ms − arrival` is at most the run's start on the modem's clock, and over the first
//! [`CLOCK_WINDOW`] of packets the feed takes the largest, the one the fastest packet gives;
//! capture times then lag the truth by that packet's latency (about 15 ms on the IMU-fused
//! stream). The chunks of the window are then read through the pipeline.
//!
//! Placements. The lab does not know where a locomotive stands until the operator's first order
//! for it names its origin; the controller places it in fusion then ([`LiveSensors::place`]).
//! Until then fusion counts the locomotive's fixes as `unknown_loco` and sends nothing for it.
//!
//! A serial outage (port missing, device unplugged) does not stop anything: it is reported as a
//! [`MarvelmindEvent`] and the reader reopens the port by its path, with back-off, by itself.
//!
//! The ceiling cameras ([`super::live_cameras`]) run on threads of their own; each step takes
//! their fixes into fusion as they arrived, tells them where fusion has each locomotive, and
//! passes on their frames for the recording and their news for the log.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

use serde::Serialize;

use super::live_cameras::{CameraNews, LiveCameras};
use crate::config::{LabConfig, MarvelmindConfig, MarvelmindFamily, MarvelmindStream};
use crate::fusion::run::{FusionRun, SwitchSet};
use crate::fusion::{FusedState, FusionConfig, FusionCounts};
use crate::hardware::ByteChunk;
use crate::io::serial::{SerialEvent, SerialReader, marvelmind_port};
use crate::measure::{LocoId, Measurement, SensorSystem};
use crate::orders::SwitchState;
use crate::plan::{Direction, TrackGraph, TrackPos};
use crate::time::{Clock, Duration, NS_PER_MS, Timestamp};
use crate::ultrasonic::codec::Decoder;
use crate::ultrasonic::packet::{Packet, SensorTime};
use crate::ultrasonic::pipeline::{
    FUSED_STREAM_REACQUIRE_AFTER, LocoHedges, MarvelmindPipeline, SensorClock, Stream,
};
use crate::ultrasonic::prefilter::{
    BodyOffset, HedgePair, HedgePairError, PreFilterConfig, PreFilterConfigError, Rejections,
};
use crate::ultrasonic::registration::{Registration, RegistrationFileError};

/// How long the feed watches a real-time modem's packets before placing its clock on the run's:
/// half a second is 50 packets per hedge of the 100 Hz IMU-fused stream, 8 of the 16 Hz fixes.
pub const CLOCK_WINDOW: Duration = Duration::from_ms(500);

/// Why the live sensors could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum LiveSensorError {
    #[error(
        "the Marvelmind registration: {source} (fit it with `yardmaster marvelmind register`, \
         or leave [marvelmind] out of lab.toml)"
    )]
    ReadRegistration {
        #[source]
        source: crate::io::files::FileError,
    },
    #[error("the Marvelmind registration {path}: {source}")]
    Registration {
        path: PathBuf,
        #[source]
        source: RegistrationFileError,
    },
    #[error("the hedges of loco {loco}: {source}")]
    Hedges {
        loco: u16,
        #[source]
        source: HedgePairError,
    },
    #[error("the Marvelmind pre-filter: {0}")]
    PreFilter(#[from] PreFilterConfigError),
    #[error("the Marvelmind port {path}: cannot start its reader thread: {source}")]
    Reader {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// What the Marvelmind stream did, for the controller's log and the recording.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum MarvelmindEvent {
    /// The port is open (the first time, or again after an outage).
    Connected { t: Timestamp, device: String },
    /// The port failed or cannot be opened; the reader keeps trying.
    Outage { t: Timestamp, reason: String },
    /// The modem's real-time clock is placed on the run's: its Unix ms at the run's t = 0.
    ClockPlaced {
        t: Timestamp,
        run_start_unix_ms: i64,
    },
    /// A whole [`CLOCK_WINDOW`] of bytes carried no real-time timestamp: the modem streams
    /// another family than lab.toml's `family` says.
    NoRealtimeClock { t: Timestamp },
}

/// One line for a Marvelmind event, its time on the run's clock first.
impl std::fmt::Display for MarvelmindEvent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let line = {
            match self {
                MarvelmindEvent::Connected { t, device } => {
                    format!(
                        "{:8.2} s  Marvelmind: connected to {device}",
                        t.as_secs_f64()
                    )
                }
                MarvelmindEvent::Outage { t, reason } => format!(
                    "{:8.2} s  Marvelmind: outage ({reason}); the reader keeps trying",
                    t.as_secs_f64()
                ),
                MarvelmindEvent::ClockPlaced {
                    t,
                    run_start_unix_ms,
                } => format!(
                    "{:8.2} s  Marvelmind: the modem's clock placed (run start at Unix {run_start_unix_ms} ms)",
                    t.as_secs_f64()
                ),
                MarvelmindEvent::NoRealtimeClock { t } => format!(
                    "{:8.2} s  Marvelmind: no real-time timestamps in the stream; is lab.toml's family right?",
                    t.as_secs_f64()
                ),
            }
        };
        f.write_str(&line)
    }
}

/// The pipeline's parts, all but the sensor clock, which a real-time stream sets itself.
#[derive(Clone, Debug)]
struct PipelineParts {
    registration: Registration,
    stream: Stream,
    locos: Vec<LocoHedges>,
    prefilter: PreFilterConfig,
}

impl PipelineParts {
    fn build(&self, clock: SensorClock) -> Result<MarvelmindPipeline, PreFilterConfigError> {
        MarvelmindPipeline::new(
            self.registration.clone(),
            clock,
            self.stream,
            self.locos.clone(),
            &self.prefilter,
        )
    }
}

/// A real-time modem's clock being placed: the chunks of the window, and what they showed.
#[derive(Clone, Debug, Default)]
struct ClockWatch {
    decoder: Decoder,
    chunks: Vec<ByteChunk>,
    window_start: Option<Timestamp>,
    /// The largest Unix ms − arrival seen, ns: the run's start on the modem's clock, as the
    /// fastest packet gives it.
    start_unix_ns: Option<i64>,
    /// A window without real-time timestamps has been reported.
    reported: bool,
}

#[derive(Clone, Debug)]
enum FeedState {
    Placing(ClockWatch),
    Running(Box<MarvelmindPipeline>),
}

/// What one chunk gave.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FeedOutput {
    pub fixes: Vec<Measurement>,
    pub event: Option<MarvelmindEvent>,
}

/// The Marvelmind stream of the lab's modem, bytes to locomotive fixes (pure).
#[derive(Clone, Debug)]
pub struct MarvelmindFeed {
    parts: PipelineParts,
    state: FeedState,
}

impl MarvelmindFeed {
    /// The feed of `config`'s modem: its family and stream, its hedges on `lab`'s locomotives, the
    /// parsed `registration`, and the pre-filter of `graph`'s plate.
    pub fn new(
        graph: &TrackGraph,
        lab: &LabConfig,
        config: &MarvelmindConfig,
        registration: Registration,
    ) -> Result<Self, LiveSensorError> {
        let mut prefilter = PreFilterConfig::with_defaults(graph.plate().clone());
        let stream = match config.stream {
            MarvelmindStream::FusedImu => {
                prefilter.reacquire_after = FUSED_STREAM_REACQUIRE_AFTER;
                Stream::FusedImu
            }
            MarvelmindStream::Ultrasonic => Stream::Ultrasonic,
        };
        prefilter.max_speed_mm_per_s = lab
            .locos
            .iter()
            .map(|l| l.max_speed_mm_per_s)
            .fold(prefilter.max_speed_mm_per_s, f64::max);
        let parts = PipelineParts {
            registration,
            stream,
            locos: loco_hedges(config)?,
            prefilter,
        };
        let state = match config.family {
            MarvelmindFamily::Old => {
                FeedState::Running(Box::new(parts.build(SensorClock::HedgeLocal)?))
            }
            MarvelmindFamily::Realtime => {
                // Built once here so that a bad pre-filter is refused at the start, not later.
                parts.build(SensorClock::HedgeLocal)?;
                FeedState::Placing(ClockWatch::default())
            }
        };
        Ok(Self { parts, state })
    }

    /// The fixes the pre-filter refused so far, by reason (none before the pipeline runs).
    pub fn rejections(&self) -> Rejections {
        match &self.state {
            FeedState::Running(pipeline) => pipeline.counts().rejections,
            FeedState::Placing(_) => Rejections::default(),
        }
    }

    /// Whether bytes go through the pipeline: always for the old family, once the modem's clock
    /// is placed for the real-time family.
    pub fn is_running(&self) -> bool {
        matches!(self.state, FeedState::Running(_))
    }

    /// Feeds one chunk as it arrived; returns the locomotive fixes it completes, in order.
    pub fn push(&mut self, chunk: ByteChunk) -> FeedOutput {
        match &mut self.state {
            FeedState::Running(pipeline) => FeedOutput {
                fixes: pipeline
                    .push(&chunk)
                    .into_iter()
                    .map(|o| o.measurement)
                    .collect(),
                event: None,
            },
            FeedState::Placing(watch) => {
                let t = chunk.t_arrival;
                watch.observe(chunk);
                let Some(start) = watch.window_start else {
                    return FeedOutput::default();
                };
                if t - start < CLOCK_WINDOW {
                    return FeedOutput::default();
                }
                match watch.start_unix_ms() {
                    Some(run_start_unix_ms) => self.start_running(t, run_start_unix_ms),
                    None => {
                        let event =
                            (!watch.reported).then_some(MarvelmindEvent::NoRealtimeClock { t });
                        *watch = ClockWatch {
                            reported: true,
                            ..ClockWatch::default()
                        };
                        FeedOutput {
                            fixes: Vec::new(),
                            event,
                        }
                    }
                }
            }
        }
    }

    /// Builds the pipeline on the placed clock and reads the window's chunks through it.
    fn start_running(&mut self, t: Timestamp, run_start_unix_ms: i64) -> FeedOutput {
        let clock = SensorClock::UnixMs { run_start_unix_ms };
        // The parts were built once in `new`: they build again.
        let Ok(mut pipeline) = self.parts.build(clock) else {
            return FeedOutput::default();
        };
        let chunks = match &mut self.state {
            FeedState::Placing(watch) => std::mem::take(&mut watch.chunks),
            FeedState::Running(_) => Vec::new(),
        };
        let fixes = chunks
            .iter()
            .flat_map(|chunk| pipeline.push(chunk))
            .map(|o| o.measurement)
            .collect();
        self.state = FeedState::Running(Box::new(pipeline));
        FeedOutput {
            fixes,
            event: Some(MarvelmindEvent::ClockPlaced {
                t,
                run_start_unix_ms,
            }),
        }
    }
}

impl ClockWatch {
    /// Keeps `chunk` and notes its packets' `Unix ms − arrival`.
    fn observe(&mut self, chunk: ByteChunk) {
        self.window_start.get_or_insert(chunk.t_arrival);
        self.decoder.push(&chunk.bytes);
        while let Some(decoded) = self.decoder.next_frame() {
            let Some(unix_ms) = realtime_ms(&decoded.packet) else {
                continue;
            };
            let Some(start_ns) = unix_ms
                .checked_mul(NS_PER_MS)
                .and_then(|ns| ns.checked_sub(chunk.t_arrival.t_ns))
            else {
                continue;
            };
            self.start_unix_ns = Some(self.start_unix_ns.map_or(start_ns, |s| s.max(start_ns)));
        }
        self.chunks.push(chunk);
    }

    /// The run's start on the modem's clock, whole ms (rounded up, so that no capture time comes
    /// out after its arrival).
    fn start_unix_ms(&self) -> Option<i64> {
        self.start_unix_ns
            .map(|ns| ns.div_euclid(NS_PER_MS) + i64::from(ns.rem_euclid(NS_PER_MS) > 0))
    }
}

/// The Unix ms a real-time position packet carries.
fn realtime_ms(packet: &Packet) -> Option<i64> {
    match packet {
        Packet::FusedImu(p) => match p.timestamp {
            SensorTime::UnixMs(ms) => Some(ms),
            SensorTime::HedgeMs(_) => None,
        },
        Packet::PositionMmRealtime(p) => Some(p.unix_ms),
        _ => None,
    }
}

/// Each locomotive's pair of hedges as lab.toml mounts them: the one further forward is the front.
fn loco_hedges(config: &MarvelmindConfig) -> Result<Vec<LocoHedges>, LiveSensorError> {
    let mut by_loco: BTreeMap<u16, Vec<&crate::config::HedgeConfig>> = BTreeMap::new();
    for hedge in &config.hedges {
        by_loco.entry(hedge.loco).or_default().push(hedge);
    }
    let mut locos = Vec::with_capacity(by_loco.len());
    for (loco, mut hedges) in by_loco {
        hedges.sort_by(|a, b| b.along_mm.total_cmp(&a.along_mm));
        // lab.toml is checked to give each locomotive two hedges or none.
        let [front, rear] = hedges.as_slice() else {
            continue;
        };
        let pair = HedgePair::new(
            front.address,
            rear.address,
            BodyOffset::new(front.along_mm, front.across_mm),
            BodyOffset::new(rear.along_mm, rear.across_mm),
        )
        .map_err(|source| LiveSensorError::Hedges { loco, source })?;
        locos.push(LocoHedges {
            loco: LocoId(loco),
            pair,
        });
    }
    Ok(locos)
}

/// What the sensors produced in one exchange: what the recording keeps and the bridges get.
#[derive(Clone, Debug, Default)]
pub struct SensorStep {
    pub events: Vec<MarvelmindEvent>,
    /// The Marvelmind bytes, as they arrived.
    pub chunks: Vec<ByteChunk>,
    /// The fixes decoded from them.
    pub fixes: Vec<Measurement>,
    /// The switch positions fusion was told.
    pub switches: Vec<SwitchSet>,
    /// Every fused state output, in tick order.
    pub fused: Vec<FusedState>,
    /// The Marvelmind fixes fused in the step: (capture, the tick that first included it), ns.
    pub marvelmind_latencies: Vec<(i64, i64)>,
    /// The cameras' fixes as they arrived, the frames the recording keeps, what the cameras said
    /// (camera, line) and their fixes' latencies as the Marvelmind ones.
    pub camera_fixes: Vec<Measurement>,
    pub frames: Vec<super::camera::CapturedFrame>,
    pub camera_news: Vec<(Timestamp, String, String, bool)>,
    pub camera_latencies: Vec<(i64, i64)>,
    /// The newest preview of each camera that made one in the step.
    pub camera_details: Vec<crate::runtime::snapshot::CameraDetail>,
}

impl SensorStep {
    /// The newest fused state of each locomotive.
    pub fn newest(&self) -> BTreeMap<LocoId, &FusedState> {
        self.fused.iter().map(|s| (s.loco, s)).collect()
    }
}

/// The modem's reader and its feed.
struct LiveMarvelmind {
    reader: SerialReader,
    feed: MarvelmindFeed,
}

/// The live sensors and fusion, stepped by the controller.
pub struct LiveSensors {
    marvelmind: Option<LiveMarvelmind>,
    cameras: LiveCameras,
    /// Started on the controller's clock, when the sensors did: its ticks count from there.
    fusion: FusionRun,
}

impl LiveSensors {
    /// Starts reading `lab`'s Marvelmind modem, if it has one, on `clock` (the controller's); fusion
    /// with `config` starts with no locomotive placed.
    pub fn start(
        lab: &LabConfig,
        graph: Arc<TrackGraph>,
        config: FusionConfig,
        clock: Arc<dyn Clock>,
        cameras: LiveCameras,
    ) -> Result<Self, LiveSensorError> {
        let marvelmind = match &lab.marvelmind {
            Some(m) => {
                let feed =
                    MarvelmindFeed::new(&graph, lab, m, read_registration(&m.registration)?)?;
                let reader = SerialReader::spawn(marvelmind_port(&m.port), Arc::clone(&clock))
                    .map_err(|source| LiveSensorError::Reader {
                        path: m.port.clone(),
                        source,
                    })?;
                Some(LiveMarvelmind { reader, feed })
            }
            None => None,
        };
        let fusion = FusionRun::new(graph, config, clock.now(), &[]);
        Ok(Self {
            marvelmind,
            cameras,
            fusion,
        })
    }

    /// Fusion's last tick (before the first, its start): a recording begun now starts a replay's
    /// fusion here, ticking when this one does.
    pub fn fusion_last_tick(&self) -> Timestamp {
        self.fusion.last_tick()
    }

    /// Where fusion had each locomotive it tracks at its last tick (see
    /// [`FusionRun::placements_now`]).
    pub fn placements_now(&self) -> Vec<(LocoId, TrackPos, Direction)> {
        self.fusion.placements_now()
    }

    /// The instant [`Self::step`] at `now` runs fusion's ticks up to.
    pub fn advanced_to(now: Timestamp) -> Timestamp {
        now - Duration::from_ns(1)
    }

    /// A measurement from outside the sensors (a status's odometry) for fusion.
    pub fn measurement(&mut self, m: Measurement) {
        self.fusion.measurement(m);
    }

    /// Places `loco` in fusion at `pos`, its front towards `facing`, at `t`.
    pub fn place(&mut self, loco: LocoId, t: Timestamp, pos: TrackPos, facing: Direction) {
        self.fusion.place(loco, t, pos, facing);
    }

    /// Reads what the modem sent by `now`, tells fusion the interlocking's `switches`, and runs
    /// fusion's ticks up to `now` (a tick at exactly `now` waits for the next step, when everything
    /// that arrived by its time is in).
    pub fn step(&mut self, now: Timestamp, switches: &dyn SwitchState) -> SensorStep {
        let mut step = SensorStep::default();
        if let Some(m) = self.marvelmind.as_mut() {
            while let Some(event) = m.reader.try_event() {
                match event {
                    SerialEvent::Connected { t, device } => {
                        step.events.push(MarvelmindEvent::Connected { t, device });
                    }
                    SerialEvent::Outage { t, reason } => {
                        step.events.push(MarvelmindEvent::Outage { t, reason });
                    }
                    SerialEvent::Chunk(chunk) => {
                        step.chunks.push(chunk.clone());
                        let output = m.feed.push(chunk);
                        step.fixes.extend(output.fixes);
                        step.events.extend(output.event);
                    }
                }
            }
        }
        for fix in &step.fixes {
            self.fusion.measurement(*fix);
        }
        self.read_cameras(&mut step);
        for fix in &step.camera_fixes {
            self.fusion.measurement(*fix);
        }
        step.switches = self.fusion.observe_switches(now, switches);
        step.fused = self.fusion.advance_to(Self::advanced_to(now)).to_vec();
        step.marvelmind_latencies = self.fusion.latency_pairs(SensorSystem::Marvelmind).to_vec();
        step.camera_latencies = self.fusion.latency_pairs(SensorSystem::Camera).to_vec();
        self.fusion.forget_history();
        for state in step.newest().values() {
            self.cameras.hint(state.loco, state.xy, state.t);
        }
        step
    }

    /// Whether the cameras make previews for the window.
    pub fn want_camera_detail(&self, wanted: bool) {
        self.cameras.want_detail(wanted);
    }

    /// Whether the lab has cameras.
    pub fn has_cameras(&self) -> bool {
        !self.cameras.is_empty()
    }

    /// The cameras' news since the last step into `step`.
    fn read_cameras(&mut self, step: &mut SensorStep) {
        for news in self.cameras.news() {
            match news {
                CameraNews::Frame(result) => {
                    let result = *result;
                    step.camera_fixes.extend(result.measurements);
                    step.frames.extend(result.recorded);
                    if let Some(detail) = result.detail {
                        step.camera_details.retain(|d| d.name != detail.name);
                        step.camera_details.push(detail);
                    }
                }
                other => {
                    step.camera_news.extend(other.line());
                }
            }
        }
    }

    /// The refusals so far: the Marvelmind pre-filter's (with the system) and fusion's counts.
    pub fn refusals(&self) -> (Option<Rejections>, FusionCounts) {
        (
            self.marvelmind.as_ref().map(|m| m.feed.rejections()),
            self.fusion.counts(),
        )
    }
}

/// The registration file's contents, parsed: a regular file within the text limit
/// (`io::files::read_text`), its fields within their bounds (`Registration::from_toml_str`).
fn read_registration(path: &std::path::Path) -> Result<Registration, LiveSensorError> {
    let text = crate::io::files::read_text(path)
        .map_err(|source| LiveSensorError::ReadRegistration { source })?;
    Registration::from_toml_str(&text).map_err(|source| LiveSensorError::Registration {
        path: path.to_owned(),
        source,
    })
}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
mod tests {
    use super::*;
    use crate::plan::parse_layout;
    use crate::sim::marvelmind::{Emulator, SimHedge};
    use crate::sim::{BUILTIN_WORLDS, TruthSample, World};

    const LAYOUT: &str = include_str!("../../layout/test-field.toml");
    const LAB: &str = include_str!("../../lab.example.toml");
    const REGISTRATION: &str = include_str!("../../calibration/sim/marvelmind.toml");

    fn world() -> World {
        let (_, text) = BUILTIN_WORLDS
            .iter()
            .find(|(n, _)| *n == "test-field")
            .unwrap();
        World::parse("test-field", text).unwrap()
    }

    /// loco 1 standing at `place`, its truth sample at `t`.
    fn standing(graph: &TrackGraph, place: &str, t: Timestamp) -> TruthSample {
        let pos = graph.locate(place).unwrap().pos;
        TruthSample::standing(graph, LocoId(1), pos, t)
    }

    /// The emulated modem's bytes for loco 1 standing at `place` for `seconds`, with the run's
    /// clock `offset` after the emulator's (as a modem whose clock runs apart from the host's).
    fn stream(graph: &TrackGraph, place: &str, seconds: i64, offset: Duration) -> Vec<ByteChunk> {
        let world = world();
        let config = world.marvelmind.emulator.without_faults();
        let hedges = [(11, 130.0), (12, -130.0)].map(|(address, along_mm)| SimHedge {
            loco: LocoId(1),
            address,
            along_mm,
            across_mm: 0.0,
            height_mm: 150.0,
        });
        let mut emulator = Emulator::new(
            config,
            world.marvelmind.frame,
            world.beacons.clone(),
            hedges.to_vec(),
            graph.room().clone(),
            7,
        );
        let mut chunks = Vec::new();
        let mut before = standing(graph, place, Timestamp::ZERO);
        for step in 1..=seconds * 100 {
            let after = standing(graph, place, Timestamp::from_ns(step * 10 * NS_PER_MS));
            emulator.step(std::slice::from_ref(&before), std::slice::from_ref(&after));
            for mut chunk in emulator.drain_arrived(after.t) {
                chunk.t_arrival = chunk.t_arrival + offset;
                chunks.push(chunk);
            }
            before = after;
        }
        chunks
    }

    fn feed(graph: &TrackGraph) -> MarvelmindFeed {
        let lab = LabConfig::parse("lab.toml", LAB, std::path::Path::new(".")).unwrap();
        let registration = Registration::from_toml_str(REGISTRATION).unwrap();
        MarvelmindFeed::new(graph, &lab, lab.marvelmind.as_ref().unwrap(), registration).unwrap()
    }

    #[test]
    fn a_realtime_modem_is_placed_on_the_run_clock_by_its_fastest_packet() {
        let graph = parse_layout("test-field.toml", LAYOUT).unwrap();
        // The host's clock reads 3.25 s when the emulator's reads 0.
        let offset = Duration::from_ms(3250);
        let mut feed = feed(&graph);
        let mut fixes = Vec::new();
        let mut placed = Vec::new();
        for chunk in stream(&graph, "arrival-2-stop", 3, offset) {
            let output = feed.push(chunk);
            fixes.extend(output.fixes);
            placed.extend(output.event);
        }
        let [
            MarvelmindEvent::ClockPlaced {
                run_start_unix_ms, ..
            },
        ] = placed.as_slice()
        else {
            panic!("{placed:?}");
        };
        // The emulator's t = 0 is SIM_UNIX_EPOCH_MS; the run's is 3.25 s before it; the fastest
        // packets (IMU-fused, jitter off) arrive imu_latency_ms = 15 ms after their capture.
        let expected = crate::sim::marvelmind::SIM_UNIX_EPOCH_MS - 3250 - 15;
        assert_eq!(*run_start_unix_ms, expected);
        assert!(fixes.len() > 200, "{}", fixes.len());
        // So a fix's capture time comes out no later than its arrival, and earlier by less than
        // the IMU stream's period: the pair's fix is timed between its two hedges' packets.
        let imu_period_ns = 10 * NS_PER_MS;
        for fix in &fixes {
            let lag_ns = fix.t_arrival.t_ns - fix.t_capture.t_ns;
            assert!((0..imu_period_ns).contains(&lag_ns), "{fix:?}");
        }
    }

    #[test]
    fn the_fixes_of_a_standing_locomotive_lie_on_its_place_within_the_registration_rms() {
        let graph = parse_layout("test-field.toml", LAYOUT).unwrap();
        let mut feed = feed(&graph);
        let at = graph.locate("arrival-2-stop").unwrap().pos;
        let pose = graph.pose_at(at);
        let mut fixes = Vec::new();
        for chunk in stream(&graph, "arrival-2-stop", 2, Duration::ZERO) {
            fixes.extend(feed.push(chunk).fixes);
        }
        assert!(!fixes.is_empty());
        let registration = Registration::from_toml_str(REGISTRATION).unwrap();
        // The emulator's random faults are off: what is left is the installation's error, which
        // the registration's RMS residual measures.
        let tolerance_mm = registration.rms_mm;
        for fix in &fixes {
            assert_eq!(fix.loco, LocoId(1));
            let crate::measure::MeasurementKind::Fix2d { xy, .. } = fix.kind else {
                panic!("{fix:?}");
            };
            let error_mm = (xy.x_mm - pose.at.x_mm).hypot(xy.y_mm - pose.at.y_mm);
            assert!(error_mm < tolerance_mm, "{error_mm} mm off");
        }
    }

    #[test]
    fn an_old_family_stream_in_a_realtime_lab_is_reported_not_decoded() {
        let graph = parse_layout("test-field.toml", LAYOUT).unwrap();
        let mut feed = feed(&graph);
        let old = include_bytes!("../../tests/data/marvelmind/hedge-stream-2016.bin");
        let mut events = Vec::new();
        for (i, bytes) in old.chunks(64).enumerate() {
            let t = Timestamp::from_ns(i64::try_from(i).unwrap() * 20 * NS_PER_MS);
            let output = feed.push(ByteChunk {
                t_arrival: t,
                bytes: bytes.to_vec(),
            });
            assert!(output.fixes.is_empty());
            events.extend(output.event);
        }
        assert!(!feed.is_running());
        assert_eq!(events.len(), 1, "reported once: {events:?}");
        assert!(matches!(events[0], MarvelmindEvent::NoRealtimeClock { .. }));
    }
}
