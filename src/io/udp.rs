//! UDP sockets for NatNet: receivers with a large kernel buffer, multicast membership on a chosen
//! interface, senders with explicit multicast interface / loop / TTL, and a bounded-timeout
//! receive into a caller buffer.
//!
//! # Real-time contract
//! [`Receiver::recv_into`] performs no allocation: it is one `recvfrom` into the caller's buffer,
//! plus a `setsockopt(SO_RCVTIMEO)` only when the requested timeout differs from the previous
//! call's. The receive time is a monotonic [`Instant`] taken right after `recvfrom` returns, so
//! latency figures measure the kernel → user hand-off, not the parse.
//!
//! # Why these options
//! * Motive sends a burst of frames at 120–360 Hz, a few kilobytes each; if the reader thread is
//!   descheduled the default ~200 KiB Linux receive buffer overflows and frames are lost. We ask
//!   for 4 MiB and **report what the kernel granted** ([`Receiver::recv_buffer_granted`]): Linux
//!   doubles the request for bookkeeping and caps it at `net.core.rmem_max`, so the granted size
//!   tells the operator whether to raise that sysctl.
//! * `SO_REUSEADDR` (+ `SO_REUSEPORT` on unix) on the data port lets several NatNet clients on one
//!   machine (Motive's own plug-ins, a recorder, facebridge) receive the same multicast stream, as
//!   NatNetLib does.
//! * Multicast is joined on an explicit interface address: on a multi-homed machine (rig network +
//!   office network) the default route's interface is often the wrong one.

use std::io;
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4, UdpSocket};
use std::time::{Duration, Instant};

use socket2::{Domain, Protocol, SockAddr, Socket, Type};

/// NatNet's default multicast group (Motive streaming settings, NatNet 2.x–4.x).
pub const DEFAULT_MULTICAST_GROUP: Ipv4Addr = Ipv4Addr::new(239, 255, 42, 99);
/// NatNet's default command port (NAT_CONNECT, requests, server info).
pub const DEFAULT_COMMAND_PORT: u16 = 1510;
/// NatNet's default data port (frames of data, model definitions in multicast).
pub const DEFAULT_DATA_PORT: u16 = 1511;
/// Receive buffer size requested by default.
pub const DEFAULT_RECV_BUFFER: usize = 4 * 1024 * 1024;
/// A receive buffer of this size holds any UDP datagram (max IPv4 UDP payload is 65 507) with a
/// byte to spare, so a full buffer can only mean truncation (see [`Received::truncated`]).
pub const MAX_DATAGRAM: usize = 65_536;

/// A socket operation that failed, with the address involved and whether retrying may help.
#[derive(Debug)]
pub struct SocketError {
    /// What was being done, e.g. "bind", "join multicast group".
    pub operation: &'static str,
    /// The local or group address involved.
    pub address: SocketAddr,
    pub source: io::Error,
}

impl SocketError {
    fn new(operation: &'static str, address: impl Into<SocketAddr>, source: io::Error) -> Self {
        SocketError {
            operation,
            address: address.into(),
            source,
        }
    }

    /// True when the same call may succeed later (interface not up yet, address in use by a
    /// process that is exiting, interrupted): a live reader keeps retrying these by itself.
    pub fn retry_may_help(&self) -> bool {
        matches!(
            self.source.kind(),
            io::ErrorKind::AddrInUse
                | io::ErrorKind::AddrNotAvailable
                | io::ErrorKind::Interrupted
                | io::ErrorKind::WouldBlock
                | io::ErrorKind::TimedOut
                | io::ErrorKind::ConnectionRefused
                | io::ErrorKind::NetworkUnreachable
                | io::ErrorKind::HostUnreachable
                | io::ErrorKind::NetworkDown
        )
    }
}

impl std::fmt::Display for SocketError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {}: {}", self.operation, self.address, self.source)?;
        if self.source.kind() == io::ErrorKind::AddrNotAvailable {
            write!(
                f,
                " (is that the IPv4 address of an interface on this machine?)"
            )?;
        }
        Ok(())
    }
}

impl std::error::Error for SocketError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        Some(&self.source)
    }
}

/// A multicast group to join and the local interface (by its IPv4 address) to join it on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MulticastJoin {
    pub group: Ipv4Addr,
    pub interface: Ipv4Addr,
}

/// How to open a receiving socket.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReceiverConfig {
    /// Local address to bind. For multicast on Linux bind `0.0.0.0:port` (binding the interface
    /// address would filter out the group's packets).
    pub bind: SocketAddrV4,
    /// Requested SO_RCVBUF in bytes.
    pub recv_buffer: usize,
    /// Set SO_REUSEADDR (and SO_REUSEPORT on unix) so other NatNet clients can share the port.
    pub reuse: bool,
    pub multicast: Option<MulticastJoin>,
}

impl ReceiverConfig {
    /// A unicast receiver on `bind` with the default buffer and no port sharing.
    pub fn unicast(bind: SocketAddrV4) -> Self {
        ReceiverConfig {
            bind,
            recv_buffer: DEFAULT_RECV_BUFFER,
            reuse: false,
            multicast: None,
        }
    }

    /// A shared multicast receiver for `group` on the data `port`, joined on `interface`.
    pub fn multicast(group: Ipv4Addr, port: u16, interface: Ipv4Addr) -> Self {
        ReceiverConfig {
            bind: SocketAddrV4::new(Ipv4Addr::UNSPECIFIED, port),
            recv_buffer: DEFAULT_RECV_BUFFER,
            reuse: true,
            multicast: Some(MulticastJoin { group, interface }),
        }
    }
}

/// One received datagram (its bytes are in the caller's buffer).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Received {
    pub len: usize,
    pub from: SocketAddr,
    /// Monotonic time taken right after `recvfrom` returned.
    pub at: Instant,
    /// The datagram filled the whole buffer and may have been cut (the kernel drops the rest
    /// silently); use a buffer of [`MAX_DATAGRAM`] bytes to rule this out.
    pub truncated: bool,
}

/// A bound receiving socket.
#[derive(Debug)]
pub struct Receiver {
    socket: UdpSocket,
    local: SocketAddr,
    requested: usize,
    granted: usize,
    timeout: Option<Duration>,
}

/// A receive that ended without a datagram but without a fault: the read timeout passed, the
/// socket is non-blocking and empty, or a signal interrupted the call. Callers return "nothing
/// yet" and poll again.
pub fn no_datagram_yet(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut | io::ErrorKind::Interrupted
    )
}

/// Opens a receiving socket as configured.
pub fn bind_receiver(config: &ReceiverConfig) -> Result<Receiver, SocketError> {
    let bind = config.bind;
    let socket = Socket::new(Domain::IPV4, Type::DGRAM, Some(Protocol::UDP))
        .map_err(|e| SocketError::new("create UDP socket for", bind, e))?;
    if config.reuse {
        socket
            .set_reuse_address(true)
            .map_err(|e| SocketError::new("set SO_REUSEADDR on", bind, e))?;
        #[cfg(unix)]
        socket
            .set_reuse_port(true)
            .map_err(|e| SocketError::new("set SO_REUSEPORT on", bind, e))?;
    }
    // A refused size is not fatal (the granted size is reported), but a failing call is.
    socket
        .set_recv_buffer_size(config.recv_buffer)
        .map_err(|e| SocketError::new("set SO_RCVBUF on", bind, e))?;
    let granted = socket
        .recv_buffer_size()
        .map_err(|e| SocketError::new("read SO_RCVBUF of", bind, e))?;
    socket
        .bind(&SockAddr::from(bind))
        .map_err(|e| SocketError::new("bind", bind, e))?;
    if let Some(m) = config.multicast {
        socket
            .join_multicast_v4(&m.group, &m.interface)
            .map_err(|e| {
                SocketError::new(
                    "join multicast group on interface",
                    SocketAddrV4::new(m.group, bind.port()),
                    e,
                )
            })?;
    }
    let socket: UdpSocket = socket.into();
    let local = socket
        .local_addr()
        .map_err(|e| SocketError::new("query local address of", bind, e))?;
    if granted < config.recv_buffer {
        tracing::info!(
            requested = config.recv_buffer,
            granted,
            "kernel granted a smaller UDP receive buffer than requested (raise net.core.rmem_max to get more)"
        );
    }
    Ok(Receiver {
        socket,
        local,
        requested: config.recv_buffer,
        granted,
        timeout: None,
    })
}

impl Receiver {
    /// The bound address (with the ephemeral port filled in).
    pub fn local_addr(&self) -> SocketAddr {
        self.local
    }

    /// SO_RCVBUF that was asked for.
    pub fn recv_buffer_requested(&self) -> usize {
        self.requested
    }

    /// SO_RCVBUF as the kernel reports it after the request (Linux: doubled, capped at rmem_max).
    pub fn recv_buffer_granted(&self) -> usize {
        self.granted
    }

    /// The underlying socket, e.g. to send requests from the same port.
    pub fn socket(&self) -> &UdpSocket {
        &self.socket
    }

    /// Waits at most `timeout` for one datagram and writes it into `buf`. `Ok(None)` = nothing
    /// arrived in time. No allocation; see the module's real-time contract.
    pub fn recv_into(
        &mut self,
        buf: &mut [u8],
        timeout: Duration,
    ) -> Result<Option<Received>, SocketError> {
        // SO_RCVTIMEO is rounded up to the kernel's timer tick: a 1 µs timeout blocks an empty
        // socket for a whole tick (measured 10 ms on Linux), which capped a two-socket NatNet
        // driver at ~100 datagrams/s. Waits under a millisecond are therefore served as a
        // non-blocking poll (cached as `Some(ZERO)`); SO_RCVTIMEO of zero would mean "forever".
        let wanted = if timeout < Duration::from_millis(1) {
            Duration::ZERO
        } else {
            timeout
        };
        if self.timeout != Some(wanted) {
            let set = if wanted.is_zero() {
                self.socket.set_nonblocking(true)
            } else if self.timeout == Some(Duration::ZERO) {
                self.socket
                    .set_nonblocking(false)
                    .and_then(|()| self.socket.set_read_timeout(Some(wanted)))
            } else {
                self.socket.set_read_timeout(Some(wanted))
            };
            set.map_err(|e| SocketError::new("set receive timeout on", self.local, e))?;
            self.timeout = Some(wanted);
        }
        match self.socket.recv_from(buf) {
            Ok((len, from)) => {
                let at = Instant::now();
                Ok(Some(Received {
                    len,
                    from,
                    at,
                    truncated: len == buf.len(),
                }))
            }
            Err(e) if no_datagram_yet(&e) => Ok(None),
            Err(e) => Err(SocketError::new("receive on", self.local, e)),
        }
    }
}

/// How to open a sending socket.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SenderConfig {
    /// Local address (port 0 = ephemeral).
    pub bind: SocketAddrV4,
    /// IP_MULTICAST_IF: the interface multicast leaves from.
    pub multicast_interface: Option<Ipv4Addr>,
    /// IP_MULTICAST_LOOP: deliver our own multicast to local receivers (needed on one machine).
    pub multicast_loop: bool,
    /// IP_MULTICAST_TTL: 0 = this host only, 1 = this subnet (Motive's default).
    pub multicast_ttl: u32,
}

impl SenderConfig {
    /// A sender bound to `bind` with multicast leaving from `interface`, loop on, TTL 1.
    pub fn multicast(bind: SocketAddrV4, interface: Ipv4Addr) -> Self {
        SenderConfig {
            bind,
            multicast_interface: Some(interface),
            multicast_loop: true,
            multicast_ttl: 1,
        }
    }
}

/// Opens a sending socket; it can also receive (replies to unicast requests).
pub fn bind_sender(config: &SenderConfig) -> Result<UdpSocket, SocketError> {
    let bind = config.bind;
    let socket = Socket::new(Domain::IPV4, Type::DGRAM, Some(Protocol::UDP))
        .map_err(|e| SocketError::new("create UDP socket for", bind, e))?;
    socket
        .bind(&SockAddr::from(bind))
        .map_err(|e| SocketError::new("bind", bind, e))?;
    if let Some(iface) = config.multicast_interface {
        socket.set_multicast_if_v4(&iface).map_err(|e| {
            SocketError::new("set IP_MULTICAST_IF to", SocketAddrV4::new(iface, 0), e)
        })?;
    }
    socket
        .set_multicast_loop_v4(config.multicast_loop)
        .map_err(|e| SocketError::new("set IP_MULTICAST_LOOP on", bind, e))?;
    socket
        .set_multicast_ttl_v4(config.multicast_ttl)
        .map_err(|e| SocketError::new("set IP_MULTICAST_TTL on", bind, e))?;
    Ok(socket.into())
}
