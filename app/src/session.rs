//! Sessions: the whole document (every history entry's latent and TSDF, the present entry,
//! the source file and its frame) saved to a folder `NAME.cnssession/` and opened again
//! without the engine (the meshes are re-extracted from the TSDFs).
//!
//! Layout: `session.json` (format, version, entries with their labels and file names, the
//! present index, source path, frame) beside `NNN.tsdf` (the document's exact TSDF: `n^3`
//! little-endian f32, x-major like [`Volume::data`]), and when the entry is encoded
//! `NNN.cnslatent` (the latent) and `NNN.model.tsdf` (what it decodes to, the
//! reconstruction the next edit measures the model's change against).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context as _, Result, anyhow, bail};
use cns_edit_engine::edit::{ShapeLatent, ShapeState};
use cns_edit_engine::geometry::{CanonicalFrame, Volume, atomic::write_atomic};
use serde::{Deserialize, Serialize};

use crate::document::{DocState, Document};
use crate::history::History;

/// The folder extension of a session.
pub const SESSION_EXTENSION: &str = "cnssession";
const MANIFEST: &str = "session.json";
const FORMAT: &str = "cns-edit session";
const VERSION: u32 = 1;

#[derive(Serialize, Deserialize)]
struct Manifest {
    format: String,
    version: u32,
    current: usize,
    source: Option<PathBuf>,
    frame: CanonicalFrame,
    entries: Vec<ManifestEntry>,
}

#[derive(Serialize, Deserialize)]
struct ManifestEntry {
    label: String,
    n: usize,
    tsdf: String,
    latent: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    model_n: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    model_tsdf: Option<String>,
}

/// Writes a TSDF as raw little-endian f32.
fn write_tsdf(path: &Path, volume: &Volume) -> Result<()> {
    write_atomic(path, true, |w| {
        w.write_all(bytemuck::cast_slice(&volume.data))
    })?;
    Ok(())
}

/// Reads an `n^3` TSDF written by [`write_tsdf`].
fn read_tsdf(path: &Path, n: usize) -> Result<Volume> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let cells = n * n * n;
    if n == 0 || bytes.len() != 4 * cells {
        bail!(
            "{}: {} bytes, expected {}",
            path.display(),
            bytes.len(),
            4 * cells
        );
    }
    let data: Vec<f32> = bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    Ok(Volume { n, data })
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
    let manifest_path = dir.join(MANIFEST);
    if !overwrite && dir.exists() {
        bail!("{}: exists (confirm to replace it)", dir.display());
    }
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut entries = Vec::new();
    for (index, entry) in doc.history.entries().iter().enumerate() {
        let tsdf = format!("{index:03}.tsdf");
        let volume = &entry.state.volume;
        write_tsdf(&dir.join(&tsdf), volume)?;
        let (mut latent, mut model_n, mut model_tsdf) = (None, None, None);
        if let Some(shape) = &entry.state.shape {
            let name = format!("{index:03}.cnslatent");
            shape.latent.save_with(&dir.join(&name), true)?;
            latent = Some(name);
            let name = format!("{index:03}.model.tsdf");
            write_tsdf(&dir.join(&name), &shape.model_volume)?;
            model_n = Some(shape.model_volume.n);
            model_tsdf = Some(name);
        }
        entries.push(ManifestEntry {
            label: entry.label.clone(),
            n: volume.n,
            tsdf,
            latent,
            model_n,
            model_tsdf,
        });
    }
    let manifest = Manifest {
        format: FORMAT.into(),
        version: VERSION,
        current: doc.history.current_index(),
        source: doc.source.clone(),
        frame: doc.frame,
        entries,
    };
    let json = serde_json::to_vec_pretty(&manifest).context("encoding the session manifest")?;
    write_atomic(&manifest_path, true, |w| w.write_all(&json))?;
    Ok(())
}

/// Reads a session written by [`save_session`] into a document (clean, at the saved entry).
pub fn load_session(dir: &Path) -> Result<Document> {
    let manifest_path = dir.join(MANIFEST);
    let text = std::fs::read(&manifest_path)
        .with_context(|| format!("{}: not a session", manifest_path.display()))?;
    let manifest: Manifest = serde_json::from_slice(&text)
        .with_context(|| format!("{}: not a session manifest", manifest_path.display()))?;
    if manifest.format != FORMAT || manifest.version != VERSION {
        bail!(
            "{}: format {:?} version {} is not {FORMAT:?} version {VERSION}",
            manifest_path.display(),
            manifest.format,
            manifest.version
        );
    }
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
            });
        }
        match &mut history {
            None => history = Some(History::new(entry.label.clone(), state)),
            Some(h) => h.push(entry.label.clone(), state),
        }
    }
    let mut history =
        history.ok_or_else(|| anyhow!("{}: the session has no entries", dir.display()))?;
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
    use glam::Vec3;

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
        std::fs::write(path.join("000.tsdf"), [0u8; 7]).expect("damages");
        assert!(load_session(&path).is_err());
    }
}
