//! Bundled simulators (owner: sim).
