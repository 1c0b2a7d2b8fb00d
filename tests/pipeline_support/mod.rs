//! Synthetic sources, decoders, solvers and sinks shared by the pipeline tests.
#![allow(dead_code)]

use std::fmt;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, RecvTimeoutError, Sender};
use facebridge::pipeline::{
    clock, Counts, Decoded, ErrorText, FrameDecoder, MalformedReason, Marker, MarkerFrame,
    PacketKind, PacketSource, Received, Rejected, Sink, SinkError, SolvedFrame, SolvedLayout,
    Solver, SourceError,
};
use glam::Vec3;

/// Packets are 4-byte little-endian frame numbers; `u32::MAX` marks a malformed packet.
pub fn packet(frame: u32) -> [u8; 4] {
    frame.to_le_bytes()
}

/// A packet [`ChannelSource`] refuses itself, as a NatNet client does: `b'f'` foreign,
/// `b'u'` a frame before the server info, `b't'` a truncated datagram (malformed).
pub fn rejected(kind: u8) -> Vec<u8> {
    vec![0xEE, kind, 0]
}

fn rejection(p: &[u8]) -> Option<Rejected> {
    match p {
        [0xEE, b'f', 0] => Some(Rejected::Foreign),
        [0xEE, b'u', 0] => Some(Rejected::Unlabeled),
        [0xEE, b't', 0] => Some(Rejected::Malformed {
            reason: MalformedReason::Truncated,
            error: ErrorText::of(&"datagram cut short"),
        }),
        _ => None,
    }
}

/// A source fed by the test through a channel; ends when the sender is dropped. Packets made
/// by [`rejected`] come out as [`SourceError::Rejected`].
pub struct ChannelSource(pub Receiver<Vec<u8>>);

impl PacketSource for ChannelSource {
    fn next_packet(&mut self, buf: &mut [u8]) -> Result<Received, SourceError> {
        match self.0.recv_timeout(Duration::from_millis(5)) {
            Ok(p) if rejection(&p).is_some() => Err(SourceError::Rejected(
                rejection(&p).unwrap_or(Rejected::Foreign),
            )),
            Ok(p) => {
                let len = p.len().min(buf.len());
                buf[..len].copy_from_slice(&p[..len]);
                Ok(Received {
                    len,
                    recv_ns: clock::now_ns(),
                    kind: PacketKind::Data,
                })
            }
            Err(RecvTimeoutError::Timeout) => Err(SourceError::Timeout),
            Err(RecvTimeoutError::Disconnected) => Err(SourceError::End),
        }
    }
}

/// Frames `1..=count` at a fixed period (sleeping until each one is due), then the end.
pub struct PacedSource {
    pub count: u32,
    pub period: Duration,
    pub next: u32,
    pub start: Option<Instant>,
}

impl PacedSource {
    pub fn new(count: u32, period: Duration) -> Self {
        PacedSource {
            count,
            period,
            next: 1,
            start: None,
        }
    }
}

impl PacketSource for PacedSource {
    fn next_packet(&mut self, buf: &mut [u8]) -> Result<Received, SourceError> {
        if self.next > self.count {
            return Err(SourceError::End);
        }
        let start = *self.start.get_or_insert_with(Instant::now);
        let due = start + self.period * (self.next - 1);
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
        buf[..4].copy_from_slice(&packet(self.next));
        self.next += 1;
        Ok(Received {
            len: 4,
            recv_ns: clock::now_ns(),
            kind: PacketKind::Data,
        })
    }
}

#[derive(Debug, Clone, Copy)]
pub enum TestDecodeError {
    Short(usize),
    Marked,
}

impl fmt::Display for TestDecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TestDecodeError::Short(n) => write!(f, "packet of {n} bytes, need 4"),
            TestDecodeError::Marked => write!(f, "packet marked malformed"),
        }
    }
}

/// Decodes [`packet`]s; a 1-byte packet is a control packet, `u32::MAX` is malformed.
pub struct TestDecoder {
    pub markers: usize,
}

impl FrameDecoder for TestDecoder {
    type Error = TestDecodeError;
    fn decode(
        &mut self,
        packet: &[u8],
        _rx: &Received,
        out: &mut MarkerFrame,
    ) -> Result<Decoded, TestDecodeError> {
        if packet.len() == 1 {
            return Ok(Decoded::Control);
        }
        let bytes: [u8; 4] = packet
            .get(..4)
            .and_then(|b| b.try_into().ok())
            .ok_or(TestDecodeError::Short(packet.len()))?;
        let frame = u32::from_le_bytes(bytes);
        if frame == u32::MAX {
            return Err(TestDecodeError::Marked);
        }
        out.frame = frame;
        for i in 0..self.markers {
            let slot = u16::try_from(i).unwrap_or(u16::MAX);
            let x = frame as f32 + i as f32;
            out.push(Marker {
                slot,
                position: [x, 0.5 * x, -x],
                valid: true,
            })
            .map_err(|_| TestDecodeError::Short(0))?;
        }
        Ok(Decoded::Frame)
    }
}

#[derive(Debug, Clone, Copy)]
pub struct TestSolveError(pub u32);

impl fmt::Display for TestSolveError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "frame {} refused", self.0)
    }
}

/// What a [`TestSolver`] does for a frame before solving it.
pub enum Behaviour {
    /// Solve immediately.
    Fast,
    /// Sleep this long on these frames.
    SlowOn(Vec<u32>, Duration),
    /// On frame 1, tell the test it started and wait for its go-ahead.
    GateFirst(Sender<()>, Receiver<()>),
    /// Fail these frames.
    FailOn(Vec<u32>),
}

/// Writes deterministic points and vertices derived from the markers; records solved frames.
pub struct TestSolver {
    pub layout: SolvedLayout,
    pub behaviour: Behaviour,
    pub solved: Arc<Mutex<Vec<u32>>>,
}

impl TestSolver {
    pub fn new(layout: SolvedLayout, behaviour: Behaviour) -> Self {
        TestSolver {
            layout,
            behaviour,
            solved: Arc::new(Mutex::new(Vec::new())),
        }
    }
}

impl Solver for TestSolver {
    type Error = TestSolveError;
    fn layout(&self) -> SolvedLayout {
        self.layout
    }
    fn solve_into(
        &mut self,
        input: &MarkerFrame,
        out: &mut SolvedFrame,
    ) -> Result<(), TestSolveError> {
        match &self.behaviour {
            Behaviour::Fast => {}
            Behaviour::SlowOn(frames, d) => {
                if frames.contains(&input.frame) {
                    std::thread::sleep(*d);
                }
            }
            Behaviour::GateFirst(started, go) => {
                if input.frame == 1 {
                    let _ = started.send(());
                    let _ = go.recv();
                }
            }
            Behaviour::FailOn(frames) => {
                if frames.contains(&input.frame) {
                    return Err(TestSolveError(input.frame));
                }
            }
        }
        let base = input.markers().first().map_or(0.0, |m| m.position[0]);
        for (i, p) in out.points.iter_mut().enumerate() {
            *p = Vec3::new(base, i as f32, 1.0);
        }
        for (i, v) in out.vertices.iter_mut().enumerate() {
            *v = Vec3::new(i as f32, base, 2.0);
        }
        out.head.valid = true;
        if let Ok(mut s) = self.solved.lock() {
            s.push(input.frame);
        }
        Ok(())
    }
}

/// Records emitted frame numbers (and checks the solved data arrived intact).
pub struct RecordSink {
    pub frames: Arc<Mutex<Vec<u32>>>,
    pub delay: Option<(u32, Duration)>,
}

impl Sink for RecordSink {
    fn emit(&mut self, frame: &SolvedFrame) -> Result<(), SinkError> {
        if let Some((f, d)) = self.delay {
            if frame.frame == f {
                std::thread::sleep(d);
            }
        }
        assert!(frame.recv_ns <= frame.parsed_ns);
        assert!(frame.parsed_ns <= frame.solve_start_ns);
        assert!(frame.solve_start_ns <= frame.solved_ns);
        assert!(frame.solved_ns <= frame.deformed_ns);
        assert!(frame.deformed_ns <= frame.sent_ns);
        self.frames.lock().unwrap().push(frame.frame);
        Ok(())
    }
}

/// Keeps every [`Counts`] the pipeline hands its sinks ([`Sink::stats`]).
pub struct CountsSink {
    pub counts: Arc<Mutex<Vec<Counts>>>,
}

impl Sink for CountsSink {
    fn emit(&mut self, _: &SolvedFrame) -> Result<(), SinkError> {
        Ok(())
    }
    fn stats(&mut self, counts: &Counts) -> Result<(), SinkError> {
        self.counts.lock().unwrap().push(*counts);
        Ok(())
    }
}
