//! Bundled simulators, built on the same wire `emit` code as everything else, so tests, the
//! demo and benchmarks can run the whole bridge without mocap hardware.
//!
//! * [`performance`]: a seeded, looping facial performance (ICT-FaceKit blendshapes sampled at
//!   the rig's 33 feature points, head motion, noise, occlusions) with its ground truth.
//! * [`performer`]: who performs — the rig's own face, or another person's made from it by a
//!   seeded warp of its proportions.
//! * [`natnet`]: a NatNet server (Motive stand-in): a sans-IO core answering the command
//!   channel and building frames, and a socket driver streaming them by multicast or unicast.
//! * [`rng`]: the small counter-based PRNG that makes every frame reproducible from its seed.
//!
//! User documentation: `docs/simulator.md`.

pub mod natnet;
pub mod performance;
pub mod performer;
pub mod rng;
pub mod serial;
