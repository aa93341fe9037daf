//! `vita relabel`: an offline-RL dataset (`.npz`, D4RL layout) with rewards from a method's
//! values, for d3rlpy and the like.

use std::path::PathBuf;

use anyhow::{bail, Result};
use vita::relabel::{Embeddings, RelabelPlan, RewardKind};
use vita::{Method, MethodKind, MethodOptions, Mode, ScoreOptions};

use crate::args::{self, VlmRmArgs};
use crate::progress::Printer;

/// Flags of `vita relabel`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The dataset: an .npz with rewards, terminals and/or timeouts, frames [N, H, W, 3] uint8
    /// or frame_paths [N], and tasks [N] (or --task); every other array is copied through.
    #[arg(long, value_name = "FILE.npz")]
    input: PathBuf,
    /// Where the relabelled .npz goes (rewards replaced, the original kept as rewards_env,
    /// the values and the provenance added); a rerun after a crash resumes it.
    #[arg(long, value_name = "FILE.npz")]
    out: PathBuf,
    /// Checkpoint folder (made by `vita train`, any --method).
    #[arg(
        long,
        value_name = "DIR",
        required_unless_present = "method",
        conflicts_with = "method"
    )]
    checkpoint: Option<PathBuf>,
    /// A training-free baseline instead of a checkpoint: vlm-cl or vlm-rm.
    #[arg(long, value_name = "NAME", value_parser = args::method(true))]
    method: Option<MethodKind>,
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
    /// How VITA's fast weights adapt (vita, reset, window, trajectory, frozen).
    #[arg(long, default_value = "vita", value_parser = args::mode())]
    mode: Mode,
    /// Inner learning rate η (default: the checkpoint's).
    #[arg(long, value_parser = args::positive)]
    inner_lr: Option<f64>,
    /// Inner steps per frame t_ep (default: the checkpoint's).
    #[arg(long, value_parser = args::count)]
    inner_steps: Option<usize>,
    /// Frames of window mode's update (default: the checkpoint's training window).
    #[arg(long, value_parser = args::count)]
    window: Option<usize>,
    #[command(flatten)]
    vlm_rm: VlmRmArgs,
    /// Frames per forward pass of the image tower.
    #[arg(long, default_value_t = 32, value_parser = args::count)]
    batch: usize,
    /// cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu", value_parser = args::device)]
    device: vita::Device,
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
    let options = MethodOptions {
        device: args.device,
        encoder: args.encoder.clone(),
        vlm_rm: args.vlm_rm.config(),
    };
    let method = match (&args.checkpoint, args.method) {
        (Some(dir), _) => Method::from_checkpoint(dir, args.device)?,
        (None, Some(kind)) => Method::training_free(kind, &options)?,
        (None, None) => bail!("give --checkpoint DIR or --method vlm-cl|vlm-rm"),
    };
    let encoder = match (&args.encoder, &args.store) {
        (Some(dir), None) => Some(vita::Encoder::load(dir, args.device)?),
        _ => None,
    };
    let embeddings = match (&encoder, &args.encoder, &args.store) {
        (_, _, Some(store)) => Embeddings::Store(store),
        (Some(encoder), Some(dir), None) => Embeddings::Encode { encoder, dir },
        _ => bail!("give --encoder DIR (frames in the dataset) or --store DIR (their features)"),
    };
    let plan = RelabelPlan {
        input: args.input,
        output: args.out,
        task: args.task,
        reward: match args.reward {
            Reward::Value => RewardKind::Value,
            Reward::Delta => RewardKind::Delta,
        },
        options: ScoreOptions {
            mode: Some(args.mode),
            inner_lr: args.inner_lr,
            inner_steps: args.inner_steps,
            window: args.window,
        },
        batch: args.batch,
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
