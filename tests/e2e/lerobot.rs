//! LeRobot datasets end to end: datasets of both layouts (v3.0: many episodes per Parquet and
//! MP4 file, AV1; v2.1: one of each per episode, H.264; and cameras stored as pictures in the
//! tables) built here by
//! scripts/lerobot/make_dataset.py, encoded with `vita encode --lerobot`, scored and relabelled
//! into Parquet tables keyed like the dataset, the README's join example run on the result,
//! an interrupted run resumed, and damaged datasets named.

use std::path::{Path, PathBuf};

use serde_json::Value;
use vita::Store;
use vita_tests::{self as common, fails, ok, s, vita};

use crate::eval::shared_checkpoint;

/// Builds a dataset with the fixture script; returns its `expected/expected.json`.
fn make(dir: &Path, args: &[&str]) -> Value {
    let script = common::root().join("scripts/lerobot/make_dataset.py");
    let out = std::process::Command::new(common::python())
        .arg(&script)
        .arg("--out")
        .arg(dir)
        .args(args)
        .env("VITA_FFMPEG", common::ffmpeg())
        .output()
        .expect("run scripts/lerobot/make_dataset.py");
    assert!(
        out.status.success(),
        "make_dataset.py {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(dir.join("expected/expected.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// `vita encode` of `input` (`--lerobot DIR` or `--manifest FILE`) into `store` with the
/// tiny encoder, ffmpeg from the venv.
fn encode(kind: &str, input: &Path, store: &Path, extra: &[&str]) -> std::process::Output {
    let encoder = common::encoder_dir("tiny");
    let mut args = vec![
        "encode",
        "--encoder",
        s(&encoder),
        kind,
        s(input),
        "--out",
        s(store),
    ];
    args.extend(extra);
    std::process::Command::new(common::vita_exe())
        .args(&args)
        .env("VITA_FFMPEG", common::ffmpeg())
        .output()
        .expect("run vita")
}

/// Every trajectory's `[T, D]` embeddings by id.
fn embeddings(store: &Path) -> Vec<(vita::crates::store::ManifestEntry, Vec<Vec<f32>>)> {
    let store = Store::open(store).unwrap();
    let mut all: Vec<_> = store
        .load_all()
        .unwrap()
        .into_iter()
        .map(|(e, f)| {
            let rows = f.image_embeds.chunks(f.dim).map(<[f32]>::to_vec).collect();
            (e, rows)
        })
        .collect();
    all.sort_by(|a, b| a.0.id.cmp(&b.0.id));
    all
}

fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Checks a store encoded from `dataset` against what the script wrote: one trajectory per
/// episode with its length, task, indices; and every frame's embedding nearest to the
/// embedding of its own source PNG among all frames of the dataset (a frame off by one, or
/// from another episode, would be nearest to another).
fn check_store(dataset: &Path, expected: &Value, store: &Path) {
    let name = dataset.file_name().unwrap().to_str().unwrap();
    let pngs = dataset.parent().unwrap().join(format!("{name}-png"));
    ok(encode(
        "--manifest",
        &dataset.join("expected/manifest.jsonl"),
        &pngs,
        &[],
    ));
    let sources = embeddings(&pngs);
    let decoded = embeddings(store);
    let episodes = expected["episodes"].as_array().unwrap();
    assert_eq!(decoded.len(), episodes.len());
    let all_sources: Vec<(usize, usize, &Vec<f32>)> = sources
        .iter()
        .enumerate()
        .flat_map(|(e, (_, rows))| rows.iter().enumerate().map(move |(k, r)| (e, k, r)))
        .collect();
    for ((entry, rows), want) in decoded.iter().zip(episodes) {
        let e = want["episode_index"].as_u64().unwrap() as usize;
        assert_eq!(entry.id, format!("{name}/episode_{e:06}"));
        assert_eq!(entry.dataset, name);
        assert_eq!(entry.frames, want["length"].as_u64().unwrap() as usize);
        assert_eq!(entry.task, want["task"].as_str().unwrap());
        assert_eq!(entry.split.as_deref(), Some("train"));
        let l = entry
            .lerobot
            .as_ref()
            .expect("the episode's place in the dataset");
        assert_eq!(l.episode_index, e as i64);
        assert_eq!(l.task_index, want["task_index"].as_i64().unwrap());
        assert_eq!(l.index, want["from_index"].as_i64().unwrap());
        for (k, row) in rows.iter().enumerate() {
            let best = all_sources
                .iter()
                .max_by(|a, b| dot(row, a.2).total_cmp(&dot(row, b.2)))
                .unwrap();
            assert_eq!(
                (best.0, best.1),
                (e, k),
                "{}: frame {k} looks most like frame {} of episode {}",
                entry.id,
                best.1,
                best.0
            );
        }
    }
}

#[test]
fn lerobot_datasets_of_both_versions_encode_episode_by_episode() {
    let dir = tempfile::tempdir().unwrap();
    // v3.0: AV1 (LeRobot's default), two cameras, two episodes per data and video file.
    let v3 = dir.path().join("v3");
    let want = make(
        &v3,
        &[
            "--version",
            "v3.0",
            "--lengths",
            "5,4,6",
            "--cameras",
            "top,wrist",
        ],
    );
    fails(
        encode("--lerobot", &v3, &dir.path().join("none"), &[]),
        "2 cameras: choose one with --camera (observation.images.top, observation.images.wrist)",
    );
    let top = dir.path().join("v3-top");
    ok(encode("--lerobot", &v3, &top, &["--camera", "top"]));
    check_store(&v3, &want, &top);
    let meta: Value =
        serde_json::from_str(&std::fs::read_to_string(top.join("store.json")).unwrap()).unwrap();
    assert_eq!(meta["source"]["kind"], "lerobot");
    assert_eq!(meta["source"]["camera"], "observation.images.top");
    // The other camera is other frames.
    let wrist = dir.path().join("v3-wrist");
    ok(encode(
        "--lerobot",
        &v3,
        &wrist,
        &["--camera", "observation.images.wrist"],
    ));
    let (a, b) = (embeddings(&top), embeddings(&wrist));
    assert!(dot(&a[0].1[0], &b[0].1[0]) < dot(&a[0].1[0], &a[0].1[0]) - 1e-4);
    // --stride keeps every other frame and says so in the manifest.
    let strided = dir.path().join("v3-stride");
    ok(encode(
        "--lerobot",
        &v3,
        &strided,
        &["--camera", "top", "--stride", "2"],
    ));
    let c = embeddings(&strided);
    for ((full, rows), (half, kept)) in a.iter().zip(&c) {
        assert_eq!(half.frames, full.frames.div_ceil(2));
        assert_eq!(half.lerobot.as_ref().unwrap().frame_stride, 2);
        for (k, row) in kept.iter().enumerate() {
            let same = dot(row, &rows[2 * k]);
            assert!(
                same > 1.0 - 1e-4,
                "{}: strided frame {k}: cosine {same}",
                half.id
            );
        }
    }

    // v2.1: H.264, one Parquet and one MP4 per episode; the only camera needs no --camera.
    let v2 = dir.path().join("v2");
    let want = make(
        &v2,
        &[
            "--version",
            "v2.1",
            "--lengths",
            "3,7,2",
            "--codec",
            "libx264",
            "--cameras",
            "top",
        ],
    );
    let store = dir.path().join("v2-store");
    ok(encode("--lerobot", &v2, &store, &[]));
    check_store(&v2, &want, &store);
    // The parts of a job array merge into the same store, episode places included.
    let parts: Vec<PathBuf> = (0..2)
        .map(|i| {
            let part = dir.path().join(format!("v2-part{i}"));
            ok(encode(
                "--lerobot",
                &v2,
                &part,
                &["--shard", &format!("{i}/2")],
            ));
            part
        })
        .collect();
    let merged = dir.path().join("v2-merged");
    let mut args = vec!["store", "merge", "--out", s(&merged)];
    args.extend(parts.iter().map(|p| s(p)));
    ok(vita(&args));
    let (whole, joined) = (embeddings(&store), embeddings(&merged));
    assert_eq!(whole.len(), joined.len());
    for ((a, rows_a), (b, rows_b)) in whole.iter().zip(&joined) {
        assert_eq!((&a.id, &a.lerobot, &a.task), (&b.id, &b.lerobot, &b.task));
        assert_eq!(rows_a, rows_b, "{}", a.id);
    }

    // Cameras of dtype image: PNG bytes inside the data tables, read by row; lossless, so
    // each frame's embedding is its source PNG's.
    for version in ["v3.0", "v2.1"] {
        let dataset = dir.path().join(format!("images-{version}"));
        let want = make(
            &dataset,
            &[
                "--version",
                version,
                "--lengths",
                "4,6,3",
                "--cameras",
                "",
                "--image-cameras",
                "hand",
            ],
        );
        let store = dir.path().join(format!("images-{version}-store"));
        ok(encode("--lerobot", &dataset, &store, &["--camera", "hand"]));
        check_store(&dataset, &want, &store);
        let pngs = dir.path().join(format!("images-{version}-png"));
        for ((_, rows), (_, sources)) in embeddings(&store).iter().zip(embeddings(&pngs)) {
            for (row, source) in rows.iter().zip(&sources) {
                assert!(dot(row, source) > 1.0 - 1e-5, "{version}");
            }
        }
    }
}

/// Reads a Parquet file with pyarrow: `{"columns": {name: [values]}, "types": {name: type},
/// "vita": provenance}`.
fn read_parquet(path: &Path) -> Value {
    let code = r#"
import json, sys, pyarrow.parquet as pq
t = pq.read_table(sys.argv[1])
meta = t.schema.metadata or {}
print(json.dumps({"columns": {n: t.column(n).to_pylist() for n in t.column_names},
                  "types": {f.name: str(f.type) for f in t.schema},
                  "vita": json.loads(meta.get(b"vita", b"null")),
                  "footer": json.loads(pq.read_metadata(sys.argv[1]).metadata.get(b"vita", b"null"))}))
"#;
    let out = common::python_ok(["-c", code, s(path)]);
    serde_json::from_slice(&out.stdout).unwrap()
}

/// The values `vita score --store --id` prints for every episode of `store`, in order.
fn scored(ckpt: &Path, store: &Path) -> Vec<Vec<f64>> {
    let ids: Vec<String> = embeddings(store).into_iter().map(|(e, _)| e.id).collect();
    let mut args = vec![
        "score",
        "--checkpoint",
        s(ckpt),
        "--store",
        s(store),
        "--format",
        "json",
    ];
    for id in &ids {
        args.extend(["--id", id.as_str()]);
    }
    let out = ok(vita(&args));
    let reports: Vec<Value> = serde_json::from_slice(&out.stdout).unwrap();
    reports
        .iter()
        .map(|r| {
            r["values"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect()
        })
        .collect()
}

#[test]
fn lerobot_values_and_rewards_are_parquet_tables_that_join_onto_the_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = dir.path().join("data");
    let want = make(
        &dataset,
        &[
            "--version",
            "v3.0",
            "--lengths",
            "5,4,6",
            "--cameras",
            "top",
        ],
    );
    let store = dir.path().join("store");
    ok(encode("--lerobot", &dataset, &store, &[]));
    let ckpt = shared_checkpoint("vita");
    let values = scored(&ckpt, &store);

    // vita score --format lerobot: one row per frame, value and delta, bit for bit.
    let out = dir.path().join("values.parquet");
    ok(vita(&[
        "score",
        "--checkpoint",
        s(&ckpt),
        "--store",
        s(&store),
        "--format",
        "lerobot",
        "--out",
        s(&out),
    ]));
    let table = read_parquet(&out);
    let col = |t: &Value, n: &str| t["columns"][n].as_array().unwrap().clone();
    assert_eq!(table["types"]["episode_index"], "int64");
    assert_eq!(table["types"]["value"], "double");
    let (mut row, mut index) = (0, 0);
    for (e, (ep, v)) in want["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .zip(&values)
        .enumerate()
    {
        assert_eq!(v.len(), ep["length"].as_u64().unwrap() as usize);
        for (k, value) in v.iter().enumerate() {
            assert_eq!(col(&table, "episode_index")[row], e as i64);
            assert_eq!(col(&table, "frame_index")[row], k as i64);
            assert_eq!(col(&table, "index")[row], index);
            assert_eq!(
                col(&table, "value")[row].as_f64().unwrap(),
                *value,
                "row {row}"
            );
            let delta = if k == 0 { 0.0 } else { value - v[k - 1] };
            assert_eq!(
                col(&table, "delta")[row].as_f64().unwrap(),
                delta,
                "row {row}"
            );
            row += 1;
            index += 1;
        }
    }
    assert_eq!(row, col(&table, "value").len());
    for key in ["vita", "footer"] {
        let p = &table[key];
        assert_eq!(p["vita_version"], env!("CARGO_PKG_VERSION"), "{key}");
        assert_eq!(p["mode"], "vita");
        assert_eq!(p["camera"], "observation.images.top");
        assert!(p["checkpoint_sha256"].as_str().unwrap().len() == 64, "{p}");
        assert!(p["encoder"].as_str().unwrap().contains("vita-tiny"), "{p}");
        assert_eq!(p["rows"], row);
    }
    assert!(!vita::lerobot::resume_file(&out).exists());

    // vita relabel --format lerobot --reward delta: r_t = V_{t+1} − V_t, 0 at the last frame.
    let rewards = dir.path().join("rewards.parquet");
    ok(vita(&[
        "relabel",
        "--format",
        "lerobot",
        "--checkpoint",
        s(&ckpt),
        "--store",
        s(&store),
        "--reward",
        "delta",
        "--out",
        s(&rewards),
    ]));
    let table = read_parquet(&rewards);
    assert_eq!(table["types"]["reward"], "float");
    let mut row = 0;
    for v in &values {
        for k in 0..v.len() {
            let r = if k + 1 == v.len() {
                0.0
            } else {
                v[k + 1] - v[k]
            };
            assert_eq!(
                col(&table, "reward")[row].as_f64().unwrap(),
                r as f32 as f64
            );
            assert_eq!(
                col(&table, "value")[row].as_f64().unwrap(),
                v[k] as f32 as f64
            );
            row += 1;
        }
    }
    assert_eq!(table["vita"]["columns"], "reward (delta), value");

    // The README's example attaches the rewards to a copy of the dataset as next.reward.
    let readme = std::fs::read_to_string(common::root().join("README.md")).unwrap();
    let start = readme
        .find("<!-- lerobot-join-example -->")
        .expect("the README's example");
    let code = &readme[start..];
    let code = &code[code.find("```python\n").unwrap() + 10..];
    let code = &code[..code.find("```").unwrap()];
    let copy = dir.path().join("with-rewards");
    let code = code
        .replace(
            "Path(\"path/to/lerobot_dataset\")",
            &format!("Path({:?})", s(&dataset)),
        )
        .replace(
            "Path(\"rewards.parquet\")",
            &format!("Path({:?})", s(&rewards)),
        )
        .replace(
            "Path(\"path/to/lerobot_dataset_vita\")",
            &format!("Path({:?})", s(&copy)),
        );
    assert!(
        code.contains(s(&copy)),
        "the example names its paths as the test expects"
    );
    common::python_ok(["-c", code.as_str()]);
    let mut row = 0;
    let mut files: Vec<PathBuf> = std::fs::read_dir(copy.join("data/chunk-000"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    for file in files {
        let t = read_parquet(&file);
        assert_eq!(
            t["types"]["observation.state"],
            "fixed_size_list<element: float>[3]"
        );
        for r in col(&t, "next.reward") {
            assert_eq!(r, col(&table, "reward")[row]);
            row += 1;
        }
    }
    assert_eq!(row, col(&table, "reward").len());
    // The copy is still a dataset vita reads (next.reward is one more feature).
    ok(encode(
        "--lerobot",
        &copy,
        &dir.path().join("copy-store"),
        &[],
    ));
}

/// `vita CMD --format lerobot --method vlm-cl --store STORE` with `extra`.
fn vlm_cl(cmd: &str, store: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec![
        cmd,
        "--format",
        "lerobot",
        "--method",
        "vlm-cl",
        "--store",
        s(store),
    ];
    args.extend(extra);
    vita(&args)
}

#[test]
fn an_interrupted_lerobot_table_resumes_and_bad_requests_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = dir.path().join("data");
    make(
        &dataset,
        &[
            "--version",
            "v2.1",
            "--lengths",
            "3,4,5",
            "--codec",
            "libx264",
            "--cameras",
            "top",
        ],
    );
    let store = dir.path().join("store");
    // One shard per episode, so that one can go missing.
    ok(encode(
        "--lerobot",
        &dataset,
        &store,
        &["--shard-trajectories", "1"],
    ));
    let ckpt = shared_checkpoint("vita");
    let out = dir.path().join("values.parquet");
    let score = || {
        vita(&[
            "score",
            "--checkpoint",
            s(&ckpt),
            "--store",
            s(&store),
            "--format",
            "lerobot",
            "--out",
            s(&out),
        ])
    };
    let fresh = dir.path().join("fresh.parquet");
    ok(vita(&[
        "score",
        "--checkpoint",
        s(&ckpt),
        "--store",
        s(&store),
        "--format",
        "lerobot",
        "--out",
        s(&fresh),
    ]));
    let mut shards: Vec<PathBuf> = std::fs::read_dir(store.join("shards"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    shards.sort();
    let last = shards.last().unwrap().clone();
    let aside = dir.path().join("aside.safetensors");
    std::fs::rename(&last, &aside).unwrap();
    fails(score(), last.file_name().unwrap().to_str().unwrap());
    assert!(!out.exists(), "nothing half-written");
    let journal = std::fs::read_to_string(vita::lerobot::resume_file(&out)).unwrap();
    assert_eq!(
        journal.lines().count(),
        3,
        "the header and two episodes: {journal}"
    );
    std::fs::rename(&aside, &last).unwrap();
    let again = ok(score());
    let said = String::from_utf8_lossy(&again.stderr);
    assert!(said.contains("resuming: 2 of 3 episodes"), "{said}");
    assert_eq!(
        read_parquet(&out)["columns"],
        read_parquet(&fresh)["columns"]
    );

    // Rewards need every frame: a strided store is refused, naming the trajectory.
    let strided = dir.path().join("strided");
    ok(encode("--lerobot", &dataset, &strided, &["--stride", "2"]));
    let r = dir.path().join("r.parquet");
    fails(
        vlm_cl("relabel", &strided, &["--out", s(&r)]),
        "holds 2 of its episode's 3 frames (stride 2): rewards need every frame",
    );

    // A store of another kind of dataset, --format lerobot without --out, relabel with --input.
    let other = dir.path().join("manifest-store");
    let manifest = dataset.join("expected/manifest.jsonl");
    ok(encode("--manifest", &manifest, &other, &[]));
    fails(
        vlm_cl("score", &other, &["--out", s(&out)]),
        "encode the dataset with `vita encode --lerobot DIR`",
    );
    let no_out = vlm_cl("score", &store, &[]);
    let err = String::from_utf8_lossy(&no_out.stderr);
    assert!(!no_out.status.success() && err.contains("--out"), "{err}");
    fails(
        vlm_cl("relabel", &store, &["--input", s(&out), "--out", s(&out)]),
        "it takes no --input",
    );
}

#[test]
fn damaged_lerobot_datasets_name_the_file_and_the_episode() {
    let dir = tempfile::tempdir().unwrap();
    for (version, kind) in [
        ("v3.0", "truncated-data"),
        ("v3.0", "missing-video"),
        ("v3.0", "short-video"),
        ("v2.1", "short-video"),
        ("v2.1", "truncated-data"),
    ] {
        let dataset = dir.path().join(format!("{version}-{kind}"));
        let want = make(
            &dataset,
            &[
                "--version",
                version,
                "--lengths",
                "5,4,6",
                "--codec",
                "libx264",
                "--cameras",
                "top",
                "--break",
                kind,
            ],
        );
        let broken = &want["broken"];
        let store = dir.path().join(format!("{version}-{kind}-store"));
        fails(
            encode("--lerobot", &dataset, &store, &["--strict"]),
            "trajectories were skipped",
        );
        let errors = std::fs::read_to_string(store.join("errors.jsonl")).unwrap();
        let hit: Vec<i64> = match broken["episodes"].as_array() {
            Some(list) => list.iter().map(|e| e.as_i64().unwrap()).collect(),
            None => vec![broken["episode"].as_i64().unwrap()],
        };
        let lines: Vec<Value> = errors
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), hit.len(), "{version} {kind}: {errors}");
        let file = broken["file"].as_str().unwrap();
        for (line, e) in lines.iter().zip(&hit) {
            assert!(
                line["path"].as_str().unwrap().ends_with(file),
                "{version} {kind}: {line} names {file}"
            );
            let message = line["message"].as_str().unwrap();
            assert!(
                message.starts_with(&format!("episode {e}:")),
                "{version} {kind}: {message}"
            );
            let why = match kind {
                "truncated-data" => "cannot read the data table",
                "missing-video" => "video of camera observation.images.top is missing",
                _ => "is past the end of the video",
            };
            assert!(message.contains(why), "{version} {kind}: {message}");
        }
        // The other episodes are in the store.
        let stored = Store::open(&store).unwrap().entries().len();
        assert_eq!(stored, 3 - hit.len(), "{version} {kind}");
    }
    // Damaged tables of the whole dataset stop the run, naming the file (and line).
    for (version, kind, names) in [
        (
            "v3.0",
            "truncated-episodes",
            "meta/episodes/chunk-000/file-000.parquet",
        ),
        ("v2.1", "bad-episodes-jsonl", "meta/episodes.jsonl:2"),
    ] {
        let dataset = dir.path().join(format!("{version}-{kind}"));
        let args = [
            "--version",
            version,
            "--codec",
            "libx264",
            "--cameras",
            "top",
            "--break",
            kind,
        ];
        make(&dataset, &args);
        let store = dir.path().join(format!("{version}-{kind}-store"));
        fails(encode("--lerobot", &dataset, &store, &[]), names);
    }
    // An ffmpeg that cannot decode AV1 (stand-ins that answer as such builds do: no decoder
    // at all, or only the native one, which needs a GPU): named, with where to get one.
    let dataset = dir.path().join("av1");
    make(&dataset, &["--version", "v3.0", "--cameras", "top"]);
    let answers = [
        ("none", "echo '[vist#0:0/av1 @ 0x1] Decoding requested, but no decoder found for: av1' >&2; exit 8"),
        ("native", "echo \"[av1 @ 0x1] Your platform doesn't support hardware accelerated AV1 decoding.\" >&2; echo '[av1 @ 0x1] Failed to get pixel format.' >&2; echo '[vist#0:0/av1 @ 0x2] Error submitting packet to decoder: Function not implemented' >&2; exit 0"),
    ];
    for (name, answer) in answers {
        let stub = dir.path().join(format!("ffmpeg-{name}"));
        std::fs::write(&stub, format!("#!/bin/sh\n{answer}\n")).unwrap();
        std::fs::set_permissions(&stub, std::os::unix::fs::PermissionsExt::from_mode(0o755))
            .unwrap();
        let encoder = common::encoder_dir("tiny");
        let store = dir.path().join(format!("av1-{name}-store"));
        let out = std::process::Command::new(common::vita_exe())
            .args([
                "encode",
                "--encoder",
                s(&encoder),
                "--lerobot",
                s(&dataset),
                "--out",
                s(&store),
            ])
            .env("VITA_FFMPEG", &stub)
            .output()
            .unwrap();
        ok(out);
        let errors = std::fs::read_to_string(store.join("errors.jsonl")).unwrap();
        assert_eq!(errors.lines().count(), 3, "{name}: {errors}");
        assert!(
            errors.contains("cannot decode the video's codec") && errors.contains("libdav1d"),
            "{name}: {errors}"
        );
    }

    // Not a LeRobot dataset; a camera it does not have; a version it is not.
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    fails(
        encode("--lerobot", &empty, &dir.path().join("x"), &[]),
        "no meta/info.json: --lerobot takes the folder of a LeRobot dataset",
    );
    let dataset = dir.path().join("v2.1-short-video");
    fails(
        encode(
            "--lerobot",
            &dataset,
            &dir.path().join("y"),
            &["--camera", "side"],
        ),
        "no camera 'side' (the dataset's: observation.images.top)",
    );
    let info = dataset.join("meta/info.json");
    let text = std::fs::read_to_string(&info)
        .unwrap()
        .replace("\"v2.1\"", "\"v1.6\"");
    std::fs::write(&info, text).unwrap();
    fails(
        encode("--lerobot", &dataset, &dir.path().join("z"), &[]),
        "field `codebase_version` is 'v1.6'",
    );
}
