//! `yardmaster capture`: frames of one or several of the lab's cameras taken at one instant, for
//! the calibration (`calibrate intrinsics`, `stereo`, `plate` on real captures).
//!
//! Each camera is captured on its own thread as the live run captures it (`io::camera`, a V4L2
//! webcam or a frame stream), its newest frames kept. A shot is one frame of every camera whose
//! capture times lie within half the slowest camera's frame period of each other: free-running
//! webcams are never exposed at exactly one instant, and that is as close as two of them get.

use std::collections::VecDeque;
use std::sync::Arc;

use crate::config::LabCamera;
use crate::hardware::{CameraId, Frame, FrameSource};
use crate::io::camera::{CameraCapture, CameraConfig, CameraError, CameraStatus};
use crate::io::camera_stream::open_device;
use crate::time::{Clock, Duration, MonotonicClock, Timestamp};

/// Frames kept per camera to pair from.
const RECENT_FRAMES: usize = 8;
/// How long the thread sleeps when no frame is ready.
const IDLE: std::time::Duration = std::time::Duration::from_millis(2);

/// Why no shot could be taken.
#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    #[error("camera \"{camera}\": {source}")]
    Open {
        camera: String,
        source: Box<CameraError>,
    },
    #[error(
        "no frames of {cameras} within {tolerance_ms:.1} ms of each other in {waited_s:.1} s \
         ({status})"
    )]
    NoShot {
        cameras: String,
        tolerance_ms: f64,
        waited_s: f64,
        status: String,
    },
}

/// One frame of every camera, taken at one instant.
#[derive(Debug, Clone)]
pub struct Shot {
    /// In the order the cameras were asked for.
    pub frames: Vec<Frame>,
    /// The latest capture time less the earliest.
    pub spread: Duration,
}

/// The cameras being captured.
pub struct CaptureSession {
    names: Vec<String>,
    captures: Vec<CameraCapture>,
    recent: Vec<VecDeque<Frame>>,
    tolerance: Duration,
    clock: Arc<MonotonicClock>,
}

impl CaptureSession {
    /// Opens every camera of `cameras` in its configured mode on `clock` (whose zero is at
    /// `clock_origin_monotonic_ns` on CLOCK_MONOTONIC).
    ///
    /// # Errors
    ///
    /// [`CaptureError::Open`] for the first camera that cannot be opened now (missing, busy, in
    /// the wrong format): a capture wants every camera it names.
    pub fn open(
        cameras: &[LabCamera],
        clock: Arc<MonotonicClock>,
        clock_origin_monotonic_ns: i64,
    ) -> Result<Self, CaptureError> {
        let mut captures = Vec::new();
        for (index, camera) in cameras.iter().enumerate() {
            let open_error = |source| CaptureError::Open {
                camera: camera.name.clone(),
                source: Box::new(source),
            };
            let device = open_device(&camera.device).map_err(open_error)?;
            let mut config = CameraConfig::new(
                CameraId(u8::try_from(index).unwrap_or(u8::MAX)),
                &camera.device,
            );
            config.width_px = camera.width_px;
            config.height_px = camera.height_px;
            config.rate_hz = camera.rate_hz;
            config.accept_lower_rate = camera.accept_lower_rate;
            config.queue_capacity = RECENT_FRAMES;
            config.clock_origin_monotonic_ns = Some(clock_origin_monotonic_ns);
            let shared: Arc<dyn Clock> = clock.clone();
            captures.push(CameraCapture::spawn(config, device, shared).map_err(open_error)?);
        }
        let slowest_hz = cameras.iter().map(|c| c.rate_hz).min().unwrap_or(1).max(1);
        Ok(Self {
            names: cameras.iter().map(|c| c.name.clone()).collect(),
            recent: vec![VecDeque::new(); captures.len()],
            captures,
            tolerance: Duration::from_secs_f64(0.5 / f64::from(slowest_hz)),
            clock,
        })
    }

    /// How far apart a shot's frames may be: half the slowest camera's frame period.
    pub fn tolerance(&self) -> Duration {
        self.tolerance
    }

    /// The next shot whose frames were all captured at or after `not_before`, waiting at most
    /// `patience`.
    ///
    /// # Errors
    ///
    /// [`CaptureError::NoShot`] when none came in time, with each camera's status.
    pub fn next_shot(
        &mut self,
        not_before: Timestamp,
        patience: Duration,
    ) -> Result<Shot, CaptureError> {
        let start = self.clock.now();
        loop {
            let mut any = false;
            for (capture, recent) in self.captures.iter_mut().zip(&mut self.recent) {
                while let Ok(Some(frame)) = capture.poll_frame() {
                    any = true;
                    recent.push_back(frame);
                    if recent.len() > RECENT_FRAMES {
                        recent.pop_front();
                    }
                }
            }
            let times: Vec<Vec<Timestamp>> = self
                .recent
                .iter()
                .map(|r| r.iter().map(|f| f.t_capture).collect())
                .collect();
            if let Some(picked) = at_one_instant(&times, self.tolerance, not_before) {
                let frames: Vec<Frame> = picked
                    .iter()
                    .zip(&self.recent)
                    .map(|(&i, recent)| recent[i].clone())
                    .collect();
                let earliest = frames.iter().map(|f| f.t_capture).min();
                let latest = frames.iter().map(|f| f.t_capture).max();
                let spread = latest.zip(earliest).map_or(Duration::ZERO, |(l, e)| l - e);
                return Ok(Shot { frames, spread });
            }
            let waited = self.clock.now() - start;
            if waited > patience {
                return Err(CaptureError::NoShot {
                    cameras: self.names.join(" and "),
                    tolerance_ms: self.tolerance.as_secs_f64() * 1000.0,
                    waited_s: waited.as_secs_f64(),
                    status: self.status_line(),
                });
            }
            if !any {
                std::thread::sleep(IDLE);
            }
        }
    }

    /// Each camera's status in words.
    fn status_line(&self) -> String {
        self.names
            .iter()
            .zip(&self.captures)
            .map(|(name, capture)| {
                let status = match capture.status() {
                    CameraStatus::Connected { negotiated, .. } => {
                        format!("streaming {}", negotiated.granted)
                    }
                    CameraStatus::Stalled { silent_for, .. } => {
                        format!("no frame for {:.1} s", silent_for.as_secs_f64())
                    }
                    CameraStatus::Outage { reason, .. } => format!("out: {reason}"),
                };
                format!(
                    "{name} {status}, {} frames captured",
                    capture.captured_frames()
                )
            })
            .collect::<Vec<_>>()
            .join("; ")
    }
}

/// Which of each camera's recent frames (capture times, oldest first) make one shot: the newest
/// frame of the first camera at or after `not_before` for which every other camera has a frame
/// within `tolerance` of it (the nearest), all of them no further apart than `tolerance`.
pub fn at_one_instant(
    times: &[Vec<Timestamp>],
    tolerance: Duration,
    not_before: Timestamp,
) -> Option<Vec<usize>> {
    let (first, others) = times.split_first()?;
    for (i, &t) in first.iter().enumerate().rev() {
        if t < not_before {
            break;
        }
        let mut picked = vec![i];
        let (mut earliest, mut latest) = (t, t);
        for other in others {
            let nearest = other
                .iter()
                .enumerate()
                .filter(|(_, u)| **u >= not_before)
                .min_by_key(|(_, u)| (**u - t).ns.abs())?;
            picked.push(nearest.0);
            earliest = earliest.min(*nearest.1);
            latest = latest.max(*nearest.1);
        }
        if latest - earliest <= tolerance {
            return Some(picked);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at_ms(ms: &[i64]) -> Vec<Timestamp> {
        ms.iter()
            .map(|&m| Timestamp::from_ns(m * 1_000_000))
            .collect()
    }

    #[test]
    fn a_shot_is_the_newest_set_within_half_a_period() {
        let tolerance = Duration::from_ms(17);
        // The cameras run 11 ms apart: the newest pair is 100/111, within tolerance.
        let times = [at_ms(&[0, 33, 66, 100]), at_ms(&[12, 45, 78, 111])];
        assert_eq!(
            at_one_instant(&times, tolerance, Timestamp::ZERO),
            Some(vec![3, 3])
        );
        // 20 ms apart is too far: no shot.
        let apart = [at_ms(&[0, 40, 80]), at_ms(&[20, 60, 100])];
        assert_eq!(at_one_instant(&apart, tolerance, Timestamp::ZERO), None);
        // Frames before `not_before` are not taken.
        assert_eq!(
            at_one_instant(&times, tolerance, Timestamp::from_ns(101_000_000)),
            None
        );
        // A camera with no frame yet: no shot; one camera alone: its newest.
        assert_eq!(
            at_one_instant(&[at_ms(&[5]), Vec::new()], tolerance, Timestamp::ZERO),
            None
        );
        assert_eq!(
            at_one_instant(&[at_ms(&[5, 9])], tolerance, Timestamp::ZERO),
            Some(vec![1])
        );
    }
}
