//! A NatNet server simulator (a stand-in for OptiTrack Motive): the sans-IO [`ServerCore`]
//! plus a socket driver, [`SimServer`], that runs it on its own thread.
//!
//! ```no_run
//! use facebridge::sim::natnet::{SimConfig, SimServer};
//! let handle = SimServer::spawn(SimConfig::default()).unwrap(); // 127.0.0.1, ephemeral ports
//! println!("NatNet server at {}", handle.command_addr());
//! // … connect a client to handle.command_addr() …
//! let stats = handle.stop().unwrap();
//! println!("{} frames", stats.frames_sent);
//! ```
//!
//! # The driver
//! One thread owns the command socket (non-blocking), the data socket and the core. Frame `n`
//! is due at `start + n / rate` — computed from `n`, never accumulated, so the schedule does
//! not drift. Until a frame is due the thread answers commands and sleeps in slices of at most
//! [`MAX_SLEEP`], waking [`SPIN`] before the deadline and spinning (`spin_loop`) the rest of
//! the way, because `thread::sleep` overshoots by tens of microseconds (timer slack) — too
//! much at 1000 Hz. If it falls more than [`MAX_LAG`] behind (the machine stalled), it skips
//! the missed frames (counted in [`SimStats::frames_skipped`]) instead of bursting them, as a
//! camera system would.
//!
//! Frames go to the multicast group (`IP_MULTICAST_IF` = the chosen interface, TTL and loop
//! configurable; the defaults — interface 127.0.0.1, TTL 1 — never leave the machine) or, in
//! unicast mode, to every tracked client (the address its `NAT_CONNECT` came from, i.e. its
//! command socket, as Motive does). Both are sent from the data socket, whose port is the
//! announced data port. Both sockets set `SO_REUSEADDR` (the data socket also `SO_REUSEPORT`,
//! so a client on the same machine can bind the data port to receive multicast), so a stopped
//! server can be started again on the same ports at once.
//!
//! # Real-time contract
//! Per frame: one sample of the performance, one encode into a buffer allocated at start-up,
//! one `send_to` per destination. No allocation (the core's frame path is pinned by
//! `tests/sim_noalloc.rs`), no lock (statistics are relaxed atomics), no blocking system call
//! but the sends themselves.

mod args;
mod core;
pub mod faults;

pub use self::args::{run, NatnetArgs, OccludedArg};
pub use self::core::{
    wall_ticks, OcclusionStyle, ServerConfig, ServerCore, ServerStats, Stamp, TrackedClient,
    FACE_MARKER_SET, FACE_MODEL_ID, HEAD_RIGID_BODY, HEAD_RIGID_BODY_ID, MARKER_SIZE_M,
    TICKS_PER_SECOND,
};

use std::fmt;
use std::io;
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4, UdpSocket};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use socket2::{Domain, Protocol, Socket, Type};

use super::performance::{Performance, PerformanceConfig, PerformanceError};
use crate::wire::natnet::{Error as WireError, Version, MAX_PACKET_SIZE};

/// Spin (instead of sleeping) for the last this-much before a frame is due.
pub const SPIN: Duration = Duration::from_micros(100);
/// Longest sleep between command-socket polls: bounds the command answer latency.
pub const MAX_SLEEP: Duration = Duration::from_millis(2);
/// Falling further behind than this skips the missed frames.
pub const MAX_LAG: Duration = Duration::from_millis(50);
/// Most commands answered between two frame-schedule checks.
pub const COMMAND_BURST: usize = 64;
/// Default multicast group (NatNet's, NT-4.3 l.70).
pub const DEFAULT_GROUP: Ipv4Addr = Ipv4Addr::new(239, 255, 42, 99);

/// How frames are delivered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transport {
    /// To `group:data_port`, out of `interface`.
    Multicast {
        /// Multicast group.
        group: Ipv4Addr,
        /// Address of the sending interface (`IP_MULTICAST_IF`).
        interface: Ipv4Addr,
        /// `IP_MULTICAST_TTL` (0 or 1 keep it on this host / link).
        ttl: u32,
        /// `IP_MULTICAST_LOOP`: deliver to listeners on this host too.
        loopback: bool,
    },
    /// To every client that connected and keeps alive.
    Unicast,
}

impl Default for Transport {
    fn default() -> Self {
        Transport::Multicast {
            group: DEFAULT_GROUP,
            interface: Ipv4Addr::LOCALHOST,
            ttl: 1,
            loopback: true,
        }
    }
}

/// Everything the simulator needs. `Default` = NatNet 3.0, 240 Hz, multicast on 127.0.0.1,
/// ephemeral ports on 127.0.0.1, the ICT rig, seed 1, no head motion/noise/occlusion.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// NatNet bitstream version to announce and stream (2.5 – 4.x).
    pub natnet_version: Version,
    /// Frame rate, Hz (the performance is generated at this rate).
    pub rate_hz: f64,
    /// Frame delivery.
    pub transport: Transport,
    /// Address both sockets bind to (127.0.0.1 by default: nothing reachable from outside).
    pub bind: Ipv4Addr,
    /// Command port (Motive: 1510); 0 = ephemeral.
    pub command_port: u16,
    /// Data port frames are sent from and (multicast) to (Motive: 1511); 0 = ephemeral.
    pub data_port: u16,
    /// The performance (its `rate_hz` is replaced by [`SimConfig::rate_hz`]).
    pub performance: PerformanceConfig,
    /// Rig file (`None` = the shipped `configs/rigs/ict.toml`).
    pub rig: Option<PathBuf>,
    /// Blendshapes in the rig mesh's units (`None` = the shipped ICT expressions).
    pub blendshapes: Option<PathBuf>,
    /// Describe and stream the `Head` rigid body.
    pub head_rigid_body: bool,
    /// How occluded markers appear in the labeled-marker list.
    pub occlusion_style: OcclusionStyle,
    /// Drop a tracked client after this long without a datagram from it.
    pub keepalive_timeout: Duration,
    /// Stop by itself after this long (`None` = until stopped).
    pub duration: Option<Duration>,
    /// Application name in server info.
    pub app_name: String,
    /// Network faults injected into the frame stream ([`faults`]; none by default).
    pub faults: faults::Faults,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            natnet_version: Version::new(3, 0),
            rate_hz: 240.0,
            transport: Transport::default(),
            bind: Ipv4Addr::LOCALHOST,
            command_port: 0,
            data_port: 0,
            performance: PerformanceConfig::default(),
            rig: None,
            blendshapes: None,
            head_rigid_body: true,
            occlusion_style: OcclusionStyle::Omit,
            keepalive_timeout: Duration::from_secs(3),
            duration: None,
            app_name: "facebridge-sim".into(),
            faults: faults::Faults::default(),
        }
    }
}

impl SimConfig {
    /// The performance configuration at this config's frame rate.
    pub fn performance_config(&self) -> PerformanceConfig {
        PerformanceConfig {
            rate_hz: self.rate_hz,
            ..self.performance.clone()
        }
    }

    /// Loads the performance this configuration describes (rig + blendshapes: slow-ish, do it
    /// once and use [`SimServer::spawn_with`] to start many servers).
    pub fn load_performance(&self) -> Result<Performance, SimError> {
        let rig = self
            .rig
            .clone()
            .unwrap_or_else(super::performance::default_rig_path);
        let shapes = self
            .blendshapes
            .clone()
            .unwrap_or_else(super::performance::default_blendshapes_path);
        Performance::load(&rig, &shapes, self.performance_config()).map_err(SimError::Performance)
    }
}

/// Why the simulator could not start or stopped with an error.
#[derive(Debug)]
pub enum SimError {
    /// The performance (rig, blendshapes, values) is not usable.
    Performance(PerformanceError),
    /// A configuration value is out of range.
    Config {
        /// The field.
        field: &'static str,
        /// What was expected.
        expected: String,
    },
    /// The wire layer refused the set-up messages (e.g. an unsupported version).
    Wire(WireError),
    /// A socket operation failed.
    Socket {
        /// What was being done (`bind command socket 127.0.0.1:1510`, …).
        what: String,
        /// The OS error.
        error: io::Error,
    },
    /// The server thread panicked.
    Panicked,
}

impl fmt::Display for SimError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SimError::Performance(e) => write!(f, "{e}"),
            SimError::Config { field, expected } => write!(f, "{field}: expected {expected}"),
            SimError::Wire(e) => write!(f, "NatNet: {e}"),
            SimError::Socket { what, error } => write!(f, "{what}: {error}"),
            SimError::Panicked => write!(f, "the simulator thread panicked"),
        }
    }
}

impl std::error::Error for SimError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            SimError::Performance(e) => Some(e),
            SimError::Socket { error, .. } => Some(error),
            _ => None,
        }
    }
}

/// What the server did, for reports and tests.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SimStats {
    /// Frames built and sent (to the group, or to at least one unicast client).
    pub frames_sent: u64,
    /// Frame datagrams sent (unicast: one per client per frame).
    pub datagrams_sent: u64,
    /// Frames built with no one to send them to (unicast without clients).
    pub frames_unsent: u64,
    /// Frames skipped after falling more than [`MAX_LAG`] behind.
    pub frames_skipped: u64,
    /// Sends that failed (counted, never fatal).
    pub send_errors: u64,
    /// What the injected faults did.
    pub faults: faults::FaultStats,
    /// The command channel's counters.
    pub server: ServerStats,
}

#[derive(Debug, Default)]
struct Shared {
    stop: AtomicBool,
    frames_sent: AtomicU64,
    clients: AtomicU64,
}

/// Starts simulators.
#[derive(Debug)]
pub struct SimServer;

impl SimServer {
    /// Loads the performance, binds the sockets and starts the server thread.
    pub fn spawn(config: SimConfig) -> Result<SimHandle, SimError> {
        let performance = config.load_performance()?;
        Self::spawn_with(config, performance)
    }

    /// Like [`SimServer::spawn`] with an already loaded performance (its own rate is used as
    /// the frame rate; `config.rate_hz`, `performance`, `rig` and `blendshapes` are ignored).
    pub fn spawn_with(config: SimConfig, performance: Performance) -> Result<SimHandle, SimError> {
        let rate = performance.config().rate_hz;
        if !(rate.is_finite() && rate > 0.0 && rate <= 100_000.0) {
            return Err(SimError::Config {
                field: "rate",
                expected: "a frame rate in (0, 100000] Hz".into(),
            });
        }
        config
            .natnet_version
            .check_supported()
            .map_err(SimError::Wire)?;
        config.faults.validate().map_err(|field| SimError::Config {
            field,
            expected: "a probability from 0 to 1 (restart_every: more than 0 s)".into(),
        })?;
        let command = bind_udp(SocketAddrV4::new(config.bind, config.command_port), false)
            .map_err(|error| SimError::Socket {
                what: format!(
                    "bind command socket {}",
                    SocketAddrV4::new(config.bind, config.command_port)
                ),
                error,
            })?;
        command
            .set_nonblocking(true)
            .map_err(|error| SimError::Socket {
                what: "set command socket non-blocking".into(),
                error,
            })?;
        let data =
            bind_udp(SocketAddrV4::new(config.bind, config.data_port), true).map_err(|error| {
                SimError::Socket {
                    what: format!(
                        "bind data socket {}",
                        SocketAddrV4::new(config.bind, config.data_port)
                    ),
                    error,
                }
            })?;
        let command_addr = local_v4(&command, "command")?;
        let data_addr = local_v4(&data, "data")?;
        let (multicast, group) = match config.transport {
            Transport::Multicast {
                group,
                interface,
                ttl,
                loopback,
            } => {
                if !group.is_multicast() {
                    return Err(SimError::Config {
                        field: "group",
                        expected: format!("an IPv4 multicast address (224.0.0.0/4), not {group}"),
                    });
                }
                let sock = |what: &str, error| SimError::Socket {
                    what: format!("{what} on the data socket"),
                    error,
                };
                data.set_multicast_ttl_v4(ttl)
                    .map_err(|e| sock(&format!("set IP_MULTICAST_TTL {ttl}"), e))?;
                data.set_multicast_loop_v4(loopback)
                    .map_err(|e| sock("set IP_MULTICAST_LOOP", e))?;
                socket2::SockRef::from(&data)
                    .set_multicast_if_v4(&interface)
                    .map_err(|e| sock(&format!("set IP_MULTICAST_IF {interface}"), e))?;
                (true, group)
            }
            Transport::Unicast => (false, DEFAULT_GROUP),
        };
        let server_config = ServerConfig {
            version: config.natnet_version,
            app_name: config.app_name.clone(),
            app_version: [0, 1, 0, 0],
            data_port: data_addr.port(),
            multicast_group: group,
            multicast,
            keepalive_timeout: config.keepalive_timeout,
            max_clients: 32,
            head_rigid_body: config.head_rigid_body,
            occlusion_style: config.occlusion_style,
        };
        // A restart re-creates the core from these (set-up only).
        let restart =
            (!config.faults.is_none()).then(|| (server_config.clone(), performance.clone()));
        let core = ServerCore::new(server_config, performance).map_err(SimError::Wire)?;
        let shared = Arc::new(Shared::default());
        let driver = Driver {
            core,
            command,
            data,
            group: multicast.then_some(SocketAddrV4::new(group, data_addr.port())),
            shared: Arc::clone(&shared),
            duration: config.duration,
            stats: SimStats::default(),
            faults: config.faults,
            restart,
            held: vec![0; MAX_PACKET_SIZE],
            held_len: None,
            garbage: vec![0; 256],
            fault_frame: 0,
        };
        let thread = std::thread::Builder::new()
            .name("facebridge-sim-natnet".into())
            .spawn(move || driver.run())
            .map_err(|error| SimError::Socket {
                what: "spawn the simulator thread".into(),
                error,
            })?;
        Ok(SimHandle {
            command_addr,
            data_addr,
            shared,
            thread: Some(thread),
        })
    }
}

/// A running simulator. Dropping it stops it (and joins the thread).
#[derive(Debug)]
pub struct SimHandle {
    command_addr: SocketAddrV4,
    data_addr: SocketAddrV4,
    shared: Arc<Shared>,
    thread: Option<JoinHandle<Result<SimStats, SimError>>>,
}

impl SimHandle {
    /// Where clients send commands (`NAT_CONNECT` …).
    pub fn command_addr(&self) -> SocketAddrV4 {
        self.command_addr
    }

    /// The data socket's address (its port is the announced data port; multicast frames go to
    /// `group:port`).
    pub fn data_addr(&self) -> SocketAddrV4 {
        self.data_addr
    }

    /// Frames sent so far.
    pub fn frames_sent(&self) -> u64 {
        self.shared.frames_sent.load(Ordering::Relaxed)
    }

    /// Clients currently tracked.
    pub fn client_count(&self) -> u64 {
        self.shared.clients.load(Ordering::Relaxed)
    }

    /// True once the thread has ended (duration elapsed, stopped, or failed).
    pub fn is_finished(&self) -> bool {
        self.thread.as_ref().is_none_or(|t| t.is_finished())
    }

    /// Stops the server, joins its thread and returns what it did.
    pub fn stop(mut self) -> Result<SimStats, SimError> {
        self.shared.stop.store(true, Ordering::Relaxed);
        self.join()
    }

    /// Waits for the server to end by itself (set [`SimConfig::duration`]).
    pub fn wait(mut self) -> Result<SimStats, SimError> {
        self.join()
    }

    /// Asks the server to stop without waiting (e.g. from a Ctrl-C handler holding a clone of
    /// the flag); use [`SimHandle::stop`] or [`SimHandle::wait`] to join.
    pub fn stop_flag(&self) -> impl Fn() + Send + Sync + 'static {
        let shared = Arc::clone(&self.shared);
        move || shared.stop.store(true, Ordering::Relaxed)
    }

    fn join(&mut self) -> Result<SimStats, SimError> {
        match self.thread.take() {
            Some(t) => t.join().map_err(|_| SimError::Panicked)?,
            None => Ok(SimStats::default()),
        }
    }
}

impl Drop for SimHandle {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        let _ = self.join();
    }
}

struct Driver {
    core: ServerCore,
    command: UdpSocket,
    data: UdpSocket,
    group: Option<SocketAddrV4>,
    shared: Arc<Shared>,
    duration: Option<Duration>,
    stats: SimStats,
    faults: faults::Faults,
    /// What a restart re-creates the core from (`None` without faults).
    restart: Option<(ServerConfig, Performance)>,
    /// A frame held back by a reorder fault, sent after the next one.
    held: Vec<u8>,
    /// Its length and whether it was truncated.
    held_len: Option<(usize, bool)>,
    garbage: Vec<u8>,
    /// Frames planned so far (the fault draws' index; not reset by a restart).
    fault_frame: u64,
}

impl Driver {
    fn run(mut self) -> Result<SimStats, SimError> {
        let mut recv_buf = vec![0u8; 65_536];
        let mut reply_buf = vec![0u8; MAX_PACKET_SIZE];
        let mut frame_buf = vec![0u8; MAX_PACKET_SIZE];
        let rate = self.core.performance().config().rate_hz;
        let mut start = Instant::now();
        let mut start_ticks = wall_ticks();
        let end = self.duration.map(|d| start + d);
        let mut next_restart = self.faults.restart_every.map(|d| start + d);
        let mut next: u64 = 0;
        while !self.shared.stop.load(Ordering::Relaxed) {
            self.poll_commands(&mut recv_buf, &mut reply_buf);
            let now = Instant::now();
            if end.is_some_and(|e| now >= e) {
                break;
            }
            if let (Some(at), Some(every)) = (next_restart, self.faults.restart_every) {
                if now >= at {
                    self.restart_core();
                    start = now;
                    start_ticks = wall_ticks();
                    next = 0;
                    next_restart = Some(now + every);
                }
            }
            let due = |n: u64| start + Duration::from_secs_f64(n as f64 / rate);
            self.core.handle_timeout(now);
            self.shared
                .clients
                .store(self.core.clients().len() as u64, Ordering::Relaxed);
            let deadline = due(next);
            if now < deadline {
                let left = deadline - now;
                if left > SPIN {
                    std::thread::sleep((left - SPIN).min(MAX_SLEEP));
                } else {
                    while Instant::now() < deadline {
                        std::hint::spin_loop();
                    }
                }
                continue;
            }
            if now - deadline > MAX_LAG {
                let behind = ((now - start).as_secs_f64() * rate) as u64;
                self.stats.frames_skipped += behind.saturating_sub(next);
                next = next.max(behind);
            }
            let scheduled =
                start_ticks + (next as f64 / rate * TICKS_PER_SECOND as f64).round() as u64;
            self.send_frame(next, scheduled, &mut frame_buf);
            next += 1;
        }
        self.stats.server = self.core.stats();
        Ok(self.stats)
    }

    /// Answers the queued commands (at most [`COMMAND_BURST`] per call, so a flood cannot
    /// starve the frame schedule).
    fn poll_commands(&mut self, recv_buf: &mut [u8], reply_buf: &mut [u8]) {
        for _ in 0..COMMAND_BURST {
            match self.command.recv_from(recv_buf) {
                Ok((n, from)) => {
                    let bytes = &recv_buf[..n];
                    if let Some(len) =
                        self.core
                            .handle_datagram(Stamp::now(), from, bytes, reply_buf)
                    {
                        if self.command.send_to(&reply_buf[..len], from).is_err() {
                            self.stats.send_errors += 1;
                        }
                    }
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return,
                // ICMP errors from earlier sends (ECONNREFUSED …) and interrupted calls:
                // nothing to answer; try the next datagram.
                Err(_) => continue,
            }
        }
    }

    /// A server restart: the core is re-created (clients forgotten, frame numbers from 0).
    fn restart_core(&mut self) {
        let Some((config, performance)) = &self.restart else {
            return;
        };
        if let Ok(core) = ServerCore::new(config.clone(), performance.clone()) {
            self.core = core;
            // A frame held back for reordering dies with the old server: lost.
            if self.held_len.take().is_some() {
                self.stats.faults.lost += 1;
            }
            self.stats.faults.restarts += 1;
            self.shared.clients.store(0, Ordering::Relaxed);
        }
    }

    /// Sends one datagram to the group or every client; returns how many went out.
    fn deliver(&mut self, bytes: &[u8]) -> u64 {
        let mut sent = 0u64;
        match self.group {
            Some(group) => {
                if self.data.send_to(bytes, group).is_ok() {
                    sent += 1;
                } else {
                    self.stats.send_errors += 1;
                }
            }
            None => {
                for c in self.core.clients() {
                    if self.data.send_to(bytes, c.addr).is_ok() {
                        sent += 1;
                    } else {
                        self.stats.send_errors += 1;
                    }
                }
            }
        }
        sent
    }

    fn send_frame(&mut self, index: u64, scheduled: u64, buf: &mut [u8]) {
        self.core.prepare_frame(index, scheduled, wall_ticks());
        let len = match self.core.emit_frame(wall_ticks(), buf) {
            Ok(n) => n,
            Err(_) => {
                self.stats.send_errors += 1;
                return;
            }
        };
        let bytes = &buf[..len];
        if self.faults.is_none() {
            let sent = self.deliver(bytes);
            self.count_frame(sent);
        } else {
            self.deliver_with_faults(bytes);
        }
    }

    /// Counts one frame that went out as `sent` datagrams (0: nobody to send it to).
    fn count_frame(&mut self, sent: u64) {
        self.stats.datagrams_sent += sent;
        if sent > 0 {
            self.stats.frames_sent += 1;
            self.shared
                .frames_sent
                .store(self.stats.frames_sent, Ordering::Relaxed);
        } else {
            self.stats.frames_unsent += 1;
        }
    }
}

impl Driver {
    /// [`Driver::deliver`] under the configured faults (see [`faults`]), counting what really
    /// went out: a frame held back is counted when it is sent (after its successor), a
    /// truncated frame's datagrams and the garbage datagrams as malformed datagrams sent, a
    /// frame sent whole at least once as intact.
    fn deliver_with_faults(&mut self, bytes: &[u8]) {
        let k = self.fault_frame;
        self.fault_frame += 1;
        let plan = self.faults.plan(k, bytes.len());
        if plan.garbage > 0 {
            let mut g = std::mem::take(&mut self.garbage);
            let n = plan.garbage.min(g.len());
            self.faults.garbage_into(k, &mut g[..n]);
            let sent = self.deliver(&g[..n]);
            self.garbage = g;
            if sent > 0 {
                self.stats.faults.garbage += 1;
                self.stats.faults.malformed_sent += sent;
            }
        }
        if plan.lost {
            self.stats.faults.lost += 1;
            return;
        }
        let payload = &bytes[..plan.send_len.min(bytes.len())];
        let truncated = payload.len() < bytes.len();
        if plan.hold && self.held_len.is_none() && payload.len() <= self.held.len() {
            self.held[..payload.len()].copy_from_slice(payload);
            self.held_len = Some((payload.len(), truncated));
            return;
        }
        let mut sent = self.deliver(payload);
        if plan.duplicate && sent > 0 {
            sent += self.deliver(payload);
            self.stats.faults.duplicated += 1;
        }
        self.count_faulty_frame(sent, truncated);
        if let Some((n, truncated)) = self.held_len.take() {
            let held = std::mem::take(&mut self.held);
            let sent = self.deliver(&held[..n]);
            self.held = held;
            if sent > 0 {
                self.stats.faults.reordered += 1;
            }
            self.count_faulty_frame(sent, truncated);
        }
    }

    /// Counts a frame sent under faults: `sent` datagrams, whole or `truncated`.
    fn count_faulty_frame(&mut self, sent: u64, truncated: bool) {
        self.count_frame(sent);
        if sent == 0 {
            return;
        }
        if truncated {
            self.stats.faults.truncated += 1;
            self.stats.faults.malformed_sent += sent;
        } else {
            self.stats.faults.intact += 1;
        }
    }
}

fn bind_udp(addr: SocketAddrV4, reuse_port: bool) -> io::Result<UdpSocket> {
    let s = Socket::new(Domain::IPV4, Type::DGRAM, Some(Protocol::UDP))?;
    s.set_reuse_address(true)?;
    #[cfg(unix)]
    if reuse_port {
        s.set_reuse_port(true)?;
    }
    #[cfg(not(unix))]
    let _ = reuse_port;
    s.bind(&addr.into())?;
    Ok(s.into())
}

fn local_v4(s: &UdpSocket, which: &str) -> Result<SocketAddrV4, SimError> {
    match s.local_addr() {
        Ok(SocketAddr::V4(a)) => Ok(a),
        Ok(SocketAddr::V6(a)) => Err(SimError::Socket {
            what: format!("{which} socket bound to IPv6 {a}"),
            error: io::Error::other("expected IPv4"),
        }),
        Err(error) => Err(SimError::Socket {
            what: format!("local address of the {which} socket"),
            error,
        }),
    }
}
