"""The danger D as a predictor of crashes, scored from per-step traces (NumPy only, no JAX).

Target of step t (t = 0 .. n-1) of an n-step episode at horizon k: for an episode that ended
early (a crash) step t is positive when ``n - t <= k`` (the last step has n - t = 1) and negative
before. For any other episode (time limit, stop, simulator failure) the steps with
``n - t <= k`` are unknown (censored: what came after is not known) and left out; earlier steps
are negatives. Steps whose D is NaN (the first of an episode: D rates the previous pair) are left
out everywhere, the alarm's figures included.

The alarm (``fired``) warns of a crash when it is on within the last ``FAR_STEPS`` steps; on
earlier, or in an episode that did not end early, it is a false alarm.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.stats import rankdata

#: Horizons (steps) at which D is scored: 0.2 s, 1 s and 3 s at TORCS's 50 steps/s.
KS = (10, 50, 150)
#: Steps before an early end within which an alarm counts as a warning of that crash.
FAR_STEPS = 150
#: A warning this many steps ahead (2 s at 50 steps/s) counts in ``warned_100``.
WARN_AHEAD = 100
#: Thresholds at which :func:`operating_points` reads an alarm off D.
TAUS = (0.05, 0.1, 0.2, 0.4, 0.6)


@dataclasses.dataclass
class EpisodeSignal:
    """One episode's per-step D (NaN where unrated), alarm, and whether it ended early (a
    crash); optionally distance raced (m) and speed (km/h) per step, and where along the track
    it ended (``end_at``, m from the start line: TORCS's distFromStart) and how (``cause``, the
    environment's ``termination``). n = len(danger)."""

    danger: np.ndarray
    fired: np.ndarray
    early: bool
    raced: np.ndarray | None = None
    speed: np.ndarray | None = None
    end_at: float | None = None
    cause: str | None = None

    @property
    def n(self) -> int:
        return len(self.danger)

    @property
    def rated(self) -> bool:
        """Whether any step has a D (an agent without a survival layer has none)."""
        return bool(np.isfinite(np.asarray(self.danger, np.float64)).any())


def targets(n: int, early: bool, k: int) -> np.ndarray:
    """Per-step target at horizon ``k``: 1.0 positive, 0.0 negative, NaN unknown (censored)."""
    to_end = n - np.arange(n)
    near = to_end <= k
    if early:
        return near.astype(np.float64)
    return np.where(near, np.nan, 0.0)


def _pairs(scores: Any, labels: Any) -> tuple[np.ndarray, np.ndarray]:
    """The (score, label) pairs with both finite, as float64 arrays."""
    s = np.asarray(scores, np.float64).ravel()
    y = np.asarray(labels, np.float64).ravel()
    if s.shape != y.shape:
        raise ValueError(f"scores {s.shape} and labels {y.shape} differ in length")
    ok = np.isfinite(s) & np.isfinite(y)
    return s[ok], y[ok]


def auroc(scores: Any, labels: Any) -> float:
    """Area under the ROC curve: P(score of a positive > score of a negative), ties counting
    1/2 (Mann-Whitney U / (n_pos n_neg)); NaN when either class is empty. Pairs with a NaN
    score or label are left out. O(n log n)."""
    s, y = _pairs(scores, labels)
    pos = y > 0.5
    n_pos = int(pos.sum())
    n_neg = int(pos.size - n_pos)
    if n_pos == 0 or n_neg == 0:
        return math.nan
    # average ranks count a tie between a positive and a negative as half a win
    r = rankdata(s)
    u = float(r[pos].sum()) - n_pos * (n_pos + 1) / 2.0
    return u / (n_pos * n_neg)


def brier(scores: Any, labels: Any) -> float:
    """Mean squared error of the score against the 0/1 label; NaN on no data."""
    s, y = _pairs(scores, labels)
    return float(np.mean((s - y) ** 2)) if s.size else math.nan


def reliability(scores: Any, labels: Any, bins: int = 10) -> list[dict[str, Any]]:
    """Per equal-width bin of the score over [0, 1] (the last bin holds 1.0): ``lo``, ``hi``,
    ``n``, ``mean_d`` and ``frac_pos`` (NaN in an empty bin)."""
    s, y = _pairs(scores, labels)
    edges = np.linspace(0.0, 1.0, bins + 1)
    # clipped so that D = 1.0 (and any rounding past [0, 1]) falls in an end bin
    idx = np.clip(np.floor(s * bins).astype(np.int64), 0, bins - 1)
    out = []
    for b in range(bins):
        m = idx == b
        n = int(m.sum())
        out.append({"lo": float(edges[b]), "hi": float(edges[b + 1]), "n": n,
                    "mean_d": float(s[m].mean()) if n else math.nan,
                    "frac_pos": float(y[m].mean()) if n else math.nan})  # fmt: skip
    return out


def lead(fired: Any, n: int, raced: Any = None, speed: Any = None,
         horizon: int = FAR_STEPS) -> dict[str, Any] | None:  # fmt: skip
    """The warning before the early end of an n-step episode: the first step t >= n - horizon
    with the alarm on gives ``lead_steps`` = n - t, ``lead_m`` = raced[n-1] - raced[t] (metres)
    and ``speed`` = speed[t] (km/h), NaN where not given or not finite, and ``onset`` = t. With
    no alarm in the last ``horizon`` steps the crash was missed: ``missed`` True,
    ``lead_steps`` 0, the rest NaN / None. None for an empty episode."""
    f = np.asarray(fired, np.float64).ravel()
    if f.size != n:
        raise ValueError(f"fired has {f.size} steps, the episode {n}")
    if n == 0:
        return None
    start = max(0, n - horizon)
    on = np.flatnonzero(f[start:] > 0.5)
    if on.size == 0:
        return {"lead_steps": 0, "lead_m": math.nan, "speed": math.nan, "onset": None,
                "missed": True}  # fmt: skip
    t = start + int(on[0])
    lead_m = math.nan
    if raced is not None:
        r = np.asarray(raced, np.float64)
        lead_m = float(r[n - 1] - r[t])  # NaN propagates when either end is unknown
    v = float(np.asarray(speed, np.float64)[t]) if speed is not None else math.nan
    return {"lead_steps": n - t, "lead_m": lead_m if math.isfinite(lead_m) else math.nan,
            "speed": v if math.isfinite(v) else math.nan, "onset": t, "missed": False}


def false_alarms(ep: EpisodeSignal, far: int = FAR_STEPS) -> tuple[int, int]:
    """(alarm-on steps, steps) of ``ep`` that can only be false alarms: every rated step of an
    episode that did not end early, and the rated steps more than ``far`` steps before an early
    end."""
    n = ep.n
    keep = np.isfinite(np.asarray(ep.danger, np.float64))
    if ep.early:
        keep &= (n - np.arange(n)) > far
    on = np.asarray(ep.fired, np.float64) > 0.5
    return int((on & keep).sum()), int(keep.sum())


def leads(episodes: Sequence[EpisodeSignal], horizon: int = FAR_STEPS) -> list[dict[str, Any]]:
    """:func:`lead` of every early-ended episode with a D, with ``index`` (its position in
    ``episodes``) and ``n``: the per-crash list behind the lead-time figures."""
    out = []
    for i, ep in enumerate(episodes):
        if not (ep.early and ep.rated):
            continue
        d = lead(ep.fired, ep.n, ep.raced, ep.speed, horizon)
        if d is not None:
            out.append({"index": i, "n": ep.n, "end_at": ep.end_at, "cause": ep.cause, **d})
    return out


def _json(x: Any) -> Any:
    """``x`` with NaN as None and NumPy scalars as Python numbers (json.dumps-ready)."""
    if isinstance(x, dict):
        return {k: _json(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _pct(x: list[float], q: float) -> float:
    a = np.asarray([v for v in x if math.isfinite(v)], np.float64)
    return float(np.percentile(a, q)) if a.size else math.nan


def summarise_leads(ls: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Of a list of :func:`leads`: ``warned``, ``missed``, ``warned_100`` (warned >= 100 steps
    ahead), the quartiles of the warned ones' lead in steps (``lead_steps_q25``, ``_median``,
    ``_q75``), their median lead in metres ``lead_m_median`` and speed at the onset
    ``lead_speed_median`` (NaN where none)."""
    warned = [d for d in ls if not d["missed"]]
    steps = [float(d["lead_steps"]) for d in warned]
    return {
        "warned": len(warned),
        "missed": len(ls) - len(warned),
        "lead_steps_median": _pct(steps, 50),
        "lead_steps_q25": _pct(steps, 25),
        "lead_steps_q75": _pct(steps, 75),
        "lead_m_median": _pct([d["lead_m"] for d in warned], 50),
        "lead_speed_median": _pct([d["speed"] for d in warned], 50),
        "warned_100": sum(d["lead_steps"] >= WARN_AHEAD for d in warned),
    }


def score(episodes: Sequence[EpisodeSignal], ks: Sequence[int] = KS) -> dict[str, Any]:
    """D scored over ``episodes`` pooled (JSON-ready, NaN as None): ``steps``, ``rated_steps``,
    ``episodes``, ``early_episodes``; per k ``auroc_k{k}``, ``brier_k{k}``, ``positives_k{k}``
    (rated positive steps); over the early-ended episodes with a D ``warned``, ``missed``, the
    quartiles of the lead in steps over the warned ones (``lead_steps_q25``, ``_median``,
    ``_q75``), median ``lead_m_median`` and speed at the onset ``lead_speed_median`` (km/h),
    ``warned_100`` (warned >= 100 steps ahead); ``false_alarm_rate`` and ``far_steps``. With no
    rated step every D figure is None."""
    eps = list(episodes)
    out: dict[str, Any] = {
        "steps": int(sum(e.n for e in eps)),
        "rated_steps": int(sum(np.isfinite(np.asarray(e.danger, np.float64)).sum() for e in eps)),
        "episodes": len(eps),
        "early_episodes": sum(bool(e.early) for e in eps),
    }
    rated = out["rated_steps"] > 0
    d_all = (np.concatenate([np.asarray(e.danger, np.float64) for e in eps]) if eps
             else np.zeros(0))  # fmt: skip
    for k in ks:
        y = (np.concatenate([targets(e.n, e.early, k) for e in eps]) if eps
             else np.zeros(0))  # fmt: skip
        s, lab = _pairs(d_all, y)
        out[f"auroc_k{k}"] = auroc(s, lab) if rated else None
        out[f"brier_k{k}"] = brier(s, lab) if rated else None
        out[f"positives_k{k}"] = int((lab > 0.5).sum()) if rated else None
    lead_figures = summarise_leads(leads(eps))
    if not rated:
        lead_figures.update(warned=None, missed=None, warned_100=None)
    out.update(lead_figures)
    fa = [false_alarms(e) for e in eps]
    on, tot = sum(a for a, _ in fa), sum(b for _, b in fa)
    out["false_alarm_rate"] = on / tot if tot else math.nan
    out["far_steps"] = FAR_STEPS
    return _json(out)


def at_threshold(episodes: Sequence[EpisodeSignal], tau: float) -> list[EpisodeSignal]:
    """The episodes with the alarm replaced by D > ``tau`` (off where D is NaN): what a gate on
    D alone at that threshold would have said on the same trajectories. Counterfactual only in
    the alarm: a gate that acted would have changed what came after."""
    out = []
    for e in episodes:
        on = np.nan_to_num(np.asarray(e.danger, np.float64), nan=-np.inf) > tau
        out.append(dataclasses.replace(e, fired=on))
    return out


def operating_points(episodes: Sequence[EpisodeSignal],
                     taus: Sequence[float] = TAUS) -> list[dict[str, Any]]:  # fmt: skip
    """Per threshold: ``tau`` and the alarm's figures of :func:`score` for D > tau
    (:func:`at_threshold`): ``warned``, ``missed``, ``warned_100``, ``lead_steps_median``,
    ``lead_m_median``, ``false_alarm_rate`` (JSON-ready)."""
    keys = ("warned", "missed", "warned_100", "lead_steps_median", "lead_m_median",
            "false_alarm_rate")  # fmt: skip
    out = []
    for tau in taus:
        s = score(at_threshold(episodes, tau), ks=())
        out.append({"tau": float(tau), **{k: s[k] for k in keys}})
    return out
