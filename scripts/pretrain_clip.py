#!/usr/bin/env python3
"""Pretrains a small CLIP on a caption corpus (`vita synth --corpus`, or `scripts/metaworld/corpus.py`) and exports it as a VITA encoder.

    # a corpus to train on and a held-out one of another seed, then about 4 minutes on 2 CPU cores:
    vita synth --corpus 20000 --seed 7 --out corpora/train
    vita synth --corpus 2000 --seed 8 --out corpora/heldout
    .venv/bin/python scripts/pretrain_clip.py --corpus corpora/train --heldout corpora/heldout --out encoders/synth-small
    # a few seconds, for tests:
    .venv/bin/python scripts/pretrain_clip.py --preset tiny --steps 3 --batch 8 --corpus ... --heldout ... --out ...

Needs `scripts/bootstrap.sh --export` (open_clip). The model is open_clip's own CLIP (a config
registered with open_clip.add_model_config, created from --seed), trained with open_clip's
ClipLoss, AdamW (weight decay as open_clip's training applies it) and a cosine schedule after a
short warm-up; deterministic on CPU for a seed and a thread count. Images go through the
model's own eval transform (what the Rust side does), decoded once before training. Each time
an image is drawn, its text is one of its captions or done task instructions, uniformly among
those no other pair of the batch has yet (ClipLoss takes every other text of a batch for a
negative, so a second copy of "the gripper is open" would be a false one); --duplicate-texts
draws uniformly among all of them instead. Every --checkpoint-every steps the whole training
state goes to OUT.resume.pt beside --out: the same command, rerun after a crash or a
--pause-after N, goes on from there and ends with the weights an uninterrupted run gives.

Writes, through scripts/export_openclip.py's `export`:
  ENCODER_DIR/    image.pt, text.pt, tokenizer.json, encoder.json as export_openclip.py writes
                  them; encoder.json's `weights` is {"kind": "pretrained-in-house", ...}
  pretrain.json   the report (in ENCODER_DIR unless --report FILE): config, versions, the loss
                  per logged step, and held-out retrieval of the untrained init and the trained
                  model (image->text, text->image, done vs not-done instructions, with chance)
"""
import argparse
import json
import math
import os
import platform
import random
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import export_openclip  # noqa: E402
from provenance import machine, project_version  # noqa: E402

PRESETS = {
    "small": {  # trains to retrieval far above chance in a few minutes on 2 CPU cores
        "config": {"embed_dim": 128, "quick_gelu": True,
                   "vision_cfg": {"image_size": 96, "patch_size": 16, "width": 128, "layers": 2,
                                  "head_width": 32},
                   "text_cfg": {"context_length": 77, "vocab_size": 49408, "width": 128,
                                "heads": 4, "layers": 2}},
        "steps": 400, "batch": 64, "lr": 1e-3,
    },
    "metaworld": {  # Meta-World's 224-pixel corner frames: more patches and layers than small
        "config": {"embed_dim": 128, "quick_gelu": True,
                   "vision_cfg": {"image_size": 112, "patch_size": 16, "width": 192, "layers": 4,
                                  "head_width": 48},
                   "text_cfg": {"context_length": 77, "vocab_size": 49408, "width": 128,
                                "heads": 4, "layers": 2}},
        "steps": 2000, "batch": 128, "lr": 1e-3,
    },
    "synth": {  # the synthetic world v3's 128-pixel square frames: no resize, 8 x 8 patches of 16
        "config": {"embed_dim": 128, "quick_gelu": True,
                   "vision_cfg": {"image_size": 128, "patch_size": 16, "width": 192, "layers": 4,
                                  "head_width": 48},
                   "text_cfg": {"context_length": 77, "vocab_size": 49408, "width": 128,
                                "heads": 4, "layers": 2}},
        "steps": 4000, "batch": 128, "lr": 1e-3,
    },
    "synth-128": {  # the same at width 128: about half the compute a step
        "config": {"embed_dim": 128, "quick_gelu": True,
                   "vision_cfg": {"image_size": 128, "patch_size": 16, "width": 128, "layers": 4,
                                  "head_width": 32},
                   "text_cfg": {"context_length": 77, "vocab_size": 49408, "width": 128,
                                "heads": 4, "layers": 2}},
        "steps": 3000, "batch": 128, "lr": 1e-3,
    },
    "synth-rn": {  # a small ResNet image tower (open_clip's ModifiedResNet) for the synthetic world
        "config": {"embed_dim": 128, "quick_gelu": True,
                   "vision_cfg": {"image_size": 128, "layers": [1, 1, 1, 1], "width": 32, "head_width": 32},
                   "text_cfg": {"context_length": 77, "vocab_size": 49408, "width": 128,
                                "heads": 4, "layers": 2}},
        "steps": 3000, "batch": 128, "lr": 1e-3,
    },
    "tiny": {  # a few steps in seconds (tests)
        "config": {"embed_dim": 32, "quick_gelu": True,
                   "vision_cfg": {"image_size": 32, "patch_size": 16, "width": 32, "layers": 1,
                                  "head_width": 32},
                   "text_cfg": {"context_length": 77, "vocab_size": 49408, "width": 32,
                                "heads": 2, "layers": 1}},
        "steps": 5, "batch": 16, "lr": 1e-3,
    },
}
WEIGHT_DECAY = 0.1


def log(msg):
    print(f"pretrain_clip: {msg}", file=sys.stderr, flush=True)


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--corpus", required=True,
                   help="corpus folder to train on (vita synth --corpus, or scripts/metaworld/corpus.py)")
    p.add_argument("--heldout", required=True, help="corpus folder of another seed, for retrieval")
    p.add_argument("--out", required=True, help="encoder folder to write (replaced atomically)")
    p.add_argument("--seed", type=int, default=0, help="seed of the init, the order and the texts (default 0)")
    p.add_argument("--preset", choices=sorted(PRESETS), default="small", help="model size (default small)")
    p.add_argument("--steps", type=int, help="optimizer steps (default: the preset's, small 400)")
    p.add_argument("--batch", type=int, help="image-text pairs per step (default: the preset's, small 64)")
    p.add_argument("--lr", type=float, help="peak learning rate (default: the preset's, small 1e-3)")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--duplicate-texts", action="store_true",
                   help="draw texts uniformly even when another pair of the batch has the same one")
    p.add_argument("--hard-negatives", type=float, default=0.0, metavar="F",
                   help="share of each batch given to done / not-done pairs: a frame with one of its done "
                        "instructions beside a frame where that instruction is not done, with a caption "
                        "(default 0: batches drawn uniformly)")
    p.add_argument("--negative-texts", type=float, default=0.0, metavar="F",
                   help="for a share F of each batch's frames, one instruction the frame shows NOT done joins "
                        "the batch as a text without a frame (a hard negative caption, as NegCLIP): the frame "
                        "must score its own text above it (default 0: open_clip's ClipLoss as is)")
    p.add_argument("--multi-positive", action="store_true",
                   help="every text of the batch that is one of a frame's own texts (captions, done "
                        "instructions) is a positive of that frame, not a negative: the loss's targets are "
                        "spread over them (UniCL, Yang et al. 2022). Without it a caption true of many frames, "
                        "\"the drawer is open\", is a false negative of every other such frame of the batch, "
                        "and one-fact captions collapse to one point")
    p.add_argument("--device", default="cpu", help="device to train on (default cpu; export traces on cpu)")
    p.add_argument("--report", help="report file (default: pretrain.json inside --out)")
    p.add_argument("--check", action="append", default=[], metavar="DIR",
                   help="also a corpus to report retrieval and the done-frame check on, before and after "
                        "(e.g. Meta-World's MT10 frames, zero-shot; repeatable)")
    p.add_argument("--checkpoint-every", type=int, default=50, metavar="N",
                   help="save the training state every N steps to OUT.resume.pt, beside --out; a rerun of "
                        "the same command resumes from it (default 50; 0: never)")
    p.add_argument("--pause-after", type=int, metavar="N",
                   help="stop after N steps of this run, keeping the resume file (to split a long run; "
                        "rerun the same command to go on)")
    p.add_argument("--fresh", action="store_true",
                   help="ignore (and replace) a resume file left by an earlier run")
    p.add_argument("--zero-unseen-tokens", action="store_true",
                   help="after training, set to zero the token embeddings of tokens no training text has "
                        "(they got no gradient: the random init): the text tower then compresses to a few MB "
                        "in git, and a word outside the corpus adds nothing instead of noise")
    p.add_argument("--precision", default="fp32",
                   help="image towers to export, comma-separated from fp32,bf16,int8 (default fp32; "
                        "as scripts/export_openclip.py --precision)")
    a = p.parse_args(argv)
    a.precision = export_openclip.precision_list(p, a.precision, "cpu")  # export traces on the CPU
    preset = PRESETS[a.preset]
    a.steps = preset["steps"] if a.steps is None else a.steps
    a.batch = preset["batch"] if a.batch is None else a.batch
    a.lr = preset["lr"] if a.lr is None else a.lr
    if a.steps < 1:
        p.error(f"--steps {a.steps}: must be at least 1")
    if a.batch < 2:
        p.error(f"--batch {a.batch}: a contrastive batch needs at least 2 pairs")
    if not (a.lr > 0 and math.isfinite(a.lr)):
        p.error(f"--lr {a.lr}: must be a positive number")
    if not (0.0 <= a.negative_texts <= 1.0):
        p.error(f"--negative-texts {a.negative_texts}: must be a share between 0 and 1")
    if not (0.0 <= a.hard_negatives <= 1.0):
        p.error(f"--hard-negatives {a.hard_negatives}: must be a share between 0 and 1")
    if a.threads < 0:
        p.error(f"--threads {a.threads}: must be 0 (torch's choice) or more")
    if a.checkpoint_every < 0:
        p.error(f"--checkpoint-every {a.checkpoint_every}: must be 0 (never) or more")
    if a.pause_after is not None and a.pause_after < 1:
        p.error(f"--pause-after {a.pause_after}: must be at least 1")
    a.resume = os.path.realpath(a.out).rstrip(os.sep) + ".resume.pt"
    a.corpus_data = read_corpus(p, "--corpus", a.corpus)
    a.heldout_data = read_corpus(p, "--heldout", a.heldout)
    a.check_data = [read_corpus(p, "--check", c) for c in a.check]
    if a.batch > len(a.corpus_data["records"]):
        p.error(f"--batch {a.batch}: more than the {len(a.corpus_data['records'])} pairs of --corpus")
    if len(a.heldout_data["records"]) < 2:
        p.error(f"--heldout {a.heldout}: retrieval needs at least 2 images")
    seeds = [d["meta"]["config"]["seed"] for d in (a.corpus_data, a.heldout_data)]
    if os.path.realpath(a.corpus) == os.path.realpath(a.heldout) or seeds[0] == seeds[1]:
        p.error(f"--heldout {a.heldout}: must be a corpus of another seed than --corpus (seed {seeds[0]})")
    out = os.path.realpath(a.out)
    for flag, folder in (("--corpus", a.corpus), ("--heldout", a.heldout)):
        if os.path.commonpath([out, os.path.realpath(folder)]) == out:
            p.error(f"--out {a.out}: would replace {flag} {folder} (the folder is written anew)")
    if a.report and os.path.isdir(a.report):
        p.error(f"--report {a.report}: is a folder; give a file name")
    return a


def read_corpus(p, flag, folder):
    """corpus.json and the records of captions.jsonl; `p.error` naming `flag` if unusable."""
    meta_path = os.path.join(folder, "corpus.json")
    if not os.path.isfile(meta_path):
        p.error(f"{flag} {folder}: no corpus.json (make a corpus with `vita synth --corpus`)")
    try:
        with open(meta_path) as f:
            meta = json.load(f)
    except (OSError, ValueError) as e:
        p.error(f"{flag} {folder}: corpus.json is not readable JSON ({e})")
    if not isinstance(meta, dict) or meta.get("kind") not in ("vita-synth-corpus", "vita-metaworld-corpus"):
        p.error(f"{flag} {folder}: corpus.json is not a vita-synth-corpus or vita-metaworld-corpus record")
    seed = meta["config"].get("seed") if isinstance(meta.get("config"), dict) else None
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        p.error(f"{flag} {folder}: corpus.json has no config.seed (a non-negative integer)")
    records = []
    try:
        with open(os.path.join(folder, "captions.jsonl")) as f:
            for n, line in enumerate(f, 1):
                if not line.strip():
                    continue
                r = json.loads(line)
                if not (isinstance(r.get("image"), str) and r.get("captions")
                        and all(isinstance(c, str) for c in r["captions"])):
                    p.error(f"{flag} {folder}: captions.jsonl line {n} lacks an image or captions")
                r["tasks"] = [t for t in r.get("tasks", []) if isinstance(t.get("text"), str)]
                records.append(r)
    except FileNotFoundError:
        p.error(f"{flag} {folder}: no captions.jsonl")
    except ValueError as e:
        p.error(f"{flag} {folder}: captions.jsonl is not JSON lines ({e})")
    if not records:
        p.error(f"{flag} {folder}: captions.jsonl lists no images")
    return {"folder": folder, "meta": meta, "records": records}


def load_images(torch, corpus, transform, label):
    """Every image of a corpus through the eval transform, once: float16 [N, 3, S, S].

    The corpus's frames are rendered with their short side at the model's size, where the
    transform's resize changes nothing: they are then decoded a chunk at a time (by
    torchvision's JPEG decoder in one call, 2-3x faster than PIL one image at a time) and
    cropped and normalized with the transform's own operations. Images spread over the corpus
    are checked to be bit for bit what PIL and the transform give; else PIL decodes, and
    where even that differs every image goes through the transform."""
    import numpy as np
    from PIL import Image
    records = corpus["records"]
    out, every = None, max(1, len(records) // 10)

    def path(i):
        return os.path.join(corpus["folder"], records[i]["image"])

    def decode(i):
        try:
            with Image.open(path(i)) as im:
                return im.convert("RGB")
        except OSError as e:
            sys.exit(f"pretrain_clip: {label} image {path(i)}: {e}")

    def pil_pixels(idx):
        ims = [np.asarray(decode(i), dtype=np.uint8) for i in idx]
        if any(im.shape != ims[0].shape for im in ims):
            return None
        return torch.from_numpy(np.stack(ims))

    def jpeg_pixels(idx):
        from torchvision.io import ImageReadMode, decode_jpeg
        data = []
        for i in idx:
            try:
                with open(path(i), "rb") as f:
                    data.append(torch.frombuffer(bytearray(f.read()), dtype=torch.uint8))
            except OSError as e:
                sys.exit(f"pretrain_clip: {label} image {path(i)}: {e}")
        try:
            ims = decode_jpeg(data, mode=ImageReadMode.RGB)
        except RuntimeError:  # not a JPEG, or a corrupt one: PIL says which below
            return None
        if any(im.shape != ims[0].shape for im in ims):
            return None
        return torch.stack(ims).permute(0, 2, 3, 1)

    fast = chunked_transform(torch, transform)
    readers = [jpeg_pixels, pil_pixels] if fast is not None else []
    probe = sorted({int(k) for k in np.linspace(0, len(records) - 1, min(32, len(records)))})
    want = torch.stack([transform(decode(i)) for i in probe]) if readers else None
    for reader in readers:
        got = reader(probe)
        got = fast(got) if got is not None else None
        if got is not None and got.shape == want.shape and torch.equal(got, want):
            break
    else:
        reader = None
    done, chunk = 0, 500
    while done < len(records):
        idx = range(done, min(done + chunk, len(records)))
        x = reader(idx) if reader is not None else None
        x = fast(x) if x is not None else None
        if x is None:
            x = torch.stack([transform(decode(i)) for i in idx])
        if out is None:
            out = torch.empty((len(records),) + tuple(x.shape[1:]), dtype=torch.float16)
        out[done:done + len(idx)] = x
        before, done = done, done + len(idx)
        if done // every > before // every or done == len(records):
            log(f"{label}: preprocessed {done}/{len(records)} images")
    return out


def chunked_transform(torch, transform):
    """For open_clip's eval transform (resize, center crop, to tensor, normalize): a function
    of uint8 pixels [N, H, W, 3] giving [N, 3, S, S] float32 as the transform does on those
    images, or None for images it cannot do (a resize that would change them); None for
    another transform."""
    import torchvision.transforms as T
    steps = getattr(transform, "transforms", None)
    if not steps:
        return None
    kinds = [type(t).__name__ for t in steps]
    if kinds != ["Resize", "CenterCrop", "MaybeConvertMode", "MaybeToTensor", "Normalize"]:
        return None
    resize, crop, norm = steps[0], steps[1], steps[4]
    if not isinstance(resize.size, int) or not isinstance(norm, T.Normalize):
        return None
    size, (th, tw) = resize.size, (crop.size if len(crop.size) == 2 else (crop.size[0],) * 2)
    mean = torch.as_tensor(norm.mean, dtype=torch.float32).view(1, 3, 1, 1)
    std = torch.as_tensor(norm.std, dtype=torch.float32).view(1, 3, 1, 1)

    def apply(x):
        h, w = x.shape[1], x.shape[2]
        if min(w, h) != size or h < th or w < tw:
            return None
        top, left = int(round((h - th) / 2.0)), int(round((w - tw) / 2.0))
        x = x[:, top:top + th, left:left + tw, :].permute(0, 3, 1, 2).contiguous()
        return x.to(torch.float32).div(255).sub_(mean).div_(std)

    return apply


def encode_text_trimmed(torch, model, tokens):
    """model.encode_text on tokens cut after their last end-of-text token: the same numbers
    (the text tower is causal and pools at end-of-text). The batch runs in up to three groups
    of similar length, each cut at its own longest text: a batch mixes short captions with
    their long joined form, and running every text at the longest one's length did about
    twice the work of the groups (the text tower is most of a training step)."""
    ends = tokens.argmax(dim=-1)
    groups = length_groups(sorted(int(e) + 1 for e in ends))
    if len(groups) == 1:
        return encode_text_cut(torch, model, tokens, groups[0][1])
    order = torch.argsort(ends, stable=True)
    out, start = None, 0
    for size, n in groups:
        rows = order[start:start + size]
        x = encode_text_cut(torch, model, tokens[rows], n)
        if out is None:
            out = x.new_empty((tokens.shape[0], x.shape[1]))
        out = out.index_copy(0, rows, x)
        start += size
    return out


def length_groups(lengths, overhead=64):
    """Sorted lengths split into at most three runs, as [(size, longest)], minimizing the
    padded token rows (size x longest per run) plus `overhead` rows per extra run."""
    n = len(lengths)
    best = (n * lengths[-1], [(n, lengths[-1])])
    for i in range(1, n):
        two = i * lengths[i - 1] + (n - i) * lengths[-1] + overhead
        if two < best[0]:
            best = (two, [(i, lengths[i - 1]), (n - i, lengths[-1])])
        for j in range(i + 1, n):
            three = i * lengths[i - 1] + (j - i) * lengths[j - 1] + (n - j) * lengths[-1] + 2 * overhead
            if three < best[0]:
                best = (three, [(i, lengths[i - 1]), (j - i, lengths[j - 1]), (n - j, lengths[-1])])
    return best[1]


def encode_text_cut(torch, model, tokens, n):
    """The text tower on the first n positions of tokens (every end-of-text within them)."""
    x = model.token_embedding(tokens[:, :n]) + model.positional_embedding[:n]
    x = model.ln_final(model.transformer(x, attn_mask=model.attn_mask[:n, :n]))
    x = x[torch.arange(x.shape[0], device=x.device), tokens[:, :n].argmax(dim=-1)]
    return x @ model.text_projection


def tokenize_once(tokenizer):
    """tokenizer(texts), computed once for each list of texts (retrieval asks twice)."""
    cache = {}

    def tokenize(texts):
        key = tuple(texts)
        if key not in cache:
            cache[key] = tokenizer(list(texts))
        return cache[key]

    return tokenize


def retrieval(torch, model, images, records, tokenize, device):
    """Held-out retrieval with full descriptions (each record's last caption) and the
    done-vs-not-done check of task instructions; numbers with their chance levels."""
    F = torch.nn.functional
    model.eval()
    with torch.no_grad():
        img = torch.cat([F.normalize(model.encode_image(images[i:i + 256].float().to(device)), dim=-1)
                         for i in range(0, len(images), 256)])
        texts = sorted({r["captions"][-1] for r in records} | {t["text"] for r in records for t in r["tasks"]})
        row = {t: i for i, t in enumerate(texts)}
        tokens = tokenize(texts)
        txt = torch.cat([F.normalize(encode_text_trimmed(torch, model, tokens[i:i + 256].to(device)), dim=-1)
                         for i in range(0, len(texts), 256)])
    sims = (img @ txt.T).double().cpu()
    own = [row[r["captions"][-1]] for r in records]
    cand = sorted(set(own))  # the distinct full descriptions
    n, u = len(records), len(cand)
    col = {c: j for j, c in enumerate(cand)}
    own_sim = sims[torch.arange(n), torch.tensor(own)][:, None]
    # candidates above the own text; a tie counts against it
    rank = (sims[:, cand] > own_sim).sum(1) + (sims[:, cand] == own_sim).sum(1) - 1
    carries = torch.zeros(u, n, dtype=torch.bool)  # text j is image i's description
    carries[torch.tensor([col[c] for c in own]), torch.arange(n)] = True
    m = carries.sum(1).tolist()
    res = {"images": n, "texts": u, "image_to_text": {}, "text_to_image": {}}
    for k in (1, 5):
        ki, kt = min(k, u), min(k, n)
        top = sims[:, cand].T.topk(kt, dim=1).indices  # [u, kt] images
        res["image_to_text"].update({f"top{k}": (rank < ki).double().mean().item(), f"chance_top{k}": ki / u})
        res["text_to_image"].update({  # chance: exact, for a random ranking of the images
            f"top{k}": carries.gather(1, top).any(1).double().mean().item(),
            f"chance_top{k}": sum(1 - math.comb(n - mj, kt) / math.comb(n, kt) for mj in m) / u})
    wins = pairs = shown = 0
    for i, r in enumerate(records):
        done = [row[t["text"]] for t in r["tasks"] if t.get("done") is True]
        undone = [row[t["text"]] for t in r["tasks"] if t.get("done") is False]
        if done and undone:
            shown += 1
            for d in done:
                for u_ in undone:
                    pairs += 1
                    wins += bool(sims[i, d] > sims[i, u_])
    res["done_vs_not_done"] = {"accuracy": wins / pairs if pairs else None, "pairs": pairs,
                               "images": shown, "chance": 0.5}
    # The same question asked of one instruction at a time, so a preference for some wording
    # (which an untrained text tower has, and the done tasks' wordings are not balanced) cannot
    # score: is a frame that shows the task done closer to its instruction than a frame that
    # shows it not done? Over all such pairs of frames (an AUC per instruction, pooled).
    wins = pairs = texts_used = 0
    for j, (done, undone) in instruction_frames(records, row).items():
        if done and undone:
            d, u_ = sims[done, j], sims[undone, j]
            wins += (d[:, None] > u_[None, :]).sum().item()
            pairs += len(done) * len(undone)
            texts_used += 1
    res["done_frame_vs_not_done_frame"] = {"accuracy": wins / pairs if pairs else None,
                                           "pairs": pairs, "instructions": texts_used,
                                           "chance": 0.5}
    return res


def summary(res):
    a, b, c = res["image_to_text"], res["text_to_image"], res["done_vs_not_done"]
    acc = "n/a" if c["accuracy"] is None else f"{c['accuracy']:.3f}"
    e = res["done_frame_vs_not_done_frame"]
    acc_frames = "n/a" if e["accuracy"] is None else f"{e['accuracy']:.3f}"
    return (f"image->text top1 {a['top1']:.3f} top5 {a['top5']:.3f} (chance {a['chance_top1']:.3f}/"
            f"{a['chance_top5']:.3f}); text->image top1 {b['top1']:.3f} top5 {b['top5']:.3f} (chance "
            f"{b['chance_top1']:.3f}/{b['chance_top5']:.3f}); done>not-done {acc} over {c['pairs']} pairs; "
            f"done frame>not-done frame {acc_frames} over {e['pairs']} pairs of {e['instructions']} instructions")


def build(a, torch, open_clip):
    """The preset's open_clip CLIP from --seed, its tokenizer and its own eval transform."""
    name, config = f"vita-clip-{a.preset}", PRESETS[a.preset]["config"]
    with tempfile.TemporaryDirectory() as cfg_dir:
        with open(os.path.join(cfg_dir, f"{name}.json"), "w") as f:
            json.dump(config, f)
        open_clip.add_model_config(cfg_dir)
        torch.manual_seed(a.seed)
        model = open_clip.create_model(name, pretrained=None).to(a.device)
        tokenizer = open_clip.get_tokenizer(name)
    pp = dict(model.visual.preprocess_cfg)  # what export writes into encoder.json
    transform = open_clip.image_transform(model.visual.image_size, is_train=False, mean=pp["mean"],
                                          std=pp["std"], resize_mode=pp.get("resize_mode", "shortest"),
                                          interpolation=pp.get("interpolation", "bicubic"))
    return name, config, model, tokenizer, transform


def texts_of(record):
    """The texts a corpus record is trained with: its captions and its done instructions."""
    return list(record["captions"]) + [t["text"] for t in record["tasks"] if t.get("done") is True]


def instruction_frames(records, row):
    """Per instruction row (texts of `row` only): the records that show it done and those
    that show it not done."""
    frames = {}
    for i, r in enumerate(records):
        for t in r["tasks"]:
            if isinstance(t.get("done"), bool) and t["text"] in row:
                frames.setdefault(row[t["text"]], ([], []))[0 if t["done"] else 1].append(i)
    return frames


def hard_pairs(records, row):
    """instruction_frames of the texts trained on (`row`) that have both kinds of frames."""
    return {t: (d, u) for t, (d, u) in instruction_frames(records, row).items() if d and u}


def draw_batch(a, order, at, choices, captions, pairs, text_rng):
    """One batch: (image indices, text rows). With --hard-negatives F, F * batch of its pairs
    are done / not-done partners (see hard_pairs): the first frame with one of its done
    instructions, the second a frame where that instruction is not done, with a caption of
    its own. The rest, and the first frames, come from the epoch's order."""
    n_hard = int(a.hard_negatives * a.batch) // 2
    idx = [int(i) for i in order[at:at + a.batch - n_hard]]
    rows, used, members = [None] * len(idx), set(), set(idx)
    for k in range(n_hard):  # the anchors: their text is a done instruction with a partner
        options = [t for t in choices[idx[k]] if t in pairs and t not in used]
        if not options:
            continue
        t = text_rng.choice(options)
        partner = next((j for j in (text_rng.choice(pairs[t][1]) for _ in range(8)) if j not in members), None)
        if partner is None:
            continue
        rows[k] = t
        used.add(t)
        fresh = [c for c in captions[partner] if c not in used] or captions[partner]
        idx.append(partner)
        members.add(partner)
        rows.append(text_rng.choice(fresh))
        used.add(rows[-1])
    for k, i in enumerate(idx[:len(rows)]):
        if rows[k] is None:
            fresh = choices[i] if a.duplicate_texts else [t for t in choices[i] if t not in used] or choices[i]
            rows[k] = text_rng.choice(fresh)
            used.add(rows[k])
    # an anchor without a partner leaves the batch short: fill it from the order
    extra = at + a.batch - n_hard
    while len(idx) < a.batch and extra < len(order):
        i = int(order[extra])
        extra += 1
        if i in members:
            continue
        fresh = [t for t in choices[i] if t not in used] or choices[i]
        idx.append(i)
        members.add(i)
        rows.append(text_rng.choice(fresh))
        used.add(rows[-1])
    return idx, rows, a.batch - n_hard


def fingerprint(a):
    """What a resume file must agree on with this command for its state to go on this run."""
    corpus = a.corpus_data["meta"]
    return {"preset": a.preset, "model_config": PRESETS[a.preset]["config"], "seed": a.seed,
            "steps": a.steps, "batch": a.batch, "lr": a.lr, "hard_negatives": a.hard_negatives,
            "negative_texts": a.negative_texts, "duplicate_texts": a.duplicate_texts,
            **({"multi_positive": True} if a.multi_positive else {}), "corpus": os.path.realpath(a.corpus),
            "corpus_config": corpus["config"], "pairs": len(a.corpus_data["records"])}


def load_resume(a, torch):
    """The state saved by an earlier run of this command, or None (none, or --fresh)."""
    if a.fresh or not os.path.exists(a.resume):
        return None
    try:
        state = torch.load(a.resume, map_location=a.device, weights_only=False)
    except Exception as e:  # noqa: BLE001 - any unreadable file gets the same advice
        sys.exit(f"pretrain_clip: resume file {a.resume} is unreadable ({e}); delete it or pass --fresh")
    if not isinstance(state, dict) or state.get("kind") != "vita-pretrain-resume":
        sys.exit(f"pretrain_clip: {a.resume} is not a pretrain_clip resume file; delete it or pass --fresh")
    want = fingerprint(a)
    differ = sorted(k for k in want if state["fingerprint"].get(k) != want[k])
    if differ:
        sys.exit(f"pretrain_clip: resume file {a.resume} is of another run (it differs in "
                 f"{', '.join(differ)}); rerun with that run's flags, or pass --fresh to start over")
    return state


def save_resume(a, torch, state):
    """The training state, atomically: a temporary file beside the resume file, then renamed."""
    folder = os.path.dirname(a.resume) or "."
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".pretrain-resume-", suffix=".pt", dir=folder)
    os.close(fd)
    try:
        torch.save(state, tmp)
        os.replace(tmp, a.resume)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def not_done_texts(record):
    """The instructions a corpus record shows not done: the hard negative captions of
    --negative-texts."""
    return [t["text"] for t in record["tasks"] if t.get("done") is False]


def draw_negatives(a, idx, rows, negatives, text_rng):
    """--negative-texts: for the first share of the batch's frames, one of its not-done
    instructions that is no text of the batch (and not drawn yet), as a text row."""
    if a.negative_texts <= 0:
        return []
    taken, out = set(rows), []
    for i in idx[:int(a.negative_texts * len(idx))]:
        options = [t for t in negatives[i] if t not in taken]
        if options:
            out.append(text_rng.choice(options))
            taken.add(out[-1])
    return out


def contrastive_loss(F, torch, img, txt, neg, scale, positives=None):
    """ClipLoss with extra texts that match no frame: each frame's cross-entropy runs over every
    text of the batch and the negatives, each text's over the frames. With `positives` (a
    [frames, texts + negatives] bool mask, the diagonal set) the targets are spread evenly over
    each row's (and each text column's) positives instead of the diagonal alone (UniCL)."""
    per_image = scale * img @ torch.cat([txt, neg]).T
    per_text = scale * txt @ img.T
    if positives is None:
        labels = torch.arange(len(img), device=img.device)
        return (F.cross_entropy(per_image, labels) + F.cross_entropy(per_text, labels)) / 2
    p = positives.to(per_image.dtype)
    by_image = p / p.sum(1, keepdim=True)
    by_text = p[:, :len(txt)].T / p[:, :len(txt)].T.sum(1, keepdim=True)
    return (F.cross_entropy(per_image, by_image) + F.cross_entropy(per_text, by_text)) / 2


def batch_positives(torch, idx, columns, own):
    """--multi-positive: [frames, columns] True where column's text is one of the frame's own
    texts (`own[i]`, a set of text rows); column k of frame k always is."""
    mask = torch.tensor([[t in own[i] for t in columns] for i in idx], dtype=torch.bool)
    assert bool(mask[torch.arange(len(idx)), torch.arange(len(idx))].all()), "a frame's own text is not its own"
    return mask


def train(a, torch, open_clip, np, model, images, tokens, choices, captions, pairs, negatives):
    """The training loop; returns the logged steps, the warm-up length and whether it finished
    (False after --pause-after). Every --checkpoint-every steps the whole state (weights,
    optimizer, data order, both text and order generators, the log) goes to the resume file,
    so a rerun of the same command after a crash or a pause goes on from there and ends with
    the weights an uninterrupted run gives."""
    F = torch.nn.functional
    # open_clip's training: no weight decay on gains, biases, logit_scale and 1-d embeddings.
    exclude = lambda n, p: p.ndim < 2 or "bn" in n or "ln" in n or "bias" in n or "logit_scale" in n  # noqa: E731
    named = [(n, p) for n, p in model.named_parameters() if p.requires_grad]
    opt = torch.optim.AdamW([{"params": [p for n, p in named if exclude(n, p)], "weight_decay": 0.0},
                             {"params": [p for n, p in named if not exclude(n, p)], "weight_decay": WEIGHT_DECAY}],
                            lr=a.lr, betas=(0.9, 0.98), eps=1e-6,
                            # one kernel per step instead of a loop of ops: the dense update of the
                            # 49408-token embedding took 40 % of a step on 2 CPU cores
                            fused=True)
    warmup = max(1, round(0.05 * a.steps))
    loss_fn = open_clip.loss.ClipLoss()
    order_rng, text_rng = np.random.default_rng(a.seed), random.Random(a.seed)
    order, at = order_rng.permutation(len(choices)), 0
    # Texts of every length (the grouping runs): 16 spread over the sorted lengths.
    by_length = torch.argsort(tokens.argmax(dim=-1), stable=True)
    probe = tokens[by_length[torch.linspace(0, len(by_length) - 1, min(16, len(by_length))).long()]].to(a.device)
    with torch.no_grad():
        gap = (encode_text_trimmed(torch, model, probe) - model.encode_text(probe)).abs().max().item()
    assert gap < 1e-4, f"trimmed text tower differs from encode_text by {gap}"
    own = [set(c) for c in choices]  # --multi-positive: each frame's own texts
    if a.negative_texts > 0 or a.multi_positive:  # without either, the loss is open_clip's ClipLoss
        with torch.no_grad():
            x, y = F.normalize(torch.randn(8, 16), dim=-1), F.normalize(torch.randn(8, 16), dim=-1)
            theirs = loss_fn(x, y, torch.tensor(7.0))
            # with only the diagonal for positives, either form is ClipLoss
            for mask in (None, torch.eye(8, dtype=torch.bool)):
                ours = contrastive_loss(F, torch, x, y, y[:0], torch.tensor(7.0), mask)
                assert abs(ours.item() - theirs.item()) < 1e-5, f"contrastive_loss {ours.item()} != ClipLoss {theirs.item()}"
    losses, window, every, first, spent = [], [], max(1, a.steps // 10), 0, 0.0
    state = load_resume(a, torch)
    if state is not None:
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        order, at, first = np.asarray(state["order"]), state["at"], state["step"]
        order_rng.bit_generator.state = state["order_rng"]
        text_rng.setstate(state["text_rng"])
        torch.set_rng_state(state["torch_rng"])
        losses, window, spent = state["losses"], state["window"], state["elapsed_s"]
        log(f"resuming from {a.resume} at step {first}/{a.steps}")
    model.train()
    t0, last = time.time() - spent, first + (a.pause_after or a.steps)
    for step in range(first, min(a.steps, last)):
        if at + a.batch > len(order):  # a new epoch; the remainder of the last one is dropped
            order, at = order_rng.permutation(len(choices)), 0
        idx, rows, taken = draw_batch(a, order, at, choices, captions, pairs, text_rng)
        idx, at = np.asarray(idx), at + taken
        if step < warmup:  # open_clip's cosine_lr: linear warm-up, then cosine to 0
            lr = a.lr * (step + 1) / warmup
        else:
            lr = 0.5 * (1 + math.cos(math.pi * (step - warmup) / max(1, a.steps - warmup))) * a.lr
        for g in opt.param_groups:
            g["lr"] = lr
        neg_rows = draw_negatives(a, idx, rows, negatives, text_rng)
        img = F.normalize(model.encode_image(images[torch.from_numpy(idx)].float().to(a.device)), dim=-1)
        txt = F.normalize(encode_text_trimmed(torch, model, tokens[torch.tensor(rows + neg_rows)].to(a.device)), dim=-1)
        if a.multi_positive:
            loss = contrastive_loss(F, torch, img, txt[:len(rows)], txt[len(rows):], model.logit_scale.exp(),
                                    batch_positives(torch, idx, rows + neg_rows, own).to(a.device))
        elif a.negative_texts > 0:
            loss = contrastive_loss(F, torch, img, txt[:len(rows)], txt[len(rows):], model.logit_scale.exp())
        else:
            loss = loss_fn(img, txt, model.logit_scale.exp())
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        with torch.no_grad():
            model.logit_scale.clamp_(0, math.log(100))
        window.append(loss.item())
        if not math.isfinite(window[-1]):
            sys.exit(f"pretrain_clip: the loss is {window[-1]} at step {step + 1}; try a lower --lr")
        if (step + 1) % every == 0 or step + 1 == a.steps:
            losses.append({"step": step + 1, "loss": window[-1], "mean_loss": sum(window) / len(window),
                           "lr": lr, "logit_scale": model.logit_scale.exp().item(),
                           "elapsed_s": round(time.time() - t0, 2)})
            window = []
            log(f"step {step + 1}/{a.steps} loss {losses[-1]['loss']:.4f} (mean {losses[-1]['mean_loss']:.4f}) "
                f"lr {lr:.2e} elapsed {losses[-1]['elapsed_s']:.0f}s")
        done = step + 1
        if done < a.steps and ((a.checkpoint_every and done % a.checkpoint_every == 0) or done == last):
            save_resume(a, torch, {
                "kind": "vita-pretrain-resume", "fingerprint": fingerprint(a), "step": done,
                "model": model.state_dict(), "optimizer": opt.state_dict(), "order": order, "at": at,
                "order_rng": order_rng.bit_generator.state, "text_rng": text_rng.getstate(),
                "torch_rng": torch.get_rng_state(), "losses": losses, "window": window,
                "elapsed_s": time.time() - t0, "threads": torch.get_num_threads()})
    finished = min(a.steps, last) == a.steps
    return losses, warmup, finished


def main(argv):
    a = parse_args(argv)
    start = time.time()
    import numpy as np
    import torch
    import open_clip
    import PIL

    if a.threads:
        torch.set_num_threads(a.threads)
    random.seed(a.seed)
    np.random.seed(a.seed)
    name, config, model, tokenizer, transform = build(a, torch, open_clip)
    train_set, held = a.corpus_data["records"], a.heldout_data["records"]
    images = load_images(torch, a.corpus_data, transform, "--corpus")
    held_images = load_images(torch, a.heldout_data, transform, "--heldout")
    # Every text once through the tokenizer; a pair's text is then a row of `tokens`.
    choices = [texts_of(r) for r in train_set]
    texts = sorted({t for c in choices for t in c})
    # --negative-texts: the not-done instructions no frame is trained with come after them
    negatives = [not_done_texts(r) for r in train_set] if a.negative_texts > 0 else [[] for _ in train_set]
    known = set(texts)
    extra = sorted({t for n in negatives for t in n} - known)
    row = {t: i for i, t in enumerate(texts + extra)}
    every_text = texts + extra
    tokens = torch.cat([tokenizer(every_text[i:i + 4096]) for i in range(0, len(every_text), 4096)])
    choices = [[row[t] for t in c] for c in choices]
    captions = [[row[t] for t in r["captions"]] for r in train_set]
    negatives = [[row[t] for t in n] for n in negatives]
    pairs = hard_pairs(train_set, row) if a.hard_negatives > 0 else {}
    t_pre = time.time() - start
    log(f"{len(train_set)} pairs, {len(texts)} distinct texts, held out {len(held)} images ({t_pre:.0f}s); "
        f"model {name}, {sum(p.numel() for p in model.parameters()) / 1e6:.2f}M parameters")

    t0 = time.time()
    held_tokens = tokenize_once(tokenizer)
    before = retrieval(torch, model, held_images, held, held_tokens, a.device)
    checks = [(c, load_images(torch, c, transform, "--check")) for c in a.check_data]
    checks = [(c, im, retrieval(torch, model, im, c["records"], held_tokens, a.device)) for c, im in checks]
    t_eval = time.time() - t0
    log(f"untrained: {summary(before)}")
    t0 = time.time()
    losses, warmup, finished = train(a, torch, open_clip, np, model, images, tokens, choices, captions, pairs,
                                     negatives)
    zeroed = None
    if finished and a.zero_unseen_tokens:
        seen = torch.zeros(model.token_embedding.weight.shape[0], dtype=torch.bool)
        seen[tokens.flatten()] = True
        with torch.no_grad():
            model.token_embedding.weight[~seen.to(model.token_embedding.weight.device)] = 0.0
        zeroed = {"kept": int(seen.sum()), "zeroed": int((~seen).sum())}
        log(f"zeroed the embeddings of {zeroed['zeroed']} tokens no training text has (kept {zeroed['kept']})")
    if not finished:
        log(f"paused after --pause-after {a.pause_after} steps; the state is in {a.resume}: rerun the "
            f"same command (without --pause-after, or with it again) to go on")
        return
    # the whole run's training time, over every resume (the log carries it on)
    t_train, t0 = losses[-1]["elapsed_s"] if losses else time.time() - t0, time.time()
    after = retrieval(torch, model, held_images, held, held_tokens, a.device)
    checked = {}
    for c, im, untrained in checks:
        trained = retrieval(torch, model, im, c["records"], held_tokens, a.device)
        checked[os.path.abspath(c["folder"])] = {"config": c["meta"]["config"], "kind": c["meta"]["kind"],
                                                 "untrained": untrained, "trained": trained}
        log(f"check {c['folder']}: {summary(trained)}")
    t_eval += time.time() - t0
    log(f"trained:   {summary(after)}")

    corpus, heldout = a.corpus_data["meta"], a.heldout_data["meta"]
    seed = corpus["config"]["seed"]
    what = {"vita-metaworld-corpus": "Meta-World corpus of the 40 tasks outside MT10"}.get(corpus["kind"],
                                                                                         "vita synth corpus")
    weights = {"kind": "pretrained-in-house", "corpus": what, "corpus_seed": seed,
               "pairs": len(train_set), "seed": a.seed, "steps": a.steps, "batch": a.batch, "lr": a.lr,
               "preset": a.preset, "unseen_tokens_zeroed": zeroed, "description": f"pretrained on the {what}, seed {seed}, "
                                                  f"{len(train_set)} pairs (not OpenAI weights)"}
    report = {
        "kind": "vita-pretrain-clip", "vita_version": project_version(),
        "model": name, "preset": a.preset, "model_config": config,
        "seed": a.seed, "steps": a.steps, "batch": a.batch, "lr": a.lr, "warmup_steps": warmup,
        "weight_decay": WEIGHT_DECAY, "optimizer": "torch AdamW (fused), betas (0.9, 0.98), eps 1e-6", "schedule": "linear warm-up, then cosine to 0",
        "texts_per_batch": "uniform" if a.duplicate_texts else "uniform among those not yet in the batch",
        "hard_negatives": a.hard_negatives, "negative_texts": a.negative_texts, "multi_positive": a.multi_positive,
        "unseen_tokens_zeroed": zeroed,
        "threads": torch.get_num_threads(), "device": str(a.device), "machine": machine(),
        "corpus": {"kind": corpus["kind"], "path": os.path.abspath(a.corpus), "config": corpus["config"],
                   "pairs": len(train_set),
                   "texts": len(texts), "vita_version": corpus.get("vita_version"),
                   "world_version": corpus.get("world_version")},
        "heldout": {"path": os.path.abspath(a.heldout), "config": heldout["config"], "pairs": len(held),
                    "vita_version": heldout.get("vita_version")},
        "versions": {"open_clip": open_clip.__version__, "torch": torch.__version__.split("+")[0],
                     "numpy": np.__version__, "pillow": PIL.__version__, "python": platform.python_version()},
        "losses": losses,
        "retrieval": {"untrained": before, "trained": after},
        "checks": checked,
        "elapsed_s": {"preprocess": round(t_pre, 2), "train": round(t_train, 2), "retrieval": round(t_eval, 2),
                      "total_before_export": round(time.time() - start, 2)},
        "weights": weights,
    }
    text = json.dumps(report, indent=2) + "\n"
    export_openclip.export(model.cpu(), name, weights, a.out, device="cpu",
                           extra_files=None if a.report else {"pretrain.json": text},
                           precisions=a.precision)
    if a.report:  # atomically: a temporary file beside it, then renamed
        path = os.path.abspath(a.report)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".pretrain-", dir=os.path.dirname(path))
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    if os.path.exists(a.resume):
        os.remove(a.resume)  # the run is done: its weights are in --out
    log(f"wrote {os.path.abspath(a.out)} and {os.path.abspath(a.report or os.path.join(a.out, 'pretrain.json'))} "
        f"({time.time() - start:.0f}s in all)")


if __name__ == "__main__":
    main(sys.argv[1:])
