#!/usr/bin/env bash
# The whole test suite, from a fresh clone: installs what is missing (scripts/bootstrap.sh),
# then rustfmt check, clippy with warnings as errors, the docs without warnings, and every
# test of the workspace (unit, integration, end-to-end under tests/, doctests, examples).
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
cargo test --workspace --all-features --locked
