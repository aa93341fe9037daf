//! `vita demo`: the whole protocol offline in one command. Exports the `tiny` encoder
//! (random-init: weights cannot be fetched here) unless `--encoder` is given, synthesizes the
//! benchmark world, encodes it, trains VITA and the learned baselines, evaluates every
//! method and writes `runs/demo/report.md`. Each step is the `vita` command a user would
//! type (printed as it runs, listed in the report), and each reuses what an earlier run
//! left: a second run only re-evaluates.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{bail, Context, Result};

use crate::output::print_stdout;

/// Flags of `vita demo`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Folder for everything the demo makes.
    #[arg(long, value_name = "DIR", default_value = "runs/demo")]
    out: PathBuf,
    /// Run the protocol with this exported encoder (e.g. real OpenCLIP weights) instead of
    /// exporting the random-init `tiny` one.
    #[arg(long, value_name = "DIR")]
    encoder: Option<PathBuf>,
    /// Training trajectories of the synthetic world.
    #[arg(long, default_value_t = 200)]
    train: usize,
    /// Trajectories of each held-out split.
    #[arg(long, default_value_t = 40)]
    eval: usize,
    /// Training epochs of VITA and CLIP-GRU (CLIP-FT runs 10x the steps).
    #[arg(long, default_value_t = 40)]
    epochs: usize,
    /// Outer learning rate of the demo's training.
    #[arg(long, default_value_t = 3e-3)]
    lr: f64,
    /// Seed of the world, the training runs and the bootstrap.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Bootstrap resamples of the confidence intervals.
    #[arg(long, default_value_t = 10_000)]
    bootstrap_reps: usize,
    /// Inner learning rates of the sweep.
    #[arg(long, default_value = "5.0,1.0,0.1,0.05,0.01,0.001")]
    sweep_lr: String,
    /// Inner steps of the sweep.
    #[arg(long, default_value = "1,5,10")]
    sweep_steps: String,
}

struct Step {
    what: &'static str,
    command: String,
    seconds: f64,
}

fn quote(arg: &str) -> String {
    if arg
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || "-_./=:,".contains(c))
    {
        arg.to_string()
    } else {
        format!("'{}'", arg.replace('\'', r"'\''"))
    }
}

/// Runs `program args`, echoing it; stderr goes to the terminal, stdout is returned.
fn run_step(
    steps: &mut Vec<Step>,
    what: &'static str,
    program: &Path,
    shown: &str,
    args: &[String],
    cwd: Option<&Path>,
) -> Result<String> {
    let command = std::iter::once(shown.to_string())
        .chain(args.iter().map(|a| quote(a)))
        .collect::<Vec<_>>()
        .join(" ");
    eprintln!("\n==> {what}\n$ {command}");
    let started = Instant::now();
    let mut cmd = Command::new(program);
    cmd.args(args).stderr(std::process::Stdio::inherit());
    if let Some(dir) = cwd {
        cmd.current_dir(dir);
    }
    let out = cmd
        .output()
        .with_context(|| format!("{what}: cannot run {}", program.display()))?;
    if !out.status.success() {
        bail!(
            "{what} failed ({}); its message is above. Command: {command}",
            out.status
        );
    }
    steps.push(Step {
        what,
        command,
        seconds: started.elapsed().as_secs_f64(),
    });
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// The checkout holding `scripts/export_openclip.py`: the current folder or one above it,
/// else the one this binary was built from.
fn project_root() -> Result<PathBuf> {
    let marker = |d: &Path| d.join("scripts/export_openclip.py").is_file();
    if let Ok(cwd) = std::env::current_dir() {
        if let Some(d) = cwd.ancestors().find(|d| marker(d)) {
            return Ok(d.to_path_buf());
        }
    }
    let built = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    if marker(&built) {
        return Ok(built);
    }
    bail!("cannot find the vita checkout (scripts/export_openclip.py) to export the tiny encoder; run from the checkout or give --encoder DIR")
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// The first line of the report: what the numbers can and cannot mean.
fn disclaimer(encoder: &Path) -> Result<String> {
    let path = encoder.join("encoder.json");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).with_context(|| s(&path))?)
            .with_context(|| s(&path))?;
    let model = json["model"].as_str().unwrap_or("?");
    let weights = &json["weights"];
    Ok(match weights["kind"].as_str() {
        Some("random-init") => format!(
            "> **Encoder `{model}` with random-init weights (seed {}): pretrained weights cannot be downloaded here, so these numbers test the pipeline on a synthetic world; they are not the paper's results.**",
            weights["seed"]
        ),
        _ => format!(
            "> **Encoder `{model}` with weights {} on the synthetic world of `vita synth`: a protocol check, not the paper's BridgeData V2 results.**",
            serde_json::to_string(weights).unwrap_or_default()
        ),
    })
}

/// Runs `vita demo`.
pub fn run(args: Args) -> Result<()> {
    for (flag, v) in [
        ("--train", args.train),
        ("--eval", args.eval),
        ("--epochs", args.epochs),
    ] {
        if v == 0 {
            bail!("{flag} 0: the demo needs at least 1");
        }
    }
    let total = Instant::now();
    let exe = std::env::current_exe().context("cannot locate the vita binary")?;
    let out = &args.out;
    std::fs::create_dir_all(out).with_context(|| s(out))?;
    let mut steps = Vec::new();
    let vita =
        |steps: &mut Vec<Step>, what, a: Vec<String>| run_step(steps, what, &exe, "vita", &a, None);

    // 1. The encoder.
    let encoder = match &args.encoder {
        Some(dir) => dir.clone(),
        None => {
            let dir = out.join("encoder-tiny");
            if !dir.join("encoder.json").is_file() {
                let root = project_root()?;
                run_step(
                    &mut steps,
                    "bootstrap the Python side (torch, open_clip) if missing",
                    Path::new("bash"),
                    "bash",
                    &["scripts/bootstrap.sh".into(), "--export".into()],
                    Some(&root),
                )?;
                // bootstrap.sh's venv: VITA_VENV when set, else .venv in the checkout.
                let python = std::env::var_os("VITA_VENV")
                    .map(PathBuf::from)
                    .unwrap_or_else(|| root.join(".venv"))
                    .join("bin/python");
                let abs = std::path::absolute(&dir).with_context(|| s(&dir))?;
                run_step(
                    &mut steps,
                    "export the tiny encoder (random-init)",
                    &python,
                    ".venv/bin/python",
                    &[
                        "scripts/export_openclip.py".into(),
                        "--preset".into(),
                        "tiny".into(),
                        "--seed".into(),
                        "0".into(),
                        "--out".into(),
                        s(&abs),
                    ],
                    Some(&root),
                )?;
            }
            dir
        }
    };
    let first_line = disclaimer(&encoder)?;

    // What the cached steps depend on: with other settings, start over (the demo's own
    // folders only), so no step reuses results made with something else.
    let settings = serde_json::json!({
        "vita_version": env!("CARGO_PKG_VERSION"),
        "encoder_hash": crate::methods::encoder_hash(&encoder)?,
        "seed": args.seed,
        "train": args.train,
        "eval": args.eval,
        "epochs": args.epochs,
        "lr": args.lr,
    });
    let record = out.join("demo.json");
    let ours = ["world", "store", "checkpoints", "eval"];
    let present: Vec<PathBuf> = ours
        .iter()
        .map(|sub| out.join(sub))
        .filter(|d| d.exists())
        .collect();
    match std::fs::read_to_string(&record) {
        Ok(text) => {
            let found = serde_json::from_str::<serde_json::Value>(&text).ok();
            if found.as_ref() != Some(&settings) && !present.is_empty() {
                eprintln!(
                    "note: {} holds a demo run with other settings ({}); removing its {} and starting over",
                    out.display(),
                    record.display(),
                    ours.join(", ")
                );
                for dir in &present {
                    std::fs::remove_dir_all(dir).with_context(|| s(dir))?;
                }
            }
        }
        // Folders of those names without a demo.json are not the demo's to delete.
        Err(_) if !present.is_empty() => bail!(
            "{} holds {} but no demo.json, so it is not a folder `vita demo` made (or one made by an older vita); remove them or give another --out",
            out.display(),
            present
                .iter()
                .map(|p| s(p))
                .collect::<Vec<_>>()
                .join(", ")
        ),
        Err(_) => {}
    }
    let mut bytes = serde_json::to_vec_pretty(&settings)?;
    bytes.push(b'\n');
    vita_store::write_atomic(&record, &bytes).with_context(|| s(&record))?;

    // 2. The world, 3. its features.
    let world = out.join("world");
    vita(
        &mut steps,
        "synthesize the benchmark world",
        vec![
            "synth".into(),
            "--out".into(),
            s(&world),
            "--seed".into(),
            args.seed.to_string(),
            "--train".into(),
            args.train.to_string(),
            "--eval".into(),
            args.eval.to_string(),
        ],
    )?;
    let store = out.join("store");
    vita(
        &mut steps,
        "encode every split into one feature store",
        vec![
            "encode".into(),
            "--encoder".into(),
            s(&encoder),
            "--bridge".into(),
            s(&world),
            "--out".into(),
            s(&store),
            "--strict".into(),
        ],
    )?;

    // 4. Training.
    let config = out.join("train_config.json");
    let config_json = serde_json::json!({
        "train": {"lr": args.lr, "epochs": args.epochs, "seed": args.seed},
        "init_seed": args.seed,
    });
    let mut bytes = serde_json::to_vec_pretty(&config_json)?;
    bytes.push(b'\n');
    vita_store::write_atomic(&config, &bytes).with_context(|| s(&config))?;
    let checkpoints = out.join("checkpoints");
    for method in ["vita", "clip-ft", "clip-gru"] {
        vita(
            &mut steps,
            match method {
                "vita" => "meta-train VITA on synth_train",
                "clip-ft" => "train CLIP-FT (10x the steps)",
                _ => "train CLIP-GRU",
            },
            vec![
                "train".into(),
                "--method".into(),
                method.into(),
                "--store".into(),
                s(&store),
                "--dataset".into(),
                "synth_train".into(),
                "--config".into(),
                s(&config),
                "--out".into(),
                s(&checkpoints.join(method)),
                "--resume".into(),
            ],
        )?;
    }

    // 5. Evaluation.
    let eval_dir = out.join("eval");
    let mut eval_args: Vec<String> = vec!["eval".into()];
    for method in ["vita", "clip-ft", "clip-gru"] {
        eval_args.extend(["--method".into(), s(&checkpoints.join(method))]);
    }
    eval_args.extend(["--method".into(), "vlm-cl".into()]);
    eval_args.extend(["--method".into(), "vlm-rm".into()]);
    eval_args.extend(["--encoder".into(), s(&encoder)]);
    eval_args.extend(["--store".into(), s(&store)]);
    // The held-out splits, in vita-synth's order (the paper's table's).
    for d in vita_synth::datasets()
        .into_iter()
        .filter(|d| *d != "synth_train")
    {
        eval_args.extend(["--dataset".into(), d.into()]);
    }
    eval_args.extend([
        "--expert-dataset".into(),
        "synth_test_id".into(),
        "--sweep".into(),
        "--sweep-lr".into(),
        args.sweep_lr.clone(),
        "--sweep-steps".into(),
        args.sweep_steps.clone(),
        "--bootstrap-reps".into(),
        args.bootstrap_reps.to_string(),
        "--seed".into(),
        args.seed.to_string(),
        "--out".into(),
        s(&eval_dir),
    ]);
    let voc_table = vita(&mut steps, "evaluate every method", eval_args)?;

    // 6. The report.
    let tables = std::fs::read_to_string(eval_dir.join("tables.md"))
        .with_context(|| s(&eval_dir.join("tables.md")))?;
    let eval_json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(eval_dir.join("eval.json"))
            .with_context(|| s(&eval_dir.join("eval.json")))?,
    )?;
    let mut report = format!("{first_line}\n\n# VITA demo\n\n");
    report.push_str(&format!(
        "vita {}, seed {}, {}. Training: lr {} for {} epochs (VITA, CLIP-GRU; CLIP-FT 10x the steps), batch 32 trajectories x 8 windows, the paper's other settings; the paper trains at lr 1e-4 for 5 epochs on far more data. Resolved configs: `eval/eval.json`, `checkpoints/*/config.json`.\n\n",
        env!("CARGO_PKG_VERSION"),
        args.seed,
        date_utc(),
        args.lr,
        args.epochs
    ));
    report.push_str("## What ran\n\nSeconds of this run; a step that found its results from an earlier run reused them.\n\n| step | command | seconds |\n|---|---|---:|\n");
    for st in &steps {
        report.push_str(&format!(
            "| {} | `{}` | {:.1} |\n",
            st.what,
            st.command.replace('|', "\\|"),
            st.seconds
        ));
    }
    report.push('\n');
    report.push_str(&tables);
    report.push_str("\n## Plots\n\n");
    for p in eval_json["plots"].as_array().into_iter().flatten() {
        if let Some(p) = p.as_str() {
            report.push_str(&format!("- [`{p}`](eval/{p})\n"));
        }
    }
    report.push_str("\n![VOC per dataset](eval/plots/voc.png)\n");
    let report_path = out.join("report.md");
    vita_store::write_atomic(&report_path, report.as_bytes()).with_context(|| s(&report_path))?;
    eprintln!(
        "\n{}: report.md, eval/ (tables as .md/.csv/.json, plots/) in {:.0} s\n{first_line}\n",
        out.display(),
        total.elapsed().as_secs_f64()
    );
    print_stdout(&voc_table)
}

/// Today's date (UTC) as YYYY-MM-DD, from the system clock.
fn date_utc() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    // Days since 1970-01-01 to a civil date (Howard Hinnant's algorithm).
    let z = (secs / 86_400) as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!("{year:04}-{month:02}-{day:02}")
}
