//! The ceiling cameras for the live tests: the test field's true cameras (the simulated world's,
//! which the committed calibration was made from) rendering one standing locomotive, each served
//! as a frame stream on loopback (`io::camera_stream`) at the wall clock's pace, stamped with
//! CLOCK_MONOTONIC as the emulated lab's are; and the empty plate's frames written to a folder for
//! the backgrounds' training.

#![allow(dead_code, reason = "not every test file uses every helper")]

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration as StdDuration;

use yardmaster::hardware::frame_stream::{StreamFrame, StreamHello};
use yardmaster::io::camera_stream::FrameStreamServer;
use yardmaster::measure::LocoId;
use yardmaster::plan::{TrackGraph, TrackPos};
use yardmaster::sim::frames::{BodyColour, FrameOptions, LocoBody, YardFrameRenderer};
use yardmaster::sim::render::PlateTexture;
use yardmaster::time::Timestamp;
use yardmaster::vision::jpeg::encode::encode_mjpeg;

use super::marvelmind::test_field_world;

/// The cameras' size: a quarter of their 4K, as the simulated runs' default.
pub const SCALE: f64 = 0.25;
/// Their rate.
pub const RATE_HZ: u32 = 10;
/// Different noise draws of the standing locomotive's frame, sent in turn.
const VARIANTS: u64 = 6;
/// Empty plate frames written for the training (the background trains on 30).
const EMPTY_FRAMES: u64 = 12;

/// One camera's stream.
pub struct StreamedCamera {
    pub name: String,
    pub address: SocketAddr,
    pub width_px: u32,
    pub height_px: u32,
    pub empty_plate: PathBuf,
}

/// Both ceiling cameras streaming loco 1 standing at a place.
pub struct StreamedCameras {
    pub cameras: Vec<StreamedCamera>,
    stop: Arc<AtomicBool>,
    /// A camera index to unplug (its reader dropped, no frame sent) for a while, from the test.
    unplug: Arc<Mutex<Option<(usize, StdDuration)>>>,
    thread: Option<JoinHandle<Vec<u64>>>,
}

impl StreamedCameras {
    /// Renders the test field's cameras at [`SCALE`] with loco 1 (420 mm, roof 150 mm up, as
    /// lab.example.toml has it) standing at `pos`, writes the empty plate's frames under `dir`,
    /// and starts serving.
    pub fn start(graph: &TrackGraph, pos: TrackPos, dir: &Path) -> Self {
        let world = test_field_world();
        let plate = PlateTexture::of_plan(graph, 7);
        let pose = graph.pose_at(pos);
        let loco = LocoBody {
            loco: LocoId(1),
            xy: pose.at,
            heading_rad: pose.heading_rad,
            length_mm: 420.0,
            top_mm: 150.0,
            colour: BodyColour::of_loco(LocoId(1)),
        };
        let mut cameras = Vec::new();
        let mut served = Vec::new();
        for truth in &world.cameras {
            let options = FrameOptions {
                seed: 11,
                ..FrameOptions::default()
            };
            let renderer = YardFrameRenderer::new(truth, SCALE, &plate, options).unwrap();
            let empty_plate = dir.join("empty").join(&truth.id);
            std::fs::create_dir_all(&empty_plate).unwrap();
            let jpeg = |k: u64, locos: &[LocoBody]| {
                let frame = renderer.render_gray(Timestamp::ZERO, k, locos, &[]);
                encode_mjpeg(&frame, 85).unwrap()
            };
            let mut size = (0, 0);
            for k in 0..EMPTY_FRAMES {
                let frame = renderer.render_gray(Timestamp::ZERO, k, &[], &[]);
                size = frame.dimensions();
                std::fs::write(
                    empty_plate.join(format!("{k:03}.jpg")),
                    encode_mjpeg(&frame, 85).unwrap(),
                )
                .unwrap();
            }
            let frames: Vec<Vec<u8>> = (0..VARIANTS).map(|k| jpeg(1000 + k, &[loco])).collect();
            let hello = StreamHello {
                width_px: size.0,
                height_px: size.1,
                rate_mhz: RATE_HZ * 1000,
            };
            let server = FrameStreamServer::bind("127.0.0.1:0".parse().unwrap(), hello).unwrap();
            cameras.push(StreamedCamera {
                name: truth.id.clone(),
                address: server.local_addr().unwrap(),
                width_px: size.0,
                height_px: size.1,
                empty_plate,
            });
            served.push((server, frames));
        }
        let stop = Arc::new(AtomicBool::new(false));
        let unplug = Arc::new(Mutex::new(None));
        let thread = {
            let (stop, unplug) = (Arc::clone(&stop), Arc::clone(&unplug));
            std::thread::Builder::new()
                .name("camera streams".to_owned())
                .spawn(move || serve(served, &stop, &unplug))
                .unwrap()
        };
        Self {
            cameras,
            stop,
            unplug,
            thread: Some(thread),
        }
    }

    /// `[[camera]]` sections for lab.toml: each camera on its stream, with its empty plate, every
    /// `full_frame_every`-th frame recorded whole.
    pub fn lab_sections(&self, full_frame_every: u32) -> String {
        self.cameras
            .iter()
            .map(|c| {
                format!(
                    "\n[[camera]]\nname = \"{}\"\ndevice = \"tcp://{}\"\nwidth_px = {}\n\
                     height_px = {}\nrate_hz = {RATE_HZ}\nempty_plate = {:?}\n\
                     full_frame_every = {full_frame_every}\n",
                    c.name, c.address, c.width_px, c.height_px, c.empty_plate
                )
            })
            .collect()
    }

    /// Pulls camera `index`'s plug for `how_long`: its reader is dropped and no frame is sent.
    pub fn unplug(&self, index: usize, how_long: StdDuration) {
        *self.unplug.lock().unwrap() = Some((index, how_long));
    }

    /// Stops serving; the frames each camera wrote to a reader.
    pub fn stop(&mut self) -> Vec<u64> {
        self.stop.store(true, Ordering::Release);
        self.thread
            .take()
            .map(|t| t.join().unwrap())
            .unwrap_or_default()
    }
}

impl Drop for StreamedCameras {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

fn serve(
    mut served: Vec<(FrameStreamServer, Vec<Vec<u8>>)>,
    stop: &AtomicBool,
    unplug: &Mutex<Option<(usize, StdDuration)>>,
) -> Vec<u64> {
    let period = StdDuration::from_millis(1000 / u64::from(RATE_HZ));
    let mut sequence = 0_u64;
    let mut unplugged: Option<(usize, u64)> = None;
    while !stop.load(Ordering::Acquire) {
        if let Some((index, how_long)) = unplug.lock().unwrap().take() {
            // Nothing listens meanwhile: the reader's connections are refused.
            served[index].0.unplug();
            let periods = how_long.as_millis() as u64 / period.as_millis() as u64;
            unplugged = Some((index, sequence + periods));
        }
        let t_capture_ns = yardmaster::io::clock_monotonic_ns();
        for (index, (server, frames)) in served.iter_mut().enumerate() {
            if unplugged.is_some_and(|(i, until)| i == index && sequence < until) {
                continue;
            }
            // Plugged in again (a no-op while it is).
            server.plug_in().unwrap();
            let frame = StreamFrame {
                sequence,
                t_capture_ns,
                damaged: false,
                jpeg: frames[(sequence % frames.len() as u64) as usize].clone(),
            };
            // What a reader got is counted by the server (`sent`).
            server.send(&frame).unwrap();
        }
        sequence += 1;
        std::thread::sleep(period);
    }
    served.iter().map(|(s, _)| s.sent).collect()
}
