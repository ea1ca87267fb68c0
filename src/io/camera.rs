//! A ceiling webcam captured over V4L2 on its own thread, as a [`FrameSource`].
//!
//! **Format negotiation is explicit.** UVC webcams start in whatever mode the last program left,
//! and many default to YUYV at 5 Hz when asked for 4K; a driver adjusts a `VIDIOC_S_FMT` request to
//! the nearest mode it has without failing. So [`V4l2Camera::open`] asks for MJPEG at the configured
//! size (`VIDIOC_S_FMT`), sets the frame interval (`VIDIOC_S_PARM`, `timeperframe = 1/rate`), reads
//! back what the driver granted and refuses, before streaming starts, anything that is not MJPEG at
//! the requested size ([`CameraError::WrongFormat`]). A slower rate is refused too
//! ([`CameraError::RateTooLow`]) unless [`CameraConfig::accept_lower_rate`] is set; then it is
//! accepted and shown in the [`CameraStatus::Connected`] status ([`Negotiated::rate_shortfall`]).
//! Sources: the V4L2 API specification, sections "VIDIOC_G_FMT, VIDIOC_S_FMT, VIDIOC_TRY_FMT",
//! "VIDIOC_G_PARM, VIDIOC_S_PARM" and "Streaming I/O (Memory Mapping)"; the capture goes through
//! the pure-Rust `linuxvideo` crate (mmap buffers), waiting for frames with `poll(2)` so the thread
//! can notice a stall or a stop request.
//!
//! **Timestamps.** Each frame is stamped with the runtime's [`Clock`] when it is dequeued (after the
//! copy out of the mmap buffer, well under a millisecond for a 4K MJPEG frame). The driver's own
//! buffer timestamp (`v4l2_buffer.timestamp`, start of frame on uvcvideo) is not exposed by
//! `linuxvideo` 0.3, so only the dequeue stamp is kept; its latency against the exposure is a
//! constant the calibration of the camera delay absorbs.
//!
//! **Queue.** Frames go into a ring of [`CameraConfig::queue_capacity`] frames (default
//! [`DEFAULT_QUEUE_FRAMES`]): when it is full the *oldest* frame is dropped and counted
//! ([`CameraCapture::dropped_frames`]), because a vision pipeline that falls behind wants the newest
//! picture, not a backlog. Sequence numbers count every frame dequeued from the driver, dropped and
//! driver-flagged corrupt ones included, so a gap in [`Frame::sequence`] shows a loss.
//!
//! **Recovery.** No frame for [`CameraConfig::stall_timeout`] on the runtime clock is a stall
//! ([`CameraStatus::Stalled`]); a failed read (unplug: `ENODEV`) is an outage
//! ([`CameraStatus::Outage`]). Either way the device is closed and reopened by its configured path
//! — a `/dev/v4l/by-id/…` symlink follows the camera to its new node — with back-off from
//! [`CameraConfig::backoff_initial`] doubling to [`CameraConfig::backoff_max`], as the serial reader
//! does ([`crate::io::serial`]), and every reopen negotiates the format again.
//!
//! MJPEG frames usually omit the Huffman tables (DHT) and rely on the standard ones; they are passed
//! on exactly as captured, and the decoder supplies the tables.

use std::collections::VecDeque;
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::Duration as StdDuration;

use linuxvideo::format::{PixFormat, PixelFormat as V4l2PixelFormat};
use linuxvideo::stream::ReadStream;
use linuxvideo::{CapabilityFlags, Device, Fract};
use rustix::event::{PollFd, PollFlags, Timespec};
use rustix::io::Errno;

use crate::hardware::{CameraId, Frame, FrameSource, PixelFormat, SeamError};
use crate::time::{Clock, Duration, Timestamp};

/// The ceiling cameras' mode: 4K UHD.
pub const DEFAULT_WIDTH_PX: u32 = 3840;
/// The ceiling cameras' mode: 4K UHD.
pub const DEFAULT_HEIGHT_PX: u32 = 2160;
/// The ceiling cameras' frame rate.
pub const DEFAULT_RATE_HZ: u32 = 30;
/// Frames held for the consumer: the one it is about to take and the newest.
pub const DEFAULT_QUEUE_FRAMES: usize = 2;
/// No frame for this long is a stall: 30 frame periods at 30 Hz.
pub const DEFAULT_STALL_TIMEOUT: StdDuration = StdDuration::from_secs(1);
/// First pause before a reopen.
pub const DEFAULT_BACKOFF_INITIAL: StdDuration = StdDuration::from_millis(100);
/// Longest pause between reopens, as the serial reader.
pub const DEFAULT_BACKOFF_MAX: StdDuration = StdDuration::from_secs(3);
/// Status changes the runtime may fall behind by before further ones are dropped; the current
/// status ([`CameraCapture::status`]) is always right.
pub const STATUS_QUEUE: usize = 64;
/// How long one wait for a frame blocks before the thread checks for a stall or a stop request.
const WAIT_STEP: StdDuration = StdDuration::from_millis(50);
/// How long one slice of a back-off sleep lasts, so a stop request is noticed promptly.
const SLEEP_STEP: StdDuration = StdDuration::from_millis(20);
/// The longest a source's capture stamp may lie before the frame's dequeue to be taken as its
/// capture time.
pub const MAX_SOURCE_DELAY: Duration = Duration::from_ms(2000);
/// A granted rate within this fraction of the request counts as the request (29.97 Hz for 30 Hz).
const RATE_TOLERANCE: f64 = 0.01;

/// A V4L2 pixel format code (fourcc), e.g. `MJPG`.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct FourCc(pub [u8; 4]);

impl FourCc {
    /// Motion JPEG: a JPEG per frame, usually without Huffman tables.
    pub const MJPG: FourCc = FourCc(*b"MJPG");
    /// JFIF JPEG stills; the same bytes as MJPEG for this purpose.
    pub const JPEG: FourCc = FourCc(*b"JPEG");
    /// Packed YUV 4:2:2, many webcams' default.
    pub const YUYV: FourCc = FourCc(*b"YUYV");

    /// Whether frames in this format are JPEG images.
    pub fn is_jpeg(self) -> bool {
        self == Self::MJPG || self == Self::JPEG
    }
}

impl fmt::Display for FourCc {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for &byte in &self.0 {
            let shown = if byte.is_ascii_graphic() || byte == b' ' {
                char::from(byte)
            } else {
                '?'
            };
            write!(f, "{shown}")?;
        }
        Ok(())
    }
}

impl fmt::Debug for FourCc {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "FourCc({self})")
    }
}

/// Seconds per frame as V4L2 states it (`timeperframe`): `numerator / denominator` s.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameInterval {
    /// Seconds per frame, numerator.
    pub numerator: u32,
    /// Seconds per frame, denominator: the rate in Hz when the numerator is 1.
    pub denominator: u32,
}

impl FrameInterval {
    /// The interval of `rate_hz` frames per second.
    pub fn from_rate_hz(rate_hz: u32) -> Self {
        Self {
            numerator: 1,
            denominator: rate_hz,
        }
    }

    /// Frames per second; `None` for a zero interval (a driver that does not say).
    pub fn rate_hz(self) -> Option<f64> {
        (self.numerator != 0).then(|| f64::from(self.denominator) / f64::from(self.numerator))
    }
}

/// A capture format: pixel code, size and frame interval (`None`: the driver does not report one).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct VideoFormat {
    pub fourcc: FourCc,
    pub width_px: u32,
    pub height_px: u32,
    pub frame_interval: Option<FrameInterval>,
}

impl VideoFormat {
    /// MJPEG at `width_px` × `height_px` and `rate_hz`.
    pub fn mjpeg(width_px: u32, height_px: u32, rate_hz: u32) -> Self {
        Self {
            fourcc: FourCc::MJPG,
            width_px,
            height_px,
            frame_interval: Some(FrameInterval::from_rate_hz(rate_hz)),
        }
    }

    /// Frames per second, if known.
    pub fn rate_hz(&self) -> Option<f64> {
        self.frame_interval.and_then(FrameInterval::rate_hz)
    }
}

impl fmt::Display for VideoFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {}x{}", self.fourcc, self.width_px, self.height_px)?;
        match self.rate_hz() {
            Some(rate_hz) if rate_hz == rate_hz.round() => write!(f, " at {rate_hz:.0} Hz"),
            Some(rate_hz) => write!(f, " at {rate_hz:.3} Hz"),
            None => write!(f, " at an unreported rate"),
        }
    }
}

/// What to ask the driver for, and whether a slower rate will do.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FormatRequest {
    pub format: VideoFormat,
    /// Accept a granted rate below the requested one (shown in the status) instead of refusing it.
    pub accept_lower_rate: bool,
}

impl FormatRequest {
    /// Checks what the driver of `device` granted against this request.
    pub fn accept(&self, device: &Path, granted: VideoFormat) -> Result<Negotiated, CameraError> {
        let requested = self.format;
        // MJPG and JPEG deliver the same bytes: either satisfies a request for the other.
        let is_requested_coding = granted.fourcc == requested.fourcc
            || (granted.fourcc.is_jpeg() && requested.fourcc.is_jpeg());
        if !is_requested_coding
            || granted.width_px != requested.width_px
            || granted.height_px != requested.height_px
        {
            return Err(CameraError::WrongFormat {
                path: device.display().to_string(),
                requested,
                granted,
            });
        }
        let negotiated = Negotiated { requested, granted };
        if negotiated.rate_is_lower() && !self.accept_lower_rate {
            return Err(CameraError::RateTooLow {
                path: device.display().to_string(),
                requested,
                granted,
            });
        }
        Ok(negotiated)
    }
}

/// The format a device runs at, beside the one requested.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Negotiated {
    /// What was asked for.
    pub requested: VideoFormat,
    /// What the driver set: the format frames arrive in.
    pub granted: VideoFormat,
}

impl Negotiated {
    /// Whether the granted rate is unknown or more than [`RATE_TOLERANCE`] below the requested one.
    pub fn rate_is_lower(&self) -> bool {
        match (self.requested.rate_hz(), self.granted.rate_hz()) {
            (Some(requested), Some(granted)) => granted < requested * (1.0 - RATE_TOLERANCE),
            (Some(_), None) => true,
            (None, _) => false,
        }
    }

    /// The warning to show when the camera runs slower than requested.
    pub fn rate_shortfall(&self) -> Option<String> {
        self.rate_is_lower().then(|| {
            format!(
                "running at {}, below the requested {}",
                self.granted, self.requested
            )
        })
    }
}

/// Why a camera cannot be opened or read.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    #[error(
        "camera {path}: no such device (is it plugged in? `v4l2-ctl --list-devices` lists them)"
    )]
    NotFound { path: String },
    #[error(
        "camera {path}: permission denied (add the user to the `video` group or fix the udev rule)"
    )]
    PermissionDenied { path: String },
    #[error(
        "camera {path}: device busy (another program is streaming from it; `fuser {path}` names it)"
    )]
    Busy { path: String },
    #[error("camera {path}: nothing listens there (is its frame source running?)")]
    NotListening { path: String },
    #[error("camera {path}: not a V4L2 video capture device ({reason})")]
    NotACaptureDevice { path: String, reason: String },
    #[error("camera {path}: the driver granted {granted}, not the requested {requested}")]
    WrongFormat {
        path: String,
        requested: VideoFormat,
        granted: VideoFormat,
    },
    #[error(
        "camera {path}: the driver granted {granted}, slower than the requested {requested} \
         (set accept_lower_rate to run at the granted rate)"
    )]
    RateTooLow {
        path: String,
        requested: VideoFormat,
        granted: VideoFormat,
    },
    #[error("camera {path}: disconnected ({reason})")]
    Disconnected { path: String, reason: String },
    #[error("camera {path}: {operation} failed: {source}")]
    Io {
        path: String,
        operation: &'static str,
        source: std::io::Error,
    },
    #[error("camera configuration: {problem}")]
    InvalidConfig { problem: String },
    #[error("camera {path}: cannot start the capture thread: {source}")]
    Thread {
        path: String,
        source: std::io::Error,
    },
}

impl CameraError {
    /// The error of a failed system call `operation` on the device at `path`, by its errno.
    pub fn from_io(path: &Path, operation: &'static str, error: std::io::Error) -> Self {
        let path = path.display().to_string();
        match Errno::from_io_error(&error) {
            Some(Errno::NOENT) => Self::NotFound { path },
            Some(Errno::ACCESS | Errno::PERM) => Self::PermissionDenied { path },
            Some(Errno::BUSY) => Self::Busy { path },
            Some(Errno::NODEV | Errno::NXIO) => Self::Disconnected {
                path,
                reason: format!("{operation}: {error}"),
            },
            Some(Errno::NOTTY) => Self::NotACaptureDevice {
                path,
                reason: format!("{operation}: {error}"),
            },
            _ => Self::Io {
                path,
                operation,
                source: error,
            },
        }
    }
}

/// How to reach and keep one camera.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraConfig {
    pub camera: CameraId,
    /// The device node, or a stable symlink to it (`/dev/v4l/by-id/usb-…-video-index0`).
    pub device: PathBuf,
    /// Requested frame width; the granted one must equal it.
    pub width_px: u32,
    /// Requested frame height; the granted one must equal it.
    pub height_px: u32,
    /// Requested frames per second.
    pub rate_hz: u32,
    /// Run at a lower rate than `rate_hz` if that is all the driver grants, instead of refusing.
    pub accept_lower_rate: bool,
    /// Frames held for the consumer before the oldest is dropped; at least 1.
    pub queue_capacity: usize,
    /// No frame for this long (on the runtime clock) is a stall: the device is reopened.
    pub stall_timeout: StdDuration,
    /// First pause before a reopen; doubled after each failed one.
    pub backoff_initial: StdDuration,
    /// Longest pause between reopens.
    pub backoff_max: StdDuration,
    /// The runtime clock's zero on CLOCK_MONOTONIC, ns: with it, a frame its source stamps
    /// ([`SourceStamp`]) is placed at its capture instead of its dequeue.
    pub clock_origin_monotonic_ns: Option<i64>,
}

impl CameraConfig {
    /// `device` as `camera` in the ceiling cameras' mode: MJPEG 3840×2160 at 30 Hz.
    pub fn new(camera: CameraId, device: impl Into<PathBuf>) -> Self {
        Self {
            camera,
            device: device.into(),
            width_px: DEFAULT_WIDTH_PX,
            height_px: DEFAULT_HEIGHT_PX,
            rate_hz: DEFAULT_RATE_HZ,
            accept_lower_rate: false,
            queue_capacity: DEFAULT_QUEUE_FRAMES,
            stall_timeout: DEFAULT_STALL_TIMEOUT,
            backoff_initial: DEFAULT_BACKOFF_INITIAL,
            backoff_max: DEFAULT_BACKOFF_MAX,
            clock_origin_monotonic_ns: None,
        }
    }

    /// The format request this configuration makes.
    pub fn request(&self) -> FormatRequest {
        FormatRequest {
            format: VideoFormat::mjpeg(self.width_px, self.height_px, self.rate_hz),
            accept_lower_rate: self.accept_lower_rate,
        }
    }

    fn validate(&self) -> Result<(), CameraError> {
        let problem = if self.width_px == 0 || self.height_px == 0 {
            format!(
                "size {}x{} px must be positive",
                self.width_px, self.height_px
            )
        } else if self.rate_hz == 0 {
            "rate_hz must be at least 1".to_owned()
        } else if self.queue_capacity == 0 {
            "queue_capacity must hold at least 1 frame".to_owned()
        } else if self.stall_timeout.is_zero() {
            "stall_timeout must be positive".to_owned()
        } else {
            return Ok(());
        };
        Err(CameraError::InvalidConfig { problem })
    }
}

/// One frame as a device delivered it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CapturedFrame {
    /// The bytes the driver filled (`bytesused`), as delivered: a JPEG for MJPEG.
    pub data: Arc<[u8]>,
    /// The driver flagged the buffer (`V4L2_BUF_FLAG_ERROR`): its data may be damaged.
    pub is_corrupt: bool,
    /// When and as which frame the source says it captured it: its CLOCK_MONOTONIC, ns, and its
    /// count of frames before it (a frame stream's; `linuxvideo` does not expose the V4L2 buffer's).
    pub source: Option<SourceStamp>,
}

/// A frame's capture time and sequence number as its source gives them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SourceStamp {
    /// The source's CLOCK_MONOTONIC at capture, ns (shared by every process on one machine).
    pub t_monotonic_ns: i64,
    pub sequence: u64,
}

/// The seam under [`CameraCapture`]: a camera that can be opened, read and closed again.
pub trait CaptureDevice: Send {
    /// The device as configured, for messages.
    fn path(&self) -> &Path;
    /// Opens the device, negotiates `request` and starts streaming. A granted format the request
    /// does not [accept](FormatRequest::accept) is refused before streaming starts.
    fn open(&mut self, request: &FormatRequest) -> Result<Negotiated, CameraError>;
    /// The next frame, waiting at most `timeout`; `Ok(None)` when none came in time.
    fn next_frame(&mut self, timeout: StdDuration) -> Result<Option<CapturedFrame>, CameraError>;
    /// Stops streaming and closes the device; a later [`open`](Self::open) starts afresh.
    fn close(&mut self);
}

/// A V4L2 capture device (a UVC webcam) through `linuxvideo`.
pub struct V4l2Camera {
    path: PathBuf,
    stream: Option<ReadStream>,
}

impl V4l2Camera {
    /// The camera at `path`; nothing is opened yet.
    pub fn new(path: impl Into<PathBuf>) -> Self {
        Self {
            path: path.into(),
            stream: None,
        }
    }

    fn io_error(&self, operation: &'static str) -> impl FnOnce(std::io::Error) -> CameraError {
        let path = self.path.clone();
        move |e| CameraError::from_io(&path, operation, e)
    }

    /// `VIDIOC_S_PARM` with the requested interval; `None` if the driver cannot set or report one.
    fn set_frame_interval(
        &self,
        capture: &linuxvideo::VideoCaptureDevice,
        requested: Option<FrameInterval>,
    ) -> Result<Option<FrameInterval>, CameraError> {
        let Some(requested) = requested.filter(|i| i.denominator != 0) else {
            return Ok(None);
        };
        let fract = Fract::new(requested.numerator, requested.denominator);
        match capture.set_frame_interval(fract) {
            Ok(granted) => Ok(Some(FrameInterval {
                numerator: granted.numerator(),
                denominator: granted.denominator(),
            })
            .filter(|i| i.numerator != 0 && i.denominator != 0)),
            Err(e) if matches!(Errno::from_io_error(&e), Some(Errno::NOTTY | Errno::INVAL)) => {
                Ok(None)
            }
            Err(e) => Err(self.io_error("VIDIOC_S_PARM")(e)),
        }
    }
}

/// The MJPEG frame sizes a V4L2 device offers.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum MjpegSizes {
    /// Each size, as (width, height).
    Discrete(Vec<(u32, u32)>),
    /// Any size from `min` to `max` in `step`s (a continuous range has steps of 1).
    Range {
        min: (u32, u32),
        max: (u32, u32),
        step: (u32, u32),
    },
}

impl MjpegSizes {
    /// Whether `width` × `height` is offered.
    pub fn offers(&self, width_px: u32, height_px: u32) -> bool {
        match self {
            Self::Discrete(sizes) => sizes.contains(&(width_px, height_px)),
            Self::Range { min, max, step } => {
                let on = |v: u32, lo: u32, hi: u32, step: u32| {
                    (lo..=hi).contains(&v) && (v - lo).is_multiple_of(step.max(1))
                };
                on(width_px, min.0, max.0, step.0) && on(height_px, min.1, max.1, step.1)
            }
        }
    }
}

impl fmt::Display for MjpegSizes {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Discrete(sizes) => {
                let listed: Vec<String> = sizes.iter().map(|(w, h)| format!("{w}x{h}")).collect();
                f.write_str(&listed.join(", "))
            }
            Self::Range { min, max, step } => write!(
                f,
                "{}x{} to {}x{} in steps of {}x{}",
                min.0, min.1, max.0, max.1, step.0, step.1
            ),
        }
    }
}

/// The MJPEG frame sizes the V4L2 device at `path` offers (`VIDIOC_ENUM_FRAMESIZES`).
///
/// # Errors
///
/// [`CameraError`] for a device that cannot be opened or does not enumerate MJPEG sizes.
pub fn mjpeg_sizes(path: &Path) -> Result<MjpegSizes, CameraError> {
    let device = Device::open(path).map_err(|e| CameraError::from_io(path, "open", e))?;
    let sizes = device
        .frame_sizes(V4l2PixelFormat::MJPG)
        .map_err(|e| CameraError::from_io(path, "VIDIOC_ENUM_FRAMESIZES (MJPEG)", e))?;
    Ok(match sizes {
        linuxvideo::format::FrameSizes::Discrete(sizes) => {
            MjpegSizes::Discrete(sizes.iter().map(|s| (s.width(), s.height())).collect())
        }
        linuxvideo::format::FrameSizes::Stepwise(range) => MjpegSizes::Range {
            min: (range.min_width(), range.min_height()),
            max: (range.max_width(), range.max_height()),
            step: (range.step_width(), range.step_height()),
        },
        linuxvideo::format::FrameSizes::Continuous(range) => MjpegSizes::Range {
            min: (range.min_width(), range.min_height()),
            max: (range.max_width(), range.max_height()),
            step: (1, 1),
        },
    })
}

impl CaptureDevice for V4l2Camera {
    fn path(&self) -> &Path {
        &self.path
    }

    fn open(&mut self, request: &FormatRequest) -> Result<Negotiated, CameraError> {
        self.close();
        let device = Device::open(&self.path).map_err(self.io_error("open"))?;
        let capabilities = device
            .capabilities()
            .map_err(self.io_error("VIDIOC_QUERYCAP"))?
            .device_capabilities();
        if !capabilities.contains(CapabilityFlags::VIDEO_CAPTURE | CapabilityFlags::STREAMING) {
            return Err(CameraError::NotACaptureDevice {
                path: self.path.display().to_string(),
                reason: format!("it offers {capabilities:?}, not video capture with streaming"),
            });
        }
        let wanted = request.format;
        let pixel_format = V4l2PixelFormat::from_fourcc(wanted.fourcc.0);
        let capture = device
            .video_capture(PixFormat::new(
                wanted.width_px,
                wanted.height_px,
                pixel_format,
            ))
            .map_err(self.io_error("VIDIOC_S_FMT"))?;
        let frame_interval = self.set_frame_interval(&capture, wanted.frame_interval)?;
        let granted_pix = capture.format();
        let granted = VideoFormat {
            fourcc: FourCc(granted_pix.pixel_format().as_fourcc()),
            width_px: granted_pix.width(),
            height_px: granted_pix.height(),
            frame_interval,
        };
        let negotiated = request.accept(&self.path, granted)?;
        let stream = capture
            .into_stream()
            .map_err(self.io_error("start streaming (VIDIOC_REQBUFS, VIDIOC_STREAMON)"))?;
        self.stream = Some(stream);
        Ok(negotiated)
    }

    fn next_frame(&mut self, timeout: StdDuration) -> Result<Option<CapturedFrame>, CameraError> {
        let Some(stream) = self.stream.as_mut() else {
            return Err(CameraError::Disconnected {
                path: self.path.display().to_string(),
                reason: "the device is not open".to_owned(),
            });
        };
        let timespec = Timespec {
            tv_sec: i64::try_from(timeout.as_secs()).unwrap_or(i64::MAX),
            tv_nsec: timeout.subsec_nanos().into(),
        };
        let revents = {
            let mut fds = [PollFd::new(&*stream, PollFlags::IN)];
            match rustix::event::poll(&mut fds, Some(&timespec)) {
                Ok(0) | Err(Errno::INTR) => return Ok(None),
                Ok(_) => fds[0].revents(),
                Err(e) => return Err(CameraError::from_io(&self.path, "poll", e.into())),
            }
        };
        // Without POLLIN a dequeue would block on the blocking descriptor: treat it as a failure.
        if !revents.contains(PollFlags::IN) {
            return Err(CameraError::Disconnected {
                path: self.path.display().to_string(),
                reason: format!("poll reported {revents:?} without a frame"),
            });
        }
        let path = self.path.clone();
        stream
            .dequeue(|buffer| {
                Ok(CapturedFrame {
                    data: Arc::from(&*buffer),
                    is_corrupt: buffer.is_error(),
                    source: None,
                })
            })
            .map(Some)
            .map_err(|e| CameraError::from_io(&path, "VIDIOC_DQBUF", e))
    }

    fn close(&mut self) {
        // Dropping the stream turns streaming off, unmaps the buffers and closes the descriptor.
        self.stream = None;
    }
}

/// What the capture thread reports.
#[derive(Clone, Debug, PartialEq)]
pub enum CameraStatus {
    /// The device streams at the negotiated format (first time or again after a stall or outage).
    Connected {
        t: Timestamp,
        device: String,
        negotiated: Negotiated,
    },
    /// No frame came for `silent_for`; the device is being reopened.
    Stalled { t: Timestamp, silent_for: Duration },
    /// The device failed or cannot be opened; the thread keeps trying with back-off.
    Outage { t: Timestamp, reason: String },
}

/// The frames waiting for the consumer, newest last.
struct FrameRing {
    frames: VecDeque<Frame>,
    capacity: usize,
}

impl FrameRing {
    /// Adds `frame`; returns whether the oldest frame had to be dropped for it.
    fn push(&mut self, frame: Frame) -> bool {
        let is_full = self.frames.len() >= self.capacity;
        if is_full {
            self.frames.pop_front();
        }
        self.frames.push_back(frame);
        is_full
    }
}

/// What the capture thread and its handle share.
struct Shared {
    ring: Mutex<FrameRing>,
    status: Mutex<CameraStatus>,
    /// Why the stream was lost, until [`FrameSource::poll_frame`] has told the consumer.
    unreported_outage: Mutex<Option<String>>,
    stop: AtomicBool,
    captured: AtomicU64,
    dropped: AtomicU64,
    corrupt: AtomicU64,
}

fn locked<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(PoisonError::into_inner)
}

/// A camera captured on a thread of its own, as a [`FrameSource`] that never blocks.
pub struct CameraCapture {
    camera: CameraId,
    shared: Arc<Shared>,
    status_changes: Receiver<CameraStatus>,
    thread: Option<JoinHandle<()>>,
}

impl CameraCapture {
    /// Opens the V4L2 device of `config` and captures it; frames are stamped with `clock`.
    pub fn spawn_v4l2(config: CameraConfig, clock: Arc<dyn Clock>) -> Result<Self, CameraError> {
        let device = V4l2Camera::new(config.device.clone());
        Self::spawn(config, Box::new(device), clock)
    }

    /// Opens `device` with the format of `config` and captures it on a new thread; frames are
    /// stamped with `clock`. The first open happens here, so a missing, busy or wrongly configured
    /// camera is an error at once; later failures are recovered from on the thread.
    pub fn spawn(
        config: CameraConfig,
        mut device: Box<dyn CaptureDevice>,
        clock: Arc<dyn Clock>,
    ) -> Result<Self, CameraError> {
        config.validate()?;
        let negotiated = device.open(&config.request())?;
        Self::start(config, device, clock, Ok(negotiated))
    }

    /// Like [`Self::spawn`], but a camera that cannot be opened now (missing, busy, in the wrong
    /// format) is no error: it starts in an [`CameraStatus::Outage`] saying why, and the thread
    /// keeps trying with back-off, as after an unplug. What the live run uses: one camera out does
    /// not stop the rest.
    ///
    /// # Errors
    ///
    /// [`CameraError::InvalidConfig`] or [`CameraError::Thread`] only.
    pub fn spawn_retrying(
        config: CameraConfig,
        mut device: Box<dyn CaptureDevice>,
        clock: Arc<dyn Clock>,
    ) -> Result<Self, CameraError> {
        config.validate()?;
        let first = device.open(&config.request()).map_err(|e| e.to_string());
        Self::start(config, device, clock, first)
    }

    fn start(
        config: CameraConfig,
        device: Box<dyn CaptureDevice>,
        clock: Arc<dyn Clock>,
        first_open: Result<Negotiated, String>,
    ) -> Result<Self, CameraError> {
        let (first, granted) = match first_open {
            Ok(negotiated) => (
                CameraStatus::Connected {
                    t: clock.now(),
                    device: resolved_name(device.path()),
                    negotiated,
                },
                negotiated.granted,
            ),
            Err(reason) => (
                CameraStatus::Outage {
                    t: clock.now(),
                    reason,
                },
                config.request().format,
            ),
        };
        let is_streaming = matches!(first, CameraStatus::Connected { .. });
        let (changes, status_changes) = sync_channel(STATUS_QUEUE);
        // A fresh channel has room for the first change.
        let _ = changes.try_send(first.clone());
        let shared = Arc::new(Shared {
            ring: Mutex::new(FrameRing {
                frames: VecDeque::with_capacity(config.queue_capacity),
                capacity: config.queue_capacity,
            }),
            status: Mutex::new(first),
            unreported_outage: Mutex::new(None),
            stop: AtomicBool::new(false),
            captured: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
            corrupt: AtomicU64::new(0),
        });
        let camera = config.camera;
        let path = config.device.display().to_string();
        let worker = Worker {
            backoff: config.backoff_initial,
            config,
            device,
            clock,
            shared: Arc::clone(&shared),
            changes,
            granted,
            sequence: 0,
            source_clock: None,
            last_capture: None,
        };
        let thread = std::thread::Builder::new()
            .name(format!("camera-{}", camera.0))
            .spawn(move || worker.run(is_streaming))
            .map_err(|source| CameraError::Thread { path, source })?;
        Ok(Self {
            camera,
            shared,
            status_changes,
            thread: Some(thread),
        })
    }

    /// The camera's current status.
    pub fn status(&self) -> CameraStatus {
        locked(&self.shared.status).clone()
    }

    /// The next status change not yet taken, oldest first (the first is the initial `Connected`).
    pub fn next_status_change(&self) -> Option<CameraStatus> {
        self.status_changes.try_recv().ok()
    }

    /// Frames dequeued from the device so far, dropped and corrupt ones included: the next
    /// frame's sequence number.
    pub fn captured_frames(&self) -> u64 {
        self.shared.captured.load(Ordering::Acquire)
    }

    /// Frames dropped because the queue was full when a newer one came.
    pub fn dropped_frames(&self) -> u64 {
        self.shared.dropped.load(Ordering::Acquire)
    }

    /// Frames the driver flagged as damaged, which were not passed on.
    pub fn corrupt_frames(&self) -> u64 {
        self.shared.corrupt.load(Ordering::Acquire)
    }
}

impl Drop for CameraCapture {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        if let Some(thread) = self.thread.take() {
            // A panicked capture thread has nothing left to clean up.
            let _ = thread.join();
        }
    }
}

impl FrameSource for CameraCapture {
    fn camera(&self) -> CameraId {
        self.camera
    }

    /// The oldest frame held. Once the held frames are taken, each outage is reported once, with
    /// the reason the stream was lost, even if the camera is back by then: the consumer learns
    /// that frames are missing and why.
    fn poll_frame(&mut self) -> Result<Option<Frame>, SeamError> {
        if let Some(frame) = locked(&self.shared.ring).frames.pop_front() {
            return Ok(Some(frame));
        }
        match locked(&self.shared.unreported_outage).take() {
            Some(reason) => Err(SeamError::Disconnected { reason }),
            None => Ok(None),
        }
    }
}

/// The capture thread: owns the device while it runs.
struct Worker {
    config: CameraConfig,
    device: Box<dyn CaptureDevice>,
    clock: Arc<dyn Clock>,
    shared: Arc<Shared>,
    changes: SyncSender<CameraStatus>,
    /// The format frames are delivered in, from the latest open.
    granted: VideoFormat,
    sequence: u64,
    backoff: StdDuration,
    /// Whether the connection's source stamps on this machine's clock, once its first stamped
    /// frame has told (reset at each open).
    source_clock: Option<bool>,
    last_capture: Option<Timestamp>,
}

impl Worker {
    fn stopping(&self) -> bool {
        self.shared.stop.load(Ordering::Acquire)
    }

    fn run(mut self, is_streaming: bool) {
        if !is_streaming && !self.reopen() {
            return;
        }
        while let Some(failure) = self.stream_until_failure() {
            self.device.close();
            self.report(failure);
            if !self.reopen() {
                break;
            }
        }
        self.device.close();
    }

    /// Reads frames from the open device until it stalls or fails (the status to report) or the
    /// capture is stopped (`None`).
    fn stream_until_failure(&mut self) -> Option<CameraStatus> {
        let stall_timeout = duration_from_std(self.config.stall_timeout);
        let wait = WAIT_STEP.min(self.config.stall_timeout);
        let mut t_last_activity = self.clock.now();
        while !self.stopping() {
            match self.device.next_frame(wait) {
                Ok(Some(captured)) => {
                    let t_dequeued = self.clock.now();
                    t_last_activity = t_dequeued;
                    self.backoff = self.config.backoff_initial;
                    let t_capture = self.capture_time(captured.source, t_dequeued);
                    self.deliver(captured, t_capture);
                }
                Ok(None) => {
                    let t = self.clock.now();
                    let silent_for = t - t_last_activity;
                    if silent_for >= stall_timeout {
                        return Some(CameraStatus::Stalled { t, silent_for });
                    }
                }
                Err(e) => {
                    return Some(CameraStatus::Outage {
                        t: self.clock.now(),
                        reason: e.to_string(),
                    });
                }
            }
        }
        None
    }

    /// When a frame dequeued at `t_dequeued` was captured. Whether a connection's source stamps
    /// on this machine's clock is decided once, by its first stamped frame: a stamp from
    /// [`MAX_SOURCE_DELAY`] before its dequeue up to the dequeue is (CLOCK_MONOTONIC, shared by
    /// every process here), and that connection's frames are placed at their stamps, kept
    /// between the previous frame's capture and their own dequeue; otherwise (no stamp, another
    /// machine's clock, no origin configured) at their dequeue.
    fn capture_time(&mut self, source: Option<SourceStamp>, t_dequeued: Timestamp) -> Timestamp {
        let (Some(origin), Some(stamp)) = (self.config.clock_origin_monotonic_ns, source) else {
            return self.monotonic(t_dequeued, t_dequeued);
        };
        let t = Timestamp::from_ns(stamp.t_monotonic_ns.saturating_sub(origin));
        let trusted = *self.source_clock.get_or_insert_with(|| {
            let delay = t_dequeued - t;
            delay.ns >= 0 && delay <= MAX_SOURCE_DELAY
        });
        if trusted {
            self.monotonic(t, t_dequeued)
        } else {
            self.monotonic(t_dequeued, t_dequeued)
        }
    }

    /// `t` kept from before the previous frame's capture time and after `t_dequeued`.
    fn monotonic(&mut self, t: Timestamp, t_dequeued: Timestamp) -> Timestamp {
        let t = self
            .last_capture
            .map_or(t, |last| t.max(last))
            .min(t_dequeued);
        self.last_capture = Some(t);
        t
    }

    /// Numbers `captured`, and queues it unless the driver flagged it.
    fn deliver(&mut self, captured: CapturedFrame, t_capture: Timestamp) {
        let sequence = self.sequence;
        self.sequence += 1;
        self.shared.captured.store(self.sequence, Ordering::Release);
        if captured.is_corrupt || captured.data.is_empty() {
            self.shared.corrupt.fetch_add(1, Ordering::AcqRel);
            return;
        }
        let frame = Frame {
            camera: self.config.camera,
            sequence,
            t_capture,
            width_px: self.granted.width_px,
            height_px: self.granted.height_px,
            format: PixelFormat::Jpeg,
            source_sequence: captured.source.map(|s| s.sequence),
            data: captured.data,
        };
        if locked(&self.shared.ring).push(frame) {
            self.shared.dropped.fetch_add(1, Ordering::AcqRel);
        }
    }

    /// Reopens the device with back-off until it streams again (true) or the capture is stopped.
    fn reopen(&mut self) -> bool {
        let request = self.config.request();
        loop {
            self.sleep(self.backoff);
            if self.stopping() {
                return false;
            }
            self.backoff = (self.backoff * 2).min(self.config.backoff_max);
            match self.device.open(&request) {
                Ok(negotiated) => {
                    self.granted = negotiated.granted;
                    self.source_clock = None;
                    self.report(CameraStatus::Connected {
                        t: self.clock.now(),
                        device: resolved_name(self.device.path()),
                        negotiated,
                    });
                    return true;
                }
                Err(e) => {
                    let reason = e.to_string();
                    // Report a failed open once, not on every retry, unless the reason changes.
                    let is_new = !matches!(
                        &*locked(&self.shared.status),
                        CameraStatus::Outage { reason: current, .. } if *current == reason
                    );
                    if is_new {
                        self.report(CameraStatus::Outage {
                            t: self.clock.now(),
                            reason,
                        });
                    }
                }
            }
        }
    }

    /// Makes `status` current and queues it as a change (dropped if the runtime is far behind).
    /// The first outage after streaming is kept for the consumer of frames.
    fn report(&self, status: CameraStatus) {
        {
            let mut current = locked(&self.shared.status);
            if let CameraStatus::Outage { reason, .. } = &status
                && !matches!(*current, CameraStatus::Outage { .. })
            {
                *locked(&self.shared.unreported_outage) = Some(reason.clone());
            }
            *current = status.clone();
        }
        let _ = self.changes.try_send(status);
    }

    /// Sleeps `total`, waking early when asked to stop.
    fn sleep(&self, total: StdDuration) {
        let mut slept = StdDuration::ZERO;
        while slept < total && !self.stopping() {
            let step = SLEEP_STEP.min(total - slept);
            std::thread::sleep(step);
            slept += step;
        }
    }
}

fn duration_from_std(d: StdDuration) -> Duration {
    Duration::from_ns(i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
}

/// The device a path leads to (a by-id symlink resolved), for the log.
fn resolved_name(path: &Path) -> String {
    std::fs::canonicalize(path)
        .unwrap_or_else(|_| path.to_path_buf())
        .display()
        .to_string()
}

/// A camera in memory, for tests and dry runs: frames are pushed through its
/// [`FakeCameraHandle`], which can also unplug it and change the format its "driver" grants.
pub struct FakeCamera {
    path: PathBuf,
    shared: Arc<FakeShared>,
}

/// Controls a [`FakeCamera`] from outside the capture thread.
#[derive(Clone)]
pub struct FakeCameraHandle {
    shared: Arc<FakeShared>,
}

struct FakeShared {
    state: Mutex<FakeState>,
    changed: Condvar,
}

struct FakeState {
    granted: VideoFormat,
    pending: VecDeque<CapturedFrame>,
    is_plugged: bool,
    is_open: bool,
    open_attempts: u64,
    opens: u64,
}

impl FakeCamera {
    /// A plugged-in fake at `path` whose driver grants `granted` whatever is asked.
    pub fn new(path: impl Into<PathBuf>, granted: VideoFormat) -> (Self, FakeCameraHandle) {
        let shared = Arc::new(FakeShared {
            state: Mutex::new(FakeState {
                granted,
                pending: VecDeque::new(),
                is_plugged: true,
                is_open: false,
                open_attempts: 0,
                opens: 0,
            }),
            changed: Condvar::new(),
        });
        let handle = FakeCameraHandle {
            shared: Arc::clone(&shared),
        };
        (
            Self {
                path: path.into(),
                shared,
            },
            handle,
        )
    }

    fn path_text(&self) -> String {
        self.path.display().to_string()
    }
}

impl CaptureDevice for FakeCamera {
    fn path(&self) -> &Path {
        &self.path
    }

    fn open(&mut self, request: &FormatRequest) -> Result<Negotiated, CameraError> {
        let mut state = locked(&self.shared.state);
        state.open_attempts += 1;
        state.is_open = false;
        if !state.is_plugged {
            return Err(CameraError::NotFound {
                path: self.path_text(),
            });
        }
        let negotiated = request.accept(&self.path, state.granted)?;
        state.is_open = true;
        state.opens += 1;
        Ok(negotiated)
    }

    fn next_frame(&mut self, timeout: StdDuration) -> Result<Option<CapturedFrame>, CameraError> {
        let state = locked(&self.shared.state);
        let (mut state, _) = self
            .shared
            .changed
            .wait_timeout_while(state, timeout, |s| s.is_plugged && s.pending.is_empty())
            .unwrap_or_else(PoisonError::into_inner);
        if !state.is_plugged {
            state.is_open = false;
            return Err(CameraError::Disconnected {
                path: self.path_text(),
                reason: "unplugged".to_owned(),
            });
        }
        if !state.is_open {
            return Err(CameraError::Disconnected {
                path: self.path_text(),
                reason: "the device is not open".to_owned(),
            });
        }
        Ok(state.pending.pop_front())
    }

    fn close(&mut self) {
        locked(&self.shared.state).is_open = false;
    }
}

impl FakeCameraHandle {
    fn update(&self, change: impl FnOnce(&mut FakeState)) {
        change(&mut locked(&self.shared.state));
        self.shared.changed.notify_all();
    }

    /// Makes a frame with `data` available; frames pushed while closed wait for the next open, and
    /// frames pushed while unplugged are lost.
    pub fn push_frame(&self, data: impl Into<Arc<[u8]>>) {
        let frame = CapturedFrame {
            data: data.into(),
            is_corrupt: false,
            source: None,
        };
        self.update(|s| {
            if s.is_plugged {
                s.pending.push_back(frame);
            }
        });
    }

    /// Makes a frame available that its source stamped (as a frame stream's are).
    pub fn push_stamped_frame(&self, data: impl Into<Arc<[u8]>>, stamp: SourceStamp) {
        let frame = CapturedFrame {
            data: data.into(),
            is_corrupt: false,
            source: Some(stamp),
        };
        self.update(|s| {
            if s.is_plugged {
                s.pending.push_back(frame);
            }
        });
    }

    /// Makes a frame available that the driver flagged as damaged.
    pub fn push_corrupt_frame(&self, data: impl Into<Arc<[u8]>>) {
        let frame = CapturedFrame {
            data: data.into(),
            is_corrupt: true,
            source: None,
        };
        self.update(|s| s.pending.push_back(frame));
    }

    /// Pulls the plug: pending frames are lost, the next read fails, opens fail until
    /// [`plug_in`](Self::plug_in).
    pub fn unplug(&self) {
        self.update(|s| {
            s.is_plugged = false;
            s.pending.clear();
        });
    }

    /// Plugs the camera back in.
    pub fn plug_in(&self) {
        self.update(|s| s.is_plugged = true);
    }

    /// Changes what the driver grants at the next open.
    pub fn set_granted(&self, granted: VideoFormat) {
        self.update(|s| s.granted = granted);
    }

    /// Opens tried so far, failed ones included.
    pub fn open_attempts(&self) -> u64 {
        locked(&self.shared.state).open_attempts
    }

    /// Successful opens so far.
    pub fn opens(&self) -> u64 {
        locked(&self.shared.state).opens
    }

    /// Whether the device is open now.
    pub fn is_open(&self) -> bool {
        locked(&self.shared.state).is_open
    }

    /// Frames pushed and not yet read.
    pub fn pending_frames(&self) -> usize {
        locked(&self.shared.state).pending.len()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::time::VirtualClock;

    const FAKE_PATH: &str = "/dev/v4l/by-id/usb-fake-ceiling-west-video-index0";
    /// Polling rounds before a wait gives up (× [`POLL_STEP`]: 20 s, far beyond any healthy run).
    const PATIENCE_ROUNDS: u32 = 4000;
    const POLL_STEP: StdDuration = StdDuration::from_millis(5);

    fn granted_4k() -> VideoFormat {
        VideoFormat::mjpeg(3840, 2160, 30)
    }

    /// A small stand-in for a JPEG frame: SOI, a tag, EOI.
    fn jpeg_bytes(tag: u8) -> Vec<u8> {
        vec![0xFF, 0xD8, tag, 0xFF, 0xD9]
    }

    fn fast_config() -> CameraConfig {
        let mut config = CameraConfig::new(CameraId(3), FAKE_PATH);
        config.backoff_initial = StdDuration::from_millis(5);
        config.backoff_max = StdDuration::from_millis(20);
        config
    }

    fn start(config: CameraConfig) -> (CameraCapture, FakeCameraHandle, VirtualClock) {
        let (camera, handle) = FakeCamera::new(FAKE_PATH, granted_4k());
        let clock = VirtualClock::new(Timestamp::ZERO);
        let capture =
            CameraCapture::spawn(config, Box::new(camera), Arc::new(clock.clone())).unwrap();
        (capture, handle, clock)
    }

    fn wait_until(what: &str, mut done: impl FnMut() -> bool) {
        for _ in 0..PATIENCE_ROUNDS {
            if done() {
                return;
            }
            std::thread::sleep(POLL_STEP);
        }
        panic!("gave up waiting for {what}");
    }

    fn next_frame(capture: &mut CameraCapture) -> Frame {
        let mut frame = None;
        wait_until("a frame", || {
            frame = capture.poll_frame().unwrap();
            frame.is_some()
        });
        frame.unwrap()
    }

    /// Status changes up to and including the first that `is_last` accepts.
    fn changes_until(
        capture: &CameraCapture,
        mut is_last: impl FnMut(&CameraStatus) -> bool,
    ) -> Vec<CameraStatus> {
        let mut seen = Vec::new();
        wait_until("a status change", || {
            while let Some(change) = capture.next_status_change() {
                let finished = is_last(&change);
                seen.push(change);
                if finished {
                    return true;
                }
            }
            false
        });
        seen
    }

    #[test]
    fn frames_flow_in_sequence_stamped_with_the_runtime_clock() {
        let (mut capture, camera, clock) = start(fast_config());
        assert_eq!(capture.camera(), CameraId(3));
        for i in 0..5u8 {
            let t = Timestamp::from_ms(1000 + 33 * i64::from(i));
            clock.advance_to(t);
            camera.push_frame(jpeg_bytes(i));
            let frame = next_frame(&mut capture);
            assert_eq!(frame.sequence, u64::from(i));
            assert_eq!(frame.t_capture, t);
            assert_eq!(&*frame.data, &jpeg_bytes(i)[..]);
            assert_eq!((frame.width_px, frame.height_px), (3840, 2160));
            assert_eq!(frame.format, PixelFormat::Jpeg);
            assert_eq!(frame.camera, CameraId(3));
        }
        assert_eq!(capture.poll_frame().unwrap(), None);
        assert_eq!(capture.dropped_frames(), 0);
        assert_eq!(capture.captured_frames(), 5);
        assert!(matches!(
            capture.next_status_change(),
            Some(CameraStatus::Connected { .. })
        ));
    }

    #[test]
    fn offered_sizes_are_discrete_or_a_stepped_range() {
        let discrete = MjpegSizes::Discrete(vec![(3840, 2160), (1920, 1080)]);
        assert!(discrete.offers(1920, 1080));
        assert!(!discrete.offers(1280, 720));
        assert_eq!(discrete.to_string(), "3840x2160, 1920x1080");
        let range = MjpegSizes::Range {
            min: (320, 240),
            max: (3840, 2160),
            step: (16, 8),
        };
        assert!(range.offers(960, 544));
        assert!(!range.offers(961, 544), "off the step");
        assert!(!range.offers(4096, 2160), "beyond the range");
        assert_eq!(range.to_string(), "320x240 to 3840x2160 in steps of 16x8");
    }

    #[test]
    fn a_sources_stamps_are_taken_when_its_first_one_is_on_this_machines_clock() {
        // The runtime's zero is at 50 s on CLOCK_MONOTONIC.
        let origin_ns = 50_000_000_000;
        let stamp = |t_ms: i64, sequence| SourceStamp {
            t_monotonic_ns: origin_ns + t_ms * 1_000_000,
            sequence,
        };
        let mut config = fast_config();
        config.clock_origin_monotonic_ns = Some(origin_ns);
        let (mut capture, camera, clock) = start(config.clone());
        clock.advance_to(Timestamp::from_ms(1000));
        // 40 ms before its dequeue: this machine's clock; its stamps place its frames from now on.
        camera.push_stamped_frame(jpeg_bytes(0), stamp(960, 7));
        let frame = next_frame(&mut capture);
        assert_eq!(frame.t_capture, Timestamp::from_ms(960));
        assert_eq!(frame.source_sequence, Some(7));
        clock.advance_to(Timestamp::from_ms(1100));
        // A stamp before the previous frame's is held at it: capture times never go back.
        camera.push_stamped_frame(jpeg_bytes(1), stamp(900, 8));
        assert_eq!(next_frame(&mut capture).t_capture, Timestamp::from_ms(960));
        // A stamp after its dequeue is held at the dequeue.
        camera.push_stamped_frame(jpeg_bytes(2), stamp(1500, 9));
        assert_eq!(next_frame(&mut capture).t_capture, Timestamp::from_ms(1100));
        drop(capture);

        // A source whose first stamp is 10 s off is another machine's: its frames are placed at
        // their dequeue, however near later stamps come.
        let (mut capture, camera, clock) = start(config);
        clock.advance_to(Timestamp::from_ms(20_000));
        camera.push_stamped_frame(jpeg_bytes(0), stamp(10_000, 0));
        assert_eq!(
            next_frame(&mut capture).t_capture,
            Timestamp::from_ms(20_000)
        );
        clock.advance_to(Timestamp::from_ms(20_100));
        camera.push_stamped_frame(jpeg_bytes(1), stamp(20_090, 1));
        assert_eq!(
            next_frame(&mut capture).t_capture,
            Timestamp::from_ms(20_100)
        );
    }

    #[test]
    fn a_slow_consumer_gets_the_newest_frames_and_the_oldest_are_counted_as_dropped() {
        let (mut capture, camera, _clock) = start(fast_config());
        for i in 0..10u8 {
            camera.push_frame(jpeg_bytes(i));
        }
        wait_until("all ten frames dequeued", || {
            capture.captured_frames() == 10
        });
        let first = capture.poll_frame().unwrap().unwrap();
        let second = capture.poll_frame().unwrap().unwrap();
        assert_eq!((first.sequence, second.sequence), (8, 9));
        assert_eq!(&*second.data, &jpeg_bytes(9)[..]);
        assert_eq!(capture.poll_frame().unwrap(), None);
        assert_eq!(capture.dropped_frames(), 8);
    }

    #[test]
    fn a_larger_queue_holds_more_frames() {
        let mut config = fast_config();
        config.queue_capacity = 4;
        let (mut capture, camera, _clock) = start(config);
        for i in 0..6u8 {
            camera.push_frame(jpeg_bytes(i));
        }
        wait_until("all six frames dequeued", || capture.captured_frames() == 6);
        let sequences: Vec<u64> = std::iter::from_fn(|| capture.poll_frame().unwrap())
            .map(|f| f.sequence)
            .collect();
        assert_eq!(sequences, [2, 3, 4, 5]);
        assert_eq!(capture.dropped_frames(), 2);
    }

    #[test]
    fn a_stall_is_reported_and_the_device_reopened_and_frames_resume() {
        let (mut capture, camera, clock) = start(fast_config());
        camera.push_frame(jpeg_bytes(0));
        assert_eq!(next_frame(&mut capture).sequence, 0);

        clock.advance_to(Timestamp::from_ms(5000));
        let changes = changes_until(
            &capture,
            |s| matches!(s, CameraStatus::Connected { t, .. } if t.t_ns > 0),
        );
        let stalls: Vec<_> = changes
            .iter()
            .filter_map(|s| match s {
                CameraStatus::Stalled { t, silent_for } => Some((*t, *silent_for)),
                _ => None,
            })
            .collect();
        assert_eq!(
            stalls,
            [(Timestamp::from_ms(5000), Duration::from_ms(5000))]
        );
        assert_eq!(camera.opens(), 2);

        camera.push_frame(jpeg_bytes(1));
        let frame = next_frame(&mut capture);
        assert_eq!(
            (frame.sequence, frame.t_capture),
            (1, Timestamp::from_ms(5000))
        );
        assert!(matches!(capture.status(), CameraStatus::Connected { .. }));
    }

    #[test]
    fn a_camera_missing_at_the_start_is_retried_until_it_is_plugged_in() {
        let (camera, handle) = FakeCamera::new(FAKE_PATH, granted_4k());
        handle.unplug();
        let clock = VirtualClock::new(Timestamp::ZERO);
        let mut capture =
            CameraCapture::spawn_retrying(fast_config(), Box::new(camera), Arc::new(clock.clone()))
                .unwrap();
        let Some(CameraStatus::Outage { reason, .. }) = capture.next_status_change() else {
            panic!("no outage first");
        };
        assert!(reason.contains("no such device"), "{reason}");
        wait_until("reopens with back-off", || handle.open_attempts() >= 3);
        handle.plug_in();
        changes_until(&capture, |s| matches!(s, CameraStatus::Connected { .. }));
        handle.push_frame(jpeg_bytes(0));
        assert_eq!(next_frame(&mut capture).sequence, 0);
        // A wrong configuration is still refused at once.
        let mut bad = fast_config();
        bad.rate_hz = 0;
        let (camera, _) = FakeCamera::new(FAKE_PATH, granted_4k());
        assert!(matches!(
            CameraCapture::spawn_retrying(bad, Box::new(camera), Arc::new(clock)),
            Err(CameraError::InvalidConfig { .. })
        ));
    }

    #[test]
    fn an_unplug_is_an_outage_and_frames_resume_after_back_off() {
        let (mut capture, camera, _clock) = start(fast_config());
        camera.push_frame(jpeg_bytes(0));
        camera.push_frame(jpeg_bytes(1));
        wait_until("both frames dequeued", || capture.captured_frames() == 2);
        assert_eq!(capture.poll_frame().unwrap().unwrap().sequence, 0);
        assert_eq!(capture.poll_frame().unwrap().unwrap().sequence, 1);

        camera.unplug();
        let changes = changes_until(&capture, |s| matches!(s, CameraStatus::Outage { .. }));
        let Some(CameraStatus::Outage { reason, .. }) = changes.last() else {
            panic!("no outage in {changes:?}");
        };
        assert!(
            reason.contains("unplugged") && reason.contains(FAKE_PATH),
            "{reason}"
        );
        assert_eq!(
            capture.poll_frame(),
            Err(SeamError::Disconnected {
                reason: reason.clone()
            })
        );

        wait_until("three failed reopens", || camera.open_attempts() >= 4);
        assert!(matches!(
            capture.status(),
            CameraStatus::Outage { reason, .. } if reason.contains("no such device")
        ));
        assert_eq!(capture.poll_frame(), Ok(None), "an outage is reported once");
        camera.plug_in();
        changes_until(&capture, |s| matches!(s, CameraStatus::Connected { .. }));
        camera.push_frame(jpeg_bytes(2));
        let frame = next_frame(&mut capture);
        assert_eq!(frame.sequence, 2);
        assert_eq!(&*frame.data, &jpeg_bytes(2)[..]);
    }

    #[test]
    fn corrupt_frames_are_counted_not_passed_on_and_keep_their_sequence_number() {
        let (mut capture, camera, _clock) = start(fast_config());
        camera.push_corrupt_frame(jpeg_bytes(0));
        camera.push_frame(jpeg_bytes(1));
        assert_eq!(next_frame(&mut capture).sequence, 1);
        assert_eq!(capture.corrupt_frames(), 1);
        assert_eq!(capture.dropped_frames(), 0);
    }

    #[test]
    fn a_wrong_format_is_refused_naming_both_formats() {
        let yuyv_5hz = VideoFormat {
            fourcc: FourCc::YUYV,
            ..VideoFormat::mjpeg(3840, 2160, 5)
        };
        for granted in [yuyv_5hz, VideoFormat::mjpeg(1920, 1080, 30)] {
            let (camera, _handle) = FakeCamera::new(FAKE_PATH, granted);
            let clock = Arc::new(VirtualClock::default());
            let Err(error) = CameraCapture::spawn(fast_config(), Box::new(camera), clock) else {
                panic!("{granted} was accepted");
            };
            assert!(matches!(
                &error,
                CameraError::WrongFormat { requested, granted: g, .. }
                    if *requested == granted_4k() && *g == granted
            ));
            let message = error.to_string();
            assert!(message.contains("MJPG 3840x2160 at 30 Hz"), "{message}");
            assert!(message.contains(&granted.to_string()), "{message}");
            assert!(message.contains(FAKE_PATH), "{message}");
        }
        assert_eq!(
            yuyv_5hz.to_string(),
            "YUYV 3840x2160 at 5 Hz",
            "the message names the fourcc, the size and the rate"
        );
    }

    #[test]
    fn a_lower_rate_is_refused_unless_accepted_and_then_shown() {
        let granted = VideoFormat::mjpeg(3840, 2160, 15);
        let (camera, _handle) = FakeCamera::new(FAKE_PATH, granted);
        let clock: Arc<dyn Clock> = Arc::new(VirtualClock::default());
        let refused = CameraCapture::spawn(fast_config(), Box::new(camera), Arc::clone(&clock));
        assert!(matches!(refused, Err(CameraError::RateTooLow { .. })));

        let (camera, _handle) = FakeCamera::new(FAKE_PATH, granted);
        let mut config = fast_config();
        config.accept_lower_rate = true;
        let capture = CameraCapture::spawn(config, Box::new(camera), clock).unwrap();
        let CameraStatus::Connected { negotiated, .. } = capture.status() else {
            panic!("not connected");
        };
        assert_eq!(negotiated.granted, granted);
        assert_eq!(
            negotiated.rate_shortfall().as_deref(),
            Some("running at MJPG 3840x2160 at 15 Hz, below the requested MJPG 3840x2160 at 30 Hz")
        );
    }

    #[test]
    fn ntsc_style_rates_within_tolerance_count_as_the_request() {
        let request = CameraConfig::new(CameraId(0), FAKE_PATH).request();
        let ntsc = VideoFormat {
            frame_interval: Some(FrameInterval {
                numerator: 1001,
                denominator: 30_000,
            }),
            ..granted_4k()
        };
        let negotiated = request.accept(Path::new(FAKE_PATH), ntsc).unwrap();
        assert_eq!(negotiated.rate_shortfall(), None);
        assert_eq!(ntsc.to_string(), "MJPG 3840x2160 at 29.970 Hz");
        let unreported = VideoFormat {
            frame_interval: None,
            ..granted_4k()
        };
        assert!(matches!(
            request.accept(Path::new(FAKE_PATH), unreported),
            Err(CameraError::RateTooLow { .. })
        ));
    }

    #[test]
    fn a_missing_device_path_is_a_not_found_error_naming_it() {
        let path = "/nonexistent/yardmaster-camera-99";
        let config = CameraConfig::new(CameraId(0), path);
        let error = CameraCapture::spawn_v4l2(config, Arc::new(VirtualClock::default()))
            .err()
            .unwrap();
        assert!(matches!(&error, CameraError::NotFound { path: p } if p == path));
        assert!(error.to_string().contains(path));
    }

    #[test]
    fn a_file_that_is_no_video_device_is_refused_naming_it() {
        let config = CameraConfig::new(CameraId(0), "/dev/null");
        let error = CameraCapture::spawn_v4l2(config, Arc::new(VirtualClock::default()))
            .err()
            .unwrap();
        assert!(
            matches!(&error, CameraError::NotACaptureDevice { path, .. } if path == "/dev/null"),
            "{error}"
        );
    }

    #[test]
    fn system_errors_map_to_their_own_messages() {
        let path = Path::new("/dev/video7");
        let error =
            |errno: Errno| CameraError::from_io(path, "VIDIOC_S_FMT", std::io::Error::from(errno));
        assert!(matches!(error(Errno::BUSY), CameraError::Busy { .. }));
        assert!(matches!(
            error(Errno::ACCESS),
            CameraError::PermissionDenied { .. }
        ));
        assert!(matches!(error(Errno::NOENT), CameraError::NotFound { .. }));
        assert!(matches!(
            error(Errno::NODEV),
            CameraError::Disconnected { .. }
        ));
        assert!(matches!(error(Errno::IO), CameraError::Io { .. }));
        for errno in [
            Errno::BUSY,
            Errno::ACCESS,
            Errno::NOENT,
            Errno::NODEV,
            Errno::IO,
        ] {
            assert!(error(errno).to_string().contains("/dev/video7"));
        }
        assert!(error(Errno::BUSY).to_string().contains("busy"));
        assert!(
            error(Errno::ACCESS)
                .to_string()
                .contains("permission denied")
        );
    }

    #[test]
    fn invalid_configurations_are_refused_before_opening() {
        let mut config = fast_config();
        config.queue_capacity = 0;
        let (camera, handle) = FakeCamera::new(FAKE_PATH, granted_4k());
        let result =
            CameraCapture::spawn(config, Box::new(camera), Arc::new(VirtualClock::default()));
        assert!(matches!(result, Err(CameraError::InvalidConfig { .. })));
        assert_eq!(handle.open_attempts(), 0);
    }

    #[test]
    fn dropping_the_capture_stops_the_thread_and_closes_the_device() {
        let (capture, camera, _clock) = start(fast_config());
        assert!(camera.is_open());
        drop(capture);
        assert!(!camera.is_open());
        camera.push_frame(jpeg_bytes(0));
        assert_eq!(camera.pending_frames(), 1, "nothing reads after the drop");
    }
}
