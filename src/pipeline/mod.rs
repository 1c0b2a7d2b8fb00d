//! The live bridge's pipeline: reader → solver → emitter threads joined by lock-free SPSC rings,
//! under a per-frame deadline, with every frame accounted for.
//!
//! # Real-time contract
//!
//! After [`Pipeline::spawn`] returns, the per-frame path — the reader's receive, decode and push,
//! the solver's pop, deadline check and solve, the emitter's pop and sinks — **allocates nothing,
//! takes no lock and makes no blocking system call other than the source's bounded receive and
//! the sinks' non-blocking sends**. `tests/pipeline_noalloc.rs` proves the allocation part with a
//! counting global allocator over thousands of frames on all three threads. Idle threads park
//! with a timeout and are unparked by their producer (a futex wake only when the consumer is
//! actually parked).
//!
//! With [`Config::realtime`] (`--realtime`), the three threads put themselves under
//! `SCHED_FIFO` at start ([`realtime`]: why, the fallback when not permitted, and how it is
//! read back); that is set-up, not per frame.
//!
//! # Flow
//!
//! ```text
//!  PacketSource ──recv into preallocated buf──► FrameDecoder ──MarkerFrame (Copy)──┐
//!    (reader thread: stamps receive time, measures the stream's frame period)      │
//!                                                       SPSC ring (ringbuf 0.4) ◄──┘
//!  Solver::solve_into (solver thread: newest frame only, deadline check) ──SolvedFrame slot──┐
//!                                                       SPSC ring ◄──────────────────────────┘
//!  Sink::emit × n (emitter thread: newest frame only) ──slot back──► return ring ──► solver
//! ```
//!
//! # Policy
//!
//! * **Latest wins.** The solver and the emitter always drain their ring and work on the newest
//!   frame; the older ones count as *superseded*. The reader never blocks: when the ring is full,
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
//!   (give it to a `ctrlc` handler) or the source's end; the solver and emitter drain their rings,
//!   so the final [`Stats`] have nothing in flight.
//!
//! # Why generic plus `dyn`
//!
//! Source, decoder and solver are generic parameters (one of each per pipeline, statically
//! dispatched); sinks are `Box<dyn Sink + Send>` because one bridge feeds several destinations
//! of different kinds. The traits are object-safe and implemented for `Box<T>`, so a run-time
//! choice of source is a `Box<dyn PacketSource + Send>`.

pub mod clock;
mod frame;
pub mod realtime;
mod run;
mod stats;
mod traits;

pub use frame::{
    FrameFull, HeadPose, Marker, MarkerFrame, SolvedFrame, SolvedLayout, SourceTime, MAX_MARKERS,
};
pub use realtime::{Realtime, RealtimeStatus, SchedOutcome};
pub use run::{
    ClockMode, Config, Deadline, Pipeline, PipelineError, Role, Stopper, LIVE_REORDER_WINDOW,
};
pub use stats::{Counts, ErrorText, Event, MalformedReason, Stats, BUCKETS, ERROR_TEXT_LEN};
pub use traits::{
    Decoded, FrameDecoder, PacketKind, PacketSource, Received, Rejected, Sink, SinkError, Solver,
    SourceError,
};
