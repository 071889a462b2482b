"""The layer contracts of pyproject.toml hold (``lint-imports``, also run by CI before pytest):
each layer imports only the layers below it, and every top-level module sits in a layer."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.skipif(shutil.which("lint-imports") is None, reason="import-linter is not installed (the test extra has it)")
def test_layer_contracts_are_kept():
    proc = subprocess.run(["lint-imports", "--config", str(REPO / "pyproject.toml")], cwd=REPO,
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    assert "0 broken" in proc.stdout


def _cycles(edges):
    """The strongly connected components of more than one node (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in list(edges):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycle_between_top_level_modules():
    """Siblings of one layer may import each other by the contracts; they must not do it both ways
    (imports for type checkers only do not count, as in the contracts)."""
    grimp = pytest.importorskip("grimp", reason="import-linter's graph library is not installed")
    graph = grimp.build_graph("ninb", include_external_packages=False, exclude_type_checking_imports=True)

    def top(m):
        return ".".join(m.split(".")[:2])

    edges = {}
    for m in graph.modules:
        for i in graph.find_modules_directly_imported_by(m):
            a, b = top(m), top(i)
            if a != b and "ninb" not in (a, b):  # the package façade imports everything, lazily
                edges.setdefault(a, set()).add(b)
    assert _cycles(edges) == []
    assert _cycles({"a": {"b"}, "b": {"a"}}) == [["a", "b"]]  # the check itself finds a cycle
