"""Run TORCS races for one env instance: :class:`TorcsLauncher` (a private directory, a UDP
port, launches with a handshake, the fork server's next race).

The install lookup, the race file and the processes live in :mod:`sorl.envs.torcs.install`,
:mod:`sorl.envs.torcs.racefile` and :mod:`sorl.envs.torcs.process`; their public names are
importable from here too, as they were before the split.
"""

from __future__ import annotations

import logging
import shutil
import tempfile
import weakref
from pathlib import Path

from sorl.envs.torcs.install import (
    INSTALL_HINT,
    ROBOT,
    SYSTEM_LIB_DIR,
    InstallPart,
    TorcsInstall,
    TorcsNotInstalled,
    copy_local,
    find_install,
    parts,
    problems,
    torcs_home,
)
from sorl.envs.torcs.process import (
    _CHILDREN_LISTED,
    TorcsProcess,
    _pid_exists,
    _poll,
    free_port,
    live_processes,
    release_port,
)
from sorl.envs.torcs.racefile import race_xml
from sorl.envs.torcs.scr import DEFAULT_ANGLES, ScrClient, ScrTimeout
from sorl.envs.torcs.tracks import TrackInfo, resolve_track
from sorl.errors import SimulatorError

__all__ = [
    "INSTALL_HINT",
    "ROBOT",
    "SYSTEM_LIB_DIR",
    "InstallPart",
    "TorcsInstall",
    "TorcsLaunchError",
    "TorcsLauncher",
    "TorcsNotInstalled",
    "TorcsProcess",
    "copy_local",
    "find_install",
    "free_port",
    "live_processes",
    "parts",
    "problems",
    "race_xml",
    "release_port",
    "torcs_home",
]

log = logging.getLogger(__name__)


class TorcsLaunchError(SimulatorError):
    """``torcs-bin`` started but no SCR handshake followed."""


class TorcsLauncher:
    """Starts one TORCS race at a time for one environment instance.

    Owns a private temporary directory (race file, a copy of the overlay's ``local`` tree whose
    ``results`` are wiped after every race, logs) and a UDP port. With ``port=None`` a free port
    is chosen, and replaced when a launch fails (port taken by someone else, no handshake).

    Args:
        track: ``category/name`` or a bare track name.
        port: fixed robot port, or None for automatic.
        reply_timeout_ms: the robot's wait for each action (``SORL_BRIDGE_TIMEOUT_MS``).
        max_timeouts: unanswered observations in a row after which the robot ends the race
            (``SORL_BRIDGE_MAX_TIMEOUTS``; 0 = never).
        fuel, damage: keep TORCS's fuel consumption / damage on.
        start_m: how far before the start line the car starts (m).
        handshake_timeout: seconds to wait for ``***identified***`` per attempt.
        attempts: launches to try before giving up.
        fork_server: run the robot as a fork server (``SORL_BRIDGE_FORK``): each race after
            the first is a copy of the launched process forked at the start of its race, the
            state a fresh launch reaches there, so :meth:`next_race` replaces a relaunch.
            Needs ``/proc/PID/task/TID/children`` (Linux); off where that is missing.
    """

    def __init__(
        self,
        track: str | TrackInfo = "road/g-track-1",
        *,
        port: int | None = None,
        reply_timeout_ms: int = 10000,
        max_timeouts: int = 3,
        fuel: bool = False,
        damage: bool = False,
        start_m: float = 25.0,
        handshake_timeout: float = 5.0,
        attempts: int = 3,
        install: TorcsInstall | None = None,
        angles: tuple[float, ...] = DEFAULT_ANGLES,
        fork_server: bool = True,
    ) -> None:
        self.install = install or find_install()
        self.fork_server = bool(fork_server) and _CHILDREN_LISTED
        self.races = 0  #: races started by the fork server (each saves a launch)
        self.track = track if isinstance(track, TrackInfo) else resolve_track(track)
        self.fixed_port = port
        self.reply_timeout_ms = reply_timeout_ms
        self.max_timeouts = max_timeouts
        self.handshake_timeout = handshake_timeout
        self.attempts = attempts
        self.angles = angles
        self.launches = 0
        self.failed_launches = 0
        self._tmp = Path(tempfile.mkdtemp(prefix="sorl-torcs-"))
        self._finalizer = weakref.finalize(self, shutil.rmtree, self._tmp, True)
        self.race_file = self._tmp / "race.xml"
        self.race_file.write_text(race_xml(self.track, fuel=fuel, damage=damage, start_m=start_m))
        self.local = copy_local(self.install, self._tmp)
        self.port = port if port is not None else free_port()
        self.process: TorcsProcess | None = None

    @property
    def workdir(self) -> Path:
        """The instance's private directory."""
        return self._tmp

    def launch(self) -> tuple[TorcsProcess, ScrClient]:
        """Kill any running race, start a new one, and return it with an identified client.

        Raises:
            TorcsLaunchError: every attempt failed; the message holds TORCS's output.
        """
        self.stop()
        errors, reasons = [], []
        extra = {
            "SORL_BRIDGE_MAX_TIMEOUTS": str(int(self.max_timeouts)),
            "SORL_BRIDGE_FORK": "1" if self.fork_server else "0",
        }
        for attempt in range(self.attempts):
            proc = TorcsProcess(
                self.install, self.race_file, self.local, self.port, self.reply_timeout_ms,
                self._tmp / "torcs.log", extra,
            )  # fmt: skip
            client = ScrClient(self.port, angles=self.angles)
            reason, no_handshake = None, False
            try:
                client.handshake(self.handshake_timeout, alive=proc.alive)
            except ScrTimeout as exc:
                reason, no_handshake = str(exc), True
            else:
                proc.race = proc.find_race() if self.fork_server else None
                if self.fork_server and proc.race is None:
                    reason = "no race forked"
            if reason is not None:
                client.close()
                proc.kill()
                out = proc.output()
                if proc.proc.returncode == 2:  # sorlbridge: port in use / cannot bind
                    reason = f"port {self.port} in use"
                errors.append(f"attempt {attempt + 1} on port {self.port}: {reason}\n{out}")
                reasons.append(f"port {self.port}: {reason}")
                self.failed_launches += 1
                log.warning("TORCS launch failed on port %d: %s", self.port, reason)
                if no_handshake and self.fixed_port is None:  # the port may be taken: move on
                    old = self.port
                    self.port = free_port(exclude={old})
                    release_port(old)
                continue
            self.launches += 1
            self.process = proc
            return proc, client
        # The first line stands alone (the CLI prints only it); TORCS's output follows.
        raise TorcsLaunchError(
            f"TORCS did not start in {self.attempts} attempts ({'; '.join(reasons)}); check the "
            f"install with sorl torcs check, or {INSTALL_HINT}\n" + "\n".join(errors)
        )

    def next_race(self, client: ScrClient) -> bool:
        """Under a fork server: end the current race (``meta 1``) and have the server fork the
        next one, identified with ``client``. False when that is not possible (no server, it or
        the race did not cooperate): the caller then relaunches."""
        proc = self.process
        if not self.fork_server or proc is None or proc.race is None or not proc.alive():
            return False
        old = proc.race
        if _pid_exists(old):
            client.request_restart(timeout=0.5)
        if not _poll(lambda: not _pid_exists(old), 1.0):  # the server reaps it as it exits
            return False
        try:
            client.handshake(self.handshake_timeout, alive=proc.alive)
        except ScrTimeout:
            return False
        proc.race = proc.find_race(exclude=old)
        if proc.race is None:
            return False
        self.races += 1
        return True

    def stop(self) -> None:
        """Kill the running race (if any) and wipe its results."""
        if self.process is not None:
            self.process.kill()
            self.process = None
            results = self.local / "results"
            if results.is_dir() and any(results.iterdir()):
                shutil.rmtree(results, ignore_errors=True)
                results.mkdir(exist_ok=True)

    def close(self) -> None:
        """Stop, release the port, delete the private directory (idempotent)."""
        self.stop()
        if self.fixed_port is None:
            release_port(self.port)
        self._finalizer()
