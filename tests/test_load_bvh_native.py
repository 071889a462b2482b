"""The native Motion builder behind load_bvh / load_bvh_many, against an independent
float64 reference written here in numpy (quaternion signs included) and checked
against scipy's Euler conventions."""

from __future__ import annotations

import multiprocessing
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import ninb
from data_paths import all_fixtures, bandai_fixtures, fixture, needs_data, scale_for
from ninb.errors import BvhError, NinbError, NinbValueError
from ninb.io.bvh import load_bvh, load_bvh_bytes, load_bvh_many, motion_from_raw
from ninb.io.raw import RawBvh, format_raw, read_raw, read_raw_bytes, write_raw

_AX = {"X": 0, "Y": 1, "Z": 2}


# --- the reference ------------------------------------------------------------------------------
def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz], -1)


def _qrot(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    return _qmul(_qmul(q, np.concatenate([v, np.zeros(v.shape[:-1] + (1,))], -1)), q * [-1, -1, -1, 1])[..., :3]


def _node(raw: RawBvh, j: int):
    """(translation (T, 3), rotation quaternion (T, 4), rotation axes, their columns)."""
    t_len = raw.n_frames
    start = int(raw.channel_offsets()[j])
    trans = np.tile(np.asarray(raw.offsets[j], dtype=np.float64), (t_len, 1))
    q = np.tile([0.0, 0.0, 0.0, 1.0], (t_len, 1))
    axes, cols = "", []
    for k, c in enumerate(raw.channels[j]):
        v = raw.frames[:, start + k]
        if c.endswith("position"):
            trans[:, _AX[c[0]]] = v
        else:
            e = np.zeros((t_len, 4))
            e[:, _AX[c[0]]] = np.sin(np.radians(v) / 2)
            e[:, 3] = np.cos(np.radians(v) / 2)
            q = _qmul(q, e)
            axes += c[0]
            cols.append(start + k)
    return trans, q, axes, cols


def _moves(raw: RawBvh, j: int) -> bool:
    trans = _node(raw, j)[0]
    axes = [_AX[c[0]] for c in raw.channels[j] if c.endswith("position")]
    if not axes:
        return False
    off = np.asarray(raw.offsets[j])[axes]
    return bool(np.abs(trans[:, axes] - off).max() > 1e-4 * max(1.0, np.abs(off).max()))


def _continuous(q: np.ndarray) -> np.ndarray:
    """Sign continuity along time, frame by frame: flip a frame whose dot product
    with the (already fixed) previous frame is negative."""
    out = q.copy()
    for t in range(1, len(out)):
        flip = np.sum(out[t] * out[t - 1], -1) < 0
        out[t][flip] *= -1.0
    return out


def reference(raw: RawBvh, scale: float) -> dict:
    """What load_bvh must return, computed the slow, obvious way."""
    n = raw.n_joints
    parents = [int(p) for p in raw.parents]
    children = [[k for k in range(n) if parents[k] == j] for j in range(n)]
    nodes = [_node(raw, j) for j in range(n)]
    root = 0
    while len(children[root]) == 1 and _moves(raw, children[root][0]):
        root = children[root][0]
    chain = [root]
    while parents[chain[0]] >= 0:
        chain.insert(0, parents[chain[0]])
    p, q = nodes[chain[0]][0], nodes[chain[0]][1]
    for j in chain[1:]:
        p = p + _qrot(q, nodes[j][0])
        q = _qmul(q, nodes[j][1])

    def below(j: int) -> bool:
        while j >= 0 and j != root:
            j = parents[j]
        return j == root

    keep = [j for j in range(n) if below(j)]
    alt = np.zeros((raw.n_frames, len(keep)), dtype=bool)
    for k, j in enumerate(keep):
        _, _, axes, cols = nodes[j]
        if len(axes) == 3:
            alt[:, k] = np.abs((raw.frames[:, cols[1]] + 180.0) % 360.0 - 180.0) > 90.0
    return {
        "names": [raw.names[j] for j in keep],
        "keep": keep,
        "prefix": [raw.names[j] for j in chain[:-1]],
        "root_pos": p * scale,
        "offsets": np.array([np.zeros(3)] + [nodes[j][0][0] for j in keep[1:]]).reshape(-1, 3) * scale,
        "local_rot": _continuous(np.stack([q] + [nodes[j][1] for j in keep[1:]], axis=1)),
        "euler_alt": alt if alt.any() else None,
    }


def check_against_reference(m, raw: RawBvh, scale: float) -> None:
    ref = reference(raw, scale)
    assert m.skeleton.names == ref["names"]
    assert [node.name for node in m.skeleton.bvh_prefix] == ref["prefix"]
    span = max(1.0, np.abs(ref["root_pos"]).max())
    np.testing.assert_allclose(m.root_pos, ref["root_pos"], rtol=0, atol=1e-12 * span)
    np.testing.assert_allclose(m.skeleton.offsets, ref["offsets"], rtol=0, atol=1e-12 * span)
    np.testing.assert_allclose(m.local_rot, ref["local_rot"], rtol=0, atol=1e-12)
    if ref["euler_alt"] is None:
        assert m.bvh_euler_alt is None
    else:
        np.testing.assert_array_equal(m.bvh_euler_alt, ref["euler_alt"])
    assert m.scale == scale and m.fps == pytest.approx(1.0 / raw.frame_time)
    # scipy's reading of the same channels: intrinsic, in the order written, degrees
    for k, j in enumerate(ref["keep"][1:], start=1):
        _, _, axes, cols = _node(raw, j)
        if axes:
            want = Rotation.from_euler(axes.upper(), raw.frames[:, cols], degrees=True).as_matrix()
            np.testing.assert_allclose(Rotation.from_quat(m.local_rot[:, k]).as_matrix(), want, atol=1e-12)


def _ids(paths):
    return [Path(p).name for p in paths]


# --- every fixture and the CMU files ------------------------------------------------------------
@needs_data
@pytest.mark.parametrize("path", all_fixtures(), ids=_ids(all_fixtures()))
def test_load_bvh_equals_reference(path):
    s = scale_for(path)
    raw = read_raw(path)
    m = load_bvh(path, scale=s)
    check_against_reference(m, raw, s)
    # the same builder behind the in-memory and the parsed-RawBvh entry points
    for other in (load_bvh_bytes(Path(path).read_bytes(), Path(path).name, s), motion_from_raw(raw, scale=s)):
        np.testing.assert_array_equal(other.local_rot, m.local_rot)
        np.testing.assert_array_equal(other.root_pos, m.root_pos)


@needs_data
def test_moving_joint_root_is_composed(tmp_path):
    raw = read_raw(fixture("dataset-2_walk_normal_003.bvh"))
    t = np.arange(raw.n_frames, dtype=np.float64)
    cols = raw.channel_offsets()[0] + np.arange(6)  # X Y Z position, Z X Y rotation
    raw.frames[:, cols] = np.stack([30 + 0.5 * t, 2 * np.sin(t / 7), -12 + 0 * t, -3 + 0 * t,
                                    5 * np.sin(t / 5), 40 + 0.8 * t], 1)
    write_raw(raw, tmp_path / "moving.bvh")
    raw = read_raw(tmp_path / "moving.bvh")
    m = load_bvh(tmp_path / "moving.bvh", scale=0.01)
    assert [n.name for n in m.skeleton.bvh_prefix] == ["joint_Root"] and m.skeleton.names[0] == "Hips"
    check_against_reference(m, raw, 0.01)


# --- random channel orders and angles -----------------------------------------------------------
_ORDERS = st.lists(st.sampled_from("XYZ"), min_size=0, max_size=3, unique=True).map("".join)


@st.composite
def _raw_bvhs(draw) -> RawBvh:
    """joint_Root -> Hips -> (Spine, Leg), each with its own random rotation order."""
    t_len = draw(st.integers(1, 6))
    orders = [draw(_ORDERS) for _ in range(4)]
    pos = ["Xposition", "Yposition", "Zposition"]
    channels = [pos + [a + "rotation" for a in o] for o in orders[:2]] + [[a + "rotation" for a in o] for o in orders[2:]]
    angle = st.floats(-400.0, 400.0, allow_nan=False)
    offsets = np.array([[0.0, 0.0, 0.0], [0.0, 90.0, -3.0], [15.0, 0.0, 0.0], [0.0, -40.0, 2.0]])
    cols = []
    for j, ch in enumerate(channels):
        for c in ch:
            if c.endswith("rotation"):
                cols.append([draw(angle) for _ in range(t_len)])
            elif j == 0 and draw(st.booleans()):  # a still joint_Root, or one that moves
                cols.append([draw(st.floats(-50.0, 50.0)) for _ in range(t_len)])
            elif j == 1:
                cols.append([offsets[1, "XYZ".index(c[0])] + 5.0 * k for k in range(t_len)])
            else:
                cols.append([offsets[j, "XYZ".index(c[0])]] * t_len)
    return RawBvh(
        names=["joint_Root", "Hips", "Spine", "Leg"],
        parents=np.array([-1, 0, 1, 1], dtype=np.int32),
        offsets=offsets,
        channels=channels,
        end_sites=[None, None, (0.0, 5.0, 0.0), None],
        frame_time=1.0 / 30.0,
        frames=np.array(cols, dtype=np.float64).T.reshape(t_len, -1),
    )


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_raw_bvhs(), st.sampled_from([1.0, 0.01, 2.5]))
def test_random_orders_and_angles_equal_reference(raw, scale):
    text = format_raw(raw).encode()
    parsed = read_raw_bytes(text, "random.bvh")  # the values as written (6 decimals)
    m = load_bvh_bytes(text, "random.bvh", scale=scale)
    check_against_reference(m, parsed, scale)
    # Hips moves in every frame pair, so it is the root whenever there are 2+ frames
    assert m.skeleton.names[0] == ("Hips" if raw.n_frames > 1 else "joint_Root")


# --- load_bvh_many ------------------------------------------------------------------------------
@needs_data
@pytest.mark.parametrize("threads", [None, 1, 2])
def test_load_bvh_many_equals_load_bvh(threads):
    paths = bandai_fixtures()
    many = load_bvh_many(paths, scale=0.01, threads=threads)
    assert [m.name for m in many] == [p.stem for p in paths]
    for p, m in zip(paths, many):
        one = load_bvh(p, scale=0.01)
        np.testing.assert_array_equal(m.local_rot, one.local_rot)
        np.testing.assert_array_equal(m.root_pos, one.root_pos)
        assert m.skeleton.same_as(one.skeleton, atol=0) and m.fps == one.fps and m.units == one.units
    assert ninb.load_bvh_many is load_bvh_many
    assert load_bvh_many([], scale=0.01) == []


def _load_in_child(paths, queue) -> None:
    queue.put([float(m.local_rot.sum()) for m in load_bvh_many(paths, scale=0.01)])


@needs_data
def test_load_bvh_many_in_a_forked_child():
    # fork copies rayon's pool object but not its threads: a child that posted work
    # there would wait forever (DataLoader workers fork)
    paths = bandai_fixtures()[:4]
    want = [float(m.local_rot.sum()) for m in load_bvh_many(paths, scale=0.01)]  # the pool is up
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_load_in_child, args=(paths, queue))
    child.start()
    child.join(120)
    hung = child.is_alive()
    if hung:
        child.kill()
    assert not hung and child.exitcode == 0
    assert queue.get(timeout=5) == want


@needs_data
def test_load_bvh_many_names_the_first_bad_file(tmp_path):
    good = fixture("dataset-2_run_normal_001.bvh")
    lines = good.read_text().splitlines(keepends=True)
    bad1, bad2 = tmp_path / "bad1.bvh", tmp_path / "bad2.bvh"
    k = next(i for i, s in enumerate(lines) if s.startswith("Frame Time")) + 3
    lines[k] = lines[k].replace(" ", " x ", 1)  # a stray token in the third frame
    bad1.write_text("".join(lines))
    bad2.write_text("HIERARCHY\n")
    with pytest.raises(BvhError) as e:
        load_bvh_many([good, bad1, good, bad2], scale=0.01, threads=2)
    assert e.value.path == str(bad1) and e.value.line == k + 1
    assert f"{bad1}:{k + 1}" in str(e.value)
    with pytest.raises(BvhError) as e:
        load_bvh_many([good, tmp_path / "missing.bvh"], scale=0.01)
    assert e.value.path == str(tmp_path / "missing.bvh")


@pytest.mark.parametrize("threads", [0, -1, 1.5, True, "2"])
def test_load_bvh_many_rejects_bad_threads(threads):
    with pytest.raises(NinbValueError, match="threads"):
        load_bvh_many([], scale=0.01, threads=threads)


@pytest.mark.parametrize("scale", [0.0, -1.0, float("nan"), float("inf"), "0.01", None])
def test_bad_scale_is_a_typed_error(scale):
    with pytest.raises(NinbError, match="scale"):
        load_bvh_bytes(b"", "x.bvh", scale=scale)
    with pytest.raises(NinbError, match="scale"):
        load_bvh_many(["x.bvh"], scale=scale)


# --- Motion-level errors carry the file and the line -------------------------------------------
@needs_data
def test_moving_joint_error_names_its_line(tmp_path):
    raw = read_raw(fixture("dataset-2_run_normal_001.bvh"))
    col = raw.position_channels("Spine")[0]
    raw.frames[:, col] += np.linspace(0, 5, raw.n_frames)
    path = tmp_path / "moving_spine.bvh"
    write_raw(raw, path)
    line = 1 + next(i for i, s in enumerate(path.read_text().splitlines()) if s.strip() == "JOINT Spine")
    for call in (lambda: load_bvh(path), lambda: load_bvh_many([path], threads=1)):
        with pytest.raises(BvhError, match="'Spine'") as e:
            call()
        assert e.value.path == str(path) and e.value.line == line


def test_second_root_and_no_frames_name_their_lines():
    one = "ROOT A\n{\n OFFSET 0 0 0\n CHANNELS 3 Zrotation Xrotation Yrotation\n}\n"
    two = "HIERARCHY\n" + one + one.replace("ROOT A", "ROOT B") + "MOTION\nFrames: 1\nFrame Time: 0.1\n1 2 3 4 5 6\n"
    with pytest.raises(BvhError, match="2 roots \\('A', 'B' have no parent joint\\)") as e:
        load_bvh_bytes(two.encode(), "two.bvh")
    assert (e.value.path, e.value.line) == ("two.bvh", 7)
    empty = "HIERARCHY\n" + one + "MOTION\nFrames: 0\nFrame Time: 0.1\n"
    with pytest.raises(BvhError, match="no frames") as e:
        load_bvh_bytes(empty.encode(), "empty.bvh")
    assert e.value.line == 8
