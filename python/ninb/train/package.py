"""Assemble a model folder (``vae/``, ``dit/``, ``model.json``) from trained runs.

    python -m ninb.train.package --vae runs/vae_small/best --dit runs/ldm_small/best \\
        --data cache/bandai --out python/ninb/weights/bandai-small [--guidance guidance.json] [--cfg img=0.8]
    # the motion-space baselines (condmdi, tst), into an existing folder
    python -m ninb.train.package --condmdi runs/condmdi/best --tst runs/tst/best --out python/ninb/weights/bandai-small

``model.json`` is the model card: data source and licence, the guidance defaults,
each ``--cfg`` method's classifier-free guidance scale (``InBetweener.default_cfg``), and
two representative poses of the training split for ``ninb demo`` (the first frames of two
walking windows, in canonical placement).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path


from ..checkpoint import load_checkpoint, save_checkpoint
from ..errors import NinbError
from ..data.windows import WindowDataset
from ..pipeline import check_cfg_defaults

__all__ = ["package_model", "add_frame_models", "parse_cfg"]


def _demo_poses(ds: WindowDataset) -> list:
    labels = ds.manifest["content_labels"]
    walk = labels.index("walk") if "walk" in labels else 0
    idx = [i for i in range(len(ds)) if int(ds.content[i]) == walk and not int(ds.mirrored[i])]
    if len(idx) < 2:
        idx = list(range(min(2, len(ds))))
    picks = [idx[0], idx[len(idx) // 2]]
    poses = []
    for i in picks:
        poses.append({
            "local_rot": ds.local_rot[i, 0].double().numpy().round(6).tolist(),
            "root_pos": ds.root_pos[i, 0].double().numpy().round(6).tolist(),
            "source": ds.manifest["clips"][int(ds.clip[i])]["name"],
        })
    return poses


def _datasets(manifest: dict) -> str:
    """``dataset-1 and dataset-2`` from the clip names of a prepared cache."""
    names = sorted({c["name"].split("_", 1)[0] for c in manifest.get("clips", []) if c["name"].startswith("dataset-")})
    return " and ".join(names) or "clips"


#: tensors that stay float32 when a checkpoint ships: normalisation statistics
_STATS_SUFFIXES = ("_stats",)
_STATS_KEYS = ("feat_mean", "feat_std")


def _ship(src, dst: Path, kind: str) -> None:
    """Copy a checkpoint with its network weights as float16 (half the size; loading casts back
    to float32); statistics stay float32."""
    doc, files = load_checkpoint(src, kind)
    tensors = {stem: {k: (v.half() if v.is_floating_point() and not stem.endswith(_STATS_SUFFIXES)
                          and not k.endswith(_STATS_KEYS) else v)
                      for k, v in sd.items()} for stem, sd in files.items()}
    save_checkpoint(dst, kind, doc["config"], tensors, meta={**doc.get("meta", {}), "stored_dtype": "float16"})


def add_frame_models(out, runs: dict, overwrite: bool = False) -> Path:
    """Ship trained motion-space baselines (``{"condmdi": run_dir, "tst": run_dir}``) into the model
    folder ``out`` (which must hold a model already), as ``out/condmdi``, ``out/tst``."""
    from ..models.frames import FRAME_KINDS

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
    out = Path(out)
    ours = [out / "vae", out / "dit", out / "model.json"]
    present = [p for p in ours if p.exists()]
    if present and not overwrite:
        raise NinbError(f"--out: {', '.join(map(str, present))} exist; pass --overwrite to replace them")
    for p in present:  # other parts of the folder (the evaluator) are kept
        shutil.rmtree(p) if p.is_dir() else p.unlink()
    out.mkdir(parents=True, exist_ok=True)
    for src, name, kind in ((vae_dir, "vae", "ninb.vae"), (dit_dir, "dit", "ninb.dit")):
        _ship(src, out / name, kind)
    ds = WindowDataset(data_dir, "train")
    card = {
        "name": out.name,
        "data": f"Bandai-Namco-Research-Motiondataset {_datasets(ds.manifest)} (Kobayashi et al. 2023, arXiv 2306.08861), "
                "training split of `ninb data prepare`; weights under CC BY-NC 4.0 (non-commercial)",
        "licence": "CC BY-NC 4.0",
        "fps": 30,
        "window": 128,
        "guidance": guidance or {},
        **({"cfg": dict(cfg)} if cfg else {}),
        "demo": {"poses": _demo_poses(ds), "frames": [0, 100], "offset": [0.0, 0.0, 3.0]},
    }
    (out / "model.json").write_text(json.dumps(card, indent=1))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vae", help="VAE run checkpoint (with --dit and --data)")
    p.add_argument("--dit", help="DiT run checkpoint")
    p.add_argument("--data", help="the prepared dataset the model was trained on (model card, demo poses)")
    p.add_argument("--condmdi", help="a trained condmdi checkpoint to ship as OUT/condmdi")
    p.add_argument("--tst", help="a trained tst checkpoint to ship as OUT/tst")
    p.add_argument("--out", required=True)
    p.add_argument("--guidance", default=None, help="JSON file of GuidanceConfig defaults")
    p.add_argument("--cfg", action="append", metavar="METHOD=SCALE",
                   help="a method's classifier-free guidance scale when a call gives none (repeatable; others 1.2)")
    p.add_argument("--overwrite", action="store_true")
    a = p.parse_args(argv)
    core = [a.vae, a.dit, a.data]
    frames = {k: v for k, v in (("condmdi", a.condmdi), ("tst", a.tst)) if v}
    if any(core) and not all(core):
        p.error("--vae, --dit and --data go together")
    if not any(core) and not frames:
        p.error("nothing to package: give --vae/--dit/--data and/or --condmdi/--tst")
    try:
        if all(core):
            g = json.loads(Path(a.guidance).read_text()) if a.guidance else None
            package_model(a.vae, a.dit, a.data, a.out, g, a.overwrite, parse_cfg(a.cfg))
        if frames:
            add_frame_models(a.out, frames, a.overwrite)
    except NinbError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(a.out)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
