//! The pipeline's replay modes: lossless (back-pressure, every frame in order) and the fixed
//! clock (every pipeline stamp is the frame's receive time).

#[path = "pipeline_support/mod.rs"]
mod support;

use std::sync::{Arc, Mutex};
use std::time::Duration;

use facebridge::pipeline::{
    ClockMode, Config, Deadline, PacketKind, PacketSource, Pipeline, PipelineError, Received, Sink,
    SinkError, SolvedFrame, SolvedLayout, SourceError,
};
use support::{packet, Behaviour, TestDecoder, TestSolver};

/// Frames `1..=count` back to back (as a replay at `--speed max`), `recv_ns` = 1 ms × n.
struct Burst {
    next: u32,
    count: u32,
}

impl PacketSource for Burst {
    fn next_packet(&mut self, buf: &mut [u8]) -> Result<Received, SourceError> {
        if self.next > self.count {
            return Err(SourceError::End);
        }
        buf[..4].copy_from_slice(&packet(self.next));
        let recv_ns = u64::from(self.next) * 1_000_000;
        self.next += 1;
        Ok(Received {
            len: 4,
            recv_ns,
            kind: PacketKind::Data,
        })
    }
}

/// Records every frame's number and stamps; slow on every 50th frame.
struct Stamps(Arc<Mutex<Vec<[u64; 7]>>>);

impl Sink for Stamps {
    fn emit(&mut self, f: &SolvedFrame) -> Result<(), SinkError> {
        if f.frame % 50 == 0 {
            std::thread::sleep(Duration::from_millis(5));
        }
        self.0.lock().unwrap().push([
            u64::from(f.frame),
            f.recv_ns,
            f.parsed_ns,
            f.solve_start_ns,
            f.solved_ns,
            f.deformed_ns,
            f.sent_ns,
        ]);
        Ok(())
    }
}

fn layout() -> SolvedLayout {
    SolvedLayout {
        points: 4,
        vertices: 16,
    }
}

fn run(config: Config, count: u32) -> (Vec<[u64; 7]>, facebridge::pipeline::Stats) {
    let seen = Arc::new(Mutex::new(Vec::new()));
    let slow: Vec<u32> = (1..=count).filter(|f| f % 30 == 0).collect();
    let p = Pipeline::spawn(
        config,
        Burst { next: 1, count },
        TestDecoder { markers: 3 },
        TestSolver::new(layout(), Behaviour::SlowOn(slow, Duration::from_millis(3))),
        vec![Box::new(Stamps(seen.clone()))],
    )
    .unwrap();
    let stats = p.wait().unwrap();
    let v = seen.lock().unwrap().clone();
    (v, stats)
}

#[test]
fn lossless_delivers_every_frame_in_order_under_a_slow_solver_and_sink() {
    let config = Config {
        deadline: Deadline::None,
        lossless: true,
        input_ring: 2,
        output_ring: 1,
        ..Config::default()
    };
    let count = 600;
    let (seen, stats) = run(config, count);
    let frames: Vec<u64> = seen.iter().map(|s| s[0]).collect();
    assert_eq!(frames, (1..=u64::from(count)).collect::<Vec<_>>());
    assert_eq!(stats.superseded, 0);
    assert_eq!(stats.late, 0);
    assert_eq!(stats.emitted, u64::from(count));
}

/// Lossless back-pressure parks instead of polling: a solver slower than the source (2 ms a
/// frame, a one-frame ring) keeps the reader waiting for room on nearly every frame; each wait
/// spins for at most `Config::wait_spin`, then parks until the solver takes a frame and
/// unparks it — about one park a wait (the wait before slept 50 µs at a time and polled ~40
/// times in 2 ms). The park timeout is long here, so a missed wake-up would show as a test
/// that takes seconds, and the counts as more parks.
#[test]
fn back_pressure_waits_park_until_the_other_side_makes_room() {
    let config = Config {
        deadline: Deadline::None,
        lossless: true,
        input_ring: 1,
        output_ring: 1,
        idle_park: Duration::from_millis(500),
        ..Config::default()
    };
    let count = 60u32;
    let seen = Arc::new(Mutex::new(Vec::new()));
    let started = std::time::Instant::now();
    let p = Pipeline::spawn(
        config,
        Burst { next: 1, count },
        TestDecoder { markers: 3 },
        TestSolver::new(
            layout(),
            Behaviour::SlowOn((1..=count).collect(), Duration::from_millis(2)),
        ),
        vec![Box::new(Stamps(seen.clone()))],
    )
    .unwrap();
    let stats = p.wait().unwrap();
    assert_eq!(stats.emitted, u64::from(count), "{stats}");
    assert!(stats.waits >= u64::from(count) / 2, "{stats:?}");
    assert!(
        stats.wait_parks <= 3 * stats.waits,
        "{} parks in {} waits",
        stats.wait_parks,
        stats.waits
    );
    // Generous: 60 frames of 2 ms and a 5 ms sink pause; a wake-up missed on every frame would
    // cost 60 × 500 ms.
    assert!(started.elapsed() < Duration::from_secs(20));
}

#[test]
fn latest_wins_without_lossless_supersedes_under_the_same_load() {
    // The contrast that shows why replay needs the lossless mode.
    let config = Config {
        deadline: Deadline::None,
        input_ring: 2,
        output_ring: 1,
        ..Config::default()
    };
    let (seen, stats) = run(config, 600);
    assert!(stats.superseded > 0, "{stats}");
    assert_eq!(seen.len() as u64, stats.emitted);
    assert!(stats.emitted < 600);
}

#[test]
fn fixed_clock_stamps_every_step_with_the_receive_time() {
    let config = Config {
        deadline: Deadline::None,
        lossless: true,
        clock: ClockMode::Fixed {
            unix_at_zero_ns: 1_700_000_000_000_000_000,
        },
        ..Config::default()
    };
    let (seen, stats) = run(config, 120);
    assert_eq!(seen.len(), 120);
    for s in &seen {
        assert_eq!(s[1], s[0] * 1_000_000);
        assert!(s[1..].iter().all(|&t| t == s[1]), "{s:?}");
    }
    // Latency histograms mix clocks under a fixed clock: not recorded.
    assert!(stats.latency.is_empty());
    let c = ClockMode::Fixed {
        unix_at_zero_ns: 1_000,
    };
    assert_eq!(c.unix_ns(234), 1_234);
    assert_eq!(c.stamp(77), 77);
}

#[test]
fn lossless_and_fixed_clock_require_no_deadline() {
    for config in [
        Config {
            lossless: true,
            ..Config::default()
        },
        Config {
            clock: ClockMode::Fixed { unix_at_zero_ns: 0 },
            deadline: Deadline::Fixed(5_000_000),
            ..Config::default()
        },
    ] {
        let err = Pipeline::spawn(
            config,
            Burst { next: 1, count: 1 },
            TestDecoder { markers: 1 },
            TestSolver::new(layout(), Behaviour::Fast),
            Vec::new(),
        )
        .err()
        .expect("refused");
        assert!(matches!(
            err,
            PipelineError::Config {
                field: "deadline",
                ..
            }
        ));
    }
}
