"""Schema-driven fuzzing of ``ninb serve`` over HTTP: schemathesis cases from the server's own
``/openapi.json`` (valid and invalid by the schema) and mutations of a valid request, sent to a
real ``ninb serve`` process on a free loopback port.

    python fuzz/serve_schema.py --requests 3000 --model bandai-small --out /tmp/fuzz_serve.json

Checked on every answer: no 5xx and no dropped connection; a 4xx carries the JSON error body
(``status``, ``field``, ``detail``). Checked for the run: no sampling call ran longer than the
server's time budget plus ``--slack`` seconds (its ``stats.longest_batch_s``), and ``/health``
answered within ``--health-max`` seconds throughout (a thread polls it every 0.2 s). The server
then gets SIGTERM and must exit 0 within 10 s. Prints a summary (JSON) and exits 1 on any
violation; the first offending request of each kind is kept in the summary.

Options after ``--`` go to ``ninb serve`` (defaults: ``--time-budget 2 --max-samples 8
--max-steps 100 --max-frames 128``).
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Dict, List, Optional

import httpx

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("NINB_DATA", REPO.parent / "shared" / "data"))
FIXTURE = DATA / "bandai" / "fixtures" / "dataset-2_walk_normal_003.bvh"
#: stands for an integer of 5,000 digits in a mutated request (Python refuses to print one)
HUGE = "<5000 digits>"
DEFAULT_SERVE_ARGS = ["--time-budget", "2", "--max-samples", "8", "--max-steps", "100", "--max-frames", "128"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(model: str, serve_args: List[str], python_dir: Optional[str] = None) -> tuple:
    """``(process, base url)`` of a ``ninb serve`` that answers /health."""
    port = _free_port()
    env = {**os.environ, "PYTHONPATH": python_dir or str(REPO / "python"), "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "ninb.cli", "serve", "--model", model, "--port", str(port),
                             "--threads", "1", "--log-level", "warning", *serve_args],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    url = f"http://127.0.0.1:{port}"
    t = time.monotonic()
    while True:
        if proc.poll() is not None:
            raise RuntimeError(f"server exited: {proc.stderr.read().decode()[-2000:]}")
        try:
            if httpx.get(url + "/health", timeout=2).status_code == 200:
                return proc, url
        except httpx.TransportError:
            pass
        if time.monotonic() - t > 300:
            proc.kill()
            raise RuntimeError("server not ready after 300 s")
        time.sleep(0.2)


def valid_body(model_info: Dict[str, Any]) -> Dict[str, Any]:
    """Three keys of a fixture walk, two samples: a request the server samples."""
    import ninb
    from ninb.io.bvh import load_bvh

    m = load_bvh(FIXTURE, scale=model_info["file_scale"])
    keys = ninb.Keyframes.from_motion(m, [0, 20, 40])
    return {"keyframes": keys.to_dict(), "length": 41, "n_samples": 2, "steps": 2}


_EXTREME = [0, -1, -0.0, 1e308, -1e308, 5e-324, 2**63, 2**64, -(2**64), 10**300, HUGE, "4", "", "x" * 300, True,
            False, None, [], {}, [[0, 30]], {"a": None}]


def _paths(doc: Any, prefix: tuple = ()):
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc[:3]):
            yield from _paths(v, prefix + (i,))


def _random_json(rng, depth: int = 0) -> Any:
    k = rng.randrange(8 if depth < 2 else 6)
    return [lambda: rng.choice(_EXTREME), lambda: rng.randint(-10**6, 10**6), lambda: rng.uniform(-1e6, 1e6),
            lambda: rng.choice(["", "m", "cm", "img", "Hips", "\u0000", "é"]), lambda: rng.random() < 0.5,
            lambda: None, lambda: [_random_json(rng, depth + 1) for _ in range(rng.randrange(4))],
            lambda: {rng.choice(["a", "frame", "rotations", "root"]): _random_json(rng, depth + 1)}][k]()


def mutate(rng, body: Dict[str, Any], methods: List[str], paths: List[tuple]) -> Dict[str, Any]:
    """A valid request with random options (each within the server's limits three times in four,
    else out of range, of another type or extreme) and, one time in two, 1 to 3 of its leaves
    replaced by random JSON or removed."""
    def mostly(valid, wide):
        return valid() if rng.random() < 0.75 else (wide() if rng.random() < 0.6 else rng.choice(_EXTREME))

    options = {
        "n_samples": lambda: mostly(lambda: rng.randint(1, 8), lambda: rng.randint(-2, 20)),
        "steps": lambda: mostly(lambda: rng.randint(1, 100), lambda: rng.randint(-1, 1000)),
        "length": lambda: mostly(lambda: rng.randint(41, 128), lambda: rng.randint(-5, 300)),
        "method": lambda: mostly(lambda: rng.choice(methods), lambda: rng.choice(["x", "", "IMG"])),
        "cfg": lambda: mostly(lambda: rng.uniform(0, 3), lambda: rng.uniform(-200, 200)),
        "seed": lambda: mostly(lambda: rng.randrange(2**64), lambda: rng.randint(-3, 2**65)),
        "format": lambda: mostly(lambda: rng.choice(["json", "bvh"]), lambda: rng.choice(["xml", ""])),
        "exact": lambda: mostly(lambda: rng.random() < 0.5, lambda: "yes"),
        "cleanup": lambda: mostly(lambda: rng.choice(["feet", None]), lambda: "x"),
    }
    b = copy.deepcopy(body)
    for name, draw in options.items():
        if rng.random() < 0.5:
            b[name] = draw()
    if rng.random() < 0.5:
        for _ in range(rng.randint(1, 3)):
            p = rng.choice(paths)
            node = b
            try:
                for k in p[:-1]:
                    node = node[k]
                if rng.random() < 0.3 and isinstance(node, dict):
                    node.pop(p[-1], None)
                else:
                    node[p[-1]] = _random_json(rng)
            except (KeyError, IndexError, TypeError):
                pass
    return b


class HealthPoller(threading.Thread):
    """GET /health every 0.2 s on its own connection; records the slowest answer and any failure."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url, self.worst, self.polls, self.failures = url, 0.0, 0, []
        self.done = threading.Event()

    def run(self) -> None:
        with httpx.Client(timeout=10) as c:
            while not self.done.is_set():
                t = time.monotonic()
                try:
                    code = c.get(self.url + "/health").status_code
                    if code != 200:
                        self.failures.append(f"status {code}")
                except httpx.TransportError as e:
                    self.failures.append(f"{type(e).__name__}")
                self.worst = max(self.worst, time.monotonic() - t)
                self.polls += 1
                self.done.wait(0.2)


def fuzz(url: str, n: int, seed: Optional[int] = None, log=None) -> Dict[str, Any]:
    """``n`` requests against the server at ``url``; a summary with status counts and violations."""
    import schemathesis
    from hypothesis import HealthCheck, Phase, given, settings
    from hypothesis import strategies as st
    from schemathesis import GenerationMode  # noqa: E402

    info = httpx.get(url + "/v1/model", timeout=30).json()
    spec = schemathesis.openapi.from_dict(httpx.get(url + "/openapi.json", timeout=30).json())
    ops = [spec["/v1/inbetween"]["POST"], spec["/v1/jobs"]["POST"], spec["/v1/jobs/{job_id}"]["GET"],
           spec["/v1/jobs/{job_id}"]["DELETE"], spec["/v1/model"]["GET"], spec["/health"]["GET"]]
    cases = st.one_of(*[op.as_strategy(mode) for op in ops for mode in GenerationMode])
    body = valid_body(info)
    seen: Dict[str, int] = {}
    fields: Dict[str, int] = {}
    examples: Dict[str, Any] = {}
    bad: Dict[str, Any] = {}
    slowest = {"s": 0.0, "status": None}
    client = httpx.Client(base_url=url, timeout=120)
    t0 = time.monotonic()

    def record(kind: str, what: Any) -> None:
        bad.setdefault(kind, {"count": 0, "first": what})
        bad[kind]["count"] += 1

    import random

    rng = random.Random(seed)
    paths = [p for p in _paths(body) if p]

    def send(kind: str, x: Any) -> None:
        t = time.monotonic()
        try:
            if kind == "case":
                kw = x.as_transport_kwargs(base_url=url)
                kw = {k: v for k, v in kw.items() if k in ("method", "url", "headers", "params", "json", "files", "data")
                      and v is not None}
                if "files" in kw:  # the upload as a file part, the other fields as form fields
                    kw["headers"] = {k: v for k, v in kw["headers"].items() if k.lower() != "content-type"}
                    files, data = [], {}
                    for name, part in kw["files"]:
                        fname, content = (part[0], part[1]) if isinstance(part, tuple) else (None, part)
                        if isinstance(content, bytes):
                            files.append((name, (fname or name, content)))
                        else:
                            data[name] = content if isinstance(content, str) else json.dumps(content)
                    kw["files"], kw["data"] = files or None, data
                    kw = {k: v for k, v in kw.items() if v is not None}
                r = client.request(**kw)
                shown = {"method": kw.get("method"), "url": kw.get("url"), "body": x.body if x.body is not None else None}
            else:
                route, doc = x
                text = json.dumps(doc).replace(json.dumps(HUGE), "9" * 5000)
                r = client.post(route, content=text, headers={"content-type": "application/json"})
                shown = {"url": route, "body": doc}
        except httpx.TransportError as e:
            record("transport", {"error": f"{type(e).__name__}: {e}"})
            seen["lost"] = seen.get("lost", 0) + 1
            return
        dt = time.monotonic() - t
        if dt > slowest["s"]:
            slowest.update(s=round(dt, 3), status=r.status_code)
        seen[str(r.status_code)] = seen.get(str(r.status_code), 0) + 1
        if r.status_code >= 500:
            record("5xx", {"status": r.status_code, "text": r.text[:500], "request": repr(shown)[:2000]})
        elif r.status_code >= 400:
            try:
                e = r.json()
                ok = e["status"] == r.status_code and e["field"] and e["detail"]
            except (ValueError, KeyError, TypeError):
                ok = False
            if ok:
                key = f"{r.status_code} {e['field']}"
                fields[key] = fields.get(key, 0) + 1
                examples.setdefault(key, {"detail": e["detail"][:200], "request": repr(shown)[:300]})
            else:
                record("untyped 4xx", {"status": r.status_code, "text": r.text[:500], "request": repr(shown)[:2000]})
        done = sum(seen.values())
        if log and done % 250 == 0:
            log(f"{done} requests in {time.monotonic() - t0:.0f} s: {dict(sorted(seen.items()))}")

    @settings(max_examples=max(1, n // 2), deadline=None, database=None, derandomize=seed is not None,
              suppress_health_check=list(HealthCheck), phases=[Phase.generate])
    @given(cases)
    def one(case: Any) -> None:  # each schema case, then one mutated valid request
        send("case", case)
        send("body", ("/v1/jobs" if rng.random() < 0.2 else "/v1/inbetween", mutate(rng, body, info["methods"], paths)))

    one()
    client.close()
    stats = httpx.get(url + "/v1/model", timeout=30).json()
    return {"requests": sum(seen.values()), "seconds": round(time.monotonic() - t0, 1), "status": dict(sorted(seen.items())),
            "violations": bad, "refused": dict(sorted(fields.items(), key=lambda kv: -kv[1])[:25]),
            "examples": examples,
            "slowest_request": slowest, "engine": stats["stats"], "limits": stats["limits"]}


def main(argv: Optional[List[str]] = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    serve_args = DEFAULT_SERVE_ARGS
    if "--" in argv:
        k = argv.index("--")
        argv, serve_args = argv[:k], argv[k + 1:]
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default="bandai-small", help="shipped model name or model folder")
    ap.add_argument("--requests", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=None, help="derandomised generation (the same requests each run)")
    ap.add_argument("--slack", type=float, default=3.0, help="seconds a sampling call may run past the time budget "
                    "(it stops at its next step)")
    ap.add_argument("--health-max", type=float, default=1.0, help="slowest /health answer allowed (seconds)")
    ap.add_argument("--out", default=None, help="write the summary JSON here too")
    ap.add_argument("--python-dir", default=None, help="PYTHONPATH of the server (default: this checkout's python/)")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    log = None if a.quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))
    proc, url = start_server(a.model, serve_args, a.python_dir)
    poller = HealthPoller(url)
    try:
        poller.start()
        summary = fuzz(url, a.requests, a.seed, log)
    finally:
        poller.done.set()
        poller.join(15)
        t = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        try:
            rc = proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            rc = "killed after 10 s"
        exit_s = time.monotonic() - t
        err = proc.stderr.read().decode()
    budget = summary["limits"]["time_budget_s"]
    summary.update(health={"polls": poller.polls, "worst_s": round(poller.worst, 3), "failures": poller.failures[:5]},
                   sigterm={"exit": rc, "seconds": round(exit_s, 2)}, server_tracebacks=err.count("Traceback"))
    v = summary["violations"]
    if summary["engine"]["longest_batch_s"] > budget + a.slack:
        v["time budget"] = {"longest_batch_s": summary["engine"]["longest_batch_s"], "budget_s": budget}
    if poller.worst > a.health_max or poller.failures:
        v["health"] = summary["health"]
    if rc != 0:
        v["sigterm"] = summary["sigterm"]
    if summary["server_tracebacks"]:
        v["server log"] = err[-3000:]
    text = json.dumps(summary, indent=1, default=str)
    print(text)
    if a.out:
        Path(a.out).write_text(text)
    return 1 if v else 0


if __name__ == "__main__":
    sys.exit(main())
