//! Binary little-endian PLY export: a `vertex` element with `float` `x y z nx ny nz`, a `face`
//! element with a `uchar`-counted `uint` list `vertex_indices` (every face a triangle), the
//! layout most tools read (MeshLab, Blender, Open3D) and the importer's own.

use std::io::{self, Write};

use super::{PreparedMesh, write_vec3};

/// Writes `mesh` as binary little-endian PLY.
pub(super) fn write_ply(mesh: &PreparedMesh<'_>, out: &mut dyn Write) -> io::Result<()> {
    let header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment written by cns-edit\n\
         element vertex {}\nproperty float x\nproperty float y\nproperty float z\n\
         property float nx\nproperty float ny\nproperty float nz\n\
         element face {}\nproperty list uchar uint vertex_indices\nend_header\n",
        mesh.positions.len(),
        mesh.triangles.len()
    );
    out.write_all(header.as_bytes())?;
    let mut buf = Vec::with_capacity(24 * mesh.positions.len() + 13 * mesh.triangles.len());
    for (&p, &n) in mesh.positions.iter().zip(mesh.normals.iter()) {
        write_vec3(&mut buf, p)?;
        write_vec3(&mut buf, n)?;
    }
    for t in mesh.triangles {
        buf.push(3);
        for i in t {
            buf.extend_from_slice(&i.to_le_bytes());
        }
    }
    out.write_all(&buf)
}
