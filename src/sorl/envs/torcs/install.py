"""Find the TORCS install (``torcs-bin``, its data, sorl's overlay with the sorlbridge robot)
and say what is missing; ``sorl torcs check`` prints the same."""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from sorl.envs.torcs.tracks import data_dir
from sorl.errors import SorlError

__all__ = [
    "INSTALL_HINT",
    "ROBOT",
    "SYSTEM_LIB_DIR",
    "InstallPart",
    "TorcsInstall",
    "TorcsNotInstalled",
    "copy_local",
    "find_install",
    "parts",
    "problems",
    "torcs_home",
]

ROBOT = "sorlbridge"
INSTALL_HINT = "run scripts/install-torcs.sh (installs TORCS and builds the sorlbridge robot)"
SYSTEM_LIB_DIR = Path("/usr/lib/x86_64-linux-gnu/torcs")


class TorcsNotInstalled(SorlError, RuntimeError):
    """TORCS, its data, or the sorlbridge overlay is missing."""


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
