//! The socket driver of the NatNet client: owns the command and data sockets and runs the
//! sans-IO [`Client`] state machine on them.
//!
//! * Command socket: bound to `local:0` (ephemeral, as NatNetLib does: Motive answers to the
//!   request's source address). Requests go out of it; replies and, in unicast, frames come back
//!   on it.
//! * Data socket: multicast = the data port joined to the group on the local interface
//!   (SO_REUSEADDR/PORT so other NatNet clients can share it); unicast = `local:data_port`, opened
//!   best-effort because some servers stream there instead of to the command socket.
//!
//! Without `poll(2)` (the crate forbids `unsafe`), two sockets are served by waiting on the
//! *primary* one — the socket the last frame arrived on — with a bounded timeout, and checking
//! the other with a 1 µs timeout each round, waiting at most [`SECONDARY_SLICE`] at a time so
//! control traffic on it is seen within that delay.
//!
//! # Real-time contract
//! [`NatNetDriver::poll`] after set-up performs no allocation per frame: one preallocated
//! receive buffer, one transmit buffer, the client's frame path is allocation-free, and the
//! returned [`FrameView`] borrows the receive buffer. Socket options are set only when they
//! change (see [`crate::io::udp`]).

use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4};
use std::time::{Duration, Instant};

use super::udp::{
    bind_receiver, Receiver, ReceiverConfig, SocketError, DEFAULT_RECV_BUFFER, MAX_DATAGRAM,
};
use crate::natnet_client::{Client, ClientConfig, Datagram, Event, Ignored, Transport};
use crate::wire::natnet::FrameView;

/// The longest the driver waits on one socket while another may have traffic.
pub const SECONDARY_SLICE: Duration = Duration::from_millis(5);

/// Driver settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriverConfig {
    pub client: ClientConfig,
    /// IPv4 address of the local interface facing the rig (multicast join, command socket).
    pub local: Ipv4Addr,
    /// Requested SO_RCVBUF for the data socket.
    pub recv_buffer: usize,
    /// Bind the multicast data socket to the group address instead of 0.0.0.0 (Linux: receives
    /// only that group; tests use it to listen on nothing but loopback).
    pub bind_group: bool,
}

impl DriverConfig {
    pub fn new(client: ClientConfig, local: Ipv4Addr) -> Self {
        DriverConfig {
            client,
            local,
            recv_buffer: DEFAULT_RECV_BUFFER,
            bind_group: false,
        }
    }
}

/// One frame received: the validated view and when/where it arrived.
#[derive(Debug, Clone, Copy)]
pub struct ReceivedFrame<'a> {
    pub frame: FrameView<'a>,
    pub at: Instant,
    pub from: SocketAddr,
    /// The raw datagram (for recording).
    pub bytes: &'a [u8],
}

/// What one [`NatNetDriver::poll_datagram`] brought: every datagram received is exactly one of
/// the first three.
// The frame view is the big variant and the common one; boxing it would allocate per frame.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy)]
pub enum Polled<'a> {
    /// A validated frame.
    Frame(ReceivedFrame<'a>),
    /// Control traffic the client consumed (server info, model definitions, a response); the
    /// datagram itself, for a decoder that follows the stream too.
    Control {
        /// The raw datagram.
        bytes: &'a [u8],
        /// Receive time.
        at: Instant,
    },
    /// A datagram the client ignored, and why.
    Ignored {
        /// Why.
        why: Ignored,
        /// Receive time.
        at: Instant,
    },
    /// Nothing arrived within the wait.
    Nothing,
}

/// Owns the sockets and the client.
pub struct NatNetDriver {
    config: DriverConfig,
    client: Client,
    command: Receiver,
    data: Option<Receiver>,
    data_endpoint: (u16, Option<Ipv4Addr>),
    primary_is_data: bool,
    rx: Vec<u8>,
    tx: Vec<u8>,
}

fn open_data(
    config: &DriverConfig,
    port: u16,
    group: Option<Ipv4Addr>,
) -> Result<Option<Receiver>, SocketError> {
    match (config.client.transport, group) {
        (Transport::Multicast { .. }, Some(group)) => {
            let mut cfg = ReceiverConfig::multicast(group, port, config.local);
            cfg.recv_buffer = config.recv_buffer;
            if config.bind_group {
                cfg.bind = SocketAddrV4::new(group, port);
            }
            bind_receiver(&cfg).map(Some)
        }
        _ if port != 0 => {
            let mut cfg = ReceiverConfig::unicast(SocketAddrV4::new(config.local, port));
            cfg.recv_buffer = config.recv_buffer;
            cfg.reuse = true;
            match bind_receiver(&cfg) {
                Ok(r) => Ok(Some(r)),
                Err(e) => {
                    tracing::info!("unicast data socket not opened ({e}); frames are expected on the command socket");
                    Ok(None)
                }
            }
        }
        _ => Ok(None),
    }
}

impl NatNetDriver {
    /// Opens the sockets and starts connecting.
    pub fn connect(config: DriverConfig) -> Result<Self, SocketError> {
        let mut cmd_cfg = ReceiverConfig::unicast(SocketAddrV4::new(config.local, 0));
        cmd_cfg.recv_buffer = config.recv_buffer;
        let command = bind_receiver(&cmd_cfg)?;
        let client = Client::new(config.client, Instant::now());
        let data_endpoint = client.data_endpoint();
        let data = open_data(&config, data_endpoint.0, data_endpoint.1)?;
        let primary_is_data =
            data.is_some() && matches!(config.client.transport, Transport::Multicast { .. });
        Ok(NatNetDriver {
            config,
            client,
            command,
            data,
            data_endpoint,
            primary_is_data,
            rx: vec![0; MAX_DATAGRAM],
            tx: vec![0; 1024],
        })
    }

    pub fn client(&self) -> &Client {
        &self.client
    }

    /// Next client event (server info, model definitions, disconnects…).
    pub fn poll_event(&mut self) -> Option<Event> {
        self.client.poll_event()
    }

    /// The command socket's local address.
    pub fn command_addr(&self) -> SocketAddr {
        self.command.local_addr()
    }

    /// The data socket's local address and granted receive buffer, if one is open.
    pub fn data_socket(&self) -> Option<(SocketAddr, usize)> {
        self.data
            .as_ref()
            .map(|d| (d.local_addr(), d.recv_buffer_granted()))
    }

    fn flush(&mut self, now: Instant) -> Result<(), SocketError> {
        while let Some((dest, len)) = self.client.poll_transmit(now, &mut self.tx) {
            if let Err(e) = self.command.socket().send_to(&self.tx[..len], dest) {
                // A send failure (server host unreachable for now) is retried by the client's
                // timers; it is not fatal.
                tracing::warn!("sending to NatNet server {dest}: {e}");
            }
        }
        Ok(())
    }

    fn follow_data_endpoint(&mut self) -> Result<(), SocketError> {
        let wanted = self.client.data_endpoint();
        if wanted != self.data_endpoint {
            tracing::info!(port = wanted.0, group = ?wanted.1, "server announced a different data endpoint; reopening the data socket");
            self.data = None;
            self.data = open_data(&self.config, wanted.0, wanted.1)?;
            self.data_endpoint = wanted;
            if self.data.is_none() {
                self.primary_is_data = false;
            }
        }
        Ok(())
    }

    /// Runs timers, sends what is due, and waits at most `max_wait` for one datagram.
    /// Returns a frame if one arrived; control traffic is handled inside (see
    /// [`NatNetDriver::poll_event`]).
    pub fn poll(&mut self, max_wait: Duration) -> Result<Option<ReceivedFrame<'_>>, SocketError> {
        match self.poll_datagram(max_wait)? {
            Polled::Frame(f) => Ok(Some(f)),
            _ => Ok(None),
        }
    }

    /// [`NatNetDriver::poll`], saying what became of a datagram that was not a frame.
    pub fn poll_datagram(&mut self, max_wait: Duration) -> Result<Polled<'_>, SocketError> {
        let start = Instant::now();
        self.client.handle_timeout(start);
        self.flush(start)?;
        self.follow_data_endpoint()?;
        let until_timer = self
            .client
            .poll_timeout()
            .map(|t| t.saturating_duration_since(start))
            .unwrap_or(max_wait);
        let mut wait = max_wait.min(until_timer);
        if self.data.is_some() {
            wait = wait.min(SECONDARY_SLICE);
        }
        let tiny = Duration::from_micros(1);
        let (first_wait, second_wait) = (tiny, wait);
        // Secondary first (tiny wait), then primary (bounded wait).
        let order = if self.primary_is_data {
            [false, true]
        } else {
            [true, false]
        };
        let mut got = None;
        for (i, use_data) in order.into_iter().enumerate() {
            let timeout = if i == 0 { first_wait } else { second_wait };
            let sock = if use_data {
                match self.data.as_mut() {
                    Some(d) => d,
                    None => continue,
                }
            } else {
                &mut self.command
            };
            if let Some(r) = sock.recv_into(&mut self.rx, timeout)? {
                got = Some((r, use_data));
                break;
            }
        }
        let Some((r, on_data)) = got else {
            let now = Instant::now();
            self.client.handle_timeout(now);
            self.flush(now)?;
            return Ok(Polled::Nothing);
        };
        if r.truncated {
            tracing::warn!(from = %r.from, "datagram filled the {}-byte buffer and may be truncated", self.rx.len());
        }
        let bytes = &self.rx[..r.len];
        match self.client.handle_datagram(r.at, r.from, bytes) {
            Datagram::Frame(frame) => {
                self.primary_is_data = on_data;
                Ok(Polled::Frame(ReceivedFrame {
                    frame,
                    at: r.at,
                    from: r.from,
                    bytes,
                }))
            }
            other => {
                // Answer promptly (the model-definition request right after the server info);
                // a changed data endpoint is followed at the start of the next poll.
                let now = Instant::now();
                while let Some((dest, len)) = self.client.poll_transmit(now, &mut self.tx) {
                    if let Err(e) = self.command.socket().send_to(&self.tx[..len], dest) {
                        tracing::warn!("sending to NatNet server {dest}: {e}");
                    }
                }
                Ok(match other {
                    Datagram::Ignored(why) => Polled::Ignored { why, at: r.at },
                    _ => Polled::Control {
                        bytes: &self.rx[..r.len],
                        at: r.at,
                    },
                })
            }
        }
    }
}
