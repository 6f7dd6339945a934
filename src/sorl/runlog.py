"""The run directory's logs: JSON lines per episode and per evaluation, a CSV table, TensorBoard."""

from __future__ import annotations

import csv
import io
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
        self._w: Any = None
        # Opened on the first scalar: a resumed run with nothing left to do must not leave an
        # empty event file behind.
        self._logdir, self._purge_step = logdir, purge_step

    def add(self, tag: str, value: Any, step: int) -> None:
        if self._logdir is None or value is None:
            return
        v = float(value)
        if not math.isfinite(v):
            return
        if self._w is None:
            from tensorboardX import SummaryWriter

            self._w = SummaryWriter(str(self._logdir), purge_step=self._purge_step, flush_secs=10)
        self._w.add_scalar(tag, v, step)

    def close(self) -> None:
        if self._w is not None:
            self._w.close()


class CsvLog:
    """``progress.csv``: one row per episode with fixed columns (as SB3's CSV output), for
    spreadsheets and pandas; ``truncate(n)`` keeps the first n rows (used by resume)."""

    def __init__(self, path: Path, columns: tuple[str, ...]):
        self.path, self.columns = path, columns
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = self.path.open("a", encoding="utf-8", newline="")
        self._w = csv.writer(self._f, lineterminator="\n")

    def _row(self, record: dict[str, Any]) -> list[Any]:
        out = []
        for c in self.columns:
            v = _jsonable(record.get(c))
            out.append("" if v is None else v)
        return out

    def write(self, record: dict[str, Any]) -> None:
        self._w.writerow(self._row(record))
        self._f.flush()

    def sync(self) -> None:
        self._f.flush()
        os.fsync(self._f.fileno())

    def truncate(self, n: int) -> None:
        """Keep the header and the first ``n`` complete rows (a torn last row is dropped)."""
        self._f.close()
        text = self.path.read_text(encoding="utf-8") if self.path.exists() else ""
        lines = text.splitlines(keepends=True)
        header = ",".join(self.columns) + "\n"
        rows = [r for r in lines[1 : 1 + n] if r.endswith("\n")]
        buf = io.StringIO()
        buf.write(header)
        if lines and lines[0] != header:
            # written with other columns (an earlier sorl): each row under its own names
            old = csv.DictReader(io.StringIO(lines[0] + "".join(rows)))
            w = csv.writer(buf, lineterminator="\n")
            w.writerows([row.get(c) or "" for c in self.columns] for row in old)
        else:
            buf.writelines(rows)
        tmp = self.path.with_suffix(".tmp")
        with tmp.open("w", encoding="utf-8", newline="") as f:
            f.write(buf.getvalue())
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)
        self._f = self.path.open("a", encoding="utf-8", newline="")
        self._w = csv.writer(self._f, lineterminator="\n")

    def close(self) -> None:
        self._f.close()
