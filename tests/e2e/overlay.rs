//! `vita score --overlay`: a video of the scored frames with their values under them, and
//! the filmstrip of a trajectory, with the tiny encoder on frames made here.

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use vita_tests::{self as common, fails, ok, s, vita};

/// `n` frames of ffmpeg's 160×120 test pattern (it changes from frame to frame) as
/// `dir/im_1.png` … `dir/im_n.png`.
fn frames(ffmpeg: &Path, dir: &Path, n: usize) {
    std::fs::create_dir_all(dir).unwrap();
    let status = Command::new(ffmpeg)
        .args(["-v", "error", "-f", "lavfi", "-i"])
        .args(["testsrc=size=160x120:rate=10", "-frames:v", &n.to_string()])
        .arg(dir.join("im_%d.png"))
        .status()
        .expect("run ffmpeg");
    assert!(status.success());
}

/// `vita score --method vlm-cl` of the frames in `dir` (every 2nd), with `extra` flags and
/// `ffmpeg` as VITA_FFMPEG.
fn score(ffmpeg: &Path, dir: &Path, extra: &[&str]) -> Output {
    let encoder = common::encoder_dir("tiny");
    Command::new(common::vita_exe())
        .args(["score", "--method", "vlm-cl", "--frames", s(dir)])
        .args(["--task", "open the drawer", "--encoder", s(&encoder)])
        .args(["--stride", "2", "--format", "json"])
        .args(extra)
        .env("VITA_FFMPEG", ffmpeg)
        .output()
        .unwrap()
}

/// An RGB image: width, height, pixels.
type Rgb = (u32, u32, Vec<u8>);

/// An image file as RGB.
fn rgb(path: &Path) -> Rgb {
    let image = vita::crates::encoder::load_image(path).unwrap().to_rgb8();
    (image.width(), image.height(), image.into_raw())
}

/// The frames of `video`, decoded by `ffmpeg` into PNGs under `scratch`.
fn decode(ffmpeg: &Path, video: &Path, scratch: &Path) -> Vec<Rgb> {
    std::fs::create_dir_all(scratch).unwrap();
    let status = Command::new(ffmpeg)
        .args(["-v", "error", "-i"])
        .arg(video)
        .arg(scratch.join("f_%04d.png"))
        .status()
        .expect("run ffmpeg");
    assert!(status.success(), "ffmpeg cannot decode {}", video.display());
    names(scratch)
        .iter()
        .map(|n| rgb(&scratch.join(n)))
        .collect()
}

/// The names in `dir`, sorted.
fn names(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

fn mean_rgb(pixels: &[u8]) -> [f64; 3] {
    let mut sum = [0f64; 3];
    for p in pixels.chunks(3) {
        for c in 0..3 {
            sum[c] += p[c] as f64;
        }
    }
    let n = (pixels.len() / 3) as f64;
    sum.map(|v| v / n)
}

#[test]
fn score_overlay_writes_a_video_of_the_scored_frames() {
    let ffmpeg = common::ffmpeg();
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("frames");
    frames(&ffmpeg, &input, 7);
    let out_dir = dir.path().join("videos");
    let video = out_dir.join("clip.mp4");
    let out = ok(score(
        &ffmpeg,
        &input,
        &["--overlay", s(&video), "--overlay-fps", "5"],
    ));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let values = report["values"].as_array().unwrap();
    assert_eq!(values.len(), 4); // im_1, im_3, im_5, im_7
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains(s(&video)), "{stderr}");
    // The video, and no temporary beside it.
    assert_eq!(names(&out_dir), ["clip.mp4"]);

    let decoded = decode(&ffmpeg, &video, &dir.path().join("decoded"));
    assert_eq!(decoded.len(), values.len());
    let (w, h) = (384u32, 288u32); // 160×120 scaled up to 384 wide
    let panel = vita::overlay::PANEL_HEIGHT;
    let top = (w * h * 3) as usize;
    for (k, (fw, fh, raw)) in decoded.iter().enumerate() {
        assert_eq!((*fw, *fh), (w, h + panel));
        // The frame on top is the scored one (im_{2k+1}), scaled: the same colors on average.
        let (_, _, scored) = rgb(&input.join(format!("im_{}.png", 2 * k + 1)));
        let (got, want) = (mean_rgb(&raw[..top]), mean_rgb(&scored));
        assert!(
            got.iter().zip(want).all(|(a, b)| (a - b).abs() < 8.0),
            "frame {k}: {got:?} vs {want:?}"
        );
        // Under it the panel: mostly white.
        let white = mean_rgb(&raw[top..]);
        assert!(white.iter().all(|&c| c > 200.0), "frame {k}: {white:?}");
    }
    // The panel follows the frame: the solid curve and the marker move.
    let diff: u64 = decoded[0].2[top..]
        .iter()
        .zip(&decoded[3].2[top..])
        .map(|(a, b)| a.abs_diff(*b) as u64)
        .sum();
    assert!(diff > 10_000, "{diff}");
}

#[test]
fn overlay_needs_frames_and_a_failing_ffmpeg_leaves_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("frames");
    frames(&common::ffmpeg(), &input, 3);
    // Features have no frames to show: refused before anything runs.
    let video = dir.path().join("clip.mp4");
    let out = vita(&[
        "score",
        "--method",
        "vlm-cl",
        "--features",
        s(&dir.path().join("t.safetensors")),
        "--overlay",
        s(&video),
    ]);
    let err = fails(out, "--overlay");
    let first = err.lines().next().unwrap();
    assert!(
        first.starts_with("error:") && first.contains("--overlay") && first.contains("--features"),
        "{err}"
    );
    assert_eq!(err.lines().filter(|l| l.starts_with("error")).count(), 1);

    // An "ffmpeg" that lists no encoders, writes half a file, complains and fails.
    let fake = dir.path().join("fake-ffmpeg");
    std::fs::write(
        &fake,
        "#!/bin/sh\ncase \"$*\" in *-encoders*) exit 0;; esac\n\
         for a; do last=$a; done\necho half > \"$last\"\necho 'boom: no encoder' >&2\nexit 1\n",
    )
    .unwrap();
    std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).unwrap();
    let out_dir = dir.path().join("videos");
    let video = out_dir.join("clip.mp4");
    let out = score(&fake, &input, &["--overlay", s(&video)]);
    let err = fails(out, "clip.mp4");
    assert!(
        err.contains("boom: no encoder") && err.contains("mpeg4"),
        "{err}"
    );
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(names(&out_dir).is_empty(), "{:?}", names(&out_dir));
}

#[test]
fn filmstrip_of_the_scored_frames() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("frames");
    frames(&common::ffmpeg(), &input, 11);
    let source = vita::FeatureSource::Encode {
        input: vita::FrameInput::Folder(input.clone()),
        task: "open the drawer".into(),
        encoder: PathBuf::from("unused"),
        stride: 1,
        max_frames: Some(10),
        max_pixels: vita::crates::encoder::DEFAULT_MAX_PIXELS,
    };
    let frames = vita::overlay::load_frames(&source).unwrap();
    assert_eq!(frames.len(), 10);
    let rising: Vec<f64> = (0..10).map(|t| t as f64 / 9.0).collect();
    let curve = vita::plot::Curve {
        label: "vita",
        values: &rising,
    };
    let png = dir.path().join("strip.png");
    vita::plot::filmstrip(&png, "open the drawer", &frames, &[curve]).unwrap();
    let (w, h, _) = rgb(&png);
    assert_eq!(
        (w, h),
        (vita::plot::FILMSTRIP_WIDTH, vita::plot::FILMSTRIP_HEIGHT)
    );
    assert_eq!(names(dir.path()), ["frames", "strip.png"]);
}
