"""The layer contracts of pyproject.toml hold (``lint-imports``, also run by CI before pytest):
each layer imports only the layers below it, and every top-level module sits in a layer."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.skipif(shutil.which("lint-imports") is None, reason="import-linter is not installed (the test extra has it)")
def test_layer_contracts_are_kept():
    proc = subprocess.run(["lint-imports", "--config", str(REPO / "pyproject.toml")], cwd=REPO,
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    assert "0 broken" in proc.stdout
