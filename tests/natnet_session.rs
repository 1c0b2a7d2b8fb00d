//! The real Motive 2.1 / NatNet 3.0 session (`…-session.pcapng`, 550 UDP packets): every packet
//! decodes, the handshake and frame stream have the documented shape, the extracted `.bin`
//! captures are byte-identical to their packets, and the official SampleClient's console output
//! for the same session agrees with our decode on all 251 frames it printed.
//!
//! The Ethernet/IPv4/UDP stripping below is deliberately minimal and test-local (no
//! fragmentation in this session; the full capture reader with reassembly lives in `src/io`).

use std::collections::HashMap;
use std::net::Ipv4Addr;

use facebridge::wire::natnet::*;
use pcap_file::pcapng::{Block, PcapNgReader};

const V3_0: Version = Version::new(3, 0);

fn data(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/natnet")
        .join(name)
}

#[derive(Debug)]
struct Udp {
    src: (Ipv4Addr, u16),
    dst: (Ipv4Addr, u16),
    payload: Vec<u8>,
}

/// Ethernet II (optionally one 802.1Q tag) → IPv4 (unfragmented) → UDP. `None` for anything else.
fn strip(frame: &[u8]) -> Option<Udp> {
    let mut eth_type = u16::from_be_bytes([*frame.get(12)?, *frame.get(13)?]);
    let mut ip = frame.get(14..)?;
    if eth_type == 0x8100 {
        eth_type = u16::from_be_bytes([*frame.get(16)?, *frame.get(17)?]);
        ip = frame.get(18..)?;
    }
    if eth_type != 0x0800 || ip.first()? >> 4 != 4 {
        return None;
    }
    let ihl = usize::from(ip.first()? & 0x0F) * 4;
    let total = usize::from(u16::from_be_bytes([*ip.get(2)?, *ip.get(3)?]));
    let frag = u16::from_be_bytes([*ip.get(6)?, *ip.get(7)?]);
    assert_eq!(frag & 0x3FFF, 0, "no IP fragments expected in this session");
    if *ip.get(9)? != 17 || total < ihl + 8 {
        return None;
    }
    let addr = |o: usize| -> Option<Ipv4Addr> {
        Some(Ipv4Addr::new(
            *ip.get(o)?,
            *ip.get(o + 1)?,
            *ip.get(o + 2)?,
            *ip.get(o + 3)?,
        ))
    };
    let udp = ip.get(ihl..total)?;
    let port =
        |o: usize| -> Option<u16> { Some(u16::from_be_bytes([*udp.get(o)?, *udp.get(o + 1)?])) };
    let udp_len = usize::from(port(4)?);
    Some(Udp {
        src: (addr(12)?, port(0)?),
        dst: (addr(16)?, port(2)?),
        payload: udp.get(8..udp_len)?.to_vec(),
    })
}

fn session() -> Vec<Udp> {
    let file = std::fs::File::open(data("motive-2.1.0-natnet-3.0-session.pcapng"))
        .expect("pcapng present");
    let mut reader = PcapNgReader::new(file).expect("pcapng header");
    let mut out = Vec::new();
    while let Some(block) = reader.next_block() {
        let data = match block.expect("well-formed block") {
            Block::EnhancedPacket(p) => p.data.into_owned(),
            Block::SimplePacket(p) => p.data.into_owned(),
            _ => continue,
        };
        out.push(strip(&data).expect("every packet is Ethernet/IPv4/UDP"));
    }
    out
}

const SERVER: Ipv4Addr = Ipv4Addr::new(192, 168, 0, 106);
const CLIENT: Ipv4Addr = Ipv4Addr::new(192, 168, 0, 100);

#[test]
fn every_packet_of_the_session_decodes() {
    let packets = session();
    assert_eq!(packets.len(), 550);
    let mut frames = Vec::new();
    let mut ids: HashMap<u16, usize> = HashMap::new();
    for (i, p) in packets.iter().enumerate() {
        let packet = Packet::parse(&p.payload, V3_0).unwrap_or_else(|e| panic!("packet #{i}: {e}"));
        *ids.entry(packet.id().as_u16()).or_default() += 1;
        if let Packet::FrameOfData(f) = &packet {
            assert_eq!(p.src, (SERVER, 1511), "#{i}");
            assert_eq!(p.dst, (Ipv4Addr::new(239, 255, 42, 99), 1511), "#{i}");
            frames.push((i, f.frame_number()));
        }
    }
    // 518 frames, 162734…163251 without gaps, from index 10 to the last packet.
    assert_eq!(frames.len(), 518);
    assert_eq!(frames.first(), Some(&(10, 162734)));
    assert_eq!(frames.last(), Some(&(549, 163251)));
    assert!(frames.windows(2).all(|w| w[1].1 == w[0].1 + 1), "no gaps");
    assert_eq!(ids.get(&7), Some(&518));
    assert_eq!(ids.get(&12), Some(&9));
    assert_eq!(ids.get(&13), Some(&9));

    // Handshake shape.
    assert!(matches!(
        Packet::parse(&packets[0].payload, V3_0),
        Ok(Packet::Discovery(_))
    ));
    assert_eq!(
        (packets[0].src, packets[0].dst),
        ((CLIENT, 49465), (Ipv4Addr::new(192, 168, 0, 255), 1510))
    );
    for i in [1, 3] {
        let Ok(Packet::ServerInfo(info)) = Packet::parse(&packets[i].payload, V3_0) else {
            panic!("#{i} server info")
        };
        assert_eq!(info.bitstream_version(), V3_0);
        assert_eq!(packets[i].src, (SERVER, 1510));
    }
    assert_eq!(
        packets[1].dst,
        (CLIENT, 49465),
        "answers the discovery's source port"
    );
    assert!(matches!(
        Packet::parse(&packets[2].payload, V3_0),
        Ok(Packet::Connect(ConnectView::Sender(_)))
    ));
    assert_eq!(
        (packets[2].src, packets[2].dst),
        ((CLIENT, 49467), (SERVER, 1510))
    );
    assert_eq!(packets[3].dst, (CLIENT, 49467));
    for (req, resp) in [
        (7, 9),
        (45, 46),
        (77, 78),
        (111, 112),
        (145, 146),
        (179, 180),
        (211, 212),
        (243, 244),
        (275, 276),
    ] {
        let Ok(Packet::EchoRequest(q)) = Packet::parse(&packets[req].payload, V3_0) else {
            panic!("#{req} echo request")
        };
        let Ok(Packet::EchoResponse(r)) = Packet::parse(&packets[resp].payload, V3_0) else {
            panic!("#{resp} echo response")
        };
        assert_eq!(q.client_timestamp, r.client_timestamp, "#{req}/#{resp}");
    }
    let Ok(Packet::Response(ResponseView::Value(v))) = Packet::parse(&packets[8].payload, V3_0)
    else {
        panic!("#8")
    };
    assert_eq!(v.as_f32(), 120.0);
    assert!(matches!(
        Packet::parse(&packets[18].payload, V3_0),
        Ok(Packet::UnrecognizedRequest(_))
    ));
    assert!(matches!(
        Packet::parse(&packets[20].payload, V3_0),
        Ok(Packet::ModelDef(_))
    ));

    // The extracted captures are these packets, byte for byte.
    for (i, file) in [
        (0, "motive-2.1.0-natnet-3.0-discovery-from-client.bin"),
        (1, "motive-2.1.0-natnet-3.0-serverinfo.bin"),
        (2, "motive-2.1.0-natnet-3.0-connect-from-client.bin"),
        (3, "motive-2.1.0-natnet-3.0-serverinfo.bin"),
        (
            4,
            "motive-2.1.0-natnet-3.0-request-opaque-service20-from-client.bin",
        ),
        (5, "motive-2.1.0-natnet-3.0-response-opaque-service20.bin"),
        (
            6,
            "motive-2.1.0-natnet-3.0-request-framerate-from-client.bin",
        ),
        (
            7,
            "motive-2.1.0-natnet-3.0-echo-request-from-client-first.bin",
        ),
        (8, "motive-2.1.0-natnet-3.0-response-framerate.bin"),
        (9, "motive-2.1.0-natnet-3.0-echo-response-first.bin"),
        (10, "motive-2.1.0-natnet-3.0-frame-162734.bin"),
        (
            14,
            "motive-2.1.0-natnet-3.0-request-analogsamplespermocapframe-from-client.bin",
        ),
        (
            15,
            "motive-2.1.0-natnet-3.0-response-analogsamplespermocapframe.bin",
        ),
        (
            17,
            "motive-2.1.0-natnet-3.0-request-testrequest-from-client.bin",
        ),
        (18, "motive-2.1.0-natnet-3.0-unrecognized-request.bin"),
        (
            19,
            "motive-2.1.0-natnet-3.0-request-modeldef-from-client.bin",
        ),
        (20, "motive-2.1.0-natnet-3.0-modeldef.bin"),
        (45, "motive-2.1.0-natnet-3.0-echo-request-from-client.bin"),
        (46, "motive-2.1.0-natnet-3.0-echo-response.bin"),
        (549, "motive-2.1.0-natnet-3.0-frame-163251.bin"),
    ] {
        assert_eq!(
            packets[i].payload,
            std::fs::read(data(file)).expect("capture"),
            "#{i} = {file}"
        );
    }
}

/// One frame as SampleClient printed it (values to 2 decimals).
#[derive(Debug, Default)]
struct Printed {
    timestamp: f64,
    software_ms: f64,
    system_ms: f64,
    other: usize,
    rigid_bodies: usize,
    labeled: usize,
}

fn sample_client_output() -> Vec<(i32, Printed)> {
    let text = std::fs::read_to_string(data(
        "motive-2.1.0-natnet-3.0-session-SampleClient-output.txt",
    ))
    .expect("txt");
    let mut out: Vec<(i32, Printed)> = Vec::new();
    let num = |s: &str| -> f64 {
        s.split_whitespace()
            .next()
            .and_then(|x| x.parse().ok())
            .expect("number")
    };
    let count = |s: &str| -> usize {
        s.split("Count=")
            .nth(1)
            .and_then(|x| x.trim_end_matches(']').parse().ok())
            .expect("count")
    };
    for line in text.lines() {
        let (key, value) = match line.split_once(" : ") {
            Some((k, v)) => (k.trim(), v.trim()),
            None => (line.trim(), ""),
        };
        if key == "FrameID" {
            out.push((value.parse().expect("frame id"), Printed::default()));
            continue;
        }
        let Some((_, p)) = out.last_mut() else {
            continue;
        };
        match key {
            "Timestamp" => p.timestamp = num(value),
            "Software latency" => p.software_ms = num(value),
            "System latency" => p.system_ms = num(value),
            _ if key.starts_with("Other Markers [Count=") => p.other = count(key),
            _ if key.starts_with("Rigid Bodies [Count=") => p.rigid_bodies = count(key),
            _ if key.starts_with("Labeled Markers [Count=") => p.labeled = count(key),
            _ => {}
        }
    }
    out
}

#[test]
fn sample_client_output_agrees_with_the_decode() {
    let packets = session();
    let Ok(Packet::ServerInfo(info)) = Packet::parse(&packets[1].payload, V3_0) else {
        panic!("server info")
    };
    let clock = info.ext.expect("3.0 extension").high_res_clock_frequency;
    let mut decoded = HashMap::new();
    for p in &packets {
        if let Ok(Packet::FrameOfData(f)) = Packet::parse(&p.payload, V3_0) {
            decoded.insert(f.frame_number(), f.to_repr());
        }
    }
    let printed = sample_client_output();
    assert_eq!(printed.len(), 251);
    assert_eq!((printed[0].0, printed[250].0), (162734, 162984));
    // Printed with 2 decimals: agree to half a unit in the last place (plus float slack).
    let agrees = |a: f64, b: f64| (a - b).abs() <= 0.005 + 1e-9;
    for (id, p) in &printed {
        let f = decoded
            .get(id)
            .unwrap_or_else(|| panic!("frame {id} in pcapng"));
        let (sw, sys) = f.suffix.latencies(clock).expect("3.0 ticks");
        assert!(
            agrees(f.suffix.timestamp.expect("timestamp"), p.timestamp),
            "frame {id} timestamp"
        );
        assert!(
            agrees(sw * 1e3, p.software_ms),
            "frame {id} software latency {sw} vs {}",
            p.software_ms
        );
        assert!(
            agrees(sys * 1e3, p.system_ms),
            "frame {id} system latency {sys} vs {}",
            p.system_ms
        );
        assert_eq!(
            (
                f.legacy_markers.len(),
                f.rigid_bodies.len(),
                f.labeled_markers.len()
            ),
            (p.other, p.rigid_bodies, p.labeled),
            "frame {id} counts"
        );
    }
}
