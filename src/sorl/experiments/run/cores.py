"""Which cores a run may use: the local backend's slots (:func:`cpu_slots`) and a Ray task's
claim on one free core of its machine (:func:`claim_core`). XLA sizes its thread pool to the
cores a process may use, so two unpinned runs on one machine oversubscribe it."""

from __future__ import annotations

import contextlib
import os
import tempfile
import time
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


def _thread_ids() -> list[int] | None:
    """The ids of this process's threads, None without ``/proc``."""
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return None


def pin_threads(cores: set[int]) -> None:
    """Pin every thread of this process to ``cores``, and the threads it starts later.
    ``sched_setaffinity(0, ...)`` pins only the calling thread: a Ray worker's own threads
    (gRPC, its event loops), started before the task runs, would stay free to run on the cores
    of the other runs."""
    for tid in _thread_ids() or []:
        with contextlib.suppress(OSError):  # a thread that ended meanwhile
            os.sched_setaffinity(tid, cores)
    os.sched_setaffinity(0, cores)  # without /proc: the calling thread, and those it starts


def unpinned_threads(cores: set[int]) -> int:
    """How many threads of this process may run outside ``cores`` (0 without /proc)."""
    n = 0
    for tid in _thread_ids() or []:
        with contextlib.suppress(OSError):
            n += os.sched_getaffinity(tid) != cores
    return n


_held: list[Any] = []  # the lock file of the core this process claimed: open until it exits


def claim_core(lock_dir: Path | None = None, wait: float = 20.0) -> int | None:
    """Lock one of the cores this process may use, for as long as it lives, and pin it there;
    the core, or None when every one stays taken for ``wait`` seconds (more runs than cores:
    nothing is pinned). A Ray task's pinning: the lock files (in ``$TMPDIR/sorl-cores``) are
    shared by every Ray node on one machine, as the cores are. The wait is for the worker of
    the run before: Ray starts the next task (``max_calls=1``: in a new process) while the old
    process may still be exiting with its core's lock."""
    import fcntl

    if not hasattr(os, "sched_setaffinity"):
        return None
    d = lock_dir or Path(tempfile.gettempdir()) / "sorl-cores"
    d.mkdir(parents=True, exist_ok=True)
    until = time.monotonic() + wait
    while True:
        for core in sorted(os.sched_getaffinity(0)):
            f = (d / f"{core}.lock").open("a")
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                f.close()
                continue
            _held.append(f)
            pin_threads({core})
            return core
        if time.monotonic() >= until:
            return None
        time.sleep(0.05)
