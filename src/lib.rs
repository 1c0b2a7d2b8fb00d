//! # facebridge
//!
//! A live bridge from an optical motion-capture rig (OptiTrack Motive over NatNet, or custom serial
//! marker hardware) to a 3D avatar's face, streamed to a renderer as OSC.
//!
//! ## Layer map
//!
//! | layer | modules | rule |
//! |---|---|---|
//! | **wire** | [`wire`] (`natnet`, `osc`, `serial`) | sans-IO: parse borrowed bytes, emit into caller buffers; no sockets, no clock, no allocation while parsing; never panics on any input |
//! | **geometry** | [`rig`], [`retarget`], [`deform`], [`calibrate`], [`render`] | pure and deterministic: `fit`/`new` at set-up, `*_into(&input, &mut out)` per frame |
//! | **I/O edges** | [`io`] | sockets (multicast, receive buffers), serial ports, packet logs, OSC sending |
//! | **pipeline** | [`pipeline`] | reader / solver / emitter threads, SPSC rings, the frame deadline, statistics |
//! | **CLI** | [`cli`] and `src/main.rs` | clap arguments → validated configuration → `run()` → exit code |
//! | **simulators** | [`sim`] (source in `simulators/`) | a NatNet server and a serial device built on the same `emit` code |
//!
//! ## Real-time contract
//!
//! Everything that happens once per mocap frame after set-up — receiving a datagram into a
//! preallocated buffer, parsing it, retargeting, deforming, encoding and sending OSC — performs
//! **no heap allocation, takes no lock and makes no blocking system call other than the I/O
//! itself**. Set-up (loading meshes, clustering, fitting the RBF, opening sockets) may allocate
//! and take its time. Errors and statistics leave the real-time threads through non-blocking
//! paths; a late frame is dropped or superseded and counted, never queued behind.
#![forbid(unsafe_code)]

pub mod bench;
pub mod bridge;
pub mod calibrate;
pub mod cli;
pub mod deform;
pub mod io;
pub mod natnet_client;
pub mod pipeline;
pub mod render;
pub mod retarget;
pub mod rig;
pub mod score;
#[path = "../simulators/mod.rs"]
pub mod sim;
pub mod wire;
