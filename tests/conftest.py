"""Shared pytest setup and the fixtures every test module may use without importing them.

* ``one_thread`` (autouse, each test): one intra-op torch thread, since the suite's tensors
  are tiny and extra threads only add contention on a small shared CPU;
* ``tiny_model_dir`` / ``tiny_pipe`` (session): a tiny model folder of random weights in the
  trained model's shapes and its ``InBetweener``, built once (see ``model_fixtures.py`` for how);
* ``small_model`` (session): a tiny model with an evaluator on a synthetic skeleton, for the
  evaluation protocol (``eval_fixtures.py``).
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch


@pytest.fixture(autouse=True)
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="session")
def tiny_model_dir(tmp_path_factory) -> Path:
    from model_fixtures import tiny_model_dir_cached
    return tiny_model_dir_cached(tmp_path_factory)


@pytest.fixture(scope="session")
def tiny_pipe(tiny_model_dir):
    from model_fixtures import tiny_pipe_cached
    return tiny_pipe_cached(tiny_model_dir)


@pytest.fixture(scope="session")
def small_model(tmp_path_factory):
    """A tiny model folder on the synthetic 7-joint skeleton of ``eval_fixtures`` (with its
    evaluator and reference statistics), its prepared data and the loaded (pipeline, evaluator)."""
    from eval_fixtures import build_model

    from ninb.eval.engines import ModelSource

    root = tmp_path_factory.mktemp("small_model")
    model = build_model(root)
    return model, root / "data", ModelSource.of(model, model, threads=1).load()
