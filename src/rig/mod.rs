//! Avatar and actor rigs: meshes, feature points, marker-label maps, face masks and region tags.
//!
//! Geometry layer: everything here is loaded and validated once at set-up.

pub mod blendshapes;
pub mod mesh;
pub mod tags;

pub use blendshapes::Blendshapes;
pub use mesh::{Mesh, MeshError, MeshErrorKind};
pub use tags::Tags;
