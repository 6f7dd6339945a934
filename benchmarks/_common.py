"""What every benchmark script shares: writing its figures as JSON."""

from __future__ import annotations

import json
from pathlib import Path


def write_json(path: str | Path, res: dict) -> None:
    """Write ``res`` to ``path`` (parents created) and say where."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {out}")
