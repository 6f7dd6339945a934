"""A grid file's top-level fields, read and checked: the preset applied, the counts (seeds,
episodes, the evaluation schedule), the shared settings, the targets R*, the ``generalise``
tracks and the code pin. Each step is a pure function of the file's data that returns the
field's value or raises :class:`GridError` naming the field."""

from __future__ import annotations

import math
import re
from typing import Any

from sorl.experiments.plan.recipes import deep_merge
from sorl.experiments.plan.schema import OWNED, PRESET_KEYS, TOP, GridError, check_keys, check_type

#: The protocol's unseen tracks (docs/results/confirm/PROTOCOL.md): road tracks none of the
#: grids trains on; a TORCS grid's default ``generalise``.
TRACKS = ("road/alpine-1", "road/e-track-2", "road/e-track-3", "road/spring", "road/wheel-2")

#: The grid's counts: field → (default, least value allowed).
COUNTS = {
    "seeds": (5, 1),
    "first_seed": (0, 0),
    "episodes": (0, 1),
    "eval_every": (10, 1),
    "eval_episodes": (1, 1),
    "confirm_evals": (3, 0),
    "trace_every": (0, 0),
    "checkpoint_every": (10, 1),
}


def apply_preset(where: str, raw: dict[str, Any], preset: str) -> dict[str, Any]:
    """The grid file's fields (its recipes merged in: ``raw``) with ``[preset.<preset>]``
    merged over them, every preset of the file checked and the required fields present."""
    presets = raw.get("preset", {})
    for pname, pdata in presets.items():
        check_type(where, f"preset.{pname}", pdata, dict)
        check_keys(f"{where}: [preset.{pname}]", pdata, PRESET_KEYS)
        for k, v in pdata.items():
            check_type(f"{where}: [preset.{pname}]", k, v, TOP[k])
    if preset not in presets:
        raise GridError(f"{where}: unknown preset {preset!r}; this grid has "
                        f"{', '.join(presets) or 'none'}")
    data = deep_merge({k: v for k, v in raw.items() if k != "preset"}, presets[preset])
    for req in ("name", "env", "variant", "target"):
        if req not in data:
            raise GridError(f"{where}: missing field {req!r}")
    return data


def grid_counts(where: str, preset: str, data: dict[str, Any],
                seeds: int | None) -> dict[str, int]:
    """Each field of :data:`COUNTS` (its default where not given), at least its minimum;
    ``seeds`` (``--seeds``) replaces the file's seeds."""
    counts = {k: data.get(k, default) for k, (default, _lo) in COUNTS.items()}
    for k, v in counts.items():
        lo = COUNTS[k][1]
        if v < lo:
            raise GridError(f"{where} (preset {preset}): {k} must be >= {lo}, got {v}")
    if seeds is not None:
        if seeds < 1:
            raise GridError(f"--seeds must be >= 1, got {seeds}")
        counts["seeds"] = seeds
    return counts


def grid_settings(where: str, data: dict[str, Any]) -> dict[str, Any]:
    """The settings every variant shares (``settings``), none that the grid sets itself."""
    settings = data.get("settings", {})
    owned = sorted(set(settings) & OWNED)
    if owned:
        raise GridError(f"{where}: settings.{owned[0]} is set by the grid itself; use the "
                        "top-level field (or remove it)")
    return settings


def grid_targets(where: str, data: dict[str, Any]) -> dict[str, Any]:
    """R* per reward (``target``; a single number is the ``default`` reward's), each finite."""
    target = data["target"]
    if not isinstance(target, dict):
        target = {"default": target}
    for k, v in target.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise GridError(f"{where}: target.{k} must be a finite number, got {v!r}")
    return target


def targets_at(where: str, data: dict[str, Any], target: dict[str, Any]
               ) -> dict[str, dict[int, float]]:
    """``target_at``, checked: per reward of ``target``, R* at steps the evaluations record
    (``settings.eval_marks``)."""
    marks = set(data.get("settings", {}).get("eval_marks", []))
    out: dict[str, dict[int, float]] = {}
    for reward, at in data.get("target_at", {}).items():
        if reward not in target:
            raise GridError(f"{where}: target_at.{reward}: target has no {reward!r} entry")
        if not isinstance(at, dict):
            raise GridError(f"{where}: target_at.{reward} must be a table of step = R*, got "
                            f"{at!r}")
        out[reward] = {}
        for k, v in at.items():
            if not str(k).isdigit() or int(k) not in marks:
                raise GridError(f"{where}: target_at.{reward}.{k}: evaluations record no return "
                                f"at step {k}; add it to settings.eval_marks")
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise GridError(f"{where}: target_at.{reward}.{k} must be a finite number, got "
                                f"{v!r}")
            out[reward][int(k)] = float(v)
    return out


def code_pin(where: str, preset: str, data: dict[str, Any]) -> str:
    """The commit the grid must train on (``code``; "": any), a git commit's hex digits."""
    code = str(data.get("code", ""))
    if code and not re.fullmatch(r"[0-9a-f]{7,40}", code):
        raise GridError(f"{where} (preset {preset}): code must be a git commit (7-40 hex "
                        f"digits) or \"\" for any, got {code!r}")
    return code


def generalise_tracks(where: str, data: dict[str, Any]) -> tuple[str, ...]:
    """The grid's ``generalise`` tracks: by default, on TORCS, the protocol's five road tracks
    (docs/results/confirm/PROTOCOL.md); ``generalise = []`` turns it off."""
    tracks = data.get("generalise")
    if tracks is None:
        return TRACKS if "Torcs" in str(data.get("env", "")) else ()
    if not all(isinstance(t, str) for t in tracks):
        raise GridError(f"{where}: generalise must be a list of track names such as "
                        "\"road/spring\"")
    return tuple(tracks)
