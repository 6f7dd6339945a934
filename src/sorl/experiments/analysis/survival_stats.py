"""Survival analysis of "episodes to convergence, censored at the horizon H" (docs/metrics.md,
"Survival analysis"): Kaplan-Meier curves per arm, a one-sided log-rank test, the restricted
mean survival time (RMST) at H with a bootstrap interval, Fisher's exact test on "converged by
H", and Holm's correction over the comparisons of a claim.

The "event" is convergence and the survival function S(t) is P(not yet converged after t
episodes), so a *lower* curve is better. A run that never converged is right-censored at its
``episode`` (the budget H). The estimators and tests are SciPy's (``scipy.stats.ecdf`` with
``CensoredData``, ``logrank``, ``fisher_exact``); only the integral of the KM step function
(RMST), the bootstrap loop around it and Holm's step-down adjustment are written here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats as st

from sorl.experiments.analysis.stats import CONFIDENCE, Interval

#: Bootstrap replications of the RMST difference (each one is two KM fits).
REPS = 2000
SUPPORTED, NOT_SUPPORTED = "supported", "not supported"


def _arm(times: Sequence[float], converged: Sequence[bool]) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(times, np.float64).ravel()
    c = np.asarray(converged, bool).ravel()
    if t.size == 0 or t.shape != c.shape or not np.all(np.isfinite(t)) or np.any(t < 0):
        raise ValueError("times must be a non-empty array of finite numbers >= 0, one "
                         "converged flag each")
    return t, c


def censored(times: Sequence[float], converged: Sequence[bool]) -> st.CensoredData:
    """The runs as SciPy's censored sample: converged runs are events, the others are
    right-censored at their time (the horizon)."""
    t, c = _arm(times, converged)
    return st.CensoredData(uncensored=t[c], right=t[~c])


def survival(times: Sequence[float], converged: Sequence[bool], at: Sequence[float]
             ) -> np.ndarray:
    """Kaplan-Meier estimate of P(not converged after t episodes) at each t of ``at``."""
    t, c = _arm(times, converged)
    x = np.asarray(at, np.float64)
    if not c.any():  # no event: S = 1 everywhere (SciPy's estimate is the same)
        return np.ones_like(x)
    return np.asarray(st.ecdf(censored(t, c)).sf.evaluate(x), np.float64)


def km_steps(times: Sequence[float], converged: Sequence[bool], horizon: float
             ) -> tuple[np.ndarray, np.ndarray]:
    """The KM curve as step corners from 0 to ``horizon`` (for ``plt.step(where="post")``)."""
    t, c = _arm(times, converged)
    ev = np.unique(t[c & (t <= horizon)])
    x = np.concatenate([[0.0], ev, [float(horizon)]])
    return x, survival(t, c, x)


def median(times: Sequence[float], converged: Sequence[bool]) -> float | None:
    """The first t with S(t) <= 1/2 (episodes by which half the runs converged), or None when
    the curve does not reach 1/2."""
    t, c = _arm(times, converged)
    ev = np.unique(t[c])
    if ev.size == 0:
        return None
    s = survival(t, c, ev)
    hit = ev[s <= 0.5 + 1e-12]
    return float(hit[0]) if hit.size else None


def rmst(times: Sequence[float], converged: Sequence[bool], horizon: float) -> float:
    """Restricted mean survival time at ``horizon``: the area under the KM curve from 0 to H,
    the expected episodes to convergence when not converging counts as H (lower is better)."""
    x, s = km_steps(times, converged, horizon)
    return float(np.sum(s[:-1] * np.diff(x)))


def rmst_difference(
    arm: tuple[Sequence[float], Sequence[bool]], base: tuple[Sequence[float], Sequence[bool]],
    horizon: float, *, reps: int = REPS, seed: int = 0,
) -> Interval:
    """RMST(arm) - RMST(base) at ``horizon`` (negative: the arm converges sooner) with its 95%
    percentile bootstrap interval; the runs of each arm are resampled with replacement,
    independently, with a fixed seed."""
    ta, ca = _arm(*arm)
    tb, cb = _arm(*base)
    point = rmst(ta, ca, horizon) - rmst(tb, cb, horizon)
    if min(ta.size, tb.size) < 2:
        return Interval(point, point, point)  # one run cannot be resampled
    rng = np.random.default_rng(seed)
    d = np.empty(reps)
    for i in range(reps):
        ia = rng.integers(0, ta.size, ta.size)
        ib = rng.integers(0, tb.size, tb.size)
        d[i] = rmst(ta[ia], ca[ia], horizon) - rmst(tb[ib], cb[ib], horizon)
    q = (1 - CONFIDENCE) / 2
    lo, hi = np.quantile(d, [q, 1 - q])
    return Interval(point, min(float(lo), point), max(float(hi), point))


def logrank_sooner(arm: tuple[Sequence[float], Sequence[bool]],
                   base: tuple[Sequence[float], Sequence[bool]]) -> tuple[float, float]:
    """One-sided log-rank test of "the arm converges sooner than the baseline" (its convergence
    rate is greater at some times: SciPy's ``alternative="greater"`` with the arm first).
    Returns (Z, p); Z = (O - E) / sqrt(V) of the arm's convergences, Z² the usual chi-square.
    NaN when no run of either arm converged (nothing to compare)."""
    (ta, ca), (tb, cb) = _arm(*arm), _arm(*base)
    if not ca.any() and not cb.any():
        return float("nan"), float("nan")
    res = st.logrank(censored(ta, ca), censored(tb, cb), alternative="greater")
    return float(res.statistic), float(res.pvalue)


def fisher_converged(arm_converged: Sequence[bool], base_converged: Sequence[bool]
                     ) -> tuple[float, float]:
    """One-sided Fisher's exact test of "more runs of the arm converged by H than of the
    baseline" on the 2×2 table [[arm converged, not], [baseline converged, not]]; (odds ratio,
    p)."""
    a, b = np.asarray(arm_converged, bool), np.asarray(base_converged, bool)
    table = [[int(a.sum()), int((~a).sum())], [int(b.sum()), int((~b).sum())]]
    res = st.fisher_exact(table, alternative="greater")
    return float(res.statistic), float(res.pvalue)


def holm(pvalues: Sequence[float]) -> list[float]:
    """Holm's step-down adjusted p-values (family-wise error rate); NaN counts as 1."""
    p = np.asarray([1.0 if not math.isfinite(x) else x for x in pvalues], np.float64)
    m = p.size
    order = np.argsort(p, kind="stable")
    adj = np.minimum(1.0, np.maximum.accumulate((m - np.arange(m)) * p[order]))
    out = np.empty(m)
    out[order] = adj
    return [float(x) for x in out]


@dataclass(frozen=True)
class Comparison:
    """One arm against the baseline on the primary endpoint, with the claim's verdict."""

    arm: str
    baseline: str
    n: tuple[int, int]
    converged: tuple[int, int]
    median: tuple[float | None, float | None]
    rmst: tuple[float, float]
    rmst_diff: Interval
    z: float
    p_logrank: float
    p_fisher: float
    p_holm: float
    verdict: str


def compare(
    arms: dict[str, tuple[Sequence[float], Sequence[bool]]],
    pairs: Sequence[tuple[str, str]], horizon: float, *, alpha: float = 0.05,
    correction: str = "holm", reps: int = REPS, seed: int = 0,
) -> list[Comparison]:
    """Every (arm, baseline) pair of a claim: "supported" when the one-sided log-rank p, Holm-
    adjusted over the pairs (``correction = "none"``: as is), is below ``alpha``."""
    if correction not in ("holm", "none"):
        raise ValueError(f"correction must be 'holm' or 'none', got {correction!r}")
    raw = []
    for a, b in pairs:
        (ta, ca), (tb, cb) = arms[a], arms[b]
        z, p = logrank_sooner((ta, ca), (tb, cb))
        _, pf = fisher_converged(ca, cb)
        raw.append((a, b, z, p, pf))
    adj = holm([r[3] for r in raw]) if correction == "holm" else [
        1.0 if not math.isfinite(r[3]) else r[3] for r in raw]
    out = []
    for (a, b, z, p, pf), ph in zip(raw, adj, strict=True):
        (ta, ca), (tb, cb) = arms[a], arms[b]
        out.append(Comparison(
            a, b, (len(ta), len(tb)), (int(np.sum(ca)), int(np.sum(cb))),
            (median(ta, ca), median(tb, cb)), (rmst(ta, ca, horizon), rmst(tb, cb, horizon)),
            rmst_difference((ta, ca), (tb, cb), horizon, reps=reps, seed=seed), z, p, pf, ph,
            SUPPORTED if ph < alpha else NOT_SUPPORTED))
    return out
