"""Survival statistics against values computed by hand: the log-rank Z, the KM curve and its
RMST, Holm's adjustment, Fisher's exact test (docs/metrics.md, "Survival analysis")."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import norm

from sorl.experiments.analysis import survival_stats as ss

H = 10
# X converges at 2, 4, 4; two runs never (censored at H). Y converges at 6 and 8; three never.
X = ([2, 4, 4, H, H], [True, True, True, False, False])
Y = ([6, 8, H, H, H], [True, True, False, False, False])


def _logrank_by_hand(x: tuple, y: tuple) -> float:  # type: ignore[type-arg]
    """Z = sum(O - E) / sqrt(sum V) of X's events over the pooled distinct event times."""
    tx, cx = np.asarray(x[0], float), np.asarray(x[1], bool)
    ty, cy = np.asarray(y[0], float), np.asarray(y[1], bool)
    o_e = v = 0.0
    for t in np.unique(np.concatenate([tx[cx], ty[cy]])):
        nx, ny = (tx >= t).sum(), (ty >= t).sum()
        dx, dy = ((tx == t) & cx).sum(), ((ty == t) & cy).sum()
        n, d = nx + ny, dx + dy
        o_e += dx - d * nx / n
        v += d * (nx / n) * (ny / n) * (n - d) / (n - 1) if n > 1 else 0.0
    return o_e / math.sqrt(v)


def test_logrank_matches_the_hand_computation() -> None:
    z_hand = _logrank_by_hand(X, Y)
    # the same sums written out: E = 1/2 + 8/9 + 2/7 + 1/3, V = 1/4 + 35/81 + 10/49 + 2/9
    e = 0.5 + 8 / 9 + 2 / 7 + 1 / 3
    var = 0.25 + 35 / 81 + 10 / 49 + 2 / 9
    assert z_hand == pytest.approx((3 - e) / math.sqrt(var))
    z, p = ss.logrank_sooner(X, Y)
    assert z == pytest.approx(z_hand) and z == pytest.approx(0.942303, abs=1e-5)
    assert p == pytest.approx(norm.sf(z_hand))  # one-sided: X converges sooner
    z2, p2 = ss.logrank_sooner(Y, X)
    assert z2 == pytest.approx(-z_hand) and p2 == pytest.approx(1 - p)
    nothing = ([H, H], [False, False])
    assert all(math.isnan(v) for v in ss.logrank_sooner(nothing, nothing))


def test_km_rmst_and_median_by_hand() -> None:
    # X: S = 1 on [0, 2), 4/5 on [2, 4), 4/5 * 2/4 = 2/5 on [4, 10]
    assert ss.survival(*X, at=[0, 1.9, 2, 3, 4, 9, 10]) == pytest.approx(
        [1, 1, 0.8, 0.8, 0.4, 0.4, 0.4])
    x, s = ss.km_steps(*X, horizon=H)
    assert list(x) == [0, 2, 4, H] and s == pytest.approx([1, 0.8, 0.4, 0.4])
    assert ss.rmst(*X, horizon=H) == pytest.approx(2 * 1 + 2 * 0.8 + 6 * 0.4)  # 6.0
    # Y: 1 on [0, 6), 4/5 on [6, 8), 4/5 * 3/4 = 3/5 on [8, 10]
    assert ss.rmst(*Y, horizon=H) == pytest.approx(6 * 1 + 2 * 0.8 + 2 * 0.6)  # 8.8
    assert ss.rmst([H, H], [False, False], horizon=H) == H  # never converged: H
    assert ss.median(*X) == 4 and ss.median(*Y) is None
    d = ss.rmst_difference(X, Y, H, reps=500, seed=1)
    assert d.point == pytest.approx(6.0 - 8.8) and d.low <= d.point <= d.high
    assert ss.rmst_difference(X, Y, H, reps=500, seed=1) == d  # fixed seed: reproducible


def test_holm_on_a_known_list() -> None:
    # sorted 0.005, 0.01, 0.03, 0.04 times 4, 3, 2, 1 = 0.02, 0.03, 0.06, 0.04 -> monotone 0.06
    assert ss.holm([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert ss.holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])  # 0.9 * 1 < 0.5 * 2: monotone
    assert ss.holm([float("nan"), 0.01]) == pytest.approx([1.0, 0.02])


def test_fisher_on_a_known_table() -> None:
    # [[4, 1], [1, 4]]: P(>= 4 of the 5 converged runs in the arm's row) = (25 + 1) / C(10, 5)
    odds, p = ss.fisher_converged([True] * 4 + [False], [True] + [False] * 4)
    assert odds == pytest.approx(16.0) and p == pytest.approx(26 / 252)


def test_compare_applies_holm_and_the_rule() -> None:
    arms = {"x": X, "y": Y, "base": ([H] * 5, [False] * 5)}
    cs = ss.compare(arms, [("x", "base"), ("y", "base")], H, alpha=0.05, reps=200)
    raw = [ss.logrank_sooner(arms[a], arms["base"])[1] for a in ("x", "y")]
    assert [c.p_logrank for c in cs] == pytest.approx(raw)
    assert [c.p_holm for c in cs] == pytest.approx(ss.holm(raw))
    for c in cs:
        assert c.verdict == (ss.SUPPORTED if c.p_holm < 0.05 else ss.NOT_SUPPORTED)
    # x's one-sided p 0.026 is below 0.05 alone, but not after Holm over two comparisons
    assert raw == pytest.approx([0.02554, 0.06714], abs=1e-4)
    assert [c.verdict for c in cs] == [ss.NOT_SUPPORTED] * 2
    assert cs[0].converged == (3, 0) and cs[0].n == (5, 5) and cs[0].median == (4, None)
    alone = ss.compare(arms, [("x", "base"), ("y", "base")], H, correction="none", reps=10)
    assert [c.p_holm for c in alone] == pytest.approx(raw)
    assert [c.verdict for c in alone] == [ss.SUPPORTED, ss.NOT_SUPPORTED]
