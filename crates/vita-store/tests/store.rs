//! The store: writing, resuming after a crash, checking, merging, reading back.

use std::path::Path;

use vita_store::{
    list_trajectories, merge_stores, Compute, FlushPolicy, FrameSource, ManifestEntry, Precision,
    ShardSpec, SourceSpec, Store, StoreMeta, StoreWriter, TrajectoryFeatures,
};

const D: usize = 4;

fn spec(path: &str) -> SourceSpec {
    SourceSpec {
        kind: vita_store::SourceKind::Manifest,
        path: path.into(),
        camera: "images0".into(),
        stride: 1,
        max_frames: None,
        dataset: None,
        expert: None,
        split: None,
    }
}

/// An `encoder.json` as `scripts/export_openclip.py` writes it.
const ENCODER_JSON: &[u8] = br#"{
  "schema_version": 1, "model": "test", "embed_dim": 4, "image_size": 32,
  "mean": [0.5, 0.5, 0.5], "std": [0.25, 0.25, 0.25],
  "interpolation": "bicubic", "resize_mode": "shortest", "context_length": 77,
  "vocab_size": 49408, "weights": {"kind": "random-init", "seed": 0},
  "traced_device": "cpu",
  "files": {"image": "image.pt", "text": "text.pt", "tokenizer": "tokenizer.json"},
  "versions": {"open_clip": "4.3.0", "torch": "2.13.0"}
}"#;

fn meta(shard: Option<ShardSpec>) -> StoreMeta {
    StoreMeta::new(ENCODER_JSON, D, spec("in.jsonl"), shard).unwrap()
}

fn entry(i: usize) -> ManifestEntry {
    ManifestEntry {
        id: format!("traj{i}"),
        dataset: if i.is_multiple_of(2) {
            "even".into()
        } else {
            "odd".into()
        },
        task: format!("task {}", i % 3),
        expert: true,
        split: None,
        frames: 2 + i % 3,
        source: format!("in.jsonl:{}", i + 1),
        shard: String::new(),
        lerobot: None,
    }
}

/// Trajectory `i`'s features: distinct unit rows, as the encoder writes them.
fn features(i: usize, frames: usize) -> TrajectoryFeatures {
    let unit = |mut row: Vec<f32>| {
        let n = row.iter().map(|x| x * x).sum::<f32>().sqrt();
        row.iter_mut().for_each(|x| *x /= n);
        row
    };
    TrajectoryFeatures {
        image_embeds: (0..frames)
            .flat_map(|t| unit((0..D).map(|k| (i * 100 + t * D + k) as f32).collect()))
            .collect(),
        text_embeds: unit((0..D).map(|k| k as f32 - i as f32 + 0.5).collect()),
        frames,
        dim: D,
    }
}

fn small_shards() -> FlushPolicy {
    FlushPolicy {
        max_trajectories: 3,
        ..Default::default()
    }
}

fn write(dir: &Path, range: std::ops::Range<usize>, shard: Option<ShardSpec>) -> usize {
    let mut w = StoreWriter::open(dir, meta(shard), small_shards()).unwrap();
    let mut added = 0;
    for i in range {
        if w.contains(&format!("traj{i}")) {
            continue;
        }
        let e = entry(i);
        let frames = e.frames;
        w.add(e, features(i, frames)).unwrap();
        added += 1;
    }
    assert_eq!(w.finish().unwrap().added, added);
    added
}

#[test]
fn round_trip_and_check() {
    let dir = tempfile::tempdir().unwrap();
    let store_dir = dir.path().join("s");
    write(&store_dir, 0..8, None);
    let store = Store::open(&store_dir).unwrap();
    let report = store.check().unwrap();
    assert_eq!((report.trajectories, report.shards), (8, 3));
    assert_eq!(report.datasets, ["even", "odd"]);
    for (e, f) in store.load_all().unwrap() {
        let i: usize = e.id[4..].parse().unwrap();
        assert_eq!(f, features(i, e.frames));
    }
}

#[test]
fn the_index_reads_trajectories_and_frames_as_the_shards_hold_them() {
    let dir = tempfile::tempdir().unwrap();
    let store_dir = dir.path().join("s");
    write(&store_dir, 0..8, None);
    let store = Store::open(&store_dir).unwrap();
    let index = store.index().unwrap();
    assert_eq!(index.len(), 8);
    for (i, (e, f)) in store.load_all().unwrap().into_iter().enumerate() {
        assert_eq!(index.frames(i), e.frames);
        assert_eq!(index.read(i).unwrap(), f);
        for t in 0..e.frames {
            let (image, text) = index.read_frame(i, t).unwrap();
            assert_eq!(image, f.image_embeds[t * D..(t + 1) * D]);
            assert_eq!(text, f.text_embeds);
        }
    }
    // A shard cut short after indexing: the read names the file.
    let shard = store_dir.join("shards").join(&store.entries()[7].shard);
    let bytes = std::fs::read(&shard).unwrap();
    std::fs::write(&shard, &bytes[..bytes.len() - 8]).unwrap();
    let err = index.read(7).unwrap_err().to_string();
    assert!(err.contains(&shard.display().to_string()), "{err}");
    // Indexing again sees that the tensors no longer fit the file.
    let err = store.index().unwrap_err().to_string();
    assert!(err.contains("cut short or corrupt"), "{err}");
}

#[test]
fn the_index_reads_more_shards_than_it_keeps_open() {
    let dir = tempfile::tempdir().unwrap();
    let store_dir = dir.path().join("s");
    let n = 3 * (vita_store::OPEN_SHARDS + 5); // three per shard
    write(&store_dir, 0..n, None);
    let store = Store::open(&store_dir).unwrap();
    assert_eq!(store.check().unwrap().shards, vita_store::OPEN_SHARDS + 5);
    let all = store.load_all().unwrap();
    let index = store.index().unwrap();
    let copy = index.clone(); // shares the open files
                              // In order, backwards and strided: every shard opened, closed and opened again.
    let order = (0..n).chain((0..n).rev()).chain((0..n).map(|i| i * 37 % n));
    for (k, i) in order.enumerate() {
        let read = if k % 2 == 0 { &index } else { &copy };
        assert_eq!(read.read(i).unwrap(), all[i].1, "{i}");
        let (image, _) = read.read_frame(i, 1).unwrap();
        assert_eq!(image, all[i].1.image_embeds[D..2 * D], "{i}");
    }
}

#[test]
fn resume_skips_what_is_done_and_survives_a_lost_manifest_tail() {
    let dir = tempfile::tempdir().unwrap();
    let store_dir = dir.path().join("s");
    assert_eq!(write(&store_dir, 0..5, None), 5);
    // A crash between a shard's rename and the manifest append, plus a stray temporary.
    let manifest = store_dir.join("manifest.jsonl");
    let text = std::fs::read_to_string(&manifest).unwrap();
    let cut: Vec<&str> = text.lines().take(2).collect();
    std::fs::write(&manifest, format!("{}\n{{\"id\": \"half", cut.join("\n"))).unwrap();
    std::fs::write(
        store_dir.join("shards/.tmp-123-shard-00009.safetensors"),
        b"partial",
    )
    .unwrap();
    // The rerun adds only the new trajectories.
    assert_eq!(write(&store_dir, 0..9, None), 4);
    let store = Store::open(&store_dir).unwrap();
    assert_eq!(store.check().unwrap().trajectories, 9);
    assert!(!store_dir
        .join("shards/.tmp-123-shard-00009.safetensors")
        .exists());
}

#[test]
fn other_settings_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let store_dir = dir.path().join("s");
    write(&store_dir, 0..2, None);
    let mut other = meta(None);
    other.source.stride = 2;
    let err = StoreWriter::open(&store_dir, other, small_shards())
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("input") && err.contains("another `out`"),
        "{err}"
    );
    let err = StoreWriter::open(
        &store_dir,
        meta(Some(ShardSpec { index: 0, count: 2 })),
        small_shards(),
    )
    .err()
    .unwrap()
    .to_string();
    assert!(err.contains("`shard`"), "{err}");
}

#[test]
fn bad_features_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = StoreWriter::open(&dir.path().join("s"), meta(None), small_shards()).unwrap();
    let err = w.add(entry(0), features(0, 7)).unwrap_err().to_string();
    assert!(
        err.contains("traj0") && err.contains("image_embeds"),
        "{err}"
    );
    w.add(entry(1), features(1, 3)).unwrap();
    let err = w.add(entry(1), features(1, 3)).unwrap_err().to_string();
    assert!(err.contains("twice"), "{err}");
}

#[test]
fn merge_joins_job_array_parts() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    // Part 0 takes the even trajectories, part 1 the odd ones.
    for (part, path) in [(0, &a), (1, &b)] {
        let mut w = StoreWriter::open(
            path,
            meta(Some(ShardSpec {
                index: part,
                count: 2,
            })),
            small_shards(),
        )
        .unwrap();
        for i in (0..10).filter(|i| {
            ShardSpec {
                index: part,
                count: 2,
            }
            .owns(*i)
        }) {
            let e = entry(i);
            let frames = e.frames;
            w.add(e, features(i, frames)).unwrap();
        }
        w.finish().unwrap();
    }
    let out = dir.path().join("merged");
    let report = merge_stores(&[&a, &b], &out).unwrap();
    assert_eq!(report.trajectories, 10);
    let merged = Store::open(&out).unwrap();
    assert_eq!(merged.meta().shard, None);
    assert_eq!(merged.meta().merged_from.len(), 2);
    let f = merged.features(merged.entry("traj7").unwrap()).unwrap();
    assert_eq!(f, features(7, entry(7).frames));
    // Merging again into the same folder, or a part with itself, is refused.
    assert!(merge_stores(&[&a, &b], &out).is_err());
    assert!(merge_stores(&[&a, &a], &dir.path().join("dup"))
        .unwrap_err()
        .to_string()
        .contains("earlier store"));
    assert!(!dir.path().join("dup").exists());
    // A part encoded in another precision (same encoder, so the same hash) is refused.
    let c = dir.path().join("c");
    let mut m = meta(Some(ShardSpec { index: 1, count: 2 }));
    m.compute = Some(Compute {
        batch: 32,
        device: "cpu".into(),
        precision: Precision::Int8,
    });
    let mut w = StoreWriter::open(&c, m, small_shards()).unwrap();
    w.add(entry(11), features(11, entry(11).frames)).unwrap();
    w.finish().unwrap();
    let err = merge_stores(&[&a, &c], &dir.path().join("mixed"))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("`precision` int8") && err.contains("`precision` fp32"),
        "{err}"
    );
}

/// Every row a unit vector (`embedding_problem`): a store whose row was patched by hand
/// fails its check by trajectory and row.
#[test]
fn check_finds_a_row_that_is_no_unit_vector() {
    assert_eq!(vita_store::embedding_problem(&[0.6, 0.8]), None);
    let off = vita_store::embedding_problem(&[1.0; 4]).unwrap();
    assert!(off.contains("norm 2.0000, not 1"), "{off}");
    assert!(vita_store::embedding_problem(&[f32::NAN, 1.0])
        .unwrap()
        .contains("value 0 is NaN"));
    let dir = tempfile::tempdir().unwrap();
    let store_dir = dir.path().join("s");
    let mut w = StoreWriter::open(&store_dir, meta(None), small_shards()).unwrap();
    w.add(entry(0), features(0, 2)).unwrap();
    // The writer refuses such a row, naming it ...
    let mut patched = features(1, 3);
    patched.image_embeds[D + 1] = 5.0;
    let refused = w.add(entry(1), patched).unwrap_err().to_string();
    assert!(
        refused.contains("'traj1'") && refused.contains("image_embeds row 1 has norm"),
        "{refused}"
    );
    w.add(entry(1), features(1, 3)).unwrap();
    w.finish().unwrap();
    // ... so the damaged row is patched into the shard on disk, through its header.
    let shard = std::fs::read_dir(store_dir.join("shards"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| {
            let bytes = std::fs::read(p).unwrap();
            String::from_utf8_lossy(&bytes).contains("traj1.image_embeds")
        })
        .unwrap();
    let mut bytes = std::fs::read(&shard).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let begin = header["traj1.image_embeds"]["data_offsets"][0]
        .as_u64()
        .unwrap() as usize;
    let at = 8 + n + begin + 4 * (D + 1);
    bytes[at..at + 4].copy_from_slice(&5.0f32.to_le_bytes());
    std::fs::write(&shard, bytes).unwrap();
    let err = Store::open(&store_dir)
        .unwrap()
        .check()
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("'traj1'")
            && err.contains("image_embeds row 1 has norm")
            && err.contains("vita encode"),
        "{err}"
    );
}

#[test]
fn check_finds_a_corrupt_shard() {
    let dir = tempfile::tempdir().unwrap();
    let store_dir = dir.path().join("s");
    write(&store_dir, 0..4, None);
    std::fs::write(store_dir.join("shards/shard-00001.safetensors"), b"garbage").unwrap();
    let err = Store::open(&store_dir)
        .unwrap()
        .check()
        .unwrap_err()
        .to_string();
    assert!(err.contains("shard-00001"), "{err}");
}

/// A BridgeData V2 raw tree: datasets, a scripted folder, an lmdb folder to skip, and broken
/// trajectories.
fn bridge_tree(root: &Path) {
    let traj = |rel: &str, frames: &[u32], lang: Option<&str>| {
        let t = root.join(rel);
        std::fs::create_dir_all(t.join("images0")).unwrap();
        for f in frames {
            std::fs::write(t.join(format!("images0/im_{f}.jpg")), b"x").unwrap();
        }
        if let Some(l) = lang {
            std::fs::write(t.join("lang.txt"), l).unwrap();
        }
    };
    traj(
        "toykitchen/pnp/raw/traj_group0/traj0",
        &[0, 1, 2, 10, 9],
        Some("put the pot on the stove\nconfidence: 1"),
    );
    traj("toykitchen/pnp/raw/traj_group0/traj1", &[0, 1], None);
    traj(
        "toykitchen/pnp/raw/traj_group1/traj0",
        &[],
        Some("open the drawer"),
    );
    traj(
        "scripted_6_18/pnp/raw/traj_group0/traj0",
        &[0, 1, 2],
        Some("pick up the spoon"),
    );
    traj(
        "toykitchen/lmdb/raw/traj_group0/traj0",
        &[0],
        Some("skipped"),
    );
}

#[test]
fn bridge_reader_follows_the_layout() {
    let dir = tempfile::tempdir().unwrap();
    bridge_tree(dir.path());
    let mut s = spec(dir.path().to_str().unwrap());
    s.kind = vita_store::SourceKind::Bridge;
    s.stride = 2;
    let listed = list_trajectories(&s).unwrap();
    assert_eq!(listed.len(), 4, "lmdb is skipped: {listed:?}");
    let scripted = listed[0].as_ref().unwrap();
    assert_eq!(
        (scripted.dataset.as_str(), scripted.expert),
        ("scripted_6_18", false)
    );
    let ok = listed[1].as_ref().unwrap();
    assert_eq!(ok.id, "toykitchen/pnp/raw/traj_group0/traj0");
    assert_eq!(
        (ok.dataset.as_str(), ok.expert, ok.task.as_str()),
        ("toykitchen", true, "put the pot on the stove")
    );
    let FrameSource::Files(files) = &ok.frames else {
        panic!()
    };
    let names: Vec<_> = files
        .iter()
        .map(|f| f.file_name().unwrap().to_str().unwrap())
        .collect();
    assert_eq!(
        names,
        ["im_0.jpg", "im_2.jpg", "im_10.jpg"],
        "integer order, stride 2"
    );
    let no_lang = listed[2].as_ref().unwrap_err();
    assert!(
        no_lang.message.contains("lang.txt") && no_lang.path.ends_with("lang.txt"),
        "{no_lang:?}"
    );
    let empty = listed[3].as_ref().unwrap_err();
    assert!(empty.message.contains("no frames"), "{empty:?}");

    s.dataset = Some("mine".into());
    s.expert = Some(true);
    let first = list_trajectories(&s).unwrap().remove(0).unwrap();
    assert_eq!((first.dataset.as_str(), first.expert), ("mine", true));
}

#[test]
fn manifest_reader_resolves_paths_and_reports_lines() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::create_dir_all(d.join("ep0")).unwrap();
    for f in ["frame10.png", "frame2.png", "frame1.jpg", "notes.txt"] {
        std::fs::write(d.join("ep0").join(f), b"x").unwrap();
    }
    std::fs::create_dir_all(d.join("empty")).unwrap();
    std::fs::write(d.join("clip.mp4"), b"x").unwrap();
    let manifest = d.join("bench.jsonl");
    std::fs::write(
        &manifest,
        concat!(
            r#"{"id": "a", "task": "open the drawer", "frames": "ep0", "split": "test"}"#,
            "\n",
            r#"{"id": "b", "task": "wipe", "video": "clip.mp4", "expert": false, "dataset": "sc"}"#,
            "\n",
            "\n",
            r#"{"id": "c", "task": "stack", "frames": "empty"}"#,
            "\n",
            r#"{"id": "d", "task": "stack", "frames": ["ep0/frame2.png", "ep0/missing.png"]}"#,
            "\n",
        ),
    )
    .unwrap();
    let listed = list_trajectories(&spec(manifest.to_str().unwrap())).unwrap();
    let a = listed[0].as_ref().unwrap();
    assert_eq!(
        (a.dataset.as_str(), a.split.as_deref()),
        ("bench", Some("test"))
    );
    let FrameSource::Files(files) = &a.frames else {
        panic!()
    };
    let names: Vec<_> = files
        .iter()
        .map(|f| f.file_name().unwrap().to_str().unwrap())
        .collect();
    assert_eq!(names, ["frame1.jpg", "frame2.png", "frame10.png"]);
    let b = listed[1].as_ref().unwrap();
    assert_eq!((b.expert, b.dataset.as_str()), (false, "sc"));
    assert!(matches!(b.frames, FrameSource::Video(_)));
    assert!(listed[2].as_ref().unwrap_err().message.contains("no .jpg"));
    assert!(listed[3]
        .as_ref()
        .unwrap_err()
        .path
        .ends_with("missing.png"));

    std::fs::write(&manifest, "{\"id\": \"a\", \"task\": \"t\"}\n{\"id\": 3}\n").unwrap();
    let err = list_trajectories(&spec(manifest.to_str().unwrap()))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("bench.jsonl:1") && err.contains("exactly one of field `frames`"),
        "{err}"
    );
}
