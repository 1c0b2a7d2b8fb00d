//! The live NatNet [`PacketSource`]: H4's client driver ([`NatNetDriver`]) behind the
//! pipeline's source trait.
//!
//! The driver does the conversation itself — connect, server info, model-definition requests,
//! unicast keep-alives, silence timeout, reconnection — and consumes the control datagrams it
//! needs. So that the [`super::NatNetDecoder`] stays a plain byte-stream decoder (the same on a
//! live stream, a replayed capture and the simulator), this source hands it the control state
//! the driver learnt as **re-emitted NatNet datagrams** of [`PacketKind::Command`]: a
//! `NAT_SERVERINFO` after every server-info event and a `NAT_MODELDEF` after every new model
//! generation, written with the wire codec's `emit` into the pipeline's buffer (control traffic:
//! rare, may allocate). Frames are copied verbatim into the buffer with their receive stamp
//! (`Instant` right after `recv`, converted to the pipeline clock).
//!
//! # Real-time contract
//! Per frame: one bounded receive inside the driver (no allocation, see
//! [`crate::io::natnet`]), one `memcpy` into the pipeline's buffer. The wait is at most
//! [`NatNetSource::WAIT`], so the reader sees its stop flag at least that often.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use crate::io::natnet::{DriverConfig, NatNetDriver};
use crate::io::udp::SocketError;
use crate::natnet_client::Event;
use crate::pipeline::{clock, PacketKind, PacketSource, Received, SourceError};

/// Connection events counted by the source (readable from the control side).
#[derive(Debug, Default)]
pub struct SourceCounters {
    /// Server infos received (1 per connection).
    pub server_infos: AtomicU64,
    /// Model definition generations received.
    pub model_defs: AtomicU64,
    /// Connections lost (silence, restart).
    pub disconnects: AtomicU64,
    /// Datagrams the client could not decode (not seen by the pipeline's decoder).
    pub client_malformed: AtomicU64,
}

/// The live NatNet source. See the module documentation.
pub struct NatNetSource {
    driver: NatNetDriver,
    server_info_due: bool,
    model_def_due: bool,
    counters: Arc<SourceCounters>,
}

impl NatNetSource {
    /// Longest wait per [`PacketSource::next_packet`] call.
    pub const WAIT: Duration = Duration::from_millis(50);

    /// Opens the sockets and starts connecting (does not wait for the server).
    pub fn connect(config: DriverConfig) -> Result<NatNetSource, SocketError> {
        Ok(NatNetSource {
            driver: NatNetDriver::connect(config)?,
            server_info_due: false,
            model_def_due: false,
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
                    self.server_info_due = true;
                }
                Event::ModelDef { generation } => {
                    tracing::info!(generation, "NatNet model definitions");
                    self.counters.model_defs.fetch_add(1, Ordering::Relaxed);
                    self.model_def_due = true;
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

    /// Re-emits pending control state into `buf` (server info first: the model definitions
    /// need its version).
    fn control(&mut self, buf: &mut [u8]) -> Option<Result<Received, SourceError>> {
        let client = self.driver.client();
        let written = if self.server_info_due {
            self.server_info_due = false;
            client.server_info().map(|i| i.emit(buf))
        } else if self.model_def_due {
            self.model_def_due = false;
            client.model_defs().map(|d| d.emit(buf))
        } else {
            return None;
        };
        match written? {
            Ok(len) => Some(Ok(Received {
                len,
                recv_ns: clock::now_ns(),
                kind: PacketKind::Command,
            })),
            Err(e) => {
                tracing::error!("re-emitting NatNet control state: {e}");
                Some(Err(SourceError::TooLarge { len: buf.len() }))
            }
        }
    }
}

impl PacketSource for NatNetSource {
    fn next_packet(&mut self, buf: &mut [u8]) -> Result<Received, SourceError> {
        self.drain_events();
        if let Some(r) = self.control(buf) {
            return r;
        }
        let got = match self.driver.poll(Self::WAIT) {
            Ok(Some(frame)) => {
                let n = frame.bytes.len();
                match buf.get_mut(..n) {
                    Some(dst) => {
                        dst.copy_from_slice(frame.bytes);
                        Ok(Received {
                            len: n,
                            recv_ns: clock::instant_ns(frame.at),
                            kind: PacketKind::Data,
                        })
                    }
                    None => Err(SourceError::TooLarge { len: n }),
                }
            }
            Ok(None) => Err(SourceError::Timeout),
            Err(e) => Err(SourceError::Io {
                kind: e.source.kind(),
                retry: e.retry_may_help(),
            }),
        };
        // A server info or model definition handled inside this poll goes out before the next
        // frame.
        self.drain_events();
        got
    }
}
