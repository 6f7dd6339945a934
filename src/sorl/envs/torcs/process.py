"""Ports and processes of the launched TORCS: a free UDP port per robot, and ``torcs-bin``
processes that never leak.

Every process is started through :mod:`sorl.envs.torcs.procs` (its own process group, a
parent-death signal, killed at exit) and guarded by a ``weakref.finalize``, so it dies on
:meth:`TorcsProcess.kill`, on garbage collection, at interpreter exit, on Ctrl-C, and when the
Python process itself is killed.
"""

from __future__ import annotations

import os
import random
import socket
import subprocess
import threading
import time
import weakref
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

from sorl.envs.torcs import procs
from sorl.envs.torcs.install import TorcsInstall

_T = TypeVar("_T")

__all__ = ["TorcsProcess", "free_port", "live_processes", "release_port"]


# -- ports ------------------------------------------------------------------------------------
_port_lock = threading.Lock()
_ports_taken: set[int] = set()


def _ephemeral_range() -> tuple[int, int]:
    try:
        lo, hi = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()
        return int(lo), int(hi)
    except (OSError, ValueError):
        return 32768, 60999


def free_port(exclude: set[int] | None = None) -> int:
    """A loopback UDP port nobody has bound, reserved for this process until released.

    Chosen at random below the kernel's ephemeral range, so client sockets (which get
    ephemeral ports) never take a port a robot is about to bind; bind-probed (without
    ``SO_REUSEADDR``) to skip ports in use. Release with :func:`release_port`.
    """
    lo_eph, hi_eph = _ephemeral_range()
    lo, hi = (20000, lo_eph - 1) if lo_eph > 21000 else (hi_eph + 1, 65535)
    rng = random.SystemRandom()
    for _ in range(200):
        port = rng.randint(lo, hi)
        with _port_lock:
            if port in _ports_taken or (exclude and port in exclude):
                continue
            probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                probe.bind(("127.0.0.1", port))
            except OSError:
                continue
            finally:
                probe.close()
            _ports_taken.add(port)
            return port
    raise RuntimeError("no free UDP port found")


def release_port(port: int) -> None:
    """Give back a port reserved by :func:`free_port`."""
    with _port_lock:
        _ports_taken.discard(port)


# -- processes --------------------------------------------------------------------------------
def _pid_exists(pid: int) -> bool:
    """True while ``pid`` exists and is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_bytes()
    except OSError:
        return False
    state = stat.rindex(b")") + 2  # the state letter follows the command name's ")"
    return stat[state : state + 1] != b"Z"


def _poll(
    check: Callable[[], _T | None], timeout: float, give_up: Callable[[], bool] = lambda: False
) -> _T | None:
    """``check()``'s first truthy result, tried every 0.2 ms for up to ``timeout`` s; None when
    the time is up or ``give_up()`` says so first."""
    deadline = time.monotonic() + timeout
    while True:
        got = check()
        if got:
            return got
        if time.monotonic() >= deadline or give_up():
            return None
        time.sleep(0.0002)


#: The kernel lists a process's children (needed to find the fork server's races).
_CHILDREN_LISTED = Path(f"/proc/{os.getpid()}/task/{os.getpid()}/children").exists()


def live_processes() -> list[int]:
    """PIDs of torcs-bin (and Xvfb) processes started by this Python process and still running."""
    return procs.live_pids()


class TorcsProcess:
    """One running ``torcs-bin`` (one race): ``-r race_file``, or its menu mode when None.

    ``extra_env`` is set on top of the robot's variables (a value of None unsets one).
    """

    def __init__(
        self,
        install: TorcsInstall,
        race_file: Path | None,
        local_dir: Path,
        port: int,
        reply_timeout_ms: int,
        log_path: Path,
        extra_env: dict[str, str | None] | None = None,
    ) -> None:
        self.port = port
        self.log_path = log_path
        self.race: int | None = None  #: pid of the race forked by the fork server, if any
        cmd = [
            str(install.binary),
            "-l", str(local_dir),
            "-L", str(install.libs),
            "-D", str(install.data_arg),
        ]  # fmt: skip
        if race_file is not None:
            cmd += ["-r", str(race_file)]
        env = dict(os.environ)
        env["LD_LIBRARY_PATH"] = os.pathsep.join(
            p for p in (str(install.lib_dir / "lib"), env.get("LD_LIBRARY_PATH", "")) if p
        )
        env["SORL_BRIDGE_PORT"] = str(port)
        env["SORL_BRIDGE_TIMEOUT_MS"] = str(int(reply_timeout_ms))
        for k, v in (extra_env or {}).items():
            if v is None:
                env.pop(k, None)
            else:
                env[k] = v
        self._log = open(log_path, "wb")  # noqa: SIM115 -- lives as long as the process
        self.proc = procs.spawn(
            cmd,
            cwd=install.data,  # TORCS finds cars and tracks relative to the cwd
            env=env,
            stdout=self._log,
            stderr=subprocess.STDOUT,
        )
        self.pid = self.proc.pid
        self._finalizer = weakref.finalize(self, procs.kill, self.proc)

    def alive(self) -> bool:
        """True while the process runs."""
        return self.proc.poll() is None

    @property
    def driver_pid(self) -> int:
        """The process driving the current race: the forked race under a fork server."""
        return self.race if self.race is not None else self.pid

    def racing(self) -> bool:
        """True while the process runs and, under a fork server, its current race too."""
        return self.alive() and (self.race is None or _pid_exists(self.race))

    def find_race(self, exclude: int | None = None, timeout: float = 1.0) -> int | None:
        """The fork server's race child other than ``exclude``, waiting up to ``timeout`` s for
        the fork; None if none appears."""
        children = Path(f"/proc/{self.pid}/task/{self.pid}/children")

        def race() -> int | None:
            try:
                found = [p for p in map(int, children.read_text().split()) if p != exclude]
            except (OSError, ValueError):
                return None
            return found[-1] if found else None

        return _poll(race, timeout, give_up=lambda: not self.alive())

    def kill(self) -> None:
        """Kill and reap the process (idempotent)."""
        self._finalizer()
        self._log.close()

    def output(self, limit: int = 2000) -> str:
        """The tail of the process's stdout+stderr."""
        try:
            data = self.log_path.read_bytes()
        except OSError:
            return ""
        return data[-limit:].decode("utf-8", "replace")
