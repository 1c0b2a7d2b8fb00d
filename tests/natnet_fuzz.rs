//! Proptest fuzzing that runs in CI in a few seconds: random datagrams and mutated / truncated
//! real captures, decoded with every supported version. Nothing may panic; every error must
//! point inside the datagram; and whatever a frame or model-definition parse accepts must
//! re-emit to the very same bytes (so a successful parse never silently dropped anything).

// The properties, the version list and the error-offset rule are the stable fuzz campaign's
// (examples/fuzz).
#[path = "../examples/fuzz/harness.rs"]
mod harness;

use facebridge::wire::natnet::*;
use harness::{offsets_in_range, VERSIONS};
use proptest::prelude::*;

fn captures() -> Vec<Vec<u8>> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/natnet");
    let mut paths: Vec<_> = std::fs::read_dir(dir)
        .expect("data dir")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "bin"))
        .collect();
    paths.sort();
    paths
        .iter()
        .map(|p| std::fs::read(p).expect("read"))
        .collect()
}

/// The stable campaign's NatNet properties (round trip, error offsets, counted iteration, the
/// partial decoders) on one input.
fn exercise(bytes: &[u8]) -> Result<(), TestCaseError> {
    harness::natnet_packet(bytes).map_err(|f| TestCaseError::fail(f.what))
}

#[derive(Debug, Clone)]
enum Mutation {
    Flip {
        at: usize,
        bit: u8,
    },
    Set {
        at: usize,
        value: u8,
    },
    /// Overwrite an aligned i32 with an extreme value (counts, sizes).
    Word {
        at: usize,
        value: i32,
    },
    Truncate {
        len: usize,
    },
    Extend {
        extra: Vec<u8>,
    },
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), 0u8..8).prop_map(|(at, bit)| Mutation::Flip { at, bit }),
        (any::<usize>(), any::<u8>()).prop_map(|(at, value)| Mutation::Set { at, value }),
        (
            any::<usize>(),
            prop::sample::select(vec![0, -1, 1, i32::MAX, i32::MIN, 65_535, 3])
        )
            .prop_map(|(at, value)| Mutation::Word { at, value }),
        any::<usize>().prop_map(|len| Mutation::Truncate { len }),
        prop::collection::vec(any::<u8>(), 1..8).prop_map(|extra| Mutation::Extend { extra }),
    ]
}

/// Applies mutations; if `fix_len`, rewrites `nDataBytes` so the header check passes and the
/// decoder proper is exercised.
fn mutate(mut b: Vec<u8>, ms: &[Mutation], fix_len: bool) -> Vec<u8> {
    for m in ms {
        let n = b.len().max(1);
        match m {
            Mutation::Flip { at, bit } => {
                if let Some(x) = b.get_mut(at % n) {
                    *x ^= 1 << bit;
                }
            }
            Mutation::Set { at, value } => {
                if let Some(x) = b.get_mut(at % n) {
                    *x = *value;
                }
            }
            Mutation::Word { at, value } => {
                let at = at % n;
                if let Some(w) = b.get_mut(at..at + 4) {
                    w.copy_from_slice(&value.to_le_bytes());
                }
            }
            Mutation::Truncate { len } => b.truncate(len % n),
            Mutation::Extend { extra } => b.extend_from_slice(extra),
        }
    }
    if fix_len && b.len() >= 4 {
        let n = u16::try_from(b.len() - 4).unwrap_or(u16::MAX);
        b[2..4].copy_from_slice(&n.to_le_bytes());
    }
    b
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        exercise(&bytes)?;
    }

    #[test]
    fn random_payload_with_valid_header_never_panics(id in prop::sample::select(vec![0u16, 1, 2, 3, 5, 7, 8, 12, 13, 14, 100]),
                                                     payload in prop::collection::vec(any::<u8>(), 0..400)) {
        let mut b = Vec::with_capacity(payload.len() + 4);
        b.extend_from_slice(&id.to_le_bytes());
        b.extend_from_slice(&(payload.len() as u16).to_le_bytes());
        b.extend_from_slice(&payload);
        exercise(&b)?;
    }

    #[test]
    fn mutated_captures_never_panic(which in any::<usize>(), ms in prop::collection::vec(mutation(), 1..4), fix_len in any::<bool>()) {
        let caps = captures();
        let b = mutate(caps[which % caps.len()].clone(), &ms, fix_len);
        exercise(&b)?;
    }
}

#[test]
fn every_truncation_of_every_capture_is_a_typed_error() {
    for cap in captures() {
        for len in 0..cap.len() {
            let mut b = cap[..len].to_vec();
            // With the header fixed up too, so the body decoder sees the short payload.
            for fix in [false, true] {
                if fix && len >= 4 {
                    let n = (len - 4) as u16;
                    b[2..4].copy_from_slice(&n.to_le_bytes());
                }
                for v in VERSIONS {
                    if let Err(e) = Packet::parse(&b, v) {
                        assert!(offsets_in_range(&e, b.len()), "{e:?}");
                    }
                }
            }
        }
    }
}
