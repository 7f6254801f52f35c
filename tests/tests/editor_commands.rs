//! The editor's commands given two ways through the real UI (egui_kittest): the Del key and
//! the Edit menu's "Delete region" run the same command, with the same effect, whatever tool
//! is active. Without a wgpu adapter the test is skipped (listed by `scripts/test.sh`), or
//! fails when `CNS_REQUIRE_GPU` is set.

use cns_edit_app::editor::EditorApp;
use cns_edit_app::tools::{RegionOp, Tool};
use cns_edit_tests::editor::{harness, has_gpu, notification_texts};
use eframe::egui;
use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;
use glam::Vec3;

/// The editor without a model (Apply then explains), the drag tool active and a region painted.
fn editor_with_region() -> Harness<'static, EditorApp> {
    let mut harness = harness(None);
    let tools = harness.state_mut().tools_mut();
    tools
        .mask
        .fill_box(Vec3::new(-0.3, -0.1, -0.3), Vec3::new(0.3, 0.1, 0.3));
    tools.tool = Tool::Drag;
    tools.op = RegionOp::Copy;
    harness.run_steps(2);
    harness
}

/// What a delete command leaves behind: the tool, the operation and the notifications.
fn outcome(harness: &Harness<'static, EditorApp>) -> (Tool, RegionOp, Vec<String>) {
    let tools = harness.state().tools();
    (tools.tool, tools.op, notification_texts(harness))
}

#[test]
fn the_delete_key_and_the_menu_run_the_same_command() {
    if !has_gpu("the_delete_key_and_the_menu_run_the_same_command") {
        return;
    }
    let mut by_key = editor_with_region();
    by_key.key_press(egui::Key::Delete);
    by_key.run_steps(2);
    let key = outcome(&by_key);

    let mut by_menu = editor_with_region();
    by_menu.get_by_label("Edit").click();
    by_menu.run_steps(2);
    by_menu.get_by_label_contains("Delete region").click();
    by_menu.run_steps(2);
    let menu = outcome(&by_menu);

    assert_eq!(key, menu, "the key and the menu differ");
    let (tool, op, notes) = key;
    assert_eq!(op, RegionOp::Delete);
    assert_eq!(
        tool,
        Tool::Brush,
        "the drag tool steps aside for the region"
    );
    assert!(
        notes.iter().any(|t| t.contains("model")),
        "Apply explains there is no model: {notes:?}"
    );
    assert_eq!(by_key.state().document().history.entries().len(), 1);
}
