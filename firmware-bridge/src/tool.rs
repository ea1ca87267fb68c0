//! A session to a locomotive's bridge over TCP from a tool's side: `yardmaster estop`, operator
//! panels, and the bridge's loopback tests.
//!
//! [`PeerSession::connect`] runs the Noise handshake as the initiator ([`ControllerEndpoint`]) and
//! says hello with the given role; [`PeerSession::request`] sends a message and waits for its
//! acknowledgement (or refusal), skipping the statuses in between. [`emergency_stop`] is the whole
//! of an emergency-stop tool: connect as a [`PeerRole::Tool`], send
//! [`ToLoco::EmergencyStop`], wait for the `Ack`. Timeouts are the caller's (wrap the future in
//! `tokio::time::timeout`).

use std::net::SocketAddr;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

use crate::link::{ControllerEndpoint, LinkError, SessionState};
use crate::protocol::{FromLoco, PeerRole, Refusal, ToLoco};
use crate::secure::{Entropy, Psk};

/// Bytes read from the connection per call at most.
const READ_BUFFER: usize = 4096;

/// Why a tool's session failed.
#[derive(Debug, thiserror::Error)]
pub enum ToolError {
    #[error("cannot connect to {address}: {source}")]
    Connect {
        address: SocketAddr,
        source: std::io::Error,
    },
    #[error("the connection failed: {0}")]
    Io(#[from] std::io::Error),
    #[error("the bridge closed the session during the handshake (is it this locomotive's key?)")]
    HandshakeRefused,
    #[error("the bridge closed the session")]
    Closed,
    #[error("the link failed: {0}")]
    Link(#[from] LinkError),
    #[error("refused: {0}")]
    Refused(Refusal),
}

/// An authenticated session to a bridge, from the controller's or a tool's side.
pub struct PeerSession {
    stream: TcpStream,
    endpoint: ControllerEndpoint,
    buffer: Vec<u8>,
}

impl PeerSession {
    /// Connects to the bridge at `address`, runs the handshake with `psk` and says hello as `role`
    /// named `name`; returns once the hello is acknowledged.
    pub async fn connect(
        address: SocketAddr,
        psk: &Psk,
        entropy: Entropy,
        role: PeerRole,
        name: &str,
    ) -> Result<PeerSession, ToolError> {
        let stream = TcpStream::connect(address)
            .await
            .map_err(|source| ToolError::Connect { address, source })?;
        // Frames are small and each one matters now.
        stream.set_nodelay(true)?;
        let mut session = PeerSession {
            stream,
            endpoint: ControllerEndpoint::initiator(psk, entropy)?,
            buffer: vec![0u8; READ_BUFFER],
        };
        session.handshake().await?;
        session
            .request(ToLoco::Hello {
                role,
                name: name.to_owned(),
            })
            .await?;
        Ok(session)
    }

    async fn handshake(&mut self) -> Result<(), ToolError> {
        loop {
            self.write_output().await?;
            match self.endpoint.state() {
                SessionState::Established => return Ok(()),
                SessionState::Closed(_) => return Err(ToolError::HandshakeRefused),
                SessionState::Handshaking => {}
            }
            if !self.read_some().await? {
                return Err(ToolError::HandshakeRefused);
            }
        }
    }

    /// Writes whatever the endpoint has to say.
    async fn write_output(&mut self) -> Result<(), ToolError> {
        let output = self.endpoint.take_output();
        if !output.is_empty() {
            self.stream.write_all(&output).await?;
        }
        Ok(())
    }

    /// Reads once into the endpoint; false when the bridge closed the connection.
    async fn read_some(&mut self) -> Result<bool, ToolError> {
        let n = self.stream.read(&mut self.buffer).await?;
        if n == 0 {
            return Ok(false);
        }
        self.endpoint
            .receive(self.buffer.get(..n).unwrap_or_default());
        Ok(true)
    }

    /// Sends `message`; returns its sequence number.
    pub async fn send(&mut self, message: ToLoco) -> Result<u32, ToolError> {
        let seq = self.endpoint.send(message)?;
        self.write_output().await?;
        Ok(seq)
    }

    /// The next message from the bridge.
    pub async fn next_message(&mut self) -> Result<FromLoco, ToolError> {
        loop {
            if let Some(envelope) = self.endpoint.next_message() {
                return Ok(envelope.message);
            }
            if matches!(self.endpoint.state(), SessionState::Closed(_)) || !self.read_some().await?
            {
                return Err(ToolError::Closed);
            }
            // The endpoint may answer (nothing in this protocol yet, but it costs nothing).
            self.write_output().await?;
        }
    }

    /// Sends `message` and waits for its acknowledgement; a refusal is an error with its reason.
    /// Statuses that arrive meanwhile are skipped.
    pub async fn request(&mut self, message: ToLoco) -> Result<(), ToolError> {
        let seq = self.send(message).await?;
        loop {
            match self.next_message().await? {
                FromLoco::Ack { seq: acked } if acked == seq => return Ok(()),
                FromLoco::Refused {
                    seq: refused,
                    reason,
                } if refused == seq => {
                    return Err(ToolError::Refused(reason));
                }
                _ => {}
            }
        }
    }
}

/// Stops the locomotive behind `address` at once: a tool's session named `name`, an emergency
/// stop with `reason`, its acknowledgement.
pub async fn emergency_stop(
    address: SocketAddr,
    psk: &Psk,
    name: &str,
    reason: &str,
) -> Result<(), ToolError> {
    let mut session = PeerSession::connect(address, psk, Entropy::Os, PeerRole::Tool, name).await?;
    session
        .request(ToLoco::EmergencyStop {
            reason: reason.to_owned(),
        })
        .await
}
