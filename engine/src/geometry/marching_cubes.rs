//! Surface extraction: a closed, consistently oriented triangle mesh of a volume's iso-surface.
//!
//! # Method
//!
//! Marching cubes over the cubes whose corners are the volume's cell centres, with a case
//! table that is crack-free and manifold by construction (see `marching_cubes_tables.rs`):
//! ambiguous faces are decided from the face's four signs alone (inside corners joined across
//! the face), the contour on the cube's surface is followed into closed loops, and each loop is
//! triangulated without new vertices under a rule that stops two neighbouring cubes from
//! drawing the same diagonal. Because a face's segments depend only on that face, the two cubes
//! sharing it draw the same segments in opposite directions; every other mesh edge is a diagonal
//! inside one cube. The unit tests of the table check this exhaustively (every case, and every
//! pair of cases on either side of a face), which proves that the output of any volume has every
//! edge used exactly twice, in opposite directions ([`TriMesh::stats`]`().watertight`).
//!
//! Samples outside the grid count as outside: the grid is padded (conceptually, no copy) with
//! a layer of positive samples, so shapes touching the boundary are capped. A cap vertex sits
//! half-way between the last sample and the padding, i.e. on the face of [-1, 1]^3, with the
//! outward axis as its normal.
//!
//! A sample is inside when `value < iso`; a value equal to `iso` (or NaN) counts as outside.
//! Vertices are placed by linear interpolation, kept at least [`MIN_EDGE_FRACTION`] of the
//! cell away from either end of their edge, so a surface through a sample gives tiny but never
//! zero-area triangles and distinct vertices. Normals are the field's central-difference
//! gradients at the two samples (one-sided at the grid's faces), interpolated and normalised;
//! they point towards increasing value (outwards), and triangles are counter-clockwise seen
//! from outside.
//!
//! # Speed
//!
//! The signs are first packed into bit rows (64 samples per word). Crossed edges and cubes with
//! a sign change are then found with word-wide bit operations, so empty space costs a few
//! instructions per 64 cubes. Vertices are made per x-plane in parallel (one per crossed grid
//! edge, in a fixed order, no hash map); triangles per x-slab in parallel, with a dense
//! edge-to-vertex index array for the slab's two planes that is rebuilt from the same bit
//! rows in the same order. The result is deterministic.

#[path = "marching_cubes_tables.rs"]
mod tables;

use glam::Vec3;
use rayon::prelude::*;

use super::mesh::TriMesh;
use super::volume::Volume;

/// The closest a vertex may come to either end of its grid edge, as a fraction of the edge.
pub const MIN_EDGE_FRACTION: f32 = 1e-3;

/// Extracts the iso-surface `value == iso` of `volume` as a watertight triangle mesh.
///
/// Inside is `value < iso`. Positions are in the volume's world frame ([-1, 1]^3); per-vertex
/// normals are unit gradients of the field; every crossed grid edge has exactly one vertex.
/// The mesh is empty when no sample is inside or `n` is 0. A volume whose `data` does not
/// hold `n^3` values also gives an empty mesh (and an error log), since its layout is unknown.
pub fn extract(volume: &Volume, iso: f32) -> TriMesh {
    let n = volume.n;
    if n == 0 || volume.data.len() != n * n * n {
        if volume.data.len() != n * n * n {
            tracing::error!(
                n,
                len = volume.data.len(),
                "marching cubes: volume data length is not n^3"
            );
        }
        return TriMesh::default();
    }
    let grid = Grid::new(volume, iso);

    // Vertices, one x-plane of grid points at a time.
    let planes: Vec<(Vec<Vec3>, Vec<Vec3>)> = (0..grid.np)
        .into_par_iter()
        .map(|plane| grid.plane_vertices(plane))
        .collect();
    let total: usize = planes.iter().map(|(p, _)| p.len()).sum();
    if total == 0 {
        return TriMesh::default();
    }
    if u32::try_from(total).is_err() {
        tracing::error!(
            total,
            "marching cubes: more vertices than u32 indices allow"
        );
        return TriMesh::default();
    }
    // Global index of each plane's first vertex (and the total at the end).
    let offsets: Vec<u32> = std::iter::once(0)
        .chain(planes.iter().scan(0u32, |sum, (p, _)| {
            *sum += p.len() as u32;
            Some(*sum)
        }))
        .collect();

    // Triangles, one x-slab of cubes at a time.
    let slabs: Vec<Vec<[u32; 3]>> = (0..grid.np - 1)
        .into_par_iter()
        .map_init(
            || SlabScratch::new(grid.np),
            |scratch, slab| grid.slab_triangles(slab, &offsets, scratch),
        )
        .collect();

    let mut positions = Vec::with_capacity(total);
    let mut normals = Vec::with_capacity(total);
    for (p, nrm) in planes {
        positions.extend_from_slice(&p);
        normals.extend_from_slice(&nrm);
    }
    let mut triangles = Vec::with_capacity(slabs.iter().map(Vec::len).sum());
    for s in slabs {
        triangles.extend_from_slice(&s);
    }
    TriMesh {
        positions,
        normals,
        triangles,
    }
}

/// The padded sample grid: `np = n + 2` points per axis, point `P` is volume cell `P - 1`,
/// points on the outer layer (`0` or `np - 1` on any axis) are padding (outside).
struct Grid<'a> {
    volume: &'a Volume,
    iso: f32,
    /// Volume cells per axis.
    n: usize,
    /// Padded points per axis.
    np: usize,
    /// Words per bit row.
    words: usize,
    /// Inside bits: row `(I, J)` at `(I * np + J) * words`, bit `K` of the row = point `(I, J, K)`.
    signs: Vec<u64>,
    /// Cell size in world units.
    h: f32,
}

/// Per-thread buffers for [`Grid::slab_triangles`]: vertex index of each crossed edge of the
/// slab's low and high planes, at `(J * np + K) * 3 + axis`.
struct SlabScratch {
    low: Vec<u32>,
    high: Vec<u32>,
}

impl SlabScratch {
    fn new(np: usize) -> Self {
        Self {
            low: vec![0; np * np * 3],
            high: vec![0; np * np * 3],
        }
    }
}

impl<'a> Grid<'a> {
    fn new(volume: &'a Volume, iso: f32) -> Self {
        let n = volume.n;
        let np = n + 2;
        let words = np.div_ceil(64);
        let mut signs = vec![0u64; np * np * words];
        signs
            .par_chunks_mut(np * words)
            .enumerate()
            .for_each(|(plane, rows)| {
                if plane == 0 || plane == np - 1 {
                    return;
                }
                for j in 1..=n {
                    let row = &mut rows[j * words..(j + 1) * words];
                    let start = ((plane - 1) * n + (j - 1)) * n;
                    // Value k goes to bit k + 1 (bit 0 is the padding).
                    for (w, chunk) in volume.data[start..start + n].chunks(64).enumerate() {
                        let mut mask = 0u64;
                        for (b, &v) in chunk.iter().enumerate() {
                            mask |= u64::from(v < iso) << b;
                        }
                        row[w] |= mask << 1;
                        if mask >> 63 != 0 {
                            row[w + 1] |= 1;
                        }
                    }
                }
            });
        Self {
            volume,
            iso,
            n,
            np,
            words,
            signs,
            h: volume.voxel_size(),
        }
    }

    /// The bit row of points `(plane, j, *)`.
    #[inline]
    fn row(&self, plane: usize, j: usize) -> &[u64] {
        let start = (plane * self.np + j) * self.words;
        &self.signs[start..start + self.words]
    }

    /// Calls `f(j, k, axis)` for every crossed grid edge owned by x-plane `plane` (the y and z
    /// edges inside it and the x edges to the next plane), in a fixed order.
    fn for_each_crossing(&self, plane: usize, mut f: impl FnMut(usize, usize, usize)) {
        let np = self.np;
        for j in 0..np {
            let row = self.row(plane, j);
            if plane + 1 < np {
                let next = self.row(plane + 1, j);
                for (w, (&a, &b)) in row.iter().zip(next).enumerate() {
                    for_each_bit(a ^ b, w, |k| f(j, k, 0));
                }
            }
            if j + 1 < np {
                let next = self.row(plane, j + 1);
                for (w, (&a, &b)) in row.iter().zip(next).enumerate() {
                    for_each_bit(a ^ b, w, |k| f(j, k, 1));
                }
            }
            for w in 0..self.words {
                let shifted = shift_down(row, w);
                for_each_bit(row[w] ^ shifted, w, |k| f(j, k, 2));
            }
        }
    }

    /// World position of padded point `p` along one axis.
    #[inline]
    fn coord(&self, p: usize) -> f32 {
        -1.0 + (p as f32 - 0.5) * self.h
    }

    #[inline]
    fn is_padding(&self, p: [usize; 3]) -> bool {
        p.iter().any(|&c| c == 0 || c == self.np - 1)
    }

    /// Value at a non-padding point.
    #[inline]
    fn value(&self, p: [usize; 3]) -> f32 {
        self.volume.get(p[0] - 1, p[1] - 1, p[2] - 1)
    }

    /// Central-difference gradient at a non-padding point (one-sided at the grid's faces), in
    /// value per grid step.
    fn gradient(&self, p: [usize; 3]) -> Vec3 {
        let c = [p[0] - 1, p[1] - 1, p[2] - 1];
        let mut g = [0.0f32; 3];
        for (axis, g_axis) in g.iter_mut().enumerate() {
            let lo = c[axis].saturating_sub(1);
            let hi = (c[axis] + 1).min(self.n - 1);
            if hi == lo {
                continue;
            }
            let (mut a, mut b) = (c, c);
            a[axis] = lo;
            b[axis] = hi;
            let va = self.volume.get(a[0], a[1], a[2]);
            let vb = self.volume.get(b[0], b[1], b[2]);
            *g_axis = (vb - va) / (hi - lo) as f32;
        }
        Vec3::from_array(g)
    }

    /// Position and normal of the vertex on the crossed edge from point `p0` along `axis`.
    fn edge_vertex(&self, p0: [usize; 3], axis: usize) -> (Vec3, Vec3) {
        let mut p1 = p0;
        p1[axis] += 1;
        let world = |p: [usize; 3]| Vec3::new(self.coord(p[0]), self.coord(p[1]), self.coord(p[2]));
        let (w0, w1) = (world(p0), world(p1));
        let mut dir = Vec3::ZERO;
        dir[axis] = 1.0;
        // Outward along the edge: from the inside end to the outside end.
        let p0_inside = self.is_inside(p0);
        let outward = if p0_inside { dir } else { -dir };
        if self.is_padding(p0) || self.is_padding(p1) {
            // Cap vertex on the boundary of [-1, 1]^3 (exactly, whatever the rounding).
            let mut position = w0;
            position[axis] = if p0[axis] == 0 { -1.0 } else { 1.0 };
            return (position, outward);
        }
        let (v0, v1) = (self.value(p0), self.value(p1));
        let t = (self.iso - v0) / (v1 - v0);
        let t = if t.is_finite() { t } else { 0.5 };
        let t = t.clamp(MIN_EDGE_FRACTION, 1.0 - MIN_EDGE_FRACTION);
        let position = w0.lerp(w1, t);
        let normal = self
            .gradient(p0)
            .lerp(self.gradient(p1), t)
            .try_normalize()
            .unwrap_or(outward);
        (position, normal)
    }

    #[inline]
    fn is_inside(&self, p: [usize; 3]) -> bool {
        let row = self.row(p[0], p[1]);
        (row[p[2] / 64] >> (p[2] % 64)) & 1 == 1
    }

    /// Positions and normals of the vertices on the edges x-plane `plane` owns.
    fn plane_vertices(&self, plane: usize) -> (Vec<Vec3>, Vec<Vec3>) {
        let mut positions = Vec::new();
        let mut normals = Vec::new();
        self.for_each_crossing(plane, |j, k, axis| {
            let (p, nrm) = self.edge_vertex([plane, j, k], axis);
            positions.push(p);
            normals.push(nrm);
        });
        (positions, normals)
    }

    /// Fills `index` with the global vertex index of every crossed edge owned by `plane`.
    fn fill_indices(&self, plane: usize, first: u32, index: &mut [u32]) {
        let np = self.np;
        let mut next = first;
        self.for_each_crossing(plane, |j, k, axis| {
            index[(j * np + k) * 3 + axis] = next;
            next += 1;
        });
    }

    /// Triangles of the cubes between x-planes `slab` and `slab + 1`.
    fn slab_triangles(
        &self,
        slab: usize,
        offsets: &[u32],
        scratch: &mut SlabScratch,
    ) -> Vec<[u32; 3]> {
        let np = self.np;
        let mut out = Vec::new();
        if offsets[slab] == offsets[slab + 2] {
            // Neither plane has a crossed edge, so no cube here has a sign change.
            return out;
        }
        self.fill_indices(slab, offsets[slab], &mut scratch.low);
        // Only the high plane's y and z edges are used here, but its x edges are numbered too
        // so that the numbering matches `plane_vertices`.
        self.fill_indices(slab + 1, offsets[slab + 1], &mut scratch.high);

        let table = tables::cases();
        // Per cube edge: which plane's index array and the offset from the cube's (j, k) entry.
        let edge_ref: [(bool, usize); 12] = std::array::from_fn(|e| {
            let (axis, corner) = tables::edge(e);
            let [dx, dy, dz] = tables::corner_offset(corner);
            (dx == 1, (dy * np + dz) * 3 + axis)
        });
        let words = self.words;
        for j in 0..np - 1 {
            let r = [
                self.row(slab, j),
                self.row(slab, j + 1),
                self.row(slab + 1, j),
                self.row(slab + 1, j + 1),
            ];
            for w in 0..words {
                let any = r[0][w] | r[1][w] | r[2][w] | r[3][w];
                let all = r[0][w] & r[1][w] & r[2][w] & r[3][w];
                let any_next = shift_down(r[0], w)
                    | shift_down(r[1], w)
                    | shift_down(r[2], w)
                    | shift_down(r[3], w);
                let all_next = shift_down(r[0], w)
                    & shift_down(r[1], w)
                    & shift_down(r[2], w)
                    & shift_down(r[3], w);
                let active = (any | any_next) & !(all & all_next);
                for_each_bit(active, w, |k| {
                    let case = cube_case(&r, k);
                    let base = (j * np + k) * 3;
                    for t in table[case].triangles() {
                        out.push(t.map(|e| {
                            let (high, delta) = edge_ref[usize::from(e)];
                            let index = if high { &scratch.high } else { &scratch.low };
                            index[base + delta]
                        }));
                    }
                });
            }
        }
        out
    }
}

/// Sign configuration of the cube at `k` between the bit rows `r` =
/// `[(i, j), (i, j + 1), (i + 1, j), (i + 1, j + 1)]`.
#[inline]
fn cube_case(r: &[&[u64]; 4], k: usize) -> usize {
    let bit = |row: &[u64], k: usize| ((row[k / 64] >> (k % 64)) & 1) as usize;
    let mut case = 0;
    for (ri, row) in r.iter().enumerate() {
        let dx = ri >> 1;
        let dy = ri & 1;
        for dz in 0..2 {
            case |= bit(row, k + dz) << (dx | dy << 1 | dz << 2);
        }
    }
    case
}

/// Word `w` of `row` shifted down by one bit: bit `k` of the result is bit `k + 1` of the row.
#[inline]
fn shift_down(row: &[u64], w: usize) -> u64 {
    let carry = row.get(w + 1).map_or(0, |&next| next << 63);
    (row[w] >> 1) | carry
}

/// Calls `f(bit index in the row)` for every set bit of word `w`.
#[inline]
fn for_each_bit(mut bits: u64, w: usize, mut f: impl FnMut(usize)) {
    while bits != 0 {
        let b = bits.trailing_zeros() as usize;
        f(w * 64 + b);
        bits &= bits - 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    fn sdf_volume(n: usize, f: impl Fn(Vec3) -> f32) -> Volume {
        let proto = Volume::filled(n, 0.0);
        Volume::from_fn(n, |i, j, k| f(proto.cell_center(i, j, k)))
    }

    fn sphere(n: usize, radius: f32) -> Volume {
        sdf_volume(n, |p| p.length() - radius)
    }

    fn torus(n: usize) -> Volume {
        sdf_volume(n, |p| {
            let q = glam::Vec2::new(glam::Vec2::new(p.x, p.z).length() - 0.55, p.y);
            q.length() - 0.2
        })
    }

    fn box_sdf(p: Vec3, centre: Vec3, half: Vec3) -> f32 {
        let q = (p - centre).abs() - half;
        q.max(Vec3::ZERO).length() + q.max_element().min(0.0)
    }

    /// A bench: a thin seat, a thin back rest and four thin legs.
    fn bench(n: usize) -> Volume {
        sdf_volume(n, |p| {
            let seat = box_sdf(p, Vec3::new(0.0, 0.0, 0.0), Vec3::new(0.8, 0.03, 0.25));
            let back = box_sdf(p, Vec3::new(0.0, 0.35, -0.23), Vec3::new(0.8, 0.3, 0.02));
            let mut d = seat.min(back);
            for (x, z) in [(-0.7, -0.2), (0.7, -0.2), (-0.7, 0.2), (0.7, 0.2)] {
                d = d.min(box_sdf(
                    p,
                    Vec3::new(x, -0.4, z),
                    Vec3::new(0.03, 0.4, 0.03),
                ));
            }
            d
        })
    }

    /// Smooth noise: a coarse random grid upsampled trilinearly (values in [-1, 1]).
    fn smooth_noise(n: usize, coarse: usize, seed: u64) -> Volume {
        let mut rng = StdRng::seed_from_u64(seed);
        let lattice = Volume::from_fn(coarse, |_, _, _| rng.random_range(-1.0f32..1.0));
        let proto = Volume::filled(n, 0.0);
        Volume::from_fn(n, |i, j, k| lattice.sample(proto.cell_center(i, j, k)))
    }

    fn white_noise(n: usize, seed: u64, inside_probability: f64) -> Volume {
        let mut rng = StdRng::seed_from_u64(seed);
        Volume::from_fn(n, |_, _, _| {
            let inside = rng.random_bool(inside_probability);
            let magnitude = rng.random_range(0.01f32..1.0);
            if inside { -magnitude } else { magnitude }
        })
    }

    fn signed_volume(mesh: &TriMesh) -> f64 {
        (0..mesh.triangles.len())
            .map(|t| {
                let [a, b, c] = mesh.triangle(t).map(|p| p.as_dvec3());
                a.dot(b.cross(c)) / 6.0
            })
            .sum()
    }

    /// Crossed edges of the padded grid, counted the slow way.
    fn crossed_edges(volume: &Volume, iso: f32) -> usize {
        let n = volume.n as isize;
        let inside = |i: isize, j: isize, k: isize| {
            let r = 0..n;
            r.contains(&i)
                && r.contains(&j)
                && r.contains(&k)
                && volume.get(i as usize, j as usize, k as usize) < iso
        };
        let mut count = 0;
        for i in -1..=n {
            for j in -1..=n {
                for k in -1..=n {
                    let a = inside(i, j, k);
                    count += usize::from(a != inside(i + 1, j, k));
                    count += usize::from(a != inside(i, j + 1, k));
                    count += usize::from(a != inside(i, j, k + 1));
                }
            }
        }
        count
    }

    /// Checks everything `extract` promises and returns the mesh.
    fn check(volume: &Volume, iso: f32, what: &str) -> TriMesh {
        let mesh = extract(volume, iso);
        let stats = mesh.stats();
        assert!(stats.watertight, "{what}: not watertight: {stats:?}");
        assert_eq!(stats.degenerate_faces, 0, "{what}: {stats:?}");
        assert_eq!(stats.duplicate_faces, 0, "{what}: {stats:?}");
        assert_eq!(
            mesh.positions.len(),
            crossed_edges(volume, iso),
            "{what}: one vertex per crossed edge"
        );
        assert_eq!(mesh.normals.len(), mesh.positions.len(), "{what}");
        let mut used = vec![false; mesh.positions.len()];
        for &i in mesh.triangles.iter().flatten() {
            used[i as usize] = true;
        }
        assert!(used.iter().all(|&u| u), "{what}: unused vertex");
        for (p, nrm) in mesh.positions.iter().zip(&mesh.normals) {
            assert!(
                p.abs().max_element() <= 1.0 + 1e-6,
                "{what}: vertex {p} outside the grid"
            );
            assert!((nrm.length() - 1.0).abs() < 1e-4, "{what}: normal {nrm}");
        }
        let vol = signed_volume(&mesh);
        assert!(vol > 0.0, "{what}: signed volume {vol} (inside out?)");
        mesh
    }

    #[test]
    fn sphere_is_closed_accurate_and_outward() {
        let (n, r) = (48, 0.6);
        let mesh = check(&sphere(n, r), 0.0, "sphere");
        let exact = 4.0 / 3.0 * std::f64::consts::PI * f64::from(r).powi(3);
        let vol = signed_volume(&mesh);
        assert!(
            (vol - exact).abs() < 0.01 * exact,
            "volume {vol} vs {exact}"
        );
        for (p, nrm) in mesh.positions.iter().zip(&mesh.normals) {
            assert!((p.length() - r).abs() < 0.01, "vertex {p} off the sphere");
            assert!(nrm.dot(p.normalize()) > 0.99, "normal {nrm} at {p}");
        }
        // Triangles are counter-clockwise seen from outside.
        for t in 0..mesh.triangles.len() {
            let [a, b, c] = mesh.triangle(t);
            assert!((b - a).cross(c - a).dot(a + b + c) > 0.0);
        }
    }

    #[test]
    fn torus_box_and_bench_are_watertight() {
        let torus_mesh = check(&torus(40), 0.0, "torus");
        // A torus has Euler characteristic 0.
        let edges = torus_mesh.triangles.len() * 3 / 2;
        let euler =
            torus_mesh.positions.len() as i64 - edges as i64 + torus_mesh.triangles.len() as i64;
        assert_eq!(euler, 0);
        let cube = sdf_volume(32, |p| {
            box_sdf(p, Vec3::splat(0.1), Vec3::new(0.5, 0.3, 0.6))
        });
        let box_mesh = check(&cube, 0.0, "box");
        let vol = signed_volume(&box_mesh);
        assert!((vol - 0.72).abs() < 0.03, "box volume {vol}");
        check(&bench(64), 0.0, "bench");
        check(&bench(23), 0.0, "bench at low resolution");
    }

    #[test]
    fn shapes_touching_the_boundary_are_capped() {
        // A sphere larger than the grid: the surface is capped on the faces of [-1, 1]^3.
        let mesh = check(&sphere(24, 1.2), 0.0, "big sphere");
        let (lo, hi) = mesh.bounds().unwrap();
        assert_eq!(lo, Vec3::splat(-1.0));
        assert_eq!(hi, Vec3::splat(1.0));
        // Everything inside: the surface is the boundary of [-1, 1]^3.
        let full = Volume::filled(8, -1.0);
        let mesh = check(&full, 0.0, "full grid");
        // (marching cubes bevels the cube's edges and corners by half a cell)
        let vol = signed_volume(&mesh);
        assert!(
            vol < 8.0 && vol > 8.0 - 12.0 * 2.0 * 0.125 * 0.125,
            "full grid volume {vol}"
        );
        assert_eq!(mesh.bounds(), Some((Vec3::splat(-1.0), Vec3::splat(1.0))));
        // A slab through the whole grid.
        check(&sdf_volume(20, |p| p.y.abs() - 0.3), 0.0, "slab");
        // A single cell.
        let mesh = check(&Volume::filled(1, -1.0), 0.0, "one cell");
        assert_eq!(mesh.positions.len(), 6);
    }

    #[test]
    fn empty_and_degenerate_inputs() {
        assert!(extract(&Volume::filled(8, 1.0), 0.0).is_empty());
        assert!(extract(&Volume::filled(0, 1.0), 0.0).is_empty());
        assert!(extract(&Volume::filled(8, f32::NAN), 0.0).is_empty());
        let broken = Volume {
            n: 4,
            data: vec![-1.0; 10],
        };
        assert!(extract(&broken, 0.0).is_empty());
        // Infinite and NaN values mixed in still give a closed surface with finite vertices.
        let mut v = sphere(16, 0.5);
        v.set(8, 8, 8, f32::NEG_INFINITY);
        v.set(0, 3, 3, f32::INFINITY);
        v.set(8, 8, 1, f32::NAN);
        v.set(8, 8, 3, f32::NAN);
        let mesh = check(&v, 0.0, "non-finite values");
        assert!(mesh.positions.iter().all(|p| p.is_finite()));
        assert!(mesh.normals.iter().all(|p| p.is_finite()));
    }

    #[test]
    fn iso_through_samples_gives_no_degenerate_triangles() {
        // Integer-valued fields: many samples equal the iso value exactly.
        let v = Volume::from_fn(20, |i, j, k| {
            let (x, y, z) = (i as f32 - 9.5, j as f32 - 9.5, k as f32 - 9.5);
            (x * x + y * y + z * z - 40.25).round()
        });
        check(&v, 0.0, "quantised sphere");
        check(&v, 10.0, "quantised sphere at iso 10");
        let stairs = Volume::from_fn(16, |i, j, k| ((i + 2 * j + k) % 5) as f32 - 2.0);
        check(&stairs, 0.0, "stairs");
        check(&stairs, 1.0, "stairs at iso 1");
        let plane = Volume::from_fn(12, |i, _, _| i as f32 - 5.0);
        let mesh = check(&plane, 0.0, "plane through samples");
        // The plane sits just before the zero samples (they count as outside).
        let x5 = Volume::filled(12, 0.0).cell_center(5, 0, 0).x;
        let h = 2.0 / 12.0;
        assert!(
            mesh.positions
                .iter()
                .all(|p| p.abs().max_element() == 1.0 || (p.x - x5).abs() < 0.01 * h)
        );
    }

    #[test]
    fn smooth_noise_fields_are_watertight() {
        for seed in 0..40 {
            let n = 20 + (seed as usize % 3) * 7;
            let v = smooth_noise(n, 5 + seed as usize % 4, seed);
            for iso in [-0.3, 0.0, 0.25] {
                check(&v, iso, &format!("smooth noise seed {seed} iso {iso}"));
            }
        }
    }

    #[test]
    fn white_noise_fields_are_watertight() {
        // Every sample random: exercises all 256 cases and every ambiguous face.
        for seed in 0..40 {
            let p = [0.2, 0.5, 0.8][seed as usize % 3];
            check(
                &white_noise(12, seed, p),
                0.0,
                &format!("white noise seed {seed}"),
            );
        }
        check(&white_noise(70, 99, 0.5), 0.0, "large white noise");
    }

    #[test]
    fn grids_wider_than_one_bit_word_work() {
        // 64 + 2 padded points per axis span two words per row: check the word boundaries.
        for n in [62, 63, 64, 65, 126] {
            check(&sphere(n, 0.9), 0.0, &format!("sphere n = {n}"));
        }
        check(&smooth_noise(64, 9, 5), 0.0, "noise n = 64");
    }

    #[test]
    fn extraction_is_deterministic() {
        let v = smooth_noise(40, 7, 3);
        assert_eq!(extract(&v, 0.0), extract(&v, 0.0));
    }

    /// `cargo test -p cns-edit-engine marching_cubes_timing -- --ignored --nocapture`
    #[test]
    #[ignore = "timing, run by hand"]
    fn marching_cubes_timing() {
        for (name, v) in [
            ("sphere 64", sphere(64, 0.6)),
            ("sphere 128", sphere(128, 0.6)),
            ("bench 128", bench(128)),
            ("sphere 256", sphere(256, 0.6)),
        ] {
            let mut times = Vec::new();
            let mut tris = 0;
            for _ in 0..15 {
                let start = std::time::Instant::now();
                let mesh = extract(&v, 0.0);
                times.push(start.elapsed().as_secs_f64() * 1e3);
                tris = mesh.triangles.len();
            }
            times.sort_by(f64::total_cmp);
            println!(
                "{name}: min {:.2} ms, median {:.2} ms, {tris} triangles, {} threads",
                times[0],
                times[times.len() / 2],
                rayon::current_num_threads()
            );
        }
    }
}
