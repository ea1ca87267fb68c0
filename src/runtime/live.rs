//! The live lab's controller: the dispatcher and a link client per locomotive on the wall clock,
//! a control port on which `yardmaster order --lab` hands in shunting requests, the live sensors
//! and fusion, and the run's recording.
//!
//! Every [`LINK_PERIOD`] it reads what the bridges said (status, refusals, connections), takes the
//! requests that arrived on the control port (one JSON object a line: an [`OrderCommand`], answered
//! by an [`OrderReply`]), plans them on the lab's plan, lets the dispatcher lock their routes and
//! grant authority, and sends orders, authority and heartbeats. A request the interlocking refuses
//! is answered with the reason. A request for a locomotive whose link is down (no session, or
//! silent for [`LINK_SILENCE`]) is held while the link comes up, for as long as the request asks
//! (`wait_for_link_ms`), then refused with the link's state ("loco 2's link is down (never
//! connected: …)"): an order is never accepted for a bridge that cannot hear it. Stopping the
//! controller is safe by design: each bridge brakes to a stand when it has heard nothing for its
//! link timeout.
//!
//! The sensors ([`super::live_sensors`]): with a `[marvelmind]` section, the modem's stream is read
//! from its serial port and fused, with the interlocking's switch positions, into a state per
//! locomotive every exchange. The newest goes to the locomotive's bridge as a `ToLoco::Position`,
//! placed on the move it runs (the same update a simulated run sends), which the bridge checks
//! against its dead reckoning; each status's odometry is fused too (taken as captured when it
//! arrived: the bridge's clock is its own), and a state without a measurement in the last half
//! second is not sent. The lab does not know where a
//! locomotive stands until the operator's first order for it names the origin: fusion places it
//! there, facing the way the order's first move implies, when that order is accepted; until then
//! fusion counts the locomotive's fixes as `unknown_loco` and its bridge runs on its dead
//! reckoning. A serial outage is logged and the reader reopens the port by itself. Not wired yet:
//! the ceiling cameras (the live run captures no frames); the wagons standing in the yard are not known, so no order carries obstacles.
//!
//! The recording ([`LiveController::record`]): the Marvelmind bytes as they arrived and the fixes
//! decoded from them, the switch positions fusion was told, the placements, every fused state,
//! every link message both ways (heartbeats aside) and the controller's [`LiveEvent`]s, on the
//! topics of a simulated run's recording. A recording that fails is reported once and dropped:
//! the locomotives' safety does not depend on it.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use firmware_bridge::protocol::{FromLoco, Heading, LocoStatus, ToLoco};
use serde::Serialize;

use super::closed_loop::{LINK_PERIOD, LinkMessage, PositionFix, position_update};
use super::health::HealthMonitor;
use super::live_cameras::{LiveCameraError, LiveCameras};
use super::live_sensors::{LiveSensorError, LiveSensors, MarvelmindEvent, SensorStep};
use super::recording::{FusionClock, Occupancy, RunRecorder, RunStep, topic};
use crate::config::LabConfig;
use crate::fusion::FusedState;
use crate::fusion::FusionConfig;
use crate::fusion::odometry::StatusOdometry;
use crate::io::control_port::{ControlPort, ControlRequest, MAX_LINK_WAIT_MS};
pub use crate::io::control_port::{OrderCommand, OrderReply};
use crate::io::files::Overwrite;
use crate::io::lab_files::LabSource;
use crate::io::link::{LinkClient, LinkConfig, LinkEvent, RoundTrips};
use crate::io::recording::RecordingError;
use crate::measure::LocoId;
use crate::orders::{
    Cancelled, Dispatcher, OrderRequest, Origin, PlanConfig, PlannedMove, PlannedOrder, plan_order,
};
use crate::plan::{Direction, TrackGraph, TrackPos};
use crate::runtime::closed_loop::move_preview;
use crate::runtime::control::{GuiCommand, GuiReply, OrderPreview, RecordingChange};
use crate::runtime::snapshot::{
    CalibrationAge, CalibrationFile, CameraDetail, ControlledLoco, ControllerView, FixMark,
    LinkState, RuntimeSnapshot, SnapshotDetail,
};
use crate::runtime::{Observer, SNAPSHOT_PERIOD};
use crate::stats::PositioningSystem;
use crate::time::{Clock, Duration, MonotonicClock, Timestamp};

/// A fused state whose newest measurement is older than this is not sent to the bridge: without
/// fresh fixes or statuses (an outage, a link down) it is a prediction that the bridge's own dead
/// reckoning knows better. Half a second is 50 periods of the IMU-fused stream, 8 of the
/// ultrasonic fixes, 10 statuses.
const MAX_SENT_STATE_AGE: Duration = Duration::from_ms(500);

/// A link whose session is up but from which nothing has been heard for this long counts as down:
/// twenty of the bridge's 50 ms status periods, more than three times its own 300 ms link timeout
/// (after which it brakes to a stand).
pub const LINK_SILENCE: Duration = Duration::from_ms(1000);

/// What the controller knows of one locomotive's link.
#[derive(Clone, Debug, Default)]
struct LinkHealth {
    /// A session is up (connected, not disconnected since).
    is_up: bool,
    /// When the locomotive was last heard (its session came up, or a message arrived).
    last_heard: Option<Timestamp>,
    /// Why the last session or connection attempt failed.
    last_failure: Option<String>,
    /// Each message sent to the answer naming it.
    round_trips: RoundTrips,
}

impl LinkHealth {
    /// Why the link is down at `now`, or `None` when it is up: a session, and something heard
    /// within [`LINK_SILENCE`].
    fn down_reason(&self, loco: LocoId, now: Timestamp) -> Option<String> {
        let failure = self
            .last_failure
            .as_ref()
            .map_or_else(String::new, |reason| format!("; {reason}"));
        match self.last_heard {
            Some(heard) if self.is_up && now - heard <= LINK_SILENCE => None,
            Some(heard) if self.is_up => Some(format!(
                "{loco}'s link is down (last heard {:.1} s ago: the session is silent)",
                (now - heard).as_secs_f64()
            )),
            Some(heard) => Some(format!(
                "{loco}'s link is down (last heard {:.1} s ago{failure})",
                (now - heard).as_secs_f64()
            )),
            None => Some(format!("{loco}'s link is down (never connected{failure})")),
        }
    }
}

/// How often the window's calibration ages are read from the files again.
pub const CALIBRATION_REREAD: Duration = Duration::from_ms(10_000);

/// A request held while its locomotive's link comes up.
struct PendingRequest {
    connection: u64,
    command: OrderCommand,
    /// When the wait it asked for ends.
    deadline: Timestamp,
}

/// Why the live controller could not start.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error("{loco}: {source}")]
    Key {
        loco: LocoId,
        #[source]
        source: firmware_bridge::config::KeyFileError,
    },
    #[error("{loco}: the link thread: {source}")]
    Link {
        loco: LocoId,
        #[source]
        source: std::io::Error,
    },
    #[error("the control port {address}: {source}")]
    Control {
        address: std::net::SocketAddr,
        #[source]
        source: std::io::Error,
    },
    #[error("no locomotive in the lab set-up has a link (address and key_file)")]
    NoLinks,
    #[error(transparent)]
    Sensors(#[from] LiveSensorError),
    #[error(transparent)]
    Cameras(#[from] LiveCameraError),
}

/// Something the live controller did, for its log and the recording.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum LiveEvent {
    Connected {
        t: Timestamp,
        loco: LocoId,
    },
    Disconnected {
        t: Timestamp,
        loco: LocoId,
        reason: String,
    },
    Refused {
        t: Timestamp,
        loco: LocoId,
        reason: String,
    },
    Order {
        t: Timestamp,
        command: OrderCommand,
        reply: OrderReply,
    },
    /// A request held while its locomotive's link is down, for at most `wait_s`; its answer follows
    /// as an [`LiveEvent::Order`].
    Held {
        t: Timestamp,
        command: OrderCommand,
        reason: String,
        wait_s: f64,
    },
    /// Fusion placed a locomotive where its first order starts.
    Placed {
        t: Timestamp,
        loco: LocoId,
        edge: String,
        s_mm: f64,
        facing: Direction,
    },
    Marvelmind(MarvelmindEvent),
    /// A ceiling camera connected, stalled, went out, lost frames or has a problem to tell.
    Camera {
        t: Timestamp,
        camera: String,
        message: String,
        /// For the operator to look into (all but a connection).
        warning: bool,
    },
    /// The recording reached lab.toml's `[recording] split_mb`: it is finished and the run's
    /// recording goes on in `next`, a part that replays by itself (it begins mid-run).
    RecordingSplit {
        t: Timestamp,
        finished: String,
        bytes: u64,
        next: String,
    },
    /// The recording failed and was dropped; the run goes on without it.
    RecordingFailed {
        t: Timestamp,
        reason: String,
    },
    /// A cancelled order's train stands and the route beyond it is freed (`along_mm` along move
    /// `move_index`, from 0; none when its encoder count went back: it keeps all it had locked).
    Cancelled {
        t: Timestamp,
        loco: LocoId,
        order: u32,
        move_index: usize,
        along_mm: Option<f64>,
    },
}

/// One line for a live event, its time on the run's clock first: the log's and the recording's.
impl std::fmt::Display for LiveEvent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let line = {
            match self {
                LiveEvent::Connected { t, loco } => {
                    format!("{:8.2} s  {loco}: link up", t.as_secs_f64())
                }
                LiveEvent::Disconnected { t, loco, reason } => {
                    format!("{:8.2} s  {loco}: link down ({reason})", t.as_secs_f64())
                }
                LiveEvent::Refused { t, loco, reason } => {
                    format!(
                        "{:8.2} s  {loco}: the bridge refused: {reason}",
                        t.as_secs_f64()
                    )
                }
                LiveEvent::Placed {
                    t,
                    loco,
                    edge,
                    s_mm,
                    facing,
                } => format!(
                    "{:8.2} s  {loco}: placed in fusion at {edge}@{s_mm:.0}, its front towards {facing}",
                    t.as_secs_f64()
                ),
                LiveEvent::Marvelmind(event) => event.to_string(),
                LiveEvent::RecordingSplit {
                    t,
                    finished,
                    bytes,
                    next,
                } => format!(
                    "{:8.2} s  recording split: {finished} finished at {:.1} MB, going on in {next}",
                    t.as_secs_f64(),
                    *bytes as f64 / 1e6
                ),
                LiveEvent::Camera {
                    t, camera, message, ..
                } => {
                    format!("{:8.2} s  camera {camera}: {message}", t.as_secs_f64())
                }
                LiveEvent::Cancelled {
                    t,
                    loco,
                    order,
                    move_index,
                    along_mm,
                } => match along_mm {
                    Some(along_mm) => format!(
                        "{:8.2} s  {loco}: order {order} cancelled, standing {along_mm:.0} mm along move {}; the route beyond it is free",
                        t.as_secs_f64(),
                        move_index + 1
                    ),
                    None => format!(
                        "{:8.2} s  {loco}: order {order} cancelled; its encoder count went back (its Arduino restarted), so it keeps all it had locked",
                        t.as_secs_f64()
                    ),
                },
                LiveEvent::RecordingFailed { t, reason } => format!(
                    "{:8.2} s  the recording failed ({reason}); the run goes on without it",
                    t.as_secs_f64()
                ),
                LiveEvent::Held {
                    t,
                    command,
                    reason,
                    wait_s,
                } => format!(
                    "{:8.2} s  order for loco {} from {} to {}: held up to {wait_s:.0} s for the link \
                     ({reason})",
                    t.as_secs_f64(),
                    command.loco,
                    command.from,
                    command.to,
                ),
                LiveEvent::Order { t, command, reply } => format!(
                    "{:8.2} s  order for loco {} from {} to {}: {}",
                    t.as_secs_f64(),
                    command.loco,
                    command.from,
                    command.to,
                    match reply {
                        OrderReply::Accepted { order, moves } =>
                            format!("accepted as order {order} ({moves} moves)"),
                        OrderReply::Refused { reason } => format!("refused: {reason}"),
                    }
                ),
            }
        };
        f.write_str(&line)
    }
}

/// The live controller.
pub struct LiveController {
    graph: Arc<TrackGraph>,
    lab: LabConfig,
    clock: Arc<MonotonicClock>,
    links: Vec<LinkClient>,
    control: ControlPort,
    /// Requests waiting for their locomotive's link, in arrival order.
    pending: Vec<PendingRequest>,
    /// Every linked locomotive's link, as the link events tell it.
    link_health: BTreeMap<LocoId, LinkHealth>,
    dispatcher: Dispatcher,
    statuses: BTreeMap<LocoId, LocoStatus>,
    sensors: LiveSensors,
    /// The locomotives fusion has placed.
    placed: BTreeSet<LocoId>,
    /// The statuses' odometry, from the orders sent and the statuses received.
    odometry: StatusOdometry,
    recorder: Option<RunRecorder>,
    /// Fusion's settings, for the recordings.
    fusion: FusionConfig,
    /// The set-up's files, where the window's recordings go beside them ([`GuiCommand::Record`]).
    lab_source: Option<LabSource>,
    /// The calibration files' ages as last read, and when.
    calibration_read: Option<(Timestamp, Vec<CalibrationFile>)>,
    /// What holds the track as last recorded (recorded again when it changes).
    recorded_occupancy: Option<Occupancy>,
    /// The positioning systems' health, followed while an observer wants the detail.
    health: Option<HealthMonitor>,
    /// What the snapshot shows of the sensors: the newest fused state of each locomotive, and the
    /// fixes since the last snapshot (kept only when an observer wants the detail).
    newest_fused: BTreeMap<LocoId, FusedState>,
    new_fixes: Vec<FixMark>,
    keep_detail: bool,
    new_lines: Vec<(Timestamp, String)>,
    /// The recording's file, as the GUI names it.
    recording_name: Option<String>,
    /// Each camera's newest preview, while an observer wants the detail.
    camera_details: BTreeMap<String, CameraDetail>,
    /// The file the run last recorded to (a split's latest part).
    recording_path: Option<std::path::PathBuf>,
    /// The set-up's files for the parts of a split recording, read once, at the first exchange
    /// (the run uses the set-up it started with).
    split_texts: Option<crate::io::lab_files::RecordingTexts>,
    /// Parts being finished off the loop, each its file's name and how it went.
    finishing: Vec<std::thread::JoinHandle<Result<(), String>>>,
}

impl LiveController {
    /// Opens a link to every locomotive of `lab` that has one, the control port, and the live
    /// sensors, fused with `fusion`.
    pub fn start(
        lab: &LabConfig,
        graph: Arc<TrackGraph>,
        fusion: FusionConfig,
    ) -> Result<Self, LiveError> {
        let clock = Arc::new(MonotonicClock::start());
        let mut links = Vec::new();
        for loco in &lab.locos {
            let Some(link) = &loco.link else {
                continue;
            };
            let psk = firmware_bridge::config::read_key_file(&link.key_file).map_err(|source| {
                LiveError::Key {
                    loco: loco.id,
                    source,
                }
            })?;
            let shared: Arc<dyn Clock> = clock.clone();
            let client =
                LinkClient::spawn(loco.id, LinkConfig::controller(link.address, psk), shared)
                    .map_err(|source| LiveError::Link {
                        loco: loco.id,
                        source,
                    })?;
            links.push(client);
        }
        if links.is_empty() {
            return Err(LiveError::NoLinks);
        }
        let control = ControlPort::bind(lab.control).map_err(|source| LiveError::Control {
            address: lab.control,
            source,
        })?;
        // The controller's zero on CLOCK_MONOTONIC, for the cameras' sources' capture stamps.
        let origin = crate::io::clock_monotonic_ns() - clock.now().t_ns;
        let cameras = LiveCameras::start(lab, &graph, Arc::clone(&clock), origin)?;
        let shared: Arc<dyn Clock> = clock.clone();
        let sensors = LiveSensors::start(lab, Arc::clone(&graph), fusion, shared, cameras)?;
        let config = fusion;
        Ok(Self {
            dispatcher: Dispatcher::new(&graph),
            graph,
            lab: lab.clone(),
            clock,
            links,
            control,
            pending: Vec::new(),
            link_health: BTreeMap::new(),
            statuses: BTreeMap::new(),
            sensors,
            placed: BTreeSet::new(),
            odometry: StatusOdometry::new(),
            recorder: None,
            fusion: config,
            lab_source: None,
            calibration_read: None,
            recorded_occupancy: None,
            health: None,
            newest_fused: BTreeMap::new(),
            new_fixes: Vec::new(),
            keep_detail: false,
            new_lines: Vec::new(),
            recording_name: None,
            camera_details: BTreeMap::new(),
            recording_path: None,
            split_texts: None,
            finishing: Vec::new(),
        })
    }

    /// Records the run with `recorder` from now on: it starts with fusion's last tick (a replay
    /// starts its own fusion there, ticking when the run's does: at the start, when fusion
    /// started) and each locomotive placed so far where fusion had it then.
    pub fn record(&mut self, mut recorder: RunRecorder) -> Result<(), RecordingError> {
        let now = self.clock.now();
        let start = FusionClock::Started {
            t: self.sensors.fusion_last_tick(),
        };
        recorder.fusion_clock(now, &start)?;
        let placed: Vec<_> = self
            .sensors
            .placements_now()
            .into_iter()
            .filter(|(loco, _, _)| self.placed.contains(loco))
            .collect();
        recorder.placements(now, &placed)?;
        self.recording_name = Some(recorder.file_name().to_owned());
        self.recording_path = Some(recorder.path().to_owned());
        self.recorder = Some(recorder);
        self.recorded_occupancy = None;
        Ok(())
    }

    /// The set-up's files, for the window: each recording the operator starts goes to the next
    /// `recordings/live-NNN.mcap` beside `source`'s lab.toml, with the set-up's files as they are
    /// then, and Health shows how old the calibration files are.
    pub fn lab_files(&mut self, source: LabSource) {
        self.lab_source = Some(source);
    }

    /// The calibration files' ages, read again every [`CALIBRATION_REREAD`] (a recalibration while
    /// the run goes on shows).
    fn calibration(&mut self, now: Timestamp) -> Vec<CalibrationFile> {
        let Some(source) = &self.lab_source else {
            return Vec::new();
        };
        let due = self
            .calibration_read
            .as_ref()
            .is_none_or(|(read, _)| now - *read >= CALIBRATION_REREAD);
        if due {
            let files = source
                .calibration_ages()
                .into_iter()
                .map(|(name, age)| CalibrationFile {
                    name,
                    age: match age {
                        Ok(age) => {
                            CalibrationAge::Since(Duration::from_secs_f64(age.as_secs_f64()))
                        }
                        Err(why) => CalibrationAge::Unknown(why),
                    },
                })
                .collect();
            self.calibration_read = Some((now, files));
        }
        self.calibration_read
            .as_ref()
            .map(|(read, files)| {
                // Aged by the controller's clock since they were read.
                let since = now - *read;
                files
                    .iter()
                    .map(|f| CalibrationFile {
                        name: f.name.clone(),
                        age: match &f.age {
                            CalibrationAge::Since(age) => CalibrationAge::Since(*age + since),
                            other => other.clone(),
                        },
                    })
                    .collect()
            })
            .unwrap_or_default()
    }

    /// Starts recording on the next numbered file beside lab.toml, from fusion's last tick.
    fn start_recording(&mut self) -> Result<RecordingChange, String> {
        if let Some(r) = &self.recorder {
            return Err(format!("already recording to {}", r.file_name()));
        }
        let Some(source) = &self.lab_source else {
            return Err("this run was not told where to record".to_owned());
        };
        let texts = source
            .recording_texts()
            .map_err(|e| crate::error_line(&e))?;
        let path = source.next_recording().map_err(|e| crate::error_line(&e))?;
        self.record_from_now(&path, &texts)
            .map_err(|e| crate::error_line(&e))?;
        Ok(RecordingChange::Started {
            file: path.display().to_string(),
        })
    }

    /// Records to a new file at `path` from fusion's last tick on, with the set-up's `texts`.
    fn record_from_now(
        &mut self,
        path: &std::path::Path,
        texts: &crate::io::lab_files::RecordingTexts,
    ) -> Result<(), RecordingError> {
        let recorder = RunRecorder::create_live(
            path,
            Overwrite::Refuse,
            Arc::clone(&self.graph),
            &self.lab,
            texts,
            &self.fusion,
            Some(self.sensors.fusion_last_tick()),
        )?;
        self.record(recorder)
    }

    /// Finishes the recording, if there is one.
    fn stop_recording(&mut self) -> Result<RecordingChange, String> {
        let Some(recorder) = self.recorder.take() else {
            return Err("not recording".to_owned());
        };
        let file = recorder.file_name().to_owned();
        recorder
            .finish()
            .map(|()| RecordingChange::Finished { file: file.clone() })
            .map_err(|e| format!("{file}: {}", crate::error_line(&e)))
    }

    /// Runs until `until` on the controller's clock (or for ever) or until `stop` is set (by a
    /// signal handler), one exchange every [`LINK_PERIOD`]; `log` sees what happens. Then finishes
    /// the recording; returns whether there was one and it was written to its end.
    pub fn run(
        &mut self,
        until: Option<Duration>,
        stop: &AtomicBool,
        log: &mut dyn FnMut(&LiveEvent),
    ) -> bool {
        let end = until.map(|d| Timestamp::ZERO + d);
        let mut next = self.clock.now();
        while end.is_none_or(|e| self.clock.now() < e) && !stop.load(Ordering::Relaxed) {
            for event in self.exchange() {
                log(&event);
            }
            next = next + LINK_PERIOD;
            let ahead = next - self.clock.now();
            if ahead.ns > 0 {
                std::thread::sleep(std::time::Duration::from_nanos(ahead.ns.unsigned_abs()));
            }
        }
        self.finish(log)
    }

    /// Finishes the recording (and waits for the parts being finished); whether there was one
    /// and it was written to its end.
    fn finish(&mut self, log: &mut dyn FnMut(&LiveEvent)) -> bool {
        for done in std::mem::take(&mut self.finishing) {
            if let Ok(Err(reason)) = done.join() {
                log(&LiveEvent::RecordingFailed {
                    t: self.clock.now(),
                    reason,
                });
            }
        }
        let Some(recorder) = self.recorder.take() else {
            return false;
        };
        match recorder.finish() {
            Ok(()) => true,
            Err(e) => {
                log(&LiveEvent::RecordingFailed {
                    t: self.clock.now(),
                    reason: e.to_string(),
                });
                false
            }
        }
    }

    /// The latest status of every locomotive that has reported.
    pub fn statuses(&self) -> Vec<LocoStatus> {
        self.statuses.values().cloned().collect()
    }

    /// One exchange: the bridges' news, the control port's requests, the dispatcher's messages,
    /// the sensors' fused states to the bridges; all of it recorded.
    pub fn exchange(&mut self) -> Vec<LiveEvent> {
        let now = self.clock.now();
        let mut events = Vec::new();
        self.read_links(&mut events);
        for ControlRequest {
            connection,
            command,
        } in self.control.read_requests()
        {
            // A request that cannot be taken whatever the link is refused at once.
            if let Err(reason) = self.plan(&command) {
                self.answer(
                    connection,
                    command,
                    OrderReply::Refused { reason },
                    now,
                    &mut events,
                );
                continue;
            }
            let wait = Duration::from_ms(command.wait_for_link_ms.min(MAX_LINK_WAIT_MS) as i64);
            if wait.ns > 0
                && let Some(reason) = self.link_down(LocoId(command.loco), now)
            {
                events.push(LiveEvent::Held {
                    t: now,
                    command: command.clone(),
                    reason,
                    wait_s: wait.as_secs_f64(),
                });
            }
            self.pending.push(PendingRequest {
                connection,
                command,
                deadline: now + wait,
            });
        }
        for request in std::mem::take(&mut self.pending) {
            if !self.control.is_open(request.connection) {
                // The client gave up waiting: nobody would hear the answer.
                continue;
            }
            let loco = LocoId(request.command.loco);
            if now < request.deadline && self.link_down(loco, now).is_some() {
                self.pending.push(request);
                continue;
            }
            let reply = self.take(&request.command, now);
            self.answer(request.connection, request.command, reply, now, &mut events);
        }
        self.control.drop_closed();
        let statuses: Vec<(LocoId, LocoStatus)> =
            self.statuses.iter().map(|(l, s)| (*l, s.clone())).collect();
        let mut messages = self.dispatcher.step(now, &statuses);
        events.extend(self.dispatcher.take_cancelled().into_iter().map(
            |Cancelled {
                 loco,
                 order,
                 move_index,
                 along_mm,
                 t,
             }| LiveEvent::Cancelled {
                t,
                loco,
                order,
                move_index,
                along_mm,
            },
        ));
        let sensed = self.sensors.step(now, self.dispatcher.interlocking());
        events.extend(sensed.events.iter().cloned().map(LiveEvent::Marvelmind));
        events.extend(
            sensed
                .camera_news
                .iter()
                .map(|(t, camera, message, warning)| LiveEvent::Camera {
                    t: *t,
                    camera: camera.clone(),
                    message: message.clone(),
                    warning: *warning,
                }),
        );
        if self.keep_detail {
            self.newest_fused
                .extend(sensed.fused.iter().map(|s| (s.loco, s.clone())));
            self.new_fixes.extend(
                sensed
                    .fixes
                    .iter()
                    .chain(&sensed.camera_fixes)
                    .filter_map(FixMark::of),
            );
            for detail in &sensed.camera_details {
                self.camera_details
                    .insert(detail.name.clone(), detail.clone());
            }
            self.follow_health(now, &sensed);
        }
        messages.extend(self.position_updates(&sensed));
        // Stamped as they go out, after the sensing of the exchange: the bridges' clock offset
        // (the least heartbeat delay) does not take in the exchange's own time.
        let sent_at = self.clock.now();
        for link in &self.links {
            messages.push((link.loco(), ToLoco::Heartbeat { t_ns: sent_at.t_ns }));
        }
        for (loco, message) in &messages {
            self.odometry.sent(*loco, message);
            if let Some(link) = self.links.iter().find(|l| l.loco() == *loco) {
                // A full queue means a dead link: the dispatcher sends again, the bridge brakes.
                let _ = link.send(message.clone());
            }
        }
        self.record_exchange(now, sensed, &messages, &mut events);
        if self.keep_detail {
            self.new_lines
                .extend(events.iter().map(|e| (now, e.to_string())));
        }
        events
    }

    /// Runs like [`Self::run`], showing `observer` a snapshot with the yard in full every
    /// [`SNAPSHOT_PERIOD`] and carrying out its commands (orders and their previews; an emergency
    /// stop goes to the bridges on sessions of its own, not through the controller).
    pub fn run_observed(
        &mut self,
        until: Option<Duration>,
        stop: &AtomicBool,
        log: &mut dyn FnMut(&LiveEvent),
        observer: &mut dyn Observer,
    ) -> bool {
        self.keep_detail = observer.wants_detail();
        self.sensors.want_camera_detail(self.keep_detail);
        let end = until.map(|d| Timestamp::ZERO + d);
        let mut next = self.clock.now();
        let mut next_snapshot = next;
        while end.is_none_or(|e| self.clock.now() < e) && !stop.load(Ordering::Relaxed) {
            for command in observer.commands() {
                if let Some(reply) = self.operate(command) {
                    observer.answer(reply);
                }
            }
            for event in self.exchange() {
                log(&event);
            }
            let now = self.clock.now();
            if now >= next_snapshot {
                observer.snapshot(&self.snapshot(now, end));
                next_snapshot = next_snapshot + SNAPSHOT_PERIOD;
            }
            next = next + LINK_PERIOD;
            let ahead = next - self.clock.now();
            if ahead.ns > 0 {
                std::thread::sleep(std::time::Duration::from_nanos(ahead.ns.unsigned_abs()));
            }
        }
        self.finish(log)
    }

    /// Carries out an operator's order or preview at once; other commands are not the
    /// controller's.
    pub fn operate(&mut self, command: GuiCommand) -> Option<GuiReply> {
        let now = self.clock.now();
        match command {
            GuiCommand::Preview(command) => {
                let preview = self.plan(&command).map(|order| {
                    let interlocking = self.dispatcher.interlocking();
                    let conflict = order
                        .moves
                        .first()
                        .and_then(|mv| {
                            mv.units
                                .iter()
                                .find_map(|u| interlocking.check(order.loco, u).err())
                        })
                        .map(|c| c.to_string());
                    OrderPreview {
                        loco: order.loco,
                        moves: order
                            .moves
                            .iter()
                            .map(|mv| move_preview(&self.graph, mv))
                            .collect(),
                        conflict,
                    }
                });
                Some(GuiReply::Preview { command, preview })
            }
            GuiCommand::Dispatch(command) => {
                let reply = self.take(&command, now);
                let mut events = Vec::new();
                if matches!(reply, OrderReply::Accepted { .. }) {
                    self.place_on_first_order(LocoId(command.loco), now, &mut events);
                }
                events.push(LiveEvent::Order {
                    t: now,
                    command: command.clone(),
                    reply: reply.clone(),
                });
                if self.keep_detail {
                    self.new_lines
                        .extend(events.iter().map(|e| (now, e.to_string())));
                }
                Some(GuiReply::Order { command, reply })
            }
            GuiCommand::Cancel(loco) => Some(GuiReply::Cancelled {
                loco,
                outcome: self
                    .dispatcher
                    .cancel(loco)
                    .map(|_| ())
                    .map_err(|e| e.to_string()),
            }),
            GuiCommand::Record(on) => Some(GuiReply::Recording(if on {
                self.start_recording()
            } else {
                self.stop_recording()
            })),
            GuiCommand::EmergencyStop
            | GuiCommand::Release
            | GuiCommand::Seek(_)
            | GuiCommand::Speed(_)
            | GuiCommand::Step => None,
        }
    }

    /// The controller's state at `now` with the yard in full, taking the fixes and log lines
    /// gathered since the last one.
    pub fn snapshot(&mut self, now: Timestamp, end: Option<Timestamp>) -> RuntimeSnapshot {
        let calibration = self.calibration(now);
        let mut detail = SnapshotDetail {
            calibration,
            health: self
                .health
                .as_ref()
                .map(|h| h.health(now))
                .unwrap_or_default(),
            fused: self.newest_fused.values().cloned().collect(),
            fixes: std::mem::take(&mut self.new_fixes),
            events: std::mem::take(&mut self.new_lines),
            recording: self.recorder.as_ref().and(self.recording_name.clone()),
            cameras: self.camera_details.values().cloned().collect(),
            ..SnapshotDetail::default()
        };
        self.controller_detail(now, &mut detail);
        RuntimeSnapshot {
            t: now,
            end: end.unwrap_or(now),
            moves_total: 0,
            moves_completed: self.dispatcher.stops().len(),
            truth: Vec::new(),
            bridges: self.statuses.values().cloned().collect(),
            detail: Some(Arc::new(detail)),
        }
    }

    /// Answers a request on its connection, places the locomotive if it was accepted, logs it.
    fn answer(
        &mut self,
        connection: u64,
        command: OrderCommand,
        reply: OrderReply,
        now: Timestamp,
        events: &mut Vec<LiveEvent>,
    ) {
        self.control.respond(connection, &reply);
        if matches!(reply, OrderReply::Accepted { .. }) {
            self.place_on_first_order(LocoId(command.loco), now, events);
        }
        events.push(LiveEvent::Order {
            t: now,
            command,
            reply,
        });
    }

    /// Why `loco`'s link is down at `now`, or `None` when it is up.
    fn link_down(&self, loco: LocoId, now: Timestamp) -> Option<String> {
        let health = self.link_health.get(&loco).cloned().unwrap_or_default();
        health.down_reason(loco, now)
    }

    /// Takes an exchange's sensing into the systems' health (Marvelmind, with the system, and
    /// fused): fixes, latencies (a Marvelmind fix's from capture to the first tick that included
    /// it, a fused state's age), the refusals so far.
    fn follow_health(&mut self, now: Timestamp, sensed: &SensorStep) {
        let marvelmind = self.lab.marvelmind.is_some();
        let cameras = self.sensors.has_cameras();
        let health = self.health.get_or_insert_with(|| {
            let mut systems = vec![PositioningSystem::Fused];
            if marvelmind {
                systems.push(PositioningSystem::Marvelmind);
            }
            if cameras {
                systems.push(PositioningSystem::Camera);
            }
            HealthMonitor::new(now, &systems)
        });
        health.fixes(
            PositioningSystem::Camera,
            sensed.camera_fixes.iter().map(|m| m.t_capture),
        );
        health.latencies(
            PositioningSystem::Camera,
            sensed
                .camera_latencies
                .iter()
                .map(|&(c, o)| (Timestamp::from_ns(c), Timestamp::from_ns(o))),
        );
        let at = Timestamp::from_ns;
        health.fixes(
            PositioningSystem::Marvelmind,
            sensed.fixes.iter().map(|m| m.t_capture),
        );
        health.latencies(
            PositioningSystem::Marvelmind,
            sensed
                .marvelmind_latencies
                .iter()
                .map(|&(c, o)| (at(c), at(o))),
        );
        health.fixes(PositioningSystem::Fused, sensed.fused.iter().map(|s| s.t));
        health.latencies(
            PositioningSystem::Fused,
            sensed.fused.iter().map(|s| (s.t_newest, s.t)),
        );
        let (prefilter, counts) = self.sensors.refusals();
        health.refusals(prefilter, &counts);
    }

    /// The controller's side of `detail` at `now`: the switches, locks, locomotives (order,
    /// authority, link) and wagons.
    fn controller_detail(&self, now: Timestamp, detail: &mut SnapshotDetail) {
        let view = ControllerView {
            graph: &self.graph,
            dispatcher: &self.dispatcher,
            wagons: &[],
        };
        view.detail(
            self.lab.locos.iter().map(|l| {
                let health = self.link_health.get(&l.id);
                ControlledLoco {
                    loco: l.id,
                    name: &l.name,
                    length_mm: l.length_mm,
                    status: self.statuses.get(&l.id),
                    link: match health {
                        None => LinkState::Connecting,
                        Some(h) if h.down_reason(l.id, now).is_none() => LinkState::Up,
                        Some(h) if h.last_heard.is_none() => LinkState::Connecting,
                        Some(_) => LinkState::Down,
                    },
                    round_trip: health.and_then(|h| h.round_trips.median()),
                    longest_silence: health
                        .and_then(|h| h.last_heard)
                        .map_or(Duration::ZERO, |heard| now - heard),
                }
            }),
            detail,
        );
    }

    /// Reads every link's news: connections, statuses (kept, and recorded), refusals.
    fn read_links(&mut self, events: &mut Vec<LiveEvent>) {
        for link in &self.links {
            let loco = link.loco();
            let health = self.link_health.entry(loco).or_default();
            while let Some(event) = link.try_event() {
                health.round_trips.observe(&event);
                match event {
                    LinkEvent::Sent { .. } => {}
                    LinkEvent::Connected { t, .. } => {
                        health.is_up = true;
                        health.last_heard = Some(t);
                        events.push(LiveEvent::Connected { t, loco });
                    }
                    LinkEvent::Disconnected { t, reason, .. } => {
                        health.is_up = false;
                        health.last_failure = Some(reason.clone());
                        events.push(LiveEvent::Disconnected { t, loco, reason });
                    }
                    LinkEvent::Message { t, envelope } => {
                        health.last_heard = Some(t);
                        record(&mut self.recorder, t, events, |r| {
                            r.from_loco(t, loco, &envelope.message)
                        });
                        match envelope.message {
                            FromLoco::Status(status) => {
                                let m = self.odometry.received_on_bridge_clock(loco, &status, t);
                                record(&mut self.recorder, t, events, |r| {
                                    r.measurement(topic::ODOMETRY, &m)
                                });
                                self.sensors.measurement(m);
                                self.statuses.insert(loco, status);
                            }
                            FromLoco::Refused { reason, .. } => events.push(LiveEvent::Refused {
                                t,
                                loco,
                                reason: reason.to_string(),
                            }),
                            FromLoco::Ack { .. } => {}
                        }
                    }
                }
            }
        }
    }

    /// Places `loco` in fusion where its just accepted order starts, if this is its first.
    fn place_on_first_order(&mut self, loco: LocoId, now: Timestamp, events: &mut Vec<LiveEvent>) {
        if self.placed.contains(&loco) {
            return;
        }
        let Some((_, _, first)) = self.dispatcher.current_move(loco) else {
            return;
        };
        let (pos, facing) = move_start(&self.graph, first);
        self.sensors.place(loco, now, pos, facing);
        self.placed.insert(loco);
        record(&mut self.recorder, now, events, |r| {
            r.placements(now, &[(loco, pos, facing)])
        });
        events.push(LiveEvent::Placed {
            t: now,
            loco,
            edge: self.graph.edge(pos.edge).name.clone(),
            s_mm: pos.s_mm,
            facing,
        });
    }

    /// The newest fused state of each locomotive, placed on the move its bridge runs, if it holds
    /// a measurement younger than [`MAX_SENT_STATE_AGE`].
    fn position_updates(&self, sensed: &SensorStep) -> Vec<(LocoId, ToLoco)> {
        let mut updates = Vec::new();
        for (loco, state) in sensed.newest() {
            if state.t - state.t_newest > MAX_SENT_STATE_AGE {
                continue;
            }
            let (Some((order, move_index, planned)), Some(status)) =
                (self.dispatcher.current_move(loco), self.statuses.get(&loco))
            else {
                continue;
            };
            let fix = PositionFix::fused(state);
            if let Some(update) =
                position_update(&self.graph, &fix, order, move_index, planned, status)
            {
                updates.push((loco, ToLoco::Position(update)));
            }
        }
        updates
    }

    /// Records what the sensors produced, the messages sent and the exchange's events.
    fn record_exchange(
        &mut self,
        now: Timestamp,
        sensed: SensorStep,
        messages: &[(LocoId, ToLoco)],
        events: &mut Vec<LiveEvent>,
    ) {
        if self.recorder.is_none() {
            return;
        }
        let mut held = SnapshotDetail::default();
        self.controller_detail(now, &mut held);
        let occupancy = Occupancy::of(&self.graph, &held);
        let occupancy = (self.recorded_occupancy.as_ref() != Some(&occupancy)).then(|| {
            self.recorded_occupancy = Some(occupancy.clone());
            occupancy
        });
        let step = RunStep {
            occupancy,
            marvelmind_bytes: sensed.chunks,
            marvelmind_fixes: sensed.fixes,
            camera_fixes: sensed.camera_fixes,
            frames: sensed.frames,
            link: messages
                .iter()
                .map(|(loco, message)| LinkMessage::Sent {
                    t: now,
                    loco: *loco,
                    message: message.clone(),
                })
                .collect(),
            switches: sensed.switches,
            fusion_clock: Some(FusionClock::AdvancedTo {
                t: LiveSensors::advanced_to(now),
            }),
            fused: sensed.fused,
            events: events.clone(),
            ..RunStep::default()
        };
        record(&mut self.recorder, now, events, |r| {
            r.step(now, &step)?;
            r.flush_if_due(now)
        });
        self.split_if_due(now, events);
    }

    /// The file the run last recorded to: the recording's latest part when it was split.
    pub fn recording_path(&self) -> Option<&std::path::Path> {
        self.recording_path.as_deref()
    }

    /// Finishes a recording that has grown to lab.toml's `[recording] split_mb` and goes on in its
    /// next part (see [`next_part`]), begun as the window's Record begins one. Without the lab's
    /// files ([`Self::lab_files`]) a recording is not split.
    fn split_if_due(&mut self, now: Timestamp, events: &mut Vec<LiveEvent>) {
        let (Some(limit), Some(recorder), Some(source)) = (
            self.lab.recording_split_bytes,
            self.recorder.as_ref(),
            self.lab_source.as_ref(),
        ) else {
            return;
        };
        for done in self.finishing.extract_if(.., |f| f.is_finished()) {
            if let Ok(Err(reason)) = done.join() {
                events.push(LiveEvent::RecordingFailed { t: now, reason });
            }
        }
        if self.split_texts.is_none() {
            match source.recording_texts() {
                Ok(texts) => self.split_texts = Some(texts),
                Err(e) => {
                    events.push(LiveEvent::RecordingFailed {
                        t: now,
                        reason: format!("the recording cannot be split: {}", crate::error_line(&e)),
                    });
                    self.lab.recording_split_bytes = None;
                    return;
                }
            }
        }
        let bytes = recorder.flushed_bytes();
        if bytes < limit {
            return;
        }
        let next = next_part(recorder.path());
        let Some(finished) = self.recorder.take() else {
            return;
        };
        let finished_name = finished.file_name().to_owned();
        // Its summary written off the loop: the controller goes on at once.
        let name = finished_name.clone();
        let finisher = std::thread::Builder::new()
            .name("recording part".to_owned())
            .spawn(move || finished.finish().map_err(|e| format!("{name}: {e}")));
        match finisher {
            Ok(handle) => self.finishing.push(handle),
            Err(e) => events.push(LiveEvent::RecordingFailed {
                t: now,
                reason: format!("{finished_name}: cannot finish it: {e}"),
            }),
        }
        let Some(texts) = self.split_texts.clone() else {
            return;
        };
        match self.record_from_now(&next, &texts) {
            Ok(()) => events.push(LiveEvent::RecordingSplit {
                t: now,
                finished: finished_name,
                bytes,
                next: next.display().to_string(),
            }),
            Err(e) => events.push(LiveEvent::RecordingFailed {
                t: now,
                reason: format!("{}: {e}", next.display()),
            }),
        }
    }

    /// Plans one request on the lab's plan, or says why it cannot be taken whatever its link.
    fn plan(&self, command: &OrderCommand) -> Result<PlannedOrder, String> {
        let Some(loco) = self.lab.locos.iter().find(|l| l.id.0 == command.loco) else {
            return Err(format!("loco {} is not in the lab set-up", command.loco));
        };
        if !self.links.iter().any(|l| l.loco() == loco.id) {
            return Err(format!("{} has no link in the lab set-up", loco.id));
        }
        if !(command.speed_mm_per_s.is_finite() && command.speed_mm_per_s > 0.0) {
            return Err(format!("{} mm/s is not a speed", command.speed_mm_per_s));
        }
        let request = OrderRequest {
            loco: loco.id,
            loco_length_mm: loco.length_mm,
            coupled_length_mm: 0.0,
            from: Origin::Place(command.from.clone()),
            to: command.to.clone(),
            couple: command.couple,
            speed_mm_per_s: command.speed_mm_per_s.min(loco.max_speed_mm_per_s),
            dwell: Duration::ZERO,
        };
        plan_order(&self.graph, &request, &[], &PlanConfig::default()).map_err(|e| e.to_string())
    }

    /// Plans and dispatches one request, refused when its locomotive's link is down.
    fn take(&mut self, command: &OrderCommand, now: Timestamp) -> OrderReply {
        let refused = |reason: String| OrderReply::Refused { reason };
        let order = match self.plan(command) {
            Ok(order) => order,
            Err(reason) => return refused(reason),
        };
        if let Some(reason) = self.link_down(LocoId(command.loco), now) {
            return refused(reason);
        }
        let moves = order.moves.len();
        match self.dispatcher.request(order) {
            Ok(id) => OrderReply::Accepted { order: id, moves },
            Err(e) => refused(e.to_string()),
        }
    }
}

/// The next free part beside a recording: `live-001.mcap` → `live-001-part2.mcap`,
/// `live-001-part2.mcap` → `live-001-part3.mcap` (a part already there is skipped).
pub fn next_part(path: &std::path::Path) -> std::path::PathBuf {
    let stem = path
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("recording");
    let (base, part) = match stem.rsplit_once("-part") {
        Some((base, n)) if n.parse::<u32>().is_ok() => (base, n.parse::<u32>().unwrap_or(1)),
        _ => (stem, 1),
    };
    let extension = path.extension().and_then(|e| e.to_str()).unwrap_or("mcap");
    (part + 1..)
        .map(|n| path.with_file_name(format!("{base}-part{n}.{extension}")))
        .find(|candidate| candidate.symlink_metadata().is_err())
        .unwrap_or_else(|| path.with_extension("next.mcap"))
}

/// Where a move starts and which way the locomotive's front faces there.
fn move_start(graph: &TrackGraph, planned: &PlannedMove) -> (TrackPos, Direction) {
    let start = planned.route.pos_at(graph, 0.0);
    let facing = match planned.heading {
        Heading::FrontFirst => start.direction,
        Heading::RearFirst => start.direction.reversed(),
    };
    (start.pos, facing)
}

/// Writes with `recorder`, if there is one; a failure is reported once in `events` and the
/// recording dropped (what was written stays readable up to the failure).
fn record(
    recorder: &mut Option<RunRecorder>,
    t: Timestamp,
    events: &mut Vec<LiveEvent>,
    write: impl FnOnce(&mut RunRecorder) -> Result<(), RecordingError>,
) {
    let Some(r) = recorder.as_mut() else {
        return;
    };
    if let Err(e) = write(r) {
        *recorder = None;
        events.push(LiveEvent::RecordingFailed {
            t,
            reason: e.to_string(),
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at_s(s: i64) -> Timestamp {
        Timestamp::ZERO + Duration::from_ms(s * 1000)
    }

    #[test]
    fn a_recordings_next_part_is_numbered_beside_it() {
        let dir = std::env::temp_dir().join(format!("yardmaster-parts-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let first = dir.join("live-001.mcap");
        assert_eq!(next_part(&first), dir.join("live-001-part2.mcap"));
        assert_eq!(
            next_part(&dir.join("live-001-part2.mcap")),
            dir.join("live-001-part3.mcap")
        );
        std::fs::write(dir.join("live-001-part2.mcap"), b"").unwrap();
        assert_eq!(next_part(&first), dir.join("live-001-part3.mcap"));
        assert_eq!(
            next_part(&dir.join("run-partial.mcap")),
            dir.join("run-partial-part2.mcap")
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_link_is_down_until_a_session_is_up_and_heard_and_the_refusal_says_how() {
        let loco = LocoId(2);
        let mut health = LinkHealth::default();
        assert_eq!(
            health.down_reason(loco, at_s(1)).as_deref(),
            Some("loco 2's link is down (never connected)")
        );
        health.last_failure = Some("link I/O failed: Connection refused (os error 111)".into());
        assert_eq!(
            health.down_reason(loco, at_s(1)).as_deref(),
            Some(
                "loco 2's link is down (never connected; link I/O failed: Connection refused \
                 (os error 111))"
            )
        );
        health.is_up = true;
        health.last_heard = Some(at_s(2));
        assert_eq!(health.down_reason(loco, at_s(2)), None);
        assert_eq!(health.down_reason(loco, at_s(2) + LINK_SILENCE), None);
        assert_eq!(
            health.down_reason(loco, at_s(5)).as_deref(),
            Some("loco 2's link is down (last heard 3.0 s ago: the session is silent)")
        );
        health.is_up = false;
        health.last_failure = Some("the peer closed the connection".into());
        assert_eq!(
            health.down_reason(loco, at_s(6)).as_deref(),
            Some("loco 2's link is down (last heard 4.0 s ago; the peer closed the connection)")
        );
    }
}
