//! `vita demo`, `vita eval`, `vita train --method` and `vita score` for every method, end to
//! end at a small size with the tiny encoder: every output exists and parses, the tables hold
//! every dataset × method, reruns reuse the caches and give identical results, and bad input
//! gets a message naming what is wrong.

use std::path::Path;
use std::process::{Command, Output};

use vita::Store;
use vita_tests::{self as common, fails, ok, s, vita};

fn json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// CSV rows without the leading `#` provenance line, split on commas (no quoted cells here).
fn csv_rows(path: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(path).unwrap();
    assert!(
        text.starts_with("# vita "),
        "{}: provenance line",
        path.display()
    );
    text.lines()
        .skip(1)
        .map(|l| l.split(',').map(String::from).collect())
        .collect()
}

const EXPERT: [&str; 5] = [
    "synth_test_id",
    "synth_env_shift",
    "synth_new_tasks",
    "synth_embodiment",
    "synth_both_shifts",
];
const METHODS: [&str; 5] = ["vita", "clip-ft", "clip-gru", "vlm-cl", "vlm-rm"];

#[test]
fn the_demo_protocol_end_to_end() {
    let encoder = common::encoder_dir("tiny");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let args = [
        "demo",
        "--encoder",
        s(&encoder),
        "--out",
        s(&out),
        "--train",
        "12",
        "--eval",
        "4",
        "--epochs",
        "2",
        "--bootstrap-reps",
        "200",
        "--sweep-lr",
        "0.1,0.01",
        "--sweep-steps",
        "1,2",
    ];
    let first = ok(vita(&args));
    let table = String::from_utf8_lossy(&first.stdout).to_string();
    for name in EXPERT.iter().chain(&METHODS) {
        assert!(
            table.contains(name),
            "{name} missing from the printed table:\n{table}"
        );
    }

    // The report: the disclaimer first, then every table.
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    let line1 = report.lines().next().unwrap();
    assert!(
        line1.contains("random-init") && line1.contains("not the paper's"),
        "{line1}"
    );
    for heading in [
        "## VOC",
        "## BinVOC",
        "## TTT variants",
        "## Test-time inner lr",
        "## What ran",
    ] {
        assert!(report.contains(heading), "{heading}");
    }

    // Checkpoints of the three learned methods, with their method.
    for m in ["vita", "clip-ft", "clip-gru"] {
        let cfg = json(&out.join("checkpoints").join(m).join("config.json"));
        assert_eq!(cfg["method"], m);
        assert_eq!(cfg["vita_version"], env!("CARGO_PKG_VERSION"));
        let epochs = cfg["epochs_done"].as_u64().unwrap();
        assert_eq!(
            epochs,
            if m == "clip-ft" { 20 } else { 2 },
            "{m}: CLIP-FT gets 10x"
        );
    }

    // Every table in three formats; the VOC table holds every dataset × method.
    let eval = out.join("eval");
    for stem in ["voc", "binvoc", "ablation", "sweep"] {
        assert!(eval.join(format!("{stem}.md")).is_file(), "{stem}.md");
        let doc = json(&eval.join(format!("{stem}.json")));
        assert_eq!(doc["vita_version"], env!("CARGO_PKG_VERSION"));
        assert_eq!(doc["seed"], 0);
        assert_eq!(doc["methods"].as_array().unwrap().len(), 5);
    }
    let voc = json(&eval.join("voc.json"));
    let results = voc["results"].as_array().unwrap();
    assert_eq!(results.len(), EXPERT.len() * METHODS.len());
    for d in EXPERT {
        for m in METHODS {
            let r = results
                .iter()
                .find(|r| r["dataset"] == d && r["method"] == m)
                .unwrap_or_else(|| panic!("{d} x {m}"));
            let c = &r["voc"];
            let (v, lo, hi) = (
                c["voc"].as_f64().unwrap(),
                c["ci_lower"].as_f64().unwrap(),
                c["ci_upper"].as_f64().unwrap(),
            );
            assert!(
                lo <= v + 1e-12 && v <= hi + 1e-12 && (-1.0..=1.0).contains(&v),
                "{d} x {m}"
            );
            assert!(c["pearson"].is_number() && c["kendall"].is_number());
            assert_eq!(c["trajectories"], 4);
            assert_eq!(c["per_trajectory"].as_object().unwrap().len(), 4);
        }
    }
    let rows = csv_rows(&eval.join("voc.csv"));
    assert_eq!(rows[0][..4], ["dataset", "method", "trajectories", "voc"]);
    assert_eq!(rows.len(), 1 + EXPERT.len() * METHODS.len());
    let md = std::fs::read_to_string(eval.join("voc.md")).unwrap();
    assert_eq!(
        md.lines().filter(|l| l.starts_with("| synth_")).count(),
        EXPERT.len()
    );

    let bin = json(&eval.join("binvoc.json"));
    assert_eq!(
        bin["results"]["per_dataset"].as_array().unwrap().len(),
        METHODS.len()
    );
    for m in METHODS {
        let avg = bin["results"]["avg_bin_voc"][m].as_f64().unwrap();
        assert!(avg == 0.0 || avg == 1.0, "{m}: one scripted dataset");
    }
    let ablation = json(&eval.join("ablation.json"));
    assert_eq!(
        ablation["results"].as_array().unwrap().len(),
        5 * EXPERT.len()
    );
    let sweep = json(&eval.join("sweep.json"));
    assert_eq!(sweep["results"].as_array().unwrap().len(), 4);

    // The plots are PNGs: value curves of every dataset and the bar chart.
    let plots = json(&eval.join("eval.json"))["plots"].clone();
    let plots: Vec<&str> = plots
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.as_str().unwrap())
        .collect();
    assert_eq!(plots.len(), 6 * 3 + 1);
    for p in &plots {
        let bytes = std::fs::read(eval.join(p)).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{p}");
    }

    // A second run reuses every step and gives the same numbers.
    let voc_before = std::fs::read(eval.join("voc.json")).unwrap();
    let second = ok(vita(&args));
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(err.contains("already holds this world"), "{err}");
    assert!(err.contains("0 added now"), "{err}");
    assert!(
        err.contains("all 2 epochs are done") && err.contains("all 20 epochs are done"),
        "{err}"
    );
    assert_eq!(std::fs::read(eval.join("voc.json")).unwrap(), voc_before);
    assert_eq!(String::from_utf8_lossy(&second.stdout), table);

    // Other settings: the demo starts over instead of reusing results made with others.
    let mut other = args.to_vec();
    let at = other.iter().position(|a| *a == "--epochs").unwrap();
    other[at + 1] = "1";
    let third = ok(vita(&other));
    let err = String::from_utf8_lossy(&third.stderr);
    assert!(err.contains("starting over"), "{err}");
    assert_eq!(
        json(&out.join("checkpoints/vita/config.json"))["epochs_done"],
        1
    );
    assert_eq!(json(&out.join("demo.json"))["epochs"], 1);
}

/// `vita eval --store STORE --out OUT --bootstrap-reps REPS EXTRA...`.
fn eval_in(store: &Path, out: &Path, reps: &str, extra: &[&str]) -> Output {
    let mut a = vec![
        "eval",
        "--store",
        s(store),
        "--out",
        s(out),
        "--bootstrap-reps",
        reps,
    ];
    a.extend_from_slice(extra);
    vita(&a)
}

/// A small store of the synthetic world, encoded with the tiny encoder.
pub(crate) fn small_store(dir: &Path, encoder: &Path) -> std::path::PathBuf {
    let world = dir.join("world");
    ok(vita(&[
        "synth",
        "--out",
        s(&world),
        "--train",
        "8",
        "--eval",
        "3",
        "--seed",
        "2",
    ]));
    let store = dir.join("store");
    ok(vita(&[
        "encode",
        "--encoder",
        s(encoder),
        "--bridge",
        s(&world),
        "--out",
        s(&store),
    ]));
    store
}

/// The small store that several tests read, made once per test process in
/// `<target>/tmp/e2e-shared/<pid>` (`world/`, `store/`), with the checkpoints they score.
pub(crate) struct Shared {
    /// The folder.
    pub dir: std::path::PathBuf,
    /// `dir/store`.
    pub store: std::path::PathBuf,
    /// The tiny encoder.
    pub encoder: std::path::PathBuf,
}

pub(crate) fn shared() -> &'static Shared {
    static SHARED: std::sync::OnceLock<Shared> = std::sync::OnceLock::new();
    SHARED.get_or_init(|| {
        let encoder = common::encoder_dir("tiny");
        // Each test process has its own; what processes that have ended left goes.
        let root = common::target_tmp().join("e2e-shared");
        for entry in std::fs::read_dir(&root).into_iter().flatten().flatten() {
            let pid = entry.file_name().to_string_lossy().into_owned();
            if !Path::new("/proc").join(&pid).exists() {
                let _ = std::fs::remove_dir_all(entry.path());
            }
        }
        let dir = root.join(std::process::id().to_string());
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let store = small_store(&dir, &encoder);
        Shared {
            dir,
            store,
            encoder,
        }
    })
}

/// A checkpoint of `method` trained on the shared store for one epoch (seed 4), once.
pub(crate) fn shared_checkpoint(method: &str) -> std::path::PathBuf {
    static TRAINING: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _one_at_a_time = TRAINING.lock().unwrap_or_else(|e| e.into_inner());
    let sh = shared();
    let out = sh.dir.join(method);
    if !out.join("config.json").is_file() {
        ok(vita(&[
            "train",
            "--method",
            method,
            "--store",
            s(&sh.store),
            "--dataset",
            "synth_train",
            "--out",
            s(&out),
            "--epochs",
            "1",
            "--seed",
            "4",
        ]));
    }
    out
}

#[test]
fn every_method_scores_through_vita_score_and_bad_input_is_named() {
    let (encoder, store) = (shared().encoder.clone(), shared().store.clone());
    let dir = tempfile::tempdir().unwrap();
    let ckpt = |m: &str| shared_checkpoint(m);
    for m in ["clip-ft", "clip-gru"] {
        assert_eq!(json(&ckpt(m).join("config.json"))["method"], m);
    }
    let opened = Store::open(&store).unwrap();
    let entry = opened
        .entries()
        .iter()
        .find(|e| e.dataset == "synth_test_id")
        .unwrap();
    let feats = opened.features(entry).unwrap();
    let score = |extra: &[&str]| {
        let mut a = vec![
            "score",
            "--store",
            s(&store),
            "--id",
            &entry.id,
            "--format",
            "json",
        ];
        a.extend_from_slice(extra);
        let out = ok(vita(&a));
        let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        r["values"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect::<Vec<f64>>()
    };
    // The training-free baselines give the library's values (to JSON's printing precision).
    let cl = score(&["--method", "vlm-cl"]);
    let want = vita::crates::baselines::vlm_cl(&feats.image_embeds, &feats.text_embeds);
    assert_eq!(cl.len(), want.len());
    assert!(
        cl.iter().zip(&want).all(|(a, b)| (a - b).abs() < 1e-12),
        "{cl:?} vs {want:?}"
    );
    let rm = score(&["--method", "vlm-rm", "--encoder", s(&encoder)]);
    assert_eq!(rm.len(), entry.frames);
    for m in ["clip-ft", "clip-gru"] {
        let v = score(&["--checkpoint", s(&ckpt(m))]);
        assert_eq!(v.len(), entry.frames);
        assert!(v.iter().all(|x| *x > 0.0 && *x < 1.0), "{m}: {v:?}");
    }
    let base = ["score", "--store", s(&store), "--id", &entry.id];
    let with = |extra: &[&str]| {
        let mut a = base.to_vec();
        a.extend_from_slice(extra);
        vita(&a)
    };
    fails(with(&["--method", "vlm-rm"]), "--encoder");
    fails(
        with(&["--checkpoint", s(&ckpt("clip-ft")), "--mode", "reset"]),
        "only to VITA checkpoints",
    );
    fails(
        with(&["--checkpoint", s(&ckpt("clip-gru")), "--inner-lr", "0.5"]),
        "only to VITA checkpoints",
    );

    // vita eval's own errors.
    let out = dir.path().join("eval");
    let eval = |extra: &[&str]| eval_in(&store, &out, "50", extra);
    fails(eval(&["--method", "nowhere/ckpt"]), "nowhere/ckpt");
    fails(eval(&["--method", "vlm-rm"]), "--encoder");
    fails(
        eval(&["--method", "vlm-cl", "--dataset", "moon"]),
        "--dataset moon",
    );
    fails(
        eval(&[
            "--method",
            "vlm-cl",
            "--expert-dataset",
            "scripted_synth_pnp",
        ]),
        "--expert-dataset scripted_synth_pnp",
    );
    fails(
        eval(&["--method", "vlm-cl", "--bootstrap-reps", "0"]),
        "--bootstrap-reps",
    );
    let other = dir.path().join("other-encoder");
    std::fs::create_dir_all(&other).unwrap();
    for f in std::fs::read_dir(&encoder).unwrap() {
        let f = f.unwrap().path();
        std::fs::copy(&f, other.join(f.file_name().unwrap())).unwrap();
    }
    let mut cfg = json(&other.join("encoder.json"));
    cfg["weights"]["seed"] = serde_json::json!(99);
    std::fs::write(other.join("encoder.json"), cfg.to_string()).unwrap();
    fails(
        eval(&["--method", "vlm-rm", "--encoder", s(&other)]),
        "not the encoder the stores were made with",
    );
    // A checkpoint refuses features of another encoder than its training stores'.
    let frames = shared()
        .dir
        .join("world/synth_test_id/raw/traj_group0/traj0/images0");
    let score_other = |enc: &Path| {
        vita(&[
            "score",
            "--checkpoint",
            s(&ckpt("clip-gru")),
            "--frames",
            s(&frames),
            "--task",
            "put it in the bowl",
            "--encoder",
            s(enc),
        ])
    };
    fails(
        score_other(&other),
        "trained on features of another encoder",
    );
    ok(score_other(&encoder));

    // Labels, a dataset subset in the order given, and bit-identical reruns.
    let run = |o: &Path| {
        ok(vita(&[
            "eval",
            "--store",
            s(&store),
            "--out",
            s(o),
            "--bootstrap-reps",
            "100",
            "--method",
            &format!("gru={}", s(&ckpt("clip-gru"))),
            "--method",
            "vlm-cl",
            "--dataset",
            "synth_env_shift",
            "--dataset",
            "synth_test_id",
            "--plot-trajectories",
            "1",
        ]))
    };
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let printed = String::from_utf8_lossy(&run(&a).stdout).to_string();
    run(&b);
    let lines: Vec<&str> = printed.lines().collect();
    assert!(
        lines[0].contains("gru") && lines[0].contains("vlm-cl"),
        "{printed}"
    );
    assert!(lines[1].starts_with("synth_env_shift") && lines[2].starts_with("synth_test_id"));
    for f in ["voc.json", "voc.csv", "voc.md", "eval.json"] {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f}"
        );
    }
    assert!(
        !a.join("binvoc.json").exists(),
        "no scripted dataset selected"
    );
    assert!(
        !a.join("ablation.json").exists(),
        "no VITA checkpoint given"
    );
}

#[test]
fn eval_and_score_options_and_their_errors() {
    let (encoder, store) = (shared().encoder.clone(), shared().store.clone());
    let dir = tempfile::tempdir().unwrap();
    let vita_ckpt = shared_checkpoint("vita");
    let opened = Store::open(&store).unwrap();
    let entry = opened
        .entries()
        .iter()
        .find(|e| e.dataset == "synth_test_id")
        .unwrap();
    let feats = opened.features(entry).unwrap();
    let base = [
        "score",
        "--store",
        s(&store),
        "--id",
        &entry.id,
        "--format",
        "json",
    ];
    let with = |extra: &[&str]| {
        let mut a = base.to_vec();
        a.extend_from_slice(extra);
        vita(&a)
    };
    let values = |out: Output| -> Vec<f64> {
        let r: serde_json::Value = serde_json::from_slice(&ok(out).stdout).unwrap();
        r["values"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect()
    };

    // VLM-RM's prompt and α reach the formula; α = 0 is 1 − ½‖x − g‖².
    let enc = s(&encoder);
    let rm = values(with(&["--method", "vlm-rm", "--encoder", enc]));
    let alpha0 = values(with(&[
        "--method",
        "vlm-rm",
        "--encoder",
        enc,
        "--vlm-rm-alpha",
        "0",
    ]));
    let plain: Vec<f64> = feats
        .image_embeds
        .chunks(feats.dim)
        .map(|row| {
            let d2: f64 = row
                .iter()
                .zip(&feats.text_embeds)
                .map(|(a, b)| (f64::from(*a) - f64::from(*b)).powi(2))
                .sum();
            1.0 - 0.5 * d2
        })
        .collect();
    assert!(alpha0.iter().zip(&plain).all(|(a, b)| (a - b).abs() < 1e-9));
    let kitchen = values(with(&[
        "--method",
        "vlm-rm",
        "--encoder",
        enc,
        "--vlm-rm-prompt",
        "a kitchen",
    ]));
    assert_ne!(kitchen, rm);
    fails(
        with(&[
            "--method",
            "vlm-rm",
            "--encoder",
            enc,
            "--vlm-rm-alpha",
            "2",
        ]),
        "--vlm-rm-alpha",
    );

    // Diverging inner settings and zero steps are named; so is what differs on --resume.
    let ck = s(&vita_ckpt);
    fails(
        with(&[
            "--checkpoint",
            ck,
            "--inner-lr",
            "50",
            "--inner-steps",
            "10",
        ]),
        "diverged",
    );
    fails(
        with(&["--checkpoint", ck, "--inner-steps", "0"]),
        "inner_steps",
    );
    fails(
        vita(&[
            "train",
            "--store",
            s(&store),
            "--dataset",
            "synth_train",
            "--out",
            ck,
            "--epochs",
            "1",
            "--seed",
            "8",
            "--resume",
        ]),
        "train.seed",
    );
    // The same run resumed from another working folder (relative store path) is done.
    let rel = ok(Command::new(common::vita_exe())
        .current_dir(&shared().dir)
        .args([
            "train",
            "--store",
            "store",
            "--dataset",
            "synth_train",
            "--out",
            "vita",
        ])
        .args(["--epochs", "1", "--seed", "4", "--resume"])
        .output()
        .unwrap());
    assert!(String::from_utf8_lossy(&rel.stderr).contains("all 1 epochs are done"));
    // A validation store of another width, or without expert trajectories, is named.
    let scripted_only = dir.path().join("scripted-store");
    ok(vita(&[
        "encode",
        "--encoder",
        s(&encoder),
        "--bridge",
        s(&shared().dir.join("world/scripted_synth_pnp")),
        "--out",
        s(&scripted_only),
        "--scripted",
    ]));
    let train_val = |val: &Path| {
        vita(&[
            "train",
            "--store",
            s(&store),
            "--dataset",
            "synth_train",
            "--out",
            s(&dir.path().join("v2")),
            "--epochs",
            "1",
            "--val-store",
            s(val),
        ])
    };
    fails(train_val(&scripted_only), "no expert trajectories");
    // A folder with demo-named subfolders but no demo.json is not the demo's to delete.
    let foreign = dir.path().join("foreign");
    std::fs::create_dir_all(foreign.join("eval")).unwrap();
    std::fs::write(foreign.join("eval/mine.txt"), "keep").unwrap();
    fails(
        vita(&[
            "demo",
            "--encoder",
            s(&encoder),
            "--out",
            s(&foreign),
            "--train",
            "2",
            "--eval",
            "1",
        ]),
        "no demo.json",
    );
    assert!(foreign.join("eval/mine.txt").is_file());

    let out = dir.path().join("eval");
    let eval = |extra: &[&str]| eval_in(&store, &out, "20", extra);
    fails(
        eval(&["--method", "vlm-cl", "--expert", "moon"]),
        "--expert moon",
    );
    fails(
        eval(&["--method", ck, "--sweep", "--sweep-lr=-1"]),
        "--sweep-lr -1",
    );
    fails(eval(&["--method", "vlm-cl", "--store", "a="]), "a=");
    fails(
        eval(&[
            "--method",
            "vlm-cl",
            "--expert",
            "synth_train",
            "--scripted",
            "synth_train",
        ]),
        "choose one",
    );
    // Without --sweep the sweep grid is not looked at.
    ok(eval(&[
        "--method",
        "vlm-cl",
        "--sweep-steps",
        "0",
        "--plot-trajectories",
        "0",
    ]));
    // A label with '|' keeps the markdown table's columns.
    ok(eval(&[
        "--method",
        "a|b=vlm-cl",
        "--plot-trajectories",
        "0",
        "--dataset",
        "synth_test_id",
    ]));
    let md = std::fs::read_to_string(out.join("voc.md")).unwrap();
    assert!(md.contains("| dataset | a\\|b |"), "{md}");

    // NAME=DIR makes one dataset of a whole store; mixed expert/scripted counts as expert.
    let whole = dir.path().join("whole");
    let named = format!("everything={}", s(&store));
    let printed = ok(vita(&[
        "eval",
        "--store",
        &named,
        "--method",
        "vlm-cl",
        "--method",
        "Ours (v1)=vlm-cl",
        "--out",
        s(&whole),
        "--bootstrap-reps",
        "20",
        "--plot-trajectories",
        "0",
    ]));
    let printed = String::from_utf8_lossy(&printed.stdout).to_string();
    assert!(
        printed.lines().next().unwrap().contains("Ours (v1)"),
        "{printed}"
    );
    assert!(
        printed.lines().nth(1).unwrap().starts_with("everything"),
        "{printed}"
    );
    let voc = json(&whole.join("voc.json"));
    assert_eq!(voc["results"][0]["voc"]["trajectories"], 8 + 6 * 3);
    assert_eq!(
        voc["datasets"][0]["expert"], true,
        "scripted only when all are"
    );

    // --expert makes a scripted dataset a row of the VOC table and the ablation.
    let forced = dir.path().join("forced");
    ok(vita(&[
        "eval",
        "--store",
        s(&store),
        "--method",
        ck,
        "--out",
        s(&forced),
        "--bootstrap-reps",
        "20",
        "--plot-trajectories",
        "0",
        "--dataset",
        "scripted_synth_pnp",
        "--expert",
        "scripted_synth_pnp",
    ]));
    assert_eq!(
        json(&forced.join("ablation.json"))["results"]
            .as_array()
            .unwrap()
            .len(),
        5
    );
    assert_eq!(
        json(&forced.join("voc.json"))["results"][0]["dataset"],
        "scripted_synth_pnp"
    );
}
