"""ninb-runtime (``rust/ninb-runtime``, tract) against the Python pipeline (torch), in one run.

    cargo build --release -p ninb-runtime        # CARGO_TARGET_DIR as you build it
    PYTHONPATH=python .venv/bin/python benches/bench_runtime.py [--model bandai-small] \\
        [--data cache/bandai-v2] [--target-dir target] [--out runs/bench-runtime] [--conditions 8] \\
        [--rounds 3] [--json out.json]

The model is exported once (``InBetweener.export_onnx`` into ``--out``, at the model's default
sampler's steps) and run through the runtime's C ABI (``libninb_runtime.so`` by ctypes: the same
entry point an engine plug-in calls, model loaded once). Keys are held-out validation windows
(Random K=5) with ``--data``, else the model card's demo keys. Cells:

- ``parity``: each condition's initial latent written to ``noise.f32`` and read back; the runtime's
  sample against torch's (:func:`ninb.export.reference.reference_inbetween`, the export's sampler in
  float32) from that noise: the max over conditions, frames and joints of the joint-position
  difference (m). Target: <= 1e-3 m.
- ``speed``: one in-between of one condition, warm: the runtime against ``pipe.inbetween(keys,
  method="none")`` at the same steps and CFG scale (torch at one thread, as the runtime runs, and at
  torch's default threads), median over ``--rounds`` interleaved rounds. Target: ratio
  runtime / Python <= 1.
- ``keys``: keyframe error (cm, mean over conditions) of the runtime's method (CFG, with and without
  ``exact``) beside the Python pipeline's IMG (its default method and sampler).
- ``rig``: keys on real rigs (:data:`RIGS`: the shared data's CMU files in CMU units and in metres,
  its Mixamo file, and three.js's pirouette hierarchy from tests/rig_hierarchies.py; four full-body keys at
  30 fps, the map from ``JointMap.detect``): the runtime's in-between on the rig (with and
  without ``exact``) against the Python path (:func:`ninb.export.reference.reference_inbetween`
  with ``rig``: the pipeline's retargeting and its way back) from the same noise, max joint-position
  difference on the rig (m); the largest distance of any rig joint from its key with ``exact`` (m);
  one warm in-between on the rig, the runtime against ``pipe.inbetween(keys, rig=map,
  method="none")`` at one thread.
- ``size``: the ``ninb-rt`` binary, the cdylib and the export (MB). Target: binary + export < 50 MB.
- ``cli``: one cold ``ninb-rt inbetween`` (load, sample, write the BVH), seconds.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_fast import _keysets  # noqa: E402  (the same validation keys as the sampler benchmark)
from bench_report import emit  # noqa: E402


class Options(ctypes.Structure):
    """``NinbRtOptions`` of ``ninb_runtime.h``."""

    _fields_ = [("length", ctypes.c_uint32), ("has_cfg", ctypes.c_int32), ("cfg", ctypes.c_double),
                ("seed", ctypes.c_uint64), ("noise", ctypes.POINTER(ctypes.c_float)), ("noise_len", ctypes.c_size_t),
                ("exact", ctypes.c_int32), ("overwrite", ctypes.c_int32)]


class Runtime:
    """The C ABI through ctypes."""

    def __init__(self, lib: Path, model: Path) -> None:
        self.lib = ctypes.CDLL(str(lib))
        self.lib.ninb_rt_last_error.restype = ctypes.c_char_p
        self.rt = ctypes.c_void_p()
        self._ok(self.lib.ninb_rt_load(str(model).encode(), ctypes.byref(self.rt)))
        w, j, d, fps = ctypes.c_uint32(), ctypes.c_uint32(), ctypes.c_uint32(), ctypes.c_double()
        self._ok(self.lib.ninb_rt_model_info(self.rt, ctypes.byref(w), ctypes.byref(j), ctypes.byref(d), ctypes.byref(fps)))
        self.window, self.n_joints, self.latent_dim = w.value, j.value, d.value

    def _ok(self, rc: int) -> None:
        if rc != 0:
            raise RuntimeError(f"ninb-runtime error {rc}: {self.lib.ninb_rt_last_error().decode()}")

    def inbetween(self, keys_json: str, noise=None, seed: int = 0, exact: bool = False, rig=None):
        """``rig``: ``(map JSON text, the rig's joint count)`` for keys on another rig."""
        o = Options(seed=seed, exact=int(exact))
        if noise is not None:
            buf = np.ascontiguousarray(noise, dtype=np.float32)
            o.noise, o.noise_len = buf.ctypes.data_as(ctypes.POINTER(ctypes.c_float)), buf.size
        joints = self.n_joints if rig is None else rig[1]
        rot = np.zeros((self.window, joints, 4), np.float32)
        root = np.zeros((self.window, 3), np.float32)
        n = ctypes.c_size_t()
        self._ok(self.lib.ninb_rt_inbetween(self.rt, keys_json.encode(), None if rig is None else rig[0].encode(),
                                            ctypes.byref(o), rot.ctypes.data_as(ctypes.POINTER(ctypes.c_float)),
                                            root.ctypes.data_as(ctypes.POINTER(ctypes.c_float)),
                                            ctypes.c_size_t(self.window), ctypes.c_size_t(joints), ctypes.byref(n)))
        return rot[: n.value].astype(np.float64), root[: n.value].astype(np.float64)




def _positions(keys, rot, root) -> np.ndarray:
    from ninb.motion import Motion

    return Motion(keys.skeleton, rot, root, keys.fps, keys.scale, "rt").global_positions()


def _key_error_cm(pos, keys) -> float:
    want = keys.as_motion().global_positions()
    return float(np.mean([np.linalg.norm(pos[f] - want[i], axis=-1).mean() for i, f in enumerate(keys.frames)]) * 100)


#: the real rigs of the ``rig`` cell: file (in ``--rigs`` or tests/rig_hierarchies.py) -> the source frames
#: of the keys, placed at :data:`RIG_FRAMES` (CMU's 120 fps taken every 4th frame)
RIGS = {"cmu_01_01_fairmotion.bvh": [0, 80, 160, 240], "cmu_131_01_metres.bvh": [0, 80, 160, 240],
        "mixamo_bvh-python.bvh": [0, 20, 40, 60], "pirouette.bvh": [0, 1, 2, 4]}
RIG_FRAMES = [0, 20, 40, 60]
_TESTS = Path(__file__).resolve().parents[1] / "tests"


def _shipped_rigs() -> Path:
    """The public rigs of the tests (tests/rig_hierarchies.py) written once into a temporary folder."""
    global _SHIPPED
    if _SHIPPED is None:
        sys.path.insert(0, str(_TESTS))
        from rig_hierarchies import write_rigs

        _SHIPPED = Path(tempfile.mkdtemp(prefix="ninb-rigs-"))
        write_rigs(_SHIPPED)
    return _SHIPPED


_SHIPPED = None


def _rig_cell(pipe, rt, folder: Path, steps: int, cfg: float, rounds: int) -> dict:
    """The ``rig`` cell on each file of :data:`RIGS` found in ``folder``."""
    from ninb.export.reference import reference_inbetween
    from ninb.io.bvh import load_bvh
    from ninb.keyframes import Keyframes
    from ninb.keyframes_json import keyframes_to_json
    from ninb.motion import Motion
    from ninb.rig import JointMap

    out = {}
    rng = np.random.default_rng(1)
    for name, pick in RIGS.items():
        path = next((d / name for d in (folder, _shipped_rigs()) if (d / name).is_file()), None)
        if path is None:
            continue
        src = load_bvh(path)
        keys = Keyframes(src.skeleton, np.array(RIG_FRAMES), src.local_rot[pick], src.root_pos[pick], pipe.fps, 1.0)
        doc = keyframes_to_json(keys)
        keys = Keyframes.from_json(doc)
        jmap = JointMap.detect(keys.skeleton)
        arg = (jmap.to_json(), keys.skeleton.n_joints)
        z = rng.standard_normal((1, rt.latent_dim)).astype(np.float32)
        cell = {"joints": keys.skeleton.n_joints, "preset": jmap.preset}
        for exact in (False, True):
            want = reference_inbetween(pipe, keys, z, steps=steps, cfg=cfg, rig=jmap, exact=exact)[0]
            rot, root = rt.inbetween(doc, noise=z[0], exact=exact, rig=arg)
            got = Motion(want.skeleton, rot, root, want.fps, want.scale, "m").global_positions()
            cell["exact" if exact else "cfg"] = float(np.abs(got - want.global_positions()).max())
            if exact:
                per = want.scale / keys.scale
                on_keys = Motion(want.skeleton, keys.local_rot, keys.root_pos * per, keys.fps, want.scale, "m")
                cell["exact_key_miss_m"] = float(np.abs(got[keys.frames] - on_keys.global_positions()).max())
        times = {"runtime": [], "python_1thread": []}
        rt.inbetween(doc, seed=0, rig=arg)
        for r in range(rounds):
            times["runtime"].append(_timed(lambda: rt.inbetween(doc, seed=r, rig=arg)))
            times["python_1thread"].append(_timed(lambda: pipe.inbetween(keys, method="none", steps=steps, cfg=cfg, seed=r,
                                                                         threads=1, rig=jmap)))
        med = {k: statistics.median(v) for k, v in times.items()}
        cell["speed_median_s"] = med
        cell["ratio_runtime_to_python_1thread"] = med["runtime"] / med["python_1thread"]
        out[name] = cell
    return out


def _timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def _mb(path: Path) -> float:
    if path.is_dir():
        return sum(p.stat().st_size for p in path.iterdir()) / 1e6
    return path.stat().st_size / 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default="bandai-small")
    ap.add_argument("--data", default=None, help="prepared dataset folder (validation windows as keys)")
    ap.add_argument("--target-dir", default=os.environ.get("CARGO_TARGET_DIR", "target"),
                    help="cargo's target folder holding PROFILE/ninb-rt and PROFILE/libninb_runtime.so")
    ap.add_argument("--profile", default="release", choices=("release", "debug"),
                    help="cargo profile folder of the build (debug: `cargo build`, dependencies at opt-level 2)")
    ap.add_argument("--out", default="runs/bench-runtime", help="folder for the export, the noise and the BVH")
    ap.add_argument("--conditions", type=int, default=8)
    ap.add_argument("--rigs", default=str(Path(__file__).resolve().parents[2] / "shared" / "data" / "other"),
                    help="folder of the real rigs' BVH files (the shared data's other/)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()

    import torch

    import ninb
    from ninb.export.onnx_export import default_steps
    from ninb.export.reference import reference_inbetween
    from ninb.keyframes_json import keyframes_to_json

    build = Path(a.target_dir) / a.profile
    binary, lib = build / "ninb-rt", build / "libninb_runtime.so"
    for p in (binary, lib):
        if not p.is_file():
            ap.error(f"{p}: not built (cargo build {'--release ' if a.profile == 'release' else ''}-p ninb-runtime)")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    pipe = ninb.InBetweener.from_pretrained(a.model)
    steps = default_steps(pipe)
    export = out / f"export-{steps}"
    t_export = _timed(lambda: pipe.export_onnx(export, overwrite=True))
    manifest = json.loads((export / "manifest.json").read_text())
    # the Python call's scale: a student graph runs at 1 with the scale it learnt built in
    cfg = (manifest.get("student") or {}).get("cfg", manifest["cfg"])
    rt = Runtime(lib, export)
    keysets = _keysets(pipe, a.data, a.conditions)
    docs = [keyframes_to_json(k) for k in keysets]

    # parity: the same initial latent, read from a file
    rng = np.random.default_rng(0)
    noise_file = out / "noise.f32"
    rng.standard_normal((len(keysets), rt.latent_dim)).astype("<f4").tofile(noise_file)
    noise = np.fromfile(noise_file, dtype="<f4").reshape(len(keysets), rt.latent_dim)
    errs = []
    for k, doc, z in zip(keysets, docs, noise):
        want = reference_inbetween(pipe, k, z[None], steps=steps, cfg=cfg)[0].global_positions()
        errs.append(float(np.abs(_positions(k, *rt.inbetween(doc, noise=z)) - want).max()))

    # speed: one warm in-between, interleaved rounds
    keys, doc = keysets[0], docs[0]
    default_threads = torch.get_num_threads()
    cells = {"runtime": [], "python_1thread": [], f"python_{default_threads}threads": []}
    rt.inbetween(doc, seed=1)
    pipe.inbetween(keys, method="none", steps=steps, cfg=cfg, seed=1, threads=1)
    for r in range(a.rounds):
        cells["runtime"].append(_timed(lambda: rt.inbetween(doc, seed=r)))
        cells["python_1thread"].append(_timed(lambda: pipe.inbetween(keys, method="none", steps=steps, cfg=cfg, seed=r, threads=1)))
        cells[f"python_{default_threads}threads"].append(
            _timed(lambda: pipe.inbetween(keys, method="none", steps=steps, cfg=cfg, seed=r, threads=default_threads)))
    med = {k: statistics.median(v) for k, v in cells.items()}

    # keyframe error: the runtime's method beside IMG
    kerr = {"runtime_cfg": [], "runtime_cfg_exact": [], "python_img": []}
    for i, (k, doc) in enumerate(zip(keysets, docs)):
        kerr["runtime_cfg"].append(_key_error_cm(_positions(k, *rt.inbetween(doc, seed=i)), k))
        kerr["runtime_cfg_exact"].append(_key_error_cm(_positions(k, *rt.inbetween(doc, seed=i, exact=True)), k))
        kerr["python_img"].append(_key_error_cm(pipe.inbetween(k, seed=i)[0].global_positions(), k))

    rig = _rig_cell(pipe, rt, Path(a.rigs), steps, cfg, a.rounds)

    # a cold CLI run
    (out / "keys.json").write_text(docs[0])
    t_cli = _timed(lambda: subprocess.run([str(binary), "inbetween", str(out / "keys.json"), "--model", str(export),
                                           "--out", str(out / "cli.bvh"), "--overwrite"], check=True, capture_output=True))
    sizes = {"ninb_rt_binary": _mb(binary), "cdylib": _mb(lib), "export": _mb(export)}
    summary = {
        "host": {"cpus": os.cpu_count(), "torch_threads": default_threads, "load": os.getloadavg()},
        "model": a.model, "profile": a.profile, "steps": steps, "cfg": cfg, "conditions": len(keysets), "rounds": a.rounds,
        "export_seconds": round(t_export, 2),
        "parity": {"max_joint_position_diff_m": max(errs), "per_condition": errs, "target_m": 1e-3,
                   "met": max(errs) <= 1e-3},
        "speed": {"median_s": med,
                  "ratio_runtime_to_python_1thread": med["runtime"] / med["python_1thread"],
                  f"ratio_runtime_to_python_{default_threads}threads": med["runtime"] / med[f"python_{default_threads}threads"],
                  "met": med["runtime"] <= med["python_1thread"]},
        "keyframe_error_cm": {k: float(np.mean(v)) for k, v in kerr.items()},
        "rig_max_joint_position_diff_m": rig,
        "size_mb": {**sizes, "binary_plus_export": sizes["ninb_rt_binary"] + sizes["export"],
                    "met": sizes["ninb_rt_binary"] + sizes["export"] < 50},
        "cli_cold_seconds": round(t_cli, 2),
    }
    emit(summary, a.json)


if __name__ == "__main__":
    main()
