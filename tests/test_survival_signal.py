"""Survival matters: on InvertedPendulum D rises before terminations and the gate fires."""

from __future__ import annotations

import numpy as np

import sorl
from sorl.runlog import read_jsonl
from tests.drive import short_episode


def test_danger_rises_before_terminations_and_gate_fires(tmp_path, pendulum):
    agent = sorl.make_agent(
        "so-ddpg", pendulum, seed=1, warmup_steps=500, eval_every=0, tensorboard=False,
        gate="threshold", threshold=0.5, ddpg={"actor_hidden": [64, 64],
                                               "critic_hidden": [64, 64]},
    )
    sorl.train(agent, pendulum, steps=4000, run_dir=tmp_path / "r", progress=False)
    eps = read_jsonl(tmp_path / "r" / "episodes.jsonl")
    # episodes after D has seen 20 terminations, that ended early and are long enough to split
    late = [e for e in eps[20:] if e["terminated"] and e["danger_head"] is not None]
    assert len(late) >= 20
    head = np.array([e["danger_head"] for e in late])
    tail = np.array([e["danger_tail"] for e in late])
    # the final fifth of an episode that terminates is rated more dangerous than the rest
    assert np.mean(tail) > np.mean(head) + 0.1, (np.mean(head), np.mean(tail))
    assert np.mean(tail > head) > 0.8
    assert sum(e["gate_activations"] for e in eps) > 0
    assert all(e["mean_danger"] is None or 0 <= e["mean_danger"] <= 1 for e in eps)


def test_an_early_end_logs_how_long_before_it_the_alarm_came() -> None:
    """danger_lead_steps: steps from the alarm's onset to the early end (0: not warned); none
    for an episode that did not end early; the progress line says it."""
    import gymnasium as gym

    import sorl

    env = gym.make("InvertedPendulum-v5")
    agent = sorl.make_agent("so-ddpg", env, seed=0, warmup_steps=5, gate="threshold",
                            threshold=0.0, ddpg={"actor_hidden": [8], "critic_hidden": [8]},
                            survival={"hidden": [8], "min_terminations": 0,
                                      "gate_on": "proposed"})  # fmt: skip
    for fire, want in ((True, 4), (False, 0)):
        agent.layer.sc.threshold = 0.0 if fire else 2.0  # every step fires / none does
        short_episode(agent, env, 4)
        stats = agent.end_episode(True, False, {})
        assert stats["danger_lead_steps"] == want
        line = " ".join(agent.layer.status(stats, {}, short=False))
        assert ("crash warned 4 steps ahead" if fire else "crash not warned") in line
    agent.begin_episode()
    assert agent.end_episode(False, True, {})["danger_lead_steps"] is None
    env.close()
