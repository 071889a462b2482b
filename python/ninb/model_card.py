"""The model folder and its card: loaded and checked for :class:`ninb.InBetweener`, written by
``ninb package`` and ``ninb train ldm``.

A model folder holds ``vae/`` (a MotionVAE checkpoint), ``dit/`` (the denoiser), ``model.json``
(the card: data source and licence, guidance defaults, each method's classifier-free guidance
scale, the demo keyframes) and optionally ``condmdi/``, ``tst/`` (motion-space baselines) and
``evaluator/``. The card is plain JSON written by ``ninb package`` or by hand; a wrong value (a
string fps, a window that disagrees with the VAE, demo poses of the wrong shape) is a
:class:`~ninb.errors.CheckpointError` naming the file and the field at load, not a torch error deep
in sampling or in the demo. Guidance values are checked by :class:`~ninb.guidance.GuidanceConfig`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Optional

import numpy as np

from ._checks import check_cfg, check_float, check_int
from .diffusion import NoiseSchedule
from .errors import CheckpointError, NinbValueError
from .guidance.config import DEFAULT_CFG, GuidanceConfig
from .guidance.registry import METHODS
from .models.hub import resolve_model_dir
from .models.vae import MotionVAE
from .sampling import SamplerDefaults, Student

__all__ = ["CARD", "DEFAULT_CFG", "ModelFolder", "load_model", "dit_fingerprint", "load_student", "load_frame_model", "check_card",
           "check_cfg_defaults", "load_schedule", "write_card", "demo_poses"]

#: the card's file name in a model folder
CARD = "model.json"
_TEXT_FIELDS = ("name", "data", "licence", "description")


@dataclass
class ModelFolder:
    """The parts of a loaded model folder (:func:`load_model`)."""

    vae: MotionVAE
    dit: Any
    schedule: NoiseSchedule
    guidance: GuidanceConfig
    card: Dict[str, Any] = field(default_factory=dict)
    directory: Optional[Path] = None


def _fail(path: Path, name: str, message: str) -> CheckpointError:
    return CheckpointError(f"{path}: {name}: {message}")


def load_schedule(config: Any, where: Path) -> NoiseSchedule:
    """The noise schedule of a checkpoint's ``config.schedule``; a bad value is a
    :class:`CheckpointError` naming ``where``."""
    try:
        return NoiseSchedule.from_dict(config)
    except (NinbValueError, TypeError, ValueError) as e:
        raise CheckpointError(f"{where}: config.schedule: {e}") from None


def check_cfg_defaults(value: Any, where: str) -> Dict[str, float]:
    """The card's ``cfg`` (``{method: scale}``, each method's classifier-free guidance scale when a
    call gives none), checked; a :class:`CheckpointError` naming ``where`` and the field."""
    if not isinstance(value, dict):
        raise CheckpointError(f"{where}: cfg: expected an object {{method: scale}}, got {type(value).__name__}")
    out = {}
    for method, scale in value.items():
        if method not in METHODS:
            raise CheckpointError(f"{where}: cfg.{method}: unknown method; expected one of {', '.join(METHODS)}")
        try:
            out[method] = check_cfg(scale, f"cfg.{method}", CheckpointError)
        except CheckpointError as e:
            raise CheckpointError(f"{where}: {e}") from None
    return out


def _numbers(value: Any, path: Path, name: str, shape: tuple) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise _fail(path, name, f"expected numbers of shape {shape}, got {type(value).__name__}") from None
    if a.shape != shape:
        raise _fail(path, name, f"expected shape {shape}, got {a.shape}")
    if not np.isfinite(a).all():
        raise _fail(path, name, "contains NaN or infinite values")
    return a


def check_card(card: Any, path: Path, vae: MotionVAE) -> GuidanceConfig:
    """Checks every field of a card against its VAE; returns its guidance defaults. Raises
    :class:`CheckpointError` naming ``path`` and the field for a bad value."""
    if not isinstance(card, dict):
        raise CheckpointError(f"{path}: expected a JSON object, got {type(card).__name__}")
    for key in _TEXT_FIELDS:
        if key in card and not isinstance(card[key], str):
            raise _fail(path, key, f"expected a string, got {type(card[key]).__name__}")
    try:
        if "fps" in card:
            fps = check_float(card["fps"], "fps", 0.0, lo_open=True, error=CheckpointError)
            if abs(fps - float(vae.fps)) > 1e-3 * fps:
                raise _fail(path, "fps", f"{fps:g} disagrees with the VAE's {float(vae.fps):g}")
        if "window" in card:
            w = check_int(card["window"], "window", 1, error=CheckpointError)
            if w != int(vae.window):
                raise _fail(path, "window", f"{w} disagrees with the VAE's {int(vae.window)}")
    except CheckpointError as e:
        if str(e).startswith(str(path)):
            raise
        raise CheckpointError(f"{path}: {e}") from None
    if not isinstance(card.get("guidance", {}), dict):
        raise _fail(path, "guidance", f"expected an object of GuidanceConfig fields, got {type(card['guidance']).__name__}")
    check_cfg_defaults(card.get("cfg", {}), str(path))
    if "demo" in card:
        _check_demo(card["demo"], path, vae.skeleton.n_joints)
    try:
        return GuidanceConfig.from_dict(card.get("guidance", {}))
    except (NinbValueError, TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: guidance: {e}") from None


def _check_demo(demo: Any, path: Path, n_joints: int) -> None:
    if not isinstance(demo, dict):
        raise _fail(path, "demo", f"expected an object, got {type(demo).__name__}")
    poses = demo.get("poses", [])
    if not isinstance(poses, list):
        raise _fail(path, "demo.poses", f"expected a list, got {type(poses).__name__}")
    for i, p in enumerate(poses):
        if not isinstance(p, dict):
            raise _fail(path, f"demo.poses[{i}]", f"expected an object, got {type(p).__name__}")
        rot = _numbers(p.get("local_rot"), path, f"demo.poses[{i}].local_rot", (n_joints, 4))
        if (np.linalg.norm(rot, axis=-1) < 1e-6).any():
            raise _fail(path, f"demo.poses[{i}].local_rot", "holds a zero quaternion")
        _numbers(p.get("root_pos"), path, f"demo.poses[{i}].root_pos", (3,))
    if "frames" in demo:
        frames = demo["frames"]
        if not isinstance(frames, list) or not frames:
            raise _fail(path, "demo.frames", "expected a non-empty list of frame indices")
        for i, f in enumerate(frames):
            if isinstance(f, bool) or not isinstance(f, int) or not 0 <= f < 1 << 31:
                raise _fail(path, f"demo.frames[{i}]", f"expected a frame index >= 0, got {f!r}")
        if any(b <= a for a, b in zip(frames, frames[1:])):
            raise _fail(path, "demo.frames", f"expected increasing frame indices, got {frames}")
        if len(frames) > len(poses):
            raise _fail(path, "demo.frames", f"{len(frames)} frames for {len(poses)} poses")
    if "offset" in demo:
        _numbers(demo["offset"], path, "demo.offset", (3,))


def _not_a_model_folder(d: Path) -> CheckpointError:
    """The error for a folder without ``dit/``: for a training run's checkpoint it names the
    command that makes a model folder of it."""
    kind = None
    for cfg in (d / "config.json", d / "best" / "config.json"):
        try:
            kind = json.loads(cfg.read_text()).get("kind")
            break
        except (OSError, ValueError, AttributeError):
            continue
    if (d / "model" / CARD).is_file():
        return CheckpointError(f"{d}: a training run; its model folder is {d / 'model'}")
    if kind == "ninb.dit":
        return CheckpointError(f"{d}: a DiT checkpoint of a training run, not a model folder (vae/, dit/, {CARD}); "
                               f"make one with `ninb package --vae VAE --dit {d} --data DATA --out MODEL`")
    if kind == "ninb.vae":
        return CheckpointError(f"{d}: a VAE checkpoint, not a model folder; train its denoiser with "
                               f"`ninb train ldm --vae {d} --data DATA --out RUN`, which writes RUN/model")
    return CheckpointError(f"{d}: no dit/ folder (a model folder holds vae/, dit/ and {CARD}; `ninb package` makes one)")


def load_model(name_or_dir: Any) -> ModelFolder:
    """A shipped model name or a model folder -> its checked parts (:class:`ModelFolder`)."""
    from .models.dit import load_dit

    d = resolve_model_dir(name_or_dir)
    if not (d / "dit").is_dir():
        raise _not_a_model_folder(d)
    vae = MotionVAE.from_pretrained(d / "vae" if (d / "vae").is_dir() else d)
    dit, schedule_config, _ = load_dit(d / "dit")
    schedule = load_schedule(schedule_config, d / "dit" / "config.json")
    card: Dict[str, Any] = {}
    if (d / CARD).is_file():
        try:
            card = json.loads((d / CARD).read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise CheckpointError(f"{d / CARD}: not valid JSON ({e})") from None
    guidance = check_card(card, d / CARD, vae)
    return ModelFolder(vae, dit, schedule, guidance, card, d)


def dit_fingerprint(folder: Path) -> str:
    """The SHA-256 of a model folder's DiT weights, as its checkpoint records it: what a student
    (``ninb train distill``) records of its teacher."""
    where = Path(folder) / "dit" / "config.json"
    try:
        return str(json.loads(where.read_text())["files"]["dit.safetensors"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise CheckpointError(f"{where}: no weights hash of dit.safetensors ({e!r})") from None


def load_student(folder: Optional[Path], sampler: SamplerDefaults, where: str, dit: Any) -> Optional[Student]:
    """The student a card's ``sampler.student`` names (None when it names none), checked: a
    :class:`CheckpointError` naming the folder when it is missing, is no student, was distilled
    from another DiT or for another step count than ``sampler.steps``."""
    from .models.dit import load_dit

    if sampler.student is None:
        return None
    if folder is None:
        raise CheckpointError(f"{where}: sampler.student: {sampler.student!r} names a folder, but the model was not "
                              f"loaded from a model folder")
    d = Path(folder) / sampler.student
    if not (d / "config.json").is_file():
        raise CheckpointError(f"{where}: sampler.student: {d} holds no checkpoint (make one with "
                              f"`ninb train distill --model {folder} --data DATA --out RUN` and copy RUN/best there)")
    student, _, doc = load_dit(d)
    meta = doc.get("meta", {}).get("student") if isinstance(doc.get("meta"), dict) else None
    if not isinstance(meta, dict):
        raise CheckpointError(f"{d}: a DiT checkpoint without meta.student, not a distilled student (`ninb train distill`)")
    teacher = dit_fingerprint(Path(folder))
    if meta.get("teacher") != teacher or student.config.to_dict() != dit.config.to_dict():
        raise CheckpointError(f"{d}: a student of another DiT (its teacher's weights {str(meta.get('teacher'))[:12]}..., "
                              f"this model's dit/ {teacher[:12]}...)")
    steps = check_int(meta.get("steps"), f"{d}: meta.student.steps", 1, error=CheckpointError)
    cfg = check_float(meta.get("cfg"), f"{d}: meta.student.cfg", 0.0, 100.0, error=CheckpointError)
    if steps != sampler.steps:
        raise CheckpointError(f"{where}: sampler.steps: {sampler.steps}, but the student in {d} was distilled for "
                              f"{steps} steps")
    for p in student.parameters():
        p.requires_grad_(False)
    return Student(student.eval(), steps, cfg)


def load_frame_model(directory: Optional[Path], kind: str, n_joints: int, window: int, skeleton=None):
    """The baseline ``kind`` ("condmdi", "tst" or "mmm") of a model folder, from
    ``<folder>/<kind>/`` (a :class:`CheckpointError` naming the folder when it has none, or when
    its skeleton or window differs from the model's), frozen."""
    from .models.frames import load_frame_model as load
    from .models.mmm import load_mmm

    d = None if directory is None else Path(directory) / kind
    if d is None or not (d / "config.json").is_file():
        raise CheckpointError(f"method {kind}: the model folder {directory} has no {kind}/ checkpoint "
                              f"(train one: ninb train {kind} --data ... --out ...; docs/training.md)")
    if kind == "mmm":
        model, doc = load_mmm(d), {}
        if skeleton is not None and not model.vq.skeleton.same_as(skeleton):
            raise CheckpointError(f"{d / 'vq'}: the MMM's tokenizer has another skeleton than the model's")
    else:
        model, doc = load(d, kind)
    if model.config.n_joints != n_joints or model.config.window != window:
        raise CheckpointError(f"{d}: a {model.config.n_joints}-joint, {model.config.window}-frame {kind} "
                              f"does not fit this {n_joints}-joint, {window}-frame model")
    if kind == "condmdi":
        model.schedule = load_schedule(doc["config"].get("schedule", {}), d / "config.json")
    for q in model.parameters():
        q.requires_grad_(False)
    return model


def demo_poses(ds) -> list:
    """Two representative first poses of a prepared split (``ds``: a
    :class:`~ninb.data.windows.WindowDataset`) for ``ninb demo``: walking windows when it has them."""
    labels = ds.manifest.get("content_labels", [])
    walk = labels.index("walk") if "walk" in labels else 0
    idx = [i for i in range(len(ds)) if int(ds.content[i]) == walk and not int(ds.mirrored[i])]
    if len(idx) < 2:
        idx = list(range(min(2, len(ds))))
    picks = [idx[0], idx[len(idx) // 2]] if idx else []
    clips = ds.manifest.get("clips", [])
    return [{"local_rot": ds.local_rot[i, 0].double().numpy().round(6).tolist(),
             "root_pos": ds.root_pos[i, 0].double().numpy().round(6).tolist(),
             **({"source": clips[int(ds.clip[i])]["name"]} if int(ds.clip[i]) < len(clips) else {})} for i in picks]


def write_card(out: Path, card: Dict[str, Any], vae: Optional[MotionVAE] = None) -> Path:
    """Check ``card`` against the folder's VAE (``vae``, else ``out/vae``) and write it as
    ``out/model.json``."""
    out = Path(out)
    check_card(card, out / CARD, vae if vae is not None else MotionVAE.from_pretrained(out / "vae"))
    (out / CARD).write_text(json.dumps(card, indent=1))
    return out / CARD
