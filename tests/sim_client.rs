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
