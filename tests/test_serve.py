"""`ninb serve`: routes, batching, limits, API key, jobs, fuzzing, graceful SIGTERM (tiny model)."""

import copy
import functools
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

pytest.importorskip("fastapi", reason="the serve extra is not installed (pip install 'ninb[serve]')")
pytest.importorskip("httpx", reason="fastapi's TestClient needs httpx")

from model_fixtures import PYTHON_DIR, WALK, walk_motion

from fastapi.testclient import TestClient

import ninb
from ninb.errors import NinbValueError
from ninb.pipeline import DEFAULT_CFG
from ninb.serve import ServeConfig, create_app
from ninb.serve.schemas import InbetweenRequest, Options

LIMITS = dict(max_steps=8, default_steps=2, max_samples=4, max_frames=128, max_queue=6, max_body_bytes=1024 * 1024,
              batch_window_ms=20.0, request_timeout_s=60.0, time_budget_s=10.0)


class Gated:
    """The real pipeline, with a gate the worker waits on before each sampling call (to line
    requests up in the queue deterministically)."""

    def __init__(self, pipe):
        self._pipe = pipe
        self.gate = threading.Event()
        self.gate.set()
        self.calls = 0

    def __getattr__(self, name):
        return getattr(self._pipe, name)

    def _wrap(self, fn):
        @functools.wraps(fn)
        def call(*a, **k):
            self.gate.wait(30)
            self.calls += 1
            return fn(*a, **k)

        return call

    @property
    def inbetween_batch(self):
        return self._wrap(self._pipe.inbetween_batch)

    @property
    def inbetween(self):
        return self._wrap(self._pipe.inbetween)


def _wait_ready(client, timeout=60.0):
    t = time.monotonic()
    while time.monotonic() - t < timeout:
        r = client.get("/health")
        if r.status_code == 200:
            return
        assert r.status_code == 503 and r.json()["status"] == "loading"
        time.sleep(0.05)
    raise AssertionError("server never became ready")


@pytest.fixture(scope="module")
def keys():
    return ninb.Keyframes.from_motion(walk_motion(), [0, 30, 60])


@pytest.fixture(scope="module")
def body(keys):
    return {"keyframes": keys.to_dict(), "n_samples": 1, "steps": 2}


@pytest.fixture(scope="module")
def served(tiny_pipe, tiny_model_dir):
    gated = Gated(tiny_pipe)
    app = create_app(ServeConfig(model=str(tiny_model_dir), **LIMITS), pipe=gated)
    with TestClient(app) as c:
        _wait_ready(c)
        yield c, gated, app.state.engine


@pytest.fixture
def client(served):
    c, gated, engine = served
    gated.gate.set()
    return c


def _wait_queued(engine, n, timeout=10.0):
    t = time.monotonic()
    while engine.queued() < n:
        assert time.monotonic() - t < timeout, f"queue holds {engine.queued()}, expected {n}"
        time.sleep(0.01)


def _job_done(c, jid, timeout=60.0):
    t = time.monotonic()
    while time.monotonic() - t < timeout:
        s = c.get(f"/v1/jobs/{jid}").json()
        if s["status"] in ("done", "failed", "cancelled"):
            return s
        time.sleep(0.02)
    raise AssertionError(f"job {jid} not finished")


def test_health_and_model(client, tiny_pipe):
    assert client.get("/health").json() == {"status": "ready"}
    m = client.get("/v1/model").json()
    assert m["skeleton"]["joints"] == tiny_pipe.skeleton.names
    assert m["fps"] == tiny_pipe.fps and m["window"] == tiny_pipe.window
    assert m["limits"]["max_samples"] == LIMITS["max_samples"] and m["limits"]["max_body_bytes"] == LIMITS["max_body_bytes"]
    assert "img" in m["methods"] and "api_key" not in m["limits"]
    assert m["default_cfg"] == {k: tiny_pipe.default_cfg(k) for k in m["methods"]}
    assert client.get("/v1/schema/keyframes").json()["title"].startswith("ninb keyframes")
    spec = client.get("/openapi.json").json()
    assert "multipart/form-data" in spec["paths"]["/v1/inbetween"]["post"]["requestBody"]["content"]


def test_inbetween_json_answer_keeps_skeleton_units_fps(client, body, keys):
    r = client.post("/v1/inbetween", json={**body, "n_samples": 2, "length": 70, "seed": 3})
    assert r.status_code == 200, r.text
    docs = r.json()["motions"]
    assert len(docs) == 2
    for d in docs:
        m = ninb.Keyframes.from_json(d)
        assert len(m) == 70 and m.fps == keys.fps and m.skeleton.names == keys.skeleton.names
    # the same seed gives the same motions; units and rotation form follow the request
    again = client.post("/v1/inbetween", json={**body, "n_samples": 2, "length": 70, "seed": 3}).json()["motions"]
    assert again == docs
    # no cfg in the request: the model's scale for the method, and the answer says which
    assert r.json()["cfg"] == DEFAULT_CFG
    other = client.post("/v1/inbetween", json={**body, "n_samples": 2, "length": 70, "seed": 3, "cfg": 0.5}).json()
    assert other["cfg"] == 0.5 and other["motions"] != docs
    cm = json.loads(keys.to_json(rotation="euler", length_unit="cm"))
    d = client.post("/v1/inbetween", json={**body, "keyframes": cm, "seed": 3, "length": 70}).json()["motions"][0]
    assert d["units"] == {"length": "cm", "rotation": "euler"}
    m_cm = ninb.Keyframes.from_json(d)
    assert np.allclose(m_cm.root_pos, ninb.Keyframes.from_json(docs[0]).root_pos, atol=1e-4)


def test_bvh_upload_answers_bvh_in_the_files_units(client):
    from ninb.io.bvh import load_bvh, load_bvh_bytes

    data = WALK.read_bytes()
    r = client.post("/v1/inbetween", files={"bvh": ("walk.bvh", data)}, data={"frames": "0,20,50", "n_samples": "2", "scale": "0.01"})
    assert r.status_code == 200, r.text
    texts = r.json()["bvh"]
    assert len(texts) == 2
    src = load_bvh(WALK, scale=0.01)
    out = load_bvh_bytes(texts[0].encode(), "out.bvh", scale=0.01)
    assert out.skeleton.names == src.skeleton.names and out.n_frames == 51
    assert abs(out.fps - src.fps) < 1e-3
    assert np.allclose(out.skeleton.offsets, src.skeleton.offsets, atol=1e-6)  # centimetre file, same numbers
    bad = client.post("/v1/inbetween", files={"bvh": ("x.bvh", b"HIERARCHY\nROOT")}, data={"frames": "0,5"})
    assert bad.status_code == 422 and bad.json()["field"] == "bvh"
    nof = client.post("/v1/inbetween", files={"bvh": ("walk.bvh", data)}, data={"frames": "0,x"})
    assert nof.status_code == 422 and nof.json()["field"] == "frames"
    far = client.post("/v1/inbetween", files={"bvh": ("walk.bvh", data)}, data={"frames": "0,99999"})
    assert far.status_code == 422 and far.json()["field"] == "frames"


@pytest.mark.parametrize("change, status, field", [
    ({"n_samples": 5}, 422, "n_samples"),
    ({"steps": 9}, 422, "steps"),
    ({"length": 129}, 422, "length"),
    ({"length": 10}, 422, "length"),
    ({"method": "magic"}, 422, "method"),
    ({"cfg": "x"}, 422, "cfg"),
    ({"seed": -1}, 422, "seed"),
    ({"unknown": 1}, 422, "unknown"),
    ({"cleanup": "hands"}, 422, "cleanup"),
    ({"keyframes": "/etc/passwd"}, 422, "keyframes"),  # a string is never taken as a path to open
])
def test_bad_options_are_422_naming_the_field(client, body, change, status, field):
    r = client.post("/v1/inbetween", json={**body, **change})
    assert r.status_code == status, r.text
    assert r.json()["field"] == field


def test_bad_keyframes_name_the_json_path(client, body):
    b = copy.deepcopy(body)
    b["keyframes"]["keys"][2]["rotations"]["Hips"] = [0, 0, 1]
    r = client.post("/v1/inbetween", json=b)
    assert r.status_code == 422 and r.json()["field"] == "$.keyframes.keys[2].rotations.Hips"
    b = copy.deepcopy(body)
    b["keyframes"]["skeleton"]["joints"][0] = "Root"
    assert client.post("/v1/inbetween", json=b).json()["field"] == "$.keyframes.skeleton.joints"
    b = copy.deepcopy(body)
    k = b["keyframes"]["keys"][1]
    b["keyframes"]["keys"][1] = {"frame": k["frame"], "joints": ["Hips"], "rotations": {"Hips": k["rotations"]["Hips"]}}
    r = client.post("/v1/inbetween", json=b)
    assert r.status_code == 422 and "joint_mask" in r.json()["detail"]  # partial keys: refused, not ignored


def test_exact_and_cleanup_are_served(client, body, keys):
    """Both post-processes reach the pipeline: each changes the served motion, and ``exact``
    puts the keyed poses on their frames."""
    assert client.get("/v1/model").json()["supports"]["exact"] is True
    plain = _poses(client.post("/v1/inbetween", json={**body, "seed": 4}).json()["motions"])
    for name, value in (("exact", True), ("cleanup", "feet")):
        r = client.post("/v1/inbetween", json={**body, "seed": 4, name: value})
        assert r.status_code == 200, r.text
        got = _poses(r.json()["motions"])
        assert np.abs(got - plain).max() > 1e-4, name
        if name == "exact":
            dots = np.abs((got[0][keys.frames] * keys.local_rot).sum(-1))
            assert dots.min() > 1 - 1e-5


def test_body_and_content_type_limits(client, body):
    big = b"{" + b" " * (LIMITS["max_body_bytes"] + 10) + b"}"
    r = client.post("/v1/inbetween", content=big, headers={"content-type": "application/json"})
    assert r.status_code == 413 and r.json()["field"] == "body"

    def chunks():  # no content-length: the cap holds on the bytes actually read
        for _ in range(200):
            yield b" " * 8192

    r = client.post("/v1/inbetween", content=chunks(), headers={"content-type": "application/json"})
    assert r.status_code == 413
    r = client.post("/v1/inbetween", content=b"{}", headers={"content-type": "text/plain"})
    assert r.status_code == 415 and r.json()["field"] == "content-type"
    r = client.post("/v1/inbetween", content=b'{"keyframes": NaN}', headers={"content-type": "application/json"})
    assert r.status_code == 422 and r.json()["field"] == "body"
    r = client.post("/v1/inbetween", content=b"[" * 100000, headers={"content-type": "application/json"})
    assert r.status_code == 422


def test_queue_cap_is_429(served, body):
    c, gated, engine = served
    gated.gate.clear()
    try:
        ids = [c.post("/v1/jobs", json=body).json()["id"]]
        time.sleep(0.2)  # the worker has taken the first one and waits at the gate
        for _ in range(LIMITS["max_queue"]):
            r = c.post("/v1/jobs", json={**body, "steps": 1})
            assert r.status_code == 202
            ids.append(r.json()["id"])
        r = c.post("/v1/jobs", json=body)
        assert r.status_code == 429 and r.json()["field"] == "queue" and r.headers["retry-after"]
        r = c.post("/v1/inbetween", json=body)
        assert r.status_code == 429
    finally:
        gated.gate.set()
    assert all(_job_done(c, j)["status"] == "done" for j in ids)


def test_dynamic_batching_merges_concurrent_requests(served, body):
    c, gated, engine = served
    gated.gate.clear()
    try:
        blocker = c.post("/v1/jobs", json={**body, "steps": 1}).json()["id"]
        time.sleep(0.2)
        before = dict(engine.stats)
        results = [None] * 4

        def post(i):
            results[i] = c.post("/v1/inbetween", json={**body, "n_samples": 1 + i % 2})

        threads = [threading.Thread(target=post, args=(i,)) for i in range(4)]
        for t in threads:
            t.start()
        other = c.post("/v1/jobs", json={**body, "steps": 3}).json()["id"]  # different steps: its own batch
        _wait_queued(engine, 5)
    finally:
        gated.gate.set()
    for t in threads:
        t.join(60)
    assert all(r.status_code == 200 for r in results), [r.text for r in results]
    assert [r.json()["batched_with"] for r in results] == [4, 4, 4, 4]
    assert [len(r.json()["motions"]) for r in results] == [1, 2, 1, 2]
    assert _job_done(c, other)["result"]["batched_with"] == 1
    _job_done(c, blocker)
    assert engine.stats["merged_batches"] == before["merged_batches"] + 1
    assert engine.stats["rows"] - before["rows"] == 1 + 6 + 1  # blocker, the merged batch, the steps=3 job


def _poses(docs):
    return np.stack([ninb.Keyframes.from_json(d).local_rot for d in docs])


def test_seeded_requests_reproducible_whatever_the_batch(served, body):
    c, gated, engine = served
    alone = c.post("/v1/inbetween", json={**body, "seed": 11, "n_samples": 2}).json()["motions"]
    gated.gate.clear()
    try:
        c.post("/v1/jobs", json={**body, "steps": 1})
        time.sleep(0.2)
        ids = [c.post("/v1/jobs", json={**body, "seed": s, "n_samples": 2}).json()["id"] for s in (11, 12, None)]
        _wait_queued(engine, 3)
    finally:
        gated.gate.set()
    res = [_job_done(c, j)["result"] for j in ids]
    # one seed per set: seeded requests share a batch, each as if alone
    assert [r["batched_with"] for r in res] == [3, 3, 3]  # the seedless one joins with a fresh seed
    got = _poses(res[0]["motions"])
    assert np.allclose(got, _poses(alone), atol=1e-4)  # same noise; CPU kernels may round differently
    assert not np.allclose(got, _poses(res[1]["motions"]), atol=1e-3)


def test_jobs_progress_cancel_and_dropped_rows(served, body):
    c, gated, engine = served
    assert c.get("/v1/jobs/nope").status_code == 404
    gated.gate.clear()
    try:
        first = c.post("/v1/jobs", json={**body, "steps": 1}).json()["id"]
        deadline = time.monotonic() + 30  # the worker picks it up and waits at the gate (slow on a busy machine)
        while c.get(f"/v1/jobs/{first}").json()["status"] != "running" and time.monotonic() < deadline:
            time.sleep(0.05)
        ids = [c.post("/v1/jobs", json={**body, "n_samples": 2}).json()["id"] for _ in range(3)]
        st = c.get(f"/v1/jobs/{ids[0]}").json()
        assert st["status"] == "queued" and st["progress"] == 0.0
        assert c.get(f"/v1/jobs/{first}").json()["status"] == "running"
        dropped = engine.stats["dropped_rows"]
        assert c.delete(f"/v1/jobs/{ids[1]}").json()["status"] == "cancelled"
        assert c.get(f"/v1/jobs/{ids[1]}").status_code == 404
    finally:
        gated.gate.set()
    done = [_job_done(c, j) for j in (ids[0], ids[2])]
    assert [d["result"]["batched_with"] for d in done] == [2, 2]
    assert engine.stats["dropped_rows"] == dropped + 2
    assert done[0]["progress"] == 1.0 and len(done[0]["result"]["motions"]) == 2


def test_api_key(tiny_pipe, tiny_model_dir, body):
    with pytest.raises(NinbValueError, match="API key"):
        ServeConfig(host="0.0.0.0")
    ServeConfig(host="0.0.0.0", api_key="k")
    app = create_app(ServeConfig(model=str(tiny_model_dir), api_key="s3cret", **LIMITS), pipe=tiny_pipe)
    with TestClient(app) as c:
        _wait_ready(c)  # /health needs no key
        assert c.get("/v1/model").status_code == 401
        assert c.get("/v1/model", headers={"Authorization": "Bearer wrong"}).status_code == 401
        assert c.get("/v1/model", headers={"X-API-Key": "s3cret!"}).status_code == 401
        assert c.post("/v1/inbetween", json=body).json()["field"] == "api_key"
        assert c.get("/v1/model", headers={"Authorization": "Bearer s3cret"}).status_code == 200
        assert c.post("/v1/inbetween", json=body, headers={"X-API-Key": "s3cret"}).status_code == 200


def test_health_waits_for_warm_model_and_request_timeout_is_429(tiny_pipe, tiny_model_dir, body):
    gated = Gated(tiny_pipe)
    gated.gate.clear()  # the warm-up sampling call waits here
    app = create_app(ServeConfig(model=str(tiny_model_dir), **{**LIMITS, "request_timeout_s": 0.5}), pipe=gated)
    with TestClient(app) as c:
        try:
            time.sleep(0.2)
            r = c.get("/health")
            assert r.status_code == 503 and r.json()["status"] == "loading"
        finally:
            gated.gate.set()
        _wait_ready(c)
        gated.gate.clear()
        try:
            c.post("/v1/jobs", json=body)  # holds the worker
            time.sleep(0.2)
            r = c.post("/v1/inbetween", json=body)
            assert r.status_code == 429 and r.json()["field"] == "request_timeout_s"
        finally:
            gated.gate.set()
        t = time.monotonic()
        while app.state.engine.stats["dropped_rows"] < 1:  # the timed-out request left the queue
            assert time.monotonic() - t < 30
            time.sleep(0.05)


# --- schema-driven fuzzing ------------------------------------------------------------------------
def _mutations(body):
    """Valid requests with 0 to 3 leaves replaced by random JSON or removed, and random options."""
    from hypothesis import strategies as st

    leaf = st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8),
                        lambda x: st.lists(x, max_size=4) | st.dictionaries(st.text(max_size=6), x, max_size=3),
                        max_leaves=6)

    def paths(doc, prefix=()):
        yield prefix
        if isinstance(doc, dict):
            for k, v in doc.items():
                yield from paths(v, prefix + (k,))
        elif isinstance(doc, list):
            for i, v in enumerate(doc[:3]):
                yield from paths(v, prefix + (i,))

    all_paths = [p for p in paths(body) if p]
    option = st.fixed_dictionaries({}, optional={
        "n_samples": st.integers(-2, 6), "steps": st.integers(-1, 10), "length": st.integers(-5, 200),
        "method": st.sampled_from(["img", "slerp", "dps", "none", "dno", "latent-opt", "condmdi", "tst", "x"]), "cfg": st.floats(allow_nan=False),
        "seed": st.integers(-3, 2**64), "format": st.sampled_from(["json", "bvh", "xml"]),
        "exact": st.booleans(), "cleanup": st.sampled_from(["feet", None, "x"])})

    @st.composite
    def mutated(draw):
        b = copy.deepcopy(body)
        b.update(draw(option))
        for _ in range(draw(st.integers(0, 3))):
            p = draw(st.sampled_from(all_paths))
            node = b
            try:
                for k in p[:-1]:
                    node = node[k]
                if draw(st.booleans()) and isinstance(node, dict):
                    node.pop(p[-1], None)
                else:
                    node[p[-1]] = draw(leaf)
            except (KeyError, IndexError, TypeError):
                pass
        return b

    return mutated()


def _send(client, case):
    """Send a schemathesis case through the TestClient (which runs the app's lifespan)."""
    kw = case.as_transport_kwargs(base_url="http://testserver")
    kw = {k: v for k, v in kw.items() if k in ("method", "url", "headers", "params", "json", "files", "data", "content")
          and v is not None}
    if "files" in kw:
        kw["headers"] = {k: v for k, v in kw["headers"].items() if k.lower() != "content-type"}
        files = []
        for name, part in kw["files"]:
            fname, content = (part[0], part[1]) if isinstance(part, tuple) else (None, part)
            if not isinstance(content, (bytes, str)):
                content = json.dumps(content)
            files.append((name, (fname or name, content.encode() if isinstance(content, str) else content)))
        kw["files"] = files
    return client.request(**kw)


def fuzz(client, body, n, seed=None):
    """``n`` requests: schema-generated ones (schemathesis, from /openapi.json) and mutations of
    a valid request; returns {status: count}. Raises on any 5xx or a 4xx without a typed body."""
    schemathesis = pytest.importorskip("schemathesis", reason="schema fuzzing needs schemathesis (pip install schemathesis)")
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    spec = schemathesis.openapi.from_dict(client.get("/openapi.json").json())
    ops = [spec["/v1/inbetween"]["POST"], spec["/v1/jobs"]["POST"], spec["/v1/jobs/{job_id}"]["GET"],
           spec["/v1/jobs/{job_id}"]["DELETE"], spec["/v1/model"]["GET"]]
    generated = st.one_of(*[op.as_strategy() for op in ops])
    small = copy.deepcopy(body)
    small["keyframes"]["keys"] = small["keyframes"]["keys"][:2]
    seen: dict = {}

    @settings(max_examples=n, deadline=None, database=None, derandomize=seed is not None,
              suppress_health_check=list(HealthCheck))
    @given(st.one_of(generated.map(lambda c: ("case", c)), _mutations(small).map(lambda b: ("body", b))))
    def run(item):
        kind, x = item
        if kind == "case":
            r = _send(client, x)
        else:
            r = client.post("/v1/inbetween", content=json.dumps(x), headers={"content-type": "application/json"})
        assert r.status_code < 500, (r.status_code, r.text[:500], x if kind == "body" else x.body)
        seen[r.status_code] = seen.get(r.status_code, 0) + 1
        if r.status_code >= 400:
            e = r.json()
            assert e["field"] and e["detail"] and e["status"] == r.status_code, e

    run()
    return seen


def test_fuzzed_requests_never_5xx(served, body):
    """~100 requests in CI; ``NINB_SERVE_FUZZ=3000 pytest tests/test_serve.py -k fuzz -s`` for the long run.
    No answer is a 5xx, and no sampling call held the worker past the time budget (one step of slack)."""
    client, gated, engine = served
    gated.gate.set()
    n = int(os.environ.get("NINB_SERVE_FUZZ", "100"))
    t = time.monotonic()
    seen = fuzz(client, body, n)
    print(f"\nfuzzed requests: {sum(seen.values())} in {time.monotonic() - t:.0f} s, status counts "
          f"{dict(sorted(seen.items()))}, engine stats {engine.stats}")
    assert seen.get(200, 0) > 0 and seen.get(422, 0) > 0, seen  # both valid and invalid inputs were reached
    assert engine.stats["longest_batch_s"] < LIMITS["time_budget_s"] + 1.0, engine.stats


# --- a real server process: graceful SIGTERM --------------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start_server(model_dir):
    import httpx

    port = _free_port()
    env = {**os.environ, "PYTHONPATH": str(PYTHON_DIR)}
    proc = subprocess.Popen([sys.executable, "-m", "ninb.cli", "serve", "--model", str(model_dir), "--port", str(port),
                             "--threads", "1", "--max-steps", "100", "--log-level", "warning"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    t0 = time.monotonic()
    while True:
        assert proc.poll() is None, proc.stdout.read().decode()
        try:
            if httpx.get(url + "/health", timeout=1).status_code == 200:
                return proc, url
        except httpx.TransportError:
            pass
        assert time.monotonic() - t0 < 120, "server did not become ready"
        time.sleep(0.2)


def test_disconnect_drops_rows_then_sigterm_finishes_in_flight_and_exits_0(tiny_model_dir, body):
    import httpx

    proc, url = _start_server(tiny_model_dir)
    # in flight while the second client gives up 0.6 s later: 4 rows x 100 DPS steps took 0.87 s
    # on an AVX512 host, too close (the test failed there once); 16 rows take about four times as long
    slow = {**body, "n_samples": 16, "steps": 100, "method": "dps"}
    try:
        # a client that gives up while its request waits behind a slow one: its rows are dropped
        held = threading.Thread(target=lambda: httpx.post(url + "/v1/inbetween", json=slow, timeout=120))
        held.start()
        time.sleep(0.3)
        with pytest.raises(httpx.TimeoutException):
            httpx.post(url + "/v1/inbetween", json={**body, "n_samples": 3}, timeout=0.3)
        held.join(120)
        stats = httpx.get(url + "/v1/model").json()["stats"]
        assert stats["dropped_rows"] >= 3, stats

        results = []
        t = threading.Thread(target=lambda: results.append(httpx.post(url + "/v1/inbetween", json=slow, timeout=120)))
        t.start()
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        t.join(120)
        rc = proc.wait(60)
        out = proc.stdout.read().decode()
        assert results and results[0].status_code == 200, (results, out)
        assert len(results[0].json()["motions"]) == slow["n_samples"]
        assert rc == 0, out
        with pytest.raises(httpx.TransportError):
            httpx.get(url + "/health", timeout=1)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
