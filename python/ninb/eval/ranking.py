"""How a results table ranks its rows: each column's rule, the key a row is ranked by, the two
leaders of a column, and the marks a table shows.

Rules (:data:`RULES`):

======== ==========================================================================================
``min``  lowest is best (FID, keyframe error, foot skating, AUJ, MPJPE)
``min0`` lowest is best, a value below 0 counting as 0 (KID: an unbiased estimate of MMD² >= 0, so a
         negative KID is the estimate's noise around 0, never better than 0)
``max``  highest is best (content accuracy)
``real`` closest to the ``real`` row of the same windows, ``|value - real|`` (Diversity, Peak jerk,
         Mean jerk, Multimodality): a jittery or over-smooth row is not better for being extreme;
         without a ``real`` value the column is not ranked
``one``  closest to 1, ``|value - 1|`` (Jerk/real, Spread)
``none`` not ranked (KID std)
======== ==========================================================================================

Rows are ranked only against rows measured on the same windows (one table per window set,
:mod:`ninb.eval.merge`). The marks (:func:`marks`): **bold** for the best row where the paired
95 % interval of the runner-up's key minus the best's excludes 0 (:mod:`ninb.eval.paired`);
_italic_ for the runner-up of a bold row, and for the two leaders where that interval includes 0
or where no paired interval was computed. A column with one ranked row has no marks.
"""

from __future__ import annotations

import math
from typing import Dict, List, Mapping, Optional, Tuple

__all__ = ["RULES", "rank_key", "leaders", "marks", "decided"]

RULES: Dict[str, str] = {
    "fid": "min", "kid": "min0", "kid_std": "none", "keyframe_error": "min", "keyframe_error_locomotion": "min",
    "foot_skating_paper": "min", "foot_skating_condmdi": "min", "skate_paper": "min", "skate_condmdi": "min",
    "auj": "min", "mpjpe": "min", "accuracy_top1": "max", "accuracy_top3": "max",
    "diversity": "real", "multimodality": "real", "peak_jerk": "real", "mean_jerk": "real",
    "jerk_ratio_real": "one", "spread_ratio": "one",
}


def rank_key(rule: str, value: float, real: Optional[float] = None) -> Optional[float]:
    """The number a row is ranked by (lower is better), or None where the rule cannot rank it."""
    if value is None or not math.isfinite(value):
        return None
    if rule == "min":
        return value
    if rule == "min0":
        return max(value, 0.0)
    if rule == "max":
        return -value
    if rule == "one":
        return abs(value - 1.0)
    if rule == "real":
        return abs(value - real) if real is not None and math.isfinite(real) else None
    return None


def leaders(values: Mapping[str, float], rule: str, real: Optional[float] = None) -> Tuple[List[str], List[str]]:
    """(best rows, runner-up rows) of a column: ``values`` maps the ranked rows (never ``real``) to
    their means. Rows tied on the key share a place; ([], []) where the column is not ranked."""
    keys = {m: rank_key(rule, v, real) for m, v in values.items()}
    keys = {m: k for m, k in keys.items() if k is not None}
    if not keys:
        return [], []
    order = sorted(keys, key=lambda m: keys[m])
    best = [m for m in order if keys[m] == keys[order[0]]]
    rest = [m for m in order if m not in best]
    second = [m for m in rest if keys[m] == keys[rest[0]]] if rest else []
    return best, second


def decided(paired: Optional[Mapping[str, float]]) -> bool:
    """Whether a column's paired interval (``lo`` of the runner-up's key minus the best's) excludes 0."""
    return paired is not None and paired.get("lo") is not None and math.isfinite(paired["lo"]) and paired["lo"] > 0.0


def marks(values: Mapping[str, float], rule: str, real: Optional[float],
          paired: Optional[Mapping[str, object]]) -> Dict[str, str]:
    """Row -> ``"bold"`` or ``"italic"`` for one column of one table (see the module docstring).
    ``paired``: the column's entry of the results' paired intervals (its ``best`` and ``lo``), or None."""
    best, second = leaders(values, rule, real)
    if not best or (len(best) == 1 and not second):  # one ranked row: nothing to be best against
        return {}
    separated = len(best) == 1 and bool(second) and decided(paired) and paired.get("best") == best[0]
    if separated:
        return {best[0]: "bold", **{m: "italic" for m in second}}
    return {m: "italic" for m in best + (second if len(best) == 1 else [])}
