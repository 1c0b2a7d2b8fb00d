//! Dispatch by message id: [`Packet`] (borrowed, non-allocating) and [`Message`] (owned).

use super::command::{
    self, EchoRequest, EchoResponse, MessageString, Request, Response, ResponseView,
    UnrecognizedRequest,
};
use super::error::{Error, Section};
use super::frame::{FrameRepr, FrameView};
use super::header::{self, Header, MessageId};
use super::modeldef::{ModelDefRepr, ModelDefView};
use super::sender::{Connect, ConnectView, ServerInfo, ServerInfoView};
use super::Version;

fn text(payload: &[u8]) -> Result<&[u8], Error> {
    match payload.split_last() {
        Some((0, t)) => Ok(t),
        _ => Err(Error::Unterminated {
            section: Section::Text,
            at: header::HEADER_LEN,
        }),
    }
}

/// Any NatNet message, borrowed from its datagram. Parsing does not allocate, so a reader can
/// route whatever arrives on either socket (a 2.x data stream also carries server info,
/// pitfall 11).
// The frame view is the big variant and the common one; boxing it would allocate per frame.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum Packet<'a> {
    /// 0.
    Connect(ConnectView<'a>),
    /// 1.
    ServerInfo(ServerInfoView<'a>),
    /// 2: the command bytes without NUL.
    Request(&'a [u8]),
    /// 3.
    Response(ResponseView<'a>),
    /// 4.
    RequestModelDef,
    /// 5.
    ModelDef(ModelDefView<'a>),
    /// 6.
    RequestFrameOfData,
    /// 7.
    FrameOfData(FrameView<'a>),
    /// 8: the text without NUL.
    MessageString(&'a [u8]),
    /// 9.
    Disconnect,
    /// 10.
    KeepAlive,
    /// 11.
    DisconnectByTimeout,
    /// 12.
    EchoRequest(EchoRequest),
    /// 13.
    EchoResponse(EchoResponse),
    /// 14.
    Discovery(ConnectView<'a>),
    /// 100: opaque payload.
    UnrecognizedRequest(&'a [u8]),
}

impl<'a> Packet<'a> {
    /// Parses any message. `version` (the server's bitstream version) is used only by frames and
    /// model definitions. Unknown ids are [`Error::UnknownMessage`].
    pub fn parse(datagram: &'a [u8], version: Version) -> Result<Self, Error> {
        let (h, payload) = Header::parse(datagram)?;
        let id = MessageId::from_u16(h.id)?;
        if command::is_empty_message(id) {
            command::parse_empty(payload)?;
        }
        Ok(match id {
            MessageId::Connect => Packet::Connect(ConnectView::parse_payload(payload)?),
            MessageId::ServerInfo => Packet::ServerInfo(ServerInfoView::parse_payload(payload)?),
            MessageId::Request => Packet::Request(text(payload)?),
            MessageId::Response => Packet::Response(ResponseView::parse_payload(payload)),
            MessageId::RequestModelDef => Packet::RequestModelDef,
            MessageId::ModelDef => Packet::ModelDef(ModelDefView::parse(datagram, version)?),
            MessageId::RequestFrameOfData => Packet::RequestFrameOfData,
            MessageId::FrameOfData => Packet::FrameOfData(FrameView::parse(datagram, version)?),
            MessageId::MessageString => Packet::MessageString(text(payload)?),
            MessageId::Disconnect => Packet::Disconnect,
            MessageId::KeepAlive => Packet::KeepAlive,
            MessageId::DisconnectByTimeout => Packet::DisconnectByTimeout,
            MessageId::EchoRequest => Packet::EchoRequest(EchoRequest::parse_payload(payload)?),
            MessageId::EchoResponse => Packet::EchoResponse(EchoResponse::parse_payload(payload)?),
            MessageId::Discovery => Packet::Discovery(ConnectView::parse_payload(payload)?),
            MessageId::UnrecognizedRequest => Packet::UnrecognizedRequest(payload),
        })
    }

    /// The message id.
    pub fn id(&self) -> MessageId {
        match self {
            Packet::Connect(_) => MessageId::Connect,
            Packet::ServerInfo(_) => MessageId::ServerInfo,
            Packet::Request(_) => MessageId::Request,
            Packet::Response(_) => MessageId::Response,
            Packet::RequestModelDef => MessageId::RequestModelDef,
            Packet::ModelDef(_) => MessageId::ModelDef,
            Packet::RequestFrameOfData => MessageId::RequestFrameOfData,
            Packet::FrameOfData(_) => MessageId::FrameOfData,
            Packet::MessageString(_) => MessageId::MessageString,
            Packet::Disconnect => MessageId::Disconnect,
            Packet::KeepAlive => MessageId::KeepAlive,
            Packet::DisconnectByTimeout => MessageId::DisconnectByTimeout,
            Packet::EchoRequest(_) => MessageId::EchoRequest,
            Packet::EchoResponse(_) => MessageId::EchoResponse,
            Packet::Discovery(_) => MessageId::Discovery,
            Packet::UnrecognizedRequest(_) => MessageId::UnrecognizedRequest,
        }
    }

    /// Owned copy.
    pub fn to_message(&self) -> Message {
        match self {
            Packet::Connect(c) => Message::Connect(c.to_repr()),
            Packet::ServerInfo(s) => Message::ServerInfo(s.to_repr()),
            Packet::Request(t) => Message::Request(Request {
                command: (*t).into(),
            }),
            Packet::Response(r) => Message::Response(r.to_repr()),
            Packet::RequestModelDef => Message::RequestModelDef,
            Packet::ModelDef(m) => Message::ModelDef(m.to_repr()),
            Packet::RequestFrameOfData => Message::RequestFrameOfData,
            Packet::FrameOfData(f) => Message::FrameOfData(f.to_repr()),
            Packet::MessageString(t) => Message::MessageString(MessageString { text: (*t).into() }),
            Packet::Disconnect => Message::Disconnect,
            Packet::KeepAlive => Message::KeepAlive,
            Packet::DisconnectByTimeout => Message::DisconnectByTimeout,
            Packet::EchoRequest(e) => Message::EchoRequest(*e),
            Packet::EchoResponse(e) => Message::EchoResponse(*e),
            Packet::Discovery(c) => Message::Discovery(c.to_repr()),
            Packet::UnrecognizedRequest(p) => Message::UnrecognizedRequest(UnrecognizedRequest {
                payload: p.to_vec(),
            }),
        }
    }
}

/// Any NatNet message, owned (`serde::Serialize` for `inspect --json`; `emit` for simulators).
// Frames dominate; a box would only add an indirection to the common case.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "message", content = "body")]
pub enum Message {
    /// 0.
    Connect(Connect),
    /// 1.
    ServerInfo(ServerInfo),
    /// 2.
    Request(Request),
    /// 3.
    Response(Response),
    /// 4.
    RequestModelDef,
    /// 5.
    ModelDef(ModelDefRepr),
    /// 6.
    RequestFrameOfData,
    /// 7.
    FrameOfData(FrameRepr),
    /// 8.
    MessageString(MessageString),
    /// 9.
    Disconnect,
    /// 10.
    KeepAlive,
    /// 11.
    DisconnectByTimeout,
    /// 12.
    EchoRequest(EchoRequest),
    /// 13.
    EchoResponse(EchoResponse),
    /// 14.
    Discovery(Connect),
    /// 100.
    UnrecognizedRequest(UnrecognizedRequest),
}

impl Message {
    /// Parses any message into the owned form (allocates).
    pub fn parse(datagram: &[u8], version: Version) -> Result<Self, Error> {
        Ok(Packet::parse(datagram, version)?.to_message())
    }

    /// Bytes [`Message::emit`] writes.
    pub fn buffer_len(&self) -> usize {
        match self {
            Message::Connect(c) | Message::Discovery(c) => c.buffer_len(),
            Message::ServerInfo(s) => s.buffer_len(),
            Message::Request(r) => r.buffer_len(),
            Message::Response(r) => r.buffer_len(),
            Message::ModelDef(m) => m.buffer_len(),
            Message::FrameOfData(f) => f.buffer_len(),
            Message::MessageString(m) => m.buffer_len(),
            Message::EchoRequest(e) => e.buffer_len(),
            Message::EchoResponse(e) => e.buffer_len(),
            Message::UnrecognizedRequest(u) => u.buffer_len(),
            _ => header::HEADER_LEN,
        }
    }

    /// Writes the whole datagram; returns its length.
    pub fn emit(&self, buf: &mut [u8]) -> Result<usize, Error> {
        match self {
            Message::RequestModelDef => command::emit_empty(MessageId::RequestModelDef, buf),
            Message::RequestFrameOfData => command::emit_empty(MessageId::RequestFrameOfData, buf),
            Message::Disconnect => command::emit_empty(MessageId::Disconnect, buf),
            Message::KeepAlive => command::emit_empty(MessageId::KeepAlive, buf),
            Message::DisconnectByTimeout => {
                command::emit_empty(MessageId::DisconnectByTimeout, buf)
            }
            Message::Connect(c) => c.emit(buf),
            Message::Discovery(c) => c.emit_discovery(buf),
            Message::ServerInfo(s) => s.emit(buf),
            Message::Request(r) => r.emit(buf),
            Message::Response(r) => r.emit(buf),
            Message::ModelDef(m) => m.emit(buf),
            Message::FrameOfData(f) => f.emit(buf),
            Message::MessageString(m) => m.emit(buf),
            Message::EchoRequest(e) => e.emit(buf),
            Message::EchoResponse(e) => e.emit(buf),
            Message::UnrecognizedRequest(u) => u.emit(buf),
        }
    }
}
