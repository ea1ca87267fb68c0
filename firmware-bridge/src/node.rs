//! The bridge's core: sessions, the ATO controller and the Arduino, wired together without IO.
//!
//! The `loco-bridge` binary feeds it bytes from its TCP connections and its serial port and a tick at
//! 100 Hz from the Pi's clock; the simulation feeds it the same bytes over an in-memory transport
//! and ticks it from the virtual clock. Either way the same code decides.
//!
//! Sessions: every connection is a Noise responder ([`LocoEndpoint`]). The first message of a
//! session is [`ToLoco::Hello`]: a `Controller` session takes over from any earlier controller
//! session (which is closed), a `Tool` session may only stop the locomotive. Messages before the
//! hello, and messages a session's role does not allow, are refused with the reason. Every message
//! taken is acknowledged; the controller session gets the locomotive's status every
//! [`STATUS_PERIOD_NS`].

use std::collections::BTreeMap;

use crate::arduino::{FromArduino, FromArduinoDecoder, encode_line};
use crate::ato::{Ato, AtoConfig};
use crate::link::{LinkCounters, LocoEndpoint, SessionState};
use crate::protocol::{Fault, FromLoco, LocoNumber, LocoStatus, PeerRole, Refusal, ToLoco};
use crate::secure::{Entropy, Psk};

/// A transport connection, as the node numbers them.
pub type SessionId = u64;

/// The status goes to the controller this often (20 Hz), ns.
pub const STATUS_PERIOD_NS: i64 = 50_000_000;
/// A session whose Noise handshake is not done this long after its connection came is closed: a
/// half-open connection (a peer gone before it finished, a port scan, a peer without the key that
/// never answers) does not hold a session slot. The controller's own attempt gives up at the same
/// 2 s (`tcp::CONNECT_TIMEOUT_MS`), ns.
pub const HANDSHAKE_DEADLINE_NS: i64 = 2_000_000_000;

/// What the node counted, summed over every session it has had.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct NodeCounters {
    pub sessions_opened: u64,
    /// Sessions closed because their handshake failed.
    pub handshakes_failed: u64,
    /// Sessions closed because their handshake was not done by [`HANDSHAKE_DEADLINE_NS`].
    pub handshakes_overdue: u64,
    /// Frames that failed authentication (forged or tampered).
    pub unauthenticated: u64,
    /// Frames whose nonce was not above the last one taken.
    pub replayed: u64,
    /// Frames that decrypted but did not decode, or spoke another protocol version.
    pub malformed: u64,
    /// Messages refused (before the hello, not allowed for the role, or by the ATO).
    pub refused: u64,
    /// Lines from the Arduino that did not parse.
    pub arduino_bad_lines: u64,
}

impl std::fmt::Display for NodeCounters {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} sessions opened, {} failed and {} overdue handshakes, {} unauthenticated, {} \
             replayed and {} malformed frames, {} messages refused, {} bad Arduino lines",
            self.sessions_opened,
            self.handshakes_failed,
            self.handshakes_overdue,
            self.unauthenticated,
            self.replayed,
            self.malformed,
            self.refused,
            self.arduino_bad_lines
        )
    }
}

struct Session {
    endpoint: LocoEndpoint,
    role: Option<PeerRole>,
    /// The counters already added to the node's totals.
    counted: LinkCounters,
    /// Whether its failed handshake is counted.
    failure_counted: bool,
    /// When its connection came, ns.
    opened_ns: i64,
}

/// The locomotive's bridge: its sessions, its ATO controller and its Arduino link.
pub struct BridgeNode {
    loco: LocoNumber,
    psk: Psk,
    entropy: Entropy,
    ato: Ato,
    arduino: FromArduinoDecoder,
    /// The last fault line the Arduino sent.
    arduino_fault: Option<String>,
    sessions: BTreeMap<SessionId, Session>,
    next_session: SessionId,
    controller: Option<SessionId>,
    next_status_ns: i64,
    counters: NodeCounters,
}

impl BridgeNode {
    pub fn new(loco: LocoNumber, psk: Psk, ato: AtoConfig, entropy: Entropy) -> Self {
        Self {
            loco,
            psk,
            entropy,
            ato: Ato::new(loco, ato),
            arduino: FromArduinoDecoder::default(),
            arduino_fault: None,
            sessions: BTreeMap::new(),
            next_session: 0,
            controller: None,
            next_status_ns: i64::MIN,
            counters: NodeCounters::default(),
        }
    }

    pub fn loco(&self) -> LocoNumber {
        self.loco
    }

    /// A transport connection was accepted: a new Noise responder waits for its handshake.
    pub fn open_session(&mut self, now_ns: i64) -> SessionId {
        let id = self.next_session;
        self.next_session += 1;
        // Each session draws its own ephemeral keys; a seeded node stays reproducible per session.
        let entropy = match self.entropy {
            Entropy::Os => Entropy::Os,
            Entropy::Seeded(seed) => Entropy::Seeded(seed ^ id.wrapping_mul(0x9E37_79B9_7F4A_7C15)),
        };
        match LocoEndpoint::responder(&self.psk, entropy) {
            Ok(endpoint) => {
                self.sessions.insert(
                    id,
                    Session {
                        endpoint,
                        role: None,
                        counted: LinkCounters::default(),
                        failure_counted: false,
                        opened_ns: now_ns,
                    },
                );
                self.counters.sessions_opened += 1;
            }
            Err(_) => self.counters.handshakes_failed += 1,
        }
        id
    }

    /// Bytes read from session `id`'s transport.
    pub fn session_bytes(&mut self, id: SessionId, now_ns: i64, bytes: &[u8]) {
        let Some(session) = self.sessions.get_mut(&id) else {
            return;
        };
        session.endpoint.receive(bytes);
        let mut envelopes = Vec::new();
        while let Some(envelope) = session.endpoint.next_message() {
            envelopes.push(envelope);
        }
        for envelope in envelopes {
            let tool_hello = matches!(
                envelope.message,
                ToLoco::Hello {
                    role: PeerRole::Tool,
                    ..
                }
            );
            let reply = match self.take(id, now_ns, &envelope.message) {
                Ok(()) => FromLoco::Ack { seq: envelope.seq },
                Err(reason) => {
                    self.counters.refused += 1;
                    FromLoco::Refused {
                        seq: envelope.seq,
                        reason,
                    }
                }
            };
            let status = tool_hello.then(|| FromLoco::Status(self.status(now_ns)));
            if let Some(session) = self.sessions.get_mut(&id) {
                // A closed session cannot answer; the transport is closed by its owner.
                let _ = session.endpoint.send(reply);
                // A tool hears the status once, after its hello (`lab check`, a panel); the
                // controller's session gets it at 20 Hz.
                if let Some(status) = status {
                    let _ = session.endpoint.send(status);
                }
            }
        }
        self.count(id);
    }

    /// Bytes to write to session `id`'s transport now.
    pub fn session_output(&mut self, id: SessionId) -> Vec<u8> {
        self.sessions
            .get_mut(&id)
            .map_or_else(Vec::new, |s| s.endpoint.take_output())
    }

    /// Whether session `id` is over (its handshake failed or was overdue, a newer controller took
    /// over, or it was never opened): its transport should be closed.
    pub fn session_closed(&self, id: SessionId) -> bool {
        self.sessions
            .get(&id)
            .is_none_or(|s| matches!(s.endpoint.state(), SessionState::Closed(_)))
    }

    /// The transport of session `id` went away.
    pub fn close_session(&mut self, id: SessionId) {
        self.count(id);
        self.sessions.remove(&id);
        if self.controller == Some(id) {
            self.controller = None;
        }
    }

    /// Bytes read from the Arduino's serial port.
    pub fn arduino_bytes(&mut self, now_ns: i64, bytes: &[u8]) {
        self.arduino.push(bytes);
        while let Some(line) = self.arduino.next_message() {
            match line {
                FromArduino::Encoder(reading) => {
                    self.ato.on_encoder(now_ns, reading.ticks, reading.t_us);
                }
                FromArduino::Fault(text) => self.arduino_fault = Some(text),
            }
        }
        self.counters.arduino_bad_lines = self.arduino.counters().bad_lines;
    }

    /// One control step (call at 100 Hz): the ATO decides, the status goes out when due. Returns
    /// the bytes for the Arduino.
    pub fn tick(&mut self, now_ns: i64) -> Vec<u8> {
        self.close_overdue_handshakes(now_ns);
        let command = self.ato.tick(now_ns);
        if now_ns >= self.next_status_ns {
            self.next_status_ns = now_ns.saturating_add(STATUS_PERIOD_NS);
            let status = self.status(now_ns);
            if let Some(session) = self.controller.and_then(|id| self.sessions.get_mut(&id)) {
                let _ = session.endpoint.send(FromLoco::Status(status));
            }
        }
        encode_line(&command)
    }

    /// The ATO's status, with the frames the link has dropped since power-up among its faults.
    pub fn status(&self, now_ns: i64) -> LocoStatus {
        let mut status = self.ato.status(now_ns);
        let c = self.counters;
        if c.unauthenticated > 0 || c.replayed > 0 {
            status.faults.push(Fault::LinkDrops {
                unauthenticated: u32::try_from(c.unauthenticated).unwrap_or(u32::MAX),
                replayed: u32::try_from(c.replayed).unwrap_or(u32::MAX),
            });
        }
        status
    }

    pub fn ato(&self) -> &Ato {
        &self.ato
    }

    pub fn counters(&self) -> NodeCounters {
        self.counters
    }

    /// The last fault the Arduino reported, in its words.
    pub fn arduino_fault(&self) -> Option<&str> {
        self.arduino_fault.as_deref()
    }

    /// Takes one message of session `id`: the hello sets its role, the rest go to the ATO as the
    /// role allows.
    fn take(&mut self, id: SessionId, now_ns: i64, message: &ToLoco) -> Result<(), Refusal> {
        let role = self.sessions.get(&id).and_then(|s| s.role);
        match (message, role) {
            (ToLoco::Hello { role, .. }, _) => {
                if let Some(session) = self.sessions.get_mut(&id) {
                    session.role = Some(*role);
                }
                if *role == PeerRole::Controller {
                    self.take_over(id);
                }
                self.ato
                    .on_message(now_ns, message, *role == PeerRole::Controller)
            }
            // The ATO refuses what a tool's session may not ask.
            (_, Some(role)) => self
                .ato
                .on_message(now_ns, message, role == PeerRole::Controller),
            (_, None) => Err(Refusal::NotController(format!(
                "{} before saying hello",
                what(message)
            ))),
        }
    }

    /// Closes the sessions still shaking hands [`HANDSHAKE_DEADLINE_NS`] after they opened.
    fn close_overdue_handshakes(&mut self, now_ns: i64) {
        for session in self.sessions.values_mut() {
            let overdue = now_ns.saturating_sub(session.opened_ns) >= HANDSHAKE_DEADLINE_NS;
            if overdue && session.endpoint.state() == SessionState::Handshaking {
                session.endpoint.close();
                // Overdue, not failed: counted as such.
                session.failure_counted = true;
                self.counters.handshakes_overdue += 1;
            }
        }
    }

    /// Session `id` becomes the controller's; an earlier controller session is closed.
    fn take_over(&mut self, id: SessionId) {
        if let Some(old) = self.controller.replace(id)
            && old != id
        {
            self.close_session(old);
        }
    }

    /// Adds what session `id`'s endpoint counted since last time to the node's totals.
    fn count(&mut self, id: SessionId) {
        let Some(session) = self.sessions.get_mut(&id) else {
            return;
        };
        let now = session.endpoint.counters();
        let was = session.counted;
        self.counters.unauthenticated += now.unauthenticated - was.unauthenticated;
        self.counters.replayed += now.replayed - was.replayed;
        self.counters.malformed +=
            (now.malformed + now.version_mismatch) - (was.malformed + was.version_mismatch);
        session.counted = now;
        if matches!(session.endpoint.state(), SessionState::Closed(_)) && !session.failure_counted {
            session.failure_counted = true;
            self.counters.handshakes_failed += 1;
        }
    }
}

/// What a message asks for, for a refusal.
fn what(message: &ToLoco) -> &'static str {
    match message {
        ToLoco::Hello { .. } => "say hello",
        ToLoco::Order(_) => "give orders",
        ToLoco::Authority(_) => "grant authority",
        ToLoco::Position(_) => "send positions",
        ToLoco::Heartbeat { .. } => "send heartbeats",
        ToLoco::EmergencyStop { .. } => "stop the locomotive",
        ToLoco::Resume => "resume",
        ToLoco::Cancel { .. } => "cancel orders",
    }
}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
mod tests {
    use super::*;
    use crate::link::ControllerEndpoint;
    use crate::protocol::{AtoState, StopCause};

    const KEY: Psk = Psk::from_bytes([0x5a; 32]);

    /// A client's session with the node: the handshake done, `hello` sent if given.
    struct Client {
        endpoint: ControllerEndpoint,
        session: SessionId,
    }

    impl Client {
        fn connect(node: &mut BridgeNode, key: &Psk, seed: u64, role: Option<PeerRole>) -> Self {
            let session = node.open_session(0);
            let endpoint = ControllerEndpoint::initiator(key, Entropy::Seeded(seed)).unwrap();
            let mut client = Self { endpoint, session };
            client.pump(node, 0);
            if let Some(role) = role {
                client.say(
                    node,
                    0,
                    ToLoco::Hello {
                        role,
                        name: "test".to_owned(),
                    },
                );
            }
            client
        }

        fn pump(&mut self, node: &mut BridgeNode, now_ns: i64) {
            for _ in 0..4 {
                let out = self.endpoint.take_output();
                node.session_bytes(self.session, now_ns, &out);
                self.endpoint.receive(&node.session_output(self.session));
            }
        }

        /// Sends `message`; the node's answer to it.
        fn say(&mut self, node: &mut BridgeNode, now_ns: i64, message: ToLoco) -> FromLoco {
            let seq = self.endpoint.send(message).unwrap();
            self.pump(node, now_ns);
            let mut answer = None;
            while let Some(envelope) = self.endpoint.next_message() {
                match envelope.message {
                    FromLoco::Ack { seq: s } | FromLoco::Refused { seq: s, .. } if s == seq => {
                        answer = Some(envelope.message);
                    }
                    _ => {}
                }
            }
            answer.unwrap()
        }
    }

    fn node() -> BridgeNode {
        BridgeNode::new(3, KEY, AtoConfig::default(), Entropy::Seeded(1))
    }

    #[test]
    fn messages_before_hello_and_a_tools_orders_are_refused_but_a_tool_may_stop_the_loco() {
        let mut node = node();
        let mut anonymous = Client::connect(&mut node, &KEY, 2, None);
        let answer = anonymous.say(&mut node, 0, ToLoco::Resume);
        assert!(
            matches!(&answer, FromLoco::Refused { reason: Refusal::NotController(what), .. } if what.contains("before saying hello")),
            "{answer:?}"
        );
        let mut tool = Client::connect(&mut node, &KEY, 3, Some(PeerRole::Tool));
        let answer = tool.say(&mut node, 0, ToLoco::Resume);
        assert!(matches!(
            answer,
            FromLoco::Refused {
                reason: Refusal::NotController(_),
                ..
            }
        ));
        let answer = tool.say(
            &mut node,
            0,
            ToLoco::EmergencyStop {
                reason: "test".to_owned(),
            },
        );
        assert!(matches!(answer, FromLoco::Ack { .. }), "{answer:?}");
        assert_eq!(
            node.status(0).state,
            AtoState::Stopping(StopCause::EmergencyStop)
        );
        assert_eq!(node.counters().refused, 2);
    }

    #[test]
    fn a_tools_hello_is_answered_with_its_ack_and_one_status() {
        let mut node = node();
        let mut tool = Client::connect(&mut node, &KEY, 4, None);
        let hello = ToLoco::Hello {
            role: PeerRole::Tool,
            name: "lab check".to_owned(),
        };
        let seq = tool.endpoint.send(hello).unwrap();
        tool.pump(&mut node, 0);
        node.tick(10_000_000);
        node.tick(100_000_000);
        tool.pump(&mut node, 100_000_000);
        let mut heard = Vec::new();
        while let Some(envelope) = tool.endpoint.next_message() {
            heard.push(envelope.message);
        }
        assert_eq!(heard.len(), 2, "{heard:?}");
        assert_eq!(heard[0], FromLoco::Ack { seq });
        assert!(
            matches!(&heard[1], FromLoco::Status(s) if s.state == AtoState::Idle && s.loco == 3),
            "{heard:?}"
        );
    }

    #[test]
    fn a_handshake_not_done_in_two_seconds_is_closed_and_counted_as_overdue() {
        let mut node = node();
        // A connection that never says anything, and one that completes its handshake.
        let silent = node.open_session(0);
        let client = Client::connect(&mut node, &KEY, 2, Some(PeerRole::Controller));
        node.tick(HANDSHAKE_DEADLINE_NS - 1);
        assert!(!node.session_closed(silent));
        node.tick(HANDSHAKE_DEADLINE_NS);
        assert!(node.session_closed(silent));
        assert!(!node.session_closed(client.session));
        node.close_session(silent);
        node.tick(3 * HANDSHAKE_DEADLINE_NS);
        assert!(!node.session_closed(client.session));
        let counters = node.counters();
        assert_eq!(
            (counters.handshakes_overdue, counters.handshakes_failed),
            (1, 0),
            "{counters}"
        );
        // A handshake begun but not finished is overdue too: half of the peer's first message.
        let started = node.open_session(10 * HANDSHAKE_DEADLINE_NS);
        let mut initiator = ControllerEndpoint::initiator(&KEY, Entropy::Seeded(5)).unwrap();
        let first = initiator.take_output();
        node.session_bytes(
            started,
            10 * HANDSHAKE_DEADLINE_NS,
            &first[..first.len() / 2],
        );
        node.tick(11 * HANDSHAKE_DEADLINE_NS - 1);
        assert!(!node.session_closed(started));
        node.tick(11 * HANDSHAKE_DEADLINE_NS);
        assert!(node.session_closed(started));
        assert_eq!(node.counters().handshakes_overdue, 2);
    }

    #[test]
    fn a_new_controller_takes_over_and_the_old_session_is_closed() {
        let mut node = node();
        let first = Client::connect(&mut node, &KEY, 2, Some(PeerRole::Controller));
        assert!(!node.session_closed(first.session));
        let second = Client::connect(&mut node, &KEY, 3, Some(PeerRole::Controller));
        assert!(node.session_closed(first.session));
        assert!(!node.session_closed(second.session));
        // Statuses go to the controller's session only.
        node.tick(0);
        assert!(!node.session_output(second.session).is_empty());
    }

    #[test]
    fn a_forged_session_is_closed_and_counted_and_drops_show_in_the_status() {
        let mut node = node();
        let forger = Client::connect(&mut node, &Psk::from_bytes([0x11; 32]), 4, None);
        assert!(node.session_closed(forger.session));
        assert_eq!(node.counters().handshakes_failed, 1);
        assert!(node.counters().unauthenticated >= 1);
        assert!(
            node.status(0).faults.iter().any(
                |f| matches!(f, Fault::LinkDrops { unauthenticated, .. } if *unauthenticated >= 1)
            ),
            "{:?}",
            node.status(0)
        );
        // A whole frame of garbage into an established session is dropped; the session goes on.
        let mut controller = Client::connect(&mut node, &KEY, 5, Some(PeerRole::Controller));
        let before = node.counters().unauthenticated;
        node.session_bytes(
            controller.session,
            0,
            &[
                0, 24, 7, 7, 7, 7, 7, 7, 7, 7, 7, 7, 7, 7, 7, 7, 7, 7, 7, 7, 7, 7, 7, 7, 7, 7,
            ],
        );
        assert_eq!(node.counters().unauthenticated, before + 1);
        let answer = controller.say(&mut node, 0, ToLoco::Heartbeat { t_ns: 0 });
        assert!(matches!(answer, FromLoco::Ack { .. }), "{answer:?}");
    }
}
