"""``prepare_dataset`` on a small folder of fixture copies: windows, splits, labels, mirroring."""

from __future__ import annotations

import hashlib
import json
import shutil
import tarfile
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from safetensors.numpy import load_file

from data_paths import fixture, needs_data
from ninb.data.prepare import PrepareConfig, _split_clips, feature_stats, parse_labels, prepare_dataset, window_starts
from ninb.errors import NinbError
from ninb.io.bvh import load_bvh
from ninb.motion import Motion, Skeleton
from ninb.data.windows import WindowDataset

pytestmark = needs_data

# source fixture -> the names its copies get (contents repeat, styles differ)
COPIES = {
    "dataset-2_walk_normal_003.bvh": ["dataset-2_walk_normal_003", "dataset-2_walk_happy_011", "dataset-2_walk_angry_012"],
    "dataset-2_wave-left-hand_normal_002.bvh": [
        "dataset-2_wave-left-hand_normal_002", "dataset-2_wave-left-hand_happy_021", "dataset-2_wave-left-hand_angry_022",
    ],
    "dataset-2_wave-right-hand_normal_001.bvh": ["dataset-2_wave-right-hand_normal_001"],
    "dataset-2_run_normal_001.bvh": ["dataset-2_run_normal_001"],  # 68 frames: padded to a window
    "dataset-2_raise-up-left-hand_normal_001.bvh": ["dataset-2_raise-up-left-hand_normal_001"],  # 55 < 64: dropped
}
SOURCE_OF = {n + ".bvh": src for src, names in COPIES.items() for n in names}
CFG = PrepareConfig(split=(0.34, 0.33, 0.33), seed=0)
SPLITS = ("train", "val", "test")


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("prepare")
    src = root / "src"
    src.mkdir()
    for f, names in COPIES.items():
        for n in names:
            shutil.copy(fixture(f), src / f"{n}.bvh")
    out1, out2 = root / "out1", root / "out2"
    m1 = prepare_dataset(src, out1, CFG, progress=False)
    m2 = prepare_dataset(src, out2, CFG, progress=False)
    return {"src": src, "out": out1, "out2": out2, "manifest": m1, "manifest2": m2, "root": root}


def arrays(out: Path, split: str) -> dict:
    return load_file(str(out / f"{split}.safetensors"))


def clip_meta(man: dict, name: str) -> dict:
    return next(c for c in man["clips"] if c["name"] == name)


def skeleton(man: dict) -> Skeleton:
    return Skeleton.from_dict(man["skeleton"])


# --- what is on disk -------------------------------------------------------------------------
def test_files_and_manifest(prepared):
    out, man = prepared["out"], prepared["manifest"]
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["manifest.json", "stats.safetensors", "train.safetensors", "val.safetensors", "test.safetensors"]
    )
    assert json.loads((out / "manifest.json").read_text()) == man
    assert man["format_version"] == 2 and man["config"]["window"] == 128
    assert man["sources"] == [{"path": str(prepared["src"]), "kind": "folder", "clips": 9, "sha256": None}]
    assert all(c["source"] == 0 for c in man["clips"]) and man["label_lists"] is None
    assert len(man["clips"]) == 9
    for c in man["clips"]:
        data = (prepared["src"] / c["name"]).read_bytes()
        assert c["sha256"] == hashlib.sha256(data).hexdigest()
    assert man["skeleton"]["names"][0] == "Hips" and len(man["skeleton"]["names"]) == 21
    assert man["file_scale"] == 0.01


def test_window_shapes_and_counts(prepared):
    out, man = prepared["out"], prepared["manifest"]
    total = 0
    for split in SPLITS:
        a = arrays(out, split)
        n = a["content"].shape[0]
        assert a["local_rot"].shape == (n, 128, 21, 4) and a["local_rot"].dtype == np.float32
        assert a["root_pos"].shape == (n, 128, 3) and a["root_pos"].dtype == np.float32
        for k in ("style", "clip", "start", "valid", "mirrored", "source"):
            assert a[k].shape == (n,)
        assert man["counts"][split]["windows"] == n
        assert man["counts"][split]["clips"] == sum(c["split"] == split for c in man["clips"])
        np.testing.assert_allclose(np.linalg.norm(a["local_rot"], axis=-1), 1.0, atol=1e-5)
        total += n
    assert total == sum(c["windows"] for c in man["clips"])
    for c in man["clips"]:
        if c["split"] == "dropped":
            continue
        stride = CFG.stride if c["split"] == "train" else CFG.eval_stride
        n_var = 2 if c["split"] == "train" else 1
        assert c["windows"] == n_var * len(window_starts(c["frames"], 128, stride))


def test_windows_are_canonical_slices_of_their_clip(prepared):
    out, man = prepared["out"], prepared["manifest"]
    sk = skeleton(man)
    for split in SPLITS:
        a = arrays(out, split)
        for i in range(len(a["content"])):
            assert abs(a["root_pos"][i, 0, 0]) < 1e-5 and abs(a["root_pos"][i, 0, 2]) < 1e-5
            if i % 3 == 0:  # facing +Z at frame 0 (FK in float64)
                w = Motion(sk, a["local_rot"][i].astype(np.float64), a["root_pos"][i].astype(np.float64))
                np.testing.assert_allclose(w.facing(0), [0, 0, 1], atol=1e-5)
        # the joints' own rotations are the source file's, frame for frame
        for i in np.flatnonzero(a["mirrored"] == 0)[:4]:
            name = man["clips"][int(a["clip"][i])]["name"]
            m = load_bvh(fixture(SOURCE_OF[name]), scale=0.01)
            s, v = int(a["start"][i]), int(a["valid"][i])
            src = m.local_rot[s : s + v, 1:]
            got = a["local_rot"][i, :v, 1:].astype(np.float64)
            dots = np.abs(np.sum(src * got, axis=-1))
            assert dots.min() > 1 - 1e-5


def test_short_clips_are_padded_and_shorter_ones_dropped(prepared):
    out, man = prepared["out"], prepared["manifest"]
    run = clip_meta(man, "dataset-2_run_normal_001.bvh")
    assert run["frames"] == 68 and run["split"] != "dropped"
    a = arrays(out, run["split"])
    idx = np.flatnonzero(a["clip"] == man["clips"].index(run))
    assert len(idx) == (2 if run["split"] == "train" else 1)
    for i in idx:
        assert a["valid"][i] == 68 and a["start"][i] == 0
        np.testing.assert_array_equal(a["local_rot"][i, 68:], np.repeat(a["local_rot"][i, 67:68], 60, 0))
        np.testing.assert_array_equal(a["root_pos"][i, 68:], np.repeat(a["root_pos"][i, 67:68], 60, 0))
    raise_up = clip_meta(man, "dataset-2_raise-up-left-hand_normal_001.bvh")
    assert raise_up["frames"] == 55 and raise_up["split"] == "dropped" and raise_up["windows"] == 0
    assert man["counts"]["dropped_clips"] == 1
    k = man["clips"].index(raise_up)
    for split in SPLITS:
        assert k not in arrays(out, split)["clip"]
    # valid counts real frames everywhere
    for split in SPLITS:
        a = arrays(out, split)
        for i in range(len(a["valid"])):
            frames = man["clips"][int(a["clip"][i])]["frames"]
            assert a["valid"][i] == min(128, frames - a["start"][i])


def test_min_frames_is_configurable_and_tar_sources_work(tmp_path):
    tar = tmp_path / "pool.tar.xz"
    names = ["dataset-2_run_normal_001.bvh", "dataset-2_walk_normal_003.bvh", "dataset-2_wave-right-hand_normal_001.bvh"]
    with tarfile.open(tar, "w:xz") as tf:
        for n in names:
            tf.add(fixture(n), arcname=f"pool/{n}")
    man = prepare_dataset(tar, tmp_path / "out", PrepareConfig(min_frames=70, mirror=False, split=(1.0, 0.0, 0.0)), progress=False)
    assert [c["name"] for c in man["clips"]] == names
    assert man["counts"]["dropped_clips"] == 1 and clip_meta(man, names[0])["split"] == "dropped"
    assert man["counts"]["train"]["clips"] == 2 and man["counts"]["val"]["windows"] == 0
    a = arrays(tmp_path / "out", "train")
    assert (a["mirrored"] == 0).all()
    assert clip_meta(man, names[1])["sha256"] == hashlib.sha256(fixture(names[1]).read_bytes()).hexdigest()


# --- splits ----------------------------------------------------------------------------------------
def test_splits_are_by_file(prepared):
    out, man = prepared["out"], prepared["manifest"]
    seen = {}
    for split in SPLITS:
        for k in np.unique(arrays(out, split)["clip"]):
            assert int(k) not in seen, "a clip's windows are in two splits"
            seen[int(k)] = split
            assert man["clips"][int(k)]["split"] == split
    kept = [k for k, c in enumerate(man["clips"]) if c["split"] != "dropped"]
    assert sorted(seen) == kept
    # a content with three files puts one in each split (stratified by content)
    for content in ("walk", "wave-left-hand"):
        got = sorted(c["split"] for c in man["clips"] if c["content"] == content)
        assert got == ["test", "train", "val"]


def test_splits_are_deterministic_for_a_seed(prepared):
    a, b = dict(prepared["manifest"]), dict(prepared["manifest2"])
    a.pop("seconds"), b.pop("seconds")
    assert a == b
    for split in SPLITS + ("stats",):
        x = load_file(str(prepared["out"] / f"{split}.safetensors"))
        y = load_file(str(prepared["out2"] / f"{split}.safetensors"))
        assert x.keys() == y.keys()
        for k in x:
            np.testing.assert_array_equal(x[k], y[k])


def test_the_seed_changes_the_split():
    names = [f"dataset-2_walk_normal_{i:03d}" for i in range(20)]
    contents = ["walk"] * 20
    cfg = PrepareConfig(split=(0.6, 0.2, 0.2))
    splits = {s: tuple(_split_clips(names, contents, PrepareConfig(split=(0.6, 0.2, 0.2), seed=s))) for s in range(4)}
    assert len(set(splits.values())) > 1
    for s in splits.values():
        assert s.count("val") == 4 and s.count("test") == 4 and s.count("train") == 12
    assert tuple(_split_clips(names, contents, cfg)) == splits[0]
    assert _split_clips(names, contents, PrepareConfig(all_test=True)) == ["test"] * 20


# --- labels and mirroring ---------------------------------------------------------------------------
def test_labels_come_from_file_names(prepared):
    out, man = prepared["out"], prepared["manifest"]
    assert man["content_labels"] == ["raise-up-left-hand", "run", "walk", "wave-left-hand", "wave-right-hand"]
    assert man["style_labels"] == ["angry", "happy", "normal"]
    for c in man["clips"]:
        assert (c["content"], c["style"]) == parse_labels(c["name"])
    for split in SPLITS:
        a = arrays(out, split)
        for i in np.flatnonzero(a["mirrored"] == 0):
            c = man["clips"][int(a["clip"][i])]
            assert man["content_labels"][int(a["content"][i])] == c["content"]
            assert man["style_labels"][int(a["style"][i])] == c["style"]


def test_mirrored_copies_swap_left_and_right(prepared):
    out, man = prepared["out"], prepared["manifest"]
    a = arrays(out, "train")
    sk = skeleton(man)
    hl, hr = sk.index("Hand_L"), sk.index("Hand_R")
    labels = man["content_labels"]
    mirrored = np.flatnonzero(a["mirrored"] == 1)
    assert len(mirrored) == len(a["mirrored"]) // 2 > 0
    for split in ("val", "test"):
        assert (arrays(out, split)["mirrored"] == 0).all()
    seen = set()
    for i in mirrored:
        c = man["clips"][int(a["clip"][i])]
        got = labels[int(a["content"][i])]
        assert got == {"wave-left-hand": "wave-right-hand", "wave-right-hand": "wave-left-hand"}.get(c["content"], c["content"])
        assert a["style"][i] == man["style_labels"].index(c["style"])
        if "wave" in c["content"]:
            seen.add(c["content"])
            pos = Motion(sk, a["local_rot"][i].astype(np.float64), a["root_pos"][i].astype(np.float64)).global_positions()
            up = "Hand_R" if got == "wave-right-hand" else "Hand_L"
            hi, lo = (hr, hl) if up == "Hand_R" else (hl, hr)
            assert pos[:, hi, 1].max() > pos[:, lo, 1].max() + 0.1, "the mirrored motion waves the other hand"
    assert seen == {"wave-left-hand", "wave-right-hand"}


# --- statistics, refusal, errors ----------------------------------------------------------------
def test_statistics_are_from_the_training_split(prepared):
    out, man = prepared["out"], prepared["manifest"]
    st_ = load_file(str(out / "stats.safetensors"))
    assert st_["local_mean"].shape == st_["local_std"].shape == (21 * 15,)
    assert st_["global_mean"].shape == st_["global_std"].shape == (12,)
    assert (st_["local_std"] > 0).all() and (st_["global_std"] > 0).all()
    a = arrays(out, "train")
    ref = feature_stats(a["local_rot"], a["root_pos"], skeleton(man), 30.0)
    for k in ref:
        np.testing.assert_allclose(st_[k], ref[k], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(man["statistics"]["local_mean"]), st_["local_mean"], rtol=1e-6)
    assert man["statistics_from"] == "train"
    ds = WindowDataset(out, "train")
    assert len(ds) == len(a["content"]) and ds.skeleton.names == man["skeleton"]["names"]


def test_refuses_to_overwrite_a_prepared_folder(prepared):
    out = prepared["out"]
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with pytest.raises(NinbError, match="already"):
        prepare_dataset(prepared["src"], out, CFG, progress=False)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_bad_sources(tmp_path):
    with pytest.raises(NinbError, match="does not exist"):
        prepare_dataset(tmp_path / "missing", tmp_path / "out", CFG, progress=False)
    (tmp_path / "empty").mkdir()
    with pytest.raises(NinbError, match="no .bvh"):
        prepare_dataset(tmp_path / "empty", tmp_path / "out", CFG, progress=False)
    assert not (tmp_path / "out").exists()


# --- helpers ----------------------------------------------------------------------------------------
def test_parse_labels():
    assert parse_labels("dataset-2_walk-turn-left_normal_001") == ("walk-turn-left", "normal")
    assert parse_labels("dataset-2_raise-up-both-hands_happy_012.bvh") == ("raise-up-both-hands", "happy")
    assert parse_labels("some/dir/dataset-1_kick_angry_003.bvh") == ("kick", "angry")
    assert parse_labels("cmu_01_01") == ("unknown", "unknown")
    assert parse_labels("dataset-1_walk-right_not-confident_001.bvh") == ("walk-right", "not-confident")


D1 = ["dataset-1_walk_normal_001.bvh", "dataset-1_bow_happy_001.bvh"]  # fixtures of dataset-1


def _labels_dir(root: Path, extra_style: str = "") -> Path:
    d = root / "cfg"
    d.mkdir()
    (d / "dataset-1_content_label.txt").write_text("dataset-1_walk\ndataset-1_bow\ndataset-1_kick\n")
    (d / "dataset-1_style_label.txt").write_text("dataset-1_normal\ndataset-1_happy\ndataset-1_not-confident\n" + extra_style)
    (d / "dataset-2_content_label.txt").write_text("dataset-2_walk\ndataset-2_run\ndataset-2_wave-right-hand\n")
    (d / "dataset-2_style_label.txt").write_text("dataset-2_normal\ndataset-2_happy\n")
    return d


def _two_sources(tmp_path):
    """A dataset-2 folder and a dataset-1 archive beside a label folder -> (folder, archive)."""
    a, b = tmp_path / "d2", tmp_path / "d1.tar.xz"
    a.mkdir()
    for n in ("dataset-2_walk_normal_003.bvh", "dataset-2_run_normal_001.bvh", "dataset-2_wave-right-hand_normal_001.bvh"):
        shutil.copy(fixture(n), a / n)
    with tarfile.open(b, "w:xz") as tf:
        for n in D1:
            tf.add(fixture(n), arcname=f"data/{n}")
        tf.add(fixture("dataset-1_walk_normal_001.bvh"), arcname="data/dataset-1_walk_not-confident_002.bvh")
    _labels_dir(tmp_path)  # a cfg folder beside the sources is found by itself
    return a, b


def test_several_sources_make_one_dataset_with_both_label_lists(tmp_path):
    a, b = _two_sources(tmp_path)
    cfg = PrepareConfig(split=(1.0, 0.0, 0.0), mirror=False)
    man = prepare_dataset([a, b], tmp_path / "out", cfg, progress=False)
    assert [s["path"] for s in man["sources"]] == [str(a), str(b)]
    assert man["sources"][1]["sha256"] == hashlib.sha256(b.read_bytes()).hexdigest() and man["sources"][1]["clips"] == 3
    # vocabularies: the union of both datasets' lists, prefixes stripped, shared labels merged
    assert man["content_labels"] == ["bow", "kick", "run", "walk", "wave-right-hand"]
    assert man["style_labels"] == ["happy", "normal", "not-confident"]
    by = {c["name"]: c for c in man["clips"]}
    assert by["dataset-1_walk_not-confident_002.bvh"]["style"] == "not-confident"
    assert by["dataset-1_bow_happy_001.bvh"]["source"] == 1 and by["dataset-2_run_normal_001.bvh"]["source"] == 0
    arr = arrays(tmp_path / "out", "train")
    for i in range(len(arr["clip"])):
        c = man["clips"][int(arr["clip"][i])]
        assert arr["source"][i] == c["source"]
        assert man["content_labels"][int(arr["content"][i])] == c["content"]
    assert set(arr["source"].tolist()) == {0, 1}
    # the same clip twice across sources is refused, naming both
    with pytest.raises(NinbError, match="unique"):
        prepare_dataset([a, _copy_dir(a, tmp_path / "again")], tmp_path / "o2", cfg, progress=False)


def test_training_draws_weigh_each_source_as_asked(tmp_path):
    from ninb._training import draw_windows

    a, b = _two_sources(tmp_path)
    prepare_dataset([a, b], tmp_path / "out", PrepareConfig(split=(1.0, 0.0, 0.0), mirror=False), progress=False)
    ds = WindowDataset(tmp_path / "out", "train")
    src = ds.sources()
    assert ds.source_names == [str(a), str(b)]
    assert src.tolist() == arrays(tmp_path / "out", "train")["source"].tolist()  # the manifest's clips give the file's sources
    w = ds.window_weights([1.0, 5.0])
    assert w.tolist() == [5.0 if s == 1 else 1.0 for s in src.tolist()]
    # no weights: the uniform draws every earlier run made, bit for bit
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    assert torch.equal(draw_windows(64, len(ds), g1), torch.randint(0, len(ds), (64,), generator=g2))
    # weighted: the second source's share follows its weight (windows of each source x factor)
    n0, n1 = int((src == 0).sum()), int((src == 1).sum())
    idx = draw_windows(20000, len(ds), torch.Generator().manual_seed(0), w)
    share = float((src[idx] == 1).float().mean())
    assert abs(share - 5 * n1 / (n0 + 5 * n1)) < 0.02
    assert float((src[draw_windows(20000, len(ds), torch.Generator().manual_seed(0)), ] == 1).float().mean()) < share - 0.1
    with pytest.raises(NinbError, match=r"--source-weights: 3 factor\(s\) for the 2 source"):
        ds.window_weights([1.0, 2.0, 3.0])


def _copy_dir(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def test_a_label_outside_the_lists_is_refused_naming_the_file(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    shutil.copy(fixture("dataset-1_walk_normal_001.bvh"), src / "dataset-1_walk_sleepy_001.bvh")
    labels = _labels_dir(tmp_path)
    with pytest.raises(NinbError, match="dataset-1_walk_sleepy_001.bvh: style 'sleepy'"):
        prepare_dataset(src, tmp_path / "out", PrepareConfig(split=(1.0, 0.0, 0.0)), progress=False, labels=labels)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "dataset-1_style_label.txt").write_text("dataset-1_normal\nnormal\n")
    with pytest.raises(NinbError, match="dataset-1_style_label.txt:2"):
        prepare_dataset(src, tmp_path / "out", PrepareConfig(), progress=False, labels=bad)
    with pytest.raises(NinbError, match="does not exist"):
        prepare_dataset([src, tmp_path / "missing"], tmp_path / "out", PrepareConfig(), progress=False)
    assert not (tmp_path / "out").exists()


def test_splits_are_stratified_per_dataset_and_content_and_independent_of_other_sources():
    d1 = [f"dataset-1_walk_normal_{i:03d}" for i in range(10)] + [f"dataset-1_bow_normal_{i:03d}" for i in range(10)]
    d2 = [f"dataset-2_walk_normal_{i:03d}" for i in range(30)] + [f"dataset-2_run_happy_{i:03d}" for i in range(20)]
    cfg = PrepareConfig(split=(0.8, 0.1, 0.1))
    names = d1 + d2
    both = _split_clips(names, [parse_labels(n)[0] for n in names], cfg)
    alone = _split_clips(d2, [parse_labels(n)[0] for n in d2], cfg)
    assert both[len(d1):] == alone  # dataset-2's split does not change when dataset-1 joins
    for lo, hi in ((0, 10), (10, 20)):
        assert both[lo:hi].count("test") == 1 and both[lo:hi].count("val") == 1


def test_dataset_2_split_is_the_format_1_split():
    """The v1 cache's split of dataset-2 (one generator over its contents, sorted) is kept."""
    names = [f"dataset-2_{c}_normal_{i:03d}" for c in ("walk", "run", "wave-left-hand") for i in range(17)]
    contents = [parse_labels(n)[0] for n in names]
    rng = np.random.default_rng(0)
    want = [""] * len(names)
    for c in sorted(set(contents)):
        idx = sorted((i for i in range(len(names)) if contents[i] == c), key=lambda i: names[i])
        idx = [idx[k] for k in rng.permutation(len(idx))]
        for k, i in enumerate(idx):
            want[i] = "test" if k < 2 else "val" if k < 4 else "train"
    assert _split_clips(names, contents, PrepareConfig(split=(0.8, 0.1, 0.1))) == want


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 600), window=st.integers(8, 160), stride=st.integers(1, 80))
def test_window_starts_cover_the_clip(n, window, stride):
    s = window_starts(n, window, stride)
    if n < window:
        assert s == [0]
        return
    assert s[0] == 0 and s[-1] == n - window
    assert all(0 <= x <= n - window for x in s)
    d = np.diff(s)
    assert (d > 0).all() and (d <= stride).all()
    assert (d[:-1] == stride).all()
