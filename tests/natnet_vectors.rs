//! Hand-built byte vectors from the layout tables of the protocol reference (§4, §5) for the
//! versions no real capture exists for: NatNet 3.1 and 4.0–4.3 (and a hypothetical newer 4.x).
//! **These stand in for real captures**: they check the decoder against the tables, not against
//! Motive. The bytes are assembled by a tiny builder below, independent of the library's writer,
//! and every vector must also be re-emitted byte for byte. The error-model tests at the end
//! check that each malformation yields its typed error with the right offset.

use facebridge::wire::natnet::*;

/// Little-endian byte builder with 4.1+-style "count, nBytes, items" sections.
#[derive(Default)]
struct B(Vec<u8>);

impl B {
    fn msg(id: u16) -> B {
        let mut b = B::default();
        b.u16(id).u16(0);
        b
    }
    fn done(mut self) -> Vec<u8> {
        let n = (self.0.len() - 4) as u16;
        self.0[2..4].copy_from_slice(&n.to_le_bytes());
        self.0
    }
    fn u16(&mut self, v: u16) -> &mut Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn i32(&mut self, v: i32) -> &mut Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn u32(&mut self, v: u32) -> &mut Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn u64(&mut self, v: u64) -> &mut Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn f32s(&mut self, v: &[f32]) -> &mut Self {
        for x in v {
            self.0.extend_from_slice(&x.to_le_bytes());
        }
        self
    }
    fn f64(&mut self, v: f64) -> &mut Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn cstr(&mut self, s: &str) -> &mut Self {
        self.0.extend_from_slice(s.as_bytes());
        self.0.push(0);
        self
    }
    fn raw(&mut self, b: &[u8]) -> &mut Self {
        self.0.extend_from_slice(b);
        self
    }
    /// `i32 count`, then (if `sized`) an `i32` byte count of what `body` writes, then the body.
    fn section(&mut self, count: i32, sized: bool, body: impl FnOnce(&mut B)) -> &mut Self {
        self.i32(count);
        let at = self.0.len();
        if sized {
            self.i32(0);
        }
        body(self);
        if sized {
            let n = (self.0.len() - at - 4) as i32;
            self.0[at..at + 4].copy_from_slice(&n.to_le_bytes());
        }
        self
    }
    /// A 3.0+ rigid body record: 38 bytes.
    fn rigid_body(&mut self, id: i32, base: f32, params: u16) -> &mut Self {
        self.i32(id)
            .f32s(&[base, base + 1.0, base + 2.0])
            .f32s(&[0.0, 0.0, 0.0, 1.0])
            .f32s(&[0.001])
            .u16(params)
    }
    /// A 3.0+ labeled marker: 26 bytes.
    fn labeled(&mut self, id: u32, x: f32, params: u16) -> &mut Self {
        self.u32(id)
            .f32s(&[x, 2.0, 3.0, 0.015])
            .u16(params)
            .f32s(&[0.0004])
    }
}

const V3_1: Version = Version::new(3, 1);
const V4_0: Version = Version::new(4, 0);
const V4_1: Version = Version::new(4, 1);
const V4_2: Version = Version::new(4, 2);
const V4_3: Version = Version::new(4, 3);

#[track_caller]
fn reemits(bytes: &[u8], v: Version) {
    let repr = Message::parse(bytes, v).expect("parses");
    let mut out = vec![0u8; repr.buffer_len()];
    repr.emit(&mut out).expect("emits");
    assert_eq!(out, bytes, "re-emit of the hand-built vector");
}

/// The 3.x frame layout (also 4.0): no byte counts, no assets, residuals, three tick stamps.
fn frame_3x() -> Vec<u8> {
    let mut b = B::msg(7);
    b.i32(5000)
        .section(1, false, |b| {
            b.cstr("Face").i32(2).f32s(&[0.1, 0.2, 0.3, 0.4, 0.5, 0.6]);
        })
        .section(0, false, |_| {})
        .section(1, false, |b| {
            b.rigid_body(3, 10.0, 1);
        })
        .section(1, false, |b| {
            b.i32(2)
                .i32(2)
                .rigid_body(2 << 16 | 1, 20.0, 1)
                .rigid_body(2 << 16 | 2, 30.0, 0);
        })
        .section(2, false, |b| {
            b.labeled(3 << 16 | 1, 1.0, 0x0A).labeled(777, 1.5, 0x12);
        })
        .section(1, false, |b| {
            b.i32(1).i32(2).i32(1).f32s(&[9.5]).i32(2).f32s(&[1.0, 2.0]);
        })
        .section(1, false, |b| {
            b.i32(8).i32(1).i32(3).f32s(&[0.25, 0.5, 0.75]);
        })
        .u32(0x0102_0304)
        .u32(7)
        .f64(42.125)
        .u64(1_000)
        .u64(2_000)
        .u64(3_000)
        .u16(0x01)
        .i32(0);
    b.done()
}

#[test]
fn frame_3_1_and_4_0_hand_built() {
    let bytes = frame_3x();
    for v in [V3_1, V4_0] {
        let f = FrameOfData::parse(&bytes, v).expect("parses");
        assert_eq!(f.frame_number(), 5000);
        let ms: Vec<_> = f.marker_sets().collect();
        assert_eq!(
            (ms.len(), ms[0].name, ms[0].markers.len()),
            (1, &b"Face"[..], 2)
        );
        assert_eq!(ms[0].markers.get(1), Some([0.4, 0.5, 0.6]));
        assert_eq!(ms[0].markers.get(2), None);
        assert!(f.legacy_markers().is_empty());
        let rb = f.rigid_bodies().next().expect("one rigid body");
        assert_eq!(
            (rb.id, rb.position, rb.orientation),
            (3, [10.0, 11.0, 12.0], [0.0, 0.0, 0.0, 1.0])
        );
        assert_eq!(
            (
                rb.mean_error,
                rb.tracking_valid(),
                rb.markers.positions.len()
            ),
            (0.001, Some(true), 0)
        );
        let sk = f.skeletons().next().expect("one skeleton");
        assert_eq!(sk.id, 2);
        let bones: Vec<_> = sk
            .bones
            .map(|b| (b.id & 0xFFFF, b.position[0], b.tracking_valid()))
            .collect();
        assert_eq!(bones, [(1, 20.0, Some(true)), (2, 30.0, Some(false))]);
        let lm: Vec<_> = f.labeled_markers().collect();
        assert_eq!(
            (lm[0].model_id(), lm[0].marker_id(), lm[0].has_model()),
            (3, 1, true)
        );
        assert_eq!(
            (lm[1].model_id(), lm[1].marker_id(), lm[1].unlabeled()),
            (0, 777, true)
        );
        assert_eq!((lm[0].size, lm[0].residual), (0.015, Some(0.0004)));
        let plate = f.force_plates().next().expect("one plate");
        let ch: Vec<Vec<f32>> = plate.channels.map(|c| c.iter().collect()).collect();
        assert_eq!((plate.id, ch), (1, vec![vec![9.5], vec![1.0, 2.0]]));
        let dev = f.devices().next().expect("one device");
        let ch: Vec<Vec<f32>> = dev.channels.map(|c| c.iter().collect()).collect();
        assert_eq!((dev.id, ch), (8, vec![vec![0.25, 0.5, 0.75]]));
        assert_eq!(f.assets().count(), 0);
        assert_eq!(f.section(Section::Assets).state, SectionState::Absent);
        let s = f.suffix();
        assert_eq!(s.timecode().hmsf(), (1, 2, 3, 4));
        assert_eq!(s.timecode_subframe, 7);
        assert_eq!((s.timestamp, s.latency), (Some(42.125), None));
        assert_eq!(
            (s.camera_mid_exposure, s.camera_data_received, s.transmit),
            (Some(1000), Some(2000), Some(3000))
        );
        assert_eq!(s.precision_timestamp_secs, None);
        assert!(s.recording() && !s.models_changed());
        reemits(&bytes, v);
    }
    // Read as 4.1 the same bytes are garbage: the marker-set byte count would be 1 (the count
    // of the next section) and the cross-check fails.
    assert!(FrameOfData::parse(&bytes, V4_1).is_err());
}

/// The 4.1+ frame layout: byte counts after every count, assets, precision timestamps.
fn frame_41(labeled_extra: usize, suffix_extra: usize) -> Vec<u8> {
    let mut b = B::msg(7);
    b.i32(6000)
        .section(1, true, |b| {
            b.cstr("Face").i32(1).f32s(&[0.1, 0.2, 0.3]);
        })
        .section(1, true, |b| {
            b.f32s(&[7.0, 8.0, 9.0]);
        })
        .section(1, true, |b| {
            b.rigid_body(3, 10.0, 1);
        })
        .section(1, true, |b| {
            b.i32(2).i32(1).rigid_body(2 << 16 | 1, 20.0, 1);
        })
        .section(1, true, |b| {
            b.i32(9)
                .i32(1)
                .rigid_body(91, 40.0, 1)
                .i32(2)
                .labeled(9 << 16 | 1, 4.0, 0x40)
                .labeled(9 << 16 | 2, 4.5, 0x80);
        })
        .section(2, true, |b| {
            b.labeled(3 << 16 | 1, 1.0, 0x0A)
                .raw(&vec![0xEE; labeled_extra])
                .labeled(5 << 16 | 2, 1.5, 0x24)
                .raw(&vec![0xEE; labeled_extra]);
        })
        .section(1, true, |b| {
            b.i32(1).i32(1).i32(2).f32s(&[1.0, 2.0]);
        })
        .section(0, true, |_| {})
        .u32(0)
        .u32(0)
        .f64(99.5)
        .u64(10)
        .u64(20)
        .u64(30)
        .u32(1_700_000_000)
        .u32(0x8000_0000)
        .raw(&vec![0xCC; suffix_extra])
        .u16(0x0A)
        .i32(0);
    b.done()
}

#[test]
fn frame_4_1_to_4_3_hand_built() {
    let bytes = frame_41(0, 0);
    for v in [V4_1, V4_2, V4_3] {
        let f = FrameOfData::parse(&bytes, v).expect("parses");
        assert_eq!(f.frame_number(), 6000);
        let info = f.section(Section::MarkerSets);
        assert_eq!(
            (info.count, info.declared_bytes, info.state),
            (1, Some(4 + 1 + 4 + 12), SectionState::Parsed)
        );
        assert_eq!(f.legacy_markers().get(0), Some([7.0, 8.0, 9.0]));
        assert_eq!(f.rigid_bodies().map(|r| r.id).collect::<Vec<_>>(), [3]);
        assert_eq!(
            f.skeletons().map(|s| s.bones.count()).collect::<Vec<_>>(),
            [1]
        );
        let a = f.assets().next().expect("one asset");
        assert_eq!(a.id, 9);
        let rbs: Vec<_> = a.rigid_bodies.collect();
        assert_eq!(
            (rbs.len(), rbs[0].id, rbs[0].position, rbs[0].params),
            (1, 91, [40.0, 41.0, 42.0], 1)
        );
        let am: Vec<_> = a.markers.collect();
        assert_eq!(
            am.iter()
                .map(|m| (m.id, m.params, m.residual))
                .collect::<Vec<_>>(),
            [(9 << 16 | 1, 0x40, 0.0004), (9 << 16 | 2, 0x80, 0.0004)]
        );
        let lm: Vec<_> = f.labeled_markers().collect();
        assert_eq!(lm.len(), 2);
        assert!(lm[1].active() && lm[1].model_solved());
        assert_eq!(f.force_plates().count(), 1);
        assert_eq!(f.section(Section::Devices).count, 0);
        let s = f.suffix();
        assert_eq!(
            (s.precision_timestamp_secs, s.precision_timestamp_frac),
            (Some(1_700_000_000), Some(0x8000_0000))
        );
        assert!(s.models_changed() && s.bitstream_changed() && !s.recording());
        assert_eq!(FrameOfData::peek_params(&bytes, v), Some(0x0A));
        reemits(&bytes, v);

        // Skipping by byte count: only labeled markers wanted.
        let lean = FrameOfData::parse_with(&bytes, v, Sections::LABELED_MARKERS).expect("parses");
        assert_eq!(lean.section(Section::Assets).state, SectionState::Skipped);
        assert_eq!((lean.assets().count(), lean.rigid_bodies().count()), (0, 0));
        assert_eq!(lean.labeled_markers().count(), 2);
    }
}

#[test]
fn frame_4_1_byte_count_is_cross_checked() {
    // Extra bytes inside a section that the item layout does not account for.
    let bytes = frame_41(4, 0);
    match FrameOfData::parse(&bytes, V4_3) {
        Err(Error::SectionSizeMismatch {
            section: Section::LabeledMarkers,
            declared: 60,
            actual: 52,
            ..
        }) => {}
        other => panic!("expected a labeled-marker size mismatch, got {other:?}"),
    }
    // A section byte count larger than the packet.
    let mut bytes = frame_41(0, 0);
    bytes[12..16].copy_from_slice(&10_000i32.to_le_bytes());
    assert!(matches!(
        FrameOfData::parse(&bytes, V4_1),
        Err(Error::Truncated {
            section: Section::MarkerSets,
            at: 16,
            need: 10_000
        })
    ));
    bytes[12..16].copy_from_slice(&(-1i32).to_le_bytes());
    assert!(matches!(
        FrameOfData::parse(&bytes, V4_1),
        Err(Error::BadCount {
            section: Section::MarkerSets,
            at: 12,
            count: -1
        })
    ));
}

#[test]
fn newer_4x_minor_is_tolerated_through_byte_counts() {
    // A hypothetical 4.4 that appended 4 bytes to each labeled marker and 8 to the suffix.
    let bytes = frame_41(4, 8);
    let v = Version::new(4, 4);
    let f = FrameOfData::parse(&bytes, v).expect("tolerated");
    assert_eq!(
        f.section(Section::LabeledMarkers).state,
        SectionState::Opaque
    );
    assert_eq!(f.section(Section::LabeledMarkers).count, 2);
    assert_eq!(
        f.labeled_markers().count(),
        0,
        "not understood, so not guessed at"
    );
    assert_eq!(
        f.rigid_bodies().count(),
        1,
        "the other sections still decode"
    );
    assert_eq!(f.assets().count(), 1);
    assert_eq!(f.suffix().params, Some(0x0A));
    assert_eq!(f.suffix().precision_timestamp_secs, Some(1_700_000_000));
    // NatNet 5 is not 4.x: refused rather than guessed.
    assert_eq!(
        FrameOfData::parse(&bytes, Version::new(5, 0)).err(),
        Some(Error::UnsupportedVersion(Version::new(5, 0)))
    );
    assert_eq!(
        FrameOfData::parse(&bytes, Version::new(2, 4)).err(),
        Some(Error::UnsupportedVersion(Version::new(2, 4)))
    );
}

fn rb_desc(b: &mut B, v: Version, name: &str, id: i32, markers: usize) {
    b.cstr(name).i32(id).i32(-1).f32s(&[0.5, 0.25, 0.125]);
    if v >= V4_2 {
        b.f32s(&[0.0, 0.0, 0.6, 0.8]);
    }
    b.i32(markers as i32);
    for i in 0..markers {
        b.f32s(&[i as f32, 0.0, 0.0]);
    }
    for i in 0..markers {
        b.i32(i as i32 + 100);
    }
    if v >= V4_0 {
        for i in 0..markers {
            b.cstr(&format!("{name}_m{i}"));
        }
    }
}

/// A model definition with every description type a version has. For 4.1+ each description is
/// wrapped in its byte size and an unknown type 42 is appended.
fn modeldef(v: Version) -> Vec<u8> {
    let sized = v >= V4_1;
    let mut b = B::msg(5);
    let count = if sized { 8 } else { 6 };
    b.i32(count);
    let desc = |b: &mut B, kind: i32, body: &dyn Fn(&mut B)| {
        b.section(kind, sized, |b| body(b));
    };
    desc(&mut b, 0, &|b| {
        b.cstr("Face").i32(2).cstr("Face_1").cstr("Face_2");
    });
    desc(&mut b, 1, &|b| rb_desc(b, v, "Head", 3, 2));
    desc(&mut b, 2, &|b| {
        b.cstr("Body").i32(4).i32(1);
        rb_desc(b, v, "Body_Hip", 1, 0);
    });
    desc(&mut b, 3, &|b| {
        b.i32(1)
            .cstr("FP-001")
            .f32s(&[0.6, 0.4])
            .f32s(&[0.0, 0.0, 0.0]);
        let cal: Vec<f32> = (0..144).map(|i| i as f32).collect();
        let corners: Vec<f32> = (0..12).map(|i| -(i as f32)).collect();
        b.f32s(&cal)
            .f32s(&corners)
            .i32(2)
            .i32(1)
            .i32(3)
            .cstr("Fx")
            .cstr("Fy")
            .cstr("Fz");
    });
    desc(&mut b, 4, &|b| {
        b.i32(7)
            .cstr("NIDAQ")
            .cstr("SN-7")
            .i32(1)
            .i32(2)
            .i32(1)
            .cstr("AI0");
    });
    desc(&mut b, 5, &|b| {
        b.cstr("Prime 41 #1")
            .f32s(&[1.0, 2.5, -3.0])
            .f32s(&[0.0, 1.0, 0.0, 0.0]);
    });
    if sized {
        desc(&mut b, 6, &|b| {
            b.cstr("Glove").i32(1).i32(12).i32(1);
            rb_desc(b, v, "Glove_Palm", 121, 1);
            b.i32(1)
                .cstr("Glove_Tip")
                .i32(5)
                .f32s(&[0.1, 0.2, 0.3])
                .f32s(&[0.01])
                .u16(1);
        });
        desc(&mut b, 42, &|b| {
            b.raw(&[1, 2, 3, 4, 5]);
        });
    }
    b.done()
}

#[test]
fn modeldef_3_1_to_4_3_hand_built() {
    for v in [V3_1, V4_0, V4_1, V4_2, V4_3] {
        let bytes = modeldef(v);
        let md = ModelDefRepr::parse(&bytes, v).unwrap_or_else(|e| panic!("{v}: {e}"));
        let kinds: Vec<i32> = md.descriptions.iter().map(Description::kind).collect();
        let expected: &[i32] = if v >= V4_1 {
            &[0, 1, 2, 3, 4, 5, 6, 42]
        } else {
            &[0, 1, 2, 3, 4, 5]
        };
        assert_eq!(kinds, expected, "{v}");
        let Description::RigidBody(rb) = &md.descriptions[1] else {
            panic!("rigid body")
        };
        assert_eq!(
            (rb.id, rb.parent_id, rb.offset),
            (3, -1, [0.5, 0.25, 0.125])
        );
        assert_eq!(
            rb.rotation_offset,
            (v >= V4_2).then_some([0.0, 0.0, 0.6, 0.8]),
            "{v}"
        );
        assert_eq!(
            rb.markers
                .iter()
                .map(|m| m.required_label)
                .collect::<Vec<_>>(),
            [100, 101]
        );
        let names: Vec<Option<String>> = rb
            .markers
            .iter()
            .map(|m| m.name.as_ref().map(|n| n.to_string()))
            .collect();
        if v >= V4_0 {
            assert_eq!(
                names,
                [Some("Head_m0".to_string()), Some("Head_m1".to_string())]
            );
        } else {
            assert_eq!(names, [None, None]);
        }
        let Description::Skeleton(s) = &md.descriptions[2] else {
            panic!("skeleton")
        };
        assert_eq!(
            (s.id, s.bones.len(), s.bones[0].name.to_string()),
            (4, 1, "Body_Hip".to_string())
        );
        let Description::ForcePlate(p) = &md.descriptions[3] else {
            panic!("force plate")
        };
        assert_eq!(
            (p.id, p.serial.to_string(), p.width, p.length),
            (1, "FP-001".to_string(), 0.6, 0.4)
        );
        assert_eq!(
            (p.cal_matrix.len(), p.cal_matrix[143], p.corners[11]),
            (144, 143.0, -11.0)
        );
        assert_eq!((p.plate_type, p.channel_data_type), (2, 1));
        assert_eq!(
            p.channel_names
                .iter()
                .map(Name::to_string)
                .collect::<Vec<_>>(),
            ["Fx", "Fy", "Fz"]
        );
        let Description::Device(d) = &md.descriptions[4] else {
            panic!("device")
        };
        assert_eq!(
            (
                d.id,
                d.name.to_string(),
                d.serial.to_string(),
                d.device_type
            ),
            (7, "NIDAQ".into(), "SN-7".into(), 1)
        );
        let Description::Camera(c) = &md.descriptions[5] else {
            panic!("camera")
        };
        assert_eq!(
            (c.name.to_string(), c.position),
            ("Prime 41 #1".to_string(), [1.0, 2.5, -3.0])
        );
        if v >= V4_1 {
            let Description::Asset(a) = &md.descriptions[6] else {
                panic!("asset")
            };
            assert_eq!(
                (a.name.to_string(), a.asset_type, a.asset_id),
                ("Glove".to_string(), 1, 12)
            );
            assert_eq!(
                (
                    a.rigid_bodies.len(),
                    a.rigid_bodies[0].id,
                    a.rigid_bodies[0].markers.len()
                ),
                (1, 121, 1)
            );
            assert_eq!(
                (
                    a.markers[0].name.to_string(),
                    a.markers[0].id,
                    a.markers[0].size,
                    a.markers[0].params
                ),
                ("Glove_Tip".to_string(), 5, 0.01, 1)
            );
            assert_eq!(
                md.descriptions[7],
                Description::Unparsed {
                    kind: 42,
                    body: vec![1, 2, 3, 4, 5]
                }
            );
        }
        reemits(&bytes, v);
    }
}

#[test]
fn modeldef_errors() {
    // Before 4.1 an unknown type cannot be skipped: typed error at the type field.
    let mut b = B::msg(5);
    b.i32(1).i32(42).raw(&[0; 8]);
    assert_eq!(
        ModelDefView::parse(&b.done(), V3_1).err(),
        Some(Error::UnknownDescription { at: 8, kind: 42 })
    );
    // Force plates had no known layout before 3.0.
    let mut b = B::msg(5);
    b.i32(1).i32(3).raw(&[0; 8]);
    assert_eq!(
        ModelDefView::parse(&b.done(), Version::new(2, 9)).err(),
        Some(Error::UnknownDescription { at: 8, kind: 3 })
    );
    // 4.1: a description that does not fill its declared size.
    let mut bytes = modeldef(V4_1);
    let size_at = 12; // header 4 + count 4 + type 4
    let size = i32::from_le_bytes(bytes[size_at..size_at + 4].try_into().expect("4 bytes"));
    bytes[size_at..size_at + 4].copy_from_slice(&(size - 1).to_le_bytes());
    assert!(matches!(
        ModelDefView::parse(&bytes, V4_1),
        Err(Error::SectionSizeMismatch {
            section: Section::Descriptions,
            at: 12,
            ..
        })
    ));
    // A marker name without its NUL at the end of the packet.
    let mut b = B::msg(5);
    b.i32(1).i32(0).cstr("Face").i32(1).raw(b"Face_1");
    assert_eq!(
        ModelDefView::parse(&b.done(), V3_1).err(),
        Some(Error::Unterminated {
            section: Section::MarkerNames,
            at: 21
        })
    );
}

#[test]
fn frame_error_model() {
    let good = frame_3x();
    // Header length disagrees with the datagram.
    let mut long = good.clone();
    long.push(0);
    assert_eq!(
        FrameOfData::parse(&long, V3_1).err(),
        Some(Error::BadLength {
            section: Section::Header,
            expected: good.len(),
            actual: good.len() + 1
        })
    );
    // Truncated header.
    assert_eq!(
        FrameOfData::parse(&good[..3], V3_1).err(),
        Some(Error::Truncated {
            section: Section::Header,
            at: 2,
            need: 2
        })
    );
    // Not a frame.
    assert_eq!(
        FrameOfData::parse(&[10, 0, 0, 0], V3_1).err(),
        Some(Error::UnexpectedMessage {
            expected: 7,
            found: 10
        })
    );
    // Non-zero end tag.
    let mut bad = good.clone();
    let n = bad.len();
    bad[n - 4] = 1;
    assert_eq!(
        FrameOfData::parse(&bad, V3_1).err(),
        Some(Error::BadEndTag { at: n - 4, tag: 1 })
    );
    // A count that the remaining bytes cannot hold (marker-set count at offset 8).
    let mut bad = good.clone();
    bad[8..12].copy_from_slice(&1_000_000i32.to_le_bytes());
    assert_eq!(
        FrameOfData::parse(&bad, V3_1).err(),
        Some(Error::BadCount {
            section: Section::MarkerSets,
            at: 8,
            count: 1_000_000
        })
    );
    // Negative count.
    bad[8..12].copy_from_slice(&(-5i32).to_le_bytes());
    assert_eq!(
        FrameOfData::parse(&bad, V3_1).err(),
        Some(Error::BadCount {
            section: Section::MarkerSets,
            at: 8,
            count: -5
        })
    );
    // Trailing bytes: decode a 3.x frame as 2.9 (no devices, but latency f32) — it must fail typed.
    assert!(FrameOfData::parse(&good, Version::new(2, 9)).is_err());
    // Unknown message id through the dispatcher.
    assert_eq!(
        Packet::parse(&[99, 0, 0, 0], V3_1).err(),
        Some(Error::UnknownMessage(99))
    );
    // Errors print where they happened.
    let msg = Error::BadCount {
        section: Section::MarkerSets,
        at: 8,
        count: -5,
    }
    .to_string();
    assert!(
        msg.contains("marker sets") && msg.contains("offset 8"),
        "{msg}"
    );
}

#[test]
fn sender_and_text_errors() {
    // A server-info name field without NUL.
    let mut b = B::msg(1);
    b.raw(&[b'x'; 256]).raw(&[2, 10, 0, 0, 2, 10, 0, 0]);
    assert_eq!(
        ServerInfoView::parse(&b.done()).err(),
        Some(Error::Unterminated {
            section: Section::Sender,
            at: 4
        })
    );
    // A server-info of neither 264 nor 279 bytes.
    let mut b = B::msg(1);
    b.cstr("Motive").raw(&[0; 249]).raw(&[0; 8]).raw(&[0; 3]);
    assert!(matches!(
        ServerInfoView::parse(&b.done()),
        Err(Error::BadLength {
            section: Section::Sender,
            expected: 264,
            actual: 267
        })
    ));
    // A request without NUL.
    let mut b = B::msg(2);
    b.raw(b"FrameRate");
    assert_eq!(
        Request::parse_view(&b.done()).err(),
        Some(Error::Unterminated {
            section: Section::Text,
            at: 4
        })
    );
    // Echo payload of the wrong size.
    let mut b = B::msg(12);
    b.raw(&[0; 7]);
    assert_eq!(
        EchoRequest::parse(&b.done()).err(),
        Some(Error::BadLength {
            section: Section::Payload,
            expected: 8,
            actual: 7
        })
    );
    // Names with an embedded NUL cannot be emitted (they would change the message).
    let ms = ModelDefRepr {
        version: V3_1,
        descriptions: vec![Description::MarkerSet(MarkerSetDesc {
            name: Name(b"a\0b".to_vec()),
            marker_names: vec![],
        })],
    };
    assert!(matches!(
        ms.emit(&mut [0u8; 64]),
        Err(Error::Unterminated { .. })
    ));
    // A 4.x asset cannot be written in a 3.x model definition.
    let asset = ModelDefRepr {
        version: V3_1,
        descriptions: vec![Description::Asset(AssetDesc {
            name: "A".into(),
            asset_type: 1,
            asset_id: 1,
            rigid_bodies: vec![],
            markers: vec![],
        })],
    };
    assert!(matches!(
        asset.emit(&mut [0u8; 64]),
        Err(Error::UnknownDescription { kind: 6, .. })
    ));
}
