"""Keyframe settings of the evaluation (the paper's Tables 1 and 2).

========== ============================================================================
name       keyframes of a 128-frame window
========== ============================================================================
random1    1 random frame
random5    5 distinct random frames (sorted)
random20   20 distinct random frames (sorted)
startend2  frames 0 and T-1 (K/2 first and K/2 last frames)
startend8  frames 0..3 and T-4..T-1
late5      5 distinct random frames among 32..T-1: the start left free, as users often leave
           it (the first-key-late setting; its locomotion rows are the
           ``keyframe_error_locomotion`` column)
========== ============================================================================

Random masks are drawn per window from ``numpy.random.default_rng(seed)``, so a
(setting, B, T, seed) always gives the same mask; Start/End masks do not depend on the seed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Optional

import numpy as np

from ..errors import NinbValueError
from ..guidance.registry import FRAME_METHODS, METHODS as REGISTERED_METHODS

__all__ = ["LOCOMOTION", "Setting", "SETTINGS", "SETTING_NAMES", "get_setting", "keyframe_mask", "METHODS", "METRICS", "default_methods"]

#: Methods of the protocol (``real`` = the ground-truth windows) and the metrics of results.json.
#: The protocol's rows: the real windows ("real", scored as they are) and every registered method.
METHODS: List[str] = ["real", *REGISTERED_METHODS]
def default_methods(pipe) -> List[str]:
    """The rows a protocol runs when none are named: every method, the motion-space baselines
    (``condmdi``, ``tst``) only where the pipeline's model folder holds their checkpoints."""
    have = getattr(pipe, "has_frame_model", None)
    return [m for m in METHODS if m not in FRAME_METHODS or (have is not None and have(m))]


#: contents whose windows make the locomotion subset (``keyframe_error_locomotion``): a content
#: name containing any of these
LOCOMOTION = ("walk", "run", "dash", "turn")

METRICS: List[str] = ["fid", "diversity", "multimodality", "accuracy_top1", "accuracy_top3", "keyframe_error",
                      "foot_skating_paper", "foot_skating_condmdi", "peak_jerk", "auj", "mpjpe"]


@dataclass(frozen=True)
class Setting:
    name: str
    kind: str  # "random" or "startend"
    k: int
    title: str
    lead: int = 0  # random keys only on frames >= lead (the start left free, as users often do)

    def mask(self, batch: int, frames: int = 128, seed: int = 0, valid: Optional[np.ndarray] = None) -> np.ndarray:
        """(batch, frames) bool keyframe mask.

        ``valid``: (batch,) real frame counts of windows whose tails are padded (a clip shorter than
        the window, its last frame repeated). Keys then fall on real frames only: a Start/End
        setting's end keys are the clip's last frames, random keys are drawn among its frames; a
        user never keys a pose the capture does not hold. Without it every frame is real.
        """
        if self.k > frames - self.lead or (self.kind == "startend" and self.k % 2):
            raise NinbValueError(f"setting {self.name}: K={self.k} does not fit {frames} frames")
        real = np.full(batch, frames, dtype=np.int64) if valid is None else np.asarray(valid, dtype=np.int64)
        if real.shape != (batch,) or (real > frames).any():
            raise NinbValueError(f"setting {self.name}: valid must hold {batch} frame counts <= {frames}")
        short = real < self.k + self.lead
        if short.any():
            raise NinbValueError(f"setting {self.name}: K={self.k} keys do not fit window(s) "
                                 f"{np.flatnonzero(short)[:5].tolist()} of {real[short][:5].tolist()} real frames")
        m = np.zeros((batch, frames), dtype=bool)
        if self.kind == "startend":
            h = self.k // 2
            m[:, :h] = True
            for b in range(batch):
                m[b, real[b] - h:real[b]] = True
            return m
        rng = np.random.default_rng(seed)
        for b in range(batch):
            m[b, self.lead + np.sort(rng.choice(int(real[b]) - self.lead, self.k, replace=False))] = True
        return m


SETTINGS: Dict[str, Setting] = {
    s.name: s
    for s in (
        Setting("random1", "random", 1, "Random K=1"),
        Setting("random5", "random", 5, "Random K=5"),
        Setting("random20", "random", 20, "Random K=20"),
        Setting("startend2", "startend", 2, "Start/End K=2"),
        Setting("startend8", "startend", 8, "Start/End K=8"),
        # last, so that the seeds of the others (derived from their index) stay as they were
        Setting("late5", "random", 5, "Random K=5, first key at frame >= 32", lead=32),
    )
}
SETTING_NAMES: List[str] = list(SETTINGS)


def get_setting(name: str) -> Setting:
    try:
        return SETTINGS[name]
    except KeyError:
        raise NinbValueError(f"unknown setting {name!r} (known: {', '.join(SETTING_NAMES)})") from None


def keyframe_mask(name: str, batch: int, frames: int = 128, seed: int = 0) -> np.ndarray:
    """The (batch, frames) bool keyframe mask of setting ``name``."""
    return get_setting(name).mask(batch, frames, seed)
