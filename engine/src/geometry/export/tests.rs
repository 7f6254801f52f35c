//! Round-trip tests of every export format, and the Khronos validator on the glTF outputs.

use super::gltf::{GENERATOR, GLB_CHUNK_BIN, GLB_CHUNK_JSON, GLB_MAGIC, base64};
use super::stl::STL_RECORD;
use super::*;
use crate::geometry::marching_cubes::extract;
use crate::geometry::volume::Volume;
use gltf_json as json;
use std::fs;
use std::path::PathBuf;
use std::process::Command;

/// A sphere from marching cubes (with gradient normals).
fn sphere_mesh() -> TriMesh {
    let proto = Volume::filled(24, 0.0);
    let v = Volume::from_fn(24, |i, j, k| proto.cell_center(i, j, k).length() - 0.6);
    extract(&v, 0.0)
}

/// A unit cube without normals, offset from the origin.
fn cube_mesh() -> TriMesh {
    let positions = (0..8)
        .map(|c| Vec3::new((c & 1) as f32, ((c >> 1) & 1) as f32, ((c >> 2) & 1) as f32) + 0.25)
        .collect();
    let triangles = vec![
        [0, 2, 1],
        [1, 2, 3],
        [4, 5, 6],
        [5, 7, 6],
        [0, 1, 4],
        [1, 5, 4],
        [2, 6, 3],
        [3, 6, 7],
        [0, 4, 2],
        [2, 4, 6],
        [1, 3, 5],
        [3, 7, 5],
    ];
    TriMesh::new(positions, triangles)
}

fn u32_at(bytes: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap())
}

fn f32_at(bytes: &[u8], at: usize) -> f32 {
    f32::from_le_bytes(bytes[at..at + 4].try_into().unwrap())
}

fn base64_decode(text: &str) -> Vec<u8> {
    const ALPHABET: &[u8] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = Vec::new();
    for quad in text.as_bytes().chunks(4) {
        assert_eq!(quad.len(), 4, "base64 length must be a multiple of 4");
        let vals: Vec<u32> = quad
            .iter()
            .map(|&c| match c {
                b'=' => 0,
                c => ALPHABET.iter().position(|&a| a == c).unwrap() as u32,
            })
            .collect();
        let n = vals[0] << 18 | vals[1] << 12 | vals[2] << 6 | vals[3];
        let pad = quad.iter().filter(|&&c| c == b'=').count();
        out.extend_from_slice(&n.to_be_bytes()[1..4 - pad]);
    }
    out
}

/// Checks a parsed glTF document and its buffer against `mesh` (with `normals` expected).
fn check_document(root: &json::Root, bin: &[u8], mesh: &TriMesh, normals: &[Vec3]) {
    use json::validation::Validate;
    let mut problems = Vec::new();
    root.validate(root, json::Path::new, &mut |path, err| {
        problems.push(format!("{}: {err}", path()));
    });
    assert!(problems.is_empty(), "gltf-json validation: {problems:?}");
    assert_eq!(root.asset.version, "2.0");
    assert_eq!(root.asset.generator.as_deref(), Some(GENERATOR));
    assert_eq!(
        (root.meshes.len(), root.nodes.len(), root.scenes.len()),
        (1, 1, 1)
    );
    assert_eq!(root.scene.map(|s| s.value()), Some(0));
    assert_eq!(root.buffers.len(), 1);
    assert!(root.buffers[0].byte_length.0 as usize <= bin.len());

    let prim = &root.meshes[0].primitives[0];
    assert_eq!(
        prim.mode,
        json::validation::Checked::Valid(json::mesh::Mode::Triangles)
    );
    let attr = |s| prim.attributes[&json::validation::Checked::Valid(s)].value();
    let view_data = |accessor: &json::Accessor| {
        let view = &root.buffer_views[accessor.buffer_view.unwrap().value()];
        let start = view.byte_offset.unwrap().0 as usize + accessor.byte_offset.unwrap().0 as usize;
        assert_eq!(start % 4, 0, "buffer views are 4-byte aligned");
        &bin[start..start + view.byte_length.0 as usize]
    };

    let pos = &root.accessors[attr(json::mesh::Semantic::Positions)];
    assert_eq!(pos.count.0 as usize, mesh.positions.len());
    let data = view_data(pos);
    let read: Vec<Vec3> = (0..mesh.positions.len())
        .map(|i| {
            Vec3::new(
                f32_at(data, 12 * i),
                f32_at(data, 12 * i + 4),
                f32_at(data, 12 * i + 8),
            )
        })
        .collect();
    assert_eq!(read, mesh.positions);
    let (lo, hi) = mesh.bounds().unwrap();
    let as_vec3 = |v: &serde_json::Value| {
        let a: Vec<f32> = serde_json::from_value(v.clone()).unwrap();
        Vec3::from_slice(&a)
    };
    assert_eq!(as_vec3(pos.min.as_ref().unwrap()), lo);
    assert_eq!(as_vec3(pos.max.as_ref().unwrap()), hi);

    let nrm = &root.accessors[attr(json::mesh::Semantic::Normals)];
    let data = view_data(nrm);
    for (i, expected) in normals.iter().enumerate() {
        let n = Vec3::new(
            f32_at(data, 12 * i),
            f32_at(data, 12 * i + 4),
            f32_at(data, 12 * i + 8),
        );
        assert!((n.length() - 1.0).abs() < 1e-5);
        assert!((n - expected.normalize()).length() < 1e-5);
    }

    let idx = &root.accessors[prim.indices.unwrap().value()];
    assert_eq!(idx.count.0 as usize, mesh.triangles.len() * 3);
    assert!(matches!(
        idx.component_type,
        json::validation::Checked::Valid(json::accessor::GenericComponentType(
            json::accessor::ComponentType::U32
        ))
    ));
    let view = &root.buffer_views[idx.buffer_view.unwrap().value()];
    assert_eq!(
        view.target,
        Some(json::validation::Checked::Valid(
            json::buffer::Target::ElementArrayBuffer
        ))
    );
    let data = view_data(idx);
    let read: Vec<u32> = (0..mesh.triangles.len() * 3)
        .map(|i| u32_at(data, 4 * i))
        .collect();
    let expected: Vec<u32> = mesh.triangles.iter().flatten().copied().collect();
    assert_eq!(read, expected);
}

/// Splits a GLB file into its JSON and BIN chunks, checking the container structure.
fn parse_glb(bytes: &[u8]) -> (json::Root, Vec<u8>) {
    assert_eq!(u32_at(bytes, 0), GLB_MAGIC);
    assert_eq!(&bytes[0..4], b"glTF");
    assert_eq!(u32_at(bytes, 4), 2);
    assert_eq!(u32_at(bytes, 8) as usize, bytes.len());
    let json_len = u32_at(bytes, 12) as usize;
    assert_eq!(u32_at(bytes, 16), GLB_CHUNK_JSON);
    assert_eq!(json_len % 4, 0);
    let json_bytes = &bytes[20..20 + json_len];
    let trimmed = json_bytes.iter().rposition(|&b| b != b' ').unwrap() + 1;
    assert!(
        json_bytes[trimmed..].iter().all(|&b| b == b' '),
        "JSON padded with spaces"
    );
    let root = json::Root::from_slice(json_bytes).unwrap();
    let at = 20 + json_len;
    let bin_len = u32_at(bytes, at) as usize;
    assert_eq!(u32_at(bytes, at + 4), GLB_CHUNK_BIN);
    assert_eq!(bin_len % 4, 0);
    assert_eq!(at + 8 + bin_len, bytes.len());
    (root, bytes[at + 8..].to_vec())
}

#[test]
fn glb_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = sphere_mesh();
    let path = dir.path().join("sphere.glb");
    save_mesh(&mesh, &path, false).unwrap();
    let (root, bin) = parse_glb(&fs::read(&path).unwrap());
    assert_eq!(root.buffers[0].uri, None);
    assert_eq!(root.buffers[0].byte_length.0 as usize, bin.len());
    check_document(&root, &bin, &mesh, &mesh.normals);
    assert_eq!(root.meshes[0].name.as_deref(), Some("sphere"));
}

#[test]
fn gltf_round_trip_embeds_the_buffer() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = sphere_mesh();
    let path = dir.path().join("sphere.gltf");
    save_mesh(&mesh, &path, false).unwrap();
    let text = fs::read_to_string(&path).unwrap();
    let root = json::Root::from_str(&text).unwrap();
    let uri = root.buffers[0].uri.as_deref().unwrap();
    let encoded = uri
        .strip_prefix("data:application/octet-stream;base64,")
        .unwrap();
    let bin = base64_decode(encoded);
    assert_eq!(root.buffers[0].byte_length.0 as usize, bin.len());
    check_document(&root, &bin, &mesh, &mesh.normals);
    // One self-contained file.
    assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1);
}

#[test]
fn mesh_without_normals_gets_computed_ones() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = cube_mesh();
    let mut expected = mesh.clone();
    expected.compute_normals();
    let path = dir.path().join("cube.glb");
    save_mesh(&mesh, &path, false).unwrap();
    let (root, bin) = parse_glb(&fs::read(&path).unwrap());
    check_document(&root, &bin, &mesh, &expected.normals);
    // Corner normals of a cube point diagonally outwards.
    assert!(expected.normals[0].dot(Vec3::NEG_ONE) > 0.9);
}

#[test]
fn unnormalised_normals_are_normalised() {
    let dir = tempfile::tempdir().unwrap();
    let mut mesh = cube_mesh();
    mesh.compute_normals();
    let unit = mesh.normals.clone();
    for n in &mut mesh.normals {
        *n *= 3.0;
    }
    let path = dir.path().join("cube.gltf");
    save_mesh(&mesh, &path, false).unwrap();
    let root = json::Root::from_str(&fs::read_to_string(&path).unwrap()).unwrap();
    let uri = root.buffers[0].uri.as_deref().unwrap();
    let bin = base64_decode(uri.split_once(',').unwrap().1);
    check_document(&root, &bin, &mesh, &unit);
}

#[test]
fn obj_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = sphere_mesh();
    let path = dir.path().join("sphere.obj");
    save_mesh(&mesh, &path, false).unwrap();
    let text = fs::read_to_string(&path).unwrap();
    let (mut v, mut vn, mut f) = (Vec::new(), Vec::new(), Vec::new());
    for line in text.lines() {
        let mut parts = line.split_whitespace();
        let tag = parts.next().unwrap();
        let rest: Vec<&str> = parts.collect();
        let vec3 = |r: &[&str]| {
            Vec3::new(
                r[0].parse().unwrap(),
                r[1].parse().unwrap(),
                r[2].parse().unwrap(),
            )
        };
        match tag {
            "#" => {}
            "v" => v.push(vec3(&rest)),
            "vn" => vn.push(vec3(&rest)),
            "f" => {
                let corners: Vec<u32> = rest
                    .iter()
                    .map(|c| {
                        let (a, b) = c.split_once("//").unwrap();
                        assert_eq!(a, b, "position and normal indices match");
                        a.parse::<u32>().unwrap() - 1
                    })
                    .collect();
                f.push([corners[0], corners[1], corners[2]]);
            }
            other => panic!("unexpected OBJ line tag {other}"),
        }
    }
    assert_eq!(v, mesh.positions, "floats round-trip exactly");
    assert_eq!(vn.len(), mesh.normals.len());
    for (a, b) in vn.iter().zip(&mesh.normals) {
        assert!((*a - *b).length() < 1e-6);
    }
    assert_eq!(f, mesh.triangles);
}

#[test]
fn stl_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = cube_mesh();
    let path = dir.path().join("cube.stl");
    save_mesh(&mesh, &path, false).unwrap();
    let bytes = fs::read(&path).unwrap();
    assert_eq!(bytes.len(), 84 + STL_RECORD * mesh.triangles.len());
    assert!(
        !bytes.starts_with(b"solid"),
        "binary STL must not look like ASCII STL"
    );
    assert_eq!(u32_at(&bytes, 80) as usize, mesh.triangles.len());
    for t in 0..mesh.triangles.len() {
        let at = 84 + STL_RECORD * t;
        let v = |k: usize| {
            Vec3::new(
                f32_at(&bytes, at + 12 * k),
                f32_at(&bytes, at + 12 * k + 4),
                f32_at(&bytes, at + 12 * k + 8),
            )
        };
        let [a, b, c] = mesh.triangle(t);
        assert_eq!([v(1), v(2), v(3)], [a, b, c]);
        let expected = (b - a).cross(c - a).normalize();
        assert!((v(0) - expected).length() < 1e-6);
        // Outward: the cube's centre is at 0.75.
        assert!(v(0).dot((a + b + c) / 3.0 - Vec3::splat(0.75)) > 0.0);
        assert_eq!(&bytes[at + 48..at + 50], &[0, 0]);
    }
}

/// `path` reads back through the importer with `mesh`'s vertices (bit for bit) and triangles.
fn assert_reads_back(path: &std::path::Path, mesh: &TriMesh) {
    let crate::geometry::import::LoadedShape::Mesh(back) =
        crate::geometry::import::load_shape(path).unwrap()
    else {
        panic!("{} read back as voxels", path.display());
    };
    assert_eq!(back.positions, mesh.positions, "floats round-trip exactly");
    assert_eq!(back.triangles, mesh.triangles);
}

/// A PLY written here reads back through the importer with the same vertices and triangles,
/// and its header says what the module promises.
#[test]
fn ply_round_trip_through_the_importer() {
    let dir = tempfile::tempdir().unwrap();
    for (name, mesh) in [("sphere.PLY", sphere_mesh()), ("cube.ply", cube_mesh())] {
        let path = dir.path().join(name);
        save_mesh(&mesh, &path, false).unwrap();
        let bytes = fs::read(&path).unwrap();
        let end = bytes
            .windows(11)
            .position(|w| w == b"end_header\n")
            .expect("a header")
            + 11;
        let header = std::str::from_utf8(&bytes[..end]).unwrap();
        assert!(header.starts_with("ply\nformat binary_little_endian 1.0\n"));
        assert!(header.contains(&format!("element vertex {}\n", mesh.positions.len())));
        assert!(header.contains(&format!("element face {}\n", mesh.triangles.len())));
        assert_eq!(
            bytes.len() - end,
            24 * mesh.positions.len() + 13 * mesh.triangles.len()
        );
        assert_reads_back(&path, &mesh);
    }
}

/// A 3MF written here is a ZIP package with the parts the 3MF core specification requires,
/// its model says millimetres, and it reads back through the importer with the same vertices
/// (f32 through the XML's decimal text, exactly) and triangles.
#[test]
fn three_mf_round_trip_through_the_importer() {
    use std::io::Read;
    let dir = tempfile::tempdir().unwrap();
    for (name, mesh) in [("sphere.3MF", sphere_mesh()), ("cube.3mf", cube_mesh())] {
        let path = dir.path().join(name);
        save_mesh(&mesh, &path, false).unwrap();
        let mut package = zip::ZipArchive::new(fs::File::open(&path).unwrap()).unwrap();
        let names: Vec<String> = package
            .file_names()
            .map(|n| n.unwrap().into_owned())
            .collect();
        for part in ["[Content_Types].xml", "_rels/.rels"] {
            assert!(names.iter().any(|n| n == part), "{name}: {names:?}");
        }
        let model_part = names
            .iter()
            .find(|n| n.ends_with(".model"))
            .unwrap()
            .clone();
        let mut xml = String::new();
        package
            .by_name(&model_part)
            .unwrap()
            .read_to_string(&mut xml)
            .unwrap();
        assert!(xml.contains(r#"unit="millimeter""#), "{xml:.300}");
        let stem = name.split('.').next().unwrap();
        assert!(xml.contains(&format!(r#"name="{stem}""#)), "{xml:.300}");
        assert_reads_back(&path, &mesh);
    }
}

#[test]
fn refuses_to_overwrite_unless_asked() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = cube_mesh();
    for ext in export_extensions() {
        let path = dir.path().join(format!("cube.{ext}"));
        fs::write(&path, b"precious").unwrap();
        let err = save_mesh(&mesh, &path, false).unwrap_err();
        assert!(matches!(err, Error::Exists { .. }), "{ext}: {err}");
        assert_eq!(fs::read(&path).unwrap(), b"precious");
        save_mesh(&mesh, &path, true).unwrap();
        assert_ne!(fs::read(&path).unwrap(), b"precious");
    }
    // Only the written files, no temporary leftovers.
    assert_eq!(
        fs::read_dir(dir.path()).unwrap().count(),
        export_extensions().len()
    );
}

#[test]
fn extension_is_case_insensitive() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("CUBE.GLB");
    save_mesh(&cube_mesh(), &path, false).unwrap();
    parse_glb(&fs::read(&path).unwrap());
}

#[test]
fn unknown_extension_lists_the_supported_ones() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["cube.usdz", "cube", "cube.glb.tmp"] {
        let path = dir.path().join(name);
        let err = save_mesh(&cube_mesh(), &path, false).unwrap_err();
        match &err {
            Error::UnknownFormat { path: p, supported } => {
                assert_eq!(p, &path);
                for ext in export_extensions() {
                    assert!(supported.contains(ext), "{supported}");
                }
            }
            other => panic!("{name}: unexpected error {other}"),
        }
    }
    assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 0);
}

#[test]
fn invalid_meshes_are_rejected_without_writing() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.glb");
    let mut bad_index = cube_mesh();
    bad_index.triangles.push([0, 1, 8]);
    let mut nan = cube_mesh();
    nan.positions[3].y = f32::NAN;
    let mut bad_normals = cube_mesh();
    bad_normals.normals = vec![Vec3::Y; 3];
    for (what, mesh) in [
        ("empty", TriMesh::default()),
        (
            "vertices only",
            TriMesh::new(vec![Vec3::ZERO; 3], Vec::new()),
        ),
        ("index out of range", bad_index),
        ("NaN position", nan),
        ("normal count", bad_normals),
    ] {
        let err = save_mesh(&mesh, &path, false).unwrap_err();
        assert!(matches!(err, Error::Invalid(_)), "{what}: {err}");
    }
    assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 0);
}

#[test]
fn glb_chunks_are_padded() {
    // Vary the name length so the JSON length takes every value mod 4.
    let dir = tempfile::tempdir().unwrap();
    for name in ["a", "ab", "abc", "abcd"] {
        let path = dir.path().join(format!("{name}.glb"));
        save_mesh(&cube_mesh(), &path, false).unwrap();
        let bytes = fs::read(&path).unwrap();
        assert_eq!(bytes.len() % 4, 0);
        parse_glb(&bytes);
    }
}

#[test]
fn base64_matches_rfc4648_vectors() {
    for (input, expected) in [
        ("", ""),
        ("f", "Zg=="),
        ("fo", "Zm8="),
        ("foo", "Zm9v"),
        ("foob", "Zm9vYg=="),
        ("fooba", "Zm9vYmE="),
        ("foobar", "Zm9vYmFy"),
    ] {
        assert_eq!(base64(input.as_bytes()), expected);
        assert_eq!(base64_decode(expected), input.as_bytes());
    }
    let all: Vec<u8> = (0..=255).collect();
    assert_eq!(base64_decode(&base64(&all)), all);
}

/// Runs the Khronos glTF validator (`tools/validate_gltf.mjs`) on written `.glb` and `.gltf`
/// files. Needs `node` and `npm ci` at the repository root; skipped without them unless
/// `CNS_REQUIRE_TOOLS` is set.
#[test]
fn khronos_validator_reports_no_errors() {
    let root = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    let script = root.join("tools/validate_gltf.mjs");
    let have_node = Command::new("node")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    let have_validator = root
        .join("node_modules/gltf-validator/package.json")
        .is_file();
    if !have_node || !have_validator {
        let missing = if have_node {
            "node_modules/gltf-validator"
        } else {
            "node"
        };
        if std::env::var_os("CNS_REQUIRE_TOOLS").is_some() {
            panic!(
                "CNS_REQUIRE_TOOLS is set but {missing} is missing: run npm ci at the repository root"
            );
        }
        eprintln!("skipped: {missing} is missing; run npm ci at the repository root");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let sphere = sphere_mesh();
    let cube = cube_mesh();
    for (mesh, name) in [
        (&sphere, "sphere.glb"),
        (&sphere, "sphere.gltf"),
        (&cube, "cube.glb"),
        (&cube, "cube.gltf"),
    ] {
        let path = dir.path().join(name);
        save_mesh(mesh, &path, false).unwrap();
        let output = Command::new("node")
            .arg(&script)
            .arg(&path)
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&output.stdout);
        let stderr = String::from_utf8_lossy(&output.stderr);
        let report: serde_json::Value = serde_json::from_str(stdout.trim())
            .unwrap_or_else(|e| panic!("{name}: no JSON report ({e}): {stdout} {stderr}"));
        println!("{name}: {report}");
        assert_eq!(report["numErrors"], 0, "{name}: {report}");
        assert_eq!(report["numWarnings"], 0, "{name}: {report}");
        assert!(
            output.status.success(),
            "{name}: exit {:?}: {stderr}",
            output.status
        );
    }
    // The tool itself must fail on a broken file: a POSITION max that does not match the data.
    let good = dir.path().join("cube.gltf");
    let mut doc: serde_json::Value = serde_json::from_slice(&fs::read(&good).unwrap()).unwrap();
    doc["accessors"][0]["max"] = serde_json::json!([9.0, 9.0, 9.0]);
    let broken = dir.path().join("broken.gltf");
    fs::write(&broken, serde_json::to_vec(&doc).unwrap()).unwrap();
    let output = Command::new("node")
        .arg(&script)
        .arg(&broken)
        .output()
        .unwrap();
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    assert!(report["numErrors"].as_u64().unwrap() > 0, "{report}");
    assert_eq!(output.status.code(), Some(1));
}
