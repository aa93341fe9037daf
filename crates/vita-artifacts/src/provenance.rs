//! Where a checkpoint's training data came from.

use serde::{Deserialize, Serialize};

/// One feature store a model was trained on, as its checkpoint's `config.json` records it
/// (the `data` list): the store, the encoder of its features, and what was taken from it.
///
/// Fields are declared in the order `serde_json` sorts keys (checkpoints written before this
/// type existed have the same bytes).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingData {
    /// The `--dataset` names the run was restricted to (empty: every dataset; checkpoints of
    /// vita 0.1.0 before the option have none).
    #[serde(default)]
    pub datasets: Vec<String>,
    /// sha256 of the store's `encoder.json` ([`crate::encoder_hash`]).
    pub encoder_hash: String,
    /// The encoder's model name.
    pub encoder_model: String,
    /// The image tower's precision of the store's features (absent for fp32, and in
    /// checkpoints of vita 0.2.0 and before).
    #[serde(default, skip_serializing_if = "crate::encoder::is_fp32")]
    pub precision: crate::Precision,
    /// The split the run took (`None`: the store's trajectories carry one split, or none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub split: Option<String>,
    /// The store folder (absolute).
    pub store: String,
    /// Trajectories taken from it.
    pub trajectories: usize,
}

/// Today's date (UTC) as YYYY-MM-DD, from the system clock (the `created` field of what
/// the tools write).
pub fn date_utc() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    // Days since 1970-01-01 to a civil date (Howard Hinnant's algorithm).
    let z = (secs / 86_400) as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!("{year:04}-{month:02}-{day:02}")
}
