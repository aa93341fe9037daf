#!/usr/bin/env python3
"""Packs a Meta-World encoder made by scripts/pretrain_clip.py into the folder the project ships
(`encoders/metaworld/`), with what a test needs to check it on a fresh clone:

    .venv/bin/python scripts/metaworld/ship_encoder.py --encoder runs/mw-clip \\
        --corpus runs/mw-corpus/train --heldout runs/mw-corpus/heldout --mt10 runs/mw-corpus/mt10 \\
        --out encoders/metaworld

Writes (the folder replaced atomically):
  encoder.json, image.pt, text.pt, tokenizer.json, pretrain.json   the export, as made
  corpus.json    the training corpus's own record (its 40 tasks, `mt10: false`, its config)
  texts.txt      every text the encoder was trained on (captions and done instructions), one a line
  check/         a few frames of the held-out corpus and of MT10's (zero-shot), JPEGs as rendered
  check.json     per check frame: its corpus, task, instruction and whether the simulator says it
                 is done; the image and instruction embeddings that Python gives (the TorchScript
                 towers on PIL + open_clip's eval transform, L2-normalized), and the done-frame
                 check over those frames (a done frame scores its instruction above a not-done one)
  README.md      what it is, the commands that made it, its figures
  SHA256SUMS     sha256 of every other file, as `sha256sum -c` reads it

The frames picked are fixed by --seed; the check's figure is small (a few pairs per task) and
is there to be reproduced by the Rust side, not to be read as the encoder's figure: that is in
pretrain.json (`retrieval`, `checks`) over every held-out and MT10 frame.
"""
import argparse
import os
import random
import shutil
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import world  # noqa: E402  (puts scripts/ on the path)
from pretrain_clip import read_corpus  # noqa: E402
from provenance import machine  # noqa: E402
from ship_encoder import (EXPORT_FILES, check_record, copy_check_frames, done_frame_check, finish,  # noqa: E402
                          opening, pick, python_embeddings, staging)


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--encoder", required=True, help="the folder scripts/pretrain_clip.py wrote")
    p.add_argument("--corpus", required=True, help="the corpus it was trained on (its --corpus)")
    p.add_argument("--heldout", required=True, help="the held-out corpus (its --heldout)")
    p.add_argument("--mt10", required=True, help="the MT10 check corpus (corpus.py --mt10)")
    p.add_argument("--out", required=True, help="the folder to write (replaced)")
    p.add_argument("--tasks", type=int, default=5, help="tasks of each corpus in the check (default 5)")
    p.add_argument("--per-task", type=int, default=2, help="done and not-done frames per task (default 2 each)")
    p.add_argument("--seed", type=int, default=0, help="seed of the frames picked (default 0)")
    a = p.parse_args(argv)
    for name in ("encoder.json", "pretrain.json"):
        if not os.path.isfile(os.path.join(a.encoder, name)):
            p.error(f"--encoder {a.encoder}: no {name} (a folder scripts/pretrain_clip.py wrote)")
    # pretrain_clip's own reader: the same checks, the same records it trained on
    a.corpus_data, a.heldout_data, a.mt10_data = (read_corpus(p, flag, folder) for flag, folder in
                                                  (("--corpus", a.corpus), ("--heldout", a.heldout), ("--mt10", a.mt10)))
    return a


def readme(report, corpus, check, frames):
    """The folder's README: what the encoder is, how it was made, what it scores."""
    r, c = report["retrieval"], report["corpus"]["config"]
    done = lambda x: f"{x['accuracy']:.3f} over {x['pairs']} pairs of {x['instructions']} instructions"  # noqa: E731
    top1 = lambda x: (f"image→text top-1 {x['image_to_text']['top1']:.3f} (chance {x['image_to_text']['chance_top1']:.3f}), "  # noqa: E731
                      f"text→image top-1 {x['text_to_image']['top1']:.3f}")
    held = report["heldout"]["config"]
    checks = list(report.get("checks", {}).values())
    mt = checks[0] if checks else None
    zero = report.get("unseen_tokens_zeroed") or {}
    flags = ["--preset", report["preset"], "--seed", str(report["seed"]), "--steps", str(report["steps"]),
             "--batch", str(report["batch"]), "--lr", f"{report['lr']:g}", "--hard-negatives",
             f"{report['hard_negatives']:g}", "--threads", str(report["threads"])]
    lines = [
        "# The Meta-World encoder (in-house CLIP, not OpenAI's weights)", "",
        f"An open_clip CLIP ({report['model']}: ViT image tower at {report['model_config']['vision_cfg']['image_size']} px, "
        f"embedding {report['model_config']['embed_dim']}) trained contrastively here, from seed {report['seed']}, on "
        f"{report['corpus']['pairs']} frames of the **{len(corpus['tasks'])} Meta-World tasks outside MT10** "
        f"({c['episodes']} episodes per task of expert, noisy, random, stop-halfway, turn-away and "
        f"noise-with-pauses behaviour, every {c['every']}th frame, {c['image']} px corner camera) with captions of "
        "the simulator's state — the gripper, the object and its goal, the task's own fact done or not — never the "
        "time or a progress label. No MT10 task, layout seed or instruction is in its corpus (`corpus.json`, "
        "`texts.txt`; checked by the test suite). It knows Meta-World's corner view only: use it there.", "",
        "```sh",
        f".venv/bin/python scripts/metaworld/corpus.py --out corpora/mw-train --episodes {c['episodes']} --seed {c['seed']}",
        f".venv/bin/python scripts/metaworld/corpus.py --out corpora/mw-heldout --episodes {held['episodes']} "
        f"--seed {held['seed']}",
        ".venv/bin/python scripts/metaworld/corpus.py --out corpora/mw-mt10 --mt10 --episodes 2 --seed 2",
        f".venv/bin/python scripts/pretrain_clip.py {' '.join(flags)} --zero-unseen-tokens \\",
        "    --corpus corpora/mw-train --heldout corpora/mw-heldout --check corpora/mw-mt10 --out runs/mw-clip",
        f".venv/bin/python scripts/metaworld/ship_encoder.py --encoder runs/mw-clip --corpus corpora/mw-train \\",
        "    --heldout corpora/mw-heldout --mt10 corpora/mw-mt10 --out encoders/metaworld",
        "```", "",
        f"Deterministic on the CPU for a seed and a thread count; the run resumes from `runs/mw-clip.resume.pt` after "
        f"a crash. Training took {report['elapsed_s']['train'] / 60:.0f} min on {report.get('machine') or machine()} "
        f"(open_clip {report['versions']['open_clip']}, torch {report['versions']['torch']}). "
        + (f"After training, the embeddings of the {zero['zeroed']} tokens no training text has were set to zero "
           f"(`--zero-unseen-tokens`; {zero['kept']} kept): they were never trained, a word outside the corpus adds "
           "nothing, and the text tower compresses to a few MB in git. " if zero else "")
        + "Packed by `ship_encoder.py`, whose exact arguments are in `check.json`.", "",
        "## Figures", "",
        "The done-frame check: for one instruction, is a frame where the simulator says it is done closer to it "
        "than a frame where it is not (chance 0.5)?", "",
        "| | untrained (the same seed's init) | trained |", "|---|---|---|",
        f"| held-out frames of the 40 tasks (seed {held['seed']}): done-frame check | {done(r['untrained']['done_frame_vs_not_done_frame'])} | "
        f"{done(r['trained']['done_frame_vs_not_done_frame'])} |",
        f"| held-out: retrieval among {r['trained']['images']} frames | {top1(r['untrained'])} | {top1(r['trained'])} |",
    ]
    if mt:
        lines += [f"| MT10 frames, zero-shot: done-frame check | {done(mt['untrained']['done_frame_vs_not_done_frame'])} | "
                  f"{done(mt['trained']['done_frame_vs_not_done_frame'])} |",
                  f"| MT10 frames, zero-shot: retrieval | {top1(mt['untrained'])} | {top1(mt['trained'])} |"]
    lines += ["", f"`check/` holds {len(frames)} of those frames; `check.json` their Python embeddings and the done-frame "
              "check over them (" + ", ".join(f"{k} {v['accuracy']:.2f} over {v['pairs']} pairs" for k, v in check.items())
              + "), which the test suite reproduces in Rust. `pretrain.json` is the whole training report.", ""]
    return "\n".join(lines)


def main(argv):
    a = parse_args(argv)
    import open_clip
    import torch
    from PIL import Image

    enc, report, texts = opening(torch, a)
    corpus = a.corpus_data["meta"]
    if corpus.get("kind") != "vita-metaworld-corpus" or corpus.get("mt10") is not False:
        sys.exit(f"ship_encoder: --corpus {a.corpus} is not a Meta-World corpus of the 40 tasks outside MT10")
    if set(corpus["tasks"]) & set(world.MT10):
        sys.exit(f"ship_encoder: --corpus {a.corpus} lists MT10 tasks")
    rng = random.Random(a.seed)
    by_task = lambda r, t: r["metaworld_task"]  # noqa: E731
    frames = (pick(a.heldout_data["records"], by_task, a.tasks, a.per_task, rng, "heldout")
              + pick(a.mt10_data["records"], by_task, a.tasks, a.per_task, rng, "mt10"))
    tmp = staging(a.out)
    try:
        for name in EXPORT_FILES:
            shutil.copyfile(os.path.join(a.encoder, name), os.path.join(tmp, name))
        world.write_json(os.path.join(tmp, "corpus.json"), corpus)
        with open(os.path.join(tmp, "texts.txt"), "w") as f:
            f.write("".join(t + "\n" for t in texts))
        copy_check_frames(tmp, frames, {"heldout": a.heldout, "mt10": a.mt10})
        image_emb, text_emb, instructions = python_embeddings(torch, open_clip, Image, tmp, enc, frames)
        check = done_frame_check(frames, image_emb, text_emb, instructions)
        figures = {"heldout": report["retrieval"]["trained"]["done_frame_vs_not_done_frame"],
                   "heldout_untrained": report["retrieval"]["untrained"]["done_frame_vs_not_done_frame"],
                   "checks": {os.path.basename(k.rstrip("/")): {
                       w: v[w]["done_frame_vs_not_done_frame"] for w in ("untrained", "trained")}
                       for k, v in report.get("checks", {}).items()}}
        world.write_json(os.path.join(tmp, "check.json"), check_record(
            a.seed, "scripts/metaworld/ship_encoder.py " + " ".join(argv), torch, open_clip, frames, instructions,
            image_emb, text_emb, check, figures))
        with open(os.path.join(tmp, "README.md"), "w") as f:
            f.write(readme(report, corpus, check, frames))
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
