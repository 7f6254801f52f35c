//! Honest limits: with the shipped bench model and its limits (`fit_limits.json`, measured on
//! the validation split by `cns-edit fit-limits`), opening shapes the model was never meant
//! for (a torus, an airplane, a gear on its hub) says so: a warning notification,
//! "unfamiliar shape" in the status bar and the Use Geometry only button beside Apply, which
//! sets the Result to geometry only. Opening a bench of the validation split does not. The
//! model runs with its default settings, the ones the limits were measured with. (A machined
//! bracket falls inside the limits: the bench model explains it as well as its harder
//! validation benches; see `edit::model_fit`, which also tells which measure catches which:
//! for the v-prediction model the denoising error catches the torus and the gear, its share
//! of the shape's energy the airplane.) Skipped
//! without a wgpu adapter, the model or (for the bench) the shared data, listed by
//! `scripts/test.sh`, or failing when `CNS_REQUIRE_GPU` / `CNS_REQUIRE_MODEL` /
//! `CNS_REQUIRE_DATA` is set.

use std::path::Path;

use cns_edit_app::editor::EditorApp;
use cns_edit_engine::edit::EditConfig;
use cns_edit_engine::edit::composite::CompositeMode;
use cns_edit_engine::geometry::{export, primitives};
use cns_edit_tests::editor::{harness, has_gpu, model, notification_texts, wait_idle};
use cns_edit_tests::shared_data;
use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;
use glam::Vec3;

/// A validation bench (never trained on) of `../shared/data/shapenet-bench`.
const VALIDATION_BENCH: &str = "1695ec4ee4d2e60b50039fe1590fc615";

/// Opens `path` and waits for its encode.
fn open(harness: &mut Harness<'static, EditorApp>, path: &Path) {
    let ctx = harness.ctx.clone();
    harness.state_mut().open_path(path, &ctx);
    wait_idle(harness);
    harness.run_steps(2);
}

#[test]
fn shapes_the_model_does_not_know_are_called_so() {
    let test = "shapes_the_model_does_not_know_are_called_so";
    if !has_gpu(test) {
        return;
    }
    let Some(model) = model(test, EditConfig::default()) else {
        return;
    };
    assert!(
        model.fit.limits.is_some(),
        "the shipped model has its fit limits ({})",
        model.dir.display()
    );
    let mut harness = harness(Some(model));
    wait_idle(&mut harness);
    let dir = tempfile::tempdir().expect("temp dir");
    // Which measure catches each (`edit::model_fit`): the torus and the gear explain badly,
    // the airplane explains well for how little shape it holds.
    let by_error = "explains the shape with denoising error";
    let by_relative = "of what the shape holds";
    let shapes = [
        (
            "torus.obj",
            primitives::torus(Vec3::ZERO, 0.6, 0.25, 48, 24),
            by_error,
        ),
        ("airplane.obj", primitives::airplane(), by_relative),
        ("gear.obj", primitives::gear(), by_error),
    ];
    for (name, mesh, measure) in shapes {
        let path = dir.path().join(name);
        export::save_mesh(&mesh, &path, false).expect("mesh written");
        open(&mut harness, &path);
        assert!(harness.state().can_edit(), "{name} was encoded");
        let (iou, why) = harness.state().model_fit().expect("measured on encode");
        eprintln!("{name}: reconstruction IoU {iou:.3}, unfamiliar: {why:?}");
        assert!(why.is_some(), "{name} (IoU {iou:.3}) is called unfamiliar");
        let why = why.unwrap_or_default();
        assert!(
            why.contains(measure),
            "{name}: caught by {measure:?}: {why}"
        );
        let notes = notification_texts(&harness);
        assert!(
            notes.iter().any(|n| n.contains("does not know this shape")),
            "{name}: {notes:?}"
        );
        // The long warning wraps inside the window (it once ran off the left edge).
        // (The label and the text run of its line that holds the words both match.)
        let screen = harness.ctx.content_rect();
        let mut found = 0;
        for node in harness.query_all_by_label_contains("edits without the model") {
            let note = node.rect();
            assert!(
                screen.contains_rect(note),
                "{name}: the warning at {note:?} leaves the window {screen:?}"
            );
            found += 1;
        }
        assert!(found > 0, "{name}: the warning is not on screen");
        harness.get_by_label_contains("unfamiliar shape");
        harness.get_by_label("Use Geometry only").click();
        harness.run_steps(2);
        assert_eq!(harness.state().edit_mode(), CompositeMode::Geometry);
        harness.state_mut().set_edit_mode(CompositeMode::Composite);
    }
}

#[test]
fn a_validation_bench_is_not_called_unfamiliar() {
    let test = "a_validation_bench_is_not_called_unfamiliar";
    let Some(data) = shared_data(test) else {
        return;
    };
    if !has_gpu(test) {
        return;
    }
    let Some(model) = model(test, EditConfig::default()) else {
        return;
    };
    let mut harness = harness(Some(model));
    wait_idle(&mut harness);
    let path = data
        .join("shapenet-bench")
        .join(format!("{VALIDATION_BENCH}.binvox"));
    assert!(path.is_file(), "{} is missing", path.display());
    open(&mut harness, &path);
    assert!(harness.state().can_edit());
    let (iou, why) = harness.state().model_fit().expect("measured on encode");
    eprintln!("validation bench: reconstruction IoU {iou:.3}, unfamiliar: {why:?}");
    assert_eq!(why, None, "IoU {iou:.3}");
    assert!(
        harness
            .query_by_label_contains("unfamiliar shape")
            .is_none()
    );
    assert!(harness.query_by_label("Use Geometry only").is_none());
}
