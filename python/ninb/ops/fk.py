"""Forward kinematics in torch: the one differentiable FK of ninb (the native one is
:func:`ninb.kinematics.forward_kinematics`, on numpy arrays, for scoring and I/O).

The same function as the native kernel::

    L[j] = R(q[j])  with  R(q) = I + (2/|q|^2) K(q)   (= R(q/|q|), any q != 0)
    G[j] = G[p] L[j],   P[j] = P[p] + G[p] offset[j]   (root: G = L, P = root_pos + offset)
    Qg[j] = Qg[p] * q[j]/|q[j]|

Quaternions are xyzw. The unnormalised formula makes the value equal to the
unit-quaternion FK for unit input while the gradient w.r.t. the raw 4-vector ``q``
stays well defined (orthogonal to ``q``).

Positions come from global rotations in one batched product: every bone vector
``G[p] offset[j]`` at once, then the sums along each chain as one product with the
ancestor matrix, so the autograd graph holds no per-joint chain of additions (the
VAE decoder, the keyframe losses and the evaluator's features all run through it).
Only the rotation chain ``G[j] = G[p] L[j]`` is sequential.

Any device and dtype; differentiable in every tensor input (offsets included). No
NaN check (it would force a device sync): NaN propagates.
"""

from __future__ import annotations

import functools
from typing import Any, Optional, Sequence, Tuple

import torch

from ..errors import ShapeError
from .geometry import quat_mul, quat_to_matrix, sixd_to_matrix

__all__ = ["fk", "fk_torch", "fk_matrices", "global_rotations", "positions_from_global", "ancestor_matrix"]


def _parents_list(parents: Any) -> Tuple[int, ...]:
    from ..kinematics import validate_parents

    return tuple(validate_parents(parents).tolist())


@functools.lru_cache(maxsize=64)
def _chain_tables(parents: Tuple[int, ...]) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(ancestor matrix, parent index with roots mapped to 0, root of each joint's chain);
    ordinary tensors even when first asked for under inference_mode, since they are cached."""
    with torch.inference_mode(False):
        a = torch.zeros(len(parents), len(parents))
        root_of = list(range(len(parents)))
        for j, p in enumerate(parents):
            if p >= 0:
                a[j] = a[p]
                a[j, j] = 1.0
                root_of[j] = root_of[p]
        return a, torch.tensor([max(p, 0) for p in parents]), torch.tensor(root_of)


def ancestor_matrix(parents: Sequence[int]) -> torch.Tensor:
    """(J, J) with A[j, k] = 1 when non-root joint k lies on the chain from the root to j
    (j itself included): root-relative positions are ``offsets[root] + A @ bones``."""
    return _chain_tables(tuple(int(p) for p in parents))[0].clone()


def positions_from_global(rot6: Optional[torch.Tensor], offsets: torch.Tensor, parents: Sequence[int],
                          mats: Optional[torch.Tensor] = None) -> torch.Tensor:
    """Joint positions relative to the root's translation from global rotations:
    ``p_j = p_parent + G_parent o_j``, ``p_root = o_root``.

    ``rot6`` (..., J, 6) or ``mats`` (..., J, 3, 3) (the matrices of ``rot6`` if already
    computed) -> (..., J, 3).
    """
    if mats is None:
        if rot6 is None:
            raise ShapeError("positions_from_global: pass rot6 or mats")
        mats = sixd_to_matrix(rot6)
    g = mats
    a, par, root_of = _device_tables(tuple(int(p) for p in parents), g.device, g.dtype)
    off = offsets.to(g.dtype)
    bones = (g.index_select(-3, par) @ off.unsqueeze(-1)).squeeze(-1)  # (..., J, 3)
    return torch.matmul(a, bones) + off[root_of]


@functools.lru_cache(maxsize=64)
def _device_tables(parents: Tuple[int, ...], device: torch.device, dtype: torch.dtype):
    """:func:`_chain_tables` on ``device`` in ``dtype``, cached: no host upload per call on a GPU."""
    a, par, root_of = _chain_tables(parents)
    with torch.inference_mode(False):
        return a.to(dtype=dtype, device=device), par.to(device), root_of.to(device)


def global_rotations(local_mats: torch.Tensor, parents: Sequence[int]) -> torch.Tensor:
    """Parent-relative rotation matrices (..., J, 3, 3) -> global ones (roots keep theirs)."""
    g: list = []
    for j, p in enumerate(parents):
        g.append(local_mats[..., j, :, :] if p < 0 else g[p] @ local_mats[..., j, :, :])
    return torch.stack(g, dim=-3)


def _check_shapes(local: torch.Tensor, tail: int, root_pos: torch.Tensor, offsets: torch.Tensor, n_par: int,
                  name: str) -> None:
    lead = tuple(local.shape[: local.dim() - tail - 1])
    j = local.shape[local.dim() - tail - 1] if local.dim() > tail else 0
    if tuple(root_pos.shape) != lead + (3,):
        raise ShapeError(f"root_pos: expected shape {lead + (3,)}, got {tuple(root_pos.shape)}")
    if tuple(offsets.shape) != (j, 3):
        raise ShapeError(f"offsets: expected shape ({j}, 3), got {tuple(offsets.shape)}")
    if n_par != j:
        raise ShapeError(f"parents: expected shape ({j},), got ({n_par},)")


def fk_matrices(local_mats: torch.Tensor, root_pos: torch.Tensor, offsets: Any,
                parents: Sequence[int]) -> Tuple[torch.Tensor, torch.Tensor]:
    """FK on rotation matrices.

    Args:
        local_mats: (..., J, 3, 3) parent-relative rotations.
        root_pos: (..., 3) root translation.
        offsets: (J, 3) tensor or array (moved to ``local_mats``' device/dtype).
        parents: (J,) ints, ``parents[j] < j``, ``-1`` for roots.

    Returns:
        ``(positions (..., J, 3), global matrices (..., J, 3, 3))``.
    """
    if local_mats.dim() < 3 or tuple(local_mats.shape[-2:]) != (3, 3):
        raise ShapeError(f"local_mats: expected shape (..., J, 3, 3), got {tuple(local_mats.shape)}")
    par = _parents_list(parents)
    off = torch.as_tensor(offsets, dtype=local_mats.dtype, device=local_mats.device)
    _check_shapes(local_mats, 2, root_pos, off, len(par), "local_mats")
    glob = global_rotations(local_mats, par)
    pos = positions_from_global(None, off, par, mats=glob) + root_pos.to(glob.dtype).unsqueeze(-2)
    return pos, glob


def fk(local_rot: torch.Tensor, root_pos: torch.Tensor, offsets: Any,
       parents: Sequence[int]) -> Tuple[torch.Tensor, torch.Tensor]:
    """FK on quaternions.

    Args:
        local_rot: (..., J, 4) local quaternions (xyzw, need not be unit).
        root_pos: (..., 3) root positions.
        offsets: (J, 3) tensor or array (moved to ``local_rot``'s device/dtype).
        parents: (J,) ints, ``parents[j] < j``, ``-1`` for roots.

    Returns:
        ``(global_pos (..., J, 3), global_rot (..., J, 4))``, the global quaternions as the
        chain product of the normalised local ones (the native kernel's sign).
    """
    if local_rot.dim() < 2 or local_rot.shape[-1] != 4:
        raise ShapeError(f"local_rot: expected shape (..., J, 4), got {tuple(local_rot.shape)}")
    par = _parents_list(parents)
    off = torch.as_tensor(offsets, dtype=local_rot.dtype, device=local_rot.device)
    _check_shapes(local_rot, 1, root_pos, off, len(par), "local_rot")
    pos, _ = fk_matrices(quat_to_matrix(local_rot), root_pos, off, par)
    qn = local_rot / local_rot.norm(dim=-1, keepdim=True)
    g_rot: list = []
    for j, p in enumerate(par):
        g_rot.append(qn[..., j, :] if p < 0 else quat_mul(g_rot[p], qn[..., j, :]))
    return pos, torch.stack(g_rot, dim=-2)


#: The name this FK had while a native autograd twin existed; the same function.
fk_torch = fk
