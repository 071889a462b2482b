"""What every benchmark does with its summary: print it as JSON, and write it to ``--json`` if given;
and the command line shared by the scripts that compare one or two standard-protocol runs."""

from __future__ import annotations

import argparse
import json
from typing import Optional


def emit(summary: dict, path: Optional[str]) -> None:
    print(json.dumps(summary, indent=1))
    if path:
        with open(path, "w") as f:
            json.dump(summary, f, indent=1)


def run_pair_parser(description: str) -> argparse.ArgumentParser:
    """The arguments of a one-or-two-run bootstrap script: the runs, ``--setting``, ``--method``,
    ``--draws``, ``--seed`` and ``--json`` (check them with :func:`parse_run_pair`)."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("runs", nargs="+", help="one or two standard-protocol shard folders (RUN.json.d)")
    ap.add_argument("--setting", required=True)
    ap.add_argument("--method", default="img")
    ap.add_argument("--draws", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    return ap


def parse_run_pair(ap: argparse.ArgumentParser) -> argparse.Namespace:
    a = ap.parse_args()
    if len(a.runs) > 2:
        ap.error("one or two runs")
    if a.draws < 1:
        ap.error("--draws: at least 1")
    return a
