"""The one SLERP reference path from a (B, T) keyframe mask: kinematics.slerp_reference_masked,
which KeyframeBatch calls once per batch."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import ninb.kinematics as kin
from ninb.errors import NinbValueError, ShapeError
from ninb.kinematics import slerp_reference, slerp_reference_masked


def _problem(seed=0, b=6, t=30, j=4):
    rng = np.random.default_rng(seed)
    rot = rng.normal(size=(b, t, j, 4))
    root = rng.normal(size=(b, t, 3))
    mask = rng.random((b, t)) < 0.15
    mask[:, 0] = True
    mask[3] = False
    mask[3, 17] = True  # one keyframe: held everywhere
    return rot, root, mask


def test_equals_the_per_row_kernel_for_rows_of_any_keyframe_count():
    rot, root, mask = _problem()
    r, p = slerp_reference_masked(rot, root, mask)
    assert r.shape == rot.shape and p.shape == root.shape
    assert len(set(mask.sum(1).tolist())) > 1  # rows really differ in K
    for i in range(rot.shape[0]):
        kf = np.flatnonzero(mask[i])
        r1, p1 = slerp_reference(kf, rot[i, kf], root[i, kf], rot.shape[1])
        np.testing.assert_array_equal(r[i], r1)
        np.testing.assert_array_equal(p[i], p1)


def test_one_native_call_per_keyframe_count(monkeypatch):
    rot, root, mask = _problem()
    calls = []
    real = kin._native.slerp_reference

    def spy(frames, kr, kt, length):
        calls.append(len(frames))
        return real(frames, kr, kt, length)

    monkeypatch.setattr(kin._native, "slerp_reference", spy)
    slerp_reference_masked(rot, root, mask)
    assert len(calls) == len(set(mask.sum(1).tolist())) and sum(calls) == rot.shape[0]


def test_accepts_tensors_and_keeps_float32():
    rot, root, mask = _problem(1)
    r, p = slerp_reference_masked(torch.from_numpy(rot).float(), torch.from_numpy(root).float(), torch.from_numpy(mask))
    assert r.dtype == np.float32 and p.dtype == np.float32


def test_bad_input_is_a_typed_error():
    rot, root, mask = _problem(2)
    with pytest.raises(NinbValueError, match="every row needs a keyframe"):
        m = mask.copy()
        m[1] = False
        slerp_reference_masked(rot, root, m)
    with pytest.raises(ShapeError, match="mask"):
        slerp_reference_masked(rot, root, mask[:, :-1])
    with pytest.raises(ShapeError, match="key_root"):
        slerp_reference_masked(rot, root[:, :-1], mask)
    with pytest.raises(NinbValueError, match="0 or 1"):
        slerp_reference_masked(rot, root, mask * 2)
    bad = rot.copy()
    bad[0, 0, 0, 0] = np.nan
    with pytest.raises(NinbValueError):
        slerp_reference_masked(bad, root, mask)


def test_keyframe_batch_computes_the_reference_once(monkeypatch, tiny_pipe):
    from ninb.guidance.conditioning import KeyframeBatch

    rot, root, mask = _problem(3, b=4, t=40, j=tiny_pipe.vae.skeleton.n_joints)
    rot = torch.from_numpy(rot / np.linalg.norm(rot, axis=-1, keepdims=True)).float()
    root = torch.from_numpy(root).float()
    calls = []
    real = kin.slerp_reference_masked
    monkeypatch.setattr(kin, "slerp_reference_masked", lambda *a: calls.append(1) or real(*a))
    kb = KeyframeBatch.build(tiny_pipe.vae, rot, root, torch.from_numpy(mask))
    r1, _ = kb.slerp_reference()
    r2, _ = kb.slerp_reference()
    assert len(calls) == 1 and r1 is r2 and r1.dtype == torch.float32
