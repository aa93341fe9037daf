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
# On a fresh clone the two longest steps overlap: while pip installs torch (mostly a download),
# cargo builds every crate that does not need libtorch (`--keep-going` past torch-sys, whose
# build script fails without it; the output goes to a log).
prebuild=
if [ -z "${LIBTORCH:-}" ] && [ ! -e "$root/.libtorch/lib" ]; then
  log=$root/runs/demo-prebuild.log
  mkdir -p "$root/runs"
  echo "demo: building the crates that do not need libtorch while it installs (log: $log)" >&2
  # In a process group of its own (job control on for the one job), so that stopping it
  # stops the compilers it started too.
  set -m
  # LIBTORCH points nowhere, so torch-sys never reads a torch that pip is still unpacking.
  LIBTORCH="$root/.libtorch-not-yet" cargo build --release --locked -p vita-cli --keep-going >"$log" 2>&1 &
  prebuild=$!
  set +m
  trap 'kill -- -"$prebuild" 2>/dev/null || true' EXIT
fi
bash scripts/bootstrap.sh --export
if [ -n "$prebuild" ]; then
  wait "$prebuild" || true  # it fails at torch-sys by design; the build below finishes it
  trap - EXIT
fi
cargo build --release --locked -p vita-cli
exec "${CARGO_TARGET_DIR:-$root/target}/release/vita" demo "$@"
