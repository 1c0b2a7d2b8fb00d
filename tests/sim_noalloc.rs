//! The simulator's per-frame path — sampling the performance, filling the frame, encoding it —
//! must not allocate. A counting global allocator (this test binary only) proves it, for 2.x,
//! 3.0 and 4.x bitstreams, with head motion, noise and occlusions on, in both occlusion styles.

mod common;

use facebridge::sim::natnet::{OcclusionStyle, ServerConfig, ServerCore};
use facebridge::sim::performance::{MarkerSample, Performance, PerformanceConfig};
use facebridge::wire::natnet::{FrameOfData, Version, MAX_PACKET_SIZE};

use common::alloc;

#[test]
fn sampling_and_encoding_frames_allocate_nothing() {
    let perf = Performance::load_ict(PerformanceConfig {
        head_motion: true,
        noise_mm: 0.2,
        occlusion: 0.2,
        ..PerformanceConfig::default()
    })
    .unwrap();
    let mut buf = vec![0u8; MAX_PACKET_SIZE];
    for style in [OcclusionStyle::Omit, OcclusionStyle::Flag] {
        for v in [Version::new(2, 9), Version::new(3, 0), Version::new(4, 1)] {
            let config = ServerConfig {
                version: v,
                occlusion_style: style,
                ..ServerConfig::default()
            };
            let mut core = ServerCore::new(config, perf.clone()).unwrap();
            let mut samples = vec![MarkerSample::default(); perf.marker_count()];
            let mut standalone = perf.clone();
            let mut total = 0usize;
            let ((), allocs) = alloc::on_all_threads(|| {
                for frame in 0..500u64 {
                    core.prepare_frame(frame, frame, frame + 1);
                    total += core.emit_frame(frame + 2, &mut buf).unwrap();
                    standalone.sample_into(frame, &mut samples);
                }
            });
            assert_eq!(allocs, 0, "{v} {style:?}: the frame path allocated");
            // The work was real: the last frame decodes, with markers.
            let n = core.emit_frame(0, &mut buf).unwrap();
            let f = FrameOfData::parse(&buf[..n], v).unwrap();
            assert_eq!(f.frame_number(), 499);
            assert!(f.labeled_markers().count() > 0);
            assert!(total > 500 * 300);
        }
    }
}
