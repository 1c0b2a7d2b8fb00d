//! `--load N`: busy threads beside the bridge, to show how it behaves on a loaded machine.
//!
//! Each thread spins on integer arithmetic (no memory traffic to speak of, no system calls), so
//! it competes for CPU time only, like a second process pegging a core. They stop when the
//! [`Load`] is dropped or [`Load::stop`]ped; each checks its flag every ~1 µs of work.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

/// Running busy threads.
#[derive(Debug)]
pub struct Load {
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<u64>>,
}

impl Load {
    /// Starts `n` busy threads named `facebridge-load`.
    pub fn start(n: usize) -> std::io::Result<Load> {
        let stop = Arc::new(AtomicBool::new(false));
        let mut load = Load {
            stop: stop.clone(),
            threads: Vec::with_capacity(n),
        };
        for i in 0..n {
            let stop = stop.clone();
            let t = std::thread::Builder::new()
                .name("facebridge-load".into())
                .spawn(move || spin(&stop, i as u64))?;
            load.threads.push(t);
        }
        Ok(load)
    }

    /// Number of threads.
    pub fn threads(&self) -> usize {
        self.threads.len()
    }

    /// Stops and joins the threads; returns the spin iterations each did (work done, a rough
    /// measure of how much CPU the load got).
    pub fn stop(mut self) -> Vec<u64> {
        self.join()
    }

    fn join(&mut self) -> Vec<u64> {
        self.stop.store(true, Ordering::Relaxed);
        self.threads
            .drain(..)
            .map(|t| t.join().unwrap_or(0))
            .collect()
    }
}

impl Drop for Load {
    fn drop(&mut self) {
        let _ = self.join();
    }
}

fn spin(stop: &AtomicBool, seed: u64) -> u64 {
    let mut x = seed | 1;
    let mut rounds = 0u64;
    // At least one round, even when the stop came before the thread was first scheduled (a
    // loaded machine can take longer than a short run to start it).
    loop {
        for _ in 0..256 {
            // xorshift: a dependency chain the compiler cannot fold away.
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
        }
        std::hint::black_box(x);
        rounds += 1;
        if stop.load(Ordering::Relaxed) {
            return rounds;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn load_threads_run_and_stop() {
        let load = Load::start(2).unwrap();
        assert_eq!(load.threads(), 2);
        std::thread::sleep(std::time::Duration::from_millis(50));
        let work = load.stop();
        assert_eq!(work.len(), 2);
        assert!(work.iter().all(|&w| w > 0), "{work:?}");
    }
}
