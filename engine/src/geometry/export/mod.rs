//! Mesh export: binary and embedded glTF 2.0, Wavefront OBJ, binary STL, binary PLY and 3MF.
//!
//! [`save_mesh`] picks the format from the file extension, checks the mesh, fills in normals
//! when it has none, and writes the file atomically (see [`super::atomic`]), so a failed export
//! never leaves a partial file behind or damages an existing one.

mod gltf;
mod obj;
mod ply;
mod stl;
mod three_mf;

use std::borrow::Cow;
use std::io::{self, Write};
use std::path::Path;

use glam::Vec3;

use super::atomic::write_atomic;
use super::mesh::TriMesh;
use crate::{Error, Result};

/// The supported export formats, by file extension (lower case, without the dot).
const EXTENSIONS: &[&str] = &["glb", "gltf", "obj", "stl", "ply", "3mf"];

/// [`EXTENSIONS`] as one string for error messages.
const SUPPORTED: &str = ".glb, .gltf, .obj, .stl, .ply, .3mf";

/// The file extensions [`save_mesh`] understands (lower case, without the dot).
pub fn export_extensions() -> &'static [&'static str] {
    EXTENSIONS
}

/// An export format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Format {
    Glb,
    Gltf,
    Obj,
    Stl,
    Ply,
    ThreeMf,
}

impl Format {
    fn from_path(path: &Path) -> Option<Self> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "glb" => Some(Self::Glb),
            "gltf" => Some(Self::Gltf),
            "obj" => Some(Self::Obj),
            "stl" => Some(Self::Stl),
            "ply" => Some(Self::Ply),
            "3mf" => Some(Self::ThreeMf),
            _ => None,
        }
    }
}

/// Writes `mesh` to `path` in the format its extension names (case-insensitive):
///
/// - `.glb`: binary glTF 2.0 (one mesh, one node, one scene; positions, normals, u32 indices);
/// - `.gltf`: the same as JSON with the buffer embedded as a base64 data URI (one file);
/// - `.obj`: Wavefront OBJ with `v`, `vn` and `f a//a b//b c//c` lines;
/// - `.stl`: binary STL (face normals from the triangle winding);
/// - `.ply`: binary little-endian PLY (positions, vertex normals, triangles);
/// - `.3mf`: a 3MF package (one object, coordinates in millimetres, no normals).
///
/// A mesh without normals gets area-weighted vertex normals ([`TriMesh::compute_normals`]);
/// given normals are normalised. Errors: [`Error::UnknownFormat`] for another extension,
/// [`Error::Invalid`] for a mesh without triangles, with an index out of range, with
/// non-finite coordinates or with a normal count that does not match the positions,
/// [`Error::Exists`] when `path` exists and `overwrite` is false, [`Error::Io`] when writing
/// fails (the target is then left as it was).
pub fn save_mesh(mesh: &TriMesh, path: &Path, overwrite: bool) -> Result<()> {
    let bytes = encode_mesh(mesh, path)?;
    write_atomic(path, overwrite, |out| out.write_all(&bytes))
}

/// The bytes [`save_mesh`] writes for `mesh` to `path` (the format by its extension), for
/// writes that commit the mesh together with another file
/// ([`write_pair`](crate::geometry::atomic::write_pair)).
pub fn encode_mesh(mesh: &TriMesh, path: &Path) -> Result<Vec<u8>> {
    let format = Format::from_path(path).ok_or_else(|| Error::UnknownFormat {
        path: path.to_path_buf(),
        supported: SUPPORTED,
    })?;
    let mesh = PreparedMesh::new(mesh)?;
    let name = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "mesh".to_owned());
    let mut out = Vec::new();
    match format {
        Format::Glb => gltf::write_glb(&mesh, &name, &mut out),
        Format::Gltf => gltf::write_gltf(&mesh, &name, &mut out),
        Format::Obj => obj::write_obj(&mesh, &mut out),
        Format::Stl => stl::write_stl(&mesh, &mut out),
        Format::Ply => ply::write_ply(&mesh, &mut out),
        Format::ThreeMf => three_mf::write_3mf(&mesh, &name, &mut out),
    }
    .map_err(|e| Error::io(path, e))?;
    Ok(out)
}

/// A mesh checked for export, with unit normals for every vertex.
struct PreparedMesh<'a> {
    positions: &'a [Vec3],
    normals: Cow<'a, [Vec3]>,
    triangles: &'a [[u32; 3]],
}

impl<'a> PreparedMesh<'a> {
    fn new(mesh: &'a TriMesh) -> Result<Self> {
        if mesh.triangles.is_empty() {
            return Err(Error::Invalid("cannot export an empty mesh".to_owned()));
        }
        let count = mesh.positions.len();
        if u32::try_from(count).is_err() {
            return Err(Error::Invalid(format!(
                "{count} vertices is too many to export"
            )));
        }
        if let Some(t) = mesh
            .triangles
            .iter()
            .find(|t| t.iter().any(|&i| i as usize >= count))
        {
            return Err(Error::Invalid(format!(
                "triangle {t:?} refers past the {count} vertices"
            )));
        }
        if let Some(p) = mesh.positions.iter().find(|p| !p.is_finite()) {
            return Err(Error::Invalid(format!("vertex position {p} is not finite")));
        }
        let normals = if mesh.normals.is_empty() {
            let mut with_normals = TriMesh::new(mesh.positions.clone(), mesh.triangles.clone());
            with_normals.compute_normals();
            Cow::Owned(with_normals.normals)
        } else if mesh.normals.len() != count {
            return Err(Error::Invalid(format!(
                "{} normals for {count} vertices",
                mesh.normals.len()
            )));
        } else if mesh
            .normals
            .iter()
            .all(|n| (n.length_squared() - 1.0).abs() < 1e-6)
        {
            Cow::Borrowed(mesh.normals.as_slice())
        } else {
            Cow::Owned(
                mesh.normals
                    .iter()
                    .map(|n| n.try_normalize().unwrap_or(Vec3::Y))
                    .collect(),
            )
        };
        Ok(Self {
            positions: &mesh.positions,
            normals,
            triangles: &mesh.triangles,
        })
    }

    /// Axis-aligned bounds of all positions (the mesh is not empty).
    fn bounds(&self) -> (Vec3, Vec3) {
        self.positions.iter().fold(
            (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
            |(lo, hi), &p| (lo.min(p), hi.max(p)),
        )
    }
}

/// Writes the three coordinates of `v` as little-endian `f32`.
fn write_vec3(out: &mut dyn Write, v: Vec3) -> io::Result<()> {
    let mut bytes = [0u8; 12];
    for (dst, c) in bytes.chunks_exact_mut(4).zip(v.to_array()) {
        dst.copy_from_slice(&c.to_le_bytes());
    }
    out.write_all(&bytes)
}

#[cfg(test)]
mod tests;
