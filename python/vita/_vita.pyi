"""Type stubs of the native module vita._vita (crates/vita-python)."""

from os import PathLike
from typing import Any, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

__version__: str
TORCH_VERSION: str

Frames = Union[npt.NDArray[np.uint8], Sequence[npt.NDArray[np.uint8]], Any]
"""RGB frames: ``[T, H, W, 3]`` or ``H x W x 3`` uint8, a list of them, or a uint8 torch tensor."""
Embeddings = Union[npt.NDArray[np.float32], Any]
"""float32 embeddings (a numpy array or a torch tensor), unit rows."""
Path = Union[str, PathLike]

class Encoder:
    """A frozen CLIP encoder exported by scripts/export_openclip.py (or shipped)."""

    @staticmethod
    def load(dir: Path, *, device: str = "cpu", precision: Optional[str] = None) -> Encoder:
        """Loads the encoder exported in ``dir`` on ``device`` (``cpu``, ``cuda``, ``cuda:N``)."""
    def encode_images(self, frames: Frames, *, batch: int = 32) -> npt.NDArray[np.float32]:
        """RGB frames → float32 ``[T, D]``, L2-normalized rows."""
    def encode_text(
        self, texts: Union[str, Sequence[str]]
    ) -> npt.NDArray[np.float32]:
        """A string → float32 ``[D]``; a list of strings → ``[B, D]``."""
    @property
    def embed_dim(self) -> int:
        """The width ``D`` of the embeddings."""
    @property
    def dir(self) -> str:
        """The folder it was loaded from."""
    @property
    def hash(self) -> str:
        """The hash of its ``encoder.json`` (a store's and a checkpoint's ``encoder_hash``)."""

class Method:
    """Any method behind one scoring path: a checkpoint of VITA, CLIP-FT or CLIP-GRU, or
    VLM-CL / VLM-RM / the clock by name."""

    @staticmethod
    def load(
        spec: Path, *, encoder: Union[Encoder, Path, None] = None, device: str = "cpu"
    ) -> Method:
        """A checkpoint folder (from ``vita train``) or ``vlm-cl`` / ``vlm-rm`` / ``clock``;
        ``encoder`` embeds frames and texts (a checkpoint's must be its own: checked)."""
    def score(
        self,
        frames: Optional[Frames] = None,
        *,
        embeddings: Optional[Embeddings] = None,
        task: Optional[str] = None,
        text_embedding: Optional[Embeddings] = None,
        mode: Optional[str] = None,
        inner_lr: Optional[float] = None,
        inner_steps: Optional[int] = None,
        window: Optional[int] = None,
        batch: int = 32,
    ) -> npt.NDArray[np.float64]:
        """Per-frame values ``[T]`` of one trajectory, as ``vita score`` gives them."""
    def start_episode(
        self,
        task: Optional[str] = None,
        *,
        text_embedding: Optional[Embeddings] = None,
        mode: Optional[str] = None,
        inner_lr: Optional[float] = None,
        inner_steps: Optional[int] = None,
        window: Optional[int] = None,
    ) -> Episode:
        """An episode scored frame by frame (closed-loop control), equal to ``score``."""
    def describe(self) -> str:
        """The method's description (config, training data, settings) as JSON."""
    @property
    def name(self) -> str:
        """``vita``, ``clip-ft``, ``clip-gru``, ``vlm-cl``, ``vlm-rm`` or ``clock``."""
    @property
    def encoder_dir(self) -> Optional[str]:
        """The folder of the encoder it embeds with, if it has one."""

class Episode:
    """One episode being scored frame by frame (``Method.start_episode``)."""

    def step(
        self, frame: Optional[Frames] = None, *, embedding: Optional[Embeddings] = None
    ) -> float:
        """The value of the next frame (an RGB ``H x W x 3`` frame or its ``[D]`` embedding)."""
    def reset(self) -> None:
        """Starts again from the first frame (same task and settings)."""
    @property
    def frames(self) -> int:
        """Frames scored so far."""
    @property
    def last_value(self) -> Optional[float]:
        """The value of the last frame (``None`` before the first)."""
    @property
    def mode(self) -> str:
        """The test-time mode it is scored in."""

def frame_files(folder: Path) -> list[str]:
    """The frames of a folder in the order ``vita score --frames`` takes them (natural order)."""

def voc(values: Sequence[float], *, variant: str = "spearman") -> float:
    """The value-order correlation of one trajectory's values."""

def binvoc(expert: Union[float, Sequence[float]], scripted: Union[float, Sequence[float]]) -> float:
    """1.0 if the expert dataset's VOC is above the scripted one's, else 0.0."""

def iqm(
    scores: Union[Sequence[float], Sequence[Sequence[float]], npt.NDArray[np.float64]],
    *,
    reps: int = 10_000,
    confidence: float = 0.95,
    seed: int = 0,
) -> Tuple[float, float, float]:
    """The IQM with its stratified bootstrap percentile interval: ``(iqm, lower, upper)``."""

def relabel_arrays(
    method: Method,
    ends: Sequence[bool],
    *,
    frames: Optional[Frames] = None,
    embeddings: Optional[Embeddings] = None,
    task: Optional[str] = None,
    tasks: Optional[Sequence[str]] = None,
    text_embedding: Optional[Embeddings] = None,
    reward: str = "value",
    mode: Optional[str] = None,
    inner_lr: Optional[float] = None,
    inner_steps: Optional[int] = None,
    window: Optional[int] = None,
    batch: int = 32,
) -> Tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], str]:
    """Per-step values, rewards and the provenance JSON of an in-memory dataset."""
