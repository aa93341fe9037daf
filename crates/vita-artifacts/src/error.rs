//! The one error type of the crate.

use std::path::PathBuf;

/// What can go wrong writing or reading an artifact.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A file or folder could not be written or read.
    #[error("{}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// An output folder's path names a file.
    #[error(
        "{}: is a file, and this output is a folder: give the path of a folder (a new one, or \
         the one an earlier run of the same command wrote)",
        path.display()
    )]
    NotAFolder {
        /// The path.
        path: PathBuf,
    },
    /// Another process holds the folder's lock ([`FolderLock`](crate::FolderLock)).
    #[error(
        "{}: in use by {holder}; wait for it to finish (or stop it), or write to another folder",
        dir.display()
    )]
    Locked {
        /// The locked folder.
        dir: PathBuf,
        /// Who holds the lock, as its lock file says.
        holder: String,
    },
}

/// `Result` with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

/// `Error::Io` for `path`.
pub(crate) fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Error {
    let path = path.into();
    move |source| Error::Io { path, source }
}
