//! `facebridge doctor`: why do no frames arrive? Checks the network path to a NatNet server step
//! by step and ends with a one-line verdict and the flags to use.
//!
//! 1. **Interfaces**: every IPv4 interface (name, address, up / multicast / loopback); the
//!    candidates for multicast are those up and multicast-capable (or the ones `--interface`
//!    names).
//! 2. **Ports**: the data port (default 1511) is bound once exclusively and once shared
//!    (`SO_REUSEADDR`, as the bridge does for multicast) on `0.0.0.0`. Exclusive refused but
//!    shared fine: another NatNet client shares it (harmless). Both refused: a program holds it
//!    exclusively and multicast frames cannot be received — named from `/proc` where possible.
//! 3. **Handshake**: `NAT_CONNECT` to the server's command port from the `--local` address;
//!    the server info (application, NatNet version, announced data port and multicast group),
//!    then the model definitions (marker sets).
//! 4. **Multicast**: the announced (or given) group is joined on every candidate interface at
//!    once, each on its own socket with `IP_MULTICAST_ALL` off so a socket sees only what arrives
//!    on its own interface, and NatNet frames are counted per interface for `--wait` seconds.
//! 5. **Unicast** (the fallback): a unicast session with keep-alives; frames on its sockets are
//!    counted.
//!
//! Exit code 0 when frames arrive somewhere (the verdict says where and with which flags), 1
//! when they do not (the verdict says what was missing).

use std::net::{Ipv4Addr, SocketAddrV4};
use std::time::{Duration, Instant};

use clap::Args;

use super::connect::NatNetConnectArgs;
use super::{CliError, Globals};
use crate::io::natnet::{DriverConfig, NatNetDriver};
use crate::io::udp::{
    bind_receiver, ReceiverConfig, DEFAULT_COMMAND_PORT, DEFAULT_DATA_PORT,
    DEFAULT_MULTICAST_GROUP, MAX_DATAGRAM,
};
use crate::natnet_client::{Event, Transport};
use crate::wire::natnet::{Header, MessageId};

/// Raw flags of `facebridge doctor`.
#[derive(Debug, Clone, Default, Args)]
pub struct DoctorArgs {
    #[command(flatten)]
    pub connect: NatNetConnectArgs,

    /// Seconds to wait for each check (handshake, multicast frames, unicast frames).
    #[arg(long, value_name = "S", default_value_t = 2.0)]
    pub wait: f64,

    /// Only try multicast on the interface with this IPv4 address (repeatable; default: every
    /// interface that is up and multicast-capable).
    #[arg(long, value_name = "IP")]
    pub interface: Vec<Ipv4Addr>,
}

/// Validated configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct DoctorConfig {
    pub server: SocketAddrV4,
    pub local: Ipv4Addr,
    pub group: Ipv4Addr,
    pub data_port: u16,
    pub wait: Duration,
    pub interfaces: Vec<Ipv4Addr>,
}

impl DoctorArgs {
    /// Checks the flags (the same rules as `run`'s NatNet flags).
    pub fn into_config(self) -> Result<DoctorConfig, CliError> {
        let d = self.connect.driver(None)?;
        if !(self.wait.is_finite() && self.wait > 0.0 && self.wait <= 60.0) {
            return Err(CliError::usage(format!(
                "--wait: expected 0 to 60 seconds, got {}",
                self.wait
            )));
        }
        let (group, data_port) = match d.client.transport {
            Transport::Multicast { group, data_port } => (group, data_port),
            Transport::Unicast => (
                self.connect.group.unwrap_or(DEFAULT_MULTICAST_GROUP),
                self.connect.data_port.unwrap_or(DEFAULT_DATA_PORT),
            ),
        };
        Ok(DoctorConfig {
            server: d.client.server,
            local: d.local,
            group,
            data_port,
            wait: Duration::from_secs_f64(self.wait),
            interfaces: self.interface,
        })
    }
}

/// One IPv4 interface.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Interface {
    pub name: String,
    pub address: Ipv4Addr,
    pub up: bool,
    pub multicast: bool,
    pub loopback: bool,
}

/// The IPv4 interfaces of this machine (Linux: `getifaddrs`; elsewhere only loopback).
pub fn interfaces() -> Vec<Interface> {
    #[cfg(target_os = "linux")]
    {
        use nix::net::if_::InterfaceFlags;
        let Ok(addrs) = nix::ifaddrs::getifaddrs() else {
            return Vec::new();
        };
        let mut out: Vec<Interface> = addrs
            .filter_map(|a| {
                let sin = a.address.as_ref()?.as_sockaddr_in()?;
                Some(Interface {
                    name: a.interface_name.clone(),
                    address: SocketAddrV4::from(*sin).ip().to_owned(),
                    up: a.flags.contains(InterfaceFlags::IFF_UP),
                    multicast: a.flags.contains(InterfaceFlags::IFF_MULTICAST),
                    loopback: a.flags.contains(InterfaceFlags::IFF_LOOPBACK),
                })
            })
            .collect();
        out.dedup();
        out
    }
    #[cfg(not(target_os = "linux"))]
    {
        vec![Interface {
            name: "lo".into(),
            address: Ipv4Addr::LOCALHOST,
            up: true,
            multicast: true,
            loopback: true,
        }]
    }
}

/// What the doctor found.
#[derive(Debug, Clone, PartialEq)]
pub struct DoctorReport {
    /// The findings, one line each, in check order.
    pub lines: Vec<String>,
    /// The one-line verdict.
    pub verdict: String,
    /// Frames arrive somewhere.
    pub ok: bool,
    /// Multicast frames counted per candidate interface.
    pub multicast_frames: Vec<(Interface, u64)>,
    /// Frames counted in the unicast session.
    pub unicast_frames: u64,
    /// The server answered the connect.
    pub server_answered: bool,
}

/// Programs holding UDP `port` (Linux `/proc`; best effort, empty when not visible).
fn holders_of(port: u16) -> Vec<String> {
    let mut inodes = Vec::new();
    for table in ["/proc/net/udp", "/proc/net/udp6"] {
        let Ok(text) = std::fs::read_to_string(table) else {
            continue;
        };
        for line in text.lines().skip(1) {
            let f: Vec<&str> = line.split_whitespace().collect();
            let (Some(local), Some(inode)) = (f.get(1), f.get(9)) else {
                continue;
            };
            let p = local
                .rsplit(':')
                .next()
                .and_then(|h| u16::from_str_radix(h, 16).ok());
            if p == Some(port) {
                inodes.push(format!("socket:[{inode}]"));
            }
        }
    }
    let mut out = Vec::new();
    if inodes.is_empty() {
        return out;
    }
    let Ok(procs) = std::fs::read_dir("/proc") else {
        return out;
    };
    for p in procs.flatten() {
        let pid = p.file_name().to_string_lossy().into_owned();
        if !pid.bytes().all(|b| b.is_ascii_digit()) {
            continue;
        }
        let Ok(fds) = std::fs::read_dir(p.path().join("fd")) else {
            continue;
        };
        let holds = fds.flatten().any(|fd| {
            std::fs::read_link(fd.path())
                .is_ok_and(|l| inodes.iter().any(|i| l.to_string_lossy() == *i))
        });
        if holds {
            let comm = std::fs::read_to_string(p.path().join("comm")).unwrap_or_default();
            out.push(format!("{} (pid {pid})", comm.trim()));
        }
    }
    out
}

fn is_frame(bytes: &[u8]) -> bool {
    Header::parse(bytes).is_ok_and(|(h, _)| h.id == MessageId::FrameOfData as u16)
}

/// Runs every check (see module docs).
pub fn diagnose(config: &DoctorConfig) -> DoctorReport {
    let mut lines = Vec::new();
    let all = interfaces();
    lines.push("interfaces:".to_string());
    for i in &all {
        lines.push(format!(
            "  {:<10} {:<15} {}{}{}",
            i.name,
            i.address,
            if i.up { "up" } else { "down" },
            if i.multicast { ", multicast" } else { "" },
            if i.loopback { ", loopback" } else { "" }
        ));
    }
    let candidates: Vec<Interface> = if config.interfaces.is_empty() {
        all.iter()
            .filter(|i| i.up && i.multicast)
            .cloned()
            .collect()
    } else {
        config
            .interfaces
            .iter()
            .map(|&a| {
                all.iter()
                    .find(|i| i.address == a)
                    .cloned()
                    .unwrap_or(Interface {
                        name: "?".into(),
                        address: a,
                        up: true,
                        multicast: true,
                        loopback: a.is_loopback(),
                    })
            })
            .collect()
    };

    // Ports.
    let port = config.data_port;
    let any = SocketAddrV4::new(Ipv4Addr::UNSPECIFIED, port);
    let exclusive = bind_receiver(&ReceiverConfig::unicast(any)).is_ok();
    let mut shared_cfg = ReceiverConfig::unicast(any);
    shared_cfg.reuse = true;
    let shared = bind_receiver(&shared_cfg).is_ok();
    let mut port_conflict = false;
    match (exclusive, shared) {
        (true, _) => lines.push(format!("data port {port}: free")),
        (false, true) => lines.push(format!(
            "data port {port}: shared with another program ({}) — fine for multicast (the bridge shares it too)",
            holders_of(port).join(", ")
        )),
        (false, false) => {
            port_conflict = true;
            let who = holders_of(port);
            lines.push(format!(
                "data port {port}: CONFLICT — held exclusively by {}; multicast frames cannot be received here: stop it or use --data-port",
                if who.is_empty() { "another program".to_string() } else { who.join(", ") }
            ));
        }
    }
    if config.server.ip().is_loopback() && config.server.port() == DEFAULT_COMMAND_PORT {
        let busy = bind_receiver(&ReceiverConfig::unicast(config.server)).is_err();
        lines.push(format!(
            "command port {}: {}",
            config.server,
            if busy {
                "in use (a server on this machine, as expected)"
            } else {
                "nothing listening on this machine"
            }
        ));
    }

    // Multicast receivers first, so they are joined while the handshake runs.
    let mut receivers = Vec::new();
    let group = config.group;
    for i in &candidates {
        let mut cfg = ReceiverConfig::multicast(group, port, i.address);
        cfg.recv_buffer = 1 << 20;
        match bind_receiver(&cfg) {
            Ok(r) => {
                let _ = socket2::SockRef::from(r.socket()).set_multicast_all_v4(false);
                receivers.push((i.clone(), Some(r), 0u64));
            }
            Err(e) => {
                lines.push(format!(
                    "multicast {group}:{port} on {} ({}): {e}",
                    i.name, i.address
                ));
                receivers.push((i.clone(), None, 0u64));
            }
        }
    }

    // Handshake (multicast session: the server's own announcement may name another group/port).
    let handshake = handshake(
        config,
        Transport::Multicast {
            group,
            data_port: port,
        },
    );
    let server_answered = handshake.version.is_some();
    match &handshake.version {
        Some(v) => lines.push(format!(
            "handshake {} from {}: {} {v}, data port {}, multicast group {}",
            config.server,
            config.local,
            handshake.app,
            handshake.data_port,
            handshake
                .group
                .map_or("(not announced: NatNet 2.x)".to_string(), |g| g.to_string())
        )),
        None => lines.push(format!(
            "handshake {} from {}: no answer within {:.1} s",
            config.server,
            config.local,
            config.wait.as_secs_f64()
        )),
    }
    if server_answered {
        lines.push(match handshake.marker_sets {
            Some(n) => format!("model definitions: {n} marker sets"),
            None => "model definitions: none received".to_string(),
        });
    }

    // Count multicast frames per interface (if the server announced another group/port, the
    // receivers above listened to the configured one: say so).
    if server_answered
        && (handshake.data_port != port || handshake.group.is_some_and(|g| g != group))
    {
        lines.push(format!(
            "note: the server announces {}:{}; rerun with --group/--data-port to test that",
            handshake.group.unwrap_or(group),
            handshake.data_port
        ));
    }
    let mut buf = vec![0u8; MAX_DATAGRAM];
    if server_answered {
        let end = Instant::now() + config.wait;
        while Instant::now() < end {
            let mut idle = true;
            for (_, r, n) in receivers.iter_mut() {
                let Some(r) = r.as_mut() else { continue };
                while let Ok(Some(rx)) = r.recv_into(&mut buf, Duration::ZERO) {
                    idle = false;
                    if is_frame(&buf[..rx.len]) {
                        *n += 1;
                    }
                }
            }
            if idle {
                std::thread::sleep(Duration::from_millis(2));
            }
        }
    }
    let multicast_frames: Vec<(Interface, u64)> =
        receivers.into_iter().map(|(i, _, n)| (i, n)).collect();
    if server_answered {
        for (i, n) in &multicast_frames {
            lines.push(format!(
                "multicast {group}:{port} on {} ({}): {}",
                i.name,
                i.address,
                if *n > 0 {
                    format!("{n} frames in {:.1} s", config.wait.as_secs_f64())
                } else {
                    "no frames".to_string()
                }
            ));
        }
    }
    let unicast_frames = if server_answered {
        let u = handshake_frames(config, Transport::Unicast);
        lines.push(format!(
            "unicast from {}: {}",
            config.local,
            if u > 0 {
                format!("{u} frames in {:.1} s", config.wait.as_secs_f64())
            } else {
                "no frames".to_string()
            }
        ));
        u
    } else {
        0
    };

    let server_flags = if config.server.port() == DEFAULT_COMMAND_PORT {
        format!("--server {}", config.server.ip())
    } else {
        format!("--server {}", config.server)
    };
    let best = multicast_frames
        .iter()
        .filter(|(_, n)| *n > 0)
        .max_by_key(|(i, n)| (i.address == config.local, *n));
    let (ok, verdict) = if !server_answered {
        (
            false,
            format!(
                "verdict: no NatNet server answered at {} — is Motive (or the simulator) running and streaming, is --server right, does a firewall block UDP {}?",
                config.server,
                config.server.port()
            ),
        )
    } else if let Some((i, _)) = best {
        let mut flags = format!("{server_flags} --local {} --multicast", i.address);
        if group != DEFAULT_MULTICAST_GROUP {
            flags += &format!(" --group {group}");
        }
        if port != DEFAULT_DATA_PORT {
            flags += &format!(" --data-port {port}");
        }
        (
            true,
            format!(
                "verdict: frames arrive by multicast on {} ({}) — use: facebridge run {flags}",
                i.name, i.address
            ),
        )
    } else if unicast_frames > 0 {
        (
            true,
            format!(
                "verdict: frames arrive by unicast only — use: facebridge run {server_flags} --local {} --unicast",
                config.local
            ),
        )
    } else {
        (
            false,
            format!(
                "verdict: the server answers but no frames arrive{} — is streaming on in Motive, and is the local interface ({}) the one facing the rig?",
                if port_conflict { " (the data port is held by another program)" } else { "" },
                config.local
            ),
        )
    };
    DoctorReport {
        lines,
        verdict,
        ok,
        multicast_frames,
        unicast_frames,
        server_answered,
    }
}

/// What a handshake learnt.
struct Handshake {
    version: Option<crate::wire::natnet::Version>,
    app: String,
    data_port: u16,
    group: Option<Ipv4Addr>,
    marker_sets: Option<usize>,
}

fn driver_config(config: &DoctorConfig, transport: Transport) -> DriverConfig {
    let client = crate::natnet_client::ClientConfig::new(config.server, transport);
    let mut d = DriverConfig::new(client, config.local);
    d.recv_buffer = 1 << 20;
    d
}

/// Connects, waits up to `wait` for the server info and the model definitions.
fn handshake(config: &DoctorConfig, transport: Transport) -> Handshake {
    let mut h = Handshake {
        version: None,
        app: String::new(),
        data_port: config.data_port,
        group: None,
        marker_sets: None,
    };
    let Ok(mut driver) = NatNetDriver::connect(driver_config(config, transport)) else {
        return h;
    };
    let end = Instant::now() + config.wait;
    while Instant::now() < end && (h.version.is_none() || h.marker_sets.is_none()) {
        let _ = driver.poll(Duration::from_millis(20));
        while let Some(ev) = driver.poll_event() {
            match ev {
                Event::ServerInfo {
                    info,
                    version,
                    data_port,
                    multicast_group,
                } => {
                    h.version = Some(version);
                    h.app = info.sender.name.to_string();
                    h.data_port = data_port;
                    h.group = multicast_group;
                }
                Event::ModelDef { .. } => {
                    h.marker_sets = Some(driver.client().labels().marker_sets.len());
                }
                _ => {}
            }
        }
    }
    h
}

/// A session on `transport`: frames counted for `wait` after the server info.
fn handshake_frames(config: &DoctorConfig, transport: Transport) -> u64 {
    let Ok(mut driver) = NatNetDriver::connect(driver_config(config, transport)) else {
        return 0;
    };
    let end = Instant::now() + config.wait * 2;
    let mut frames = 0;
    while Instant::now() < end {
        if let Ok(Some(_)) = driver.poll(Duration::from_millis(20)) {
            frames += 1;
        }
        while driver.poll_event().is_some() {}
    }
    frames
}

/// Runs `facebridge doctor`: prints the findings and the verdict; exit code 1 when no frames
/// arrive.
pub fn run(config: DoctorConfig, _globals: Globals) -> Result<(), CliError> {
    let r = diagnose(&config);
    for l in &r.lines {
        println!("{l}");
    }
    println!("{}", r.verdict);
    if r.ok {
        Ok(())
    } else {
        Err(CliError::runtime(
            "no frames arrive (see the verdict above)",
        ))
    }
}
