//! NatNet wire protocol (owner: wire).
