//! Reading NatNet datagrams out of packet captures (pcap and pcapng, as tcpdump and Wireshark
//! write them) and raw packet files (`.bin`, one UDP payload per file).
//!
//! [`CaptureReader`] streams the file through a growing buffer (captures can be larger than
//! memory), strips the link layer ([`crate::wire::ip`]), reassembles IPv4 fragments
//! ([`super::reassembly`]) and yields one [`CaptureEvent`] per UDP datagram, per datagram that
//! could not be reassembled and per malformed IP packet. Non-IPv4 and non-UDP packets are skipped
//! and counted in [`CaptureStats`]. When the file is truncated or damaged the reader yields
//! everything before the damage and then one [`CaptureError::Damaged`] saying at which byte and
//! after which packet it stopped.
//!
//! This is set-up / replay code: each datagram's payload is an owned `Vec<u8>`.

use std::borrow::Cow;
use std::collections::VecDeque;
use std::fs::File;
use std::io::{self, Read};
use std::net::SocketAddrV4;
use std::path::{Path, PathBuf};
use std::time::Duration;

use pcap_file::pcap::PcapParser;
use pcap_file::pcapng::blocks::interface_description::InterfaceDescriptionOption;
use pcap_file::pcapng::{Block, PcapNgParser};
use pcap_file::PcapError;

use super::reassembly::{FragmentKey, FragmentOutcome, Incomplete, Reassembler, ReassemblyLimits};
use crate::wire::ip::{
    link_payload, HeaderError, Ipv4Packet, LinkPayload, LinkType, UdpDatagram, IPPROTO_UDP,
};

/// One UDP datagram from a capture.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CapturedDatagram {
    /// Index of the capture packet that completed this datagram (0-based, counting every packet
    /// record in the file, as Wireshark numbers minus one).
    pub index: usize,
    /// Capture timestamp (since the Unix epoch) of that packet.
    pub timestamp: Duration,
    pub src: SocketAddrV4,
    pub dst: SocketAddrV4,
    /// Number of IPv4 fragments it was reassembled from (1 = not fragmented).
    pub fragments: usize,
    /// Overlapping fragments disagreed about some bytes (first received won).
    pub overlap_conflict: bool,
    /// The UDP payload: one NatNet packet.
    pub payload: Vec<u8>,
}

/// An IP packet that could not be read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MalformedPacket {
    pub index: usize,
    pub timestamp: Duration,
    pub error: HeaderError,
}

/// A packet record on a link type the caller asked to receive as is
/// ([`CaptureReader::pass_link_types`]): facebridge logs store serial marker frames under
/// `LINKTYPE_USER0` (147) on their own pcapng interface.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LinkFrame {
    /// Index of the packet record (as in [`CapturedDatagram::index`]).
    pub index: usize,
    /// Capture timestamp (since the Unix epoch).
    pub timestamp: Duration,
    /// pcapng interface id (0 in pcap files).
    pub interface: u32,
    /// The interface's link type.
    pub link_type: u32,
    /// The record's bytes.
    pub data: Vec<u8>,
}

/// A pcapng interface as its Interface Description Block declares it (`if_name`,
/// `if_description`): how a replay tells a facebridge log's NatNet interface from its serial
/// one and names them in messages.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InterfaceInfo {
    /// Interface id (the order of the IDBs in the section).
    pub id: u32,
    /// Link type (228 raw IPv4, 147 `LINKTYPE_USER0`, 1 Ethernet, …).
    pub link_type: u32,
    /// `if_name`, if present.
    pub name: Option<String>,
    /// `if_description`, if present.
    pub description: Option<String>,
}

impl std::fmt::Display for InterfaceInfo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "interface {}", self.id)?;
        if let Some(n) = &self.name {
            write!(f, " `{n}`")?;
        }
        write!(f, " (link type {}", self.link_type)?;
        if let Some(d) = &self.description {
            write!(f, ", {d}")?;
        }
        f.write_str(")")
    }
}

/// What the reader yields.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CaptureEvent {
    Datagram(CapturedDatagram),
    /// Fragments of a datagram that could not be put together.
    Incomplete(Incomplete),
    Malformed(MalformedPacket),
    /// A record on a passed-through link type (only when asked for).
    Link(LinkFrame),
}

/// Counts of everything the reader saw, including what it skipped.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CaptureStats {
    /// Packet records in the file.
    pub packets: usize,
    /// Skipped: not IPv4 (ARP, IPv6, …).
    pub non_ipv4: usize,
    /// Skipped: IPv4 but not UDP.
    pub non_udp: usize,
    /// IPv4 fragments fed to reassembly.
    pub fragments: usize,
    /// UDP datagrams yielded.
    pub datagrams: usize,
    /// Datagrams reported incomplete.
    pub incomplete: usize,
    /// Packets reported malformed.
    pub malformed: usize,
}

/// The kind of file, by its magic number.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FileFormat {
    Pcap,
    PcapNg,
    /// Anything else is taken as one raw NatNet datagram.
    Raw,
}

/// Failures reading a capture. Everything before a `Damaged` error has been yielded.
#[derive(Debug)]
pub enum CaptureError {
    Io {
        path: PathBuf,
        source: io::Error,
    },
    /// The file is a capture but its (first) link type cannot carry IPv4.
    UnsupportedLinkType {
        path: PathBuf,
        link_type: u32,
    },
    /// The file stops being readable at `offset`; `packets_read` records were read before.
    Damaged {
        path: PathBuf,
        offset: u64,
        packets_read: usize,
        reason: String,
    },
}

impl std::fmt::Display for CaptureError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CaptureError::Io { path, source } => write!(f, "{}: {source}", path.display()),
            CaptureError::UnsupportedLinkType { path, link_type } => write!(
                f,
                "{}: link type {link_type} is not supported (expected Ethernet, Linux SLL/SLL2, raw IP or loopback)",
                path.display()
            ),
            CaptureError::Damaged {
                path,
                offset,
                packets_read,
                reason,
            } => write!(
                f,
                "{}: capture damaged at byte {offset} after {packets_read} packets: {reason}",
                path.display()
            ),
        }
    }
}

impl std::error::Error for CaptureError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            CaptureError::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

/// Detects the format from the first four bytes.
pub fn detect_format(magic: &[u8]) -> FileFormat {
    match magic {
        [0xa1, 0xb2, 0xc3, 0xd4, ..]
        | [0xd4, 0xc3, 0xb2, 0xa1, ..]
        | [0xa1, 0xb2, 0x3c, 0x4d, ..]
        | [0x4d, 0x3c, 0xb2, 0xa1, ..] => FileFormat::Pcap,
        [0x0a, 0x0d, 0x0d, 0x0a, ..] => FileFormat::PcapNg,
        _ => FileFormat::Raw,
    }
}

/// Reads a raw packet file (`.bin`): the whole file is one NatNet datagram.
pub fn read_raw(path: &Path) -> Result<Vec<u8>, CaptureError> {
    std::fs::read(path).map_err(|source| CaptureError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Per-interface information a pcapng packet needs.
#[derive(Clone, Copy)]
struct Interface {
    link: Option<LinkType>,
    link_raw: u32,
    /// `if_tsresol`: timestamp ticks per second (pcapng default: microseconds).
    ticks_per_sec: u64,
    /// `if_tsoffset`: seconds to add to every timestamp.
    ts_offset_secs: u64,
}

fn interface(parser: &PcapNgParser, id: usize) -> Option<Interface> {
    let idb = parser.interfaces().get(id)?;
    let link_raw = u32::from(idb.linktype);
    let mut iface = Interface {
        link: LinkType::from_linktype(link_raw),
        link_raw,
        ticks_per_sec: 1_000_000,
        ts_offset_secs: 0,
    };
    for opt in &idb.options {
        match opt {
            // High bit clear: 10^-n seconds; set: 2^-n seconds (pcapng §4.2, if_tsresol).
            InterfaceDescriptionOption::IfTsResol(r) => {
                let n = u32::from(r & 0x7f);
                iface.ticks_per_sec = if r & 0x80 == 0 {
                    10u64.checked_pow(n).unwrap_or(1_000_000)
                } else {
                    1u64.checked_shl(n).unwrap_or(1_000_000)
                };
            }
            InterfaceDescriptionOption::IfTsOffset(o) => iface.ts_offset_secs = *o,
            _ => {}
        }
    }
    Some(iface)
}

fn ticks_to_duration(ticks: u64, iface: Interface) -> Duration {
    let tps = iface.ticks_per_sec.max(1);
    let nanos = (u128::from(ticks % tps) * 1_000_000_000 / u128::from(tps)) as u32;
    Duration::new((ticks / tps).saturating_add(iface.ts_offset_secs), nanos)
}

enum Parser {
    Pcap { parser: PcapParser, link: LinkType },
    PcapNg { parser: PcapNgParser },
}

/// One packet record, borrowed from the read buffer.
struct Record<'a> {
    link: Option<LinkType>,
    link_raw: u32,
    interface: u32,
    timestamp: Duration,
    data: Cow<'a, [u8]>,
}

const READ_CHUNK: usize = 64 * 1024;

/// A growing read buffer that remembers the file offset of its first byte.
struct Input<R: Read> {
    source: R,
    buf: Vec<u8>,
    /// Start of unparsed bytes in `buf`.
    pos: usize,
    /// File offset of `buf[0]`.
    base: u64,
    eof: bool,
}

impl<R: Read> Input<R> {
    fn offset(&self) -> u64 {
        self.base + self.pos as u64
    }

    /// Drops consumed bytes and reads at least one more chunk (or up to EOF).
    fn fill_more(&mut self) -> io::Result<()> {
        if self.pos > 0 {
            self.buf.drain(..self.pos);
            self.base += self.pos as u64;
            self.pos = 0;
        }
        let old = self.buf.len();
        // Grow by at least a chunk, doubling for big blocks so reading stays linear.
        self.buf.resize(old + READ_CHUNK.max(old), 0);
        let mut filled = old;
        let result = loop {
            if filled == self.buf.len() {
                break Ok(());
            }
            match self.source.read(&mut self.buf[filled..]) {
                Ok(0) => {
                    self.eof = true;
                    break Ok(());
                }
                Ok(n) => filled += n,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => break Err(e),
            }
        };
        self.buf.truncate(filled);
        result
    }
}

/// Link-layer → IPv4 → reassembly → UDP, accumulating events and counts.
struct Decoder {
    reassembler: Reassembler,
    pending: VecDeque<CaptureEvent>,
    stats: CaptureStats,
}

/// Streams events out of a pcap or pcapng file.
pub struct CaptureReader<R: Read> {
    path: PathBuf,
    input: Input<R>,
    parser: Parser,
    decoder: Decoder,
    format: FileFormat,
    finished: bool,
    pending_error: Option<CaptureError>,
    pass_link_types: Vec<u32>,
}

impl CaptureReader<File> {
    /// Opens a pcap or pcapng file with the default reassembly limits. A file that is neither is
    /// refused (use [`detect_format`] / [`read_raw`] for raw packet files).
    pub fn open(path: &Path) -> Result<Self, CaptureError> {
        let file = File::open(path).map_err(|source| CaptureError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        CaptureReader::new(path, file, ReassemblyLimits::default())
    }
}

impl<R: Read> CaptureReader<R> {
    /// Reads the file header from `source`; `path` is only used in messages.
    pub fn new(path: &Path, source: R, limits: ReassemblyLimits) -> Result<Self, CaptureError> {
        let io_err = |source| CaptureError::Io {
            path: path.to_path_buf(),
            source,
        };
        let damaged = |offset: u64, reason: String| CaptureError::Damaged {
            path: path.to_path_buf(),
            offset,
            packets_read: 0,
            reason,
        };
        let mut input = Input {
            source,
            buf: Vec::with_capacity(READ_CHUNK),
            pos: 0,
            base: 0,
            eof: false,
        };
        while input.buf.len() < 4 && !input.eof {
            input.fill_more().map_err(io_err)?;
        }
        let format = detect_format(&input.buf);
        let parser = loop {
            let avail = &input.buf[input.pos..];
            let parsed = match format {
                FileFormat::Pcap => PcapParser::new(avail).map(|(rem, p)| {
                    let link = u32::from(p.header().datalink);
                    (avail.len() - rem.len(), Ok((p, link)))
                }),
                FileFormat::PcapNg => {
                    PcapNgParser::new(avail).map(|(rem, p)| (avail.len() - rem.len(), Err(p)))
                }
                FileFormat::Raw => {
                    return Err(damaged(
                        0,
                        "not a pcap or pcapng file (unknown magic number)".to_string(),
                    ))
                }
            };
            match parsed {
                Ok((consumed, kind)) => {
                    input.pos += consumed;
                    break match kind {
                        Ok((parser, link_raw)) => match LinkType::from_linktype(link_raw) {
                            Some(link) => Parser::Pcap { parser, link },
                            None => {
                                return Err(CaptureError::UnsupportedLinkType {
                                    path: path.to_path_buf(),
                                    link_type: link_raw,
                                })
                            }
                        },
                        Err(parser) => Parser::PcapNg { parser },
                    };
                }
                Err(PcapError::IncompleteBuffer) if !input.eof => {
                    input.fill_more().map_err(io_err)?
                }
                Err(e) => return Err(damaged(input.offset(), format!("file header: {e}"))),
            }
        };
        Ok(CaptureReader {
            path: path.to_path_buf(),
            input,
            parser,
            decoder: Decoder {
                reassembler: Reassembler::new(limits),
                pending: VecDeque::new(),
                stats: CaptureStats::default(),
            },
            format,
            finished: false,
            pending_error: None,
            pass_link_types: Vec::new(),
        })
    }

    /// Yields records on these (pcapng interface) link types as [`CaptureEvent::Link`] instead
    /// of stopping with [`CaptureError::UnsupportedLinkType`].
    pub fn pass_link_types(mut self, link_types: &[u32]) -> Self {
        self.pass_link_types = link_types.to_vec();
        self
    }

    /// The pcapng interfaces declared so far (all of them once the file has been read to the
    /// end; IDBs may come later than the first packet). Empty for pcap files, which have one
    /// unnamed link type.
    pub fn interfaces(&self) -> Vec<InterfaceInfo> {
        let Parser::PcapNg { parser } = &self.parser else {
            return Vec::new();
        };
        parser
            .interfaces()
            .iter()
            .enumerate()
            .map(|(id, idb)| {
                let mut info = InterfaceInfo {
                    id: u32::try_from(id).unwrap_or(u32::MAX),
                    link_type: u32::from(idb.linktype),
                    name: None,
                    description: None,
                };
                for opt in &idb.options {
                    match opt {
                        InterfaceDescriptionOption::IfName(n) => info.name = Some(n.to_string()),
                        InterfaceDescriptionOption::IfDescription(d) => {
                            info.description = Some(d.to_string())
                        }
                        _ => {}
                    }
                }
                info
            })
            .collect()
    }

    /// What was counted so far.
    pub fn stats(&self) -> CaptureStats {
        self.decoder.stats
    }

    /// pcap or pcapng.
    pub fn format(&self) -> FileFormat {
        self.format
    }

    fn damaged(&self, reason: String) -> CaptureError {
        CaptureError::Damaged {
            path: self.path.clone(),
            offset: self.input.offset(),
            packets_read: self.decoder.stats.packets,
            reason,
        }
    }

    fn io_error(&self, source: io::Error) -> CaptureError {
        CaptureError::Io {
            path: self.path.clone(),
            source,
        }
    }

    /// Parses the next packet record; `Ok(false)` at a clean end of file.
    fn step(&mut self) -> Result<bool, CaptureError> {
        loop {
            if self.input.pos == self.input.buf.len() {
                if self.input.eof {
                    return Ok(false);
                }
                if let Err(e) = self.input.fill_more() {
                    return Err(self.io_error(e));
                }
                continue;
            }
            let avail = &self.input.buf[self.input.pos..];
            let result: Result<(usize, Option<Record<'_>>), PcapError> = match &mut self.parser {
                Parser::Pcap { parser, link } => parser.next_packet(avail).map(|(rem, p)| {
                    let record = Record {
                        link: Some(*link),
                        link_raw: 0,
                        interface: 0,
                        timestamp: p.timestamp,
                        data: p.data,
                    };
                    (avail.len() - rem.len(), Some(record))
                }),
                Parser::PcapNg { parser } => parser.next_block(avail).map(|(rem, block)| {
                    let consumed = avail.len() - rem.len();
                    let record = |id: usize, ticks: Option<u64>, data| {
                        let iface = interface(parser, id);
                        Record {
                            link: iface.and_then(|i| i.link),
                            link_raw: iface.map_or(u32::MAX, |i| i.link_raw),
                            interface: u32::try_from(id).unwrap_or(u32::MAX),
                            timestamp: match (iface, ticks) {
                                (Some(i), Some(t)) => ticks_to_duration(t, i),
                                _ => Duration::ZERO,
                            },
                            data,
                        }
                    };
                    let rec = match block {
                        // pcap-file stores the raw 64-bit tick count as "nanoseconds"; the real
                        // unit is the interface's if_tsresol.
                        Block::EnhancedPacket(b) => Some(record(
                            b.interface_id as usize,
                            Some(b.timestamp.as_nanos() as u64),
                            b.data,
                        )),
                        Block::SimplePacket(b) => Some(record(0, None, b.data)),
                        Block::Packet(b) => Some(record(
                            usize::from(b.interface_id),
                            Some(b.timestamp),
                            b.data,
                        )),
                        _ => None,
                    };
                    (consumed, rec)
                }),
            };
            match result {
                Ok((consumed, None)) => self.input.pos += consumed,
                Ok((consumed, Some(record))) => {
                    let index = self.decoder.stats.packets;
                    self.decoder.stats.packets += 1;
                    let Some(link) = record.link else {
                        let link_type = record.link_raw;
                        if self.pass_link_types.contains(&link_type) {
                            self.decoder
                                .pending
                                .push_back(CaptureEvent::Link(LinkFrame {
                                    index,
                                    timestamp: record.timestamp,
                                    interface: record.interface,
                                    link_type,
                                    data: record.data.into_owned(),
                                }));
                            self.input.pos += consumed;
                            return Ok(true);
                        }
                        self.input.pos += consumed;
                        return Err(CaptureError::UnsupportedLinkType {
                            path: self.path.clone(),
                            link_type,
                        });
                    };
                    self.decoder
                        .handle_frame(index, record.timestamp, link, &record.data);
                    self.input.pos += consumed;
                    return Ok(true);
                }
                Err(PcapError::IncompleteBuffer) if !self.input.eof => {
                    if let Err(e) = self.input.fill_more() {
                        return Err(self.io_error(e));
                    }
                }
                Err(PcapError::IncompleteBuffer) => {
                    let left = self.input.buf.len() - self.input.pos;
                    return Err(self.damaged(format!(
                        "the file ends in the middle of a record ({left} bytes left)"
                    )));
                }
                Err(e) => return Err(self.damaged(e.to_string())),
            }
        }
    }

    /// The next event; `None` after the end of the file. A `Damaged` or I/O error comes once,
    /// after every event before it.
    pub fn next_event(&mut self) -> Option<Result<CaptureEvent, CaptureError>> {
        loop {
            if let Some(ev) = self.decoder.pending.pop_front() {
                return Some(Ok(ev));
            }
            if self.finished {
                return self.pending_error.take().map(Err);
            }
            let stepped = self.step();
            if !matches!(stepped, Ok(true)) {
                self.finished = true;
                // Fragments still waiting can never complete now: report them.
                self.decoder.finish();
            }
            if let Err(e) = stepped {
                self.pending_error = Some(e);
            }
        }
    }
}

impl<R: Read> Iterator for CaptureReader<R> {
    type Item = Result<CaptureEvent, CaptureError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.next_event()
    }
}

impl Decoder {
    fn handle_frame(&mut self, index: usize, ts: Duration, link: LinkType, frame: &[u8]) {
        let ip = match link_payload(link, frame) {
            Ok(LinkPayload::Ipv4(ip)) => ip,
            Ok(LinkPayload::Other(_)) => {
                self.stats.non_ipv4 += 1;
                return;
            }
            Err(error) => return self.malformed(index, ts, error),
        };
        let ip = match Ipv4Packet::parse(ip) {
            Ok(ip) => ip,
            Err(error) => return self.malformed(index, ts, error),
        };
        if ip.protocol != IPPROTO_UDP {
            self.stats.non_udp += 1;
            return;
        }
        if !ip.is_fragment() {
            self.reassembler.expire(ts);
            self.collect_expired();
            self.udp(index, ts, &ip, ip.payload, 1, false);
            return;
        }
        self.stats.fragments += 1;
        let key = FragmentKey {
            src: ip.src,
            dst: ip.dst,
            protocol: ip.protocol,
            identification: ip.identification,
        };
        let outcome = self.reassembler.feed(
            ts,
            index,
            key,
            ip.fragment_offset,
            ip.more_fragments,
            ip.payload,
        );
        self.collect_expired();
        match outcome {
            FragmentOutcome::Pending => {}
            FragmentOutcome::Complete(r) => {
                self.udp(index, ts, &ip, &r.payload, r.fragments, r.overlap_conflict)
            }
            FragmentOutcome::Failed(inc) => self.incomplete(inc),
        }
    }

    fn incomplete(&mut self, inc: Incomplete) {
        self.stats.incomplete += 1;
        self.pending.push_back(CaptureEvent::Incomplete(inc));
    }

    fn collect_expired(&mut self) {
        for inc in self.reassembler.take_expired() {
            self.incomplete(inc);
        }
    }

    fn finish(&mut self) {
        for inc in self.reassembler.finish() {
            self.incomplete(inc);
        }
    }

    fn malformed(&mut self, index: usize, timestamp: Duration, error: HeaderError) {
        self.stats.malformed += 1;
        self.pending
            .push_back(CaptureEvent::Malformed(MalformedPacket {
                index,
                timestamp,
                error,
            }));
    }

    fn udp(
        &mut self,
        index: usize,
        timestamp: Duration,
        ip: &Ipv4Packet<'_>,
        ip_payload: &[u8],
        fragments: usize,
        overlap_conflict: bool,
    ) {
        match UdpDatagram::parse(ip_payload) {
            Ok(udp) => {
                self.stats.datagrams += 1;
                self.pending
                    .push_back(CaptureEvent::Datagram(CapturedDatagram {
                        index,
                        timestamp,
                        src: SocketAddrV4::new(ip.src, udp.src_port),
                        dst: SocketAddrV4::new(ip.dst, udp.dst_port),
                        fragments,
                        overlap_conflict,
                        payload: udp.payload.to_vec(),
                    }))
            }
            Err(error) => self.malformed(index, timestamp, error),
        }
    }
}
