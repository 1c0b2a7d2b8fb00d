//! The NatNet [`FrameDecoder`]: NatNet datagrams → [`MarkerFrame`]s labeled with the *actor
//! rig's feature-point indices*.
//!
//! The decoder is a plain byte-stream consumer (it works the same on a live stream, a replayed
//! capture or the simulator) and learns everything from the stream itself:
//!
//! * **`NAT_SERVERINFO`** (message 1) → the bitstream version every later frame and model
//!   definition is decoded with (a NatNet frame does not say which layout it uses), and — NatNet
//!   3.0+ — the server's `HighResClockFrequency` for the tick timestamps.
//! * **`NAT_MODELDEF`** (message 5, rare: set-up time, allowed to allocate) → the face marker set
//!   is chosen — the one named in [`DecoderConfig::marker_set`], or by default the marker set with
//!   the most members the actor rig's label map knows (ties: not Motive's catch-all `all`, then the
//!   first) — and a **fixed table** from member index → actor feature-point index is built once.
//!   Member names are looked up as sent, then as `SetName_Name` (Motive ≥ 3 sends unprefixed member
//!   names for some assets), then the part after a `:` (`Face:Chin`). The model id under which the
//!   set's markers appear in the labeled-marker list (NatNet 2.3+: `id = model << 16 | member
//!   index + 1`) is taken from [`DecoderConfig::model_id`], else from a rigid body, skeleton or
//!   asset with the same name as the marker set (Motive streams an asset's markers under its
//!   streaming id), else it is **learnt from the first frame** that has both lists: the model id of
//!   a labeled marker whose position equals, bit for bit, the marker-set member at its index
//!   (Motive fills both lists from the same solve; the bundled simulator uses model id 2 next to
//!   a `Head` rigid body of id 1). Until it is known, labeled markers are not used.
//! * **`NAT_FRAMEOFDATA`** (message 7) → per frame, without allocating: frame number, the source
//!   timestamps, and one [`Marker`] per member of the face marker set, in member order, with
//!   `slot` = actor feature-point index (or [`UNMAPPED`] and `valid = false` for a member the rig
//!   does not use). Where the positions come from is [`MarkerSource`]:
//!   - `MarkerSet`: the frame's marker-set section. It has no occlusion flag; Motive reports an
//!     untracked member at the origin, so a position of exactly (0, 0, 0) or a non-finite one is
//!     treated as occluded.
//!   - `Labeled`: the labeled-marker list, filtered by the set's model id; the occluded flag
//!     (params bit 0, NatNet 2.6+) marks a marker invalid, and a member absent from the list is
//!     invalid too.
//!   - `Both` (default): marker-set positions, with a labeled marker's occluded flag overriding.
//!
//! Frames that arrive before any model definitions are valid but cannot be labeled yet: they
//! are [`Decoded::Unlabeled`], which the pipeline counts as *awaiting model definitions*. That is
//! the normal start of every session — Motive streams frames from the moment a client subscribes
//! (multicast: before the client even asked), and the client's `NAT_REQUEST_MODELDEF` is answered
//! a round trip later — so they are neither malformed nor fed to the solver. Frames after model
//! definitions that gave no face marker set are refusals ([`DecodeError::NoFaceSet`]; the model
//! definitions' own error says why), as are frames before a server info
//! ([`DecodeError::NoVersion`]: without the version the bytes cannot even be checked).

use std::collections::HashMap;
use std::fmt;

use crate::pipeline::{
    Decoded, FrameDecoder, FrameFull, MalformedReason, Marker, MarkerFrame, Received, SourceTime,
    MAX_MARKERS,
};
use crate::rig::{ActorRig, Rig};
use crate::wire::natnet::{
    DescriptionView, Error as WireError, FrameView, Header, MessageId, ModelDefView, Sections,
    ServerInfoView, Version,
};

/// `Marker::slot` of a marker-set member the actor rig does not map.
pub const UNMAPPED: u16 = u16::MAX;

/// Where a frame's marker positions come from (see module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MarkerSource {
    /// The marker-set section (positions; origin = occluded).
    MarkerSet,
    /// The labeled-marker list (positions and occluded flags).
    Labeled,
    /// Marker-set positions, labeled-marker occluded flags.
    #[default]
    Both,
}

impl MarkerSource {
    /// The name used in configuration files and flags.
    pub fn name(self) -> &'static str {
        match self {
            MarkerSource::MarkerSet => "markerset",
            MarkerSource::Labeled => "labeled",
            MarkerSource::Both => "both",
        }
    }

    /// Parses [`MarkerSource::name`].
    pub fn from_name(s: &str) -> Option<MarkerSource> {
        [
            MarkerSource::MarkerSet,
            MarkerSource::Labeled,
            MarkerSource::Both,
        ]
        .into_iter()
        .find(|m| m.name() == s)
    }
}

/// Decoder settings.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct DecoderConfig {
    /// The face marker set's name; `None` = the one with the most mapped labels.
    pub marker_set: Option<String>,
    /// Where positions come from.
    pub source: MarkerSource,
    /// Model id of the face markers in the labeled-marker list; `None` = derive it (module docs).
    pub model_id: Option<u16>,
    /// Version to decode with before any server info (a capture that starts mid-stream).
    pub fallback_version: Option<Version>,
}

/// Why a packet could not be decoded. `Copy`, so it leaves the reader thread without allocating.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DecodeError {
    /// The NatNet codec rejected the packet (which message, and where).
    Wire {
        /// The message id from the header.
        message: u16,
        /// The codec's error (section and byte offset).
        error: WireError,
    },
    /// A frame or model definition arrived before any server info told the version.
    NoVersion {
        /// The message id.
        message: u16,
    },
    /// A frame arrived after model definitions from which no face marker set could be chosen
    /// (the error of those model definitions says why), so its markers cannot be labeled.
    NoFaceSet {
        /// Its frame number.
        frame: i32,
    },
    /// The configured marker set is not in the model definitions.
    MarkerSetMissing,
    /// No marker set in the model definitions has a member the actor rig maps.
    NoMappedMarkerSet,
    /// The face marker set has more members than a [`MarkerFrame`] holds.
    TooManyMarkers {
        /// Members of the set.
        members: usize,
    },
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DecodeError::Wire { message, error } => {
                write!(f, "NatNet message {message}: {error}")
            }
            DecodeError::NoVersion { message } => write!(
                f,
                "NatNet message {message} before any server info: version unknown"
            ),
            DecodeError::NoFaceSet { frame } => write!(
                f,
                "frame {frame}: the model definitions gave no face marker set, marker labels unknown"
            ),
            DecodeError::MarkerSetMissing => {
                write!(f, "the configured face marker set is not in the model definitions")
            }
            DecodeError::NoMappedMarkerSet => write!(
                f,
                "no marker set in the model definitions has a marker the actor rig's [markers] map knows"
            ),
            DecodeError::TooManyMarkers { members } => write!(
                f,
                "face marker set has {members} markers, more than the {MAX_MARKERS} a frame holds"
            ),
        }
    }
}

impl std::error::Error for DecodeError {}

impl From<FrameFull> for DecodeError {
    fn from(_: FrameFull) -> Self {
        DecodeError::TooManyMarkers {
            members: MAX_MARKERS + 1,
        }
    }
}

/// The face marker set as chosen from the last model definition.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FaceSet {
    /// Its name.
    pub name: String,
    /// Member index → actor feature-point index ([`UNMAPPED`] for unused members).
    pub slots: Vec<u16>,
    /// Model id of its labeled markers (`None` until learnt, see module docs).
    pub model_id: Option<u16>,
}

impl FaceSet {
    /// Members the actor rig maps.
    pub fn mapped(&self) -> usize {
        self.slots.iter().filter(|&&s| s != UNMAPPED).count()
    }
}

/// The NatNet decoder. See the module documentation.
#[derive(Debug, Clone)]
pub struct NatNetDecoder {
    config: DecoderConfig,
    labels: HashMap<String, usize>,
    fp_count: usize,
    version: Option<Version>,
    tick_hz: u64,
    generation: u32,
    face: Option<FaceSet>,
    /// Whether any model definitions arrived (even ones no face set could be chosen from).
    model_defs_seen: bool,
}

impl NatNetDecoder {
    /// A decoder labeling markers with a mesh actor rig's label map.
    pub fn new(actor: &Rig, config: DecoderConfig) -> NatNetDecoder {
        NatNetDecoder::with_labels(actor.label_to_fp.clone(), actor.fp_count(), config)
    }

    /// A decoder labeling markers with any actor's label map ([`ActorRig`]: mesh or calibrated).
    pub fn for_actor(actor: &ActorRig, config: DecoderConfig) -> NatNetDecoder {
        NatNetDecoder::with_labels(actor.label_to_fp.clone(), actor.fp_count(), config)
    }

    fn with_labels(
        labels: HashMap<String, usize>,
        fp_count: usize,
        config: DecoderConfig,
    ) -> NatNetDecoder {
        NatNetDecoder {
            version: config.fallback_version,
            config,
            labels,
            fp_count,
            tick_hz: 0,
            generation: 0,
            face: None,
            model_defs_seen: false,
        }
    }

    /// The version in use, if known.
    pub fn version(&self) -> Option<Version> {
        self.version
    }

    /// The chosen face marker set, once model definitions arrived.
    pub fn face_set(&self) -> Option<&FaceSet> {
        self.face.as_ref()
    }

    /// How many distinct model definitions were seen.
    pub fn generation(&self) -> u32 {
        self.generation
    }

    fn lookup(&self, set: &str, member: &str) -> u16 {
        let hit = self
            .labels
            .get(member)
            .or_else(|| self.labels.get(&format!("{set}_{member}")))
            .or_else(|| {
                member
                    .rsplit_once(':')
                    .and_then(|(_, m)| self.labels.get(m))
            });
        match hit {
            Some(&fp) if fp < self.fp_count => u16::try_from(fp).unwrap_or(UNMAPPED),
            _ => UNMAPPED,
        }
    }

    fn model_def(&mut self, view: &ModelDefView<'_>) -> Result<(), DecodeError> {
        let mut sets: Vec<(String, Vec<u16>)> = Vec::new();
        let mut ids: Vec<(String, i32)> = Vec::new();
        for d in view.descriptions() {
            match d {
                DescriptionView::MarkerSet(m) => {
                    let name = String::from_utf8_lossy(m.name).into_owned();
                    let slots = m
                        .marker_names
                        .map(|n| self.lookup(&name, &String::from_utf8_lossy(n)))
                        .collect();
                    sets.push((name, slots));
                }
                DescriptionView::RigidBody(rb) => {
                    ids.push((String::from_utf8_lossy(rb.name).into_owned(), rb.id))
                }
                DescriptionView::Skeleton(s) => {
                    ids.push((String::from_utf8_lossy(s.name).into_owned(), s.id))
                }
                DescriptionView::Asset(a) => {
                    ids.push((String::from_utf8_lossy(a.name).into_owned(), a.asset_id))
                }
                _ => {}
            }
        }
        let mapped = |s: &[u16]| s.iter().filter(|&&x| x != UNMAPPED).count();
        let chosen = match &self.config.marker_set {
            Some(want) => sets
                .iter()
                .position(|(n, _)| n == want)
                .ok_or(DecodeError::MarkerSetMissing)?,
            None => {
                let best = sets
                    .iter()
                    .enumerate()
                    .max_by_key(|(i, (n, s))| (mapped(s), n != "all", std::cmp::Reverse(*i)))
                    .map(|(i, _)| i);
                match best {
                    Some(i) if mapped(&sets[i].1) > 0 => i,
                    _ => return Err(DecodeError::NoMappedMarkerSet),
                }
            }
        };
        let (name, slots) = sets.swap_remove(chosen);
        if slots.len() > MAX_MARKERS {
            return Err(DecodeError::TooManyMarkers {
                members: slots.len(),
            });
        }
        let model_id = self.config.model_id.or_else(|| {
            ids.iter()
                .find(|(n, _)| *n == name)
                .and_then(|&(_, id)| u16::try_from(id).ok())
        });
        let face = FaceSet {
            name,
            slots,
            model_id,
        };
        if self.face.as_ref() != Some(&face) {
            tracing::info!(
                marker_set = %face.name,
                members = face.slots.len(),
                mapped = face.mapped(),
                model_id = ?face.model_id,
                "face marker set"
            );
            self.face = Some(face);
            self.generation = self.generation.wrapping_add(1);
        }
        Ok(())
    }

    fn frame(
        generation: u32,
        tick_hz: u64,
        src: MarkerSource,
        view: &FrameView<'_>,
        face: &mut FaceSet,
        out: &mut MarkerFrame,
    ) -> Result<(), DecodeError> {
        out.frame = view.frame_number() as u32;
        out.model_generation = generation;
        let s = view.suffix();
        out.source_time = SourceTime {
            timestamp_s: s.timestamp.unwrap_or(f64::NAN),
            mid_exposure_ticks: s.camera_mid_exposure.unwrap_or(0),
            transmit_ticks: s.transmit.unwrap_or(0),
            tick_hz,
        };
        let name = face.name.as_bytes();
        if src != MarkerSource::Labeled {
            if let Some(set) = view.marker_sets().find(|m| m.name == name) {
                for (i, p) in set.markers.iter().enumerate() {
                    let slot = face.slots.get(i).copied().unwrap_or(UNMAPPED);
                    let tracked = p.iter().all(|c| c.is_finite()) && p != [0.0; 3];
                    out.push(Marker {
                        slot,
                        position: p,
                        valid: slot != UNMAPPED && tracked,
                    })?;
                }
            }
        } else {
            for &slot in &face.slots {
                out.push(Marker {
                    slot,
                    position: [f32::NAN; 3],
                    valid: false,
                })?;
            }
        }
        if src == MarkerSource::Both && face.model_id.is_none() {
            face.model_id = view
                .labeled_markers()
                .find(|lm| {
                    let i = usize::from(lm.marker_id()).wrapping_sub(1);
                    out.markers()
                        .get(i)
                        .is_some_and(|m| m.position == lm.position && lm.position != [0.0; 3])
                })
                .map(|lm| lm.model_id());
        }
        if let (true, Some(model)) = (src != MarkerSource::MarkerSet, face.model_id) {
            for lm in view.labeled_markers() {
                if lm.model_id() != model || lm.marker_id() == 0 {
                    continue;
                }
                let i = usize::from(lm.marker_id() - 1);
                let Some(m) = out.markers_mut().get_mut(i) else {
                    continue;
                };
                if lm.occluded() {
                    m.valid = false;
                } else if src == MarkerSource::Labeled {
                    let p = lm.position;
                    m.position = p;
                    m.valid = m.slot != UNMAPPED && p.iter().all(|c| c.is_finite());
                }
            }
        }
        Ok(())
    }
}

impl FrameDecoder for NatNetDecoder {
    type Error = DecodeError;

    fn decode(
        &mut self,
        packet: &[u8],
        _rx: &Received,
        out: &mut MarkerFrame,
    ) -> Result<Decoded, DecodeError> {
        let raw = match Header::parse(packet) {
            Ok((h, _)) => h.id,
            Err(error) => {
                return Err(DecodeError::Wire {
                    message: Header::peek_id(packet).unwrap_or(u16::MAX),
                    error,
                })
            }
        };
        let wire = |error| DecodeError::Wire {
            message: raw,
            error,
        };
        match MessageId::from_u16(raw).map_err(wire)? {
            MessageId::ServerInfo => {
                let info = ServerInfoView::parse(packet).map_err(wire)?;
                let v = info.bitstream_version();
                v.check_supported().map_err(wire)?;
                if self.version != Some(v) {
                    tracing::info!(version = %v, "NatNet server info");
                }
                self.version = Some(v);
                self.tick_hz = info.ext.map(|e| e.high_res_clock_frequency).unwrap_or(0);
                Ok(Decoded::Control)
            }
            MessageId::ModelDef => {
                let v = self
                    .version
                    .ok_or(DecodeError::NoVersion { message: raw })?;
                let view = ModelDefView::parse(packet, v).map_err(wire)?;
                self.model_defs_seen = true;
                self.model_def(&view)?;
                Ok(Decoded::Control)
            }
            MessageId::FrameOfData => {
                let v = self
                    .version
                    .ok_or(DecodeError::NoVersion { message: raw })?;
                let wanted = match self.config.source {
                    MarkerSource::MarkerSet => Sections::MARKER_SETS,
                    MarkerSource::Labeled => Sections::LABELED_MARKERS,
                    MarkerSource::Both => Sections::MARKER_SETS | Sections::LABELED_MARKERS,
                };
                let view = FrameView::parse_with(packet, v, wanted).map_err(wire)?;
                let Some(face) = self.face.as_mut() else {
                    if !self.model_defs_seen {
                        return Ok(Decoded::Unlabeled);
                    }
                    return Err(DecodeError::NoFaceSet {
                        frame: view.frame_number(),
                    });
                };
                let (g, hz, src) = (self.generation, self.tick_hz, self.config.source);
                Self::frame(g, hz, src, &view, face, out)?;
                Ok(Decoded::Frame)
            }
            _ => Ok(Decoded::Control),
        }
    }

    fn reason(&self, error: &DecodeError) -> MalformedReason {
        match error {
            DecodeError::Wire { error, .. } => super::source::malformed_reason(error),
            DecodeError::NoVersion { .. }
            | DecodeError::NoFaceSet { .. }
            | DecodeError::MarkerSetMissing
            | DecodeError::NoMappedMarkerSet
            | DecodeError::TooManyMarkers { .. } => MalformedReason::Unusable,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::PacketKind;
    use crate::wire::natnet::{
        marker_flags, Description, FrameRepr, LabeledMarker, MarkerSet, MarkerSetDesc,
        ModelDefRepr, Name, Sender, ServerExt, ServerInfo,
    };

    const V: Version = Version::new(3, 1);

    fn rig() -> Rig {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        Rig::load(&root.join("configs/rigs/ict.toml")).unwrap()
    }

    fn rx(len: usize) -> Received {
        Received {
            len,
            recv_ns: 1,
            kind: PacketKind::Data,
        }
    }

    fn emit(f: impl Fn(&mut [u8]) -> Result<usize, WireError>) -> Vec<u8> {
        let mut buf = vec![0u8; 65_536];
        let n = f(&mut buf).unwrap();
        buf.truncate(n);
        buf
    }

    fn server_info() -> Vec<u8> {
        let info = ServerInfo {
            sender: Sender::new("Motive", [3, 1, 0, 0]),
            ext: Some(ServerExt {
                high_res_clock_frequency: 1_000_000_000,
                data_port: 1511,
                is_multicast: false,
                multicast_group: [239, 255, 42, 99],
            }),
        };
        emit(|b| info.emit(b))
    }

    /// "Face" members: Face_Chin, an unknown marker, Face_NoseTip; plus an "all" set.
    fn model_def() -> Vec<u8> {
        let defs = ModelDefRepr {
            version: V,
            descriptions: vec![
                Description::MarkerSet(MarkerSetDesc {
                    name: Name::from("all"),
                    marker_names: vec![Name::from("Face_Chin")],
                }),
                Description::MarkerSet(MarkerSetDesc {
                    name: Name::from("Face"),
                    marker_names: vec![
                        Name::from("Face_Chin"),
                        Name::from("Extra"),
                        Name::from("NoseTip"),
                    ],
                }),
            ],
        };
        emit(|b| defs.emit(b))
    }

    fn frame(n: i32, occlude_third: bool) -> Vec<u8> {
        let mut f = FrameRepr::new(V, n);
        f.marker_sets.push(MarkerSet {
            name: Name::from("all"),
            markers: vec![[9.0, 9.0, 9.0]],
        });
        f.marker_sets.push(MarkerSet {
            name: Name::from("Face"),
            markers: vec![[0.1, 1.6, 0.2], [0.0, 0.0, 0.0], [0.3, 1.7, 0.25]],
        });
        for i in 1..=3u32 {
            f.labeled_markers.push(LabeledMarker {
                id: (2 << 16) | i,
                position: if i == 1 {
                    [0.1, 1.6, 0.2]
                } else {
                    [i as f32, 0.0, 0.0]
                },
                size: 0.01,
                params: Some(if occlude_third && i == 3 {
                    marker_flags::OCCLUDED
                } else {
                    0
                }),
                residual: Some(0.0),
            });
        }
        f.suffix.timestamp = Some(n as f64 / 240.0);
        f.suffix.transmit = Some(12345);
        emit(|b| f.emit(b))
    }

    #[test]
    fn learns_version_and_labels_then_decodes_frames() {
        let rig = rig();
        let chin = rig.fp_index("Chin").unwrap() as u16;
        let nose = rig.fp_index("NoseTip").unwrap() as u16;
        let mut d = NatNetDecoder::new(&rig, DecoderConfig::default());
        let mut out = MarkerFrame::default();
        let f = frame(5, false);
        assert_eq!(
            d.decode(&f, &rx(f.len()), &mut out),
            Err(DecodeError::NoVersion { message: 7 })
        );
        let si = server_info();
        assert_eq!(d.decode(&si, &rx(si.len()), &mut out), Ok(Decoded::Control));
        // Valid but not labelable yet: its own outcome, not an error.
        assert_eq!(d.decode(&f, &rx(f.len()), &mut out), Ok(Decoded::Unlabeled));
        // A damaged frame before the model definitions is still an error.
        assert!(matches!(
            d.decode(&f[..f.len() - 3], &rx(f.len() - 3), &mut out),
            Err(DecodeError::Wire { message: 7, .. })
        ));
        let md = model_def();
        assert_eq!(d.decode(&md, &rx(md.len()), &mut out), Ok(Decoded::Control));
        let face = d.face_set().unwrap();
        assert_eq!(face.name, "Face");
        assert_eq!(face.slots, vec![chin, UNMAPPED, nose]);
        assert_eq!(face.model_id, None);
        assert_eq!(d.generation(), 1);
        // Same model definitions again: no new generation.
        d.decode(&md, &rx(md.len()), &mut out).unwrap();
        assert_eq!(d.generation(), 1);

        out.clear();
        assert_eq!(d.decode(&f, &rx(f.len()), &mut out), Ok(Decoded::Frame));
        assert_eq!(out.frame, 5);
        assert_eq!(out.model_generation, 1);
        assert_eq!(out.source_time.transmit_ticks, 12345);
        assert_eq!(out.source_time.tick_hz, 1_000_000_000);
        assert_eq!(out.source_time.timestamp_s, 5.0 / 240.0);
        let m = out.markers();
        assert_eq!(m.len(), 3);
        assert_eq!(
            (m[0].slot, m[0].valid, m[0].position),
            (chin, true, [0.1, 1.6, 0.2])
        );
        assert!(!m[1].valid);
        assert_eq!((m[2].slot, m[2].valid), (nose, true));
        // Model id learnt from the labeled marker that matches its marker-set member.
        assert_eq!(d.face_set().unwrap().model_id, Some(2));

        // Labeled occluded flag overrides the marker-set position (Both).
        let f = frame(6, true);
        out.clear();
        d.decode(&f, &rx(f.len()), &mut out).unwrap();
        assert!(!out.markers()[2].valid);
    }

    #[test]
    fn labeled_source_and_named_set() {
        let rig = rig();
        let cfg = DecoderConfig {
            marker_set: Some("Face".into()),
            source: MarkerSource::Labeled,
            model_id: Some(2),
            ..DecoderConfig::default()
        };
        let mut d = NatNetDecoder::new(&rig, cfg);
        let mut out = MarkerFrame::default();
        for p in [server_info(), model_def()] {
            d.decode(&p, &rx(p.len()), &mut out).unwrap();
        }
        let f = frame(1, true);
        out.clear();
        d.decode(&f, &rx(f.len()), &mut out).unwrap();
        let m = out.markers();
        assert_eq!(m[0].position, [0.1, 1.6, 0.2]);
        assert!(m[0].valid && !m[1].valid && !m[2].valid);

        let mut d = NatNetDecoder::new(
            &rig,
            DecoderConfig {
                marker_set: Some("Nope".into()),
                ..DecoderConfig::default()
            },
        );
        let si = server_info();
        d.decode(&si, &rx(si.len()), &mut out).unwrap();
        let md = model_def();
        assert_eq!(
            d.decode(&md, &rx(md.len()), &mut out),
            Err(DecodeError::MarkerSetMissing)
        );
        // Model definitions came and gave no face set: frames are refused, not "awaiting".
        let f = frame(8, false);
        assert_eq!(
            d.decode(&f, &rx(f.len()), &mut out),
            Err(DecodeError::NoFaceSet { frame: 8 })
        );
    }

    #[test]
    fn garbage_is_an_error_never_a_panic() {
        let rig = rig();
        let mut d = NatNetDecoder::new(
            &rig,
            DecoderConfig {
                fallback_version: Some(V),
                ..DecoderConfig::default()
            },
        );
        let mut out = MarkerFrame::default();
        let md = model_def();
        d.decode(&md, &rx(md.len()), &mut out).unwrap();
        let f = frame(3, false);
        for cut in 0..f.len() {
            out.clear();
            assert!(d.decode(&f[..cut], &rx(cut), &mut out).is_err());
        }
        let mut junk = f.clone();
        for i in 0..junk.len() {
            junk[i] ^= 0x5A;
            out.clear();
            let _ = d.decode(&junk, &rx(junk.len()), &mut out);
            junk[i] ^= 0x5A;
        }
    }
}
