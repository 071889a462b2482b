"""Type stubs of the native module ``ninb._native`` (hand-written).

Arrays are numpy arrays; "f" means float32 or float64 (the output dtype
follows the input), C-contiguous.
"""

import numpy as np
from numpy.typing import NDArray

__version__: str

# --- kinematics (rotations, FK, SLERP, keyframe weights) ---

# --- metrics ---

# --- bvh ---
# A raw BVH dict: {"names": list[str], "parents": int32 (J,), "offsets": float64 (J, 3),
#   "channels": list[list[str]], "end_sites": list[None | tuple[float, float, float]],
#   "frame_time": float, "frames": float64 (T, C)}. Errors: ninb.errors.BvhError.
from typing import Any, Optional, Sequence, Tuple

def read_bvh(path: str) -> dict[str, Any]: ...
def read_bvh_bytes(data: bytes, name: str) -> dict[str, Any]: ...
def read_bvh_many(paths: Sequence[str]) -> list[dict[str, Any]]: ...
def read_bvh_many_bytes(items: Sequence[Tuple[str, bytes]]) -> list[dict[str, Any]]: ...
def write_bvh(path: str, raw: dict[str, Any], overwrite: bool = False) -> None: ...
def format_bvh(raw: dict[str, Any]) -> str: ...
