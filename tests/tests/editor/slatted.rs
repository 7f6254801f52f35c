//! The three journeys on a slatted park bench of the validation split (`19d52509`, from
//! `../shared/data/shapenet-bench`: thin slats, 46 pieces at 128^3), through the editor's
//! real UI as in `journeys.rs`, with the model at few steps (the mechanics and the
//! composite's guarantees, not the model's quality):
//!
//! - opening the file shows the file's own exact TSDF at 128^3, bit for bit (not the
//!   model's reconstruction);
//! - (a) paint the seat's front with the brush, Delete, Apply: the painted region empties,
//!   every cell outside the composite's zone is the input's bit for bit, and the result has
//!   no more pieces than the geometric proposal;
//! - (b) drag a point of the seat's front edge up, Apply: no more pieces than the input and
//!   the surface reaches the target within one cell; outside the zone, the input exactly;
//! - (c) Save As GLB: the Khronos validator accepts it.
//!
//! Without the shared data, the model or a wgpu adapter each test is skipped (listed
//! by `scripts/test.sh`), or fails when `CNS_REQUIRE_DATA`, `CNS_REQUIRE_MODEL` or `CNS_REQUIRE_GPU` is set.

use std::path::PathBuf;

use cns_edit_app::editor::EditorApp;
use cns_edit_app::files;
use cns_edit_engine::edit::composite::{CompositeSettings, zone_weight};
use cns_edit_engine::geometry::Volume;
use cns_edit_engine::geometry::bvh::MeshBvh;
use cns_edit_engine::geometry::components::count_components;
use cns_edit_engine::geometry::tsdf::TsdfParams;
use cns_edit_engine::ops::{Operation, geometry};
use cns_edit_tests::editor::{
    drag, fast_config, harness, has_gpu, history_labels, model, notification_texts, screen,
    wait_idle,
};
use cns_edit_tests::{shared_data, validate_gltf};
use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;
use glam::Vec3;

/// The slatted validation bench.
const BENCH: &str = "19d52509d16a9c2c81faebbdea6bd9be";

/// A point on the front edge of its seat (the suite's drag handle of this bench).
const SEAT_FRONT: Vec3 = Vec3::new(-0.047, -0.016, -0.297);

/// The bench's file, or `None` when a test must be skipped (printed).
fn bench_file(test: &str) -> Option<PathBuf> {
    let path = shared_data(test)?
        .join("shapenet-bench")
        .join(format!("{BENCH}.binvox"));
    assert!(path.is_file(), "{test}: {} is missing", path.display());
    Some(path)
}

/// The editor with the model, the slatted bench opened; checks the document is the file's
/// exact TSDF. `None` when skipped.
fn open_bench(test: &str) -> Option<(Harness<'static, EditorApp>, PathBuf)> {
    let path = bench_file(test)?;
    let model = model(test, fast_config())?;
    if !has_gpu(test) {
        return None;
    }
    let params = model.representation().tsdf_params(128);
    let mut harness = harness(Some(model));
    wait_idle(&mut harness);
    let ctx = harness.ctx.clone();
    harness.state_mut().open_path(&path, &ctx);
    wait_idle(&mut harness);
    assert_eq!(
        history_labels(&harness),
        [format!("Open {BENCH}.binvox")],
        "{:?}",
        notification_texts(&harness)
    );
    assert!(harness.state().can_edit(), "the bench was encoded");
    let exact = files::load_tsdf(&path, &params, &|_, _| {}).expect("reads the bench");
    let shown = &harness.state().document().current().volume;
    assert_eq!(
        **shown, exact.volume,
        "the document is the file's TSDF at 128^3, unchanged by the model"
    );
    // The bench is mirror-symmetric, so Symmetric mode came on; these tests check the
    // composite's guarantees for the one operation the user gave (Symmetric mode's mirrored
    // edits are `symmetry.rs`'s).
    assert!(
        harness.state().symmetry().is_some(),
        "{:?}",
        harness.state().mirror_plane()
    );
    harness.state_mut().set_symmetry(None);
    Some((harness, path))
}

/// A screen point near world point `p` where the pointer is over the surface (a slatted
/// seat has gaps): the nearest hit of a search in 3-pixel steps out to 30 pixels.
fn surface_near(harness: &mut Harness<'static, EditorApp>, p: Vec3) -> eframe::egui::Pos2 {
    let centre = screen(harness, p);
    for ring in 0..=10 {
        let r = 3.0 * ring as f32;
        let tries = (8 * ring).max(1);
        for k in 0..tries {
            let a = std::f32::consts::TAU * k as f32 / tries as f32;
            let at = centre + eframe::egui::vec2(r * a.cos(), r * a.sin());
            harness.hover_at(at);
            harness.step();
            if harness.state().hover().is_some() {
                return at;
            }
        }
    }
    panic!("no surface within 30 pixels of {p} on the screen");
}

/// Clicks Apply and waits for the edit; returns the document's volume before and after.
fn apply(harness: &mut Harness<'static, EditorApp>, label: &str) -> (Volume, Volume) {
    let before = Volume::clone(&harness.state().document().current().volume);
    harness.get_by_label("Apply").click();
    harness.step();
    assert!(harness.state().is_busy(), "Apply started a job");
    wait_idle(harness);
    let labels = history_labels(harness);
    assert_eq!(
        labels.last().map(String::as_str),
        Some(label),
        "{labels:?}: {:?}",
        notification_texts(harness)
    );
    let after = Volume::clone(&harness.state().document().current().volume);
    (before, after)
}

/// Asserts that `after` is `before` bit for bit wherever the composite's zone of `op`
/// (with the default seam band) has weight 0; returns the cells that differ inside it.
fn assert_exact_outside_zone(before: &Volume, after: &Volume, op: &Operation) -> usize {
    let truncation = TsdfParams::with_resolution(before.n).truncation;
    let proposal =
        geometry::proposal(before, std::slice::from_ref(op), truncation).expect("the proposal");
    let seam = CompositeSettings::default().seam_band;
    let weight = zone_weight(before, &proposal, std::slice::from_ref(op), seam);
    let mut inside = 0;
    for (c, w) in weight.iter().enumerate() {
        if *w == 0.0 {
            assert_eq!(
                before.data[c].to_bits(),
                after.data[c].to_bits(),
                "cell {c} outside the zone changed"
            );
        } else if before.data[c] != after.data[c] {
            inside += 1;
        }
    }
    let (pieces, proposed) = (
        count_components(after, 0.0),
        count_components(&proposal, 0.0),
    );
    assert!(
        pieces <= proposed,
        "the result has {pieces} pieces, the proposal {proposed}"
    );
    inside
}

#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn slatted_bench_paint_delete_apply() {
    let test = "slatted_bench_paint_delete_apply";
    let Some((mut harness, _)) = open_bench(test) else {
        return;
    };
    harness.get_by_label("Brush").click();
    harness.step();
    harness.state_mut().tools_mut().brush_radius = 0.12;
    let from = screen(&harness, SEAT_FRONT - Vec3::X * 0.25);
    let to = screen(&harness, SEAT_FRONT + Vec3::X * 0.25);
    drag(&mut harness, from, to, 12);
    let region = harness.state().tools().mask.to_region();
    harness.get_by_label("Delete").click();
    harness.step();
    let (_, op) = harness.state().tools().operation().expect("a delete");
    let (before, after) = apply(&mut harness, "Delete");
    let solid_in_region = |v: &Volume| {
        let sdf = geometry::RegionSdf::new(&region);
        (0..v.data.len())
            .filter(|&c| {
                let n = v.n;
                v.data[c] < 0.0 && sdf.at(v.cell_center(c / (n * n), (c / n) % n, c % n)) < 0.0
            })
            .count()
    };
    let (was, left) = (solid_in_region(&before), solid_in_region(&after));
    let changed = assert_exact_outside_zone(&before, &after, &op);
    println!("{test}: solid cells in the painted region {was} -> {left}; {changed} cells changed");
    assert!(was > 20, "the stroke painted the seat: {was} solid cells");
    assert!(left * 10 <= was, "the region emptied: {was} -> {left}");
}

#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn slatted_bench_drag_apply_and_save_glb() {
    let test = "slatted_bench_drag_apply_and_save_glb";
    let Some((mut harness, _)) = open_bench(test) else {
        return;
    };
    harness.get_by_label("Drag").click();
    harness.step();
    let from = surface_near(&mut harness, SEAT_FRONT);
    drag(&mut harness, from, from - eframe::egui::vec2(0.0, 40.0), 8);
    let d = harness.state().tools().drag.expect("a handle was placed");
    let (_, op) = harness.state().tools().operation().expect("a drag");
    let (before, after) = apply(&mut harness, "Drag");
    assert_exact_outside_zone(&before, &after, &op);
    let (pieces, input) = (
        count_components(&after, 0.0),
        count_components(&before, 0.0),
    );
    let mesh = harness.state().document().current().mesh.clone();
    let reach = MeshBvh::new(&mesh)
        .closest_point(d.target, 10.0)
        .map_or(f32::INFINITY, |h| h.distance);
    println!(
        "{test}: handle {} target {}: {input} -> {pieces} pieces, the surface {reach:.4} from the target",
        d.handle, d.target
    );
    assert!(
        pieces <= input,
        "the drag tore the bench: {input} -> {pieces}"
    );
    assert!(
        reach <= after.voxel_size(),
        "the target is {reach} from the surface (a cell is {})",
        after.voxel_size()
    );
    // (c) the edited bench saved as GLB validates.
    let dir = tempfile::tempdir().expect("temp dir");
    let glb = dir.path().join("slatted.glb");
    harness
        .state_mut()
        .save_as(&glb, false)
        .expect("saves the GLB");
    if let Some((ok, report)) = validate_gltf(&glb) {
        assert!(ok, "glTF validator: {report}");
    }
}
