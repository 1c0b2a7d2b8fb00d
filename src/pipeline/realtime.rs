//! Opt-in real-time scheduling of the pipeline threads (`--realtime[=PRIO]`,
//! `pipeline.realtime`).
//!
//! # Why
//!
//! Under the default time-sharing policy (CFS / EEVDF, `SCHED_OTHER`) a thread that is woken
//! (the solver when the reader pushes a frame, the emitter when the solver does) is queued
//! behind whatever else is runnable on that core and may wait a whole scheduler slice
//! (0.75 ms × (1 + log₂ cores) by default, several of them at a high load average) before it
//! runs. At 360 Hz the frame deadline is one period, 2.78 ms, so two or three such waits on the
//! reader → solver → emitter chain lose a frame even though the work is ~50 µs of CPU. Audio
//! servers (JACK, PipeWire) and motion-capture tools solve the same problem the same way: their
//! per-period threads run under `SCHED_FIFO`, which preempts every `SCHED_OTHER` task the moment
//! the thread is woken (sched(7)).
//!
//! # What
//!
//! With [`Realtime`] in [`super::Config::realtime`], each pipeline thread (reader, solver and,
//! when the sinks have one, emitter) puts *itself* under `SCHED_FIFO` at the requested priority
//! first thing after it starts. When the kernel refuses (`EPERM`: the process is not root, has no `CAP_SYS_NICE` and
//! its `RLIMIT_RTPRIO` is below the priority), the thread falls back to a raised nice value
//! ([`FALLBACK_NICE`], which needs `CAP_SYS_NICE` or `RLIMIT_NICE` as well) and, if that is
//! refused too, runs on at normal priority. The run never fails for it: [`RealtimeStatus`]
//! (from [`super::Pipeline::realtime`]) says what each thread got, and its `Display` is the one
//! line a command prints.
//!
//! The default priority [`DEFAULT_PRIORITY`] = 10 is JACK's default: above every time-shared
//! task, below the threaded interrupt handlers (priority 50), so the NIC's and the kernel's own
//! real-time threads still preempt the bridge. All three threads block between frames (socket
//! receive, park), so `SCHED_FIFO` does not starve the machine; the kernel's real-time
//! throttling (`sched_rt_runtime_us`, 95 % by default) bounds a runaway thread anyway.
//!
//! Applying the policy is a set-up step on each thread, before its first frame; nothing here
//! runs per frame. The system calls go through the `thread-priority` crate (`pthread_setschedparam`
//! and `setpriority` on the calling thread), because the crate forbids `unsafe`; what a thread
//! actually got is read back from `/proc/self/task/<tid>/stat` ([`thread_sched`]).

use std::fmt;

/// `SCHED_FIFO` priority used by `--realtime` without a value (JACK's default).
pub const DEFAULT_PRIORITY: u8 = 10;

/// Nice value tried when `SCHED_FIFO` is refused (the scale is −20 … 19, lower runs first).
pub const FALLBACK_NICE: i8 = -10;

/// Linux `EPERM`: the errno of a refused scheduling change.
pub const EPERM: i32 = 1;

/// One scheduling change of the calling thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SchedRequest {
    /// `SCHED_FIFO` at this priority (1 ..= 99).
    Fifo(u8),
    /// `SCHED_OTHER` with this nice value.
    Nice(i8),
}

/// Applies a [`SchedRequest`] to the calling thread; `Err` is the OS error number.
pub type SchedFn = fn(SchedRequest) -> Result<(), i32>;

/// A request for real-time scheduling of the pipeline threads. (Not `PartialEq`: it holds a
/// function pointer, and those do not compare meaningfully.)
#[derive(Debug, Clone, Copy)]
pub struct Realtime {
    /// `SCHED_FIFO` priority, 1 ..= 99.
    pub priority: u8,
    /// How the change is made: [`apply_os`] normally; tests inject a refusing function to
    /// exercise the fallback on a machine where the change would succeed.
    pub apply: SchedFn,
}

impl Realtime {
    /// `SCHED_FIFO` at `priority`, applied by the operating system.
    pub fn fifo(priority: u8) -> Realtime {
        Realtime {
            priority,
            apply: apply_os,
        }
    }

    /// Checks the priority range; the message names what is expected.
    pub fn validate(&self) -> Result<(), &'static str> {
        if (1..=99).contains(&self.priority) {
            Ok(())
        } else {
            Err("a SCHED_FIFO priority from 1 to 99")
        }
    }

    /// Puts the calling thread under this policy, falling back as described in the module
    /// docs. Never fails: the outcome says what the thread got.
    pub fn apply_to_current(&self) -> SchedOutcome {
        match (self.apply)(SchedRequest::Fifo(self.priority)) {
            Ok(()) => SchedOutcome::Fifo(self.priority),
            Err(fifo_errno) => match (self.apply)(SchedRequest::Nice(FALLBACK_NICE)) {
                Ok(()) => SchedOutcome::Nice {
                    nice: FALLBACK_NICE,
                    fifo_errno,
                },
                Err(nice_errno) => SchedOutcome::Normal {
                    fifo_errno,
                    nice_errno,
                },
            },
        }
    }
}

/// What one thread got.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SchedOutcome {
    /// Real-time scheduling was not requested.
    NotRequested,
    /// `SCHED_FIFO` at this priority.
    Fifo(u8),
    /// `SCHED_FIFO` was refused (`fifo_errno`); the thread runs at this nice value.
    Nice {
        /// The nice value set.
        nice: i8,
        /// Why `SCHED_FIFO` was refused.
        fifo_errno: i32,
    },
    /// Both were refused: normal priority.
    Normal {
        /// Why `SCHED_FIFO` was refused.
        fifo_errno: i32,
        /// Why the nice value was refused.
        nice_errno: i32,
    },
}

impl SchedOutcome {
    /// Whether the thread runs under `SCHED_FIFO`.
    pub fn is_fifo(self) -> bool {
        matches!(self, SchedOutcome::Fifo(_))
    }
}

impl fmt::Display for SchedOutcome {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SchedOutcome::NotRequested => f.write_str("normal (not requested)"),
            SchedOutcome::Fifo(p) => write!(f, "SCHED_FIFO {p}"),
            SchedOutcome::Nice { nice, .. } => write!(f, "nice {nice}"),
            SchedOutcome::Normal { .. } => f.write_str("normal"),
        }
    }
}

/// What the reader, solver and emitter threads got, in that order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RealtimeStatus {
    /// The request (`None`: not requested).
    pub requested: Option<u8>,
    /// Reader, solver, emitter (without an emitter thread the last is the solver's: the sinks
    /// run there).
    pub threads: [SchedOutcome; 3],
    /// Whether the sinks had a thread of their own ([`super::SinkThread`]).
    pub emitter_thread: bool,
}

impl RealtimeStatus {
    /// Nothing requested.
    pub fn not_requested() -> RealtimeStatus {
        RealtimeStatus {
            requested: None,
            threads: [SchedOutcome::NotRequested; 3],
            emitter_thread: false,
        }
    }

    /// Whether every pipeline thread runs under `SCHED_FIFO`.
    pub fn in_effect(&self) -> bool {
        self.threads.iter().all(|t| t.is_fifo())
    }

    /// The first refusal's errno, if `SCHED_FIFO` was refused on any thread.
    pub fn refused_errno(&self) -> Option<i32> {
        self.threads.iter().find_map(|t| match *t {
            SchedOutcome::Nice { fifo_errno, .. } | SchedOutcome::Normal { fifo_errno, .. } => {
                Some(fifo_errno)
            }
            _ => None,
        })
    }

    /// A short name of the effective policy for reports: `"SCHED_FIFO 10"`, `"nice -10"`,
    /// `"normal"`, or the three threads' policies when they differ.
    pub fn summary(&self) -> String {
        let [a, b, c] = self.threads;
        if a == b && (b == c || !self.emitter_thread) {
            a.to_string()
        } else if self.emitter_thread {
            format!("reader {a}, solver {b}, emitter {c}")
        } else {
            format!("reader {a}, solver {b}")
        }
    }
}

impl fmt::Display for RealtimeStatus {
    /// The one line a command prints about real-time scheduling.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let Some(prio) = self.requested else {
            return f.write_str("real-time scheduling: not requested");
        };
        if self.in_effect() {
            let threads = if self.emitter_thread {
                "the reader, solver and emitter threads"
            } else {
                "the reader and solver threads (the sinks run on the solver)"
            };
            return write!(
                f,
                "real-time scheduling: SCHED_FIFO priority {prio} on {threads}"
            );
        }
        let errno = self.refused_errno().unwrap_or(0);
        let why = if errno == EPERM {
            format!(
                "not permitted (needs root, CAP_SYS_NICE or RLIMIT_RTPRIO ≥ {prio}, e.g. `ulimit -r {prio}`)"
            )
        } else {
            format!("refused: {}", std::io::Error::from_raw_os_error(errno))
        };
        write!(
            f,
            "real-time scheduling: SCHED_FIFO {prio} {why}; running with {} instead",
            self.summary()
        )
    }
}

/// Applies `request` to the calling thread through the operating system.
pub fn apply_os(request: SchedRequest) -> Result<(), i32> {
    use thread_priority::{
        set_thread_priority_and_policy, thread_native_id, Error, NormalThreadSchedulePolicy,
        RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
    };
    let (priority, policy) = match request {
        SchedRequest::Fifo(p) => (
            ThreadPriority::Crossplatform(ThreadPriorityValue::try_from(p).map_err(|_| EINVAL)?),
            ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
        ),
        SchedRequest::Nice(n) => (
            ThreadPriority::Crossplatform(
                ThreadPriorityValue::try_from(crossplatform_for_nice(n)).map_err(|_| EINVAL)?,
            ),
            ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Other),
        ),
    };
    set_thread_priority_and_policy(thread_native_id(), priority, policy).map_err(|e| match e {
        Error::OS(code) => code,
        _ => EINVAL,
    })
}

/// Linux `EINVAL`.
const EINVAL: i32 = 22;

/// The crate's 0 ..= 99 "cross-platform" value that it maps onto nice `n` for `SCHED_OTHER`
/// (it computes `nice = trunc(39 × (1 − p/99)) − 20`; the crate has no way to pass a raw nice
/// value on Linux). Searches the 100 values, so it is exact for every nice in −20 ..= 19.
fn crossplatform_for_nice(n: i8) -> u8 {
    (0u8..=99)
        .find(|&p| {
            let ratio = 1f32 - (f32::from(p) / 99.0);
            ((39.0 * ratio) as i8).saturating_sub(20) == n
        })
        .unwrap_or(50)
}

/// A thread's scheduling as the kernel reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ThreadSched {
    /// Policy number (0 `SCHED_OTHER`, 1 `SCHED_FIFO`, 2 `SCHED_RR`, 3 `SCHED_BATCH`,
    /// 5 `SCHED_IDLE`, 6 `SCHED_DEADLINE`).
    pub policy: u32,
    /// Real-time priority (0 under the time-sharing policies).
    pub rt_priority: u32,
    /// Nice value.
    pub nice: i32,
}

/// `SCHED_FIFO`'s policy number.
pub const SCHED_FIFO: u32 = 1;

/// Scheduling of thread `tid` of this process, from `/proc/self/task/<tid>/stat`
/// (`None` if the thread is gone or the file cannot be read).
pub fn thread_sched(tid: u32) -> Option<ThreadSched> {
    let text = std::fs::read_to_string(format!("/proc/self/task/{tid}/stat")).ok()?;
    parse_stat_sched(&text)
}

/// Fields 19 (nice), 40 (rt_priority) and 41 (policy) of a `stat` line (proc(5)); fields are
/// counted after the last `)`, since the command name may contain spaces and parentheses.
fn parse_stat_sched(text: &str) -> Option<ThreadSched> {
    let rest = &text[text.rfind(')')? + 1..];
    // `rest` starts at field 3 (state).
    let fields: Vec<&str> = rest.split_ascii_whitespace().collect();
    let field = |n: usize| fields.get(n - 3).copied();
    Some(ThreadSched {
        nice: field(19)?.parse().ok()?,
        rt_priority: field(40)?.parse().ok()?,
        policy: field(41)?.parse().ok()?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nice_mapping_is_exact() {
        for n in -20i8..=19 {
            let p = crossplatform_for_nice(n);
            let ratio = 1f32 - (f32::from(p) / 99.0);
            assert_eq!(((39.0 * ratio) as i8) - 20, n, "nice {n} → {p}");
        }
    }

    #[test]
    fn stat_fields() {
        // Fields 3 ..= 44 after the name; 19 = nice, 40 = rt_priority, 41 = policy.
        let rest: Vec<String> = (3..=44)
            .map(|n| match n {
                3 => "S".to_owned(),
                19 => "-10".to_owned(),
                40 => "10".to_owned(),
                41 => "1".to_owned(),
                n => (n * 100).to_string(),
            })
            .collect();
        let line = format!("4242 (facebridge-so (x)) {}", rest.join(" "));
        let s = parse_stat_sched(&line).unwrap();
        assert_eq!(
            s,
            ThreadSched {
                policy: 1,
                rt_priority: 10,
                nice: -10
            }
        );
        assert_eq!(parse_stat_sched("12 (x) S 1"), None);
    }

    fn deny_all(_: SchedRequest) -> Result<(), i32> {
        Err(EPERM)
    }

    fn deny_fifo(r: SchedRequest) -> Result<(), i32> {
        match r {
            SchedRequest::Fifo(_) => Err(EPERM),
            SchedRequest::Nice(_) => Ok(()),
        }
    }

    #[test]
    fn fallback_chain_and_messages() {
        let r = Realtime {
            priority: 20,
            apply: deny_fifo,
        };
        let got = r.apply_to_current();
        assert_eq!(
            got,
            SchedOutcome::Nice {
                nice: FALLBACK_NICE,
                fifo_errno: EPERM
            }
        );
        let status = RealtimeStatus {
            requested: Some(20),
            threads: [got; 3],
            emitter_thread: true,
        };
        assert!(!status.in_effect());
        let text = status.to_string();
        assert!(text.contains("not permitted"), "{text}");
        assert!(text.contains("ulimit -r 20"), "{text}");
        assert!(text.contains("nice -10 instead"), "{text}");

        let r = Realtime {
            priority: 20,
            apply: deny_all,
        };
        let got = r.apply_to_current();
        assert_eq!(
            got,
            SchedOutcome::Normal {
                fifo_errno: EPERM,
                nice_errno: EPERM
            }
        );
        let status = RealtimeStatus {
            requested: Some(20),
            threads: [SchedOutcome::Fifo(20), got, got],
            emitter_thread: true,
        };
        assert_eq!(
            status.summary(),
            "reader SCHED_FIFO 20, solver normal, emitter normal"
        );
        assert!(status.to_string().contains("running with reader"));
        assert!(Realtime::fifo(0).validate().is_err());
        assert!(Realtime::fifo(100).validate().is_err());
        assert!(Realtime::fifo(99).validate().is_ok());
        let none = RealtimeStatus::not_requested();
        assert!(!none.in_effect());
        assert_eq!(none.to_string(), "real-time scheduling: not requested");
    }
}
