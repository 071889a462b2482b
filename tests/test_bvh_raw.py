"""Raw BVH reading/writing (ninb.io.raw over the Rust parser)."""

from __future__ import annotations

import glob
import io
import os
import re
import tarfile
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ninb import _native
from ninb.errors import BvhError, NinbValueError, ShapeError
from ninb.io.raw import (
    RawBvh,
    format_raw,
    iter_tar_xz,
    read_raw,
    read_raw_bytes,
    read_raw_many,
    read_raw_many_bytes,
    write_raw,
)

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("NINB_DATA", ROOT.parent / "shared" / "data"))
FIXTURES = sorted(glob.glob(str(DATA / "bandai" / "fixtures" / "*.bvh")))
CMU = sorted(glob.glob(str(DATA / "other" / "*.bvh")))
ALL = FIXTURES + CMU
REGRESSIONS = sorted(
    p for p in glob.glob(str(ROOT / "tests" / "fuzz_regressions" / "*")) if not p.endswith("README.md")
)

needs_data = pytest.mark.skipif(len(FIXTURES) != 16 or len(CMU) < 3, reason=f"BVH data not found under {DATA}")

SIX = ["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"]

SMALL = (
    "HIERARCHY\n"  # 1
    "ROOT Hips\n"  # 2
    "{\n"  # 3
    "\tOFFSET 0 0 0\n"  # 4
    "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"  # 5
    "\tJOINT Spine\n"  # 6
    "\t{\n"  # 7
    "\t\tOFFSET 0 10.5 0\n"  # 8
    "\t\tCHANNELS 3 Zrotation Xrotation Yrotation\n"  # 9
    "\t\tEnd Site\n"  # 10
    "\t\t{\n"  # 11
    "\t\t\tOFFSET 0 5 0\n"  # 12
    "\t\t}\n"  # 13
    "\t}\n"  # 14
    "}\n"  # 15
    "MOTION\n"  # 16
    "Frames: 2\n"  # 17
    "Frame Time: 0.0333333\n"  # 18
    "1 2 3 4 5 6 7 8 9\n"  # 19
    "-1 -2 -3 -4 -5 -6 -7 -8 -9\n"  # 20
)


def assert_same(a: RawBvh, b: RawBvh, tol: float = 1e-4) -> None:
    assert a.names == b.names
    np.testing.assert_array_equal(a.parents, b.parents)
    assert a.channels == b.channels
    assert [e is None for e in a.end_sites] == [e is None for e in b.end_sites]
    for ea, eb in zip(a.end_sites, b.end_sites):
        if ea is not None:
            np.testing.assert_allclose(ea, eb, atol=tol, rtol=0)
    np.testing.assert_allclose(a.offsets, b.offsets, atol=tol, rtol=0)
    assert a.frames.shape == b.frames.shape
    np.testing.assert_allclose(a.frames, b.frames, atol=tol, rtol=0)
    assert abs(a.frame_time - b.frame_time) < 1e-9


# ---------------------------------------------------------------- real files


@needs_data
@pytest.mark.parametrize("path", ALL, ids=os.path.basename)
def test_real_files_parse(path):
    raw = read_raw(path)
    assert raw.frames.dtype == np.float64 and raw.frames.ndim == 2
    assert raw.frames.shape[1] == raw.n_channels
    assert raw.parents.dtype == np.int32 and raw.parents.shape == (raw.n_joints,)
    assert raw.offsets.shape == (raw.n_joints, 3)
    assert raw.parents[0] == -1 and all(raw.parents[j] < j for j in range(raw.n_joints))
    assert np.isfinite(raw.frames).all()


@needs_data
@pytest.mark.parametrize("path", FIXTURES, ids=os.path.basename)
def test_bandai_facts(path):
    raw = read_raw(path)
    assert raw.n_joints == 22
    assert raw.names[0] == "joint_Root" and raw.names[1] == "Hips"
    for name in ["Spine", "Chest", "Neck", "Head"] + [
        f"{b}_{s}" for b in ["Shoulder", "UpperArm", "LowerArm", "Hand", "UpperLeg", "LowerLeg", "Foot", "Toes"] for s in "LR"
    ]:
        assert name in raw.names
    assert all(c == SIX for c in raw.channels)
    assert all(raw.euler_order(j) == "ZXY" for j in range(22))
    ends = [e for e in raw.end_sites if e is not None]
    assert len(ends) == 5 and all(e == (0.0, 0.0, 0.0) for e in ends)
    assert abs(raw.frame_time - 1 / 30) < 1e-4
    hips_y = raw.frames[:, raw.position_channels("Hips")[1]]
    assert 80 < np.median(hips_y) < 100
    assert raw.channel_offsets().tolist() == list(range(0, 132, 6))


@needs_data
def test_cmu_01_01():
    raw = read_raw(DATA / "other" / "cmu_01_01_fairmotion.bvh")
    assert raw.n_joints == 31
    assert raw.n_frames == 2752
    assert abs(raw.frame_time - 1 / 120) < 1e-6
    assert len(raw.channels[0]) == 6
    for j in range(1, 31):
        assert raw.channels[j] == ["Zrotation", "Yrotation", "Xrotation"]
        assert raw.euler_order(j) == "ZYX"
        assert raw.position_channels(j) == []
    assert raw.position_channels(0) == [0, 1, 2]
    assert raw.frames.shape == (2752, 6 + 30 * 3)


@needs_data
@pytest.mark.parametrize("path", ALL, ids=os.path.basename)
def test_round_trip(path, tmp_path):
    a = read_raw(path)
    b = read_raw_bytes(format_raw(a).encode(), "formatted")
    assert_same(a, b)
    out = tmp_path / "out.bvh"
    write_raw(a, out)
    text = out.read_bytes()
    assert b"\r" not in text and text.startswith(b"HIERARCHY\n")
    assert_same(a, read_raw(out))


@needs_data
def test_read_many_and_bytes_agree():
    many = read_raw_many(ALL)
    assert [r.names for r in many] == [read_raw(p).names for p in ALL]
    items = [(os.path.basename(p), Path(p).read_bytes()) for p in ALL]
    for a, b in zip(many, read_raw_many_bytes(items)):
        assert_same(a, b, tol=0)


@needs_data
def test_loading_does_not_modify_input():
    p = FIXTURES[0]
    before = (Path(p).read_bytes(), os.stat(p).st_mtime_ns)
    read_raw(p)
    read_raw_many([p, p])
    assert (Path(p).read_bytes(), os.stat(p).st_mtime_ns) == before
    data = bytearray(before[0])
    read_raw_bytes(data, "x")
    assert bytes(data) == before[0]


# ---------------------------------------------------------------- text variants


def test_small_layout():
    r = read_raw_bytes(SMALL.encode(), "small")
    assert r.names == ["Hips", "Spine"]
    assert r.parents.tolist() == [-1, 0]
    assert r.end_sites == [None, (0.0, 5.0, 0.0)]
    assert r.channel_offsets().tolist() == [0, 6]
    assert r.euler_order(1) == "ZXY" and r.position_channels(1) == []
    assert r.rotation_channels("Spine") == [6, 7, 8]
    assert r.frames[1, 8] == -9.0


def _sci(text: str) -> str:
    """Motion values in scientific notation (``1.000000e+00``), offsets with ``E``."""
    head, motion = text.split("Frame Time:", 1)
    ft, rows = motion.split("\n", 1)
    num = re.compile(r"(?<![\w.])-?\d+(\.\d+)?(?![\w.])")
    rows = num.sub(lambda m: f"{float(m.group(0)):.6e}", rows)
    head = re.sub(r"OFFSET ([^\n]*)", lambda m: "OFFSET " + " ".join(f"{float(v):.6E}" for v in m.group(1).split()), head)
    return head + "Frame Time:" + ft + "\n" + rows


@pytest.mark.parametrize(
    "transform",
    [
        lambda s: s.replace("\n", "\r\n"),
        lambda s: s.replace(" ", "\t"),
        lambda s: s.replace("\t", "    "),
        lambda s: s.replace("\n", "  \n"),
        lambda s: _sci(s),
        lambda s: "\ufeff" + s,
        lambda s: s + "\n\n",
    ],
    ids=["crlf", "tabs", "spaces", "trailing-ws", "sci", "bom", "blank-tail"],
)
def test_text_variants(transform):
    base = read_raw_bytes(SMALL.encode(), "small")
    other = read_raw_bytes(transform(SMALL).encode(), "variant")
    assert_same(base, other, tol=1e-12)


@needs_data
def test_fixture_crlf_sci_variant():
    text = Path(FIXTURES[0]).read_text()
    base = read_raw_bytes(text.encode(), "a")
    crlf = read_raw_bytes(text.replace("\n", "\r\n").replace(" ", "\t").encode(), "b")
    assert_same(base, crlf, tol=0)
    head, motion = text.split("MOTION", 1)
    sci = re.sub(r"(?<!\S)-?\d+\.\d+(e[-+]?\d+)?(?!\S)", lambda m: f"{float(m.group(0)):.9e}", motion)
    assert_same(base, read_raw_bytes((head + "MOTION" + sci).encode(), "c"), tol=1e-6)


def test_end_site_with_name_and_inline_brace():
    a = read_raw_bytes(SMALL.encode(), "a")
    b = read_raw_bytes(SMALL.replace("\t\tEnd Site\n\t\t{", "\t\tEnd Site Head_end\n\t\t{").encode(), "b")
    c = read_raw_bytes(SMALL.replace("\t\tEnd Site\n\t\t{", "\t\tEnd Site {").encode(), "c")
    assert_same(a, b, tol=0)
    assert_same(a, c, tol=0)


def test_zero_channel_joints_and_inline_brace():
    text = (
        "HIERARCHY\nROOT A {\n OFFSET 0 0 0\n CHANNELS 3 Yposition Xrotation Zposition\n"
        " JOINT B C\n {\n  OFFSET 1 2 3\n  CHANNELS 0\n  End Site\n  {\n   OFFSET 0 0 1\n  }\n }\n}\n"
        "MOTION\nFrames: 1\nFrame Time: 0.5\n1 2 3\n"
    )
    r = read_raw_bytes(text.encode(), "t")
    assert r.names == ["A", "B C"]
    assert r.channels == [["Yposition", "Xrotation", "Zposition"], []]
    assert r.position_channels(0) == [0, 2]  # Y (col 0) then Z (col 2)
    assert r.euler_order(0) == "X"
    assert_same(r, read_raw_bytes(format_raw(r).encode(), "u"), tol=0)


# ---------------------------------------------------------------- bad input

BAD = {
    # name: (text, expected line)
    "empty": ("", 1),
    "whitespace-only": ("\n\n  \n", 3),
    "truncated-hierarchy": (SMALL[: SMALL.index("\t\tEnd Site")], 9),
    "truncated-motion-mid-line": (SMALL[: SMALL.index("-4 -5")], 20),
    "truncated-before-motion-rows": (SMALL[: SMALL.index("1 2 3")], 18),
    "channel-count-too-low": (SMALL.replace("CHANNELS 3 Zrotation", "CHANNELS 2 Zrotation"), 9),
    "channel-count-too-high": (SMALL.replace("CHANNELS 3 Zrotation Xrotation Yrotation", "CHANNELS 4 Zrotation Xrotation Yrotation"), 10),
    "channel-count-7": (SMALL.replace("CHANNELS 3", "CHANNELS 7"), 9),
    "bad-channel-name": (SMALL.replace("CHANNELS 3 Zrotation", "CHANNELS 3 Wrotation"), 9),
    "missing-open-brace": (SMALL.replace("\tJOINT Spine\n\t{\n", "\tJOINT Spine\n"), 7),
    "missing-close-brace": (SMALL.replace("\t}\n}\nMOTION", "\t}\nMOTION"), 15),
    "extra-close-brace": (SMALL.replace("}\nMOTION", "}\n}\nMOTION"), 16),
    "non-numeric-value": (SMALL.replace("-4 -5", "-4 x5"), 20),
    "non-numeric-offset": (SMALL.replace("OFFSET 0 10.5 0", "OFFSET 0 ten 0"), 8),
    "nan-value": (SMALL.replace("-4 -5", "-4 nan"), 20),
    "inf-value": (SMALL.replace("7 8 9", "7 inf 9"), 19),
    "overflow-value": (SMALL.replace("7 8 9", "7 1e999 9"), 19),
    "nan-offset": (SMALL.replace("OFFSET 0 5 0", "OFFSET 0 NaN 0"), 12),
    "frames-more-declared": (SMALL.replace("Frames: 2", "Frames: 3"), 20),
    "frames-fewer-declared": (SMALL.replace("Frames: 2", "Frames: 1"), 20),
    "extra-value": (SMALL.replace("7 8 9\n", "7 8 9 10\n"), 19),
    "missing-value": (SMALL.replace("7 8 9\n", "7 8\n"), 19),
    "unknown-keyword": (SMALL.replace("\t\tOFFSET 0 10.5 0", "\t\tOFSET 0 10.5 0"), 8),
    "unknown-top-keyword": (SMALL.replace("MOTION", "MOTON"), 16),
    "no-hierarchy": (SMALL.replace("HIERARCHY", "HIERARCY"), 1),
    "missing-frames": (SMALL.replace("Frames: 2\n", ""), 17),
    "bad-frame-count": (SMALL.replace("Frames: 2", "Frames: two"), 17),
    "bad-frame-time": (SMALL.replace("Frame Time: 0.0333333", "Frame Time: -1"), 18),
    "no-offset": (SMALL.replace("\t\tOFFSET 0 10.5 0\n", ""), 13),
    "binary-garbage": ("HIERARCHY\nROOT Hips\n{\n\x00\x01\x02\x7f garbage\n", 4),
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_input_line_numbers(name):
    text, line = BAD[name]
    with pytest.raises(BvhError) as ei:
        read_raw_bytes(text.encode(), f"{name}.bvh")
    e = ei.value
    assert e.line == line, str(e)
    assert e.path == f"{name}.bvh"
    assert f"{name}.bvh" in str(e)
    assert isinstance(e, ValueError)


@pytest.mark.parametrize("name", ["truncated-motion-mid-line", "non-numeric-value", "missing-close-brace"])
def test_bad_file_on_disk_names_path(name, tmp_path):
    p = tmp_path / f"{name}.bvh"
    p.write_text(BAD[name][0])
    with pytest.raises(BvhError) as ei:
        read_raw(p)
    assert ei.value.path == str(p) and str(p) in str(ei.value)
    assert ei.value.line == BAD[name][1]


def test_invalid_utf8_and_random_binary():
    with pytest.raises(BvhError) as ei:
        read_raw_bytes(b"HIERARCHY\nROOT \xff\xfe\xfd\n{\n", "bin.bvh")
    assert ei.value.line == 2 and "UTF-8" in str(ei.value)
    rng = np.random.default_rng(0)
    for _ in range(200):
        data = rng.integers(0, 256, size=int(rng.integers(0, 300)), dtype=np.uint8).tobytes()
        with pytest.raises(BvhError):
            read_raw_bytes(data, "rnd.bvh")


def test_directory_missing_unreadable(tmp_path):
    with pytest.raises(BvhError) as ei:
        read_raw(tmp_path)
    assert ei.value.path == str(tmp_path) and "directory" in str(ei.value)
    missing = tmp_path / "nope.bvh"
    with pytest.raises(BvhError) as ei:
        read_raw(missing)
    assert ei.value.path == str(missing) and str(missing) in str(ei.value)
    f = tmp_path / "file.bvh"
    f.write_text(SMALL)
    with pytest.raises(BvhError):  # a file used as a folder: unreadable
        read_raw(f / "inner.bvh")
    if os.geteuid() != 0:
        f.chmod(0)
        with pytest.raises(BvhError):
            read_raw(f)


def test_read_many_reports_first_failing_file(tmp_path):
    good = tmp_path / "good.bvh"
    good.write_text(SMALL)
    bad1 = tmp_path / "bad1.bvh"
    bad1.write_text(BAD["nan-value"][0])
    bad2 = tmp_path / "bad2.bvh"
    bad2.write_text(BAD["empty"][0])
    assert len(read_raw_many([good, good])) == 2
    for _ in range(3):
        with pytest.raises(BvhError) as ei:
            read_raw_many([good, bad1, good, bad2])
        assert ei.value.path == str(bad1)
    with pytest.raises(BvhError) as ei:
        read_raw_many_bytes([("a", SMALL.encode()), ("b", b""), ("c", b"x")])
    assert ei.value.path == "b" and ei.value.line == 1


def test_adversarial_inputs():
    # 20,000 nested joints: no recursion, so no stack overflow (parse and write;
    # written text indents each level by a tab, so it grows quadratically: write 3,000)
    n = 20000
    text = "HIERARCHY\n" + "".join(
        f"{'ROOT' if i == 0 else 'JOINT'} j{i}\n{{\nOFFSET 0 0 1\nCHANNELS 1 Zrotation\n" for i in range(n)
    ) + "}\n" * n + "MOTION\nFrames: 1\nFrame Time: 1\n" + " ".join(["0.5"] * n) + "\n"
    r = read_raw_bytes(text.encode(), "deep")
    assert r.n_joints == n and r.parents[-1] == n - 2
    k = 3000
    small = RawBvh(r.names[:k], r.parents[:k], r.offsets[:k], r.channels[:k], r.end_sites[:k], 1.0, r.frames[:, :k])
    assert read_raw_bytes(format_raw(small).encode(), "deep2").parents.tolist() == list(range(-1, k - 1))
    with pytest.raises(BvhError) as ei:  # unclosed: missing '}' reported at the end
        read_raw_bytes(text[: text.index("MOTION")][:-2].encode(), "deep3")
    assert "missing '}'" in str(ei.value)
    # a huge declared frame count does not allocate it
    with pytest.raises(BvhError) as ei:
        read_raw_bytes(SMALL.replace("Frames: 2", "Frames: 999999999999999").encode(), "huge")
    assert "999999999999999" in str(ei.value) and ei.value.line == 20
    with pytest.raises(BvhError):
        read_raw_bytes(SMALL.replace("Frames: 2", "Frames: 99999999999999999999").encode(), "huge2")
    # many ROOTs
    many = ("HIERARCHY\n" + "".join(f"ROOT r{i}\n{{\nOFFSET 0 0 0\nCHANNELS 0\n}}\n" for i in range(500))
            + "MOTION\nFrames: 3\nFrame Time: 1\n")
    r = read_raw_bytes(many.encode(), "roots")
    assert (r.parents == -1).all() and r.frames.shape == (3, 0)
    # joints of one name: the second is refused at its line (Skeleton.index would find only the first)
    with pytest.raises(BvhError, match="roots:7: joint name 'r0' is used twice"):
        read_raw_bytes(many.replace("ROOT r1\n", "ROOT r0\n").encode(), "roots")


@pytest.mark.parametrize("path", REGRESSIONS, ids=os.path.basename)
def test_fuzz_regressions(path):
    data = Path(path).read_bytes()
    try:
        r = read_raw_bytes(data, path)
    except BvhError:
        return
    assert_same(r, read_raw_bytes(format_raw(r).encode(), "again"))


# ---------------------------------------------------------------- writing


def test_write_refuses_overwrite(tmp_path):
    r = read_raw_bytes(SMALL.encode(), "s")
    p = tmp_path / "a.bvh"
    write_raw(r, p)
    first = p.read_bytes()
    r.frames[0, 0] = 42.0
    with pytest.raises(BvhError) as ei:
        write_raw(r, p)
    assert ei.value.path == str(p) and "exists" in str(ei.value)
    assert p.read_bytes() == first
    write_raw(r, p, overwrite=True)
    assert read_raw(p).frames[0, 0] == 42.0
    assert sorted(os.listdir(tmp_path)) == ["a.bvh"]  # no temp files left
    with pytest.raises(BvhError):
        write_raw(r, tmp_path)  # a directory
    with pytest.raises(BvhError):
        write_raw(r, tmp_path / "no" / "such" / "dir.bvh")


def test_write_failure_keeps_old_file(tmp_path):
    r = read_raw_bytes(SMALL.encode(), "s")
    p = tmp_path / "a.bvh"
    write_raw(r, p)
    before = p.read_bytes()
    r.frames[1, 2] = np.nan
    with pytest.raises(BvhError) as ei:
        write_raw(r, p, overwrite=True)
    assert "frames[1, 2]" in str(ei.value)
    assert p.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["a.bvh"]


def test_write_validates_the_fields():
    r = read_raw_bytes(SMALL.encode(), "s")
    with pytest.raises(ShapeError):
        _native.format_bvh(replace(r, frames=r.frames[:, :5]))
    with pytest.raises(ShapeError):
        _native.format_bvh(replace(r, offsets=np.zeros((2, 2))))
    with pytest.raises(ShapeError):
        _native.format_bvh(replace(r, end_sites=[None]))
    with pytest.raises(NinbValueError, match="raw.channels"):
        _native.format_bvh(replace(r, channels=[SIX, ["Zrotation", "Wrotation", "Yrotation"]]))
    with pytest.raises(NinbValueError, match="no field 'names'"):
        _native.format_bvh(SimpleNamespace(**{k: v for k, v in vars(r).items() if k != "names"}))
    with pytest.raises(BvhError):
        _native.format_bvh(replace(r, names=["Hips", ""]))
    with pytest.raises(BvhError):
        _native.format_bvh(replace(r, names=["Hips", "a\nb"]))
    with pytest.raises(BvhError):
        _native.format_bvh(replace(r, channels=[SIX, ["Zrotation", "Zrotation", "Yrotation"]]))
    with pytest.raises(BvhError):
        _native.format_bvh(replace(r, frame_time=0.0))
    with pytest.raises(BvhError):
        _native.format_bvh(replace(r, offsets=np.full((2, 3), np.inf)))
    with pytest.raises((BvhError, NinbValueError)):
        _native.format_bvh(replace(r, parents=np.array([-1, 1])))
    # lists and float32 are accepted, and so is what the native reader returns
    out = _native.format_bvh(replace(r, frames=r.frames.astype(np.float32).tolist()))
    assert out.startswith("HIERARCHY\nROOT Hips\n{\n\tOFFSET 0 0 0\n")
    native = _native.read_bvh(SMALL.encode(), name="s")
    assert type(native).__name__ == "RawBvh" and _native.format_bvh(native) == format_raw(r)
    with pytest.raises(AttributeError):
        native.frame_time = 1.0  # read-only


def test_parents_must_be_depth_first():
    text = (
        "HIERARCHY\nROOT R\n{\nOFFSET 0 0 0\nCHANNELS 0\nJOINT A\n{\nOFFSET 0 0 0\nCHANNELS 0\n}\n"
        "JOINT B\n{\nOFFSET 0 0 0\nCHANNELS 0\n}\n}\nMOTION\nFrames: 0\nFrame Time: 1\n"
    )
    r = read_raw_bytes(text.encode(), "t")
    assert r.frames.shape == (0, 0)
    # C under A after B's subtree: not file order
    r = replace(r, names=[*r.names, "C"], parents=np.array([-1, 0, 0, 1]), offsets=np.zeros((4, 3)),
                channels=[*r.channels, []], end_sites=[*r.end_sites, None])
    with pytest.raises(BvhError, match="depth-first"):
        _native.format_bvh(r)


def test_iter_tar_xz(tmp_path):
    p = tmp_path / "a.tar.xz"
    with tarfile.open(p, "w:xz") as tf:
        for name, body in [("z/b.bvh", SMALL), ("a.txt", "nope"), ("z/a.bvh", SMALL.replace("Hips", "H"))]:
            info = tarfile.TarInfo(name)
            data = body.encode()
            info.size = len(data)
            tf.addfile(info, io.BytesIO(data))
    items = list(iter_tar_xz(p))
    assert [n for n, _ in items] == ["z/a.bvh", "z/b.bvh"]
    assert read_raw_bytes(items[0][1], items[0][0]).names[0] == "H"
    with pytest.raises(BvhError):
        list(iter_tar_xz(tmp_path / "missing.tar.xz"))


# ---------------------------------------------------------------- hypothesis

AXES = ["Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"]
finite = st.floats(min_value=-1e4, max_value=1e4, allow_nan=False, allow_infinity=False)


@st.composite
def raw_bvhs(draw):
    n = draw(st.integers(1, 8))
    parents = []
    stack: list[int] = []
    for j in range(n):
        if j == 0 or draw(st.integers(0, 9)) == 0:
            p = -1
            stack = []
        else:
            depth = draw(st.integers(0, len(stack) - 1))
            stack = stack[: depth + 1]
            p = stack[-1]
        parents.append(p)
        stack.append(j)
    names = draw(
        st.lists(
            st.from_regex(r"[A-Za-z_][A-Za-z0-9_:.\-]{0,10}( [A-Za-z0-9]{1,3})?", fullmatch=True),
            min_size=n, max_size=n, unique=True,
        )
    )
    channels = []
    for _ in range(n):
        sub = draw(st.lists(st.sampled_from(AXES), unique=True, max_size=6))
        channels.append(sub)
    c = sum(len(x) for x in channels)
    t = draw(st.integers(0, 4))
    frames = np.array(draw(st.lists(finite, min_size=t * c, max_size=t * c)), dtype=np.float64).reshape(t, c)
    offsets = np.array(draw(st.lists(finite, min_size=3 * n, max_size=3 * n)), dtype=np.float64).reshape(n, 3)
    end_sites = [draw(st.none() | st.tuples(finite, finite, finite)) for _ in range(n)]
    frame_time = draw(st.floats(min_value=1e-4, max_value=10.0))
    return RawBvh(names, np.array(parents, dtype=np.int32), offsets, channels, end_sites, frame_time, frames)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(raw=raw_bvhs(), crlf=st.booleans())
def test_random_layouts_round_trip(raw, crlf, tmp_path):
    text = format_raw(raw)
    if crlf:
        text = text.replace("\n", "\r\n")
    back = read_raw_bytes(text.encode(), "gen")
    assert_same(raw, back)
    assert abs(back.frame_time - raw.frame_time) <= 1e-12 * raw.frame_time
    p = tmp_path / "gen.bvh"
    write_raw(raw, p, overwrite=True)
    assert_same(raw, read_raw(p))
