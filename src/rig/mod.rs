//! Avatar and actor rigs: meshes, feature points, marker-label maps, face masks and region tags.
//!
//! Geometry layer: everything here is loaded and validated once at set-up.

pub mod mesh;
pub mod tags;

pub use mesh::Mesh;
pub use tags::Tags;
