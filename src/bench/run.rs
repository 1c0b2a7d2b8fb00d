//! The `facebridge bench` run: simulator → (null relay | bridge) → receiver, then throughput.
//!
//! # Phases (one invocation, one process, one clock)
//!
//! 1. **Null relay** for `duration`: the bundled simulator streams NatNet at `rate` to the
//!    multicast group on 127.0.0.1; the bridge's own NatNet source (same client driver, same
//!    sockets) feeds the pipeline's three threads with the [`super::relay`] parts, which forward
//!    each frame's bytes unchanged to the [`super::receiver`].
//! 2. **Bridge** for `duration`: the same simulator, now into the real bridge (NatNet decoder,
//!    RBF retarget, LBS deform, OSC sink in the chosen mode) to the receiver.
//! 3. **Throughput** (unless disabled): simulator frames pre-encoded in memory, or a recorded
//!    log through the real replay source ([`crate::io::replay`], `--throughput-log`) at maximum
//!    speed and looped, are fed through the whole bridge pipeline — decode, solve, deform, OSC
//!    encode and send — in lossless mode (back-pressure: the source waits for the solver
//!    instead of frames being thrown away by latest-wins), frames per second.
//!
//! # Real-time scheduling
//!
//! `--realtime[=PRIO]` ([`BenchConfig::realtime`]) is applied to the pipeline threads of every
//! phase — the null relay's are the same reader, solver and emitter threads — so the ratio to
//! the floor compares like with like; each phase reports what its threads got, and the first
//! refusal is said once through `progress`.
//!
//! The first `warmup` of each latency phase (connection, model definitions, cold caches) is
//! excluded from every figure except the deadline-miss count, which covers the whole phase.
//!
//! # One clock
//!
//! Every stamp is on [`crate::pipeline::clock`] except the simulator's send time, which the
//! NatNet 3.0+ transmit timestamp carries as wall-clock ns; [`super::wallclock`] maps it onto the
//! monotonic clock with offsets read at both ends of each phase. The simulator runs in this
//! process, so both clocks are read on the same machine.
//!
//! # CPU per thread
//!
//! The pipeline threads record their kernel thread ids through the pipeline's `thread_hook`
//! (a plain `fn`, so the ids go through a static — which is why bench runs are serialised by a
//! process-wide lock); the receiver and the load threads record their own; the simulator's
//! thread is found by name. Their `/proc` CPU times are read at both ends of the measurement
//! window, on the control thread.

use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;

use super::cpu::{self, CpuSample};
use super::load::Load;
use super::machine::Machine;
use super::receiver::{Receiver, ReceiverMode};
use super::relay::relay;
use super::report::{
    analyze, BenchReport, BudgetCheck, Handoffs, PhaseReport, PipelineCounts, RunInfo, SinkTimes,
    StageReport, ThreadCpu, ThroughputFloor, ThroughputReport, Window, STAGES,
};
use super::summary::Percentiles;
use super::wallclock::{Offset, WallToMono};
use crate::bridge::run::driver_config;
use crate::bridge::{Bridge, BridgeConfig, NatNetSource, RawConfig};
use crate::io::replay::{LoadOptions, Replay, ReplayClock, ReplayLog, ReplayOptions, Speed};
use crate::pipeline::{
    self, clock, Deadline, PacketKind, PacketSource, Pipeline, Realtime, RealtimeStatus, Received,
    Role, SinkThread, SourceError,
};
use crate::sim::natnet::{ServerConfig, ServerCore, SimConfig, SimHandle, SimServer};
use crate::wire::natnet::Version;
use crate::wire::osc::OscMode;

/// Everything `facebridge bench` can be asked for.
#[derive(Debug, Clone)]
pub struct BenchConfig {
    /// Length of each latency phase (null relay, bridge).
    pub duration: Duration,
    /// Excluded from the start of each phase.
    pub warmup: Duration,
    /// Simulator frame rate, Hz.
    pub rate_hz: f64,
    /// Actor rig (the simulator's performance and the bridge's input).
    pub actor: PathBuf,
    /// Avatar rig.
    pub avatar: PathBuf,
    /// OSC mode of the measured destination.
    pub mode: OscMode,
    /// Busy threads beside the bridge.
    pub load: usize,
    /// Length of the throughput phase (`None`: skip it).
    pub throughput: Option<Duration>,
    /// NatNet bitstream version the simulator streams (3.0+ carries the transmit stamp).
    pub natnet_version: Version,
    /// The bridge's frame deadline.
    pub deadline: Deadline,
    /// A real NatNet server (`None`: the bundled simulator). Its send times are unknown, so
    /// the end-to-end figures then start at the bridge's receive.
    pub server: Option<SocketAddrV4>,
    /// Multicast group of the real server (with `server`).
    pub group: Ipv4Addr,
    /// Data port of the real server (with `server`).
    pub data_port: u16,
    /// Local interface address for NatNet.
    pub local: Ipv4Addr,
    /// A real renderer to stream to as well (the measured receiver stays on loopback).
    pub renderer: Option<SocketAddr>,
    /// Real-time scheduling of the pipeline threads in every phase (`--realtime`).
    pub realtime: Option<Realtime>,
    /// A recorded log (pcap/pcapng, e.g. from `facebridge record`) to replay as fast as
    /// possible in the throughput phase instead of the simulator's frames from memory.
    pub throughput_log: Option<PathBuf>,
    /// Which thread runs the sinks in every phase (`--sinks-on`): by default the solver thread
    /// in the live phases and an emitter thread in the (lossless) throughput phase.
    pub sink_thread: SinkThread,
    /// Keep every CPU out of its idle state in every phase, null relay included
    /// (`--keep-awake`, [`crate::pipeline::KeepAwake`]).
    pub keep_awake: bool,
}

impl BenchConfig {
    /// The defaults of `facebridge bench`: 10 s per phase, 1 s warm-up, 360 Hz, ICT → ICT,
    /// mesh mode, no load, 5 s throughput, NatNet 3.0, deadline one frame period.
    pub fn new() -> BenchConfig {
        let ict = crate::bridge::config::shipped_rig("ict");
        BenchConfig {
            duration: Duration::from_secs(10),
            warmup: Duration::from_secs(1),
            rate_hz: 360.0,
            actor: ict.clone(),
            avatar: ict,
            mode: OscMode::Mesh,
            load: 0,
            throughput: Some(Duration::from_secs(5)),
            natnet_version: Version::new(3, 0),
            deadline: Deadline::Auto {
                fallback_ns: 100_000_000,
            },
            server: None,
            group: crate::sim::natnet::DEFAULT_GROUP,
            data_port: 1511,
            local: Ipv4Addr::LOCALHOST,
            renderer: None,
            realtime: None,
            throughput_log: None,
            sink_thread: SinkThread::Auto,
            keep_awake: false,
        }
    }
}

impl Default for BenchConfig {
    fn default() -> Self {
        BenchConfig::new()
    }
}

/// Why a bench could not run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BenchError {
    /// Bad configuration (rig files, values): exit code 2.
    Config(String),
    /// A failure while running: exit code 1.
    Runtime(String),
}

impl std::fmt::Display for BenchError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            BenchError::Config(m) | BenchError::Runtime(m) => f.write_str(m),
        }
    }
}

impl std::error::Error for BenchError {}

fn rt(what: &str) -> impl Fn(&dyn std::fmt::Display) -> BenchError + '_ {
    move |e| BenchError::Runtime(format!("{what}: {e}"))
}

/// Bench runs share the statics below and the machine: one at a time per process.
static BENCH_LOCK: Mutex<()> = Mutex::new(());
/// Kernel thread ids of the running pipeline's reader, solver, emitter.
static PIPELINE_TIDS: [AtomicU32; 3] = [AtomicU32::new(0), AtomicU32::new(0), AtomicU32::new(0)];

fn record_tid(role: Role) {
    let i = match role {
        Role::Reader => 0,
        Role::Solver => 1,
        Role::Emitter => 2,
    };
    PIPELINE_TIDS[i].store(cpu::current_tid().unwrap_or(0), Ordering::Release);
}

/// Waits until the pipeline's threads (reader and solver, and the emitter when `emitter`)
/// have recorded their ids, or until `until`.
fn await_tids(emitter: bool, until: Instant) {
    let n = if emitter { 3 } else { 2 };
    while PIPELINE_TIDS[..n]
        .iter()
        .any(|t| t.load(Ordering::Acquire) == 0)
        && Instant::now() < until
    {
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn pipeline_config(deadline: Deadline, config: &BenchConfig) -> pipeline::Config {
    pipeline::Config {
        deadline,
        stats_interval: Duration::from_millis(100),
        thread_hook: Some(record_tid),
        realtime: config.realtime,
        sink_thread: config.sink_thread,
        ..pipeline::Config::default()
    }
}

/// Says the real-time status through `progress` the first time it is not what was asked
/// (or, when granted, once).
struct RealtimeNotice {
    said: bool,
}

impl RealtimeNotice {
    fn hear(&mut self, status: RealtimeStatus, progress: &mut dyn FnMut(&str)) {
        if !self.said && status.requested.is_some() {
            self.said = true;
            progress(&status.to_string());
        }
    }
}

/// Runs the whole bench; `progress` hears one line per phase.
pub fn run(
    config: &BenchConfig,
    progress: &mut dyn FnMut(&str),
) -> Result<BenchReport, BenchError> {
    let _guard = BENCH_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    if !(config.rate_hz.is_finite() && config.rate_hz > 0.0 && config.rate_hz <= 10_000.0) {
        return Err(BenchError::Config(format!(
            "--rate: expected a frame rate in (0, 10000] Hz, got {}",
            config.rate_hz
        )));
    }
    if config.duration <= config.warmup {
        return Err(BenchError::Config(format!(
            "--duration: expected more than the {:.1} s warm-up, got {:.1} s",
            config.warmup.as_secs_f64(),
            config.duration.as_secs_f64()
        )));
    }
    if let Some(Err(expected)) = config.realtime.map(|r| r.validate()) {
        return Err(BenchError::Config(format!(
            "--realtime: expected {expected}, got {}",
            config.realtime.map_or(0, |r| r.priority)
        )));
    }
    // Load the log before anything runs: a bad file is a configuration error (exit 2).
    let log = config.throughput_log.as_deref().map(load_log).transpose()?;
    let machine = Machine::current();
    let load = Load::start(config.load).map_err(|e| rt("start --load threads")(&e))?;
    // For every phase, before the first: the floor and the bridge run on CPUs kept alike.
    let awake = config.keep_awake.then(crate::pipeline::KeepAwake::start);
    if let Some(a) = &awake {
        progress(&a.to_string());
    }
    let mut notice = RealtimeNotice { said: false };

    let sim = match config.server {
        Some(_) => None,
        None => {
            let sim_config = SimConfig {
                natnet_version: config.natnet_version,
                rate_hz: config.rate_hz,
                rig: Some(config.actor.clone()),
                ..SimConfig::default()
            };
            progress("starting the bundled NatNet simulator");
            Some(SimServer::spawn(sim_config).map_err(|e| rt("simulator")(&e))?)
        }
    };
    let bridge_config = |osc: &[String]| bridge_config(config, sim.as_ref(), osc);

    // The same-bytes floor: as many datagrams a frame as the measured mode sends.
    let fillers = floor_fillers(config)?;
    progress(&format!(
        "phase 1/3: null relay ({} datagram{} a frame)",
        fillers.len() + 1,
        if fillers.is_empty() { "" } else { "s" }
    ));
    let relay_config = bridge_config(&[])?;
    let relay_phase = phase(
        "null relay",
        config,
        sim.as_ref(),
        ReceiverMode::NatNet {
            version: config.natnet_version,
            tick_hz: crate::sim::natnet::TICKS_PER_SECOND,
            fanout: u16::try_from(fillers.len() + 1).unwrap_or(u16::MAX),
        },
        |rx| {
            let source = NatNetSource::connect(driver_config(&relay_config))
                .map_err(|e| rt("NatNet source")(&e))?;
            let socket = std::net::UdpSocket::bind((Ipv4Addr::LOCALHOST, 0))
                .map_err(|e| rt("relay socket")(&e))?;
            let (d, s, k) = relay(64, 65_536, socket, rx).map_err(|e| rt("relay")(&e))?;
            let k = k.fan_out(&fillers);
            Pipeline::spawn(
                pipeline_config(relay_config.deadline, config),
                source,
                d,
                s,
                vec![Box::new(k)],
            )
            .map(|p| (p, None))
            .map_err(|e| rt("relay pipeline")(&e))
        },
    )?;
    notice.hear(relay_phase.1, progress);
    let relay_phase = relay_phase.0;

    progress("phase 2/3: bridge");
    let mode_name = mode_name(config.mode);
    let mut layout_info = (0usize, 0usize);
    let bridge_phase = phase(
        "bridge",
        config,
        sim.as_ref(),
        ReceiverMode::Osc {
            prefix: "/facebridge".into(),
            mode: mode_name.into(),
        },
        |rx| {
            let mut osc = vec![format!("{rx}={mode_name}")];
            if let Some(r) = config.renderer {
                osc.push(format!("{r}={mode_name}"));
            }
            let c = bridge_config(&osc)?;
            let b = Bridge::start_natnet_with(&c, pipeline_config(c.deadline, config), |s| s)
                .map_err(|e| match e.is_config() {
                    true => BenchError::Config(e.to_string()),
                    false => rt("bridge")(&e),
                })?;
            layout_info = (b.mask.len(), b.fp_names.len());
            Ok((b.pipeline, b.counters.osc.first().cloned()))
        },
    )?;
    notice.hear(bridge_phase.1, progress);
    let bridge_phase = bridge_phase.0;

    // The simulator's frames need the simulator's rig; a log brings its own.
    let throughput = match config.throughput {
        Some(d) if sim.is_some() || log.is_some() => {
            progress("phase 3/3: throughput");
            let c = bridge_config(&[])?;
            // The floor first: the null relay sending the same datagrams, as fast as it goes.
            let floor = floor_throughput(config, d, &fillers)?;
            let mut t = throughput_phase(config, d, c, log)?;
            t.floor = Some(ThroughputFloor {
                ratio: t.frames_per_second / floor.frames_per_second.max(1e-9),
                ..floor
            });
            Some(t)
        }
        _ => None,
    };
    if let Some(s) = sim {
        let _ = s.stop();
    }
    let _ = load.stop();

    progress("retiming error on the simulator's take");
    let latency_ns = (bridge_phase.end_to_end.p50_us * 1e3).max(0.0) as u64;
    let horizons = [
        (
            "the measured latency (bridge end to end p50)".to_owned(),
            latency_ns,
        ),
        (
            "latency + a 240 Hz display frame".to_owned(),
            latency_ns + 4_166_667,
        ),
        (
            "latency + a 120 Hz display frame".to_owned(),
            latency_ns + 8_333_333,
        ),
        (
            "latency + a 60 Hz display frame".to_owned(),
            latency_ns + 16_666_667,
        ),
    ];
    let retime = super::retime::measure(
        &config.actor,
        &config.avatar,
        config.rate_hz,
        RETIME_SECONDS,
        &horizons,
    )
    .map_err(|e| BenchError::Runtime(format!("retiming error: {e}")))?;

    let mut report = assemble(
        machine,
        config,
        relay_phase,
        bridge_phase,
        throughput,
        layout_info,
    );
    report.run.floor_datagrams = fillers.len() + 1;
    report.run.keep_awake = awake.as_ref().map(|a| a.started());
    report.retime = Some(retime);
    drop(awake);
    Ok(report)
}

/// Seconds of the simulator's take the retiming error is measured on.
const RETIME_SECONDS: f64 = 3.0;

/// The lengths of the datagrams a bridge frame in `config.mode` has after its first, for the
/// fan-out floor (none in points mode: one datagram a frame). From the avatar rig's sizes and
/// the default OSC settings the bench's bridge phase uses.
fn floor_fillers(config: &BenchConfig) -> Result<Vec<usize>, BenchError> {
    use crate::wire::osc::{FramePacker, PackerConfig};
    let rig =
        crate::rig::Rig::load(&config.avatar).map_err(|e| BenchError::Config(e.to_string()))?;
    let names: Vec<String> = (0..rig.fp_count()).map(|i| format!("fp{i}")).collect();
    let names: Vec<&str> = names.iter().map(String::as_str).collect();
    let cfg = PackerConfig {
        mode: config.mode,
        ..PackerConfig::default()
    };
    let mut packer = FramePacker::new(cfg, &names).map_err(|e| rt("floor")(&e))?;
    // A solved frame of the bridge's layout through the sink's own mapping: the floor carries
    // whatever a bridge frame carries (the per-point confidence shares the first datagram).
    // `mesh16` sends only the mask vertices that move (a non-zero weight), so it needs the
    // clustering the bridge does (default options, as the bench's bridge phase).
    // The mask, and what moves beside it (the jaw by default), as the bridge sets them up.
    let deformer = || {
        let order: Vec<usize> = (0..rig.fp_count()).collect();
        let o = crate::bridge::solver::SolverOptions::default();
        crate::bridge::solver::avatar_deformer(&rig, &order, o.cluster, o.followers)
            .map_err(|e| BenchError::Config(e.to_string()))
    };
    let vertices = match config.mode {
        OscMode::Mesh16 => deformer()?.lbs.moving().len(),
        OscMode::Mesh => deformer()?.weights.mask().len(),
        _ => rig.mask.len(),
    };
    let solved = crate::pipeline::SolvedFrame::new(crate::pipeline::SolvedLayout {
        points: rig.fp_count(),
        vertices,
    });
    packer
        .set_rest(&solved.vertices, None)
        .map_err(|e| rt("floor")(&e))?;
    let f = crate::io::osc::frame_data(&solved, 0);
    let mut lens = Vec::new();
    packer
        .pack_frame(&f, &mut |d| lens.push(d.len()))
        .map_err(|e| rt("floor")(&e))?;
    Ok(lens.split_off(1.min(lens.len())))
}

/// The bridge configuration of a phase: the simulator's (or `--server`'s) NatNet, the rigs, the
/// OSC destinations and the deadline.
fn bridge_config(
    config: &BenchConfig,
    sim: Option<&SimHandle>,
    osc: &[String],
) -> Result<BridgeConfig, BenchError> {
    let mut raw = RawConfig::default();
    let (server, group, port) = match (sim, config.server) {
        (Some(s), _) => (
            SocketAddrV4::new(Ipv4Addr::LOCALHOST, s.command_addr().port()),
            crate::sim::natnet::DEFAULT_GROUP,
            s.data_addr().port(),
        ),
        (None, Some(server)) => (server, config.group, config.data_port),
        // Throughput from a log alone: the NatNet settings are not used.
        (None, None) => (
            SocketAddrV4::new(Ipv4Addr::LOCALHOST, 1510),
            config.group,
            config.data_port,
        ),
    };
    raw.natnet.server = Some(server.to_string());
    raw.natnet.local = Some(config.local.to_string());
    raw.natnet.transport = Some("multicast".into());
    raw.natnet.group = Some(group.to_string());
    raw.natnet.data_port = Some(port);
    raw.rigs.actor = Some(config.actor.clone());
    raw.rigs.avatar = Some(config.avatar.clone());
    raw.osc.destinations = Some(osc.to_vec());
    let mut c = raw
        .validate()
        .map_err(|e| BenchError::Config(e.to_string()))?;
    c.deadline = config.deadline;
    Ok(c)
}

/// Loads `--throughput-log`; errors name the flag and the file.
fn load_log(path: &std::path::Path) -> Result<Arc<ReplayLog>, BenchError> {
    let log = ReplayLog::load(path, LoadOptions::default())
        .map_err(|e| BenchError::Config(format!("--throughput-log: {e}")))?;
    if !log.packets().iter().any(|p| p.kind == PacketKind::Data) {
        return Err(BenchError::Config(format!(
            "--throughput-log: {}: expected NatNet frames, found only {} command packets",
            path.display(),
            log.packets().len()
        )));
    }
    Ok(Arc::new(log))
}

/// Runs the throughput phase alone (what `facebridge bench` runs third): simulator frames from
/// memory, or [`BenchConfig::throughput_log`] through the replay source, for `duration`.
pub fn throughput(
    config: &BenchConfig,
    duration: Duration,
) -> Result<ThroughputReport, BenchError> {
    let _guard = BENCH_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let log = config.throughput_log.as_deref().map(load_log).transpose()?;
    let c = bridge_config(config, None, &[])?;
    throughput_phase(config, duration, c, log)
}

fn mode_name(mode: OscMode) -> &'static str {
    match mode {
        OscMode::Points => "points",
        OscMode::Mesh => "mesh",
        OscMode::Mesh16 => "mesh16",
        OscMode::FeaturePoints => "fp",
    }
}

/// The threads whose CPU is reported, with their ids.
fn threads(rx: &Receiver, sim: Option<&SimHandle>) -> Vec<(&'static str, u32)> {
    let mut t = vec![
        ("reader", PIPELINE_TIDS[0].load(Ordering::Acquire)),
        ("solver", PIPELINE_TIDS[1].load(Ordering::Acquire)),
        ("emitter", PIPELINE_TIDS[2].load(Ordering::Acquire)),
        ("receiver", rx.tid()),
    ];
    if sim.is_some() {
        if let Some(&tid) = cpu::find_threads("facebridge-sim-natnet").first() {
            t.push(("simulator", tid));
        }
    }
    t
}

fn samples(threads: &[(&'static str, u32)]) -> Vec<Option<CpuSample>> {
    threads.iter().map(|&(_, tid)| cpu::sample(tid)).collect()
}

fn thread_report(
    threads: &[(&'static str, u32)],
    before: &[Option<CpuSample>],
    after: &[Option<CpuSample>],
    frames: u64,
    window_ns: u64,
) -> Vec<ThreadCpu> {
    let per = |ns: u64| ns as f64 / 1000.0 / frames.max(1) as f64;
    threads
        .iter()
        .zip(before.iter().zip(after))
        .filter_map(|(&(name, tid), (b, a))| {
            let d = (*a)?.since((*b)?);
            Some(ThreadCpu {
                thread: name.into(),
                tid,
                cpu_us_per_frame: per(d.run_ns),
                cpu_percent: 100.0 * d.run_ns as f64 / window_ns.max(1) as f64,
                runqueue_wait_us_per_frame: per(d.wait_ns),
            })
        })
        .collect()
}

fn windowed(after: &Histogram<u64>, before: &Histogram<u64>) -> Percentiles {
    let mut h = after.clone();
    match h.subtract(before) {
        Ok(()) => Percentiles::of(&h),
        Err(_) => Percentiles::of(after),
    }
}

fn phase(
    name: &str,
    config: &BenchConfig,
    sim: Option<&SimHandle>,
    mode: ReceiverMode,
    start: impl FnOnce(
        SocketAddr,
    ) -> Result<(Pipeline, Option<Arc<crate::io::osc::OscCounters>>), BenchError>,
) -> Result<(PhaseReport, RealtimeStatus), BenchError> {
    let expected = (config.rate_hz * config.duration.as_secs_f64() * 1.2) as usize + 1024;
    let receiver = Receiver::spawn(mode, 0, expected).map_err(|e| rt("receiver")(&e))?;
    for t in &PIPELINE_TIDS {
        t.store(0, Ordering::Release);
    }
    let offset_start = Offset::measure();
    let start_ns = clock::now_ns();
    let (mut pipeline, osc) = start(receiver.addr())?;
    let realtime = pipeline.realtime();
    let emitter_thread = pipeline.has_emitter_thread();
    let t0 = Instant::now();
    wait_while_running(&pipeline, config.warmup);
    let from_ns = clock::now_ns();
    let ids = threads(&receiver, sim);
    let cpu0 = samples(&ids);
    let sent0 = sim.map_or(0, SimHandle::frames_sent);
    let stats0 = pipeline.stats();
    let osc0 = osc.as_ref().map(|c| c.snapshot());
    wait_while_running(&pipeline, config.duration.saturating_sub(t0.elapsed()));
    let to_ns = clock::now_ns();
    let osc1 = osc.as_ref().map(|c| c.snapshot());
    let cpu1 = samples(&ids);
    let sent1 = sim.map_or(0, SimHandle::frames_sent);
    let stats1 = pipeline.stats();
    let finished_early = pipeline.is_finished();
    let stats = pipeline.stop().map_err(|e| rt(name)(&e))?;
    // Let the last datagrams land before the receiver stops.
    std::thread::sleep(Duration::from_millis(50));
    let (records, counts) = receiver.stop();
    let map = WallToMono::new(offset_start).with_end(Offset::measure());
    if finished_early {
        return Err(BenchError::Runtime(format!(
            "{name}: the pipeline stopped before the phase ended ({stats})"
        )));
    }
    let window_ns = to_ns.saturating_sub(from_ns);
    let a = analyze(
        &records,
        Window {
            start_ns,
            from_ns,
            to_ns,
        },
        sim.is_some().then_some(&map),
    );
    let emitted = stats1.emitted.saturating_sub(stats0.emitted);
    let is_bridge = matches!(
        records.first().map(|r| r.recv_ns),
        Some(ns) if ns > 0
    );
    let mut histograms = Vec::new();
    let mut stages = Vec::new();
    if is_bridge {
        for (i, (stage, from, to)) in STAGES.iter().enumerate() {
            if a.stages[i].is_empty() {
                continue;
            }
            stages.push(StageReport {
                name: (*stage).into(),
                from: (*from).into(),
                to: (*to).into(),
                latency: Percentiles::of(&a.stages[i]),
                // Filled in by `assemble` once the floor is known.
                ratio_to_floor: Percentiles::of(&a.stages[i])
                    .ratio_to(&Percentiles::of(&super::summary::new_histogram())),
            });
            histograms.push(((*stage).to_owned(), a.stages[i].clone()));
        }
    }
    histograms.push(("end to end".to_owned(), a.end_to_end.clone()));
    let mut threads = thread_report(&ids, &cpu0, &cpu1, emitted, window_ns);
    if let Some(t) = threads.iter_mut().find(|t| t.thread == "simulator") {
        let frames = sent1.saturating_sub(sent0).max(1) as f64;
        let scale = emitted.max(1) as f64 / frames;
        t.cpu_us_per_frame *= scale;
        t.runqueue_wait_us_per_frame *= scale;
    }
    let window_s = window_ns as f64 / 1e9;
    let sent = sent1.saturating_sub(sent0);
    let report = PhaseReport {
        name: name.into(),
        window_s,
        frames_sent: sent,
        frames_received: a.frames,
        fps: a.frames as f64 / window_s.max(1e-9),
        drops: sent.saturating_sub(a.frames),
        deadline_misses: stats.late,
        end_to_end: Percentiles::of(&a.end_to_end),
        internal: windowed(&stats1.latency, &stats0.latency),
        handoffs: Handoffs {
            to_solver: windowed(&stats1.to_solver, &stats0.to_solver),
            to_sinks: windowed(&stats1.to_sinks, &stats0.to_sinks),
            emitter_thread,
        },
        sink: osc0.zip(osc1).map(|(a, b)| {
            let frames = b.frames.saturating_sub(a.frames);
            let per = |x: u64, y: u64| y.saturating_sub(x) as f64 / 1e3 / frames.max(1) as f64;
            SinkTimes {
                frames,
                emit_us_per_frame: per(a.emit_ns, b.emit_ns),
                send_us_per_frame: per(a.send_ns, b.send_ns),
                deformed_in_sink: b.deformed > a.deformed,
            }
        }),
        stages,
        pipeline: PipelineCounts::of(&stats),
        receiver: counts,
        threads,
        clock_drift_ns: map.drift_ns(window_ns),
        scheduling: realtime.summary(),
        realtime: realtime.in_effect(),
        timeline: a.timeline,
        histograms,
    };
    Ok((report, realtime))
}

fn wait_while_running(p: &Pipeline, d: Duration) {
    let end = Instant::now() + d;
    while Instant::now() < end && !p.is_finished() {
        std::thread::sleep(
            Duration::from_millis(20).min(end.saturating_duration_since(Instant::now())),
        );
    }
}

/// Pre-encoded simulator packets served from memory: the control packets once, then the frames
/// in a loop (the pipeline runs lossless, so the reader waits for the solver).
struct MemorySource {
    control: Vec<Vec<u8>>,
    frames: Vec<Vec<u8>>,
    next: usize,
}

impl PacketSource for MemorySource {
    fn next_packet(&mut self, buf: &mut [u8]) -> Result<Received, SourceError> {
        let (bytes, kind) = if self.next < self.control.len() {
            (&self.control[self.next], PacketKind::Command)
        } else {
            let i = (self.next - self.control.len()) % self.frames.len();
            (&self.frames[i], PacketKind::Data)
        };
        let dst = buf
            .get_mut(..bytes.len())
            .ok_or(SourceError::TooLarge { len: bytes.len() })?;
        dst.copy_from_slice(bytes);
        self.next += 1;
        Ok(Received {
            len: bytes.len(),
            recv_ns: clock::now_ns(),
            kind,
        })
    }

    /// Each pass over the frames starts their numbers again: a new epoch.
    fn epoch(&self) -> u64 {
        let done = self.next.saturating_sub(self.control.len() + 1);
        (done / self.frames.len().max(1)) as u64
    }
}

/// Ends a source (a looped replay never ends by itself) when the control thread says so
/// (`stop`, after its last sample of the phase), or at the latest `cap` after its first
/// packet.
///
/// Not simply `duration` after the first packet: the reader takes that packet while the
/// pipeline is still being spawned, and a control thread starved by the pipeline's threads
/// (under `--realtime` they are `SCHED_FIFO` and keep both cores busy) then took its last
/// sample after the threads had gone (seen in a debug build at load 5: the pipeline finished
/// 0.58 s into a 1 s phase by the control thread's clock).
struct Timed<S> {
    inner: S,
    stop: Arc<AtomicBool>,
    cap: Duration,
    end: Option<Instant>,
}

impl<S> Timed<S> {
    /// `inner` until `stop`, at most `4 × duration`.
    fn new(inner: S, duration: Duration, stop: &Arc<AtomicBool>) -> Timed<S> {
        Timed {
            inner,
            stop: stop.clone(),
            cap: duration.saturating_mul(4),
            end: None,
        }
    }
}

impl<S: PacketSource> PacketSource for Timed<S> {
    fn next_packet(&mut self, buf: &mut [u8]) -> Result<Received, SourceError> {
        let end = *self.end.get_or_insert_with(|| Instant::now() + self.cap);
        if self.stop.load(Ordering::Acquire) || Instant::now() >= end {
            return Err(SourceError::End);
        }
        self.inner.next_packet(buf)
    }

    fn epoch(&self) -> u64 {
        self.inner.epoch()
    }
}

/// The simulator's control packets and 2048 pre-encoded frames.
fn memory_source(config: &BenchConfig) -> Result<MemorySource, BenchError> {
    let sim_config = SimConfig {
        natnet_version: config.natnet_version,
        rate_hz: config.rate_hz,
        rig: Some(config.actor.clone()),
        ..SimConfig::default()
    };
    let performance = sim_config
        .load_performance()
        .map_err(|e| rt("simulator performance")(&e))?;
    let mut core = ServerCore::new(
        ServerConfig {
            version: config.natnet_version,
            ..ServerConfig::default()
        },
        performance,
    )
    .map_err(|e| rt("simulator core")(&e))?;
    let control = vec![
        core.server_info_bytes().to_vec(),
        core.model_def_bytes().to_vec(),
    ];
    let mut buf = vec![0u8; crate::wire::natnet::MAX_PACKET_SIZE];
    let mut frames = Vec::with_capacity(2048);
    for i in 0..2048u64 {
        let ticks = i * 1_000_000_000 / config.rate_hz.max(1.0) as u64;
        core.prepare_frame(i, ticks, ticks);
        let n = core
            .emit_frame(ticks, &mut buf)
            .map_err(|e| rt("simulator frame")(&e))?;
        frames.push(buf[..n].to_vec());
    }
    Ok(MemorySource {
        control,
        frames,
        next: 0,
    })
}

fn throughput_phase(
    config: &BenchConfig,
    duration: Duration,
    mut c: BridgeConfig,
    log: Option<Arc<ReplayLog>>,
) -> Result<ThroughputReport, BenchError> {
    let mode_name = mode_name(config.mode);
    let receiver = Receiver::spawn(
        ReceiverMode::Osc {
            prefix: "/facebridge".into(),
            mode: mode_name.into(),
        },
        0,
        1024,
    )
    .map_err(|e| rt("receiver")(&e))?;
    c.osc = vec![
        crate::bridge::config::parse_osc(&format!("{}={mode_name}", receiver.addr()))
            .map_err(BenchError::Runtime)?,
    ];
    let deform = c.needs_vertices();
    // Lossless: back-pressure instead of latest-wins, so every frame the source hands out is
    // decoded, solved, deformed, encoded and sent — the rate is the pipeline's, not the
    // source's. No deadline (lossless requires none).
    let pcfg = pipeline::Config {
        lossless: true,
        ..pipeline_config(Deadline::None, config)
    };
    for t in &PIPELINE_TIDS {
        t.store(0, Ordering::Release);
    }
    let start_err = |e: crate::bridge::StartError| match e.is_config() {
        true => BenchError::Config(format!("throughput: {e}")),
        false => rt("bridge (throughput)")(&e),
    };
    let stop = Arc::new(AtomicBool::new(false));
    let (source_name, b) = match log {
        Some(log) => {
            let name = format!(
                "log {} ({} packets{}, replay source at max speed, looped)",
                log.path().display(),
                log.packets().len(),
                match log.stopped() {
                    Some(st) => format!(", damaged at byte {}: replayed up to it", st.offset),
                    None => String::new(),
                }
            );
            let replay = Replay::new(
                log,
                ReplayOptions {
                    speed: Speed::Max,
                    looped: true,
                    clock: ReplayClock::Live,
                    ..ReplayOptions::default()
                },
            );
            let source = Timed::new(replay, duration, &stop);
            let b = Bridge::start_with(&c, pcfg, source, |s| s).map_err(start_err)?;
            (name, b)
        }
        None => {
            let source = Timed::new(memory_source(config)?, duration, &stop);
            let b = Bridge::start_with(&c, pcfg, source, |s| s).map_err(start_err)?;
            ("simulator frames from memory".to_owned(), b)
        }
    };
    // The source's clock starts at its first packet, once the bridge is set up (loading and
    // clustering the rigs takes longer than a short phase in a debug build on a busy machine).
    let started = Instant::now();
    let realtime = b.pipeline.realtime();
    let w = lossless_window(b.pipeline, &receiver, duration, started, &stop)?;
    let _ = receiver.stop();
    Ok(ThroughputReport {
        source: source_name,
        elapsed_s: w.window_s,
        frames_per_second: w.frames_per_second,
        packets_per_second: w.packets_per_second,
        pipeline: PipelineCounts::of(&w.stats),
        scheduling: realtime.summary(),
        realtime: realtime.in_effect(),
        emitter_thread: w.emitter_thread,
        deform,
        threads: w.threads,
        floor: None,
    })
}

/// What [`lossless_window`] measured.
struct LosslessWindow {
    window_s: f64,
    frames_per_second: f64,
    packets_per_second: f64,
    stats: crate::pipeline::Stats,
    emitter_thread: bool,
    threads: Vec<ThreadCpu>,
}

/// The measured window of a lossless pipeline started at `started` whose [`Timed`] source
/// ends on `stop`: rates and CPU per thread from a tenth to nine tenths of `duration` (set-up
/// and the final drain excluded); then ends the source and waits for the pipeline.
fn lossless_window(
    mut pipeline: Pipeline,
    receiver: &Receiver,
    duration: Duration,
    started: Instant,
    stop: &AtomicBool,
) -> Result<LosslessWindow, BenchError> {
    let emitter_thread = pipeline.has_emitter_thread();
    // Sample CPU once the threads have recorded their ids (after a tenth of the phase), and
    // again at nine tenths; only then does the source end (afterwards the threads, and their
    // /proc entries, are gone).
    std::thread::sleep((duration / 10).saturating_sub(started.elapsed()));
    // On a loaded machine a pipeline thread may not have run (and recorded its id) yet: wait
    // for the ids, bounded, so the CPU rows are not silently missing.
    await_tids(emitter_thread, started + duration / 2);
    let ids = threads(receiver, None);
    let cpu0 = samples(&ids);
    let t0 = clock::now_ns();
    let stats0 = pipeline.stats();
    // Nine tenths of the phase, but never less than four tenths after the first sample: on a
    // loaded machine this thread may itself not run until late in the phase, and an empty
    // window would report 0 frames/s for a pipeline that ran all along (the source only ends
    // on `stop`, so the phase just runs a little longer).
    let last_sample = (started + duration.mul_f64(0.9)).max(Instant::now() + duration.mul_f64(0.4));
    while Instant::now() < last_sample && !pipeline.is_finished() {
        std::thread::sleep(
            Duration::from_millis(5).min(last_sample.saturating_duration_since(Instant::now())),
        );
    }
    let cpu1 = samples(&ids);
    let t1 = clock::now_ns();
    let stats1 = pipeline.stats();
    // The source ends now, after the last sample.
    stop.store(true, Ordering::Release);
    let stats = pipeline.wait().map_err(|e| rt("throughput")(&e))?;
    // Rates over the sampled window (set-up and the drain at the end excluded).
    let window_frames = stats1.emitted.saturating_sub(stats0.emitted);
    let window_s = (t1.saturating_sub(t0) as f64 / 1e9).max(1e-9);
    Ok(LosslessWindow {
        window_s,
        frames_per_second: window_frames as f64 / window_s,
        packets_per_second: stats1.received.saturating_sub(stats0.received) as f64 / window_s,
        stats,
        emitter_thread,
        threads: thread_report(&ids, &cpu0, &cpu1, window_frames, t1.saturating_sub(t0)),
    })
}

/// The throughput floor: the null relay (no decoding, no geometry, no encoding) in the same
/// lossless pipeline layout as the throughput phase, on the same simulator frames from memory,
/// sending the same datagrams a frame (the fan-out of `fillers`) to the same kind of
/// receiver, as fast as it goes: what moving a frame's bytes through these threads and the
/// kernel's loopback costs on this machine now. A bridge cannot be faster.
fn floor_throughput(
    config: &BenchConfig,
    duration: Duration,
    fillers: &[usize],
) -> Result<ThroughputFloor, BenchError> {
    let datagrams = fillers.len() + 1;
    let receiver = Receiver::spawn(
        ReceiverMode::NatNet {
            version: config.natnet_version,
            tick_hz: crate::sim::natnet::TICKS_PER_SECOND,
            fanout: u16::try_from(datagrams).unwrap_or(u16::MAX),
        },
        0,
        1024,
    )
    .map_err(|e| rt("receiver")(&e))?;
    let pcfg = pipeline::Config {
        lossless: true,
        ..pipeline_config(Deadline::None, config)
    };
    for t in &PIPELINE_TIDS {
        t.store(0, Ordering::Release);
    }
    let socket =
        std::net::UdpSocket::bind((Ipv4Addr::LOCALHOST, 0)).map_err(|e| rt("relay socket")(&e))?;
    let (d, s, k) = relay(64, 65_536, socket, receiver.addr()).map_err(|e| rt("relay")(&e))?;
    let stop = Arc::new(AtomicBool::new(false));
    let source = Timed::new(memory_source(config)?, duration, &stop);
    let pipeline = Pipeline::spawn(pcfg, source, d, s, vec![Box::new(k.fan_out(fillers))])
        .map_err(|e| rt("relay pipeline")(&e))?;
    let w = lossless_window(pipeline, &receiver, duration, Instant::now(), &stop)?;
    let _ = receiver.stop();
    Ok(ThroughputFloor {
        datagrams_per_frame: datagrams,
        frames_per_second: w.frames_per_second,
        ratio: f64::NAN,
        threads: w.threads,
    })
}

fn assemble(
    machine: Machine,
    config: &BenchConfig,
    relay: PhaseReport,
    mut bridge: PhaseReport,
    throughput: Option<ThroughputReport>,
    (vertices, feature_points): (usize, usize),
) -> BenchReport {
    for s in &mut bridge.stages {
        s.ratio_to_floor = s.latency.ratio_to(&relay.end_to_end);
    }
    let end_to_end_ratio = bridge.end_to_end.ratio_to(&relay.end_to_end);
    let internal_ratio = bridge.internal.ratio_to(&relay.internal);
    let throughput_fps = throughput
        .as_ref()
        .map_or(f64::NAN, |t| t.frames_per_second);
    let budget = BudgetCheck {
        p99_ratio: end_to_end_ratio.p99,
        p99_ratio_ok: end_to_end_ratio.p99 <= 3.0,
        deadline_misses: bridge.deadline_misses,
        no_deadline_misses: bridge.deadline_misses == 0,
        throughput_fps,
        throughput_ok: throughput_fps >= 20_000.0,
    };
    BenchReport {
        machine,
        run: RunInfo {
            rig: config.avatar.display().to_string(),
            actor: config.actor.display().to_string(),
            vertices,
            feature_points,
            rate_hz: config.rate_hz,
            mode: mode_name(config.mode).into(),
            duration_s: config.duration.as_secs_f64(),
            warmup_s: config.warmup.as_secs_f64(),
            load_threads: config.load,
            natnet_version: format!(
                "{}.{}",
                config.natnet_version.major, config.natnet_version.minor
            ),
            source: match config.server {
                Some(s) => format!("NatNet server {s}"),
                None => "bundled simulator (in-process, multicast on 127.0.0.1)".into(),
            },
            profile: if cfg!(debug_assertions) {
                "debug".into()
            } else {
                "release".into()
            },
            realtime_requested: config.realtime.map(|r| r.priority),
            keep_awake: None,
            realtime_in_effect: relay.realtime
                && bridge.realtime
                && throughput.as_ref().is_none_or(|t| t.realtime),
            floor_datagrams: 1,
        },
        null_relay: relay,
        bridge,
        end_to_end_ratio,
        internal_ratio,
        throughput,
        budget,
        retime: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The floor has as many datagrams as a bridge frame of the ICT rig in each mode (mesh mode:
    /// the 82 `tests/osc_gso.rs` counts on the wire for the face mask, 143 with the jaw's 3894
    /// vertices, the mouth socket's 2046, the upper lashes' 684 and the eye sockets' 582, which
    /// follow it by default (138 without the eye sockets, 132 without the lashes too, 115 with
    /// the jaw alone); mesh16: about half (70 with the eye sockets), as it sends
    /// only the vertices that move — how many depends on the clustering defaults).
    #[test]
    fn the_floor_carries_a_bridge_frames_datagrams() {
        let count = |mode| {
            let config = BenchConfig {
                mode,
                ..BenchConfig::new()
            };
            floor_fillers(&config).unwrap().len() + 1
        };
        assert_eq!(count(OscMode::Points), 1);
        assert_eq!(count(OscMode::Mesh), 143);
        let m16 = count(OscMode::Mesh16);
        assert!((30..76).contains(&m16), "{m16}");
    }
}
