"""``ninb package``: a model folder (``vae/``, ``dit/``, ``model.json``) from trained runs.

    ninb package --vae runs/vae/best --dit runs/ldm/best --data cache/bandai --out models/mine \\
        [--guidance guidance.json] [--cfg img=0.8]
    # the baselines with models of their own (condmdi, tst, mmm), into an existing folder
    ninb package --condmdi runs/condmdi/best --tst runs/tst/best --mmm runs/mmm/best --out models/mine
    # a distilled student of the folder's DiT (ninb train distill), the default sampler from then on
    ninb package --student runs/student/best --out models/mine

``ninb train ldm`` runs the first form itself at the end of training (``OUT/model``). The card
(:mod:`ninb.model_card`) holds the data source, the guidance defaults, each ``--cfg`` method's
classifier-free guidance scale (``InBetweener.default_cfg``) and two representative poses of the
training split for ``ninb demo``.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from ..checkpoint import load_checkpoint, save_checkpoint
from ..data.windows import WindowDataset
from ..errors import NinbError
from ..model_card import check_cfg_defaults, demo_poses, write_card
from ..models.hub import resolve_model_dir
from ..models.vae import MotionVAE

__all__ = ["package_model", "add_frame_models", "add_student", "parse_cfg", "add_arguments", "run"]

#: tensors that stay float32 when a checkpoint ships: normalisation statistics
_STATS_SUFFIXES = ("_stats",)
_STATS_KEYS = ("feat_mean", "feat_std")


def _data_text(manifest: dict) -> dict:
    """The card's ``data`` (and ``licence``, for the Bandai-Namco clips) from a prepared cache."""
    names = sorted({c["name"].split("_", 1)[0] for c in manifest.get("clips", []) if c["name"].startswith("dataset-")})
    if not names:
        return {"data": "the training split of `ninb data prepare`"}
    return {"data": f"Bandai-Namco-Research-Motiondataset {' and '.join(names)} (Kobayashi et al. 2023, arXiv "
                    "2306.08861), training split of `ninb data prepare`; weights under CC BY-NC 4.0 (non-commercial)",
            "licence": "CC BY-NC 4.0"}


def _ship(src, dst: Path, kind: str) -> None:
    """Copy a checkpoint with its network weights as float16 (half the size; loading casts back
    to float32); statistics stay float32."""
    doc, files = load_checkpoint(src, kind)
    tensors = {stem: {k: (v.half() if v.is_floating_point() and not stem.endswith(_STATS_SUFFIXES)
                          and not k.endswith(_STATS_KEYS) else v)
                      for k, v in sd.items()} for stem, sd in files.items()}
    save_checkpoint(dst, kind, doc["config"], tensors, meta={**doc.get("meta", {}), "stored_dtype": "float16"})


def add_frame_models(out, runs: dict, overwrite: bool = False) -> Path:
    """Ship trained baselines (``{"condmdi": run_dir, "tst": run_dir, "mmm": run_dir}``) into the model
    folder ``out`` (which must hold a model already), as ``out/condmdi``, ``out/tst``, ``out/mmm``."""
    from ..models.frames import FRAME_KINDS as MOTION_KINDS
    from ..models.mmm import MMM_KIND
    from ..models.vae import VAE_KIND

    FRAME_KINDS = {**MOTION_KINDS, "mmm": MMM_KIND}
    out = Path(out)
    if not (out / "model.json").is_file():
        raise NinbError(f"--out: {out} holds no model (model.json); package the VAE and DiT first")
    unknown = [k for k in runs if k not in FRAME_KINDS]
    if unknown:
        raise NinbError(f"unknown frame model(s) {unknown} (known: {', '.join(FRAME_KINDS)})")
    present = [str(out / k) for k in runs if (out / k).exists()]
    if present and not overwrite:
        raise NinbError(f"--out: {', '.join(present)} exist; pass --overwrite to replace them")
    for k, src in runs.items():
        if (out / k).exists():
            shutil.rmtree(out / k)
        _ship(src, out / k, FRAME_KINDS[k])
        if k == "mmm":  # its tokenizer
            _ship(Path(src) / "vq", out / k / "vq", VAE_KIND)
    return out


def add_student(out, run, overwrite: bool = False) -> Path:
    """Ship a student of ``out``'s DiT (a ``ninb train distill`` run's ``best``) as ``out/student`` and
    make it the card's default sampler (``sampler.steps`` its step count, ``sampler.student``); the card's
    ``sampler.guidance`` is kept. The folder is checked as a load checks it
    (:func:`ninb.model_card.load_student`)."""
    from ..pipeline import InBetweener

    out, src = Path(out), resolve_model_dir(run)
    if not (out / "model.json").is_file():
        raise NinbError(f"--out: {out} holds no model (model.json); package the VAE and DiT first")
    if (out / "student").exists() and not overwrite:
        raise NinbError(f"--out: {out / 'student'} exists; pass --overwrite to replace it")
    doc, _ = load_checkpoint(src, "ninb.dit")
    steps = (doc.get("meta", {}).get("student") or {}).get("steps")
    if not isinstance(steps, int):
        raise NinbError(f"--student: {src} is not a distilled student (no meta.student; `ninb train distill` makes one)")
    card_path = out / "model.json"
    old = card_path.read_text()
    card = json.loads(old)
    if (out / "student").exists():
        shutil.rmtree(out / "student")
    _ship(src, out / "student", "ninb.dit")
    card["sampler"] = {**card.get("sampler", {}), "steps": steps, "student": "student"}
    card_path.write_text(json.dumps(card, indent=1))
    try:
        InBetweener.from_pretrained(out)
    except NinbError:
        card_path.write_text(old)
        shutil.rmtree(out / "student")
        raise
    return out


def parse_cfg(items) -> dict:
    """``["img=0.8", ...]`` -> ``{"img": 0.8}``; a :class:`NinbError` naming a bad item."""
    out = {}
    for item in items or ():
        method, sep, value = item.partition("=")
        try:
            scale = float(value)
        except ValueError:
            raise NinbError(f"--cfg {item}: expected METHOD=SCALE with a number for SCALE") from None
        try:
            out.update(check_cfg_defaults({method: scale}, "--cfg"))  # the model card's own rule
        except NinbError as e:
            raise NinbError(f"--cfg {item}: {str(e).split(': ', 1)[-1]}") from None
    return out


def package_model(vae_dir, dit_dir, data_dir, out, guidance: dict | None = None, overwrite: bool = False,
                  cfg: dict | None = None) -> Path:
    """Write the model folder ``out`` from a VAE checkpoint (a run's ``best`` or a model folder),
    a DiT checkpoint and the prepared data they were trained on; other parts of an existing
    folder (the evaluator, the frame models) are kept."""
    out = Path(out)
    ours = [out / "vae", out / "dit", out / "model.json"]
    present = [p for p in ours if p.exists()]
    if present and not overwrite:
        raise NinbError(f"--out: {', '.join(map(str, present))} exist; pass --overwrite to replace them")
    ds = WindowDataset(data_dir, "train")
    for p in present:
        shutil.rmtree(p) if p.is_dir() else p.unlink()
    out.mkdir(parents=True, exist_ok=True)
    for src, name, kind in ((resolve_model_dir(vae_dir, "vae"), "vae", "ninb.vae"),
                            (resolve_model_dir(dit_dir, "dit"), "dit", "ninb.dit")):
        _ship(src, out / name, kind)
    vae = MotionVAE.from_pretrained(out / "vae")
    card = {"name": out.name, **_data_text(ds.manifest), "fps": float(vae.fps), "window": int(vae.window),
            "guidance": guidance or {},
            **({"cfg": dict(cfg)} if cfg else {}),
            "demo": {"poses": demo_poses(ds), "frames": [0, 100], "offset": [0.0, 0.0, 3.0]}}
    write_card(out, card, vae)
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``ninb package``."""
    p.add_argument("--vae", help="VAE checkpoint: a run's best/ or a model folder (with --dit and --data)")
    p.add_argument("--dit", help="DiT checkpoint: a `ninb train ldm` run's best/")
    p.add_argument("--data", help="the prepared dataset the model was trained on (model card, demo poses)")
    p.add_argument("--condmdi", help="a trained condmdi checkpoint to ship as OUT/condmdi")
    p.add_argument("--tst", help="a trained tst checkpoint to ship as OUT/tst")
    p.add_argument("--mmm", help="a `ninb train mmm` run's best/ (with its vq/) to ship as OUT/mmm")
    p.add_argument("--student", help="a `ninb train distill` run's best/ to ship as OUT/student, the default sampler")
    p.add_argument("--out", required=True, help="the model folder")
    p.add_argument("--guidance", default=None, help="JSON file of GuidanceConfig defaults")
    p.add_argument("--cfg", action="append", metavar="METHOD=SCALE",
                   help="a method's classifier-free guidance scale when a call gives none (repeatable; others 1.2)")
    p.add_argument("--overwrite", action="store_true", help="replace the parts of OUT this command writes")


def run(a: argparse.Namespace) -> int:
    """``ninb package``; a :class:`NinbError` for bad arguments."""
    core = [a.vae, a.dit, a.data]
    frames = {k: v for k, v in (("condmdi", a.condmdi), ("tst", a.tst), ("mmm", a.mmm)) if v}
    if any(core) and not all(core):
        raise NinbError("--vae, --dit and --data go together")
    if not any(core) and not frames and not a.student:
        raise NinbError("nothing to package: give --vae/--dit/--data, --condmdi/--tst/--mmm and/or --student")
    cfg = parse_cfg(a.cfg)
    if all(core):
        try:
            g = json.loads(Path(a.guidance).read_text()) if a.guidance else None
        except (OSError, ValueError) as e:
            raise NinbError(f"--guidance {a.guidance}: {e}") from None
        package_model(a.vae, a.dit, a.data, a.out, g, a.overwrite, cfg)
    if frames:
        add_frame_models(a.out, frames, a.overwrite)
    if a.student:
        add_student(a.out, a.student, a.overwrite)
    print(a.out)
    return 0
