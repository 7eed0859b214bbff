"""The one way tools and benchmarks write a result: indented JSON, newline-terminated, parent folders made."""

from __future__ import annotations

import json
from pathlib import Path


def write_json(path: Path, result) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2) + "\n")
    return path
