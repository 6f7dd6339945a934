"""Find the TORCS install, write race files, and run ``torcs-bin`` processes that never leak.

Every process is started through :mod:`sorl.envs.torcs.procs` (its own process group, a
parent-death signal, killed at exit) and guarded by a ``weakref.finalize``, so it dies
on :meth:`TorcsProcess.kill`, on garbage collection, at interpreter exit, on Ctrl-C, and when the
Python process itself is killed.
"""

from __future__ import annotations

import logging
import os
import random
import shutil
import socket
import subprocess
import tempfile
import threading
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar
from xml.sax.saxutils import quoteattr

from sorl.envs.torcs import procs
from sorl.envs.torcs.scr import DEFAULT_ANGLES, ScrClient, ScrTimeout
from sorl.envs.torcs.tracks import TrackInfo, data_dir, resolve_track
from sorl.errors import SimulatorError, SorlError

_T = TypeVar("_T")

__all__ = [
    "ROBOT",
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
    "torcs_home",
]

log = logging.getLogger(__name__)

ROBOT = "sorlbridge"
INSTALL_HINT = "run scripts/install-torcs.sh (installs TORCS and builds the sorlbridge robot)"
SYSTEM_LIB_DIR = Path("/usr/lib/x86_64-linux-gnu/torcs")


class TorcsNotInstalled(SorlError, RuntimeError):
    """TORCS, its data, or the sorlbridge overlay is missing."""


class TorcsLaunchError(SimulatorError):
    """``torcs-bin`` started but no SCR handshake followed."""


def torcs_home() -> Path:
    """The private overlay: ``$SORL_TORCS_HOME`` or ``${XDG_CACHE_HOME:-~/.cache}/sorl/torcs``."""
    if env := os.environ.get("SORL_TORCS_HOME"):
        return Path(env).expanduser()
    cache = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(cache).expanduser() / "sorl" / "torcs"


@dataclass(frozen=True)
class TorcsInstall:
    """Paths of a usable install (see :func:`find_install`)."""

    binary: Path  #: torcs-bin
    lib_dir: Path  #: TORCS's shared libraries (LD_LIBRARY_PATH)
    data: Path  #: the data directory TORCS runs in (cwd and ``-D``)
    home: Path  #: the overlay root
    libs: Path  #: overlay ``-L`` directory (robot under drivers/sorlbridge/)
    local: Path  #: overlay ``-l`` directory (config, robot XML, results)

    @property
    def robot(self) -> Path:
        """The built robot module."""
        return self.libs / "drivers" / ROBOT / f"{ROBOT}.so"

    @property
    def data_arg(self) -> Path:
        """The ``-D`` directory: the overlay's ``data`` if present, else the system data."""
        d = self.home / "data"
        return d if d.exists() else self.data


@dataclass(frozen=True)
class InstallPart:
    """One part of an install, as :func:`problems` judges it."""

    key: str  #: "torcs-bin", "data", "overlay" or "robot"
    found: str  #: what it is and where ("torcs-bin in /usr/lib/x86_64-linux-gnu/torcs")
    problem: str = ""  #: why it is not usable, a :func:`problems` line; "" when it is


def _binary() -> tuple[Path, Path | None]:
    """TORCS's library dir and the torcs-bin to run: the one in it, else the one on PATH."""
    lib_dir = Path(os.environ.get("SORL_TORCS_LIBDIR", SYSTEM_LIB_DIR))
    binary = lib_dir / "torcs-bin"
    if binary.is_file():
        return lib_dir, binary
    on_path = shutil.which("torcs-bin")
    return lib_dir, Path(on_path) if on_path else None


def parts(home: Path | None = None) -> list[InstallPart]:
    """Each part of an install and whether it is usable (``sorl torcs check`` prints them)."""
    home = home or torcs_home()
    lib_dir, binary = _binary()
    data = data_dir()
    out = [
        InstallPart("torcs-bin", f"torcs-bin in {(binary or lib_dir / 'torcs-bin').parent}",
             "" if binary else f"torcs-bin not found in {lib_dir} (apt-get install torcs)"),
        InstallPart("data", f"TORCS data in {data}", "" if (data / "tracks").is_dir()
             else f"TORCS data not found in {data} (apt-get install torcs-data)"),
    ]  # fmt: skip
    if not (home / "libs").is_dir() or not (home / "local").is_dir():
        return [*out, InstallPart("overlay", f"overlay in {home}", f"overlay missing under {home}")]
    robot = home / "libs" / "drivers" / ROBOT / f"{ROBOT}.so"
    return [
        *out,
        InstallPart("overlay", f"overlay in {home}"),
        InstallPart("robot", f"robot built: {robot}",
             "" if robot.is_file() else f"robot not built: {robot}"),
    ]  # fmt: skip


def problems(home: Path | None = None) -> list[str]:
    """What is missing for a working install, as human lines (empty: all present)."""
    return [p.problem for p in parts(home) if p.problem]


def find_install(home: Path | None = None) -> TorcsInstall:
    """Locate torcs-bin, the data, and the sorlbridge overlay.

    Raises:
        TorcsNotInstalled: something is missing; the message says what and names
            ``scripts/install-torcs.sh``.
    """
    home = home or torcs_home()
    missing = problems(home)
    if missing:
        raise TorcsNotInstalled("TORCS is not ready: " + "; ".join(missing) + f"; {INSTALL_HINT}")
    lib_dir, binary = _binary()
    return TorcsInstall(
        binary or lib_dir / "torcs-bin", lib_dir, data_dir(), home, home / "libs", home / "local"
    )


def copy_local(install: TorcsInstall, dest: Path) -> Path:
    """A private copy of the overlay's ``local`` tree as ``dest/local``, with an empty
    ``results``; returns it.

    Small (config and the robot XML); with one each, parallel instances never write the same
    results or config files.
    """
    local = dest / "local"
    shutil.copytree(install.local, local, symlinks=True, ignore=shutil.ignore_patterns("results"))
    (local / "results").mkdir(exist_ok=True)
    return local


# -- race file --------------------------------------------------------------------------------
def race_xml(
    track: TrackInfo,
    *,
    laps: int = 1000,
    fuel: bool = False,
    damage: bool = False,
    start_m: float = 25.0,
    module: str = ROBOT,
    idx: int = 0,
    display_mode: str = "results only",
    priority: int = 10,
) -> str:
    """A one-driver race manager file: for ``torcs-bin -r`` (results-only display), or with
    ``display_mode="normal"`` a race shown in a window.

    ``laps`` is large so that the race ends only when sorl ends it; ``fuel``/``damage`` False set
    the consumption and damage factors to 0 (no empty tank, no damage limit). ``start_m`` is the
    starting grid's "distance to start": how far before the start line the car stands (sorl's
    25 m; the lineage's practice race, 100 m). ``priority``
    orders the race among TORCS's race types in its menu (the lowest first).
    """
    q = quoteattr
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<!DOCTYPE params SYSTEM "params.dtd">
<params name="sorl" type="param" mode="mw">
  <section name="Header">
    <attstr name="name" val="sorl"/>
    <attstr name="description" val="sorl lane keeping"/>
    <attnum name="priority" val="{int(priority)}"/>
  </section>
  <section name="Tracks">
    <attnum name="maximum number" val="1"/>
    <section name="1">
      <attstr name="name" val={q(track.name)}/>
      <attstr name="category" val={q(track.category)}/>
    </section>
  </section>
  <section name="Races">
    <section name="1">
      <attstr name="name" val="Race"/>
    </section>
  </section>
  <section name="Race">
    <attnum name="laps" val="{int(laps)}"/>
    <attnum name="distance" val="0"/>
    <attstr name="type" val="race"/>
    <attstr name="starting order" val="drivers list"/>
    <attstr name="restart" val="no"/>
    <attstr name="display mode" val={q(display_mode)}/>
    <attstr name="display results" val="no"/>
    <attnum name="fuel consumption factor" val="{1.0 if fuel else 0.0}"/>
    <attnum name="damage factor" val="{1.0 if damage else 0.0}"/>
    <attnum name="tire factor" val="0"/>
    <section name="Starting Grid">
      <attnum name="rows" val="1"/>
      <attnum name="distance to start" val="{float(start_m):g}"/>
      <attnum name="distance between columns" val="20"/>
      <attnum name="offset within a column" val="10"/>
      <attnum name="initial speed" val="0"/>
      <attnum name="initial height" val="0.2"/>
    </section>
  </section>
  <section name="Drivers">
    <attnum name="maximum number" val="1"/>
    <attnum name="focused idx" val="{int(idx)}"/>
    <attstr name="focused module" val={q(module)}/>
    <section name="1">
      <attnum name="idx" val="{int(idx)}"/>
      <attstr name="module" val={q(module)}/>
    </section>
  </section>
</params>
"""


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


def _poll(check: Callable[[], _T | None], timeout: float,
          give_up: Callable[[], bool] = lambda: False) -> _T | None:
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
        self.race_file.write_text(
            race_xml(self.track, fuel=fuel, damage=damage, start_m=start_m)
        )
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
        extra = {"SORL_BRIDGE_MAX_TIMEOUTS": str(int(self.max_timeouts)),
                 "SORL_BRIDGE_FORK": "1" if self.fork_server else "0"}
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

