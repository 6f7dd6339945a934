"""Child processes that never leak: the one process layer of ``torcs-bin`` and ``Xvfb``.

:func:`spawn` starts a command in its own process group with a parent-death signal (``setpriv
--pdeathsig KILL``: the kernel kills it if this Python process dies, even by SIGKILL) and
registers it; :func:`kill` stops the group and reaps it; whatever is still registered at
interpreter exit is killed then. :func:`scan` reads every live process from ``/proc`` (the
benchmarks and tests look for leaked simulators with it).
"""

from __future__ import annotations

import atexit
import contextlib
import logging
import os
import shutil
import signal
import subprocess
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NamedTuple

__all__ = ["Proc", "kill", "live_pids", "scan", "spawn"]

log = logging.getLogger(__name__)

_SETPRIV = shutil.which("setpriv")
_live: dict[int, subprocess.Popen[bytes]] = {}
_live_lock = threading.Lock()


def spawn(cmd: list[str], **kw: Any) -> subprocess.Popen[bytes]:
    """Start ``cmd`` (stdin from /dev/null) in its own process group, killed if we die.

    Its own group: Ctrl-C in a terminal reaches Python only, and :func:`kill` takes any helper
    the command forks with it.
    """
    if _SETPRIV:
        cmd = [_SETPRIV, "--pdeathsig", "KILL", "--", *cmd]
    proc = subprocess.Popen(
        cmd, stdin=subprocess.DEVNULL, process_group=0, close_fds=True, **kw
    )  # fmt: skip
    with _live_lock:
        _live[proc.pid] = proc
    return proc


def kill(proc: subprocess.Popen[bytes], grace: float = 0.0) -> None:
    """Stop ``proc`` and its group and reap it (idempotent).

    With ``grace`` > 0 the group gets SIGTERM first and that long to exit; then SIGKILL.
    """
    if proc.returncode is None and grace > 0:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=grace)
    if proc.returncode is None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, signal.SIGKILL)
        with contextlib.suppress(ProcessLookupError):
            proc.kill()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:  # pragma: no cover - a zombie the kernel holds
            log.error("pid %d did not die", proc.pid)
    with _live_lock:
        _live.pop(proc.pid, None)


def live_pids() -> list[int]:
    """PIDs of the processes started by :func:`spawn` in this Python process and still running."""
    with _live_lock:
        return [pid for pid, p in _live.items() if p.poll() is None]


@atexit.register
def _kill_all() -> None:
    with _live_lock:
        procs = list(_live.values())
    for p in procs:
        kill(p)


class Proc(NamedTuple):
    """One process: pid, name (``comm``), parent pid and session id."""

    pid: int
    name: str
    ppid: int
    sid: int


def scan() -> Iterator[Proc]:
    """Every process now alive (zombies left out); one that exits while read is skipped."""
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        # the name may hold spaces and parentheses: it ends at the last ")"
        name = stat[stat.index("(") + 1 : stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2 :].split()
        if fields[0] != "Z":
            yield Proc(int(d.name), name, int(fields[1]), int(fields[3]))
