//! Per-thread CPU time, read from `/proc` (the crate forbids `unsafe`, so `getrusage
//! (RUSAGE_THREAD)` is out of reach without a new dependency).
//!
//! `/proc/self/task/<tid>/schedstat` gives the time the thread ran on a CPU and the time it waited
//! on a run queue, both in nanoseconds (kernel `sched_info`, Linux ≥ 2.6.23 with
//! `CONFIG_SCHED_INFO`, which every distribution kernel has). Where it is missing the fallback is
//! `stat`'s `utime + stime` (fields 14 and 15, in `USER_HZ` = 100 ticks per second on every Linux
//! ABI), coarse at 10 ms but still right over a run of seconds. Reads happen on the control side,
//! before and after a measurement window, never on a per-frame path.
//!
//! Threads are found by id: a thread records its own id with [`current_tid`] when it starts
//! (the pipeline's `thread_hook`, the receiver, the load threads), or by name with
//! [`find_threads`] for threads other modules spawn (the simulator's).

use std::fs;
use std::path::Path;

/// Linux `USER_HZ`: the unit of `utime`/`stime` in `/proc/<pid>/stat` (fixed at 100 for
/// user-space ABI stability on every architecture).
const USER_HZ: u64 = 100;

/// What one thread has used so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CpuSample {
    /// Time on a CPU, ns.
    pub run_ns: u64,
    /// Time runnable but waiting for a CPU, ns (0 when only `stat` is available): the cost of a
    /// loaded machine, shown beside the CPU time.
    pub wait_ns: u64,
}

impl CpuSample {
    /// `self − earlier`, saturating (a thread id reused by a new thread would go backwards).
    pub fn since(self, earlier: CpuSample) -> CpuSample {
        CpuSample {
            run_ns: self.run_ns.saturating_sub(earlier.run_ns),
            wait_ns: self.wait_ns.saturating_sub(earlier.wait_ns),
        }
    }
}

/// The calling thread's kernel thread id, from the `/proc/thread-self` link
/// (`<pid>/task/<tid>`, Linux ≥ 3.17). `None` off Linux.
pub fn current_tid() -> Option<u32> {
    let link = fs::read_link("/proc/thread-self").ok()?;
    link.file_name()?.to_str()?.parse().ok()
}

/// CPU used so far by thread `tid` of this process; `None` once the thread has exited.
pub fn sample(tid: u32) -> Option<CpuSample> {
    let dir = format!("/proc/self/task/{tid}");
    read_schedstat(Path::new(&dir)).or_else(|| read_stat(Path::new(&dir)))
}

/// CPU used so far by the whole process (all threads, live and exited): `utime + stime` of
/// `/proc/self/stat`.
pub fn process_ns() -> Option<u64> {
    read_stat(Path::new("/proc/self")).map(|s| s.run_ns)
}

fn read_schedstat(dir: &Path) -> Option<CpuSample> {
    let text = fs::read_to_string(dir.join("schedstat")).ok()?;
    parse_schedstat(&text)
}

fn read_stat(dir: &Path) -> Option<CpuSample> {
    let text = fs::read_to_string(dir.join("stat")).ok()?;
    parse_stat(&text)
}

/// `"<run ns> <wait ns> <timeslices>"`.
pub(crate) fn parse_schedstat(text: &str) -> Option<CpuSample> {
    let mut it = text.split_ascii_whitespace();
    let run_ns = it.next()?.parse().ok()?;
    let wait_ns = it.next()?.parse().ok()?;
    Some(CpuSample { run_ns, wait_ns })
}

/// `pid (comm) state ppid … utime stime …`: the command name may contain spaces and
/// parentheses, so fields are counted after the *last* `)`; utime and stime are fields 14 and
/// 15 (1-based, `proc(5)`), i.e. the 12th and 13th after the name.
pub(crate) fn parse_stat(text: &str) -> Option<CpuSample> {
    let rest = &text[text.rfind(')')? + 1..];
    let mut it = rest.split_ascii_whitespace().skip(11);
    let utime: u64 = it.next()?.parse().ok()?;
    let stime: u64 = it.next()?.parse().ok()?;
    Some(CpuSample {
        run_ns: (utime + stime) * (1_000_000_000 / USER_HZ),
        wait_ns: 0,
    })
}

/// Threads of this process whose name (`comm`, at most 15 bytes) starts with `prefix`.
pub fn find_threads(prefix: &str) -> Vec<u32> {
    let Ok(dir) = fs::read_dir("/proc/self/task") else {
        return Vec::new();
    };
    let mut out = Vec::new();
    for entry in dir.flatten() {
        let Some(tid) = entry.file_name().to_str().and_then(|s| s.parse().ok()) else {
            continue;
        };
        // The kernel keeps the first 15 bytes of a thread's name.
        let wanted = prefix.get(..15).unwrap_or(prefix);
        if let Ok(comm) = fs::read_to_string(entry.path().join("comm")) {
            if comm.trim_end().starts_with(wanted) {
                out.push(tid);
            }
        }
    }
    out.sort_unstable();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_schedstat_and_stat() {
        assert_eq!(
            parse_schedstat("53280818 241065209 166\n"),
            Some(CpuSample {
                run_ns: 53_280_818,
                wait_ns: 241_065_209
            })
        );
        assert_eq!(parse_schedstat("12"), None);
        // A command name with spaces and a ')' must not shift the fields.
        let stat = "42 (a b) c) S 1 42 42 0 -1 4194304 120 0 0 0 7 3 0 0 20 0 1 0 245567";
        assert_eq!(
            parse_stat(stat),
            Some(CpuSample {
                run_ns: 100_000_000,
                wait_ns: 0
            })
        );
        assert_eq!(parse_stat("garbage"), None);
    }

    #[test]
    fn own_thread_is_found_and_uses_cpu() {
        let tid = current_tid().expect("Linux /proc/thread-self");
        let before = sample(tid).expect("own schedstat or stat");
        let mut x = 0u64;
        let t = std::time::Instant::now();
        while t.elapsed() < std::time::Duration::from_millis(30) {
            x = std::hint::black_box(x.wrapping_mul(31).wrapping_add(7));
        }
        let after = sample(tid).expect("own schedstat or stat");
        assert!(after.run_ns >= before.run_ns);
        assert!(process_ns().is_some());
        let name = std::thread::current().name().map(str::to_owned);
        // Test threads are named after the test; comm holds its first 15 bytes.
        if let Some(name) = name {
            let found = find_threads(&name[..name.len().min(15)]);
            assert!(found.contains(&tid), "{found:?} should contain {tid}");
        }
    }
}
