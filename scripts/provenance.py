"""What the scripts' outputs record about where they were made: the project's version and the
machine; and how they write a JSON record (whole or not at all). Imported by
scripts/pretrain_clip.py, scripts/ship_encoder.py and scripts/metaworld/ (one copy of each)."""
import json
import os
import platform

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def project_version():
    """The project's version, as Cargo.toml's workspace gives it (what `vita --version` says)."""
    import tomllib
    with open(os.path.join(ROOT, "Cargo.toml"), "rb") as f:
        return tomllib.load(f)["workspace"]["package"]["version"]


def machine():
    """The CPU's model, core count and the vector flags a benchmark depends on."""
    model, flags = platform.processor() or platform.machine(), []
    try:
        with open("/proc/cpuinfo") as f:
            info = f.read()
        model = next(line.split(":", 1)[1].strip() for line in info.splitlines() if line.startswith("model name"))
        have = set(next(line for line in info.splitlines() if line.startswith("flags")).split(":", 1)[1].split())
        flags = [x for x in ("avx2", "avx512f", "avx512_bf16", "amx_tile") if x in have]
    except (OSError, StopIteration):
        pass
    return f"{model}, {os.cpu_count()} CPUs" + (f" ({', '.join(flags)})" if flags else "")


def write_json(path, value):
    """Writes `value` as indented JSON to `path` through a temporary file beside it and a rename."""
    tmp = f"{path}.tmp-{os.getpid()}"
    with open(tmp, "w") as f:
        json.dump(value, f, indent=2)
        f.write("\n")
    os.replace(tmp, path)
