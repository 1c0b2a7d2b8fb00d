//! Fuzz target: any bytes as a NatNet model definition under every bitstream version. Must
//! never panic; an accepted definition of a known version must re-emit to the same bytes.
#![no_main]

use facebridge::wire::natnet::{ModelDefView, Version, NEWEST_KNOWN};
use libfuzzer_sys::fuzz_target;

const VERSIONS: [(u8, u8); 12] =
    [(2, 5), (2, 6), (2, 7), (2, 9), (2, 10), (3, 0), (3, 1), (4, 0), (4, 1), (4, 2), (4, 3), (4, 9)];

fuzz_target!(|data: &[u8]| {
    for (major, minor) in VERSIONS {
        let v = Version::new(major, minor);
        let Ok(md) = ModelDefView::parse(data, v) else { continue };
        let repr = md.to_repr();
        if v <= NEWEST_KNOWN {
            let mut out = vec![0u8; repr.buffer_len()];
            assert_eq!(repr.emit(&mut out), Ok(data.len()));
            assert_eq!(out, data, "accepted model definition must re-emit byte for byte");
        }
    }
});
