"""Fixtures of the Python tests: a small synthetic world encoded with the shipped encoder and
a VITA checkpoint trained on it for one epoch, made once per session with the `vita` binary
(the reference every value here is compared with).

The binary is $VITA_EXE, else `vita` in $CARGO_TARGET_DIR/debug (what `cargo test` built).
"""

import csv
import io
import json
import os
import subprocess
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
ENCODER = ROOT / "encoders" / "vita-synth-clip"
TASK = "put the red block in the blue bowl"


if not os.environ.get("VITA_FFMPEG"):
    # The videos of the LeRobot datasets decode with imageio-ffmpeg's binary where the system
    # has no ffmpeg (as the Rust tests do).
    try:
        import imageio_ffmpeg

        os.environ["VITA_FFMPEG"] = imageio_ffmpeg.get_ffmpeg_exe()
    except ImportError:
        pass


def vita_exe():
    if os.environ.get("VITA_EXE"):
        return os.environ["VITA_EXE"]
    target = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
    return str(target / "debug" / "vita")


def run_vita(*args):
    """Runs `vita ARGS` and returns its stdout; a failure shows its stderr."""
    out = subprocess.run([vita_exe(), *map(str, args)], capture_output=True, text=True)
    assert out.returncode == 0, f"vita {' '.join(map(str, args))} failed:\n{out.stderr}"
    return out.stdout


def csv_values(text):
    """The `value` column of `vita score --format csv`, as the floats it printed."""
    return np.array([float(row["value"]) for row in csv.DictReader(io.StringIO(text))])


def read_png(path):
    from PIL import Image

    return np.asarray(Image.open(path).convert("RGB"), dtype=np.uint8)


@pytest.fixture(scope="session")
def world(tmp_path_factory):
    """The world's frames, its store, and a VITA checkpoint trained on it."""
    d = tmp_path_factory.mktemp("vita-world")
    run_vita("synth", "--out", d / "world", "--train", 4, "--eval", 1, "--seed", 0)
    run_vita("encode", "--encoder", ENCODER, "--manifest", d / "world" / "manifest.jsonl",
             "--out", d / "store", "--strict")
    config = d / "train_config.json"
    config.write_text(json.dumps({"train": {"epochs": 1, "seed": 0}, "init_seed": 0}))
    run_vita("train", "--method", "vita", "--store", d / "store", "--split", "train",
             "--config", config, "--out", d / "vita")
    entries = [json.loads(line) for line in (d / "world" / "manifest.jsonl").read_text().splitlines()]
    expert = next(e for e in entries if e.get("split") == "test")
    frames_dir = d / "world" / expert["frames"] if "frames" in expert else None
    return SimpleNamespace(dir=d, store=d / "store", checkpoint=d / "vita", entries=entries,
                           expert=expert, frames_dir=frames_dir)


@pytest.fixture(scope="session")
def vita_module():
    import vita

    return vita


@pytest.fixture(scope="session")
def encoder(vita_module):
    return vita_module.Encoder.load(ENCODER)


@pytest.fixture(scope="session")
def method(vita_module, world, encoder):
    return vita_module.Method.load(world.checkpoint, encoder=encoder)
