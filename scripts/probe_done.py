#!/usr/bin/env python3
"""Linear probes of "is this task done?" on an exported encoder's image features and on pixels.

    .venv/bin/python scripts/probe_done.py --encoder runs/demo/encoder-synth-clip \
        --corpus runs/demo/corpus [--out probe.json]

Tells "the encoder's features do not carry whether a task is done" apart from "they carry it,
but the text tower does not line up with it" (the done-frame check of pretrain.json cannot):
for every task instruction of a `vita synth --corpus` folder with at least --min frames where
it is done and as many where it is not, a logistic regression (L2, full-batch L-BFGS) is fitted
on a seeded half of those frames and scored on the other half (AUC, chance 0.5), once on the
encoder's image embeddings and once on the pixels the encoder sees, average-pooled 4 x 4 (a
reference: what a linear read of the image itself gets). Prints one JSON report: the mean AUC
over instructions for both, and each instruction's.

With --cnn EPOCHS it also asks whether what the linear probes miss is in the pixels at all:
for four facts of the captions (an object in or on the container, a block on a block, the
drawer open, the gripper holding something), each frame labelled from its captions, the same
seeded halves of the whole corpus are scored by the linear probe on the embeddings, by the
linear probe on the pooled pixels, and by a small convolutional network trained on the full
pixels for EPOCHS epochs (four convolutions, global max pooling, one output per fact; Adam).

Needs torch and Pillow (`scripts/bootstrap.sh --export`). Deterministic for a seed.
"""
import argparse
import json
import os
import random
import re
import sys


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--encoder", required=True, help="encoder folder (encoder.json, image.pt)")
    p.add_argument("--corpus", required=True, help="a `vita synth --corpus` folder")
    p.add_argument("--seed", type=int, default=0, help="seed of the train/test halves (default 0)")
    p.add_argument("--min", type=int, default=30, help="frames per class an instruction needs (default 30)")
    p.add_argument("--cnn", type=int, default=0, metavar="EPOCHS",
                   help="also probe four caption facts with a small CNN on the pixels (default 0: off)")
    p.add_argument("--out", help="also write the report to this file")
    a = p.parse_args(argv)
    for flag, path, need in (("--encoder", a.encoder, "encoder.json"), ("--corpus", a.corpus, "captions.jsonl")):
        if not os.path.isfile(os.path.join(path, need)):
            p.error(f"{flag} {path}: no {need}")
    if a.cnn < 0:
        p.error(f"--cnn {a.cnn}: must be 0 (off) or a number of epochs")
    if a.min < 2:
        p.error(f"--min {a.min}: must be at least 2")
    return a


def preprocess(torch, image, size, mean, std):
    """open_clip's eval transform: shortest side to `size` (bicubic), center crop, normalize."""
    from PIL import Image
    w, h = image.size
    scale = size / min(w, h)
    image = image.resize((max(size, round(w * scale)), max(size, round(h * scale))), Image.BICUBIC)
    w, h = image.size
    left, top = round((w - size) / 2), round((h - size) / 2)
    image = image.crop((left, top, left + size, top + size))
    x = torch.frombuffer(bytearray(image.tobytes()), dtype=torch.uint8).view(size, size, 3)
    x = x.permute(2, 0, 1).float() / 255
    return (x - torch.tensor(mean)[:, None, None]) / torch.tensor(std)[:, None, None]


def auc(torch, scores, labels):
    """Probability that a positive scores above a negative (ties count half)."""
    pos, neg = scores[labels == 1], scores[labels == 0]
    greater = (pos[:, None] > neg[None, :]).double().sum()
    ties = (pos[:, None] == neg[None, :]).double().sum()
    return ((greater + 0.5 * ties) / (len(pos) * len(neg))).item()


def probe(torch, x, y, train, test):
    """A logistic regression on standardized x[train]; its test AUC."""
    mu, sd = x[train].mean(0), x[train].std(0).clamp_min(1e-6)
    z = (x - mu) / sd
    w = torch.zeros(z.shape[1], dtype=torch.float64, requires_grad=True)
    b = torch.zeros(1, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS([w, b], max_iter=200, line_search_fn="strong_wolfe")
    zt, yt = z[train], y[train].double()

    def closure():
        opt.zero_grad()
        loss = torch.nn.functional.binary_cross_entropy_with_logits(zt @ w + b, yt) + 1e-2 * (w * w).sum()
        loss.backward()
        return loss

    opt.step(closure)
    with torch.no_grad():
        return auc(torch, z[test] @ w + b, y[test])


# The facts of a caption the --cnn probe reads: a name, and a test of one caption.
FACTS = (
    ("an object in or on the container", lambda c: " is in the bowl" in c or " is on the plate" in c),
    ("a block on a block", lambda c: re.fullmatch(r"the \w+ block is on the \w+ block", c) is not None),
    ("the drawer open", lambda c: c == "the drawer is open"),
    ("the gripper holding an object", lambda c: c.startswith("the gripper is holding")),
)


def cnn_probe(torch, pixels, y, train, test, epochs, seed):
    """A small CNN trained from scratch on pixels[train] for every column of y; test AUCs."""
    nn = torch.nn
    torch.manual_seed(seed)
    net = nn.Sequential(
        nn.Conv2d(3, 32, 5, stride=2, padding=2), nn.ReLU(),
        nn.Conv2d(32, 64, 3, stride=2, padding=1), nn.ReLU(),
        nn.Conv2d(64, 64, 3, padding=1), nn.ReLU(),
        nn.Conv2d(64, 64, 3, stride=2, padding=1), nn.ReLU(),
        nn.AdaptiveMaxPool2d(1), nn.Flatten(), nn.Linear(64, y.shape[1]))
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(epochs):
        order = train[torch.randperm(len(train), generator=gen)]
        for i in range(0, len(order), 64):
            b = order[i:i + 64]
            loss = torch.nn.functional.binary_cross_entropy_with_logits(net(pixels[b]), y[b].float())
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        out = torch.cat([net(pixels[test[i:i + 256]]) for i in range(0, len(test), 256)])
    return [auc(torch, out[:, k].double(), y[test, k]) for k in range(y.shape[1])]


def facts_report(torch, records, pixels, feats, pooled, epochs, seed):
    """The --cnn report: per fact, frames with it, and the three probes' test AUCs."""
    # Each caption but the last (all facts in one sentence) is one fact.
    y = torch.tensor([[int(any(test(c) for c in r["captions"][:-1])) for _, test in FACTS] for r in records])
    perm = torch.randperm(len(records), generator=torch.Generator().manual_seed(seed))
    train, test = perm[: len(perm) // 2], perm[len(perm) // 2:]
    cnn = cnn_probe(torch, pixels, y, train, test, epochs, seed)
    rows = []
    for k, (name, _) in enumerate(FACTS):
        n = int(y[:, k].sum())
        if n < 2 or n > len(records) - 2:
            continue
        rows.append({"fact": name, "frames_with": n, "frames": len(records),
                     "features_linear_auc": probe(torch, feats, y[:, k], train, test),
                     "pixels_linear_auc": probe(torch, pooled, y[:, k], train, test),
                     "pixels_cnn_auc": cnn[k]})
    return {"epochs": epochs, "per_fact": rows}


def main(argv):
    a = parse_args(argv)
    import torch
    from PIL import Image

    torch.manual_seed(a.seed)
    config = json.load(open(os.path.join(a.encoder, "encoder.json")))
    tower = torch.jit.load(os.path.join(a.encoder, config["files"]["image"]), map_location="cpu").eval()
    size = config["image_size"]
    records = [json.loads(line) for line in open(os.path.join(a.corpus, "captions.jsonl")) if line.strip()]
    pixels = torch.stack([preprocess(torch, Image.open(os.path.join(a.corpus, r["image"])).convert("RGB"), size,
                                     config["mean"], config["std"]) for r in records])
    with torch.no_grad():
        feats = torch.cat([tower(pixels[i:i + 256]) for i in range(0, len(pixels), 256)]).double()
        feats = feats / feats.norm(dim=1, keepdim=True)
        pooled = torch.nn.functional.avg_pool2d(pixels, 4).flatten(1).double()
    by_text = {}
    for i, r in enumerate(records):
        for t in r.get("tasks", []):
            if isinstance(t.get("done"), bool):
                by_text.setdefault(t["text"], ([], []))[0 if t["done"] else 1].append(i)
    rng = random.Random(a.seed)
    rows = []
    for text in sorted(by_text):
        done, undone = by_text[text]
        if len(done) < a.min or len(undone) < a.min:
            continue
        idx = done + undone
        y_all = torch.tensor([1] * len(done) + [0] * len(undone))
        halves = [[], []]
        for members in (list(range(len(done))), list(range(len(done), len(idx)))):
            rng.shuffle(members)
            halves[0] += members[: len(members) // 2]
            halves[1] += members[len(members) // 2:]
        train, test = torch.tensor(halves[0]), torch.tensor(halves[1])
        rows.append({"instruction": text, "done": len(done), "not_done": len(undone),
                     "features_auc": probe(torch, feats[idx], y_all, train, test),
                     "pixels_auc": probe(torch, pooled[idx], y_all, train, test)})
    if not rows:
        sys.exit(f"probe_done: no instruction has {a.min} done and {a.min} not-done frames; lower --min")
    mean = lambda k: sum(r[k] for r in rows) / len(rows)  # noqa: E731
    report = {"kind": "vita-probe-done", "encoder": os.path.abspath(a.encoder),
              "encoder_weights": config.get("weights"), "corpus": os.path.abspath(a.corpus),
              "frames": len(records), "seed": a.seed, "min_frames_per_class": a.min,
              "instructions": len(rows), "features_auc": mean("features_auc"),
              "pixels_auc": mean("pixels_auc"), "chance": 0.5,
              "versions": {"torch": torch.__version__.split("+")[0]}, "per_instruction": rows}
    if a.cnn:
        report["facts"] = facts_report(torch, records, pixels, feats, pooled, a.cnn, a.seed)
    text = json.dumps(report, indent=2) + "\n"
    if a.out:
        tmp = a.out + ".tmp"
        with open(tmp, "w") as f:
            f.write(text)
        os.replace(tmp, a.out)
    sys.stdout.write(text)


if __name__ == "__main__":
    main(sys.argv[1:])
