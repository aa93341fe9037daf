"""VITA (Ziakas & Russo, ICLR 2026) from Python: a zero-shot, language-conditioned value
function for robot videos, over the same Rust core as the ``vita`` command.

    import vita

    encoder = vita.Encoder.load("encoders/vita-synth-clip")
    method = vita.Method.load("runs/vita", encoder=encoder)       # or "vlm-cl", "vlm-rm"
    values = method.score(frames, task="put the red block in the bowl")  # numpy float64 [T]

    episode = method.start_episode("put the red block in the bowl")  # closed-loop control
    value = episode.step(frame)                                      # one frame at a time

    vita.metrics.voc(values); vita.metrics.iqm(scores)               # the paper's metrics
    relabelled = vita.relabel(dataset, method, task="...", reward="delta")  # offline RL

The Rust code runs with the GIL released; errors are ``ValueError`` (``OSError`` for files)
with the messages ``vita`` prints. The module links the libtorch of torch 2.13.0: importing
``vita`` imports that torch first (so both share one libtorch) and refuses another.
"""

from __future__ import annotations

import json as _json

TORCH_VERSION = "2.13.0"
"""The torch release whose libtorch the native module links (tch 0.26)."""


def _import_torch():
    try:
        import torch
    except ImportError as e:  # pragma: no cover - the package depends on torch
        raise ImportError(
            f"vita needs torch {TORCH_VERSION} (the libtorch its native module links) in this "
            f"environment: pip install torch=={TORCH_VERSION}"
        ) from e
    have = torch.__version__.split("+")[0]
    if have != TORCH_VERSION:
        raise ImportError(
            f"vita was built against torch {TORCH_VERSION}, but this process has torch "
            f"{torch.__version__} ({torch.__file__}); two libtorch builds cannot share one "
            f"process: install torch=={TORCH_VERSION}, or rebuild vita against this torch "
            "(scripts/bootstrap.sh --python)"
        )
    return torch


_import_torch()

try:  # after torch: the module binds to the libtorch torch loaded
    from . import _vita  # noqa: E402
except ImportError:
    import pathlib as _pathlib

    if any(_pathlib.Path(__file__).parent.glob("_vita*.so")):
        raise
    raise ImportError(
        f"vita's native module (_vita) is not beside {__file__}: this is the package's source "
        "folder, not an installed build. Build and install it with scripts/bootstrap.sh "
        "--python, and run Python from outside the repository's python/ folder (there the "
        "source folder shadows the installed package)"
    ) from None

if _vita.TORCH_VERSION.split("+")[0] != TORCH_VERSION:  # pragma: no cover - build mismatch
    raise ImportError(
        f"vita's native module was built against torch {_vita.TORCH_VERSION}, its Python "
        f"part expects {TORCH_VERSION}: rebuild it (scripts/bootstrap.sh --python)"
    )

from . import metrics  # noqa: E402
from ._vita import Encoder, Episode, Method, frame_files  # noqa: E402

__version__ = _vita.__version__
__all__ = ["Encoder", "Method", "Episode", "frame_files", "metrics", "relabel", "provenance",
           "TORCH_VERSION", "__version__"]

_SCORE_KEYS = ("mode", "inner_lr", "inner_steps", "window", "batch")


def relabel(dataset, method, *, task=None, reward="value", frames_key="frames",
            embeddings_key=None, **settings):
    """Offline-RL data with VITA's values as rewards, in memory: what ``vita relabel`` does
    to an ``.npz``, for a dict of numpy arrays in the D4RL layout (``observations``,
    ``actions``, ``rewards``, ``terminals`` and/or ``timeouts``, and per-step frames).

    The episodes end where ``terminals`` or ``timeouts`` is true. The frames are
    ``dataset[frames_key]`` (``[N, H, W, 3]`` uint8, embedded by the method's encoder), or
    image embeddings ``dataset[embeddings_key]`` (``[N, D]`` float32). The task is ``task``
    (one for all) or ``dataset["tasks"]`` (one string per step). ``reward`` is ``"value"``
    (``r_t = V_t``) or ``"delta"`` (``V_{t+1} - V_t``, 0 at an episode's last step);
    ``settings`` are ``mode``, ``inner_lr``, ``inner_steps``, ``window`` and ``batch``.

    Returns a new dict: every input array, ``rewards`` replaced (float32), the input's
    rewards kept as ``rewards_env`` (unless it already has one), ``values`` (float32) and
    ``vita_relabel`` (a JSON string saying how it was made). The input is not modified.
    """
    import numpy as np

    unknown = set(settings) - set(_SCORE_KEYS)
    if unknown:
        raise TypeError(f"relabel() got unexpected settings {sorted(unknown)}; "
                        f"expected some of {list(_SCORE_KEYS)}")
    if "terminals" not in dataset and "timeouts" not in dataset:
        raise ValueError("dataset: neither 'terminals' nor 'timeouts': without them the "
                         "episodes' ends are unknown")
    n = None
    ends = None
    for key in ("terminals", "timeouts"):
        if key in dataset:
            flags = np.asarray(dataset[key]).reshape(-1) != 0
            if ends is not None and len(flags) != len(ends):
                raise ValueError(f"dataset: '{key}' has {len(flags)} rows, 'terminals' {len(ends)}")
            ends = flags if ends is None else (ends | flags)
    n = len(ends)
    kwargs = dict(settings)
    if embeddings_key is not None:
        kwargs["embeddings"] = dataset[embeddings_key]
    else:
        if frames_key not in dataset:
            raise ValueError(f"dataset: no '{frames_key}' array (the per-step frames); give "
                             "frames_key= or embeddings_key=")
        kwargs["frames"] = dataset[frames_key]
    if task is not None:
        kwargs["task"] = task
    elif "tasks" in dataset:
        kwargs["tasks"] = [str(t) for t in np.asarray(dataset["tasks"]).reshape(-1)]
    values, rewards, provenance = _vita.relabel_arrays(method, ends.tolist(), reward=reward,
                                                       **kwargs)
    out = dict(dataset)
    if "rewards" in dataset and "rewards_env" not in dataset:
        out["rewards_env"] = np.asarray(dataset["rewards"])
    out["rewards"] = rewards
    out["values"] = values
    out["vita_relabel"] = provenance
    assert len(values) == n
    return out


def provenance(relabelled):
    """The ``vita_relabel`` record of a relabelled dataset (dict or ``.npz``) as a dict."""
    raw = relabelled["vita_relabel"]
    if hasattr(raw, "item"):
        raw = raw.item()
    return _json.loads(raw)
