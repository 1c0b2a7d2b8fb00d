//! `facebridge inspect`: decode and print NatNet packets from raw packet files, captures or a
//! live server.
//!
//! A user's first tool at a real rig: point it at what Wireshark or tcpdump recorded, at single
//! `.bin` datagrams, or at the live stream (`--listen`), and see what Motive sent. The bitstream
//! version that frames and model definitions need comes from `--natnet-version` or from a
//! server-info packet seen earlier in the same input (captures contain the handshake). A packet
//! that cannot be decoded is printed as an error with the packet and byte where decoding
//! stopped, and inspection goes on; the exit code is 1 if anything failed.
//!
//! `--json` prints one JSON object per packet; the schema is in `docs/inspect-json.md`.

use std::io::Write;
use std::net::{Ipv4Addr, SocketAddr};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Args;
use serde_json::{json, Value};

use super::connect::NatNetConnectArgs;
use super::{natnet_version_flag, CliError, Globals};
use crate::io::capture::{detect_format, read_raw, CaptureEvent, CaptureReader, FileFormat};
use crate::io::natnet::{DriverConfig, NatNetDriver};
use crate::io::udp::{DEFAULT_COMMAND_PORT, DEFAULT_DATA_PORT};
use crate::natnet_client::Event;
use crate::wire::natnet::{Description, Header, Message, MessageId, Version, NEWEST_KNOWN};

/// Raw flags of `facebridge inspect`.
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// Files to read: pcap or pcapng captures (recognised by their magic number) or raw packet
    /// files holding exactly one NatNet UDP payload each (anything else, typically `.bin`).
    /// Files are read in order; a server info in one is used for the ones after it.
    #[arg(
        value_name = "FILE",
        required_unless_present = "listen",
        conflicts_with = "listen"
    )]
    pub files: Vec<PathBuf>,

    /// NatNet bitstream version (MAJOR.MINOR, e.g. 3.0) to decode frames and model definitions
    /// with. Without it the version is learned from the first server-info packet in the input;
    /// frames before any server info are reported as errors.
    #[arg(long, value_name = "X.Y")]
    pub natnet_version: Option<String>,

    /// UDP ports that carry NatNet in captures (source or destination); datagrams on other
    /// ports are counted and skipped. Repeat or comma-separate. [default: 1510,1511]
    #[arg(long = "port", value_name = "PORT", value_delimiter = ',')]
    pub ports: Vec<u16>,

    /// Print one JSON object per packet instead of text (schema: docs/inspect-json.md).
    #[arg(long)]
    pub json: bool,

    /// Join a live NatNet server instead of reading files (stop with --count, --duration or Ctrl-C).
    #[arg(long)]
    pub listen: bool,

    /// With --listen: stop after this many frames.
    #[arg(long, value_name = "N", requires = "listen")]
    pub count: Option<u64>,

    /// With --listen: stop after this many seconds.
    #[arg(long, value_name = "S", requires = "listen")]
    pub duration: Option<f64>,

    /// How to join the server (shared with `facebridge record`); only with --listen.
    #[command(flatten, next_help_heading = "Live server (with --listen)")]
    pub connect: NatNetConnectArgs,
}

/// Where packets come from.
#[derive(Debug, Clone, PartialEq)]
pub enum InspectSource {
    Files(Vec<PathBuf>),
    Listen {
        driver: DriverConfig,
        count: Option<u64>,
        duration: Option<Duration>,
    },
}

/// Validated configuration of `facebridge inspect`.
#[derive(Debug, Clone, PartialEq)]
pub struct InspectConfig {
    pub source: InspectSource,
    pub version: Option<Version>,
    pub ports: Vec<u16>,
    pub json: bool,
}

impl InspectArgs {
    /// Checks the flags; every error names the flag and what was expected.
    pub fn into_config(self) -> Result<InspectConfig, CliError> {
        let version = natnet_version_flag(self.natnet_version.as_deref())?;
        let ports = if self.ports.is_empty() {
            vec![DEFAULT_COMMAND_PORT, DEFAULT_DATA_PORT]
        } else {
            self.ports
        };
        if ports.contains(&0) {
            return Err(CliError::usage(
                "--port: 0 is not a UDP port NatNet can use (expected 1..=65535)",
            ));
        }
        if !self.listen {
            let listen_only = [
                ("--count", self.count.is_some()),
                ("--duration", self.duration.is_some()),
            ];
            let flag = listen_only
                .iter()
                .find_map(|&(flag, set)| set.then_some(flag))
                .or_else(|| self.connect.given());
            if let Some(flag) = flag {
                return Err(CliError::usage(format!(
                    "{flag} only applies with --listen"
                )));
            }
        }
        let source = if self.listen {
            let driver = self.connect.driver(version)?;
            let duration = match self.duration {
                None => None,
                Some(s) if s.is_finite() && s > 0.0 => Some(Duration::from_secs_f64(s)),
                Some(s) => {
                    return Err(CliError::usage(format!(
                        "--duration {s}: expected a positive number of seconds"
                    )))
                }
            };
            InspectSource::Listen {
                driver,
                count: self.count,
                duration,
            }
        } else {
            InspectSource::Files(self.files)
        };
        Ok(InspectConfig {
            source,
            version,
            ports,
            json: self.json,
        })
    }
}

/// Where one packet came from (for the output).
struct Origin<'a> {
    source: &'a str,
    index: Option<usize>,
    timestamp: Option<f64>,
    src: Option<SocketAddr>,
    dst: Option<SocketAddr>,
}

/// Inspection state across all inputs.
struct Inspector<W: Write> {
    out: W,
    json: bool,
    verbose: bool,
    fixed_version: Option<Version>,
    learned_version: Option<Version>,
    ports: Vec<u16>,
    packets: u64,
    failed: u64,
    skipped: u64,
}

impl<W: Write> Inspector<W> {
    fn version(&self) -> Option<Version> {
        self.fixed_version.or(self.learned_version)
    }

    fn error(&mut self, origin: &Origin<'_>, message: &str) -> std::io::Result<()> {
        self.failed += 1;
        if self.json {
            let mut v = self.origin_json(origin);
            v["error"] = json!(message);
            writeln!(self.out, "{v}")
        } else {
            writeln!(self.out, "{} error: {message}", self.origin_text(origin))
        }
    }

    fn origin_text(&self, o: &Origin<'_>) -> String {
        let mut s = o.source.to_string();
        if let Some(i) = o.index {
            s.push_str(&format!(" #{i}"));
        }
        if let Some(t) = o.timestamp {
            s.push_str(&format!(" {t:.6}"));
        }
        if let (Some(a), Some(b)) = (o.src, o.dst) {
            s.push_str(&format!(" {a} -> {b}"));
        }
        s
    }

    fn origin_json(&self, o: &Origin<'_>) -> Value {
        json!({
            "source": o.source,
            "index": o.index,
            "timestamp": o.timestamp,
            "src": o.src.map(|a| a.to_string()),
            "dst": o.dst.map(|a| a.to_string()),
        })
    }

    /// Decodes and prints one NatNet datagram.
    fn packet(&mut self, origin: &Origin<'_>, bytes: &[u8]) -> std::io::Result<()> {
        self.packets += 1;
        let id = Header::peek_id(bytes);
        let needs_version = matches!(
            id.map(MessageId::from_u16),
            Some(Ok(MessageId::FrameOfData | MessageId::ModelDef))
        );
        let version = match (self.version(), needs_version) {
            (Some(v), _) => v,
            (None, false) => NEWEST_KNOWN,
            (None, true) => {
                return self.error(
                    origin,
                    &format!(
                        "{} bytes, message id {}: the NatNet version is unknown; pass --natnet-version X.Y or include a server-info packet earlier in the input",
                        bytes.len(),
                        id.unwrap_or(0)
                    ),
                )
            }
        };
        let message = match Message::parse(bytes, version) {
            Ok(m) => m,
            Err(e) => {
                return self.error(
                    origin,
                    &format!(
                        "{} bytes, message id {}, decoded as NatNet {version}: {e}",
                        bytes.len(),
                        id.map_or("?".to_string(), |i| i.to_string())
                    ),
                )
            }
        };
        if let Message::ServerInfo(info) = &message {
            let v = info.bitstream_version();
            if v.is_supported() && self.learned_version != Some(v) {
                if self.fixed_version.is_some_and(|f| f != v) {
                    tracing::warn!(
                        "server info says NatNet {v} but --natnet-version forces {}",
                        self.fixed_version.unwrap_or(v)
                    );
                }
                self.learned_version = Some(v);
            }
        }
        if self.json {
            let mut v = self.origin_json(origin);
            v["length"] = json!(bytes.len());
            v["natnet_version"] = json!(version.to_string());
            match serde_json::to_value(&message) {
                Ok(Value::Object(m)) => {
                    for (k, val) in m {
                        v[k] = val;
                    }
                }
                Ok(other) => v["body"] = other,
                Err(e) => v["error"] = json!(format!("serialising: {e}")),
            }
            writeln!(self.out, "{v}")
        } else {
            writeln!(
                self.out,
                "{} {} B {}",
                self.origin_text(origin),
                bytes.len(),
                summary(&message)
            )?;
            if self.verbose {
                for line in format!("{message:#?}").lines() {
                    writeln!(self.out, "    {line}")?;
                }
            }
            Ok(())
        }
    }

    fn file(&mut self, path: &std::path::Path) -> std::io::Result<()> {
        let name = path.display().to_string();
        let whole = Origin {
            source: &name,
            index: None,
            timestamp: None,
            src: None,
            dst: None,
        };
        let mut magic = [0u8; 4];
        let format = std::fs::File::open(path).and_then(|mut f| {
            use std::io::Read;
            let n = f.read(&mut magic)?;
            Ok(detect_format(&magic[..n]))
        });
        let format = match format {
            Ok(f) => f,
            Err(e) => return self.error(&whole, &format!("cannot read: {e}")),
        };
        if format == FileFormat::Raw {
            return match read_raw(path) {
                Ok(bytes) => self.packet(&whole, &bytes),
                Err(e) => self.error(&whole, &e.to_string()),
            };
        }
        let mut reader = match CaptureReader::open(path) {
            Ok(r) => r,
            Err(e) => return self.error(&whole, &e.to_string()),
        };
        while let Some(event) = reader.next_event() {
            match event {
                Ok(CaptureEvent::Datagram(d)) => {
                    if !self.ports.contains(&d.src.port()) && !self.ports.contains(&d.dst.port()) {
                        self.skipped += 1;
                        continue;
                    }
                    let origin = Origin {
                        source: &name,
                        index: Some(d.index),
                        timestamp: Some(d.timestamp.as_secs_f64()),
                        src: Some(SocketAddr::V4(d.src)),
                        dst: Some(SocketAddr::V4(d.dst)),
                    };
                    if d.overlap_conflict {
                        tracing::warn!("{name} #{}: overlapping IPv4 fragments disagreed; the first received bytes were used", d.index);
                    }
                    self.packet(&origin, &d.payload)?;
                }
                Ok(CaptureEvent::Incomplete(inc)) => {
                    let origin = Origin {
                        index: Some(inc.first_index),
                        ..whole
                    };
                    let msg = format!(
                        "IPv4 datagram {} -> {} id {:#06x} could not be reassembled: {} ({} fragments, {} bytes received{})",
                        inc.key.src,
                        inc.key.dst,
                        inc.key.identification,
                        inc.reason,
                        inc.fragments,
                        inc.received_bytes,
                        inc.total_len.map_or(String::new(), |t| format!(" of {t}"))
                    );
                    self.error(&origin, &msg)?;
                }
                Ok(CaptureEvent::Malformed(m)) => {
                    let origin = Origin {
                        index: Some(m.index),
                        timestamp: Some(m.timestamp.as_secs_f64()),
                        ..whole
                    };
                    self.error(&origin, &m.error.to_string())?;
                }
                // Only yielded when asked for with `pass_link_types`, which inspect does not do.
                Ok(CaptureEvent::Link(_)) => {}
                Err(e) => self.error(&whole, &e.to_string())?,
            }
        }
        Ok(())
    }

    fn listen(
        &mut self,
        driver: DriverConfig,
        count: Option<u64>,
        duration: Option<Duration>,
    ) -> Result<(), CliError> {
        let mut d = NatNetDriver::connect(driver)
            .map_err(|e| CliError::runtime(format!("--listen: {e}")))?;
        if let Some((addr, granted)) = d.data_socket() {
            tracing::info!(%addr, granted, "data socket open");
        }
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        {
            let stop = stop.clone();
            // Ctrl-C ends inspection cleanly (summary and exit code); failing to install the
            // handler (already installed in tests) only loses that nicety.
            let _ =
                ctrlc::set_handler(move || stop.store(true, std::sync::atomic::Ordering::Relaxed));
        }
        let source = format!("{}", driver.client.server);
        let start = Instant::now();
        let mut frames = 0u64;
        let io = |e: std::io::Error| CliError::runtime(format!("writing output: {e}"));
        loop {
            if stop.load(std::sync::atomic::Ordering::Relaxed)
                || count.is_some_and(|c| frames >= c)
                || duration.is_some_and(|t| start.elapsed() >= t)
            {
                break;
            }
            let got = d
                .poll(Duration::from_millis(50))
                .map_err(|e| CliError::runtime(format!("--listen: {e}")))?;
            if let Some(f) = got {
                frames += 1;
                let bytes = f.bytes.to_vec();
                let origin = Origin {
                    source: &source,
                    index: Some(frames as usize - 1),
                    timestamp: Some(start.elapsed().as_secs_f64()),
                    src: Some(f.from),
                    dst: Some(d.command_addr()),
                };
                self.learned_version = d.client().version();
                self.packet(&origin, &bytes).map_err(io)?;
            }
            while let Some(ev) = d.poll_event() {
                match ev {
                    Event::ServerInfo {
                        version,
                        data_port,
                        multicast_group,
                        ref info,
                    } => {
                        self.learned_version = Some(version);
                        tracing::info!("connected to {} (app {:?}), NatNet {version}, data port {data_port}, group {multicast_group:?}", info.sender.name, info.sender.app_version);
                    }
                    Event::ModelDef { generation } => {
                        if let Some(defs) = d.client().model_defs() {
                            let msg = Message::ModelDef(defs.clone());
                            if self.json {
                                let mut v = json!({"source": source, "event": "model_definitions", "generation": generation});
                                if let Ok(Value::Object(m)) = serde_json::to_value(&msg) {
                                    for (k, val) in m {
                                        v[k] = val;
                                    }
                                }
                                writeln!(self.out, "{v}").map_err(io)?;
                            } else {
                                writeln!(
                                    self.out,
                                    "{source} model definitions (generation {generation}): {}",
                                    summary(&msg)
                                )
                                .map_err(io)?;
                            }
                        }
                    }
                    Event::Disconnected(reason) => {
                        tracing::warn!("connection lost ({reason:?}); reconnecting")
                    }
                    Event::Reconnecting { attempt } => {
                        tracing::info!("reconnect attempt {attempt}")
                    }
                    Event::Malformed { id, error } => {
                        let origin = Origin {
                            source: &source,
                            index: None,
                            timestamp: Some(start.elapsed().as_secs_f64()),
                            src: None,
                            dst: None,
                        };
                        self.packets += 1;
                        self.error(&origin, &format!("message id {id}: {error}"))
                            .map_err(io)?;
                    }
                }
            }
        }
        if frames == 0 {
            return Err(CliError::runtime(format!(
                "--listen: no frames from {source} (connected: {}); check --server/--local and the transport (--multicast/--unicast)",
                d.client().is_connected()
            )));
        }
        Ok(())
    }
}

fn name_list(names: &[crate::wire::natnet::Name]) -> String {
    names
        .iter()
        .map(|n| n.to_lossy().into_owned())
        .collect::<Vec<_>>()
        .join(", ")
}

/// One-line human summary of a message.
fn summary(m: &Message) -> String {
    match m {
        Message::FrameOfData(f) => {
            let mut s = format!(
                "frame {}: {} marker sets, {} rigid bodies, {} skeletons, {} labeled markers",
                f.frame_number,
                f.marker_sets.len(),
                f.rigid_bodies.len(),
                f.skeletons.len(),
                f.labeled_markers.len()
            );
            if let Some(t) = f.suffix.timestamp {
                s.push_str(&format!(", timestamp {t:.6} s"));
            }
            if let Some(p) = f.suffix.params.filter(|p| *p != 0) {
                s.push_str(&format!(", params {p:#06x}"));
            }
            s
        }
        Message::ServerInfo(i) => {
            let v = |b: [u8; 4]| format!("{}.{}.{}.{}", b[0], b[1], b[2], b[3]);
            let mut s = format!(
                "server info: \"{}\" app {} NatNet {}",
                i.sender.name.to_lossy(),
                v(i.sender.app_version),
                v(i.sender.natnet_version)
            );
            if let Some(e) = i.ext {
                s.push_str(&format!(
                    ", data port {}, {} {}, clock {} Hz",
                    e.data_port,
                    if e.is_multicast {
                        "multicast"
                    } else {
                        "unicast"
                    },
                    Ipv4Addr::from(e.multicast_group),
                    e.high_res_clock_frequency
                ));
            }
            s
        }
        Message::ModelDef(d) => {
            let parts: Vec<String> = d
                .descriptions
                .iter()
                .map(|d| match d {
                    Description::MarkerSet(m) => {
                        format!(
                            "marker set \"{}\" [{}]",
                            m.name.to_lossy(),
                            name_list(&m.marker_names)
                        )
                    }
                    Description::RigidBody(r) => {
                        format!("rigid body \"{}\" id {}", r.name.to_lossy(), r.id)
                    }
                    Description::Skeleton(s) => format!(
                        "skeleton \"{}\" id {} ({} bones)",
                        s.name.to_lossy(),
                        s.id,
                        s.bones.len()
                    ),
                    other => format!("description type {}", other.kind()),
                })
                .collect();
            format!(
                "model definitions: {} descriptions: {}",
                d.descriptions.len(),
                parts.join("; ")
            )
        }
        other => {
            let s = format!("{other:?}");
            if s.len() > 200 {
                format!(
                    "{}…",
                    &s[..s.char_indices().nth(200).map_or(s.len(), |(i, _)| i)]
                )
            } else {
                s
            }
        }
    }
}

/// Runs `facebridge inspect`.
pub fn run(config: InspectConfig, globals: Globals) -> Result<(), CliError> {
    let stdout = std::io::stdout();
    let mut ins = Inspector {
        out: std::io::BufWriter::new(stdout.lock()),
        json: config.json,
        verbose: globals.verbosity >= 1,
        fixed_version: config.version,
        learned_version: None,
        ports: config.ports.clone(),
        packets: 0,
        failed: 0,
        skipped: 0,
    };
    let written = match &config.source {
        InspectSource::Files(files) => files.iter().try_for_each(|p| ins.file(p)),
        InspectSource::Listen {
            driver,
            count,
            duration,
        } => {
            ins.listen(*driver, *count, *duration)?;
            Ok(())
        }
    }
    .and_then(|()| ins.out.flush());
    match written {
        Ok(()) => {}
        // `facebridge inspect x.pcapng | head`: the reader has seen enough; not a failure.
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => return Ok(()),
        Err(e) => return Err(CliError::runtime(format!("writing output: {e}"))),
    }
    if globals.verbosity >= 0 {
        eprintln!(
            "facebridge inspect: {} packets, {} failed, {} on other ports skipped",
            ins.packets, ins.failed, ins.skipped
        );
    }
    if ins.failed > 0 {
        return Err(CliError::runtime(format!(
            "{} of {} packets could not be decoded",
            ins.failed, ins.packets
        )));
    }
    Ok(())
}
