//! Socket helpers on loopback only: unicast receive with timestamps and bounded timeouts, the
//! granted receive buffer, truncation detection, and multicast joined on 127.0.0.1.

use std::net::{Ipv4Addr, SocketAddrV4};
use std::time::{Duration, Instant};

use facebridge::io::udp::{
    bind_receiver, bind_sender, ReceiverConfig, SenderConfig, DEFAULT_MULTICAST_GROUP,
    DEFAULT_RECV_BUFFER, MAX_DATAGRAM,
};

const LO: Ipv4Addr = Ipv4Addr::LOCALHOST;

#[test]
fn unicast_receive_into_caller_buffer_with_timestamp() {
    let mut rx = bind_receiver(&ReceiverConfig::unicast(SocketAddrV4::new(LO, 0))).unwrap();
    assert!(rx.recv_buffer_granted() > 0);
    assert_eq!(rx.recv_buffer_requested(), DEFAULT_RECV_BUFFER);
    eprintln!(
        "SO_RCVBUF requested {} granted {}",
        rx.recv_buffer_requested(),
        rx.recv_buffer_granted()
    );
    let tx = bind_sender(&SenderConfig::multicast(SocketAddrV4::new(LO, 0), LO)).unwrap();
    let before = Instant::now();
    tx.send_to(b"\x07\x00\x04\x00abcd", rx.local_addr())
        .unwrap();
    let mut buf = [0u8; MAX_DATAGRAM];
    let got = rx
        .recv_into(&mut buf, Duration::from_secs(2))
        .unwrap()
        .expect("datagram within 2 s");
    assert_eq!(&buf[..got.len], b"\x07\x00\x04\x00abcd");
    assert_eq!(got.from, tx.local_addr().unwrap());
    assert!(got.at >= before);
    assert!(!got.truncated);
}

#[test]
fn timeout_is_bounded_and_not_an_error() {
    let mut rx = bind_receiver(&ReceiverConfig::unicast(SocketAddrV4::new(LO, 0))).unwrap();
    let mut buf = [0u8; 64];
    let t0 = Instant::now();
    assert!(rx
        .recv_into(&mut buf, Duration::from_millis(50))
        .unwrap()
        .is_none());
    let waited = t0.elapsed();
    assert!(waited >= Duration::from_millis(40), "{waited:?}");
    assert!(waited < Duration::from_secs(2), "{waited:?}");
}

#[test]
fn a_datagram_larger_than_the_buffer_is_flagged() {
    let mut rx = bind_receiver(&ReceiverConfig::unicast(SocketAddrV4::new(LO, 0))).unwrap();
    let tx = std::net::UdpSocket::bind((LO, 0)).unwrap();
    tx.send_to(&[1u8; 100], rx.local_addr()).unwrap();
    let mut small = [0u8; 10];
    let got = rx
        .recv_into(&mut small, Duration::from_secs(2))
        .unwrap()
        .unwrap();
    assert!(got.truncated);
}

#[test]
fn bind_error_names_the_address() {
    let rx = bind_receiver(&ReceiverConfig::unicast(SocketAddrV4::new(LO, 0))).unwrap();
    let std::net::SocketAddr::V4(taken) = rx.local_addr() else {
        unreachable!()
    };
    let err = bind_receiver(&ReceiverConfig::unicast(taken)).unwrap_err();
    assert!(err.to_string().contains(&taken.to_string()), "{err}");
    assert!(err.retry_may_help(), "address in use can clear up");
}

/// Multicast on the loopback interface: join 239.255.42.99 on 127.0.0.1, sender with
/// IP_MULTICAST_IF 127.0.0.1, loop on, TTL 0 (never leaves the host).
#[test]
fn multicast_on_loopback() {
    // Bind the group address itself (not 0.0.0.0) so the test listens on nothing but the group.
    let probe = std::net::UdpSocket::bind((LO, 0)).unwrap();
    let port = probe.local_addr().unwrap().port();
    drop(probe);
    let mut cfg = ReceiverConfig::multicast(DEFAULT_MULTICAST_GROUP, port, LO);
    cfg.bind = SocketAddrV4::new(DEFAULT_MULTICAST_GROUP, port);
    let mut rx = match bind_receiver(&cfg) {
        Ok(rx) => rx,
        Err(e) => panic!(
            "MULTICAST ON LOOPBACK REFUSED BY THIS KERNEL/SANDBOX: {e} — multicast tests cannot run here"
        ),
    };
    let mut scfg = SenderConfig::multicast(SocketAddrV4::new(LO, 0), LO);
    scfg.multicast_ttl = 0;
    let tx = bind_sender(&scfg).unwrap();
    let mut buf = [0u8; MAX_DATAGRAM];
    let deadline = Instant::now() + Duration::from_secs(3);
    let mut got = None;
    while got.is_none() && Instant::now() < deadline {
        tx.send_to(
            b"hello group",
            SocketAddrV4::new(DEFAULT_MULTICAST_GROUP, port),
        )
        .unwrap();
        got = rx.recv_into(&mut buf, Duration::from_millis(200)).unwrap();
    }
    let got = got.unwrap_or_else(|| {
        panic!("MULTICAST ON LOOPBACK: joined 239.255.42.99 on 127.0.0.1 but nothing arrived in 3 s (kernel does not loop multicast on lo here)")
    });
    assert_eq!(&buf[..got.len], b"hello group");
}
