//! `vita train`: meta-trains the VITA value head on feature stores, or trains a learned
//! baseline (CLIP-FT, CLIP-GRU) on the same windows.

use std::path::PathBuf;

use anyhow::Result;
use vita::{MethodKind, SamplerKind, Selection, TrainPlan};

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
    /// Train only on this split of the stores (a manifest entry's "split"); needed when the
    /// stores' trajectories carry more than one.
    #[arg(long, value_name = "NAME")]
    split: Option<String>,
    /// What to train: vita; clip-ft (supervised regression on shuffled frames, 10x VITA's
    /// optimizer steps, as in the paper); or clip-gru (on VITA's windows).
    #[arg(long, default_value = "vita", value_parser = args::method(false))]
    method: MethodKind,
    /// Checkpoint folder to write.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    #[command(flatten)]
    training: args::TrainingArgs,
    /// Window sampler (overrides the config): dissimilarity (the paper's), random or full.
    #[arg(long, value_parser = args::sampler())]
    sampler: Option<SamplerKind>,
    /// Meta-train on some windows played out of order (an option beside the paper's method,
    /// which plays all forward): reverse, shuffle or mixed, each frame labelled with its true
    /// progress, so the fast weights' drift stops passing for progress (overrides the config).
    #[arg(long, value_name = "KIND")]
    order_augment: Option<vita::OrderAugment>,
    /// The fraction of the windows --order-augment changes [default: 0.5].
    #[arg(long, value_name = "F", value_parser = crate::args::share, allow_negative_numbers = true)]
    order_augment_frac: Option<f64>,
    /// How VITA's meta-gradient is computed: fused (by hand, no autograd graph; the default
    /// on the CPU) or autograd (the reference; always on a GPU). The same gradient up to
    /// rounding (overrides the config).
    #[arg(long, value_name = "HOW")]
    meta_gradient: Option<vita::MetaGradient>,
    /// A store whose expert trajectories give the validation VOC after every epoch.
    #[arg(long, value_name = "DIR")]
    val_store: Option<PathBuf>,
    /// Validate on this split (of --val-store, or else of the training stores).
    #[arg(long, value_name = "NAME")]
    val_split: Option<String>,
    /// Validate on these datasets (of --val-store, or else of the training stores; repeatable).
    #[arg(long = "val-dataset", value_name = "NAME")]
    val_datasets: Vec<String>,
    /// Continue the run in --out from its last completed epoch.
    #[arg(long)]
    resume: bool,
    /// cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu", value_parser = args::device)]
    device: vita::Device,
}

/// The plan of `vita train` from its flags (reading `--config`).
pub fn plan(args: Args) -> Result<TrainPlan> {
    let mut config = args.training.resolve(args.sampler)?;
    if let Some(kind) = args.order_augment {
        config.train.order_augment = kind;
    }
    if let Some(frac) = args.order_augment_frac {
        config.train.order_augment_frac = frac;
    }
    if let Some(how) = args.meta_gradient {
        config.train.meta_gradient = how;
    }
    let plan = TrainPlan {
        method: args.method,
        stores: args.stores,
        data: Selection {
            split: args.split,
            datasets: args.datasets,
        },
        out: args.out,
        config,
        val_store: args.val_store,
        val: Selection {
            split: args.val_split,
            datasets: args.val_datasets,
        },
        resume: args.resume,
        device: args.device,
    };
    Ok(plan)
}

/// Runs `vita train`.
pub fn run(args: Args) -> Result<()> {
    let plan = plan(args)?;
    let mut printer = Printer::default();
    vita::run_training(&plan, &mut |e| printer.show(e))?;
    Ok(())
}
