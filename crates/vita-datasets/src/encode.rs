//! Encoding a dataset (BridgeData V2 raw layout or a JSONL manifest) through the frozen
//! encoder into a feature store: resumable (a rerun skips what is done), crash-safe (shards
//! are written atomically and carry their manifest lines), bad trajectories recorded in
//! `errors.jsonl` and skipped.

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::Instant;

use tch::Device;
use vita_encoder::{choose_precision, Encoder, Precision, PrecisionChoice};
use vita_store::{
    list_trajectories, ErrorRecord, FlushPolicy, FrameSource, Listed, ManifestEntry, ShardSpec,
    SourceSpec, StoreMeta, StoreWriter, TrajectoryFeatures, TrajectorySource,
};

use vita_core::{io, Error, Result};
use vita_core::{log, Event, OnEvent};

/// One `vita encode` run.
#[derive(Debug, Clone)]
pub struct EncodePlan {
    /// The encoder folder (made by `scripts/export_openclip.py`).
    pub encoder: PathBuf,
    /// The store folder to write (or resume).
    pub out: PathBuf,
    /// What to read and how (`kind` `bridge` or `manifest`, camera, stride, overrides).
    pub source: SourceSpec,
    /// Only this part of a job array.
    pub shard: Option<ShardSpec>,
    /// Frames per forward pass of the image tower.
    pub batch: usize,
    /// Where the encoder runs.
    pub device: Device,
    /// The image tower's precision, or `Auto` to choose by the machine
    /// ([`vita_encoder::choose_precision`]). A store is encoded in one precision: a resume
    /// with another is refused.
    pub precision: PrecisionChoice,
    /// Whether the next trajectory is decoded while the tower encodes the current one.
    pub overlap: Overlap,
    /// When shards are written.
    pub flush: FlushPolicy,
    /// CPU threads of libtorch and of image decoding (default: libtorch's and rayon's). Both
    /// are process-wide: libtorch's setting stays after the call, and rayon's global pool
    /// can be sized only before anything has used it (otherwise decoding keeps its size).
    pub threads: Option<usize>,
    /// Fail at the end if any trajectory was skipped.
    pub strict: bool,
    /// The most pixels an image file may have (its header is read first); a trajectory with
    /// a larger frame is skipped and recorded in `errors.jsonl`. Default
    /// [`DEFAULT_MAX_PIXELS`](vita_core::DEFAULT_MAX_PIXELS).
    pub max_pixels: u64,
}

/// Whether `vita encode` decodes and preprocesses the next trajectory while the image tower
/// encodes the current one. Either way the store is the same, bit for bit: only the order of
/// the work in time changes. Overlapping holds up to three trajectories' preprocessed pixels
/// at once (the one encoded, one ready, one being decoded; ≈ 0.6 MB a frame at 224 × 224)
/// instead of one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Overlap {
    /// On for a GPU (the CPU's cores are free to decode), off for the CPU, where decoding
    /// and the tower compete for the same cores (measured: docs/BENCHMARKS.md).
    #[default]
    Auto,
    /// Always overlap.
    On,
    /// Decode, then encode, one trajectory at a time.
    Off,
}

vita_artifacts::names!(Overlap, "overlap", {
    Auto => "auto",
    On => "on",
    Off => "off",
});

impl Overlap {
    /// Whether to overlap when the tower runs on `device`.
    pub fn resolve(self, device: Device) -> bool {
        match self {
            Overlap::Auto => device != Device::Cpu,
            Overlap::On => true,
            Overlap::Off => false,
        }
    }
}

impl EncodePlan {
    /// Refuses counts that cannot work (a zero batch, thread count or frame limit), naming
    /// the setting: libtorch panics on zero threads, a zero batch never ends, and zero-frame
    /// trajectories have no progress to score.
    pub fn validate(&self) -> Result<()> {
        if self.batch == 0 {
            return Err(Error::setting(
                "batch",
                0,
                "must be at least 1 frame per forward pass",
            ));
        }
        if self.threads == Some(0) {
            return Err(Error::setting(
                "threads",
                0,
                "must be at least 1 (or left out for libtorch's choice)",
            ));
        }
        if self.source.max_frames == Some(0) {
            return Err(Error::setting(
                "max_frames",
                0,
                "must be at least 1 (or left out for every frame)",
            ));
        }
        if self.max_pixels == 0 {
            return Err(Error::setting("max_pixels", 0, "must be at least 1 pixel"));
        }
        if self.source.stride == 0 {
            return Err(Error::setting("stride", 0, "must be at least 1"));
        }
        if self.flush.max_trajectories == 0 || self.flush.max_frames == 0 {
            return Err(Error::setting(
                "shard_trajectories",
                0,
                "a shard must hold at least 1 trajectory",
            ));
        }
        Ok(())
    }
}

/// What [`encode_dataset`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct EncodeSummary {
    /// Trajectories in the store now.
    pub trajectories: usize,
    /// Trajectories added by this run.
    pub added: usize,
    /// Trajectories skipped with an error (listed in `errors.jsonl`).
    pub errors: usize,
    /// Frames encoded by this run.
    pub frames: usize,
    /// Seconds this run took.
    pub seconds: f64,
}

/// A trajectory's frames, decoded and preprocessed.
type Prepared = std::result::Result<(TrajectorySource, Vec<f32>, usize), ErrorRecord>;

/// The encoder, the resolved input and the store writer of a run, with what there is to read.
struct Opened {
    encoder: Encoder,
    source: SourceSpec,
    writer: StoreWriter,
    listed: Vec<Listed>,
}

/// Sets the threads, loads the encoder, lists the input and opens (or resumes) the store.
fn open(plan: &EncodePlan, on_event: OnEvent<'_>) -> Result<Opened> {
    vita_core::require_device(plan.device)?;
    plan.validate()?;
    if let Some(n) = plan.threads {
        tch::set_num_threads(n as i32);
        // Fails only if a pool exists already, which nothing here has made.
        let _ = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global();
    }
    let source = resolved_source(&plan.source)?;
    let (precision, timed_int8) = precision_of(plan, on_event)?;
    let encoder = Encoder::load_precision(&plan.encoder, plan.device, precision)?
        .with_max_pixels(plan.max_pixels);
    if precision == Precision::Int8 || timed_int8 {
        // libtorch 2.13 prints its own warning when it loads quantized weights; say what it
        // means for this run.
        log(
            on_event,
            "note: libtorch may warn that its quantized (int8) tensors are deprecated: that is \
             about a future libtorch; the 2.13 this build links runs the int8 tower",
        );
    }
    let json_path = plan.encoder.join("encoder.json");
    let json = std::fs::read(&json_path).map_err(io(&json_path))?;
    let listed = list_trajectories(&source)?;
    check_ffmpeg(&listed, &source)?;
    let mut meta =
        StoreMeta::new(&json, encoder.embed_dim(), source.clone(), plan.shard).map_err(|e| {
            Error::Json {
                path: json_path,
                source: e,
            }
        })?;
    let compute = vita_store::Compute {
        batch: plan.batch,
        device: match plan.device {
            Device::Cuda(n) => format!("cuda:{n}"),
            _ => "cpu".to_string(),
        },
        precision,
    };
    meta.compute = Some(compute.clone());
    let writer = open_writer(plan, meta, &compute, on_event)?;
    Ok(Opened {
        encoder,
        source,
        writer,
        listed,
    })
}

/// The input of `spec` made absolute (and a LeRobot camera resolved to its video key), as
/// the store records it.
fn resolved_source(spec: &SourceSpec) -> Result<SourceSpec> {
    let mut source = spec.clone();
    source.path = source.path.canonicalize().map_err(|e| {
        let what = format!("{} input", source.kind);
        Error::Io {
            path: spec.path.clone(),
            source: e,
        }
        .context(what)
    })?;
    if source.kind == vita_store::SourceKind::Lerobot {
        // The store records the video key itself (`--camera top` or none given).
        source.camera = vita_store::lerobot::resolve_camera(&source.path, &source.camera)?;
    }
    Ok(source)
}

/// The tower's precision for this run (`auto` decided here or by the store being resumed),
/// and whether deciding loaded the int8 tower to time it.
fn precision_of(plan: &EncodePlan, on_event: OnEvent<'_>) -> Result<(Precision, bool)> {
    // Whether `auto` loaded the int8 tower to time it.
    let mut timed_int8 = false;
    let precision = match plan.precision {
        PrecisionChoice::Exactly(p) => p,
        PrecisionChoice::Auto => match begun_precision(&plan.out) {
            // A resume keeps the store's precision (a new measurement could choose another).
            Some(p) => {
                log(
                    on_event,
                    &format!("precision {p} (auto: the store was begun with it)"),
                );
                p
            }
            None => {
                let pick = choose_precision(&plan.encoder, plan.device, plan.batch)?;
                log(
                    on_event,
                    &format!("precision {} ({})", pick.precision, pick.why),
                );
                timed_int8 = pick.timed_int8;
                pick.precision
            }
        },
    };
    Ok((precision, timed_int8))
}

/// Stops before the store is begun when the frames are in videos and no ffmpeg runs.
fn check_ffmpeg(listed: &[Listed], source: &SourceSpec) -> Result<()> {
    // Every video would fail the same way without an ffmpeg.
    let videos = listed.iter().any(|l| {
        l.as_ref()
            .is_ok_and(|t| matches!(t.frames, FrameSource::Video(_) | FrameSource::Clip { .. }))
    });
    if videos {
        if let Some(why) = vita_encoder::ffmpeg_problem() {
            return Err(Error::invalid(
                source.path.display(),
                format!("its frames are in videos, and ffmpeg is needed to decode them: {why}"),
            ));
        }
    }
    Ok(())
}

/// Opens (or resumes) the store: a store begun in another precision is an error, one begun
/// with another batch or device a note.
fn open_writer(
    plan: &EncodePlan,
    meta: StoreMeta,
    compute: &vita_store::Compute,
    on_event: OnEvent<'_>,
) -> Result<StoreWriter> {
    let precision = compute.precision;
    let writer = StoreWriter::open(&plan.out, meta, plan.flush)?;
    let first = writer
        .first_compute()
        .map_or(Precision::Fp32, |f| f.precision);
    if first != precision {
        return Err(Error::setting(
            "precision",
            precision,
            format!(
                "{} was begun with `precision` {first}: a store holds one precision's embeddings \
                 (they differ by more than rounding); resume with `precision` {first}, or encode \
                 into another `out`",
                plan.out.display()
            ),
        ));
    }
    if let Some(first) = writer
        .first_compute()
        .filter(|f| (f.batch, &f.device) != (compute.batch, &compute.device))
    {
        log(on_event, &format!("note: {} was begun with `batch` {} on {}, this run uses `batch` {} on {}: the embeddings of the two runs may differ at the level of float rounding (up to ~1e-7); resume with the first run's flags for a store that is bit for bit one run's", plan.out.display(), first.batch, first.device, compute.batch, compute.device));
    }
    Ok(writer)
}

/// The precision a store folder `out` was begun with, if it holds a store (fp32 for one that
/// recorded none: vita 0.2.0 and before encoded only fp32).
fn begun_precision(out: &std::path::Path) -> Option<Precision> {
    vita_store::read_meta(out).ok().map(|meta| meta.precision())
}

/// Encodes what `plan` names into its store, reporting progress (frames) and every skipped
/// trajectory through `on_event`.
pub fn encode_dataset(
    plan: &EncodePlan,
    on_event: &mut dyn FnMut(Event<'_>),
) -> Result<EncodeSummary> {
    let Opened {
        encoder,
        source,
        mut writer,
        listed,
    } = open(plan, on_event)?;
    if let Some(max) = plan.source.max_frames {
        log(on_event, &format!("note: `max_frames` {max} cuts longer trajectories: fine for scoring, but progress labels t/T of a cut trajectory are wrong, so `vita train` refuses trajectories of {max} frames from this store"));
    }
    let mine = listed
        .into_iter()
        .enumerate()
        .filter(|(i, _)| plan.shard.is_none_or(|s| s.owns(*i)))
        .map(|(_, l)| l);
    let (done, todo): (Vec<_>, Vec<_>) =
        mine.partition(|l| l.as_ref().is_ok_and(|t| writer.contains(&t.id)));
    if !done.is_empty() {
        log(
            on_event,
            &format!(
                "resuming {}: {} trajectories already encoded",
                plan.out.display(),
                done.len()
            ),
        );
    }
    let total_frames: usize = todo.iter().map(frame_count).sum();
    on_event(Event::Begin {
        total: total_frames as u64,
        unit: "frames",
    });
    let started = Instant::now();
    let mut run = Run {
        encoder: &encoder,
        writer: &mut writer,
        texts: HashMap::new(),
        frames: 0,
    };
    let decode = |listed: Listed| listed.and_then(|t| prepare(&encoder, t, &source));
    if plan.overlap.resolve(plan.device) {
        // One thread decodes (on rayon's pool) at most two trajectories ahead of the tower;
        // the store gets them in the listed order. An error here drops the receiver, which
        // stops the decoding thread at its next send.
        std::thread::scope(|scope| {
            let (sender, received) = std::sync::mpsc::sync_channel::<Prepared>(1);
            scope.spawn(move || {
                for listed in todo {
                    if sender.send(decode(listed)).is_err() {
                        break;
                    }
                }
            });
            received
                .into_iter()
                .try_for_each(|prepared| run.one(prepared, plan.batch, on_event))
        })?;
    } else {
        // Decoding runs on all cores (rayon), then the model does (libtorch's threads);
        // running both at once on a CPU's few cores makes libtorch's fork-join threads wait
        // for each other.
        for listed in todo {
            run.one(decode(listed), plan.batch, on_event)?;
        }
    }
    let frames = run.frames;
    on_event(Event::End);
    finish(plan, writer, frames, started, on_event)
}

/// The frames a listed trajectory holds (1 for what will be skipped or read later).
fn frame_count(listed: &Listed) -> usize {
    match listed {
        Ok(TrajectorySource {
            frames: FrameSource::Files(f),
            ..
        }) => f.len(),
        Ok(TrajectorySource {
            frames: FrameSource::Clip { times, .. },
            ..
        }) => times.len(),
        Ok(TrajectorySource {
            frames: FrameSource::TableImages { rows, .. },
            ..
        }) => rows.len(),
        _ => 1,
    }
}

/// Closes the store and reports what the run did; with `strict`, skipped trajectories are
/// an error.
fn finish(
    plan: &EncodePlan,
    writer: StoreWriter,
    frames: usize,
    started: Instant,
    on_event: OnEvent<'_>,
) -> Result<EncodeSummary> {
    let summary = writer.finish()?;
    let seconds = started.elapsed().as_secs_f64();
    if frames > 0 {
        log(
            on_event,
            &format!(
                "encoded {frames} frames in {seconds:.1} s ({:.2} frames/s)",
                frames as f64 / seconds.max(1e-9)
            ),
        );
    }
    let listed_in = match summary.errors {
        0 => String::new(),
        _ => format!(", listed in {}", plan.out.join("errors.jsonl").display()),
    };
    let (n, added, errors) = (summary.trajectories, summary.added, summary.errors);
    log(
        on_event,
        &format!(
            "{}: {n} trajectories ({added} added now, {errors} skipped{listed_in})",
            plan.out.display()
        ),
    );
    if plan.strict && errors > 0 {
        return Err(Error::setting(
            "strict",
            "",
            format!("{errors} trajectories were skipped (see errors.jsonl)"),
        ));
    }
    Ok(EncodeSummary {
        trajectories: n,
        added,
        errors,
        frames,
        seconds,
    })
}

/// The state of an encoding run: the writer, the task texts embedded so far.
struct Run<'a> {
    encoder: &'a Encoder,
    writer: &'a mut StoreWriter,
    texts: HashMap<String, Vec<f32>>,
    frames: usize,
}

impl Run<'_> {
    /// Encodes and stores one prepared trajectory, or records why it was skipped.
    fn one(&mut self, prepared: Prepared, batch: usize, on_event: OnEvent<'_>) -> Result<()> {
        let (t, pixels, frames) = match prepared {
            Err(record) => {
                // The message names the file itself where the error came from reading it.
                let text = match record.message.contains(&record.path) {
                    true => format!("skipped {}: {}", record.id, record.message),
                    false => format!("skipped {}: {}: {}", record.id, record.path, record.message),
                };
                log(on_event, &text);
                self.writer.record_error(&record)?;
                on_event(Event::Advance { n: 1, message: "" });
                return Ok(());
            }
            Ok(p) => p,
        };
        let image_embeds = self.encoder.encode_preprocessed(&pixels, batch)?;
        let text_embeds = match self.texts.get(&t.task) {
            Some(v) => v.clone(),
            None => {
                let v = self.encoder.encode_text(&t.task)?;
                self.texts.insert(t.task.clone(), v.clone());
                v
            }
        };
        let counted = match t.frames {
            FrameSource::Files(_) | FrameSource::Clip { .. } | FrameSource::TableImages { .. } => {
                frames
            }
            FrameSource::Video(_) => 1,
        };
        let entry = ManifestEntry {
            id: t.id.clone(),
            dataset: t.dataset,
            task: t.task,
            expert: t.expert,
            split: t.split,
            frames,
            source: t.source,
            shard: String::new(),
            lerobot: t.lerobot,
        };
        let dim = self.encoder.embed_dim();
        let features = TrajectoryFeatures {
            image_embeds,
            text_embeds,
            frames,
            dim,
        };
        self.writer.add(entry, features)?;
        self.frames += frames;
        on_event(Event::Advance {
            n: counted as u64,
            message: &t.id,
        });
        Ok(())
    }
}

/// Decodes and preprocesses one trajectory's frames; a bad file becomes its error record.
fn prepare(encoder: &Encoder, t: TrajectorySource, source: &SourceSpec) -> Prepared {
    let result = match &t.frames {
        FrameSource::Files(files) => encoder.preprocess_files(files).map(|p| (p, files.len())),
        FrameSource::Video(video) => {
            encoder.preprocess_video(video, source.stride, source.max_frames)
        }
        FrameSource::Clip { video, times } => encoder
            .preprocess_video_at(video, times)
            .map(|p| (p, times.len())),
        FrameSource::TableImages {
            table,
            column,
            rows,
            root,
        } => match vita_store::lerobot::read_images(table, column, rows, root) {
            Err(reason) => Err(vita_encoder::Error::Image {
                path: table.clone(),
                reason,
            }),
            Ok(images) => encoder
                .preprocess_encoded(&images, table)
                .map(|p| (p, rows.len())),
        },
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
                message: match &t.lerobot {
                    Some(l) => format!(
                        "episode {}: {}",
                        l.episode_index,
                        vita_core::error_chain(&e)
                    ),
                    None => vita_core::error_chain(&e),
                },
            })
        }
    }
}
