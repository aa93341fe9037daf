#!/usr/bin/env python3
"""The encode pipeline (JPEG decode -> preprocess -> image tower) against open_clip's own.

    scripts/bootstrap.sh --tools && cargo build --release && .venv/bin/python scripts/bench_encode.py

Same frames (BridgeData-sized 640x480 JPEGs drawn here), same model (random-init
ViT-B-32-quickgelu, seed 0; exported for the Rust side by scripts/export_openclip.py), same
machine, same thread count (--threads, default 2), batch 32:
  Python: PIL.Image.open + open_clip's transform + model.encode_image under torch.no_grad
  Rust:   target/release/vita encode on the same frames as a BridgeData tree
Both time the frames/s of the pipeline after the model is loaded (`vita encode` prints it).
`vita encode` runs once per precision and `--overlap` setting (decoding the next trajectory
while the tower encodes: off, on). This machine's speed drifts between minutes, so with
--rounds R every pipeline runs once per round, in turn, and the ratio to open_clip is taken
within each round; the table shows the median over rounds (and the range).
"""
import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np
import torch
from PIL import Image, ImageDraw

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import export_openclip  # noqa: E402
import open_clip  # noqa: E402


def frame(seed):
    rng = np.random.default_rng(seed)
    img = Image.fromarray(rng.integers(60, 200, (480, 640, 3), dtype=np.uint8))
    d = ImageDraw.Draw(img)
    for _ in range(6):
        x, y = rng.integers(0, 600), rng.integers(0, 440)
        d.rectangle([x, y, x + 40, y + 40], fill=tuple(int(v) for v in rng.integers(0, 255, 3)))
    return img


def cpu_flags():
    for line in open("/proc/cpuinfo"):
        if line.startswith("flags"):
            return line.split(":", 1)[1].split()
    return []


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--frames", type=int, default=64)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--rounds", type=int, default=1, help="interleaved rounds of every pipeline (default 1)")
    p.add_argument("--overlap", default="off,on", help="vita encode --overlap runs (default off,on)")
    p.add_argument("--precisions", default=None,
                   help="vita encode --precision runs, comma-separated (default fp32,int8, and bf16 "
                        "where the CPU has AMX: without it bf16 runs several times slower than fp32)")
    a = p.parse_args()
    flags = cpu_flags()
    if a.precisions is None:
        a.precisions = "fp32,int8" + (",bf16" if "amx_bf16" in flags else "")
    precisions = [x.strip() for x in a.precisions.split(",") if x.strip()]
    torch.set_num_threads(a.threads)
    work = tempfile.mkdtemp(prefix="vita-bench-")
    try:
        # 8 trajectories of frames/8 frames each.
        per = a.frames // 8
        paths = []
        for t in range(8):
            d = os.path.join(work, f"bridge/bench/raw/traj_group0/traj{t}")
            os.makedirs(os.path.join(d, "images0"))
            with open(os.path.join(d, "lang.txt"), "w") as f:
                f.write("put the red block in the bowl\n")
            for i in range(per):
                path = os.path.join(d, "images0", f"im_{i}.jpg")
                frame(t * 1000 + i).save(path, quality=90)
                paths.append(path)
        args = ["--model", "ViT-B-32-quickgelu", "--random-init", "--seed", "0"]
        enc_dir = os.path.join(work, "encoder")
        export_openclip.main(args + ["--out", enc_dir, "--precision", "bf16,int8"])

        model, _, _ = export_openclip.build_model(export_openclip.parse_args(args + ["--out", "x"]), open_clip, torch)
        model.eval()
        transform = open_clip.image_transform(224, is_train=False)

        def open_clip_fps():  # Python: open_clip's pipeline
            start = time.perf_counter()
            with torch.no_grad():
                for i in range(0, len(paths), a.batch):
                    batch = torch.stack([transform(Image.open(p)) for p in paths[i:i + a.batch]])
                    model.encode_image(batch)
            return len(paths) / (time.perf_counter() - start)

        env = dict(os.environ, OMP_NUM_THREADS=str(a.threads), RAYON_NUM_THREADS=str(a.threads))
        target = os.environ.get("CARGO_TARGET_DIR", os.path.join(ROOT, "target"))

        def vita_fps(precision, overlap):  # Rust: vita encode into a new store
            store = os.path.join(work, f"store-{precision}-{overlap}")
            shutil.rmtree(store, ignore_errors=True)
            out = subprocess.run(
                [os.path.join(target, "release/vita"), "encode", "--encoder", enc_dir,
                 "--bridge", os.path.join(work, "bridge"), "--out", store,
                 "--batch", str(a.batch), "--threads", str(a.threads), "--precision", precision,
                 "--overlap", overlap],
                check=True, capture_output=True, text=True, env=env)
            return float(re.search(r"([0-9.]+) frames/s", out.stderr).group(1))

        overlaps = [x.strip() for x in a.overlap.split(",") if x.strip()]
        runs = [(p, o) for p in precisions for o in overlaps]
        py, rust = [], {r: [] for r in runs}
        for k in range(a.rounds):
            py.append(open_clip_fps())
            for r in runs:
                rust[r].append(vita_fps(*r))
            print(f"round {k + 1}/{a.rounds}: open_clip {py[-1]:.2f} frames/s; "
                  + ", ".join(f"{p}/{o} {v[-1]:.2f}" for (p, o), v in rust.items()), file=sys.stderr)
        cpu = next((l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name")), "?")
        shown = [f for f in flags if f in ("avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16", "amx_int8", "amx_tile")]
        print(f"CPU: {cpu} ({os.cpu_count()} CPUs; flags: {' '.join(shown) or 'none of avx2/avx512/amx'})")
        print(f"frames: {len(paths)} (640x480 JPEG), batch {a.batch}, {a.threads} threads, "
              f"random-init ViT-B-32-quickgelu, torch {torch.__version__}, open_clip {open_clip.__version__}")
        print(f"{a.rounds} interleaved round(s); median over rounds [min-max]")
        print("| pipeline | frames/s | × open_clip fp32 (same round) |")
        print("|---|---:|---:|")
        spread = lambda v: f"{np.median(v):.2f}" + (f" [{min(v):.2f}-{max(v):.2f}]" if len(v) > 1 else "")
        print(f"| open_clip (PIL + transform + encode_image, eager, fp32) | {spread(py)} | 1.00 |")
        for (precision, overlap), fps in rust.items():
            ratios = [f / q for f, q in zip(fps, py)]
            print(f"| vita encode --precision {precision} --overlap {overlap} | {spread(fps)} | {spread(ratios)} |")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
