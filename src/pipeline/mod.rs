//! The live bridge's pipeline: a reader thread and a solver thread joined by a lock-free SPSC
//! ring, the sinks run on the solver thread right after each solve (with
//! [`Config::sink_thread`]: on an emitter thread behind a second ring, the default in lossless runs), under a per-frame
//! deadline, with every packet accounted for.
//!
//! # Real-time contract
//!
//! After [`Pipeline::spawn`] returns, the per-frame path — the reader's receive, decode, order
//! check and push, the solver's pop, deadline check, solve and sinks (or the emitter's pop and
//! sinks) — **allocates nothing, takes no lock and makes no blocking system call other than the
//! source's bounded receive and the sinks' non-blocking sends**. `tests/pipeline_noalloc.rs`
//! proves the allocation part with a counting global allocator over thousands of frames on
//! every pipeline thread. Idle threads park with a timeout and are unparked by their producer
//! (a futex wake only when the consumer is actually parked).
//!
//! With [`Config::realtime`] (`--realtime`), the threads put themselves under `SCHED_FIFO` at
//! start ([`realtime`]: why, the fallback when not permitted, and how it is read back); that is
//! set-up, not per frame.
//!
//! # Flow
//!
//! ```text
//!  PacketSource ──recv into preallocated buf──► FrameDecoder ──► order check ──MarkerFrame──┐
//!    (reader thread: stamps receive time, measures the stream's frame period;              │
//!     duplicate / stale frames stop here)              SPSC ring (ringbuf 0.4) ◄──────────┘
//!  Solver::solve_into (solver thread: newest frame only, deadline check)
//!    └─► Sink::emit × n, same thread, same slot (live: no second hand-off)
//!    └─► or SolvedFrame slot ─► SPSC ring ─► emitter thread: Sink::emit × n ─► return ring
//!        (SinkThread: lossless runs by default; the send overlaps the next solve)
//! ```
//!
//! Why one hand-off: every sink's `emit` is non-blocking (OSC sends are non-blocking, file
//! sinks copy into a queue their own writer thread drains), so a third thread on the live path
//! only added its wake-up to every frame — `facebridge bench` measured the solver → emitter
//! hand-off at 16–18 µs p50 (0.3 µs with the sinks on the solver thread) and the end-to-end
//! p50 30–45 µs lower without it, in points and mesh mode. A lossless run is paced by the
//! pipeline alone, and there the send of frame N overlapping the solve of N+1 on another thread
//! was as fast or faster (points 7,519 against 5,318 frames/s), so [`SinkThread::Auto`] gives
//! lossless runs the emitter thread. One run each on a shared 2-core machine (docs/latency.md);
//! `facebridge bench --sinks-on solver|emitter` measures either layout, and reports both
//! hand-offs (`Stats::to_solver`, `Stats::to_sinks`).
//!
//! # Policy
//!
//! * **Order.** A frame whose number is not newer than every number taken in its stream epoch
//!   never enters the ring: *duplicate* or *stale* (the reader's order check, a few integer
//!   operations). So latest wins by frame number, not by arrival (a reordered N−1 after N is
//!   stale, it never supersedes N). A new epoch starts when [`PacketSource::epoch`] changes or
//!   numbers jump back by more than [`Config::restart_jump`].
//! * **Latest wins.** The solver (and an emitter thread) always drains its ring and works on the
//!   newest frame; the older ones count as *superseded*. The reader never blocks: when the ring is full,
//!   the new frame waits in a one-frame staging slot (a newer one replaces it, the replaced one is
//!   superseded) and is pushed as soon as the solver makes room — so the newest frame is never the
//!   one thrown away.
//! * **Deadline** ([`Deadline`], default: one frame period measured from receive times). A frame
//!   that is already past `receive time + deadline` when the solver picks it up, whose solve is
//!   predicted to finish past it (average of recent on-time solves), or whose solve actually
//!   finished past it is dropped and counted *late*: a renderer is better served by the next,
//!   fresher frame than by a stale one.
//! * **Reorder window** ([`Config::reorder_window`], live NatNet): a frame after a gap in the
//!   numbers waits up to half a millisecond for the missing ones, polling the source without
//!   blocking, so a reordered pair reaches the sinks in order instead of losing one as stale.
//! * **Lossless replay mode** ([`Config::lossless`], replay only): back-pressure instead of
//!   latest-wins — the reader waits for ring space, the solver and emitter take frames in order —
//!   and [`ClockMode::Fixed`] stamps every step with the frame's receive time, so a log replayed
//!   twice gives byte-identical sink output. Live sources never use either.
//! * **Accounting.** `received = control + unlabeled + malformed + superseded + late + failed +
//!   withheld + emitted + in_flight` at every snapshot; see [`Stats`].
//! * **Control plane.** Errors leave the threads as `Copy` [`Event`]s over a bounded crossbeam
//!   channel (`try_send`, rate-limited); counters are atomics; the emitter's latency histograms
//!   are copied into recycled histograms at [`Config::stats_interval`]. Shutdown: [`Stopper`]
//!   (give it to a `ctrlc` handler) or the source's end; the solver (and emitter) drain their
//!   rings, so the final [`Stats`] have nothing in flight.
//!
//! # Why generic plus `dyn`
//!
//! Source, decoder and solver are generic parameters (one of each per pipeline, statically
//! dispatched); sinks are `Box<dyn Sink + Send>` because one bridge feeds several destinations
//! of different kinds. The traits are object-safe and implemented for `Box<T>`, so a run-time
//! choice of source is a `Box<dyn PacketSource + Send>`.

pub mod awake;
pub mod clock;
mod frame;
pub mod realtime;
mod run;
mod stats;
mod traits;

pub use awake::KeepAwake;
pub use frame::{
    FrameFull, HeadPose, Marker, MarkerFrame, SolvedFrame, SolvedLayout, SourceTime, MAX_MARKERS,
};
pub use realtime::{Realtime, RealtimeStatus, SchedOutcome};
pub use run::{
    ClockMode, Config, Deadline, Pipeline, PipelineError, Role, SinkThread, Stopper,
    LIVE_REORDER_WINDOW, WAIT_SPIN,
};
pub use stats::{Counts, ErrorText, Event, MalformedReason, Stats, BUCKETS, ERROR_TEXT_LEN};
pub use traits::{
    Decoded, FrameDecoder, PacketKind, PacketSource, Received, Rejected, Sink, SinkError, Solver,
    SourceError,
};
