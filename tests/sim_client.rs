//! The project's own NatNet client (`io::natnet::NatNetDriver`) against the simulator on
//! loopback, unicast and multicast, for a 2.x, a 3.0 and a 4.x server: handshake, the `Face`
//! marker labels from the model definitions, and a stream of decodable, consecutive frames.
//! Every wait is bounded.

use std::net::Ipv4Addr;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use facebridge::io::natnet::{DriverConfig, NatNetDriver};
use facebridge::natnet_client::{ClientConfig, Event, Transport as ClientTransport};
use facebridge::sim::natnet::{SimConfig, SimServer, Transport, DEFAULT_GROUP, FACE_MARKER_SET};
use facebridge::sim::performance::{Performance, PerformanceConfig};
use facebridge::wire::natnet::Version;

fn performance() -> Performance {
    static BASE: OnceLock<Performance> = OnceLock::new();
    BASE.get_or_init(|| {
        Performance::load_ict(PerformanceConfig {
            rate_hz: 500.0,
            ..PerformanceConfig::default()
        })
        .unwrap()
    })
    .clone()
}

fn run(version: Version, multicast: bool) {
    let config = SimConfig {
        natnet_version: version,
        transport: if multicast {
            Transport::default()
        } else {
            Transport::Unicast
        },
        ..SimConfig::default()
    };
    let sim = SimServer::spawn_with(config, performance()).unwrap();
    let transport = if multicast {
        ClientTransport::Multicast {
            group: DEFAULT_GROUP,
            // A 2.x server does not announce its data port: configure it.
            data_port: sim.data_addr().port(),
        }
    } else {
        ClientTransport::Unicast
    };
    let mut driver_config = DriverConfig::new(
        ClientConfig::new(sim.command_addr(), transport),
        Ipv4Addr::LOCALHOST,
    );
    driver_config.bind_group = true;
    let mut driver = NatNetDriver::connect(driver_config).unwrap();
    let mut numbers = Vec::new();
    let mut server_version = None;
    let mut got_model_def = false;
    let start = Instant::now();
    while numbers.len() < 300 && start.elapsed() < Duration::from_secs(5) {
        if let Some(f) = driver.poll(Duration::from_millis(20)).unwrap() {
            assert_eq!(f.frame.marker_sets().count(), 2);
            numbers.push(f.frame.frame_number());
        }
        while let Some(e) = driver.poll_event() {
            match e {
                Event::ServerInfo { version, .. } => server_version = Some(version),
                Event::ModelDef { .. } => got_model_def = true,
                other => panic!("{version} multicast={multicast}: unexpected {other:?}"),
            }
        }
    }
    let what = format!("{version} multicast={multicast}");
    assert_eq!(server_version, Some(version), "{what}");
    assert!(got_model_def, "{what}: no model definitions");
    let labels = driver
        .client()
        .labels()
        .marker_set(FACE_MARKER_SET)
        .unwrap_or_else(|| panic!("{what}: no Face marker set"))
        .to_vec();
    assert_eq!(labels, performance().marker_labels(), "{what}");
    assert!(numbers.len() >= 300, "{what}: {} frames", numbers.len());
    let consecutive = numbers.windows(2).filter(|w| w[1] == w[0] + 1).count();
    assert!(
        consecutive as f64 >= 0.95 * (numbers.len() - 1) as f64,
        "{what}: {consecutive} of {} consecutive",
        numbers.len() - 1
    );
    let stats = sim.stop().unwrap();
    assert!(stats.server.connects >= 1, "{what}");
    assert!(stats.server.model_defs >= 1, "{what}");
}

#[test]
fn client_streams_from_a_2_10_server() {
    run(Version::new(2, 10), false);
    run(Version::new(2, 10), true);
}

#[test]
fn client_streams_from_a_3_0_server() {
    run(Version::new(3, 0), false);
    run(Version::new(3, 0), true);
}

#[test]
fn client_streams_from_a_4_1_server() {
    run(Version::new(4, 1), false);
    run(Version::new(4, 1), true);
}

/// The reconnection case with the real simulator: the client streams from it, the
/// simulator is stopped (the client notices the silence and starts reconnecting), then started
/// again on the same command port; the client reconnects by itself, learns the server info and model
/// definitions again and streams the new session's frames.
#[test]
fn client_reconnects_after_the_simulator_is_stopped_and_started_again() {
    let config = SimConfig {
        natnet_version: Version::new(3, 0),
        transport: Transport::Unicast,
        ..SimConfig::default()
    };
    let sim = SimServer::spawn_with(config.clone(), performance()).unwrap();
    let command_addr = sim.command_addr();
    let mut client_config = ClientConfig::new(command_addr, ClientTransport::Unicast);
    client_config.silence_timeout = Duration::from_millis(400);
    client_config.connect_retry = Duration::from_millis(100);
    let mut driver =
        NatNetDriver::connect(DriverConfig::new(client_config, Ipv4Addr::LOCALHOST)).unwrap();

    #[derive(Default)]
    struct Seen {
        frames: usize,
        server_infos: usize,
        model_defs: usize,
        disconnects: usize,
        reconnects: usize,
    }
    let pump = |driver: &mut NatNetDriver, seen: &mut Seen, until: &dyn Fn(&Seen) -> bool| {
        let start = Instant::now();
        while !until(seen) && start.elapsed() < Duration::from_secs(10) {
            if driver.poll(Duration::from_millis(20)).unwrap().is_some() {
                seen.frames += 1;
            }
            while let Some(e) = driver.poll_event() {
                match e {
                    Event::ServerInfo { .. } => seen.server_infos += 1,
                    Event::ModelDef { .. } => seen.model_defs += 1,
                    Event::Disconnected(_) => seen.disconnects += 1,
                    Event::Reconnecting { .. } => seen.reconnects += 1,
                    Event::Malformed { .. } => {}
                }
            }
        }
    };

    let mut seen = Seen::default();
    pump(&mut driver, &mut seen, &|s| s.frames >= 50);
    assert!(seen.frames >= 50, "first session: {} frames", seen.frames);
    assert_eq!((seen.server_infos, seen.disconnects), (1, 0));

    sim.stop().unwrap();
    pump(&mut driver, &mut seen, &|s| {
        s.disconnects >= 1 && s.reconnects >= 1
    });
    assert!(seen.disconnects >= 1, "the silence was not noticed");
    assert!(seen.reconnects >= 1, "no reconnect attempt");

    let restarted = SimConfig {
        command_port: command_addr.port(),
        ..config
    };
    let sim = SimServer::spawn_with(restarted, performance()).unwrap();
    assert_eq!(sim.command_addr(), command_addr);
    let before = seen.frames;
    pump(&mut driver, &mut seen, &|s| {
        s.server_infos >= 2 && s.frames >= before + 50
    });
    assert!(seen.server_infos >= 2, "no server info after the restart");
    // The model definitions are the same, so the client's generation (and its ModelDef event)
    // does not move; the restarted server answering a request proves they were re-requested.
    assert_eq!(seen.model_defs, 1);
    assert!(
        seen.frames >= before + 50,
        "second session: {} frames",
        seen.frames - before
    );
    let labels = driver
        .client()
        .labels()
        .marker_set(FACE_MARKER_SET)
        .expect("Face marker set after the reconnect")
        .to_vec();
    assert_eq!(labels, performance().marker_labels());
    let stats = sim.stop().unwrap();
    assert!(
        stats.server.connects >= 1,
        "the restarted simulator saw no connect"
    );
    assert!(
        stats.server.model_defs >= 1,
        "model definitions not re-requested from the restarted simulator"
    );
}
