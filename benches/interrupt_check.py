"""Interrupt ``ninb inbetween --preview`` at random moments and check that every time there is
either no output set or a complete one.

For each signal (SIGINT, SIGKILL) the script starts the command ``--trials`` times and sends the
signal after a delay drawn uniformly (seeded) from the duration of an uninterrupted run (the median
of the latest ones: three before the trials, and every trial that finished before its signal, so
the moments follow the machine's load), so they fall in start-up, model loading, sampling, writing
and the final move alike. After each
run the output folder must be absent, or hold exactly the N BVH files, the GIF and run.json, with
the SHA-256 run.json lists and a GIF that decodes to the right number of frames. After SIGINT
nothing else may be left beside it; after SIGKILL only a staging folder named
``.<out>.ninb-partial-<pid>-<token>``, which the next run in the same folder must remove.

    python benches/interrupt_check.py --trials 20 --seed 0
    python benches/interrupt_check.py --trials 20 --seed 1 --window 0.6 1.05   # late: sampling end, writing
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from PIL import Image

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("NINB_DATA", REPO.parent / "shared" / "data"))
PARTIAL = re.compile(r"^\..+\.ninb-partial-\d+-[0-9a-f]{8}$")


def _ninb() -> list:
    """The `ninb` console script as a user runs it. (Not `python -m ninb`: under -m, CPython 3.11
    exits by SIGINT after a KeyboardInterrupt that was caught, when it was raised inside code run
    by exec() of a string, as dataclasses do while modules import.)"""
    script = Path(sys.executable).parent / "ninb"
    return [str(script)] if script.is_file() else [sys.executable, "-m", "ninb"]


def command(args: argparse.Namespace, out: Path) -> list:
    return [*_ninb(), "inbetween", str(args.input), "--scale", "0.01", "--frames", args.frames, "--samples",
            str(args.samples), "--steps", str(args.steps), "--method", args.method, "--model", args.model,
            "--out", str(out), "--preview", "--quiet"]


def env() -> dict:
    e = dict(os.environ)
    e.setdefault("OMP_NUM_THREADS", "1")
    return e


def check_set(out: Path, n_samples: int, n_frames: int) -> str:
    """'none', 'complete', or a description of what is wrong."""
    if not out.exists():
        return "none"
    names = sorted(p.name for p in out.iterdir())
    try:
        doc = json.loads((out / "run.json").read_text())
    except (OSError, ValueError) as e:
        return f"broken: no readable run.json ({e}); holds {names}"
    bvhs = [n for n in names if n.endswith(".bvh")]
    gifs = [n for n in names if n.endswith(".gif")]
    if len(bvhs) != n_samples or len(gifs) != 1 or set(names) != set(doc["files"]) | {"run.json"}:
        return f"broken: holds {names}"
    import hashlib

    for n, digest in doc["files"].items():
        if hashlib.sha256((out / n).read_bytes()).hexdigest() != digest:
            return f"broken: {n} does not match run.json"
    with Image.open(out / gifs[0]) as im:
        if im.n_frames != n_frames:
            return f"broken: GIF has {im.n_frames} frames, expected {n_frames}"
    return "complete"


def _default_sigint() -> None:
    """The child handles Ctrl-C as in a terminal, even when this script runs as a background job
    (which starts with SIGINT ignored, and children inherit that)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _how_it_ended(rc: int, err: str) -> str:
    if rc == 0:
        return "finished (exit 0) before the signal"
    if rc == 130 and err.strip().endswith("ninb: interrupted") and "Traceback" not in err:
        return "exit 130 'ninb: interrupted'"
    if rc == -signal.SIGKILL:
        return "killed (SIGKILL)"
    if "Traceback" in err or "Original error was" in err:
        return f"exit {rc} with a traceback (Ctrl-C while Python imported ninb's dependencies)"
    return f"exit {rc}, stderr {err.strip().splitlines()[-1:]}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=20, help="interruptions per signal")
    ap.add_argument("--seed", type=int, default=0, help="seeds the moments")
    ap.add_argument("--input", default=str(DATA / "bandai" / "fixtures" / "dataset-2_walk_normal_003.bvh"))
    ap.add_argument("--frames", default="0,40,80,127")
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--method", default="img")
    ap.add_argument("--model", default="bandai-small")
    ap.add_argument("--window", type=float, nargs=2, default=(0.0, 1.0), metavar=("FROM", "TO"),
                    help="draw the moments from [FROM, TO] x the uninterrupted run's time (0.6 1.05: the writing)")
    a = ap.parse_args()
    n_frames = int(a.frames.split(",")[-1]) + 1
    rng = random.Random(a.seed)
    work = Path(tempfile.mkdtemp(prefix="ninb-interrupt-"))
    try:
        durations = []  # uninterrupted runs; the moments scale with the median of the last five
        for k in range(3):
            t0 = time.perf_counter()
            r = subprocess.run(command(a, work / f"ref{k}"), env=env(), capture_output=True, text=True)
            durations.append(time.perf_counter() - t0)
            if r.returncode != 0 or check_set(work / f"ref{k}", a.samples, n_frames) != "complete":
                print(r.stderr, file=sys.stderr)
                raise SystemExit("the uninterrupted reference run failed")
        full = statistics.median(durations)
        print(f"uninterrupted run: median {full:.2f} s of 3; {a.trials} interruptions per signal at "
              f"{a.window[0]:g}-{a.window[1]:g} x the median of the latest uninterrupted runs, seed {a.seed}")
        failures = 0
        for sig in (signal.SIGINT, signal.SIGKILL):
            counts = {"none": 0, "complete": 0}
            notes = {}
            stale_made = stale_removed = 0
            parent = work / sig.name
            parent.mkdir()
            stale_before: set = set()
            for k in range(a.trials):
                out = parent / f"out{k:02d}"
                moment = rng.uniform(a.window[0], a.window[1]) * statistics.median(durations[-5:])
                started = time.perf_counter()
                p = subprocess.Popen(command(a, out), env=env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                     text=True, preexec_fn=_default_sigint)
                time.sleep(moment)
                p.send_signal(sig)
                _, err = p.communicate()
                if p.returncode == 0:  # it finished first: the machine got faster; track its speed
                    durations.append(time.perf_counter() - started)
                state = check_set(out, a.samples, n_frames)
                left = sorted(q.name for q in parent.iterdir() if q.name.startswith("."))
                stale_removed += len(stale_before - set(left))  # the run just made cleaned the earlier ones
                if sig == signal.SIGINT:
                    bad_left = left  # Ctrl-C: nothing may be left beside the output folder
                else:
                    bad_left = [n for n in left if not PARTIAL.match(n)]
                    stale_made += len(set(left) - stale_before)
                stale_before = set(left)
                counts[state] = counts.get(state, 0) + 1
                how = _how_it_ended(p.returncode, err)
                notes[how] = notes.get(how, 0) + 1
                if state not in ("none", "complete") or bad_left:
                    failures += 1
                    print(f"  FAIL {sig.name} at {moment:.2f} s: {state}, left {bad_left}, {how}\n{err[-800:]}")
                elif how not in ("exit 130 'ninb: interrupted'", "finished (exit 0) before the signal", "killed (SIGKILL)"):
                    print(f"  note {sig.name} at {moment:.2f} s: {state}; {how}: {err.strip().splitlines()[-1:]} ")
            if sig == signal.SIGKILL:  # one more run in the same folder removes what the last kill left
                r = subprocess.run(command(a, parent / "after"), env=env(), capture_output=True, text=True)
                left = sorted(q.name for q in parent.iterdir() if q.name.startswith("."))
                stale_removed += len(stale_before - set(left))
                if r.returncode != 0 or left:
                    failures += 1
                    print(f"  FAIL: the run after the kills exited {r.returncode} and left {left}")
            extra = (f"; staging folders left by the kills {stale_made}, removed by the next run {stale_removed}"
                     if sig == signal.SIGKILL else "")
            print(f"{sig.name}: no output set {counts['none']}, complete set {counts['complete']}, broken "
                  f"{a.trials - counts['none'] - counts['complete']}{extra}")
            print("  ended: " + ", ".join(f"{k} x{v}" for k, v in sorted(notes.items())))
        print("every interrupted run left no output set or a complete one" if not failures else
              f"{failures} FAILURES")
        return 1 if failures else 0
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
