//! The live lab's controller: the dispatcher and a link client per locomotive on the wall clock,
//! and a control port on which `yardmaster order --lab` hands in shunting requests.
//!
//! Every [`LINK_PERIOD`] it reads what the bridges said (status, refusals, connections), takes the
//! requests that arrived on the control port (one JSON object a line: an [`OrderCommand`], answered
//! by an [`OrderReply`]), plans them on the lab's plan, lets the dispatcher lock their routes and
//! grant authority, and sends orders, authority and heartbeats. A request the interlocking refuses
//! is answered with the reason. Stopping the controller is safe by design: each bridge brakes to a
//! stand when it has heard nothing for its link timeout.
//!
//! Not wired yet: the live sensors (cameras, Marvelmind) and fusion, so the bridges get no position
//! updates and run on their dead reckoning; the wagons standing in the yard are not known, so no
//! order carries obstacles.

use std::collections::BTreeMap;
use std::io::{ErrorKind, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::Arc;

use firmware_bridge::protocol::{FromLoco, LocoStatus, ToLoco};
use serde::{Deserialize, Serialize};

use super::closed_loop::LINK_PERIOD;
use crate::config::LabConfig;
use crate::io::link::{LinkClient, LinkConfig, LinkEvent};
use crate::measure::LocoId;
use crate::orders::{Dispatcher, OrderRequest, Origin, PlanConfig, plan_order};
use crate::plan::TrackGraph;
use crate::time::{Clock, Duration, MonotonicClock, Timestamp};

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

/// Why the live controller could not start.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error("{loco}: {source}")]
    Key {
        loco: LocoId,
        #[source]
        source: firmware_bridge::config::KeyFileError,
    },
    #[error("{loco}: the link thread: {source}")]
    Link {
        loco: LocoId,
        #[source]
        source: std::io::Error,
    },
    #[error("the control port {address}: {source}")]
    Control {
        address: std::net::SocketAddr,
        #[source]
        source: std::io::Error,
    },
    #[error("no locomotive in the lab set-up has a link (address and key_file)")]
    NoLinks,
}

/// Something the live controller did, for its log.
#[derive(Clone, Debug, PartialEq)]
pub enum LiveEvent {
    Connected {
        t: Timestamp,
        loco: LocoId,
    },
    Disconnected {
        t: Timestamp,
        loco: LocoId,
        reason: String,
    },
    Refused {
        t: Timestamp,
        loco: LocoId,
        reason: String,
    },
    Order {
        t: Timestamp,
        command: OrderCommand,
        reply: OrderReply,
    },
}

/// A control-port connection and the bytes of its unfinished line.
struct ControlConnection {
    stream: TcpStream,
    partial: Vec<u8>,
    closed: bool,
}

/// The live controller.
pub struct LiveController {
    graph: Arc<TrackGraph>,
    lab: LabConfig,
    clock: Arc<MonotonicClock>,
    links: Vec<LinkClient>,
    listener: TcpListener,
    connections: Vec<ControlConnection>,
    dispatcher: Dispatcher,
    statuses: BTreeMap<LocoId, LocoStatus>,
}

impl LiveController {
    /// Opens a link to every locomotive of `lab` that has one and the control port.
    pub fn start(lab: &LabConfig, graph: Arc<TrackGraph>) -> Result<Self, LiveError> {
        let clock = Arc::new(MonotonicClock::start());
        let mut links = Vec::new();
        for loco in &lab.locos {
            let Some(link) = &loco.link else {
                continue;
            };
            let psk = firmware_bridge::config::read_key_file(&link.key_file).map_err(|source| {
                LiveError::Key {
                    loco: loco.id,
                    source,
                }
            })?;
            let shared: Arc<dyn Clock> = clock.clone();
            let client =
                LinkClient::spawn(loco.id, LinkConfig::controller(link.address, psk), shared)
                    .map_err(|source| LiveError::Link {
                        loco: loco.id,
                        source,
                    })?;
            links.push(client);
        }
        if links.is_empty() {
            return Err(LiveError::NoLinks);
        }
        let control = |source| LiveError::Control {
            address: lab.control,
            source,
        };
        let listener = TcpListener::bind(lab.control).map_err(control)?;
        listener.set_nonblocking(true).map_err(control)?;
        Ok(Self {
            dispatcher: Dispatcher::new(&graph),
            graph,
            lab: lab.clone(),
            clock,
            links,
            listener,
            connections: Vec::new(),
            statuses: BTreeMap::new(),
        })
    }

    /// Runs until `until` on the controller's clock (or for ever), one exchange every
    /// [`LINK_PERIOD`]; `log` sees what happens.
    pub fn run(&mut self, until: Option<Duration>, log: &mut dyn FnMut(&LiveEvent)) {
        let end = until.map(|d| Timestamp::ZERO + d);
        let mut next = self.clock.now();
        while end.is_none_or(|e| self.clock.now() < e) {
            for event in self.exchange() {
                log(&event);
            }
            next = next + LINK_PERIOD;
            let ahead = next - self.clock.now();
            if ahead.ns > 0 {
                std::thread::sleep(std::time::Duration::from_nanos(ahead.ns.unsigned_abs()));
            }
        }
    }

    /// The latest status of every locomotive that has reported.
    pub fn statuses(&self) -> Vec<LocoStatus> {
        self.statuses.values().cloned().collect()
    }

    /// One exchange: the bridges' news, the control port's requests, the dispatcher's messages.
    pub fn exchange(&mut self) -> Vec<LiveEvent> {
        let now = self.clock.now();
        let mut events = Vec::new();
        for link in &self.links {
            let loco = link.loco();
            while let Some(event) = link.try_event() {
                match event {
                    LinkEvent::Connected { t, .. } => events.push(LiveEvent::Connected { t, loco }),
                    LinkEvent::Disconnected { t, reason, .. } => {
                        events.push(LiveEvent::Disconnected { t, loco, reason });
                    }
                    LinkEvent::Message { t, envelope } => match envelope.message {
                        FromLoco::Status(status) => {
                            self.statuses.insert(loco, status);
                        }
                        FromLoco::Refused { reason, .. } => events.push(LiveEvent::Refused {
                            t,
                            loco,
                            reason: reason.to_string(),
                        }),
                        FromLoco::Ack { .. } => {}
                    },
                }
            }
        }
        for command in self.read_requests() {
            let reply = self.take(&command.1);
            respond(&mut self.connections[command.0], &reply);
            events.push(LiveEvent::Order {
                t: now,
                command: command.1,
                reply,
            });
        }
        self.connections.retain(|c| !c.closed);
        let statuses: Vec<(LocoId, LocoStatus)> =
            self.statuses.iter().map(|(l, s)| (*l, s.clone())).collect();
        for (loco, message) in self.dispatcher.step(now, &statuses) {
            if let Some(link) = self.links.iter().find(|l| l.loco() == loco) {
                // A full queue means a dead link: the dispatcher sends again, the bridge brakes.
                let _ = link.send(message);
            }
        }
        for link in &self.links {
            let _ = link.send(ToLoco::Heartbeat { t_ns: now.t_ns });
        }
        events
    }

    /// Plans and dispatches one request.
    fn take(&mut self, command: &OrderCommand) -> OrderReply {
        let refused = |reason: String| OrderReply::Refused { reason };
        let Some(loco) = self.lab.locos.iter().find(|l| l.id.0 == command.loco) else {
            return refused(format!("loco {} is not in the lab set-up", command.loco));
        };
        if !self.links.iter().any(|l| l.loco() == loco.id) {
            return refused(format!("{} has no link in the lab set-up", loco.id));
        }
        if !(command.speed_mm_per_s.is_finite() && command.speed_mm_per_s > 0.0) {
            return refused(format!("{} mm/s is not a speed", command.speed_mm_per_s));
        }
        let request = OrderRequest {
            loco: loco.id,
            loco_length_mm: loco.length_mm,
            coupled_length_mm: 0.0,
            from: Origin::Place(command.from.clone()),
            to: command.to.clone(),
            couple: command.couple,
            speed_mm_per_s: command.speed_mm_per_s.min(loco.max_speed_mm_per_s),
            dwell: Duration::ZERO,
        };
        let order = match plan_order(&self.graph, &request, &[], &PlanConfig::default()) {
            Ok(order) => order,
            Err(e) => return refused(e.to_string()),
        };
        let moves = order.moves.len();
        match self.dispatcher.request(order) {
            Ok(id) => OrderReply::Accepted { order: id, moves },
            Err(e) => refused(e.to_string()),
        }
    }

    /// Accepts control connections and reads their complete request lines: (connection, request).
    fn read_requests(&mut self) -> Vec<(usize, OrderCommand)> {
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
                    Ok(command) => requests.push((i, command)),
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
    address: std::net::SocketAddr,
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
