"""Assemble a model folder (``vae/``, ``dit/``, ``model.json``) from trained runs.

    python -m ninb.train.package --vae runs/vae_small/best --dit runs/ldm_small/best \\
        --data cache/bandai --out python/ninb/weights/bandai-small [--guidance guidance.json]

``model.json`` is the model card: data source and licence, the guidance defaults,
and two representative poses of the training split for ``ninb demo`` (the first
frames of two walking windows, in canonical placement).
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path


from ..checkpoint import load_checkpoint, save_checkpoint
from ..errors import NinbError
from ..data.windows import WindowDataset

__all__ = ["package_model"]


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


def package_model(vae_dir, dit_dir, data_dir, out, guidance: dict | None = None, overwrite: bool = False) -> Path:
    out = Path(out)
    ours = [out / "vae", out / "dit", out / "model.json"]
    present = [p for p in ours if p.exists()]
    if present and not overwrite:
        raise NinbError(f"--out: {', '.join(map(str, present))} exist; pass --overwrite to replace them")
    for p in present:  # other parts of the folder (the evaluator) are kept
        shutil.rmtree(p) if p.is_dir() else p.unlink()
    out.mkdir(parents=True, exist_ok=True)
    for src, name, kind in ((vae_dir, "vae", "ninb.vae"), (dit_dir, "dit", "ninb.dit")):
        doc, files = load_checkpoint(src, kind)
        # network weights ship as float16 (half the size; loading casts back to float32),
        # statistics stay float32
        tensors = {stem: {k: (v.half() if v.is_floating_point() and not stem.endswith("_stats") else v)
                          for k, v in sd.items()} for stem, sd in files.items()}
        save_checkpoint(out / name, kind, doc["config"], tensors,
                        meta={**doc.get("meta", {}), "stored_dtype": "float16"})
    ds = WindowDataset(data_dir, "train")
    card = {
        "name": out.name,
        "data": f"Bandai-Namco-Research-Motiondataset {_datasets(ds.manifest)} (Kobayashi et al. 2023, arXiv 2306.08861), "
                "training split of `ninb data prepare`; weights under CC BY-NC 4.0 (non-commercial)",
        "licence": "CC BY-NC 4.0",
        "fps": 30,
        "window": 128,
        "guidance": guidance or {},
        "demo": {"poses": _demo_poses(ds), "frames": [0, 100], "offset": [0.0, 0.0, 3.0]},
    }
    (out / "model.json").write_text(json.dumps(card, indent=1))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vae", required=True)
    p.add_argument("--dit", required=True)
    p.add_argument("--data", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--guidance", default=None, help="JSON file of GuidanceConfig defaults")
    p.add_argument("--overwrite", action="store_true")
    a = p.parse_args(argv)
    g = json.loads(Path(a.guidance).read_text()) if a.guidance else None
    print(package_model(a.vae, a.dit, a.data, a.out, g, a.overwrite))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
