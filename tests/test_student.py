"""The distilled few-step student: its training targets, when a call samples with it, and the
checks a model folder's student passes (``ninb train distill``, :mod:`ninb.sampling`)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from data_paths import fixture, needs_data
from model_fixtures import walk_motion
from ninb.data.prepare import PrepareConfig, prepare_dataset
from ninb.diffusion import DDIMSampler, NoiseSchedule
from ninb.cli import main
from ninb.errors import CheckpointError, NinbError
from ninb.keyframes import Keyframes
from ninb.model_card import dit_fingerprint
from ninb.models.dit import load_dit, save_dit
from ninb.pipeline import InBetweener
from ninb.train.distill import DistillConfig, student_targets, train_distill
from ninb.train.package import add_student

STEPS = 3


class _Teacher:
    """A nonlinear stand-in for a DiT's guided prediction, so that two DDIM steps differ from one."""

    def forward_cfg(self, z, t, feats, mask, scale):
        tt = t.to(z.dtype)[:, None]
        return scale * torch.tanh(z) * torch.cos(tt / 300.0) + 0.1 * tt / 1000.0


def _teacher_steps(schedule, z, grid, scale: float):
    """DDIM steps along ``grid`` (t, ..., t_next) of the library's sampler, with the stand-in teacher."""
    s = DDIMSampler(schedule, grid)
    row = lambda v: torch.full((z.shape[0],), v)  # noqa: E731
    for i, t in enumerate(grid[:-1]):
        z = s.update(i, z, _Teacher().forward_cfg(z, row(t), None, None, scale))
    return z


@pytest.mark.parametrize("t,t_next,k", [(999, 856, 2), (428, 285, 2), (143, 0, 2), (40, 20, 2), (999, 856, 3),
                                        (143, 0, 5)])
def test_one_student_step_on_the_target_lands_where_k_teacher_steps_land(t, t_next, k):
    schedule = NoiseSchedule()
    z = torch.randn(5, 7, generator=torch.Generator().manual_seed(t), dtype=torch.float64)
    rows = lambda v: torch.full((5,), v, dtype=torch.long)  # noqa: E731
    target = student_targets(_Teacher(), schedule, z, rows(t), rows(t_next), None, None, 1.2, k)
    one = DDIMSampler(schedule, [t, t_next]).update(0, z, target)
    grid = [(t * (k - i) + t_next * i) // k for i in range(k)] + [t_next]
    assert torch.allclose(one, _teacher_steps(schedule, z, grid, 1.2), rtol=1e-9, atol=1e-9)


def test_the_last_steps_target_is_the_teachers_guided_prediction():
    schedule = NoiseSchedule()
    z = torch.randn(4, 6, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    t = torch.tensor([0, 0, 143, 143])
    t_next = torch.tensor([-1, -1, 0, 0])
    target = student_targets(_Teacher(), schedule, z, t, t_next, None, None, 1.5)
    assert torch.equal(target[:2], _Teacher().forward_cfg(z[:2], t[:2], None, None, 1.5))
    assert not torch.allclose(target[2:], _Teacher().forward_cfg(z[2:], t[2:], None, None, 1.5))


def _student_folder(model_dir: Path, dst: Path, steps: int = STEPS, teacher: str = "", seed: int = 1) -> Path:
    """A copy of ``model_dir`` with a student of its DiT (weights perturbed, so that it samples differently)."""
    shutil.copytree(model_dir, dst)
    dit, schedule, _ = load_dit(dst / "dit")
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in dit.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=g))
    meta = {"student": {"teacher": teacher or dit_fingerprint(dst), "steps": steps, "cfg": 1.2}}
    save_dit(dit, dst / "student", schedule, meta)
    card = json.loads((dst / "model.json").read_text())
    card["sampler"] = {"steps": STEPS, "student": "student", "guidance": {"guide_frac": 0.5}}
    (dst / "model.json").write_text(json.dumps(card))
    return dst


@pytest.fixture(scope="module")
def student_dir(tiny_model_dir, tmp_path_factory) -> Path:
    return _student_folder(tiny_model_dir, tmp_path_factory.mktemp("student") / "m")


@pytest.fixture(scope="module")
def keys():
    return Keyframes.from_motion(walk_motion(), [0, 20, 40])


def _arrays(ms):
    return np.stack([m.local_rot for m in ms]), np.stack([m.root_pos for m in ms])


def _same(a, b) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(_arrays(a), _arrays(b)))


def _without_student(pipe: InBetweener, dit) -> InBetweener:
    card = {**pipe.card, "sampler": {k: v for k, v in pipe.card["sampler"].items() if k != "student"}}
    return InBetweener(pipe.vae, dit, pipe.schedule, pipe.guidance, card)


def test_the_default_call_samples_with_the_student_in_one_pass_per_step(student_dir, keys):
    pipe = InBetweener.from_pretrained(student_dir)
    assert pipe.student is not None and pipe.default_steps == STEPS
    default = pipe.inbetween(keys, length=41, n_samples=2, seed=0)
    # the same call on the student's weights at scale 1 (CFG off): what the student path must be
    as_student = _without_student(pipe, pipe.student.dit).inbetween(keys, length=41, n_samples=2, seed=0, cfg=1.0)
    assert _same(default, as_student)
    teacher = _without_student(pipe, pipe.dit)
    assert not _same(default, teacher.inbetween(keys, length=41, n_samples=2, seed=0))
    # another step count or another scale samples with the teacher, as without a student
    for kw in ({"steps": 5}, {"cfg": 2.0}):
        assert _same(pipe.inbetween(keys, length=41, seed=3, **kw), teacher.inbetween(keys, length=41, seed=3, **kw))
    # methods that do not run DDIM on the DiT never see the student
    assert _same(pipe.inbetween(keys, length=41, seed=3, method="slerp"),
                 teacher.inbetween(keys, length=41, seed=3, method="slerp"))


def test_a_bad_student_is_refused_naming_it(student_dir, tmp_path):
    missing = shutil.copytree(student_dir, tmp_path / "missing")
    shutil.rmtree(missing / "student")
    with pytest.raises(CheckpointError, match=r"sampler\.student: .*student holds no checkpoint.*ninb train distill"):
        InBetweener.from_pretrained(missing)
    other = _student_folder(_teacher_of(student_dir), tmp_path / "other", teacher="0" * 64)
    with pytest.raises(CheckpointError, match=r"student of another DiT"):
        InBetweener.from_pretrained(other)
    steps = _student_folder(_teacher_of(student_dir), tmp_path / "steps", steps=STEPS + 1)
    with pytest.raises(CheckpointError, match=rf"sampler\.steps: {STEPS}, but the student .* {STEPS + 1} steps"):
        InBetweener.from_pretrained(steps)
    plain = shutil.copytree(student_dir, tmp_path / "plain")
    shutil.rmtree(plain / "student")
    shutil.copytree(plain / "dit", plain / "student")
    with pytest.raises(CheckpointError, match=r"without meta\.student"):
        InBetweener.from_pretrained(plain)
    bad = shutil.copytree(student_dir, tmp_path / "bad")
    card = json.loads((bad / "model.json").read_text())
    card["sampler"]["student"] = "../student"
    (bad / "model.json").write_text(json.dumps(card))
    with pytest.raises(CheckpointError, match=r"model\.json: sampler\.student: expected the name of a folder"):
        InBetweener.from_pretrained(bad)


def _teacher_of(student_dir: Path) -> Path:
    """A model folder without a student (the teacher's), beside ``student_dir``."""
    d = student_dir.parent / "teacher"
    if not d.is_dir():
        shutil.copytree(student_dir, d)
        shutil.rmtree(d / "student")
        card = json.loads((d / "model.json").read_text())
        del card["sampler"]
        (d / "model.json").write_text(json.dumps(card))
    return d


@needs_data
def test_train_distill_writes_a_student_that_the_model_folder_accepts(tiny_model_dir, tmp_path):
    torch.set_num_threads(1)
    src = tmp_path / "src"
    src.mkdir()
    for k, f in enumerate(("dataset-2_walk_normal_003.bvh", "dataset-2_run_normal_001.bvh",
                           "dataset-2_wave-left-hand_normal_002.bvh")):
        shutil.copy(fixture(f), src / f"dataset-2_c{k}_normal_{k:03d}.bvh")
    prepare_dataset(src, tmp_path / "data", PrepareConfig(split=(0.34, 0.33, 0.33)), progress=False)
    cfg = DistillConfig(steps=STEPS, max_steps=3, batch=4, eval_every=2, threads=1)
    m = train_distill(tmp_path / "data", tiny_model_dir, tmp_path / "run", cfg, progress=False)
    assert m["steps"] == 3 and np.isfinite(m["val"])
    student, _, doc = load_dit(tmp_path / "run" / "best")
    assert doc["meta"]["student"] == {"teacher": dit_fingerprint(tiny_model_dir), "steps": STEPS, "cfg": 1.2,
                                      "teacher_steps": 2}
    teacher, _, _ = load_dit(tiny_model_dir / "dit")
    moved = any(not torch.equal(a, b) for a, b in zip(student.state_dict().values(), teacher.state_dict().values()))
    assert moved
    # it resumes, and a model folder ships it
    m2 = train_distill(tmp_path / "data", tiny_model_dir, tmp_path / "run",
                       DistillConfig(steps=STEPS, max_steps=5, batch=4, eval_every=2, threads=1), resume=True,
                       progress=False)
    assert m2["steps"] == 5
    folder = shutil.copytree(tiny_model_dir, tmp_path / "model")
    assert main(["package", "--student", str(tmp_path / "run" / "best"), "--out", str(folder)]) == 0
    pipe = InBetweener.from_pretrained(folder)
    assert pipe.student is not None and pipe.student.steps == STEPS and pipe.default_steps == STEPS
    assert json.loads((folder / "model.json").read_text())["sampler"] == {"steps": STEPS, "student": "student"}
    with pytest.raises(NinbError, match="student exists; pass --overwrite"):
        add_student(folder, tmp_path / "run" / "best")
    # a student of another model is refused and leaves the folder as it was
    other = _teacher_of(_student_folder(tiny_model_dir, tmp_path / "s2", seed=4))
    dit = load_dit(other / "dit")[0]
    with torch.no_grad():
        next(dit.parameters()).add_(0.01)
    save_dit(dit, other / "dit", NoiseSchedule())  # other weights: another teacher
    before = (other / "model.json").read_text()
    with pytest.raises(CheckpointError, match="student of another DiT"):
        add_student(other, tmp_path / "run" / "best")
    assert (other / "model.json").read_text() == before and not (other / "student").exists()
    with pytest.raises(NinbError, match="not a distilled student"):
        add_student(other, other / "dit")
    with pytest.raises(CheckpointError, match="not empty"):
        train_distill(tmp_path / "data", tiny_model_dir, tmp_path / "run", cfg, progress=False)


def test_the_export_runs_the_student_where_the_default_call_does(student_dir, keys, tmp_path):
    pytest.importorskip("onnx")
    from ninb.export import export_onnx
    from ninb.export.reference import reference_inbetween

    pipe = InBetweener.from_pretrained(student_dir)
    m = json.loads(export_onnx(pipe, tmp_path / "x").read_text())
    assert m["sampler"]["steps"] == STEPS and m["cfg"] == 1.0  # its guidance is built in
    assert m["student"] == {"cfg": pipe.student.cfg}
    other = json.loads(export_onnx(pipe, tmp_path / "y", steps=5).read_text())
    assert other["cfg"] == pipe.default_cfg("none") and other["student"] is None
    noise = np.random.default_rng(0).standard_normal((2, pipe.vae.latent_dim)).astype(np.float32)
    got = reference_inbetween(pipe, keys, noise, length=41)
    teacher = _without_student(pipe, pipe.dit)
    want = reference_inbetween(_without_student(pipe, pipe.student.dit), keys, noise, length=41, cfg=1.0)
    assert _same(got, want) and not _same(got, reference_inbetween(teacher, keys, noise, length=41))
