//! A bounding volume hierarchy over a mesh's triangles (obvhs), with the two queries the
//! engine and editor need: the closest surface point to a query point (TSDF distances) and the
//! first hit along a ray (picking).
//!
//! obvhs builds the tree and casts rays; the closest-point traversal is ours: a depth-first
//! walk over obvhs' `Bvh2` nodes, nearer child first, pruned by the squared distance from the
//! query to each node's box.

use glam::{Vec3, Vec3A};
use obvhs::{
    BvhBuildParams, bvh2::Bvh2, bvh2::builder::build_bvh2_from_tris, ray::Ray, triangle::Triangle,
};

use super::mesh::TriMesh;

/// The closest point on a mesh to a query point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClosestHit {
    /// Distance from the query point to the surface.
    pub distance: f32,
    /// Index of the triangle the closest point lies on.
    pub triangle: u32,
    /// The closest surface point.
    pub point: Vec3,
}

/// The first intersection of a ray with a mesh.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RayHit {
    /// Ray parameter of the hit (`origin + t * direction`).
    pub t: f32,
    /// Index of the triangle that was hit.
    pub triangle: u32,
    /// The hit point.
    pub point: Vec3,
}

/// A BVH over the triangles of one mesh.
pub struct MeshBvh {
    bvh: Bvh2,
    triangles: Vec<Triangle>,
}

impl MeshBvh {
    /// Builds the hierarchy over `mesh`'s triangles (degenerate ones included).
    pub fn new(mesh: &TriMesh) -> Self {
        let triangles: Vec<Triangle> = (0..mesh.triangles.len())
            .map(|t| {
                let [a, b, c] = mesh.triangle(t);
                Triangle {
                    v0: a.into(),
                    v1: b.into(),
                    v2: c.into(),
                }
            })
            .collect();
        let mut build_time = std::time::Duration::ZERO;
        let bvh = if triangles.is_empty() {
            Bvh2::default()
        } else {
            build_bvh2_from_tris(&triangles, BvhBuildParams::fast_build(), &mut build_time)
        };
        Self { bvh, triangles }
    }

    /// Number of triangles in the hierarchy.
    pub fn len(&self) -> usize {
        self.triangles.len()
    }

    /// True when the mesh had no triangles.
    pub fn is_empty(&self) -> bool {
        self.triangles.is_empty()
    }

    /// The closest surface point to `p` that is at most `max_distance` away, if any.
    pub fn closest_point(&self, p: Vec3, max_distance: f32) -> Option<ClosestHit> {
        let nodes = &self.bvh.nodes;
        if nodes.is_empty() {
            return None;
        }
        let q = Vec3A::from(p);
        let mut best_d2 = max_distance * max_distance;
        let mut best: Option<(u32, Vec3A)> = None;
        let mut stack: [u32; 128] = [0; 128];
        let mut top = 1usize;
        stack[0] = 0;
        while top > 0 {
            top -= 1;
            let node = &nodes[stack[top] as usize];
            if box_distance_squared(node.aabb.min, node.aabb.max, q) > best_d2 {
                continue;
            }
            if node.prim_count > 0 {
                let first = node.first_index as usize;
                for &prim in &self.bvh.primitive_indices[first..first + node.prim_count as usize] {
                    let tri = &self.triangles[prim as usize];
                    let c = closest_point_on_triangle(q, tri.v0, tri.v1, tri.v2);
                    let d2 = (c - q).length_squared();
                    if d2 <= best_d2 {
                        best_d2 = d2;
                        best = Some((prim, c));
                    }
                }
            } else {
                let left = node.first_index;
                let right = left + 1;
                let dl = {
                    let n = &nodes[left as usize];
                    box_distance_squared(n.aabb.min, n.aabb.max, q)
                };
                let dr = {
                    let n = &nodes[right as usize];
                    box_distance_squared(n.aabb.min, n.aabb.max, q)
                };
                // Push the farther child first so the nearer one is visited next.
                let (far, d_far, near, d_near) = if dl <= dr {
                    (right, dr, left, dl)
                } else {
                    (left, dl, right, dr)
                };
                if top + 2 > stack.len() {
                    // Degenerate (very deep) tree: fall back to a linear scan of this subtree.
                    return self.closest_point_linear(p, max_distance);
                }
                if d_far <= best_d2 {
                    stack[top] = far;
                    top += 1;
                }
                if d_near <= best_d2 {
                    stack[top] = near;
                    top += 1;
                }
            }
        }
        best.map(|(triangle, point)| ClosestHit {
            distance: best_d2.sqrt(),
            triangle,
            point: point.into(),
        })
    }

    fn closest_point_linear(&self, p: Vec3, max_distance: f32) -> Option<ClosestHit> {
        let q = Vec3A::from(p);
        let mut best: Option<ClosestHit> = None;
        let mut best_d2 = max_distance * max_distance;
        for (t, tri) in self.triangles.iter().enumerate() {
            let c = closest_point_on_triangle(q, tri.v0, tri.v1, tri.v2);
            let d2 = (c - q).length_squared();
            if d2 <= best_d2 {
                best_d2 = d2;
                best = Some(ClosestHit {
                    distance: d2.sqrt(),
                    triangle: t as u32,
                    point: c.into(),
                });
            }
        }
        best
    }

    /// The first triangle hit by the ray `origin + t * direction`, `t` in `[0, max_t]`.
    pub fn ray_cast(&self, origin: Vec3, direction: Vec3, max_t: f32) -> Option<RayHit> {
        if self.bvh.nodes.is_empty() || direction.length_squared() == 0.0 {
            return None;
        }
        let ray = Ray::new(origin.into(), direction.into(), 0.0, max_t);
        let mut hit = obvhs::ray::RayHit::none();
        // obvhs hands the closure slots of `primitive_indices`, not triangle ids.
        let slots = &self.bvh.primitive_indices;
        let found = self.bvh.ray_traverse(ray, &mut hit, |ray, slot| {
            self.triangles[slots[slot] as usize].intersect(ray)
        });
        found.then(|| RayHit {
            t: hit.t,
            triangle: slots[hit.primitive_id as usize],
            point: origin + direction * hit.t,
        })
    }
}

/// Squared distance from `q` to the box `[min, max]` (0 inside).
#[inline]
fn box_distance_squared(min: Vec3A, max: Vec3A, q: Vec3A) -> f32 {
    let d = (min - q).max(q - max).max(Vec3A::ZERO);
    d.length_squared()
}

/// The point of triangle `abc` closest to `p` (Ericson, Real-Time Collision Detection 5.1.5).
#[inline]
pub fn closest_point_on_triangle(p: Vec3A, a: Vec3A, b: Vec3A, c: Vec3A) -> Vec3A {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(ap);
    let d2 = ac.dot(ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = p - b;
    let d3 = ab.dot(bp);
    let d4 = ac.dot(bp);
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return a + ab * v;
    }
    let cp = p - c;
    let d5 = ab.dot(cp);
    let d6 = ac.dot(cp);
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return a + ac * w;
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return b + (c - b) * w;
    }
    let denom = va + vb + vc;
    if denom.abs() < f32::MIN_POSITIVE {
        // Degenerate triangle: the closest of its three edges.
        let candidates = [
            closest_on_segment(p, a, b),
            closest_on_segment(p, b, c),
            closest_on_segment(p, a, c),
        ];
        return candidates
            .into_iter()
            .min_by(|x, y| {
                (*x - p)
                    .length_squared()
                    .total_cmp(&(*y - p).length_squared())
            })
            .unwrap_or(a);
    }
    let v = vb / denom;
    let w = vc / denom;
    a + ab * v + ac * w
}

#[inline]
fn closest_on_segment(p: Vec3A, a: Vec3A, b: Vec3A) -> Vec3A {
    let ab = b - a;
    let len2 = ab.length_squared();
    if len2 == 0.0 {
        return a;
    }
    a + ab * ((p - a).dot(ab) / len2).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng, rngs::StdRng};

    fn random_soup(rng: &mut StdRng, n: usize) -> TriMesh {
        let mut positions = Vec::new();
        let mut triangles = Vec::new();
        for t in 0..n {
            let c = Vec3::new(rng.random(), rng.random(), rng.random()) * 2.0 - Vec3::ONE;
            for _ in 0..3 {
                let o = Vec3::new(rng.random(), rng.random(), rng.random()) * 0.2 - 0.1;
                positions.push(c + o);
            }
            let b = 3 * t as u32;
            triangles.push([b, b + 1, b + 2]);
        }
        TriMesh::new(positions, triangles)
    }

    #[test]
    fn closest_point_matches_brute_force() {
        let mut rng = StdRng::seed_from_u64(7);
        let mesh = random_soup(&mut rng, 500);
        let bvh = MeshBvh::new(&mesh);
        for _ in 0..300 {
            let p = Vec3::new(rng.random(), rng.random(), rng.random()) * 2.4 - 1.2;
            let fast = bvh.closest_point(p, f32::INFINITY).expect("non-empty mesh");
            let slow = bvh
                .closest_point_linear(p, f32::INFINITY)
                .expect("non-empty");
            assert!(
                (fast.distance - slow.distance).abs() < 1e-5,
                "{fast:?} vs {slow:?}"
            );
        }
        // With a small radius, far points find nothing.
        assert!(bvh.closest_point(Vec3::splat(10.0), 0.5).is_none());
    }

    #[test]
    fn closest_point_on_triangle_regions() {
        let (a, b, c) = (Vec3A::ZERO, Vec3A::X, Vec3A::Y);
        assert_eq!(
            closest_point_on_triangle(Vec3A::new(-1.0, -1.0, 0.0), a, b, c),
            a
        );
        let inside = closest_point_on_triangle(Vec3A::new(0.2, 0.2, 3.0), a, b, c);
        assert!((inside - Vec3A::new(0.2, 0.2, 0.0)).length() < 1e-6);
        let e = closest_point_on_triangle(Vec3A::new(1.0, 1.0, 0.0), a, b, c);
        assert!((e - Vec3A::new(0.5, 0.5, 0.0)).length() < 1e-6);
        // Degenerate (collinear) triangle.
        let d =
            closest_point_on_triangle(Vec3A::new(0.5, 1.0, 0.0), a, b, Vec3A::new(2.0, 0.0, 0.0));
        assert!((d - Vec3A::new(0.5, 0.0, 0.0)).length() < 1e-6);
    }

    #[test]
    fn ray_cast_hits_nearest_triangle() {
        let mesh = TriMesh::new(
            vec![
                Vec3::new(-1.0, -1.0, 0.0),
                Vec3::new(1.0, -1.0, 0.0),
                Vec3::new(0.0, 1.0, 0.0),
                Vec3::new(-1.0, -1.0, 0.5),
                Vec3::new(1.0, -1.0, 0.5),
                Vec3::new(0.0, 1.0, 0.5),
            ],
            vec![[0, 1, 2], [3, 4, 5]],
        );
        let bvh = MeshBvh::new(&mesh);
        let hit = bvh
            .ray_cast(Vec3::new(0.0, 0.0, 2.0), -Vec3::Z, 100.0)
            .expect("ray hits");
        assert_eq!(hit.triangle, 1);
        assert!((hit.t - 1.5).abs() < 1e-5);
        assert!(
            bvh.ray_cast(Vec3::new(5.0, 0.0, 2.0), -Vec3::Z, 100.0)
                .is_none()
        );
    }
}
