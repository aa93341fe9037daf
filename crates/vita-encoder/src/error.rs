//! The one error type of the crate.

use std::path::PathBuf;

/// What can go wrong loading an encoder, reading an image or encoding.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A file could not be read or written.
    #[error("{}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// No encoder folder (or no `encoder.json` in it).
    #[error(
        "no encoder at {} (missing {missing}); export one with \
         `.venv/bin/python scripts/export_openclip.py --preset tiny --out {}` \
         (or --model ViT-B-32-quickgelu --pretrained openai)",
        dir.display(), dir.display()
    )]
    MissingEncoder {
        /// The folder that was given.
        dir: PathBuf,
        /// The file that is missing.
        missing: &'static str,
    },
    /// The folder has no image tower of the precision asked for.
    #[error(
        "{} has no {precision} image tower (it has: {exported}); export one with \
         `scripts/export_openclip.py ... --precision {precision}`, or encode with `precision` fp32",
        dir.display()
    )]
    MissingPrecision {
        /// The encoder folder.
        dir: PathBuf,
        /// The precision asked for.
        precision: vita_artifacts::Precision,
        /// Those it has, comma-separated.
        exported: String,
    },
    /// `encoder.json` is malformed or from an unsupported version.
    #[error("{}: {reason}; re-export it with scripts/export_openclip.py", path.display())]
    BadConfig {
        /// The `encoder.json`.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// `encoder.json` does not parse as the exporter's schema.
    #[error("{}: not an encoder.json of this vita; re-export it with scripts/export_openclip.py", path.display())]
    ConfigJson {
        /// The `encoder.json`.
        path: PathBuf,
        /// What serde_json said.
        #[source]
        source: serde_json::Error,
    },
    /// A TorchScript file failed to load or run. `reason` is the first line of libtorch's
    /// message (the rest is a C++ stack trace, of no use to a user).
    #[error(
        "{}: TorchScript failed: {reason}; if the file is damaged or partly copied, export the \
         encoder again with scripts/export_openclip.py",
        path.display()
    )]
    TorchScript {
        /// The `.pt` file.
        path: PathBuf,
        /// What libtorch said, its first line.
        reason: String,
    },
    /// The tokenizer file failed to load or to encode.
    #[error("{}: tokenizer: {message}", path.display())]
    Tokenizer {
        /// The `tokenizer.json`.
        path: PathBuf,
        /// What the tokenizers crate said.
        message: String,
    },
    /// An image could not be decoded (empty, truncated, corrupt or of an unknown format).
    #[error("{}: cannot decode image: {reason}", path.display())]
    Image {
        /// The image file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// A video could not be decoded (or ffmpeg is missing).
    #[error("{}: {reason}", path.display())]
    Video {
        /// The video file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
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
    /// The encoder was traced for another device.
    #[error(
        "{}: traced on {traced}, asked to run on {asked}; re-export with \
         `scripts/export_openclip.py ... --device {asked}`",
        dir.display()
    )]
    Device {
        /// The encoder folder.
        dir: PathBuf,
        /// Where it was traced.
        traced: String,
        /// Where it was asked to run.
        asked: String,
    },
    /// Any other libtorch failure.
    #[error("libtorch")]
    Torch(#[from] tch::TchError),
}

/// `Result` with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
