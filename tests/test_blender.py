"""The Blender add-on end to end in Debian's headless Blender, against a live `ninb serve`."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from model_fixtures import PYTHON_DIR, WALK

pytestmark = pytest.mark.blender
BLENDER = shutil.which("blender")
REPO = Path(__file__).resolve().parents[1]
CHECK = REPO / "clients" / "blender" / "roundtrip_check.py"

if BLENDER is None:
    pytest.skip("Blender is not installed (apt-get install blender)", allow_module_level=True)
pytest.importorskip("fastapi", reason="the serve extra is not installed (pip install 'ninb[serve]')")


@pytest.fixture(scope="module")
def addon_zip(tmp_path_factory):
    out = tmp_path_factory.mktemp("addon")
    r = subprocess.run([sys.executable, str(REPO / "clients" / "blender" / "build_zip.py"), "--out", str(out)],
                       capture_output=True, text=True, check=True)
    return Path(r.stdout.strip())


@pytest.fixture(scope="module")
def server(tiny_model_dir):
    import socket
    import time

    import httpx

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "PYTHONPATH": str(PYTHON_DIR)}
    proc = subprocess.Popen([sys.executable, "-m", "ninb.cli", "serve", "--model", str(tiny_model_dir), "--port", str(port),
                             "--threads", "1", "--log-level", "warning"], env=env)
    url = f"http://127.0.0.1:{port}"
    t = time.monotonic()
    while True:
        try:
            if httpx.get(url + "/health", timeout=1).status_code == 200:
                break
        except httpx.TransportError:
            pass
        assert proc.poll() is None and time.monotonic() - t < 120, "ninb serve did not start"
        time.sleep(0.2)
    yield url
    proc.terminate()
    assert proc.wait(60) == 0


def _blender(tmp_path, zip_path, server, *extra):
    out = tmp_path / "report.json"
    env = {**os.environ, "BLENDER_USER_SCRIPTS": str(tmp_path / "scripts")}
    r = subprocess.run([BLENDER, "-b", "--factory-startup", "--python-exit-code", "1", "--python", str(CHECK), "--",
                        "--zip", str(zip_path), "--server", server, "--bvh", str(WALK), "--out", str(out), *extra],
                       env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0 and out.is_file(), r.stdout[-3000:] + r.stderr[-3000:]
    return json.loads(out.read_text())


def test_keyed_poses_come_back_within_2cm(tmp_path, addon_zip, server):
    """SLERP in-betweens pass through the keys exactly, so this measures the add-on's pose
    conversion both ways (Blender bones <-> ninb joint rotations, axes, root, actions)."""
    rep = _blender(tmp_path, addon_zip, server, "--method", "slerp", "--samples", "2", "--no-exact")
    assert rep["operator"] == ["FINISHED"]
    assert len(rep["actions"]) == 2
    for name, a in rep["actions"].items():
        assert a["frame_range"] == [1.0, 61.0], name
        assert a["max_error_m"] < 0.02, (name, a)


def test_model_samples_hit_the_keyed_poses_with_exact_keys(tmp_path, addon_zip, server):
    """A model's samples miss keys by its own error (the tiny model's by far more than 2 cm);
    the add-on's default "Hit keys exactly" brings every keyed pose within 2 cm."""
    for sub in ("loose", "exact"):
        (tmp_path / sub).mkdir()
    loose = _blender(tmp_path / "loose", addon_zip, server, "--method", "img", "--samples", "1", "--no-exact")
    exact = _blender(tmp_path / "exact", addon_zip, server, "--method", "img", "--samples", "1")
    assert loose["operator"] == exact["operator"] == ["FINISHED"]
    assert max(a["max_error_m"] for a in loose["actions"].values()) > 0.02  # the check can fail
    assert all(a["max_error_m"] < 0.02 for a in exact["actions"].values()), exact["actions"]


def test_model_method_and_local_server(tmp_path, addon_zip, tiny_model_dir):
    """No server configured: the add-on starts `ninb serve` itself and stops it when disabled."""
    rep = _blender(tmp_path, addon_zip, "local", "--python", sys.executable, "--model", str(tiny_model_dir),
                   "--method", "img", "--samples", "1")
    assert rep["operator"] == ["FINISHED"] and len(rep["actions"]) == 1
    a = next(iter(rep["actions"].values()))
    assert a["frame_range"] == [1.0, 61.0] and a["fcurves"] > 0
    pid = rep["local_server_pid"]
    assert pid is not None and not Path(f"/proc/{pid}").exists()  # ended (and reaped) with the add-on
