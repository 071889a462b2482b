"""Differentiable rotation helpers in pure torch, used by the models and the guidance.

Conventions match the native kernels: quaternions are ``(x, y, z, w)``;
matrices act on column vectors; the 6D form is the first two *rows* of the
matrix flattened row-major (PyTorch3D / NeMF convention), mapped back with
Gram-Schmidt on those rows.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = [
    "quat_to_matrix",
    "nlerp_quats",
    "matrix_to_quat",
    "matrix_to_6d",
    "sixd_to_matrix",
    "quat_to_6d",
    "sixd_to_quat",
    "geodesic_angle",
    "quat_mul",
    "global_to_local",
]


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) xyzw quaternion (any norm > 0) -> (..., 3, 3) rotation matrix of q/|q|."""
    x, y, z, w = q.unbind(-1)
    s = 2.0 / (q * q).sum(-1)
    xx, yy, zz = x * x * s, y * y * s, z * z * s
    xy, xz, yz = x * y * s, x * z * s, y * z * s
    wx, wy, wz = w * x * s, w * y * s, w * z * s
    m = torch.stack(
        [
            1 - (yy + zz), xy - wz, xz + wy,
            xy + wz, 1 - (xx + zz), yz - wx,
            xz - wy, yz + wx, 1 - (xx + yy),
        ],
        dim=-1,
    )
    return m.reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(m: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrix -> (..., 4) unit xyzw quaternion with w >= 0.

    Uses the numerically stable branch selection (largest diagonal term).
    """
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # four candidate (unnormalised) quaternions, each well conditioned in its own region
    cand = torch.stack(
        [
            torch.stack([1 + m00 - m11 - m22, m01 + m10, m02 + m20, m21 - m12], -1),
            torch.stack([m01 + m10, 1 - m00 + m11 - m22, m12 + m21, m02 - m20], -1),
            torch.stack([m02 + m20, m12 + m21, 1 - m00 - m11 + m22, m10 - m01], -1),
            torch.stack([m21 - m12, m02 - m20, m10 - m01, 1 + m00 + m11 + m22], -1),
        ],
        dim=-2,
    )
    diag = torch.stack([m00 - m11 - m22, -m00 + m11 - m22, -m00 - m11 + m22, m00 + m11 + m22], -1)
    idx = diag.argmax(-1, keepdim=True)
    q = torch.gather(cand, -2, idx.unsqueeze(-1).expand(idx.shape + (4,))).squeeze(-2)
    q = F.normalize(q, dim=-1)
    return torch.where(q[..., 3:4] < 0, -q, q)


def matrix_to_6d(m: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 6): the first two rows, row-major."""
    return m[..., :2, :].reshape(m.shape[:-2] + (6,))


def sixd_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt on the two rows (third row = cross product)."""
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = F.normalize(a1, dim=-1, eps=1e-8)
    b2 = F.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1, eps=1e-8)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-2)


def quat_to_6d(q: torch.Tensor) -> torch.Tensor:
    return matrix_to_6d(quat_to_matrix(q))


def sixd_to_quat(d6: torch.Tensor) -> torch.Tensor:
    return matrix_to_quat(sixd_to_matrix(d6))


def geodesic_angle(m1: torch.Tensor, m2: torch.Tensor, eps: float = 1e-7) -> torch.Tensor:
    """Angle in radians of m1 m2^T, (..., 3, 3) x (..., 3, 3) -> (...).

    The cosine is clamped to [-1 + eps, 1 - eps] so the gradient stays finite at 0.
    """
    tr = (m1 * m2).sum((-1, -2))  # trace(m1 m2^T)
    cos = ((tr - 1.0) * 0.5).clamp(-1.0 + eps, 1.0 - eps)
    return torch.acos(cos)


def quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product of xyzw quaternions (rotation a after b)."""
    ax, ay, az, aw = a.unbind(-1)
    bx, by, bz, bw = b.unbind(-1)
    return torch.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        dim=-1,
    )




def global_to_local(glob_mats: torch.Tensor, parents) -> torch.Tensor:
    """Global rotation matrices (..., J, 3, 3) -> parent-relative ones."""
    parents = [int(p) for p in parents]
    par = torch.tensor([max(p, 0) for p in parents], device=glob_mats.device)
    local = glob_mats.index_select(-3, par).transpose(-1, -2) @ glob_mats  # one batched product
    roots = torch.tensor([p < 0 for p in parents], device=glob_mats.device)
    return torch.where(roots[:, None, None], glob_mats, local)


def nlerp_quats(q0: torch.Tensor, q1: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Per-frame blend (1 - w) q0 + w q1 on the same hemisphere, renormalised; w (B, T).
    (A blend towards the SLERP reference, not an interpolation between keyframes.)"""
    sign = torch.where((q0 * q1).sum(-1, keepdim=True) < 0, -1.0, 1.0)
    w = w[..., None, None]
    return F.normalize((1 - w) * q0 + w * sign * q1, dim=-1)
