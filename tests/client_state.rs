//! The sans-IO NatNet client, entirely in memory: `now` is an argument, so keep-alive cadence,
//! timeouts and reconnection are tested without sleeping.

use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4};
use std::time::{Duration, Instant};

use facebridge::natnet_client::{
    Client, ClientConfig, Datagram, DisconnectReason, Event, Ignored, Transport,
};
use facebridge::wire::natnet::{
    frame_flags, Description, FrameRepr, Header, MarkerSetDesc, MessageId, ModelDefRepr, Name,
    Sender, ServerExt, ServerInfo, Version,
};

const SERVER_IP: Ipv4Addr = Ipv4Addr::new(127, 0, 0, 1);

fn server() -> SocketAddrV4 {
    SocketAddrV4::new(SERVER_IP, 1510)
}

fn from_cmd() -> SocketAddr {
    SocketAddr::V4(server())
}

fn from_data() -> SocketAddr {
    SocketAddr::V4(SocketAddrV4::new(SERVER_IP, 1511))
}

fn server_info(version: Version, ext: bool) -> Vec<u8> {
    let info = ServerInfo {
        sender: Sender::new("Motive", [version.major, version.minor, 0, 0]),
        ext: ext.then_some(ServerExt {
            high_res_clock_frequency: 3_312_787,
            data_port: 1511,
            is_multicast: true,
            multicast_group: [239, 255, 42, 99],
        }),
    };
    let mut buf = vec![0u8; 512];
    let n = info.emit(&mut buf).unwrap();
    buf.truncate(n);
    buf
}

fn modeldef(version: Version, markers: &[&str]) -> Vec<u8> {
    let defs = ModelDefRepr {
        version,
        descriptions: vec![Description::MarkerSet(MarkerSetDesc {
            name: Name::from("Face"),
            marker_names: markers.iter().map(|m| Name::from(*m)).collect(),
        })],
    };
    let mut buf = vec![0u8; 4096];
    let n = defs.emit(&mut buf).unwrap();
    buf.truncate(n);
    buf
}

fn frame(version: Version, number: i32, params: u16) -> Vec<u8> {
    let mut f = FrameRepr::new(version, number);
    if version >= Version::new(2, 6) {
        f.suffix.params = Some(params);
    }
    let mut buf = vec![0u8; 4096];
    let n = f.emit(&mut buf).unwrap();
    buf.truncate(n);
    buf
}

/// Drains transmits, returning the message ids sent.
fn sent(c: &mut Client, now: Instant) -> Vec<MessageId> {
    let mut buf = [0u8; 1024];
    let mut ids = Vec::new();
    while let Some((dest, len)) = c.poll_transmit(now, &mut buf) {
        assert_eq!(dest, server());
        let (h, _) = Header::parse(&buf[..len]).unwrap();
        ids.push(MessageId::from_u16(h.id).unwrap());
    }
    ids
}

fn events(c: &mut Client) -> Vec<Event> {
    std::iter::from_fn(|| c.poll_event()).collect()
}

fn v3() -> Version {
    Version::new(3, 0)
}

fn multicast() -> Transport {
    Transport::Multicast {
        group: Ipv4Addr::new(239, 255, 42, 99),
        data_port: 1511,
    }
}

/// Connects a client to a 3.0 server and hands over model definitions.
fn connected(transport: Transport, t0: Instant) -> Client {
    let mut c = Client::new(ClientConfig::new(server(), transport), t0);
    assert_eq!(sent(&mut c, t0), vec![MessageId::Connect]);
    assert!(matches!(
        c.handle_datagram(t0, from_cmd(), &server_info(v3(), true)),
        Datagram::Control
    ));
    assert_eq!(sent(&mut c, t0), vec![MessageId::RequestModelDef]);
    c.handle_datagram(t0, from_cmd(), &modeldef(v3(), &["LipUpper", "LipLower"]));
    c
}

#[test]
fn handshake_server_info_and_model_definitions() {
    let t0 = Instant::now();
    let mut c = Client::new(ClientConfig::new(server(), multicast()), t0);
    assert!(!c.is_connected());
    assert_eq!(sent(&mut c, t0), vec![MessageId::Connect]);
    // No answer: the connect is resent after the retry interval, not before.
    c.handle_timeout(t0 + Duration::from_millis(500));
    assert!(sent(&mut c, t0).is_empty());
    let t1 = t0 + Duration::from_secs(1);
    assert_eq!(c.poll_timeout(), Some(t1));
    c.handle_timeout(t1);
    assert_eq!(sent(&mut c, t1), vec![MessageId::Connect]);

    c.handle_datagram(t1, from_cmd(), &server_info(v3(), true));
    assert!(c.is_connected());
    assert_eq!(c.version(), Some(v3()));
    assert_eq!(
        c.data_endpoint(),
        (1511, Some(Ipv4Addr::new(239, 255, 42, 99)))
    );
    let ev = events(&mut c);
    assert!(
        matches!(&ev[0], Event::ServerInfo { version, data_port: 1511, .. } if *version == v3())
    );
    assert_eq!(sent(&mut c, t1), vec![MessageId::RequestModelDef]);
    // Model definitions lost: re-requested.
    let t2 = t1 + Duration::from_secs(1);
    c.handle_timeout(t2);
    assert_eq!(sent(&mut c, t2), vec![MessageId::RequestModelDef]);
    c.handle_datagram(t2, from_cmd(), &modeldef(v3(), &["LipUpper", "LipLower"]));
    assert_eq!(c.model_generation(), 1);
    assert_eq!(events(&mut c), vec![Event::ModelDef { generation: 1 }]);
    assert_eq!(
        c.labels().marker_set("Face").unwrap(),
        &["LipUpper".to_string(), "LipLower".to_string()]
    );
    // No more requests once they arrived; multicast sends no keep-alives.
    c.handle_timeout(t2 + Duration::from_millis(2500));
    assert!(sent(&mut c, t2).is_empty());
    // Frames arrive on the data port and are decoded with the server's version.
    match c.handle_datagram(t2, from_data(), &frame(v3(), 100, 0)) {
        Datagram::Frame(f) => assert_eq!(f.frame_number(), 100),
        other => panic!("{other:?}"),
    }
    assert_eq!(c.stats().frames, 1);
}

#[test]
fn natnet_2x_server_info_uses_the_configured_data_endpoint() {
    let t0 = Instant::now();
    let group = Ipv4Addr::new(239, 1, 2, 3);
    let transport = Transport::Multicast {
        group,
        data_port: 5000,
    };
    let mut c = Client::new(ClientConfig::new(server(), transport), t0);
    sent(&mut c, t0);
    let v = Version::new(2, 10);
    c.handle_datagram(t0, from_cmd(), &server_info(v, false));
    assert_eq!(c.version(), Some(v));
    assert_eq!(c.data_endpoint(), (5000, Some(group)));
    match c.handle_datagram(t0, from_data(), &frame(v, 7, 0)) {
        Datagram::Frame(f) => assert_eq!(f.frame_number(), 7),
        other => panic!("{other:?}"),
    }
    // 4.x server info also picked up.
    let mut c = Client::new(ClientConfig::new(server(), multicast()), t0);
    c.handle_datagram(t0, from_cmd(), &server_info(Version::new(4, 1), true));
    assert_eq!(c.version(), Some(Version::new(4, 1)));
}

#[test]
fn frames_before_any_version_are_dropped_and_counted() {
    let t0 = Instant::now();
    let mut c = Client::new(ClientConfig::new(server(), multicast()), t0);
    assert!(matches!(
        c.handle_datagram(t0, from_data(), &frame(v3(), 1, 0)),
        Datagram::Ignored(Ignored::NoVersion)
    ));
    assert_eq!(c.stats().frames_without_version, 1);
    // From some other host: ignored, counted.
    let other = SocketAddr::V4(SocketAddrV4::new(Ipv4Addr::new(127, 0, 0, 2), 1511));
    assert!(matches!(
        c.handle_datagram(t0, other, &server_info(v3(), true)),
        Datagram::Ignored(Ignored::Foreign)
    ));
    assert_eq!(c.stats().foreign, 1);
    assert!(!c.is_connected());
}

#[test]
fn unicast_keepalive_at_most_every_second() {
    let t0 = Instant::now();
    let mut c = connected(Transport::Unicast, t0);
    let mut keepalives = Vec::new();
    let mut now = t0;
    // Simulate a 120 Hz frame stream on the command socket for 5 s, running timers as asked.
    for i in 0..600 {
        now = t0 + Duration::from_micros(8333 * i);
        if let Some(t) = c.poll_timeout() {
            if t <= now {
                c.handle_timeout(now);
            }
        }
        for id in sent(&mut c, now) {
            if id == MessageId::KeepAlive {
                keepalives.push(now);
            }
        }
        let f = frame(v3(), 1000 + i as i32, 0);
        assert!(matches!(
            c.handle_datagram(now, from_cmd(), &f),
            Datagram::Frame(_)
        ));
    }
    assert!(keepalives.len() >= 4, "{keepalives:?}");
    let mut prev = t0;
    for k in &keepalives {
        assert!(
            *k - prev <= Duration::from_millis(1010),
            "gap {:?}",
            *k - prev
        );
        prev = *k;
    }
    assert!(now - prev <= Duration::from_millis(1010));
    assert_eq!(c.stats().keepalives_sent as usize, keepalives.len());
}

#[test]
fn silence_timeout_reconnects_and_rerequests_model_definitions() {
    let t0 = Instant::now();
    let mut c = connected(multicast(), t0);
    c.handle_datagram(t0, from_data(), &frame(v3(), 10, 0));
    events(&mut c);
    // The server goes quiet.
    let deadline = c.poll_timeout().unwrap();
    assert_eq!(deadline, t0 + Duration::from_secs(3));
    c.handle_timeout(deadline);
    let ev = events(&mut c);
    assert_eq!(ev[0], Event::Disconnected(DisconnectReason::Timeout));
    assert!(ev.contains(&Event::Reconnecting { attempt: 1 }));
    assert!(!c.is_connected());
    assert_eq!(sent(&mut c, deadline), vec![MessageId::Connect]);
    // Retries continue while the server is away.
    let t = deadline + Duration::from_secs(1);
    c.handle_timeout(t);
    assert_eq!(sent(&mut c, t), vec![MessageId::Connect]);
    assert!(events(&mut c).contains(&Event::Reconnecting { attempt: 2 }));
    // It comes back with a changed marker set: picked up as a new generation.
    c.handle_datagram(t, from_cmd(), &server_info(v3(), true));
    assert!(c.is_connected());
    assert_eq!(sent(&mut c, t), vec![MessageId::RequestModelDef]);
    c.handle_datagram(
        t,
        from_cmd(),
        &modeldef(v3(), &["LipUpper", "LipLower", "Chin"]),
    );
    assert_eq!(c.model_generation(), 2);
    assert_eq!(c.labels().marker_set("Face").unwrap().len(), 3);
    assert_eq!(c.stats().reconnects, 1);
}

#[test]
fn frame_numbers_jumping_back_mean_a_restart() {
    let t0 = Instant::now();
    let mut c = connected(multicast(), t0);
    c.handle_datagram(t0, from_data(), &frame(v3(), 50_000, 0));
    // Small reordering is not a restart.
    c.handle_datagram(t0, from_data(), &frame(v3(), 49_998, 0));
    assert_eq!(c.stats().reordered, 1);
    events(&mut c);
    assert!(c.is_connected());
    // A big jump back is.
    assert!(matches!(
        c.handle_datagram(t0, from_data(), &frame(v3(), 3, 0)),
        Datagram::Frame(_)
    ));
    assert_eq!(
        events(&mut c)[0],
        Event::Disconnected(DisconnectReason::FrameNumberJumpedBack {
            last: 50_000,
            now: 3
        })
    );
    c.handle_timeout(t0);
    assert_eq!(sent(&mut c, t0), vec![MessageId::Connect]);
    c.handle_datagram(t0, from_cmd(), &server_info(v3(), true));
    assert_eq!(sent(&mut c, t0), vec![MessageId::RequestModelDef]);
}

#[test]
fn changed_server_info_is_a_restart_but_a_repeat_is_not() {
    let t0 = Instant::now();
    let mut c = connected(multicast(), t0);
    events(&mut c);
    c.handle_datagram(t0, from_data(), &server_info(v3(), true));
    assert!(
        events(&mut c).is_empty(),
        "a repeated server info is not news"
    );
    assert!(sent(&mut c, t0).is_empty());
    c.handle_datagram(t0, from_cmd(), &server_info(Version::new(4, 1), true));
    let ev = events(&mut c);
    assert_eq!(
        ev[0],
        Event::Disconnected(DisconnectReason::ServerInfoChanged)
    );
    assert!(matches!(&ev[1], Event::ServerInfo { version, .. } if *version == Version::new(4, 1)));
    assert_eq!(c.version(), Some(Version::new(4, 1)));
    assert_eq!(sent(&mut c, t0), vec![MessageId::RequestModelDef]);
}

#[test]
fn models_changed_flag_rerequests_model_definitions() {
    let t0 = Instant::now();
    let mut c = connected(multicast(), t0);
    sent(&mut c, t0);
    c.handle_datagram(
        t0,
        from_data(),
        &frame(v3(), 1, frame_flags::MODELS_CHANGED),
    );
    assert_eq!(sent(&mut c, t0), vec![MessageId::RequestModelDef]);
    // Many flagged frames while the request is in flight do not flood the server.
    for n in 2..20 {
        c.handle_datagram(
            t0,
            from_data(),
            &frame(v3(), n, frame_flags::MODELS_CHANGED),
        );
    }
    assert!(sent(&mut c, t0).is_empty());
    // Same definitions again: no new generation.
    c.handle_datagram(t0, from_cmd(), &modeldef(v3(), &["LipUpper", "LipLower"]));
    assert_eq!(c.model_generation(), 1);
}

#[test]
fn malformed_datagrams_are_reported_not_fatal() {
    let t0 = Instant::now();
    let mut c = connected(multicast(), t0);
    events(&mut c);
    let mut bad = frame(v3(), 5, 0);
    bad.truncate(bad.len() - 3);
    assert!(matches!(
        c.handle_datagram(t0, from_data(), &bad),
        Datagram::Ignored(Ignored::Malformed { id: 7, .. })
    ));
    assert!(matches!(events(&mut c)[0], Event::Malformed { id: 7, .. }));
    assert!(matches!(
        c.handle_datagram(t0, from_data(), &frame(v3(), 6, 0)),
        Datagram::Frame(_)
    ));
    assert_eq!(c.stats().malformed, 1);
}

/// A restarted unicast server has forgotten its clients and streams to nobody (keep-alives do
/// not make it track a client again): the client connects again 250 ms after the last frame,
/// without dropping the connection, so frames are back well within 0.5 s of the restart
/// instead of after the 3 s silence timeout (#13). Without the re-subscription the first
/// transmit after the frames stop is a keep-alive and the first connect comes at 3 s.
#[test]
fn unicast_frames_stopping_connects_again_at_once() {
    let t0 = Instant::now();
    let mut c = connected(Transport::Unicast, t0);
    let period = Duration::from_micros(4167); // 240 Hz
    let mut now = t0;
    for i in 0..240 {
        now = t0 + period * i;
        c.handle_datagram(now, from_cmd(), &frame(v3(), 1000 + i as i32, 0));
    }
    let last = now;
    events(&mut c);
    sent(&mut c, now);
    // The frames stop (the server restarted). Run the timers as the driver does.
    let mut connects = Vec::new();
    let mut wakeups = 0;
    while now < last + Duration::from_millis(1500) {
        let Some(t) = c.poll_timeout() else { break };
        wakeups += 1;
        assert!(
            wakeups < 20,
            "a timeout that never moves on: the driver would spin"
        );
        now = t.max(now + Duration::from_millis(1));
        c.handle_timeout(now);
        for id in sent(&mut c, now) {
            if id == MessageId::Connect {
                connects.push(now - last);
            }
        }
    }
    assert_eq!(
        connects,
        vec![Duration::from_millis(250), Duration::from_millis(1250)],
        "connects after the frames stopped"
    );
    assert!(c.is_connected(), "a stall is not a disconnect");
    assert!(events(&mut c).is_empty());
    assert_eq!(c.stats().resubscribes, 2);
    // The restarted server answers with its server info and streams from where it is.
    c.handle_datagram(now, from_cmd(), &server_info(v3(), true));
    assert!(matches!(
        c.handle_datagram(now, from_cmd(), &frame(v3(), 60, 0)),
        Datagram::Frame(_)
    ));
    assert_eq!(
        events(&mut c)[0],
        Event::Disconnected(DisconnectReason::FrameNumberJumpedBack {
            last: 1239,
            now: 60
        })
    );
    assert_eq!(c.stats().reconnects, 1);
}

/// Multicast frames go to the group whoever listens: a gap in them is not answered by
/// connecting again.
#[test]
fn multicast_frames_stopping_do_not_connect_again() {
    let t0 = Instant::now();
    let mut c = connected(multicast(), t0);
    c.handle_datagram(t0, from_data(), &frame(v3(), 10, 0));
    sent(&mut c, t0);
    let t = t0 + Duration::from_millis(2900);
    c.handle_timeout(t);
    assert!(sent(&mut c, t).is_empty());
    assert_eq!(c.stats().resubscribes, 0);
}
