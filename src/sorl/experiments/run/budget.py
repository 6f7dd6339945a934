"""Time budgets of ``sorl reproduce --time-budget DURATION`` / ``--until TIME``: parsing them,
and the pessimistic prediction of how long a run takes, from the rates measured in the
results directory (docs/reproduce.md, "Running in pieces").

A run's predicted duration is

    STARTUP_S + episodes left × steps per episode ÷ steps per second

with *steps per second* the slowest training rate (``steps / wall_s`` of ``summary.json``) of
the complete runs of the results directory (:data:`FALLBACK_STEPS_PER_S` before any is
complete) and *steps per episode* the largest mean episode length of those runs (the run's
``max_episode_steps`` before any is complete). A run starts only when its prediction fits in
what is left of the budget less its stop margin (:func:`stop_margin_s`); a run in flight is told
to stop at the first episode end after ``budget end - stop margin``. When a stopped run's
checkpoint is carried to the next piece (:mod:`sorl.experiments.run.carry`), a run starts when
:data:`CARRY_MIN_S` of training fits instead.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sorl.errors import SorlError

#: Training steps per second assumed before any run of the results directory is complete: below
#: the ~140 steps/s measured per pinned TORCS worker on the slowest 2-core machine seen (issue 11).
FALLBACK_STEPS_PER_S = 100.0
#: Steps per episode assumed when neither a complete run nor ``max_episode_steps`` gives one.
FALLBACK_EPISODE_STEPS = 1000
#: Seconds a run spends before its first step: worker process, JAX import and compilation,
#: simulator start, loading a checkpoint.
STARTUP_S = 60.0
#: Seconds reserved after the last episode of a stopped run: writing its checkpoint (the replay
#: buffer), closing the simulator, the worker exiting.
STOP_SLACK_S = 30.0
#: With carried checkpoints (``--commit-checkpoints``) a run need not end within the piece: it
#: starts when this much training after its start-up fits (less, if that is all it has left).
CARRY_MIN_S = 600.0


@dataclass(frozen=True)
class TimeBudget:
    """A piece's budget and the constants of its prediction: ``stop_at`` the Unix time it ends
    (0: no budget), ``startup_s`` and ``slack_s`` as :data:`STARTUP_S` and
    :data:`STOP_SLACK_S`, ``fallback_rate`` the steps/s before a run is complete, and
    ``rates_from`` results directories whose complete runs also inform the rates."""

    stop_at: float = 0.0
    startup_s: float = STARTUP_S
    slack_s: float = STOP_SLACK_S
    fallback_rate: float = FALLBACK_STEPS_PER_S
    rates_from: tuple[Path, ...] = ()


class BudgetError(SorlError, ValueError):
    """A --time-budget or --until value that cannot be read, or lies in the past."""


_UNITS = {"s": 1.0, "m": 60.0, "h": 3600.0, "d": 86400.0}


def parse_duration(text: str) -> float:
    """``90m``, ``2h``, ``1h30m``, ``3600s``, ``3600`` (seconds) → seconds (> 0)."""
    t = text.strip().lower().replace(" ", "")
    if re.fullmatch(r"\d+(\.\d+)?", t):
        s = float(t)
    elif t and re.fullmatch(r"(\d+(\.\d+)?[smhd])+", t):
        s = sum(float(n) * _UNITS[u] for n, u in re.findall(r"(\d+(?:\.\d+)?)([smhd])", t))
    else:
        raise BudgetError(f"--time-budget {text!r}: expected a duration such as 90m, 2h, "
                          "1h30m, 3600s or plain seconds")
    if not (s > 0 and math.isfinite(s)):
        raise BudgetError(f"--time-budget {text!r}: must be more than 0 s")
    return s


def parse_until(text: str, now: dt.datetime | None = None) -> float:
    """``21:30`` (local time: its next occurrence, today or tomorrow, as ``at`` reads it) or an
    ISO datetime (local unless it names a zone) → Unix time; refuses a datetime already past."""
    now = now or dt.datetime.now().astimezone()
    t = text.strip()
    m = re.fullmatch(r"(\d{1,2}):(\d{2})(?::(\d{2}))?", t)
    try:
        if m:
            when = now.replace(hour=int(m[1]), minute=int(m[2]), second=int(m[3] or 0),
                               microsecond=0)
            if when <= now:  # a session that runs past midnight: 00:25 is tonight's
                when += dt.timedelta(days=1)
        else:
            when = dt.datetime.fromisoformat(t)
            if when.tzinfo is None:
                when = when.replace(tzinfo=now.tzinfo)
    except ValueError:
        raise BudgetError(f"--until {text!r}: expected HH:MM (local time, its next "
                          "occurrence) or an ISO datetime such as 2026-12-20T21:30") from None
    if when <= now:
        raise BudgetError(f"--until {text!r}: {when.isoformat(timespec='seconds')} is already "
                          "past; give a later time (a date for tomorrow: 2026-12-21T08:00)")
    return when.timestamp()


@dataclass(frozen=True)
class Rates:
    """What the predictions use: measured in the complete runs of a results directory."""

    steps_per_s: float
    steps_per_episode: float | None  # None: no complete run yet (max_episode_steps is used)
    runs: int  # complete runs measured

    def describe(self) -> str:
        if not self.runs:
            return (f"{self.steps_per_s:.0f} steps/s (assumed: no complete run yet) and "
                    "max_episode_steps per episode")
        return (f"{self.steps_per_s:.0f} steps/s and {self.steps_per_episode:.0f} steps per "
                f"episode (the slowest rate and longest mean episode of {self.runs} complete "
                "run(s))")


def measure(
    results: Path, fallback_rate: float = FALLBACK_STEPS_PER_S, prior: tuple[Path, ...] = ()
) -> Rates:
    """The slowest training rate and the longest mean episode of the complete runs (those with
    ``summary.json``) under ``results/runs``; while there is none, of those under each ``prior``
    results directory (``--rates-from``: runs of another grid on the same env). The grid's own
    runs replace the prior ones: those may come from another machine or a machine shared with
    other work (the fidelity grid's ran at 52-162 steps/s), and their slowest would hold every
    later piece to it."""
    own = measure_dirs((results,), fallback_rate)
    return own if own.runs or not prior else measure_dirs(prior, fallback_rate)


def measure_dirs(dirs: tuple[Path, ...], fallback_rate: float = FALLBACK_STEPS_PER_S) -> Rates:
    """:func:`measure` over the complete runs of every results directory in ``dirs``."""
    rates: list[float] = []
    lengths: list[float] = []
    summaries = [p for d in dirs for p in (d / "runs").glob("*/summary.json")]
    for p in summaries:
        try:
            s = json.loads(p.read_text())
            steps, wall, eps = float(s["steps"]), float(s["wall_s"]), float(s["episodes"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if steps > 0 and wall > 0 and eps > 0:
            rates.append(steps / wall)
            lengths.append(steps / eps)
    if not rates:
        return Rates(fallback_rate, None, 0)
    return Rates(min(rates), max(lengths), len(rates))


def _max_steps(config: dict[str, Any]) -> int | None:
    ms = (config.get("env_kwargs") or {}).get("max_episode_steps")
    return int(ms) if ms else None


def episode_steps(config: dict[str, Any], rates: Rates) -> float:
    """Pessimistic steps per episode of a run with ``config``."""
    ms = _max_steps(config)
    if rates.steps_per_episode is not None:
        return min(rates.steps_per_episode, ms) if ms else rates.steps_per_episode
    return float(ms or FALLBACK_EPISODE_STEPS)


def predict_s(config: dict[str, Any], episodes_done: int, rates: Rates,
              startup_s: float = STARTUP_S) -> float:
    """Pessimistic seconds for a run with ``config`` to finish from ``episodes_done``."""
    left = max(int(config.get("episodes") or 0) - episodes_done, 0)
    return startup_s + left * episode_steps(config, rates) / rates.steps_per_s


def stop_margin_s(config: dict[str, Any], rates: Rates, slack_s: float = STOP_SLACK_S) -> float:
    """How long before the budget's end a run in flight is told to stop: it finishes the episode
    it is in and an evaluation that falls due (gated as well for survival agents), each of up to
    ``max_episode_steps``, then writes its checkpoint."""
    full = float(_max_steps(config) or episode_steps(config, rates))
    per_eval = int(config.get("eval_episodes") or 1) * (
        2 if str(config.get("algo", "")).startswith("so-") else 1)
    evals = per_eval if config.get("eval_every") else 0
    return slack_s + (1 + evals) * full / rates.steps_per_s


def clock(seconds: float) -> str:
    """``H:MM:SS``."""
    s = int(max(round(seconds), 0))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"
