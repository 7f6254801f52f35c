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

/// `cns-edit FILE`: the editor starts on FILE (here a torus written as PLY, which also checks
/// that a PLY the engine writes opens again) in place of the demo shape, and its bounding box
/// in the file's own units is in the status bar.
#[test]
fn the_editor_opens_the_file_it_was_started_with() {
    if !has_gpu("the_editor_opens_the_file_it_was_started_with") {
        return;
    }
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("ring.ply");
    // 4 units across (x and z), 1 unit tall: the canonical frame rescales it, the status bar
    // reports the file's own size.
    let torus = cns_edit_engine::geometry::primitives::torus(Vec3::ZERO, 1.5, 0.5, 48, 24);
    cns_edit_engine::geometry::export::save_mesh(&torus, &path, false).expect("ply written");
    let mut init = cns_edit_app::editor::EditorInit::new(None).expect("init");
    init.open = Some(path.clone());
    let mut harness = cns_edit_tests::editor::harness_with(init);
    cns_edit_tests::editor::wait_idle(&mut harness);
    assert_eq!(
        harness.state().document().source.as_deref(),
        Some(path.as_path())
    );
    let size = harness
        .state()
        .document()
        .size_in_input_units()
        .expect("a surface");
    // The surface extracted from the 128^3 TSDF is within a cell or two of the torus's box.
    for (got, want) in size.to_array().into_iter().zip([4.0, 1.0, 4.0]) {
        assert!((got - want).abs() < 0.08, "size {size} vs 4 x 1 x 4");
    }
    harness.run_steps(2);
    harness.get_by_label_contains("Size ");
}

/// The command palette: Ctrl+Shift+P opens it with the keyboard in its field, typed words
/// filter the one command list, Enter runs the chosen command (here Keyboard shortcuts, whose
/// window lists the palette's own shortcut), a command that cannot run now is refused with a
/// message, Esc closes it.
#[test]
fn the_command_palette_finds_and_runs_commands() {
    if !has_gpu("the_command_palette_finds_and_runs_commands") {
        return;
    }
    let mut harness = harness(None);
    harness.key_press_modifiers(
        egui::Modifiers::COMMAND | egui::Modifiers::SHIFT,
        egui::Key::P,
    );
    harness.run_steps(2);
    assert!(harness.state().palette().is_some(), "Ctrl+Shift+P opens it");
    harness
        .get_by_role(egui::accesskit::Role::TextInput)
        .type_text("keyboard");
    harness.run_steps(2);
    assert_eq!(
        harness.state().palette().map(|p| p.query.as_str()),
        Some("keyboard")
    );
    harness.key_press(egui::Key::Enter);
    harness.run_steps(2);
    assert!(
        harness.state().palette().is_none(),
        "running a command closes it"
    );
    assert!(harness.state().shortcuts_window_open());
    harness.get_by_label("Command palette…");
    // Undo with an empty history cannot run: the palette says so and stays open.
    harness.key_press_modifiers(
        egui::Modifiers::COMMAND | egui::Modifiers::SHIFT,
        egui::Key::P,
    );
    harness.run_steps(2);
    harness
        .get_by_role(egui::accesskit::Role::TextInput)
        .type_text("undo");
    harness.run_steps(2);
    harness.key_press(egui::Key::Enter);
    harness.run_steps(2);
    assert!(
        notification_texts(&harness)
            .iter()
            .any(|t| t.contains("Undo cannot run now")),
        "{:?}",
        notification_texts(&harness)
    );
    assert!(harness.state().palette().is_some());
    harness.key_press(egui::Key::Escape);
    harness.run_steps(2);
    assert!(harness.state().palette().is_none(), "Esc closes it");
    assert_eq!(harness.state().document().history.entries().len(), 1);
}

/// Settings survive a restart: the tool, the brush radius, the Result setting and the recent
/// files go through eframe's storage (`App::save`) into a second editor, whose File > Open
/// Recent lists the file the first one opened and opens it again when clicked.
#[test]
fn settings_and_recent_files_survive_a_restart() {
    if !has_gpu("settings_and_recent_files_survive_a_restart") {
        return;
    }
    use cns_edit_app::settings::Settings;
    use eframe::App;
    #[derive(Default)]
    struct Memory(std::collections::HashMap<String, String>);
    impl eframe::Storage for Memory {
        fn get_string(&self, key: &str) -> Option<String> {
            self.0.get(key).cloned()
        }
        fn set_string(&mut self, key: &str, value: String) {
            self.0.insert(key.to_owned(), value);
        }
        fn remove_string(&mut self, key: &str) {
            self.0.remove(key);
        }
        fn flush(&mut self) {}
    }
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("ball.stl");
    let ball = cns_edit_engine::geometry::primitives::sphere(Vec3::ZERO, 1.0, 24, 48);
    cns_edit_engine::geometry::export::save_mesh(&ball, &path, false).expect("stl written");

    let mut init = cns_edit_app::editor::EditorInit::new(None).expect("init");
    init.open = Some(path.clone());
    init.settings = Some(Settings::default());
    let mut first = cns_edit_tests::editor::harness_with(init);
    cns_edit_tests::editor::wait_idle(&mut first);
    first.state_mut().tools_mut().tool = Tool::Drag;
    first.state_mut().tools_mut().brush_radius = 0.2;
    let mut storage = Memory::default();
    first.state_mut().save(&mut storage);
    let stored = Settings::load(Some(&storage));
    assert_eq!(stored.tool, Tool::Drag);
    assert_eq!(stored.brush_radius, 0.2);
    assert_eq!(stored.recent.len(), 1);
    assert_eq!(stored.recent[0], path);
    assert_eq!(stored.last_folder.as_deref(), Some(dir.path()));

    let mut init = cns_edit_app::editor::EditorInit::new(None).expect("init");
    init.settings = Some(stored);
    let mut second = cns_edit_tests::editor::harness_with(init);
    assert_eq!(second.state().tools().tool, Tool::Drag);
    assert_eq!(second.state().tools().brush_radius, 0.2);
    assert!(second.state().document().source.is_none(), "the demo shape");
    second.get_by_label("File").click();
    second.run_steps(2);
    second.get_by_label("Open Recent").hover();
    second.run_steps(2);
    second.get_by_label("ball.stl").click();
    cns_edit_tests::editor::wait_idle(&mut second);
    assert_eq!(
        second.state().document().source.as_deref(),
        Some(path.as_path())
    );
}

/// View > Save screenshot writes the viewport as a PNG: it decodes, has the viewport's size,
/// and shows the shape (not one flat colour); the status says where it went.
#[test]
fn a_screenshot_of_the_viewport_is_a_png() {
    if !has_gpu("a_screenshot_of_the_viewport_is_a_png") {
        return;
    }
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("view.png");
    let mut harness = harness(None);
    cns_edit_tests::editor::wait_idle(&mut harness);
    harness.run_steps(2);
    let ctx = harness.ctx.clone();
    harness.state_mut().save_screenshot(path.clone(), &ctx);
    for _ in 0..10 {
        harness.step();
        if !harness.state().screenshot_pending() {
            break;
        }
    }
    assert!(
        !harness.state().screenshot_pending(),
        "the screenshot arrived"
    );
    let image = image::open(&path).expect("a PNG").to_rgba8();
    // The viewport: the window less the 260 and 200 point side panels, at 1 pixel per point.
    assert_eq!(image.width(), 1280 - 260 - 200, "{:?}", image.dimensions());
    assert!(
        image.height() > 600 && image.height() < 800,
        "{:?}",
        image.dimensions()
    );
    let first = *image.get_pixel(0, 0);
    let differing = image.pixels().filter(|p| **p != first).count();
    assert!(
        differing > (image.width() * image.height()) as usize / 20,
        "the image is nearly one colour ({differing} other pixels)"
    );
    assert!(
        notification_texts(&harness)
            .iter()
            .any(|t| t.contains("screenshot") && t.contains("view.png")),
        "{:?}",
        notification_texts(&harness)
    );
}
