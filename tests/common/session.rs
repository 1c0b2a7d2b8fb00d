//! A [`PacketSource`] playing what a NatNet client receives at the start of a session, from the
//! simulator's sans-IO core: the server info, then frames, with the model definitions after the
//! first `early` frames (a live Motive streams frames before it answers the client's
//! model-definition request; `early = 0` is the tidy order a replayed log usually has). No
//! sockets and no clock but the receive stamp, so the bridge tests need no timing.
#![allow(dead_code)] // each test binary uses the part it needs

use std::time::Duration;

use facebridge::pipeline::{clock, PacketKind, PacketSource, Received, SourceError};
use facebridge::sim::natnet::ServerCore;

/// See the module docs.
pub struct SessionSource {
    core: ServerCore,
    /// Frames sent before the model definitions.
    early: u64,
    /// Frames in all; the source ends after them.
    frames: u64,
    /// Sleep before each frame, so that the solver keeps up most of the time.
    pub pace: Duration,
    /// Called with each frame's index before it is sent, and with `frames` just before the end.
    pub on_frame: fn(u64),
    step: u64,
}

impl SessionSource {
    /// Frames `0..frames` of `core`, the model definitions after the first `early`.
    pub fn new(core: ServerCore, early: u64, frames: u64) -> SessionSource {
        SessionSource {
            core,
            early,
            frames,
            pace: Duration::ZERO,
            on_frame: |_| {},
            step: 0,
        }
    }
}

impl PacketSource for SessionSource {
    fn next_packet(&mut self, buf: &mut [u8]) -> Result<Received, SourceError> {
        let step = self.step;
        self.step += 1;
        let command = |b: &[u8], buf: &mut [u8]| {
            buf[..b.len()].copy_from_slice(b);
            (b.len(), PacketKind::Command)
        };
        let (len, kind) = if step == 0 {
            command(self.core.server_info_bytes(), buf)
        } else if step == self.early + 1 {
            command(self.core.model_def_bytes(), buf)
        } else {
            let i = if step <= self.early {
                step - 1
            } else {
                step - 2
            };
            (self.on_frame)(i);
            if i == self.frames {
                return Err(SourceError::End);
            }
            if !self.pace.is_zero() {
                std::thread::sleep(self.pace);
            }
            self.core.prepare_frame(i, i, i);
            let n = self
                .core
                .emit_frame(i, buf)
                .map_err(|_| SourceError::TooLarge { len: buf.len() })?;
            (n, PacketKind::Data)
        };
        Ok(Received {
            len,
            recv_ns: clock::now_ns(),
            kind,
        })
    }
}
