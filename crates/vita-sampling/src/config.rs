//! The sampler's settings (docs/METHOD.md "Samplers"; paper sec. 3.2.2 and appendix D).

use serde::{Deserialize, Serialize};

/// Which windows of a trajectory meta-training uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SamplerKind {
    /// The `k` candidate windows with the largest summed squared distance to all others.
    Dissimilarity,
    /// `k` candidate windows uniformly without replacement (seeded).
    Random,
    /// Every candidate window.
    Full,
}

vita_artifacts::names!(SamplerKind, "sampler", {
    Dissimilarity => "dissimilarity",
    Random => "random",
    Full => "full",
});

/// Sampler settings; the defaults are the paper's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SamplerConfig {
    /// The sampler.
    pub kind: SamplerKind,
    /// Window length `w_tr` in frames (8).
    pub window_len: usize,
    /// Stride `s` between candidate windows (1).
    pub stride: usize,
    /// Windows kept per trajectory `k` (8); unused by `full`.
    pub windows_per_trajectory: usize,
}

impl Default for SamplerConfig {
    fn default() -> Self {
        SamplerConfig {
            kind: SamplerKind::Dissimilarity,
            window_len: 8,
            stride: 1,
            windows_per_trajectory: 8,
        }
    }
}

impl SamplerConfig {
    /// Rejects zero lengths, strides and counts, naming the field.
    pub fn validate(&self) -> Result<(), String> {
        for (field, value) in [
            ("window_len", self.window_len),
            ("stride", self.stride),
            ("windows_per_trajectory", self.windows_per_trajectory),
        ] {
            if value == 0 {
                return Err(format!("sampler.{field} must be at least 1"));
            }
        }
        Ok(())
    }
}
