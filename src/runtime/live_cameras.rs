//! The ceiling cameras of the live run (`run --lab` with `[[camera]]` sections): per camera a
//! capture thread (`io::camera`'s [`CameraCapture`]: a V4L2 webcam or a frame stream, reopened
//! with back-off when it is missing, busy, in the wrong format, stalls or is unplugged) and a
//! pipeline thread that decodes each frame and runs the calibrated detection on it — the same
//! pipeline the simulated run uses, built from the lab's calibration at the camera's resolution.
//!
//! The pipeline thread sends what each frame gave ([`CameraNews`]) to the controller, which takes
//! the fixes into fusion at their capture time (the source's stamp when it gives one, see
//! `io::camera`), records them and the frames (every frame at the preview's size, every n-th
//! whole: `full_frame_every`), and shows the camera's health. The controller tells the cameras
//! where fusion has each locomotive ([`LiveCameras::hint`]), which is where each pipeline looks
//! for a locomotive it has lost.
//!
//! The background trains on the empty plate's frames when lab.toml names a folder of them
//! (`empty_plate`); otherwise on the first live frames, and then a locomotive standing in them is
//! learnt as background (logged as a warning at the start).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, SyncSender, TrySendError, channel, sync_channel};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;

use image::GrayImage;

use super::calibration::{CalibrationLoadError, CameraSetCalibration};
use super::camera::{
    CameraSetupError, CapturedFrame, FrameOutcome, PreviewState, calibrated_pipeline, gray_preview,
    note_sightings, preview_factor, read_jpeg,
};
use crate::config::{LabCamera, LabConfig};
use crate::hardware::FrameSource;
use crate::io::camera::{CameraCapture, CameraConfig, CameraError, CameraStatus};
use crate::io::camera_stream::open_device;
use crate::measure::{LocoId, Measurement};
use crate::plan::TrackGraph;
use crate::runtime::snapshot::CameraDetail;
use crate::sim::frames::{LOCO_BOTTOM_MM, LOCO_WIDTH_MM};
use crate::stats::series::Fix;
use crate::time::{Clock, Duration, MonotonicClock, Timestamp};
use crate::vision::detect::pipeline::{CameraPipeline, LocoBody, LocoHint, NoStageClock};
use crate::vision::detect::position::BodyBox;
use crate::vision::jpeg;

/// JPEG quality of the recorded previews.
const PREVIEW_QUALITY: u8 = 80;
/// News a camera's pipeline may be ahead of the controller by; beyond it frames' results are
/// dropped and counted (the controller reads every 50 ms, a camera sends at most a few a step).
const RESULTS_QUEUE: usize = 64;
/// How long the pipeline thread waits when no frame is ready.
const IDLE: std::time::Duration = std::time::Duration::from_millis(2);
/// A camera's preview for the window is made at most this often.
const DETAIL_PERIOD: Duration = Duration::from_ms(100);

/// Why the cameras could not be set up: a lab.toml that does not fit its calibration.
#[derive(Debug, thiserror::Error)]
pub enum LiveCameraError {
    #[error("the cameras' calibration in {}: {source}", .folder.display())]
    Calibration {
        folder: PathBuf,
        source: Box<CalibrationLoadError>,
    },
    #[error(
        "camera \"{camera}\" has no calibration: the calibration names {known} (its \
         stitch.toml's cameras)"
    )]
    Uncalibrated { camera: String, known: String },
    #[error(
        "camera \"{camera}\": {width_px}x{height_px} px is not its calibration's \
         {calibrated_width_px}x{calibrated_height_px} px scaled (same aspect, at most as large)"
    )]
    Resolution {
        camera: String,
        width_px: u32,
        height_px: u32,
        calibrated_width_px: u32,
        calibrated_height_px: u32,
    },
    #[error("camera \"{camera}\": {source}")]
    Setup {
        camera: String,
        source: Box<CameraSetupError>,
    },
    #[error("camera \"{camera}\": {source}")]
    Capture {
        camera: String,
        source: Box<CameraError>,
    },
    #[error("camera \"{camera}\": cannot start its pipeline thread: {source}")]
    Thread {
        camera: String,
        source: std::io::Error,
    },
}

/// What a camera's threads tell the controller.
#[derive(Debug)]
pub enum CameraNews {
    /// The device connected, stalled or is out (see [`CameraStatus`]).
    Status {
        camera: String,
        status: CameraStatus,
    },
    /// Frames were lost to an outage (said once per outage, once the frames before it are read).
    FramesLost {
        t: Timestamp,
        camera: String,
        reason: String,
    },
    /// Something about the camera's set-up or frames the operator should know.
    Warning {
        t: Timestamp,
        camera: String,
        problem: String,
    },
    /// A frame through the pipeline.
    Frame(Box<CameraResult>),
}

impl CameraNews {
    /// When, which camera, what, and whether the operator must look into it (everything but a
    /// connection), for the log: `None` for a frame's result.
    pub fn line(&self) -> Option<(Timestamp, String, String, bool)> {
        let (t, camera, what) = match self {
            Self::Status { camera, status } => match status {
                CameraStatus::Connected {
                    t,
                    device,
                    negotiated,
                } => {
                    let mut what = format!("streaming from {device}, {}", negotiated.granted);
                    if let Some(shortfall) = negotiated.rate_shortfall() {
                        what.push_str(&format!(" ({shortfall})"));
                    }
                    (*t, camera, what)
                }
                CameraStatus::Stalled { t, silent_for } => (
                    *t,
                    camera,
                    format!(
                        "no frame for {:.1} s, reopening it",
                        silent_for.as_secs_f64()
                    ),
                ),
                CameraStatus::Outage { t, reason } => {
                    (*t, camera, format!("out ({reason}); retrying"))
                }
            },
            Self::FramesLost { t, camera, reason } => {
                (*t, camera, format!("frames lost ({reason})"))
            }
            Self::Warning { t, camera, problem } => (*t, camera, problem.clone()),
            Self::Frame(_) => return None,
        };
        let warning = !matches!(
            self,
            Self::Status {
                status: CameraStatus::Connected { .. },
                ..
            }
        );
        Some((t, camera.clone(), what, warning))
    }
}

/// What one frame gave.
#[derive(Debug)]
pub struct CameraResult {
    /// The camera's index in the calibration (its recording topic's and sensor id's).
    pub camera: usize,
    pub name: String,
    /// The frame's number as this machine counted it, and as its source did (a frame stream's).
    pub sequence: u64,
    pub source_sequence: Option<u64>,
    pub t_capture: Timestamp,
    /// The fixes, as fusion takes them (their arrival is the controller's to stamp).
    pub measurements: Vec<Measurement>,
    pub fixes: Vec<Fix>,
    /// The frame did not decode, or was not of the configured size.
    pub corrupt: bool,
    /// Decode and detection on the wall clock, ns.
    pub processing_ns: Option<i64>,
    /// What the recording keeps of the frame: its preview, and every n-th the frame whole.
    pub recorded: Vec<CapturedFrame>,
    /// The preview for the window, while one is wanted (at most every 100 ms).
    pub detail: Option<CameraDetail>,
    /// Frames the capture dropped (its queue full) so far.
    pub dropped: u64,
}

/// One camera's threads, as the controller holds them.
struct LiveCamera {
    /// Frames' results, bounded: a controller far behind loses results, not memory.
    results: Receiver<CameraNews>,
    /// Everything else, never dropped.
    news: Receiver<CameraNews>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

/// The live run's cameras.
pub struct LiveCameras {
    cameras: Vec<LiveCamera>,
    /// Where fusion last had each locomotive, for every pipeline.
    hints: Arc<Mutex<Vec<LocoHint>>>,
    wants_detail: Arc<AtomicBool>,
}

impl LiveCameras {
    /// Starts every `[[camera]]` of `lab` on `clock` (the controller's, whose zero lies at
    /// `clock_origin_monotonic_ns` on CLOCK_MONOTONIC). A camera that cannot be opened now is no
    /// error: it is retried with back-off (its outage comes as news).
    ///
    /// # Errors
    ///
    /// [`LiveCameraError`] when the calibration does not load, names no such camera or does not
    /// fit the configured resolution: a set-up that can never work.
    pub fn start(
        lab: &LabConfig,
        graph: &Arc<TrackGraph>,
        clock: Arc<MonotonicClock>,
        clock_origin_monotonic_ns: i64,
    ) -> Result<Self, LiveCameraError> {
        let hints = Arc::new(Mutex::new(Vec::new()));
        let wants_detail = Arc::new(AtomicBool::new(false));
        if lab.cameras.is_empty() {
            return Ok(Self {
                cameras: Vec::new(),
                hints,
                wants_detail,
            });
        }
        let calibration = CameraSetCalibration::load_dir(&lab.calibration).map_err(|source| {
            LiveCameraError::Calibration {
                folder: lab.calibration.clone(),
                source: Box::new(source),
            }
        })?;
        let locos = lab_locos(lab, graph);
        // Everything that can be refused is checked for every camera before any thread starts.
        let mut prepared = Vec::new();
        for configured in &lab.cameras {
            let Some(index) = calibration
                .cameras
                .iter()
                .position(|c| c.camera_id == configured.name)
            else {
                let known: Vec<String> = calibration
                    .cameras
                    .iter()
                    .map(|c| format!("\"{}\"", c.camera_id))
                    .collect();
                return Err(LiveCameraError::Uncalibrated {
                    camera: configured.name.clone(),
                    known: known.join(" and "),
                });
            };
            let calibrated = &calibration.cameras[index];
            let scale = resolution_scale(
                configured,
                calibrated.camera.intrinsics.width_px,
                calibrated.camera.intrinsics.height_px,
            )?;
            let setup_error = |source| LiveCameraError::Setup {
                camera: configured.name.clone(),
                source: Box::new(source),
            };
            let pipeline = calibrated_pipeline(graph, index, calibrated, scale, &locos, &[])
                .map_err(setup_error)?;
            let decoder = jpeg::GrayDecoder::new(jpeg::DecoderKind::default())
                .map_err(|e| setup_error(e.into()))?;
            let device =
                open_device(&configured.device).map_err(|source| LiveCameraError::Capture {
                    camera: configured.name.clone(),
                    source: Box::new(source),
                })?;
            prepared.push((index, configured, pipeline, decoder, device));
        }
        // Dropped on an error below, the cameras started so far are stopped.
        let mut started = Self {
            cameras: Vec::new(),
            hints,
            wants_detail,
        };
        for (index, configured, pipeline, decoder, device) in prepared {
            let camera_error = |source| LiveCameraError::Capture {
                camera: configured.name.clone(),
                source: Box::new(source),
            };
            let mut config = CameraConfig::new(
                crate::hardware::CameraId(u8::try_from(index).unwrap_or(u8::MAX)),
                &configured.device,
            );
            config.width_px = configured.width_px;
            config.height_px = configured.height_px;
            config.rate_hz = configured.rate_hz;
            config.accept_lower_rate = configured.accept_lower_rate;
            config.clock_origin_monotonic_ns = Some(clock_origin_monotonic_ns);
            let shared: Arc<dyn Clock> = clock.clone();
            let capture =
                CameraCapture::spawn_retrying(config, device, shared).map_err(camera_error)?;
            let (results_tx, results) = sync_channel(RESULTS_QUEUE);
            let (news_tx, news) = channel();
            let stop = Arc::new(AtomicBool::new(false));
            let worker = PipelineWorker {
                index,
                camera: configured.clone(),
                capture,
                pipeline,
                decoder,
                hints: Arc::clone(&started.hints),
                wants_detail: Arc::clone(&started.wants_detail),
                stop: Arc::clone(&stop),
                results: results_tx,
                news: news_tx,
                lost_results: 0,
                clock: Arc::clone(&clock),
                preview: PreviewState::new(configured.name.clone()),
                delivered: 0,
                last_detail: None,
                size_warned: false,
            };
            let thread = std::thread::Builder::new()
                .name(format!("pipeline-{}", configured.name))
                .spawn(move || worker.run())
                .map_err(|source| LiveCameraError::Thread {
                    camera: configured.name.clone(),
                    source,
                })?;
            started.cameras.push(LiveCamera {
                results,
                news,
                stop,
                thread: Some(thread),
            });
        }
        Ok(started)
    }

    /// Whether the lab has cameras.
    pub fn is_empty(&self) -> bool {
        self.cameras.is_empty()
    }

    /// Whether the pipelines make previews for the window.
    pub fn want_detail(&self, wanted: bool) {
        self.wants_detail.store(wanted, Ordering::Relaxed);
    }

    /// Where fusion has `loco` at `t`: where the pipelines look for it when they have lost it.
    pub fn hint(&self, loco: LocoId, xy: crate::geom::YardPoint, t: Timestamp) {
        let mut hints = self.hints.lock().unwrap_or_else(PoisonError::into_inner);
        match hints.iter_mut().find(|h| h.loco == loco) {
            Some(h) if h.t < t => *h = LocoHint { loco, xy, t },
            Some(_) => {}
            None => hints.push(LocoHint { loco, xy, t }),
        }
    }

    /// Everything the cameras told since the last call, camera by camera in order.
    pub fn news(&mut self) -> Vec<CameraNews> {
        self.cameras
            .iter()
            .flat_map(|c| c.news.try_iter().chain(c.results.try_iter()))
            .collect()
    }
}

impl Drop for LiveCameras {
    fn drop(&mut self) {
        for camera in &self.cameras {
            camera.stop.store(true, Ordering::Release);
        }
        for camera in &mut self.cameras {
            if let Some(thread) = camera.thread.take() {
                // A panicked pipeline thread has nothing left to clean up.
                let _ = thread.join();
            }
        }
    }
}

/// The factor from the calibration's resolution to the configured one (see
/// [`LabCamera::scale_of`]).
fn resolution_scale(
    camera: &LabCamera,
    calibrated_width_px: u32,
    calibrated_height_px: u32,
) -> Result<f64, LiveCameraError> {
    camera
        .scale_of(calibrated_width_px, calibrated_height_px)
        .ok_or_else(|| LiveCameraError::Resolution {
            camera: camera.name.clone(),
            width_px: camera.width_px,
            height_px: camera.height_px,
            calibrated_width_px,
            calibrated_height_px,
        })
}

/// The lab's locomotives as the pipelines model them: boxes of their configured size, starting
/// (until fusion places them) at the plan's centre.
fn lab_locos(lab: &LabConfig, graph: &TrackGraph) -> Vec<LocoBody> {
    let centre = graph.plate().bounds().map_or(
        crate::geom::YardPoint {
            x_mm: 0.0,
            y_mm: 0.0,
        },
        |(lo, hi)| crate::geom::YardPoint {
            x_mm: (lo.x_mm + hi.x_mm) / 2.0,
            y_mm: (lo.y_mm + hi.y_mm) / 2.0,
        },
    );
    lab.locos
        .iter()
        .map(|l| LocoBody {
            loco: l.id,
            body: BodyBox {
                length_mm: l.length_mm,
                width_mm: LOCO_WIDTH_MM,
                bottom_mm: LOCO_BOTTOM_MM,
                top_mm: l.marker_height_mm,
            },
            start: centre,
            max_speed_mm_per_s: l.max_speed_mm_per_s,
        })
        .collect()
}

/// The JPEG frames of the empty plate in `folder`, in name order, decoded to grey.
fn empty_plate_frames(folder: &Path) -> Result<Vec<GrayImage>, String> {
    let entries = std::fs::read_dir(folder).map_err(|e| format!("{}: {e}", folder.display()))?;
    let mut paths: Vec<PathBuf> = entries
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "jpg" | "jpeg"))
        })
        .collect();
    paths.sort();
    if paths.is_empty() {
        return Err(format!("{} holds no .jpg frame", folder.display()));
    }
    paths
        .iter()
        .map(|p| crate::io::image_files::read_gray_image(p).map_err(|e| crate::error_line(&e)))
        .collect()
}

/// A camera's pipeline thread: owns its capture and pipeline.
struct PipelineWorker {
    index: usize,
    camera: LabCamera,
    capture: CameraCapture,
    pipeline: CameraPipeline,
    decoder: jpeg::GrayDecoder,
    hints: Arc<Mutex<Vec<LocoHint>>>,
    wants_detail: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
    results: SyncSender<CameraNews>,
    news: Sender<CameraNews>,
    /// Results the full queue lost.
    lost_results: u64,
    /// The controller's clock: the fixes' arrival is when the pipeline is done with them.
    clock: Arc<MonotonicClock>,
    preview: PreviewState,
    /// Frames through the pipeline, for the recording's decimation.
    delivered: u64,
    last_detail: Option<Timestamp>,
    size_warned: bool,
}

impl PipelineWorker {
    /// Tells the controller; a frame's result is lost when the controller is far behind (the
    /// first loss of a run said), any other news never.
    fn tell(&mut self, news: CameraNews) {
        if !matches!(news, CameraNews::Frame(_)) {
            // Disconnected: the controller is gone and nobody listens.
            let _ = self.news.send(news);
            return;
        }
        if let Err(TrySendError::Full(_)) = self.results.try_send(news) {
            self.lost_results += 1;
            if self.lost_results == 1 {
                self.warn(format!(
                    "the controller is {RESULTS_QUEUE} frames behind: frames' fixes are lost \
                     (further losses not logged)"
                ));
            }
        }
    }

    fn warn(&mut self, problem: String) {
        self.tell(CameraNews::Warning {
            t: self.clock.now(),
            camera: self.camera.name.clone(),
            problem,
        });
    }

    fn run(mut self) {
        self.train_on_the_empty_plate();
        let wall = MonotonicClock::start();
        while !self.stop.load(Ordering::Acquire) {
            while let Some(status) = self.capture.next_status_change() {
                self.tell(CameraNews::Status {
                    camera: self.camera.name.clone(),
                    status,
                });
            }
            match self.capture.poll_frame() {
                Ok(Some(frame)) => self.process(&frame, &wall),
                Ok(None) => std::thread::sleep(IDLE),
                Err(e) => self.tell(CameraNews::FramesLost {
                    t: self.clock.now(),
                    camera: self.camera.name.clone(),
                    reason: e.to_string(),
                }),
            }
        }
    }

    /// Trains the background on the configured empty plate's frames (cycled through until the
    /// training is over), or says that the live frames will train it.
    fn train_on_the_empty_plate(&mut self) {
        let Some(folder) = self.camera.empty_plate.clone() else {
            self.warn(
                "no empty_plate frames: the first live frames train the background (a \
                 locomotive standing in them is learnt as background)"
                    .to_owned(),
            );
            return;
        };
        let frames = match empty_plate_frames(&folder) {
            Ok(frames) => frames,
            Err(problem) => {
                self.warn(format!(
                    "the empty plate's frames cannot be read ({problem}): the live frames train \
                     the background"
                ));
                return;
            }
        };
        let size = (self.camera.width_px, self.camera.height_px);
        if let Some(wrong) = frames.iter().find(|f| f.dimensions() != size) {
            self.warn(format!(
                "the empty plate's frames in {} are {}x{} px, not the camera's {}x{}: the live \
                 frames train the background",
                folder.display(),
                wrong.width(),
                wrong.height(),
                size.0,
                size.1
            ));
            return;
        }
        let mut stages = NoStageClock;
        for (k, frame) in (0_i64..).zip(frames.iter().cycle()) {
            if self.pipeline.is_trained() || self.stop.load(Ordering::Acquire) {
                break;
            }
            // Before the run's zero, a millisecond apart: the clock only orders them.
            let t = Timestamp::ZERO - Duration::from_ms(1_000_000 - k);
            if self.pipeline.process(frame, t, &[], &mut stages).is_err() {
                break;
            }
        }
    }

    fn process(&mut self, frame: &crate::hardware::Frame, wall: &MonotonicClock) {
        let hints = self
            .hints
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone();
        let t = frame.t_capture;
        let size_ok =
            (frame.width_px, frame.height_px) == (self.camera.width_px, self.camera.height_px);
        let (mut outcome, image) = if size_ok {
            read_jpeg(
                &mut self.pipeline,
                &mut self.decoder,
                &frame.data,
                t,
                &hints,
                true,
                wall,
            )
        } else {
            (
                FrameOutcome {
                    corrupt: true,
                    ..FrameOutcome::default()
                },
                None,
            )
        };
        let image =
            image.filter(|i| i.dimensions() == (self.camera.width_px, self.camera.height_px));
        if image.is_none() && !outcome.corrupt {
            outcome.corrupt = true;
        }
        if outcome.corrupt && !self.size_warned && size_ok {
            self.size_warned = true;
            self.warn(format!(
                "frame {} does not decode to {}x{} px (further such frames are counted, not \
                 logged)",
                frame.sequence, self.camera.width_px, self.camera.height_px
            ));
        }
        note_sightings(
            &mut self.hints.lock().unwrap_or_else(PoisonError::into_inner),
            &outcome.measurements,
        );
        let recorded = self.recorded(t, &frame.data, image.as_ref());
        let wants_detail = self.wants_detail.load(Ordering::Relaxed);
        self.preview
            .count(t, outcome.corrupt, wants_detail, &mut outcome);
        let detail = match image {
            Some(image)
                if wants_detail
                    && self
                        .last_detail
                        .is_none_or(|last| t - last >= DETAIL_PERIOD) =>
            {
                self.last_detail = Some(t);
                self.preview.keep_frame(image);
                let mut detail = self.preview.detail(Some(self.pipeline.coarse_mask()));
                detail.dropped += self.capture.dropped_frames();
                Some(detail)
            }
            _ => None,
        };
        self.delivered += 1;
        let t_done = self.clock.now();
        for m in &mut outcome.measurements {
            m.t_arrival = t_done;
        }
        self.tell(CameraNews::Frame(Box::new(CameraResult {
            camera: self.index,
            name: self.camera.name.clone(),
            sequence: frame.sequence,
            source_sequence: frame.source_sequence,
            t_capture: t,
            measurements: outcome.measurements,
            fixes: outcome.fixes,
            corrupt: outcome.corrupt,
            processing_ns: outcome.processing_ns,
            recorded,
            detail,
            dropped: self.capture.dropped_frames(),
        })));
    }

    /// What the recording keeps of a frame captured at `t`: its preview (when it decoded) and,
    /// every `full_frame_every`-th frame, its JPEG as delivered.
    fn recorded(
        &self,
        t: Timestamp,
        jpeg_bytes: &[u8],
        image: Option<&GrayImage>,
    ) -> Vec<CapturedFrame> {
        let mut kept = Vec::new();
        if let Some(image) = image {
            let preview = gray_preview(image, preview_factor(image.width()));
            if let Some(small) =
                GrayImage::from_raw(preview.width_px, preview.height_px, preview.pixels)
                && let Ok(bytes) = jpeg::encode::encode_mjpeg(&small, PREVIEW_QUALITY)
            {
                kept.push(CapturedFrame {
                    camera: self.index,
                    t_capture: t,
                    training: false,
                    preview: true,
                    jpeg: bytes,
                });
            }
        }
        let every = u64::from(self.camera.full_frame_every);
        if every > 0 && self.delivered.is_multiple_of(every) {
            kept.push(CapturedFrame {
                camera: self.index,
                t_capture: t,
                training: false,
                preview: false,
                jpeg: jpeg_bytes.to_vec(),
            });
        }
        kept
    }
}
