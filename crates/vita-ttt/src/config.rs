//! The value head's architecture and test-time settings (docs/METHOD.md "The value head").

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// How `ℓ_self` reduces over the `d` dimensions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SelfLossReduction {
    /// `‖f(P_K z) − P_V z‖²` summed over the d dims (the default).
    Sum,
    /// The same divided by d.
    Mean,
}

/// The largest width a config may ask for (a guard against a corrupt config allocating
/// terabytes; the paper's widths are 64 and 512).
pub const MAX_WIDTH: usize = 1 << 16;

/// The most parameters a model's config may ask for: 2^28 (1 GiB of f32; the paper's head
/// has about 0.2 M).
pub const MAX_PARAMETERS: u128 = 1 << 28;

/// Widths of the value head; the defaults are the paper's (appendix D).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HeadConfig {
    /// Encoder embedding width `D` (the joint input is `2D` wide).
    pub embed_dim: usize,
    /// Adaptation width `d'` (64).
    pub adapt_dim: usize,
    /// Hidden width of `f_adapt` (64).
    pub adapt_hidden: usize,
    /// Hidden width of the regression head (64).
    pub head_hidden: usize,
    /// Reduction of the self-supervised loss.
    pub self_loss: SelfLossReduction,
}

impl Default for HeadConfig {
    fn default() -> Self {
        HeadConfig {
            embed_dim: 512,
            adapt_dim: 64,
            adapt_hidden: 64,
            head_hidden: 64,
            self_loss: SelfLossReduction::Sum,
        }
    }
}

impl HeadConfig {
    /// Rejects zero widths, naming the field.
    pub fn validate(&self) -> Result<()> {
        for (field, v) in [
            ("embed_dim", self.embed_dim),
            ("adapt_dim", self.adapt_dim),
            ("adapt_hidden", self.adapt_hidden),
            ("head_hidden", self.head_hidden),
        ] {
            if v == 0 {
                return Err(Error::InvalidConfig {
                    field,
                    reason: "must be at least 1".into(),
                });
            }
            if v > MAX_WIDTH {
                return Err(Error::InvalidConfig {
                    field,
                    reason: format!("{v} is above the limit of {MAX_WIDTH}"),
                });
            }
        }
        let n = self.parameters();
        if n > MAX_PARAMETERS {
            return Err(Error::InvalidConfig {
                field: "head",
                reason: format!("{n} parameters, above the limit of {MAX_PARAMETERS}"),
            });
        }
        Ok(())
    }

    /// The number of learned values: `3·d·2D` projections, θ₀ and the head.
    pub fn parameters(&self) -> u128 {
        let (two_d, d, ha, hh) = (
            2 * self.embed_dim as u128,
            self.adapt_dim as u128,
            self.adapt_hidden as u128,
            self.head_hidden as u128,
        );
        3 * d * two_d + (ha * d + ha + d * ha + d) + (hh * d + hh + hh + 1)
    }
}

/// How the fast weights adapt while scoring (docs/METHOD.md, "Test-time modes").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Sequential: update on frame t from θ_{t−1}, predict frame t with θ_t; never reset.
    Vita,
    /// TTT-RS: reset to θ₀ at every t, update on frame t alone, predict.
    Reset,
    /// TTT-EX: reset to θ₀ at every t, update on the mean ℓ_self of the last `window` frames.
    Window,
    /// TTT-TR: update on the mean ℓ_self of the whole trajectory, predict every frame with it.
    Trajectory,
    /// No update: predict with θ₀.
    Frozen,
}

vita_artifacts::names!(Mode, "mode", {
    Vita => "vita",
    Reset => "reset",
    Window => "window",
    Trajectory => "trajectory",
    Frozen => "frozen",
});

/// Test-time settings: inner learning rate η, steps per update `t_ep`, and the window of
/// `window` mode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InnerConfig {
    /// Inner learning rate η (0.1).
    pub lr: f64,
    /// Gradient steps per update `t_ep` (1).
    pub steps: usize,
    /// Frames of `window` mode's update (8).
    pub window: usize,
}

impl Default for InnerConfig {
    fn default() -> Self {
        InnerConfig {
            lr: 0.1,
            steps: 1,
            window: 8,
        }
    }
}

impl InnerConfig {
    /// Rejects a negative or non-finite η, zero steps and a zero window.
    pub fn validate(&self) -> Result<()> {
        if !(self.lr.is_finite() && self.lr >= 0.0) {
            return Err(Error::InvalidConfig {
                field: "inner_lr",
                reason: format!("{} is not a finite number >= 0", self.lr),
            });
        }
        if self.steps == 0 {
            return Err(Error::InvalidConfig {
                field: "inner_steps",
                reason: "must be at least 1 (mode frozen is the no-update variant)".into(),
            });
        }
        if self.window == 0 {
            return Err(Error::InvalidConfig {
                field: "window",
                reason: "must be at least 1".into(),
            });
        }
        Ok(())
    }
}
