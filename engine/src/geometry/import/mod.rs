//! Loading shapes from files: triangle meshes (OBJ, STL, PLY, OFF, glTF/GLB, 3MF) and voxel grids
//! (binvox).
//!
//! [`load_mesh`] picks the parser from the file extension (case-insensitive) and always returns
//! a [`TriMesh`] of triangles: polygons are fan-triangulated, points and lines are dropped, and
//! per-vertex attributes other than positions (normals, colours, texture coordinates) are
//! ignored, so `normals` is always empty (call [`TriMesh::compute_normals`] when needed).
//!
//! Vertex sharing follows the file: PLY, OFF and 3MF keep their own indexing (duplicated vertices
//! stay duplicated). STL stores every facet's corners separately and tobj splits OBJ vertices
//! between groups, so for those two formats vertices with bit-identical positions are welded
//! into one (this changes no geometry, only the indexing).
//!
//! Every failure is an [`Error`] naming the file and the problem (unreadable file, empty mesh,
//! non-finite coordinates with the vertex, face indices out of range with the face, files that
//! end early, malformed headers or numbers with the line number for text formats). Nothing here
//! panics on bad input. Degenerate triangles are kept.
//!
//! [`load_shape`] also accepts `.binvox` voxel grids, returned as [`LoadedShape::Voxels`].

mod gltf;
mod obj;
mod off;
mod ply;
mod stl;
mod three_mf;

use std::path::Path;

use glam::Vec3;
use rayon::slice::ParallelSliceMut;

use crate::error::{Error, Result};
use crate::geometry::binvox::{self, VoxelGrid};
use crate::geometry::mesh::TriMesh;

/// The extensions [`load_shape`] understands, comma separated (for [`Error::UnknownFormat`]).
const SUPPORTED: &str = "obj, stl, ply, off, glb, gltf, 3mf, binvox";

/// The mesh file extensions [`load_mesh`] understands (lower case, without the dot).
pub fn mesh_extensions() -> &'static [&'static str] {
    &["obj", "stl", "ply", "off", "glb", "gltf", "3mf"]
}

/// Every file extension [`load_shape`] understands: the mesh formats and `binvox`.
pub fn shape_extensions() -> &'static [&'static str] {
    &["obj", "stl", "ply", "off", "glb", "gltf", "3mf", "binvox"]
}

/// A shape as read from a file: a triangle mesh or a voxel grid.
#[derive(Clone, Debug, PartialEq)]
pub enum LoadedShape {
    /// A triangle mesh (OBJ, STL, PLY, OFF, glTF/GLB, 3MF).
    Mesh(TriMesh),
    /// An occupancy grid (binvox).
    Voxels(VoxelGrid),
}

impl LoadedShape {
    /// The promises every reader makes of what it returns, checked: a mesh has at least one
    /// triangle, only finite positions and only indices in range; a grid has one cell per
    /// voxel of its extents and a finite placement. `Err` names the broken promise (the fuzz
    /// targets assert this on every shape a reader accepts).
    pub fn check_invariants(&self) -> std::result::Result<(), String> {
        match self {
            Self::Mesh(mesh) => {
                if mesh.triangles.is_empty() {
                    return Err("a mesh without triangles".into());
                }
                if let Some(i) = mesh.positions.iter().position(|p| !p.is_finite()) {
                    return Err(format!("vertex {i} is not finite"));
                }
                let n = mesh.positions.len();
                match mesh
                    .triangles
                    .iter()
                    .position(|t| t.iter().any(|&i| i as usize >= n))
                {
                    Some(t) => Err(format!("triangle {t} indexes past {n} vertices")),
                    None => Ok(()),
                }
            }
            Self::Voxels(grid) => {
                let cells = grid.dims.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
                if cells != Some(grid.occupied.len()) {
                    return Err(format!(
                        "{} cells for extents {:?}",
                        grid.occupied.len(),
                        grid.dims
                    ));
                }
                if !(grid.translate.is_finite() && grid.scale.is_finite() && grid.scale > 0.0) {
                    return Err(format!(
                        "placement translate {:?} scale {}",
                        grid.translate, grid.scale
                    ));
                }
                Ok(())
            }
        }
    }
}

/// The formats, by extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Format {
    Obj,
    Stl,
    Ply,
    Off,
    Gltf,
    ThreeMf,
    Binvox,
}

fn format_of(path: &Path) -> Result<Format> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .unwrap_or_default();
    match ext.as_str() {
        "obj" => Ok(Format::Obj),
        "stl" => Ok(Format::Stl),
        "ply" => Ok(Format::Ply),
        "off" => Ok(Format::Off),
        "glb" | "gltf" => Ok(Format::Gltf),
        "3mf" => Ok(Format::ThreeMf),
        "binvox" => Ok(Format::Binvox),
        _ => Err(Error::UnknownFormat {
            path: path.to_path_buf(),
            supported: SUPPORTED,
        }),
    }
}

/// Loads a triangle mesh from an `.obj`, `.stl` (ASCII or binary), `.ply` (ASCII or binary,
/// either byte order), `.off`, `.glb`, `.gltf` or `.3mf` file, chosen by the extension
/// (case-insensitive).
///
/// The result has at least one triangle, only finite positions and only valid indices.
/// An unknown extension gives [`Error::UnknownFormat`]; a `.binvox` file is refused with a hint
/// to use [`load_shape`].
pub fn load_mesh(path: &Path) -> Result<TriMesh> {
    let format = format_of(path)?;
    parse_mesh(path, format, &read_file(path)?)
}

/// Parses the bytes `data` of a shape file named `path` (the extension picks the format, as
/// in [`load_shape`]; the path names the file in errors). The readers' one entry point for
/// bytes already in memory, and the fuzz targets'.
pub fn parse_shape(path: &Path, data: &[u8]) -> Result<LoadedShape> {
    match format_of(path)? {
        Format::Binvox => binvox::parse_binvox(path, data).map(LoadedShape::Voxels),
        format => parse_mesh(path, format, data).map(LoadedShape::Mesh),
    }
}

/// Parses a mesh file's bytes with the parser of `format` (binvox is refused).
fn parse_mesh(path: &Path, format: Format, data: &[u8]) -> Result<TriMesh> {
    if format == Format::Binvox {
        return Err(Error::import(
            path,
            "binvox files hold voxels, not a triangle mesh (load them with load_shape)",
        ));
    }
    if data.is_empty() {
        return Err(Error::import(path, "file is empty"));
    }
    let mesh = match format {
        Format::Obj => obj::parse(path, data)?,
        Format::Stl => stl::parse(path, data)?,
        Format::Ply => ply::parse(path, data)?,
        Format::Gltf => gltf::parse(path, data)?,
        Format::ThreeMf => three_mf::parse(path, data)?,
        Format::Off | Format::Binvox => off::parse(path, data)?, // binvox: refused above
    };
    tracing::debug!(
        path = %path.display(),
        vertices = mesh.positions.len(),
        triangles = mesh.triangles.len(),
        "loaded mesh"
    );
    Ok(mesh)
}

/// Loads any supported shape file: `.binvox` gives [`LoadedShape::Voxels`], the mesh formats
/// of [`load_mesh`] give [`LoadedShape::Mesh`].
pub fn load_shape(path: &Path) -> Result<LoadedShape> {
    format_of(path)?;
    parse_shape(path, &read_file(path)?)
}

/// Reads a whole file (an empty one is refused by [`parse_shape`]).
fn read_file(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| Error::io(path, e))
}

/// The final checks every parser's output goes through: at least one triangle, finite
/// positions (naming the first bad vertex) and indices in range (naming the first bad
/// triangle).
fn finish(path: &Path, positions: Vec<Vec3>, triangles: Vec<[u32; 3]>) -> Result<TriMesh> {
    if triangles.is_empty() {
        return Err(Error::import(path, "the file contains no triangles"));
    }
    check_finite(path, &positions, "vertex")?;
    let n = positions.len();
    if let Some((t, tri)) = triangles
        .iter()
        .enumerate()
        .find(|(_, tri)| tri.iter().any(|&i| i as usize >= n))
    {
        return Err(Error::import(
            path,
            format!("triangle {t} has indices {tri:?} but there are only {n} vertices"),
        ));
    }
    Ok(TriMesh::new(positions, triangles))
}

/// Errors on the first position with a NaN or infinite coordinate (`what` names the unit,
/// e.g. "vertex"; numbering starts at 0).
fn check_finite(path: &Path, positions: &[Vec3], what: &str) -> Result<()> {
    match positions.iter().position(|p| !p.is_finite()) {
        Some(i) => Err(Error::import(
            path,
            format!(
                "{what} {i} has a non-finite coordinate ({}, {}, {})",
                positions[i].x, positions[i].y, positions[i].z
            ),
        )),
        None => Ok(()),
    }
}

/// Merges vertices whose positions are bit-identical (after mapping -0.0 to 0.0), keeping the
/// first occurrence's order, and rewrites `triangles` accordingly. Positions must be finite.
fn weld_exact(positions: &[Vec3], triangles: &mut [[u32; 3]]) -> Vec<Vec3> {
    let key = |i: u32| {
        let p = positions[i as usize] + Vec3::ZERO; // -0.0 + 0.0 == +0.0
        ([p.x.to_bits(), p.y.to_bits(), p.z.to_bits()], i)
    };
    let Ok(n) = u32::try_from(positions.len()) else {
        return positions.to_vec();
    };
    let mut order: Vec<u32> = (0..n).collect();
    order.par_sort_unstable_by_key(|&i| key(i));
    // Each vertex points at the first (smallest index) vertex with the same position.
    let mut rep = vec![0u32; positions.len()];
    let mut group_start = 0usize;
    for k in 0..order.len() {
        if k > 0 && key(order[k]).0 != key(order[group_start]).0 {
            group_start = k;
        }
        rep[order[k] as usize] = order[group_start];
    }
    let mut new_index = vec![0u32; positions.len()];
    let mut welded = Vec::new();
    for i in 0..positions.len() {
        let r = rep[i] as usize;
        if r == i {
            new_index[i] = welded.len() as u32;
            welded.push(positions[i]);
        } else {
            new_index[i] = new_index[r];
        }
    }
    for tri in triangles.iter_mut() {
        for v in tri.iter_mut() {
            *v = new_index[*v as usize];
        }
    }
    welded
}

/// Appends the fan triangulation `(p0, p_k, p_k+1)` of a polygon.
fn fan(polygon: &[u32], triangles: &mut Vec<[u32; 3]>) {
    if let Some((&first, rest)) = polygon.split_first() {
        for pair in rest.windows(2) {
            triangles.push([first, pair[0], pair[1]]);
        }
    }
}

/// The file's bytes as text; invalid UTF-8 is replaced (it can only appear in comments or
/// garbage, which the parsers then report with a line number).
fn as_text(data: &[u8]) -> std::borrow::Cow<'_, str> {
    String::from_utf8_lossy(data)
}

/// Lines of a text with 1-based line numbers, without the line terminator (`\n` or `\r\n`).
fn numbered_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.split('\n')
        .enumerate()
        .map(|(i, l)| (i + 1, l.strip_suffix('\r').unwrap_or(l)))
}

#[cfg(test)]
pub(crate) mod test_util {
    //! Helpers shared by the format tests.

    use std::path::PathBuf;

    /// Writes `data` to `name` in a fresh temporary directory (kept alive by the returned guard).
    pub fn write_temp(name: &str, data: &[u8]) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join(name);
        std::fs::write(&path, data).expect("write fixture");
        (dir, path)
    }

    /// The error message of a load that must fail, checked to name the file.
    pub fn load_err(name: &str, data: &[u8]) -> String {
        let (_dir, path) = write_temp(name, data);
        let err = super::load_mesh(&path).expect_err("load should fail");
        let msg = err.to_string();
        assert!(msg.contains(name), "message does not name the file: {msg}");
        msg
    }

    /// A mesh that must load.
    pub fn load_ok(name: &str, data: &[u8]) -> crate::geometry::mesh::TriMesh {
        let (_dir, path) = write_temp(name, data);
        match super::load_mesh(&path) {
            Ok(m) => m,
            Err(e) => panic!("{name} should load: {e}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::test_util::*;
    use super::*;

    const DATA_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data");

    #[test]
    fn unknown_extension_is_unknown_format() {
        let (_dir, path) = write_temp("shape.xyz", b"1 2 3\n");
        let err = load_mesh(&path).expect_err("unknown");
        assert!(matches!(err, Error::UnknownFormat { .. }), "{err}");
        let msg = err.to_string();
        assert!(msg.contains("shape.xyz") && msg.contains("binvox") && msg.contains("ply"));
        let (_dir, path) = write_temp("noext", b"1 2 3\n");
        assert!(matches!(
            load_shape(&path),
            Err(Error::UnknownFormat { .. })
        ));
    }

    #[test]
    fn extension_is_case_insensitive() {
        let m = load_ok("TRI.OFF", b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n");
        assert_eq!(m.triangles.len(), 1);
    }

    #[test]
    fn empty_files_fail_for_every_format() {
        for ext in mesh_extensions() {
            let name = format!("empty.{ext}");
            let msg = load_err(&name, b"");
            assert!(msg.contains("empty"), "{msg}");
        }
    }

    #[test]
    fn missing_file_is_io_error() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("missing.stl");
        let err = load_mesh(&path).expect_err("missing");
        assert!(matches!(err, Error::Io { .. }));
        assert!(err.to_string().contains("missing.stl"));
    }

    #[test]
    fn load_mesh_refuses_binvox_and_load_shape_dispatches() {
        let (_dir, path) = write_temp("t.off", b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n");
        assert!(matches!(load_shape(&path), Ok(LoadedShape::Mesh(_))));
        let grid = VoxelGrid::new([2, 3, 4], Vec3::ZERO, 1.0);
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("g.binvox");
        binvox::write_binvox(&grid, &path).expect("write");
        assert!(matches!(load_shape(&path), Ok(LoadedShape::Voxels(g)) if g.dims == [2, 3, 4]));
        let err = load_mesh(&path).expect_err("binvox is not a mesh");
        assert!(err.to_string().contains("load_shape"));
    }

    #[test]
    fn weld_merges_identical_positions_in_first_seen_order() {
        let p = vec![
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::ZERO,
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(-0.0, 0.0, 0.0),
            Vec3::Y,
        ];
        let mut t = vec![[0, 1, 4], [2, 3, 4]];
        let w = weld_exact(&p, &mut t);
        assert_eq!(w, vec![Vec3::X, Vec3::ZERO, Vec3::Y]);
        assert_eq!(t, vec![[0, 1, 2], [0, 1, 2]]);
    }

    #[test]
    fn fan_triangulates_polygons() {
        let mut t = Vec::new();
        fan(&[5, 6, 7, 8, 9], &mut t);
        assert_eq!(t, vec![[5, 6, 7], [5, 7, 8], [5, 8, 9]]);
        fan(&[1, 2], &mut t);
        assert_eq!(t.len(), 3);
    }

    /// Every real mesh either loads with triangles and finite bounds, or fails with an error
    /// naming the file. Prints a table (run with `--nocapture` to see it).
    #[test]
    fn real_meshes_load_or_fail_cleanly() {
        let dir = Path::new(DATA_DIR).join("meshes");
        if !dir.is_dir() {
            assert!(
                std::env::var_os("CNS_REQUIRE_DATA").is_none(),
                "CNS_REQUIRE_DATA is set but {} does not exist",
                dir.display()
            );
            println!("skipped: ../shared/data not found ({})", dir.display());
            return;
        }
        let mut entries: Vec<_> = std::fs::read_dir(&dir)
            .expect("read_dir")
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file())
            .collect();
        entries.sort();
        assert!(!entries.is_empty());
        println!(
            "{:<36} {:>9} {:>9}  result",
            "file", "vertices", "triangles"
        );
        for path in entries {
            let name = path
                .file_name()
                .and_then(|n| n.to_str())
                .unwrap_or_default()
                .to_owned();
            let start = std::time::Instant::now();
            match load_mesh(&path) {
                Ok(mesh) => {
                    assert!(!mesh.triangles.is_empty(), "{name}");
                    let (lo, hi) = mesh.bounds().expect("bounds");
                    assert!(lo.is_finite() && hi.is_finite(), "{name}");
                    let s = mesh.stats();
                    println!(
                        "{name:<36} {:>9} {:>9}  ok ({:.1} ms) bounds {lo:.3}..{hi:.3} \
                         watertight={} boundary_edges={} degenerate={} duplicate={}",
                        mesh.positions.len(),
                        mesh.triangles.len(),
                        start.elapsed().as_secs_f64() * 1e3,
                        s.watertight,
                        s.boundary_edges,
                        s.degenerate_faces,
                        s.duplicate_faces,
                    );
                }
                Err(e) => {
                    let msg = e.to_string();
                    assert!(msg.contains(&name), "error does not name {name}: {msg}");
                    println!("{name:<36} {:>9} {:>9}  error: {msg}", "-", "-");
                }
            }
        }
    }
}
