//! The in-house CLIP: `vita synth --corpus`, `scripts/pretrain_clip.py` at its tiny size, the
//! export loaded in Rust, and the demo's default path through them.

use std::process::Command;

use vita::crates::artifacts::Weights;
use vita::crates::encoder::Encoder;
use vita_tests::{self as common, ok, s, vita};

fn json(path: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// A corpus of 400 frames (seed 1) and a held-out one of 120 (seed 2) under `dir`.
fn corpora(dir: &std::path::Path) -> (std::path::PathBuf, std::path::PathBuf) {
    let (corpus, heldout) = (dir.join("corpus"), dir.join("heldout"));
    for (out, n, seed) in [(&corpus, "400", "1"), (&heldout, "120", "2")] {
        ok(vita(&[
            "synth",
            "--corpus",
            n,
            "--seed",
            seed,
            "--out",
            s(out),
        ]));
    }
    (corpus, heldout)
}

#[test]
fn a_tiny_clip_pretrains_on_the_corpus_and_loads_in_rust() {
    let dir = tempfile::tempdir().unwrap();
    let (corpus, heldout) = corpora(dir.path());
    let enc = dir.path().join("encoder");
    let out = Command::new(common::python())
        .arg(common::root().join("scripts/pretrain_clip.py"))
        .args([
            "--preset",
            "tiny",
            "--steps",
            "40",
            "--batch",
            "32",
            "--threads",
            "2",
        ])
        .args([
            "--seed",
            "0",
            "--corpus",
            s(&corpus),
            "--heldout",
            s(&heldout),
        ])
        .args(["--out", s(&enc)])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");

    // The loss falls; retrieval is reported before and after, with its chance level.
    let report = json(&enc.join("pretrain.json"));
    let losses: Vec<f64> = report["losses"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l["mean_loss"].as_f64().unwrap())
        .collect();
    assert!(losses.len() >= 2, "{losses:?}");
    assert!(
        losses.last().unwrap() < losses.first().unwrap(),
        "{losses:?}"
    );
    for when in ["untrained", "trained"] {
        let r = &report["retrieval"][when];
        assert_eq!(r["images"], 120, "{r}");
        for dir in ["image_to_text", "text_to_image"] {
            let (top1, chance) = (
                r[dir]["top1"].as_f64().unwrap(),
                r[dir]["chance_top1"].as_f64().unwrap(),
            );
            assert!(
                (0.0..=1.0).contains(&top1) && chance > 0.0 && chance < 1.0,
                "{r}"
            );
        }
    }
    assert_eq!(report["corpus"]["config"]["seed"], 1);
    // The per-instruction check pairs every frame that shows an instruction done with every
    // one that shows it not done: its count, from the held-out captions by hand.
    let mut by_text: std::collections::HashMap<String, (u64, u64)> = Default::default();
    let captions = std::fs::read_to_string(heldout.join("captions.jsonl")).unwrap();
    for line in captions.lines() {
        let r: serde_json::Value = serde_json::from_str(line).unwrap();
        for t in r["tasks"].as_array().unwrap() {
            let e = by_text
                .entry(t["text"].as_str().unwrap().to_string())
                .or_default();
            match t["done"].as_bool().unwrap() {
                true => e.0 += 1,
                false => e.1 += 1,
            }
        }
    }
    let pairs: u64 = by_text.values().map(|(d, n)| d * n).sum();
    let used = by_text.values().filter(|(d, n)| d * n > 0).count();
    assert!(pairs > 0);
    for when in ["untrained", "trained"] {
        let e = &report["retrieval"][when]["done_frame_vs_not_done_frame"];
        assert_eq!(e["pairs"].as_u64().unwrap(), pairs, "{e}");
        assert_eq!(e["instructions"].as_u64().unwrap(), used as u64, "{e}");
        assert!(
            (0.0..=1.0).contains(&e["accuracy"].as_f64().unwrap()),
            "{e}"
        );
    }

    // encoder.json says what it is, and Rust loads and runs it.
    let config = vita::crates::encoder::read_config(&enc).unwrap();
    match &config.weights {
        Weights::PretrainedInHouse {
            corpus_seed,
            pairs,
            seed,
            steps,
            description,
            ..
        } => {
            assert_eq!((*corpus_seed, *pairs, *seed, *steps), (1, 400, 0, 40));
            assert!(
                description.contains("vita synth corpus") && description.contains("not OpenAI")
            );
        }
        other => panic!("{other:?}"),
    }
    assert!(vita::disclaimer(&config).contains("pretrained on the vita synth corpus"));
    let model = Encoder::load(&enc, tch::Device::Cpu).unwrap();
    let image = vita::crates::encoder::load_image(&heldout.join("images/000000.jpg")).unwrap();
    let emb = model.encode_images(&[image]).unwrap();
    assert_eq!(emb.size(), [1, config.embed_dim as i64]);
    let text = model.encode_text("the red ball is in the bowl").unwrap();
    let norm: f32 = text.iter().map(|x| x * x).sum::<f32>().sqrt();
    assert!((norm - 1.0).abs() < 1e-4, "{norm}");
}

#[test]
fn the_demo_pretrains_its_encoder_by_default() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let args = [
        "demo",
        "--out",
        s(&out),
        "--corpus-pairs",
        "300",
        "--pretrain-preset",
        "tiny",
        "--pretrain-steps",
        "5",
        "--train",
        "4",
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
    ];
    ok(vita(&args));
    let weights = json(&out.join("encoder-synth-clip/encoder.json"))["weights"].clone();
    assert_eq!(weights["kind"], "pretrained-in-house");
    assert_eq!(weights["corpus_seed"], 1, "the demo's seed + 1");
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    let line1 = report.lines().next().unwrap();
    assert!(
        line1.contains("pretrained on the vita synth corpus"),
        "{line1}"
    );
    for heading in ["## The encoder", "## Shortcut probes", "## Filmstrips"] {
        assert!(report.contains(heading), "{heading} missing:\n{report}");
    }
    assert!(out.join("filmstrips/synth_revisit_0.png").is_file());
    // A rerun reuses the encoder; another pretraining setting makes it again.
    let hash = std::fs::read(out.join("encoder-synth-clip/encoder.json")).unwrap();
    ok(vita(&args));
    assert_eq!(
        std::fs::read(out.join("encoder-synth-clip/encoder.json")).unwrap(),
        hash
    );
}

/// Pretraining with done / not-done partners in every batch, and the linear probes of
/// done-ness (`scripts/probe_done.py`), at a tiny size.
#[test]
fn hard_negatives_and_the_done_probe_run_at_a_tiny_size() {
    let dir = tempfile::tempdir().unwrap();
    let (corpus, heldout) = corpora(dir.path());
    let enc = dir.path().join("encoder");
    let script = |name: &str| common::root().join("scripts").join(name);
    let out = Command::new(common::python())
        .arg(script("pretrain_clip.py"))
        .args([
            "--preset",
            "tiny",
            "--steps",
            "6",
            "--batch",
            "32",
            "--threads",
            "2",
        ])
        .args([
            "--hard-negatives",
            "0.5",
            "--negative-texts",
            "0.5",
            "--corpus",
            s(&corpus),
            "--heldout",
            s(&heldout),
        ])
        .args(["--out", s(&enc)])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report = json(&enc.join("pretrain.json"));
    assert_eq!(report["hard_negatives"], 0.5);
    assert_eq!(report["negative_texts"], 0.5);
    assert_eq!(report["corpus"]["world_version"], 3);
    let bad = Command::new(common::python())
        .arg(script("pretrain_clip.py"))
        .args([
            "--preset",
            "tiny",
            "--hard-negatives",
            "1.5",
            "--corpus",
            s(&corpus),
        ])
        .args(["--heldout", s(&heldout), "--out", s(&dir.path().join("no"))])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--hard-negatives 1.5"));
    let bad = Command::new(common::python())
        .arg(script("pretrain_clip.py"))
        .args([
            "--preset",
            "tiny",
            "--negative-texts",
            "-0.1",
            "--corpus",
            s(&corpus),
        ])
        .args(["--heldout", s(&heldout), "--out", s(&dir.path().join("no"))])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--negative-texts -0.1"));
    let probe = || {
        let out = Command::new(common::python())
            .arg(script("probe_done.py"))
            .args(["--encoder", s(&enc), "--corpus", s(&corpus), "--min", "5"])
            .args(["--cnn", "1"])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    };
    let report = probe();
    assert_eq!(report["kind"], "vita-probe-done");
    let rows = report["per_instruction"].as_array().unwrap();
    assert!(!rows.is_empty());
    assert_eq!(
        report["instructions"].as_u64().unwrap() as usize,
        rows.len()
    );
    for key in ["features_auc", "pixels_auc"] {
        let mean = rows.iter().map(|r| r[key].as_f64().unwrap()).sum::<f64>() / rows.len() as f64;
        assert!(
            (report[key].as_f64().unwrap() - mean).abs() < 1e-12,
            "{key}"
        );
        assert!(rows
            .iter()
            .all(|r| (0.0..=1.0).contains(&r[key].as_f64().unwrap())));
    }
    assert!(rows
        .iter()
        .all(|r| r["done"].as_u64() >= Some(5) && r["not_done"].as_u64() >= Some(5)));
    // The CNN's facts: four named, each with its three AUCs in [0, 1].
    let facts = report["facts"]["per_fact"].as_array().unwrap();
    assert!(!facts.is_empty() && facts.len() <= 4);
    for f in facts {
        assert!(f["frames_with"].as_u64().unwrap() >= 2, "{f}");
        for key in ["features_linear_auc", "pixels_linear_auc", "pixels_cnn_auc"] {
            assert!(
                (0.0..=1.0).contains(&f[key].as_f64().unwrap()),
                "{key}: {f}"
            );
        }
    }
    assert_eq!(report["facts"]["epochs"], 1);
    // Deterministic for a seed.
    assert_eq!(probe(), report);
}

/// A run paused (or killed) midway and rerun with the same command goes on from its resume
/// file and ends with what an uninterrupted run gives: the same losses, the same held-out
/// figures. A resume file of other settings is refused, by name.
#[test]
fn pretraining_resumes_where_it_stopped_and_ends_as_an_uninterrupted_run() {
    let dir = tempfile::tempdir().unwrap();
    let (corpus, heldout) = corpora(dir.path());
    let run = |out: &std::path::Path, extra: &[&str]| {
        Command::new(common::python())
            .arg(common::root().join("scripts/pretrain_clip.py"))
            .args(["--preset", "tiny", "--steps", "6", "--batch", "16"])
            .args(["--threads", "2", "--hard-negatives", "0.25"])
            .args(["--corpus", s(&corpus), "--heldout", s(&heldout)])
            .args(["--out", s(out)])
            .args(extra)
            .output()
            .unwrap()
    };
    let whole = dir.path().join("whole");
    ok(run(&whole, &[]));
    let split = dir.path().join("split");
    let resume = dir.path().join("split.resume.pt");
    let paused = ok(run(
        &split,
        &["--checkpoint-every", "2", "--pause-after", "3"],
    ));
    assert!(
        String::from_utf8_lossy(&paused.stderr).contains("paused after --pause-after 3"),
        "{}",
        String::from_utf8_lossy(&paused.stderr)
    );
    assert!(resume.is_file() && !split.exists());
    let other = run(&split, &["--steps", "7"]);
    let err = String::from_utf8_lossy(&other.stderr);
    assert!(!other.status.success());
    assert!(
        err.contains("split.resume.pt")
            && err.contains("differs in steps")
            && err.contains("--fresh"),
        "{err}"
    );
    let resumed = ok(run(&split, &[]));
    assert!(String::from_utf8_lossy(&resumed.stderr).contains("resuming from"));
    assert!(!resume.exists(), "the finished run removes its resume file");
    let (a, b) = (
        json(&whole.join("pretrain.json")),
        json(&split.join("pretrain.json")),
    );
    let losses = |r: &serde_json::Value| -> Vec<f64> {
        r["losses"]
            .as_array()
            .unwrap()
            .iter()
            .map(|l| l["loss"].as_f64().unwrap())
            .collect()
    };
    assert_eq!(losses(&a), losses(&b));
    assert_eq!(a["retrieval"], b["retrieval"]);
}

/// The instructions of MT10's ten tasks (scripts/metaworld/world.py's INSTRUCTIONS).
const MT10_INSTRUCTIONS: [&str; 10] = [
    "reach the goal with the gripper",
    "push the puck to the goal",
    "pick up the puck and place it at the goal",
    "open the door",
    "open the drawer",
    "close the drawer",
    "press the button from the top",
    "insert the peg into the hole from the side",
    "open the window",
    "close the window",
];

/// The Meta-World encoder the project ships (`encoders/metaworld/`, made by
/// scripts/pretrain_clip.py and packed by scripts/metaworld/ship_encoder.py): every file is
/// what SHA256SUMS says, its training corpus holds no MT10 task or instruction, Rust loads it,
/// and on the check frames Rust's embeddings are Python's and give the same done-frame check.
#[test]
fn the_shipped_metaworld_encoder_loads_and_reproduces_its_check() {
    let dir = common::root().join("encoders/metaworld");
    verify_shipped(&dir);
    // Trained on the 40 tasks outside MT10 only.
    let corpus = json(&dir.join("corpus.json"));
    assert_eq!(corpus["kind"], "vita-metaworld-corpus");
    assert_eq!(corpus["mt10"], false);
    let tasks: Vec<&str> = corpus["tasks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_str().unwrap())
        .collect();
    assert_eq!(tasks.len(), 40);
    let mt10_tasks = [
        "reach-v3",
        "push-v3",
        "pick-place-v3",
        "door-open-v3",
        "drawer-open-v3",
        "drawer-close-v3",
        "button-press-topdown-v3",
        "peg-insert-side-v3",
        "window-open-v3",
        "window-close-v3",
    ];
    assert!(tasks.iter().all(|t| !mt10_tasks.contains(t)), "{tasks:?}");
    let texts = std::fs::read_to_string(dir.join("texts.txt")).unwrap();
    let texts: Vec<&str> = texts.lines().collect();
    for instruction in MT10_INSTRUCTIONS {
        assert!(
            !texts.contains(&instruction),
            "{instruction:?} was trained on"
        );
    }
    let report = json(&dir.join("pretrain.json"));
    assert_eq!(report["corpus"]["config"], corpus["config"]);
    assert_eq!(report["corpus"]["texts"].as_u64(), Some(texts.len() as u64));
    assert_eq!(report["corpus"]["kind"], "vita-metaworld-corpus");

    // It says what it is.
    let config = vita::crates::encoder::read_config(&dir).unwrap();
    match &config.weights {
        Weights::PretrainedInHouse { description, .. } => {
            assert!(
                description.contains("40 tasks outside MT10"),
                "{description}"
            )
        }
        other => panic!("{other:?}"),
    }
}

/// The encoder `scripts/demo.sh` uses by default, committed in `encoders/vita-synth-clip`:
/// its files are the shipped ones, Rust reproduces its Python embeddings and its done-frame
/// check on held-out frames of another seed, it was trained on world version 3 with texts
/// of the states' own facts only, and the targets it records agree with its reports.
#[test]
fn the_shipped_synth_encoder_loads_and_reproduces_its_check() {
    let dir = common::root().join("encoders/vita-synth-clip");
    verify_shipped(&dir);
    let corpus = json(&dir.join("corpus.json"));
    assert_eq!(corpus["kind"], "vita-synth-corpus");
    assert_eq!(corpus["world_version"], 3);
    let report = json(&dir.join("pretrain.json"));
    assert_eq!(report["corpus"]["config"], corpus["config"]);
    assert_eq!(report["corpus"]["world_version"], 3);
    assert_ne!(
        report["heldout"]["config"]["seed"],
        corpus["config"]["seed"]
    );
    // Texts of the states' facts and the tasks' instructions: no time, step or progress.
    let texts = std::fs::read_to_string(dir.join("texts.txt")).unwrap();
    let texts: Vec<&str> = texts.lines().collect();
    assert_eq!(report["corpus"]["texts"].as_u64(), Some(texts.len() as u64));
    for t in &texts {
        let words: Vec<&str> = t.split(|c: char| !c.is_alphanumeric()).collect();
        for banned in [
            "step", "steps", "time", "progress", "percent", "frame", "episode", "second", "minute",
            "start", "end", "first", "last", "done", "finished", "early", "late",
        ] {
            assert!(!words.contains(&banned), "{t:?} has {banned:?}");
        }
        assert!(!t.chars().any(|c| c.is_ascii_digit()), "{t:?} has a number");
    }
    // The targets table records the reports' own figures.
    let check = json(&dir.join("check.json"));
    let probe = json(&dir.join("probe.json"));
    let targets = check["pretrain_figures"]["targets"].as_array().unwrap();
    let value = |name: &str| {
        targets
            .iter()
            .find(|t| t["figure"].as_str().unwrap().starts_with(name))
            .unwrap_or_else(|| panic!("no {name:?} in {targets:?}"))["value"]
            .clone()
    };
    let trained = &report["retrieval"]["trained"];
    assert_eq!(
        value("done-frame check"),
        trained["done_frame_vs_not_done_frame"]["accuracy"]
    );
    assert_eq!(value("image → text"), trained["image_to_text"]["top5"]);
    for fact in probe["facts"]["per_fact"].as_array().unwrap() {
        let name = format!(
            "linear probe AUC on the embeddings: {}",
            fact["fact"].as_str().unwrap()
        );
        if let Some(t) = targets.iter().find(|t| t["figure"] == name.as_str()) {
            assert_eq!(t["value"], fact["features_linear_auc"], "{name}");
        }
    }
    for t in targets {
        let (v, target) = (t["value"].as_f64().unwrap(), t["target"].as_f64().unwrap());
        assert_eq!(t["met"].as_bool(), Some(v >= target), "{t}");
    }
}

/// A shipped encoder folder (scripts/ship_encoder.py, scripts/metaworld/ship_encoder.py):
/// every file is what SHA256SUMS says, Rust loads it, and on the check frames Rust's
/// embeddings are Python's and give the same done-frame check.
fn verify_shipped(dir: &std::path::Path) {
    let sums = std::fs::read_to_string(dir.join("SHA256SUMS")).unwrap();
    let mut listed = Vec::new();
    for line in sums.lines() {
        let (hash, name) = line.split_once("  ").unwrap();
        let bytes = std::fs::read(dir.join(name)).unwrap();
        assert_eq!(
            vita::crates::artifacts::encoder_hash(&bytes),
            hash,
            "{name} is not the shipped file"
        );
        listed.push(name.to_string());
    }
    for name in [
        "encoder.json",
        "image.pt",
        "text.pt",
        "pretrain.json",
        "texts.txt",
    ] {
        assert!(listed.iter().any(|n| n == name), "{name} not in SHA256SUMS");
    }

    let model = Encoder::load(dir, tch::Device::Cpu).unwrap();

    // The check frames: Rust's preprocessing and towers against Python's.
    let check = json(&dir.join("check.json"));
    let frames = check["frames"].as_array().unwrap();
    let images: Vec<_> = frames
        .iter()
        .map(|f| {
            vita::crates::encoder::load_image(&dir.join(f["image"].as_str().unwrap())).unwrap()
        })
        .collect();
    let rows = |v: &serde_json::Value| -> Vec<Vec<f32>> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|r| {
                r.as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_f64().unwrap() as f32)
                    .collect()
            })
            .collect()
    };
    let ours = Vec::<Vec<f32>>::try_from(model.encode_images(&images).unwrap()).unwrap();
    let dot = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f32>();
    for (k, (a, b)) in ours
        .iter()
        .zip(rows(&check["image_embeddings"]))
        .enumerate()
    {
        let cos = dot(a, &b);
        assert!(cos >= 0.999, "check frame {k}: cosine {cos} with Python's");
    }
    let instructions: Vec<&str> = check["instructions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_str().unwrap())
        .collect();
    let text = Vec::<Vec<f32>>::try_from(model.encode_texts(&instructions).unwrap()).unwrap();
    for (t, (a, b)) in instructions
        .iter()
        .zip(text.iter().zip(rows(&check["text_embeddings"])))
    {
        let cos = dot(a, &b);
        assert!(cos >= 0.9999, "{t:?}: cosine {cos} with Python's");
    }
    // The done-frame check from Rust's embeddings: a done frame scores its instruction above
    // a not-done frame of the same instruction.
    for (corpus, want) in check["done_frame_check"].as_object().unwrap() {
        let (mut wins, mut pairs) = (0.0, 0u64);
        for (ti, t) in instructions.iter().enumerate() {
            let of = |done: bool| -> Vec<f32> {
                frames
                    .iter()
                    .enumerate()
                    .filter(|(_, f)| {
                        f["corpus"] == corpus.as_str()
                            && f["instruction"] == *t
                            && f["done"] == done
                    })
                    .map(|(i, _)| dot(&ours[i], &text[ti]))
                    .collect()
            };
            for d in of(true) {
                for u in of(false) {
                    wins += if d > u {
                        1.0
                    } else if d == u {
                        0.5
                    } else {
                        0.0
                    };
                    pairs += 1;
                }
            }
        }
        assert_eq!(want["pairs"].as_u64(), Some(pairs), "{corpus}");
        // Within one pair: two scores closer than the towers' float noise may swap.
        let accuracy = wins / pairs as f64;
        assert!(
            (accuracy - want["accuracy"].as_f64().unwrap()).abs() <= 1.0 / pairs as f64 + 1e-9,
            "{corpus}: Rust's done-frame check {accuracy}, Python's {}",
            want["accuracy"]
        );
    }
}

/// scripts/ship_encoder.py packs a tiny synthetic-world encoder (pretrained a few steps,
/// probed, packed) into a folder that passes the same checks as the shipped ones, records
/// the targets beside its figures, and refuses a probe report of another encoder.
#[test]
fn ship_encoder_packs_a_synthetic_world_encoder_that_verifies() {
    let dir = tempfile::tempdir().unwrap();
    let (corpus, heldout) = corpora(dir.path());
    let enc = dir.path().join("encoder");
    let script = |name: &str| common::root().join("scripts").join(name);
    let run = |args: &[&str]| {
        let out = Command::new(common::python()).args(args).output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        out
    };
    run(&[
        s(&script("pretrain_clip.py")),
        "--preset",
        "tiny",
        "--steps",
        "4",
        "--batch",
        "16",
        "--threads",
        "2",
        "--corpus",
        s(&corpus),
        "--heldout",
        s(&heldout),
        "--zero-unseen-tokens",
        "--negative-texts",
        "0.5",
        "--multi-positive",
        "--out",
        s(&enc),
    ]);
    let report = json(&enc.join("pretrain.json"));
    assert_eq!(report["multi_positive"], true);
    let probe = dir.path().join("probe.json");
    run(&[
        s(&script("probe_done.py")),
        "--encoder",
        s(&enc),
        "--corpus",
        s(&heldout),
        "--min",
        "5",
        "--cnn",
        "1",
        "--out",
        s(&probe),
    ]);
    let shipped = dir.path().join("shipped");
    let ship = |probe: &std::path::Path| {
        Command::new(common::python())
            .arg(script("ship_encoder.py"))
            .args(["--encoder", s(&enc), "--corpus", s(&corpus)])
            .args(["--heldout", s(&heldout), "--probe", s(probe)])
            .args(["--instructions", "3", "--out", s(&shipped)])
            .output()
            .unwrap()
    };
    let out = ship(&probe);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    verify_shipped(&shipped);
    let check = json(&shipped.join("check.json"));
    let targets = check["pretrain_figures"]["targets"].as_array().unwrap();
    assert_eq!(targets.len(), 5, "done frame, retrieval, three probes");
    for t in targets {
        let (value, target) = (t["value"].as_f64().unwrap(), t["target"].as_f64().unwrap());
        assert_eq!(t["met"].as_bool(), Some(value >= target), "{t}");
    }
    assert_eq!(json(&shipped.join("probe.json")), json(&probe));
    let readme = std::fs::read_to_string(shipped.join("README.md")).unwrap();
    assert!(readme.contains("| target |") && readme.contains("--world-version 3"));
    assert!(
        readme.contains("--negative-texts 0.5 --multi-positive"),
        "{readme}"
    );
    // A probe report of another corpus is refused by name, and the folder stays as it was.
    let mut other = json(&probe);
    other["corpus"] = serde_json::json!(s(&corpus));
    let wrong = dir.path().join("wrong-probe.json");
    std::fs::write(&wrong, other.to_string()).unwrap();
    let before = std::fs::read(shipped.join("SHA256SUMS")).unwrap();
    let out = ship(&wrong);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--probe"));
    assert_eq!(std::fs::read(shipped.join("SHA256SUMS")).unwrap(), before);
}
