"""`sorl.diagnostics.frozen_since`: when a run's evaluations repeat one trajectory, and the
edge cases (short streaks, streaks begun during exploration, simulator failures, old records)."""

from __future__ import annotations

from typing import Any

from sorl.diagnostics import exploration_end_step, frozen_since

END = 1000  # exploration's end, env steps


def ev(episode: int, digest: str | None = "a", ret: float = 5.0, length: float = 107.0,
       **kw: Any) -> dict[str, Any]:
    """One evaluation after ``episode`` training episodes of 100 steps."""
    e: dict[str, Any] = {"episode": episode, "step": 100 * episode, "eval_return": ret,
                         "eval_length": length, **kw}
    if digest is not None:
        e["eval_digest"] = digest
    return e


def test_a_streak_of_k_after_exploration_is_frozen() -> None:
    evals = [ev(e, f"x{e}") for e in (2, 4, 6, 8)] + [ev(e) for e in range(10, 20, 2)]
    assert frozen_since(evals, 5, END) == 10
    assert frozen_since(evals, 6, END) is None  # streak shorter than k
    assert frozen_since(evals[:-1], 5, END) is None


def test_the_streak_must_reach_the_last_evaluation() -> None:
    evals = [ev(e) for e in range(10, 22, 2)] + [ev(22, "b")]
    assert frozen_since(evals, 5, END) is None  # it moved again


def test_only_evaluations_after_exploration_count() -> None:
    # one trajectory from episode 4 (step 400), but exploration ends at step 1000
    evals = [ev(e) for e in range(4, 16, 2)]
    assert frozen_since(evals, 5, END) is None  # 10, 12, 14 after the end: 3 < 5
    evals += [ev(16), ev(18)]
    assert frozen_since(evals, 5, END) == 10  # the first one after the end, not episode 4
    assert frozen_since(evals, 5, None) is None  # exploration that never ends


def test_a_sim_failure_breaks_a_streak() -> None:
    evals = [ev(e) for e in range(10, 20, 2)]
    broken = [*evals[:2], ev(14, sim_failure="no_reply"), *evals[3:]]
    assert frozen_since(evals, 5, END) == 10
    assert frozen_since(broken, 5, END) is None  # 16, 18 after the failure: 2 < 5
    assert frozen_since(broken, 2, END) == 16
    assert frozen_since([*evals, ev(20, sim_failure="no_reply")], 5, END) is None


def test_old_records_match_by_return_and_length() -> None:
    old = [ev(e, None) for e in range(10, 20, 2)]
    assert frozen_since(old, 5, END) == 10
    assert frozen_since([*old[:4], ev(18, None, length=110.0)], 5, END) is None
    assert frozen_since([*old[:4], ev(18, None, ret=5.000001)], 5, END) is None
    # an evaluation without a return is skipped, not a break
    assert frozen_since([*old[:2], {"episode": 14, "step": 1400}, *old[2:]], 5, END) == 10


def test_degenerate_input() -> None:
    assert frozen_since([], 5, END) is None
    assert frozen_since([ev(10)], 0, END) is None
    assert frozen_since([ev(10)], 1, END) == 10


def test_exploration_end_step() -> None:
    assert exploration_end_step({"algo": "ddpg", "ddpg": {"noise_decay_steps": 100000}}) == 100000
    assert exploration_end_step({"algo": "so-ddpg", "ddpg": {"noise_decay_steps": 5}}) == 5
    assert exploration_end_step({"algo": "ddpg", "ddpg": {"noise_decay_steps": 0}}) is None
    assert exploration_end_step({"algo": "sac"}) is None
    assert exploration_end_step({}) is None
