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
    assert_eq!(json(&enc.join("pretrain.json"))["hard_negatives"], 0.5);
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
