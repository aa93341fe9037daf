"""Scores a folder of frames with a VITA checkpoint, in-process (what `vita score --frames`
prints), and its value-order correlation.

    python examples/python/score_folder.py --checkpoint runs/vita --encoder encoders/vit-b-32 \
        --frames path/to/frames --task "put the red block in the bowl"
"""

import argparse
from pathlib import Path

import numpy as np
from PIL import Image

import vita


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True, help="a folder from `vita train`, or vlm-cl")
    parser.add_argument("--encoder", required=True, help="the encoder the checkpoint was trained with")
    parser.add_argument("--frames", required=True, type=Path, help="a folder of .png/.jpg frames")
    parser.add_argument("--task", required=True)
    args = parser.parse_args()
    files = vita.frame_files(args.frames)  # natural order, as `vita score --frames` takes them
    if not files:
        parser.error(f"--frames {args.frames}: no .png/.jpg frames")
    frames = np.stack([np.asarray(Image.open(f).convert("RGB")) for f in files])
    encoder = vita.Encoder.load(args.encoder)
    method = vita.Method.load(args.checkpoint, encoder=encoder)
    values = method.score(frames, task=args.task)
    print("frame,value")
    for t, v in enumerate(values):
        print(f"{t},{v}")
    if len(values) > 1:
        print(f"# VOC {vita.metrics.voc(values):.4f} ({method.name}, {len(values)} frames)")


if __name__ == "__main__":
    main()
