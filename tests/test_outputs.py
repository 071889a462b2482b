"""Output files: the all-or-nothing set writer (ninb.outputs) and the streamed preview GIF (ninb.viz)."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import weakref
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from ninb.errors import NinbError
from ninb.outputs import PARTIAL_MARK, RUN_FILE, OutputError, OutputSet, check_target, clean_stale, sha256_file


def _names(folder: Path):
    return sorted(p.name for p in folder.iterdir())


def _write(text: str):
    return lambda p: Path(p).write_text(text)


def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


# --- the set writer ---------------------------------------------------------------------------------

@pytest.fixture(autouse=True)
def _sigint_raises_keyboard_interrupt():
    """Python keeps SIGINT ignored when its parent ignored it (a job started with ``&`` or
    nohup from a script), and then no Ctrl-C test can see a KeyboardInterrupt; install
    Python's own handler for each test and put back whatever was there."""
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, old)


def test_commit_moves_the_whole_set_into_place(tmp_path):
    target = tmp_path / "out"
    with OutputSet(target) as s:
        s.write("a.bvh", _write("A"))
        s.write("b.gif", _write("B"))
        assert not target.exists()  # nothing visible before the commit
        paths = s.commit({"seed": 7})
    assert _names(tmp_path) == ["out"]
    assert _names(target) == ["a.bvh", "b.gif", RUN_FILE]
    assert paths == [target / "a.bvh", target / "b.gif", target / RUN_FILE]
    doc = json.loads((target / RUN_FILE).read_text())
    assert doc["seed"] == 7 and doc["ninb"]
    assert doc["files"] == {"a.bvh": sha256_file(target / "a.bvh"), "b.gif": sha256_file(target / "b.gif")}


@pytest.mark.parametrize("exc", [RuntimeError("boom"), KeyboardInterrupt()])
def test_an_exception_or_ctrl_c_leaves_nothing(tmp_path, exc):
    target = tmp_path / "out"
    with pytest.raises(type(exc)):
        with OutputSet(target) as s:
            s.write("a.bvh", _write("A"))
            raise exc
    assert _names(tmp_path) == []


def test_leaving_without_commit_leaves_nothing(tmp_path):
    with OutputSet(tmp_path / "out") as s:
        s.write("a.bvh", _write("A"))
    assert _names(tmp_path) == []


def test_a_full_disk_is_a_clean_error_and_leaves_nothing(tmp_path):
    def full(p):
        Path(p).write_bytes(b"half")
        raise OSError(errno.ENOSPC, "No space left on device", str(p))

    with pytest.raises(OutputError, match=r"out.*could not write b.gif \(No space left on device\); nothing was written"):
        with OutputSet(tmp_path / "out") as s:
            s.write("a.bvh", _write("A"))
            s.write("b.gif", full)
    assert _names(tmp_path) == []


def test_a_full_disk_at_commit_leaves_nothing(tmp_path, monkeypatch):
    import ninb.outputs as outputs

    def no_space(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(OutputError, match="No space left on device"):
        with OutputSet(tmp_path / "out") as s:
            s.write("a.bvh", _write("A"))
            monkeypatch.setattr(outputs.json, "dump", no_space)
            s.commit()
    assert _names(tmp_path) == []


def test_file_names_stay_inside_the_set(tmp_path):
    with OutputSet(tmp_path / "out") as s:
        for bad in ("../x", "a/b", "", ".", "..", RUN_FILE):
            with pytest.raises(NinbError):
                s.path(bad)
    with pytest.raises(NinbError):
        s.path("a.bvh")  # after the block


def test_an_empty_existing_folder_is_filled(tmp_path):
    (tmp_path / "out").mkdir()
    with OutputSet(tmp_path / "out") as s:
        s.write("a.bvh", _write("A"))
        s.commit()
    assert _names(tmp_path / "out") == ["a.bvh", RUN_FILE]


@pytest.mark.parametrize("exchange", [True, False], ids=["renameat2", "rename-aside"])
def test_overwrite_replaces_an_earlier_set_whole(tmp_path, monkeypatch, exchange):
    import ninb.outputs as outputs

    if not exchange:
        monkeypatch.setattr(outputs, "_exchange", lambda a, b: False)
    target = tmp_path / "out"
    with OutputSet(target) as s:
        s.write("a.bvh", _write("old"))
        s.write("old-only.gif", _write("old"))
        s.commit({"seed": 1})
    with pytest.raises(OutputError, match="exists.*--overwrite"):
        OutputSet(target)
    with OutputSet(target, overwrite=True) as s:
        s.write("a.bvh", _write("new"))
        s.commit({"seed": 2})
    assert _names(tmp_path) == ["out"]  # the old set is gone, nothing staged is left
    assert _names(target) == ["a.bvh", RUN_FILE]
    assert (target / "a.bvh").read_text() == "new" and json.loads((target / RUN_FILE).read_text())["seed"] == 2


def test_overwrite_never_deletes_files_ninb_did_not_write(tmp_path):
    target = tmp_path / "out"
    with OutputSet(target) as s:
        s.write("a.bvh", _write("A"))
        s.commit()
    (target / "notes.txt").write_text("mine")
    with pytest.raises(OutputError, match="not an earlier ninb output set"):
        OutputSet(target, overwrite=True)
    (tmp_path / "plain").mkdir()
    (tmp_path / "plain" / "x.bvh").write_text("mine")
    with pytest.raises(OutputError, match="not an earlier ninb output set"):
        OutputSet(tmp_path / "plain", overwrite=True)
    assert (target / "notes.txt").read_text() == "mine" and (tmp_path / "plain" / "x.bvh").read_text() == "mine"


def test_a_folder_filled_meanwhile_is_kept_and_reported(tmp_path):
    target = tmp_path / "out"
    with pytest.raises(OutputError, match="filled by someone else"):
        with OutputSet(target) as s:
            s.write("a.bvh", _write("A"))
            target.mkdir()
            (target / "theirs.txt").write_text("theirs")
            s.commit()
    assert _names(tmp_path) == ["out"] and _names(target) == ["theirs.txt"]


def test_the_working_folder_is_never_the_target(tmp_path, monkeypatch):
    empty = tmp_path / "empty"
    empty.mkdir()
    monkeypatch.chdir(empty)
    for target in (".", str(empty), str(tmp_path)):
        with pytest.raises(OutputError, match="working folder"):
            check_target(target)


def test_missing_parent_folders_are_created(tmp_path):
    with OutputSet(tmp_path / "a" / "b" / "out") as s:
        s.write("x.bvh", _write("X"))
        s.commit()
    assert _names(tmp_path / "a" / "b" / "out") == [RUN_FILE, "x.bvh"]


@pytest.mark.parametrize("make, words", [
    (lambda t: (t / "f").write_text("x") and t / "f", "is a file"),
    (lambda t: (t / "f").write_text("x") and t / "f" / "sub" / "out", "is a file"),
    (lambda t: t / ("n" * 300), "too long"),
    (lambda t: t / ("n" * 240), "too long to stage"),
    (lambda t: "", "empty"),
    (lambda t: "/", "root"),
])
def test_check_target_refuses_before_any_work(tmp_path, make, words):
    with pytest.raises(OutputError, match=words):
        check_target(make(tmp_path), what="--out")
    assert _names(tmp_path) in ([], ["f"])


# --- interrupted runs: stale staging folders ------------------------------------------------------------
def test_stale_staging_of_a_dead_process_is_removed_by_the_next_set(tmp_path):
    stale = tmp_path / f".out{PARTIAL_MARK}{_dead_pid()}-0123abcd"
    stale.mkdir()
    (stale / "a_00.bvh").write_text("half")
    alive = tmp_path / f".out{PARTIAL_MARK}{os.getppid()}-89abcdef"  # a live process (our parent)
    alive.mkdir()
    unrelated = tmp_path / ".out.ninb-partial-notapid"
    unrelated.mkdir()
    with OutputSet(tmp_path / "out") as s:
        assert not stale.exists()
        s.write("a.bvh", _write("A"))
        s.commit()
    assert alive.is_dir() and unrelated.is_dir()
    assert clean_stale(tmp_path) == []


def test_a_killed_writer_leaves_only_a_recognisable_staging_folder(tmp_path):
    """kill -9 in the middle of a set: the target does not exist; the staging folder is named
    with the dead pid and the next set removes it."""
    code = (
        "import os, signal, sys\n"
        "from pathlib import Path\n"
        "from ninb.outputs import OutputSet\n"
        "with OutputSet(Path(sys.argv[1])) as s:\n"
        "    s.write('a_00.bvh', lambda p: Path(p).write_text('A'))\n"
        "    os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path / "out")], capture_output=True, timeout=60)
    assert r.returncode == -signal.SIGKILL
    left = _names(tmp_path)
    assert len(left) == 1 and left[0].startswith(".out" + PARTIAL_MARK), left
    removed = clean_stale(tmp_path)
    assert [p.name for p in removed] == left and _names(tmp_path) == []


def test_sigint_during_the_move_is_held_until_it_is_done(tmp_path, monkeypatch):
    """Ctrl-C arriving while the set is moved into place: the move completes, then the
    KeyboardInterrupt is raised (the set is complete, not half moved)."""
    import ninb.outputs as outputs

    real = outputs.os.rename

    def rename_then_interrupt(a, b):
        os.kill(os.getpid(), signal.SIGINT)
        real(a, b)

    target = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        with OutputSet(target) as s:
            s.write("a.bvh", _write("A"))
            monkeypatch.setattr(outputs.os, "rename", rename_then_interrupt)
            s.commit()
    assert _names(tmp_path) == ["out"] and _names(target) == ["a.bvh", RUN_FILE]


def test_deferred_interrupts_hold_ctrl_c_until_the_block_ends():
    from ninb.outputs import deferred_interrupts

    done = []
    with pytest.raises(KeyboardInterrupt):
        with deferred_interrupts():
            os.kill(os.getpid(), signal.SIGINT)
            done.append("after the signal")  # still runs: the interrupt waits for the block's end
    assert done == ["after the signal"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


# --- the preview GIF ------------------------------------------------------------------------------------
def _motion(n_frames: int, fps: float):
    from ninb.motion import Motion, Skeleton

    sk = Skeleton(["hips", "spine", "head"], [-1, 0, 1], np.array([[0, 0, 0], [0, 0.3, 0], [0, 0.3, 0]], float))
    rot = np.zeros((n_frames, 3, 4))
    rot[..., 3] = 1.0
    root = np.zeros((n_frames, 3))
    root[:, 0] = np.linspace(0, 1, n_frames)
    return Motion(sk, rot, root, fps=fps)


def _durations(path: Path):
    with Image.open(path) as im:
        out = []
        for k in range(im.n_frames):
            im.seek(k)
            out.append(im.info["duration"])
        return out


@pytest.mark.parametrize("fps", [24.0, 25.0, 30.0, 30.00003, 50.0])
def test_gif_delays_track_the_frame_rate(fps):
    from ninb.viz import gif_delays

    d = gif_delays(128, fps)
    assert len(d) == 128 and min(d) >= 2
    for n in range(1, 129):  # every prefix ends within half a centisecond of n / fps
        assert abs(sum(d[:n]) - 100.0 * n / fps) <= 0.5 + 1e-6
    assert round(100.0 / fps) * 128 != sum(d) or 100.0 / fps == round(100.0 / fps)  # the old constant was off


def test_preview_plays_at_the_motions_rate(tmp_path):
    from ninb.viz import render_gif

    p = render_gif([_motion(128, 30.0)] * 2, tmp_path / "p.gif", key_frames=[0, 127])
    d = _durations(p)
    assert len(d) == 128
    assert abs(sum(d) - 1000.0 * 128 / 30.0) <= 10  # 4.267 s, not the 3.84 s of 30 ms frames
    assert _names(tmp_path) == ["p.gif"]


@pytest.mark.parametrize("fps, step", [(60.0, 2), (120.0, 3)])
def test_fast_motions_drop_frames_instead_of_too_short_delays(tmp_path, fps, step):
    from ninb.viz import render_gif

    p = render_gif([_motion(120, fps)], tmp_path / "p.gif")
    d = _durations(p)
    assert len(d) == -(-120 // step) and min(d) >= 20
    assert abs(sum(d) - 1000.0 * 120 / fps) <= 10


def test_preview_memory_is_one_frame_not_all(tmp_path, monkeypatch):
    """Frames are drawn, written and dropped one at a time (Pillow's save_all kept all of them:
    2.8 GB at 32 samples)."""
    import ninb.viz as viz

    real_new = viz.Image.new
    alive = set()
    peak = [0]

    def tracked(*a, **k):
        im = real_new(*a, **k)
        key = id(im)
        alive.add(key)
        weakref.finalize(im, alive.discard, key)
        peak[0] = max(peak[0], len(alive))
        return im

    monkeypatch.setattr(viz.Image, "new", tracked)
    viz.render_gif([_motion(100, 30.0)] * 3, tmp_path / "p.gif")
    assert peak[0] <= 3
    assert len(_durations(tmp_path / "p.gif")) == 100


def test_preview_caps_the_tiles(tmp_path):
    from ninb.viz import MAX_TILES, render_gif

    p = render_gif([_motion(4, 30.0)] * (MAX_TILES + 6), tmp_path / "p.gif", size=32)
    with Image.open(p) as im:
        assert im.size == (32 * 8, 32 * (MAX_TILES // 8))


def test_preview_interrupted_leaves_no_file(tmp_path, monkeypatch):
    import ninb.viz as viz

    calls = [0]
    real = viz.GifImagePlugin.getdata

    def interrupt_later(*a, **k):
        calls[0] += 1
        if calls[0] == 5:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(viz.GifImagePlugin, "getdata", interrupt_later)
    with pytest.raises(KeyboardInterrupt):
        viz.render_gif([_motion(30, 30.0)], tmp_path / "p.gif")
    assert _names(tmp_path) == []
