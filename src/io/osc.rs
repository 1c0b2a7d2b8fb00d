//! The OSC sender: one [`OscSink`] per destination, each with its own [`OscMode`], implementing
//! the pipeline's [`Sink`].
//!
//! Per frame the sink encodes with [`FramePacker`] into its one reused datagram buffer and sends
//! each datagram on a **connected, non-blocking** UDP socket, so a failed destination costs a
//! failed syscall and nothing more: a full socket buffer is `WouldBlock` (the datagram is
//! dropped and counted — waiting would delay every other destination), and a destination with no
//! listener makes Linux report the ICMP port-unreachable as `ConnectionRefused` on a later send
//! (counted; the sink keeps sending, so a renderer started later just starts receiving). No
//! error stops the sink. Nothing is allocated per frame (`tests/osc_udp.rs` counts).
//!
//! The mesh description (`…/desc…`) goes out with the first frame and then every
//! [`OscSinkConfig::description_interval`], so a renderer that joins late can map mesh chunks to
//! vertex indices.

use std::fmt;
use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use crate::pipeline::{ClockMode, Sink, SinkError, SolvedFrame};
use crate::wire::osc::{Description, FrameData, FramePacker, OscError, PackerConfig, PackerError};

pub use crate::wire::osc::OscMode;

/// One OSC destination.
#[derive(Debug, Clone, PartialEq)]
pub struct OscSinkConfig {
    /// Where to send (a renderer on this host is `127.0.0.1:<port>`).
    pub destination: SocketAddr,
    /// Encoding: prefix, maximum datagram, timetag, mode.
    pub packer: PackerConfig,
    /// How often the mesh description is repeated.
    pub description_interval: Duration,
    /// Where `sent_unix_ns` comes from: the system clock ([`ClockMode::Live`]), or the log's
    /// start plus `sent_ns` under a replay's fixed clock, so replayed OSC is byte-identical.
    pub clock: ClockMode,
}

impl OscSinkConfig {
    /// A destination with the default prefix, datagram size and timetag.
    pub fn new(destination: SocketAddr, mode: OscMode) -> Self {
        OscSinkConfig {
            destination,
            packer: PackerConfig {
                mode,
                ..PackerConfig::default()
            },
            description_interval: Duration::from_secs(2),
            clock: ClockMode::Live,
        }
    }
}

/// What the renderer needs to know about the avatar, shared by all destinations.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct AvatarLayout {
    /// Feature-point names (sanitised into OSC address parts for `fp` mode).
    pub feature_points: Vec<String>,
    /// Vertex count of the whole avatar mesh.
    pub vertex_count: u32,
    /// Indices of the mask vertices, in the order the solved frame carries them.
    pub mask: Vec<u32>,
}

/// Set-up failures of an OSC sink.
#[derive(Debug)]
pub enum OscSinkError {
    /// The encoding configuration is invalid.
    Config(PackerError),
    /// The socket could not be created or connected.
    Socket {
        /// The destination.
        destination: SocketAddr,
        /// The OS error.
        error: io::Error,
    },
}

impl fmt::Display for OscSinkError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            OscSinkError::Config(e) => write!(f, "{e}"),
            OscSinkError::Socket { destination, error } => {
                write!(f, "OSC destination {destination}: {error}")
            }
        }
    }
}

impl std::error::Error for OscSinkError {}

/// Counters of one sink, readable from any thread.
#[derive(Debug, Default)]
pub struct OscCounters {
    /// Datagrams sent.
    pub datagrams: AtomicU64,
    /// Bytes sent.
    pub bytes: AtomicU64,
    /// Frames encoded.
    pub frames: AtomicU64,
    /// Sends refused (no listener: ICMP port unreachable).
    pub refused: AtomicU64,
    /// Sends dropped because the socket buffer was full.
    pub would_block: AtomicU64,
    /// Other send errors.
    pub other_errors: AtomicU64,
    /// Mesh descriptions sent.
    pub descriptions: AtomicU64,
}

/// A plain copy of [`OscCounters`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct OscStats {
    /// Datagrams sent.
    pub datagrams: u64,
    /// Bytes sent.
    pub bytes: u64,
    /// Frames encoded.
    pub frames: u64,
    /// Sends refused.
    pub refused: u64,
    /// Sends dropped on a full socket buffer.
    pub would_block: u64,
    /// Other send errors.
    pub other_errors: u64,
    /// Mesh descriptions sent.
    pub descriptions: u64,
}

impl OscCounters {
    /// Reads the counters.
    pub fn snapshot(&self) -> OscStats {
        let g = |c: &AtomicU64| c.load(Ordering::Relaxed);
        OscStats {
            datagrams: g(&self.datagrams),
            bytes: g(&self.bytes),
            frames: g(&self.frames),
            refused: g(&self.refused),
            would_block: g(&self.would_block),
            other_errors: g(&self.other_errors),
            descriptions: g(&self.descriptions),
        }
    }
}

/// Sends solved frames to one OSC destination.
pub struct OscSink {
    socket: UdpSocket,
    packer: FramePacker,
    layout: Arc<AvatarLayout>,
    interval_ns: u64,
    last_description_ns: Option<u64>,
    clock: ClockMode,
    counters: Arc<OscCounters>,
}

/// Sends `bytes`, counting the outcome; never blocks.
fn send_counted(
    socket: &UdpSocket,
    counters: &OscCounters,
    failed: &mut (u32, Option<io::ErrorKind>),
    bytes: &[u8],
) {
    match socket.send(bytes) {
        Ok(n) => {
            counters.datagrams.fetch_add(1, Ordering::Relaxed);
            counters.bytes.fetch_add(n as u64, Ordering::Relaxed);
        }
        Err(e) => {
            let c = match e.kind() {
                io::ErrorKind::ConnectionRefused => &counters.refused,
                io::ErrorKind::WouldBlock => &counters.would_block,
                _ => &counters.other_errors,
            };
            c.fetch_add(1, Ordering::Relaxed);
            failed.0 += 1;
            failed.1.get_or_insert(e.kind());
        }
    }
}

impl OscSink {
    /// Validates the configuration, opens a non-blocking UDP socket on an ephemeral port of the
    /// matching address family and connects it to the destination (connecting is what makes
    /// the kernel report a missing listener back to us).
    pub fn new(config: OscSinkConfig, layout: Arc<AvatarLayout>) -> Result<OscSink, OscSinkError> {
        let names: Vec<&str> = layout.feature_points.iter().map(String::as_str).collect();
        let packer =
            FramePacker::new(config.packer.clone(), &names).map_err(OscSinkError::Config)?;
        let sock_err = |error| OscSinkError::Socket {
            destination: config.destination,
            error,
        };
        let local: SocketAddr = if config.destination.is_ipv4() {
            ([0, 0, 0, 0], 0).into()
        } else {
            (std::net::Ipv6Addr::UNSPECIFIED, 0).into()
        };
        let socket = UdpSocket::bind(local).map_err(sock_err)?;
        socket.connect(config.destination).map_err(sock_err)?;
        socket.set_nonblocking(true).map_err(sock_err)?;
        Ok(OscSink {
            socket,
            packer,
            layout,
            interval_ns: u64::try_from(config.description_interval.as_nanos()).unwrap_or(u64::MAX),
            last_description_ns: None,
            clock: config.clock,
            counters: Arc::new(OscCounters::default()),
        })
    }

    /// The sink's counters (clone the `Arc` before moving the sink into the pipeline).
    pub fn counters(&self) -> Arc<OscCounters> {
        self.counters.clone()
    }

    /// The local address the sink sends from.
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// Sends the mesh description now.
    pub fn send_description(&mut self) -> Result<(), SinkError> {
        let mut failed = (0u32, None);
        let (socket, counters) = (&self.socket, &*self.counters);
        let d = Description {
            vertex_count: self.layout.vertex_count,
            mask: &self.layout.mask,
        };
        let r = self
            .packer
            .pack_description(&d, &mut |b| send_counted(socket, counters, &mut failed, b));
        counters.descriptions.fetch_add(1, Ordering::Relaxed);
        finish(r, failed)
    }
}

fn finish(r: Result<u32, OscError>, failed: (u32, Option<io::ErrorKind>)) -> Result<(), SinkError> {
    match (r, failed) {
        (Err(_), (n, _)) => Err(SinkError {
            kind: io::ErrorKind::InvalidData,
            failures: n + 1,
        }),
        (Ok(_), (0, _)) => Ok(()),
        (Ok(_), (n, kind)) => Err(SinkError {
            kind: kind.unwrap_or(io::ErrorKind::Other),
            failures: n,
        }),
    }
}

impl Sink for OscSink {
    fn emit(&mut self, frame: &SolvedFrame) -> Result<(), SinkError> {
        let due = match self.last_description_ns {
            None => true,
            Some(t) => frame.sent_ns.saturating_sub(t) >= self.interval_ns,
        };
        let mut desc = Ok(());
        if due {
            self.last_description_ns = Some(frame.sent_ns);
            desc = self.send_description();
        }
        let unix = self.clock.unix_ns(frame.sent_ns);
        let data = FrameData {
            frame: frame.frame,
            model_generation: frame.model_generation,
            source_timestamp_s: frame.source_time.timestamp_s,
            mid_exposure_ticks: frame.source_time.mid_exposure_ticks,
            transmit_ticks: frame.source_time.transmit_ticks,
            tick_hz: frame.source_time.tick_hz,
            recv_ns: frame.recv_ns,
            parsed_ns: frame.parsed_ns,
            solved_ns: frame.solved_ns,
            deformed_ns: frame.deformed_ns,
            sent_ns: frame.sent_ns,
            sent_unix_ns: unix,
            head_valid: frame.head.valid,
            rotation: frame.head.rotation,
            translation: frame.head.translation,
            points: &frame.points,
            vertices: &frame.vertices,
        };
        let mut failed = (0u32, None);
        let (socket, counters) = (&self.socket, &*self.counters);
        let r = self.packer.pack_frame(&data, &mut |b| {
            send_counted(socket, counters, &mut failed, b)
        });
        counters.frames.fetch_add(1, Ordering::Relaxed);
        let sent = finish(r, failed);
        match (desc, sent) {
            (Ok(()), s) => s,
            (Err(d), Ok(())) => Err(d),
            (Err(d), Err(s)) => Err(SinkError {
                kind: s.kind,
                failures: d.failures + s.failures,
            }),
        }
    }
}
