//! `vita experiment samplers`: the sampler ablation (the paper's Table 5) in one command
//! (`vita::run_sampler_experiment`): VITA meta-trained with FT (8,-), Rand (8,8),
//! Diss (8,4), Diss (4,8) and Diss (8,8), and the Disc@VOC table of the five checkpoints.

use std::path::PathBuf;

use anyhow::Result;
use vita::{BootstrapConfig, SamplerExperiment, Selection};

use crate::args;
use crate::output::print_stdout;
use crate::progress::Printer;

/// Flags of `vita experiment samplers`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Feature store(s): the training split's expert trajectories, and the test split's
    /// expert reference and scripted datasets.
    #[arg(long = "store", value_name = "DIR", required = true)]
    stores: Vec<PathBuf>,
    /// The training split (needed when the stores' trajectories carry several).
    #[arg(long, value_name = "NAME")]
    split: Option<String>,
    /// Train only on these datasets (repeatable; default: all of the split).
    #[arg(long = "dataset", value_name = "NAME")]
    datasets: Vec<String>,
    /// The split of the expert reference and the scripted datasets.
    #[arg(long, value_name = "NAME")]
    test_split: Option<String>,
    /// The expert dataset that the scripted datasets are compared with.
    #[arg(long, value_name = "NAME")]
    expert_dataset: String,
    /// Folder for checkpoints/<sampler>/ and eval/ (disc_voc.md and the VOC tables).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// The settings of all five runs, as for `vita train` (the sampler is set per run;
    /// --seed also seeds the bootstrap).
    #[command(flatten)]
    training: args::TrainingArgs,
    /// Bootstrap resamples of the VOC tables' intervals.
    #[arg(long, default_value_t = 10_000, value_parser = crate::args::count, allow_negative_numbers = true)]
    bootstrap_reps: usize,
    /// cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu", value_parser = args::device)]
    device: vita::Device,
}

/// The plan of `vita experiment samplers` from its flags (reading `--config`).
pub fn plan(args: Args) -> Result<SamplerExperiment> {
    Ok(SamplerExperiment {
        stores: args.stores,
        train: Selection {
            split: args.split,
            datasets: args.datasets,
        },
        test_split: args.test_split,
        expert_dataset: args.expert_dataset,
        out: args.out,
        config: args.training.resolve(None)?,
        bootstrap: BootstrapConfig {
            reps: args.bootstrap_reps,
            seed: args.training.seed.unwrap_or(0),
            ..BootstrapConfig::default()
        },
        device: args.device,
    })
}

/// Runs `vita experiment samplers`.
pub fn run(args: Args) -> Result<()> {
    let plan = plan(args)?;
    let mut printer = Printer::default();
    let report = vita::run_sampler_experiment(&plan, &mut |e| printer.show(e))?;
    print_stdout(&report.markdown)
}
