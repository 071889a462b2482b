"""Which results change with torch's intra-op thread count (1 against 2): the evidence behind the
default thread policy (docs/reproducibility.md).

    PYTHONPATH=python .venv/bin/python benches/thread_bits.py gemm [--json F]
    PYTHONPATH=python .venv/bin/python benches/thread_bits.py requests BVH [--long] [--steps 6] [--json F]

``gemm``: float32 ``addmm``/``mm``/``linear`` products of M rows by K = 320 into N columns, each computed on
one and on two threads; lists the (M, N) whose bits differ. Run it with ``MKL_CBWR=AUTO,STRICT`` (MKL's
conditional numerical reproducibility) set in the environment to see what that mode changes.

``requests``: default ``inbetween`` calls on keys taken from BVH (4 samples; 128 frames with 4 keys, 100
frames with 6 keys, CFG-only with 2 keys, and with ``--long`` a 270-frame chained request), every aten
operator computed on two threads and then on one (a ``TorchDispatchMode``; the one-thread result goes on,
so the call follows the default's path). Lists the operators, with their input shapes, whose outputs
differ. Operators that mutate an input, draw random numbers or return uninitialised memory are run once.
"""

from __future__ import annotations

import argparse
import collections
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_report import emit  # noqa: E402

os.environ.setdefault("NINB_THREADS", "1")  # the policy never moves the count itself here

import torch  # noqa: E402

ROWS = list(range(1, 20)) + [24, 32, 64, 128, 512]
COLUMNS = [1, 3, 7, 13, 16, 26, 120, 128, 320]
RUN_ONCE = ("rand", "normal", "bernoulli", "uniform", "multinomial", "exponential", "poisson", "empty")


def gemm_table() -> dict:
    torch.manual_seed(0)
    differ = []
    for n in COLUMNS:
        for m in ROWS:
            a, b, c = torch.randn(m, 320), torch.randn(320, n), torch.randn(n)
            out = {}
            for t in (1, 2):
                torch.set_num_threads(t)
                out[t] = (torch.addmm(c, a, b), a @ b, torch.nn.functional.linear(a, b.t().contiguous(), c))
            if not all(torch.equal(x, y) for x, y in zip(out[1], out[2])):
                differ.append([m, n])
    return {"rows": ROWS, "columns": COLUMNS, "differ": differ, "n_differ": len(differ),
            "n_shapes": len(ROWS) * len(COLUMNS)}


def request_spy(bvh: str, long: bool, steps: int) -> dict:
    from torch.utils._python_dispatch import TorchDispatchMode
    from torch.utils._pytree import tree_flatten

    import ninb

    differ: collections.Counter = collections.Counter()
    worst: dict = {}
    calls = [0]

    class TwoThenOne(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            kwargs = kwargs or {}
            name = str(func)
            if func._schema.is_mutable or any(word in name for word in RUN_ONCE):
                return func(*args, **kwargs)
            calls[0] += 1
            saved = torch.get_num_threads()
            torch.set_num_threads(2)
            two = func(*args, **kwargs)
            torch.set_num_threads(1)
            one = func(*args, **kwargs)
            torch.set_num_threads(saved)
            shapes = tuple(tuple(x.shape) for x in tree_flatten((args, kwargs))[0] if isinstance(x, torch.Tensor))
            for x, y in zip(tree_flatten(one)[0], tree_flatten(two)[0]):
                if isinstance(x, torch.Tensor) and x.is_floating_point() and not torch.equal(x, y):
                    key = f"{name} {shapes}"
                    differ[key] += 1
                    worst[key] = max(worst.get(key, 0.0), (x - y).abs().max().item())
            return one

    pipe = ninb.InBetweener.from_pretrained("bandai-small")
    motion = ninb.load_bvh(bvh, scale=0.01)
    requests = [([0, 40, 80, 127], 128, "img"), ([5, 17, 33, 50, 70, 90], 100, "img"), ([0, 127], 128, "none")]
    if long:
        requests.append(([10, 150, 260], 270, "img"))
    with TwoThenOne():
        for frames, length, method in requests:
            keys = ninb.Keyframes.from_motion(motion, frames=frames)
            pipe.inbetween(keys, length=length, n_samples=4, method=method, steps=steps, seed=0)
    return {"bvh": bvh, "requests": [list(map(str, r)) for r in requests], "steps": steps,
            "operator_calls_compared": calls[0],
            "differ": [{"op": k, "calls": v, "max_abs": worst[k]} for k, v in differ.most_common()]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["gemm", "requests"])
    ap.add_argument("bvh", nargs="?", help="requests: a BVH file (centimetres) to take keys from")
    ap.add_argument("--long", action="store_true", help="requests: add a 270-frame chained request (BVH >= 261 frames)")
    ap.add_argument("--steps", type=int, default=6)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    if a.what == "requests" and not a.bvh:
        ap.error("requests needs a BVH file")
    out = gemm_table() if a.what == "gemm" else request_spy(a.bvh, a.long, a.steps)
    out["MKL_CBWR"] = os.environ.get("MKL_CBWR")
    out["torch"] = torch.__version__
    emit(out, a.json)


if __name__ == "__main__":
    main()
