//! An indexed triangle mesh and the checks and statistics the CLI's `info` reports.

use glam::Vec3;
use std::collections::{HashMap, HashSet};

/// An indexed triangle mesh. `normals` is either empty or holds one normal per position.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriMesh {
    /// Vertex positions.
    pub positions: Vec<Vec3>,
    /// Per-vertex unit normals (empty when not known).
    pub normals: Vec<Vec3>,
    /// Triangles as indices into `positions`.
    pub triangles: Vec<[u32; 3]>,
}

/// Summary statistics of a mesh (what `cns-edit info` prints).
#[derive(Clone, Debug, PartialEq)]
pub struct MeshStats {
    /// Number of vertices.
    pub vertices: usize,
    /// Number of triangles.
    pub triangles: usize,
    /// Axis-aligned bounds (min, max).
    pub bounds: (Vec3, Vec3),
    /// Every edge is shared by exactly two triangles with opposite orientation.
    pub watertight: bool,
    /// Edges used by only one triangle.
    pub boundary_edges: usize,
    /// Edges used by more than two triangles.
    pub non_manifold_edges: usize,
    /// Triangles whose vertex set repeats an earlier triangle's (either orientation).
    pub duplicate_faces: usize,
    /// Triangles with (near) zero area.
    pub degenerate_faces: usize,
}

impl TriMesh {
    /// A mesh from positions and triangles, without normals.
    pub fn new(positions: Vec<Vec3>, triangles: Vec<[u32; 3]>) -> Self {
        Self {
            positions,
            normals: Vec::new(),
            triangles,
        }
    }

    /// True when there is no triangle.
    pub fn is_empty(&self) -> bool {
        self.triangles.is_empty()
    }

    /// Axis-aligned bounds over the vertices that triangles use, `None` when empty.
    pub fn bounds(&self) -> Option<(Vec3, Vec3)> {
        let mut used = self
            .triangles
            .iter()
            .flatten()
            .map(|&i| self.positions[i as usize]);
        let first = used.next()?;
        Some(used.fold((first, first), |(lo, hi), p| (lo.min(p), hi.max(p))))
    }

    /// The three corners of triangle `t`.
    pub fn triangle(&self, t: usize) -> [Vec3; 3] {
        let [a, b, c] = self.triangles[t];
        [
            self.positions[a as usize],
            self.positions[b as usize],
            self.positions[c as usize],
        ]
    }

    /// Total surface area.
    pub fn area(&self) -> f32 {
        (0..self.triangles.len())
            .map(|t| {
                let [a, b, c] = self.triangle(t);
                0.5 * (b - a).cross(c - a).length()
            })
            .sum()
    }

    /// Recomputes per-vertex normals as area-weighted sums of face normals.
    pub fn compute_normals(&mut self) {
        let mut normals = vec![Vec3::ZERO; self.positions.len()];
        for t in 0..self.triangles.len() {
            let [a, b, c] = self.triangle(t);
            let n = (b - a).cross(c - a);
            for &i in &self.triangles[t] {
                normals[i as usize] += n;
            }
        }
        for n in &mut normals {
            *n = n.try_normalize().unwrap_or(Vec3::Y);
        }
        self.normals = normals;
    }

    /// Applies `f` to every position (and recomputes normals if there were any).
    pub fn transform_points(&mut self, f: impl Fn(Vec3) -> Vec3) {
        for p in &mut self.positions {
            *p = f(*p);
        }
        if !self.normals.is_empty() {
            self.compute_normals();
        }
    }

    /// Topology and quality statistics.
    pub fn stats(&self) -> MeshStats {
        let mut edge_uses: HashMap<(u32, u32), (u32, u32)> = HashMap::new();
        let mut seen_faces = HashSet::new();
        let mut duplicate_faces = 0;
        let mut degenerate_faces = 0;
        for (t, tri) in self.triangles.iter().enumerate() {
            let mut key = *tri;
            key.sort_unstable();
            if !seen_faces.insert(key) {
                duplicate_faces += 1;
            }
            // In f64: at 1e38 the squared lengths overflow f32 (a valid tetrahedron there
            // would count as degenerate).
            let [a, b, c] = self.triangle(t).map(Vec3::as_dvec3);
            let scale = (b - a).length_squared().max((c - a).length_squared());
            if (b - a).cross(c - a).length_squared() <= 1e-12 * scale * scale || scale == 0.0 {
                degenerate_faces += 1;
            }
            for k in 0..3 {
                let (u, v) = (tri[k], tri[(k + 1) % 3]);
                let entry = edge_uses.entry((u.min(v), u.max(v))).or_default();
                if u < v {
                    entry.0 += 1;
                } else {
                    entry.1 += 1;
                }
            }
        }
        let mut boundary_edges = 0;
        let mut non_manifold_edges = 0;
        let mut consistent = true;
        for &(fwd, back) in edge_uses.values() {
            match fwd + back {
                1 => boundary_edges += 1,
                2 => consistent &= fwd == 1 && back == 1,
                _ => non_manifold_edges += 1,
            }
        }
        MeshStats {
            vertices: self.positions.len(),
            triangles: self.triangles.len(),
            bounds: self.bounds().unwrap_or((Vec3::ZERO, Vec3::ZERO)),
            watertight: !self.triangles.is_empty()
                && boundary_edges == 0
                && non_manifold_edges == 0
                && consistent,
            boundary_edges,
            non_manifold_edges,
            duplicate_faces,
            degenerate_faces,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tetra() -> TriMesh {
        TriMesh::new(
            vec![Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::Z],
            vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        )
    }

    #[test]
    fn a_tetrahedron_far_out_is_not_degenerate() {
        for scale in [1e-30f32, 1.0, 1e38] {
            let mut m = tetra();
            m.transform_points(|p| p * scale);
            assert_eq!(m.stats().degenerate_faces, 0, "at scale {scale}");
        }
    }

    #[test]
    fn closed_tetrahedron_is_watertight() {
        let s = tetra().stats();
        assert!(s.watertight);
        assert_eq!(s.boundary_edges, 0);
        assert_eq!(s.duplicate_faces, 0);
    }

    #[test]
    fn open_and_duplicated_faces_are_reported() {
        let mut m = tetra();
        m.triangles.pop();
        assert_eq!(m.stats().boundary_edges, 3);
        assert!(!m.stats().watertight);
        let mut m = tetra();
        m.triangles.push([0, 1, 2]);
        let s = m.stats();
        assert_eq!(s.duplicate_faces, 1);
        assert!(!s.watertight);
    }
}
