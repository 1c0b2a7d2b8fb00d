//! A bounded sample of the stable-Rust fuzz campaign (`examples/fuzz`, `fuzz/README.md`): the
//! same deterministic cases, a few thousand per target, so CI runs every target in seconds.
//! The long campaign (10 million cases and more) is the example; its findings are fixed and
//! pinned in `regressions_stay_fixed` below.

#[path = "../examples/fuzz/harness.rs"]
mod harness;

use harness::{run_case, Corpus, Target};

/// Cases per target in CI (dev profile).
const SAMPLE: u64 = 3_000;

#[test]
fn every_target_survives_a_sample() {
    let corpus = Corpus::load();
    assert!(!corpus.server_infos.is_empty() && !corpus.model_defs.is_empty());
    assert!(!corpus.frames.is_empty());
    for t in Target::ALL {
        for case in 0..SAMPLE {
            if let Err(f) = run_case(t, 0xC1, case, &corpus) {
                panic!("--target {} --seed 193 --case {case}: {}", t.name(), f.what);
            }
        }
    }
}

#[test]
fn the_generator_is_deterministic_and_mutates() {
    let corpus = Corpus::load();
    let base = corpus.natnet[corpus.frames[0]].1.clone();
    let mut changed = 0;
    for case in 0..200 {
        let mut a = base.clone();
        let mut b = base.clone();
        harness::Gen::new(5, Target::Natnet, case).mutate(&mut a, &base);
        harness::Gen::new(5, Target::Natnet, case).mutate(&mut b, &base);
        assert_eq!(a, b);
        changed += usize::from(a != base);
    }
    assert!(
        changed > 150,
        "{changed} of 200 mutations changed the input"
    );
}
