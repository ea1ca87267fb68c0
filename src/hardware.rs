//! The narrow traits at the hardware seams, with in-memory fakes and fault-injecting wrappers.
//!
//! `io/` implements these for real devices (V4L2 cameras, serial ports, TCP), `sim/` for the
//! simulated yard, and tests wrap either with the fault injectors here. Adapters stamp times with the
//! clock the runtime hands them; nothing here reads a clock.

pub mod frame_stream;

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, PoisonError};

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::time::Timestamp;

/// A ceiling camera, by index in the lab set-up.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct CameraId(pub u8);

/// How a frame's bytes encode its pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum PixelFormat {
    /// A JPEG (a webcam's MJPEG frame).
    Jpeg,
    /// 8-bit grey, row-major.
    Gray8,
    /// 8-bit RGB, row-major.
    Rgb8,
}

/// One camera frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    pub camera: CameraId,
    /// Frames from this camera so far, including dropped ones.
    pub sequence: u64,
    pub t_capture: Timestamp,
    pub width_px: u32,
    pub height_px: u32,
    pub format: PixelFormat,
    /// The source's own count of frames before this one, when it gives one (a gap is frames lost
    /// before they reached this machine).
    pub source_sequence: Option<u64>,
    pub data: Arc<[u8]>,
}

/// Bytes that arrived together from a serial device.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ByteChunk {
    pub t_arrival: Timestamp,
    pub bytes: Vec<u8>,
}

/// A failure at a hardware seam.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum SeamError {
    #[error("device disconnected: {reason}")]
    Disconnected { reason: String },
    #[error("device error: {message}")]
    Device { message: String },
}

/// A source of camera frames (V4L2, a folder of images, a recording, the renderer).
pub trait FrameSource {
    fn camera(&self) -> CameraId;
    /// The next frame if one is ready.
    fn poll_frame(&mut self) -> Result<Option<Frame>, SeamError>;
}

/// A source of bytes from a serial device (the Marvelmind modem, an Arduino).
pub trait ByteSource {
    /// The next chunk if one has arrived.
    fn poll_bytes(&mut self) -> Result<Option<ByteChunk>, SeamError>;
}

/// The transport under the locomotive link: whole datagrams each way.
pub trait LinkTransport {
    fn send(&mut self, datagram: &[u8]) -> Result<(), SeamError>;
    /// The next datagram if one has arrived.
    fn poll_recv(&mut self) -> Result<Option<Vec<u8>>, SeamError>;
}

impl<T: LinkTransport + ?Sized> LinkTransport for Box<T> {
    fn send(&mut self, datagram: &[u8]) -> Result<(), SeamError> {
        (**self).send(datagram)
    }

    fn poll_recv(&mut self) -> Result<Option<Vec<u8>>, SeamError> {
        (**self).poll_recv()
    }
}

/// A byte source that plays back a script of chunks and errors.
#[derive(Debug, Default)]
pub struct ScriptedBytes {
    script: VecDeque<Result<ByteChunk, SeamError>>,
}

impl ScriptedBytes {
    pub fn new(script: impl IntoIterator<Item = Result<ByteChunk, SeamError>>) -> Self {
        Self {
            script: script.into_iter().collect(),
        }
    }
}

impl ByteSource for ScriptedBytes {
    fn poll_bytes(&mut self) -> Result<Option<ByteChunk>, SeamError> {
        self.script.pop_front().transpose()
    }
}

/// What a fault injector does, as probabilities per chunk or datagram.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Faults {
    /// Probability that a chunk or datagram is lost.
    pub drop_probability: f64,
    /// Probability that one bit of a chunk or datagram is flipped.
    pub corrupt_probability: f64,
    /// After this many chunks or datagrams the seam goes dead (a cut cable); `None` never.
    pub cut_after: Option<u64>,
}

/// Counts of what a fault injector did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FaultCounts {
    pub passed: u64,
    pub dropped: u64,
    pub corrupted: u64,
}

struct Injector {
    faults: Faults,
    rng: ChaCha8Rng,
    seen: u64,
    counts: FaultCounts,
}

enum Verdict {
    Pass,
    Drop,
    Cut,
}

impl Injector {
    fn new(faults: Faults, seed: u64) -> Self {
        Self {
            faults,
            rng: ChaCha8Rng::seed_from_u64(seed),
            seen: 0,
            counts: FaultCounts::default(),
        }
    }

    fn judge(&mut self, bytes: &mut [u8]) -> Verdict {
        self.seen += 1;
        if self.faults.cut_after.is_some_and(|n| self.seen > n) {
            return Verdict::Cut;
        }
        if self
            .rng
            .random_bool(self.faults.drop_probability.clamp(0.0, 1.0))
        {
            self.counts.dropped += 1;
            return Verdict::Drop;
        }
        if !bytes.is_empty()
            && self
                .rng
                .random_bool(self.faults.corrupt_probability.clamp(0.0, 1.0))
        {
            let i = self.rng.random_range(0..bytes.len());
            bytes[i] ^= 1 << self.rng.random_range(0..8u32);
            self.counts.corrupted += 1;
        }
        self.counts.passed += 1;
        Verdict::Pass
    }
}

/// Wraps a byte source and loses, corrupts or cuts its chunks, seeded.
pub struct FaultyBytes<S> {
    inner: S,
    injector: Injector,
}

impl<S: ByteSource> FaultyBytes<S> {
    pub fn new(inner: S, faults: Faults, seed: u64) -> Self {
        Self {
            inner,
            injector: Injector::new(faults, seed),
        }
    }

    pub fn counts(&self) -> FaultCounts {
        self.injector.counts
    }
}

impl<S: ByteSource> ByteSource for FaultyBytes<S> {
    fn poll_bytes(&mut self) -> Result<Option<ByteChunk>, SeamError> {
        loop {
            let Some(mut chunk) = self.inner.poll_bytes()? else {
                return Ok(None);
            };
            match self.injector.judge(&mut chunk.bytes) {
                Verdict::Pass => return Ok(Some(chunk)),
                Verdict::Drop => continue,
                Verdict::Cut => {
                    return Err(SeamError::Disconnected {
                        reason: "cut by the fault injector".to_owned(),
                    });
                }
            }
        }
    }
}

type Queue = Arc<Mutex<VecDeque<Vec<u8>>>>;

/// One end of an in-memory datagram link; [`MemoryLink::pair`] makes both.
#[derive(Debug)]
pub struct MemoryLink {
    outbox: Queue,
    inbox: Queue,
}

impl MemoryLink {
    pub fn pair() -> (MemoryLink, MemoryLink) {
        let a: Queue = Arc::default();
        let b: Queue = Arc::default();
        (
            MemoryLink {
                outbox: a.clone(),
                inbox: b.clone(),
            },
            MemoryLink {
                outbox: b,
                inbox: a,
            },
        )
    }
}

impl LinkTransport for MemoryLink {
    fn send(&mut self, datagram: &[u8]) -> Result<(), SeamError> {
        self.outbox
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .push_back(datagram.to_vec());
        Ok(())
    }

    fn poll_recv(&mut self) -> Result<Option<Vec<u8>>, SeamError> {
        Ok(self
            .inbox
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .pop_front())
    }
}

/// Wraps a link transport and loses, corrupts or cuts what it receives, seeded.
pub struct FaultyLink<T> {
    inner: T,
    injector: Injector,
}

impl<T: LinkTransport> FaultyLink<T> {
    pub fn new(inner: T, faults: Faults, seed: u64) -> Self {
        Self {
            inner,
            injector: Injector::new(faults, seed),
        }
    }

    pub fn counts(&self) -> FaultCounts {
        self.injector.counts
    }
}

impl<T: LinkTransport> LinkTransport for FaultyLink<T> {
    fn send(&mut self, datagram: &[u8]) -> Result<(), SeamError> {
        self.inner.send(datagram)
    }

    fn poll_recv(&mut self) -> Result<Option<Vec<u8>>, SeamError> {
        loop {
            let Some(mut datagram) = self.inner.poll_recv()? else {
                return Ok(None);
            };
            match self.injector.judge(&mut datagram) {
                Verdict::Pass => return Ok(Some(datagram)),
                Verdict::Drop => continue,
                Verdict::Cut => {
                    return Err(SeamError::Disconnected {
                        reason: "cut by the fault injector".to_owned(),
                    });
                }
            }
        }
    }
}

/// A switch in a link: both directions go dead the moment it is thrown (a cable pulled, a Wi-Fi
/// drop), while the ends keep running. [`CutSwitch::cut`] throws it from anywhere that holds a clone.
#[derive(Clone, Debug, Default)]
pub struct CutSwitch(Arc<std::sync::atomic::AtomicBool>);

impl CutSwitch {
    pub fn cut(&self) {
        self.0.store(true, std::sync::atomic::Ordering::SeqCst);
    }

    pub fn is_cut(&self) -> bool {
        self.0.load(std::sync::atomic::Ordering::SeqCst)
    }
}

/// Wraps a link transport behind a [`CutSwitch`]: once cut, what is sent is lost and nothing more
/// arrives (what was in flight is lost too).
pub struct CuttableLink<T> {
    inner: T,
    switch: CutSwitch,
    /// Datagrams lost to the cut, both ways.
    pub lost: u64,
}

impl<T: LinkTransport> CuttableLink<T> {
    pub fn new(inner: T, switch: CutSwitch) -> Self {
        Self {
            inner,
            switch,
            lost: 0,
        }
    }
}

impl<T: LinkTransport> LinkTransport for CuttableLink<T> {
    fn send(&mut self, datagram: &[u8]) -> Result<(), SeamError> {
        if self.switch.is_cut() {
            self.lost += 1;
            return Ok(());
        }
        self.inner.send(datagram)
    }

    fn poll_recv(&mut self) -> Result<Option<Vec<u8>>, SeamError> {
        while self.switch.is_cut() {
            match self.inner.poll_recv()? {
                Some(_) => self.lost += 1,
                None => return Ok(None),
            }
        }
        self.inner.poll_recv()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chunk(t_ms: i64, bytes: &[u8]) -> Result<ByteChunk, SeamError> {
        Ok(ByteChunk {
            t_arrival: Timestamp::from_ms(t_ms),
            bytes: bytes.to_vec(),
        })
    }

    #[test]
    fn memory_link_carries_datagrams_both_ways_in_order() {
        let (mut a, mut b) = MemoryLink::pair();
        a.send(b"one").unwrap();
        a.send(b"two").unwrap();
        b.send(b"back").unwrap();
        assert_eq!(b.poll_recv().unwrap().as_deref(), Some(&b"one"[..]));
        assert_eq!(b.poll_recv().unwrap().as_deref(), Some(&b"two"[..]));
        assert_eq!(b.poll_recv().unwrap(), None);
        assert_eq!(a.poll_recv().unwrap().as_deref(), Some(&b"back"[..]));
    }

    #[test]
    fn a_cut_link_loses_everything_both_ways_from_then_on() {
        let (a, mut b) = MemoryLink::pair();
        let switch = CutSwitch::default();
        let mut a = CuttableLink::new(a, switch.clone());
        a.send(b"before").unwrap();
        b.send(b"in flight").unwrap();
        assert_eq!(b.poll_recv().unwrap().as_deref(), Some(&b"before"[..]));
        switch.cut();
        a.send(b"after").unwrap();
        assert_eq!(b.poll_recv().unwrap(), None);
        assert_eq!(a.poll_recv().unwrap(), None);
        assert_eq!(a.lost, 2);
    }

    #[test]
    fn faulty_bytes_cut_after_n_chunks() {
        let source = ScriptedBytes::new((0..5).map(|i| chunk(i, &[i as u8])));
        let faults = Faults {
            cut_after: Some(2),
            ..Faults::default()
        };
        let mut faulty = FaultyBytes::new(source, faults, 1);
        assert!(faulty.poll_bytes().unwrap().is_some());
        assert!(faulty.poll_bytes().unwrap().is_some());
        assert!(matches!(
            faulty.poll_bytes(),
            Err(SeamError::Disconnected { .. })
        ));
    }

    #[test]
    fn faulty_link_is_seeded() {
        let run = |seed| {
            let (mut a, b) = MemoryLink::pair();
            let faults = Faults {
                drop_probability: 0.3,
                corrupt_probability: 0.3,
                cut_after: None,
            };
            let mut faulty = FaultyLink::new(b, faults, seed);
            for i in 0..200u8 {
                a.send(&[i, i, i, i]).unwrap();
            }
            let mut got = Vec::new();
            while let Some(d) = faulty.poll_recv().unwrap() {
                got.push(d);
            }
            (got, faulty.counts())
        };
        let (first, counts) = run(7);
        assert_eq!(run(7).0, first);
        assert_ne!(run(8).0, first);
        assert_eq!(counts.passed + counts.dropped, 200);
        assert!(counts.dropped > 20 && counts.corrupted > 20, "{counts:?}");
    }
}
