//! Crash recovery: while the document holds unsaved work, the editor keeps it as a session in
//! the user's data folder (`$XDG_DATA_HOME/cns-edit/recovery`, else
//! `~/.local/share/cns-edit/recovery`; `CNS_EDIT_RECOVERY_DIR` overrides it), rewritten after
//! every change to the history by a writer thread (only the new states' files, the manifest
//! last, so a crash mid-write leaves the previous autosave whole). A clean exit, or a
//! document with nothing unsaved, removes it. At the next start, an autosave whose editor is
//! gone (killed, crashed, the machine went down) is offered back.
//!
//! Each running editor writes its own folder `recovery-PID-NANOS.cnssession`, so two editors
//! never share one and a folder can be told to be orphaned: its process is not running
//! (or it is this process, but an earlier editor of it, as in the tests).

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use anyhow::{Context as _, Result};

use crate::document::Document;
use crate::session;

/// The environment variable that moves the recovery folder.
pub const RECOVERY_DIR_ENV: &str = "CNS_EDIT_RECOVERY_DIR";
const PREFIX: &str = "recovery-";

/// Where autosaves live: [`RECOVERY_DIR_ENV`], else the user's data folder; `None` when
/// neither it nor a home folder is known.
pub fn default_root() -> Option<PathBuf> {
    if let Some(dir) = std::env::var_os(RECOVERY_DIR_ENV) {
        return Some(PathBuf::from(dir));
    }
    let data = std::env::var_os("XDG_DATA_HOME")
        .map(PathBuf::from)
        .filter(|p| p.is_absolute())
        .or_else(|| std::env::var_os("HOME").map(|h| Path::new(&h).join(".local/share")))?;
    Some(data.join("cns-edit/recovery"))
}

/// What changed in a document, as the autosave sees it: the history's states, the present
/// one, and whether anything is unsaved.
#[derive(Clone, Debug, PartialEq, Eq)]
struct Signature {
    ids: Vec<u64>,
    current: usize,
    dirty: bool,
}

impl Signature {
    fn of(doc: &Document) -> Self {
        Self {
            ids: doc.history.entries().iter().map(|e| e.state.id).collect(),
            current: doc.history.current_index(),
            dirty: doc.is_dirty(),
        }
    }
}

/// What the writer thread is asked to do.
enum Job {
    /// Write this document (a cheap clone: the states are shared).
    Save(Box<Document>),
    /// Remove the autosave (nothing unsaved).
    Clear,
    /// Remove it and stop (a clean exit).
    Finish,
}

/// The writer's state, shared with the UI.
#[derive(Default)]
struct Status {
    /// Jobs sent and not yet done.
    pending: usize,
    /// The last write's failure, until the UI takes it.
    error: Option<String>,
}

/// The editor's autosave: [`Self::note`] the document every frame; it writes when the history
/// changed.
pub struct Autosaver {
    folder: PathBuf,
    jobs: Sender<Job>,
    status: Arc<Mutex<Status>>,
    last: Option<Signature>,
    writer: Option<JoinHandle<()>>,
}

impl Autosaver {
    /// Starts an autosave of this editor under `root` (created).
    pub fn start(root: &Path) -> Result<Self> {
        std::fs::create_dir_all(root)
            .with_context(|| format!("{}: cannot create the recovery folder", root.display()))?;
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        let folder = root.join(format!(
            "{PREFIX}{}-{nanos}.{}",
            std::process::id(),
            session::SESSION_EXTENSION
        ));
        let (jobs, inbox) = mpsc::channel();
        let status = Arc::new(Mutex::new(Status::default()));
        let writer = {
            let (folder, status) = (folder.clone(), status.clone());
            std::thread::Builder::new()
                .name("autosave".into())
                .spawn(move || write_loop(&folder, &inbox, &status))
                .context("starting the autosave thread")?
        };
        Ok(Self {
            folder,
            jobs,
            status,
            last: None,
            writer: Some(writer),
        })
    }

    /// This editor's autosave folder.
    pub fn folder(&self) -> &Path {
        &self.folder
    }

    /// Looks at the document: when its history changed since the last call, queues a write
    /// (or the removal of the autosave when nothing is unsaved).
    pub fn note(&mut self, doc: &Document) {
        let signature = Signature::of(doc);
        if self.last.as_ref() == Some(&signature) {
            return;
        }
        let job = if signature.dirty {
            Job::Save(Box::new(doc.clone()))
        } else {
            Job::Clear
        };
        self.last = Some(signature);
        self.send(job);
    }

    fn send(&self, job: Job) {
        self.lock().pending += 1;
        if self.jobs.send(job).is_err() {
            let mut status = self.lock();
            status.pending -= 1;
            status.error = Some("the autosave thread stopped".into());
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Status> {
        self.status.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Whether every queued write is done.
    pub fn is_idle(&self) -> bool {
        self.lock().pending == 0
    }

    /// The last write's failure, once.
    pub fn take_error(&self) -> Option<String> {
        self.lock().error.take()
    }

    /// A clean exit: removes the autosave and waits for the writer.
    pub fn finish(mut self) {
        self.send(Job::Finish);
        if let Some(writer) = self.writer.take() {
            let _ = writer.join();
        }
    }
}

/// The writer thread: the newest job wins (older queued saves are skipped).
fn write_loop(folder: &Path, inbox: &Receiver<Job>, status: &Mutex<Status>) {
    let mut written = HashSet::new();
    while let Ok(mut job) = inbox.recv() {
        let mut done = 1;
        while let Ok(next) = inbox.try_recv() {
            job = next;
            done += 1;
        }
        let result = match &job {
            Job::Save(doc) => session::write_session(doc, folder, &mut written),
            Job::Clear | Job::Finish => {
                written.clear();
                remove(folder)
            }
        };
        let mut s = status.lock().unwrap_or_else(|e| e.into_inner());
        s.pending = s.pending.saturating_sub(done);
        if let Err(e) = result {
            tracing::warn!("autosave: {e:#}");
            s.error = Some(format!("Autosave failed: {e:#}"));
        }
        drop(s);
        if matches!(job, Job::Finish) {
            return;
        }
    }
}

/// Removes an autosave folder (none is fine).
fn remove(folder: &Path) -> Result<()> {
    match std::fs::remove_dir_all(folder) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(e).with_context(|| format!("removing {}", folder.display())),
    }
}

/// An autosave left by an editor that is gone.
#[derive(Clone, Debug, PartialEq)]
pub struct Recoverable {
    /// Its folder.
    pub folder: PathBuf,
    /// When it was last written.
    pub modified: std::time::SystemTime,
    /// Its history's labels, oldest first.
    pub labels: Vec<String>,
}

/// The newest autosave under `root` whose editor is gone and whose manifest reads, other
/// than `own` (this editor's folder).
pub fn find_recoverable(root: &Path, own: Option<&Path>) -> Option<Recoverable> {
    let entries = std::fs::read_dir(root).ok()?;
    let mut found: Vec<Recoverable> = entries
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| Some(p.as_path()) != own && orphaned(p))
        .filter_map(|folder| {
            let manifest = session::read_manifest(&folder).ok()?;
            let modified = std::fs::metadata(folder.join(session::MANIFEST_FILE))
                .and_then(|m| m.modified())
                .ok()?;
            Some(Recoverable {
                labels: manifest.entries.iter().map(|e| e.label.clone()).collect(),
                folder,
                modified,
            })
        })
        .collect();
    found.sort_by_key(|r| r.modified);
    found.pop()
}

/// Whether `folder` is an autosave whose editor is not running.
fn orphaned(folder: &Path) -> bool {
    let Some(name) = folder.file_name().and_then(|n| n.to_str()) else {
        return false;
    };
    let Some(pid) = name
        .strip_prefix(PREFIX)
        .and_then(|rest| rest.split('-').next())
        .and_then(|pid| pid.parse::<u32>().ok())
    else {
        return false;
    };
    if pid == std::process::id() {
        return true; // an earlier editor of this process (its own folder is `own`)
    }
    match cns_edit_engine::geometry::atomic::process_running(pid) {
        Some(running) => !running,
        // Unknowable: another editor's folder is only offered back once it is a day old.
        None => std::fs::metadata(folder)
            .and_then(|m| m.modified())
            .ok()
            .and_then(|t| t.elapsed().ok())
            .is_some_and(|age| age > std::time::Duration::from_secs(86_400)),
    }
}

/// Removes a recoverable autosave the user restored or declined.
pub fn discard(folder: &Path) -> Result<()> {
    remove(folder)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::document::DocState;
    use cns_edit_engine::geometry::{CanonicalFrame, Volume};

    fn doc() -> Document {
        let volume = Arc::new(Volume::from_fn(8, |i, _, _| i as f32 * 0.01 - 0.03));
        Document::new(
            "Open",
            DocState::from_volume(volume),
            None,
            CanonicalFrame::IDENTITY,
        )
    }

    fn wait(saver: &Autosaver) {
        for _ in 0..500 {
            if saver.is_idle() {
                return;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        panic!("the autosave did not finish");
    }

    #[test]
    fn unsaved_work_is_kept_until_a_clean_exit() {
        let root = tempfile::tempdir().expect("temp dir");
        let mut saver = Autosaver::start(root.path()).expect("starts");
        let mut doc = doc();
        saver.note(&doc);
        wait(&saver);
        assert!(!saver.folder().exists(), "nothing unsaved, nothing written");
        let volume = Arc::new(Volume::filled(8, 0.05));
        doc.history.push("Delete", DocState::from_volume(volume));
        saver.note(&doc);
        wait(&saver);
        assert!(saver.folder().join(session::MANIFEST_FILE).is_file());
        assert!(saver.take_error().is_none());
        // While this editor runs its folder is not offered; an earlier one's would be.
        assert!(find_recoverable(root.path(), Some(saver.folder())).is_none());
        let found = find_recoverable(root.path(), None).expect("offered after a crash");
        assert_eq!(found.labels, ["Open", "Delete"]);
        assert_eq!(found.folder, saver.folder());
        // Saving the document (clean again) removes it; so does a clean exit.
        doc.mark_saved();
        saver.note(&doc);
        wait(&saver);
        assert!(!saver.folder().exists());
        doc.history.undo();
        saver.note(&doc);
        wait(&saver);
        let folder = saver.folder().to_path_buf();
        assert!(folder.exists());
        saver.finish();
        assert!(!folder.exists());
    }

    #[test]
    fn other_folders_are_not_ours() {
        let root = tempfile::tempdir().expect("temp dir");
        for name in [
            "notes",
            "recovery-x-1.cnssession",
            "recovery-4000000000-1.cnssession",
        ] {
            std::fs::create_dir(root.path().join(name)).expect("dir");
        }
        // The orphan has no manifest: not offered either.
        assert!(find_recoverable(root.path(), None).is_none());
        assert!(orphaned(
            &root.path().join("recovery-4000000000-1.cnssession")
        ));
        assert!(!orphaned(&root.path().join("recovery-x-1.cnssession")));
        assert!(!orphaned(&root.path().join("notes")));
    }
}
