#!/usr/bin/env bash
# Peak memory of `vita relabel` on one long episode: a D4RL-style .npz of one episode of
# 20,000 frames of 96 x 128 pixels (frames [N, 96, 128, 3] uint8, 737 MB of them, stored
# uncompressed as np.savez does), relabelled with VLM-CL through an encoder (default: the
# shipped encoders/vita-synth-clip), once with the frames copied to the output and once with
# --drop frames. Wall time and peak RSS from GNU time, with the CPU's model and flags.
#
#   scripts/bench_relabel_memory.sh [--frames 20000] [--encoder DIR] [--out runs/bench-relabel]
#
# The goal (issue 35): peak RSS <= 1 GB whatever the episode's length, since frames are read,
# preprocessed and encoded one --batch at a time.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
frames=20000 encoder=encoders/vita-synth-clip out=runs/bench-relabel
while [ $# -gt 0 ]; do
  case "$1" in
    --frames) frames=$2; shift 2 ;;
    --encoder) encoder=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    -h|--help) sed -n '2,11p' "$0"; exit 0 ;;
    *) echo "bench_relabel_memory.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done
[ -x /usr/bin/time ] || { echo "bench_relabel_memory.sh: needs GNU time (/usr/bin/time; Debian: apt install time)" >&2; exit 1; }
python=${VITA_VENV:-$root/.venv}/bin/python
cargo build --release --locked -p vita-cli >&2
vita="${CARGO_TARGET_DIR:-$root/target}/release/vita"
mkdir -p "$out"
data="$out/episode$frames.npz"
if [ ! -f "$data" ]; then
  # Written in slices of 1,000 frames, so the generator itself stays small.
  "$python" - "$data" "$frames" <<'EOF'
import sys, zipfile, numpy as np
path, n = sys.argv[1], int(sys.argv[2])
h, w = 96, 128
def npy_header(descr, shape):
    header = "{'descr': '%s', 'fortran_order': False, 'shape': %s, }" % (descr, repr(tuple(shape)))
    header += " " * ((64 - (10 + len(header) + 1) % 64) % 64) + "\n"
    return b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header.encode()
with zipfile.ZipFile(path + ".tmp", "w", zipfile.ZIP_STORED, allowZip64=True) as z:
    for name, arr in [("rewards", np.zeros(n, np.float32)),
                      ("terminals", np.eye(1, n, n - 1, dtype=bool)[0]),
                      ("observations", np.zeros((n, 4), np.float32)),
                      ("actions", np.zeros((n, 2), np.float32))]:
        z.writestr(name + ".npy", npy_header(np.lib.format.dtype_to_descr(arr.dtype), arr.shape) + arr.tobytes())
    with z.open("frames.npy", "w", force_zip64=True) as f:
        f.write(npy_header("|u1", (n, h, w, 3)))
        rng = np.random.default_rng(0)
        for start in range(0, n, 1000):
            k = min(1000, n - start)
            t = np.arange(start, start + k)[:, None, None, None]
            x = np.arange(w)[None, None, :, None]
            frame = ((x + t // 10) % 256).astype(np.uint8) * np.ones((k, h, w, 3), np.uint8)
            f.write(frame.tobytes())
import os; os.replace(path + ".tmp", path)
EOF
fi
rows=()
run() {
  local label=$1; shift
  rm -f "$out/out.npz"
  /usr/bin/time -f "%e %M" -o "$out/time.txt" "$@" >"$out/run.log" 2>&1 ||
    { echo "bench_relabel_memory.sh: $label failed; see $out/run.log" >&2; tail -5 "$out/run.log" >&2; exit 1; }
  read -r secs kb <"$out/time.txt"
  rows+=("| $label | $secs | $((kb / 1024)) |")
}
common=(relabel --input "$data" --out "$out/out.npz" --method vlm-cl --encoder "$encoder" --task "open the drawer")
run "relabel, frames copied to the output" "$vita" "${common[@]}"
run "relabel --drop frames" "$vita" "${common[@]}" --drop frames
rm -f "$out/out.npz"
{
  echo "vita relabel of one episode of $frames frames of 96 x 128 ($(du -h "$data" | cut -f1) npz), encoder $encoder, $(date -u +%F)"
  echo "CPU: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ //'), $(nproc) cores; flags: $(grep -m1 flags /proc/cpuinfo | tr ' ' '\n' | grep -E '^(avx2|avx512f|avx512_bf16|amx_tile)$' | tr '\n' ' ')"
  echo
  echo "| run | wall s | peak RSS MiB |"
  echo "|---|---:|---:|"
  printf '%s\n' "${rows[@]}"
} | tee "$out/bench_relabel_memory.md"
