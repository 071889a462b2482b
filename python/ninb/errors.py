"""The exception classes of ninb. Native code raises these same classes.

Every error is a :class:`NinbError`; most are also a :class:`ValueError`, so
callers that only know the standard library still catch them.
"""

from __future__ import annotations

from typing import Optional

__all__ = [
    "NinbError",
    "NinbValueError",
    "ShapeError",
    "BvhError",
    "KeyframeError",
    "RigHierarchyError",
    "CheckpointError",
    "SamplingCancelled",
]


class NinbError(Exception):
    """Base class of every error raised by ninb."""


class NinbValueError(NinbError, ValueError):
    """An argument has an invalid value (NaN, out of range, unsorted, ...)."""


class ShapeError(NinbError, ValueError):
    """An array argument has the wrong shape, dtype or layout.

    The message names the argument and the expected shape.
    """


class BvhError(NinbError, ValueError):
    """A BVH file could not be read or written.

    Attributes:
        path: the file concerned (``None`` for in-memory text).
        line: 1-based line number of the problem (0 when not tied to a line).
    """

    def __init__(self, message: str, path: Optional[str] = None, line: int = 0) -> None:
        self.message = message
        self.path = path
        self.line = int(line)
        where = path if path is not None else "<text>"
        if self.line > 0:
            where = f"{where}:{self.line}"
        super().__init__(f"{where}: {message}")

    def __reduce__(self):  # keep pickling (multiprocessing) working
        return (type(self), (self.message, self.path, self.line))


class KeyframeError(NinbError, ValueError):
    """Keyframes are invalid or do not match the model (skeleton, range, NaN)."""


class RigHierarchyError(BvhError, KeyframeError):
    """A BVH file that parses but whose hierarchy is not one rig (more than one ROOT).

    Both a :class:`BvhError` (``path``, ``line``: the second root's) and a
    :class:`KeyframeError` (the rig the keys would be on); the message names the roots found.
    """


class CheckpointError(NinbError):
    """A checkpoint is missing, corrupted, or does not match its config."""


class SamplingCancelled(NinbError):
    """A sampling call stopped before it finished: it ran over the time budget its caller set,
    or its caller cancelled it (:mod:`ninb.cancellation`).

    Attributes:
        reason: ``"time"`` (over the budget) or ``"stopped"`` (cancelled).
    """

    def __init__(self, message: str, reason: str = "time") -> None:
        self.reason = reason
        super().__init__(message)

    def __reduce__(self):
        return (type(self), (str(self), self.reason))
