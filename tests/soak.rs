//! The CI version of the soak (`facebridge soak`, docs/bridge.md): 30 s at 360 Hz in mesh mode
//! under issue #13's network faults with a server restart every 10 s, on loopback. Memory must
//! stay flat, frames in flight bounded, every packet in one outcome bucket, and frames must
//! reach the renderer after every restart. The 10-minute run is the documented command.

use std::time::Duration;

use facebridge::cli::soak::{soak, SoakConfig};

#[test]
fn thirty_seconds_under_faults_and_restarts() {
    let config = SoakConfig {
        duration: Duration::from_secs(30),
        rate_hz: 360.0,
        restart_every: Some(Duration::from_secs(10)),
        faults: true,
        rss_slack_bytes: 8 << 20,
        seed: 3,
    };
    let report = soak(&config, &|_| {}).unwrap();
    let text = report.to_text();
    assert!(report.failures.is_empty(), "{text}");
    assert!(report.faults.restarts >= 2, "{text}");
    assert!(report.disconnects >= 2, "{text}");
    assert!(report.stats.emitted > 1000, "{text}");
    assert!(report.samples.len() >= 25, "{text}");
    assert!(text.contains("verdict: PASS"), "{text}");
}
