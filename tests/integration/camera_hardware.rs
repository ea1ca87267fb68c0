#![cfg(feature = "hardware-tests")]
//! A real ceiling camera over V4L2 (opt-in: `cargo test --features hardware-tests --test
//! integration camera_hardware::`, with `YARDMASTER_CAMERA_DEVICE=/dev/v4l/by-id/…-video-index0`):
//! the format is negotiated as MJPEG 3840×2160 at 30 Hz, and 30 frames arrive as JPEGs of that size
//! in sequence.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::sync::Arc;
use std::time::Duration;

use yardmaster::hardware::{CameraId, FrameSource, PixelFormat};
use yardmaster::io::camera::{CameraCapture, CameraConfig, CameraStatus};
use yardmaster::io::frames_dir::jpeg_size_px;
use yardmaster::time::MonotonicClock;

const DEVICE_VARIABLE: &str = "YARDMASTER_CAMERA_DEVICE";
const FRAMES: usize = 30;
/// Polling rounds before giving up (× [`POLL_STEP`]: 20 s, ten times what 30 frames at 30 Hz need
/// after a slow camera start).
const PATIENCE_ROUNDS: u32 = 4000;
const POLL_STEP: Duration = Duration::from_millis(5);

#[test]
fn captures_30_frames_of_4k_mjpeg() {
    let Ok(device) = std::env::var(DEVICE_VARIABLE) else {
        println!("skipped: set {DEVICE_VARIABLE} to a V4L2 camera to run this test");
        return;
    };
    let config = CameraConfig::new(CameraId(0), &device);
    let (width_px, height_px) = (config.width_px, config.height_px);
    let mut capture = CameraCapture::spawn_v4l2(config, Arc::new(MonotonicClock::start())).unwrap();
    let CameraStatus::Connected { negotiated, .. } = capture.status() else {
        panic!("{device} is not streaming: {:?}", capture.status());
    };
    println!("{device}: {}", negotiated.granted);

    let mut frames = Vec::new();
    for _ in 0..PATIENCE_ROUNDS {
        if frames.len() == FRAMES {
            break;
        }
        match capture.poll_frame().unwrap() {
            Some(frame) => frames.push(frame),
            None => std::thread::sleep(POLL_STEP),
        }
    }
    assert_eq!(frames.len(), FRAMES, "status: {:?}", capture.status());
    for frame in &frames {
        assert_eq!(frame.format, PixelFormat::Jpeg);
        assert_eq!((frame.width_px, frame.height_px), (width_px, height_px));
        assert_eq!(
            jpeg_size_px(&frame.data),
            Some((width_px, height_px)),
            "frame {} is not a JPEG of the negotiated size",
            frame.sequence
        );
    }
    for pair in frames.windows(2) {
        assert!(pair[1].sequence > pair[0].sequence);
        assert!(pair[1].t_capture > pair[0].t_capture);
    }
    println!(
        "{FRAMES} frames, {} dropped, {} corrupt",
        capture.dropped_frames(),
        capture.corrupt_frames()
    );
}
