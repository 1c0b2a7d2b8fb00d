//! Helpers shared by the integration tests; a test binary includes them with `mod common;`.
//!
//! Including this module installs [`alloc::Counting`] as that binary's global allocator, so only
//! the allocation tests include it.

pub mod alloc;
