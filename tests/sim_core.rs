//! The sans-IO NatNet server core, in memory: every answer is parsed back with the wire layer's
//! parser, for 2.x, 3.0 and 4.x servers. No sockets, no sleeping: time is an argument.

use std::net::{Ipv4Addr, SocketAddr};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use facebridge::sim::natnet::{
    OcclusionStyle, ServerConfig, ServerCore, Stamp, FACE_MARKER_SET, FACE_MODEL_ID,
    HEAD_RIGID_BODY, HEAD_RIGID_BODY_ID, TICKS_PER_SECOND,
};
use facebridge::sim::performance::{Performance, PerformanceConfig};
use facebridge::wire::natnet::{
    marker_flags, Connect, Description, EchoRequest, FrameOfData, Message, MessageId, ModelDefRepr,
    Packet, Request, ResponseView, ServerInfoView, Version, MAX_PACKET_SIZE, SENDER_LEN,
    SERVER_INFO_EXT_LEN,
};

const VERSIONS: [Version; 6] = [
    Version::new(2, 5),
    Version::new(2, 9),
    Version::new(2, 10),
    Version::new(3, 0),
    Version::new(4, 1),
    Version::new(4, 3),
];

fn performance(config: PerformanceConfig) -> Performance {
    static BASE: OnceLock<Performance> = OnceLock::new();
    let base = BASE.get_or_init(|| Performance::load_ict(PerformanceConfig::default()).unwrap());
    if base.config() == &config {
        base.clone()
    } else {
        Performance::load_ict(config).unwrap()
    }
}

fn core(version: Version) -> ServerCore {
    let config = ServerConfig {
        version,
        data_port: 1511,
        ..ServerConfig::default()
    };
    ServerCore::new(config, performance(PerformanceConfig::default())).unwrap()
}

fn client() -> SocketAddr {
    SocketAddr::from((Ipv4Addr::LOCALHOST, 50_000))
}

struct Session {
    core: ServerCore,
    t0: Instant,
    out: Vec<u8>,
}

impl Session {
    fn new(core: ServerCore) -> Self {
        Session {
            core,
            t0: Instant::now(),
            out: vec![0; MAX_PACKET_SIZE],
        }
    }
    fn stamp(&self, ms: u64) -> Stamp {
        Stamp {
            instant: self.t0 + Duration::from_millis(ms),
            ticks: 1_700_000_000 * TICKS_PER_SECOND + ms * 1_000_000,
        }
    }
    /// Sends `msg` from `from` at `ms` and returns the reply bytes.
    fn send(&mut self, ms: u64, from: SocketAddr, msg: &Message) -> Option<Vec<u8>> {
        let mut buf = vec![0; msg.buffer_len()];
        let n = msg.emit(&mut buf).unwrap();
        let now = self.stamp(ms);
        self.core
            .handle_datagram(now, from, &buf[..n], &mut self.out)
            .map(|len| self.out[..len].to_vec())
    }
}

#[test]
fn connect_answers_server_info_sized_by_version() {
    for v in VERSIONS {
        let mut s = Session::new(core(v));
        // Every client generation's connect shape (§3.2) gets the same answer.
        for (i, connect) in [
            Connect::Empty,
            Connect::natnetlib([v.major, v.minor, 0, 0]),
            Connect::v4(None, false),
        ]
        .into_iter()
        .enumerate()
        {
            let from = SocketAddr::from((Ipv4Addr::LOCALHOST, 50_000 + i as u16));
            let reply = s.send(0, from, &Message::Connect(connect)).expect("reply");
            let info = ServerInfoView::parse(&reply).unwrap();
            assert_eq!(info.bitstream_version(), v);
            assert_eq!(info.sender.name(), b"facebridge-sim");
            if v >= Version::new(3, 0) {
                assert_eq!(reply.len(), 4 + SERVER_INFO_EXT_LEN, "{v}");
                let ext = info.ext.expect("3.0+ extension");
                assert_eq!(ext.high_res_clock_frequency, TICKS_PER_SECOND);
                assert_eq!(ext.data_port, 1511);
                assert!(ext.is_multicast);
                assert_eq!(ext.multicast_group, [239, 255, 42, 99]);
            } else {
                assert_eq!(reply.len(), 4 + SENDER_LEN, "{v}");
                assert!(info.ext.is_none());
            }
        }
        assert_eq!(s.core.clients().len(), 3, "{v}");
        assert_eq!(s.core.stats().connects, 3);
    }
}

#[test]
fn discovery_is_answered_from_3_0_only() {
    for v in VERSIONS {
        let mut s = Session::new(core(v));
        let reply = s.send(
            0,
            client(),
            &Message::Discovery(Connect::natnetlib([3, 0, 0, 0])),
        );
        if v >= Version::new(3, 0) {
            let reply = reply.expect("reply");
            let info = ServerInfoView::parse(&reply).unwrap();
            assert_eq!(info.bitstream_version(), v);
            assert_eq!(s.core.stats().discoveries, 1);
        } else {
            assert!(reply.is_none(), "{v}: a 2.x server knows no discovery");
            assert_eq!(s.core.stats().ignored, 1);
        }
        // Discovery does not subscribe anyone to frames.
        assert!(s.core.clients().is_empty());
    }
}

#[test]
fn model_definitions_name_the_face_markers() {
    let labels = performance(PerformanceConfig::default())
        .marker_labels()
        .to_vec();
    assert_eq!(labels.len(), 33);
    assert!(labels.iter().all(|l| l.starts_with("Face_")), "{labels:?}");
    for v in VERSIONS {
        let mut s = Session::new(core(v));
        let reply = s
            .send(0, client(), &Message::RequestModelDef)
            .expect("reply");
        let defs = ModelDefRepr::parse(&reply, v).unwrap();
        let names = |d: &Description| match d {
            Description::MarkerSet(m) => Some((
                m.name.to_string(),
                m.marker_names
                    .iter()
                    .map(|n| n.to_string())
                    .collect::<Vec<_>>(),
            )),
            _ => None,
        };
        let sets: Vec<_> = defs.descriptions.iter().filter_map(names).collect();
        assert_eq!(sets.len(), 2, "{v}");
        assert_eq!(sets[0].0, FACE_MARKER_SET);
        assert_eq!(sets[0].1, labels, "{v}");
        assert_eq!(sets[1].0, "all");
        assert_eq!(sets[1].1, labels);
        let rb = defs
            .descriptions
            .iter()
            .find_map(|d| match d {
                Description::RigidBody(rb) => Some(rb),
                _ => None,
            })
            .expect("Head rigid body");
        assert_eq!(rb.name.to_string(), HEAD_RIGID_BODY);
        assert_eq!(rb.id, HEAD_RIGID_BODY_ID);
        if v >= Version::new(3, 0) {
            // Stable feature points: 3 forehead, 2 temples, nose bridge, nose tip, subnasale.
            assert_eq!(rb.markers.len(), 8, "{v}");
        }
        if v >= Version::new(4, 0) {
            assert_eq!(
                rb.markers[0].name.as_ref().map(|n| n.to_string()),
                Some("Face_ForeheadC".to_string())
            );
        }
        assert_eq!(s.core.stats().model_defs, 1);
    }
}

#[test]
fn keepalive_keeps_a_client_and_silence_drops_it() {
    for v in VERSIONS {
        let mut s = Session::new(core(v));
        let a = SocketAddr::from((Ipv4Addr::LOCALHOST, 50_001));
        let b = SocketAddr::from((Ipv4Addr::LOCALHOST, 50_002));
        s.send(0, a, &Message::Connect(Connect::Empty));
        s.send(0, b, &Message::Connect(Connect::Empty));
        assert_eq!(s.core.clients().len(), 2);
        // Default timeout 3 s: `a` keeps alive every second, `b` goes quiet.
        for sec in 1..=5u64 {
            assert!(s.send(sec * 1000, a, &Message::KeepAlive).is_none());
            let now = s.stamp(sec * 1000).instant;
            s.core.handle_timeout(now);
        }
        let left: Vec<_> = s.core.clients().iter().map(|c| c.addr).collect();
        assert_eq!(left, vec![a], "{v}");
        assert_eq!(s.core.stats().keepalives, 5);
        assert_eq!(s.core.stats().clients_timed_out, 1);
        assert_eq!(
            s.core.poll_timeout(),
            Some(s.stamp(5000).instant + Duration::from_secs(3))
        );
        // An explicit disconnect forgets it at once.
        s.send(5500, a, &Message::Disconnect);
        assert!(s.core.clients().is_empty());
        assert_eq!(s.core.stats().clients_disconnected, 1);
    }
}

#[test]
fn echo_returns_receive_ticks_from_3_0() {
    for v in VERSIONS {
        let mut s = Session::new(core(v));
        let req = Message::EchoRequest(EchoRequest {
            client_timestamp: 278_554_190,
        });
        let reply = s.send(250, client(), &req);
        if v >= Version::new(3, 0) {
            let m = Message::parse(&reply.expect("reply"), v).unwrap();
            let Message::EchoResponse(e) = m else {
                panic!("{v}: {m:?}")
            };
            assert_eq!(e.client_timestamp, 278_554_190);
            assert_eq!(e.server_ticks, s.stamp(250).ticks);
        } else {
            assert!(reply.is_none(), "{v}");
        }
    }
}

#[test]
fn requests_frame_rate_known_commands_and_unrecognized() {
    for v in VERSIONS {
        let mut s = Session::new(core(v));
        let ask = |s: &mut Session, cmd: &str| {
            s.send(0, client(), &Message::Request(Request::new(cmd)))
                .expect("every request is answered")
        };
        let r = ask(&mut s, "FrameRate");
        match ResponseView::parse(&r).unwrap() {
            ResponseView::Value(x) => assert_eq!(x.as_f32(), 240.0),
            other => panic!("{other:?}"),
        }
        let r = ask(&mut s, "UnitsToMillimeters");
        assert!(
            matches!(ResponseView::parse(&r).unwrap(), ResponseView::Value(x) if x.as_f32() == 1000.0)
        );
        let r = ask(&mut s, "AnalogSamplesPerMocapFrame");
        assert!(
            matches!(ResponseView::parse(&r).unwrap(), ResponseView::Value(x) if x.as_i32() == 0)
        );
        let r = ask(&mut s, "TestRequest");
        assert!(matches!(
            Packet::parse(&r, v).unwrap(),
            Packet::UnrecognizedRequest(p) if p.len() == SENDER_LEN
        ));
        let r = ask(&mut s, "Bitstream");
        if v.major >= 4 {
            let expected = format!("Bitstream,{}.{}", v.major, v.minor);
            assert!(
                matches!(ResponseView::parse(&r).unwrap(), ResponseView::Text(t) if t == expected.as_bytes()),
                "{v}"
            );
        } else {
            assert_eq!(
                Packet::parse(&r, v).unwrap().id(),
                MessageId::UnrecognizedRequest
            );
        }
        assert_eq!(
            s.core.stats().unrecognized_requests,
            if v.major >= 4 { 1 } else { 2 }
        );
    }
}

#[test]
fn malformed_datagrams_are_counted_and_unanswered() {
    let mut s = Session::new(core(Version::new(3, 0)));
    let now = s.stamp(0);
    for bad in [
        &[][..],
        &[0u8][..],
        &[0, 0, 5, 0][..],       // connect claiming 5 payload bytes, none present
        &[0xFF, 0x7F, 0, 0][..], // unknown id
        &[12, 0, 4, 0, 1, 2, 3, 4][..], // echo with a 4-byte payload
    ] {
        assert!(s
            .core
            .handle_datagram(now, client(), bad, &mut s.out)
            .is_none());
    }
    assert_eq!(s.core.stats().malformed, 5);
    assert!(s.core.last_error().is_some());
    assert!(s.core.clients().is_empty());
}

#[test]
fn a_short_reply_buffer_is_counted_not_a_panic() {
    let mut s = Session::new(core(Version::new(3, 0)));
    let mut buf = [0u8; 64];
    let n = Message::RequestModelDef.emit(&mut buf).unwrap();
    let mut small = [0u8; 16];
    let now = s.stamp(0);
    assert!(s
        .core
        .handle_datagram(now, client(), &buf[..n], &mut small)
        .is_none());
    assert_eq!(s.core.stats().reply_too_large, 1);
}

#[test]
fn frames_parse_in_every_version_with_the_true_markers() {
    let cfg = PerformanceConfig {
        noise_mm: 0.3,
        occlusion: 0.1,
        head_motion: true,
        seed: 7,
        ..PerformanceConfig::default()
    };
    let perf = performance(cfg);
    for style in [OcclusionStyle::Omit, OcclusionStyle::Flag] {
        for v in VERSIONS {
            let config = ServerConfig {
                version: v,
                occlusion_style: style,
                ..ServerConfig::default()
            };
            let mut core = ServerCore::new(config, perf.clone()).unwrap();
            let mut buf = vec![0u8; MAX_PACKET_SIZE];
            let mut occluded_seen = 0;
            for index in [0u64, 1, 2, 480, 12_345] {
                core.prepare_frame(index, 111, 222);
                let n = core.emit_frame(333, &mut buf).unwrap();
                let frame = FrameOfData::parse(&buf[..n], v).unwrap();
                assert_eq!(frame.frame_number(), index as i32);
                let samples = core.samples().to_vec();
                let sets: Vec<_> = frame.marker_sets().collect();
                assert_eq!(sets.len(), 2);
                assert_eq!(sets[0].name, FACE_MARKER_SET.as_bytes());
                assert_eq!(sets[1].name, b"all");
                for set in &sets {
                    let pos: Vec<_> = set.markers.iter().collect();
                    assert_eq!(pos.len(), 33);
                    for (p, s) in pos.iter().zip(&samples) {
                        let want = if s.occluded {
                            [0.0; 3]
                        } else {
                            s.position.to_array()
                        };
                        assert_eq!(*p, want);
                    }
                }
                let labeled: Vec<_> = frame.labeled_markers().collect();
                let visible = samples.iter().filter(|s| !s.occluded).count();
                occluded_seen += 33 - visible;
                match style {
                    OcclusionStyle::Omit => assert_eq!(labeled.len(), visible),
                    OcclusionStyle::Flag => assert_eq!(labeled.len(), 33),
                }
                for m in &labeled {
                    assert_eq!(m.model_id(), FACE_MODEL_ID);
                    let i = usize::from(m.marker_id()) - 1;
                    let s = &samples[i];
                    if v >= Version::new(2, 6) {
                        assert_eq!(m.occluded(), s.occluded);
                        assert!(m.has_model());
                        let want = if s.occluded {
                            marker_flags::OCCLUDED
                                | marker_flags::MODEL_SOLVED
                                | marker_flags::HAS_MODEL
                        } else {
                            marker_flags::POINT_CLOUD_SOLVED | marker_flags::HAS_MODEL
                        };
                        assert_eq!(m.params, Some(want));
                    }
                    let want = if s.occluded { s.truth } else { s.position };
                    assert_eq!(m.position, want.to_array());
                }
                let rbs: Vec<_> = frame.rigid_bodies().collect();
                assert_eq!(rbs.len(), 1);
                let pose = core.performance().head_pose(index);
                assert_eq!(rbs[0].id, HEAD_RIGID_BODY_ID);
                assert_eq!(rbs[0].position, pose.translation.to_array());
                assert_eq!(rbs[0].orientation, pose.rotation.to_array());
                let suffix = frame.suffix();
                if v >= Version::new(2, 7) {
                    assert_eq!(suffix.timestamp, Some(index as f64 / 240.0));
                }
                if v >= Version::new(3, 0) {
                    assert_eq!(suffix.camera_mid_exposure, Some(111));
                    assert_eq!(suffix.camera_data_received, Some(222));
                    assert_eq!(suffix.transmit, Some(333));
                } else {
                    assert_eq!(suffix.transmit, None);
                }
            }
            assert!(occluded_seen > 0, "{v}: occlusion 0.1 hid nothing");
        }
    }
}

#[test]
fn request_frame_of_data_answers_the_current_frame() {
    let mut s = Session::new(core(Version::new(3, 0)));
    s.core.prepare_frame(41, 0, 0);
    let reply = s
        .send(0, client(), &Message::RequestFrameOfData)
        .expect("reply");
    let f = FrameOfData::parse(&reply, Version::new(3, 0)).unwrap();
    assert_eq!(f.frame_number(), 41);
    assert_eq!(f.suffix().transmit, Some(s.stamp(0).ticks));
}

#[test]
fn unsupported_versions_are_refused_at_set_up() {
    for v in [Version::new(2, 4), Version::new(5, 0)] {
        let config = ServerConfig {
            version: v,
            ..ServerConfig::default()
        };
        assert!(ServerCore::new(config, performance(PerformanceConfig::default())).is_err());
    }
}
