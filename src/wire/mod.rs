//! Sans-IO wire formats: every parser takes a borrowed byte slice and every encoder writes into a
//! caller-provided buffer. Nothing here touches a socket or a clock, and no input can make a parser
//! panic, loop or allocate.

pub mod ip;
pub mod natnet;
pub mod osc;
pub mod serial;
