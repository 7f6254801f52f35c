//! Files: reading a mesh or voxel file into a TSDF on a background thread (the UI keeps
//! drawing and shows the progress), writing the current mesh as GLB/glTF/OBJ/STL/PLY/3MF in the
//! shape's own frame, and the native dialogs (rfd) that pick the paths. The editor's methods
//! that take a path ([`crate::editor::EditorApp::open_path`],
//! [`crate::editor::EditorApp::save_as`]) bypass the dialogs, for tests.

use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, TryRecvError, channel};
use std::sync::{Arc, Mutex};

use anyhow::{Context as _, Result};
use cns_edit_engine::edit::LATENT_EXTENSION;
use cns_edit_engine::geometry::{
    CanonicalFrame, TriMesh, Volume, export, import,
    pipeline::{self, FramedTsdf},
    tsdf::TsdfParams,
};

/// A shape file turned into a TSDF.
#[derive(Debug)]
pub struct LoadedFile {
    /// The file read.
    pub path: PathBuf,
    /// The TSDF in the canonical frame.
    pub volume: Volume,
    /// Maps the file's coordinates to the canonical ones (exports go back through it).
    pub frame: CanonicalFrame,
}

/// Reads `path` (OBJ, STL, PLY, OFF, glTF/GLB, 3MF, binvox) and computes its TSDF with `params` (the
/// model's representation at the document's resolution);
/// `progress(stage, fraction)` reports the stages.
pub fn load_tsdf(
    path: &Path,
    params: &TsdfParams,
    progress: &(dyn Fn(&str, f32) + Sync),
) -> Result<LoadedFile> {
    progress("reading", 0.0);
    let shape = import::load_shape(path)?;
    let FramedTsdf { volume, frame } = pipeline::shape_tsdf(&shape, params, progress)
        .with_context(|| format!("{}: computing the TSDF", path.display()))?;
    Ok(LoadedFile {
        path: path.to_path_buf(),
        volume,
        frame,
    })
}

/// A file being read on a background thread.
pub struct LoadTask {
    /// The file being read.
    pub path: PathBuf,
    progress: Arc<Mutex<(String, f32)>>,
    result: Receiver<Result<LoadedFile>>,
}

/// What [`LoadTask::poll`] found.
pub enum LoadPoll {
    /// Still working: the stage and its fraction done.
    Running(String, f32),
    /// Finished (or failed).
    Finished(Result<LoadedFile>),
}

impl LoadTask {
    /// Starts reading `path` into a TSDF with `params`; `wake` runs on progress and at the end.
    pub fn spawn(
        path: PathBuf,
        params: TsdfParams,
        wake: impl Fn() + Send + Sync + 'static,
    ) -> Result<Self> {
        let progress = Arc::new(Mutex::new(("reading".to_owned(), 0.0)));
        let (tx, result) = channel();
        let thread_progress = progress.clone();
        let thread_path = path.clone();
        std::thread::Builder::new()
            .name("cns-file-loader".into())
            .spawn(move || {
                let report = |stage: &str, fraction: f32| {
                    if let Ok(mut p) = thread_progress.lock() {
                        *p = (stage.to_owned(), fraction);
                    }
                    wake();
                };
                let loaded = load_tsdf(&thread_path, &params, &report);
                // The receiver is gone only when the editor closed; nothing to report then.
                let _ = tx.send(loaded);
                wake();
            })
            .context("starting the file loader thread")?;
        Ok(Self {
            path,
            progress,
            result,
        })
    }

    /// The task's state, without waiting.
    pub fn poll(&self) -> LoadPoll {
        match self.result.try_recv() {
            Ok(result) => LoadPoll::Finished(result),
            Err(TryRecvError::Disconnected) => LoadPoll::Finished(Err(anyhow::anyhow!(
                "{}: the loader stopped without a result",
                self.path.display()
            ))),
            Err(TryRecvError::Empty) => {
                let (stage, fraction) = self
                    .progress
                    .lock()
                    .map(|p| p.clone())
                    .unwrap_or_else(|_| ("reading".to_owned(), 0.0));
                LoadPoll::Running(stage, fraction)
            }
        }
    }
}

/// Writes `mesh` (canonical coordinates) to `path` in the file's own frame `frame`; the format
/// follows the extension. Atomic; refuses to replace an existing file unless `overwrite`.
pub fn save_mesh(
    mesh: &TriMesh,
    frame: &CanonicalFrame,
    path: &Path,
    overwrite: bool,
) -> Result<()> {
    export::save_mesh(&frame.mesh_to_input(mesh), path, overwrite)?;
    Ok(())
}

/// Whether `path` is a saved latent (`.cnslatent`).
pub fn is_latent_file(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case(LATENT_EXTENSION))
}

/// Whether `path` has an extension the importer reads.
pub fn is_shape_file(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| import::shape_extensions().contains(&e.to_ascii_lowercase().as_str()))
}

/// A dialog that starts in `folder` when it is given and still there.
fn dialog_in(folder: Option<&Path>) -> rfd::FileDialog {
    match folder.filter(|f| f.is_dir()) {
        Some(f) => rfd::FileDialog::new().set_directory(f),
        None => rfd::FileDialog::new(),
    }
}

/// The native "open" dialog for shape files, starting in `folder` (the last one used).
pub fn open_dialog(folder: Option<&Path>) -> Option<PathBuf> {
    dialog_in(folder)
        .set_title("Open a shape")
        .add_filter("Shapes", import::shape_extensions())
        .add_filter("Saved latents", &[LATENT_EXTENSION])
        .add_filter("All files", &["*"])
        .pick_file()
}

/// The native "save as" dialog for mesh exports, starting in `folder` (the last one used).
pub fn save_dialog(suggested_name: &str, folder: Option<&Path>) -> Option<PathBuf> {
    dialog_in(folder)
        .set_title("Save the shape as")
        .set_file_name(suggested_name)
        .add_filter("glTF binary", &["glb"])
        .add_filter("glTF", &["gltf"])
        .add_filter("Wavefront OBJ", &["obj"])
        .add_filter("STL", &["stl"])
        .add_filter("PLY", &["ply"])
        .add_filter("3MF (3D printing)", &["3mf"])
        .add_filter("Latent (reopen and edit later)", &[LATENT_EXTENSION])
        .save_file()
}

/// The native "save" dialog for a viewport screenshot (PNG), starting in `folder`.
pub fn screenshot_dialog(suggested_name: &str, folder: Option<&Path>) -> Option<PathBuf> {
    dialog_in(folder)
        .set_title("Save a screenshot of the viewport")
        .set_file_name(suggested_name)
        .add_filter("PNG image", &["png"])
        .save_file()
}

/// Asks the user a yes/no question in a native dialog.
pub fn confirm(title: &str, question: &str) -> bool {
    rfd::MessageDialog::new()
        .set_title(title)
        .set_description(question)
        .set_buttons(rfd::MessageButtons::YesNo)
        .show()
        == rfd::MessageDialogResult::Yes
}

#[cfg(test)]
mod tests {
    use super::*;
    use cns_edit_engine::geometry::primitives;
    use glam::Vec3;

    #[test]
    fn saves_in_the_input_frame_and_refuses_to_overwrite() {
        let dir = tempfile::tempdir().expect("temp dir");
        let mesh_path = dir.path().join("box.obj");
        let input = primitives::cuboid(Vec3::new(2.0, 2.0, 2.0), Vec3::new(4.0, 3.0, 3.0));
        export::save_mesh(&input, &mesh_path, false).expect("writes the input");
        let loaded =
            load_tsdf(&mesh_path, &TsdfParams::with_resolution(32), &|_, _| {}).expect("loads");
        assert_eq!(loaded.volume.n, 32);
        assert!(loaded.volume.inside_fraction() > 0.05);
        let mesh = pipeline::surface(&loaded.volume);
        let out = dir.path().join("out.stl");
        save_mesh(&mesh, &loaded.frame, &out, false).expect("saves");
        let back = import::load_mesh(&out).expect("reads back");
        let (lo, hi) = back.bounds().expect("bounds");
        // Back in the file's frame, within a voxel of the original box (0.0625 in there).
        assert!(
            (lo - Vec3::new(2.0, 2.0, 2.0)).abs().max_element() < 0.1,
            "{lo}"
        );
        assert!(
            (hi - Vec3::new(4.0, 3.0, 3.0)).abs().max_element() < 0.1,
            "{hi}"
        );
        assert!(save_mesh(&mesh, &loaded.frame, &out, false).is_err());
        save_mesh(&mesh, &loaded.frame, &out, true).expect("overwrites when asked");
        assert!(is_shape_file(Path::new("a/B.OBJ")) && !is_shape_file(Path::new("a.txt")));
        assert!(is_latent_file(Path::new("x.CNSLATENT")) && !is_latent_file(&out));
    }
}
