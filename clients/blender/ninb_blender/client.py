"""A small HTTP client for ``ninb serve`` (standard library only: Blender ships no requests),
and starting a local server when none is configured."""

import atexit
import json
import os
import shutil
import socket
import subprocess
import time
import urllib.error
import urllib.request

_LOCAL = {"proc": None, "url": None}


class ServiceError(Exception):
    """The service could not be reached or refused the request (message from the server)."""


def _request(method, url, body=None, api_key="", timeout=600.0):
    data = None if body is None else json.dumps(body).encode("utf-8")
    headers = {"Content-Type": "application/json"} if data is not None else {}
    if api_key:
        headers["Authorization"] = "Bearer " + api_key
    req = urllib.request.Request(url, data=data, method=method, headers=headers)
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return json.loads(r.read().decode("utf-8"))
    except urllib.error.HTTPError as e:
        try:
            detail = json.loads(e.read().decode("utf-8")).get("detail", "")
        except Exception:  # noqa: BLE001  (an answer that is not ours)
            detail = ""
        raise ServiceError("ninb serve answered %d: %s" % (e.code, detail or e.reason)) from None
    except (urllib.error.URLError, OSError) as e:
        raise ServiceError("cannot reach ninb serve at %s (%s)" % (url, getattr(e, "reason", e))) from None


def get(url, path, api_key=""):
    return _request("GET", url.rstrip("/") + path, api_key=api_key, timeout=30.0)


def post(url, path, body, api_key="", timeout=600.0):
    return _request("POST", url.rstrip("/") + path, body, api_key=api_key, timeout=timeout)


def wait_ready(url, api_key="", timeout=180.0, proc=None):
    t = time.monotonic()
    last = ""
    while time.monotonic() - t < timeout:
        if proc is not None and proc.poll() is not None:
            raise ServiceError("the local ninb serve exited with status %s" % proc.returncode)
        try:
            if get(url, "/health", api_key).get("status") == "ready":
                return
        except ServiceError as e:
            last = str(e)
        time.sleep(0.3)
    raise ServiceError("ninb serve at %s not ready after %.0f s (%s)" % (url, timeout, last))


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def local_server(python, model):
    """URL of a local ``ninb serve`` started by this add-on (started once per Blender session)."""
    proc = _LOCAL["proc"]
    if proc is not None and proc.poll() is None:
        return _LOCAL["url"]
    exe = python or os.environ.get("NINB_PYTHON") or shutil.which("python3") or "python3"
    port = _free_port()
    cmd = [exe, "-m", "ninb.cli", "serve", "--model", model or "bandai-small", "--port", str(port),
           "--log-level", "warning"]
    try:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    except OSError as e:
        raise ServiceError("cannot start %s (%s); set the add-on's Python to one with ninb[serve]" % (exe, e)) from None
    url = "http://127.0.0.1:%d" % port
    _LOCAL.update(proc=proc, url=url)
    try:
        wait_ready(url, proc=proc)
    except ServiceError:
        stop_local_server()
        raise
    return url


def stop_local_server():
    proc = _LOCAL["proc"]
    if proc is not None and proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
    _LOCAL.update(proc=None, url=None)


atexit.register(stop_local_server)  # a server this add-on started ends with Blender
