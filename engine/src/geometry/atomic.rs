//! Atomic file writes: all of the new file or none of it.
//!
//! [`write_atomic`] writes into a temporary file in the target's directory, flushes and
//! `fsync`s it, then moves it over the target in one `rename` (or, when overwriting is not
//! allowed, links it into place with `hard_link`, which fails instead of replacing a file that
//! appeared meanwhile). A reader therefore sees either the old file or the complete new one, and
//! a failed or panicking writer leaves the old file untouched and no temporary file behind.
//!
//! [`write_pair`] commits two related files (an edit's mesh and its latent) together: both
//! are written to temporary files and synced, then a journal naming the renames is written
//! (atomically), then the renames run and the journal is removed. A failure or a kill before
//! the journal leaves the old pair (the temporaries are removed then or at the next write); one
//! after it leaves a journal that [`recover`] rolls forward to the new pair. [`recover`] runs
//! before every paired write into a folder and before a latent is read, and also removes the
//! temporary files of ours that a killed process left behind.

use crate::{Error, Result};
use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

/// The temporary files this process is writing now (never stale, whatever their age).
static IN_FLIGHT: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

/// The extension of a paired write's journal (`.NAME.PID.N.pair`).
const JOURNAL_EXTENSION: &str = "pair";

/// Writes a file atomically through `write`.
///
/// Refuses with [`Error::Exists`] when `path` exists and `overwrite` is false. The data goes
/// to a temporary file next to `path` (same directory, so the final rename never crosses file
/// systems), which is flushed, synced and renamed onto `path`. On any error, including one
/// returned by `write` or a panic inside it, the temporary file is removed and an existing
/// file at `path` is left as it was. Errors are reported against `path`.
pub fn write_atomic(
    path: &Path,
    overwrite: bool,
    write: impl FnOnce(&mut dyn Write) -> io::Result<()>,
) -> Result<()> {
    if !overwrite && fs::symlink_metadata(path).is_ok() {
        return Err(Error::Exists {
            path: path.to_path_buf(),
        });
    }
    let io_err = |e| Error::io(path, e);
    // What killed writers of ours left in this folder goes first.
    recover(parent_dir(path));
    let (temp_path, file) = create_temp(path).map_err(io_err)?;
    let guard = TempGuard {
        path: Some(temp_path),
    };
    let mut out = BufWriter::new(file);
    write(&mut out).map_err(io_err)?;
    let file = out.into_inner().map_err(|e| io_err(e.into_error()))?;
    file.sync_all().map_err(io_err)?;
    drop(file);
    guard.commit(path, overwrite)?;
    sync_parent(path);
    Ok(())
}

/// Removes the temporary file on drop unless it was moved into place.
struct TempGuard {
    path: Option<PathBuf>,
}

impl TempGuard {
    /// Moves the temporary file to `target`.
    fn commit(mut self, target: &Path, overwrite: bool) -> Result<()> {
        let Some(temp) = self.path.as_deref() else {
            return Ok(());
        };
        if overwrite {
            fs::rename(temp, target).map_err(|e| Error::io(target, e))?;
        } else {
            // `hard_link` fails if `target` appeared since the check above, where `rename`
            // would silently replace it. Fall back to check + rename on file systems without
            // hard links.
            match fs::hard_link(temp, target) {
                Ok(()) => {
                    // The guard removes the temporary name on drop.
                    return Ok(());
                }
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists => {
                    return Err(Error::Exists {
                        path: target.to_path_buf(),
                    });
                }
                Err(_) => {
                    if fs::symlink_metadata(target).is_ok() {
                        return Err(Error::Exists {
                            path: target.to_path_buf(),
                        });
                    }
                    fs::rename(temp, target).map_err(|e| Error::io(target, e))?;
                }
            }
        }
        if let Some(temp) = self.path.take() {
            in_flight(&temp, false);
        }
        Ok(())
    }
}

impl Drop for TempGuard {
    fn drop(&mut self) {
        if let Some(path) = self.path.take() {
            let _ = fs::remove_file(&path);
            in_flight(&path, false);
        }
    }
}

/// Marks `temp` as being written by this process (or no longer).
fn in_flight(temp: &Path, writing: bool) {
    let mut list = IN_FLIGHT.lock().unwrap_or_else(|e| e.into_inner());
    if writing {
        list.push(temp.to_path_buf());
    } else {
        list.retain(|p| p != temp);
    }
}

/// Checks that files can be created in the folder `dir` (by creating and removing a
/// temporary file there), so a command can refuse before its work rather than after.
pub fn check_writable(dir: &Path) -> Result<()> {
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    let (temp, file) = create_temp(&dir.join("write-check")).map_err(|e| Error::io(dir, e))?;
    drop(file);
    let _ = fs::remove_file(&temp);
    in_flight(&temp, false);
    Ok(())
}

/// The points of a paired write, in order (for the tests that stop it at each one).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum PairStep {
    /// The temporary file of part `i` is written and synced.
    Written(usize),
    /// The journal is in place: from here on the new pair is committed.
    Journal,
    /// Part `i` is renamed into place.
    Renamed(usize),
    /// The journal is removed: done.
    Done,
}

/// What a paired write does at a [`PairStep`]: go on, fail there (as a full disk would: the
/// error path runs), or stop dead there (as a kill would: nothing more runs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(not(test), allow(dead_code))] // `Fail` and `Kill` are the tests' points
enum PairFlow {
    Go,
    Fail,
    Kill,
}

/// Writes two related files together: afterwards both are new, or (on an error, or a kill
/// before the commit point) both are as they were; see the module docs for the protocol.
/// `parts` are `(path, bytes)`, both in one folder, renamed in the given order (put the file
/// that points at the other first: the latent before its mesh). Refuses with
/// [`Error::Exists`] when either exists and `overwrite` is false, and with an I/O error when
/// either is a directory, before writing anything.
pub fn write_pair(parts: [(&Path, &[u8]); 2], overwrite: bool) -> Result<()> {
    write_pair_at(parts, overwrite, &mut |_| PairFlow::Go)
}

fn write_pair_at(
    parts: [(&Path, &[u8]); 2],
    overwrite: bool,
    at: &mut dyn FnMut(PairStep) -> PairFlow,
) -> Result<()> {
    let dir = parent_dir(parts[0].0);
    if parent_dir(parts[1].0) != dir {
        return Err(Error::Invalid(format!(
            "{} and {} must be in one folder to be written as a pair",
            parts[0].0.display(),
            parts[1].0.display()
        )));
    }
    for (path, _) in parts {
        match fs::symlink_metadata(path) {
            Ok(_) if !overwrite => {
                return Err(Error::Exists {
                    path: path.to_path_buf(),
                });
            }
            Ok(meta) if meta.is_dir() => {
                return Err(Error::io(
                    path,
                    io::Error::new(io::ErrorKind::IsADirectory, "a folder is in the way"),
                ));
            }
            _ => {}
        }
    }
    recover(dir);
    let injected = |step: PairStep| Error::io(dir, io::Error::other(format!("failed at {step:?}")));
    // 1. Both temporaries, complete and synced.
    let mut temps: Vec<PathBuf> = Vec::new();
    let discard = |temps: &[PathBuf]| {
        for t in temps {
            let _ = fs::remove_file(t);
            in_flight(t, false);
        }
    };
    for (i, (path, bytes)) in parts.iter().enumerate() {
        let written = create_temp(path).and_then(|(temp, file)| {
            temps.push(temp);
            let mut out = BufWriter::new(file);
            out.write_all(bytes)?;
            out.into_inner().map_err(|e| e.into_error())?.sync_all()
        });
        if let Err(e) = written {
            discard(&temps);
            return Err(Error::io(path, e));
        }
        match at(PairStep::Written(i)) {
            PairFlow::Go => {}
            PairFlow::Fail => {
                discard(&temps);
                return Err(injected(PairStep::Written(i)));
            }
            PairFlow::Kill => return Err(killed(&temps)),
        }
    }
    // 2. The journal: the commit point.
    let journal = Journal {
        renames: temps
            .iter()
            .zip(parts)
            .map(|(temp, (path, _))| (file_name(temp), file_name(path)))
            .collect(),
    };
    let journal_path = dir.join(format!(
        ".{}.{}.{}.{JOURNAL_EXTENSION}",
        file_name(parts[0].0),
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let json = serde_json::to_vec(&journal).map_err(|e| Error::io(&journal_path, e.into()))?;
    if let Err(e) = write_atomic(&journal_path, false, |w| w.write_all(&json)) {
        discard(&temps);
        return Err(e);
    }
    sync_parent(&journal_path);
    // From here on the temporaries belong to the journal (recovery may finish them).
    for t in &temps {
        in_flight(t, false);
    }
    match at(PairStep::Journal) {
        PairFlow::Go => {}
        PairFlow::Fail => return Err(finish_after_failure(dir, PairStep::Journal)),
        PairFlow::Kill => return Err(killed(&[])),
    }
    // 3. The renames, then the journal goes.
    for (i, (temp, (path, _))) in temps.iter().zip(parts).enumerate() {
        if let Err(e) = fs::rename(temp, path) {
            tracing::warn!(
                "{}: {e}; the next write here completes the pair",
                path.display()
            );
            return Err(finish_after_failure(dir, PairStep::Renamed(i)));
        }
        match at(PairStep::Renamed(i)) {
            PairFlow::Go => {}
            PairFlow::Fail => return Err(finish_after_failure(dir, PairStep::Renamed(i))),
            PairFlow::Kill => return Err(killed(&[])),
        }
    }
    sync_parent(parts[0].0);
    fs::remove_file(&journal_path).map_err(|e| Error::io(&journal_path, e))?;
    sync_parent(&journal_path);
    match at(PairStep::Done) {
        PairFlow::Kill => Err(killed(&[])),
        _ => Ok(()),
    }
}

/// A counter shared by the temporary and journal names of this process.
static COUNTER: AtomicU64 = AtomicU64::new(0);

/// A paired write's journal: the renames that commit it, as file names in its folder.
#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Journal {
    renames: Vec<(String, String)>,
}

/// The error a simulated kill returns (its temporaries are left, as a real kill leaves them,
/// and no longer in flight: the process that wrote them is "gone").
fn killed(temps: &[PathBuf]) -> Error {
    for t in temps {
        in_flight(t, false);
    }
    Error::Invalid("killed (test)".into())
}

/// After a failure past the commit point: tries to complete the pair now and says where it is.
fn finish_after_failure(dir: &Path, step: PairStep) -> Error {
    recover(dir);
    Error::io(
        dir,
        io::Error::other(format!(
            "the paired write failed at {step:?} after its commit point; it was completed \
             from its journal where the folder allowed (the next write here finishes it)"
        )),
    )
}

/// A path's file name as a string (lossy).
fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// Brings the folder `dir` to a clean state after writers of ours were killed: every paired
/// write whose journal is there is rolled forward (its renames done, the journal removed), and
/// temporary files of ours whose writer is gone are removed. Best effort and quiet: a folder
/// that cannot be read or changed is left as it is (with a log line).
pub fn recover(dir: &Path) {
    let Ok(entries) = fs::read_dir(dir) else {
        return;
    };
    let names: Vec<String> = entries
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    for name in names
        .iter()
        .filter(|n| is_ours(n, JOURNAL_EXTENSION).is_some())
    {
        let journal_path = dir.join(name);
        let journal: Option<Journal> = fs::read(&journal_path)
            .ok()
            .and_then(|bytes| serde_json::from_slice(&bytes).ok());
        let Some(journal) = journal else {
            tracing::warn!("{}: unreadable journal, left alone", journal_path.display());
            continue;
        };
        let plain = |n: &str| !n.is_empty() && !n.contains(['/', '\\']) && n != "..";
        let mut done = true;
        for (temp, target) in &journal.renames {
            if !(plain(temp) && plain(target)) {
                done = false;
                continue;
            }
            let temp = dir.join(temp);
            if temp.exists()
                && let Err(e) = fs::rename(&temp, dir.join(target))
            {
                tracing::warn!("{}: completing a paired write: {e}", temp.display());
                done = false;
            }
        }
        if done {
            sync_parent(&journal_path);
            let _ = fs::remove_file(&journal_path);
            tracing::info!("{}: completed an interrupted paired write", dir.display());
        }
    }
    let in_flight = IN_FLIGHT.lock().unwrap_or_else(|e| e.into_inner()).clone();
    for name in &names {
        let Some(pid) = is_ours(name, "tmp") else {
            continue;
        };
        let path = dir.join(name);
        if in_flight.contains(&path) || writer_alive(pid) {
            continue;
        }
        if fs::remove_file(&path).is_ok() {
            tracing::info!("{}: removed a stale temporary file", path.display());
        }
    }
}

/// The writer's pid when `name` is one of our temporary names (`.NAME.PID.N.EXT`).
fn is_ours(name: &str, ext: &str) -> Option<u32> {
    let rest = name
        .strip_prefix('.')?
        .strip_suffix(ext)?
        .strip_suffix('.')?;
    let mut parts = rest.rsplitn(3, '.');
    let n = parts.next()?;
    let pid = parts.next()?;
    let base = parts.next()?;
    (!base.is_empty() && n.bytes().all(|b| b.is_ascii_digit()))
        .then(|| pid.parse().ok())
        .flatten()
}

/// Whether process `pid` may still be writing: our own process is not (its live temporaries
/// are in [`IN_FLIGHT`]), another is while it runs (`/proc` on Linux; where there is no
/// `/proc` every other writer is assumed alive and its files are left).
fn writer_alive(pid: u32) -> bool {
    pid != std::process::id() && process_running(pid).unwrap_or(true)
}

/// Whether process `pid` is running, from `/proc` (Linux); `None` where that cannot be told.
/// The one liveness test of the writers of ours (temporaries here, the editor's autosaves).
pub fn process_running(pid: u32) -> Option<bool> {
    let proc = Path::new("/proc");
    proc.is_dir().then(|| proc.join(pid.to_string()).exists())
}

/// The directory `path` lives in (`.` for a bare file name).
fn parent_dir(path: &Path) -> &Path {
    match path.parent() {
        Some(dir) if !dir.as_os_str().is_empty() => dir,
        _ => Path::new("."),
    }
}

/// Creates a fresh, uniquely named temporary file next to `path`.
fn create_temp(path: &Path) -> io::Result<(PathBuf, File)> {
    let name = path
        .file_name()
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "path has no file name"))?;
    let dir = parent_dir(path);
    loop {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let mut temp_name = std::ffi::OsString::from(".");
        temp_name.push(name);
        temp_name.push(format!(".{}.{n}.tmp", std::process::id()));
        let temp_path = dir.join(temp_name);
        match OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&temp_path)
        {
            Ok(file) => {
                in_flight(&temp_path, true);
                return Ok((temp_path, file));
            }
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e),
        }
    }
}

/// Best effort: makes the rename durable by syncing the directory (Unix only).
fn sync_parent(path: &Path) {
    #[cfg(unix)]
    if let Ok(dir) = File::open(parent_dir(path)) {
        let _ = dir.sync_all();
    }
    #[cfg(not(unix))]
    let _ = path;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entries(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    }

    #[test]
    fn writes_new_file_without_leftovers() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.txt");
        write_atomic(&path, false, |w| w.write_all(b"hello")).unwrap();
        assert_eq!(fs::read(&path).unwrap(), b"hello");
        assert_eq!(entries(dir.path()), ["out.txt"]);
    }

    #[test]
    fn refuses_existing_file_without_overwrite() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.txt");
        fs::write(&path, b"old").unwrap();
        let mut called = false;
        let err = write_atomic(&path, false, |w| {
            called = true;
            w.write_all(b"new")
        })
        .unwrap_err();
        assert!(
            matches!(err, Error::Exists { path: ref p } if p == &path),
            "{err}"
        );
        assert!(!called, "the writer must not run when refusing");
        assert_eq!(fs::read(&path).unwrap(), b"old");
        assert_eq!(entries(dir.path()), ["out.txt"]);
    }

    #[test]
    fn overwrites_existing_file_when_allowed() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.txt");
        fs::write(&path, b"old contents that are longer").unwrap();
        write_atomic(&path, true, |w| w.write_all(b"new")).unwrap();
        assert_eq!(fs::read(&path).unwrap(), b"new");
        assert_eq!(entries(dir.path()), ["out.txt"]);
    }

    #[test]
    fn writer_error_keeps_old_file_and_removes_temp() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.txt");
        fs::write(&path, b"old").unwrap();
        let err = write_atomic(&path, true, |w| {
            w.write_all(b"partial")?;
            Err(io::Error::other("disk on fire"))
        })
        .unwrap_err();
        match &err {
            Error::Io { path: p, error } => {
                assert_eq!(p, &path);
                assert!(error.to_string().contains("disk on fire"));
            }
            other => panic!("unexpected error {other}"),
        }
        assert_eq!(fs::read(&path).unwrap(), b"old");
        assert_eq!(entries(dir.path()), ["out.txt"]);
    }

    #[test]
    fn writer_error_on_new_file_leaves_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.txt");
        write_atomic(&path, false, |_| Err(io::Error::other("nope"))).unwrap_err();
        assert!(entries(dir.path()).is_empty());
    }

    #[test]
    fn panicking_writer_removes_temp() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.txt");
        fs::write(&path, b"old").unwrap();
        let result = std::panic::catch_unwind(|| {
            let _ = write_atomic(&path, true, |w| {
                w.write_all(b"partial")?;
                panic!("writer panicked");
            });
        });
        assert!(result.is_err());
        assert_eq!(fs::read(&path).unwrap(), b"old");
        assert_eq!(entries(dir.path()), ["out.txt"]);
    }

    #[test]
    fn missing_directory_is_an_io_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("no/such/dir/out.txt");
        let err = write_atomic(&path, false, |w| w.write_all(b"x")).unwrap_err();
        assert!(matches!(err, Error::Io { .. }), "{err}");
        assert!(entries(dir.path()).is_empty());
    }

    #[test]
    fn rename_failure_keeps_target_and_removes_temp() {
        // A directory at the target path makes the final rename fail.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("target");
        fs::create_dir(&path).unwrap();
        fs::write(path.join("inner"), b"keep").unwrap();
        let err = write_atomic(&path, true, |w| w.write_all(b"x")).unwrap_err();
        assert!(matches!(err, Error::Io { .. }), "{err}");
        assert_eq!(fs::read(path.join("inner")).unwrap(), b"keep");
        assert_eq!(entries(dir.path()), ["target"]);
    }

    #[test]
    fn large_writes_arrive_complete() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("big.bin");
        let data: Vec<u8> = (0..1_000_000u32).map(|i| (i * 7 % 251) as u8).collect();
        write_atomic(&path, false, |w| {
            for chunk in data.chunks(1000) {
                w.write_all(chunk)?;
            }
            Ok(())
        })
        .unwrap();
        assert_eq!(fs::read(&path).unwrap(), data);
    }

    /// The two files of a pair and everything else in the folder.
    fn pair_state(dir: &Path) -> (Option<Vec<u8>>, Option<Vec<u8>>, Vec<String>) {
        let read = |n: &str| fs::read(dir.join(n)).ok();
        let others = entries(dir)
            .into_iter()
            .filter(|n| n != "out.glb" && n != "out.cnslatent")
            .collect();
        (read("out.cnslatent"), read("out.glb"), others)
    }

    fn parts<'a>(dir: &'a Path, latent: &'a [u8], mesh: &'a [u8]) -> [(PathBuf, &'a [u8]); 2] {
        [
            (dir.join("out.cnslatent"), latent),
            (dir.join("out.glb"), mesh),
        ]
    }

    fn write_at(
        dir: &Path,
        latent: &[u8],
        mesh: &[u8],
        at: &mut dyn FnMut(PairStep) -> PairFlow,
    ) -> Result<()> {
        let [(a, x), (b, y)] = parts(dir, latent, mesh);
        write_pair_at([(&a, x), (&b, y)], true, at)
    }

    const STEPS: [PairStep; 6] = [
        PairStep::Written(0),
        PairStep::Written(1),
        PairStep::Journal,
        PairStep::Renamed(0),
        PairStep::Renamed(1),
        PairStep::Done,
    ];

    #[test]
    fn a_pair_is_written_whole() {
        let dir = tempfile::tempdir().unwrap();
        write_at(dir.path(), b"latent", b"mesh", &mut |_| PairFlow::Go).unwrap();
        let (latent, mesh, others) = pair_state(dir.path());
        assert_eq!(latent.as_deref(), Some(&b"latent"[..]));
        assert_eq!(mesh.as_deref(), Some(&b"mesh"[..]));
        assert!(others.is_empty(), "{others:?}");
        let [(a, x), (b, y)] = parts(dir.path(), b"2", b"2");
        let e = write_pair([(&a, x), (&b, y)], false).unwrap_err();
        assert!(matches!(e, Error::Exists { .. }), "{e}");
        assert_eq!(pair_state(dir.path()).0.as_deref(), Some(&b"latent"[..]));
    }

    /// Stops a paired write at every step with `flow`, runs the next write's recovery, and
    /// checks the folder holds the old pair before the commit point (the journal) and the new
    /// pair from it on, never a mix, with nothing left over.
    fn stop_at_every_step(flow: PairFlow) {
        for (k, &step) in STEPS.iter().enumerate() {
            let dir = tempfile::tempdir().unwrap();
            write_at(dir.path(), b"old latent", b"old mesh", &mut |_| {
                PairFlow::Go
            })
            .unwrap();
            let at = |s: PairStep| if s == step { flow } else { PairFlow::Go };
            let result = write_at(dir.path(), b"new latent", b"new mesh", &mut |s| at(s));
            recover(dir.path());
            let (latent, mesh, others) = pair_state(dir.path());
            let pair = (latent.unwrap(), mesh.unwrap());
            if k < 2 {
                assert!(result.is_err(), "{flow:?} at {step:?}");
                assert_eq!(
                    pair,
                    (b"old latent".to_vec(), b"old mesh".to_vec()),
                    "{step:?}"
                );
            } else {
                assert_eq!(
                    pair,
                    (b"new latent".to_vec(), b"new mesh".to_vec()),
                    "{step:?}"
                );
            }
            assert!(others.is_empty(), "{flow:?} at {step:?}: left {others:?}");
        }
    }

    /// A kill at every point of the write (nothing more runs, the temporaries stay), then the
    /// next write's recovery.
    #[test]
    fn a_kill_at_any_point_leaves_the_old_pair_or_the_new() {
        stop_at_every_step(PairFlow::Kill);
    }

    /// A failure at every point (the error path runs: it removes the temporaries before the
    /// commit point and completes the pair from its journal after it).
    #[test]
    fn a_failure_at_any_point_leaves_the_old_pair_or_the_new() {
        stop_at_every_step(PairFlow::Fail);
    }

    #[test]
    fn a_folder_in_the_way_fails_before_anything_is_written() {
        let dir = tempfile::tempdir().unwrap();
        fs::write(dir.path().join("out.glb"), b"old mesh").unwrap();
        fs::create_dir(dir.path().join("out.cnslatent")).unwrap();
        let e = write_at(dir.path(), b"latent", b"mesh", &mut |_| PairFlow::Go).unwrap_err();
        assert!(e.to_string().contains("out.cnslatent"), "{e}");
        assert_eq!(fs::read(dir.path().join("out.glb")).unwrap(), b"old mesh");
        assert_eq!(entries(dir.path()), ["out.cnslatent", "out.glb"]);
    }

    #[test]
    fn stale_temporaries_are_removed_and_live_ones_kept() {
        let dir = tempfile::tempdir().unwrap();
        // A writer that is gone (no such pid), and one of this process still writing.
        let stale = dir.path().join(".out.glb.4000000000.3.tmp");
        fs::write(&stale, b"partial").unwrap();
        let (live, _file) = create_temp(&dir.path().join("out.glb")).unwrap();
        // Files that merely look alike are not ours to remove.
        fs::write(dir.path().join(".hidden.tmp"), b"keep").unwrap();
        fs::write(dir.path().join("notes.1.2.tmp"), b"keep").unwrap();
        recover(dir.path());
        assert!(!stale.exists());
        assert!(live.exists());
        assert!(dir.path().join(".hidden.tmp").exists());
        assert!(dir.path().join("notes.1.2.tmp").exists());
        in_flight(&live, false);
    }
}
