//! Reading `encoder.json`, what an exported encoder folder holds (written by
//! `scripts/export_openclip.py`; the schema is [`vita_artifacts::EncoderConfig`]).

use std::path::Path;

use vita_artifacts::EncoderConfig;

use crate::error::{Error, Result};

/// Reads and validates `dir/encoder.json`; a missing folder or file says how to export one,
/// a malformed or unsupported one how to re-export it.
pub fn read_config(dir: &Path) -> Result<EncoderConfig> {
    let path = dir.join("encoder.json");
    if !dir.is_dir() || !path.is_file() {
        return Err(Error::MissingEncoder {
            dir: dir.to_path_buf(),
            missing: "encoder.json",
        });
    }
    let text = std::fs::read_to_string(&path).map_err(|source| Error::Io {
        path: path.clone(),
        source,
    })?;
    let config: EncoderConfig =
        serde_json::from_str(&text).map_err(|source| Error::ConfigJson {
            path: path.clone(),
            source,
        })?;
    config
        .validate()
        .map_err(|reason| Error::BadConfig { path, reason })?;
    Ok(config)
}

/// The file of `precision`'s image tower in the encoder folder `dir` (whose `encoder.json`
/// is `config`), or the error that says which towers it has and how to export the one asked.
pub fn image_tower_file<'a>(
    dir: &Path,
    config: &'a EncoderConfig,
    precision: vita_artifacts::Precision,
) -> Result<&'a str> {
    config
        .image_file(precision)
        .ok_or_else(|| Error::MissingPrecision {
            dir: dir.to_path_buf(),
            precision,
            exported: config
                .precisions()
                .iter()
                .map(|p| p.name())
                .collect::<Vec<_>>()
                .join(", "),
        })
}
