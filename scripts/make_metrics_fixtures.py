#!/usr/bin/env python3
"""Writes the golden fixtures of vita-metrics' tests, from scipy and rliable.

    scripts/bootstrap.sh --tools && .venv/bin/python scripts/make_metrics_fixtures.py

Outputs (committed; the Rust tests read them and need no Python):
  crates/vita-metrics/tests/fixtures/correlations.json  spearmanr / pearsonr / kendalltau(b)
      of values against the frame index (NaN, written as null, where scipy gives NaN)
  crates/vita-metrics/tests/fixtures/trim_mean.json     scipy.stats.trim_mean(x, 0.25)
  crates/vita-metrics/tests/fixtures/bootstrap.json     rliable's stratified bootstrap IQM CI
      (10,000 resamples) on a runs x tasks matrix under several seeds, and a ragged
      stratified bootstrap replayed from explicit resample indices
"""
import json
import os
import sys
import warnings

import numpy as np
import scipy
import scipy.stats as st

OUT = os.path.join(os.path.dirname(__file__), "..", "crates", "vita-metrics", "tests", "fixtures")
rng = np.random.default_rng(20261213)


def nan_to_none(x):
    x = float(x)
    return None if np.isnan(x) else x


def correlation_cases():
    cases = []
    kinds = ["uniform", "ties", "trend", "step", "constant", "reversed", "signed_zero", "large"]
    for i in range(320):
        kind = kinds[i % len(kinds)]
        n = int(rng.integers(2, 150))
        if kind == "uniform":
            v = rng.random(n)
        elif kind == "ties":
            v = np.round(rng.random(n), 1)
        elif kind == "trend":
            v = np.linspace(0, 1, n) + rng.normal(0, 0.2, n)
        elif kind == "step":
            v = np.repeat(rng.random(4), -(-n // 4))[:n]
        elif kind == "constant":
            v = np.full(n, float(rng.random()))
        elif kind == "reversed":
            v = np.linspace(1, 0, n) + rng.normal(0, 0.05, n)
        elif kind == "signed_zero":
            v = rng.choice([-0.0, 0.0, 1.0, -1.0], n)
        else:
            v = rng.normal(0, 1e6, n) + 1e9
        t = np.arange(1, n + 1)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cases.append({
                "kind": kind,
                "values": [float(x) for x in v],
                "spearman": nan_to_none(st.spearmanr(v, t).statistic),
                "pearson": nan_to_none(st.pearsonr(v, t).statistic) if n > 2 or v[0] != v[1] else None,
                "kendall": nan_to_none(st.kendalltau(v, t).statistic),
            })
    return cases


def trim_mean_cases():
    cases = []
    for i in range(240):
        n = int(rng.integers(1, 80))
        x = rng.normal(0, 1, n) if i % 2 else np.round(rng.random(n) * 5)
        cases.append({"scores": [float(v) for v in x], "iqm": float(st.trim_mean(x, 0.25))})
    return cases


def rliable_cases():
    from rliable import library as rly, metrics

    iqm = lambda m: np.array([metrics.aggregate_iqm(m)])
    cases = []
    for runs, tasks in [(10, 10), (5, 3), (3, 8)]:
        scores = rng.beta(2, 2, size=(runs, tasks))
        intervals = []
        for seed in range(8):
            point, ci = rly.get_interval_estimates(
                {"m": scores}, iqm, reps=10_000, random_state=np.random.RandomState(seed))
            intervals.append([float(ci["m"][0][0]), float(ci["m"][1][0])])
        cases.append({
            # strata[task] = the runs of that task (rliable's matrix is runs x tasks)
            "strata": [[float(x) for x in scores[:, t]] for t in range(tasks)],
            "iqm": float(point["m"][0]),
            "reps": 10_000,
            "confidence": 0.95,
            "rliable_intervals_by_seed": intervals,
        })
    return cases


def replay_case():
    """Ragged strata; resample indices drawn here and saved, CI from numpy's percentile."""
    strata = [rng.normal(t, 1, int(rng.integers(1, 7))) for t in range(5)]
    reps = 400
    indices, stats = [], []
    for _ in range(reps):
        idx = [rng.integers(0, len(s), len(s)) for s in strata]
        pooled = np.concatenate([s[i] for s, i in zip(strata, idx)])
        indices.append([[int(j) for j in i] for i in idx])
        stats.append(st.trim_mean(pooled, 0.25))
    lower, upper = np.percentile(stats, [2.5, 97.5])
    return {
        "strata": [[float(x) for x in s] for s in strata],
        "confidence": 0.95,
        "indices": indices,
        "lower": float(lower),
        "upper": float(upper),
    }


def write(name, payload):
    path = os.path.join(OUT, name)
    payload = {"generated_by": "scripts/make_metrics_fixtures.py",
               "versions": {"numpy": np.__version__, "scipy": scipy.__version__,
                            "python": sys.version.split()[0]},
               **payload}
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(payload, f, allow_nan=False)
        f.write("\n")
    os.replace(tmp, path)
    print(f"wrote {os.path.relpath(path)}")


if __name__ == "__main__":
    os.makedirs(OUT, exist_ok=True)
    write("correlations.json", {"cases": correlation_cases()})
    write("trim_mean.json", {"cases": trim_mean_cases()})
    import rliable
    write("bootstrap.json", {"rliable_version": getattr(rliable, "__version__", "1.2.0"),
                             "rliable": rliable_cases(), "replay": replay_case()})
