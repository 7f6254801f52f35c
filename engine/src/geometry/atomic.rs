//! Atomic file writes: all of the new file or none of it.
//!
//! [`write_atomic`] writes into a temporary file in the target's directory, flushes and
//! `fsync`s it, then moves it over the target in one `rename` (or, when overwriting is not
//! allowed, links it into place with `hard_link`, which fails instead of replacing a file that
//! appeared meanwhile). A reader therefore sees either the old file or the complete new one, and
//! a failed or panicking writer leaves the old file untouched and no temporary file behind.

use crate::{Error, Result};
use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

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
        self.path = None;
        Ok(())
    }
}

impl Drop for TempGuard {
    fn drop(&mut self) {
        if let Some(path) = self.path.take() {
            let _ = fs::remove_file(path);
        }
    }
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
    static COUNTER: AtomicU64 = AtomicU64::new(0);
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
            Ok(file) => return Ok((temp_path, file)),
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
            Error::Io { path: p, source } => {
                assert_eq!(p, &path);
                assert!(source.to_string().contains("disk on fire"));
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
}
