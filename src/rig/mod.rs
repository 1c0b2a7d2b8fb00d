//! Avatar and actor rigs ([`ActorRig`]: a mesh rig or a calibrated actor without a mesh): meshes, feature points, marker-label maps, face masks and region tags.
//!
//! Geometry layer: everything here is loaded and validated once at set-up, except
//! [`Blendshapes::blend_into`] / [`Blendshapes::sample_into`] and [`Rig::fp_for_label`], which are
//! per-frame safe (no allocation, no lock, no system call).
//!
//! Rig file format, shipped rigs and the 33 feature points: `docs/rigs.md`.

pub mod actor;
pub mod blendshapes;
mod error;
mod loader;
pub mod mesh;
mod select;
pub mod tags;

pub use actor::{ActorPoint, ActorRig, Calibration, Units};
pub use blendshapes::Blendshapes;
pub use error::{RigError, RigErrorKind};
pub use loader::{FeaturePoint, JawParts, Rig};
pub use mesh::{Mesh, MeshError, MeshErrorKind};
pub use tags::Tags;
