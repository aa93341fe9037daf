#!/usr/bin/env python3
"""Writes the golden fixtures of vita-ttt's optimizer tests, from transformers and torch.

    scripts/bootstrap.sh --export && .venv/bin/python scripts/make_ttt_fixtures.py

Outputs (committed; the Rust tests read them and need no Python):
  crates/vita-ttt/tests/fixtures/schedule.json  the learning rate of every optimizer step
      (0-based) of transformers' get_cosine_schedule_with_warmup, stepped after each
      optimizer step as the Trainer does, with the warm-up steps the Trainer derives from a
      warm-up ratio (TrainingArguments.get_warmup_steps with warmup_steps = ratio)
  crates/vita-ttt/tests/fixtures/adamw.json     ten steps of torch.optim.AdamW (float64) on a
      loss whose gradient depends on the parameters, with a learning rate that changes
      every step: the parameters after each step
"""
import json
import os
from types import SimpleNamespace

import torch
import transformers
from transformers import TrainingArguments, get_cosine_schedule_with_warmup

OUT = os.path.join(os.path.dirname(__file__), "..", "crates", "vita-ttt", "tests", "fixtures")


def warmup_steps(total, ratio):
    # The Trainer's own method, called on a stand-in for its arguments (building a real
    # TrainingArguments needs accelerate, which this venv does not have).
    return TrainingArguments.get_warmup_steps(SimpleNamespace(warmup_steps=ratio), total)


def schedule():
    cases = []
    for total, ratio in [(1, 0.1), (2, 0.1), (7, 0.1), (10, 0.1), (30, 0.1), (33, 0.1), (100, 0.1), (280, 0.1), (50, 0.0), (20, 0.25)]:
        w = warmup_steps(total, ratio)
        p = torch.nn.Parameter(torch.zeros(1))
        opt = torch.optim.SGD([p], lr=1.0)
        sched = get_cosine_schedule_with_warmup(opt, num_warmup_steps=w, num_training_steps=total)
        lrs = []
        for _ in range(total):
            lrs.append(opt.param_groups[0]["lr"])
            opt.step()
            sched.step()
        cases.append({"total": total, "warmup_ratio": ratio, "warmup_steps": w, "lr_factors": lrs})
    return {"transformers": transformers.__version__, "torch": torch.__version__, "base_lr": 1.0, "cases": cases}


def adamw():
    g = torch.Generator().manual_seed(20261216)
    w0 = torch.randn(3, 4, generator=g, dtype=torch.float64)
    b0 = torch.randn(4, generator=g, dtype=torch.float64)
    a = torch.randn(3, 4, generator=g, dtype=torch.float64)
    c = torch.rand(4, generator=g, dtype=torch.float64) + 0.5
    w = torch.nn.Parameter(w0.clone())
    b = torch.nn.Parameter(b0.clone())
    wd = 0.1
    opt = torch.optim.AdamW([w, b], lr=1e-2, betas=(0.9, 0.999), eps=1e-8, weight_decay=wd)
    lrs = [1e-2 * (k + 1) / 10 for k in range(10)]
    steps = []
    for lr in lrs:
        for group in opt.param_groups:
            group["lr"] = lr
        opt.zero_grad()
        loss = (w.pow(3) * a).sum() + (b * b * c).sum() + (w.sum(0) * b).sum()
        loss.backward()
        opt.step()
        steps.append({"w": w.detach().flatten().tolist(), "b": b.detach().tolist()})
    return {
        "torch": torch.__version__,
        "loss": "sum(w^3 * a) + sum(b^2 * c) + sum(colsum(w) * b)",
        "betas": [0.9, 0.999],
        "eps": 1e-8,
        "weight_decay": wd,
        "w0": w0.flatten().tolist(),
        "b0": b0.tolist(),
        "a": a.flatten().tolist(),
        "c": c.tolist(),
        "lrs": lrs,
        "steps": steps,
    }


def main():
    os.makedirs(OUT, exist_ok=True)
    for name, doc in [("schedule.json", schedule()), ("adamw.json", adamw())]:
        with open(os.path.join(OUT, name), "w") as f:
            json.dump(doc, f, indent=1)
            f.write("\n")
        print("wrote", os.path.join(OUT, name))


if __name__ == "__main__":
    main()
