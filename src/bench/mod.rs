//! `facebridge bench`: latency and throughput of the whole bridge, measured against the null
//! relay in the same run.
//!
//! Pieces (usable on their own by tests and other tools):
//! * [`relay`]: the null relay (the bridge's source, threads and rings, no decoding, no geometry).
//! * [`receiver`]: the loopback receiver that stamps arrivals and rebuilds frames from NatNet or
//!   the bridge's OSC; [`oscread`] is its allocation-free OSC reader.
//! * [`wallclock`]: mapping the simulator's wall-clock send stamps onto the monotonic clock.
//! * [`cpu`]: per-thread CPU time from `/proc`; [`load`]: `--load N` busy threads;
//!   [`machine`]: cores, CPU model, kernel.
//! * [`summary`], [`report`], [`plot`]: histograms → percentiles, ratios, text, JSON and SVG.
//! * [`retime`]: the retiming error on the simulator's take (predicted vs true positions).
//! * [`run`]: the whole `facebridge bench` (simulator, relay, bridge, throughput phases).
//!
//! User documentation and measured figures: `docs/latency.md`.

pub mod cpu;
pub mod load;
pub mod machine;
pub mod oscread;
pub mod plot;
pub mod receiver;
pub mod relay;
pub mod report;
pub mod retime;
pub mod run;
pub mod summary;
pub mod wallclock;

pub use report::BenchReport;
pub use run::{run, BenchConfig, BenchError};
