//! The null relay through the real pipeline threads forwards every datagram it passes on
//! byte for byte (loopback only, bounded).

use std::net::UdpSocket;
use std::time::{Duration, Instant};

use facebridge::bench::relay::relay;
use facebridge::pipeline::{
    clock, Config, Deadline, PacketKind, PacketSource, Pipeline, Received, SourceError,
};

/// A plain UDP socket as a packet source (data channel), with a bounded wait.
struct UdpSource(UdpSocket);

impl PacketSource for UdpSource {
    fn next_packet(&mut self, buf: &mut [u8]) -> Result<Received, SourceError> {
        match self.0.recv(buf) {
            Ok(len) => Ok(Received {
                len,
                recv_ns: clock::now_ns(),
                kind: PacketKind::Data,
            }),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                Err(SourceError::Timeout)
            }
            Err(e) => Err(SourceError::Io {
                kind: e.kind(),
                retry: true,
            }),
        }
    }
}

fn payload(i: u32) -> Vec<u8> {
    // Lengths from 4 to ~1.5 KiB, contents depending on the index (NaN-like f32 bit patterns
    // included: the relay must not reinterpret bytes).
    let len = 4 + (i as usize * 37) % 1500;
    let mut v: Vec<u8> = (0..len)
        .map(|k| (k as u32).wrapping_mul(2_654_435_761).wrapping_add(i) as u8 | 0x80)
        .collect();
    v[..4].copy_from_slice(&i.to_le_bytes());
    v
}

#[test]
fn relay_forwards_bytes_unchanged() {
    let input = UdpSocket::bind("127.0.0.1:0").unwrap();
    input
        .set_read_timeout(Some(Duration::from_millis(50)))
        .unwrap();
    let input_addr = input.local_addr().unwrap();
    let out = UdpSocket::bind("127.0.0.1:0").unwrap();
    out.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    let relay_out = UdpSocket::bind("127.0.0.1:0").unwrap();
    let (decoder, solver, sink) = relay(64, 2048, relay_out, out.local_addr().unwrap()).unwrap();
    let config = Config {
        deadline: Deadline::None,
        ..Config::default()
    };
    let pipeline = Pipeline::spawn(
        config,
        UdpSource(input),
        decoder,
        solver,
        vec![Box::new(sink)],
    )
    .unwrap();

    let sender = UdpSocket::bind("127.0.0.1:0").unwrap();
    let n = 300u32;
    let mut got = Vec::new();
    let mut buf = vec![0u8; 4096];
    out.set_nonblocking(true).unwrap();
    for i in 0..n {
        sender.send_to(&payload(i), input_addr).unwrap();
        std::thread::sleep(Duration::from_micros(500));
        while let Ok(len) = out.recv(&mut buf) {
            got.push(buf[..len].to_vec());
        }
    }
    let end = Instant::now() + Duration::from_secs(2);
    while Instant::now() < end && got.len() < n as usize {
        match out.recv(&mut buf) {
            Ok(len) => got.push(buf[..len].to_vec()),
            Err(_) => std::thread::sleep(Duration::from_millis(5)),
        }
    }
    let stats = pipeline.stop().unwrap();

    // Every forwarded datagram is exactly one that was sent, in order; latest-wins may
    // supersede some on a busy machine, but the books balance and most arrive.
    let mut last = None;
    for d in &got {
        let i = u32::from_le_bytes(d[..4].try_into().unwrap());
        assert!(i < n);
        assert_eq!(d, &payload(i), "datagram {i} changed on the way");
        assert!(last < Some(i), "out of order: {i} after {last:?}");
        last = Some(i);
    }
    assert_eq!(stats.received, u64::from(n));
    assert_eq!(stats.accounted(), stats.received);
    assert_eq!(stats.emitted, got.len() as u64, "{stats}");
    // What did not arrive was superseded (counted), never lost: a loaded machine may leave the
    // solver unscheduled for a while, and then the newest frame wins.
    assert_eq!(stats.emitted + stats.superseded, u64::from(n), "{stats}");
    assert!(
        got.len() as u32 >= n / 4,
        "only {} of {n} forwarded: {stats}",
        got.len()
    );
}
