"""The benchmarks' shape-matched pendulum twin: the pendulum itself, seen at TORCS's sizes."""

from __future__ import annotations

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from _common import PADDED_PENDULUM, PaddedPendulum, confirm_config, pendulum_twin


# the checker remarks on InvertedPendulum-v5's own spaces (infinite bounds, a [-3, 3] action)
@pytest.mark.filterwarnings("ignore:.*infinity", "ignore:.*symmetric and normalized")
def test_padded_pendulum_is_the_pendulum():
    padded = gym.make(PADDED_PENDULUM, obs_dim=29, act_dim=3)
    plain = gym.make("InvertedPendulum-v5")
    check_env(padded.unwrapped, skip_render_check=True)
    o, _ = padded.reset(seed=3)
    p, _ = plain.reset(seed=3)
    assert o.shape == (29,) and padded.action_space.shape == (3,)
    rng = np.random.default_rng(0)
    for _ in range(200):
        a = padded.action_space.sample() if rng.random() < 0.5 else rng.uniform(-3, 3, 3)
        a = np.clip(a, padded.action_space.low, padded.action_space.high).astype(np.float32)
        o, r, te, tr, _ = padded.step(a)
        p, rp, tep, trp, _ = plain.step(a[:1])
        np.testing.assert_array_equal(o[:4], p)
        assert not o[4:].any() and (r, te, tr) == (rp, tep, trp)
        if te or tr:
            o, _ = padded.reset(seed=4)
            p, _ = plain.reset(seed=4)
    padded.close()
    plain.close()


def test_padded_pendulum_rejects_bad_sizes():
    with pytest.raises(ValueError, match="obs_dim >= 4"):
        PaddedPendulum(3, 1)


def test_same_shapes_twin_has_the_torcs_learner():
    torcs = confirm_config("ddpg")
    twin = pendulum_twin(torcs, same_shapes=True)
    assert twin["env"] == PADDED_PENDULUM
    assert twin["env_kwargs"] == {"obs_dim": 29, "act_dim": 3}
    # the learner, lineage noise included, is the TORCS one exactly
    assert twin["ddpg"] == torcs["ddpg"]
    assert {k: v for k, v in twin.items() if k not in ("env", "env_kwargs")} == {
        k: v for k, v in torcs.items() if k not in ("env", "env_kwargs")
    }


def test_paired_time_ratio_and_its_interval():
    """The benchmarks' paired ratio: time per step over all rounds, per round, and a bootstrap
    interval that holds the ratio and narrows to it when every round agrees."""
    from _common import paired_time_ratio

    den = [(100, 1.0), (100, 1.1), (200, 2.0), (100, 0.9)]
    num = [(n, 1.5 * s) for n, s in den]  # 1.5x the time per step in every round
    t = paired_time_ratio(num, den)
    assert t["ratio"] == pytest.approx(1.5) and t["median"] == pytest.approx(1.5)
    assert t["ci95"] == pytest.approx([1.5, 1.5])
    noisy = [(n, s * f) for (n, s), f in zip(den, (1.4, 1.6, 1.5, 1.45), strict=True)]
    t = paired_time_ratio(noisy, den)
    assert 1.4 <= t["ci95"][0] <= t["ratio"] <= t["ci95"][1] <= 1.6
    with pytest.raises(ValueError, match="paired rounds"):
        paired_time_ratio(num[:2], den)


def test_same_path_config_keeps_the_gate_shut_and_the_rest():
    from grid_workers import same_path

    so = confirm_config("so-ddpg-c")
    shut = same_path(so)
    assert shut["survival"]["min_terminations"] > 10**6
    assert {k: v for k, v in shut["survival"].items() if k != "min_terminations"} == {
        k: v for k, v in so["survival"].items() if k != "min_terminations"}
    assert so["survival"].get("min_terminations", 1) < 10  # the original is untouched


def test_torcs_floor_bound() -> None:
    from torcs_floor import bound

    same = {"step_ms": 0.03, "reset_ms": 0.1}
    assert bound(5.0, 0.0, same, same, 100, 100) == pytest.approx(1.0)
    # 0.1 ms more update, 0.05 ms more a step, a 10 ms reset every 100 steps: 0.25 ms in all
    torcs = {"step_ms": 0.08, "reset_ms": 10.1}
    assert bound(5.0, 0.1, torcs, same, 100, 100) == pytest.approx(5.0 / 5.25)
    # longer episodes spread the relaunch thinner
    assert bound(5.0, 0.1, torcs, same, 1000, 100) > bound(5.0, 0.1, torcs, same, 100, 100)
    with pytest.raises(ValueError, match="positive"):
        bound(5.0, 0.1, torcs, same, 0, 100)
