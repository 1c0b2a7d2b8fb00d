//! Proof of the hot-path contract: parsing a frame (and walking every section of the view),
//! parsing any other message, and emitting a frame into a preallocated buffer perform **no heap
//! allocation**. A counting global allocator counts allocations made by the current thread.

mod common;

use facebridge::wire::natnet::*;

use common::alloc;

fn captures() -> Vec<(Version, Vec<u8>)> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/natnet");
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).expect("data dir") {
        let p = e.expect("entry").path();
        let name = p
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or_default()
            .to_string();
        if !name.ends_with(".bin") {
            continue;
        }
        let v = name
            .split("natnet-")
            .nth(1)
            .and_then(|s| s.split('-').next())
            .expect("version");
        out.push((
            v.parse().expect("version"),
            std::fs::read(&p).expect("read"),
        ));
    }
    out
}

/// Touches every value of a frame view so that lazily decoded items are decoded too.
fn walk_frame(f: &FrameView<'_>) -> f64 {
    let mut acc = f64::from(f.frame_number());
    for m in f.marker_sets() {
        acc += m.name.len() as f64 + m.markers.iter().map(|p| f64::from(p[0])).sum::<f64>();
    }
    acc += f
        .legacy_markers()
        .iter()
        .map(|p| f64::from(p[1]))
        .sum::<f64>();
    let rb = |r: RigidBodyView<'_>| {
        f64::from(r.id)
            + f64::from(r.position[2])
            + f64::from(r.orientation[3])
            + r.markers.ids.iter().map(f64::from).sum::<f64>()
    };
    acc += f.rigid_bodies().map(rb).sum::<f64>();
    for s in f.skeletons() {
        acc += s.bones.map(rb).sum::<f64>();
    }
    for a in f.assets() {
        acc += a.rigid_bodies.map(|r| f64::from(r.id)).sum::<f64>()
            + a.markers.map(|m| f64::from(m.size)).sum::<f64>();
    }
    acc += f
        .labeled_markers()
        .map(|m| f64::from(m.model_id()) + f64::from(m.position[0]))
        .sum::<f64>();
    for b in f.force_plates().chain(f.devices()) {
        acc += b
            .channels
            .map(|c| c.iter().map(f64::from).sum::<f64>())
            .sum::<f64>();
    }
    acc + f.suffix().timestamp.unwrap_or(0.0)
}

fn walk_modeldef(m: &ModelDefView<'_>) -> usize {
    let mut n = 0;
    for d in m.descriptions() {
        n += match d {
            DescriptionView::MarkerSet(s) => s.marker_names.map(<[u8]>::len).sum::<usize>(),
            DescriptionView::RigidBody(r) => r.marker_positions.len() + r.marker_names.count(),
            DescriptionView::Skeleton(s) => s.bones.map(|b| b.name.len()).sum::<usize>(),
            DescriptionView::Camera(c) => c.name.len(),
            _ => 1,
        };
    }
    n
}

#[test]
fn parsing_and_emitting_frames_does_not_allocate() {
    let caps = captures();
    assert!(caps.len() >= 39);
    // The counter is live: the owned form does allocate.
    let (v, frame) = caps
        .iter()
        .find(|(v, b)| FrameRepr::parse(b, *v).is_ok())
        .expect("a frame capture");
    let ((), live) =
        alloc::on_this_thread(|| drop(std::hint::black_box(FrameRepr::parse(frame, *v))));
    assert!(live > 0);
    let frames: Vec<FrameRepr> = caps
        .iter()
        .filter_map(|(v, b)| FrameRepr::parse(b, *v).ok())
        .collect();
    assert_eq!(frames.len(), 13);
    let mut out = vec![0u8; MAX_PACKET_SIZE];
    let mut sink = 0.0;
    let mut sizes = 0usize;
    let ((), n) = alloc::on_this_thread(|| {
        for (v, bytes) in &caps {
            match Packet::parse(bytes, *v).expect("every capture parses") {
                Packet::FrameOfData(f) => sink += walk_frame(&f),
                Packet::ModelDef(m) => sizes += walk_modeldef(&m),
                Packet::ServerInfo(s) => sizes += s.sender.name().len(),
                other => sizes += other.id().as_u16() as usize,
            }
            if let Ok(f) = FrameOfData::parse_with(bytes, *v, Sections::LABELED_MARKERS) {
                sink += walk_frame(&f);
            }
            // Errors are built without allocating too.
            let _ = FrameOfData::parse(&bytes[..bytes.len() / 2], *v);
        }
        for f in &frames {
            sizes += f.emit(&mut out).expect("fits");
        }
        sizes += emit_keep_alive(&mut out).expect("fits");
        sizes += EchoRequest {
            client_timestamp: 1,
        }
        .emit(&mut out)
        .expect("fits");
    });
    assert!(sink.is_finite() || sink.is_nan());
    assert!(sizes > 0);
    assert_eq!(n, 0, "the hot path allocated {n} times");
}
