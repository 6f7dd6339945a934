"""Statistics: intervals, probability of improvement, the verdict rules (docs/metrics.md)."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from sorl.experiments.analysis import stats

REPS = 2000


def test_iqm_interval_contains_the_point() -> None:
    ci = stats.iqm([1, 2, 3, 4, 50], reps=REPS)
    assert ci.point == pytest.approx(3.0)  # the trimmed mean ignores the outlier
    assert ci.low <= ci.point <= ci.high
    one = stats.iqm([7.0])
    assert (one.point, one.low, one.high) == (7.0, 7.0, 7.0)


def test_probability_of_improvement_counts_ties_half() -> None:
    assert stats.probability_of_improvement([2, 2], [1, 1], reps=REPS).point == 1.0
    assert stats.probability_of_improvement([1, 1], [1, 1], reps=REPS).point == 0.5
    lower = stats.probability_of_improvement([100, 200], [900, 1000], lower_is_better=True,
                                             reps=REPS)
    assert lower.point == 1.0
    with pytest.raises(ValueError):
        stats.iqm([float("nan")])


def test_iqm_lower_bound_flag() -> None:
    # budget 2000: two of five censored; the middle 50% (ranks 2..4) includes one of them
    x = [300, 500, 700, 2000, 2000]
    assert stats.iqm_is_lower_bound(x, [False, False, False, True, True])
    assert not stats.iqm_is_lower_bound([*x[:3], 900, 1000], [False] * 5)


def test_faster_verdicts() -> None:
    yes = [False] * 5
    v, _ = stats.faster_verdict([100, 150, 200, 250, 300], [True] * 5,
                                [2000] * 5, yes, reps=REPS)
    assert v.verdict == stats.SUPPORTED
    v, _ = stats.faster_verdict([2000] * 5, yes, [100, 150, 200, 250, 300], [True] * 5,
                                reps=REPS)
    assert v.verdict == stats.NOT_SUPPORTED
    v, _ = stats.faster_verdict([2000] * 5, yes, [2000] * 5, yes, reps=REPS)
    assert v.verdict == stats.INCONCLUSIVE and "no run" in v.reason
    v, _ = stats.faster_verdict([100, 900, 2000], [True, True, False],
                                [150, 800, 2000], [True, True, False], reps=REPS)
    assert v.verdict == stats.INCONCLUSIVE


def test_all_of_and_insensitive() -> None:
    s, n, i = (stats.Verdict(k, k) for k in (stats.SUPPORTED, stats.NOT_SUPPORTED,
                                              stats.INCONCLUSIVE))
    assert stats.all_of([s, s], "x").verdict == stats.SUPPORTED
    assert stats.all_of([s, n], "x").verdict == stats.NOT_SUPPORTED
    assert stats.all_of([s, i], "x").verdict == stats.INCONCLUSIVE
    fast = ([100, 150, 200, 250, 300], [True] * 5)
    slow_base = ("ddpg", [2000] * 5, [False] * 5)
    same = {"gaussian": fast, "step": fast, "ramp": fast}
    assert stats.insensitive_verdict(same, slow_base, reps=REPS).verdict == stats.SUPPORTED
    differ = {"gaussian": fast, "step": ([1500, 1600, 1700, 1800, 1900], [True] * 5)}
    assert stats.insensitive_verdict(differ, slow_base, reps=REPS).verdict == \
        stats.NOT_SUPPORTED
    none = {"gaussian": ([2000] * 5, [False] * 5), "step": ([2000] * 5, [False] * 5)}
    assert stats.insensitive_verdict(none, slow_base, reps=REPS).verdict == stats.INCONCLUSIVE


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::FutureWarning")  # arch: RandomState deprecation
@pytest.mark.skipif(importlib.util.find_spec("rliable") is None, reason="rliable not installed")
def test_same_intervals_as_rliable() -> None:
    from rliable import library, metrics

    x = np.array([300.0, 450, 700, 1200, 2000])
    y = np.array([900.0, 1400, 2000, 2000, 2000])
    # rliable's bootstrap (through arch) also draws from NumPy's global generator, whatever its
    # random_state: seed that too, or its interval depends on the tests that ran before (a CI
    # run gave an upper bound of 1566.7 where a fresh process gives 1733.3)
    saved = np.random.get_state()
    np.random.seed(0)
    _, ci = library.get_interval_estimates(
        {"x": x[:, None]}, lambda s: np.array([metrics.aggregate_iqm(s)]), reps=5000,
        random_state=np.random.RandomState(0))
    ours = stats.iqm(x, reps=5000)
    assert ours.point == pytest.approx(metrics.aggregate_iqm(x[:, None]))
    width = ci["x"][1, 0] - ci["x"][0, 0]
    assert abs(ours.low - ci["x"][0, 0]) < 0.1 * width
    assert abs(ours.high - ci["x"][1, 0]) < 0.1 * width
    _, pci = library.get_interval_estimates(
        {"p": (-x[:, None], -y[:, None])},
        lambda a, b: np.array([metrics.probability_of_improvement(a, b)]), reps=5000,
        random_state=np.random.RandomState(0))
    np.random.set_state(saved)
    pi = stats.probability_of_improvement(x, y, lower_is_better=True, reps=5000)
    assert pi.point == pytest.approx(metrics.probability_of_improvement(-x[:, None],
                                                                        -y[:, None]))
    assert abs(pi.low - pci["p"][0, 0]) <= 0.05 and abs(pi.high - pci["p"][1, 0]) <= 0.05
