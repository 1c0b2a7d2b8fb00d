//! `NAT_MODELDEF` (id 5, protocol §5): marker sets, rigid bodies, skeletons, force plates,
//! devices, cameras and assets, as each bitstream version has them.
//!
//! Model definitions are requested at start-up and again when a frame sets "models changed",
//! so they are off the hot path; still, [`ModelDefView::parse`] validates without allocating,
//! exactly like frames, and [`ModelDefRepr`] is the owned form.
//!
//! Version rules: rigid-body descriptions carry marker positions and required active labels
//! from 3.0 (also inside skeletons — PacketClient 3.0/3.1 get that wrong, pitfall 5), marker
//! names from 4.0, a rotation offset from 4.2; force plate and device layouts are known from
//! 3.0; assets exist from 4.1; from 4.1 every description is preceded by its byte size, which
//! is cross-checked and lets unknown types be skipped (before 4.1 an unknown type stops the
//! parse with [`Error::UnknownDescription`], as PacketClient does). Cameras (type 5) appear in
//! 3.0 streams from Motive 2.x although the 3.x SDK headers do not list them (pitfall 17).

use super::cursor::{Name, Packed, Quat, Reader, Vec3, Writer};
use super::error::{Error, Section};
use super::header::{self, MessageId, HEADER_LEN};
use super::items::Items;
use super::{Version, NEWEST_KNOWN};

/// Description type codes (`eDataDescriptions`).
pub mod description_type {
    /// Marker set.
    pub const MARKER_SET: i32 = 0;
    /// Rigid body.
    pub const RIGID_BODY: i32 = 1;
    /// Skeleton.
    pub const SKELETON: i32 = 2;
    /// Force plate.
    pub const FORCE_PLATE: i32 = 3;
    /// Device.
    pub const DEVICE: i32 = 4;
    /// Camera.
    pub const CAMERA: i32 = 5;
    /// Asset (trained markerset, 4.1+).
    pub const ASSET: i32 = 6;
}

/// Iterator over names (`count × cstr`).
pub type Names<'a> = Items<'a, &'a [u8]>;

fn read_name<'a>(r: &mut Reader<'a>, _v: Version) -> Result<&'a [u8], Error> {
    r.cstr()
}

fn read_names<'a>(r: &mut Reader<'a>, v: Version, section: Section) -> Result<Names<'a>, Error> {
    let n = r.count(section, 1)?;
    Items::walk(r, n, v, read_name)
}

/// Marker set description: name and member names.
#[derive(Debug, Clone)]
pub struct MarkerSetDescView<'a> {
    /// Name.
    pub name: &'a [u8],
    /// Marker names.
    pub marker_names: Names<'a>,
}

/// Rigid body description (also each skeleton bone and asset rigid body).
#[derive(Debug, Clone)]
pub struct RigidBodyDescView<'a> {
    /// Name.
    pub name: &'a [u8],
    /// Streaming id (bone index for bones).
    pub id: i32,
    /// Parent id (−1 for none; 0 for a skeleton's root bone).
    pub parent_id: i32,
    /// Position offset from the parent.
    pub offset: Vec3,
    /// Rotation offset (4.2+).
    pub rotation_offset: Option<Quat>,
    /// Marker positions in the body frame (3.0+).
    pub marker_positions: Packed<'a, Vec3>,
    /// Required active labels (3.0+, 0 = not specified).
    pub marker_required_labels: Packed<'a, i32>,
    /// Marker names (4.0+; empty before).
    pub marker_names: Names<'a>,
}

fn read_rb_desc<'a>(r: &mut Reader<'a>, v: Version) -> Result<RigidBodyDescView<'a>, Error> {
    let section = r.current_section();
    let name = r.cstr()?;
    let id = r.i32()?;
    let parent_id = r.i32()?;
    let offset = r.vec3()?;
    let rotation_offset = if v.has_rotation_offset() {
        Some(r.quat()?)
    } else {
        None
    };
    let (marker_positions, marker_required_labels, marker_names) = if v.has_description_markers() {
        let n = r.count(Section::DescriptionMarkers, 16)?;
        let p = r.packed(n)?;
        let l = r.packed(n)?;
        let names = if v.has_description_marker_names() {
            // Exactly one name per marker; `walk` checks each against the bytes left.
            Items::walk(r, n, v, read_name)?
        } else {
            Items::empty(v, read_name)
        };
        (p, l, names)
    } else {
        (Packed::empty(), Packed::empty(), Items::empty(v, read_name))
    };
    r.section(section);
    Ok(RigidBodyDescView {
        name,
        id,
        parent_id,
        offset,
        rotation_offset,
        marker_positions,
        marker_required_labels,
        marker_names,
    })
}

fn rb_desc_min_len(v: Version) -> usize {
    1 + 8
        + 12
        + if v.has_rotation_offset() { 16 } else { 0 }
        + if v.has_description_markers() { 4 } else { 0 }
}

fn read_bone_desc<'a>(r: &mut Reader<'a>, v: Version) -> Result<RigidBodyDescView<'a>, Error> {
    r.section(Section::DescriptionBones);
    read_rb_desc(r, v)
}

fn read_asset_rb_desc<'a>(r: &mut Reader<'a>, v: Version) -> Result<RigidBodyDescView<'a>, Error> {
    r.section(Section::DescriptionAssetRigidBodies);
    read_rb_desc(r, v)
}

/// Skeleton description: name, id, bones.
#[derive(Debug, Clone)]
pub struct SkeletonDescView<'a> {
    /// Name.
    pub name: &'a [u8],
    /// Skeleton id.
    pub id: i32,
    /// Bones; ids are not in list order (pitfall 22).
    pub bones: Items<'a, RigidBodyDescView<'a>>,
}

/// Force plate description (3.0+) [SDK only].
#[derive(Debug, Clone)]
pub struct ForcePlateDescView<'a> {
    /// Id.
    pub id: i32,
    /// Serial number.
    pub serial: &'a [u8],
    /// Width.
    pub width: f32,
    /// Length.
    pub length: f32,
    /// Electrical centre offset.
    pub origin: Vec3,
    /// 12×12 calibration matrix, row-major (144 values).
    pub cal_matrix: Packed<'a, f32>,
    /// 4 corners × (x, y, z) (12 values).
    pub corners: Packed<'a, f32>,
    /// Plate type.
    pub plate_type: i32,
    /// Channel data type.
    pub channel_data_type: i32,
    /// Channel names.
    pub channel_names: Names<'a>,
}

/// Device description (3.0+) [SDK only].
#[derive(Debug, Clone)]
pub struct DeviceDescView<'a> {
    /// Id.
    pub id: i32,
    /// Name.
    pub name: &'a [u8],
    /// Serial number.
    pub serial: &'a [u8],
    /// Device type.
    pub device_type: i32,
    /// Channel data type.
    pub channel_data_type: i32,
    /// Channel names.
    pub channel_names: Names<'a>,
}

/// Camera description (type 5).
#[derive(Debug, Clone, Copy)]
pub struct CameraDescView<'a> {
    /// Name.
    pub name: &'a [u8],
    /// Position, metres.
    pub position: Vec3,
    /// Orientation (qx, qy, qz, qw).
    pub orientation: Quat,
}

/// A marker of an asset description (`sMarkerDescription`, 4.1+).
#[derive(Debug, Clone, Copy)]
pub struct AssetMarkerDescView<'a> {
    /// Name.
    pub name: &'a [u8],
    /// Id.
    pub id: i32,
    /// Position.
    pub position: Vec3,
    /// Size.
    pub size: f32,
    /// `params` (bit 0 active).
    pub params: u16,
}

fn read_asset_marker_desc<'a>(
    r: &mut Reader<'a>,
    _v: Version,
) -> Result<AssetMarkerDescView<'a>, Error> {
    r.section(Section::DescriptionAssetMarkers);
    Ok(AssetMarkerDescView {
        name: r.cstr()?,
        id: r.i32()?,
        position: r.vec3()?,
        size: r.f32()?,
        params: r.i16()? as u16,
    })
}

/// Asset description (4.1+) [SDK only].
#[derive(Debug, Clone)]
pub struct AssetDescView<'a> {
    /// Name.
    pub name: &'a [u8],
    /// Asset type (1 = trained markerset).
    pub asset_type: i32,
    /// Asset id.
    pub asset_id: i32,
    /// Rigid bodies.
    pub rigid_bodies: Items<'a, RigidBodyDescView<'a>>,
    /// Markers.
    pub markers: Items<'a, AssetMarkerDescView<'a>>,
}

/// One description of a model definition.
#[derive(Debug, Clone)]
pub enum DescriptionView<'a> {
    /// Type 0.
    MarkerSet(MarkerSetDescView<'a>),
    /// Type 1.
    RigidBody(RigidBodyDescView<'a>),
    /// Type 2.
    Skeleton(SkeletonDescView<'a>),
    /// Type 3.
    ForcePlate(ForcePlateDescView<'a>),
    /// Type 4.
    Device(DeviceDescView<'a>),
    /// Type 5.
    Camera(CameraDescView<'a>),
    /// Type 6.
    Asset(AssetDescView<'a>),
    /// 4.1+: a type this decoder does not know, or (for versions newer than [`NEWEST_KNOWN`])
    /// a body that does not match the known layout; skipped by its size.
    Unparsed {
        /// Type code.
        kind: i32,
        /// Its body bytes.
        body: &'a [u8],
    },
}

fn read_body<'a>(
    r: &mut Reader<'a>,
    v: Version,
    kind: i32,
    at: usize,
) -> Result<DescriptionView<'a>, Error> {
    use description_type as t;
    r.section(Section::Descriptions);
    Ok(match kind {
        t::MARKER_SET => {
            let name = r.cstr()?;
            DescriptionView::MarkerSet(MarkerSetDescView {
                name,
                marker_names: read_names(r, v, Section::MarkerNames)?,
            })
        }
        t::RIGID_BODY => DescriptionView::RigidBody(read_rb_desc(r, v)?),
        t::SKELETON => {
            let name = r.cstr()?;
            let id = r.i32()?;
            let n = r.count(Section::DescriptionBones, rb_desc_min_len(v))?;
            DescriptionView::Skeleton(SkeletonDescView {
                name,
                id,
                bones: Items::walk(r, n, v, read_bone_desc)?,
            })
        }
        t::FORCE_PLATE if v.has_analog_descriptions() => {
            DescriptionView::ForcePlate(ForcePlateDescView {
                id: r.i32()?,
                serial: r.cstr()?,
                width: r.f32()?,
                length: r.f32()?,
                origin: r.vec3()?,
                cal_matrix: r.packed(144)?,
                corners: r.packed(12)?,
                plate_type: r.i32()?,
                channel_data_type: r.i32()?,
                channel_names: read_names(r, v, Section::ChannelNames)?,
            })
        }
        t::DEVICE if v.has_analog_descriptions() => DescriptionView::Device(DeviceDescView {
            id: r.i32()?,
            name: r.cstr()?,
            serial: r.cstr()?,
            device_type: r.i32()?,
            channel_data_type: r.i32()?,
            channel_names: read_names(r, v, Section::ChannelNames)?,
        }),
        t::CAMERA => DescriptionView::Camera(CameraDescView {
            name: r.cstr()?,
            position: r.vec3()?,
            orientation: r.quat()?,
        }),
        t::ASSET if v.has_assets() => {
            let name = r.cstr()?;
            let asset_type = r.i32()?;
            let asset_id = r.i32()?;
            let n = r.count(Section::DescriptionAssetRigidBodies, rb_desc_min_len(v))?;
            let rigid_bodies = Items::walk(r, n, v, read_asset_rb_desc)?;
            let n = r.count(Section::DescriptionAssetMarkers, 23)?;
            let markers = Items::walk(r, n, v, read_asset_marker_desc)?;
            DescriptionView::Asset(AssetDescView {
                name,
                asset_type,
                asset_id,
                rigid_bodies,
                markers,
            })
        }
        _ => return Err(Error::UnknownDescription { at, kind }),
    })
}

fn read_description<'a>(r: &mut Reader<'a>, v: Version) -> Result<DescriptionView<'a>, Error> {
    r.section(Section::Descriptions);
    let at = r.at();
    let kind = r.i32()?;
    if !v.has_section_sizes() {
        return read_body(r, v, kind, at);
    }
    let size_at = r.at();
    let declared = r.i32()?;
    let len = usize::try_from(declared).map_err(|_| Error::BadCount {
        section: Section::Descriptions,
        at: size_at,
        count: i64::from(declared),
    })?;
    let start = r.at();
    let mut body_reader = r.clone();
    let body = r.bytes(len)?;
    match read_body(&mut body_reader, v, kind, at) {
        Ok(d) if body_reader.at() - start == len => Ok(d),
        Err(Error::UnknownDescription { .. }) => Ok(DescriptionView::Unparsed { kind, body }),
        _ if v > NEWEST_KNOWN => Ok(DescriptionView::Unparsed { kind, body }),
        Ok(_) => Err(Error::SectionSizeMismatch {
            section: Section::Descriptions,
            at: size_at,
            declared: i64::from(declared),
            actual: body_reader.at() - start,
        }),
        Err(e) => Err(e),
    }
}

/// A validated, borrowed model definition.
#[derive(Debug, Clone)]
pub struct ModelDefView<'a> {
    version: Version,
    descriptions: Items<'a, DescriptionView<'a>>,
}

impl<'a> ModelDefView<'a> {
    /// Parses and validates a whole `NAT_MODELDEF` datagram with the server's bitstream version.
    pub fn parse(datagram: &'a [u8], version: Version) -> Result<Self, Error> {
        version.check_supported()?;
        let payload = header::expect(datagram, MessageId::ModelDef)?;
        let mut r = Reader::new(payload, HEADER_LEN, Section::Descriptions);
        let min = if version.has_section_sizes() { 8 } else { 5 };
        let n = r.count(Section::Descriptions, min)?;
        let descriptions = Items::walk(&mut r, n, version, read_description)?;
        r.finish()?;
        Ok(ModelDefView {
            version,
            descriptions,
        })
    }
    /// The version it was decoded with.
    pub fn version(&self) -> Version {
        self.version
    }
    /// Number of descriptions.
    pub fn len(&self) -> usize {
        self.descriptions.len()
    }
    /// True if there are none.
    pub fn is_empty(&self) -> bool {
        self.descriptions.is_empty()
    }
    /// The descriptions, in wire order.
    pub fn descriptions(&self) -> Items<'a, DescriptionView<'a>> {
        self.descriptions.clone()
    }
    /// Owned copy.
    pub fn to_repr(&self) -> ModelDefRepr {
        ModelDefRepr {
            version: self.version,
            descriptions: self.descriptions().map(|d| d.to_repr()).collect(),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Owned representation
// ---------------------------------------------------------------------------------------------

/// Owned marker set description.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct MarkerSetDesc {
    /// Name.
    pub name: Name,
    /// Marker names.
    pub marker_names: Vec<Name>,
}

/// One marker of a rigid body description (3.0+).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RigidBodyDescMarker {
    /// Position in the body frame.
    pub position: Vec3,
    /// Required active label (0 = not specified).
    pub required_label: i32,
    /// Name (4.0+).
    pub name: Option<Name>,
}

/// Owned rigid body description.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RigidBodyDesc {
    /// Name.
    pub name: Name,
    /// Id.
    pub id: i32,
    /// Parent id.
    pub parent_id: i32,
    /// Offset from parent.
    pub offset: Vec3,
    /// Rotation offset (4.2+; `None` emitted as identity).
    pub rotation_offset: Option<Quat>,
    /// Markers (3.0+).
    pub markers: Vec<RigidBodyDescMarker>,
}

/// Owned skeleton description.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SkeletonDesc {
    /// Name.
    pub name: Name,
    /// Id.
    pub id: i32,
    /// Bones.
    pub bones: Vec<RigidBodyDesc>,
}

/// Owned force plate description.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ForcePlateDesc {
    /// Id.
    pub id: i32,
    /// Serial.
    pub serial: Name,
    /// Width.
    pub width: f32,
    /// Length.
    pub length: f32,
    /// Origin.
    pub origin: Vec3,
    /// 12×12 calibration matrix, row-major.
    pub cal_matrix: Vec<f32>,
    /// Corners, 4 × (x, y, z).
    pub corners: Vec<f32>,
    /// Plate type.
    pub plate_type: i32,
    /// Channel data type.
    pub channel_data_type: i32,
    /// Channel names.
    pub channel_names: Vec<Name>,
}

/// Owned device description.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DeviceDesc {
    /// Id.
    pub id: i32,
    /// Name.
    pub name: Name,
    /// Serial.
    pub serial: Name,
    /// Device type.
    pub device_type: i32,
    /// Channel data type.
    pub channel_data_type: i32,
    /// Channel names.
    pub channel_names: Vec<Name>,
}

/// Owned camera description.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CameraDesc {
    /// Name.
    pub name: Name,
    /// Position.
    pub position: Vec3,
    /// Orientation (qx, qy, qz, qw).
    pub orientation: Quat,
}

/// Owned asset marker description.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct AssetMarkerDesc {
    /// Name.
    pub name: Name,
    /// Id.
    pub id: i32,
    /// Position.
    pub position: Vec3,
    /// Size.
    pub size: f32,
    /// Params.
    pub params: u16,
}

/// Owned asset description.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct AssetDesc {
    /// Name.
    pub name: Name,
    /// Asset type.
    pub asset_type: i32,
    /// Asset id.
    pub asset_id: i32,
    /// Rigid bodies.
    pub rigid_bodies: Vec<RigidBodyDesc>,
    /// Markers.
    pub markers: Vec<AssetMarkerDesc>,
}

/// Owned description.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "type")]
pub enum Description {
    /// Marker set.
    MarkerSet(MarkerSetDesc),
    /// Rigid body.
    RigidBody(RigidBodyDesc),
    /// Skeleton.
    Skeleton(SkeletonDesc),
    /// Force plate.
    ForcePlate(ForcePlateDesc),
    /// Device.
    Device(DeviceDesc),
    /// Camera.
    Camera(CameraDesc),
    /// Asset.
    Asset(AssetDesc),
    /// Unparsed body (4.1+).
    Unparsed {
        /// Type code.
        kind: i32,
        /// Body.
        body: Vec<u8>,
    },
}

fn names(it: Names<'_>) -> Vec<Name> {
    it.map(Name::from).collect()
}

impl RigidBodyDescView<'_> {
    /// Owned copy.
    pub fn to_repr(&self) -> RigidBodyDesc {
        let mut names = self.marker_names.clone();
        RigidBodyDesc {
            name: Name::from(self.name),
            id: self.id,
            parent_id: self.parent_id,
            offset: self.offset,
            rotation_offset: self.rotation_offset,
            markers: self
                .marker_positions
                .iter()
                .zip(self.marker_required_labels.iter())
                .map(|(position, required_label)| RigidBodyDescMarker {
                    position,
                    required_label,
                    name: names.next().map(Name::from),
                })
                .collect(),
        }
    }
}

impl DescriptionView<'_> {
    /// The type code.
    pub fn kind(&self) -> i32 {
        use description_type as t;
        match self {
            DescriptionView::MarkerSet(_) => t::MARKER_SET,
            DescriptionView::RigidBody(_) => t::RIGID_BODY,
            DescriptionView::Skeleton(_) => t::SKELETON,
            DescriptionView::ForcePlate(_) => t::FORCE_PLATE,
            DescriptionView::Device(_) => t::DEVICE,
            DescriptionView::Camera(_) => t::CAMERA,
            DescriptionView::Asset(_) => t::ASSET,
            DescriptionView::Unparsed { kind, .. } => *kind,
        }
    }

    /// Owned copy.
    pub fn to_repr(&self) -> Description {
        match self {
            DescriptionView::MarkerSet(m) => Description::MarkerSet(MarkerSetDesc {
                name: Name::from(m.name),
                marker_names: names(m.marker_names.clone()),
            }),
            DescriptionView::RigidBody(rb) => Description::RigidBody(rb.to_repr()),
            DescriptionView::Skeleton(s) => Description::Skeleton(SkeletonDesc {
                name: Name::from(s.name),
                id: s.id,
                bones: s.bones.clone().map(|b| b.to_repr()).collect(),
            }),
            DescriptionView::ForcePlate(f) => Description::ForcePlate(ForcePlateDesc {
                id: f.id,
                serial: Name::from(f.serial),
                width: f.width,
                length: f.length,
                origin: f.origin,
                cal_matrix: f.cal_matrix.iter().collect(),
                corners: f.corners.iter().collect(),
                plate_type: f.plate_type,
                channel_data_type: f.channel_data_type,
                channel_names: names(f.channel_names.clone()),
            }),
            DescriptionView::Device(d) => Description::Device(DeviceDesc {
                id: d.id,
                name: Name::from(d.name),
                serial: Name::from(d.serial),
                device_type: d.device_type,
                channel_data_type: d.channel_data_type,
                channel_names: names(d.channel_names.clone()),
            }),
            DescriptionView::Camera(c) => Description::Camera(CameraDesc {
                name: Name::from(c.name),
                position: c.position,
                orientation: c.orientation,
            }),
            DescriptionView::Asset(a) => Description::Asset(AssetDesc {
                name: Name::from(a.name),
                asset_type: a.asset_type,
                asset_id: a.asset_id,
                rigid_bodies: a.rigid_bodies.clone().map(|b| b.to_repr()).collect(),
                markers: a
                    .markers
                    .clone()
                    .map(|m| AssetMarkerDesc {
                        name: Name::from(m.name),
                        id: m.id,
                        position: m.position,
                        size: m.size,
                        params: m.params,
                    })
                    .collect(),
            }),
            DescriptionView::Unparsed { kind, body } => Description::Unparsed {
                kind: *kind,
                body: body.to_vec(),
            },
        }
    }
}

/// Owned model definition, carrying its bitstream version.
///
/// `emit` follows the version: fields it lacks are not written (marker arrays before 3.0, names
/// before 4.0, rotation offset before 4.2); a type it cannot express (force plate or device
/// before 3.0, asset before 4.1, `Unparsed` before 4.1) is an [`Error::UnknownDescription`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ModelDefRepr {
    /// Bitstream version.
    pub version: Version,
    /// Descriptions in wire order.
    pub descriptions: Vec<Description>,
}

fn write_names(w: &mut Writer<'_>, section: Section, names: &[Name]) -> Result<(), Error> {
    w.count(section, names.len())?;
    names.iter().try_for_each(|n| w.cstr(section, n.as_bytes()))
}

fn write_rb_desc(w: &mut Writer<'_>, v: Version, rb: &RigidBodyDesc) -> Result<(), Error> {
    w.cstr(Section::Descriptions, rb.name.as_bytes())?;
    w.i32(rb.id)?;
    w.i32(rb.parent_id)?;
    w.vec3(&rb.offset)?;
    if v.has_rotation_offset() {
        w.quat(&rb.rotation_offset.unwrap_or([0.0, 0.0, 0.0, 1.0]))?;
    }
    if v.has_description_markers() {
        w.count(Section::DescriptionMarkers, rb.markers.len())?;
        rb.markers.iter().try_for_each(|m| w.vec3(&m.position))?;
        rb.markers
            .iter()
            .try_for_each(|m| w.i32(m.required_label))?;
        if v.has_description_marker_names() {
            for m in &rb.markers {
                let name = m.name.as_ref().map(Name::as_bytes).unwrap_or(&[]);
                w.cstr(Section::DescriptionMarkers, name)?;
            }
        }
    }
    Ok(())
}

impl Description {
    /// The type code.
    pub fn kind(&self) -> i32 {
        use description_type as t;
        match self {
            Description::MarkerSet(_) => t::MARKER_SET,
            Description::RigidBody(_) => t::RIGID_BODY,
            Description::Skeleton(_) => t::SKELETON,
            Description::ForcePlate(_) => t::FORCE_PLATE,
            Description::Device(_) => t::DEVICE,
            Description::Camera(_) => t::CAMERA,
            Description::Asset(_) => t::ASSET,
            Description::Unparsed { kind, .. } => *kind,
        }
    }

    fn write_body(&self, w: &mut Writer<'_>, v: Version) -> Result<(), Error> {
        let unsupported = Error::UnknownDescription {
            at: w.pos(),
            kind: self.kind(),
        };
        match self {
            Description::MarkerSet(m) => {
                w.cstr(Section::Descriptions, m.name.as_bytes())?;
                write_names(w, Section::MarkerNames, &m.marker_names)
            }
            Description::RigidBody(rb) => write_rb_desc(w, v, rb),
            Description::Skeleton(s) => {
                w.cstr(Section::Descriptions, s.name.as_bytes())?;
                w.i32(s.id)?;
                w.count(Section::DescriptionBones, s.bones.len())?;
                s.bones.iter().try_for_each(|b| write_rb_desc(w, v, b))
            }
            Description::ForcePlate(f) => {
                if !v.has_analog_descriptions() {
                    return Err(unsupported);
                }
                w.i32(f.id)?;
                w.cstr(Section::Descriptions, f.serial.as_bytes())?;
                w.f32(f.width)?;
                w.f32(f.length)?;
                w.vec3(&f.origin)?;
                (0..144).try_for_each(|i| w.f32(f.cal_matrix.get(i).copied().unwrap_or(0.0)))?;
                (0..12).try_for_each(|i| w.f32(f.corners.get(i).copied().unwrap_or(0.0)))?;
                w.i32(f.plate_type)?;
                w.i32(f.channel_data_type)?;
                write_names(w, Section::ChannelNames, &f.channel_names)
            }
            Description::Device(d) => {
                if !v.has_analog_descriptions() {
                    return Err(unsupported);
                }
                w.i32(d.id)?;
                w.cstr(Section::Descriptions, d.name.as_bytes())?;
                w.cstr(Section::Descriptions, d.serial.as_bytes())?;
                w.i32(d.device_type)?;
                w.i32(d.channel_data_type)?;
                write_names(w, Section::ChannelNames, &d.channel_names)
            }
            Description::Camera(c) => {
                w.cstr(Section::Descriptions, c.name.as_bytes())?;
                w.vec3(&c.position)?;
                w.quat(&c.orientation)
            }
            Description::Asset(a) => {
                if !v.has_assets() {
                    return Err(unsupported);
                }
                w.cstr(Section::Descriptions, a.name.as_bytes())?;
                w.i32(a.asset_type)?;
                w.i32(a.asset_id)?;
                w.count(Section::DescriptionAssetRigidBodies, a.rigid_bodies.len())?;
                a.rigid_bodies
                    .iter()
                    .try_for_each(|b| write_rb_desc(w, v, b))?;
                w.count(Section::DescriptionAssetMarkers, a.markers.len())?;
                for m in &a.markers {
                    w.cstr(Section::DescriptionAssetMarkers, m.name.as_bytes())?;
                    w.i32(m.id)?;
                    w.vec3(&m.position)?;
                    w.f32(m.size)?;
                    w.u16(m.params)?;
                }
                Ok(())
            }
            Description::Unparsed { body, .. } => {
                if !v.has_section_sizes() {
                    return Err(unsupported);
                }
                w.bytes(body)
            }
        }
    }
}

impl ModelDefRepr {
    /// Parses a whole datagram into the owned form.
    pub fn parse(datagram: &[u8], version: Version) -> Result<Self, Error> {
        Ok(ModelDefView::parse(datagram, version)?.to_repr())
    }

    fn write_payload(&self, w: &mut Writer<'_>) -> Result<(), Error> {
        let v = self.version;
        v.check_supported()?;
        w.count(Section::Descriptions, self.descriptions.len())?;
        for d in &self.descriptions {
            w.i32(d.kind())?;
            if v.has_section_sizes() {
                let at = w.begin_size()?;
                d.write_body(w, v)?;
                w.end_size(Section::Descriptions, at)?;
            } else {
                d.write_body(w, v)?;
            }
        }
        Ok(())
    }

    /// Bytes [`ModelDefRepr::emit`] writes.
    pub fn buffer_len(&self) -> usize {
        header::message_len(|w| self.write_payload(w))
    }

    /// Writes the whole datagram; returns its length.
    pub fn emit(&self, buf: &mut [u8]) -> Result<usize, Error> {
        header::emit_message(buf, MessageId::ModelDef, |w| self.write_payload(w))
    }
}
