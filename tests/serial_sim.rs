//! `facebridge-sim serial`: the serial device plays the NatNet simulator's performance
//! byte-deterministically, its faults cost only the frames they touch, and the binary streams
//! to a pseudo-terminal (via a `--link` symlink) that the serial reader can open.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use facebridge::io::serial::{SerialConfig, SerialReader};
use facebridge::pipeline::{PacketSource, SourceError};
use facebridge::sim::performance::{MarkerSample, Performance, PerformanceConfig};
use facebridge::sim::serial::{Faults, SerialSim};
use facebridge::wire::serial::{Accumulator, FeedResult, Packet, MAX_FRAME_LEN};

fn config(seed: u64) -> PerformanceConfig {
    PerformanceConfig {
        seed,
        rate_hz: 240.0,
        noise_mm: 0.2,
        occlusion: 0.05,
        head_motion: true,
        ..PerformanceConfig::default()
    }
}

fn sim(seed: u64, faults: Faults) -> SerialSim {
    SerialSim::new(Performance::load_ict(config(seed)).unwrap(), faults).unwrap()
}

/// Feeds `bytes` and returns the unstuffed frames and the number of rejected runs.
fn decode_all(acc: &mut Accumulator, bytes: &[u8], out: &mut Vec<Vec<u8>>) -> usize {
    let mut rest = bytes;
    let mut errors = 0;
    loop {
        match acc.feed(rest) {
            FeedResult::Consumed => return errors,
            FeedResult::Frame { packet, remaining } => {
                out.push(packet.as_bytes().to_vec());
                rest = remaining;
            }
            FeedResult::Error { remaining, .. } => {
                errors += 1;
                rest = remaining;
            }
        }
    }
}

#[test]
fn frames_carry_the_performance_in_natnet_order() {
    let mut s = sim(3, Faults::default());
    let mut perf = Performance::load_ict(config(3)).unwrap();
    let mut samples = vec![MarkerSample::default(); perf.marker_count()];
    assert_eq!(perf.marker_count(), 33);
    let mut acc = Accumulator::new();
    let mut occluded = 0;
    for n in 0..400u64 {
        let mut frames = Vec::new();
        assert_eq!(decode_all(&mut acc, s.next_bytes(), &mut frames), 0);
        assert_eq!(frames.len(), 1);
        let p = Packet::new_checked(&frames[0]).unwrap();
        assert_eq!(u64::from(p.sequence()), n);
        assert_eq!(p.timestamp_us(), (n as f64 * 1e6 / 240.0).round() as u64);
        perf.sample_into(n, &mut samples);
        for (i, (m, s)) in p.markers().zip(&samples).enumerate() {
            assert_eq!(usize::from(m.id), i, "id = performance (NatNet) order");
            assert_eq!(m.occluded, s.occluded);
            if s.occluded {
                occluded += 1;
                assert_eq!(m.confidence, 0);
            } else {
                assert_eq!(m.position, s.position.to_array());
                assert_eq!(m.confidence, 255);
            }
        }
    }
    assert!(occluded > 0, "occlusion 0.05 produced no occluded marker");
    assert_eq!(acc.counters().lost_frames, 0);
}

#[test]
fn byte_stream_is_deterministic_per_seed() {
    let faults = Faults {
        garbage: 0.2,
        drop: 0.001,
    };
    let (mut a, mut b, mut c) = (sim(5, faults), sim(5, faults), sim(6, faults));
    let mut differs = false;
    for _ in 0..100 {
        let x = a.next_bytes().to_vec();
        assert_eq!(x, b.next_bytes());
        differs |= x != c.next_bytes();
    }
    assert!(differs, "a different seed gave the same stream");
    assert_eq!(a.stats(), b.stats());
}

#[test]
fn garbage_costs_no_frame_and_drops_only_the_frames_they_hit() {
    let mut clean = sim(7, Faults::default());
    let want: Vec<Vec<u8>> = {
        let mut acc = Accumulator::new();
        let mut out = Vec::new();
        for _ in 0..500 {
            decode_all(&mut acc, clean.next_bytes(), &mut out);
        }
        out
    };
    // Garbage only: every frame survives (a leading delimiter isolates each frame).
    let mut g = sim(
        7,
        Faults {
            garbage: 0.5,
            drop: 0.0,
        },
    );
    let mut acc = Accumulator::new();
    let mut got = Vec::new();
    let mut errors = 0;
    for _ in 0..500 {
        errors += decode_all(&mut acc, g.next_bytes(), &mut got);
    }
    assert_eq!(got, want);
    assert!(g.stats().garbage_bytes > 0);
    assert!(errors > 0, "garbage bursts were not reported");
    // Drops too: what is recovered is exact, and most frames are recovered.
    let mut d = sim(
        7,
        Faults {
            garbage: 0.2,
            drop: 0.0002,
        },
    );
    let mut acc = Accumulator::new();
    let mut got = Vec::new();
    for _ in 0..500 {
        decode_all(&mut acc, d.next_bytes(), &mut got);
    }
    assert!(d.stats().dropped_bytes > 0);
    for f in &got {
        let seq = Packet::new_checked(f).unwrap().sequence() as usize;
        assert_eq!(f, &want[seq]);
    }
    assert!(
        got.len() >= 400,
        "only {} of 500 frames recovered",
        got.len()
    );
    let c = acc.counters();
    assert_eq!(c.frames as usize, got.len());
    assert!(c.lost_frames > 0 && c.crc_errors + c.cobs_errors > 0);
}

#[test]
fn binary_streams_to_a_pty_the_reader_opens() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("ttyFACE");
    let mut child = Command::new(env!("CARGO_BIN_EXE_facebridge-sim"))
        .args(["serial", "--rate", "250", "--frames", "400", "--seed", "9"])
        .args(["--garbage", "0.1", "--occlusion", "0.02", "--link"])
        .arg(&link)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    assert_eq!(line.trim_end(), link.to_str().unwrap());

    let mut cfg = SerialConfig::new(link.to_str().unwrap(), 921_600);
    cfg.read_timeout = Duration::from_millis(50);
    let mut reader = SerialReader::open(cfg).unwrap();
    let mut expect = SerialSim::new(
        Performance::load_ict(PerformanceConfig {
            seed: 9,
            rate_hz: 250.0,
            occlusion: 0.02,
            ..PerformanceConfig::default()
        })
        .unwrap(),
        Faults::default(),
    )
    .unwrap();
    let want: Vec<Vec<u8>> = {
        let mut acc = Accumulator::new();
        let mut out = Vec::new();
        for _ in 0..400 {
            decode_all(&mut acc, expect.next_bytes(), &mut out);
        }
        out
    };
    let mut buf = vec![0u8; MAX_FRAME_LEN];
    let mut got = Vec::new();
    let end = Instant::now() + Duration::from_secs(15);
    while Instant::now() < end {
        match reader.next_packet(&mut buf) {
            Ok(rx) => {
                let seq = Packet::new_checked(&buf[..rx.len]).unwrap().sequence();
                assert_eq!(&buf[..rx.len], &want[seq as usize][..]);
                got.push(seq);
                if seq == 399 {
                    break;
                }
            }
            Err(SourceError::Timeout) => {}
            // Garbage bursts are rejected frames (counted malformed by a pipeline); the
            // simulator exiting is a loss.
            Err(SourceError::Rejected(_) | SourceError::Io { retry: true, .. }) => {
                if child.try_wait().unwrap().is_some() && got.last() == Some(&399) {
                    break;
                }
            }
            Err(e) => panic!("{e}"),
        }
    }
    let status = child.wait().unwrap();
    assert!(status.success());
    assert!(got.windows(2).all(|w| w[1] > w[0]));
    // A frame the simulator could not write in time (the pty buffer full while this reader was
    // descheduled on a loaded machine) is counted as unsent by the simulator, not corrupted: every
    // frame that arrives is exact (asserted above). Demand most of them, not all.
    assert!(got.len() >= 340, "only {} of 400 frames", got.len());
    assert_eq!(got.last(), Some(&399), "the last frames were lost at exit");
    assert!(!link.exists(), "the --link symlink was not removed");
}
