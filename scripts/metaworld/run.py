#!/usr/bin/env python3
"""The paper's offline-RL experiment (Table 2b) on Meta-World MT10, in one command:

    scripts/bootstrap.sh --metaworld && cargo build --release -p vita-cli
    .venv/bin/python scripts/metaworld/run.py --out runs/mt10 --size quick

1. The value models (VITA, CLIP-FT, CLIP-GRU) are trained on expert demos of the 40 Meta-World
   tasks outside MT10 (rendered from `metaworld.policies`' scripted experts), so MT10's
   rewards are zero-shot to new tasks.
2. MT10's offline data: expert episodes of each of its ten tasks, with states, actions, the
   simulator's dense reward and frames (`mt10/data.npz`, the D4RL layout), encoded once
   into a feature store.
3. `vita relabel` writes one dataset per reward source: VITA, VLM-CL, VLM-RM, CLIP-FT,
   CLIP-GRU, and META-WL (the simulator's own reward, the data as collected); `meta-wl-scaled`
   (the simulator's reward / 10, into the value models' [0, 1]) is a control to ask for.
4. IQL (d3rlpy, the paper's settings) trains one multi-task policy per source and seed
   (the task's one-hot id in the observation), evaluated on rollouts of every task; --jobs
   policies train side by side (one thread each by default).
5. `vita metrics iqm`: IQM and 95 % stratified-bootstrap CI over (task, seed) of the success
   rate and of the return, per source; `results.md` and `results.json` in --out.

One --out holds runs with several --noise and --reward settings: they share the training
demos and the value models, and each has its own `mt10-noise<σ>/`, `relabelled-<variant>/`,
`rl-<variant>/` and `results-<variant>.*` (e.g. `results-noise0.5-delta.md`).

Every step's output is cached in --out: a rerun skips what is there (rendering and encoding
are never redone for a new IQL run; delete `rl/` to retrain the policies). Sizes:
`tiny` (the test suite's: two training tasks, one MT10 task, a few hundred IQL steps), `quick`
(all 40 + 10 tasks, fewer episodes, seeds and steps: under an hour on 2 CPU cores), `paper`
(20 episodes per MT10 task, 10 seeds, 100k IQL steps, 20 rollouts: a GPU or cluster run).
The encoder is a random-init ViT-B-32-quickgelu unless --encoder names an exported one (the
results say which): pretrained weights cannot be downloaded here.
"""
import argparse
import csv
import json
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.normpath(os.path.join(HERE, "..", ".."))
sys.path.insert(0, HERE)
import world  # noqa: E402  (puts scripts/ on the path)
from export_openclip import sha256_of  # noqa: E402
from provenance import machine  # noqa: E402  (also evidence.py's, as run.machine)

SIZES = {
    "tiny": dict(train_tasks=2, train_episodes=2, mt10_tasks=1, mt10_episodes=2, horizon=30, image=64,
                 encoder="tiny", epochs=2, lr=1e-3, iql_steps=200, seeds=1, rollouts=1),
    "quick": dict(train_tasks=40, train_episodes=2, mt10_tasks=10, mt10_episodes=5, horizon=150, image=128,
                  encoder="vit-b-32", epochs=30, lr=1e-3, iql_steps=2000, seeds=2, rollouts=5),
    "paper": dict(train_tasks=40, train_episodes=10, mt10_tasks=10, mt10_episodes=20, horizon=150, image=224,
                  encoder="vit-b-32", epochs=30, lr=1e-3, iql_steps=100000, seeds=10, rollouts=20),
}
SOURCES = ["vita", "vlm-cl", "vlm-rm", "clip-ft", "clip-gru", "meta-wl"]
# Controls one can ask for with --sources (not in the default six).
# `bc`: behaviour cloning of the data's actions (d3rlpy's BC), the baseline that ignores rewards.
CONTROLS = ["meta-wl-scaled", "bc"]
# Meta-World v3's dense reward per step lies in [0, 10].
METAWL_MAX = 10.0
LEARNED = ["vita", "clip-ft", "clip-gru"]


def say(text):
    print(f"mt10: {text}", file=sys.stderr, flush=True)


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True, help="the run's folder (a rerun reuses what is there)")
    p.add_argument("--size", choices=sorted(SIZES), default="quick", help="tiny, quick (default) or paper")
    p.add_argument("--encoder", help="an exported encoder folder (default: random-init ViT-B-32-quickgelu)")
    p.add_argument("--vita", default=os.path.join(os.environ.get("CARGO_TARGET_DIR", os.path.join(ROOT, "target")),
                                                 "release", "vita"), help="the vita binary")
    p.add_argument("--reward", choices=["value", "delta"], default="value", help="vita relabel --reward (default value)")
    p.add_argument("--sources", default=",".join(SOURCES), help=f"reward sources (default {','.join(SOURCES)})")
    p.add_argument("--noise", type=float, default=0.0, metavar="SIGMA",
                   help="Gaussian action noise of the scripted expert in the second half of each MT10 task's "
                        "episodes (non-expert data beside the expert's; default 0: all expert)")
    p.add_argument("--precision", choices=["fp32", "bf16", "int8"], default="fp32",
                   help="the image tower's precision for `vita encode` (default fp32; int8 is ~3x faster on a CPU)")
    p.add_argument("--value-models", metavar="DIR",
                   help="take the encoder, image size, precision and the VITA / CLIP-FT / CLIP-GRU checkpoints of "
                        "an evidence run (scripts/metaworld/evidence.py --out DIR) instead of training them here")
    p.add_argument("--expert-share", type=float, default=None, metavar="F",
                   help="mixed MT10 data: in each task this share of the episodes is the expert's, the rest fail "
                        "(random actions, stopping halfway, turning away, large noise with pauses; world.FAILING), "
                        "with --mix-episodes episodes a task (e.g. 0.25; default: expert data only)")
    p.add_argument("--mix-episodes", type=int, default=8, metavar="N",
                   help="episodes per MT10 task with --expert-share (default 8)")
    p.add_argument("--iql-steps", type=int, metavar="N",
                   help="IQL / BC updates per policy (default: the size's; quick 2000, paper 100000); "
                        "another number keeps its own policies and results (`rl<variant>-iql<N>/`)")
    p.add_argument("--seed", type=int, default=0, help="first seed (data, training, IQL; default 0)")
    p.add_argument("--threads", type=int, default=os.cpu_count() or 1,
                   help="CPU threads in all (default: every CPU)")
    p.add_argument("--jobs", type=int, default=None,
                   help="IQL policies trained side by side, --threads / --jobs threads each (default: --threads)")
    a = p.parse_args(argv)
    a.sources = [s.strip() for s in a.sources.split(",") if s.strip()]
    for s in a.sources:
        if s not in SOURCES + CONTROLS:
            p.error(f"--sources: unknown source {s!r} (known: {', '.join(SOURCES + CONTROLS)})")
    if a.threads < 1:
        p.error(f"--threads {a.threads}: at least 1")
    a.jobs = a.threads if a.jobs is None else a.jobs
    if not 1 <= a.jobs:
        p.error(f"--jobs {a.jobs}: at least 1")
    if a.noise < 0:
        p.error(f"--noise {a.noise}: a standard deviation is at least 0")
    if a.expert_share is not None:
        if not 0.0 < a.expert_share <= 1.0:
            p.error(f"--expert-share {a.expert_share}: a share in (0, 1]")
        if a.mix_episodes < 1:
            p.error(f"--mix-episodes {a.mix_episodes}: at least 1")
        if a.noise:
            p.error("--expert-share and --noise: give one of them (the failing episodes of a mix have their own noise)")
    # One --out holds runs of several --noise / --reward settings: they share the training
    # demos and value models; the MT10 data, relabelled sets, policies and results are theirs.
    a.noise_tag = f"-noise{a.noise:g}" if a.noise else ""
    if a.expert_share is not None:
        a.noise_tag = f"-mix{a.expert_share:g}x{a.mix_episodes}"
    a.variant = a.noise_tag + ("-delta" if a.reward == "delta" else "")
    if a.iql_steps is not None:
        if a.iql_steps < 1:
            p.error(f"--iql-steps {a.iql_steps}: at least 1")
        if a.iql_steps != SIZES[a.size]["iql_steps"]:
            a.variant += f"-iql{a.iql_steps}"
    if not os.access(a.vita, os.X_OK):
        p.error(f"--vita {a.vita}: no such binary; build it with `cargo build --release -p vita-cli`")
    if a.value_models:
        a.value_models = os.path.abspath(a.value_models)
        done = os.path.join(a.value_models, "results.json")
        if not os.path.isfile(done):
            p.error(f"--value-models {a.value_models}: no results.json (run scripts/metaworld/evidence.py --out "
                    f"{a.value_models} to the end first)")
        if a.encoder:
            p.error("--value-models brings its own encoder: drop --encoder")
    if a.encoder and not os.path.isfile(os.path.join(a.encoder, "encoder.json")):
        p.error(f"--encoder {a.encoder}: no encoder.json (export one with scripts/export_openclip.py)")
    return a


def timings(a):
    """The seconds of every step recorded in --out (`timings.json`)."""
    path = os.path.join(a.out, "timings.json")
    return json.load(open(path)) if os.path.isfile(path) else {}


def timed(a, step, seconds):
    """Records how long `step` took when it did its work (a cached step keeps its time), so
    that results say what the whole run costs from scratch."""
    have = timings(a)
    have[step] = round(seconds, 1)
    world.write_json(os.path.join(a.out, "timings.json"), have)


def vita(a, *args):
    """Runs the vita binary; its stderr (progress) passes through."""
    cmd = [a.vita, *map(str, args)]
    r = subprocess.run(cmd, stdout=subprocess.PIPE, text=True)
    if r.returncode != 0:
        sys.exit(f"mt10: `{' '.join(cmd)}` failed (exit {r.returncode})")
    return r.stdout


def encoder_dir(a, size, precision="fp32"):
    """--encoder, or the size's random-init encoder exported into --out (with the image
    tower of `precision` beside fp32's)."""
    if a.encoder:
        return os.path.abspath(a.encoder)
    out = os.path.join(a.out, f"encoder-{size['encoder']}" + ("" if precision == "fp32" else f"-{precision}"))
    if not os.path.isfile(os.path.join(out, "encoder.json")):
        args = ["--preset", "tiny"] if size["encoder"] == "tiny" else ["--model", "ViT-B-32-quickgelu", "--random-init"]
        say(f"exporting the encoder ({' '.join(args)}, seed {a.seed}, image tower {precision})")
        started = time.time()
        subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "export_openclip.py"), *args, "--seed",
                        str(a.seed), "--precision", precision, "--out", out], check=True)
        timed(a, "export encoder", time.time() - started)
    return out


def render_task(job):
    """One task's episodes, rendered in a worker process: frames saved as JPEG folders; the
    D4RL rows, manifest lines and stats returned."""
    os.environ.setdefault("LP_NUM_THREADS", "1")  # Mesa's software rasterizer: one thread a worker
    import warnings
    warnings.filterwarnings("ignore")  # the scripted policies' "Constant(s) may be too high"
    import numpy as np
    k, task, episodes, folder, name, size, seed, noise, stop_after_success, share = job
    env, policy = world.make_env(task, size["image"], seed + k)
    rng = np.random.default_rng(seed + k)
    eps, manifest, kinds = [], [], []
    experts = episodes if share is None else max(1, round(share * episodes))
    for e in range(episodes):
        sigma = noise if e >= (episodes + 1) // 2 else 0.0
        if e < experts:
            kind = "expert" if sigma == 0.0 else f"noise{sigma:g}"
            ep = world.episode(env, policy, rng, size["horizon"], sigma, seed * 1000 + e, stop_after_success)
        else:
            kind = world.FAILING[(e - experts) % len(world.FAILING)]
            # Stopping or turning away part of the way to the expert's success on this layout,
            # then the whole horizon.
            steps = world.expert_steps(env, policy, seed * 1000 + e, size["horizon"])
            ep = world.failing_episode(env, policy, rng, kind, size["horizon"], seed * 1000 + e, expert_steps=steps)
        ep_id = f"{task}-ep{e}"
        frames_dir = os.path.join(folder, "frames", ep_id)
        world.save_frames(frames_dir, ep["frames"])
        manifest.append({"id": ep_id, "task": world.INSTRUCTIONS[task], "frames": frames_dir,
                         "dataset": f"metaworld_{name}", "expert": kind == "expert"})
        eps.append(ep)
        kinds.append({"id": ep_id, "kind": kind, "success": ep["first_success"] is not None})
    env.close()
    rows = world.to_rows(eps, task)
    rows["task_index"] = np.full(len(rows["rewards"]), k, dtype=np.int64)
    rows["episode_ids"] = np.concatenate([[f"{task}-ep{e}"] * len(ep["frames"]) for e, ep in enumerate(eps)])
    stats = {"episodes": episodes, "frames": int(sum(len(ep["frames"]) for ep in eps)),
             "success": float(np.mean([ep["first_success"] is not None for ep in eps])), "kinds": kinds}
    return rows, manifest, stats


def collect(a, size, tasks, episodes, name, stop_after_success, noise=0.0, share=None):
    """Renders `episodes` expert episodes of each task into `name/` (--threads tasks at a
    time, a process each): frames as JPEG folders, a manifest for `vita encode`, and the D4RL
    arrays in data.npz."""
    import multiprocessing
    import numpy as np
    folder = os.path.join(a.out, name)
    done = os.path.join(folder, "collected.json")
    want = {"tasks": tasks, "episodes": episodes, "image": size["image"], "horizon": size["horizon"],
            "seed": a.seed, "noise": noise, "expert_share": share}
    if os.path.isfile(done):
        have = json.load(open(done))
        # Folders of the first version of this script lack the last two.
        defaults = {"episodes": episodes, "noise": 0.0, "expert_share": None}
        differ = [k for k in want if have.get(k, defaults.get(k)) != want[k]]
        if differ:
            sys.exit(f"mt10: {folder} was collected with other settings ({', '.join(differ)}); use another --out")
        return folder
    os.makedirs(folder, exist_ok=True)
    started = time.time()
    jobs = [(k, task, episodes, folder, name, size, a.seed, noise, stop_after_success, share)
            for k, task in enumerate(tasks)]
    manifest, parts, stats = [], [], {}
    # A fresh interpreter per worker (spawn): EGL contexts do not survive a fork.
    with multiprocessing.get_context("spawn").Pool(min(a.threads, len(tasks))) as pool:
        for k, (rows, lines, st) in enumerate(pool.imap(render_task, jobs)):
            parts.append(rows)
            manifest += lines
            stats[tasks[k]] = st
            noisy = f" (action noise σ = {noise:g} in the second half)" if noise else ""
            if share is not None:
                noisy = f" ({share:g} expert, the rest failing)"
            say(f"{name}: {tasks[k]} ({k + 1}/{len(tasks)}): {episodes} episodes, success {st['success']:.2f}{noisy}")
    with open(os.path.join(folder, "manifest.jsonl"), "w") as f:
        for line in manifest:
            f.write(json.dumps(line) + "\n")
    data = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
    data.pop("successes")
    world.save_npz(os.path.join(folder, "data.npz"), data)
    world.write_json(done, {**want, "per_task": stats})
    timed(a, f"render {name}", time.time() - started)
    return folder


def encode(a, encoder, folder, precision="fp32"):
    """The folder's frames in a feature store (`vita encode` skips the trajectories it holds,
    so a rerun after a crash goes on where it stopped)."""
    store = os.path.join(folder, "store")
    done = os.path.join(store, ".mt10-encoded")
    if os.path.isfile(done):
        # The store's own record of its encoder (the sha256 of its encoder.json, as `vita`
        # computes it) and image tower (absent: fp32).
        with open(os.path.join(store, "store.json")) as f:
            meta = json.load(f)
        have = (meta.get("compute") or {}).get("precision", "fp32")
        if have != precision:
            sys.exit(f"mt10: {store} was encoded with the {have} image tower, not {precision}; use another --out")
        if meta.get("encoder_hash") != sha256_of(os.path.join(encoder, "encoder.json")):
            sys.exit(f"mt10: {store} was encoded with another encoder than {encoder}; use another --out")
    else:
        started = time.time()
        vita(a, "encode", "--encoder", encoder, "--manifest", os.path.join(folder, "manifest.jsonl"), "--out", store,
             "--threads", a.threads, "--precision", precision)
        timed(a, f"encode {os.path.basename(folder)}", time.time() - started)
        with open(done, "w") as f:
            f.write(precision + "\n")
    return store


def train_models(a, size, store):
    out = {}
    for m in LEARNED:
        ckpt = os.path.join(a.out, "checkpoints", m)
        if not os.path.isfile(os.path.join(ckpt, "config.json")) or json.load(
                open(os.path.join(ckpt, "config.json"))).get("epochs_done") != size["epochs"]:
            say(f"training {m} on the 40 tasks outside MT10 ({size['epochs']} epochs, lr {size['lr']})")
            started = time.time()
            config = os.path.join(a.out, "train_config.json")
            world.write_json(config, {"train": {"lr": size["lr"]}})
            vita(a, "train", "--method", m, "--store", store, "--out", ckpt, "--epochs", size["epochs"], "--config",
                 config, "--seed", a.seed)
            timed(a, f"train {m}", time.time() - started)
        out[m] = ckpt
    return out


def relabel(a, encoder, mt10, store, checkpoints):
    out = {}
    for source in a.sources:
        path = os.path.join(a.out, f"relabelled{a.variant}", f"{source}.npz")
        if source in ("meta-wl", "bc"):
            out[source] = os.path.join(mt10, "data.npz")
            continue
        if not os.path.isfile(path):
            os.makedirs(os.path.dirname(path), exist_ok=True)
            started = time.time()
            if source == "meta-wl-scaled":
                import numpy as np
                say(f"MT10 with the simulator's reward / {METAWL_MAX:g} (a control)")
                with np.load(os.path.join(mt10, "data.npz")) as d:
                    arrays = {k: d[k] for k in d.files if k != "frames"}
                arrays["rewards_env"] = arrays["rewards"]
                arrays["rewards"] = (arrays["rewards"] / METAWL_MAX).astype(np.float32)
                world.save_npz(path, arrays)
            else:
                how = ["--checkpoint", checkpoints[source]] if source in LEARNED else ["--method", source,
                                                                                     "--encoder", encoder]
                say(f"relabelling MT10 with {source} ({a.reward})")
                # The policies need states and actions only: the frames stay in mt10/data.npz.
                vita(a, "relabel", "--input", os.path.join(mt10, "data.npz"), "--out", path, "--store", store,
                     "--reward", a.reward, "--drop", "frames", *how)
            timed(a, f"relabel{a.variant} {source}", time.time() - started)
        out[source] = path
    return out


def run_rl(a, size, tasks, datasets):
    """One IQL policy per (source, seed), --jobs at a time, each in a process of its own."""
    from concurrent.futures import ThreadPoolExecutor
    runs = [(source, path, seed) for source, path in datasets.items()
            for seed in range(a.seed, a.seed + size["seeds"])]
    result = {(source, seed): os.path.join(a.out, f"rl{a.variant}", source, f"seed{seed}.json") for source, _, seed in runs}
    todo = [r for r in runs if not os.path.isfile(result[(r[0], r[2])])]
    threads = max(1, a.threads // a.jobs)

    def train(run):
        source, path, seed = run
        out = result[(source, seed)]
        os.makedirs(os.path.dirname(out), exist_ok=True)
        t = time.time()
        cmd = [sys.executable, os.path.join(HERE, "iql.py"), "--dataset", path, "--tasks", ",".join(tasks),
               "--steps", str(size["iql_steps"]), "--seed", str(seed), "--rollouts", str(size["rollouts"]),
               "--horizon", str(size["horizon"]), "--threads", str(threads), "--source", source, "--out", out,
               "--algo", "bc" if source == "bc" else "iql"]
        r = subprocess.run(cmd, stderr=subprocess.PIPE, text=True)
        if r.returncode != 0:
            return f"IQL for {source} seed {seed} failed (exit {r.returncode}):\n{r.stderr[-2000:]}"
        per_task = json.load(open(out))["per_task"]
        say(f"IQL {source} seed {seed}: mean success "
            f"{sum(v['success'] for v in per_task.values()) / len(per_task):.2f} ({time.time() - t:.0f} s)")
        return None

    if todo:
        say(f"IQL: {len(todo)} policies, {a.jobs} at a time, {threads} thread(s) each")
        started = time.time()
        with ThreadPoolExecutor(max_workers=a.jobs) as pool:
            failed = [f for f in pool.map(train, todo) if f]
        timed(a, f"iql{a.variant} " + ",".join(sorted({r[0] for r in todo})), time.time() - started)
        if failed:
            sys.exit("mt10: " + "\n".join(failed))
    rows = []
    for source, _, seed in runs:
        for task, v in json.load(open(result[(source, seed)]))["per_task"].items():
            rows.append({"method": source, "task": task, "seed": seed, "success": v["success"],
                         "return": v["return"]})
    return rows


def iqm(a, rows, key):
    path = os.path.join(a.out, f"scores{a.variant}_{key}.csv")
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["method", "task", "seed", "score"])
        for r in rows:
            w.writerow([r["method"], r["task"], r["seed"], r[key]])
    versus = ["--versus", "bc"] if any(r["method"] == "bc" for r in rows) else []
    return json.loads(vita(a, "metrics", "iqm", "--input", path, "--seed", a.seed, *versus, "--format", "json"))


def signals(datasets):
    """Each source's per-step signal by episode: (source, {episode id: values}), the values
    (META-WL: the simulator's reward) without the episode's final-observation row (META-WL's
    reward there is a pad). BC has none."""
    import numpy as np
    for source, path in datasets.items():
        if source == "bc":
            continue
        with np.load(path) as d:
            signal = d["values"] if "values" in d.files else d["rewards"]
            ids = d["episode_ids"]
        yield source, {e: signal[ids == e][:-1] for e in dict.fromkeys(ids.tolist())}


def value_voc(a, datasets):
    """How well each source's per-step signal orders MT10's frames in time: `vita metrics voc`
    (mean Spearman over episodes) of the values (META-WL: the simulator's reward), each
    episode's final-observation row left out (META-WL's reward there is a pad)."""
    trajectories = [{"id": f"{source}/{e}", "dataset": source, "values": [float(x) for x in v]}
                    for source, per_episode in signals(datasets) for e, v in per_episode.items()]
    if not trajectories:  # only sources without a signal of their own (BC)
        return {}
    path = os.path.join(a.out, f"values{a.variant}.json")
    world.write_json(path, {"trajectories": trajectories})
    report = json.loads(vita(a, "metrics", "voc", "--input", path, "--format", "json"))
    return {d["dataset"]: round(d["spearman"], 4) for d in report["datasets"]}


def separation(datasets, episodes):
    """How well each source's signal tells MT10's successful episodes from the failed ones
    (the simulator's success): its mean per episode over each group, and the share of
    (successful, failed) pairs whose successful episode has the higher mean (an AUC: 0.5 is
    chance). None where the data lack one of the groups."""
    import numpy as np
    won = {e["id"]: e["success"] for e in episodes}
    if len(set(won.values())) < 2:
        return None
    out = {}
    for source, per_episode in signals(datasets):
        means = {e: float(v.mean()) for e, v in per_episode.items()}
        good = [v for e, v in means.items() if won[e]]
        bad = [v for e, v in means.items() if not won[e]]
        auc = float(np.mean([(g > b) + 0.5 * (g == b) for g in good for b in bad]))
        out[source] = {"success": float(np.mean(good)), "failed": float(np.mean(bad)), "auc": round(auc, 4),
                       "episodes": [len(good), len(bad)]}
    return out


def quiet_python_logs():
    """d3rlpy's per-fit info lines and the old gym package's import warning, off."""
    import logging
    import warnings
    warnings.filterwarnings("ignore")
    try:
        import structlog
        structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.WARNING))
    except ImportError:
        pass


def plot(path, results):
    """Bars of the IQM (success rate and return) with their 95 % CIs, one per source."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    for ax, key, label in ((axes[0], "iqm_success", "success rate (IQM)"), (axes[1], "iqm_return", "return (IQM)")):
        rows = results[key]
        names = [m["method"] for m in rows]
        iqms = [m["iqm"] for m in rows]
        err = [[m["iqm"] - m["ci_lower"] for m in rows], [m["ci_upper"] - m["iqm"] for m in rows]]
        ax.barh(names, iqms, xerr=err, color=["#c0392b" if n == "vita" else "#7f8c8d" for n in names], capsize=3)
        ax.invert_yaxis()
        ax.set_xlabel(label)
    weights = results["encoder"] or {}
    data = f"action noise {results['noise']:g} in half the episodes" if results["noise"] else "expert data"
    if results.get("expert_share") is not None:
        data = f"{results['expert_share']:g} expert, the rest failing"
    fig.suptitle(f"MT10 offline RL, IQL ({results['size']}; {data}; {results['reward']} rewards; encoder "
                 f"{weights.get('kind', '?')}; vita {results['vita_version']}, seed {results['seed']}); 95 % CIs",
                 fontsize=9)
    fig.tight_layout()
    tmp = f"{path}.tmp-{os.getpid()}.png"
    fig.savefig(tmp, dpi=120)
    os.replace(tmp, path)


def describe_data(a, kinds):
    """The MT10 data in words: how many episodes of each kind, and how many succeeded."""
    if not kinds:
        return "expert" if not a.noise else f"action noise {a.noise:g} in the second half"
    count = {}
    for k in kinds:
        n, won = count.get(k["kind"], (0, 0))
        count[k["kind"]] = (n + 1, won + k["success"])
    return ", ".join(f"{kind} {n} ({won} succeeded)" for kind, (n, won) in count.items())


def main(argv):
    a = parse_args(argv)
    quiet_python_logs()
    size = SIZES[a.size]
    if a.iql_steps is not None:
        size = {**size, "iql_steps": a.iql_steps}
    evidence = json.load(open(os.path.join(a.value_models, "results.json"))) if a.value_models else None
    if evidence:
        a.encoder, a.precision = evidence["encoder"]["dir"], evidence["precision"]
        size = {**size, "image": evidence["config"]["image"]}
    a.out = os.path.abspath(a.out)
    os.makedirs(a.out, exist_ok=True)
    started = time.time()
    encoder = encoder_dir(a, size, precision=a.precision)
    train_tasks = world.outside_mt10()[: size["train_tasks"]]
    mt10_tasks = world.MT10[: size["mt10_tasks"]]
    if a.value_models:
        # The evidence run's value models: the same checkpoints whose zero-shot VOC it reports.
        checkpoints = {m: os.path.join(a.value_models, "checkpoints", m) for m in LEARNED}
        train_tasks = evidence["train_tasks"]
    else:
        train = collect(a, size, train_tasks, size["train_episodes"], "train", stop_after_success=10)
        train_store = encode(a, encoder, train, precision=a.precision)
        checkpoints = train_models(a, size, train_store)
    episodes = size["mt10_episodes"] if a.expert_share is None else a.mix_episodes
    mt10 = collect(a, size, mt10_tasks, episodes, "mt10" + a.noise_tag, stop_after_success=None,
                   noise=a.noise, share=a.expert_share)
    kinds = [k for st in json.load(open(os.path.join(mt10, "collected.json")))["per_task"].values()
             for k in st.get("kinds", [])]
    mt10_store = encode(a, encoder, mt10, precision=a.precision)
    datasets = relabel(a, encoder, mt10, mt10_store, checkpoints)
    rows = run_rl(a, size, mt10_tasks, datasets)
    results = {"kind": "vita-mt10", "size": a.size, "config": size, "sources": a.sources, "reward": a.reward,
               "noise": a.noise, "precision": a.precision, "value_models": a.value_models, "expert_share": a.expert_share, "mt10_episodes": episodes, "episodes": kinds,
               "seed": a.seed, "encoder": json.load(open(os.path.join(encoder, "encoder.json"))).get("weights"),
               "train_tasks": train_tasks, "mt10_tasks": mt10_tasks,
               "vita_version": vita(a, "--version").split()[-1],
               "machine": machine(),
               "iqm_success": iqm(a, rows, "success")["methods"], "iqm_return": iqm(a, rows, "return")["methods"],
               "value_voc": value_voc(a, datasets), "separation": separation(datasets, kinds),
               "seconds": round(time.time() - started, 1)}
    steps = timings(a)
    results["timings"] = steps
    results["compute_seconds"] = round(sum(steps.values()), 1)
    world.write_json(os.path.join(a.out, f"results{a.variant}.json"), results)
    plot(os.path.join(a.out, f"results{a.variant}.png"), results)
    lines = [f"# MT10 offline RL ({a.size}): IQL on rewards from each source", "",
             f"Encoder: {results['encoder']} (image tower {a.precision}). Value models trained on {len(train_tasks)} "
             "tasks outside MT10" + (f" (those of the evidence run {a.value_models})" if a.value_models else "") + "; "
             f"{len(mt10_tasks)} MT10 tasks, {episodes} episodes each ({describe_data(a, kinds)}); IQL "
             f"{size['iql_steps']} steps, {size['seeds']} seeds, {size['rollouts']} rollouts per task; `bc` is "
             "behaviour cloning, which ignores rewards.", "",
             f"Time: {results['compute_seconds'] / 60:.1f} min, every step this --out has recorded (all its "
             f"variants and controls) "
             f"({'; '.join(f'{k} {v / 60:.1f}' for k, v in steps.items())}); this call "
             f"{results['seconds'] / 60:.1f} min.", "",
             "| source | success IQM [95% CI] | minus BC's [95% CI] | return IQM [95% CI] | minus BC's [95% CI] | "
             "VOC of its values on MT10 | mean signal, successful / failed episodes (AUC) |",
             "|---|---|---|---|---|---|---|"]
    by = {m["method"]: m for m in results["iqm_return"]}
    sep = results["separation"] or {}
    for m in results["iqm_success"]:
        r = by[m["method"]]
        voc = results["value_voc"].get(m["method"])
        g = sep.get(m["method"])
        gap = f"{g['success']:.3f} / {g['failed']:.3f} ({g['auc']:.2f})" if g else "-"
        vs = lambda x, f: (f"{x['versus']['difference']:+.{f}f} [{x['versus']['ci_lower']:+.{f}f}, "  # noqa: E731
                           f"{x['versus']['ci_upper']:+.{f}f}]" if x.get("versus") else "-")
        lines.append(f"| {m['method']} | {m['iqm']:.3f} [{m['ci_lower']:.3f}, {m['ci_upper']:.3f}] | {vs(m, 3)} | "
                     f"{r['iqm']:.1f} [{r['ci_lower']:.1f}, {r['ci_upper']:.1f}] | {vs(r, 1)} | "
                     f"{'-' if voc is None else f'{voc:.3f}'} | {gap} |")
    lines += ["", f"![IQM per reward source](results{a.variant}.png)"]
    tmp = os.path.join(a.out, f"results{a.variant}.md.tmp-{os.getpid()}")
    with open(tmp, "w") as f:
        f.write("\n".join(lines) + "\n")
    os.replace(tmp, os.path.join(a.out, f"results{a.variant}.md"))
    print("\n".join(lines))


if __name__ == "__main__":
    main(sys.argv[1:])
