//! `vita.metrics`: VOC, BinVOC and the IQM with its stratified bootstrap interval, as
//! `vita metrics` computes them.

use pyo3::prelude::*;
use vita_core::crates::metrics as m;

use crate::convert;

fn metrics_err(err: m::Error) -> PyErr {
    convert::py_err(err.into())
}

/// The value-order correlation of one trajectory's values: the Spearman rank correlation
/// of the values with the frame index (`variant="pearson"` or `"kendall"` for the others;
/// 0 for constant values). Needs at least 2 finite values.
#[pyfunction]
#[pyo3(signature = (values, *, variant = "spearman"))]
pub fn voc(values: Vec<f64>, variant: &str) -> PyResult<f64> {
    let v = m::voc("values", &values).map_err(metrics_err)?;
    match variant {
        "spearman" => Ok(v.spearman),
        "pearson" => Ok(v.pearson),
        "kendall" => Ok(v.kendall),
        other => Err(convert::py_err(vita_core::Error::setting(
            "variant",
            other,
            "expected spearman, pearson or kendall",
        ))),
    }
}

/// A dataset's VOC from a float (already the dataset's mean VOC) or its trajectories' VOCs.
fn dataset_voc(what: &str, x: &Bound<'_, PyAny>) -> PyResult<f64> {
    if let Ok(v) = x.extract::<f64>() {
        return Ok(v);
    }
    let all: Vec<f64> = x
        .extract()
        .map_err(|_| convert::invalid(what, "expected a VOC or a sequence of trajectory VOCs"))?;
    if all.is_empty() || all.iter().any(|v| !v.is_finite()) {
        return Err(convert::invalid(what, "needs at least one VOC, all finite"));
    }
    Ok(all.iter().sum::<f64>() / all.len() as f64)
}

/// BinVOC (sec. 4.4 of the paper): 1.0 if the expert dataset's VOC is above the scripted
/// one's, else 0.0. Each argument is a dataset's VOC or its trajectories' VOCs (averaged).
#[pyfunction]
pub fn binvoc(expert: &Bound<'_, PyAny>, scripted: &Bound<'_, PyAny>) -> PyResult<f64> {
    Ok(m::bin_voc(
        dataset_voc("expert", expert)?,
        dataset_voc("scripted", scripted)?,
    ))
}

/// The interquartile mean of `scores` with its stratified bootstrap percentile interval
/// (rliable's protocol, appendix F: `reps` resamples within each stratum, `confidence`
/// coverage, `seed` for bit-identical intervals). `scores` is one run per entry (a 1-D
/// array: one stratum), or one row of runs per task (a 2-D array or a list of arrays: the
/// strata). → `(iqm, lower, upper)`.
#[pyfunction]
#[pyo3(signature = (scores, *, reps = 10_000, confidence = 0.95, seed = 0))]
pub fn iqm(
    py: Python<'_>,
    scores: &Bound<'_, PyAny>,
    reps: usize,
    confidence: f64,
    seed: u64,
) -> PyResult<(f64, f64, f64)> {
    let strata: Vec<Vec<f64>> = match scores.extract::<Vec<f64>>() {
        Ok(flat) => vec![flat],
        Err(_) => scores.extract().map_err(|_| {
            convert::invalid(
                "scores",
                "expected a sequence of scores or one sequence per task",
            )
        })?,
    };
    let config = m::BootstrapConfig {
        reps,
        confidence,
        seed,
    };
    let interval = py
        .detach(|| {
            config.validate()?;
            m::iqm_interval(&strata, &config)
        })
        .map_err(metrics_err)?;
    Ok((interval.estimate, interval.lower, interval.upper))
}
