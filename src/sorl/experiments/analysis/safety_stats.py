"""Safety across runs: crash rates weighted by exposure per arm (pooled and per run), their
paired differences (exact Wilcoxon signed-rank test and a bootstrap interval, as description),
crashes before a run's first escape and first pass, and what happens after a first pass.

Pure functions of :class:`~sorl.experiments.analysis.loading.Run` records; every figure is
defined in ``docs/metrics.md`` and per run in :mod:`sorl.safety`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats as sps

from sorl import safety
from sorl.experiments.analysis import metrics
from sorl.experiments.analysis.loading import Run

#: The per-run rates the tables compare: key in ``Run.m["safety"]`` -> what it is.
RATES = {"per_100k_steps": "crashes / 100k steps", "per_km": "crashes / km"}
#: Evaluations after a run's first pass over which its pass rate is read.
AFTER_PASS = 5
#: Least driving (km) a rate per km is read over: below it, a frozen car's 300 crashes over
#: 0.3 m would read 10^6 per km, a figure of the divisor, not of the driving.
MIN_KM = 1.0


@dataclass(frozen=True)
class ArmSafety:
    """One arm's crashes against its exposure, every complete run pooled, and per run."""

    runs: int
    crashes: int
    steps: int
    km: float | None
    pooled: dict[str, float | None]  # RATES pooled: sum of crashes / sum of exposure
    median: dict[str, float | None]  # RATES: median over runs
    per_1000_episodes: float | None  # mean of the runs' per-episode rates (the old figure)
    censored: int  # episodes cut by a stop or the step budget


def _median(xs: Sequence[float | None]) -> float | None:
    v = [x for x in xs if x is not None and math.isfinite(x)]
    return float(np.median(v)) if v else None


def km_read(km: float | None) -> float | None:
    """``km`` where a rate per km is read over it (at least :data:`MIN_KM`), else None."""
    return km if km is not None and km >= MIN_KM else None


def arm_safety(runs: Sequence[Run]) -> ArmSafety:
    """Pooled and median-run rates; a rate per km only over :data:`MIN_KM` or more (pooled:
    the arm's km; median: the runs that drove that far)."""
    s = [r.m["safety"] for r in runs]
    crashes, steps = sum(x["crashes"] for x in s), sum(x["steps"] for x in s)
    kms = [x["km"] for x in s if x["km"] is not None]
    km = float(sum(kms)) if kms else None
    per_ep = [x["per_1000_episodes"] for x in s if x["per_1000_episodes"] is not None]
    median = {"per_100k_steps": _median([x["per_100k_steps"] for x in s]),
              "per_km": _median([x["per_km"] for x in s if km_read(x["km"]) is not None])}
    return ArmSafety(len(runs), crashes, steps, km, safety.rates(crashes, steps, km_read(km)),
                     median,
                     float(np.mean(per_ep)) if per_ep else None,
                     sum(x["censored"] for x in s))  # fmt: skip


@dataclass(frozen=True)
class PairedDifference:
    """Per-pair differences arm - baseline of one per-run figure, described: their median and
    mean, a percentile bootstrap interval of the mean (pairs resampled), and the exact two-sided
    Wilcoxon signed-rank p (zero differences dropped, as Wilcoxon's original test does)."""

    n: int
    median: float
    mean: float
    ci: tuple[float, float]
    p_wilcoxon: float
    arm_higher: int  # pairs where the arm's figure is the larger


def paired_difference(arm: Sequence[float], base: Sequence[float], reps: int = 20_000,
                      seed: int = 0) -> PairedDifference | None:  # fmt: skip
    """None with fewer than 2 pairs whose figures are both finite."""
    d = np.asarray([a - b for a, b in zip(arm, base, strict=True)
                    if a is not None and b is not None and math.isfinite(a - b)], np.float64)
    if d.size < 2:
        return None
    if np.all(d == d[0]):
        ci = (float(d[0]), float(d[0]))
    else:
        res = sps.bootstrap((d,), np.mean, n_resamples=reps, method="percentile",
                            random_state=np.random.default_rng(seed))
        ci = (float(res.confidence_interval.low), float(res.confidence_interval.high))
    nz = d[d != 0]
    p = (float(sps.wilcoxon(nz, method="exact").pvalue) if nz.size else 1.0)
    return PairedDifference(int(d.size), float(np.median(d)), float(d.mean()), ci, p,
                            int(np.sum(d > 0)))


def crashes_before_escape(r: Run, escape_m: float, horizon: int) -> int | None:
    """Crashes in training before the run's first evaluation that raced ``escape_m`` by the
    horizon; None when it never did (censored)."""
    return safety.crashes_before(r.episodes, metrics.escape_episode(r.evals, escape_m, horizon))


@dataclass(frozen=True)
class AfterPass:
    """What a converged run's evaluations did after its first pass."""

    first_pass: int  # training episode of the first pass
    failed_again: bool  # any later evaluation of the run failed
    confirmed: bool  # it stopped at the convergence rule (K passes in a row)
    next_evals: int  # evaluations after the first pass, at most AFTER_PASS
    next_passes: int  # of those, how many passed


def after_pass(r: Run, target: float) -> AfterPass | None:
    """None for a run that never passed."""
    idx = next((i for i, e in enumerate(r.evals) if metrics.eval_passes(e, target)), None)
    if idx is None:
        return None
    later = r.evals[idx + 1:]
    nxt = later[:AFTER_PASS]
    return AfterPass(int(r.evals[idx]["episode"]),
                     any(not metrics.eval_passes(e, target) for e in later),
                     r.summary.get("stop_reason") == "converged", len(nxt),
                     sum(metrics.eval_passes(e, target) for e in nxt))  # fmt: skip


def relapse_summary(runs: Sequence[Run], target: float) -> dict[str, Any]:
    """Per arm: converged runs, how many failed an evaluation again after their first pass,
    how many were confirmed, and the pass rate over the next :data:`AFTER_PASS` evaluations
    (pooled: passes / evaluations; and the mean of the runs' own rates)."""
    aps = [a for a in (after_pass(r, target) for r in runs) if a is not None]
    n_ev = sum(a.next_evals for a in aps)
    own = [a.next_passes / a.next_evals for a in aps if a.next_evals]
    return {"converged": len(aps), "failed_again": sum(a.failed_again for a in aps),
            "confirmed": sum(a.confirmed for a in aps), "next_evals": n_ev,
            "next_passes": sum(a.next_passes for a in aps),
            "pooled_rate": sum(a.next_passes for a in aps) / n_ev if n_ev else None,
            "mean_rate": float(np.mean(own)) if own else None}  # fmt: skip
