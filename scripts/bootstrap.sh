#!/usr/bin/env bash
# Installs what the build needs, once; a rerun that finds everything in place does nothing.
#
#   scripts/bootstrap.sh            libtorch 2.13.0 (from the PyPI torch wheel) in .venv/
#   scripts/bootstrap.sh --export   also open_clip, for scripts/export_openclip.py
#   scripts/bootstrap.sh --tools    also the Python reference tools (scipy, rliable, open_clip)
#                                   used by the fixture generators and the benchmarks
#   scripts/bootstrap.sh --metaworld  also Meta-World, MuJoCo and d3rlpy (scripts/metaworld/)
#   scripts/bootstrap.sh --python   also the Python package `vita` (python/): its wheel built
#                                   with maturin against the venv's torch and installed there
#                                   (VITA_PYTHON_PROFILE=dev builds it unoptimized, for tests)
#
# A user who already has libtorch 2.13 sets LIBTORCH=/path/to/libtorch: then nothing is
# downloaded for the build. VITA_VENV moves the virtual environment (default: .venv).
# Packages are installed with uv (pinned, installed into the venv by pip); VITA_PIP=pip
# installs them with pip instead.
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
venv=${VITA_VENV:-$root/.venv}
want_tools=0
want_export=0
want_metaworld=0
want_python=0
for arg in "$@"; do
  case "$arg" in
    --tools) want_tools=1; want_export=1 ;;
    --export) want_export=1 ;;
    --metaworld) want_metaworld=1; want_export=1 ;;
    --python) want_python=1 ;;
    -h|--help) sed -n '2,16p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "bootstrap: unknown argument '$arg' (expected --export, --tools, --metaworld or --python)" >&2; exit 1 ;;
  esac
done

say() { echo "bootstrap: $*" >&2; }

# `stamp NAME FILE...`: the hash of the requirement files, so a changed pin reinstalls.
stamp() { cat "${@:2}" | sha256sum | cut -d' ' -f1; }

ensure_venv() {
  if [ ! -x "$venv/bin/python" ]; then
    command -v python3 >/dev/null || { say "python3 is needed to install libtorch from PyPI (or set LIBTORCH)"; exit 1; }
    say "creating the virtual environment $venv"
    python3 -m venv "$venv"
  fi
}

# `pip_install NAME FILE [pip args...]`: installs FILE unless its stamp is current.
pip_install() {
  local name=$1 file=$2; shift 2
  local want have=""
  want=$(stamp "$name" "$file" "$root/scripts/requirements-torch.txt")
  [ -f "$venv/.vita-$name" ] && have=$(cat "$venv/.vita-$name")
  if [ "$want" = "$have" ]; then
    return 0
  fi
  say "installing $(grep -v '^#' "$file" | tr '\n' ' ')into $venv (the first time takes a minute or a few)"
  if ensure_uv; then
    "$venv/bin/uv" pip install --quiet --python "$venv/bin/python" -r "$file" "$@"
  else
    # --no-compile: Python byte-compiles a module when it is first imported; compiling all of
    # torch and transformers (5,300 files) up front took ~35 s of a core here, beside the build.
    "$venv/bin/python" -m pip install --quiet --no-compile -r "$file" "$@"
  fi
  echo "$want" > "$venv/.vita-$name"
}

# The installs go through uv (from PyPI, pinned) where it installs: the same packages as pip
# resolves, fetched in parallel: torch and its NVIDIA libraries (5 GB) took 23 s instead of
# pip's 148 s on a fresh clone here. VITA_PIP=pip keeps pip; without uv, pip it is.
UV_VERSION=0.13.15
ensure_uv() {
  [ "${VITA_PIP:-uv}" = pip ] && return 1
  [ -x "$venv/bin/uv" ] && [ "$("$venv/bin/uv" --version 2>/dev/null | cut -d' ' -f2)" = "$UV_VERSION" ] && return 0
  if "$venv/bin/python" -m pip install --quiet --no-compile "uv==$UV_VERSION" >/dev/null 2>&1; then
    return 0
  fi
  say "uv $UV_VERSION did not install; installing with pip instead"
  VITA_PIP=pip
  return 1
}

if [ -n "${LIBTORCH:-}" ]; then
  if [ ! -e "$LIBTORCH/lib/libtorch_cpu.so" ] && [ ! -e "$LIBTORCH/lib/libtorch_cpu.dylib" ]; then
    say "LIBTORCH=$LIBTORCH has no lib/libtorch_cpu.so; point it at a libtorch 2.13 folder or unset it"
    exit 1
  fi
  say "using LIBTORCH=$LIBTORCH (nothing downloaded for the build)"
else
  ensure_venv
  pip_install torch "$root/scripts/requirements-torch.txt"
  # Where torch is, without importing it (an import takes ~5 s of a core; this 0.05 s).
  torch_dir=$("$venv/bin/python" -c 'import importlib.util, os; print(os.path.dirname(importlib.util.find_spec("torch").origin))')
  # .cargo/config.toml points LIBTORCH at this link, so plain `cargo build` works.
  if [ "$(readlink "$root/.libtorch" 2>/dev/null)" != "$torch_dir" ]; then
    ln -sfn "$torch_dir" "$root/.libtorch"
  fi
fi

# Both need the venv's torch even when the build uses a LIBTORCH of the user's.
if [ "$want_export" = 1 ]; then
  ensure_venv
  pip_install torch "$root/scripts/requirements-torch.txt"
  pip_install export "$root/scripts/requirements-export.txt" -c "$root/scripts/requirements-torch.txt"
fi
if [ "$want_tools" = 1 ]; then
  pip_install tools "$root/scripts/requirements-tools.txt" -c "$root/scripts/requirements-torch.txt"
fi
if [ "$want_metaworld" = 1 ]; then
  pip_install metaworld "$root/scripts/requirements-metaworld.txt" -c "$root/scripts/requirements-torch.txt"
  # MuJoCo renders headless through Mesa's EGL (MUJOCO_GL=egl). On Debian/Ubuntu as root it
  # is installed where missing; elsewhere this says what to install.
  if command -v dpkg-query >/dev/null; then
    missing=()
    for pkg in libegl-mesa0 libgl1-mesa-dri; do
      dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "ok installed" || missing+=("$pkg")
    done
    if [ "${#missing[@]}" -gt 0 ]; then
      if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
        echo "bootstrap: installing ${missing[*]} (Mesa's EGL, for MuJoCo's headless rendering)" >&2
        { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}"; } >&2 ||
          echo "bootstrap: could not install ${missing[*]}; Meta-World cannot render without them" >&2
      else
        echo "bootstrap: Meta-World renders through Mesa's EGL: install ${missing[*]} (sudo apt-get install ${missing[*]})" >&2
      fi
    fi
  fi
fi

# The Python package: the native module (crates/vita-python) links the libtorch of the venv's
# torch (never another LIBTORCH: `import vita` shares one libtorch with `import torch`). Cargo
# rebuilds only what changed; the wheel is reinstalled every time (a tenth of a second).
if [ "$want_python" = 1 ]; then
  ensure_venv
  pip_install torch "$root/scripts/requirements-torch.txt"
  pip_install python "$root/scripts/requirements-python.txt" -c "$root/scripts/requirements-torch.txt"
  torch_dir=$("$venv/bin/python" -c 'import importlib.util, os; print(os.path.dirname(importlib.util.find_spec("torch").origin))')
  profile=${VITA_PYTHON_PROFILE:-release}
  say "building the Python module vita ($profile) against $torch_dir"
  wheels=$(mktemp -d)
  trap 'rm -rf "$wheels"' EXIT
  # --compatibility linux: the module links libtorch from the venv, so no manylinux tag (and
  # no auditwheel copying libtorch into the wheel).
  (cd "$root/python" && LIBTORCH="$torch_dir" PYO3_PYTHON="$venv/bin/python" "$venv/bin/maturin" \
    build --profile "$profile" --locked --interpreter "$venv/bin/python" \
    --compatibility linux --auditwheel skip --out "$wheels" >&2)
  if ensure_uv; then
    "$venv/bin/uv" pip install --quiet --python "$venv/bin/python" --no-deps --reinstall "$wheels"/vita-*.whl
  else
    "$venv/bin/python" -m pip install --quiet --no-deps --force-reinstall "$wheels"/vita-*.whl
  fi
  say "installed: $("$venv/bin/python" -c 'import vita; print("vita", vita.__version__, "at", vita.__file__)')"
fi
