//! Crash recovery through the real UI (egui_kittest): an editor with unsaved work is dropped
//! without a clean exit (as a crash or a kill leaves it), the next editor offers its autosave,
//! "Restore" brings back the whole history and present shape, unsaved; a clean exit leaves
//! nothing to offer. Needs the shipped model (to make an edit) and a wgpu adapter; without
//! them the test is skipped (listed by `scripts/test.sh`), or fails when `CNS_REQUIRE_MODEL` /
//! `CNS_REQUIRE_GPU` is set.

use std::path::Path;
use std::time::{Duration, Instant};

use cns_edit_app::editor::{EditorApp, EditorInit};
use cns_edit_app::tools::{RegionOp, Tool};
use cns_edit_tests::editor::{
    fast_config, harness_with, has_gpu, history_labels, model, notification_texts, wait_idle,
};
use eframe::App as _;
use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;
use glam::Vec3;

/// An editor whose crash recovery lives in `root`, with or without the model.
fn editor(root: &Path, with_model: bool, test: &str) -> Option<Harness<'static, EditorApp>> {
    let model = if with_model {
        Some(model(test, fast_config())?)
    } else {
        None
    };
    let mut init = EditorInit::new(model).expect("default shape");
    init.recovery_dir = Some(root.to_path_buf());
    Some(harness_with(init))
}

/// Steps until the autosave has written what it was given.
fn wait_autosave(harness: &mut Harness<'static, EditorApp>) {
    let start = Instant::now();
    harness.step();
    while !harness.state().autosave_idle() {
        assert!(start.elapsed() < Duration::from_secs(60), "autosave stuck");
        std::thread::sleep(Duration::from_millis(20));
        harness.step();
    }
}

/// The folders in the recovery root.
fn folders(root: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(root)
        .expect("the recovery root exists")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

#[test]
fn unsaved_work_survives_a_crash_and_is_restored() {
    let test = "unsaved_work_survives_a_crash_and_is_restored";
    if !has_gpu(test) {
        return;
    }
    let root = tempfile::tempdir().expect("temp dir");
    let Some(mut first) = editor(root.path(), true, test) else {
        return;
    };
    wait_idle(&mut first);
    wait_autosave(&mut first);
    assert!(
        folders(root.path()).is_empty(),
        "nothing unsaved yet: {:?}",
        folders(root.path())
    );
    // An edit: a delete of a painted box.
    let tools = first.state_mut().tools_mut();
    tools
        .mask
        .fill_box(Vec3::new(-0.3, 0.0, -0.3), Vec3::new(0.3, 0.3, 0.3));
    tools.tool = Tool::Brush;
    tools.op = RegionOp::Delete;
    first.state_mut().apply();
    wait_idle(&mut first);
    wait_autosave(&mut first);
    let labels = history_labels(&first);
    assert_eq!(
        labels.len(),
        2,
        "{labels:?}: {:?}",
        notification_texts(&first)
    );
    let volume = first.state().document().current().volume.clone();
    assert_eq!(folders(root.path()).len(), 1, "one autosave");
    // The crash: the editor goes without its exit (no `on_exit`).
    drop(first);

    let Some(mut second) = editor(root.path(), false, test) else {
        return;
    };
    second.run_steps(3);
    let offered = second
        .state()
        .recovery()
        .cloned()
        .expect("the autosave is offered");
    assert_eq!(offered.labels, labels);
    second.get_by_label("Restore").click();
    second.run_steps(3);
    assert!(second.state().recovery().is_none());
    assert_eq!(history_labels(&second), labels);
    let doc = second.state().document();
    assert_eq!(*doc.current().volume, *volume, "the present shape, exactly");
    assert!(
        doc.current().shape.is_some(),
        "still editable: the latent came back"
    );
    assert!(doc.is_dirty(), "restored work is in no file yet");
    wait_autosave(&mut second);
    // The restored autosave is gone; this editor's own holds the work now.
    let now = folders(root.path());
    assert_eq!(now.len(), 1, "{now:?}");
    assert!(
        !now[0].contains(
            &offered
                .folder
                .file_name()
                .unwrap()
                .to_string_lossy()
                .to_string()
        )
    );
    // A clean exit removes it: the next editor offers nothing.
    second.state_mut().on_exit();
    drop(second);
    assert!(
        folders(root.path()).is_empty(),
        "{:?}",
        folders(root.path())
    );
    let third = editor(root.path(), false, test).expect("starts");
    assert!(third.state().recovery().is_none());
}
