//! The compact mesh mode (`mesh16`, docs/osc.md): what a receiver decodes from the description
//! and the `…/mesh16` chunks alone matches what the f32 `mesh` mode sends within the documented
//! bound, for 0 to 20,000 vertices and several datagram limits; clamping is counted; the
//! encoder and the sink allocate nothing per frame.

mod common;

use std::net::UdpSocket;
use std::sync::Arc;
use std::time::Duration;

use common::alloc;
use facebridge::io::osc::{AvatarLayout, OscMode, OscSink, OscSinkConfig};
use facebridge::pipeline::{Sink, SolvedFrame, SolvedLayout};
use facebridge::wire::osc::{
    Description, FrameData, FramePacker, OscError, PackerConfig, Quantizer, MESH16_MAX,
};
use glam::Vec3;
use rosc::{OscPacket, OscType};

/// Deterministic pseudo-random numbers in [-1, 1) (xorshift), so the cases are reproducible.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        ((self.0 >> 40) as f32 / (1u64 << 23) as f32) - 1.0
    }
    fn vec(&mut self, scale: f32) -> Vec3 {
        Vec3::new(self.next(), self.next(), self.next()) * scale
    }
}

/// A face-sized rest mask (within ±0.12 m of the origin, 1.6 m up like a standing actor's
/// head) and vertices moved from it by up to `moved` metres.
fn face(n: usize, moved: f32, seed: u64) -> (Vec<Vec3>, Vec<Vec3>) {
    let mut r = Rng(seed | 1);
    let rest: Vec<Vec3> = (0..n)
        .map(|_| Vec3::new(0.0, 1.6, 0.0) + r.vec(0.12))
        .collect();
    let moved: Vec<Vec3> = rest.iter().map(|&p| p + r.vec(moved)).collect();
    (rest, moved)
}

fn frame<'a>(points: &'a [Vec3], vertices: &'a [Vec3]) -> FrameData<'a> {
    FrameData {
        frame: 77,
        head_valid: true,
        ..FrameData::blank(points, vertices)
    }
}

/// Every message of `datagrams` as (address, arguments), each datagram checked to be a bundle
/// rosc decodes and re-encodes to the same bytes, and to be within `max` bytes.
fn decode_all(datagrams: &[Vec<u8>], max: usize) -> Vec<(String, Vec<OscType>)> {
    let mut out = Vec::new();
    for d in datagrams {
        assert!(d.len() <= max, "{} > {max}", d.len());
        let (rest, packet) = rosc::decoder::decode_udp(d).expect("valid OSC");
        assert!(rest.is_empty());
        assert_eq!(rosc::encoder::encode(&packet).unwrap(), *d);
        let OscPacket::Bundle(b) = packet else {
            panic!("not a bundle")
        };
        for p in b.content {
            let OscPacket::Message(m) = p else {
                panic!("nested bundle")
            };
            out.push((m.addr, m.args));
        }
    }
    out
}

fn int(a: &OscType) -> i32 {
    match a {
        OscType::Int(v) => *v,
        other => panic!("expected int, got {other:?}"),
    }
}

fn blob(a: &OscType) -> &[u8] {
    match a {
        OscType::Blob(b) => b,
        other => panic!("expected blob, got {other:?}"),
    }
}

/// What a receiver knows after one description: the mask, the step and the rest positions.
struct Learned {
    mask: Vec<u32>,
    quantizer: Quantizer,
}

/// Rebuilds the mesh16 description the way a receiver would, checking its chunk bookkeeping.
fn learn(msgs: &[(String, Vec<OscType>)]) -> Learned {
    let mut mask = Vec::new();
    let mut rest = Vec::new();
    let mut step = None;
    let (mut mask_chunks, mut rest_chunks, mut ended) = (0, 0, false);
    for (addr, args) in msgs {
        match addr.as_str() {
            "/facebridge/desc/mesh16" => {
                let OscType::Float(s) = args[1] else { panic!() };
                step = Some((int(&args[0]), s));
            }
            "/facebridge/desc/mask" => {
                assert_eq!(int(&args[0]) as usize, mask.len());
                let b = blob(&args[2]);
                assert_eq!(b.len(), 4 * int(&args[1]) as usize);
                mask.extend(
                    b.chunks_exact(4)
                        .map(|c| u32::from_le_bytes(c.try_into().unwrap())),
                );
                mask_chunks += 1;
            }
            "/facebridge/desc/rest" => {
                assert_eq!(int(&args[0]) as usize, rest.len());
                let b = blob(&args[2]);
                assert_eq!(b.len(), 12 * int(&args[1]) as usize);
                let f: Vec<f32> = b
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                    .collect();
                rest.extend(f.chunks_exact(3).map(|c| Vec3::new(c[0], c[1], c[2])));
                rest_chunks += 1;
            }
            "/facebridge/desc/end" => {
                assert_eq!(int(&args[0]) as usize, mask.len());
                assert_eq!(int(&args[1]), mask_chunks);
                assert_eq!(int(&args[2]), rest_chunks);
                ended = true;
            }
            _ => {}
        }
    }
    assert!(ended, "no P/desc/end");
    let (count, step) = step.expect("P/desc/mesh16");
    assert_eq!(count as usize, mask.len());
    assert_eq!(rest.len(), mask.len());
    Learned {
        mask,
        quantizer: Quantizer::new(rest, step).expect("a usable step"),
    }
}

/// Decodes one mesh16 frame from its messages with what the description taught; returns the
/// positions and the saturation count of `P/mesh16/end`.
fn decode_frame(msgs: &[(String, Vec<OscType>)], learned: &Learned) -> (Vec<Vec3>, i32) {
    let q = &learned.quantizer;
    let mut out = vec![Vec3::NAN; q.rest().len()];
    let mut covered = vec![false; q.rest().len()];
    let mut chunks = 0;
    for (addr, args) in msgs {
        match addr.as_str() {
            "/facebridge/frame" => assert_eq!(int(&args[12]) as usize, out.len()),
            "/facebridge/mesh16" => {
                assert_eq!(int(&args[0]), 77);
                let (off, n) = (int(&args[1]) as usize, int(&args[2]) as usize);
                let b = blob(&args[3]);
                assert_eq!(b.len(), 6 * n, "blob is 6 bytes a vertex");
                assert_eq!(q.decode_chunk(off, n, b, &mut out), Some(n));
                for c in &mut covered[off..off + n] {
                    assert!(!*c, "vertex sent twice");
                    *c = true;
                }
                chunks += 1;
            }
            "/facebridge/mesh16/end" => {
                assert_eq!(int(&args[0]), 77);
                assert_eq!(int(&args[1]) as usize, out.len());
                assert_eq!(int(&args[2]), chunks);
                assert!(covered.iter().all(|&c| c), "chunks cover every vertex");
                return (out, int(&args[3]));
            }
            "/facebridge/mesh" | "/facebridge/mesh/end" => panic!("f32 mesh in mesh16 mode"),
            _ => {}
        }
    }
    panic!("no P/mesh16/end")
}

/// The f32 mode's positions, as a receiver of `mesh` reads them.
fn decode_f32(msgs: &[(String, Vec<OscType>)]) -> Vec<Vec3> {
    let mut out = Vec::new();
    for (addr, args) in msgs {
        if addr == "/facebridge/mesh" {
            assert_eq!(int(&args[1]) as usize, out.len());
            let f: Vec<f32> = blob(&args[3])
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                .collect();
            out.extend(f.chunks_exact(3).map(|c| Vec3::new(c[0], c[1], c[2])));
        }
    }
    out
}

fn packer(mode: OscMode, max: usize, rest: &[Vec3], names: &[&str]) -> FramePacker {
    let cfg = PackerConfig {
        mode,
        max_datagram: max,
        ..PackerConfig::default()
    };
    let mut p = FramePacker::new(cfg, names).unwrap();
    p.set_rest(rest, None).unwrap();
    p
}

fn datagrams(p: &mut FramePacker, f: &FrameData<'_>) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    p.pack_frame(f, &mut |d| out.push(d.to_vec())).unwrap();
    out
}

#[test]
fn mesh16_decodes_to_the_f32_mode_within_the_bound() {
    let names = ["a", "b", "c"];
    let points = [Vec3::X, Vec3::Y, Vec3::Z];
    for (n, max) in [
        (0usize, 1472usize),
        (1, 1472),
        (2, 1472),
        (233, 1472),
        (234, 1472),
        (235, 1472),
        (469, 576),
        (1_000, 9000),
        (9_409, 1472),
        (20_000, 1472),
        (20_000, 65_507),
    ] {
        // Expressions move vertices by up to 3 cm, well inside the auto range.
        let (rest, moved) = face(n, 0.03, n as u64 + max as u64);
        let mask: Vec<u32> = (0..n as u32).map(|i| 3 * i + 2).collect();
        let f = frame(&points, &moved);

        let mut p32 = packer(OscMode::Mesh, max, &rest, &names);
        let d32 = datagrams(&mut p32, &f);
        let truth = decode_f32(&decode_all(&d32, max));
        assert_eq!(truth, moved, "the f32 mode is exact");

        let mut p16 = packer(OscMode::Mesh16, max, &rest, &names);
        let mut desc = Vec::new();
        p16.pack_description(
            &Description {
                vertex_count: 3 * n as u32 + 3,
                mask: &mask,
            },
            &mut |d| desc.push(d.to_vec()),
        )
        .unwrap();
        let learned = learn(&decode_all(&desc, max));
        assert_eq!(learned.mask, mask);
        assert_eq!(learned.quantizer.rest(), &rest[..]);
        let d16 = datagrams(&mut p16, &f);
        let (got, saturated) = decode_frame(&decode_all(&d16, max), &learned);
        assert_eq!(saturated, 0);
        assert_eq!(p16.last_saturated(), 0);
        let q = &learned.quantizer;
        let mut worst = 0.0f32;
        for ((g, t), r) in got.iter().zip(&truth).zip(&rest) {
            for k in 0..3 {
                let err = (g[k] - t[k]).abs();
                let bound = q.error_bound(t[k], r[k]);
                assert!(err <= bound, "n={n}: error {err} > bound {bound}");
                worst = worst.max(err / q.step());
            }
        }
        assert!(worst <= 0.5 + 1e-2, "worst error {worst} steps");
        // Half the bytes, so at most a bit more than half the datagrams.
        if n >= 9_409 && max == 1472 {
            let (b32, b16): (usize, usize) = (
                d32.iter().map(Vec::len).sum(),
                d16.iter().map(Vec::len).sum(),
            );
            assert!(b16 * 100 < b32 * 52, "{b16} vs {b32} bytes");
            assert!(
                d16.len() * 100 < d32.len() * 53,
                "{} vs {}",
                d16.len(),
                d32.len()
            );
        }
        // Every full chunk's datagram has the same length (what makes GSO runs long).
        if d16.len() > 3 {
            let full = p16.full_chunk_datagram();
            assert!(d16[1..d16.len() - 1].iter().all(|d| d.len() == full));
        }
    }
}

#[test]
fn an_ict_sized_frame_is_41_datagrams_with_a_micrometre_step() {
    let (rest, moved) = face(9_409, 0.03, 7);
    let mut p = packer(OscMode::Mesh16, 1472, &rest, &[]);
    let d = datagrams(&mut p, &frame(&[], &moved));
    assert_eq!(p.max_chunk_vertices(), 234);
    assert_eq!(p.full_chunk_datagram(), 1468);
    assert_eq!(
        d.len(),
        41,
        "vs 81 in f32 mesh mode for this frame without points"
    );
    // Half the mask's largest extent (0.24 m) over 32767 steps.
    let step = p.quantizer().unwrap().step();
    assert!((3.0e-6..4.0e-6).contains(&step), "{step}");
}

#[test]
fn clamped_and_non_finite_coordinates_are_counted() {
    let rest = vec![Vec3::ZERO, Vec3::ONE, Vec3::splat(0.5)];
    let mut p = FramePacker::new(
        PackerConfig {
            mode: OscMode::Mesh16,
            ..PackerConfig::default()
        },
        &[],
    )
    .unwrap();
    p.set_rest(&rest, Some(1e-3)).unwrap();
    // x: 100 steps beyond the range; y: NaN; z: exactly the largest offset.
    let far = 1e-3 * (f32::from(MESH16_MAX) + 100.0);
    let moved = [
        Vec3::new(far, 0.0, 0.0),
        Vec3::new(1.0, f32::NAN, 1.0),
        Vec3::new(0.5, 0.5, 0.5 + 1e-3 * f32::from(MESH16_MAX)),
    ];
    let d = datagrams(&mut p, &frame(&[], &moved));
    let msgs = decode_all(&d, 1472);
    let mut desc = Vec::new();
    p.pack_description(
        &Description {
            vertex_count: 3,
            mask: &[0, 1, 2],
        },
        &mut |d| desc.push(d.to_vec()),
    )
    .unwrap();
    let learned = learn(&decode_all(&desc, 1472));
    let (got, saturated) = decode_frame(&msgs, &learned);
    assert_eq!((saturated, p.last_saturated()), (2, 2));
    assert!(
        (got[0].x - 1e-3 * f32::from(MESH16_MAX)).abs() < 1e-5,
        "clamped"
    );
    assert_eq!(got[1].y, 1.0, "non-finite: sent as rest");
    assert!(
        (got[2].z - moved[2].z).abs() < 1e-5,
        "the largest offset is not clamped"
    );
    assert!(p.set_rest(&rest, Some(0.0)).is_err());
    assert!(p.set_rest(&rest, Some(f32::NAN)).is_err());
}

#[test]
fn a_frame_that_does_not_fit_the_rest_mesh_is_an_error() {
    let (rest, moved) = face(10, 0.01, 3);
    let mut p = packer(OscMode::Mesh16, 1472, &rest, &[]);
    assert_eq!(
        p.pack_frame(&frame(&[], &moved[..9]), &mut |_| {}),
        Err(OscError::RestMismatch {
            rest: 10,
            vertices: 9
        })
    );
    let mut bare = FramePacker::new(
        PackerConfig {
            mode: OscMode::Mesh16,
            ..PackerConfig::default()
        },
        &[],
    )
    .unwrap();
    assert!(bare.pack_frame(&frame(&[], &moved), &mut |_| {}).is_err());
    let layout = Arc::new(AvatarLayout {
        feature_points: vec![],
        vertex_count: 20,
        mask: (0..10).collect(),
        rest: rest[..5].to_vec(),
        ..Default::default()
    });
    let dest = "127.0.0.1:9".parse().unwrap();
    let e = OscSink::new(OscSinkConfig::new(dest, OscMode::Mesh16), layout)
        .err()
        .expect("5 rest positions for 10 mask vertices");
    assert!(e.to_string().contains("got 5 for 10"), "{e}");
    // Malformed chunks do not decode (and do not panic).
    let q = Quantizer::new(rest, 1e-3).unwrap();
    let mut out = vec![Vec3::ZERO; 10];
    assert_eq!(
        q.decode_chunk(8, 4, &[0; 24], &mut out),
        None,
        "past the rest mesh"
    );
    assert_eq!(q.decode_chunk(0, 4, &[0; 23], &mut out), None, "short blob");
    assert_eq!(q.decode_chunk(usize::MAX, 2, &[0; 12], &mut out), None);
}

#[test]
fn packing_and_sending_mesh16_allocates_nothing_per_frame() {
    let (rest, moved) = face(9_409, 0.03, 11);
    let names: Vec<String> = (0..33).map(|i| format!("fp{i}")).collect();
    let points = vec![Vec3::ONE; 33];
    let refs: Vec<&str> = names.iter().map(String::as_str).collect();
    let mut p = packer(OscMode::Mesh16, 1472, &rest, &refs);
    let f = frame(&points, &moved);
    let mut n = 0usize;
    p.pack_frame_batches(&f, &mut |d| n += d.len()).unwrap();
    let (r, allocs) = alloc::on_this_thread(|| {
        for _ in 0..50 {
            p.pack_frame_batches(&f, &mut |d| n += d.len()).unwrap();
        }
    });
    assert_eq!((r, allocs), ((), 0), "packer allocations");
    assert_eq!(n, 51 * 41);

    // The sink over UDP (GSO path), description repeats included.
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let layout = Arc::new(AvatarLayout {
        feature_points: names.clone(),
        vertex_count: 30_000,
        mask: (0..9_409).collect(),
        rest: rest.clone(),
        ..Default::default()
    });
    let mut cfg = OscSinkConfig::new(rx.local_addr().unwrap(), OscMode::Mesh16);
    cfg.description_interval = Duration::from_nanos(1);
    let mut sink = OscSink::new(cfg, layout).unwrap();
    let counters = sink.counters();
    let mut solved = SolvedFrame::new(SolvedLayout {
        points: 33,
        vertices: 9_409,
    });
    solved.vertices.copy_from_slice(&moved);
    solved.sent_ns = 1;
    sink.emit(&solved).unwrap();
    let drain = std::thread::spawn(move || {
        let mut buf = [0u8; 2048];
        let mut got = 0u64;
        while rx.recv(&mut buf).is_ok() {
            got += 1;
        }
        got
    });
    let ((), allocs) = alloc::on_this_thread(|| {
        for i in 0..20u64 {
            solved.frame = i as u32;
            solved.sent_ns = 10 + i;
            // Frames may be dropped by a full buffer; that is counted, not an allocation.
            let _ = sink.emit(&solved);
        }
    });
    assert_eq!(allocs, 0, "sink allocations: {:?}", counters.snapshot());
    let got = drain.join().unwrap();
    let s = counters.snapshot();
    assert_eq!(s.frames, 21);
    assert_eq!(s.descriptions, 21);
    assert_eq!(s.saturated, 0);
    assert!(got > 0 && s.datagrams >= got, "{got} received, {s:?}");
}

/// The bridge's `mesh16` destination (its layout carries the avatar's LBS offsets, as
/// `bridge::run` builds it) sends only the ICT mask vertices that move — those with a non-zero
/// weight — and blends their offsets from the frame's feature points without reading the
/// frame's vertices: decoded through the description alone, they match what the f32 `mesh`
/// mode sends (the LBS output) within the documented bound, every vertex left out stays exactly
/// at rest in that output, and a frame allocates nothing. With the jaw (ICT's default), the lower
/// teeth, gums and tongue are among the vertices sent, turned as the LBS turns them.
#[test]
fn the_bridges_mesh16_sends_only_the_moving_vertices_blended_from_the_points() {
    use facebridge::bridge::solver::{avatar_deformer, SolverOptions};
    use facebridge::rig::Rig;
    let avatar =
        Rig::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/rigs/ict.toml"))
            .unwrap();
    let order: Vec<usize> = (0..avatar.feature_points.len()).collect();
    let o = SolverOptions::default();
    let deformer = avatar_deformer(&avatar, &order, o.cluster, o.followers).unwrap();
    let (lbs, jaw) = (
        deformer.lbs,
        deformer.jaw.expect("ICT's jaw follows by default"),
    );
    let neutral = lbs.neutral();
    let mask = lbs.mask().to_vec();
    let moving = lbs.moving();
    let fp_neutral: Vec<Vec3> = avatar.feature_points.iter().map(|f| f.position).collect();
    let layout = Arc::new(AvatarLayout {
        feature_points: avatar
            .feature_points
            .iter()
            .map(|f| f.name.clone())
            .collect(),
        vertex_count: neutral.len() as u32,
        mask: mask.clone(),
        rest: mask.iter().map(|&i| neutral[i as usize]).collect(),
        fp_neutral: fp_neutral.clone(),
        offsets: Some(Arc::new(lbs.offsets(&moving))),
        jaw: Some(jaw.clone()),
        lbs: None,
    });
    // An expression: every feature point moved by up to 1 cm, the chin down and back by 3 cm
    // (the jaw opens); the jaw's cage completes the displacements.
    let mut r = Rng(99);
    let mut displacements: Vec<Vec3> = fp_neutral.iter().map(|_| r.vec(0.01)).collect();
    let chin = avatar.fp_index("Chin").unwrap();
    displacements[chin] = Vec3::new(0.0, -0.03, -0.02);
    displacements.resize(jaw.fp_count(), Vec3::ZERO);
    assert!(jaw.drive_into(&mut displacements).unwrap() > 0.2);
    let mut solved = SolvedFrame::new(SolvedLayout {
        points: fp_neutral.len(),
        vertices: mask.len(),
    });
    for ((p, n), d) in solved
        .points
        .iter_mut()
        .zip(&fp_neutral)
        .zip(&displacements)
    {
        *p = *n + *d;
    }
    let mut truth = vec![Vec3::ZERO; mask.len()];
    lbs.deform_mask_into(&displacements, &mut truth).unwrap();
    let teeth = mask.binary_search(&20300).unwrap();
    assert!(
        truth[teeth].distance(neutral[20300]) > 0.02,
        "a lower tooth turns"
    );
    // The sink must not read the frame's vertices.
    solved.vertices.fill(Vec3::NAN);
    solved.frame = 77;
    solved.sent_ns = 1;

    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    // A description and a frame are ~160 datagrams (~190 kB of payload), more than a default
    // loopback socket buffer holds: ask for more (the kernel caps it at `rmem_max`), send the
    // description with every frame and emit until one arrives whole.
    let _ = socket2::SockRef::from(&rx).set_recv_buffer_size(4 << 20);
    let mut cfg = OscSinkConfig::new(rx.local_addr().unwrap(), OscMode::Mesh16);
    cfg.description_interval = Duration::from_nanos(1);
    let mut sink = OscSink::new(cfg, layout).unwrap();
    let counters = sink.counters();
    let mut buf = vec![0u8; 2048];
    let mut datagrams = Vec::new();
    for attempt in 0..50u64 {
        let before = counters.snapshot();
        solved.sent_ns = 1 + attempt;
        sink.emit(&solved).unwrap();
        datagrams.clear();
        while let Ok(n) = rx.recv(&mut buf) {
            datagrams.push(buf[..n].to_vec());
        }
        let after = counters.snapshot();
        let sent = after.datagrams - before.datagrams;
        if after.would_block == before.would_block && datagrams.len() as u64 == sent {
            break;
        }
    }
    let msgs = decode_all(&datagrams, 1472);
    let learned = learn(&msgs);
    let moving_ids: Vec<u32> = moving.iter().map(|&j| mask[j as usize]).collect();
    assert_eq!(
        learned.mask, moving_ids,
        "P/desc/mask lists the moving vertices"
    );
    assert!(
        moving.len() < mask.len(),
        "ICT has mask vertices without weight"
    );
    let (got, saturated) = decode_frame(&msgs, &learned);
    assert_eq!(saturated, 0);
    assert_eq!(got.len(), moving.len());
    let q = &learned.quantizer;
    for (g, &j) in got.iter().zip(&moving) {
        let (t, rest) = (truth[j as usize], neutral[mask[j as usize] as usize]);
        for k in 0..3 {
            let err = (g[k] - t[k]).abs();
            assert!(err <= q.error_bound(t[k], rest[k]), "vertex {j}: {err}");
        }
    }
    let mut sent = vec![false; mask.len()];
    for &j in &moving {
        sent[j as usize] = true;
    }
    for (j, _) in sent.iter().enumerate().filter(|(_, &s)| !s) {
        assert_eq!(
            truth[j], neutral[mask[j] as usize],
            "vertex {j} never moves"
        );
    }
    assert!(learned.mask.contains(&20300), "the lower teeth are sent");
    // ICT: 41 datagrams a frame with every mask vertex, fewer with the moving ones, 17 more for
    // the jaw's 3894 vertices, 9 for the mouth socket's 2046, 3 for the upper lashes' 684 and 3
    // for the eye sockets' 582 (6 bytes each).
    let first = datagrams
        .iter()
        .position(|d| {
            decode_all(std::slice::from_ref(d), 1472)
                .iter()
                .any(|(a, _)| a == "/facebridge/frame")
        })
        .unwrap();
    let frame_datagrams = datagrams.len() - first;
    assert!(
        frame_datagrams <= 39 + 17 + 9 + 3 + 3,
        "{frame_datagrams} datagrams"
    );

    let ((), allocs) = alloc::on_this_thread(|| {
        for i in 0..10u32 {
            solved.frame = 100 + i;
            solved.sent_ns = 2 + u64::from(i);
            let _ = sink.emit(&solved);
        }
    });
    assert_eq!(allocs, 0, "sink allocations");
    assert_eq!(counters.snapshot().saturated, 0);
}
