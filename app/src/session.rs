//! Sessions: the whole document (every history entry's latent and TSDF, the present entry,
//! the source file and its frame) saved to a folder `NAME.cnssession/` and opened again
//! without the engine (the meshes are re-extracted from the TSDFs).
//!
//! The files and their checks are the engine's
//! [`session_file`](cns_edit_engine::edit::session_file) (one reader for the editor,
//! its crash recovery and the fuzz targets); this module maps them to and from the document.

use std::collections::HashSet;
use std::path::Path;
use std::sync::Arc;

use anyhow::{Context as _, Result, bail};
use cns_edit_engine::edit::session_file::{Manifest, ManifestEntry, read_tsdf, write_tsdf};
use cns_edit_engine::edit::{ShapeLatent, ShapeState};

use crate::document::{DocState, Document};
use crate::history::History;

pub use cns_edit_engine::edit::session_file::{MANIFEST_FILE, SESSION_EXTENSION};

/// Reads and checks the manifest of the session folder `dir` (its entries' labels, without
/// loading their files).
pub fn read_manifest(dir: &Path) -> Result<Manifest> {
    Ok(Manifest::load(dir)?)
}

/// Whether `path` names a session folder (by its extension).
pub fn is_session_path(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case(SESSION_EXTENSION))
}

/// Writes `doc` to the folder `dir` (created); refuses to replace an existing session unless
/// `overwrite`. Each file is written atomically, the manifest last.
pub fn save_session(doc: &Document, dir: &Path, overwrite: bool) -> Result<()> {
    if !overwrite && dir.exists() {
        bail!("{}: exists (confirm to replace it)", dir.display());
    }
    write_session(doc, dir, &mut HashSet::new())
}

/// Writes `doc` into the session folder `dir` (created): the files of every history state
/// whose id is not in `written` (named by the state's id, so a state's files never change),
/// then the manifest (atomically), then removes the state files no entry names any more.
/// `written` ends up holding exactly the states whose files are in the folder, so the
/// autosave writes only what changed since its last call. A crash at any point leaves a
/// folder whose manifest names only complete files.
pub fn write_session(doc: &Document, dir: &Path, written: &mut HashSet<u64>) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut entries = Vec::new();
    let mut named = HashSet::new();
    for entry in doc.history.entries() {
        let state = &entry.state;
        let fresh = !written.contains(&state.id);
        let tsdf = format!("s{}.tsdf", state.id);
        if fresh {
            write_tsdf(&dir.join(&tsdf), &state.volume)?;
        }
        named.insert(tsdf.clone());
        let (mut latent, mut model_n, mut model_tsdf) = (None, None, None);
        if let Some(shape) = &state.shape {
            let name = format!("s{}.cnslatent", state.id);
            if fresh {
                shape.latent.save_with(&dir.join(&name), true)?;
            }
            named.insert(name.clone());
            latent = Some(name);
            let name = format!("s{}.model.tsdf", state.id);
            if fresh {
                write_tsdf(&dir.join(&name), &shape.model_volume)?;
            }
            named.insert(name.clone());
            model_n = Some(shape.model_volume.n);
            model_tsdf = Some(name);
        }
        written.insert(state.id);
        entries.push(ManifestEntry {
            label: entry.label.clone(),
            n: state.volume.n,
            tsdf,
            latent,
            model_n,
            model_tsdf,
        });
    }
    let manifest = Manifest::new(
        doc.history.current_index(),
        doc.source.clone(),
        doc.frame,
        entries,
    );
    manifest.save(dir)?;
    // The files of states no longer in the history (and of older sessions saved here).
    let ids: HashSet<u64> = doc.history.entries().iter().map(|e| e.state.id).collect();
    written.retain(|id| ids.contains(id));
    for file in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let name = file?.file_name().to_string_lossy().into_owned();
        let ours = name.ends_with(".tsdf") || name.ends_with(".cnslatent");
        if ours && !named.contains(&name) {
            let _ = std::fs::remove_file(dir.join(&name));
        }
    }
    Ok(())
}

/// Reads a session written by [`save_session`] into a document (clean, at the saved entry).
pub fn load_session(dir: &Path) -> Result<Document> {
    let manifest = Manifest::load(dir)?;
    let mut history: Option<History<DocState>> = None;
    for entry in &manifest.entries {
        let volume = Arc::new(read_tsdf(&dir.join(&entry.tsdf), entry.n)?);
        let mut state = DocState::from_volume(volume);
        if let Some(name) = &entry.latent {
            let latent = ShapeLatent::load(&dir.join(name))?;
            // Sessions from before the exact shape held the model's decode as the TSDF.
            let model_volume = match (&entry.model_tsdf, entry.model_n) {
                (Some(file), Some(n)) => Arc::new(read_tsdf(&dir.join(file), n)?),
                _ => state.volume.clone(),
            };
            state = DocState::from_shape(ShapeState {
                latent,
                volume: state.volume,
                mesh: state.mesh,
                model_volume,
                denoising_error: None,
                shape_energy: None,
            });
        }
        match &mut history {
            None => history = Some(History::new(entry.label.clone(), state)),
            Some(h) => h.push(entry.label.clone(), state),
        }
    }
    let mut history = history.context("the manifest's entries are checked to be there")?;
    history.jump(manifest.current);
    Ok(Document::from_history(
        history,
        manifest.source,
        manifest.frame,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use cns_edit_engine::geometry::{CanonicalFrame, Volume};
    use glam::Vec3;
    use std::path::PathBuf;

    fn sphere(n: usize, radius: f32) -> Arc<Volume> {
        let proto = Volume::filled(n, 0.0);
        Arc::new(Volume::from_fn(n, |i, j, k| {
            (proto.cell_center(i, j, k).length() - radius).clamp(-0.1, 0.1)
        }))
    }

    #[test]
    fn round_trip_keeps_entries_and_the_present() {
        let mut history = History::new("Open", DocState::from_volume(sphere(16, 0.5)));
        history.push("Resize", DocState::from_volume(sphere(16, 0.7)));
        history.push("Delete", DocState::from_volume(sphere(16, 0.3)));
        history.undo();
        let frame = CanonicalFrame::from_bounds(Vec3::splat(1.0), Vec3::splat(3.0)).expect("frame");
        let doc = Document::from_history(history, Some(PathBuf::from("in.obj")), frame);
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("s.cnssession");
        assert!(is_session_path(&path));
        save_session(&doc, &path, false).expect("saves");
        assert!(
            save_session(&doc, &path, false).is_err(),
            "no silent overwrite"
        );
        save_session(&doc, &path, true).expect("replaces when asked");
        let back = load_session(&path).expect("loads");
        let labels: Vec<_> = back
            .history
            .entries()
            .iter()
            .map(|e| e.label.as_str())
            .collect();
        assert_eq!(labels, ["Open", "Resize", "Delete"]);
        assert_eq!(back.history.current_index(), 1);
        assert_eq!(*back.current().volume, *doc.current().volume);
        assert!(!back.current().mesh.is_empty());
        assert_eq!(back.frame, frame);
        assert_eq!(back.source.as_deref(), Some(Path::new("in.obj")));
        assert!(!back.is_dirty());
        // A damaged TSDF file is an error, not a panic.
        let first = format!("s{}.tsdf", doc.history.entries()[0].state.id);
        std::fs::write(path.join(first), [0u8; 7]).expect("damages");
        assert!(load_session(&path).is_err());
    }

    /// The autosave's incremental writes: a state's files are written once, the files of
    /// states that left the history are removed, and the folder always reopens as the
    /// document.
    #[test]
    fn incremental_writes_touch_only_what_changed() {
        let mut doc = Document::new(
            "Open",
            DocState::from_volume(sphere(8, 0.5)),
            None,
            CanonicalFrame::IDENTITY,
        );
        doc.history
            .push("Resize", DocState::from_volume(sphere(8, 0.7)));
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("a.cnssession");
        let mut written = HashSet::new();
        write_session(&doc, &path, &mut written).expect("first write");
        let first = path.join(format!("s{}.tsdf", doc.history.entries()[0].state.id));
        // Mark the first state's file: an incremental write must not rewrite it.
        std::fs::write(
            &first,
            bytemuck_bytes(&doc.history.entries()[0].state.volume),
        )
        .unwrap();
        let stamp = std::fs::metadata(&first).unwrap().modified().unwrap();
        std::thread::sleep(std::time::Duration::from_millis(20));
        doc.history.undo();
        doc.history
            .push("Delete", DocState::from_volume(sphere(8, 0.3)));
        write_session(&doc, &path, &mut written).expect("second write");
        assert_eq!(
            std::fs::metadata(&first).unwrap().modified().unwrap(),
            stamp
        );
        let mut files: Vec<String> = std::fs::read_dir(&path)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        files.sort();
        let ids: Vec<u64> = doc.history.entries().iter().map(|e| e.state.id).collect();
        let mut expected = vec!["session.json".to_string()];
        expected.extend(ids.iter().map(|id| format!("s{id}.tsdf")));
        expected.sort();
        assert_eq!(files, expected, "the undone Resize's file is gone");
        assert_eq!(written, ids.iter().copied().collect());
        let back = load_session(&path).expect("reopens");
        let labels: Vec<_> = back
            .history
            .entries()
            .iter()
            .map(|e| e.label.clone())
            .collect();
        assert_eq!(labels, ["Open", "Delete"]);
        assert_eq!(*back.current().volume, *doc.current().volume);
    }

    fn bytemuck_bytes(volume: &Volume) -> Vec<u8> {
        volume.data.iter().flat_map(|v| v.to_le_bytes()).collect()
    }
}
