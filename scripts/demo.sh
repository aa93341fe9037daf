#!/usr/bin/env bash
# The README's main command: the whole VITA protocol offline, on a fresh clone.
#   scripts/demo.sh                  # the shipped in-house CLIP (encoders/vita-synth-clip, its
#                                    #   sha256 checked), synthetic world -> runs/demo/
#   scripts/demo.sh --pretrain       # pretrain the quick CLIP on the world's captions here instead
#   scripts/demo.sh --encoder DIR    # the same protocol with any exported encoder
# Installs what is missing (scripts/bootstrap.sh --export: torch + open_clip in .venv),
# builds `vita` (release), then runs `vita demo` with the arguments given. A second run reuses
# every cache (venv, build, world, store, checkpoints) and only re-evaluates.
#   scripts/demo.sh --world metaworld [ARGS]   # VITA zero-shot on Meta-World MT10 instead:
#     installs Meta-World, MuJoCo and d3rlpy too (bootstrap --metaworld), then runs
#     scripts/metaworld/evidence.py ARGS (default --out runs/mt10-evidence --size quick)
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
world=synth
case "${1:-}" in
  --world=*) world=${1#--world=}; shift ;;
  --world) world=${2:-}; shift $(($# > 1 ? 2 : 1)) ;;
esac
# The synthetic world's encoder: the shipped one unless --pretrain or --encoder says otherwise.
shipped=$root/encoders/vita-synth-clip
pretrain=
args=()
for a in "$@"; do
  if [ "$a" = --pretrain ]; then pretrain=1; else args+=("$a"); fi
done
set -- ${args[@]+"${args[@]}"}
case "$world" in
  synth) python_side=--export ;;
  metaworld) python_side=--metaworld ;;
  *) echo "demo: --world '$world': synth (the default, \`vita demo\`) or metaworld (scripts/metaworld/evidence.py)" >&2; exit 2 ;;
esac
run_demo() {
  local vita="${CARGO_TARGET_DIR:-$root/target}/release/vita"
  if [ "$world" = metaworld ]; then
    local venv=${VITA_VENV:-$root/.venv}
    case " $* " in *" --out "*|*" --out="*) ;; *) set -- --out "$root/runs/mt10-evidence" "$@" ;; esac
    exec "$venv/bin/python" "$root/scripts/metaworld/evidence.py" --vita "$vita" "$@"
  fi
  case " $* " in
    *" --encoder "*|*" --encoder="*) ;;
    *) if [ -z "$pretrain" ] && [ -e "$shipped/SHA256SUMS" ]; then
         if ! (cd "$shipped" && sha256sum --quiet --strict -c SHA256SUMS >/dev/null 2>&1); then
           echo "demo: $shipped fails its sha256 check (SHA256SUMS): a partial checkout or an edited file;" \
             "restore it with 'git checkout -- encoders/vita-synth-clip', or run with --pretrain to train one here" >&2
           exit 1
         fi
         set -- --encoder "$shipped" "$@"
       elif [ -z "$pretrain" ]; then
         echo "demo: no shipped encoder at $shipped; pretraining the quick one here (as --pretrain)" >&2
       fi ;;
  esac
  exec "$vita" demo "$@"
}
if [ -n "${LIBTORCH:-}" ] || [ -e "$root/.libtorch/lib" ]; then
  bash scripts/bootstrap.sh "$python_side"
  cargo build --release --locked -p vita-cli
  run_demo "$@"
fi

# A fresh clone: the download and the build overlap. While torch installs, cargo builds
# every crate that does not need libtorch (`--keep-going` past torch-sys, whose build script
# fails without it); once torch is in place, that build is stopped and the whole one runs
# while open_clip and the rest install. Both builds log to runs/.
log=$root/runs/demo-prebuild.log
mkdir -p "$root/runs"
build=
stop_build() {
  if [ -n "$build" ]; then
    kill -- -"$build" 2>/dev/null || true
    wait "$build" 2>/dev/null || true
    build=
  fi
}
trap stop_build EXIT
# Each build runs in a process group of its own (job control on for the one job), so that
# stopping it stops the compilers it started too.
background() {
  set -m
  "$@" &
  build=$!
  set +m
}
echo "demo: building the crates that do not need libtorch while it installs (log: $log)" >&2
# LIBTORCH points nowhere, so torch-sys never reads a torch that is still being unpacked.
background env LIBTORCH="$root/.libtorch-not-yet" cargo build --release --locked -p vita-cli --keep-going >"$log" 2>&1
bash scripts/bootstrap.sh
stop_build  # what it finished stays built; a crate cut off mid-compile is redone below
log=$root/runs/demo-build.log
echo "demo: building vita (log: $log) while the rest of the Python side installs" >&2
background cargo build --release --locked -p vita-cli >"$log" 2>&1
bash scripts/bootstrap.sh "$python_side"
if kill -0 "$build" 2>/dev/null; then
  echo "demo: waiting for the build (follow it with: tail -f $log)" >&2
fi
rc=0
wait "$build" || rc=$?
build=
trap - EXIT
if [ "$rc" != 0 ]; then
  tail -n 40 "$log" >&2
  echo "demo: the build failed (rc $rc); the whole log is $log" >&2
  exit "$rc"
fi
echo "demo: built $(grep -c '^ *Compiling' "$log") crates after torch was in place" >&2
run_demo "$@"
