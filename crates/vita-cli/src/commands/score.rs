//! `vita score`: per-frame values of one trajectory from a checkpoint (VITA, CLIP-FT,
//! CLIP-GRU) or a training-free baseline (VLM-CL, VLM-RM).

use std::path::PathBuf;

use anyhow::{bail, Result};
use serde::Serialize;
use vita::{FeatureSource, FrameInput, Method, ScoreOptions, ScoredTrajectory};

use crate::args::{self, MethodArgs};
use crate::output::{fixed4, print_json, print_stdout, table};

/// Flags of `vita score`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    method: MethodArgs,
    /// A safetensors file with `image_embeds [T, D]` and `text_embeds [D]`.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["store", "frames", "video"])]
    features: Option<PathBuf>,
    /// A feature store (with --id; with --format lerobot every episode, or those of --id).
    #[arg(long, value_name = "DIR", conflicts_with_all = ["frames", "video"], required_if_eq("format", "lerobot"))]
    store: Option<PathBuf>,
    /// The trajectory of --store; repeat it to score several in one call (a table of their
    /// VOCs; `--format json` an array, `csv` rows of id,frame,value).
    #[arg(long)]
    id: Vec<String>,
    /// A folder of frames (with --task and --encoder).
    #[arg(long, value_name = "DIR", requires_all = ["task", "encoder"], conflicts_with = "video")]
    frames: Option<PathBuf>,
    /// A video file, decoded by ffmpeg (with --task and --encoder).
    #[arg(long, value_name = "FILE", requires_all = ["task", "encoder"])]
    video: Option<PathBuf>,
    /// Every N-th frame of --frames or --video.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..), conflicts_with_all = ["features", "store"], allow_negative_numbers = true)]
    stride: u64,
    /// At most this many frames of --frames or --video (after --stride).
    #[arg(long, value_parser = args::count, conflicts_with_all = ["features", "store"], allow_negative_numbers = true)]
    max_frames: Option<usize>,
    /// The task text of --frames or --video (stored features carry their own text).
    #[arg(long, value_parser = args::text, conflicts_with_all = ["features", "store"])]
    task: Option<String>,
    /// Largest frame of --frames or --video to decode, in pixels (read from each file's or
    /// the video's frame header first; larger frames stop with an error).
    #[arg(long, value_name = "N", default_value_t = args::DEFAULT_MAX_PIXELS, value_parser = args::count, conflicts_with_all = ["features", "store"], allow_negative_numbers = true)]
    max_pixels: usize,
    /// The encoder folder of --frames or --video (and of vlm-rm's baseline prompt).
    #[arg(long, value_name = "DIR")]
    encoder: Option<PathBuf>,
    /// Output format.
    #[arg(long, value_enum, default_value = "text")]
    format: ScoreFormat,
    /// The Parquet file of --format lerobot (written atomically; a rerun resumes it).
    #[arg(long, value_name = "FILE.parquet", required_if_eq("format", "lerobot"))]
    out: Option<PathBuf>,
    /// Also draw the value curve (values vs frame, VOC in the title) into this PNG.
    #[arg(long, value_name = "FILE.png")]
    plot: Option<PathBuf>,
    /// Also render a video of the frames of --frames or --video with the value curve under them.
    #[arg(long, value_name = "FILE.mp4", conflicts_with_all = ["features", "store"])]
    overlay: Option<PathBuf>,
    /// Frames per second of --overlay.
    #[arg(long, default_value_t = 10.0, requires = "overlay", value_parser = args::positive, allow_negative_numbers = true)]
    overlay_fps: f64,
    /// cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu", value_parser = args::device)]
    device: vita::Device,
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
    /// A Parquet table of a store encoded with `vita encode --lerobot`: episode_index,
    /// frame_index, index, value, delta per frame (--out).
    Lerobot,
}

#[derive(Debug, Serialize)]
struct Report {
    vita_version: &'static str,
    #[serde(flatten)]
    scored: ScoredTrajectory,
}

/// What `--format json` prints of one trajectory.
fn report(scored: ScoredTrajectory) -> Report {
    Report {
        vita_version: env!("CARGO_PKG_VERSION"),
        scored,
    }
}

/// Where the features come from.
fn source(args: &Args) -> Result<FeatureSource> {
    if let Some(path) = &args.features {
        return Ok(FeatureSource::File(path.clone()));
    }
    if let (Some(dir), [id]) = (&args.store, &args.id[..]) {
        return Ok(FeatureSource::Store {
            dir: dir.clone(),
            id: id.clone(),
        });
    }
    let frames = (args.frames.clone().map(FrameInput::Folder))
        .or_else(|| args.video.clone().map(FrameInput::Video));
    if let (Some(task), Some(encoder), Some(input)) = (&args.task, &args.encoder, frames) {
        return Ok(FeatureSource::Encode {
            input,
            task: task.clone(),
            encoder: encoder.clone(),
            stride: args.stride as usize,
            max_frames: args.max_frames,
            max_pixels: args.max_pixels as u64,
        });
    }
    bail!("give --features FILE, --store DIR --id ID, or --frames DIR | --video FILE with --task TEXT --encoder DIR")
}

/// Runs `vita score`.
pub fn run(args: Args) -> Result<()> {
    let method = args.method.open(args.device, args.encoder.clone())?;
    let settings = args.method.score_options();
    if let (ScoreFormat::Lerobot, Some(out)) = (args.format, &args.out) {
        let store = args
            .store
            .as_ref()
            .expect("clap: --format lerobot requires --store");
        let columns = vita::lerobot::Columns::Values;
        return super::lerobot::write(&method, store, &args.id, out, columns, settings);
    }
    if args.out.is_some() {
        bail!("--out is the file of --format lerobot; other formats print to stdout");
    }
    if args.store.is_some() && args.id.is_empty() {
        bail!("--store needs --id ID (or --format lerobot --out FILE for every episode)");
    }
    if args.id.len() > 1 {
        return many(&args, &method, &settings);
    }
    let input = source(&args)?;
    if let Some(note) = input.precision()?.and_then(|p| method.precision_note(p)) {
        eprintln!("{}", crate::output::with_flags(&note));
    }
    let scored = vita::score_trajectory(&method, &input, &settings, args.device)?;
    if let Some(png) = &args.plot {
        let how = match scored.inner {
            Some(_) => format!("{} mode", scored.mode),
            None => scored.method.to_string(),
        };
        let voc = scored
            .voc
            .map_or("n/a (one frame)".to_string(), |v| format!("{v:.3}"));
        let title = format!("{} ({how}): VOC {voc}", scored.input);
        let curve = vita::plot::Curve {
            label: scored.method,
            values: &scored.values,
        };
        vita::plot::value_curves(png, &title, &[curve])?;
    }
    if let Some(video) = &args.overlay {
        vita::overlay::overlay_scored(video, &input, &scored, args.overlay_fps)?;
        eprintln!("wrote {}", video.display());
    }
    let report = report(scored);
    let values = &report.scored.values;
    match args.format {
        ScoreFormat::Lerobot => unreachable!("written above"),
        ScoreFormat::Json => print_json(&report),
        ScoreFormat::Csv => {
            let lines: String = values
                .iter()
                .enumerate()
                .map(|(t, v)| format!("{t},{v}\n"))
                .collect();
            print_stdout(&format!("frame,value\n{lines}"))
        }
        ScoreFormat::Text => {
            let lines: String = values
                .iter()
                .enumerate()
                .map(|(t, v)| format!("{t:>5}  {}\n", fixed4(*v)))
                .collect();
            let trained = method.training_window();
            let how = report
                .scored
                .settings_note(args.method.window.is_some(), trained);
            let voc = report.scored.voc.map_or(
                "n/a (one frame: a correlation with time needs two)".to_string(),
                fixed4,
            );
            print_stdout(&format!("frame  value\n{lines}VOC {voc}{how}\n"))
        }
    }
}

/// `vita score --store DIR --id A --id B …`: the store opened once, every id scored.
fn many(args: &Args, method: &Method, settings: &ScoreOptions) -> Result<()> {
    if args.plot.is_some() {
        bail!("--plot draws one trajectory: give a single --id");
    }
    let dir = args.store.as_ref().expect("clap: --id requires --store");
    let precision = vita::crates::store::read_meta(dir)?.precision();
    if let Some(note) = method.precision_note(precision) {
        eprintln!("{}", crate::output::with_flags(&note));
    }
    let scored = vita::score_store(method, dir, &args.id, settings, args.device)?;
    let voc = |s: &ScoredTrajectory| s.voc.map_or("n/a".to_string(), fixed4);
    match args.format {
        ScoreFormat::Lerobot => unreachable!("written in run"),
        ScoreFormat::Json => print_json(&scored.into_iter().map(report).collect::<Vec<_>>()),
        ScoreFormat::Csv => {
            let mut text = "id,frame,value\n".to_string();
            for (id, s) in args.id.iter().zip(&scored) {
                for (t, v) in s.values.iter().enumerate() {
                    text.push_str(&format!("{id},{t},{v}\n"));
                }
            }
            print_stdout(&text)
        }
        ScoreFormat::Text => {
            let rows: Vec<Vec<String>> = args
                .id
                .iter()
                .zip(&scored)
                .map(|(id, s)| vec![id.clone(), s.frames.to_string(), voc(s)])
                .collect();
            let trained = method.training_window();
            let how = scored[0].settings_note(args.method.window.is_some(), trained);
            print_stdout(&format!(
                "{}{how}\n",
                table(&["id", "frames", "voc"], &rows)
            ))
        }
    }
}
