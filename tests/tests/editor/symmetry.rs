//! Symmetric mode in the editor (egui_kittest, the shipped model with few steps): the demo
//! bench opens with Symmetric on about x (its mirror IoU is measured on load); a delete of one
//! end, a copy of one leg sideways and a drag of one seat corner act on both sides, and the
//! result's mirror IoU stays within 0.01 of the input's after each; the toggle turns it off and a one-sided delete then breaks the
//! symmetry (so the check can fail). Skipped without a wgpu adapter or the model (listed by
//! `scripts/test.sh`), failing instead when `CNS_REQUIRE_GPU` / `CNS_REQUIRE_MODEL` is set.

use cns_edit_app::tools::{RegionOp, Tool};
use cns_edit_engine::geometry::Volume;
use cns_edit_engine::measure::edit_quality::mirror_iou_about;
use cns_edit_engine::measure::occupied;
use cns_edit_engine::ops::symmetry::MirrorAxis;
use cns_edit_tests::editor::{fast_config, harness, has_gpu, history_labels, model, wait_idle};
use glam::Vec3;

/// Occupied cells of `v` inside the box.
fn solid_in(v: &Volume, min: Vec3, max: Vec3) -> usize {
    (0..v.data.len())
        .filter(|&i| {
            let p = v.center_of_index(i);
            occupied(v.data[i]) && p.cmpge(min).all() && p.cmple(max).all()
        })
        .count()
}

#[test]
fn symmetric_edits_act_on_both_sides_and_keep_the_mirror() {
    let test = "symmetric_edits_act_on_both_sides_and_keep_the_mirror";
    if !has_gpu(test) {
        return;
    }
    let Some(model) = model(test, fast_config()) else {
        return;
    };
    let mut harness = harness(Some(model));
    wait_idle(&mut harness);
    let (axis, iou) = harness.state().mirror_plane().expect("measured on load");
    assert_eq!(axis, MirrorAxis::X);
    assert!(iou >= 0.9, "the demo bench's mirror IoU {iou}");
    assert_eq!(
        harness.state().symmetry(),
        Some(MirrorAxis::X),
        "on by default"
    );
    let before = harness.state().document().current().volume.clone();
    let before_iou = mirror_iou_about(&before, MirrorAxis::X);

    // Delete the left end: the right end goes too.
    let (left_min, left_max) = (Vec3::new(-1.0, -0.6, -0.4), Vec3::new(-0.6, 0.6, 0.4));
    let (right_min, right_max) = (Vec3::new(0.6, -0.6, -0.4), Vec3::new(1.0, 0.6, 0.4));
    let tools = harness.state_mut().tools_mut();
    tools.tool = Tool::Brush;
    tools.op = RegionOp::Delete;
    tools.mask.fill_box(left_min, left_max);
    harness.state_mut().apply();
    wait_idle(&mut harness);
    let after = harness.state().document().current().volume.clone();
    let (l0, r0) = (
        solid_in(&before, left_min, left_max),
        solid_in(&before, right_min, right_max),
    );
    let (l1, r1) = (
        solid_in(&after, left_min, left_max),
        solid_in(&after, right_min, right_max),
    );
    assert!(
        l0 > 100 && r0 > 100,
        "both ends are solid before: {l0}, {r0}"
    );
    assert!(
        l1 * 10 < l0 && r1 * 10 < r0,
        "both ends deleted: {l0} -> {l1}, {r0} -> {r1}"
    );
    let after_iou = mirror_iou_about(&after, MirrorAxis::X);
    assert!(
        (after_iou - before_iou).abs() <= 0.01,
        "mirror IoU {before_iou:.4} -> {after_iou:.4}"
    );

    // A copy of a front leg sideways and a drag of a seat corner upwards: each mirrored, the
    // result as symmetric as the input.
    let tools = harness.state_mut().tools_mut();
    tools.mask.clear();
    tools
        .mask
        .fill_box(Vec3::new(-0.6, -0.55, -0.4), Vec3::new(-0.35, -0.08, -0.1));
    tools.op = RegionOp::Copy;
    tools.displacement = Vec3::new(0.15, 0.0, 0.0);
    harness.state_mut().apply();
    wait_idle(&mut harness);
    let copied = harness.state().document().current().volume.clone();
    let copied_iou = mirror_iou_about(&copied, MirrorAxis::X);
    assert!(
        (copied_iou - before_iou).abs() <= 0.01,
        "copy: mirror IoU {before_iou:.4} -> {copied_iou:.4}"
    );
    let tools = harness.state_mut().tools_mut();
    tools.mask.clear();
    tools.tool = Tool::Drag;
    tools.drag = Some(cns_edit_app::tools::DragPoints {
        handle: Vec3::new(-0.5, 0.05, 0.28),
        target: Vec3::new(-0.5, 0.25, 0.28),
    });
    harness.state_mut().apply();
    wait_idle(&mut harness);
    let dragged = harness.state().document().current().volume.clone();
    let dragged_iou = mirror_iou_about(&dragged, MirrorAxis::X);
    assert!(
        (dragged_iou - before_iou).abs() <= 0.01,
        "drag: mirror IoU {before_iou:.4} -> {dragged_iou:.4}"
    );
    assert_eq!(
        history_labels(&harness).len(),
        4,
        "{:?}",
        history_labels(&harness)
    );

    // Symmetric off: a one-sided delete of a back leg breaks the mirror.
    harness.state_mut().set_symmetry(None);
    let tools = harness.state_mut().tools_mut();
    tools.tool = Tool::Brush;
    tools.op = RegionOp::Delete;
    tools.mask.clear();
    tools
        .mask
        .fill_box(Vec3::new(-0.6, -0.6, 0.0), Vec3::new(-0.2, 0.0, 0.4));
    harness.state_mut().apply();
    wait_idle(&mut harness);
    let one_sided = harness.state().document().current().volume.clone();
    let one_sided_iou = mirror_iou_about(&one_sided, MirrorAxis::X);
    eprintln!(
        "mirror IoU {before_iou:.4} -> symmetric delete {after_iou:.4}, copy {copied_iou:.4}, \
         drag {dragged_iou:.4} -> one-sided delete {one_sided_iou:.4}; left end {l0} -> {l1} \
         cells, right end {r0} -> {r1}"
    );
    assert!(
        one_sided_iou < dragged_iou - 0.01,
        "a one-sided edit lowers the mirror IoU: {dragged_iou:.4} -> {one_sided_iou:.4}"
    );
}
