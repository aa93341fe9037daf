//! `vita demo`: the whole protocol offline in one command (`crate::demo::run_demo`): the in-house
//! CLIP pretrained on the world's caption corpus (unless `--encoder` or
//! `--random-init-encoder`), the synthetic world, its features, VITA and the learned
//! baselines, every method evaluated with the shortcut probes, `runs/demo/report.md`.

use std::path::PathBuf;

use crate::demo::{DemoEncoder, DemoPlan};
use anyhow::Result;

use crate::args::SweepArgs;
use crate::output::{print_stdout, table};
use crate::progress::Printer;

/// Flags of `vita demo`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Folder for everything the demo makes.
    #[arg(long, value_name = "DIR", default_value = "runs/demo")]
    out: PathBuf,
    /// Run the protocol with this exported encoder (e.g. real OpenCLIP weights) instead of
    /// pretraining the in-house CLIP on the world's caption corpus.
    #[arg(long, value_name = "DIR")]
    encoder: Option<PathBuf>,
    /// Use the random-init `tiny` encoder instead of pretraining one (a pipeline check: its
    /// features carry little of the world's state).
    #[arg(long, conflicts_with = "encoder")]
    random_init_encoder: bool,
    /// Frames of the pretraining corpus.
    #[arg(long, default_value_t = 20_000, value_name = "N", value_parser = crate::args::count, allow_negative_numbers = true)]
    corpus_pairs: usize,
    /// Model preset of scripts/pretrain_clip.py: small, or tiny (seconds; for tests).
    #[arg(long, default_value = "small", value_name = "NAME")]
    pretrain_preset: String,
    /// Pretraining optimizer steps [default: the preset's].
    #[arg(long, value_name = "N", value_parser = crate::args::count, allow_negative_numbers = true)]
    pretrain_steps: Option<usize>,
    /// Training trajectories of the synthetic world.
    #[arg(long, default_value_t = 200, value_parser = crate::args::count, allow_negative_numbers = true)]
    train: usize,
    /// Trajectories of each held-out dataset (validation and test).
    #[arg(long, default_value_t = 40, value_parser = crate::args::count, allow_negative_numbers = true)]
    eval: usize,
    /// Training epochs (CLIP-FT runs 10x VITA's steps in each).
    #[arg(long, default_value_t = 40, value_parser = crate::args::count, allow_negative_numbers = true)]
    epochs: usize,
    /// Outer learning rate of the demo's training.
    #[arg(long, default_value_t = 3e-3, value_parser = crate::args::positive, allow_negative_numbers = true)]
    lr: f64,
    /// Seed of the world, the training runs and the bootstrap.
    #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
    seed: u64,
    /// Bootstrap resamples of the confidence intervals.
    #[arg(long, default_value_t = 10_000, value_parser = crate::args::count, allow_negative_numbers = true)]
    bootstrap_reps: usize,
    #[command(flatten)]
    sweep: SweepArgs,
    /// Also run the sampler ablation (five more VITA runs; the Disc@VOC table).
    #[arg(long)]
    full: bool,
    /// Also meta-train VITA with this order augmentation (reverse, shuffle, mixed; see
    /// `vita train --order-augment`) and evaluate it beside the paper's VITA as `vita-KIND`.
    #[arg(long, value_name = "KIND")]
    order_augment: Option<vita::OrderAugment>,
    /// The image tower's precision for the store: fp32 (the paper's), bf16, int8 or auto (as
    /// `vita encode --precision`). The demo's own encoder comes in all three; with
    /// `--encoder`, export it with `--precision`. Give another `--out` to keep the fp32 run.
    #[arg(long, default_value = "fp32", value_parser = crate::args::precision)]
    precision: vita::PrecisionChoice,
    /// The synthetic world's version for the demo's world and pretraining corpus (`vita synth
    /// --world-version`): 3 (the default, the shipped encoder's world) or 2 (the demos before it).
    #[arg(long, value_name = "N", default_value_t = DemoPlan::default().world_version,
          value_parser = clap::value_parser!(u32).range(2..=3), allow_negative_numbers = true)]
    world_version: u32,
}

/// Runs `vita demo`.
pub fn run(args: Args) -> Result<()> {
    let plan = DemoPlan {
        out: args.out,
        encoder: args.encoder,
        make_encoder: if args.random_init_encoder {
            DemoEncoder::RandomInitTiny
        } else {
            DemoEncoder::Pretrain {
                pairs: args.corpus_pairs,
                preset: args.pretrain_preset,
                steps: args.pretrain_steps,
            }
        },
        train: args.train,
        eval: args.eval,
        epochs: args.epochs,
        lr: args.lr,
        seed: args.seed,
        bootstrap_reps: args.bootstrap_reps,
        sweep: args.sweep.sweep(),
        full: args.full,
        order_augment: args.order_augment,
        precision: args.precision,
        world_version: args.world_version,
    };
    let mut printer = Printer::default();
    let report = crate::demo::run_demo(&plan, &mut |e| printer.show(e))?;
    eprintln!(
        "\n{}: report.md, eval/ (tables as .md/.csv/.json, plots/) in {:.0} s\n{}\n",
        plan.out.display(),
        report.seconds,
        report.disclaimer
    );
    let (header, rows) = report.eval.voc_summary();
    let header: Vec<&str> = header.iter().map(String::as_str).collect();
    print_stdout(&table(&header, &rows))?;
    if let Some((header, rows)) = report.eval.order_probes_summary() {
        let header: Vec<&str> = header.iter().map(String::as_str).collect();
        print_stdout(&format!(
            "\nVOC forward / reversed / shuffled (a frame reader flips reversed and falls to ~0 shuffled; a clock keeps its VOC):\n{}",
            table(&header, &rows)
        ))?;
    }
    Ok(())
}
