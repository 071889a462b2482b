"""``ninb view``: BVH files or output folders -> one self-contained 3-D HTML page (:mod:`ninb.view`)."""

from __future__ import annotations

import argparse
import json
import webbrowser
from pathlib import Path
from typing import Any, List, Optional, Sequence, Tuple

from .cli_args import float_in, frame_list
from .errors import NinbError
from .keyframes import Keyframes
from .motion import Motion
from .view import motions_page, write_page

__all__ = ["add_parser", "load_paths"]

RUN_FILE = "run.json"


def _run_doc(folder: Path) -> dict:
    run = folder / RUN_FILE
    if not run.is_file():
        raise NinbError(f"{folder}: a folder, but without {RUN_FILE} (give BVH files, or a folder ninb wrote)")
    try:
        doc = json.loads(run.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise NinbError(f"{run}: not a readable run.json ({e})") from None
    if not isinstance(doc, dict):
        raise NinbError(f"{run}: expected a JSON object")
    return doc


def _folder(folder: Path) -> Tuple[List[Path], Optional[List[int]], Optional[Path], Optional[float]]:
    """A run folder's BVH files, key frames, keyframe source and scale, as its run.json records them."""
    doc = _run_doc(folder)
    names = sorted(n for n in (doc.get("files") or {}) if str(n).lower().endswith(".bvh"))
    if not names:
        raise NinbError(f"{folder / RUN_FILE}: lists no BVH file")
    missing = [n for n in names if not (folder / n).is_file()]
    if missing:
        raise NinbError(f"{folder / missing[0]}: listed in {RUN_FILE} but not found")
    opts = doc.get("options")
    frames = doc.get("frames", opts.get("frames") if isinstance(opts, dict) else None)
    if isinstance(frames, list) and not all(isinstance(k, int) and not isinstance(k, bool) for k in frames):
        raise NinbError(f"{folder / RUN_FILE}: frames: expected a list of frame indices, got {str(frames)[:80]}")
    src = (doc.get("input") or {}).get("path") if isinstance(doc.get("input"), dict) else None
    scale = doc.get("scale")
    return ([folder / n for n in names], [int(k) for k in frames] if isinstance(frames, list) else None,
            Path(src) if src and Path(src).is_file() else None, float(scale) if isinstance(scale, (int, float)) else None)


def load_paths(paths: Sequence[str], frames: Optional[List[int]] = None,
               scale: Optional[float] = None) -> Tuple[List[Motion], List[str], Optional[Keyframes], Path]:
    """The motions named by ``paths`` (BVH files, or folders with run.json), their names, the keys
    to mark (``frames``, else the first folder's run.json), and where the page goes by default."""
    from .io.bvh import DEFAULT_SCALE, load_bvh

    files: List[Path] = []
    key_frames, source, page, rec_scale = frames, None, None, None
    for given in paths:
        p = Path(given)
        if p.is_dir():
            bvhs, f, src, sc = _folder(p)
            files += bvhs
            if key_frames is None:
                key_frames, source = f, src
            rec_scale = sc if rec_scale is None else rec_scale
            page = page or p / "view.html"
        elif p.is_file():
            files.append(p)
            if page is None:
                page = p.with_suffix(".html") if len(paths) == 1 else p.parent / "view.html"
        else:
            raise NinbError(f"{given}: not found")
    s = scale if scale is not None else rec_scale if rec_scale is not None else DEFAULT_SCALE
    motions = [load_bvh(f, scale=s) for f in files]
    keys = None
    if key_frames:
        last = motions[0].n_frames - 1
        bad = [k for k in key_frames if not 0 <= k <= last]
        if bad:
            raise NinbError(f"--frames: frame {bad[0]} is outside {files[0]} (frames 0..{last})")
        base = motions[0]
        if source is not None:
            src_motion = load_bvh(source, scale=s)
            if src_motion.skeleton.names == base.skeleton.names and max(key_frames) < src_motion.n_frames:
                base = src_motion  # the poses the keys were taken from
        keys = Keyframes.from_motion(base, key_frames)
    return motions, [f.stem for f in files], keys, page  # type: ignore[return-value]


def _cmd_view(a: argparse.Namespace) -> int:
    motions, names, keys, default = load_paths(a.paths, a.frames, a.scale)
    out = Path(a.out) if a.out else default
    title = "ninb view: " + (", ".join(names) if len(names) <= 3 else f"{names[0]} and {len(names) - 1} more")
    page = write_page(motions_page(motions, keys, title, names), out, overwrite=a.overwrite)
    print(page)
    if a.open:
        webbrowser.open(page.resolve().as_uri())
    return 0


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Add ``view`` to the ``ninb`` subcommands."""
    p = sub.add_parser("view", help="a 3-D HTML page of BVH files or of a folder ninb wrote (works offline)",
                       description="Write one self-contained HTML page (no network needed) showing the motions "
                                   "in 3-D: orbit camera, ground grid, foot contacts, root trajectories, keyframe "
                                   "ghosts, a timeline to scrub and play at the motion's frame rate.")
    p.add_argument("paths", nargs="+", metavar="PATH", help="BVH files, or folders with the run.json ninb wrote")
    p.add_argument("--out", default=None, help="the page to write (default: beside the motions: FOLDER/view.html, "
                                               "or FILE.html for one BVH file)")
    p.add_argument("--open", action="store_true", help="open the page in the web browser")
    p.add_argument("--frames", type=frame_list, default=None,
                   help="keyframes to mark, e.g. 0,40,80 (default: those run.json records)")
    p.add_argument("--scale", type=float_in(positive=True), default=None,
                   help="file units to metres (default: run.json's, else 1 with centimetres detected)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing page")
    p.set_defaults(fn=_cmd_view)
    return p
