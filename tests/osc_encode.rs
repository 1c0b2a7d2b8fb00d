//! The OSC encoder against rosc's decoder and encoder: every message type decodes to the same
//! values and re-encodes to the same bytes; frames and descriptions reassemble; chunking
//! respects the maximum datagram for all mesh sizes.

use facebridge::wire::osc::{
    encode_message, Arg, Description, FrameData, FramePacker, OscMode, PackerConfig,
};
use glam::{Quat, Vec3};
use proptest::prelude::*;
use rosc::{OscBundle, OscMessage, OscPacket, OscTime, OscType};

fn f32s_le(blob: &[u8]) -> Vec<f32> {
    blob.chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect()
}

fn vec3s(blob: &[u8]) -> Vec<Vec3> {
    f32s_le(blob)
        .chunks_exact(3)
        .map(|c| Vec3::new(c[0], c[1], c[2]))
        .collect()
}

/// Decodes a datagram with rosc, checks rosc re-encodes it to the very same bytes, and returns
/// the bundle.
fn decode_bundle(datagram: &[u8]) -> OscBundle {
    let (rest, packet) = rosc::decoder::decode_udp(datagram).expect("rosc decodes our datagram");
    assert!(rest.is_empty());
    assert_eq!(
        rosc::encoder::encode(&packet).unwrap(),
        datagram,
        "rosc re-encodes to different bytes"
    );
    match packet {
        OscPacket::Bundle(b) => b,
        OscPacket::Message(m) => panic!("expected a bundle, got {m:?}"),
    }
}

fn messages(datagrams: &[Vec<u8>]) -> Vec<OscMessage> {
    datagrams
        .iter()
        .flat_map(|d| decode_bundle(d).content)
        .map(|p| match p {
            OscPacket::Message(m) => m,
            OscPacket::Bundle(_) => panic!("nested bundle"),
        })
        .collect()
}

#[test]
fn every_argument_type_matches_rosc_byte_for_byte() {
    let pts = [Vec3::new(1.0, -2.5, 3.25), Vec3::new(0.0, 1e-3, -7.0)];
    let idx = [0u32, 7, 26_718];
    let args = [
        Arg::Int(-42),
        Arg::Float(1.5),
        Arg::Long(-(1 << 40)),
        Arg::Double(std::f64::consts::PI),
        Arg::Time(0x0102_0304_0506_0708),
        Arg::Str("mouth_corner_L"),
        Arg::Str("abc"),
        Arg::Blob(&[1, 2, 3, 4, 5]),
        Arg::Vec3Blob(&pts),
        Arg::U32Blob(&idx),
    ];
    let mut le_pts = Vec::new();
    for p in pts {
        for c in [p.x, p.y, p.z] {
            le_pts.extend_from_slice(&c.to_le_bytes());
        }
    }
    let le_idx: Vec<u8> = idx.iter().flat_map(|i| i.to_le_bytes()).collect();
    let want = OscMessage {
        addr: "/facebridge/test".into(),
        args: vec![
            OscType::Int(-42),
            OscType::Float(1.5),
            OscType::Long(-(1 << 40)),
            OscType::Double(std::f64::consts::PI),
            OscType::Time(OscTime {
                seconds: 0x0102_0304,
                fractional: 0x0506_0708,
            }),
            OscType::String("mouth_corner_L".into()),
            OscType::String("abc".into()),
            OscType::Blob(vec![1, 2, 3, 4, 5]),
            OscType::Blob(le_pts),
            OscType::Blob(le_idx),
        ],
    };
    let mut buf = [0u8; 512];
    let n = encode_message(&mut buf, "/facebridge/test", &args).unwrap();
    assert_eq!(
        n,
        facebridge::wire::osc::message_len("/facebridge/test", &args)
    );
    let rosc_bytes = rosc::encoder::encode(&OscPacket::Message(want.clone())).unwrap();
    assert_eq!(&buf[..n], rosc_bytes.as_slice());
    let (_, got) = rosc::decoder::decode_udp(&buf[..n]).unwrap();
    assert_eq!(got, OscPacket::Message(want));
    // Every message with no arguments, and every prefix of the argument list, too.
    for k in 0..=args.len() {
        let n = encode_message(&mut buf, "/x", &args[..k]).unwrap();
        let (_, p) = rosc::decoder::decode_udp(&buf[..n]).unwrap();
        assert_eq!(rosc::encoder::encode(&p).unwrap(), &buf[..n]);
    }
}

/// Confidences the frames below carry (all 0.75: a point estimated for an occluded marker).
static CONFIDENCE: [f32; 64] = [0.75; 64];

fn frame_data<'a>(points: &'a [Vec3], vertices: &'a [Vec3]) -> FrameData<'a> {
    FrameData {
        frame: 1234,
        model_generation: 2,
        source_timestamp_s: 12.5,
        mid_exposure_ticks: 1_000_000,
        transmit_ticks: 1_000_500,
        tick_hz: 10_000_000,
        recv_ns: 5_000,
        parsed_ns: 6_000,
        solved_ns: 7_000,
        deformed_ns: 8_000,
        sent_ns: 9_000,
        sent_unix_ns: 1_700_000_000_000_000_000,
        head_valid: true,
        rotation: Quat::from_rotation_y(0.25),
        translation: Vec3::new(0.1, 1.6, -0.2),
        points,
        confidence: &CONFIDENCE[..points.len().min(CONFIDENCE.len())],
        vertices,
    }
}

fn pack(packer: &mut FramePacker, f: &FrameData<'_>) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    let n = packer.pack_frame(f, &mut |d| out.push(d.to_vec())).unwrap();
    assert_eq!(n as usize, out.len());
    out
}

/// What a renderer does: collect `/mesh` chunks by offset until `/mesh/end`.
fn reassemble_mesh(msgs: &[OscMessage], prefix: &str, frame: i32) -> Vec<Vec3> {
    let mut verts = Vec::new();
    let mut chunks = 0;
    let mut ended = false;
    for m in msgs {
        if m.addr == format!("{prefix}/mesh") {
            assert!(!ended);
            let (f, off, n) = (m.args[0].clone(), m.args[1].clone(), m.args[2].clone());
            assert_eq!(f, OscType::Int(frame));
            let (OscType::Int(off), OscType::Int(n)) = (off, n) else {
                panic!("{m:?}")
            };
            assert_eq!(
                off as usize,
                verts.len(),
                "chunks arrive in order without gaps"
            );
            let OscType::Blob(b) = &m.args[3] else {
                panic!("{m:?}")
            };
            let v = vec3s(b);
            assert_eq!(v.len(), n as usize);
            verts.extend(v);
            chunks += 1;
        } else if m.addr == format!("{prefix}/mesh/end") {
            assert_eq!(
                m.args,
                vec![
                    OscType::Int(frame),
                    OscType::Int(verts.len() as i32),
                    OscType::Int(chunks)
                ]
            );
            ended = true;
        }
    }
    assert!(ended, "no end-of-frame message");
    verts
}

#[test]
fn mesh_frame_decodes_and_reassembles() {
    let points: Vec<Vec3> = (0..33).map(|i| Vec3::new(i as f32, 0.5, -1.0)).collect();
    let vertices: Vec<Vec3> = (0..3000)
        .map(|i| Vec3::new(0.001 * i as f32, 1.0, 2.0))
        .collect();
    let names: Vec<String> = (0..33).map(|i| format!("fp{i}")).collect();
    let names: Vec<&str> = names.iter().map(String::as_str).collect();
    let mut packer = FramePacker::new(PackerConfig::default(), &names).unwrap();
    let f = frame_data(&points, &vertices);
    let dgrams = pack(&mut packer, &f);
    for d in &dgrams {
        assert!(d.len() <= 1472, "{}", d.len());
        assert_eq!(
            decode_bundle(d).timetag,
            OscTime {
                seconds: 0,
                fractional: 1
            }
        );
    }
    let msgs = messages(&dgrams);
    assert_eq!(msgs[0].addr, "/facebridge/frame");
    assert_eq!(
        msgs[0].args,
        vec![
            OscType::Int(1234),
            OscType::Int(2),
            OscType::Double(12.5),
            OscType::Long(1_000_000),
            OscType::Long(1_000_500),
            OscType::Long(10_000_000),
            OscType::Long(5_000),
            OscType::Long(6_000),
            OscType::Long(7_000),
            OscType::Long(8_000),
            OscType::Long(9_000),
            OscType::Long(1_700_000_000_000_000_000),
            OscType::Int(3000),
        ]
    );
    let q = f.rotation;
    assert_eq!(msgs[1].addr, "/facebridge/head");
    assert_eq!(
        msgs[1].args,
        vec![
            OscType::Int(1234),
            OscType::Int(1),
            OscType::Float(0.1),
            OscType::Float(1.6),
            OscType::Float(-0.2),
            OscType::Float(q.x),
            OscType::Float(q.y),
            OscType::Float(q.z),
            OscType::Float(q.w),
        ]
    );
    assert_eq!(msgs[2].addr, "/facebridge/points");
    assert_eq!(msgs[2].args[..2], [OscType::Int(1234), OscType::Int(33)]);
    let OscType::Blob(b) = &msgs[2].args[2] else {
        panic!()
    };
    assert_eq!(vec3s(b), points);
    // The confidence message (added after the original schema: a new address, so receivers
    // that do not know it ignore it).
    assert_eq!(msgs[3].addr, "/facebridge/confidence");
    assert_eq!(msgs[3].args[..2], [OscType::Int(1234), OscType::Int(33)]);
    let OscType::Blob(b) = &msgs[3].args[2] else {
        panic!()
    };
    let conf: Vec<f32> = b
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect();
    assert_eq!(conf, vec![0.75; 33]);
    assert_eq!(reassemble_mesh(&msgs, "/facebridge", 1234), vertices);
    assert_eq!(msgs.last().unwrap().addr, "/facebridge/mesh/end");
}

#[test]
fn points_and_fp_modes() {
    let points: Vec<Vec3> = (0..3).map(|i| Vec3::new(i as f32, 2.0, 3.0)).collect();
    let vertices = vec![Vec3::ONE; 100];
    let names = ["brow_L", "lip upper", "chin"];
    let f = frame_data(&points, &vertices);

    let cfg = PackerConfig {
        mode: OscMode::Points,
        prefix: "/avatar/face".into(),
        timetag: 0x0000_0001_8000_0000,
        ..PackerConfig::default()
    };
    let mut packer = FramePacker::new(cfg, &names).unwrap();
    let dgrams = pack(&mut packer, &f);
    assert_eq!(dgrams.len(), 1);
    assert_eq!(
        decode_bundle(&dgrams[0]).timetag,
        OscTime {
            seconds: 1,
            fractional: 0x8000_0000
        }
    );
    // No mesh vertices follow outside mesh mode, whatever the frame carries (docs/osc.md).
    assert_eq!(messages(&dgrams)[0].args[12], OscType::Int(0));
    let addrs: Vec<String> = messages(&dgrams).into_iter().map(|m| m.addr).collect();
    assert_eq!(
        addrs,
        [
            "/avatar/face/frame",
            "/avatar/face/head",
            "/avatar/face/points",
            "/avatar/face/confidence"
        ]
    );

    let cfg = PackerConfig {
        mode: OscMode::FeaturePoints,
        ..PackerConfig::default()
    };
    let mut packer = FramePacker::new(cfg, &names).unwrap();
    let msgs = messages(&pack(&mut packer, &f));
    assert_eq!(msgs[0].args[12], OscType::Int(0));
    let addrs: Vec<&str> = msgs.iter().map(|m| m.addr.as_str()).collect();
    assert_eq!(
        addrs,
        [
            "/facebridge/frame",
            "/facebridge/head",
            "/facebridge/fp/brow_L",
            "/facebridge/fp/lip_upper",
            "/facebridge/fp/chin"
        ]
    );
    assert_eq!(
        msgs[3].args,
        vec![
            OscType::Float(1.0),
            OscType::Float(2.0),
            OscType::Float(3.0),
            // Trailing confidence argument (receivers reading x y z still work).
            OscType::Float(0.75)
        ]
    );
    // fp mode sends no description.
    let mut n = 0;
    packer
        .pack_description(
            &Description {
                vertex_count: 1,
                mask: &[0],
            },
            &mut |_| n += 1,
        )
        .unwrap();
    assert_eq!(n, 0);
}

fn reassemble_description(msgs: &[OscMessage]) -> (i32, Vec<u32>, Vec<String>) {
    let OscType::Int(vc) = msgs[0].args[0] else {
        panic!()
    };
    assert_eq!(msgs[0].addr, "/facebridge/desc");
    let mut mask = Vec::new();
    let mut names = Vec::new();
    let mut ended = false;
    for m in &msgs[1..] {
        match m.addr.as_str() {
            "/facebridge/desc/fp" => {
                assert_eq!(m.args[0], OscType::Int(names.len() as i32));
                let OscType::String(s) = &m.args[1] else {
                    panic!()
                };
                names.push(s.clone());
            }
            "/facebridge/desc/mask" => {
                assert_eq!(m.args[0], OscType::Int(mask.len() as i32));
                let OscType::Blob(b) = &m.args[2] else {
                    panic!()
                };
                let chunk: Vec<u32> = b
                    .chunks_exact(4)
                    .map(|c| u32::from_le_bytes(c.try_into().unwrap()))
                    .collect();
                assert_eq!(m.args[1], OscType::Int(chunk.len() as i32));
                mask.extend(chunk);
            }
            "/facebridge/desc/end" => {
                assert_eq!(m.args[0], OscType::Int(mask.len() as i32));
                ended = true;
            }
            other => panic!("unexpected {other}"),
        }
    }
    assert!(ended);
    (vc, mask, names)
}

#[test]
fn description_reassembles() {
    let names = ["a", "b", "c"];
    let mut packer = FramePacker::new(PackerConfig::default(), &names).unwrap();
    let mask: Vec<u32> = (0..2000).map(|i| i * 3 + 1).collect();
    let mut out = Vec::new();
    packer
        .pack_description(
            &Description {
                vertex_count: 26_719,
                mask: &mask,
            },
            &mut |d| out.push(d.to_vec()),
        )
        .unwrap();
    assert!(out.len() > 1);
    assert!(out.iter().all(|d| d.len() <= 1472));
    let (vc, got, got_names) = reassemble_description(&messages(&out));
    assert_eq!(vc, 26_719);
    assert_eq!(got, mask);
    assert_eq!(got_names, names);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    /// For all mesh sizes and datagram limits, no datagram exceeds the limit and the mesh and the
    /// mask come back exactly.
    #[test]
    fn chunking_respects_max_datagram(
        n_vertices in 0usize..6000,
        n_points in 0usize..40,
        max in 600usize..9000,
    ) {
        let points: Vec<Vec3> = (0..n_points).map(|i| Vec3::splat(i as f32)).collect();
        let vertices: Vec<Vec3> = (0..n_vertices).map(|i| Vec3::new(i as f32, -(i as f32), 0.5)).collect();
        let names: Vec<String> = (0..n_points).map(|i| format!("feature_point_{i}")).collect();
        let names: Vec<&str> = names.iter().map(String::as_str).collect();
        let cfg = PackerConfig { max_datagram: max, ..PackerConfig::default() };
        let mut packer = match FramePacker::new(cfg, &names) {
            Ok(p) => p,
            // Too small for this many points: the error names the minimum, and it is above `max`.
            Err(facebridge::wire::osc::PackerError::MaxDatagram { value, min }) => {
                prop_assert!(min > value);
                return Ok(());
            }
            Err(e) => return Err(TestCaseError::fail(e.to_string())),
        };
        let f = frame_data(&points, &vertices);
        let dgrams = pack(&mut packer, &f);
        for d in &dgrams {
            prop_assert!(d.len() <= max, "{} > {}", d.len(), max);
        }
        prop_assert_eq!(reassemble_mesh(&messages(&dgrams), "/facebridge", 1234), vertices);
        let mask: Vec<u32> = (0..n_vertices as u32).collect();
        let mut out = Vec::new();
        packer.pack_description(&Description { vertex_count: n_vertices as u32, mask: &mask }, &mut |d| out.push(d.to_vec())).unwrap();
        for d in &out {
            prop_assert!(d.len() <= max);
        }
        let (_, got, _) = reassemble_description(&messages(&out));
        prop_assert_eq!(got, mask);
    }
}
