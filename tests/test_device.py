"""The device path: torch equivalents of the native kernels, a sampling loop that never reads a
value back on the host, and the ``device`` argument's checks (``from_pretrained``, the CLI).

No GPU is needed: the torch equivalents are compared with the native kernels on CPU tensors,
and the loop runs on PyTorch's ``meta`` device, where every tensor has a shape but no data. An
``.item()``, a ``bool()`` of a tensor, a ``.numpy()`` (native kernel) or an op mixing a host
tensor into the computation raises there, so a loop that completes on ``meta`` makes none of
the device-to-host round trips that would stall a GPU at every step.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch


from ninb.errors import NinbValueError
from ninb.kinematics import keyframe_weights, slerp_reference_masked
from ninb.ops import reference

META = torch.device("meta")


def _random_keys(seed: int, b: int = 8, t: int = 48, j: int = 5):
    g = np.random.default_rng(seed)
    q = g.normal(size=(b, t, j, 4))
    r = g.normal(size=(b, t, 3))
    m = g.random((b, t)) < 0.12
    m[:, 0] |= ~m.any(1)
    m[1] = False
    m[1, 7] = True  # a single key: held over the whole window
    m[2] = False
    m[2, [3, 4, t - 1]] = True  # adjacent keys and one on the last frame
    m[3] = False
    m[3, [5, 9]] = True
    q[3, 9] = q[3, 5] * 2.5  # the same rotation, another norm: the near-parallel branch
    m[4] = False
    m[4, [10, 20]] = True
    q[4, 20] = -q[4, 10] + 1e-3  # opposite hemispheres: the shorter arc flips the end
    m[5, 2] = True
    q[5, 2] = 0.0  # a zero quaternion is the identity
    m[6] = False
    m[6, [t - 2]] = True  # no key before t-2: the first frames hold it
    return q, r, m


@pytest.mark.parametrize("seed", [0, 1])
def test_torch_slerp_reference_matches_the_native_kernel(seed):
    q, r, m = _random_keys(seed)
    want_rot, want_root = slerp_reference_masked(q, r, m)
    rot, root = reference.slerp_reference_masked(torch.from_numpy(q), torch.from_numpy(r), torch.from_numpy(m))
    assert rot.dtype == root.dtype == torch.float64
    np.testing.assert_allclose(rot.numpy(), want_rot, rtol=0, atol=1e-12)
    np.testing.assert_allclose(root.numpy(), want_root, rtol=0, atol=1e-12)
    # and from float32 inputs, as the pipeline passes them (float tolerance)
    rot32, _ = reference.slerp_reference_masked(torch.from_numpy(q).float(), torch.from_numpy(r).float(),
                                                torch.from_numpy(m))
    np.testing.assert_allclose(rot32.numpy(), slerp_reference_masked(q.astype(np.float32), r.astype(np.float32), m)[0],
                               rtol=0, atol=1e-6)


@pytest.mark.parametrize("window", [0, 1, 4, 15, 200])
def test_torch_keyframe_weights_match_the_native_kernel(window):
    _, _, m = _random_keys(3)
    m[7] = False  # a row without keys: all zeros
    got = reference.keyframe_weights(torch.from_numpy(m), window).numpy()
    np.testing.assert_allclose(got, keyframe_weights(m, window), rtol=0, atol=1e-12)
    assert (got[7] == 0).all() and (got[m] == 1).all()


def _to(x, device):
    """A KeyframeBatch (or tensor) with every tensor moved to ``device``."""
    if torch.is_tensor(x):
        return x.to(device)
    return type(x)(**{f.name: _to(getattr(x, f.name), device) if torch.is_tensor(getattr(x, f.name))
                      else getattr(x, f.name) for f in dataclasses.fields(x)})


def _batch(pipe, b: int = 2):
    from ninb.guidance.conditioning import KeyframeBatch

    from model_fixtures import walk_motion
    c = walk_motion().slice(0, pipe.window).canonicalize()
    rot = torch.tensor(c.local_rot, dtype=torch.float32)[None].repeat(b, 1, 1, 1)
    root = torch.tensor(c.root_pos, dtype=torch.float32)[None].repeat(b, 1, 1)
    mask = torch.zeros(b, pipe.window, dtype=torch.bool)
    mask[:, [0, 50, pipe.window - 1]] = True
    mask[1, 90] = True
    return KeyframeBatch.build(pipe.vae, rot, root, mask)


@pytest.fixture()
def meta_models(tiny_model_dir):
    """A fresh pipeline's VAE and DiT on the meta device, a keyframe batch and the DiT's
    prepared condition built on the CPU (the setup before the loop may read the host) and moved."""
    from ninb.pipeline import InBetweener

    pipe = InBetweener.from_pretrained(tiny_model_dir)
    kb = _batch(pipe)
    cond = pipe.dit.prepare(kb.feats, kb.mask)
    cond = type(cond)(valid=cond.valid.to(META), kv=[(k.to(META), v.to(META)) for k, v in cond.kv],
                      null_out=[n.to(META) for n in cond.null_out])
    pipe.vae.to(META)
    pipe.dit.to(META)
    return pipe, _to(kb, META), cond


@pytest.mark.parametrize("method", ["img", "img-geo", "img-slerp", "dps"])
def test_sampling_loop_reads_nothing_back_on_the_host(meta_models, method):
    from ninb.diffusion import DDIMSampler
    from ninb.guidance.config import GuidanceConfig
    from ninb.guidance.dps import DPSHooks
    from ninb.guidance.img import IMGHooks
    from ninb.guidance.refine import refine_latent

    pipe, kb, cond = meta_models
    g = GuidanceConfig(inner_steps=2)
    sampler = DDIMSampler(pipe.schedule, 4, eta=1.0)  # eta > 0: fresh noise at every step
    # the IMG hooks build their keyframe weights here, on the device (the torch equivalent)
    hooks = DPSHooks(pipe.vae, kb, g) if method == "dps" else IMGHooks(method, pipe.vae, kb, sampler, g)

    def denoise(z, t):  # what guidance.steps.make_denoiser binds: the DiT at the step's one timestep
        return pipe.dit.forward_prepared(z, t[0], cond, 1.2)

    z = sampler.sample(denoise, (kb.batch, pipe.vae.latent_dim), device=META, hooks=hooks)
    z = refine_latent(pipe.vae, z, kb, g, 2)
    q, r = pipe.vae.decode_arrays(pipe.vae.denormalize_latent(z),
                                  torch.arange(kb.length, dtype=torch.float32, device=META))
    assert z.device == q.device == r.device == META
    assert tuple(q.shape) == (kb.batch, kb.length, pipe.skeleton.n_joints, 4)


def test_meta_device_catches_a_host_read(meta_models):
    """The check above can fail: the DiT given a (B,) timestep vector tests on the host that its
    entries agree, which ``meta`` refuses (so make_denoiser passes the one timestep instead), and
    a native kernel reads its input on the host."""
    pipe, kb, cond = meta_models
    z = torch.empty(kb.batch, pipe.vae.latent_dim, device=META)
    with pytest.raises(RuntimeError, match="meta"):
        pipe.dit.forward_prepared(z, torch.full((kb.batch,), 10, device=META), cond, 1.2)
    with pytest.raises(NotImplementedError, match="meta"):  # a native kernel copies its input to the host
        keyframe_weights(kb.mask, 5)


def test_make_denoiser_uses_the_step_timestep(tiny_pipe):
    from ninb.guidance.config import GuidanceConfig
    from ninb.guidance.steps import make_denoiser

    kb = _batch(tiny_pipe, 3)
    z = torch.randn(3, tiny_pipe.vae.latent_dim, generator=torch.Generator().manual_seed(0))
    t = torch.full((3,), 400)
    with torch.no_grad():
        got = make_denoiser(tiny_pipe.dit, kb.feats, kb.mask, 1.2, GuidanceConfig(denoiser_precision="fp32"))(z, t)
        want = tiny_pipe.dit.forward_cfg(z, t, kb.feats, kb.mask, 1.2)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("bad", ["gpu", "cuda:x", "cpu:1", "auto:0", "", "cuda:99999"])
def test_a_bad_device_string_is_a_typed_error(bad):
    from ninb.device import resolve_device

    with pytest.raises(NinbValueError, match=r"^device: .*(not a device|CUDA|cuda)"):
        resolve_device(bad)


def test_devices_that_are_missing_or_unsupported_are_typed_errors():
    from ninb.device import resolve_device

    assert resolve_device("auto") == (torch.device("cuda") if torch.cuda.is_available() else torch.device("cpu"))
    assert resolve_device(" CPU ") == torch.device("cpu") and resolve_device(None) == torch.device("cpu")
    with pytest.raises(NinbValueError, match="^device: device type 'meta' is not supported"):
        resolve_device(META)
    with pytest.raises(NinbValueError, match="^where: expected a device name"):
        resolve_device(3, "where")
    if not torch.cuda.is_available():
        with pytest.raises(NinbValueError, match="'cuda' requested but CUDA is not available"):
            resolve_device("cuda")
    else:
        n = torch.cuda.device_count()
        with pytest.raises(NinbValueError, match=f"only {n} CUDA device"):
            resolve_device(f"cuda:{n}")


def test_from_pretrained_checks_the_device_before_loading(tiny_model_dir):
    from ninb.pipeline import InBetweener

    # the device error, not the missing model's
    with pytest.raises(NinbValueError, match="^device: 'tpu' is not a device"):
        InBetweener.from_pretrained(tiny_model_dir / "no-such-model", device="tpu")
    if not torch.cuda.is_available():
        with pytest.raises(NinbValueError, match="CUDA is not available"):
            InBetweener.from_pretrained(tiny_model_dir, device="cuda")


def test_explicit_cpu_device_gives_the_default_samples_where_the_inputs_are(tiny_model_dir):
    from ninb.pipeline import InBetweener

    pipe = InBetweener.from_pretrained(tiny_model_dir, device="cpu")
    default = InBetweener.from_pretrained(tiny_model_dir)
    assert pipe.device == default.device == torch.device("cpu")
    assert next(pipe.dit.parameters()).device == torch.device("cpu")
    kb = _batch(pipe, 2)
    args = (kb.local_rot, kb.root_pos, kb.mask)
    a = pipe.sample_windows(*args, method="img", steps=4, seed=5)
    b = default.sample_windows(*args, method="img", steps=4, seed=5)
    assert a[0].device == torch.device("cpu")
    torch.testing.assert_close(a, b, rtol=0, atol=0)


@pytest.mark.parametrize("argv", [
    ["inbetween", "x.bvh", "--frames", "0,10", "--out", "o", "--device", "tpu"],
    ["train", "ldm", "--data", "d", "--vae", "v", "--out", "o", "--device", "cuda:"],
    ["eval", "--data", "d", "--device", "gpu"],
    ["train", "evaluator", "--data", "d", "--out", "o", "--device", "npu"],
])
def test_cli_refuses_a_bad_device_in_one_line(argv, capsys, tmp_path, monkeypatch):
    from ninb.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "argument --device:" in err[0] and "is not a device" in err[0] and "Traceback" not in "\n".join(err)


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the message of a machine without CUDA")
@pytest.mark.parametrize("argv", [
    ["train", "vae", "--data", "d", "--out", "o", "--device", "cuda"],
    ["eval", "--data", "d", "--device", "cuda"],
])
def test_cli_names_the_option_when_cuda_is_missing(argv, capsys, tmp_path, monkeypatch):
    from ninb.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("ninb: error: --device: 'cuda' requested but CUDA is not available"), err
    assert not (tmp_path / "o").exists()  # refused before anything was written
