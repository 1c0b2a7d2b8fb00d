//! `NAT_FRAMEOFDATA` (id 7, protocol §4) for every bitstream version from 2.5 to 4.x.
//!
//! **Hot path.** [`FrameOfData::parse`] walks the whole payload once — every count checked
//! against the bytes left, every 4.1+ section byte count cross-checked, the cursor required to end
//! exactly at `4 + nDataBytes` and the end tag required to be 0 — and returns a [`FrameView`]
//! that borrows the datagram. It performs **no heap allocation, takes no lock and makes no
//! system call** (proved by `tests/natnet_noalloc.rs`). The view's section iterators re-decode
//! items lazily with the same functions the validation used, so no accessor can panic.
//!
//! **Set-up / tooling.** [`FrameRepr`] is the owned (Vec-based, `serde::Serialize`) form used by
//! `facebridge inspect --json` and the simulator; its `emit` writes the layout of the version it
//! carries.
//!
//! Version gates (bitstream version, §4.1): rigid-body marker block < 3.0 (ids and sizes ≥ 2.0);
//! rigid-body / labeled-marker `params` ≥ 2.6; residual ≥ 3.0; force plates ≥ 2.9; devices
//! ≥ 2.11 (PacketClient's `minor >= 11 || major > 2`); assets, per-section byte counts and
//! precision timestamps ≥ 4.1; latency < 3.0; timestamp absent in 2.5, `f32` in 2.6, `f64` from
//! 2.7; camera tick timestamps ≥ 3.0.

use core::ops::BitOr;

use super::cursor::{Packed, Quat, Reader, Vec3, Writer};
use super::error::{Error, Section};
use super::header::{self, MessageId, HEADER_LEN};
use super::items::{Items, ReadFn};
use super::Version;
use super::{Name, NEWEST_KNOWN};

/// Which frame sections the caller wants decoded. In 4.1+ streams an unwanted section is
/// jumped over with its byte count without looking inside; before 4.1 there are no byte counts,
/// so every section is walked regardless.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sections(u16);

impl Sections {
    /// Marker sets.
    pub const MARKER_SETS: Sections = Sections(1);
    /// Legacy "other" markers.
    pub const LEGACY_MARKERS: Sections = Sections(1 << 1);
    /// Rigid bodies.
    pub const RIGID_BODIES: Sections = Sections(1 << 2);
    /// Skeletons.
    pub const SKELETONS: Sections = Sections(1 << 3);
    /// Assets (4.1+).
    pub const ASSETS: Sections = Sections(1 << 4);
    /// Labeled markers.
    pub const LABELED_MARKERS: Sections = Sections(1 << 5);
    /// Force plates.
    pub const FORCE_PLATES: Sections = Sections(1 << 6);
    /// Devices.
    pub const DEVICES: Sections = Sections(1 << 7);
    /// Everything.
    pub const ALL: Sections = Sections(0xFF);
    /// Nothing (only frame number and suffix).
    pub const NONE: Sections = Sections(0);

    /// True if every section of `other` is in `self`.
    pub fn contains(self, other: Sections) -> bool {
        self.0 & other.0 == other.0
    }
}

impl BitOr for Sections {
    type Output = Sections;
    fn bitor(self, rhs: Sections) -> Sections {
        Sections(self.0 | rhs.0)
    }
}

/// How a section of a parsed frame was handled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum SectionState {
    /// The section does not exist in this bitstream version.
    Absent,
    /// Fully decoded and validated; its iterator yields every item.
    Parsed,
    /// Jumped over (4.1+) because the caller did not ask for it; its iterator is empty.
    Skipped,
    /// A version newer than [`NEWEST_KNOWN`] whose items did not match the known layout: jumped
    /// over by its byte count (4.1+ tolerance of newer minor versions); its iterator is empty.
    Opaque,
}

/// Where one section of a frame lies and how it was handled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SectionInfo<'a> {
    /// The section's item count as sent.
    pub count: usize,
    /// The 4.1+ byte count, if the version has one.
    pub declared_bytes: Option<usize>,
    /// The bytes of its items.
    pub bytes: &'a [u8],
    /// Absolute datagram offset of `bytes`.
    pub offset: usize,
    /// Handling.
    pub state: SectionState,
}

impl SectionInfo<'_> {
    fn absent() -> Self {
        SectionInfo {
            count: 0,
            declared_bytes: None,
            bytes: &[],
            offset: 0,
            state: SectionState::Absent,
        }
    }
    fn items<'a, T>(&self, v: Version, read: ReadFn<'a, T>) -> Items<'a, T>
    where
        Self: 'a,
    {
        match self.state {
            SectionState::Parsed => Items::new(self.bytes, self.offset, self.count, v, read),
            _ => Items::empty(v, read),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Item views
// ---------------------------------------------------------------------------------------------

/// A marker set in a frame (§4.2): name and marker positions.
#[derive(Debug, Clone, Copy)]
pub struct MarkerSetView<'a> {
    /// Name bytes (Motive appends one named `all`).
    pub name: &'a [u8],
    /// Marker positions.
    pub markers: Packed<'a, Vec3>,
}

fn read_marker_set<'a>(r: &mut Reader<'a>, _v: Version) -> Result<MarkerSetView<'a>, Error> {
    r.section(Section::MarkerSets);
    let name = r.cstr()?;
    let n = r.count(Section::MarkerSetMarkers, 12)?;
    Ok(MarkerSetView {
        name,
        markers: r.packed(n)?,
    })
}

/// The pre-3.0 marker block of a rigid body or bone: three parallel arrays (pitfall 4).
#[derive(Debug, Clone, Copy)]
pub struct RigidBodyMarkersView<'a> {
    /// Positions.
    pub positions: Packed<'a, Vec3>,
    /// Marker ids (2.0 ≤ v < 3.0).
    pub ids: Packed<'a, i32>,
    /// Marker sizes in metres (2.0 ≤ v < 3.0).
    pub sizes: Packed<'a, f32>,
}

/// A rigid body (§4.3), also every skeleton bone.
#[derive(Debug, Clone, Copy)]
pub struct RigidBodyView<'a> {
    /// Streaming id; for bones `(skeletonID << 16) | boneID`.
    pub id: i32,
    /// Position, metres.
    pub position: Vec3,
    /// Orientation (qx, qy, qz, qw).
    pub orientation: Quat,
    /// Marker block (< 3.0 only; empty from 3.0 on).
    pub markers: RigidBodyMarkersView<'a>,
    /// Mean marker error, metres (may be NaN in real data, pitfall 21).
    pub mean_error: f32,
    /// `params` (≥ 2.6): bit 0 = tracking valid.
    pub params: Option<u16>,
}

impl RigidBodyView<'_> {
    /// Tracking-valid flag (≥ 2.6).
    pub fn tracking_valid(&self) -> Option<bool> {
        self.params.map(|p| p & 0x01 != 0)
    }
    /// Owned copy.
    pub fn to_repr(&self) -> RigidBody {
        let m = &self.markers;
        RigidBody {
            id: self.id,
            position: self.position,
            orientation: self.orientation,
            markers: m
                .positions
                .iter()
                .zip(m.ids.iter())
                .zip(m.sizes.iter())
                .map(|((position, id), size)| RigidBodyMarker { position, id, size })
                .collect(),
            mean_error: self.mean_error,
            params: self.params,
        }
    }
}

fn rigid_body_min_len(v: Version) -> usize {
    32 + if v.has_rb_marker_block() { 4 } else { 0 } + 4 + if v.has_rb_params() { 2 } else { 0 }
}

fn read_rigid_body<'a>(r: &mut Reader<'a>, v: Version) -> Result<RigidBodyView<'a>, Error> {
    let section = r.current_section();
    let id = r.i32()?;
    let position = r.vec3()?;
    let orientation = r.quat()?;
    let markers = if v.has_rb_marker_block() {
        let n = r.count(Section::RigidBodyMarkers, 20)?;
        RigidBodyMarkersView {
            positions: r.packed(n)?,
            ids: r.packed(n)?,
            sizes: r.packed(n)?,
        }
    } else {
        RigidBodyMarkersView {
            positions: Packed::empty(),
            ids: Packed::empty(),
            sizes: Packed::empty(),
        }
    };
    r.section(section);
    let mean_error = r.f32()?;
    let params = if v.has_rb_params() {
        Some(r.i16()? as u16)
    } else {
        None
    };
    Ok(RigidBodyView {
        id,
        position,
        orientation,
        markers,
        mean_error,
        params,
    })
}

fn read_bone<'a>(r: &mut Reader<'a>, v: Version) -> Result<RigidBodyView<'a>, Error> {
    r.section(Section::Bones);
    read_rigid_body(r, v)
}

fn read_frame_rigid_body<'a>(r: &mut Reader<'a>, v: Version) -> Result<RigidBodyView<'a>, Error> {
    r.section(Section::RigidBodies);
    read_rigid_body(r, v)
}

/// A skeleton (§4.4, ≥ 2.1): id and bones. Map bones by id, not by index (pitfall 22).
#[derive(Debug, Clone)]
pub struct SkeletonView<'a> {
    /// Skeleton id.
    pub id: i32,
    /// Bones, same record as rigid bodies.
    pub bones: Items<'a, RigidBodyView<'a>>,
}

fn read_skeleton<'a>(r: &mut Reader<'a>, v: Version) -> Result<SkeletonView<'a>, Error> {
    r.section(Section::Skeletons);
    let id = r.i32()?;
    let n = r.count(Section::Bones, rigid_body_min_len(v))?;
    Ok(SkeletonView {
        id,
        bones: Items::walk(r, n, v, read_bone)?,
    })
}

/// A rigid body of an asset (§4.5, 4.1+): 38 bytes.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct AssetRigidBody {
    /// Id.
    pub id: i32,
    /// Position, metres.
    pub position: Vec3,
    /// Orientation (qx, qy, qz, qw).
    pub orientation: Quat,
    /// Mean error, metres.
    pub mean_error: f32,
    /// `params`, bit 0 = tracking valid.
    pub params: u16,
}

fn read_asset_rb<'a>(r: &mut Reader<'a>, _v: Version) -> Result<AssetRigidBody, Error> {
    r.section(Section::AssetRigidBodies);
    Ok(AssetRigidBody {
        id: r.i32()?,
        position: r.vec3()?,
        orientation: r.quat()?,
        mean_error: r.f32()?,
        params: r.i16()? as u16,
    })
}

/// A marker of an asset (§4.5, 4.1+): 26 bytes.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct AssetMarker {
    /// Id.
    pub id: i32,
    /// Position, metres.
    pub position: Vec3,
    /// Size, metres.
    pub size: f32,
    /// `params` flags (§4.7).
    pub params: u16,
    /// Residual, metres per ray.
    pub residual: f32,
}

fn read_asset_marker<'a>(r: &mut Reader<'a>, _v: Version) -> Result<AssetMarker, Error> {
    r.section(Section::AssetMarkers);
    Ok(AssetMarker {
        id: r.i32()?,
        position: r.vec3()?,
        size: r.f32()?,
        params: r.i16()? as u16,
        residual: r.f32()?,
    })
}

/// An asset / trained markerset (§4.5, 4.1+).
#[derive(Debug, Clone)]
pub struct AssetView<'a> {
    /// Asset id.
    pub id: i32,
    /// Its rigid bodies.
    pub rigid_bodies: Items<'a, AssetRigidBody>,
    /// Its markers.
    pub markers: Items<'a, AssetMarker>,
}

fn read_asset<'a>(r: &mut Reader<'a>, v: Version) -> Result<AssetView<'a>, Error> {
    r.section(Section::Assets);
    let id = r.i32()?;
    let n = r.count(Section::AssetRigidBodies, 38)?;
    let rigid_bodies = Items::walk(r, n, v, read_asset_rb)?;
    let n = r.count(Section::AssetMarkers, 26)?;
    let markers = Items::walk(r, n, v, read_asset_marker)?;
    Ok(AssetView {
        id,
        rigid_bodies,
        markers,
    })
}

/// Labeled-marker `params` bits (§4.7).
pub mod marker_flags {
    /// Not visible this frame.
    pub const OCCLUDED: u16 = 0x01;
    /// Solved from the point cloud.
    pub const POINT_CLOUD_SOLVED: u16 = 0x02;
    /// Solved from the model ("ModelFilled").
    pub const MODEL_SOLVED: u16 = 0x04;
    /// Belongs to an asset in the stream (3.0+).
    pub const HAS_MODEL: u16 = 0x08;
    /// Unlabeled, has a point-cloud id (3.0+).
    pub const UNLABELED: u16 = 0x10;
    /// Actively labeled LED marker (3.0+).
    pub const ACTIVE: u16 = 0x20;
    /// Established (NatNet 4.x headers).
    pub const ESTABLISHED: u16 = 0x40;
    /// Measurement (NatNet 4.x headers).
    pub const MEASUREMENT: u16 = 0x80;
}

/// A labeled marker (§4.6, ≥ 2.3). Small and `Copy`: used as both view and repr.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct LabeledMarker {
    /// Raw id: model in the high 16 bits, marker in the low 16 (unsigned halves, pitfall 19).
    pub id: u32,
    /// Position, metres.
    pub position: Vec3,
    /// Size, metres.
    pub size: f32,
    /// `params` flags (≥ 2.6), see [`marker_flags`].
    pub params: Option<u16>,
    /// Residual, metres per ray (≥ 3.0; pitfall 15).
    pub residual: Option<f32>,
}

impl LabeledMarker {
    /// Model (asset / rigid body streaming id); 0 for unlabeled markers — and for every marker
    /// of Motive 1.5–1.7, which sent plain ids.
    pub fn model_id(&self) -> u16 {
        (self.id >> 16) as u16
    }
    /// Marker index within the model (1-based), or the point-cloud id if unlabeled.
    pub fn marker_id(&self) -> u16 {
        (self.id & 0xFFFF) as u16
    }
    fn flag(&self, bit: u16) -> bool {
        self.params.is_some_and(|p| p & bit != 0)
    }
    /// Occluded bit (false if the version has no params).
    pub fn occluded(&self) -> bool {
        self.flag(marker_flags::OCCLUDED)
    }
    /// Point-cloud-solved bit.
    pub fn point_cloud_solved(&self) -> bool {
        self.flag(marker_flags::POINT_CLOUD_SOLVED)
    }
    /// Model-solved bit.
    pub fn model_solved(&self) -> bool {
        self.flag(marker_flags::MODEL_SOLVED)
    }
    /// Has-model bit.
    pub fn has_model(&self) -> bool {
        self.flag(marker_flags::HAS_MODEL)
    }
    /// Unlabeled bit.
    pub fn unlabeled(&self) -> bool {
        self.flag(marker_flags::UNLABELED)
    }
    /// Active-marker bit.
    pub fn active(&self) -> bool {
        self.flag(marker_flags::ACTIVE)
    }
}

fn labeled_marker_len(v: Version) -> usize {
    20 + if v.has_marker_params() { 2 } else { 0 } + if v.has_residual() { 4 } else { 0 }
}

fn read_labeled_marker<'a>(r: &mut Reader<'a>, v: Version) -> Result<LabeledMarker, Error> {
    r.section(Section::LabeledMarkers);
    Ok(LabeledMarker {
        id: r.i32()? as u32,
        position: r.vec3()?,
        size: r.f32()?,
        params: if v.has_marker_params() {
            Some(r.i16()? as u16)
        } else {
            None
        },
        residual: if v.has_residual() {
            Some(r.f32()?)
        } else {
            None
        },
    })
}

/// A force plate or device sample bundle (§4.6 AnalogBundle; ≥ 2.9 / ≥ 2.11).
#[derive(Debug, Clone)]
pub struct AnalogBundleView<'a> {
    /// Plate / device id.
    pub id: i32,
    /// Per channel, its samples for this mocap frame.
    pub channels: Items<'a, Packed<'a, f32>>,
}

fn read_channel<'a>(r: &mut Reader<'a>, _v: Version) -> Result<Packed<'a, f32>, Error> {
    let n = r.count(Section::ChannelFrames, 4)?;
    r.packed(n)
}

fn read_bundle<'a>(r: &mut Reader<'a>, v: Version) -> Result<AnalogBundleView<'a>, Error> {
    let section = r.current_section();
    let id = r.i32()?;
    let n = r.count(Section::Channels, 4)?;
    let channels = Items::walk(r, n, v, read_channel)?;
    r.section(section);
    Ok(AnalogBundleView { id, channels })
}

fn read_force_plate<'a>(r: &mut Reader<'a>, v: Version) -> Result<AnalogBundleView<'a>, Error> {
    r.section(Section::ForcePlates);
    read_bundle(r, v)
}

fn read_device<'a>(r: &mut Reader<'a>, v: Version) -> Result<AnalogBundleView<'a>, Error> {
    r.section(Section::Devices);
    read_bundle(r, v)
}

fn read_legacy_marker<'a>(r: &mut Reader<'a>, _v: Version) -> Result<Vec3, Error> {
    r.vec3()
}

/// SMPTE timecode fields (§4.8).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Timecode {
    /// Packed `hh:mm:ss:ff`, one byte each from the top.
    pub timecode: u32,
    /// Sub-frame.
    pub subframe: u32,
}

impl Timecode {
    /// (hours, minutes, seconds, frames).
    pub fn hmsf(&self) -> (u8, u8, u8, u8) {
        let [h, m, s, f] = self.timecode.to_be_bytes();
        (h, m, s, f)
    }
}

/// Frame `params` bits (§4.7, NatNetTypes 4.3 — not PacketClient 4.3's contradictory masks).
pub mod frame_flags {
    /// Motive is recording (2.6+).
    pub const RECORDING: u16 = 0x01;
    /// Tracked models changed: re-request the model definitions (2.6+).
    pub const MODELS_CHANGED: u16 = 0x02;
    /// Edit / playback mode (4.0+).
    pub const EDIT_MODE: u16 = 0x04;
    /// Bitstream version changed (4.1+).
    pub const BITSTREAM_CHANGED: u16 = 0x08;
}

/// The frame suffix (§4.8). Absent fields are `None`.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct FrameSuffix {
    /// Pre-3.0 `fLatency` (not a latency in Motive 1.5–1.9, pitfall 16).
    pub latency: Option<f32>,
    /// Timecode and sub-frame.
    pub timecode: u32,
    /// Timecode sub-frame.
    pub timecode_subframe: u32,
    /// Seconds since Motive started: absent in 2.5, `f32` in 2.6 (widened), `f64` from 2.7.
    pub timestamp: Option<f64>,
    /// Camera mid-exposure time, server ticks (3.0+).
    pub camera_mid_exposure: Option<u64>,
    /// Camera data received, server ticks (3.0+).
    pub camera_data_received: Option<u64>,
    /// Transmit time, server ticks (3.0+).
    pub transmit: Option<u64>,
    /// Precision (e.g. PTP) timestamp seconds (4.1+).
    pub precision_timestamp_secs: Option<u32>,
    /// Precision timestamp fractional seconds (4.1+).
    pub precision_timestamp_frac: Option<u32>,
    /// Frame `params` (2.6+), see [`frame_flags`].
    pub params: Option<u16>,
}

impl FrameSuffix {
    /// The timecode pair.
    pub fn timecode(&self) -> Timecode {
        Timecode {
            timecode: self.timecode,
            subframe: self.timecode_subframe,
        }
    }
    /// True if the models-changed bit is set (re-request model definitions).
    pub fn models_changed(&self) -> bool {
        self.params
            .is_some_and(|p| p & frame_flags::MODELS_CHANGED != 0)
    }
    /// True if the recording bit is set.
    pub fn recording(&self) -> bool {
        self.params.is_some_and(|p| p & frame_flags::RECORDING != 0)
    }
    /// True if the bitstream-changed bit is set.
    pub fn bitstream_changed(&self) -> bool {
        self.params
            .is_some_and(|p| p & frame_flags::BITSTREAM_CHANGED != 0)
    }
    /// `(transmit − data received, transmit − mid-exposure)` in seconds, given the server's
    /// `HighResClockFrequency` — the "software" and "system" latencies SampleClient prints (§4.8).
    pub fn latencies(&self, clock_frequency: u64) -> Option<(f64, f64)> {
        let f = clock_frequency as f64;
        if f == 0.0 {
            return None;
        }
        let t = self.transmit?;
        let sw = t.checked_sub(self.camera_data_received?)? as f64 / f;
        let sys = t.checked_sub(self.camera_mid_exposure?)? as f64 / f;
        Some((sw, sys))
    }
}

fn read_suffix(r: &mut Reader<'_>, v: Version) -> Result<FrameSuffix, Error> {
    r.section(Section::Suffix);
    let mut s = FrameSuffix {
        latency: if v.has_latency() {
            Some(r.f32()?)
        } else {
            None
        },
        timecode: r.u32()?,
        timecode_subframe: r.u32()?,
        ..FrameSuffix::default()
    };
    s.timestamp = match v.timestamp_size() {
        0 => None,
        4 => Some(f64::from(r.f32()?)),
        _ => Some(r.f64()?),
    };
    if v.has_tick_timestamps() {
        s.camera_mid_exposure = Some(r.u64()?);
        s.camera_data_received = Some(r.u64()?);
        s.transmit = Some(r.u64()?);
    }
    if v.has_precision_timestamp() {
        s.precision_timestamp_secs = Some(r.u32()?);
        s.precision_timestamp_frac = Some(r.u32()?);
    }
    let tail = if v.has_frame_params() { 6 } else { 4 };
    if v > NEWEST_KNOWN && r.remaining() > tail {
        // A newer 4.x minor may append suffix fields; params and the end tag stay last (§4.8).
        r.bytes(r.remaining() - tail)?;
    }
    if v.has_frame_params() {
        s.params = Some(r.i16()? as u16);
    }
    let at = r.at();
    let tag = r.i32()?;
    if tag != 0 {
        return Err(Error::BadEndTag { at, tag });
    }
    r.finish()?;
    Ok(s)
}

// ---------------------------------------------------------------------------------------------
// The frame view
// ---------------------------------------------------------------------------------------------

/// Namespace of the frame parser (see [`FrameView`]).
#[derive(Debug, Clone, Copy)]
pub struct FrameOfData;

impl FrameOfData {
    /// Parses and validates a whole `NAT_FRAMEOFDATA` datagram (header included) with the
    /// server's bitstream `version` (from `NAT_SERVERINFO`). Does not allocate.
    pub fn parse(datagram: &[u8], version: Version) -> Result<FrameView<'_>, Error> {
        FrameView::parse_with(datagram, version, Sections::ALL)
    }

    /// Like [`FrameOfData::parse`], but in 4.1+ streams jumps over the sections not in `wanted`.
    pub fn parse_with(
        datagram: &[u8],
        version: Version,
        wanted: Sections,
    ) -> Result<FrameView<'_>, Error> {
        FrameView::parse_with(datagram, version, wanted)
    }

    /// The frame `params` word without decoding the frame (≥ 2.6: params and the end tag are
    /// always the last 6 bytes, the PacketClient 4.3 trick), e.g. to spot "models changed" fast.
    pub fn peek_params(datagram: &[u8], version: Version) -> Option<u16> {
        if !version.has_frame_params()
            || Header::peek_id(datagram)? != MessageId::FrameOfData.as_u16()
        {
            return None;
        }
        let at = datagram.len().checked_sub(6)?.max(HEADER_LEN);
        let b = datagram.get(at..at + 2)?;
        Some(u16::from_le_bytes([*b.first()?, *b.get(1)?]))
    }
}

use super::header::Header;

/// A validated, borrowed frame of data. Cheap to copy; all accessors are infallible.
#[derive(Debug, Clone, Copy)]
pub struct FrameView<'a> {
    version: Version,
    frame_number: i32,
    marker_sets: SectionInfo<'a>,
    legacy_markers: SectionInfo<'a>,
    rigid_bodies: SectionInfo<'a>,
    skeletons: SectionInfo<'a>,
    assets: SectionInfo<'a>,
    labeled_markers: SectionInfo<'a>,
    force_plates: SectionInfo<'a>,
    devices: SectionInfo<'a>,
    suffix: FrameSuffix,
}

struct SectionSpec<'a, T> {
    section: Section,
    flag: Sections,
    min_item: usize,
    read: ReadFn<'a, T>,
}

fn read_section<'a, T>(
    r: &mut Reader<'a>,
    v: Version,
    wanted: Sections,
    spec: SectionSpec<'a, T>,
) -> Result<SectionInfo<'a>, Error> {
    let count = r.count(spec.section, spec.min_item)?;
    if !v.has_section_sizes() {
        let offset = r.at();
        Items::walk(r, count, v, spec.read)?;
        let bytes = r.consumed_since(offset, r.at() - offset)?;
        return Ok(SectionInfo {
            count,
            declared_bytes: None,
            bytes,
            offset,
            state: SectionState::Parsed,
        });
    }
    let size_at = r.at();
    let declared = r.i32()?;
    let bad = Error::BadCount {
        section: spec.section,
        at: size_at,
        count: i64::from(declared),
    };
    let declared_len = usize::try_from(declared).map_err(|_| bad)?;
    if declared_len > r.remaining() {
        return Err(Error::Truncated {
            section: spec.section,
            at: r.at(),
            need: declared_len,
        });
    }
    let offset = r.at();
    let mut section_reader = r.clone();
    let bytes = r.bytes(declared_len)?;
    let state = if !wanted.contains(spec.flag) {
        SectionState::Skipped
    } else {
        match Items::walk(&mut section_reader, count, v, spec.read) {
            Ok(_) if section_reader.at() - offset == declared_len => SectionState::Parsed,
            _ if v > NEWEST_KNOWN => SectionState::Opaque,
            Ok(_) => {
                return Err(Error::SectionSizeMismatch {
                    section: spec.section,
                    at: size_at,
                    declared: i64::from(declared),
                    actual: section_reader.at() - offset,
                })
            }
            Err(e) => return Err(e),
        }
    };
    Ok(SectionInfo {
        count,
        declared_bytes: Some(declared_len),
        bytes,
        offset,
        state,
    })
}

impl<'a> FrameView<'a> {
    /// See [`FrameOfData::parse`].
    pub fn parse(datagram: &'a [u8], version: Version) -> Result<Self, Error> {
        Self::parse_with(datagram, version, Sections::ALL)
    }

    /// See [`FrameOfData::parse_with`].
    pub fn parse_with(datagram: &'a [u8], v: Version, wanted: Sections) -> Result<Self, Error> {
        v.check_supported()?;
        let payload = header::expect(datagram, MessageId::FrameOfData)?;
        let mut r = Reader::new(payload, HEADER_LEN, Section::FrameNumber);
        let frame_number = r.i32()?;
        let marker_sets = read_section(
            &mut r,
            v,
            wanted,
            SectionSpec {
                section: Section::MarkerSets,
                flag: Sections::MARKER_SETS,
                min_item: 5,
                read: read_marker_set,
            },
        )?;
        let legacy_markers = read_section(
            &mut r,
            v,
            wanted,
            SectionSpec {
                section: Section::LegacyMarkers,
                flag: Sections::LEGACY_MARKERS,
                min_item: 12,
                read: read_legacy_marker,
            },
        )?;
        let rigid_bodies = read_section(
            &mut r,
            v,
            wanted,
            SectionSpec {
                section: Section::RigidBodies,
                flag: Sections::RIGID_BODIES,
                min_item: rigid_body_min_len(v),
                read: read_frame_rigid_body,
            },
        )?;
        let skeletons = read_section(
            &mut r,
            v,
            wanted,
            SectionSpec {
                section: Section::Skeletons,
                flag: Sections::SKELETONS,
                min_item: 8,
                read: read_skeleton,
            },
        )?;
        let assets = if v.has_assets() {
            read_section(
                &mut r,
                v,
                wanted,
                SectionSpec {
                    section: Section::Assets,
                    flag: Sections::ASSETS,
                    min_item: 12,
                    read: read_asset,
                },
            )?
        } else {
            SectionInfo::absent()
        };
        let labeled_markers = read_section(
            &mut r,
            v,
            wanted,
            SectionSpec {
                section: Section::LabeledMarkers,
                flag: Sections::LABELED_MARKERS,
                min_item: labeled_marker_len(v),
                read: read_labeled_marker,
            },
        )?;
        let force_plates = if v.has_force_plates() {
            read_section(
                &mut r,
                v,
                wanted,
                SectionSpec {
                    section: Section::ForcePlates,
                    flag: Sections::FORCE_PLATES,
                    min_item: 8,
                    read: read_force_plate,
                },
            )?
        } else {
            SectionInfo::absent()
        };
        let devices = if v.has_devices() {
            read_section(
                &mut r,
                v,
                wanted,
                SectionSpec {
                    section: Section::Devices,
                    flag: Sections::DEVICES,
                    min_item: 8,
                    read: read_device,
                },
            )?
        } else {
            SectionInfo::absent()
        };
        let suffix = read_suffix(&mut r, v)?;
        Ok(FrameView {
            version: v,
            frame_number,
            marker_sets,
            legacy_markers,
            rigid_bodies,
            skeletons,
            assets,
            labeled_markers,
            force_plates,
            devices,
            suffix,
        })
    }

    /// The bitstream version the frame was decoded with.
    pub fn version(&self) -> Version {
        self.version
    }
    /// Frame number.
    pub fn frame_number(&self) -> i32 {
        self.frame_number
    }
    /// Marker sets.
    pub fn marker_sets(&self) -> Items<'a, MarkerSetView<'a>> {
        self.marker_sets.items(self.version, read_marker_set)
    }
    /// Legacy "other" markers (meaning changed over versions, pitfall 20: prefer labeled markers).
    pub fn legacy_markers(&self) -> Packed<'a, Vec3> {
        match self.legacy_markers.state {
            SectionState::Parsed => Packed::new(self.legacy_markers.bytes),
            _ => Packed::empty(),
        }
    }
    /// Rigid bodies.
    pub fn rigid_bodies(&self) -> Items<'a, RigidBodyView<'a>> {
        self.rigid_bodies.items(self.version, read_frame_rigid_body)
    }
    /// Skeletons.
    pub fn skeletons(&self) -> Items<'a, SkeletonView<'a>> {
        self.skeletons.items(self.version, read_skeleton)
    }
    /// Assets (4.1+; empty before).
    pub fn assets(&self) -> Items<'a, AssetView<'a>> {
        self.assets.items(self.version, read_asset)
    }
    /// Labeled markers.
    pub fn labeled_markers(&self) -> Items<'a, LabeledMarker> {
        self.labeled_markers
            .items(self.version, read_labeled_marker)
    }
    /// Force plates (2.9+).
    pub fn force_plates(&self) -> Items<'a, AnalogBundleView<'a>> {
        self.force_plates.items(self.version, read_force_plate)
    }
    /// Devices (2.11/3.0+).
    pub fn devices(&self) -> Items<'a, AnalogBundleView<'a>> {
        self.devices.items(self.version, read_device)
    }
    /// Suffix: timecode, timestamps, params.
    pub fn suffix(&self) -> &FrameSuffix {
        &self.suffix
    }
    /// Where a section lies and how it was handled (`Section::MarkerSets`, `LegacyMarkers`,
    /// `RigidBodies`, `Skeletons`, `Assets`, `LabeledMarkers`, `ForcePlates`, `Devices`).
    pub fn section(&self, section: Section) -> SectionInfo<'a> {
        match section {
            Section::MarkerSets => self.marker_sets,
            Section::LegacyMarkers => self.legacy_markers,
            Section::RigidBodies => self.rigid_bodies,
            Section::Skeletons => self.skeletons,
            Section::Assets => self.assets,
            Section::LabeledMarkers => self.labeled_markers,
            Section::ForcePlates => self.force_plates,
            Section::Devices => self.devices,
            _ => SectionInfo::absent(),
        }
    }

    /// Owned copy (allocates; not for the hot path).
    pub fn to_repr(&self) -> FrameRepr {
        FrameRepr {
            version: self.version,
            frame_number: self.frame_number,
            marker_sets: self
                .marker_sets()
                .map(|m| MarkerSet {
                    name: Name::from(m.name),
                    markers: m.markers.iter().collect(),
                })
                .collect(),
            legacy_markers: self.legacy_markers().iter().collect(),
            rigid_bodies: self.rigid_bodies().map(|rb| rb.to_repr()).collect(),
            skeletons: self
                .skeletons()
                .map(|s| Skeleton {
                    id: s.id,
                    bones: s.bones.map(|b| b.to_repr()).collect(),
                })
                .collect(),
            assets: self
                .assets()
                .map(|a| Asset {
                    id: a.id,
                    rigid_bodies: a.rigid_bodies.collect(),
                    markers: a.markers.collect(),
                })
                .collect(),
            labeled_markers: self.labeled_markers().collect(),
            force_plates: self.force_plates().map(|b| b.to_repr()).collect(),
            devices: self.devices().map(|b| b.to_repr()).collect(),
            suffix: self.suffix,
        }
    }
}

impl AnalogBundleView<'_> {
    /// Owned copy.
    pub fn to_repr(&self) -> AnalogBundle {
        AnalogBundle {
            id: self.id,
            channels: self.channels.clone().map(|c| c.iter().collect()).collect(),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Owned representation
// ---------------------------------------------------------------------------------------------

/// Owned marker set.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct MarkerSet {
    /// Name.
    pub name: Name,
    /// Positions.
    pub markers: Vec<Vec3>,
}

/// One marker of a pre-3.0 rigid-body marker block.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct RigidBodyMarker {
    /// Position.
    pub position: Vec3,
    /// Id.
    pub id: i32,
    /// Size, metres.
    pub size: f32,
}

/// Owned rigid body / bone.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RigidBody {
    /// Streaming id.
    pub id: i32,
    /// Position.
    pub position: Vec3,
    /// Orientation (qx, qy, qz, qw).
    pub orientation: Quat,
    /// Pre-3.0 marker block (ignored by `emit` from 3.0 on).
    pub markers: Vec<RigidBodyMarker>,
    /// Mean error.
    pub mean_error: f32,
    /// `params` (≥ 2.6; `None` is emitted as 0).
    pub params: Option<u16>,
}

/// Owned skeleton.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Skeleton {
    /// Id.
    pub id: i32,
    /// Bones.
    pub bones: Vec<RigidBody>,
}

/// Owned asset (4.1+).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Asset {
    /// Id.
    pub id: i32,
    /// Rigid bodies.
    pub rigid_bodies: Vec<AssetRigidBody>,
    /// Markers.
    pub markers: Vec<AssetMarker>,
}

/// Owned force plate / device bundle.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct AnalogBundle {
    /// Id.
    pub id: i32,
    /// Samples per channel.
    pub channels: Vec<Vec<f32>>,
}

/// Owned frame of data, carrying the bitstream version it is (de)serialized with.
///
/// `emit` writes exactly the fields `version` has: sections and fields the version lacks are
/// not written (assets before 4.1, the RB marker block from 3.0 …), fields it has but that are
/// `None` are written as 0. Hence `parse(emit(r)) == r` for every `r` that is consistent with
/// its version (which `parse` always produces).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FrameRepr {
    /// Bitstream version.
    pub version: Version,
    /// Frame number.
    pub frame_number: i32,
    /// Marker sets.
    pub marker_sets: Vec<MarkerSet>,
    /// Legacy "other" markers.
    pub legacy_markers: Vec<Vec3>,
    /// Rigid bodies.
    pub rigid_bodies: Vec<RigidBody>,
    /// Skeletons.
    pub skeletons: Vec<Skeleton>,
    /// Assets (4.1+).
    pub assets: Vec<Asset>,
    /// Labeled markers.
    pub labeled_markers: Vec<LabeledMarker>,
    /// Force plates (2.9+).
    pub force_plates: Vec<AnalogBundle>,
    /// Devices (2.11/3.0+).
    pub devices: Vec<AnalogBundle>,
    /// Suffix.
    pub suffix: FrameSuffix,
}

fn write_section<T>(
    w: &mut Writer<'_>,
    v: Version,
    section: Section,
    items: &[T],
    mut each: impl FnMut(&mut Writer<'_>, &T) -> Result<(), Error>,
) -> Result<(), Error> {
    w.count(section, items.len())?;
    let size_at = if v.has_section_sizes() {
        Some(w.begin_size()?)
    } else {
        None
    };
    for item in items {
        each(w, item)?;
    }
    match size_at {
        Some(at) => w.end_size(section, at),
        None => Ok(()),
    }
}

fn write_rigid_body(
    w: &mut Writer<'_>,
    v: Version,
    section: Section,
    rb: &RigidBody,
) -> Result<(), Error> {
    w.i32(rb.id)?;
    w.vec3(&rb.position)?;
    w.quat(&rb.orientation)?;
    if v.has_rb_marker_block() {
        w.count(section, rb.markers.len())?;
        rb.markers.iter().try_for_each(|m| w.vec3(&m.position))?;
        rb.markers.iter().try_for_each(|m| w.i32(m.id))?;
        rb.markers.iter().try_for_each(|m| w.f32(m.size))?;
    }
    w.f32(rb.mean_error)?;
    if v.has_rb_params() {
        w.u16(rb.params.unwrap_or(0))?;
    }
    Ok(())
}

fn write_bundle(w: &mut Writer<'_>, b: &AnalogBundle) -> Result<(), Error> {
    w.i32(b.id)?;
    w.count(Section::Channels, b.channels.len())?;
    for c in &b.channels {
        w.count(Section::ChannelFrames, c.len())?;
        c.iter().try_for_each(|&x| w.f32(x))?;
    }
    Ok(())
}

impl FrameRepr {
    /// An empty frame for `version`, with the suffix fields that version has set to 0.
    pub fn new(version: Version, frame_number: i32) -> Self {
        FrameRepr {
            version,
            frame_number,
            marker_sets: Vec::new(),
            legacy_markers: Vec::new(),
            rigid_bodies: Vec::new(),
            skeletons: Vec::new(),
            assets: Vec::new(),
            labeled_markers: Vec::new(),
            force_plates: Vec::new(),
            devices: Vec::new(),
            suffix: FrameSuffix::zero(version),
        }
    }

    /// Parses a whole datagram into the owned form (allocates).
    pub fn parse(datagram: &[u8], version: Version) -> Result<Self, Error> {
        Ok(FrameView::parse(datagram, version)?.to_repr())
    }

    fn write_payload(&self, w: &mut Writer<'_>) -> Result<(), Error> {
        let v = self.version;
        v.check_supported()?;
        w.i32(self.frame_number)?;
        write_section(w, v, Section::MarkerSets, &self.marker_sets, |w, m| {
            w.cstr(Section::MarkerSets, m.name.as_bytes())?;
            w.count(Section::MarkerSetMarkers, m.markers.len())?;
            m.markers.iter().try_for_each(|p| w.vec3(p))
        })?;
        write_section(
            w,
            v,
            Section::LegacyMarkers,
            &self.legacy_markers,
            |w, p| w.vec3(p),
        )?;
        write_section(w, v, Section::RigidBodies, &self.rigid_bodies, |w, rb| {
            write_rigid_body(w, v, Section::RigidBodyMarkers, rb)
        })?;
        write_section(w, v, Section::Skeletons, &self.skeletons, |w, s| {
            w.i32(s.id)?;
            w.count(Section::Bones, s.bones.len())?;
            s.bones
                .iter()
                .try_for_each(|b| write_rigid_body(w, v, Section::RigidBodyMarkers, b))
        })?;
        if v.has_assets() {
            write_section(w, v, Section::Assets, &self.assets, |w, a| {
                w.i32(a.id)?;
                w.count(Section::AssetRigidBodies, a.rigid_bodies.len())?;
                for rb in &a.rigid_bodies {
                    w.i32(rb.id)?;
                    w.vec3(&rb.position)?;
                    w.quat(&rb.orientation)?;
                    w.f32(rb.mean_error)?;
                    w.u16(rb.params)?;
                }
                w.count(Section::AssetMarkers, a.markers.len())?;
                for m in &a.markers {
                    w.i32(m.id)?;
                    w.vec3(&m.position)?;
                    w.f32(m.size)?;
                    w.u16(m.params)?;
                    w.f32(m.residual)?;
                }
                Ok(())
            })?;
        }
        write_section(
            w,
            v,
            Section::LabeledMarkers,
            &self.labeled_markers,
            |w, m| {
                w.u32(m.id)?;
                w.vec3(&m.position)?;
                w.f32(m.size)?;
                if v.has_marker_params() {
                    w.u16(m.params.unwrap_or(0))?;
                }
                if v.has_residual() {
                    w.f32(m.residual.unwrap_or(0.0))?;
                }
                Ok(())
            },
        )?;
        if v.has_force_plates() {
            write_section(w, v, Section::ForcePlates, &self.force_plates, write_bundle)?;
        }
        if v.has_devices() {
            write_section(w, v, Section::Devices, &self.devices, write_bundle)?;
        }
        let s = &self.suffix;
        if v.has_latency() {
            w.f32(s.latency.unwrap_or(0.0))?;
        }
        w.u32(s.timecode)?;
        w.u32(s.timecode_subframe)?;
        match v.timestamp_size() {
            0 => {}
            4 => w.f32(s.timestamp.unwrap_or(0.0) as f32)?,
            _ => w.f64(s.timestamp.unwrap_or(0.0))?,
        }
        if v.has_tick_timestamps() {
            w.u64(s.camera_mid_exposure.unwrap_or(0))?;
            w.u64(s.camera_data_received.unwrap_or(0))?;
            w.u64(s.transmit.unwrap_or(0))?;
        }
        if v.has_precision_timestamp() {
            w.u32(s.precision_timestamp_secs.unwrap_or(0))?;
            w.u32(s.precision_timestamp_frac.unwrap_or(0))?;
        }
        if v.has_frame_params() {
            w.u16(s.params.unwrap_or(0))?;
        }
        w.i32(0)
    }

    /// Bytes [`FrameRepr::emit`] writes.
    pub fn buffer_len(&self) -> usize {
        header::message_len(|w| self.write_payload(w))
    }

    /// Writes the whole datagram in `self.version`'s layout; returns its length.
    pub fn emit(&self, buf: &mut [u8]) -> Result<usize, Error> {
        header::emit_message(buf, MessageId::FrameOfData, |w| self.write_payload(w))
    }
}

impl FrameSuffix {
    /// A suffix with every field `version` has set to zero and the others `None`.
    pub fn zero(v: Version) -> Self {
        let some_if = |b: bool| if b { Some(0u64) } else { None };
        let ticks = some_if(v.has_tick_timestamps());
        let precision = if v.has_precision_timestamp() {
            Some(0)
        } else {
            None
        };
        FrameSuffix {
            latency: if v.has_latency() { Some(0.0) } else { None },
            timecode: 0,
            timecode_subframe: 0,
            timestamp: if v.timestamp_size() > 0 {
                Some(0.0)
            } else {
                None
            },
            camera_mid_exposure: ticks,
            camera_data_received: ticks,
            transmit: ticks,
            precision_timestamp_secs: precision,
            precision_timestamp_frac: precision,
            params: if v.has_frame_params() { Some(0) } else { None },
        }
    }
}
