#!/usr/bin/env bash
# The demo's VOC table with the image tower in another precision, beside fp32's.
#   scripts/demo_precision.sh [PRECISION] [OUT]      # default: int8 runs/precision
# 1. `vita demo --out OUT/fp32`: the in-house CLIP (exported in fp32, bf16 and int8), the world,
#    the fp32 store, training, evaluation.
# 2. `vita demo --encoder OUT/fp32/encoder-synth-clip --precision P --out OUT/P`: the same
#    encoder, world, seeds and settings; the store encoded in P, every method trained on it.
# 3. `vita eval` of OUT/fp32's checkpoints on OUT/P's store (OUT/cross-P): what the features'
#    difference alone does, without retraining.
# Then prints |VOC(P) - VOC(fp32)| per method and test dataset for 2 and 3, and the largest.
# Every step reuses what an earlier run of this script made.
set -euo pipefail
precision=${1:-int8}
out=${2:-runs/precision}
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
bash scripts/bootstrap.sh --export
cargo build --release --locked -p vita-cli
vita="${CARGO_TARGET_DIR:-$root/target}/release/vita"
python="${VITA_VENV:-$root/.venv}/bin/python"

"$vita" demo --out "$out/fp32"
"$vita" demo --encoder "$out/fp32/encoder-synth-clip" --precision "$precision" --out "$out/$precision"
ck="$out/fp32/checkpoints"
if [ ! -f "$out/cross-$precision/voc.csv" ]; then
  "$vita" eval --method "$ck/vita" --method "$ck/clip-ft" --method "$ck/clip-gru" \
    --method vlm-cl --method vlm-rm --method clock \
    --encoder "$out/fp32/encoder-synth-clip" --store "$out/$precision/store" \
    --split test --val-split val --expert-dataset synth_test_id --probes --sweep \
    --out "$out/cross-$precision"
fi

"$python" - "$out/fp32/eval/voc.csv" "$out/$precision/eval/voc.csv" "$out/cross-$precision/voc.csv" "$precision" <<'EOF'
import csv, sys
fp32, retrained, cross, precision = sys.argv[1:]
def read(path):  # (method, dataset) -> VOC
    lines = [line for line in open(path) if not line.startswith("#")]  # the provenance line
    return {(r["method"], r["dataset"]): float(r["voc"]) for r in csv.DictReader(lines)}
base, re_, cr = read(fp32), read(retrained), read(cross)
print(f"| method | dataset | VOC fp32 | VOC {precision} (retrained) | Δ | VOC {precision} (fp32 checkpoints) | Δ |")
print("|---|---|---:|---:|---:|---:|---:|")
worst = {"retrained": 0.0, "fp32 checkpoints": 0.0}
# A method or dataset missing from a table (or a NaN VOC) counts as over the bar.
unmatched = {"retrained": 0, "fp32 checkpoints": 0}
for k in sorted(base):
    b, r, c = base[k], re_.get(k, float("nan")), cr.get(k, float("nan"))
    for what, v in (("retrained", r), ("fp32 checkpoints", c)):
        d = abs(v - b)
        if d != d:
            unmatched[what] += 1
        else:
            worst[what] = max(worst[what], d)
    print(f"| {k[0]} | {k[1]} | {b:.4f} | {r:.4f} | {r - b:+.4f} | {c:.4f} | {c - b:+.4f} |")
for what, w in worst.items():
    ok = w <= 0.01 and unmatched[what] == 0
    missing = f", {unmatched[what]} rows missing or NaN" if unmatched[what] else ""
    print(f"largest |Δ VOC|, {precision} {what}: {w:.4f}{missing} (bar 0.01: {'within' if ok else 'over'})")
EOF
