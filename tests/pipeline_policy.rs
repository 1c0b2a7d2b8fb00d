//! Latest-wins, the frame deadline, the accounting invariant and shutdown, with synthetic
//! sources, solvers and sinks.

mod pipeline_support;

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crossbeam_channel::{bounded, unbounded};
use facebridge::pipeline::{Config, Deadline, Event, Pipeline, SolvedLayout, Stats};
use pipeline_support::*;

const LAYOUT: SolvedLayout = SolvedLayout {
    points: 33,
    vertices: 500,
};

fn wait_until(what: &str, mut cond: impl FnMut() -> bool) {
    let t = Instant::now();
    while !cond() {
        assert!(
            t.elapsed() < Duration::from_secs(10),
            "timed out waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
}

fn balanced(s: &Stats) {
    assert_eq!(s.accounted(), s.received, "books do not balance: {s}");
}

fn record_sink() -> (Box<RecordSink>, Arc<Mutex<Vec<u32>>>) {
    let frames = Arc::new(Mutex::new(Vec::new()));
    (
        Box::new(RecordSink {
            frames: frames.clone(),
            delay: None,
        }),
        frames,
    )
}

/// While the solver is stuck on frame 1, frames 2..=10 pile up in the ring; when it is free again
/// it solves frame 10 only and counts 2..=9 as superseded. (The emitter may in turn supersede
/// frame 1 by frame 10 if both are ready when it wakes: latest wins there too.)
#[test]
fn slow_solver_takes_the_newest_frame() {
    let (tx, rx) = unbounded();
    let (started_tx, started_rx) = bounded(1);
    let (go_tx, go_rx) = bounded(1);
    let solver = TestSolver::new(LAYOUT, Behaviour::GateFirst(started_tx, go_rx));
    let solved = solver.solved.clone();
    let (sink, emitted) = record_sink();
    let config = Config {
        input_ring: 16,
        deadline: Deadline::None,
        ..Config::default()
    };
    let mut p = Pipeline::spawn(
        config,
        ChannelSource(rx),
        TestDecoder { markers: 4 },
        solver,
        vec![sink],
    )
    .unwrap();
    tx.send(packet(1).to_vec()).unwrap();
    started_rx.recv_timeout(Duration::from_secs(10)).unwrap();
    for f in 2..=10 {
        tx.send(packet(f).to_vec()).unwrap();
    }
    wait_until("the reader to take all packets", || {
        p.stats().received == 10
    });
    let mid = p.stats();
    balanced(&mid);
    assert_eq!(mid.in_flight, 10, "{mid}");
    go_tx.send(()).unwrap();
    drop(tx);
    let s = p.wait().unwrap();
    assert_eq!(*solved.lock().unwrap(), vec![1, 10]);
    let emitted = emitted.lock().unwrap().clone();
    assert_eq!(emitted.last(), Some(&10), "{emitted:?}");
    assert_eq!(s.superseded + s.emitted, 10, "{s}");
    assert!(s.superseded >= 8, "{s}");
    assert_eq!(s.in_flight, 0, "{s}");
    balanced(&s);
}

/// A ring of 2 overflows while the solver is stuck: the reader never blocks, keeps the newest
/// frame staged, and frame 10 is still the last one solved.
#[test]
fn full_ring_never_loses_the_newest_frame() {
    let (tx, rx) = unbounded();
    let (started_tx, started_rx) = bounded(1);
    let (go_tx, go_rx) = bounded(1);
    let solver = TestSolver::new(LAYOUT, Behaviour::GateFirst(started_tx, go_rx));
    let solved = solver.solved.clone();
    let (sink, _) = record_sink();
    let config = Config {
        input_ring: 2,
        deadline: Deadline::None,
        ..Config::default()
    };
    let mut p = Pipeline::spawn(
        config,
        ChannelSource(rx),
        TestDecoder { markers: 4 },
        solver,
        vec![sink],
    )
    .unwrap();
    tx.send(packet(1).to_vec()).unwrap();
    started_rx.recv_timeout(Duration::from_secs(10)).unwrap();
    for f in 2..=10 {
        tx.send(packet(f).to_vec()).unwrap();
    }
    wait_until("the reader to take all packets", || {
        p.stats().received == 10
    });
    // 2 and 3 sit in the ring, 10 is staged, 4..=9 were replaced in the staging slot.
    let mid = p.stats();
    assert_eq!(mid.superseded, 6, "{mid}");
    balanced(&mid);
    go_tx.send(()).unwrap();
    drop(tx);
    let s = p.wait().unwrap();
    let solved = solved.lock().unwrap().clone();
    assert_eq!(solved.first(), Some(&1));
    assert_eq!(solved.last(), Some(&10), "{solved:?}");
    assert!(solved.len() <= 3, "{solved:?}");
    assert_eq!(s.emitted + s.superseded, 10, "{s}");
    balanced(&s);
}

/// Frame 10's solve takes longer than the deadline: it is dropped as late, and frame 11, which
/// arrived meanwhile, is solved and sent in time.
#[test]
fn frame_slowed_past_its_deadline_is_dropped_and_the_next_goes_out() {
    // Driven by the solver's progress, not by a paced clock, so a loaded machine cannot make
    // the frames around the slow one late: frame 10 takes 250 ms against a 100 ms deadline;
    // frame 11 is sent only once frame 10's solve has finished, so it has the whole deadline.
    let solver = TestSolver::new(
        LAYOUT,
        Behaviour::SlowOn(vec![10], Duration::from_millis(250)),
    );
    let solved = solver.solved.clone();
    let (sink, emitted) = record_sink();
    let config = Config {
        deadline: Deadline::Fixed(100_000_000),
        ..Config::default()
    };
    let (tx, rx) = unbounded();
    let p = Pipeline::spawn(
        config,
        ChannelSource(rx),
        TestDecoder { markers: 4 },
        solver,
        vec![sink],
    )
    .unwrap();
    let solved_has = |f: u32| solved.lock().unwrap().contains(&f);
    for f in 1..=11 {
        tx.send(packet(f).to_vec()).unwrap();
        wait_until(&format!("frame {f} solved"), || solved_has(f));
    }
    for f in 12..=20 {
        tx.send(packet(f).to_vec()).unwrap();
    }
    drop(tx);
    let s = p.wait().unwrap();
    let emitted = emitted.lock().unwrap().clone();
    assert!(!emitted.contains(&10), "{emitted:?}");
    assert!(emitted.contains(&11), "{emitted:?}");
    assert!(s.late >= 1, "{s}");
    assert_eq!(s.received, 20);
    balanced(&s);
    assert_eq!(s.in_flight, 0);
}

/// Frames that waited in the ring past their deadline are late when picked up, without a solve.
#[test]
fn frame_already_past_its_deadline_is_not_solved() {
    let (tx, rx) = unbounded();
    let (started_tx, started_rx) = bounded(1);
    let (go_tx, go_rx) = bounded(1);
    let solver = TestSolver::new(LAYOUT, Behaviour::GateFirst(started_tx, go_rx));
    let solved = solver.solved.clone();
    let (sink, _) = record_sink();
    let config = Config {
        deadline: Deadline::Fixed(10_000_000),
        ..Config::default()
    };
    let p = Pipeline::spawn(
        config,
        ChannelSource(rx),
        TestDecoder { markers: 4 },
        solver,
        vec![sink],
    )
    .unwrap();
    tx.send(packet(1).to_vec()).unwrap();
    started_rx.recv_timeout(Duration::from_secs(10)).unwrap();
    tx.send(packet(2).to_vec()).unwrap();
    std::thread::sleep(Duration::from_millis(40));
    go_tx.send(()).unwrap();
    drop(tx);
    let s = p.wait().unwrap();
    // Frame 1 finished 40 ms after its receive time, frame 2 was 40 ms old when picked up.
    assert_eq!(*solved.lock().unwrap(), vec![1]);
    assert_eq!((s.late, s.emitted), (2, 0), "{s}");
    balanced(&s);
}

/// The automatic deadline is the stream's measured frame period.
#[test]
fn auto_deadline_follows_the_stream_rate() {
    let solver = TestSolver::new(LAYOUT, Behaviour::Fast);
    let (sink, _) = record_sink();
    let p = Pipeline::spawn(
        Config::default(),
        PacedSource::new(30, Duration::from_millis(10)),
        TestDecoder { markers: 4 },
        solver,
        vec![sink],
    )
    .unwrap();
    let s = p.wait().unwrap();
    assert!(
        (7_000_000..20_000_000).contains(&s.period_ns),
        "measured period {} ns for a 10 ms stream",
        s.period_ns
    );
    assert_eq!(s.deadline_ns, s.period_ns);
    assert!(s.emitted >= 20, "{s}");
    balanced(&s);
}

/// Malformed, control, failed, superseded (slow sink) and emitted frames all add up, at every
/// snapshot while running and exactly after the end.
#[test]
fn every_packet_is_accounted_for() {
    let (tx, rx) = unbounded();
    let solver = TestSolver::new(LAYOUT, Behaviour::FailOn(vec![7, 8, 9]));
    let frames = Arc::new(Mutex::new(Vec::new()));
    let sink = Box::new(RecordSink {
        frames: frames.clone(),
        delay: Some((20, Duration::from_millis(30))),
    });
    let config = Config {
        output_ring: 2,
        deadline: Deadline::None,
        ..Config::default()
    };
    let mut p = Pipeline::spawn(
        config,
        ChannelSource(rx),
        TestDecoder { markers: 4 },
        solver,
        vec![sink],
    )
    .unwrap();
    let mut sent = 0u64;
    for f in 1..=300u32 {
        let pkt = match f % 50 {
            0 => vec![0xff; 4],    // malformed
            1 => vec![1],          // control
            2 => vec![0xab, 0xcd], // too short: malformed
            _ => packet(f).to_vec(),
        };
        tx.send(pkt).unwrap();
        sent += 1;
        if f <= 10 {
            // Let the failing frames 7..=9 reach the solver one by one instead of superseding
            // each other.
            wait_until("frame to be settled", || {
                let s = p.stats();
                s.received == sent && s.in_flight == 0
            });
        }
        if f % 10 == 0 {
            let s = p.stats();
            balanced(&s);
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    drop(tx);
    // Drain the events: every malformed packet and failed solve was reported (rate limit allows).
    let s = p.wait().unwrap();
    assert_eq!(s.received, sent);
    assert_eq!(s.malformed, 12, "{s}");
    assert_eq!(s.control, 6, "{s}");
    assert_eq!(s.failed, 3, "{s}");
    assert_eq!(s.in_flight, 0, "{s}");
    balanced(&s);
    assert!(s.emitted > 0 && !s.latency.is_empty(), "{s}");
    let text = s.to_string();
    assert!(text.contains("malformed 12"), "{text}");
}

/// Events carry the decoder's and solver's messages.
#[test]
fn errors_travel_as_events() {
    let (tx, rx) = unbounded();
    let solver = TestSolver::new(LAYOUT, Behaviour::FailOn(vec![3]));
    let (sink, _) = record_sink();
    let p = Pipeline::spawn(
        Config {
            deadline: Deadline::None,
            ..Config::default()
        },
        ChannelSource(rx),
        TestDecoder { markers: 1 },
        solver,
        vec![sink],
    )
    .unwrap();
    let events = p.events().clone();
    tx.send(vec![9, 9]).unwrap();
    tx.send(packet(3).to_vec()).unwrap();
    drop(tx);
    let _ = p.wait().unwrap();
    let got: Vec<Event> = events.try_iter().collect();
    let text: Vec<String> = got.iter().map(|e| e.to_string()).collect();
    assert!(
        text.iter()
            .any(|t| t == "packet 1 malformed: packet of 2 bytes, need 4"),
        "{text:?}"
    );
    assert!(
        text.iter()
            .any(|t| t == "frame 3: solve failed: frame 3 refused"),
        "{text:?}"
    );
    assert!(got.contains(&Event::SourceEnded), "{text:?}");
}

/// A stop request ends a pipeline whose source never ends; every thread exits and nothing stays
/// in flight.
#[test]
fn stop_shuts_everything_down() {
    let (tx, rx) = unbounded();
    let solver = TestSolver::new(LAYOUT, Behaviour::Fast);
    let (sink, _) = record_sink();
    let p = Pipeline::spawn(
        Config::default(),
        ChannelSource(rx),
        TestDecoder { markers: 4 },
        solver,
        vec![sink],
    )
    .unwrap();
    for f in 1..=50 {
        tx.send(packet(f).to_vec()).unwrap();
    }
    let stopper = p.stopper();
    let t = Instant::now();
    stopper.stop();
    let s = p.wait().unwrap();
    assert!(
        t.elapsed() < Duration::from_secs(2),
        "shutdown took {:?}",
        t.elapsed()
    );
    assert!(stopper.is_stopped());
    assert_eq!(s.in_flight, 0, "{s}");
    balanced(&s);
    drop(tx);
}

#[test]
fn bad_config_is_rejected_naming_the_field() {
    let (_tx, rx) = unbounded::<Vec<u8>>();
    let err = Pipeline::spawn(
        Config {
            input_ring: 0,
            ..Config::default()
        },
        ChannelSource(rx),
        TestDecoder { markers: 1 },
        TestSolver::new(LAYOUT, Behaviour::Fast),
        Vec::new(),
    )
    .err()
    .unwrap();
    assert_eq!(
        err.to_string(),
        "pipeline config: `input_ring` must be at least 1 frame"
    );
}

/// Records the name of the thread each frame's `emit` ran on.
struct ThreadSink(Arc<Mutex<Vec<String>>>);

impl facebridge::pipeline::Sink for ThreadSink {
    fn emit(
        &mut self,
        _frame: &facebridge::pipeline::SolvedFrame,
    ) -> Result<(), facebridge::pipeline::SinkError> {
        let name = std::thread::current().name().unwrap_or("?").to_owned();
        self.0.lock().unwrap().push(name);
        Ok(())
    }
}

/// `SinkThread::Auto` runs the sinks on the solver thread live (one hand-off a frame) and on
/// an emitter thread of their own in a lossless run; `Solver` and `Emitter` force either.
#[test]
fn the_sinks_run_where_sink_thread_says() {
    use facebridge::pipeline::SinkThread;
    let cases = [
        (SinkThread::Auto, false, "facebridge-solver"),
        (SinkThread::Auto, true, "facebridge-emitter"),
        (SinkThread::Solver, true, "facebridge-solver"),
        (SinkThread::Emitter, false, "facebridge-emitter"),
    ];
    for (sink_thread, lossless, want) in cases {
        let names = Arc::new(Mutex::new(Vec::new()));
        let p = Pipeline::spawn(
            Config {
                deadline: Deadline::None,
                lossless,
                sink_thread,
                ..Config::default()
            },
            PacedSource::new(20, Duration::from_millis(1)),
            TestDecoder { markers: 3 },
            TestSolver::new(LAYOUT, Behaviour::Fast),
            vec![Box::new(ThreadSink(names.clone()))],
        )
        .unwrap();
        assert_eq!(p.has_emitter_thread(), want == "facebridge-emitter");
        let s = p.wait().unwrap();
        balanced(&s);
        let names = names.lock().unwrap();
        assert!(!names.is_empty(), "{sink_thread:?}: nothing emitted: {s}");
        assert_eq!(names.len() as u64, s.emitted);
        assert!(
            names.iter().all(|n| n == want),
            "{sink_thread:?}, lossless {lossless}: {names:?}"
        );
    }
}
