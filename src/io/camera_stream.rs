//! A camera whose frames come over TCP as a frame stream (docs/frame-stream.md,
//! [`crate::hardware::frame_stream`]): the emulated lab's ceiling cameras, read by the live run
//! the way it reads a webcam — the same [`CameraCapture`](super::camera::CameraCapture) thread,
//! format check, stall detection and reopening with back-off — and the server that sends them.
//!
//! A fake V4L2 device would need a kernel module (v4l2loopback) this machine cannot load; a
//! socket is a real transport with the properties that matter: frames arrive whole or not at all,
//! a source can vanish and come back, and the source stamps each frame with its capture time on
//! CLOCK_MONOTONIC and its sequence number, as a V4L2 driver does.

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration as StdDuration;

use super::camera::{
    CameraError, CaptureDevice, CapturedFrame, FormatRequest, FrameInterval, Negotiated,
    SourceStamp, VideoFormat,
};
use crate::hardware::frame_stream::{
    StreamDecoder, StreamFrame, StreamHello, StreamItem, encode_frame, encode_hello,
};
use crate::time::MonotonicClock;

/// The scheme of a camera `device` in lab.toml that is a frame stream: `tcp://127.0.0.1:7410`.
pub const STREAM_SCHEME: &str = "tcp://";
/// How long a connection and the stream's hello may take.
const CONNECT_TIMEOUT: StdDuration = StdDuration::from_secs(1);
/// Bytes read from the socket at a time.
const READ_CHUNK: usize = 256 << 10;

/// The address of a `tcp://host:port` camera device, `None` for a device path; a malformed
/// address after the scheme is an error naming it.
pub fn stream_address(device: &Path) -> Option<Result<SocketAddr, String>> {
    let text = device.to_str()?;
    let address = text.strip_prefix(STREAM_SCHEME)?;
    Some(
        address
            .parse::<SocketAddr>()
            .map_err(|e| format!("{text}: not an IP address and port after {STREAM_SCHEME} ({e})")),
    )
}

/// The device a camera's configured `device` names: a frame stream (`tcp://…`) or a V4L2 node.
///
/// # Errors
///
/// [`CameraError::InvalidConfig`] for a `tcp://` device whose address does not parse.
pub fn open_device(device: &Path) -> Result<Box<dyn CaptureDevice>, CameraError> {
    match stream_address(device) {
        Some(Ok(address)) => Ok(Box::new(StreamCamera::new(address))),
        Some(Err(problem)) => Err(CameraError::InvalidConfig { problem }),
        None => Ok(Box::new(super::camera::V4l2Camera::new(device))),
    }
}

/// A camera read from a frame stream's server.
pub struct StreamCamera {
    address: SocketAddr,
    path: PathBuf,
    stream: Option<TcpStream>,
    decoder: StreamDecoder,
    chunk: Vec<u8>,
}

impl StreamCamera {
    /// The stream at `address`; nothing is connected yet.
    pub fn new(address: SocketAddr) -> Self {
        Self {
            address,
            path: PathBuf::from(format!("{STREAM_SCHEME}{address}")),
            stream: None,
            decoder: StreamDecoder::new(),
            chunk: vec![0; READ_CHUNK],
        }
    }

    fn error(&self, operation: &'static str) -> impl FnOnce(std::io::Error) -> CameraError {
        let path = self.path.display().to_string();
        move |source| match source.kind() {
            ErrorKind::ConnectionRefused => CameraError::NotListening { path },
            ErrorKind::ConnectionReset | ErrorKind::BrokenPipe | ErrorKind::UnexpectedEof => {
                CameraError::Disconnected {
                    path,
                    reason: format!("{operation}: {source}"),
                }
            }
            _ => CameraError::Io {
                path,
                operation,
                source,
            },
        }
    }

    fn disconnected(&self, reason: impl Into<String>) -> CameraError {
        CameraError::Disconnected {
            path: self.path.display().to_string(),
            reason: reason.into(),
        }
    }

    /// Reads once, waiting at most `timeout`; whether bytes came (false: the wait ran out).
    fn fill(&mut self, timeout: StdDuration) -> Result<bool, CameraError> {
        let Some(stream) = self.stream.as_ref() else {
            return Err(self.disconnected("the stream is not open"));
        };
        stream
            .set_read_timeout(Some(timeout.max(StdDuration::from_millis(1))))
            .map_err(self.error("set the read timeout"))?;
        let read = (&mut &*stream).read(&mut self.chunk);
        match read {
            Ok(0) => Err(self.disconnected("the source closed the stream")),
            Ok(n) => {
                self.decoder.push(&self.chunk[..n]);
                Ok(true)
            }
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => Ok(false),
            Err(e) if e.kind() == ErrorKind::Interrupted => Ok(true),
            Err(e) => Err(self.error("read")(e)),
        }
    }

    fn next_item(&mut self) -> Result<Option<StreamItem>, CameraError> {
        self.decoder
            .next_item()
            .map_err(|e| self.disconnected(e.to_string()))
    }
}

impl CaptureDevice for StreamCamera {
    fn path(&self) -> &Path {
        &self.path
    }

    fn open(&mut self, request: &FormatRequest) -> Result<Negotiated, CameraError> {
        self.close();
        let clock = MonotonicClock::start();
        let stream = TcpStream::connect_timeout(&self.address, CONNECT_TIMEOUT)
            .map_err(self.error("connect"))?;
        // Frames are read as they come; Nagle's delay would only hold back the server's writes.
        stream
            .set_nodelay(true)
            .map_err(self.error("set TCP_NODELAY"))?;
        self.stream = Some(stream);
        let hello = loop {
            if let Some(item) = self.next_item()? {
                match item {
                    StreamItem::Hello(hello) => break hello,
                    StreamItem::Frame(_) => return Err(self.disconnected("a frame before hello")),
                }
            }
            let left = remaining(&clock, CONNECT_TIMEOUT);
            if left.is_zero() || !self.fill(left)? {
                self.close();
                return Err(self.disconnected("no hello within 1 s of connecting"));
            }
        };
        let granted = VideoFormat {
            width_px: hello.width_px,
            height_px: hello.height_px,
            frame_interval: (hello.rate_mhz != 0).then_some(FrameInterval {
                numerator: 1000,
                denominator: hello.rate_mhz,
            }),
            ..request.format
        };
        request
            .accept(&self.path, granted)
            .inspect_err(|_| self.close())
    }

    fn next_frame(&mut self, timeout: StdDuration) -> Result<Option<CapturedFrame>, CameraError> {
        // One deadline for the call: a source that trickles bytes does not hold the thread.
        let clock = MonotonicClock::start();
        loop {
            match self.next_item()? {
                Some(StreamItem::Frame(frame)) => {
                    return Ok(Some(CapturedFrame {
                        data: Arc::from(frame.jpeg),
                        is_corrupt: frame.damaged,
                        source: Some(SourceStamp {
                            t_monotonic_ns: frame.t_capture_ns,
                            sequence: frame.sequence,
                        }),
                    }));
                }
                Some(StreamItem::Hello(_)) => return Err(self.disconnected("a second hello")),
                None => {
                    let left = remaining(&clock, timeout);
                    if left.is_zero() || !self.fill(left)? {
                        return Ok(None);
                    }
                }
            }
        }
    }

    fn close(&mut self) {
        self.stream = None;
        self.decoder = StreamDecoder::new();
    }
}

/// What is left of `budget` since `clock` started.
fn remaining(clock: &MonotonicClock, budget: StdDuration) -> StdDuration {
    budget.saturating_sub(StdDuration::from_nanos(
        u64::try_from(clock.now_ns()).unwrap_or(0),
    ))
}

/// The sending end of a frame stream: listens on a TCP address and sends each frame to the one
/// reader connected (a newer connection replaces an older one), starting each connection with the
/// hello. Never blocks for long: a reader that stops reading is dropped.
pub struct FrameStreamServer {
    /// `None` while unplugged.
    listener: Option<TcpListener>,
    address: SocketAddr,
    hello: StreamHello,
    client: Option<TcpStream>,
    /// Frames written whole to a reader, and frames sent with no reader connected.
    pub sent: u64,
    pub unread: u64,
}

/// The longest a frame's write may block before its reader is dropped as stuck.
const WRITE_TIMEOUT: StdDuration = StdDuration::from_secs(2);

impl FrameStreamServer {
    /// Listens on `address` (port 0: a free one) for a reader of frames as `hello` says.
    ///
    /// # Errors
    ///
    /// The bind's or the socket options' I/O error.
    pub fn bind(address: SocketAddr, hello: StreamHello) -> std::io::Result<Self> {
        let listener = TcpListener::bind(address)?;
        listener.set_nonblocking(true)?;
        Ok(Self {
            address: listener.local_addr()?,
            listener: Some(listener),
            hello,
            client: None,
            sent: 0,
            unread: 0,
        })
    }

    /// Where it listens.
    ///
    /// # Errors
    ///
    /// The socket's I/O error.
    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        Ok(self.address)
    }

    /// Pulls the plug: the reader is dropped and nothing listens (a reader's connection is
    /// refused) until [`Self::plug_in`].
    pub fn unplug(&mut self) {
        self.client = None;
        self.listener = None;
    }

    /// Listens again on the same address.
    ///
    /// # Errors
    ///
    /// The bind's I/O error (the port taken meanwhile).
    pub fn plug_in(&mut self) -> std::io::Result<()> {
        if self.listener.is_none() {
            let listener = TcpListener::bind(self.address)?;
            listener.set_nonblocking(true)?;
            self.listener = Some(listener);
        }
        Ok(())
    }

    /// Whether a reader is connected (after taking any new one).
    pub fn has_reader(&mut self) -> bool {
        self.accept();
        self.client.is_some()
    }

    /// Drops the reader, as an unplugged camera would.
    pub fn disconnect(&mut self) {
        self.client = None;
    }

    fn accept(&mut self) {
        let Some(listener) = &self.listener else {
            return;
        };
        while let Ok((stream, _)) = listener.accept() {
            let mut start = Vec::new();
            encode_hello(&self.hello, &mut start);
            let ready = stream
                .set_nonblocking(false)
                .and_then(|()| stream.set_write_timeout(Some(WRITE_TIMEOUT)))
                .and_then(|()| stream.set_nodelay(true))
                .and_then(|()| (&stream).write_all(&start));
            if ready.is_ok() {
                self.client = Some(stream);
            }
        }
    }

    /// Sends `frame` to the reader, if one is connected; whether it was written whole. A reader
    /// whose connection fails is dropped (the next one connects afresh).
    ///
    /// # Errors
    ///
    /// A frame the stream cannot carry (empty, or over the size limit).
    pub fn send(
        &mut self,
        frame: &StreamFrame,
    ) -> Result<bool, crate::hardware::frame_stream::StreamError> {
        let mut bytes = Vec::new();
        encode_frame(frame, &mut bytes)?;
        self.accept();
        let Some(client) = self.client.as_mut() else {
            self.unread += 1;
            return Ok(false);
        };
        if client.write_all(&bytes).is_ok() {
            self.sent += 1;
            Ok(true)
        } else {
            self.client = None;
            self.unread += 1;
            Ok(false)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::camera::VideoFormat;

    fn hello() -> StreamHello {
        StreamHello {
            width_px: 64,
            height_px: 48,
            rate_mhz: 10_000,
        }
    }

    fn request(width_px: u32) -> FormatRequest {
        FormatRequest {
            format: VideoFormat::mjpeg(width_px, 48, 10),
            accept_lower_rate: false,
        }
    }

    fn frame(sequence: u64) -> StreamFrame {
        StreamFrame {
            sequence,
            t_capture_ns: 5_000 + sequence as i64,
            damaged: false,
            jpeg: vec![0xff, 0xd8, sequence as u8, 0xff, 0xd9],
        }
    }

    #[test]
    fn a_stream_camera_negotiates_reads_stamped_frames_and_sees_the_source_go() {
        let any = "127.0.0.1:0".parse().unwrap();
        let mut server = FrameStreamServer::bind(any, hello()).unwrap();
        let address = server.local_addr().unwrap();
        let device_path = PathBuf::from(format!("tcp://{address}"));
        let mut camera = open_device(&device_path).unwrap();
        assert_eq!(camera.path(), device_path);
        // The hello is sent as the server takes the connection, on its next call.
        let opener = std::thread::Builder::new()
            .spawn(move || {
                let negotiated = camera.open(&request(64)).map(|n| n.granted);
                (camera, negotiated)
            })
            .unwrap();
        while !server.has_reader() {
            std::thread::sleep(StdDuration::from_millis(5));
        }
        let (mut camera, granted) = opener.join().unwrap();
        assert_eq!(granted.unwrap().rate_hz(), Some(10.0));
        assert!(server.send(&frame(3)).unwrap());
        let got = loop {
            if let Some(f) = camera.next_frame(StdDuration::from_millis(100)).unwrap() {
                break f;
            }
        };
        assert_eq!(&*got.data, frame(3).jpeg.as_slice());
        assert_eq!(
            got.source,
            Some(SourceStamp {
                t_monotonic_ns: 5_003,
                sequence: 3
            })
        );
        assert_eq!(
            camera.next_frame(StdDuration::from_millis(10)).unwrap(),
            None,
            "no frame: the wait runs out"
        );
        server.disconnect();
        let e = camera
            .next_frame(StdDuration::from_millis(500))
            .unwrap_err();
        assert!(e.to_string().contains("closed the stream"), "{e}");
        drop(server);
        let e = camera.open(&request(64)).unwrap_err();
        assert!(matches!(e, CameraError::NotListening { .. }), "{e}");
        assert!(
            e.to_string()
                .ends_with("nothing listens there (is its frame source running?)")
        );
    }

    #[test]
    fn large_frames_arrive_whole_one_after_another() {
        let any = "127.0.0.1:0".parse().unwrap();
        let mut server = FrameStreamServer::bind(any, hello()).unwrap();
        let mut camera = StreamCamera::new(server.local_addr().unwrap());
        let opener = std::thread::Builder::new()
            .spawn(move || camera.open(&request(64)).map(|_| camera))
            .unwrap();
        while !server.has_reader() {
            std::thread::sleep(StdDuration::from_millis(5));
        }
        let mut camera = opener.join().unwrap().unwrap();
        let big = |sequence: u64| StreamFrame {
            jpeg: (0..70_000 + sequence as usize * 1000)
                .map(|i| (i % 253) as u8 | 1)
                .collect(),
            ..frame(sequence)
        };
        for sequence in 0..6 {
            assert!(server.send(&big(sequence)).unwrap());
        }
        for sequence in 0..6 {
            let got = loop {
                if let Some(f) = camera.next_frame(StdDuration::from_millis(100)).unwrap() {
                    break f;
                }
            };
            assert_eq!(
                &*got.data,
                big(sequence).jpeg.as_slice(),
                "frame {sequence}"
            );
        }
    }

    #[test]
    fn a_stream_of_the_wrong_size_is_refused_and_a_bad_address_named() {
        let any = "127.0.0.1:0".parse().unwrap();
        let mut server = FrameStreamServer::bind(any, hello()).unwrap();
        let mut camera = StreamCamera::new(server.local_addr().unwrap());
        let opener = std::thread::Builder::new()
            .spawn(move || camera.open(&request(640)).map(|_| ()))
            .unwrap();
        while !opener.is_finished() {
            server.has_reader();
            std::thread::sleep(StdDuration::from_millis(5));
        }
        let e = opener.join().unwrap().unwrap_err();
        assert!(matches!(e, CameraError::WrongFormat { .. }), "{e}");
        let e = open_device(Path::new("tcp://localhost")).err().unwrap();
        assert!(e.to_string().contains("not an IP address and port"), "{e}");
        assert!(stream_address(Path::new("/dev/video0")).is_none());
    }
}
