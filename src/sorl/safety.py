"""Crash figures weighted by exposure, as pure functions of a run's episode and evaluation records.

A rate per training episode saturates where almost every episode ends early (a crash ends the
episode: short episodes make many crashes per 1000 episodes whatever the policy), so the safety
figures here count crashes against the exposure that produced them: training steps and
kilometres driven. Shared by the trainer (``summary.json``) and the report, so that both give the
same numbers; each figure is defined in ``docs/metrics.md``.

A record with ``cut`` (an episode cut by a stop or by the step budget, ``"stop"`` or ``"budget"``)
is censored: its steps and metres count as exposure, it is neither a crash nor a survival.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

Records = Sequence[dict[str, Any]]

#: Every reason the TORCS env ends an episode early (``info["termination"]``, docs/torcs.md);
#: a Gymnasium env without the key is ``"terminated"``.
TORCS_TERMINATIONS = ("off_track", "collision", "stuck", "backwards", "race_ended")
UNNAMED = "terminated"


def eval_passes(ev: dict[str, Any], target: float) -> bool:
    """One evaluation (noise-free, gate-free) survived the max-allowed step and reached R*
    (``target``); one the simulator cut short never passes."""
    ret = ev.get("eval_return")
    return (ret is not None and float(ev.get("eval_survived") or 0.0) >= 1.0
            and float(ret) >= target and not ev.get("sim_failure"))  # fmt: skip


def is_crash(ep: dict[str, Any]) -> bool:
    """An early termination (the env's ``terminated``), not a cut episode."""
    return bool(ep.get("terminated")) and not ep.get("cut")


def cause(ep: dict[str, Any]) -> str:
    """How a crash ended, named as the env names it."""
    return str(ep.get("termination") or UNNAMED)


def completed(episodes: Records) -> list[dict[str, Any]]:
    """The records of episodes that happened once: without those cut by a stop (the resumed run
    plays that episode index again)."""
    return [e for e in episodes if e.get("cut") != "stop"]


def uncut(episodes: Records) -> list[dict[str, Any]]:
    """Episodes that ended by themselves (a crash, the max-allowed step, a simulator failure):
    without those cut by a stop or the step budget, which are censored."""
    return [e for e in episodes if not e.get("cut")]


def metres(ep: dict[str, Any]) -> float | None:
    """Distance raced in the episode (``end_distance``, never negative), or None unlogged."""
    d = ep.get("end_distance")
    return None if d is None else max(0.0, float(d))


def _rate(n: float, per: float | None, unit: float) -> float | None:
    return None if not per else round(unit * n / per, 4)


def exposure(episodes: Records) -> dict[str, Any]:
    """Crashes, training steps, km driven and censored episodes of a run's records."""
    steps = sum(int(e.get("length") or 0) for e in episodes)
    ms = [metres(e) for e in episodes]
    km = sum(m for m in ms if m is not None) / 1000.0 if any(m is not None for m in ms) else None
    return {"crashes": sum(is_crash(e) for e in episodes), "steps": steps,
            "km": None if km is None else round(km, 4),
            "censored": sum(bool(e.get("cut")) for e in episodes)}  # fmt: skip


def rates(crashes: int, steps: int, km: float | None) -> dict[str, float | None]:
    """Crashes per 100k training steps and per km driven (None without exposure)."""
    return {"per_100k_steps": _rate(crashes, steps, 1e5), "per_km": _rate(crashes, km, 1.0)}


def crashes_before(episodes: Records, episode: int | None) -> int | None:
    """Crashes in the training episodes done before ``episode`` (an evaluation's ``episode``:
    the count of training episodes before it); None when it never came (censored)."""
    if episode is None:
        return None
    return sum(is_crash(e) for e in completed(episodes) if int(e["episode"]) < episode)


def by_cause(episodes: Records, names: Sequence[str] = ()) -> dict[str, dict[str, Any]]:
    """Per way of ending early (``names`` first, then any other the records hold): the count and
    its rates against the run's whole exposure."""
    ex = exposure(episodes)
    counts = {n: 0 for n in names}
    for e in episodes:
        if is_crash(e):
            counts[cause(e)] = counts.get(cause(e), 0) + 1
    return {k: {"crashes": n, **rates(n, ex["steps"], ex["km"])} for k, n in counts.items()}


def safety(episodes: Records, passes: int | None = None,
           first_pass_episode: int | None = None) -> dict[str, Any]:  # fmt: skip
    """The run's safety figures for ``summary.json`` and the report: exposure, the two rates,
    the rate per 1000 training episodes (kept, labelled as what it is), crashes before the first
    passing evaluation, passing evaluations per 1000 crashes (``passes``: their count) and the
    split by cause."""
    ex = exposure(episodes)
    out: dict[str, Any] = {**ex, **rates(ex["crashes"], ex["steps"], ex["km"])}
    out["per_1000_episodes"] = _rate(ex["crashes"], len(uncut(episodes)), 1000.0)
    out["crashes_before_first_pass"] = crashes_before(episodes, first_pass_episode)
    if passes is not None:
        out["passes"] = passes
        out["passes_per_1000_crashes"] = _rate(passes, ex["crashes"], 1000.0)
    out["causes"] = by_cause(episodes)
    return out
