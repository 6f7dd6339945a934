"""The run directory's logs: JSON lines per episode and per evaluation, and TensorBoard."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any


def _jsonable(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if hasattr(v, "item"):
        return _jsonable(v.item())
    return v


class JsonLines:
    """Append-only JSONL file; ``truncate(n)`` keeps the first n records (used by resume)."""

    def __init__(self, path: Path):
        self.path = path
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = self.path.open("a", encoding="utf-8")

    def write(self, record: dict[str, Any]) -> None:
        self._f.write(json.dumps({k: _jsonable(v) for k, v in record.items()}) + "\n")
        self._f.flush()

    def sync(self) -> None:
        self._f.flush()
        os.fsync(self._f.fileno())

    def count(self) -> int:
        self._f.flush()
        return len(read_jsonl(self.path))

    def truncate(self, n: int) -> None:
        """Keep the first ``n`` complete records; drops a torn last line from a killed run."""
        self._f.close()
        records = read_jsonl(self.path)[:n]
        tmp = self.path.with_suffix(".tmp")
        with tmp.open("w", encoding="utf-8") as f:
            for r in records:
                f.write(json.dumps(r) + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)
        self._f = self.path.open("a", encoding="utf-8")

    def close(self) -> None:
        self._f.close()


def read_jsonl(path: str | Path) -> list[dict[str, Any]]:
    """Records of a JSONL file; a torn final line (a killed writer) is ignored."""
    p = Path(path)
    if not p.exists():
        return []
    out = []
    for line in p.read_text(encoding="utf-8").splitlines():
        if not line.strip():
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            break
    return out


class Scalars:
    """TensorBoard scalars through tensorboardX (no TensorFlow), or nothing when disabled."""

    def __init__(self, logdir: Path | None, purge_step: int | None = None):
        self._w = None
        if logdir is not None:
            from tensorboardX import SummaryWriter

            self._w = SummaryWriter(str(logdir), purge_step=purge_step, flush_secs=10)

    def add(self, tag: str, value: Any, step: int) -> None:
        if self._w is not None and value is not None:
            v = float(value)
            if math.isfinite(v):
                self._w.add_scalar(tag, v, step)

    def close(self) -> None:
        if self._w is not None:
            self._w.close()
