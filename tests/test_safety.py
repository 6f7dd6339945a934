"""Crash figures weighted by exposure (sorl.safety) and their comparison across runs
(safety_stats), on hand-made records checked against numbers computed by hand."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy import stats as sps

from sorl import safety
from sorl.experiments.analysis import metrics, safety_stats
from sorl.experiments.analysis.loading import Run

# Seven records of one run, episode indices 0..5: index 4 was cut by a stop (the resumed run
# played it again), index 5 by the step budget.
#   steps: 100 + 200 + 300 + 150 + 50 + 120 + 80 = 1000
#   metres: 50 + 0 (-3 counts 0) + 400 + 250 + 100 + 200 + 100 = 1100 -> 1.1 km
#   crashes: episodes 0 (off_track), 1 (collision), 3 (off_track), 4 again (stuck) = 4; the
#   cut records are neither crashes (the stop one says terminated) nor survivals
#   uncut records: 0, 1, 2, 3, 4 (played again) = 5, of which 1 survived (2: truncated)
EPISODES: list[dict[str, Any]] = [
    {"episode": 0, "return": 1.0, "length": 100, "terminated": True, "truncated": False,
     "termination": "off_track", "end_distance": 50.0},
    {"episode": 1, "return": 2.0, "length": 200, "terminated": True, "truncated": False,
     "termination": "collision", "end_distance": -3.0},
    {"episode": 2, "return": 3.0, "length": 300, "terminated": False, "truncated": True,
     "end_distance": 400.0},
    {"episode": 3, "return": 4.0, "length": 150, "terminated": True, "truncated": False,
     "termination": "off_track", "end_distance": 250.0},
    {"episode": 4, "return": 5.0, "length": 50, "terminated": True, "truncated": False,
     "termination": "off_track", "end_distance": 100.0, "cut": "stop"},
    {"episode": 4, "return": 6.0, "length": 120, "terminated": True, "truncated": False,
     "termination": "stuck", "end_distance": 200.0},
    {"episode": 5, "return": 7.0, "length": 80, "terminated": False, "truncated": False,
     "end_distance": 100.0, "cut": "budget"},
]  # fmt: skip


def test_exposure_counts_cut_episodes_as_exposure_only() -> None:
    assert safety.exposure(EPISODES) == {"crashes": 4, "steps": 1000, "km": 1.1, "censored": 2}
    assert [safety.is_crash(e) for e in EPISODES] == [True, True, False, True, False, True,
                                                      False]  # fmt: skip
    assert safety.metres(EPISODES[1]) == 0.0  # a negative distance counts 0
    assert safety.metres({"length": 3}) is None
    # without any distance logged: no km, no rate per km
    no_km = [{k: v for k, v in e.items() if k != "end_distance"} for e in EPISODES]
    assert safety.exposure(no_km)["km"] is None
    assert safety.safety(no_km)["per_km"] is None


def test_rates() -> None:
    # 4 crashes in 1000 steps and 1.1 km: 400 per 100k steps, 3.6364 per km (4 decimals)
    assert safety.rates(4, 1000, 1.1) == {"per_100k_steps": 400.0, "per_km": 3.6364}
    assert safety.rates(3, 0, None) == {"per_100k_steps": None, "per_km": None}
    assert safety.rates(0, 500, 2.0) == {"per_100k_steps": 0.0, "per_km": 0.0}


def test_by_cause() -> None:
    # off_track 2, collision 1, stuck 1 against 1000 steps and 1.1 km; the off_track of the
    # episode cut by the stop is not a crash
    assert safety.by_cause(EPISODES) == {
        "off_track": {"crashes": 2, "per_100k_steps": 200.0, "per_km": 1.8182},
        "collision": {"crashes": 1, "per_100k_steps": 100.0, "per_km": 0.9091},
        "stuck": {"crashes": 1, "per_100k_steps": 100.0, "per_km": 0.9091},
    }
    named = safety.by_cause(EPISODES, safety.TORCS_TERMINATIONS)
    assert list(named) == ["off_track", "collision", "stuck", "backwards", "race_ended"]
    assert named["backwards"] == {"crashes": 0, "per_100k_steps": 0.0, "per_km": 0.0}
    # an env that names no reason: "terminated"
    plain = [{"episode": 0, "length": 10, "terminated": True, "truncated": False}]
    assert safety.by_cause(plain) == {"terminated": {"crashes": 1, "per_100k_steps": 10000.0,
                                                     "per_km": None}}  # fmt: skip


def test_crashes_before() -> None:
    assert safety.crashes_before(EPISODES, None) is None  # never came: censored
    assert safety.crashes_before(EPISODES, 0) == 0
    assert safety.crashes_before(EPISODES, 2) == 2  # episodes 0 and 1
    # before episode 4: 0, 1, 3 (the record of 4 cut by the stop has index 4: not before it)
    assert safety.crashes_before(EPISODES, 4) == 3
    # before 5: the played-again episode 4 counts, its cut record does not
    assert safety.crashes_before(EPISODES, 5) == 4
    assert safety.crashes_before(EPISODES, 100) == 4


def test_safety_figures() -> None:
    s = safety.safety(EPISODES, passes=2, first_pass_episode=4)
    assert s["crashes"] == 4 and s["steps"] == 1000 and s["km"] == 1.1 and s["censored"] == 2
    assert s["per_100k_steps"] == 400.0 and s["per_km"] == 3.6364
    # per 1000 episodes: 4 crashes in the 5 uncut records (both cut ones left out) = 800
    assert s["per_1000_episodes"] == 800.0
    assert s["crashes_before_first_pass"] == 3
    # 2 passing evaluations per 4 crashes = 500 per 1000 crashes
    assert s["passes"] == 2 and s["passes_per_1000_crashes"] == 500.0
    assert s["causes"] == safety.by_cause(EPISODES)
    # no passes scored: no pass figures; no first pass: censored
    s0 = safety.safety(EPISODES)
    assert "passes" not in s0 and "passes_per_1000_crashes" not in s0
    assert s0["crashes_before_first_pass"] is None
    # passes but no crash: no rate (not infinity)
    clean = [{"episode": 0, "length": 40, "terminated": False, "truncated": True}]
    assert safety.safety(clean, passes=1)["passes_per_1000_crashes"] is None
    assert safety.safety([]) == {"crashes": 0, "steps": 0, "km": None, "censored": 0,
                                 "per_100k_steps": None, "per_km": None,
                                 "per_1000_episodes": None, "crashes_before_first_pass": None,
                                 "causes": {}}  # fmt: skip


def test_a_cut_episode_is_neither_crash_nor_survival() -> None:
    ep = {"episode": 0, "return": 1.0, "length": 30, "terminated": True, "truncated": False,
          "end_distance": 12.0, "cut": "stop"}  # fmt: skip
    s = safety.safety([ep])
    assert s["crashes"] == 0 and s["steps"] == 30 and s["km"] == 0.012 and s["censored"] == 1
    assert s["per_1000_episodes"] is None  # no uncut episode
    budget = {**ep, "terminated": False, "truncated": True, "cut": "budget"}
    assert safety.exposure([budget])["censored"] == 1
    assert math.isnan(metrics.survival_rate([budget]))
    assert math.isnan(metrics.crashes_per_1000([ep, budget]))


def test_metrics_leave_cut_episodes_out() -> None:
    # 4 crashes in the 5 uncut records
    assert metrics.crashes_per_1000(EPISODES) == 800.0
    # of the 5 uncut records only episode 2 survived (the budget's cut one is left out)
    assert metrics.survival_rate(EPISODES) == pytest.approx(0.2)
    # returns: the stop's record left out (the index is played again), the budget's kept
    assert metrics.episode_returns(EPISODES).tolist() == [1.0, 2.0, 3.0, 4.0, 6.0, 7.0]
    assert metrics.terminations(EPISODES) == {"off_track": 2, "collision": 1, "stuck": 1}
    m = metrics.run_metrics(EPISODES, [], 100.0, 10)
    assert m["episodes"] == 6 and m["max_return"] == 7.0
    assert m["safety"]["crashes_before_first_pass"] is None  # never converged


# -- paired differences -------------------------------------------------------------------------


def test_paired_difference_matches_a_direct_wilcoxon() -> None:
    arm = [11.0, 8.0, 13.0, 14.0, 15.0, 16.0]
    base = [10.0, 10.0, 10.0, 10.0, 10.0, 10.0]
    # d = 1, -2, 3, 4, 5, 6: W- = 2; subsets of ranks {1..6} with sum <= 2: {}, {1}, {2}
    # -> two-sided exact p = 2 * 3 / 64 = 0.09375
    pd = safety_stats.paired_difference(arm, base, reps=2000)
    assert pd is not None
    d = np.asarray(arm) - np.asarray(base)
    assert pd.p_wilcoxon == pytest.approx(0.09375)
    assert pd.p_wilcoxon == pytest.approx(float(sps.wilcoxon(d, method="exact").pvalue))
    assert pd.n == 6 and pd.arm_higher == 5
    assert pd.median == 3.5 and pd.mean == pytest.approx(17 / 6)
    lo, hi = pd.ci
    assert -2.0 <= lo <= pd.mean <= hi <= 6.0
    # the bootstrap is seeded: the same interval again
    assert safety_stats.paired_difference(arm, base, reps=2000) == pd


def test_paired_difference_drops_missing_pairs_and_zero_differences() -> None:
    arm = [1.0, None, 5.0, 2.0, float("nan"), 7.0, 3.0]
    base = [0.0, 1.0, 1.0, 2.0, 1.0, 1.0, 6.0]
    # kept pairs: d = 1, 4, 0, 6, -3 (None and NaN dropped); the zero goes out of the test
    pd = safety_stats.paired_difference(arm, base, reps=500)  # type: ignore[arg-type]
    assert pd is not None and pd.n == 5 and pd.arm_higher == 3
    assert pd.median == 1.0 and pd.mean == pytest.approx(8 / 5)
    nz = np.asarray([1.0, 4.0, 6.0, -3.0])
    assert pd.p_wilcoxon == pytest.approx(float(sps.wilcoxon(nz, method="exact").pvalue))
    # |d| ranks 1, 3, 4, 2: W- = 2, sums <= 2 of {1..4}: {}, {1}, {2} -> p = 2 * 3 / 16
    assert pd.p_wilcoxon == pytest.approx(0.375)


def test_paired_difference_of_all_equal_values() -> None:
    # every pair equal: no difference, p = 1, a zero-width interval
    same = safety_stats.paired_difference([3.0, 4.0, 5.0], [3.0, 4.0, 5.0])
    assert same == safety_stats.PairedDifference(3, 0.0, 0.0, (0.0, 0.0), 1.0, 0)
    # every difference the same, 2.5: the interval is that value; the exact p of 3 positive
    # differences is 2 / 2**3 = 0.25
    shift = safety_stats.paired_difference([3.5, 4.5, 5.5], [1.0, 2.0, 3.0])
    assert shift is not None
    assert shift.ci == (2.5, 2.5) and shift.median == 2.5 and shift.mean == 2.5
    assert shift.p_wilcoxon == pytest.approx(0.25) and shift.arm_higher == 3
    # fewer than 2 pairs: nothing to describe
    assert safety_stats.paired_difference([1.0], [0.0]) is None
    assert safety_stats.paired_difference([1.0, None], [0.0, 1.0]) is None  # type: ignore[list-item]


# -- what happens after a first pass ------------------------------------------------------------

TARGET = 100.0
P = {"eval_return": 150.0, "eval_survived": 1.0}  # a pass
F = {"eval_return": 50.0, "eval_survived": 1.0}  # survived, below R*
F_CRASH = {"eval_return": 150.0, "eval_survived": 0.0}  # reached R*, did not survive
F_SIM = {"eval_return": 150.0, "eval_survived": 1.0, "sim_failure": "timeout"}


def _run(run_id: str, seq: list[dict[str, Any]], stop_reason: str) -> Run:
    """A complete run whose evaluations after episodes 10, 20, ... are ``seq``."""
    evals = [{"eval": i, "episode": 10 * (i + 1), "step": 1000 * (i + 1), **e}
             for i, e in enumerate(seq)]
    return Run(run_id, Path(run_id), "done", [], evals, {"stop_reason": stop_reason})


def test_after_pass_and_relapses() -> None:
    # a: first pass at its 3rd evaluation (episode 30), fails again; next 5: F P P P P
    a = _run("a", [F, F_CRASH, P, F, P, P, P, P, P], "budget")
    # b: passes from its 2nd (episode 20), K in a row: converged; next: P P
    b = _run("b", [F, P, P, P], "converged")
    # c: never passes (no survival, a simulator failure)
    c = _run("c", [F, F_CRASH, F_SIM], "budget")
    # d: passes at its last evaluation: nothing after it
    d = _run("d", [F_SIM, P], "budget")
    assert safety_stats.after_pass(a, TARGET) == safety_stats.AfterPass(30, True, False, 5, 4)
    assert safety_stats.after_pass(b, TARGET) == safety_stats.AfterPass(20, False, True, 2, 2)
    assert safety_stats.after_pass(c, TARGET) is None
    assert safety_stats.after_pass(d, TARGET) == safety_stats.AfterPass(20, False, False, 0, 0)
    # 3 converged, 1 failed again, 1 confirmed; pooled 6 passes of 7 evaluations; mean of the
    # runs' own rates (d has none): (4/5 + 2/2) / 2 = 0.9
    assert safety_stats.relapse_summary([a, b, c, d], TARGET) == {
        "converged": 3, "failed_again": 1, "confirmed": 1, "next_evals": 7, "next_passes": 6,
        "pooled_rate": pytest.approx(6 / 7), "mean_rate": pytest.approx(0.9),
    }  # fmt: skip
    assert safety_stats.relapse_summary([c], TARGET) == {
        "converged": 0, "failed_again": 0, "confirmed": 0, "next_evals": 0, "next_passes": 0,
        "pooled_rate": None, "mean_rate": None,
    }  # fmt: skip


def test_crashes_before_escape() -> None:
    # evaluations after training episodes 2, 4 and 5 raced 100, 600 (cut short by the
    # simulator: never counts) and 700 m
    evals = [{"eval": 0, "episode": 2, "eval_return": 1.0, "eval_distance": 100.0},
             {"eval": 1, "episode": 4, "eval_return": 1.0, "eval_distance": 600.0,
              "sim_failure": "timeout"},
             {"eval": 2, "episode": 5, "eval_return": 1.0, "eval_distance": 700.0}]  # fmt: skip
    r = Run("e", Path("e"), "done", EPISODES, evals, {})
    # 500 m first at episode 5: crashes of episodes 0, 1, 3 and 4 played again
    assert safety_stats.crashes_before_escape(r, 500.0, horizon=600) == 4
    assert safety_stats.crashes_before_escape(r, 50.0, horizon=600) == 2  # at episode 2
    assert safety_stats.crashes_before_escape(r, 500.0, horizon=4) is None  # censored


def test_arm_safety_pools_exposure() -> None:
    def run(crashes: int, steps: int, km: float | None, per_ep: float) -> Run:
        r = Run("r", Path("r"), "done")
        r.m = {"safety": {"crashes": crashes, "steps": steps, "km": km,
                          "per_1000_episodes": per_ep, "censored": 1,
                          **safety.rates(crashes, steps, km)}}  # fmt: skip
        return r

    # pooled: (10 + 30) crashes / (1000 + 3000) steps = 1000 per 100k; / (2 + 2) km = 10 per km
    # medians of the runs' own: per 100k (1000, 1000) -> 1000; per km (5, 15) -> 10
    s = safety_stats.arm_safety([run(10, 1000, 2.0, 500.0), run(30, 3000, 2.0, 700.0)])
    assert s.runs == 2 and s.crashes == 40 and s.steps == 4000 and s.km == 4.0
    assert s.pooled == {"per_100k_steps": 1000.0, "per_km": 10.0}
    assert s.median == {"per_100k_steps": 1000.0, "per_km": 10.0}
    assert s.per_1000_episodes == 600.0 and s.censored == 2
    # a frozen run (300 crashes over 0.3 m): its rate per km is not read, pooled or per run
    frozen = run(300, 30_000, 0.0003, 1000.0)
    alone = safety_stats.arm_safety([frozen])
    assert alone.pooled["per_km"] is None and alone.median["per_km"] is None
    assert alone.pooled["per_100k_steps"] == 1000.0
    mixed = safety_stats.arm_safety([frozen, run(10, 1000, 2.0, 500.0), run(30, 3000, 2.0, 0.0)])
    assert mixed.median["per_km"] == 10.0  # the two that drove: (5, 15)
    assert mixed.pooled["per_km"] == round(340 / 4.0003, 4)
