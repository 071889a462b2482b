"""Benchmark: the viewer page of ``ninb view`` against its targets, in headless Chromium.

    python benches/bench_view.py [--repeat 5] [--json view.json]

Targets: the page for 4 samples of 128 frames under 2 MB, opening from
disk in under a second, playing at the motion's frame rate. Measured on 4 windows of 128 frames of
a Bandai walk (21 joints, 30 fps) and of the Mixamo take resampled to 128 frames (55 joints):

- size: the page's bytes; the named alternative is the same scene with positions as JSON
  numbers (4 decimals, in metres) instead of 16-bit steps in base64;
- open: navigation start to the first frame drawn (``performance.now()`` at the viewer's first
  render, which counts from navigation start), median and range over ``--repeat`` loads of the
  page from ``file://`` after ``about:blank``, with when the scripts had run and the scene was
  built, and the CPU seconds the browser's processes spent on the load, all of them, the page's
  renderer, and the GPU process (SwiftShader: WebGL in software, which a machine with a GPU does
  in hardware); on a shared machine CPU is the steadier figure, wall time there is mostly waiting
  for a core; the named alternative is
  a page with the same inlined three.js and viewer and an empty scene (what the library alone costs);
- play: frames advanced per second of the page's own clock over 3 s of playback (the frame due
  at each animation tick, against the motion's fps), and the ticks drawn per second;
- and the GIF and MP4 previews of the same samples (``ninb.viz``): bytes and seconds (the MP4's
  encoding runs in ffmpeg, outside the Python CPU time).

Needs Debian's chromium and chromium-driver and selenium (the test extra), as the browser tests.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Dict, List

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import browser  # noqa: E402  (tests/browser.py: the headless Chromium the browser tests use)


def _scenes():
    import numpy as np

    import ninb
    from ninb.io.bvh import load_bvh
    from data_paths import BANDAI_FIXTURES, OTHER

    walk = load_bvh(BANDAI_FIXTURES / "dataset-2_walk_normal_003.bvh", scale=0.01)
    if walk.n_frames < 128 + 3 * 8:
        raise SystemExit(f"{walk.n_frames} frames: too short for 4 windows of 128")
    out = {"bandai 21 joints": [walk[i * 8:i * 8 + 128] for i in range(4)]}
    mix = load_bvh(OTHER / "mixamo_bvh-python.bvh")
    idx = np.minimum(np.arange(128) * mix.n_frames // 128, mix.n_frames - 1)
    m = ninb.Motion(mix.skeleton, mix.local_rot[idx], mix.root_pos[idx], fps=mix.fps, name="mixamo")
    out["mixamo 55 joints"] = [m] * 4
    return out


def _float_json_bytes(scene: dict) -> int:
    """The scene's size with positions as JSON numbers (4 decimals) instead of base64 steps."""
    from ninb.view.scene import decode_positions

    doc = json.loads(json.dumps(scene))
    for m in doc["motions"] + ([doc["ghosts"]] if doc["ghosts"] else []):
        pos = decode_positions(m["positions"], m["frames"], len(m["joints"]))
        m["positions"] = [round(float(v), 4) for v in pos.reshape(-1)]
    return len(json.dumps(doc, separators=(",", ":")).encode())


def _tree_cpu(root: int) -> Dict[int, float]:
    """CPU seconds (user + system) of every live process under ``root`` (the browser's processes
    under chromedriver), from /proc."""
    tick = os.sysconf("SC_CLK_TCK")
    kids: Dict[int, List[int]] = {}
    cpu: Dict[int, float] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            f = (d / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        kids.setdefault(int(f[1]), []).append(int(d.name))
        cpu[int(d.name)] = (int(f[11]) + int(f[12])) / tick
    out, todo = {}, [root]
    while todo:
        p = todo.pop()
        for c in kids.get(p, []):
            out[c] = cpu[c]
            todo.append(c)
    return out


def _kind(pid: int) -> str:
    """A Chromium process's --type (renderer, gpu-process, ...), "browser" for the main one."""
    try:
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().decode("utf-8", "replace")
    except OSError:
        return "gone"
    m = re.search(r"--type=([a-z-]+)", cmd)
    return m.group(1) if m else "browser"


def _open(driver, uri: str) -> Dict[str, float]:
    """One load of ``uri`` in the tab: ms from navigation start to the scripts run, the scene
    built and the first frame drawn, and the CPU seconds the browser's processes spent on it."""
    driver.get("about:blank")
    before = _tree_cpu(driver.service.process.pid)
    driver.get(uri)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 60:
        v = driver.execute_script("const v = window.ninbViewer; return v && v.stats.firstDrawMs !== null && v.stats")
        if v:
            after = _tree_cpu(driver.service.process.pid)
            delta = {p: t - before.get(p, 0.0) for p, t in after.items()}
            return {"first_draw_ms": float(v["firstDrawMs"]), "scripts_ms": float(v["scriptsMs"]),
                    "scene_ms": float(v["sceneMs"]), "cpu_s": sum(delta.values()),
                    "renderer_cpu_s": sum(t for p, t in delta.items() if _kind(p) == "renderer"),
                    "gpu_cpu_s": sum(t for p, t in delta.items() if _kind(p) == "gpu-process")}
        time.sleep(0.02)
    raise RuntimeError(f"{uri}: no frame drawn in 60 s")


def _play(driver, seconds: float = 3.0) -> dict:
    played = driver.execute_script(f"""
        const v = window.ninbViewer; v.setFrame(0); v.stats.played = []; const r0 = v.stats.renders; v.play();
        await new Promise(r => setTimeout(r, {int(seconds * 1000)}));
        v.pause();
        return [v.stats.played, v.stats.renders - r0, v.fps];""")
    ticks, renders, fps = played
    (t0, f0), (t1, f1) = ticks[0], ticks[-1]
    dt = (t1 - t0) / 1000
    return {"fps": fps, "advance_fps": (f1 - f0) / dt, "draws_per_s": renders / dt, "ratio": (f1 - f0) / dt / fps}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--json", default=None, help="also write the figures here")
    a = ap.parse_args(argv)
    why = browser.missing()
    if why:
        print(f"cannot run: {why}", file=sys.stderr)
        return 2
    import ninb
    from ninb.view import build_scene, motions_page, write_page
    from ninb.view.page import scene_page

    tmp = Path(tempfile.mkdtemp(prefix="bench-view-"))
    rows = []
    driver = browser.chromium()
    try:
        empty = build_scene([next(iter(_scenes().values()))[0][:1]])
        empty["motions"], empty["key_frames"], empty["ghosts"] = [], [], None
        empty_page = write_page(scene_page(empty), tmp / "empty.html", overwrite=True)
        for label, samples in _scenes().items():
            keys = ninb.Keyframes.from_motion(samples[0], [0, 40, 80, 127])
            text = motions_page(samples, keys, "bench")
            page = write_page(text, tmp / f"{label.split()[0]}.html", overwrite=True)
            scene = build_scene(samples, keys.frames.tolist(), key_positions=keys.positions)
            size = len(text.encode())
            opens, bases = [], []
            for _ in range(a.repeat):  # interleaved: a busy moment of the machine hits both
                opens.append(_open(driver, page.resolve().as_uri()))
                bases.append(_open(driver, empty_page.resolve().as_uri()))
            _open(driver, page.resolve().as_uri())
            play = _play(driver)
            errors = browser.console_errors(driver)

            def med(rows, key):
                return statistics.median(r[key] for r in rows)

            rows.append({"scene": label, "page_bytes": size, "scene_bytes": len(json.dumps(scene, separators=(",", ":"))),
                         "float_json_scene_bytes": _float_json_bytes(scene),
                         "open_ms_median": med(opens, "first_draw_ms"),
                         "open_ms_range": [min(r["first_draw_ms"] for r in opens), max(r["first_draw_ms"] for r in opens)],
                         "scripts_ms_median": med(opens, "scripts_ms"), "scene_ms_median": med(opens, "scene_ms"),
                         "open_cpu_s_median": med(opens, "cpu_s"), "renderer_cpu_s_median": med(opens, "renderer_cpu_s"),
                         "gpu_process_cpu_s_median": med(opens, "gpu_cpu_s"),
                         "empty_open_ms_median": med(bases, "first_draw_ms"), "empty_open_cpu_s_median": med(bases, "cpu_s"),
                         **play, "console_errors": len(errors), "loadavg_1min": os.getloadavg()[0]})
    finally:
        driver.quit()
    previews = []
    from ninb.viz import ffmpeg_path, render_gif, render_mp4

    for label, samples in _scenes().items():  # the preview pictures of the same samples
        for kind, fn in (("gif", render_gif), ("mp4", render_mp4 if ffmpeg_path() else None)):
            if fn is None:
                continue
            t0, c0 = time.perf_counter(), time.process_time()
            out = fn(samples, tmp / f"{label.split()[0]}.{kind}", key_frames=[0, 40, 80, 127], overwrite=True)
            previews.append({"scene": label, "kind": kind, "bytes": out.stat().st_size,
                             "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0})
    host = f"{platform.node()} {platform.machine()}, {platform.python_version()}"
    print(f"host: {host}, {os.cpu_count()} CPUs; chromium headless, SwiftShader WebGL; {a.repeat} loads each, medians")
    print("| scene | page MB | scene kB (as float JSON, ratio) | first frame ms [range] | scripts / scene built ms | "
          "browser CPU s: all (empty page) / renderer / GPU process | advance fps / motion fps | draws/s | load avg |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['scene']} | {r['page_bytes'] / 1e6:.3f} | {r['scene_bytes'] / 1e3:.0f} "
              f"({r['float_json_scene_bytes'] / 1e3:.0f}, {r['scene_bytes'] / r['float_json_scene_bytes']:.2f}) | "
              f"{r['open_ms_median']:.0f} [{r['open_ms_range'][0]:.0f}, {r['open_ms_range'][1]:.0f}] | "
              f"{r['scripts_ms_median']:.0f} / {r['scene_ms_median']:.0f} | "
              f"{r['open_cpu_s_median']:.2f} ({r['empty_open_cpu_s_median']:.2f}) / {r['renderer_cpu_s_median']:.2f} / "
              f"{r['gpu_process_cpu_s_median']:.2f} | "
              f"{r['advance_fps']:.2f} / {r['fps']:.0f} ({r['ratio']:.3f}) | {r['draws_per_s']:.0f} | {r['loadavg_1min']:.1f} |")
    print("\n| preview of the 4 samples | kB | wall s | Python CPU s |\n|---|---:|---:|---:|")
    for r in previews:
        print(f"| {r['scene']}, {r['kind']} | {r['bytes'] / 1e3:.0f} | {r['wall_s']:.2f} | {r['cpu_s']:.2f} |")
    if a.json:
        Path(a.json).write_text(json.dumps({"host": host, "rows": rows, "previews": previews}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
