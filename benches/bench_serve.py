"""Loopback load on ``ninb serve``: throughput and latency at 1, 4 and 16 clients vs one request
at a time, RSS over 500 requests, and a SIGTERM during load.

    python benches/bench_serve.py --model bandai-small --steps 10 --rounds 3 --out /tmp/bench_serve.json

Every phase is capped in requests and in seconds (``--seq-requests``, ``--per-client``,
``--rss-requests``, ``--seconds``); the levels alternate in ``--rounds`` rounds. The server is a
subprocess (``python -m ninb.cli serve``) on a free loopback port; each client is a thread with its
own HTTP connection. Requests carry no seed, so the server may batch them (seeded requests are
merged only when the pipeline takes per-set seeds). Prints one Markdown table and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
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


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise RuntimeError("no VmRSS")


class Server:
    def __init__(self, model: str, threads: int, extra: List[str]) -> None:
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        env = {**os.environ, "PYTHONPATH": str(REPO / "python")}
        self.proc = subprocess.Popen([sys.executable, "-m", "ninb.cli", "serve", "--model", model, "--port", str(self.port),
                                      "--threads", str(threads), "--log-level", "warning", *extra],
                                     env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        t = time.monotonic()
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited: {self.proc.stderr.read().decode()[-2000:]}")
            try:
                if httpx.get(self.url + "/health", timeout=2).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            if time.monotonic() - t > 300:
                raise RuntimeError("server not ready after 300 s")
            time.sleep(0.2)

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        return self.proc.wait(120)


def _body(model_info: Dict[str, Any], steps: int, method: str) -> Dict[str, Any]:
    import ninb
    from ninb.io.bvh import load_bvh

    m = load_bvh(FIXTURE, scale=model_info["file_scale"])
    keys = ninb.Keyframes.from_motion(m, [0, 30, 60])
    return {"keyframes": keys.to_dict(), "length": 61, "n_samples": 1, "steps": steps, "method": method}


def _load(url: str, body: Dict[str, Any], clients: int, requests: int, seconds: float,
          fresh_connections: bool = False) -> Dict[str, Any]:
    """``clients`` threads send ``body`` until ``requests`` are answered or ``seconds`` pass."""
    lat: List[float] = []
    codes: Dict[str, int] = {}
    lock = threading.Lock()
    left = [requests]
    deadline = time.monotonic() + seconds
    payload = json.dumps(body).encode()

    def client() -> None:
        c = None if fresh_connections else httpx.Client(timeout=300)
        while True:
            with lock:
                if left[0] <= 0 or time.monotonic() > deadline:
                    break
                left[0] -= 1
            t = time.monotonic()
            try:
                if c is None:
                    with httpx.Client(timeout=300, headers={"connection": "close"}) as one:
                        r = one.post(url + "/v1/inbetween", content=payload, headers={"content-type": "application/json"})
                else:
                    r = c.post(url + "/v1/inbetween", content=payload, headers={"content-type": "application/json"})
                key = str(r.status_code)
            except httpx.ConnectError:
                key = "refused"
            except httpx.TransportError as e:
                key = f"lost:{type(e).__name__}"
            dt = time.monotonic() - t
            with lock:
                codes[key] = codes.get(key, 0) + 1
                if key == "200":
                    lat.append(dt)
        if c is not None:
            c.close()

    t0 = time.monotonic()
    threads = [threading.Thread(target=client) for _ in range(clients)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    wall = time.monotonic() - t0
    lat.sort()

    def pct(p: float) -> Optional[float]:
        return lat[min(len(lat) - 1, int(round(p * (len(lat) - 1))))] if lat else None

    return {"clients": clients, "answered": len(lat), "codes": codes, "wall_s": wall,
            "throughput_rps": len(lat) / wall if wall else 0.0, "p50_s": pct(0.5), "p99_s": pct(0.99),
            "mean_s": statistics.fmean(lat) if lat else None, "latencies": lat}


def main(argv: Optional[List[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default="bandai-small")
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--method", default="img")
    ap.add_argument("--rounds", type=int, default=3, help="rounds of sequential, 1, 4 and 16 clients")
    ap.add_argument("--seq-requests", type=int, default=6, help="requests one at a time per round")
    ap.add_argument("--per-client", type=int, default=3, help="requests per client per level and round")
    ap.add_argument("--seconds", type=float, default=120.0, help="time cap per phase")
    ap.add_argument("--rss-requests", type=int, default=500)
    ap.add_argument("--rss-steps", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2, help="torch threads of the server")
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    a = ap.parse_args(argv)

    res: Dict[str, Any] = {"args": vars(a), "cpus": os.cpu_count()}
    srv = Server(a.model, a.threads, ["--max-batch-rows", "64", "--max-queue", "256"])
    try:
        info = httpx.get(srv.url + "/v1/model").json()
        body = _body(info, a.steps, a.method)
        _load(srv.url, body, 1, 3, a.seconds)  # warm the path
        # rounds alternate the levels so that load from other processes on a shared machine
        # hits them alike; ratios are taken within a round, latencies pooled over rounds
        res["rounds"] = []
        for _ in range(a.rounds):
            rnd = {"sequential": _load(srv.url, body, 1, a.seq_requests, a.seconds, fresh_connections=True)}
            for c in (1, 4, 16):
                rnd[str(c)] = _load(srv.url, body, c, max(c * a.per_client, a.seq_requests), a.seconds)
            res["rounds"].append(rnd)
        res["batching"] = httpx.get(srv.url + "/v1/model").json()["stats"]

        cheap = {**body, "steps": a.rss_steps}
        _load(srv.url, cheap, 8, 50, a.seconds)
        before = _rss_kib(srv.proc.pid)
        r = _load(srv.url, cheap, 8, a.rss_requests, max(a.seconds, 600))
        after = _rss_kib(srv.proc.pid)
        r.pop("latencies")
        res["rss"] = {"before_kib": before, "after_kib": after, "growth": (after - before) / before, "load": r}
    finally:
        res["exit_after_load"] = srv.stop()

    # SIGTERM while 8 clients (a new connection per request) keep sending
    srv = Server(a.model, a.threads, ["--max-queue", "256"])
    out: Dict[str, Any] = {}
    th = threading.Thread(target=lambda: out.update(_load(srv.url, body, 8, 10**6, 20.0, fresh_connections=True)))
    th.start()
    time.sleep(3.0)
    srv.proc.send_signal(signal.SIGTERM)
    rc = srv.proc.wait(180)
    th.join()
    lost = sum(v for k, v in out["codes"].items() if k.startswith("lost") or k.startswith("5"))
    res["sigterm"] = {"exit_code": rc, "codes": out["codes"], "lost": lost}

    def pooled(level):
        lat = sorted(x for rnd in res["rounds"] for x in rnd[level]["latencies"])
        return lat[len(lat) // 2], lat[min(len(lat) - 1, int(round(0.99 * (len(lat) - 1))))], len(lat)

    print(f"model {a.model}, method {a.method}, steps {a.steps}, {os.cpu_count()} CPUs, server torch threads {a.threads}, "
          f"{a.rounds} rounds")
    print("| clients | answered | throughput (req/s), per round | vs sequential, per round (median) | vs 1 keep-alive client (median) | p50 (s) | p99 (s) | p99/p50 |")
    print("|---|---|---|---|---|---|---|---|")
    summary = {}
    for level in ("sequential", "1", "4", "16"):
        thr = [rnd[level]["throughput_rps"] for rnd in res["rounds"]]
        ratio = sorted(rnd[level]["throughput_rps"] / rnd["sequential"]["throughput_rps"] for rnd in res["rounds"])
        p50, p99, n = pooled(level)
        med = ratio[len(ratio) // 2]
        r1 = sorted(rnd[level]["throughput_rps"] / rnd["1"]["throughput_rps"] for rnd in res["rounds"])
        summary[level] = {"throughput_rps": thr, "ratio_median": med, "ratio_vs_1_client_median": r1[len(r1) // 2],
                          "p50_s": p50, "p99_s": p99, "answered": n}
        print(f"| {level} | {n} | {', '.join(f'{x:.2f}' for x in thr)} | {', '.join(f'{x:.2f}' for x in ratio)} "
              f"(**{med:.2f}x**) | {r1[len(r1) // 2]:.2f}x | {p50:.3f} | {p99:.3f} | {p99 / p50:.2f} |")
    res["summary"] = summary
    rss = res["rss"]
    print(f"RSS before {rss['before_kib'] / 1024:.1f} MiB, after {rss['load']['answered']} requests "
          f"{rss['after_kib'] / 1024:.1f} MiB: {100 * rss['growth']:+.2f} % (codes {rss['load']['codes']})")
    print(f"batching stats {res['batching']}")
    print(f"SIGTERM during load: exit {rc}, outcomes {out['codes']}, lost {lost}")
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
