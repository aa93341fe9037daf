//! `vita`: VITA value functions for robot videos, from the command line.
//!
//! A thin layer over the workspace's libraries: each subcommand lives in `commands/`, parses
//! its flags and files, calls a library and prints the result. Exit codes: 0 success, 1 bad
//! input or usage, 2 internal failure.

mod args;
mod commands;
mod demo;
mod output;
mod progress;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// VITA: zero-shot value functions for robot videos via test-time adaptation.
#[derive(Debug, Parser)]
#[command(name = "vita", version, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// The whole command tree (every subcommand and flag), for the names in messages.
pub(crate) fn cli_command() -> clap::Command {
    <Cli as clap::CommandFactory>::command()
}

/// `vita args…` parsed as the command line would be (the demo's recorded commands are run
/// through this, so each one it prints is one `vita` takes).
pub(crate) fn parse_command<I: IntoIterator<Item = String>>(
    args: I,
) -> Result<Command, clap::Error> {
    Cli::try_parse_from(std::iter::once("vita".to_string()).chain(args)).map(|cli| cli.command)
}

#[derive(Debug, Subcommand)]
pub(crate) enum Command {
    /// The whole protocol offline: in-house CLIP, synthetic world, training, evaluation, report.
    Demo(Box<commands::demo::Args>),
    /// Evaluation metrics (VOC, IQM with bootstrap CIs) on values or scores you already have.
    #[command(subcommand)]
    Metrics(MetricsCommand),
    /// Encode a dataset (BridgeData V2, a LeRobot dataset or a JSONL manifest) into a feature store.
    Encode(Box<commands::encode::Args>),
    /// Meta-train the VITA value head (or a learned baseline) on feature stores.
    Train(Box<commands::train::Args>),
    /// Per-frame values of one trajectory from a checkpoint or a training-free baseline.
    Score(Box<commands::score::Args>),
    /// Values over HTTP for closed-loop control: episodes, one frame at a time, many at once.
    Serve(Box<commands::serve::Args>),
    /// Rewards for offline RL: an .npz dataset relabelled with a method's per-step values.
    Relabel(Box<commands::relabel::Args>),
    /// The paper's evaluation: VOC table, BinVOC, TTT ablation, sweep and plots.
    Eval(Box<commands::eval::Args>),
    /// Experiments of several training runs: `samplers` (the paper's sampler ablation).
    #[command(subcommand)]
    Experiment(ExperimentCommand),
    /// Write the procedural benchmark world (BridgeData V2 layout) for the offline demo.
    Synth(commands::synth::Args),
    /// Check or merge feature stores.
    #[command(subcommand)]
    Store(StoreCommand),
    /// Show the version, the libtorch this binary links and whether CUDA is usable.
    Info(commands::info::Args),
}

#[derive(Debug, Subcommand)]
enum StoreCommand {
    /// Validate a store: every shard, every manifest line, every tensor's shape and values.
    Check(commands::store_check::Args),
    /// Join stores made with `vita encode --shard I/N` into one.
    Merge(commands::store_merge::Args),
}

#[derive(Debug, Subcommand)]
pub(crate) enum ExperimentCommand {
    /// Meta-train VITA with the five samplers of the paper's Table 5 and write Disc@VOC.
    Samplers(Box<commands::experiment_samplers::Args>),
}

#[derive(Debug, Subcommand)]
enum MetricsCommand {
    /// Value-Order Correlation of per-frame values, per trajectory and per dataset.
    Voc(commands::metrics_voc::Args),
    /// Interquartile mean of per-(task, seed) scores with a stratified bootstrap CI, per method.
    Iqm(commands::metrics_iqm::Args),
}

fn main() -> ExitCode {
    // libtorch frees and reallocates the same large tensors every training step.
    vita::keep_freed_memory();
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(err) => {
            // --help and --version print to stdout and succeed; usage errors exit 1. A bad
            // flag value is one line, as every other error (clap adds a --help tip).
            use clap::error::ErrorKind;
            if err.kind() == ErrorKind::ValueValidation {
                let text = err.to_string();
                eprintln!("{}", text.lines().next().unwrap_or_default());
                return ExitCode::from(1);
            }
            let code = if err.use_stderr() { 1 } else { 0 };
            let _ = err.print();
            return ExitCode::from(code);
        }
    };
    let result = match cli.command {
        Command::Metrics(MetricsCommand::Voc(args)) => commands::metrics_voc::run(args),
        Command::Metrics(MetricsCommand::Iqm(args)) => commands::metrics_iqm::run(args),
        Command::Encode(args) => commands::encode::run(*args),
        Command::Train(args) => commands::train::run(*args),
        Command::Synth(args) => commands::synth::run(args),
        Command::Score(args) => commands::score::run(*args),
        Command::Relabel(args) => commands::relabel::run(*args),
        Command::Serve(args) => commands::serve::run(*args),
        Command::Demo(args) => commands::demo::run(*args),
        Command::Eval(args) => commands::eval::run(*args),
        Command::Experiment(ExperimentCommand::Samplers(args)) => {
            commands::experiment_samplers::run(*args)
        }
        Command::Store(StoreCommand::Check(args)) => commands::store_check::run(args),
        Command::Store(StoreCommand::Merge(args)) => commands::store_merge::run(args),
        Command::Info(args) => commands::info::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {}", output::render(&err));
            ExitCode::from(if output::is_internal(&err) { 2 } else { 1 })
        }
    }
}
