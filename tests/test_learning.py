"""Learning tests on InvertedPendulum-v5 (MuJoCo): each algorithm learns, on any machine.

A case passes when at least K of the SEEDS reach a deterministic evaluation return of BAR (the
pole up for 800 of 1000 steps, surviving the episode) within its step budget. The seeds train
at once, one process each (``tests/seeds.py``), each stopping at its first passing evaluation;
the case is decided as soon as the outcome is certain. Why k of n: on another CPU the same seed
follows another path (``docs/reproducibility.md``); a test that hinged on one seed failed on a
machine it had not been tuned on.

Budgets were set from ``benchmarks/learning_margins.py`` under two numerics: the default, and
``taskset -c 0`` with ``XLA_FLAGS=--xla_cpu_multi_thread_eigen=false`` (standing in for another
machine). "2nd" below is the step at which the second of seeds 0-2 passed, the moment the case
is decided; the margin is the budget over the larger 2nd of the two numerics.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import pytest

from tests.seeds import run_full, run_seeds

pytestmark = pytest.mark.slow

BAR = 800.0
SEEDS = (0, 1, 2)
K = 2
STOP = {
    "eval_every": 5,
    "eval_episodes": 1,
    "stop_after_evals": 1,
    "stop_return": BAR,
    "tensorboard": False,
    "checkpoint_every": 0,
    "checkpoint_minutes": 0,
}
# InvertedPendulum's reward is 1 per step, so the paper's rule d > r never fires: use the
# threshold gate, and choose among candidate actions the one D rates safest.
SURVIVAL = {"gate": "threshold", "threshold": 0.5, "avoid": "min-danger", "gate_on": "proposed"}
# DDPG keeps the paper-era TORCS settings (300/600 units, batch 32, OU noise) but for tau: 1e-3
# takes ~20k steps on this task, 5e-3 about half (both measured); the TORCS runs use 1e-3.
DDPG = {"ddpg": {"tau": 5e-3}}
# TD3 with the settings of the TD3 paper itself (Fujimoto et al. 2018: 400-300 units, Adam 1e-3,
# batch 100, exploration N(0, 0.1), 1000 start steps for InvertedPendulum). The later published
# defaults (256-256, 3e-4, batch 256) did not learn robustly here: with exploration 0.1 the
# deterministic evaluations stayed at returns of 2-3 for ~50 evaluations; with 0.2 (what this
# test used before) 2 of 3 seeds passed in 22.5k steps under the default numerics and 0 of 2
# under the other (seed 0 reached 695 under one and 279 under the other). TD3 on the DDPG
# settings above: 0 of 4 seeds in 30k (best 254).
TD3 = {"td3": {"actor_hidden": [400, 300], "critic_hidden": [400, 300],
               "actor_lr": 1e-3, "critic_lr": 1e-3, "batch_size": 100}}
# SAC with its published settings but batch 64 (halves the cost per step).
SAC = {"sac": {"batch_size": 64}}


@dataclass(frozen=True)
class Case:
    settings: dict[str, Any]
    budget: int
    measured: str = field(default="", compare=False)  # steps to BAR per seed, both numerics


CASES: dict[str, Case] = {
    "ddpg": Case(DDPG, 20_000, "default = 1thread: 10.6k 9.4k 9.6k (s3 10.1k); 2nd 9.6k; x2.1"),
    "so-ddpg": Case({**DDPG, **SURVIVAL}, 20_000,
                    "default = 1thread: 9.9k 10.2k 11.1k; 2nd 10.2k; x2.0"),
    "td3": Case(TD3, 40_000, "default: 29.7k 16.7k 12.4k (s3 28.1k), 1thread: -(30k) 15.7k 17.0k "
                "(s3 11.3k); 2nd 16.7k / 17.0k; x2.35"),
    "so-td3": Case({**TD3, **SURVIVAL}, 40_000, "default: 24.8k 23.2k 10.8k, 1thread: 6.2k 22.3k "
                   "17.8k; 2nd 23.2k / 17.8k; x1.72"),
    "sac": Case(SAC, 40_000, "default = 1thread: 13.9k 24.4k 23.7k (s3 19.4k); 2nd 23.7k; x1.7"),
    "so-sac": Case({**SAC, **SURVIVAL}, 30_000,
                   "default = 1thread: 15.9k 16.8k 18.5k; 2nd 16.8k; x1.79"),
}
# SO-TD3 stores the executed action, the default, like every other case. The earlier version of
# this test stored the proposed action for SO-TD3 only: with the sigma-0.2 TD3 above, storing the
# executed action failed (best 270 / 111 in 15k; the gate fired on 20-35% of late steps) and
# storing the proposal passed. Why was not found out; with the TD3-paper settings the special
# case is not needed, so it is gone.


@pytest.mark.parametrize("case", list(CASES))
def test_learns_inverted_pendulum(case, tmp_path):
    c = CASES[case]
    ok, results = run_seeds(case, list(SEEDS), K, c.budget, tmp_path, BAR, timeout_s=3000)
    seen = ", ".join(
        f"s{r.seed}: " + (f"passed at {r.first_pass_step}" if r.passed else
                          "stopped" if r.stopped else f"best {r.best} in {r.steps} steps")
        for r in results
    )
    assert ok, f"{case}: fewer than {K} of {len(SEEDS)} seeds reached {BAR} in {c.budget} ({seen})"


# -- fewer failures: the recovery recipe against its base algorithm ---------------------------
# InvertedPendulum-v5 ends an episode on failure (the pole past 0.2 rad), so every early end is
# a failure. SO-DDPG with the recovery recipe (experiments/recipes/so-recovery.toml) on this
# task's time scale: 25 steps/s, so gamma_danger 0.9 (a ~10-step, 0.4 s horizon) and a gate at
# 0.5; D pretrained on 50 uniform-random episodes (the run writes them itself), its target
# following the layer as it acts. Measured (20k steps, seeds 0-4, one XLA thread; seeds 0-1
# gave the same counts under the default numerics; docs/survival.md), training failures per
# 100k steps, DDPG against SO, and SO's first passing gated evaluation:
#   s0 2545 / 910 (-64%, 4.5k)  s1 2335 / 665 (-72%, 7.3k)  s2 2525 / 1655 (-34%, 9.1k)
#   s3 2690 / 1415 (-47%, 10.0k)  s4 2680 / 670 (-75%, 9.8k)
# The margin, 30%, is below every seed's cut; the second-best of seeds 0-2 (64%) decides.
RECOVERY = {"danger": "td", "danger_policy": "gated", "gamma_danger": 0.9,
            "failure_fraction": 0.25, "avoid": "recovery", "gate": "threshold",
            "threshold": 0.5, "gate_on": "proposed", "store": "executed",
            "pretrain_policy": "random",
            "pretrain_episodes": 50, "pretrain_steps": 2000}  # fmt: skip
SAFETY_CASES: dict[str, Case] = {
    "ddpg-budget": Case({**DDPG, "algo": "ddpg"}, 20_000),
    "so-ddpg-recovery": Case({**DDPG, "algo": "so-ddpg", "survival": RECOVERY}, 20_000),
}
SAFETY_SEEDS = (0, 1, 2)
#: SO's training failures per 100k steps at most (1 - MARGIN) times its base's, seed for seed
MARGIN = 0.3


def test_the_recovery_recipe_fails_less_than_its_base_and_still_learns(tmp_path):
    """k of n seeds: SO-DDPG with the recovery recipe has at least MARGIN fewer training
    failures per 100k steps than DDPG of the same seed over the same 20k steps, and the agent as
    it acts (gated) reaches BAR within that budget, as DDPG's learning test asks of DDPG."""
    budget = SAFETY_CASES["ddpg-budget"].budget
    res = run_full(list(SAFETY_CASES), list(SAFETY_SEEDS), budget, tmp_path, BAR, timeout_s=3000)
    rows, ok = [], 0
    for s in SAFETY_SEEDS:
        base, so = res["ddpg-budget", s], res["so-ddpg-recovery", s]
        good = so.per_100k <= (1 - MARGIN) * base.per_100k and so.first_pass_step is not None
        ok += good
        rows.append(f"s{s}: {so.per_100k:.0f} vs {base.per_100k:.0f} per 100k, "
                    f"passed at {so.first_pass_step}")
    assert ok >= K, f"fewer than {K} of {len(SAFETY_SEEDS)} seeds: " + "; ".join(rows)
