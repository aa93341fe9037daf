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
pub(crate) fn refused(out: Output, names: &[&str]) -> String {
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

/// Runs `vita encode --encoder ENCODER --bridge ROOT --out OUT EXTRA…`.
fn encode_into(encoder: &str, root: &str, out: &str, extra: &[&str]) -> Output {
    let mut args = vec![
        "encode",
        "--encoder",
        encoder,
        "--bridge",
        root,
        "--out",
        out,
    ];
    args.extend_from_slice(extra);
    vita(&args)
}

/// Runs `vita train --store STORE --out OUT EXTRA…`.
fn train_into(store: &str, out: &str, extra: &[&str]) -> Output {
    let mut args = vec!["train", "--store", store, "--out", out];
    args.extend_from_slice(extra);
    vita(&args)
}

/// Encodes `root` with the tiny encoder into `out`.
fn encode(root: &Path, out: &Path) {
    let encoder = common::encoder_dir("tiny");
    ok(encode_into(s(&encoder), s(root), s(out), &[]));
}

/// A store written through the library, of `n` expert trajectories of 6 frames, with the
/// encoder description `encoder_json` and `bad` put into one image feature of the first.
pub(crate) fn library_store(dir: &Path, encoder_json: &[u8], n: usize, bad: Option<f32>) {
    let d = 8;
    let spec = SourceSpec {
        kind: vita::crates::store::SourceKind::Manifest,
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
        // Unit rows, as the encoder writes them (the store's rule).
        for row in image.chunks_mut(d) {
            unit(row);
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
            lerobot: None,
        };
        let mut text: Vec<f32> = (0..d).map(|k| k as f32 / 8.0 - 0.4).collect();
        unit(&mut text);
        let features = TrajectoryFeatures {
            image_embeds: image,
            text_embeds: text,
            frames,
            dim: d,
        };
        w.add(entry, features).unwrap();
    }
    w.finish().unwrap();
    // The writer refuses such rows, so a damaged store is made by patching the shard.
    if let Some(x) = bad {
        patch_shard_value(dir, "traj0", 5, x);
    }
}

/// Overwrites value `index` of trajectory `id`'s `image_embeds` in the store's shard with
/// `x`, found through the safetensors header (8-byte length, JSON, data), as damage on disk
/// or a hand-made store would leave it.
pub(crate) fn patch_shard_value(store: &Path, id: &str, index: usize, x: f32) {
    let shards = store.join("shards");
    let shard = std::fs::read_dir(&shards)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let mut bytes = std::fs::read(&shard).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let begin = header[format!("{id}.image_embeds")]["data_offsets"][0]
        .as_u64()
        .unwrap() as usize;
    let at = 8 + n + begin + 4 * index;
    bytes[at..at + 4].copy_from_slice(&x.to_le_bytes());
    std::fs::write(&shard, bytes).unwrap();
}

/// Divides `row` by its L2 norm.
fn unit(row: &mut [f32]) {
    let n = row.iter().map(|x| x * x).sum::<f32>().sqrt();
    row.iter_mut().for_each(|x| *x /= n);
}

/// An `encoder.json` for [`library_store`]; `model` tells two encoders apart.
pub(crate) fn encoder_json(model: &str) -> Vec<u8> {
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
pub(crate) fn files(dir: &Path) -> Vec<String> {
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
    let out = ok(encode_into(s(&encoder), s(&root), s(&store), &[]));
    assert!(started.elapsed() < Duration::from_secs(60));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("1 skipped"), "{stderr}");
    let errors = std::fs::read_to_string(store.join("errors.jsonl")).unwrap();
    assert_eq!(errors.lines().count(), 1, "{errors}");
    assert!(errors.contains("traj1"), "{errors}");
    assert!(errors.contains("60000 × 60000"), "{errors}");
    // The file keeps the library's name of the setting; the terminal says the flag.
    assert!(errors.contains("`max_pixels`"), "{errors}");
    assert!(stderr.contains("--max-pixels"), "{stderr}");
    let held = vita::Store::open(&store).unwrap();
    assert_eq!(held.entries().len(), 2);
    assert!(held.entries().iter().all(|e| !e.id.contains("traj1")));
    // A resume with another --batch is told that embeddings depend on it.
    let out = ok(encode_into(
        s(&encoder),
        s(&root),
        s(&store),
        &["--batch", "4"],
    ));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("was begun with --batch 32 on cpu, this run uses --batch 4 on cpu"),
        "{stderr}"
    );
    // A limit below the real frames' 0.3 Mpixel refuses them all, naming the limit.
    let low = dir.path().join("low");
    let out = encode_into(
        s(&encoder),
        s(&root),
        s(&low),
        &["--max-pixels", "1000", "--strict"],
    );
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
    let second = encode_into(s(&encoder), s(&root), s(&store), &[]);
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
    ok(encode_into(s(&encoder), s(&root), s(&store), &[]));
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
    let out = train_into(s(&store), s(&ckpt), &["--epochs", "1"]);
    refused(out, &[s(&ckpt), &me]);
    assert!(!ckpt.join("config.json").exists());
    drop(held);
    ok(train_into(s(&store), s(&ckpt), &["--epochs", "1"]));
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
    for (name, bad, why) in [
        ("nan", f32::NAN, "NaN or infinite"),
        ("inf", f32::INFINITY, "NaN or infinite"),
        // One value patched: the row is no unit vector; `store check` and training say so.
        ("patched", 5.0, "image_embeds row 0 has norm"),
    ] {
        let store = dir.path().join(name);
        library_store(&store, &encoder_json("a"), 4, Some(bad));
        let out = vita(&["store", "check", s(&store)]);
        refused(out, &["traj0", why]);
        let ckpt = dir.path().join(format!("ckpt-{name}"));
        let out = train_into(s(&store), s(&ckpt), &[]);
        refused(out, &[s(&store), "trajectory 'traj0'", why]);
        // Evaluation names the data, rather than counting a method as diverged.
        let eval_out = dir.path().join(format!("eval-{name}"));
        let out = vita(&[
            "eval",
            "--method",
            "vlm-cl",
            "--store",
            s(&store),
            "--out",
            s(&eval_out),
        ]);
        refused(out, &[s(&store), "trajectory 'traj0'", why]);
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
        let out = train_into(s(&a), s(&ckpt), &["--config", s(&config), "--epochs", "3"]);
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

#[test]
fn unclear_inputs_get_messages_that_name_the_thing_and_what_to_do() {
    let dir = tempfile::tempdir().unwrap();
    let encoder = common::encoder_dir("tiny");
    let enc = s(&encoder);
    // A lang.txt in Latin-1 is no missing file.
    let root = dir.path().join("bridge");
    bridge(&root, 2, 3);
    std::fs::write(
        root.join("lab/pnp/raw/traj_group0/traj0/lang.txt"),
        b"put the caf\xe9 cup away\n",
    )
    .unwrap();
    // A symlink back up the tree: each trajectory is still found once.
    #[cfg(unix)]
    std::os::unix::fs::symlink("../..", root.join("lab/pnp/loop")).unwrap();
    let store = dir.path().join("store");
    ok(encode_into(enc, s(&root), s(&store), &[]));
    let errors = std::fs::read_to_string(store.join("errors.jsonl")).unwrap();
    assert!(
        errors.contains("lang.txt is not UTF-8 text (byte 11)"),
        "{errors}"
    );
    assert_eq!(errors.lines().count(), 1, "{errors}");
    assert_eq!(vita::Store::open(&store).unwrap().entries().len(), 1);
    // --bridge at a file.
    let lang = root.join("lab/pnp/raw/traj_group0/traj1/lang.txt");
    let out = dir.path().join("s2");
    refused(
        encode_into(enc, s(&lang), s(&out), &[]),
        &["lang.txt: is a file", "--bridge takes the folder"],
    );
    // Manifests: a byte-order mark is skipped; an array line and non-UTF-8 bytes are named
    // by line.
    let frames = root.join("lab/pnp/raw/traj_group0/traj1/images0");
    let line = format!(
        r#"{{"id": "a", "task": "open the drawer", "frames": "{}"}}"#,
        s(&frames)
    );
    let bom = dir.path().join("bom.jsonl");
    std::fs::write(&bom, format!("\u{feff}{line}\n")).unwrap();
    let out = dir.path().join("s3");
    ok(vita(&[
        "encode",
        "--encoder",
        enc,
        "--manifest",
        s(&bom),
        "--out",
        s(&out),
    ]));
    assert_eq!(vita::Store::open(&out).unwrap().entries().len(), 1);
    let array = dir.path().join("array.jsonl");
    std::fs::write(&array, format!("{line}\n[{line}]\n")).unwrap();
    refused(
        vita(&[
            "encode",
            "--encoder",
            enc,
            "--manifest",
            s(&array),
            "--out",
            s(&out),
        ]),
        &["array.jsonl:2", "one JSON object per line"],
    );
    let latin = dir.path().join("latin.jsonl");
    let mut bytes = format!("{line}\n").into_bytes();
    bytes.extend_from_slice(b"{\"id\": \"b\", \"task\": \"caf\xe9\"}\n");
    std::fs::write(&latin, bytes).unwrap();
    refused(
        vita(&[
            "encode",
            "--encoder",
            enc,
            "--manifest",
            s(&latin),
            "--out",
            s(&out),
        ]),
        &["latin.jsonl:2", "not UTF-8"],
    );
    // A truncated tower: libtorch's first line and what to do, no C++ stack; an encoder.json
    // that does not describe its towers: refused before a store exists.
    let cut = dir.path().join("cut");
    let wrong = dir.path().join("wrong");
    for copy in [&cut, &wrong] {
        std::fs::create_dir_all(copy).unwrap();
        for f in ["encoder.json", "image.pt", "text.pt", "tokenizer.json"] {
            std::fs::copy(encoder.join(f), copy.join(f)).unwrap();
        }
    }
    let tower = std::fs::read(encoder.join("image.pt")).unwrap();
    std::fs::write(cut.join("image.pt"), &tower[..tower.len() / 2]).unwrap();
    let json = std::fs::read_to_string(encoder.join("encoder.json")).unwrap();
    let mut config: serde_json::Value = serde_json::from_str(&json).unwrap();
    let dim = config["embed_dim"].as_u64().unwrap();
    config["embed_dim"] = serde_json::json!(dim + 16);
    std::fs::write(wrong.join("encoder.json"), config.to_string()).unwrap();
    for (copy, what) in [
        (&cut, "image.pt: TorchScript failed"),
        (&wrong, "the towers do not match it"),
    ] {
        let out = dir.path().join(format!(
            "store-{}",
            copy.file_name().unwrap().to_string_lossy()
        ));
        let err = refused(
            encode_into(s(copy), s(&root), s(&out), &[]),
            &[what, "export_openclip.py"],
        );
        assert!(!err.contains("frame #"), "{err}");
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(!out.exists());
    }
    // A scores CSV with two `score` columns.
    let csv = dir.path().join("two.csv");
    std::fs::write(&csv, "task,seed,score,score\na,0,0.5,0.6\n").unwrap();
    refused(
        vita(&["metrics", "iqm", "--input", s(&csv)]),
        &["two.csv:1", "column `score` twice"],
    );
    // A world of no trajectories.
    let world = dir.path().join("world");
    refused(
        vita(&["synth", "--out", s(&world), "--train", "0", "--eval", "0"]),
        &["--train and --eval are both 0"],
    );
    assert!(!world.exists());
}

#[test]
fn checkpoints_features_and_logs_that_went_wrong_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    library_store(&store, &encoder_json("a"), 4, None);
    let st = s(&store);
    // A run killed after its first epoch, maybe half-way through a later one: the resume
    // logs every step once (the killed epoch's lines are dropped and done again).
    let big = dir.path().join("big");
    library_store(&big, &encoder_json("a"), 32, None);
    let ckpt = dir.path().join("ckpt");
    let log = ckpt.join("train_log.jsonl");
    let train = |resume: bool| {
        let mut c = Command::new(common::vita_exe());
        c.args([
            "train",
            "--store",
            s(&big),
            "--out",
            s(&ckpt),
            "--epochs",
            "8",
        ]);
        if resume {
            c.arg("--resume");
        }
        c
    };
    let mut child = train(false)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(120);
    while !std::fs::read_to_string(&log).is_ok_and(|t| t.contains("\"epoch_done\":1")) {
        assert!(Instant::now() < deadline, "no epoch finished");
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    ok(train(true).output().unwrap());
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(&log)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let steps: Vec<u64> = lines.iter().filter_map(|v| v["step"].as_u64()).collect();
    let epochs: Vec<u64> = lines
        .iter()
        .filter_map(|v| v["epoch_done"].as_u64())
        .collect();
    assert_eq!(steps, (1..=steps.len() as u64).collect::<Vec<_>>());
    assert_eq!(epochs, (1..=8).collect::<Vec<_>>());
    assert_eq!(steps.len() % 8, 0);
    let ckpt = dir.path().join("small");
    ok(train_into(st, s(&ckpt), &["--epochs", "1"]));
    // A one-frame trajectory has no VOC (not 0); a blank task and --task with stored
    // features are refused.
    let one = dir.path().join("one.safetensors");
    let unit = 1.0 / 8f64.sqrt();
    let image = tch::Tensor::full([1, 8], unit, (tch::Kind::Float, tch::Device::Cpu));
    let text = tch::Tensor::full([8], unit, (tch::Kind::Float, tch::Device::Cpu));
    tch::Tensor::write_safetensors(&[("image_embeds", image), ("text_embeds", text)], &one)
        .unwrap();
    let out = ok(vita(&[
        "score",
        "--checkpoint",
        s(&ckpt),
        "--features",
        s(&one),
    ]));
    assert!(String::from_utf8_lossy(&out.stdout).contains("VOC n/a (one frame"));
    let out = ok(vita(&[
        "score",
        "--checkpoint",
        s(&ckpt),
        "--features",
        s(&one),
        "--format",
        "json",
    ]));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(json["voc"].is_null(), "{json}");
    refused(
        vita(&[
            "score",
            "--checkpoint",
            s(&ckpt),
            "--store",
            st,
            "--id",
            "traj0",
            "--task",
            "open it",
        ]),
        &["--task"],
    );
    let frames = dir.path();
    refused(
        vita(&[
            "score",
            "--method",
            "vlm-cl",
            "--frames",
            s(frames),
            "--task",
            " ",
            "--encoder",
            s(frames),
        ]),
        &["--task", "must not be empty"],
    );
    // A checkpoint with a tensor of another run, one with NaN weights, one without its
    // optimizer state on --resume.
    let weights = tch::Tensor::read_safetensors(ckpt.join("model.safetensors")).unwrap();
    let copy = |name: &str, tensors: &[(String, tch::Tensor)]| {
        let d = dir.path().join(name);
        std::fs::create_dir_all(&d).unwrap();
        for f in ["config.json", "optimizer.safetensors"] {
            std::fs::copy(ckpt.join(f), d.join(f)).unwrap();
        }
        let named: Vec<(&str, tch::Tensor)> = tensors
            .iter()
            .map(|(n, t)| (n.as_str(), t.shallow_clone()))
            .collect();
        tch::Tensor::write_safetensors(&named, d.join("model.safetensors")).unwrap();
        d
    };
    let mut renamed: Vec<(String, tch::Tensor)> = weights
        .iter()
        .map(|(n, t)| (n.clone(), t.shallow_clone()))
        .collect();
    let gone = renamed[0].0.clone();
    renamed[0].0 = "head.extra".to_string();
    let other = copy("other", &renamed);
    let mut poisoned: Vec<(String, tch::Tensor)> = weights
        .iter()
        .map(|(n, t)| (n.clone(), t.shallow_clone()))
        .collect();
    poisoned[1].1 = poisoned[1].1.full_like(f64::NAN);
    let nan = copy("nan", &poisoned);
    let score = |c: &Path| {
        vita(&[
            "score",
            "--checkpoint",
            s(c),
            "--store",
            st,
            "--id",
            "traj0",
        ])
    };
    refused(
        score(&other),
        &[
            "model.safetensors",
            &format!("lacks '{gone}'"),
            "holds 'head.extra'",
        ],
    );
    refused(
        score(&nan),
        &[
            "model.safetensors",
            &format!("tensor '{}'", poisoned[1].0),
            "NaN",
        ],
    );
    std::fs::remove_file(ckpt.join("optimizer.safetensors")).unwrap();
    refused(
        train_into(st, s(&ckpt), &["--epochs", "1", "--resume"]),
        &["optimizer.safetensors", "missing", "--resume needs"],
    );
    // A shard damaged after it was written blocks a rerun with the fix in the message.
    let encoder = common::encoder_dir("tiny");
    let root = dir.path().join("bridge");
    bridge(&root, 2, 3);
    let real = dir.path().join("real");
    encode(&root, &real);
    let shard = std::fs::read_dir(real.join("shards"))
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let bytes = std::fs::read(&shard).unwrap();
    std::fs::write(&shard, &bytes[..bytes.len() / 3]).unwrap();
    refused(
        encode_into(s(&encoder), s(&root), s(&real), &[]),
        &[s(&shard), "delete that file and run again"],
    );
}

#[test]
fn eval_says_which_data_is_expert_and_counts_diverged_trajectories() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    library_store(&store, &encoder_json("a"), 4, None);
    let st = s(&store);
    // A test-time step size that makes the fast weights blow up on every trajectory.
    let config = dir.path().join("config.json");
    std::fs::write(&config, r#"{"inner": {"lr": 1e30}}"#).unwrap();
    let ckpt = dir.path().join("ckpt");
    ok(train_into(
        st,
        s(&ckpt),
        &["--epochs", "1", "--config", s(&config)],
    ));
    let eval = |extra: &[&str]| {
        let out = dir.path().join("eval");
        let mut a = vec![
            "eval",
            "--method",
            s(&ckpt),
            "--method",
            "clock",
            "--store",
            st,
        ];
        a.extend_from_slice(&["--out", s(&out), "--bootstrap-reps", "100", "--no-ablation"]);
        a.extend_from_slice(extra);
        vita(&a)
    };
    let out = ok(eval(&[]));
    let printed = String::from_utf8_lossy(&out.stdout);
    assert!(printed.contains("datasets: lab expert (4)"), "{printed}");
    assert!(
        printed.contains("BinVOC: not made: no dataset is non-expert"),
        "{printed}"
    );
    assert!(
        printed.contains("note: vita on lab: 4 of 4 trajectories diverged"),
        "{printed}"
    );
    let err = refused(eval(&["--strict"]), &["diverged trajectories (--strict)"]);
    assert!(dir.path().join("eval/voc.json").is_file(), "{err}");
    // values.jsonl: every trajectory's per-frame values, NaN written as null.
    let text = std::fs::read_to_string(dir.path().join("eval/values.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines[0]["vita_version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(lines.len(), 1 + 2 * 4);
    for line in &lines[1..] {
        let values = line["values"].as_array().unwrap();
        assert_eq!(values.len(), 6);
        match line["method"].as_str().unwrap() {
            "clock" => {
                let want: Vec<f64> = (1..=6).map(|t| t as f64 / 6.0).collect();
                let got: Vec<f64> = values.iter().map(|v| v.as_f64().unwrap()).collect();
                assert!(
                    got.iter().zip(&want).all(|(a, b)| (a - b).abs() < 1e-12),
                    "{got:?}"
                );
                assert_eq!(line["voc"], 1.0);
            }
            "vita" => assert!(values.iter().any(|v| v.is_null()), "{line}"),
            other => panic!("method {other}"),
        }
    }
}

#[test]
fn score_takes_many_ids_of_a_store_in_one_call() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    library_store(&store, &encoder_json("a"), 4, None);
    let (st, ckpt) = (s(&store), dir.path().join("ckpt"));
    ok(train_into(st, s(&ckpt), &["--epochs", "1"]));
    let ck = s(&ckpt);
    let one = |id: &str| -> serde_json::Value {
        let out = ok(vita(&[
            "score",
            "--checkpoint",
            ck,
            "--store",
            st,
            "--id",
            id,
            "--format",
            "json",
        ]));
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let ids = ["traj2", "traj0", "traj3"];
    let mut args = vec![
        "score",
        "--checkpoint",
        ck,
        "--store",
        st,
        "--format",
        "json",
    ];
    for id in &ids {
        args.extend(["--id", id]);
    }
    let all: serde_json::Value = serde_json::from_slice(&ok(vita(&args)).stdout).unwrap();
    let all = all.as_array().unwrap();
    assert_eq!(all.len(), 3);
    for (got, id) in all.iter().zip(ids) {
        assert_eq!(got["values"], one(id)["values"], "{id}");
        assert!(got["input"].as_str().unwrap().ends_with(&format!("#{id}")));
    }
    args.truncate(args.len() - 6);
    args.extend(["--id", "traj1", "--id", "traj0"]);
    let pos = args.iter().position(|a| *a == "json").unwrap();
    args[pos] = "csv";
    let csv = String::from_utf8(ok(vita(&args)).stdout).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some("id,frame,value"));
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 12, "{csv}");
    assert!(
        rows[0].starts_with("traj1,0,") && rows[6].starts_with("traj0,0,"),
        "{csv}"
    );
    args[pos] = "text";
    let text = String::from_utf8(ok(vita(&args)).stdout).unwrap();
    assert!(
        text.starts_with("id") && text.contains("traj1") && text.contains("traj0"),
        "{text}"
    );
    // An id the store lacks is named before anything is scored.
    args.extend(["--id", "nope"]);
    refused(vita(&args), &["no trajectory 'nope'", st]);
}

#[test]
fn long_work_reports_its_progress_and_a_small_run_says_how_small() {
    let dir = tempfile::tempdir().unwrap();
    // The IQM bootstrap reports resamples (plain lines off a terminal), the last at the end.
    let csv = dir.path().join("scores.csv");
    std::fs::write(
        &csv,
        "task,seed,score\na,0,0.5\na,1,0.6\nb,0,0.4\nb,1,0.7\n",
    )
    .unwrap();
    let out = ok(vita(&[
        "metrics",
        "iqm",
        "--input",
        s(&csv),
        "--reps",
        "2000",
    ]));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("2000/2000 resamples ("), "{stderr}");
    assert!(stderr.contains("/s, recent "), "{stderr}");
    // VOC of a long trajectory: Kendall's tau in O(T log T), and a progress line in frames.
    let values: Vec<String> = (0..200_000u64)
        .map(|t| format!("{}", (t * 7919 % 100_003) as f64 / 100_003.0))
        .collect();
    let file = dir.path().join("long.json");
    std::fs::write(
        &file,
        format!(
            r#"{{"trajectories": [{{"id": "long", "values": [{}]}}]}}"#,
            values.join(",")
        ),
    )
    .unwrap();
    let out = ok(vita(&[
        "metrics",
        "voc",
        "--input",
        s(&file),
        "--format",
        "json",
    ]));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("200000/200000 frames ("), "{stderr}");
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(
        report["trajectories"][0]["kendall"].as_f64().unwrap().abs() < 0.05,
        "{report}"
    );
    // Training says how many optimizer steps it will take, and that a few are few.
    let store = dir.path().join("store");
    library_store(&store, &encoder_json("a"), 4, None);
    let train = |name: &str, config: &str| {
        let cfg = dir.path().join(format!("{name}.json"));
        std::fs::write(&cfg, config).unwrap();
        let ckpt = dir.path().join(name);
        let out = ok(train_into(
            s(&store),
            s(&ckpt),
            &["--epochs", "2", "--config", s(&cfg)],
        ));
        (ckpt, String::from_utf8_lossy(&out.stderr).into_owned())
    };
    let (six, stderr) = train("six", r#"{"train": {"sampler": {"window_len": 6}}}"#);
    assert!(
        stderr.contains("4 trajectories: 2 epochs × 1 optimizer steps = 2 steps"),
        "{stderr}"
    );
    assert!(
        !stderr.contains("longer than every training trajectory"),
        "{stderr}"
    );
    assert!(stderr.contains("note: only 2 optimizer steps"), "{stderr}");
    // The validation line warns when the values barely vary, exactly when the logged
    // spread is under 0.02.
    let ckpt = dir.path().join("val");
    let out = ok(train_into(
        s(&store),
        s(&ckpt),
        &["--epochs", "1", "--val-store", s(&store)],
    ));
    let stderr = String::from_utf8_lossy(&out.stderr);
    let log = std::fs::read_to_string(ckpt.join("train_log.jsonl")).unwrap();
    let epoch: serde_json::Value = log
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .find(|v| v["epoch_done"] == 1)
        .unwrap();
    let spread = epoch["val_value_spread"].as_f64().unwrap();
    assert!(spread >= 0.0);
    assert_eq!(
        stderr.contains("the head is still near-constant"),
        spread < 0.02,
        "spread {spread}: {stderr}"
    );
    // A window longer than every trajectory is the whole trajectory, as a window of its
    // length is: the same weights (the batch is padded to its longest window).
    // The run says so, rather than recording 1000 as if it changed the training.
    let (long, stderr) = train("long", r#"{"train": {"sampler": {"window_len": 1000}}}"#);
    assert!(
        stderr.contains("train.sampler.window_len 1000 is longer than every training trajectory (the longest has 6 frames)"),
        "{stderr}"
    );
    let weights = |d: &Path| {
        let mut w = tch::Tensor::read_safetensors(d.join("model.safetensors")).unwrap();
        w.sort_by(|a, b| a.0.cmp(&b.0));
        w
    };
    for ((n, a), (m, b)) in weights(&six).into_iter().zip(weights(&long)) {
        assert_eq!(n, m);
        assert!(a.equal(&b), "{n}");
    }
}
