//! UDP GSO in the OSC sink (`src/io/osc.rs`), on loopback: a receiver *without* GRO gets exactly
//! the datagrams the packer produces (bytes and order) while the sink makes far fewer send
//! syscalls; a kernel refusal falls back to one send per datagram without losing anything; a
//! receiver *with* GRO gets the runs in one read each and splits them back; and the GSO path
//! allocates nothing per frame (`tests/common/alloc.rs`, counting on the sending thread).

mod common;

use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::time::Duration;

use common::alloc;
use facebridge::bench::receiver::{segments, GroSocket, ReadMode};
use facebridge::io::osc::{frame_data, AvatarLayout, GsoMode, OscMode, OscSink, OscSinkConfig};
use facebridge::pipeline::{ClockMode, Sink, SolvedFrame, SolvedLayout};
use facebridge::wire::osc::{Description, FramePacker, PackerConfig};
use glam::Vec3;
use socket2::{Domain, Protocol, Socket, Type};

const CLOCK: ClockMode = ClockMode::Fixed {
    unix_at_zero_ns: 1_700_000_000_000_000_000,
};

/// A loopback receiver with a 4 MiB buffer (a whole frame's runs arrive at once).
fn receiver() -> (UdpSocket, SocketAddr) {
    let s = Socket::new(Domain::IPV4, Type::DGRAM, Some(Protocol::UDP)).unwrap();
    s.set_recv_buffer_size(4 << 20).unwrap();
    s.bind(&"127.0.0.1:0".parse::<SocketAddr>().unwrap().into())
        .unwrap();
    let s: UdpSocket = s.into();
    s.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    let a = s.local_addr().unwrap();
    (s, a)
}

fn names(n: usize) -> Vec<String> {
    (0..n).map(|i| format!("fp{i}")).collect()
}

fn layout(points: usize, vertices: usize) -> Arc<AvatarLayout> {
    Arc::new(AvatarLayout {
        feature_points: names(points),
        vertex_count: (vertices * 2) as u32,
        mask: (0..vertices as u32).map(|i| i * 2 + 1).collect(),
        rest: vec![Vec3::ZERO; vertices],
        ..Default::default()
    })
}

fn solved(frame: u32, points: usize, vertices: usize) -> SolvedFrame {
    let mut f = SolvedFrame::new(SolvedLayout { points, vertices });
    f.frame = frame;
    for (i, v) in f.vertices.iter_mut().enumerate() {
        *v = Vec3::new(i as f32, frame as f32, -0.5);
    }
    for (i, p) in f.points.iter_mut().enumerate() {
        *p = Vec3::splat(i as f32 * 0.01);
    }
    f.recv_ns = u64::from(frame) * 1_000_000;
    f.sent_ns = f.recv_ns + 500;
    f
}

/// The datagrams the packer produces for the sink's first emit of `frame`: the description,
/// then the frame (the same mapping from a solved frame the sink makes).
fn expected(cfg: &PackerConfig, layout: &AvatarLayout, frame: &SolvedFrame) -> Vec<Vec<u8>> {
    let names: Vec<&str> = layout.feature_points.iter().map(String::as_str).collect();
    let mut packer = FramePacker::new(cfg.clone(), &names).unwrap();
    let mut out = Vec::new();
    let d = Description {
        vertex_count: layout.vertex_count,
        mask: &layout.mask,
    };
    packer
        .pack_description(&d, &mut |b| out.push(b.to_vec()))
        .unwrap();
    let data = frame_data(frame, CLOCK.unix_ns(frame.sent_ns));
    packer
        .pack_frame(&data, &mut |b| out.push(b.to_vec()))
        .unwrap();
    out
}

fn sink_config(addr: SocketAddr, max_datagram: usize) -> OscSinkConfig {
    let mut c = OscSinkConfig::new(addr, OscMode::Mesh);
    c.packer.max_datagram = max_datagram;
    c.clock = CLOCK;
    c
}

/// Reads `n` datagrams one `recv` each.
fn recv_plain(rx: &UdpSocket, n: usize) -> Vec<Vec<u8>> {
    let mut buf = vec![0u8; 65_536];
    (0..n)
        .map(|k| {
            let len = rx
                .recv(&mut buf)
                .unwrap_or_else(|e| panic!("datagram {k} of {n} within 2 s: {e}"));
            buf[..len].to_vec()
        })
        .collect()
}

fn nothing_more(rx: &UdpSocket) {
    rx.set_read_timeout(Some(Duration::from_millis(50)))
        .unwrap();
    let mut buf = [0u8; 16];
    assert!(rx.recv(&mut buf).is_err(), "an extra datagram arrived");
}

#[test]
fn a_plain_receiver_gets_exactly_the_packed_datagrams_in_few_sends() {
    // 0 and 100 vertices: one or two datagrams; 2,500 and the ICT mask's 9,409 vertices; 20,000
    // needs 171 datagrams (runs longer than 64 segments and 65,507 bytes are split); 117·50+5
    // ends in a short chunk; 117·30 fills its last chunk exactly.
    for (vertices, max_datagram) in [
        (0usize, 1472usize),
        (100, 1472),
        (2_500, 1472),
        (9_409, 1472),
        (20_000, 1472),
        (117 * 50 + 5, 1472),
        (117 * 30, 1472),
        (9_409, 600),
        (9_409, 8_000),
    ] {
        let (rx, addr) = receiver();
        let lay = layout(33, vertices);
        let cfg = sink_config(addr, max_datagram);
        let want = expected(&cfg.packer, &lay, &solved(9, 33, vertices));
        let mut sink = OscSink::new(cfg, lay.clone()).unwrap();
        assert!(sink.gso_active());
        let c = sink.counters();
        sink.emit(&solved(9, 33, vertices)).unwrap();
        let got = recv_plain(&rx, want.len());
        for (k, (g, w)) in got.iter().zip(&want).enumerate() {
            assert!(
                g == w,
                "{vertices} vertices / {max_datagram}: datagram {k} differs"
            );
            assert!(g.len() <= max_datagram);
        }
        nothing_more(&rx);
        let s = c.snapshot();
        assert_eq!(s.datagrams, want.len() as u64, "{s:?}");
        assert_eq!(s.bytes, want.iter().map(Vec::len).sum::<usize>() as u64);
        assert_eq!((s.gso_fallbacks, s.refused, s.other_errors), (0, 0, 0));
        if want.len() > 8 {
            assert!(
                s.sends * 4 < s.datagrams,
                "{vertices} vertices / {max_datagram}: {s:?}"
            );
        }
    }
}

#[test]
fn an_ict_mesh_frame_takes_three_sends() {
    let (rx, addr) = receiver();
    let lay = layout(33, 9_409);
    let mut cfg = sink_config(addr, 1472);
    cfg.description_interval = Duration::from_secs(3600);
    let mut sink = OscSink::new(cfg, lay).unwrap();
    let c = sink.counters();
    sink.emit(&solved(1, 33, 9_409)).unwrap();
    let first = c.snapshot();
    sink.emit(&solved(2, 33, 9_409)).unwrap();
    let s = c.snapshot();
    // 82 datagrams since the per-point confidence message (gap filling) joined the frame's
    // first datagram (frame, head, points, confidence), which pushes the mesh chunks one
    // datagram further; equal-sized runs still go out in a few GSO sends.
    assert_eq!(s.datagrams - first.datagrams, 82, "{s:?}");
    assert_eq!(s.sends - first.sends, 3, "{s:?}");
    let _ = recv_plain(&rx, s.datagrams as usize);
}

#[test]
fn a_refused_gso_send_falls_back_and_loses_nothing() {
    // 300-byte datagrams and no segment cap of our own: a run of ~218 segments exceeds the
    // kernel's UDP_MAX_SEGMENTS (64, or 128 since Linux 6.11) and is refused with EINVAL.
    let (rx, addr) = receiver();
    let lay = layout(4, 5_000);
    let mut cfg = sink_config(addr, 300);
    cfg.gso_max_segments = 10_000;
    let want_1 = expected(&cfg.packer, &lay, &solved(1, 4, 5_000));
    let mut sink = OscSink::new(cfg, lay).unwrap();
    assert!(sink.gso_active());
    let c = sink.counters();
    sink.emit(&solved(1, 4, 5_000)).unwrap();
    assert!(!sink.gso_active());
    let got = recv_plain(&rx, want_1.len());
    assert!(got == want_1, "the refused run was resent in order");
    nothing_more(&rx);
    let s = c.snapshot();
    assert_eq!(s.gso_fallbacks, 1, "{s:?}");
    assert_eq!(s.datagrams, want_1.len() as u64);
    assert_eq!(s.other_errors, 0, "{s:?}");
    // From now on one send per datagram, still everything.
    sink.emit(&solved(2, 4, 5_000)).unwrap();
    let t = c.snapshot();
    assert_eq!(t.sends - s.sends, t.datagrams - s.datagrams);
    assert_eq!(t.gso_fallbacks, 1);
    rx.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    let again = recv_plain(&rx, (t.datagrams - s.datagrams) as usize);
    assert!(again.iter().all(|d| d.len() <= 300));
}

#[test]
fn gso_off_sends_one_datagram_per_syscall_with_the_same_bytes() {
    let (rx_on, on) = receiver();
    let (rx_off, off) = receiver();
    let lay = layout(33, 3_000);
    let mut off_cfg = sink_config(off, 1472);
    off_cfg.gso = GsoMode::Off;
    let mut a = OscSink::new(sink_config(on, 1472), lay.clone()).unwrap();
    let mut b = OscSink::new(off_cfg, lay).unwrap();
    assert!(!b.gso_active());
    let frame = solved(4, 33, 3_000);
    a.emit(&frame).unwrap();
    b.emit(&frame).unwrap();
    let (sa, sb) = (a.counters().snapshot(), b.counters().snapshot());
    assert_eq!(sa.datagrams, sb.datagrams);
    assert_eq!(sb.sends, sb.datagrams);
    assert!(sa.sends < sa.datagrams / 4, "{sa:?}");
    let n = sa.datagrams as usize;
    assert!(recv_plain(&rx_on, n) == recv_plain(&rx_off, n));
}

#[test]
fn a_gro_receiver_gets_runs_in_one_read_and_splits_them() {
    let (rx, addr) = receiver();
    let lay = layout(33, 9_409);
    let cfg = sink_config(addr, 1472);
    let want = expected(&cfg.packer, &lay, &solved(3, 33, 9_409));
    let mut sink = OscSink::new(cfg, lay).unwrap();
    let mut gro = GroSocket::new(rx, ReadMode::Gro);
    assert!(gro.gro(), "this kernel has UDP_GRO");
    sink.emit(&solved(3, 33, 9_409)).unwrap();
    let sends = sink.counters().snapshot().sends;
    let mut buf = vec![0u8; 65_536];
    let (mut got, mut reads) = (Vec::new(), 0);
    while got.len() < want.len() {
        let r = gro.read(&mut buf).unwrap().expect("a read within 2 s");
        assert!(!r.truncated);
        reads += 1;
        got.extend(segments(&buf[..r.len], r.segment).map(<[u8]>::to_vec));
    }
    assert!(got == want, "split back into the packed datagrams");
    assert_eq!(reads, sends, "one read per send");

    // Datagrams sent one by one still arrive one per read.
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let to = gro.socket().local_addr().unwrap();
    for len in [10usize, 10, 7] {
        tx.send_to(&vec![len as u8; len], to).unwrap();
    }
    for len in [10usize, 10, 7] {
        let r = gro.read(&mut buf).unwrap().expect("a read within 2 s");
        assert_eq!((r.len, r.segment), (len, len));
    }
}

#[test]
fn the_gso_path_allocates_nothing_per_frame() {
    let (rx, addr) = receiver();
    let vertices = 9_409;
    let lay = layout(33, vertices);
    let mut cfg = sink_config(addr, 1472);
    cfg.description_interval = Duration::from_millis(20);
    let mut sink = OscSink::new(cfg, lay).unwrap();
    let c = sink.counters();
    // A reader keeps the receive buffer from filling (drops would not allocate either, but
    // the frames should really go out).
    let drain = std::thread::spawn(move || {
        let mut buf = vec![0u8; 65_536];
        rx.set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        while rx.recv(&mut buf).is_ok() {}
    });
    let mut frames: Vec<SolvedFrame> = (1..=200).map(|f| solved(f, 33, vertices)).collect();
    sink.emit(&frames[0]).unwrap();
    let ((), allocs) = alloc::on_this_thread(|| {
        for f in &mut frames[1..] {
            // Descriptions every 20 ms of frame time: 1 ms per frame here.
            let _ = sink.emit(f);
        }
    });
    drain.join().unwrap();
    let s = c.snapshot();
    assert_eq!(allocs, 0, "allocations on the sending thread: {s:?}");
    assert!(s.descriptions >= 10 && s.sends * 10 < s.datagrams, "{s:?}");
}
