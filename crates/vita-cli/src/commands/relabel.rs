//! `vita relabel`: an offline-RL dataset (`.npz`, D4RL layout) with rewards from a method's
//! values, for d3rlpy and the like.

use std::path::PathBuf;

use anyhow::{bail, Result};
use vita::relabel::{Embeddings, RelabelPlan, RewardKind};

use crate::args::{self, MethodArgs};
use crate::progress::Printer;

/// Flags of `vita relabel`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The dataset: an .npz with rewards, terminals and/or timeouts, frames [N, H, W, 3] uint8
    /// or frame_paths [N], and tasks [N] (or --task); every other array is copied through.
    #[arg(long, value_name = "FILE.npz", required_if_eq("format", "npz"))]
    input: Option<PathBuf>,
    /// Where the relabelled .npz goes (rewards replaced, the original kept as rewards_env,
    /// the values and the provenance added), or with --format lerobot the Parquet table; a
    /// rerun after a crash resumes it.
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// npz (a D4RL-style .npz, --input) or lerobot (the episodes of a --store encoded with
    /// `vita encode --lerobot`, as a Parquet table of episode_index, frame_index, index,
    /// reward, value that joins onto the dataset's own tables).
    #[arg(long, value_enum, default_value = "npz")]
    format: RelabelFormat,
    #[command(flatten)]
    method: MethodArgs,
    /// The encoder folder the method's features come from: it embeds the dataset's frames
    /// (with --store only VLM-RM's baseline prompt).
    #[arg(long, value_name = "DIR", required_unless_present = "store")]
    encoder: Option<PathBuf>,
    /// A feature store with every episode's embeddings instead of frames: the dataset's
    /// episode_ids [N] name each step's trajectory (its task text is the store's).
    #[arg(long, value_name = "DIR", conflicts_with = "task")]
    store: Option<PathBuf>,
    /// The task text of every episode (instead of the dataset's tasks array).
    #[arg(long, value_parser = args::text)]
    task: Option<String>,
    /// value (r_t = V_t) or delta (r_t = V_{t+1} − V_t, 0 at an episode's last step).
    #[arg(long, value_enum, default_value = "value")]
    reward: Reward,
    /// Frames per forward pass of the image tower (also the frames read at a time: an
    /// episode of any length needs one batch of pixels in memory).
    #[arg(long, default_value_t = 32, value_parser = args::count, allow_negative_numbers = true)]
    batch: usize,
    /// Largest frame to read, in pixels (the frames array's header or each image file's,
    /// checked before reading; larger frames stop the run with an error).
    #[arg(long, value_name = "N", default_value_t = args::DEFAULT_MAX_PIXELS, value_parser = args::count, allow_negative_numbers = true)]
    max_pixels: usize,
    /// Input arrays to leave out of the output, comma-separated (e.g. frames, once the rewards
    /// are in: IQL needs only states and actions); every other array is copied.
    #[arg(long, value_name = "NAME", value_delimiter = ',')]
    drop: Vec<String>,
    /// cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu", value_parser = args::device)]
    device: vita::Device,
}

/// `--format`.
#[derive(Debug, Clone, Copy, PartialEq, clap::ValueEnum)]
enum RelabelFormat {
    /// A D4RL-style .npz.
    Npz,
    /// A Parquet table for a LeRobot dataset.
    Lerobot,
}

/// `--reward`.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum Reward {
    /// The value itself.
    Value,
    /// The value's change to the next step (potential-based shaping).
    Delta,
}

/// Runs `vita relabel`.
pub fn run(args: Args) -> Result<()> {
    let method = args.method.open(args.device, args.encoder.clone())?;
    let reward = match args.reward {
        Reward::Value => RewardKind::Value,
        Reward::Delta => RewardKind::Delta,
    };
    if args.format == RelabelFormat::Lerobot {
        let (Some(store), None, None, true) =
            (&args.store, &args.input, &args.task, args.drop.is_empty())
        else {
            bail!("--format lerobot relabels the episodes of --store DIR (encoded with `vita encode --lerobot`), each with its stored task: it takes no --input, --task or --drop");
        };
        let columns = vita::lerobot::Columns::Rewards(reward);
        let options = args.method.score_options();
        return super::lerobot::write(&method, store, &[], &args.out, columns, options);
    }
    let Some(input) = args.input else {
        bail!("give --input FILE.npz");
    };
    let encoder = match (&args.encoder, &args.store) {
        (Some(dir), None) => Some(vita::Encoder::load(dir, args.device)?),
        _ => None,
    }
    .map(|e| e.with_max_pixels(args.max_pixels as u64));
    let embeddings = match (&encoder, &args.encoder, &args.store) {
        (_, _, Some(store)) => Embeddings::Store(store),
        (Some(encoder), Some(dir), None) => Embeddings::Encode { encoder, dir },
        _ => bail!("give --encoder DIR (frames in the dataset) or --store DIR (their features)"),
    };
    let plan = RelabelPlan {
        input,
        output: args.out,
        task: args.task,
        reward,
        options: args.method.score_options(),
        batch: args.batch,
        drop: args.drop,
    };
    let mut printer = Printer::default();
    let summary = vita::relabel::relabel(&method, embeddings, &plan, &mut |e| printer.show(e))?;
    let resumed = match summary.resumed {
        0 => String::new(),
        n => format!(" ({n} from the interrupted run)"),
    };
    eprintln!(
        "wrote {}: {} episodes, {} steps{resumed}; {} rewards, mean {:.4} (the original in rewards_env)",
        plan.output.display(),
        summary.episodes,
        summary.steps,
        plan.reward,
        summary.mean_reward
    );
    Ok(())
}
