"""Compare a replayed run's first N training episodes, and the evaluations made during them, with
a committed run's, field by field (wall times aside).

    python docs/results/confirm/verify_replay.py COMMITTED_RUN_DIR REPLAY_RUN_DIR N
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any


def rows(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def main(committed: Path, replay: Path, n: int) -> int:
    ok = True
    # episodes.jsonl counts episodes from 0; an evaluation's "episode" is the episodes done
    for name, keep in (("episodes.jsonl", lambda r: r["episode"] < n),
                       ("evals.jsonl", lambda r: r["episode"] <= n)):
        a = [r for r in rows(committed / name) if keep(r)]
        b = [r for r in rows(replay / name) if keep(r)]
        keys = sorted(set(a[0]) - {"wall_s"}) if a else []
        same = sum(all(x.get(k) == y.get(k) for k in keys) for x, y in zip(a, b, strict=False))
        print(f"{name}: {len(a)} committed rows, {len(b)} replayed, {same} identical "
              "(every field but wall_s)")
        ok = ok and len(a) == len(b) == same
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main(Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3])))
