//! `facebridge inspect` end to end: the binary on the real Motive captures in tests/data/natnet
//! (text and JSON), on damaged input, and `--listen` against an in-test fake server on 127.0.0.1.

use std::net::{Ipv4Addr, SocketAddrV4, UdpSocket};
use std::path::PathBuf;
use std::process::{Command, Output};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use facebridge::wire::natnet::{
    Description, FrameRepr, Header, MarkerSetDesc, MessageId, ModelDefRepr, Name, Sender,
    ServerExt, ServerInfo, Version,
};

fn data(name: &str) -> String {
    let p: PathBuf = [env!("CARGO_MANIFEST_DIR"), "tests", "data", "natnet", name]
        .iter()
        .collect();
    p.to_string_lossy().into_owned()
}

fn inspect(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_facebridge"))
        .arg("inspect")
        .args(args)
        .env_remove("RUST_LOG")
        .output()
        .expect("run facebridge")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

#[test]
fn real_session_pcapng_text() {
    let o = inspect(&[&data("motive-2.1.0-natnet-3.0-session.pcapng")]);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let text = stdout(&o);
    assert_eq!(text.lines().count(), 550, "every packet of the session");
    // Server info learned from the capture itself, then frames decoded with NatNet 3.0.
    assert!(text.contains("server info: \"Motive\" app 2.1.0.0 NatNet 3.0.0.0, data port 1511, multicast 239.255.42.99, clock 3312787 Hz"));
    assert!(text.contains("#10 "));
    assert!(text.contains("192.168.0.106:1511 -> 239.255.42.99:1511 336 B frame 162734: 0 marker sets, 1 rigid bodies, 0 skeletons, 6 labeled markers, timestamp 1356.116667 s"));
    assert!(text.contains("frame 163251"));
    assert!(text.contains("marker set \"RaceQuad\" [Marker1, Marker2, Marker3, Marker4, Marker5]"));
}

#[test]
fn real_session_pcapng_json_has_every_field() {
    let o = inspect(&["--json", &data("motive-2.1.0-natnet-3.0-session.pcapng")]);
    assert_eq!(o.status.code(), Some(0));
    let lines: Vec<serde_json::Value> = stdout(&o)
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON object per line"))
        .collect();
    assert_eq!(lines.len(), 550);
    let f = &lines[10];
    assert_eq!(f["index"], 10);
    assert_eq!(f["src"], "192.168.0.106:1511");
    assert_eq!(f["dst"], "239.255.42.99:1511");
    assert_eq!(f["length"], 336);
    assert_eq!(f["natnet_version"], "3.0");
    assert_eq!(f["message"], "FrameOfData");
    let body = &f["body"];
    assert_eq!(body["frame_number"], 162734);
    assert_eq!(body["labeled_markers"].as_array().unwrap().len(), 6);
    assert_eq!(body["labeled_markers"][0]["id"], 131073);
    let x = body["labeled_markers"][0]["position"][0].as_f64().unwrap();
    assert!((x - 0.1272162).abs() < 1e-6, "{x}");
    assert_eq!(body["suffix"]["transmit"], 1416497748722u64);
    let ts = body["suffix"]["timestamp"].as_f64().unwrap();
    assert!((ts - 1356.1166666666666).abs() < 1e-9);
    assert_eq!(lines[1]["message"], "ServerInfo");
    assert_eq!(lines[1]["body"]["ext"]["high_res_clock_frequency"], 3312787);
}

#[test]
fn raw_files_with_version_from_flag_or_from_an_earlier_server_info() {
    // Version learned from the server-info file given first.
    let o = inspect(&[
        &data("motive-1.9.0-natnet-2.9-serverinfo.bin"),
        &data("motive-1.9.0-natnet-2.9-frame-11823217.bin"),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stdout(&o));
    assert!(stdout(&o)
        .contains("frame 11823217: 2 marker sets, 1 rigid bodies, 0 skeletons, 3 labeled markers"));
    // Given on the command line.
    let o = inspect(&[
        "--natnet-version",
        "2.10",
        &data("motive-1.10-natnet-2.10-frame-109238-skeleton.bin"),
        &data("motive-1.10-natnet-2.10-modeldef-skeleton.bin"),
    ]);
    assert_eq!(o.status.code(), Some(0));
    let text = stdout(&o);
    assert!(text
        .contains("frame 109238: 3 marker sets, 1 rigid bodies, 1 skeletons, 44 labeled markers"));
    assert!(text.contains("skeleton \"Karlie\" id 4 (21 bones)"));
    // Neither: the user is told what to do, exit code 1.
    let o = inspect(&[&data("motive-2.1.0-natnet-3.0-frame-162734.bin")]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stdout(&o).contains("--natnet-version"));
    // -v prints the decoded fields indented.
    let o = inspect(&[
        "-v",
        "--natnet-version",
        "3.0",
        &data("motive-2.1.0-natnet-3.0-frame-162734.bin"),
    ]);
    assert_eq!(o.status.code(), Some(0));
    assert!(stdout(&o).contains("    FrameOfData("));
    assert!(stdout(&o).contains("frame_number: 162734"));
}

#[test]
fn damaged_packets_are_reported_with_offset_and_inspection_continues() {
    let dir = tempfile::tempdir().unwrap();
    let mut frame = std::fs::read(data("motive-2.1.0-natnet-3.0-frame-162734.bin")).unwrap();
    // Claim 1000 labeled markers in a 336-byte packet.
    let truncated = dir.path().join("truncated.bin");
    frame.truncate(200);
    frame[2..4].copy_from_slice(&196u16.to_le_bytes());
    std::fs::write(&truncated, &frame).unwrap();
    let o = inspect(&[
        "--natnet-version",
        "3.0",
        truncated.to_str().unwrap(),
        &data("motive-2.1.0-natnet-3.0-frame-163251.bin"),
    ]);
    assert_eq!(o.status.code(), Some(1));
    let text = stdout(&o);
    assert!(text.contains("truncated.bin error:"), "{text}");
    assert!(
        text.contains("offset"),
        "the byte where decoding stopped: {text}"
    );
    assert!(
        text.contains("frame 163251"),
        "inspection continued: {text}"
    );
    // A damaged capture: everything before the damage, then where it stopped.
    let pcap = std::fs::read(data("motive-2.1.0-natnet-3.0-session.pcapng")).unwrap();
    let cut = dir.path().join("cut.pcapng");
    std::fs::write(&cut, &pcap[..pcap.len() / 2]).unwrap();
    let o = inspect(&["--json", cut.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    let lines: Vec<serde_json::Value> = stdout(&o)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let last = lines.last().unwrap();
    let err = last["error"].as_str().unwrap();
    assert!(
        err.contains("damaged at byte") && err.contains("cut.pcapng"),
        "{err}"
    );
    assert!(lines.len() > 200, "packets before the damage were printed");
    assert!(lines[..lines.len() - 1]
        .iter()
        .all(|l| l.get("error").is_none()));
}

/// A minimal unicast Motive on 127.0.0.1: answers connect and model-definition requests and
/// streams frames to the client at 100 Hz.
fn fake_unicast_server(stop: Arc<AtomicBool>) -> (u16, std::thread::JoinHandle<()>) {
    let sock = UdpSocket::bind((Ipv4Addr::LOCALHOST, 0)).unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(2)))
        .unwrap();
    let port = sock.local_addr().unwrap().port();
    let v = Version::new(3, 0);
    let t = std::thread::spawn(move || {
        let mut client = None;
        let (mut buf, mut out) = ([0u8; 2048], vec![0u8; 4096]);
        let mut n_frame = 1;
        let mut next = Instant::now();
        let end = Instant::now() + Duration::from_secs(20);
        while !stop.load(Ordering::Relaxed) && Instant::now() < end {
            if let Ok((n, from)) = sock.recv_from(&mut buf) {
                let id = Header::parse(&buf[..n]).ok().map(|(h, _)| h.id);
                let len = match id.map(MessageId::from_u16) {
                    Some(Ok(MessageId::Connect)) => {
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
                        info.emit(&mut out).ok()
                    }
                    Some(Ok(MessageId::RequestModelDef)) => ModelDefRepr {
                        version: v,
                        descriptions: vec![Description::MarkerSet(MarkerSetDesc {
                            name: Name::from("Face"),
                            marker_names: vec![Name::from("Chin")],
                        })],
                    }
                    .emit(&mut out)
                    .ok(),
                    _ => None,
                };
                if let Some(len) = len {
                    sock.send_to(&out[..len], from).unwrap();
                }
            }
            if let (Some(c), true) = (client, Instant::now() >= next) {
                next += Duration::from_millis(10);
                let mut f = FrameRepr::new(v, n_frame);
                f.suffix.params = Some(0);
                n_frame += 1;
                let len = f.emit(&mut out).unwrap();
                let _ = sock.send_to(&out[..len], c);
            }
        }
    });
    (port, t)
}

#[test]
fn listen_against_a_fake_server_on_loopback() {
    let stop = Arc::new(AtomicBool::new(false));
    let (port, server) = fake_unicast_server(stop.clone());
    let port = port.to_string();
    let o = inspect(&[
        "--listen",
        "--unicast",
        "--server",
        "127.0.0.1",
        "--command-port",
        &port,
        "--count",
        "5",
        "--duration",
        "10",
        "--json",
    ]);
    stop.store(true, Ordering::Relaxed);
    server.join().unwrap();
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let lines: Vec<serde_json::Value> = stdout(&o)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let frames: Vec<_> = lines
        .iter()
        .filter(|l| l["message"] == "FrameOfData")
        .collect();
    assert_eq!(frames.len(), 5);
    assert_eq!(
        frames[0]["src"],
        format!(
            "{}",
            SocketAddrV4::new(Ipv4Addr::LOCALHOST, port.parse().unwrap())
        )
    );
    assert!(lines.iter().any(|l| l["event"] == "model_definitions"));
}

#[test]
fn listen_with_nobody_there_fails_after_the_duration() {
    let port = UdpSocket::bind((Ipv4Addr::LOCALHOST, 0))
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let o = inspect(&[
        "--listen",
        "--unicast",
        "--command-port",
        &port.to_string(),
        "--duration",
        "0.5",
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("no frames"));
}

#[test]
fn listen_flag_validation() {
    let o = inspect(&["--listen", "--server", "10.1.2.3"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--local"));
    let o = inspect(&["--listen", "--group", "10.0.0.1"]);
    assert_eq!(o.status.code(), Some(2));
    let o = inspect(&["--natnet-version", "9.9", "x.bin"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--natnet-version"));
    let o = inspect(&["--count", "3", "x.bin"]);
    assert_eq!(o.status.code(), Some(2), "--count needs --listen");
}
