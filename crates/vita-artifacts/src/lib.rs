//! What the files of VITA have in common, below every other crate of the workspace (no
//! libtorch):
//!
//! - [`write_atomic`] / [`write_atomic_with`]: the one crash-safe writer. A file is written
//!   to a temporary name in its own folder, synced and renamed over the target, so after a
//!   crash the target is the old file or the new one, never half of either;
//!   [`build_dir_atomic`] does the same for a whole folder.
//! - [`EncoderConfig`]: the schema of an encoder folder's `encoder.json` (written by
//!   `scripts/export_openclip.py`), with typed [`Weights`] provenance and [`ExportVersions`];
//!   [`encoder_hash`] identifies an encoder by the sha256 of that file's bytes.
//! - [`FolderLock`]: an exclusive OS lock on an output folder (a store, a training run, a
//!   world), released however the process ends; a second writer is refused at once.
//! - [`safetensors_problem`]: a truncated or damaged safetensors file named from its header,
//!   before libtorch reads it.
//! - [`names!`]: `ALL`, `name`, `parse`, `Display` and `FromStr` of a fieldless enum from
//!   one list; [`method_names`], the names of the methods every crate reads.
//! - [`TrainingData`]: the record of one feature store a checkpoint was trained on, which is
//!   what ties a checkpoint to the encoder of its features.
//!
//! ```
//! use vita_artifacts::{encoder_hash, write_atomic};
//!
//! let dir = tempfile::tempdir()?;
//! let path = dir.path().join("table.csv");
//! write_atomic(&path, b"dataset,voc\nsynth_test_id,0.5\n")?;
//! assert_eq!(std::fs::read(&path)?, b"dataset,voc\nsynth_test_id,0.5\n");
//! // An encoder is known by the sha256 of its encoder.json.
//! assert_eq!(encoder_hash(b"").len(), 64);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod atomic;
mod encoder;
mod error;
mod lock;
mod names;
mod provenance;
mod safetensors;

pub use atomic::{
    build_dir_atomic, create_output_dir, output_file_problem, remove_stale_temporaries,
    remove_temporaries, write_atomic, write_atomic_with, TMP_PREFIX,
};
pub use encoder::{
    encoder_dir_hash, encoder_hash, is_fp32, EncoderConfig, EncoderFiles, ExportVersions,
    Precision, TokensZeroed, Weights, ENCODER_SCHEMA_VERSION,
};
pub use error::{Error, Result};
pub use lock::{FolderLock, LOCK_FILE};
pub use names::method_names;
pub use provenance::{date_utc, TrainingData};
pub use safetensors::safetensors_problem;
