//! The per-packet paths of packet logs allocate nothing: `Recorder::record` (and the
//! `Recording` wrapper) copy into pooled buffers, and `Replay::next_packet` copies out of the
//! preloaded log. A counting global allocator counts allocations on the test thread only.

mod common;

use std::sync::Arc;
use std::time::Duration;

use facebridge::io::record::{
    LogChannel, LogConfig, LogWriter, NatNetInterface, Recorder, Recording,
};
use facebridge::io::replay::{LoadOptions, Replay, ReplayClock, ReplayLog, ReplayOptions, Speed};
use facebridge::pipeline::{PacketKind, PacketSource, Received, SourceError};

use common::alloc;

/// Yields the same 1 KiB data packet forever.
struct Endless(u64);

impl PacketSource for Endless {
    fn next_packet(&mut self, buf: &mut [u8]) -> Result<Received, SourceError> {
        self.0 += 1;
        buf[..1024].fill(self.0 as u8);
        Ok(Received {
            len: 1024,
            recv_ns: self.0 * 4_166_667,
            kind: PacketKind::Data,
        })
    }
}

#[test]
fn recording_a_packet_does_not_allocate() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.pcapng");
    let mut config = LogConfig::natnet(NatNetInterface::loopback("natnet test"));
    config.pool = 64;
    config.max_packet = 2048;
    let recorder = Recorder::start(&path, &config).unwrap();
    let counters = recorder.counters();
    let mut rec = Recording::new(Endless(0), recorder, LogChannel::NatNet);
    let mut buf = vec![0u8; 65536];
    let ((), allocs) = alloc::on_this_thread(|| {
        for _ in 0..2000 {
            let rx = rec.next_packet(&mut buf).unwrap();
            assert_eq!(rx.len, 1024);
            if rx.recv_ns % 50 == 0 {
                std::thread::sleep(Duration::from_micros(100));
            }
        }
    });
    assert_eq!(
        allocs, 0,
        "{allocs} allocations while recording 2000 packets"
    );
    drop(rec);
    let s = counters.stats();
    assert_eq!(s.recorded + s.dropped, 2000);
    assert_eq!(s.written, s.recorded);
}

#[test]
fn replaying_a_packet_does_not_allocate() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("b.pcapng");
    let mut w = LogWriter::create(
        &path,
        &LogConfig::natnet(NatNetInterface::loopback("natnet test")),
    )
    .unwrap();
    for i in 0..100u32 {
        let kind = if i == 0 {
            PacketKind::Command
        } else {
            PacketKind::Data
        };
        w.write_packet(
            LogChannel::NatNet,
            kind,
            Duration::from_millis(u64::from(i)),
            &[i as u8; 700],
            None,
        )
        .unwrap();
    }
    w.into_inner().unwrap();
    let log = Arc::new(ReplayLog::load(&path, LoadOptions::default()).unwrap());
    for (speed, clock) in [
        (Speed::Max, ReplayClock::Log),
        (Speed::Max, ReplayClock::Live),
        (Speed::Realtime(100.0), ReplayClock::Live),
    ] {
        let mut r = Replay::new(
            log.clone(),
            ReplayOptions {
                speed,
                clock,
                looped: true,
                ..ReplayOptions::default()
            },
        );
        let mut buf = vec![0u8; 65536];
        let (n, allocs) = alloc::on_this_thread(|| {
            let mut n = 0;
            while n < 300 {
                if r.next_packet(&mut buf).is_ok() {
                    n += 1;
                }
            }
            n
        });
        assert_eq!(n, 300);
        assert_eq!(allocs, 0, "{speed:?} {clock:?}: {allocs} allocations");
    }
}
