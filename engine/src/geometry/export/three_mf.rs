//! 3MF export (the 3D Manufacturing Format slicers and printer software read): one object
//! holding the mesh, one build item placing it, written by the `threemf` crate as its ZIP
//! package (`[Content_Types].xml`, `_rels/.rels`, `3D/model.model`).
//!
//! 3MF stores no normals and names a unit; the mesh's coordinates are written as they are in
//! millimetres, 3MF's default and the unit STL files are read in, so a shape exported both
//! ways has the same size in a slicer.

use std::io::{self, Cursor, Write};

use threemf::model::{Mesh, Metadata, Model, Triangle, Triangles, Vertex, Vertices};

use super::PreparedMesh;

/// Writes `mesh` as a 3MF package named `name` (the object's name and the model's title).
pub(super) fn write_3mf(
    mesh: &PreparedMesh<'_>,
    name: &str,
    out: &mut dyn Write,
) -> io::Result<()> {
    let vertex = mesh
        .positions
        .iter()
        .map(|p| Vertex {
            x: f64::from(p.x),
            y: f64::from(p.y),
            z: f64::from(p.z),
        })
        .collect();
    let triangle = mesh
        .triangles
        .iter()
        .map(|&[v1, v2, v3]| Triangle {
            v1: v1 as usize,
            v2: v2 as usize,
            v3: v3 as usize,
        })
        .collect();
    let mut model = Model::from(Mesh {
        vertices: Vertices { vertex },
        triangles: Triangles { triangle },
    });
    for object in &mut model.resources.object {
        object.name = Some(name.to_owned());
    }
    model.metadata = vec![
        Metadata {
            name: "Title".to_owned(),
            value: Some(name.to_owned()),
        },
        Metadata {
            name: "Application".to_owned(),
            value: Some("cns-edit".to_owned()),
        },
    ];
    let mut package = Cursor::new(Vec::new());
    threemf::write(&mut package, model).map_err(io::Error::other)?;
    out.write_all(&package.into_inner())
}
