//! Wavefront OBJ export: `v x y z`, `vn x y z` and `f a//a b//b c//c` lines (1-based).

use std::io::{self, Write};

use super::PreparedMesh;

/// Writes `mesh` as OBJ text (floats in shortest round-trip form).
pub(super) fn write_obj(mesh: &PreparedMesh<'_>, out: &mut dyn Write) -> io::Result<()> {
    writeln!(out, "# {}", super::gltf::GENERATOR)?;
    writeln!(
        out,
        "# {} vertices, {} triangles",
        mesh.positions.len(),
        mesh.triangles.len()
    )?;
    for p in mesh.positions {
        writeln!(out, "v {} {} {}", p.x, p.y, p.z)?;
    }
    for n in mesh.normals.iter() {
        writeln!(out, "vn {} {} {}", n.x, n.y, n.z)?;
    }
    for t in mesh.triangles {
        let [a, b, c] = t.map(|i| u64::from(i) + 1);
        writeln!(out, "f {a}//{a} {b}//{b} {c}//{c}")?;
    }
    Ok(())
}
