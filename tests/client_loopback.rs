//! The NatNet client driver against an in-test fake Motive on 127.0.0.1 (built with the wire
//! crate's emit code): handshake, model definitions, frames in unicast and in multicast (joined
//! on the loopback interface, TTL 0), keep-alives, and reconnection after the server is stopped
//! and started again. Every wait is bounded.

use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use facebridge::io::natnet::{DriverConfig, NatNetDriver};
use facebridge::io::udp::{bind_sender, SenderConfig};
use facebridge::natnet_client::{ClientConfig, Event, Transport};
use facebridge::wire::natnet::{
    Description, FrameRepr, Header, MarkerSetDesc, MessageId, ModelDefRepr, Name, Sender,
    ServerExt, ServerInfo, Version,
};

const LO: Ipv4Addr = Ipv4Addr::LOCALHOST;
const GROUP: Ipv4Addr = Ipv4Addr::new(239, 255, 42, 99);

struct FakeServer {
    stop: Arc<AtomicBool>,
    keepalives: Arc<AtomicUsize>,
    thread: Option<JoinHandle<()>>,
}

impl FakeServer {
    /// `multicast_port = Some(p)`: frames to GROUP:p; `None`: unicast to the connected client.
    fn start(command: SocketAddrV4, multicast_port: Option<u16>, first_frame: i32) -> FakeServer {
        let sock = UdpSocket::bind(command).expect("bind fake server");
        sock.set_read_timeout(Some(Duration::from_millis(2)))
            .unwrap();
        let data_tx = bind_sender(&{
            let mut c = SenderConfig::multicast(SocketAddrV4::new(LO, 0), LO);
            c.multicast_ttl = 0;
            c
        })
        .unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let keepalives = Arc::new(AtomicUsize::new(0));
        let (s2, k2) = (stop.clone(), keepalives.clone());
        let v = Version::new(3, 0);
        let thread = std::thread::spawn(move || {
            let mut client: Option<SocketAddr> = None;
            let mut buf = [0u8; 2048];
            let mut out = vec![0u8; 4096];
            let mut frame = first_frame;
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
                                    data_port: multicast_port.unwrap_or(0),
                                    is_multicast: multicast_port.is_some(),
                                    multicast_group: GROUP.octets(),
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
                        Ok(MessageId::KeepAlive) => {
                            k2.fetch_add(1, Ordering::Relaxed);
                        }
                        _ => {}
                    }
                }
                if Instant::now() >= next_frame {
                    next_frame += Duration::from_millis(10);
                    let mut f = FrameRepr::new(v, frame);
                    f.suffix.params = Some(0);
                    let len = f.emit(&mut out).unwrap();
                    frame += 1;
                    match (multicast_port, client) {
                        (Some(p), _) => {
                            let _ = data_tx.send_to(&out[..len], SocketAddrV4::new(GROUP, p));
                        }
                        (None, Some(c)) => {
                            let _ = sock.send_to(&out[..len], c);
                        }
                        (None, None) => {}
                    }
                }
            }
        });
        FakeServer {
            stop,
            keepalives,
            thread: Some(thread),
        }
    }

    fn stop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            t.join().unwrap();
        }
    }
}

impl Drop for FakeServer {
    fn drop(&mut self) {
        self.stop();
    }
}

fn free_port() -> u16 {
    UdpSocket::bind((LO, 0))
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn config(server: SocketAddrV4, transport: Transport) -> DriverConfig {
    let mut c = ClientConfig::new(server, transport);
    c.connect_retry = Duration::from_millis(100);
    c.modeldef_retry = Duration::from_millis(100);
    c.keepalive_interval = Duration::from_millis(200);
    c.silence_timeout = Duration::from_millis(400);
    let mut d = DriverConfig::new(c, LO);
    d.bind_group = true;
    d
}

/// Polls until `n` frames arrived (or `limit` passes); returns (frames, events, first frame number).
fn run(driver: &mut NatNetDriver, n: usize, limit: Duration) -> (usize, Vec<Event>, Vec<i32>) {
    let deadline = Instant::now() + limit;
    let mut frames = Vec::new();
    let mut events = Vec::new();
    while frames.len() < n && Instant::now() < deadline {
        if let Some(f) = driver.poll(Duration::from_millis(20)).expect("poll") {
            frames.push(f.frame.frame_number());
        }
        events.extend(std::iter::from_fn(|| driver.poll_event()));
    }
    (frames.len(), events, frames)
}

#[test]
fn unicast_handshake_modeldef_frames_keepalive() {
    let server = SocketAddrV4::new(LO, free_port());
    let mut fake = FakeServer::start(server, None, 1000);
    let mut d = NatNetDriver::connect(config(server, Transport::Unicast)).unwrap();
    let (n, events, numbers) = run(&mut d, 60, Duration::from_secs(5));
    assert_eq!(n, 60, "frames in unicast; events {events:?}");
    assert!(events.iter().any(|e| matches!(e, Event::ServerInfo { .. })));
    assert!(events
        .iter()
        .any(|e| matches!(e, Event::ModelDef { generation: 1 })));
    assert_eq!(
        d.client().labels().marker_set("Face").unwrap(),
        &["Chin", "Nose"]
    );
    assert!(numbers.windows(2).all(|w| w[1] > w[0]));
    assert!(
        fake.keepalives.load(Ordering::Relaxed) >= 1,
        "keep-alives reach the server"
    );
    fake.stop();
}

#[test]
fn multicast_frames_on_the_loopback_interface() {
    let server = SocketAddrV4::new(LO, free_port());
    let data_port = free_port();
    let mut fake = FakeServer::start(server, Some(data_port), 5);
    let transport = Transport::Multicast {
        group: GROUP,
        data_port,
    };
    let mut d = match NatNetDriver::connect(config(server, transport)) {
        Ok(d) => d,
        Err(e) => panic!("MULTICAST ON LOOPBACK REFUSED: {e} — report to the lead"),
    };
    let (n, events, _) = run(&mut d, 30, Duration::from_secs(5));
    assert_eq!(
        n, 30,
        "multicast frames joined on 127.0.0.1 did not arrive (kernel refuses multicast on lo?) events {events:?}"
    );
    assert!(events.iter().any(|e| matches!(e, Event::ModelDef { .. })));
    assert_eq!(
        fake.keepalives.load(Ordering::Relaxed),
        0,
        "no keep-alives in multicast"
    );
    fake.stop();
}

#[test]
fn reconnects_after_the_server_is_stopped_and_started_again() {
    let server = SocketAddrV4::new(LO, free_port());
    let mut fake = FakeServer::start(server, None, 50_000);
    let mut d = NatNetDriver::connect(config(server, Transport::Unicast)).unwrap();
    let (n, _, _) = run(&mut d, 20, Duration::from_secs(5));
    assert_eq!(n, 20);
    fake.stop();
    drop(fake);
    // Quiet: the client notices within the silence timeout and keeps trying.
    let deadline = Instant::now() + Duration::from_secs(3);
    let mut lost = false;
    while !lost && Instant::now() < deadline {
        let _ = d.poll(Duration::from_millis(20)).unwrap();
        lost = std::iter::from_fn(|| d.poll_event()).any(|e| matches!(e, Event::Disconnected(_)));
    }
    assert!(lost, "disconnect detected");
    // The restarted server counts frames from 1 again.
    let mut fake = FakeServer::start(server, None, 1);
    let (n, events, numbers) = run(&mut d, 20, Duration::from_secs(5));
    assert_eq!(n, 20, "frames after restart; events {events:?}");
    assert!(numbers[0] < 1000);
    assert!(events.iter().any(|e| matches!(e, Event::ServerInfo { .. })));
    assert!(d.client().stats().reconnects >= 1);
    assert!(d.client().model_defs().is_some());
    fake.stop();
}
