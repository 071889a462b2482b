"""Where the tests find the shared motion data.

``NINB_DATA`` wins; otherwise ``<repo>/../shared/data``, computed from this file's
location (never the working directory: CI runs pytest from inside ``tests/``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import List

import pytest

REPO = Path(__file__).resolve().parents[1]


def data_dir() -> Path:
    env = os.environ.get("NINB_DATA")
    return Path(env) if env else REPO.parent / "shared" / "data"


DATA = data_dir()
BANDAI_FIXTURES = DATA / "bandai" / "fixtures"
OTHER = DATA / "other"


def bandai_fixtures() -> List[Path]:
    return sorted(BANDAI_FIXTURES.glob("*.bvh")) if BANDAI_FIXTURES.is_dir() else []


def dataset2_fixtures() -> List[Path]:
    return [p for p in bandai_fixtures() if p.name.startswith("dataset-2_")]


def other_bvh() -> List[Path]:
    return sorted(OTHER.glob("*.bvh")) if OTHER.is_dir() else []


def cmu_fairmotion() -> Path:
    return OTHER / "cmu_01_01_fairmotion.bvh"


def all_fixtures() -> List[Path]:
    return bandai_fixtures() + other_bvh()


def fixture(name: str) -> Path:
    return BANDAI_FIXTURES / name


def is_bandai(path: Path) -> bool:
    return BANDAI_FIXTURES in Path(path).parents


def scale_for(path: Path) -> float:
    """Metres: Bandai files are centimetres; the CMU files are loaded in their own units."""
    return 0.01 if is_bandai(path) else 1.0


needs_data = pytest.mark.skipif(
    len(bandai_fixtures()) != 16 or len(other_bvh()) < 3, reason=f"BVH data not found under {DATA}"
)
