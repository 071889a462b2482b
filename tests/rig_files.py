"""The real rigs the rig tests read.

The CMU and Mixamo files come from the shared data (``../shared/data/other``, or ``NINB_DATA``):
their first frames are cut into a temporary folder once per run (the header as it is, ``Frames:``
set to the count kept), so tests see small files; the public rigs of ``rig_hierarchies.py`` (their
hierarchies only, sources and licences in ``tests/data/rigs/LICENSES.md``) are written beside them with
motion made here. Tests that read the shared files skip where the shared data is missing.
"""

from __future__ import annotations

import atexit
import shutil
import tempfile
from pathlib import Path

import pytest

from data_paths import OTHER
from rig_hierarchies import write_rigs

#: name in the tests -> (file in the shared data's other/, frames kept)
SHARED = {
    "cmu_01_01.bvh": ("cmu_01_01_fairmotion.bvh", 121),
    "cmu_131_01.bvh": ("cmu_131_01.bvh", 121),
    "mixamo.bvh": ("mixamo_bvh-python.bvh", 41),
}


def _cut(src: Path, dst: Path, n: int) -> None:
    head, motion = src.read_text().split("MOTION", 1)
    lines = motion.strip("\n").splitlines()
    frame_time = next(line for line in lines[:3] if line.strip().startswith("Frame Time"))
    data = [line for line in lines[2:] if line.strip()][:n]
    dst.write_text(head + "MOTION\nFrames: " + str(len(data)) + "\n" + frame_time.strip() + "\n" + "\n".join(data) + "\n")


def _build() -> Path:
    out = Path(tempfile.mkdtemp(prefix="ninb-rigs-"))
    atexit.register(shutil.rmtree, out, True)
    for name, (src, n) in SHARED.items():
        if (OTHER / src).is_file():
            _cut(OTHER / src, out / name, n)
    write_rigs(out)  # the public rigs' hierarchies, with motion made here (rig_hierarchies.py)
    return out


RIGS = _build()
needs_rigs = pytest.mark.skipif(not all((RIGS / n).is_file() for n in SHARED),
                                reason=f"the CMU and Mixamo rigs were not found under {OTHER}")
