"""`ninb serve` under hostile requests: strict option types, bounded numbers, keys documents in
the wrong units, a per-batch time budget, read timeouts on slow clients, a bounded SIGTERM, and
/health answering while the largest request the limits allow is sampled."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("fastapi", reason="the serve extra is not installed (pip install 'ninb[serve]')")
pytest.importorskip("httpx", reason="fastapi's TestClient needs httpx")

from model_fixtures import PYTHON_DIR, WALK, serving, walk_motion
import ninb
from ninb.serve import ServeConfig, create_app

LIMITS = dict(max_steps=1000, default_steps=2, max_samples=4, max_frames=128, max_queue=6, batch_window_ms=5.0,
              request_timeout_s=60.0, time_budget_s=1.0)


@pytest.fixture(scope="module")
def body():
    keys = ninb.Keyframes.from_motion(walk_motion(), [0, 30, 60])
    return {"keyframes": keys.to_dict(), "n_samples": 1, "steps": 2}


@pytest.fixture(scope="module")
def client(tiny_pipe, tiny_model_dir):
    app = create_app(ServeConfig(model=str(tiny_model_dir), **LIMITS), pipe=tiny_pipe)
    with serving(app) as c:
        yield c


def _refused(r, status, field, *words):
    assert r.status_code == status, r.text
    e = r.json()
    assert e["status"] == status and e["field"] == field, e
    for w in words:
        assert w in e["detail"], (w, e)
    return e


@pytest.mark.parametrize("change, field", [({"seed": True}, "seed"), ({"n_samples": "4"}, "n_samples"),
                                           ({"exact": "yes"}, "exact"), ({"steps": 2.0}, "steps"),
                                           ({"seed": 2**64}, "seed"), ({"seed": "7"}, "seed")])
def test_options_are_strict_not_coerced(client, body, change, field):
    _refused(client.post("/v1/inbetween", json={**body, **change}), 422, field)


@pytest.mark.parametrize("field, value", [("cfg", -1), ("cfg", 100.5), ("cfg", True), ("cfg", "1.5"), ("n_samples", 0),
                                          ("n_samples", 5000), ("n_samples", "4"), ("n_samples", True), ("seed", 2**64),
                                          ("seed", -1), ("seed", 3.0), ("exact", "yes"), ("exact", 1)])
def test_one_rule_for_api_service_and_cli(client, body, tiny_pipe, tiny_model_dir, tmp_path, capsys, field, value):
    """The same value is refused by InBetweener, the service and the CLI, in the same words."""
    from ninb.cli import main
    from ninb.errors import NinbValueError

    keys = ninb.Keyframes.from_json(body["keyframes"], skeleton=tiny_pipe.skeleton)
    with pytest.raises(NinbValueError) as e:
        tiny_pipe.inbetween(keys, length=61, method="slerp", **{field: value})
    api = str(e.value)
    assert api.startswith(f"{field}: expected "), api
    e = _refused(client.post("/v1/inbetween", json={**body, field: value}), 422, field)
    assert e["detail"] == api, (e, api)
    if isinstance(value, (bool, str, float)) or field == "exact":
        return  # the command line reads text (and --exact is a flag): its type rule is the parser's
    flag = {"n_samples": "--samples"}.get(field, "--" + field)
    rc = main(["inbetween", str(WALK), "--frames", "0,30", flag, str(value), "--model", str(tiny_model_dir),
               "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and f"argument {flag}: {api.split(': ', 1)[1]}" in err, (api, err)


def test_steps_bounds_agree(client, body, tiny_pipe):
    keys = ninb.Keyframes.from_json(body["keyframes"], skeleton=tiny_pipe.skeleton)
    for value in (0, -3, True, "2", 2.0):
        with pytest.raises(ninb.errors.NinbValueError, match="steps: expected an integer"):
            tiny_pipe.inbetween(keys, length=61, method="slerp", steps=value)
        _refused(client.post("/v1/inbetween", json={**body, "steps": value}), 422, "steps", "expected an integer")
    top = tiny_pipe.schedule.num_steps
    with pytest.raises(ninb.errors.NinbValueError, match=rf"in \[1, {top}\]"):
        tiny_pipe.inbetween(keys, length=61, method="slerp", steps=top + 1)
    _refused(client.post("/v1/inbetween", json={**body, "steps": top + 1}), 422, "steps", f"at most {top}")


def test_seed_range_is_the_apis(client, body):
    top = {**body, "seed": 2**64 - 1, "method": "slerp"}
    r = client.post("/v1/inbetween", json=top)
    assert r.status_code == 200 and r.json()["seed"] == 2**64 - 1, r.text
    _refused(client.post("/v1/inbetween", json={**top, "seed": 2**64}), 422, "seed",
             "expected an integer in [0, 18446744073709551615]")


def test_form_fields_are_checked_as_strictly_as_json(client, body):
    from ninb.io.bvh import save_bvh
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "w.bvh"
        save_bvh(walk_motion().slice(0, 61), p)
        data = p.read_bytes()
    ok = client.post("/v1/inbetween", files={"bvh": ("w.bvh", data)},
                     data={"frames": "0,30,60", "scale": "0.01", "n_samples": "2", "steps": "2", "seed": "5", "exact": "false"})
    assert ok.status_code == 200 and len(ok.json()["bvh"]) == 2, ok.text
    _refused(client.post("/v1/inbetween", files={"bvh": ("w.bvh", data)}, data={"frames": "0,30", "scale": "0.01", "exact": "yes"}),
             422, "exact")


def test_huge_integers_and_wrong_units_are_422(client, body):
    text = json.dumps(body).replace('"steps": 2', '"steps": ' + "7" * 4400)
    _refused(client.post("/v1/inbetween", content=text, headers={"content-type": "application/json"}), 422, "body",
             "4,400 digits")
    doc = json.loads(json.dumps(body))
    doc["keyframes"]["units"]["length"] = "cm"  # metre values labelled centimetres
    _refused(client.post("/v1/inbetween", json=doc), 422, "$.keyframes.units.length", "look like 'm'")


def test_time_budget_frees_the_sampler(client, body, tiny_pipe):
    """DNO at max_steps runs over the 1 s budget: a typed 422 soon after, and the next request is served."""
    keys = ninb.Keyframes.from_json(body["keyframes"], skeleton=tiny_pipe.skeleton)
    tiny_pipe.inbetween(keys, length=61, method="dno", steps=1)  # a process's first backward pass takes seconds
    t = time.monotonic()
    r = client.post("/v1/inbetween", json={**body, "method": "dno", "steps": 1000, "n_samples": 4})
    took = time.monotonic() - t
    _refused(r, 422, "time_budget_s", "budget of 1 s")
    assert took < 5.0, took
    assert client.post("/v1/inbetween", json=body).status_code == 200
    stats = client.get("/v1/model").json()["stats"]
    assert 1.0 <= stats["longest_batch_s"] < 3.0, stats


# --- a real server process ---------------------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _server(model_dir, *extra):
    import httpx

    port = _free_port()
    env = {**os.environ, "PYTHONPATH": str(PYTHON_DIR)}
    proc = subprocess.Popen([sys.executable, "-m", "ninb.cli", "serve", "--model", str(model_dir), "--port", str(port),
                             "--threads", "1", "--log-level", "info", *extra], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    t0 = time.monotonic()
    while True:
        assert proc.poll() is None, proc.stdout.read().decode()
        try:
            if httpx.get(url + "/health", timeout=1).status_code == 200:
                return proc, port, url
        except httpx.TransportError:
            pass
        assert time.monotonic() - t0 < 120, "server did not become ready"
        time.sleep(0.2)


def _stop(proc):
    if proc.poll() is None:
        proc.kill()
        proc.wait()
    proc.stdout.close()


def test_a_bad_model_folder_stops_serve_with_one_error_line(tiny_model_dir, tmp_path):
    import shutil

    d = tmp_path / "m"
    shutil.copytree(tiny_model_dir, d)
    weights = sorted((d / "tst").glob("*.safetensors"))[0]
    data = bytearray(weights.read_bytes())
    data[-3] ^= 0x01
    weights.write_bytes(bytes(data))
    env = {**os.environ, "PYTHONPATH": str(PYTHON_DIR)}
    r = subprocess.run([sys.executable, "-m", "ninb.cli", "serve", "--model", str(d), "--port", "0"], env=env,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.strip().splitlines() == [f"ninb: error: {weights}: checksum mismatch (corrupted or replaced weights)"]


def test_slow_clients_time_out_and_sigterm_exits_within_10s(tiny_model_dir):
    proc, port, url = _server(tiny_model_dir, "--read-timeout", "1.5")
    try:
        # what h11 cannot parse (garbage, an unfinished head over 64 KiB) gets the JSON error body
        for data in (b"GARBAGE\r\n\r\n", b"GET /health HTTP/1.1\r\nHost: x\r\nX-Big: " + b"a" * 100_000):
            with socket.create_connection(("127.0.0.1", port)) as bad:
                bad.sendall(data)
                bad.settimeout(10)
                answer = b""
                while not answer.endswith(b"}"):
                    part = bad.recv(4096)
                    if not part:
                        break
                    answer += part
            head, _, text = answer.partition(b"\r\n\r\n")
            assert head.startswith(b"HTTP/1.1 400") and json.loads(text)["field"] == "request", answer
        short_body = socket.create_connection(("127.0.0.1", port))
        short_body.sendall(b"POST /v1/inbetween HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                           b"Content-Length: 100\r\n\r\n" + b"{" * 50)
        half_head = socket.create_connection(("127.0.0.1", port))
        half_head.sendall(b"POST /v1/inbetween HTTP/1.1\r\nHost: x\r\nContent-")
        t = time.monotonic()
        short_body.settimeout(10)
        answer = b""
        while b"}" not in answer.partition(b"\r\n\r\n")[2]:
            part = short_body.recv(4096)
            if not part:
                break
            answer += part
        assert answer.startswith(b"HTTP/1.1 408") and b'"field":"body"' in answer, answer
        half_head.settimeout(10)
        assert half_head.recv(4096) == b""  # closed by the server
        assert time.monotonic() - t < 4.0
        short_body.close()
        half_head.close()

        # SIGTERM with a slow client connected (and one that never finishes its head)
        slow = socket.create_connection(("127.0.0.1", port))
        slow.sendall(b"POST /v1/inbetween HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: 100\r\n\r\n{")
        stuck = socket.create_connection(("127.0.0.1", port))
        stuck.sendall(b"GET /health HTTP/1.1\r\n")
        time.sleep(0.2)
        t = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(15)
        took = time.monotonic() - t
        out = proc.stdout.read().decode()
        assert rc == 0 and took < 10.0, (rc, took, out)
        assert "Traceback" not in out and "ClientDisconnect" not in out, out
        slow.close()
        stuck.close()
    finally:
        _stop(proc)


def test_health_answers_while_a_maximal_request_runs(tiny_model_dir, body):
    import httpx

    proc, port, url = _server(tiny_model_dir, "--max-samples", "16", "--max-steps", "1000", "--time-budget", "3")
    try:
        # the process's first backward pass (seconds of autograd set-up) was paid at warm-up, not
        # inside the first dno request's budget
        r = httpx.post(url + "/v1/inbetween", json={**body, "method": "dno", "steps": 1}, timeout=60)
        assert r.status_code == 200, r.text
        first = httpx.get(url + "/v1/model").json()["stats"]
        assert first["longest_batch_s"] < 1.5 and first["longest_batch"]["method"] == "dno", first
        big = {**body, "method": "dps", "steps": 1000, "n_samples": 16, "length": 128}
        res = []
        th = threading.Thread(target=lambda: res.append(httpx.post(url + "/v1/inbetween", json=big, timeout=60)))
        th.start()
        time.sleep(1.0)
        worst = 0.0
        while th.is_alive():
            t = time.monotonic()
            assert httpx.get(url + "/health", timeout=5).status_code == 200
            worst = max(worst, time.monotonic() - t)
            time.sleep(0.2)
        th.join()
        assert worst < 1.0, worst
        assert res and res[0].status_code in (200, 422), res[0].text
        stats = httpx.get(url + "/v1/model").json()["stats"]
        assert stats["longest_batch_s"] < 3.0 + 1.0, stats

        # SIGTERM at the default timeouts (a body may take read_timeout_s = 10 s, longer than the
        # 6 s shutdown wait): the body still arriving is given up with a 503 at once, no traceback
        slow = socket.create_connection(("127.0.0.1", port))
        slow.sendall(b"POST /v1/inbetween HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                     b"Content-Length: 100\r\n\r\n" + b"{" * 50)
        time.sleep(0.3)
        t = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(15)
        took = time.monotonic() - t
        out = proc.stdout.read().decode()
        slow.settimeout(5)
        answer = slow.recv(4096)
        slow.close()
        assert rc == 0 and took < 6.0 and "Traceback" not in out, (rc, took, out[-3000:])
        assert answer.startswith(b"HTTP/1.1 503") and b"shutting down" in answer, answer
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            proc.wait(15)
        _stop(proc)


def test_schema_fuzz_against_a_real_server(tiny_model_dir):
    """The short run of fuzz/serve_schema.py (schemathesis cases from /openapi.json and mutated
    requests, over HTTP): no 5xx or untyped 4xx, no sampling call past the time budget, /health
    under 1 s throughout, SIGTERM exits 0. ``python fuzz/serve_schema.py --requests 3000`` is
    the long run (docs/hardening.md)."""
    pytest.importorskip("schemathesis", reason="schema fuzzing needs schemathesis (the test extra)")
    script = Path(__file__).resolve().parents[1] / "fuzz" / "serve_schema.py"
    n = int(os.environ.get("NINB_SERVE_FUZZ", "100"))
    r = subprocess.run([sys.executable, str(script), "--model", str(tiny_model_dir), "--requests", str(n), "--seed", "0",
                        "--quiet", "--python-dir", str(PYTHON_DIR), "--", "--time-budget", "1", "--max-steps", "1000",
                        "--max-samples", "4", "--max-frames", "128"], capture_output=True, text=True, timeout=600)
    summary = json.loads(r.stdout)
    assert r.returncode == 0 and not summary["violations"], (r.returncode, summary, r.stderr[-2000:])
    assert summary["requests"] == n and summary["status"].get("200") and summary["status"].get("422"), summary
    assert summary["engine"]["longest_batch_s"] < 1.0 + 2.0 and summary["health"]["worst_s"] < 1.0, summary
