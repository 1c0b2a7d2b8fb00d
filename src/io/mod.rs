//! I/O edges: packet captures, UDP sockets, the NatNet client driver and the OSC sender.
//!
//! Everything here touches the operating system; the formats themselves are parsed by the
//! sans-IO code in [`crate::wire`]. Errors say whether retrying helps.

pub mod capture;
pub mod files;
pub mod glb;
pub mod natnet;
pub mod osc;
pub mod reassembly;
pub mod record;
pub mod replay;
pub mod serial;
pub mod udp;
