//! Avatar and actor rigs: meshes, feature points, marker-label maps, face masks and region tags.
//!
//! Geometry layer: everything here is loaded and validated once at set-up, except
//! [`Blendshapes::blend_into`] / [`Blendshapes::sample_into`] and [`Rig::fp_for_label`], which are
//! per-frame safe (no allocation, no lock, no system call).
//!
//! Rig file format, shipped rigs and the 33 feature points: `docs/rigs.md`.

pub mod blendshapes;
mod error;
mod loader;
pub mod mesh;
mod select;
pub mod tags;

pub use blendshapes::Blendshapes;
pub use error::{RigError, RigErrorKind};
pub use loader::{FeaturePoint, Rig};
pub use mesh::{Mesh, MeshError, MeshErrorKind};
pub use tags::Tags;
