//! `facebridge-sim natnet`: command-line arguments → a validated [`SimConfig`] → run.

use std::net::Ipv4Addr;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::{Args, ValueEnum};

use super::faults::Faults;
use super::{OcclusionStyle, SimConfig, SimError, SimServer, SimStats, Transport, DEFAULT_GROUP};
use crate::sim::performance::PerformanceConfig;
use crate::sim::performer::Performer;
use crate::wire::natnet::Version;

/// How occluded markers appear in the labeled-marker list.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum OccludedArg {
    /// Leave them out (Motive's default).
    Omit,
    /// Keep them at the true position with the occluded + model-solved flags.
    Flag,
}

/// Arguments of `facebridge-sim natnet`.
#[derive(Debug, Clone, Args)]
#[command(
    about = "Act as an OptiTrack Motive NatNet server streaming a simulated face",
    long_about = "Act as an OptiTrack Motive NatNet server: answer NAT_CONNECT/NAT_DISCOVERY with \
server info, model-definition requests with a 33-marker `Face` marker set (names from the rig's \
label map), the `all` marker set and a `Head` rigid body, keep-alives, echo requests (3.0+) and \
known NAT_REQUEST commands, and stream NAT_FRAMEOFDATA of an ICT-FaceKit face performance \
(blendshapes over time, optional head motion, noise and occlusions; deterministic per seed). \
By default everything stays on this machine: sockets on 127.0.0.1, multicast out of 127.0.0.1 \
with TTL 1. Frame transmit timestamps are nanoseconds since the UNIX epoch (clock frequency 1e9)."
)]
pub struct NatnetArgs {
    /// NatNet bitstream version to announce and stream (2.5 – 4.x; 2.x servers send the
    /// 264-byte server info, 3.0+ the 279-byte one).
    #[arg(long, value_name = "MAJOR.MINOR", default_value = "3.0")]
    pub natnet_version: Version,
    /// Frame rate in Hz.
    #[arg(long, value_name = "HZ", default_value_t = 240.0)]
    pub rate: f64,
    /// Send frames to the multicast group (the default).
    #[arg(long, conflicts_with = "unicast")]
    pub multicast: bool,
    /// Send frames to each client that connected and keeps sending keep-alives.
    #[arg(long)]
    pub unicast: bool,
    /// Multicast group.
    #[arg(long, value_name = "ADDR", default_value_t = DEFAULT_GROUP)]
    pub group: Ipv4Addr,
    /// IPv4 address of the interface multicast frames leave from (IP_MULTICAST_IF).
    #[arg(long, value_name = "ADDR", default_value_t = Ipv4Addr::LOCALHOST)]
    pub interface: Ipv4Addr,
    /// Multicast TTL (0 or 1: never routed off the link).
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub ttl: u32,
    /// Address the command and data sockets bind to.
    #[arg(long, value_name = "ADDR", default_value_t = Ipv4Addr::LOCALHOST)]
    pub bind: Ipv4Addr,
    /// Command port (0 = any free port).
    #[arg(long, value_name = "PORT", default_value_t = 1510)]
    pub command_port: u16,
    /// Data port frames are sent from and, for multicast, to (0 = any free port).
    #[arg(long, value_name = "PORT", default_value_t = 1511)]
    pub data_port: u16,
    /// Seed of the performance (expression phases, blinks, noise, occlusions).
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub seed: u64,
    /// Whose face performs: `rig` (the rig's own face) or `warp:SEED` (another person: the
    /// rig's face with width, height and depth changed by up to ±15 % and a few 1 cm bumps,
    /// seeded; expressions warped alike, the blendshape weights — the truth — unchanged).
    #[arg(long, value_name = "rig|warp:SEED", default_value = "rig")]
    pub performer: Performer,
    /// Add small rigid head rotations and translations.
    #[arg(long)]
    pub head_motion: bool,
    /// Gaussian marker noise, sigma per axis in millimetres.
    #[arg(long, value_name = "MM", default_value_t = 0.0)]
    pub noise_mm: f32,
    /// Fraction of frames each marker is occluded (0 – 0.25), in dropout runs of up to 0.2 s.
    #[arg(long, value_name = "FRACTION", default_value_t = 0.0)]
    pub occlusion: f32,
    /// How occluded markers appear in the labeled-marker list.
    #[arg(long, value_enum, value_name = "STYLE", default_value = "omit")]
    pub occluded: OccludedArg,
    /// Do not describe or stream the `Head` rigid body.
    #[arg(long)]
    pub no_head_rigid_body: bool,
    /// Seconds after which the performance repeats.
    #[arg(long, value_name = "S", default_value_t = 60.0)]
    pub loop_seconds: f64,
    /// Hold a neutral face for the first S seconds (head motion, noise and occlusions go on),
    /// then fade the expressions in over 0.5 s: a take to calibrate the actor from.
    #[arg(long, value_name = "S", default_value_t = 0.0)]
    pub neutral_s: f64,
    /// Drop a client after this many seconds without a keep-alive (or any datagram).
    #[arg(long, value_name = "S", default_value_t = 3.0)]
    pub keepalive_timeout: f64,
    /// Stop after this many seconds (default: run until Ctrl-C).
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// Rig file whose feature points carry the markers [default: configs/rigs/ict.toml].
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    /// Blendshape file (.fbbs) for the rig's mesh [default: assets/ict_facekit/expressions.fbbs].
    #[arg(long, value_name = "FILE")]
    pub blendshapes: Option<PathBuf>,
    /// Application name announced in server info.
    #[arg(long, value_name = "NAME", default_value = "facebridge-sim")]
    pub name: String,
    /// Fault injection: fraction of frames not sent (0 – 1).
    #[arg(long, value_name = "P", default_value_t = 0.0)]
    pub loss: f64,
    /// Fault injection: fraction of frames sent twice.
    #[arg(long, value_name = "P", default_value_t = 0.0)]
    pub duplicate: f64,
    /// Fault injection: fraction of frames held back and sent after the next one.
    #[arg(long, value_name = "P", default_value_t = 0.0)]
    pub reorder: f64,
    /// Fault injection: fraction of frames preceded by a datagram of random bytes.
    #[arg(long, value_name = "P", default_value_t = 0.0)]
    pub garbage: f64,
    /// Fault injection: fraction of frames cut to a random prefix.
    #[arg(long, value_name = "P", default_value_t = 0.0)]
    pub truncate: f64,
    /// Fault injection: restart the server (clients forgotten, frame numbers from 0) every S seconds.
    #[arg(long, value_name = "S")]
    pub restart_every: Option<f64>,
    /// Fault injection: issue #13's scenario (10 % loss, 5 % duplicated, 5 % reordered, 2 %
    /// garbage, 2 % truncated; restarts only with --restart-every). Overrides the five rates.
    #[arg(long)]
    pub faults: bool,
}

fn seconds(field: &'static str, s: f64) -> Result<Duration, SimError> {
    if s.is_finite() && s > 0.0 && s <= 1e9 {
        Ok(Duration::from_secs_f64(s))
    } else {
        Err(SimError::Config {
            field,
            expected: format!("a positive number of seconds, not {s}"),
        })
    }
}

impl NatnetArgs {
    fn faults(&self) -> Result<Faults, SimError> {
        let restart_every = self
            .restart_every
            .map(|s| seconds("--restart-every", s))
            .transpose()?;
        let f = if self.faults {
            Faults::scenario(self.seed, restart_every)
        } else {
            Faults {
                seed: self.seed,
                loss: self.loss,
                duplicate: self.duplicate,
                reorder: self.reorder,
                garbage: self.garbage,
                truncate: self.truncate,
                restart_every,
            }
        };
        f.validate().map_err(|field| SimError::Config {
            field: match field {
                "loss" => "--loss",
                "duplicate" => "--duplicate",
                "reorder" => "--reorder",
                "garbage" => "--garbage",
                _ => "--truncate",
            },
            expected: "a fraction from 0 to 1".into(),
        })?;
        Ok(f)
    }

    /// Validates the arguments into a configuration.
    pub fn to_config(&self) -> Result<SimConfig, SimError> {
        if !self.natnet_version.is_supported() {
            return Err(SimError::Config {
                field: "--natnet-version",
                expected: format!("a version from 2.5 to 4.x, not {}", self.natnet_version),
            });
        }
        if !(self.rate.is_finite() && self.rate > 0.0 && self.rate <= 100_000.0) {
            return Err(SimError::Config {
                field: "--rate",
                expected: format!("a frame rate in (0, 100000] Hz, not {}", self.rate),
            });
        }
        if self.ttl > 255 {
            return Err(SimError::Config {
                field: "--ttl",
                expected: format!("a TTL of 0 – 255, not {}", self.ttl),
            });
        }
        let transport = if self.unicast {
            Transport::Unicast
        } else {
            if !self.group.is_multicast() {
                return Err(SimError::Config {
                    field: "--group",
                    expected: format!(
                        "an IPv4 multicast address (224.0.0.0/4), not {}",
                        self.group
                    ),
                });
            }
            Transport::Multicast {
                group: self.group,
                interface: self.interface,
                ttl: self.ttl,
                loopback: true,
            }
        };
        Ok(SimConfig {
            natnet_version: self.natnet_version,
            rate_hz: self.rate,
            transport,
            bind: self.bind,
            command_port: self.command_port,
            data_port: self.data_port,
            performance: PerformanceConfig {
                seed: self.seed,
                performer: self.performer,
                rate_hz: self.rate,
                head_motion: self.head_motion,
                noise_mm: self.noise_mm,
                occlusion: self.occlusion,
                loop_seconds: self.loop_seconds,
                neutral_s: self.neutral_s,
                ..PerformanceConfig::default()
            },
            rig: self.rig.clone(),
            blendshapes: self.blendshapes.clone(),
            head_rigid_body: !self.no_head_rigid_body,
            occlusion_style: match self.occluded {
                OccludedArg::Omit => OcclusionStyle::Omit,
                OccludedArg::Flag => OcclusionStyle::Flag,
            },
            keepalive_timeout: seconds("--keepalive-timeout", self.keepalive_timeout)?,
            duration: self
                .duration
                .map(|d| seconds("--duration", d))
                .transpose()?,
            app_name: self.name.clone(),
            faults: self.faults()?,
        })
    }
}

/// Runs `facebridge-sim natnet` until `--duration` elapses or Ctrl-C; prints where it listens
/// and a one-line summary (stderr).
pub fn run(args: &NatnetArgs) -> Result<SimStats, SimError> {
    let config = args.to_config()?;
    let handle = SimServer::spawn(config.clone())?;
    let stop = handle.stop_flag();
    // Ctrl-C only asks the loop below to stop; a second handler (in a test process) is
    // harmless to refuse.
    let _ = ctrlc::set_handler(stop);
    let frames_to = match config.transport {
        Transport::Multicast {
            group,
            interface,
            ttl,
            ..
        } => format!(
            "multicast to {group}:{} via {interface} (TTL {ttl})",
            handle.data_addr().port()
        ),
        Transport::Unicast => format!(
            "unicast from {} to each connected client",
            handle.data_addr()
        ),
    };
    eprintln!(
        "facebridge-sim: NatNet {} server, {} Hz, commands on {}, frames {frames_to}",
        config.natnet_version,
        config.rate_hz,
        handle.command_addr()
    );
    let started = Instant::now();
    while !handle.is_finished() {
        std::thread::sleep(Duration::from_millis(50));
    }
    let stats = handle.wait()?;
    eprintln!(
        "facebridge-sim: {} frames in {:.1} s ({} skipped, {} send errors), {} connects, {} model definitions, {} keep-alives",
        stats.frames_sent,
        started.elapsed().as_secs_f64(),
        stats.frames_skipped,
        stats.send_errors,
        stats.server.connects,
        stats.server.model_defs,
        stats.server.keepalives
    );
    if !config.faults.is_none() {
        let f = stats.faults;
        eprintln!(
            "facebridge-sim: faults injected: {} lost, {} duplicated, {} reordered, {} garbage, {} truncated, {} restarts; {} frames sent intact, {} malformed datagrams sent",
            f.lost, f.duplicated, f.reordered, f.garbage, f.truncated, f.restarts, f.intact, f.malformed_sent
        );
    }
    Ok(stats)
}
