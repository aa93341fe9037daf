//! The one error type of the crate.

/// What can go wrong building or running the value head.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A tensor of the wrong shape.
    #[error("{what}: expected shape {expected}, got {got:?}")]
    Shape {
        /// Which tensor.
        what: &'static str,
        /// The expected shape, in words.
        expected: String,
        /// The actual shape.
        got: Vec<i64>,
    },
    /// A configuration field has a value outside its domain.
    #[error("invalid {field}: {reason}")]
    InvalidConfig {
        /// The field's name.
        field: &'static str,
        /// Why the value was rejected.
        reason: String,
    },
    /// A checkpoint file could not be written or read, or does not match its config.
    #[error("{}: {reason}", path.display())]
    Checkpoint {
        /// The file.
        path: std::path::PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A libtorch failure.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
}

/// `Result` with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
