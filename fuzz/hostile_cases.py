"""The hostile inputs of docs/hardening.md, each through the three surfaces: the API
(``ninb.InBetweener`` and friends), the CLI (``ninb inbetween``, run in-process) and the
service (``ninb serve``'s app in-process; the slow-client and SIGTERM cases against a real
server process). Prints one Markdown table: per case and surface, ``typed`` with the message
(a typed ninb error, CLI exit 2 with one ``ninb: error:`` line, or a JSON 4xx), ``ok`` where
the input is valid and must work, or ``FAIL`` with what happened.

    python fuzz/hostile_cases.py --model bandai-small --out /tmp/hostile.md
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import shutil
import signal
import socket
import sys
import tempfile
import time
import traceback
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("NINB_DATA", REPO.parent / "shared" / "data"))
WALK = DATA / "bandai" / "fixtures" / "dataset-2_walk_normal_003.bvh"

ROWS: List[Dict[str, str]] = []


def _short(text: str, n: int = 110) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= n else text[: n - 3] + "..."


def api(fn: Callable[[], Any], ok: bool = False) -> str:
    """``typed: message`` for a :class:`ninb.errors.NinbError`; ``ok`` if ``ok`` and no error."""
    from ninb.errors import NinbError

    try:
        out = fn()
    except NinbError as e:
        return "FAIL (refused a valid input): " + _short(e) if ok else f"typed ({type(e).__name__}): {_short(e)}"
    except Exception as e:  # noqa: BLE001
        return f"FAIL {type(e).__name__}: {_short(e)}"
    return f"ok{'' if out is None else ': ' + _short(out)}" if ok else f"FAIL (accepted): {_short(out)}"


def cli(argv: List[str], ok: bool = False) -> str:
    """``ninb`` in-process: exit 2 with one ``ninb`` error line, and no traceback."""
    from ninb.cli import main

    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            rc = main([str(a) for a in argv])
    except BaseException as e:  # noqa: BLE001
        return f"FAIL {type(e).__name__} escaped: {_short(e)}"
    text = err.getvalue()
    lines = [ln for ln in text.splitlines() if "error:" in ln]
    if "Traceback" in text:
        return "FAIL traceback: " + _short(text[-300:])
    if ok:
        return "ok" if rc == 0 else f"FAIL exit {rc}: {_short(text)}"
    if rc == 2 and len(lines) == 1 and lines[0].startswith("ninb"):
        return "typed (exit 2): " + _short(lines[0].split("error: ", 1)[1])
    return f"FAIL exit {rc}: {_short(text)}"


class Service:
    def __init__(self, pipe: Any, model: str) -> None:
        from fastapi.testclient import TestClient

        from ninb.serve import ServeConfig, create_app

        self.app = create_app(ServeConfig(model=model, time_budget_s=10.0, max_steps=1000), pipe=pipe)
        self.client = TestClient(self.app).__enter__()
        while self.client.get("/health").status_code != 200:
            time.sleep(0.1)

    def post(self, body: Any = None, ok: bool = False, content: Optional[bytes] = None, **kw: Any) -> str:
        t = time.monotonic()
        if content is not None:
            r = self.client.post("/v1/inbetween", content=content, headers={"content-type": "application/json"})
        elif body is not None:
            r = self.client.post("/v1/inbetween", json=body)
        else:
            r = self.client.post("/v1/inbetween", **kw)
        took = time.monotonic() - t
        if r.status_code >= 500:
            return f"FAIL {r.status_code}: {_short(r.text)}"
        if ok:
            return f"ok ({r.status_code}, {took:.1f} s)" if r.status_code == 200 else f"FAIL {r.status_code}: {_short(r.text)}"
        try:
            e = r.json()
            assert e["status"] == r.status_code and e["field"] and e["detail"] and 400 <= r.status_code < 500
        except Exception:  # noqa: BLE001
            return f"FAIL {r.status_code} (not a typed 4xx): {_short(r.text)}"
        return f"typed ({r.status_code} {e['field']}, {took:.1f} s): {_short(e['detail'])}"


def row(case: str, api_result: str = "-", cli_result: str = "-", service_result: str = "-") -> None:
    ROWS.append({"case": case, "API": api_result, "CLI": cli_result, "service": service_result})
    print(f"{case}\n  API: {api_result}\n  CLI: {cli_result}\n  service: {service_result}", file=sys.stderr, flush=True)


def run_cases(model: str, tmp: Path) -> None:
    import numpy as np

    import ninb
    from ninb.io.bvh import load_bvh, load_bvh_bytes

    pipe = ninb.InBetweener.from_pretrained(model)
    svc = Service(pipe, model)
    walk = load_bvh(WALK, scale=pipe.vae.file_scale)
    keys = ninb.Keyframes.from_motion(walk, [0, 30, 60])
    base = ["inbetween", "--model", model, "--method", "slerp", "--samples", "1", "--quiet"]
    out = lambda name: ["--out", tmp / name]  # noqa: E731
    body = {"keyframes": keys.to_dict(), "n_samples": 1, "steps": 4}

    def keys_file(name: str, text: Any) -> Path:
        p = tmp / name
        p.write_bytes(text if isinstance(text, bytes) else (text if isinstance(text, str) else json.dumps(text)).encode())
        return p

    # 1. units.length that does not match the values
    for label, doc in (("metres labelled cm", {**keys.to_dict(length_unit="m")}),
                       ("centimetres labelled m", {**keys.to_dict(length_unit="cm")})):
        doc["units"] = {**doc["units"], "length": "cm" if label.startswith("metres") else "m"}
        p = keys_file("units.json", doc)
        row(f"1. keys document, {label}", api(lambda: ninb.Keyframes.from_json(doc, skeleton=pipe.skeleton)),
            cli(base + ["--keys", p] + out("u")), svc.post({**body, "keyframes": doc}))

    # 2. dno / latent-opt with steps=1: bounded by steps
    for method in ("dno", "latent-opt"):
        t = time.monotonic()
        res = api(lambda: pipe.inbetween(keys, length=61, method=method, steps=1, seed=0) and None, ok=True)
        res += f" ({time.monotonic() - t:.1f} s)"
        t = time.monotonic()
        c = cli(["inbetween", WALK, "--frames", "0,30,60", "--scale", "0.01", "--model", model, "--method", method,
                 "--steps", "1", "--samples", "1", "--quiet"] + out(f"steps-{method}"), ok=True)
        row(f"2. method {method}, steps 1", res, c + f" ({time.monotonic() - t:.1f} s)",
            svc.post({**body, "method": method, "steps": 1}, ok=True))
    row("2. dno at max_steps (1000) over a 10 s budget", "-", "-",
        svc.post({**body, "method": "dno", "steps": 1000, "n_samples": 4}))

    # 3. a JSON integer of 4,400 digits
    huge = json.dumps(keys.to_dict()).replace('"frame": 0', '"frame": ' + "9" * 4400, 1)
    p = keys_file("huge.json", huge)
    row("3. 4,400-digit integer", api(lambda: ninb.Keyframes.from_json(huge)), cli(base + ["--keys", p] + out("h")),
        svc.post(content=json.dumps(body).replace('"steps": 4', '"seed": ' + "9" * 4400).encode()))

    # 5. --scale 1e300; a 0xff byte
    row("5. --scale 1e300", api(lambda: pipe.inbetween(ninb.Keyframes.from_motion(load_bvh(WALK, scale=1e300), [0, 30]),
                                                         length=31, method="slerp")),
        cli(["inbetween", WALK, "--frames", "0,30", "--scale", "1e300"] + base[1:] + out("s")),
        svc.post(files={"bvh": ("w.bvh", WALK.read_bytes())}, data={"frames": "0,30", "scale": "1e300"}))
    raw = keys.to_json().encode()
    bad = raw[:40] + b"\xff" + raw[40:]
    p = keys_file("ff.json", bad)
    row("5. keys file with a 0xff byte", api(lambda: ninb.Keyframes.from_json(p)), cli(base + ["--keys", p] + out("f")),
        svc.post(content=json.dumps(body).encode()[:60] + b"\xff" + json.dumps(body).encode()[60:]))

    # 6. the model folder
    from safetensors.torch import load_file, save_file

    from ninb.checkpoint import sha256_file

    def rehash(sub: Path) -> None:
        doc = json.loads((sub / "config.json").read_text())
        doc["files"] = {name: sha256_file(sub / name) for name in doc["files"]}
        (sub / "config.json").write_text(json.dumps(doc))

    src = Path(pipe.directory)
    for label, change in (("all-NaN DiT weights, checksums matching", "nan"), ("beta_end 2.0 in dit/config.json", "beta"),
                          ("a flipped byte in condmdi/", "condmdi"), ("a flipped byte in tst/", "tst")):
        d = tmp / f"model-{change}"
        shutil.copytree(src, d)
        if change == "nan":
            w = d / "dit" / "dit.safetensors"
            state = load_file(str(w))
            state = {k: (v.float() * float("nan") if v.is_floating_point() else v) for k, v in state.items()}
            save_file(state, str(w))
            rehash(d / "dit")
        elif change == "beta":
            doc = json.loads((d / "dit" / "config.json").read_text())
            doc["config"]["schedule"]["beta_end"] = 2.0
            (d / "dit" / "config.json").write_text(json.dumps(doc))
        else:
            w = sorted((d / change).glob("*.safetensors"))[0]
            data = bytearray(w.read_bytes())
            data[-3] ^= 0x01
            w.write_bytes(bytes(data))
        row(f"6. model folder: {label}", api(lambda: ninb.InBetweener.from_pretrained(d)),
            cli(["inbetween", WALK, "--frames", "0,30", "--scale", "0.01", "--model", d, "--method", "slerp", "--quiet"]
                + out(f"m-{change}")), serve_startup(d))

    # 7. the seed range and strict types
    top = 2**64 - 1
    row("7. seed 2**64 - 1 (valid)", api(lambda: pipe.inbetween(keys, length=61, method="slerp", seed=top) and None, ok=True),
        cli(["inbetween", WALK, "--frames", "0,30", "--scale", "0.01", "--seed", top] + base[1:] + out("seed"), ok=True),
        svc.post({**body, "method": "slerp", "seed": top}, ok=True))
    row("7. seed 2**64", api(lambda: pipe.inbetween(keys, length=61, method="slerp", seed=2**64)),
        cli(["inbetween", WALK, "--frames", "0,30", "--scale", "0.01", "--seed", 2**64] + base[1:] + out("seed2")),
        svc.post({**body, "seed": 2**64}))
    for field, value in (("seed", True), ("n_samples", "4"), ("exact", "yes"), ("cfg", -1), ("n_samples", 5000)):
        flag = {"n_samples": "--samples"}.get(field, "--" + field)
        c = "-" if isinstance(value, (bool, str)) else cli(["inbetween", WALK, "--frames", "0,30", "--scale", "0.01",
                                                            flag, value] + base[1:] + out("t"))
        row(f"7. {field}: {json.dumps(value)}", api(lambda: pipe.inbetween(keys, length=61, method="slerp", **{field: value})),
            c, svc.post({**body, field: value}))

    # 8. misleading messages
    far = ninb.Keyframes(keys.skeleton, keys.frames, keys.local_rot, keys.root_pos + [0.0, 0.0, 1e30], keys.fps, keys.scale)
    far_doc = far.to_dict()
    p = keys_file("far.json", far_doc)
    row("8. key root_pos 1e30", api(lambda: pipe.inbetween(far, length=61, method="img", steps=2)),
        cli(base + ["--keys", p, "--method", "img", "--steps", "2"] + out("far")), svc.post({**body, "keyframes": far_doc}))
    p = keys_file("empty.json", "")
    row('8. Keyframes.from_json("") / an empty keys file', api(lambda: ninb.Keyframes.from_json("")),
        cli(base + ["--keys", p] + out("e")), svc.post(content=b""))
    row("8. --frames -1,30", api(lambda: ninb.Keyframes.from_motion(walk, [-1, 30])),
        cli(["inbetween", WALK, "--frames", "-1,30"] + base[1:] + out("fr")),
        svc.post(files={"bvh": ("w.bvh", WALK.read_bytes())}, data={"frames": "-1,30", "scale": "0.01"}))
    slow = ninb.Keyframes(keys.skeleton, keys.frames, keys.local_rot, keys.root_pos, 30.0, keys.scale)
    slow.fps = 1e-300
    slow_doc = {**keys.to_dict(), "fps": 1e-300}
    p = keys_file("fps.json", slow_doc)
    row("8. fps 1e-300", api(lambda: pipe.inbetween(slow, length=61, method="slerp")), cli(base + ["--keys", p] + out("fps")),
        svc.post({**body, "keyframes": slow_doc}))
    row("8. frames=[[0, 30]]", api(lambda: ninb.Keyframes.from_motion(walk, [[0, 30]])), "-",
        svc.post({**body, "keyframes": {**keys.to_dict(), "keys": [{"frame": [0, 30]}]}}))

    # 9. duplicate joint names
    lines = WALK.read_text().splitlines()
    first = next(i for i, ln in enumerate(lines) if ln.strip().startswith("ROOT"))
    second = next(i for i, ln in enumerate(lines) if ln.strip().startswith("JOINT"))
    lines[second] = lines[second].replace(lines[second].split()[1], lines[first].split()[1])
    dup = "\n".join(lines).encode()
    (tmp / "dup.bvh").write_bytes(dup)
    row("9. duplicate joint names", api(lambda: load_bvh_bytes(dup, "dup.bvh")),
        cli(["inbetween", tmp / "dup.bvh", "--frames", "0,30", "--scale", "0.01"] + base[1:] + out("dup")),
        svc.post(files={"bvh": ("dup.bvh", dup)}, data={"frames": "0,30", "scale": "0.01"}))
    svc.client.__exit__(None, None, None)
    np.seterr(all="warn")


def serve_startup(model_dir: Path) -> str:
    """``ninb serve --model DIR`` with a broken folder: exit 2 and one error line, no traceback."""
    import subprocess

    env = {**os.environ, "PYTHONPATH": str(REPO / "python")}
    r = subprocess.run([sys.executable, "-m", "ninb.cli", "serve", "--model", str(model_dir), "--port", "0"],
                       env=env, capture_output=True, text=True, timeout=120)
    err = r.stderr
    lines = [ln for ln in err.splitlines() if "error:" in ln.lower()]
    if "Traceback" in err:
        return "FAIL traceback at startup: " + _short(err[-300:])
    if r.returncode != 0 and lines:
        return f"typed (exit {r.returncode} at startup): " + _short(lines[-1].split("rror: ", 1)[-1])
    return f"FAIL exit {r.returncode}: {_short(err[-300:])}"


def slow_clients(model: str) -> None:
    """Content-Length 100 then 50 bytes; unfinished headers; SIGTERM with both connected."""
    from serve_schema import start_server

    proc, url = start_server(model, ["--read-timeout", "2"])
    port = int(url.rsplit(":", 1)[1])
    try:
        a = socket.create_connection(("127.0.0.1", port))
        a.sendall(b"POST /v1/inbetween HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: 100\r\n\r\n"
                  + b"{" * 50)
        b = socket.create_connection(("127.0.0.1", port))
        b.sendall(b"POST /v1/inbetween HTTP/1.1\r\nHost: x\r\nContent-")
        t = time.monotonic()
        a.settimeout(15)
        answer = a.recv(4096)
        ta = time.monotonic() - t
        b.settimeout(15)
        closed = b.recv(4096) == b""
        tb = time.monotonic() - t
        status = answer.split(b"\r\n", 1)[0].decode(errors="replace")
        row("4. Content-Length 100, then 50 bytes (read timeout 2 s)", "-", "-",
            (f"typed ({status}, after {ta:.1f} s)" if b" 408 " in answer.split(b"\r\n", 1)[0] else f"FAIL: {status}"))
        row("4. unfinished headers (read timeout 2 s)", "-", "-",
            f"closed after {tb:.1f} s" if closed else "FAIL: still open")
        big = socket.create_connection(("127.0.0.1", port))
        big.sendall(b"GET /health HTTP/1.1\r\nHost: x\r\nX-Big: " + b"a" * 100_000)
        big.settimeout(15)
        head = big.recv(4096)
        big.close()
        status, _, text = head.partition(b"\r\n")
        typed = status.startswith(b"HTTP/1.1 400") and b'"field": "request"' in text
        row("4. an unfinished request head of 100 kB", "-", "-",
            f"typed ({status.decode()}, JSON)" if typed else "FAIL: " + _short(head.decode(errors="replace"), 160))
        slow = socket.create_connection(("127.0.0.1", port))
        slow.sendall(b"POST /v1/inbetween HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: 100\r\n\r\n{")
        stuck = socket.create_connection(("127.0.0.1", port))
        stuck.sendall(b"GET /health HTTP/1.1\r\n")
        time.sleep(0.3)
        t = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(30)
        took = time.monotonic() - t
        log = proc.stderr.read().decode()
        ok = rc == 0 and took < 10 and "Traceback" not in log
        row("4. SIGTERM with a slow client and unfinished headers connected", "-", "-",
            f"{'exit' if ok else 'FAIL: exit'} {rc} after {took:.1f} s" + ("" if "Traceback" not in log else ", traceback logged"))
        for s in (a, b, slow, stuck):
            s.close()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def main(argv: Optional[List[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default="bandai-small")
    ap.add_argument("--out", default=None, help="write the Markdown table here too")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        try:
            run_cases(a.model, Path(d))
        except Exception:  # noqa: BLE001
            traceback.print_exc()
            row("(the script stopped here)", "FAIL", "FAIL", "FAIL")
    slow_clients(a.model)
    lines = ["| case | API | CLI | service |", "|---|---|---|---|"]
    lines += [f"| {r['case']} | {r['API']} | {r['CLI']} | {r['service']} |".replace("\n", " ") for r in ROWS]
    table = "\n".join(lines)
    print(table)
    if a.out:
        Path(a.out).write_text(table + "\n")
    return 1 if any(v.startswith("FAIL") for r in ROWS for v in r.values()) else 0


if __name__ == "__main__":
    sys.exit(main())
