//! The one error type of the crate.

/// What can go wrong building or running the value head.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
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
    /// A checkpoint file does not match its config, or is not what a checkpoint holds.
    #[error("{}: {reason}", path.display())]
    Checkpoint {
        /// The file.
        path: std::path::PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A checkpoint file could not be read.
    #[error("{}", path.display())]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A checkpoint's `config.json` does not parse (or serialize).
    #[error("{}", path.display())]
    Json {
        /// The file.
        path: std::path::PathBuf,
        /// What serde_json said.
        #[source]
        source: serde_json::Error,
    },
    /// A checkpoint's safetensors file cannot be read.
    #[error("{}", path.display())]
    Tensors {
        /// The file.
        path: std::path::PathBuf,
        /// libtorch's error.
        #[source]
        source: tch::TchError,
    },
    /// Training diverged: a step's loss, or a weight after an epoch, is not finite.
    /// Nothing of the diverged epoch is kept.
    #[error("training diverged at epoch {epoch}, step {step}: {what}; {hint}")]
    Diverged {
        /// The epoch (1-based).
        epoch: usize,
        /// The optimizer step (1-based, counted over the run).
        step: usize,
        /// What is not finite.
        what: String,
        /// The likely cause and what to do.
        hint: &'static str,
    },
    /// The training data could not be read ([`crate::Trajectories::get`] of a source that
    /// reads on demand, such as a feature store).
    #[error("reading the training data")]
    Data(#[source] Box<dyn std::error::Error + Send + Sync + 'static>),
    /// A crash-safe write failed.
    #[error(transparent)]
    Artifact(#[from] vita_artifacts::Error),
    /// A libtorch failure.
    #[error("libtorch")]
    Torch(#[from] tch::TchError),
}

/// An embedding `what` of `len` values where the model (`of`: "head", "model") takes `want`:
/// the frame-by-frame scorers' width check ([`crate::PlainHead`], and the learned baselines').
pub fn check_embedding_width(what: &'static str, len: usize, want: usize, of: &str) -> Result<()> {
    if len == want {
        return Ok(());
    }
    Err(Error::Shape {
        what,
        expected: format!("[{want}] (D of the {of})"),
        got: vec![len as i64],
    })
}

/// `Result` with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
