//! Capture reading: pcap and pcapng files built here with the pcap-file writer, including
//! IPv4-fragmented NatNet-sized datagrams in shuffled order, skipped traffic and damaged files.

use std::borrow::Cow;
use std::io::Cursor;
use std::net::{Ipv4Addr, SocketAddrV4};
use std::path::Path;
use std::time::Duration;

use facebridge::io::capture::{CaptureError, CaptureEvent, CaptureReader, CapturedDatagram};
use facebridge::io::reassembly::{IncompleteReason, ReassemblyLimits};
use facebridge::wire::ip::{emit_ipv4_header, IPPROTO_UDP};
use pcap_file::pcap::{PcapHeader, PcapPacket, PcapWriter};
use pcap_file::pcapng::blocks::enhanced_packet::EnhancedPacketBlock;
use pcap_file::pcapng::blocks::interface_description::{
    InterfaceDescriptionBlock, InterfaceDescriptionOption,
};
use pcap_file::pcapng::PcapNgWriter;
use pcap_file::DataLink;

const SERVER: Ipv4Addr = Ipv4Addr::new(192, 168, 0, 106);
const GROUP: Ipv4Addr = Ipv4Addr::new(239, 255, 42, 99);

fn udp(src_port: u16, dst_port: u16, payload: &[u8]) -> Vec<u8> {
    let mut d = Vec::new();
    d.extend_from_slice(&src_port.to_be_bytes());
    d.extend_from_slice(&dst_port.to_be_bytes());
    d.extend_from_slice(&((8 + payload.len()) as u16).to_be_bytes());
    d.extend_from_slice(&[0, 0]);
    d.extend_from_slice(payload);
    d
}

/// IPv4 packets carrying `ip_payload`, fragmented at `mtu_payload` bytes (a multiple of 8).
fn ipv4_fragments(id: u16, proto: u8, ip_payload: &[u8], mtu_payload: usize) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    let mut off = 0;
    loop {
        let end = (off + mtu_payload).min(ip_payload.len());
        let more = end < ip_payload.len();
        let mut p = vec![0u8; 20];
        emit_ipv4_header(&mut p, SERVER, GROUP, proto, id, more, off, end - off).unwrap();
        p.extend_from_slice(&ip_payload[off..end]);
        out.push(p);
        if !more {
            return out;
        }
        off = end;
    }
}

fn ethernet(ip: &[u8]) -> Vec<u8> {
    let mut f = vec![
        0x01, 0x00, 0x5e, 0x7f, 0x2a, 0x63, 0x02, 0, 0, 0, 0, 1, 0x08, 0x00,
    ];
    f.extend_from_slice(ip);
    f
}

/// A NatNet-frame-sized payload with a recognisable pattern (message id 7 = frame of data).
fn natnet_payload(len: usize, seed: u8) -> Vec<u8> {
    let mut p: Vec<u8> = (0..len)
        .map(|i| (i as u8).wrapping_mul(31) ^ seed)
        .collect();
    p[0] = 7;
    p[1] = 0;
    let n = (len - 4) as u16;
    p[2..4].copy_from_slice(&n.to_le_bytes());
    p
}

fn write_pcap(link: DataLink, frames: &[Vec<u8>]) -> Vec<u8> {
    let header = PcapHeader {
        datalink: link,
        ..Default::default()
    };
    let mut w = PcapWriter::with_header(Vec::new(), header).unwrap();
    for (i, f) in frames.iter().enumerate() {
        let ts = Duration::new(1_509_244_025, 0) + Duration::from_micros(8333 * i as u64);
        w.write_packet(&PcapPacket::new(ts, f.len() as u32, f))
            .unwrap();
    }
    w.into_writer()
}

fn read_all(
    bytes: Vec<u8>,
) -> (
    Vec<CaptureEvent>,
    Option<CaptureError>,
    CaptureReader<Cursor<Vec<u8>>>,
) {
    let mut r = CaptureReader::new(
        Path::new("test.pcap"),
        Cursor::new(bytes),
        ReassemblyLimits::default(),
    )
    .expect("header");
    let mut events = Vec::new();
    let mut error = None;
    while let Some(e) = r.next_event() {
        match e {
            Ok(ev) => events.push(ev),
            Err(e) => {
                assert!(error.is_none(), "only one error");
                error = Some(e);
            }
        }
    }
    (events, error, r)
}

fn datagrams(events: &[CaptureEvent]) -> Vec<&CapturedDatagram> {
    events
        .iter()
        .filter_map(|e| match e {
            CaptureEvent::Datagram(d) => Some(d),
            _ => None,
        })
        .collect()
}

#[test]
fn ethernet_pcap_with_shuffled_fragments_and_skipped_traffic() {
    let small = natnet_payload(336, 1);
    let big = natnet_payload(3061, 2); // the size of the NatNet 2.10 skeleton frame
    let big2 = natnet_payload(4500, 3);
    let mut frames = Vec::new();
    // 0: a whole datagram
    frames.push(ethernet(
        &ipv4_fragments(1, IPPROTO_UDP, &udp(1511, 1511, &small), 1480)[0],
    ));
    // 1: ARP (not IPv4)
    let mut arp = ethernet(&[0; 28]);
    arp[12..14].copy_from_slice(&[0x08, 0x06]);
    frames.push(arp);
    // 2: TCP (not UDP)
    frames.push(ethernet(&ipv4_fragments(2, 6, &[0; 20], 1480)[0]));
    // 3..: the big datagram's 3 fragments as last, first, duplicate first, middle
    let f = ipv4_fragments(3, IPPROTO_UDP, &udp(1511, 1511, &big), 1480);
    assert_eq!(f.len(), 3);
    frames.push(ethernet(&f[2]));
    frames.push(ethernet(&f[0]));
    frames.push(ethernet(&f[0]));
    // interleaved with a second fragmented datagram, middle first
    let g = ipv4_fragments(4, IPPROTO_UDP, &udp(1511, 1511, &big2), 1480);
    assert_eq!(g.len(), 4);
    frames.push(ethernet(&g[1]));
    frames.push(ethernet(&f[1])); // completes `big` (index 7)
    frames.push(ethernet(&g[3]));
    frames.push(ethernet(&g[0]));
    frames.push(ethernet(&g[2])); // completes `big2` (index 10)
                                  // 11: first fragment of a datagram that never completes
    let h = ipv4_fragments(5, IPPROTO_UDP, &udp(1511, 1511, &big), 1480);
    frames.push(ethernet(&h[0]));

    let (events, error, r) = read_all(write_pcap(DataLink::ETHERNET, &frames));
    assert!(error.is_none(), "{error:?}");
    let d = datagrams(&events);
    assert_eq!(d.len(), 3);
    assert_eq!(d[0].payload, small);
    assert_eq!(d[0].index, 0);
    assert_eq!(d[0].fragments, 1);
    assert_eq!(d[0].src, SocketAddrV4::new(SERVER, 1511));
    assert_eq!(d[0].dst, SocketAddrV4::new(GROUP, 1511));
    assert_eq!(
        d[0].timestamp,
        Duration::new(1_509_244_025, 0),
        "pcap microsecond timestamp"
    );
    assert_eq!(d[1].payload, big);
    assert_eq!((d[1].index, d[1].fragments), (7, 4), "duplicate counted");
    assert!(!d[1].overlap_conflict);
    assert_eq!(d[2].payload, big2);
    assert_eq!(d[2].index, 10);
    let incomplete: Vec<_> = events
        .iter()
        .filter_map(|e| match e {
            CaptureEvent::Incomplete(i) => Some(i),
            _ => None,
        })
        .collect();
    assert_eq!(incomplete.len(), 1);
    assert_eq!(incomplete[0].reason, IncompleteReason::EndOfCapture);
    assert_eq!(incomplete[0].key.identification, 5);
    assert_eq!(incomplete[0].first_index, 11);
    assert_eq!(incomplete[0].received_bytes, 1480);
    let s = r.stats();
    assert_eq!(s.packets, 12);
    assert_eq!(s.non_ipv4, 1);
    assert_eq!(s.non_udp, 1);
    assert_eq!(s.datagrams, 3);
    assert_eq!(s.incomplete, 1);
    assert_eq!(s.fragments, 9);
}

#[test]
fn linux_sll_raw_and_loopback_link_types() {
    let payload = natnet_payload(100, 9);
    let ip = ipv4_fragments(1, IPPROTO_UDP, &udp(1510, 50000, &payload), 1480).remove(0);
    let mut sll = vec![0u8; 14];
    sll.extend_from_slice(&[0x08, 0x00]);
    sll.extend_from_slice(&ip);
    let mut sll2 = vec![0x08, 0x00];
    sll2.extend_from_slice(&[0u8; 18]);
    sll2.extend_from_slice(&ip);
    let mut null = vec![2, 0, 0, 0];
    null.extend_from_slice(&ip);
    for (link, frame) in [
        (DataLink::LINUX_SLL, sll),
        (DataLink::LINUX_SLL2, sll2),
        (DataLink::RAW, ip.clone()),
        (DataLink::NULL, null),
    ] {
        let (events, error, _) = read_all(write_pcap(link, &[frame]));
        assert!(error.is_none(), "{link:?}: {error:?}");
        let d = datagrams(&events);
        assert_eq!(d.len(), 1, "{link:?}");
        assert_eq!(d[0].payload, payload, "{link:?}");
        assert_eq!(d[0].dst.port(), 50000);
    }
}

#[test]
fn unsupported_link_type_is_refused_by_name() {
    let bytes = write_pcap(DataLink::IEEE802_11, &[vec![0; 40]]);
    let err = CaptureReader::new(
        Path::new("wifi.pcap"),
        Cursor::new(bytes),
        ReassemblyLimits::default(),
    )
    .err()
    .expect("refused");
    assert!(matches!(
        err,
        CaptureError::UnsupportedLinkType { link_type: 105, .. }
    ));
    assert!(err.to_string().contains("wifi.pcap"));
}

#[test]
fn truncated_pcap_yields_everything_before_the_damage() {
    let frames: Vec<Vec<u8>> = (0..5u8)
        .map(|i| {
            let p = natnet_payload(300, i);
            ethernet(&ipv4_fragments(u16::from(i), IPPROTO_UDP, &udp(1511, 1511, &p), 1480)[0])
        })
        .collect();
    let bytes = write_pcap(DataLink::ETHERNET, &frames);
    let record = 16 + frames[0].len();
    // Cut in the middle of the fourth record.
    let cut = 24 + 3 * record + 100;
    let (events, error, _) = read_all(bytes[..cut].to_vec());
    assert_eq!(datagrams(&events).len(), 3);
    match error.expect("damage reported") {
        CaptureError::Damaged {
            offset,
            packets_read,
            ref reason,
            ..
        } => {
            assert_eq!(offset, (24 + 3 * record) as u64, "{reason}");
            assert_eq!(packets_read, 3);
        }
        e => panic!("{e}"),
    }
}

#[test]
fn truncation_at_every_byte_never_panics_and_loses_nothing_before_it() {
    let frames: Vec<Vec<u8>> = (0..3u8)
        .map(|i| {
            let p = natnet_payload(40, i);
            ethernet(&ipv4_fragments(u16::from(i), IPPROTO_UDP, &udp(1511, 1511, &p), 1480)[0])
        })
        .collect();
    let bytes = write_pcap(DataLink::ETHERNET, &frames);
    let record = 16 + frames[0].len();
    for cut in 24..bytes.len() {
        let (events, error, _) = read_all(bytes[..cut].to_vec());
        let complete_records = (cut - 24) / record;
        assert_eq!(datagrams(&events).len(), complete_records, "cut {cut}");
        assert_eq!(error.is_some(), (cut - 24) % record != 0, "cut {cut}");
    }
}

#[test]
fn pcapng_with_nanosecond_resolution_and_damage() {
    let payload = natnet_payload(200, 4);
    let frame = ethernet(&ipv4_fragments(9, IPPROTO_UDP, &udp(1511, 1511, &payload), 1480)[0]);
    let mut w = PcapNgWriter::new(Vec::new()).unwrap();
    let mut idb = InterfaceDescriptionBlock::new(DataLink::ETHERNET, 65535);
    idb.options.push(InterfaceDescriptionOption::IfTsResol(9));
    w.write_pcapng_block(idb).unwrap();
    let ticks = 1_509_244_025_141_882_123u64; // ns since the epoch
    for _ in 0..2 {
        w.write_pcapng_block(EnhancedPacketBlock {
            interface_id: 0,
            // pcap-file writes this Duration's nanosecond count as the raw tick count.
            timestamp: Duration::from_nanos(ticks),
            original_len: frame.len() as u32,
            data: Cow::Borrowed(&frame),
            options: vec![],
        })
        .unwrap();
    }
    let bytes = w.into_inner();
    let (events, error, r) = read_all(bytes.clone());
    assert!(error.is_none(), "{error:?}");
    let d = datagrams(&events);
    assert_eq!(d.len(), 2);
    assert_eq!(d[0].timestamp, Duration::from_nanos(ticks));
    assert_eq!(d[0].payload, payload);
    assert_eq!(r.format(), facebridge::io::capture::FileFormat::PcapNg);

    // Damage the second packet block's length field: the first still comes out.
    let mut damaged = bytes.clone();
    let epb_len = 32 + frame.len().div_ceil(4) * 4;
    let at = bytes.len() - epb_len;
    damaged[at + 4..at + 8].copy_from_slice(&0xffff_fff0u32.to_le_bytes());
    let (events, error, _) = read_all(damaged);
    assert_eq!(datagrams(&events).len(), 1);
    let err = error.expect("damage reported");
    let text = err.to_string();
    assert!(
        text.contains("test.pcap") && text.contains("after 1 packets"),
        "{text}"
    );
}

#[test]
fn fragment_flood_is_bounded_and_reported() {
    // 200 distinct datagrams that each send only their first fragment.
    let big = natnet_payload(3000, 5);
    let frames: Vec<Vec<u8>> = (0..200u16)
        .map(|id| ethernet(&ipv4_fragments(id, IPPROTO_UDP, &udp(1511, 1511, &big), 1480)[0]))
        .collect();
    let (events, error, r) = read_all(write_pcap(DataLink::ETHERNET, &frames));
    assert!(error.is_none());
    let reasons: Vec<IncompleteReason> = events
        .iter()
        .filter_map(|e| match e {
            CaptureEvent::Incomplete(i) => Some(i.reason),
            _ => None,
        })
        .collect();
    assert_eq!(reasons.len(), 200, "every datagram accounted for");
    let evicted = reasons
        .iter()
        .filter(|r| **r == IncompleteReason::Evicted)
        .count();
    assert_eq!(evicted, 200 - ReassemblyLimits::default().max_datagrams);
    assert_eq!(r.stats().incomplete, 200);
}

#[test]
fn real_motive_session_pcapng() {
    let path: std::path::PathBuf = [
        env!("CARGO_MANIFEST_DIR"),
        "tests/data/natnet/motive-2.1.0-natnet-3.0-session.pcapng",
    ]
    .iter()
    .collect();
    let mut r = CaptureReader::open(&path).unwrap();
    let mut d = Vec::new();
    while let Some(e) = r.next_event() {
        match e.unwrap() {
            CaptureEvent::Datagram(x) => d.push(x),
            other => panic!("{other:?}"),
        }
    }
    assert_eq!(d.len(), 550);
    assert_eq!(d[0].src, "192.168.0.100:49465".parse().unwrap());
    assert_eq!(d[0].dst, "192.168.0.255:1510".parse().unwrap());
    assert_eq!(d[10].dst, SocketAddrV4::new(GROUP, 1511));
    assert_eq!(d[10].payload.len(), 336);
    let golden =
        std::fs::read(path.with_file_name("motive-2.1.0-natnet-3.0-frame-162734.bin")).unwrap();
    assert_eq!(d[10].payload, golden, "pcapng #10 is the 162734 fixture");
    let last =
        std::fs::read(path.with_file_name("motive-2.1.0-natnet-3.0-frame-163251.bin")).unwrap();
    assert_eq!(d[549].payload, last);
    // 2017-10-29, microsecond resolution
    assert_eq!(d[10].timestamp.as_micros(), 1_509_244_025_141_882);
    assert_eq!(r.stats().packets, 550);
}
