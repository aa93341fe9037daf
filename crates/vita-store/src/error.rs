//! The one error type of the crate.

use std::path::PathBuf;

/// What can go wrong reading datasets or reading and writing a store.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A file or folder could not be read or written.
    #[error("{}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A crash-safe write failed.
    #[error(transparent)]
    Artifact(#[from] vita_artifacts::Error),
    /// A file the store or a reader needs is malformed; `line` is 1-based where known.
    #[error("{}{}: {reason}", path.display(), line.map(|l| format!(":{l}")).unwrap_or_default())]
    Malformed {
        /// The file.
        path: PathBuf,
        /// The line, for JSONL files.
        line: Option<usize>,
        /// What is wrong.
        reason: String,
    },
    /// A JSON file or JSONL line of the store or a reader does not parse.
    #[error("{}{}", path.display(), line.map(|l| format!(":{l}")).unwrap_or_default())]
    Json {
        /// The file.
        path: PathBuf,
        /// The line, for JSONL files.
        line: Option<usize>,
        /// What serde_json said.
        #[source]
        source: serde_json::Error,
    },
    /// A shard's tensors cannot be read or written.
    #[error("{}: {what}", path.display())]
    Tensors {
        /// The shard file.
        path: PathBuf,
        /// What was being done.
        what: &'static str,
        /// What the safetensors crate said.
        #[source]
        source: safetensors::SafeTensorError,
    },
    /// A store exists with other settings than the ones asked for.
    #[error(
        "{}: the store was made with {field} = {found}, asked for {asked}; use another `out` \
         or the store's own settings",
        dir.display()
    )]
    SettingsMismatch {
        /// The store folder.
        dir: PathBuf,
        /// Which setting differs.
        field: String,
        /// What the store has.
        found: String,
        /// What was asked for.
        asked: String,
    },
    /// A store failed validation (`vita store check`).
    #[error("{}: {reason}", dir.display())]
    Invalid {
        /// The store folder.
        dir: PathBuf,
        /// The first problem found.
        reason: String,
    },
    /// A trajectory's features of the wrong size.
    #[error("trajectory '{id}': {what} has {got} values, expected {expected}")]
    Shape {
        /// The trajectory.
        id: String,
        /// Which array.
        what: &'static str,
        /// Expected length.
        expected: usize,
        /// Actual length.
        got: usize,
    },
}

/// `Result` with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

/// `Error::Io` for `path`.
pub(crate) fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Error {
    let path = path.into();
    move |source| Error::Io { path, source }
}
