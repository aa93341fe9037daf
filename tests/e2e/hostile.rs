//! Hostile input, second round (issue 35): every frame source held to one size rule read from
//! headers before anything is allocated, outputs checked before the work that writes them,
//! resume files that cannot smuggle values in, damaged checkpoints named, and messages that
//! say what is wrong once. Each case runs the real binary on the input and checks the exit
//! code, the message and that nothing partial is left.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use vita::crates::store::npz::{Dtype, Npy, NpzReader};
use vita::relabel::resume_file;
use vita_tests::{self as common, ok, s, vita};

use crate::eval::{shared, shared_checkpoint};
use crate::hardening::{encoder_json, files, library_store, refused};
use crate::relabel::{dataset, write};

/// `vita relabel` of `input` into `out` with VLM-CL on the tiny encoder (no training needed).
fn relabel(input: &Path, out: &Path, extra: &[&str]) -> Output {
    let encoder = &shared().encoder;
    let mut args = vec!["relabel", "--input", s(input), "--out", s(out)];
    args.extend(["--method", "vlm-cl", "--encoder", s(encoder)]);
    args.extend(extra);
    vita(&args)
}

/// Runs the venv's Python on `code` with `args` (NumPy is installed by the bootstrap).
fn python(code: &str, args: &[&str]) {
    let mut all = vec!["-c", code];
    all.extend(args);
    common::python_ok(all);
}

/// `vita` with extra environment variables.
fn vita_env(args: &[&str], env: &[(&str, &Path)]) -> Output {
    let mut cmd = Command::new(common::vita_exe());
    cmd.args(args);
    for (k, v) in env {
        cmd.env(k, v);
    }
    cmd.output().expect("run vita")
}

/// A one-line manifest of the video `video` (relative to the manifest's folder).
fn video_manifest(dir: &Path, video: &str) -> PathBuf {
    let manifest = dir.join("videos.jsonl");
    std::fs::write(
        &manifest,
        format!("{{\"id\": \"v\", \"task\": \"open the drawer\", \"video\": \"{video}\"}}\n"),
    )
    .unwrap();
    manifest
}

/// Cause 1: an npz entry whose header claims 60 GB (`tasks` of 15 strings of 10⁹ characters)
/// in a file of a few KB is refused from the header, before anything of that size is
/// allocated.
#[test]
fn an_npz_header_claiming_a_huge_array_is_refused_before_allocating() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("bomb.npz");
    let mut arrays = dataset(dir.path(), true);
    arrays.retain(|(n, _)| n != "tasks");
    write(&input, &arrays);
    // Append a tasks.npy whose header says 15 × 4·10⁹ bytes over 16 bytes.
    python(
        r#"
import sys, zipfile
header = "{'descr': '<U1000000000', 'fortran_order': False, 'shape': (15,), }"
header += " " * ((64 - (10 + len(header) + 1) % 64) % 64) + "\n"
npy = b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header.encode() + bytes(16)
with zipfile.ZipFile(sys.argv[1], "a") as z:
    z.writestr("tasks.npy", npy)
"#,
        &[s(&input)],
    );
    let out = dir.path().join("out.npz");
    refused(
        relabel(&input, &out, &[]),
        &[
            "bomb.npz",
            "array 'tasks'",
            "60000000000 bytes",
            "the entry holds 16 bytes",
        ],
    );
    assert_eq!(files(dir.path()), ["bomb.npz"], "nothing written");
}

/// Cause 2: frames inside an npz are held to the aspect limit and `--max-pixels`, from the
/// array's header, before a frame is read.
#[test]
fn npz_frames_are_held_to_the_image_limits_from_the_header() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.npz");
    // Two frames of 1 × 60000 pixels (an aspect ratio of 60000:1).
    let mut strip = dataset(dir.path(), true);
    let n = 15;
    strip.retain(|(name, _)| name != "frames");
    strip.push((
        "frames".into(),
        Npy {
            dtype: Dtype::Uint(1),
            shape: vec![n, 1, 4000, 3],
            data: vec![7u8; n * 4000 * 3],
        },
    ));
    let input = dir.path().join("strip.npz");
    write(&input, &strip);
    refused(
        relabel(&input, &out, &[]),
        &[
            "strip.npz",
            "array 'frames' holds frames of 4000 × 1 pixels",
            "aspect ratio beyond 100:1",
        ],
    );
    // Real frames (32 × 24) over a limit the user set: named with the flag that raises it.
    let input = dir.path().join("data.npz");
    write(&input, &dataset(dir.path(), true));
    refused(
        relabel(&input, &out, &["--max-pixels", "500"]),
        &[
            "32 × 24 = 768 pixels, more than the limit of 500",
            "--max-pixels",
        ],
    );
    for name in ["out.npz", ".out.npz.relabel.jsonl", ".out.npz.vita.lock"] {
        assert!(!dir.path().join(name).exists(), "{name} left behind");
    }
    ok(relabel(&input, &out, &["--max-pixels", "768"]));
}

/// Cause 3: video frames are held to `--max-pixels` and the aspect limit at the first frame's
/// header, in `vita score` and in `vita encode` (which records the skip, naming the file once).
#[test]
fn video_frames_are_held_to_the_image_limits() {
    let dir = tempfile::tempdir().unwrap();
    let ffmpeg = common::ffmpeg();
    let strip = dir.path().join("strip.mkv");
    let made = Command::new(&ffmpeg)
        .args([
            "-v",
            "error",
            "-f",
            "lavfi",
            "-i",
            "color=c=red:s=2000x16:r=10",
        ])
        .args(["-frames:v", "3", "-c:v", "ffv1", "-y"])
        .arg(&strip)
        .status()
        .unwrap();
    assert!(made.success());
    let encoder = &shared().encoder;
    let score = |video: &Path, extra: &[&str]| {
        let mut args = vec!["score", "--method", "vlm-cl", "--encoder", s(encoder)];
        args.extend(["--video", s(video), "--task", "open the drawer"]);
        args.extend(extra);
        vita_env(&args, &[("VITA_FFMPEG", ffmpeg.as_path())])
    };
    refused(
        score(&strip, &[]),
        &["strip.mkv", "2000 × 16 pixels", "aspect ratio beyond 100:1"],
    );
    let clip = dir.path().join("clip.mp4");
    common::make_video(&ffmpeg, &clip, 4);
    refused(
        score(&clip, &["--max-pixels", "1000"]),
        &["clip.mp4", "160 × 120 = 19200 pixels", "--max-pixels"],
    );
    ok(score(&clip, &[]));
    // vita encode: the trajectory is skipped and recorded; the message names the file once.
    let manifest = video_manifest(dir.path(), "clip.mp4");
    let store = dir.path().join("store");
    let args = [
        "encode",
        "--encoder",
        s(encoder),
        "--manifest",
        s(&manifest),
        "--out",
        s(&store),
        "--max-pixels",
        "1000",
        "--strict",
    ];
    let err = refused(
        vita_env(&args, &[("VITA_FFMPEG", ffmpeg.as_path())]),
        &["skipped v:"],
    );
    let line = err.lines().find(|l| l.contains("skipped v:")).unwrap();
    assert!(line.contains("160 × 120 = 19200 pixels"), "{line}");
    assert_eq!(line.matches("clip.mp4").count(), 1, "{line}");
    assert!(line.contains("--max-pixels"), "{line}");
    let errors = std::fs::read_to_string(store.join("errors.jsonl")).unwrap();
    assert!(errors.contains("`max_pixels`"), "{errors}");
}

/// An ffmpeg that does not run stops `vita encode` of videos at once, before a store is begun,
/// instead of skipping every video and exiting 0 with an empty store.
#[test]
fn encoding_videos_without_an_ffmpeg_stops_before_the_store_is_made() {
    let dir = tempfile::tempdir().unwrap();
    common::make_video(&common::ffmpeg(), &dir.path().join("clip.mp4"), 3);
    let manifest = video_manifest(dir.path(), "clip.mp4");
    let store = dir.path().join("store");
    let nowhere = dir.path().join("no-ffmpeg-here");
    let args = [
        "encode",
        "--encoder",
        s(&shared().encoder),
        "--manifest",
        s(&manifest),
        "--out",
        s(&store),
    ];
    refused(
        vita_env(&args, &[("VITA_FFMPEG", nowhere.as_path())]),
        &[
            "ffmpeg is needed",
            "no-ffmpeg-here (VITA_FFMPEG)",
            "install ffmpeg",
        ],
    );
    assert!(!store.exists(), "no store begun");
}

/// The output of `vita relabel` is checked before any work: a folder, a missing folder, a
/// second run; a temporary file a killed run left is cleaned by the next one; an error in the
/// first episode leaves no resume file.
#[test]
fn relabel_checks_its_output_first_and_leaves_nothing_of_a_failed_run() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("data.npz");
    write(&input, &dataset(dir.path(), false));
    let before = files(dir.path());
    // An existing folder as --out: refused at once, the folder untouched.
    let folder = dir.path().join("outdir");
    std::fs::create_dir(&folder).unwrap();
    refused(
        relabel(&input, &folder, &[]),
        &["--out", "outdir", "is a folder"],
    );
    assert!(files(&folder).is_empty());
    // A folder that does not exist: named, not created.
    let deep = dir.path().join("nodir/x/out.npz");
    refused(
        relabel(&input, &deep, &[]),
        &["--out", "nodir/x does not exist", "mkdir -p"],
    );
    assert!(!dir.path().join("nodir").exists());
    // The first episode's frame is missing: the run stops with no resume file left.
    let first = dir.path().join("frames/e0_00.png");
    let keep = std::fs::read(&first).unwrap();
    std::fs::remove_file(&first).unwrap();
    let out = dir.path().join("out.npz");
    refused(relabel(&input, &out, &[]), &["episode 0", "e0_00.png"]);
    std::fs::write(&first, keep).unwrap();
    assert_eq!(files(dir.path()), before, "nothing written");
    // What a run killed during its final write left: a temporary beside the output, and the
    // lock file it held. The next run cleans both.
    std::fs::write(dir.path().join(".tmp-999999-out.npz"), b"half an archive").unwrap();
    std::fs::write(dir.path().join(".out.npz.vita.lock"), b"{}").unwrap();
    ok(relabel(&input, &out, &[]));
    let mut want = before.clone();
    want.push("out.npz".into());
    want.sort();
    assert_eq!(files(dir.path()), want);
}

/// A resume file's lines carry a check: a value edited to 7.5 is not copied into the output,
/// the episode is scored again (and the run says so).
#[test]
fn an_edited_resume_file_is_not_trusted() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("data.npz");
    write(&input, &dataset(dir.path(), false));
    let fresh = dir.path().join("fresh.npz");
    ok(relabel(&input, &fresh, &[]));
    // Interrupt a run at episode 2 (its last frame missing): episodes 0 and 1 are kept.
    let last = dir.path().join("frames/e2_05.png");
    let keep = std::fs::read(&last).unwrap();
    std::fs::remove_file(&last).unwrap();
    let out = dir.path().join("out.npz");
    refused(
        relabel(&input, &out, &[]),
        &[
            "2 finished episode(s) are kept in",
            "a rerun with the same settings resumes",
            "e2_05.png",
        ],
    );
    std::fs::write(&last, keep).unwrap();
    let journal = resume_file(&out);
    let text = std::fs::read_to_string(&journal).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    assert_eq!(lines.len(), 3, "{text}");
    let mut edited: serde_json::Value = serde_json::from_str(&lines[1]).unwrap();
    edited["values"][0] = serde_json::json!(7.5);
    lines[1] = edited.to_string();
    std::fs::write(&journal, lines.join("\n") + "\n").unwrap();
    let run = ok(relabel(&input, &out, &[]));
    let told = String::from_utf8_lossy(&run.stderr);
    assert!(told.contains("resuming: 1 of 3 episodes"), "{told}");
    assert!(
        told.contains("1 line(s)") && told.contains("do not match their check"),
        "{told}"
    );
    let values = |p: &Path| NpzReader::open(p).unwrap().read("values").unwrap();
    assert_eq!(values(&out), values(&fresh));
    assert!(!journal.exists());
}

/// An object-dtype `tasks` array (NumPy's pickled strings) is named with how to convert it.
#[test]
fn an_object_dtype_array_says_how_to_convert_it() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("data.npz");
    write(&input, &dataset(dir.path(), true));
    python(
        r#"
import sys, numpy as np
d = dict(np.load(sys.argv[1]))
d["tasks"] = np.array([str(t) for t in d["tasks"]], dtype=object)
np.savez(sys.argv[1], **d)
"#,
        &[s(&input)],
    );
    let out = dir.path().join("out.npz");
    refused(
        relabel(&input, &out, &[]),
        &["tasks", "element type |O", "np.array(values, dtype=str)"],
    );
    assert!(!out.exists());
}

/// A checkpoint whose weights are huge (a diverged run: 2.7e15) or whose model file is cut
/// short is refused at load, naming the tensor and its magnitude or the truncation.
#[test]
fn diverged_and_truncated_checkpoints_are_refused_at_load() {
    let dir = tempfile::tempdir().unwrap();
    let sh = shared();
    let manifest = std::fs::read_to_string(sh.store.join("manifest.jsonl")).unwrap();
    let id = serde_json::from_str::<serde_json::Value>(manifest.lines().next().unwrap()).unwrap()
        ["id"]
        .as_str()
        .unwrap()
        .to_string();
    let copy = |from: &Path, to: &Path| {
        std::fs::create_dir_all(to).unwrap();
        for e in std::fs::read_dir(from).unwrap() {
            let e = e.unwrap();
            if e.path().is_file() {
                std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
            }
        }
    };
    let score = |ckpt: &Path| {
        vita(&[
            "score",
            "--checkpoint",
            s(ckpt),
            "--store",
            s(&sh.store),
            "--id",
            id.as_str(),
        ])
    };
    let gru = dir.path().join("gru");
    copy(&shared_checkpoint("clip-gru"), &gru);
    let model = gru.join("model.safetensors");
    let mut named = tch::Tensor::read_safetensors(&model).unwrap();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    let blown: Vec<(String, tch::Tensor)> =
        named.iter().map(|(n, t)| (n.clone(), t * 2.7e15)).collect();
    tch::Tensor::write_safetensors(&blown, &model).unwrap();
    refused(
        score(&gru),
        &[
            "model.safetensors",
            "holds a weight of magnitude",
            "more than 1e6",
            "diverged",
        ],
    );
    let vita_ckpt = dir.path().join("vita");
    copy(&shared_checkpoint("vita"), &vita_ckpt);
    let model = vita_ckpt.join("model.safetensors");
    let bytes = std::fs::read(&model).unwrap();
    std::fs::write(&model, &bytes[..bytes.len() / 2]).unwrap();
    let err = refused(score(&vita_ckpt), &["model.safetensors", "is truncated"]);
    assert!(!err.contains("MetadataIncompleteBuffer"), "{err}");
}

/// A NaN in a store is refused where eval reads it, naming the trajectory, for any method:
/// not counted as the method's divergence.
#[test]
fn eval_refuses_a_nan_feature_instead_of_blaming_the_method() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    library_store(&store, &encoder_json("a"), 4, Some(f32::NAN));
    let out = dir.path().join("eval");
    let args = [
        "eval",
        "--method",
        "vlm-cl",
        "--store",
        s(&store),
        "--out",
        s(&out),
        "--no-ablation",
    ];
    let err = refused(vita(&args), &["traj0", "NaN or infinite"]);
    assert!(!err.contains("diverged"), "{err}");
    assert!(!out.exists());
}

/// `--out` that is a file, for commands that write a folder: named, not "File exists".
#[test]
fn an_output_folder_that_is_a_file_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    library_store(&store, &encoder_json("a"), 2, None);
    let file = dir.path().join("taken");
    std::fs::write(&file, b"mine").unwrap();
    let train = vita(&[
        "train",
        "--store",
        s(&store),
        "--out",
        s(&file),
        "--epochs",
        "1",
    ]);
    let eval = vita(&[
        "eval",
        "--method",
        "clock",
        "--store",
        s(&store),
        "--out",
        s(&file),
        "--no-ablation",
    ]);
    for run in [train, eval] {
        let err = refused(run, &["taken", "is a file, and this output is a folder"]);
        assert!(!err.contains("os error"), "{err}");
    }
    assert_eq!(std::fs::read(&file).unwrap(), b"mine");
}

/// `vita serve` on a port in use says so once, with the OS error once.
#[test]
fn serve_on_a_port_in_use_says_it_once() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let run = vita(&[
        "serve",
        "--method",
        "vlm-cl",
        "--encoder",
        s(&shared().encoder),
        "--addr",
        &addr,
    ]);
    let err = refused(run, &["cannot listen on", "--addr"]);
    let os = err.matches("os error").count();
    assert_eq!(os, 1, "{err}");
}

/// LeRobot datasets: `codebase_version` missing or a number, and `--lerobot FILE`.
#[test]
fn lerobot_version_and_path_mistakes_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let encode = |root: &Path| {
        let out = dir.path().join("store");
        vita(&[
            "encode",
            "--encoder",
            s(&shared().encoder),
            "--lerobot",
            s(root),
            "--out",
            s(&out),
        ])
    };
    let ds = dir.path().join("ds");
    std::fs::create_dir_all(ds.join("meta")).unwrap();
    std::fs::write(ds.join("meta/info.json"), r#"{"fps": 10, "features": {}}"#).unwrap();
    refused(
        encode(&ds),
        &["info.json", "has no field `codebase_version`", "v3.0"],
    );
    std::fs::write(
        ds.join("meta/info.json"),
        r#"{"codebase_version": 3.0, "fps": 10, "features": {}}"#,
    )
    .unwrap();
    refused(
        encode(&ds),
        &["info.json", "`codebase_version` is 3.0, not a string"],
    );
    let file = dir.path().join("info.json");
    std::fs::write(&file, b"{}").unwrap();
    let err = refused(
        encode(&file),
        &["info.json", "is a file, not a folder", "--lerobot"],
    );
    assert!(!err.contains("os error 20"), "{err}");
    assert!(!dir.path().join("store").exists());
}

/// A negative number given to a flag is refused by the flag's own check, not taken for
/// another flag.
#[test]
fn negative_numbers_reach_the_flags_check() {
    let sh = shared();
    for (flag, value, why) in [
        ("--inner-lr", "-1", "expected a positive finite number"),
        (
            "--inner-steps",
            "-3",
            "expected a whole number of at least 1",
        ),
    ] {
        let run = vita(&[
            "score",
            "--method",
            "vlm-cl",
            "--store",
            s(&sh.store),
            "--id",
            "x",
            flag,
            value,
        ]);
        let err = refused(run, &[flag, value, why]);
        assert!(!err.contains("unexpected argument"), "{err}");
    }
}

/// Training notes (the value follows elapsed time; the head is near-constant) are said when
/// their reading changes, not on every epoch.
#[test]
fn training_notes_are_said_when_they_change() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    library_store(&store, &encoder_json("a"), 4, None);
    let ckpt = dir.path().join("gru");
    let run = ok(vita(&[
        "train",
        "--method",
        "clip-gru",
        "--store",
        s(&store),
        "--val-store",
        s(&store),
        "--out",
        s(&ckpt),
        "--epochs",
        "6",
    ]));
    let stderr = String::from_utf8_lossy(&run.stderr);
    let log = std::fs::read_to_string(ckpt.join("train_log.jsonl")).unwrap();
    let epochs: Vec<serde_json::Value> = log
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|v| v.get("epoch_done").is_some())
        .collect();
    assert_eq!(epochs.len(), 6);
    // The readings of each epoch, from the log, as the training judges them.
    let flat: Vec<bool> = epochs
        .iter()
        .map(|e| e["val_value_spread"].as_f64().unwrap() < 0.02)
        .collect();
    let timed: Vec<bool> = epochs
        .iter()
        .map(|e| {
            let (f, r) = (
                e["val_voc"].as_f64().unwrap(),
                e["val_voc_reversed"].as_f64().unwrap(),
            );
            f * r > 0.0 && r.abs() >= 0.5 * f.abs()
        })
        .collect();
    let onsets = |v: &[bool]| {
        (0..v.len())
            .filter(|&i| v[i] && (i == 0 || !v[i - 1]))
            .count()
    };
    assert_eq!(
        stderr.matches("the head is still near-constant").count(),
        onsets(&flat),
        "{flat:?}: {stderr}"
    );
    assert_eq!(
        stderr.matches("so the value follows elapsed time").count(),
        onsets(&timed),
        "{timed:?}: {stderr}"
    );
    // Six epochs of a 4-trajectory store: at least one note is due, so the check has teeth.
    assert!(flat.iter().chain(&timed).any(|&b| b), "{stderr}");
}

/// A run killed with SIGKILL part-way (blocked reading episode 2's frame, a FIFO nobody
/// writes, so the kill lands at a known point): the rerun resumes from the two episodes its
/// journal kept, gives the values of an uninterrupted run, and leaves no journal, lock or
/// temporary behind.
#[test]
fn a_relabel_killed_part_way_is_resumed_and_cleaned_by_the_rerun() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("data.npz");
    write(&input, &dataset(dir.path(), false));
    let fresh = dir.path().join("fresh.npz");
    ok(relabel(&input, &fresh, &[]));
    let before = files(dir.path());
    let frame = dir.path().join("frames/e2_00.png");
    let keep = std::fs::read(&frame).unwrap();
    std::fs::remove_file(&frame).unwrap();
    let made = Command::new("mkfifo")
        .arg(&frame)
        .status()
        .expect("run mkfifo");
    assert!(made.success());
    let out = dir.path().join("out.npz");
    let encoder = &shared().encoder;
    let mut child = Command::new(common::vita_exe())
        .args(["relabel", "--input", s(&input), "--out", s(&out)])
        .args(["--method", "vlm-cl", "--encoder", s(encoder)])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("start vita relabel");
    let journal = resume_file(&out);
    let kept = |p: &Path| std::fs::read_to_string(p).map_or(0, |t| t.lines().count());
    let start = std::time::Instant::now();
    while kept(&journal) < 3 {
        assert!(
            child.try_wait().unwrap().is_none(),
            "relabel ended before the FIFO"
        );
        assert!(
            start.elapsed().as_secs() < 120,
            "episodes 0 and 1 not journalled"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    std::fs::remove_file(&frame).unwrap();
    std::fs::write(&frame, keep).unwrap();
    let run = ok(relabel(&input, &out, &[]));
    let told = String::from_utf8_lossy(&run.stderr);
    assert!(told.contains("resuming: 2 of 3 episodes"), "{told}");
    let values = |p: &Path| NpzReader::open(p).unwrap().read("values").unwrap();
    assert_eq!(values(&out), values(&fresh));
    let mut want = before;
    want.push("out.npz".into());
    want.sort();
    assert_eq!(
        files(dir.path()),
        want,
        "no journal, lock or temporary left"
    );
}
