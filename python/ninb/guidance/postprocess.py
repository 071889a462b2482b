"""Post-processes for any method's output: exact keyframe hits (:mod:`.exact`) and foot-contact
cleanup (:mod:`.feet`), re-exported here.

Both take a :class:`ninb.Motion` or a list of them and return new Motions of the
same skeleton, fps, scale and units (inputs are never modified):

* :func:`exact_hits` makes the keyed joints' local rotations and the root position
  equal to the keyframes at the key frames (so every keyed pose is hit to float
  precision) and spreads each correction over the neighbouring frames with the
  project's Gaussian keyframe weights (:func:`ninb.kinematics.keyframe_weights`).
* :func:`cleanup_feet` finds foot contacts with the calibrated thresholds of
  :mod:`ninb.contacts`, pins each contact's foot on the ground and moves the leg
  there with an analytic two-bone IK (hip-knee-ankle), blending in and out.

Used by the pipeline as::

    samples = exact_hits(samples, keys)                            # exact=True
    samples = cleanup_feet(samples, calibration, keyframes=keys)   # cleanup="feet"

(in this order: given the keys, the cleanup leaves the key frames' poses as they are,
so the keys stay exact, while a correction made after the cleanup would move planted feet).
"""

from __future__ import annotations

from .exact import exact_hits
from .feet import cleanup_feet

__all__ = ["exact_hits", "cleanup_feet"]
