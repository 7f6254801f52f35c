//! Writes the procedural demo shapes (no dataset involved) as OBJ files, the inputs of the
//! shipped default latents: `cargo run -p cns-edit-engine --example demo_shapes -- OUT_DIR`,
//! then `cns-edit encode OUT_DIR/NAME.obj --out assets/models/bench/latents/NAME.cnslatent`
//! (and `demo_chair.obj` with `--model assets/models/chair` into that model's `latents/`).

use std::path::PathBuf;

use cns_edit_engine::geometry::{TriMesh, export, primitives};
use glam::Vec3;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = PathBuf::from(
        std::env::args()
            .nth(1)
            .ok_or("usage: demo_shapes OUT_DIR")?,
    );
    std::fs::create_dir_all(&out)?;
    let long_bench = {
        // A longer, lower bench: a seat slab on four legs.
        let mut parts = vec![primitives::cuboid(
            Vec3::new(-0.85, 0.0, -0.3),
            Vec3::new(0.85, 0.12, 0.3),
        )];
        for x in [-0.75, 0.65] {
            for z in [-0.25, 0.15] {
                parts.push(primitives::cuboid(
                    Vec3::new(x, -0.5, z),
                    Vec3::new(x + 0.1, 0.0, z + 0.1),
                ));
            }
        }
        merge(&parts)
    };
    for (name, mesh) in [
        ("demo_bench", primitives::demo_bench()),
        ("long_bench", long_bench),
        ("demo_chair", primitives::demo_chair()),
    ] {
        let path = out.join(format!("{name}.obj"));
        export::save_mesh(&mesh, &path, true)?;
        println!("{}", path.display());
    }
    Ok(())
}

fn merge(parts: &[TriMesh]) -> TriMesh {
    let mut positions = Vec::new();
    let mut triangles = Vec::new();
    for p in parts {
        let base = positions.len() as u32;
        positions.extend_from_slice(&p.positions);
        triangles.extend(p.triangles.iter().map(|t| t.map(|i| i + base)));
    }
    TriMesh::new(positions, triangles)
}
