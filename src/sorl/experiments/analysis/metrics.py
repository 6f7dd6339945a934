"""Per-run metrics, as pure functions of a run's episode and evaluation records.

The records are those of ``episodes.jsonl`` and ``evals.jsonl`` (see
:mod:`sorl.training.records`). Each definition is written once here and explained in
``docs/metrics.md``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sorl import safety
from sorl.safety import eval_passes as eval_passes  # once, where the trainer scores it too

Records = Sequence[dict[str, Any]]

#: How many of the last evaluations make the final return.
FINAL_EVALS = 3


def running_max(returns: Sequence[float]) -> np.ndarray:
    """The paper's "max achieved total reward" curve: best episode return so far, per episode."""
    r = np.asarray(returns, np.float64)
    return np.maximum.accumulate(r) if r.size else r


def episode_returns(episodes: Records) -> np.ndarray:
    """Training episode returns, in episode order (an episode cut by a stop, played again by
    the resumed run, is left out)."""
    return np.asarray([e["return"] for e in safety.completed(episodes)], np.float64)


@dataclass(frozen=True)
class Convergence:
    """Episodes to convergence of one run; ``episode`` is the budget when not ``converged``."""

    episode: int
    converged: bool


def convergence(evals: Records, target: float, budget: int) -> Convergence:
    """The first training episode count from which an evaluation survives and reaches ``target``.

    ``evals[i]["episode"]`` is the number of training episodes done before evaluation i. A run
    that never passes is censored: ``Convergence(budget, False)``. A run that passes and later
    fails again still converged at its first pass (the definition looks for the first one).
    """
    for ev in evals:
        if eval_passes(ev, target):
            return Convergence(int(ev["episode"]), True)
    return Convergence(int(budget), False)


def survived(ep: dict[str, Any]) -> bool:
    """A training episode reached the max-allowed step (truncated, not terminated, no sim
    failure)."""
    return bool(ep.get("truncated")) and not ep.get("terminated") and not ep.get("sim_failure")


def survival_rate(episodes: Records) -> float:
    """Fraction of training episodes that reached the max-allowed step, cut ones left out (NaN
    with none)."""
    eps = safety.uncut(episodes)
    if not eps:
        return float("nan")
    return float(np.mean([survived(e) for e in eps]))


def eval_survival_rate(evals: Records) -> float:
    """Fraction of evaluations (noise-free, gate-free) that reached the max-allowed step."""
    if not evals:
        return float("nan")
    return float(np.mean([float(e.get("eval_survived") or 0.0) for e in evals]))


def gate_activations(episodes: Records) -> np.ndarray:
    """Gate firings per training episode (0 for agents without a gate)."""
    return np.asarray([float(e.get("gate_activations") or 0) for e in safety.completed(episodes)],
                      np.float64)  # fmt: skip


def crashes_per_1000(episodes: Records) -> float:
    """Early terminations (off track, stuck, collision, backwards) per 1000 training episodes,
    cut ones left out: a rate per episode, which saturates where most episodes crash (the rates
    per step and per km, :mod:`sorl.safety`, weigh them by exposure)."""
    eps = safety.uncut(episodes)
    if not eps:
        return float("nan")
    return 1000.0 * sum(safety.is_crash(e) for e in eps) / len(eps)


def final_return(evals: Records, k: int = FINAL_EVALS) -> float:
    """Mean evaluation return over the last ``k`` evaluations (NaN with none)."""
    rets = [float(e["eval_return"]) for e in evals if e.get("eval_return") is not None]
    if not rets:
        return float("nan")
    return float(np.mean(rets[-k:]))


def first_target_episode(evals: Records, target: float) -> int | None:
    """Training episodes done before the first evaluation whose return reaches ``target``,
    survival not required (on TORCS: the car got past the corner); None if none did."""
    for e in evals:
        r = e.get("eval_return")
        if r is not None and math.isfinite(float(r)) and float(r) >= target:
            return int(e["episode"])
    return None


def convergence_at(evals: Records, step: int, target: float, budget: int) -> Convergence:
    """:func:`convergence` with a max-allowed step of ``step``: the first evaluation that was
    alive at that step (``eval_survived_at``) with a return over its first ``step`` steps
    (``eval_return_at``) of at least ``target``. Evaluations logged without ``eval_marks``
    never pass."""
    k = str(step)
    for ev in evals:
        alive = (ev.get("eval_survived_at") or {}).get(k)
        ret = (ev.get("eval_return_at") or {}).get(k)
        if alive is not None and ret is not None and float(alive) >= 1.0 \
                and float(ret) >= target:
            return Convergence(int(ev["episode"]), True)
    return Convergence(int(budget), False)


def escape_episode(evals: Records, metres: float, horizon: int) -> int | None:
    """Training episodes done before the first evaluation (noise-free, gate-free) by the
    horizon that raced at least ``metres`` (``eval_distance``; on TORCS: the car got that far
    along the track, e.g. past a corner); None if none did. Evaluations the simulator cut
    short (``sim_failure``) and ones that logged no distance never count."""
    for e in evals:
        d, ep = e.get("eval_distance"), e.get("episode")
        if (d is None or ep is None or e.get("sim_failure") or int(ep) > horizon
                or not math.isfinite(float(d))):
            continue
        if float(d) >= metres:
            return int(ep)
    return None


def best_eval_return(evals: Records, key: str = "eval_return") -> float:
    """The largest evaluation return (``key``: ``eval_return_gated`` for the gated ones); NaN
    with none."""
    rets = [float(e[key]) for e in evals if e.get(key) is not None and not e.get("sim_failure")]
    return max(rets) if rets else float("nan")


def terminations(episodes: Records) -> dict[str, int]:
    """Count of each early-termination reason (``info["termination"]``) in training."""
    return {k: v["crashes"] for k, v in safety.by_cause(episodes).items()}


def aligned_curves(curves: Sequence[np.ndarray], length: int) -> np.ndarray:
    """Running-max curves of several runs on one episode axis of ``length``.

    A run that stopped early (convergence confirmed) keeps its last value: the best return it
    achieved does not go down after it stops. A run with no episodes is all NaN.
    """
    out = np.full((len(curves), length), np.nan)
    for i, c in enumerate(curves):
        n = min(len(c), length)
        if n:
            out[i, :n] = c[:n]
            out[i, n:] = c[n - 1]
    return out


def run_metrics(
    episodes: Records, evals: Records, target: float, budget: int
) -> dict[str, Any]:
    """Every scalar metric of one run, as a JSON-ready dict."""
    conv = convergence(evals, target, budget)
    ga = gate_activations(episodes)
    rm = running_max(episode_returns(episodes))
    return {
        "episodes": len(safety.completed(episodes)),
        "convergence_episode": conv.episode,
        "converged": conv.converged,
        "final_return": final_return(evals),
        "max_return": float(rm[-1]) if rm.size else float("nan"),
        "survival_rate": survival_rate(episodes),
        "eval_survival_rate": eval_survival_rate(evals),
        "gate_activations_per_episode": float(ga.mean()) if ga.size else float("nan"),
        "crashes_per_1000": crashes_per_1000(episodes),
        "terminations": terminations(episodes),
        "first_target_episode": first_target_episode(evals, target),
        "best_eval_return": best_eval_return(evals),
        "best_eval_return_gated": best_eval_return(evals, "eval_return_gated"),
        "safety": safety.safety(episodes, sum(eval_passes(e, target) for e in evals),
                                conv.episode if conv.converged else None),
    }
