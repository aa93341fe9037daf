#!/usr/bin/env bash
# The README's main command: the whole VITA protocol offline, on a fresh clone.
#   scripts/demo.sh                  # CLIP pretrained on the world's captions, synthetic world -> runs/demo/
#   scripts/demo.sh --encoder DIR    # the same protocol with any exported encoder
# Installs what is missing (scripts/bootstrap.sh --export: torch + open_clip in .venv),
# builds `vita` (release), then runs `vita demo` with the arguments given. A second run reuses
# every cache (venv, build, world, store, checkpoints) and only re-evaluates.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
bash scripts/bootstrap.sh --export
cargo build --release --locked -p vita-cli
exec "${CARGO_TARGET_DIR:-$root/target}/release/vita" demo "$@"
