//! `sSender` / `sSender_Server` (protocol §3.1): the payload of `NAT_CONNECT` (0),
//! `NAT_SERVERINFO` (1) and `NAT_DISCOVERY` (14).

use super::cursor::{Name, Reader, Writer};
use super::error::{Error, Section};
use super::header::{self, MessageId, HEADER_LEN};
use super::Version;

/// Size of the fixed `char szName[256]` field.
pub const NAME_FIELD_LEN: usize = 256;
/// Size of `sSender`: name + app version + NatNet version.
pub const SENDER_LEN: usize = NAME_FIELD_LEN + 8;
/// Size of `sSender_Server` (servers with NatNet ≥ 3.0): `sSender` + clock, port, multicast.
pub const SERVER_INFO_EXT_LEN: usize = SENDER_LEN + 15;
/// Size of the 4.x connect payload recommended by protocol §3.2 (PacketClient 4.x).
pub const CONNECT_V4_LEN: usize = SENDER_LEN + 5 + 4;

/// Borrowed `sSender`. `szName` is NUL-terminated **inside** 256 bytes and Motive does not clear
/// the bytes after the NUL (pitfall 2), so [`SenderView::name`] stops at the first NUL while
/// [`SenderView::name_field`] keeps all 256 bytes for byte-exact work.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SenderView<'a> {
    name_field: &'a [u8],
    name_len: usize,
    /// Sending application's version (major, minor, build, revision).
    pub app_version: [u8; 4],
    /// Sender's NatNet (bitstream) version.
    pub natnet_version: [u8; 4],
}

impl<'a> SenderView<'a> {
    pub(crate) fn read(r: &mut Reader<'a>) -> Result<Self, Error> {
        r.section(Section::Sender);
        let at = r.at();
        let name_field = r.bytes(NAME_FIELD_LEN)?;
        let name_len = name_field
            .iter()
            .position(|&b| b == 0)
            .ok_or(Error::Unterminated {
                section: Section::Sender,
                at,
            })?;
        Ok(SenderView {
            name_field,
            name_len,
            app_version: r.array()?,
            natnet_version: r.array()?,
        })
    }

    /// The name up to (excluding) the first NUL.
    pub fn name(&self) -> &'a [u8] {
        self.name_field.get(..self.name_len).unwrap_or(&[])
    }
    /// All 256 bytes of the name field, garbage after the NUL included.
    pub fn name_field(&self) -> &'a [u8] {
        self.name_field
    }
    /// The NatNet version as a bitstream [`Version`].
    pub fn bitstream_version(&self) -> Version {
        Version::from_bytes(self.natnet_version)
    }
    /// Owned copy (the garbage after the name is dropped: it carries no information).
    pub fn to_repr(&self) -> Sender {
        Sender {
            name: Name::from(self.name()),
            app_version: self.app_version,
            natnet_version: self.natnet_version,
        }
    }
}

/// Owned `sSender`. Emitted with the name zero-padded to 256 bytes.
#[derive(Debug, Clone, PartialEq, Eq, Default, serde::Serialize)]
pub struct Sender {
    /// Application name (at most 255 bytes, no NUL).
    pub name: Name,
    /// Application version (major, minor, build, revision).
    pub app_version: [u8; 4],
    /// NatNet version (major, minor, build, revision).
    pub natnet_version: [u8; 4],
}

impl Sender {
    /// A sender named `name` with both versions equal to `version`, as NatNetLib fills it.
    pub fn new(name: &str, version: [u8; 4]) -> Self {
        Sender {
            name: Name::from(name),
            app_version: version,
            natnet_version: version,
        }
    }

    pub(crate) fn write(&self, w: &mut Writer<'_>) -> Result<(), Error> {
        let name = self.name.as_bytes();
        if name.len() >= NAME_FIELD_LEN {
            return Err(Error::TooLong {
                section: Section::Sender,
                len: name.len(),
            });
        }
        w.cstr(Section::Sender, name)?;
        w.zeros(NAME_FIELD_LEN - 1 - name.len())?;
        w.bytes(&self.app_version)?;
        w.bytes(&self.natnet_version)
    }
}

/// The 15-byte `sSender_Server` extension sent by NatNet ≥ 3.0 servers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct ServerExt {
    /// Ticks per second of the server's high-resolution clock: divide frame and echo tick
    /// timestamps by it (pitfall 13).
    pub high_res_clock_frequency: u64,
    /// Data port the server streams frames from/to.
    pub data_port: u16,
    /// True if frames are multicast (`IsMulticast` is a C++ `bool`; any non-zero byte is true).
    pub is_multicast: bool,
    /// Multicast group, a.b.c.d in wire order.
    pub multicast_group: [u8; 4],
}

/// Borrowed `NAT_SERVERINFO` payload.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServerInfoView<'a> {
    /// The `sSender` part.
    pub sender: SenderView<'a>,
    /// The NatNet ≥ 3.0 extension, present iff the payload is 279 bytes.
    pub ext: Option<ServerExt>,
}

impl<'a> ServerInfoView<'a> {
    /// Parses a whole `NAT_SERVERINFO` datagram (header included).
    pub fn parse(datagram: &'a [u8]) -> Result<Self, Error> {
        Self::parse_payload(header::expect(datagram, MessageId::ServerInfo)?)
    }

    /// Parses the payload. The extension is keyed on the payload length (264 vs 279), which in
    /// every capture agrees with the server's NatNet version (pitfall 3: not the client's).
    pub fn parse_payload(payload: &'a [u8]) -> Result<Self, Error> {
        let mut r = Reader::new(payload, HEADER_LEN, Section::Sender);
        let sender = SenderView::read(&mut r)?;
        let ext = match payload.len() {
            SENDER_LEN => None,
            SERVER_INFO_EXT_LEN => Some(ServerExt {
                high_res_clock_frequency: r.u64()?,
                data_port: r.u16()?,
                is_multicast: r.u8()? != 0,
                multicast_group: r.array()?,
            }),
            actual => {
                return Err(Error::BadLength {
                    section: Section::Sender,
                    expected: if actual < SERVER_INFO_EXT_LEN {
                        SENDER_LEN
                    } else {
                        SERVER_INFO_EXT_LEN
                    },
                    actual,
                })
            }
        };
        r.finish()?;
        Ok(ServerInfoView { sender, ext })
    }

    /// The server's bitstream version: decode frames and model definitions with it (§3.3).
    pub fn bitstream_version(&self) -> Version {
        self.sender.bitstream_version()
    }

    /// Owned copy.
    pub fn to_repr(&self) -> ServerInfo {
        ServerInfo {
            sender: self.sender.to_repr(),
            ext: self.ext,
        }
    }
}

/// Owned `NAT_SERVERINFO`.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct ServerInfo {
    /// Application name and versions.
    pub sender: Sender,
    /// NatNet ≥ 3.0 extension.
    pub ext: Option<ServerExt>,
}

impl ServerInfo {
    /// Parses a whole datagram.
    pub fn parse(datagram: &[u8]) -> Result<Self, Error> {
        Ok(ServerInfoView::parse(datagram)?.to_repr())
    }
    /// The server's bitstream version.
    pub fn bitstream_version(&self) -> Version {
        Version::from_bytes(self.sender.natnet_version)
    }
    pub(crate) fn write_payload(&self, w: &mut Writer<'_>) -> Result<(), Error> {
        self.sender.write(w)?;
        if let Some(e) = &self.ext {
            w.u64(e.high_res_clock_frequency)?;
            w.u16(e.data_port)?;
            w.u8(u8::from(e.is_multicast))?;
            w.bytes(&e.multicast_group)?;
        }
        Ok(())
    }
    /// Bytes [`ServerInfo::emit`] writes.
    pub fn buffer_len(&self) -> usize {
        header::message_len(|w| self.write_payload(w))
    }
    /// Writes the whole datagram into `buf`, returns its length.
    pub fn emit(&self, buf: &mut [u8]) -> Result<usize, Error> {
        header::emit_message(buf, MessageId::ServerInfo, |w| self.write_payload(w))
    }
}

/// `sConnectionOptions` of NatNet 4.x connects (packed, NT-4.3 l.215).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct ConnectOptions {
    /// Unicast data subscription: only send subscribed data.
    pub subscribed_data_only: bool,
    /// Requested bitstream version; all zero = "server's current/newest" (PC-4.3).
    pub bitstream_version: [u8; 4],
}

/// Borrowed `NAT_CONNECT` / `NAT_DISCOVERY` payload; every client generation's shape (§3.2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ConnectView<'a> {
    /// PacketClient 2.x/3.x: no payload.
    Empty,
    /// NatNetLib 2.10/3.0 (and discovery): a 264-byte `sSender`.
    Sender(SenderView<'a>),
    /// 4.x: `sSender` + options + `tail` (4 zero bytes from PacketClient 4.x, 2 from the 4.3
    /// Python sample).
    WithOptions {
        sender: SenderView<'a>,
        options: ConnectOptions,
        tail: &'a [u8],
    },
    /// Anything else (e.g. natnet-go's `"Ping\0"`), kept raw.
    Other(&'a [u8]),
}

impl<'a> ConnectView<'a> {
    /// Parses a whole `NAT_CONNECT` datagram.
    pub fn parse(datagram: &'a [u8]) -> Result<Self, Error> {
        Self::parse_payload(header::expect(datagram, MessageId::Connect)?)
    }
    /// Parses a whole `NAT_DISCOVERY` datagram.
    pub fn parse_discovery(datagram: &'a [u8]) -> Result<Self, Error> {
        Self::parse_payload(header::expect(datagram, MessageId::Discovery)?)
    }
    /// Parses the payload; never fails for short payloads (they are [`ConnectView::Other`]),
    /// only for a `sSender`-sized one whose name has no NUL.
    pub fn parse_payload(payload: &'a [u8]) -> Result<Self, Error> {
        if payload.is_empty() {
            return Ok(ConnectView::Empty);
        }
        if payload.len() < SENDER_LEN {
            return Ok(ConnectView::Other(payload));
        }
        let mut r = Reader::new(payload, HEADER_LEN, Section::Sender);
        let sender = SenderView::read(&mut r)?;
        if payload.len() == SENDER_LEN {
            return Ok(ConnectView::Sender(sender));
        }
        if payload.len() < SENDER_LEN + 5 {
            return Ok(ConnectView::Other(payload));
        }
        let options = ConnectOptions {
            subscribed_data_only: r.u8()? != 0,
            bitstream_version: r.array()?,
        };
        let tail = r.bytes(r.remaining())?;
        Ok(ConnectView::WithOptions {
            sender,
            options,
            tail,
        })
    }
    /// Owned copy.
    pub fn to_repr(&self) -> Connect {
        match *self {
            ConnectView::Empty => Connect::Empty,
            ConnectView::Sender(s) => Connect::Sender(s.to_repr()),
            ConnectView::WithOptions {
                sender,
                options,
                tail,
            } => Connect::WithOptions {
                sender: sender.to_repr(),
                options,
                tail: tail.to_vec(),
            },
            ConnectView::Other(b) => Connect::Other(b.to_vec()),
        }
    }
}

/// Owned `NAT_CONNECT` / `NAT_DISCOVERY` payload, with the encoders a client needs.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub enum Connect {
    /// No payload.
    Empty,
    /// 264-byte `sSender`.
    Sender(Sender),
    /// 4.x: `sSender` + options + tail bytes.
    WithOptions {
        sender: Sender,
        options: ConnectOptions,
        tail: Vec<u8>,
    },
    /// Raw payload of another shape.
    Other(Vec<u8>),
}

impl Connect {
    /// The 264-byte form NatNetLib 2.10/3.0 sends: `sSender{"NatNetLib", v, v}` (CAP
    /// `…-connect-from-client.bin`; the discovery payload is identical).
    pub fn natnetlib(version: [u8; 4]) -> Self {
        Connect::Sender(Sender::new("NatNetLib", version))
    }

    /// The 273-byte 4.x-compatible form recommended by protocol §3.2 (PacketClient 4.x): a
    /// `sSender` named "NatNetLib", the options, and 4 zero bytes. Older servers ignore the
    /// extra bytes; `requested = None` asks for the server's newest bitstream.
    pub fn v4(requested: Option<Version>, subscribed_data_only: bool) -> Self {
        let bitstream_version = match requested {
            Some(v) => [v.major, v.minor, 0, 0],
            None => [0; 4],
        };
        Connect::WithOptions {
            sender: Sender::new("NatNetLib", [0; 4]),
            options: ConnectOptions {
                subscribed_data_only,
                bitstream_version,
            },
            tail: vec![0; 4],
        }
    }

    /// Parses a whole `NAT_CONNECT` datagram.
    pub fn parse(datagram: &[u8]) -> Result<Self, Error> {
        Ok(ConnectView::parse(datagram)?.to_repr())
    }

    pub(crate) fn write_payload(&self, w: &mut Writer<'_>) -> Result<(), Error> {
        match self {
            Connect::Empty => Ok(()),
            Connect::Sender(s) => s.write(w),
            Connect::WithOptions {
                sender,
                options,
                tail,
            } => {
                sender.write(w)?;
                w.u8(u8::from(options.subscribed_data_only))?;
                w.bytes(&options.bitstream_version)?;
                w.bytes(tail)
            }
            Connect::Other(b) => w.bytes(b),
        }
    }
    /// Bytes [`Connect::emit`] writes.
    pub fn buffer_len(&self) -> usize {
        header::message_len(|w| self.write_payload(w))
    }
    /// Writes a `NAT_CONNECT` datagram.
    pub fn emit(&self, buf: &mut [u8]) -> Result<usize, Error> {
        header::emit_message(buf, MessageId::Connect, |w| self.write_payload(w))
    }
    /// Writes a `NAT_DISCOVERY` datagram (3.0+: same payload, id 14).
    pub fn emit_discovery(&self, buf: &mut [u8]) -> Result<usize, Error> {
        header::emit_message(buf, MessageId::Discovery, |w| self.write_payload(w))
    }
}
