//! Frame accounting, latency histograms and the error events that leave the real-time threads.
//!
//! Counters are atomics bumped by the thread that decides a frame's fate and read by whoever
//! asks for a [`Stats`] snapshot; the latency histograms belong to the emitter thread, which
//! copies them into recycled histograms at a low rate (no allocation) for the control side.
//!
//! **Accounting invariant** (checked by `tests/pipeline_*.rs`): every packet the source received
//! — including the ones the source itself refused, [`super::SourceError::Rejected`] — is counted
//! exactly once, in one of the buckets of [`Stats::buckets`]:
//! `received = control + unlabeled + foreign + malformed + duplicate + stale + superseded +
//! late + failed + withheld + emitted + in_flight`, where `in_flight` is what sits in a ring or a thread at the
//! moment of the snapshot (0 after [`super::Pipeline::stop`]). `malformed` is further split by
//! [`MalformedReason`]. The periodic statistics line, the final summary, `bench`'s JSON and the
//! OSC statistics message all print these same buckets.

use std::fmt::{self, Write as _};
use std::sync::atomic::{AtomicU64, Ordering};

use hdrhistogram::Histogram;

use super::traits::{SinkError, SourceError};

/// Why a packet was counted *malformed*: the breakdown of [`Stats::malformed`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MalformedReason {
    /// The packet ended before its contents did (a datagram cut short on the way).
    Truncated,
    /// The packet did not fit the receive buffer (cut by the kernel or the source).
    TooLarge,
    /// Inconsistent lengths, counts, tags, checksums or framing (garbage, damage, the wrong
    /// protocol version).
    Corrupt,
    /// A message, description or protocol version the decoder does not handle.
    Unsupported,
    /// Well-formed but unusable: before any server info (version unknown), model definitions
    /// without a face marker set, more markers than a frame holds.
    Unusable,
    /// Anything a decoder does not classify.
    Other,
}

impl MalformedReason {
    /// Every reason, in the order they are printed.
    pub const ALL: [MalformedReason; 6] = [
        MalformedReason::Truncated,
        MalformedReason::TooLarge,
        MalformedReason::Corrupt,
        MalformedReason::Unsupported,
        MalformedReason::Unusable,
        MalformedReason::Other,
    ];

    /// The name used in statistics lines, JSON and the OSC statistics message.
    pub fn name(self) -> &'static str {
        match self {
            MalformedReason::Truncated => "truncated",
            MalformedReason::TooLarge => "too_large",
            MalformedReason::Corrupt => "corrupt",
            MalformedReason::Unsupported => "unsupported",
            MalformedReason::Unusable => "unusable",
            MalformedReason::Other => "other",
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// Shared frame counters. Outcome counters are bumped with `Release` after `received`, and a
/// snapshot reads the outcomes before `received`, so a snapshot never sees more outcomes than
/// packets.
#[derive(Debug, Default)]
pub struct Counters {
    pub(crate) received: AtomicU64,
    pub(crate) control: AtomicU64,
    pub(crate) unlabeled: AtomicU64,
    pub(crate) foreign: AtomicU64,
    pub(crate) malformed: AtomicU64,
    pub(crate) malformed_by: [AtomicU64; MalformedReason::ALL.len()],
    pub(crate) duplicate: AtomicU64,
    pub(crate) stale: AtomicU64,
    pub(crate) epochs: AtomicU64,
    pub(crate) superseded: AtomicU64,
    pub(crate) late: AtomicU64,
    pub(crate) late_at_pickup: AtomicU64,
    pub(crate) late_predicted: AtomicU64,
    pub(crate) failed: AtomicU64,
    pub(crate) withheld: AtomicU64,
    pub(crate) emitted: AtomicU64,
    pub(crate) source_errors: AtomicU64,
    pub(crate) sink_errors: AtomicU64,
    pub(crate) events_suppressed: AtomicU64,
    pub(crate) period_ns: AtomicU64,
    pub(crate) deadline_ns: AtomicU64,
    pub(crate) waits: AtomicU64,
    pub(crate) wait_parks: AtomicU64,
}

impl Counters {
    pub(crate) fn bump(c: &AtomicU64) {
        c.fetch_add(1, Ordering::Release);
    }

    /// Counts one malformed packet: its reason first, then the total (a snapshot reads the
    /// total last).
    pub(crate) fn bump_malformed(&self, reason: MalformedReason) {
        Self::bump(&self.malformed_by[reason.index()]);
        Self::bump(&self.malformed);
    }

    /// Reads all counters (no allocation: the emitter sends them to its sinks).
    pub(crate) fn counts(&self, elapsed_ns: u64) -> Counts {
        let get = |c: &AtomicU64| c.load(Ordering::Acquire);
        let control = get(&self.control);
        let unlabeled = get(&self.unlabeled);
        let foreign = get(&self.foreign);
        let malformed_by = std::array::from_fn(|i| get(&self.malformed_by[i]));
        let malformed = get(&self.malformed);
        let duplicate = get(&self.duplicate);
        let stale = get(&self.stale);
        let superseded = get(&self.superseded);
        let late = get(&self.late);
        let failed = get(&self.failed);
        let withheld = get(&self.withheld);
        let emitted = get(&self.emitted);
        let received = get(&self.received);
        let done = control
            + unlabeled
            + foreign
            + malformed
            + duplicate
            + stale
            + superseded
            + late
            + failed
            + withheld
            + emitted;
        Counts {
            received,
            control,
            unlabeled,
            foreign,
            malformed,
            malformed_by,
            duplicate,
            stale,
            epochs: get(&self.epochs),
            superseded,
            late,
            late_at_pickup: get(&self.late_at_pickup),
            late_predicted: get(&self.late_predicted),
            failed,
            withheld,
            emitted,
            in_flight: received.saturating_sub(done),
            source_errors: get(&self.source_errors),
            sink_errors: get(&self.sink_errors),
            events_suppressed: get(&self.events_suppressed),
            period_ns: get(&self.period_ns),
            deadline_ns: get(&self.deadline_ns),
            waits: get(&self.waits),
            wait_parks: get(&self.wait_parks),
            elapsed_ns,
        }
    }

    /// Reads all counters into a snapshot with the given histograms.
    pub(crate) fn snapshot(&self, elapsed_ns: u64, hists: Hists) -> Stats {
        Stats {
            counts: self.counts(elapsed_ns),
            latency: hists.latency,
            solve: hists.solve,
            to_solver: hists.to_solver,
            to_sinks: hists.to_sinks,
        }
    }
}

/// The histograms the emitting side records per frame (ns); copied to the control side at a
/// low rate into recycled sets (no allocation).
#[derive(Debug, Clone)]
pub(crate) struct Hists {
    pub(crate) latency: Histogram<u64>,
    pub(crate) solve: Histogram<u64>,
    pub(crate) to_solver: Histogram<u64>,
    pub(crate) to_sinks: Histogram<u64>,
}

impl Hists {
    /// Allocates a set (set-up only).
    pub(crate) fn new() -> Self {
        Hists {
            latency: new_histogram(),
            solve: new_histogram(),
            to_solver: new_histogram(),
            to_sinks: new_histogram(),
        }
    }

    /// Makes `self` a copy of `other` without allocating (equal bounds: `add` sums counts
    /// element-wise, no resize, cannot fail).
    pub(crate) fn copy_from(&mut self, other: &Hists) {
        for (to, from) in [
            (&mut self.latency, &other.latency),
            (&mut self.solve, &other.solve),
            (&mut self.to_solver, &other.to_solver),
            (&mut self.to_sinks, &other.to_sinks),
        ] {
            to.reset();
            let _ = to.add(from);
        }
    }
}

/// The pipeline's counters at one moment: every packet's bucket and the figures around them.
/// `Copy` and allocation-free, so the emitter can hand it to its sinks ([`super::Sink::stats`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counts {
    /// Packets the source received, those it refused itself included
    /// ([`super::SourceError::Rejected`]).
    pub received: u64,
    /// Valid packets that carried no frame (server info, model definitions).
    pub control: u64,
    /// Valid frames that cannot be used yet ([`super::Decoded::Unlabeled`], and
    /// [`super::Rejected::Unlabeled`]: NatNet frames before the first server info or model
    /// definitions). Shown as "awaiting model definitions".
    pub unlabeled: u64,
    /// Packets from an address other than the server's (refused by the NatNet client).
    pub foreign: u64,
    /// Packets the source or the decoder rejected, or that did not fit the receive buffer.
    pub malformed: u64,
    /// `malformed` by reason, indexed like [`MalformedReason::ALL`].
    pub malformed_by: [u64; MalformedReason::ALL.len()],
    /// Frames whose number was already taken in this stream epoch (a duplicated datagram).
    pub duplicate: u64,
    /// Frames older than the newest frame already taken in this stream epoch (reordered, or
    /// delayed): never solved, never sent, so no sink goes back in time.
    pub stale: u64,
    /// Stream epochs started after the first: server restarts, reconnects, replay loop passes
    /// (a count of events, not a bucket).
    pub epochs: u64,
    /// Frames replaced by a newer one before they were solved or sent (latest wins).
    pub superseded: u64,
    /// Frames dropped because their solve would finish, or did finish, past the deadline.
    pub late: u64,
    /// Of `late`: already past the deadline when the solver picked the frame up (the solver
    /// was not running in time: a wake-up or preemption delay, or a slow previous frame).
    pub late_at_pickup: u64,
    /// Of `late`: picked up in time but the predicted solve time would overrun the deadline.
    /// The rest of `late` (`late − late_at_pickup − late_predicted`) finished past it.
    pub late_predicted: u64,
    /// Frames the solver returned an error for.
    pub failed: u64,
    /// Frames the solver kept back on purpose ([`super::Solver::withheld`]: the frames of a
    /// calibration window before there is an actor to bridge with). Printed when not empty.
    pub withheld: u64,
    /// Frames handed to every sink.
    pub emitted: u64,
    /// Frames in a ring or a thread at the time of the snapshot.
    pub in_flight: u64,
    /// Errors reported by the source (timeouts excluded).
    pub source_errors: u64,
    /// Failed sink sends (a frame can count several, one per failed datagram).
    pub sink_errors: u64,
    /// Error events not sent to the control side because of the rate limit (still counted above).
    pub events_suppressed: u64,
    /// Frame period measured from the stream (ns, 0 until two frames arrived).
    pub period_ns: u64,
    /// Deadline in force (ns after receive time; `u64::MAX` = none).
    pub deadline_ns: u64,
    /// Times a pipeline thread had to wait for the other side of a ring: lossless
    /// back-pressure (the reader for room, the solver for a free slot or for the emitter), and
    /// the hand-over at shutdown. Not a bucket.
    pub waits: u64,
    /// Times such a wait gave the core away (parked until the other side made room, or the
    /// park timed out) after its bounded spin ([`super::Config::wait_spin`]). Not a bucket.
    pub wait_parks: u64,
    /// Time since the pipeline started.
    pub elapsed_ns: u64,
}

/// A snapshot of the pipeline's accounting ([`Counts`], which it dereferences to) with the
/// latency histograms; `Display` prints the one-line report the CLI shows at exit.
#[derive(Debug, Clone)]
pub struct Stats {
    /// The counters.
    pub counts: Counts,
    /// Receive → all sinks done, ns.
    pub latency: Histogram<u64>,
    /// Solver pick-up → solve done, ns.
    pub solve: Histogram<u64>,
    /// The reader → solver hand-off: decoded → solver pick-up, ns.
    pub to_solver: Histogram<u64>,
    /// The solver → sinks hand-off: solve done → sinks start, ns (a wake-up of the emitter
    /// thread with [`super::Config::sink_thread`], else next to nothing).
    pub to_sinks: Histogram<u64>,
}

impl std::ops::Deref for Stats {
    type Target = Counts;
    fn deref(&self) -> &Counts {
        &self.counts
    }
}

/// Number of buckets in [`Counts::buckets`].
pub const BUCKETS: usize = 12;

impl Counts {
    /// Every packet's bucket, `(name, count)`, in the order they are printed; they sum to
    /// `received` ([`Counts::accounted`]). The names are the JSON keys of `bench` and the labels
    /// of the OSC statistics message (docs/osc.md).
    pub fn buckets(&self) -> [(&'static str, u64); BUCKETS] {
        [
            ("emitted", self.emitted),
            ("superseded", self.superseded),
            ("late", self.late),
            ("duplicate", self.duplicate),
            ("stale", self.stale),
            ("malformed", self.malformed),
            ("foreign", self.foreign),
            ("awaiting_model_definitions", self.unlabeled),
            ("control", self.control),
            ("failed", self.failed),
            ("withheld", self.withheld),
            ("in_flight", self.in_flight),
        ]
    }

    /// The malformed packets of one reason.
    pub fn malformed_of(&self, reason: MalformedReason) -> u64 {
        self.malformed_by[reason.index()]
    }

    /// `malformed` by reason, `(name, count)`.
    pub fn malformed_reasons(&self) -> [(&'static str, u64); MalformedReason::ALL.len()] {
        MalformedReason::ALL.map(|r| (r.name(), self.malformed_by[r.index()]))
    }

    /// Sum of the buckets, `in_flight` included; equals `received` when the books balance.
    pub fn accounted(&self) -> u64 {
        self.buckets().iter().map(|(_, n)| n).sum()
    }

    /// `malformed 12 [truncated 5, corrupt 7]`: the total with its non-zero reasons.
    pub fn malformed_text(&self) -> String {
        let mut s = format!("malformed {}", self.malformed);
        let mut first = true;
        for (name, n) in self.malformed_reasons() {
            if n > 0 {
                s.push_str(if first { " [" } else { ", " });
                first = false;
                let _ = write!(s, "{} {n}", name.replace('_', " "));
            }
        }
        if !first {
            s.push(']');
        }
        s
    }
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1000.0
}

impl fmt::Display for Stats {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let rate = if self.period_ns > 0 {
            1e9 / self.period_ns as f64
        } else {
            0.0
        };
        write!(f, "received {} (control {}, ", self.received, self.control)?;
        // Only NatNet sources have frames before their labels, and only at the start of a
        // session: the bucket is shown when it is not empty.
        if self.unlabeled > 0 {
            write!(f, "awaiting model definitions {}, ", self.unlabeled)?;
        }
        f.write_str(&self.malformed_text())?;
        if self.foreign > 0 {
            write!(f, ", foreign source {}", self.foreign)?;
        }
        write!(
            f,
            "), duplicate {}, stale {}, superseded {}, late {}, failed {}, emitted {}, in flight {}; \
             source errors {}, sink errors {}; stream {:.1} Hz",
            self.duplicate,
            self.stale,
            self.superseded,
            self.late,
            self.failed,
            self.emitted,
            self.in_flight,
            self.source_errors,
            self.sink_errors,
            rate,
        )?;
        if self.withheld > 0 {
            write!(f, "; withheld (calibrating) {}", self.withheld)?;
        }
        if self.deadline_ns != u64::MAX && self.deadline_ns != 0 {
            write!(f, ", deadline {:.0} µs", us(self.deadline_ns))?;
        }
        if self.epochs > 0 {
            write!(f, ", stream restarts {}", self.epochs)?;
        }
        for (name, h) in [
            ("latency", &self.latency),
            ("solve", &self.solve),
            ("to solver", &self.to_solver),
            ("to sinks", &self.to_sinks),
        ] {
            if !h.is_empty() {
                write!(
                    f,
                    "; {name} µs p50 {:.0} p99 {:.0} max {:.0}",
                    us(h.value_at_quantile(0.5)),
                    us(h.value_at_quantile(0.99)),
                    us(h.max())
                )?;
            }
        }
        Ok(())
    }
}

/// Capacity of an [`ErrorText`].
pub const ERROR_TEXT_LEN: usize = 120;

/// An error message in a fixed buffer, so an error's `Display` text can leave a real-time thread
/// without allocating. Longer messages are cut at a character boundary.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct ErrorText {
    len: u8,
    buf: [u8; ERROR_TEXT_LEN],
}

impl ErrorText {
    /// Formats `value` into a new text.
    pub fn of(value: &dyn fmt::Display) -> Self {
        let mut t = ErrorText {
            len: 0,
            buf: [0; ERROR_TEXT_LEN],
        };
        // Our `write_str` never fails: it truncates.
        let _ = write!(t, "{value}");
        t
    }

    /// The text.
    pub fn as_str(&self) -> &str {
        std::str::from_utf8(&self.buf[..usize::from(self.len)]).unwrap_or("")
    }
}

impl fmt::Write for ErrorText {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        let used = usize::from(self.len);
        let room = ERROR_TEXT_LEN - used;
        let mut n = s.len().min(room);
        while !s.is_char_boundary(n) {
            n -= 1;
        }
        self.buf[used..used + n].copy_from_slice(&s.as_bytes()[..n]);
        self.len = u8::try_from(used + n).unwrap_or(u8::MAX);
        Ok(())
    }
}

impl fmt::Display for ErrorText {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl fmt::Debug for ErrorText {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(self.as_str(), f)
    }
}

/// Something the control side should hear about; sent over a bounded channel with `try_send`
/// under a rate limit, so a flood of bad packets cannot slow the real-time threads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Event {
    /// The decoder rejected packet number `packet` (1-based count of received packets).
    Malformed {
        /// Which packet.
        packet: u64,
        /// The decoder's message.
        error: ErrorText,
    },
    /// The source reported an error (timeouts are not reported).
    Source(SourceError),
    /// The solver failed on a frame.
    SolveFailed {
        /// The frame number.
        frame: u32,
        /// The solver's message.
        error: ErrorText,
    },
    /// A sink failed to deliver (part of) a frame.
    SinkFailed {
        /// Index of the sink in the list given to [`super::Pipeline::spawn`].
        sink: usize,
        /// The frame number.
        frame: u32,
        /// What failed.
        error: SinkError,
    },
    /// The source ended; the pipeline drains and stops.
    SourceEnded,
}

impl fmt::Display for Event {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Event::Malformed { packet, error } => write!(f, "packet {packet} malformed: {error}"),
            Event::Source(e) => write!(f, "{e}"),
            Event::SolveFailed { frame, error } => {
                write!(f, "frame {frame}: solve failed: {error}")
            }
            Event::SinkFailed { sink, frame, error } => {
                write!(f, "frame {frame}: sink {sink}: {error}")
            }
            Event::SourceEnded => write!(f, "source ended"),
        }
    }
}

/// At most `max` events per second per thread; the rest are counted as suppressed.
#[derive(Debug)]
pub(crate) struct RateLimit {
    window_start_ns: u64,
    sent: u32,
    max: u32,
}

impl RateLimit {
    pub(crate) fn new(max: u32) -> Self {
        RateLimit {
            window_start_ns: 0,
            sent: 0,
            max,
        }
    }

    pub(crate) fn allow(&mut self, now_ns: u64) -> bool {
        if now_ns.saturating_sub(self.window_start_ns) >= 1_000_000_000 {
            self.window_start_ns = now_ns;
            self.sent = 0;
        }
        if self.sent < self.max {
            self.sent += 1;
            true
        } else {
            false
        }
    }
}

/// Histogram bounds shared by the emitter's live histograms and their recycled copies (equal
/// bounds make `Histogram::add` a plain element-wise sum, without resizing).
pub(crate) fn new_histogram() -> Histogram<u64> {
    // 1 ns .. 60 s at 3 significant digits: ~200 KiB each, allocated at set-up only.
    Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("constant histogram bounds are valid")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_text_truncates_on_char_boundary() {
        let long = "é".repeat(100);
        let t = ErrorText::of(&long);
        assert!(t.as_str().len() <= ERROR_TEXT_LEN);
        assert!(t.as_str().chars().all(|c| c == 'é'));
        assert_eq!(ErrorText::of(&"short").as_str(), "short");
    }

    #[test]
    fn rate_limit_windows() {
        let mut r = RateLimit::new(2);
        assert!(r.allow(1));
        assert!(r.allow(2));
        assert!(!r.allow(3));
        assert!(r.allow(1_000_000_002));
    }

    #[test]
    fn display_mentions_every_outcome() {
        let c = Counters::default();
        Counters::bump(&c.received);
        Counters::bump(&c.emitted);
        let s = c.snapshot(1, Hists::new());
        assert_eq!(s.accounted(), s.received);
        let text = s.to_string();
        for word in [
            "received 1",
            "superseded 0",
            "late 0",
            "emitted 1",
            "in flight 0",
        ] {
            assert!(text.contains(word), "{text}");
        }
        assert!(!text.contains("awaiting"), "{text}");
    }

    #[test]
    fn unlabeled_frames_are_their_own_bucket() {
        let c = Counters::default();
        for _ in 0..3 {
            Counters::bump(&c.received);
            Counters::bump(&c.unlabeled);
        }
        Counters::bump(&c.received);
        Counters::bump(&c.malformed);
        let s = c.snapshot(1, Hists::new());
        assert_eq!((s.unlabeled, s.malformed, s.in_flight), (3, 1, 0));
        assert_eq!(s.accounted(), s.received);
        let text = s.to_string();
        assert!(
            text.contains("(control 0, awaiting model definitions 3, malformed 1)"),
            "{text}"
        );
    }
}
