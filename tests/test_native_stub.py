"""The type stub of the native module matches the built module (mypy's stubtest).

stubtest imports ``ninb._native`` and compares every function's signature (pyo3 exposes
them as ``__text_signature__``) and every name with ``python/ninb/_native.pyi``, so a Rust
signature change that the stub does not follow fails here rather than in a user's type
checker.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("mypy.stubtest")

ALLOWLIST = Path(__file__).with_name("stubtest_allowlist.txt")


def test_native_stub_matches_the_module(tmp_path):
    import ninb

    package = Path(ninb.__file__).resolve().parent
    # mypy reads the stub beside an empty package stub, so it analyses the stub (and numpy's types)
    # rather than ninb/__init__.py and everything it imports (torch): 6 s instead of 40
    stubs = tmp_path / "stubs" / "ninb"
    stubs.mkdir(parents=True)
    shutil.copy(package / "_native.pyi", stubs / "_native.pyi")
    (stubs / "__init__.pyi").write_text("")
    env = {**os.environ, "PYTHONPATH": str(package.parent), "MYPYPATH": str(stubs.parent)}
    proc = subprocess.run(
        [sys.executable, "-m", "mypy.stubtest", "ninb._native", "--allowlist", str(ALLOWLIST)],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=240,
    )
    assert proc.returncode == 0, f"stubtest found differences:\n{proc.stdout}\n{proc.stderr}"
