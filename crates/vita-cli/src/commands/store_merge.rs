//! `vita store merge`: joins the parts of a `--shard i/n` job array.

use std::path::PathBuf;

use anyhow::Result;
use vita::merge_stores;

use crate::output::print_stdout;

/// Flags of `vita store merge`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The merged store to create (must not exist).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// The stores to join (same encoder and input settings, distinct trajectories).
    #[arg(value_name = "STORE", required = true, num_args = 1..)]
    stores: Vec<PathBuf>,
}

/// Runs `vita store merge`.
pub fn run(args: Args) -> Result<()> {
    let inputs: Vec<&std::path::Path> = args.stores.iter().map(PathBuf::as_path).collect();
    let report = merge_stores(&inputs, &args.out)?;
    print_stdout(&format!(
        "{}: merged {} stores, {} trajectories, {} frames\n",
        args.out.display(),
        inputs.len(),
        report.trajectories,
        report.frames
    ))
}
