//! Helpers shared by the integration tests; a test binary includes them with `mod common;`.
//!
//! Including this module installs [`alloc::Counting`] as that binary's global allocator (it only
//! counts, at the cost of an atomic add per allocation, so tests that do not look at the counts
//! are not affected).

pub mod alloc;
pub mod bridge;
pub mod capture;
pub mod cli;
pub mod ict_frames;
pub mod jsonl;
pub mod obj;
pub mod serial_sim;
pub mod session;
pub mod sim_log;
pub mod text;
pub mod udp;
