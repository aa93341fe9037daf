#!/usr/bin/env python3
"""VITA zero-shot on Meta-World MT10, with the probes and real failures, in one command:

    scripts/demo.sh --world metaworld                 # installs, builds, then this script
    .venv/bin/python scripts/metaworld/evidence.py --out runs/mt10-evidence --size quick

1. Training data: the scripted experts of the 40 Meta-World tasks outside MT10 (each demo
   ends 10 steps after its first success), split `train` (the value models learn from it)
   and `val` (other layouts of the same 40 tasks: the validation VOC during training and the
   TTT variants' tuned inner lr x steps). No MT10 task, layout seed or instruction is in it:
   the script checks its own manifests before training (`no_mt10_in`).
2. Test data, zero-shot: MT10's ten tasks, expert episodes (`mt10_expert`) and failing ones
   on the same layouts, each as long as the expert's episode there, so that length says
   nothing (`mt10_failing`): random actions, an expert that stops halfway, one that turns
   away from the goal, large noise with pauses (`world.failing_episode`). The simulator's
   success is recorded per episode (`episodes.jsonl`); a failing episode that succeeds by
   accident is counted as a success and moves to `mt10_failing_succeeded`, out of the tables.
3. Methods: VITA and CLIP-FT at the chosen budget (lr 3e-3 x 40 epochs) with the size's
   training seeds (`vita`, `vita-s1`, ...; `clip-ft`, `clip-ft-s1`, ...), VITA with
   `--order-augment mixed`, VITA at the paper's budget (lr 1e-4 x 5 epochs: on data this
   small, a handful of steps), CLIP-GRU, and the training-free VLM-CL, VLM-RM and clock (t/T).
4. `vita eval --probes`: the VOC table, BinVOC (expert vs failing), the TTT variants at each
   checkpoint's own inner lr x steps and tuned on `val`, and the shortcut probes (reversed,
   shuffled, another task's instruction, the opposite one). Then filmstrips (an expert and a
   failing episode of every MT10 task, frames over every method's values) and `report.md`.

Every step is cached in --out; a rerun redoes only what is missing or was asked with other
settings (then it says so and stops: use another --out). Sizes: `tiny` (the test suite's),
`quick` (all 40 + 10 tasks, 2 demos a task, 4 expert and 4 failing episodes per MT10 task at
224 x 224, int8 image tower: 50 min of compute on 2 CPU cores shared with other work), `paper` (10 demos a task,
20 + 20 episodes per MT10 task, fp32). The encoder is a random-init ViT-B-32-quickgelu unless
--encoder names an exported one: the report's first line says which, and numbers from an
untrained encoder are not the paper's.
"""
import argparse
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import run as mt10  # noqa: E402  (the offline-RL experiment's helpers: vita, encoder, encode, timings)
import world  # noqa: E402

SIZES = {
    "tiny": dict(train_tasks=2, train_episodes=2, val_episodes=1, mt10_tasks=2, expert_episodes=1, horizon=30,
                 image=64, encoder="tiny", precision="fp32", epochs=3, lr=3e-3, paper_epochs=1, seeds=2,
                 bootstrap_reps=200, filmstrip_frames=4),
    "quick": dict(train_tasks=40, train_episodes=2, val_episodes=1, mt10_tasks=10, expert_episodes=4, horizon=150,
                  image=224, encoder="vit-b-32", precision="int8", epochs=40, lr=3e-3, paper_epochs=5, seeds=3,
                  bootstrap_reps=10000, filmstrip_frames=8),
    "paper": dict(train_tasks=40, train_episodes=10, val_episodes=2, mt10_tasks=10, expert_episodes=20, horizon=150,
                  image=224, encoder="vit-b-32", precision="fp32", epochs=40, lr=3e-3, paper_epochs=5, seeds=3,
                  bootstrap_reps=10000, filmstrip_frames=8),
}
# The paper's training budget (lr 1e-4; 5 epochs of its data).
PAPER_LR = 1e-4
# Reset seeds of each part of the data, far apart, so that no MT10 layout is a training one.
SEED_BASE = {"train": 0, "val": 500, "mt10": 10000}


def say(text):
    print(f"evidence: {text}", file=sys.stderr, flush=True)


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True, help="the run's folder (a rerun reuses what is there)")
    p.add_argument("--size", choices=sorted(SIZES), default="quick", help="tiny, quick (default) or paper")
    p.add_argument("--encoder", help="an exported encoder folder (default: random-init ViT-B-32-quickgelu)")
    p.add_argument("--precision", help="the image tower's precision for `vita encode` (default: the size's; "
                                       "with --encoder, fp32 unless given)")
    p.add_argument("--vita", default=os.path.join(os.environ.get("CARGO_TARGET_DIR", os.path.join(mt10.ROOT, "target")),
                                                 "release", "vita"), help="the vita binary")
    p.add_argument("--seed", type=int, default=0, help="first training seed, and the data's and bootstrap's (default 0)")
    p.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="CPU threads (default: every CPU)")
    a = p.parse_args(argv)
    if a.threads < 1:
        p.error(f"--threads {a.threads}: at least 1")
    if not os.access(a.vita, os.X_OK):
        p.error(f"--vita {a.vita}: no such binary; build it with `cargo build --release -p vita-cli`")
    if a.encoder and not os.path.isfile(os.path.join(a.encoder, "encoder.json")):
        p.error(f"--encoder {a.encoder}: no encoder.json (export one with scripts/export_openclip.py)")
    if a.precision and a.precision not in ("fp32", "bf16", "int8"):
        p.error(f"--precision {a.precision}: fp32, bf16 or int8")
    return a


def no_mt10_in(manifest):
    """Refuses a training manifest with an MT10 task, instruction or layout seed in it."""
    mt10_texts = {world.INSTRUCTIONS[t]: t for t in world.MT10}
    with open(manifest) as f:
        for n, line in enumerate(f, 1):
            e = json.loads(line)
            task = e.get("metaworld_task") or e["id"].rsplit("-", 1)[0]
            text = e.get("task", "")
            if task in world.MT10 or text in mt10_texts or e.get("reset_seed", 0) % 100000 >= SEED_BASE["mt10"]:
                sys.exit(f"evidence: {manifest} line {n}: {e['id']} is MT10 data ({task!r}, {text!r}); "
                         "the value models must not see MT10")


def render_job(job):
    """One task's episodes, in a worker process: frames as JPEG folders; manifest lines and the
    per-episode record returned."""
    os.environ.setdefault("LP_NUM_THREADS", "1")  # Mesa's software rasterizer: one thread a worker
    import warnings
    warnings.filterwarnings("ignore")  # the scripted policies' "Constant(s) may be too high"
    import numpy as np
    k, task, part, folder, size, seed = job
    env, policy = world.make_env(task, size["image"], seed + k)
    rng = np.random.default_rng([seed, k, SEED_BASE[part]])
    lines, records = [], []

    def keep(ep, ep_id, reset_seed, kind, dataset, split, expert):
        frames = os.path.join(folder, "frames", ep_id)
        world.save_frames(frames, ep["frames"])
        lines.append({"id": ep_id, "task": world.INSTRUCTIONS[task], "frames": frames, "dataset": dataset,
                      "split": split, "expert": expert})
        records.append({"id": ep_id, "metaworld_task": task, "kind": kind, "reset_seed": reset_seed,
                        "frames": len(ep["frames"]), "success": ep["first_success"] is not None,
                        "first_success": ep["first_success"], "dataset": dataset, "split": split})

    if part == "mt10":
        experts = []
        for e in range(size["expert_episodes"]):
            reset = seed * 100000 + SEED_BASE["mt10"] + e
            ep = world.episode(env, policy, rng, size["horizon"], 0.0, reset, stop_after_success=10)
            experts.append((reset, len(ep["actions"])))  # as long as the expert's episode, success + 10
            keep(ep, f"{task}-expert{e}", reset, "expert", "mt10_expert", "test", True)
        for i in range(max(size["expert_episodes"], len(world.FAILING))):
            kind = world.FAILING[i % len(world.FAILING)]
            reset, length = experts[i % len(experts)]
            ep = world.failing_episode(env, policy, rng, kind, length, reset)
            dataset = "mt10_failing_succeeded" if ep["success"] else "mt10_failing"
            keep(ep, f"{task}-{kind}{i}", reset, kind, dataset, "test", False)
    else:
        n = size["train_episodes"] if part == "train" else size["val_episodes"]
        for e in range(n):
            reset = seed * 100000 + SEED_BASE[part] + e
            ep = world.episode(env, policy, rng, size["horizon"], 0.0, reset, stop_after_success=10)
            keep(ep, f"{task}-{part}{e}", reset, "expert", "metaworld_train", part, True)
    env.close()
    return lines, records


def collect(a, size, name, parts):
    """Renders the episodes of `parts` ({part: tasks}) into `name/`: frame folders, a manifest
    for `vita encode` and `episodes.jsonl` (kind, reset seed, length, the simulator's success)."""
    import multiprocessing
    folder = os.path.join(a.out, name)
    done = os.path.join(folder, "collected.json")
    want = {"parts": parts, "image": size["image"], "horizon": size["horizon"], "seed": a.seed,
            "episodes": [size["train_episodes"], size["val_episodes"], size["expert_episodes"]]}
    if os.path.isfile(done):
        have = json.load(open(done))
        differ = [k for k in want if have.get(k) != want[k]]
        if differ:
            sys.exit(f"evidence: {folder} was rendered with other settings ({', '.join(differ)}); use another --out")
        return folder
    os.makedirs(folder, exist_ok=True)
    started = time.time()
    jobs = [(k, task, part, folder, size, a.seed) for part, tasks in parts.items() for k, task in enumerate(tasks)]
    lines, records = [], []
    with multiprocessing.get_context("spawn").Pool(min(a.threads, len(jobs))) as pool:
        for i, (ls, rs) in enumerate(pool.imap(render_job, jobs)):
            lines += ls
            records += rs
            ok = sum(r["success"] for r in rs)
            say(f"{name}: {jobs[i][1]} ({jobs[i][2]}, {i + 1}/{len(jobs)}): {len(rs)} episodes, {ok} succeeded")
    for path, rows in (("manifest.jsonl", lines), ("episodes.jsonl", records)):
        tmp = os.path.join(folder, f"{path}.tmp-{os.getpid()}")
        with open(tmp, "w") as f:
            for row in rows:
                f.write(json.dumps(row) + "\n")
        os.replace(tmp, os.path.join(folder, path))
    world.write_json(done, want)
    mt10.timed(a, f"render {name}", time.time() - started)
    return folder


def methods(a, size):
    """The checkpoints to train: label -> (method, seed, lr, epochs, extra flags)."""
    seeds = range(a.seed, a.seed + size["seeds"])
    out = {("vita" if s == a.seed else f"vita-s{s}"): ("vita", s, size["lr"], size["epochs"], []) for s in seeds}
    out["vita-mixed"] = ("vita", a.seed, size["lr"], size["epochs"], ["--order-augment", "mixed"])
    out["vita-paper"] = ("vita", a.seed, PAPER_LR, size["paper_epochs"], [])
    # CLIP-FT with the same seeds: "VITA beats CLIP-FT" is a difference, so both need them.
    out.update({("clip-ft" if s == a.seed else f"clip-ft-s{s}"): ("clip-ft", s, size["lr"], size["epochs"], [])
                for s in seeds})
    out["clip-gru"] = ("clip-gru", a.seed, size["lr"], size["epochs"], [])
    return out


def train(a, size, store):
    checkpoints = {}
    for label, (method, seed, lr, epochs, extra) in methods(a, size).items():
        ckpt = os.path.join(a.out, "checkpoints", label)
        config = os.path.join(ckpt, "config.json")
        if not (os.path.isfile(config) and json.load(open(config)).get("epochs_done") == epochs):
            say(f"training {label} ({method}, seed {seed}, lr {lr:g} x {epochs} epochs{' ' + ' '.join(extra) if extra else ''})")
            started = time.time()
            cfg = os.path.join(a.out, "configs", f"{label}.json")
            os.makedirs(os.path.dirname(cfg), exist_ok=True)
            world.write_json(cfg, {"train": {"lr": lr}})
            mt10.vita(a, "train", "--method", method, "--store", store, "--split", "train", "--val-split", "val",
                      "--out", ckpt, "--epochs", epochs, "--config", cfg, "--seed", seed, *extra)
            mt10.timed(a, f"train {label}", time.time() - started)
        checkpoints[label] = ckpt
    return checkpoints


def evaluate(a, size, encoder, train_store, test_store, checkpoints, records):
    """`vita eval --probes` of every method on MT10's expert and failed episodes (the tables'
    data; accidental successes are left out), tuned on `val`."""
    out = os.path.join(a.out, "eval")
    datasets = [d for d in ("mt10_expert", "mt10_failing") if any(r["dataset"] == d for r in records)]
    args = ["eval", *[x for label, ckpt in checkpoints.items() for x in ("--method", f"{label}={ckpt}")],
            "--method", "vlm-cl", "--method", "vlm-rm", "--method", "clock",
            "--store", train_store, "--store", test_store, "--split", "test", "--val-split", "val",
            *[x for d in datasets for x in ("--dataset", d)],
            "--expert-dataset", "mt10_expert", "--scripted", "mt10_failing", "--encoder", encoder, "--probes",
            "--plot-trajectories", "1", "--bootstrap-reps", size["bootstrap_reps"], "--seed", a.seed, "--out", out]
    args = [str(x) for x in args]
    stamp = os.path.join(out, "evidence-args.json")
    if os.path.isfile(os.path.join(out, "eval.json")) and os.path.isfile(stamp) and json.load(open(stamp)) == args:
        return out, args
    say("vita eval --probes on MT10 (zero-shot), TTT variants tuned on the validation split")
    started = time.time()
    table = mt10.vita(a, *args)
    print(table, file=sys.stderr)
    world.write_json(stamp, args)
    mt10.timed(a, "eval", time.time() - started)
    return out, args


def read_table(eval_dir, stem):
    path = os.path.join(eval_dir, f"{stem}.json")
    return json.load(open(path))["results"] if os.path.isfile(path) else None


def read_values(eval_dir):
    """values.jsonl: {(method, id): values}."""
    out = {}
    with open(os.path.join(eval_dir, "values.jsonl")) as f:
        next(f)
        for line in f:
            v = json.loads(line)
            out[(v["method"], v["id"])] = v["values"]
    return out


def filmstrips(a, size, test_dir, records, values, labels):
    """An expert and a failing episode of every MT10 task: frames above every method's values
    (`filmstrips/<task>.png`)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image
    out = os.path.join(a.out, "filmstrips")
    os.makedirs(out, exist_ok=True)
    files = []
    by_task = {}
    for r in records:
        by_task.setdefault(r["metaworld_task"], []).append(r)
    for n, (task, recs) in enumerate(by_task.items()):
        expert = next((r for r in recs if r["kind"] == "expert"), None)
        failing = [r for r in recs if r["dataset"] == "mt10_failing"]
        # Each task shows another failing behaviour, so that all of them appear.
        failing = sorted(failing, key=lambda r: (world.FAILING.index(r["kind"]) - n) % len(world.FAILING))[:1]
        shown = [r for r in [expert, *failing] if r is not None]
        k = size["filmstrip_frames"]
        fig = plt.figure(figsize=(1.5 * k + 1.6, 3.2 * len(shown)))
        grid = fig.add_gridspec(2 * len(shown), k, height_ratios=[1.6, 1.2] * len(shown))
        for row, r in enumerate(shown):
            folder = os.path.join(test_dir, "frames", r["id"])
            picks = sorted({round(i * (r["frames"] - 1) / max(k - 1, 1)) for i in range(k)})
            for col, t in enumerate(picks):
                ax = fig.add_subplot(grid[2 * row, col])
                ax.imshow(Image.open(os.path.join(folder, f"im_{t}.jpg")))
                ax.set_axis_off()
                ax.set_title(f"t={t}", fontsize=7)
            ax = fig.add_subplot(grid[2 * row + 1, :])
            for label in labels:
                v = values.get((label, r["id"]))
                if v is not None:
                    style = dict(lw=2.0, zorder=5) if label == "vita" else dict(lw=1.0, ls="--" if label == "clock" else "-")
                    ax.plot(range(len(v)), v, label=label, **style)
            ax.set_ylim(0, 1)
            ax.set_ylabel("value", fontsize=8)
            won = "succeeded" if r["success"] else "failed"
            ax.set_title(f"{r['kind']} ({won} in the simulator)", fontsize=8)
            ax.tick_params(labelsize=7)
            if row == 0:
                ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.0, 1.0))
        fig.suptitle(f"{task}: \"{world.INSTRUCTIONS[task]}\"", fontsize=9)
        fig.tight_layout()
        path = os.path.join(out, f"{task}.png")
        tmp = f"{path}.tmp-{os.getpid()}.png"
        fig.savefig(tmp, dpi=90)
        plt.close(fig)
        os.replace(tmp, path)
        files.append(os.path.relpath(path, a.out))
    return files


def reading(forward, reversed_, shuffled):
    """What the time-order probes say of a value: one read from the frames flips its VOC when
    the episode is reversed; one that follows elapsed time (a clock, rising or falling) keeps
    its sign whatever the order."""
    if forward is None or reversed_ is None or abs(forward) < 0.2:
        return "-" if forward is None else "orders no frames (VOC within ±0.2)"
    if reversed_ * forward > 0 and abs(reversed_) > 0.5 * abs(forward):
        return "follows elapsed time (keeps its VOC's sign reversed)"
    if reversed_ * forward < 0 and abs(reversed_) > 0.5 * abs(forward):
        drift = shuffled is not None and shuffled * forward > 0 and abs(shuffled) > 0.1
        drift = " (and some drift: shuffled keeps the sign, beyond ±0.1)" if drift else ""
        return "reads the order from the frames" + drift
    return "neither clearly"


def seeds_table(probes_order, ablation, labels, seed):
    """Per checkpoint on mt10_expert: forward / reversed / shuffled VOC, the frozen head's VOC,
    and what the probes say."""
    order = {}
    for row in probes_order or []:
        if row.get("dataset") == "mt10_expert":
            order[row["method"]] = row
    modes = {}
    for row in ablation or []:
        if row.get("dataset") == "mt10_expert" and row.get("mode") in ("vita", "frozen"):
            modes.setdefault(row["checkpoint"], {})[row["mode"]] = row.get("voc") or {}
    lines = ["| method | forward | reversed | shuffled | frozen head | TTT's gain [95 % CI] | reading |",
             "|---|---:|---:|---:|---:|---:|---|"]
    f = lambda x: "-" if x is None else f"{x:.3f}"  # noqa: E731
    for label in labels:
        o = order.get(label, {})
        fw, rv, sh = o.get("forward"), o.get("reversed"), o.get("shuffled")
        m = modes.get(label, {})
        gain = ttt_gain(m.get("vita", {}).get("per_trajectory"), m.get("frozen", {}).get("per_trajectory"), seed)
        gain = "-" if gain is None else f"{gain[0]:+.3f} [{gain[1]:+.3f}, {gain[2]:+.3f}]"
        lines.append(f"| {label} | {f(fw)} | {f(rv)} | {f(sh)} | {f(m.get('frozen', {}).get('voc'))} | {gain} | "
                     f"{reading(fw, rv, sh)} |")
    return "\n".join(lines)


def ttt_gain(sequential, frozen, seed, reps=10000):
    """VITA's VOC minus its frozen head's on the same trajectories: the mean difference and
    its 95 % percentile bootstrap interval over trajectories (paired), or None."""
    import numpy as np
    if not sequential or not frozen:
        return None
    ids = sorted(set(sequential) & set(frozen))
    d = np.array([sequential[i] - frozen[i] for i in ids])
    rng = np.random.default_rng(seed)
    means = d[rng.integers(0, len(d), size=(reps, len(d)))].mean(axis=1)
    return float(d.mean()), float(np.quantile(means, 0.025)), float(np.quantile(means, 0.975))


def episodes_table(records):
    """Per MT10 task: how often each behaviour succeeded in the simulator, and the lengths."""
    kinds = ["expert", *world.FAILING]
    lines = ["| task | " + " | ".join(kinds) + " | frames (mean) |", "|---" * (len(kinds) + 2) + "|"]
    by_task = {}
    for r in records:
        by_task.setdefault(r["metaworld_task"], []).append(r)
    for task, recs in by_task.items():
        cells = []
        for kind in kinds:
            rs = [r for r in recs if r["kind"] == kind]
            cells.append(f"{sum(r['success'] for r in rs)}/{len(rs)}" if rs else "-")
        lines.append(f"| {task} | " + " | ".join(cells) + f" | {sum(r['frames'] for r in recs) / len(recs):.0f} |")
    return "\n".join(lines)


def report(a, size, encoder, eval_dir, eval_args, records, strips, labels, started):
    enc = json.load(open(os.path.join(encoder, "encoder.json")))
    weights = enc.get("weights") or {}
    version = mt10.vita(a, "--version").split()[-1]
    if weights.get("kind") == "random-init":
        head = (f"> **Encoder `{enc.get('model', '?')}` with random-init weights (seed {weights.get('seed')}): pretrained "
                "weights cannot be downloaded here. These numbers test VITA on Meta-World with features of an "
                "untrained network; they are not the paper's, and the instruction is a per-task random vector.**")
    else:
        head = f"> Encoder `{enc.get('model', '?')}`, weights {json.dumps(weights)}."
    accidental = [r["id"] for r in records if r["kind"] != "expert" and r["success"]]
    failed_experts = [r["id"] for r in records if r["kind"] == "expert" and not r["success"]]
    tables = open(os.path.join(eval_dir, "tables.md")).read()
    cmd = " ".join(["scripts/metaworld/evidence.py", "--out", a.out, "--size", a.size, "--seed", str(a.seed)]
                   + (["--encoder", a.encoder] if a.encoder else []))
    steps = mt10.timings(a)
    md = [f"# VITA zero-shot on Meta-World MT10 ({a.size})", "", head, "",
          f"vita {version}, seed {a.seed}, {time.strftime('%Y-%m-%d', time.gmtime())}, "
          f"{mt10.machine()}. Value models trained on "
          f"{size['train_tasks']} Meta-World tasks outside MT10 ({size['train_episodes']} expert demos each, split "
          f"`train`; {size['val_episodes']} more per task on other layouts, split `val`), {size['image']} x "
          f"{size['image']} corner-camera frames, image tower in {a.precision}. Chosen budget: lr {size['lr']:g} x "
          f"{size['epochs']} epochs; `vita-paper`: the paper's lr {PAPER_LR:g} x {size['paper_epochs']} epochs. "
          f"`vita-s<N>`: VITA with another training seed; `vita-mixed`: `--order-augment mixed`.", "",
          "## The MT10 episodes (success in the simulator)", "",
          f"{size['expert_episodes']} expert episodes per task (each ends 10 steps after its first success, or at "
          f"the horizon {size['horizon']}), and failing ones on the same layouts, each as long as the expert's "
          "episode there. A failing episode that succeeded by accident counts as a success: it is in "
          "`mt10_failing_succeeded`, left out of the tables below (BinVOC compares the experts with the "
          "failures).", "",
          episodes_table(records), "",
          f"Accidental successes: {', '.join(accidental) or 'none'}. Expert episodes without success: "
          f"{', '.join(failed_experts) or 'none'}.", "",
          "## Time-order probes and the frozen head on `mt10_expert`", "",
          "A value that reads progress from the frames flips its VOC when the episode is played backwards and "
          "falls to about 0 shuffled; a clock keeps its VOC. The frozen head is the same checkpoint without its "
          "test-time updates; TTT's gain is VITA's VOC minus the frozen head's, paired over the same episodes, with a "
          "bootstrap interval. **The paper's budget is reported "
          "beside the chosen one: at so few steps the head is its initialization's clock, so read `vita-paper` "
          "with its reversed column.**", "",
          seeds_table(read_table(eval_dir, "probes_order"), read_table(eval_dir, "ablation"), labels, a.seed), "",
          "## Every table of `vita eval`", "",
          ("\n" + tables).replace("\n## ", "\n### ").lstrip("\n"), ""]
    if strips:
        md += ["## Filmstrips (an expert and a failing episode per task)", ""]
        md += [f"![{s}]({s})" for s in strips]
        md.append("")
    md += ["## How it was made", "", "```sh", cmd, f"vita {' '.join(eval_args)}", "```", "",
           "Steps (seconds, when each did its work): " + "; ".join(f"{k} {v:g}" for k, v in steps.items()) + ".", ""]
    text = "\n".join(md)
    tmp = os.path.join(a.out, f"report.md.tmp-{os.getpid()}")
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, os.path.join(a.out, "report.md"))
    world.write_json(os.path.join(a.out, "results.json"), {
        "kind": "vita-mt10-evidence", "size": a.size, "config": size, "seed": a.seed, "precision": a.precision,
        "vita_version": version, "encoder": {"dir": encoder, "model": enc.get("model"), "weights": weights},
        "machine": mt10.machine(),
        "train_tasks": world.outside_mt10()[: size["train_tasks"]], "mt10_tasks": world.MT10[: size["mt10_tasks"]],
        "methods": {k: {"method": m, "seed": s, "lr": lr, "epochs": e, "flags": x}
                    for k, (m, s, lr, e, x) in methods(a, size).items()},
        "episodes": records, "accidental_successes": accidental, "eval": os.path.relpath(eval_dir, a.out),
        "filmstrips": strips, "timings": steps, "seconds": round(time.time() - started, 1)})
    return text


def main(argv):
    a = parse_args(argv)
    mt10.quiet_python_logs()
    size = SIZES[a.size]
    a.precision = a.precision or ("fp32" if a.encoder else size["precision"])
    a.out = os.path.abspath(a.out)
    os.makedirs(a.out, exist_ok=True)
    started = time.time()
    if not os.path.isfile(os.path.join(a.out, "mt10", "collected.json")):
        problem = world.rendering_problem()
        if problem:
            sys.exit(f"evidence: cannot render Meta-World here: {problem}")
    encoder = mt10.encoder_dir(a, size, precision=a.precision)
    train_tasks = world.outside_mt10()[: size["train_tasks"]]
    train_dir = collect(a, size, "train", {"train": train_tasks, "val": train_tasks})
    no_mt10_in(os.path.join(train_dir, "manifest.jsonl"))
    no_mt10_in(os.path.join(train_dir, "episodes.jsonl"))
    train_store = mt10.encode(a, encoder, train_dir, precision=a.precision)
    checkpoints = train(a, size, train_store)
    test_dir = collect(a, size, "mt10", {"mt10": world.MT10[: size["mt10_tasks"]]})
    test_store = mt10.encode(a, encoder, test_dir, precision=a.precision)
    records = [json.loads(line) for line in open(os.path.join(test_dir, "episodes.jsonl"))]
    eval_dir, eval_args = evaluate(a, size, encoder, train_store, test_store, checkpoints, records)
    labels = [*checkpoints, "vlm-cl", "vlm-rm", "clock"]
    # The filmstrips show one VITA per kind (not every seed), so that the curves stay readable.
    shown = [m for m in labels if "-s" not in m]
    strips = filmstrips(a, size, test_dir, records, read_values(eval_dir), shown)
    text = report(a, size, encoder, eval_dir, eval_args, records, strips, labels, started)
    print(text.split("## Every table")[0])
    say(f"report: {os.path.join(a.out, 'report.md')}")


if __name__ == "__main__":
    main(sys.argv[1:])
