//! The error type of the NatNet codec.
//!
//! Every variant is `Copy` and carries the absolute byte offset in the datagram (header included)
//! and, where it helps, the [`Section`] in which decoding stopped, so that a rate-limited log line
//! says exactly where a malformed packet went wrong without keeping the packet around.

use core::fmt;

use super::Version;

/// The part of a message in which an error was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[non_exhaustive]
pub enum Section {
    /// The 4-byte message header (§2).
    Header,
    /// A fixed-layout payload (sender, echo, response value).
    Payload,
    /// `sSender` / `sSender_Server` (§3.1).
    Sender,
    /// A command string or message string.
    Text,
    /// Frame: frame number.
    FrameNumber,
    /// Frame: marker sets.
    MarkerSets,
    /// Frame: the markers of one marker set.
    MarkerSetMarkers,
    /// Frame: legacy "other" (unlabeled) markers.
    LegacyMarkers,
    /// Frame: rigid bodies.
    RigidBodies,
    /// Frame: the pre-3.0 marker block of a rigid body or bone.
    RigidBodyMarkers,
    /// Frame: skeletons.
    Skeletons,
    /// Frame: the bones of one skeleton.
    Bones,
    /// Frame: assets (4.1+).
    Assets,
    /// Frame: the rigid bodies of one asset.
    AssetRigidBodies,
    /// Frame: the markers of one asset.
    AssetMarkers,
    /// Frame: labeled markers.
    LabeledMarkers,
    /// Frame: force plates.
    ForcePlates,
    /// Frame: devices.
    Devices,
    /// Frame: the channels of one force plate or device.
    Channels,
    /// Frame: the samples of one channel.
    ChannelFrames,
    /// Frame: suffix (timecode, timestamps, params, end tag).
    Suffix,
    /// Model definition: the list of descriptions.
    Descriptions,
    /// Model definition: a marker set's marker names.
    MarkerNames,
    /// Model definition: a rigid body description's markers.
    DescriptionMarkers,
    /// Model definition: a skeleton description's bones.
    DescriptionBones,
    /// Model definition: a force plate or device's channel names.
    ChannelNames,
    /// Model definition: an asset description's rigid bodies.
    DescriptionAssetRigidBodies,
    /// Model definition: an asset description's markers.
    DescriptionAssetMarkers,
}

impl fmt::Display for Section {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = match self {
            Section::Header => "header",
            Section::Payload => "payload",
            Section::Sender => "sender",
            Section::Text => "text",
            Section::FrameNumber => "frame number",
            Section::MarkerSets => "marker sets",
            Section::MarkerSetMarkers => "marker set markers",
            Section::LegacyMarkers => "legacy markers",
            Section::RigidBodies => "rigid bodies",
            Section::RigidBodyMarkers => "rigid body markers",
            Section::Skeletons => "skeletons",
            Section::Bones => "skeleton bones",
            Section::Assets => "assets",
            Section::AssetRigidBodies => "asset rigid bodies",
            Section::AssetMarkers => "asset markers",
            Section::LabeledMarkers => "labeled markers",
            Section::ForcePlates => "force plates",
            Section::Devices => "devices",
            Section::Channels => "analog channels",
            Section::ChannelFrames => "analog channel frames",
            Section::Suffix => "frame suffix",
            Section::Descriptions => "descriptions",
            Section::MarkerNames => "marker names",
            Section::DescriptionMarkers => "rigid body description markers",
            Section::DescriptionBones => "skeleton description bones",
            Section::ChannelNames => "channel names",
            Section::DescriptionAssetRigidBodies => "asset description rigid bodies",
            Section::DescriptionAssetMarkers => "asset description markers",
        };
        f.write_str(s)
    }
}

/// Everything that can go wrong while parsing or emitting a NatNet message.
///
/// Offsets (`at`) are absolute byte offsets into the datagram, counting the 4-byte header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Error {
    /// `need` bytes were needed at offset `at`, but the packet ended first.
    Truncated {
        section: Section,
        at: usize,
        need: usize,
    },
    /// A length is wrong: the datagram is not `4 + nDataBytes` long, or a fixed-size payload
    /// (echo, sender, …) has the wrong size.
    BadLength {
        section: Section,
        expected: usize,
        actual: usize,
    },
    /// A count is negative, or larger than the bytes left could hold.
    BadCount {
        section: Section,
        at: usize,
        count: i64,
    },
    /// The message id is not one NatNet defines (§2).
    UnknownMessage(u16),
    /// The message is valid but not the one this parser handles.
    UnexpectedMessage { expected: u16, found: u16 },
    /// This bitstream version is outside NatNet 2.5 – 4.x.
    UnsupportedVersion(Version),
    /// The end-of-data tag of a frame is not 0 (usually: decoded with the wrong version).
    BadEndTag { at: usize, tag: i32 },
    /// Bytes were left over after the last field.
    TrailingBytes {
        section: Section,
        at: usize,
        count: usize,
    },
    /// A 4.1+ section/description byte count does not match what its items occupy.
    SectionSizeMismatch {
        section: Section,
        at: usize,
        declared: i64,
        actual: usize,
    },
    /// A string has no NUL terminator before the end of its field or packet.
    Unterminated { section: Section, at: usize },
    /// A model description type this version cannot skip (no size field before 4.1).
    UnknownDescription { at: usize, kind: i32 },
    /// Emit: the output buffer is too small.
    BufferTooSmall { need: usize, have: usize },
    /// Emit: the message does not fit NatNet's u16 length or i32 counts.
    TooLong { section: Section, len: usize },
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Error::Truncated { section, at, need } => {
                write!(
                    f,
                    "truncated in {section}: needed {need} bytes at offset {at}"
                )
            }
            Error::BadLength {
                section,
                expected,
                actual,
            } => {
                write!(
                    f,
                    "bad length in {section}: expected {expected} bytes, got {actual}"
                )
            }
            Error::BadCount { section, at, count } => {
                write!(f, "bad count {count} for {section} at offset {at}")
            }
            Error::UnknownMessage(id) => write!(f, "unknown NatNet message id {id}"),
            Error::UnexpectedMessage { expected, found } => {
                write!(f, "expected NatNet message id {expected}, found {found}")
            }
            Error::UnsupportedVersion(v) => {
                write!(
                    f,
                    "unsupported NatNet bitstream version {v} (supported: 2.5 to 4.x)"
                )
            }
            Error::BadEndTag { at, tag } => {
                write!(
                    f,
                    "end-of-data tag at offset {at} is {tag}, expected 0 (wrong version?)"
                )
            }
            Error::TrailingBytes { section, at, count } => {
                write!(f, "{count} trailing bytes after {section} at offset {at}")
            }
            Error::SectionSizeMismatch {
                section,
                at,
                declared,
                actual,
            } => write!(
                f,
                "{section} at offset {at} declares {declared} bytes but its items occupy {actual}"
            ),
            Error::Unterminated { section, at } => {
                write!(
                    f,
                    "unterminated string in {section} starting at offset {at}"
                )
            }
            Error::UnknownDescription { at, kind } => {
                write!(f, "unknown model description type {kind} at offset {at}")
            }
            Error::BufferTooSmall { need, have } => {
                write!(f, "output buffer too small: need {need} bytes, have {have}")
            }
            Error::TooLong { section, len } => {
                write!(f, "{section} too long for NatNet: {len}")
            }
        }
    }
}

impl std::error::Error for Error {}
