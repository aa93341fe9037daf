#!/usr/bin/env python3
"""Builds a small synthetic LeRobot dataset (v3.0 or v2.1 layout) for vita's Rust tests.

    python scripts/lerobot/make_dataset.py --out DIR --version v3.0 \
        [--lengths 5,4,6] [--fps 10] [--size 48x64] [--cameras top,wrist] [--codec libsvtav1|libx264] \
        [--episodes-per-file 2] [--tasks "put the red block on the plate|open the drawer"] [--break KIND]

The layout follows docs/dev/LEROBOT_FORMAT.md (no lerobot needed, only pyarrow/pandas/numpy/pillow and
ffmpeg: $VITA_FFMPEG, else imageio_ffmpeg's binary). Episode e has lengths[e] frames and task
tasks[e % len(tasks)]; `index` runs over all episodes in order; timestamp = frame_index / fps (float32).
  v3.0: meta/{info.json,stats.json,tasks.parquet}, meta/episodes/chunk-000/file-000.parquet,
        data/chunk-000/file-NNN.parquet and videos/<key>/chunk-000/file-NNN.mp4, K episodes per file
        (mp4s are per-episode encodes joined by ffmpeg's concat demuxer with -c copy).
  v2.1: meta/{info.json,episodes.jsonl,tasks.jsonl,episodes_stats.jsonl},
        data/chunk-000/episode_NNNNNN.parquet, videos/chunk-000/<key>/episode_NNNNNN.mp4.
Every frame is a flat background whose colour is a fixed function of (camera, global index) (R3
walk through the RGB cube, channels kept in [40, 190]) with a light square that moves with
frame_index, so a test can match a decoded frame to its source by nearest neighbour. The sources
are written, outside the LeRobot folders, as
  DIR/expected/<camera>/episode_<e:06d>/frame_<k:06d>.png
  DIR/expected/expected.json   version, fps, cameras, per-episode length/task/task_index/from_index, the
                               frames' PNG paths (relative to expected/), where each episode's data and
                               video live (v3: + from_timestamp), and "broken" when --break was given
  DIR/expected/manifest.jsonl  one line per episode, first camera only: {"id", "task", "frames"}
--image-cameras NAMES adds cameras of dtype "image": PNG bytes inside the data tables (the HF Image struct
{bytes, path}), as LeRobot stores image features; they come after the video cameras.
--break KIND damages the dataset afterwards for error tests: truncated-data, missing-video, short-video,
truncated-episodes (v3.0) or bad-episodes-jsonl (v2.1); expected.json's "broken" says what it hit.
"""
import argparse
import io
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image

BREAKS = {"v3.0": ["truncated-data", "missing-video", "short-video", "truncated-episodes"],
          "v2.1": ["truncated-data", "missing-video", "short-video", "bad-episodes-jsonl"]}
CODEC_NAME = {"libsvtav1": "av1", "libx264": "h264"}
# Roberts' R3 sequence: (camera, index) -> colours far apart (mean abs diff >= 48 between neighbours)
R3 = np.array([1 / 1.2207440846057596 ** p for p in (1, 2, 3)])


def ffmpeg_exe():
    if os.environ.get("VITA_FFMPEG"):
        return os.environ["VITA_FFMPEG"]
    import imageio_ffmpeg
    return imageio_ffmpeg.get_ffmpeg_exe()


def run(cmd, stdin=None):
    p = subprocess.run(cmd, input=stdin, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    if p.returncode != 0:
        sys.exit(f"command failed ({p.returncode}): {' '.join(cmd)}\n{p.stderr.decode(errors='replace')[-3000:]}")
    return p.stdout


def make_frame(cam, gidx, k, h, w):
    """Background hue from (camera, global index), brightness from camera, square from frame_index."""
    rgb = (0.5 + (gidx * len(ALL_CAMERAS) + cam) * R3) % 1.0  # low-discrepancy walk through the RGB cube
    img = np.empty((h, w, 3), np.uint8)
    img[:] = np.round(40 + 150 * rgb).astype(np.uint8)  # stays within [40, 190], away from yuv extremes
    sq = max(4, (min(h, w) // 3) // 4 * 4)
    nx, ny = (w - sq) // 4 + 1, (h - sq) // 4 + 1
    x, y = 4 * ((k * 3) % nx), 4 * ((k * 2 + cam) % ny)
    img[y:y + sq, x:x + sq] = 215
    return img


def encode(frames, path, fps, codec):
    h, w = frames.shape[1:3]
    cmd = [FFMPEG, "-y", "-v", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}", "-r", str(fps),
           "-i", "-", "-c:v", codec, "-pix_fmt", "yuv420p", "-g", "2"]
    cmd += ["-preset", "ultrafast", "-crf", "10"] if codec == "libx264" else ["-preset", "8", "-crf", "20"]
    run(cmd + ["-an", path], stdin=np.ascontiguousarray(frames).tobytes())


def write_video(clips, path, fps, codec):
    """One mp4 from several episodes: per-episode encodes, then concat demuxer + stream copy (as lerobot)."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    if len(clips) == 1 and args.version == "v2.1":
        encode(clips[0], path, fps, codec)
        return
    tmps = []
    for i, clip in enumerate(clips):
        tmps.append(os.path.abspath(f"{path}.part{i:03d}.mp4"))
        encode(clip, tmps[-1], fps, codec)
    lst = path + ".concat.txt"
    with open(lst, "w") as f:
        f.writelines(f"file '{t}'\n" for t in tmps)
    run([FFMPEG, "-y", "-v", "error", "-f", "concat", "-safe", "0", "-i", lst, "-c", "copy",
         "-movflags", "+faststart", path])
    for t in tmps + [lst]:
        os.remove(t)


def count_frames(path, h, w):
    raw = run([FFMPEG, "-v", "error", "-i", path, "-map", "0:v:0", "-fps_mode", "passthrough",
               "-f", "rawvideo", "-pix_fmt", "rgb24", "-"])
    if len(raw) % (h * w * 3):
        sys.exit(f"{path}: decoded {len(raw)} bytes, not a whole number of {w}x{h} frames")
    return len(raw) // (h * w * 3)


def check_video(path, n, h, w):
    got = count_frames(path, h, w)
    if got != n:
        sys.exit(f"{path}: decodes to {got} frames, expected {n}")


def stats(a):
    a = np.asarray(a, np.float64)
    a = a.reshape(len(a), -1) if a.ndim <= 2 else a
    if a.ndim == 4:  # frames (N,H,W,3) -> per-channel (3,1,1) in [0,1], as lerobot
        x = a.transpose(0, 3, 1, 2).reshape(len(a), 3, -1) / 255.0
        f = lambda g: g(g(x, axis=2), axis=0).reshape(3, 1, 1).tolist()
        return {"min": f(np.min), "max": f(np.max), "mean": x.mean(axis=(0, 2)).reshape(3, 1, 1).tolist(),
                "std": x.std(axis=(0, 2)).reshape(3, 1, 1).tolist(), "count": [len(a)]}
    return {"min": a.min(0).tolist(), "max": a.max(0).tolist(), "mean": a.mean(0).tolist(),
            "std": a.std(0).tolist(), "count": [len(a)]}


def png_bytes(img):
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    return buf.getvalue()


def data_table(e, n, start, task_index):
    g = np.arange(start, start + n)
    state = np.stack([g * 0.1, np.sin(g), np.full(n, float(e))], 1).astype(np.float32)
    action = (state * 2.0 + 0.5).astype(np.float32)
    fsl = lambda v: pa.FixedSizeListArray.from_arrays(pa.array(v.reshape(-1), pa.float32()), 3)
    cols = {"observation.state": fsl(state), "action": fsl(action),
            "timestamp": pa.array((np.arange(n) / FPS).astype(np.float32), pa.float32()),
            "frame_index": pa.array(np.arange(n), pa.int64()), "episode_index": pa.array(np.full(n, e), pa.int64()),
            "index": pa.array(g, pa.int64()), "task_index": pa.array(np.full(n, task_index), pa.int64())}
    # dtype "image" cameras: the HF Image struct {bytes, path}, PNG bytes embedded (as on the Hub)
    image = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    for c in IMAGE_CAMERAS:
        cols[f"observation.images.{c}"] = pa.array(
            [{"bytes": png_bytes(f), "path": None} for f in frames[c][e]], image)
    return pa.table(cols), state, action


def features(h, w):
    vec = lambda names: {"dtype": "float32", "shape": [3], "names": names}
    feats = {"observation.state": vec(["x", "y", "z"]), "action": vec(["dx", "dy", "dz"])}
    for cam in CAMERAS:
        feats[f"observation.images.{cam}"] = {
            "dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"],
            "info": {"video.height": h, "video.width": w, "video.codec": CODEC_NAME[args.codec],
                     "video.pix_fmt": "yuv420p", "video.is_depth_map": False, "video.fps": FPS,
                     "video.channels": 3, "has_audio": False}}
    for cam in IMAGE_CAMERAS:
        feats[f"observation.images.{cam}"] = {"dtype": "image", "shape": [h, w, 3],
                                              "names": ["height", "width", "channels"]}
    feats["timestamp"] = {"dtype": "float32", "shape": [1], "names": None}
    for k in ["frame_index", "episode_index", "index", "task_index"]:
        feats[k] = {"dtype": "int64", "shape": [1], "names": None}
    return feats


def write_json(path, obj, lines=False):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        if lines:
            f.writelines(json.dumps(o) + "\n" for o in obj)
        else:
            json.dump(obj, f, indent=4)
            f.write("\n")


def truncate_half(path):
    size = os.path.getsize(path)
    with open(path, "r+b") as f:
        f.truncate(size // 2)


ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
ap.add_argument("--out", required=True)
ap.add_argument("--version", required=True, choices=["v3.0", "v2.1"])
ap.add_argument("--lengths", default="5,4,6")
ap.add_argument("--fps", type=int, default=10)
ap.add_argument("--size", default="48x64", help="HxW, both even (yuv420p)")
ap.add_argument("--cameras", default="top,wrist")
ap.add_argument("--image-cameras", default="", help="cameras stored as PNG bytes in the data tables (dtype image)")
ap.add_argument("--codec", default="libsvtav1", choices=sorted(CODEC_NAME))
ap.add_argument("--episodes-per-file", type=int, default=2, help="v3.0 only")
ap.add_argument("--tasks", default="put the red block on the plate|open the drawer")
ap.add_argument("--break", dest="brk", choices=sorted(set(BREAKS["v3.0"] + BREAKS["v2.1"])))
args = ap.parse_args()

FFMPEG, FPS = ffmpeg_exe(), args.fps
LENGTHS = [int(x) for x in args.lengths.split(",")]
H, W = (int(x) for x in args.size.lower().split("x"))
CAMERAS = [c for c in args.cameras.split(",") if c]
IMAGE_CAMERAS = [c for c in args.image_cameras.split(",") if c]
ALL_CAMERAS = CAMERAS + IMAGE_CAMERAS
TASKS = args.tasks.split("|")
KEYS = [f"observation.images.{c}" for c in CAMERAS]
if H % 2 or W % 2 or min(LENGTHS) < 1 or FPS < 1 or args.episodes_per_file < 1 or not TASKS:
    sys.exit("need even H and W, lengths >= 1, fps >= 1, episodes-per-file >= 1, at least one task")
if args.brk and args.brk not in BREAKS[args.version]:
    sys.exit(f"--break {args.brk} is not available for {args.version}: {BREAKS[args.version]}")
if args.brk in ("missing-video", "short-video") and not CAMERAS:
    sys.exit(f"--break {args.brk} needs a camera")
if args.brk in ("truncated-data", "missing-video") and len(LENGTHS) < 2:
    sys.exit(f"--break {args.brk} needs at least 2 episodes")
OUT = os.path.abspath(args.out)
V3 = args.version == "v3.0"
K = args.episodes_per_file if V3 else 1
for sub in ["meta", "data", "videos", "expected"]:
    shutil.rmtree(os.path.join(OUT, sub), ignore_errors=True)

N_EP, TOTAL = len(LENGTHS), sum(LENGTHS)
starts = np.concatenate([[0], np.cumsum(LENGTHS)]).astype(int).tolist()
task_of = [e % len(TASKS) for e in range(N_EP)]
file_of = [e // K for e in range(N_EP)]  # data and video file index (v3), all in chunk-000
groups = [list(range(f * K, min(N_EP, (f + 1) * K))) for f in range((N_EP + K - 1) // K)]
frames = {c: [np.stack([make_frame(ci, starts[e] + k, k, H, W) for k in range(LENGTHS[e])]) for e in range(N_EP)]
          for ci, c in enumerate(ALL_CAMERAS)}


def data_path(e):
    return f"data/chunk-000/file-{file_of[e]:03d}.parquet" if V3 else f"data/chunk-000/episode_{e:06d}.parquet"


def video_path(cam, e):
    key = f"observation.images.{cam}"
    return (f"videos/{key}/chunk-000/file-{file_of[e]:03d}.mp4" if V3
            else f"videos/chunk-000/{key}/episode_{e:06d}.mp4")


def from_ts(e):
    return sum(LENGTHS[i] for i in groups[file_of[e]] if i < e) / FPS if V3 else 0.0


def build_videos(cam, group, drop_last=0):
    clips = [frames[cam][e] for e in group]
    clips[-1] = clips[-1][:len(clips[-1]) - drop_last]
    path = os.path.join(OUT, video_path(cam, group[0]))
    write_video(clips, path, FPS, args.codec)
    check_video(path, sum(len(c) for c in clips), H, W)


# data parquet files, one row group per episode (as lerobot's writer)
all_state, all_action, ep_stats = [], [], []
for group in groups:
    path = os.path.join(OUT, data_path(group[0]))
    os.makedirs(os.path.dirname(path), exist_ok=True)
    writer = None
    for e in group:
        t, state, action = data_table(e, LENGTHS[e], starts[e], task_of[e])
        writer = writer or pq.ParquetWriter(path, t.schema, compression="snappy", use_dictionary=True)
        writer.write_table(t)
        all_state.append(state)
        all_action.append(action)
        st = {"observation.state": stats(state), "action": stats(action)}
        st.update({k: stats(t[k].to_numpy()) for k in ["timestamp", "frame_index", "episode_index", "index",
                                                       "task_index"]})
        st.update({key: stats(frames[c][e]) for c, key in zip(CAMERAS, KEYS)})
        ep_stats.append({"episode_index": e, "stats": st})
    writer.close()

for cam in CAMERAS:
    for group in groups:
        build_videos(cam, group)

# metadata
info = {"codebase_version": args.version, "robot_type": "synthetic", "total_episodes": N_EP, "total_frames": TOTAL,
        "total_tasks": len(TASKS)}
if V3:
    info.update({"chunks_size": 1000, "data_files_size_in_mb": 100, "video_files_size_in_mb": 200})
else:
    info.update({"total_videos": N_EP * len(CAMERAS), "total_chunks": 1, "chunks_size": 1000})
info.update({"fps": FPS, "splits": {"train": f"0:{N_EP}"},
             "data_path": ("data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet" if V3
                           else "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"),
             "video_path": None if not CAMERAS else (
                 "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4" if V3
                 else "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"),
             "features": features(H, W)})
write_json(os.path.join(OUT, "meta/info.json"), info)
if V3:
    pd.DataFrame({"task_index": list(range(len(TASKS)))}, index=pd.Index(TASKS, name="task")).to_parquet(
        os.path.join(OUT, "meta/tasks.parquet"))
    fields = [("episode_index", pa.int64()), ("tasks", pa.list_(pa.string())), ("length", pa.int64()),
              ("data/chunk_index", pa.int64()), ("data/file_index", pa.int64()),
              ("dataset_from_index", pa.int64()), ("dataset_to_index", pa.int64())]
    for key in KEYS:
        fields += [(f"videos/{key}/chunk_index", pa.int64()), (f"videos/{key}/file_index", pa.int64()),
                   (f"videos/{key}/from_timestamp", pa.float64()), (f"videos/{key}/to_timestamp", pa.float64())]
    fields += [("meta/episodes/chunk_index", pa.int64()), ("meta/episodes/file_index", pa.int64())]
    rows = []
    for e in range(N_EP):
        row = {"episode_index": e, "tasks": [TASKS[task_of[e]]], "length": LENGTHS[e], "data/chunk_index": 0,
               "data/file_index": file_of[e], "dataset_from_index": starts[e], "dataset_to_index": starts[e + 1]}
        for key in KEYS:
            row.update({f"videos/{key}/chunk_index": 0, f"videos/{key}/file_index": file_of[e],
                        f"videos/{key}/from_timestamp": from_ts(e),
                        f"videos/{key}/to_timestamp": from_ts(e) + LENGTHS[e] / FPS})
        rows.append({**row, "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
    os.makedirs(os.path.join(OUT, "meta/episodes/chunk-000"), exist_ok=True)
    pq.write_table(pa.Table.from_pylist(rows, schema=pa.schema(fields)),
                   os.path.join(OUT, "meta/episodes/chunk-000/file-000.parquet"), compression="snappy")
    st = {"observation.state": stats(np.concatenate(all_state)), "action": stats(np.concatenate(all_action))}
    st.update({key: stats(np.concatenate(frames[c])) for c, key in zip(CAMERAS, KEYS)})
    write_json(os.path.join(OUT, "meta/stats.json"), st)
else:
    write_json(os.path.join(OUT, "meta/episodes.jsonl"), [
        {"episode_index": e, "tasks": [TASKS[task_of[e]]], "length": LENGTHS[e]} for e in range(N_EP)], lines=True)
    write_json(os.path.join(OUT, "meta/tasks.jsonl"), [
        {"task_index": i, "task": t} for i, t in enumerate(TASKS)], lines=True)
    write_json(os.path.join(OUT, "meta/episodes_stats.jsonl"), ep_stats, lines=True)

# expected/: source frames and what a reader should find
exp_eps, manifest = [], []
for e in range(N_EP):
    paths = {c: [f"{c}/episode_{e:06d}/frame_{k:06d}.png" for k in range(LENGTHS[e])] for c in ALL_CAMERAS}
    for c in ALL_CAMERAS:
        os.makedirs(os.path.join(OUT, "expected", c, f"episode_{e:06d}"), exist_ok=True)
        for k, p in enumerate(paths[c]):
            Image.fromarray(frames[c][e][k]).save(os.path.join(OUT, "expected", p))
    exp_eps.append({"episode_index": e, "length": LENGTHS[e], "task": TASKS[task_of[e]], "task_index": task_of[e],
                    "from_index": starts[e], "data_file": data_path(e),
                    "videos": {c: {"file": video_path(c, e), "from_timestamp": from_ts(e)} for c in CAMERAS},
                    "frames": paths})
    if ALL_CAMERAS:
        manifest.append({"id": f"episode_{e:06d}", "task": TASKS[task_of[e]], "frames": paths[ALL_CAMERAS[0]]})
expected = {"version": args.version, "fps": FPS, "height": H, "width": W, "codec": args.codec,
            "cameras": CAMERAS, "image_cameras": IMAGE_CAMERAS, "tasks": TASKS, "total_frames": TOTAL, "episodes": exp_eps}

# --break: damage after building
if args.brk:
    last, cam0 = N_EP - 1, CAMERAS[0] if CAMERAS else None
    if args.brk == "truncated-data":
        broken = {"episode": 1, "file": data_path(1), "episodes": groups[file_of[1]]}
        truncate_half(os.path.join(OUT, data_path(1)))
    elif args.brk == "missing-video":
        broken = {"episode": 1, "file": video_path(cam0, 1), "episodes": groups[file_of[1]]}
        os.remove(os.path.join(OUT, video_path(cam0, 1)))
    elif args.brk == "short-video":
        if LENGTHS[last] < 3:
            sys.exit("--break short-video needs a last episode of at least 3 frames")
        broken = {"episode": last, "file": video_path(cam0, last), "frames_in_episode": LENGTHS[last] - 2,
                  "frames_in_file": sum(LENGTHS[i] for i in groups[file_of[last]]) - 2}
        build_videos(cam0, groups[file_of[last]], drop_last=2)
    elif args.brk == "truncated-episodes":
        broken = {"episode": 0, "file": "meta/episodes/chunk-000/file-000.parquet"}
        truncate_half(os.path.join(OUT, broken["file"]))
    else:  # bad-episodes-jsonl: a non-JSON line after episode 0's line
        broken = {"episode": 1, "file": "meta/episodes.jsonl", "line": 2}
        path = os.path.join(OUT, broken["file"])
        lines = open(path).readlines()
        with open(path, "w") as f:
            f.writelines(lines[:1] + ["this is not json {\n"] + lines[1:])
    expected["broken"] = {"kind": args.brk, **broken}

write_json(os.path.join(OUT, "expected/expected.json"), expected)
write_json(os.path.join(OUT, "expected/manifest.jsonl"), manifest, lines=True)
n_files = len(groups) if V3 else N_EP
print(f"wrote LeRobot {args.version} dataset to {OUT}: {N_EP} episodes, {TOTAL} frames, {len(TASKS)} tasks, "
      f"{n_files} data file(s), {n_files * len(CAMERAS)} {args.codec} video(s) of {W}x{H}@{FPS}fps for "
      f"{CAMERAS}; expected frames in {OUT}/expected" + (f"; broken: {args.brk}" if args.brk else ""))
