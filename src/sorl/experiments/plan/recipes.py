"""The recipe format: a grid file, or a ``sorl train --config`` file, ``include``s a recipe
(``experiments/recipes/``), a path relative to the file that names it; its own keys are merged
over the recipe's, tables key by key, and a recipe may include another."""

from __future__ import annotations

import copy
import hashlib
import tomllib
from pathlib import Path
from typing import Any

from sorl.experiments.plan.schema import RECIPE_KEYS, TOP, GridError, check_keys, check_type


def deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` merged into a copy of ``base``: tables key by key, anything else replaced.

    Not :func:`sorl.config.merge`: that one builds a TrainConfig, normalises ``-`` in keys and
    replaces ``env_kwargs`` whole, whereas a preset's or a grid's ``env_kwargs`` (``{
    max_episode_steps = 200 }``) must keep the recipe's other keys (``track``)."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def read_toml(path: Path, data: bytes, what: str) -> dict[str, Any]:
    try:
        return tomllib.loads(data.decode())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise GridError(f"{what} {path} is not valid TOML ({e}); fix the syntax") from None


def with_includes(path: Path, raw: dict[str, Any], chain: tuple[Path, ...]
                   ) -> tuple[dict[str, Any], list[tuple[Path, str]]]:
    """``raw`` (the contents of ``path``) with the recipe it includes merged beneath it, and
    every file included on the way with its sha256. ``include`` is a path relative to the file
    that names it; a recipe may include another; ``chain`` is the files that led here."""
    inc = raw.get("include")
    own = {k: v for k, v in raw.items() if k != "include"}
    if inc is None:
        return own, []
    top = chain[0].name
    p = path.parent / inc
    if not p.is_file():
        raise GridError(f"{top}: include {inc!r} of {path.name} not found ({p}); check the path")
    if p.resolve() in {c.resolve() for c in chain}:
        cycle = " -> ".join(c.name for c in (*chain, p))
        raise GridError(f"{top}: include cycle {cycle}; a recipe cannot include itself")
    data = p.read_bytes()
    base = read_toml(p, data, "recipe file")
    where = f"{top}: recipe {p.name}"
    check_keys(where, base, RECIPE_KEYS)
    for k, v in base.items():
        check_type(where, k, v, TOP[k])
    base, more = with_includes(p, base, (*chain, p))
    return deep_merge(base, own), [(p, hashlib.sha256(data).hexdigest()), *more]


def recipe_train_settings(path: str | Path, include: str) -> dict[str, Any]:
    """The learner of the recipe ``include`` (relative to the file ``path`` that names it, as in
    a grid file) as ``sorl train`` settings: its ``env``, ``env_kwargs`` and ``settings``. Its
    budget, schedule, targets and presets belong to grids and are left out."""
    path = Path(path)
    recipe, _ = with_includes(path, {"include": include}, (path,))
    out: dict[str, Any] = copy.deepcopy(recipe.get("settings", {}))
    for k in ("env", "env_kwargs"):
        if k in recipe:
            out[k] = copy.deepcopy(recipe[k])
    return out


def train_config_file(path: str | Path, data: dict[str, Any]) -> dict[str, Any]:
    """A ``sorl train --config`` file's settings ``data`` with the recipe it ``include``s (if
    any, :func:`recipe_train_settings`) beneath them, tables merged key by key."""
    inc = data.get("include")
    own = {k: v for k, v in data.items() if k != "include"}
    if inc is None:
        return own
    if not isinstance(inc, str):
        raise GridError(f"{Path(path).name}: include must be a path (a string), got {inc!r}")
    return deep_merge(recipe_train_settings(path, inc), own)
