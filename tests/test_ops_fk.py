"""ninb.ops.fk (native autograd op) and ninb.ops.fk_torch (pure torch)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from ninb.errors import NinbValueError, ShapeError
from ninb.kinematics import forward_kinematics
from ninb.ops import fk, fk_torch

lead_shapes = st.lists(st.integers(1, 3), min_size=0, max_size=2).map(tuple)


def skeleton(rng, j):
    parents = [-1] + [int(rng.integers(0, k)) for k in range(1, j)]
    return parents, torch.from_numpy(rng.normal(size=(j, 3)))


@pytest.mark.parametrize("path", ["native", "torch"])
def test_gradcheck_float64(path):
    rng = np.random.default_rng(0)
    parents, off = skeleton(rng, 6)
    lr = torch.from_numpy(rng.normal(size=(2, 3, 6, 4))).requires_grad_()
    rp = torch.from_numpy(rng.normal(size=(2, 3, 3))).requires_grad_()
    f = fk if path == "native" else fk_torch
    out = f(lr, rp, off, parents)
    name = type(out[0].grad_fn).__name__
    assert ("NativeFK" in name) == (path == "native"), name
    assert torch.autograd.gradcheck(lambda a, b: f(a, b, off, parents), (lr, rp), eps=1e-6, atol=1e-6)


def test_gradcheck_only_rot_output():
    rng = np.random.default_rng(1)
    parents, off = skeleton(rng, 4)
    lr = torch.from_numpy(rng.normal(size=(3, 4, 4))).requires_grad_()
    rp = torch.from_numpy(rng.normal(size=(3, 3))).requires_grad_()
    assert torch.autograd.gradcheck(lambda a, b: fk(a, b, off, parents)[1], (lr, rp))
    assert torch.autograd.gradcheck(lambda a, b: fk(a, b, off, parents)[0], (lr, rp))


@settings(max_examples=40, deadline=None)
@given(lead=lead_shapes, j=st.integers(1, 60), seed=st.integers(0, 2**31 - 1), f32=st.booleans())
def test_native_and_torch_agree(lead, j, seed, f32):
    rng = np.random.default_rng(seed)
    parents, off = skeleton(rng, j)
    dt = torch.float32 if f32 else torch.float64
    lr = torch.from_numpy(rng.normal(size=lead + (j, 4))).to(dt).requires_grad_()
    rp = torch.from_numpy(rng.normal(size=lead + (3,))).to(dt).requires_grad_()
    wp = torch.from_numpy(rng.normal(size=lead + (j, 3))).to(dt)
    wr = torch.from_numpy(rng.normal(size=lead + (j, 4))).to(dt)
    p1, r1 = fk(lr, rp, off, parents)
    assert p1.dtype == dt and p1.shape == lead + (j, 3) and r1.shape == lead + (j, 4)
    g1 = torch.autograd.grad((p1 * wp).sum() + (r1 * wr).sum(), (lr, rp))
    p2, r2 = fk_torch(lr, rp, off, parents)
    g2 = torch.autograd.grad((p2 * wp).sum() + (r2 * wr).sum(), (lr, rp))
    tol = 2e-3 if f32 else 1e-9
    torch.testing.assert_close(p1, p2, atol=tol, rtol=tol)
    torch.testing.assert_close(r1, r2, atol=tol, rtol=tol)
    # gradient scale grows with chain depth; compare relative to its magnitude
    for a, b in zip(g1, g2):
        scale = 1.0 + b.abs().max().item()
        assert (a - b).abs().max().item() <= tol * scale


def test_torch_matches_numpy_wrapper():
    rng = np.random.default_rng(2)
    parents, off = skeleton(rng, 10)
    q = rng.normal(size=(5, 10, 4))
    root = rng.normal(size=(5, 3))
    p_np, r_np = forward_kinematics(q, root, off.numpy(), parents)
    p_t, r_t = fk_torch(torch.from_numpy(q), torch.from_numpy(root), off, parents)
    np.testing.assert_allclose(p_t.numpy(), p_np, atol=1e-12)
    np.testing.assert_allclose(r_t.numpy(), r_np, atol=1e-12)


def test_gradient_orthogonal_to_quaternion():
    # R(q/|q|) is scale invariant, so the gradient w.r.t. q is orthogonal to q
    rng = np.random.default_rng(3)
    parents, off = skeleton(rng, 5)
    lr = torch.from_numpy(rng.normal(size=(4, 5, 4))).requires_grad_()
    rp = torch.zeros(4, 3, dtype=torch.float64)
    p, r = fk(lr, rp, off, parents)
    (g,) = torch.autograd.grad(p.sum() + r.square().sum(), (lr,))
    assert (g * lr).sum(-1).abs().max().item() < 1e-10


def test_offsets_requiring_grad_fall_back_to_torch():
    rng = np.random.default_rng(4)
    parents, off = skeleton(rng, 4)
    off = off.clone().requires_grad_()
    lr = torch.from_numpy(rng.normal(size=(2, 4, 4)))
    rp = torch.zeros(2, 3, dtype=torch.float64)
    p, _ = fk(lr, rp, off, parents)
    assert "NativeFK" not in type(p.grad_fn).__name__
    (g,) = torch.autograd.grad(p.sum(), (off,))
    assert g.abs().sum() > 0


def test_native_path_accepts_numpy_offsets_and_no_grad():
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
    for f in (fk, fk_torch):
        with pytest.raises(ShapeError, match="root_pos"):
            f(lr, torch.zeros(3, 3, dtype=torch.float64), off, [-1, 0, 1])
        with pytest.raises(ShapeError, match="offsets"):
            f(lr, rp, torch.zeros(2, 3), [-1, 0, 1])
        with pytest.raises(NinbValueError, match="parents"):
            f(lr, rp, off, [-1, 1, 1])
        with pytest.raises(ShapeError, match="local_rot"):
            f(lr[..., :3], rp, off, [-1, 0, 1])
    bad = lr.clone()
    bad[0, 0, 0] = float("nan")
    with pytest.raises(NinbValueError, match="local_rot: contains NaN"):
        fk(bad, rp, off, [-1, 0, 1])
