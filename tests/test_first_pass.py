"""The policy that converged is kept: a run whose first passing evaluation is not confirmed
trains on, and ``checkpoints/first-pass.pkl`` still holds the agent as it was at that pass
(the metric's convergence point, which the generalisation evaluation uses)."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import jax
import numpy as np

import sorl
from sorl import checkpoint
from sorl.experiments import generalise as gen
from sorl.training.records import CKPT, FIRST_PASS

from .conftest import SMALL


def _train(rd: Path, episodes: int, confirm: int) -> dict:
    # Pendulum never ends early: every evaluation survives, and R* = -1e9 passes them all
    env = gym.make("Pendulum-v1", max_episode_steps=40)
    try:
        agent = sorl.make_agent("so-ddpg", env, seed=3, **SMALL, warmup_steps=40, eval_every=2,
                                stop_after_evals=confirm, stop_return=-1e9, tensorboard=False)
        return sorl.train(agent, env, episodes=episodes, run_dir=rd, progress=False)
    finally:
        env.close()


def _params(payload: dict) -> list[np.ndarray]:
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(payload["agent"]["state"])]


def test_first_pass_policy_is_kept_when_the_run_trains_on(tmp_path: Path) -> None:
    rd = tmp_path / "long"
    # 100 confirmations: never confirmed, so the run trains on to its budget
    summary = _train(rd, episodes=6, confirm=100)
    assert summary["stop_reason"] == "budget" and summary["first_pass_episode"] == 2
    first, last = checkpoint.load(rd / FIRST_PASS), checkpoint.load(rd / CKPT)
    assert first["progress"]["episode"] == 2 and last["progress"]["episode"] == 6
    assert any(not np.array_equal(a, b) for a, b in zip(_params(first), _params(last),
                                                         strict=True))
    # the same run stopped at its first pass (confirmed by that one evaluation) ends with the
    # very agent first-pass.pkl holds: training is deterministic
    short = _train(tmp_path / "short", episodes=6, confirm=1)
    assert short["stop_reason"] == "converged" and short["episodes"] == 2
    for a, b in zip(_params(first), _params(checkpoint.load(tmp_path / "short")), strict=True):
        np.testing.assert_array_equal(a, b)
    # both count as converged for the generalisation evaluation, each with its first pass
    assert gen.converged_runs(rd) == [rd] and gen.policy_checkpoint(rd) == rd / FIRST_PASS


def test_a_run_that_never_passes_has_no_first_pass(tmp_path: Path) -> None:
    env = gym.make("Pendulum-v1", max_episode_steps=40)
    agent = sorl.make_agent("ddpg", env, seed=3, **SMALL, warmup_steps=40, eval_every=2,
                            stop_after_evals=1, stop_return=1e9, tensorboard=False)
    # one left by an earlier attempt that was started again from scratch
    (tmp_path / "r" / FIRST_PASS).parent.mkdir(parents=True)
    (tmp_path / "r" / FIRST_PASS).write_bytes(b"stale")
    summary = sorl.train(agent, env, episodes=4, run_dir=tmp_path / "r", progress=False)
    env.close()
    assert summary["first_pass_episode"] is None and summary["stop_reason"] == "budget"
    assert not (tmp_path / "r" / FIRST_PASS).exists()
    assert gen.converged_runs(tmp_path / "r") == []
    # a run trained before first-pass.pkl existed: its final policy is the one that converged
    (tmp_path / "r" / "summary.json").write_text(json.dumps({"stop_reason": "converged"}))
    assert gen.policy_checkpoint(tmp_path / "r") == tmp_path / "r" / CKPT
