//! Frame order per stream epoch: no sink ever sees a frame number that is not newer than the
//! last one it saw in the same epoch; duplicates and stale frames are counted, each in its
//! bucket; a restarted stream (the source says so, or numbers jump far back) starts a new order.
//! Synthetic sources, decoders, solvers and sinks; bounded waits.

mod pipeline_support;

use std::sync::{Arc, Mutex};
use std::time::Duration;

use crossbeam_channel::{bounded, unbounded};
use facebridge::pipeline::{
    clock, Config, Deadline, PacketKind, PacketSource, Pipeline, Received, SolvedLayout,
    SourceError, Stats,
};
use pipeline_support::*;

const LAYOUT: SolvedLayout = SolvedLayout {
    points: 8,
    vertices: 16,
};

/// Plays `(epoch, frame)` pairs: each frame as a [`packet`], the source's epoch as given.
/// With `pollable`, [`PacketSource::poll_packet`] hands out the next one too (as the live
/// NatNet source does with what has arrived), so the reorder window applies.
struct EpochSource {
    script: Vec<(u64, u32)>,
    next: usize,
    epoch: u64,
    pollable: bool,
}

impl EpochSource {
    fn new(script: &[(u64, u32)]) -> Self {
        EpochSource {
            script: script.to_vec(),
            next: 0,
            epoch: 0,
            pollable: false,
        }
    }
}

impl PacketSource for EpochSource {
    fn next_packet(&mut self, buf: &mut [u8]) -> Result<Received, SourceError> {
        let (epoch, frame) = *self.script.get(self.next).ok_or(SourceError::End)?;
        self.next += 1;
        self.epoch = epoch;
        buf[..4].copy_from_slice(&packet(frame));
        Ok(Received {
            len: 4,
            recv_ns: clock::now_ns(),
            kind: PacketKind::Data,
        })
    }

    fn epoch(&self) -> u64 {
        self.epoch
    }

    fn poll_packet(&mut self, buf: &mut [u8], _wait: Duration) -> Result<Received, SourceError> {
        if self.pollable {
            self.next_packet(buf)
        } else {
            Err(SourceError::Timeout)
        }
    }

    fn can_poll(&self) -> bool {
        self.pollable
    }
}

/// Every decoded frame goes through (no deadline, back-pressure), so what reaches the sink is
/// decided by the order rule alone.
fn lossless() -> Config {
    Config {
        lossless: true,
        deadline: Deadline::None,
        ..Config::default()
    }
}

fn run(script: &[(u64, u32)]) -> (Vec<u32>, Stats) {
    run_with(lossless(), EpochSource::new(script))
}

fn run_with(config: Config, source: EpochSource) -> (Vec<u32>, Stats) {
    let frames = Arc::new(Mutex::new(Vec::new()));
    let sink = Box::new(RecordSink {
        frames: frames.clone(),
        delay: None,
    });
    let p = Pipeline::spawn(
        config,
        source,
        TestDecoder { markers: 2 },
        TestSolver::new(LAYOUT, Behaviour::Fast),
        vec![sink],
    )
    .unwrap();
    let s = p.wait().unwrap();
    assert_eq!(s.accounted(), s.received, "books do not balance: {s}");
    let got = frames.lock().unwrap().clone();
    (got, s)
}

fn epoch0(frames: &[u32]) -> Vec<(u64, u32)> {
    frames.iter().map(|&f| (0, f)).collect()
}

#[test]
fn duplicates_and_stale_frames_never_reach_a_sink() {
    // 4 after 5: stale (never taken); the second 6, the late 2 and the late 1: duplicates
    // (taken already).
    let (got, s) = run(&epoch0(&[1, 2, 3, 5, 4, 6, 6, 2, 7, 1, 8]));
    assert_eq!(got, vec![1, 2, 3, 5, 6, 7, 8], "{s}");
    assert_eq!((s.stale, s.duplicate), (1, 3), "{s}");
    assert_eq!(s.epochs, 0, "{s}");
    assert!(s.to_string().contains("duplicate 3, stale 1"), "{s}");
}

/// The reorder window (#13's *Why*: 5 % of the frames reordered): a frame after a gap waits
/// for the missing ones, so a reordered pair reaches the sink in order — both frames — where
/// without the window (the test above) the older one is stale. A gap that stays open lets the
/// held frame go on with the next newer one or at the end; numbers filling part of a wider gap
/// go on at once; a duplicate of the held frame is still a duplicate.
#[test]
fn the_reorder_window_puts_a_reordered_pair_back_in_order() {
    let config = Config {
        reorder_window: Duration::from_millis(500),
        ..lossless()
    };
    let mut source = EpochSource::new(&epoch0(&[
        1, 2, 4, 3, 5, // a swapped pair
        7, 8, // 6 lost: 7 waits, 8 lets it go
        11, 9, 10, // a gap of two, filled in turn
        13, 13, 12, // the held frame duplicated (still held), then its predecessor
        15, 15, // 14 lost, the held frame duplicated, and the source ends: 15 goes on
    ]));
    source.pollable = true;
    let (got, s) = run_with(config.clone(), source);
    assert_eq!(got, vec![1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12, 13, 15], "{s}");
    assert_eq!((s.stale, s.duplicate), (0, 2), "{s}");
    // The same stream without the window: 3, 9 and 10 are stale.
    let (got, s) = run_with(
        config,
        EpochSource::new(&epoch0(&[1, 2, 4, 3, 5, 11, 9, 10])),
    );
    assert_eq!(got, vec![1, 2, 4, 5, 11], "{s}");
    assert_eq!(s.stale, 3, "{s}");
}

#[test]
fn numbers_compare_across_wrap_around() {
    // (`u32::MAX` itself is the test decoder's malformed marker.)
    let m = u32::MAX - 1;
    let (got, s) = run(&epoch0(&[m - 2, m - 1, m, 0, 1, m, 2]));
    assert_eq!(got, vec![m - 2, m - 1, m, 0, 1, 2], "{s}");
    assert_eq!(s.duplicate, 1, "{s}");
}

/// The scenario of the bug: N then N−1 back to back while the solver is busy. Latest wins by
/// frame number, not by arrival: N is solved, N−1 is stale (it used to supersede N).
#[test]
fn a_reordered_pair_keeps_the_newer_frame() {
    let (tx, rx) = unbounded();
    let (started_tx, started_rx) = bounded(1);
    let (go_tx, go_rx) = bounded(1);
    let solver = TestSolver::new(LAYOUT, Behaviour::GateFirst(started_tx, go_rx));
    let solved = solver.solved.clone();
    let frames = Arc::new(Mutex::new(Vec::new()));
    let sink = Box::new(RecordSink {
        frames: frames.clone(),
        delay: None,
    });
    let config = Config {
        deadline: Deadline::None,
        ..Config::default()
    };
    let mut p = Pipeline::spawn(
        config,
        ChannelSource(rx),
        TestDecoder { markers: 2 },
        solver,
        vec![sink],
    )
    .unwrap();
    tx.send(packet(1).to_vec()).unwrap();
    started_rx.recv_timeout(Duration::from_secs(10)).unwrap();
    tx.send(packet(10).to_vec()).unwrap();
    tx.send(packet(9).to_vec()).unwrap();
    let t = std::time::Instant::now();
    while p.stats().received < 3 {
        assert!(t.elapsed() < Duration::from_secs(10), "reader stuck");
        std::thread::sleep(Duration::from_millis(1));
    }
    go_tx.send(()).unwrap();
    drop(tx);
    let s = p.wait().unwrap();
    assert_eq!(*solved.lock().unwrap(), vec![1, 10], "{s}");
    // 9 never superseded anything: it was stale on arrival. (The emitter may still supersede
    // frame 1 by 10 when both are ready at once: latest wins there too.)
    assert_eq!(s.stale, 1, "{s}");
    assert!(s.superseded <= 1, "{s}");
    let got = frames.lock().unwrap().clone();
    assert!(got.windows(2).all(|w| w[1] > w[0]), "{got:?}");
    assert_eq!(got.last(), Some(&10), "{got:?}");
    assert_eq!(s.accounted(), s.received, "{s}");
}

/// A server restarted from frame 0 (numbers jump back by more than `restart_jump`): a new
/// order starts at once; a straggler of the old server that arrives after the jump is stale.
#[test]
fn numbers_from_scratch_start_a_new_epoch() {
    let mut script: Vec<u32> = (1..=300).collect();
    script.extend([1, 2, 299, 3, 3, 4]);
    let (got, s) = run(&epoch0(&script));
    let mut want: Vec<u32> = (1..=300).collect();
    want.extend([1, 2, 3, 4]);
    assert_eq!(got, want, "{s}");
    assert_eq!((s.epochs, s.stale, s.duplicate), (1, 1, 1), "{s}");
}

/// A small step back is reordering, not a restart — unless the source says its stream started
/// over (the NatNet client reconnected, a serial device was re-opened, a replay looped).
#[test]
fn the_source_epoch_starts_a_new_order() {
    let mut script = epoch0(&[1, 2, 3, 4, 5, 3]);
    script.extend([(1, 3), (1, 4), (1, 4), (2, 1)]);
    let (got, s) = run(&script);
    assert_eq!(got, vec![1, 2, 3, 4, 5, 3, 4, 1], "{s}");
    assert_eq!((s.epochs, s.stale, s.duplicate), (2, 0, 2), "{s}");
}

/// Every packet in exactly one bucket — the source's own refusals (foreign, before the server
/// info, truncated), the decoder's (malformed, control), the order's (duplicate, stale), the
/// solver's (failed), latest wins (superseded) and the sinks' (emitted) — at every snapshot,
/// and the sinks get the same counts ([`facebridge::pipeline::Sink::stats`]).
#[test]
fn every_bucket_adds_up_and_reaches_the_sinks() {
    let (tx, rx) = unbounded();
    let counts = Arc::new(Mutex::new(Vec::new()));
    let frames = Arc::new(Mutex::new(Vec::new()));
    let sinks: Vec<Box<dyn facebridge::pipeline::Sink + Send>> = vec![
        Box::new(RecordSink {
            frames: frames.clone(),
            delay: Some((40, Duration::from_millis(30))),
        }),
        Box::new(CountsSink {
            counts: counts.clone(),
        }),
    ];
    let config = Config {
        output_ring: 1,
        deadline: Deadline::None,
        stats_interval: Duration::from_millis(5),
        ..Config::default()
    };
    let mut p = Pipeline::spawn(
        config,
        ChannelSource(rx),
        TestDecoder { markers: 2 },
        TestSolver::new(LAYOUT, Behaviour::FailOn(vec![7])),
        sinks,
    )
    .unwrap();
    let mut sent = 0u64;
    let mut send = |pkt: Vec<u8>| {
        tx.send(pkt).unwrap();
        sent += 1;
    };
    for f in 1..=120u32 {
        send(packet(f).to_vec());
        match f % 20 {
            3 => send(rejected(b'f')),
            4 => send(rejected(b'u')),
            5 => send(rejected(b't')),
            6 => send(vec![0xab, 0xcd]), // too short for the test decoder: malformed
            7 => send(vec![1]),          // control
            8 => send(packet(f).to_vec()), // duplicate
            9 => send(packet(f + 2).to_vec()), // early: f + 1 is stale, f + 2 a duplicate
            _ => {}
        }
        if f % 10 == 0 {
            let s = p.stats();
            assert_eq!(s.accounted(), s.received, "{s}");
        }
        if f < 10 {
            // Let frame 7 reach the solver alone (it fails).
            std::thread::sleep(Duration::from_millis(3));
        }
    }
    drop(tx);
    let s = p.wait().unwrap();
    assert_eq!(s.received, sent, "{s}");
    assert_eq!(s.accounted(), s.received, "{s}");
    assert_eq!(s.in_flight, 0, "{s}");
    assert_eq!(s.foreign, 6, "{s}");
    assert_eq!(s.unlabeled, 6, "{s}");
    assert_eq!(s.malformed, 12, "{s}");
    assert_eq!(
        s.malformed_of(facebridge::pipeline::MalformedReason::Truncated),
        6,
        "{s}"
    );
    assert_eq!(s.control, 6, "{s}");
    assert_eq!((s.duplicate, s.stale), (12, 6), "{s}");
    assert!(s.failed <= 1 && s.emitted > 0 && s.superseded > 0, "{s}");
    let got = frames.lock().unwrap().clone();
    assert!(got.windows(2).all(|w| w[1] > w[0]), "{got:?}");
    let text = s.to_string();
    assert!(
        text.contains("malformed 12 [truncated 6, other 6]"),
        "{text}"
    );
    assert!(text.contains("foreign source 6"), "{text}");
    let seen = counts.lock().unwrap().clone();
    assert!(
        seen.len() >= 2,
        "stats reached the sinks {} times",
        seen.len()
    );
    for c in &seen {
        assert_eq!(c.accounted(), c.received, "{c:?}");
    }
    // The last hand-over is the final count.
    let mut last = *seen.last().unwrap();
    last.elapsed_ns = s.elapsed_ns;
    assert_eq!(last, s.counts, "{s}");
}
