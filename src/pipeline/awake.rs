//! Opt-in: keep every CPU out of its idle state while the bridge runs (`--keep-awake`).
//!
//! # Why
//!
//! Between two frames (2.78 ms at 360 Hz, ~0.3 ms of work) every pipeline thread blocks (the
//! reader in `recv`, the solver in a park), and a CPU with nothing to run goes idle: on bare metal
//! into a C-state, in a virtual machine by halting its vCPU (a VM exit). Waking it again is not
//! free. On the 2-vCPU VMs this project is measured on (`cpuidle` driver `none`: the guest halts
//! with `HLT`, no poll state; no `idle=poll` on its command line) a frame pays for it at every
//! hop, and the work right after a wake-up runs slow: one run each, `bench --mode mesh`, idle
//! machine — the reader → solver hand-off 25–30 µs p50 (8–10 with the CPUs kept awake), the sink's
//! deform + encoding 89–94 µs a frame (54–57), the null relay's end to end 158–179 µs (90–101).
//! Kernel command lines (`idle=poll`, `cpuidle.off=1`) and PM QoS (`/dev/cpu_dma_latency`, which
//! needs a `cpuidle` driver) are the system-wide levers; a dedicated mocap machine should use them.
//!
//! # What
//!
//! [`KeepAwake::start`] spawns one thread per CPU the process may run on that puts *itself*
//! under `SCHED_IDLE` (sched(7): it runs only when nothing else on that CPU is runnable, and any
//! woken thread of any other policy preempts it at once) and then spins, re-checking a stop flag,
//! until the [`KeepAwake`] is dropped. The CPUs never halt, so a woken pipeline thread starts at
//! once on a running CPU. The cost is power and heat: both cores at 100 % in `top` (in the idle
//! class, so `nice` and the load average count it), which is why it is off by default. A thread
//! whose `SCHED_IDLE` is refused exits instead of spinning at normal priority; [`KeepAwake::started`]
//! says how many spin. Set-up only: nothing here runs on the pipeline's threads.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

/// Idle-class spinners, one per CPU; dropping it stops and joins them.
#[derive(Debug)]
pub struct KeepAwake {
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
    spinning: usize,
    wanted: usize,
}

/// `SCHED_IDLE`'s policy number in `/proc/<pid>/task/<tid>/stat`.
pub const SCHED_IDLE: u32 = 5;

impl KeepAwake {
    /// Starts one spinner per CPU this process may use ([`thread::available_parallelism`]) and
    /// waits (at most 1 s) until each has either put itself under `SCHED_IDLE` and started
    /// spinning or given up.
    pub fn start() -> KeepAwake {
        let n = thread::available_parallelism().map_or(1, |n| n.get());
        KeepAwake::with_threads(n)
    }

    /// [`KeepAwake::start`] with `n` spinners.
    pub fn with_threads(n: usize) -> KeepAwake {
        let stop = Arc::new(AtomicBool::new(false));
        let (spinning, settled) = (Arc::new(AtomicUsize::new(0)), Arc::new(AtomicUsize::new(0)));
        let threads = (0..n)
            .filter_map(|i| {
                let (stop, spinning, settled) = (stop.clone(), spinning.clone(), settled.clone());
                thread::Builder::new()
                    .name(format!("keep-awake-{i}"))
                    .spawn(move || {
                        let idle = idle_class();
                        if idle {
                            spinning.fetch_add(1, Ordering::AcqRel);
                        }
                        settled.fetch_add(1, Ordering::AcqRel);
                        if !idle {
                            return;
                        }
                        while !stop.load(Ordering::Relaxed) {
                            for _ in 0..256 {
                                std::hint::spin_loop();
                            }
                        }
                    })
                    .ok()
            })
            .collect::<Vec<_>>();
        let until = Instant::now() + Duration::from_secs(1);
        while settled.load(Ordering::Acquire) < threads.len() && Instant::now() < until {
            thread::sleep(Duration::from_millis(1));
        }
        KeepAwake {
            stop,
            spinning: spinning.load(Ordering::Acquire),
            wanted: n,
            threads,
        }
    }

    /// Spinners running under `SCHED_IDLE`, of the [`KeepAwake::wanted`].
    pub fn started(&self) -> usize {
        self.spinning
    }

    /// Spinners asked for (one per CPU with [`KeepAwake::start`]).
    pub fn wanted(&self) -> usize {
        self.wanted
    }
}

impl std::fmt::Display for KeepAwake {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.spinning == self.wanted {
            write!(
                f,
                "keeping {} CPUs awake: {} SCHED_IDLE spinners (they yield to every other thread)",
                self.wanted, self.spinning
            )
        } else {
            write!(
                f,
                "keep-awake: {} of {} SCHED_IDLE spinners started (the kernel refused SCHED_IDLE to the others, which exited instead of spinning at normal priority)",
                self.spinning, self.wanted
            )
        }
    }
}

impl Drop for KeepAwake {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// Puts the calling thread under `SCHED_IDLE`; false if the kernel refused.
fn idle_class() -> bool {
    use thread_priority::{
        set_thread_priority_and_policy, thread_native_id, NormalThreadSchedulePolicy,
        ThreadPriority, ThreadSchedulePolicy,
    };
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Min,
        ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Idle),
    )
    .is_ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Threads of this process named `keep-awake-*` and their scheduling policies.
    fn spinners() -> Vec<u32> {
        let mut out = Vec::new();
        for e in std::fs::read_dir("/proc/self/task").unwrap().flatten() {
            let comm = std::fs::read_to_string(e.path().join("comm")).unwrap_or_default();
            if !comm.starts_with("keep-awake-") {
                continue;
            }
            let tid: u32 = e.file_name().to_string_lossy().parse().unwrap();
            if let Some(s) = crate::pipeline::realtime::thread_sched(tid) {
                out.push(s.policy);
            }
        }
        out
    }

    /// The spinners run in the idle class (never at normal priority) and are gone after the
    /// drop. (One test: the thread list is the process's, so two tests would see each other's.)
    #[test]
    fn spinners_are_idle_class_and_stop_on_drop() {
        let awake = KeepAwake::with_threads(2);
        assert_eq!(awake.wanted(), 2);
        // Any thread may lower itself to SCHED_IDLE (sched(7)): no privilege needed.
        assert_eq!(awake.started(), 2, "{awake}");
        let policies = spinners();
        assert_eq!(policies, vec![SCHED_IDLE; 2]);
        assert!(
            awake.to_string().contains("2 SCHED_IDLE spinners"),
            "{awake}"
        );
        drop(awake);
        // `join` returns when a thread has cleared its id, a moment before the kernel reaps
        // it and its `/proc/self/task` entry goes: on a loaded machine the list can still show
        // it (CI, session 12). Bounded: gone within 2 s.
        let t0 = std::time::Instant::now();
        while !spinners().is_empty() && t0.elapsed() < std::time::Duration::from_secs(2) {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        assert!(spinners().is_empty(), "{:?}", spinners());
    }
}
