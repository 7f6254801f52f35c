//! Wavefront OBJ reader, through the `tobj` crate.
//!
//! Faces are triangulated by tobj (fans), points and lines are ignored, materials are not
//! loaded (no `.mtl` file is opened). All models (`o` / `g` groups) are merged into one mesh;
//! since tobj gives every model its own copy of shared vertices, and texture/normal seams do
//! not matter here, vertices with bit-identical positions are welded. Position indices are used
//! directly (tobj's `single_index` mode would split vertices at texture seams).
//!
//! tobj reports errors without a location, so on failure the text is scanned again to name the
//! first offending line (a malformed `v` line, a face index out of range or unparsable).

use std::io::Cursor;
use std::path::Path;

use glam::Vec3;

use super::{as_text, finish, numbered_lines, weld_exact};
use crate::error::{Error, Result};
use crate::geometry::mesh::TriMesh;

/// Parses an OBJ file's bytes.
pub(super) fn parse(path: &Path, data: &[u8]) -> Result<TriMesh> {
    let options = tobj::LoadOptions {
        triangulate: true,
        single_index: false,
        ignore_points: true,
        ignore_lines: true,
    };
    // OBJ is text: a NUL byte means a binary file under the wrong name (tobj would only say
    // "read error"). Other bytes that are not UTF-8 (a Latin-1 comment) are replaced.
    if let Some(at) = data.iter().position(|&b| b == 0) {
        return Err(Error::import(
            path,
            format!("not a text OBJ file: byte {at} is binary data (a binary file named .obj?)"),
        ));
    }
    let text = as_text(data);
    let mut reader = Cursor::new(text.as_bytes());
    let loaded = tobj::load_obj_buf(&mut reader, &options, |_| {
        Err(tobj::LoadError::OpenFileFailed)
    });
    let models = match loaded {
        Ok((models, _materials)) => models,
        Err(e) => {
            let reason = match diagnose(data) {
                Some(located) => format!("invalid OBJ ({e}): {located}"),
                None => format!("invalid OBJ: {e}"),
            };
            return Err(Error::import(path, reason));
        }
    };
    let total: usize = models.iter().map(|m| m.mesh.positions.len() / 3).sum();
    let mut positions = Vec::with_capacity(total);
    let mut triangles = Vec::new();
    for model in &models {
        let base = positions.len() as u32;
        positions.extend(
            model
                .mesh
                .positions
                .chunks_exact(3)
                .map(|p| Vec3::new(p[0], p[1], p[2])),
        );
        triangles.extend(
            model
                .mesh
                .indices
                .chunks_exact(3)
                .map(|t| [base + t[0], base + t[1], base + t[2]]),
        );
    }
    if let Some(i) = positions.iter().position(|p| !p.is_finite()) {
        let p = positions[i];
        let reason = match diagnose(data) {
            Some(located) => located,
            None => format!(
                "a vertex has a non-finite coordinate ({}, {}, {})",
                p.x, p.y, p.z
            ),
        };
        return Err(Error::import(path, reason));
    }
    if triangles.is_empty() {
        return finish(path, positions, triangles);
    }
    let positions = weld_exact(&positions, &mut triangles);
    finish(path, positions, triangles)
}

/// Finds the first line that makes the OBJ invalid: a `v` line without three finite numbers,
/// or an `f` line whose vertex references are not integers naming an existing vertex (OBJ
/// indices start at 1; negative ones count back from the last vertex defined so far).
fn diagnose(data: &[u8]) -> Option<String> {
    let text = as_text(data);
    let mut vertices: i64 = 0;
    let mut faces = 0usize;
    for (line, content) in numbered_lines(&text) {
        let mut words = content.split_ascii_whitespace();
        match words.next() {
            Some("v") => {
                let mut xyz = [0f32; 3];
                for c in &mut xyz {
                    let Some(value) = words.next().and_then(|w| w.parse::<f32>().ok()) else {
                        return Some(format!(
                            "line {line}: vertex {vertices} needs three numbers, found \
                             '{content}'"
                        ));
                    };
                    *c = value;
                }
                if !Vec3::from(xyz).is_finite() {
                    return Some(format!(
                        "line {line}: vertex {vertices} has a non-finite coordinate \
                         ({}, {}, {})",
                        xyz[0], xyz[1], xyz[2]
                    ));
                }
                vertices += 1;
            }
            Some("f") => {
                for word in words {
                    let first = word.split('/').next().unwrap_or("");
                    let Ok(index) = first.parse::<i64>() else {
                        return Some(format!(
                            "line {line}: face {faces} has an unreadable vertex reference \
                             '{word}'"
                        ));
                    };
                    let resolved = if index < 0 {
                        vertices + index
                    } else {
                        index - 1
                    };
                    if index == 0 || resolved < 0 || resolved >= vertices {
                        return Some(format!(
                            "line {line}: face {faces} refers to vertex {index}, out of range \
                             ({vertices} vertices defined so far)"
                        ));
                    }
                }
                faces += 1;
            }
            _ => {}
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::super::test_util::*;

    const TWO_GROUPS: &str = "# two groups sharing vertices\nmtllib missing.mtl\n\
        v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nvt 0 0\nvn 0 0 1\n\
        g bottom\nusemtl red\nf 1/1/1 3/1/1 2/1/1\nf 1 2 4\n\
        o sides\nf 1//1 4//1 3//1\nf -3 -2 -1\nl 1 2\np 3\n";

    #[test]
    fn groups_merge_and_shared_vertices_weld() {
        let m = load_ok("t.obj", TWO_GROUPS.as_bytes());
        assert_eq!(m.triangles.len(), 4);
        assert_eq!(m.positions.len(), 4);
        assert!(m.stats().watertight, "{:?}", m.stats());
        assert!(m.normals.is_empty());
    }

    #[test]
    fn polygons_are_triangulated() {
        let m = load_ok(
            "q.obj",
            b"v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv -1 1 0\nf 1 2 3 4 5\n",
        );
        assert_eq!(m.triangles.len(), 3);
    }

    #[test]
    fn out_of_range_index_names_line_and_face() {
        let msg = load_err("r.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 9\n");
        assert!(msg.contains("line 5") && msg.contains("face 1"), "{msg}");
    }

    #[test]
    fn malformed_numbers_and_nan_name_the_line() {
        let msg = load_err("b.obj", b"v 0 0 0\nv 1 x 0\nv 0 1 0\nf 1 2 3\n");
        assert!(msg.contains("line 2"), "{msg}");
        let msg = load_err("n.obj", b"v 0 0 0\nv 1 0 0\nv 0 nan 0\nf 1 2 3\n");
        assert!(msg.contains("line 3") && msg.contains("vertex 2"), "{msg}");
    }

    /// A binary file named .obj says so (tobj alone says "read error"); a comment in Latin-1
    /// (not UTF-8) does not stop a file from loading.
    #[test]
    fn binary_data_is_named_and_latin1_comments_load() {
        let msg = load_err("bin.obj", &[0x7f, b'E', b'L', b'F', 0, 1, 2, 0xff, 0xfe]);
        assert!(msg.contains("not a text OBJ file: byte 4"), "{msg}");
        let m = load_ok("l1.obj", b"# caf\xe9\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n");
        assert_eq!(m.triangles.len(), 1);
    }

    #[test]
    fn no_faces_is_an_error() {
        let msg = load_err("p.obj", b"v 0 0 0\nv 1 0 0\nl 1 2\n");
        assert!(msg.contains("no triangles"), "{msg}");
    }

    #[test]
    fn shapenet_obj_loads() {
        let dir = std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../shared/data/shapenet-bench-obj"
        ));
        if !dir.is_dir() {
            assert!(
                std::env::var_os("CNS_REQUIRE_DATA").is_none(),
                "CNS_REQUIRE_DATA is set but {} does not exist",
                dir.display()
            );
            println!("skipped: ../shared/data not found ({})", dir.display());
            return;
        }
        let mut paths: Vec<_> = std::fs::read_dir(dir)
            .expect("read_dir")
            .filter_map(|e| e.ok().map(|e| e.path()))
            .collect();
        paths.sort();
        for path in paths.iter().take(5) {
            let m = match crate::geometry::import::load_mesh(path) {
                Ok(m) => m,
                Err(e) => panic!("{e}"),
            };
            assert!(!m.triangles.is_empty());
        }
    }
}
