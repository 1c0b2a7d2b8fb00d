//! The machine a benchmark ran on, recorded beside every figure: absolute latencies only mean
//! something next to the cores, the CPU and the kernel they were measured on (and the load
//! average at the time, since the machine may be shared).

use serde::Serialize;
use std::fs;

/// Where the numbers come from.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Machine {
    /// Logical CPUs available to this process (`available_parallelism`: honours affinity masks
    /// and cgroup quotas).
    pub cores: usize,
    /// `model name` of the first processor in `/proc/cpuinfo` ("unknown" if absent).
    pub cpu_model: String,
    /// `/proc/sys/kernel/osrelease` ("unknown" if absent).
    pub kernel: String,
    /// The 1-minute load average when the run started (`/proc/loadavg`; NaN if absent).
    pub load_average_1m: f64,
}

impl Machine {
    /// Reads the current machine.
    pub fn current() -> Machine {
        let cpuinfo = fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        let kernel = fs::read_to_string("/proc/sys/kernel/osrelease")
            .map(|s| s.trim().to_owned())
            .unwrap_or_else(|_| "unknown".into());
        let load = fs::read_to_string("/proc/loadavg").unwrap_or_default();
        Machine {
            cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
            cpu_model: cpu_model(&cpuinfo).unwrap_or_else(|| "unknown".into()),
            kernel,
            load_average_1m: load
                .split_ascii_whitespace()
                .next()
                .and_then(|s| s.parse().ok())
                .unwrap_or(f64::NAN),
        }
    }
}

/// The first `model name` line (x86) or, failing that, `Hardware`/`Processor` (Arm).
fn cpu_model(cpuinfo: &str) -> Option<String> {
    ["model name", "Hardware", "Processor"]
        .iter()
        .find_map(|key| {
            cpuinfo.lines().find_map(|line| {
                let (k, v) = line.split_once(':')?;
                (k.trim() == *key && !v.trim().is_empty()).then(|| v.trim().to_owned())
            })
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_model_from_cpuinfo_text() {
        let x86 = "processor\t: 0\nvendor_id\t: GenuineIntel\nmodel name\t: Intel(R) Xeon(R)\n";
        assert_eq!(cpu_model(x86).as_deref(), Some("Intel(R) Xeon(R)"));
        let arm = "processor\t: 0\nBogoMIPS\t: 108\n\nHardware\t: BCM2835\n";
        assert_eq!(cpu_model(arm).as_deref(), Some("BCM2835"));
        assert_eq!(cpu_model(""), None);
    }

    #[test]
    fn current_machine_is_filled() {
        let m = Machine::current();
        assert!(m.cores >= 1);
        assert!(!m.cpu_model.is_empty() && !m.kernel.is_empty());
    }
}
