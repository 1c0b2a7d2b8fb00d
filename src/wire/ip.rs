//! Link-layer, IPv4 and UDP header views for reading packet captures (sans-IO).
//!
//! Captures of Motive traffic come from tcpdump or Wireshark on whatever interface the capture was
//! taken on, so the first header differs: Ethernet (optionally 802.1Q/802.1ad tagged), Linux
//! "cooked" SLL and SLL2 (`tcpdump -i any`), raw IP, and BSD/macOS loopback (`NULL`/`LOOP`). Each
//! view here takes a borrowed byte slice, checks every length against the bytes left before
//! reading, and returns a sub-slice of the input: nothing allocates and no input can panic.
//!
//! IPv4 fragment reassembly needs state and memory, so it lives in the I/O layer
//! (`crate::io::reassembly`); this module only exposes the fragment fields (RFC 791 §3.1).

use std::net::Ipv4Addr;

/// Link-layer header types (libpcap `LINKTYPE_*` numbers) that carry IP in Motive captures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkType {
    /// `LINKTYPE_NULL` (0): BSD loopback, a 4-byte address family in the *capturing host's* byte order.
    Null,
    /// `LINKTYPE_ETHERNET` (1).
    Ethernet,
    /// `LINKTYPE_RAW` (101) or `LINKTYPE_IPV4` (228): the packet starts with the IP header.
    RawIp,
    /// `LINKTYPE_LOOP` (108): OpenBSD loopback, address family in network byte order.
    Loop,
    /// `LINKTYPE_LINUX_SLL` (113): Linux cooked capture v1, 16-byte header.
    LinuxSll,
    /// `LINKTYPE_LINUX_SLL2` (276): Linux cooked capture v2, 20-byte header.
    LinuxSll2,
}

impl LinkType {
    /// Maps a libpcap link-type number; `None` for link types that cannot carry Motive's UDP.
    pub fn from_linktype(value: u32) -> Option<LinkType> {
        match value {
            0 => Some(LinkType::Null),
            1 => Some(LinkType::Ethernet),
            101 | 228 => Some(LinkType::RawIp),
            108 => Some(LinkType::Loop),
            113 => Some(LinkType::LinuxSll),
            276 => Some(LinkType::LinuxSll2),
            _ => None,
        }
    }
}

/// What a link-layer frame carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkPayload<'a> {
    /// An IPv4 packet (header onwards).
    Ipv4(&'a [u8]),
    /// Anything else (ARP, IPv6, LLDP…): the EtherType or address family, for statistics.
    Other(u32),
}

/// Why a header could not be read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HeaderError {
    /// The link-layer header needs `needed` bytes but the frame has `available`.
    LinkTruncated { needed: usize, available: usize },
    /// The IPv4 header is shorter than its fixed 20 bytes or than its IHL says.
    Ipv4Truncated { needed: usize, available: usize },
    /// The IP version nibble is not 4.
    Ipv4BadVersion(u8),
    /// IHL below 5 words.
    Ipv4BadHeaderLength(u8),
    /// Total length smaller than the header itself.
    Ipv4BadTotalLength { total: u16, header: usize },
    /// The packet was cut short by the capture's snap length (total length > captured bytes).
    Ipv4Snapped { total: u16, captured: usize },
    /// The UDP header needs 8 bytes.
    UdpTruncated { available: usize },
    /// The UDP length field is below 8 or above the bytes present.
    UdpBadLength { length: u16, available: usize },
}

impl std::fmt::Display for HeaderError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            HeaderError::LinkTruncated { needed, available } => write!(
                f,
                "link-layer header truncated: need {needed} bytes, frame has {available}"
            ),
            HeaderError::Ipv4Truncated { needed, available } => write!(
                f,
                "IPv4 header truncated: need {needed} bytes, have {available}"
            ),
            HeaderError::Ipv4BadVersion(v) => write!(f, "IP version {v} where 4 was expected"),
            HeaderError::Ipv4BadHeaderLength(ihl) => {
                write!(f, "IPv4 header length {ihl} words (minimum 5)")
            }
            HeaderError::Ipv4BadTotalLength { total, header } => write!(
                f,
                "IPv4 total length {total} is smaller than its {header}-byte header"
            ),
            HeaderError::Ipv4Snapped { total, captured } => write!(
                f,
                "IPv4 packet of {total} bytes was captured with only {captured} bytes (snap length too small)"
            ),
            HeaderError::UdpTruncated { available } => {
                write!(f, "UDP header truncated: need 8 bytes, have {available}")
            }
            HeaderError::UdpBadLength { length, available } => write!(
                f,
                "UDP length field {length} is invalid for {available} bytes of datagram"
            ),
        }
    }
}

impl std::error::Error for HeaderError {}

const ETHERTYPE_IPV4: u16 = 0x0800;
const ETHERTYPE_VLAN: u16 = 0x8100;
const ETHERTYPE_QINQ: u16 = 0x88a8;
/// Address-family values for IPv4 in BSD loopback headers (AF_INET is 2 on every BSD and Linux).
const AF_INET: u32 = 2;

fn be16(b: &[u8], at: usize) -> u16 {
    u16::from_be_bytes([b[at], b[at + 1]])
}

fn need(frame: &[u8], needed: usize) -> Result<(), HeaderError> {
    if frame.len() < needed {
        Err(HeaderError::LinkTruncated {
            needed,
            available: frame.len(),
        })
    } else {
        Ok(())
    }
}

/// Strips the link-layer header of `frame` and says whether an IPv4 packet follows.
pub fn link_payload(link: LinkType, frame: &[u8]) -> Result<LinkPayload<'_>, HeaderError> {
    match link {
        LinkType::Ethernet => {
            need(frame, 14)?;
            let mut ethertype = be16(frame, 12);
            let mut at = 14;
            // Up to two VLAN tags (802.1Q inside 802.1ad); each adds 4 bytes before the real type.
            for _ in 0..2 {
                if ethertype == ETHERTYPE_VLAN || ethertype == ETHERTYPE_QINQ {
                    need(frame, at + 4)?;
                    ethertype = be16(frame, at + 2);
                    at += 4;
                }
            }
            Ok(by_ethertype(ethertype, &frame[at..]))
        }
        LinkType::LinuxSll => {
            need(frame, 16)?;
            Ok(by_ethertype(be16(frame, 14), &frame[16..]))
        }
        LinkType::LinuxSll2 => {
            need(frame, 20)?;
            Ok(by_ethertype(be16(frame, 0), &frame[20..]))
        }
        LinkType::Null => {
            need(frame, 4)?;
            let le = u32::from_le_bytes([frame[0], frame[1], frame[2], frame[3]]);
            let be = u32::from_be_bytes([frame[0], frame[1], frame[2], frame[3]]);
            // The family is in the byte order of the host that captured, which the file does not
            // record; AF_INET = 2 is unambiguous in either order.
            if le == AF_INET || be == AF_INET {
                Ok(LinkPayload::Ipv4(&frame[4..]))
            } else {
                Ok(LinkPayload::Other(le))
            }
        }
        LinkType::Loop => {
            need(frame, 4)?;
            let be = u32::from_be_bytes([frame[0], frame[1], frame[2], frame[3]]);
            if be == AF_INET {
                Ok(LinkPayload::Ipv4(&frame[4..]))
            } else {
                Ok(LinkPayload::Other(be))
            }
        }
        LinkType::RawIp => match frame.first() {
            Some(b) if b >> 4 == 4 => Ok(LinkPayload::Ipv4(frame)),
            Some(b) => Ok(LinkPayload::Other(u32::from(b >> 4))),
            None => Err(HeaderError::LinkTruncated {
                needed: 1,
                available: 0,
            }),
        },
    }
}

fn by_ethertype(ethertype: u16, rest: &[u8]) -> LinkPayload<'_> {
    if ethertype == ETHERTYPE_IPV4 {
        LinkPayload::Ipv4(rest)
    } else {
        LinkPayload::Other(u32::from(ethertype))
    }
}

/// IP protocol number of UDP.
pub const IPPROTO_UDP: u8 = 17;

/// A checked view of one IPv4 packet (RFC 791); all fields were validated by [`Ipv4Packet::parse`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ipv4Packet<'a> {
    pub src: Ipv4Addr,
    pub dst: Ipv4Addr,
    pub protocol: u8,
    /// Identification field: together with (src, dst, protocol) it names the datagram a fragment
    /// belongs to (RFC 791 §3.2).
    pub identification: u16,
    /// "More fragments" flag.
    pub more_fragments: bool,
    /// Fragment offset in **bytes** (the header field is in 8-byte units).
    pub fragment_offset: usize,
    pub ttl: u8,
    /// The IP payload, trimmed to the total-length field (Ethernet pads short frames).
    pub payload: &'a [u8],
}

impl<'a> Ipv4Packet<'a> {
    /// Validates the header of `bytes` and returns the view. The header checksum is not verified:
    /// captures taken on the sending host see checksums left blank for offloading NICs.
    pub fn parse(bytes: &'a [u8]) -> Result<Ipv4Packet<'a>, HeaderError> {
        if bytes.len() < 20 {
            return Err(HeaderError::Ipv4Truncated {
                needed: 20,
                available: bytes.len(),
            });
        }
        let version = bytes[0] >> 4;
        if version != 4 {
            return Err(HeaderError::Ipv4BadVersion(version));
        }
        let ihl = bytes[0] & 0x0f;
        if ihl < 5 {
            return Err(HeaderError::Ipv4BadHeaderLength(ihl));
        }
        let header = usize::from(ihl) * 4;
        if bytes.len() < header {
            return Err(HeaderError::Ipv4Truncated {
                needed: header,
                available: bytes.len(),
            });
        }
        let total = be16(bytes, 2);
        if usize::from(total) < header {
            return Err(HeaderError::Ipv4BadTotalLength { total, header });
        }
        if usize::from(total) > bytes.len() {
            return Err(HeaderError::Ipv4Snapped {
                total,
                captured: bytes.len(),
            });
        }
        let flags_frag = be16(bytes, 6);
        Ok(Ipv4Packet {
            src: Ipv4Addr::new(bytes[12], bytes[13], bytes[14], bytes[15]),
            dst: Ipv4Addr::new(bytes[16], bytes[17], bytes[18], bytes[19]),
            protocol: bytes[9],
            identification: be16(bytes, 4),
            more_fragments: flags_frag & 0x2000 != 0,
            fragment_offset: usize::from(flags_frag & 0x1fff) * 8,
            ttl: bytes[8],
            payload: &bytes[header..usize::from(total)],
        })
    }

    /// True when this packet is one piece of a larger datagram.
    pub fn is_fragment(&self) -> bool {
        self.more_fragments || self.fragment_offset != 0
    }
}

/// A checked view of one UDP datagram (RFC 768).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UdpDatagram<'a> {
    pub src_port: u16,
    pub dst_port: u16,
    /// The payload, trimmed to the UDP length field.
    pub payload: &'a [u8],
}

impl<'a> UdpDatagram<'a> {
    /// Validates the UDP header of a complete (reassembled) IP payload.
    pub fn parse(bytes: &'a [u8]) -> Result<UdpDatagram<'a>, HeaderError> {
        if bytes.len() < 8 {
            return Err(HeaderError::UdpTruncated {
                available: bytes.len(),
            });
        }
        let length = be16(bytes, 4);
        if length < 8 || usize::from(length) > bytes.len() {
            return Err(HeaderError::UdpBadLength {
                length,
                available: bytes.len(),
            });
        }
        Ok(UdpDatagram {
            src_port: be16(bytes, 0),
            dst_port: be16(bytes, 2),
            payload: &bytes[8..usize::from(length)],
        })
    }
}

/// Writes a 20-byte IPv4 header (no options) into `out[..20]` and returns 20; used by tests and
/// the capture writer to build frames. Returns `None` if `out` is shorter than 20 bytes.
#[allow(clippy::too_many_arguments)]
pub fn emit_ipv4_header(
    out: &mut [u8],
    src: Ipv4Addr,
    dst: Ipv4Addr,
    protocol: u8,
    identification: u16,
    more_fragments: bool,
    fragment_offset_bytes: usize,
    payload_len: usize,
) -> Option<usize> {
    let out = out.get_mut(..20)?;
    let total = u16::try_from(20 + payload_len).ok()?;
    let frag_units = u16::try_from(fragment_offset_bytes / 8)
        .ok()
        .filter(|u| *u <= 0x1fff)?;
    out[0] = 0x45;
    out[1] = 0;
    out[2..4].copy_from_slice(&total.to_be_bytes());
    out[4..6].copy_from_slice(&identification.to_be_bytes());
    let flags = frag_units | if more_fragments { 0x2000 } else { 0 };
    out[6..8].copy_from_slice(&flags.to_be_bytes());
    out[8] = 64;
    out[9] = protocol;
    out[10..12].copy_from_slice(&[0, 0]);
    out[12..16].copy_from_slice(&src.octets());
    out[16..20].copy_from_slice(&dst.octets());
    let mut sum: u32 = 0;
    for pair in out.chunks_exact(2) {
        sum += u32::from(u16::from_be_bytes([pair[0], pair[1]]));
    }
    while sum > 0xffff {
        sum = (sum & 0xffff) + (sum >> 16);
    }
    let checksum = !(sum as u16);
    out[10..12].copy_from_slice(&checksum.to_be_bytes());
    Some(20)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An Ethernet frame from the real Motive session (pcapng #10 header bytes): IPv4/UDP
    /// 192.168.0.106:1511 → 239.255.42.99:1511, payload shortened to 4 bytes here.
    fn frame() -> Vec<u8> {
        let mut f = vec![
            0x01, 0x00, 0x5e, 0x7f, 0x2a, 0x63, 0x00, 0x11, 0x22, 0x33, 0x44, 0x55, 0x08, 0x00,
        ];
        let mut ip = [0u8; 20];
        emit_ipv4_header(
            &mut ip,
            Ipv4Addr::new(192, 168, 0, 106),
            Ipv4Addr::new(239, 255, 42, 99),
            IPPROTO_UDP,
            0x1234,
            false,
            0,
            12,
        )
        .unwrap();
        f.extend_from_slice(&ip);
        f.extend_from_slice(&[0x05, 0xe7, 0x05, 0xe7, 0x00, 0x0c, 0x00, 0x00]);
        f.extend_from_slice(&[7, 0, 0, 0]);
        f
    }

    #[test]
    fn ethernet_ipv4_udp() {
        let f = frame();
        let LinkPayload::Ipv4(ip) = link_payload(LinkType::Ethernet, &f).unwrap() else {
            panic!("not IPv4")
        };
        let ip = Ipv4Packet::parse(ip).unwrap();
        assert_eq!(ip.src, Ipv4Addr::new(192, 168, 0, 106));
        assert_eq!(ip.dst, Ipv4Addr::new(239, 255, 42, 99));
        assert!(!ip.is_fragment());
        let udp = UdpDatagram::parse(ip.payload).unwrap();
        assert_eq!((udp.src_port, udp.dst_port), (1511, 1511));
        assert_eq!(udp.payload, &[7, 0, 0, 0]);
    }

    #[test]
    fn vlan_tag_and_padding() {
        let f = frame();
        let mut tagged = f[..12].to_vec();
        tagged.extend_from_slice(&[0x81, 0x00, 0x00, 0x05]);
        tagged.extend_from_slice(&f[12..]);
        tagged.extend_from_slice(&[0; 6]); // Ethernet minimum-size padding after the IP packet
        let LinkPayload::Ipv4(ip) = link_payload(LinkType::Ethernet, &tagged).unwrap() else {
            panic!("not IPv4")
        };
        let ip = Ipv4Packet::parse(ip).unwrap();
        assert_eq!(ip.payload.len(), 12, "padding trimmed by total length");
    }

    #[test]
    fn other_link_types() {
        let f = frame();
        let ip = &f[14..];
        let mut sll = vec![0u8; 14];
        sll.extend_from_slice(&[0x08, 0x00]);
        sll.extend_from_slice(ip);
        let mut sll2 = vec![0x08, 0x00];
        sll2.extend_from_slice(&[0u8; 18]);
        sll2.extend_from_slice(ip);
        let mut null_le = vec![2, 0, 0, 0];
        null_le.extend_from_slice(ip);
        let mut lo = vec![0, 0, 0, 2];
        lo.extend_from_slice(ip);
        for (link, bytes) in [
            (LinkType::LinuxSll, &sll),
            (LinkType::LinuxSll2, &sll2),
            (LinkType::Null, &null_le),
            (LinkType::Null, &lo),
            (LinkType::Loop, &lo),
        ] {
            assert_eq!(
                link_payload(link, bytes).unwrap(),
                LinkPayload::Ipv4(ip),
                "{link:?}"
            );
        }
        assert_eq!(
            link_payload(LinkType::RawIp, ip).unwrap(),
            LinkPayload::Ipv4(ip)
        );
        assert_eq!(
            link_payload(LinkType::RawIp, &[0x60, 0, 0, 0]).unwrap(),
            LinkPayload::Other(6)
        );
        let mut arp = f[..12].to_vec();
        arp.extend_from_slice(&[0x08, 0x06, 0, 0]);
        assert_eq!(
            link_payload(LinkType::Ethernet, &arp).unwrap(),
            LinkPayload::Other(0x0806)
        );
    }

    #[test]
    fn every_truncation_is_an_error_not_a_panic() {
        let f = frame();
        for cut in 0..f.len() {
            let r = link_payload(LinkType::Ethernet, &f[..cut]).and_then(|p| match p {
                LinkPayload::Ipv4(ip) => {
                    Ipv4Packet::parse(ip).and_then(|ip| UdpDatagram::parse(ip.payload).map(|_| ()))
                }
                LinkPayload::Other(_) => Ok(()),
            });
            assert!(r.is_err(), "cut at {cut} accepted");
        }
    }

    #[test]
    fn fragment_fields() {
        let mut ip = [0u8; 28];
        emit_ipv4_header(
            &mut ip,
            Ipv4Addr::LOCALHOST,
            Ipv4Addr::LOCALHOST,
            IPPROTO_UDP,
            7,
            true,
            1480,
            8,
        )
        .unwrap();
        let p = Ipv4Packet::parse(&ip).unwrap();
        assert!(p.more_fragments && p.is_fragment());
        assert_eq!(p.fragment_offset, 1480);
        assert_eq!(p.identification, 7);
    }

    #[test]
    fn bad_headers() {
        let f = frame();
        let mut ip = f[14..].to_vec();
        ip[0] = 0x65;
        assert_eq!(Ipv4Packet::parse(&ip), Err(HeaderError::Ipv4BadVersion(6)));
        ip[0] = 0x44;
        assert_eq!(
            Ipv4Packet::parse(&ip),
            Err(HeaderError::Ipv4BadHeaderLength(4))
        );
        ip[0] = 0x45;
        ip[2..4].copy_from_slice(&10u16.to_be_bytes());
        assert!(matches!(
            Ipv4Packet::parse(&ip),
            Err(HeaderError::Ipv4BadTotalLength { .. })
        ));
        ip[2..4].copy_from_slice(&100u16.to_be_bytes());
        assert!(matches!(
            Ipv4Packet::parse(&ip),
            Err(HeaderError::Ipv4Snapped { .. })
        ));
        assert!(matches!(
            UdpDatagram::parse(&[0, 1, 0, 2, 0, 4, 0, 0]),
            Err(HeaderError::UdpBadLength { length: 4, .. })
        ));
    }
}
