//! Datagrams the kernel dropped on this process's UDP sockets (full receive buffers).
//!
//! Delivery tests on a loaded machine lose datagrams when a receiving thread is not scheduled
//! for longer than its socket buffer lasts. That loss is the kernel's, and it counts it per
//! socket (`drops`, the last column of `/proc/net/udp{,6}`). A test can then tell "lost on a full
//! buffer" (environment) from "never sent or sent wrong" (a bug): frames missing beyond the
//! kernel's count are the code's fault.

#![allow(dead_code)] // each test binary uses the part it needs

use std::collections::HashSet;

/// Inodes of the sockets this process has open.
fn socket_inodes() -> HashSet<u64> {
    let mut inodes = HashSet::new();
    if let Ok(dir) = std::fs::read_dir("/proc/self/fd") {
        for e in dir.flatten() {
            if let Ok(target) = std::fs::read_link(e.path()) {
                let t = target.to_string_lossy();
                if let Some(n) = t.strip_prefix("socket:[").and_then(|r| r.strip_suffix(']')) {
                    if let Ok(n) = n.parse() {
                        inodes.insert(n);
                    }
                }
            }
        }
    }
    inodes
}

/// Sum of the kernel's drop counters over the UDP sockets (IPv4 and IPv6) this process has
/// open right now. Sockets closed before the call are not counted, so call it before stopping
/// what owns them.
pub fn process_udp_drops() -> u64 {
    let ours = socket_inodes();
    let mut drops = 0;
    for table in ["/proc/net/udp", "/proc/net/udp6"] {
        let Ok(text) = std::fs::read_to_string(table) else {
            continue;
        };
        for line in text.lines().skip(1) {
            let f: Vec<&str> = line.split_whitespace().collect();
            // sl local rem st tx:rx tr:tm retrnsmt uid timeout inode ref pointer drops
            if f.len() < 13 {
                continue;
            }
            if let (Ok(inode), Ok(d)) = (f[9].parse::<u64>(), f[12].parse::<u64>()) {
                if ours.contains(&inode) {
                    drops += d;
                }
            }
        }
    }
    drops
}

/// Sum of the kernel's drop counters over the UDP sockets (any process) bound to local `port`:
/// for a receiver that runs as another program (oscdump, a Python script). Read it while the
/// receiver still has the socket open.
pub fn port_udp_drops(port: u16) -> u64 {
    let suffix = format!(":{port:04X}");
    let mut drops = 0;
    for table in ["/proc/net/udp", "/proc/net/udp6"] {
        let Ok(text) = std::fs::read_to_string(table) else {
            continue;
        };
        for line in text.lines().skip(1) {
            let f: Vec<&str> = line.split_whitespace().collect();
            if f.len() < 13 || !f[1].ends_with(&suffix) {
                continue;
            }
            if let Ok(d) = f[12].parse::<u64>() {
                drops += d;
            }
        }
    }
    drops
}
