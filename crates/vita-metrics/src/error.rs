//! The one error type of the crate.

/// What can go wrong when computing a metric.
#[derive(Debug, thiserror::Error, PartialEq)]
#[non_exhaustive]
pub enum Error {
    /// A trajectory needs at least two frames for a rank correlation.
    #[error("trajectory '{trajectory}' has {len} frame(s); VOC needs at least 2")]
    TooShort {
        /// The trajectory's id.
        trajectory: String,
        /// How many frames it has.
        len: usize,
    },
    /// A value is NaN or infinite.
    #[error(
        "trajectory '{trajectory}' has a non-finite value ({value}) at frame {frame_idx} (0-based)"
    )]
    NonFinite {
        /// The trajectory's (or score set's) id.
        trajectory: String,
        /// 0-based position of the bad value.
        frame_idx: usize,
        /// The offending value.
        value: f64,
    },
    /// A statistic was asked of no data.
    #[error("{what} is empty")]
    Empty {
        /// What was empty.
        what: String,
    },
    /// A configuration field has a value outside its domain.
    #[error("invalid {field}: {reason}")]
    InvalidConfig {
        /// The field's name.
        field: &'static str,
        /// Why the value was rejected.
        reason: String,
    },
}

/// `Result` with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

/// Fails with [`Error::NonFinite`] at the first NaN or infinite value of `values`.
pub(crate) fn check_finite(id: &str, values: &[f64]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(frame_idx) => Err(Error::NonFinite {
            trajectory: id.to_string(),
            frame_idx,
            value: values[frame_idx],
        }),
    }
}
