"""Which cores a run may use: the local backend's slots (:func:`cpu_slots`) and a Ray task's
claim on one free core of its machine (:func:`claim_core`). XLA sizes its thread pool to the
cores a process may use, so two unpinned runs on one machine oversubscribe it."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any


def cpu_slots(workers: int) -> list[list[int] | None]:
    """The cores of each of ``workers`` local worker slots: this process's cores split evenly
    (worker i gets every workers-th core from i), so that runs do not contend for cores — XLA
    sizes its thread pool to the cores it may use. No pinning (None) when there are more workers
    than cores, or for a single worker."""
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if workers < 2 or workers > len(cores):
        return [None] * workers
    return [cores[i::workers] for i in range(workers)]


_held: list[Any] = []  # the lock file of the core this process claimed: open until it exits


def claim_core(lock_dir: Path | None = None) -> int | None:
    """Lock one of the cores this process may use, for as long as it lives, and pin it there;
    the core, or None when every one is taken (more runs than cores: nothing is pinned). A
    Ray task's pinning: the lock files (in ``$TMPDIR/sorl-cores``) are shared by every Ray
    node on one machine, as the cores are."""
    import fcntl

    if not hasattr(os, "sched_setaffinity"):
        return None
    d = lock_dir or Path(tempfile.gettempdir()) / "sorl-cores"
    d.mkdir(parents=True, exist_ok=True)
    for core in sorted(os.sched_getaffinity(0)):
        f = (d / f"{core}.lock").open("a")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        _held.append(f)
        os.sched_setaffinity(0, {core})
        return core
    return None
