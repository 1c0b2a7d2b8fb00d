//! The NatNet client as a sans-IO state machine (quinn-proto style): no sockets, no clock.
//!
//! The caller (the socket driver in [`crate::io::natnet`], or a test) feeds every datagram it
//! receives with [`Client::handle_datagram`]`(now, from, bytes)`, asks for datagrams to send
//! with [`Client::poll_transmit`]`(now, buf)`, sleeps until [`Client::poll_timeout`] and calls
//! [`Client::handle_timeout`]`(now)`, and drains [`Client::poll_event`]. Because `now` is an
//! argument, whole sessions — handshake, keep-alive cadence, a server that goes quiet and comes
//! back — run in memory in tests without sleeping.
//!
//! # The conversation (protocol §1, §3)
//! 1. `NAT_CONNECT` to the server's command port (1510), resent every
//!    [`ClientConfig::connect_retry`] until a `NAT_SERVERINFO` answers.
//! 2. The server info gives the **bitstream version** every frame and model definition must be
//!    decoded with, and — NatNet ≥ 3.0 only — the data port and multicast group. A 2.x server has
//!    no such extension, so the configured data port/group are used.
//! 3. `NAT_REQUEST_MODELDEF`, resent until a `NAT_MODELDEF` arrives. The model definitions give
//!    the marker labels (marker-set names and member marker names, rigid-body and skeleton
//!    names); each *changed* definition increments [`Client::model_generation`].
//! 4. Frames (`NAT_FRAMEOFDATA`) arrive on the data port (multicast) or on the command socket
//!    (unicast, PC-4.3 `CommandListenThread`); both are accepted. In unicast mode a
//!    `NAT_KEEPALIVE` goes out every [`ClientConfig::keepalive_interval`] (≤ 1 s; Motive drops a
//!    unicast client after ~2 s of silence, RN 2.10.0).
//!
//! # Recovery
//! * No datagram from the server for [`ClientConfig::silence_timeout`] → `Disconnected`, then
//!   reconnect (step 1) by itself, then re-request model definitions.
//! * Unicast: no frame for [`ClientConfig::resubscribe_after`] while connected → `NAT_CONNECT`
//!   again (then every [`ClientConfig::connect_retry`] while the frames stay away), without
//!   giving up the connection. A restarted server has forgotten its unicast clients and streams
//!   to nobody — keep-alives do not make it track a client again — so without this the bridge
//!   would wait the whole silence timeout; a server that still knows the client answers the
//!   repeated connect with its server info and streams on. The restart itself is then seen in
//!   the frame numbers (next point).
//! * Frame numbers jumping back by more than [`ClientConfig::restart_jump`] frames, or a server
//!   info announcing a different version/port/group → the server restarted: reconnect.
//! * Frame params bit 0x02 ("models changed", NatNet 2.6+) → re-request model definitions.
//!
//! # Real-time contract
//! Handling a frame datagram validates it with the non-allocating [`FrameView`] parser and
//! returns the borrowed view; no allocation, no lock. Allocation happens only for control
//! traffic (server info, model definitions: set-up).

use std::collections::VecDeque;
use std::net::{IpAddr, Ipv4Addr, SocketAddr, SocketAddrV4};
use std::time::{Duration, Instant};

use crate::wire::natnet::{
    emit_keep_alive, emit_request_modeldef, Connect, Description, Error as WireError, FrameOfData,
    FrameView, Header, MessageId, ModelDefRepr, ServerInfo, ServerInfoView, Version,
};

/// How frames reach us.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transport {
    /// Frames to a multicast group on the data port (Motive's default).
    Multicast { group: Ipv4Addr, data_port: u16 },
    /// Frames sent to this client only; keep-alives required.
    Unicast,
}

/// Client settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClientConfig {
    /// The server's command address (`ip:1510`).
    pub server: SocketAddrV4,
    pub transport: Transport,
    /// Resend `NAT_CONNECT` this often until the server answers.
    pub connect_retry: Duration,
    /// Resend `NAT_REQUEST_MODELDEF` this often until a model definition arrives.
    pub modeldef_retry: Duration,
    /// Unicast keep-alive period (≤ 1 s).
    pub keepalive_interval: Duration,
    /// Silence after which the server is considered gone.
    pub silence_timeout: Duration,
    /// Unicast: frames absent this long while connected → connect again (a restarted server
    /// streams only to clients that connected to it).
    pub resubscribe_after: Duration,
    /// A frame number this many frames below the last one means the server restarted (smaller
    /// steps back are UDP reordering and are counted, not acted on).
    pub restart_jump: u32,
    /// Version to decode with before/without a server info (e.g. a 2.x server whose server info
    /// was lost); `None` = drop frames until the server info arrives.
    pub fallback_version: Option<Version>,
}

impl ClientConfig {
    /// Defaults: connect retry 1 s, model-def retry 1 s, keep-alive 1 s, silence 3 s, unicast
    /// re-subscribe after 250 ms without frames, restart on a jump back of more than 120 frames
    /// (1 s at Motive's default 120 Hz).
    pub fn new(server: SocketAddrV4, transport: Transport) -> Self {
        ClientConfig {
            server,
            transport,
            connect_retry: Duration::from_secs(1),
            modeldef_retry: Duration::from_secs(1),
            keepalive_interval: Duration::from_secs(1),
            silence_timeout: Duration::from_secs(3),
            resubscribe_after: Duration::from_millis(250),
            restart_jump: 120,
            fallback_version: None,
        }
    }
}

/// Why the connection was considered lost.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DisconnectReason {
    /// Nothing from the server for the silence timeout.
    Timeout,
    /// Frame numbers jumped back.
    FrameNumberJumpedBack { last: i32, now: i32 },
    /// A server info with a different version, data port or group.
    ServerInfoChanged,
}

/// What happened, for logs, statistics and the pipeline's control channel.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// The server answered the connect (or announced itself again with new settings).
    ServerInfo {
        info: ServerInfo,
        version: Version,
        /// Data port and group in effect (from the 3.0+ extension, else the configuration).
        data_port: u16,
        multicast_group: Option<Ipv4Addr>,
    },
    /// New model definitions (see [`Client::model_defs`]); `generation` counts changes.
    ModelDef { generation: u64 },
    /// The connection was lost.
    Disconnected(DisconnectReason),
    /// A connect attempt went out (1 = first after a loss).
    Reconnecting { attempt: u32 },
    /// A datagram from the server could not be decoded (counted; the stream continues).
    Malformed { id: u16, error: WireError },
}

/// What [`Client::handle_datagram`] made of one datagram.
// The frame view is the big variant and the common one; boxing it would allocate per frame.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy)]
pub enum Datagram<'a> {
    /// A validated frame of data, borrowed from the datagram.
    Frame(FrameView<'a>),
    /// Control traffic (server info, model definitions, responses), consumed (see the events);
    /// the datagram is still the caller's to pass on.
    Control,
    /// Not for us or not usable (other source, unknown id, undecodable, frame before any
    /// version): counted, and why is returned so the caller can count it too.
    Ignored(Ignored),
}

/// Why [`Client::handle_datagram`] ignored a datagram.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ignored {
    /// From an address other than the server's ([`ClientStats::foreign`]).
    Foreign,
    /// A frame before any version was known ([`ClientStats::frames_without_version`]).
    NoVersion,
    /// Not decodable ([`ClientStats::malformed`]): the message id from the header and the
    /// codec's error.
    Malformed {
        /// The header's message id (`u16::MAX` when the datagram is too short for one).
        id: u16,
        /// What the codec found.
        error: WireError,
    },
}

/// Counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ClientStats {
    pub frames: u64,
    pub malformed: u64,
    /// Datagrams from addresses other than the server.
    pub foreign: u64,
    /// Frames dropped because no version was known yet.
    pub frames_without_version: u64,
    /// Frames whose number went back a little (UDP reordering).
    pub reordered: u64,
    pub connects_sent: u64,
    pub keepalives_sent: u64,
    pub modeldef_requests_sent: u64,
    pub reconnects: u64,
    /// Unicast connects re-sent because frames stopped ([`ClientConfig::resubscribe_after`]).
    pub resubscribes: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// Waiting for the server info; `attempt` connects sent since the last loss.
    Connecting { attempt: u32, next: Instant },
    /// Server info known.
    Connected,
}

/// Marker labels from the model definitions (set-up data; rebuilt at each new generation).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ModelLabels {
    /// `(marker-set name, member marker names)` in wire order.
    pub marker_sets: Vec<(String, Vec<String>)>,
    /// `(rigid body id, name)`.
    pub rigid_bodies: Vec<(i32, String)>,
    /// `(skeleton id, name)`.
    pub skeletons: Vec<(i32, String)>,
}

impl ModelLabels {
    /// Extracts the labels of a model definition.
    pub fn from_model_def(defs: &ModelDefRepr) -> Self {
        let mut labels = ModelLabels::default();
        for d in &defs.descriptions {
            match d {
                Description::MarkerSet(m) => labels.marker_sets.push((
                    m.name.to_string(),
                    m.marker_names.iter().map(|n| n.to_string()).collect(),
                )),
                Description::RigidBody(rb) => {
                    labels.rigid_bodies.push((rb.id, rb.name.to_string()))
                }
                Description::Skeleton(s) => labels.skeletons.push((s.id, s.name.to_string())),
                _ => {}
            }
        }
        labels
    }

    /// Marker names of the marker set called `name`.
    pub fn marker_set(&self, name: &str) -> Option<&[String]> {
        self.marker_sets
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, m)| m.as_slice())
    }

    /// Name of the model (rigid body or skeleton) with this id (the high 16 bits of a
    /// labeled marker id, NatNet 2.3+).
    pub fn model_name(&self, id: i32) -> Option<&str> {
        self.rigid_bodies
            .iter()
            .chain(&self.skeletons)
            .find(|(i, _)| *i == id)
            .map(|(_, n)| n.as_str())
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Pending {
    Connect,
    RequestModelDef,
    KeepAlive,
}

/// The NatNet client state machine. See the module documentation.
#[derive(Debug)]
pub struct Client {
    config: ClientConfig,
    phase: Phase,
    version: Option<Version>,
    server_info: Option<ServerInfo>,
    data_port: u16,
    multicast_group: Option<Ipv4Addr>,
    model_defs: Option<ModelDefRepr>,
    labels: ModelLabels,
    generation: u64,
    /// When to resend the model-definition request; `None` = not waiting for one.
    modeldef_due: Option<Instant>,
    next_keepalive: Option<Instant>,
    /// Unicast: when to connect again if no frame arrives before.
    next_resubscribe: Option<Instant>,
    last_heard: Option<Instant>,
    last_frame: Option<i32>,
    pending: VecDeque<Pending>,
    events: VecDeque<Event>,
    stats: ClientStats,
}

impl Client {
    /// A client that will start connecting at `now`.
    pub fn new(config: ClientConfig, now: Instant) -> Self {
        let (data_port, group) = match config.transport {
            Transport::Multicast { group, data_port } => (data_port, Some(group)),
            Transport::Unicast => (0, None),
        };
        let mut c = Client {
            config,
            phase: Phase::Connecting {
                attempt: 0,
                next: now,
            },
            version: config.fallback_version,
            server_info: None,
            data_port,
            multicast_group: group,
            model_defs: None,
            labels: ModelLabels::default(),
            generation: 0,
            modeldef_due: None,
            next_keepalive: None,
            next_resubscribe: None,
            last_heard: None,
            last_frame: None,
            pending: VecDeque::with_capacity(4),
            events: VecDeque::with_capacity(8),
            stats: ClientStats::default(),
        };
        c.handle_timeout(now);
        c
    }

    pub fn config(&self) -> &ClientConfig {
        &self.config
    }

    /// The bitstream version frames are decoded with.
    pub fn version(&self) -> Option<Version> {
        self.version
    }

    /// True once a server info has been received (and not lost since).
    pub fn is_connected(&self) -> bool {
        self.phase == Phase::Connected
    }

    pub fn server_info(&self) -> Option<&ServerInfo> {
        self.server_info.as_ref()
    }

    /// The data port and multicast group in effect (the server's, if it said; else configured).
    pub fn data_endpoint(&self) -> (u16, Option<Ipv4Addr>) {
        (self.data_port, self.multicast_group)
    }

    /// The current model definitions.
    pub fn model_defs(&self) -> Option<&ModelDefRepr> {
        self.model_defs.as_ref()
    }

    /// Labels of the current model definitions.
    pub fn labels(&self) -> &ModelLabels {
        &self.labels
    }

    /// Incremented each time the model definitions change (0 = none yet).
    pub fn model_generation(&self) -> u64 {
        self.generation
    }

    pub fn stats(&self) -> ClientStats {
        self.stats
    }

    /// Next event, if any.
    pub fn poll_event(&mut self) -> Option<Event> {
        self.events.pop_front()
    }

    /// The earliest instant at which [`Client::handle_timeout`] has something to do.
    pub fn poll_timeout(&self) -> Option<Instant> {
        let connect = match self.phase {
            Phase::Connecting { next, .. } => Some(next),
            Phase::Connected => None,
        };
        let silence = self.last_heard.map(|t| t + self.config.silence_timeout);
        [
            connect,
            self.modeldef_due,
            self.next_keepalive,
            self.next_resubscribe,
            silence,
        ]
        .into_iter()
        .flatten()
        .min()
    }

    /// Runs the timers: connect retries, model-definition retries, keep-alives, silence.
    pub fn handle_timeout(&mut self, now: Instant) {
        if let Some(heard) = self.last_heard {
            if now >= heard + self.config.silence_timeout {
                self.lose(now, DisconnectReason::Timeout);
            }
        }
        if let Phase::Connecting { attempt, next } = self.phase {
            if now >= next {
                let attempt = attempt + 1;
                self.phase = Phase::Connecting {
                    attempt,
                    next: now + self.config.connect_retry,
                };
                self.queue(Pending::Connect);
                if self.stats.reconnects > 0 {
                    self.events.push_back(Event::Reconnecting { attempt });
                }
            }
        }
        if let Some(due) = self.modeldef_due {
            if now >= due {
                self.queue(Pending::RequestModelDef);
                self.modeldef_due = Some(now + self.config.modeldef_retry);
            }
        }
        if let Some(due) = self.next_keepalive {
            if now >= due {
                self.queue(Pending::KeepAlive);
                self.next_keepalive = Some(now + self.config.keepalive_interval);
            }
        }
        if let Some(due) = self.next_resubscribe {
            if now >= due {
                // While connecting the connect retries do this; the next frame re-arms it.
                self.next_resubscribe = None;
                if self.phase == Phase::Connected {
                    self.queue(Pending::Connect);
                    self.stats.resubscribes += 1;
                    self.next_resubscribe = Some(now + self.config.connect_retry);
                }
            }
        }
    }

    fn queue(&mut self, p: Pending) {
        if !self.pending.contains(&p) {
            self.pending.push_back(p);
        }
    }

    fn lose(&mut self, now: Instant, reason: DisconnectReason) {
        self.events.push_back(Event::Disconnected(reason));
        self.stats.reconnects += 1;
        self.phase = Phase::Connecting {
            attempt: 0,
            next: now,
        };
        self.last_heard = None;
        self.last_frame = None;
        self.modeldef_due = None;
        self.next_keepalive = None;
        self.next_resubscribe = None;
        self.pending.retain(|p| *p == Pending::Connect);
        // The version stays: a restarted Motive almost always speaks the same one, and frames
        // arriving before the new server info are then still decodable.
    }

    /// Writes the next datagram to send into `buf` and returns (destination, length).
    pub fn poll_transmit(&mut self, now: Instant, buf: &mut [u8]) -> Option<(SocketAddrV4, usize)> {
        let _ = now;
        while let Some(p) = self.pending.pop_front() {
            let written = match p {
                Pending::Connect => {
                    self.stats.connects_sent += 1;
                    // The 4.x-compatible connect (protocol §3.2): older servers ignore the tail.
                    Connect::v4(None, false).emit(buf)
                }
                Pending::RequestModelDef => {
                    self.stats.modeldef_requests_sent += 1;
                    emit_request_modeldef(buf)
                }
                Pending::KeepAlive => {
                    self.stats.keepalives_sent += 1;
                    emit_keep_alive(buf)
                }
            };
            match written {
                Ok(len) => return Some((self.config.server, len)),
                Err(e) => tracing::error!("transmit buffer too small for a NatNet request: {e}"),
            }
        }
        None
    }

    /// Feeds one received datagram. Frames come back as a borrowed, validated view.
    pub fn handle_datagram<'a>(
        &mut self,
        now: Instant,
        from: SocketAddr,
        bytes: &'a [u8],
    ) -> Datagram<'a> {
        if from.ip() != IpAddr::V4(*self.config.server.ip()) {
            self.stats.foreign += 1;
            return Datagram::Ignored(Ignored::Foreign);
        }
        let Some(raw_id) = Header::peek_id(bytes) else {
            self.stats.malformed += 1;
            return Datagram::Ignored(Ignored::Malformed {
                id: u16::MAX,
                error: WireError::Truncated {
                    section: crate::wire::natnet::Section::Header,
                    at: 0,
                    need: 4,
                },
            });
        };
        self.last_heard = Some(now);
        match MessageId::from_u16(raw_id) {
            Ok(MessageId::FrameOfData) => self.frame(now, raw_id, bytes),
            Ok(MessageId::ServerInfo) => {
                match ServerInfoView::parse(bytes) {
                    Ok(view) => self.on_server_info(now, view.to_repr()),
                    Err(error) => self.malformed(raw_id, error),
                }
                Datagram::Control
            }
            Ok(MessageId::ModelDef) => {
                match self.version {
                    Some(v) => match ModelDefRepr::parse(bytes, v) {
                        Ok(defs) => self.model_def(defs),
                        Err(error) => self.malformed(raw_id, error),
                    },
                    None => self.stats.frames_without_version += 1,
                }
                Datagram::Control
            }
            Ok(_) => Datagram::Control,
            Err(error) => {
                self.malformed(raw_id, error);
                Datagram::Ignored(Ignored::Malformed { id: raw_id, error })
            }
        }
    }

    fn malformed(&mut self, id: u16, error: WireError) {
        self.stats.malformed += 1;
        self.events.push_back(Event::Malformed { id, error });
    }

    fn frame<'a>(&mut self, now: Instant, raw_id: u16, bytes: &'a [u8]) -> Datagram<'a> {
        let Some(version) = self.version else {
            self.stats.frames_without_version += 1;
            return Datagram::Ignored(Ignored::NoVersion);
        };
        let frame = match FrameOfData::parse(bytes, version) {
            Ok(f) => f,
            Err(error) => {
                self.malformed(raw_id, error);
                return Datagram::Ignored(Ignored::Malformed { id: raw_id, error });
            }
        };
        let number = frame.frame_number();
        if let Some(last) = self.last_frame {
            let back = i64::from(last) - i64::from(number);
            if back > i64::from(self.config.restart_jump) {
                self.lose(
                    now,
                    DisconnectReason::FrameNumberJumpedBack { last, now: number },
                );
                // The frame itself is valid data from the (restarted) server: deliver it.
                self.last_heard = Some(now);
                self.last_frame = Some(number);
                self.stats.frames += 1;
                self.arm_resubscribe(now);
                return Datagram::Frame(frame);
            }
            if back > 0 {
                self.stats.reordered += 1;
            }
        }
        if frame.suffix().models_changed() && self.modeldef_due.is_none() {
            self.queue(Pending::RequestModelDef);
            self.modeldef_due = Some(now + self.config.modeldef_retry);
        }
        self.last_frame = Some(self.last_frame.map_or(number, |l| l.max(number)));
        self.stats.frames += 1;
        self.arm_resubscribe(now);
        Datagram::Frame(frame)
    }

    /// Unicast: a frame arrived; connect again if the next one is [`ClientConfig::resubscribe_after`]
    /// away.
    fn arm_resubscribe(&mut self, now: Instant) {
        if self.config.transport == Transport::Unicast {
            self.next_resubscribe = Some(now + self.config.resubscribe_after);
        }
    }

    fn on_server_info(&mut self, now: Instant, info: ServerInfo) {
        let version = info.bitstream_version();
        let (data_port, group) = match (info.ext, self.config.transport) {
            (Some(ext), Transport::Multicast { .. }) if ext.is_multicast => {
                (ext.data_port, Some(Ipv4Addr::from(ext.multicast_group)))
            }
            (Some(ext), _) => (ext.data_port, self.multicast_group),
            (None, Transport::Multicast { group, data_port }) => (data_port, Some(group)),
            (None, Transport::Unicast) => (self.data_port, None),
        };
        let connecting = matches!(self.phase, Phase::Connecting { .. });
        let changed = self.server_info.as_ref().is_some_and(|old| {
            old.bitstream_version() != version
                || old.ext.map(|e| (e.data_port, e.multicast_group))
                    != info.ext.map(|e| (e.data_port, e.multicast_group))
        });
        // NatNet 2.x servers also push a "NatNetLib" ping response on the multicast data stream
        // (protocol §1.1): when it repeats what we know, it is not news.
        if !connecting && !changed {
            return;
        }
        if changed && !connecting {
            self.lose(now, DisconnectReason::ServerInfoChanged);
            self.last_heard = Some(now);
        }
        self.phase = Phase::Connected;
        self.version = Some(version);
        self.data_port = data_port;
        self.multicast_group = group;
        self.server_info = Some(info.clone());
        self.pending.retain(|p| *p != Pending::Connect);
        self.queue(Pending::RequestModelDef);
        self.modeldef_due = Some(now + self.config.modeldef_retry);
        if self.config.transport == Transport::Unicast {
            self.next_keepalive = Some(now + self.config.keepalive_interval);
        }
        self.events.push_back(Event::ServerInfo {
            info,
            version,
            data_port,
            multicast_group: group,
        });
    }

    fn model_def(&mut self, defs: ModelDefRepr) {
        self.modeldef_due = None;
        self.pending.retain(|p| *p != Pending::RequestModelDef);
        if self.model_defs.as_ref() == Some(&defs) {
            return;
        }
        self.labels = ModelLabels::from_model_def(&defs);
        self.model_defs = Some(defs);
        self.generation += 1;
        self.events.push_back(Event::ModelDef {
            generation: self.generation,
        });
    }
}
