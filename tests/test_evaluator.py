"""The motion evaluator: shapes, features, persistence, a tiny overfit and the training command."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from eval_fixtures import CONTENT, STYLE, make_dataset, skeleton, synth_windows

from ninb.data.representation import compute_features
from ninb.errors import CheckpointError, ShapeError
from ninb.models.evaluator import Evaluator, EvaluatorConfig, evaluator_channels
from ninb.ops.geometry import quat_to_matrix


def _windows(n=12, seed=0):
    rng = np.random.default_rng(seed)
    content = np.arange(n) % len(CONTENT)
    style = (np.arange(n) // len(CONTENT)) % len(STYLE)
    rot, root = synth_windows(content, style, rng)
    return torch.from_numpy(rot), torch.from_numpy(root), torch.from_numpy(content), torch.from_numpy(style)


def _model(**kw):
    cfg = EvaluatorConfig(n_joints=7, n_content=len(CONTENT), n_style=len(STYLE), **kw)
    return Evaluator(cfg, skeleton(), content_labels=CONTENT, style_labels=STYLE)


def test_shapes_and_default_embedding_size():
    torch.manual_seed(0)
    m = _model()
    rot, root, _, _ = _windows(5)
    assert m.embed_dim == 256
    e = m.embed(rot, root)
    c, s = m.classify(rot, root)
    assert e.shape == (5, 256) and c.shape == (5, 3) and s.shape == (5, 2)
    assert torch.isfinite(e).all()
    assert m.features(rot, root).shape == (5, 128, evaluator_channels(7))
    with pytest.raises(ShapeError):
        m.embed(rot[:, :, :6], root)
    with pytest.raises(ShapeError):
        m.embed(rot, root[:, :64])
    # eval mode: deterministic (dropout off), and batching does not change the result
    assert torch.equal(m.embed(rot, root), e)
    s2 = m.score(rot, root, batch=2)
    assert np.allclose(s2["embedding"], e.numpy(), atol=1e-5)


def test_features_match_the_representation_and_the_torch_path():
    m = _model()
    rot, root, _, _ = _windows(3)
    x = m.raw_features(rot, root)  # native FK path
    f = compute_features(quat_to_matrix(rot), root, m.offsets, skeleton().parents, m.feet)
    b, t = rot.shape[:2]
    ref = torch.cat([f["pos"].reshape(b, t, -1), f["vel"].reshape(b, t, -1), f["rot6"].reshape(b, t, -1),
                     f["root_orient"], f["root_vel"], root[..., 1:2]], dim=-1)
    assert torch.allclose(x, ref, atol=1e-4)
    g = m.raw_features(rot.clone().requires_grad_(True), root)  # differentiable torch path
    assert g.requires_grad and torch.allclose(g.detach(), ref, atol=1e-5)


def test_fit_normalisation_standardises_channels():
    m = _model()
    rot, root, _, _ = _windows(12)
    m.fit_normalisation(rot, root, batch=5)
    x = m.features(rot, root).reshape(-1, evaluator_channels(7))
    varying = m.feature_std > 1e-2 + 1e-6
    assert torch.allclose(x.mean(0)[varying], torch.zeros(int(varying.sum())), atol=1e-3)
    assert torch.allclose(x.std(0, unbiased=False)[varying], torch.ones(int(varying.sum())), atol=1e-3)


def test_save_load_round_trip(tmp_path):
    torch.manual_seed(1)
    m = _model(widths=[16, 16, 16, 16], embed_dim=24)
    rot, root, _, _ = _windows(4)
    m.fit_normalisation(rot, root)
    m.save(tmp_path / "ev", meta={"note": "x"})
    doc = json.loads((tmp_path / "ev" / "config.json").read_text())
    assert doc["kind"] == "ninb.evaluator" and doc["meta"]["embedding_size"] == 24
    m2 = Evaluator.from_pretrained(tmp_path / "ev")
    assert m2.content_labels == CONTENT and m2.style_labels == STYLE and m2.config == m.config
    assert torch.equal(m2.feature_mean, m.feature_mean)
    m.eval()
    assert torch.allclose(m2.embed(rot, root), m.embed(rot, root))
    c1, s1 = m.classify(rot, root)
    c2, s2 = m2.classify(rot, root)
    assert torch.allclose(c1, c2) and torch.allclose(s1, s2)


def test_from_pretrained_resolves_a_shipped_name(tmp_path, monkeypatch):
    import ninb.models.hub

    m = _model(widths=[8, 8, 8, 8], embed_dim=8)
    m.save(tmp_path / "weights" / "tiny-model" / "evaluator")
    monkeypatch.setattr(ninb.models.hub, "WEIGHTS_DIR", tmp_path / "weights")
    m2 = Evaluator.from_pretrained("tiny-model")
    assert m2.embed_dim == 8
    with pytest.raises(CheckpointError):
        Evaluator.from_pretrained("no-such-model")


def test_corrupted_checkpoint_raises(tmp_path):
    m = _model(widths=[8, 8, 8, 8], embed_dim=8)
    d = m.save(tmp_path / "ev")
    w = d / "evaluator.safetensors"
    data = bytearray(w.read_bytes())
    data[-5] ^= 0xFF
    w.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="checksum"):
        Evaluator.from_pretrained(d)
    # a VAE folder is not an evaluator
    m.save(tmp_path / "ev2")
    doc = json.loads((tmp_path / "ev2" / "config.json").read_text())
    doc["kind"] = "ninb.vae"
    (tmp_path / "ev2" / "config.json").write_text(json.dumps(doc))
    with pytest.raises(CheckpointError, match="expected 'ninb.evaluator'"):
        Evaluator.from_pretrained(tmp_path / "ev2")
    # weights that do not fit the config
    m.save(tmp_path / "ev3")
    doc = json.loads((tmp_path / "ev3" / "config.json").read_text())
    doc["config"]["embed_dim"] = 9
    (tmp_path / "ev3" / "config.json").write_text(json.dumps(doc))
    with pytest.raises(CheckpointError):
        Evaluator.from_pretrained(tmp_path / "ev3")


def test_tiny_overfit_reaches_full_train_accuracy():
    torch.manual_seed(0)
    m = _model(widths=[32, 32, 32, 32], embed_dim=32, dropout=0.0)
    rot, root, content, style = _windows(12, seed=5)
    m.fit_normalisation(rot, root)
    with torch.no_grad():
        x = m.features(rot, root)
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    for step in range(300):
        _, lc, ls = m.forward_features(x)
        loss = F.cross_entropy(lc, content) + F.cross_entropy(ls, style)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 10 == 9:
            c, s = m.classify(rot, root)
            if (c.argmax(1) == content).all() and (s.argmax(1) == style).all():
                break
    c, s = m.classify(rot, root)
    assert (c.argmax(1) == content).all() and (s.argmax(1) == style).all()


def test_train_evaluator_command(tmp_path, capsys):
    from ninb.cli import main

    data = make_dataset(tmp_path / "data", n_train=12, n_val=6, n_test=6)
    out = tmp_path / "run"
    rc = main(["train", "evaluator", "--data", str(data), "--out", str(out), "--max-epochs", "2", "--batch", "6",
               "--threads", "1", "--quiet"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "val: content top-1" in text and "test: content top-1" in text
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["epochs"] == 2 and metrics["steps"] == 4
    for split in ("val", "test"):
        assert set(metrics[split]) == {"content_top1", "content_top3", "style_top1", "windows"}
        assert 0.0 <= metrics[split]["content_top1"] <= metrics[split]["content_top3"] <= 1.0
    ev = Evaluator.from_pretrained(out / "best")
    assert ev.content_labels == CONTENT and ev.embed_dim == 256
