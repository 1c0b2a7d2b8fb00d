//! The bridge on a serial marker device (`facebridge run --serial PATH`): the same pipeline,
//! solver and sinks as the NatNet path, with H8's [`SerialReader`] as the source and
//! [`SerialDecoder`] as the decoder.
//!
//! # Why an enum decoder
//! The pipeline is generic over one [`FrameDecoder`] type, moved into the reader thread, so the
//! per-packet call is statically dispatched. The bridge must pick NatNet or serial at run time
//! from the config; [`BridgeDecoder`] is a two-variant enum that forwards to the chosen decoder
//! with one `match` per packet — no `Box<dyn>`, no allocation, and [`super::Bridge`] keeps a
//! single pipeline type. The source needs no such wrapper: [`super::Bridge::start_with`] is
//! already generic over any [`crate::pipeline::PacketSource`].
//!
//! # Marker ids
//! A serial frame carries numeric marker ids, not labels (`docs/serial-protocol.md`). By default
//! id *i* is the actor rig's feature point *i* — the order in which `facebridge-sim serial` (and
//! the NatNet simulator, marker-set member *i*) streams the performance — so both simulators
//! drive the same feature points. A device with its own numbering gets an id table
//! (`serial.ids`, `--serial-ids FILE`): one marker label per line, line *n* (blank and `#` lines
//! skipped) is id *n*, each label resolved through the actor rig's `[markers]` label map once at
//! set-up ([`read_id_table`]).
//!
//! # Real-time contract
//! Per packet: the serial reader's bounded read (see [`crate::io::serial`]), then one `match` and
//! the chosen decoder's allocation-free decode; `tests/serial_alloc.rs` counts allocations over
//! the serial variant (with an id table) followed by the real ICT solver: none.

use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use super::decoder::{DecodeError, NatNetDecoder};
use crate::io::serial::{
    read_id_table, SerialConfig, SerialDecodeError, SerialDecoder, SerialOpenError, SerialReader,
    SerialStats,
};
use crate::pipeline::{Decoded, FrameDecoder, MalformedReason, MarkerFrame, Received};
use crate::rig::ActorRig;

/// Default line rate of `--serial` (the serial simulator's default; pseudo-terminals ignore it).
pub const DEFAULT_BAUD: u32 = 921_600;

/// Validated `[serial]` settings: where the marker device is and how its ids map to labels.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SerialSettings {
    /// Device path (`/dev/ttyUSB0`, a pty slave, a symlink to one).
    pub device: String,
    /// Line rate, baud.
    pub baud: u32,
    /// Marker-id table file (one label per line); `None` = identity (id = feature point).
    pub ids: Option<PathBuf>,
}

/// The bridge's decoder: NatNet or serial, chosen at start-up (see the module documentation).
#[derive(Debug, Clone)]
pub enum BridgeDecoder {
    /// NatNet datagrams (live, replayed, simulated).
    NatNet(NatNetDecoder),
    /// Serial protocol v1 frames.
    Serial(SerialDecoder),
}

/// A decode failure of either decoder. `Copy`, like both inner errors, so it leaves the reader
/// thread without allocating.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BridgeDecodeError {
    /// From the NatNet decoder.
    NatNet(DecodeError),
    /// From the serial decoder.
    Serial(SerialDecodeError),
}

impl fmt::Display for BridgeDecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BridgeDecodeError::NatNet(e) => e.fmt(f),
            BridgeDecodeError::Serial(e) => write!(f, "serial frame: {e}"),
        }
    }
}

impl std::error::Error for BridgeDecodeError {}

impl FrameDecoder for BridgeDecoder {
    type Error = BridgeDecodeError;

    #[inline]
    fn decode(
        &mut self,
        packet: &[u8],
        rx: &Received,
        out: &mut MarkerFrame,
    ) -> Result<Decoded, Self::Error> {
        match self {
            BridgeDecoder::NatNet(d) => {
                d.decode(packet, rx, out).map_err(BridgeDecodeError::NatNet)
            }
            BridgeDecoder::Serial(d) => {
                d.decode(packet, rx, out).map_err(BridgeDecodeError::Serial)
            }
        }
    }

    fn reason(&self, error: &BridgeDecodeError) -> MalformedReason {
        match (self, error) {
            (BridgeDecoder::NatNet(d), BridgeDecodeError::NatNet(e)) => d.reason(e),
            (BridgeDecoder::Serial(d), BridgeDecodeError::Serial(e)) => d.reason(e),
            _ => MalformedReason::Other,
        }
    }
}

/// Counters of the serial source, for the statistics lines.
#[derive(Debug, Clone)]
pub struct SerialCounters {
    /// The reader's counters (frames, CRC errors, gaps, reconnects, link state).
    pub link: Arc<SerialStats>,
    /// Markers skipped because their id has no entry in the id table.
    pub unmapped: Arc<AtomicU64>,
}

impl fmt::Display for SerialCounters {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
        let l = &self.link;
        write!(
            f,
            "serial: {} frames, {} CRC errors, {} other bad ({} COBS, {} oversize, {} malformed), \
             {} lost in gaps, {} restarts, {} reconnects ({} failed opens), {} unmapped markers",
            g(&l.frames),
            g(&l.crc_errors),
            g(&l.cobs_errors) + g(&l.oversize) + g(&l.malformed),
            g(&l.cobs_errors),
            g(&l.oversize),
            g(&l.malformed),
            g(&l.lost_frames),
            g(&l.sequence_restarts),
            g(&l.disconnects),
            g(&l.open_failures),
            g(&self.unmapped)
        )
    }
}

impl SerialCounters {
    /// The short form for the periodic statistics line.
    pub fn short(&self) -> String {
        let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
        let l = &self.link;
        format!(
            " | serial {:?}: CRC {} gaps {} reconnects {}",
            l.state(),
            g(&l.crc_errors),
            g(&l.lost_frames),
            g(&l.disconnects)
        )
    }
}

/// Why the serial side could not be set up.
#[derive(Debug)]
pub enum SerialSetupError {
    /// The id table file is unreadable or names a label the actor rig does not map (the text
    /// names the file, the line and the label).
    Ids(String),
    /// The device could not be opened (names the path and baud rate).
    Open(SerialOpenError),
}

impl fmt::Display for SerialSetupError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SerialSetupError::Ids(e) => f.write_str(e),
            SerialSetupError::Open(e) => e.fmt(f),
        }
    }
}

impl std::error::Error for SerialSetupError {}

/// The decoder for `settings` on `actor`: identity, or the id table read (set-up only).
pub fn decoder(
    actor: &ActorRig,
    settings: &SerialSettings,
) -> Result<SerialDecoder, SerialSetupError> {
    match &settings.ids {
        None => Ok(SerialDecoder::new()),
        Some(p) => id_table(actor, p).map(|t| SerialDecoder::with_table(&t)),
    }
}

/// Reads an id table file against `actor`'s label map.
pub fn id_table(actor: &ActorRig, path: &Path) -> Result<Vec<Option<u16>>, SerialSetupError> {
    read_id_table(path, |label| {
        actor
            .label_to_fp
            .get(label)
            .copied()
            .and_then(|fp| u16::try_from(fp).ok())
    })
    .map_err(SerialSetupError::Ids)
}

/// Opens the device now (a missing device is an error at start-up, naming the path; later
/// losses are retried by the reader).
pub fn open(settings: &SerialSettings) -> Result<SerialReader, SerialSetupError> {
    SerialReader::open(SerialConfig::new(settings.device.clone(), settings.baud))
        .map_err(SerialSetupError::Open)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::PacketKind;
    use crate::rig::Rig;
    use crate::wire::serial::{FrameRepr, MarkerRecord};

    fn rig() -> Rig {
        Rig::load(&super::super::config::shipped_rig("ict")).unwrap()
    }

    #[test]
    fn enum_forwards_to_the_serial_decoder_and_wraps_its_errors() {
        let markers = [MarkerRecord {
            id: 2,
            occluded: false,
            confidence: 255,
            position: [0.1, 1.6, 0.2],
        }];
        let f = FrameRepr {
            sequence: 9,
            timestamp_us: 1_000,
            markers: &markers,
        };
        let mut raw = vec![0u8; f.frame_len()];
        f.emit_unstuffed(&mut raw).unwrap();
        let rx = Received {
            len: raw.len(),
            recv_ns: 0,
            kind: PacketKind::Data,
        };
        let mut d = BridgeDecoder::Serial(SerialDecoder::new());
        let mut out = MarkerFrame::default();
        assert_eq!(d.decode(&raw, &rx, &mut out), Ok(Decoded::Frame));
        assert_eq!(out.frame, 9);
        assert_eq!(out.markers()[0].slot, 2);
        raw[17] ^= 0x40;
        out.clear();
        let e = d.decode(&raw, &rx, &mut out).unwrap_err();
        assert!(matches!(e, BridgeDecodeError::Serial(_)), "{e:?}");
        assert!(e.to_string().starts_with("serial frame: "), "{e}");
        // A serial frame is not a NatNet packet: the NatNet variant rejects it.
        let mut n = BridgeDecoder::NatNet(NatNetDecoder::new(&rig(), Default::default()));
        assert!(matches!(
            n.decode(&raw, &rx, &mut out),
            Err(BridgeDecodeError::NatNet(_))
        ));
    }

    #[test]
    fn id_table_resolves_labels_through_the_actor_rig() {
        let rig = rig();
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("ids.txt");
        let mut labels: Vec<(&str, usize)> = rig
            .label_to_fp
            .iter()
            .map(|(l, &fp)| (l.as_str(), fp))
            .collect();
        labels.sort();
        let text: String = labels.iter().map(|(l, _)| format!("{l}\n")).collect();
        std::fs::write(&p, format!("# device order\n{text}")).unwrap();
        let s = SerialSettings {
            device: "/dev/null".into(),
            baud: DEFAULT_BAUD,
            ids: Some(p.clone()),
        };
        let t = id_table(&ActorRig::from_rig(&rig), &p).unwrap();
        let want: Vec<Option<u16>> = labels.iter().map(|&(_, fp)| Some(fp as u16)).collect();
        assert_eq!(t, want);
        assert!(decoder(&ActorRig::from_rig(&rig), &s).is_ok());
        std::fs::write(&p, "Nope\n").unwrap();
        let e = decoder(&ActorRig::from_rig(&rig), &s)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("ids.txt") && e.contains("line 1") && e.contains("Nope"),
            "{e}"
        );
    }

    #[test]
    fn counters_lines_name_the_serial_numbers() {
        let c = SerialCounters {
            link: Arc::new(SerialStats::default()),
            unmapped: Arc::new(AtomicU64::new(3)),
        };
        c.link.crc_errors.store(5, Ordering::Relaxed);
        c.link.lost_frames.store(7, Ordering::Relaxed);
        c.link.disconnects.store(1, Ordering::Relaxed);
        let s = c.to_string();
        assert!(
            s.contains("5 CRC errors")
                && s.contains("7 lost in gaps")
                && s.contains("1 reconnects")
                && s.contains("3 unmapped"),
            "{s}"
        );
        assert!(
            c.short().contains("CRC 5 gaps 7 reconnects 1"),
            "{}",
            c.short()
        );
    }
}
