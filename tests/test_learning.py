"""Learning tests on InvertedPendulum-v5 (MuJoCo) with fixed seeds.

Each run stops as soon as one deterministic evaluation survives 1000 steps with a return >= 800,
so a passing run costs less than its budget.
"""

from __future__ import annotations

import pytest

import sorl
from sorl.runlog import read_jsonl

pytestmark = pytest.mark.slow

STOP = {
    "eval_every": 5,
    "eval_episodes": 1,
    "stop_after_evals": 1,
    "stop_return": 800.0,
    "tensorboard": False,
    "checkpoint_every": 0,
}
# InvertedPendulum's reward is 1 per step, so the paper's rule d > r never fires: use the
# threshold gate, and choose among candidate actions the one D rates safest.
SURVIVAL = {"gate": "threshold", "threshold": 0.5, "avoid": "min-danger", "gate_on": "proposed"}
# TD3 and SAC with their published settings except a smaller batch, which halves the test time.
SMALLER = {"batch_size": 64}
# TD3 keeps its published settings but for the exploration noise: with sigma 0.1 (published) and
# 1000 warm-up steps its deterministic evaluations here fell to returns of 2-3 (the pole down in
# two steps) for ~50 evaluations and reached only 254 / 160 after 20k steps (seeds 0 / 1); 10k
# warm-up steps, PyTorch-style final-layer init, or no policy delay did not help; sigma 0.2
# reached 1000 after 9.2k / 8.9k steps. Batch 64 with sigma 0.2 did not (best 160 in 15k).
TD3 = {"exploration_noise": 0.2}
# SO-TD3 with those settings and the survival layer below, storing the executed action (the
# default), did not (best 270 / 111 in 15k steps, seeds 0 / 1): its gate fired on 20-35% of the
# steps late in training. Storing the proposed action instead reached 1000 after 2.9k / 5.7k /
# 13.7k steps (seeds 0 / 1 / 2). Gate threshold 0.8, or 50 terminations before the gate opens,
# had not reached 800 when stopped (6.5k / 9.2k steps).
SO_TD3 = {"td3": TD3, **SURVIVAL, "store": "proposed"}
# DDPG keeps the paper-era TORCS settings but for tau: 1e-3 takes ~20k steps on this task,
# 5e-3 about half (both measured here); the TORCS runs use 1e-3.


def _best_eval(run_dir) -> float:
    return max(e["eval_return"] for e in read_jsonl(run_dir / "evals.jsonl"))


CASES = {
    # DDPG with the paper-era TORCS settings (300/600 units, batch 32, OU noise).
    "ddpg": ({"ddpg": {"tau": 5e-3}}, 30_000),
    "so-ddpg": ({"ddpg": {"tau": 5e-3}, **SURVIVAL}, 30_000),
    "td3": ({"td3": TD3}, 15_000),
    "so-td3": (SO_TD3, 15_000),
    "sac": ({"sac": SMALLER}, 20_000),
    "so-sac": ({"sac": SMALLER, **SURVIVAL}, 20_000),
}


@pytest.mark.parametrize("algo", list(CASES))
def test_learns_inverted_pendulum(algo, tmp_path, pendulum):
    extra, budget = CASES[algo]
    agent = sorl.make_agent(algo, pendulum, seed=0, warmup_steps=1000, **STOP, **extra)
    summary = sorl.train(agent, pendulum, steps=budget, run_dir=tmp_path / algo, progress=False)
    best = _best_eval(tmp_path / algo)
    assert best >= 800, f"{algo}: best evaluation return {best} after {summary['steps']} steps"
