"""What the scripts' outputs record about where they were made: the project's version and the
machine. Imported by scripts/pretrain_clip.py and scripts/metaworld/ (one copy of each)."""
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
