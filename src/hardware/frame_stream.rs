//! The MJPEG frame stream (docs/frame-stream.md): a camera's frames over a byte stream, each with
//! the capture time and sequence number its source gave it — the transport of a camera that is
//! not a V4L2 device on this machine (the emulated lab's ceiling cameras).
//!
//! Sans-IO: [`StreamDecoder`] is pushed bytes and yields [`StreamItem`]s; [`encode_hello`] and
//! [`encode_frame`] write them. The format is canonical: the items decoded from a stream encode
//! back to exactly the bytes they were read from.
//!
//! ```text
//! stream := hello frame*
//! hello  := "YMFS" version:u8 width_px:u32 height_px:u32 rate_mhz:u32          17 bytes
//! frame  := "YMFR" sequence:u64 t_capture_ns:i64 flags:u8 length:u32 jpeg     25 bytes + length
//! ```
//! All integers big-endian; `rate_mhz` the nominal rate in millihertz (0: not said);
//! `t_capture_ns` the source's CLOCK_MONOTONIC at capture; flag bit 0 marks a frame the source
//! knows is damaged, the other bits are zero.

/// The stream's first four bytes.
pub const HELLO_MAGIC: [u8; 4] = *b"YMFS";
/// Each frame's first four bytes.
pub const FRAME_MAGIC: [u8; 4] = *b"YMFR";
/// The version this code reads and writes.
pub const VERSION: u8 = 1;
/// The hello's length.
pub const HELLO_LEN: usize = 17;
/// A frame's header length, before its JPEG.
pub const FRAME_HEADER_LEN: usize = 25;
/// The longest JPEG a frame may carry: a 4K MJPEG frame is about 1 MB, a raw 8K RGB frame 100 MB.
pub const MAX_JPEG_BYTES: usize = 64 << 20;
/// The frame flag of a frame its source knows is damaged.
pub const FLAG_DAMAGED: u8 = 1;

/// What the stream's source says about itself, before its first frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StreamHello {
    pub width_px: u32,
    pub height_px: u32,
    /// The nominal frame rate in millihertz; 0 when the source does not say.
    pub rate_mhz: u32,
}

impl StreamHello {
    /// The nominal rate in Hz, if the source said one.
    pub fn rate_hz(&self) -> Option<f64> {
        (self.rate_mhz != 0).then(|| f64::from(self.rate_mhz) / 1000.0)
    }
}

/// One frame as the stream carries it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StreamFrame {
    /// The source's count of frames before this one (a gap is frames lost before the stream).
    pub sequence: u64,
    /// The source's CLOCK_MONOTONIC at capture, ns.
    pub t_capture_ns: i64,
    /// The source knows the frame is damaged.
    pub damaged: bool,
    pub jpeg: Vec<u8>,
}

/// What the decoder reads.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum StreamItem {
    Hello(StreamHello),
    Frame(StreamFrame),
}

/// Why a stream cannot be read on: the reader drops the connection.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum StreamError {
    #[error("not a frame stream: it starts {found:02x?}, not \"YMFS\"")]
    NotAStream { found: [u8; 4] },
    #[error("frame stream version {found}; this reader reads version {VERSION}")]
    Version { found: u8 },
    #[error("the stream's frames are {width_px}x{height_px} px: a side is zero")]
    EmptyFrames { width_px: u32, height_px: u32 },
    #[error("a second hello at byte {offset}: the source restarted its stream on one connection")]
    SecondHello { offset: u64 },
    #[error("frame at byte {offset}: it starts {found:02x?}, not \"YMFR\"")]
    NotAFrame { offset: u64, found: [u8; 4] },
    #[error("frame {sequence} at byte {offset}: unknown flags {flags:#04x}")]
    Flags {
        offset: u64,
        sequence: u64,
        flags: u8,
    },
    #[error(
        "frame {sequence} at byte {offset} says {length} bytes; a frame holds at most \
         {MAX_JPEG_BYTES}"
    )]
    TooLong {
        offset: u64,
        sequence: u64,
        length: u64,
    },
    #[error("frame {sequence} at byte {offset} is empty")]
    Empty { offset: u64, sequence: u64 },
}

/// Reads a frame stream pushed in pieces of any size. After an error it reads nothing more (the
/// stream has lost its framing) and returns the error again.
#[derive(Debug, Default)]
pub struct StreamDecoder {
    buffer: Vec<u8>,
    /// Bytes of `buffer` already read.
    read: usize,
    /// Stream bytes before `buffer[0]`.
    consumed: u64,
    hello: Option<StreamHello>,
    failed: Option<StreamError>,
}

impl StreamDecoder {
    pub fn new() -> Self {
        Self::default()
    }

    /// The stream's hello, once read.
    pub fn hello(&self) -> Option<StreamHello> {
        self.hello
    }

    /// Bytes pushed and not yet read into an item.
    pub fn buffered_len(&self) -> usize {
        self.buffer.len() - self.read
    }

    /// Appends the next bytes of the stream.
    pub fn push(&mut self, bytes: &[u8]) {
        if self.failed.is_some() {
            return;
        }
        if self.read > 0 && self.read >= self.buffer.len() / 2 {
            self.buffer.drain(..self.read);
            self.consumed += self.read as u64;
            self.read = 0;
        }
        self.buffer.extend_from_slice(bytes);
    }

    /// The next item, `None` until its last byte has been pushed.
    ///
    /// # Errors
    ///
    /// [`StreamError`] for a stream that is not one, a version this reader does not read, or a
    /// frame whose header is wrong; every later call returns it again.
    pub fn next_item(&mut self) -> Result<Option<StreamItem>, StreamError> {
        if let Some(e) = &self.failed {
            return Err(e.clone());
        }
        let result = self.read_item();
        if let Err(e) = &result {
            self.failed = Some(e.clone());
            self.buffer = Vec::new();
            self.read = 0;
        }
        result
    }

    fn read_item(&mut self) -> Result<Option<StreamItem>, StreamError> {
        let rest = &self.buffer[self.read..];
        let offset = self.consumed + self.read as u64;
        if self.hello.is_none() {
            let Some(magic) = rest.first_chunk::<4>() else {
                return Ok(None);
            };
            if *magic != HELLO_MAGIC {
                return Err(StreamError::NotAStream { found: *magic });
            }
            let Some(version) = rest.get(4) else {
                return Ok(None);
            };
            if *version != VERSION {
                return Err(StreamError::Version { found: *version });
            }
            let Some(head) = rest.first_chunk::<HELLO_LEN>() else {
                return Ok(None);
            };
            let hello = StreamHello {
                width_px: be_u32(head, 5),
                height_px: be_u32(head, 9),
                rate_mhz: be_u32(head, 13),
            };
            if hello.width_px == 0 || hello.height_px == 0 {
                return Err(StreamError::EmptyFrames {
                    width_px: hello.width_px,
                    height_px: hello.height_px,
                });
            }
            self.hello = Some(hello);
            self.read += HELLO_LEN;
            return Ok(Some(StreamItem::Hello(hello)));
        }
        let Some(magic) = rest.first_chunk::<4>() else {
            return Ok(None);
        };
        if *magic == HELLO_MAGIC {
            return Err(StreamError::SecondHello { offset });
        }
        if *magic != FRAME_MAGIC {
            return Err(StreamError::NotAFrame {
                offset,
                found: *magic,
            });
        }
        let Some(head) = rest.first_chunk::<FRAME_HEADER_LEN>() else {
            return Ok(None);
        };
        let sequence = u64::from_be_bytes(array(head, 4));
        let t_capture_ns = i64::from_be_bytes(array(head, 12));
        let flags = head[20];
        let length = u64::from(be_u32(head, 21));
        if flags & !FLAG_DAMAGED != 0 {
            return Err(StreamError::Flags {
                offset,
                sequence,
                flags,
            });
        }
        if length == 0 {
            return Err(StreamError::Empty { offset, sequence });
        }
        let Some(length) = usize::try_from(length)
            .ok()
            .filter(|l| *l <= MAX_JPEG_BYTES)
        else {
            return Err(StreamError::TooLong {
                offset,
                sequence,
                length,
            });
        };
        let Some(jpeg) = rest.get(FRAME_HEADER_LEN..FRAME_HEADER_LEN + length) else {
            return Ok(None);
        };
        let frame = StreamFrame {
            sequence,
            t_capture_ns,
            damaged: flags & FLAG_DAMAGED != 0,
            jpeg: jpeg.to_vec(),
        };
        self.read += FRAME_HEADER_LEN + length;
        Ok(Some(StreamItem::Frame(frame)))
    }
}

/// Appends `hello` as the stream's start.
pub fn encode_hello(hello: &StreamHello, out: &mut Vec<u8>) {
    out.extend_from_slice(&HELLO_MAGIC);
    out.push(VERSION);
    out.extend_from_slice(&hello.width_px.to_be_bytes());
    out.extend_from_slice(&hello.height_px.to_be_bytes());
    out.extend_from_slice(&hello.rate_mhz.to_be_bytes());
}

/// Appends `frame`.
///
/// # Errors
///
/// [`StreamError::Empty`] or [`StreamError::TooLong`] for a JPEG no reader would take (`offset`
/// 0: the encoder does not know the stream's position).
pub fn encode_frame(frame: &StreamFrame, out: &mut Vec<u8>) -> Result<(), StreamError> {
    let length = frame.jpeg.len();
    if length == 0 {
        return Err(StreamError::Empty {
            offset: 0,
            sequence: frame.sequence,
        });
    }
    let Some(length32) = u32::try_from(length)
        .ok()
        .filter(|_| length <= MAX_JPEG_BYTES)
    else {
        return Err(StreamError::TooLong {
            offset: 0,
            sequence: frame.sequence,
            length: length as u64,
        });
    };
    out.reserve(FRAME_HEADER_LEN + length);
    out.extend_from_slice(&FRAME_MAGIC);
    out.extend_from_slice(&frame.sequence.to_be_bytes());
    out.extend_from_slice(&frame.t_capture_ns.to_be_bytes());
    out.push(if frame.damaged { FLAG_DAMAGED } else { 0 });
    out.extend_from_slice(&length32.to_be_bytes());
    out.extend_from_slice(&frame.jpeg);
    Ok(())
}

fn be_u32(bytes: &[u8], at: usize) -> u32 {
    u32::from_be_bytes(array(bytes, at))
}

fn array<const N: usize>(bytes: &[u8], at: usize) -> [u8; N] {
    let mut out = [0; N];
    out.copy_from_slice(&bytes[at..at + N]);
    out
}

/// The fuzz body (`fuzz/fuzz_targets/frame_stream.rs`, and the corpus as a test): the bytes
/// decoded whole, one byte at a time and in chunks whose length the last byte picks give the same
/// items and the same error; the items encode back to exactly the bytes they were read from.
/// Returns whether a frame was read.
pub fn fuzz_one(data: &[u8]) -> bool {
    fn decode_in(data: &[u8], chunk: usize) -> (Vec<StreamItem>, Option<StreamError>, usize) {
        let mut decoder = StreamDecoder::new();
        let mut items = Vec::new();
        for piece in data.chunks(chunk.max(1)) {
            decoder.push(piece);
            loop {
                match decoder.next_item() {
                    Ok(Some(item)) => items.push(item),
                    Ok(None) => break,
                    Err(e) => return (items, Some(e), 0),
                }
            }
        }
        let left = decoder.buffered_len();
        (items, None, left)
    }
    let whole = decode_in(data, data.len());
    let chunk = data.last().map_or(1, |&b| usize::from(b % 61) + 1);
    for size in [1, chunk] {
        assert_eq!(decode_in(data, size), whole, "chunks of {size}");
    }
    let (items, error, left) = &whole;
    let mut encoded = Vec::new();
    for item in items {
        match item {
            StreamItem::Hello(hello) => encode_hello(hello, &mut encoded),
            StreamItem::Frame(frame) => {
                assert_eq!(encode_frame(frame, &mut encoded), Ok(()));
            }
        }
    }
    assert_eq!(&data[..encoded.len()], encoded.as_slice(), "re-encoded");
    if error.is_none() {
        assert_eq!(encoded.len() + left, data.len());
    }
    items.iter().any(|i| matches!(i, StreamItem::Frame(_)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hello() -> StreamHello {
        StreamHello {
            width_px: 960,
            height_px: 540,
            rate_mhz: 10_000,
        }
    }

    fn frame(sequence: u64, len: usize) -> StreamFrame {
        StreamFrame {
            sequence,
            t_capture_ns: 1_234_567_890 + sequence as i64,
            damaged: sequence % 2 == 1,
            jpeg: (0..len).map(|i| (i % 251) as u8).collect(),
        }
    }

    fn stream(frames: &[StreamFrame]) -> Vec<u8> {
        let mut bytes = Vec::new();
        encode_hello(&hello(), &mut bytes);
        for f in frames {
            encode_frame(f, &mut bytes).unwrap();
        }
        bytes
    }

    #[test]
    fn frames_round_trip_in_pieces_of_any_size() {
        let frames = [frame(0, 1000), frame(1, 1), frame(7, 70_000)];
        let bytes = stream(&frames);
        for chunk in [1, 3, 25, 4096, bytes.len()] {
            let mut decoder = StreamDecoder::new();
            let mut items = Vec::new();
            for piece in bytes.chunks(chunk) {
                decoder.push(piece);
                while let Some(item) = decoder.next_item().unwrap() {
                    items.push(item);
                }
            }
            assert_eq!(items[0], StreamItem::Hello(hello()));
            assert_eq!(
                items[1..],
                frames
                    .iter()
                    .cloned()
                    .map(StreamItem::Frame)
                    .collect::<Vec<_>>()[..]
            );
            assert_eq!(decoder.buffered_len(), 0);
            assert_eq!(decoder.hello().and_then(|h| h.rate_hz()), Some(10.0));
        }
        assert!(fuzz_one(&bytes));
    }

    #[test]
    fn a_stream_that_is_not_one_is_named_and_stays_failed() {
        let mut decoder = StreamDecoder::new();
        decoder.push(b"HTTP/1.1 200 OK\r\n");
        let e = decoder.next_item().unwrap_err();
        assert_eq!(
            e.to_string(),
            "not a frame stream: it starts [48, 54, 54, 50], not \"YMFS\""
        );
        decoder.push(&stream(&[]));
        assert_eq!(decoder.next_item(), Err(e));
    }

    #[test]
    fn a_bad_frame_header_says_where() {
        let mut bytes = stream(&[frame(0, 10)]);
        let second = bytes.len();
        encode_frame(&frame(1, 10), &mut bytes).unwrap();
        bytes[second + 20] = 0x80;
        let mut decoder = StreamDecoder::new();
        decoder.push(&bytes);
        assert!(matches!(
            decoder.next_item(),
            Ok(Some(StreamItem::Hello(_)))
        ));
        assert!(matches!(
            decoder.next_item(),
            Ok(Some(StreamItem::Frame(_)))
        ));
        assert_eq!(
            decoder.next_item().unwrap_err().to_string(),
            format!("frame 1 at byte {second}: unknown flags 0x80")
        );
        let mut long = stream(&[]);
        long.extend_from_slice(&FRAME_MAGIC);
        long.extend_from_slice(&[0; 17]);
        long.extend_from_slice(&u32::MAX.to_be_bytes());
        let mut decoder = StreamDecoder::new();
        decoder.push(&long);
        decoder.next_item().unwrap();
        assert!(matches!(
            decoder.next_item(),
            Err(StreamError::TooLong { offset: 17, .. })
        ));
        assert!(!fuzz_one(&long), "no frame is read");
    }

    #[test]
    fn a_second_hello_is_named() {
        let mut bytes = stream(&[frame(0, 3)]);
        let at = bytes.len();
        encode_hello(&hello(), &mut bytes);
        let mut decoder = StreamDecoder::new();
        decoder.push(&bytes);
        decoder.next_item().unwrap();
        decoder.next_item().unwrap();
        assert_eq!(
            decoder.next_item(),
            Err(StreamError::SecondHello { offset: at as u64 })
        );
    }

    #[test]
    fn the_encoder_refuses_what_no_reader_takes() {
        assert!(matches!(
            encode_frame(&frame(3, 0), &mut Vec::new()),
            Err(StreamError::Empty { sequence: 3, .. })
        ));
    }
}
