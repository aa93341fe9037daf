//! Times frame-by-frame scoring from embeddings (`Method::step_episode`, what `vita serve`
//! and the Python `Episode.step` run), for the Python bindings' benchmark
//! (scripts/bench_python.py):
//!
//!     cargo run --release -p vita-core --example step_episode -- CHECKPOINT [FRAMES] [REPS]
//!
//! Prints `{"us_per_frame": ..., "score_us_per_frame": ...}`: the best of REPS episodes of FRAMES
//! random unit embeddings stepped one by one, and of REPS calls of `score_features` (what the
//! Python `Method.score` runs, with its checks) on the whole trajectory.

use std::time::Instant;

use vita_core::{
    check_normalized, score_features, Method, MethodOptions, ScoreOptions, TrajectoryFeatures,
};

fn unit(seed: &mut u64, d: usize) -> Vec<f32> {
    let mut x: Vec<f32> = (0..d)
        .map(|_| {
            *seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((*seed >> 40) as f32 / (1u64 << 24) as f32) - 0.5
        })
        .collect();
    let norm = x.iter().map(|v| v * v).sum::<f32>().sqrt();
    x.iter_mut().for_each(|v| *v /= norm);
    x
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let checkpoint = args
        .first()
        .ok_or("usage: step_episode CHECKPOINT [FRAMES] [REPS]")?;
    let frames: usize = args.get(1).map_or(Ok(120), |a| a.parse())?;
    let reps: usize = args.get(2).map_or(Ok(20), |a| a.parse())?;
    let method = Method::open(checkpoint, &MethodOptions::default())?;
    let d = method
        .embed_dim()
        .ok_or("a checkpoint with an embedding width")?;
    let mut seed = 0;
    let text = unit(&mut seed, d);
    let images: Vec<Vec<f32>> = (0..frames).map(|_| unit(&mut seed, d)).collect();
    let mut best = f64::INFINITY;
    for _ in 0..reps {
        let mut episode = method.start_episode(&text, &ScoreOptions::default())?;
        let start = Instant::now();
        for image in &images {
            std::hint::black_box(method.step_episode(&mut episode, image)?);
        }
        best = best.min(start.elapsed().as_secs_f64());
    }
    let flat: Vec<f32> = images.concat();
    let mut best_score = f64::INFINITY;
    for _ in 0..reps {
        let features = TrajectoryFeatures {
            frames,
            dim: d,
            image_embeds: flat.clone(),
            text_embeds: text.clone(),
        };
        let start = Instant::now();
        check_normalized("embeddings", &features)?;
        let scored = score_features(
            &method,
            features,
            "embeddings".into(),
            &ScoreOptions::default(),
        )?;
        std::hint::black_box(scored);
        best_score = best_score.min(start.elapsed().as_secs_f64());
    }
    println!(
        "{{\"us_per_frame\": {}, \"score_us_per_frame\": {}}}",
        best / frames as f64 * 1e6,
        best_score / frames as f64 * 1e6
    );
    Ok(())
}
