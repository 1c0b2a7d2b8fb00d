//! The live NatNet [`PacketSource`]: H4's client driver ([`NatNetDriver`]) behind the
//! pipeline's source trait.
//!
//! The driver does the conversation itself — connect, server info, model-definition requests,
//! unicast keep-alives, silence timeout, reconnection. **Every datagram it receives becomes
//! exactly one result of [`PacketSource::next_packet`]**, so the pipeline's buckets add up to
//! what arrived on the sockets:
//!
//! * a frame the client validated → copied into the pipeline's buffer as [`PacketKind::Data`];
//! * control traffic the client consumed (server info, model definitions, responses) → the same
//!   datagram, copied as [`PacketKind::Command`], so the [`super::NatNetDecoder`] stays a plain
//!   byte-stream decoder that learns version and labels from the stream itself, as on a
//!   replayed capture or the simulator;
//! * a datagram the client ignored → [`SourceError::Rejected`]: *foreign* (another sender),
//!   *awaiting model definitions* (a frame before any version), or *malformed* with the codec's
//!   error and its [`MalformedReason`] ([`malformed_reason`]).
//!
//! [`PacketSource::epoch`] is the client's reconnect count: a restarted server (frame numbers
//! from scratch, a changed server info, silence) starts a new frame order in the pipeline.
//!
//! # Real-time contract
//! Per frame: one bounded receive inside the driver (no allocation, see
//! [`crate::io::natnet`]), one `memcpy` into the pipeline's buffer. The wait is at most
//! [`NatNetSource::WAIT`], so the reader sees its stop flag at least that often. Events are
//! drained per packet (control traffic only: rare, may allocate in logging).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use crate::io::natnet::{DriverConfig, NatNetDriver, Polled};
use crate::io::udp::SocketError;
use crate::natnet_client::{Event, Ignored};
use crate::pipeline::{
    clock, ErrorText, MalformedReason, PacketKind, PacketSource, Received, Rejected, SourceError,
};
use crate::wire::natnet::{Error as WireError, Section};

/// Connection events counted by the source (readable from the control side).
#[derive(Debug, Default)]
pub struct SourceCounters {
    /// Server infos received (1 per connection).
    pub server_infos: AtomicU64,
    /// Model definition generations received.
    pub model_defs: AtomicU64,
    /// Connections lost (silence, restart).
    pub disconnects: AtomicU64,
    /// Datagrams the client could not decode (also counted *malformed* by the pipeline).
    pub client_malformed: AtomicU64,
}

/// The *malformed* breakdown of a NatNet codec error (shared by the client's refusals and the
/// decoder's).
pub fn malformed_reason(error: &WireError) -> MalformedReason {
    match *error {
        // Shorter than its header's length: a datagram cut short on the way.
        WireError::Truncated { .. } => MalformedReason::Truncated,
        WireError::BadLength {
            section: Section::Header,
            expected,
            actual,
        } if actual < expected => MalformedReason::Truncated,
        WireError::UnknownMessage(_)
        | WireError::UnexpectedMessage { .. }
        | WireError::UnsupportedVersion(_)
        | WireError::UnknownDescription { .. } => MalformedReason::Unsupported,
        WireError::BadLength { .. }
        | WireError::BadCount { .. }
        | WireError::BadEndTag { .. }
        | WireError::TrailingBytes { .. }
        | WireError::SectionSizeMismatch { .. }
        | WireError::Unterminated { .. } => MalformedReason::Corrupt,
        WireError::BufferTooSmall { .. } | WireError::TooLong { .. } => MalformedReason::Other,
    }
}

/// The live NatNet source. See the module documentation.
pub struct NatNetSource {
    driver: NatNetDriver,
    counters: Arc<SourceCounters>,
}

impl NatNetSource {
    /// Longest wait per [`PacketSource::next_packet`] call.
    pub const WAIT: Duration = Duration::from_millis(50);

    /// Opens the sockets and starts connecting (does not wait for the server).
    pub fn connect(config: DriverConfig) -> Result<NatNetSource, SocketError> {
        Ok(NatNetSource {
            driver: NatNetDriver::connect(config)?,
            counters: Arc::new(SourceCounters::default()),
        })
    }

    /// The driver (client state, socket addresses).
    pub fn driver(&self) -> &NatNetDriver {
        &self.driver
    }

    /// Connection counters.
    pub fn counters(&self) -> Arc<SourceCounters> {
        self.counters.clone()
    }

    fn drain_events(&mut self) {
        while let Some(ev) = self.driver.poll_event() {
            match ev {
                Event::ServerInfo { version, .. } => {
                    tracing::info!(%version, "NatNet server connected");
                    self.counters.server_infos.fetch_add(1, Ordering::Relaxed);
                }
                Event::ModelDef { generation } => {
                    tracing::info!(generation, "NatNet model definitions");
                    self.counters.model_defs.fetch_add(1, Ordering::Relaxed);
                }
                Event::Disconnected(reason) => {
                    tracing::warn!(?reason, "NatNet server lost; reconnecting");
                    self.counters.disconnects.fetch_add(1, Ordering::Relaxed);
                }
                Event::Reconnecting { attempt } => {
                    tracing::debug!(attempt, "NatNet connect sent");
                }
                Event::Malformed { id, error } => {
                    tracing::debug!(id, %error, "NatNet datagram rejected by the client");
                    self.counters
                        .client_malformed
                        .fetch_add(1, Ordering::Relaxed);
                }
            }
        }
    }
}

impl NatNetSource {
    /// One datagram within `wait` into `buf` ([`PacketSource::next_packet`] waits
    /// [`NatNetSource::WAIT`], [`PacketSource::poll_packet`] less).
    fn receive(&mut self, buf: &mut [u8], wait: Duration) -> Result<Received, SourceError> {
        let (bytes, at, kind) = match self.driver.poll_datagram(wait) {
            Ok(Polled::Frame(frame)) => (frame.bytes, frame.at, PacketKind::Data),
            Ok(Polled::Control { bytes, at }) => (bytes, at, PacketKind::Command),
            Ok(Polled::Ignored { why, .. }) => {
                let rejected = match why {
                    Ignored::Foreign => Rejected::Foreign,
                    Ignored::NoVersion => Rejected::Unlabeled,
                    Ignored::Malformed { id, error } => Rejected::Malformed {
                        reason: malformed_reason(&error),
                        error: ErrorText::of(&format_args!("NatNet message {id}: {error}")),
                    },
                };
                self.drain_events();
                return Err(SourceError::Rejected(rejected));
            }
            Ok(Polled::Nothing) => {
                self.drain_events();
                return Err(SourceError::Timeout);
            }
            Err(e) => {
                self.drain_events();
                return Err(SourceError::Io {
                    kind: e.source.kind(),
                    retry: e.retry_may_help(),
                });
            }
        };
        let n = bytes.len();
        let got = match buf.get_mut(..n) {
            Some(dst) => {
                dst.copy_from_slice(bytes);
                Ok(Received {
                    len: n,
                    recv_ns: clock::instant_ns(at),
                    kind,
                })
            }
            None => Err(SourceError::TooLarge { len: n }),
        };
        self.drain_events();
        got
    }
}

impl PacketSource for NatNetSource {
    fn next_packet(&mut self, buf: &mut [u8]) -> Result<Received, SourceError> {
        self.receive(buf, Self::WAIT)
    }

    fn epoch(&self) -> u64 {
        self.driver.client().stats().reconnects
    }

    fn poll_packet(&mut self, buf: &mut [u8], wait: Duration) -> Result<Received, SourceError> {
        self.receive(buf, wait.min(Self::WAIT))
    }

    fn can_poll(&self) -> bool {
        true
    }
}
