//! `yardmaster bench camera`: the per-frame pipeline timed on rendered MJPEG frames, and the
//! real-time run of both cameras on this machine.
//!
//! The frames are the default scenario's first seconds through each ceiling camera's true lens,
//! rendered in colour and encoded as a webcam's MJPEG; the background trains on the empty yard
//! first (not timed). Each camera decodes with its own decoder of the [`BenchRender::decoder`]
//! kind; [`bench_decode`] times the decode alone with a decoder of any kind on the same frames.
//! [`bench_pipeline`] runs one camera's frames on one thread and times each stage with the
//! monotonic clock. [`bench_realtime`] plays both cameras' frames at a rate, each
//! through a bounded queue that keeps the newest frames and counts what it drops (as the capture
//! thread of a real camera does), with one pipeline thread per camera; the latency is from a
//! frame's capture stamp to its position.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, PoisonError};

use image::GrayImage;

use crate::plan::TrackGraph;
use crate::runtime::ClosedLoop;
use crate::runtime::camera::{CameraSetupError, SimCamera, sim_cameras};
use crate::sim::frames::LocoBody as RenderedLoco;
use crate::sim::{ResolvedScenario, TruthSample, World};
use crate::time::{Clock, Duration, MonotonicClock, Timestamp};
use crate::vision::detect::pipeline::{CameraPipeline, Stage, StageClock};
use crate::vision::jpeg::encode::encode_mjpeg;
use crate::vision::jpeg::{DecodeScale, DecoderKind, GrayDecoder, JpegError};

/// The webcam's rate the frames are rendered at.
const BENCH_FRAME_RATE_HZ: f64 = 30.0;
/// JPEG quality of the bench's frames.
pub const BENCH_JPEG_QUALITY: u8 = 85;
/// The camera [`bench_pipeline`] times: the west one (stitch.toml's `to`), which sees both
/// locomotives in the scenario's first seconds.
pub const BENCH_CAMERA: usize = 1;
/// Frames each real-time queue holds before it drops the oldest.
pub const REALTIME_QUEUE_FRAMES: usize = 2;

/// One camera's frames for the bench.
pub struct BenchFrames {
    /// The empty yard, for the background's training (decoded grey, not timed).
    pub training: Vec<GrayImage>,
    /// The same as MJPEG (for `--write-frames`).
    pub training_jpegs: Vec<Arc<[u8]>>,
    /// The timed frames as MJPEG.
    pub jpegs: Vec<Arc<[u8]>>,
    pub t: Vec<Timestamp>,
}

/// Why the bench could not run.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Setup(#[from] CameraSetupError),
    #[error("encoding a frame: {0}")]
    Encode(String),
    #[error("decoding a frame: {0}")]
    Decode(#[from] JpegError),
    #[error("pipeline: {0}")]
    Pipeline(#[from] crate::vision::detect::pipeline::PipelineError),
    #[error(transparent)]
    Link(#[from] crate::runtime::closed_loop::ClosedLoopError),
}

/// What [`render_bench_set`] renders.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BenchRender {
    /// Frame size as a fraction of 4K.
    pub scale: f64,
    /// How the pipelines decode the frames.
    pub decode: DecodeScale,
    /// The library that decodes them.
    pub decoder: DecoderKind,
    /// Frames timed per camera.
    pub frames: usize,
    pub seed: u64,
}

/// Both cameras, ready, and their frames.
pub struct BenchSet {
    /// The pipelines, at the resolution of the decode.
    pub cameras: Vec<SimCamera>,
    pub frames: Vec<BenchFrames>,
    pub decode: DecodeScale,
}

/// Renders `frames` frames of every camera at `scale` of 4K (`progress(done, total)` after each),
/// for pipelines that read them decoded at `decode` (their cameras at that resolution).
///
/// # Errors
///
/// [`BenchError`] when the cameras cannot be set up or a frame not encoded.
pub fn render_bench_set(
    graph: &Arc<TrackGraph>,
    scenario: &ResolvedScenario,
    world: &World,
    what: &BenchRender,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<BenchSet, BenchError> {
    let BenchRender {
        scale,
        decode,
        decoder,
        frames,
        seed,
    } = *what;
    let (mut renderers, wagons) = sim_cameras(graph, scenario, world, scale, seed)?;
    for camera in &mut renderers {
        camera.decoder = GrayDecoder::new(decoder)?;
    }
    let mut cameras = match decode {
        DecodeScale::Full => None,
        reduced => Some(
            sim_cameras(
                graph,
                scenario,
                world,
                scale / f64::from(reduced.divisor()),
                seed,
            )?
            .0,
        ),
    };
    let specs: Vec<_> = scenario.locos.iter().map(|l| l.spec.clone()).collect();
    let training_frames = renderers.first().map_or(0, |c| {
        c.pipeline.config().background.training_frames as usize
    });
    let total = renderers.len() * (training_frames + frames);
    let mut done = 0;
    let mut yard = ClosedLoop::new(Arc::clone(graph), scenario, seed, None)?;
    let period = Duration::from_secs_f64(1.0 / BENCH_FRAME_RATE_HZ);
    let mut truth_at = Vec::with_capacity(frames);
    let mut scratch: Vec<TruthSample> = Vec::new();
    for k in 0..frames {
        let t = Timestamp::ZERO + period * (k as i64 + 1);
        scratch.clear();
        yard.advance_to(t, &mut scratch);
        truth_at.push((t, yard.truth_now()));
    }
    let mut sets = Vec::with_capacity(renderers.len());
    for camera in &mut renderers {
        // The background trains on the empty yard's frames through the same MJPEG encoding and
        // decoding as the timed frames, at the resolution its pipeline reads.
        let mut training = Vec::with_capacity(training_frames);
        let mut training_jpegs = Vec::with_capacity(training_frames);
        for k in 0..training_frames {
            let t = Timestamp::ZERO - period * (training_frames - k) as i64;
            let rgb = camera.renderer.render_rgb(t, k as u64, &[], &wagons);
            let jpeg = encode_mjpeg(&rgb, BENCH_JPEG_QUALITY)
                .map_err(|e| BenchError::Encode(e.to_string()))?;
            training.push(camera.decoder.decode(&jpeg, decode)?);
            training_jpegs.push(Arc::from(jpeg));
            done += 1;
            progress(done, total);
        }
        let mut jpegs = Vec::with_capacity(frames);
        let mut times = Vec::with_capacity(frames);
        for (k, (t, truth)) in truth_at.iter().enumerate() {
            let bodies: Vec<RenderedLoco> = truth
                .iter()
                .filter_map(|s| {
                    specs
                        .iter()
                        .find(|spec| spec.id == s.loco)
                        .map(|spec| RenderedLoco::from_truth(s, spec))
                })
                .collect();
            let rgb =
                camera
                    .renderer
                    .render_rgb(*t, (training_frames + k) as u64, &bodies, &wagons);
            let jpeg = encode_mjpeg(&rgb, BENCH_JPEG_QUALITY)
                .map_err(|e| BenchError::Encode(e.to_string()))?;
            jpegs.push(Arc::from(jpeg));
            times.push(*t);
            done += 1;
            progress(done, total);
        }
        sets.push(BenchFrames {
            training,
            training_jpegs,
            jpegs,
            t: times,
        });
    }
    for camera in cameras.iter_mut().flatten() {
        camera.decoder = GrayDecoder::new(decoder)?;
    }
    Ok(BenchSet {
        cameras: cameras.unwrap_or(renderers),
        frames: sets,
        decode,
    })
}

/// Stage times of one frame, ns.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameTiming {
    pub stage_ns: [i64; Stage::ALL.len()],
    pub fixes: usize,
}

impl FrameTiming {
    /// Decode plus every detection stage.
    pub fn pipeline_ns(&self) -> i64 {
        self.stage_ns.iter().sum()
    }
}

struct Laps<'a> {
    clock: &'a MonotonicClock,
    last: Timestamp,
    timing: &'a mut FrameTiming,
}

impl StageClock for Laps<'_> {
    fn lap(&mut self, stage: Stage) {
        let now = self.clock.now();
        if let Some(slot) = Stage::ALL.iter().position(|s| *s == stage) {
            self.timing.stage_ns[slot] += (now - self.last).ns;
        }
        self.last = now;
    }
}

/// One MJPEG frame through decode (by the camera's decoder) and the pipeline, timed.
///
/// # Errors
///
/// [`BenchError::Decode`] for a frame that does not decode, [`BenchError::Pipeline`] for one of
/// the wrong size.
pub fn read_timed(
    pipeline: &mut CameraPipeline,
    decoder: &mut GrayDecoder,
    jpeg: &[u8],
    t: Timestamp,
    scale: DecodeScale,
    clock: &MonotonicClock,
) -> Result<FrameTiming, BenchError> {
    let mut timing = FrameTiming::default();
    let start = clock.now();
    let frame = decoder.decode(jpeg, scale)?;
    let mut laps = Laps {
        clock,
        last: start,
        timing: &mut timing,
    };
    laps.lap(Stage::Decode);
    let detections = pipeline.process(&frame, t, &[], &mut laps)?;
    timing.fixes = detections.fixes.len();
    Ok(timing)
}

/// One camera's frames through its pipeline on this thread: training, then every frame timed.
///
/// # Errors
///
/// As [`read_timed`].
pub fn bench_pipeline(
    camera: &mut SimCamera,
    frames: &BenchFrames,
    decode: DecodeScale,
    clock: &MonotonicClock,
) -> Result<Vec<FrameTiming>, BenchError> {
    let mut untimed = crate::vision::detect::pipeline::NoStageClock;
    for (k, frame) in frames.training.iter().enumerate() {
        let t = Timestamp::ZERO - Duration::from_ms(1) * (frames.training.len() - k) as i64;
        camera.pipeline.process(frame, t, &[], &mut untimed)?;
    }
    frames
        .jpegs
        .iter()
        .zip(&frames.t)
        .map(|(jpeg, &t)| {
            read_timed(
                &mut camera.pipeline,
                &mut camera.decoder,
                jpeg,
                t,
                decode,
                clock,
            )
        })
        .collect()
}

/// The decode alone of every frame by one decoder of `kind` into one image, ns.
///
/// # Errors
///
/// [`BenchError::Decode`] for a decoder this build lacks or a frame that does not decode.
pub fn bench_decode(
    frames: &BenchFrames,
    decode: DecodeScale,
    kind: DecoderKind,
    clock: &MonotonicClock,
) -> Result<Vec<i64>, BenchError> {
    let mut decoder = GrayDecoder::new(kind)?;
    let mut out = GrayImage::new(0, 0);
    frames
        .jpegs
        .iter()
        .map(|jpeg| {
            let header = crate::vision::jpeg::segments::read_header(jpeg)?;
            let (width_px, height_px) = header.scaled_size_px(decode);
            if out.dimensions() != (width_px, height_px) {
                out = GrayImage::new(width_px, height_px);
            }
            let start = clock.now();
            decoder.decode_into(jpeg, decode, &mut out)?;
            Ok((clock.now() - start).ns)
        })
        .collect()
}

/// What a real-time run at one rate gave.
#[derive(Clone, Debug, PartialEq)]
pub struct RealtimeOutcome {
    pub rate_hz: f64,
    /// Frames offered per camera.
    pub frames_offered: u64,
    pub frames_read: u64,
    pub dropped: u64,
    /// Capture stamp to position, ms, of every frame read.
    pub latency_ms: Vec<f64>,
}

/// A bounded queue that drops its oldest frame when full, and counts what it drops.
struct FrameQueue {
    frames: Mutex<VecDeque<(Timestamp, Arc<[u8]>)>>,
    ready: Condvar,
    dropped: AtomicU64,
}

impl FrameQueue {
    fn push(&self, t: Timestamp, jpeg: Arc<[u8]>) {
        let mut frames = self.frames.lock().unwrap_or_else(PoisonError::into_inner);
        if frames.len() >= REALTIME_QUEUE_FRAMES {
            frames.pop_front();
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
        frames.push_back((t, jpeg));
        self.ready.notify_one();
    }

    fn pop(&self, done: &AtomicBool) -> Option<(Timestamp, Arc<[u8]>)> {
        let mut frames = self.frames.lock().unwrap_or_else(PoisonError::into_inner);
        loop {
            if let Some(frame) = frames.pop_front() {
                return Some(frame);
            }
            if done.load(Ordering::Acquire) {
                return None;
            }
            frames = self
                .ready
                .wait_timeout(frames, std::time::Duration::from_millis(5))
                .unwrap_or_else(PoisonError::into_inner)
                .0;
        }
    }
}

/// Both cameras at `rate_hz` for `seconds`: a feeder paces every camera's frames on the wall
/// clock into its queue; one pipeline thread per camera reads them. The cameras' pipelines must be
/// trained already ([`train`]).
pub fn bench_realtime(
    cameras: &mut [SimCamera],
    frames: &[BenchFrames],
    decode: DecodeScale,
    rate_hz: f64,
    seconds: f64,
) -> RealtimeOutcome {
    let clock = MonotonicClock::start();
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let count = (seconds * rate_hz).ceil() as u64;
    let queues: Vec<FrameQueue> = cameras
        .iter()
        .map(|_| FrameQueue {
            frames: Mutex::new(VecDeque::new()),
            ready: Condvar::new(),
            dropped: AtomicU64::new(0),
        })
        .collect();
    let done = AtomicBool::new(false);
    let latencies: Vec<Vec<f64>> = std::thread::scope(|scope| {
        let workers: Vec<_> = cameras
            .iter_mut()
            .zip(&queues)
            .map(|(camera, queue)| {
                let (clock, done) = (&clock, &done);
                scope.spawn(move || {
                    let mut latency_ms = Vec::new();
                    let mut untimed = crate::vision::detect::pipeline::NoStageClock;
                    while let Some((t_capture, jpeg)) = queue.pop(done) {
                        if let Ok(frame) = camera.decoder.decode(&jpeg, decode)
                            && camera
                                .pipeline
                                .process(&frame, t_capture, &[], &mut untimed)
                                .is_ok()
                        {
                            latency_ms.push((clock.now() - t_capture).as_secs_f64() * 1e3);
                        }
                    }
                    latency_ms
                })
            })
            .collect();
        for k in 0..count {
            let due = Timestamp::ZERO + period * k as i64;
            let ahead = due - clock.now();
            if ahead.ns > 0 {
                std::thread::sleep(std::time::Duration::from_nanos(ahead.ns.unsigned_abs()));
            }
            for (queue, set) in queues.iter().zip(frames) {
                if let Some(jpeg) = set.jpegs.get(k as usize % set.jpegs.len().max(1)) {
                    queue.push(clock.now(), Arc::clone(jpeg));
                }
            }
        }
        done.store(true, Ordering::Release);
        workers
            .into_iter()
            .map(|w| w.join().unwrap_or_default())
            .collect()
    });
    let latency_ms: Vec<f64> = latencies.into_iter().flatten().collect();
    RealtimeOutcome {
        rate_hz,
        frames_offered: count * cameras.len() as u64,
        frames_read: latency_ms.len() as u64,
        dropped: queues
            .iter()
            .map(|q| q.dropped.load(Ordering::Relaxed))
            .sum(),
        latency_ms,
    }
}

/// Every camera's background trained on its empty-yard frames.
///
/// # Errors
///
/// [`BenchError::Pipeline`] for a frame of the wrong size.
pub fn train(cameras: &mut [SimCamera], frames: &[BenchFrames]) -> Result<(), BenchError> {
    let mut untimed = crate::vision::detect::pipeline::NoStageClock;
    for (camera, set) in cameras.iter_mut().zip(frames) {
        for (k, frame) in set.training.iter().enumerate() {
            let t = Timestamp::ZERO - Duration::from_ms(1) * (set.training.len() - k) as i64;
            camera.pipeline.process(frame, t, &[], &mut untimed)?;
        }
    }
    Ok(())
}
