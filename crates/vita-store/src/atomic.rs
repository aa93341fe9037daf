//! The store's own file operations; whole-file writes go through the workspace's one
//! atomic writer, [`vita_artifacts::write_atomic`].

use std::fs::OpenOptions;
use std::io::Write;
use std::path::Path;

use crate::error::{io, Result};

/// Writes `bytes` to `path` atomically.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    Ok(vita_artifacts::write_atomic(path, bytes)?)
}

/// Deletes the temporaries a crash left in `dir`.
pub(crate) fn remove_temporaries(dir: &Path) -> Result<()> {
    Ok(vita_artifacts::remove_temporaries(dir)?)
}

/// Appends `bytes` to `path` and syncs it.
pub(crate) fn append_synced(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut file = OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(io(path))?;
    file.write_all(bytes).map_err(io(path))?;
    file.sync_data().map_err(io(path))
}
