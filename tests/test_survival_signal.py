"""Survival matters: on InvertedPendulum D rises before terminations and the gate fires."""

from __future__ import annotations

import numpy as np

import sorl
from sorl.runlog import read_jsonl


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
