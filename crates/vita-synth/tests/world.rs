//! The synthetic world: layout, determinism, caching.

use std::path::Path;

use vita_synth::{datasets, generate, generate_corpus, CorpusConfig, SynthConfig};

fn small(seed: u64) -> SynthConfig {
    SynthConfig {
        seed,
        train_trajectories: 6,
        eval_trajectories: 3,
        ..Default::default()
    }
}

fn files(root: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((
                    p.strip_prefix(root).unwrap().display().to_string(),
                    std::fs::read(&p).unwrap(),
                ));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn writes_the_bridge_layout_deterministically() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let summary = generate(&a, &small(4), |_, _| ()).unwrap();
    assert_eq!(summary.trajectories, 6 + 3 * 8);
    generate(&b, &small(4), |_, _| ()).unwrap();
    let (fa, fb) = (files(&a), files(&b));
    assert_eq!(fa, fb, "same seed, same bytes");
    for d in datasets() {
        let traj = a.join(d).join("raw/traj_group0/traj0");
        let task = std::fs::read_to_string(traj.join("lang.txt")).unwrap();
        assert!(!task.trim().is_empty());
        let frames = std::fs::read_dir(traj.join("images0")).unwrap().count();
        // Longer plans (revisits, the scripted controller's) take up to twice max_frames.
        let most = if d == "synth_revisit" || d.starts_with("scripted") {
            48
        } else {
            24
        };
        assert!((12..=most).contains(&frames), "{d}: {frames} frames");
        let first = image::open(traj.join("images0/im_0.jpg")).unwrap();
        assert_eq!(
            (first.width(), first.height()),
            (128, 128),
            "version 3: square"
        );
    }
    // The manifest lists every trajectory once, with its split: train, val or test.
    let manifest = std::fs::read_to_string(a.join("manifest.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = manifest
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 6 + 3 * 8);
    for line in &lines {
        let d = line["dataset"].as_str().unwrap();
        let want = match d {
            "synth_train" => "train",
            "synth_val" => "val",
            _ => "test",
        };
        assert_eq!(line["split"], want, "{d}");
        assert_eq!(line["expert"], !d.starts_with("scripted"), "{d}");
        let folder = a.join(line["frames"].as_str().unwrap());
        assert!(folder.join("im_0.jpg").is_file(), "{}", folder.display());
        assert!(line["id"].as_str().unwrap().starts_with(d));
    }
    let counts = |split: &str| lines.iter().filter(|l| l["split"] == split).count();
    assert_eq!((counts("train"), counts("val"), counts("test")), (6, 3, 21));
    let other = dir.path().join("c");
    generate(&other, &small(5), |_, _| ()).unwrap();
    assert_ne!(files(&other), fa, "another seed, another world");
}

#[test]
fn an_existing_world_is_reused_and_a_different_one_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("w");
    generate(&out, &small(1), |_, _| ()).unwrap();
    assert_eq!(
        generate(&out, &small(1), |_, _| ()).unwrap().trajectories,
        0
    );
    let err = generate(&out, &small(2), |_, _| ())
        .unwrap_err()
        .to_string();
    assert!(err.contains("other settings"), "{err}");
}

#[test]
fn the_corpus_pairs_every_frame_with_its_captions_and_tasks() {
    let dir = tempfile::tempdir().unwrap();
    let config = CorpusConfig {
        seed: 3,
        pairs: 40,
        width: 64,
        ..Default::default()
    };
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let summary = generate_corpus(&a, &config, |_, _| ()).unwrap();
    assert_eq!(summary.pairs, 40);
    generate_corpus(&b, &config, |_, _| ()).unwrap();
    assert_eq!(files(&a), files(&b), "same seed, same bytes");
    let text = std::fs::read_to_string(a.join("captions.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 40);
    let mut captions = 0;
    for line in &lines {
        let image = image::open(a.join(line["image"].as_str().unwrap())).unwrap();
        assert_eq!((image.width(), image.height()), (64, 64));
        let caps = line["captions"].as_array().unwrap();
        assert!(caps.len() >= 3, "{line}");
        captions += caps.len();
        // The last caption is the full description, starting with the scene's.
        let (full, scene) = (
            caps[caps.len() - 1].as_str().unwrap(),
            caps[caps.len() - 2].as_str().unwrap(),
        );
        assert!(
            full.starts_with(scene) && scene.contains("robot arm at a"),
            "{full}"
        );
        for task in line["tasks"].as_array().unwrap() {
            assert!(
                task["text"].is_string() && task["done"].is_boolean(),
                "{task}"
            );
        }
    }
    assert_eq!(summary.captions, captions);
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("corpus.json")).unwrap()).unwrap();
    assert_eq!(record["config"]["seed"], 3);
    assert_eq!(record["kind"], "vita-synth-corpus");
    assert!(record["vita_version"].is_string());
    // Rerun: reused; other settings: refused; another seed: other frames.
    assert_eq!(generate_corpus(&a, &config, |_, _| ()).unwrap().pairs, 0);
    let err = generate_corpus(
        &a,
        &CorpusConfig {
            seed: 4,
            ..config.clone()
        },
        |_, _| (),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("corpus.json"), "{err}");
    let c = dir.path().join("c");
    generate_corpus(&c, &CorpusConfig { seed: 4, ..config }, |_, _| ()).unwrap();
    assert_ne!(
        std::fs::read(c.join("images/000000.jpg")).unwrap(),
        std::fs::read(a.join("images/000000.jpg")).unwrap()
    );
}
