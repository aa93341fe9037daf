//! Crash-safe file writes: a temporary file in the same folder, synced, then renamed over the
//! target, then the folder synced. After a crash at any moment the target is either the old
//! file or the new one, never half of either; stray temporaries start with [`TMP_PREFIX`].

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::error::{io, Error, Result};
use crate::lock::FolderLock;

/// Prefix of temporary files; [`remove_temporaries`] deletes what a crash left.
pub const TMP_PREFIX: &str = ".tmp-";

/// Writes `bytes` to `path` atomically (the folder must exist).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic_with(path, |tmp| File::create(tmp)?.write_all(bytes))
}

/// Lets `write` make the file at a temporary path beside `path` (for writers that take a
/// path, such as libtorch's safetensors writer or a PNG encoder), syncs it and renames it
/// to `path`. If `write` fails the temporary file is removed and nothing else changes; the
/// error names `path`.
pub fn write_atomic_with(
    path: &Path,
    write: impl FnOnce(&Path) -> std::io::Result<()>,
) -> Result<()> {
    let dir = parent(path);
    let tmp = temporary(path);
    if let Err(e) = write(&tmp).and_then(|()| File::open(&tmp)?.sync_all()) {
        let _ = std::fs::remove_file(&tmp);
        return Err(io(path)(e));
    }
    std::fs::rename(&tmp, path).map_err(io(path))?;
    File::open(dir).and_then(|d| d.sync_all()).map_err(io(dir))
}

/// Builds the folder `out` as a whole: `build` fills a fresh temporary folder beside it,
/// which is then renamed to `out` (which must not exist), so `out` is complete or absent.
/// If `build` fails the temporary folder is removed. Holds [`FolderLock::acquire_beside`]
/// on `out` throughout, so a second process building the same folder is refused at once.
pub fn build_dir_atomic<T, E: From<Error>>(
    out: &Path,
    build: impl FnOnce(&Path) -> std::result::Result<T, E>,
) -> std::result::Result<T, E> {
    let dir = parent(out);
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let _lock = FolderLock::acquire_beside(out)?;
    if out.exists() {
        // Made by another process while this one waited to get here.
        return Err(Error::Io {
            path: out.to_path_buf(),
            source: std::io::Error::new(
                std::io::ErrorKind::AlreadyExists,
                "already exists; remove it or write to another folder",
            ),
        }
        .into());
    }
    let tmp = temporary(out);
    remove_stale_temporaries(out)?;
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(io(&tmp))?;
    }
    std::fs::create_dir_all(&tmp).map_err(io(&tmp))?;
    let built = build(&tmp).and_then(|value| {
        std::fs::rename(&tmp, out).map_err(io(out))?;
        File::open(dir)
            .and_then(|d| d.sync_all())
            .map_err(io(dir))?;
        Ok(value)
    });
    if built.is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    built
}

/// Deletes the temporaries (files or folders, `.tmp-<pid>-<name>`) that writes of `target` by
/// other processes left beside it when they were killed. Call it while holding the lock on
/// `target` ([`FolderLock::acquire_beside`]), so that none of them is in use.
pub fn remove_stale_temporaries(target: &Path) -> Result<()> {
    let dir = parent(target);
    let Some(name) = target.file_name().and_then(|n| n.to_str()) else {
        return Ok(());
    };
    let own = std::process::id().to_string();
    for entry in std::fs::read_dir(dir).map_err(io(dir))? {
        let entry = entry.map_err(io(dir))?;
        let file = entry.file_name();
        let Some(rest) = file.to_str().and_then(|f| f.strip_prefix(TMP_PREFIX)) else {
            continue;
        };
        let stale = rest.split_once('-').is_some_and(|(pid, n)| {
            n == name && pid != own && pid.bytes().all(|b| b.is_ascii_digit())
        });
        if !stale {
            continue;
        }
        let path = entry.path();
        let removed = match path.is_dir() {
            true => std::fs::remove_dir_all(&path),
            false => std::fs::remove_file(&path),
        };
        removed.map_err(io(&path))?;
    }
    Ok(())
}

/// Why a file cannot be written at `path`, checked before the work that makes it: its folder
/// must exist (it is not created: a typo in a path should not make folders) and `path` must
/// not be a folder. `None` when it can.
pub fn output_file_problem(path: &Path) -> Option<String> {
    let dir = parent(path);
    if path.is_dir() {
        return Some("is a folder; give the path of the file to write".to_string());
    }
    if path.file_name().is_none() {
        return Some("has no file name; give the path of the file to write".to_string());
    }
    match std::fs::metadata(dir) {
        Ok(m) if m.is_dir() => None,
        Ok(_) => Some(format!(
            "cannot be written: {} is a file, not a folder",
            dir.display()
        )),
        Err(_) => Some(format!(
            "cannot be written: its folder {} does not exist; create it first (mkdir -p {})",
            dir.display(),
            dir.display()
        )),
    }
}

/// Deletes the temporaries a crash left in `dir`.
pub fn remove_temporaries(dir: &Path) -> Result<()> {
    for entry in std::fs::read_dir(dir).map_err(io(dir))? {
        let entry = entry.map_err(io(dir))?;
        if entry.file_name().to_string_lossy().starts_with(TMP_PREFIX) {
            std::fs::remove_file(entry.path()).map_err(io(entry.path()))?;
        }
    }
    Ok(())
}

/// Creates the output folder `dir` (and its parents) if missing; a file at that path is
/// [`Error::NotAFolder`], not the OS's "File exists".
pub fn create_output_dir(dir: &Path) -> Result<()> {
    if dir.exists() && !dir.is_dir() {
        return Err(Error::NotAFolder {
            path: dir.to_path_buf(),
        });
    }
    std::fs::create_dir_all(dir).map_err(io(dir))
}

/// The folder of `path` (`.` for a bare file name).
pub(crate) fn parent(path: &Path) -> &Path {
    path.parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
}

/// `.tmp-<pid>-<name>` beside `path`.
fn temporary(path: &Path) -> PathBuf {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("file");
    parent(path).join(format!("{TMP_PREFIX}{}-{name}", std::process::id()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_the_target_and_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.json");
        write_atomic(&path, b"old").unwrap();
        write_atomic(&path, b"new").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"new");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn a_failed_write_keeps_the_old_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("model.safetensors");
        write_atomic(&path, b"old").unwrap();
        let err = write_atomic_with(&path, |tmp| {
            std::fs::write(tmp, b"half")?;
            Err(std::io::Error::other("disk full"))
        })
        .unwrap_err();
        assert!(err.to_string().contains("model.safetensors"), "{err}");
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn a_folder_is_complete_or_absent() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("world");
        let failed: std::result::Result<(), Error> = build_dir_atomic(&out, |tmp| {
            std::fs::write(tmp.join("a"), b"1").map_err(io(tmp))?;
            Err(io(tmp)(std::io::Error::other("crash")))
        });
        assert!(failed.is_err() && !out.exists());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
        let n = build_dir_atomic(&out, |tmp| {
            std::fs::write(tmp.join("a"), b"1").map_err(io(tmp))?;
            Ok::<_, Error>(7)
        })
        .unwrap();
        assert_eq!(n, 7);
        assert_eq!(std::fs::read(out.join("a")).unwrap(), b"1");
    }

    #[test]
    fn stale_temporaries_of_one_target_are_removed_and_others_kept() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("out.npz");
        std::fs::write(dir.path().join(".tmp-999999-out.npz"), b"half").unwrap();
        std::fs::create_dir(dir.path().join(".tmp-999998-out.npz")).unwrap();
        std::fs::write(dir.path().join(".tmp-999999-other.npz"), b"").unwrap();
        remove_stale_temporaries(&out).unwrap();
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        assert_eq!(names, [".tmp-999999-other.npz"]);
    }

    #[test]
    fn an_output_file_needs_its_folder_and_is_not_one() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(output_file_problem(&dir.path().join("a.npz")), None);
        let why = output_file_problem(&dir.path().join("no/x/a.npz")).unwrap();
        assert!(why.contains("no/x does not exist"), "{why}");
        assert!(output_file_problem(dir.path())
            .unwrap()
            .contains("is a folder"));
        std::fs::write(dir.path().join("f"), b"").unwrap();
        let why = output_file_problem(&dir.path().join("f/a.npz")).unwrap();
        assert!(why.contains("is a file, not a folder"), "{why}");
    }

    #[test]
    fn removes_temporaries() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join(".tmp-1-x"), b"").unwrap();
        std::fs::write(dir.path().join("keep"), b"").unwrap();
        remove_temporaries(dir.path()).unwrap();
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, ["keep"]);
    }
}
