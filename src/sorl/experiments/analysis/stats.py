"""Across-seed statistics: interquartile means, 95% stratified bootstrap confidence intervals,
probability of improvement, and the claim verdicts.

The definitions are rliable's (Agarwal et al. 2021): IQM = 25%-trimmed mean of the runs'
scores (``scipy.stats.trim_mean``), probability of improvement = P(X > Y) over all pairs of
runs with ties counting 1/2 (the Mann-Whitney U statistic / (n m)), percentile intervals. The
resampling is ``scipy.stats.bootstrap`` (vectorised). Each comparison here is one task (one
reward), so rliable's stratified bootstrap reduces to resampling the runs of each variant with
replacement, independently per variant. rliable itself is not used at run time: its bootstrap
(arch's) loops in Python at ~1 ms per replicate (10 s per interval on this machine, minutes per
report) and arch < 8 breaks under pandas 3; ``tests/experiments`` checks that both give the same
intervals.

Episodes to convergence of a censored run (never converged) enter at the budget: the statistic
is then a lower bound, and the report says so. The verdict rules are in ``docs/metrics.md``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats as st

#: Bootstrap replications (rliable's default is 50 000; the vectorised bootstrap makes that
#: cheap: ~0.03 s per interval for a handful of seeds).
REPS = 50_000
CONFIDENCE = 0.95

SUPPORTED, NOT_SUPPORTED, INCONCLUSIVE = "supported", "not supported", "inconclusive"


def _scores(x: Sequence[float]) -> np.ndarray:
    a = np.asarray(x, np.float64).ravel()
    if a.size == 0 or not np.all(np.isfinite(a)):
        raise ValueError("scores must be a non-empty array of finite numbers")
    return a


def _iqm(x: np.ndarray, axis: int = -1) -> np.ndarray:
    return st.trim_mean(x, 0.25, axis=axis)


def _pi(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    x, y = np.moveaxis(x, axis, -1), np.moveaxis(y, axis, -1)
    d = x[..., :, None] - y[..., None, :]
    return ((d > 0) + 0.5 * (d == 0)).mean(axis=(-1, -2))


@dataclass(frozen=True)
class Interval:
    """A point estimate with its 95% bootstrap confidence interval."""

    point: float
    low: float
    high: float

    def fmt(self, digits: int = 0, prefix: str = "") -> str:
        f = f"{{:.{digits}f}}"
        return f"{prefix}{f.format(self.point)} [{f.format(self.low)}, {f.format(self.high)}]"


def _bootstrap(data: tuple[np.ndarray, ...], stat, reps: int, seed: int) -> Interval:  # type: ignore[no-untyped-def]
    point = float(stat(*data))
    if any(d.size < 2 for d in data):
        # one run cannot be resampled: the interval is the point (and says nothing)
        return Interval(point, point, point)
    res = st.bootstrap(data, stat, vectorized=True, paired=False, n_resamples=reps,
                       confidence_level=CONFIDENCE, method="percentile",
                       rng=np.random.default_rng(seed))
    lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
    return Interval(point, min(lo, point), max(hi, point))


def iqm(x: Sequence[float], reps: int = REPS, seed: int = 0) -> Interval:
    """Interquartile mean of per-run scores with its 95% bootstrap CI."""
    return _bootstrap((_scores(x),), _iqm, reps, seed)


def probability_of_improvement(
    x: Sequence[float], y: Sequence[float], *, lower_is_better: bool = False,
    reps: int = REPS, seed: int = 0,
) -> Interval:
    """P(a run of X scores better than a run of Y) (ties count 1/2), with its 95% CI; the runs
    of X and of Y are resampled independently."""
    sx, sy = _scores(x), _scores(y)
    if lower_is_better:
        sx, sy = -sx, -sy
    return _bootstrap((sx, sy), _pi, reps, seed)


def iqm_is_lower_bound(values: Sequence[float], censored: Sequence[bool]) -> bool:
    """Whether a censored run falls in the middle 50% that the IQM averages (so the true IQM
    of episodes to convergence may be larger than the one computed at the budget)."""
    v = np.asarray(values, np.float64)
    c = np.asarray(censored, bool)
    n = len(v)
    if n == 0 or not c.any():
        return False
    order = np.argsort(v, kind="stable")
    lo, hi = int(np.floor(0.25 * n)), int(np.ceil(0.75 * n))
    middle = order[lo:hi] if hi > lo else order
    return bool(c[middle].any())


@dataclass(frozen=True)
class Verdict:
    """A claim's verdict and the one-line reason, computed from the intervals."""

    verdict: str
    reason: str

    def line(self) -> str:
        return f"{self.verdict} — {self.reason}"


def faster_verdict(
    improved: Sequence[float], improved_conv: Sequence[bool],
    baseline: Sequence[float], baseline_conv: Sequence[bool],
    *, names: tuple[str, str] = ("X", "Y"), reps: int = REPS,
) -> tuple[Verdict, Interval | None]:
    """Does X converge in fewer episodes than Y? From P(X faster than Y) and its 95% CI:
    supported if the CI lies above 1/2, not supported if below, else inconclusive; inconclusive
    as well when no run of either converged within the budget (nothing to compare)."""
    a, b = names
    if not any(improved_conv) and not any(baseline_conv):
        return Verdict(INCONCLUSIVE, f"no run of {a} or {b} converged within the budget"), None
    pi = probability_of_improvement(improved, baseline, lower_is_better=True, reps=reps)
    text = f"P({a} converges faster than {b}) = {pi.fmt(2)}"
    if pi.low > 0.5:
        return Verdict(SUPPORTED, text + ", CI above 0.5"), pi
    if pi.high < 0.5:
        return Verdict(NOT_SUPPORTED, text + ", CI below 0.5"), pi
    return Verdict(INCONCLUSIVE, text + ", CI contains 0.5"), pi


def all_of(verdicts: Sequence[Verdict], what: str) -> Verdict:
    """Supported if every part is, not supported if any part is not, else inconclusive."""
    vs = [v.verdict for v in verdicts]
    reasons = "; ".join(v.reason for v in verdicts)
    if vs and all(v == SUPPORTED for v in vs):
        return Verdict(SUPPORTED, f"{what}: {reasons}")
    if NOT_SUPPORTED in vs:
        return Verdict(NOT_SUPPORTED, f"{what}: {reasons}")
    return Verdict(INCONCLUSIVE, f"{what}: {reasons}")


def insensitive_verdict(
    shapes: dict[str, tuple[Sequence[float], Sequence[bool]]],
    baseline: tuple[str, Sequence[float], Sequence[bool]],
    *, reps: int = REPS,
) -> Verdict:
    """Is performance insensitive to the NA shape? Not supported if some pair of shapes differs
    (P(one converges faster than the other) has a 95% CI excluding 1/2); supported if no pair
    differs and every shape converges faster than the baseline (the 'faster' rule); else
    inconclusive."""
    names = list(shapes)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            (xa, ca), (xb, cb) = shapes[a], shapes[b]
            if not any(ca) and not any(cb):
                continue
            pi = probability_of_improvement(xa, xb, lower_is_better=True, reps=reps)
            if pi.low > 0.5 or pi.high < 0.5:
                return Verdict(NOT_SUPPORTED, f"P({a} converges faster than {b}) = "
                               f"{pi.fmt(2)} excludes 0.5: the shapes differ")
    bname, bx, bc = baseline
    parts = [faster_verdict(x, c, bx, bc, names=(n, bname), reps=reps)[0]
             for n, (x, c) in shapes.items()]
    if all(p.verdict == SUPPORTED for p in parts):
        return Verdict(SUPPORTED, "no pair of shapes differs and each converges faster than "
                       f"{bname}")
    return Verdict(INCONCLUSIVE, "no pair of shapes is shown to differ, but not every shape is "
                   f"shown faster than {bname}: " + "; ".join(p.reason for p in parts))
