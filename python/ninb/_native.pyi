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
