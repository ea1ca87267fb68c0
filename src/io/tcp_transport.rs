//! A locomotive link's transport over a real TCP connection, polled without blocking.
//!
//! The simulated yard's `--realtime` runs put each locomotive's link through the kernel's loopback
//! instead of the in-memory link: the same framed, encrypted bytes as in the lab, over a socket. The
//! run's loop polls it; nothing here waits for data (the lab's own controller link is the tokio
//! client in [`super::link`]).

use std::io::{ErrorKind, Read, Write};
use std::net::{Ipv4Addr, TcpListener, TcpStream};

use crate::hardware::{LinkTransport, SeamError};

/// Bytes read at a time.
const READ_CHUNK: usize = 4096;

/// One end of a TCP connection as a [`LinkTransport`]: whatever has arrived is one datagram (the
/// link's framing finds the frames in it).
#[derive(Debug)]
pub struct TcpTransport {
    stream: TcpStream,
    closed: bool,
}

impl TcpTransport {
    /// Wraps a connected stream (made non-blocking, Nagle off: the link's frames are small and
    /// late ones trip the bridge's watchdog).
    pub fn new(stream: TcpStream) -> std::io::Result<Self> {
        stream.set_nodelay(true)?;
        stream.set_nonblocking(true)?;
        Ok(Self {
            stream,
            closed: false,
        })
    }

    /// Both ends of a fresh connection on the loopback interface, through a listener on a port the
    /// kernel picks: (the connecting end, the accepted end).
    pub fn loopback_pair() -> std::io::Result<(TcpTransport, TcpTransport)> {
        let listener = TcpListener::bind((Ipv4Addr::LOCALHOST, 0))?;
        let client = TcpStream::connect(listener.local_addr()?)?;
        let (server, _) = listener.accept()?;
        Ok((Self::new(client)?, Self::new(server)?))
    }
}

fn disconnected(e: &std::io::Error) -> SeamError {
    SeamError::Disconnected {
        reason: e.to_string(),
    }
}

impl LinkTransport for TcpTransport {
    fn send(&mut self, datagram: &[u8]) -> Result<(), SeamError> {
        let mut rest = datagram;
        while !rest.is_empty() {
            match self.stream.write(rest) {
                Ok(0) => {
                    return Err(SeamError::Disconnected {
                        reason: "the connection took no bytes".to_owned(),
                    });
                }
                Ok(n) => rest = rest.get(n..).unwrap_or_default(),
                // The socket's buffer is full: the link's messages are small, so this is brief.
                Err(e) if e.kind() == ErrorKind::WouldBlock => std::hint::spin_loop(),
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => return Err(disconnected(&e)),
            }
        }
        Ok(())
    }

    fn poll_recv(&mut self) -> Result<Option<Vec<u8>>, SeamError> {
        if self.closed {
            return Err(SeamError::Disconnected {
                reason: "the peer closed the connection".to_owned(),
            });
        }
        let mut received = Vec::new();
        let mut chunk = [0u8; READ_CHUNK];
        loop {
            match self.stream.read(&mut chunk) {
                Ok(0) => {
                    self.closed = true;
                    break;
                }
                Ok(n) => received.extend_from_slice(chunk.get(..n).unwrap_or_default()),
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => return Err(disconnected(&e)),
            }
        }
        Ok((!received.is_empty()).then_some(received))
    }
}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
mod tests {
    use super::*;

    /// Polls `end` until `want` bytes have arrived (loopback delivery is not instantaneous).
    fn receive(end: &mut TcpTransport, want: usize) -> Vec<u8> {
        let mut got = Vec::new();
        for _ in 0..10_000 {
            if let Some(bytes) = end.poll_recv().unwrap() {
                got.extend(bytes);
            }
            if got.len() >= want {
                break;
            }
            std::thread::yield_now();
        }
        got
    }

    #[test]
    fn bytes_cross_a_loopback_connection_both_ways_and_a_close_is_seen() {
        let (mut a, mut b) = TcpTransport::loopback_pair().unwrap();
        assert_eq!(a.poll_recv().unwrap(), None);
        a.send(b"hello ").unwrap();
        a.send(b"bridge").unwrap();
        assert_eq!(receive(&mut b, 12), b"hello bridge");
        b.send(&[7; 10_000]).unwrap();
        assert_eq!(receive(&mut a, 10_000), vec![7; 10_000]);
        drop(b);
        let mut seen = Ok(None);
        for _ in 0..10_000 {
            seen = a.poll_recv();
            if seen.is_err() {
                break;
            }
            std::thread::yield_now();
        }
        assert!(
            matches!(seen, Err(SeamError::Disconnected { .. })),
            "{seen:?}"
        );
    }
}
