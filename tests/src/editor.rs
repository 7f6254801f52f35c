//! The editor under egui_kittest for the journey tests: the window harness on the default
//! shape, the model (or a recorded skip), stepping until a job is done, pointer drags in
//! screen space, and what the tests read back (history labels, notifications).

use std::path::Path;
use std::time::{Duration, Instant};

use cns_edit_app::editor::{EditorApp, EditorInit};
use cns_edit_app::engine_link::{self, LoadedModel};
use cns_edit_app::viewport::adapter;
use cns_edit_engine::cns::CnsConfig;
use cns_edit_engine::edit::EditConfig;
use cns_edit_engine::model::coarse_fit::CoarseFitConfig;
use eframe::egui;
use egui_kittest::Harness;
use glam::Vec3;

/// Longest an encode or edit may take here (2 CPU cores, debug build of the app).
pub const JOB_TIMEOUT: Duration = Duration::from_secs(900);

/// Whether a wgpu adapter is there; [`skip`](crate::skip)s `test` when not.
pub fn has_gpu(test: &str) -> bool {
    match adapter::headless_gpu(true) {
        Ok(Some(_)) => true,
        Ok(None) | Err(_) => {
            crate::skip(test, crate::Needs::Gpu, "no wgpu adapter");
            false
        }
    }
}

/// Few steps: the mechanics, not the quality.
pub fn fast_config() -> EditConfig {
    EditConfig {
        cns: CnsConfig {
            max_steps: 8,
            ..CnsConfig::default()
        },
        refine_steps: 2,
        decode_steps: 4,
        coarse_fit: CoarseFitConfig {
            steps: 4,
            ..CoarseFitConfig::default()
        },
        ..EditConfig::default()
    }
}

/// The shipped model (or `CNS_EDIT_MODEL`'s) with `config`; `None` after
/// [`skip`](crate::skip) when there is none.
pub fn model(test: &str, config: EditConfig) -> Option<LoadedModel> {
    let dir = engine_link::default_model_dir();
    if !dir.join("config.json").is_file() {
        let reason = format!("no trained model in {}", dir.display());
        crate::skip(test, crate::Needs::Model, &reason);
        return None;
    }
    Some(LoadedModel::load_with(&dir, config).expect("the model loads"))
}

/// The editor on the default shape in a 1280x800 window, with `model` (or none).
pub fn harness(model: Option<LoadedModel>) -> Harness<'static, EditorApp> {
    harness_with(EditorInit::new(model).expect("default shape"))
}

/// The editor started from `init` in a 1280x800 window.
pub fn harness_with(init: EditorInit) -> Harness<'static, EditorApp> {
    let mut harness = Harness::builder()
        .with_size(egui::vec2(1280.0, 800.0))
        .wgpu()
        .build_eframe(move |cc| EditorApp::new(cc, init));
    harness.run_steps(3);
    harness
}

/// Steps the UI until no job runs and the viewport shows the present state; returns the UI
/// time of each frame (ms).
pub fn wait_idle(harness: &mut Harness<'static, EditorApp>) -> Vec<f32> {
    let start = Instant::now();
    let mut frames = Vec::new();
    loop {
        harness.step();
        frames.push(harness.state().ui_milliseconds());
        if !harness.state().is_busy() && harness.state().is_shown() {
            return frames;
        }
        assert!(
            start.elapsed() < JOB_TIMEOUT,
            "the job did not finish in time"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Where world point `p` is on the screen.
pub fn screen(harness: &Harness<'static, EditorApp>, p: Vec3) -> egui::Pos2 {
    harness
        .state()
        .screen_position(p)
        .expect("the point is in front of the camera")
}

/// Presses at `from`, moves through `steps` points to `to`, releases.
pub fn drag(
    harness: &mut Harness<'static, EditorApp>,
    from: egui::Pos2,
    to: egui::Pos2,
    steps: usize,
) {
    harness.hover_at(from);
    harness.step();
    harness.drag_at(from);
    harness.step();
    for s in 1..=steps {
        let t = s as f32 / steps as f32;
        harness.hover_at(from + (to - from) * t);
        harness.step();
    }
    harness.drop_at(to);
    harness.step();
}

/// The median of `values` (0 when empty).
pub fn median(values: &[f32]) -> f32 {
    let mut v = values.to_vec();
    v.sort_by(f32::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(0.0)
}

/// The labels of the document's history entries, oldest first.
pub fn history_labels(harness: &Harness<'static, EditorApp>) -> Vec<String> {
    harness
        .state()
        .document()
        .history
        .entries()
        .iter()
        .map(|e| e.label.clone())
        .collect()
}

/// The texts of the notifications on screen.
pub fn notification_texts(harness: &Harness<'static, EditorApp>) -> Vec<String> {
    harness
        .state()
        .notifications()
        .items()
        .iter()
        .map(|n| n.text.clone())
        .collect()
}

/// A file dropped on the window, as eframe's integration hands it over.
#[derive(Debug)]
pub struct DroppedPath(pub std::path::PathBuf);

impl egui::DroppedFile for DroppedPath {
    fn path(&self) -> &Path {
        &self.0
    }

    fn bytes(&self) -> Result<Vec<u8>, String> {
        std::fs::read(&self.0).map_err(|e| e.to_string())
    }
}
