#!/usr/bin/env python3
"""vita-metrics against the Python reference, side by side, on this machine.

    scripts/bootstrap.sh --tools && .venv/bin/python scripts/bench_metrics.py

Same work on both sides, one thread each, best of 5:
  - VOC of 10,000 trajectories x 100 frames (uniform random values):
      scipy.stats.spearmanr per trajectory (the reference), and a vectorized numpy version
      (scipy.stats.rankdata along axis 1, row-wise Pearson) as the fastest Python we know;
      Spearman + Pearson + Kendall with scipy per trajectory;
  - IQM with a 95% stratified bootstrap CI, 10,000 resamples, 10 tasks x 10 seeds:
      rliable.get_interval_estimates (the reference), and a vectorized numpy version.
Runs `cargo bench -p vita-metrics --bench metrics -- --json` for the Rust side and prints the
table with the ratios (Python time / Rust time) that docs/BENCHMARKS.md records.
"""
import json
import os
import platform
import subprocess
import sys
import time
import warnings

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

import numpy as np  # noqa: E402
import scipy.stats as st  # noqa: E402

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
REPEATS = 5


def best_of(fn, repeats=REPEATS):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def python_side():
    rng = np.random.default_rng(1)
    values = rng.random((10_000, 100))
    t = np.arange(1, 101)
    scores = rng.random((10, 10))  # runs x tasks, as rliable wants it

    def voc_scipy():
        return [st.spearmanr(v, t).statistic for v in values]

    def voc_all_scipy():
        return [(st.spearmanr(v, t).statistic, st.pearsonr(v, t).statistic,
                 st.kendalltau(v, t).statistic) for v in values]

    def voc_numpy():
        r = st.rankdata(values, axis=1)
        r -= r.mean(axis=1, keepdims=True)
        tc = t - t.mean()
        return (r @ tc) / (np.linalg.norm(r, axis=1) * np.linalg.norm(tc))

    from rliable import library as rly, metrics

    def boot_rliable():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return rly.get_interval_estimates(
                {"m": scores}, lambda m: np.array([metrics.aggregate_iqm(m)]),
                reps=10_000, random_state=np.random.RandomState(0))

    def boot_numpy():
        g = np.random.default_rng(0)
        runs, tasks = scores.shape
        idx = g.integers(0, runs, size=(10_000, runs, tasks))
        resampled = np.take_along_axis(np.broadcast_to(scores, (10_000, runs, tasks)), idx, axis=1)
        stats = st.trim_mean(resampled.reshape(10_000, -1), 0.25, axis=1)
        return np.percentile(stats, [2.5, 97.5])

    long = rng.random(1_000_000)
    long_t = np.arange(1, len(long) + 1)

    def long_voc_scipy():  # scipy's kendalltau is O(n log n) too
        return (st.spearmanr(long, long_t).statistic, st.pearsonr(long, long_t).statistic,
                st.kendalltau(long, long_t).statistic)

    return {
        "long_voc_scipy_s": best_of(long_voc_scipy, 3),
        "voc_spearman_scipy_s": best_of(voc_scipy, 3),
        "voc_spearman_numpy_s": best_of(voc_numpy),
        "voc_all_scipy_s": best_of(voc_all_scipy, 1),
        "bootstrap_rliable_s": best_of(boot_rliable, 3),
        "bootstrap_numpy_s": best_of(boot_numpy),
    }


def rust_side():
    out = subprocess.run(
        ["cargo", "bench", "-q", "-p", "vita-metrics", "--bench", "metrics", "--", "--json"],
        cwd=ROOT, check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    rust = rust_side()
    py = python_side()
    rows = [
        ("VOC Spearman, 10k traj x 100 frames", "scipy.stats.spearmanr loop", py["voc_spearman_scipy_s"], rust["voc_spearman_s"]),
        ("VOC Spearman, 10k traj x 100 frames", "numpy vectorized rankdata", py["voc_spearman_numpy_s"], rust["voc_spearman_s"]),
        ("VOC Spearman+Pearson+Kendall", "scipy loop (3 functions)", py["voc_all_scipy_s"], rust["voc_all_s"]),
        ("IQM CI, 10k reps, 10 tasks x 10 seeds", "rliable get_interval_estimates", py["bootstrap_rliable_s"], rust["bootstrap_s"]),
        ("IQM CI, 10k reps, 10 tasks x 10 seeds", "numpy vectorized", py["bootstrap_numpy_s"], rust["bootstrap_s"]),
        ("VOC Spearman+Pearson+Kendall, 1 traj x 1M frames", "scipy (3 functions)", py["long_voc_scipy_s"], rust["long_voc_s"]),
    ]
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, {platform.platform()}; "
          f"python {platform.python_version()}, numpy {np.__version__}; one thread each")
    print(f"| work | Python reference | Python ms | Rust ms | ratio |")
    print(f"|---|---|---:|---:|---:|")
    for work, ref, p, r in rows:
        print(f"| {work} | {ref} | {p * 1e3:.1f} | {r * 1e3:.2f} | {p / r:.1f}x |")


if __name__ == "__main__":
    sys.exit(main())
