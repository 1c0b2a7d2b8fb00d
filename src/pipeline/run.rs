//! The three threads, their rings, the deadline policy and shutdown.

use std::fmt;
use std::sync::atomic::{fence, AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};
use std::thread::{self, JoinHandle, Thread};
use std::time::{Duration, Instant};

use crossbeam_channel::{bounded, Receiver, Sender, TrySendError};
use ringbuf::traits::{Consumer, Observer, Producer, Split};
use ringbuf::{HeapCons, HeapProd, HeapRb};

use super::clock;
use super::frame::{MarkerFrame, SolvedFrame};
use super::realtime::{Realtime, RealtimeStatus, SchedOutcome};
use super::stats::{Counters, ErrorText, Event, Hists, MalformedReason, RateLimit, Stats};
use super::traits::{
    Decoded, FrameDecoder, PacketSource, Rejected, Sink, SinkError, Solver, SourceError,
};

/// Which pipeline thread a [`Config::thread_hook`] is called on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// Receives packets and decodes them into marker frames.
    Reader,
    /// Retargets and deforms.
    Solver,
    /// Runs the sinks.
    Emitter,
}

impl Role {
    fn index(self) -> usize {
        match self {
            Role::Reader => 0,
            Role::Solver => 1,
            Role::Emitter => 2,
        }
    }
}

/// First thing on each pipeline thread: the requested scheduling, then the caller's hook
/// (which so sees the final policy), then the report to [`Pipeline::spawn`] (which so returns
/// only after every hook has run).
fn thread_start(config: &Config, flags: &Flags, role: Role, sched: &Sender<(Role, SchedOutcome)>) {
    flags.register(role);
    let outcome = config
        .realtime
        .map_or(SchedOutcome::NotRequested, |r| r.apply_to_current());
    if let Some(hook) = config.thread_hook {
        hook(role);
    }
    let _ = sched.try_send((role, outcome));
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Role::Reader => "reader",
            Role::Solver => "solver",
            Role::Emitter => "emitter",
        })
    }
}

/// The per-frame deadline: how long after its receive time a frame may still be solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Deadline {
    /// One frame period of the incoming stream, measured from receive times (the span of the
    /// last 32 frames over their count). Until 8 frames have arrived, `fallback_ns` applies.
    Auto {
        /// Deadline before two frames have arrived.
        fallback_ns: u64,
    },
    /// A fixed deadline in nanoseconds.
    Fixed(u64),
    /// No deadline: frames are only ever superseded, never late.
    None,
}

/// Where the pipeline's own timestamps (`parsed_ns`, `solve_start_ns`, `solved_ns`,
/// `deformed_ns`, `sent_ns`) come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ClockMode {
    /// The process clock ([`clock::now_ns`]) when each step happens: real latencies.
    #[default]
    Live,
    /// A fixed clock for deterministic re-runs of a packet log: every stamp is the frame's
    /// `recv_ns` (which a replay under a log clock takes from the log), so nothing a sink writes
    /// depends on when or how fast the machine ran. `unix_at_zero_ns` is the Unix time of
    /// `recv_ns` = 0 (the log's first packet), for sinks that write wall-clock times
    /// ([`ClockMode::unix_ns`]). Latency and solve-time histograms are not recorded (they would
    /// mix log time with the process clock). Requires [`Deadline::None`].
    Fixed {
        /// Unix nanoseconds of `recv_ns` 0.
        unix_at_zero_ns: u64,
    },
}

impl ClockMode {
    /// The stamp of a step of a frame received at `recv_ns`.
    pub fn stamp(self, recv_ns: u64) -> u64 {
        match self {
            ClockMode::Live => clock::now_ns(),
            ClockMode::Fixed { .. } => recv_ns,
        }
    }

    /// The Unix time (ns) of the pipeline time `ns`: the system clock now when live, the log's
    /// start plus `ns` when fixed.
    pub fn unix_ns(self, ns: u64) -> u64 {
        match self {
            ClockMode::Live => std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)),
            ClockMode::Fixed { unix_at_zero_ns } => unix_at_zero_ns.saturating_add(ns),
        }
    }
}

/// Pipeline set-up parameters.
#[derive(Debug, Clone)]
pub struct Config {
    /// Receive buffer size: the largest packet accepted (NatNet frames can reach 64 KiB).
    pub max_packet: usize,
    /// Capacity of the reader → solver ring (frames).
    pub input_ring: usize,
    /// Capacity of the solver → emitter ring (frames); `output_ring + 3` solved slots are
    /// allocated.
    pub output_ring: usize,
    /// The frame deadline.
    pub deadline: Deadline,
    /// How often the emitter publishes histogram snapshots to the control side.
    pub stats_interval: Duration,
    /// How long an idle solver or emitter parks before re-checking its ring and stop flag
    /// (it is woken earlier by `unpark` when a frame arrives).
    pub idle_park: Duration,
    /// Error events per second per thread before events are only counted.
    pub events_per_second: u32,
    /// Called first thing on each pipeline thread (set priorities or affinity, or mark the thread
    /// for an allocation-counting test).
    pub thread_hook: Option<fn(Role)>,
    /// Back-pressure instead of latest-wins, for replaying logs (`facebridge replay`): the
    /// reader waits for ring space instead of superseding, the solver waits for a free slot and
    /// for the emitter instead of replacing an unsent frame, and both take frames in order, so
    /// every decoded frame reaches the sinks. Waiting is a bounded spin
    /// ([`Config::wait_spin`]), then a park until the other side makes room. Requires
    /// [`Deadline::None`]. **Live sources never use it**: a live bridge must prefer the newest
    /// frame to a complete history.
    pub lossless: bool,
    /// Where the pipeline's timestamps come from ([`ClockMode::Fixed`] for deterministic
    /// replays).
    pub clock: ClockMode,
    /// Real-time scheduling of the reader, solver and emitter threads (`--realtime`): each
    /// thread applies it to itself before its first frame, falling back without failing when
    /// the process may not ([`super::realtime`]); [`Pipeline::realtime`] says what each got.
    pub realtime: Option<Realtime>,
    /// Which thread runs the sinks ([`SinkThread`]): by default the solver thread right after
    /// each solve on the live path (one hand-off per frame), an emitter thread of their own in
    /// lossless runs (the send of one frame overlaps the solve of the next).
    pub sink_thread: SinkThread,
    /// A frame number more than this many frames below the newest one taken starts a new stream
    /// epoch (a server that restarted numbering from scratch) instead of counting as stale;
    /// smaller steps back are reordering. The NatNet client's rule, with its default (120).
    pub restart_jump: u32,
    /// Reorder window: a frame that arrives after a gap in the numbers (N+2 after N) is held
    /// back this long for the missing ones, so a reordered pair (N+2, then N+1) reaches the
    /// sinks as N+1, N+2 instead of losing N+1 as stale. Only a frame after a gap waits, and
    /// only while the source has nothing newer; what arrives meanwhile is read by
    /// [`PacketSource::poll_packet`] without blocking (sources that cannot poll get no window).
    /// Zero (the default here) disables it; the live bridge uses [`LIVE_REORDER_WINDOW`].
    pub reorder_window: Duration,
    /// How long a thread waiting for the other side of a ring (lossless back-pressure, the
    /// hand-over at shutdown) spins, re-checking, before it parks until that side unparks it
    /// (see `Wait` in the source). Default [`WAIT_SPIN`].
    pub wait_spin: Duration,
}

/// The default [`Config::wait_spin`]: a `replay --speed max` of 20,000 points frames (A/B
/// alternating, load 5.5–5.8) took 1.36 s with no spin, about as long with 1 µs, 1.47 s with
/// 5 µs and 2.06 s with 50 µs; on a shared machine a spinning thread takes the core from the
/// one it waits for.
pub const WAIT_SPIN: Duration = Duration::from_micros(1);

/// The live bridge's [`Config::reorder_window`]: UDP reordering on a LAN (and the simulator's)
/// puts the swapped datagrams back to back, microseconds apart; a lost frame costs the frame
/// after it at most this much latency.
pub const LIVE_REORDER_WINDOW: Duration = Duration::from_micros(500);

/// The longest single wait of a [`PacketSource::poll_packet`] call in the reorder window:
/// under a millisecond, which sockets serve as a non-blocking poll (a socket timeout would be
/// rounded up to the kernel's tick).
const POLL_SLICE: Duration = Duration::from_micros(900);

impl Default for Config {
    fn default() -> Self {
        Config {
            max_packet: 65_536,
            input_ring: 8,
            output_ring: 4,
            deadline: Deadline::Auto {
                fallback_ns: 100_000_000,
            },
            stats_interval: Duration::from_secs(1),
            idle_park: Duration::from_millis(2),
            events_per_second: 20,
            thread_hook: None,
            lossless: false,
            clock: ClockMode::Live,
            realtime: None,
            sink_thread: SinkThread::Auto,
            restart_jump: 120,
            reorder_window: Duration::ZERO,
            wait_spin: WAIT_SPIN,
        }
    }
}

/// Which thread runs the sinks ([`Config::sink_thread`]).
///
/// Every sink's `emit` is non-blocking (OSC sends are non-blocking, file sinks copy into a
/// queue their own writer thread empties, so the disk never blocks), so on the live path a
/// third thread only adds its wake-up to every frame: `facebridge bench` measured the
/// solver → emitter hand-off at 16–18 µs p50 and the bridge's end-to-end p50 30–45 µs lower with
/// the sinks on the solver thread, in points and mesh mode. A lossless run (a replay at
/// `--speed max`, the bench's throughput phase) is paced by the pipeline itself, and there the
/// emitter thread overlapping the send of frame N with the solve of N+1 was as fast or faster
/// (points: 7,519 against 5,318 frames/s; mesh: 2,704 against 2,752). One run each on a shared
/// 2-core machine; docs/latency.md.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SinkThread {
    /// The solver thread when live, an emitter thread when [`Config::lossless`].
    #[default]
    Auto,
    /// Always the solver thread, right after each solve (one hand-off per frame).
    Solver,
    /// Always an emitter thread behind a second ring (reader → solver → emitter: two
    /// hand-offs, latest wins between solver and emitter too).
    Emitter,
}

impl SinkThread {
    /// Whether the sinks get a thread of their own in a pipeline that is `lossless` or not.
    pub fn emitter_thread(self, lossless: bool) -> bool {
        match self {
            SinkThread::Auto => lossless,
            SinkThread::Solver => false,
            SinkThread::Emitter => true,
        }
    }

    /// Parses `auto`, `solver` or `emitter` (a command-line value).
    pub fn parse(s: &str) -> Result<SinkThread, String> {
        match s {
            "auto" => Ok(SinkThread::Auto),
            "solver" => Ok(SinkThread::Solver),
            "emitter" => Ok(SinkThread::Emitter),
            other => Err(format!(
                "`{other}`: expected auto (the solver thread live, an emitter thread when lossless), solver or emitter"
            )),
        }
    }
}

/// Set-up failures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PipelineError {
    /// A configuration field is out of range.
    Config {
        /// The field.
        field: &'static str,
        /// What it must be.
        expected: &'static str,
    },
    /// A thread could not be spawned.
    Spawn(std::io::ErrorKind),
    /// A pipeline thread panicked (a bug: every error path is meant to be counted, not panic).
    Panicked(Role),
}

impl fmt::Display for PipelineError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PipelineError::Config { field, expected } => {
                write!(f, "pipeline config: `{field}` must be {expected}")
            }
            PipelineError::Spawn(k) => write!(f, "cannot spawn pipeline thread: {k}"),
            PipelineError::Panicked(r) => write!(f, "pipeline {r} thread panicked"),
        }
    }
}

impl std::error::Error for PipelineError {}

/// Stops a running pipeline from anywhere (a Ctrl-C / SIGTERM handler, another thread).
///
/// ```no_run
/// # fn f(p: &facebridge::pipeline::Pipeline) {
/// let stopper = p.stopper();
/// ctrlc::set_handler(move || stopper.stop()).expect("signal handler");
/// # }
/// ```
#[derive(Debug, Clone)]
pub struct Stopper(Arc<AtomicBool>);

impl Stopper {
    /// Asks every thread to finish: the reader stops reading, the solver and emitter drain what
    /// is already in their rings, then all exit.
    pub fn stop(&self) {
        self.0.store(true, Ordering::Release);
    }

    /// Whether a stop was requested.
    pub fn is_stopped(&self) -> bool {
        self.0.load(Ordering::Acquire)
    }
}

/// A running pipeline.
pub struct Pipeline {
    stop: Arc<AtomicBool>,
    counters: Arc<Counters>,
    events: Receiver<Event>,
    hist_rx: Receiver<Hists>,
    hist_return: Sender<Hists>,
    latest: Option<Hists>,
    started: Instant,
    realtime: RealtimeStatus,
    reader: Option<JoinHandle<()>>,
    solver: Option<JoinHandle<Option<Hists>>>,
    emitter: Option<JoinHandle<Hists>>,
}

struct Flags {
    stop: Arc<AtomicBool>,
    reader_done: AtomicBool,
    solver_done: AtomicBool,
    /// Each pipeline thread's handle, by [`Role::index`], registered at its start: who to
    /// unpark when it waits in a [`Wait`].
    threads: [OnceLock<Thread>; 3],
    /// By [`Role::index`]: the thread is about to park (or parked) in a [`Wait`] and wants to
    /// be unparked by the side it waits for.
    waiting: [AtomicBool; 3],
}

impl Flags {
    fn new(stop: Arc<AtomicBool>) -> Flags {
        Flags {
            stop,
            reader_done: AtomicBool::new(false),
            solver_done: AtomicBool::new(false),
            threads: Default::default(),
            waiting: Default::default(),
        }
    }

    /// Set-up, first thing on each thread.
    fn register(&self, role: Role) {
        let _ = self.threads[role.index()].set(thread::current());
    }

    /// The caller just made room (popped a frame, returned a slot): wakes `role` if it waits for
    /// that in a [`Wait`]. A fence and a load when nobody waits; the unpark only when it does.
    fn wake_waiting(&self, role: Role) {
        fence(Ordering::SeqCst);
        if self.waiting[role.index()].load(Ordering::Relaxed)
            && self.waiting[role.index()].swap(false, Ordering::Relaxed)
        {
            if let Some(t) = self.threads[role.index()].get() {
                t.unpark();
            }
        }
    }
}

impl Pipeline {
    /// Allocates everything (buffers, rings, solved-frame slots, histograms) and starts the
    /// reader, solver and emitter threads. Nothing is allocated after this returns, on any
    /// pipeline thread, as long as the source, decoder, solver and sinks keep the same rule.
    pub fn spawn<S, D, V>(
        config: Config,
        source: S,
        decoder: D,
        solver: V,
        sinks: Vec<Box<dyn Sink + Send>>,
    ) -> Result<Pipeline, PipelineError>
    where
        S: PacketSource + Send + 'static,
        D: FrameDecoder + Send + 'static,
        V: Solver + Send + 'static,
    {
        if config.max_packet == 0 {
            return Err(PipelineError::Config {
                field: "max_packet",
                expected: "at least 1 byte",
            });
        }
        if config.input_ring == 0 {
            return Err(PipelineError::Config {
                field: "input_ring",
                expected: "at least 1 frame",
            });
        }
        if config.output_ring == 0 {
            return Err(PipelineError::Config {
                field: "output_ring",
                expected: "at least 1 frame",
            });
        }
        if let Deadline::Fixed(0) | Deadline::Auto { fallback_ns: 0 } = config.deadline {
            return Err(PipelineError::Config {
                field: "deadline",
                expected: "greater than 0 ns",
            });
        }
        if let Some(Err(expected)) = config.realtime.map(|r| r.validate()) {
            return Err(PipelineError::Config {
                field: "realtime",
                expected,
            });
        }
        let fixed = matches!(config.clock, ClockMode::Fixed { .. });
        if (config.lossless || fixed) && config.deadline != Deadline::None {
            return Err(PipelineError::Config {
                field: "deadline",
                expected: "Deadline::None in lossless or fixed-clock mode",
            });
        }
        let started = Instant::now();
        let config_realtime = config.realtime;
        let _ = clock::epoch();
        let counters = Arc::new(Counters::default());
        counters.deadline_ns.store(
            match config.deadline {
                Deadline::Auto { fallback_ns } => fallback_ns,
                Deadline::Fixed(ns) => ns,
                Deadline::None => u64::MAX,
            },
            Ordering::Release,
        );
        let stop = Arc::new(AtomicBool::new(false));
        let flags = Arc::new(Flags::new(stop.clone()));
        let (event_tx, events) = bounded(256);
        // Each thread reports the scheduling it got once, at start.
        let (sched_tx, sched_rx) = bounded::<(Role, SchedOutcome)>(3);

        let (in_prod, in_cons) = HeapRb::<MarkerFrame>::new(config.input_ring).split();
        let (out_prod, out_cons) = HeapRb::<SolvedFrame>::new(config.output_ring).split();
        // The solver holds one slot, the emitter at most two while it drains, the forward ring
        // at most `output_ring`: with three more slots the return ring is never empty when the
        // solver needs a slot after a successful push.
        let slots = config.output_ring + 3;
        let (mut free_prod, free_cons) = HeapRb::<SolvedFrame>::new(slots).split();
        let layout = solver.layout();
        let offsets_len = solver.offsets_len();
        for _ in 0..slots {
            let mut slot = SolvedFrame::new(layout);
            slot.offsets = vec![0.0; offsets_len];
            let _ = free_prod.try_push(slot);
        }

        let (hist_tx, hist_rx) = bounded::<Hists>(2);
        let (hist_return, hist_blank) = bounded::<Hists>(2);
        for _ in 0..2 {
            let _ = hist_return.try_send(Hists::new());
        }

        let spawn_err = |e: std::io::Error| PipelineError::Spawn(e.kind());

        let emit = Emit {
            counters: counters.clone(),
            events: event_tx.clone(),
            limit: RateLimit::new(config.events_per_second),
            sinks,
            hist_tx,
            hist_blank,
            hists: Hists::new(),
            clock: config.clock,
            interval_ns: u64::try_from(config.stats_interval.as_nanos()).unwrap_or(u64::MAX),
            last_publish_ns: clock::now_ns(),
            started_ns: clock::now_ns(),
        };
        let emitter_thread = config.sink_thread.emitter_thread(config.lossless);
        let (emitter, inline_emit) = if emitter_thread {
            let ctx = EmitterCtx {
                flags: flags.clone(),
                out_cons,
                free_prod,
                emit,
                sched: sched_tx.clone(),
                config: config.clone(),
            };
            let h = thread::Builder::new()
                .name("facebridge-emitter".into())
                .spawn(move || ctx.run())
                .map_err(spawn_err)?;
            (Some(h), None)
        } else {
            (None, Some(emit))
        };
        let solver_handle = {
            let ctx = SolverCtx {
                flags: flags.clone(),
                counters: counters.clone(),
                events: event_tx.clone(),
                limit: RateLimit::new(config.events_per_second),
                in_cons,
                out_prod,
                free_cons,
                solver,
                emitter: emitter.as_ref().map(|e| e.thread().clone()),
                emit: inline_emit,
                sched: sched_tx.clone(),
                config: config.clone(),
            };
            let spawned = thread::Builder::new()
                .name("facebridge-solver".into())
                .spawn(move || ctx.run());
            match spawned {
                Ok(h) => h,
                Err(e) => {
                    flags.stop.store(true, Ordering::Release);
                    flags.solver_done.store(true, Ordering::Release);
                    if let Some(em) = emitter {
                        let _ = em.join();
                    }
                    return Err(spawn_err(e));
                }
            }
        };
        let reader = {
            let ctx = ReaderCtx {
                flags: flags.clone(),
                counters: counters.clone(),
                events: event_tx,
                limit: RateLimit::new(config.events_per_second),
                in_prod,
                buf: vec![0u8; config.max_packet],
                source,
                decoder,
                solver: solver_handle.thread().clone(),
                sched: sched_tx,
                config,
                pushed: 0,
            };
            let spawned = thread::Builder::new()
                .name("facebridge-reader".into())
                .spawn(move || ctx.run());
            match spawned {
                Ok(h) => h,
                Err(e) => {
                    flags.stop.store(true, Ordering::Release);
                    flags.reader_done.store(true, Ordering::Release);
                    solver_handle.thread().unpark();
                    let _ = solver_handle.join();
                    if let Some(em) = emitter {
                        let _ = em.join();
                    }
                    return Err(spawn_err(e));
                }
            }
        };

        // Set-up, not per frame: wait for the three threads to say what scheduling they got,
        // so the caller can print it once before the first statistics line.
        let mut realtime = RealtimeStatus::not_requested();
        realtime.requested = config_realtime.map(|r| r.priority);
        realtime.emitter_thread = emitter_thread;
        let threads = if emitter.is_some() { 3 } else { 2 };
        for _ in 0..threads {
            match sched_rx.recv_timeout(Duration::from_secs(2)) {
                Ok((role, outcome)) => realtime.threads[role.index()] = outcome,
                Err(_) => break,
            }
        }
        if emitter.is_none() {
            // The sinks run on the solver thread: they have its scheduling.
            realtime.threads[Role::Emitter.index()] = realtime.threads[Role::Solver.index()];
        }
        Ok(Pipeline {
            stop,
            counters,
            events,
            hist_rx,
            hist_return,
            latest: None,
            started,
            realtime,
            reader: Some(reader),
            solver: Some(solver_handle),
            emitter,
        })
    }

    /// Whether the sinks run on an emitter thread of their own ([`Config::sink_thread`]).
    pub fn has_emitter_thread(&self) -> bool {
        self.emitter.is_some()
    }

    /// The scheduling each pipeline thread got ([`Config::realtime`]); its `Display` is the
    /// line to print once.
    pub fn realtime(&self) -> RealtimeStatus {
        self.realtime
    }

    /// A handle that stops the pipeline; give it to a signal handler.
    pub fn stopper(&self) -> Stopper {
        Stopper(self.stop.clone())
    }

    /// Error events from the real-time threads (rate-limited; every one is also counted).
    pub fn events(&self) -> &Receiver<Event> {
        &self.events
    }

    /// `true` once every thread has exited (the source ended, failed, or a stop was requested).
    pub fn is_finished(&self) -> bool {
        [
            self.reader.as_ref().map(|h| h.is_finished()),
            self.solver.as_ref().map(|h| h.is_finished()),
            self.emitter.as_ref().map(|h| h.is_finished()),
        ]
        .iter()
        .all(|f| f.unwrap_or(true))
    }

    /// A snapshot of the counters now, with the most recent histogram copy the emitter published
    /// (at most [`Config::stats_interval`] old). Runs on the control side; may allocate.
    pub fn stats(&mut self) -> Stats {
        while let Ok(h) = self.hist_rx.try_recv() {
            if let Some(old) = self.latest.replace(h) {
                let _ = self.hist_return.try_send(old);
            }
        }
        let hists = match &self.latest {
            Some(h) => h.clone(),
            None => Hists::new(),
        };
        self.counters.snapshot(self.elapsed_ns(), hists)
    }

    fn elapsed_ns(&self) -> u64 {
        u64::try_from(self.started.elapsed().as_nanos()).unwrap_or(u64::MAX)
    }

    /// Requests a stop and waits for every thread; returns the final statistics (`in_flight` is
    /// 0: the solver and emitter drain their rings before exiting).
    pub fn stop(self) -> Result<Stats, PipelineError> {
        self.stop.store(true, Ordering::Release);
        self.wait()
    }

    /// Waits for the pipeline to finish by itself (source ended or failed, or a [`Stopper`]
    /// was used) and returns the final statistics.
    pub fn wait(mut self) -> Result<Stats, PipelineError> {
        let mut result = Ok(());
        if let Some(h) = self.reader.take() {
            if h.join().is_err() {
                result = Err(PipelineError::Panicked(Role::Reader));
            }
        }
        let mut hists = None;
        if let Some(h) = self.solver.take() {
            match h.join() {
                Ok(h) => hists = h,
                Err(_) if result.is_ok() => result = Err(PipelineError::Panicked(Role::Solver)),
                Err(_) => {}
            }
        }
        if let Some(h) = self.emitter.take() {
            match h.join() {
                Ok(h) => hists = Some(h),
                Err(_) if result.is_ok() => result = Err(PipelineError::Panicked(Role::Emitter)),
                Err(_) => {}
            }
        }
        result?;
        let hists = hists.unwrap_or_else(Hists::new);
        Ok(self.counters.snapshot(self.elapsed_ns(), hists))
    }
}

impl Drop for Pipeline {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(h) = self.reader.take() {
            let _ = h.join();
        }
        if let Some(h) = self.solver.take() {
            let _ = h.join();
        }
        if let Some(h) = self.emitter.take() {
            let _ = h.join();
        }
    }
}

fn report(events: &Sender<Event>, limit: &mut RateLimit, counters: &Counters, event: Event) {
    if limit.allow(clock::now_ns()) {
        match events.try_send(event) {
            Ok(()) => return,
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {}
        }
    }
    Counters::bump(&counters.events_suppressed);
}

/// Counts a failed sink call (one per failed send) and reports it.
fn sink_failed(
    events: &Sender<Event>,
    limit: &mut RateLimit,
    counters: &Counters,
    sink: usize,
    frame: u32,
    error: SinkError,
) {
    counters
        .sink_errors
        .fetch_add(u64::from(error.failures.max(1)), Ordering::Release);
    report(
        events,
        limit,
        counters,
        Event::SinkFailed { sink, frame, error },
    );
}

/// `spin_loop` hints between two re-checks of a [`Wait`] while it spins.
const SPIN_HINTS: u32 = 16;

/// A wait for the other side of a ring (lossless back-pressure: the reader for room in the
/// reader → solver ring, the solver for a free slot or for the emitter to take its frame; and
/// the hand-over at shutdown). The caller re-checks its condition between calls to
/// [`Wait::round`], which first spins for at most [`Config::wait_spin`] (the other thread is
/// usually mid-frame on the other core and done within microseconds), then parks until the
/// other side makes room and unparks it ([`Flags::wake_waiting`]: after every pop and every
/// returned slot), or [`Config::idle_park`] passes.
///
/// Before, the wait spun for 16 rounds of 64 hints and then slept 50 µs at a time, polling:
/// `perf record` of a points replay at `--speed max` (load 6–8) put ~26 % of the samples in
/// that spinning, and each 50 µs sleep (plus the kernel's timer slack) paced the replay,
/// while on 2 cores a spinning thread takes the core from the thread it waits for.
///
/// Never `yield_now`: under EEVDF (Linux ≥ 6.6) `sched_yield` moves the caller's virtual
/// deadline a whole slice later on every call, so a yielding loop keeps the CPU busy *and* puts
/// the thread behind everything else for many slices once it has work again; under
/// `SCHED_FIFO` (`--realtime`) a yield only lets threads of the same priority run, so the loop
/// would starve every time-shared thread on its core (the OSC receiver, the simulator). A park
/// gives the core away for real.
///
/// No lost wake-up: before its first park the waiter raises its `waiting` flag, fences and
/// re-checks once more; the other side fences after making room and then reads the flag
/// ([`Flags::wake_waiting`]), so one of the two sees the other. The park's timeout bounds
/// anything else (a thread not registered yet).
#[derive(Debug, Default)]
struct Wait {
    /// When the wait began (`None`: not waiting).
    since: Option<u64>,
    /// The `waiting` flag is raised (and the caller has re-checked after it).
    armed: bool,
}

impl Wait {
    /// One round of the wait for `role`, after a re-check that failed.
    fn round(&mut self, flags: &Flags, role: Role, config: &Config, counters: &Counters) {
        let now = clock::now_ns();
        let since = *self.since.get_or_insert_with(|| {
            Counters::bump(&counters.waits);
            now
        });
        let spin = u64::try_from(config.wait_spin.as_nanos()).unwrap_or(u64::MAX);
        if now.saturating_sub(since) < spin {
            for _ in 0..SPIN_HINTS {
                std::hint::spin_loop();
            }
        } else if !self.armed {
            flags.waiting[role.index()].store(true, Ordering::Relaxed);
            fence(Ordering::SeqCst);
            self.armed = true;
        } else {
            Counters::bump(&counters.wait_parks);
            thread::park_timeout(config.idle_park);
            // Woken or timed out: raise the flag again before the next park.
            self.armed = false;
        }
    }

    /// The condition holds: the wait is over.
    fn done(&mut self, flags: &Flags, role: Role) {
        if self.since.take().is_some() {
            flags.waiting[role.index()].store(false, Ordering::Relaxed);
        }
        self.armed = false;
    }
}

/// Frames in the window of [`PeriodWindow`].
const PERIOD_WINDOW: usize = 32;

/// Frames before [`PeriodWindow`] gives an estimate (until then the fallback deadline holds):
/// one early gap — the first packets after the multicast join, a scheduling hiccup — must not
/// become the deadline.
const PERIOD_MIN_FRAMES: usize = 8;

/// The stream's frame period from the receive times of the last [`PERIOD_WINDOW`] frames:
/// `(newest − oldest) / frames between them`.
///
/// Not an average of inter-arrival times (the estimate before): when the reader is not
/// scheduled for a few milliseconds, the packets queued meanwhile are read back to back, and
/// an exponential average (weight 1/8) of one long gap and then near-zero gaps first stretched
/// the estimate and then cut it — and with it [`Deadline::Auto`] — by a quarter after an
/// eight-period stall (`(1 + 7/8)·(7/8)⁷ ≈ 0.74`), for the frames right after the stall,
/// exactly when the solver is behind too. The span of a window is unaffected by how arrivals bunch inside it
/// (a burst's last packet still arrives about when it is due), so the estimate stays within a
/// few per cent of the true period. Fixed array: no allocation on the reader's path.
#[derive(Debug, Default)]
struct PeriodWindow {
    times: [u64; PERIOD_WINDOW],
    /// Frames pushed since the last reset.
    count: usize,
}

impl PeriodWindow {
    /// Adds a receive time; the period once [`PERIOD_MIN_FRAMES`] frames are known. A time that goes backwards
    /// (a replay loop under the log clock) restarts the window.
    fn push(&mut self, recv_ns: u64) -> Option<u64> {
        if self.count > 0 && recv_ns < self.times[(self.count - 1) % PERIOD_WINDOW] {
            self.count = 0;
        }
        self.times[self.count % PERIOD_WINDOW] = recv_ns;
        self.count += 1;
        if self.count < PERIOD_MIN_FRAMES {
            return None;
        }
        let span = (self.count - 1).min(PERIOD_WINDOW - 1);
        let oldest = self.times[(self.count - 1 - span) % PERIOD_WINDOW];
        let period = (recv_ns - oldest) / span as u64;
        (period > 0).then_some(period)
    }
}

/// Exponentially weighted moving average with weight 1/8, in integer nanoseconds.
fn ewma(avg: u64, sample: u64) -> u64 {
    if avg == 0 {
        sample
    } else {
        avg - avg / 8 + sample / 8
    }
}

/// What [`OrderGate::check`] decided for a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Order {
    /// Newer than every frame taken in its epoch: it goes on.
    Newer,
    /// The first frame of a new epoch (the source said so, or the number jumped far back): it
    /// goes on, and the epoch is counted.
    NewEpoch,
    /// Its number was already taken in this epoch.
    Duplicate,
    /// Older than the newest frame taken in this epoch (and not a duplicate of one taken).
    Stale,
}

/// Frame order per stream epoch, decided on the reader thread before a frame enters the ring:
/// a frame goes on only if its number is newer than every number taken so far in its epoch, so
/// the ring, the solver's latest-wins pick and every sink only ever see frame numbers that
/// increase within an epoch (a reordered N−1 after N is stale; it never supersedes N).
///
/// Numbers compare in serial-number arithmetic (RFC 1982: the wrapping difference as `i32`), so
/// NatNet's `i32` and serial `u32` counters may wrap. A 64-bit window of the numbers taken tells
/// a duplicate from a stale frame. An epoch ends when the source says so
/// ([`PacketSource::epoch`]) or when a number is more than [`Config::restart_jump`] below the
/// newest; a straggler of the previous epoch that arrives after the jump is stale. A handful of
/// integer operations, no allocation.
#[derive(Debug, Default)]
struct OrderGate {
    source_epoch: u64,
    /// The newest number taken in this epoch (`None`: no frame yet).
    last: Option<u32>,
    /// Bit `i`: number `last − i` was taken.
    taken: u64,
    /// The previous epoch's newest number (for its stragglers).
    previous: Option<u32>,
    restart_jump: u32,
}

impl OrderGate {
    fn new(restart_jump: u32) -> Self {
        OrderGate {
            restart_jump,
            ..OrderGate::default()
        }
    }

    fn start(&mut self, frame: u32) {
        self.previous = self.last;
        self.last = Some(frame);
        self.taken = 1;
    }

    /// Whether `frame` would be taken with numbers missing before it (2 – 64 ahead of the
    /// newest in the same epoch): the reorder window holds it back.
    fn gap_before(&self, source_epoch: u64, frame: u32) -> bool {
        let Some(last) = self.last else { return false };
        let step = frame.wrapping_sub(last) as i32;
        source_epoch == self.source_epoch
            && (2..=64).contains(&step)
            && step.unsigned_abs() <= self.restart_jump
    }

    /// Whether `frame` lies between the newest taken and `held` (same epoch): it fills the gap
    /// before a held frame.
    fn fills_gap(&self, source_epoch: u64, frame: u32, held: u32) -> bool {
        let Some(last) = self.last else { return false };
        source_epoch == self.source_epoch
            && frame.wrapping_sub(last) as i32 > 0
            && held.wrapping_sub(frame) as i32 > 0
    }

    /// Whether `frame` is the very next number after the newest taken.
    fn is_next(&self, frame: u32) -> bool {
        self.last.is_some_and(|l| frame.wrapping_sub(l) == 1)
    }

    fn check(&mut self, source_epoch: u64, frame: u32) -> Order {
        if source_epoch != self.source_epoch {
            self.source_epoch = source_epoch;
            let had_frames = self.last.is_some();
            self.start(frame);
            return if had_frames {
                Order::NewEpoch
            } else {
                Order::Newer
            };
        }
        let Some(last) = self.last else {
            self.start(frame);
            return Order::Newer;
        };
        let step = frame.wrapping_sub(last) as i32;
        if step > 0 {
            let straggler = self.previous.is_some_and(|p| {
                u32::try_from(step).is_ok_and(|s| s > self.restart_jump)
                    && (0..=i64::from(self.restart_jump))
                        .contains(&i64::from(p.wrapping_sub(frame) as i32))
            });
            if straggler {
                return Order::Stale;
            }
            let step = step.unsigned_abs();
            self.taken = if step >= 64 {
                1
            } else {
                (self.taken << step) | 1
            };
            self.last = Some(frame);
            return Order::Newer;
        }
        let back = step.unsigned_abs();
        if back > self.restart_jump {
            self.start(frame);
            Order::NewEpoch
        } else if back < 64 && (self.taken >> back) & 1 == 1 {
            Order::Duplicate
        } else {
            Order::Stale
        }
    }
}

/// A frame the reorder window holds back ([`Config::reorder_window`]).
#[derive(Debug, Clone, Copy)]
struct Held {
    frame: MarkerFrame,
    /// The source epoch it arrived in.
    epoch: u64,
    /// When it goes on even if the gap before it stays open.
    until: Instant,
    /// The gap before it is filled: it goes on as soon as the frames before it are settled
    /// (solved and sent, or dropped): pushed together, the solver's and the emitter's
    /// latest-wins would supersede the older one.
    filled: bool,
}

/// How long a held frame whose gap was filled waits at most for the frames before it to be
/// settled (a solver or emitter not scheduled for longer on a loaded machine: it goes on).
const FILLED_WAIT: Duration = Duration::from_millis(2);

struct ReaderCtx<S, D> {
    flags: Arc<Flags>,
    counters: Arc<Counters>,
    events: Sender<Event>,
    limit: RateLimit,
    in_prod: HeapProd<MarkerFrame>,
    buf: Vec<u8>,
    source: S,
    decoder: D,
    solver: Thread,
    sched: Sender<(Role, SchedOutcome)>,
    config: Config,
    /// Frames handed on to the ring (or its stage) so far.
    pushed: u64,
}

impl<S: PacketSource, D: FrameDecoder> ReaderCtx<S, D> {
    fn run(mut self) {
        thread_start(&self.config, &self.flags, Role::Reader, &self.sched);
        let mut buf = std::mem::take(&mut self.buf);
        let mut frame = MarkerFrame::default();
        // A frame the ring had no room for. The reader never blocks on a full ring: the newest
        // frame waits here and a newer one replaces it (the replaced one counts as superseded),
        // so what the solver gets next is always the newest frame the reader has.
        let mut staged: Option<MarkerFrame> = None;
        let mut period = PeriodWindow::default();
        let mut order = OrderGate::new(self.config.restart_jump);
        let window = if self.source.can_poll() {
            self.config.reorder_window
        } else {
            Duration::ZERO
        };
        let mut held: Option<Held> = None;
        loop {
            if let Some(f) = staged.take() {
                match self.in_prod.try_push(f) {
                    Ok(()) => self.solver.unpark(),
                    Err(f) => staged = Some(f),
                }
            }
            if self.flags.stop.load(Ordering::Acquire) {
                break;
            }
            if held.as_ref().is_some_and(|h| h.filled)
                && staged.is_none()
                && self.settled_downstream() >= self.pushed
            {
                if let Some(h) = held.take() {
                    self.pass(&mut order, &mut period, &mut staged, h, true);
                }
            }
            let got = match held.as_ref().map(|h| h.until) {
                // A frame waits for the gap before it: take only what is there or comes
                // within the window, without blocking.
                Some(until) => {
                    let left = until.saturating_duration_since(Instant::now());
                    match self.source.poll_packet(&mut buf, left.min(POLL_SLICE)) {
                        Err(SourceError::Timeout) => {
                            if left.is_zero() {
                                if let Some(h) = held.take() {
                                    self.pass(&mut order, &mut period, &mut staged, h, true);
                                }
                            } else {
                                std::hint::spin_loop();
                            }
                            continue;
                        }
                        other => other,
                    }
                }
                None => self.source.next_packet(&mut buf),
            };
            let rx = match got {
                Ok(rx) => rx,
                Err(SourceError::Timeout) => continue,
                Err(SourceError::End) => {
                    report(
                        &self.events,
                        &mut self.limit,
                        &self.counters,
                        Event::SourceEnded,
                    );
                    break;
                }
                Err(SourceError::Rejected(why)) => {
                    Counters::bump(&self.counters.received);
                    match why {
                        Rejected::Foreign => Counters::bump(&self.counters.foreign),
                        Rejected::Unlabeled => Counters::bump(&self.counters.unlabeled),
                        Rejected::Malformed { reason, error } => {
                            self.counters.bump_malformed(reason);
                            let packet = self.counters.received.load(Ordering::Relaxed);
                            let ev = Event::Malformed { packet, error };
                            report(&self.events, &mut self.limit, &self.counters, ev);
                        }
                    }
                    continue;
                }
                Err(e @ SourceError::TooLarge { .. }) => {
                    Counters::bump(&self.counters.received);
                    self.counters.bump_malformed(MalformedReason::TooLarge);
                    report(
                        &self.events,
                        &mut self.limit,
                        &self.counters,
                        Event::Source(e),
                    );
                    continue;
                }
                Err(e @ SourceError::Io { retry, .. }) => {
                    Counters::bump(&self.counters.source_errors);
                    report(
                        &self.events,
                        &mut self.limit,
                        &self.counters,
                        Event::Source(e),
                    );
                    if retry {
                        continue;
                    }
                    break;
                }
            };
            Counters::bump(&self.counters.received);
            let packet_no = self.counters.received.load(Ordering::Relaxed);
            if rx.len > buf.len() {
                self.counters.bump_malformed(MalformedReason::TooLarge);
                let e = SourceError::TooLarge { len: rx.len };
                report(
                    &self.events,
                    &mut self.limit,
                    &self.counters,
                    Event::Source(e),
                );
                continue;
            }
            frame.clear();
            frame.recv_ns = rx.recv_ns;
            match self.decoder.decode(&buf[..rx.len], &rx, &mut frame) {
                Ok(Decoded::Frame) => {
                    let epoch = self.source.epoch();
                    let now = Instant::now();
                    let this = Held {
                        frame,
                        epoch,
                        until: now + window,
                        filled: false,
                    };
                    if let Some(h) = held.take() {
                        if epoch == h.epoch && frame.frame == h.frame.frame {
                            // A duplicate of the held frame: it keeps waiting for the gap.
                            Counters::bump(&self.counters.duplicate);
                            held = Some(h);
                            continue;
                        }
                        if order.fills_gap(epoch, frame.frame, h.frame.frame) {
                            // The reordered frame the held one waited for (or one of them).
                            self.pass(&mut order, &mut period, &mut staged, this, false);
                            let filled = order.is_next(h.frame.frame);
                            held = Some(Held {
                                filled,
                                until: if filled {
                                    h.until.max(now + FILLED_WAIT)
                                } else {
                                    h.until
                                },
                                ..h
                            });
                            continue;
                        }
                        self.pass(&mut order, &mut period, &mut staged, h, true);
                    }
                    if !window.is_zero() && order.gap_before(epoch, frame.frame) {
                        // Its receive time counts for the period now, in arrival order.
                        self.note_period(&mut period, frame.recv_ns);
                        held = Some(this);
                        continue;
                    }
                    self.pass(&mut order, &mut period, &mut staged, this, false);
                }
                Ok(Decoded::Control) => Counters::bump(&self.counters.control),
                Ok(Decoded::Unlabeled) => Counters::bump(&self.counters.unlabeled),
                Err(e) => {
                    self.counters.bump_malformed(self.decoder.reason(&e));
                    let error = ErrorText::of(&e);
                    report(
                        &self.events,
                        &mut self.limit,
                        &self.counters,
                        Event::Malformed {
                            packet: packet_no,
                            error,
                        },
                    );
                }
            }
        }
        if let Some(h) = held.take() {
            self.pass(&mut order, &mut period, &mut staged, h, true);
        }
        // Hand over the last staged frame: the solver keeps running until `reader_done`.
        let mut wait = Wait::default();
        while let Some(f) = staged.take() {
            match self.in_prod.try_push(f) {
                Ok(()) => self.solver.unpark(),
                Err(f) => {
                    staged = Some(f);
                    self.solver.unpark();
                    wait.round(&self.flags, Role::Reader, &self.config, &self.counters);
                }
            }
        }
        wait.done(&self.flags, Role::Reader);
        self.flags.reader_done.store(true, Ordering::Release);
        self.solver.unpark();
    }

    /// Frames the solver and emitter have settled: superseded, late, failed, withheld or
    /// emitted (with what the reader itself superseded from its stage). Equal to
    /// [`ReaderCtx::pushed`] when nothing the reader handed on is in flight.
    fn settled_downstream(&self) -> u64 {
        let c = &self.counters;
        let get = |a: &std::sync::atomic::AtomicU64| a.load(Ordering::Acquire);
        get(&c.superseded) + get(&c.late) + get(&c.failed) + get(&c.withheld) + get(&c.emitted)
    }

    /// The frame period from receive times, and the automatic deadline with it.
    fn note_period(&self, period: &mut PeriodWindow, recv_ns: u64) {
        if let Some(period_ns) = period.push(recv_ns) {
            self.counters.period_ns.store(period_ns, Ordering::Relaxed);
            if let Deadline::Auto { .. } = self.config.deadline {
                self.counters
                    .deadline_ns
                    .store(period_ns, Ordering::Relaxed);
            }
        }
    }

    /// A decoded frame through the order gate and into the ring (latest wins, or back-pressure
    /// when lossless). `period_noted`: its receive time already went into the period estimate
    /// (a frame the reorder window held).
    fn pass(
        &mut self,
        order: &mut OrderGate,
        period: &mut PeriodWindow,
        staged: &mut Option<MarkerFrame>,
        h: Held,
        period_noted: bool,
    ) {
        let mut frame = h.frame;
        match order.check(h.epoch, frame.frame) {
            Order::Newer => {}
            Order::NewEpoch => Counters::bump(&self.counters.epochs),
            Order::Duplicate => {
                Counters::bump(&self.counters.duplicate);
                return;
            }
            Order::Stale => {
                Counters::bump(&self.counters.stale);
                return;
            }
        }
        frame.parsed_ns = self.config.clock.stamp(frame.recv_ns);
        self.pushed += 1;
        if !period_noted {
            self.note_period(period, frame.recv_ns);
        }
        if self.config.lossless {
            // Back-pressure: wait for the solver instead of superseding.
            let mut wait = Wait::default();
            let mut f = frame;
            loop {
                match self.in_prod.try_push(f) {
                    Ok(()) => {
                        self.solver.unpark();
                        break;
                    }
                    Err(back) if self.flags.stop.load(Ordering::Acquire) => {
                        *staged = Some(back);
                        break;
                    }
                    Err(back) => {
                        f = back;
                        self.solver.unpark();
                        wait.round(&self.flags, Role::Reader, &self.config, &self.counters);
                    }
                }
            }
            wait.done(&self.flags, Role::Reader);
        } else {
            if staged.take().is_some() {
                Counters::bump(&self.counters.superseded);
            }
            match self.in_prod.try_push(frame) {
                Ok(()) => self.solver.unpark(),
                Err(f) => *staged = Some(f),
            }
        }
    }
}

struct SolverCtx<V> {
    flags: Arc<Flags>,
    counters: Arc<Counters>,
    events: Sender<Event>,
    limit: RateLimit,
    in_cons: HeapCons<MarkerFrame>,
    out_prod: HeapProd<SolvedFrame>,
    free_cons: HeapCons<SolvedFrame>,
    solver: V,
    /// The emitter thread (`None`: the sinks run here, in `emit`).
    emitter: Option<Thread>,
    emit: Option<Emit>,
    sched: Sender<(Role, SchedOutcome)>,
    config: Config,
}

impl<V: Solver> SolverCtx<V> {
    fn wake_emitter(&self) {
        if let Some(t) = &self.emitter {
            t.unpark();
        }
    }

    fn deadline_ns(&self) -> u64 {
        match self.config.deadline {
            Deadline::None => u64::MAX,
            Deadline::Fixed(ns) => ns,
            Deadline::Auto { .. } => self.counters.deadline_ns.load(Ordering::Relaxed),
        }
    }

    fn run(mut self) -> Option<Hists> {
        thread_start(&self.config, &self.flags, Role::Solver, &self.sched);
        let mut slot: Option<SolvedFrame> = self.free_cons.try_pop();
        // `pending`: `slot` holds a solved frame the forward ring had no room for yet.
        let mut pending = false;
        // Predicted solve time: an average over solves that finished in time, so one slow
        // outlier (which is dropped as late anyway) does not make the following frames look late.
        let mut predicted_ns = 0u64;
        let lossless = self.config.lossless;
        let mut wait = Wait::default();
        loop {
            if pending {
                if let Some(s) = slot.take() {
                    match self.out_prod.try_push(s) {
                        Ok(()) => {
                            pending = false;
                            self.wake_emitter();
                            slot = self.free_cons.try_pop();
                        }
                        Err(s) => slot = Some(s),
                    }
                }
            }
            if lossless {
                // Back-pressure: never replace an unsent frame, never take a frame without a
                // slot to solve it into.
                if slot.is_none() {
                    slot = self.free_cons.try_pop();
                }
                if pending || slot.is_none() {
                    self.wake_emitter();
                    wait.round(&self.flags, Role::Solver, &self.config, &self.counters);
                    continue;
                }
                wait.done(&self.flags, Role::Solver);
            }
            // Latest wins: take the newest frame, count the older ones as superseded (lossless:
            // the oldest, in order).
            let mut newest: Option<MarkerFrame> = None;
            if lossless {
                newest = self.in_cons.try_pop();
            } else {
                while let Some(f) = self.in_cons.try_pop() {
                    if newest.replace(f).is_some() {
                        Counters::bump(&self.counters.superseded);
                    }
                }
            }
            if newest.is_some() {
                // Room in the ring: a reader waiting for it (lossless, or its last frame at
                // shutdown) goes on.
                self.flags.wake_waiting(Role::Reader);
            }
            let Some(input) = newest else {
                if self.flags.reader_done.load(Ordering::Acquire) && self.in_cons.is_empty() {
                    if !pending {
                        break;
                    }
                    self.wake_emitter();
                    wait.round(&self.flags, Role::Solver, &self.config, &self.counters);
                } else {
                    thread::park_timeout(self.config.idle_park);
                    if let Some(e) = self.emit.as_mut() {
                        e.idle();
                    }
                }
                continue;
            };
            if slot.is_none() {
                slot = self.free_cons.try_pop();
            }
            let Some(out) = slot.as_mut() else {
                // Unreachable with `output_ring + 3` slots; counted rather than lost if it ever is.
                Counters::bump(&self.counters.superseded);
                continue;
            };
            let start = clock::now_ns();
            let deadline = input.recv_ns.saturating_add(self.deadline_ns());
            if start >= deadline || start.saturating_add(predicted_ns) > deadline {
                // The cause first, then the total (a snapshot reads the total last).
                Counters::bump(if start >= deadline {
                    &self.counters.late_at_pickup
                } else {
                    &self.counters.late_predicted
                });
                Counters::bump(&self.counters.late);
                continue;
            }
            if pending {
                // The emitter has not taken the previous solved frame; this one replaces it.
                pending = false;
                Counters::bump(&self.counters.superseded);
            }
            out.frame = input.frame;
            out.model_generation = input.model_generation;
            out.source_time = input.source_time;
            out.recv_ns = input.recv_ns;
            out.parsed_ns = input.parsed_ns;
            out.solve_start_ns = match self.config.clock {
                ClockMode::Live => start,
                ClockMode::Fixed { .. } => input.recv_ns,
            };
            out.solved_ns = 0;
            out.deformed_ns = 0;
            out.sent_ns = 0;
            let layout = out.layout();
            let offsets_len = out.offsets.len();
            let result = self.solver.solve_into(&input, out);
            let done = clock::now_ns();
            out.deformed_ns = done;
            if out.solved_ns == 0 {
                out.solved_ns = done;
            }
            if let ClockMode::Fixed { .. } = self.config.clock {
                out.solved_ns = input.recv_ns;
                out.deformed_ns = input.recv_ns;
            }
            match result {
                Err(e) if self.solver.withheld(&e) => Counters::bump(&self.counters.withheld),
                Err(e) => {
                    Counters::bump(&self.counters.failed);
                    let error = ErrorText::of(&e);
                    let ev = Event::SolveFailed {
                        frame: input.frame,
                        error,
                    };
                    report(&self.events, &mut self.limit, &self.counters, ev);
                }
                Ok(()) if out.layout() != layout || out.offsets.len() != offsets_len => {
                    Counters::bump(&self.counters.failed);
                    let error = ErrorText::of(&"solver resized the output frame");
                    let ev = Event::SolveFailed {
                        frame: input.frame,
                        error,
                    };
                    report(&self.events, &mut self.limit, &self.counters, ev);
                    // Never reuse a slot with the wrong size: give it back its layout.
                    out.points.resize(layout.points, glam::Vec3::ZERO);
                    out.vertices.resize(layout.vertices, glam::Vec3::ZERO);
                    out.offsets.resize(offsets_len, 0.0);
                }
                Ok(()) if done > deadline => Counters::bump(&self.counters.late),
                Ok(()) => {
                    // A solve that was preempted but still finished in time says nothing about
                    // the next one: clamp each sample to twice the prediction, so one 2 ms
                    // preemption cannot make the next frames look late (a real change of cost
                    // still doubles the prediction within ~6 frames).
                    let took = done - start;
                    let sample = match predicted_ns {
                        0 => took,
                        p => took.min(p.saturating_mul(2)),
                    };
                    predicted_ns = ewma(predicted_ns, sample);
                    match self.emit.as_mut() {
                        // Sent where it was solved: no hand-off, the slot stays here.
                        Some(e) => e.frame(out),
                        None => pending = true,
                    }
                }
            }
        }
        self.flags.solver_done.store(true, Ordering::Release);
        self.wake_emitter();
        self.emit.take().map(Emit::finish)
    }
}

/// The sinks' side of the pipeline: the sinks, the latency histograms and the periodic
/// hand-over of histogram copies (control side) and counts (sinks). Runs on the emitter thread
/// ([`Config::sink_thread`]) or on the solver thread right after each solve.
struct Emit {
    counters: Arc<Counters>,
    events: Sender<Event>,
    limit: RateLimit,
    sinks: Vec<Box<dyn Sink + Send>>,
    hist_tx: Sender<Hists>,
    hist_blank: Receiver<Hists>,
    hists: Hists,
    clock: ClockMode,
    interval_ns: u64,
    last_publish_ns: u64,
    /// [`clock::now_ns`] at spawn, for [`super::Counts::elapsed_ns`].
    started_ns: u64,
}

impl Emit {
    /// Stamps `frame` sent, hands it to every sink, counts it and records its latencies.
    fn frame(&mut self, frame: &mut SolvedFrame) {
        frame.sent_ns = self.clock.stamp(frame.recv_ns);
        for (i, sink) in self.sinks.iter_mut().enumerate() {
            if let Err(error) = sink.emit(frame) {
                let (events, limit) = (&self.events, &mut self.limit);
                sink_failed(events, limit, &self.counters, i, frame.frame, error);
            }
        }
        let done = clock::now_ns();
        Counters::bump(&self.counters.emitted);
        if self.clock == ClockMode::Live {
            let h = &mut self.hists;
            let rec = |hist: &mut hdrhistogram::Histogram<u64>, to: u64, from: u64| {
                hist.saturating_record(to.saturating_sub(from).max(1));
            };
            rec(&mut h.latency, done, frame.recv_ns);
            rec(&mut h.solve, frame.deformed_ns, frame.solve_start_ns);
            rec(&mut h.to_solver, frame.solve_start_ns, frame.parsed_ns);
            rec(&mut h.to_sinks, frame.sent_ns, frame.deformed_ns);
        }
        self.publish(done);
    }

    /// Nothing to send: still publish on time.
    fn idle(&mut self) {
        self.publish(clock::now_ns());
    }

    /// Hands the counters to every sink ([`Sink::stats`]).
    fn send_stats(&mut self) {
        let counts = self
            .counters
            .counts(clock::now_ns().saturating_sub(self.started_ns));
        for (i, sink) in self.sinks.iter_mut().enumerate() {
            if let Err(error) = sink.stats(&counts) {
                sink_failed(&self.events, &mut self.limit, &self.counters, i, 0, error);
            }
        }
    }

    /// Every stats interval: the histogram copy for the control side and, on the live clock,
    /// the counters for the sinks (a fixed-clock replay sends them once, at the end, so its
    /// output does not depend on timing).
    fn publish(&mut self, now: u64) {
        if now.saturating_sub(self.last_publish_ns) < self.interval_ns {
            return;
        }
        self.last_publish_ns = now;
        if let Ok(mut copy) = self.hist_blank.try_recv() {
            copy.copy_from(&self.hists);
            let _ = self.hist_tx.try_send(copy);
        }
        if self.clock == ClockMode::Live {
            self.send_stats();
        }
    }

    /// The final counters to the sinks (every packet settled: the reader and solver are done),
    /// then each sink's `finish`.
    fn finish(mut self) -> Hists {
        self.send_stats();
        for (i, sink) in self.sinks.iter_mut().enumerate() {
            if let Err(error) = sink.finish() {
                let (events, limit) = (&self.events, &mut self.limit);
                sink_failed(events, limit, &self.counters, i, 0, error);
            }
        }
        self.hists
    }
}

/// The emitter thread of [`Config::sink_thread`]: takes the newest solved frame from the
/// forward ring, runs the sinks on it and returns the slot.
struct EmitterCtx {
    flags: Arc<Flags>,
    out_cons: HeapCons<SolvedFrame>,
    free_prod: HeapProd<SolvedFrame>,
    emit: Emit,
    sched: Sender<(Role, SchedOutcome)>,
    config: Config,
}

impl EmitterCtx {
    fn recycle(&mut self, f: SolvedFrame) {
        // The return ring holds every slot, so this cannot fail; a failure would only shrink the
        // pool (the solver then counts frames it has no slot for).
        let _ = self.free_prod.try_push(f);
    }

    fn run(mut self) -> Hists {
        thread_start(&self.config, &self.flags, Role::Emitter, &self.sched);
        loop {
            let mut newest: Option<SolvedFrame> = None;
            if self.config.lossless {
                newest = self.out_cons.try_pop();
            } else {
                while let Some(f) = self.out_cons.try_pop() {
                    if let Some(old) = newest.replace(f) {
                        Counters::bump(&self.emit.counters.superseded);
                        self.recycle(old);
                    }
                }
            }
            let Some(mut frame) = newest else {
                if self.flags.solver_done.load(Ordering::Acquire) && self.out_cons.is_empty() {
                    break;
                }
                thread::park_timeout(self.config.idle_park);
                self.emit.idle();
                continue;
            };
            // Room in the forward ring, then a free slot: a solver waiting for either goes on.
            self.flags.wake_waiting(Role::Solver);
            self.emit.frame(&mut frame);
            self.recycle(frame);
            self.flags.wake_waiting(Role::Solver);
        }
        self.emit.finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn period_window_ignores_bunched_arrivals() {
        let period = 2_777_778u64;
        let mut w = PeriodWindow::default();
        let mut t = 1_000;
        assert_eq!(w.push(t), None);
        for i in 1..100 {
            t += period;
            match w.push(t) {
                None => assert!(i + 1 < PERIOD_MIN_FRAMES, "no estimate after {i} gaps"),
                Some(p) => assert!(p.abs_diff(period) <= 1, "{p}"),
            }
        }
        // The reader is not scheduled for eight periods, then reads the queued packets back to
        // back: the window's estimate stays close; the old average of gaps fell by a quarter.
        let mut avg = period;
        let stalled = t + 8 * period;
        let mut worst = period;
        for i in 0..8u64 {
            let at = stalled + i * 5_000;
            let gap = at - t;
            t = at;
            avg = ewma(avg, gap);
            worst = worst.min(w.push(at).unwrap());
        }
        assert!(worst > period * 9 / 10, "window {worst}");
        assert!(avg < period * 8 / 10, "ewma {avg}");
        // Time going backwards (a replay loop) restarts the window.
        assert_eq!(w.push(10), None);
        for i in 1..PERIOD_MIN_FRAMES as u64 {
            let got = w.push(10 + i * period);
            assert_eq!(got.is_some(), i + 1 >= PERIOD_MIN_FRAMES as u64, "{i}");
        }
    }
}
