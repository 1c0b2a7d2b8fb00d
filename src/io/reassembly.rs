//! Bounded IPv4 fragment reassembly for packet captures (RFC 791 §3.2, RFC 815 hole tracking).
//!
//! A NatNet frame with a skeleton or many markers is larger than one Ethernet MTU (the 2.10
//! skeleton frame in the fixtures is 3061 bytes), so Motive's kernel sends it as IPv4 fragments and
//! a capture holds the pieces. This table puts them back together.
//!
//! Capture files are untrusted input, so the table is bounded: at most
//! [`ReassemblyLimits::max_datagrams`] datagrams in flight (the oldest is evicted and reported),
//! no datagram larger than 65 535 bytes (the IPv4 limit), and a datagram whose fragments do not
//! all arrive within [`ReassemblyLimits::timeout`] of capture time is reported as incomplete.
//! Nothing is dropped silently: every datagram that cannot be completed leaves as an
//! [`Incomplete`] with the reason.
//!
//! Overlapping and duplicated fragments are accepted with "first data wins" (as Linux does); if an
//! overlapping fragment carries *different* bytes the completed datagram is flagged
//! ([`Reassembled::overlap_conflict`]), because such a capture has two versions of the same bytes
//! and the reader must be told.
//!
//! This is a capture-replay tool, not the live hot path: it allocates one buffer per datagram in
//! flight (live frames arrive reassembled by the kernel).

use std::net::Ipv4Addr;
use std::time::Duration;

/// The maximum size of an IPv4 datagram payload (total length is 16 bits).
const MAX_IPV4_PAYLOAD: usize = 65_535;
/// Coverage is tracked in the 8-byte units that fragment offsets are expressed in.
const UNITS: usize = MAX_IPV4_PAYLOAD.div_ceil(8);

/// Identifies the datagram a fragment belongs to (RFC 791: source, destination, protocol, id).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct FragmentKey {
    pub src: Ipv4Addr,
    pub dst: Ipv4Addr,
    pub protocol: u8,
    pub identification: u16,
}

/// Limits that keep a hostile capture from exhausting memory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReassemblyLimits {
    /// Datagrams being reassembled at once; a new one beyond this evicts the oldest.
    pub max_datagrams: usize,
    /// How long (capture time) a datagram may wait for its missing fragments.
    pub timeout: Duration,
}

impl Default for ReassemblyLimits {
    /// 64 datagrams in flight and Linux's default `ipfrag_time` of 30 s.
    fn default() -> Self {
        ReassemblyLimits {
            max_datagrams: 64,
            timeout: Duration::from_secs(30),
        }
    }
}

/// Why a datagram could not be put together.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IncompleteReason {
    /// Fragments were still missing when the timeout passed.
    TimedOut,
    /// The table was full and this was the oldest datagram.
    Evicted,
    /// The capture ended with fragments still missing.
    EndOfCapture,
    /// A fragment would end beyond 65 535 bytes.
    TooLarge,
    /// A non-final fragment's length is not a multiple of 8, or data lies beyond the final
    /// fragment's end, or two fragments claim to be the last with different ends.
    Inconsistent,
}

impl std::fmt::Display for IncompleteReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            IncompleteReason::TimedOut => "timed out waiting for the missing fragments",
            IncompleteReason::Evicted => "evicted: too many datagrams being reassembled at once",
            IncompleteReason::EndOfCapture => "the capture ended before all fragments arrived",
            IncompleteReason::TooLarge => "fragments extend beyond the 65535-byte IPv4 limit",
            IncompleteReason::Inconsistent => "fragments are inconsistent with each other",
        })
    }
}

/// A datagram that could not be reassembled.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Incomplete {
    pub key: FragmentKey,
    /// Capture index of the first fragment seen.
    pub first_index: usize,
    /// Fragments received.
    pub fragments: usize,
    /// Payload bytes received (without overlaps).
    pub received_bytes: usize,
    /// Payload length, if the final fragment arrived.
    pub total_len: Option<usize>,
    pub reason: IncompleteReason,
}

/// A datagram whose fragments have all arrived.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Reassembled {
    pub key: FragmentKey,
    /// Capture index of the first fragment seen.
    pub first_index: usize,
    /// Number of fragments that made it (duplicates included).
    pub fragments: usize,
    /// The IP payload (for UDP: UDP header + data).
    pub payload: Vec<u8>,
    /// True when overlapping fragments disagreed about some bytes (the first received won).
    pub overlap_conflict: bool,
}

/// Result of feeding one fragment.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FragmentOutcome {
    /// Stored; the datagram still has holes.
    Pending,
    /// This fragment completed the datagram.
    Complete(Reassembled),
    /// This fragment made its datagram impossible to complete; it is reported and forgotten.
    Failed(Incomplete),
}

struct Entry {
    key: FragmentKey,
    first_index: usize,
    first_seen: Duration,
    fragments: usize,
    data: Vec<u8>,
    /// One bit per 8-byte unit received.
    covered: Vec<u64>,
    received_bytes: usize,
    total_len: Option<usize>,
    overlap_conflict: bool,
}

impl Entry {
    fn incomplete(&self, reason: IncompleteReason) -> Incomplete {
        Incomplete {
            key: self.key,
            first_index: self.first_index,
            fragments: self.fragments,
            received_bytes: self.received_bytes,
            total_len: self.total_len,
            reason,
        }
    }

    fn unit_covered(&self, unit: usize) -> bool {
        self.covered[unit / 64] & (1 << (unit % 64)) != 0
    }

    fn cover(&mut self, unit: usize) {
        self.covered[unit / 64] |= 1 << (unit % 64);
    }

    fn complete(&self) -> bool {
        match self.total_len {
            Some(total) => (0..total.div_ceil(8)).all(|u| self.unit_covered(u)),
            None => false,
        }
    }
}

/// The reassembly table. Feed fragments in capture order with their capture timestamps.
pub struct Reassembler {
    limits: ReassemblyLimits,
    entries: Vec<Entry>,
    expired: Vec<Incomplete>,
}

impl Reassembler {
    pub fn new(limits: ReassemblyLimits) -> Self {
        Reassembler {
            limits,
            entries: Vec::new(),
            expired: Vec::new(),
        }
    }

    /// Number of datagrams currently waiting for fragments.
    pub fn in_flight(&self) -> usize {
        self.entries.len()
    }

    /// Feeds one fragment: `offset` in bytes, `more` = the MF flag, `data` the fragment's payload.
    /// Datagrams that timed out or were evicted meanwhile are collected for
    /// [`Reassembler::take_expired`].
    pub fn feed(
        &mut self,
        now: Duration,
        index: usize,
        key: FragmentKey,
        offset: usize,
        more: bool,
        data: &[u8],
    ) -> FragmentOutcome {
        self.expire(now);
        let pos = match self.entries.iter().position(|e| e.key == key) {
            Some(pos) => pos,
            None => {
                if self.entries.len() >= self.limits.max_datagrams.max(1) {
                    let oldest = self.entries.remove(0);
                    self.expired
                        .push(oldest.incomplete(IncompleteReason::Evicted));
                }
                self.entries.push(Entry {
                    key,
                    first_index: index,
                    first_seen: now,
                    fragments: 0,
                    data: Vec::new(),
                    covered: vec![0; UNITS.div_ceil(64)],
                    received_bytes: 0,
                    total_len: None,
                    overlap_conflict: false,
                });
                self.entries.len() - 1
            }
        };
        let entry = &mut self.entries[pos];
        entry.fragments += 1;
        let end = offset + data.len();
        let misaligned = more && data.len() % 8 != 0;
        let second_end = !more && entry.total_len.is_some_and(|t| t != end);
        let past_end = entry.total_len.is_some_and(|t| end > t);
        let failure = if end > MAX_IPV4_PAYLOAD {
            Some(IncompleteReason::TooLarge)
        } else if misaligned || second_end || past_end {
            Some(IncompleteReason::Inconsistent)
        } else {
            None
        };
        if let Some(reason) = failure {
            let entry = self.entries.remove(pos);
            return FragmentOutcome::Failed(entry.incomplete(reason));
        }
        if !more {
            // Data already stored beyond the announced end contradicts this final fragment.
            let units = end.div_ceil(8);
            if (units..UNITS).any(|u| entry.unit_covered(u)) {
                let entry = self.entries.remove(pos);
                return FragmentOutcome::Failed(entry.incomplete(IncompleteReason::Inconsistent));
            }
            entry.total_len = Some(end);
        }
        if entry.data.len() < end {
            entry.data.resize(end, 0);
        }
        for (i, chunk) in data.chunks(8).enumerate() {
            let unit = offset / 8 + i;
            let at = unit * 8;
            if entry.unit_covered(unit) {
                if entry.data[at..at + chunk.len()] != *chunk {
                    entry.overlap_conflict = true;
                }
            } else {
                entry.data[at..at + chunk.len()].copy_from_slice(chunk);
                entry.cover(unit);
                entry.received_bytes += chunk.len();
            }
        }
        if entry.complete() {
            let entry = self.entries.remove(pos);
            let total = entry.total_len.unwrap_or(entry.data.len());
            let mut payload = entry.data;
            payload.truncate(total);
            FragmentOutcome::Complete(Reassembled {
                key: entry.key,
                first_index: entry.first_index,
                fragments: entry.fragments,
                payload,
                overlap_conflict: entry.overlap_conflict,
            })
        } else {
            FragmentOutcome::Pending
        }
    }

    /// Moves datagrams older than the timeout to the expired list.
    pub fn expire(&mut self, now: Duration) {
        let timeout = self.limits.timeout;
        let mut i = 0;
        while i < self.entries.len() {
            if now.saturating_sub(self.entries[i].first_seen) > timeout {
                let e = self.entries.remove(i);
                self.expired.push(e.incomplete(IncompleteReason::TimedOut));
            } else {
                i += 1;
            }
        }
    }

    /// Takes the datagrams given up on since the last call (timeouts and evictions).
    pub fn take_expired(&mut self) -> Vec<Incomplete> {
        std::mem::take(&mut self.expired)
    }

    /// Ends the capture: everything still in flight is reported as incomplete.
    pub fn finish(&mut self) -> Vec<Incomplete> {
        let mut out = self.take_expired();
        out.extend(
            self.entries
                .drain(..)
                .map(|e| e.incomplete(IncompleteReason::EndOfCapture)),
        );
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(id: u16) -> FragmentKey {
        FragmentKey {
            src: Ipv4Addr::new(192, 168, 0, 106),
            dst: Ipv4Addr::new(239, 255, 42, 99),
            protocol: 17,
            identification: id,
        }
    }

    fn payload(len: usize) -> Vec<u8> {
        (0..len).map(|i| (i * 7 % 251) as u8).collect()
    }

    fn split(data: &[u8], size: usize) -> Vec<(usize, bool, &[u8])> {
        let n = data.len().div_ceil(size);
        (0..n)
            .map(|i| {
                let end = ((i + 1) * size).min(data.len());
                (i * size, end < data.len(), &data[i * size..end])
            })
            .collect()
    }

    #[test]
    fn in_order_and_shuffled() {
        let data = payload(3061);
        let frags = split(&data, 1480);
        for order in [[0, 1, 2], [2, 0, 1], [1, 2, 0], [2, 1, 0]] {
            let mut r = Reassembler::new(ReassemblyLimits::default());
            let mut done = None;
            for (n, &i) in order.iter().enumerate() {
                let (off, more, d) = frags[i];
                match r.feed(Duration::ZERO, n, key(1), off, more, d) {
                    FragmentOutcome::Complete(c) => done = Some(c),
                    FragmentOutcome::Pending => assert!(n < 2),
                    FragmentOutcome::Failed(f) => panic!("{f:?}"),
                }
            }
            let done = done.expect("completed");
            assert_eq!(done.payload, data);
            assert_eq!(done.fragments, 3);
            assert!(!done.overlap_conflict);
            assert_eq!(r.in_flight(), 0);
        }
    }

    #[test]
    fn duplicates_and_overlaps() {
        let data = payload(2000);
        let mut r = Reassembler::new(ReassemblyLimits::default());
        assert_eq!(
            r.feed(Duration::ZERO, 0, key(2), 0, true, &data[..1000]),
            FragmentOutcome::Pending
        );
        // exact duplicate
        assert_eq!(
            r.feed(Duration::ZERO, 1, key(2), 0, true, &data[..1000]),
            FragmentOutcome::Pending
        );
        // overlapping with identical bytes, then the tail
        assert_eq!(
            r.feed(Duration::ZERO, 2, key(2), 800, true, &data[800..1600]),
            FragmentOutcome::Pending
        );
        let FragmentOutcome::Complete(c) =
            r.feed(Duration::ZERO, 3, key(2), 1600, false, &data[1600..])
        else {
            panic!("not complete")
        };
        assert_eq!(c.payload, data);
        assert!(!c.overlap_conflict);

        // overlap that disagrees: first data wins, flagged
        let mut bad = data[800..1600].to_vec();
        bad[0] ^= 0xff;
        r.feed(Duration::ZERO, 4, key(3), 0, true, &data[..1000]);
        r.feed(Duration::ZERO, 5, key(3), 800, true, &bad);
        let FragmentOutcome::Complete(c) =
            r.feed(Duration::ZERO, 6, key(3), 1600, false, &data[1600..])
        else {
            panic!("not complete")
        };
        assert_eq!(c.payload, data);
        assert!(c.overlap_conflict);
    }

    #[test]
    fn interleaved_datagrams_are_kept_apart() {
        let a = payload(3000);
        let b: Vec<u8> = payload(3000).iter().map(|x| x ^ 0x55).collect();
        let mut r = Reassembler::new(ReassemblyLimits::default());
        let fa = split(&a, 1480);
        let fb = split(&b, 1480);
        let mut got = Vec::new();
        for i in 0..fa.len() {
            for (k, f) in [(key(10), fa[i]), (key(11), fb[i])] {
                if let FragmentOutcome::Complete(c) = r.feed(Duration::ZERO, i, k, f.0, f.1, f.2) {
                    got.push(c);
                }
            }
        }
        assert_eq!(got.len(), 2);
        assert_eq!(got[0].payload, a);
        assert_eq!(got[1].payload, b);
    }

    #[test]
    fn timeout_eviction_and_end_are_reported() {
        let data = payload(3000);
        let limits = ReassemblyLimits {
            max_datagrams: 2,
            timeout: Duration::from_secs(1),
        };
        let mut r = Reassembler::new(limits);
        r.feed(Duration::ZERO, 0, key(1), 0, true, &data[..1480]);
        r.feed(Duration::from_millis(10), 1, key(2), 0, true, &data[..1480]);
        r.feed(Duration::from_millis(20), 2, key(3), 0, true, &data[..1480]);
        let expired = r.take_expired();
        assert_eq!(expired.len(), 1);
        assert_eq!(expired[0].key, key(1));
        assert_eq!(expired[0].reason, IncompleteReason::Evicted);
        assert_eq!(expired[0].received_bytes, 1480);
        r.expire(Duration::from_millis(1015));
        let expired = r.take_expired();
        assert_eq!(expired.len(), 1);
        assert_eq!(expired[0].key, key(2));
        assert_eq!(expired[0].reason, IncompleteReason::TimedOut);
        let rest = r.finish();
        assert_eq!(rest.len(), 1);
        assert_eq!(rest[0].key, key(3));
        assert_eq!(rest[0].reason, IncompleteReason::EndOfCapture);
        assert_eq!(r.in_flight(), 0);
    }

    #[test]
    fn hostile_fragments_fail_cleanly() {
        let mut r = Reassembler::new(ReassemblyLimits::default());
        let FragmentOutcome::Failed(f) = r.feed(Duration::ZERO, 0, key(1), 65_528, false, &[0; 16])
        else {
            panic!()
        };
        assert_eq!(f.reason, IncompleteReason::TooLarge);
        let FragmentOutcome::Failed(f) = r.feed(Duration::ZERO, 1, key(2), 0, true, &[0; 13])
        else {
            panic!()
        };
        assert_eq!(f.reason, IncompleteReason::Inconsistent);
        r.feed(Duration::ZERO, 2, key(3), 0, false, &[0; 16]);
        r.feed(Duration::ZERO, 3, key(4), 1480, false, &[0; 16]);
        let FragmentOutcome::Failed(f) = r.feed(Duration::ZERO, 4, key(4), 2000, true, &[0; 16])
        else {
            panic!()
        };
        assert_eq!(f.reason, IncompleteReason::Inconsistent);
        // A final fragment that ends before data already stored is refused.
        r.feed(Duration::ZERO, 5, key(5), 1480, true, &[0; 16]);
        let FragmentOutcome::Failed(f) = r.feed(Duration::ZERO, 6, key(5), 0, false, &[0; 16])
        else {
            panic!()
        };
        assert_eq!(f.reason, IncompleteReason::Inconsistent);
        assert_eq!(r.in_flight(), 0);
    }
}
