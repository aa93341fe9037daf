//! Choosing the image tower's precision for the machine (`vita encode --precision auto`).

use std::path::Path;
use std::time::Instant;

use tch::{Device, Kind, Tensor};
use vita_artifacts::Precision;

use crate::config::read_config;
use crate::error::Result;
use crate::model::Encoder;

/// What to encode with: one precision, or the machine's best of those the folder has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PrecisionChoice {
    /// This precision (an error when the folder lacks it).
    Exactly(Precision),
    /// [`choose_precision`]: bf16 on a CPU with AMX, else int8 where it measures faster than
    /// fp32 here, else fp32.
    Auto,
}

impl Default for PrecisionChoice {
    fn default() -> Self {
        PrecisionChoice::Exactly(Precision::Fp32)
    }
}

impl PrecisionChoice {
    /// `fp32`, `bf16`, `int8` or `auto`, as [`PrecisionChoice::parse`] reads it.
    pub fn name(self) -> &'static str {
        match self {
            PrecisionChoice::Exactly(p) => p.name(),
            PrecisionChoice::Auto => "auto",
        }
    }

    /// Parses `fp32`, `bf16`, `int8` or `auto`.
    pub fn parse(text: &str) -> Option<PrecisionChoice> {
        match text {
            "auto" => Some(PrecisionChoice::Auto),
            other => Precision::parse(other).map(PrecisionChoice::Exactly),
        }
    }
}

/// The CPU's flags (Linux `/proc/cpuinfo`; empty elsewhere).
pub fn cpu_flags() -> Vec<String> {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|text| {
            text.lines()
                .find(|l| l.starts_with("flags"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, flags)| flags.split_whitespace().map(str::to_string).collect())
        })
        .unwrap_or_default()
}

/// Frames/s of `encoder`'s image tower on `batch` random images: the best of two timed runs
/// after one warm-up.
fn frames_per_s(encoder: &Encoder, batch: usize) -> Result<f64> {
    let s = encoder.config().image_size as i64;
    let pixels = Tensor::rand([batch as i64, 3, s, s], (Kind::Float, Device::Cpu));
    let _ = encoder.encode_pixels(&pixels)?;
    let mut best = f64::INFINITY;
    for _ in 0..2 {
        let t = Instant::now();
        let _ = encoder.encode_pixels(&pixels)?;
        best = best.min(t.elapsed().as_secs_f64());
    }
    Ok(batch as f64 / best.max(1e-9))
}

/// What [`choose_precision`] picked, and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PrecisionPick {
    /// The precision to encode with.
    pub precision: Precision,
    /// Why, in words (for the log).
    pub why: String,
    /// Whether the int8 tower was loaded to time it (libtorch warns at that load, whichever
    /// precision won).
    pub timed_int8: bool,
}

/// int8 is taken only when it measures at least this much faster than fp32: a smaller gain
/// is not worth its rounding (cosine ≈ 0.9998 to fp32 against fp32's own 1).
const INT8_MIN_GAIN: f64 = 1.1;

/// The precision to encode with on `device` from the towers the encoder folder `dir` has,
/// and why, in words. On a CUDA device: fp32. On the CPU: bf16 when the CPU has AMX
/// (`amx_bf16`; without it bf16 runs slower than fp32); else int8 when it measures at least
/// 1.1× fp32's frames/s on `batch` random images (a few seconds); else fp32.
pub fn choose_precision(dir: &Path, device: Device, batch: usize) -> Result<PrecisionPick> {
    let pick = |precision, why: String, timed_int8| PrecisionPick {
        precision,
        why,
        timed_int8,
    };
    let config = read_config(dir)?;
    let have = config.precisions();
    if device != Device::Cpu {
        return Ok(pick(
            Precision::Fp32,
            "auto: fp32 on a GPU (the CPU precisions are not measured there)".into(),
            false,
        ));
    }
    let flags = cpu_flags();
    let amx = flags.iter().any(|f| f == "amx_bf16");
    if amx && have.contains(&Precision::Bf16) {
        return Ok(pick(
            Precision::Bf16,
            "auto: the CPU has AMX (amx_bf16)".into(),
            false,
        ));
    }
    let why_not_bf16 = if amx {
        "the CPU has AMX but the folder no bf16 tower"
    } else {
        "no AMX on this CPU, so not bf16"
    };
    if !have.contains(&Precision::Int8) {
        return Ok(pick(
            Precision::Fp32,
            format!("auto: {why_not_bf16}; the folder has no int8 tower (export one with --precision int8)"),
            false,
        ));
    }
    let batch = batch.clamp(1, 8);
    let fp32 = frames_per_s(
        &Encoder::load_precision(dir, device, Precision::Fp32)?,
        batch,
    )?;
    let int8 = frames_per_s(
        &Encoder::load_precision(dir, device, Precision::Int8)?,
        batch,
    )?;
    let gain = int8 / fp32;
    Ok(if gain >= INT8_MIN_GAIN {
        pick(
            Precision::Int8,
            format!("auto: {why_not_bf16}; int8 measured {gain:.2}× fp32 here ({int8:.1} vs {fp32:.1} frames/s)"),
            true,
        )
    } else {
        pick(
            Precision::Fp32,
            format!("auto: {why_not_bf16}; int8 measured only {gain:.2}× fp32 here ({int8:.1} vs {fp32:.1} frames/s), under {INT8_MIN_GAIN}×"),
            true,
        )
    })
}
