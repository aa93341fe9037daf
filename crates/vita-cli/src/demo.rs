//! The whole protocol offline in one call: pretrain the in-house CLIP on the synthetic
//! world's caption corpus (weights cannot be fetched here; or export the random-init `tiny`
//! encoder, or take one given), synthesize the benchmark world, encode it, train VITA and the
//! learned baselines, evaluate every method with the shortcut probes and write `report.md`.
//! The steps run in this process or as the project's scripts; each is recorded with the
//! command that does the same, and each reuses what an earlier run left, so a second run
//! only re-evaluates.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::Instant;

use vita::crates::core::{io, log, OnEvent};
use vita::crates::encoder::decode_image;
use vita::{date_utc, disclaimer, write_report};

use crate::commands::{self, synth};
use crate::{Command, ExperimentCommand};
use vita::{
    encode_dataset, evaluate, run_sampler_experiment, run_training, write_atomic, Error,
    EvalReport, Event, MethodKind, OrderAugment, Precision, PrecisionChoice, Result, SamplerReport,
    Sweep, Weights,
};

/// The demo's settings (the flags of `vita demo`).
#[derive(Debug, Clone, PartialEq)]
pub struct DemoPlan {
    /// Folder for everything the demo makes.
    pub out: PathBuf,
    /// An exported encoder to use instead of pretraining one.
    pub encoder: Option<PathBuf>,
    /// Without `encoder`: how the demo makes its encoder.
    pub make_encoder: DemoEncoder,
    /// Training trajectories of the synthetic world.
    pub train: usize,
    /// Trajectories of each held-out dataset (the validation and test datasets).
    pub eval: usize,
    /// Training epochs (CLIP-FT runs 10× VITA's steps in each).
    pub epochs: usize,
    /// Outer learning rate of the training runs.
    pub lr: f64,
    /// Seed of the world, the training runs and the bootstrap.
    pub seed: u64,
    /// Bootstrap resamples of the intervals.
    pub bootstrap_reps: usize,
    /// The sweep's grid (also the grid the TTT variants are tuned on).
    pub sweep: Sweep,
    /// Also the sampler ablation (five more VITA runs, the Disc@VOC table).
    pub full: bool,
    /// Also meta-train a second VITA with this order augmentation
    /// ([`vita::crates::ttt::OrderAugment`]; `checkpoints/vita-<kind>`, column `vita-<kind>`) and
    /// evaluate it beside the paper's VITA, whose windows all run forward.
    pub order_augment: Option<OrderAugment>,
    /// The image tower's precision for the store (`vita encode --precision`). The demo's own
    /// encoder is exported in fp32, bf16 and int8; a given `encoder` must hold the one asked.
    /// Anything but fp32 is recorded in `demo.json`, so changing it starts over.
    pub precision: PrecisionChoice,
    /// The synthetic world's version (`vita synth --world-version`) of the demo's world and
    /// of its pretraining corpus: 3, the world the shipped encoder (`encoders/vita-synth-clip`)
    /// was trained on; 2 is the world of the demos before it. Recorded in `demo.json` when it
    /// is not 2 (demos of version 2 recorded none), so changing it starts over.
    pub world_version: u32,
}

impl Default for DemoPlan {
    fn default() -> Self {
        DemoPlan {
            out: PathBuf::from("runs/demo"),
            encoder: None,
            make_encoder: DemoEncoder::default(),
            train: 200,
            eval: 40,
            epochs: 40,
            lr: 3e-3,
            seed: 0,
            bootstrap_reps: 10_000,
            sweep: Sweep::default(),
            full: false,
            order_augment: None,
            precision: PrecisionChoice::default(),
            world_version: 3,
        }
    }
}

/// How the demo makes its encoder when none is given.
#[derive(Debug, Clone, PartialEq)]
pub enum DemoEncoder {
    /// Pretrain a small CLIP on a `vita synth --corpus` (`scripts/pretrain_clip.py`).
    Pretrain {
        /// Frames of the training corpus (its seed is the demo's + 1; the held-out
        /// retrieval corpus of 2000 frames has the demo's + 2).
        pairs: usize,
        /// The script's preset (`small`; `tiny` for tests).
        preset: String,
        /// Optimizer steps (the preset's when `None`).
        steps: Option<usize>,
    },
    /// Export the random-init `tiny` encoder (a pipeline check: its features carry little of
    /// the world's state).
    RandomInitTiny,
}

impl Default for DemoEncoder {
    fn default() -> Self {
        DemoEncoder::Pretrain {
            pairs: 20_000,
            preset: "small".into(),
            steps: None,
        }
    }
}

/// One step the demo ran.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoStep {
    /// What it did.
    pub what: &'static str,
    /// The command that does the same.
    pub command: String,
    /// Seconds it took in this run.
    pub seconds: f64,
}

/// What [`run_demo`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoReport {
    /// The steps, in order.
    pub steps: Vec<DemoStep>,
    /// The evaluation.
    pub eval: EvalReport,
    /// The sampler ablation (with `full`).
    pub samplers: Option<SamplerReport>,
    /// The report's first line: what the numbers can and cannot mean.
    pub disclaimer: String,
    /// Seconds of the whole run.
    pub seconds: f64,
}

/// A command line as a shell would read it back.
fn command_line(program: &str, args: &[String]) -> String {
    let quote = |arg: &String| {
        if arg
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./=:,".contains(c))
        {
            arg.clone()
        } else {
            format!("'{}'", arg.replace('\'', r"'\''"))
        }
    };
    std::iter::once(program.to_string())
        .chain(args.iter().map(quote))
        .collect::<Vec<_>>()
        .join(" ")
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

fn strings(args: &[&str]) -> Vec<String> {
    args.iter().map(|a| a.to_string()).collect()
}

/// The steps of one demo run, timed and recorded.
struct Steps<'e, 'f> {
    done: Vec<DemoStep>,
    on_event: &'e mut (dyn FnMut(Event<'_>) + 'f),
}

impl Steps<'_, '_> {
    /// Runs `step` as the step `what`, recorded as `program args`.
    fn run<T>(
        &mut self,
        what: &'static str,
        program: &str,
        args: &[String],
        step: impl FnOnce(OnEvent<'_>) -> Result<T>,
    ) -> Result<T> {
        let command = command_line(program, args);
        (self.on_event)(Event::Step {
            what,
            command: &command,
        });
        let started = Instant::now();
        let out = step(&mut *self.on_event)
            .map_err(|e| e.context(format!("{what} failed (the same as: {command})")))?;
        self.done.push(DemoStep {
            what,
            command,
            seconds: started.elapsed().as_secs_f64(),
        });
        Ok(out)
    }

    /// Runs an external program (bootstrap, the Python exporter); its output goes to this
    /// process's stderr.
    fn external(
        &mut self,
        what: &'static str,
        program: &Path,
        shown: &str,
        args: &[String],
        cwd: &Path,
    ) -> Result<()> {
        self.run(what, shown, args, |on_event| {
            // Its output reaches the caller line by line: stderr as it comes, stdout (read
            // beside it so that neither pipe fills) after.
            let mut child = std::process::Command::new(program)
                .args(args)
                .current_dir(cwd)
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .map_err(io(program))?;
            let stdout = child.stdout.take().map(|out| {
                std::thread::spawn(move || {
                    BufReader::new(out)
                        .lines()
                        .map_while(|l| l.ok())
                        .collect::<Vec<_>>()
                })
            });
            if let Some(err) = child.stderr.take() {
                for line in BufReader::new(err).lines().map_while(|l| l.ok()) {
                    log(on_event, &line);
                }
            }
            for line in stdout.and_then(|t| t.join().ok()).unwrap_or_default() {
                log(on_event, &line);
            }
            let status = child.wait().map_err(io(program))?;
            match status.success() {
                true => Ok(()),
                false => Err(Error::invalid(
                    shown,
                    format!("exited with {status}; its message is above"),
                )),
            }
        })
    }
}

/// The checkout holding `scripts/export_openclip.py`: the current folder or one above it,
/// else the one this crate was built from.
fn project_root() -> Result<PathBuf> {
    let marker = |d: &Path| d.join("scripts/export_openclip.py").is_file();
    if let Ok(cwd) = std::env::current_dir() {
        if let Some(d) = cwd.ancestors().find(|d| marker(d)) {
            return Ok(d.to_path_buf());
        }
    }
    let built = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    match marker(&built) {
        true => Ok(built),
        false => Err(Error::invalid("vita checkout", "cannot find scripts/export_openclip.py to make the demo's encoder; run from the checkout or give an encoder folder (--encoder DIR)")),
    }
}

/// The Python of `scripts/bootstrap.sh`'s venv (installing what is missing first):
/// `VITA_VENV` when set, else `.venv` in the checkout `root`.
fn python(root: &Path, steps: &mut Steps<'_, '_>) -> Result<PathBuf> {
    steps.external(
        "bootstrap the Python side (torch, open_clip) if missing",
        Path::new("bash"),
        "bash",
        &strings(&["scripts/bootstrap.sh", "--export"]),
        root,
    )?;
    let venv = std::env::var_os("VITA_VENV")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join(".venv"));
    Ok(venv.join("bin/python"))
}

/// The image towers the demo's own encoder is exported in (`--precision` of the scripts).
const DEMO_PRECISIONS: &str = "fp32,bf16,int8";

/// The encoder folder: the plan's, the in-house CLIP pretrained into
/// `out/encoder-synth-clip`, or the tiny one exported into `out/encoder-tiny`.
fn encoder(plan: &DemoPlan, steps: &mut Steps<'_, '_>) -> Result<PathBuf> {
    if let Some(dir) = &plan.encoder {
        return Ok(dir.clone());
    }
    let name = match &plan.make_encoder {
        DemoEncoder::Pretrain { .. } => "encoder-synth-clip",
        DemoEncoder::RandomInitTiny => "encoder-tiny",
    };
    let dir = plan.out.join(name);
    if reusable(plan, &dir, name, steps)? {
        return Ok(dir);
    }
    let root = project_root()?;
    let python = python(&root, steps)?;
    let abs = |p: &Path| std::path::absolute(p).map_err(io(p)).map(|p| s(&p));
    let (what, args) = match &plan.make_encoder {
        DemoEncoder::Pretrain {
            pairs,
            preset,
            steps: n_steps,
        } => {
            corpora(plan, *pairs, steps)?;
            let mut args = strings(&[
                "scripts/pretrain_clip.py",
                "--corpus",
                &abs(&plan.out.join("corpus"))?,
                "--heldout",
                &abs(&plan.out.join("corpus-heldout"))?,
                "--preset",
                preset,
                "--seed",
                &plan.seed.to_string(),
                "--precision",
                DEMO_PRECISIONS,
                "--out",
                &abs(&dir)?,
            ]);
            if let Some(n) = n_steps {
                args.extend(["--steps".to_string(), n.to_string()]);
            }
            ("pretrain the in-house CLIP on the corpus", args)
        }
        DemoEncoder::RandomInitTiny => (
            "export the tiny encoder (random-init)",
            strings(&[
                "scripts/export_openclip.py",
                "--preset",
                "tiny",
                "--seed",
                "0",
                "--precision",
                DEMO_PRECISIONS,
                "--out",
                &abs(&dir)?,
            ]),
        ),
    };
    steps.external(what, &python, ".venv/bin/python", &args, &root)?;
    Ok(dir)
}

/// Whether the encoder in `dir` was made with the plan's settings; one made with others is
/// removed, with the corpora it was trained on, so that it is made again.
fn reusable(plan: &DemoPlan, dir: &Path, name: &str, steps: &mut Steps<'_, '_>) -> Result<bool> {
    if !dir.join("encoder.json").is_file() {
        return Ok(false);
    }
    if made_by(dir, plan) {
        return Ok(true);
    }
    log(
        steps.on_event,
        &format!(
            "note: {} was made with other settings; making it again",
            dir.display()
        ),
    );
    for sub in [name, "corpus", "corpus-heldout"] {
        let d = plan.out.join(sub);
        if d.exists() {
            std::fs::remove_dir_all(&d).map_err(io(&d))?;
        }
    }
    Ok(false)
}

/// The pretraining corpus (`out/corpus`, `pairs` frames, seed + 1) and the held-out one
/// its retrieval is measured on (`out/corpus-heldout`, 2000 frames, seed + 2).
fn corpora(plan: &DemoPlan, pairs: usize, steps: &mut Steps<'_, '_>) -> Result<()> {
    let corpora = [
        ("corpus", pairs, plan.seed + 1),
        ("corpus-heldout", 2000, plan.seed + 2),
    ];
    for (sub, pairs, seed) in corpora {
        let out = plan.out.join(sub);
        let args = strings(&[
            "synth",
            "--corpus",
            &pairs.to_string(),
            "--seed",
            &seed.to_string(),
            "--world-version",
            &plan.world_version.to_string(),
            "--out",
            &s(&out),
        ]);
        let synth::Plan::Corpus(out, config) = synth_plan(&args)? else {
            return Err(not_the_command(&args, "vita synth --corpus"));
        };
        steps.run(
            "synthesize a caption corpus of the world's states",
            "vita",
            &args,
            |on_event| vita::synthesize_corpus(&out, &config, on_event),
        )?;
    }
    Ok(())
}

/// Whether the encoder in `dir` is what `plan` would make.
fn made_by(dir: &Path, plan: &DemoPlan) -> bool {
    let Ok(config) = vita::crates::encoder::read_config(dir) else {
        return false;
    };
    // Folders of vita 0.2.0 hold only the fp32 tower.
    if let PrecisionChoice::Exactly(p) = plan.precision {
        if !config.precisions().contains(&p) {
            return false;
        }
    }
    match (config.weights, &plan.make_encoder) {
        (
            Weights::PretrainedInHouse {
                corpus_seed,
                pairs,
                preset,
                seed,
                steps,
                ..
            },
            DemoEncoder::Pretrain {
                pairs: want_pairs,
                preset: want_preset,
                steps: want_steps,
            },
        ) => {
            corpus_seed == plan.seed + 1
                && pairs == *want_pairs as u64
                && seed == plan.seed
                && preset == *want_preset
                && want_steps.is_none_or(|n| n as u64 == steps)
        }
        (Weights::RandomInit { .. }, DemoEncoder::RandomInitTiny) => true,
        _ => false,
    }
}

/// With settings other than the ones `out/demo.json` records, the demo's own folders are
/// removed so that no step reuses results made with something else; folders of those names
/// without a `demo.json` are not the demo's, and an error.
fn start_over_if_changed(
    out: &Path,
    settings: &serde_json::Value,
    on_event: OnEvent<'_>,
) -> Result<()> {
    let record = out.join("demo.json");
    let ours = ["world", "store", "checkpoints", "eval", "samplers"];
    let present: Vec<PathBuf> = ours
        .iter()
        .map(|sub| out.join(sub))
        .filter(|d| d.exists())
        .collect();
    match std::fs::read_to_string(&record) {
        Ok(text) => {
            let found = serde_json::from_str::<serde_json::Value>(&text).ok();
            if found.as_ref() != Some(settings) && !present.is_empty() {
                log(on_event, &format!(
                    "note: {} holds a demo run with other settings ({}); removing its {} and starting over",
                    out.display(),
                    record.display(),
                    ours.join(", ")
                ));
                for dir in &present {
                    std::fs::remove_dir_all(dir).map_err(io(dir))?;
                }
            }
        }
        Err(_) if !present.is_empty() => {
            let listed: Vec<String> = present.iter().map(|p| s(p)).collect();
            return Err(Error::setting("out", out.display(), format!("holds {} but no demo.json, so it is not a folder `vita demo` made (or one made by an older vita); remove them or give another --out", listed.join(", "))));
        }
        Err(_) => {}
    }
    write_json(&record, settings)
}

fn write_json(path: &Path, value: &serde_json::Value) -> Result<()> {
    let mut bytes = serde_json::to_vec_pretty(value).map_err(|e| Error::Json {
        path: path.to_path_buf(),
        source: e,
    })?;
    bytes.push(b'\n');
    Ok(write_atomic(path, &bytes)?)
}

/// Runs the demo of `plan`, reporting each step (`Event::Step`), its progress and notes
/// through `on_event`.
pub fn run_demo(plan: &DemoPlan, on_event: &mut dyn FnMut(Event<'_>)) -> Result<DemoReport> {
    plan.sweep.validate()?;
    if plan.order_augment == Some(OrderAugment::None) {
        return Err(Error::setting(
            "order_augment",
            "none",
            "the demo always trains the paper's VITA (no augmentation); give reverse, shuffle or mixed",
        ));
    }
    for (setting, v) in [
        ("train", plan.train),
        ("eval", plan.eval),
        ("epochs", plan.epochs),
    ] {
        if v == 0 {
            return Err(Error::setting(setting, 0, "the demo needs at least 1"));
        }
    }
    let total = Instant::now();
    let out = &plan.out;
    vita::crates::artifacts::create_output_dir(out)?;
    let mut steps = Steps {
        done: Vec::new(),
        on_event,
    };
    let encoder = encoder(plan, &mut steps)?;
    let config = vita::crates::encoder::read_config(&encoder)?;
    if let PrecisionChoice::Exactly(precision) = plan.precision {
        // Before the world is made: a folder without the tower asked cannot encode the store.
        vita::crates::encoder::image_tower_file(&encoder, &config, precision)?;
    }
    let disclaimer = disclaimer(&config);
    let mut settings = serde_json::json!({
        "vita_version": env!("CARGO_PKG_VERSION"),
        "encoder_hash": vita::crates::artifacts::encoder_dir_hash(&encoder)?,
        "seed": plan.seed,
        "train": plan.train,
        "eval": plan.eval,
        "epochs": plan.epochs,
        "lr": plan.lr,
    });
    // Absent for fp32, so fp32 runs of earlier versions are reused as they are.
    if plan.precision != PrecisionChoice::default() {
        settings["precision"] = plan.precision.name().into();
    }
    // Absent for version 2, so the runs of earlier versions are reused as they are.
    if plan.world_version != 2 {
        settings["world_version"] = plan.world_version.into();
    }
    start_over_if_changed(out, &settings, steps.on_event)?;
    let store = world_and_store(plan, &encoder, &mut steps)?;
    let checkpoints = train_methods(plan, &store, &mut steps)?;
    let eval = evaluation(plan, &encoder, &store, &checkpoints, &mut steps)?;
    let samplers = match plan.full {
        true => Some(sampler_ablation(plan, &store, &mut steps)?),
        false => None,
    };
    let filmstrips = filmstrips(plan, &eval)?;
    let report = DemoReport {
        steps: steps.done,
        eval,
        samplers,
        disclaimer,
        seconds: 0.0,
    };
    write_markdown(plan, &report, &encoder, &filmstrips)?;
    Ok(DemoReport {
        seconds: total.elapsed().as_secs_f64(),
        ..report
    })
}

/// Steps 2 and 3: the world, and its features in one store.
fn world_and_store(plan: &DemoPlan, encoder: &Path, steps: &mut Steps<'_, '_>) -> Result<PathBuf> {
    let world = plan.out.join("world");
    let args = strings(&[
        "synth",
        "--out",
        &s(&world),
        "--seed",
        &plan.seed.to_string(),
        "--train",
        &plan.train.to_string(),
        "--eval",
        &plan.eval.to_string(),
        "--world-version",
        &plan.world_version.to_string(),
    ]);
    let synth::Plan::World(world, synth) = synth_plan(&args)? else {
        return Err(not_the_command(&args, "vita synth"));
    };
    steps.run(
        "synthesize the benchmark world",
        "vita",
        &args,
        |on_event| vita::synthesize(&world, &synth, on_event),
    )?;
    let store = plan.out.join("store");
    let mut args = strings(&[
        "encode",
        "--encoder",
        &s(encoder),
        "--manifest",
        &s(&world.join("manifest.jsonl")),
        "--out",
        &s(&store),
        "--strict",
    ]);
    if plan.precision != PrecisionChoice::default() {
        args.extend(["--precision".to_string(), plan.precision.name().to_string()]);
    }
    let encode = parsed(&args, |c| match c {
        Command::Encode(a) => Some(commands::encode::plan(*a)),
        _ => None,
    })?;
    steps.run(
        "encode every split (train, val, test) into one feature store",
        "vita",
        &args,
        |on_event| encode_dataset(&encode, on_event),
    )?;
    Ok(store)
}

/// Step 4: VITA, CLIP-FT and CLIP-GRU on the train split (`synth_train`), validated on the
/// val split after every epoch, each resumed where it stopped.
fn train_methods(plan: &DemoPlan, store: &Path, steps: &mut Steps<'_, '_>) -> Result<PathBuf> {
    let config_path = plan.out.join("train_config.json");
    write_json(
        &config_path,
        &serde_json::json!({
            "train": {"lr": plan.lr, "epochs": plan.epochs, "seed": plan.seed},
            "init_seed": plan.seed,
        }),
    )?;
    let checkpoints = plan.out.join("checkpoints");
    let mut runs = vec![
        (MethodKind::Vita, "meta-train VITA on the train split", None),
        (
            MethodKind::ClipFt,
            "train CLIP-FT (frames, 10x the steps)",
            None,
        ),
        (MethodKind::ClipGru, "train CLIP-GRU", None),
    ];
    if let Some(kind) = plan.order_augment {
        runs.push((
            MethodKind::Vita,
            "meta-train VITA with order augmentation",
            Some(kind),
        ));
    }
    for (method, what, augment) in runs {
        let name = augment.map_or(method.name().to_string(), augmented_name);
        let out = checkpoints.join(&name);
        let mut args = strings(&[
            "train",
            "--method",
            method.name(),
            "--store",
            &s(store),
            "--split",
            "train",
            "--val-split",
            "val",
            "--config",
            &s(&config_path),
            "--out",
            &s(&out),
            "--resume",
        ]);
        if let Some(kind) = augment {
            args.extend(["--order-augment".to_string(), kind.name().to_string()]);
        }
        let train = parsed(&args, |c| match c {
            Command::Train(a) => Some(commands::train::plan(*a)),
            _ => None,
        })?;
        steps.run(what, "vita", &args, |on_event| {
            run_training(&train, on_event)
        })?;
    }
    Ok(checkpoints)
}

/// The checkpoint folder and column of the demo's VITA trained with `kind`: `vita-<kind>`.
fn augmented_name(kind: OrderAugment) -> String {
    format!("vita-{}", kind.name())
}

/// Step 5: every method on the test split, with BinVOC, the ablation and the sweep, the
/// sweep and the tuning of the TTT variants on the val split.
fn evaluation(
    plan: &DemoPlan,
    encoder: &Path,
    store: &Path,
    checkpoints: &Path,
    steps: &mut Steps<'_, '_>,
) -> Result<EvalReport> {
    let eval_dir = plan.out.join("eval");
    let mut methods: Vec<String> = vec![s(&checkpoints.join(MethodKind::Vita.name()))];
    // The augmented VITA beside the paper's.
    if let Some(kind) = plan.order_augment {
        let name = augmented_name(kind);
        methods.push(format!("{name}={}", s(&checkpoints.join(&name))));
    }
    methods.extend(
        [MethodKind::ClipFt, MethodKind::ClipGru]
            .iter()
            .map(|m| s(&checkpoints.join(m.name()))),
    );
    // The clock (value = t/T) shows what counting frames alone scores on every table.
    methods.extend(["vlm-cl", "vlm-rm", "clock"].map(String::from));
    let mut args = vec!["eval".to_string()];
    for m in methods {
        args.extend(["--method".to_string(), m]);
    }
    let lrs: Vec<String> = plan
        .sweep
        .inner_lrs
        .iter()
        .map(|x| format!("{x:?}"))
        .collect();
    let inner: Vec<String> = plan
        .sweep
        .inner_steps
        .iter()
        .map(|x| x.to_string())
        .collect();
    // The test split's datasets come in vita-synth's order (the paper's table's); the sweep
    // and the tuning of the TTT variants on the val split.
    args.extend(strings(&[
        "--encoder",
        &s(encoder),
        "--store",
        &s(store),
        "--split",
        "test",
        "--val-split",
        "val",
        "--expert-dataset",
        "synth_test_id",
        "--probes",
        "--sweep",
        "--sweep-lr",
        &lrs.join(","),
        "--sweep-steps",
        &inner.join(","),
        "--bootstrap-reps",
        &plan.bootstrap_reps.to_string(),
        "--seed",
        &plan.seed.to_string(),
        "--out",
        &s(&eval_dir),
    ]));
    let (eval, eval_dir) = parsed(&args, |c| match c {
        Command::Eval(a) => Some(Ok(commands::eval::plan(&a))),
        _ => None,
    })?;
    steps.run("evaluate every method", "vita", &args, |on_event| {
        let report = evaluate(&eval, on_event)?;
        let files = write_report(&report, &eval_dir)?;
        log(on_event, &files.summary(&eval_dir));
        Ok(report)
    })
}

/// Step 6 (with `full`): the sampler ablation on the same splits and training settings.
fn sampler_ablation(
    plan: &DemoPlan,
    store: &Path,
    steps: &mut Steps<'_, '_>,
) -> Result<SamplerReport> {
    let config_path = plan.out.join("train_config.json");
    let args = strings(&[
        "experiment",
        "samplers",
        "--store",
        &s(store),
        "--split",
        "train",
        "--test-split",
        "test",
        "--expert-dataset",
        "synth_test_id",
        "--config",
        &s(&config_path),
        "--bootstrap-reps",
        &plan.bootstrap_reps.to_string(),
        "--seed",
        &plan.seed.to_string(),
        "--out",
        &s(&plan.out.join("samplers")),
    ]);
    let experiment = parsed(&args, |c| match c {
        Command::Experiment(ExperimentCommand::Samplers(a)) => {
            Some(commands::experiment_samplers::plan(*a))
        }
        _ => None,
    })?;
    steps.run(
        "the sampler ablation (5 VITA runs)",
        "vita",
        &args,
        |on_event| run_sampler_experiment(&experiment, on_event),
    )
}

/// `vita args…` through the command line's own parser and the command's own plan: what a
/// step runs is what its recorded command runs. `pick` takes the plan of the one command
/// expected.
fn parsed<T>(
    args: &[String],
    pick: impl FnOnce(Command) -> Option<anyhow::Result<T>>,
) -> Result<T> {
    let line = || command_line("vita", args);
    let command = crate::parse_command(args.iter().cloned()).map_err(|e| {
        let first = e.to_string().lines().next().unwrap_or_default().to_string();
        Error::invalid(
            line(),
            format!("the demo's command does not parse: {first}"),
        )
    })?;
    match pick(command) {
        Some(plan) => plan.map_err(|e| Error::invalid(line(), format!("{e:#}"))),
        None => Err(Error::invalid(
            line(),
            "the demo parsed another command than it wrote",
        )),
    }
}

/// The plan of a `vita synth` command line.
fn synth_plan(args: &[String]) -> Result<synth::Plan> {
    parsed(args, |c| match c {
        Command::Synth(a) => Some(Ok(synth::plan(a))),
        _ => None,
    })
}

/// The error of a command line that parsed as another form of its command.
fn not_the_command(args: &[String], want: &str) -> Error {
    Error::invalid(
        command_line("vita", args),
        format!("not a `{want}` command"),
    )
}

/// Filmstrips per dataset of the test tables: the frames of its first two plotted
/// trajectories under the value curves of every method, as `filmstrips/<dataset>_<k>.png`
/// (files relative to `out`).
fn filmstrips(plan: &DemoPlan, eval: &EvalReport) -> Result<Vec<String>> {
    {
        let manifest = plan.out.join("world/manifest.jsonl");
        let text = std::fs::read_to_string(&manifest).map_err(io(&manifest))?;
        let folders: std::collections::HashMap<String, String> = text
            .lines()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .filter_map(|v| {
                Some((
                    v["id"].as_str()?.to_string(),
                    v["frames"].as_str()?.to_string(),
                ))
            })
            .collect();
        let mut files = Vec::new();
        for (di, ds) in eval.datasets.iter().enumerate() {
            for (k, (id, task)) in ds.plotted.iter().enumerate().take(2) {
                let Some(folder) = folders.get(id) else {
                    continue;
                };
                let dir = plan.out.join("world").join(folder);
                let frames = (0..)
                    .map(|t| dir.join(format!("im_{t}.jpg")))
                    .take_while(|p| p.is_file())
                    .map(|p| {
                        let bytes = std::fs::read(&p).map_err(io(&p))?;
                        decode_image(&bytes)
                            .map(|i| i.to_rgb8())
                            .map_err(|e| Error::invalid(p.display(), e))
                    })
                    .collect::<Result<Vec<_>>>()?;
                let labels = vita::plot::curve_labels(eval, di, id);
                let curves = vita::plot::curves_of(eval, di, k, &labels);
                let name = format!("filmstrips/{}_{k}.png", ds.name);
                let path = plan.out.join(&name);
                if let Some(parent) = path.parent() {
                    std::fs::create_dir_all(parent).map_err(io(parent))?;
                }
                vita::plot::filmstrip(
                    &path,
                    &format!("{}: \"{task}\"", ds.name),
                    &frames,
                    &curves,
                )?;
                files.push(name);
            }
        }
        Ok(files)
    }
}

/// The encoder's section of the report: where it came from, and for the in-house CLIP its
/// held-out retrieval before and after pretraining (from its `pretrain.json`).
fn encoder_markdown(encoder: &Path) -> String {
    let mut md = String::from(
        "## The encoder

",
    );
    let path = encoder.join("pretrain.json");
    let Ok(text) = std::fs::read_to_string(&path) else {
        md.push_str(&format!(
            "`{}` (no pretraining report beside it).\n\n",
            encoder.display()
        ));
        return md;
    };
    let doc: PretrainReport = match serde_json::from_str(&text) {
        Ok(doc) => doc,
        Err(e) => {
            md.push_str(&format!(
                "`{}`: its `pretrain.json` cannot be read ({e}).\n\n",
                encoder.display()
            ));
            return md;
        }
    };
    let r = &doc.retrieval;
    md.push_str(&format!(
        "`{}`: open_clip `{}` pretrained by `scripts/pretrain_clip.py` (open_clip's ClipLoss) for {} steps of {} pairs on a caption corpus of {} frames of random world states (seed {}), in {:.3} s. Held-out retrieval on {} frames of another seed ({} distinct descriptions), before and after pretraining; chance in brackets. Done vs not done: how often a frame is closer to the instruction of a task it shows done than to one it shows not done; done frame vs not: how often, for one instruction, a frame that shows it done is closer to it than a frame that shows it not done (this one cannot be won by preferring some wording; chance 0.5 for both).\n\n",
        encoder.display(),
        doc.model,
        doc.steps,
        doc.batch,
        doc.corpus.pairs,
        doc.corpus.config.seed,
        doc.elapsed_s.train,
        r.trained.images,
        r.trained.texts,
    ));
    md.push_str("| | image→text top-1 | top-5 | text→image top-1 | top-5 | done vs not done | done frame vs not |\n|---|---:|---:|---:|---:|---:|---:|\n");
    for (name, x) in [("untrained", &r.untrained), ("pretrained", &r.trained)] {
        let cell = |k: &TopK, top5: bool| match top5 {
            false => format!("{:.3} ({:.3})", k.top1, k.chance_top1),
            true => format!("{:.3} ({:.3})", k.top5, k.chance_top5),
        };
        md.push_str(&format!(
            "| {name} | {} | {} | {} | {} | {:.3} | {:.3} |\n",
            cell(&x.image_to_text, false),
            cell(&x.image_to_text, true),
            cell(&x.text_to_image, false),
            cell(&x.text_to_image, true),
            x.done_vs_not_done.accuracy,
            x.done_frame_vs_not_done_frame.accuracy,
        ));
    }
    md.push('\n');
    md.push_str(&targets_markdown(encoder));
    md
}

/// What the demo reads of `scripts/pretrain_clip.py`'s `pretrain.json` (its other fields
/// are left unread).
#[derive(serde::Deserialize)]
struct PretrainReport {
    model: String,
    steps: u64,
    batch: u64,
    corpus: PretrainCorpus,
    elapsed_s: PretrainTimes,
    retrieval: PretrainRetrieval,
}

#[derive(serde::Deserialize)]
struct PretrainCorpus {
    pairs: u64,
    config: PretrainSeed,
}

#[derive(serde::Deserialize)]
struct PretrainSeed {
    seed: u64,
}

#[derive(serde::Deserialize)]
struct PretrainTimes {
    train: f64,
}

/// Held-out retrieval before and after pretraining.
#[derive(serde::Deserialize)]
struct PretrainRetrieval {
    untrained: Retrieval,
    trained: Retrieval,
}

#[derive(serde::Deserialize)]
struct Retrieval {
    images: u64,
    texts: u64,
    image_to_text: TopK,
    text_to_image: TopK,
    done_vs_not_done: Accuracy,
    done_frame_vs_not_done_frame: Accuracy,
}

#[derive(serde::Deserialize)]
struct TopK {
    top1: f64,
    chance_top1: f64,
    top5: f64,
    chance_top5: f64,
}

#[derive(serde::Deserialize)]
struct Accuracy {
    accuracy: f64,
}

/// One row of a shipped encoder's `check.json` `pretrain_figures.targets` (written by
/// `scripts/ship_encoder.py`): a held-out figure, its value on world version 2 before, the
/// target and the shipped encoder's value.
#[derive(serde::Deserialize)]
struct TargetRow {
    figure: String,
    world_v2: f64,
    target: f64,
    value: Option<f64>,
    met: bool,
}

/// For an encoder packed by `scripts/ship_encoder.py`: its held-out figures against the
/// targets it was made for (nothing for any other encoder).
fn targets_markdown(encoder: &Path) -> String {
    #[derive(serde::Deserialize)]
    struct Figures {
        targets: Vec<TargetRow>,
    }
    #[derive(serde::Deserialize)]
    struct Check {
        pretrain_figures: Figures,
    }
    let Some(check) = std::fs::read_to_string(encoder.join("check.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<Check>(&t).ok())
    else {
        return String::new();
    };
    let mut md = String::from(
        "Held-out figures of the shipped encoder against its targets (corpus states of another seed; `probe.json` and `check.json` beside it), beside the in-house CLIP of world version 2:\n\n| figure | world v2 | target | this encoder | met |\n|---|---:|---:|---:|:---:|\n",
    );
    for r in &check.pretrain_figures.targets {
        let value = r.value.map_or("-".to_string(), |v| format!("{v:.3}"));
        let met = if r.met { "yes" } else { "no" };
        md.push_str(&format!(
            "| {} | {:.3} | ≥ {:.2} | {value} | {met} |\n",
            r.figure, r.world_v2, r.target
        ));
    }
    let missed = check
        .pretrain_figures
        .targets
        .iter()
        .filter(|r| !r.met)
        .count();
    if missed > 0 {
        md.push_str(&format!(
            "\n{missed} of {} targets not met: how far each pretraining attempt got, and why, is in the project's `docs/FINDINGS.md` (§1).\n",
            check.pretrain_figures.targets.len()
        ));
    }
    md.push('\n');
    md
}

/// Last: `report.md`, the steps with their commands, the encoder, every table, the
/// filmstrips and the plots.
fn write_markdown(
    plan: &DemoPlan,
    report: &DemoReport,
    encoder: &Path,
    filmstrips: &[String],
) -> Result<()> {
    let eval_dir = plan.out.join("eval");
    let tables_path = eval_dir.join("tables.md");
    let tables = std::fs::read_to_string(&tables_path).map_err(io(&tables_path))?;
    let mut md = format!("{}\n\n# VITA demo\n\n", report.disclaimer);
    let store = plan.out.join("store");
    let precision = vita::crates::store::read_meta(&store)?.precision();
    md.push_str(&format!(
        "vita {}, seed {}, {}. Features from the image tower in {precision}{}. Training on the train split: lr {} for {} epochs (VITA, CLIP-GRU: batch 32 trajectories x 8 windows; CLIP-FT: 10x the steps on batches of 2048 frames), the paper's other settings; the paper trains at lr 1e-4 for 5 epochs on far more data. Resolved configs: `eval/eval.json`, `checkpoints/*/config.json`.\n\n",
        env!("CARGO_PKG_VERSION"),
        plan.seed,
        date_utc(),
        match precision {
            Precision::Fp32 => "",
            _ => " (`--precision`; the paper's CLIP runs in fp32)",
        },
        plan.lr,
        plan.epochs
    ));
    if let Some(kind) = plan.order_augment {
        md.push_str(&format!(
            "`{}` is VITA trained the same way with `--order-augment {kind}`: half its meta-training windows play {}, each frame labelled with its own progress t/T (an option beside the paper's method, whose windows all run forward), so the fast weights' drift over a window stops coming with rising labels. Compare the two in the probes per dataset and the TTT-variant tables.\n\n",
            augmented_name(kind),
            match kind {
                OrderAugment::Reverse => "backwards",
                OrderAugment::Shuffle => "in a random order",
                _ => "backwards or in a random order",
            }
        ));
    }
    md.push_str("## What ran\n\nSeconds of this run; a step that found its results from an earlier run reused them.\n\n| step | command | seconds |\n|---|---|---:|\n");
    for st in &report.steps {
        md.push_str(&format!(
            "| {} | `{}` | {:.1} |\n",
            st.what,
            st.command.replace('|', "\\|"),
            st.seconds
        ));
    }
    md.push('\n');
    md.push_str(&encoder_markdown(encoder));
    md.push_str(&tables);
    match &report.samplers {
        Some(samplers) => {
            md.push('\n');
            md.push_str(&samplers.markdown);
        }
        None => md.push_str("\nThe sampler ablation (Disc@VOC of five training samplers, the paper's Table 5) is left out to keep the demo short: `vita demo --full` adds it.\n"),
    }
    if !filmstrips.is_empty() {
        md.push_str("\n## Filmstrips\n\nFrames of the first trajectories of every test dataset over the value curves of every method.\n\n");
        for f in filmstrips {
            md.push_str(&format!("![{f}]({f})\n"));
        }
    }
    md.push_str("\n## Plots\n\n");
    let plots_path = eval_dir.join("eval.json");
    let text = std::fs::read_to_string(&plots_path).map_err(io(&plots_path))?;
    let eval_json: serde_json::Value = serde_json::from_str(&text).map_err(|e| Error::Json {
        path: plots_path,
        source: e,
    })?;
    for p in eval_json["plots"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|p| p.as_str())
    {
        md.push_str(&format!("- [`{p}`](eval/{p})\n"));
    }
    if md.contains("(eval/plots/voc.png)") {
        md.push_str("\n![VOC per dataset](eval/plots/voc.png)\n");
    }
    Ok(write_atomic(&plan.out.join("report.md"), md.as_bytes())?)
}
