//! Golden tests against scipy and rliable. The expected numbers come from
//! `scripts/make_metrics_fixtures.py` (versions recorded in each fixture file); rerun it to
//! regenerate `tests/fixtures/*.json`.

use serde_json::Value;
use vita_metrics::{iqm, iqm_interval, percentile_interval, voc, BootstrapConfig};

fn fixture(name: &str) -> Value {
    // cargo sets CARGO_MANIFEST_DIR for the test process: a test binary reused from a checkout
    // at another path (cargo's hashes of workspace members ignore where it is) would
    // otherwise read that checkout's fixtures.
    let dir = std::env::var("CARGO_MANIFEST_DIR")
        .unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").to_string());
    let path = format!("{dir}/tests/fixtures/{name}");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    serde_json::from_str(&text).unwrap()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn strata(v: &Value) -> Vec<Vec<f64>> {
    v.as_array().unwrap().iter().map(floats).collect()
}

#[test]
fn voc_matches_scipy_spearman_pearson_kendall() {
    let cases = fixture("correlations.json");
    let cases = cases["cases"].as_array().unwrap();
    assert!(cases.len() >= 300);
    for (i, case) in cases.iter().enumerate() {
        let values = floats(&case["values"]);
        let got = voc(&format!("case{i}"), &values).unwrap();
        for (name, ours) in [
            ("spearman", got.spearman),
            ("pearson", got.pearson),
            ("kendall", got.kendall),
        ] {
            match case[name].as_f64() {
                // scipy gives NaN for constant input; our convention is 0 and the flag.
                None => {
                    assert!(
                        got.constant,
                        "case {i} ({}) {name}: scipy NaN but not constant",
                        case["kind"]
                    );
                    assert_eq!(ours, 0.0, "case {i} {name}");
                }
                Some(want) => assert!(
                    (ours - want).abs() < 1e-10,
                    "case {i} ({}) {name}: ours {ours} scipy {want}",
                    case["kind"]
                ),
            }
        }
    }
}

#[test]
fn iqm_matches_scipy_trim_mean() {
    let cases = fixture("trim_mean.json");
    for (i, case) in cases["cases"].as_array().unwrap().iter().enumerate() {
        let want = case["iqm"].as_f64().unwrap();
        let got = iqm(&floats(&case["scores"])).unwrap();
        assert!(
            (got - want).abs() <= 1e-12 * want.abs().max(1.0),
            "case {i}: {got} vs {want}"
        );
    }
}

#[test]
fn bootstrap_interval_agrees_with_rliable() {
    let fx = fixture("bootstrap.json");
    for (i, case) in fx["rliable"].as_array().unwrap().iter().enumerate() {
        let runs = strata(&case["strata"]);
        // rliable's endpoints under 8 seeds: their spread is the Monte-Carlo noise of 10k
        // resamples; ours (another generator) must fall within that noise.
        let by_seed = strata(&case["rliable_intervals_by_seed"]);
        let mean = |k: usize| by_seed.iter().map(|iv| iv[k]).sum::<f64>() / by_seed.len() as f64;
        let spread = |k: usize| {
            let m = mean(k);
            (by_seed.iter().map(|iv| (iv[k] - m).powi(2)).sum::<f64>() / (by_seed.len() - 1) as f64)
                .sqrt()
        };
        for seed in [0, 1, 2] {
            let config = BootstrapConfig {
                reps: case["reps"].as_u64().unwrap() as usize,
                confidence: case["confidence"].as_f64().unwrap(),
                seed,
            };
            let ci = iqm_interval(&runs, &config).unwrap();
            assert!(
                (ci.estimate - case["iqm"].as_f64().unwrap()).abs() < 1e-12,
                "case {i}"
            );
            for (k, ours) in [(0, ci.lower), (1, ci.upper)] {
                let tol = 5.0 * spread(k) + 1e-3;
                assert!(
                    (ours - mean(k)).abs() < tol,
                    "case {i} seed {seed} end {k}: ours {ours}, rliable {} ± {}",
                    mean(k),
                    spread(k)
                );
            }
        }
    }
}

#[test]
fn bootstrap_replay_matches_numpy_percentiles() {
    // The fixture's resample indices replayed: IQM of each pooled resample and numpy's
    // linear percentiles must come out the same.
    let fx = fixture("bootstrap.json");
    let case = &fx["replay"];
    let strata = strata(&case["strata"]);
    let mut stats: Vec<f64> = case["indices"]
        .as_array()
        .unwrap()
        .iter()
        .map(|rep| {
            let pooled: Vec<f64> = rep
                .as_array()
                .unwrap()
                .iter()
                .zip(&strata)
                .flat_map(|(idx, runs)| {
                    idx.as_array()
                        .unwrap()
                        .iter()
                        .map(|j| runs[j.as_u64().unwrap() as usize])
                })
                .collect();
            iqm(&pooled).unwrap()
        })
        .collect();
    let (lower, upper) = percentile_interval(&mut stats, case["confidence"].as_f64().unwrap());
    assert!(
        (lower - case["lower"].as_f64().unwrap()).abs() < 1e-12,
        "{lower}"
    );
    assert!(
        (upper - case["upper"].as_f64().unwrap()).abs() < 1e-12,
        "{upper}"
    );
}
