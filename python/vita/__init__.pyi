"""Type stubs of the package vita."""

from typing import Any, Dict, Mapping, Optional

from . import metrics as metrics
from ._vita import Encoder as Encoder
from ._vita import Episode as Episode
from ._vita import Method as Method
from ._vita import frame_files as frame_files

__version__: str
TORCH_VERSION: str

def relabel(
    dataset: Mapping[str, Any],
    method: Method,
    *,
    task: Optional[str] = None,
    reward: str = "value",
    frames_key: str = "frames",
    embeddings_key: Optional[str] = None,
    **settings: Any,
) -> Dict[str, Any]: ...
def provenance(relabelled: Mapping[str, Any]) -> Dict[str, Any]: ...
