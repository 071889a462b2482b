"""The ``mmm`` baseline as a method (:mod:`ninb.models.mmm`): keyframes as unmasked codes.

On the canonical window every method works on, the SLERP/linear interpolation through the keys
(:attr:`KeyframeBatch.local_rot`/``root_pos``: the keys at their frames, the reference elsewhere) is
encoded by the MMM's VQ-VAE; the codes whose frames hold a key are kept, every other code is masked
and filled by :func:`~ninb.models.mmm.fill_codes`, and the VQ-VAE decodes the codes to poses. A code
covers ``window / positions`` frames (4 by default), so a kept code carries its key and the
interpolation next to it; the keys are matched only as well as the tokenizer reconstructs them, as in
MMM's own editing, and any post-process (refinement, ``exact``) applies as for the other methods.

Sampling draws from each row's own generator, so a row's motion does not depend on the batch.
Full-body keys only (a :class:`~ninb.errors.KeyframeError` otherwise).
"""

from __future__ import annotations

from typing import Tuple

import torch

from ..errors import KeyframeError
from ..models.mmm import fill_codes
from ..ops.geometry import matrix_to_quat, quat_to_matrix

__all__ = ["run_mmm", "known_codes"]


def known_codes(mask: torch.Tensor, frames_per_code: int) -> torch.Tensor:
    """Keyframe mask (B, T) -> (B, T / frames_per_code): the codes whose frames hold a key."""
    b, t = mask.shape
    return mask.reshape(b, t // frames_per_code, frames_per_code).any(-1)


def run_mmm(run) -> Tuple[torch.Tensor, torch.Tensor]:
    kb = run.kb
    if kb.partial is not None:
        raise KeyframeError("method mmm: full-body keyframes only (its tokens are whole poses); "
                            "use an img method for partial keys")
    if run.frame_models is None:
        raise KeyframeError("method mmm: this pipeline has no frame models")
    model = run.frame_models("mmm")
    vq = model.vq
    with torch.no_grad():
        lx, gx = vq.normalized_inputs(vq.features(quat_to_matrix(kb.local_rot), kb.root_pos))
        idx = vq.net.codes(lx, gx)
        known = known_codes(kb.mask.bool(), model.frames_per_code)
        gens = run.generator
        if gens is None or isinstance(gens, torch.Generator):
            codes = fill_codes(model.transformer, idx, known, gens)
        else:
            codes = torch.cat([fill_codes(model.transformer, idx[i:i + 1], known[i:i + 1], g)
                               for i, g in enumerate(gens)])
        out = vq.decode(vq.net.codes_to_latent(codes), torch.arange(vq.window, dtype=torch.float32,
                                                                     device=codes.device))
    return matrix_to_quat(out["local_mats"]), out["root_pos"]
