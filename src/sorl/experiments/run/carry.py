"""``sorl reproduce --commit-checkpoints``: a run stopped at the time budget takes its checkpoint
with it into git, so that the next piece resumes it on a fresh clone of the repository instead of
training it again from its first episode.

The checkpoints (``checkpoints/*.pkl``, ignored by git) are copied to ``runs/ID/carry/`` with
``carry.json`` (each file's size and SHA-256, and the episodes the logs hold), and committed with
the run's logs. A piece that finds a carry and no checkpoint of its own copies it back, after
checking it. The carry leaves the tree (not the history) in the commit of the run's end.
On TORCS a carry is 25-36 MB a run (the replay buffer, D's pairs and the networks), which git's
history keeps.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from sorl.checkpoint import write_bytes_atomic
from sorl.experiments.run.manifest import ResultsError

CARRY = "carry"
INDEX = "carry.json"


def _sha256(p: Path) -> str:
    h = hashlib.sha256()
    with p.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _episodes(run_dir: Path) -> int:
    from sorl.experiments.run.progress import lines

    return lines(run_dir / "episodes.jsonl")


def carried(run_dir: Path) -> list[Path]:
    """The files of ``run_dir``'s carry (the checkpoints, then ``carry.json``), if any."""
    d = run_dir / CARRY
    if not (d / INDEX).exists():
        return sorted(d.glob("*.pkl")) if d.is_dir() else []
    return [*sorted(d.glob("*.pkl")), d / INDEX]


def carry(run_dir: Path) -> list[Path]:
    """Copy ``run_dir``'s checkpoints into its carry and index them; the files written (none
    when the run has no checkpoint here, as when it trained on a Ray node)."""
    ckpts = sorted((run_dir / "checkpoints").glob("*.pkl"))
    if not ckpts:
        return []
    d = run_dir / CARRY
    for old in d.glob("*.pkl"):  # one the run no longer has (a first pass it passed again)
        if not (run_dir / "checkpoints" / old.name).exists():
            old.unlink()
    index: dict[str, Any] = {"episodes": _episodes(run_dir), "files": {}}
    for c in ckpts:
        data = c.read_bytes()
        write_bytes_atomic(d / c.name, data)
        index["files"][c.name] = {"bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}
    write_bytes_atomic(d / INDEX, (json.dumps(index, indent=2) + "\n").encode())
    return carried(run_dir)


def restore(run_dir: Path) -> bool:
    """Copy a carry back to ``checkpoints/`` when the run is not complete and has no checkpoint
    of its own (a fresh clone); True if it did. A carry that does not match its index, or whose
    logs hold fewer episodes than it was carried with, is a :class:`ResultsError` naming the
    fix; nothing is copied then."""
    d = run_dir / CARRY
    if (not (d / INDEX).exists() or (run_dir / "summary.json").exists()
            or (run_dir / "checkpoints" / "latest.pkl").exists()):
        return False
    fix = f"delete {d} to train this run again from its first episode"
    try:
        index = json.loads((d / INDEX).read_text())
        files, episodes = dict(index["files"]), int(index["episodes"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ResultsError(f"{d / INDEX} is unreadable ({e}); {fix}") from None
    for name, want in files.items():
        p = d / name
        if not p.exists() or p.stat().st_size != want["bytes"] or _sha256(p) != want["sha256"]:
            raise ResultsError(f"{p} is missing or not the file carried (size or SHA-256 "
                               f"differ; a Git LFS pointer?); {fix}")
    have = _episodes(run_dir)
    if have < episodes:
        raise ResultsError(f"{run_dir / 'episodes.jsonl'} holds {have} episodes, the carried "
                           f"checkpoint {episodes}; restore the run's committed logs or {fix}")
    for name in sorted(files, key=lambda n: n == "latest.pkl"):  # latest.pkl, which resumes, last
        write_bytes_atomic(run_dir / "checkpoints" / name, (d / name).read_bytes())
    return True


def drop(run_dir: Path) -> list[Path]:
    """Delete ``run_dir``'s carry (its run is complete); the files deleted."""
    gone = carried(run_dir)
    for p in gone:
        p.unlink()
    if (run_dir / CARRY).is_dir() and not any((run_dir / CARRY).iterdir()):
        (run_dir / CARRY).rmdir()
    return gone
