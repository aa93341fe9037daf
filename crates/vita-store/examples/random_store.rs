//! Writes a feature store of random unit embeddings in the real format (safetensors shards,
//! manifest, `store.json`), for benchmarks at dataset scale without an encoder: BridgeData V2
//! is about 60,000 trajectories of 38 frames on average (~2.3M frames).
//!
//!     cargo run --release -p vita-store --example random_store -- \
//!         --out DIR [--trajectories 60000] [--mean-frames 38] [--dim 512] [--tasks 100] \
//!         [--seed 0] [--dataset NAME] [--split NAME] [--shard I/N]
//!
//! Trajectory `i` (its frame count, its task, its embeddings) depends only on the seed and
//! `i`, so the `N` parts written with `--shard 0/N` … `--shard N-1/N` and merged with
//! `vita store merge` hold what one run without `--shard` writes. The store's encoder.json
//! says what it is (`model: "random-unit-features"`): no encoder made these numbers.

use std::path::PathBuf;
use std::process::ExitCode;

use vita_store::{
    FlushPolicy, ManifestEntry, ShardSpec, SourceSpec, StoreMeta, StoreWriter, TrajectoryFeatures,
};

/// SplitMix64: a small seeded stream (the example needs no quality beyond "random-looking").
struct Stream(u64);

impl Stream {
    fn new(seed: u64, index: u64) -> Stream {
        let mut s = Stream(seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        s.next();
        s
    }

    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// A random direction in `dim` dimensions (Gaussian, normalized).
    fn direction(&mut self, dim: usize) -> Vec<f32> {
        let mut v: Vec<f32> = (0..dim)
            .map(|_| {
                let (u1, u2) = (self.unit().max(1e-300), self.unit());
                ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
            })
            .collect();
        let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-12);
        v.iter_mut().for_each(|x| *x /= norm);
        v
    }
}

struct Args {
    out: PathBuf,
    trajectories: usize,
    mean_frames: usize,
    dim: usize,
    tasks: usize,
    seed: u64,
    dataset: String,
    split: Option<String>,
    shard: Option<ShardSpec>,
}

fn parse() -> Result<Args, String> {
    let mut args = Args {
        out: PathBuf::new(),
        trajectories: 60_000,
        mean_frames: 38,
        dim: 512,
        tasks: 100,
        seed: 0,
        dataset: "random".into(),
        split: None,
        shard: None,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or_else(|| format!("{flag} needs a value"));
        let number = |v: String| v.parse::<usize>().map_err(|e| format!("{flag} {v}: {e}"));
        match flag.as_str() {
            "--out" => args.out = PathBuf::from(value()?),
            "--trajectories" => args.trajectories = number(value()?)?,
            "--mean-frames" => args.mean_frames = number(value()?)?.max(2),
            "--dim" => args.dim = number(value()?)?.max(1),
            "--tasks" => args.tasks = number(value()?)?.max(1),
            "--seed" => args.seed = number(value()?)? as u64,
            "--dataset" => args.dataset = value()?,
            "--split" => args.split = Some(value()?),
            "--shard" => {
                let v = value()?;
                args.shard = Some(
                    ShardSpec::parse(&v)
                        .ok_or_else(|| format!("--shard {v}: expected I/N with I < N"))?,
                )
            }
            "-h" | "--help" => return Err("usage: see the top of examples/random_store.rs".into()),
            other => return Err(format!("unknown flag {other} (see --help)")),
        }
    }
    if args.out.as_os_str().is_empty() {
        return Err("--out DIR is required".into());
    }
    Ok(args)
}

fn encoder_json(dim: usize) -> Vec<u8> {
    serde_json::to_vec_pretty(&serde_json::json!({
        "context_length": 77,
        "embed_dim": dim,
        "files": {"image": "none", "text": "none", "tokenizer": "none"},
        "image_size": 224,
        "interpolation": "bicubic",
        "mean": [0.48145466, 0.4578275, 0.40821073],
        "model": "random-unit-features",
        "resize_mode": "shortest",
        "schema_version": 1,
        "std": [0.26862954, 0.26130258, 0.27577711],
        "traced_device": "none",
        "versions": {"open_clip": "none", "torch": "none"},
        "vocab_size": 49408,
        "weights": {"kind": "random-init", "preset": "random-unit-features", "seed": 0},
    }))
    .expect("a JSON value serializes")
}

fn run(args: Args) -> Result<(), String> {
    let source = SourceSpec {
        kind: vita_store::SourceKind::Manifest,
        path: format!("random-unit-features:seed={}", args.seed).into(),
        camera: "none".into(),
        stride: 1,
        max_frames: None,
        dataset: Some(args.dataset.clone()),
        expert: Some(true),
        split: args.split.clone(),
    };
    // One "encoder" for every seed (the data's seed is in the source), so that stores of
    // other seeds are features of the same encoder, as a train and a test store are.
    let meta = StoreMeta::new(&encoder_json(args.dim), args.dim, source, args.shard)
        .map_err(|e| e.to_string())?;
    let mut writer =
        StoreWriter::open(&args.out, meta, FlushPolicy::default()).map_err(|e| e.to_string())?;
    let texts: Vec<Vec<f32>> = (0..args.tasks)
        .map(|t| Stream::new(args.seed ^ 0x7E57, t as u64).direction(args.dim))
        .collect();
    let (lo, hi) = (args.mean_frames / 2, args.mean_frames * 3 / 2);
    for i in 0..args.trajectories {
        if args.shard.is_some_and(|s| !s.owns(i)) {
            continue;
        }
        let id = format!("{}/traj_{i:06}", args.dataset);
        if writer.contains(&id) {
            continue;
        }
        let mut rng = Stream::new(args.seed, i as u64);
        let frames = lo + (rng.next() as usize) % (hi - lo + 1);
        let task = (rng.next() as usize) % args.tasks;
        let mut image = Vec::with_capacity(frames * args.dim);
        for _ in 0..frames {
            image.extend(rng.direction(args.dim));
        }
        let entry = ManifestEntry {
            id,
            dataset: args.dataset.clone(),
            task: format!("random task {task}"),
            expert: true,
            split: args.split.clone(),
            frames,
            source: format!("random:{i}"),
            shard: String::new(),
            lerobot: None,
        };
        let features = TrajectoryFeatures {
            image_embeds: image,
            text_embeds: texts[task].clone(),
            frames,
            dim: args.dim,
        };
        writer.add(entry, features).map_err(|e| e.to_string())?;
    }
    let summary = writer.finish().map_err(|e| e.to_string())?;
    eprintln!(
        "random_store: {} trajectories in {} ({} added)",
        summary.trajectories,
        args.out.display(),
        summary.added
    );
    Ok(())
}

fn main() -> ExitCode {
    match parse().and_then(run) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("random_store: {e}");
            ExitCode::from(2)
        }
    }
}
