//! The serial reader over pseudo-terminal pairs (`serialport::TTYPort::pair`): frames arrive
//! byte-exact, garbage and split writes resynchronise, and a device that disappears and
//! reappears is reconnected to by itself.
//!
//! A pty master cannot be reopened once closed (a new pair gets a new slave path), so the
//! reconnection test stands a symlink in for a device node: the reader opens the symlink; the
//! test closes the first pair (the reader sees a hang-up), removes the link (opens fail with
//! `NotFound`, as for an unplugged USB adapter), then points it at a second pair's slave — the
//! reader must find it with its back-off and deliver the second device's frames.

use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread;
use std::time::{Duration, Instant};

use facebridge::io::serial::{LinkState, SerialConfig, SerialEvent, SerialReader};
use facebridge::pipeline::{PacketSource, SourceError};
use facebridge::wire::serial::{FrameRepr, MarkerRecord, Packet, MAX_FRAME_LEN, MAX_WIRE_LEN};
use serialport::{SerialPort, TTYPort};

fn markers(seq: u32) -> Vec<MarkerRecord> {
    (0..33u16)
        .map(|id| MarkerRecord {
            id,
            occluded: (seq + u32::from(id)) % 11 == 0,
            confidence: 200,
            position: [f32::from(id) * 0.01, 1.6 + seq as f32 * 1e-4, 0.1],
        })
        .collect()
}

fn wire(seq: u32) -> Vec<u8> {
    let m = markers(seq);
    let f = FrameRepr {
        sequence: seq,
        timestamp_us: u64::from(seq) * 4167,
        markers: &m,
    };
    let mut out = vec![0u8; MAX_WIRE_LEN];
    let n = f.emit(&mut out).unwrap();
    out.truncate(n);
    out
}

fn unstuffed(seq: u32) -> Vec<u8> {
    let m = markers(seq);
    let f = FrameRepr {
        sequence: seq,
        timestamp_us: u64::from(seq) * 4167,
        markers: &m,
    };
    let mut out = vec![0u8; f.frame_len()];
    f.emit_unstuffed(&mut out).unwrap();
    out
}

fn config(path: &str) -> SerialConfig {
    let mut c = SerialConfig::new(path, 115_200);
    c.read_timeout = Duration::from_millis(50);
    c.backoff_min = Duration::from_millis(10);
    c.backoff_max = Duration::from_millis(80);
    c
}

/// Collects `n` packets (ignoring timeouts and counted errors) within `limit`.
fn collect(reader: &mut SerialReader, n: usize, limit: Duration) -> Vec<Vec<u8>> {
    let end = Instant::now() + limit;
    let mut buf = vec![0u8; MAX_FRAME_LEN];
    let mut got = Vec::new();
    while got.len() < n && Instant::now() < end {
        match reader.next_packet(&mut buf) {
            Ok(rx) => got.push(buf[..rx.len].to_vec()),
            Err(
                SourceError::Timeout
                | SourceError::Rejected(_)
                | SourceError::Io { retry: true, .. },
            ) => {}
            Err(e) => panic!("unexpected source error {e}"),
        }
    }
    got
}

fn pair() -> (TTYPort, TTYPort, String) {
    let (master, slave) = TTYPort::pair().expect("pseudo-terminal pair");
    let name = slave.name().expect("pty slave has a path");
    (master, slave, name)
}

#[test]
fn frames_arrive_exactly() {
    let (mut master, _slave, path) = pair();
    let mut reader = SerialReader::open(config(&path)).unwrap();
    let writer = thread::spawn(move || {
        for seq in 0..200 {
            master.write_all(&wire(seq)).unwrap();
        }
        master.flush().ok();
        master
    });
    let got = collect(&mut reader, 200, Duration::from_secs(10));
    let _master = writer.join().unwrap();
    assert_eq!(got.len(), 200);
    for (seq, g) in got.iter().enumerate() {
        assert_eq!(g, &unstuffed(seq as u32), "frame {seq} differs");
        assert_eq!(Packet::new_checked(g).unwrap().sequence(), seq as u32);
    }
    let s = reader.stats();
    assert_eq!(s.frames.load(Ordering::Relaxed), 200);
    assert_eq!(s.lost_frames.load(Ordering::Relaxed), 0);
    assert_eq!(s.crc_errors.load(Ordering::Relaxed), 0);
    assert_eq!(s.state(), LinkState::Connected);
}

#[test]
fn garbage_and_split_writes_resynchronise() {
    let (mut master, _slave, path) = pair();
    let mut reader = SerialReader::open(config(&path)).unwrap();
    let writer = thread::spawn(move || {
        // Start mid-frame, as a reader joining a running device would.
        master.write_all(&wire(999)[20..]).unwrap();
        let mut x = 0x1234_5678u32;
        for seq in 0..100u32 {
            // Line noise between frames (zero bytes included), then the frame in uneven pieces.
            let noise: Vec<u8> = (0..(seq % 7) * 5)
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 17;
                    x ^= x << 5;
                    x as u8
                })
                .collect();
            master.write_all(&noise).unwrap();
            let w = wire(seq);
            let cut1 = (seq as usize * 37) % w.len();
            let cut2 = cut1 + (w.len() - cut1) / 2;
            for piece in [&w[..cut1], &w[cut1..cut2], &w[cut2..]] {
                master.write_all(piece).unwrap();
                master.flush().ok();
            }
            if seq % 10 == 0 {
                thread::sleep(Duration::from_millis(1));
            }
        }
        master
    });
    let got = collect(&mut reader, 100, Duration::from_secs(10));
    let _master = writer.join().unwrap();
    let seqs: Vec<u32> = got
        .iter()
        .map(|g| Packet::new_checked(g).unwrap().sequence())
        .collect();
    assert_eq!(seqs, (0..100).collect::<Vec<_>>());
    for (seq, g) in got.iter().enumerate() {
        assert_eq!(g, &unstuffed(seq as u32));
    }
    let s = reader.stats();
    let rejected = s.crc_errors.load(Ordering::Relaxed)
        + s.cobs_errors.load(Ordering::Relaxed)
        + s.malformed.load(Ordering::Relaxed)
        + s.oversize.load(Ordering::Relaxed);
    assert!(rejected > 0, "the noise was not counted");
    assert!(s.skipped_bytes.load(Ordering::Relaxed) > 0);
}

#[test]
fn reconnects_when_the_device_disappears_and_reappears() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("ttyFACE0");
    let link_str = link.to_str().unwrap().to_owned();

    let (mut master1, slave1, path1) = pair();
    std::os::unix::fs::symlink(&path1, &link).unwrap();
    let (tx, rx) = crossbeam_channel::bounded(64);
    let mut reader = SerialReader::open(config(&link_str))
        .unwrap()
        .with_events(tx);
    for seq in 0..5 {
        master1.write_all(&wire(seq)).unwrap();
    }
    let got = collect(&mut reader, 5, Duration::from_secs(5));
    assert_eq!(got.len(), 5);

    // Unplug: close the device (hang-up) and remove its node.
    drop(master1);
    drop(slave1);
    std::fs::remove_file(&link).unwrap();
    let mut buf = vec![0u8; MAX_FRAME_LEN];
    let end = Instant::now() + Duration::from_secs(5);
    let lost = loop {
        match reader.next_packet(&mut buf) {
            Err(SourceError::Io { kind, retry: true }) => break kind,
            Err(SourceError::Timeout) => assert!(Instant::now() < end, "loss not detected"),
            other => panic!("unexpected {other:?}"),
        }
    };
    assert_eq!(reader.stats().state(), LinkState::Reconnecting);
    // While the node is missing, the reader waits and reports Timeout, never blocking long.
    for _ in 0..5 {
        let t = Instant::now();
        assert_eq!(reader.next_packet(&mut buf), Err(SourceError::Timeout));
        assert!(t.elapsed() < Duration::from_millis(500));
    }
    assert!(reader.stats().open_failures.load(Ordering::Relaxed) >= 1);

    // Plug in again: a new device at the same path, streaming.
    let (mut master2, _slave2, path2) = pair();
    std::os::unix::fs::symlink(&path2, &link).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let stop2 = Arc::clone(&stop);
    let writer = thread::spawn(move || {
        let mut seq = 1000;
        while !stop2.load(Ordering::Relaxed) {
            // Write errors (the pty buffer full before the reader opens it) are expected.
            let _ = master2.write_all(&wire(seq));
            seq += 1;
            thread::sleep(Duration::from_millis(2));
        }
    });
    let got = collect(&mut reader, 20, Duration::from_secs(10));
    stop.store(true, Ordering::Relaxed);
    writer.join().unwrap();
    assert_eq!(got.len(), 20, "no frames after reconnecting");
    let seqs: Vec<u32> = got
        .iter()
        .map(|g| Packet::new_checked(g).unwrap().sequence())
        .collect();
    assert!(seqs.iter().all(|&s| s >= 1000), "{seqs:?}");
    assert!(seqs.windows(2).all(|w| w[1] > w[0]));
    assert_eq!(reader.stats().state(), LinkState::Connected);
    assert_eq!(reader.stats().disconnects.load(Ordering::Relaxed), 1);

    let events: Vec<SerialEvent> = rx.try_iter().collect();
    assert!(
        matches!(
            events.as_slice(),
            [
                SerialEvent::Lost { .. },
                SerialEvent::OpenFailed {
                    kind: std::io::ErrorKind::NotFound
                },
                SerialEvent::Connected { attempts },
            ] if *attempts > 1
        ),
        "events {events:?} (lost: {lost:?})"
    );
}
