"""Type stubs of the native module ``ninb._native`` (hand-written).

Arrays are numpy arrays; "f" means float32 or float64 (the output dtype
follows the input), C-contiguous.
"""

import numpy as np
from numpy.typing import NDArray
from typing import Optional, Sequence, Tuple

__version__: str

# --- kinematics (rotations, FK, SLERP, keyframe weights) ---
# Quaternions xyzw; matrices (row-major 9 values) act on column vectors.
# Errors: ninb.errors.ShapeError (shape/dtype), ninb.errors.NinbValueError
# (NaN/inf, bad parents or keyframes). Non-contiguous input is copied.

def rot_op(op: str, x: NDArray[np.floating], *, order: Optional[str] = None) -> NDArray[np.floating]:
    """x (..., in_width) f -> (..., out_width) f. ops: quat_normalize, quat_inverse,
    quat_to_matrix, matrix_to_quat, quat_to_6d, sixd_to_quat, matrix_to_6d,
    sixd_to_matrix, axis_angle_to_quat, quat_to_axis_angle, euler_to_quat,
    quat_to_euler (the Euler ops need order, e.g. "ZXY")."""
def fk_forward(
    local_rot: NDArray[np.floating], root_pos: NDArray[np.floating], offsets: NDArray[np.floating], parents: Sequence[int]
) -> Tuple[NDArray[np.floating], NDArray[np.floating]]:
    """local_rot (..., J, 4) f, root_pos (..., 3) same f, offsets (J, 3) f, parents (J,)
    -> (global_pos (..., J, 3), global_rot (..., J, 4))."""
def slerp_reference(
    key_frames: Sequence[Sequence[int]], key_rot: NDArray[np.floating], key_root: NDArray[np.floating], length: int
) -> Tuple[NDArray[np.floating], NDArray[np.floating]]:
    """key_frames (B, K), key_rot (B, K, J, 4) f, key_root (B, K, 3) f
    -> (rot (B, T, J, 4), root (B, T, 3))."""
def keyframe_weights(mask: NDArray[np.uint8], window: int, *, float32: bool = False) -> NDArray[np.floating]:
    """mask (..., T) uint8 -> weights (..., T) float64 (float32 if asked)."""

# --- metrics ---
# pos / gt_pos: (B, T, J, 3) f (same dtype); outputs follow that dtype.

def jerk(pos: NDArray[np.floating]) -> NDArray[np.floating]:
    """-> (B, T-3), T >= 4."""
def foot_skating(
    pos: NDArray[np.floating],
    feet: Sequence[int],
    *,
    fps: float,
    height_threshold: float,
    velocity_threshold: float,
    all_feet: bool,
    avg_window: Optional[int],
    up_axis: int,
) -> NDArray[np.floating]:
    """-> (B,) skating ratios, T >= 2."""
def keyframe_error(pos: NDArray[np.floating], gt_pos: NDArray[np.floating], mask: NDArray[np.uint8]) -> NDArray[np.floating]:
    """mask (B, T) uint8 -> (B,)."""
def keyframe_error_idx(pos: NDArray[np.floating], gt_pos: NDArray[np.floating], idx: NDArray[np.int64]) -> NDArray[np.floating]:
    """int64 frame indices, (K,) shared by the batch or (B, K) per sample (duplicates count
    once, range-checked) -> (B,); reads only the keyframe rows."""
def mpjpe(pos: NDArray[np.floating], gt_pos: NDArray[np.floating]) -> NDArray[np.floating]:
    """-> (B,)."""

# --- bvh ---
# Errors: ninb.errors.BvhError (.path, .line); a malformed RawBvh argument: ShapeError / NinbValueError.
from typing import Any, Optional, Sequence, Tuple, final

@final
class RawBvh:
    """A BVH file as written (read-only; ``ninb.io.raw.RawBvh`` is the public, editable one). The
    writers take any object with these fields."""
    names: list[str]
    parents: NDArray[np.int32]  # (J,), -1 for a ROOT
    offsets: NDArray[np.float64]  # (J, 3)
    channels: list[list[str]]
    end_sites: list[Optional[Tuple[float, float, float]]]
    frame_time: float
    frames: NDArray[np.float64]  # (T, C)

@final
class BvhMotion:
    """The arrays of a Motion (read-only; ``ninb.io.bvh`` wraps them)."""
    names: list[str]
    parents: NDArray[np.int32]
    offsets: NDArray[np.float64]
    end_sites: list[Optional[NDArray[np.float64]]]
    channels: list[list[str]]
    prefix: list[Tuple[str, NDArray[np.float64], list[str]]]  # the nodes above the first joint
    root_offset: NDArray[np.float64]
    local_rot: NDArray[np.float64]  # (T, J, 4)
    root_pos: NDArray[np.float64]  # (T, 3)
    euler_alt: Optional[NDArray[np.bool_]]  # (T, J)
    fps: float
    scale: float

def read_bvh(source: str | bytes, *, name: Optional[str] = None) -> RawBvh:
    """A path, or BVH bytes named ``name`` in errors."""
def read_bvh_many(sources: Sequence[str | Tuple[str, bytes]]) -> list[RawBvh]:
    """Paths or (name, bytes) pairs, parsed in parallel."""
def write_bvh(path: str, raw: Any, *, overwrite: bool = False) -> None: ...
def format_bvh(raw: Any) -> str: ...
def bvh_motion(source: str | bytes, scale: float, *, name: Optional[str] = None) -> BvhMotion: ...
def bvh_motion_many(paths: Sequence[str], scale: float, *, threads: Optional[int] = None) -> list[BvhMotion]: ...
def bvh_motion_from_raw(raw: Any, scale: float, *, file: str) -> BvhMotion: ...
