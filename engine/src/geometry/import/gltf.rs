//! glTF 2.0 reader (`.glb` binary and `.gltf` JSON), through the `gltf` crate: so a mesh
//! saved by the editor or `cns-edit` opens again, and meshes from other tools open too.
//!
//! The default scene (else the first, else every mesh as it is) is walked with each node's
//! transform; every triangle primitive (triangles, strips, fans) is merged into one mesh,
//! points and lines are dropped. Buffers come from the GLB's binary chunk or from base64
//! `data:` URIs (what our `.gltf` export writes); a buffer in an external file is refused with
//! its name, since a shape is opened as one file. Vertices with bit-identical positions are
//! welded (every primitive has its own vertex list).

use std::path::Path;

use glam::{Mat4, Vec3};
use gltf::accessor::{DataType, Dimensions};
use gltf::mesh::Mode;

use super::{finish, weld_exact};
use crate::error::{Error, Result};
use crate::geometry::mesh::TriMesh;

/// Parses a `.glb` or `.gltf` file's bytes.
pub(super) fn parse(path: &Path, data: &[u8]) -> Result<TriMesh> {
    // The gltf crate is trusted with the bytes only behind two guards: the one index its
    // validation reads unchecked is checked first (see `open`), and a panic it might still
    // raise on a malformed file becomes an error instead of taking the program down.
    std::panic::catch_unwind(|| read(path, data)).unwrap_or_else(|_| {
        Err(Error::import(
            path,
            "invalid glTF: the glTF reader failed on this file",
        ))
    })
}

/// The glTF document of `data`, validated: parsed without validation, its POSITION accessor
/// indices checked (gltf-json 1.4's validation indexes them unchecked and would panic), then
/// validated by the crate.
fn open(path: &Path, data: &[u8]) -> Result<gltf::Gltf> {
    let bad = |why: String| Error::import(path, why);
    let raw = gltf::Gltf::from_slice_without_validation(data)
        .map_err(|e| bad(format!("invalid glTF: {e}")))?;
    let json = raw.document.into_json();
    let accessors = json.accessors.len();
    for (m, mesh) in json.meshes.iter().enumerate() {
        for primitive in &mesh.primitives {
            for index in primitive.attributes.values() {
                if index.value() >= accessors {
                    return Err(bad(format!(
                        "invalid glTF: mesh {m} uses accessor {} of {accessors}",
                        index.value()
                    )));
                }
            }
        }
    }
    let document =
        gltf::Document::from_json(json).map_err(|e| bad(format!("invalid glTF: {e}")))?;
    Ok(gltf::Gltf {
        document,
        blob: raw.blob,
    })
}

/// [`parse`] without its panic guard.
fn read(path: &Path, data: &[u8]) -> Result<TriMesh> {
    let bad = |why: String| Error::import(path, why);
    let document = open(path, data)?;
    let mut buffers: Vec<Vec<u8>> = Vec::new();
    for buffer in document.buffers() {
        let bytes = match buffer.source() {
            gltf::buffer::Source::Bin => document
                .blob
                .clone()
                .ok_or_else(|| bad("a buffer refers to a binary chunk the file lacks".into()))?,
            gltf::buffer::Source::Uri(uri) => data_uri(uri).ok_or_else(|| {
                bad(format!(
                    "buffer {} is in another file ({uri:?}); save the shape as one .glb",
                    buffer.index()
                ))
            })??,
        };
        if bytes.len() < buffer.length() {
            return Err(bad(format!(
                "buffer {} holds {} bytes, its declared length is {}",
                buffer.index(),
                bytes.len(),
                buffer.length()
            )));
        }
        buffers.push(bytes);
    }
    let mut positions = Vec::new();
    let mut triangles = Vec::new();
    let mut add = |mesh: gltf::Mesh<'_>, transform: Mat4| -> Result<()> {
        for primitive in mesh.primitives() {
            if triangles.len() > MAX_TRIANGLES {
                return Err(bad(format!(
                    "the scene expands to more than {MAX_TRIANGLES} triangles (its meshes \
                     instanced too often)"
                )));
            }
            let mode = primitive.mode();
            if !matches!(
                mode,
                Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan
            ) {
                continue;
            }
            // The crate's readers assume what the spec requires (and panic otherwise): float
            // VEC3 positions, unsigned scalar indices.
            let kind = |a: &gltf::Accessor<'_>| (a.data_type(), a.dimensions());
            if let Some(a) = primitive.get(&gltf::Semantic::Positions)
                && kind(&a) != (DataType::F32, Dimensions::Vec3)
            {
                return Err(bad(format!(
                    "mesh {}: POSITION is {:?} {:?}, not float VEC3",
                    mesh.index(),
                    a.data_type(),
                    a.dimensions()
                )));
            }
            if let Some(a) = primitive.indices()
                && !matches!(
                    kind(&a),
                    (
                        DataType::U8 | DataType::U16 | DataType::U32,
                        Dimensions::Scalar
                    )
                )
            {
                return Err(bad(format!(
                    "mesh {}: indices are {:?} {:?}, not unsigned scalars",
                    mesh.index(),
                    a.data_type(),
                    a.dimensions()
                )));
            }
            let reader = primitive.reader(|b| buffers.get(b.index()).map(Vec::as_slice));
            let Some(points) = reader.read_positions() else {
                continue;
            };
            let base = u32::try_from(positions.len())
                .map_err(|_| bad("more vertices than a mesh can index".into()))?;
            let start = positions.len();
            positions.extend(points.map(|p| transform.transform_point3(Vec3::from(p))));
            let count = positions.len() - start;
            let indices: Vec<u32> = match reader.read_indices() {
                Some(ix) => ix.into_u32().collect(),
                None => (0..count as u32).collect(),
            };
            if let Some(&i) = indices.iter().find(|&&i| i as usize >= count) {
                return Err(bad(format!(
                    "mesh {} has index {i} but its primitive has {count} vertices",
                    mesh.index()
                )));
            }
            let corner = |i: u32| base + i;
            match mode {
                Mode::Triangles => triangles.extend(
                    indices
                        .chunks_exact(3)
                        .map(|t| [corner(t[0]), corner(t[1]), corner(t[2])]),
                ),
                Mode::TriangleStrip => {
                    for (k, w) in indices.windows(3).enumerate() {
                        let t = if k % 2 == 0 {
                            [w[0], w[1], w[2]]
                        } else {
                            [w[1], w[0], w[2]]
                        };
                        triangles.push(t.map(corner));
                    }
                }
                _ => {
                    if let Some((&first, rest)) = indices.split_first() {
                        for pair in rest.windows(2) {
                            triangles.push([corner(first), corner(pair[0]), corner(pair[1])]);
                        }
                    }
                }
            }
        }
        Ok(())
    };
    match document
        .default_scene()
        .or_else(|| document.scenes().next())
    {
        Some(scene) => {
            // Depth-first over the node tree, each node with its parents' transforms.
            let mut stack: Vec<(gltf::Node<'_>, Mat4, usize)> =
                scene.nodes().map(|n| (n, Mat4::IDENTITY, 0)).collect();
            while let Some((node, parent, depth)) = stack.pop() {
                if depth > MAX_DEPTH {
                    return Err(bad(format!("the node tree is deeper than {MAX_DEPTH}")));
                }
                let transform = parent * Mat4::from_cols_array_2d(&node.transform().matrix());
                if let Some(mesh) = node.mesh() {
                    add(mesh, transform)?;
                }
                stack.extend(node.children().map(|c| (c, transform, depth + 1)));
            }
        }
        None => {
            for mesh in document.meshes() {
                add(mesh, Mat4::IDENTITY)?;
            }
        }
    }
    if positions.iter().all(|p| p.is_finite()) && !triangles.is_empty() {
        let welded = weld_exact(&positions, &mut triangles);
        return finish(path, welded, triangles);
    }
    finish(path, positions, triangles)
}

/// The deepest node tree read (glTF forbids cycles; a file that has one anyway stops here).
const MAX_DEPTH: usize = 64;

/// The most triangles a scene may expand to through its instances.
const MAX_TRIANGLES: usize = 50_000_000;

/// The bytes of a base64 `data:` URI, `None` for any other URI.
fn data_uri(uri: &str) -> Option<Result<Vec<u8>, Error>> {
    let rest = uri.strip_prefix("data:")?;
    let (_, payload) = rest.split_once(";base64,")?;
    Some(
        base64::decode(payload)
            .map_err(|e| Error::Invalid(format!("a buffer's data URI is not base64: {e}"))),
    )
}

#[cfg(test)]
mod tests {
    use super::super::test_util::{load_err, load_ok};
    use crate::geometry::export::encode_mesh;
    use crate::geometry::primitives;

    /// What the editor saves opens again, GLB and glTF alike, with the same triangles.
    #[test]
    fn our_exports_open_again() {
        let bench = primitives::demo_bench();
        for name in ["b.glb", "b.gltf"] {
            let bytes = encode_mesh(&bench, std::path::Path::new(name)).expect("exports");
            let back = load_ok(name, &bytes);
            assert_eq!(back.triangles.len(), bench.triangles.len(), "{name}");
            let (lo, hi) = bench.bounds().expect("bounds");
            let (blo, bhi) = back.bounds().expect("bounds");
            assert!((lo - blo).abs().max_element() < 1e-6, "{name}");
            assert!((hi - bhi).abs().max_element() < 1e-6, "{name}");
        }
    }

    /// A GLB whose indices accessor is a float (found by the `mesh_gltf` fuzz target: the
    /// crate's index reader panicked on it) is refused with a message.
    #[test]
    fn float_indices_are_refused() {
        let crash = include_bytes!("../../../../fuzz/regressions/mesh_gltf-float-indices.glb");
        let msg = load_err("crash.glb", crash);
        assert!(msg.contains("not unsigned scalars"), "{msg}");
    }

    #[test]
    fn bad_files_say_what_is_wrong() {
        assert!(load_err("x.glb", b"glTF\x02\0\0\0junk").contains("invalid glTF"));
        let external =
            r#"{"asset": {"version": "2.0"}, "buffers": [{"uri": "mesh.bin", "byteLength": 36}]}"#;
        let msg = load_err("x.gltf", external.as_bytes());
        assert!(
            msg.contains("another file") && msg.contains("mesh.bin"),
            "{msg}"
        );
        let empty = r#"{"asset": {"version": "2.0"}}"#;
        assert!(load_err("e.gltf", empty.as_bytes()).contains("no triangles"));
    }
}
