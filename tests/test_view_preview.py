"""The preview pictures (ninb.viz): the GIF and the MP4 in perspective, with the ground grid, the
root trajectory and the keys marked, on the model's rig and on others."""

import json
import shutil
import subprocess

import numpy as np
import pytest
from PIL import Image

import ninb
from data_paths import OTHER
from model_fixtures import require_fixture, walk_motion

from ninb.errors import NinbError
from ninb.viz import _COLOURS, _AXIS, _GHOST, _GRID, _KEY, _PATH, _POSE, _Preview, render_gif, render_mp4

KEYS = [0, 40, 95]


@pytest.fixture(scope="module")
def samples():
    m = walk_motion()
    return [m[i * 8:i * 8 + 96] for i in range(3)]


def _count(img, colour):
    return int((np.asarray(img.convert("RGB")) == np.array(_COLOURS[colour])).all(-1).sum())


def _gif_frame(path, k):
    with Image.open(path) as im:
        im.seek(k)
        return im.convert("RGB")


def test_gif_frames_are_the_drawn_frames_and_mark_ground_path_and_keys(samples, tmp_path):
    p = render_gif(samples, tmp_path / "p.gif", key_frames=KEYS)
    pv = _Preview(samples, KEYS, 320, 0.6, 0.35, 1)
    with Image.open(p) as im:
        assert im.n_frames == 96 and im.size == (3 * 320, 320)
    for k in (0, 1, 40, 77, 95):  # frames after the first hold only what changed: decoded, they are the picture
        want = np.asarray(pv.frame(k, "P").convert("RGB"))
        assert (np.asarray(_gif_frame(p, k)) == want).all(), k
    mid, key = _gif_frame(p, 20), _gif_frame(p, 40)
    assert _count(mid, _GRID) > 2000 and _count(mid, _AXIS) > 100  # the ground
    assert _count(mid, _PATH) > 300  # the root trajectory still ahead
    assert _count(mid, _GHOST) > 300  # the key poses as ghosts
    assert _count(mid, _POSE) > 800 and _count(key, _POSE) < _count(mid, _POSE) / 3  # blue, red at a key
    assert _count(key, _KEY) > 800
    # the figure moves between frames
    a = np.argwhere((np.asarray(mid) == _COLOURS[_POSE]).all(-1)[:, :320]).mean(0)
    b = np.argwhere((np.asarray(_gif_frame(p, 70)) == _COLOURS[_POSE]).all(-1)[:, :320]).mean(0)
    assert np.hypot(*(a - b)) > 10


def test_the_ground_is_seen_in_perspective(samples):
    """Parallel grid lines of equal length are drawn shorter the farther they are (an orthographic
    view draws them all alike)."""
    pv = _Preview(samples, KEYS, 320, 0.6, 0.35, 1)
    n_x = len(pv.grid) // 2  # first the lines along z, one per x, then those along x
    lengths = np.linalg.norm(pv.grid[:, 1] - pv.grid[:, 0], axis=-1)
    along_z = lengths[:n_x]
    assert along_z.max() / along_z.min() > 1.05 or lengths[n_x:].max() / lengths[n_x:].min() > 1.05


def test_grid_steps_are_a_metre_in_the_files_units():
    from ninb.viz import _grid_step

    assert _grid_step(1.6) == 1.0 and _grid_step(160.0) == 100.0 and _grid_step(28.0) == 10.0
    assert _grid_step(0.0) == 1.0 and _grid_step(float("nan")) == 1.0


@pytest.mark.parametrize("name", ["mixamo_bvh-python.bvh", "cmu_131_01.bvh"])
def test_preview_of_another_rig(tmp_path, name):
    from ninb.io.bvh import load_bvh

    m = load_bvh(require_fixture(OTHER / name))[:64]
    p = render_gif([m], tmp_path / "p.gif", key_frames=[0, 63], size=200)
    frame = _gif_frame(p, 10)  # 120 fps: every third frame is shown
    assert _count(frame, _POSE) > 150 and _count(frame, _GRID) > 300 and _count(frame, _GHOST) > 100


def test_gif_and_errors(samples, tmp_path):
    with pytest.raises(NinbError, match="no motions"):
        render_gif([], tmp_path / "p.gif")
    with pytest.raises(NinbError, match="size"):
        render_gif(samples, tmp_path / "p.gif", size=8)
    (tmp_path / "p.gif").write_bytes(b"keep")
    with pytest.raises(NinbError, match="exists"):
        render_gif(samples, tmp_path / "p.gif")
    assert (tmp_path / "p.gif").read_bytes() == b"keep"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["p.gif"]


needs_ffmpeg = pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="no ffmpeg on PATH (Debian: apt-get install ffmpeg)")


def _probe(path):
    out = subprocess.run(["ffprobe", "-v", "error", "-count_frames", "-show_entries",
                          "stream=codec_name,width,height,r_frame_rate,nb_read_frames,pix_fmt", "-of", "json", str(path)],
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout)["streams"][0]


@needs_ffmpeg
@pytest.mark.parametrize("fps", [30.0, 120.0])
def test_mp4_has_every_frame_at_the_motions_rate(samples, tmp_path, fps):
    ms = [ninb.Motion(m.skeleton, m.local_rot, m.root_pos, fps=fps, scale=m.scale, name=m.name) for m in samples[:2]]
    p = render_mp4(ms, tmp_path / "p.mp4", key_frames=KEYS, size=161)  # odd: padded to even for H.264
    s = _probe(p)
    assert s["codec_name"] == "h264" and s["pix_fmt"] == "yuv420p"
    assert (s["width"], s["height"]) == (322, 162)
    assert s["r_frame_rate"] == f"{int(fps)}/1" and int(s["nb_read_frames"]) == 96
    assert sorted(x.name for x in tmp_path.iterdir()) == ["p.mp4"]


@needs_ffmpeg
def test_mp4_frames_show_the_picture(samples, tmp_path):
    p = render_mp4(samples[:1], tmp_path / "p.mp4", key_frames=KEYS)
    png = tmp_path / "f.png"
    subprocess.run(["ffmpeg", "-v", "error", "-i", str(p), "-vf", "select=eq(n\\,20)", "-frames:v", "1", str(png)], check=True)
    got = np.asarray(Image.open(png).convert("RGB")).astype(int)
    want = np.asarray(_Preview(samples[:1], KEYS, 320, 0.6, 0.35, 1).frame(20, "RGB")).astype(int)
    assert np.abs(got - want).mean() < 6  # H.264 at crf 23: close to the drawn frame


def test_mp4_without_ffmpeg_names_it(samples, tmp_path, monkeypatch):
    import ninb.viz as viz

    monkeypatch.setattr(viz.shutil, "which", lambda name: None)
    with pytest.raises(NinbError, match="ffmpeg is not on PATH"):
        render_mp4(samples, tmp_path / "p.mp4")
    assert list(tmp_path.iterdir()) == []


@needs_ffmpeg
def test_mp4_interrupted_or_failing_leaves_no_file(samples, tmp_path, monkeypatch):
    import ninb.viz as viz

    calls = [0]
    real = viz._Preview.frame

    def interrupt_later(self, t, mode):
        calls[0] += 1
        if calls[0] == 5:
            raise KeyboardInterrupt
        return real(self, t, mode)

    monkeypatch.setattr(viz._Preview, "frame", interrupt_later)
    with pytest.raises(KeyboardInterrupt):
        render_mp4(samples, tmp_path / "p.mp4")
    assert list(tmp_path.iterdir()) == []
    monkeypatch.undo()
    with pytest.raises(NinbError, match="crf"):
        render_mp4(samples, tmp_path / "p.mp4", crf=99)
    monkeypatch.setattr(viz, "ffmpeg_path", lambda: "false")  # a program that fails at once
    with pytest.raises(NinbError, match="ffmpeg failed"):
        render_mp4(samples, tmp_path / "p.mp4")
    assert list(tmp_path.iterdir()) == []
