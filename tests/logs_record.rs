//! Recording: `facebridge record` against an in-test NatNet server on loopback, the
//! `Recording` wrapper, serial records, and a recorder whose disk stalls.

use std::io::Write;
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use facebridge::cli::record::{record, RecordConfig};
use facebridge::io::capture::{CaptureEvent, CaptureReader, CapturedDatagram};
use facebridge::io::natnet::DriverConfig;
use facebridge::io::record::{
    LogChannel, LogConfig, LogWriter, NatNetInterface, Recorder, Recording, TimeBase,
    LINKTYPE_USER0, LOG_COMMAND_PORT, LOG_DATA_PORT,
};
use facebridge::io::replay::{LoadOptions, ReplayLog};
use facebridge::natnet_client::{ClientConfig, Transport};
use facebridge::pipeline::{PacketKind, PacketSource, Received, SourceError};
use facebridge::wire::natnet::{
    Description, FrameOfData, FrameRepr, Header, MarkerSetDesc, MessageId, ModelDefRepr, Name,
    Sender, ServerExt, ServerInfo, Version,
};

const LO: Ipv4Addr = Ipv4Addr::LOCALHOST;

/// A unicast NatNet 3.0 server on loopback: answers connect and model-definition requests and
/// streams a frame every 5 ms to the connected client.
struct FakeServer {
    stop: Arc<AtomicBool>,
    /// Frames sent (the log must hold all of them up to the end of recording).
    sent: Arc<AtomicUsize>,
    thread: Option<JoinHandle<()>>,
}

impl FakeServer {
    fn start(command: SocketAddrV4) -> FakeServer {
        let sock = UdpSocket::bind(command).expect("bind fake server");
        sock.set_read_timeout(Some(Duration::from_millis(1)))
            .unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let sent = Arc::new(AtomicUsize::new(0));
        let (s2, sent2) = (stop.clone(), sent.clone());
        let v = Version::new(3, 0);
        let thread = std::thread::spawn(move || {
            let mut client: Option<SocketAddr> = None;
            let mut buf = [0u8; 2048];
            let mut out = vec![0u8; 8192];
            let mut frame = 100;
            let mut next_frame = Instant::now();
            while !s2.load(Ordering::Relaxed) {
                if let Ok((n, from)) = sock.recv_from(&mut buf) {
                    let Ok((h, _)) = Header::parse(&buf[..n]) else {
                        continue;
                    };
                    match MessageId::from_u16(h.id) {
                        Ok(MessageId::Connect) => {
                            client = Some(from);
                            let info = ServerInfo {
                                sender: Sender::new("Motive", [3, 0, 0, 0]),
                                ext: Some(ServerExt {
                                    high_res_clock_frequency: 1_000_000,
                                    data_port: 0,
                                    is_multicast: false,
                                    multicast_group: [239, 255, 42, 99],
                                }),
                            };
                            let len = info.emit(&mut out).unwrap();
                            sock.send_to(&out[..len], from).unwrap();
                        }
                        Ok(MessageId::RequestModelDef) => {
                            let defs = ModelDefRepr {
                                version: v,
                                descriptions: vec![Description::MarkerSet(MarkerSetDesc {
                                    name: Name::from("Face"),
                                    marker_names: vec![Name::from("Chin"), Name::from("Nose")],
                                })],
                            };
                            let len = defs.emit(&mut out).unwrap();
                            sock.send_to(&out[..len], from).unwrap();
                        }
                        _ => {}
                    }
                }
                if let Some(c) = client {
                    if Instant::now() >= next_frame {
                        next_frame += Duration::from_millis(5);
                        let mut f = FrameRepr::new(v, frame);
                        f.suffix.params = Some(0);
                        let len = f.emit(&mut out).unwrap();
                        frame += 1;
                        if sock.send_to(&out[..len], c).is_ok() {
                            sent2.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                }
            }
        });
        FakeServer {
            stop,
            sent,
            thread: Some(thread),
        }
    }
}

impl Drop for FakeServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn free_port() -> u16 {
    UdpSocket::bind((LO, 0))
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn datagrams(path: &std::path::Path) -> Vec<CapturedDatagram> {
    let reader = CaptureReader::open(path).expect("open log");
    reader
        .map(|e| match e.expect("log reads back without error") {
            CaptureEvent::Datagram(d) => d,
            other => panic!("unexpected event {other:?}"),
        })
        .collect()
}

#[test]
fn record_from_a_natnet_server_for_one_second() {
    let server_addr = SocketAddrV4::new(LO, free_port());
    let server = FakeServer::start(server_addr);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("take.pcapng");
    let mut client = ClientConfig::new(server_addr, Transport::Unicast);
    client.connect_retry = Duration::from_millis(100);
    client.modeldef_retry = Duration::from_millis(100);
    let config = RecordConfig {
        out: out.clone(),
        driver: DriverConfig::new(client, LO),
        duration: Some(Duration::from_secs(1)),
        connect_timeout: Duration::from_secs(5),
    };
    let stop = AtomicBool::new(false);
    let summary = record(&config, &stop).expect("record");
    // Read after the server thread has ended: it counts a frame after sending it.
    let sent_counter = server.sent.clone();
    drop(server);
    let sent = sent_counter.load(Ordering::Relaxed) as u64;
    assert!(
        summary.frames <= sent,
        "{} frames logged, {sent} sent",
        summary.frames
    );
    assert_eq!(summary.version, Version::new(3, 0));
    assert_eq!(summary.stats.dropped, 0);
    assert!(
        summary.frames >= 50,
        "only {} frames in ~1 s at 200 Hz",
        summary.frames
    );
    assert_eq!(summary.stats.written, summary.frames + summary.control);

    let d = datagrams(&out);
    assert_eq!(d.len() as u64, summary.stats.written);
    // Server info first, on the command port, then the model definitions.
    assert_eq!(d[0].src.port(), LOG_COMMAND_PORT);
    assert_eq!(
        Header::peek_id(&d[0].payload),
        Some(MessageId::ServerInfo.as_u16())
    );
    let info = ServerInfo::parse(&d[0].payload).unwrap();
    assert_eq!(info.bitstream_version(), Version::new(3, 0));
    assert!(d.iter().any(|x| x.src.port() == LOG_COMMAND_PORT
        && Header::peek_id(&x.payload) == Some(MessageId::ModelDef.as_u16())));
    // Every frame on the data port, in order, consecutive, with increasing times.
    let frames: Vec<&CapturedDatagram> = d
        .iter()
        .filter(|x| Header::peek_id(&x.payload) == Some(MessageId::FrameOfData.as_u16()))
        .collect();
    assert_eq!(frames.len() as u64, summary.frames);
    let numbers: Vec<i32> = frames
        .iter()
        .map(|x| {
            assert_eq!(x.src.port(), LOG_DATA_PORT);
            FrameOfData::parse(&x.payload, Version::new(3, 0))
                .expect("frame decodes")
                .frame_number()
        })
        .collect();
    for w in numbers.windows(2) {
        assert_eq!(w[1], w[0] + 1, "a frame is missing from the log");
    }
    for w in d.windows(2) {
        assert!(w[1].timestamp >= w[0].timestamp);
    }
    let span = d.last().unwrap().timestamp - d[0].timestamp;
    assert!(
        span > Duration::from_millis(500) && span < Duration::from_secs(5),
        "{span:?}"
    );
    // Nanosecond timestamps: not all on microsecond boundaries.
    assert!(d.iter().any(|x| x.timestamp.subsec_nanos() % 1000 != 0));

    // The replay loader restores the kinds and the version.
    let log = ReplayLog::load(&out, LoadOptions::default()).unwrap();
    assert_eq!(log.natnet_version(), Some(Version::new(3, 0)));
    assert_eq!(log.packets()[0].kind, PacketKind::Command);
    assert_eq!(
        log.packets()
            .iter()
            .filter(|p| p.kind == PacketKind::Data)
            .count() as u64,
        summary.frames
    );

    tshark_reads_udp(&out, d.len());
}

/// Optional: tshark dissects the log as IPv4/UDP (skipped with a note when it is absent).
fn tshark_reads_udp(path: &std::path::Path, expected: usize) {
    let out = match std::process::Command::new("tshark")
        .arg("-r")
        .arg(path)
        .args([
            "-T",
            "fields",
            "-e",
            "udp.srcport",
            "-e",
            "ip.checksum.status",
        ])
        .args(["-e", "udp.checksum.status"])
        .args([
            "-o",
            "ip.check_checksum:TRUE",
            "-o",
            "udp.check_checksum:TRUE",
        ])
        .output()
    {
        Ok(o) => o,
        Err(_) => {
            eprintln!(
                "note: tshark is not installed; the Wireshark compatibility check was skipped"
            );
            return;
        }
    };
    assert!(
        out.status.success(),
        "tshark failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), expected, "tshark saw a different packet count");
    for l in lines {
        let mut f = l.split('\t');
        let port = f.next().unwrap_or("");
        assert!(port == "1510" || port == "1511", "not UDP 1510/1511: {l}");
        // Checksum status: 0 = bad, 1 = good, 2 = unverified.
        assert_eq!(
            f.next().unwrap_or(""),
            "1",
            "IPv4 header checksum not good: {l}"
        );
        assert_eq!(f.next().unwrap_or(""), "1", "UDP checksum not good: {l}");
    }
}

/// A source yielding scripted packets, then `End`.
struct Script {
    packets: Vec<(PacketKind, Vec<u8>)>,
    next: usize,
}

impl PacketSource for Script {
    fn next_packet(&mut self, buf: &mut [u8]) -> Result<Received, SourceError> {
        let Some((kind, bytes)) = self.packets.get(self.next) else {
            return Err(SourceError::End);
        };
        self.next += 1;
        buf[..bytes.len()].copy_from_slice(bytes);
        Ok(Received {
            len: bytes.len(),
            recv_ns: 1_000_000 * self.next as u64,
            kind: *kind,
        })
    }
}

#[test]
fn recording_wrapper_forwards_and_records_every_packet() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("wrap.pcapng");
    let packets: Vec<(PacketKind, Vec<u8>)> = (0..50u8)
        .map(|i| {
            let kind = if i % 10 == 0 {
                PacketKind::Command
            } else {
                PacketKind::Data
            };
            (kind, vec![i; 1 + usize::from(i) * 37])
        })
        .collect();
    let recorder = Recorder::start(
        &path,
        &LogConfig::natnet(NatNetInterface::loopback("natnet 127.0.0.1:1510 unicast")),
    )
    .unwrap();
    let counters = recorder.counters();
    let mut rec = Recording::new(
        Script {
            packets: packets.clone(),
            next: 0,
        },
        recorder,
        LogChannel::NatNet,
    );
    let mut buf = vec![0u8; 65536];
    let mut seen = Vec::new();
    loop {
        match rec.next_packet(&mut buf) {
            Ok(rx) => seen.push((rx.kind, buf[..rx.len].to_vec(), rx.recv_ns)),
            Err(SourceError::End) => break,
            Err(e) => panic!("{e}"),
        }
    }
    // Forwarded unchanged.
    assert_eq!(seen.len(), packets.len());
    for (s, p) in seen.iter().zip(&packets) {
        assert_eq!((s.0, &s.1), (p.0, &p.1));
    }
    drop(rec); // dropping finalises the log
    assert!(counters.is_finished());
    assert_eq!(counters.stats().written, 50);
    let d = datagrams(&path);
    assert_eq!(d.len(), 50);
    for ((x, p), s) in d.iter().zip(&packets).zip(&seen) {
        assert_eq!(x.payload, p.1);
        let want = if p.0 == PacketKind::Command {
            LOG_COMMAND_PORT
        } else {
            LOG_DATA_PORT
        };
        assert_eq!(x.src.port(), want);
        let _ = s;
    }
    // Timestamps keep the exact nanosecond spacing of the receive stamps.
    for (w, s) in d.windows(2).zip(seen.windows(2)) {
        assert_eq!(
            (w[1].timestamp - w[0].timestamp).as_nanos() as u64,
            s[1].2 - s[0].2
        );
    }
}

#[test]
fn serial_frames_go_to_a_user0_interface_and_replay_as_data() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("serial.pcapng");
    let mut config = LogConfig::natnet(NatNetInterface::loopback("natnet 127.0.0.1:1510"));
    config.serial = Some("serial /dev/ttyUSB0 921600".into());
    let mut recorder = Recorder::start(&path, &config).unwrap();
    for i in 0..10u8 {
        assert!(recorder.record(
            LogChannel::Serial,
            PacketKind::Data,
            u64::from(i) * 4_000_000,
            &[0xA5, i, i, i]
        ));
    }
    assert!(recorder.record(
        LogChannel::NatNet,
        PacketKind::Command,
        50_000_000,
        b"\x01\x00\x00\x00"
    ));
    recorder.finish().unwrap();
    let reader = CaptureReader::open(&path)
        .unwrap()
        .pass_link_types(&[LINKTYPE_USER0]);
    let events: Vec<CaptureEvent> = reader.map(|e| e.unwrap()).collect();
    assert_eq!(events.len(), 11);
    for (i, e) in events[..10].iter().enumerate() {
        match e {
            CaptureEvent::Link(l) => {
                assert_eq!(l.link_type, LINKTYPE_USER0);
                assert_eq!(l.interface, 1);
                assert_eq!(l.data, vec![0xA5, i as u8, i as u8, i as u8]);
            }
            other => panic!("{other:?}"),
        }
    }
    let log = ReplayLog::load(&path, LoadOptions::default()).unwrap();
    assert_eq!(log.packets().len(), 11);
    assert!(log.packets()[..10]
        .iter()
        .all(|p| p.serial && p.kind == PacketKind::Data));
    assert_eq!(log.packets()[3].t_ns, 12_000_000);
    assert_eq!(log.packets()[10].kind, PacketKind::Command);
    // The interface descriptions name the sources (pcapng IDB options, read raw here).
    let bytes = std::fs::read(&path).unwrap();
    let has = |s: &str| bytes.windows(s.len()).any(|w| w == s.as_bytes());
    assert!(has("serial /dev/ttyUSB0 921600"));
    assert!(has("natnet 127.0.0.1:1510"));
    assert!(has("facebridge"));
}

/// A writer whose `write` blocks while the gate is closed.
#[derive(Clone)]
struct Gate(Arc<(Mutex<bool>, Condvar)>);

impl Write for Gate {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let (lock, cv) = &*self.0;
        let mut open = lock.lock().unwrap();
        while !*open {
            open = cv.wait(open).unwrap();
        }
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

#[test]
fn a_stalled_writer_counts_drops_and_never_blocks_the_source() {
    let gate = Gate(Arc::new((Mutex::new(true), Condvar::new())));
    let mut config = LogConfig::natnet(NatNetInterface::loopback("natnet test"));
    config.pool = 8;
    config.max_packet = 2048;
    let writer = LogWriter::new(std::path::Path::new("<gate>"), gate.clone(), &config).unwrap();
    *gate.0 .0.lock().unwrap() = false; // the disk stalls from now on
    let mut recorder = Recorder::start_with(writer, &config, TimeBase::now()).unwrap();
    let counters = recorder.counters();
    let packet = [7u8; 1000];
    let started = Instant::now();
    let mut accepted = 0;
    for i in 0..1000u64 {
        if recorder.record(LogChannel::NatNet, PacketKind::Data, i, &packet) {
            accepted += 1;
        }
    }
    let took = started.elapsed();
    // Generous bound for a busy debug build: 1000 non-blocking copies, no waiting on the disk.
    assert!(took < Duration::from_secs(1), "recording took {took:?}");
    assert_eq!(accepted, 8, "exactly the pool's buffers are in flight");
    let s = counters.stats();
    assert_eq!(s.recorded, 8);
    assert_eq!(s.dropped, 992);
    // Too large for a buffer: dropped and counted as such.
    assert!(!recorder.record(LogChannel::NatNet, PacketKind::Data, 0, &[0u8; 4096]));
    assert_eq!(counters.stats().too_large, 1);
    // The disk recovers: everything accepted is written.
    {
        let (lock, cv) = &*gate.0;
        *lock.lock().unwrap() = true;
        cv.notify_all();
    }
    let s = recorder.finish().unwrap();
    assert_eq!(s.written, 8);
    assert_eq!(s.dropped, 993);
}
