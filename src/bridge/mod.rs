//! The live bridge end to end: NatNet packets → labeled marker frames → retargeted, deformed
//! avatar frames → OSC and files, on the [`crate::pipeline`] threads.
//!
//! * [`source`]: the live NatNet [`crate::pipeline::PacketSource`] (H4's client driver; control
//!   state re-emitted as NatNet datagrams for the decoder).
//! * [`decoder`]: the NatNet [`crate::pipeline::FrameDecoder`] (version from server info, labels
//!   from model definitions, markers labeled with actor feature-point indices).
//! * [`serial`]: a serial marker device as the source instead (`run --serial`), and the
//!   [`BridgeDecoder`] enum that lets one pipeline type carry either decoder.
//! * [`solver`]: the [`crate::pipeline::Solver`] (gap handling, head stabilisation, RBF, LBS).
//! * [`calibrating`]: calibrating the actor from the stream (`--calibrate`, re-calibration) and
//!   swapping the new fit into the running solver between frames.
//! * [`config`]: raw TOML / flags → validated [`BridgeConfig`].
//! * [`run`]: [`Bridge::start`] assembles all of it with the OSC and file sinks.
//! * [`receiver`]: a rosc-based OSC receiver that checks frames complete (demo, tests).
//!
//! See `docs/bridge.md` for the architecture of one frame, the configuration reference and the
//! deadline policy.

pub mod calibrating;
pub mod config;
pub mod decoder;
pub mod receiver;
pub mod run;
pub mod serial;
pub mod solver;
pub mod source;

pub use config::{BridgeConfig, ConfigError, FileOutput, OscDestination, RawConfig};
pub use decoder::{DecodeError, DecoderConfig, FaceSet, MarkerSource, NatNetDecoder, UNMAPPED};
pub use run::{Bridge, BridgeCounters, StartError};
pub use serial::{BridgeDecodeError, BridgeDecoder, SerialCounters, SerialSettings};
pub use solver::{
    ActorFit, ActorFitter, BridgeSolver, Followers, SetupError, SolveError, SolverCounters,
    SolverOptions,
};
pub use source::{NatNetSource, SourceCounters};
