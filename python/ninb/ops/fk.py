"""Forward kinematics for torch: a native autograd op and its pure-torch twin.

Both paths compute the same function (see :mod:`ninb.kinematics`)::

    L[j] = R(q[j])  with  R(q) = I + (2/|q|^2) K(q)   (= R(q/|q|), any q != 0)
    G[j] = G[p] L[j],   P[j] = P[p] + G[p] offset[j]   (root: G = L, P = root_pos + offset)
    Qg[j] = Qg[p] * q[j]/|q[j]|

Quaternions are xyzw. The unnormalised formula makes the value equal to the
unit-quaternion FK for unit input while the gradient w.r.t. the raw
4-vector ``q`` stays well defined (it is orthogonal to ``q``), so the native
backward and torch autograd agree and ``torch.autograd.gradcheck`` passes in
float64 for both.

Gradients: :func:`fk` returns gradients for ``local_rot`` and ``root_pos``.
``offsets`` and ``parents`` are constants on the native path (no gradient);
when ``offsets`` requires grad, :func:`fk` falls back to :func:`fk_torch`,
which differentiates offsets through autograd.

NaN checks: the native path rejects NaN/inf input with
:class:`ninb.errors.NinbValueError`; the pure-torch path does not check (that
would force a device sync) and propagates NaN.
"""

from __future__ import annotations

from typing import Any, Sequence, Tuple

import numpy as np
import torch
from torch.autograd.function import once_differentiable

from .. import _native
from ..errors import ShapeError
from .geometry import quat_mul

__all__ = ["fk", "fk_torch", "quat_to_matrix_unnormalized"]


def _parents_list(parents: Any) -> list:
    from ..kinematics import validate_parents

    return validate_parents(parents).tolist()


def quat_to_matrix_unnormalized(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) xyzw -> (..., 3, 3) ``R(q/|q|)`` via ``I + (2/|q|^2) K(q)``."""
    x, y, z, w = q.unbind(-1)
    f = 2.0 / (q * q).sum(-1)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    xw, yw, zw = x * w, y * w, z * w
    rows = [
        1.0 - f * (yy + zz), f * (xy - zw), f * (xz + yw),
        f * (xy + zw), 1.0 - f * (xx + zz), f * (yz - xw),
        f * (xz - yw), f * (yz + xw), 1.0 - f * (xx + yy),
    ]
    return torch.stack(rows, dim=-1).reshape(q.shape[:-1] + (3, 3))


def _check_shapes(local_rot: torch.Tensor, root_pos: torch.Tensor, offsets: torch.Tensor, n_par: int) -> None:
    if local_rot.dim() < 2 or local_rot.shape[-1] != 4:
        raise ShapeError(f"local_rot: expected shape (..., J, 4), got {tuple(local_rot.shape)}")
    j = local_rot.shape[-2]
    lead = tuple(local_rot.shape[:-2])
    if tuple(root_pos.shape) != lead + (3,):
        raise ShapeError(f"root_pos: expected shape {lead + (3,)}, got {tuple(root_pos.shape)}")
    if tuple(offsets.shape) != (j, 3):
        raise ShapeError(f"offsets: expected shape ({j}, 3), got {tuple(offsets.shape)}")
    if n_par != j:
        raise ShapeError(f"parents: expected shape ({j},), got ({n_par},)")


def fk_torch(
    local_rot: torch.Tensor, root_pos: torch.Tensor, offsets: Any, parents: Sequence[int]
) -> Tuple[torch.Tensor, torch.Tensor]:
    """Pure-torch FK (any device/dtype, differentiable in all tensor inputs).

    Args:
        local_rot: (..., J, 4) local quaternions (xyzw, need not be unit).
        root_pos: (..., 3) root positions.
        offsets: (J, 3) tensor or array (moved to ``local_rot``'s device/dtype).
        parents: (J,) ints, ``parents[j] < j``, ``-1`` for roots.

    Returns:
        ``(global_pos (..., J, 3), global_rot (..., J, 4))``.
    """
    par = _parents_list(parents)
    off = torch.as_tensor(offsets, dtype=local_rot.dtype, device=local_rot.device)
    _check_shapes(local_rot, root_pos, off, len(par))
    mats = quat_to_matrix_unnormalized(local_rot)
    qn = local_rot / local_rot.norm(dim=-1, keepdim=True)
    g_mat: list = []
    g_pos: list = []
    g_rot: list = []
    for j, p in enumerate(par):
        if p < 0:
            g_mat.append(mats[..., j, :, :])
            g_pos.append(root_pos + off[j])
            g_rot.append(qn[..., j, :])
        else:
            g_pos.append(g_pos[p] + torch.einsum("...ij,j->...i", g_mat[p], off[j]))
            g_mat.append(g_mat[p] @ mats[..., j, :, :])
            g_rot.append(quat_mul(g_rot[p], qn[..., j, :]))
    return torch.stack(g_pos, dim=-2), torch.stack(g_rot, dim=-2)


class _NativeFK(torch.autograd.Function):
    """Native FK forward and VJP (CPU float32/float64)."""

    @staticmethod
    def forward(ctx, local_rot, root_pos, offsets_np, parents_list):  # type: ignore[override]
        lr = local_rot.detach().contiguous()
        rp = root_pos.detach().to(lr.dtype).contiguous()
        gp, gr = _native.fk_forward(lr.numpy(), rp.numpy(), offsets_np, parents_list)
        ctx.save_for_backward(lr)
        ctx.offsets_np = offsets_np
        ctx.parents_list = parents_list
        ctx.root_dtype = root_pos.dtype
        return torch.from_numpy(gp), torch.from_numpy(gr)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_pos, grad_rot):  # type: ignore[override]
        (lr,) = ctx.saved_tensors
        if grad_pos is None:
            grad_pos = lr.new_zeros(lr.shape[:-1] + (3,))
        if grad_rot is None:
            grad_rot = torch.zeros_like(lr)
        gp = grad_pos.detach().to(lr.dtype).contiguous().numpy()
        gr = grad_rot.detach().to(lr.dtype).contiguous().numpy()
        glr, grp = _native.fk_backward(lr.numpy(), ctx.offsets_np, ctx.parents_list, gp, gr)
        return torch.from_numpy(glr), torch.from_numpy(grp).to(ctx.root_dtype), None, None


def fk(
    local_rot: torch.Tensor, root_pos: torch.Tensor, offsets: Any, parents: Sequence[int]
) -> Tuple[torch.Tensor, torch.Tensor]:
    """Differentiable FK: native for CPU float32/float64, else :func:`fk_torch`.

    Same arguments and result as :func:`fk_torch`. On the native path the
    output dtype is ``local_rot``'s, gradients flow to ``local_rot`` and
    ``root_pos``; offsets are constants (see the module docstring).
    """
    off_t = offsets if isinstance(offsets, torch.Tensor) else None
    native = (
        isinstance(local_rot, torch.Tensor)
        and isinstance(root_pos, torch.Tensor)
        and local_rot.device.type == "cpu"
        and root_pos.device.type == "cpu"
        and local_rot.dtype in (torch.float32, torch.float64)
        and root_pos.dtype in (torch.float32, torch.float64)
        and not (off_t is not None and off_t.requires_grad)
    )
    if not native:
        return fk_torch(local_rot, root_pos, offsets, parents)
    par = _parents_list(parents)
    if off_t is not None:
        off_np = off_t.detach().cpu().to(torch.float64).numpy()
    else:
        off_np = np.asarray(offsets, dtype=np.float64)
    _check_shapes(local_rot, root_pos, torch.from_numpy(np.ascontiguousarray(off_np)), len(par))
    off_np = np.ascontiguousarray(off_np)
    return _NativeFK.apply(local_rot, root_pos, off_np, par)
