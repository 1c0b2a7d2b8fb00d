//! Command-channel messages (protocol §3.4, §3.5): `NAT_REQUEST`, `NAT_RESPONSE`,
//! `NAT_MESSAGESTRING`, `NAT_UNRECOGNIZED_REQUEST`, echo request/response and the empty
//! messages (request model definition / frame, keep-alive, disconnect).

use super::cursor::{Name, Reader, Writer};
use super::error::{Error, Section};
use super::header::{self, MessageId, HEADER_LEN};

fn text_payload(payload: &[u8]) -> Result<&[u8], Error> {
    match payload.split_last() {
        Some((0, text)) => Ok(text),
        _ => Err(Error::Unterminated {
            section: Section::Text,
            at: HEADER_LEN,
        }),
    }
}

/// `NAT_REQUEST` (2): a NUL-terminated command, `nDataBytes = strlen + 1` (PC-4.3 `SendCommand`).
/// The command is kept as raw bytes: NatNetLib 3.0 also sends a binary `"service20,…"` request.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Request {
    /// The command, without the terminating NUL (e.g. `FrameRate`, `Bitstream,4.1`).
    pub command: Name,
}

impl Request {
    /// A request for `command` (e.g. `"FrameRate"`).
    pub fn new(command: &str) -> Self {
        Request {
            command: Name::from(command),
        }
    }
    /// Borrowed parse of a whole datagram: returns the command bytes without the NUL.
    pub fn parse_view(datagram: &[u8]) -> Result<&[u8], Error> {
        text_payload(header::expect(datagram, MessageId::Request)?)
    }
    /// Parses a whole datagram.
    pub fn parse(datagram: &[u8]) -> Result<Self, Error> {
        Ok(Request {
            command: Name::from(Self::parse_view(datagram)?),
        })
    }
    fn write_payload(&self, w: &mut Writer<'_>) -> Result<(), Error> {
        // Raw bytes + NUL: a binary command (service20) must survive a round trip.
        w.bytes(self.command.as_bytes())?;
        w.u8(0)
    }
    /// Bytes [`Request::emit`] writes.
    pub fn buffer_len(&self) -> usize {
        header::message_len(|w| self.write_payload(w))
    }
    /// Writes the datagram.
    pub fn emit(&self, buf: &mut [u8]) -> Result<usize, Error> {
        header::emit_message(buf, MessageId::Request, |w| self.write_payload(w))
    }
}

/// A 4-byte `NAT_RESPONSE` value. Its type depends on the command (`FrameRate` and
/// `UnitsToMillimeters` answer an `f32`, most others an `i32`), so the raw bytes are kept and
/// the caller chooses (pitfall 10).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ResponseValue(pub [u8; 4]);

impl ResponseValue {
    /// As a little-endian `i32` (return codes, `AnalogSamplesPerMocapFrame`, `CurrentMode`).
    pub fn as_i32(&self) -> i32 {
        i32::from_le_bytes(self.0)
    }
    /// As a little-endian `f32` (`FrameRate`, `UnitsToMillimeters`).
    pub fn as_f32(&self) -> f32 {
        f32::from_le_bytes(self.0)
    }
}

impl serde::Serialize for ResponseValue {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        let mut st = s.serialize_struct("ResponseValue", 3)?;
        st.serialize_field("raw", &self.0)?;
        st.serialize_field("i32", &self.as_i32())?;
        st.serialize_field("f32", &self.as_f32())?;
        st.end()
    }
}

/// Borrowed `NAT_RESPONSE` (3) payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ResponseView<'a> {
    /// `nDataBytes == 4`: a value (PC-4.3 `CommandListenThread`).
    Value(ResponseValue),
    /// A NUL-terminated string (e.g. `Bitstream,4.1`), without the NUL.
    Text(&'a [u8]),
    /// Neither (e.g. the 9-byte answer to NatNetLib's `service20` request): kept raw.
    Opaque(&'a [u8]),
}

impl<'a> ResponseView<'a> {
    /// Parses a whole datagram.
    pub fn parse(datagram: &'a [u8]) -> Result<Self, Error> {
        Ok(Self::parse_payload(header::expect(
            datagram,
            MessageId::Response,
        )?))
    }
    /// Classifies a payload; cannot fail.
    pub fn parse_payload(payload: &'a [u8]) -> Self {
        if let Ok(v) = <[u8; 4]>::try_from(payload) {
            return ResponseView::Value(ResponseValue(v));
        }
        match payload.split_last() {
            Some((0, text)) if !text.contains(&0) => ResponseView::Text(text),
            _ => ResponseView::Opaque(payload),
        }
    }
    /// Owned copy.
    pub fn to_repr(&self) -> Response {
        match *self {
            ResponseView::Value(v) => Response::Value(v),
            ResponseView::Text(t) => Response::Text(Name::from(t)),
            ResponseView::Opaque(b) => Response::Opaque(b.to_vec()),
        }
    }
}

/// Owned `NAT_RESPONSE`.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub enum Response {
    /// A 4-byte value.
    Value(ResponseValue),
    /// A string (emitted with its NUL).
    Text(Name),
    /// Raw payload.
    Opaque(Vec<u8>),
}

impl Response {
    /// An `i32` response (return code 0 = ok).
    pub fn i32(v: i32) -> Self {
        Response::Value(ResponseValue(v.to_le_bytes()))
    }
    /// An `f32` response (`FrameRate`).
    pub fn f32(v: f32) -> Self {
        Response::Value(ResponseValue(v.to_le_bytes()))
    }
    /// Parses a whole datagram.
    pub fn parse(datagram: &[u8]) -> Result<Self, Error> {
        Ok(ResponseView::parse(datagram)?.to_repr())
    }
    fn write_payload(&self, w: &mut Writer<'_>) -> Result<(), Error> {
        match self {
            Response::Value(v) => w.bytes(&v.0),
            Response::Text(t) => w.cstr(Section::Text, t.as_bytes()),
            Response::Opaque(b) => w.bytes(b),
        }
    }
    /// Bytes [`Response::emit`] writes.
    pub fn buffer_len(&self) -> usize {
        header::message_len(|w| self.write_payload(w))
    }
    /// Writes the datagram.
    pub fn emit(&self, buf: &mut [u8]) -> Result<usize, Error> {
        header::emit_message(buf, MessageId::Response, |w| self.write_payload(w))
    }
}

/// `NAT_MESSAGESTRING` (8): a NUL-terminated string from the server.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct MessageString {
    /// The text, without the NUL.
    pub text: Name,
}

impl MessageString {
    /// Borrowed parse: the text bytes without the NUL.
    pub fn parse_view(datagram: &[u8]) -> Result<&[u8], Error> {
        text_payload(header::expect(datagram, MessageId::MessageString)?)
    }
    /// Parses a whole datagram.
    pub fn parse(datagram: &[u8]) -> Result<Self, Error> {
        Ok(MessageString {
            text: Name::from(Self::parse_view(datagram)?),
        })
    }
    fn write_payload(&self, w: &mut Writer<'_>) -> Result<(), Error> {
        w.bytes(self.text.as_bytes())?;
        w.u8(0)
    }
    /// Bytes [`MessageString::emit`] writes.
    pub fn buffer_len(&self) -> usize {
        header::message_len(|w| self.write_payload(w))
    }
    /// Writes the datagram.
    pub fn emit(&self, buf: &mut [u8]) -> Result<usize, Error> {
        header::emit_message(buf, MessageId::MessageString, |w| self.write_payload(w))
    }
}

/// `NAT_UNRECOGNIZED_REQUEST` (100): the observed payload is `sSender`-shaped with garbage, so
/// it is kept opaque (protocol §2).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct UnrecognizedRequest {
    /// Raw payload.
    pub payload: Vec<u8>,
}

impl UnrecognizedRequest {
    /// Borrowed parse: the raw payload.
    pub fn parse_view(datagram: &[u8]) -> Result<&[u8], Error> {
        header::expect(datagram, MessageId::UnrecognizedRequest)
    }
    /// Parses a whole datagram.
    pub fn parse(datagram: &[u8]) -> Result<Self, Error> {
        Ok(UnrecognizedRequest {
            payload: Self::parse_view(datagram)?.to_vec(),
        })
    }
    /// Bytes [`UnrecognizedRequest::emit`] writes.
    pub fn buffer_len(&self) -> usize {
        HEADER_LEN + self.payload.len()
    }
    /// Writes the datagram.
    pub fn emit(&self, buf: &mut [u8]) -> Result<usize, Error> {
        header::emit_message(buf, MessageId::UnrecognizedRequest, |w| {
            w.bytes(&self.payload)
        })
    }
}

fn fixed<const N: usize>(payload: &[u8]) -> Result<Reader<'_>, Error> {
    if payload.len() != N {
        return Err(Error::BadLength {
            section: Section::Payload,
            expected: N,
            actual: payload.len(),
        });
    }
    Ok(Reader::new(payload, HEADER_LEN, Section::Payload))
}

/// `NAT_ECHOREQUEST` (12, NatNet 3.0+): a client timestamp the server echoes verbatim (§3.5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct EchoRequest {
    /// Client timestamp, any unit.
    pub client_timestamp: u64,
}

impl EchoRequest {
    /// Size of the datagram.
    pub const LEN: usize = HEADER_LEN + 8;
    /// Parses a whole datagram.
    pub fn parse(datagram: &[u8]) -> Result<Self, Error> {
        Self::parse_payload(header::expect(datagram, MessageId::EchoRequest)?)
    }
    /// Parses the 8-byte payload.
    pub fn parse_payload(payload: &[u8]) -> Result<Self, Error> {
        Ok(EchoRequest {
            client_timestamp: fixed::<8>(payload)?.u64()?,
        })
    }
    /// Bytes [`EchoRequest::emit`] writes.
    pub fn buffer_len(&self) -> usize {
        Self::LEN
    }
    /// Writes the datagram.
    pub fn emit(&self, buf: &mut [u8]) -> Result<usize, Error> {
        header::emit_message(buf, MessageId::EchoRequest, |w| {
            w.u64(self.client_timestamp)
        })
    }
}

/// `NAT_ECHORESPONSE` (13, NatNet 3.0+): the echoed client timestamp and the server's receive
/// time in its high-resolution ticks (divide by `HighResClockFrequency`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct EchoResponse {
    /// The client timestamp of the request.
    pub client_timestamp: u64,
    /// Server receive time, server ticks.
    pub server_ticks: u64,
}

impl EchoResponse {
    /// Size of the datagram.
    pub const LEN: usize = HEADER_LEN + 16;
    /// Parses a whole datagram.
    pub fn parse(datagram: &[u8]) -> Result<Self, Error> {
        Self::parse_payload(header::expect(datagram, MessageId::EchoResponse)?)
    }
    /// Parses the 16-byte payload.
    pub fn parse_payload(payload: &[u8]) -> Result<Self, Error> {
        let mut r = fixed::<16>(payload)?;
        Ok(EchoResponse {
            client_timestamp: r.u64()?,
            server_ticks: r.u64()?,
        })
    }
    /// Bytes [`EchoResponse::emit`] writes.
    pub fn buffer_len(&self) -> usize {
        Self::LEN
    }
    /// Writes the datagram.
    pub fn emit(&self, buf: &mut [u8]) -> Result<usize, Error> {
        header::emit_message(buf, MessageId::EchoResponse, |w| {
            w.u64(self.client_timestamp)?;
            w.u64(self.server_ticks)
        })
    }
}

/// True for the ids whose payload is empty: request model definition (4), request frame (6),
/// disconnect (9), keep-alive (10), disconnect by timeout (11).
pub fn is_empty_message(id: MessageId) -> bool {
    matches!(
        id,
        MessageId::RequestModelDef
            | MessageId::RequestFrameOfData
            | MessageId::Disconnect
            | MessageId::KeepAlive
            | MessageId::DisconnectByTimeout
    )
}

/// Checks an empty message's payload (anything in it is malformed).
pub fn parse_empty(payload: &[u8]) -> Result<(), Error> {
    fixed::<0>(payload).map(|_| ())
}

/// Writes an empty message with id `id` (4 bytes: `id, 0`), e.g. a keep-alive (10) which a
/// unicast client must send at least every 2 s (protocol §1.1).
pub fn emit_empty(id: MessageId, buf: &mut [u8]) -> Result<usize, Error> {
    header::emit_message(buf, id, |_| Ok(()))
}

/// `NAT_KEEPALIVE` (10).
pub fn emit_keep_alive(buf: &mut [u8]) -> Result<usize, Error> {
    emit_empty(MessageId::KeepAlive, buf)
}

/// `NAT_REQUEST_MODELDEF` (4) — CAP `…-request-modeldef-from-client.bin` = `04 00 00 00`.
pub fn emit_request_modeldef(buf: &mut [u8]) -> Result<usize, Error> {
    emit_empty(MessageId::RequestModelDef, buf)
}

/// `NAT_REQUEST_FRAMEOFDATA` (6).
pub fn emit_request_frame(buf: &mut [u8]) -> Result<usize, Error> {
    emit_empty(MessageId::RequestFrameOfData, buf)
}

/// `NAT_DISCONNECT` (9, NatNet 2.8+).
pub fn emit_disconnect(buf: &mut [u8]) -> Result<usize, Error> {
    emit_empty(MessageId::Disconnect, buf)
}
