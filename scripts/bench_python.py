#!/usr/bin/env python3
"""The Python bindings' cost, same machine, same run: per-frame `Episode.step` from embeddings
in Python (import vita) against the same steps in Rust (`Method::step_episode`,
crates/vita-core/examples/step_episode.rs), against a `vita serve` round trip per frame
(scripts/serve/vita_client.py), and a 120-frame trajectory scored by `Method.score` against the
PyTorch eager reference of scripts/bench_ttt.py. VITA's head at the paper's sizes (D = 512,
d' = 64, h = 64), trained for one step on a random store (the timings do not depend on the
weights), one thread.

    scripts/bootstrap.sh --tools --python && .venv/bin/python scripts/bench_python.py

Prints a markdown table (and the CPU's flags) for docs/BENCHMARKS.md.
"""

import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
sys.path.insert(0, str(ROOT / "scripts" / "serve"))
import bench_ttt  # noqa: E402  (imports torch, before vita as vita wants it)
from bench_ttt import best  # noqa: E402  (the best of `reps` timed calls, in seconds)
FRAMES, REPS = 120, 20


def cargo(*args):
    subprocess.run(["cargo", *args], cwd=ROOT, check=True)


def target():
    return Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target")) / "release"


def checkpoint(work):
    """A VITA checkpoint of D = 512 trained one step on a random store."""
    store, run = work / "store", work / "vita"
    subprocess.run([target() / "examples" / "random_store", "--out", store, "--trajectories", "32",
                    "--dim", "512", "--split", "train"], check=True, capture_output=True)
    config = work / "config.json"
    config.write_text(json.dumps({"train": {"epochs": 1}}))
    subprocess.run([target() / "vita", "train", "--store", store, "--split", "train", "--config",
                    config, "--out", run], check=True, capture_output=True)
    return run


def unit_rows(rng, n, d):
    x = rng.normal(size=(n, d)).astype(np.float32)
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def serve_us_per_frame(run, text, images):
    from vita_client import VitaClient

    port = free_port()
    server = subprocess.Popen([target() / "vita", "serve", "--checkpoint", run, "--addr", f"127.0.0.1:{port}"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        client = VitaClient(f"http://127.0.0.1:{port}")
        for _ in range(100):
            try:
                client.health()
                break
            except Exception:
                time.sleep(0.1)
        rows = [row.tolist() for row in images]

        def episode():
            with client.episode("task", text_embedding=text.tolist()) as e:
                for row in rows:
                    e.frame(embedding=row)
        return best(episode, 5) / len(rows) * 1e6
    finally:
        server.terminate()
        server.wait()


def main():
    import torch

    import vita

    torch.set_num_threads(1)
    cargo("build", "--release", "--locked", "-p", "vita-cli")
    cargo("build", "--release", "--locked", "-p", "vita-store", "--example", "random_store")
    cargo("build", "--release", "--locked", "-p", "vita-core", "--example", "step_episode")
    with tempfile.TemporaryDirectory() as tmp:
        run = checkpoint(Path(tmp))
        rng = np.random.default_rng(0)
        text = unit_rows(rng, 1, 512)[0]
        images = unit_rows(rng, FRAMES, 512)
        method = vita.Method.load(run)

        py_step = float("inf")
        for _ in range(REPS):  # as step_episode.rs: the episode's start is not timed
            episode = method.start_episode(text_embedding=text)
            start = time.perf_counter()
            for row in images:
                episode.step(embedding=row)
            py_step = min(py_step, time.perf_counter() - start)
        py_step = py_step / FRAMES * 1e6
        py_score = best(lambda: method.score(embeddings=images, text_embedding=text), REPS) / FRAMES * 1e6
        out = subprocess.run([target() / "examples" / "step_episode", run, str(FRAMES), str(REPS)],
                             check=True, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
        rust = json.loads(out.stdout)
        rust_step, rust_score = rust["us_per_frame"], rust["score_us_per_frame"]
        served = serve_us_per_frame(run, text, images)
        p = {k: t.detach() for k, t in bench_ttt.params().items()}
        traj = torch.randn(1, FRAMES, bench_ttt.D2) * 0.03
        eager = best(lambda: bench_ttt.score(p, traj), 10) / FRAMES * 1e6
    print(f"vita {vita.__version__}, torch {torch.__version__}, D=512 d'=64 h=64, {FRAMES} frames, "
          f"1 thread; {bench_ttt.cpu()}")
    print("| per frame, from embeddings | µs/frame | vs Rust |")
    print("|---|---:|---:|")
    print(f"| Rust `Method::step_episode` | {rust_step:.1f} | 1.00x |")
    print(f"| Python `Episode.step` (import vita) | {py_step:.1f} | {py_step / rust_step:.2f}x "
          f"({py_step - rust_step:+.1f} µs crossing) |")
    print(f"| `vita serve` round trip (vita_client.py, HTTP on localhost) | {served:.0f} | "
          f"{served / rust_step:.0f}x |")
    print(f"| Rust `score_features` (what `Method.score` runs), 120-frame trajectory | {rust_score:.1f} | "
          f"{rust_score / rust_step:.2f}x |")
    print(f"| Python `Method.score`, 120-frame trajectory | {py_score:.1f} | {py_score / rust_step:.2f}x "
          f"({(py_score - rust_score) * FRAMES:+.0f} µs a call crossing) |")
    print(f"| PyTorch eager (scripts/bench_ttt.py's scorer), 120-frame trajectory | {eager:.0f} | "
          f"{eager / rust_step:.0f}x (Python `Method.score` {eager / py_score:.0f}x faster) |")


if __name__ == "__main__":
    main()
