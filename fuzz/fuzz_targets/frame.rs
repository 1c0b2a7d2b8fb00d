//! Fuzz target: any bytes as a NatNet frame (and as any message) under every bitstream version.
//! Must never panic; an accepted frame of a known version must re-emit to the same bytes.
#![no_main]

use facebridge::wire::natnet::{FrameOfData, FrameRepr, Packet, Sections, Version, NEWEST_KNOWN};
use libfuzzer_sys::fuzz_target;

const VERSIONS: [(u8, u8); 12] =
    [(2, 5), (2, 6), (2, 7), (2, 9), (2, 10), (3, 0), (3, 1), (4, 0), (4, 1), (4, 2), (4, 3), (4, 9)];

fuzz_target!(|data: &[u8]| {
    for (major, minor) in VERSIONS {
        let v = Version::new(major, minor);
        let _ = Packet::parse(data, v);
        let _ = FrameOfData::peek_params(data, v);
        let _ = FrameOfData::parse_with(data, v, Sections::LABELED_MARKERS);
        let Ok(frame) = FrameOfData::parse(data, v) else { continue };
        // Walk every lazily decoded item.
        let mut n = frame.legacy_markers().len();
        n += frame.marker_sets().map(|m| m.markers.iter().count()).sum::<usize>();
        n += frame.rigid_bodies().map(|r| r.markers.ids.iter().count()).sum::<usize>();
        n += frame.skeletons().map(|s| s.bones.count()).sum::<usize>();
        n += frame.assets().map(|a| a.rigid_bodies.count() + a.markers.count()).sum::<usize>();
        n += frame.labeled_markers().count();
        n += frame.force_plates().chain(frame.devices()).map(|b| b.channels.count()).sum::<usize>();
        std::hint::black_box(n);
        let repr: FrameRepr = frame.to_repr();
        if v <= NEWEST_KNOWN && !repr.suffix.timestamp.is_some_and(f64::is_nan) {
            let mut out = vec![0u8; repr.buffer_len()];
            assert_eq!(repr.emit(&mut out), Ok(data.len()));
            assert_eq!(out, data, "accepted frame must re-emit byte for byte");
        }
    }
});
