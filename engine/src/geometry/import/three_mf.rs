//! 3MF reader: the package is a ZIP archive whose `.model` parts are XML (the 3MF core
//! specification); the model's types are the `threemf` crate's, read here through `zip` and
//! `quick-xml` so that what a package may inflate to is bounded before it is held in memory.
//!
//! Every build item is placed with its transform; an object made of components is expanded
//! with theirs (to a bounded depth, so a cycle is an error), and all of it is merged into one
//! mesh in the file's own coordinates and unit. A transform that mirrors (negative
//! determinant) reverses the triangles' winding, so their normals still point out. A model
//! without build items gives its mesh objects as they are. Materials, colours and the
//! extensions' data are ignored.

use std::collections::HashMap;
use std::io::{Cursor, Read};
use std::path::Path;

use glam::{DAffine3, DVec3, Vec3};
use threemf::model::{Model, Object};

use super::finish;
use crate::error::{Error, Result};
use crate::geometry::mesh::TriMesh;

/// The most bytes one `.model` part may inflate to.
const MAX_MODEL_BYTES: u64 = 1 << 30;

/// The most triangles the build may expand to (instances counted each time).
const MAX_TRIANGLES: usize = 50_000_000;

/// How deep components may nest.
const MAX_DEPTH: usize = 16;

/// Parses a `.3mf` file's bytes.
pub(super) fn parse(path: &Path, data: &[u8]) -> Result<TriMesh> {
    let bad = |why: String| Error::import(path, why);
    let mut archive = zip::ZipArchive::new(Cursor::new(data))
        .map_err(|e| bad(format!("not a 3MF package (a ZIP archive): {e}")))?;
    let mut models = Vec::new();
    for i in 0..archive.len() {
        let mut part = archive
            .by_index(i)
            .map_err(|e| bad(format!("unreadable part {i} of the package: {e}")))?;
        let name = part
            .name()
            .map_err(|e| bad(format!("part {i} of the package has a bad name: {e}")))?
            .into_owned();
        if !name.to_ascii_lowercase().ends_with(".model") {
            continue;
        }
        let mut xml = Vec::new();
        (&mut part)
            .take(MAX_MODEL_BYTES + 1)
            .read_to_end(&mut xml)
            .map_err(|e| bad(format!("cannot inflate {name}: {e}")))?;
        if xml.len() as u64 > MAX_MODEL_BYTES {
            return Err(bad(format!(
                "{name} inflates to more than {} MiB",
                MAX_MODEL_BYTES >> 20
            )));
        }
        let text =
            std::str::from_utf8(&xml).map_err(|e| bad(format!("{name} is not UTF-8: {e}")))?;
        let model: Model = quick_xml::de::from_str(text)
            .map_err(|e| bad(format!("invalid 3MF model {name}: {e}")))?;
        models.push((name, model));
    }
    if models.is_empty() {
        return Err(bad(
            "not a 3MF package: it has no .model part (3D/3dmodel.model)".to_owned(),
        ));
    }
    let mut out = Builder::default();
    for (name, model) in &models {
        out.model(name, model).map_err(bad)?;
    }
    finish(path, out.positions, out.triangles)
}

/// The merged mesh, built item by item.
#[derive(Default)]
struct Builder {
    positions: Vec<Vec3>,
    triangles: Vec<[u32; 3]>,
}

impl Builder {
    /// Adds the build of `model` (the part `name`), or its mesh objects when it has no build.
    fn model(&mut self, name: &str, model: &Model) -> std::result::Result<(), String> {
        let objects: HashMap<usize, &Object> =
            model.resources.object.iter().map(|o| (o.id, o)).collect();
        if model.build.item.is_empty() {
            for object in model.resources.object.iter().filter(|o| o.mesh.is_some()) {
                self.object(name, &objects, object, DAffine3::IDENTITY, 0)?;
            }
            return Ok(());
        }
        for item in &model.build.item {
            let object = objects.get(&item.objectid).ok_or_else(|| {
                format!(
                    "{name}: the build places object {}, which is not defined",
                    item.objectid
                )
            })?;
            self.object(name, &objects, object, transform(item.transform), 0)?;
        }
        Ok(())
    }

    /// Adds `object` placed by `place`: its mesh, then its components placed in turn.
    fn object(
        &mut self,
        name: &str,
        objects: &HashMap<usize, &Object>,
        object: &Object,
        place: DAffine3,
        depth: usize,
    ) -> std::result::Result<(), String> {
        if depth > MAX_DEPTH {
            return Err(format!(
                "{name}: object {} nests components more than {MAX_DEPTH} deep (a cycle?)",
                object.id
            ));
        }
        if let Some(mesh) = &object.mesh {
            let count = mesh.vertices.vertex.len();
            if self.triangles.len() + mesh.triangles.triangle.len() > MAX_TRIANGLES {
                return Err(format!(
                    "{name}: the build expands to more than {MAX_TRIANGLES} triangles"
                ));
            }
            // Every index of the merged mesh must fit a u32.
            let base = u32::try_from(self.positions.len() + count)
                .map(|_| self.positions.len() as u32)
                .map_err(|_| format!("{name}: too many vertices"))?;
            self.positions.extend(
                mesh.vertices
                    .vertex
                    .iter()
                    .map(|v| place.transform_point3(DVec3::new(v.x, v.y, v.z)).as_vec3()),
            );
            let mirrored = place.matrix3.determinant() < 0.0;
            for (t, tri) in mesh.triangles.triangle.iter().enumerate() {
                let corners = [tri.v1, tri.v2, tri.v3];
                if let Some(&i) = corners.iter().find(|&&i| i >= count) {
                    return Err(format!(
                        "{name}: triangle {t} of object {} uses vertex {i} of {count}",
                        object.id
                    ));
                }
                let [a, b, c] = corners.map(|i| base + i as u32);
                self.triangles
                    .push(if mirrored { [a, c, b] } else { [a, b, c] });
            }
        }
        if let Some(components) = &object.components {
            for component in &components.component {
                let child = objects.get(&component.objectid).ok_or_else(|| {
                    format!(
                        "{name}: object {} has component {}, which is not defined",
                        object.id, component.objectid
                    )
                })?;
                let place = place * transform(component.transform);
                self.object(name, objects, child, place, depth + 1)?;
            }
        }
        Ok(())
    }
}

/// A 3MF transform (`m00 m01 m02 m10 m11 m12 m20 m21 m22 m30 m31 m32`, row vectors: the
/// point `[x y z 1]` times the 4x3 matrix) as an affine map; none is the identity.
fn transform(m: Option<[f64; 12]>) -> DAffine3 {
    // Row-vector 4x3 rows are glam's column vectors: x' = x m00 + y m10 + z m20 + m30.
    m.map_or(DAffine3::IDENTITY, |m| DAffine3::from_cols_array(&m))
}

#[cfg(test)]
mod tests {
    use std::io::Write;

    use super::*;

    /// A 3MF package with `model` as its `3D/3dmodel.model` part (deflated, as tools write).
    fn package(model: &str) -> Vec<u8> {
        let mut zip = zip::ZipWriter::new(Cursor::new(Vec::new()));
        let options = zip::write::SimpleFileOptions::default();
        zip.start_file("[Content_Types].xml", options).unwrap();
        zip.write_all(b"<?xml version=\"1.0\"?><Types/>").unwrap();
        zip.start_file("3D/3dmodel.model", options).unwrap();
        zip.write_all(model.as_bytes()).unwrap();
        zip.finish().unwrap().into_inner()
    }

    /// A model around `resources` and `build` in the 3MF core namespace.
    fn model(resources: &str, build: &str) -> String {
        format!(
            r#"<?xml version="1.0" encoding="UTF-8"?>
<model unit="millimeter" xmlns="http://schemas.microsoft.com/3dmanufacturing/core/2015/02">
  <metadata name="Title">test</metadata>
  <resources>{resources}</resources>
  <build>{build}</build>
</model>"#
        )
    }

    /// Object `id`: one triangle (0,0,0) (1,0,0) (0,1,0).
    fn triangle_object(id: usize) -> String {
        format!(
            r#"<object id="{id}" type="model"><mesh>
  <vertices><vertex x="0" y="0" z="0"/><vertex x="1" y="0" z="0"/><vertex x="0" y="1" z="0"/></vertices>
  <triangles><triangle v1="0" v2="1" v3="2"/></triangles>
</mesh></object>"#
        )
    }

    fn read(model: &str) -> Result<TriMesh> {
        parse(Path::new("part.3mf"), &package(model))
    }

    /// The normal of triangle `t` (unnormalised).
    fn normal(mesh: &TriMesh, t: usize) -> Vec3 {
        let [a, b, c] = mesh.triangles[t].map(|i| mesh.positions[i as usize]);
        (b - a).cross(c - a)
    }

    #[test]
    fn build_items_are_placed_by_their_transforms() {
        let mesh = read(&model(
            &triangle_object(1),
            r#"<item objectid="1"/><item objectid="1" transform="2 0 0 0 2 0 0 0 2 10 20 30"/>"#,
        ))
        .unwrap();
        assert_eq!(mesh.triangles.len(), 2);
        assert_eq!(
            mesh.positions[3..],
            [
                Vec3::new(10.0, 20.0, 30.0),
                Vec3::new(12.0, 20.0, 30.0),
                Vec3::new(10.0, 22.0, 30.0)
            ]
        );
    }

    #[test]
    fn components_nest_and_a_mirror_keeps_normals_outward() {
        // Object 2 holds object 1 twice: as it is, and mirrored in x and moved by 5 in x;
        // the build places object 2 moved by 100 in z.
        let resources = format!(
            r#"{}<object id="2" type="model"><components>
  <component objectid="1"/>
  <component objectid="1" transform="-1 0 0 0 1 0 0 0 1 5 0 0"/>
</components></object>"#,
            triangle_object(1)
        );
        let mesh = read(&model(
            &resources,
            r#"<item objectid="2" transform="1 0 0 0 1 0 0 0 1 0 0 100"/>"#,
        ))
        .unwrap();
        assert_eq!(mesh.triangles.len(), 2);
        assert_eq!(mesh.positions[0], Vec3::new(0.0, 0.0, 100.0));
        assert_eq!(mesh.positions[4], Vec3::new(4.0, 0.0, 100.0));
        assert!(normal(&mesh, 0).z > 0.0);
        assert!(normal(&mesh, 1).z > 0.0, "the mirrored copy keeps +z");
    }

    #[test]
    fn a_model_without_build_gives_its_meshes() {
        let mesh = read(&model(&triangle_object(7), "")).unwrap();
        assert_eq!(mesh.triangles, vec![[0, 1, 2]]);
    }

    #[test]
    fn bad_packages_are_errors_naming_the_problem() {
        let cycle = r#"<object id="1" type="model"><components><component objectid="1"/></components></object>"#;
        let out_of_range = r#"<object id="1" type="model"><mesh>
  <vertices><vertex x="0" y="0" z="0"/></vertices>
  <triangles><triangle v1="0" v2="0" v3="4"/></triangles></mesh></object>"#;
        let cases: Vec<(Vec<u8>, &str)> = vec![
            (b"not a zip".to_vec(), "ZIP"),
            (
                package(&model(&triangle_object(1), r#"<item objectid="9"/>"#)),
                "object 9",
            ),
            (package(&model(cycle, r#"<item objectid="1"/>"#)), "deep"),
            (
                package(&model(out_of_range, r#"<item objectid="1"/>"#)),
                "vertex 4 of 1",
            ),
            (
                package("<model><resources>"),
                "invalid 3MF model 3D/3dmodel.model",
            ),
            (
                package(&model(
                    r#"<object id="1" type="model"><mesh><vertices/><triangles/></mesh></object>"#,
                    "",
                )),
                "no triangles",
            ),
            (
                package(&model(
                    &triangle_object(1).replace(r#"x="1""#, r#"x="nan""#),
                    r#"<item objectid="1"/>"#,
                )),
                "non-finite",
            ),
        ];
        for (bytes, expected) in cases {
            let err = parse(Path::new("part.3mf"), &bytes)
                .unwrap_err()
                .to_string();
            assert!(err.contains("part.3mf"), "{err}");
            assert!(err.contains(expected), "expected {expected:?} in {err}");
        }
        let mut zip = zip::ZipWriter::new(Cursor::new(Vec::new()));
        zip.start_file("readme.txt", zip::write::SimpleFileOptions::default())
            .unwrap();
        let bytes = zip.finish().unwrap().into_inner();
        let err = parse(Path::new("part.3mf"), &bytes)
            .unwrap_err()
            .to_string();
        assert!(err.contains("no .model part"), "{err}");
    }
}
