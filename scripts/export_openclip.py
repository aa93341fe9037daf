#!/usr/bin/env python3
"""Exports an OpenCLIP model as a VITA encoder folder.

    # the paper's encoder (where the weights can be fetched, or from a local file):
    .venv/bin/python scripts/export_openclip.py --model ViT-B-32-quickgelu --pretrained openai --out encoders/vit-b-32
    .venv/bin/python scripts/export_openclip.py --model ViT-B-32-quickgelu --weights open_clip_pytorch_model.bin --out ...
    # the same architecture, untrained (tests, offline machines):
    .venv/bin/python scripts/export_openclip.py --model ViT-B-32-quickgelu --random-init --seed 0 --out ...
    # a small CLIP-architecture model (a few MB) for tests and the offline demo:
    .venv/bin/python scripts/export_openclip.py --preset tiny --seed 0 --out encoders/tiny

Needs `scripts/bootstrap.sh --export` (open_clip, pinned so it cannot upgrade torch).

The folder:
  image.pt        TorchScript (traced) `forward(images [B,3,S,S] f32) -> [B,D]` = encode_image
  text.pt         TorchScript (traced) `forward(tokens [B,77] i64) -> [B,D]` = encode_text
  image-bf16.pt, image-int8.pt
                  with --precision: the image tower in bfloat16 (whole tower; f32 in and out) or
                  with its Linear layers dynamically quantized to int8 (CPU only)
  tokenizer.json  the CLIP BPE in Hugging Face tokenizers format, from open_clip's own vocabulary
  encoder.json    what the Rust side needs (widths, preprocessing) and where the weights came from
Embeddings are not normalized here; VITA normalizes them. Traced graphs pin the device they were
traced on (`--device`), recorded in encoder.json.
"""
import argparse
import copy
import gzip
import hashlib
import json
import os
import shutil
import sys
import tempfile

SCHEMA_VERSION = 1
PRECISIONS = ("fp32", "bf16", "int8")
TINY_CONFIG = {
    # CLIP architecture at toy size: same interfaces, image size and tokenizer as ViT-B/32.
    "embed_dim": 64,
    "quick_gelu": True,
    "vision_cfg": {"image_size": 224, "layers": 2, "width": 64, "head_width": 32, "patch_size": 32},
    "text_cfg": {"context_length": 77, "vocab_size": 49408, "width": 32, "heads": 2, "layers": 2},
}


def precision_list(parser, text, device):
    """The image towers `--precision TEXT` asks for, in PRECISIONS order, fp32 always among them;
    a bad name, or int8 off the CPU, is the parser's error."""
    asked = [x.strip() for x in text.split(",") if x.strip()]
    unknown = [x for x in asked if x not in PRECISIONS]
    if unknown:
        parser.error(f"--precision {','.join(unknown)}: not one of {','.join(PRECISIONS)}")
    if "int8" in asked and device != "cpu":
        parser.error("--precision int8 is for the CPU (dynamic quantization has no CUDA kernels); "
                     "export it with --device cpu")
    return [x for x in PRECISIONS if x == "fp32" or x in asked]


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="encoder folder to write (replaced atomically)")
    p.add_argument("--model", help="open_clip model name, e.g. ViT-B-32-quickgelu")
    p.add_argument("--preset", choices=["tiny"], help="a built-in small model instead of --model")
    w = p.add_mutually_exclusive_group()
    w.add_argument("--pretrained", help="open_clip pretrained tag, e.g. openai (downloads)")
    w.add_argument("--weights", help="local weights file (state dict) for --model")
    w.add_argument("--random-init", action="store_true", help="untrained weights from --seed")
    p.add_argument("--seed", type=int, default=0, help="seed of --random-init / --preset (default 0)")
    p.add_argument("--device", default="cpu", help="device to trace on: cpu or cuda (default cpu)")
    p.add_argument("--precision", default="fp32",
                   help="image towers to write, comma-separated from fp32,bf16,int8 (default fp32; "
                        "fp32 is always written, and the text tower is always fp32). "
                        "`vita encode --precision` chooses among them")
    a = p.parse_args(argv)
    a.precision = precision_list(p, a.precision, a.device)
    if bool(a.model) == bool(a.preset):
        p.error("give exactly one of --model NAME or --preset tiny")
    if a.preset and (a.pretrained or a.weights):
        p.error("--preset tiny is random-init only; drop --pretrained/--weights")
    if a.model and not (a.pretrained or a.weights or a.random_init):
        p.error("--model needs --pretrained TAG, --weights FILE or --random-init")
    if a.weights and not os.path.isfile(a.weights):
        p.error(f"--weights {a.weights}: no such file")
    return a


def sha256_of(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def build_model(a, open_clip, torch):
    """The model in eval mode, its name, and the weights record for encoder.json."""
    if a.preset == "tiny":
        cfg_dir = tempfile.mkdtemp()
        with open(os.path.join(cfg_dir, "vita-tiny.json"), "w") as f:
            json.dump(TINY_CONFIG, f)
        open_clip.add_model_config(cfg_dir)
        torch.manual_seed(a.seed)
        model = open_clip.create_model("vita-tiny", pretrained=None)
        return model, "vita-tiny", {"kind": "random-init", "seed": a.seed, "preset": "tiny"}
    if a.random_init:
        torch.manual_seed(a.seed)
        model = open_clip.create_model(a.model, pretrained=None)
        return model, a.model, {"kind": "random-init", "seed": a.seed}
    if a.weights:
        path = a.weights
        record = {"kind": "file", "file": os.path.basename(path)}
    else:
        from open_clip.pretrained import download_pretrained, get_pretrained_cfg
        cfg = get_pretrained_cfg(a.model, a.pretrained)
        if not cfg:
            sys.exit(f"export_openclip: open_clip knows no pretrained tag '{a.pretrained}' for {a.model}")
        path = download_pretrained(cfg)
        record = {"kind": "pretrained", "tag": a.pretrained}
    record["sha256"] = sha256_of(path)
    model = open_clip.create_model(a.model, pretrained=path)
    return model, a.model, record


def write_tokenizer(open_clip, folder):
    """tokenizer.json from open_clip's bundled BPE (49,408 tokens), built offline.

    Special tokens keep open_clip's names (<start_of_text>, <end_of_text>; ids 49406, 49407),
    and the pre-tokenizer's pattern is open_clip's, so a literal "<|startoftext|>" in a task
    is split into ordinary tokens exactly as open_clip splits it.
    """
    from transformers import CLIPTokenizer
    simple = open_clip.tokenizer.SimpleTokenizer()
    merges = [tuple(m) for m, _ in sorted(simple.bpe_ranks.items(), key=lambda kv: kv[1])]
    sot, eot = "<start_of_text>", "<end_of_text>"
    tok = CLIPTokenizer(vocab=dict(simple.encoder), merges=merges,
                        bos_token=sot, eos_token=eot, unk_token=eot, pad_token=eot)
    with tempfile.TemporaryDirectory() as tmp:
        tok.save_pretrained(tmp)
        with open(os.path.join(tmp, "tokenizer.json")) as f:
            spec = json.load(f)
    split = spec["pre_tokenizer"]["pretokenizers"][0]
    hf_specials = r"<\|startoftext\|>|<\|endoftext\|>"
    assert split["pattern"]["Regex"].startswith(hf_specials), split
    split["pattern"]["Regex"] = "<start_of_text>|<end_of_text>" + split["pattern"]["Regex"][len(hf_specials):]
    assert {t["content"]: t["id"] for t in spec["added_tokens"]} == {sot: 49406, eot: 49407}
    with open(os.path.join(folder, "tokenizer.json"), "w") as f:
        json.dump(spec, f, ensure_ascii=False)
    return len(simple.encoder)


def linear_attention(visual, torch):
    """`visual` with each self-attention's fused input projection (open_clip's `Attention`
    applies `in_proj_weight` with F.linear) moved into an nn.Linear, the same arithmetic, so
    that dynamic quantization reaches it too. Blocks of another shape are left as they are."""
    import torch.nn.functional as F

    class LinearAttention(torch.nn.Module):
        def __init__(self, a):
            super().__init__()
            d = a.in_proj_weight.shape[1]
            self.heads, self.head_dim, self.scale = a.num_heads, a.head_dim, a.scale
            self.qkv = torch.nn.Linear(d, 3 * d, bias=a.in_proj_bias is not None)
            self.qkv.weight.data.copy_(a.in_proj_weight.data)
            if a.in_proj_bias is not None:
                self.qkv.bias.data.copy_(a.in_proj_bias.data)
            self.out_proj = a.out_proj

        def forward(self, x, k_x=None, v_x=None, attn_mask=None):
            # Self-attention only (ResidualAttentionBlock passes its input as k_x and v_x).
            assert (k_x is None or k_x is x) and (v_x is None or v_x is x), "cross-attention"
            n, length, c = x.shape
            q, k, v = (t.reshape(n, length, self.heads, self.head_dim).transpose(1, 2)
                       for t in self.qkv(x).chunk(3, dim=-1))
            if attn_mask is not None and attn_mask.ndim == 3:
                attn_mask = attn_mask.reshape(n, self.heads, length, length)
            x = F.scaled_dot_product_attention(q, k, v, attn_mask=attn_mask, scale=self.scale)
            return self.out_proj(x.transpose(1, 2).reshape(n, length, c))

    def plain(a):
        # open_clip's own Attention, without the options the rewrite does not reproduce
        # (an nn.MultiheadAttention of older open_clip versions is left as it is).
        from open_clip.transformer import Attention
        return (isinstance(a, Attention) and a.in_proj_weight is not None
                and a.logit_scale is None and a.head_scale is None
                and isinstance(a.ln_q, torch.nn.Identity) and isinstance(a.ln_k, torch.nn.Identity)
                and isinstance(a.ln_inner, torch.nn.Identity) and a.use_sdpa)

    for block in getattr(getattr(visual, "transformer", None), "resblocks", []):
        if plain(getattr(block, "attn", None)):
            block.attn = LinearAttention(block.attn)
    return visual


def image_tower_of(model, precision, torch):
    """The image tower module to trace for `precision`: f32 images in, f32 embeddings out."""
    class ImageTower(torch.nn.Module):
        def __init__(self, visual, dtype=None):
            super().__init__()
            self.visual = visual
            self.dtype = dtype

        def forward(self, images):
            if self.dtype is None:
                return self.visual(images)  # = CLIP.encode_image(images, normalize=False)
            return self.visual(images.to(self.dtype)).float()

    if precision == "fp32":
        return ImageTower(model.visual)
    visual = copy.deepcopy(model.visual)
    if precision == "bf16":
        return ImageTower(visual.to(torch.bfloat16), torch.bfloat16)
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch.ao.quantization's deprecation notice
        quantized = torch.ao.quantization.quantize_dynamic(
            linear_attention(visual, torch), {torch.nn.Linear}, dtype=torch.qint8)
    return ImageTower(quantized)


def export(model, name, weights, out, device="cpu", extra_files=None, precisions=("fp32",)):
    """Traces `model` (an open_clip CLIP) on `device` and writes the encoder folder `out`
    (replaced atomically). `weights` is the record encoder.json keeps; `extra_files` maps
    further file names to text written into the folder before it replaces `out`;
    `precisions` the image towers to write beside fp32's (`bf16`, `int8`).
    Returns encoder.json's content."""
    import torch
    import open_clip

    model = model.to(device).eval()
    pp = dict(model.visual.preprocess_cfg)
    size = model.visual.image_size
    size = size[0] if isinstance(size, (tuple, list)) else int(size)
    context_length = int(model.context_length)

    # Each file keeps only its own tower's weights: the image tower wraps `model.visual`, the
    # text tower a copy of the model whose visual tower is dropped.
    class TextTower(torch.nn.Module):
        def __init__(self, m):
            super().__init__()
            self.m = copy.copy(m)
            # A shallow copy shares the submodule table: give it its own before dropping
            # the visual tower, so that `m` keeps its image tower.
            self.m._modules = dict(m._modules)
            self.m.visual = torch.nn.Identity()

        def forward(self, tokens):
            return self.m.encode_text(tokens)

    out = os.path.abspath(out)
    parent = os.path.dirname(out)
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=".export-", dir=parent)
    try:
        with torch.no_grad():
            images = torch.rand(2, 3, size, size, device=device)
            tokens = torch.zeros(2, context_length, dtype=torch.long, device=device)
            tokens[:, 0], tokens[:, 1] = 49406, 49407
            image_tower = torch.jit.trace(image_tower_of(model, "fp32", torch), images,
                                          check_trace=False)
            text_tower = torch.jit.trace(TextTower(model), tokens, check_trace=False)
            embed_dim = int(image_tower(images).shape[-1])
            image_tower.save(os.path.join(tmp, "image.pt"))
            text_tower.save(os.path.join(tmp, "text.pt"))
            others = {}
            for precision in precisions:
                if precision == "fp32":
                    continue
                tower = torch.jit.trace(image_tower_of(model, precision, torch), images,
                                        check_trace=False)
                others[precision] = f"image-{precision}.pt"
                tower.save(os.path.join(tmp, others[precision]))
        vocab_size = write_tokenizer(open_clip, tmp)
        meta = {
            "schema_version": SCHEMA_VERSION,
            "model": name,
            "embed_dim": embed_dim,
            "image_size": size,
            "mean": [float(x) for x in pp["mean"]],
            "std": [float(x) for x in pp["std"]],
            "interpolation": pp.get("interpolation", "bicubic"),
            "resize_mode": pp.get("resize_mode", "shortest"),
            "context_length": context_length,
            "vocab_size": vocab_size,
            "weights": weights,
            "traced_device": str(torch.device(device).type),
            "files": {"image": "image.pt", "text": "text.pt", "tokenizer": "tokenizer.json",
                      **({"image_precisions": others} if others else {})},
            "versions": {"open_clip": open_clip.__version__, "torch": torch.__version__.split("+")[0]},
        }
        with open(os.path.join(tmp, "encoder.json"), "w") as f:
            json.dump(meta, f, indent=2)
            f.write("\n")
        for file_name, text in (extra_files or {}).items():
            with open(os.path.join(tmp, file_name), "w") as f:
                f.write(text)
        os.chmod(tmp, 0o755)  # mkdtemp makes it private
        if os.path.exists(out):
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    print(f"export_openclip: wrote {out} ({name}, D={embed_dim}, weights: {weights['kind']}, "
          f"image tower: {', '.join(['fp32', *others])})", file=sys.stderr)
    return meta


def main(argv):
    a = parse_args(argv)
    import torch
    import open_clip

    model, name, weights = build_model(a, open_clip, torch)
    export(model, name, weights, a.out, device=a.device, precisions=a.precision)


if __name__ == "__main__":
    main(sys.argv[1:])
