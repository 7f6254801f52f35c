//! The mesh TSDF's sign against ShapeNet's own solid voxelisations: the 40 benches of
//! `shapenet-bench-obj` (triangle soups) and their 128^3 solid binvox files, compared by
//! occupancy IoU at 64^3 in the binvox's canonical frame.

use cns_edit_engine::geometry::{import, pipeline, tsdf, tsdf::TsdfParams};
use cns_edit_tests::shared_data;

#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn mesh_sign_agrees_with_binvox_solids() {
    let Some(data) = shared_data("mesh_sign_agrees_with_binvox_solids") else {
        return;
    };
    let mut objs: Vec<_> = std::fs::read_dir(data.join("shapenet-bench-obj"))
        .expect("obj dir")
        .map(|e| e.expect("entry").path())
        .collect();
    objs.sort();
    let params = TsdfParams::with_resolution(64);
    let mut ious = Vec::new();
    let mut lines = Vec::new();
    for obj in &objs {
        let id = obj.file_stem().and_then(|s| s.to_str()).expect("id");
        let binvox = data.join("shapenet-bench").join(format!("{id}.binvox"));
        let solid = import::load_shape(&binvox).expect("binvox loads");
        let mesh = import::load_shape(obj).expect("obj loads");
        let frame = match &solid {
            import::LoadedShape::Voxels(g) => tsdf::voxel_frame(g).expect("non-empty"),
            import::LoadedShape::Mesh(_) => panic!("binvox is voxels"),
        };
        let reference = pipeline::shape_tsdf_in_frame(&solid, &frame, &params, &|_, _| {})
            .expect("binvox tsdf");
        let ours =
            pipeline::shape_tsdf_in_frame(&mesh, &frame, &params, &|_, _| {}).expect("mesh tsdf");
        let iou = cns_edit_engine::measure::iou(&ours.volume, &reference.volume);
        lines.push(format!(
            "{id}: IoU {iou:.3}, inside {:.2}% (mesh) vs {:.2}% (binvox)",
            100.0 * ours.volume.inside_fraction(),
            100.0 * reference.volume.inside_fraction()
        ));
        ious.push(iou);
    }
    println!("{}", lines.join("\n"));
    let mean = ious.iter().sum::<f64>() / ious.len() as f64;
    let worst = ious.iter().copied().fold(1.0, f64::min);
    println!(
        "mean IoU {mean:.3}, worst {worst:.3} over {} benches",
        ious.len()
    );
    assert_eq!(ious.len(), 40);
    // Measured 0.645 (worst 0.27) when written; 64^3 vs 128^3 occupancy of the same benches
    // agree only about 0.64 (DESIGN §5), so thin parts dominate the disagreement.
    assert!(mean >= 0.6, "mean IoU {mean}");
}
