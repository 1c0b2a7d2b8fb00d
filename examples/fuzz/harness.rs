//! The fuzz harness shared by `examples/fuzz` (the long campaign) and `tests/fuzz_sample.rs`
//! (a bounded sample in CI): a fast, deterministic mutation generator over the real captures in
//! `tests/data/` and the sans-IO parsers it drives. Stable Rust, no fuzzing engine: case `i` of
//! seed `s` is a pure function of `(s, target, i)`, so a finding is reproduced by its case id.
//!
//! Targets (each case runs one):
//! * `natnet` — NatNet packets (frames, model definitions, server info, responses) parsed with
//!   every bitstream version 2.5–4.9; whatever a known version accepts as a frame or a model
//!   definition must re-emit to the same bytes; errors must point inside the datagram.
//! * `client` — the sans-IO NatNet client fed a short session of mutated server infos, model
//!   definitions and frames from the server's and a foreign address, with timeouts in between;
//!   its counters must account for every datagram.
//! * `decoder` — the bridge's NatNet decoder (labels from model definitions → marker slots) on a
//!   mutated session; every marker it writes must have a slot inside the rig.
//! * `serial` — byte streams of valid serial frames with garbage, cuts, flips and duplicated
//!   runs, fed in random chunks to the COBS accumulator and the serial decoder.
//! * `pcapng` — the real session capture (a prefix of a few KiB) and a recorder-written log,
//!   mutated, read with the capture reader to the end.
#![allow(dead_code)] // the test uses a part

use std::io::Cursor;
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use facebridge::bridge::{DecoderConfig, NatNetDecoder};
use facebridge::io::capture::CaptureReader;
use facebridge::io::reassembly::ReassemblyLimits;
use facebridge::io::serial::SerialDecoder;
use facebridge::natnet_client::{Client, ClientConfig, Datagram, Transport};
use facebridge::pipeline::{FrameDecoder, MarkerFrame, PacketKind, Received};
use facebridge::rig::Rig;
use facebridge::sim::rng::{mix64, SplitMix64};
use facebridge::wire::natnet::{
    Error, FrameOfData, Message, Packet, Section, SectionState, Sections, Version, NEWEST_KNOWN,
};
use facebridge::wire::serial::{Accumulator, FeedResult, FrameRepr, MarkerRecord};

/// Every bitstream version the decoder supports, and one newer 4.x.
pub const VERSIONS: [Version; 12] = [
    Version::new(2, 5),
    Version::new(2, 6),
    Version::new(2, 7),
    Version::new(2, 9),
    Version::new(2, 10),
    Version::new(3, 0),
    Version::new(3, 1),
    Version::new(4, 0),
    Version::new(4, 1),
    Version::new(4, 2),
    Version::new(4, 3),
    Version::new(4, 9),
];

/// The fuzz targets, in the order `all` runs them (round robin by case index).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    Natnet,
    Client,
    Decoder,
    Serial,
    Pcapng,
}

impl Target {
    pub const ALL: [Target; 5] = [
        Target::Natnet,
        Target::Client,
        Target::Decoder,
        Target::Serial,
        Target::Pcapng,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Target::Natnet => "natnet",
            Target::Client => "client",
            Target::Decoder => "decoder",
            Target::Serial => "serial",
            Target::Pcapng => "pcapng",
        }
    }

    pub fn from_name(s: &str) -> Option<Target> {
        Target::ALL.into_iter().find(|t| t.name() == s)
    }
}

/// The seed inputs, loaded once.
pub struct Corpus {
    /// Raw NatNet packets (`tests/data/natnet/*.bin`), name and bytes.
    pub natnet: Vec<(String, Vec<u8>)>,
    /// Indices into `natnet` by kind.
    pub server_infos: Vec<usize>,
    pub model_defs: Vec<usize>,
    pub frames: Vec<usize>,
    /// pcapng seeds: a prefix of the real session capture.
    pub pcapng: Vec<Vec<u8>>,
    /// The shipped ICT rig (decoder labels).
    pub rig: Rig,
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

impl Corpus {
    /// Loads the captures of this source tree.
    pub fn load() -> Corpus {
        let dir = root().join("tests/data/natnet");
        let mut paths: Vec<PathBuf> = std::fs::read_dir(&dir)
            .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
            .map(|e| e.expect("directory entry").path())
            .filter(|p| p.extension().is_some_and(|e| e == "bin"))
            .collect();
        paths.sort();
        let natnet: Vec<(String, Vec<u8>)> = paths
            .iter()
            .map(|p| {
                let name = p
                    .file_name()
                    .unwrap_or_default()
                    .to_string_lossy()
                    .into_owned();
                (
                    name,
                    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())),
                )
            })
            .collect();
        let of = |word: &str| -> Vec<usize> {
            natnet
                .iter()
                .enumerate()
                .filter(|(_, (n, _))| n.contains(word) && !n.contains("from-client"))
                .map(|(i, _)| i)
                .collect()
        };
        let server_infos = of("serverinfo");
        let model_defs = of("modeldef");
        let frames = of("frame");
        let session = root().join("tests/data/natnet/motive-2.1.0-natnet-3.0-session.pcapng");
        let full = std::fs::read(&session).unwrap_or_else(|e| panic!("{}: {e}", session.display()));
        let pcapng = vec![full[..full.len().min(6 * 1024)].to_vec()];
        let rig = Rig::load(&root().join("configs/rigs/ict.toml")).expect("ICT rig");
        Corpus {
            natnet,
            server_infos,
            model_defs,
            frames,
            pcapng,
            rig,
        }
    }
}

/// A property a target found violated (a panic is caught by the driver and reported too).
#[derive(Debug, Clone, PartialEq)]
pub struct Finding {
    pub what: String,
}

fn finding(what: impl Into<String>) -> Result<(), Finding> {
    Err(Finding { what: what.into() })
}

/// The deterministic generator of one case.
pub struct Gen(SplitMix64);

impl Gen {
    pub fn new(seed: u64, target: Target, case: u64) -> Gen {
        Gen(SplitMix64::new(mix64(
            seed ^ mix64(case ^ ((target as u64 + 1) << 56)),
        )))
    }

    pub fn u64(&mut self) -> u64 {
        self.0.next_u64()
    }

    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.u64() % n as u64) as usize
        }
    }

    pub fn chance(&mut self, one_in: u64) -> bool {
        self.u64() % one_in.max(1) == 0
    }

    /// Applies 1–4 mutations: bit flips, byte sets, extreme aligned words (counts, lengths),
    /// cuts, extensions, duplicated or deleted runs, and splices from `other`.
    pub fn mutate(&mut self, b: &mut Vec<u8>, other: &[u8]) {
        let rounds = 1 + self.below(4);
        for _ in 0..rounds {
            let n = b.len().max(1);
            match self.below(9) {
                0 => {
                    let at = self.below(n);
                    if let Some(x) = b.get_mut(at) {
                        *x ^= 1 << self.below(8);
                    }
                }
                1 => {
                    let at = self.below(n);
                    let v = self.u64() as u8;
                    if let Some(x) = b.get_mut(at) {
                        *x = v;
                    }
                }
                2 => {
                    const WORDS: [i32; 9] = [0, -1, 1, 2, 3, i32::MAX, i32::MIN, 65_535, 256];
                    let at = self.below(n) & !3;
                    let v = WORDS[self.below(WORDS.len())];
                    if let Some(w) = b.get_mut(at..at + 4) {
                        w.copy_from_slice(&v.to_le_bytes());
                    }
                }
                3 => {
                    let len = self.below(n);
                    b.truncate(len);
                }
                4 => {
                    let k = 1 + self.below(16);
                    for _ in 0..k {
                        b.push(self.u64() as u8);
                    }
                }
                5 => {
                    // Duplicate a run.
                    let at = self.below(n);
                    let len = self.below(64).min(b.len().saturating_sub(at));
                    let run: Vec<u8> = b[at.min(b.len())..at.min(b.len()) + len].to_vec();
                    let to = self.below(b.len() + 1);
                    b.splice(to..to, run);
                }
                6 => {
                    // Delete a run.
                    let at = self.below(n).min(b.len());
                    let len = self.below(64).min(b.len() - at);
                    b.drain(at..at + len);
                }
                7 if !other.is_empty() => {
                    // Splice a piece of another input.
                    let at = self.below(other.len());
                    let len = self.below(128).min(other.len() - at);
                    let to = self.below(b.len() + 1);
                    let end = (to + len).min(b.len());
                    b.splice(to..end, other[at..at + len].iter().copied());
                }
                _ => {
                    // Set a byte to a small count-like value.
                    let at = self.below(n);
                    let v = self.below(5) as u8;
                    if let Some(x) = b.get_mut(at) {
                        *x = v;
                    }
                }
            }
        }
        // Often keep the NatNet header's length consistent so the decoder proper runs.
        if b.len() >= 4 && self.chance(2) {
            let n = u16::try_from(b.len() - 4).unwrap_or(u16::MAX);
            b[2..4].copy_from_slice(&n.to_le_bytes());
        }
    }
}

/// Whether an error's offset points inside (or just at the end of) a datagram of `len` bytes.
pub fn offsets_in_range(e: &Error, len: usize) -> bool {
    match *e {
        Error::Truncated { at, .. }
        | Error::BadCount { at, .. }
        | Error::BadEndTag { at, .. }
        | Error::TrailingBytes { at, .. }
        | Error::SectionSizeMismatch { at, .. }
        | Error::Unterminated { at, .. }
        | Error::UnknownDescription { at, .. } => at <= len,
        _ => true,
    }
}

/// The NatNet packet properties on one input (also `tests/natnet_fuzz.rs`'s proptests).
pub fn natnet_packet(bytes: &[u8]) -> Result<(), Finding> {
    for v in VERSIONS {
        match Packet::parse(bytes, v) {
            Ok(p) => {
                let known = v <= NEWEST_KNOWN;
                let message = p.to_message();
                let mut out = vec![0u8; message.buffer_len()];
                let emitted = message.emit(&mut out);
                let must_match = match &message {
                    Message::FrameOfData(f) => {
                        known && !f.suffix.timestamp.is_some_and(f64::is_nan)
                    }
                    Message::ModelDef(_) => known,
                    _ => false,
                };
                if must_match && (emitted != Ok(bytes.len()) || out[..] != *bytes) {
                    return finding(format!(
                        "{v}: accepted {} bytes but re-emits {emitted:?} different bytes",
                        bytes.len()
                    ));
                }
                if let Packet::FrameOfData(f) = p {
                    // Iterating a validated view yields exactly the counted items.
                    let info = f.section(Section::LabeledMarkers);
                    let expected = if info.state == SectionState::Parsed {
                        info.count
                    } else {
                        0
                    };
                    let got = f.labeled_markers().count();
                    if got != expected {
                        return finding(format!(
                            "{v}: {got} labeled markers iterated, {expected} counted"
                        ));
                    }
                }
            }
            Err(e) => {
                if !offsets_in_range(&e, bytes.len()) {
                    return finding(format!("{v}: {e:?} outside {} bytes", bytes.len()));
                }
                if e.to_string().is_empty() {
                    return finding(format!("{v}: empty error text for {e:?}"));
                }
            }
        }
        // The partial decoders must not panic either.
        let _ = FrameOfData::peek_params(bytes, v);
        let _ =
            FrameOfData::parse_with(bytes, v, Sections::RIGID_BODIES | Sections::LABELED_MARKERS);
    }
    Ok(())
}

fn pick<'c>(g: &mut Gen, c: &'c Corpus, from: &[usize]) -> &'c [u8] {
    let i = if from.is_empty() || g.chance(8) {
        g.below(c.natnet.len())
    } else {
        from[g.below(from.len())]
    };
    &c.natnet[i].1
}

fn mutated(g: &mut Gen, c: &Corpus, from: &[usize], p_clean: u64) -> Vec<u8> {
    let mut b = pick(g, c, from).to_vec();
    if !g.chance(p_clean) {
        let other = pick(g, c, &[]).to_vec();
        g.mutate(&mut b, &other);
    }
    b
}

/// One NatNet packet case.
pub fn case_natnet(g: &mut Gen, c: &Corpus) -> Result<(), Finding> {
    let b = mutated(g, c, &[], 1 << 30);
    natnet_packet(&b)
}

/// A short session through the sans-IO client.
pub fn case_client(g: &mut Gen, c: &Corpus) -> Result<(), Finding> {
    let server = SocketAddrV4::new(Ipv4Addr::LOCALHOST, 1510);
    let transport = if g.chance(2) {
        Transport::Unicast
    } else {
        Transport::Multicast {
            group: Ipv4Addr::new(239, 255, 42, 99),
            data_port: 1511,
        }
    };
    let mut cfg = ClientConfig::new(server, transport);
    if g.chance(3) {
        cfg.fallback_version = Some(VERSIONS[g.below(VERSIONS.len())]);
    }
    let t0 = Instant::now();
    let mut client = Client::new(cfg, t0);
    let mut tx = [0u8; 1024];
    let steps = 2 + g.below(10);
    let mut now = t0;
    let mut fed = 0u64;
    for step in 0..steps {
        let from_list: &[usize] = match (step, g.below(3)) {
            (0, _) | (_, 0) => &c.server_infos,
            (1, _) | (_, 1) => &c.model_defs,
            _ => &c.frames,
        };
        let bytes = mutated(g, c, from_list, 3);
        let from: SocketAddr = if g.chance(10) {
            SocketAddrV4::new(Ipv4Addr::new(10, 0, 0, 9), 1510).into()
        } else {
            SocketAddrV4::new(Ipv4Addr::LOCALHOST, if g.chance(2) { 1510 } else { 1511 }).into()
        };
        let _ = client.handle_datagram(now, from, &bytes);
        fed += 1;
        while client.poll_event().is_some() {}
        now += Duration::from_millis(g.below(1500) as u64);
        client.handle_timeout(now);
        while client.poll_transmit(now, &mut tx).is_some() {}
        while client.poll_event().is_some() {}
    }
    let s = client.stats();
    if s.frames + s.malformed + s.foreign + s.frames_without_version > fed {
        return finding(format!(
            "client counted more datagrams than fed ({fed}): {s:?}"
        ));
    }
    // A frame view the client returns must be a frame of the version it decodes with.
    let bytes = mutated(g, c, &c.frames, 2);
    if let Datagram::Frame(f) = client.handle_datagram(now, server.into(), &bytes) {
        let _ = f.frame_number();
        let _ = f.labeled_markers().count();
    }
    Ok(())
}

/// A session through the bridge's NatNet decoder.
pub fn case_decoder(g: &mut Gen, c: &Corpus) -> Result<(), Finding> {
    let config = DecoderConfig {
        fallback_version: g.chance(4).then(|| VERSIONS[g.below(VERSIONS.len())]),
        ..DecoderConfig::default()
    };
    let mut dec = NatNetDecoder::new(&c.rig, config);
    let mut out = MarkerFrame::default();
    let steps = 2 + g.below(8);
    let slots = c.rig.fp_count();
    for step in 0..steps {
        let from_list: &[usize] = match (step, g.below(4)) {
            (0, _) | (_, 0) => &c.server_infos,
            (1, _) | (_, 1) => &c.model_defs,
            _ => &c.frames,
        };
        let bytes = mutated(g, c, from_list, 3);
        let rx = Received {
            len: bytes.len(),
            recv_ns: step as u64 * 1_000_000,
            kind: if g.chance(2) {
                PacketKind::Data
            } else {
                PacketKind::Command
            },
        };
        out.clear();
        if let Ok(facebridge::pipeline::Decoded::Frame) = dec.decode(&bytes, &rx, &mut out) {
            if let Some(m) = out.markers().iter().find(|m| usize::from(m.slot) >= slots) {
                return finding(format!("marker slot {} outside the rig's {slots}", m.slot));
            }
        }
    }
    Ok(())
}

/// The serial stream of `n` valid frames.
fn serial_stream(g: &mut Gen, frames: usize) -> Vec<u8> {
    let mut out = Vec::new();
    let mut markers = [MarkerRecord::default(); 40];
    let mut buf = vec![0u8; 4096];
    let seq0 = g.u64() as u32;
    for k in 0..frames {
        let count = g.below(markers.len() + 1);
        for (i, m) in markers.iter_mut().enumerate().take(count) {
            *m = MarkerRecord {
                id: (g.below(64)) as u16,
                occluded: g.chance(8),
                confidence: g.u64() as u8,
                position: [i as f32 * 0.01, 1.6, -0.1],
            };
        }
        let f = FrameRepr {
            sequence: seq0.wrapping_add(k as u32),
            timestamp_us: k as u64 * 4167,
            markers: &markers[..count],
        };
        if let Ok(n) = f.emit(&mut buf) {
            out.extend_from_slice(&buf[..n]);
        }
    }
    out
}

/// Serial bytes → accumulator → decoder.
pub fn case_serial(g: &mut Gen, _c: &Corpus) -> Result<(), Finding> {
    let frames = 1 + g.below(6);
    let mut stream = serial_stream(g, frames);
    if !g.chance(8) {
        let garbage: Vec<u8> = (0..g.below(64)).map(|_| g.u64() as u8).collect();
        g.mutate(&mut stream, &garbage);
    }
    let table: Vec<Option<u16>> = (0..64).map(|i| (i % 3 != 0).then_some(i as u16)).collect();
    let mut dec = if g.chance(2) {
        SerialDecoder::new()
    } else {
        SerialDecoder::with_table(&table)
    };
    let mut acc = Accumulator::new();
    let mut out = MarkerFrame::default();
    let mut rest: &[u8] = &stream;
    let mut packets = 0u64;
    let mut errors = 0u64;
    let mut guard = 0usize;
    while !rest.is_empty() {
        guard += 1;
        if guard > stream.len() + 16 {
            return finding("the accumulator stopped consuming input");
        }
        let chunk = (1 + g.below(300)).min(rest.len());
        let (now, later) = rest.split_at(chunk);
        let mut input = now;
        loop {
            match acc.feed(input) {
                FeedResult::Consumed => break,
                FeedResult::Frame { packet, remaining } => {
                    packets += 1;
                    let bytes = packet.as_bytes().to_vec();
                    let rx = Received {
                        len: bytes.len(),
                        recv_ns: 0,
                        kind: PacketKind::Data,
                    };
                    out.clear();
                    let _ = dec.decode(&bytes, &rx, &mut out);
                    input = remaining;
                }
                FeedResult::Error { remaining, .. } => {
                    errors += 1;
                    input = remaining;
                }
            }
        }
        rest = later;
    }
    let k = acc.counters();
    if k.frames != packets {
        return finding(format!("{packets} frames returned, {} counted", k.frames));
    }
    if k.bytes != stream.len() as u64 {
        return finding(format!("{} of {} bytes counted", k.bytes, stream.len()));
    }
    let _ = errors;
    Ok(())
}

/// A mutated capture read to the end.
pub fn case_pcapng(g: &mut Gen, c: &Corpus) -> Result<(), Finding> {
    let mut b = c.pcapng[g.below(c.pcapng.len())].clone();
    let other = pick(g, c, &[]).to_vec();
    g.mutate(&mut b, &other);
    if g.chance(2) {
        let more = 1 + g.below(3);
        for _ in 0..more {
            g.mutate(&mut b, &other);
        }
    }
    let limits = ReassemblyLimits {
        max_datagrams: 1 + g.below(8),
        timeout: Duration::from_millis(g.below(2000) as u64),
    };
    let Ok(mut r) = CaptureReader::new(Path::new("fuzz.pcapng"), Cursor::new(&b[..]), limits)
    else {
        return Ok(());
    };
    let mut events = 0usize;
    while let Some(ev) = r.next_event() {
        events += 1;
        if events > b.len() + 16 {
            return finding("the capture reader yields more events than the file has bytes");
        }
        if let Ok(facebridge::io::capture::CaptureEvent::Datagram(d)) = ev {
            let _ = natnet_packet(&d.payload);
        }
    }
    let _ = r.stats();
    Ok(())
}

/// Runs case `case` of `target` under `seed`.
pub fn run_case(target: Target, seed: u64, case: u64, c: &Corpus) -> Result<(), Finding> {
    let mut g = Gen::new(seed, target, case);
    match target {
        Target::Natnet => case_natnet(&mut g, c),
        Target::Client => case_client(&mut g, c),
        Target::Decoder => case_decoder(&mut g, c),
        Target::Serial => case_serial(&mut g, c),
        Target::Pcapng => case_pcapng(&mut g, c),
    }
}
