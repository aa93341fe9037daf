//! `vita encode` and `vita store` end to end, with the tiny encoder on datasets made here.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use vita::Store;
use vita_tests::{self as common, ok, s, vita};

/// Copies of the encoder fixtures' images as BridgeData frames, in an order set by `seed`.
fn frames(dir: &Path, n: usize, seed: usize) {
    let images = ["bridge_640x480.jpg", "small_100x80.jpg"];
    std::fs::create_dir_all(dir).unwrap();
    for t in 0..n {
        let src = common::fixture("images").join(images[(t + seed) % 2]);
        std::fs::copy(src, dir.join(format!("im_{t}.jpg"))).unwrap();
    }
}

/// A BridgeData tree: `n` good trajectories in `toykitchen`, 2 scripted ones, one without
/// lang.txt and one with a zero-byte frame.
fn bridge(root: &Path, n: usize) {
    for i in 0..n {
        let t = root.join(format!(
            "toykitchen/pnp/raw/traj_group{}/traj{}",
            i / 10,
            i % 10
        ));
        frames(&t.join("images0"), 3 + i % 3, i);
        std::fs::write(
            t.join("lang.txt"),
            format!("put object {} in the bowl\nconfidence: 1\n", i % 4),
        )
        .unwrap();
    }
    for i in 0..2 {
        let t = root.join(format!("scripted_6_18/pnp/raw/traj_group0/traj{i}"));
        frames(&t.join("images0"), 4, i);
        std::fs::write(t.join("lang.txt"), "pick up the spoon").unwrap();
    }
    let t = root.join("toykitchen/pnp/raw/traj_group9/traj0");
    frames(&t.join("images0"), 3, 0);
    let t = root.join("toykitchen/pnp/raw/traj_group9/traj1");
    frames(&t.join("images0"), 3, 0);
    std::fs::write(t.join("lang.txt"), "wipe the table").unwrap();
    std::fs::write(t.join("images0/im_1.jpg"), b"").unwrap();
}

fn features_by_id(store: &Path) -> Vec<(String, Vec<f32>, Vec<f32>)> {
    let store = Store::open(store).unwrap();
    let mut all: Vec<_> = store
        .load_all()
        .unwrap()
        .into_iter()
        .map(|(e, f)| (e.id, f.image_embeds, f.text_embeds))
        .collect();
    all.sort_by(|a, b| a.0.cmp(&b.0));
    all
}

#[test]
fn encodes_bridge_records_errors_and_resumes() {
    let encoder = common::encoder_dir("tiny");
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("bridge");
    bridge(&root, 5);
    let store = dir.path().join("store");
    let out = ok(vita(&[
        "encode",
        "--encoder",
        s(&encoder),
        "--bridge",
        s(&root),
        "--out",
        s(&store),
    ]));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("lang.txt") && stderr.contains("im_1.jpg"),
        "{stderr}"
    );

    let opened = Store::open(&store).unwrap();
    let report = opened.check().unwrap();
    assert_eq!(report.trajectories, 7);
    assert_eq!(report.datasets, ["scripted_6_18", "toykitchen"]);
    let scripted = opened
        .entries()
        .iter()
        .find(|e| e.dataset == "scripted_6_18")
        .unwrap();
    assert!(!scripted.expert);
    let first = opened
        .entry("toykitchen/pnp/raw/traj_group0/traj0")
        .unwrap();
    assert_eq!(
        (first.frames, first.task.as_str()),
        (3, "put object 0 in the bowl")
    );
    let f = opened.features(first).unwrap();
    assert_eq!(f.dim, 64);
    for row in f.image_embeds.chunks(64).chain([f.text_embeds.as_slice()]) {
        let norm: f32 = row.iter().map(|v| v * v).sum::<f32>().sqrt();
        assert!((norm - 1.0).abs() < 1e-4, "{norm}");
    }
    // Frames 0 and 2 are the same image: same embedding.
    assert_eq!(f.image_embeds[..64], f.image_embeds[128..192]);
    let errors = std::fs::read_to_string(store.join("errors.jsonl")).unwrap();
    assert_eq!(errors.lines().count(), 2, "{errors}");
    assert!(
        errors.contains("lang.txt") && errors.contains("empty"),
        "{errors}"
    );
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(store.join("store.json")).unwrap()).unwrap();
    assert_eq!(meta["encoder"]["model"], "vita-tiny");
    assert_eq!(meta["vita_version"], env!("CARGO_PKG_VERSION"));

    // A rerun skips what is done and changes nothing.
    let before = features_by_id(&store);
    let out = ok(vita(&[
        "encode",
        "--encoder",
        s(&encoder),
        "--bridge",
        s(&root),
        "--out",
        s(&store),
    ]));
    assert!(String::from_utf8_lossy(&out.stderr).contains("7 trajectories already encoded"));
    assert_eq!(features_by_id(&store), before);

    // --strict turns skipped trajectories into exit status 1.
    let out = vita(&[
        "encode",
        "--encoder",
        s(&encoder),
        "--bridge",
        s(&root),
        "--out",
        s(&store),
        "--strict",
    ]);
    assert_eq!(out.status.code(), Some(1));
    // Other settings on the same store are refused.
    let out = vita(&[
        "encode",
        "--encoder",
        s(&encoder),
        "--bridge",
        s(&root),
        "--out",
        s(&store),
        "--stride",
        "2",
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("another --out"));

    let out = ok(vita(&["store", "check", s(&store), "--format", "json"]));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(
        (report["valid"].as_bool(), report["trajectories"].as_u64()),
        (Some(true), Some(7))
    );
}

#[test]
fn survives_kill_9_at_any_moment() {
    let encoder = common::encoder_dir("tiny");
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("bridge");
    bridge(&root, 30);
    let clean = dir.path().join("clean");
    let args = |out: &Path| -> Vec<String> {
        [
            "encode",
            "--encoder",
            s(&encoder),
            "--bridge",
            s(&root),
            "--out",
            s(out),
            "--shard-trajectories",
            "3",
        ]
        .map(String::from)
        .to_vec()
    };
    ok(Command::new(common::vita_exe())
        .args(args(&clean))
        .output()
        .unwrap());
    let want = features_by_id(&clean);
    assert_eq!(want.len(), 32);

    let crashed = dir.path().join("crashed");
    for delay_ms in [150, 400, 700, 1000, 1300] {
        let mut child = Command::new(common::vita_exe())
            .args(args(&crashed))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(delay_ms));
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
    }
    ok(Command::new(common::vita_exe())
        .args(args(&crashed))
        .output()
        .unwrap());
    ok(vita(&["store", "check", s(&crashed)]));
    let got = features_by_id(&crashed);
    assert_eq!(got.len(), want.len());
    for ((id_a, img_a, txt_a), (id_b, img_b, txt_b)) in got.iter().zip(&want) {
        assert_eq!(id_a, id_b);
        let close = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-5);
        assert!(close(img_a, img_b) && close(txt_a, txt_b), "{id_a}");
    }
    let leftovers: Vec<PathBuf> = std::fs::read_dir(crashed.join("shards"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.file_name().unwrap().to_string_lossy().starts_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[test]
fn overlapped_decoding_writes_the_same_store() {
    let encoder = common::encoder_dir("tiny");
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("bridge");
    bridge(&root, 12);
    let encode = |overlap: &str| {
        let out = dir.path().join(format!("store-{overlap}"));
        let run = ok(vita(&[
            "encode",
            "--encoder",
            s(&encoder),
            "--bridge",
            s(&root),
            "--out",
            s(&out),
            "--shard-trajectories",
            "2",
            "--batch",
            "2",
            "--overlap",
            overlap,
        ]));
        assert!(
            String::from_utf8_lossy(&run.stderr)
                .contains("14 trajectories (14 added now, 2 skipped"),
            "{}",
            String::from_utf8_lossy(&run.stderr)
        );
        out
    };
    let (off, on) = (encode("off"), encode("on"));
    let read = |store: &Path, file: &str| std::fs::read_to_string(store.join(file)).unwrap();
    // The same trajectories, in the same order and shards, with the same skips and bits.
    assert_eq!(read(&on, "manifest.jsonl"), read(&off, "manifest.jsonl"));
    assert_eq!(read(&on, "errors.jsonl"), read(&off, "errors.jsonl"));
    assert_eq!(features_by_id(&on), features_by_id(&off));
    let out = vita(&[
        "encode",
        "--encoder",
        s(&encoder),
        "--bridge",
        s(&root),
        "--out",
        s(&on),
        "--overlap",
        "sometimes",
    ]);
    common::fails(out, "expected auto, on or off");
}

#[test]
fn job_array_parts_merge_into_the_whole() {
    let encoder = common::encoder_dir("tiny");
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("bridge");
    bridge(&root, 6);
    let whole = dir.path().join("whole");
    ok(vita(&[
        "encode",
        "--encoder",
        s(&encoder),
        "--bridge",
        s(&root),
        "--out",
        s(&whole),
    ]));
    let mut parts = Vec::new();
    for i in 0..3 {
        let part = dir.path().join(format!("part{i}"));
        ok(vita(&[
            "encode",
            "--encoder",
            s(&encoder),
            "--bridge",
            s(&root),
            "--out",
            s(&part),
            "--shard",
            &format!("{i}/3"),
        ]));
        parts.push(part);
    }
    let merged = dir.path().join("merged");
    let mut args = vec!["store", "merge", "--out", s(&merged)];
    args.extend(parts.iter().map(|p| s(p)));
    ok(vita(&args));
    ok(vita(&["store", "check", s(&merged)]));
    assert_eq!(features_by_id(&merged), features_by_id(&whole));
    let out = vita(&[
        "encode",
        "--encoder",
        s(&encoder),
        "--bridge",
        s(&root),
        "--out",
        s(&whole),
        "--shard",
        "3/3",
    ]);
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("--shard 3/3"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn encodes_a_manifest_with_frames_and_videos() {
    let encoder = common::encoder_dir("tiny");
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    frames(&d.join("ep0"), 4, 0);
    let ffmpeg = common::ffmpeg();
    common::make_video(&ffmpeg, &d.join("clip.mp4"), 9);
    std::fs::write(d.join("bad.mp4"), b"not a video").unwrap();
    std::fs::write(
        d.join("mine.jsonl"),
        concat!(
            r#"{"id": "ep0", "task": "open the drawer", "frames": "ep0", "split": "val"}"#,
            "\n",
            r#"{"id": "vid", "task": "wipe the table", "video": "clip.mp4", "expert": false}"#,
            "\n",
            r#"{"id": "bad", "task": "wipe the table", "video": "bad.mp4"}"#,
            "\n",
        ),
    )
    .unwrap();
    let store = d.join("store");
    let out = Command::new(common::vita_exe())
        .args([
            "encode",
            "--encoder",
            s(&encoder),
            "--manifest",
            s(&d.join("mine.jsonl")),
            "--out",
            s(&store),
            "--stride",
            "2",
        ])
        .env("VITA_FFMPEG", &ffmpeg)
        .output()
        .unwrap();
    let out = ok(out);
    assert!(String::from_utf8_lossy(&out.stderr).contains("bad.mp4"));
    let opened = Store::open(&store).unwrap();
    assert_eq!(opened.check().unwrap().trajectories, 2);
    let ep0 = opened.entry("ep0").unwrap();
    assert_eq!(
        (ep0.frames, ep0.split.as_deref(), ep0.dataset.as_str()),
        (2, Some("val"), "mine")
    );
    let vid = opened.entry("vid").unwrap();
    assert_eq!((vid.frames, vid.expert), (5, false)); // frames 0, 2, 4, 6, 8
    let errors = std::fs::read_to_string(store.join("errors.jsonl")).unwrap();
    assert!(
        errors.contains("bad.mp4") && errors.contains("ffmpeg cannot decode"),
        "{errors}"
    );

    // `vita score --video` decodes and encodes the same frames as the store holds.
    let feats = opened.features(vid).unwrap();
    let want = vita::crates::baselines::vlm_cl(&feats.image_embeds, &feats.text_embeds);
    let out = ok(Command::new(common::vita_exe())
        .args([
            "score",
            "--method",
            "vlm-cl",
            "--video",
            s(&d.join("clip.mp4")),
        ])
        .args(["--task", "wipe the table", "--encoder", s(&encoder)])
        .args(["--stride", "2", "--format", "json"])
        .env("VITA_FFMPEG", &ffmpeg)
        .output()
        .unwrap());
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let got: Vec<f64> = report["values"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(got.len(), want.len());
    assert!(
        got.iter().zip(&want).all(|(a, b)| (a - b).abs() < 1e-5),
        "{got:?} vs {want:?}"
    );
    let out = Command::new(common::vita_exe())
        .args([
            "score",
            "--method",
            "vlm-cl",
            "--video",
            s(&d.join("bad.mp4")),
        ])
        .args(["--task", "wipe the table", "--encoder", s(&encoder)])
        .env("VITA_FFMPEG", &ffmpeg)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("bad.mp4"));
}

#[test]
fn missing_encoder_says_what_to_run() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("bridge");
    bridge(&root, 1);
    let out = vita(&[
        "encode",
        "--encoder",
        s(&dir.path().join("none")),
        "--bridge",
        s(&root),
        "--out",
        s(&dir.path().join("o")),
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("export_openclip.py") && err.lines().count() == 1,
        "{err}"
    );
    let out = vita(&["store", "check", s(dir.path())]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no store.json"));
}

#[test]
fn train_then_score_and_bad_features() {
    let encoder = common::encoder_dir("tiny");
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("bridge");
    bridge(&root, 6);
    let store = dir.path().join("store");
    ok(vita(&[
        "encode",
        "--encoder",
        s(&encoder),
        "--bridge",
        s(&root),
        "--out",
        s(&store),
    ]));
    let ckpt = dir.path().join("ckpt");
    let out = ok(vita(&[
        "train",
        "--store",
        s(&store),
        "--out",
        s(&ckpt),
        "--epochs",
        "2",
        "--seed",
        "3",
        "--val-store",
        s(&store),
    ]));
    assert!(String::from_utf8_lossy(&out.stderr).contains("validation VOC"));
    for f in [
        "model.safetensors",
        "optimizer.safetensors",
        "config.json",
        "train_log.jsonl",
    ] {
        assert!(ckpt.join(f).is_file(), "{f}");
    }
    let cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(ckpt.join("config.json")).unwrap()).unwrap();
    assert_eq!(
        (cfg["epochs_done"].as_u64(), cfg["train"]["seed"].as_u64()),
        (Some(2), Some(3))
    );
    assert_eq!(
        cfg["data"][0]["trajectories"], 6,
        "expert trajectories only"
    );
    // Rerunning a finished run needs --resume; with it, there is nothing left to do.
    assert_eq!(
        vita(&[
            "train",
            "--store",
            s(&store),
            "--out",
            s(&ckpt),
            "--epochs",
            "2",
            "--seed",
            "3"
        ])
        .status
        .code(),
        Some(1)
    );
    ok(vita(&[
        "train",
        "--store",
        s(&store),
        "--out",
        s(&ckpt),
        "--epochs",
        "2",
        "--seed",
        "3",
        "--resume",
        "--val-store",
        s(&store),
    ]));

    let id = "toykitchen/pnp/raw/traj_group0/traj1";
    let out = ok(vita(&[
        "score",
        "--checkpoint",
        s(&ckpt),
        "--store",
        s(&store),
        "--id",
        id,
        "--format",
        "json",
    ]));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let values = report["values"].as_array().unwrap();
    assert_eq!(values.len(), 4);
    assert!(values
        .iter()
        .all(|v| v.as_f64().is_some_and(|v| v > 0.0 && v < 1.0)));
    let out = ok(vita(&[
        "score",
        "--checkpoint",
        s(&ckpt),
        "--store",
        s(&store),
        "--id",
        id,
        "--format",
        "csv",
        "--mode",
        "frozen",
    ]));
    assert!(String::from_utf8_lossy(&out.stdout).starts_with("frame,value\n0,"));

    // Frames encoded on the fly equal the stored features' scores.
    let folder = root.join(id).join("images0");
    let out = ok(vita(&[
        "score",
        "--checkpoint",
        s(&ckpt),
        "--frames",
        s(&folder),
        "--task",
        "put object 1 in the bowl",
        "--encoder",
        s(&encoder),
        "--format",
        "json",
    ]));
    let on_the_fly: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let close = on_the_fly["values"]
        .as_array()
        .unwrap()
        .iter()
        .zip(values)
        .all(|(a, b)| (a.as_f64().unwrap() - b.as_f64().unwrap()).abs() < 1e-5);
    assert!(close, "{on_the_fly} vs {report}");

    // Features files: right, wrong width, NaN, empty, not unit vectors, missing. `fill`
    // scales unit rows (1 / sqrt(d) in every column).
    let feats = |name: &str, t: i64, d: i64, fill: f32| {
        let path = dir.path().join(name);
        let unit = 1.0 / (d as f64).sqrt();
        let image = tch::Tensor::full(
            [t, d],
            fill as f64 * unit,
            (tch::Kind::Float, tch::Device::Cpu),
        );
        let text = tch::Tensor::full([d], unit, (tch::Kind::Float, tch::Device::Cpu));
        tch::Tensor::write_safetensors(&[("image_embeds", image), ("text_embeds", text)], &path)
            .unwrap();
        path
    };
    ok(vita(&[
        "score",
        "--checkpoint",
        s(&ckpt),
        "--features",
        s(&feats("ok.safetensors", 5, 64, 1.0)),
    ]));
    for (file, what) in [
        (feats("wide.safetensors", 5, 32, 1.0), "vita needs 64"),
        (feats("nan.safetensors", 5, 64, f32::NAN), "NaN"),
        (feats("empty.safetensors", 0, 64, 1.0), "no frames"),
        (
            feats("raw.safetensors", 5, 64, 3.0),
            "row 0 has norm 3.0000",
        ),
        (dir.path().join("missing.safetensors"), "no such file"),
    ] {
        let out = vita(&["score", "--checkpoint", s(&ckpt), "--features", s(&file)]);
        assert_eq!(out.status.code(), Some(1), "{}", file.display());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(file.file_name().unwrap().to_str().unwrap()) && err.contains(what),
            "{err}"
        );
    }
}

#[test]
fn the_synthetic_world_goes_through_the_bridge_reader() {
    let encoder = common::encoder_dir("tiny");
    let dir = tempfile::tempdir().unwrap();
    let world = dir.path().join("world");
    ok(vita(&[
        "synth",
        "--out",
        s(&world),
        "--train",
        "4",
        "--eval",
        "2",
        "--seed",
        "1",
    ]));
    let again = ok(vita(&[
        "synth",
        "--out",
        s(&world),
        "--train",
        "4",
        "--eval",
        "2",
        "--seed",
        "1",
    ]));
    assert!(String::from_utf8_lossy(&again.stderr).contains("already holds"));
    let store = dir.path().join("store");
    ok(vita(&[
        "encode",
        "--encoder",
        s(&encoder),
        "--bridge",
        s(&world),
        "--out",
        s(&store),
        "--strict",
    ]));
    let opened = Store::open(&store).unwrap();
    let report = opened.check().unwrap();
    assert_eq!(report.trajectories, 4 + 8 * 2);
    let mut want = vita_synth_datasets();
    want.sort();
    assert_eq!(report.datasets, want);
    for e in opened.entries() {
        assert_eq!(e.expert, !e.dataset.starts_with("scripted"), "{}", e.id);
    }
    // The world's manifest gives the same frames with their splits.
    let split_store = dir.path().join("split-store");
    ok(vita(&[
        "encode",
        "--encoder",
        s(&encoder),
        "--manifest",
        s(&world.join("manifest.jsonl")),
        "--out",
        s(&split_store),
        "--strict",
    ]));
    let split = Store::open(&split_store).unwrap();
    assert_eq!(split.entries().len(), 4 + 8 * 2);
    for e in split.entries() {
        let want = match e.dataset.as_str() {
            "synth_train" => "train",
            "synth_val" => "val",
            _ => "test",
        };
        assert_eq!(e.split.as_deref(), Some(want), "{}", e.id);
        let (dataset, traj) = e.id.split_once('/').unwrap();
        let bridge = opened
            .entry(&format!("{dataset}/raw/traj_group0/{traj}"))
            .unwrap_or_else(|| panic!("{}", e.id));
        assert_eq!(e.expert, bridge.expert);
        let (a, b) = (split.features(e).unwrap(), opened.features(bridge).unwrap());
        assert_eq!(a.image_embeds, b.image_embeds, "{}", e.id);
        assert_eq!(a.text_embeds, b.text_embeds, "{}", e.id);
    }
}

fn vita_synth_datasets() -> Vec<String> {
    [
        "synth_train",
        "synth_test_id",
        "synth_env_shift",
        "synth_new_tasks",
        "synth_embodiment",
        "synth_both_shifts",
        "scripted_synth_pnp",
        "synth_val",
        "synth_revisit",
    ]
    .map(String::from)
    .to_vec()
}

#[test]
fn encodes_in_the_precision_asked_records_it_and_keeps_a_store_to_one() {
    let encoder = common::encoder_dir("tiny-precisions");
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("bridge");
    bridge(&root, 3);
    let encode = |out: &Path, extra: &[&str]| {
        let mut args = vec!["encode", "--encoder", s(&encoder), "--bridge", s(&root)];
        args.extend(["--out", s(out)]);
        args.extend(extra);
        vita(&args)
    };
    let fp32 = dir.path().join("fp32");
    let int8 = dir.path().join("int8");
    let said = |out: std::process::Output| String::from_utf8_lossy(&ok(out).stderr).to_string();
    assert!(!said(encode(&fp32, &[])).contains("quantized"));
    // libtorch's own deprecation warning at the int8 load comes with a note on what it means.
    let note = said(encode(&int8, &["--precision", "int8"]));
    assert!(
        note.contains("the 2.13 this build links runs the int8 tower"),
        "{note}"
    );
    let compute = |store: &Path| Store::open(store).unwrap().meta().compute.clone().unwrap();
    assert_eq!(compute(&fp32).precision, vita::Precision::Fp32);
    assert_eq!(compute(&int8).precision, vita::Precision::Int8);
    // fp32 stores keep the store.json of before (no precision field).
    let json = std::fs::read_to_string(fp32.join("store.json")).unwrap();
    assert!(!json.contains("\"precision\""), "{json}");
    // The same frames: int8 within its bar of fp32, and not fp32 itself.
    let (a, b) = (features_by_id(&fp32), features_by_id(&int8));
    assert_eq!(a.len(), b.len());
    let mut worst: f64 = 1.0;
    for ((id, fa, ta), (_, fb, tb)) in a.iter().zip(&b) {
        assert_eq!(ta, tb, "{id}: the text tower is fp32 in both");
        for (x, y) in fa.chunks(64).zip(fb.chunks(64)) {
            let dot: f64 = x
                .iter()
                .zip(y)
                .map(|(p, q)| f64::from(*p) * f64::from(*q))
                .sum();
            worst = worst.min(dot); // both L2-normalized
        }
    }
    assert!(
        (0.995..1.0).contains(&worst),
        "worst cosine int8 vs fp32: {worst}"
    );
    // A checkpoint trained on fp32 features says so when it scores int8 ones.
    let ckpt = dir.path().join("ckpt");
    ok(vita(&[
        "train",
        "--store",
        s(&fp32),
        "--out",
        s(&ckpt),
        "--epochs",
        "1",
    ]));
    let score = |store: &Path| {
        let out = ok(vita(&[
            "score",
            "--checkpoint",
            s(&ckpt),
            "--store",
            s(store),
            "--id",
            &a[0].0,
        ]));
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let note = score(&int8);
    assert!(
        note.contains("trained on fp32 features") && note.contains("these are int8"),
        "{note}"
    );
    assert!(!score(&fp32).contains("trained on"));
    let eval = vita(&[
        "eval",
        "--method",
        s(&ckpt),
        "--store",
        s(&int8),
        "--out",
        s(&dir.path().join("eval")),
        "--no-ablation",
    ]);
    let err = String::from_utf8_lossy(&ok(eval).stderr).into_owned();
    assert!(err.contains("trained on fp32 features"), "{err}");
    // A resume in another precision is refused, naming the first.
    common::fails(encode(&int8, &[]), "begun with --precision int8");
    // auto resumes a store in the precision it was begun with (a new measurement could differ).
    let err =
        String::from_utf8_lossy(&ok(encode(&int8, &["--precision", "auto"])).stderr).into_owned();
    assert!(
        err.contains("precision int8 (auto: the store was begun with it)"),
        "{err}"
    );
    // auto says what it chose and why.
    let auto = dir.path().join("auto");
    let out = ok(encode(&auto, &["--precision", "auto"]));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("precision ") && err.contains("auto: "),
        "{err}"
    );
    // A folder without the tower asked for says how to export it.
    let plain = common::encoder_dir("tiny");
    let out = vita(&[
        "encode",
        "--encoder",
        s(&plain),
        "--bridge",
        s(&root),
        "--out",
        s(&dir.path().join("none")),
        "--precision",
        "bf16",
    ]);
    common::fails(out, "no bf16 image tower");
    common::fails(
        encode(&dir.path().join("bad"), &["--precision", "fp16"]),
        "expected fp32, bf16, int8 or auto",
    );
}
