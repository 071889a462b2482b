"""`ninb view` and the page it writes, without a browser: the scene inlined in the page, the
display unit of any rig, and the command's errors (tests/test_view_browser.py opens the pages)."""

import json
import re

import numpy as np
import pytest

from data_paths import OTHER
from model_fixtures import WALK, require_fixture, walk_motion

from ninb.cli import main
from ninb.errors import NinbError
from ninb.view.scene import build_scene, decode_positions, display_scale, encode_positions


def _scene_of(page_text):
    m = re.search(r'<script type="application/json" id="ninb-scene">(.*?)</script>', page_text, re.S)
    assert m, "no inlined scene"
    return json.loads(m.group(1).replace("<\\/", "</"))


def test_positions_round_trip_within_half_a_step():
    rng = np.random.default_rng(0)
    pos = rng.normal(size=(7, 5, 3)) * 3.0
    enc = encode_positions(pos)
    back = decode_positions(enc, 7, 5)
    assert np.abs(back - pos).max() <= enc["step"] / 2 + 1e-12
    assert enc["step"] == pytest.approx((pos.reshape(-1, 3).max(0) - pos.reshape(-1, 3).min(0)).max() / 65535)
    with pytest.raises(NinbError, match="finite"):
        encode_positions(np.full((2, 3, 3), np.nan))
    with pytest.raises(NinbError, match="shape"):
        encode_positions(np.zeros((0, 3, 3)))


@pytest.mark.parametrize("name, per", [("mixamo_bvh-python.bvh", 0.01), ("cmu_131_01.bvh", 0.0254 / 0.45),
                                       ("cmu_131_01_metres.bvh", 1.0)])
def test_display_unit_of_other_rigs(name, per):
    from ninb.io.bvh import load_bvh

    m = load_bvh(require_fixture(OTHER / name))
    assert display_scale(m.global_positions()[:1], m.scale) == pytest.approx(per)
    assert display_scale(m.global_positions()[:1], 0.5) == 1.0  # loaded with a scale: metres already


def test_bandai_in_cm_is_shown_in_metres():
    from ninb.io.bvh import load_bvh

    raw = load_bvh(require_fixture(WALK))
    assert display_scale(raw.global_positions()[:1], raw.scale) == 0.01
    scene = build_scene([raw], [0, 10])
    pos = decode_positions(scene["motions"][0]["positions"], raw.n_frames, raw.n_joints)
    assert 1.0 < pos[0, :, 1].max() - pos[0, :, 1].min() < 2.0


def test_scene_refuses_keys_outside_the_motion():
    m = walk_motion()[:20]
    with pytest.raises(NinbError, match="key frame 20"):
        build_scene([m], [0, 20])
    with pytest.raises(NinbError, match="nothing to show"):
        build_scene([], [0])


def test_view_of_a_file_writes_a_page_beside_it(tmp_path, capsys):
    from ninb.io.bvh import save_bvh

    src = tmp_path / "walk.bvh"
    save_bvh(walk_motion()[:50], src)
    assert main(["view", str(src), "--frames", "0,25,49"]) == 0
    page = tmp_path / "walk.html"
    assert capsys.readouterr().out.strip() == str(page)
    text = page.read_text()
    assert "three.js" in text.lower() and "<script src" not in text  # everything inlined
    scene = _scene_of(text)
    assert scene["key_frames"] == [0, 25, 49] and scene["motions"][0]["frames"] == 50
    assert len(scene["motions"][0]["joints"]) == 21 and scene["ghosts"]["frames"] == 3

    # the page exists: refused without --overwrite, kept as it was
    assert main(["view", str(src)]) == 2
    assert "exists" in capsys.readouterr().err and page.read_text() == text
    assert main(["view", str(src), "--overwrite"]) == 0


def test_view_of_an_output_folder_marks_its_keys(tmp_path, capsys):
    from ninb.io.bvh import save_bvh

    out = tmp_path / "run"
    out.mkdir()
    for i in range(2):
        save_bvh(walk_motion()[i:i + 40], out / f"s_{i:02d}.bvh")
    (out / "run.json").write_text(json.dumps({"files": {"s_00.bvh": "x", "s_01.bvh": "y"}, "frames": [0, 39], "scale": 0.01}))
    assert main(["view", str(out)]) == 0
    scene = _scene_of((out / "view.html").read_text())
    assert scene["key_frames"] == [0, 39] and [m["name"] for m in scene["motions"]] == ["s_00", "s_01"]

    for bad in ('{"files": {"s_00.bvh": "x"}, "frames": ["a"]}', "[1, 2]", "{not json"):
        (out / "run.json").write_text(bad)
        assert main(["view", str(out), "--overwrite"]) == 2
        err = capsys.readouterr().err
        assert err.startswith("ninb: error:") and "run.json" in err and "Traceback" not in err, err


@pytest.mark.parametrize("args, words", [
    (["nowhere.bvh"], ["nowhere.bvh", "not found"]),
    (["{dir}"], ["run.json"]),
    (["{walk}", "--frames", "0,5000"], ["--frames", "5000", "outside"]),
])
def test_view_errors_are_one_line(tmp_path, capsys, args, words):
    from ninb.io.bvh import save_bvh

    walk = tmp_path / "w.bvh"
    save_bvh(walk_motion()[:30], walk)
    (tmp_path / "d").mkdir()
    argv = ["view"] + [a.format(dir=tmp_path / "d", walk=walk) for a in args]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("ninb: error:") and len(err.strip().splitlines()) == 1, err
    for w in words:
        assert w in err, err


def test_a_name_cannot_close_the_pages_script(tmp_path):
    from ninb.view import write_motions_page

    m = walk_motion()[:10]
    m.name = "</script><script>alert(1)</script>"
    text = write_motions_page([m], tmp_path / "p.html").read_text()
    assert "</script><script>alert(1)" not in text
    assert _scene_of(text)["motions"][0]["name"] == m.name
