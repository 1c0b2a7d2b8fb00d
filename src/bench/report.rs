//! Turning receiver records and pipeline statistics into the reported figures, the text table
//! and the JSON document.

use std::fmt::Write as _;

use hdrhistogram::Histogram;
use serde::Serialize;

use super::machine::Machine;
use super::plot::{Curve, PlotData, Series};
use super::receiver::{FrameRecord, ReceiverCounts};
use super::summary::{new_histogram, record, Percentiles, Ratios};
use super::wallclock::WallToMono;

/// The intervals of one frame's trip, in order. `from → to` name the stamps.
pub const STAGES: [(&str, &str, &str); 6] = [
    ("network in", "sim send", "bridge receive"),
    ("decode", "bridge receive", "parsed"),
    ("solve", "parsed", "solved"),
    ("deform", "solved", "deformed"),
    ("to sinks", "deformed", "OSC sent"),
    ("osc out", "OSC sent", "received"),
];

/// One stage's figures.
#[derive(Debug, Clone, Serialize)]
pub struct StageReport {
    /// Stage name (see [`STAGES`]).
    pub name: String,
    /// Start stamp.
    pub from: String,
    /// End stamp.
    pub to: String,
    /// Latency.
    pub latency: Percentiles,
    /// This stage divided by the null relay's end-to-end latency at the same percentile: how
    /// many "floors" the stage costs.
    pub ratio_to_floor: Ratios,
}

/// CPU used by one thread during the measurement window.
#[derive(Debug, Clone, Serialize)]
pub struct ThreadCpu {
    /// Thread role (`reader`, `solver`, `emitter`, `simulator`, `receiver`, `load`).
    pub thread: String,
    /// Kernel thread id.
    pub tid: u32,
    /// CPU time per frame processed in the window, µs.
    pub cpu_us_per_frame: f64,
    /// Share of one core over the window, %.
    pub cpu_percent: f64,
    /// Time spent runnable but waiting for a core, per frame, µs (`schedstat`; 0 if absent).
    pub runqueue_wait_us_per_frame: f64,
}

/// The *malformed* bucket by reason (`pipeline::MalformedReason`).
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct MalformedCounts {
    /// Cut short.
    pub truncated: u64,
    /// Did not fit the receive buffer.
    pub too_large: u64,
    /// Inconsistent lengths, counts, tags or checksums.
    pub corrupt: u64,
    /// A message or version the decoder does not handle.
    pub unsupported: u64,
    /// Well-formed but unusable (no version yet, no face marker set).
    pub unusable: u64,
    /// Unclassified.
    pub other: u64,
}

/// The pipeline's accounting for a phase (see `pipeline::Counts`): every packet received is in
/// exactly one of `control`, `unlabeled`, `foreign`, `malformed`, `duplicate`, `stale`,
/// `superseded`, `late`, `failed`, `emitted`, `in_flight`.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct PipelineCounts {
    /// Packets delivered by the source (those it refused itself included).
    pub received: u64,
    /// Control packets.
    pub control: u64,
    /// Valid frames that arrived before the model definitions (not labelled, not solved).
    pub unlabeled: u64,
    /// Packets from another sender than the server.
    pub foreign: u64,
    /// Rejected packets.
    pub malformed: u64,
    /// `malformed` by reason.
    pub malformed_by: MalformedCounts,
    /// Frames whose number was already taken in their stream epoch.
    pub duplicate: u64,
    /// Frames older than the newest taken in their stream epoch.
    pub stale: u64,
    /// Frames still in a ring or thread at the snapshot.
    pub in_flight: u64,
    /// Stream restarts (new epochs) detected.
    pub epochs: u64,
    /// Frames replaced by a newer one.
    pub superseded: u64,
    /// Frames dropped at the deadline: the deadline misses.
    pub late: u64,
    /// Of `late`: already past the deadline when the solver picked them up.
    pub late_at_pickup: u64,
    /// Of `late`: the predicted solve would have overrun (the rest finished past it).
    pub late_predicted: u64,
    /// Frames the solver failed on.
    pub failed: u64,
    /// Frames given to every sink.
    pub emitted: u64,
    /// Failed sends.
    pub sink_errors: u64,
    /// Deadline in force, µs.
    pub deadline_us: f64,
}

impl PipelineCounts {
    /// From a pipeline snapshot.
    pub fn of(s: &crate::pipeline::Counts) -> PipelineCounts {
        use crate::pipeline::MalformedReason as R;
        let m = |r: R| s.malformed_of(r);
        PipelineCounts {
            received: s.received,
            control: s.control,
            unlabeled: s.unlabeled,
            foreign: s.foreign,
            malformed: s.malformed,
            malformed_by: MalformedCounts {
                truncated: m(R::Truncated),
                too_large: m(R::TooLarge),
                corrupt: m(R::Corrupt),
                unsupported: m(R::Unsupported),
                unusable: m(R::Unusable),
                other: m(R::Other),
            },
            duplicate: s.duplicate,
            stale: s.stale,
            in_flight: s.in_flight,
            epochs: s.epochs,
            superseded: s.superseded,
            late: s.late,
            late_at_pickup: s.late_at_pickup,
            late_predicted: s.late_predicted,
            failed: s.failed,
            emitted: s.emitted,
            sink_errors: s.sink_errors,
            deadline_us: if s.deadline_ns == u64::MAX {
                f64::INFINITY
            } else {
                s.deadline_ns as f64 / 1000.0
            },
        }
    }
}

/// What a frame waits for between the pipeline's threads, from the pipeline's own stamps.
#[derive(Debug, Clone, Serialize)]
pub struct Handoffs {
    /// Reader → solver: decoded → solver pick-up (the wake-up of the solver thread, or the
    /// previous solve it waited for).
    pub to_solver: Percentiles,
    /// Solver → sinks: solve done → sinks start (the emitter thread's wake-up with
    /// `--sinks-on emitter`; next to nothing when the solver thread sends).
    pub to_sinks: Percentiles,
    /// Whether the sinks ran on an emitter thread of their own.
    pub emitter_thread: bool,
}

/// Where the bridge phase's OSC sink spent its time, from its counters over the measured
/// window (`OscCounters::emit_ns` / `send_ns`): means, not percentiles (two clock readings a
/// send, no histogram on the frame's path).
#[derive(Debug, Clone, Serialize)]
pub struct SinkTimes {
    /// Frames the sink encoded in the window.
    pub frames: u64,
    /// Mean µs a frame in the sink's `emit`: encoding (and deforming or blending, where the
    /// sink does it) plus the sends.
    pub emit_us_per_frame: f64,
    /// Of that, mean µs a frame inside the send system calls (the kernel's copy and loopback
    /// delivery are charged to them).
    pub send_us_per_frame: f64,
    /// Whether the sink deformed the frames itself, into its datagrams (`mesh` on the solver
    /// thread): the deform stage is then inside *osc out*, and the *deform* row is only what
    /// is left of it on the solver (next to nothing).
    pub deformed_in_sink: bool,
}

/// One latency phase (null relay or bridge).
#[derive(Debug, Clone, Serialize)]
pub struct PhaseReport {
    /// `"null relay"` or `"bridge"`.
    pub name: String,
    /// Length of the measurement window (after warm-up), s.
    pub window_s: f64,
    /// Frames the simulator sent during the window (0 when the source is not the simulator).
    pub frames_sent: u64,
    /// Complete frames that reached the receiver during the window.
    pub frames_received: u64,
    /// Complete frames per second at the receiver.
    pub fps: f64,
    /// Frames sent but never received complete (superseded, late, failed or lost on the way).
    pub drops: u64,
    /// Frames the pipeline dropped at the deadline (whole phase, warm-up included).
    pub deadline_misses: u64,
    /// Source send → receiver, when the send time is known.
    pub end_to_end: Percentiles,
    /// Bridge receive → all sinks done (the pipeline's own histogram).
    pub internal: Percentiles,
    /// Per-stage figures (bridge only; empty for the null relay).
    pub stages: Vec<StageReport>,
    /// The pipeline's hand-offs between threads (bridge only; empty for the null relay).
    pub handoffs: Handoffs,
    /// The OSC sink's own split of its time (bridge only).
    pub sink: Option<SinkTimes>,
    /// The pipeline's accounting.
    pub pipeline: PipelineCounts,
    /// The receiver's counts.
    pub receiver: ReceiverCounts,
    /// CPU per thread.
    pub threads: Vec<ThreadCpu>,
    /// How far the wall↔monotonic offset moved during the phase, ns (a large value means the wall
    /// clock was stepped and the send stamps are suspect).
    pub clock_drift_ns: f64,
    /// The pipeline threads' scheduling (`"normal (not requested)"`, `"SCHED_FIFO 10"`, the
    /// fallback, or per thread when they differ).
    pub scheduling: String,
    /// Whether all three pipeline threads ran under `SCHED_FIFO`.
    pub realtime: bool,
    /// Per-frame end-to-end latency over time, for the plot: `(s since phase start, µs)`.
    #[serde(skip)]
    pub timeline: Vec<(f64, f64)>,
    /// The histograms behind `end_to_end` and the stages, for the plot.
    #[serde(skip)]
    pub histograms: Vec<(String, Histogram<u64>)>,
}

/// The throughput phase.
#[derive(Debug, Clone, Serialize)]
pub struct ThroughputReport {
    /// Source of the frames (`"simulator frames from memory"`, or the log replayed).
    pub source: String,
    /// Length of the measured window (set-up and the final drain excluded), s.
    pub elapsed_s: f64,
    /// Frames decoded + solved + deformed + encoded and sent, per second.
    pub frames_per_second: f64,
    /// Packets decoded per second (≥ frames per second: superseded frames were decoded too).
    pub packets_per_second: f64,
    /// The pipeline's accounting.
    pub pipeline: PipelineCounts,
    /// The pipeline threads' scheduling.
    pub scheduling: String,
    /// Whether all three pipeline threads ran under `SCHED_FIFO`.
    pub realtime: bool,
    /// Whether the sinks ran on an emitter thread of their own (the default in this lossless
    /// phase, `pipeline::SinkThread`).
    pub emitter_thread: bool,
    /// Whether the solver deformed the mask (not in points / fp mode: no output reads the
    /// vertices, `BridgeConfig::needs_vertices`).
    pub deform: bool,
    /// CPU per thread.
    pub threads: Vec<ThreadCpu>,
    /// The same measurement of the null relay sending the same datagrams (`facebridge bench`
    /// runs it right before; `None` when the phase ran alone).
    pub floor: Option<ThroughputFloor>,
}

/// The throughput floor: the null relay in the throughput phase's lossless layout, on the same
/// frames, sending as many datagrams a frame of the same lengths (UDP GSO runs, like the OSC
/// sink) to the same kind of receiver, as fast as it goes. No bridge can be faster on this
/// machine at this moment.
#[derive(Debug, Clone, Serialize)]
pub struct ThroughputFloor {
    /// Datagrams a frame (1 in points mode).
    pub datagrams_per_frame: usize,
    /// Frames sent per second over the measured window.
    pub frames_per_second: f64,
    /// The bridge's throughput over this (≤ 1 up to noise).
    pub ratio: f64,
    /// CPU per thread.
    pub threads: Vec<ThreadCpu>,
}

/// The run's configuration as reported.
#[derive(Debug, Clone, Serialize)]
pub struct RunInfo {
    /// Avatar rig file.
    pub rig: String,
    /// Actor rig file.
    pub actor: String,
    /// Avatar mask vertices deformed per frame.
    pub vertices: usize,
    /// Feature points.
    pub feature_points: usize,
    /// Frame rate, Hz.
    pub rate_hz: f64,
    /// OSC mode.
    pub mode: String,
    /// Duration of each latency phase, s.
    pub duration_s: f64,
    /// Warm-up excluded from each phase, s.
    pub warmup_s: f64,
    /// Busy threads beside the bridge.
    pub load_threads: usize,
    /// NatNet bitstream version.
    pub natnet_version: String,
    /// Where the frames came from.
    pub source: String,
    /// Build profile of this binary (`release` or `debug`): debug figures are not performance
    /// figures.
    pub profile: String,
    /// `SCHED_FIFO` priority requested with `--realtime` (`None`: not requested).
    pub realtime_requested: Option<u8>,
    /// Whether the pipeline threads of every phase ran under `SCHED_FIFO`.
    pub realtime_in_effect: bool,
    /// `--keep-awake`: the `SCHED_IDLE` spinners that kept the CPUs out of their idle state
    /// in every phase (`None`: not requested).
    pub keep_awake: Option<usize>,
    /// Datagrams the null relay sends a frame: 1, or as many as the bridge's frame in this
    /// mode has (the same-bytes floor, `src/bench/relay.rs`).
    pub floor_datagrams: usize,
}

/// The budget from the issue, checked against this run.
#[derive(Debug, Clone, Serialize)]
pub struct BudgetCheck {
    /// Bridge end-to-end p99 / null relay end-to-end p99.
    pub p99_ratio: f64,
    /// `p99_ratio ≤ 3`.
    pub p99_ratio_ok: bool,
    /// Deadline misses in the bridge phase.
    pub deadline_misses: u64,
    /// No deadline misses.
    pub no_deadline_misses: bool,
    /// Throughput, frames/s (NaN when the phase was skipped).
    pub throughput_fps: f64,
    /// `throughput_fps ≥ 20000`.
    pub throughput_ok: bool,
}

/// Everything `facebridge bench` measured.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// The machine.
    pub machine: Machine,
    /// The configuration.
    pub run: RunInfo,
    /// The floor.
    pub null_relay: PhaseReport,
    /// The bridge.
    pub bridge: PhaseReport,
    /// Bridge end to end / relay end to end, per percentile.
    pub end_to_end_ratio: Ratios,
    /// Bridge internal / relay internal, per percentile.
    pub internal_ratio: Ratios,
    /// The throughput phase, if it ran.
    pub throughput: Option<ThroughputReport>,
    /// The budget.
    pub budget: BudgetCheck,
    /// The retiming error on the simulator's take (`src/bench/retime.rs`).
    pub retime: Option<super::retime::RetimeReport>,
}

/// What [`analyze`] needs to know about a phase besides the records.
#[derive(Debug, Clone, Copy)]
pub struct Window {
    /// Phase start (ns, monotonic): time zero of the timeline.
    pub start_ns: u64,
    /// Frames arriving before this are warm-up.
    pub from_ns: u64,
    /// Frames arriving after this are ignored.
    pub to_ns: u64,
}

/// The figures computed from receiver records.
#[derive(Debug, Clone)]
pub struct Analysis {
    /// Complete frames in the window.
    pub frames: u64,
    /// Source send → arrival.
    pub end_to_end: Histogram<u64>,
    /// Per stage (bridge records; empty histograms for relay records).
    pub stages: Vec<Histogram<u64>>,
    /// `(s since start, end-to-end µs)` per frame.
    pub timeline: Vec<(f64, f64)>,
}

/// Computes the end-to-end and stage histograms of the frames that arrived in `w`. Send times
/// are the source's transmit ticks mapped onto the monotonic clock with `map` (when the ticks
/// are wall-clock ns, i.e. `tick_hz` = 1e9, as the bundled simulator's are); frames without a
/// send time count for the stages but not for end to end.
pub fn analyze(records: &[FrameRecord], w: Window, map: Option<&WallToMono>) -> Analysis {
    let mut a = Analysis {
        frames: 0,
        end_to_end: new_histogram(),
        stages: (0..STAGES.len()).map(|_| new_histogram()).collect(),
        timeline: Vec::with_capacity(records.len()),
    };
    for r in records {
        if r.arrived_ns < w.from_ns || r.arrived_ns > w.to_ns {
            continue;
        }
        a.frames += 1;
        let send = match map {
            Some(m) if r.transmit_ticks > 0 && r.tick_hz == 1_000_000_000 => {
                Some(m.to_mono(r.transmit_ticks))
            }
            _ => None,
        };
        if let Some(send) = send {
            let e2e = r.arrived_ns.saturating_sub(send);
            record(&mut a.end_to_end, e2e);
            a.timeline.push((
                r.arrived_ns.saturating_sub(w.start_ns) as f64 / 1e9,
                e2e as f64 / 1000.0,
            ));
        }
        if r.recv_ns > 0 {
            let stamps = [
                send.unwrap_or(0),
                r.recv_ns,
                r.parsed_ns,
                r.solved_ns,
                r.deformed_ns,
                r.sent_ns,
                r.arrived_ns,
            ];
            for (i, h) in a.stages.iter_mut().enumerate() {
                if stamps[i] > 0 && stamps[i + 1] >= stamps[i] {
                    record(h, stamps[i + 1] - stamps[i]);
                }
            }
        }
    }
    a
}

/// Percentile points of a histogram for the distribution plot (50 … 99.99 and max).
pub fn curve(label: &str, h: &Histogram<u64>) -> Curve {
    let mut points = Vec::new();
    if !h.is_empty() {
        for p in [
            50.0, 75.0, 90.0, 95.0, 99.0, 99.5, 99.9, 99.95, 99.99, 99.999,
        ] {
            points.push((p, h.value_at_percentile(p) as f64 / 1000.0));
        }
        points.push((100.0 - 1e-4, h.max() as f64 / 1000.0));
    }
    Curve {
        label: label.to_owned(),
        points,
    }
}

impl BenchReport {
    /// The plot of this report.
    pub fn plot_data(&self) -> PlotData {
        let mut curves = Vec::new();
        for (label, h) in &self.bridge.histograms {
            curves.push(curve(&format!("bridge {label}"), h));
        }
        for (label, h) in &self.null_relay.histograms {
            curves.push(curve(&format!("null relay {label}"), h));
        }
        PlotData {
            title: format!(
                "facebridge bench: {} ({} vertices, {} mode) at {} Hz, load {} — {} × {}, {}",
                std::path::Path::new(&self.run.rig)
                    .file_stem()
                    .map_or(std::borrow::Cow::Borrowed(self.run.rig.as_str()), |s| s
                        .to_string_lossy()),
                self.run.vertices,
                self.run.mode,
                self.run.rate_hz,
                self.run.load_threads,
                self.machine.cores,
                self.machine.cpu_model,
                self.run.profile
            ),
            curves,
            series: vec![
                Series {
                    label: "bridge".into(),
                    points: self.bridge.timeline.clone(),
                },
                Series {
                    label: "null relay".into(),
                    points: self.null_relay.timeline.clone(),
                },
            ],
            deadline_us: self.bridge.pipeline.deadline_us,
        }
    }

    /// The human-readable report.
    pub fn text(&self) -> String {
        let mut s = String::new();
        let m = &self.machine;
        let r = &self.run;
        let _ = writeln!(
            s,
            "machine: {} cores, {}, Linux {}, load average {:.2}",
            m.cores, m.cpu_model, m.kernel, m.load_average_1m
        );
        let _ = writeln!(
            s,
            "run: {} → {} ({} vertices, {} feature points), {} mode, {} Hz, {:.1} s per phase (first {:.1} s warm-up), load {}, NatNet {}, {} build",
            r.actor, r.rig, r.vertices, r.feature_points, r.mode, r.rate_hz, r.duration_s, r.warmup_s, r.load_threads, r.natnet_version, r.profile
        );
        let _ = writeln!(
            s,
            "floor: the null relay sends {} datagram{} a frame (the same datagrams as the bridge's {} mode{})",
            r.floor_datagrams,
            if r.floor_datagrams == 1 { "" } else { "s" },
            r.mode,
            if r.floor_datagrams > 1 { ", UDP GSO runs" } else { "" }
        );
        let _ = writeln!(
            s,
            "scheduling of the pipeline threads: {}",
            match r.realtime_requested {
                None => "normal (--realtime not given)".to_owned(),
                Some(p) if r.realtime_in_effect => format!("SCHED_FIFO {p} in every phase"),
                Some(p) => format!(
                    "SCHED_FIFO {p} requested, NOT in effect (relay: {}, bridge: {})",
                    self.null_relay.scheduling, self.bridge.scheduling
                ),
            }
        );
        if let Some(n) = r.keep_awake {
            let _ = writeln!(
                s,
                "CPUs kept awake (--keep-awake) in every phase: {n} SCHED_IDLE spinners of {}",
                m.cores
            );
        }
        let head = format!(
            "{:<22} {:>9} {:>9} {:>9} {:>9} {:>9}   ×floor p50 / p99 / p99.9",
            "µs", "p50", "p90", "p99", "p99.9", "max"
        );
        for phase in [&self.null_relay, &self.bridge] {
            let _ = writeln!(
                s,
                "\n{}: {} frames sent, {} received complete ({:.1} fps), {} dropped, {} deadline misses; pipeline: {} superseded, {} late ({} at pick-up, {} predicted), {} failed, {} malformed; receiver: {} incomplete",
                phase.name,
                phase.frames_sent,
                phase.frames_received,
                phase.fps,
                phase.drops,
                phase.deadline_misses,
                phase.pipeline.superseded,
                phase.pipeline.late,
                phase.pipeline.late_at_pickup,
                phase.pipeline.late_predicted,
                phase.pipeline.failed,
                phase.pipeline.malformed,
                phase.receiver.incomplete
            );
            let _ = writeln!(s, "  scheduling: {}", phase.scheduling);
            let _ = writeln!(s, "{head}");
            let floor = &self.null_relay;
            let row = |s: &mut String, name: &str, p: &Percentiles, ratio: Option<Ratios>| {
                let v = p.values();
                let _ = write!(
                    s,
                    "{:<22} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1}",
                    name, v[0], v[1], v[2], v[3], v[4]
                );
                if let Some(q) = ratio {
                    let _ = write!(s, "   {:.2} / {:.2} / {:.2}", q.p50, q.p99, q.p999);
                }
                s.push('\n');
            };
            let is_bridge = std::ptr::eq(phase, &self.bridge);
            for st in &phase.stages {
                row(&mut s, &st.name, &st.latency, Some(st.ratio_to_floor));
            }
            row(
                &mut s,
                "end to end",
                &phase.end_to_end,
                is_bridge.then(|| phase.end_to_end.ratio_to(&floor.end_to_end)),
            );
            row(
                &mut s,
                "internal (recv→sent)",
                &phase.internal,
                is_bridge.then(|| phase.internal.ratio_to(&floor.internal)),
            );
            if is_bridge {
                let h = &phase.handoffs;
                let (to_sinks, how) = if h.emitter_thread {
                    ("hand-off solver→emitter", "emitter thread")
                } else {
                    ("hand-off solver→sinks", "sinks on the solver thread")
                };
                row(&mut s, "hand-off reader→solver", &h.to_solver, None);
                row(&mut s, to_sinks, &h.to_sinks, None);
                let _ = writeln!(s, "  ({how})");
                if let Some(k) = &phase.sink {
                    let _ = writeln!(
                        s,
                        "  osc sink: {:.1} µs/frame in emit (mean over {} frames), {:.1} of it in the send syscalls, {:.1} encoding{}",
                        k.emit_us_per_frame,
                        k.frames,
                        k.send_us_per_frame,
                        k.emit_us_per_frame - k.send_us_per_frame,
                        if k.deformed_in_sink {
                            " and deforming: the sink deforms the frame straight into its datagrams, so the LBS is inside osc out, not in the deform row"
                        } else {
                            ""
                        }
                    );
                }
            }
            for t in &phase.threads {
                let _ = writeln!(
                    s,
                    "  cpu {:<10} {:>8.1} µs/frame {:>6.1} % of a core, run-queue wait {:.1} µs/frame",
                    t.thread, t.cpu_us_per_frame, t.cpu_percent, t.runqueue_wait_us_per_frame
                );
            }
        }
        if let Some(t) = &self.throughput {
            let _ = writeln!(
                s,
                "\nthroughput ({}): {:.0} frames/s through decode+solve{}+encode+send ({:.0} packets/s decoded) over {:.1} s; scheduling {}; sinks on {}",
                t.source,
                t.frames_per_second,
                if t.deform { "+deform" } else { " (no LBS pass: points, or mesh16 offsets blended on the solver with an emitter thread, else in the sink)" },
                t.packets_per_second,
                t.elapsed_s,
                t.scheduling,
                if t.emitter_thread { "an emitter thread" } else { "the solver thread" }
            );
            for th in &t.threads {
                let _ = writeln!(
                    s,
                    "  cpu {:<10} {:>8.1} µs/frame {:>6.1} % of a core",
                    th.thread, th.cpu_us_per_frame, th.cpu_percent
                );
            }
            if let Some(f) = &t.floor {
                let _ = writeln!(
                    s,
                    "throughput floor (the null relay, same layout, {} datagram{} a frame to the same receiver): {:.0} frames/s; the bridge ran at {:.2}× it",
                    f.datagrams_per_frame,
                    if f.datagrams_per_frame == 1 { "" } else { "s" },
                    f.frames_per_second,
                    f.ratio
                );
                for th in &f.threads {
                    let _ = writeln!(
                        s,
                        "  floor cpu {:<10} {:>8.1} µs/frame {:>6.1} % of a core",
                        th.thread, th.cpu_us_per_frame, th.cpu_percent
                    );
                }
            }
        }
        if let Some(rt) = &self.retime {
            let _ = writeln!(
                s,
                "\nretiming error ({:.1} s of the simulator's take at {} Hz; avatar feature points, mm: hold = sent as solved, predicted = constant velocity):",
                rt.seconds, rt.rate_hz
            );
            let _ = writeln!(
                s,
                "  {:<8} {:>8}  {:>22}  {:>22}  {:>15}  horizon",
                "take", "ms", "hold rms / p99 / max", "pred. rms / p99 / max", "head hold/pred"
            );
            for r in &rt.rows {
                let _ = writeln!(
                    s,
                    "  {:<8} {:>8.3}  {:>6.3} / {:>6.3} / {:>6.3}  {:>6.3} / {:>6.3} / {:>6.3}  {:>6.3} / {:>6.3}  {}",
                    r.take,
                    r.horizon_ms,
                    r.hold.rms_mm,
                    r.hold.p99_mm,
                    r.hold.max_mm,
                    r.predicted.rms_mm,
                    r.predicted.p99_mm,
                    r.predicted.max_mm,
                    r.head_hold_rms_mm,
                    r.head_predicted_rms_mm,
                    r.label
                );
            }
        }
        let b = &self.budget;
        let _ = writeln!(
            s,
            "\nbudget: end-to-end p99 {:.2}× the null relay ({}), {} deadline misses ({}), throughput {:.0} frames/s ({})",
            b.p99_ratio,
            if b.p99_ratio_ok { "ok, ≤ 3×" } else { "OVER 3×" },
            b.deadline_misses,
            if b.no_deadline_misses { "ok" } else { "MISSED" },
            b.throughput_fps,
            if b.throughput_ok { "ok, ≥ 20000" } else { "below 20000" }
        );
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::wallclock::Offset;

    #[test]
    fn stages_and_end_to_end_from_records() {
        let map = WallToMono::new(Offset {
            at_mono_ns: 0,
            wall_minus_mono_ns: 1_000_000,
        });
        let mut records = Vec::new();
        for i in 0..100u64 {
            let t = 10_000 + i * 1000;
            records.push(FrameRecord {
                frame: i as u32,
                transmit_ticks: 1_000_000 + t,
                tick_hz: 1_000_000_000,
                recv_ns: t + 10,
                parsed_ns: t + 30,
                solved_ns: t + 60,
                deformed_ns: t + 100,
                sent_ns: t + 150,
                arrived_ns: t + 210,
            });
        }
        let w = Window {
            start_ns: 0,
            from_ns: 20_000,
            to_ns: u64::MAX,
        };
        let a = analyze(&records, w, Some(&map));
        assert_eq!(a.frames, 90);
        let e2e = Percentiles::of(&a.end_to_end);
        assert!((e2e.max_us - 0.21).abs() < 1e-3, "{e2e:?}");
        let want = [10, 20, 30, 40, 50, 60];
        for (h, w) in a.stages.iter().zip(want) {
            assert_eq!(h.len(), 90);
            assert_eq!(h.max(), w);
        }
        assert_eq!(a.timeline.len(), 90);
        // Without a clock map there is no end to end, but stages remain.
        let b = analyze(&records, w, None);
        assert!(b.end_to_end.is_empty());
        assert_eq!(b.stages[1].len(), 90);
        let c = curve("x", &a.end_to_end);
        assert!(c.points.windows(2).all(|p| p[0].1 <= p[1].1));
    }
}
