//! `vita synth`: writes the procedural benchmark world in the BridgeData V2 raw layout.

use std::path::PathBuf;

use anyhow::Result;
use vita::SynthConfig;

use crate::progress::Printer;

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
    let mut printer = Printer::default();
    vita::synthesize(&args.out, &config, &mut |e| printer.show(e))?;
    Ok(())
}
