//! The live controller's control port: a non-blocking TCP listener taking one JSON
//! [`OrderCommand`] a line from `yardmaster order --lab`, each answered by one JSON
//! [`OrderReply`] line; and [`send_order`], the client's side.
//!
//! A request may ask the controller to wait for the locomotive's link (`wait_for_link_ms`): the
//! controller then holds it, the connection open, until the link is up (and dispatches it) or the
//! wait ends (and refuses it with the link's state), so an order sent just after the controller
//! started is not refused for a link that is still coming up.

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};

use serde::{Deserialize, Serialize};

/// A request line longer than this is refused (and the connection closed).
const MAX_REQUEST_LEN: usize = 4096;

/// The longest wait for a locomotive's link a request may ask for, ms: a minute, beyond which an
/// operator would rather hear that the link is down.
pub const MAX_LINK_WAIT_MS: u64 = 60_000;

/// A shunting request, as `yardmaster order --lab` sends it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct OrderCommand {
    pub loco: u16,
    pub from: String,
    pub to: String,
    #[serde(default)]
    pub couple: bool,
    pub speed_mm_per_s: f64,
    /// How long the controller may hold the request while the locomotive's link is down, ms
    /// (at most [`MAX_LINK_WAIT_MS`]); 0 refuses it at once.
    #[serde(default)]
    pub wait_for_link_ms: u64,
}

/// The controller's answer to an [`OrderCommand`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum OrderReply {
    /// Planned and locked: the dispatcher sends it as order `order`.
    Accepted { order: u32, moves: usize },
    /// Not taken, and why.
    Refused { reason: String },
}

/// A request read from the port, to be answered with [`ControlPort::respond`].
#[derive(Clone, Debug, PartialEq)]
pub struct ControlRequest {
    /// The connection it came on (an id never reused while the port is open).
    pub connection: u64,
    pub command: OrderCommand,
}

/// A control-port connection and the bytes of its unfinished line.
struct ControlConnection {
    id: u64,
    stream: TcpStream,
    partial: Vec<u8>,
    closed: bool,
}

/// The listening control port and its open connections; never blocks.
pub struct ControlPort {
    listener: TcpListener,
    connections: Vec<ControlConnection>,
    /// The id of the next connection accepted.
    next_id: u64,
}

impl ControlPort {
    /// Listens on `address`.
    pub fn bind(address: SocketAddr) -> std::io::Result<Self> {
        let listener = TcpListener::bind(address)?;
        listener.set_nonblocking(true)?;
        Ok(Self {
            listener,
            connections: Vec::new(),
            next_id: 0,
        })
    }

    /// Forgets the connections that closed since the last call.
    pub fn drop_closed(&mut self) {
        self.connections.retain(|c| !c.closed);
    }

    /// Accepts new connections and reads their complete request lines; a line that is not a
    /// request, or one too long, is answered as refused here.
    pub fn read_requests(&mut self) -> Vec<ControlRequest> {
        while let Ok((stream, _)) = self.listener.accept() {
            if stream.set_nonblocking(true).is_ok() {
                self.connections.push(ControlConnection {
                    id: self.next_id,
                    stream,
                    partial: Vec::new(),
                    closed: false,
                });
                self.next_id += 1;
            }
        }
        let mut requests = Vec::new();
        for connection in &mut self.connections {
            let mut chunk = [0u8; 1024];
            loop {
                match connection.stream.read(&mut chunk) {
                    Ok(0) => {
                        connection.closed = true;
                        break;
                    }
                    Ok(n) => connection
                        .partial
                        .extend_from_slice(chunk.get(..n).unwrap_or_default()),
                    Err(e) if e.kind() == ErrorKind::Interrupted => {}
                    Err(_) => break,
                }
            }
            while let Some(end) = connection.partial.iter().position(|&b| b == b'\n') {
                let line: Vec<u8> = connection.partial.drain(..=end).collect();
                match serde_json::from_slice::<OrderCommand>(&line) {
                    Ok(command) => requests.push(ControlRequest {
                        connection: connection.id,
                        command,
                    }),
                    Err(e) => respond(
                        connection,
                        &OrderReply::Refused {
                            reason: format!("not an order request: {e}"),
                        },
                    ),
                }
            }
            if connection.partial.len() > MAX_REQUEST_LEN {
                respond(
                    connection,
                    &OrderReply::Refused {
                        reason: format!("a request line longer than {MAX_REQUEST_LEN} bytes"),
                    },
                );
                connection.closed = true;
            }
        }
        requests
    }

    /// Answers the request that came on `connection`.
    pub fn respond(&mut self, connection: u64, reply: &OrderReply) {
        if let Some(connection) = self.connections.iter_mut().find(|c| c.id == connection) {
            respond(connection, reply);
        }
    }

    /// Whether the client on `connection` is still there (it has not closed the connection).
    pub fn is_open(&self, connection: u64) -> bool {
        self.connections
            .iter()
            .any(|c| c.id == connection && !c.closed)
    }
}

/// Writes `reply` as one JSON line to `connection` (which is closed if it cannot take it).
fn respond(connection: &mut ControlConnection, reply: &OrderReply) {
    let Ok(mut line) = serde_json::to_vec(reply) else {
        return;
    };
    line.push(b'\n');
    // The reply is small: a socket that cannot take it at once is a client that went away.
    if connection.stream.set_nonblocking(false).is_err()
        || connection.stream.write_all(&line).is_err()
        || connection.stream.set_nonblocking(true).is_err()
    {
        connection.closed = true;
    }
}

/// Sends `command` to the live controller listening on `address` and returns its answer, waiting
/// `timeout` for the connection and for the answer beyond the command's wait for the link.
pub fn send_order(
    address: SocketAddr,
    command: &OrderCommand,
    timeout: std::time::Duration,
) -> std::io::Result<OrderReply> {
    let mut stream = TcpStream::connect_timeout(&address, timeout)?;
    let wait = std::time::Duration::from_millis(command.wait_for_link_ms.min(MAX_LINK_WAIT_MS));
    stream.set_read_timeout(Some(timeout + wait))?;
    let mut line = serde_json::to_vec(command).map_err(std::io::Error::other)?;
    line.push(b'\n');
    stream.write_all(&line)?;
    let mut reply = Vec::new();
    let mut byte = [0u8; 1];
    while reply.len() <= MAX_REQUEST_LEN {
        match stream.read(&mut byte)? {
            0 => break,
            _ if byte[0] == b'\n' => break,
            _ => reply.push(byte[0]),
        }
    }
    serde_json::from_slice(&reply).map_err(std::io::Error::other)
}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
mod tests {
    use super::*;

    #[test]
    fn a_request_without_a_wait_asks_for_none() {
        let command: OrderCommand = serde_json::from_str(
            r#"{"loco":1,"from":"arrival-2-stop","to":"dead-end-stop","speed_mm_per_s":250.0}"#,
        )
        .unwrap();
        assert_eq!(command.wait_for_link_ms, 0);
        assert!(!command.couple);
    }

    #[test]
    fn connections_keep_their_ids_when_others_close() {
        let mut port = ControlPort::bind("127.0.0.1:0".parse().unwrap()).unwrap();
        let address = port.listener.local_addr().unwrap();
        let first = TcpStream::connect(address).unwrap();
        let mut second = TcpStream::connect(address).unwrap();
        let line = br#"{"loco":1,"from":"a","to":"b","speed_mm_per_s":1.0,"wait_for_link_ms":500}"#;
        second.write_all(line).unwrap();
        second.write_all(b"\n").unwrap();
        let mut requests = Vec::new();
        for _ in 0..200 {
            requests.extend(port.read_requests());
            if !requests.is_empty() {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        assert_eq!(requests.len(), 1);
        assert_eq!(requests[0].connection, 1);
        assert_eq!(requests[0].command.wait_for_link_ms, 500);
        // The first client goes away; the second keeps its id and gets its answer.
        drop(first);
        for _ in 0..200 {
            port.read_requests();
            if !port.is_open(0) {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        assert!(!port.is_open(0));
        port.drop_closed();
        assert!(port.is_open(1));
        port.respond(
            1,
            &OrderReply::Refused {
                reason: "no".into(),
            },
        );
        let mut reply = [0u8; 64];
        let n = second.read(&mut reply).unwrap();
        assert_eq!(&reply[..n], b"{\"refused\":{\"reason\":\"no\"}}\n");
    }
}
