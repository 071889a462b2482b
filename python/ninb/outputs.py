"""All-or-nothing output sets: a folder of files that appears complete or not at all.

``ninb inbetween`` and ``ninb demo`` write their BVH files, preview GIF and ``run.json``
through :class:`OutputSet`. The target is checked before any work (:func:`check_target`),
the files are written into a staging folder beside the target, and :meth:`OutputSet.commit`
renames that folder into place in one step. An exception or Ctrl-C removes the staging
folder; after a ``kill -9`` it stays behind under a recognisable name,
``.<target>.ninb-partial-<pid>-<token>``, and the next set written into the same parent
folder removes staging folders whose process is gone.

Replacing an earlier set (``overwrite=True``) swaps the two folders atomically where the
kernel can (Linux ``renameat2(RENAME_EXCHANGE)``), else renames the old one aside first;
only a folder that holds exactly an earlier set (its ``run.json`` lists every file) is
ever replaced, so user files are never deleted.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import hashlib
import json
import os
import re
import secrets
import shutil
import signal
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Dict, Iterator, List, Optional, Set

from ._files import sha256_file
from .errors import NinbError, NinbValueError

__all__ = ["OutputSet", "OutputError", "check_target", "clean_stale", "deferred_interrupts", "sha256_file",
           "model_record", "input_record", "RUN_FILE", "PARTIAL_MARK"]

RUN_FILE = "run.json"
PARTIAL_MARK = ".ninb-partial-"
_PARTIAL = re.compile(r"^\..+" + re.escape(PARTIAL_MARK) + r"(\d+)-[0-9a-f]{8}$")
_SUFFIX_LEN = len(PARTIAL_MARK) + 10 + 1 + 8 + 1  # pid (up to 10 digits), '-', token, leading '.'
_ACTIVE: Set[Path] = set()  # staging folders of this process (never "stale", whatever their pid)
_ACTIVE_LOCK = threading.Lock()


class OutputError(NinbValueError):
    """An output path cannot hold the output set (a file, not writable, exists, too long)."""


def model_record(name: object, folder: "os.PathLike[str] | str | None") -> Dict[str, Any]:
    """``{"model": {name, folder, sha256}}`` for ``run.json``. The digest covers ``model.json``
    and every ``config.json`` under the folder; those hold the SHA-256 of each weight file
    (verified when the model loads), so it identifies the weights without rereading them."""
    if folder is None:  # a pipeline built in memory
        return {"model": {"name": str(name), "folder": None, "sha256": None}}
    d = Path(folder)
    h = hashlib.sha256()
    for q in sorted([d / "model.json"] + sorted(d.rglob("config.json"))):
        if q.is_file():
            h.update(q.relative_to(d).as_posix().encode() + b"\0" + sha256_file(q).encode() + b"\n")
    return {"model": {"name": str(name), "folder": str(d.resolve()), "sha256": h.hexdigest()}}


def input_record(path: os.PathLike) -> Dict[str, Any]:
    """``{"input": {path, sha256, bytes}}`` for ``run.json``."""
    p = Path(path)
    return {"input": {"path": str(p.resolve()), "sha256": sha256_file(p), "bytes": p.stat().st_size}}


def _environment() -> Dict[str, Any]:
    import platform
    import sys
    import time

    from . import __version__

    env: Dict[str, Any] = {"ninb": __version__, "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                           "python": platform.python_version()}
    torch = sys.modules.get("torch")
    if torch is not None:
        env["torch"] = torch.__version__
        env["torch_threads"] = torch.get_num_threads()
    return env


def _earlier_set_files(folder: Path) -> Optional[List[str]]:
    """The entries of ``folder`` if it holds exactly an earlier output set, else None."""
    try:
        doc = json.loads((folder / RUN_FILE).read_text())
        listed = set(doc["files"]) | {RUN_FILE}
    except (OSError, ValueError, KeyError, TypeError):
        return None
    names = sorted(p.name for p in folder.iterdir())
    return names if set(names) <= listed else None


def check_target(target: os.PathLike, overwrite: bool = False, what: str = "--out") -> Path:
    """Raise :class:`OutputError` (naming ``what``) unless ``target`` can become the output set.

    Accepted: a path that does not exist under a writable folder (missing parent folders are
    created at commit), an empty folder, or with ``overwrite`` a folder holding exactly an
    earlier output set. Returns the target as an absolute path.
    """
    raw = os.fspath(target)
    if not raw or raw.strip() == "":
        raise OutputError(f"{what}: expected a folder name, got an empty string")
    if "\x00" in raw:
        raise OutputError(f"{what}: the path contains a NUL character")
    p = Path(os.path.abspath(raw))
    raw = raw if len(raw) <= 60 else raw[:28] + "..." + raw[-28:]  # for the messages
    if p.parent == p:
        raise OutputError(f"{what} {raw}: the filesystem root cannot be an output folder; name a new folder")
    try:
        name_max = os.pathconf(_existing_ancestor(p), "PC_NAME_MAX")
        path_max = os.pathconf(_existing_ancestor(p), "PC_PATH_MAX")
    except (OSError, ValueError):
        name_max, path_max = 255, 4096
    for part in p.parts[1:]:
        if len(os.fsencode(part)) > name_max:
            raise OutputError(f"{what} {raw}: the name {part[:20]}... is too long "
                              f"({len(os.fsencode(part))} bytes; at most {name_max} here)")
    if len(os.fsencode(p.name)) + _SUFFIX_LEN > name_max:
        raise OutputError(f"{what} {raw}: the folder name is too long to stage the outputs beside it "
                          f"({len(os.fsencode(p.name))} bytes; at most {name_max - _SUFFIX_LEN})")
    if len(os.fsencode(str(p))) + _SUFFIX_LEN + 64 > path_max:
        raise OutputError(f"{what} {raw}: the path is too long ({len(os.fsencode(str(p)))} bytes)")
    try:
        cwd = Path(os.getcwd())
    except OSError:
        cwd = None
    if cwd is not None and (p == cwd or p in cwd.parents):  # an empty one would be replaced under our feet
        raise OutputError(f"{what} {raw}: is the working folder (or holds it); name a new folder")
    if p.is_symlink() and not p.exists():
        raise OutputError(f"{what} {raw}: is a broken symbolic link")
    if p.exists():
        if not p.is_dir():
            raise OutputError(f"{what} {raw}: is a file, not a folder; name a new folder")
        entries = sorted(q.name for q in p.iterdir())
        if entries:
            shown = ", ".join(entries[:5]) + (", ..." if len(entries) > 5 else "")
            if not overwrite:
                raise OutputError(f"{what} {raw}: exists and holds {shown}; pass --overwrite to replace an "
                                  "earlier output set, or name a new folder")
            if _earlier_set_files(p) is None:
                raise OutputError(f"{what} {raw}: holds files that are not an earlier ninb output set ({shown}); "
                                  "--overwrite replaces only a folder written by ninb (with its run.json)")
    anc = _existing_ancestor(p.parent)
    if not anc.is_dir():
        raise OutputError(f"{what} {raw}: {anc} is a file, so nothing can be created under it")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise OutputError(f"{what} {raw}: cannot create files in {anc} (permission denied)")
    return p


def _existing_ancestor(p: Path) -> Path:
    """``p`` or its nearest ancestor that exists (a file, possibly)."""
    q = p
    while not os.path.lexists(q) and q.parent != q:
        q = q.parent
    return q


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return True
    return True


def clean_stale(parent: os.PathLike) -> List[Path]:
    """Remove staging folders in ``parent`` left by processes that no longer run; returns them.

    A staging folder whose pid was reused by a live process is left alone (it goes when that
    process is gone); one of this process that is not in use is stale (an earlier process
    had the same pid).
    """
    removed: List[Path] = []
    try:
        entries = list(Path(parent).iterdir())
    except OSError:
        return removed
    with _ACTIVE_LOCK:
        active = set(_ACTIVE)
    for q in entries:
        m = _PARTIAL.match(q.name)
        if not m or q in active or not q.is_dir() or q.is_symlink():
            continue
        pid = int(m.group(1))
        if pid != os.getpid() and _pid_alive(pid):
            continue
        shutil.rmtree(q, ignore_errors=True)
        if not q.exists():
            removed.append(q)
    return removed


@contextmanager
def deferred_interrupts() -> Iterator[None]:
    """Hold SIGINT/SIGTERM until the block is done, then deliver them.

    Used so that a rename and its cleanup are not cut in half, and by the CLI around imports
    and model loading: a KeyboardInterrupt raised while torch's C++ code runs Python (module
    initialisation, a destructor) can end in ``std::terminate`` (an abort, as good as
    ``kill -9``). Only the main thread can install handlers; elsewhere this is a no-op."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got: List[int] = []
    sigs = [signal.SIGINT, signal.SIGTERM]
    old = {}
    for s in sigs:
        try:
            old[s] = signal.signal(s, lambda n, _f: got.append(n))
        except (ValueError, OSError):
            pass
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        for n in got[:1]:
            signal.raise_signal(n)


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two paths (Linux renameat2); False where unsupported."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    e = ctypes.get_errno()
    if e in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP):
        return False
    raise OSError(e, os.strerror(e), str(b))


def _fsync_dir(d: Path) -> None:
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


class OutputSet:
    """Stage files for ``target`` and move them into place together.

    Use::

        with OutputSet(out, overwrite=False) as s:   # checks `out` (OutputError) before any work
            save_bvh(motion, s.path("a.bvh"))
            s.commit({"seed": 0})                     # writes run.json (with the files' SHA-256), renames

    Leaving the block without :meth:`commit` (an exception, Ctrl-C) removes the staging folder.
    Filesystem errors (a full disk, say) become :class:`OutputError` naming the target.
    """

    def __init__(self, target: os.PathLike, overwrite: bool = False, what: str = "--out") -> None:
        self.target = check_target(target, overwrite, what)
        self.overwrite = bool(overwrite)
        self.what = what
        self.staging: Optional[Path] = None
        self.committed = False

    def __enter__(self) -> "OutputSet":
        parent = self.target.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
            clean_stale(parent)
            token = secrets.token_hex(4)
            staging = parent / f".{self.target.name}{PARTIAL_MARK}{os.getpid()}-{token}"
            with _ACTIVE_LOCK:
                _ACTIVE.add(staging)
            self.staging = staging
            staging.mkdir()
        except OSError as e:
            self._discard()
            raise OutputError(f"{self.what} {self.target}: cannot create the output folder ({e.strerror or e})") from None
        return self

    def path(self, name: str) -> Path:
        """Where to write the set's file ``name`` (inside the staging folder)."""
        if self.staging is None or self.committed:
            raise NinbError("OutputSet.path: use it inside the `with` block, before commit")
        if not name or "/" in name or os.sep in name or name in (".", "..", RUN_FILE):
            raise NinbValueError(f"OutputSet.path: {name!r} is not a plain file name of the set")
        return self.staging / name

    def write(self, name: str, writer: Callable[[Path], Any]) -> Path:
        """Call ``writer(path)`` for the set's file ``name``; a filesystem error (a full disk)
        becomes :class:`OutputError` naming the target. Returns the staged path."""
        q = self.path(name)
        try:
            writer(q)
        except OSError as e:
            raise OutputError(f"{self.what} {self.target}: could not write {name} ({e.strerror or e}); "
                              "nothing was written") from None
        return q

    def commit(self, record: Optional[Dict[str, Any]] = None) -> List[Path]:
        """Write ``run.json`` (``record`` plus the SHA-256 of every file) and move the set into
        place; returns the final paths of the files, ``run.json`` last."""
        if self.staging is None or self.committed:
            raise NinbError("OutputSet.commit: nothing staged (or committed already)")
        try:
            names = sorted(p.name for p in self.staging.iterdir())
            doc = {**_environment(), **(record or {})}
            doc["files"] = {n: sha256_file(self.staging / n) for n in names}
            with open(self.staging / RUN_FILE, "w") as f:
                json.dump(doc, f, indent=2, sort_keys=False, default=str)
                f.write("\n")
            for n in names + [RUN_FILE]:
                with open(self.staging / n, "rb") as f:
                    os.fsync(f.fileno())
            _fsync_dir(self.staging)
            with deferred_interrupts():
                self._move_into_place()
                self.committed = True
                self._discard()
        except OSError as e:
            raise OutputError(f"{self.what} {self.target}: could not write the outputs "
                              f"({e.strerror or e}); nothing was written") from None
        return [self.target / n for n in names] + [self.target / RUN_FILE]

    def _move_into_place(self) -> None:
        assert self.staging is not None
        t = self.target
        if t.is_dir() and any(t.iterdir()):
            if not self.overwrite or _earlier_set_files(t) is None:  # appeared while we worked
                raise OSError(errno.ENOTEMPTY, "the folder was filled by someone else meanwhile", str(t))
            if _exchange(self.staging, t):  # staging now holds the old set; _discard removes it
                _fsync_dir(t.parent)
                return
            aside = t.parent / f".{t.name}{PARTIAL_MARK}{os.getpid()}-{secrets.token_hex(4)}"
            with _ACTIVE_LOCK:
                _ACTIVE.add(aside)
            try:
                os.rename(t, aside)
                os.rename(self.staging, t)
            finally:
                shutil.rmtree(aside, ignore_errors=True)
                with _ACTIVE_LOCK:
                    _ACTIVE.discard(aside)
        else:
            os.rename(self.staging, t)  # replaces an empty folder; fails if one appeared meanwhile
        _fsync_dir(t.parent)

    def _discard(self) -> None:
        if self.staging is None:
            return
        shutil.rmtree(self.staging, ignore_errors=True)
        with _ACTIVE_LOCK:
            _ACTIVE.discard(self.staging)

    def __exit__(self, exc_type, exc, tb) -> None:
        if not self.committed:
            with deferred_interrupts():
                self._discard()
        self.staging = None
