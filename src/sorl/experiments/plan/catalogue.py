"""The named grids: the grid files of ``experiments/``, which of them ``sorl reproduce all``
runs, their titles, and the path a grid name or a path on the command line means."""

from __future__ import annotations

import tomllib
from pathlib import Path

from sorl.experiments.plan.schema import GridError

#: Where the named grids live: the source tree's ``experiments/`` (an editable install).
GRIDS_DIR = Path(__file__).resolve().parents[4] / "experiments"


def _grids_dir() -> Path:
    """``./experiments`` when it holds grid files (a checkout), else the source tree's."""
    here = Path.cwd() / "experiments"
    return here if any(here.glob("*.toml")) else GRIDS_DIR


def grid_names() -> list[str]:
    """The named grids: the grid files of ``experiments/`` (recipes, in ``recipes/``, are not)."""
    return sorted(p.stem for p in _grids_dir().glob("*.toml"))


def grids_in_all() -> list[str]:
    """What ``sorl reproduce all`` runs: the named grids whose file says ``in_all = true`` (the
    paper's figures), in name order."""
    out = []
    for n in grid_names():
        try:
            raw = tomllib.loads((_grids_dir() / f"{n}.toml").read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError, OSError):
            continue  # load_grid names the problem when the grid itself is asked for
        if raw.get("in_all") is True:
            out.append(n)
    return out


def grid_titles() -> dict[str, str]:
    """Each named grid's title (its file's ``title``), for ``sorl reproduce --help``."""
    out = {}
    for n in grid_names():
        try:
            raw = tomllib.loads((_grids_dir() / f"{n}.toml").read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError, OSError):
            raw = {}
        out[n] = str(raw.get("title", n))
    return out


def grid_path(name: str) -> Path:
    """``fig5`` → ``experiments/fig5.toml``; a path to a ``.toml`` file is taken as is."""
    if name.endswith(".toml") or "/" in name:
        p = Path(name)
        if not p.exists():
            raise GridError(f"grid file {p} not found; check the path")
        return p
    d = _grids_dir()
    p = d / f"{name}.toml"
    if not p.exists():
        known = sorted(q.stem for q in d.glob("*.toml"))
        raise GridError(f"unknown grid {name!r}; choose one of {', '.join(known)}, all, or a "
                        "path to a grid .toml file")
    return p
