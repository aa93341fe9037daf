//! `vita score`: per-frame values of one trajectory from a checkpoint (VITA, CLIP-FT,
//! CLIP-GRU) or a training-free baseline (VLM-CL, VLM-RM).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::Serialize;
use tch::{Kind, Tensor};
use vita_ttt::{InnerConfig, Mode};

use crate::commands::device_arg;
use crate::methods::Method;
use crate::output::{fixed4, print_json, print_stdout};

/// Flags of `vita score`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Checkpoint folder (made by `vita train`, any --method).
    #[arg(
        long,
        value_name = "DIR",
        required_unless_present = "method",
        conflicts_with = "method"
    )]
    checkpoint: Option<PathBuf>,
    /// A training-free baseline instead of a checkpoint: vlm-cl, or vlm-rm (needs --encoder
    /// for its baseline prompt).
    #[arg(long, value_name = "NAME", value_parser = ["vlm-cl", "vlm-rm"])]
    method: Option<String>,
    /// A safetensors file with `image_embeds [T, D]` and `text_embeds [D]`.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["store", "frames", "video"])]
    features: Option<PathBuf>,
    /// A feature store (with --id).
    #[arg(long, value_name = "DIR", requires = "id", conflicts_with_all = ["frames", "video"])]
    store: Option<PathBuf>,
    /// The trajectory of --store.
    #[arg(long)]
    id: Option<String>,
    /// A folder of frames (with --task and --encoder).
    #[arg(long, value_name = "DIR", requires_all = ["task", "encoder"], conflicts_with = "video")]
    frames: Option<PathBuf>,
    /// A video file, decoded by ffmpeg (with --task and --encoder).
    #[arg(long, value_name = "FILE", requires_all = ["task", "encoder"])]
    video: Option<PathBuf>,
    /// Every N-th frame of --frames or --video.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    stride: u64,
    /// At most this many frames of --frames or --video (after --stride).
    #[arg(long)]
    max_frames: Option<usize>,
    /// The task text of --frames or --video.
    #[arg(long)]
    task: Option<String>,
    /// The encoder folder of --frames or --video (and of vlm-rm's baseline prompt).
    #[arg(long, value_name = "DIR")]
    encoder: Option<PathBuf>,
    /// How the fast weights adapt.
    #[arg(long, value_enum, default_value = "vita")]
    mode: ModeArg,
    /// Inner learning rate η (default: the checkpoint's).
    #[arg(long)]
    inner_lr: Option<f64>,
    /// Inner steps per frame t_ep (default: the checkpoint's).
    #[arg(long)]
    inner_steps: Option<usize>,
    #[command(flatten)]
    vlm_rm: crate::methods::VlmRmArgs,
    /// Output format.
    #[arg(long, value_enum, default_value = "text")]
    format: ScoreFormat,
    /// Also draw the value curve (values vs frame, VOC in the title) into this PNG.
    #[arg(long, value_name = "FILE.png")]
    plot: Option<PathBuf>,
    /// cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu")]
    device: String,
}

/// `--mode`.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum ModeArg {
    /// Sequential updates, never reset (the paper's).
    Vita,
    /// Reset to θ₀ every frame, update on that frame (TTT-RS).
    Reset,
    /// Reset every frame, update on the last frames' mean loss (TTT-EX).
    Window,
    /// One update on the whole trajectory (TTT-TR).
    Trajectory,
    /// No update.
    Frozen,
}

/// `--format` of `vita score`.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum ScoreFormat {
    /// A table.
    Text,
    /// One JSON document.
    Json,
    /// `frame,value` lines.
    Csv,
}

#[derive(Debug, Serialize)]
struct Report {
    vita_version: &'static str,
    method: &'static str,
    checkpoint: Option<String>,
    input: String,
    mode: Mode,
    inner: Option<InnerConfig>,
    frames: usize,
    values: Vec<f64>,
    voc: f64,
}

/// The `encoder.json` hash of the features' encoder, where it is known.
fn features_encoder_hash(args: &Args) -> Result<Option<String>> {
    if let Some(dir) = &args.store {
        return Ok(Some(
            vita_store::Store::open(dir)?.meta().encoder_hash.clone(),
        ));
    }
    if args.frames.is_some() || args.video.is_some() {
        if let Some(enc) = &args.encoder {
            return crate::methods::encoder_hash(enc).map(Some);
        }
    }
    Ok(None)
}

/// The embeddings to score: `[T, D]` image and `[D]` text, and what they came from.
fn features(args: &Args) -> Result<(Vec<f32>, Vec<f32>, String)> {
    if let Some(path) = &args.features {
        return read_features(path);
    }
    if let (Some(dir), Some(id)) = (&args.store, &args.id) {
        let store = vita_store::Store::open(dir)?;
        let entry = store.entry(id).with_context(|| {
            format!("{}: no trajectory '{id}' in manifest.jsonl", dir.display())
        })?;
        let f = store.features(entry)?;
        return Ok((
            f.image_embeds,
            f.text_embeds,
            format!("{}#{id}", dir.display()),
        ));
    }
    if let (Some(task), Some(enc)) = (&args.task, &args.encoder) {
        let stride = args.stride as usize;
        if let Some(frames) = &args.frames {
            let encoder = vita_encoder::Encoder::load(enc, device_arg(&args.device)?)?;
            let mut files = vita_store::image_files(frames)?;
            if files.is_empty() {
                bail!("{}: no .jpg/.jpeg/.png frames", frames.display());
            }
            files = files.into_iter().step_by(stride).collect();
            if let Some(n) = args.max_frames {
                files.truncate(n);
            }
            let pixels = encoder.preprocess_files(&files)?;
            let image = encoder.encode_preprocessed(&pixels, 32)?;
            let text = Vec::<f32>::try_from(encoder.encode_texts(&[task])?.flatten(0, -1))?;
            return Ok((image, text, frames.display().to_string()));
        }
        if let Some(video) = &args.video {
            let encoder = vita_encoder::Encoder::load(enc, device_arg(&args.device)?)?;
            let (pixels, frames) = encoder.preprocess_video(video, stride, args.max_frames)?;
            if frames == 0 {
                bail!("{}: ffmpeg decoded no frames", video.display());
            }
            let image = encoder.encode_preprocessed(&pixels, 32)?;
            let text = Vec::<f32>::try_from(encoder.encode_texts(&[task])?.flatten(0, -1))?;
            return Ok((image, text, video.display().to_string()));
        }
    }
    bail!("give --features FILE, --store DIR --id ID, or --frames DIR | --video FILE with --task TEXT --encoder DIR")
}

fn read_features(path: &Path) -> Result<(Vec<f32>, Vec<f32>, String)> {
    let tensors = Tensor::read_safetensors(path)
        .with_context(|| format!("{}: not a safetensors file", path.display()))?;
    let get = |name: &str| {
        tensors
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, t)| t.shallow_clone())
            .with_context(|| {
                format!(
                    "{}: no tensor '{name}' (need image_embeds [T, D] and text_embeds [D])",
                    path.display()
                )
            })
    };
    let (image, text) = (get("image_embeds")?, get("text_embeds")?);
    if image.dim() != 2 || text.dim() != 1 || image.size()[1] != text.size()[0] {
        bail!(
            "{}: image_embeds is {:?} and text_embeds {:?}; need [T, D] and [D]",
            path.display(),
            image.size(),
            text.size()
        );
    }
    let to_vec = |t: Tensor| Vec::<f32>::try_from(t.to_kind(Kind::Float).flatten(0, -1));
    Ok((to_vec(image)?, to_vec(text)?, path.display().to_string()))
}

/// Runs `vita score`.
pub fn run(args: Args) -> Result<()> {
    let device = device_arg(&args.device)?;
    let method = match (&args.checkpoint, &args.method) {
        (Some(dir), _) => Method::from_checkpoint(dir, device)?,
        (None, Some(name)) => {
            Method::training_free(name, args.encoder.as_deref(), &args.vlm_rm.config(), device)?
        }
        (None, None) => bail!("give --checkpoint DIR or --method vlm-cl|vlm-rm"),
    };
    if let Some(hash) = features_encoder_hash(&args)? {
        method.check_encoder(&hash).with_context(|| {
            args.checkpoint
                .as_ref()
                .map(|p| p.display().to_string())
                .unwrap_or_default()
        })?;
        // VLM-RM's baseline prompt must come from the features' own encoder.
        if let (Method::VlmRm { .. }, Some(enc)) = (&method, &args.encoder) {
            let h = crate::methods::encoder_hash(enc)?;
            if h != hash {
                bail!("--encoder {}: not the encoder the features were made with (encoder_hash {h}, the store's {hash})", enc.display());
            }
        }
    }
    let (image, text, input) = features(&args)?;
    if image.is_empty() {
        bail!("{input}: the trajectory has no frames");
    }
    if let Some(i) = image.iter().chain(&text).position(|v| !v.is_finite()) {
        bail!("{input}: the embeddings hold NaN or Inf (value {i}); re-encode the trajectory");
    }
    let mut inner = method.default_inner();
    if let Some(inner) = inner.as_mut() {
        if let Some(lr) = args.inner_lr {
            inner.lr = lr;
        }
        if let Some(s) = args.inner_steps {
            inner.steps = s;
        }
    } else if args.inner_lr.is_some() || args.inner_steps.is_some() {
        bail!(
            "--inner-lr and --inner-steps apply only to VITA checkpoints, not {}",
            method.name()
        );
    }
    let mode = match args.mode {
        ModeArg::Vita => Mode::Vita,
        ModeArg::Reset => Mode::Reset,
        ModeArg::Window => Mode::Window,
        ModeArg::Trajectory => Mode::Trajectory,
        ModeArg::Frozen => Mode::Frozen,
    };
    let values = method
        .score(&image, &text, mode, &inner.unwrap_or_default())
        .with_context(|| input.clone())?;
    if let Some(t) = values.iter().position(|v| !v.is_finite()) {
        match inner {
            Some(i) => bail!("{input}: the values diverged (not finite from frame {t} on) with inner lr {:?} x {} steps; lower --inner-lr or --inner-steps", i.lr, i.steps),
            None => bail!("{input}: {} gave a non-finite value at frame {t}; check the features", method.name()),
        }
    }
    let voc = if values.len() >= 2 {
        vita_metrics::voc_spearman(&input, &values)?
    } else {
        0.0
    };
    if let Some(png) = &args.plot {
        let title = match inner {
            Some(_) => format!(
                "{input} ({} mode): VOC {voc:.3}",
                format!("{mode:?}").to_lowercase()
            ),
            None => format!("{input} ({}): VOC {voc:.3}", method.name()),
        };
        crate::plot::value_curves(
            png,
            &title,
            &[crate::plot::Curve {
                label: method.name(),
                values: &values,
            }],
        )?;
    }
    let report = Report {
        vita_version: env!("CARGO_PKG_VERSION"),
        method: method.name(),
        checkpoint: args.checkpoint.as_ref().map(|p| p.display().to_string()),
        input,
        mode,
        inner,
        frames: values.len(),
        values,
        voc,
    };
    match args.format {
        ScoreFormat::Json => print_json(&report),
        ScoreFormat::Csv => {
            let mut text = String::from("frame,value\n");
            for (t, v) in report.values.iter().enumerate() {
                text.push_str(&format!("{t},{v}\n"));
            }
            print_stdout(&text)
        }
        ScoreFormat::Text => {
            let mut text = String::from("frame  value\n");
            for (t, v) in report.values.iter().enumerate() {
                text.push_str(&format!("{t:>5}  {}\n", fixed4(*v)));
            }
            text.push_str(&format!("VOC {}\n", fixed4(report.voc)));
            print_stdout(&text)
        }
    }
}
