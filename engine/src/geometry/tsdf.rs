//! Truncated signed distance volumes (DESIGN §3) from meshes and from solid voxel grids.
//!
//! Meshes: magnitudes are exact unsigned distances to the triangles (closest points from the
//! [`MeshBvh`]), computed only within the truncation band; the sign comes from a solid
//! voxelisation with an exterior flood fill ([`SolidGrid`]) at a finer resolution than the
//! TSDF, which stays right on triangle soups with duplicated back faces and open sheets.
//!
//! Voxel grids (binvox): exact Euclidean distance transforms of the occupancy and of its
//! complement at the grid's own resolution, combined into a signed distance with the surface
//! half-way between inside and outside voxel centres, then resampled trilinearly to `N^3`.

use glam::Vec3;
use rayon::prelude::*;

use super::binvox::VoxelGrid;
use super::bvh::MeshBvh;
use super::edt::squared_distance_to;
use super::frame::CanonicalFrame;
use super::mesh::TriMesh;
use super::volume::Volume;
use super::voxelize::{SolidGrid, VoxelState};
use crate::{Error, Result};

/// The truncation distance of DESIGN §3.
pub const DEFAULT_TRUNCATION: f32 = 0.1;

/// Half the thickness, in TSDF cells, of the slab an open sheet becomes.
const SHEET_HALF_THICKNESS: f32 = 0.55;

/// How to build a TSDF.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TsdfParams {
    /// Cells per axis of the output volume.
    pub resolution: usize,
    /// Distances are clamped to `[-truncation, truncation]`.
    pub truncation: f32,
    /// Voxels per axis of the solid voxelisation that decides the sign of mesh TSDFs;
    /// `None` picks an odd multiple of `resolution` (see [`TsdfParams::solid_resolution`]).
    pub solid_resolution: Option<usize>,
}

impl Default for TsdfParams {
    fn default() -> Self {
        Self {
            resolution: 64,
            truncation: DEFAULT_TRUNCATION,
            solid_resolution: None,
        }
    }
}

impl TsdfParams {
    /// Parameters for an `n^3` volume, other settings default.
    pub fn with_resolution(n: usize) -> Self {
        Self {
            resolution: n,
            ..Self::default()
        }
    }

    /// The solid voxelisation's resolution: an odd multiple `k` of the TSDF resolution (so
    /// TSDF samples fall on voxel centres, not faces), the largest with `k * n <= 192`, and
    /// `k = 3` at least up to `n = 128` so the sign is decided at a third of a cell.
    pub fn solid_resolution(&self) -> usize {
        self.solid_resolution.unwrap_or_else(|| {
            let n = self.resolution.max(1);
            let mut k = (192 / n).max(1);
            if k.is_multiple_of(2) {
                k -= 1;
            }
            if n <= 128 {
                k = k.max(3);
            }
            k * n
        })
    }

    fn validate(&self) -> Result<()> {
        if !(4..=512).contains(&self.resolution) {
            return Err(Error::Invalid(format!(
                "TSDF resolution {} is outside 4..=512",
                self.resolution
            )));
        }
        if !(self.truncation > 0.0 && self.truncation.is_finite()) {
            return Err(Error::Invalid(format!(
                "TSDF truncation {} must be positive",
                self.truncation
            )));
        }
        Ok(())
    }
}

/// Progress of a long computation: a stage name and the fraction done of it.
pub type ProgressFn<'a> = &'a (dyn Fn(&str, f32) + Sync);

/// TSDF of a mesh given in canonical coordinates (inside [-1, 1]^3).
pub fn tsdf_from_mesh(mesh: &TriMesh, params: &TsdfParams) -> Result<Volume> {
    tsdf_from_mesh_with_progress(mesh, params, &|_, _| {})
}

/// [`tsdf_from_mesh`], reporting progress.
pub fn tsdf_from_mesh_with_progress(
    mesh: &TriMesh,
    params: &TsdfParams,
    progress: ProgressFn<'_>,
) -> Result<Volume> {
    params.validate()?;
    if mesh.is_empty() {
        return Err(Error::Invalid(
            "cannot build a TSDF of an empty mesh".into(),
        ));
    }
    if mesh.positions.iter().any(|p| !p.is_finite()) {
        return Err(Error::Invalid(
            "mesh has non-finite vertex coordinates".into(),
        ));
    }
    let n = params.resolution;
    let trunc = params.truncation;
    progress("building BVH", 0.0);
    let bvh = MeshBvh::new(mesh);
    progress("voxelising", 0.1);
    let solid = SolidGrid::from_mesh(mesh, params.solid_resolution());
    progress("distances", 0.3);
    // Every surface point lies in a cell holding a surface voxel, so a cell centre whose
    // nearest such cell is farther than the band (less half a cell diagonal) needs no query.
    let surface_cells = solid.surface_cells(n);
    let cell_d2 = squared_distance_to(&surface_cells, [n; 3], true);
    let h = 2.0 / n as f32;
    let reach = trunc / h + 0.5 * 3f32.sqrt();
    let skip_beyond = reach * reach;
    let mut volume = Volume::filled(n, trunc);
    let proto = Volume::filled(n, 0.0);
    let done = std::sync::atomic::AtomicUsize::new(0);
    volume
        .data
        .par_chunks_mut(n * n)
        .enumerate()
        .for_each(|(i, slab)| {
            for j in 0..n {
                for k in 0..n {
                    let p = proto.cell_center(i, j, k);
                    slab[j * n + k] = if cell_d2[(i * n + j) * n + k] > skip_beyond {
                        if solid.is_inside(p) { -trunc } else { trunc }
                    } else {
                        signed_distance(&bvh, &solid, p, trunc, h)
                    };
                }
            }
            let finished = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            progress("distances", 0.3 + 0.7 * finished as f32 / n as f32);
        });
    Ok(volume)
}

/// Signed, truncated distance at `p`: the magnitude from the closest surface point, the sign
/// from the solid voxelisation.
///
/// Voxels the surface passes through are ambiguous, so there the sign comes from probing the
/// solid grid just off the closest surface point, on `p`'s side and on the far side, two solid
/// voxels out (past the shell). Open sheets (a single-sided seat, an open box) are exterior on
/// both sides: such a sheet becomes a closed slab a little over one TSDF cell (`h`) thick, by
/// offsetting its distance by `0.55 h`, so it survives sampling wherever it lies between the
/// samples (a sheet half-way between two layers is `h / 2` from both). Surfaces of closed solids
/// stay exact.
fn signed_distance(bvh: &MeshBvh, solid: &SolidGrid, p: Vec3, trunc: f32, h: f32) -> f32 {
    let here = solid.state_at(p);
    let Some(hit) = bvh.closest_point(p, trunc) else {
        return if here == VoxelState::Exterior {
            trunc
        } else {
            -trunc
        };
    };
    let d = hit.distance;
    if here == VoxelState::Interior {
        return -d;
    }
    let Some(towards_p) = (p - hit.point).try_normalize() else {
        // On the surface itself.
        return 0.0;
    };
    let probe = 2.0 * solid.voxel_size();
    let far_side_outside = !solid.is_inside(hit.point - towards_p * probe);
    let near_side_outside =
        here == VoxelState::Exterior || !solid.is_inside(hit.point + towards_p * probe);
    match (near_side_outside, far_side_outside) {
        (true, true) => (d - SHEET_HALF_THICKNESS * h).min(trunc),
        (true, false) => d,
        (false, _) => -d,
    }
}

/// The canonical frame of a voxel grid: its occupied voxels' boxes fitted to [-0.9, 0.9]^3.
pub fn voxel_frame(grid: &VoxelGrid) -> Option<CanonicalFrame> {
    let half = voxel_size(grid) * 0.5;
    let mut lo = Vec3::splat(f32::INFINITY);
    let mut hi = Vec3::splat(f32::NEG_INFINITY);
    let [dx, dy, dz] = grid.dims;
    for x in 0..dx {
        for y in 0..dy {
            for z in 0..dz {
                if grid.get(x, y, z) {
                    let c = grid.voxel_center_world(x, y, z);
                    lo = lo.min(c - half);
                    hi = hi.max(c + half);
                }
            }
        }
    }
    CanonicalFrame::from_bounds(lo, hi)
}

/// TSDF of a solid voxel grid, resampled into the canonical frame `frame`
/// (`canonical = frame.canonical_from_input(world)`).
pub fn tsdf_from_voxels(
    grid: &VoxelGrid,
    frame: &CanonicalFrame,
    params: &TsdfParams,
) -> Result<Volume> {
    params.validate()?;
    if grid.count() == 0 {
        return Err(Error::Invalid("voxel grid has no occupied voxel".into()));
    }
    let native = native_signed_distance(grid);
    let n = params.resolution;
    let trunc = params.truncation;
    let voxel = voxel_size(grid);
    let origin = grid.voxel_center_world(0, 0, 0);
    let [dx, dy, dz] = grid.dims;
    let max = Vec3::new((dx - 1) as f32, (dy - 1) as f32, (dz - 1) as f32);
    let sample = |w: Vec3| -> f32 {
        let g = (w - origin) / voxel;
        let gc = g.clamp(Vec3::ZERO, max);
        // Outside the grid everything is empty: add the distance to the grid.
        let outside = (g - gc).length() * voxel;
        let i0 = gc.floor().as_uvec3();
        let f = gc - i0.as_vec3();
        let i1 = (i0 + glam::UVec3::ONE).min(max.as_uvec3());
        let at = |x: u32, y: u32, z: u32| native[(x as usize * dy + y as usize) * dz + z as usize];
        let lerp = |a: f32, b: f32, t: f32| a + (b - a) * t;
        let c00 = lerp(at(i0.x, i0.y, i0.z), at(i1.x, i0.y, i0.z), f.x);
        let c10 = lerp(at(i0.x, i1.y, i0.z), at(i1.x, i1.y, i0.z), f.x);
        let c01 = lerp(at(i0.x, i0.y, i1.z), at(i1.x, i0.y, i1.z), f.x);
        let c11 = lerp(at(i0.x, i1.y, i1.z), at(i1.x, i1.y, i1.z), f.x);
        lerp(lerp(c00, c10, f.y), lerp(c01, c11, f.y), f.z) + outside
    };
    let proto = Volume::filled(n, 0.0);
    let mut volume = Volume::filled(n, trunc);
    volume
        .data
        .par_chunks_mut(n * n)
        .enumerate()
        .for_each(|(i, slab)| {
            for j in 0..n {
                for k in 0..n {
                    let world = frame.input_from_canonical(proto.cell_center(i, j, k));
                    // Distances scale with the frame.
                    let d = sample(world) * frame.scale;
                    slab[j * n + k] = d.clamp(-trunc, trunc);
                }
            }
        });
    Ok(volume)
}

/// Edge length of one voxel of `grid` in world units (binvox grids are cubic).
fn voxel_size(grid: &VoxelGrid) -> f32 {
    grid.scale / grid.dims.iter().copied().max().unwrap_or(1).max(1) as f32
}

/// Signed distance (world units) at every voxel centre of `grid`: positive outside, the
/// surface half-way between an occupied and an empty voxel centre. Everything beyond the grid
/// is empty: an occupied voxel on the border is half a voxel from the surface, however thick
/// the solid behind it (the distances inside are taken on the grid with a ring of empty
/// voxels around it).
fn native_signed_distance(grid: &VoxelGrid) -> Vec<f32> {
    let to_inside = squared_distance_to(&grid.occupied, grid.dims, true);
    let [dx, dy, dz] = grid.dims;
    let padded_dims = [dx + 2, dy + 2, dz + 2];
    let mut padded = vec![false; padded_dims.iter().product()];
    for x in 0..dx {
        for y in 0..dy {
            let src = &grid.occupied[(x * dy + y) * dz..][..dz];
            let at = ((x + 1) * (dy + 2) + y + 1) * (dz + 2) + 1;
            padded[at..at + dz].copy_from_slice(src);
        }
    }
    let to_outside_padded = squared_distance_to(&padded, padded_dims, false);
    let to_outside = |i: usize| {
        let (x, y, z) = (i / (dy * dz), (i / dz) % dy, i % dz);
        to_outside_padded[((x + 1) * (dy + 2) + y + 1) * (dz + 2) + z + 1]
    };
    let voxel = voxel_size(grid);
    grid.occupied
        .par_iter()
        .zip(to_inside.par_iter())
        .enumerate()
        .map(|(i, (&occ, &din))| {
            if occ {
                -(to_outside(i).sqrt() - 0.5) * voxel
            } else {
                (din.sqrt() - 0.5) * voxel
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::primitives;

    fn max_error_near_surface(vol: &Volume, sdf: impl Fn(Vec3) -> f32, trunc: f32) -> f32 {
        let mut worst = 0.0f32;
        for i in 0..vol.n {
            for j in 0..vol.n {
                for k in 0..vol.n {
                    let p = vol.cell_center(i, j, k);
                    let exact = sdf(p).clamp(-trunc, trunc);
                    worst = worst.max((vol.get(i, j, k) - exact).abs());
                }
            }
        }
        worst
    }

    #[test]
    fn analytic_shapes_match_within_half_a_voxel() {
        let params = TsdfParams::with_resolution(48);
        let half_voxel = 0.5 * 2.0 / 48.0;
        let trunc = params.truncation;
        let c = Vec3::new(0.05, -0.02, 0.03);
        let sphere = primitives::sphere(c, 0.6, 96, 192);
        let v = tsdf_from_mesh(&sphere, &params).expect("sphere tsdf");
        let e = max_error_near_surface(&v, |p| primitives::sphere_sdf(p, c, 0.6), trunc);
        assert!(e <= half_voxel, "sphere error {e} > {half_voxel}");

        let (lo, hi) = (Vec3::new(-0.7, -0.4, -0.5), Vec3::new(0.6, 0.5, 0.3));
        let cube = primitives::cuboid(lo, hi);
        let v = tsdf_from_mesh(&cube, &params).expect("box tsdf");
        let e = max_error_near_surface(&v, |p| primitives::cuboid_sdf(p, lo, hi), trunc);
        assert!(e <= half_voxel, "box error {e} > {half_voxel}");

        let torus = primitives::torus(Vec3::ZERO, 0.55, 0.22, 128, 64);
        let v = tsdf_from_mesh(&torus, &params).expect("torus tsdf");
        let e = max_error_near_surface(
            &v,
            |p| primitives::torus_sdf(p, Vec3::ZERO, 0.55, 0.22),
            trunc,
        );
        assert!(e <= half_voxel, "torus error {e} > {half_voxel}");
    }

    #[test]
    fn duplicated_reversed_faces_keep_the_sign() {
        // A ShapeNet-style soup: every face present twice, once reversed.
        let mut m = primitives::cuboid(Vec3::splat(-0.5), Vec3::splat(0.5));
        let reversed: Vec<[u32; 3]> = m.triangles.iter().map(|t| [t[0], t[2], t[1]]).collect();
        m.triangles.extend(reversed);
        let v = tsdf_from_mesh(&m, &TsdfParams::with_resolution(32)).expect("tsdf");
        assert!(v.sample(Vec3::ZERO) < 0.0);
        assert!(v.sample(Vec3::splat(0.8)) > 0.0);
        let inside = v.inside_fraction();
        let expected = 1.0 / 8.0;
        assert!((inside - expected).abs() < 0.02, "inside fraction {inside}");
    }

    #[test]
    fn open_sheet_becomes_a_thin_closed_slab() {
        let sheet = TriMesh::new(
            vec![
                Vec3::new(-0.6, 0.013, -0.5),
                Vec3::new(0.6, 0.013, -0.5),
                Vec3::new(0.6, 0.013, 0.5),
                Vec3::new(-0.6, 0.013, 0.5),
            ],
            vec![[0, 1, 2], [0, 2, 3]],
        );
        let n = 32;
        let v = tsdf_from_mesh(&sheet, &TsdfParams::with_resolution(n)).expect("tsdf");
        let h = 2.0 / n as f32;
        // Negative within half a cell of the sheet, positive beyond.
        assert!(v.sample(Vec3::new(0.0, 0.013, 0.0)) < 0.0);
        assert!(v.sample(Vec3::new(0.0, 0.013 + 0.8 * h, 0.0)) > 0.0);
        let mesh = crate::geometry::marching_cubes::extract(&v, 0.0);
        assert!(mesh.stats().watertight);
        let (lo, hi) = mesh.bounds().expect("slab has a surface");
        assert!(hi.y - lo.y <= 1.5 * h, "slab thickness {}", hi.y - lo.y);
        assert!(hi.x - lo.x > 1.1);
    }

    #[test]
    fn bad_inputs_are_errors() {
        let empty = TriMesh::default();
        assert!(tsdf_from_mesh(&empty, &TsdfParams::default()).is_err());
        let mut nan = primitives::cuboid(Vec3::splat(-0.5), Vec3::splat(0.5));
        nan.positions[0].x = f32::NAN;
        assert!(tsdf_from_mesh(&nan, &TsdfParams::default()).is_err());
        let bad = TsdfParams {
            resolution: 2,
            ..TsdfParams::default()
        };
        assert!(tsdf_from_mesh(&primitives::cuboid(Vec3::ZERO, Vec3::ONE), &bad).is_err());
    }

    #[test]
    fn voxel_sphere_matches_analytic() {
        let dim = 64;
        let r = 0.6f32;
        let scale = 2.0;
        let translate = Vec3::splat(-1.0);
        let mut occupied = vec![false; dim * dim * dim];
        let h = scale / dim as f32;
        for x in 0..dim {
            for y in 0..dim {
                for z in 0..dim {
                    let p = translate + (Vec3::new(x as f32, y as f32, z as f32) + 0.5) * h;
                    occupied[(x * dim + y) * dim + z] = p.length() < r;
                }
            }
        }
        let grid = VoxelGrid {
            dims: [dim; 3],
            translate,
            scale,
            occupied,
        };
        let v = tsdf_from_voxels(
            &grid,
            &CanonicalFrame::IDENTITY,
            &TsdfParams::with_resolution(32),
        )
        .expect("tsdf");
        // Voxelised surfaces are only good to about one native voxel.
        let e = max_error_near_surface(&v, |p| primitives::sphere_sdf(p, Vec3::ZERO, r), 0.1);
        assert!(e <= 1.0 * h, "error {e} vs native voxel {h}");
    }

    /// A thick solid that fills the grid up to its border ends at the grid's face: the border
    /// voxel is half a voxel inside, and a point beyond the face is outside by its distance to
    /// it (before the fix the border voxel was as deep inside as the solid is thick, so the
    /// surface was pushed out past the grid).
    #[test]
    fn a_solid_touching_the_grid_border_ends_at_the_grid_face() {
        let dim = 16;
        let (scale, translate) = (1.0, Vec3::splat(-0.5));
        let h = scale / dim as f32;
        let mut grid = VoxelGrid::new([dim; 3], translate, scale);
        // The half x < 8 is solid: 8 voxels thick, touching the face x = -0.5.
        for x in 0..8 {
            for y in 0..dim {
                for z in 0..dim {
                    grid.occupied[(x * dim + y) * dim + z] = true;
                }
            }
        }
        let v = tsdf_from_voxels(
            &grid,
            &CanonicalFrame::IDENTITY,
            &TsdfParams {
                truncation: 0.2,
                ..TsdfParams::with_resolution(32)
            },
        )
        .expect("tsdf");
        // Cells of the 32^3 grid over [-1, 1]^3 are 1/16 = one native voxel wide; cell i's
        // centre is at -1 + (i + 0.5) / 16. Cell 8 is centred on the border voxel (x = -0.4688),
        // cell 7 one voxel beyond it, and cell 15 on the solid's inner face.
        let (j, k) = (16, 16);
        let at = |i: usize| v.data[(i * 32 + j) * 32 + k];
        assert!((at(8) + 0.5 * h).abs() < 1e-4, "border voxel: {}", at(8));
        assert!((at(7) - 0.5 * h).abs() < 1e-4, "beyond the face: {}", at(7));
        assert!((at(5) - 2.5 * h).abs() < 1e-4, "further out: {}", at(5));
        // The other face of the slab, inside the grid, is unchanged: half a voxel each side.
        assert!((at(15) + 0.5 * h).abs() < 1e-4, "{}", at(15));
        assert!((at(16) - 0.5 * h).abs() < 1e-4, "{}", at(16));
    }
}
