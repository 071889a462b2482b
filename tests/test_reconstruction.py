"""``ninb.eval.reconstruction`` with an evaluator: the reconstructions are scored exactly as the
real windows are (a perfect decoder gives the floor), and a worse decoder scores worse."""

from __future__ import annotations


import numpy as np
import pytest
import torch

from eval_fixtures import build_model

from ninb.eval.reconstruction import evaluate_reconstruction
from ninb.models.vae import MotionVAE
from ninb.ops.geometry import quat_to_matrix


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("recon")
    return root, build_model(root)


def _perfect(vae: MotionVAE, noise: float = 0.0) -> MotionVAE:
    """The VAE with its latent replaced by the window itself: decode returns the input (plus noise)."""
    def encode_arrays(q, r):
        return (q, r)

    def decode(z):
        q, r = z
        if noise:
            g = torch.Generator().manual_seed(0)
            q = q + noise * torch.randn(q.shape, generator=g)
            q = q / q.norm(dim=-1, keepdim=True)
        mats = quat_to_matrix(q)
        return {"local_mats": mats, "root_pos": r, "world_pos": vae.features(mats, r)["world_pos"]}

    vae.encode_arrays, vae.decode = encode_arrays, decode
    return vae


def test_a_perfect_decoder_scores_the_floor_and_noise_scores_worse(folder):
    root, model = folder
    vae = MotionVAE.from_pretrained(model / "vae")
    res = evaluate_reconstruction(_perfect(vae), root / "data", "test", evaluator=model / "evaluator")
    for k in ("fid", "kid", "jerk_ratio"):
        assert np.isfinite(res[f"{k}_real"]) and res[f"{k}_rec"] == pytest.approx(res[f"{k}_real"], abs=1e-4), k
    assert res["position_error_cm"] < 1e-3
    noisy = evaluate_reconstruction(_perfect(MotionVAE.from_pretrained(model / "vae"), noise=0.2), root / "data",
                                    "test", evaluator=model / "evaluator")
    assert noisy["fid_real"] == pytest.approx(res["fid_real"])
    assert noisy["fid_rec"] > res["fid_rec"] + 1e-3 and noisy["jerk_ratio_rec"] > 1.5 * noisy["jerk_ratio_real"]


def test_without_an_evaluator_no_scores(folder):
    root, model = folder
    res = evaluate_reconstruction(MotionVAE.from_pretrained(model / "vae"), root / "data", "test")
    assert "fid_rec" not in res and np.isfinite(res["position_error_cm"])
