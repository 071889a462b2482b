"""Checkpoint folders (ninb.checkpoint): config.json + safetensors, verified on load."""

from __future__ import annotations

import json

import pytest
import torch

from ninb.checkpoint import CHECKPOINT_VERSION, load_checkpoint, load_state, save_checkpoint, sha256_file
from ninb.errors import CheckpointError


def _tensors():
    g = torch.Generator().manual_seed(0)
    return {
        "model": {"w": torch.randn(4, 3, generator=g), "b": torch.arange(3, dtype=torch.int64)},
        "stats": {"mean": torch.randn(5, generator=g, dtype=torch.float64)},
    }


def _save(tmp_path, **kw):
    return save_checkpoint(tmp_path / "ck", "test.kind", {"hidden": 3, "layers": [1, 2]}, _tensors(), meta={"a": 1}, **kw)


def test_round_trip(tmp_path):
    d = _save(tmp_path)
    assert sorted(p.name for p in d.iterdir()) == ["config.json", "model.safetensors", "stats.safetensors"]
    doc, files = load_checkpoint(d, "test.kind")
    assert doc["format_version"] == CHECKPOINT_VERSION and doc["kind"] == "test.kind"
    assert doc["config"] == {"hidden": 3, "layers": [1, 2]} and doc["meta"] == {"a": 1}
    assert doc["files"]["model.safetensors"] == sha256_file(d / "model.safetensors")
    ref = _tensors()
    assert files.keys() == ref.keys()
    for stem in ref:
        assert files[stem].keys() == ref[stem].keys()
        for k in ref[stem]:
            assert files[stem][k].dtype == ref[stem][k].dtype
            assert torch.equal(files[stem][k], ref[stem][k])


def test_saving_again_replaces_cleanly(tmp_path):
    d = _save(tmp_path)
    t = _tensors()
    t["model"]["w"] = t["model"]["w"] + 1
    save_checkpoint(d, "test.kind", {"hidden": 3}, t)
    _, files = load_checkpoint(d, "test.kind")
    assert torch.equal(files["model"]["w"], t["model"]["w"])
    assert not [p for p in d.iterdir() if p.name.startswith(".")]  # no temporaries left behind


def test_flipped_bytes_raise(tmp_path):
    d = _save(tmp_path)
    p = d / "model.safetensors"
    data = bytearray(p.read_bytes())
    data[-3] ^= 0x01
    p.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="checksum"):
        load_checkpoint(d, "test.kind")


def test_garbage_with_a_matching_checksum_raises(tmp_path):
    d = _save(tmp_path)
    p = d / "model.safetensors"
    p.write_bytes(b"not a safetensors file at all")
    doc = json.loads((d / "config.json").read_text())
    doc["files"]["model.safetensors"] = sha256_file(p)
    (d / "config.json").write_text(json.dumps(doc))
    with pytest.raises(CheckpointError, match="unreadable"):
        load_checkpoint(d, "test.kind")


def test_config_problems_raise(tmp_path):
    with pytest.raises(CheckpointError, match="config.json"):
        load_checkpoint(tmp_path / "nowhere", "test.kind")
    d = _save(tmp_path)
    with pytest.raises(CheckpointError, match="expected 'other.kind'"):
        load_checkpoint(d, "other.kind")
    doc = json.loads((d / "config.json").read_text())
    (d / "config.json").write_text(json.dumps({**doc, "format_version": 99}))
    with pytest.raises(CheckpointError, match="format_version"):
        load_checkpoint(d, "test.kind")
    (d / "config.json").write_text("[1, 2]")
    with pytest.raises(CheckpointError):
        load_checkpoint(d, "test.kind")
    (d / "config.json").write_bytes(b"\xff\xfe{")
    with pytest.raises(CheckpointError, match="JSON"):
        load_checkpoint(d, "test.kind")
    (d / "config.json").write_text(json.dumps(doc))
    (d / "stats.safetensors").unlink()
    with pytest.raises(CheckpointError, match="missing"):
        load_checkpoint(d, "test.kind")


def test_load_state_reports_mismatches():
    net = torch.nn.Linear(3, 2)
    good = {k: v.clone() for k, v in net.state_dict().items()}
    load_state(net, good, "here")
    with pytest.raises(CheckpointError, match="here"):
        load_state(net, {"weight": torch.zeros(2, 4), "bias": torch.zeros(2)}, "here")
    with pytest.raises(CheckpointError, match="missing"):
        load_state(net, {"weight": good["weight"]}, "here")
    with pytest.raises(CheckpointError, match="unexpected"):
        load_state(net, {**good, "extra": torch.zeros(1)}, "here")


def _rewrite_files(d, files):
    doc = json.loads((d / "config.json").read_text())
    doc["files"] = files
    (d / "config.json").write_text(json.dumps(doc))


@pytest.mark.parametrize("files", [{}, None, [], "model.safetensors"])
def test_the_files_map_is_required_and_non_empty(tmp_path, files):
    """Without it nothing would be verified (an empty map used to skip every checksum)."""
    d = _save(tmp_path)
    _rewrite_files(d, files)
    with pytest.raises(CheckpointError, match="files: expected a non-empty map"):
        load_checkpoint(d, "test.kind")
    doc = json.loads((d / "config.json").read_text())
    del doc["files"]
    (d / "config.json").write_text(json.dumps(doc))
    with pytest.raises(CheckpointError, match="files"):
        load_checkpoint(d, "test.kind")


@pytest.mark.parametrize("name", ["/etc/passwd", "../outside.safetensors", "sub/model.safetensors", "..", "",
                                  "config.json", "C:\\x.safetensors"])
def test_file_names_stay_inside_the_folder(tmp_path, name):
    d = _save(tmp_path)
    (tmp_path / "outside.safetensors").write_bytes((d / "model.safetensors").read_bytes())
    _rewrite_files(d, {name: sha256_file(d / "model.safetensors")})
    with pytest.raises(CheckpointError, match="files|outside"):
        load_checkpoint(d, "test.kind")


def test_a_symlink_out_of_the_folder_is_refused(tmp_path):
    d = _save(tmp_path)
    outside = tmp_path / "elsewhere.safetensors"
    outside.write_bytes((d / "model.safetensors").read_bytes())
    (d / "link.safetensors").symlink_to(outside)
    _rewrite_files(d, {"link.safetensors": sha256_file(outside)})
    with pytest.raises(CheckpointError, match="outside the checkpoint folder"):
        load_checkpoint(d, "test.kind")


@pytest.mark.parametrize("digest", [None, 12, "abc"])
def test_a_malformed_digest_is_refused(tmp_path, digest):
    d = _save(tmp_path)
    _rewrite_files(d, {"model.safetensors": digest})
    with pytest.raises(CheckpointError, match=r"files\['model.safetensors'\]"):
        load_checkpoint(d, "test.kind")


@pytest.mark.parametrize("tensors", [{}, {"../x": {"w": torch.zeros(1)}}, {"a/b": {"w": torch.zeros(1)}}])
def test_saving_refuses_empty_or_nested_stems(tmp_path, tensors):
    with pytest.raises(CheckpointError, match="tensors"):
        save_checkpoint(tmp_path / "ck", "test.kind", {}, tensors)
