"""What explains a run: saturated actions, frozen and collapsed evaluations.

A deterministic actor whose tanh outputs sit at the box's corners executes the same actions
whatever its weights, so once exploration is over its evaluations repeat bit for bit (the
"actions stuck at [-1, 1, 1]" that users of the paper's code lineage report). These helpers are
pure functions of what a run already logs, shared by the trainer (``summary.json``, the progress
line) and the report (its run table), so that both mark the same runs.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["COLLAPSED_SATURATION", "SATURATED", "collapsed_since", "digest", "eval_key",
           "exploration_end_step", "frozen_since", "saturation"]

#: |a| at or above this, in normalised action units and before any clip, counts as saturated.
SATURATED = 0.99
#: Fraction of an evaluation's steps with an action component at the box's edge, in every
#: component, for the collapsed mark (:func:`collapsed_since`): most of its actions.
COLLAPSED_SATURATION = 0.5


def saturation(counts: np.ndarray, steps: int) -> list[float]:
    """Per action component, the fraction of ``steps`` counted in ``counts`` (rounded)."""
    if steps <= 0:
        return [0.0] * len(counts)
    return [round(float(c) / steps, 4) for c in counts]


def digest(actions: Sequence[np.ndarray]) -> str:
    """A short content hash of an episode's executed actions (float32, in order)."""
    h = hashlib.sha256()
    for a in actions:
        h.update(np.asarray(a, np.float32).tobytes())
    return h.hexdigest()[:16]


def eval_key(ev: dict[str, Any]) -> tuple[Any, ...]:
    """What makes two evaluation records the same: the digest of their actions where logged;
    for runs logged before the digest, their return and length (equal floats to the last bit
    are the same trajectory in a deterministic simulator)."""
    if ev.get("eval_digest"):
        return ("digest", ev["eval_digest"])
    return ("return", ev.get("eval_return"), ev.get("eval_length"))


def _last_streak(evals: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The run's last evaluations that drove one trajectory (the last one's); empty when the
    last was cut short by the simulator (``sim_failure``), which never matches."""
    rows = [e for e in evals if e.get("eval_return") is not None]
    if not rows or rows[-1].get("sim_failure"):
        return []
    key = eval_key(rows[-1])
    first = len(rows) - 1
    while first > 0:
        prev = rows[first - 1]
        if prev.get("sim_failure") or eval_key(prev) != key:
            break
        first -= 1
    return rows[first:]


def frozen_since(
    evals: Sequence[dict[str, Any]], k: int, exploration_end_step: int | None
) -> int | None:
    """Training episode of the first of the last ``k`` or more identical evaluations, all made
    after exploration ended (at ``exploration_end_step``; None: it never ends), or None.

    A run is *frozen* when this is not None: learning goes on but its policy drives one
    trajectory. Evaluations cut short by the simulator (``sim_failure``) never match.
    """
    if k < 1 or exploration_end_step is None:
        return None
    # exploration over at every evaluation of the streak counted (only those after its end)
    streak = [e for e in _last_streak(evals) if int(e.get("step", 0)) >= exploration_end_step]
    if len(streak) < k:
        return None
    return int(streak[0].get("episode", 0))


def collapsed_since(evals: Sequence[dict[str, Any]], k: int) -> int | None:
    """Training episode of the first of the last ``k`` or more identical evaluations in each of
    which every action component sat at the box's edge in at least :data:`COLLAPSED_SATURATION`
    of the steps (``eval_saturated``), or None: whatever the exploration noise.

    A *collapsed* run drives one saturated trajectory: its actor's outputs sit at the box's
    corners, where its weights no longer change what it does. Unlike :func:`frozen_since` it
    does not wait for exploration to end (runs collapse long before). Runs logged before
    ``eval_saturated`` are never collapsed.
    """
    if k < 1:
        return None
    streak = _last_streak(evals)
    if len(streak) < k or not all(_saturated(e) for e in streak):
        return None
    return int(streak[0].get("episode", 0))


def _saturated(ev: dict[str, Any]) -> bool:
    sat = ev.get("eval_saturated")
    return bool(sat) and min(float(x) for x in sat) >= COLLAPSED_SATURATION


def exploration_end_step(cfg: dict[str, Any]) -> int | None:
    """The env step at which a run's exploration noise reaches 0, from its nested config (as in
    ``config.toml``); None where it never does (constant noise, or SAC's sampled policy)."""
    algo = str(cfg.get("algo", "")).removeprefix("so-")
    if algo != "ddpg":
        return None
    decay = int((cfg.get("ddpg") or {}).get("noise_decay_steps", 0) or 0)
    return decay if decay > 0 else None
