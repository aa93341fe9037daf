//! `vita synth`: writes the procedural benchmark world in the BridgeData V2 raw layout.

use std::path::PathBuf;

use anyhow::Result;
use vita_synth::{generate, SynthConfig};

use crate::progress::Progress;

/// Flags of `vita synth`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Folder to write (a rerun with the same settings reuses it).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Seed of the world.
    #[arg(long, default_value_t = SynthConfig::default().seed)]
    seed: u64,
    /// Trajectories of the training split.
    #[arg(long, default_value_t = SynthConfig::default().train_trajectories)]
    train: usize,
    /// Trajectories of each held-out split.
    #[arg(long, default_value_t = SynthConfig::default().eval_trajectories)]
    eval: usize,
    /// Frame width in pixels (height = 3/4).
    #[arg(long, default_value_t = SynthConfig::default().width)]
    width: usize,
}

/// Runs `vita synth`.
pub fn run(args: Args) -> Result<()> {
    let config = SynthConfig {
        seed: args.seed,
        train_trajectories: args.train,
        eval_trajectories: args.eval,
        width: args.width,
        ..SynthConfig::default()
    };
    let total = (config.train_trajectories + 6 * config.eval_trajectories) as u64;
    let mut progress = Progress::new(total, "trajectories");
    let started = std::time::Instant::now();
    let summary = generate(&args.out, &config, |_, _| progress.advance(1, ""))?;
    progress.finish();
    if summary.trajectories == 0 {
        eprintln!("{}: already holds this world", args.out.display());
    } else {
        let secs = started.elapsed().as_secs_f64();
        eprintln!(
            "{}: {} trajectories, {} frames in {secs:.1} s ({:.0} trajectories/s)",
            args.out.display(),
            summary.trajectories,
            summary.frames,
            summary.trajectories as f64 / secs.max(1e-9)
        );
    }
    Ok(())
}
