#!/usr/bin/env bash
# The clock study of docs/FINDINGS.md on a finished demo's store: VITA meta-trained as the demo
# trains it (lr 3e-3 x 40 epochs) with each order augmentation, and at the paper's budget
# (lr 1e-4 x 5 epochs) without and with it, then every checkpoint evaluated with the probes.
#   scripts/order_study.sh [DEMO_DIR] [OUT_DIR] [ENCODER_DIR]
#   defaults: runs/demo, runs/order-study, and the encoder the demo made in DEMO_DIR, else the
#   shipped encoders/vita-synth-clip (give the one of `scripts/demo.sh --encoder DIR` as ENCODER_DIR)
# Needs `scripts/demo.sh` to have run into DEMO_DIR (its store and checkpoints/vita).
# A rerun skips the checkpoints that are done. About 7 minutes on 2 CPU cores.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
demo=${1:-runs/demo}
out=${2:-runs/order-study}
. "$root/scripts/study_common.sh"
study_setup order_study "$demo" "${3:-}" "$demo/checkpoints/vita/config.json"
mkdir -p "$out"
paper="$out/paper_config.json"
printf '{"train": {"lr": 0.0001, "epochs": 5, "seed": 0}, "init_seed": 0}\n' > "$paper.tmp"
mv "$paper.tmp" "$paper"

train() {  # NAME CONFIG [FLAGS...]
    local name=$1 config=$2
    shift 2
    echo "==> $name"
    "$vita" train --method vita --store "$demo/store" --split train --val-split val \
        --config "$config" --out "$out/$name" --resume "$@"
}
train demo-mixed "$demo/train_config.json" --order-augment mixed
train demo-reverse "$demo/train_config.json" --order-augment reverse
train demo-shuffle "$demo/train_config.json" --order-augment shuffle
train paper-none "$paper"
train paper-mixed "$paper" --order-augment mixed

echo "==> evaluate"
"$vita" eval --method "vita=$demo/checkpoints/vita" --method "vita-mixed=$out/demo-mixed" \
    --method "vita-reverse=$out/demo-reverse" --method "vita-shuffle=$out/demo-shuffle" \
    --method "paper=$out/paper-none" --method "paper-mixed=$out/paper-mixed" --method clock \
    --encoder "$encoder" --store "$demo/store" --split test \
    --expert-dataset synth_test_id --probes --bootstrap-reps 1000 --seed 0 \
    --plot-trajectories 0 --out "$out/eval"
cat "$out/eval/probes_order.md"
