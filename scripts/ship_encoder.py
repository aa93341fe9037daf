#!/usr/bin/env python3
"""Packs an encoder made by scripts/pretrain_clip.py on a `vita synth --corpus` into the folder
the project ships (`encoders/vita-synth-clip/`), with what a test needs to check it on a fresh
clone:

    .venv/bin/python scripts/probe_done.py --encoder runs/synth-clip --corpus corpora/synth-heldout \\
        --cnn 20 --out runs/synth-clip-probe.json
    .venv/bin/python scripts/ship_encoder.py --encoder runs/synth-clip --corpus corpora/synth-train \\
        --heldout corpora/synth-heldout --probe runs/synth-clip-probe.json --out encoders/vita-synth-clip

Writes (the folder replaced atomically):
  encoder.json, image.pt, text.pt, tokenizer.json, pretrain.json   the export, as made
  probe.json     scripts/probe_done.py's report on the held-out corpus (linear probes of the
                 caption facts on the embeddings, beside the pixels and a small CNN)
  corpus.json    the training corpus's own record (world version, seed, size)
  texts.txt      every text the encoder was trained on (captions and done instructions), one a line
  check/         a few frames of the held-out corpus, JPEGs as rendered
  check.json     per check frame: its instruction and whether the world says it is done; the image
                 and instruction embeddings that Python gives (the TorchScript towers on PIL +
                 open_clip's eval transform, L2-normalized), and the done-frame check over them
  README.md      what it is, the commands that made it, its figures against the targets
  SHA256SUMS     sha256 of every other file, as `sha256sum -c` reads it

The frames picked are fixed by --seed; the check's figure is small (a few pairs per instruction)
and is there to be reproduced by the Rust side, not to be read as the encoder's figure: that is
in pretrain.json (`retrieval`) over every held-out frame.

The functions above `main` (picking check frames, Python's embeddings, the done-frame check,
packing a folder with SHA256SUMS) are shared with scripts/metaworld/ship_encoder.py.
"""
import argparse
import json
import os
import random
import shutil
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from export_openclip import sha256_of  # noqa: E402
from pretrain_clip import read_corpus, texts_of  # noqa: E402
from provenance import machine, project_version, write_json  # noqa: E402

EXPORT_FILES = ["encoder.json", "image.pt", "text.pt", "tokenizer.json", "pretrain.json"]

# What the issue that asked for this encoder set as the held-out targets, and the figures of the
# world version 2 encoder they replace (docs/FINDINGS.md of 2026-12-16).
TARGETS = {"done_frame": 0.80, "probe_auc": 0.90, "retrieval_top5": 0.30}
BEFORE = {"done_frame": 0.495, "retrieval_top5": 0.045,
          "probe_auc": {"an object in or on the container": 0.52, "the drawer open": 0.85,
                        "the gripper holding an object": 0.51}}


def pick(records, key, groups, per_group, rng, label):
    """Per group (the first `groups` in sorted order, spread) of the (record, task) pairs that
    `key` names, `per_group` frames where the task's instruction is done and `per_group` where it
    is not."""
    by_key = {}
    for r in records:
        for t in r["tasks"]:
            if isinstance(t.get("done"), bool):
                by_key.setdefault(key(r, t), ([], []))[0 if t["done"] else 1].append((r, t["text"], t["done"]))
    usable = sorted(k for k, (d, u) in by_key.items() if len(d) >= per_group and len(u) >= per_group)
    if len(usable) < groups:
        sys.exit(f"ship_encoder: {label} has only {len(usable)} groups with {per_group} done and not-done frames")
    chosen = [usable[round(i * (len(usable) - 1) / max(groups - 1, 1))] for i in range(groups)]
    out = []
    for k in chosen:
        done, undone = by_key[k]
        for r, text, is_done in rng.sample(done, per_group) + rng.sample(undone, per_group):
            out.append({"corpus": label, "task": k, "instruction": text, "done": is_done,
                        "source": r["image"], "behaviour": r.get("behaviour")})
    return out


def done_frame_check(frames, image_emb, text_emb, texts):
    """Per corpus: the share of (done frame, not-done frame) pairs of the same instruction in
    which the done frame's cosine with the instruction is the higher; ties count a half."""
    out = {}
    for corpus in sorted({f["corpus"] for f in frames}):
        wins, pairs = 0.0, 0
        for text in sorted({f["instruction"] for f in frames if f["corpus"] == corpus}):
            t = text_emb[texts.index(text)]
            score = lambda i: float(image_emb[i] @ t)  # noqa: E731
            idx = [i for i, f in enumerate(frames) if f["corpus"] == corpus and f["instruction"] == text]
            for i in (i for i in idx if frames[i]["done"]):
                for j in (j for j in idx if not frames[j]["done"]):
                    wins += 1.0 if score(i) > score(j) else 0.5 if score(i) == score(j) else 0.0
                    pairs += 1
        out[corpus] = {"accuracy": wins / pairs if pairs else None, "pairs": pairs}
    return out


def copy_check_frames(tmp, frames, folders):
    """Copies each frame's JPEG into tmp/check/ and records its path there as `image`."""
    os.makedirs(os.path.join(tmp, "check"))
    for k, fr in enumerate(frames):
        tag = "".join(c if c.isalnum() or c == "-" else "-" for c in str(fr["task"]))[:40]
        name = f"{k:02d}-{fr['corpus']}-{tag}.jpg"
        shutil.copyfile(os.path.join(folders[fr["corpus"]], fr["source"]), os.path.join(tmp, "check", name))
        fr["image"] = f"check/{name}"


def python_embeddings(torch, open_clip, Image, tmp, enc, frames):
    """The check frames' and their instructions' embeddings from the packed TorchScript towers,
    through open_clip's eval transform of the encoder's settings; and the instructions' order."""
    image_tower = torch.jit.load(os.path.join(tmp, "image.pt"), map_location="cpu").eval()
    text_tower = torch.jit.load(os.path.join(tmp, "text.pt"), map_location="cpu").eval()
    transform = open_clip.image_transform(enc["image_size"], is_train=False, mean=enc["mean"], std=enc["std"],
                                          resize_mode=enc.get("resize_mode", "shortest"),
                                          interpolation=enc.get("interpolation", "bicubic"))
    instructions = sorted({f["instruction"] for f in frames})
    with torch.no_grad():
        pixels = torch.stack([transform(Image.open(os.path.join(tmp, f["image"])).convert("RGB")) for f in frames])
        image_emb = torch.nn.functional.normalize(image_tower(pixels), dim=-1)
        tokens = open_clip.tokenize(instructions, context_length=enc["context_length"])
        text_emb = torch.nn.functional.normalize(text_tower(tokens), dim=-1)
    return image_emb, text_emb, instructions


def check_record(a_seed, made_by, torch, open_clip, frames, instructions, image_emb, text_emb, check, figures):
    return {
        "kind": "vita-encoder-check", "seed": a_seed, "vita_version": project_version(), "made_by": made_by,
        "versions": {"open_clip": open_clip.__version__, "torch": torch.__version__.split("+")[0]},
        "frames": frames, "instructions": instructions,
        "image_embeddings": [[round(x, 7) for x in row] for row in image_emb.tolist()],
        "text_embeddings": [[round(x, 7) for x in row] for row in text_emb.tolist()],
        "done_frame_check": check, "pretrain_figures": figures,
    }


def opening(torch, a):
    """The export's encoder.json and pretrain.json and the corpus's texts, once checked that the
    encoder was trained on `a.corpus` and on all of its texts."""
    torch.set_num_threads(min(2, os.cpu_count() or 1))
    enc = json.load(open(os.path.join(a.encoder, "encoder.json")))
    report = json.load(open(os.path.join(a.encoder, "pretrain.json")))
    if os.path.realpath(report["corpus"]["path"]) != os.path.realpath(a.corpus):
        sys.exit(f"ship_encoder: --encoder {a.encoder} was trained on {report['corpus']['path']}, not {a.corpus}")
    texts = sorted({t for r in a.corpus_data["records"] for t in texts_of(r)})
    if len(texts) != report["corpus"]["texts"]:
        sys.exit(f"ship_encoder: {len(texts)} texts in {a.corpus}, the report says {report['corpus']['texts']}")
    return enc, report, texts


def staging(out):
    """A temporary folder beside `out` to build it in."""
    out = os.path.abspath(out)
    os.makedirs(os.path.dirname(out), exist_ok=True)
    return tempfile.mkdtemp(prefix=".ship-", dir=os.path.dirname(out))


def finish(tmp, out):
    """Writes SHA256SUMS over every file of tmp, makes them world-readable and puts tmp in
    out's place (the old folder, if any, removed only once the new one is there)."""
    out = os.path.abspath(out)
    names = sorted(os.path.relpath(os.path.join(d, f), tmp) for d, _, fs in os.walk(tmp) for f in fs)
    with open(os.path.join(tmp, "SHA256SUMS"), "w") as f:
        f.write("".join(f"{sha256_of(os.path.join(tmp, n))}  {n}\n" for n in names))
    for d, _, fs in os.walk(tmp):
        os.chmod(d, 0o755)
        for name in fs:
            os.chmod(os.path.join(d, name), 0o644)
    if os.path.exists(out):
        old = tempfile.mkdtemp(prefix=".ship-old-", dir=os.path.dirname(out))
        os.replace(out, os.path.join(old, "x"))
        os.replace(tmp, out)
        shutil.rmtree(old)
    else:
        os.replace(tmp, out)


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--encoder", required=True, help="the folder scripts/pretrain_clip.py wrote")
    p.add_argument("--corpus", required=True, help="the corpus it was trained on (its --corpus)")
    p.add_argument("--heldout", required=True, help="the held-out corpus (its --heldout)")
    p.add_argument("--probe", required=True, help="scripts/probe_done.py's report of the encoder on --heldout")
    p.add_argument("--out", required=True, help="the folder to write (replaced)")
    p.add_argument("--instructions", type=int, default=8, help="instructions in the check (default 8)")
    p.add_argument("--per-instruction", type=int, default=2,
                   help="done and not-done frames per instruction (default 2 each)")
    p.add_argument("--seed", type=int, default=0, help="seed of the frames picked (default 0)")
    a = p.parse_args(argv)
    for name in ("encoder.json", "pretrain.json"):
        if not os.path.isfile(os.path.join(a.encoder, name)):
            p.error(f"--encoder {a.encoder}: no {name} (a folder scripts/pretrain_clip.py wrote)")
    a.corpus_data, a.heldout_data = (read_corpus(p, flag, folder) for flag, folder in
                                     (("--corpus", a.corpus), ("--heldout", a.heldout)))
    for flag, data in (("--corpus", a.corpus_data), ("--heldout", a.heldout_data)):
        if data["meta"].get("kind") != "vita-synth-corpus":
            p.error(f"{flag}: not a `vita synth --corpus` folder (for Meta-World: scripts/metaworld/ship_encoder.py)")
    try:
        with open(a.probe) as f:
            a.probe_data = json.load(f)
    except (OSError, ValueError) as e:
        p.error(f"--probe {a.probe}: not a readable JSON report ({e})")
    if a.probe_data.get("kind") != "vita-probe-done" or "facts" not in a.probe_data:
        p.error(f"--probe {a.probe}: not a scripts/probe_done.py --cnn report")
    if os.path.realpath(a.probe_data.get("encoder", "")) != os.path.realpath(a.encoder) or \
            os.path.realpath(a.probe_data.get("corpus", "")) != os.path.realpath(a.heldout):
        p.error(f"--probe {a.probe}: made for {a.probe_data.get('encoder')} on {a.probe_data.get('corpus')}, "
                f"not --encoder {a.encoder} on --heldout {a.heldout}")
    return a


def figures(report, probe):
    """The held-out figures against the targets: [(name, before, target, value, met)]."""
    r = report["retrieval"]["trained"]
    rows = [("done-frame check (one instruction: done frame above not-done frame)", BEFORE["done_frame"],
             TARGETS["done_frame"], r["done_frame_vs_not_done_frame"]["accuracy"]),
            ("image → text retrieval top-5", BEFORE["retrieval_top5"], TARGETS["retrieval_top5"],
             r["image_to_text"]["top5"])]
    facts = {f["fact"]: f for f in probe["facts"]["per_fact"]}
    for fact, before in BEFORE["probe_auc"].items():
        value = facts.get(fact, {}).get("features_linear_auc")
        rows.append((f"linear probe AUC on the embeddings: {fact}", before, TARGETS["probe_auc"], value))
    return [(n, b, t, v, v is not None and v >= t) for n, b, t, v in rows]


def readme(report, corpus, probe, check, frames):
    c, held = report["corpus"], report["heldout"]
    zero = report.get("unseen_tokens_zeroed") or {}
    flags = ["--preset", report["preset"], "--seed", str(report["seed"]), "--steps", str(report["steps"]),
             "--batch", str(report["batch"]), "--lr", f"{report['lr']:g}", "--hard-negatives",
             f"{report['hard_negatives']:g}", "--negative-texts", f"{report.get('negative_texts', 0):g}",
             *(["--multi-positive"] if report.get("multi_positive") else []),
             "--threads", str(report["threads"])]
    version = corpus.get("world_version")
    vis = report["model_config"]["vision_cfg"]
    lines = [
        "# The synthetic world's encoder (in-house CLIP, not OpenAI's weights)", "",
        f"An open_clip CLIP ({report['model']}: ViT image tower at {vis['image_size']} px in patches of "
        f"{vis['patch_size']}, width {vis['width']}, {vis['layers']} layers; embedding "
        f"{report['model_config']['embed_dim']}) trained contrastively here, from seed {report['seed']}, on "
        f"{c['pairs']} frames of random states of `vita synth` world version {version} (corpus seed "
        f"{c['config']['seed']}) with captions of each state's own facts — which object is in or on the container, "
        "left or right of it, on another block, held; the drawer; the gripper; the arm and table — and the "
        "instructions of the tasks the frame shows done, never the time, a step index or a progress label "
        "(`texts.txt`; checked by the test suite). It knows the synthetic world only: use it there. "
        "`scripts/demo.sh` uses it by default.", "",
        "```sh",
        f"vita synth --corpus {c['pairs']} --seed {c['config']['seed']} --world-version {version} --out corpora/synth-train",
        f"vita synth --corpus {held['pairs']} --seed {held['config']['seed']} --world-version {version} "
        "--out corpora/synth-heldout",
        f".venv/bin/python scripts/pretrain_clip.py {' '.join(flags)} --zero-unseen-tokens \\",
        "    --corpus corpora/synth-train --heldout corpora/synth-heldout --out runs/synth-clip",
        ".venv/bin/python scripts/probe_done.py --encoder runs/synth-clip --corpus corpora/synth-heldout "
        f"--cnn {probe['facts']['epochs']} --out runs/synth-clip-probe.json",
        ".venv/bin/python scripts/ship_encoder.py --encoder runs/synth-clip --corpus corpora/synth-train \\",
        "    --heldout corpora/synth-heldout --probe runs/synth-clip-probe.json --out encoders/vita-synth-clip",
        "```", "",
        f"Deterministic on the CPU for a seed and a thread count; the run resumes from `runs/synth-clip.resume.pt` "
        f"after a crash. Training took {report['elapsed_s']['train'] / 60:.0f} min on "
        f"{report.get('machine') or machine()} (open_clip {report['versions']['open_clip']}, torch "
        f"{report['versions']['torch']}). "
        + (f"After training, the embeddings of the {zero['zeroed']} tokens no training text has were set to zero "
           f"(`--zero-unseen-tokens`; {zero['kept']} kept). " if zero else "")
        + "Packed by `ship_encoder.py`, whose exact arguments are in `check.json`.", "",
        f"## Held-out figures ({held['pairs']} frames of corpus seed {held['config']['seed']})", "",
        "| figure | world version 2's encoder | target | this encoder | met |", "|---|---:|---:|---:|---|",
    ]
    for name, before, target, value, met in figures(report, probe):
        shown = "—" if value is None else f"{value:.3f}"
        lines.append(f"| {name} | {before:.3f} | ≥ {target:.2f} | {shown} | {'yes' if met else '**no**'} |")
    lines += ["", "The probes (`probe.json`, scripts/probe_done.py): a logistic regression on a seeded half of the "
              "held-out frames, scored on the other half, per caption fact; beside it the same probe on the pixels "
              "(pooled 4 × 4) and a small CNN on the full pixels, for what the frames carry at all:", "",
              "| fact | frames with it | embeddings (linear) | pixels (linear) | pixels (CNN) |",
              "|---|---:|---:|---:|---:|"]
    for f in probe["facts"]["per_fact"]:
        lines.append(f"| {f['fact']} | {f['frames_with']} of {f['frames']} | {f['features_linear_auc']:.3f} | "
                     f"{f['pixels_linear_auc']:.3f} | {f['pixels_cnn_auc']:.3f} |")
    lines += ["", f"`check/` holds {len(frames)} held-out frames; `check.json` their Python embeddings and the "
              "done-frame check over them (" + ", ".join(f"{k} {v['accuracy']:.2f} over {v['pairs']} pairs"
                                                        for k, v in check.items())
              + "), which the test suite reproduces in Rust. `pretrain.json` is the whole training report.", ""]
    return "\n".join(lines)


def main(argv):
    a = parse_args(argv)
    import open_clip
    import torch
    from PIL import Image

    enc, report, texts = opening(torch, a)
    corpus = a.corpus_data["meta"]
    rng = random.Random(a.seed)
    frames = pick(a.heldout_data["records"], lambda r, t: t["text"], a.instructions, a.per_instruction, rng,
                  "heldout")
    tmp = staging(a.out)
    try:
        for name in EXPORT_FILES:
            shutil.copyfile(os.path.join(a.encoder, name), os.path.join(tmp, name))
        write_json(os.path.join(tmp, "probe.json"), a.probe_data)
        write_json(os.path.join(tmp, "corpus.json"), corpus)
        with open(os.path.join(tmp, "texts.txt"), "w") as f:
            f.write("".join(t + "\n" for t in texts))
        copy_check_frames(tmp, frames, {"heldout": a.heldout})
        image_emb, text_emb, instructions = python_embeddings(torch, open_clip, Image, tmp, enc, frames)
        check = done_frame_check(frames, image_emb, text_emb, instructions)
        figs = {"heldout": report["retrieval"]["trained"]["done_frame_vs_not_done_frame"],
                "heldout_untrained": report["retrieval"]["untrained"]["done_frame_vs_not_done_frame"],
                "targets": [{"figure": n, "world_v2": b, "target": t, "value": v, "met": m}
                            for n, b, t, v, m in figures(report, a.probe_data)]}
        write_json(os.path.join(tmp, "check.json"), check_record(
            a.seed, "scripts/ship_encoder.py " + " ".join(argv), torch, open_clip, frames, instructions,
            image_emb, text_emb, check, figs))
        with open(os.path.join(tmp, "README.md"), "w") as f:
            f.write(readme(report, corpus, a.probe_data, check, frames))
        finish(tmp, a.out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    for corpus_name, c in check.items():
        print(f"ship_encoder: done-frame check on the {corpus_name} check frames: {c['accuracy']} over {c['pairs']} pairs",
              file=sys.stderr)
    print(f"ship_encoder: wrote {os.path.abspath(a.out)}", file=sys.stderr)


if __name__ == "__main__":
    main(sys.argv[1:])
