//! `vita encode`: a dataset through the frozen encoder into a feature store.

use std::path::PathBuf;

use anyhow::{anyhow, bail, Result};
use vita::crates::store::SourceKind;
use vita::{EncodePlan, FlushPolicy, ShardSpec, SourceSpec};

use crate::args;
use crate::progress::Printer;

/// Flags of `vita encode`.
#[derive(Debug, clap::Args)]
#[command(group(clap::ArgGroup::new("input").required(true)))]
pub struct Args {
    /// Encoder folder (made by scripts/export_openclip.py).
    #[arg(long, value_name = "DIR")]
    encoder: PathBuf,
    /// Store folder to write; a rerun with the same flags resumes it.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// A BridgeData V2 raw download: …/raw/traj_group*/traj*/images0/im_<t>.jpg.
    #[arg(long, value_name = "DIR", group = "input")]
    bridge: Option<PathBuf>,
    /// A JSONL manifest: one {"id", "task", "frames" | "video", "dataset"?, "split"?, "expert"?}
    /// per line.
    #[arg(long, value_name = "FILE", group = "input")]
    manifest: Option<PathBuf>,
    /// A LeRobot dataset (v2.0, v2.1 or v3.0: meta/info.json, Parquet tables, MP4 videos);
    /// one trajectory per episode, its frames from --camera's video (or its pictures in the
    /// tables, for a camera of dtype image).
    #[arg(long, value_name = "DIR", group = "input")]
    lerobot: Option<PathBuf>,
    /// The camera: a BridgeData camera folder (default images0), or a LeRobot camera
    /// (observation.images.<name>, or <name>; default: the dataset's only camera).
    #[arg(long)]
    camera: Option<String>,
    /// Keep every N-th frame.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..), allow_negative_numbers = true)]
    stride: u64,
    /// Keep at most N frames per trajectory (after the stride).
    #[arg(long, value_name = "N", value_parser = args::count, allow_negative_numbers = true)]
    max_frames: Option<usize>,
    /// Dataset name for every trajectory (default: from the path or the manifest).
    #[arg(long)]
    dataset: Option<String>,
    /// Mark every trajectory expert.
    #[arg(long, conflicts_with = "scripted")]
    expert: bool,
    /// Mark every trajectory scripted (non-expert).
    #[arg(long)]
    scripted: bool,
    /// Split name for every trajectory.
    #[arg(long)]
    split: Option<String>,
    /// Encode only part I of N (0-based), for job arrays; join parts with `vita store merge`.
    #[arg(long, value_name = "I/N")]
    shard: Option<String>,
    /// Frames per forward pass of the image tower.
    #[arg(long, default_value_t = 32, value_parser = args::count, allow_negative_numbers = true)]
    batch: usize,
    /// cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu", value_parser = args::device)]
    device: vita::Device,
    /// The image tower's precision: fp32, bf16 or int8 (exported with
    /// `scripts/export_openclip.py --precision`), or auto: bf16 on a CPU with AMX, else int8
    /// where it measures faster here, else fp32 (it prints what it chose).
    #[arg(long, default_value = "fp32", value_parser = args::precision)]
    precision: vita::PrecisionChoice,
    /// Decode the next trajectory while the tower encodes the current one: auto (on for a
    /// GPU, off for the CPU, where both compete for the same cores), on or off. The store is
    /// the same either way; overlapping holds up to three trajectories' pixels in memory
    /// (≈ 0.6 MB a frame) instead of one.
    #[arg(long, default_value = "auto", value_parser = args::overlap)]
    overlap: vita::Overlap,
    /// Trajectories per shard file (a crash loses at most one shard's work, and at most 30 s).
    #[arg(long, default_value_t = FlushPolicy::default().max_trajectories as u64, value_parser = clap::value_parser!(u64).range(1..), allow_negative_numbers = true)]
    shard_trajectories: u64,
    /// CPU threads for libtorch and for image decoding (default: libtorch's choice).
    #[arg(long, value_name = "N", value_parser = args::count, allow_negative_numbers = true)]
    threads: Option<usize>,
    /// Largest image to decode, in pixels (read from the file's header first; larger frames
    /// skip their trajectory, recorded in errors.jsonl).
    #[arg(long, value_name = "N", default_value_t = args::DEFAULT_MAX_PIXELS, value_parser = args::count, allow_negative_numbers = true)]
    max_pixels: usize,
    /// Exit with status 1 at the end if any trajectory was skipped.
    #[arg(long)]
    strict: bool,
}

/// The plan of `vita encode` from its flags.
pub fn plan(args: Args) -> Result<EncodePlan> {
    let shard = match &args.shard {
        None => None,
        Some(text) => Some(
            ShardSpec::parse(text)
                .ok_or_else(|| anyhow!("--shard {text}: expected I/N with 0 <= I < N, e.g. 0/4"))?,
        ),
    };
    let (kind, input) = match (&args.bridge, &args.manifest, &args.lerobot) {
        (Some(b), None, None) => (SourceKind::Bridge, b),
        (None, Some(m), None) => (SourceKind::Manifest, m),
        (None, None, Some(l)) => (SourceKind::Lerobot, l),
        _ => bail!("give one of --bridge DIR, --manifest FILE or --lerobot DIR"),
    };
    // BridgeData's camera folder (recorded for manifests too, as before); LeRobot's choice.
    let camera = match (kind, args.camera) {
        (_, Some(camera)) => camera,
        (SourceKind::Lerobot, None) => String::new(),
        (_, None) => "images0".to_string(),
    };
    let plan = EncodePlan {
        encoder: args.encoder,
        out: args.out,
        source: SourceSpec {
            kind,
            path: input.clone(),
            camera,
            stride: args.stride as usize,
            max_frames: args.max_frames,
            dataset: args.dataset,
            expert: (args.expert || args.scripted).then_some(args.expert),
            split: args.split,
        },
        shard,
        batch: args.batch,
        device: args.device,
        precision: args.precision,
        overlap: args.overlap,
        flush: FlushPolicy {
            max_trajectories: args.shard_trajectories as usize,
            ..FlushPolicy::default()
        },
        threads: args.threads,
        strict: args.strict,
        max_pixels: args.max_pixels as u64,
    };
    Ok(plan)
}

/// Runs `vita encode`.
pub fn run(args: Args) -> Result<()> {
    let plan = plan(args)?;
    let mut printer = Printer::default();
    vita::encode_dataset(&plan, &mut |e| printer.show(e))?;
    Ok(())
}
