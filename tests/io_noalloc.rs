//! The NatNet client's per-frame path allocates nothing: a counting global allocator counts
//! allocations made on the test thread while it feeds frames to the sans-IO client and while
//! the socket driver receives frames over loopback.

mod common;

use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use facebridge::io::natnet::{DriverConfig, NatNetDriver};
use facebridge::natnet_client::{Client, ClientConfig, Datagram, Transport};
use facebridge::wire::natnet::{
    FrameRepr, Header, LabeledMarker, MessageId, Sender, ServerExt, ServerInfo, Version,
};

use common::alloc;

const V: Version = Version::new(3, 0);

fn server_info() -> Vec<u8> {
    let info = ServerInfo {
        sender: Sender::new("Motive", [3, 0, 0, 0]),
        ext: Some(ServerExt {
            high_res_clock_frequency: 1_000_000,
            data_port: 0,
            is_multicast: false,
            multicast_group: [239, 255, 42, 99],
        }),
    };
    let mut b = vec![0u8; 512];
    let n = info.emit(&mut b).unwrap();
    b.truncate(n);
    b
}

fn frame(n: i32) -> Vec<u8> {
    let mut f = FrameRepr::new(V, n);
    f.suffix.params = Some(0);
    f.labeled_markers = (0..33)
        .map(|i| LabeledMarker {
            id: (1 << 16) | i,
            position: [0.01 * i as f32, 1.5, -0.8],
            size: 0.02,
            params: Some(10),
            residual: Some(0.0002),
        })
        .collect();
    let mut b = vec![0u8; 4096];
    let len = f.emit(&mut b).unwrap();
    b.truncate(len);
    b
}

#[test]
fn sans_io_client_frame_path_does_not_allocate() {
    let server = SocketAddrV4::new(Ipv4Addr::LOCALHOST, 1510);
    let t0 = Instant::now();
    let mut c = Client::new(ClientConfig::new(server, Transport::Unicast), t0);
    let mut tx = [0u8; 512];
    while c.poll_transmit(t0, &mut tx).is_some() {}
    c.handle_datagram(t0, SocketAddr::V4(server), &server_info());
    while c.poll_transmit(t0, &mut tx).is_some() {}
    while c.poll_event().is_some() {}
    let frames: Vec<Vec<u8>> = (0..2000).map(frame).collect();
    let (delivered, allocs) = alloc::on_this_thread(|| {
        let mut delivered = 0;
        for (i, f) in frames.iter().enumerate() {
            let now = t0 + Duration::from_micros(8333 * i as u64);
            if c.poll_timeout().is_some_and(|t| t <= now) {
                c.handle_timeout(now);
            }
            // keep-alives go out on this path too
            while c.poll_transmit(now, &mut tx).is_some() {}
            if let Datagram::Frame(view) = c.handle_datagram(now, SocketAddr::V4(server), f) {
                delivered += view.labeled_markers().len();
            }
        }
        delivered
    });
    assert_eq!(delivered, 2000 * 33);
    assert!(c.stats().keepalives_sent >= 15);
    assert_eq!(allocs, 0, "allocations on the per-frame path");
}

#[test]
fn socket_driver_frame_path_does_not_allocate() {
    let sock = UdpSocket::bind((Ipv4Addr::LOCALHOST, 0)).unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(1)))
        .unwrap();
    let SocketAddr::V4(server) = sock.local_addr().unwrap() else {
        unreachable!()
    };
    let stop = Arc::new(AtomicBool::new(false));
    let stop2 = stop.clone();
    let info = server_info();
    let frames: Vec<Vec<u8>> = (0..4000).map(frame).collect();
    let fake = std::thread::spawn(move || {
        let mut client = None;
        let mut buf = [0u8; 1024];
        let mut i = 0;
        let end = Instant::now() + Duration::from_secs(20);
        while !stop2.load(Ordering::Relaxed) && Instant::now() < end {
            if let Ok((n, from)) = sock.recv_from(&mut buf) {
                if Header::parse(&buf[..n]).ok().map(|(h, _)| h.id)
                    == Some(MessageId::Connect.as_u16())
                {
                    client = Some(from);
                    sock.send_to(&info, from).unwrap();
                }
            }
            if let Some(c) = client {
                let _ = sock.send_to(&frames[i % frames.len()], c);
                i += 1;
            }
        }
    });
    let mut cfg = ClientConfig::new(server, Transport::Unicast);
    cfg.modeldef_retry = Duration::from_secs(3600);
    let mut d = NatNetDriver::connect(DriverConfig::new(cfg, Ipv4Addr::LOCALHOST)).unwrap();
    // Warm-up: handshake and first frames (set-up may allocate).
    let deadline = Instant::now() + Duration::from_secs(5);
    let mut warm = 0;
    while warm < 50 && Instant::now() < deadline {
        if d.poll(Duration::from_millis(10)).unwrap().is_some() {
            warm += 1;
        }
        while d.poll_event().is_some() {}
    }
    assert_eq!(warm, 50, "warm-up frames");
    let (got, allocs) = alloc::on_this_thread(|| {
        let mut got = 0u32;
        let deadline = Instant::now() + Duration::from_secs(5);
        while got < 300 && Instant::now() < deadline {
            if let Some(f) = d.poll(Duration::from_millis(10)).unwrap() {
                if f.frame.labeled_markers().len() == 33 {
                    got += 1;
                }
            }
        }
        got
    });
    stop.store(true, Ordering::Relaxed);
    fake.join().unwrap();
    assert_eq!(got, 300);
    assert_eq!(allocs, 0, "allocations in NatNetDriver::poll per frame");
}
