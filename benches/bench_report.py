"""What every benchmark does with its summary: print it as JSON, and write it to ``--json`` if given."""

from __future__ import annotations

import json
from typing import Optional


def emit(summary: dict, path: Optional[str]) -> None:
    print(json.dumps(summary, indent=1))
    if path:
        with open(path, "w") as f:
            json.dump(summary, f, indent=1)
