#!/usr/bin/env python3
"""Writes the parity fixtures of vita-encoder's tests, from open_clip itself.

    scripts/bootstrap.sh --tools && .venv/bin/python scripts/make_encoder_fixtures.py

Outputs under crates/vita-encoder/tests/fixtures/ (committed; the tests read them):
  texts.json                 >= 200 strings (robot instructions and hard cases) with
                             open_clip.tokenize ids; `ftfy_only` marks strings whose ids
                             depend on ftfy's mojibake repair (the documented exception)
  images/*.{jpg,png}         test images in the modes users bring (RGB, RGBA, gray, 16-bit,
                             portrait, odd sizes, upscaling), drawn here
  pixels.safetensors         open_clip's preprocessing of each image before normalization,
                             as u8 [3, 224, 224] (name = file name)
  embeddings-<enc>.safetensors  open_clip's normalized image/text embeddings (eager model,
                             PIL + open_clip transform + open_clip tokenizer) for the encoders
                             `tiny` (--preset tiny --seed 0) and `vit-b-32-random`
                             (--model ViT-B-32-quickgelu --random-init --seed 0); the tests
                             export the same encoders with scripts/export_openclip.py
"""
import json
import os
import struct
import sys
import zlib

import numpy as np
import torch
from PIL import Image, ImageDraw
from safetensors.torch import save_file

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import export_openclip  # noqa: E402

import open_clip  # noqa: E402
import ftfy  # noqa: E402

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "crates", "vita-encoder",
                   "tests", "fixtures")
ENCODERS = {
    "tiny": ["--preset", "tiny", "--seed", "0"],
    "vit-b-32-random": ["--model", "ViT-B-32-quickgelu", "--random-init", "--seed", "0"],
}
EMBED_TEXTS = [
    "put the red block in the bowl",
    "open the drawer",
    "Sweep the beans into the dustpan.",
    "fold the cloth in half",
    "stack the green cup on the blue cup",
    "",
]


def corpus():
    verbs = ["put", "place", "move", "pick up", "push", "open", "close", "fold", "stack", "sweep",
             "wipe", "flip", "turn on", "take"]
    objects = ["the red block", "the spoon", "a yellow toy banana", "the pot lid", "the cloth",
               "the green cup", "the knife", "the carrot", "the silver pan", "the mushroom"]
    places = ["in the bowl", "on the plate", "into the drawer", "to the left of the stove",
              "onto the towel", "in the sink", "on top of the blue cup", ""]
    rng = np.random.default_rng(7)
    texts = set()
    while len(texts) < 160:
        v, o, p = verbs[rng.integers(len(verbs))], objects[rng.integers(len(objects))], places[rng.integers(len(places))]
        t = f"{v} {o} {p}".strip()
        if rng.random() < 0.3:
            t = t.capitalize() + "."
        texts.add(t)
    hard = [
        "", " ", "\t\n", "PUT THE RED BLOCK IN THE BOWL", "Put  the   red\tblock\n\nin the bowl",
        "put the block in the bowl!!!", "what's the robot's next move? it'll open the drawer",
        "Don't move; wait...", "pick-and-place: cup -> plate", "(a) open, (b) close [c] {d}",
        "move 3 cm left, then 12.5 cm forward", "step 1/2: grasp #4 @ 90°", "1234567890",
        "pick up the 2nd apple", "café crème brûlée", "naïve façade coöperate", "Ærø Ørsted",
        "put the 🍎 in the 🥣", "把红色方块放进碗里", "赤いブロックをボウルに入れて", "положи красный блок в миску",
        "κάνε κλικ", "Straße", "İstanbul", "ǅemal", "ﬁnd the ﬂower", "ＰＩＣＫ ＵＰ the ｃｕｐ",
        "“Open” the drawer’s handle", "‘quoted’ and „low“", "pick &amp; place", "&lt;cup&gt; &quot;lid&quot;",
        "&amp;amp; double", "&#39;apostrophe&#39; &#x41;", "&nbsp;spaced&nbsp;", "a < b & c > d &amp; e",
        "&copy 2024 &notanentity; &", "tab\tseparated\tfields", "line\r\nbreaks\ranywhere\u2028too",
        "zero\u200bwidth", "soft\u00adhyphen", "bom\ufeffinside", "ctrl\x07char\x1fs", "nbsp\u00a0space",
        "c1 \x93quotes\x94 and \x85", "em—dash – en dash … ellipsis", "<|startoftext|> literal",
        "<|endoftext|>", "<start_of_text>", "snake_case_words and kebab-case-words",
        "ALLCAPS MixedCase camelCaseWord", "e.g. i.e. etc. U.S.A.", "$100 50% #1 ~tilde `back` ^caret",
        "x" * 300, " ".join(["word"] * 100), "put the red block in the bowl " * 8,
        "a" + "b" * 80, "🤖" * 50, "mojibake: cafÃ© crÃ¨me", "mojibake: â€œquotedâ€\x9d",
        "Ã\xa0 la carte", "emoji 👍🏽 with skin tone", "combining e\u0301 accent vs é",
        "Ångström unit Å", "ﬀ ﬃ ﬄ ligatures", "ｆｕｌｌ　ｗｉｄｔｈ　ｓｐａｃｅ", "ｶﾀｶﾅ halfwidth",
        "①②③ circled", "x² y³ superscripts", "½ ¼ fractions", "Ⅻ roman", "ℌ𝔢𝔩𝔩𝔬 math letters",
        "\u202aLTR embed\u202c", "\u2066isolate\u2069", "tag\U000e0041chars",
    ]
    return sorted(texts) + hard


def tokens_of(texts):
    ids = open_clip.tokenize(texts)
    cases = []
    for text, row in zip(texts, ids.tolist()):
        # ftfy-only: the ids would change if ftfy did not repair encodings.
        ftfy_only = ftfy.fix_text(text) != ftfy.fix_text(text, fix_encoding=False)
        cases.append({"text": text, "ids": row, "ftfy_only": ftfy_only})
    return cases


def scene(w, h, seed):
    """A smooth synthetic tabletop: gradient, table, blocks, an arm; compresses well."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w]
    base = np.stack([90 + 80 * x / w, 110 + 60 * y / h, 140 - 50 * x / w], -1)
    img = Image.fromarray(base.clip(0, 255).astype(np.uint8))
    d = ImageDraw.Draw(img)
    d.rectangle([0, int(h * 0.55), w, h], fill=(150, 110, 70))
    for _ in range(4):
        cx, cy, r = rng.integers(0, w), rng.integers(int(h * 0.55), h), rng.integers(5, max(6, w // 10))
        d.ellipse([cx - r, cy - r, cx + r, cy + r], fill=tuple(int(v) for v in rng.integers(0, 255, 3)))
    d.line([(w // 2, 0), (w // 3, h // 2), (w // 2, int(h * 0.7))], fill=(60, 60, 60), width=max(2, w // 40))
    return img


def write_png16_rgb(path, arr):
    """A 16-bit RGB PNG (PIL cannot write one)."""
    h, w, _ = arr.shape
    raw = b"".join(b"\x00" + arr[i].astype(">u2").tobytes() for i in range(h))
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 16, 2, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b"")
    with open(path, "wb") as f:
        f.write(png)


def make_images(folder):
    os.makedirs(folder, exist_ok=True)
    made = []
    def save(name, img, **kw):
        img.save(os.path.join(folder, name), **kw)
        made.append(name)
    save("bridge_640x480.jpg", scene(640, 480, 1), quality=90)
    save("portrait_240x320.png", scene(240, 320, 2))
    save("gray_300x200.png", scene(300, 200, 3).convert("L"))
    rgba = scene(320, 240, 4).convert("RGBA")
    alpha = np.fromfunction(lambda yy, xx: 128 + 127 * (xx / 320), (240, 320)).astype(np.uint8)
    rgba.putalpha(Image.fromarray(alpha))
    save("rgba_320x240.png", rgba)
    save("small_100x80.jpg", scene(100, 80, 5), quality=95)
    save("odd_301x225.png", scene(301, 225, 6))
    arr16 = (np.asarray(scene(200, 150, 7)).astype(np.uint32) * 257).astype(np.uint16)
    write_png16_rgb(os.path.join(folder, "rgb16_200x150.png"), arr16)
    made.append("rgb16_200x150.png")
    return made


def main():
    os.makedirs(OUT, exist_ok=True)
    texts = corpus()
    with open(os.path.join(OUT, "texts.json"), "w") as f:
        json.dump({"generated_by": "scripts/make_encoder_fixtures.py",
                   "versions": {"open_clip": open_clip.__version__, "ftfy": ftfy.__version__},
                   "cases": tokens_of(texts)}, f, ensure_ascii=False, indent=0)
    print(f"{len(texts)} texts")

    folder = os.path.join(OUT, "images")
    names = sorted(make_images(folder))  # the tests list the folder sorted
    transform = open_clip.image_transform(224, is_train=False)
    mean = torch.tensor(open_clip.OPENAI_DATASET_MEAN).view(3, 1, 1)
    std = torch.tensor(open_clip.OPENAI_DATASET_STD).view(3, 1, 1)
    pixels, inputs = {}, []
    for name in names:
        x = transform(Image.open(os.path.join(folder, name)))
        inputs.append(x)
        pixels[name] = ((x * std + mean) * 255).round().clamp(0, 255).to(torch.uint8).contiguous()
    save_file(pixels, os.path.join(OUT, "pixels.safetensors"),
              metadata={"generated_by": "scripts/make_encoder_fixtures.py", "images": json.dumps(names)})

    batch = torch.stack(inputs)
    for enc, args in ENCODERS.items():
        a = export_openclip.parse_args(args + ["--out", "unused"])
        model, _, _ = export_openclip.build_model(a, open_clip, torch)
        model.eval()
        with torch.no_grad():
            img = model.encode_image(batch, normalize=True)
            txt = model.encode_text(open_clip.tokenize(EMBED_TEXTS), normalize=True)
        save_file({"image": img.contiguous(), "text": txt.contiguous()},
                  os.path.join(OUT, f"embeddings-{enc}.safetensors"),
                  metadata={"generated_by": "scripts/make_encoder_fixtures.py",
                            "export_args": " ".join(args), "images": json.dumps(names),
                            "texts": json.dumps(EMBED_TEXTS)})
        print(f"{enc}: image {tuple(img.shape)}, text {tuple(txt.shape)}")


if __name__ == "__main__":
    main()
