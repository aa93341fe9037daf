//! `vita encode`: a dataset through the frozen encoder into a feature store.

use std::collections::HashMap;
use std::path::PathBuf;

use anyhow::{anyhow, bail, Context, Result};
use vita_encoder::Encoder;
use vita_store::{
    list_trajectories, ErrorRecord, FlushPolicy, FrameSource, ManifestEntry, ShardSpec, SourceSpec,
    StoreMeta, StoreWriter, TrajectoryFeatures, TrajectorySource,
};

use crate::commands::device_arg;
use crate::progress::Progress;

/// Flags of `vita encode`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Encoder folder (made by scripts/export_openclip.py).
    #[arg(long, value_name = "DIR")]
    encoder: PathBuf,
    /// Store folder to write; a rerun with the same flags resumes it.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// A BridgeData V2 raw download: …/raw/traj_group*/traj*/images0/im_<t>.jpg.
    #[arg(
        long,
        value_name = "DIR",
        conflicts_with = "manifest",
        required_unless_present = "manifest"
    )]
    bridge: Option<PathBuf>,
    /// A JSONL manifest: one {"id", "task", "frames" | "video", "dataset"?, "split"?, "expert"?}
    /// per line.
    #[arg(long, value_name = "FILE")]
    manifest: Option<PathBuf>,
    /// BridgeData camera folder.
    #[arg(long, default_value = "images0")]
    camera: String,
    /// Keep every N-th frame.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    stride: u64,
    /// Keep at most N frames per trajectory (after the stride).
    #[arg(long, value_name = "N")]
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
    #[arg(long, default_value_t = 32)]
    batch: usize,
    /// cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Trajectories per shard file (a crash loses at most one shard's work, and at most 30 s).
    #[arg(long, default_value_t = FlushPolicy::default().max_trajectories as u64, value_parser = clap::value_parser!(u64).range(1..))]
    shard_trajectories: u64,
    /// CPU threads for libtorch and for image decoding (default: libtorch's choice).
    #[arg(long, value_name = "N")]
    threads: Option<usize>,
    /// Exit with status 1 at the end if any trajectory was skipped.
    #[arg(long)]
    strict: bool,
}

/// A trajectory's frames, decoded and preprocessed (by the reader thread).
type Prepared = std::result::Result<(TrajectorySource, Vec<f32>, usize), ErrorRecord>;

/// Runs `vita encode`.
pub fn run(args: Args) -> Result<()> {
    let device = device_arg(&args.device)?;
    if let Some(n) = args.threads {
        tch::set_num_threads(n as i32);
        // Fails only if a pool exists already, which nothing here has made.
        let _ = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global();
    }
    let shard = match &args.shard {
        None => None,
        Some(text) => Some(
            ShardSpec::parse(text)
                .ok_or_else(|| anyhow!("--shard {text}: expected I/N with 0 <= I < N, e.g. 0/4"))?,
        ),
    };
    let (kind, input) = match (&args.bridge, &args.manifest) {
        (Some(b), None) => ("bridge", b),
        (None, Some(m)) => ("manifest", m),
        _ => bail!("give one of --bridge DIR or --manifest FILE"),
    };
    let input = input
        .canonicalize()
        .with_context(|| format!("{kind} input {}", input.display()))?;
    let encoder = Encoder::load(&args.encoder, device)?;
    let encoder_json_path = args.encoder.join("encoder.json");
    let encoder_json = std::fs::read(&encoder_json_path)
        .with_context(|| encoder_json_path.display().to_string())?;

    let source = SourceSpec {
        kind: kind.to_string(),
        path: input.display().to_string(),
        camera: args.camera.clone(),
        stride: args.stride as usize,
        max_frames: args.max_frames,
        dataset: args.dataset.clone(),
        expert: match (args.expert, args.scripted) {
            (true, _) => Some(true),
            (_, true) => Some(false),
            _ => None,
        },
        split: args.split.clone(),
    };
    let listed = list_trajectories(&source)?;
    let meta = StoreMeta::new(&encoder_json, encoder.embed_dim(), source.clone(), shard)
        .with_context(|| encoder_json_path.display().to_string())?;
    let policy = FlushPolicy {
        max_trajectories: args.shard_trajectories as usize,
        ..FlushPolicy::default()
    };
    let mut writer = StoreWriter::open(&args.out, meta, policy)?;

    let mine: Vec<_> = listed
        .into_iter()
        .enumerate()
        .filter(|(i, _)| shard.is_none_or(|s| s.owns(*i)))
        .map(|(_, l)| l)
        .collect();
    let already = mine
        .iter()
        .filter(|l| l.as_ref().is_ok_and(|t| writer.contains(&t.id)))
        .count();
    let todo: Vec<_> = mine
        .into_iter()
        .filter(|l| l.as_ref().map_or(true, |t| !writer.contains(&t.id)))
        .collect();
    if already > 0 {
        eprintln!(
            "resuming {}: {already} trajectories already encoded",
            args.out.display()
        );
    }
    let total_frames: usize = todo
        .iter()
        .map(|l| match l {
            Ok(TrajectorySource {
                frames: FrameSource::Files(f),
                ..
            }) => f.len(),
            _ => 1,
        })
        .sum();

    let mut progress = Progress::new(total_frames as u64, "frames");
    let started = std::time::Instant::now();
    let mut encoded_frames = 0usize;
    let mut text_cache: HashMap<String, Vec<f32>> = HashMap::new();
    // Decoding runs on all cores (rayon), then the model does (libtorch's threads); running
    // both at once on the same cores makes libtorch's fork-join threads wait for each other.
    for listed in todo {
        match listed.and_then(|t| prepare(&encoder, t, &source)) {
            Err(record) => {
                eprintln!("skipped {}: {}: {}", record.id, record.path, record.message);
                writer.record_error(&record)?;
                progress.advance(1, "");
            }
            Ok((t, pixels, frames)) => {
                let image_embeds = encoder.encode_preprocessed(&pixels, args.batch)?;
                let text_embeds = match text_cache.get(&t.task) {
                    Some(v) => v.clone(),
                    None => {
                        let v =
                            Vec::<f32>::try_from(encoder.encode_texts(&[&t.task])?.flatten(0, -1))?;
                        text_cache.insert(t.task.clone(), v.clone());
                        v
                    }
                };
                let dim = encoder.embed_dim();
                let entry = ManifestEntry {
                    id: t.id.clone(),
                    dataset: t.dataset,
                    task: t.task,
                    expert: t.expert,
                    split: t.split,
                    frames,
                    source: t.source,
                    shard: String::new(),
                };
                writer.add(
                    entry,
                    TrajectoryFeatures {
                        image_embeds,
                        text_embeds,
                        frames,
                        dim,
                    },
                )?;
                encoded_frames += frames;
                let counted = match t.frames {
                    FrameSource::Files(_) => frames,
                    FrameSource::Video(_) => 1,
                };
                progress.advance(counted as u64, &t.id);
            }
        }
    }
    progress.finish();
    let summary = writer.finish()?;
    let secs = started.elapsed().as_secs_f64();
    if encoded_frames > 0 {
        eprintln!(
            "encoded {encoded_frames} frames in {secs:.1} s ({:.2} frames/s)",
            encoded_frames as f64 / secs.max(1e-9)
        );
    }
    eprintln!(
        "{}: {} trajectories ({} added now, {} skipped{})",
        args.out.display(),
        summary.trajectories,
        summary.added,
        summary.errors,
        if summary.errors > 0 {
            format!(", listed in {}", args.out.join("errors.jsonl").display())
        } else {
            String::new()
        }
    );
    if args.strict && summary.errors > 0 {
        bail!(
            "{} trajectories were skipped and --strict was given (see errors.jsonl)",
            summary.errors
        );
    }
    Ok(())
}

/// Decodes and preprocesses one trajectory's frames; a bad file becomes its error record.
fn prepare(encoder: &Encoder, t: TrajectorySource, source: &SourceSpec) -> Prepared {
    let result = match &t.frames {
        FrameSource::Files(files) => encoder.preprocess_files(files).map(|p| (p, files.len())),
        FrameSource::Video(video) => {
            encoder.preprocess_video(video, source.stride, source.max_frames)
        }
    };
    match result {
        Ok((pixels, frames)) => Ok((t, pixels, frames)),
        Err(e) => {
            let path = match &e {
                vita_encoder::Error::Image { path, .. }
                | vita_encoder::Error::Io { path, .. }
                | vita_encoder::Error::Video { path, .. } => path.display().to_string(),
                _ => t.source.clone(),
            };
            Err(ErrorRecord {
                id: t.id.clone(),
                path,
                message: e.to_string(),
            })
        }
    }
}
