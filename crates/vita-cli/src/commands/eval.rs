//! `vita eval`: the paper's evaluation protocol (sec. 4.3–4.5, appendix F–G) on feature
//! stores: the VOC table, BinVOC, the TTT-variant ablation (at the checkpoint's settings, and
//! tuned on validation data), the inner lr × steps sweep and the plots (`vita::evaluate`, then `vita::write_report`).

use std::path::PathBuf;

use anyhow::Result;
use vita::{BootstrapConfig, EvalPlan, MethodSpec, Selection, StoreSpec};

use crate::args::{self, SweepArgs, VlmRmArgs};
use crate::output::{print_stdout, table};
use crate::progress::Printer;

/// Flags of `vita eval`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// A method: a checkpoint folder (vita, clip-ft or clip-gru, from `vita train`) or a
    /// training-free baseline, vlm-cl, vlm-rm or clock (t/T); `LABEL=SPEC` names its column
    /// (repeatable).
    #[arg(long = "method", value_name = "[LABEL=]DIR|NAME", required = true)]
    methods: Vec<String>,
    /// Feature store(s) to evaluate on (repeatable); each trajectory's dataset comes from its
    /// manifest line, or is NAME for every trajectory of a store given as `NAME=DIR`.
    #[arg(long = "store", value_name = "[NAME=]DIR", required = true)]
    stores: Vec<String>,
    /// Evaluate only these datasets (repeatable; default: every dataset in the stores).
    #[arg(long = "dataset", value_name = "NAME")]
    datasets: Vec<String>,
    /// The tables' data: only trajectories of this split (the test split); needed when the
    /// stores' trajectories carry several (a store with train, val and test: --split test).
    #[arg(long, value_name = "NAME")]
    split: Option<String>,
    /// Validation data: trajectories of this split, kept out of the tables. The sweep runs
    /// on it and every TTT variant is tuned on it (the paper's Table 6).
    #[arg(long, value_name = "NAME")]
    val_split: Option<String>,
    /// Validation data: these datasets (repeatable), kept out of the tables.
    #[arg(long = "val-dataset", value_name = "NAME")]
    val_datasets: Vec<String>,
    /// The expert dataset that scripted datasets are compared with for BinVOC (the paper's
    /// in-distribution test set).
    #[arg(long, value_name = "NAME")]
    expert_dataset: Option<String>,
    /// Treat these datasets as scripted (default: the datasets whose trajectories are all
    /// marked non-expert in the store).
    #[arg(long = "scripted", value_name = "NAME")]
    scripted: Vec<String>,
    /// Treat these datasets as expert whatever their manifest lines say.
    #[arg(long = "expert", value_name = "NAME")]
    expert: Vec<String>,
    /// The encoder the stores were made with: vlm-rm embeds its baseline prompt with it.
    #[arg(long, value_name = "DIR")]
    encoder: Option<PathBuf>,
    /// Also sweep VITA's test-time inner lr × steps (the paper's Table 4; on the validation
    /// data when there is some). The same grid tunes the TTT variants.
    #[arg(long)]
    sweep: bool,
    #[command(flatten)]
    grid: SweepArgs,
    #[command(flatten)]
    vlm_rm: VlmRmArgs,
    /// Skip the TTT-variant ablation of VITA checkpoints.
    #[arg(long)]
    no_ablation: bool,
    /// Also the shortcut probes of every method: the expert datasets reversed, shuffled, with
    /// another task's instruction and with the opposite one (open <-> close, put in <-> take
    /// out; embedded with --encoder where the stores lack it) (probes.md).
    #[arg(long)]
    probes: bool,
    /// Trajectories per dataset whose value curves are plotted.
    #[arg(long, default_value_t = 3, allow_negative_numbers = true)]
    plot_trajectories: usize,
    /// Bootstrap resamples of the confidence intervals.
    #[arg(long, default_value_t = 10_000, value_parser = args::count, allow_negative_numbers = true)]
    bootstrap_reps: usize,
    /// Coverage of the intervals.
    #[arg(long, default_value_t = 0.95, value_parser = args::confidence, allow_negative_numbers = true)]
    confidence: f64,
    /// Seed of the bootstrap.
    #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
    seed: u64,
    /// Folder for the tables (markdown, CSV, JSON) and plots.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu", value_parser = args::device)]
    device: vita::Device,
    /// Exit with status 1 (after writing the tables) if any trajectory diverged.
    #[arg(long)]
    strict: bool,
}

/// The plan of `vita eval` from its flags, and its `--out`.
pub fn plan(args: &Args) -> (EvalPlan, PathBuf) {
    let methods = args.methods.iter().map(|m| MethodSpec::parse(m)).collect();
    let stores = args.stores.iter().map(|s| StoreSpec::parse(s)).collect();
    let plan = EvalPlan {
        datasets: args.datasets.clone(),
        split: args.split.clone(),
        validation: Selection {
            split: args.val_split.clone(),
            datasets: args.val_datasets.clone(),
        },
        expert_dataset: args.expert_dataset.clone(),
        scripted: args.scripted.clone(),
        expert: args.expert.clone(),
        encoder: args.encoder.clone(),
        vlm_rm: args.vlm_rm.config(),
        sweep: args.sweep.then(|| args.grid.sweep()),
        ablation: !args.no_ablation,
        probes: args.probes,
        tuning_grid: args.grid.sweep(),
        plot_trajectories: args.plot_trajectories,
        bootstrap: BootstrapConfig {
            reps: args.bootstrap_reps,
            confidence: args.confidence,
            seed: args.seed,
        },
        device: args.device,
        ..EvalPlan::new(methods, stores)
    };
    (plan, args.out.clone())
}

/// Runs `vita eval`.
pub fn run(args: Args) -> Result<()> {
    let (plan, _) = plan(&args);
    // A file at --out is an error before the scoring, not after (the folder is made after).
    if args.out.exists() && !args.out.is_dir() {
        let path = args.out.clone();
        return Err(vita::crates::artifacts::Error::NotAFolder { path }.into());
    }
    let mut printer = Printer::default();
    let report = vita::evaluate(&plan, &mut |e| printer.show(e))?;
    let files = vita::write_report(&report, &args.out)?;
    eprintln!("{}", files.summary(&args.out));
    let (header, rows) = report.voc_summary();
    let header: Vec<&str> = header.iter().map(String::as_str).collect();
    let notes = report.diverged_notes();
    let mut text = table(&header, &rows);
    for line in report.summary_notes()? {
        text.push_str(&format!("{}\n", crate::output::with_flags(&line)));
    }
    for note in &notes {
        text.push_str(&format!("note: {}\n", crate::output::with_flags(note)));
    }
    print_stdout(&text)?;
    if args.strict && !notes.is_empty() {
        anyhow::bail!(
            "{} cells of the VOC table have diverged trajectories (--strict)",
            notes.len()
        );
    }
    Ok(())
}
