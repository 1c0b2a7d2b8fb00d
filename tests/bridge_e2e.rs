//! Simulator → bridge → OSC receiver on loopback (127.0.0.1, ephemeral ports, bounded
//! durations). Criteria are computed over what was actually sent and kept generous: these run in
//! debug builds on two busy cores.

mod common;

use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::bridge::relaxed;
use common::jsonl::{json_vec3, read_jsonl};
use common::udp::process_udp_drops;
use facebridge::bridge::receiver::OscReceiver;
use facebridge::bridge::run::pipeline_config;
use facebridge::bridge::{Bridge, BridgeConfig, BridgeSolver, RawConfig};
use facebridge::pipeline::{Deadline, MarkerFrame, SolvedFrame, SolvedLayout, Solver, Stats};
use facebridge::sim::natnet::{SimConfig, SimHandle, SimServer, Transport};

fn sim(rate: f64) -> SimHandle {
    SimServer::spawn(SimConfig {
        rate_hz: rate,
        transport: Transport::Unicast,
        ..SimConfig::default()
    })
    .unwrap()
}

fn config(sim: &SimHandle, osc: &[String], files: &[String]) -> BridgeConfig {
    common::bridge::unicast_config(sim.command_addr(), osc, files)
}

fn run_for(bridge: Bridge, d: Duration) -> Stats {
    run_for_counting_drops(bridge, d).0
}

/// Runs the bridge for `d`; also returns the datagrams the kernel dropped on this process's
/// sockets (simulator, bridge, receiver) up to just before the bridge's sockets close.
fn run_for_counting_drops(bridge: Bridge, d: Duration) -> (Stats, u64) {
    let end = Instant::now() + d;
    while Instant::now() < end {
        std::thread::sleep(Duration::from_millis(20));
        assert!(!bridge.pipeline.is_finished(), "bridge stopped by itself");
    }
    let drops = process_udp_drops();
    (bridge.stop().unwrap(), drops)
}

#[test]
fn at_240_hz_frames_arrive_complete_in_order_and_equal_the_file_sink() {
    let sim = sim(240.0);
    let rx = OscReceiver::spawn(([127, 0, 0, 1], 0).into(), "/facebridge", true, true).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let jsonl = dir.path().join("frames.jsonl");
    let cfg = config(
        &sim,
        &[format!("{}=mesh", rx.local_addr())],
        &[format!("jsonl:{}", jsonl.display())],
    );
    let bridge = Bridge::start_natnet_with(&cfg, relaxed(&cfg), |s| s).unwrap();
    let names = bridge.fp_names.clone();
    let files = bridge.counters.files[0].clone();
    let (stats, input_drops) = run_for_counting_drops(bridge, Duration::from_secs(3));
    let sent = sim.stop().unwrap().frames_sent;
    std::thread::sleep(Duration::from_millis(200));
    let rc = rx.counters();
    // The receiver's socket is still open: its drops are counted too.
    let drops = process_udp_drops().max(input_drops);
    let (frames, order) = rx.stop();

    assert_eq!(stats.received, stats.accounted(), "{stats}");
    // Enough frames to compare (the simulator sends ~720). How many the bridge emits on two
    // busy cores in a debug build is throughput, which the bench measures, not this test: the
    // rest (superseded, late) is counted and checked by `accounted` above.
    assert!(stats.emitted >= 50, "{stats}");
    // Sim → bridge: nearly everything the simulator sent was received and decoded (the few
    // frames before the model definitions are counted as awaiting them; latest-wins may
    // supersede some on a loaded machine, every one counted).
    // On a loaded machine a thread that is not scheduled for longer than its socket buffer
    // lasts loses datagrams; the kernel counts those drops, and only loss beyond them is ours.
    let frames_in = stats.received - stats.control;
    assert!(
        frames_in as f64 >= 0.95 * sent as f64 - drops as f64,
        "sim sent {sent}, bridge received {frames_in}, kernel drops {drops}: {stats}"
    );
    assert_eq!(stats.failed, 0, "{stats}");
    // Bridge → receiver: ≥ 99% of the frames the bridge emitted arrived complete, in order.
    let complete = rc.complete.load(Ordering::Relaxed);
    assert!(
        complete as f64 >= 0.99 * stats.emitted as f64 - drops as f64,
        "emitted {}, complete {complete}, incomplete {}, kernel drops {drops}",
        stats.emitted,
        rc.incomplete.load(Ordering::Relaxed)
    );
    assert_eq!(rc.out_of_order.load(Ordering::Relaxed), 0);
    assert!(order.windows(2).all(|w| w[0] < w[1]));

    // OSC values equal the file sink's for the same frames, exactly.
    let lines = read_jsonl(&jsonl);
    assert_eq!(lines.len() as u64, files.written.load(Ordering::Relaxed));
    let mut compared = 0;
    for (n, f) in &frames {
        let Some(line) = lines.get(n) else { continue };
        for (name, p) in names.iter().zip(&f.points) {
            assert_eq!(json_vec3(&line["points"][name]), *p, "frame {n} {name}");
        }
        assert_eq!(
            f.vertices.len(),
            9409 + 3894 + 2046 + 684 + 582,
            "the mask, the jaw, the mouth socket, the upper lashes and the eye sockets"
        );
        assert!(f.vertices.iter().all(|v| v.is_finite()));
        compared += 1;
    }
    assert!(compared as f64 >= 0.9 * frames.len() as f64, "{compared}");
}

#[test]
fn obj_sink_vertices_equal_the_osc_mesh() {
    let sim = sim(20.0);
    let rx = OscReceiver::spawn(([127, 0, 0, 1], 0).into(), "/facebridge", true, true).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(
        &sim,
        &[format!("{}=mesh", rx.local_addr())],
        &[format!("obj:{}", dir.path().join("obj").display())],
    );
    let bridge = Bridge::start_natnet_with(&cfg, relaxed(&cfg), |s| s).unwrap();
    let mask = bridge.mask.clone();
    // The face mask, ICT's lower teeth, gums and tongue, which turn with the jaw by default, and
    // its mouth socket, which follows the lips and the jaw, its upper lashes, which turn with the
    // lids, and its eye sockets, which follow the lid rims.
    assert_eq!(mask.len(), 9409 + 3894 + 2046 + 684 + 582);
    assert!(mask.contains(&20300));
    let stats = run_for(bridge, Duration::from_millis(1500));
    sim.stop().unwrap();
    std::thread::sleep(Duration::from_millis(100));
    let (frames, _) = rx.stop();
    assert!(stats.emitted >= 5, "{stats}");
    let mut compared = 0;
    for (n, f) in frames.iter().take(4) {
        let p = dir
            .path()
            .join("obj")
            .join(facebridge::io::files::obj_file_name(*n));
        let Ok(text) = std::fs::read_to_string(&p) else {
            continue;
        };
        let mesh = facebridge::rig::Mesh::parse_obj(&text).unwrap();
        for (&v, q) in mask.iter().zip(&f.vertices) {
            assert_eq!(mesh.positions[v as usize], *q, "frame {n} vertex {v}");
        }
        compared += 1;
    }
    assert!(
        compared >= 2,
        "only {compared} OBJ files matched OSC frames"
    );
}

/// Sleeps past the deadline on one chosen frame number; otherwise the real solver.
struct SlowOnce {
    inner: BridgeSolver,
    slow_at: u32,
    slowed: Arc<AtomicU32>,
}

impl Solver for SlowOnce {
    type Error = <BridgeSolver as Solver>::Error;
    fn layout(&self) -> SolvedLayout {
        self.inner.layout()
    }
    fn solve_into(
        &mut self,
        input: &MarkerFrame,
        out: &mut SolvedFrame,
    ) -> Result<(), Self::Error> {
        if self.slowed.load(Ordering::Relaxed) == 0 && input.frame >= self.slow_at {
            self.slowed.store(input.frame, Ordering::Relaxed);
            std::thread::sleep(Duration::from_millis(400));
        }
        self.inner.solve_into(input, out)
    }
}

#[test]
fn a_frame_slowed_past_its_deadline_is_dropped_and_counted_and_the_next_arrives() {
    let sim = sim(60.0);
    let rx = OscReceiver::spawn(([127, 0, 0, 1], 0).into(), "/facebridge", false, true).unwrap();
    let cfg = config(&sim, &[format!("{}=points", rx.local_addr())], &[]);
    let mut p = pipeline_config(&cfg);
    p.deadline = Deadline::Fixed(150_000_000);
    let slowed = Arc::new(AtomicU32::new(0));
    let sl = slowed.clone();
    let bridge = Bridge::start_natnet_with(&cfg, p, move |s| SlowOnce {
        inner: s,
        slow_at: 30,
        slowed: sl,
    })
    .unwrap();
    let stats = run_for(bridge, Duration::from_millis(2500));
    sim.stop().unwrap();
    std::thread::sleep(Duration::from_millis(100));
    let (frames, _) = rx.stop();
    assert!(stats.late >= 1, "{stats}");
    assert_eq!(stats.received, stats.accounted(), "{stats}");
    // The slowed frame never reached the receiver; frames after it did.
    let slowed = slowed.load(Ordering::Relaxed);
    assert!(slowed > 0);
    assert!(!frames.contains_key(&slowed));
    let after = frames.keys().filter(|&&n| n > slowed).count();
    assert!(after >= 20, "{after} frames after the slow one: {stats}");
}

#[test]
fn an_absent_osc_receiver_does_not_stop_the_bridge() {
    let sim = sim(120.0);
    // A port that was bound and released: nobody listens there.
    let dead = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let jsonl = dir.path().join("f.jsonl");
    let cfg = config(
        &sim,
        &[format!("{dead}=mesh")],
        &[format!("jsonl:{}", jsonl.display())],
    );
    let bridge = Bridge::start_natnet_with(&cfg, relaxed(&cfg), |s| s).unwrap();
    let files = bridge.counters.files[0].clone();
    let osc = bridge.counters.osc[0].clone();
    let stats = run_for(bridge, Duration::from_secs(2));
    sim.stop().unwrap();
    assert!(stats.emitted > 100, "{stats}");
    assert!(stats.sink_errors > 0, "{stats}");
    assert!(osc.refused.load(Ordering::Relaxed) > 0);
    assert_eq!(
        read_jsonl(&jsonl).len() as u64,
        files.written.load(Ordering::Relaxed)
    );
    assert!(files.written.load(Ordering::Relaxed) > 100);
}

#[test]
fn multicast_on_loopback_reaches_the_receiver() {
    // The simulator's default: multicast to 239.255.42.99 out of 127.0.0.1 with TTL 1 and loop
    // on, so nothing leaves this machine; the bridge joins the group on 127.0.0.1.
    let sim = SimServer::spawn(SimConfig {
        rate_hz: 120.0,
        ..SimConfig::default()
    })
    .unwrap();
    let rx = OscReceiver::spawn(([127, 0, 0, 1], 0).into(), "/facebridge", false, false).unwrap();
    let mut raw = RawConfig::default();
    raw.natnet.server = Some(sim.command_addr().to_string());
    raw.natnet.local = Some("127.0.0.1".into());
    raw.natnet.transport = Some("multicast".into());
    raw.natnet.data_port = Some(sim.data_addr().port());
    raw.osc.destinations = Some(vec![format!("{}=points", rx.local_addr())]);
    let cfg = raw.validate().unwrap();
    let bridge = Bridge::start_natnet_with(&cfg, relaxed(&cfg), |s| s).unwrap();
    let stats = run_for(bridge, Duration::from_secs(2));
    sim.stop().unwrap();
    std::thread::sleep(Duration::from_millis(100));
    let complete = rx.counters().complete.load(Ordering::Relaxed);
    assert!(stats.emitted > 100, "{stats}");
    assert!(
        complete as f64 >= 0.99 * stats.emitted as f64,
        "{complete}: {stats}"
    );
}
