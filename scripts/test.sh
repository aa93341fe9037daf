#!/usr/bin/env bash
# The whole test suite, from a fresh clone: installs what is missing (scripts/bootstrap.sh),
# then rustfmt check, clippy with warnings as errors, the docs without warnings, every test of
# the workspace (unit, integration, end-to-end under tests/, doctests, examples), and the
# Python package: its wheel built against the venv's torch and installed there
# (scripts/bootstrap.sh --python), then its tests and examples (python/tests, pytest). The
# last line counts both.
#
# Under CI (CI=true) the venv and cargo's target folder live in a cache outside the clone
# (${VITA_CACHE:-~/.cache/vita}), so a second run in a new clone reinstalls and rebuilds nothing.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"

if [ -n "${CI:-}" ] && [ -z "${LIBTORCH:-}" ]; then
  cache=${VITA_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/vita}
  export VITA_VENV=${VITA_VENV:-$cache/venv}
  export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-$cache/target}
fi
# --export: the encoder tests export their test encoders with open_clip; --metaworld: the
# MT10 experiment's tiny run (Meta-World, MuJoCo, d3rlpy).
bash scripts/bootstrap.sh --export --metaworld
venv=${VITA_VENV:-$root/.venv}
# pyo3's build script asks this interpreter for its configuration (the one the module is for).
export PYO3_PYTHON=${PYO3_PYTHON:-$venv/bin/python}
if [ -z "${LIBTORCH:-}" ]; then
  # A fixed path (not this clone's .libtorch link), so cached builds of torch-sys stay valid.
  LIBTORCH=$(cd "$root/.libtorch" && pwd -P)
  export LIBTORCH
fi

echo "== cargo fmt --check" >&2
cargo fmt --all -- --check
echo "== cargo clippy -D warnings" >&2
cargo clippy --workspace --all-targets --all-features --locked -- -D warnings
echo "== cargo doc (warnings, broken intra-doc links included, are errors)" >&2
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --all-features --locked
echo "== cargo test" >&2
log=$(mktemp)
trap 'rm -f "$log"' EXIT
cargo test --workspace --all-features --locked 2>&1 | tee "$log"
rust=$(grep -Eo '^test result: ok\. [0-9]+ passed' "$log" | awk '{n += $4} END {print n + 0}')
echo "== the Python package: build (unoptimized) and install into $venv, then pytest python/tests" >&2
VITA_PYTHON_PROFILE=dev bash scripts/bootstrap.sh --python
"$venv/bin/python" -m pytest -q -p no:cacheprovider python/tests 2>&1 | tee "$log"
python=$(grep -Eo '[0-9]+ passed' "$log" | tail -1 | cut -d' ' -f1)
echo "== all tests passed: $rust Rust tests and ${python:-0} Python tests"
