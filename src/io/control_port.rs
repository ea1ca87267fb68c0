//! The live controller's control port: a non-blocking TCP listener taking one JSON
//! [`OrderCommand`] a line from `yardmaster order --lab`, each answered by one JSON
//! [`OrderReply`] line; and [`send_order`], the client's side.

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};

use serde::{Deserialize, Serialize};

/// A request line longer than this is refused (and the connection closed).
const MAX_REQUEST_LEN: usize = 4096;

/// A shunting request, as `yardmaster order --lab` sends it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OrderCommand {
    pub loco: u16,
    pub from: String,
    pub to: String,
    #[serde(default)]
    pub couple: bool,
    pub speed_mm_per_s: f64,
}

/// The controller's answer to an [`OrderCommand`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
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
    /// The connection it came on.
    pub connection: usize,
    pub command: OrderCommand,
}

/// A control-port connection and the bytes of its unfinished line.
struct ControlConnection {
    stream: TcpStream,
    partial: Vec<u8>,
    closed: bool,
}

/// The listening control port and its open connections; never blocks.
pub struct ControlPort {
    listener: TcpListener,
    connections: Vec<ControlConnection>,
}

impl ControlPort {
    /// Listens on `address`.
    pub fn bind(address: SocketAddr) -> std::io::Result<Self> {
        let listener = TcpListener::bind(address)?;
        listener.set_nonblocking(true)?;
        Ok(Self {
            listener,
            connections: Vec::new(),
        })
    }

    /// Forgets the connections that closed since the last call (their indices are reused).
    pub fn drop_closed(&mut self) {
        self.connections.retain(|c| !c.closed);
    }

    /// Accepts new connections and reads their complete request lines; a line that is not a
    /// request, or one too long, is answered as refused here.
    pub fn read_requests(&mut self) -> Vec<ControlRequest> {
        while let Ok((stream, _)) = self.listener.accept() {
            if stream.set_nonblocking(true).is_ok() {
                self.connections.push(ControlConnection {
                    stream,
                    partial: Vec::new(),
                    closed: false,
                });
            }
        }
        let mut requests = Vec::new();
        for (i, connection) in self.connections.iter_mut().enumerate() {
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
                        connection: i,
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
    pub fn respond(&mut self, connection: usize, reply: &OrderReply) {
        if let Some(connection) = self.connections.get_mut(connection) {
            respond(connection, reply);
        }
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

/// Sends `command` to the live controller listening on `address` and returns its answer.
pub fn send_order(
    address: SocketAddr,
    command: &OrderCommand,
    timeout: std::time::Duration,
) -> std::io::Result<OrderReply> {
    let mut stream = TcpStream::connect_timeout(&address, timeout)?;
    stream.set_read_timeout(Some(timeout))?;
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
