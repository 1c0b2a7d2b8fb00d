//! The serial per-frame path allocates nothing: a counting global allocator counts allocations
//! on the measuring thread while (a) frames are emitted and fed through the accumulator in
//! memory, and (b) a `SerialReader` reads thousands of frames from a pseudo-terminal and a
//! `SerialDecoder` turns them into `MarkerFrame`s.

mod common;

use std::io::Write;
use std::thread;
use std::time::{Duration, Instant};

use common::alloc;
use facebridge::io::serial::{SerialConfig, SerialDecoder, SerialReader};
use facebridge::pipeline::{Decoded, FrameDecoder, MarkerFrame, PacketSource, SourceError};
use facebridge::wire::serial::{
    Accumulator, FeedResult, FrameRepr, MarkerRecord, MAX_FRAME_LEN, MAX_WIRE_LEN,
};
use serialport::{SerialPort, TTYPort};

fn markers() -> [MarkerRecord; 33] {
    let mut m = [MarkerRecord::default(); 33];
    for (i, r) in m.iter_mut().enumerate() {
        r.id = i as u16;
        r.confidence = 255;
        r.position = [i as f32 * 0.01, 1.6, 0.1];
    }
    m
}

#[test]
fn emit_and_feed_do_not_allocate() {
    let m = markers();
    let mut acc = Box::new(Accumulator::new());
    let mut wire = vec![0u8; MAX_WIRE_LEN];
    let mut frames = 0u32;
    let before = alloc::this_thread();
    for seq in 0..5000u32 {
        let f = FrameRepr {
            sequence: seq,
            timestamp_us: u64::from(seq),
            markers: &m,
        };
        let n = f.emit(&mut wire).unwrap();
        // Split each frame across two feeds, as reads do.
        let (a, b) = wire[..n].split_at(n / 3);
        for part in [a, b] {
            let mut rest = part;
            loop {
                match acc.feed(rest) {
                    FeedResult::Consumed => break,
                    FeedResult::Frame { packet, remaining } => {
                        frames += u32::from(packet.marker_count() == 33);
                        rest = remaining;
                    }
                    FeedResult::Error { remaining, .. } => rest = remaining,
                }
            }
        }
    }
    assert_eq!(frames, 5000);
    assert_eq!(alloc::this_thread() - before, 0);
}

#[test]
fn reader_and_decoder_do_not_allocate_per_frame() {
    let (mut master, _slave) = TTYPort::pair().unwrap();
    let path = _slave.name().unwrap();
    let mut config = SerialConfig::new(path, 115_200);
    config.read_timeout = Duration::from_millis(50);
    let mut reader = SerialReader::open(config).unwrap();
    let mut decoder = SerialDecoder::new();
    const N: u32 = 3000;
    let writer = thread::spawn(move || {
        let m = markers();
        let mut wire = vec![0u8; MAX_WIRE_LEN];
        for seq in 0..N {
            let n = FrameRepr {
                sequence: seq,
                timestamp_us: u64::from(seq) * 1000,
                markers: &m,
            }
            .emit(&mut wire)
            .unwrap();
            master.write_all(&wire[..n]).unwrap();
        }
        master
    });
    let mut buf = vec![0u8; MAX_FRAME_LEN];
    let mut frame = Box::new(MarkerFrame::default());
    let mut got = 0u32;
    let mut counted = 0u64;
    let mut before = 0u64;
    let end = Instant::now() + Duration::from_secs(20);
    while got < N && Instant::now() < end {
        // Warm-up: the first frames may meet lazily initialised state (tracing callsites).
        if got == 10 {
            before = alloc::this_thread();
        }
        match reader.next_packet(&mut buf) {
            Ok(rx) => {
                frame.clear();
                let d = decoder.decode(&buf[..rx.len], &rx, &mut frame).unwrap();
                assert_eq!(d, Decoded::Frame);
                assert_eq!(frame.frame, got);
                assert_eq!(frame.len(), 33);
                got += 1;
            }
            Err(SourceError::Timeout) => {}
            Err(e) => panic!("{e}"),
        }
        if got == N {
            counted = alloc::this_thread() - before;
        }
    }
    let _master = writer.join().unwrap();
    assert_eq!(got, N);
    assert_eq!(counted, 0, "allocations on the per-frame path");
}

/// `run --serial`'s per-frame work after the read: the bridge's enum decoder (serial variant,
/// with an id table) and the real ICT solver (stabilise, RBF, LBS) on the simulator's frames.
#[test]
fn bridge_decoder_and_solver_on_serial_frames_do_not_allocate() {
    use facebridge::bridge::config::shipped_rig;
    use facebridge::bridge::{BridgeDecoder, BridgeSolver, SolverOptions};
    use facebridge::pipeline::{PacketKind, Received, SolvedFrame, Solver};
    use facebridge::rig::Rig;
    use facebridge::sim::performance::{Performance, PerformanceConfig};
    use facebridge::sim::serial::{Faults, SerialSim};

    let rig = Rig::load(&shipped_rig("ict")).unwrap();
    let mut solver = BridgeSolver::new(&rig, &rig, SolverOptions::default()).unwrap();
    let perf = Performance::load_ict(PerformanceConfig {
        head_motion: true,
        noise_mm: 0.2,
        occlusion: 0.05,
        ..PerformanceConfig::default()
    })
    .unwrap();
    let mut sim = SerialSim::new(perf, Faults::default()).unwrap();
    // Identity written as a table, so the table lookup is what runs.
    let table: Vec<Option<u16>> = (0..33).map(Some).collect();
    let mut decoder = BridgeDecoder::Serial(SerialDecoder::with_table(&table));
    let mut acc = Accumulator::new();
    let mut raw = vec![0u8; MAX_FRAME_LEN];
    let mut frame = MarkerFrame::default();
    let mut out = SolvedFrame::new(solver.layout());
    let (mut before, mut solved) = (0, 0u32);
    for n in 0..2_000u32 {
        if n == 10 {
            before = alloc::this_thread();
        }
        let len = match acc.feed(sim.next_bytes()) {
            FeedResult::Frame { packet, .. } => {
                let b = packet.as_bytes();
                raw[..b.len()].copy_from_slice(b);
                b.len()
            }
            _ => panic!("frame {n} not decoded"),
        };
        let rx = Received {
            len,
            recv_ns: 0,
            kind: PacketKind::Data,
        };
        frame.clear();
        assert_eq!(
            decoder.decode(&raw[..len], &rx, &mut frame),
            Ok(Decoded::Frame)
        );
        if solver.solve_into(&frame, &mut out).is_ok() {
            solved += 1;
        }
    }
    assert!(solved > 1_900, "{solved}");
    assert_eq!(
        alloc::this_thread() - before,
        0,
        "allocations on the per-frame path"
    );
}
