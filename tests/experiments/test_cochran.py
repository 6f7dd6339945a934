"""Cochran's Q across the NA shapes (claim 3 of the claims23 protocol): against hand-computed
values and a brute-force enumeration of the within-seed permutations."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from sorl.experiments.analysis.paired_stats import cochran_q


def test_one_shape_ahead_in_four_seeds() -> None:
    # columns 4, 0, 0; rows 1 x4, 0 x4: N = 4, Q = 2 (3 * 16 - 16) / (3 * 4 - 4) = 8;
    # exact: the 4 discordant seeds each put their one success on any of 3 shapes, and Q >= 8
    # only when all 4 chose the same shape: 3 / 3^4 = 1/27; chi2(2) p = exp(-8 / 2)
    q = cochran_q([[1, 0, 0]] * 4 + [[0, 0, 0]] * 4)
    assert q.q == pytest.approx(8.0)
    assert q.p_exact == pytest.approx(1 / 27)
    assert q.p_chi2 == pytest.approx(math.exp(-4.0))
    assert q.blocks == 8


def test_concordant_seeds_say_nothing() -> None:
    q = cochran_q([[1, 1, 1]] * 3 + [[0, 0, 0]] * 5)
    assert q.q == 0.0 and math.isnan(q.p_exact) and math.isnan(q.p_chi2)


def _brute(rows: list[list[int]]) -> float:
    x = np.asarray(rows)
    k, n = x.shape[1], int(x.sum())
    den = k * n - int((x.sum(1) ** 2).sum())

    def q(m: np.ndarray) -> float:
        return (k - 1) * (k * float((m.sum(0) ** 2).sum()) - n * n) / den

    obs, hits, total = q(x), 0, 0
    perms = list(itertools.permutations(range(k)))
    for choice in itertools.product(perms, repeat=len(rows)):
        m = np.stack([x[i, list(p)] for i, p in enumerate(choice)])
        hits += q(m) >= obs - 1e-9
        total += 1
    return hits / total


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_exact_p_is_the_permutation_distribution(seed: int) -> None:
    rows = np.random.default_rng(seed).integers(0, 2, (4, 3)).tolist()
    if len({sum(r) for r in rows} - {0, 3}) == 0:
        rows[0] = [1, 0, 0]
    assert cochran_q(rows).p_exact == pytest.approx(_brute(rows))


def test_bad_shape_is_refused() -> None:
    with pytest.raises(ValueError, match="at least 2 arms"):
        cochran_q([[1], [0]])
