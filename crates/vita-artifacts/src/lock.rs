//! An exclusive lock on an output folder, so that two processes never write one store,
//! training run or world at the same time.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// Name of the lock file inside a locked folder.
pub const LOCK_FILE: &str = ".vita.lock";

/// An exclusive OS lock on a folder, held until dropped.
///
/// The lock is the operating system's (`flock` on Unix, `LockFileEx` on Windows), so it is
/// released when the process ends, however it ends: a folder left by a crash or `kill -9` is
/// free again for the next writer, which resumes it. The lock file says who holds it
/// (process id, host, command line, start time), so the refusal can name the holder.
///
/// [`FolderLock::acquire`] locks a folder that is written in place (a store, a training
/// run) through its own [`LOCK_FILE`], which stays. [`FolderLock::acquire_beside`] locks a
/// folder that is built whole elsewhere and renamed into place, through a file beside it
/// that is removed when the lock is dropped.
///
/// ```
/// use vita_artifacts::FolderLock;
///
/// let dir = tempfile::tempdir()?;
/// let held = FolderLock::acquire(dir.path())?;
/// // A second writer of the same folder is refused at once, naming the holder.
/// let err = FolderLock::acquire(dir.path()).unwrap_err();
/// assert!(err.to_string().contains("in use by process"), "{err}");
/// drop(held);
/// FolderLock::acquire(dir.path())?;
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Debug)]
pub struct FolderLock {
    dir: PathBuf,
    path: PathBuf,
    remove: bool,
    // Held open: closing the file releases the lock.
    file: Option<File>,
}

impl Drop for FolderLock {
    fn drop(&mut self) {
        // Removed while still held, so no one can take the old file's lock in between.
        if self.remove {
            let _ = std::fs::remove_file(&self.path);
        }
        self.file.take();
    }
}

impl FolderLock {
    /// Takes the lock on `dir` (created if missing) through `dir/`[`LOCK_FILE`], or fails at
    /// once with [`Error::Locked`] naming the process that holds it.
    pub fn acquire(dir: &Path) -> Result<FolderLock> {
        crate::atomic::create_output_dir(dir)?;
        FolderLock::take(dir, dir.join(LOCK_FILE), false)
    }

    /// Takes the lock on the folder `out` (which need not exist) through `.<name>.vita.lock`
    /// beside it, removed again on drop; fails at once with [`Error::Locked`] naming the
    /// holder. For folders built whole and renamed into place.
    pub fn acquire_beside(out: &Path) -> Result<FolderLock> {
        let parent = crate::atomic::parent(out);
        std::fs::create_dir_all(parent).map_err(|source| Error::Io {
            path: parent.to_path_buf(),
            source,
        })?;
        let name = out.file_name().and_then(|n| n.to_str()).unwrap_or("folder");
        FolderLock::take(out, parent.join(format!(".{name}.vita.lock")), true)
    }

    fn take(dir: &Path, path: PathBuf, remove: bool) -> Result<FolderLock> {
        let io = |source| Error::Io {
            path: path.clone(),
            source,
        };
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io)?;
        match file.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                let mut holder = String::new();
                // Best effort: the holder may be writing it this very moment.
                let _ = file.read_to_string(&mut holder);
                return Err(Error::Locked {
                    dir: dir.to_path_buf(),
                    holder: describe(&holder),
                });
            }
            Err(TryLockError::Error(source)) => return Err(io(source)),
        }
        let record = serde_json::json!({
            "pid": std::process::id(),
            "host": hostname(),
            "command": command_line(),
            "started_unix_s": std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0),
        });
        file.set_len(0).map_err(io)?;
        file.seek(SeekFrom::Start(0)).map_err(io)?;
        writeln!(file, "{record}").map_err(io)?;
        file.flush().map_err(io)?;
        Ok(FolderLock {
            dir: dir.to_path_buf(),
            path,
            remove,
            file: Some(file),
        })
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The locked folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }
}

/// This process's command line (program name without its folder), cut at 200 characters.
fn command_line() -> String {
    let mut args = std::env::args();
    let program = args
        .next()
        .map(|p| {
            Path::new(&p)
                .file_name()
                .map_or(p.clone(), |n| n.to_string_lossy().into_owned())
        })
        .unwrap_or_default();
    let mut line = std::iter::once(program)
        .chain(args)
        .collect::<Vec<_>>()
        .join(" ");
    if line.chars().count() > 200 {
        line = line.chars().take(200).collect::<String>() + "…";
    }
    line
}

/// "process 123 (vita encode) on host h, started 2026-…" from a lock file's record.
fn describe(record: &str) -> String {
    let Ok(v) = serde_json::from_str::<serde_json::Value>(record.trim()) else {
        return "another process".to_string();
    };
    let pid = v["pid"].as_u64().map_or("?".to_string(), |p| p.to_string());
    let command = v["command"].as_str().unwrap_or("?");
    let host = v["host"].as_str().unwrap_or("?");
    let age = v["started_unix_s"]
        .as_u64()
        .and_then(|s| {
            let now = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .ok()?
                .as_secs();
            Some(now.saturating_sub(s))
        })
        .map_or(String::new(), |s| format!(", started {s} s ago"));
    format!("process {pid} ({command}) on host {host}{age}")
}

/// This machine's name, for the lock record (empty where it cannot be read).
fn hostname() -> String {
    std::env::var("HOSTNAME")
        .ok()
        .filter(|h| !h.is_empty())
        .or_else(|| std::fs::read_to_string("/etc/hostname").ok())
        .map(|h| h.trim().to_string())
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_second_holder_is_refused_and_the_lock_is_free_after_the_first_ends() {
        let dir = tempfile::tempdir().unwrap();
        let store = dir.path().join("store");
        let first = FolderLock::acquire(&store).unwrap();
        assert!(first.path().is_file());
        let err = FolderLock::acquire(&store).unwrap_err();
        let text = err.to_string();
        assert!(text.contains(&store.display().to_string()), "{text}");
        assert!(
            text.contains(&format!("process {}", std::process::id())),
            "{text}"
        );
        // The test binary's own command line names the holder.
        let program = std::env::args().next().unwrap();
        let program = Path::new(&program).file_name().unwrap().to_string_lossy();
        assert!(text.contains(&format!("({program}")), "{text}");
        drop(first);
        // The file stays (a crash leaves it too) and does not block.
        assert!(store.join(LOCK_FILE).is_file());
        let again = FolderLock::acquire(&store).unwrap();
        let record = std::fs::read_to_string(again.path()).unwrap();
        assert_eq!(record.lines().count(), 1);
        assert!(record.contains(&format!("\"pid\":{}", std::process::id())));
    }

    #[test]
    fn a_lock_beside_a_folder_is_removed_when_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("world");
        let held = FolderLock::acquire_beside(&out).unwrap();
        assert_eq!(held.path(), dir.path().join(".world.vita.lock"));
        assert!(!out.exists());
        let err = FolderLock::acquire_beside(&out).unwrap_err();
        assert!(
            err.to_string().contains("world: in use by process"),
            "{err}"
        );
        drop(held);
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
        FolderLock::acquire_beside(&out).unwrap();
    }

    #[test]
    fn a_garbled_record_still_refuses() {
        let dir = tempfile::tempdir().unwrap();
        let held = FolderLock::acquire(dir.path()).unwrap();
        std::fs::write(held.path(), b"\xff not json").unwrap();
        let err = FolderLock::acquire(dir.path()).unwrap_err();
        assert!(err.to_string().contains("another process"), "{err}");
    }
}
