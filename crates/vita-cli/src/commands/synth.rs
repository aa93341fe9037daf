//! `vita synth`: writes the procedural benchmark world in the BridgeData V2 raw layout, or
//! (`--corpus N`) the captioned frames that pretrain the in-house CLIP.

use std::path::PathBuf;

use anyhow::Result;
use vita::{CorpusConfig, SynthConfig};

use crate::progress::Printer;

/// Flags of `vita synth`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Folder to write (a rerun with the same settings reuses it).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Seed of the world [default: 0], or of the corpus [default: 1].
    #[arg(long, allow_negative_numbers = true)]
    seed: Option<u64>,
    /// Write a pretraining corpus of N captioned frames of random world states instead of
    /// the trajectories (for scripts/pretrain_clip.py).
    #[arg(long, value_name = "N", value_parser = crate::args::count, allow_negative_numbers = true)]
    corpus: Option<usize>,
    /// Trajectories of the training split.
    #[arg(long, default_value_t = SynthConfig::default().train_trajectories, allow_negative_numbers = true)]
    train: usize,
    /// Trajectories of each held-out split.
    #[arg(long, default_value_t = SynthConfig::default().eval_trajectories, allow_negative_numbers = true)]
    eval: usize,
    /// Frame width in pixels (square frames in world version 3; height = 3/4 in 2).
    #[arg(long, default_value_t = SynthConfig::default().width, allow_negative_numbers = true)]
    width: usize,
    /// The world's version: 3 (objects several encoder patches across, "in", "on", "held"
    /// and "stacked" drawn as clear geometry) or 2 (the world through vita 0.2, rendered
    /// bit-identically, for its stores and results).
    #[arg(long, value_name = "N", default_value_t = SynthConfig::default().world_version,
          value_parser = clap::value_parser!(u32).range(2..=3), allow_negative_numbers = true)]
    world_version: u32,
}

/// What `vita synth` writes: the world or a corpus, into `out`.
pub enum Plan {
    /// The benchmark world's trajectories.
    World(PathBuf, SynthConfig),
    /// A pretraining corpus of captioned frames.
    Corpus(PathBuf, CorpusConfig),
}

/// The plan of `vita synth` from its flags.
pub fn plan(args: Args) -> Plan {
    match args.corpus {
        Some(pairs) => Plan::Corpus(
            args.out,
            CorpusConfig {
                seed: args.seed.unwrap_or(CorpusConfig::default().seed),
                pairs,
                width: args.width,
                world_version: args.world_version,
                ..CorpusConfig::default()
            },
        ),
        None => Plan::World(
            args.out,
            SynthConfig {
                seed: args.seed.unwrap_or(SynthConfig::default().seed),
                train_trajectories: args.train,
                eval_trajectories: args.eval,
                width: args.width,
                world_version: args.world_version,
                ..SynthConfig::default()
            },
        ),
    }
}

/// Runs `vita synth`.
pub fn run(args: Args) -> Result<()> {
    let mut printer = Printer::default();
    match plan(args) {
        Plan::Corpus(out, config) => {
            vita::synthesize_corpus(&out, &config, &mut |e| printer.show(e))?;
        }
        Plan::World(out, config) => {
            vita::synthesize(&out, &config, &mut |e| printer.show(e))?;
        }
    }
    Ok(())
}
