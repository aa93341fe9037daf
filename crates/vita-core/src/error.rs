//! One error type for everything VITA's libraries do: each crate's error wrapped as it is, plus
//! the protocol's own (a setting that cannot work, features of another encoder, values that
//! diverged).

use std::path::PathBuf;

/// What can go wrong scoring, training, encoding or evaluating.
///
/// Every variant either holds its cause as [`std::error::Error::source`] or is the cause
/// itself: printing the chain (`{:#}` with anyhow, or walking `source()`) shows each message
/// once.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// Reading or writing a feature store, or a dataset reader.
    #[error(transparent)]
    Store(#[from] vita_store::Error),
    /// Loading an encoder, decoding images or video, encoding.
    #[error(transparent)]
    Encoder(#[from] vita_encoder::Error),
    /// The value head, its checkpoints and training loop.
    #[error(transparent)]
    Model(#[from] vita_ttt::Error),
    /// A metric.
    #[error(transparent)]
    Metrics(#[from] vita_metrics::Error),
    /// An error of a crate this one does not depend on (the synthetic world of
    /// `vita-protocol`), as it is: see [`Error::other`].
    #[error(transparent)]
    Other(Box<dyn std::error::Error + Send + Sync + 'static>),
    /// A crash-safe write.
    #[error(transparent)]
    Artifact(#[from] vita_artifacts::Error),
    /// libtorch.
    #[error("libtorch")]
    Torch(#[from] tch::TchError),
    /// A file or folder could not be read or written.
    #[error("{}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A JSON file could not be read or parsed.
    #[error("{}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// What serde_json said.
        #[source]
        source: serde_json::Error,
    },
    /// A setting has a value that cannot work. `setting` is the name of the plan's field,
    /// which is also the `vita` command's flag (`expert_dataset` is `--expert-dataset`).
    #[error("{setting}{}: {reason}", shown(value))]
    Setting {
        /// The field (flag without dashes, `_` for `-`).
        setting: &'static str,
        /// The value given (empty when the setting was missing).
        value: String,
        /// Why it cannot work, and what to do.
        reason: String,
    },
    /// Something went wrong with the thing a setting names (a checkpoint of `method`, a
    /// folder of `store`).
    #[error("{setting}{}", shown(value))]
    InSetting {
        /// The field, as in [`Error::Setting`].
        setting: &'static str,
        /// Its value.
        value: String,
        /// What went wrong.
        #[source]
        source: Box<Error>,
    },
    /// A model trained on features of one encoder was given features of another.
    #[error("trained on features of another encoder (store {store}, encoder_hash {trained}) than these ({given}); use features made with its encoder")]
    EncoderMismatch {
        /// The training store the checkpoint records.
        store: String,
        /// The encoder hash of its training features.
        trained: String,
        /// The encoder hash of the features given.
        given: String,
    },
    /// Input that cannot be used, with what to do (the file or trajectory is named).
    #[error("{what}: {reason}")]
    Invalid {
        /// The file, trajectory or input.
        what: String,
        /// Why, and what to do.
        reason: String,
    },
    /// A step failed; the cause is its source.
    #[error("{what}")]
    Context {
        /// What was being done.
        what: String,
        /// What went wrong.
        #[source]
        source: Box<Error>,
    },
}

fn shown(value: &str) -> String {
    if value.is_empty() {
        String::new()
    } else {
        format!(" {value}")
    }
}

/// `Result` with [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// `Error::Setting`.
    pub fn setting(
        setting: &'static str,
        value: impl std::fmt::Display,
        reason: impl Into<String>,
    ) -> Error {
        Error::Setting {
            setting,
            value: value.to_string(),
            reason: reason.into(),
        }
    }

    /// `Error::Invalid`.
    pub fn invalid(what: impl std::fmt::Display, reason: impl Into<String>) -> Error {
        Error::Invalid {
            what: what.to_string(),
            reason: reason.into(),
        }
    }

    /// Wraps `self` as the cause of `what`.
    pub fn context(self, what: impl Into<String>) -> Error {
        Error::Context {
            what: what.into(),
            source: Box::new(self),
        }
    }

    /// [`Error::Other`] holding `error`.
    pub fn other(error: impl std::error::Error + Send + Sync + 'static) -> Error {
        Error::Other(Box::new(error))
    }

    /// Wraps `self` as what went wrong with `setting` `value`.
    pub fn in_setting(self, setting: &'static str, value: impl std::fmt::Display) -> Error {
        Error::InSetting {
            setting,
            value: value.to_string(),
            source: Box::new(self),
        }
    }
}

/// `Error::Io` for `path`.
pub fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Error {
    let path = path.into();
    move |source| Error::Io { path, source }
}

/// An error and its sources as one line: `what: cause: cause`.
pub fn error_chain(error: &dyn std::error::Error) -> String {
    let mut text = error.to_string();
    let mut source = error.source();
    while let Some(e) = source {
        let shown = e.to_string();
        if !shown.is_empty() {
            text.push_str(": ");
            text.push_str(&shown);
        }
        source = e.source();
    }
    text
}
