//! A triangle mesh as the geometry layer sees it: positions and triangles, nothing else.

use glam::Vec3;

/// A triangle mesh in the rig's own units (converted to metres by the rig loader).
///
/// Quads and n-gons are triangulated on load, so every consumer (clustering, geodesics, LBS,
/// file sinks) sees triangles only.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub positions: Vec<Vec3>,
    /// Triangles as indices into `positions`; every index is `< positions.len()`.
    pub triangles: Vec<[u32; 3]>,
}

impl Mesh {
    /// Number of vertices.
    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }
}
