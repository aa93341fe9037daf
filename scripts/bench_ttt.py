#!/usr/bin/env python3
"""The VITA head in straightforward PyTorch (eager) beside the Rust one, same machine, same
threads, the same math (docs/METHOD.md) and sizes (D = 512, d' = 64, h = 64):

  (1) meta-training throughput: one AdamW step on 32 trajectories x 8 windows x 8 frames,
      the inner step through torch.autograd.grad(create_graph=True), 2 threads (the Rust
      side both with its fused, hand-written meta-gradient and with autograd);
  (2) vita-mode scoring latency per frame, one 120-frame trajectory at a time, the inner
      gradient by torch.autograd.grad, 1 thread.

    scripts/bootstrap.sh --tools && .venv/bin/python scripts/bench_ttt.py
"""
import json
import os
import subprocess
import time

import torch
import torch.nn.functional as F

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
D2, d, h = 1024, 64, 64


def params():
    g = torch.Generator().manual_seed(0)
    u = lambda *s, fan: ((torch.rand(*s, generator=g) * 2 - 1) / fan ** 0.5).requires_grad_()
    return {
        "p_k": u(d, D2, fan=D2), "p_v": u(d, D2, fan=D2), "p_q": u(d, D2, fan=D2),
        "a_w1": u(h, d, fan=d), "a_b1": u(h, fan=d), "a_w2": u(d, h, fan=h), "a_b2": u(d, fan=h),
        "h_w1": u(h, d, fan=d), "h_b1": u(h, fan=d), "h_w2": u(1, h, fan=h), "h_b2": u(1, fan=h),
    }


def f_adapt(x, w1, b1, w2, b2):  # x [B, d], fast weights batched [B, ...]
    hid = F.gelu(torch.bmm(w1, x.unsqueeze(-1)).squeeze(-1) + b1)
    return x + torch.bmm(w2, hid.unsqueeze(-1)).squeeze(-1) + b2


def value(p, q, theta):
    u = f_adapt(q, *theta)
    return torch.sigmoid(F.gelu(u @ p["h_w1"].T + p["h_b1"]) @ p["h_w2"].T + p["h_b2"]).squeeze(-1)


def meta_loss(p, z, labels, lr=0.1, lam=0.5):
    b, w, _ = z.shape
    k, v, q = z @ p["p_k"].T, z @ p["p_v"].T, z @ p["p_q"].T
    theta = [p[n].unsqueeze(0).expand(b, *p[n].shape) for n in ("a_w1", "a_b1", "a_w2", "a_b2")]
    preds, selfs = [], []
    for t in range(w):
        l_self = ((f_adapt(k[:, t], *theta) - v[:, t]) ** 2).sum(-1)
        grads = torch.autograd.grad(l_self.sum(), theta, create_graph=True)
        theta = [th - lr * g for th, g in zip(theta, grads)]
        selfs.append(l_self)
        preds.append(value(p, q[:, t], theta))
    pred = ((torch.stack(preds, 1) - labels) ** 2).mean()
    return pred + lam * torch.stack(selfs).mean()


def score(p, z, lr=0.1):
    with torch.no_grad():
        k, v, q = z @ p["p_k"].T, z @ p["p_v"].T, z @ p["p_q"].T
    theta = [p[n].unsqueeze(0) for n in ("a_w1", "a_b1", "a_w2", "a_b2")]
    out = []
    for t in range(z.shape[1]):
        theta = [th.detach().requires_grad_() for th in theta]
        l_self = ((f_adapt(k[:, t], *theta) - v[:, t]) ** 2).sum()
        grads = torch.autograd.grad(l_self, theta)
        with torch.no_grad():
            theta = [th - lr * g for th, g in zip(theta, grads)]
            out.append(value(p, q[:, t], theta))
    return torch.stack(out, 1)


def cpu():
    """The CPU's model and the vector/matrix flags that decide its speed."""
    info = open("/proc/cpuinfo").read() if os.path.exists("/proc/cpuinfo") else ""
    model = next((l.split(":", 1)[1].strip() for l in info.splitlines() if l.startswith("model name")), "unknown CPU")
    flags = set(next((l.split(":", 1)[1].split() for l in info.splitlines() if l.startswith("flags")), []))
    shown = [f for f in ("avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16", "amx_int8", "amx_tile") if f in flags]
    return f"{model}; {os.cpu_count()} CPUs; flags: {' '.join(shown) or 'none of avx2/avx512/amx'}"


def best(fn, reps):
    times = []
    for _ in range(reps):
        s = time.perf_counter()
        fn()
        times.append(time.perf_counter() - s)
    return min(times)


def main():
    torch.manual_seed(0)
    p = params()
    torch.set_num_threads(2)
    # As the sampler builds them: [img_t; txt] with one text per window (the same work for
    # PyTorch whatever the numbers; the Rust side projects the text once per window).
    z = torch.cat([torch.randn(256, 8, D2 // 2), torch.randn(256, 1, D2 // 2).expand(256, 8, D2 // 2)], 2) * 0.03
    labels = torch.rand(256, 8)
    opt = torch.optim.AdamW(list(p.values()), lr=1e-4, weight_decay=1e-4)

    def step():
        opt.zero_grad()
        meta_loss(p, z, labels).backward()
        opt.step()
    train_s = best(step, 5)

    torch.set_num_threads(1)
    traj = torch.randn(1, 120, D2) * 0.03
    detached = {k: t.detach() for k, t in p.items()}
    score_s = best(lambda: score(detached, traj), 10)
    py = {"train_windows_per_s": 256 / train_s, "score_us_per_frame": score_s / 120 * 1e6}

    out = subprocess.run(["cargo", "bench", "-q", "-p", "vita-ttt", "--bench", "ttt", "--", "--json"],
                         cwd=ROOT, check=True, capture_output=True, text=True)
    rs = json.loads(out.stdout.strip().splitlines()[-1])
    print(f"torch {torch.__version__}, D=512 d'=64 h=64; {cpu()}")
    print("| work | PyTorch eager | Rust (tch) | ratio |")
    print("|---|---:|---:|---:|")
    for key, what in (("train_windows_per_s", "fused meta-gradient"),
                      ("train_autograd_windows_per_s", "autograd")):
        print(f"| meta-training, windows/s (2 threads), Rust {what} | {py['train_windows_per_s']:.0f} | "
              f"{rs[key]:.0f} | {rs[key] / py['train_windows_per_s']:.2f}x |")
    print(f"| vita-mode scoring, us/frame, 120 frames (1 thread) | {py['score_us_per_frame']:.0f} | "
          f"{rs['score_us_per_frame']:.0f} | {py['score_us_per_frame'] / rs['score_us_per_frame']:.2f}x faster |")
    floor = rs.get("score_fma_floor_us_per_frame")
    if floor:
        print(f"(this core's FMA ceiling: no scorer takes less than {floor:.1f} us/frame here; "
              f"Rust reaches {100 * floor / rs['score_us_per_frame']:.0f} % of it)")


if __name__ == "__main__":
    main()
