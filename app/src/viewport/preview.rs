//! The viewport's mesh mode: a preview mesh streamed by the engine while an edit runs, as the
//! vertex and index data the mesh pipeline (`shaders/mesh.wgsl`) draws.

use std::sync::atomic::{AtomicU64, Ordering};

use bytemuck::{Pod, Zeroable};
use cns_edit_engine::geometry::TriMesh;

static NEXT_GENERATION: AtomicU64 = AtomicU64::new(1);

/// One vertex: position and unit normal, world units (the canonical frame).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct MeshVertex {
    /// Position.
    pub position: [f32; 3],
    /// Unit normal.
    pub normal: [f32; 3],
}

/// A mesh ready for upload.
#[derive(Debug)]
pub struct PreviewMesh {
    /// Vertices.
    pub vertices: Vec<MeshVertex>,
    /// Triangle corner indices, three per triangle.
    pub indices: Vec<u32>,
    /// Unique per preview, so the renderer uploads each once.
    pub generation: u64,
}

impl PreviewMesh {
    /// The vertex data of `mesh` (area-weighted normals when it has none).
    pub fn new(mesh: &TriMesh) -> Self {
        let normals = if mesh.normals.len() == mesh.positions.len() {
            mesh.normals.clone()
        } else {
            let mut with_normals = mesh.clone();
            with_normals.compute_normals();
            with_normals.normals
        };
        let vertices = mesh
            .positions
            .iter()
            .zip(&normals)
            .map(|(p, n)| MeshVertex {
                position: p.to_array(),
                normal: n.to_array(),
            })
            .collect();
        Self {
            vertices,
            indices: mesh.triangles.iter().flatten().copied().collect(),
            generation: NEXT_GENERATION.fetch_add(1, Ordering::Relaxed),
        }
    }

    /// Whether there is nothing to draw.
    pub fn is_empty(&self) -> bool {
        self.indices.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cns_edit_engine::geometry::primitives;
    use glam::Vec3;

    #[test]
    fn vertices_get_unit_normals() {
        let mesh = primitives::cuboid(Vec3::splat(-0.5), Vec3::splat(0.5));
        let preview = PreviewMesh::new(&mesh);
        assert_eq!(preview.vertices.len(), mesh.positions.len());
        assert_eq!(preview.indices.len(), 3 * mesh.triangles.len());
        for v in &preview.vertices {
            let n = Vec3::from_array(v.normal);
            assert!((n.length() - 1.0).abs() < 1e-4);
            // Box normals point away from the centre.
            assert!(n.dot(Vec3::from_array(v.position)) > 0.0);
        }
        assert_eq!(std::mem::size_of::<MeshVertex>(), 24);
    }
}
