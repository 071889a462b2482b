"""`ninb eval --engine ray`: on a local 2-CPU Ray cluster the quick and standard
presets give the local engine's results for the same seeds; a task that fails once (it raises,
or its worker process dies as on a pre-empted node) is retried and the run completes; with no
retries the failure is reported by task id and a re-run resumes from the finished task files;
without Ray the command says how to install it.

The Ray tests share one module-scoped cluster (``ray.init(num_cpus=2)``, a few seconds to start)
and skip when Ray is not installed; the install-hint test runs either way."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from eval_fixtures import build_model

from ninb.errors import NinbError
from ninb.eval.engines import FAIL_ONCE_ENV, ModelSource, RayEngine
from ninb.eval.merge import merge_shards
from ninb.eval.protocol import run_protocol

HAVE_RAY = importlib.util.find_spec("ray") is not None
needs_ray = pytest.mark.skipif(not HAVE_RAY, reason="Ray is not installed (pip install 'ninb[ray]')")

QUICK = ["--protocol", "quick", "--settings", "random5", "--methods", "real", "slerp", "img", "none",
         "--variants", "paper", "--windows", "6", "--batch", "4", "--repeats", "2", "--steps", "2",
         "--mm-conditions", "2", "--mm-repeats", "2", "--threads", "1", "--quiet"]
QUICK_PARAMS = {"n_windows": 6, "chunk": 4, "repeats": 2, "steps": 2, "mm_conditions": 2, "mm_samples": 2}
STANDARD = ["--protocol", "standard", "--settings", "random5", "--methods", "real", "slerp", "img",
            "--variants", "paper", "--windows", "6", "--repeats", "1", "--steps", "2", "--mm-conditions", "2",
            "--mm-repeats", "2", "--threads", "1", "--quiet"]


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("ray_eval")
    return root, build_model(root), root / "data"


@pytest.fixture(scope="module")
def cluster():
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def _eval(args, capsys) -> None:
    from ninb.cli import main

    rc = main(["eval", *args])
    err = capsys.readouterr().err
    assert rc == 0, err


@pytest.fixture(scope="module")
def local_quick(setup):
    """The quick preset's table from the local engine (the reference of the Ray runs)."""
    from ninb.cli import main

    root, model, data = setup
    out = root / "local-quick.json"
    assert main(["eval", "--model", str(model), "--data", str(data), "--out", str(out), *QUICK]) == 0
    return json.loads(out.with_suffix(".results.json").read_text())


def _loaded(model: Path):
    """The driver's models, loaded as a worker loads them."""
    return ModelSource.of(model, model, threads=1).load()


@needs_ray
def test_ray_quick_gives_the_local_results(setup, cluster, local_quick, tmp_path, capsys):
    root, model, data = setup
    out = tmp_path / "ray-quick.json"
    _eval(["--model", str(model), "--data", str(data), "--out", str(out), *QUICK, "--engine", "ray", "--workers", "1"],
          capsys)  # one worker here (the other tests run two)
    doc = json.loads(out.with_suffix(".results.json").read_text())
    assert doc["config"]["engine"] == "ray" and local_quick["config"]["engine"] == "local"
    assert doc["settings"] == local_quick["settings"]  # every metric, bit for bit (and the order, below)
    assert list(doc["settings"]) == ["random5"]
    assert list(doc["settings"]["random5"]) == ["real", "slerp", "img", "none"]
    img, none = doc["settings"]["random5"]["img"], doc["settings"]["random5"]["none"]
    assert img["mpjpe"]["mean"] != none["mpjpe"]["mean"]  # the tiny model's samples depend on the method


@pytest.fixture(scope="module")
def engine(setup, cluster):
    """One Ray engine for the API tests: its two workers load the models once for all of them."""
    with RayEngine(ModelSource.of(setup[1], setup[1], threads=1), retries=2) as e:
        yield e


@needs_ray
def test_ray_standard_gives_the_local_records_and_table(setup, engine, tmp_path):
    root, model, data = setup
    pipe, ev = _loaded(model)
    kw = dict(settings=["random5"], methods=["real", "slerp", "img"], variants=("paper",),
              params={"n_windows": 6, "repeats": 1, "steps": 2, "mm_conditions": 2, "mm_samples": 2, "chunk": 4})
    docs = {name: run_protocol(pipe, ev, model / "evaluator", data, tmp_path / f"{name}.json", engine=eng, **kw)
            for name, eng in (("local", None), ("ray", engine))}
    a, b = docs["local"], docs["ray"]
    assert sorted(a["tasks"]) == sorted(b["tasks"]) and len(a["tasks"]) == 7  # 2 chunks each, and img's mm
    assert b["config"]["engine"] == "ray" and "worker" in b["tasks"]["random5/img/paper/r0/mm"]
    for tid, info in a["tasks"].items():
        with np.load(tmp_path / "local.json.d" / info["file"]) as za, \
                np.load(tmp_path / "ray.json.d" / b["tasks"][tid]["file"]) as zb:
            assert za.files == zb.files
            for k in za.files:
                np.testing.assert_array_equal(za[k], zb[k], err_msg=f"{tid} {k}")
    ra, rb = (merge_shards([tmp_path / f"{name}.json"]) for name in ("local", "ray"))
    assert ra["settings"] == rb["settings"] and set(ra["settings"]["random5"]) == {"real", "slerp", "img"}


class Counting:
    """An engine that records which tasks it was given, then runs them with ``inner``."""

    name = "ray"

    def __init__(self, inner) -> None:
        self.inner, self.ran = inner, []

    def run(self, spec, tasks, on_result, workdir=None) -> None:
        self.ran += [t.id for t in tasks]
        self.inner.run(spec, tasks, on_result, workdir)


@needs_ray
def test_a_task_that_fails_once_is_retried(setup, engine, local_quick, tmp_path, monkeypatch):
    """One task raises on its first attempt, another kills its worker process (a pre-empted
    node): Ray retries both (the killed worker is restarted, its models reloaded)."""
    root, model, data = setup
    raised, killed = "random5/img/paper/r0/w1", "random5/none/paper/r1/mm"
    monkeypatch.setenv(FAIL_ONCE_ENV, f"raise:{raised},exit:{killed}")
    pipe, ev = _loaded(model)
    out = tmp_path / "r.json"
    run_protocol(pipe, ev, model / "evaluator", data, out, protocol="quick", settings=["random5"],
                 methods=["real", "slerp", "img", "none"], variants=("paper",), params=QUICK_PARAMS, engine=engine)
    assert len(set(engine.worker_ids)) == 3  # the two workers of the 2-CPU cluster, and the restarted one
    markers = sorted(p.name for p in (Path(f"{out}.d") / ".fail-once").iterdir())
    assert markers == sorted(t.replace("/", "__") for t in (raised, killed))  # both first attempts failed
    assert merge_shards([out])["settings"] == local_quick["settings"]


@needs_ray
def test_failed_task_is_reported_and_a_rerun_resumes(setup, engine, local_quick, tmp_path, monkeypatch):
    root, model, data = setup
    bad = "random5/img/paper/r1/w0"
    out = tmp_path / "r.json"
    kw = dict(protocol="quick", settings=["random5"], methods=["real", "slerp", "img", "none"], variants=("paper",),
              params=QUICK_PARAMS)
    pipe, ev = _loaded(model)
    monkeypatch.setenv(FAIL_ONCE_ENV, f"raise:{bad}")
    monkeypatch.setattr(engine, "retries", 0)
    with pytest.raises(NinbError, match=f"1 of 18 tasks failed after 0 retries.*{bad}.*InjectedFailure.*resume"):
        run_protocol(pipe, ev, model / "evaluator", data, out, engine=engine, **kw)
    part = json.loads(out.read_text())
    assert len(part["tasks"]) == 17 and bad not in part["tasks"]  # the other tasks are saved
    monkeypatch.delenv(FAIL_ONCE_ENV)
    counting = Counting(engine)
    run_protocol(pipe, ev, model / "evaluator", data, out, engine=counting, **kw)
    assert counting.ran == [bad]  # only the failed task runs again
    assert merge_shards([out])["settings"] == local_quick["settings"]


def test_engine_ray_without_ray_says_how_to_install(setup, tmp_path, monkeypatch, capsys):
    from ninb.cli import main
    from ninb.errors import NinbValueError
    from ninb.eval.engines import parse_fail_once

    root, model, data = setup
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError, as when it is not installed
    rc = main(["eval", "--model", str(model), "--data", str(data), "--out", str(tmp_path / "r.json"), *QUICK,
               "--engine", "ray"])
    err = capsys.readouterr().err
    assert rc == 2 and "pip install 'ninb[ray]'" in err and "Traceback" not in err
    assert not (tmp_path / "r.json").exists()  # refused before any work
    assert parse_fail_once("raise:a/b, exit:c") == {"a/b": "raise", "c": "exit"}
    with pytest.raises(NinbValueError, match=FAIL_ONCE_ENV):
        parse_fail_once("crash:a/b")
