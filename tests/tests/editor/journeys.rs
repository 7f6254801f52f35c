//! The editor driven through its real UI (egui_kittest with the wgpu renderer, on the CPU
//! adapter lavapipe where there is one): the three journeys of issue 6 and the UI around them.
//!
//! - (a) paint a region on the bench seat with the brush, choose Delete, click Apply, wait for
//!   Done: a "Delete" history entry, preview meshes shown while it ran, the UI code of every
//!   frame under 50 ms at the median (the slowest is printed: on 2 shared cores the OS can
//!   starve the UI thread), Ctrl+Z / Ctrl+Shift+Z walk the history, the session saved and
//!   reopened has both entries (latents included), the edited latent saved as `.cnslatent`
//!   and reopened decodes to the same shape (occupancy IoU > 0.95). With the
//!   default edit settings: the occupancy of the region falls.
//! - (b) press on a surface point with the drag tool, drag the pointer up, Apply: a "Drag"
//!   entry; with the default settings the surface gets closer to the target.
//! - (c) Save As GLB to a temp path (dialog bypassed) and the Khronos validator accepts it.
//! - The copy arrow's tip drags the displacement (in the camera plane, with the Orbit tool
//!   too, without moving the camera); a press away from it still orbits. Likewise the resize
//!   handle drags the factor along the axis (clamped to the panel's range) and the rotate
//!   ring's handle the angle (Shift: 5° steps); the panel's slider shows the new value, the
//!   status bar explains the gizmo, and the history is untouched.
//! - Closing the window with unsaved changes is cancelled and asks first ("Keep editing"
//!   keeps the document, "Quit without saving" closes); a clean document closes at once.
//! - Esc cancels a running edit and a failing edit (a copy out of the grid) shows an error
//!   notification; the document survives both.
//!
//! The mechanics journeys run the shipped model with few steps (8 optimisation steps, 2 z
//! refinements, 4 decode steps), the quality journeys with the defaults (measured: the seat
//! stroke's occupancy 716 -> 0, the drag target's surface distance 0.175 -> 0.125). They
//! need the model in `assets/models/bench` (or `CNS_EDIT_MODEL`); without
//! it they are skipped (listed by `scripts/test.sh`), or fail when `CNS_REQUIRE_MODEL` is set.
//! Without a wgpu adapter every test is skipped the same way, or fails when `CNS_REQUIRE_GPU`
//! is set. `UPDATE_SNAPSHOTS=1` refreshes `tests/snapshots/editor_painted_region.png` and
//! copies it to `docs/editor_painted_region.png`.

use std::path::Path;
use std::time::{Duration, Instant};

use cns_edit_app::editor::EditorApp;
use cns_edit_app::engine_link::LoadedModel;
use cns_edit_app::tools::{self, Gizmo, Tool};
use cns_edit_engine::edit::EditConfig;
use cns_edit_engine::geometry::{Volume, bvh::MeshBvh};
use cns_edit_engine::ops::Operation;
use cns_edit_tests::editor::{
    DroppedPath, JOB_TIMEOUT, drag, fast_config, harness, has_gpu, history_labels, median, model,
    notification_texts, screen, wait_idle,
};
use eframe::egui;
use egui_kittest::kittest::{NodeT, Queryable};
use egui_kittest::{Harness, SnapshotOptions};
use glam::{Quat, Vec3};

/// Paints a stroke along the seat's top (x from -0.3 to 0.3 at z = -0.12) with the brush.
fn paint_seat(harness: &mut Harness<'static, EditorApp>, radius: f32) {
    harness.get_by_label("Brush").click();
    harness.step();
    harness.state_mut().tools_mut().brush_radius = radius;
    let from = screen(harness, Vec3::new(-0.3, 0.03, -0.12));
    let to = screen(harness, Vec3::new(0.3, 0.03, -0.12));
    drag(harness, from, to, 12);
}

/// Inside cells of `volume` whose centres lie in the painted region.
fn occupancy_in_region(volume: &Volume, harness: &Harness<'static, EditorApp>) -> usize {
    let mask = &harness.state().tools().mask;
    let n = volume.n;
    let mut count = 0;
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                if volume.get(i, j, k) <= 0.0 && mask.contains(volume.cell_center(i, j, k)) {
                    count += 1;
                }
            }
        }
    }
    count
}

#[test]
fn brush_paints_the_seat_and_the_region_is_tinted() {
    if !has_gpu("brush_paints_the_seat") {
        return;
    }
    let mut harness = harness(None);
    // The status bar explains the tool.
    harness.get_by_label("Brush").click();
    harness.step();
    // The status bar is laid out before the tools panel: it shows the tool a frame later.
    harness.step();
    harness.get_by_label(Tool::Brush.help());
    paint_seat(&mut harness, 0.1);
    let mask = &harness.state().tools().mask;
    assert!(mask.count() > 50, "painted {} cells", mask.count());
    // Every painted cell is within the brush radius (plus a cell) of the stroke on the seat.
    let (lo, hi) = mask.bounds().expect("painted");
    assert!(lo.x > -0.45 && hi.x < 0.45, "{lo} {hi}");
    assert!(lo.y > -0.12 && hi.y < 0.18, "{lo} {hi}");
    assert!(lo.z > -0.3 && hi.z < 0.05, "{lo} {hi}");
    // Erasing through the middle removes cells.
    let before = mask.count();
    harness.get_by_label("Erase").click();
    harness.step();
    let mid = screen(&harness, Vec3::new(0.0, 0.03, -0.12));
    drag(&mut harness, mid, mid + egui::vec2(2.0, 0.0), 2);
    assert!(harness.state().tools().mask.count() < before);
    harness.get_by_label("Erase").click();
    harness.step();
    paint_seat(&mut harness, 0.1);
    harness.remove_cursor();
    harness.run_steps(2);
    let snapshots = Path::new(env!("CARGO_MANIFEST_DIR")).join("snapshots");
    let options = SnapshotOptions::new()
        .output_path(&snapshots)
        .threshold(2.0)
        .max_failed_pixels(4000);
    harness.snapshot_options("editor_painted_region", &options);
    if std::env::var_os("UPDATE_SNAPSHOTS").is_some() {
        let docs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs");
        std::fs::create_dir_all(&docs).expect("docs dir");
        std::fs::copy(
            snapshots.join("editor_painted_region.png"),
            docs.join("editor_painted_region.png"),
        )
        .expect("copies the screenshot");
    }
}

#[test]
fn apply_without_a_model_explains_and_keeps_the_document() {
    if !has_gpu("apply_without_a_model") {
        return;
    }
    let mut harness = harness(None);
    paint_seat(&mut harness, 0.1);
    harness.get_by_label("Apply").click();
    harness.run_steps(2);
    let app = harness.state();
    assert_eq!(app.document().history.entries().len(), 1);
    let texts: Vec<&str> = app
        .notifications()
        .items()
        .iter()
        .map(|n| n.text.as_str())
        .collect();
    assert!(texts.iter().any(|t| t.contains("model")), "{texts:?}");
    assert!(!app.document().is_dirty());
}

#[test]
fn drag_tool_places_handle_and_target() {
    if !has_gpu("drag_tool_places_handle_and_target") {
        return;
    }
    let mut harness = harness(None);
    harness.get_by_label("Drag").click();
    harness.step();
    let from = screen(&harness, Vec3::new(0.2, 0.03, -0.1));
    drag(&mut harness, from, from - egui::vec2(0.0, 80.0), 8);
    let d = harness.state().tools().drag.expect("a handle was placed");
    // The handle is on the seat's top, the target above it in the camera plane.
    assert!((d.handle.y - 0.03).abs() < 0.05, "{}", d.handle);
    assert!(
        d.target.y > d.handle.y + 0.1,
        "{} -> {}",
        d.handle,
        d.target
    );
}

#[test]
fn journey_c_save_as_glb_validates() {
    if !has_gpu("journey_c_save_as_glb") {
        return;
    }
    let mut harness = harness(None);
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("bench.glb");
    harness
        .state_mut()
        .save_as(&path, false)
        .expect("saves the GLB");
    harness.step();
    let bytes = std::fs::read(&path).expect("the file exists");
    assert_eq!(&bytes[..4], b"glTF");
    // No silent overwrite.
    assert!(harness.state_mut().save_as(&path, false).is_err());
    if let Some((ok, report)) = cns_edit_tests::validate_gltf(&path) {
        assert!(ok, "glTF validator: {report}");
    }
}

/// Journey (a) up to Done; returns the region's inside cells before and after.
fn journey_a(config: EditConfig, test: &str) -> Option<(usize, usize)> {
    let model = model(test, config)?;
    if !has_gpu(test) {
        return None;
    }
    let mut harness = harness(Some(model));
    wait_idle(&mut harness);
    assert!(harness.state().can_edit(), "the default shape was encoded");
    paint_seat(&mut harness, 0.15);
    let original = harness.state().document().current().clone();
    let before = occupancy_in_region(&original.volume, &harness);
    assert!(
        before > 20,
        "the region covers the seat: {before} inside cells"
    );
    harness.get_by_label("Delete").click();
    harness.step();
    harness.get_by_label("Apply").click();
    harness.step();
    assert!(harness.state().is_busy(), "Apply started a job");
    let mut frames = Vec::new();
    let start = Instant::now();
    // Until the first preview mesh is on the viewport (a screenshot of it for the docs).
    while harness.state().is_busy() && harness.state().previews_shown() == 0 {
        harness.step();
        frames.push(harness.state().ui_milliseconds());
        assert!(start.elapsed() < JOB_TIMEOUT, "no preview in time");
        std::thread::sleep(Duration::from_millis(20));
    }
    if std::env::var_os("UPDATE_SNAPSHOTS").is_some() && harness.state().is_busy() {
        save_docs_screenshot(&mut harness, "editor_delete_preview.png");
    }
    frames.extend(wait_idle(&mut harness));
    let labels = history_labels(&harness);
    assert_eq!(
        labels,
        ["Default bench", "Delete"],
        "{:?}",
        notification_texts(&harness)
    );
    let edited = harness.state().document().current().clone();
    let after = occupancy_in_region(&edited.volume, &harness);
    let slowest = frames.iter().copied().fold(0.0, f32::max);
    println!(
        "{test}: occupancy in the region {before} -> {after}; UI per frame: median {:.1} ms, \
         slowest {slowest:.1} ms over {} frames; {} previews",
        median(&frames),
        frames.len(),
        harness.state().previews_shown()
    );
    assert!(median(&frames) < 50.0, "UI frames: {frames:?}");
    assert!(
        harness.state().previews_shown() >= 1,
        "no preview mesh was shown"
    );
    assert!(harness.state().document().is_dirty());
    let (Some(old), Some(new)) = (&original.shape, &edited.shape) else {
        panic!("both states carry latents");
    };
    assert!(
        old.latent.z != new.latent.z || old.latent.x_t != new.latent.x_t,
        "the edit changed the latent"
    );
    if std::env::var_os("UPDATE_SNAPSHOTS").is_some() {
        save_docs_screenshot(&mut harness, "editor_after_delete.png");
    }
    // Undo and redo through the shortcuts.
    harness.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::Z);
    wait_idle(&mut harness);
    assert_eq!(harness.state().document().history.current_index(), 0);
    assert!(std::sync::Arc::ptr_eq(
        &harness.state().document().current().volume,
        &original.volume
    ));
    harness.key_press_modifiers(
        egui::Modifiers::COMMAND | egui::Modifiers::SHIFT,
        egui::Key::Z,
    );
    wait_idle(&mut harness);
    assert_eq!(harness.state().document().history.current_index(), 1);
    // The session (both entries with their latents) saved and reopened, without the engine.
    let session_dir = tempfile::tempdir().expect("temp dir");
    let session = session_dir.path().join("bench.cnssession");
    harness
        .state_mut()
        .save_as(&session, false)
        .expect("saves the session");
    harness.state_mut().undo();
    wait_idle(&mut harness);
    let ctx = harness.ctx.clone();
    harness.state_mut().open_path(&session, &ctx);
    wait_idle(&mut harness);
    assert_eq!(history_labels(&harness), ["Default bench", "Delete"]);
    let reopened = harness.state().document();
    assert_eq!(reopened.history.current_index(), 1);
    assert_eq!(*reopened.current().volume, *edited.volume);
    assert!(!reopened.is_dirty());
    assert!(
        harness.state().can_edit(),
        "the reopened entries carry their latents"
    );
    // The edited latent saved and reopened decodes to the same shape.
    let dir = tempfile::tempdir().expect("temp dir");
    let latent = dir.path().join("edited.cnslatent");
    harness
        .state_mut()
        .save_as(&latent, false)
        .expect("saves the latent");
    let ctx = harness.ctx.clone();
    harness.state_mut().open_path(&latent, &ctx);
    wait_idle(&mut harness);
    assert_eq!(history_labels(&harness), ["Open edited.cnslatent"]);
    let iou =
        cns_edit_engine::measure::iou(&harness.state().document().current().volume, &edited.volume);
    println!("{test}: reopened latent vs edited shape, occupancy IoU {iou:.4}");
    assert!(iou > 0.95, "{iou}");
    Some((before, after))
}

#[test]
fn journey_a_paint_delete_apply() {
    journey_a(fast_config(), "journey_a_paint_delete_apply");
}

#[test]
fn journey_a_delete_empties_the_region() {
    if let Some((before, after)) = journey_a(EditConfig::default(), "journey_a_delete_quality") {
        assert!(after < before, "occupancy {before} -> {after}");
    }
}

/// Journey (b) up to Done; returns the target's distance to the surface before and after.
fn journey_b(config: EditConfig, test: &str) -> Option<(f32, f32)> {
    let model = model(test, config)?;
    if !has_gpu(test) {
        return None;
    }
    let mut harness = harness(Some(model));
    wait_idle(&mut harness);
    assert!(harness.state().can_edit(), "the default shape was encoded");
    harness.get_by_label("Drag").click();
    harness.step();
    let from = screen(&harness, Vec3::new(0.3, 0.03, -0.1));
    drag(&mut harness, from, from - egui::vec2(0.0, 70.0), 8);
    let d = harness.state().tools().drag.expect("a handle was placed");
    let original = harness.state().document().current().mesh.clone();
    harness.get_by_label("Apply").click();
    harness.step();
    assert!(harness.state().is_busy(), "Apply started a job");
    wait_idle(&mut harness);
    assert_eq!(
        history_labels(&harness),
        ["Default bench", "Drag"],
        "{:?}",
        notification_texts(&harness)
    );
    let edited = harness.state().document().current().mesh.clone();
    let distance = |mesh: &cns_edit_engine::geometry::TriMesh| {
        MeshBvh::new(mesh)
            .closest_point(d.target, 10.0)
            .map_or(f32::INFINITY, |h| h.distance)
    };
    let (before, after) = (distance(&original), distance(&edited));
    println!(
        "{test}: handle {} target {}: surface distance {before:.3} -> {after:.3}",
        d.handle, d.target
    );
    Some((before, after))
}

#[test]
fn journey_b_drag_apply() {
    journey_b(fast_config(), "journey_b_drag_apply");
}

#[test]
fn journey_b_drag_moves_toward_target() {
    if let Some((before, after)) = journey_b(EditConfig::default(), "journey_b_drag_quality") {
        assert!(after < before, "{before} -> {after}");
    }
}

#[test]
fn escape_cancels_and_failures_keep_the_document() {
    let test = "escape_cancels_and_failures_keep_the_document";
    let Some(model) = model(test, EditConfig::default()) else {
        return;
    };
    if !has_gpu(test) {
        return;
    }
    let mut harness = harness(Some(model));
    wait_idle(&mut harness);
    paint_seat(&mut harness, 0.15);
    harness.get_by_label("Apply").click();
    harness.step();
    assert!(harness.state().is_busy());
    harness.key_press(egui::Key::Escape);
    wait_idle(&mut harness);
    assert_eq!(history_labels(&harness), ["Default bench"]);
    let texts = notification_texts(&harness);
    assert!(texts.iter().any(|t| t.contains("cancelled")), "{texts:?}");
    // A copy whose target lies outside the grid fails in the engine.
    harness.state_mut().tools_mut().displacement = Vec3::new(5.0, 0.0, 0.0);
    harness.get_by_label("Copy").click();
    harness.step();
    harness.get_by_label("Apply").click();
    harness.step();
    wait_idle(&mut harness);
    assert_eq!(history_labels(&harness), ["Default bench"]);
    let texts = notification_texts(&harness);
    assert!(texts.iter().any(|t| t.contains("failed")), "{texts:?}");
    assert!(harness.state().can_edit(), "the document is still editable");
    // The operation the panel builds is the copy that failed.
    assert!(matches!(
        harness.state().tools().operation(),
        Ok((_, Operation::Copy { .. }))
    ));
}

/// Renders the whole window and writes it to `docs/<name>`.
fn save_docs_screenshot(harness: &mut Harness<'static, EditorApp>, name: &str) {
    let image = harness.render().expect("renders the window");
    let docs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs");
    std::fs::create_dir_all(&docs).expect("docs dir");
    image.save(docs.join(name)).expect("writes the screenshot");
}

#[test]
fn dropping_a_mesh_file_opens_and_encodes_it() {
    let test = "dropping_a_mesh_file_opens_and_encodes_it";
    let Some(model) = model(test, fast_config()) else {
        return;
    };
    if !has_gpu(test) {
        return;
    }
    let mut harness = harness(Some(model));
    wait_idle(&mut harness);
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("stool.obj");
    // A small stool in its own frame (centimetres, off the origin).
    let mut stool = cns_edit_engine::geometry::primitives::demo_bench();
    stool.transform_points(|p| p * 40.0 + Vec3::new(100.0, 50.0, 0.0));
    cns_edit_engine::geometry::export::save_mesh(&stool, &path, false).expect("writes the OBJ");
    harness
        .input_mut()
        .dropped_files
        .push(std::sync::Arc::new(DroppedPath(path.clone())));
    harness.step();
    assert!(harness.state().is_busy(), "the drop started loading");
    wait_idle(&mut harness);
    assert_eq!(history_labels(&harness), ["Open stool.obj"]);
    let app = harness.state();
    assert!(app.can_edit(), "{:?}", notification_texts(&harness));
    assert_eq!(app.document().source.as_deref(), Some(path.as_path()));
    assert!(!app.document().is_dirty());
    // Saving goes back to the file's frame: the bounds are near the stool's, not [-1, 1].
    let out = dir.path().join("stool_out.stl");
    harness.state_mut().save_as(&out, false).expect("saves");
    let back = cns_edit_engine::geometry::import::load_mesh(&out).expect("reads back");
    let (lo, hi) = back.bounds().expect("bounds");
    let centre = 0.5 * (lo + hi);
    println!("{test}: saved bounds {lo} .. {hi}");
    assert!(
        (centre - Vec3::new(100.0, 50.0, 0.0)).length() < 10.0,
        "{centre}"
    );
    assert!((hi - lo).x > 40.0, "{lo} {hi}");
    // The document is the file's exact TSDF at the default 128^3, not the model's decode.
    assert_eq!(harness.state().document().current().volume.n, 128);
    // A latent saved from the editor remembers the frame: it reopens where it was, in the
    // editor and in `cns-edit decode`.
    let latent = dir.path().join("stool.cnslatent");
    harness
        .state_mut()
        .save_as(&latent, false)
        .expect("saves the latent");
    let frame = harness.state().document().frame;
    let saved = cns_edit_engine::edit::ShapeLatent::load(&latent).expect("loads");
    assert_eq!(saved.frame, Some(frame));
    let ctx = harness.ctx.clone();
    harness.state_mut().open_path(&latent, &ctx);
    wait_idle(&mut harness);
    assert_eq!(history_labels(&harness), ["Open stool.cnslatent"]);
    assert_eq!(harness.state().document().frame, frame);
    let decoded = dir.path().join("stool_decoded.obj");
    cns_edit_app::cli::run_args([
        "cns-edit",
        "decode",
        latent.to_str().expect("utf8"),
        "--out",
        decoded.to_str().expect("utf8"),
    ])
    .expect("decodes");
    let mesh = cns_edit_engine::geometry::import::load_mesh(&decoded).expect("reads");
    let (dlo, dhi) = mesh.bounds().expect("bounds");
    let dcentre = 0.5 * (dlo + dhi);
    assert!(
        (dcentre - centre).length() < 2.0 && ((dhi - dlo) - (hi - lo)).abs().max_element() < 2.0,
        "decoded {dlo} .. {dhi}, saved {lo} .. {hi}"
    );
}

/// The window's close button, as eframe reports it to the app.
fn request_close(harness: &mut Harness<'static, EditorApp>) {
    harness
        .input_mut()
        .viewports
        .entry(egui::ViewportId::ROOT)
        .or_default()
        .events
        .push(egui::ViewportEvent::Close);
    harness.step();
}

/// Whether the app asked eframe, in the last frame, to cancel or to perform a close.
fn close_commands(harness: &Harness<'static, EditorApp>) -> (bool, bool) {
    let commands = harness
        .output()
        .viewport_output
        .get(&egui::ViewportId::ROOT)
        .map(|v| v.commands.clone())
        .unwrap_or_default();
    (
        commands.contains(&egui::ViewportCommand::CancelClose),
        commands.contains(&egui::ViewportCommand::Close),
    )
}

#[test]
fn closing_with_unsaved_changes_asks_first() {
    let test = "closing_with_unsaved_changes_asks_first";
    let Some(model) = model(test, fast_config()) else {
        return;
    };
    if !has_gpu(test) {
        return;
    }
    let mut harness = harness(Some(model));
    wait_idle(&mut harness);
    // A clean document closes at once.
    request_close(&mut harness);
    assert_eq!(close_commands(&harness), (false, false));
    assert!(harness.query_by_label("Quit without saving").is_none());
    // An edit makes it dirty: closing is cancelled and the prompt appears.
    paint_seat(&mut harness, 0.15);
    harness.get_by_label("Delete").click();
    harness.step();
    harness.get_by_label("Apply").click();
    harness.step();
    wait_idle(&mut harness);
    assert!(harness.state().document().is_dirty());
    request_close(&mut harness);
    assert_eq!(close_commands(&harness), (true, false));
    harness.step();
    harness.get_by_label("Keep editing").click();
    harness.run_steps(2);
    assert!(harness.query_by_label("Quit without saving").is_none());
    assert!(harness.state().document().is_dirty(), "nothing was lost");
    // Asked again, "Quit without saving" closes the window.
    request_close(&mut harness);
    assert_eq!(close_commands(&harness), (true, false));
    harness.step();
    harness.get_by_label("Quit without saving").click();
    harness.step();
    assert_eq!(close_commands(&harness), (false, true));
}

#[test]
fn the_copy_arrow_tip_drags_the_displacement() {
    let test = "the_copy_arrow_tip_drags_the_displacement";
    if !has_gpu(test) {
        return;
    }
    let mut harness = harness(None);
    paint_seat(&mut harness, 0.1);
    let Gizmo::Displacement { centre, tip } = choose_gizmo(&mut harness, "Copy") else {
        panic!("the copy shows its arrow");
    };
    let before = harness.state().tools().displacement;
    let centre_px = screen(&harness, centre);
    let from = screen(&harness, tip);
    let to = from + egui::vec2(-20.0, -60.0);
    drag(&mut harness, from, to, 6);
    let after = harness.state().tools().displacement;
    assert_ne!(after, before, "the displacement follows the tip");
    let tip_px = screen(&harness, centre + after);
    assert!(
        tip_px.distance(to) < 2.0,
        "tip at {tip_px:?}, released at {to:?}"
    );
    assert!(
        screen(&harness, centre).distance(centre_px) < 0.01,
        "the camera moved"
    );
    // A press away from the tip orbits as before.
    assert_a_press_away_orbits(&mut harness, from, centre, |app| app.tools().displacement);
}

/// Chooses the region operation `op` (by its button) and the Orbit tool, so that grabbing the
/// gizmo must also keep the camera still; returns the gizmo shown.
fn choose_gizmo(harness: &mut Harness<'static, EditorApp>, op: &str) -> Gizmo {
    harness.get_by_label(op).click();
    harness.step();
    harness.get_by_label("Orbit").click();
    harness.step();
    harness
        .state()
        .tools()
        .gizmo()
        .expect("the operation shows its gizmo")
}

/// The value the panel's slider labelled `label` shows (a frame after a change: the panel is
/// laid out before the viewport).
fn slider_value(harness: &mut Harness<'static, EditorApp>, label: &str) -> f32 {
    harness.step();
    harness
        .get_by_role_and_label(egui::accesskit::Role::Slider, label)
        .accesskit_node()
        .numeric_value()
        .expect("the slider has a value") as f32
}

/// A press 150 x 80 points away from `from` (away from the gizmo) and a drag orbit the camera
/// (the world point `watched` moves on screen) and leave the gizmo's `value` as it was.
fn assert_a_press_away_orbits<T: PartialEq + std::fmt::Debug>(
    harness: &mut Harness<'static, EditorApp>,
    from: egui::Pos2,
    watched: Vec3,
    value: impl Fn(&EditorApp) -> T,
) {
    let (watched_px, before) = (screen(harness, watched), value(harness.state()));
    let away = from + egui::vec2(150.0, 80.0);
    drag(harness, away, away + egui::vec2(40.0, 0.0), 4);
    assert_eq!(value(harness.state()), before);
    assert!(
        screen(harness, watched).distance(watched_px) > 1.0,
        "orbit still works"
    );
}

/// The gizmo edits the panel's values, not the history (as the copy arrow does).
fn assert_history_untouched(harness: &Harness<'static, EditorApp>) {
    assert_eq!(history_labels(harness), ["Default bench"]);
    assert!(!harness.state().document().is_dirty());
}

#[test]
fn the_resize_handle_drags_the_factor() {
    let test = "the_resize_handle_drags_the_factor";
    if !has_gpu(test) {
        return;
    }
    let mut harness = harness(None);
    paint_seat(&mut harness, 0.1);
    let gizmo = choose_gizmo(&mut harness, "Resize");
    let Gizmo::Resize {
        anchor,
        axis,
        reach,
        handle,
    } = gizmo
    else {
        panic!("resize shows its handle: {gizmo:?}");
    };
    // The status bar explains the gizmo (it is laid out before the tools panel: a frame later).
    harness.step();
    harness.get_by_label(&gizmo.hint());
    let before = harness.state().tools().factor;
    let anchor_px = screen(&harness, anchor);
    let from = screen(&harness, handle);
    // Outward along the axis as drawn on screen, by 30 points.
    let outward = (from - anchor_px).normalized();
    let to = from + outward * 30.0;
    drag(&mut harness, from, to, 6);
    let after = harness.state().tools().factor;
    assert!(
        after > before + 0.1 && after < *tools::FACTOR_RANGE.end(),
        "factor {before} -> {after}"
    );
    // The handle is where it was released (on the axis' image, so exactly under the pointer).
    let handle_px = screen(&harness, anchor + axis * reach * after);
    assert!(
        handle_px.distance(to) < 2.0,
        "handle at {handle_px:?}, released at {to:?}"
    );
    assert!(
        screen(&harness, anchor).distance(anchor_px) < 0.01,
        "the camera moved"
    );
    assert!((slider_value(&mut harness, "Factor") - after).abs() < 1e-3);
    // Dragged past the panel's maximum, the factor stops there.
    let far = screen(&harness, anchor + axis * reach * 3.5);
    drag(&mut harness, handle_px, far, 6);
    let clamped = harness.state().tools().factor;
    assert_eq!(clamped, *tools::FACTOR_RANGE.end());
    assert_history_untouched(&harness);
    // A press away from the handle orbits as before.
    assert_eq!(harness.state().tools().factor, clamped);
    assert_a_press_away_orbits(&mut harness, from, anchor, |app| app.tools().factor);
}

#[test]
fn the_rotate_ring_handle_drags_the_angle() {
    let test = "the_rotate_ring_handle_drags_the_angle";
    if !has_gpu(test) {
        return;
    }
    let mut harness = harness(None);
    paint_seat(&mut harness, 0.1);
    let gizmo = choose_gizmo(&mut harness, "Rotate");
    let Gizmo::Rotate {
        pivot,
        axis,
        zero,
        radius,
        handle,
    } = gizmo
    else {
        panic!("rotate shows its ring: {gizmo:?}");
    };
    harness.step();
    harness.get_by_label(&gizmo.hint());
    // The point of the ring at `degrees`, counter-clockwise about the axis from angle 0.
    let on_ring =
        |degrees: f32| pivot + Quat::from_axis_angle(axis, degrees.to_radians()) * zero * radius;
    let before = harness.state().tools().angle_degrees;
    assert!((on_ring(before) - handle).length() < 1e-5);
    let pivot_px = screen(&harness, pivot);
    // 45 degrees further round the ring. Tolerance 1 degree: the pointer is released on the
    // ring's point itself, the slack is for rounding in the projection and the ray.
    let turned = before + 45.0;
    let (from, to) = (screen(&harness, handle), screen(&harness, on_ring(turned)));
    drag(&mut harness, from, to, 8);
    let after = harness.state().tools().angle_degrees;
    assert!(
        (after - turned).abs() < 1.0,
        "angle {before} -> {after}, expected {turned}"
    );
    assert!(
        screen(&harness, pivot).distance(pivot_px) < 0.01,
        "the camera moved"
    );
    assert!((slider_value(&mut harness, "Angle °") - after).abs() < 1e-3);
    // With Shift held the angle snaps to 5-degree steps: released at -47 degrees, it is -45.
    harness.event(egui::Event::ModifiersChanged(egui::Modifiers::SHIFT));
    let (from, to) = (
        screen(&harness, on_ring(after)),
        screen(&harness, on_ring(-47.0)),
    );
    drag(&mut harness, from, to, 8);
    harness.event(egui::Event::ModifiersChanged(egui::Modifiers::NONE));
    harness.step();
    assert_eq!(harness.state().tools().angle_degrees, -45.0);
    assert!(
        screen(&harness, pivot).distance(pivot_px) < 0.01,
        "the camera moved"
    );
    assert_history_untouched(&harness);
}

/// With the shipped chair model (`CNS_EDIT_MODEL=assets/models/chair`), the editor opens on its
/// own demo chair, decoded from the model's default latent, and names it so in the history.
#[test]
fn the_chair_model_opens_on_its_demo_chair() {
    let test = "the_chair_model_opens_on_its_demo_chair";
    let dir = cns_edit_app::assets::model_dir("chair");
    assert!(
        dir.join("config.json").is_file(),
        "the shipped chair model is missing from {}",
        dir.display()
    );
    if !has_gpu(test) {
        return;
    }
    let model = LoadedModel::load_with(&dir, fast_config()).expect("the chair model loads");
    assert_eq!(model.category(), "chair");
    let mut harness = harness(Some(model));
    wait_idle(&mut harness);
    assert_eq!(history_labels(&harness), ["Default chair"]);
    let current = harness.state().document().current();
    assert!(current.shape.is_some(), "the chair is in the latent space");
    // The decoded shape is the demo chair's: solid at the seat and the backrest (+z), empty in
    // front of the backrest above the seat and under the seat between the legs.
    let v = &current.volume;
    for p in [Vec3::new(0.0, -0.06, 0.0), Vec3::new(0.0, 0.6, 0.35)] {
        assert!(v.sample(p) < 0.0, "{p} should be inside: {}", v.sample(p));
    }
    for p in [Vec3::new(0.0, 0.6, -0.2), Vec3::new(0.0, -0.5, 0.0)] {
        assert!(v.sample(p) > 0.0, "{p} should be outside: {}", v.sample(p));
    }
}
