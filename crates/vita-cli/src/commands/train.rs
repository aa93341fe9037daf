//! `vita train`: meta-trains the VITA value head on feature stores, or trains a learned
//! baseline (CLIP-FT, CLIP-GRU) on the same windows.

use std::path::PathBuf;

use anyhow::Result;
use vita::{MethodKind, SamplerKind, TrainPlan, TrainingConfig};

use crate::args;
use crate::progress::Printer;

/// Flags of `vita train`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Feature store(s) to train on (their expert trajectories).
    #[arg(long = "store", value_name = "DIR", required = true)]
    stores: Vec<PathBuf>,
    /// Train only on these datasets of the stores (repeatable; default: all).
    #[arg(long = "dataset", value_name = "NAME")]
    datasets: Vec<String>,
    /// What to train: vita, or a learned baseline on the same windows, clip-ft (10x the
    /// optimizer steps, as in the paper) or clip-gru.
    #[arg(long, default_value = "vita", value_parser = args::method(false))]
    method: MethodKind,
    /// Checkpoint folder to write.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// JSON config: {"head": {...}, "train": {...}, "inner": {...}, "baseline": {...}} (any
    /// part may be left out; "baseline" holds CLIP-FT/CLIP-GRU widths).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Epochs (overrides the config; for CLIP-FT, VITA-equivalent epochs, run 10x).
    #[arg(long)]
    epochs: Option<usize>,
    /// Seed of the initialization, shuffles and sampler (overrides the config).
    #[arg(long)]
    seed: Option<u64>,
    /// Window sampler (overrides the config): dissimilarity (the paper's), random or full.
    #[arg(long, value_parser = args::sampler())]
    sampler: Option<SamplerKind>,
    /// A store whose expert trajectories give the validation VOC after every epoch.
    #[arg(long, value_name = "DIR")]
    val_store: Option<PathBuf>,
    /// Continue the run in --out from its last completed epoch.
    #[arg(long)]
    resume: bool,
    /// cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu", value_parser = args::device)]
    device: vita::Device,
}

/// Runs `vita train`.
pub fn run(args: Args) -> Result<()> {
    let config: TrainingConfig = match &args.config {
        Some(path) => vita::read_json(path)?,
        None => TrainingConfig::default(),
    };
    let plan = TrainPlan {
        method: args.method,
        stores: args.stores,
        datasets: args.datasets,
        out: args.out,
        config: config.with_overrides(args.epochs, args.seed, args.sampler),
        val_store: args.val_store,
        resume: args.resume,
        device: args.device,
    };
    let mut printer = Printer::default();
    vita::run_training(&plan, &mut |e| printer.show(e))?;
    Ok(())
}
