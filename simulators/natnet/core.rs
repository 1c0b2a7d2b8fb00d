//! The sans-IO NatNet server: a state machine that takes datagrams and the time as arguments
//! and writes its answers and frames into caller buffers (quinn-proto style, like the client in
//! `natnet_client`). No socket, no clock, no thread: whole sessions run in memory in tests.
//!
//! # What it answers (protocol §3; "2.x" = servers with a NatNet version below 3.0)
//! | from the client | answer |
//! |---|---|
//! | `NAT_CONNECT` (any payload shape of §3.2) | `NAT_SERVERINFO`: 264 bytes for 2.x, 279 (clock frequency, data port, multicast flag and group) for 3.0+; the sender becomes a tracked client |
//! | `NAT_DISCOVERY` (3.0+) | `NAT_SERVERINFO` (the sender is not tracked) |
//! | `NAT_REQUEST_MODELDEF` | `NAT_MODELDEF`: marker set `Face` (one marker per rig feature point, named by the rig's label map), optional rigid body `Head`, and the `all` marker set Motive appends |
//! | `NAT_REQUEST_FRAMEOFDATA` | the current frame |
//! | `NAT_KEEPALIVE` | nothing; refreshes a tracked client |
//! | `NAT_DISCONNECT` | nothing; forgets the client |
//! | `NAT_ECHOREQUEST` (3.0+) | `NAT_ECHORESPONSE` with the receive time in server ticks |
//! | `NAT_REQUEST` `FrameRate` / `UnitsToMillimeters` | `f32` rate / 1000.0 |
//! | `NAT_REQUEST` `AnalogSamplesPerMocapFrame` / `CurrentMode` | `i32` 0 (no analog data / live mode) |
//! | `NAT_REQUEST` `Bitstream` (4.x) | the string `Bitstream,M.m`; `Bitstream,M.m` answers `i32` 0 if that is the streamed version, else 1 (switching is not simulated) |
//! | any other `NAT_REQUEST` | `NAT_UNRECOGNIZED_REQUEST` carrying the server's `sSender`, as Motive does (CAP `…-unrecognized-request.bin`) |
//! | anything else, or a 3.0+ message to a 2.x server, or a malformed datagram | nothing; counted in [`ServerStats`] |
//!
//! Any datagram from a tracked client refreshes it; a client not heard from for
//! [`ServerConfig::keepalive_timeout`] is dropped by [`ServerCore::handle_timeout`] (Motive drops
//! silent unicast clients, RN 2.10.0, so NatNet clients send keep-alives at ≤ 1–2 s).
//!
//! # Frames
//! [`ServerCore::prepare_frame`] fills a preallocated [`FrameRepr`] from the [`Performance`]
//! and [`ServerCore::emit_frame`] stamps the transmit time and encodes it with the wire layer's
//! `emit` into the caller's buffer. Content per frame (section names of protocol §4):
//! * frame number = frame index (as `i32`, wrapping after 2³¹ frames);
//! * marker sets `Face` and `all` (same markers, rig order); an occluded marker's slot is
//!   `(0, 0, 0)` — a marker-set position list has one slot per member, so it cannot be left out;
//! * rigid body `Head` (optional): the true head pose (`position` = mesh origin in mocap space,
//!   quaternion x,y,z,w), mean error of its visible markers, tracking-valid when ≥ 3 of its
//!   markers are seen; before 3.0 its marker block carries the stable markers;
//! * labeled markers: id `FACE_MODEL_ID << 16 | (i + 1)` (1-based member index, §4.6), size
//!   [`MARKER_SIZE_M`], params `POINT_CLOUD_SOLVED | HAS_MODEL` (= 10, as Motive 2.1 streams
//!   asset markers), residual σ or 0.2 mm. Occluded markers are **omitted** (default,
//!   [`OcclusionStyle::Omit`]) or kept at their true position flagged `OCCLUDED | MODEL_SOLVED |
//!   HAS_MODEL` ([`OcclusionStyle::Flag`], Motive's "solver replaces occlusion");
//! * timestamp = frame index / rate (seconds), timecode 0, params 0;
//! * 3.0+ tick stamps in **nanoseconds since the UNIX epoch** ([`TICKS_PER_SECOND`] = 10⁹,
//!   announced as `HighResClockFrequency`): camera mid-exposure = the frame's scheduled time,
//!   camera data received = when sampling began, transmit = just before encoding (the driver
//!   reads the wall clock for each). Any process on the same machine can compare them with its
//!   own `SystemTime` to measure latency (docs/simulator.md).
//!
//! # Real-time contract
//! `prepare_frame` and `emit_frame` allocate nothing (the frame's vectors keep their capacity),
//! take no lock and make no system call (pinned by `tests/sim_noalloc.rs`). Commands may
//! allocate (parsing a request into owned form is set-up-class traffic).

use std::net::{Ipv4Addr, SocketAddr};
use std::time::{Duration, Instant};

use super::super::performance::{MarkerSample, Performance};
use crate::wire::natnet::{
    marker_flags, Description, EchoResponse, Error as WireError, FrameRepr, FrameSuffix,
    LabeledMarker, MarkerSet, MarkerSetDesc, ModelDefRepr, Name, Packet, Response, RigidBody,
    RigidBodyDesc, RigidBodyDescMarker, RigidBodyMarker, Sender, ServerExt, ServerInfo,
    UnrecognizedRequest, Version,
};

/// Ticks per second of the simulator's clock: nanoseconds of `SystemTime` since the UNIX epoch.
pub const TICKS_PER_SECOND: u64 = 1_000_000_000;
/// Model id of the face marker set: the high half of its labeled marker ids.
pub const FACE_MODEL_ID: u16 = 2;
/// Streaming id of the optional `Head` rigid body.
pub const HEAD_RIGID_BODY_ID: i32 = 1;
/// Name of the face marker set.
pub const FACE_MARKER_SET: &str = "Face";
/// Name of the head rigid body.
pub const HEAD_RIGID_BODY: &str = "Head";
/// Reported marker diameter, metres (small facial markers).
pub const MARKER_SIZE_M: f32 = 0.004;

/// How occluded markers appear in the labeled-marker list.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OcclusionStyle {
    /// Left out of the list (Motive's default).
    #[default]
    Omit,
    /// Kept at the true position with `OCCLUDED | MODEL_SOLVED | HAS_MODEL` flags (Motive's
    /// "solver replaces occlusion").
    Flag,
}

/// Protocol settings of the server core.
#[derive(Debug, Clone, PartialEq)]
pub struct ServerConfig {
    /// NatNet bitstream version announced and streamed (2.5 – 4.x).
    pub version: Version,
    /// Application name in `NAT_SERVERINFO` (Motive sends "Motive").
    pub app_name: String,
    /// Application version in `NAT_SERVERINFO`.
    pub app_version: [u8; 4],
    /// Data port announced (3.0+ server info).
    pub data_port: u16,
    /// Multicast group announced (3.0+ server info).
    pub multicast_group: Ipv4Addr,
    /// Whether frames are multicast (announced in 3.0+ server info).
    pub multicast: bool,
    /// Drop a tracked client not heard from for this long.
    pub keepalive_timeout: Duration,
    /// Most tracked clients; further connects are answered but not tracked (counted).
    pub max_clients: usize,
    /// Describe and stream the `Head` rigid body.
    pub head_rigid_body: bool,
    /// How occluded markers appear in the labeled-marker list.
    pub occlusion_style: OcclusionStyle,
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            version: Version::new(3, 0),
            app_name: "facebridge-sim".into(),
            app_version: [0, 1, 0, 0],
            data_port: 1511,
            multicast_group: Ipv4Addr::new(239, 255, 42, 99),
            multicast: true,
            keepalive_timeout: Duration::from_secs(3),
            max_clients: 32,
            head_rigid_body: true,
            occlusion_style: OcclusionStyle::Omit,
        }
    }
}

/// A moment, on both clocks the server needs: monotonic for timers, wall ticks for the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stamp {
    /// Monotonic time (keep-alive timers).
    pub instant: Instant,
    /// Wall-clock ticks ([`TICKS_PER_SECOND`] per second since the UNIX epoch).
    pub ticks: u64,
}

impl Stamp {
    /// Now, on both clocks.
    pub fn now() -> Self {
        Stamp {
            instant: Instant::now(),
            ticks: wall_ticks(),
        }
    }
}

/// Nanoseconds of `SystemTime` since the UNIX epoch (0 if the clock is before 1970).
pub fn wall_ticks() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// A client that connected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrackedClient {
    /// Its command socket's address (unicast frames go here).
    pub addr: SocketAddr,
    /// When it was last heard from.
    pub last_heard: Instant,
}

/// Counters of the command channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ServerStats {
    /// `NAT_CONNECT`s answered.
    pub connects: u64,
    /// `NAT_DISCOVERY`s answered.
    pub discoveries: u64,
    /// Model definitions sent.
    pub model_defs: u64,
    /// Keep-alives received.
    pub keepalives: u64,
    /// Echo responses sent.
    pub echoes: u64,
    /// `NAT_REQUEST`s answered with a value or string.
    pub requests: u64,
    /// `NAT_REQUEST`s answered with `NAT_UNRECOGNIZED_REQUEST`.
    pub unrecognized_requests: u64,
    /// Datagrams that failed to parse.
    pub malformed: u64,
    /// Valid messages a server does not answer (or not in this version).
    pub ignored: u64,
    /// Clients dropped after the keep-alive timeout.
    pub clients_timed_out: u64,
    /// Clients that said `NAT_DISCONNECT`.
    pub clients_disconnected: u64,
    /// Connects not tracked because [`ServerConfig::max_clients`] were tracked.
    pub clients_refused: u64,
    /// Replies that did not fit the caller's buffer.
    pub reply_too_large: u64,
}

/// The sans-IO NatNet server. See the module documentation.
#[derive(Debug)]
pub struct ServerCore {
    config: ServerConfig,
    performance: Performance,
    server_info: Vec<u8>,
    model_def: Vec<u8>,
    unrecognized: Vec<u8>,
    clients: Vec<TrackedClient>,
    samples: Vec<MarkerSample>,
    frame: FrameRepr,
    stable: Vec<usize>,
    current: u64,
    stats: ServerStats,
    last_error: Option<WireError>,
}

impl ServerCore {
    /// A server streaming `performance` with `config`. Builds the server-info, model-definition
    /// and unrecognized-request answers once and preallocates the frame.
    pub fn new(config: ServerConfig, performance: Performance) -> Result<Self, WireError> {
        config.version.check_supported()?;
        let v = config.version;
        let info = ServerInfo {
            sender: Sender {
                name: Name::from(config.app_name.as_str()),
                app_version: config.app_version,
                natnet_version: v.to_bytes(),
            },
            ext: (v >= Version::new(3, 0)).then_some(ServerExt {
                high_res_clock_frequency: TICKS_PER_SECOND,
                data_port: config.data_port,
                is_multicast: config.multicast,
                multicast_group: config.multicast_group.octets(),
            }),
        };
        let server_info = emit_owned(info.buffer_len(), |b| info.emit(b))?;
        // Motive answers an unknown request with id 100 carrying an `sSender` (§2 table).
        let sender_only = ServerInfo {
            sender: info.sender.clone(),
            ext: None,
        };
        let sender_bytes = emit_owned(sender_only.buffer_len(), |b| sender_only.emit(b))?;
        let unrec = UnrecognizedRequest {
            payload: sender_bytes[4..].to_vec(),
        };
        let unrecognized = emit_owned(unrec.buffer_len(), |b| unrec.emit(b))?;

        let n = performance.marker_count();
        let labels: Vec<Name> = performance
            .marker_labels()
            .iter()
            .map(|l| Name::from(l.as_str()))
            .collect();
        // The rig's stable markers (ICT: forehead, temples, nose) carry the head rigid body; fall back
        // to all markers if the rig marks none.
        let stable: Vec<usize> = if performance.stable_markers().is_empty() {
            (0..n).collect()
        } else {
            performance.stable_markers().to_vec()
        };
        let mut descriptions = Vec::new();
        if config.head_rigid_body {
            descriptions.push(Description::RigidBody(RigidBodyDesc {
                name: Name::from(HEAD_RIGID_BODY),
                id: HEAD_RIGID_BODY_ID,
                parent_id: -1,
                offset: [0.0; 3],
                rotation_offset: v.has_rotation_offset().then_some([0.0, 0.0, 0.0, 1.0]),
                markers: if v.has_description_markers() {
                    stable
                        .iter()
                        .map(|&i| RigidBodyDescMarker {
                            position: performance.neutral_markers()[i].to_array(),
                            required_label: 0,
                            name: v.has_description_marker_names().then(|| labels[i].clone()),
                        })
                        .collect()
                } else {
                    Vec::new()
                },
            }));
        }
        descriptions.push(Description::MarkerSet(MarkerSetDesc {
            name: Name::from(FACE_MARKER_SET),
            marker_names: labels.clone(),
        }));
        // Motive appends "all", the concatenation of every marker set (§4.2).
        descriptions.push(Description::MarkerSet(MarkerSetDesc {
            name: Name::from("all"),
            marker_names: labels,
        }));
        let defs = ModelDefRepr {
            version: v,
            descriptions,
        };
        let model_def = emit_owned(defs.buffer_len(), |b| defs.emit(b))?;

        let frame = FrameRepr {
            version: v,
            frame_number: 0,
            marker_sets: vec![
                MarkerSet {
                    name: Name::from(FACE_MARKER_SET),
                    markers: vec![[0.0; 3]; n],
                },
                MarkerSet {
                    name: Name::from("all"),
                    markers: vec![[0.0; 3]; n],
                },
            ],
            legacy_markers: Vec::new(),
            rigid_bodies: if config.head_rigid_body {
                vec![RigidBody {
                    id: HEAD_RIGID_BODY_ID,
                    position: [0.0; 3],
                    orientation: [0.0, 0.0, 0.0, 1.0],
                    markers: Vec::with_capacity(stable.len()),
                    mean_error: 0.0,
                    params: Some(0),
                }]
            } else {
                Vec::new()
            },
            skeletons: Vec::new(),
            assets: Vec::new(),
            labeled_markers: Vec::with_capacity(n),
            force_plates: Vec::new(),
            devices: Vec::new(),
            suffix: FrameSuffix::default(),
        };
        Ok(ServerCore {
            clients: Vec::with_capacity(config.max_clients),
            samples: vec![MarkerSample::default(); n],
            config,
            performance,
            server_info,
            model_def,
            unrecognized,
            frame,
            stable,
            current: 0,
            stats: ServerStats::default(),
            last_error: None,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ServerConfig {
        &self.config
    }

    /// The performance being streamed (ground truth for tests).
    pub fn performance(&self) -> &Performance {
        &self.performance
    }

    /// Counters.
    pub fn stats(&self) -> ServerStats {
        self.stats
    }

    /// The last parse error of a received datagram.
    pub fn last_error(&self) -> Option<WireError> {
        self.last_error
    }

    /// Clients that connected and have not timed out or disconnected.
    pub fn clients(&self) -> &[TrackedClient] {
        &self.clients
    }

    /// The encoded `NAT_SERVERINFO`.
    pub fn server_info_bytes(&self) -> &[u8] {
        &self.server_info
    }

    /// The encoded `NAT_MODELDEF`.
    pub fn model_def_bytes(&self) -> &[u8] {
        &self.model_def
    }

    /// The frame most recently prepared (what `NAT_REQUEST_FRAMEOFDATA` is answered with).
    pub fn current_frame_index(&self) -> u64 {
        self.current
    }

    /// Handles one datagram from `from` received at `now`. Returns the length of the reply it
    /// wrote into `out` (to be sent back to `from`), if any.
    pub fn handle_datagram(
        &mut self,
        now: Stamp,
        from: SocketAddr,
        bytes: &[u8],
        out: &mut [u8],
    ) -> Option<usize> {
        let packet = match Packet::parse(bytes, self.config.version) {
            Ok(p) => p,
            Err(e) => {
                self.stats.malformed += 1;
                self.last_error = Some(e);
                return None;
            }
        };
        let v3 = self.config.version >= Version::new(3, 0);
        if let Some(c) = self.clients.iter_mut().find(|c| c.addr == from) {
            c.last_heard = now.instant;
        }
        match packet {
            Packet::Connect(_) => {
                self.stats.connects += 1;
                self.track(now.instant, from);
                copy_reply(&self.server_info, out, &mut self.stats)
            }
            Packet::Discovery(_) if v3 => {
                self.stats.discoveries += 1;
                copy_reply(&self.server_info, out, &mut self.stats)
            }
            Packet::RequestModelDef => {
                self.stats.model_defs += 1;
                copy_reply(&self.model_def, out, &mut self.stats)
            }
            Packet::RequestFrameOfData => {
                let index = self.current;
                self.prepare_frame(index, now.ticks, now.ticks);
                self.emit_reply(|s, b| s.emit_frame(now.ticks, b), out)
            }
            Packet::KeepAlive => {
                self.stats.keepalives += 1;
                None
            }
            Packet::Disconnect => {
                let before = self.clients.len();
                self.clients.retain(|c| c.addr != from);
                self.stats.clients_disconnected += (before - self.clients.len()) as u64;
                None
            }
            Packet::EchoRequest(e) if v3 => {
                self.stats.echoes += 1;
                let r = EchoResponse {
                    client_timestamp: e.client_timestamp,
                    server_ticks: now.ticks,
                };
                self.emit_reply(|_, b| r.emit(b), out)
            }
            Packet::Request(command) => self.request(command, out),
            _ => {
                self.stats.ignored += 1;
                None
            }
        }
    }

    fn track(&mut self, now: Instant, from: SocketAddr) {
        if self.clients.iter().any(|c| c.addr == from) {
            return;
        }
        if self.clients.len() >= self.config.max_clients {
            self.stats.clients_refused += 1;
            return;
        }
        self.clients.push(TrackedClient {
            addr: from,
            last_heard: now,
        });
    }

    fn request(&mut self, command: &[u8], out: &mut [u8]) -> Option<usize> {
        let text = String::from_utf8_lossy(command);
        let mut parts = text.splitn(2, ',');
        let name = parts.next().unwrap_or("").trim();
        let arg = parts.next().map(str::trim);
        let v = self.config.version;
        let response = if name.eq_ignore_ascii_case("FrameRate") {
            Some(Response::f32(self.performance.config().rate_hz as f32))
        } else if name.eq_ignore_ascii_case("UnitsToMillimeters") {
            // Positions are metres: 1 unit = 1000 mm.
            Some(Response::f32(1000.0))
        } else if name.eq_ignore_ascii_case("AnalogSamplesPerMocapFrame")
            || name.eq_ignore_ascii_case("CurrentMode")
        {
            Some(Response::i32(0))
        } else if name.eq_ignore_ascii_case("Bitstream") && v.major >= 4 {
            match arg {
                None => Some(Response::Text(Name::from(
                    format!("Bitstream,{}.{}", v.major, v.minor).as_str(),
                ))),
                Some(a) => {
                    let same = a.parse::<Version>().is_ok_and(|asked| asked == v);
                    Some(Response::i32(if same { 0 } else { 1 }))
                }
            }
        } else {
            None
        };
        match response {
            Some(r) => {
                self.stats.requests += 1;
                self.emit_reply(|_, b| r.emit(b), out)
            }
            None => {
                self.stats.unrecognized_requests += 1;
                copy_reply(&self.unrecognized, out, &mut self.stats)
            }
        }
    }

    fn emit_reply(
        &mut self,
        f: impl FnOnce(&mut Self, &mut [u8]) -> Result<usize, WireError>,
        out: &mut [u8],
    ) -> Option<usize> {
        match f(self, out) {
            Ok(n) => Some(n),
            Err(e) => {
                self.stats.reply_too_large += 1;
                self.last_error = Some(e);
                None
            }
        }
    }

    /// Drops tracked clients not heard from for the keep-alive timeout; returns how many.
    pub fn handle_timeout(&mut self, now: Instant) -> usize {
        let timeout = self.config.keepalive_timeout;
        let before = self.clients.len();
        self.clients
            .retain(|c| now.saturating_duration_since(c.last_heard) < timeout);
        let dropped = before - self.clients.len();
        self.stats.clients_timed_out += dropped as u64;
        dropped
    }

    /// When the next client would time out.
    pub fn poll_timeout(&self) -> Option<Instant> {
        self.clients
            .iter()
            .map(|c| c.last_heard + self.config.keepalive_timeout)
            .min()
    }

    /// Fills the frame for `index` from the performance: `mid_exposure` is the frame's
    /// scheduled time and `data_received` when sampling began, both in wall ticks.
    /// Per frame: no allocation.
    pub fn prepare_frame(&mut self, index: u64, mid_exposure: u64, data_received: u64) {
        self.current = index;
        self.performance.sample_into(index, &mut self.samples);
        let rate = self.performance.config().rate_hz;
        let noise_m = self.performance.config().noise_mm * 1e-3;
        let residual = if noise_m > 0.0 { noise_m } else { 2e-4 };
        let f = &mut self.frame;
        f.frame_number = index as i32;
        for set in &mut f.marker_sets {
            for (slot, s) in set.markers.iter_mut().zip(&self.samples) {
                *slot = if s.occluded {
                    [0.0; 3]
                } else {
                    s.position.to_array()
                };
            }
        }
        f.labeled_markers.clear();
        for (i, s) in self.samples.iter().enumerate() {
            let id = u32::from(FACE_MODEL_ID) << 16 | (i as u32 + 1);
            let (position, params) = match (s.occluded, self.config.occlusion_style) {
                (false, _) => (
                    s.position,
                    marker_flags::POINT_CLOUD_SOLVED | marker_flags::HAS_MODEL,
                ),
                (true, OcclusionStyle::Omit) => continue,
                (true, OcclusionStyle::Flag) => (
                    s.truth,
                    marker_flags::OCCLUDED | marker_flags::MODEL_SOLVED | marker_flags::HAS_MODEL,
                ),
            };
            f.labeled_markers.push(LabeledMarker {
                id,
                position: position.to_array(),
                size: MARKER_SIZE_M,
                params: Some(params),
                residual: Some(residual),
            });
        }
        if let Some(rb) = f.rigid_bodies.first_mut() {
            let pose = self.performance.head_pose(index);
            rb.position = pose.translation.to_array();
            rb.orientation = pose.rotation.to_array();
            rb.markers.clear();
            let (mut seen, mut err) = (0u32, 0.0f32);
            for &i in &self.stable {
                let s = &self.samples[i];
                if s.occluded {
                    continue;
                }
                seen += 1;
                err += s.position.distance(s.truth);
                if f.version.has_rb_marker_block() {
                    rb.markers.push(RigidBodyMarker {
                        position: s.position.to_array(),
                        id: (u32::from(FACE_MODEL_ID) << 16 | (i as u32 + 1)) as i32,
                        size: MARKER_SIZE_M,
                    });
                }
            }
            rb.mean_error = if seen > 0 { err / seen as f32 } else { 0.0 };
            rb.params = Some(u16::from(seen >= 3));
        }
        f.suffix = FrameSuffix {
            latency: f.version.has_latency().then_some(0.0),
            timecode: 0,
            timecode_subframe: 0,
            timestamp: Some(index as f64 / rate),
            camera_mid_exposure: Some(mid_exposure),
            camera_data_received: Some(data_received),
            transmit: Some(data_received),
            precision_timestamp_secs: None,
            precision_timestamp_frac: None,
            params: Some(0),
        };
    }

    /// Stamps `transmit` (wall ticks, read just before this call) into the prepared frame and
    /// encodes it into `out`. Per frame: no allocation.
    pub fn emit_frame(&mut self, transmit: u64, out: &mut [u8]) -> Result<usize, WireError> {
        self.frame.suffix.transmit = Some(transmit);
        self.frame.emit(out)
    }

    /// The prepared frame, as it will be encoded.
    pub fn frame(&self) -> &FrameRepr {
        &self.frame
    }

    /// The samples of the prepared frame (observed and true positions, occlusion).
    pub fn samples(&self) -> &[MarkerSample] {
        &self.samples
    }
}

fn emit_owned(
    len: usize,
    emit: impl FnOnce(&mut [u8]) -> Result<usize, WireError>,
) -> Result<Vec<u8>, WireError> {
    let mut buf = vec![0u8; len];
    let n = emit(&mut buf)?;
    buf.truncate(n);
    Ok(buf)
}

fn copy_reply(bytes: &[u8], out: &mut [u8], stats: &mut ServerStats) -> Option<usize> {
    match out.get_mut(..bytes.len()) {
        Some(o) => {
            o.copy_from_slice(bytes);
            Some(bytes.len())
        }
        None => {
            stats.reply_too_large += 1;
            None
        }
    }
}
