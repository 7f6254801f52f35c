//! glTF 2.0 export: binary `.glb` and self-contained `.gltf` (buffer as a base64 data URI).
//!
//! One buffer holds positions, normals (both `VEC3` `FLOAT`, tightly packed) and indices
//! (`SCALAR` `UNSIGNED_INT`, `ELEMENT_ARRAY_BUFFER`), each in its own 4-byte aligned buffer
//! view; the document has one mesh with one triangle primitive, one node and one scene. The
//! JSON is built with `gltf-json`.

use std::collections::BTreeMap;
use std::io::{self, Write};

use gltf_json as json;
use json::validation::{Checked, USize64};

use super::{PreparedMesh, write_vec3};

/// GLB header magic, `"glTF"` read as a little-endian `u32`.
pub(super) const GLB_MAGIC: u32 = 0x4654_6C67;
/// GLB chunk type of the JSON chunk (`"JSON"`).
pub(super) const GLB_CHUNK_JSON: u32 = 0x4E4F_534A;
/// GLB chunk type of the binary chunk (`"BIN\0"`).
pub(super) const GLB_CHUNK_BIN: u32 = 0x004E_4942;
/// The `asset.generator` string.
pub(super) const GENERATOR: &str = "cns-edit";

/// Writes `mesh` as a binary glTF (GLB) file.
pub(super) fn write_glb(
    mesh: &PreparedMesh<'_>,
    name: &str,
    out: &mut dyn Write,
) -> io::Result<()> {
    let bin = buffer_bytes(mesh)?;
    let root = document(mesh, name, bin.len(), None);
    let json = root.to_vec().map_err(io::Error::other)?;
    let json_len = padded(json.len());
    let bin_len = padded(bin.len());
    let total = 12 + 8 + json_len + 8 + bin_len;
    let total = u32::try_from(total)
        .map_err(|_| io::Error::other(format!("{total} bytes is too large for a GLB file")))?;
    let mut header = Vec::with_capacity(20);
    for word in [GLB_MAGIC, 2, total, json_len as u32, GLB_CHUNK_JSON] {
        header.extend_from_slice(&word.to_le_bytes());
    }
    out.write_all(&header)?;
    out.write_all(&json)?;
    out.write_all(&vec![b' '; json_len - json.len()])?;
    out.write_all(&(bin_len as u32).to_le_bytes())?;
    out.write_all(&GLB_CHUNK_BIN.to_le_bytes())?;
    out.write_all(&bin)?;
    out.write_all(&vec![0u8; bin_len - bin.len()])?;
    Ok(())
}

/// Writes `mesh` as one `.gltf` JSON file with the buffer embedded as a data URI.
pub(super) fn write_gltf(
    mesh: &PreparedMesh<'_>,
    name: &str,
    out: &mut dyn Write,
) -> io::Result<()> {
    let bin = buffer_bytes(mesh)?;
    let uri = format!("data:application/octet-stream;base64,{}", base64(&bin));
    let root = document(mesh, name, bin.len(), Some(uri));
    root.to_writer_pretty(&mut *out).map_err(io::Error::other)?;
    out.write_all(b"\n")
}

/// `len` rounded up to a multiple of 4.
fn padded(len: usize) -> usize {
    len.div_ceil(4) * 4
}

/// Byte sizes of the three buffer views, in buffer order.
fn view_lengths(mesh: &PreparedMesh<'_>) -> [usize; 3] {
    [
        mesh.positions.len() * 12,
        mesh.normals.len() * 12,
        mesh.triangles.len() * 12,
    ]
}

/// The binary buffer: positions, normals, indices (little-endian, each 4-byte aligned).
fn buffer_bytes(mesh: &PreparedMesh<'_>) -> io::Result<Vec<u8>> {
    let mut bin = Vec::with_capacity(view_lengths(mesh).iter().sum());
    for &p in mesh.positions {
        write_vec3(&mut bin, p)?;
    }
    for &n in mesh.normals.iter() {
        write_vec3(&mut bin, n)?;
    }
    for &i in mesh.triangles.iter().flatten() {
        bin.extend_from_slice(&i.to_le_bytes());
    }
    Ok(bin)
}

/// The glTF document for `mesh` whose buffer has `byte_length` bytes at `uri` (`None`: the
/// GLB binary chunk).
fn document(
    mesh: &PreparedMesh<'_>,
    name: &str,
    byte_length: usize,
    uri: Option<String>,
) -> json::Root {
    let mut root = json::Root {
        asset: json::Asset {
            version: "2.0".to_owned(),
            generator: Some(GENERATOR.to_owned()),
            ..Default::default()
        },
        ..Default::default()
    };
    let buffer = root.push(json::Buffer {
        byte_length: USize64::from(byte_length),
        name: None,
        uri,
        extensions: Default::default(),
        extras: Default::default(),
    });
    let mut offset = 0;
    let [positions_len, normals_len, indices_len] = view_lengths(mesh);
    let mut view = |root: &mut json::Root, length: usize, target: json::buffer::Target| {
        let index = root.push(json::buffer::View {
            buffer,
            byte_length: USize64::from(length),
            byte_offset: Some(USize64::from(offset)),
            byte_stride: None,
            name: None,
            target: Some(Checked::Valid(target)),
            extensions: Default::default(),
            extras: Default::default(),
        });
        offset += padded(length);
        index
    };
    let positions_view = view(&mut root, positions_len, json::buffer::Target::ArrayBuffer);
    let normals_view = view(&mut root, normals_len, json::buffer::Target::ArrayBuffer);
    let indices_view = view(
        &mut root,
        indices_len,
        json::buffer::Target::ElementArrayBuffer,
    );

    let accessor =
        |view, count: usize, component, type_, bounds: Option<(glam::Vec3, glam::Vec3)>| {
            json::Accessor {
                buffer_view: Some(view),
                byte_offset: Some(USize64(0)),
                count: USize64::from(count),
                component_type: Checked::Valid(json::accessor::GenericComponentType(component)),
                extensions: Default::default(),
                extras: Default::default(),
                type_: Checked::Valid(type_),
                min: bounds.map(|(lo, _)| serde_json::json!(lo.to_array())),
                max: bounds.map(|(_, hi)| serde_json::json!(hi.to_array())),
                name: None,
                normalized: false,
                sparse: None,
            }
        };
    use json::accessor::{ComponentType, Type};
    let positions = root.push(accessor(
        positions_view,
        mesh.positions.len(),
        ComponentType::F32,
        Type::Vec3,
        Some(mesh.bounds()),
    ));
    let normals = root.push(accessor(
        normals_view,
        mesh.normals.len(),
        ComponentType::F32,
        Type::Vec3,
        None,
    ));
    let indices = root.push(accessor(
        indices_view,
        mesh.triangles.len() * 3,
        ComponentType::U32,
        Type::Scalar,
        None,
    ));

    let attributes = BTreeMap::from([
        (Checked::Valid(json::mesh::Semantic::Positions), positions),
        (Checked::Valid(json::mesh::Semantic::Normals), normals),
    ]);
    let mesh_index = root.push(json::Mesh {
        extensions: Default::default(),
        extras: Default::default(),
        name: Some(name.to_owned()),
        primitives: vec![json::mesh::Primitive {
            attributes,
            extensions: Default::default(),
            extras: Default::default(),
            indices: Some(indices),
            material: None,
            mode: Checked::Valid(json::mesh::Mode::Triangles),
            targets: None,
        }],
        weights: None,
    });
    let node = root.push(json::Node {
        mesh: Some(mesh_index),
        name: Some(name.to_owned()),
        ..Default::default()
    });
    let scene = root.push(json::Scene {
        extensions: Default::default(),
        extras: Default::default(),
        name: None,
        nodes: vec![node],
    });
    root.scene = Some(scene);
    root
}

/// Standard base64 (RFC 4648, with `=` padding).
pub(super) fn base64(bytes: &[u8]) -> String {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [
            chunk[0],
            chunk.get(1).copied().unwrap_or(0),
            chunk.get(2).copied().unwrap_or(0),
        ];
        let n = u32::from(b[0]) << 16 | u32::from(b[1]) << 8 | u32::from(b[2]);
        let sextet = |shift: u32| char::from(ALPHABET[((n >> shift) & 63) as usize]);
        out.push(sextet(18));
        out.push(sextet(12));
        out.push(if chunk.len() > 1 { sextet(6) } else { '=' });
        out.push(if chunk.len() > 2 { sextet(0) } else { '=' });
    }
    out
}
