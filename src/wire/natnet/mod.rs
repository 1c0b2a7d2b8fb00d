//! NatNet (OptiTrack Motive) wire protocol, bitstream versions 2.5 to 4.x: a sans-IO codec.
//!
//! * **Views** ([`FrameView`], [`ModelDefView`], [`ServerInfoView`], [`Packet`] …) borrow the
//!   datagram. Their `parse` validates the whole message once — every count against the bytes
//!   left, every 4.1+ byte count, exact end, end tag 0 — and after that no accessor can panic.
//!   Parsing a view **never allocates** (the per-frame hot path, `tests/natnet_noalloc.rs`).
//! * **Reprs** ([`FrameRepr`], [`ModelDefRepr`], [`ServerInfo`], [`Message`] …) are owned,
//!   `serde::Serialize` (for `facebridge inspect --json`), with `parse`, `buffer_len` and
//!   `emit(&self, &mut [u8]) -> Result<usize, Error>` writing a whole datagram.
//! * The bitstream version is always an explicit input ([`Version`], from `NAT_SERVERINFO`): a
//!   frame does not say which layout it uses, and decoding with the wrong one is the most common
//!   NatNet bug (protocol pitfall 1).
//!
//! Layouts, version gates and pitfall numbers refer to `natnet-protocol.md` (the shared protocol
//! reference) and `docs/natnet.md`.

mod command;
mod cursor;
mod error;
mod frame;
mod header;
mod items;
mod message;
mod modeldef;
mod sender;

pub use command::{
    emit_disconnect, emit_empty, emit_keep_alive, emit_request_frame, emit_request_modeldef,
    is_empty_message, parse_empty, EchoRequest, EchoResponse, MessageString, Request, Response,
    ResponseValue, ResponseView, UnrecognizedRequest,
};
pub use cursor::{lossy, LeValue, Name, Packed, PackedIter, Quat, Vec3};
pub use error::{Error, Section};
pub use frame::{
    frame_flags, marker_flags, AnalogBundle, AnalogBundleView, Asset, AssetMarker, AssetRigidBody,
    AssetView, FrameOfData, FrameRepr, FrameSuffix, FrameView, LabeledMarker, MarkerSet,
    MarkerSetView, RigidBody, RigidBodyMarker, RigidBodyMarkersView, RigidBodyView, SectionInfo,
    SectionState, Sections, Skeleton, SkeletonView, Timecode,
};
pub use header::{Header, MessageId, HEADER_LEN};
pub use items::Items;
pub use message::{Message, Packet};
pub use modeldef::*;
pub use sender::{
    Connect, ConnectOptions, ConnectView, Sender, SenderView, ServerExt, ServerInfo,
    ServerInfoView, CONNECT_V4_LEN, NAME_FIELD_LEN, SENDER_LEN, SERVER_INFO_EXT_LEN,
};

use core::fmt;

/// Largest UDP payload NatNet 4.x sends (`MAX_PACKETSIZE` = 65535 − 20 − 8 − 4 + 4 header): a
/// receive buffer of this size (or 64 KiB) always suffices.
pub const MAX_PACKET_SIZE: usize = 65_507;

/// The newest bitstream version whose layout is known (SDK 4.3). Frames and model definitions
/// of newer 4.x minors are decoded with the 4.3 layout, and 4.1+ byte counts are used to step
/// over what does not match (see [`SectionState::Opaque`]).
pub const NEWEST_KNOWN: Version = Version::new(4, 3);

/// A NatNet bitstream version `(major, minor)`. Ordered like the SDK's predicates ("≥ 2.6"
/// means `major > 2 || (major == 2 && minor >= 6)`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize)]
pub struct Version {
    /// Major.
    pub major: u8,
    /// Minor.
    pub minor: u8,
}

impl Version {
    /// `major.minor`.
    pub const fn new(major: u8, minor: u8) -> Self {
        Version { major, minor }
    }
    /// From the 4-byte `NatNetVersion` of `sSender` (major, minor, build, revision).
    pub const fn from_bytes(b: [u8; 4]) -> Self {
        Version {
            major: b[0],
            minor: b[1],
        }
    }
    /// As the 4-byte form (build and revision 0).
    pub const fn to_bytes(self) -> [u8; 4] {
        [self.major, self.minor, 0, 0]
    }
    /// True for 2.5 ≤ v < 5.0.
    pub fn is_supported(self) -> bool {
        self >= Version::new(2, 5) && self.major <= 4
    }
    /// `Err(UnsupportedVersion)` outside 2.5 – 4.x.
    pub fn check_supported(self) -> Result<(), Error> {
        if self.is_supported() {
            Ok(())
        } else {
            Err(Error::UnsupportedVersion(self))
        }
    }
    fn at_least(self, major: u8, minor: u8) -> bool {
        self >= Version::new(major, minor)
    }
    /// Pre-3.0 rigid bodies carry their markers (PC-3.0: "removed as redundant").
    pub fn has_rb_marker_block(self) -> bool {
        !self.at_least(3, 0)
    }
    /// Rigid-body `params` (tracking valid), 2.6+.
    pub fn has_rb_params(self) -> bool {
        self.at_least(2, 6)
    }
    /// Labeled-marker `params`, 2.6+.
    pub fn has_marker_params(self) -> bool {
        self.at_least(2, 6)
    }
    /// Labeled-marker residual, 3.0+.
    pub fn has_residual(self) -> bool {
        self.at_least(3, 0)
    }
    /// Force-plate section, 2.9+.
    pub fn has_force_plates(self) -> bool {
        self.at_least(2, 9)
    }
    /// Device section, 2.11+ (i.e. 3.0+ in practice).
    pub fn has_devices(self) -> bool {
        self.at_least(2, 11)
    }
    /// Asset section and model-definition asset type, 4.1+.
    pub fn has_assets(self) -> bool {
        self.at_least(4, 1)
    }
    /// Per-section byte counts in frames and per-description sizes in model definitions, 4.1+.
    pub fn has_section_sizes(self) -> bool {
        self.at_least(4, 1)
    }
    /// Frame-suffix `fLatency`, before 3.0.
    pub fn has_latency(self) -> bool {
        !self.at_least(3, 0)
    }
    /// Size of the frame timestamp: 0 (2.5), 4 (`f32`, 2.6), 8 (`f64`, 2.7+).
    pub fn timestamp_size(self) -> usize {
        if self.at_least(2, 7) {
            8
        } else if self.at_least(2, 6) {
            4
        } else {
            0
        }
    }
    /// Camera mid-exposure / data-received / transmit ticks, 3.0+.
    pub fn has_tick_timestamps(self) -> bool {
        self.at_least(3, 0)
    }
    /// Precision timestamps, 4.1+.
    pub fn has_precision_timestamp(self) -> bool {
        self.at_least(4, 1)
    }
    /// Frame `params`, 2.6+.
    pub fn has_frame_params(self) -> bool {
        self.at_least(2, 6)
    }
    /// Rigid-body description marker arrays (positions, active labels), 3.0+.
    pub fn has_description_markers(self) -> bool {
        self.at_least(3, 0)
    }
    /// Rigid-body description marker names, 4.0+.
    pub fn has_description_marker_names(self) -> bool {
        self.at_least(4, 0)
    }
    /// Rigid-body description rotation offset, 4.2+.
    pub fn has_rotation_offset(self) -> bool {
        self.at_least(4, 2)
    }
    /// Force plate and device descriptions have a known layout, 3.0+.
    pub fn has_analog_descriptions(self) -> bool {
        self.at_least(3, 0)
    }
}

impl fmt::Display for Version {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}.{}", self.major, self.minor)
    }
}

impl core::str::FromStr for Version {
    type Err = String;
    /// Parses `"3.0"`, `"4.1"`, or `"4.1.0.0"` (build and revision ignored).
    fn from_str(s: &str) -> Result<Self, String> {
        let mut it = s.split('.');
        let mut part = |what: &str| -> Result<u8, String> {
            it.next()
                .ok_or_else(|| format!("expected MAJOR.MINOR, missing {what} in {s:?}"))?
                .trim()
                .parse::<u8>()
                .map_err(|e| format!("bad {what} in NatNet version {s:?}: {e}"))
        };
        Ok(Version::new(part("major")?, part("minor")?))
    }
}
