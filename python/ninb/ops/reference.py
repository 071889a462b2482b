"""The SLERP reference motion and the keyframe weights in torch, on any device.

These are the device path of the native kernels :func:`ninb.kinematics.slerp_reference_masked`
and :func:`ninb.kinematics.keyframe_weights` (which run on CPU numpy arrays): the same
formulas, evaluated on the tensors' own device, so guidance on a GPU never copies its
keyframes to the host. Both use only tensor operations of fixed shape (no data-dependent
Python control flow), so they do not synchronise with the device either.

SLERP follows glam's ``DQuat::slerp`` in float64: inputs normalised (a zero or non-finite
quaternion becomes the identity), the shorter arc (the end negated when the dot product is
negative), and a normalised linear blend when the two are closer than one ulp of 1.
"""

from __future__ import annotations

from typing import Tuple

import torch

__all__ = ["slerp_reference_masked", "keyframe_weights"]


def _neighbour_keys(mask: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
    """Per frame, the frame of the last keyframe at or before it and of the first at or after
    it; -1 / T where there is none (mask (..., T) bool)."""
    t = mask.shape[-1]
    ar = torch.arange(t, device=mask.device).expand(mask.shape)
    prev = torch.where(mask, ar, torch.full_like(ar, -1)).cummax(-1).values
    flipped = torch.where(mask, ar, torch.full_like(ar, t)).flip(-1)
    nxt = flipped.cummin(-1).values.flip(-1)
    return prev, nxt


def _unit(q: torch.Tensor) -> torch.Tensor:
    n = q.norm(dim=-1, keepdim=True)
    inv = 1.0 / n
    ok = torch.isfinite(inv) & (inv > 0)
    ident = torch.zeros_like(q)
    ident[..., 3] = 1.0
    return torch.where(ok, q * torch.where(ok, inv, torch.ones_like(inv)), ident)


def slerp_reference_masked(key_rot: torch.Tensor, key_root: torch.Tensor,
                           mask: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
    """The SLERP reference through each row's keyframes: key_rot (B, T, J, 4) xyzw, key_root
    (B, T, 3), mask (B, T) bool (at least one key per row, not checked here: checking would
    read the mask on the host) -> float64 (rot (B, T, J, 4), root (B, T, 3)).

    Between two keyframes each joint's rotation is the shorter-arc slerp and the root is
    linear; before the first / after the last keyframe the pose of that keyframe is held."""
    q = _unit(key_rot.detach().double())
    p = key_root.detach().double()
    m = mask.to(torch.bool)
    t = m.shape[-1]
    prev, nxt = _neighbour_keys(m)
    ar = torch.arange(t, device=m.device).expand(m.shape)
    fa = torch.where(prev < 0, nxt, prev)  # before the first key: hold it
    fb = torch.where(nxt >= t, fa, nxt)  # after the last key: hold it
    gap = (fb - fa).double()
    u = torch.where(gap > 0, (ar - fa).double() / gap.clamp_min(1.0), torch.zeros_like(gap))
    b = m.shape[0]
    rows = torch.arange(b, device=m.device)[:, None]
    qa, qb = q[rows, fa], q[rows, fb]  # (B, T, J, 4)
    pa, pb = p[rows, fa], p[rows, fb]
    root = pa + u[..., None] * (pb - pa)
    uj = u[:, :, None, None]
    dot = (qa * qb).sum(-1, keepdim=True)
    qb = torch.where(dot < 0, -qb, qb)
    dot = dot.abs()
    near = dot > 1.0 - torch.finfo(torch.float64).eps
    theta = torch.acos(dot.clamp(-1.0, 1.0))
    sin_t = torch.sin(theta)
    safe = torch.where(near, torch.ones_like(sin_t), sin_t)
    arc = (qa * torch.sin(theta * (1.0 - uj)) + qb * torch.sin(theta * uj)) * (1.0 / safe)
    lin = qa * (1.0 - uj) + qb * uj
    lin = lin / lin.norm(dim=-1, keepdim=True)
    rot = torch.where(near, lin, arc)
    rot = torch.where((uj == 0) | (fa == fb)[:, :, None, None], qa, rot)
    return rot, root


def keyframe_weights(mask: torch.Tensor, window: int) -> torch.Tensor:
    """Gaussian weights (..., T) float64 around the keyframes of ``mask`` (..., T): with d the
    distance in frames to the nearest keyframe and sigma = window / 3, ``exp(-d^2 / (2
    sigma^2))`` where d <= window, else 0 (1 at keyframes; ``window=0`` gives the mask; a row
    without keyframes is all zeros)."""
    m = mask.to(torch.bool)
    t = m.shape[-1]
    prev, nxt = _neighbour_keys(m)
    ar = torch.arange(t, device=m.device).expand(m.shape)
    big = torch.full_like(ar, 2 * t + 2 * int(window) + 2)
    d = torch.minimum(torch.where(prev >= 0, ar - prev, big), torch.where(nxt < t, nxt - ar, big))
    if window == 0:
        return (d == 0).double()
    sigma = window / 3.0
    w = torch.exp(-(d.double() ** 2) / (2.0 * sigma * sigma))
    return torch.where(d <= window, torch.where(d == 0, torch.ones_like(w), w), torch.zeros_like(w))
