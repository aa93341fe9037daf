//! Benchmark of the metrics at the sizes of the paper's protocol, one thread:
//! VOC of 10,000 trajectories × 100 frames, and a 10,000-resample stratified bootstrap of the
//! IQM on 10 tasks × 10 seeds, and VOC of one trajectory of a million frames. Prints a table, or one JSON object with `--json`
//! (what `scripts/bench_metrics.py` reads to compare with scipy/numpy/rliable side by side).
//!
//!     cargo bench -p vita-metrics --bench metrics [-- --json]

use std::hint::black_box;
use std::time::Instant;

use vita_metrics::{iqm_interval, voc, voc_spearman, BootstrapConfig};

const TRAJECTORIES: usize = 10_000;
const FRAMES: usize = 100;
const TASKS: usize = 10;
const SEEDS: usize = 10;
const REPEATS: usize = 5;
const LONG_FRAMES: usize = 1_000_000;

/// Uniform values in [0, 1) from a fixed LCG, so every run times the same data.
fn uniform(n: usize, seed: u64) -> Vec<f64> {
    let mut state = seed;
    (0..n)
        .map(|_| {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        })
        .collect()
}

/// Best wall time of `REPEATS` runs of `f`, in seconds.
fn best_of<F: FnMut() -> f64>(mut f: F) -> f64 {
    (0..REPEATS)
        .map(|_| {
            let start = Instant::now();
            black_box(f());
            start.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}

fn main() {
    let json = std::env::args().any(|a| a == "--json");
    let values = uniform(TRAJECTORIES * FRAMES, 1);
    let trajectories: Vec<&[f64]> = values.chunks(FRAMES).collect();
    let scores: Vec<Vec<f64>> = (0..TASKS).map(|t| uniform(SEEDS, 100 + t as u64)).collect();

    let voc_spearman_s = best_of(|| {
        trajectories
            .iter()
            .map(|v| voc_spearman("t", v).unwrap())
            .sum::<f64>()
    });
    let voc_all_s = best_of(|| {
        trajectories
            .iter()
            .map(|v| {
                let r = voc("t", v).unwrap();
                r.spearman + r.pearson + r.kendall
            })
            .sum::<f64>()
    });
    let config = BootstrapConfig::default();
    let bootstrap_s = best_of(|| iqm_interval(&scores, &config).unwrap().lower);
    // One very long trajectory: Kendall's tau is O(T log T) (Knight), not O(T^2).
    let long = uniform(LONG_FRAMES, 7);
    let long_voc_s = best_of(|| {
        let r = voc("long", &long).unwrap();
        r.spearman + r.pearson + r.kendall
    });

    if json {
        println!(
            "{{\"voc_spearman_s\": {voc_spearman_s}, \"voc_all_s\": {voc_all_s}, \"bootstrap_s\": {bootstrap_s}, \"long_voc_s\": {long_voc_s}}}"
        );
    } else {
        println!("vita-metrics, best of {REPEATS}, one thread");
        println!("{:<58} {:>10}", "work", "ms");
        println!(
            "{:<58} {:>10.2}",
            format!("VOC (Spearman), {TRAJECTORIES} traj x {FRAMES} frames"),
            voc_spearman_s * 1e3
        );
        println!(
            "{:<58} {:>10.2}",
            "VOC (Spearman + Pearson + Kendall), same data",
            voc_all_s * 1e3
        );
        println!(
            "{:<58} {:>10.2}",
            format!(
                "IQM bootstrap CI, {} reps, {TASKS} tasks x {SEEDS} seeds",
                config.reps
            ),
            bootstrap_s * 1e3
        );
        println!(
            "{:<58} {:>10.2}",
            format!("VOC (Spearman + Pearson + Kendall), 1 traj x {LONG_FRAMES} frames"),
            long_voc_s * 1e3
        );
    }
}
