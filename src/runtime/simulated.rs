//! The simulated run: the simulated yard stepped by the virtual clock, faster than real time unless
//! asked to keep pace with the wall clock.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use super::camera::{CameraOptions, CameraRun, CameraSetupError};
use super::closed_loop::{
    BridgeRefusal, ClosedLoop, ClosedLoopError, LinkCut, OrderRefusal, SimLinks,
};
use super::control::{GuiCommand, GuiReply, RecordingChange};
use super::health::HealthMonitor;
use super::recording::{
    Occupancy, RECORDED_FROM_NS, RecordOptions, RunRecorder, RunSources, RunStep,
};
use super::snapshot::{CalibrationAge, CalibrationFile, FixMark, SnapshotDetail};
use super::{Observer, RuntimeSnapshot, SNAPSHOT_PERIOD, SetupStep};
use crate::fusion::run::FusionRun;
use crate::fusion::{FusedState, FusionConfig};
use crate::io::files::Overwrite;
use crate::io::lab_files::{RecordingKind, next_recording};
use crate::io::recording::RecordingError;
use crate::measure::{LocoId, SensorSystem};
use crate::plan::TrackGraph;
use crate::sim::marvelmind_lab::{MarvelmindSetupError, SimMarvelmind};
use crate::sim::{ResolvedScenario, TruthSample, World, YardEvent};
use crate::stats::fused::{FusedFigures, fused_report};
use crate::stats::report::{RefusalReport, RunEnd, RunReport, SimulatedRun};
use crate::stats::sensor::{Judged, marvelmind_report};
use crate::stats::series::journeys;
use crate::stats::{PositioningSystem, metrics};
use crate::time::{Clock, Duration, MonotonicClock, Timestamp, VirtualClock};

/// How often a recording takes the systems' health.
pub const HEALTH_RECORD_PERIOD: Duration = Duration::from_ms(1000);

/// A run that has not finished after this long is stopped (unless a duration is given).
pub const MAX_SIM_DURATION_S: f64 = 3600.0;

#[derive(Clone, Debug)]
pub struct SimRunOptions {
    pub seed: u64,
    /// Stop after this much simulated time even if moves remain.
    pub duration_s: Option<f64>,
    /// Keep pace with the wall clock.
    pub realtime: bool,
    /// Full-scale factor for the report.
    pub scale: f64,
    /// Name the report gives the scenario.
    pub scenario_name: String,
    /// Emulate the Marvelmind system and read it through the live pipeline.
    pub marvelmind: bool,
    /// Render the ceiling cameras' frames and read them through the camera pipeline.
    pub camera: Option<CameraOptions>,
    /// Cut a locomotive's link at an instant (a fault injected for tests).
    pub link_cut: Option<LinkCut>,
    /// The fusion filter's settings (the switch prior can be turned off here).
    pub fusion: FusionConfig,
    /// Record the run to an MCAP file.
    pub record: Option<RecordOptions>,
    /// Set (by a signal handler) to end the run early; the recording is finished properly.
    pub stop: Option<Arc<AtomicBool>>,
    /// An operator gives orders (the GUI): the run goes on when the scenario's moves are done or
    /// the yard stands still, until `stop` or the duration.
    pub operated: bool,
    /// Where the operator's recordings go ([`GuiCommand::Record`]); without it the run records
    /// only from its start (`record`).
    pub recordings: Option<RecordingPlace>,
}

/// Where a simulated yard's recordings begun from the window go: the next
/// `recordings/sim-NNN.mcap` in `folder`, with the run's sources attached.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordingPlace {
    pub folder: PathBuf,
    pub sources: RunSources,
}

/// Why a simulated run could not start.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("Marvelmind: {0}")]
    Marvelmind(#[from] MarvelmindSetupError),
    #[error("cameras: {0}")]
    Camera(#[from] CameraSetupError),
    #[error(transparent)]
    Link(#[from] ClosedLoopError),
    #[error("recording: {0}")]
    Recording(#[from] RecordingError),
}

/// What a simulated run produced.
#[derive(Clone, Debug)]
pub struct SimRun {
    pub report: RunReport,
    /// Ground truth, per control period per locomotive, in time order.
    pub truth: Vec<TruthSample>,
    pub events: Vec<YardEvent>,
    /// Messages the bridges refused.
    pub bridge_refusals: Vec<BridgeRefusal>,
    /// Orders the dispatcher refused (and asked for again later).
    pub order_refusals: Vec<OrderRefusal>,
    /// The camera pipelines' measurements (each camera's sensor id), in frame order.
    pub camera_measurements: Vec<crate::measure::Measurement>,
    /// Every fused state (100 Hz per locomotive), in time order.
    pub fused: Vec<FusedState>,
    /// The fusion's own figures: share on the true edge, counts.
    pub fused_figures: FusedFigures,
}

/// Runs `scenario` on `graph` to its end (or to the duration limit).
pub fn run_simulated(
    graph: Arc<TrackGraph>,
    scenario: &ResolvedScenario,
    world: &World,
    options: &SimRunOptions,
    observer: &mut dyn Observer,
) -> Result<SimRun, RunError> {
    let wall = MonotonicClock::start();
    let clock = VirtualClock::new(Timestamp::ZERO);
    let moves_total: usize = scenario.locos.iter().map(|l| l.moves.len()).sum();
    let limit_s = options
        .duration_s
        .or(scenario.duration_s)
        .unwrap_or(MAX_SIM_DURATION_S);
    let end = Timestamp::from_secs_f64(limit_s);
    // A run that keeps pace with the clock puts the links through real sockets; one that runs
    // ahead of it keeps them in memory, so that it is reproducible bit for bit.
    let links = if options.realtime {
        SimLinks::TcpLoopback
    } else {
        SimLinks::Memory
    };
    let mut sim = ClosedLoop::with_links(
        Arc::clone(&graph),
        scenario,
        options.seed,
        options.link_cut,
        links,
    )?;
    let mut truth = Vec::new();
    let mut events = Vec::new();
    let mut marvelmind = if options.marvelmind {
        Some(SimMarvelmind::new(
            &graph,
            scenario,
            world,
            sim.truth_now(),
            options.seed,
        )?)
    } else {
        None
    };
    let mut camera = match &options.camera {
        Some(camera_options) => {
            observer.setup(&SetupStep {
                what: "preparing the cameras",
                done: 0,
                total: 1,
            });
            let mut camera = CameraRun::new(&graph, scenario, world, camera_options, options.seed)?;
            // Before the training: with every frame kept, the training frames are recorded too.
            if let Some(record) = &options.record {
                camera.keep_frames(record.frames_every);
            }
            camera.keep_previews(observer.wants_detail());
            camera.train(&mut |done, total| {
                observer.setup(&SetupStep {
                    what: "training the cameras' backgrounds on the empty yard",
                    done,
                    total,
                });
            });
            Some(camera)
        }
        None => None,
    };
    let mut fusion = FusionRun::new(
        Arc::clone(&graph),
        options.fusion,
        clock.now(),
        &sim.controller().placements(),
    );
    let mut recorder = match &options.record {
        Some(record) => {
            let mut recorder = RunRecorder::create(
                record,
                Arc::clone(&graph),
                run_settings(
                    options,
                    scenario,
                    world,
                    camera.as_ref(),
                    record.frames_every,
                ),
                &options.fusion,
            )?;
            recorder.placements(clock.now(), &sim.controller().placements())?;
            sim.controller_mut().log_links();
            Some(recorder)
        }
        None => None,
    };
    let stopped = || {
        options
            .stop
            .as_ref()
            .is_some_and(|stop| stop.load(Ordering::Relaxed))
    };
    let mut moves_completed = 0;
    let mut stalled = None;
    let wants_detail = observer.wants_detail();
    let mut latest_fused: BTreeMap<LocoId, FusedState> = BTreeMap::new();
    let mut health = HealthMonitor::new(clock.now(), &health_systems(options, camera.as_ref()));
    let finished = |sim: &ClosedLoop| !options.operated && sim.is_finished();
    // What holds the track as last recorded (recorded again when it changes).
    let mut recorded_occupancy: Option<Occupancy> = None;
    // The health is followed for a window, and for any recording (the window's may begin at any
    // time, so a window's run follows it from the start).
    let monitor_health = wants_detail || options.record.is_some() || options.recordings.is_some();
    let mut next_health_record = Timestamp::ZERO;
    while clock.now() < end && !finished(&sim) && !stopped() && stalled.is_none() {
        let next = (clock.now() + SNAPSHOT_PERIOD).min(end);
        if options.realtime {
            pace(&wall, next);
        }
        for command in observer.commands() {
            match command {
                GuiCommand::Record(on) => {
                    let change = if on {
                        let start = RecordingStart {
                            options,
                            scenario,
                            world,
                            camera: camera.as_ref(),
                            fusion: &fusion,
                        };
                        // The new file gets what holds the track, and the health, at its first
                        // step.
                        recorded_occupancy = None;
                        next_health_record = Timestamp::ZERO;
                        start.begin(&graph, &mut recorder, &mut sim)
                    } else {
                        stop_recording(&mut recorder)
                    };
                    observer.answer(GuiReply::Recording(change));
                }
                command => sim.controller_mut().command(command),
            }
        }
        let first_new = truth.len();
        let new_events = sim.advance_to(next, &mut truth);
        for reply in sim.controller_mut().take_replies() {
            observer.answer(reply);
        }
        let mut step = RunStep::default();
        if let Some(m) = marvelmind.as_mut() {
            step.marvelmind_fixes = m.step(&truth[first_new..], next);
            step.marvelmind_bytes = m.take_chunks();
        }
        if let Some(c) = camera.as_mut() {
            step.camera_fixes = c.step(&truth[first_new..], next, &wall);
            step.frames = c.take_frames();
        }
        step.link = sim.controller_mut().take_link_log();
        step.odometry = sim.controller_mut().take_odometry();
        // The inputs go to fusion in the order the recording holds them, which a replay repeats.
        for m in step.measurements() {
            fusion.measurement(*m);
        }
        step.switches = fusion.observe_switches(next, sim.controller().dispatcher().interlocking());
        // The tick at `next` waits for the next step: an exchange at exactly `next` is reported
        // there, and a tick runs only once everything known by its time is in.
        step.fused = fusion.advance_to(next - Duration::from_ns(1)).to_vec();
        // The newest state of each locomotive goes to its bridge at the next exchange.
        let mut newest: BTreeMap<LocoId, FusedState> = BTreeMap::new();
        for state in &step.fused {
            newest.insert(state.loco, state.clone());
        }
        step.events = new_events;
        // The systems' health, for the window and (once a second) the recording.
        if monitor_health {
            health.step(&step, &fusion);
            health.refusals(
                marvelmind.as_ref().map(SimMarvelmind::rejections),
                &fusion.counts(),
            );
        }
        // The controller's side of the step's snapshot (switches, locks, locomotives, wagons),
        // made once for the window and for the recording's occupancy.
        let controlled = (wants_detail || recorder.is_some()).then(|| {
            let mut controlled = SnapshotDetail::default();
            sim.controller().detail(next, &mut controlled);
            controlled
        });
        if let Some(r) = recorder.as_mut() {
            step.truth = truth[first_new..].to_vec();
            if next >= next_health_record {
                step.health = Some(health.health(next));
                next_health_record = next + HEALTH_RECORD_PERIOD;
            }
            if let Some(controlled) = &controlled {
                let occupancy = Occupancy::of(&graph, controlled);
                if recorded_occupancy.as_ref() != Some(&occupancy) {
                    step.occupancy = Some(occupancy.clone());
                    recorded_occupancy = Some(occupancy);
                }
            }
            // By the run's own clock: a recording holds nothing measured on the wall clock, so the
            // same seed and flags give the same bytes.
            let written = r.step(next, &step).and_then(|()| r.flush_if_due(next));
            if let Err(e) = written {
                if options.record.is_some() {
                    return Err(e.into());
                }
                // One begun from the window: the run goes on without it, and the window says so.
                let file = r.file_name().to_owned();
                recorder = None;
                observer.answer(GuiReply::Recording(Err(format!(
                    "the recording {file} stopped: {e}"
                ))));
            }
        }
        let detail = wants_detail.then(|| {
            let mut detail = SnapshotDetail {
                fixes: step.measurements().filter_map(FixMark::of).collect(),
                events: step.events.iter().map(|e| (e.t(), e.to_string())).collect(),
                recording: recorder.as_ref().map(|r| r.file_name().to_owned()),
                calibration: builtin_calibration(options),
                ..controlled.unwrap_or_default()
            };
            latest_fused.extend(newest.iter().map(|(l, s)| (*l, s.clone())));
            detail.fused = latest_fused.values().cloned().collect();
            if let Some(c) = &camera {
                detail.cameras = c.previews();
            }
            detail.health = health.health(next);
            Arc::new(detail)
        });
        let new_events = step.events;
        for state in newest.values() {
            sim.observe_fused(state);
        }
        clock.advance_to(next);
        for event in &new_events {
            if matches!(event, YardEvent::Stopped(_)) {
                moves_completed += 1;
            }
            observer.event(event);
        }
        events.extend(new_events);
        observer.snapshot(&RuntimeSnapshot {
            t: clock.now(),
            end,
            moves_total,
            moves_completed,
            truth: sim.truth_now(),
            bridges: sim.controller().statuses(),
            detail,
        });
        if !options.operated {
            stalled = sim.stalled();
        }
    }
    let stuck = events.iter().any(|e| matches!(e, YardEvent::Stuck { .. }));
    let ended_by = if stalled.is_some() || (sim.is_finished() && stuck) {
        RunEnd::Stuck
    } else if sim.is_finished() {
        RunEnd::Finished
    } else if stopped() {
        RunEnd::Signal
    } else if options.duration_s.or(scenario.duration_s).is_some() {
        RunEnd::Duration
    } else {
        RunEnd::TimeLimit
    };
    if let Some(r) = recorder {
        if options.record.is_some() {
            r.finish()?;
        } else {
            // One begun from the window: the window hears how it ended, the run's report stands.
            observer.answer(GuiReply::Recording(stop_recording(&mut Some(r))));
        }
    }
    let final_truth = sim.truth_now();
    let mut report = RunReport::of_simulated_run(&SimulatedRun {
        seed: options.seed,
        scenario_name: &options.scenario_name,
        scenario,
        layout: graph.name(),
        scale: options.scale,
        truth: &truth,
        final_truth: &final_truth,
        events: &events,
        end: sim.now(),
        ended_by,
        wall_s: wall.now().as_secs_f64(),
    });
    let order_refusals = sim
        .controller()
        .order_refusals()
        .iter()
        .map(|r| RefusalReport {
            t_s: r.t.as_secs_f64(),
            loco: r.loco.0,
            by: "dispatcher".to_owned(),
            reason: r.reason.clone(),
        })
        .chain(
            sim.controller()
                .bridge_refusals()
                .iter()
                .map(|r| RefusalReport {
                    t_s: r.t.as_secs_f64(),
                    loco: r.loco.0,
                    by: "bridge".to_owned(),
                    reason: r.reason.to_string(),
                }),
        );
    let waited = stalled
        .into_iter()
        .flatten()
        .map(|(loco, reason)| RefusalReport {
            t_s: sim.now().as_secs_f64(),
            loco: loco.0,
            by: "controller".to_owned(),
            reason: format!("the yard stood still with moves left: {reason}"),
        });
    report.refusals.extend(order_refusals.chain(waited));
    report.refusals.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    let journeys = journeys(&events);
    let locos: Vec<LocoId> = scenario.locos.iter().map(|l| l.spec.id).collect();
    let judged = Judged::new(&graph, &truth, &locos, &journeys, sim.now());
    if let Some(m) = &marvelmind {
        let mut system = marvelmind_report(&judged, m.fixes(), m.rejections());
        system.latency_ms =
            metrics::latency_ms(fusion.latency_pairs(SensorSystem::Marvelmind)).percentiles;
        report.systems.insert(PositioningSystem::Marvelmind, system);
    }
    if let Some(c) = &camera {
        for (name, mut system) in c.reports(&judged) {
            // Only the per-camera fixes feed fusion; the panorama's are judged on their own.
            if name == PositioningSystem::Camera && c.feeds_fusion() {
                system.latency_ms =
                    metrics::latency_ms(fusion.latency_pairs(SensorSystem::Camera)).percentiles;
            }
            report.systems.insert(name, system);
        }
        for (name, per_frame_ns) in c.processing_ns() {
            report.wall.add_camera_processing(name, per_frame_ns);
        }
    }
    let (fused, fused_figures) = fused_report(
        fusion.outputs(),
        fusion.counts(),
        &graph,
        &truth,
        &locos,
        &journeys,
        sim.now(),
    );
    report.systems.insert(PositioningSystem::Fused, fused);
    Ok(SimRun {
        report,
        truth,
        events,
        bridge_refusals: sim.controller().bridge_refusals().to_vec(),
        order_refusals: sim.controller().order_refusals().to_vec(),
        camera_measurements: camera
            .as_ref()
            .map_or_else(Vec::new, |c| c.measurements().to_vec()),
        fused: fusion.outputs().to_vec(),
        fused_figures,
    })
}

/// The run's settings, for the recording's metadata.
fn run_settings(
    options: &SimRunOptions,
    scenario: &ResolvedScenario,
    world: &World,
    camera: Option<&CameraRun>,
    frames_every: u32,
) -> BTreeMap<String, String> {
    let mut settings: BTreeMap<String, String> = [
        (
            "marvelmind_family",
            world.marvelmind.emulator.family.name().to_owned(),
        ),
        ("seed", options.seed.to_string()),
        ("scenario", options.scenario_name.clone()),
        ("marvelmind", options.marvelmind.to_string()),
        ("camera", options.camera.is_some().to_string()),
        ("locos", scenario.locos.len().to_string()),
        ("frames_every", frames_every.to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_owned(), v))
    .collect();
    if let (Some(c), Some(camera_options)) = (camera, &options.camera) {
        settings.extend(super::recording::camera_settings(
            camera_options,
            c.period(),
        ));
    }
    settings
}

/// What a recording begun from the window takes from the run.
struct RecordingStart<'a> {
    options: &'a SimRunOptions,
    scenario: &'a ResolvedScenario,
    world: &'a World,
    camera: Option<&'a CameraRun>,
    fusion: &'a FusionRun,
}

impl RecordingStart<'_> {
    /// Starts `recorder` on the next numbered file of the run's place for recordings: the run's
    /// sources and settings (no frames: the cameras' backgrounds trained before it began, so its
    /// camera fixes replay as recorded), [`RECORDED_FROM_NS`] at fusion's last tick, and each
    /// locomotive placed there where fusion had it; from then on every step, as `run --record`
    /// records it.
    fn begin(
        &self,
        graph: &Arc<TrackGraph>,
        recorder: &mut Option<RunRecorder>,
        sim: &mut ClosedLoop,
    ) -> Result<RecordingChange, String> {
        if let Some(r) = recorder {
            return Err(format!("already recording to {}", r.file_name()));
        }
        let Some(place) = &self.options.recordings else {
            return Err("this run records only from its start (run --record)".to_owned());
        };
        let path = next_recording(&place.folder, RecordingKind::Simulated)
            .map_err(|e| crate::error_line(&e))?;
        let from = self.fusion.last_tick();
        let mut settings = run_settings(self.options, self.scenario, self.world, self.camera, 0);
        settings.insert(RECORDED_FROM_NS.to_owned(), from.t_ns.to_string());
        let record = RecordOptions {
            path,
            overwrite: Overwrite::Refuse,
            sources: place.sources.clone(),
            frames_every: 0,
        };
        let mut started =
            RunRecorder::create(&record, Arc::clone(graph), settings, &self.options.fusion)
                .map_err(|e| crate::error_line(&e))?;
        if let Err(e) = started.placements(from, &self.fusion.placements_now()) {
            // The file is this recorder's own, just made: not left half-written.
            drop(started);
            let _ = std::fs::remove_file(&record.path);
            return Err(crate::error_line(&e));
        }
        sim.controller_mut().log_links();
        let file = started.file_name().to_owned();
        *recorder = Some(started);
        Ok(RecordingChange::Started { file })
    }
}

/// The simulated yard's calibration files, built into the program: the Marvelmind registration
/// (with the system), the cameras' calibration (with the cameras).
fn builtin_calibration(options: &SimRunOptions) -> Vec<CalibrationFile> {
    let registration = options
        .marvelmind
        .then(|| "marvelmind registration".to_owned());
    let cameras = options
        .camera
        .iter()
        .flat_map(|_| super::calibration::SIM_CALIBRATION_FILES)
        .map(|(name, _)| format!("calibration/{name}"));
    registration
        .into_iter()
        .chain(cameras)
        .map(|name| CalibrationFile {
            name,
            age: CalibrationAge::BuiltIn,
        })
        .collect()
}

/// Finishes the recording, if there is one.
fn stop_recording(recorder: &mut Option<RunRecorder>) -> Result<RecordingChange, String> {
    let Some(r) = recorder.take() else {
        return Err("not recording".to_owned());
    };
    let file = r.file_name().to_owned();
    r.finish()
        .map(|()| RecordingChange::Finished { file: file.clone() })
        .map_err(|e| format!("{file}: {}", crate::error_line(&e)))
}

/// The positioning systems the run's health shows: the sensors that feed fusion, and fusion.
fn health_systems(options: &SimRunOptions, camera: Option<&CameraRun>) -> Vec<PositioningSystem> {
    let mut systems = vec![PositioningSystem::Fused];
    if options.marvelmind {
        systems.push(PositioningSystem::Marvelmind);
    }
    if camera.is_some_and(CameraRun::feeds_fusion) {
        systems.push(PositioningSystem::Camera);
    }
    systems
}

/// Sleeps until the wall clock reaches `t`.
fn pace(wall: &MonotonicClock, t: Timestamp) {
    let ahead = t - wall.now();
    if ahead.ns > 0 {
        std::thread::sleep(std::time::Duration::from_nanos(ahead.ns.unsigned_abs()));
    }
}
