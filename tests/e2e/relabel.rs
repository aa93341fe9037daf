//! `vita relabel` on small D4RL-style datasets made here: rewards from the same values as
//! `vita score`, everything else copied through, bad input named with nothing written, an
//! interrupted run resumed, and the file loaded by NumPy (and d3rlpy where it is installed).

use std::path::Path;

use vita::crates::store::npz::{Dtype, Npy, NpzReader, NpzWriter};
use vita::relabel::resume_file;
use vita_tests as common;
use vita_tests::{fails, ok, s, vita};

use crate::eval::{shared, shared_checkpoint};

/// Episode lengths of the dataset (the second ends in a terminal, the others time out).
const LENGTHS: [usize; 3] = [5, 4, 6];
const TASKS: [&str; 3] = [
    "put the red block on the plate",
    "open the drawer",
    "put the red block on the plate",
];
const H: usize = 24;
const W: usize = 32;

/// A frame: a bright square that moves with `t` over a background of `episode`'s colour.
fn frame(episode: usize, t: usize) -> Vec<u8> {
    let mut rgb = vec![0u8; H * W * 3];
    for y in 0..H {
        for x in 0..W {
            let i = (y * W + x) * 3;
            let inside = x >= 2 + 4 * t && x < 8 + 4 * t && (8..16).contains(&y);
            let px = if inside {
                [250, 250, 250]
            } else {
                [40 + 60 * episode as u8, 90, 120]
            };
            rgb[i..i + 3].copy_from_slice(&px);
        }
    }
    rgb
}

/// The dataset's arrays; `frames` false stores `frame_paths` to PNGs in `dir` instead.
pub(crate) fn dataset(dir: &Path, frames: bool) -> Vec<(String, Npy)> {
    let n: usize = LENGTHS.iter().sum();
    let (mut rgb, mut paths, mut tasks) = (Vec::new(), Vec::new(), Vec::new());
    let (mut terminals, mut timeouts) = (vec![false; n], vec![false; n]);
    let mut row = 0;
    for (e, &len) in LENGTHS.iter().enumerate() {
        for t in 0..len {
            let f = frame(e, t);
            let name = format!("frames/e{e}_{t:02}.png");
            if !frames {
                std::fs::create_dir_all(dir.join("frames")).unwrap();
                image_png(&dir.join(&name), &f);
            }
            rgb.extend(f);
            paths.push(name);
            tasks.push(TASKS[e].to_string());
            row += 1;
        }
        if e == 1 {
            terminals[row - 1] = true;
        } else {
            timeouts[row - 1] = true;
        }
    }
    let obs: Vec<f32> = (0..n * 4).map(|i| i as f32 * 0.25).collect();
    let actions: Vec<f32> = (0..n * 2).map(|i| (i as f32).sin()).collect();
    let rewards: Vec<f32> = (0..n).map(|i| -(i as f32)).collect();
    let mut arrays = vec![
        ("observations".to_string(), Npy::from_f32(vec![n, 4], &obs)),
        ("actions".to_string(), Npy::from_f32(vec![n, 2], &actions)),
        ("rewards".to_string(), Npy::from_f32(vec![n], &rewards)),
        ("terminals".to_string(), Npy::bools(&terminals)),
        ("timeouts".to_string(), Npy::bools(&timeouts)),
        ("tasks".to_string(), Npy::strings(&tasks)),
    ];
    if frames {
        arrays.push((
            "frames".to_string(),
            Npy {
                dtype: Dtype::Uint(1),
                shape: vec![n, H, W, 3],
                data: rgb,
            },
        ));
    } else {
        arrays.push(("frame_paths".to_string(), Npy::strings(&paths)));
    }
    arrays
}

fn image_png(path: &Path, rgb: &[u8]) {
    // vita score reads these too: a PNG keeps the bytes exactly.
    let img = ::image::RgbImage::from_raw(W as u32, H as u32, rgb.to_vec()).unwrap();
    img.save(path).unwrap();
}

pub(crate) fn write(path: &Path, arrays: &[(String, Npy)]) {
    let mut w = NpzWriter::new();
    for (name, a) in arrays {
        w.add(name, a.clone());
    }
    w.write(path, None).unwrap();
}

fn read(path: &Path, name: &str) -> Npy {
    NpzReader::open(path).unwrap().read(name).unwrap()
}

fn relabel(input: &Path, out: &Path, ckpt: &Path, extra: &[&str]) -> std::process::Output {
    let encoder = &shared().encoder;
    let mut args = vec!["relabel", "--input", s(input), "--out", s(out)];
    args.extend(["--checkpoint", s(ckpt), "--encoder", s(encoder)]);
    args.extend(extra);
    vita(&args)
}

#[test]
fn relabel_gives_vita_scores_values_as_rewards_and_copies_the_rest() {
    let dir = tempfile::tempdir().unwrap();
    let ckpt = shared_checkpoint("vita");
    let input = dir.path().join("data.npz");
    let arrays = dataset(dir.path(), true);
    write(&input, &arrays);
    let out = dir.path().join("relabelled.npz");
    let run = ok(relabel(&input, &out, &ckpt, &[]));
    let told = String::from_utf8_lossy(&run.stderr);
    assert!(told.contains("3 episodes, 15 steps"), "{told}");
    let names = NpzReader::open(&out).unwrap().names();
    for want in [
        "observations",
        "actions",
        "terminals",
        "timeouts",
        "tasks",
        "frames",
    ] {
        let original = &arrays.iter().find(|(n, _)| n == want).unwrap().1;
        assert_eq!(&read(&out, want), original, "{want} copied through");
    }
    for want in ["rewards", "rewards_env", "values", "vita_relabel"] {
        assert!(names.iter().any(|n| n == want), "{want} in {names:?}");
    }
    assert_eq!(read(&out, "rewards_env"), arrays[2].1);
    let values = read(&out, "values").to_f64().unwrap();
    assert_eq!(read(&out, "rewards").to_f64().unwrap(), values);
    let provenance: serde_json::Value =
        serde_json::from_str(&read(&out, "vita_relabel").to_strings().unwrap()[0]).unwrap();
    assert_eq!(provenance["kind"], "vita-relabel");
    assert_eq!(provenance["reward"], "value");
    assert_eq!(provenance["vita_version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(provenance["settings"]["mode"], "vita");
    assert_eq!(
        provenance["settings"]["checkpoint_sha256"]
            .as_str()
            .unwrap()
            .len(),
        64
    );
    // The values are `vita score`'s on the same frames, episode by episode (fast weights
    // start afresh at every episode).
    let mut row = 0;
    for (e, &len) in LENGTHS.iter().enumerate() {
        let frames = dir.path().join(format!("ep{e}"));
        std::fs::create_dir_all(&frames).unwrap();
        for t in 0..len {
            image_png(&frames.join(format!("{t:02}.png")), &frame(e, t));
        }
        let scored = ok(vita(&[
            "score",
            "--checkpoint",
            s(&ckpt),
            "--frames",
            s(&frames),
            "--task",
            TASKS[e],
            "--encoder",
            s(&shared().encoder),
            "--format",
            "json",
        ]));
        let report: serde_json::Value = serde_json::from_slice(&scored.stdout).unwrap();
        let want: Vec<f64> = report["values"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap() as f32 as f64)
            .collect();
        assert_eq!(values[row..row + len], want[..], "episode {e}");
        row += len;
    }
    // The same from a feature store of the episodes (no frames needed then).
    let manifest: String = (0..LENGTHS.len())
        .map(|e| {
            let frames = dir.path().join(format!("ep{e}"));
            format!(
                "{{\"id\": \"ep{e}\", \"task\": \"{}\", \"frames\": \"{}\"}}\n",
                TASKS[e],
                s(&frames)
            )
        })
        .collect();
    std::fs::write(dir.path().join("manifest.jsonl"), manifest).unwrap();
    let store = dir.path().join("store");
    ok(vita(&[
        "encode",
        "--encoder",
        s(&shared().encoder),
        "--manifest",
        s(&dir.path().join("manifest.jsonl")),
        "--out",
        s(&store),
    ]));
    let ids: Vec<String> = LENGTHS
        .iter()
        .enumerate()
        .flat_map(|(e, &len)| std::iter::repeat_n(format!("ep{e}"), len))
        .collect();
    let mut by_id: Vec<(String, Npy)> = arrays
        .iter()
        .filter(|(n, _)| n != "frames")
        .cloned()
        .collect();
    by_id.push(("episode_ids".to_string(), Npy::strings(&ids)));
    let by_id_in = dir.path().join("by_id.npz");
    write(&by_id_in, &by_id);
    let by_id_out = dir.path().join("by_id_out.npz");
    let args = [
        "relabel",
        "--input",
        s(&by_id_in),
        "--out",
        s(&by_id_out),
        "--checkpoint",
        s(&ckpt),
    ];
    ok(vita(&[&args[..], &["--store", s(&store)]].concat()));
    let from_store = read(&by_id_out, "values").to_f64().unwrap();
    for (a, b) in from_store.iter().zip(&values) {
        assert!((a - b).abs() < 1e-5, "store {a} vs frames {b}");
    }
    let mut wrong = ids.clone();
    wrong[3] = "ep1".into();
    by_id.last_mut().unwrap().1 = Npy::strings(&wrong);
    write(&by_id_in, &by_id);
    let err = fails(
        vita(&[&args[..], &["--store", s(&store)]].concat()),
        "episode 0 (rows 0..5): 'episode_ids' row 3",
    );
    assert!(!err.contains("panicked"));
    // A store row damaged on disk (no unit vector) is refused, naming the trajectory,
    // and no output is written.
    by_id.last_mut().unwrap().1 = Npy::strings(&ids);
    write(&by_id_in, &by_id);
    crate::hardening::patch_shard_value(&store, "ep0", 3, 5.0);
    let damaged = dir.path().join("damaged.npz");
    let mut args = args;
    args[4] = s(&damaged);
    let err = fails(
        vita(&[&args[..], &["--store", s(&store)]].concat()),
        "image_embeds row 0 has norm",
    );
    assert!(err.contains("#ep0"), "{err}");
    assert!(!damaged.exists() && !resume_file(&damaged).exists());
    // delta: the change to the next step within an episode, 0 at its last step.
    let delta_out = dir.path().join("delta.npz");
    ok(relabel(&input, &delta_out, &ckpt, &["--reward", "delta"]));
    let delta = read(&delta_out, "rewards").to_f64().unwrap();
    let mut row = 0;
    for &len in &LENGTHS {
        for t in 0..len {
            let want = if t + 1 < len {
                (values[row + t + 1] as f32 - values[row + t] as f32) as f64
            } else {
                0.0
            };
            let got = delta[row + t];
            assert!(
                (got - want).abs() < 1e-6,
                "row {}: {got} vs {want}",
                row + t
            );
        }
        row += len;
    }
    // Relabelling a relabelled file keeps the simulator's reward in rewards_env.
    let again = dir.path().join("again.npz");
    ok(relabel(&delta_out, &again, &ckpt, &[]));
    assert_eq!(read(&again, "rewards_env"), arrays[2].1);
    assert_eq!(read(&again, "rewards").to_f64().unwrap(), values);
    // --drop leaves arrays out (the frames, once the rewards are in); what relabel writes or
    // needs cannot be dropped, and a name the input lacks is refused.
    let slim = dir.path().join("slim.npz");
    ok(relabel(&input, &slim, &ckpt, &["--drop", "frames,tasks"]));
    let slim_names = NpzReader::open(&slim).unwrap().names();
    assert!(
        !slim_names.iter().any(|n| n == "frames" || n == "tasks"),
        "{slim_names:?}"
    );
    assert_eq!(read(&slim, "values").to_f64().unwrap(), values);
    assert_eq!(read(&slim, "observations"), arrays[0].1);
    let provenance: serde_json::Value =
        serde_json::from_str(&read(&slim, "vita_relabel").to_strings().unwrap()[0]).unwrap();
    assert_eq!(
        provenance["settings"]["dropped"],
        serde_json::json!(["frames", "tasks"])
    );
    let none = dir.path().join("none.npz");
    fails(
        relabel(&input, &none, &ckpt, &["--drop", "terminals"]),
        "--drop terminals",
    );
    fails(
        relabel(&input, &none, &ckpt, &["--drop", "pixels"]),
        "is not an array of",
    );
    assert!(!none.exists());
    python_loads(&out);
}

/// NumPy reads what we wrote; d3rlpy builds its dataset from it where it is installed.
fn python_loads(out: &Path) {
    let code = r#"
import json, sys
import numpy as np
d = np.load(sys.argv[1])
assert d["rewards"].shape == (15,) and d["rewards"].dtype == np.float32
assert d["frames"].shape == (15, 24, 32, 3) and d["frames"].dtype == np.uint8
assert d["terminals"].dtype == np.bool_ and int(d["terminals"].sum()) == 1
assert json.loads(d["vita_relabel"].item())["kind"] == "vita-relabel"
assert list(d["tasks"][:2]) == ["put the red block on the plate"] * 2
try:
    import d3rlpy
except ImportError as e:
    print(f"d3rlpy cannot be imported ({e}): skipped its MDPDataset check", file=sys.stderr)
    sys.exit(0)
ds = d3rlpy.dataset.MDPDataset(d["observations"], d["actions"], d["rewards"], d["terminals"], d["timeouts"])
assert len(ds.episodes) == 3, len(ds.episodes)
print("d3rlpy", d3rlpy.__version__, "loaded", len(ds.episodes), "episodes", file=sys.stderr)
"#;
    if let Err(why) = common::python_probe("import numpy") {
        eprintln!(
            "relabel: NumPy cannot be imported in the venv ({why}): skipped the Python load check"
        );
        return;
    }
    let run = common::python_ok(["-c", code, s(out)]);
    let said = String::from_utf8_lossy(&run.stderr);
    eprintln!("relabel: {}", said.trim());
}

#[test]
fn relabel_names_bad_input_writes_nothing_and_resumes_an_interrupted_run() {
    let dir = tempfile::tempdir().unwrap();
    let ckpt = shared_checkpoint("vita");
    let out = dir.path().join("out.npz");
    let bad = |arrays: Vec<(String, Npy)>, extra: &[&str], what: &str| {
        let input = dir.path().join("bad.npz");
        write(&input, &arrays);
        let err = fails(relabel(&input, &out, &ckpt, extra), what);
        assert!(!out.exists(), "{what}: nothing written");
        err
    };
    let good = dataset(dir.path(), false);
    let replace = |name: &str, with: Npy| {
        let mut a = good.clone();
        a.iter_mut().find(|(n, _)| n == name).unwrap().1 = with;
        a
    };
    bad(
        replace("actions", Npy::from_f32(vec![14, 2], &[0.0; 28])),
        &[],
        "'actions' has 14 rows",
    );
    let mut tasks: Vec<String> = (0..15).map(|_| "open the drawer".to_string()).collect();
    tasks[5] = " ".into();
    tasks[6] = " ".into();
    tasks[7] = " ".into();
    tasks[8] = " ".into();
    bad(
        replace("tasks", Npy::strings(&tasks)),
        &[],
        "episode 1 (rows 5..9) has no task",
    );
    let no_tasks: Vec<_> = good.iter().filter(|(n, _)| n != "tasks").cloned().collect();
    bad(
        no_tasks.clone(),
        &[],
        "give the task text of every episode with --task",
    );
    let mut paths = read_paths(&good);
    paths[7] = String::new();
    bad(
        replace("frame_paths", Npy::strings(&paths)),
        &[],
        "episode 1: 'frame_paths' row 7 is blank",
    );
    // A frame of another size.
    let odd = dir.path().join("frames/odd.png");
    ::image::RgbImage::new(8, 8).save(&odd).unwrap();
    let mut paths = read_paths(&good);
    paths[11] = "frames/odd.png".into();
    bad(
        replace("frame_paths", Npy::strings(&paths)),
        &[],
        "episode 2: frame at row 11",
    );
    let input = dir.path().join("data.npz");
    // An array of another length that is not a per-step one (metadata) is copied as it is.
    let mut with_meta = good.clone();
    with_meta.push(("source".to_string(), Npy::text("made by the e2e test")));
    write(&input, &with_meta);
    fails(relabel(&input, &input, &ckpt, &[]), "--out");

    // An interrupted run: episode 2's last frame is missing, so the run stops there with
    // episodes 0 and 1 kept in the resume file; once the frame is back it resumes.
    let last = dir.path().join("frames/e2_05.png");
    let keep = std::fs::read(&last).unwrap();
    std::fs::remove_file(&last).unwrap();
    let err = fails(
        relabel(&input, &out, &ckpt, &["--task", "open the drawer"]),
        "episode 2",
    );
    assert!(err.contains("e2_05.png"), "{err}");
    assert!(!out.exists());
    let journal = std::fs::read_to_string(resume_file(&out)).unwrap();
    assert_eq!(journal.lines().count(), 3, "a header and two episodes");
    std::fs::write(&last, keep).unwrap();
    let run = ok(relabel(&input, &out, &ckpt, &["--task", "open the drawer"]));
    let told = String::from_utf8_lossy(&run.stderr);
    assert!(told.contains("resuming: 2 of 3 episodes"), "{told}");
    assert!(!resume_file(&out).exists());
    assert_eq!(
        read(&out, "source").to_strings().unwrap(),
        vec!["made by the e2e test"]
    );
    let fresh = dir.path().join("fresh.npz");
    ok(relabel(
        &input,
        &fresh,
        &ckpt,
        &["--task", "open the drawer"],
    ));
    assert_eq!(read(&out, "values"), read(&fresh, "values"));
    // Other settings (here the mode) do not reuse the file of an interrupted run.
    let other = dir.path().join("other.npz");
    std::fs::write(resume_file(&other), journal).unwrap();
    let run = ok(relabel(
        &input,
        &other,
        &ckpt,
        &["--task", "open the drawer", "--mode", "frozen"],
    ));
    let told = String::from_utf8_lossy(&run.stderr);
    assert!(
        told.contains("other settings or input; starting over"),
        "{told}"
    );
    assert_ne!(read(&other, "values"), read(&fresh, "values"));
}

fn read_paths(arrays: &[(String, Npy)]) -> Vec<String> {
    let paths = &arrays.iter().find(|(n, _)| n == "frame_paths").unwrap().1;
    paths.to_strings().unwrap()
}
