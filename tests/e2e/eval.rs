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

/// The result of `dataset` × `method` in a `voc.json`'s `results` (panics naming both if absent).
fn voc_result<'a>(
    results: &'a [serde_json::Value],
    dataset: &str,
    method: &str,
) -> &'a serde_json::Value {
    results
        .iter()
        .find(|r| r["dataset"] == dataset && r["method"] == method)
        .unwrap_or_else(|| panic!("{dataset} x {method}"))
}

/// The mean VOC of `dataset` × `method` in a `voc.json`'s `results`.
fn voc_of(results: &[serde_json::Value], dataset: &str, method: &str) -> f64 {
    voc_result(results, dataset, method)["voc"]["voc"]
        .as_f64()
        .unwrap()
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

const EXPERT: [&str; 6] = [
    "synth_test_id",
    "synth_env_shift",
    "synth_new_tasks",
    "synth_embodiment",
    "synth_both_shifts",
    "synth_revisit",
];
const METHODS: [&str; 7] = [
    "vita",
    "vita-mixed",
    "clip-ft",
    "clip-gru",
    "vlm-cl",
    "vlm-rm",
    "clock",
];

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
        "--order-augment",
        "mixed",
    ];
    let first = ok(vita(&args));
    let table = String::from_utf8_lossy(&first.stdout).to_string();
    assert!(
        table.contains("VOC forward / reversed / shuffled") && table.contains(" / "),
        "no probes printed:\n{table}"
    );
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
        "## TTT variants at each checkpoint's own",
        "## TTT variants, each at its best",
        "## Test-time inner lr",
        "## What ran",
        "`vita demo --full` adds it",
    ] {
        assert!(report.contains(heading), "{heading}");
    }

    // Checkpoints of the three learned methods and of VITA with order augmentation, with
    // their method.
    for m in ["vita", "vita-mixed", "clip-ft", "clip-gru"] {
        let cfg = json(&out.join("checkpoints").join(m).join("config.json"));
        assert_eq!(cfg["method"], m.strip_suffix("-mixed").unwrap_or(m));
        if m.starts_with("vita") {
            let want = if m == "vita" { "none" } else { "mixed" };
            assert_eq!(cfg["train"]["order_augment"], want, "{m}");
        }
        assert_eq!(cfg["vita_version"], env!("CARGO_PKG_VERSION"));
        assert_eq!(cfg["epochs_done"], 2, "{m}");
        // Trained on the train split only (the store also holds val and test).
        assert_eq!(cfg["data"][0]["split"], "train", "{m}");
        assert_eq!(cfg["data"][0]["trajectories"], 12, "{m}");
    }
    // CLIP-FT: supervised regression on frame batches, 10x VITA's steps.
    let steps = |m: &str| {
        let log = std::fs::read_to_string(out.join("checkpoints").join(m).join("train_log.jsonl"))
            .unwrap();
        log.lines().filter(|l| l.contains("\"step\"")).count()
    };
    assert_eq!(
        steps("vita"),
        2,
        "12 trajectories / 32 per batch x 2 epochs"
    );
    assert_eq!(steps("clip-ft"), 20);
    // Validation on the val split after each epoch, forward and reversed; CLIP-FT scores
    // frames alone, so reversing time exactly negates its VOC.
    for m in ["vita", "clip-ft", "clip-gru"] {
        let log = std::fs::read_to_string(out.join("checkpoints").join(m).join("train_log.jsonl"))
            .unwrap();
        let epochs: Vec<serde_json::Value> = log
            .lines()
            .filter(|l| l.contains("epoch_done"))
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(epochs.len(), 2, "{m}");
        for e in &epochs {
            let (f, r) = (
                e["val_voc"].as_f64().unwrap(),
                e["val_voc_reversed"].as_f64().unwrap(),
            );
            if m == "clip-ft" {
                assert!((f + r).abs() < 1e-12, "{m}: {f} vs {r}");
            }
        }
    }
    assert!(String::from_utf8_lossy(&first.stderr).contains("the same videos reversed"));
    let ft = json(&out.join("checkpoints/clip-ft/config.json"));
    assert_eq!(ft["batching"]["kind"], "frames");
    assert_eq!(ft["batching"]["step_factor"], 10);
    // The TTT-EX window recorded is the training window.
    let vita_cfg = json(&out.join("checkpoints/vita/config.json"));
    assert_eq!(
        vita_cfg["inner"]["window"],
        vita_cfg["train"]["sampler"]["window_len"]
    );

    // Every table in three formats; the VOC table holds every dataset × method.
    let eval = out.join("eval");
    for stem in ["voc", "binvoc", "ablation", "ablation_tuned", "sweep"] {
        assert!(eval.join(format!("{stem}.md")).is_file(), "{stem}.md");
        let doc = json(&eval.join(format!("{stem}.json")));
        assert_eq!(doc["vita_version"], env!("CARGO_PKG_VERSION"));
        assert_eq!(doc["seed"], 0);
        assert_eq!(doc["methods"].as_array().unwrap().len(), METHODS.len());
    }
    let voc = json(&eval.join("voc.json"));
    let results = voc["results"].as_array().unwrap();
    assert_eq!(results.len(), EXPERT.len() * METHODS.len());
    for d in EXPERT {
        for m in METHODS {
            let r = voc_result(results, d, m);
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

    check_demo_tables(&eval, results, &encoder);

    // The plots are PNGs: value curves of every dataset and the bar chart.
    let plots = json(&eval.join("eval.json"))["plots"].clone();
    let plots: Vec<&str> = plots
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.as_str().unwrap())
        .collect();
    // Three trajectories of every test dataset (the expert ones and the scripted), the bars.
    assert_eq!(plots.len(), (EXPERT.len() + 1) * 3 + 1);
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
    assert!(err.contains("all 2 epochs are done"), "{err}");
    assert_eq!(std::fs::read(eval.join("voc.json")).unwrap(), voc_before);
    assert_eq!(String::from_utf8_lossy(&second.stdout), table);

    order_study(&out, &encoder);
    seed_study(&out, &encoder);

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
    splits_are_kept_apart(&out, &encoder);
    the_sampler_experiment(&out);
}

#[test]
fn the_demo_encodes_its_store_in_the_precision_asked() {
    let dir = tempfile::tempdir().unwrap();
    let demo = |encoder: &Path, out: &Path, precision: &str| {
        vita(&[
            "demo",
            "--encoder",
            s(encoder),
            "--out",
            s(out),
            "--train",
            "6",
            "--eval",
            "2",
            "--epochs",
            "1",
            "--bootstrap-reps",
            "50",
            "--sweep-lr",
            "0.1",
            "--sweep-steps",
            "1",
            "--precision",
            precision,
        ])
    };
    let out = dir.path().join("int8");
    ok(demo(&common::encoder_dir("tiny-precisions"), &out, "int8"));
    assert_eq!(json(&out.join("demo.json"))["precision"], "int8");
    assert_eq!(
        json(&out.join("store/store.json"))["compute"]["precision"],
        "int8"
    );
    let cfg = json(&out.join("checkpoints/vita/config.json"));
    assert_eq!(cfg["data"][0]["precision"], "int8");
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains("image tower in int8"), "{report}");
    // The evaluation records the stores' precision (an fp32 store's record has none).
    let eval = json(&out.join("eval/eval.json"));
    assert_eq!(eval["stores"][0]["precision"], "int8", "{eval}");
    assert!(out.join("eval/plots/voc.png").is_file());
    // A folder without the tower asked for says how to export it, before the world is made.
    let out = dir.path().join("bf16");
    common::fails(
        demo(&common::encoder_dir("tiny"), &out, "bf16"),
        "no bf16 image tower",
    );
    assert!(!out.join("world").exists());
}

/// Runs `scripts/<name>.sh DEMO OUT ENCODER` (OUT: `<name>` with a dash beside DEMO) with
/// the test's `vita`; the output folder and what it printed, once it succeeded.
fn study(name: &str, demo: &Path, encoder: &Path) -> (std::path::PathBuf, std::process::Output) {
    let out = demo.parent().unwrap().join(name.replace('_', "-"));
    let run = Command::new("bash")
        .arg(common::root().join(format!("scripts/{name}.sh")))
        .args([demo, &out, encoder])
        .env("VITA_BIN", common::vita_exe())
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{name}: {}",
        String::from_utf8_lossy(&run.stderr)
    );
    (out, run)
}

/// `scripts/order_study.sh` on the demo's folder: VITA with each order augmentation at the
/// demo's settings and at the paper's budget, every checkpoint through the probes.
fn order_study(demo: &Path, encoder: &Path) {
    let (out, run) = study("order_study", demo, encoder);
    for (name, augment, lr, epochs) in [
        ("demo-mixed", "mixed", 3e-3, 2),
        ("demo-reverse", "reverse", 3e-3, 2),
        ("demo-shuffle", "shuffle", 3e-3, 2),
        ("paper-none", "none", 1e-4, 5),
        ("paper-mixed", "mixed", 1e-4, 5),
    ] {
        let cfg = json(&out.join(name).join("config.json"));
        assert_eq!(cfg["train"]["order_augment"], augment, "{name}");
        assert_eq!(cfg["train"]["lr"].as_f64().unwrap(), lr, "{name}");
        assert_eq!(cfg["epochs_done"], epochs, "{name}");
    }
    // The demo's vita-mixed and the study's demo-mixed are the same run.
    assert_eq!(
        std::fs::read(out.join("demo-mixed/model.safetensors")).unwrap(),
        std::fs::read(demo.join("checkpoints/vita-mixed/model.safetensors")).unwrap()
    );
    let probes = json(&out.join("eval/probes_order.json"));
    let rows = probes["results"].as_array().unwrap();
    assert_eq!(rows.len(), 7 * EXPERT.len());
    let printed = String::from_utf8_lossy(&run.stdout);
    assert!(printed.contains("| synth_revisit |"), "{printed}");
}

/// `scripts/seed_study.sh` on the demo's folder: VITA and CLIP-FT at the demo's settings and
/// VITA at the paper's budget with training seeds 0, 1 and 2, every checkpoint through the
/// probes and the TTT ablation.
fn seed_study(demo: &Path, encoder: &Path) {
    let (out, _) = study("seed_study", demo, encoder);
    for seed in 0..3u64 {
        let cfg = json(&out.join(format!("paper-s{seed}/config.json")));
        assert_eq!(cfg["train"]["lr"].as_f64().unwrap(), 1e-4);
        assert_eq!(cfg["train"]["seed"], seed);
        assert_eq!(cfg["epochs_done"], 5);
    }
    let weights = |dir: &Path| std::fs::read(dir.join("model.safetensors")).unwrap();
    for name in ["vita", "clip-ft"] {
        let s0 = weights(&demo.join("checkpoints").join(name));
        for seed in 1..3u64 {
            let dir = out.join(format!("{name}-s{seed}"));
            let cfg = json(&dir.join("config.json"));
            assert_eq!(cfg["train"]["seed"], seed, "{name}");
            assert_eq!(cfg["train"]["lr"].as_f64().unwrap(), 3e-3, "{name}");
            assert_eq!(cfg["epochs_done"], 2, "{name}");
            assert_ne!(weights(&dir), s0, "{name} seed {seed} is seed 0's run");
        }
    }
    let probes = json(&out.join("eval/probes_order.json"));
    let rows = probes["results"].as_array().unwrap();
    assert_eq!(rows.len(), 10 * EXPERT.len(), "9 checkpoints and the clock");
    let ablation = std::fs::read_to_string(out.join("eval/ablation.md")).unwrap();
    for label in [
        "vita-s0", "vita-s1", "vita-s2", "paper-s0", "paper-s1", "paper-s2",
    ] {
        assert!(ablation.contains(label), "{label} not in\n{ablation}");
    }
}

/// On the demo's store (train, val and test splits): runs that would mix splits are refused,
/// validation data never doubles as training or test data, and a store cut at
/// `--max-frames` cannot train.
fn splits_are_kept_apart(demo: &Path, encoder: &Path) {
    let store = demo.join("store");
    let dir = tempfile::tempdir().unwrap();
    let train = |extra: &[&str]| {
        let mut a = vec!["train", "--store", s(&store), "--epochs", "1"];
        a.extend_from_slice(extra);
        vita(&a)
    };
    let out = dir.path().join("v");
    let err = fails(
        train(&["--out", s(&out)]),
        "--split: the trajectories to train on mix splits",
    );
    assert!(
        err.contains("test: 24") && err.contains("train: 12") && err.contains("val: 4"),
        "{err}"
    );
    fails(
        train(&["--out", s(&out), "--split", "train", "--val-split", "train"]),
        "--val-split train: selects 12 of the training trajectories too",
    );
    fails(
        train(&["--out", s(&out), "--split", "moon"]),
        "--split moon",
    );
    fails(
        train(&["--out", s(&out), "--split", "train", "--val-split", "moon"]),
        "--val-split",
    );
    let ckpt = demo.join("checkpoints/vita");
    let eval_out = dir.path().join("e");
    let eval = |extra: &[&str]| {
        let mut a = vec![
            "eval",
            "--store",
            s(&store),
            "--method",
            s(&ckpt),
            "--bootstrap-reps",
            "20",
            "--plot-trajectories",
            "0",
            "--out",
            s(&eval_out),
        ];
        a.extend_from_slice(extra);
        vita(&a)
    };
    fails(
        eval(&[]),
        "--split: the trajectories to evaluate mix splits",
    );
    fails(
        eval(&[
            "--split",
            "test",
            "--dataset",
            "synth_test_id",
            "--val-dataset",
            "synth_test_id",
        ]),
        "is also a --dataset",
    );
    fails(
        eval(&["--split", "test", "--val-split", "moon"]),
        "--val-split moon",
    );
    // The validation data stay out of the tables; without any there is no tuned table.
    ok(eval(&[
        "--split",
        "test",
        "--val-split",
        "val",
        "--no-ablation",
        "--sweep",
        "--sweep-lr",
        "0.1",
        "--sweep-steps",
        "1",
    ]));
    let voc = json(&dir.path().join("e/voc.json"));
    let names: Vec<&str> = voc["datasets"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["name"].as_str().unwrap())
        .collect();
    assert!(
        !names.contains(&"synth_val") && !names.contains(&"synth_train"),
        "{names:?}"
    );
    assert_eq!(
        voc["data"]["validation"]["datasets"][0]["name"],
        "synth_val"
    );
    assert!(!dir.path().join("e/ablation_tuned.json").exists());
    let out = ok(eval(&[
        "--split",
        "test",
        "--sweep",
        "--sweep-lr",
        "0.1",
        "--sweep-steps",
        "1",
    ]));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no validation data"));
    assert!(!dir.path().join("e/ablation_tuned.json").exists());
    let sweep = json(&dir.path().join("e/sweep.json"));
    assert_eq!(sweep["table_data"], "test");
    let md = std::fs::read_to_string(dir.path().join("e/sweep.md")).unwrap();
    assert!(md.contains("no tuning result"), "{md}");

    // --max-frames: the store says so, and training on it is refused.
    let cut = dir.path().join("cut");
    let enc = ok(vita(&[
        "encode",
        "--encoder",
        s(encoder),
        "--manifest",
        s(&demo.join("world/manifest.jsonl")),
        "--max-frames",
        "12",
        "--out",
        s(&cut),
    ]));
    assert!(String::from_utf8_lossy(&enc.stderr).contains("vita train` refuses"));
    let err = fails(
        vita(&[
            "train",
            "--store",
            s(&cut),
            "--split",
            "train",
            "--out",
            s(&dir.path().join("c")),
        ]),
        "--max-frames 12",
    );
    assert!(err.contains("12 of the trajectories"), "{err}");
}

/// `vita experiment samplers` on the demo's store: five checkpoints with the paper's
/// samplers, and a Disc@VOC table that is BinVOC of their VOC table.
fn the_sampler_experiment(demo: &Path) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("samplers");
    let store = demo.join("store");
    let experiment = || {
        ok(vita(&[
            "experiment",
            "samplers",
            "--store",
            s(&store),
            "--split",
            "train",
            "--test-split",
            "test",
            "--expert-dataset",
            "synth_test_id",
            "--epochs",
            "1",
            "--bootstrap-reps",
            "20",
            "--out",
            s(&out),
        ]))
    };
    let run = experiment();
    let table = String::from_utf8_lossy(&run.stdout).to_string();
    assert!(
        table.contains("Avg. Disc@VOC") && table.contains("scripted_synth_pnp"),
        "{table}"
    );
    let want = [
        ("ft-8", "full", 8, 8),
        ("rand-8-8", "random", 8, 8),
        ("diss-8-4", "dissimilarity", 8, 4),
        ("diss-4-8", "dissimilarity", 4, 8),
        ("diss-8-8", "dissimilarity", 8, 8),
    ];
    for (name, kind, w, k) in want {
        let cfg = json(&out.join("checkpoints").join(name).join("config.json"));
        let sampler = &cfg["train"]["sampler"];
        assert_eq!(sampler["kind"], kind, "{name}");
        assert_eq!(sampler["window_len"], w, "{name}");
        assert_eq!(sampler["windows_per_trajectory"], k, "{name}");
        assert_eq!(cfg["inner"]["window"], w, "{name}: TTT-EX over its w_tr");
        assert_eq!(cfg["data"][0]["split"], "train");
    }
    // Disc@VOC from the expert cell of the VOC table and the scripted VOC behind BinVOC.
    let voc = json(&out.join("eval/voc.json"));
    let bin = json(&out.join("eval/binvoc.json"));
    let disc = json(&out.join("eval/disc_voc.json"));
    let expert = |m: &str| voc_of(voc["results"].as_array().unwrap(), "synth_test_id", m);
    let per = disc["results"]["per_dataset"].as_array().unwrap();
    assert_eq!(per.len(), 5);
    for r in per {
        let m = r["sampler"].as_str().unwrap();
        let b = bin["results"]["per_dataset"]
            .as_array()
            .unwrap()
            .iter()
            .find(|b| b["method"] == m)
            .unwrap();
        let sc = b["voc_scripted"]["voc"].as_f64().unwrap();
        let want = if expert(m) > sc { 1.0 } else { 0.0 };
        assert_eq!(r["disc_voc"].as_f64().unwrap(), want, "{m}");
        assert_eq!(
            disc["results"]["avg_disc_voc"][m].as_f64().unwrap(),
            want,
            "{m}"
        );
    }
    // A rerun resumes every run (nothing left to train) and gives the same table.
    let again = experiment();
    assert_eq!(String::from_utf8_lossy(&again.stdout), table);
    let err = String::from_utf8_lossy(&again.stderr);
    assert_eq!(err.matches("all 1 epochs are done").count(), 5, "{err}");

    // A checkpoint trained with w_tr = 4 scores TTT-EX over 4 frames unless told otherwise.
    let opened = Store::open(&store).unwrap();
    let id = &opened
        .entries()
        .iter()
        .find(|e| e.dataset == "synth_test_id")
        .unwrap()
        .id;
    let ckpt = out.join("checkpoints/diss-4-8");
    let window = |extra: &[&str]| {
        let mut a = vec![
            "score",
            "--store",
            s(&store),
            "--id",
            id,
            "--checkpoint",
            s(&ckpt),
        ];
        a.extend_from_slice(&["--mode", "window", "--format", "csv"]);
        a.extend_from_slice(extra);
        String::from_utf8_lossy(&ok(vita(&a)).stdout).to_string()
    };
    assert_eq!(window(&[]), window(&["--window", "4"]));
    assert_ne!(window(&[]), window(&["--window", "8"]));
    let text = ok(vita(&[
        "score",
        "--store",
        s(&store),
        "--id",
        id,
        "--checkpoint",
        s(&ckpt),
        "--mode",
        "window",
    ]));
    let text = String::from_utf8_lossy(&text.stdout).to_string();
    assert!(
        text.contains("window 4 frames: the checkpoint's training window"),
        "{text}"
    );

    // Data that cannot make the table is refused before any training.
    let other = dir.path().join("other");
    let refused = |extra: &[&str], what: &str| {
        let mut a = vec![
            "experiment",
            "samplers",
            "--store",
            s(&store),
            "--split",
            "train",
        ];
        a.extend_from_slice(&["--expert-dataset", "synth_test_id", "--out", s(&other)]);
        a.extend_from_slice(extra);
        fails(vita(&a), what);
        assert!(
            !other.join("checkpoints").exists(),
            "{what}: trained before refusing"
        );
    };
    refused(&[], "--test-split: the trajectories to evaluate mix splits");
    refused(
        &["--test-split", "train"],
        "holds no expert trajectories of it",
    );
}

/// The demo's BinVOC, ablation, tuned ablation and sweep against its VOC table: each must be
/// what its formula makes of the other tables' numbers.
fn check_demo_tables(eval: &Path, voc: &[serde_json::Value], encoder: &Path) {
    let cell = |d: &str, m: &str| voc_of(voc, d, m);
    // BinVOC: 1[VOC(synth_test_id) > VOC(scripted_synth_pnp)], the expert VOC from the VOC
    // table and the scripted one from a separate evaluation of that dataset alone.
    let scripted = eval.parent().unwrap().join("scripted-only");
    let mut args = vec![
        "eval",
        "--split",
        "test",
        "--dataset",
        "scripted_synth_pnp",
        "--no-ablation",
    ];
    let store = eval.parent().unwrap().join("store");
    let ckpts: Vec<String> = ["vita", "vita-mixed", "clip-ft", "clip-gru"]
        .iter()
        .map(|m| {
            format!(
                "{m}={}",
                eval.parent().unwrap().join("checkpoints").join(m).display()
            )
        })
        .collect();
    for c in &ckpts {
        args.extend(["--method", c.as_str()]);
    }
    args.extend([
        "--method",
        "vlm-cl",
        "--method",
        "vlm-rm",
        "--method",
        "clock",
        "--encoder",
        s(encoder),
    ]);
    args.extend([
        "--store",
        s(&store),
        "--bootstrap-reps",
        "20",
        "--plot-trajectories",
        "0",
    ]);
    args.extend(["--out", s(&scripted)]);
    ok(vita(&args));
    let alone = json(&scripted.join("voc.json"));
    let scripted_voc = |m: &str| {
        voc_of(
            alone["results"].as_array().unwrap(),
            "scripted_synth_pnp",
            m,
        )
    };
    let bin = json(&eval.join("binvoc.json"));
    let per = bin["results"]["per_dataset"].as_array().unwrap();
    assert_eq!(per.len(), METHODS.len());
    for m in METHODS {
        let row = per.iter().find(|r| r["method"] == m).unwrap();
        let (e, sc) = (cell("synth_test_id", m), scripted_voc(m));
        assert_eq!(row["voc_expert"]["voc"].as_f64().unwrap(), e, "{m}");
        assert_eq!(row["voc_scripted"]["voc"].as_f64().unwrap(), sc, "{m}");
        let want = if e > sc { 1.0 } else { 0.0 };
        assert_eq!(row["bin_voc"].as_f64().unwrap(), want, "{m}");
        assert_eq!(
            bin["results"]["avg_bin_voc"][m].as_f64().unwrap(),
            want,
            "{m}"
        );
    }
    // The ablation at the checkpoint's settings: vita mode is the VOC table's column; the
    // modes that update differ from the frozen head and from each other.
    let ablation = json(&eval.join("ablation.json"));
    let rows = ablation["results"].as_array().unwrap();
    assert_eq!(rows.len(), 2 * 5 * EXPERT.len(), "vita and vita-mixed");
    let rows: Vec<serde_json::Value> = rows
        .iter()
        .filter(|r| r["checkpoint"] == "vita")
        .cloned()
        .collect();
    let rows = &rows[..];
    let mode_voc = |rows: &[serde_json::Value], mode: &str, d: &str| {
        rows.iter()
            .find(|r| r["mode"] == mode && r["dataset"] == d)
            .unwrap()["voc"]["per_trajectory"]
            .clone()
    };
    for d in EXPERT {
        let vita_cell = rows
            .iter()
            .find(|r| r["mode"] == "vita" && r["dataset"] == d)
            .unwrap();
        assert_eq!(
            vita_cell["voc"]["voc"].as_f64().unwrap(),
            cell(d, "vita"),
            "{d}"
        );
        assert_eq!(vita_cell["inner"]["window"], 8);
        let modes: Vec<_> = ["vita", "reset", "window", "trajectory", "frozen"]
            .iter()
            .map(|m| mode_voc(rows, m, d))
            .collect();
        for i in 0..4 {
            assert_ne!(
                modes[i], modes[4],
                "{d}: mode {i} scores as the frozen head"
            );
        }
        assert_ne!(modes[0], modes[1], "{d}: vita and reset");
    }
    // Tuned on the validation split: every mode's setting is its grid's best, and the
    // sweep table is vita mode's grid on the same data.
    let tuned = json(&eval.join("ablation_tuned.json"));
    assert_eq!(tuned["data"]["validation"]["selection"]["split"], "val");
    assert_eq!(tuned["data"]["test"]["split"], "test");
    let modes = tuned["results"].as_array().unwrap();
    assert_eq!(modes.len(), 2 * 5, "vita and vita-mixed");
    let modes: Vec<serde_json::Value> = modes
        .iter()
        .filter(|m| m["checkpoint"] == "vita")
        .cloned()
        .collect();
    assert_eq!(modes.len(), 5);
    for m in &modes {
        let grid = m["validation_grid"].as_array().unwrap();
        if m["mode"] == "frozen" {
            assert!(grid.is_empty());
            continue;
        }
        assert_eq!(grid.len(), 4, "the demo's 2 x 2 grid");
        let best = grid
            .iter()
            .map(|p| p["val_voc"].as_f64().unwrap())
            .fold(f64::NEG_INFINITY, f64::max);
        assert_eq!(m["val_voc"].as_f64().unwrap(), best, "{}", m["mode"]);
        let chosen = grid
            .iter()
            .find(|p| p["inner_lr"] == m["inner"]["lr"] && p["inner_steps"] == m["inner"]["steps"])
            .unwrap();
        assert_eq!(chosen["val_voc"].as_f64().unwrap(), best);
        assert_eq!(m["per_dataset"].as_object().unwrap().len(), EXPERT.len());
        // The test cells were scored at the chosen setting: `vita score` there agrees.
        let per = m["per_dataset"]["synth_test_id"]["per_trajectory"]
            .as_object()
            .unwrap();
        let (lr, steps) = (
            m["inner"]["lr"].to_string(),
            m["inner"]["steps"].to_string(),
        );
        let ckpt = eval.parent().unwrap().join("checkpoints/vita");
        for (id, want) in per {
            let out = ok(vita(&[
                "score",
                "--store",
                s(&store),
                "--id",
                id,
                "--checkpoint",
                s(&ckpt),
                "--mode",
                m["mode"].as_str().unwrap(),
                "--inner-lr",
                &lr,
                "--inner-steps",
                &steps,
                "--format",
                "json",
            ]));
            let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
            let (got, want) = (got["voc"].as_f64().unwrap(), want.as_f64().unwrap());
            assert!(
                (got - want).abs() < 1e-12,
                "{} {id}: {got} vs {want}",
                m["mode"]
            );
        }
    }
    let sweep = json(&eval.join("sweep.json"));
    assert_eq!(sweep["table_data"], "validation");
    let points = sweep["results"].as_array().unwrap();
    assert_eq!(points.len(), 2 * 4, "vita and vita-mixed");
    let points: Vec<&serde_json::Value> = points
        .iter()
        .filter(|p| p["checkpoint"] == "vita")
        .collect();
    assert_eq!(points.len(), 4);
    let vita_grid = modes.iter().find(|m| m["mode"] == "vita").unwrap()["validation_grid"].clone();
    for (p, g) in points.iter().zip(vita_grid.as_array().unwrap()) {
        assert_eq!(p["mean_voc"], g["val_voc"]);
        assert_eq!(
            p["per_dataset"]
                .as_object()
                .unwrap()
                .keys()
                .collect::<Vec<_>>(),
            ["synth_val"]
        );
    }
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

    // TTT-EX's window defaults to the checkpoint's training window (8), and says so.
    let ck = s(&vita_ckpt);
    let window = |extra: &[&str]| {
        let mut a = vec!["--checkpoint", ck, "--mode", "window"];
        a.extend_from_slice(extra);
        values(with(&a))
    };
    assert_eq!(window(&[]), window(&["--window", "8"]));
    assert_ne!(window(&[]), window(&["--window", "2"]));
    let text = ok(vita(&[
        "score",
        "--store",
        s(&store),
        "--id",
        &entry.id,
        "--checkpoint",
        ck,
        "--mode",
        "window",
    ]));
    let text = String::from_utf8_lossy(&text.stdout).to_string();
    assert!(
        text.contains("window 8 frames: the checkpoint's training window"),
        "{text}"
    );
    fails(with(&["--method", "vlm-cl", "--window", "4"]), "--window 4");

    // Diverging inner settings and zero steps are named; so is what differs on --resume.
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
        "--inner-steps",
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
        "'-1' for '--sweep-lr",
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
    // The grid also tunes the TTT variants: a bad one is refused with or without --sweep.
    fails(
        eval(&[
            "--method",
            "vlm-cl",
            "--sweep-steps",
            "0",
            "--plot-trajectories",
            "0",
        ]),
        "'0' for '--sweep-steps",
    );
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
    assert_eq!(voc["results"][0]["voc"]["trajectories"], 8 + 8 * 3);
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

#[test]
fn probes_and_the_clock_against_hand_computed_values() {
    let Shared { store, encoder, .. } = shared();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("probes");
    ok(eval_in(
        store,
        &out,
        "20",
        &[
            "--method",
            "clock",
            "--method",
            "vlm-cl",
            "--probes",
            "--dataset",
            "synth_test_id",
            "--encoder",
            s(encoder),
            "--plot-trajectories",
            "0",
        ],
    ));
    let doc = json(&out.join("probes.json"));
    let rows = doc["results"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    let row = |m: &str| rows.iter().find(|r| r["method"] == m).unwrap().clone();
    // The trajectories of the dataset, "another task's instruction" by hand (the next one,
    // cyclically, whose task differs) and the opposite one, embedded here.
    let opened = Store::open(store).unwrap();
    let entries: Vec<_> = opened
        .entries()
        .iter()
        .filter(|e| e.dataset == "synth_test_id")
        .cloned()
        .collect();
    let feats: Vec<_> = entries
        .iter()
        .map(|e| opened.features(e).unwrap())
        .collect();
    let n = entries.len();
    let other = |i: usize| {
        (1..n)
            .map(|k| (i + k) % n)
            .find(|&j| entries[j].task != entries[i].task)
            .map(|j| feats[j].text_embeds.clone())
    };
    let model = vita::crates::encoder::Encoder::load(encoder, tch::Device::Cpu).unwrap();
    let opposites: Vec<Option<Vec<f32>>> = entries
        .iter()
        .map(|e| {
            let text = vita::opposite_instruction(&e.task)?;
            Some(model.encode_text(&text).unwrap())
        })
        .collect();
    assert!(
        opposites.iter().all(Option::is_some),
        "every put-in and take-out task has its opposite"
    );
    // The clock: VOC 1 whatever the frames or the instruction; its mean value is the mean of
    // t/T over the frames that have another task to swap in.
    let clock = row("clock");
    for probe in ["reversed", "shuffled"] {
        assert_eq!(
            clock["probes"][probe]["voc"].as_f64().unwrap(),
            1.0,
            "{probe}"
        );
    }
    for probe in ["other_task", "opposite_task"] {
        let swap = &clock["probes"][probe];
        assert_eq!(swap["voc"]["voc"].as_f64().unwrap(), 1.0, "{probe}");
        assert_eq!(swap["own_voc"].as_f64().unwrap(), 1.0, "{probe}");
    }
    let (mut sum, mut count) = (0.0, 0);
    for (i, f) in feats.iter().enumerate() {
        if other(i).is_some() {
            sum += (1..=f.frames)
                .map(|t| t as f64 / f.frames as f64)
                .sum::<f64>();
            count += f.frames;
        }
    }
    let v = clock["probes"]["other_task"]["own_value"].as_f64().unwrap();
    assert!((v - sum / count as f64).abs() < 1e-12, "{v}");
    // VLM-CL: reversing time negates each trajectory's VOC; a swapped instruction gives the
    // cosines with that text.
    let cl = row("vlm-cl");
    let forward = cl["forward"]["per_trajectory"].as_object().unwrap();
    let reversed = cl["probes"]["reversed"]["per_trajectory"]
        .as_object()
        .unwrap();
    for (id, f) in forward {
        assert!(
            (reversed[id].as_f64().unwrap() + f.as_f64().unwrap()).abs() < 1e-12,
            "{id}"
        );
    }
    let cosines = |image: &[f32], dim: usize, text: &[f32]| -> Vec<f64> {
        let norm = |v: &[f32]| v.iter().map(|a| f64::from(*a).powi(2)).sum::<f64>().sqrt();
        image
            .chunks(dim)
            .map(|row| {
                let dot: f64 = row
                    .iter()
                    .zip(text)
                    .map(|(a, b)| f64::from(*a) * f64::from(*b))
                    .sum();
                dot / (norm(row) * norm(text))
            })
            .collect()
    };
    for (probe, swapped_text) in [
        ("other_task", &(0..n).map(other).collect::<Vec<_>>()),
        ("opposite_task", &opposites),
    ] {
        let swap = &cl["probes"][probe];
        let per = swap["voc"]["per_trajectory"].as_object().unwrap();
        let (mut vsum, mut vcount, mut own_sum) = (0.0, 0, 0.0);
        for (i, f) in feats.iter().enumerate() {
            let Some(text) = &swapped_text[i] else {
                continue;
            };
            let values = cosines(&f.image_embeds, f.dim, text);
            vsum += values.iter().sum::<f64>();
            vcount += values.len();
            let voc = vita::crates::metrics::voc(&entries[i].id, &values)
                .unwrap()
                .spearman;
            let got = per[&entries[i].id].as_f64().unwrap();
            assert!(
                (got - voc).abs() < 1e-9,
                "{probe} {}: {got} vs {voc}",
                entries[i].id
            );
            own_sum += forward[&entries[i].id].as_f64().unwrap();
        }
        let v = swap["value"].as_f64().unwrap();
        assert!(
            (v - vsum / vcount as f64).abs() < 1e-6,
            "{probe}: {v} vs {}",
            vsum / vcount as f64
        );
        assert_eq!(per.len(), swapped_text.iter().flatten().count());
        let own = swap["own_voc"].as_f64().unwrap();
        assert!(
            (own - own_sum / per.len() as f64).abs() < 1e-9,
            "{probe}: {own}"
        );
    }
    let md = std::fs::read_to_string(out.join("probes.md")).unwrap();
    assert!(
        md.contains("| clock | 1.0000 | 1.0000 | 1.0000 | 1.0000 (1.0000) | 1.0000 (1.0000) |"),
        "{md}"
    );
    // Per dataset: the same three numbers per method, VLM-CL's reversed VOC the negative of
    // its forward one.
    let order = json(&out.join("probes_order.json"));
    let order = order["results"].as_array().unwrap();
    assert_eq!(order.len(), 2);
    let by = |m: &str| order.iter().find(|r| r["method"] == m).unwrap().clone();
    let (clock, cl_row) = (by("clock"), by("vlm-cl"));
    assert_eq!(clock["dataset"], "synth_test_id");
    for k in ["forward", "reversed", "shuffled"] {
        assert_eq!(clock[k].as_f64().unwrap(), 1.0, "{k}");
    }
    let f = cl_row["forward"].as_f64().unwrap();
    assert_eq!(f, cl["forward"]["voc"].as_f64().unwrap());
    assert!((cl_row["reversed"].as_f64().unwrap() + f).abs() < 1e-12);
    assert_eq!(
        cl_row["shuffled"].as_f64().unwrap(),
        cl["probes"]["shuffled"]["voc"].as_f64().unwrap()
    );
    let md = std::fs::read_to_string(out.join("probes_order.md")).unwrap();
    assert!(
        md.contains("| synth_test_id | 1.00 / 1.00 / 1.00 | "),
        "{md}"
    );
}

/// The revisit tasks end where they began: in the encoder's space (the tiny random-init
/// one), each trajectory's last frame is closer to its first than its middle frame is, while
/// the pick-and-place trajectories of synth_test_id end somewhere else.
#[test]
fn revisit_trajectories_end_close_to_where_they_began_in_embedding_space() {
    let opened = Store::open(&shared().store).unwrap();
    let cos = |a: &[f32], b: &[f32]| {
        let dot: f32 = a.iter().zip(b).map(|(x, y)| x * y).sum();
        let norm = |v: &[f32]| v.iter().map(|x| x * x).sum::<f32>().sqrt();
        dot / (norm(a) * norm(b))
    };
    let ends = |dataset: &str| -> Vec<(f32, f32)> {
        opened
            .entries()
            .iter()
            .filter(|e| e.dataset == dataset)
            .map(|e| {
                let f = opened.features(e).unwrap();
                let frame = |t: usize| &f.image_embeds[t * f.dim..(t + 1) * f.dim];
                let (first, mid, last) = (frame(0), frame(f.frames / 2), frame(f.frames - 1));
                (cos(first, last), cos(first, mid))
            })
            .collect()
    };
    let revisit = ends("synth_revisit");
    assert!(!revisit.is_empty());
    for (first_last, first_mid) in &revisit {
        assert!(first_last > first_mid, "{revisit:?}");
    }
    let mean = |v: &[(f32, f32)]| v.iter().map(|x| x.0).sum::<f32>() / v.len() as f32;
    let pick_place = ends("synth_test_id");
    assert!(
        mean(&revisit) > mean(&pick_place),
        "revisit {revisit:?} vs pick and place {pick_place:?}"
    );
}
