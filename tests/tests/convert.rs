//! End-to-end: `cns-edit convert` over the real meshes of `../shared/data/meshes` and a few
//! ShapeNet benches, checking the output against the input and with the glTF validator.

use cns_edit_engine::geometry::{TriMesh, bvh::MeshBvh, import, pipeline, tsdf::TsdfParams};
use cns_edit_tests::{shared_data, validate_gltf};
use std::path::Path;

const RES: usize = 64;

/// Fraction of `output`'s vertices within `tolerance` of `input`'s surface, and the worst
/// distance.
fn near_fraction(output: &TriMesh, input: &TriMesh, tolerance: f32) -> (f64, f32) {
    let bvh = MeshBvh::new(input);
    let mut near = 0usize;
    let mut worst = 0.0f32;
    for &p in &output.positions {
        let d = bvh
            .closest_point(p, f32::INFINITY)
            .map_or(f32::INFINITY, |h| h.distance);
        worst = worst.max(d);
        near += usize::from(d <= tolerance);
    }
    (near as f64 / output.positions.len().max(1) as f64, worst)
}

fn convert(input: &Path, output: &Path) -> anyhow::Result<()> {
    cns_edit_app::cli::run_args([
        "cns-edit".as_ref(),
        "convert".as_ref(),
        input.as_os_str(),
        output.as_os_str(),
        "--res".as_ref(),
        RES.to_string().as_ref(),
    ])
}

#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn every_shared_mesh_converts_or_fails_clearly() {
    let Some(data) = shared_data("every_shared_mesh_converts_or_fails_clearly") else {
        return;
    };
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut files: Vec<_> = std::fs::read_dir(data.join("meshes"))
        .expect("meshes dir")
        .map(|e| e.expect("dir entry").path())
        .collect();
    files.sort();
    assert!(!files.is_empty());
    let mut report = Vec::new();
    for path in &files {
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("?");
        let out = tmp.path().join(format!("{name}.glb"));
        match convert(path, &out) {
            Ok(()) => {
                // The output must be closed and lie within one voxel of the input surface.
                let import::LoadedShape::Mesh(input) = import::load_shape(path).expect("loads")
                else {
                    panic!("{name} is not a mesh");
                };
                let shape = import::LoadedShape::Mesh(input.clone());
                let tsdf =
                    pipeline::shape_tsdf(&shape, &TsdfParams::with_resolution(RES), &|_, _| {})
                        .expect("tsdf");
                let surface = pipeline::surface_in_input_frame(&tsdf);
                let voxel = 2.0 / RES as f32 / tsdf.frame.scale;
                let (frac, worst) = near_fraction(&surface, &input, voxel);
                let watertight = surface.stats().watertight;
                report.push(format!(
                    "{name}: converted, {} triangles, watertight {watertight}, {:.1}% of vertices within 1 voxel (worst {:.2} voxels)",
                    surface.triangles.len(),
                    100.0 * frac,
                    worst / voxel
                ));
                assert!(watertight, "{name}: output not watertight");
                assert!(
                    frac >= 0.99,
                    "{name}: only {frac} of the output within a voxel"
                );
                if let Some((ok, text)) = validate_gltf(&out) {
                    assert!(ok, "{name}: validator: {text}");
                }
            }
            Err(e) => {
                let msg = format!("{e:#}");
                report.push(format!("{name}: error: {msg}"));
                assert!(
                    msg.contains(name),
                    "{name}: error does not name the file: {msg}"
                );
            }
        }
    }
    println!("{}", report.join("\n"));
}

#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn bench_binvox_converts_to_a_closed_bench() {
    let Some(data) = shared_data("bench_binvox_converts_to_a_closed_bench") else {
        return;
    };
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut files: Vec<_> = std::fs::read_dir(data.join("shapenet-bench"))
        .expect("bench dir")
        .map(|e| e.expect("dir entry").path())
        .collect();
    files.sort();
    for path in files.iter().take(3) {
        let out = tmp.path().join("bench.glb");
        let _ = std::fs::remove_file(&out);
        convert(path, &out).expect("bench converts");
        let shape = import::load_shape(path).expect("loads");
        let tsdf = pipeline::shape_tsdf(&shape, &TsdfParams::with_resolution(RES), &|_, _| {})
            .expect("tsdf");
        let surface = pipeline::surface(&tsdf.volume);
        assert!(surface.stats().watertight);
        // Canonical frame: fits [-0.9, 0.9]^3, and a bench is wider (x) than tall (y).
        let (lo, hi) = surface.bounds().expect("non-empty");
        let ext = hi - lo;
        assert!(
            ext.max_element() > 1.6 && ext.max_element() < 1.9,
            "extent {ext}"
        );
        assert!(ext.x > ext.y, "bench should be wider than tall: {ext}");
        if let Some((ok, text)) = validate_gltf(&out) {
            assert!(ok, "validator: {text}");
        }
    }
}

#[test]
fn existing_output_is_not_overwritten() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let input = tmp.path().join("in.obj");
    std::fs::write(
        &input,
        "v -0.5 -0.5 -0.5\nv 0.5 -0.5 -0.5\nv 0 0.5 -0.5\nv 0 0 0.5\nf 1 3 2\nf 1 2 4\nf 2 3 4\nf 3 1 4\n",
    )
    .expect("write");
    let out = tmp.path().join("out.stl");
    std::fs::write(&out, b"precious").expect("write");
    let err = convert(&input, &out).expect_err("must refuse");
    assert!(format!("{err:#}").contains("exists"));
    assert_eq!(std::fs::read(&out).expect("read"), b"precious");
}

/// Shapes f32 cannot work with say so and what to do (they said "the surface is empty" and
/// "non-finite vertex coordinates"); `info` counts no degenerate face in a valid tetrahedron
/// at 1e38.
#[test]
fn shapes_beyond_f32_are_refused_with_what_to_do() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let tetra = |s: &str| {
        format!(
            "v -{s} -{s} -{s}\nv {s} -{s} -{s}\nv 0 {s} -{s}\nv 0 0 {s}\nf 1 3 2\nf 1 2 4\nf 2 3 4\nf 3 1 4\n"
        )
    };
    for (scale, expected) in [("3e38", "scale it down"), ("1e-44", "scale it up")] {
        let input = tmp.path().join(format!("t{scale}.obj"));
        std::fs::write(&input, tetra(scale)).expect("write");
        let out = tmp.path().join(format!("t{scale}.stl"));
        let msg = format!("{:#}", convert(&input, &out).expect_err(scale));
        assert!(msg.contains(expected), "{scale}: {msg}");
        assert!(!out.exists());
    }
    let input = tmp.path().join("t1e38.obj");
    std::fs::write(&input, tetra("1e38")).expect("write");
    let mesh = cns_edit_engine::geometry::import::load_mesh(&input).expect("loads");
    assert_eq!(mesh.stats().degenerate_faces, 0);
}

#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn higher_resolutions_convert_to_closed_surfaces() {
    let Some(data) = shared_data("higher_resolutions_convert_to_closed_surfaces") else {
        return;
    };
    let path = data.join("meshes/sphere.ply");
    let import::LoadedShape::Mesh(input) = import::load_shape(&path).expect("loads") else {
        panic!("sphere.ply is a mesh");
    };
    let shape = import::LoadedShape::Mesh(input.clone());
    for res in [128, 256] {
        let tsdf = pipeline::shape_tsdf(&shape, &TsdfParams::with_resolution(res), &|_, _| {})
            .expect("tsdf");
        let surface = pipeline::surface_in_input_frame(&tsdf);
        assert!(surface.stats().watertight, "{res}^3 surface not watertight");
        let voxel = 2.0 / res as f32 / tsdf.frame.scale;
        let (frac, _) = near_fraction(&surface, &input, voxel);
        assert!(frac >= 0.99, "{res}^3: only {frac} within a voxel");
    }
}
