//! The controller's end of one locomotive's link session over a datagram transport, stepped by its
//! caller.
//!
//! The simulation runs it over the in-memory link to the simulated bridge, stepped by the virtual
//! clock, so a simulated run stays reproducible; it is the same Noise session and framing as the
//! lab's TCP link (`io::link`). The session opens with the handshake and a `Hello` as the
//! controller; after that the runtime sends what the dispatcher decides and reads the locomotive's
//! status.

use firmware_bridge::link::{ControllerEndpoint, LinkCounters, SessionState};
use firmware_bridge::protocol::{FromLoco, PeerRole, ToLoco};
use firmware_bridge::secure::{Entropy, Psk};

use crate::hardware::LinkTransport;
use crate::measure::LocoId;

/// Why a session could not be opened.
#[derive(Debug, thiserror::Error)]
#[error("{loco}: the link session could not be opened: {reason}")]
pub struct SessionError {
    pub loco: LocoId,
    pub reason: String,
}

/// One locomotive's session, the controller's end.
pub struct SessionLink<T> {
    loco: LocoId,
    endpoint: ControllerEndpoint,
    transport: T,
    hello_sent: bool,
    /// Messages the runtime asked to send before the session was up, sent once it is.
    waiting: Vec<ToLoco>,
}

impl<T: LinkTransport> SessionLink<T> {
    /// Starts the handshake with `loco`'s bridge over `transport`.
    pub fn open(
        loco: LocoId,
        psk: &Psk,
        entropy: Entropy,
        transport: T,
    ) -> Result<Self, SessionError> {
        let endpoint = ControllerEndpoint::initiator(psk, entropy).map_err(|e| SessionError {
            loco,
            reason: e.to_string(),
        })?;
        let mut link = Self {
            loco,
            endpoint,
            transport,
            hello_sent: false,
            waiting: Vec::new(),
        };
        link.flush();
        Ok(link)
    }

    pub fn loco(&self) -> LocoId {
        self.loco
    }

    /// Whether the session is established (handshake done).
    pub fn is_up(&self) -> bool {
        matches!(self.endpoint.state(), SessionState::Established)
    }

    pub fn state(&self) -> SessionState {
        self.endpoint.state()
    }

    pub fn counters(&self) -> LinkCounters {
        self.endpoint.counters()
    }

    /// Sends `message` (queued until the session is up); the sequence number its acknowledgement
    /// will carry when it went out now.
    pub fn send(&mut self, message: ToLoco) -> Option<u32> {
        let seq = if self.is_up() && self.hello_sent {
            // A message the endpoint refuses (the session just closed) is lost with the session.
            self.endpoint.send(message).ok()
        } else {
            self.waiting.push(message);
            None
        };
        self.flush();
        seq
    }

    /// Reads what arrived: the locomotive's messages, in order.
    pub fn poll(&mut self) -> Vec<FromLoco> {
        // A transport error is a dead link: nothing arrives, and the bridge's watchdog acts.
        while let Ok(Some(datagram)) = self.transport.poll_recv() {
            self.endpoint.receive(&datagram);
        }
        if self.is_up() && !self.hello_sent {
            self.hello_sent = true;
            let _ = self.endpoint.send(ToLoco::Hello {
                role: PeerRole::Controller,
                name: "yardmaster".to_owned(),
            });
            for message in std::mem::take(&mut self.waiting) {
                let _ = self.endpoint.send(message);
            }
        }
        let mut messages = Vec::new();
        while let Some(envelope) = self.endpoint.next_message() {
            messages.push(envelope.message);
        }
        self.flush();
        messages
    }

    fn flush(&mut self) {
        let out = self.endpoint.take_output();
        if !out.is_empty() {
            let _ = self.transport.send(&out);
        }
    }
}
