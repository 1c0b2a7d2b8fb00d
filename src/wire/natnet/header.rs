//! The 4-byte message header (protocol §2) and the message ids.

use super::cursor::{Reader, Writer};
use super::error::{Error, Section};

/// Length of the header: `u16 iMessage`, `u16 nDataBytes`.
pub const HEADER_LEN: usize = 4;

/// Message ids (protocol §2; 3.0+ names, 2.x names in the docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[repr(u16)]
pub enum MessageId {
    /// 0: `NAT_CONNECT` (2.x: `NAT_PING`), client → server.
    Connect = 0,
    /// 1: `NAT_SERVERINFO` (2.x: `NAT_PINGRESPONSE`), server → client (also on the 2.x data stream).
    ServerInfo = 1,
    /// 2: `NAT_REQUEST`, a NUL-terminated command string.
    Request = 2,
    /// 3: `NAT_RESPONSE`, a 4-byte value or a string.
    Response = 3,
    /// 4: `NAT_REQUEST_MODELDEF`, empty.
    RequestModelDef = 4,
    /// 5: `NAT_MODELDEF`.
    ModelDef = 5,
    /// 6: `NAT_REQUEST_FRAMEOFDATA`, empty.
    RequestFrameOfData = 6,
    /// 7: `NAT_FRAMEOFDATA`.
    FrameOfData = 7,
    /// 8: `NAT_MESSAGESTRING`, a NUL-terminated string.
    MessageString = 8,
    /// 9: `NAT_DISCONNECT` (NatNet 2.8+), empty.
    Disconnect = 9,
    /// 10: `NAT_KEEPALIVE` (NatNet 2.10+), empty.
    KeepAlive = 10,
    /// 11: `NAT_DISCONNECTBYTIMEOUT` (NatNet 2.10+), undocumented, treated as empty.
    DisconnectByTimeout = 11,
    /// 12: `NAT_ECHOREQUEST` (3.0+), u64 client timestamp.
    EchoRequest = 12,
    /// 13: `NAT_ECHORESPONSE` (3.0+), echoed u64 + u64 server ticks.
    EchoResponse = 13,
    /// 14: `NAT_DISCOVERY` (3.0+), same payload as a connect.
    Discovery = 14,
    /// 100 (0x64, not 0x100 — pitfall 9): `NAT_UNRECOGNIZED_REQUEST`, opaque payload.
    UnrecognizedRequest = 100,
}

impl MessageId {
    /// Maps a raw id; unknown ids are a typed error (the caller counts and drops them).
    pub fn from_u16(id: u16) -> Result<Self, Error> {
        use MessageId::*;
        Ok(match id {
            0 => Connect,
            1 => ServerInfo,
            2 => Request,
            3 => Response,
            4 => RequestModelDef,
            5 => ModelDef,
            6 => RequestFrameOfData,
            7 => FrameOfData,
            8 => MessageString,
            9 => Disconnect,
            10 => KeepAlive,
            11 => DisconnectByTimeout,
            12 => EchoRequest,
            13 => EchoResponse,
            14 => Discovery,
            100 => UnrecognizedRequest,
            other => return Err(Error::UnknownMessage(other)),
        })
    }

    /// The raw id.
    pub fn as_u16(self) -> u16 {
        self as u16
    }
}

/// A parsed message header.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Header {
    /// Raw message id (may be unknown; see [`MessageId::from_u16`]).
    pub id: u16,
    /// `nDataBytes`: payload length, excluding the header.
    pub len: u16,
}

impl Header {
    /// Parses the header and returns it with the payload. The datagram must be exactly
    /// `4 + nDataBytes` long (protocol §2: true of every capture; anything else is malformed).
    pub fn parse(datagram: &[u8]) -> Result<(Header, &[u8]), Error> {
        let mut r = Reader::new(datagram, 0, Section::Header);
        let id = r.u16()?;
        let len = r.u16()?;
        let expected = HEADER_LEN + usize::from(len);
        if datagram.len() != expected {
            return Err(Error::BadLength {
                section: Section::Header,
                expected,
                actual: datagram.len(),
            });
        }
        Ok((Header { id, len }, r.bytes(usize::from(len))?))
    }

    /// Reads only the id (e.g. to route a datagram before choosing a parser).
    pub fn peek_id(datagram: &[u8]) -> Option<u16> {
        Some(u16::from_le_bytes([*datagram.first()?, *datagram.get(1)?]))
    }

    /// Writes the header into the first 4 bytes of `buf`.
    pub fn emit(&self, buf: &mut [u8]) -> Result<usize, Error> {
        let mut w = Writer::new(buf);
        w.u16(self.id)?;
        w.u16(self.len)?;
        Ok(HEADER_LEN)
    }
}

/// Checks the header of `datagram`, that its id is `id`, and returns the payload.
pub(crate) fn expect(datagram: &[u8], id: MessageId) -> Result<&[u8], Error> {
    let (h, payload) = Header::parse(datagram)?;
    if h.id != id.as_u16() {
        return Err(Error::UnexpectedMessage {
            expected: id.as_u16(),
            found: h.id,
        });
    }
    Ok(payload)
}

/// Writes one complete message (header + body) into `w`; the header length is patched in
/// after the body, and a body longer than NatNet's u16 length is an error.
pub(crate) fn write_message(
    w: &mut Writer<'_>,
    id: MessageId,
    body: impl FnOnce(&mut Writer<'_>) -> Result<(), Error>,
) -> Result<usize, Error> {
    let start = w.pos();
    w.u16(id.as_u16())?;
    w.u16(0)?;
    body(w)?;
    let len = w.pos() - start - HEADER_LEN;
    let n = u16::try_from(len).map_err(|_| Error::TooLong {
        section: Section::Payload,
        len,
    })?;
    w.patch(start + 2, &n.to_le_bytes())?;
    Ok(w.pos() - start)
}

/// `emit` for a message body: checks the buffer size first (so a short buffer is reported with
/// the full size needed), then writes.
pub(crate) fn emit_message(
    buf: &mut [u8],
    id: MessageId,
    body: impl Fn(&mut Writer<'_>) -> Result<(), Error>,
) -> Result<usize, Error> {
    let need = message_len(&body);
    if buf.len() < need {
        return Err(Error::BufferTooSmall {
            need,
            have: buf.len(),
        });
    }
    write_message(&mut Writer::new(buf), id, body)
}

/// `buffer_len` for a message body: the same code as `emit`, in counting mode.
pub(crate) fn message_len(body: impl Fn(&mut Writer<'_>) -> Result<(), Error>) -> usize {
    let mut w = Writer::counter();
    // Counting mode does not validate, so it cannot fail; `emit` reports any problem.
    let _ = body(&mut w);
    HEADER_LEN + w.pos()
}
