"""The ``ninb`` command is running its own Ctrl-C handling before numpy starts to load.

The console script does ``from ninb.cli import main``; a Ctrl-C while that import runs prints a
KeyboardInterrupt traceback (nothing of ninb can catch it yet). ``import ninb.cli`` therefore
loads only the standard library and ninb's errors/thread policy: numpy, torch and the native
module load inside ``main``, where a Ctrl-C ends as ``ninb: interrupted`` (exit 130).
"""

from __future__ import annotations

import subprocess
import sys

HEAVY = ("numpy", "torch", "ninb._native", "ninb.motion")


def _loaded_after(stmt: str) -> list:
    code = f"import sys\n{stmt}\nprint(' '.join(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    return out.stdout.split()


def test_cli_entry_imports_no_heavy_module():
    assert _loaded_after("import ninb.cli") == []


def test_public_classes_still_load_on_first_use():
    loaded = _loaded_after("import ninb\nassert ninb.Motion.__name__ == 'Motion' and ninb.Skeleton.__name__ == 'Skeleton'")
    assert "numpy" in loaded and "ninb.motion" in loaded and "torch" not in loaded
