//! The bridge's configuration: the raw TOML / flag layer ([`RawConfig`], every field optional,
//! `deny_unknown_fields`) and the validated [`BridgeConfig`] the rest of the code uses (ripgrep
//! style: nothing downstream re-checks or re-parses).
//!
//! A raw config comes from a file ([`RawConfig::load`]), flags override it field by field
//! ([`RawConfig`] is `Default` and the CLI writes its flags over it), and
//! [`RawConfig::validate`] turns it into a [`BridgeConfig`] or an error naming the file, the key
//! (`natnet.server`) and what was expected. Paths in a file are relative to the file's folder.
//! The reference with every key and default is `docs/bridge.md` and the commented example
//! `configs/bridge.toml`.

use std::fmt;
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4};
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;

use super::decoder::{DecoderConfig, MarkerSource};
use super::serial::{SerialSettings, DEFAULT_BAUD};
use super::solver::{Followers, SolverOptions};
use crate::deform::{ClusterOptions, ClusterVariant, Falloff, FIRST_ORDER_MAX};
use crate::io::osc::{GsoMode, OscMode};
use crate::io::udp::{DEFAULT_COMMAND_PORT, DEFAULT_DATA_PORT, DEFAULT_MULTICAST_GROUP};
use crate::pipeline::Deadline;
use crate::retarget::retime::RetimeOptions;
use crate::retarget::{GapMode, GapOptions, OneEuroOptions, RbfOptions};
use crate::wire::natnet::Version;

/// A configuration error: where (file and key, or flag) and what was expected.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigError {
    /// The config file, if the value came from one.
    pub file: Option<PathBuf>,
    /// The key (`natnet.server`) or, for file-level problems, empty.
    pub key: String,
    /// What was wrong / expected.
    pub message: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (&self.file, self.key.is_empty()) {
            (Some(p), false) => write!(f, "{}: {}: {}", p.display(), self.key, self.message),
            (Some(p), true) => write!(f, "{}: {}", p.display(), self.message),
            (None, false) => write!(f, "{}: {}", self.key, self.message),
            (None, true) => f.write_str(&self.message),
        }
    }
}

impl std::error::Error for ConfigError {}

/// `[natnet]`: where the frames come from.
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RawNatNet {
    pub server: Option<String>,
    pub local: Option<String>,
    pub transport: Option<String>,
    pub group: Option<String>,
    pub data_port: Option<u16>,
    pub version: Option<String>,
    pub marker_set: Option<String>,
    pub markers: Option<String>,
    pub model_id: Option<u16>,
}

/// `[serial]`: a serial marker device instead of NatNet (`docs/serial-protocol.md`).
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RawSerial {
    pub device: Option<String>,
    pub baud: Option<u32>,
    pub ids: Option<PathBuf>,
}

/// `[rigs]`.
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RawRigs {
    pub actor: Option<PathBuf>,
    pub avatar: Option<PathBuf>,
}

/// `[solver]`.
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RawSolver {
    pub cluster: Option<String>,
    pub k: Option<usize>,
    pub falloff: Option<String>,
    pub radius_scale: Option<f32>,
    /// Millimetres of surface the weight field is smoothed over (0 = off;
    /// `ClusterOptions::smoothing`).
    pub weight_smoothing_mm: Option<f32>,
    /// Strength of the first-order correction of the weights (0 = off;
    /// `ClusterOptions::first_order`).
    pub first_order: Option<f32>,
    /// The share of their displacement the stable feature points pass to the skin (1 = off;
    /// `ClusterOptions::stable_share`).
    pub stable_share: Option<f32>,
    /// The avatar's `[jaw]` parts turn with the jaw (default true).
    pub jaw: Option<bool>,
    /// With the jaw, the mouth socket follows the lip rims and the jaw (default true; the rig's
    /// `[jaw] socket` depth).
    pub socket: Option<bool>,
    /// The upper lashes turn about the eyeball with the upper-lid marker (default true).
    pub lid_turn: Option<bool>,
    /// The lids stop where the avatar's eye closes (default true; `deform::LidStop`).
    pub lid_stop: Option<bool>,
    /// Loose pieces on the eyelids follow them (default false).
    pub lid_followers: Option<bool>,
    /// Millimetres over which the mouth and eye sockets follow the rims (0 = off, default).
    pub skirt_mm: Option<f32>,
    /// Millimetres over which the eye sockets follow the lid rims (0 = off; default 20).
    pub eye_socket_mm: Option<f32>,
    pub rbf: Option<String>,
    pub regularization: Option<f64>,
    /// Millimetres of the soft shrinkage of small feature-point displacements (0 = off;
    /// `RbfOptions::shrink`).
    pub shrink_mm: Option<f32>,
    /// `"fill"` (default) or `"hold"`: occluded markers (src/retarget/gaps.rs).
    pub gaps: Option<String>,
    /// Seconds of occlusion after which a point is lost and eases back to neutral.
    pub lost_after_s: Option<f32>,
    /// Seconds a lost point takes to ease back to neutral.
    pub ease_s: Option<f32>,
    /// `"off"` (default) or `"one_euro"`: smoothing of the feature points.
    pub smoothing: Option<String>,
    /// One Euro minimum cut-off, Hz (setting it turns smoothing on unless `smoothing = "off"`).
    pub min_cutoff_hz: Option<f32>,
    /// One Euro speed coefficient β, Hz per m/s.
    pub beta: Option<f32>,
    /// One Euro cut-off of the speed estimate, Hz.
    pub d_cutoff_hz: Option<f32>,
}

/// `[osc]`.
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RawOsc {
    pub destinations: Option<Vec<String>>,
    pub prefix: Option<String>,
    pub max_datagram: Option<usize>,
    /// `"auto"` (UDP GSO where the kernel has it) or `"off"` (one send per datagram).
    pub gso: Option<String>,
}

/// `[output]`.
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RawOutput {
    pub files: Option<Vec<String>>,
    pub queue: Option<usize>,
}

/// A deadline as written: milliseconds, or `"auto"` / `"none"`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(untagged)]
pub enum RawDeadline {
    Ms(f64),
    Word(String),
}

/// `[run]`.
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RawRun {
    pub deadline_ms: Option<RawDeadline>,
    pub duration_s: Option<f64>,
    pub stats_interval_s: Option<f64>,
    /// Calibrate the actor on the first this-many seconds of the stream, then bridge.
    pub calibrate_s: Option<f64>,
    /// Save the calibrated actor rig here.
    pub calibrate_out: Option<PathBuf>,
    /// Length of a re-calibration window (SIGUSR1, `c` on a terminal), seconds.
    pub recalibrate_s: Option<f64>,
}

/// `pipeline.realtime` as written: `true` / `false`, or a `SCHED_FIFO` priority.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(untagged)]
pub enum RawRealtime {
    Flag(bool),
    Priority(i64),
}

/// `[pipeline]`.
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RawPipeline {
    pub realtime: Option<RawRealtime>,
    pub keep_awake: Option<bool>,
}

/// The configuration as written (file, then flags on top). Every field optional.
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RawConfig {
    #[serde(default)]
    pub natnet: RawNatNet,
    #[serde(default)]
    pub serial: RawSerial,
    #[serde(default)]
    pub rigs: RawRigs,
    #[serde(default)]
    pub solver: RawSolver,
    #[serde(default)]
    pub osc: RawOsc,
    #[serde(default)]
    pub output: RawOutput,
    #[serde(default)]
    pub run: RawRun,
    #[serde(default)]
    pub pipeline: RawPipeline,
    /// The file this came from (not a TOML key).
    #[serde(skip)]
    pub file: Option<PathBuf>,
}

/// NatNet transport.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TransportChoice {
    /// Join `group` on `local`, frames on `data_port`.
    Multicast { group: Ipv4Addr, data_port: u16 },
    /// Frames sent to us; keep-alives.
    Unicast,
}

/// Validated NatNet source settings.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NatNetSettings {
    /// The server's command address.
    pub server: SocketAddrV4,
    /// Local interface address.
    pub local: Ipv4Addr,
    pub transport: TransportChoice,
    /// Decoder settings (marker set, marker source, model id, fallback version).
    pub decoder: DecoderConfig,
}

/// One OSC destination.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OscDestination {
    pub address: SocketAddr,
    pub mode: OscMode,
    /// Predict frames to this renderer's "now" (`,retime=MS`); `None`: off (the default).
    pub retime: Option<RetimeOptions>,
}

/// One file output.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FileOutput {
    /// `obj:DIR`: one OBJ per frame.
    Obj(PathBuf),
    /// `jsonl:FILE`: one JSON line per frame.
    Jsonl(PathBuf),
}

/// The validated configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct BridgeConfig {
    pub natnet: NatNetSettings,
    /// A serial marker device as the source instead of NatNet (`natnet` is then unused).
    pub serial: Option<SerialSettings>,
    /// Actor rig file (the performer's marker layout and neutral face).
    pub actor: PathBuf,
    /// Avatar rig file (the face that is driven).
    pub avatar: PathBuf,
    pub solver: SolverOptions,
    pub osc: Vec<OscDestination>,
    pub osc_prefix: String,
    pub osc_max_datagram: usize,
    /// UDP GSO for the OSC destinations (`osc.gso`, `--osc-gso`).
    pub osc_gso: GsoMode,
    pub files: Vec<FileOutput>,
    /// Frames a file sink may queue before dropping (counted).
    pub file_queue: usize,
    pub deadline: Deadline,
    /// Stop after this long (`None` = until Ctrl-C / SIGTERM).
    pub duration: Option<Duration>,
    /// Period of the statistics lines.
    pub stats_interval: Duration,
    /// `SCHED_FIFO` priority for the pipeline threads (`None`: normal scheduling);
    /// see [`crate::pipeline::realtime`].
    pub realtime: Option<u8>,
    /// Keep every CPU out of its idle state while bridging (`pipeline.keep_awake`,
    /// `--keep-awake`): [`crate::pipeline::KeepAwake`].
    pub keep_awake: bool,
    /// Calibrate the actor on the first this-long of the stream before bridging
    /// (`run.calibrate_s`, `--calibrate`; the actor rig is then the template: labels, names,
    /// stable set). See [`crate::bridge::calibrating`].
    pub calibrate: Option<Duration>,
    /// Save each calibrated actor rig here (`run.calibrate_out`, `--calibrate-out`).
    pub calibrate_out: Option<PathBuf>,
    /// Window of a re-calibration while running (`run.recalibrate_s`; default: `calibrate`,
    /// else 2 s).
    pub recalibrate: Duration,
    /// Deform the avatar mask even when no sink reads the vertices (set by callers whose
    /// solver wrapper does: `facebridge preview`). Otherwise a bridge whose outputs are only
    /// `points` / `fp` OSC destinations and JSON lines skips the LBS ([`Self::needs_vertices`]).
    pub always_deform: bool,
}

impl BridgeConfig {
    /// Whether anything downstream reads the deformed mask vertices: a `mesh` OSC destination,
    /// an OBJ file output, or [`Self::always_deform`]. `points` and `fp` destinations send the
    /// solved feature points (the renderer skins), `mesh16` destinations blend their own
    /// offsets from them, and the JSON lines hold the points and the head pose, so without
    /// such an output the solver skips the LBS.
    pub fn needs_vertices(&self) -> bool {
        // `mesh16` destinations blend their offsets from the feature points themselves
        // (`AvatarLayout::offsets`), fused with the quantisation: they read no vertices.
        self.always_deform
            || self
                .osc
                .iter()
                .any(|d| d.mode == crate::wire::osc::OscMode::Mesh)
            || self.files.iter().any(|f| matches!(f, FileOutput::Obj(_)))
    }

    /// Whether anything needs the avatar's deformer set up (its clustered weights): whatever
    /// [`Self::needs_vertices`], or a `mesh16` destination (it blends the offsets of the
    /// moving mask vertices from the weights). Without one the bridge builds
    /// [`crate::bridge::BridgeSolver::points_only`] and skips the clustering (unless the
    /// lids' stop, [`crate::deform::Followers::lid_stop`], needs it).
    pub fn needs_deformer(&self) -> bool {
        self.needs_vertices()
            || self
                .osc
                .iter()
                .any(|d| d.mode == crate::wire::osc::OscMode::Mesh16)
    }
}

/// Parses `ADDR:PORT[=MODE][,retime=MS][,retime_max=MS]` (the `--osc` flag and
/// `osc.destinations` entries). `retime=MS` turns retiming on for this destination with a lead
/// of MS milliseconds (the renderer's own latency, 0–100; docs/osc.md "Retiming"),
/// `retime_max=MS` caps the horizon (default 20 ms, at least the lead).
pub fn parse_osc(s: &str) -> Result<OscDestination, String> {
    let mut parts = s.split(',');
    let base = parts.next().unwrap_or(s);
    let (addr, mode) = base.rsplit_once('=').unwrap_or((base, "mesh"));
    let address: SocketAddr = addr.parse().map_err(|_| {
        format!("expected ADDR:PORT[=MODE][,retime=MS] (e.g. 127.0.0.1:9000=mesh), got {s:?}")
    })?;
    let mode = mode
        .parse::<OscMode>()
        .map_err(|e| format!("OSC mode in {s:?} must be {e}"))?;
    let ms = |key: &str, v: &str| -> Result<u64, String> {
        match v.trim_end_matches("ms").parse::<f64>() {
            Ok(ms) if ms.is_finite() && (0.0..=100.0).contains(&ms) => {
                Ok((ms * 1e6).round() as u64)
            }
            _ => Err(format!(
                "{key} in {s:?}: expected milliseconds from 0 to 100, got {v:?}"
            )),
        }
    };
    let (mut lead, mut max) = (None, None);
    for option in parts {
        match option.split_once('=') {
            Some(("retime", v)) => lead = Some(ms("retime", v)?),
            Some(("retime_max", v)) => max = Some(ms("retime_max", v)?),
            _ => {
                return Err(format!(
                    "unknown OSC destination option {option:?} in {s:?}: expected retime=MS or retime_max=MS"
                ))
            }
        }
    }
    let retime = match (lead, max) {
        (None, None) => None,
        (None, Some(_)) => return Err(format!("retime_max in {s:?} needs retime=MS too")),
        (Some(l), None) => Some(RetimeOptions::lead(l)),
        (Some(l), Some(m)) if m >= l => Some(RetimeOptions {
            lead_ns: l,
            max_horizon_ns: m,
        }),
        (Some(_), Some(_)) => {
            return Err(format!(
                "retime_max in {s:?} must be at least the retime lead"
            ))
        }
    };
    Ok(OscDestination {
        address,
        mode,
        retime,
    })
}

/// Parses `obj:DIR` or `jsonl:FILE` (the `--out` flag and `output.files` entries).
pub fn parse_output(s: &str) -> Result<FileOutput, String> {
    match s.split_once(':') {
        Some(("obj", p)) if !p.is_empty() => Ok(FileOutput::Obj(PathBuf::from(p))),
        Some(("jsonl", p)) if !p.is_empty() => Ok(FileOutput::Jsonl(PathBuf::from(p))),
        _ => Err(format!("expected obj:DIR or jsonl:FILE, got {s:?}")),
    }
}

/// Parses a deadline: milliseconds (> 0), `auto` (one frame period) or `none`.
pub fn parse_deadline(s: &str) -> Result<Deadline, String> {
    match s {
        "auto" => Ok(AUTO_DEADLINE),
        "none" => Ok(Deadline::None),
        _ => match s.parse::<f64>() {
            Ok(ms) => deadline_ms(ms),
            Err(_) => Err(format!(
                "expected milliseconds (> 0), `auto` or `none`, got {s:?}"
            )),
        },
    }
}

/// The default deadline: one measured frame period; 100 ms until two frames have arrived.
pub const AUTO_DEADLINE: Deadline = Deadline::Auto {
    fallback_ns: 100_000_000,
};

fn deadline_ms(ms: f64) -> Result<Deadline, String> {
    if ms.is_finite() && ms > 0.0 && ms < 3.6e6 {
        Ok(Deadline::Fixed((ms * 1e6) as u64))
    } else {
        Err(format!(
            "expected milliseconds greater than 0 (and below an hour), got {ms}"
        ))
    }
}

/// The shipped rigs folder (`configs/rigs` of the source tree).
pub fn shipped_rig(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("configs/rigs")
        .join(format!("{name}.toml"))
}

/// The names [`rig_ref`] resolves to shipped rigs.
pub const SHIPPED_RIGS: [&str; 3] = ["ict", "mediapipe", "lee_perry_smith"];

/// A rig as a user names it (a flag or a `[rigs]` value): a path when it ends in `.toml` or
/// has a folder part, else one of the [`SHIPPED_RIGS`]; otherwise an error saying what was
/// expected.
pub fn rig_ref(value: &str) -> Result<PathBuf, String> {
    let p = Path::new(value);
    if value.ends_with(".toml") || p.components().count() > 1 {
        return Ok(p.to_path_buf());
    }
    if SHIPPED_RIGS.contains(&value) {
        return Ok(shipped_rig(value));
    }
    Err(format!(
        "expected a shipped rig name ({}) or a rig file ending in .toml, got {value:?}",
        SHIPPED_RIGS.join(", ")
    ))
}

impl RawConfig {
    /// Reads and parses a TOML config file (unknown keys are errors).
    pub fn load(path: &Path) -> Result<RawConfig, ConfigError> {
        let err = |message: String| ConfigError {
            file: Some(path.to_path_buf()),
            key: String::new(),
            message,
        };
        let text = std::fs::read_to_string(path).map_err(|e| err(format!("cannot read: {e}")))?;
        let mut raw: RawConfig =
            toml::from_str(&text).map_err(|e| err(e.to_string().trim_end().to_string()))?;
        let base = path.parent().unwrap_or(Path::new(""));
        let fix = |p: &mut Option<PathBuf>| {
            if let Some(q) = p.as_mut() {
                if q.is_relative() {
                    *q = base.join(&*q);
                }
            }
        };
        // A shipped rig may be named (`avatar = "mediapipe"`); other rig values are paths.
        let fix_rig = |p: &mut Option<PathBuf>| match p.as_deref().and_then(Path::to_str) {
            Some(name) if SHIPPED_RIGS.contains(&name) => *p = Some(shipped_rig(name)),
            _ => fix(p),
        };
        fix_rig(&mut raw.rigs.actor);
        fix(&mut raw.serial.ids);
        fix_rig(&mut raw.rigs.avatar);
        fix(&mut raw.run.calibrate_out);
        if let Some(files) = raw.output.files.as_mut() {
            for f in files.iter_mut() {
                if let Some((kind, p)) = f.split_once(':') {
                    if Path::new(p).is_relative() && !p.is_empty() {
                        *f = format!("{kind}:{}", base.join(p).display());
                    }
                }
            }
        }
        raw.file = Some(path.to_path_buf());
        Ok(raw)
    }

    fn err(&self, key: &str, message: impl Into<String>) -> ConfigError {
        ConfigError {
            file: self.file.clone(),
            key: key.to_string(),
            message: message.into(),
        }
    }

    /// `[serial]`: a device makes it the source; it cannot be combined with `[natnet]` keys in
    /// one file (which source was meant?). Flags resolve that in the CLI: `--serial` clears the
    /// file's `[natnet]`, a NatNet flag clears its `[serial]`.
    fn validate_gaps(&self) -> Result<GapOptions, ConfigError> {
        let s = &self.solver;
        let mut g = GapOptions::default();
        if let Some(m) = &s.gaps {
            g.mode = GapMode::from_name(m).ok_or_else(|| {
                self.err(
                    "solver.gaps",
                    format!("expected `fill` or `hold`, got {m:?}"),
                )
            })?;
        }
        if let Some(v) = s.lost_after_s {
            if v.is_nan() || v <= 0.0 {
                return Err(self.err(
                    "solver.lost_after_s",
                    format!("expected seconds greater than 0 (inf: never lost), got {v}"),
                ));
            }
            g.lost_after_s = v;
        }
        if let Some(v) = s.ease_s {
            if !(v.is_finite() && v >= 0.0) {
                return Err(self.err("solver.ease_s", format!("expected seconds >= 0, got {v}")));
            }
            g.ease_s = v;
        }
        Ok(g)
    }

    fn validate_smoothing(&self) -> Result<Option<OneEuroOptions>, ConfigError> {
        let s = &self.solver;
        let params = s.min_cutoff_hz.is_some() || s.beta.is_some() || s.d_cutoff_hz.is_some();
        let on = match s.smoothing.as_deref() {
            None => params,
            Some("off") => false,
            Some("one_euro") => true,
            Some(other) => {
                return Err(self.err(
                    "solver.smoothing",
                    format!("expected `off` or `one_euro`, got {other:?}"),
                ))
            }
        };
        if !on {
            return Ok(None);
        }
        let d = OneEuroOptions::DEFAULT;
        let o = OneEuroOptions {
            min_cutoff_hz: s.min_cutoff_hz.unwrap_or(d.min_cutoff_hz),
            beta: s.beta.unwrap_or(d.beta),
            d_cutoff_hz: s.d_cutoff_hz.unwrap_or(d.d_cutoff_hz),
        };
        o.validate().map_err(|e| {
            let key = match e.field {
                "min_cutoff" => "solver.min_cutoff_hz",
                "beta" => "solver.beta",
                _ => "solver.d_cutoff_hz",
            };
            self.err(key, format!("expected {}", e.expected))
        })?;
        Ok(Some(o))
    }

    fn validate_serial(&self) -> Result<Option<SerialSettings>, ConfigError> {
        let s = &self.serial;
        let Some(device) = &s.device else {
            if s.baud.is_some() || s.ids.is_some() {
                let key = if s.baud.is_some() {
                    "serial.baud"
                } else {
                    "serial.ids"
                };
                return Err(self.err(
                    key,
                    "set serial.device too (the serial source is used only with a device)",
                ));
            }
            return Ok(None);
        };
        if device.trim().is_empty() {
            return Err(self.err("serial.device", "expected a device path, got \"\""));
        }
        if self.natnet != RawNatNet::default() {
            return Err(self.err(
                "serial.device",
                "a serial device and [natnet] settings are two different sources: \
                 remove one of them (or choose on the command line: --serial or --server)",
            ));
        }
        let baud = s.baud.unwrap_or(DEFAULT_BAUD);
        if baud == 0 {
            return Err(self.err("serial.baud", "expected a line rate greater than 0"));
        }
        Ok(Some(SerialSettings {
            device: device.clone(),
            baud,
            ids: s.ids.clone(),
        }))
    }

    /// Checks every value and fills in the defaults.
    pub fn validate(&self) -> Result<BridgeConfig, ConfigError> {
        let n = &self.natnet;
        let server = match &n.server {
            None => SocketAddrV4::new(Ipv4Addr::LOCALHOST, DEFAULT_COMMAND_PORT),
            Some(s) => s
                .parse::<SocketAddrV4>()
                .or_else(|_| {
                    s.parse::<Ipv4Addr>()
                        .map(|ip| SocketAddrV4::new(ip, DEFAULT_COMMAND_PORT))
                })
                .map_err(|_| {
                    self.err(
                        "natnet.server",
                        format!("expected an IPv4 address with optional :PORT (default port {DEFAULT_COMMAND_PORT}), got {s:?}"),
                    )
                })?,
        };
        let ip = |key: &str, v: &Option<String>, default: Ipv4Addr| match v {
            None => Ok(default),
            Some(s) => s
                .parse::<Ipv4Addr>()
                .map_err(|_| self.err(key, format!("expected an IPv4 address, got {s:?}"))),
        };
        let local = ip("natnet.local", &n.local, Ipv4Addr::LOCALHOST)?;
        let group = ip("natnet.group", &n.group, DEFAULT_MULTICAST_GROUP)?;
        if !group.is_multicast() {
            return Err(self.err(
                "natnet.group",
                format!("expected a multicast address (224.0.0.0/4), got {group}"),
            ));
        }
        let transport = match n.transport.as_deref() {
            None | Some("multicast") => TransportChoice::Multicast {
                group,
                data_port: n.data_port.unwrap_or(DEFAULT_DATA_PORT),
            },
            Some("unicast") => TransportChoice::Unicast,
            Some(other) => {
                return Err(self.err(
                    "natnet.transport",
                    format!("expected `multicast` or `unicast`, got {other:?}"),
                ))
            }
        };
        let fallback_version = match &n.version {
            None => None,
            Some(s) => {
                let v: Version = s.parse().map_err(|e| self.err("natnet.version", e))?;
                if !v.is_supported() {
                    return Err(self.err(
                        "natnet.version",
                        format!("NatNet {v} is not supported (2.5 to 4.x)"),
                    ));
                }
                Some(v)
            }
        };
        let source = match n.markers.as_deref() {
            None => MarkerSource::default(),
            Some(s) => MarkerSource::from_name(s).ok_or_else(|| {
                self.err(
                    "natnet.markers",
                    format!("expected `markerset`, `labeled` or `both`, got {s:?}"),
                )
            })?,
        };
        let decoder = DecoderConfig {
            marker_set: n.marker_set.clone(),
            source,
            model_id: n.model_id,
            fallback_version,
        };

        let serial = self.validate_serial()?;

        let actor = self
            .rigs
            .actor
            .clone()
            .unwrap_or_else(|| shipped_rig("ict"));
        let avatar = self
            .rigs
            .avatar
            .clone()
            .unwrap_or_else(|| shipped_rig("ict"));

        let s = &self.solver;
        let mut cluster = ClusterOptions::default();
        if let Some(v) = &s.cluster {
            cluster.variant = ClusterVariant::from_name(v).ok_or_else(|| {
                self.err(
                    "solver.cluster",
                    format!("expected `paper`, `geodesic` or `geodesic_regions`, got {v:?}"),
                )
            })?;
        }
        if let Some(k) = s.k {
            if k == 0 {
                return Err(self.err("solver.k", "expected at least 1 feature point per vertex"));
            }
            cluster.k = k;
        }
        let default_scale = cluster.falloff.radius_scale().unwrap_or(2.0);
        let scale = s.radius_scale.unwrap_or(default_scale);
        if !(scale.is_finite() && scale > 0.0) {
            return Err(self.err(
                "solver.radius_scale",
                format!("expected a number greater than 0, got {scale}"),
            ));
        }
        cluster.falloff = match s.falloff.as_deref() {
            None => match cluster.falloff {
                Falloff::Compact { .. } => Falloff::Compact {
                    radius_scale: scale,
                },
                Falloff::Normalised { .. } => Falloff::Normalised {
                    radius_scale: scale,
                },
                p => p,
            },
            Some("compact") => Falloff::Compact {
                radius_scale: scale,
            },
            Some("partition") => Falloff::Partition,
            Some(other) => {
                return Err(self.err(
                    "solver.falloff",
                    format!("expected `compact` or `partition`, got {other:?}"),
                ))
            }
        };
        if let Some(mm) = s.weight_smoothing_mm {
            if !(mm.is_finite() && (0.0..=200.0).contains(&mm)) {
                return Err(self.err(
                    "solver.weight_smoothing_mm",
                    format!("expected millimetres from 0 (off) to 200, got {mm}"),
                ));
            }
            cluster.smoothing = mm * 1e-3;
        }
        if let Some(a) = s.first_order {
            if !(a.is_finite() && (0.0..=FIRST_ORDER_MAX).contains(&a)) {
                return Err(self.err(
                    "solver.first_order",
                    format!("expected a strength from 0 (off) to {FIRST_ORDER_MAX}, got {a}"),
                ));
            }
            cluster.first_order = a;
        }
        if let Some(b) = s.stable_share {
            if !(b.is_finite() && (0.0..=1.0).contains(&b)) {
                return Err(self.err(
                    "solver.stable_share",
                    format!("expected a share from 0 to 1 (1 = off), got {b}"),
                ));
            }
            cluster.stable_share = b;
        }
        let mut rbf = RbfOptions::default();
        match s.rbf.as_deref() {
            None => {}
            Some("affine") => rbf.affine = true,
            Some("paper") => rbf.affine = false,
            Some(other) => {
                return Err(self.err(
                    "solver.rbf",
                    format!("expected `affine` or `paper`, got {other:?}"),
                ))
            }
        }
        if let Some(l) = s.regularization {
            if !(l.is_finite() && l >= 0.0) {
                return Err(self.err(
                    "solver.regularization",
                    format!("expected a number >= 0, got {l}"),
                ));
            }
            rbf.regularization = l;
        }
        if let Some(mm) = s.shrink_mm {
            if !(mm.is_finite() && (0.0..=10.0).contains(&mm)) {
                return Err(self.err(
                    "solver.shrink_mm",
                    format!("expected millimetres from 0 (off) to 10, got {mm}"),
                ));
            }
            rbf.shrink = mm * 1e-3;
        }
        let gaps = self.validate_gaps()?;
        let smoothing = self.validate_smoothing()?;
        let mut followers = Followers::DEFAULT;
        if let Some(on) = s.jaw {
            followers.jaw = on;
        }
        if let Some(on) = s.socket {
            followers.socket = on;
        }
        if let Some(on) = s.lid_turn {
            followers.lid_turn = on;
        }
        if let Some(on) = s.lid_followers {
            followers.lid_followers = on;
        }
        if let Some(on) = s.lid_stop {
            followers.lid_stop = on;
        }
        if let Some(mm) = s.skirt_mm {
            if !(mm.is_finite() && (0.0..=50.0).contains(&mm)) {
                return Err(self.err(
                    "solver.skirt_mm",
                    format!("expected millimetres from 0 (off) to 50, got {mm}"),
                ));
            }
            followers.skirt = mm * 1e-3;
        }
        if let Some(mm) = s.eye_socket_mm {
            if !(mm.is_finite() && (0.0..=50.0).contains(&mm)) {
                return Err(self.err(
                    "solver.eye_socket_mm",
                    format!("expected millimetres from 0 (off) to 50, got {mm}"),
                ));
            }
            followers.eye_sockets = mm * 1e-3;
        }

        let mut osc = Vec::new();
        for (i, d) in self.osc.destinations.iter().flatten().enumerate() {
            osc.push(parse_osc(d).map_err(|e| self.err(&format!("osc.destinations[{i}]"), e))?);
        }
        let osc_prefix = self
            .osc
            .prefix
            .clone()
            .unwrap_or_else(|| "/facebridge".into());
        if !osc_prefix.starts_with('/') || osc_prefix.len() < 2 || osc_prefix.ends_with('/') {
            return Err(self.err(
                "osc.prefix",
                format!("expected an OSC address like /facebridge, got {osc_prefix:?}"),
            ));
        }
        let osc_max_datagram = self.osc.max_datagram.unwrap_or(1472);
        if !(576..=65_507).contains(&osc_max_datagram) {
            return Err(self.err(
                "osc.max_datagram",
                format!("expected 576 to 65507 bytes, got {osc_max_datagram}"),
            ));
        }
        let osc_gso = match &self.osc.gso {
            None => GsoMode::Auto,
            Some(g) => g
                .parse()
                .map_err(|e: &str| self.err("osc.gso", format!("expected {e}, got {g:?}")))?,
        };
        let mut files = Vec::new();
        for (i, f) in self.output.files.iter().flatten().enumerate() {
            files.push(parse_output(f).map_err(|e| self.err(&format!("output.files[{i}]"), e))?);
        }
        let file_queue = self.output.queue.unwrap_or(crate::io::files::DEFAULT_QUEUE);
        if file_queue == 0 {
            return Err(self.err("output.queue", "expected at least 1 frame"));
        }

        let r = &self.run;
        let deadline = match &r.deadline_ms {
            None => AUTO_DEADLINE,
            Some(RawDeadline::Ms(ms)) => {
                deadline_ms(*ms).map_err(|e| self.err("run.deadline_ms", e))?
            }
            Some(RawDeadline::Word(w)) => {
                parse_deadline(w).map_err(|e| self.err("run.deadline_ms", e))?
            }
        };
        let secs = |key: &str, v: Option<f64>| -> Result<Option<Duration>, ConfigError> {
            match v {
                None => Ok(None),
                Some(s) if s.is_finite() && s > 0.0 && s < 1e9 => {
                    Ok(Some(Duration::from_secs_f64(s)))
                }
                Some(s) => Err(self.err(key, format!("expected seconds greater than 0, got {s}"))),
            }
        };
        let realtime = match self.pipeline.realtime {
            None | Some(RawRealtime::Flag(false)) => None,
            Some(RawRealtime::Flag(true)) => Some(crate::pipeline::realtime::DEFAULT_PRIORITY),
            Some(RawRealtime::Priority(p)) if (1..=99).contains(&p) => Some(p as u8),
            Some(RawRealtime::Priority(p)) => {
                return Err(self.err(
                    "pipeline.realtime",
                    format!("expected true, false or a SCHED_FIFO priority from 1 to 99, got {p}"),
                ))
            }
        };
        let duration = secs("run.duration_s", r.duration_s)?;
        let calibrate = secs("run.calibrate_s", r.calibrate_s)?;
        let recalibrate = secs("run.recalibrate_s", r.recalibrate_s)?
            .or(calibrate)
            .unwrap_or(Duration::from_secs(2));
        let stats_interval =
            secs("run.stats_interval_s", r.stats_interval_s)?.unwrap_or(Duration::from_secs(1));

        Ok(BridgeConfig {
            natnet: NatNetSettings {
                server,
                local,
                transport,
                decoder,
            },
            serial,
            actor,
            avatar,
            solver: SolverOptions {
                rbf,
                cluster,
                gaps,
                smoothing,
                followers,
            },
            osc,
            osc_prefix,
            osc_max_datagram,
            osc_gso,
            files,
            file_queue,
            deadline,
            duration,
            stats_interval,
            realtime,
            keep_awake: self.pipeline.keep_awake.unwrap_or(false),
            calibrate,
            calibrate_out: r.calibrate_out.clone(),
            recalibrate,
            always_deform: false,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load(text: &str) -> Result<BridgeConfig, ConfigError> {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("b.toml");
        std::fs::write(&p, text).unwrap();
        RawConfig::load(&p)?.validate()
    }

    #[test]
    fn defaults_and_relative_paths() {
        let c = RawConfig::default().validate().unwrap();
        assert_eq!(c.natnet.server, "127.0.0.1:1510".parse().unwrap());
        assert_eq!(c.deadline, AUTO_DEADLINE);
        assert_eq!(c.solver, SolverOptions::default());
        assert!(c.osc.is_empty());
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("b.toml");
        std::fs::write(
            &p,
            "[rigs]\nactor = \"r/a.toml\"\n[output]\nfiles = [\"jsonl:o.jsonl\"]\n[run]\ndeadline_ms = 12.5\n",
        )
        .unwrap();
        let c = RawConfig::load(&p).unwrap().validate().unwrap();
        assert_eq!(c.actor, dir.path().join("r/a.toml"));
        assert_eq!(c.files, vec![FileOutput::Jsonl(dir.path().join("o.jsonl"))]);
        assert_eq!(c.deadline, Deadline::Fixed(12_500_000));
    }

    #[test]
    fn errors_name_file_key_and_expectation() {
        let e = load("[natnet]\nserver = \"nope\"\n").unwrap_err();
        let s = e.to_string();
        assert!(s.contains("b.toml: natnet.server: expected an IPv4"), "{s}");
        let e = load("[natnet]\nsrever = \"1.2.3.4\"\n").unwrap_err();
        assert!(e.to_string().contains("srever"), "{e}");
        let e = load("[osc]\ndestinations = [\"127.0.0.1:9000=cube\"]\n").unwrap_err();
        assert!(
            e.to_string().contains("osc.destinations[0]: OSC mode"),
            "{e}"
        );
        let e = load(
            "[osc]\ndestinations = [\"127.0.0.1:9000=mesh\", \"127.0.0.1:9001=points,retime=x\"]\n",
        )
        .unwrap_err();
        assert!(
            e.to_string()
                .contains("b.toml: osc.destinations[1]: retime in \"127.0.0.1:9001=points,retime=x\": expected milliseconds"),
            "{e}"
        );
        let e = load("[osc]\ngso = \"maybe\"\n").unwrap_err();
        assert!(
            e.to_string()
                .contains("osc.gso: expected `auto` or `off`, got \"maybe\""),
            "{e}"
        );
        let e = load("[run]\ndeadline_ms = \"soon\"\n").unwrap_err();
        assert!(e.to_string().contains("run.deadline_ms: expected"), "{e}");
        let e = load("[solver]\ncluster = \"fancy\"\n").unwrap_err();
        assert!(e.to_string().contains("solver.cluster"), "{e}");
        let e = load("[solver]\ngaps = \"guess\"\n").unwrap_err();
        assert!(
            e.to_string()
                .contains("solver.gaps: expected `fill` or `hold`"),
            "{e}"
        );
        let e = load("[solver]\nlost_after_s = 0\n").unwrap_err();
        assert!(e.to_string().contains("solver.lost_after_s"), "{e}");
        let e = load("[solver]\nbeta = -2\n").unwrap_err();
        assert!(
            e.to_string().contains("b.toml: solver.beta: expected"),
            "{e}"
        );
        let e = load("[solver]\nsmoothing = \"kalman\"\n").unwrap_err();
        assert!(e.to_string().contains("solver.smoothing"), "{e}");
    }

    /// `solver.jaw`, `solver.socket`, `solver.lid_turn`, `solver.lid_followers`,
    /// `solver.skirt_mm` and `solver.eye_socket_mm` choose what follows the mask (default: the
    /// jaw, the mouth socket, the lashes' turn and the eye sockets over 20 mm); a bad depth names
    /// the key and the range.
    #[test]
    fn followers_keys() {
        let c = RawConfig::default().validate().unwrap();
        assert_eq!(c.solver.followers, Followers::DEFAULT);
        assert!(c.solver.followers.jaw && !c.solver.followers.lid_followers);
        assert!(c.solver.followers.socket && c.solver.followers.lid_turn);
        assert!(c.solver.followers.lid_stop);
        let c = load(
            "[solver]
jaw = false
socket = false
lid_turn = false
lid_stop = false
lid_followers = true
skirt_mm = 12
eye_socket_mm = 0
",
        )
        .unwrap();
        let f = c.solver.followers;
        assert!(
            !f.jaw && !f.socket && !f.lid_turn && f.lid_followers && (f.skirt - 0.012).abs() < 1e-9,
            "{f:?}"
        );
        assert_eq!(f.eye_sockets, 0.0);
        assert!(!f.lid_stop);
        let e = load(
            "[solver]
eye_socket_mm = 80
",
        )
        .unwrap_err();
        assert!(
            e.to_string()
                .contains("b.toml: solver.eye_socket_mm: expected millimetres from 0"),
            "{e}"
        );
        let e = load(
            "[solver]
skirt_mm = -3
",
        )
        .unwrap_err();
        assert!(
            e.to_string()
                .contains("b.toml: solver.skirt_mm: expected millimetres from 0"),
            "{e}"
        );
        let e = load(
            "[solver]
jaw = \"yes\"
",
        )
        .unwrap_err();
        assert!(e.to_string().contains("jaw"), "{e}");
    }

    /// `solver.weight_smoothing_mm` sets the weight field's smoothing (shipped rigs' names in
    /// `[rigs]` resolve too), and a bad value names the key and the range.
    #[test]
    fn weight_smoothing_and_shipped_rig_names() {
        let c = RawConfig::default().validate().unwrap();
        assert_eq!(c.solver.cluster.smoothing, ClusterOptions::SMOOTHING);
        let c =
            load("[solver]\nweight_smoothing_mm = 0\n[rigs]\navatar = \"mediapipe\"\n").unwrap();
        assert_eq!(c.solver.cluster.smoothing, 0.0);
        assert_eq!(c.avatar, shipped_rig("mediapipe"));
        let c = load("[solver]\nweight_smoothing_mm = 8\n").unwrap();
        assert!((c.solver.cluster.smoothing - 0.008).abs() < 1e-9);
        let e = load("[solver]\nweight_smoothing_mm = -1\n").unwrap_err();
        assert!(
            e.to_string()
                .contains("b.toml: solver.weight_smoothing_mm: expected millimetres from 0"),
            "{e}"
        );
    }

    /// `solver.first_order` sets the strength of the weights' first-order correction, and a bad
    /// value names the key and the range.
    #[test]
    fn first_order_strength() {
        let c = RawConfig::default().validate().unwrap();
        assert_eq!(c.solver.cluster.first_order, ClusterOptions::FIRST_ORDER);
        let c = load("[solver]\nfirst_order = 0\n").unwrap();
        assert_eq!(c.solver.cluster.first_order, 0.0);
        let c = load("[solver]\nfirst_order = 1.25\n").unwrap();
        assert_eq!(c.solver.cluster.first_order, 1.25);
        for bad in ["-0.5", "3", "nan"] {
            let e = load(&format!("[solver]\nfirst_order = {bad}\n")).unwrap_err();
            assert!(
                e.to_string()
                    .contains("b.toml: solver.first_order: expected a strength from 0 (off) to 2"),
                "{e}"
            );
        }
    }

    /// `solver.stable_share` sets the stable points' share of the skin's motion, and a bad value
    /// names the key and the range.
    #[test]
    fn shrink_mm() {
        let c = RawConfig::default().validate().unwrap();
        assert_eq!(c.solver.rbf.shrink, RbfOptions::SHRINK);
        let c = load("[solver]\nshrink_mm = 0\n").unwrap();
        assert_eq!(c.solver.rbf.shrink, 0.0);
        for bad in ["-1", "11", "nan"] {
            let e = load(&format!("[solver]\nshrink_mm = {bad}\n")).unwrap_err();
            assert!(
                e.to_string()
                    .contains("b.toml: solver.shrink_mm: expected millimetres from 0 (off) to 10"),
                "{e}"
            );
        }
    }

    #[test]
    fn stable_share() {
        let c = RawConfig::default().validate().unwrap();
        assert_eq!(c.solver.cluster.stable_share, ClusterOptions::STABLE_SHARE);
        let c = load("[solver]\nstable_share = 1\n").unwrap();
        assert_eq!(c.solver.cluster.stable_share, 1.0);
        for bad in ["-0.1", "1.5", "nan"] {
            let e = load(&format!("[solver]\nstable_share = {bad}\n")).unwrap_err();
            assert!(
                e.to_string()
                    .contains("b.toml: solver.stable_share: expected a share from 0 to 1"),
                "{e}"
            );
        }
    }

    #[test]
    fn gaps_and_smoothing() {
        let c = load("[solver]\ngaps = \"hold\"\nlost_after_s = inf\nease_s = 0\n").unwrap();
        assert_eq!(c.solver.gaps.mode, GapMode::Hold);
        assert!(c.solver.gaps.lost_after_s.is_infinite());
        assert_eq!(c.solver.smoothing, None);
        let c = load("[solver]\nbeta = 10\n").unwrap();
        assert_eq!(
            c.solver.smoothing,
            Some(OneEuroOptions {
                beta: 10.0,
                ..OneEuroOptions::DEFAULT
            })
        );
        let c = load("[solver]\nsmoothing = \"off\"\nbeta = 10\n").unwrap();
        assert_eq!(c.solver.smoothing, None);
        let c = load("[solver]\nsmoothing = \"one_euro\"\n").unwrap();
        assert_eq!(c.solver.smoothing, Some(OneEuroOptions::DEFAULT));
    }

    #[test]
    fn the_shipped_example_is_valid() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/bridge.toml");
        let c = RawConfig::load(&p).unwrap().validate().unwrap();
        assert_eq!(c.natnet.transport, TransportChoice::Unicast);
        assert!(c.actor.ends_with("configs/rigs/ict.toml") && c.actor.exists());
        assert_eq!(c.osc.len(), 2);
        assert_eq!(c.solver, SolverOptions::default());
    }

    #[test]
    fn serial_section() {
        let c = load("[serial]\ndevice = \"/dev/ttyUSB0\"\n").unwrap();
        let s = c.serial.unwrap();
        assert_eq!(
            (s.device.as_str(), s.baud, s.ids),
            ("/dev/ttyUSB0", DEFAULT_BAUD, None)
        );
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("b.toml");
        std::fs::write(
            &p,
            "[serial]\ndevice = \"/dev/ttyACM0\"\nbaud = 115200\nids = \"ids.txt\"\n",
        )
        .unwrap();
        let s = RawConfig::load(&p)
            .unwrap()
            .validate()
            .unwrap()
            .serial
            .unwrap();
        assert_eq!(s.baud, 115_200);
        assert_eq!(s.ids, Some(dir.path().join("ids.txt")));
        assert_eq!(RawConfig::default().validate().unwrap().serial, None);

        let e = load("[serial]\ndevice = \"/dev/ttyUSB0\"\n[natnet]\nserver = \"10.0.0.1\"\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("b.toml: serial.device: a serial device and [natnet]"),
            "{e}"
        );
        let e = load("[serial]\nbaud = 9600\n").unwrap_err().to_string();
        assert!(e.contains("serial.baud: set serial.device"), "{e}");
        let e = load("[serial]\ndevice = \"/dev/x\"\nbaud = 0\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("serial.baud: expected"), "{e}");
        let e = load("[serial]\ndevise = \"/dev/x\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("devise"), "{e}");
    }

    #[test]
    fn flag_syntaxes() {
        assert_eq!(
            parse_osc("127.0.0.1:9000=fp").unwrap(),
            OscDestination {
                address: "127.0.0.1:9000".parse().unwrap(),
                mode: OscMode::FeaturePoints,
                retime: None,
            }
        );
        assert_eq!(parse_osc("[::1]:9000").unwrap().mode, OscMode::Mesh);
        assert_eq!(
            parse_osc("[::1]:9000=mesh16").unwrap().mode,
            OscMode::Mesh16
        );
        let r = parse_osc("127.0.0.1:9000=points,retime=8.5").unwrap();
        assert_eq!(r.retime, Some(RetimeOptions::lead(8_500_000)));
        let r = parse_osc("127.0.0.1:9000,retime=0,retime_max=5ms").unwrap();
        assert_eq!(
            (r.mode, r.retime.map(|o| o.max_horizon_ns)),
            (OscMode::Mesh, Some(5_000_000))
        );
        for bad in [
            "127.0.0.1:9000=points,retime=soon",
            "127.0.0.1:9000=points,retime=-1",
            "127.0.0.1:9000=points,retime=101",
            "127.0.0.1:9000=points,retime_max=5",
            "127.0.0.1:9000=points,retime=9,retime_max=5",
            "127.0.0.1:9000=points,predict=5",
        ] {
            assert!(parse_osc(bad).is_err(), "{bad}");
        }
        assert!(parse_osc("localhost=mesh").is_err());
        assert_eq!(
            parse_output("obj:out").unwrap(),
            FileOutput::Obj("out".into())
        );
        assert!(parse_output("png:x").is_err());
        assert_eq!(parse_deadline("none").unwrap(), Deadline::None);
        assert!(parse_deadline("0").is_err());
    }
}
