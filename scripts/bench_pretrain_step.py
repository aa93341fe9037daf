#!/usr/bin/env python3
"""Seconds per training step of scripts/pretrain_clip.py's model, with AdamW's default
(for-each) update and with the fused one: the same preset, batch, loss and random inputs.

    .venv/bin/python scripts/bench_pretrain_step.py [--preset small] [--batch 64] [--steps 10]
"""
import argparse
import os
import platform
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import pretrain_clip  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="small", choices=sorted(pretrain_clip.PRESETS))
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--steps", type=int, default=10)
    a = p.parse_args()
    import torch
    import open_clip
    F = torch.nn.functional
    flags = [f for f in ("avx2", "avx512f", "avx512_bf16", "amx_bf16") if f in open("/proc/cpuinfo").read()]
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, flags {' '.join(flags)}; "
          f"torch {torch.__version__}, open_clip {open_clip.__version__}, {torch.get_num_threads()} threads")
    print("| AdamW | s / step |\n|---|---:|")
    for fused in (False, True):
        args = argparse.Namespace(preset=a.preset, seed=0, device="cpu")
        _, _, model, tokenizer, _ = pretrain_clip.build(args, torch, open_clip)
        size = model.visual.image_size
        size = size[0] if isinstance(size, (tuple, list)) else size
        g = torch.Generator().manual_seed(0)
        images = torch.randn(a.batch, 3, size, size, generator=g)
        tokens = tokenizer([f"put the object number {i} in the bowl" for i in range(a.batch)])
        loss_fn = open_clip.loss.ClipLoss()
        opt = torch.optim.AdamW(model.parameters(), lr=1e-4, betas=(0.9, 0.98), eps=1e-6, fused=fused)
        model.train()

        def step():
            img = F.normalize(model.encode_image(images), dim=-1)
            txt = F.normalize(pretrain_clip.encode_text_trimmed(torch, model, tokens), dim=-1)
            loss = loss_fn(img, txt, model.logit_scale.exp())
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

        for _ in range(3):
            step()
        t0 = time.perf_counter()
        for _ in range(a.steps):
            step()
        print(f"| {'fused' if fused else 'for-each (default)'} | {(time.perf_counter() - t0) / a.steps:.3f} |")


if __name__ == "__main__":
    main()
