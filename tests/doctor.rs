//! `facebridge doctor` on loopback only: no server (the verdict says nobody answered), the
//! simulator streaming by multicast (frames arrive on lo, the flags say --multicast), and by
//! unicast (the fallback is found), a data port held by another program (a conflict), plus the
//! binary's exit codes.

use std::net::{Ipv4Addr, SocketAddrV4, UdpSocket};
use std::process::Command;
use std::time::Duration;

use facebridge::cli::doctor::{diagnose, DoctorConfig};
use facebridge::sim::natnet::{SimConfig, SimServer, Transport};

/// A UDP port nothing listens on (bound, then released).
fn free_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn config(command_port: u16, data_port: u16) -> DoctorConfig {
    DoctorConfig {
        server: SocketAddrV4::new(Ipv4Addr::LOCALHOST, command_port),
        local: Ipv4Addr::LOCALHOST,
        group: Ipv4Addr::new(239, 255, 42, 99),
        data_port,
        wait: Duration::from_millis(600),
        interfaces: vec![Ipv4Addr::LOCALHOST],
    }
}

#[test]
fn no_server_is_the_verdict() {
    let r = diagnose(&config(free_port(), free_port()));
    assert!(!r.ok);
    assert!(!r.server_answered);
    assert!(
        r.verdict
            .starts_with("verdict: no NatNet server answered at 127.0.0.1:"),
        "{}",
        r.verdict
    );
    assert!(r.lines.iter().any(|l| l.starts_with("interfaces:")));
    assert!(
        r.lines.iter().any(|l| l.contains("127.0.0.1")),
        "{:?}",
        r.lines
    );
}

#[test]
fn multicast_frames_on_loopback_give_the_multicast_flags() {
    let sim = SimServer::spawn(SimConfig::default()).unwrap();
    let r = diagnose(&config(sim.command_addr().port(), sim.data_addr().port()));
    drop(sim);
    assert!(r.server_answered, "{:#?}", r.lines);
    assert!(r.ok, "{:#?}\n{}", r.lines, r.verdict);
    assert!(r.multicast_frames[0].1 > 10, "{:?}", r.multicast_frames);
    assert!(
        r.verdict.contains("by multicast on")
            && r.verdict.contains("--local 127.0.0.1 --multicast"),
        "{}",
        r.verdict
    );
    assert!(
        r.lines
            .iter()
            .any(|l| l.contains("handshake") && l.contains("facebridge-sim 3.0")),
        "{:#?}",
        r.lines
    );
    assert!(r.lines.iter().any(|l| l.starts_with("model definitions: ")));
}

#[test]
fn a_unicast_server_is_found_by_the_fallback() {
    let sim = SimServer::spawn(SimConfig {
        transport: Transport::Unicast,
        ..SimConfig::default()
    })
    .unwrap();
    let r = diagnose(&config(sim.command_addr().port(), sim.data_addr().port()));
    drop(sim);
    assert!(r.ok, "{:#?}\n{}", r.lines, r.verdict);
    assert_eq!(r.multicast_frames[0].1, 0, "{:?}", r.multicast_frames);
    assert!(r.unicast_frames > 10);
    assert!(
        r.verdict.contains("by unicast only") && r.verdict.contains("--unicast"),
        "{}",
        r.verdict
    );
}

#[test]
fn the_binary_exits_1_without_a_server_and_prints_the_verdict() {
    let out = Command::new(env!("CARGO_BIN_EXE_facebridge"))
        .args([
            "doctor",
            "--command-port",
            &free_port().to_string(),
            "--data-port",
            &free_port().to_string(),
            "--interface",
            "127.0.0.1",
            "--wait",
            "0.3",
        ])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{text}");
    assert!(
        text.lines()
            .any(|l| l.starts_with("verdict: no NatNet server answered")),
        "{text}"
    );
    let bad = Command::new(env!("CARGO_BIN_EXE_facebridge"))
        .args(["doctor", "--wait=0"])
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--wait"));
}

/// The port check: a data port held exclusively by another program (bound without
/// SO_REUSEADDR: multicast frames cannot be received there) is a conflict, and the verdict
/// says so; the same port once released is free.
#[test]
fn a_data_port_held_exclusively_is_a_conflict() {
    let holder = UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = holder.local_addr().unwrap().port();
    let prefix = format!("data port {port}: ");
    let r = diagnose(&config(free_port(), port));
    let line = r
        .lines
        .iter()
        .find(|l| l.starts_with(&prefix))
        .unwrap_or_else(|| panic!("no port line in {:#?}", r.lines));
    assert!(line.contains("CONFLICT"), "{line}");
    assert!(!r.ok);
    drop(holder);
    let r = diagnose(&config(free_port(), port));
    let line = r.lines.iter().find(|l| l.starts_with(&prefix)).unwrap();
    assert_eq!(line, &format!("{prefix}free"), "{:#?}", r.lines);
}
