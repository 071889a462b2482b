"""ninb.ops.fk / fk_matrices: the one torch FK, checked against the native kernel and autograd."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from ninb.errors import NinbValueError, ShapeError
from ninb.kinematics import forward_kinematics
from ninb.ops import fk, fk_matrices
from ninb.ops.geometry import quat_to_matrix

lead_shapes = st.lists(st.integers(1, 3), min_size=0, max_size=2).map(tuple)


def skeleton(rng, j, roots=1):
    parents = [-1] * roots + [int(rng.integers(0, k)) for k in range(roots, j)]
    return parents, torch.from_numpy(rng.normal(size=(j, 3)))


def test_gradcheck_float64_all_inputs():
    rng = np.random.default_rng(0)
    parents, off = skeleton(rng, 6)
    lr = torch.from_numpy(rng.normal(size=(2, 3, 6, 4))).requires_grad_()
    rp = torch.from_numpy(rng.normal(size=(2, 3, 3))).requires_grad_()
    off = off.clone().requires_grad_()
    assert torch.autograd.gradcheck(lambda a, b, o: fk(a, b, o, parents), (lr, rp, off), eps=1e-6, atol=1e-6)


def test_gradcheck_each_output():
    rng = np.random.default_rng(1)
    parents, off = skeleton(rng, 4)
    lr = torch.from_numpy(rng.normal(size=(3, 4, 4))).requires_grad_()
    rp = torch.from_numpy(rng.normal(size=(3, 3))).requires_grad_()
    assert torch.autograd.gradcheck(lambda a, b: fk(a, b, off, parents)[1], (lr, rp))
    assert torch.autograd.gradcheck(lambda a, b: fk(a, b, off, parents)[0], (lr, rp))


@settings(max_examples=40, deadline=None)
@given(lead=lead_shapes, j=st.integers(1, 60), roots=st.integers(1, 3), seed=st.integers(0, 2**31 - 1),
       f32=st.booleans())
def test_torch_matches_native_kernel(lead, j, roots, seed, f32):
    rng = np.random.default_rng(seed)
    parents, off = skeleton(rng, j, min(roots, j))
    q = rng.normal(size=lead + (j, 4))
    root = rng.normal(size=lead + (3,))
    dt, npdt = (torch.float32, np.float32) if f32 else (torch.float64, np.float64)
    p_t, r_t = fk(torch.from_numpy(q).to(dt), torch.from_numpy(root).to(dt), off, parents)
    assert p_t.dtype == dt and p_t.shape == lead + (j, 3) and r_t.shape == lead + (j, 4)
    p_n, r_n = forward_kinematics(q.astype(npdt), root.astype(npdt), off.numpy(), parents)
    tol = 2e-4 * (1 + j) if f32 else 1e-10
    np.testing.assert_allclose(p_t.numpy(), p_n, atol=tol * (1 + np.abs(p_n).max()))
    np.testing.assert_allclose(r_t.numpy(), r_n, atol=tol)


def test_matrices_and_quaternions_agree():
    rng = np.random.default_rng(2)
    parents, off = skeleton(rng, 10)
    q = torch.from_numpy(rng.normal(size=(5, 10, 4)))
    root = torch.from_numpy(rng.normal(size=(5, 3)))
    p_q, r_q = fk(q, root, off, parents)
    p_m, g_m = fk_matrices(quat_to_matrix(q), root, off, parents)
    torch.testing.assert_close(p_q, p_m)
    torch.testing.assert_close(quat_to_matrix(r_q), g_m)


def test_gradient_orthogonal_to_quaternion():
    # R(q/|q|) is scale invariant, so the gradient w.r.t. q is orthogonal to q
    rng = np.random.default_rng(3)
    parents, off = skeleton(rng, 5)
    lr = torch.from_numpy(rng.normal(size=(4, 5, 4))).requires_grad_()
    rp = torch.zeros(4, 3, dtype=torch.float64)
    p, r = fk(lr, rp, off, parents)
    (g,) = torch.autograd.grad(p.sum() + r.square().sum(), (lr,))
    assert (g * lr).sum(-1).abs().max().item() < 1e-10


def test_accepts_numpy_offsets_under_no_grad():
    rng = np.random.default_rng(5)
    parents, off = skeleton(rng, 3)
    lr = torch.from_numpy(rng.normal(size=(2, 3, 4))).float()
    with torch.no_grad():
        p, r = fk(lr, torch.zeros(2, 3), off.numpy(), parents)
    assert p.dtype == torch.float32 and not p.requires_grad


def test_errors():
    lr = torch.zeros(2, 3, 4, dtype=torch.float64)
    lr[..., 3] = 1
    rp = torch.zeros(2, 3, dtype=torch.float64)
    off = torch.zeros(3, 3, dtype=torch.float64)
    with pytest.raises(ShapeError, match="root_pos"):
        fk(lr, torch.zeros(3, 3, dtype=torch.float64), off, [-1, 0, 1])
    with pytest.raises(ShapeError, match="offsets"):
        fk(lr, rp, torch.zeros(2, 3), [-1, 0, 1])
    with pytest.raises(NinbValueError, match="parents"):
        fk(lr, rp, off, [-1, 1, 1])
    with pytest.raises(ShapeError, match="local_rot"):
        fk(lr[..., :3], rp, off, [-1, 0, 1])
    with pytest.raises(ShapeError, match="local_mats"):
        fk_matrices(torch.zeros(2, 3, 3, 4), rp, off, [-1, 0, 1])
