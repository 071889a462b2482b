"""Window-paired KID/FID differences (``python -m ninb.eval.paired``)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from ninb.errors import NinbValueError
from ninb.eval.paired import main, paired_difference
from ninb.eval.scores import fid, mmd2_unbiased


def _ref(rng, n=300, e=8):
    r = rng.normal(size=(n, e))
    return SimpleNamespace(kid_sample=r, mean=r.mean(0), cov=np.cov(r, rowvar=False))


def test_identical_rows_differ_by_nothing_and_a_shifted_row_by_a_real_amount():
    rng = np.random.default_rng(0)
    ref = _ref(rng)
    a = rng.normal(size=(200, 8))
    same = paired_difference(a, a.copy(), ref, draws=20)
    assert same["kid_diff"] == 0 and same["kid_diff_lo"] == 0 and same["kid_diff_hi"] == 0 and same["fid_diff"] == 0
    assert same["kid_a"] == pytest.approx(mmd2_unbiased(a, ref.kid_sample))
    assert same["fid_a"] == pytest.approx(fid(a, (ref.mean, ref.cov)))
    b = a + 0.5  # every window moved away from the reference
    d = paired_difference(a, b, ref, draws=50)
    assert d["kid_diff"] > 0 and d["kid_diff_lo"] > 0 and d["fid_diff_lo"] > 0
    # a second draw of the same distribution: the range holds 0
    c = rng.normal(size=(200, 8))
    n = paired_difference(a, c, ref, draws=100)
    assert n["kid_diff_lo"] < 0 < n["kid_diff_hi"]


def test_bad_input_is_refused():
    rng = np.random.default_rng(1)
    ref = _ref(rng)
    with pytest.raises(NinbValueError, match="same shape|one shape"):
        paired_difference(rng.normal(size=(20, 8)), rng.normal(size=(21, 8)), ref)
    with pytest.raises(NinbValueError, match="draws"):
        paired_difference(rng.normal(size=(20, 8)), rng.normal(size=(20, 8)), ref, draws=2)


def test_cli_names_a_folder_without_records(tmp_path, capsys):
    assert main([str(tmp_path), str(tmp_path), "--evaluator", str(tmp_path)]) == 2
    assert "no records of startend2/img" in capsys.readouterr().err
