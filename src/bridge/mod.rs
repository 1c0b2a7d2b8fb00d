//! The live bridge end to end: NatNet packets → labeled marker frames → retargeted, deformed
//! avatar frames → OSC and files, on the [`crate::pipeline`] threads.
//!
//! * [`decoder`]: the NatNet [`crate::pipeline::FrameDecoder`] (version from server info, labels
//!   from model definitions, markers labeled with actor feature-point indices).
//! * [`solver`]: the [`crate::pipeline::Solver`] (gap handling, head stabilisation, RBF, LBS).
//!
//! See `docs/bridge.md` for the architecture of one frame, the configuration reference and the
//! deadline policy.

pub mod decoder;
pub mod solver;

pub use decoder::{DecodeError, DecoderConfig, FaceSet, MarkerSource, NatNetDecoder, UNMAPPED};
pub use solver::{BridgeSolver, SetupError, SolveError, SolverCounters, SolverOptions};
