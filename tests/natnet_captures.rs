//! Golden tests on the real Motive captures in `tests/data/natnet/` (see its README for
//! provenance): every file decodes with the version in its name, consumes every byte, and
//! re-emits byte for byte (server info after zeroing the garbage in its name buffer).

use facebridge::wire::natnet::*;

fn data_dir() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/natnet")
}

/// Every `.bin` capture with the bitstream version taken from its name (`…-natnet-X.Y-…`).
fn captures() -> Vec<(String, Version, Vec<u8>)> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(data_dir()).expect("tests/data/natnet exists") {
        let path = entry.expect("readable dir entry").path();
        if path.extension().is_none_or(|e| e != "bin") {
            continue;
        }
        let name = path
            .file_name()
            .and_then(|n| n.to_str())
            .expect("utf-8 name")
            .to_string();
        let ver = name
            .split("natnet-")
            .nth(1)
            .and_then(|s| s.split('-').next())
            .expect("version in name");
        let v: Version = ver.parse().expect("parsable version");
        out.push((name, v, std::fs::read(&path).expect("readable capture")));
    }
    out.sort();
    out
}

#[test]
fn every_capture_decodes_and_reemits_byte_exact() {
    let all = captures();
    assert_eq!(all.len(), 39, "all capture files present");
    for (name, v, bytes) in &all {
        let packet = Packet::parse(bytes, *v).unwrap_or_else(|e| panic!("{name}: {e}"));
        let msg = packet.to_message();
        let mut out = vec![0u8; msg.buffer_len()];
        let n = msg
            .emit(&mut out)
            .unwrap_or_else(|e| panic!("{name}: emit {e}"));
        assert_eq!(n, msg.buffer_len(), "{name}");
        let mut expected = bytes.clone();
        if let Packet::ServerInfo(info) = &packet {
            // Motive leaves garbage after the NUL of the 256-byte name (pitfall 2); `emit` zeroes it.
            let name_len = info.sender.name().len();
            expected[4 + name_len..4 + NAME_FIELD_LEN].fill(0);
        }
        assert_eq!(out, expected, "{name}: re-emit differs");
    }
}

// ---------------------------------------------------------------------------------------------
// Helpers
// ---------------------------------------------------------------------------------------------

fn load(name: &str) -> Vec<u8> {
    std::fs::read(data_dir().join(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

const V2_5: Version = Version::new(2, 5);
const V2_6: Version = Version::new(2, 6);
const V2_7: Version = Version::new(2, 7);
const V2_9: Version = Version::new(2, 9);
const V2_10: Version = Version::new(2, 10);
const V3_0: Version = Version::new(3, 0);

/// Relative tolerance 1e-6 (the README prints 7 significant digits of f32 values).
fn close(actual: f64, expected: f64) -> bool {
    actual == expected || (actual - expected).abs() <= 1e-6 * actual.abs().max(expected.abs())
}

#[track_caller]
fn f(actual: f32, expected: f64) {
    assert!(close(f64::from(actual), expected), "{actual} != {expected}");
}

#[track_caller]
fn d(actual: Option<f64>, expected: f64) {
    let a = actual.expect("value present");
    assert!(close(a, expected), "{a} != {expected}");
}

#[track_caller]
fn v3(actual: Vec3, expected: [f64; 3]) {
    for (a, e) in actual.iter().zip(expected) {
        assert!(close(f64::from(*a), e), "{actual:?} != {expected:?}");
    }
}

#[track_caller]
fn q4(actual: Quat, expected: [f64; 4]) {
    for (a, e) in actual.iter().zip(expected) {
        assert!(close(f64::from(*a), e), "{actual:?} != {expected:?}");
    }
}

/// The source repositories' own assertions, with their (absolute) tolerance.
#[track_caller]
fn within<const N: usize>(actual: [f32; N], expected: [f64; N], tol: f64) {
    for (a, e) in actual.iter().zip(expected) {
        assert!(
            (f64::from(*a) - e).abs() <= tol,
            "{actual:?} !~ {expected:?} (tol {tol})"
        );
    }
}

fn frame(name: &str, v: Version) -> FrameRepr {
    let bytes = load(name);
    // The view and the owned form must agree.
    let view = FrameOfData::parse(&bytes, v).unwrap_or_else(|e| panic!("{name}: {e}"));
    let repr = FrameRepr::parse(&bytes, v).expect("parses");
    assert_eq!(view.frame_number(), repr.frame_number);
    assert_eq!(
        repr.buffer_len(),
        bytes.len(),
        "{name}: all bytes accounted for"
    );
    repr
}

fn names(v: &[MarkerSet]) -> Vec<(String, usize)> {
    v.iter()
        .map(|m| (m.name.to_lossy().into_owned(), m.markers.len()))
        .collect()
}

fn ms(v: &[(&str, usize)]) -> Vec<(String, usize)> {
    v.iter().map(|(n, c)| (n.to_string(), *c)).collect()
}

#[track_caller]
fn suffix_common(s: &FrameSuffix, v: Version) {
    assert_eq!((s.timecode, s.timecode_subframe), (0, 0));
    assert_eq!(s.params, if v.has_frame_params() { Some(0) } else { None });
    assert!(!s.recording() && !s.models_changed() && !s.bitstream_changed());
}

#[track_caller]
fn rb_block(rb: &RigidBody, ids: [i32; 3], sizes: [f64; 3]) {
    assert_eq!(rb.markers.iter().map(|m| m.id).collect::<Vec<_>>(), ids);
    for (m, s) in rb.markers.iter().zip(sizes) {
        f(m.size, s);
    }
}

// ---------------------------------------------------------------------------------------------
// Server info (NAT_PINGRESPONSE in 2.x)
// ---------------------------------------------------------------------------------------------

#[test]
fn server_info_2x_natnetlib_on_the_data_stream() {
    for (file, minor) in [
        ("motive-1.5.0-natnet-2.5-serverinfo.bin", 5u8),
        ("motive-1.6b2-natnet-2.6-serverinfo.bin", 6),
        ("motive-1.7.2-natnet-2.7-serverinfo.bin", 7),
        ("motive-1.9.0-natnet-2.9-serverinfo.bin", 9),
    ] {
        let b = load(file);
        assert_eq!(b.len(), 268, "{file}");
        let info = ServerInfoView::parse(&b).expect(file);
        assert_eq!(info.sender.name(), b"NatNetLib", "{file}");
        assert_eq!(info.sender.app_version, [2, minor, 0, 0], "{file}");
        assert_eq!(info.sender.natnet_version, [2, minor, 0, 0], "{file}");
        assert_eq!(info.bitstream_version(), Version::new(2, minor));
        assert_eq!(info.ext, None);
    }
}

#[test]
fn server_info_2_10_has_garbage_after_the_name() {
    let b = load("motive-1.10-natnet-2.10-serverinfo.bin");
    assert_eq!(b.len(), 268);
    let info = ServerInfoView::parse(&b).expect("parses");
    assert_eq!(info.sender.name(), b"Motive");
    assert_eq!(info.sender.app_version, [1, 10, 0, 0]);
    assert_eq!(info.sender.natnet_version, [2, 10, 0, 0]);
    assert_eq!(
        info.ext, None,
        "no clock frequency / connection info before 3.0"
    );
    let field = info.sender.name_field();
    assert!(
        field[7..].windows(6).any(|w| w == b"Karlie"),
        "leftovers kept in name_field"
    );
}

#[test]
fn server_info_3_0_extension() {
    let b = load("motive-2.1.0-natnet-3.0-serverinfo.bin");
    assert_eq!(b.len(), 283);
    let info = ServerInfoView::parse(&b).expect("parses");
    assert_eq!(info.sender.name(), b"Motive");
    assert_eq!(&info.sender.name_field()[..10], b"Motive\0ib\0");
    assert_eq!(info.sender.app_version, [2, 1, 0, 0]);
    assert_eq!(info.sender.natnet_version, [3, 0, 0, 0]);
    assert_eq!(info.bitstream_version(), V3_0);
    let ext = info.ext.expect("3.0 extension");
    assert_eq!(ext.high_res_clock_frequency, 3_312_787);
    assert_eq!(ext.data_port, 1511);
    assert!(ext.is_multicast);
    assert_eq!(ext.multicast_group, [239, 255, 42, 99]);
    // Re-serializes after zeroing packet bytes 11..259 (the garbage after "Motive\0").
    let mut expected = b.clone();
    expected[11..260].fill(0);
    let repr = info.to_repr();
    let mut out = vec![0; repr.buffer_len()];
    repr.emit(&mut out).expect("emits");
    assert_eq!(out, expected);
}

// ---------------------------------------------------------------------------------------------
// Client messages: byte-exact encoders
// ---------------------------------------------------------------------------------------------

fn emitted(len: usize, emit: impl FnOnce(&mut [u8]) -> Result<usize, Error>) -> Vec<u8> {
    let mut buf = vec![0xAA; len + 16];
    let n = emit(&mut buf).expect("emits");
    assert_eq!(n, len);
    buf.truncate(n);
    buf
}

#[test]
fn connect_and_discovery_encoders_are_byte_exact() {
    for (file, ver, discovery) in [
        (
            "motive-1.10-natnet-2.10-connect-from-client.bin",
            [2, 10, 0, 0],
            false,
        ),
        (
            "motive-2.1.0-natnet-3.0-connect-from-client.bin",
            [3, 0, 0, 0],
            false,
        ),
        (
            "motive-2.1.0-natnet-3.0-discovery-from-client.bin",
            [3, 0, 0, 0],
            true,
        ),
    ] {
        let b = load(file);
        assert_eq!(b.len(), 268);
        let view = if discovery {
            ConnectView::parse_discovery(&b)
        } else {
            ConnectView::parse(&b)
        };
        let ConnectView::Sender(s) = view.expect(file) else {
            panic!("{file}: sSender payload")
        };
        assert_eq!(s.name(), b"NatNetLib");
        assert_eq!((s.app_version, s.natnet_version), (ver, ver));
        assert!(
            s.name_field()[9..].iter().all(|&x| x == 0),
            "name zero-padded"
        );
        let c = Connect::natnetlib(ver);
        let out = if discovery {
            emitted(268, |buf| c.emit_discovery(buf))
        } else {
            emitted(268, |buf| c.emit(buf))
        };
        assert_eq!(out, b, "{file}");
    }
    assert_eq!(
        load("motive-2.1.0-natnet-3.0-discovery-from-client.bin")[0],
        14
    );
}

#[test]
fn connect_v4_form_is_273_payload_bytes_and_parses_back() {
    let c = Connect::v4(Some(Version::new(4, 1)), false);
    assert_eq!(c.buffer_len(), 4 + CONNECT_V4_LEN);
    assert_eq!(CONNECT_V4_LEN, 273);
    let out = emitted(4 + 273, |buf| c.emit(buf));
    assert_eq!(&out[..4], &[0, 0, 0x11, 0x01]);
    assert_eq!(&out[4 + 264..], &[0, 4, 1, 0, 0, 0, 0, 0, 0]);
    let ConnectView::WithOptions {
        sender,
        options,
        tail,
    } = ConnectView::parse(&out).expect("parses")
    else {
        panic!("4.x shape")
    };
    assert_eq!(sender.name(), b"NatNetLib");
    assert_eq!(
        options,
        ConnectOptions {
            subscribed_data_only: false,
            bitstream_version: [4, 1, 0, 0]
        }
    );
    assert_eq!(tail, &[0, 0, 0, 0]);
    assert_eq!(Connect::parse(&out).expect("owned"), c);
}

#[test]
fn request_encoders_are_byte_exact() {
    for (file, cmd) in [
        (
            "motive-2.1.0-natnet-3.0-request-framerate-from-client.bin",
            "FrameRate",
        ),
        (
            "motive-2.1.0-natnet-3.0-request-analogsamplespermocapframe-from-client.bin",
            "AnalogSamplesPerMocapFrame",
        ),
        (
            "motive-2.1.0-natnet-3.0-request-testrequest-from-client.bin",
            "TestRequest",
        ),
    ] {
        let b = load(file);
        assert_eq!(Request::parse_view(&b).expect(file), cmd.as_bytes());
        assert_eq!(usize::from(u16::from_le_bytes([b[2], b[3]])), cmd.len() + 1);
        let r = Request::new(cmd);
        assert_eq!(emitted(b.len(), |buf| r.emit(buf)), b, "{file}");
    }
    assert_eq!(
        load("motive-2.1.0-natnet-3.0-request-framerate-from-client.bin").len(),
        14
    );
    // The undocumented binary service20 request is kept raw and round-trips.
    let b = load("motive-2.1.0-natnet-3.0-request-opaque-service20-from-client.bin");
    assert_eq!(b.len(), 26);
    let r = Request::parse(&b).expect("parses");
    assert!(r.command.as_bytes().starts_with(b"service20,-1,"));
    assert_eq!(emitted(26, |buf| r.emit(buf)), b);
}

#[test]
fn request_modeldef_keepalive_and_empty_messages() {
    let b = load("motive-2.1.0-natnet-3.0-request-modeldef-from-client.bin");
    assert_eq!(b, [4, 0, 0, 0]);
    assert_eq!(emitted(4, emit_request_modeldef), b);
    assert!(matches!(
        Packet::parse(&b, V3_0),
        Ok(Packet::RequestModelDef)
    ));
    assert_eq!(emitted(4, emit_keep_alive), [10, 0, 0, 0]);
    assert_eq!(emitted(4, emit_request_frame), [6, 0, 0, 0]);
    assert_eq!(emitted(4, emit_disconnect), [9, 0, 0, 0]);
    assert!(matches!(
        Packet::parse(&[10, 0, 0, 0], V3_0),
        Ok(Packet::KeepAlive)
    ));
    assert!(matches!(
        Packet::parse(&[10, 0, 1, 0, 7], V3_0),
        Err(Error::BadLength {
            expected: 0,
            actual: 1,
            ..
        })
    ));
}

#[test]
fn echo_request_and_response() {
    for (req, resp, stamp, ticks) in [
        (
            "motive-2.1.0-natnet-3.0-echo-request-from-client.bin",
            "motive-2.1.0-natnet-3.0-echo-response.bin",
            278_554_190u64,
            1_416_498_545_924u64,
        ),
        (
            "motive-2.1.0-natnet-3.0-echo-request-from-client-first.bin",
            "motive-2.1.0-natnet-3.0-echo-response-first.bin",
            278_237_946,
            1_416_497_739_791,
        ),
    ] {
        let b = load(req);
        assert_eq!(b.len(), 12);
        let e = EchoRequest::parse(&b).expect(req);
        assert_eq!(e.client_timestamp, stamp);
        assert_eq!(
            emitted(12, |buf| EchoRequest {
                client_timestamp: stamp
            }
            .emit(buf)),
            b
        );
        let b = load(resp);
        assert_eq!(b.len(), 20);
        let r = EchoResponse::parse(&b).expect(resp);
        assert_eq!((r.client_timestamp, r.server_ticks), (stamp, ticks));
        assert_eq!(emitted(20, |buf| r.emit(buf)), b);
    }
}

#[test]
fn responses_value_and_opaque() {
    let b = load("motive-2.1.0-natnet-3.0-response-framerate.bin");
    assert_eq!(&b[4..], &[0x00, 0x00, 0xf0, 0x42]);
    let ResponseView::Value(v) = ResponseView::parse(&b).expect("parses") else {
        panic!("4-byte value")
    };
    assert_eq!(v.as_f32(), 120.0);
    assert_eq!(
        v.as_i32(),
        1_123_024_896,
        "what nnd would wrongly report (pitfall 10)"
    );
    assert_eq!(emitted(8, |buf| Response::f32(120.0).emit(buf)), b);

    let b = load("motive-2.1.0-natnet-3.0-response-analogsamplespermocapframe.bin");
    let ResponseView::Value(v) = ResponseView::parse(&b).expect("parses") else {
        panic!("4-byte value")
    };
    assert_eq!(v.as_i32(), 0);
    assert_eq!(emitted(8, |buf| Response::i32(0).emit(buf)), b);

    let b = load("motive-2.1.0-natnet-3.0-response-opaque-service20.bin");
    assert_eq!(
        ResponseView::parse(&b).expect("parses"),
        ResponseView::Opaque(&[0x00, 0x3c, 0x7f, 0x5e, 0x2e, 0x9f, 0xae, 0x9f, 0x6b])
    );
}

#[test]
fn unrecognized_request_is_id_100() {
    let b = load("motive-2.1.0-natnet-3.0-unrecognized-request.bin");
    assert_eq!(b.len(), 268);
    assert_eq!(&b[..4], &[0x64, 0x00, 0x08, 0x01]);
    let Packet::UnrecognizedRequest(p) = Packet::parse(&b, V3_0).expect("parses") else {
        panic!("id 100")
    };
    assert_eq!(p.len(), 264);
    assert!(p.starts_with(b"NatNetLib\0"));
}

// ---------------------------------------------------------------------------------------------
// Frames
// ---------------------------------------------------------------------------------------------

#[test]
fn frame_2_5_92881() {
    let fr = frame("motive-1.5.0-natnet-2.5-frame-92881.bin", V2_5);
    assert_eq!(fr.frame_number, 92881);
    assert_eq!(
        names(&fr.marker_sets),
        ms(&[("Rigid Body 1", 3), ("all", 3)])
    );
    let rb1 = [
        [-0.3015673756599426, 0.08478303998708725, 1.1143304109573364],
        [
            -0.23079043626785278,
            0.04755447059869766,
            1.1353150606155396,
        ],
        [
            -0.25711703300476074,
            -0.014958729967474937,
            1.1209092140197754,
        ],
    ];
    for (m, e) in fr.marker_sets[0].markers.iter().zip(rb1) {
        v3(*m, e);
    }
    assert_eq!(fr.legacy_markers.len(), 2);
    v3(
        fr.legacy_markers[0],
        [-0.24560749530792236, 0.1687806248664856, 1.2753326892852783],
    );
    v3(
        fr.legacy_markers[1],
        [-0.11109362542629242, 0.1273186355829239, 1.2400494813919067],
    );
    v3(fr.legacy_markers[0], [-0.2456075, 0.1687806, 1.275333]);
    assert_eq!(
        (
            fr.rigid_bodies.len(),
            fr.skeletons.len(),
            fr.labeled_markers.len()
        ),
        (1, 0, 3)
    );
    let rb = &fr.rigid_bodies[0];
    assert_eq!(rb.id, 1);
    v3(rb.position, [-0.2631579, 0.03912675, 1.123518]);
    q4(
        rb.orientation,
        [0.0002975091, -0.001479487, 0.001605488, 0.9999976],
    );
    f(rb.mean_error, 6.563962e-06);
    assert_eq!(rb.params, None, "no params in 2.5");
    rb_block(rb, [1, 2, 3], [0.024; 3]);
    let l0 = &fr.labeled_markers[0];
    assert_eq!((l0.id, l0.model_id(), l0.marker_id()), (1, 0, 1));
    v3(l0.position, [-0.3015674, 0.08478304, 1.11433]);
    f(l0.size, 0.024);
    assert_eq!((l0.params, l0.residual), (None, None));
    let l2 = &fr.labeled_markers[2];
    assert_eq!(l2.id, 3);
    v3(l2.position, [-0.257117, -0.01495873, 1.120909]);
    f(l2.size, 0.024);
    assert!(fr.force_plates.is_empty() && fr.devices.is_empty());
    f(fr.suffix.latency.expect("2.x latency"), 775.3009);
    assert_eq!(fr.suffix.timestamp, None, "2.5 has no timestamp");
    suffix_common(&fr.suffix, V2_5);
}

#[test]
fn frame_2_5_92882() {
    let fr = frame("motive-1.5.0-natnet-2.5-frame-92882.bin", V2_5);
    assert_eq!(fr.frame_number, 92882);
    assert_eq!(
        names(&fr.marker_sets),
        ms(&[("Rigid Body 1", 3), ("all", 3)])
    );
    within(
        fr.marker_sets[0].markers[0],
        [-0.3015673756599426, 0.08478303998708725, 1.1143304109573364],
        5e-5,
    );
    within(
        fr.legacy_markers[1],
        [-0.11109362542629242, 0.1273186355829239, 1.2400494813919067],
        5e-4,
    );
    let rb = &fr.rigid_bodies[0];
    v3(rb.position, [-0.263163, 0.0391349, 1.12354]);
    q4(
        rb.orientation,
        [0.0002541202, -0.001673413, 0.001637912, 0.9999973],
    );
    f(rb.mean_error, 7.470449e-06);
    rb_block(rb, [1, 2, 3], [0.024; 3]);
    v3(
        fr.labeled_markers[0].position,
        [-0.301572, 0.08478769, 1.114332],
    );
    v3(fr.legacy_markers[0], [-0.2456123, 0.1687816, 1.275344]);
    assert_eq!(
        (
            fr.rigid_bodies.len(),
            fr.skeletons.len(),
            fr.labeled_markers.len()
        ),
        (1, 0, 3)
    );
    f(fr.suffix.latency.expect("latency"), 775.3092);
    assert_eq!(fr.suffix.timestamp, None);
    suffix_common(&fr.suffix, V2_5);
}

#[test]
fn frame_2_6_23796_and_23797() {
    let fr = frame("motive-1.6b2-natnet-2.6-frame-23796.bin", V2_6);
    assert_eq!(fr.frame_number, 23796);
    assert_eq!(
        names(&fr.marker_sets),
        ms(&[("Rigid Body 1", 3), ("all", 3)])
    );
    assert_eq!(
        (
            fr.legacy_markers.len(),
            fr.rigid_bodies.len(),
            fr.skeletons.len()
        ),
        (2, 1, 0)
    );
    let rb = &fr.rigid_bodies[0];
    assert_eq!((rb.id, rb.params), (1, Some(1)));
    v3(rb.position, [-0.2632099, 0.03922464, 1.124788]);
    q4(
        rb.orientation,
        [0.0001508231, 0.001446682, 0.002880984, 0.9999948],
    );
    f(rb.mean_error, 0.0002414088);
    rb_block(rb, [1, 2, 3], [0.024; 3]);
    assert_eq!(
        fr.labeled_markers
            .iter()
            .map(|m| (m.id, m.params))
            .collect::<Vec<_>>(),
        [(1, Some(2)), (2, Some(2)), (3, Some(2))]
    );
    assert!(fr
        .labeled_markers
        .iter()
        .all(|m| m.point_cloud_solved() && m.residual.is_none()));
    v3(
        fr.labeled_markers[0].position,
        [-0.3016141, 0.08486561, 1.11582],
    );
    f(fr.labeled_markers[0].size, 0.024);
    v3(
        fr.labeled_markers[2].position,
        [-0.2571622, -0.01487271, 1.122154],
    );
    v3(fr.legacy_markers[0], [-0.115097, 0.1194568, 1.232848]);
    f(fr.suffix.latency.expect("latency"), 199.6649);
    assert_eq!(
        fr.suffix.timestamp,
        Some(199.6648712158203),
        "f32 timestamp widened exactly"
    );
    suffix_common(&fr.suffix, V2_6);

    let fr = frame("motive-1.6b2-natnet-2.6-frame-23797.bin", V2_6);
    assert_eq!(fr.frame_number, 23797);
    let rb = &fr.rigid_bodies[0];
    v3(rb.position, [-0.2632152, 0.03922501, 1.124792]);
    q4(
        rb.orientation,
        [0.0002111075, 0.001203491, 0.002894465, 0.9999951],
    );
    f(rb.mean_error, 0.0002476101);
    assert_eq!(rb.params, Some(1));
    v3(
        fr.labeled_markers[0].position,
        [-0.3016052, 0.08486281, 1.115814],
    );
    assert_eq!(fr.labeled_markers[0].params, Some(2));
    v3(fr.legacy_markers[0], [-0.1150971, 0.1194518, 1.232843]);
    f(fr.suffix.latency.expect("latency"), 199.6733);
    assert_eq!(fr.suffix.timestamp, Some(199.6732635498047));
    suffix_common(&fr.suffix, V2_6);
}

#[test]
fn frame_2_7_411213_and_411214() {
    let fr = frame("motive-1.7.2-natnet-2.7-frame-411213.bin", V2_7);
    assert_eq!(fr.frame_number, 411213);
    assert_eq!(
        names(&fr.marker_sets),
        ms(&[("Rigid Body 1", 3), ("all", 3)])
    );
    for (m, e) in fr.marker_sets[0].markers.iter().zip([
        [-0.053690, 0.099419, -1.398518],
        [0.047905, 0.115714, -1.436263],
        [0.023839, 0.072290, -1.388070],
    ]) {
        within(*m, e, 5e-5);
    }
    within(fr.legacy_markers[0], [-0.254053, 0.055445, -1.432309], 5e-4);
    within(fr.legacy_markers[1], [-0.281266, 0.049510, -1.421349], 5e-4);
    assert_eq!(
        (
            fr.legacy_markers.len(),
            fr.rigid_bodies.len(),
            fr.skeletons.len()
        ),
        (2, 1, 0)
    );
    assert_eq!(fr.labeled_markers.len(), 3);
    let rb = &fr.rigid_bodies[0];
    assert_eq!((rb.id, rb.params), (1, Some(1)));
    v3(rb.position, [0.006019631, 0.09580755, -1.407597]);
    q4(
        rb.orientation,
        [-0.000206474, -0.0002336326, 5.610859e-05, 1.0],
    );
    f(rb.mean_error, 2.1634e-05);
    rb_block(rb, [1, 2, 3], [0.024; 3]);
    let l0 = &fr.labeled_markers[0];
    assert_eq!((l0.id, l0.params), (1, Some(2)));
    v3(l0.position, [-0.05368434, 0.0994262, -1.398537]);
    f(l0.size, 0.024);
    assert_eq!(fr.labeled_markers[2].id, 3);
    v3(
        fr.labeled_markers[2].position,
        [0.02384026, 0.07228099, -1.388029],
    );
    v3(fr.legacy_markers[0], [-0.2540554, 0.05544254, -1.432318]);
    f(fr.suffix.latency.expect("latency"), 3426.775);
    d(fr.suffix.timestamp, 3426.775);
    suffix_common(&fr.suffix, V2_7);
    assert!(fr.force_plates.is_empty());

    let fr = frame("motive-1.7.2-natnet-2.7-frame-411214.bin", V2_7);
    assert_eq!(fr.frame_number, 411214);
    let rb = &fr.rigid_bodies[0];
    v3(rb.position, [0.006020258, 0.0958073, -1.40759]);
    q4(
        rb.orientation,
        [-3.361273e-05, -9.215839e-05, 1.590383e-05, 1.0],
    );
    f(rb.mean_error, 6.079674e-06);
    assert_eq!(rb.params, Some(1));
    v3(
        fr.labeled_markers[0].position,
        [-0.0536919, 0.0994208, -1.398502],
    );
    v3(fr.legacy_markers[0], [-0.2540504, 0.055453, -1.432361]);
    f(fr.suffix.latency.expect("latency"), 3426.783);
    assert_eq!(fr.suffix.timestamp, Some(3426.7833333333333));
    suffix_common(&fr.suffix, V2_7);
}

#[test]
fn frame_2_9_11823217_and_11823218() {
    let bytes = load("motive-1.9.0-natnet-2.9-frame-11823217.bin");
    let view = FrameOfData::parse(&bytes, V2_9).expect("parses");
    assert_eq!(
        view.section(Section::ForcePlates).state,
        SectionState::Parsed,
        "force-plate section present"
    );
    assert_eq!(view.section(Section::Devices).state, SectionState::Absent);
    let fr = frame("motive-1.9.0-natnet-2.9-frame-11823217.bin", V2_9);
    assert_eq!(fr.frame_number, 11823217);
    assert_eq!(names(&fr.marker_sets), ms(&[("Triangle", 3), ("all", 3)]));
    for (m, e) in fr.marker_sets[0].markers.iter().zip([
        [0.344206, 0.015133, 0.150544],
        [0.193836, 0.015162, 0.155252],
        [0.200077, 0.016285, 0.355402],
    ]) {
        within(*m, e, 5e-5);
    }
    assert_eq!(
        (
            fr.legacy_markers.len(),
            fr.rigid_bodies.len(),
            fr.skeletons.len()
        ),
        (0, 1, 0)
    );
    assert_eq!((fr.labeled_markers.len(), fr.force_plates.len()), (3, 0));
    let rb = &fr.rigid_bodies[0];
    assert_eq!((rb.id, rb.params), (2, Some(1)));
    v3(rb.position, [0.2453393, 0.01696024, 0.2201604]);
    q4(
        rb.orientation,
        [0.00191511, -0.01606712, -0.0002865654, -0.999869],
    );
    f(rb.mean_error, 0.0001156181);
    rb_block(rb, [1, 2, 3], [0.0222633, 0.02088694, 0.02232166]);
    let ids: Vec<_> = fr
        .labeled_markers
        .iter()
        .map(|m| (m.id, m.model_id(), m.marker_id(), m.params))
        .collect();
    assert_eq!(
        ids,
        [
            (131073, 2, 1, Some(10)),
            (131074, 2, 2, Some(10)),
            (131075, 2, 3, Some(10))
        ]
    );
    assert!(fr
        .labeled_markers
        .iter()
        .all(|m| m.point_cloud_solved() && m.has_model()));
    v3(
        fr.labeled_markers[0].position,
        [0.3442065, 0.01513304, 0.1505443],
    );
    f(fr.labeled_markers[0].size, 0.0222633);
    v3(
        fr.labeled_markers[2].position,
        [0.2000769, 0.01628556, 0.3554022],
    );
    f(fr.suffix.latency.expect("latency"), 98526.8);
    assert_eq!(fr.suffix.timestamp, Some(98526.80833333333));
    suffix_common(&fr.suffix, V2_9);

    let fr = frame("motive-1.9.0-natnet-2.9-frame-11823218.bin", V2_9);
    assert_eq!(fr.frame_number, 11823218);
    let rb = &fr.rigid_bodies[0];
    assert_eq!((rb.id, rb.params), (2, Some(1)));
    v3(rb.position, [0.2453473, 0.01695398, 0.2201493]);
    q4(
        rb.orientation,
        [0.001904492, -0.01603163, -0.0002426839, -0.9998696],
    );
    f(rb.mean_error, 9.889404e-05);
    let l0 = &fr.labeled_markers[0];
    assert_eq!((l0.id, l0.params), (131073, Some(10)));
    v3(l0.position, [0.3442078, 0.01511997, 0.1505432]);
    f(l0.size, 0.02227316);
    f(fr.suffix.latency.expect("latency"), 98526.82);
    assert_eq!(fr.suffix.timestamp, Some(98526.81666666667));
    suffix_common(&fr.suffix, V2_9);
}

#[test]
fn frame_2_9_9764967_with_an_unlabeled_marker() {
    let fr = frame("motive-1.9.0-natnet-2.9-frame-9764967.bin", V2_9);
    assert_eq!(fr.frame_number, 9764967);
    assert_eq!(names(&fr.marker_sets), ms(&[("Triangle", 3), ("all", 3)]));
    for (m, e) in fr.marker_sets[0].markers.iter().zip([
        [-0.309438, 0.311235, 0.201755],
        [-0.202528, 0.266192, 0.364530],
        [-0.197157, 0.263633, 0.114435],
    ]) {
        within(*m, e, 5e-5);
    }
    assert_eq!(
        (
            fr.legacy_markers.len(),
            fr.rigid_bodies.len(),
            fr.skeletons.len()
        ),
        (1, 1, 0)
    );
    assert_eq!((fr.labeled_markers.len(), fr.force_plates.len()), (4, 0));
    within(fr.legacy_markers[0], [3.146829, 2.173529, 0.359759], 0.05);
    v3(fr.legacy_markers[0], [3.146829, 2.173529, 0.3597593]);
    let rb = &fr.rigid_bodies[0];
    assert_eq!((rb.id, rb.params), (1, Some(1)));
    v3(rb.position, [-0.2365948, 0.2806319, 0.2272029]);
    q4(
        rb.orientation,
        [-0.05969882, -0.2982837, 0.1898204, -0.9335047],
    );
    f(rb.mean_error, 9.54022e-05);
    rb_block(rb, [1, 2, 3], [0.02007434, 0.02150733, 0.02199696]);
    let l0 = &fr.labeled_markers[0];
    assert_eq!(
        (l0.id, l0.model_id(), l0.marker_id(), l0.params),
        (65537, 1, 1, Some(10))
    );
    v3(l0.position, [-0.3094385, 0.3112346, 0.2017545]);
    f(l0.size, 0.02007434);
    let l3 = &fr.labeled_markers[3];
    assert_eq!(
        (l3.id, l3.model_id(), l3.marker_id(), l3.params),
        (275, 0, 275, Some(2))
    );
    v3(l3.position, [3.146829, 2.173529, 0.3597593]);
    f(l3.size, 0.04014576);
    f(fr.suffix.latency.expect("latency"), 81374.73);
    d(fr.suffix.timestamp, 81374.725);
    suffix_common(&fr.suffix, V2_9);
}

#[test]
fn frame_2_10_109238_skeleton() {
    let fr = frame("motive-1.10-natnet-2.10-frame-109238-skeleton.bin", V2_10);
    assert_eq!(fr.frame_number, 109238);
    assert_eq!(
        names(&fr.marker_sets),
        ms(&[("RigidBody 1", 3), ("Karlie", 37), ("all", 40)])
    );
    v3(fr.marker_sets[0].markers[0], [1.440307, 1.25707, 1.667274]);
    assert_eq!(fr.legacy_markers.len(), 4);
    v3(fr.legacy_markers[0], [0.6741301, 0.06753029, 0.3410384]);
    assert_eq!(fr.rigid_bodies.len(), 1);
    let rb = &fr.rigid_bodies[0];
    assert_eq!((rb.id, rb.params), (1, Some(0)));
    v3(rb.position, [1.380079, 1.214615, 1.624179]);
    within(rb.position, [1.38, 1.21, 1.62], 0.005);
    q4(
        rb.orientation,
        [-0.7424381, 0.5070063, 0.1223436, -0.420431],
    );
    within(rb.orientation, [-0.74, 0.51, 0.12, -0.42], 0.005);
    assert_eq!(rb.mean_error, 0.0);
    rb_block(rb, [1, 2, 3], [0.0; 3]);
    let view_bytes = load("motive-1.10-natnet-2.10-frame-109238-skeleton.bin");
    let view = FrameOfData::parse(&view_bytes, V2_10).expect("parses");
    assert_eq!(
        view.rigid_bodies().next().and_then(|r| r.tracking_valid()),
        Some(false),
        "not tracking-valid"
    );

    assert_eq!(fr.skeletons.len(), 1);
    let sk = &fr.skeletons[0];
    assert_eq!((sk.id, sk.bones.len()), (4, 21));
    let low: Vec<i32> = sk.bones.iter().map(|b| b.id & 0xFFFF).collect();
    assert_eq!(
        low,
        [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 18, 19, 20, 17, 21]
    );
    assert!(sk
        .bones
        .iter()
        .all(|b| b.id >> 16 == 4 && b.markers.is_empty() && b.params == Some(0)));
    let b0 = &sk.bones[0];
    assert_eq!(b0.id, 262145);
    v3(b0.position, [0.4961466, 0.854421, 0.4253058]);
    within(b0.position, [0.50, 0.85, 0.43], 0.005);
    q4(
        b0.orientation,
        [0.02249856, 0.7997181, 0.01059603, 0.5998604],
    );
    within(b0.orientation, [0.02, 0.80, 0.01, 0.60], 0.005);
    let b20 = &sk.bones[20];
    assert_eq!(b20.id, 262165);
    v3(b20.position, [-0.0, -0.05706526, 0.1316891]);
    within(b20.position, [-0.00, -0.06, 0.13], 0.005);
    within(b20.orientation, [-0.00, 0.00, 0.00, -1.00], 0.005);
    for (i, b) in sk.bones.iter().enumerate() {
        match i {
            18 => assert!(
                b.mean_error.is_nan(),
                "bone[18] mean error is NaN (pitfall 21)"
            ),
            20 => f(b.mean_error, -1.0027670e+32),
            // The README prints these as 0; bone[0] actually holds 2.97e-35 (zero to print precision).
            _ => assert!(b.mean_error.abs() < 1e-30, "bone[{i}] {}", b.mean_error),
        }
    }

    assert_eq!(fr.labeled_markers.len(), 44);
    assert!(fr
        .labeled_markers
        .iter()
        .all(|m| m.params == Some(2) && m.point_cloud_solved()));
    let l0 = &fr.labeled_markers[0];
    assert_eq!((l0.id, l0.model_id(), l0.marker_id()), (262149, 4, 5));
    v3(l0.position, [0.5439928, 0.9343385, 0.2837324]);
    within(l0.position, [0.54, 0.93, 0.28], 0.005);
    f(l0.size, 0.02173636);
    let l43 = &fr.labeled_markers[43];
    assert_eq!((l43.id, l43.model_id(), l43.marker_id()), (7637, 0, 7637));
    v3(l43.position, [1.125723, 1.478448, 1.421053]);
    within(l43.position, [1.13, 1.48, 1.42], 0.005);
    f(l43.size, 0.0109688);
    assert!(fr.force_plates.is_empty());
    f(fr.suffix.latency.expect("latency"), 1.249049);
    assert_eq!(fr.suffix.timestamp, Some(910.3166666666666));
    suffix_common(&fr.suffix, V2_10);
}

#[test]
fn frame_3_0_162734() {
    let bytes = load("motive-2.1.0-natnet-3.0-frame-162734.bin");
    assert_eq!(bytes.len(), 336);
    let fr = frame("motive-2.1.0-natnet-3.0-frame-162734.bin", V3_0);
    assert_eq!(fr.frame_number, 162734);
    assert!(fr.marker_sets.is_empty());
    assert_eq!(
        (
            fr.legacy_markers.len(),
            fr.rigid_bodies.len(),
            fr.skeletons.len()
        ),
        (5, 1, 0)
    );
    let rb = &fr.rigid_bodies[0];
    assert_eq!((rb.id, rb.params), (2, Some(1)));
    assert!(rb.markers.is_empty(), "no marker block from 3.0");
    v3(rb.position, [0.1744466, 1.4471314, -0.7343040]);
    q4(
        rb.orientation,
        [-0.05459423, 0.5099482, 0.04370357, -0.8573577],
    );
    f(rb.mean_error, 0.0005152203);
    assert_eq!(fr.labeled_markers.len(), 6);
    for (i, m) in fr.labeled_markers[..5].iter().enumerate() {
        assert_eq!(
            (m.id, m.model_id(), usize::from(m.marker_id()), m.params),
            (131073 + i as u32, 2, i + 1, Some(10))
        );
        assert_eq!(
            m.position, fr.legacy_markers[i],
            "legacy list = labeled RB markers (pitfall 20)"
        );
    }
    let l0 = &fr.labeled_markers[0];
    v3(l0.position, [0.1272162, 1.5050275, -0.8858284]);
    f(l0.size, 0.02143982);
    f(l0.residual.expect("3.0 residual"), 0.0002074828);
    assert!(l0.point_cloud_solved() && l0.has_model() && !l0.unlabeled() && !l0.occluded());
    let l5 = &fr.labeled_markers[5];
    assert_eq!(
        (l5.model_id(), l5.marker_id(), l5.params),
        (0, 50007, Some(18))
    );
    v3(l5.position, [0.1708117, 1.5076591, -0.8402346]);
    f(l5.size, 0.02015734);
    f(l5.residual.expect("residual"), 0.0005593782);
    assert!(l5.point_cloud_solved() && l5.unlabeled() && !l5.has_model());
    assert!(fr.force_plates.is_empty() && fr.devices.is_empty());
    let s = &fr.suffix;
    assert_eq!(s.latency, None);
    assert_eq!(s.timestamp, Some(1356.1166666666666));
    d(s.timestamp, 1356.117);
    assert_eq!(s.camera_mid_exposure, Some(1_416_497_730_518));
    assert_eq!(s.camera_data_received, Some(1_416_497_745_808));
    assert_eq!(s.transmit, Some(1_416_497_748_722));
    assert_eq!(
        (s.precision_timestamp_secs, s.precision_timestamp_frac),
        (None, None)
    );
    suffix_common(s, V3_0);
    let (sw, sys) = s.latencies(3_312_787).expect("ticks present");
    assert!((sw * 1e3 - 0.880).abs() < 0.0005, "software latency {sw}");
    assert!((sys - 0.005495071).abs() < 1e-9, "system latency {sys}");
    // Fast flag peek agrees with the full decode.
    assert_eq!(FrameOfData::peek_params(&bytes, V3_0), Some(0));
}

#[test]
fn frame_3_0_163251_last_of_session() {
    let fr = frame("motive-2.1.0-natnet-3.0-frame-163251.bin", V3_0);
    assert_eq!(fr.frame_number, 163251);
    let rb = &fr.rigid_bodies[0];
    assert_eq!((rb.id, rb.params), (2, Some(1)));
    v3(rb.position, [0.1744373, 1.447132, -0.7343126]);
    q4(
        rb.orientation,
        [-0.05455092, 0.509974, 0.04369679, -0.8573455],
    );
    f(rb.mean_error, 0.0005193785);
    assert_eq!(fr.labeled_markers.len(), 6);
    assert_eq!(
        (
            fr.labeled_markers[5].model_id(),
            fr.labeled_markers[5].marker_id()
        ),
        (0, 50007)
    );
    let s = &fr.suffix;
    d(s.timestamp, 1360.425);
    assert_eq!(
        (s.camera_mid_exposure, s.camera_data_received, s.transmit),
        (
            Some(1_416_512_003_288),
            Some(1_416_512_018_346),
            Some(1_416_512_020_673)
        )
    );
    suffix_common(s, V3_0);
}

#[test]
fn frame_3_0_269007_occluded() {
    let fr = frame("motive-2.x-natnet-3.0-frame-269007-occluded.bin", V3_0);
    assert_eq!(fr.frame_number, 269007);
    assert_eq!(names(&fr.marker_sets), ms(&[("FakeTree", 5), ("all", 5)]));
    let fake_tree = [
        [-0.1684834212064743, 0.2831866443157196, 0.4908055067062378],
        [-0.13990189135074615, 0.4736242890357971, 0.4416866898536682],
        [-0.12027807533740997, 0.18182460963726044, 0.462637722492218],
        [-0.24141907691955566, 0.2144920825958252, 0.4675152003765106],
        [
            -0.10057533532381058,
            0.26159632205963135,
            0.49067628383636475,
        ],
    ];
    for (m, e) in fr.marker_sets[0].markers.iter().zip(fake_tree) {
        v3(*m, e);
    }
    assert_eq!((fr.legacy_markers.len(), fr.rigid_bodies.len()), (0, 1));
    let rb = &fr.rigid_bodies[0];
    assert_eq!((rb.id, rb.params), (7, Some(1)));
    v3(rb.position, [-0.1541316, 0.2829448, 0.4706643]);
    q4(
        rb.orientation,
        [-0.0003339289, -0.0001482128, 0.005248576, -0.9999862],
    );
    f(rb.mean_error, 6.208817e-09);
    let lm: Vec<_> = fr
        .labeled_markers
        .iter()
        .map(|m| (m.model_id(), m.marker_id(), m.params))
        .collect();
    assert_eq!(
        lm,
        [
            (7, 2, Some(11)),
            (7, 3, Some(10)),
            (7, 4, Some(10)),
            (7, 5, Some(10))
        ]
    );
    let l0 = &fr.labeled_markers[0];
    assert_eq!(l0.id, 458754);
    assert!(l0.occluded());
    v3(l0.position, [-0.1399019, 0.4736243, 0.4416867]);
    f(l0.size, 0.02082804);
    f(l0.residual.expect("residual"), 5.088583e-05);
    let l3 = &fr.labeled_markers[3];
    assert_eq!(l3.id, 458757);
    v3(l3.position, [-0.1005753, 0.2615963, 0.4906763]);
    f(l3.size, 0.02352958);
    f(l3.residual.expect("residual"), 0.0005007216);
    // Solver-replaces-occlusion: markerset positions of the occluded-frame model markers.
    for m in &fr.labeled_markers {
        let i = usize::from(m.marker_id()) - 1;
        v3(m.position, fake_tree[i]);
    }
    let s = &fr.suffix;
    d(s.timestamp, 8966.9);
    assert_eq!(
        (s.camera_mid_exposure, s.camera_data_received, s.transmit),
        (
            Some(8_642_283_567_331),
            Some(8_642_283_582_567),
            Some(8_642_283_586_925)
        )
    );
    suffix_common(s, V3_0);
}

// ---------------------------------------------------------------------------------------------
// Model definitions
// ---------------------------------------------------------------------------------------------

const BONES: [&str; 21] = [
    "Hip",
    "Ab",
    "Chest",
    "Neck",
    "Head",
    "LShoulder",
    "LUArm",
    "LFArm",
    "LHand",
    "RShoulder",
    "RUArm",
    "RFArm",
    "RHand",
    "LThigh",
    "LShin",
    "LFoot",
    "RThigh",
    "RShin",
    "RFoot",
    "LToe",
    "RToe",
];
/// (id, parent) of the bones in wire order; shared by both captured skeletons.
const BONE_TREE: [(i32, i32); 21] = [
    (1, 0),
    (2, 1),
    (3, 2),
    (4, 3),
    (5, 4),
    (6, 3),
    (7, 6),
    (8, 7),
    (9, 8),
    (10, 3),
    (11, 10),
    (12, 11),
    (13, 12),
    (14, 1),
    (15, 14),
    (16, 15),
    (18, 1),
    (19, 18),
    (20, 19),
    (17, 16),
    (21, 20),
];
const SKELETON_MARKERS: [&str; 37] = [
    "WaistLFront",
    "WaistRFront",
    "WaistLBack",
    "WaistRBack",
    "BackTop",
    "Chest",
    "BackLeft",
    "BackRight",
    "HeadTop",
    "HeadFront",
    "HeadSide",
    "LShoulderBack",
    "LShoulderTop",
    "LElbowOut",
    "LUArmHigh",
    "LHandOut",
    "LWristOut",
    "LWristIn",
    "RShoulderBack",
    "RShoulderTop",
    "RElbowOut",
    "RUArmHigh",
    "RHandOut",
    "RWristOut",
    "RWristIn",
    "LKneeOut",
    "LThigh",
    "LAnkleOut",
    "LShin",
    "LToeOut",
    "LToeIn",
    "RKneeOut",
    "RThigh",
    "RAnkleOut",
    "RShin",
    "RToeOut",
    "RToeIn",
];

fn strs(v: &[Name]) -> Vec<String> {
    v.iter().map(|n| n.to_lossy().into_owned()).collect()
}

fn numbered(prefix: &str, n: usize) -> Vec<String> {
    (1..=n).map(|i| format!("{prefix}{i}")).collect()
}

fn modeldef(name: &str, v: Version) -> ModelDefRepr {
    let bytes = load(name);
    let view = ModelDefView::parse(&bytes, v).unwrap_or_else(|e| panic!("{name}: {e}"));
    let repr = view.to_repr();
    assert_eq!(view.len(), repr.descriptions.len());
    assert_eq!(repr.buffer_len(), bytes.len());
    repr
}

#[track_caller]
fn check_skeleton(s: &SkeletonDesc, name: &str, id: i32, v: Version) {
    assert_eq!((s.name.to_lossy(), s.id), (name.into(), id));
    assert_eq!(s.bones.len(), 21);
    for ((b, suffix), (bid, parent)) in s.bones.iter().zip(BONES).zip(BONE_TREE) {
        assert_eq!(b.name.to_lossy(), format!("{name}_{suffix}"));
        assert_eq!((b.id, b.parent_id), (bid, parent), "{suffix}");
        assert!(
            b.markers.is_empty(),
            "3.0 bones carry nMarkers = 0; 2.x none"
        );
        assert_eq!(b.rotation_offset, None);
    }
    let _ = v;
}

#[test]
fn modeldef_2_10_skeleton() {
    let md = modeldef("motive-1.10-natnet-2.10-modeldef-skeleton.bin", V2_10);
    let kinds: Vec<i32> = md.descriptions.iter().map(Description::kind).collect();
    assert_eq!(
        kinds,
        [1, 0, 2, 0, 0],
        "rigidbody, markerset, skeleton, markerset, markerset"
    );
    let Description::RigidBody(rb) = &md.descriptions[0] else {
        panic!("rigid body")
    };
    assert_eq!(
        (rb.name.to_lossy(), rb.id, rb.parent_id, rb.offset),
        ("RigidBody 1".into(), 1, -1, [0.0; 3])
    );
    assert!(rb.markers.is_empty(), "2.x: no marker arrays");
    let Description::MarkerSet(m) = &md.descriptions[1] else {
        panic!("markerset")
    };
    assert_eq!(m.name.to_lossy(), "RigidBody 1");
    assert_eq!(strs(&m.marker_names), numbered("Marker", 3));
    let Description::Skeleton(s) = &md.descriptions[2] else {
        panic!("skeleton")
    };
    check_skeleton(s, "Karlie", 4, V2_10);
    v3(s.bones[0].offset, [0.0, 0.8120825, 0.0]);
    v3(s.bones[20].offset, [0.0, -0.05706526, 0.1316891]);
    let Description::MarkerSet(m) = &md.descriptions[3] else {
        panic!("markerset")
    };
    let karlie: Vec<String> = SKELETON_MARKERS
        .iter()
        .map(|n| format!("Karlie_{n}"))
        .collect();
    assert_eq!(m.name.to_lossy(), "Karlie");
    assert_eq!(strs(&m.marker_names), karlie);
    let Description::MarkerSet(m) = &md.descriptions[4] else {
        panic!("markerset")
    };
    assert_eq!(m.name.to_lossy(), "all");
    let mut all = numbered("RigidBody 1_", 3);
    all.extend(karlie);
    assert_eq!(strs(&m.marker_names), all);
}

#[test]
fn modeldef_3_0_racequad() {
    let md = modeldef("motive-2.1.0-natnet-3.0-modeldef.bin", V3_0);
    assert_eq!(md.descriptions.len(), 3);
    let Description::RigidBody(rb) = &md.descriptions[0] else {
        panic!("rigid body")
    };
    assert_eq!(
        (rb.name.to_lossy(), rb.id, rb.parent_id, rb.offset),
        ("RaceQuad".into(), 2, -1, [0.0; 3])
    );
    let expected = [
        [0.16115899, 0.0350516, -0.0321813],
        [-0.030819, 0.0397819, -0.0219901],
        [0.18753099, -0.0333833, 0.148081],
        [-0.0748715, 6.68607e-05, 0.0329233],
        [-0.0580382, -0.0319419, -0.136807],
    ];
    assert_eq!(rb.markers.len(), 5);
    for (m, e) in rb.markers.iter().zip(expected) {
        v3(m.position, e);
        assert_eq!((m.required_label, &m.name), (0, &None));
    }
    let Description::MarkerSet(m) = &md.descriptions[1] else {
        panic!("markerset")
    };
    assert_eq!(
        (m.name.to_lossy(), strs(&m.marker_names)),
        ("RaceQuad".into(), numbered("Marker", 5))
    );
    let Description::MarkerSet(m) = &md.descriptions[2] else {
        panic!("markerset")
    };
    assert_eq!(
        (m.name.to_lossy(), strs(&m.marker_names)),
        ("all".into(), numbered("RaceQuad_", 5))
    );
}

#[test]
fn modeldef_3_0_skeleton_bones_carry_marker_count() {
    let md = modeldef("motive-2.1.x-natnet-3.0-modeldef-skeleton.bin", V3_0);
    assert_eq!(md.descriptions.len(), 3);
    let Description::Skeleton(s) = &md.descriptions[0] else {
        panic!("skeleton")
    };
    check_skeleton(s, "Skeleton 002", 3, V3_0);
    v3(s.bones[0].offset, [-0.0, 0.8175495, 0.0]);
    v3(s.bones[20].offset, [-0.0, -0.05691593, 0.1313445]);
    for (i, name) in [(1, "Skeleton 002"), (2, "all")] {
        let Description::MarkerSet(m) = &md.descriptions[i] else {
            panic!("markerset")
        };
        assert_eq!(m.name.to_lossy(), name);
        assert_eq!(strs(&m.marker_names), SKELETON_MARKERS);
    }
    // PacketClient 3.0/3.1 omit the bone marker count (pitfall 5): decoding without it must fail.
    let b = load("motive-2.1.x-natnet-3.0-modeldef-skeleton.bin");
    assert!(ModelDefView::parse(&b, V2_10).is_err());
}

#[test]
fn modeldef_3_0_cameras() {
    let md = modeldef("motive-2.x-natnet-3.0-modeldef-cameras.bin", V3_0);
    let kinds: Vec<i32> = md.descriptions.iter().map(Description::kind).collect();
    assert_eq!(kinds, [1, 0, 0, 5, 5, 5, 5]);
    let Description::RigidBody(rb) = &md.descriptions[0] else {
        panic!("rigid body")
    };
    assert_eq!(
        (rb.name.to_lossy(), rb.id, rb.parent_id),
        ("crossbow".into(), 54, -1)
    );
    assert_eq!(rb.markers.len(), 7);
    v3(
        rb.markers[0].position,
        [-0.2935349, -0.01438604, -0.09222764],
    );
    assert!(rb.markers.iter().all(|m| m.required_label == 0));
    let Description::MarkerSet(m) = &md.descriptions[1] else {
        panic!("markerset")
    };
    assert_eq!(
        (m.name.to_lossy(), strs(&m.marker_names)),
        ("crossbow".into(), numbered("Marker", 7))
    );
    let Description::MarkerSet(m) = &md.descriptions[2] else {
        panic!("markerset")
    };
    assert_eq!(
        (m.name.to_lossy(), strs(&m.marker_names)),
        ("all".into(), numbered("crossbow_", 7))
    );
    let cams = [
        (
            "Prime 13 #28108",
            [-1.685801, 2.582136, -3.473136],
            [0.0703116, 0.9203402, 0.2234711, -0.3131945],
        ),
        (
            "Prime 13 #28107",
            [2.915083, 2.561121, -3.361099],
            [-0.05676088, 0.9257355, 0.2065958, 0.311625],
        ),
        (
            "Prime 13 #28105",
            [2.853687, 2.593208, 3.628437],
            [-0.2954298, 0.3569835, 0.1149278, 0.8786784],
        ),
        (
            "Prime 13 #28106",
            [-1.763458, 2.647684, 3.778315],
            [-0.2455867, -0.2883236, -0.08305502, 0.9217693],
        ),
    ];
    for (desc, (name, pos, quat)) in md.descriptions[3..].iter().zip(cams) {
        let Description::Camera(c) = desc else {
            panic!("camera")
        };
        assert_eq!(c.name.to_lossy(), name);
        v3(c.position, pos);
        q4(c.orientation, quat);
    }
}

#[test]
fn owned_messages_serialize_to_json_for_inspect() {
    let b = load("motive-1.10-natnet-2.10-frame-109238-skeleton.bin");
    let json =
        serde_json::to_value(Message::parse(&b, V2_10).expect("parses")).expect("serializes");
    assert_eq!(json["message"], "FrameOfData");
    assert_eq!(json["body"]["frame_number"], 109238);
    assert_eq!(json["body"]["version"]["minor"], 10);
    assert_eq!(
        json["body"]["marker_sets"][1]["name"], "Karlie",
        "names as (lossy) strings"
    );
    assert!(
        json["body"]["skeletons"][0]["bones"][18]["mean_error"].is_null(),
        "NaN becomes null"
    );
    let b = load("motive-2.1.0-natnet-3.0-response-framerate.bin");
    let json = serde_json::to_value(Message::parse(&b, V3_0).expect("parses")).expect("serializes");
    assert_eq!(json["body"]["Value"]["f32"], 120.0);
}
