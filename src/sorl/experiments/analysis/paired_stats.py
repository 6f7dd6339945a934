"""Statistics of a paired design (docs/metrics.md, "Paired design"): the arms' runs of one seed
share their random streams, so each seed is a pair (arm run, baseline run) and the comparison
is within pairs.

- **Primary**, per (pair, endpoint): the exact one-sided **McNemar** test on "the run met the
  endpoint by the horizon H" (``scipy.stats.binomtest`` on the discordant pairs), Holm's
  correction over every (pair, endpoint) test of a claim (:func:`survival_stats.holm`).
- **Secondary**, described: the time to the event (the training episode of the first
  evaluation that met it, censored at H) compared by a **log-rank test stratified by seed**
  (``statsmodels.duration.survfunc.survdiff``) and a **Cox model** with seed strata
  (``statsmodels.duration.hazard_regression.PHReg``), its hazard ratio with a 95% interval.
- **Design**: the exact power of the one-sided McNemar test for independent pairs, and the
  smallest rate of the arm it detects (:func:`power_mcnemar`, :func:`smallest_detectable`).

Pure functions of lists of flags and times; only the arm's observed-minus-expected events (the
sign of the one-sided log-rank Z, which ``survdiff`` does not return) is summed here.
"""

from __future__ import annotations

import itertools
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats as st

from sorl.experiments.analysis.survival_stats import NOT_SUPPORTED, SUPPORTED, holm

__all__ = [
    "NOT_SUPPORTED", "SUPPORTED", "Endpoint", "HazardRatio", "LogRank", "PairedComparison",
    "compare", "cox_hazard_ratio", "mcnemar_one_sided", "paired_counts", "power_mcnemar",
    "smallest_detectable", "stratified_logrank_sooner",
]  # fmt: skip

#: The step of the grid of the arm's rates :func:`smallest_detectable` searches.
RATE_STEP = 0.001


def _flags(arm: Sequence[bool], base: Sequence[bool]) -> tuple[np.ndarray, np.ndarray]:
    a, b = np.asarray(arm, bool).ravel(), np.asarray(base, bool).ravel()
    if a.shape != b.shape:
        raise ValueError(f"paired flags need one per pair in each arm, got {a.size} and "
                         f"{b.size}")
    return a, b


def paired_counts(arm: Sequence[bool], base: Sequence[bool]) -> tuple[int, int, int, int]:
    """The paired 2×2 table, pairs by position: (both, arm only, baseline only, neither)."""
    a, b = _flags(arm, base)
    return (int(np.sum(a & b)), int(np.sum(a & ~b)), int(np.sum(~a & b)),
            int(np.sum(~a & ~b)))


def mcnemar_one_sided(arm: Sequence[bool], base: Sequence[bool]) -> tuple[int, int, float]:
    """Exact one-sided McNemar test of "the arm meets the endpoint more often than the
    baseline", pairs by position: b = arm yes and baseline no, c = arm no and baseline yes;
    p = P(X >= b), X ~ Binomial(b + c, 1/2) (``scipy.stats.binomtest``); 1 when b + c = 0
    (no discordant pair: nothing tells the arms apart). Returns (b, c, p)."""
    _both, b, c, _neither = paired_counts(arm, base)
    if b + c == 0:
        return b, c, 1.0
    return b, c, float(st.binomtest(b, b + c, 0.5, alternative="greater").pvalue)


def mcnemar_two_sided(arm: Sequence[bool], base: Sequence[bool]) -> float:
    """Exact two-sided McNemar p (either arm more often), pairs by position, from statsmodels'
    ``mcnemar(table, exact=True)``; 1 without discordant pairs. Described beside the
    one-sided test, so that an effect against the hypothesis is seen too; no verdict."""
    from statsmodels.stats.contingency_tables import mcnemar

    both, b, c, neither = paired_counts(arm, base)
    if b + c == 0:
        return 1.0
    return float(mcnemar([[both, b], [c, neither]], exact=True).pvalue)


@dataclass(frozen=True)
class LogRank:
    """A one-sided stratified log-rank test of "the arm has the event sooner": chi2 (1 df),
    Z = ±sqrt(chi2) with the sign of the arm's observed − expected events, p = 1 − Φ(Z). NaN
    (and ``why``) when no stratum has an informative event."""

    chi2: float
    z: float
    p: float
    o_minus_e: float
    why: str = ""


def _times(times: Sequence[float], events: Sequence[bool], what: str
           ) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(times, np.float64).ravel()
    e = np.asarray(events, bool).ravel()
    if t.shape != e.shape or not np.all(np.isfinite(t)) or np.any(t < 0):
        raise ValueError(f"{what}: times must be finite numbers >= 0, one event flag each")
    return t, e


def _stacked(times_arm: Sequence[float], events_arm: Sequence[bool],
             times_base: Sequence[float], events_base: Sequence[bool],
             strata: Sequence[int]) -> tuple[np.ndarray, ...]:
    """Arm and baseline runs as one sample: time, status (1 event, 0 censored), group (1 arm,
    0 baseline), stratum. ``strata[i]`` is the stratum of run i of each arm (its seed)."""
    ta, ea = _times(times_arm, events_arm, "arm")
    tb, eb = _times(times_base, events_base, "baseline")
    s = np.asarray(strata).ravel()
    if not ta.size or ta.shape != tb.shape or s.shape != ta.shape:
        raise ValueError("a paired comparison needs one run of each arm per position and one "
                         f"stratum each, got {ta.size}, {tb.size} runs and {s.size} strata")
    return (np.concatenate([ta, tb]), np.concatenate([ea, eb]).astype(np.float64),
            np.concatenate([np.ones(ta.size), np.zeros(tb.size)]), np.concatenate([s, s]))


def _arm_o_minus_e(t: np.ndarray, status: np.ndarray, group: np.ndarray, strata: np.ndarray
                   ) -> float:
    """Σ over strata and event times of d_arm − d · n_arm / n (the log-rank's numerator)."""
    out = 0.0
    for s in np.unique(strata):
        k = strata == s
        ts, ds, gs = t[k], status[k] > 0, group[k] > 0
        for u in np.unique(ts[ds]):
            risk = ts >= u
            n, n1 = risk.sum(), (risk & gs).sum()
            d, d1 = (ds & (ts == u)).sum(), (ds & gs & (ts == u)).sum()
            if n > 1:
                out += float(d1 - d * n1 / n)
    return out


def stratified_logrank_sooner(
    times_arm: Sequence[float], events_arm: Sequence[bool], times_base: Sequence[float],
    events_base: Sequence[bool], strata: Sequence[int],
) -> LogRank:
    """The log-rank test stratified by ``strata`` (one per position, shared by the arm's and
    the baseline's run there: the seed), one-sided for "the arm has the event sooner". The
    chi-square is ``statsmodels.duration.survfunc.survdiff(time, status, group,
    strata=...)``'s; its sign is that of the arm's observed − expected events."""
    from statsmodels.duration.survfunc import survdiff

    t, status, group, strata_ = _stacked(times_arm, events_arm, times_base, events_base, strata)
    nan = float("nan")
    if not status.any():
        return LogRank(nan, nan, nan, 0.0, "no run of either arm had the event")
    oe = _arm_o_minus_e(t, status, group, strata_)
    try:
        with np.errstate(all="ignore"):
            chi2, _p2 = survdiff(t, status, group, strata=strata_)
    except np.linalg.LinAlgError:
        chi2 = nan
    chi2 = float(chi2)
    if not math.isfinite(chi2):
        return LogRank(nan, nan, nan, oe, "no stratum has an informative event (every event "
                       "is tied with its pair's or has no run left at risk beside it)")
    z = math.copysign(math.sqrt(max(chi2, 0.0)), oe) if oe != 0 else 0.0
    return LogRank(chi2, z, float(st.norm.sf(z)), oe)


@dataclass(frozen=True)
class HazardRatio:
    """The arm's hazard of the event relative to the baseline's (> 1: the arm has it sooner),
    with its 95% Wald interval."""

    hr: float
    lo: float
    hi: float


def cox_hazard_ratio(
    times_arm: Sequence[float], events_arm: Sequence[bool], times_base: Sequence[float],
    events_base: Sequence[bool], strata: Sequence[int],
) -> tuple[HazardRatio | None, str]:
    """A Cox model of the time to the event with the arm indicator as the only covariate and
    a baseline hazard per stratum (``PHReg(time, exog=arm, status=..., strata=...)``, Breslow
    ties): (the hazard ratio with its 95% interval, ""), or (None, why) when it cannot be
    fitted: no event, or a likelihood with no finite maximum (in every pair that tells the arms
    apart the same arm had the event first)."""
    from statsmodels.duration.hazard_regression import PHReg
    from statsmodels.tools.sm_exceptions import ConvergenceWarning

    t, status, group, strata_ = _stacked(times_arm, events_arm, times_base, events_base, strata)
    if not status.any():
        return None, "no run of either arm had the event"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            res = PHReg(t, group[:, None], status=status, strata=strata_, ties="breslow").fit()
            beta, se = float(res.params[0]), float(res.bse[0])
        except (ValueError, IndexError, np.linalg.LinAlgError) as e:
            return None, f"the Cox model could not be fitted ({type(e).__name__}: {e})"
    if any(issubclass(w.category, ConvergenceWarning) for w in caught) or not (
            math.isfinite(beta) and math.isfinite(se)):
        return None, ("no finite estimate: in every pair that tells the arms apart the same arm "
                      "had the event first (the likelihood grows without bound)")
    q = float(st.norm.ppf(0.975))
    return HazardRatio(math.exp(beta), math.exp(beta - q * se), math.exp(beta + q * se)), ""


# -- design ----------------------------------------------------------------------------------
def _critical(n_pairs: int, alpha: float) -> np.ndarray:
    """For each number d = 0..n_pairs of discordant pairs, the smallest b whose one-sided exact
    p P(Binomial(d, 1/2) >= b) is below ``alpha`` (d + 1 when none is)."""
    crit = np.zeros(n_pairs + 1, np.int64)
    for d in range(n_pairs + 1):
        b = np.arange(d + 1)
        hit = b[st.binom.sf(b - 1, d, 0.5) < alpha]  # d = 0: p = 1, never
        crit[d] = hit[0] if hit.size else d + 1
    return crit


def power_mcnemar(n_pairs: int, p_base: float, p_arm: float, alpha: float) -> float:
    """Exact power of the one-sided exact McNemar test at ``alpha`` (rejecting when p <
    alpha, as the verdicts do) with ``n_pairs`` independent pairs, each run meeting the endpoint
    independently, the baseline's with probability ``p_base``, the arm's ``p_arm``: a pair is
    discordant "arm only" with probability p_arm (1 − p_base), "baseline only" (1 − p_arm)
    p_base; the number D of discordant pairs is Binomial(n, their sum) and, given D = d, b is
    Binomial(d, their ratio). Power = Σ_d P(D = d) P(b >= crit(d))."""
    if n_pairs < 1 or not (0 <= p_base <= 1 and 0 <= p_arm <= 1):
        raise ValueError("power_mcnemar needs n_pairs >= 1 and probabilities in [0, 1]")
    return _power(n_pairs, p_base, p_arm, _critical(n_pairs, alpha))


def _power(n: int, p_base: float, p_arm: float, crit: np.ndarray) -> float:
    p10, p01 = p_arm * (1 - p_base), (1 - p_arm) * p_base
    pd = p10 + p01
    if pd <= 0:
        return 0.0
    d = np.arange(n + 1)
    reject = st.binom.sf(crit - 1, d, min(p10 / pd, 1.0))
    return float(np.sum(st.binom.pmf(d, n, pd) * reject))


def smallest_detectable(n_pairs: int, p_base: float, alpha: float, power: float = 0.8
                        ) -> float | None:
    """The smallest rate p_arm of the arm, on a grid of :data:`RATE_STEP`, at which the
    one-sided exact McNemar test reaches ``power`` (:func:`power_mcnemar`); None when even
    p_arm = 1 does not."""
    crit = _critical(n_pairs, alpha)
    for i in range(round(1 / RATE_STEP) + 1):
        p = round(i * RATE_STEP, 6)
        if _power(n_pairs, p_base, p, crit) >= power:
            return p
    return None


# -- a claim's comparisons -------------------------------------------------------------------
@dataclass(frozen=True)
class Endpoint:
    """One (arm, baseline) pair on one endpoint over the complete pairs: per pair (its seed),
    the episode of each run's event, or the horizon H with ``events`` False (censored)."""

    arm: str
    baseline: str
    endpoint: str
    seeds: tuple[int, ...]
    times_arm: tuple[float, ...]
    events_arm: tuple[bool, ...]
    times_base: tuple[float, ...]
    events_base: tuple[bool, ...]


@dataclass(frozen=True)
class PairedComparison:
    """An :class:`Endpoint` with its tests and the claim's verdict on it."""

    test: Endpoint
    counts: tuple[int, int, int, int]  # both, arm only, baseline only, neither
    b: int
    c: int
    p: float
    p_adjusted: float
    logrank: LogRank
    hazard_ratio: HazardRatio | None
    hr_why: str
    verdict: str
    #: :func:`mcnemar_two_sided`, described beside the verdict.
    p_two_sided: float = float("nan")


def compare(tests: Sequence[Endpoint], *, alpha: float = 0.05, correction: str = "holm"
            ) -> list[PairedComparison]:
    """Every (pair, endpoint) test of a claim: "supported" when its one-sided exact McNemar p,
    Holm-adjusted over all of them (``correction = "none"``: as is), is below ``alpha``."""
    if correction not in ("holm", "none"):
        raise ValueError(f"correction must be 'holm' or 'none', got {correction!r}")
    raw = [mcnemar_one_sided(x.events_arm, x.events_base) for x in tests]
    ps = [p for _b, _c, p in raw]
    adj = holm(ps) if correction == "holm" else ps
    out = []
    for x, (b, c, p), pa in zip(tests, raw, adj, strict=True):
        args = (x.times_arm, x.events_arm, x.times_base, x.events_base, x.seeds)
        hr, why = cox_hazard_ratio(*args)
        out.append(PairedComparison(x, paired_counts(x.events_arm, x.events_base), b, c, p, pa,
                                    stratified_logrank_sooner(*args), hr, why,
                                    SUPPORTED if pa < alpha else NOT_SUPPORTED,
                                    mcnemar_two_sided(x.events_arm, x.events_base)))
    return out


@dataclass(frozen=True)
class CochranQ:
    """Cochran's Q of k binary outcomes per block (seed): Q, its exact permutation p and the
    χ²(k − 1) p. NaN p's (and Q 0) when no block is discordant."""

    q: float
    p_exact: float
    p_chi2: float
    blocks: int


def cochran_q(outcomes: Sequence[Sequence[bool]]) -> CochranQ:
    """Cochran's Q over blocks (rows: one per seed, one outcome per arm). The exact p is the
    share of the within-block permutations of the outcomes (all k! per block, equally likely
    under no arm effect) whose Q is at least the observed; computed on the distribution of the
    column sums, block by block, so it is exact and fast for any number of seeds."""
    x = np.asarray(outcomes, dtype=np.int64)
    if x.ndim != 2 or x.shape[1] < 2:
        raise ValueError("cochran_q: one row per block, at least 2 arms")
    k, rows = x.shape[1], x.sum(axis=1)
    n = int(x.sum())
    den = k * n - int((rows**2).sum())
    if den == 0:  # every block concordant: nothing to compare
        return CochranQ(0.0, math.nan, math.nan, len(x))

    def q_of(cols: Sequence[int]) -> float:
        return (k - 1) * (k * sum(c * c for c in cols) - n * n) / den

    obs = q_of(x.sum(axis=0).tolist())
    dist: dict[tuple[int, ...], float] = {(0,) * k: 1.0}
    for r in rows:  # a block's arrangements: which r of the k arms met the endpoint
        arr = [tuple(int(i in s) for i in range(k)) for s in itertools.combinations(range(k), r)]
        nxt: dict[tuple[int, ...], float] = {}
        for cols, pr in dist.items():
            for a in arr:
                key = tuple(c + b for c, b in zip(cols, a, strict=True))
                nxt[key] = nxt.get(key, 0.0) + pr / len(arr)
        dist = nxt
    p = sum(pr for cols, pr in dist.items() if q_of(cols) >= obs - 1e-9)
    return CochranQ(float(obs), float(min(1.0, p)), float(st.chi2.sf(obs, k - 1)), len(x))
