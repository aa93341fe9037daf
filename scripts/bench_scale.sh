#!/usr/bin/env bash
# The scale benchmark: a feature store of BridgeData V2's size (~60,000 trajectories, ~2.3M
# frames; random unit features in the real format, written by vita-store's `random_store`
# example as 8 parts), then `vita store merge` of the 8 parts, `vita store check`,
# `vita train` for one epoch and `vita eval` on 10,000 trajectories, each with its wall time
# and peak RSS (GNU time), beside the merged store's size on disk.
#
#   scripts/bench_scale.sh [--trajectories 60000] [--eval 10000] [--out runs/bench-scale]
#
# Prints a markdown table and writes it to OUT/bench_scale.md with the CPU's model and flags.
# Needs ~2x the store's size free on disk (the parts and the merged store; ~10 GB at full size).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
n=60000 n_eval=10000 out=runs/bench-scale
while [ $# -gt 0 ]; do
  case "$1" in
    --trajectories) n=$2; shift 2 ;;
    --eval) n_eval=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    -h|--help) sed -n '2,11p' "$0"; exit 0 ;;
    *) echo "bench_scale.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done
[ -x /usr/bin/time ] || { echo "bench_scale.sh: needs GNU time (/usr/bin/time; Debian: apt install time)" >&2; exit 1; }
cargo build --release --locked -p vita-cli >&2
cargo build --release --locked -p vita-store --example random_store >&2
target="${CARGO_TARGET_DIR:-$root/target}/release"
vita="$target/vita" writer="$target/examples/random_store"
rm -rf "$out"
mkdir -p "$out"
rows=()
# run LABEL CMD...: wall seconds and peak RSS of CMD, one table row.
run() {
  local label=$1; shift
  local log
  log="$out/$(echo "$label" | tr -c 'a-zA-Z0-9\n' '-' | tr -s '-').log"
  /usr/bin/time -f "%e %M" -o "$out/time.txt" "$@" >"$log" 2>&1 ||
    { echo "bench_scale.sh: $label failed; see $log" >&2; tail -5 "$log" >&2; exit 1; }
  read -r secs kb <"$out/time.txt"
  rows+=("| $label | $secs | $((kb / 1024)) |")
  echo "bench_scale.sh: $label: $secs s, peak RSS $((kb / 1024)) MiB" >&2
}

start=$(date +%s)
for i in 0 1 2 3 4 5 6 7; do
  "$writer" --out "$out/part-$i" --trajectories "$n" --shard "$i/8" --dataset bridge-size >/dev/null 2>&1 &
done
wait
rows+=("| write 8 parts (random_store, in parallel) | $(($(date +%s) - start)) | |")
run "store merge (8 parts)" "$vita" store merge --out "$out/store" "$out"/part-{0..7}
rm -rf "$out"/part-{0..7}
run "store check" "$vita" store check "$out/store"
"$writer" --out "$out/test" --trajectories "$n_eval" --seed 1 --dataset held-out >/dev/null 2>&1
run "train, 1 epoch (vita, fused)" "$vita" train --store "$out/store" --out "$out/ckpt" --epochs 1
run "eval, $n_eval trajectories" "$vita" eval --method "$out/ckpt" --store "$out/test" --out "$out/eval" --no-ablation

frames=$(python3 -c "import json,sys; print(sum(json.loads(l)['frames'] for l in open(sys.argv[1])))" "$out/store/manifest.jsonl")
size_mib=$(($(du -sb "$out/store" | cut -f1) / 1024 / 1024))
read -r steps windows < <(python3 -c "
import json, sys
lines = [json.loads(l) for l in open(sys.argv[1])]
steps = [l for l in lines if 'windows' in l]
print(len(steps), sum(l['windows'] for l in steps))" "$out/ckpt/train_log.jsonl")
cpu=$(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //')
flags=$(grep -m1 '^flags' /proc/cpuinfo | tr ' ' '\n' | grep -xE 'avx2|fma|avx512f|avx512_bf16|amx_bf16|amx_int8|amx_tile' | tr '\n' ' ')
{
  echo "Scale benchmark, $(date -u +%Y-%m-%d), $(nproc) CPUs: $cpu (flags: ${flags:-none of avx2/avx512/amx}); vita $("$vita" --version | cut -d' ' -f2)."
  echo "Store: $n trajectories, $frames frames, $size_mib MiB on disk (random unit features, D = 512, f32). Training: $steps optimizer steps, $windows windows (the train row's time includes loading the store)."
  echo
  echo "| step | seconds | peak RSS (MiB) |"
  echo "|---|---:|---:|"
  printf '%s\n' "${rows[@]}"
} | tee "$out/bench_scale.md"
