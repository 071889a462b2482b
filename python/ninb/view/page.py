"""The viewer's HTML pages: the self-contained page of ``ninb view`` and the page of ``ninb serve``.

Both are one HTML file with every script inlined (three.js r111 and its OrbitControls, as
packaged by Debian's ``libjs-three``, MIT licence in ``assets/three-LICENSE.txt``), so a page
opened from disk needs no network. The scene of ``ninb view`` is inlined as JSON
(:mod:`ninb.view.scene`); the service's page fetches everything through the service's API.
"""

from __future__ import annotations

import html
import json
import os
import re
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any, Dict

from ..errors import NinbError

__all__ = ["scene_page", "service_page", "write_page"]


@lru_cache(maxsize=None)
def _asset(name: str) -> str:
    return resources.files("ninb.view").joinpath("assets", name).read_text(encoding="utf-8")


def _script(text: str) -> str:
    """Text safe inside a <script> element (no closing tag can end it early)."""
    return text.replace("</", "<\\/")


def _page(title: str, panel: str, data: str, main: str) -> str:
    parts = {"TITLE": html.escape(title), "STYLE": _asset("viewer.css"), "PANEL": panel, "THREE": _script(_asset("three.min.js")),
             "ORBIT": _script(_asset("OrbitControls.js")), "VIEWER": _script(_asset("viewer.js")), "DATA": data,
             "MAIN": _script(main)}
    return re.sub(r"\{\{([A-Z]+)\}\}", lambda m: parts[m.group(1)], _asset("page.html"))  # one pass: inserted text is not searched


def scene_page(scene: Dict[str, Any]) -> str:
    """The page showing ``scene`` (:func:`ninb.view.scene.build_scene`)."""
    data = json.dumps(scene, separators=(",", ":"), allow_nan=False)
    tag = f'<script type="application/json" id="ninb-scene">{_script(data)}</script>'
    return _page(str(scene.get("title") or "ninb view"), "", tag, _asset("offline.js"))


def service_page() -> str:
    """The page ``ninb serve`` answers at ``/``: upload a BVH, key it, in-between, view, download."""
    return _page("ninb serve", _asset("panel.html"), f"<script>{_script(_asset('bvh.js'))}</script>", _asset("app.js"))


def write_page(text: str, path: os.PathLike, overwrite: bool = False) -> Path:
    """Write a page to ``path`` (under a temporary name, then renamed: never half a page).
    Refuses to replace an existing file unless ``overwrite``."""
    p = Path(path)
    if p.exists() and not overwrite:
        raise NinbError(f"{p}: exists; pass --overwrite (overwrite=True) to replace it")
    if p.is_dir():
        raise NinbError(f"{p}: is a folder; give the page's file name (e.g. {p / 'view.html'})")
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.{os.getpid()}.partial")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, p)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return p
