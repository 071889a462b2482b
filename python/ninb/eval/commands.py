"""CLI commands of the evaluation layer (registered by ``ninb.cli``)."""

from __future__ import annotations

import argparse


def register(sub: "argparse._SubParsersAction", train: "argparse._SubParsersAction") -> None:
    """Add ``eval``, ``report`` and ``train evaluator`` to the parsers."""
