//! The simulator on real sockets, loopback only (127.0.0.1, ephemeral ports, bounded waits):
//! unicast streaming at 1000 Hz, keep-alive timeout, stop/start on the same port, multicast on
//! the loopback interface.

use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4, UdpSocket};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use facebridge::sim::natnet::{SimConfig, SimServer, Transport};
use facebridge::sim::performance::{Performance, PerformanceConfig};
use facebridge::wire::natnet::{
    Connect, FrameOfData, Message, MessageId, ServerInfoView, Version, MAX_PACKET_SIZE,
};
use socket2::{Domain, Protocol, Socket, Type};

fn performance(rate_hz: f64) -> Performance {
    static BASE: OnceLock<Performance> = OnceLock::new();
    let base = BASE.get_or_init(|| Performance::load_ict(PerformanceConfig::default()).unwrap());
    if rate_hz == base.config().rate_hz {
        return base.clone();
    }
    Performance::load_ict(PerformanceConfig {
        rate_hz,
        ..PerformanceConfig::default()
    })
    .unwrap()
}

fn unicast(version: Version) -> SimConfig {
    SimConfig {
        natnet_version: version,
        transport: Transport::Unicast,
        ..SimConfig::default()
    }
}

fn send(sock: &UdpSocket, to: SocketAddrV4, msg: &Message) {
    let mut buf = vec![0u8; msg.buffer_len()];
    let n = msg.emit(&mut buf).unwrap();
    sock.send_to(&buf[..n], to).unwrap();
}

fn client_socket() -> UdpSocket {
    let s = UdpSocket::bind((Ipv4Addr::LOCALHOST, 0)).unwrap();
    s.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    s
}

/// Connects and returns the server info datagram.
fn connect(sock: &UdpSocket, server: SocketAddrV4) -> Vec<u8> {
    let mut buf = vec![0u8; MAX_PACKET_SIZE];
    let deadline = Instant::now() + Duration::from_secs(5);
    while Instant::now() < deadline {
        send(
            sock,
            server,
            &Message::Connect(Connect::natnetlib([3, 0, 0, 0])),
        );
        let end = Instant::now() + Duration::from_millis(300);
        while Instant::now() < end {
            if let Ok((n, _)) = sock.recv_from(&mut buf) {
                if buf[..2] == MessageId::ServerInfo.as_u16().to_le_bytes() {
                    return buf[..n].to_vec();
                }
            }
        }
    }
    panic!("no server info from {server}");
}

#[test]
fn unicast_1000_hz_frames_arrive_consecutively() {
    let v = Version::new(3, 0);
    let handle = SimServer::spawn_with(unicast(v), performance(1000.0)).unwrap();
    let sock = client_socket();
    let info = connect(&sock, handle.command_addr());
    assert_eq!(ServerInfoView::parse(&info).unwrap().bitstream_version(), v);
    let mut buf = vec![0u8; MAX_PACKET_SIZE];
    let mut numbers = Vec::new();
    let mut latencies_ns = Vec::new();
    let start = Instant::now();
    let mut last_keepalive = start;
    while start.elapsed() < Duration::from_millis(1500) {
        if last_keepalive.elapsed() > Duration::from_millis(250) {
            send(&sock, handle.command_addr(), &Message::KeepAlive);
            last_keepalive = Instant::now();
        }
        let Ok((n, from)) = sock.recv_from(&mut buf) else {
            continue;
        };
        if buf[..2] != MessageId::FrameOfData.as_u16().to_le_bytes() {
            continue;
        }
        let received = facebridge::sim::natnet::wall_ticks();
        assert_eq!(from, SocketAddr::V4(handle.data_addr()));
        let frame = FrameOfData::parse(&buf[..n], v).unwrap();
        assert_eq!(frame.marker_sets().count(), 2);
        numbers.push(frame.frame_number());
        let transmit = frame.suffix().transmit.unwrap();
        latencies_ns.push(received.saturating_sub(transmit));
    }
    let stats = handle.stop().unwrap();
    assert!(
        numbers.len() > 500,
        "only {} frames in 1.5 s",
        numbers.len()
    );
    let span = (numbers[numbers.len() - 1] - numbers[0] + 1) as usize;
    let consecutive = numbers.windows(2).filter(|w| w[1] == w[0] + 1).count();
    let ratio = consecutive as f64 / (numbers.len() - 1) as f64;
    assert!(
        numbers.len() as f64 >= 0.95 * span as f64,
        "{} of {span} frames arrived",
        numbers.len()
    );
    assert!(ratio >= 0.95, "consecutive ratio {ratio}");
    // The transmit stamp is the send time on this machine's clock: loopback delivery takes
    // well under 50 ms even on a loaded machine.
    latencies_ns.sort_unstable();
    let median = latencies_ns[latencies_ns.len() / 2];
    assert!(median < 50_000_000, "median transmit→receive {median} ns");
    assert!(stats.frames_sent >= numbers.len() as u64);
    assert_eq!(stats.server.connects, 1);
    assert!(stats.server.keepalives >= 4);
}

#[test]
fn a_silent_unicast_client_is_dropped_after_the_keepalive_timeout() {
    let config = SimConfig {
        keepalive_timeout: Duration::from_millis(300),
        ..unicast(Version::new(3, 0))
    };
    let handle = SimServer::spawn_with(config, performance(240.0)).unwrap();
    let sock = client_socket();
    connect(&sock, handle.command_addr());
    let mut buf = vec![0u8; MAX_PACKET_SIZE];
    // Frames arrive at first…
    assert!(sock.recv_from(&mut buf).is_ok());
    // …then stop once the timeout has passed without keep-alives.
    std::thread::sleep(Duration::from_millis(700));
    assert_eq!(handle.client_count(), 0);
    while sock.recv_from(&mut buf).is_ok() {} // drain what was queued
    assert!(sock.recv_from(&mut buf).is_err(), "still streaming");
    let stats = handle.stop().unwrap();
    assert_eq!(stats.server.clients_timed_out, 1);
}

#[test]
fn stop_and_start_again_on_the_same_ports() {
    let first = SimServer::spawn_with(unicast(Version::new(4, 1)), performance(240.0)).unwrap();
    let command = first.command_addr();
    let data = first.data_addr();
    let sock = client_socket();
    connect(&sock, command);
    first.stop().unwrap();
    let again = SimConfig {
        command_port: command.port(),
        data_port: data.port(),
        ..unicast(Version::new(4, 1))
    };
    let second = SimServer::spawn_with(again, performance(240.0)).unwrap();
    assert_eq!(second.command_addr(), command);
    assert_eq!(second.data_addr(), data);
    let info = connect(&sock, command);
    let info = ServerInfoView::parse(&info).unwrap();
    assert_eq!(info.bitstream_version(), Version::new(4, 1));
    assert_eq!(info.ext.unwrap().data_port, data.port());
    let mut buf = vec![0u8; MAX_PACKET_SIZE];
    let got_frame = (0..20).any(|_| {
        sock.recv_from(&mut buf).is_ok()
            && buf[..2] == MessageId::FrameOfData.as_u16().to_le_bytes()
    });
    assert!(got_frame);
    second.stop().unwrap();
}

#[test]
fn stops_by_itself_after_the_duration() {
    let config = SimConfig {
        duration: Some(Duration::from_millis(300)),
        ..SimConfig::default()
    };
    let started = Instant::now();
    let handle = SimServer::spawn_with(config, performance(240.0)).unwrap();
    let stats = handle.wait().unwrap();
    let took = started.elapsed();
    // It stops by itself, after the duration and not long after it.
    assert!(took >= Duration::from_millis(300), "{took:?}");
    assert!(took < Duration::from_secs(3), "{took:?}");
    // 240 Hz for 0.3 s, multicast (sent whether or not anyone listens): about the 72 frames
    // the schedule holds, never many more. How many of them a loaded machine lets the thread
    // send in time is a timing question for the benchmarks, not this test (it saw 49 of 72
    // while two builds ran on the two cores).
    assert!(
        (1..=80).contains(&stats.frames_sent),
        "{}",
        stats.frames_sent
    );
}

#[test]
fn multicast_on_the_loopback_interface() {
    let group = Ipv4Addr::new(239, 255, 42, 99);
    let handle = SimServer::spawn_with(SimConfig::default(), performance(240.0)).unwrap();
    let port = handle.data_addr().port();
    // A receiver as a NatNet client makes it: the data port with address reuse, the group
    // joined on 127.0.0.1 only.
    let s = Socket::new(Domain::IPV4, Type::DGRAM, Some(Protocol::UDP)).unwrap();
    s.set_reuse_address(true).unwrap();
    s.set_reuse_port(true).unwrap();
    s.bind(&SocketAddrV4::new(Ipv4Addr::UNSPECIFIED, port).into())
        .unwrap();
    if let Err(e) = s.join_multicast_v4(&group, &Ipv4Addr::LOCALHOST) {
        panic!("this kernel refuses to join {group} on 127.0.0.1 ({e}): multicast on loopback cannot be tested here");
    }
    let sock: UdpSocket = s.into();
    sock.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    // Server info announces the group and port.
    let cmd = client_socket();
    let info = connect(&cmd, handle.command_addr());
    let ext = ServerInfoView::parse(&info).unwrap().ext.unwrap();
    assert!(ext.is_multicast);
    assert_eq!(ext.multicast_group, group.octets());
    assert_eq!(ext.data_port, port);
    let mut buf = vec![0u8; MAX_PACKET_SIZE];
    let mut numbers = Vec::new();
    let start = Instant::now();
    while numbers.len() < 50 && start.elapsed() < Duration::from_secs(3) {
        if let Ok((n, _)) = sock.recv_from(&mut buf) {
            let f = FrameOfData::parse(&buf[..n], Version::new(3, 0)).unwrap();
            numbers.push(f.frame_number());
        }
    }
    handle.stop().unwrap();
    assert!(
        numbers.len() >= 50,
        "only {} multicast frames on loopback",
        numbers.len()
    );
    assert!(numbers.windows(2).all(|w| w[1] > w[0]));
}

#[test]
fn a_non_multicast_group_is_refused() {
    let config = SimConfig {
        transport: Transport::Multicast {
            group: Ipv4Addr::new(10, 0, 0, 1),
            interface: Ipv4Addr::LOCALHOST,
            ttl: 1,
            loopback: true,
        },
        ..SimConfig::default()
    };
    let err = SimServer::spawn_with(config, performance(240.0)).unwrap_err();
    assert!(err.to_string().contains("10.0.0.1"), "{err}");
}
