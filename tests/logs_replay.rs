//! Replay: loading logs and real captures, timing at speed 1 / N / max, loop, from/to, the
//! fixed (log) clock's determinism, and damaged logs.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use facebridge::io::record::{LogChannel, LogConfig, LogWriter, NatNetInterface};
use facebridge::io::replay::{LoadOptions, Replay, ReplayClock, ReplayLog, ReplayOptions, Speed};
use facebridge::pipeline::{PacketKind, PacketSource, SourceError};
use facebridge::wire::natnet::{FrameOfData, FrameRepr, Sender, ServerInfo, Version};

const V: Version = Version::new(3, 0);
const T0: Duration = Duration::from_secs(1_700_000_000);

/// Writes a log: server info at t=0, then `frames` frames every `step`.
fn write_log(dir: &Path, frames: i32, step: Duration) -> PathBuf {
    let path = dir.join("take.pcapng");
    let config = LogConfig::natnet(NatNetInterface::loopback("natnet 127.0.0.1:1510 unicast"));
    let mut w = LogWriter::create(&path, &config).unwrap();
    let mut buf = vec![0u8; 4096];
    let info = ServerInfo {
        sender: Sender::new("Motive", [3, 0, 0, 0]),
        ext: None,
    };
    let n = info.emit(&mut buf).unwrap();
    w.write_packet(LogChannel::NatNet, PacketKind::Command, T0, &buf[..n], None)
        .unwrap();
    for i in 0..frames {
        let f = FrameRepr::new(V, i);
        let n = f.emit(&mut buf).unwrap();
        let t = T0 + step * (i as u32 + 1);
        w.write_packet(LogChannel::NatNet, PacketKind::Data, t, &buf[..n], None)
            .unwrap();
    }
    w.into_inner().unwrap();
    path
}

fn load(path: &Path) -> Arc<ReplayLog> {
    Arc::new(ReplayLog::load(path, LoadOptions::default()).expect("load"))
}

/// Drains a replay: (kind, frame number or -1 for control, recv_ns, bytes).
fn drain(replay: &mut Replay, limit: usize) -> Vec<(PacketKind, i32, u64, Vec<u8>)> {
    let mut buf = vec![0u8; 65536];
    let mut out = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(20);
    while out.len() < limit && Instant::now() < deadline {
        match replay.next_packet(&mut buf) {
            Ok(rx) => {
                let bytes = buf[..rx.len].to_vec();
                let n = match rx.kind {
                    PacketKind::Data => FrameOfData::parse(&bytes, V).unwrap().frame_number(),
                    PacketKind::Command => -1,
                };
                out.push((rx.kind, n, rx.recv_ns, bytes));
            }
            Err(SourceError::Timeout) => {}
            Err(SourceError::End) => break,
            Err(e) => panic!("{e}"),
        }
    }
    out
}

fn opts(speed: Speed) -> ReplayOptions {
    ReplayOptions {
        speed,
        ..ReplayOptions::default()
    }
}

#[test]
fn loads_kinds_times_and_version() {
    let dir = tempfile::tempdir().unwrap();
    let log = load(&write_log(dir.path(), 20, Duration::from_millis(10)));
    assert_eq!(log.natnet_version(), Some(V));
    assert_eq!(log.packets().len(), 21);
    assert_eq!(log.packets()[0].kind, PacketKind::Command);
    assert!(log.packets()[1..]
        .iter()
        .all(|p| p.kind == PacketKind::Data));
    assert_eq!(log.packets()[5].t_ns, 50_000_000);
    assert_eq!(log.duration_ns(), 200_000_000);
    assert!(log.stopped().is_none());
}

#[test]
fn speed_one_follows_the_recorded_timing() {
    let dir = tempfile::tempdir().unwrap();
    let log = load(&write_log(dir.path(), 30, Duration::from_millis(10)));
    let mut r = Replay::new(log, opts(Speed::Realtime(1.0)));
    let start = Instant::now();
    let mut buf = vec![0u8; 65536];
    let mut arrivals = Vec::new();
    loop {
        match r.next_packet(&mut buf) {
            Ok(_) => arrivals.push(start.elapsed()),
            Err(SourceError::Timeout) => {}
            Err(SourceError::End) => break,
            Err(e) => panic!("{e}"),
        }
    }
    assert_eq!(arrivals.len(), 31);
    // Never early: packet k (k ≥ 1) is due at k × 10 ms.
    for (k, a) in arrivals.iter().enumerate() {
        assert!(
            *a + Duration::from_millis(1) >= Duration::from_millis(10 * k as u64),
            "packet {k} at {a:?}"
        );
    }
    let total = *arrivals.last().unwrap();
    // Tolerant upper bound for a loaded 2-core machine.
    assert!(total < Duration::from_millis(1500), "took {total:?}");
}

#[test]
fn speed_n_is_n_times_faster_and_max_does_not_wait() {
    let dir = tempfile::tempdir().unwrap();
    let log = load(&write_log(dir.path(), 40, Duration::from_millis(10)));
    let time = |speed| {
        let mut r = Replay::new(log.clone(), opts(speed));
        let start = Instant::now();
        let got = drain(&mut r, usize::MAX);
        assert_eq!(got.len(), 41);
        start.elapsed()
    };
    let fast = time(Speed::Realtime(4.0));
    assert!(
        fast >= Duration::from_millis(99),
        "4x took {fast:?} (≥ 100 ms expected)"
    );
    assert!(fast < Duration::from_millis(1000), "4x took {fast:?}");
    let max = time(Speed::Max);
    assert!(max < Duration::from_millis(100), "max took {max:?}");
}

#[test]
fn max_wait_bounds_a_single_call() {
    let dir = tempfile::tempdir().unwrap();
    // Frames 2 s apart: each call must come back within max_wait with Timeout meanwhile.
    let log = load(&write_log(dir.path(), 2, Duration::from_secs(2)));
    let mut o = opts(Speed::Realtime(1.0));
    o.max_wait = Duration::from_millis(50);
    let mut r = Replay::new(log, o);
    let mut buf = vec![0u8; 65536];
    assert!(r.next_packet(&mut buf).is_ok()); // server info at t = 0
    let t = Instant::now();
    assert_eq!(r.next_packet(&mut buf), Err(SourceError::Timeout));
    assert!(t.elapsed() < Duration::from_millis(1000));
}

#[test]
fn loop_repeats_the_window_with_monotonic_log_times() {
    let dir = tempfile::tempdir().unwrap();
    let log = load(&write_log(dir.path(), 10, Duration::from_millis(10)));
    let mut o = opts(Speed::Max);
    o.looped = true;
    o.clock = ReplayClock::Log;
    let mut r = Replay::new(log, o);
    let got = drain(&mut r, 11 * 3 + 4);
    assert_eq!(got.len(), 37);
    let numbers: Vec<i32> = got.iter().map(|g| g.1).collect();
    let pass: Vec<i32> = std::iter::once(-1).chain(0..10).collect();
    assert_eq!(&numbers[..11], &pass[..]);
    assert_eq!(&numbers[11..22], &pass[..]);
    assert_eq!(&numbers[22..33], &pass[..]);
    for w in got.windows(2) {
        assert!(
            w[1].2 >= w[0].2,
            "log clock went back: {} -> {}",
            w[0].2,
            w[1].2
        );
    }
    // Pass 2 starts one pass length after pass 1.
    assert_eq!(got[11].2 - got[0].2, r.pass_ns());
    assert_eq!(
        r.progress()
            .passes
            .load(std::sync::atomic::Ordering::Relaxed),
        3
    );
}

#[test]
fn from_to_window_keeps_the_handshake() {
    let dir = tempfile::tempdir().unwrap();
    let log = load(&write_log(dir.path(), 50, Duration::from_millis(10)));
    let mut o = opts(Speed::Max);
    o.from = Some(Duration::from_millis(200)); // frame 19 is at 200 ms
    o.to = Some(Duration::from_millis(300)); // exclusive: frame 29 is at 300 ms
    o.clock = ReplayClock::Log;
    let mut r = Replay::new(log, o);
    let got = drain(&mut r, usize::MAX);
    let numbers: Vec<i32> = got.iter().map(|g| g.1).collect();
    let want: Vec<i32> = std::iter::once(-1).chain(19..29).collect();
    assert_eq!(numbers, want, "server info first, then the window");
    // Log clock: relative to `from`.
    assert_eq!(got[0].2, 0);
    assert_eq!(got[1].2, 0);
    assert_eq!(got[2].2, 10_000_000);
}

#[test]
fn the_fixed_clock_makes_replays_identical() {
    let dir = tempfile::tempdir().unwrap();
    let log = load(&write_log(dir.path(), 100, Duration::from_micros(4167)));
    let run = |speed| {
        let mut o = opts(speed);
        o.clock = ReplayClock::Log;
        o.looped = true;
        drain(&mut Replay::new(log.clone(), o), 250)
    };
    let a = run(Speed::Max);
    let b = run(Speed::Max);
    let c = run(Speed::Realtime(50.0));
    assert_eq!(a.len(), 250);
    assert_eq!(a, b, "two replays under the log clock differ");
    assert_eq!(
        a, c,
        "the speed changes what the pipeline sees under the log clock"
    );
}

#[test]
fn a_damaged_log_replays_up_to_the_damage() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_log(dir.path(), 30, Duration::from_millis(10));
    let full = ReplayLog::load(&path, LoadOptions::default()).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let mut checked = 0;
    for cut in (200..bytes.len()).step_by(97) {
        let p = dir.path().join("cut.pcapng");
        std::fs::write(&p, &bytes[..cut]).unwrap();
        match ReplayLog::load(&p, LoadOptions::default()) {
            Ok(log) => {
                let n = log.packets().len();
                assert!(n <= full.packets().len());
                // Everything before the damage is there, byte for byte.
                for (a, b) in log.packets().iter().zip(full.packets()) {
                    assert_eq!(log.bytes(a), full.bytes(b));
                    assert_eq!(a.t_ns, b.t_ns);
                }
                if cut < bytes.len() {
                    let s = log.stopped().expect("a cut log says where it stopped");
                    assert!(
                        s.offset <= cut as u64,
                        "stopped at {} past the cut {cut}",
                        s.offset
                    );
                    assert!(s.offset > 0);
                    // At most the one record cut in half is missing.
                    assert!(
                        n + 1 >= s.records_read,
                        "{n} packets, {} records",
                        s.records_read
                    );
                }
                // And it replays.
                let mut r = Replay::new(Arc::new(log), opts(Speed::Max));
                assert_eq!(drain(&mut r, usize::MAX).len(), n);
                checked += 1;
            }
            // Cut before the first packet: an error naming the damage.
            Err(e) => assert!(e.to_string().contains("damaged"), "{e}"),
        }
    }
    assert!(checked > 20);
}

#[test]
fn replays_a_real_motive_capture() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/natnet/motive-2.1.0-natnet-3.0-session.pcapng");
    let log = load(&path);
    assert_eq!(log.natnet_version(), Some(Version::new(3, 0)));
    let stats = log.stats();
    assert!(
        stats.client_requests > 0,
        "the client's requests are skipped: {stats:?}"
    );
    let data = log
        .packets()
        .iter()
        .filter(|p| p.kind == PacketKind::Data)
        .count();
    let command = log.packets().len() - data;
    assert!(data > 100, "{data} data packets");
    assert!(command > 0);
    // Every data packet decodes as NatNet 3.0 (reassembled where it was fragmented).
    let mut frames = 0;
    for p in log.packets().iter().filter(|p| p.kind == PacketKind::Data) {
        if FrameOfData::parse(log.bytes(p), Version::new(3, 0)).is_ok() {
            frames += 1;
        }
    }
    assert_eq!(frames, data);
    let mut r = Replay::new(log.clone(), opts(Speed::Max));
    assert_eq!(drain(&mut r, usize::MAX).len(), log.packets().len());
}
