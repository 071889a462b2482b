"""Raw BVH reading and writing.

A :class:`RawBvh` holds a BVH file exactly as written: joint names, parents,
offsets, per-joint channel lists, End Sites, the frame time and the motion
block as a ``(T, C)`` float64 array. Parsing is done by the Rust core
(``ninb._native``); errors are :class:`ninb.errors.BvhError` with ``.path``
and ``.line``.
"""

from __future__ import annotations

import os
import tarfile
from dataclasses import dataclass, replace
from typing import Any, Dict, Iterator, List, Optional, Sequence, Tuple, Union

import numpy as np
from numpy.typing import NDArray

from .. import _native
from ..errors import BvhError, ShapeError

__all__ = [
    "RawBvh",
    "read_raw",
    "read_raw_bytes",
    "read_raw_many",
    "read_raw_many_bytes",
    "iter_tar_xz",
    "write_raw",
    "format_raw",
]

PathLike = Union[str, "os.PathLike[str]"]
EndSite = Optional[Tuple[float, float, float]]

_POSITIONS = ("Xposition", "Yposition", "Zposition")
_ROTATIONS = ("Xrotation", "Yrotation", "Zrotation")


def _end_site(e: Optional[Sequence[float]]) -> EndSite:
    if e is None:
        return None
    if len(e) != 3:
        raise ShapeError(f"end_sites: expected None or (x, y, z), got {len(e)} values")
    return (float(e[0]), float(e[1]), float(e[2]))


@dataclass
class RawBvh:
    """A BVH file as written (no rotation math).

    Attributes:
        names: joint names in file order (End Sites are not joints).
        parents: int32 ``(J,)``, ``-1`` for a ROOT; ``parents[j] < j``.
        offsets: float64 ``(J, 3)``, each joint's OFFSET.
        channels: per joint, its CHANNELS in file order, e.g.
            ``["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"]``.
        end_sites: per joint, the End Site OFFSET ``(x, y, z)`` or ``None``.
        frame_time: seconds per frame.
        frames: float64 ``(T, C)``; row ``t`` holds every joint's channels in order.
    """

    names: List[str]
    parents: NDArray[np.int32]
    offsets: NDArray[np.float64]
    channels: List[List[str]]
    end_sites: List[EndSite]
    frame_time: float
    frames: NDArray[np.float64]

    # -- construction -------------------------------------------------
    @classmethod
    def of(cls, raw: Any) -> "RawBvh":
        """The RawBvh of any object with these fields (what ``ninb._native.read_bvh`` returns),
        converted to their types."""
        return cls(
            names=list(raw.names),
            parents=np.asarray(raw.parents, dtype=np.int32),
            offsets=np.asarray(raw.offsets, dtype=np.float64),
            channels=[list(c) for c in raw.channels],
            end_sites=[_end_site(e) for e in raw.end_sites],
            frame_time=float(raw.frame_time),
            frames=np.asarray(raw.frames, dtype=np.float64),
        )

    def _for_native(self) -> "RawBvh":
        """Itself, with an empty 1-D ``frames`` read as (0, C), for the native writer."""
        frames = np.asarray(self.frames)
        if frames.ndim == 1 and frames.size == 0:
            return replace(self, frames=frames.reshape(0, self.n_channels))
        return self

    # -- sizes --------------------------------------------------------
    @property
    def n_joints(self) -> int:
        return len(self.names)

    @property
    def n_frames(self) -> int:
        return int(np.shape(self.frames)[0])

    @property
    def n_channels(self) -> int:
        return sum(len(c) for c in self.channels)

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    # -- channel layout helpers ---------------------------------------
    def channel_offsets(self) -> NDArray[np.int64]:
        """Start column in ``frames`` of each joint's channels, ``(J,)``."""
        counts = np.array([len(c) for c in self.channels], dtype=np.int64)
        return np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64) if len(counts) else counts

    def joint_index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no joint named {name!r}") from None

    def _j(self, j: Union[int, str]) -> int:
        return self.joint_index(j) if isinstance(j, str) else int(j)

    def euler_order(self, j: Union[int, str]) -> str:
        """The rotation channel axes of joint ``j`` as written, e.g. ``"ZXY"``
        (``""`` when it has no rotation channels)."""
        return "".join(c[0].upper() for c in self.channels[self._j(j)] if c in _ROTATIONS)

    def position_channels(self, j: Union[int, str]) -> List[int]:
        """Columns in ``frames`` of joint ``j``'s position channels, ordered
        X, Y, Z (only those present)."""
        j = self._j(j)
        start = int(self.channel_offsets()[j])
        chans = self.channels[j]
        return [start + chans.index(p) for p in _POSITIONS if p in chans]

    def rotation_channels(self, j: Union[int, str]) -> List[int]:
        """Columns in ``frames`` of joint ``j``'s rotation channels, in file
        order (matching :meth:`euler_order`)."""
        j = self._j(j)
        start = int(self.channel_offsets()[j])
        return [start + i for i, c in enumerate(self.channels[j]) if c in _ROTATIONS]

    def copy(self) -> "RawBvh":
        return replace(self, names=list(self.names), parents=np.array(self.parents, dtype=np.int32),
                       offsets=np.array(self.offsets, dtype=np.float64), channels=[list(c) for c in self.channels],
                       end_sites=list(self.end_sites), frames=np.array(self.frames, dtype=np.float64))


def _fspath(path: PathLike) -> str:
    return os.fspath(path)


def read_raw(path: PathLike) -> RawBvh:
    """Reads one BVH file. Raises :class:`BvhError` (with ``.path``) for a
    missing file, a directory or any syntax problem (with ``.line``)."""
    return RawBvh.of(_native.read_bvh(_fspath(path)))


def read_raw_bytes(data: Union[bytes, bytearray, memoryview], name: str = "<bytes>") -> RawBvh:
    """Parses BVH bytes; ``name`` is reported in errors."""
    if not isinstance(data, bytes):
        data = bytes(data)
    return RawBvh.of(_native.read_bvh(data, name=name))


def read_raw_many(paths: Sequence[PathLike]) -> List[RawBvh]:
    """Reads many files in parallel (Rust threads, GIL released). On failure
    raises the :class:`BvhError` of the first failing file in input order."""
    return [RawBvh.of(d) for d in _native.read_bvh_many([_fspath(p) for p in paths])]


def read_raw_many_bytes(items: Sequence[Tuple[str, bytes]]) -> List[RawBvh]:
    """Parses many ``(name, bytes)`` pairs in parallel."""
    return [RawBvh.of(d) for d in _native.read_bvh_many([(str(n), bytes(b)) for n, b in items])]


def iter_tar_xz(path: PathLike) -> Iterator[Tuple[str, bytes]]:
    """Yields ``(member_name, bytes)`` for every ``.bvh`` member of a tar
    archive (``.tar.xz`` or any compression tarfile reads), sorted by name.

    The archive is streamed once to collect the members; memory holds all
    BVH members' bytes.
    """
    p = _fspath(path)
    if os.path.isdir(p):
        raise BvhError("is a directory, not a tar archive", p, 0)
    try:
        members: Dict[str, bytes] = {}
        with tarfile.open(p, mode="r:*") as tf:
            for m in tf:
                if m.isfile() and m.name.lower().endswith(".bvh"):
                    f = tf.extractfile(m)
                    if f is not None:
                        members[m.name] = f.read()
    except (OSError, tarfile.TarError, EOFError) as e:
        raise BvhError(f"cannot read tar archive: {e}", p, 0) from e
    for name in sorted(members):
        yield name, members.pop(name)


def format_raw(raw: RawBvh) -> str:
    """The BVH text :func:`write_raw` would write."""
    return _native.format_bvh(raw._for_native())


def write_raw(raw: RawBvh, path: PathLike, overwrite: bool = False) -> None:
    """Writes a BVH file atomically (temp file + rename), LF line endings,
    6-decimal values. Refuses to replace an existing file unless
    ``overwrite=True`` (:class:`BvhError` naming the file)."""
    _native.write_bvh(_fspath(path), raw._for_native(), overwrite=bool(overwrite))
