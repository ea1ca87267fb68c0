//! The Noise session that authenticates and encrypts every frame of the locomotive link.
//!
//! Pattern `Noise_NNpsk0_25519_ChaChaPoly_BLAKE2s` (Noise spec rev. 34, §9 "Pre-shared symmetric
//! keys"): both sides hold the locomotive's 32-byte pre-shared key ([`Psk`]), there are no static
//! keys, and the handshake is two messages:
//!
//! ```text
//! -> psk, e        initiator (controller or stop tool): its ephemeral key, encrypted payload
//! <- e, ee         responder (the locomotive's bridge)
//! ```
//!
//! The psk is mixed in before the first payload, so the responder already rejects message 1 of a
//! peer without the key; whoever lacks the key can neither complete a handshake nor forge a frame.
//! The ephemeral-ephemeral DH gives each session fresh keys, so a recorded session stays secret even
//! if the psk leaks later.
//!
//! Transport messages carry their nonce explicitly: `nonce (u64, big-endian) ‖ ciphertext ‖ tag`,
//! decrypted with snow's `StatelessTransportState`. The nonce is bound by the AEAD, so it cannot be
//! altered, and the receiver accepts only nonces above the last one it accepted: a replayed or
//! reordered frame decrypts fine but is dropped as [`Opened::Replayed`]; a frame that fails to
//! decrypt (forged, tampered, truncated) is dropped as [`Opened::Unauthenticated`]. A handshake
//! message that fails closes the session ([`CloseReason::HandshakeFailed`]).
//!
//! Entropy: [`Entropy::Os`] uses snow's default resolver (getrandom). [`Entropy::Seeded`] swaps in a
//! ChaCha20 generator seeded with the given number, so a simulated run writes the same bytes every
//! time; it is for simulation and tests only, never for a real locomotive.

use std::fmt;

use rand::{Rng as _, SeedableRng as _};
use rand_chacha::ChaCha20Rng;
use snow::params::{CipherChoice, DHChoice, HashChoice, NoiseParams};
use snow::resolvers::{CryptoResolver, DefaultResolver};
use snow::types::{Cipher, Dh, Hash, Random};
use snow::{Builder, HandshakeState, StatelessTransportState};
use thiserror::Error;
use zeroize::{Zeroize, ZeroizeOnDrop, Zeroizing};

/// The Noise protocol name of the link.
pub const NOISE_PATTERN: &str = "Noise_NNpsk0_25519_ChaChaPoly_BLAKE2s";

/// Bytes mixed into the handshake hash: a session of another protocol cannot be confused with ours.
pub const PROLOGUE: &[u8] = b"yardmaster locomotive link";

/// Length of a pre-shared key, bytes.
pub const PSK_LEN: usize = 32;

/// Length of the explicit nonce in front of every transport message, bytes.
pub const NONCE_LEN: usize = 8;

/// Length of the ChaCha20-Poly1305 authentication tag, bytes.
pub const TAG_LEN: usize = 16;

/// Bytes a transport message adds to its plaintext.
pub const TRANSPORT_OVERHEAD: usize = NONCE_LEN + TAG_LEN;

/// Noise's largest message, bytes (spec §3).
const NOISE_MAX_MSG_LEN: usize = 65_535;

/// The position of the psk token in the pattern (`psk0`: before the first message's tokens).
const PSK_LOCATION: u8 = 0;

/// A locomotive's 32-byte pre-shared key.
///
/// Its `Debug` never shows the key, and its bytes are overwritten with zeros when it is dropped
/// (`zeroize`, whose writes the compiler may not optimise away), so a freed key does not linger in
/// memory that is reused. Copies made while parsing or writing a key file are wiped the same way.
#[derive(Clone, PartialEq, Eq)]
pub struct Psk([u8; PSK_LEN]);

impl Zeroize for Psk {
    fn zeroize(&mut self) {
        self.0.zeroize();
    }
}

impl Drop for Psk {
    fn drop(&mut self) {
        self.zeroize();
    }
}

impl ZeroizeOnDrop for Psk {}

/// Why a key file's text is not a key.
#[derive(Clone, Debug, PartialEq, Eq, Error)]
pub enum PskError {
    #[error("a pre-shared key is {expected} hex digits, this one has {got}")]
    Length { got: usize, expected: usize },
    #[error("a pre-shared key is hex digits only; character {index} is {found:?}")]
    NotHex { index: usize, found: char },
}

impl Psk {
    pub const fn from_bytes(bytes: [u8; PSK_LEN]) -> Self {
        Self(bytes)
    }

    /// Parses a key file's text: 64 hex digits (either case), surrounding whitespace ignored.
    pub fn from_hex(text: &str) -> Result<Self, PskError> {
        let digits = text.trim();
        let count = digits.chars().count();
        if let Some((index, found)) = digits
            .chars()
            .enumerate()
            .find(|(_, c)| !c.is_ascii_hexdigit())
        {
            return Err(PskError::NotHex { index, found });
        }
        if count != 2 * PSK_LEN {
            return Err(PskError::Length {
                got: count,
                expected: 2 * PSK_LEN,
            });
        }
        let mut key = Zeroizing::new([0; PSK_LEN]);
        for (byte, pair) in key.iter_mut().zip(digits.as_bytes().chunks_exact(2)) {
            *byte = (hex_value(pair[0]) << 4) | hex_value(pair[1]);
        }
        Ok(Self(*key))
    }

    /// The key as 64 lower-case hex digits, as in a key file; the text is wiped when dropped.
    pub fn to_hex(&self) -> Zeroizing<String> {
        let mut hex = Zeroizing::new(String::with_capacity(2 * PSK_LEN));
        for byte in &self.0 {
            hex.push(char::from(HEX_DIGITS[usize::from(byte >> 4)]));
            hex.push(char::from(HEX_DIGITS[usize::from(byte & 0x0F)]));
        }
        hex
    }

    pub fn as_bytes(&self) -> &[u8; PSK_LEN] {
        &self.0
    }
}

impl fmt::Debug for Psk {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("Psk(..)")
    }
}

/// The lower-case hex digits, by value.
const HEX_DIGITS: &[u8; 16] = b"0123456789abcdef";

/// The value of an ASCII hex digit (already checked to be one).
fn hex_value(digit: u8) -> u8 {
    match digit {
        b'0'..=b'9' => digit - b'0',
        b'a'..=b'f' => digit - b'a' + 10,
        b'A'..=b'F' => digit - b'A' + 10,
        _ => 0,
    }
}

/// Where the session's ephemeral keys come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Entropy {
    /// The operating system's generator: every real session.
    Os,
    /// A ChaCha20 generator seeded with this number: simulation and tests, reproducible bit for bit.
    /// Give the two ends of a link different seeds.
    Seeded(u64),
}

/// snow's default primitives with a seeded ChaCha20 generator.
struct SeededResolver {
    seed: u64,
}

/// snow's `Random` over a ChaCha20 generator.
struct SeededRandom(ChaCha20Rng);

impl Random for SeededRandom {
    fn try_fill_bytes(&mut self, dest: &mut [u8]) -> Result<(), snow::Error> {
        self.0.fill_bytes(dest);
        Ok(())
    }
}

impl CryptoResolver for SeededResolver {
    fn resolve_rng(&self) -> Option<Box<dyn Random>> {
        Some(Box::new(SeededRandom(ChaCha20Rng::seed_from_u64(
            self.seed,
        ))))
    }

    fn resolve_dh(&self, choice: &DHChoice) -> Option<Box<dyn Dh>> {
        DefaultResolver.resolve_dh(choice)
    }

    fn resolve_hash(&self, choice: &HashChoice) -> Option<Box<dyn Hash>> {
        DefaultResolver.resolve_hash(choice)
    }

    fn resolve_cipher(&self, choice: &CipherChoice) -> Option<Box<dyn Cipher>> {
        DefaultResolver.resolve_cipher(choice)
    }
}

/// Where a session is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SessionState {
    /// The Noise handshake is under way; nothing can be sent yet.
    Handshaking,
    /// Keys agreed: frames flow both ways.
    Established,
    /// Over; nothing more is sent or accepted.
    Closed(CloseReason),
}

/// Why a session ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Error)]
pub enum CloseReason {
    /// A handshake message failed: the peer lacks the pre-shared key, or the bytes are not Noise.
    #[error("the handshake failed (wrong pre-shared key, or not a peer of this link)")]
    HandshakeFailed,
    /// The 2⁶⁴ − 1 nonces of a direction are used up; a new session is needed.
    #[error("the session's nonces are used up")]
    NoncesExhausted,
    /// This side closed it.
    #[error("closed by this side")]
    Local,
}

/// Why the secure layer could not do what was asked.
#[derive(Clone, Debug, PartialEq, Eq, Error)]
pub enum SecureError {
    #[error("cannot set up the Noise session: {0}")]
    Setup(String),
    #[error("the session is not established yet (handshake under way)")]
    NotEstablished,
    #[error("the session is closed: {0}")]
    Closed(CloseReason),
    #[error("a {len_bytes}-byte plaintext does not fit a Noise message")]
    TooLong { len_bytes: usize },
    #[error("encryption failed: {0}")]
    Encrypt(String),
}

/// What became of a received frame.
#[derive(Debug, PartialEq, Eq)]
pub enum Opened {
    /// A handshake message was taken; `reply`, if any, is the handshake message to send back.
    Handshake { reply: Option<Vec<u8>> },
    /// An authentic transport message, newer than any before: its plaintext.
    Message(Vec<u8>),
    /// The frame failed to decrypt: forged, tampered with or truncated. Dropped.
    Unauthenticated,
    /// Authentic, but its nonce is not above the last accepted one: replayed or reordered. Dropped.
    Replayed,
    /// A handshake message failed; the session is now closed.
    HandshakeFailed,
    /// The session was already closed; the frame was ignored.
    Ignored,
}

enum Phase {
    Handshake(Box<HandshakeState>),
    Transport(Box<Transport>),
    Closed(CloseReason),
}

struct Transport {
    state: StatelessTransportState,
    /// The nonce of the next message sent.
    send_nonce: u64,
    /// The highest nonce accepted so far.
    last_received_nonce: Option<u64>,
}

/// One end of a Noise session over frames (sans-IO: frames in, frames out).
pub struct SecureSession {
    phase: Phase,
}

impl fmt::Debug for SecureSession {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("SecureSession")
            .field("state", &self.state())
            .finish_non_exhaustive()
    }
}

impl SecureSession {
    /// The initiator (controller or tool) and its first handshake message, to send as a frame.
    pub fn initiator(psk: &Psk, entropy: Entropy) -> Result<(Self, Vec<u8>), SecureError> {
        let mut handshake = builder(entropy)?
            .psk(PSK_LOCATION, psk.as_bytes())
            .and_then(|b| b.prologue(PROLOGUE))
            .and_then(Builder::build_initiator)
            .map_err(setup_error)?;
        let mut message = vec![0; NOISE_MAX_MSG_LEN];
        let len = handshake
            .write_message(&[], &mut message)
            .map_err(setup_error)?;
        message.truncate(len);
        let session = Self {
            phase: Phase::Handshake(Box::new(handshake)),
        };
        Ok((session, message))
    }

    /// The responder (the locomotive's bridge), waiting for the initiator's first message.
    pub fn responder(psk: &Psk, entropy: Entropy) -> Result<Self, SecureError> {
        let handshake = builder(entropy)?
            .psk(PSK_LOCATION, psk.as_bytes())
            .and_then(|b| b.prologue(PROLOGUE))
            .and_then(Builder::build_responder)
            .map_err(setup_error)?;
        Ok(Self {
            phase: Phase::Handshake(Box::new(handshake)),
        })
    }

    pub fn state(&self) -> SessionState {
        match &self.phase {
            Phase::Handshake(_) => SessionState::Handshaking,
            Phase::Transport(_) => SessionState::Established,
            Phase::Closed(reason) => SessionState::Closed(*reason),
        }
    }

    /// Ends the session; later frames are ignored and sending fails.
    pub fn close(&mut self) {
        if !matches!(self.phase, Phase::Closed(_)) {
            self.phase = Phase::Closed(CloseReason::Local);
        }
    }

    /// Takes one received frame.
    pub fn open(&mut self, frame: &[u8]) -> Opened {
        let phase = std::mem::replace(&mut self.phase, Phase::Closed(CloseReason::Local));
        let (phase, opened) = match phase {
            Phase::Handshake(handshake) => read_handshake(handshake, frame),
            Phase::Transport(mut transport) => {
                let opened = transport.open(frame);
                (Phase::Transport(transport), opened)
            }
            Phase::Closed(reason) => (Phase::Closed(reason), Opened::Ignored),
        };
        self.phase = phase;
        opened
    }

    /// Encrypts one plaintext into a transport frame.
    pub fn seal(&mut self, plaintext: &[u8]) -> Result<Vec<u8>, SecureError> {
        let transport = match &mut self.phase {
            Phase::Handshake(_) => return Err(SecureError::NotEstablished),
            Phase::Closed(reason) => return Err(SecureError::Closed(*reason)),
            Phase::Transport(transport) => transport,
        };
        if transport.send_nonce == u64::MAX {
            self.phase = Phase::Closed(CloseReason::NoncesExhausted);
            return Err(SecureError::Closed(CloseReason::NoncesExhausted));
        }
        transport.seal(plaintext)
    }
}

impl Transport {
    fn open(&mut self, frame: &[u8]) -> Opened {
        let Some((nonce_bytes, ciphertext)) = frame.split_first_chunk::<NONCE_LEN>() else {
            return Opened::Unauthenticated;
        };
        if ciphertext.len() < TAG_LEN {
            return Opened::Unauthenticated;
        }
        let nonce = u64::from_be_bytes(*nonce_bytes);
        let mut plaintext = vec![0; ciphertext.len() - TAG_LEN];
        let Ok(len) = self.state.read_message(nonce, ciphertext, &mut plaintext) else {
            return Opened::Unauthenticated;
        };
        if self.last_received_nonce.is_some_and(|last| nonce <= last) {
            return Opened::Replayed;
        }
        self.last_received_nonce = Some(nonce);
        plaintext.truncate(len);
        Opened::Message(plaintext)
    }

    fn seal(&mut self, plaintext: &[u8]) -> Result<Vec<u8>, SecureError> {
        let len_bytes = plaintext.len();
        if len_bytes + TRANSPORT_OVERHEAD > NOISE_MAX_MSG_LEN {
            return Err(SecureError::TooLong { len_bytes });
        }
        let nonce = self.send_nonce;
        let mut frame = vec![0; NONCE_LEN + len_bytes + TAG_LEN];
        frame[..NONCE_LEN].copy_from_slice(&nonce.to_be_bytes());
        let written = self
            .state
            .write_message(nonce, plaintext, &mut frame[NONCE_LEN..])
            .map_err(|e| SecureError::Encrypt(e.to_string()))?;
        frame.truncate(NONCE_LEN + written);
        self.send_nonce += 1;
        Ok(frame)
    }
}

/// Reads a handshake message; on the responder, answers it; moves to transport when done.
fn read_handshake(mut handshake: Box<HandshakeState>, frame: &[u8]) -> (Phase, Opened) {
    let failed = (
        Phase::Closed(CloseReason::HandshakeFailed),
        Opened::HandshakeFailed,
    );
    if handshake.is_my_turn() {
        // The peer spoke out of turn.
        return failed;
    }
    let mut payload = vec![0; NOISE_MAX_MSG_LEN];
    if handshake.read_message(frame, &mut payload).is_err() {
        return failed;
    }
    let reply = if handshake.is_my_turn() && !handshake.is_handshake_finished() {
        let mut message = vec![0; NOISE_MAX_MSG_LEN];
        let Ok(len) = handshake.write_message(&[], &mut message) else {
            return failed;
        };
        message.truncate(len);
        Some(message)
    } else {
        None
    };
    if !handshake.is_handshake_finished() {
        return (Phase::Handshake(handshake), Opened::Handshake { reply });
    }
    match handshake.into_stateless_transport_mode() {
        Ok(state) => (
            Phase::Transport(Box::new(Transport {
                state,
                send_nonce: 0,
                last_received_nonce: None,
            })),
            Opened::Handshake { reply },
        ),
        Err(_) => failed,
    }
}

fn builder(entropy: Entropy) -> Result<Builder<'static>, SecureError> {
    let params: NoiseParams = NOISE_PATTERN.parse().map_err(setup_error)?;
    Ok(match entropy {
        Entropy::Os => Builder::new(params),
        Entropy::Seeded(seed) => Builder::with_resolver(params, Box::new(SeededResolver { seed })),
    })
}

fn setup_error(e: snow::Error) -> SecureError {
    SecureError::Setup(e.to_string())
}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
mod tests {
    use super::*;

    const KEY_HEX: &str = "000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f";

    fn psk() -> Psk {
        Psk::from_hex(KEY_HEX).unwrap()
    }

    /// An established pair (initiator, responder).
    fn pair(entropy: (Entropy, Entropy)) -> (SecureSession, SecureSession) {
        let (mut initiator, hello) = SecureSession::initiator(&psk(), entropy.0).unwrap();
        let mut responder = SecureSession::responder(&psk(), entropy.1).unwrap();
        let Opened::Handshake { reply: Some(reply) } = responder.open(&hello) else {
            panic!("the responder did not answer");
        };
        assert_eq!(initiator.open(&reply), Opened::Handshake { reply: None });
        assert_eq!(initiator.state(), SessionState::Established);
        assert_eq!(responder.state(), SessionState::Established);
        (initiator, responder)
    }

    #[test]
    fn key_files_parse_and_print() {
        let key = Psk::from_hex(&format!("  {}\n", KEY_HEX.to_uppercase())).unwrap();
        assert_eq!(key.as_bytes()[0x1f], 0x1f);
        assert_eq!(key.as_bytes()[0x0a], 0x0a);
        assert_eq!(key.to_hex().as_str(), KEY_HEX);
        assert_eq!(format!("{key:?}"), "Psk(..)");
    }

    #[test]
    fn a_key_is_wiped_by_zeroize_and_on_drop() {
        fn wiped_on_drop<T: ZeroizeOnDrop>() {}
        wiped_on_drop::<Psk>();
        let mut key = psk();
        assert_ne!(key.as_bytes(), &[0; PSK_LEN]);
        key.zeroize();
        assert_eq!(key.as_bytes(), &[0; PSK_LEN]);
    }

    #[test]
    fn bad_key_files_say_what_is_wrong() {
        assert_eq!(
            Psk::from_hex("abcd"),
            Err(PskError::Length {
                got: 4,
                expected: 64
            })
        );
        let mut bad = KEY_HEX.to_owned();
        bad.replace_range(10..11, "g");
        assert_eq!(
            Psk::from_hex(&bad),
            Err(PskError::NotHex {
                index: 10,
                found: 'g'
            })
        );
        let err = Psk::from_hex("ü").unwrap_err().to_string();
        assert!(err.contains("character 0 is 'ü'"), "{err}");
    }

    #[test]
    fn handshake_messages_have_the_pattern_sizes() {
        // -> e (32) + empty payload's tag (16); <- e (32) + tag (16).
        let (_, hello) = SecureSession::initiator(&psk(), Entropy::Seeded(1)).unwrap();
        assert_eq!(hello.len(), 48);
    }

    #[test]
    fn messages_flow_both_ways_with_explicit_nonces() {
        let (mut initiator, mut responder) = pair((Entropy::Os, Entropy::Os));
        for i in 0..3_u64 {
            let frame = initiator.seal(b"order").unwrap();
            assert_eq!(frame.len(), 5 + TRANSPORT_OVERHEAD);
            assert_eq!(frame[..NONCE_LEN], i.to_be_bytes());
            assert_eq!(responder.open(&frame), Opened::Message(b"order".to_vec()));
        }
        let frame = responder.seal(b"status").unwrap();
        assert_eq!(initiator.open(&frame), Opened::Message(b"status".to_vec()));
    }

    #[test]
    fn tampered_and_replayed_frames_are_told_apart() {
        let (mut initiator, mut responder) = pair((Entropy::Seeded(1), Entropy::Seeded(2)));
        let first = initiator.seal(b"one").unwrap();
        let second = initiator.seal(b"two").unwrap();
        let mut flipped = second.clone();
        flipped[NONCE_LEN + 1] ^= 0x04;
        let mut renumbered = first.clone();
        renumbered[NONCE_LEN - 1] = 9;
        assert_eq!(responder.open(&flipped), Opened::Unauthenticated);
        assert_eq!(responder.open(&renumbered), Opened::Unauthenticated);
        assert_eq!(responder.open(&first[..10]), Opened::Unauthenticated);
        assert_eq!(responder.open(&second), Opened::Message(b"two".to_vec()));
        // Older than the last accepted: reordered, or a replay.
        assert_eq!(responder.open(&first), Opened::Replayed);
        assert_eq!(responder.open(&second), Opened::Replayed);
        assert_eq!(responder.state(), SessionState::Established);
    }

    #[test]
    fn a_wrong_key_fails_the_handshake_and_closes() {
        let (_, hello) =
            SecureSession::initiator(&Psk::from_bytes([7; PSK_LEN]), Entropy::Os).unwrap();
        let mut responder = SecureSession::responder(&psk(), Entropy::Os).unwrap();
        assert_eq!(responder.open(&hello), Opened::HandshakeFailed);
        assert_eq!(
            responder.state(),
            SessionState::Closed(CloseReason::HandshakeFailed)
        );
        assert_eq!(responder.open(&hello), Opened::Ignored);
        assert_eq!(
            responder.seal(b"x"),
            Err(SecureError::Closed(CloseReason::HandshakeFailed))
        );
    }

    #[test]
    fn a_wrong_key_answer_fails_the_initiator() {
        let (mut initiator, hello) = SecureSession::initiator(&psk(), Entropy::Os).unwrap();
        // An impostor answering with its own key cannot even read message 1.
        let mut impostor =
            SecureSession::responder(&Psk::from_bytes([7; PSK_LEN]), Entropy::Os).unwrap();
        assert_eq!(impostor.open(&hello), Opened::HandshakeFailed);
        // Garbage in place of message 2 closes the initiator.
        assert_eq!(initiator.open(&[0; 48]), Opened::HandshakeFailed);
        assert_eq!(
            initiator.state(),
            SessionState::Closed(CloseReason::HandshakeFailed)
        );
    }

    #[test]
    fn nothing_is_sent_before_the_handshake() {
        let (mut initiator, _) = SecureSession::initiator(&psk(), Entropy::Os).unwrap();
        assert_eq!(initiator.seal(b"x"), Err(SecureError::NotEstablished));
    }

    #[test]
    fn seeded_sessions_write_identical_bytes() {
        let run = || {
            let (mut initiator, mut responder) = pair((Entropy::Seeded(11), Entropy::Seeded(12)));
            let a = initiator.seal(b"order").unwrap();
            let b = responder.seal(b"status").unwrap();
            (a, b)
        };
        assert_eq!(run(), run());
        let (_, hello_a) = SecureSession::initiator(&psk(), Entropy::Seeded(11)).unwrap();
        let (_, hello_b) = SecureSession::initiator(&psk(), Entropy::Seeded(11)).unwrap();
        let (_, hello_c) = SecureSession::initiator(&psk(), Entropy::Seeded(13)).unwrap();
        assert_eq!(hello_a, hello_b);
        assert_ne!(hello_a, hello_c);
    }
}
