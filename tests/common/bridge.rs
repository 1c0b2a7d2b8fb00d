//! The loopback bridge configuration the end-to-end tests share: unicast from a NatNet server
//! on 127.0.0.1, the shipped ICT rig as actor and avatar, the given OSC destinations and file
//! outputs, and a generous fixed deadline (these tests are about delivery, not timing).
#![allow(dead_code)] // each test binary uses the part it needs

use std::net::SocketAddrV4;

use facebridge::bridge::config::shipped_rig;
use facebridge::bridge::run::pipeline_config;
use facebridge::bridge::{BridgeConfig, RawConfig};
use facebridge::pipeline::Deadline;

/// Unicast from `server`, ICT onto ICT, OSC `osc`, files `files` (queue 256).
pub fn unicast_config(server: SocketAddrV4, osc: &[String], files: &[String]) -> BridgeConfig {
    let mut raw = RawConfig::default();
    raw.natnet.server = Some(server.to_string());
    raw.natnet.local = Some("127.0.0.1".into());
    raw.natnet.transport = Some("unicast".into());
    raw.rigs.actor = Some(shipped_rig("ict"));
    raw.rigs.avatar = Some(shipped_rig("ict"));
    raw.osc.destinations = Some(osc.to_vec());
    raw.output.files = Some(files.to_vec());
    raw.output.queue = Some(256);
    raw.validate().unwrap()
}

/// The pipeline configuration of `c` with a 2 s fixed deadline.
pub fn relaxed(c: &BridgeConfig) -> facebridge::pipeline::Config {
    let mut p = pipeline_config(c);
    p.deadline = Deadline::Fixed(2_000_000_000);
    p
}
