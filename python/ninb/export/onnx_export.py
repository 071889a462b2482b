"""``InBetweener`` -> an ONNX export that a runtime without Python runs end to end.

A folder holds

* ``dit_step.onnx``: one classifier-free-guided denoiser call (:class:`~ninb.export.graphs.DiTStep`);
* ``decoder.onnx``: the VAE decoder at every frame of the window (:class:`~ninb.export.graphs.Decoder`);
* ``manifest.json``: what the sampler around them needs (:func:`build_manifest`): the DDIM
  timesteps and their ``alpha_bar``, the default step count, eta and CFG scale, the skeleton (with
  its BVH layout and the hip pair that defines facing), its joint map and typical pose (for keys
  on other rigs), the key features' normalisation, and each graph's SHA-256.

The runtime's method is ``none`` (classifier-free guidance, no gradient guidance): IMG's
guidance differentiates through the decoder, which a forward-only runtime cannot.
``rust/ninb-runtime`` (``ninb-rt``) reads this folder; docs/runtime.md describes the contract.
"""

from __future__ import annotations

import copy
import hashlib
import inspect
import json
import os
import warnings
from pathlib import Path
from typing import Any, Dict, Optional, Union

import numpy as np
import torch

from ..diffusion import DDIMSampler
from ..errors import NinbValueError
from ..guidance.conditioning import key_feature_dim, key_feature_stats
from ..sampling import denoiser_for
from .graphs import Decoder, DiTStep

__all__ = ["FORMAT", "VERSION", "OPSETS", "DEFAULT_OPSET", "METHOD", "EXACT_WINDOW", "export_onnx",
           "build_manifest", "default_steps", "sampler_guidance", "store_half", "HALF_MIN_ELEMENTS"]

FORMAT = "ninb-onnx-export"
#: 2: the DiT step embeds channel-masked keys in the form tract evaluates correctly
#: (:class:`~ninb.export.graphs.DiTStep`); the runtime refuses other versions
VERSION = 2
#: opsets the exporter writes: 17 (LayerNormalization as one op; onnxruntime, tract, Unreal NNE)
#: and 15 (Unity's inference engine reads 7 to 15; LayerNormalization decomposed)
OPSETS = (15, 17)
DEFAULT_OPSET = 17
#: the sampling method the export runs (``ninb.guidance.METHODS``): CFG without gradient guidance
METHOD = "none"
#: half-width in frames of the ``exact`` post-process's blend (``ninb.guidance.exact.exact_hits``)
EXACT_WINDOW = 45
#: the step count of a pipeline that names no default sampler
REFERENCE_STEPS = 100
#: float32 weight initialisers with at least this many elements are stored as float16, each
#: behind a Cast to float32 in the graph (the graphs' inputs, outputs and arithmetic stay
#: float32); the small ones (biases, norms, embeddings of a few rows) stay float32
HALF_MIN_ELEMENTS = 1 << 14
DIT_FILE = "dit_step.onnx"
DECODER_FILE = "decoder.onnx"
MANIFEST_FILE = "manifest.json"


def default_steps(pipe: Any) -> int:
    """The step count ``pipe`` samples with by default: its ``default_steps`` (the model card's
    default sampler, :mod:`ninb.sampling`) where the pipeline has one, else the card's
    ``sampler.steps``, else the ``steps`` default of :meth:`InBetweener.inbetween`."""
    steps = getattr(pipe, "default_steps", None)
    if isinstance(steps, int):
        return steps
    card = getattr(pipe, "card", None) or {}
    sampler = card.get("sampler") if isinstance(card.get("sampler"), dict) else {}
    if sampler.get("steps") is not None:
        return int(sampler["steps"])
    default = inspect.signature(type(pipe).inbetween).parameters["steps"].default
    if not isinstance(default, int):
        return REFERENCE_STEPS
    return default


def sampler_guidance(pipe: Any, steps: int) -> Any:
    """The :class:`~ninb.guidance.GuidanceConfig` a call with ``steps`` steps samples with: the
    card's guidance and, where the pipeline has a default sampler, its settings at its steps."""
    sampler = getattr(pipe, "sampler", None)
    overrides = sampler.overrides(steps) if hasattr(sampler, "overrides") else {}
    if not overrides:
        return pipe.guidance
    return type(pipe.guidance).from_dict({**pipe.guidance.to_dict(), **overrides})


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _floats(x) -> list:
    return [float(v) for v in np.asarray(x, dtype=np.float64).reshape(-1)]


def build_manifest(pipe: Any, steps: int, cfg: float, opset: int, files: Dict[str, str],
                   student_cfg: Optional[float] = None) -> Dict[str, Any]:
    """The manifest of an export of ``pipe`` (see the module docstring); ``files`` maps each
    graph's role to its SHA-256. ``cfg`` is the scale the runtime applies in the DiT graph;
    ``student_cfg``, when the graph is the model's distilled student, the scale it learnt (the one a
    Python call passes for the same samples)."""
    vae, sk = pipe.vae, pipe.skeleton
    j = sk.n_joints
    gcfg = sampler_guidance(pipe, steps)
    sampler = DDIMSampler(pipe.schedule, steps, eta=gcfg.eta)
    mean, std = key_feature_stats(vae, torch.float64)
    skel = sk.to_dict()
    skel["hip_pair"] = list(sk.hip_pair())
    from ..rig.joint_map import JointMap

    reference = pipe._reference_pose()
    return {
        "format": FORMAT,
        "version": VERSION,
        "model": pipe.card.get("name", Path(pipe.directory).name if pipe.directory else "model"),
        "licence": pipe.card.get("licence"),
        "opset": opset,
        "fps": float(pipe.fps),
        "window": int(pipe.window),
        "latent_dim": int(vae.latent_dim),
        "n_joints": j,
        "key_feature_dim": key_feature_dim(j),
        "file_scale": float(vae.file_scale),
        "method": METHOD,
        "sampler": {"kind": "ddim", "steps": len(sampler), "eta": float(sampler.eta),
                    "default_steps": default_steps(pipe),
                    "timesteps": [int(t) for t in sampler.timesteps],
                    "alpha_bar": [pipe.schedule.alpha_bar(int(t)) for t in sampler.timesteps],
                    "guided": [True] * len(sampler.timesteps)},  # classifier-free guidance at every step
        "schedule": pipe.schedule.to_dict(),
        "cfg": float(cfg),
        "student": None if student_cfg is None else {"cfg": float(student_cfg)},
        "exact_window": EXACT_WINDOW,
        "key_features": {"layout": "root-relative positions (3J), root-relative global 6D rotations "
                                   "(first two rows, 6J), root orientation 6D (6), root position (3)",
                         "mean": _floats(mean), "std": _floats(std)},
        "skeleton": skel,
        # keys on another rig: the model skeleton's roles, and the model's typical pose (local
        # quaternions, xyzw) that retargeted keys keep where they cannot aim or twist a joint
        "joint_map": JointMap.detect(sk).to_dict(),
        "reference_pose": [_floats(q) for q in reference],
        "graphs": {
            "dit_step": {"file": DIT_FILE, "sha256": files["dit_step"],
                         "inputs": {"z_t": [1, vae.latent_dim], "t": [1], "key_feats": [1, pipe.window, key_feature_dim(j)],
                                    "key_mask": [1, pipe.window], "cfg": [1]},
                         "outputs": {"z0": [1, vae.latent_dim]}},
            "decoder": {"file": DECODER_FILE, "sha256": files["decoder"],
                        "inputs": {"z": [1, vae.latent_dim]},
                        "outputs": {"local_mats": [1, pipe.window, j, 3, 3], "root_pos": [1, pipe.window, 3]}},
        },
    }


def _export(module: torch.nn.Module, args: tuple, path: Path, inputs: list, outputs: list, opset: int) -> None:
    with warnings.catch_warnings(), torch.no_grad():
        # the TorchScript exporter warns about its own deprecation and about constant tensors it
        # records; the fixed-shape graphs it writes are what the runtimes need (the dynamo exporter
        # cannot write opset 15: its version converter stops at dynamic axes)
        warnings.simplefilter("ignore")
        torch.onnx.export(module, args, str(path), input_names=inputs, output_names=outputs,
                          opset_version=opset, dynamo=False, do_constant_folding=True)


def store_half(path: Path, min_elements: int = HALF_MIN_ELEMENTS) -> int:
    """Rewrites the ONNX graph at ``path`` with its float32 initialisers of at least
    ``min_elements`` elements stored as float16, each read through a ``Cast`` to float32 under
    its old name (a tensor that float16 cannot hold finitely stays float32). Returns the
    number of initialisers stored as float16."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    model = onnx.load(str(path))
    g = model.graph
    inits, casts = [], []
    for init in g.initializer:
        if init.data_type == TensorProto.FLOAT and int(np.prod(init.dims)) >= min_elements:
            arr = numpy_helper.to_array(init)
            half = arr.astype(np.float16)
            if np.isfinite(half).all():
                inits.append(numpy_helper.from_array(half, f"{init.name}__f16"))
                casts.append(helper.make_node("Cast", [f"{init.name}__f16"], [init.name], to=TensorProto.FLOAT,
                                              name=f"{init.name}__cast"))
                continue
        inits.append(init)
    if casts:
        del g.initializer[:]
        g.initializer.extend(inits)
        nodes = casts + list(g.node)
        del g.node[:]
        g.node.extend(nodes)
        onnx.checker.check_model(model)
        onnx.save(model, str(path))
    return len(casts)


def export_onnx(pipe: Any, out_dir: Union[str, os.PathLike], steps: Optional[int] = None,
                cfg: Optional[float] = None, opset: int = DEFAULT_OPSET, overwrite: bool = False) -> Path:
    """Write the ONNX export of ``pipe`` (an :class:`~ninb.pipeline.InBetweener`) into ``out_dir``.

    Args:
        steps: DDIM steps the runtime samples with by default (default :func:`default_steps`).
        cfg: classifier-free guidance scale (default: the model's for method ``none``).
        opset: ONNX opset, one of :data:`OPSETS`.
        overwrite: replace an existing export in ``out_dir`` (else a non-empty folder is refused).
    Returns:
        the manifest's path.
    """
    from .._checks import check_float, check_int

    from ..models.vae import architecture_of

    if architecture_of(pipe.vae.config) != "inr":
        raise NinbValueError(f"model: the export takes INR models; this one's VAE is a "
                             f"{architecture_of(pipe.vae.config)} VAE (docs/representations.md)")
    if check_int(opset, "opset") not in OPSETS:
        raise NinbValueError(f"opset: expected one of {', '.join(map(str, OPSETS))}, got {opset}")
    steps = check_int(default_steps(pipe) if steps is None else steps, "steps", 1, pipe.schedule.num_steps)
    cfg = pipe.default_cfg(METHOD) if cfg is None else check_float(cfg, "cfg", 0.0, 100.0)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise NinbValueError(f"out: {out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise NinbValueError(f"out: {out} is not empty (pass overwrite=True to replace an export there)")
    out.mkdir(parents=True, exist_ok=True)
    # a distilled student stands in for the DiT where a call would sample with it (ninb.sampling)
    net, graph_cfg = denoiser_for(pipe.dit, getattr(pipe, "student", None), METHOD, steps, cfg)
    vae, dit = copy.deepcopy(pipe.vae).cpu().float(), copy.deepcopy(net).cpu().float()
    j, w, d = pipe.skeleton.n_joints, pipe.window, vae.latent_dim
    f = key_feature_dim(j)
    step = DiTStep(dit, j, w).eval()
    mask = torch.zeros(1, w)
    mask[0, [0, w // 2, w - 1]] = 1.0
    _export(step, (torch.zeros(1, d), torch.tensor([500.0]), torch.zeros(1, w, f), mask, torch.tensor([1.5])),
            out / DIT_FILE, ["z_t", "t", "key_feats", "key_mask", "cfg"], ["z0"], opset)
    _export(Decoder(vae).eval(), (torch.zeros(1, d),), out / DECODER_FILE, ["z"], ["local_mats", "root_pos"], opset)
    for name in (DIT_FILE, DECODER_FILE):
        store_half(out / name, HALF_MIN_ELEMENTS)
    files = {"dit_step": _sha256(out / DIT_FILE), "decoder": _sha256(out / DECODER_FILE)}
    manifest = build_manifest(pipe, steps, graph_cfg, opset, files, None if net is pipe.dit else cfg)
    path = out / MANIFEST_FILE
    path.write_text(json.dumps(manifest, indent=1) + "\n")
    return path
