//! The typed, sans-IO endpoint of the locomotive link: [`framing`](crate::framing) for the byte
//! stream, [`secure`](crate::secure) for the Noise session, postcard for the
//! [`Envelope`]s of [`protocol`](crate::protocol).
//!
//! An [`Endpoint`] is fed the transport's bytes ([`Endpoint::receive`], any chunking) and hands out
//! authenticated envelopes in order ([`Endpoint::next_message`]); what it has to send accumulates
//! until [`Endpoint::take_output`]. It never reads a clock, sleeps or touches a socket, so the same
//! code runs over TCP (the `tcp` module) and over the simulation's in-memory pipe stepped by the
//! virtual clock; with [`Entropy::Seeded`] on both ends a simulated session is bit for bit
//! reproducible.
//!
//! Nothing a peer sends can make it panic. Every frame it drops is counted in [`LinkCounters`]:
//! forged or tampered (`unauthenticated`), replayed or reordered (`replayed`), authentic but not an
//! envelope of the expected message type, or an oversize frame (`malformed`), an envelope of another
//! [`PROTOCOL_VERSION`] (`version_mismatch`). A failed handshake closes the session.

use std::collections::VecDeque;
use std::fmt;
use std::marker::PhantomData;

use serde::Serialize;
use serde::de::DeserializeOwned;
use thiserror::Error;

use crate::framing::{FrameDecoder, FrameError, MAX_FRAME_LEN, encode_frame};
use crate::protocol::{Envelope, FromLoco, PROTOCOL_VERSION, ToLoco};
pub use crate::secure::{CloseReason, Entropy, Psk, SessionState};
use crate::secure::{Opened, SecureError, SecureSession, TRANSPORT_OVERHEAD};

/// The controller's (or a tool's) end: it opens the session and sends [`ToLoco`].
pub type ControllerEndpoint = Endpoint<ToLoco, FromLoco>;

/// The locomotive bridge's end: it answers the handshake and sends [`FromLoco`].
pub type LocoEndpoint = Endpoint<FromLoco, ToLoco>;

/// Frames seen and dropped since the endpoint was made.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LinkCounters {
    /// Complete frames received (handshake and transport, good or bad).
    pub frames_in: u64,
    /// Frames queued for sending (handshake and transport).
    pub frames_out: u64,
    /// Frames that failed to decrypt or authenticate (forged, tampered, truncated), and failed
    /// handshake messages.
    pub unauthenticated: u64,
    /// Authentic frames whose nonce was not above the last accepted one (replayed or reordered).
    pub replayed: u64,
    /// Authentic frames that are not an envelope of the expected messages, and oversize frames.
    pub malformed: u64,
    /// Envelopes of another protocol version.
    pub version_mismatch: u64,
}

impl LinkCounters {
    /// Frames dropped for any reason.
    pub fn dropped(&self) -> u64 {
        self.unauthenticated
            .saturating_add(self.replayed)
            .saturating_add(self.malformed)
            .saturating_add(self.version_mismatch)
    }
}

/// Why an endpoint could not be made or could not send.
#[derive(Clone, Debug, PartialEq, Eq, Error)]
pub enum LinkError {
    #[error("cannot set up the link's Noise session: {0}")]
    Setup(String),
    #[error("the link's handshake is not finished yet")]
    NotEstablished,
    #[error("the link is closed: {0}")]
    Closed(CloseReason),
    #[error("cannot encode the message: {0}")]
    Encode(String),
    #[error("a {len_bytes}-byte message exceeds the link's {max_bytes}-byte limit")]
    TooLong { len_bytes: usize, max_bytes: usize },
    #[error("cannot encrypt the message: {0}")]
    Encrypt(String),
}

impl From<SecureError> for LinkError {
    fn from(e: SecureError) -> Self {
        match e {
            SecureError::Setup(text) => Self::Setup(text),
            SecureError::NotEstablished => Self::NotEstablished,
            SecureError::Closed(reason) => Self::Closed(reason),
            SecureError::TooLong { len_bytes } => Self::TooLong {
                len_bytes,
                max_bytes: MAX_FRAME_LEN - TRANSPORT_OVERHEAD,
            },
            SecureError::Encrypt(text) => Self::Encrypt(text),
        }
    }
}

impl From<FrameError> for LinkError {
    fn from(e: FrameError) -> Self {
        match e {
            FrameError::Oversize {
                len_bytes,
                max_bytes,
            } => Self::TooLong {
                len_bytes,
                max_bytes,
            },
        }
    }
}

/// One end of an authenticated, encrypted link sending `Out` and receiving `In`.
pub struct Endpoint<Out, In> {
    session: SecureSession,
    decoder: FrameDecoder,
    inbox: VecDeque<Envelope<In>>,
    output: Vec<u8>,
    next_seq: u32,
    counters: LinkCounters,
    sends: PhantomData<fn(Out)>,
}

impl<Out, In> fmt::Debug for Endpoint<Out, In> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Endpoint")
            .field("state", &self.session.state())
            .field("counters", &self.counters)
            .field("queued_in", &self.inbox.len())
            .field("queued_out_bytes", &self.output.len())
            .finish_non_exhaustive()
    }
}

impl<Out: Serialize, In: DeserializeOwned> Endpoint<Out, In> {
    /// The side that opens the session; its first handshake message is queued for output.
    pub fn initiator(psk: &Psk, entropy: Entropy) -> Result<Self, LinkError> {
        let (session, hello) = SecureSession::initiator(psk, entropy)?;
        let mut endpoint = Self::with_session(session);
        endpoint.queue_frame(&hello)?;
        Ok(endpoint)
    }

    /// The side that waits for a peer's handshake.
    pub fn responder(psk: &Psk, entropy: Entropy) -> Result<Self, LinkError> {
        Ok(Self::with_session(SecureSession::responder(psk, entropy)?))
    }

    fn with_session(session: SecureSession) -> Self {
        Self {
            session,
            decoder: FrameDecoder::new(),
            inbox: VecDeque::new(),
            output: Vec::new(),
            next_seq: 0,
            counters: LinkCounters::default(),
            sends: PhantomData,
        }
    }

    /// Feeds bytes from the transport, in any chunking. Bytes after the session closed are ignored.
    pub fn receive(&mut self, bytes: &[u8]) {
        if matches!(self.state(), SessionState::Closed(_)) {
            return;
        }
        self.decoder.push(bytes);
        loop {
            match self.decoder.next_frame() {
                Ok(None) => return,
                Ok(Some(frame)) => {
                    self.counters.frames_in += 1;
                    self.open_frame(&frame);
                }
                Err(FrameError::Oversize { .. }) => {
                    self.counters.frames_in += 1;
                    self.counters.malformed += 1;
                }
            }
            if matches!(self.state(), SessionState::Closed(_)) {
                return;
            }
        }
    }

    fn open_frame(&mut self, frame: &[u8]) {
        match self.session.open(frame) {
            Opened::Handshake { reply: None } | Opened::Ignored => {}
            Opened::Handshake { reply: Some(reply) } => {
                // A handshake message is far below the frame limit; failing here means a broken
                // session, so it ends like any other failed handshake.
                if self.queue_frame(&reply).is_err() {
                    self.session.close();
                }
            }
            Opened::Message(plaintext) => match decode_envelope::<In>(&plaintext) {
                Ok(envelope) => self.inbox.push_back(envelope),
                Err(EnvelopeError::Version { .. }) => self.counters.version_mismatch += 1,
                Err(EnvelopeError::Malformed) => self.counters.malformed += 1,
            },
            Opened::Unauthenticated | Opened::HandshakeFailed => self.counters.unauthenticated += 1,
            Opened::Replayed => self.counters.replayed += 1,
        }
    }

    /// The next authenticated envelope, in the order sent.
    pub fn next_message(&mut self) -> Option<Envelope<In>> {
        self.inbox.pop_front()
    }

    /// Encrypts and queues `message`; returns its envelope's sequence number.
    ///
    /// Fails while the handshake is under way, after the session closed, or for a message larger
    /// than a frame.
    pub fn send(&mut self, message: Out) -> Result<u32, LinkError> {
        match self.state() {
            SessionState::Handshaking => return Err(LinkError::NotEstablished),
            SessionState::Closed(reason) => return Err(LinkError::Closed(reason)),
            SessionState::Established => {}
        }
        let seq = self.next_seq;
        let plaintext = postcard::to_stdvec(&Envelope::new(seq, &message))
            .map_err(|e| LinkError::Encode(e.to_string()))?;
        self.send_plaintext(&plaintext)?;
        self.next_seq = seq.wrapping_add(1);
        Ok(seq)
    }

    /// Encrypts and queues one plaintext as a transport frame.
    fn send_plaintext(&mut self, plaintext: &[u8]) -> Result<(), LinkError> {
        let max_bytes = MAX_FRAME_LEN - TRANSPORT_OVERHEAD;
        if plaintext.len() > max_bytes {
            return Err(LinkError::TooLong {
                len_bytes: plaintext.len(),
                max_bytes,
            });
        }
        let frame = self.session.seal(plaintext)?;
        self.queue_frame(&frame)
    }

    fn queue_frame(&mut self, frame: &[u8]) -> Result<(), LinkError> {
        encode_frame(frame, &mut self.output)?;
        self.counters.frames_out += 1;
        Ok(())
    }

    /// The bytes to write to the transport since the last call.
    pub fn take_output(&mut self) -> Vec<u8> {
        std::mem::take(&mut self.output)
    }

    /// Whether there are bytes waiting for [`Endpoint::take_output`].
    pub fn has_output(&self) -> bool {
        !self.output.is_empty()
    }

    pub fn state(&self) -> SessionState {
        self.session.state()
    }

    /// Closes the session from this side: nothing more is sent or accepted.
    pub fn close(&mut self) {
        self.session.close();
    }

    pub fn counters(&self) -> LinkCounters {
        self.counters
    }
}

/// Why an authentic plaintext is not an envelope of the expected messages.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum EnvelopeError {
    Version { got: u16 },
    Malformed,
}

/// Decodes a plaintext into an envelope: the version first (so a peer of another version is told
/// apart from a broken one), then the whole envelope, which must use every byte.
fn decode_envelope<M: DeserializeOwned>(plaintext: &[u8]) -> Result<Envelope<M>, EnvelopeError> {
    let (version, _) =
        postcard::take_from_bytes::<u16>(plaintext).map_err(|_| EnvelopeError::Malformed)?;
    if version != PROTOCOL_VERSION {
        return Err(EnvelopeError::Version { got: version });
    }
    match postcard::take_from_bytes::<Envelope<M>>(plaintext) {
        Ok((envelope, [])) => Ok(envelope),
        _ => Err(EnvelopeError::Malformed),
    }
}

/// The pre-shared key of the fuzz target's responder (and of its recorded seed sessions).
pub const FUZZ_PSK: Psk = Psk::from_bytes([0x42; 32]);

/// The entropy seed of the fuzz target's responder; a recorded seed session must use it too.
pub const FUZZ_RESPONDER_SEED: u64 = 0x6c69_6e6b;

/// The body of the `link_frames` fuzz target: arbitrary bytes through a frame decoder, through a
/// locomotive's responder endpoint (key [`FUZZ_PSK`], seed [`FUZZ_RESPONDER_SEED`]), and each frame
/// straight into the envelope decoder both ways (the path a fuzzer cannot reach through the
/// encryption). Never panics; returns whether any envelope was accepted.
pub fn fuzz_one(bytes: &[u8]) -> bool {
    let mut accepted = false;
    let mut decoder = FrameDecoder::new();
    decoder.push(bytes);
    loop {
        match decoder.next_frame() {
            Ok(None) => break,
            Ok(Some(frame)) => {
                accepted |= decode_envelope::<ToLoco>(&frame).is_ok();
                accepted |= decode_envelope::<FromLoco>(&frame).is_ok();
            }
            Err(_) => {}
        }
    }
    let Ok(mut loco) = LocoEndpoint::responder(&FUZZ_PSK, Entropy::Seeded(FUZZ_RESPONDER_SEED))
    else {
        return accepted;
    };
    // Split at the middle as well: the endpoint must not care where reads end.
    let (first, second) = bytes.split_at(bytes.len() / 2);
    loco.receive(first);
    loco.receive(second);
    while loco.next_message().is_some() {
        accepted = true;
    }
    if loco.state() == SessionState::Established {
        let _ = loco.send(FromLoco::Ack { seq: 0 });
    }
    accepted
}

/// A recorded controller → locomotive session for the fuzz corpus: the controller's bytes (seeded
/// with `controller_seed`) to a responder keyed and seeded as [`fuzz_one`]'s, carrying `messages`.
pub fn record_controller_session(controller_seed: u64, messages: &[ToLoco]) -> Vec<u8> {
    let (Ok(mut controller), Ok(mut loco)) = (
        ControllerEndpoint::initiator(&FUZZ_PSK, Entropy::Seeded(controller_seed)),
        LocoEndpoint::responder(&FUZZ_PSK, Entropy::Seeded(FUZZ_RESPONDER_SEED)),
    ) else {
        return Vec::new();
    };
    let mut recorded = controller.take_output();
    loco.receive(&recorded);
    controller.receive(&loco.take_output());
    for message in messages {
        if controller.send(message.clone()).is_err() {
            break;
        }
    }
    recorded.extend(controller.take_output());
    recorded
}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
pub(crate) mod tests {
    use super::*;
    use crate::protocol::tests::sample_move;
    use crate::protocol::*;
    use crate::secure::NONCE_LEN;
    use proptest::collection::vec;
    use proptest::prelude::*;

    const KEY_HEX: &str = "8f1c5a0e9b7d3f2a6c4e8b0d1f3a5c7e9b1d3f5a7c9e0b2d4f6a8c0e2b4d6f81";

    fn psk() -> Psk {
        Psk::from_hex(KEY_HEX).unwrap()
    }

    pub(crate) fn sample_order() -> Order {
        Order {
            id: 17,
            loco: 2,
            moves: vec![sample_move(0), sample_move(1)],
        }
    }

    pub(crate) fn sample_status() -> LocoStatus {
        LocoStatus {
            loco: 2,
            t_ns: 1_500_000_000,
            state: AtoState::Stopping(StopCause::LinkSilent),
            order: Some(17),
            move_index: Some(1),
            along_mm: 812.5,
            speed_mm_per_s: 140.0,
            odometer_mm: 20_480.25,
            encoder_ticks: 123_456,
            eoa_mm: 1650.0,
            faults: vec![
                Fault::LinkDrops {
                    unauthenticated: 3,
                    replayed: 1,
                },
                Fault::ArduinoSilent { for_ms: 120 },
            ],
            clock_offset_ns: Some(-2_750_000),
        }
    }

    /// A connected pair (controller, locomotive), handshake done, seeded.
    pub(crate) fn connected(seeds: (u64, u64)) -> (ControllerEndpoint, LocoEndpoint) {
        let mut controller =
            ControllerEndpoint::initiator(&psk(), Entropy::Seeded(seeds.0)).unwrap();
        let mut loco = LocoEndpoint::responder(&psk(), Entropy::Seeded(seeds.1)).unwrap();
        assert_eq!(controller.state(), SessionState::Handshaking);
        loco.receive(&controller.take_output());
        assert_eq!(loco.state(), SessionState::Established);
        controller.receive(&loco.take_output());
        assert_eq!(controller.state(), SessionState::Established);
        (controller, loco)
    }

    /// Splits a stream of frames into the frames, headers included.
    fn frames_of(stream: &[u8]) -> Vec<Vec<u8>> {
        let mut decoder = FrameDecoder::new();
        decoder.push(stream);
        let mut frames = Vec::new();
        while let Ok(Some(payload)) = decoder.next_frame() {
            let mut framed = Vec::new();
            encode_frame(&payload, &mut framed).unwrap();
            frames.push(framed);
        }
        frames
    }

    fn finite() -> impl Strategy<Value = f64> {
        -1.0e6..1.0e6_f64
    }

    fn text() -> impl Strategy<Value = String> {
        vec(any::<char>(), 0..24).prop_map(|chars| chars.into_iter().collect())
    }

    fn arb_move() -> impl Strategy<Value = Move> {
        let kind = prop_oneof![
            Just(MoveKind::Drive),
            Just(MoveKind::Couple),
            Just(MoveKind::Push),
            Just(MoveKind::Uncouple),
            Just(MoveKind::Hump),
        ];
        let heading = prop_oneof![Just(Heading::FrontFirst), Just(Heading::RearFirst)];
        let leg = prop_oneof![Just(Leg::Left), Just(Leg::Straight), Just(Leg::Right)];
        let step =
            (any::<u32>(), any::<bool>(), finite()).prop_map(|(edge, reversed, length_mm)| {
                RouteStep {
                    edge,
                    reversed,
                    length_mm,
                }
            });
        let switch = (any::<u32>(), leg, finite()).prop_map(|(switch, leg, at_mm)| SwitchSetting {
            switch,
            leg,
            at_mm,
        });
        let section = (finite(), finite()).prop_map(|(from_mm, limit_mm_per_s)| SpeedSection {
            from_mm,
            limit_mm_per_s,
        });
        let obstacle =
            (text(), finite(), finite()).prop_map(|(name, from_mm, length_mm)| Obstacle {
                name,
                from_mm,
                length_mm,
            });
        (
            any::<u32>(),
            kind,
            heading,
            vec(step, 0..5),
            vec(switch, 0..4),
            vec(section, 0..4),
            finite(),
            vec(obstacle, 0..3),
            proptest::option::of(finite()),
        )
            .prop_map(
                |(
                    index,
                    kind,
                    heading,
                    route,
                    switches,
                    speed_profile,
                    stop_mm,
                    obstacles,
                    approach_mm_per_s,
                )| Move {
                    index,
                    kind,
                    heading,
                    route,
                    switches,
                    speed_profile,
                    stop_mm,
                    obstacles,
                    approach_mm_per_s,
                },
            )
    }

    fn arb_order() -> impl Strategy<Value = Order> {
        (any::<u32>(), any::<u16>(), vec(arb_move(), 0..4)).prop_map(|(id, loco, moves)| Order {
            id,
            loco,
            moves,
        })
    }

    fn arb_to_loco() -> impl Strategy<Value = ToLoco> {
        let role = prop_oneof![Just(PeerRole::Controller), Just(PeerRole::Tool)];
        prop_oneof![
            (role, text()).prop_map(|(role, name)| ToLoco::Hello { role, name }),
            arb_order().prop_map(ToLoco::Order),
            (any::<u32>(), any::<u32>(), finite()).prop_map(|(order, move_index, eoa_mm)| {
                ToLoco::Authority(MovementAuthority {
                    order,
                    move_index,
                    eoa_mm,
                })
            }),
            (
                any::<u32>(),
                any::<u32>(),
                any::<i64>(),
                finite(),
                finite(),
                finite()
            )
                .prop_map(
                    |(order, move_index, t_ns, along_mm, speed_mm_per_s, sigma_mm)| {
                        ToLoco::Position(PositionUpdate {
                            order,
                            move_index,
                            t_ns,
                            along_mm,
                            speed_mm_per_s,
                            sigma_mm,
                        })
                    }
                ),
            any::<i64>().prop_map(|t_ns| ToLoco::Heartbeat { t_ns }),
            text().prop_map(|reason| ToLoco::EmergencyStop { reason }),
            Just(ToLoco::Resume),
            any::<u32>().prop_map(|order| ToLoco::Cancel { order }),
        ]
    }

    fn arb_stop_cause() -> impl Strategy<Value = StopCause> {
        prop_oneof![
            Just(StopCause::EmergencyStop),
            Just(StopCause::LinkSilent),
            Just(StopCause::PositionDisagreement),
            Just(StopCause::Overspeed),
            Just(StopCause::ArduinoSilent),
        ]
    }

    fn arb_refusal() -> impl Strategy<Value = Refusal> {
        prop_oneof![
            (any::<u16>(), any::<u16>())
                .prop_map(|(got, expected)| Refusal::Version { got, expected }),
            (any::<u16>(), any::<u16>())
                .prop_map(|(got, expected)| Refusal::WrongLoco { got, expected }),
            Just(Refusal::Moving),
            arb_stop_cause().prop_map(Refusal::Stopped),
            (any::<u32>(), any::<u32>())
                .prop_map(|(order, index)| Refusal::NoSuchMove { order, index }),
            (finite(), finite())
                .prop_map(|(asked_mm, min_mm)| Refusal::ShortenedWhileMoving { asked_mm, min_mm }),
            text().prop_map(Refusal::BadOrder),
            text().prop_map(Refusal::NotController),
        ]
    }

    fn arb_fault() -> impl Strategy<Value = Fault> {
        prop_oneof![
            finite().prop_map(|difference_mm| Fault::PositionDisagreement { difference_mm }),
            any::<u32>().prop_map(|for_ms| Fault::ArduinoSilent { for_ms }),
            (any::<u32>(), any::<u32>()).prop_map(|(unauthenticated, replayed)| {
                Fault::LinkDrops {
                    unauthenticated,
                    replayed,
                }
            }),
        ]
    }

    fn arb_status() -> impl Strategy<Value = LocoStatus> {
        let state = prop_oneof![
            Just(AtoState::Idle),
            Just(AtoState::WaitingForAuthority),
            Just(AtoState::Driving),
            Just(AtoState::Arrived),
            arb_stop_cause().prop_map(AtoState::Stopping),
        ];
        (
            (any::<u16>(), any::<i64>(), state),
            (
                proptest::option::of(any::<u32>()),
                proptest::option::of(any::<u32>()),
            ),
            (finite(), finite(), finite(), any::<u64>(), finite()),
            (vec(arb_fault(), 0..4), proptest::option::of(any::<i64>())),
        )
            .prop_map(
                |(
                    (loco, t_ns, state),
                    (order, move_index),
                    (along_mm, speed_mm_per_s, odometer_mm, encoder_ticks, eoa_mm),
                    (faults, clock_offset_ns),
                )| LocoStatus {
                    loco,
                    t_ns,
                    state,
                    order,
                    move_index,
                    along_mm,
                    speed_mm_per_s,
                    odometer_mm,
                    encoder_ticks,
                    eoa_mm,
                    faults,
                    clock_offset_ns,
                },
            )
    }

    fn arb_from_loco() -> impl Strategy<Value = FromLoco> {
        prop_oneof![
            arb_status().prop_map(FromLoco::Status),
            any::<u32>().prop_map(|seq| FromLoco::Ack { seq }),
            (any::<u32>(), arb_refusal())
                .prop_map(|(seq, reason)| FromLoco::Refused { seq, reason }),
        ]
    }

    /// The postcard encoding of an envelope, as the link puts it in a frame.
    fn encoded<M: Serialize>(seq: u32, message: &M) -> Vec<u8> {
        postcard::to_stdvec(&Envelope::new(seq, message)).unwrap()
    }

    #[test]
    fn envelopes_have_the_literal_postcard_layout() {
        // version 3, seq 300 (varint ac 02), ToLoco variant 4 (Heartbeat), t_ns −1 (zigzag 01).
        assert_eq!(
            encoded(300, &ToLoco::Heartbeat { t_ns: -1 }),
            [0x03, 0xac, 0x02, 0x04, 0x01]
        );
        // ToLoco variant 7 (Cancel, new in version 2), order 9.
        assert_eq!(
            encoded(1, &ToLoco::Cancel { order: 9 }),
            [0x03, 0x01, 0x07, 0x09]
        );
        // FromLoco variant 1 (Ack), seq 5.
        assert_eq!(
            encoded(0, &FromLoco::Ack { seq: 5 }),
            [0x03, 0x00, 0x01, 0x05]
        );
        // A status ends with its clock offset (new in version 3): none is one 00, Some(−3) is
        // 01 then the zigzag varint 05.
        let mut status = sample_status();
        status.clock_offset_ns = None;
        let none = encoded(0, &FromLoco::Status(status.clone()));
        assert_eq!(none.last(), Some(&0x00));
        status.clock_offset_ns = Some(-3);
        let some = encoded(0, &FromLoco::Status(status));
        assert_eq!(some[some.len() - 2..], [0x01, 0x05]);
        assert_eq!(some.len(), none.len() + 1);
    }

    #[test]
    fn envelopes_of_another_version_or_with_extra_bytes_are_refused() {
        let mut wrong_version = encoded(0, &ToLoco::Resume);
        wrong_version[0] = 1;
        assert_eq!(
            decode_envelope::<ToLoco>(&wrong_version),
            Err(EnvelopeError::Version { got: 1 })
        );
        let mut trailing = encoded(0, &ToLoco::Resume);
        trailing.push(0);
        assert_eq!(
            decode_envelope::<ToLoco>(&trailing),
            Err(EnvelopeError::Malformed)
        );
        assert_eq!(
            decode_envelope::<ToLoco>(&[]),
            Err(EnvelopeError::Malformed)
        );
        assert_eq!(
            decode_envelope::<ToLoco>(&encoded(0, &ToLoco::Resume)),
            Ok(Envelope::new(0, ToLoco::Resume))
        );
    }

    #[test]
    fn a_session_carries_every_kind_both_ways() {
        let (mut controller, mut loco) = connected((1, 2));
        let to_loco = vec![
            ToLoco::Hello {
                role: PeerRole::Controller,
                name: "yardmaster".to_owned(),
            },
            ToLoco::Order(sample_order()),
            ToLoco::Authority(MovementAuthority {
                order: 17,
                move_index: 0,
                eoa_mm: 1650.0,
            }),
            ToLoco::Position(PositionUpdate {
                order: 17,
                move_index: 0,
                t_ns: 2_000_000,
                along_mm: 12.5,
                speed_mm_per_s: 80.0,
                sigma_mm: 3.0,
            }),
            ToLoco::Heartbeat { t_ns: 2_050_000 },
            ToLoco::EmergencyStop {
                reason: "operator".to_owned(),
            },
            ToLoco::Resume,
        ];
        for (i, m) in to_loco.iter().enumerate() {
            assert_eq!(controller.send(m.clone()).unwrap(), i as u32);
        }
        // One byte at a time: the endpoint must not care how reads split the stream.
        for byte in controller.take_output() {
            loco.receive(&[byte]);
        }
        for (i, m) in to_loco.into_iter().enumerate() {
            assert_eq!(loco.next_message(), Some(Envelope::new(i as u32, m)));
        }
        assert_eq!(loco.next_message(), None);

        let from_loco = vec![
            FromLoco::Status(sample_status()),
            FromLoco::Ack { seq: 1 },
            FromLoco::Refused {
                seq: 2,
                reason: Refusal::ShortenedWhileMoving {
                    asked_mm: 100.0,
                    min_mm: 240.5,
                },
            },
        ];
        for m in &from_loco {
            loco.send(m.clone()).unwrap();
        }
        controller.receive(&loco.take_output());
        for (i, m) in from_loco.into_iter().enumerate() {
            assert_eq!(controller.next_message(), Some(Envelope::new(i as u32, m)));
        }
        // 1 handshake + 7 messages in, 1 handshake reply + 3 out.
        let counters = loco.counters();
        assert_eq!((counters.frames_in, counters.frames_out), (8, 4));
        assert_eq!(counters.dropped(), 0);
        assert_eq!(controller.counters().dropped(), 0);
    }

    #[test]
    fn nothing_is_sent_before_the_handshake_or_after_closing() {
        let mut controller = ControllerEndpoint::initiator(&psk(), Entropy::Os).unwrap();
        assert_eq!(
            controller.send(ToLoco::Resume),
            Err(LinkError::NotEstablished)
        );
        controller.close();
        assert_eq!(
            controller.send(ToLoco::Resume),
            Err(LinkError::Closed(CloseReason::Local))
        );
    }

    #[test]
    fn a_forged_handshake_closes_the_session_and_is_counted() {
        let forger_key = Psk::from_bytes([0x13; 32]);
        let mut forger = ControllerEndpoint::initiator(&forger_key, Entropy::Os).unwrap();
        let mut loco = LocoEndpoint::responder(&psk(), Entropy::Os).unwrap();
        loco.receive(&forger.take_output());
        assert_eq!(
            loco.state(),
            SessionState::Closed(CloseReason::HandshakeFailed)
        );
        assert!(!loco.has_output(), "no reply to a forged handshake");
        assert_eq!(loco.counters().unauthenticated, 1);
        // Whatever follows is ignored.
        loco.receive(&[0, 3, 1, 2, 3]);
        assert_eq!(loco.counters().frames_in, 1);
        assert_eq!(loco.next_message(), None);
    }

    #[test]
    fn a_controller_facing_an_impostor_closes() {
        let mut controller = ControllerEndpoint::initiator(&psk(), Entropy::Os).unwrap();
        let mut impostor =
            LocoEndpoint::responder(&Psk::from_bytes([0x13; 32]), Entropy::Os).unwrap();
        impostor.receive(&controller.take_output());
        assert!(!impostor.has_output());
        // The impostor makes up an answer of the right size.
        let mut fake = Vec::new();
        encode_frame(&[0x5a; 48], &mut fake).unwrap();
        controller.receive(&fake);
        assert_eq!(
            controller.state(),
            SessionState::Closed(CloseReason::HandshakeFailed)
        );
        assert_eq!(controller.counters().unauthenticated, 1);
    }

    #[test]
    fn a_tampered_frame_is_dropped_and_the_next_one_taken() {
        let (mut controller, mut loco) = connected((3, 4));
        controller.send(ToLoco::Heartbeat { t_ns: 1 }).unwrap();
        controller.send(ToLoco::Heartbeat { t_ns: 2 }).unwrap();
        let frames = frames_of(&controller.take_output());
        let mut tampered = frames[0].clone();
        let last = tampered.len() - 1;
        tampered[last] ^= 0x01;
        loco.receive(&tampered);
        loco.receive(&frames[1]);
        assert_eq!(
            loco.next_message(),
            Some(Envelope::new(1, ToLoco::Heartbeat { t_ns: 2 }))
        );
        assert_eq!(loco.next_message(), None);
        assert_eq!(loco.counters().unauthenticated, 1);
        assert_eq!(loco.state(), SessionState::Established);
    }

    #[test]
    fn replayed_and_reordered_frames_are_dropped_and_counted() {
        let (mut controller, mut loco) = connected((5, 6));
        controller.send(ToLoco::Heartbeat { t_ns: 1 }).unwrap();
        controller
            .send(ToLoco::EmergencyStop {
                reason: "x".to_owned(),
            })
            .unwrap();
        controller.send(ToLoco::Heartbeat { t_ns: 3 }).unwrap();
        let frames = frames_of(&controller.take_output());
        loco.receive(&frames[0]);
        loco.receive(&frames[2]);
        loco.receive(&frames[1]); // reordered: older than the last accepted
        loco.receive(&frames[2]); // replayed
        loco.receive(&frames[0]); // replayed
        let seqs: Vec<u32> = std::iter::from_fn(|| loco.next_message())
            .map(|e| e.seq)
            .collect();
        assert_eq!(seqs, [0, 2]);
        assert_eq!(loco.counters().replayed, 3);
        assert_eq!(loco.counters().unauthenticated, 0);
    }

    #[test]
    fn a_frame_from_another_session_is_unauthenticated() {
        let (mut controller_a, _loco_a) = connected((7, 8));
        let (_controller_b, mut loco_b) = connected((9, 10));
        controller_a.send(ToLoco::Resume).unwrap();
        loco_b.receive(&controller_a.take_output());
        assert_eq!(loco_b.next_message(), None);
        assert_eq!(loco_b.counters().unauthenticated, 1);
    }

    #[test]
    fn wrong_versions_and_wrong_types_are_counted_not_delivered() {
        let (mut controller, mut loco) = connected((1, 2));
        // Plaintexts as (version, seq, variant): 6 is Resume, 0xC8 no ToLoco variant at all; the
        // last has a stray byte after a valid envelope.
        let plaintexts: [&[u8]; 4] = [&[2, 0, 6], &[3, 1, 0xC8], &[3, 2, 6, 0], &[3, 3, 6]];
        for plaintext in plaintexts {
            controller.send_plaintext(plaintext).unwrap();
        }
        loco.receive(&controller.take_output());
        assert_eq!(loco.next_message(), Some(Envelope::new(3, ToLoco::Resume)));
        assert_eq!(loco.next_message(), None);
        assert_eq!(loco.counters().version_mismatch, 1);
        assert_eq!(loco.counters().malformed, 2);
    }

    #[test]
    fn an_oversize_frame_is_counted_and_the_stream_goes_on() {
        let (mut controller, mut loco) = connected((11, 12));
        controller.send(ToLoco::Resume).unwrap();
        let mut stream = vec![0xFF, 0xFF];
        stream.extend(std::iter::repeat_n(0, 0xFFFF));
        stream.extend(controller.take_output());
        loco.receive(&stream);
        assert_eq!(loco.next_message(), Some(Envelope::new(0, ToLoco::Resume)));
        assert_eq!(loco.counters().malformed, 1);
    }

    #[test]
    fn a_message_larger_than_a_frame_is_refused() {
        let (mut controller, _loco) = connected((13, 14));
        let huge = ToLoco::EmergencyStop {
            reason: "x".repeat(MAX_FRAME_LEN),
        };
        assert!(matches!(
            controller.send(huge),
            Err(LinkError::TooLong { .. })
        ));
        // The session is still usable.
        assert_eq!(controller.send(ToLoco::Resume), Ok(0));
    }

    #[test]
    fn seeded_sessions_write_identical_bytes() {
        let run = || {
            let mut controller =
                ControllerEndpoint::initiator(&psk(), Entropy::Seeded(21)).unwrap();
            let mut loco = LocoEndpoint::responder(&psk(), Entropy::Seeded(22)).unwrap();
            let mut wire = controller.take_output();
            loco.receive(&wire);
            let reply = loco.take_output();
            controller.receive(&reply);
            wire.extend(reply);
            controller.send(ToLoco::Order(sample_order())).unwrap();
            loco.send(FromLoco::Status(sample_status())).unwrap();
            wire.extend(controller.take_output());
            wire.extend(loco.take_output());
            wire
        };
        let first = run();
        assert_eq!(first, run());
        // Frame 1 is the handshake (2 + 48 bytes), then 2 + 48 for the reply.
        assert_eq!(u16::from_be_bytes([first[0], first[1]]), 48);
        assert_eq!(u16::from_be_bytes([first[50], first[51]]), 48);
        // The first transport frame has nonce 0.
        assert_eq!(first[102..102 + NONCE_LEN], [0; NONCE_LEN]);
    }

    #[test]
    fn the_recorded_fuzz_session_is_accepted() {
        let recorded = record_controller_session(1, &[ToLoco::Resume]);
        assert!(fuzz_one(&recorded));
        assert!(!fuzz_one(&recorded[..recorded.len() - 1]));
        assert!(!fuzz_one(b"not a frame"));
    }

    proptest! {
        #![proptest_config(ProptestConfig {
            rng_seed: proptest::test_runner::RngSeed::Fixed(0x6c69_6e6b),
            cases: 128,
            ..ProptestConfig::default()
        })]

        #[test]
        fn to_loco_envelopes_decode_to_what_was_encoded(seq in any::<u32>(), m in arb_to_loco()) {
            let bytes = encoded(seq, &m);
            prop_assert_eq!(decode_envelope::<ToLoco>(&bytes), Ok(Envelope::new(seq, m)));
        }

        #[test]
        fn from_loco_envelopes_decode_to_what_was_encoded(seq in any::<u32>(), m in arb_from_loco()) {
            let bytes = encoded(seq, &m);
            prop_assert_eq!(decode_envelope::<FromLoco>(&bytes), Ok(Envelope::new(seq, m)));
        }

        #[test]
        fn messages_cross_the_session_unchanged(
            to_loco in vec(arb_to_loco(), 1..4),
            from_loco in vec(arb_from_loco(), 1..4),
        ) {
            let (mut controller, mut loco) = connected((31, 32));
            for m in &to_loco {
                controller.send(m.clone()).unwrap();
            }
            for m in &from_loco {
                loco.send(m.clone()).unwrap();
            }
            loco.receive(&controller.take_output());
            controller.receive(&loco.take_output());
            let got_to: Vec<ToLoco> = std::iter::from_fn(|| loco.next_message()).map(|e| e.message).collect();
            let got_from: Vec<FromLoco> =
                std::iter::from_fn(|| controller.next_message()).map(|e| e.message).collect();
            prop_assert_eq!(got_to, to_loco);
            prop_assert_eq!(got_from, from_loco);
        }

        #[test]
        fn garbage_never_panics_and_delivers_nothing(
            chunks in vec(vec(any::<u8>(), 0..200), 0..10),
        ) {
            let (_controller, mut loco) = connected((41, 42));
            for chunk in &chunks {
                loco.receive(chunk);
            }
            prop_assert_eq!(loco.next_message(), None);
            let mut fresh = LocoEndpoint::responder(&psk(), Entropy::Seeded(43)).unwrap();
            for chunk in &chunks {
                fresh.receive(chunk);
            }
            prop_assert_eq!(fresh.next_message(), None);
            let _ = fuzz_one(&chunks.concat());
        }

        #[test]
        fn any_bit_flip_in_a_transport_frame_is_caught(bit in 0..(8 * 30_usize)) {
            let (mut controller, mut loco) = connected((51, 52));
            controller.send(ToLoco::Heartbeat { t_ns: 77 }).unwrap();
            let mut frame = controller.take_output();
            // Flip a bit of the nonce, ciphertext or tag (not the length header).
            let at = 2 + (bit / 8) % (frame.len() - 2);
            frame[at] ^= 1 << (bit % 8);
            loco.receive(&frame);
            prop_assert_eq!(loco.next_message(), None);
            prop_assert_eq!(loco.counters().unauthenticated, 1);
        }
    }
}
