#!/usr/bin/env bash
# The seed study of docs/FINDINGS.md on a finished demo's store: VITA and CLIP-FT trained as the
# demo trains them (lr 3e-3 x 40 epochs) and VITA at the paper's budget (lr 1e-4 x 5 epochs),
# with training seeds 0, 1 and 2 (seed 0 of the demo budget is the demo's own checkpoints),
# then every checkpoint evaluated with the probes and the TTT ablation (sequential, reset,
# frozen), so a claim that rests on a difference between methods or modes has three seeds.
#   scripts/seed_study.sh [DEMO_DIR] [OUT_DIR] [ENCODER_DIR]
#   defaults: runs/demo, runs/seed-study, and the encoder the demo made in DEMO_DIR, else the
#   shipped encoders/vita-synth-clip
# Needs `scripts/demo.sh` to have run into DEMO_DIR. A rerun skips the checkpoints that are
# done. About 10 minutes on 2 CPU cores.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
demo=${1:-runs/demo}
out=${2:-runs/seed-study}
. "$root/scripts/study_common.sh"
study_setup seed_study "$demo" "${3:-}" "$demo/checkpoints/vita/config.json" "$demo/checkpoints/clip-ft/config.json"
mkdir -p "$out"

config() {  # FILE LR EPOCHS SEED: a training config as the demo writes it
    printf '{"train": {"lr": %s, "epochs": %s, "seed": %s}, "init_seed": %s}\n' "$2" "$3" "$4" "$4" > "$1.tmp"
    mv "$1.tmp" "$1"
}
train() {  # METHOD NAME CONFIG
    echo "==> $2"
    "$vita" train --method "$1" --store "$demo/store" --split train --val-split val \
        --config "$3" --out "$out/$2" --resume
}
lr=$(sed -n 's/.*"lr": *\([0-9.e-]*\).*/\1/p' "$demo/train_config.json")
epochs=$(sed -n 's/.*"epochs": *\([0-9]*\).*/\1/p' "$demo/train_config.json")
methods=(--method "vita-s0=$demo/checkpoints/vita" --method "clip-ft-s0=$demo/checkpoints/clip-ft")
for seed in 0 1 2; do
    config "$out/paper-s$seed.json" 0.0001 5 "$seed"
    train vita "paper-s$seed" "$out/paper-s$seed.json"
    if [ "$seed" != 0 ]; then
        config "$out/demo-s$seed.json" "$lr" "$epochs" "$seed"
        train vita "vita-s$seed" "$out/demo-s$seed.json"
        train clip-ft "clip-ft-s$seed" "$out/demo-s$seed.json"
        methods+=(--method "vita-s$seed=$out/vita-s$seed" --method "clip-ft-s$seed=$out/clip-ft-s$seed")
    fi
done
for seed in 0 1 2; do
    methods+=(--method "paper-s$seed=$out/paper-s$seed")
done

echo "==> evaluate"
"$vita" eval "${methods[@]}" --method clock \
    --encoder "$encoder" --store "$demo/store" --split test \
    --expert-dataset synth_test_id --probes --bootstrap-reps 1000 --seed 0 \
    --plot-trajectories 0 --out "$out/eval"
cat "$out/eval/probes_order.md" "$out/eval/ablation.md"
