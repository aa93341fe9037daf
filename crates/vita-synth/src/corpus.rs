//! The pretraining corpus: frames of random world states, each with captions made from its
//! state and the instructions of the tasks it shows done or not done.

use std::path::Path;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::world::{captions, random_state, render, tasks, State};
use crate::{encode_jpeg, io, write_once, Error, Result, WORLD_VERSION};

/// The corpus's size and seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CorpusConfig {
    /// Seed of the states and the camera noise (a stream of its own: no corpus frame is a
    /// frame of a [`crate::generate`] world of any seed).
    pub seed: u64,
    /// Frames (image-caption records).
    pub pairs: usize,
    /// Frame width in pixels (the height is the same in world version 3, 3/4 of it in 2).
    pub width: usize,
    /// Camera noise amplitude (0-255 levels).
    pub noise: i16,
    /// The world version whose states and rendering the corpus shows (see
    /// [`crate::SynthConfig::world_version`]); recorded in `corpus.json`.
    #[serde(skip_serializing, default = "crate::latest")]
    pub world_version: u32,
}

impl Default for CorpusConfig {
    fn default() -> Self {
        CorpusConfig {
            seed: 1,
            pairs: 20_000,
            width: 128,
            noise: 6,
            world_version: WORLD_VERSION,
        }
    }
}

/// What [`generate_corpus`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CorpusSummary {
    /// Frames written (0 when the folder already held this corpus).
    pub pairs: usize,
    /// Captions written over all frames (task instructions not counted).
    pub captions: usize,
}

/// Separates the corpus's random streams from the world's trajectories'.
const STREAM: u64 = 0xC0_5C0_5C0_5C0;

/// Writes the corpus into `out`: `images/<i>.jpg` (RGB, like the world's frames),
/// `captions.jsonl` (one line per frame: `image`, `captions` with the full description of
/// the state last, `tasks` as `{text, done}`) and `corpus.json` (config, seed, world and vita
/// versions). Built beside `out` and renamed, so `out` is complete or absent; a folder that
/// already holds the same corpus is reused, another is an error. `on_frame(done, total)`
/// reports progress.
pub fn generate_corpus(
    out: &Path,
    config: &CorpusConfig,
    mut on_frame: impl FnMut(usize, usize),
) -> Result<CorpusSummary> {
    if config.pairs == 0 {
        return Err(Error::InvalidConfig {
            field: "pairs",
            reason: "need at least one frame".into(),
        });
    }
    if !(32..=4096).contains(&config.width) {
        return Err(Error::InvalidConfig {
            field: "width",
            reason: "from 32 to 4096 pixels".into(),
        });
    }
    crate::geometry_of(config.world_version)?;
    let record = serde_json::json!({
        "kind": "vita-synth-corpus",
        "vita_version": env!("CARGO_PKG_VERSION"),
        "world_version": config.world_version,
        "config": config,
        "pairs": config.pairs,
    });
    let written = write_once(out, "corpus.json", &record, |tmp| {
        write_corpus(tmp, config, &mut on_frame)
    })?;
    Ok(written.unwrap_or(CorpusSummary {
        pairs: 0,
        captions: 0,
    }))
}

/// Corpus frame `i`: a random state and its rendering, from a generator of its own.
pub(crate) fn frame(config: &CorpusConfig, i: usize) -> (State, Vec<u8>) {
    let g = crate::world::geometry(config.world_version).expect("checked by generate_corpus");
    let size = crate::frame_size(config.world_version, config.width).expect("checked");
    let mut rng = ChaCha8Rng::seed_from_u64(
        (config.seed ^ STREAM).wrapping_add((i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)),
    );
    let state = random_state(&mut rng, g);
    let rgb = render(&mut rng, &state, size, config.noise);
    (state, rgb)
}

fn write_corpus(
    root: &Path,
    config: &CorpusConfig,
    on_frame: &mut impl FnMut(usize, usize),
) -> Result<CorpusSummary> {
    let (w, h) = crate::frame_size(config.world_version, config.width).expect("checked");
    let images = root.join("images");
    std::fs::create_dir_all(&images).map_err(io(&images))?;
    let mut lines = String::new();
    let mut n_captions = 0;
    for i in 0..config.pairs {
        let (state, rgb) = frame(config, i);
        let name = format!("images/{i:06}.jpg");
        let path = root.join(&name);
        let bytes = encode_jpeg(&rgb, w, h).map_err(io(&path))?;
        std::fs::write(&path, bytes).map_err(io(&path))?;
        let caps = captions(&state);
        n_captions += caps.len();
        let tasks: Vec<serde_json::Value> = tasks(&state)
            .into_iter()
            .map(|(text, done)| serde_json::json!({"text": text, "done": done}))
            .collect();
        let line = serde_json::json!({"image": name, "captions": caps, "tasks": tasks});
        lines.push_str(&format!("{line}\n"));
        on_frame(i + 1, config.pairs);
    }
    let path = root.join("captions.jsonl");
    std::fs::write(&path, lines).map_err(io(&path))?;
    Ok(CorpusSummary {
        pairs: config.pairs,
        captions: n_captions,
    })
}
