//! Picking: which surface point lies under the pointer. An obvhs BVH over the current mesh
//! ([`MeshBvh`]) is cast along the camera's primary ray, the same ray the shader marches.

use cns_edit_engine::geometry::{TriMesh, bvh::MeshBvh};
use glam::{Vec2, Vec3};

use crate::viewport::OrbitCamera;

/// The farthest a pick ray looks, world units.
const MAX_PICK_DISTANCE: f32 = 1000.0;

/// A surface point under the pointer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pick {
    /// The point on the surface.
    pub point: Vec3,
    /// The unit normal of the triangle hit (facing the camera).
    pub normal: Vec3,
    /// Distance along the ray from its origin (the camera's near plane).
    pub distance: f32,
}

/// The BVH of one mesh, for picking.
pub struct Picker {
    bvh: MeshBvh,
    mesh_triangles: Vec<[Vec3; 3]>,
}

impl Picker {
    /// Builds the hierarchy over `mesh`.
    pub fn new(mesh: &TriMesh) -> Self {
        let started = std::time::Instant::now();
        let bvh = MeshBvh::new(mesh);
        let mesh_triangles = (0..mesh.triangles.len())
            .map(|t| mesh.triangle(t))
            .collect();
        tracing::debug!(
            triangles = mesh.triangles.len(),
            ms = started.elapsed().as_secs_f64() * 1e3,
            "picking BVH built"
        );
        Self {
            bvh,
            mesh_triangles,
        }
    }

    /// The first surface point along `(origin, dir)`.
    pub fn pick_ray(&self, origin: Vec3, dir: Vec3) -> Option<Pick> {
        let hit = self.bvh.ray_cast(origin, dir, MAX_PICK_DISTANCE)?;
        let [a, b, c] = self.mesh_triangles.get(hit.triangle as usize)?;
        let mut normal = (*b - *a).cross(*c - *a).normalize_or_zero();
        if normal.dot(dir) > 0.0 {
            normal = -normal;
        }
        Some(Pick {
            point: hit.point,
            normal,
            distance: hit.t,
        })
    }

    /// The surface point under `pixel` of a viewport of `size` seen by `camera` (pixel and
    /// size in the same units, origin top-left).
    pub fn pick(&self, camera: &OrbitCamera, pixel: Vec2, size: Vec2) -> Option<Pick> {
        let (origin, dir) = camera.ray(pixel, size);
        self.pick_ray(origin, dir)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cns_edit_engine::geometry::primitives;

    #[test]
    fn picks_the_front_of_a_box_through_the_centre_pixel() {
        let mesh = primitives::cuboid(Vec3::splat(-0.5), Vec3::splat(0.5));
        let picker = Picker::new(&mesh);
        let mut camera = OrbitCamera::default();
        camera.frame(Vec3::splat(-0.5), Vec3::splat(0.5), 1.0);
        let size = Vec2::new(100.0, 100.0);
        let pick = picker
            .pick(&camera, size * 0.5, size)
            .expect("hits the box");
        // The hit lies on the box's surface, on the side facing the camera.
        let p = pick.point;
        assert!((p.abs().max_element() - 0.5).abs() < 1e-4, "{p}");
        assert!(pick.normal.dot(camera.backward()) > 0.0);
        let (origin, _) = camera.ray(size * 0.5, size);
        assert!((pick.distance - origin.distance(p)).abs() < 1e-3);
        // A corner pixel looks past the box.
        assert!(picker.pick(&camera, Vec2::new(1.0, 1.0), size).is_none());
    }
}
