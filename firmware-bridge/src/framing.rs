//! Length-delimited frames on a byte stream: a big-endian `u16` payload length, then the payload.
//!
//! TCP (and the simulation's in-memory pipe) delivers a stream of bytes in arbitrary chunks; the link
//! needs whole messages. [`encode_frame`] writes one frame, and the sans-IO [`FrameDecoder`] is fed
//! whatever bytes arrive ([`FrameDecoder::push`]) and hands back complete payloads
//! ([`FrameDecoder::next_frame`]), however the stream was split.
//!
//! A header that declares more than [`MAX_FRAME_LEN`] bytes is reported once as
//! [`FrameError::Oversize`]; the decoder then skips that many bytes and resynchronises on the next
//! header, so one bad frame costs one frame and the decoder never buffers more than
//! `MAX_FRAME_LEN` bytes of payload.

use thiserror::Error;

/// Bytes of the length header in front of every payload.
pub const HEADER_LEN: usize = 2;

/// The largest payload of a frame, bytes. The largest order the planner writes is a few kB; 16 KiB
/// bounds what a peer can make the Pi buffer and stays below Noise's 65 535-byte message limit.
pub const MAX_FRAME_LEN: usize = 16 * 1024;

/// What went wrong with a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Error)]
pub enum FrameError {
    /// A payload (to send, or announced by a received header) longer than [`MAX_FRAME_LEN`].
    #[error("frame of {len_bytes} bytes exceeds the {max_bytes}-byte limit")]
    Oversize { len_bytes: usize, max_bytes: usize },
}

/// Appends `payload` to `out` as one frame (header and payload).
///
/// Fails, leaving `out` untouched, if the payload is longer than [`MAX_FRAME_LEN`].
pub fn encode_frame(payload: &[u8], out: &mut Vec<u8>) -> Result<(), FrameError> {
    let oversize = FrameError::Oversize {
        len_bytes: payload.len(),
        max_bytes: MAX_FRAME_LEN,
    };
    if payload.len() > MAX_FRAME_LEN {
        return Err(oversize);
    }
    let len = u16::try_from(payload.len()).map_err(|_| oversize)?;
    out.reserve(HEADER_LEN + payload.len());
    out.extend_from_slice(&len.to_be_bytes());
    out.extend_from_slice(payload);
    Ok(())
}

/// The sans-IO frame decoder: push bytes in any chunking, pull whole payloads out.
#[derive(Debug, Default)]
pub struct FrameDecoder {
    /// Bytes received and not yet returned as a frame, starting at a header.
    buffer: Vec<u8>,
    /// Bytes of an oversize frame still to be discarded before the next header.
    skip_bytes: usize,
}

impl FrameDecoder {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        let skipped = self.skip_bytes.min(bytes.len());
        self.skip_bytes -= skipped;
        self.buffer
            .extend_from_slice(bytes.get(skipped..).unwrap_or_default());
    }

    /// The next complete payload, `None` until one has fully arrived.
    ///
    /// An oversize header gives one `Err`; its payload is then skipped and decoding goes on.
    pub fn next_frame(&mut self) -> Result<Option<Vec<u8>>, FrameError> {
        let Some(header) = self.buffer.first_chunk::<HEADER_LEN>() else {
            return Ok(None);
        };
        let len_bytes = usize::from(u16::from_be_bytes(*header));
        if len_bytes > MAX_FRAME_LEN {
            let buffered = self.buffer.len() - HEADER_LEN;
            let dropped = buffered.min(len_bytes);
            self.skip_bytes = len_bytes - dropped;
            self.buffer.drain(..HEADER_LEN + dropped);
            return Err(FrameError::Oversize {
                len_bytes,
                max_bytes: MAX_FRAME_LEN,
            });
        }
        let end = HEADER_LEN + len_bytes;
        if self.buffer.len() < end {
            return Ok(None);
        }
        let payload = self
            .buffer
            .get(HEADER_LEN..end)
            .unwrap_or_default()
            .to_vec();
        self.buffer.drain(..end);
        Ok(Some(payload))
    }

    /// Bytes buffered towards the next frame (for tests and diagnostics).
    pub fn buffered_len(&self) -> usize {
        self.buffer.len()
    }
}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
mod tests {
    use super::*;
    use proptest::collection::vec;
    use proptest::prelude::*;

    /// Two frames, "hi" and an empty one, as they travel on the wire.
    const TWO_FRAMES: [u8; 6] = [0x00, 0x02, b'h', b'i', 0x00, 0x00];

    fn drain(decoder: &mut FrameDecoder) -> Vec<Result<Vec<u8>, FrameError>> {
        let mut out = Vec::new();
        loop {
            match decoder.next_frame() {
                Ok(None) => return out,
                Ok(Some(frame)) => out.push(Ok(frame)),
                Err(e) => out.push(Err(e)),
            }
        }
    }

    #[test]
    fn frames_encode_to_the_literal_bytes() {
        let mut out = Vec::new();
        encode_frame(b"hi", &mut out).unwrap();
        encode_frame(b"", &mut out).unwrap();
        assert_eq!(out, TWO_FRAMES);
    }

    #[test]
    fn literal_bytes_decode_to_the_frames() {
        let mut decoder = FrameDecoder::new();
        decoder.push(&TWO_FRAMES);
        assert_eq!(
            drain(&mut decoder),
            vec![Ok(b"hi".to_vec()), Ok(Vec::new())]
        );
        assert_eq!(decoder.buffered_len(), 0);
    }

    #[test]
    fn a_partial_frame_waits_for_the_rest() {
        let mut decoder = FrameDecoder::new();
        decoder.push(&TWO_FRAMES[..1]);
        assert_eq!(decoder.next_frame(), Ok(None));
        decoder.push(&TWO_FRAMES[1..3]);
        assert_eq!(decoder.next_frame(), Ok(None));
        decoder.push(&TWO_FRAMES[3..]);
        assert_eq!(decoder.next_frame(), Ok(Some(b"hi".to_vec())));
    }

    #[test]
    fn an_oversize_payload_is_refused_on_encoding() {
        let mut out = vec![7];
        let payload = vec![0; MAX_FRAME_LEN + 1];
        assert_eq!(
            encode_frame(&payload, &mut out),
            Err(FrameError::Oversize {
                len_bytes: MAX_FRAME_LEN + 1,
                max_bytes: MAX_FRAME_LEN
            })
        );
        assert_eq!(out, vec![7]);
        encode_frame(&payload[..MAX_FRAME_LEN], &mut out).unwrap();
        assert_eq!(out.len(), 1 + HEADER_LEN + MAX_FRAME_LEN);
    }

    #[test]
    fn an_oversize_header_is_reported_once_and_skipped() {
        // A header announcing 0xFFFF bytes, its 0xFFFF bytes in two chunks, then a good frame.
        let mut decoder = FrameDecoder::new();
        let mut first = vec![0xFF, 0xFF];
        first.extend(std::iter::repeat_n(0xAA, 1000));
        decoder.push(&first);
        assert_eq!(
            drain(&mut decoder),
            vec![Err(FrameError::Oversize {
                len_bytes: 0xFFFF,
                max_bytes: MAX_FRAME_LEN
            })]
        );
        let mut rest = vec![0xAA; 0xFFFF - 1000];
        rest.extend_from_slice(&TWO_FRAMES);
        decoder.push(&rest);
        assert_eq!(
            drain(&mut decoder),
            vec![Ok(b"hi".to_vec()), Ok(Vec::new())]
        );
        assert_eq!(decoder.buffered_len(), 0);
    }

    proptest! {
        #![proptest_config(ProptestConfig {
            rng_seed: proptest::test_runner::RngSeed::Fixed(0x6672_616d),
            ..ProptestConfig::default()
        })]

        #[test]
        fn any_chunking_gives_back_the_frames(
            payloads in vec(vec(any::<u8>(), 0..300), 0..8),
            cuts in vec(any::<prop::sample::Index>(), 0..12),
        ) {
            let mut stream = Vec::new();
            for p in &payloads {
                encode_frame(p, &mut stream).unwrap();
            }
            let mut cut_at: Vec<usize> = cuts.iter().map(|c| c.index(stream.len() + 1)).collect();
            cut_at.push(0);
            cut_at.push(stream.len());
            cut_at.sort_unstable();
            let mut decoder = FrameDecoder::new();
            let mut decoded = Vec::new();
            for pair in cut_at.windows(2) {
                decoder.push(&stream[pair[0]..pair[1]]);
                decoded.extend(drain(&mut decoder));
            }
            let expected: Vec<_> = payloads.into_iter().map(Ok).collect();
            prop_assert_eq!(decoded, expected);
        }

        #[test]
        fn arbitrary_bytes_never_panic_and_never_buffer_beyond_a_frame(
            chunks in vec(vec(any::<u8>(), 0..600), 0..20),
        ) {
            let mut decoder = FrameDecoder::new();
            for chunk in &chunks {
                decoder.push(chunk);
                for frame in drain(&mut decoder).into_iter().flatten() {
                    prop_assert!(frame.len() <= MAX_FRAME_LEN);
                }
                prop_assert!(decoder.buffered_len() < HEADER_LEN + MAX_FRAME_LEN);
            }
        }
    }
}
