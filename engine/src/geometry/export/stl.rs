//! Binary STL export: an 80-byte header, the triangle count, then per triangle the unit face
//! normal (from the winding, counter-clockwise outside), three corners and a zero attribute.

use std::io::{self, Write};

use glam::Vec3;

use super::{PreparedMesh, write_vec3};

/// Bytes of one binary STL triangle record.
#[cfg(test)]
pub(super) const STL_RECORD: usize = 50;

/// Writes `mesh` as binary STL.
pub(super) fn write_stl(mesh: &PreparedMesh<'_>, out: &mut dyn Write) -> io::Result<()> {
    let count = u32::try_from(mesh.triangles.len())
        .map_err(|_| io::Error::other("too many triangles for STL"))?;
    let mut header = [b' '; 80];
    let text = b"binary STL written by cns-edit";
    header[..text.len()].copy_from_slice(text);
    out.write_all(&header)?;
    out.write_all(&count.to_le_bytes())?;
    for t in mesh.triangles {
        let [a, b, c] = t.map(|i| mesh.positions[i as usize]);
        let normal = (b - a).cross(c - a).try_normalize().unwrap_or(Vec3::ZERO);
        for v in [normal, a, b, c] {
            write_vec3(out, v)?;
        }
        out.write_all(&[0, 0])?;
    }
    Ok(())
}
