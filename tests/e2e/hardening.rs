//! Hostile input, end to end: flag values that cannot work, decompression bombs, two
//! writers of one folder, features and settings that make training diverge. Each case runs
//! the real binary and checks the exit code, that no panic reaches stderr, that the message
//! names the flag or file, and that no partial output is left.

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use vita::crates::artifacts::FolderLock;
use vita::crates::store::{
    FlushPolicy, ManifestEntry, SourceSpec, StoreMeta, StoreWriter, TrajectoryFeatures,
};
use vita_tests::{self as common, ok, s, vita};

/// Asserts a refusal: exit code 1 (a vita error) or 2 (a usage error), no panic, and every
/// one of `names` in the message. Returns stderr.
fn refused(out: Output, names: &[&str]) -> String {
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    let code = out.status.code();
    assert!(matches!(code, Some(1 | 2)), "exit {code:?}: {err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(!err.contains("RUST_BACKTRACE"), "{err}");
    for name in names {
        assert!(err.contains(name), "expected '{name}' in: {err}");
    }
    err
}

/// A BridgeData tree of `n` trajectories of `frames` copies of the 640×480 fixture frame.
fn bridge(root: &Path, n: usize, frames: usize) {
    for i in 0..n {
        let t = root.join(format!("lab/pnp/raw/traj_group0/traj{i}"));
        std::fs::create_dir_all(t.join("images0")).unwrap();
        for k in 0..frames {
            let src = common::fixture("images").join("bridge_640x480.jpg");
            std::fs::copy(src, t.join(format!("images0/im_{k}.jpg"))).unwrap();
        }
        std::fs::write(
            t.join("lang.txt"),
            format!("put object {} in the bowl\n", i % 3),
        )
        .unwrap();
    }
}

/// Encodes `root` with the tiny encoder into `out`.
fn encode(root: &Path, out: &Path) {
    let encoder = common::encoder_dir("tiny");
    ok(vita(&[
        "encode",
        "--encoder",
        s(&encoder),
        "--bridge",
        s(root),
        "--out",
        s(out),
    ]));
}

/// A store written through the library, of `n` expert trajectories of 6 frames, with the
/// encoder description `encoder_json` and `bad` put into one image feature of the first.
fn library_store(dir: &Path, encoder_json: &[u8], n: usize, bad: Option<f32>) {
    let d = 8;
    let spec = SourceSpec {
        kind: "manifest".into(),
        path: "in.jsonl".into(),
        camera: "images0".into(),
        stride: 1,
        max_frames: None,
        dataset: None,
        expert: None,
        split: None,
    };
    let meta = StoreMeta::new(encoder_json, d, spec, None).unwrap();
    let mut w = StoreWriter::open(dir, meta, FlushPolicy::default()).unwrap();
    for i in 0..n {
        let frames = 6;
        let mut image: Vec<f32> = (0..frames * d)
            .map(|k| ((k * 7 + i * 3) % 11) as f32 / 11.0 - 0.5)
            .collect();
        if i == 0 {
            if let Some(x) = bad {
                image[5] = x;
            }
        }
        let entry = ManifestEntry {
            id: format!("traj{i}"),
            dataset: "lab".into(),
            task: format!("task {}", i % 2),
            expert: true,
            split: None,
            frames,
            source: format!("in.jsonl:{}", i + 1),
            shard: String::new(),
        };
        let features = TrajectoryFeatures {
            image_embeds: image,
            text_embeds: (0..d).map(|k| k as f32 / 8.0 - 0.4).collect(),
            frames,
            dim: d,
        };
        w.add(entry, features).unwrap();
    }
    w.finish().unwrap();
}

/// An `encoder.json` for [`library_store`]; `model` tells two encoders apart.
fn encoder_json(model: &str) -> Vec<u8> {
    format!(
        r#"{{"schema_version": 1, "model": "{model}", "embed_dim": 8, "image_size": 32,
  "mean": [0.5, 0.5, 0.5], "std": [0.25, 0.25, 0.25], "interpolation": "bicubic",
  "resize_mode": "shortest", "context_length": 77, "vocab_size": 49408,
  "weights": {{"kind": "random-init", "seed": 0}}, "traced_device": "cpu",
  "files": {{"image": "image.pt", "text": "text.pt", "tokenizer": "tokenizer.json"}},
  "versions": {{"open_clip": "4.3.0", "torch": "2.13.0"}}}}"#
    )
    .into_bytes()
}

/// The files of `dir`, recursively, relative to it, sorted.
fn files(dir: &Path) -> Vec<String> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<String>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries {
            let path = e.unwrap().path();
            if path.is_dir() {
                walk(root, &path, out);
            } else {
                out.push(path.strip_prefix(root).unwrap().display().to_string());
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out);
    out.sort();
    out
}

#[test]
fn no_flag_value_panics_and_each_refusal_names_its_flag() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("bridge");
    bridge(&root, 4, 3);
    let store = dir.path().join("store");
    encode(&root, &store);
    let encoder = common::encoder_dir("tiny");
    let scores = dir.path().join("scores.csv");
    std::fs::write(
        &scores,
        "task,seed,score\na,0,0.5\na,1,0.6\nb,0,0.4\nb,1,0.7\n",
    )
    .unwrap();
    let out = dir.path().join("out");
    let (enc, st, sc, o) = (s(&encoder), s(&store), s(&scores), s(&out));
    let frames = root.join("lab/pnp/raw/traj_group0/traj0/images0");
    let fr = s(&frames);
    let encode_base = ["encode", "--encoder", enc, "--bridge", s(&root), "--out", o];
    let train_base = ["train", "--store", st, "--out", o];
    let eval_base = ["eval", "--method", "clock", "--store", st, "--out", o];
    let score_base = [
        "score",
        "--method",
        "vlm-cl",
        "--frames",
        fr,
        "--task",
        "t",
        "--encoder",
        enc,
    ];
    let demo_base = ["demo", "--out", o];
    let synth_base = ["synth", "--out", o];
    let iqm_base = ["metrics", "iqm", "--input", sc];
    // Each run costs a process start (loading libtorch): three values a flag.
    let counts = ["0", "-1", "x"];
    let numbers = ["0", "nan", "inf"];
    let shares = ["-0.1", "1.5", "nan"];
    let cases: Vec<(&[&str], &str, &[&str])> = vec![
        (&encode_base, "--threads", &counts),
        (&encode_base, "--batch", &counts),
        (&encode_base, "--max-frames", &counts),
        (&encode_base, "--stride", &counts),
        (&encode_base, "--shard-trajectories", &counts),
        (&encode_base, "--max-pixels", &counts),
        (&encode_base, "--shard", &["1/1", "0/0", "x"]),
        (&train_base, "--epochs", &counts),
        (&train_base, "--seed", &["-1", "x", "1e3"]),
        (&train_base, "--order-augment-frac", &shares),
        (&eval_base, "--bootstrap-reps", &counts),
        (&eval_base, "--confidence", &["0", "1", "nan"]),
        (&eval_base, "--plot-trajectories", &["-1", "x"]),
        (&eval_base, "--sweep-lr", &numbers),
        (&eval_base, "--sweep-steps", &counts),
        (&eval_base, "--vlm-rm-alpha", &shares),
        (&score_base, "--max-frames", &counts),
        (&score_base, "--inner-lr", &numbers),
        (&score_base, "--inner-steps", &counts),
        (&score_base, "--window", &counts),
        (&score_base, "--stride", &counts),
        (&demo_base, "--corpus-pairs", &counts),
        (&demo_base, "--pretrain-steps", &counts),
        (&demo_base, "--train", &counts),
        (&demo_base, "--eval", &counts),
        (&demo_base, "--epochs", &counts),
        (&demo_base, "--lr", &numbers),
        (&demo_base, "--bootstrap-reps", &counts),
        (&synth_base, "--corpus", &counts),
        (&synth_base, "--width", &["0", "x", "3"]),
        (&iqm_base, "--reps", &counts),
        (&iqm_base, "--confidence", &["0", "1", "nan"]),
    ];
    for (base, flag, values) in cases {
        for value in values {
            let mut args: Vec<&str> = base.to_vec();
            let joined = format!("{flag}={value}");
            args.push(&joined);
            let err = refused(vita(&args), &[]);
            // clap names the flag as `--flag <VALUE>`; the library as `flag_name`.
            let field = flag.trim_start_matches("--").replace('-', "_");
            assert!(
                err.contains(flag) || err.contains(&field),
                "vita {}: {err}",
                args.join(" ")
            );
        }
    }
    // Nothing was written by any refused run.
    assert!(!out.exists(), "{:?}", files(&out));
}

#[test]
fn a_decompression_bomb_is_refused_from_its_header_and_recorded() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("bridge");
    bridge(&root, 3, 3);
    // The fixture frame with its SOF0 header saying 60000 × 60000 (the scan data stays a
    // 640 × 480 image's: a decoder that believed the header would allocate 10 GB).
    let mut bytes = std::fs::read(common::fixture("images").join("bridge_640x480.jpg")).unwrap();
    let sof = bytes
        .windows(2)
        .position(|w| w == [0xFF, 0xC0] || w == [0xFF, 0xC2])
        .expect("a SOF marker");
    bytes[sof + 5..sof + 9].copy_from_slice(&[0xEA, 0x60, 0xEA, 0x60]);
    let bomb = root.join("lab/pnp/raw/traj_group0/traj1/images0/im_2.jpg");
    std::fs::write(&bomb, &bytes).unwrap();
    let store = dir.path().join("store");
    let encoder = common::encoder_dir("tiny");
    let started = Instant::now();
    let out = ok(vita(&[
        "encode",
        "--encoder",
        s(&encoder),
        "--bridge",
        s(&root),
        "--out",
        s(&store),
    ]));
    assert!(started.elapsed() < Duration::from_secs(60));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("1 skipped"), "{stderr}");
    let errors = std::fs::read_to_string(store.join("errors.jsonl")).unwrap();
    assert_eq!(errors.lines().count(), 1, "{errors}");
    assert!(errors.contains("traj1"), "{errors}");
    assert!(errors.contains("60000 × 60000"), "{errors}");
    assert!(errors.contains("--max-pixels"), "{errors}");
    let held = vita::Store::open(&store).unwrap();
    assert_eq!(held.entries().len(), 2);
    assert!(held.entries().iter().all(|e| !e.id.contains("traj1")));
    // A limit below the real frames' 0.3 Mpixel refuses them all, naming the limit.
    let low = dir.path().join("low");
    let out = vita(&[
        "encode",
        "--encoder",
        s(&encoder),
        "--bridge",
        s(&root),
        "--out",
        s(&low),
        "--max-pixels",
        "1000",
        "--strict",
    ]);
    assert_eq!(out.status.code(), Some(1));
    let errors = std::fs::read_to_string(low.join("errors.jsonl")).unwrap();
    assert_eq!(errors.lines().count(), 3, "{errors}");
    assert!(errors.contains("640 × 480"), "{errors}");
}

#[test]
fn a_second_encode_into_one_store_is_refused_naming_the_first() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("bridge");
    // Enough frames that the first encode runs for seconds on one thread.
    bridge(&root, 120, 6);
    let store = dir.path().join("store");
    let encoder = common::encoder_dir("tiny");
    let mut first = Command::new(common::vita_exe())
        .args(["encode", "--encoder", s(&encoder), "--bridge", s(&root)])
        .args([
            "--out",
            s(&store),
            "--threads",
            "1",
            "--shard-trajectories",
            "4",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let lock = store.join(vita::crates::artifacts::LOCK_FILE);
    let pid = format!("\"pid\":{}", first.id());
    let deadline = Instant::now() + Duration::from_secs(60);
    while !std::fs::read_to_string(&lock).is_ok_and(|t| t.contains(&pid)) {
        assert!(
            Instant::now() < deadline,
            "the first encode never took the lock"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let second = vita(&[
        "encode",
        "--encoder",
        s(&encoder),
        "--bridge",
        s(&root),
        "--out",
        s(&store),
    ]);
    let running = first.try_wait().unwrap().is_none();
    let err = refused(second, &[s(&store), "in use by process", "vita encode"]);
    assert!(err.contains(&format!("process {}", first.id())), "{err}");
    assert!(
        running,
        "the first encode ended before the second was refused"
    );
    let done = first.wait_with_output().unwrap();
    assert!(done.status.success());
    ok(vita(&["store", "check", s(&store)]));
    let held = vita::Store::open(&store).unwrap();
    assert_eq!(held.entries().len(), 120);
    // The lock is the OS's: once the first is gone, a rerun takes it and finds all done.
    ok(vita(&[
        "encode",
        "--encoder",
        s(&encoder),
        "--bridge",
        s(&root),
        "--out",
        s(&store),
    ]));
}

#[test]
fn train_merge_and_synth_refuse_a_folder_another_process_holds() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    library_store(&store, &encoder_json("a"), 4, None);
    let me = format!("in use by process {}", std::process::id());
    // This test process holds each folder's lock, as a running vita would.
    let ckpt = dir.path().join("ckpt");
    let held = FolderLock::acquire(&ckpt).unwrap();
    let out = vita(&[
        "train",
        "--store",
        s(&store),
        "--out",
        s(&ckpt),
        "--epochs",
        "1",
    ]);
    refused(out, &[s(&ckpt), &me]);
    assert!(!ckpt.join("config.json").exists());
    drop(held);
    ok(vita(&[
        "train",
        "--store",
        s(&store),
        "--out",
        s(&ckpt),
        "--epochs",
        "1",
    ]));
    let merged = dir.path().join("merged");
    let held = FolderLock::acquire_beside(&merged).unwrap();
    refused(
        vita(&["store", "merge", s(&store), "--out", s(&merged)]),
        &["merged", &me],
    );
    assert!(!merged.exists());
    drop(held);
    let world = dir.path().join("world");
    let held = FolderLock::acquire_beside(&world).unwrap();
    refused(
        vita(&["synth", "--out", s(&world), "--train", "2", "--eval", "2"]),
        &["world", &me],
    );
    assert!(!world.exists());
    drop(held);
    // Nothing but the finished outputs beside them: no lock or temporary left over.
    let mut names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["ckpt", "store"]);
}

#[test]
fn training_refuses_bad_features_mixed_encoders_and_stops_when_it_diverges() {
    let dir = tempfile::tempdir().unwrap();
    for (name, bad) in [("nan", f32::NAN), ("inf", f32::INFINITY)] {
        let store = dir.path().join(name);
        library_store(&store, &encoder_json("a"), 4, Some(bad));
        let ckpt = dir.path().join(format!("ckpt-{name}"));
        let out = vita(&["train", "--store", s(&store), "--out", s(&ckpt)]);
        refused(out, &[s(&store), "trajectory 'traj0'", "NaN or infinite"]);
        assert!(!ckpt.join("model.safetensors").exists());
    }
    let a = dir.path().join("a");
    let b = dir.path().join("b");
    library_store(&a, &encoder_json("a"), 4, None);
    library_store(&b, &encoder_json("b"), 4, None);
    let ckpt = dir.path().join("ckpt-mixed");
    let out = vita(&[
        "train",
        "--store",
        s(&a),
        "--store",
        s(&b),
        "--out",
        s(&ckpt),
    ]);
    refused(out, &[s(&b), "another encoder", s(&a)]);
    assert!(!ckpt.join("model.safetensors").exists());
    // A step size that makes the loss blow up: an error naming the epoch, step and cause.
    for (part, field) in [("train", "inner_lr"), ("train", "lr")] {
        let config = dir.path().join(format!("{field}.json"));
        std::fs::write(&config, format!(r#"{{"{part}": {{"{field}": 1e30}}}}"#)).unwrap();
        let ckpt = dir.path().join(format!("ckpt-{field}"));
        let out = vita(&[
            "train",
            "--store",
            s(&a),
            "--out",
            s(&ckpt),
            "--config",
            s(&config),
            "--epochs",
            "3",
        ]);
        let err = refused(out, &["diverged at epoch", "step", "too high", field]);
        // What is kept is the last epoch that finished, with finite weights; nothing of the
        // diverged one.
        let epoch: u64 = err
            .split("diverged at epoch ")
            .nth(1)
            .unwrap()
            .split(',')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        if epoch == 1 {
            assert!(!ckpt.join("model.safetensors").exists(), "{field}: {err}");
        } else {
            let config: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(ckpt.join("config.json")).unwrap())
                    .unwrap();
            assert_eq!(
                config["epochs_done"].as_u64(),
                Some(epoch - 1),
                "{field}: {err}"
            );
            let weights = tch::Tensor::read_safetensors(ckpt.join("model.safetensors")).unwrap();
            for (name, t) in weights {
                assert!(t.isfinite().all().int64_value(&[]) == 1, "{field}: {name}");
            }
        }
        assert!(!files(&ckpt).iter().any(|f| f.contains(".tmp")), "{field}");
    }
}
