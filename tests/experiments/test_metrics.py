"""Metrics on hand-made episode and evaluation records (docs/metrics.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sorl.experiments.analysis import metrics

R = 100.0  # R*


def ev(episode: int, ret: float, survived: float = 1.0) -> dict:
    return {"episode": episode, "eval_return": ret, "eval_survived": survived}


def test_running_max_is_the_max_achieved_total_reward_curve() -> None:
    np.testing.assert_array_equal(metrics.running_max([1, 3, 2, 5, 4]), [1, 3, 3, 5, 5])
    assert metrics.running_max([]).size == 0


def test_converged_at_the_first_passing_evaluation() -> None:
    evals = [ev(10, 50), ev(20, 90), ev(30, 120), ev(40, 130)]
    assert metrics.convergence(evals, R, 100) == metrics.Convergence(30, True)


def test_never_converged_is_censored_at_the_budget() -> None:
    evals = [ev(10, 50), ev(20, 90), ev(30, 99.9)]
    assert metrics.convergence(evals, R, 2000) == metrics.Convergence(2000, False)
    assert metrics.convergence([], R, 2000) == metrics.Convergence(2000, False)


def test_converged_then_lost_still_counts_from_the_first_pass() -> None:
    # passes at 20, fails at 30 (left the track), passes again at 40: converged at 20
    evals = [ev(10, 50), ev(20, 150), ev(30, 80, survived=0.0), ev(40, 150)]
    assert metrics.convergence(evals, R, 100) == metrics.Convergence(20, True)


def test_a_pass_needs_both_survival_and_the_target() -> None:
    # high return without surviving the max-allowed step (fast car that crashed) is no pass
    assert not metrics.eval_passes(ev(10, 500, survived=0.0), R)
    # surviving slowly below R* is no pass either
    assert not metrics.eval_passes(ev(10, 50, survived=1.0), R)
    assert metrics.eval_passes(ev(10, 100, survived=1.0), R)
    assert not metrics.eval_passes({"episode": 1, "eval_return": None, "eval_survived": 1}, R)


def eps(kinds: str) -> list[dict]:
    """s: survived (truncated), t: terminated early, f: simulator failure (truncated)."""
    out = []
    for i, k in enumerate(kinds):
        out.append({"episode": i, "return": float(i), "terminated": k == "t",
                    "truncated": k in "sf", "gate_activations": i if k == "t" else 0,
                    **({"sim_failure": "no_reply"} if k == "f" else {}),
                    **({"termination": "off_track"} if k == "t" else {})})
    return out


def test_survival_crashes_gate_activations() -> None:
    e = eps("ttstsssfts")  # 4 terminations, 5 survived, 1 simulator failure
    assert metrics.survival_rate(e) == pytest.approx(0.5)
    assert metrics.crashes_per_1000(e) == pytest.approx(400.0)
    np.testing.assert_array_equal(metrics.gate_activations(e), [0, 1, 0, 3, 0, 0, 0, 0, 8, 0])
    assert metrics.terminations(e) == {"off_track": 4}
    assert math.isnan(metrics.survival_rate([]))
    assert math.isnan(metrics.crashes_per_1000([]))


def test_final_return_is_the_mean_of_the_last_three_evaluations() -> None:
    evals = [ev(10, 1), ev(20, 2), ev(30, 3), ev(40, 4)]
    assert metrics.final_return(evals) == pytest.approx(3.0)
    assert metrics.final_return(evals[:1]) == pytest.approx(1.0)
    assert math.isnan(metrics.final_return([]))


def test_aligned_curves_hold_the_last_value_of_a_run_that_stopped() -> None:
    a = metrics.aligned_curves([np.array([1.0, 2.0]), np.array([1.0, 1.0, 3.0]),
                                np.array([])], 3)
    np.testing.assert_array_equal(a[0], [1, 2, 2])
    np.testing.assert_array_equal(a[1], [1, 1, 3])
    assert np.isnan(a[2]).all()


def test_run_metrics_are_json_ready() -> None:
    m = metrics.run_metrics(eps("tts"), [ev(2, 150)], R, 10)
    assert m["converged"] and m["convergence_episode"] == 2
    assert m["episodes"] == 3 and m["max_return"] == 2.0


def test_secondary_endpoints() -> None:
    """First evaluation at R* (survival not required) and the best evaluation returns."""
    evals = [ev(10, 50), ev(20, 120, survived=0.0), ev(30, 90), ev(40, 150)]
    assert metrics.first_target_episode(evals, R) == 20  # passed the corner, did not survive
    assert metrics.convergence(evals, R, 100).episode == 40  # convergence needs both
    assert metrics.first_target_episode(evals[:1], R) is None
    assert metrics.best_eval_return(evals) == 150
    gated = [{**e, "eval_return_gated": e["eval_return"] + 1} for e in evals]
    gated[3]["sim_failure"] = "no_reply"  # a partial return is not the agent's
    assert metrics.best_eval_return(gated, "eval_return_gated") == 121
    assert math.isnan(metrics.best_eval_return([]))
    m = metrics.run_metrics(eps("tt"), evals, R, 100)
    assert (m["first_target_episode"], m["best_eval_return"]) == (20, 150)
    assert math.isnan(m["best_eval_return_gated"])


def test_convergence_with_a_shorter_max_allowed_step() -> None:
    from pathlib import Path

    from sorl.experiments.analysis.loading import Run, VariantData
    from sorl.experiments.report.tables import marks_table

    def ev(episode: int, ret: float, alive: float, survived: float = 0.0) -> dict:
        return {"episode": episode, "eval_return": ret + 1.0, "eval_survived": survived,
                "eval_return_at": {"1000": ret}, "eval_survived_at": {"1000": alive}}

    evals = [ev(10, 80.0, 1.0), ev(20, 120.0, 0.0), ev(30, 110.0, 1.0), ev(40, 150.0, 1.0)]
    # at 20 the return was enough but the car was not alive at step 1000: 30 is the first
    assert metrics.convergence_at(evals, 1000, 100.0, 600) == metrics.Convergence(30, True)
    assert metrics.convergence_at(evals, 1000, 200.0, 600) == metrics.Convergence(600, False)
    assert metrics.convergence_at(evals, 2000, 1.0, 600) == metrics.Convergence(600, False)
    assert metrics.convergence_at([{"episode": 5, "eval_return": 1e9}], 1000, 1.0, 600) == \
        metrics.Convergence(600, False)  # logged before eval_marks: never passes

    runs = []
    for i, evs in enumerate((evals, evals[:2])):
        runs.append(Run(f"r{i}", Path(f"r{i}"), "done", [], evs))
    v = VariantData("ddpg", "ddpg", "paper-a", None, 1e9, 600, runs, {1000: 100.0})
    rows = marks_table({"ddpg": v})
    assert "converged at 1000 steps (R* 100)" in rows[2]
    assert rows[4] == "| ddpg | 1/2, 30 |"
    assert marks_table({"ddpg": VariantData("ddpg", "ddpg", "paper-a", None, 1e9, 600,
                                            runs)}) == []
