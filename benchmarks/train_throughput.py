"""Training throughput: sorl DDPG and SO-DDPG against Stable-Baselines3 DDPG, same settings.

Also the recovery recipe's step (``recovery_over_ddpg_same_path``: the TD danger critic and the
recovery actor, gate shut; issue 41's bar: at most 1.6x DDPG's time per step) and min-danger
rating 16, 256 and 1024 candidates a step (``min_danger_K_over_ddpg``).

A training step is act + environment step + one gradient update (300/600 units, batch 32) on
InvertedPendulum-v5. The script also measures this machine's float32 matrix-multiply rate and
reports the fraction of the compute limit reached: FLOPs per update (XLA's own count) times
updates per second, divided by that rate.

    python benchmarks/train_throughput.py [--steps 6000] [--rounds 12] [--sb3-python PATH]
        [--out FILE]

``so_over_ddpg`` is SO-DDPG's wall time per step over DDPG's; ``so_over_ddpg_same_path`` the
same for an SO-DDPG whose gate never fires, which then follows DDPG's trajectory step for step
(its D rating every step and trained on every early end): the survival layer's own cost, without
the shorter or longer episodes a firing gate brings. Each ratio comes with the median of the
rounds' own ratios and a 95% bootstrap interval (rounds resampled in pairs): on these VMs one
round can differ from the next by a few percent, as much as the bars' margins.
``ddpg_twin_over_ddpg`` times a second DDPG loop of the same seed against the first: a ratio that
should be 1, whose distance from 1 is how far two identical loops part in one process.
``in_place_over_copies`` times DDPG against DDPG compiled with XLA's default copy insertion,
which copies donated weights before updating them (``sorl.xla``).

SB3 (PyTorch) is an optional extra: ``pip install -e .[bench]``, or point ``--sb3-python`` at an
interpreter that has it. Figures are ratios against baselines measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from typing import Any

from _common import paired_time_ratio, write_json

SB3_SNIPPET = r"""
import json, sys, time
import gymnasium as gym, numpy as np, torch
from stable_baselines3 import DDPG
from stable_baselines3.common.noise import OrnsteinUhlenbeckActionNoise
torch.set_num_threads(int(sys.argv[3]))
steps, warm = int(sys.argv[1]), int(sys.argv[2])
env = gym.make("InvertedPendulum-v5")
noise = OrnsteinUhlenbeckActionNoise(np.zeros(1), 0.2 * np.ones(1), theta=0.15)
m = DDPG("MlpPolicy", env, learning_rate=1e-4, buffer_size=100_000, learning_starts=warm,
         batch_size=32, tau=1e-3, gamma=0.99, train_freq=1, gradient_steps=1, action_noise=noise,
         policy_kwargs={"net_arch": [300, 600]}, seed=0, device="cpu", verbose=0)
m.learn(warm + 200)
t = time.perf_counter()
m.learn(steps, reset_num_timesteps=False)
dt = time.perf_counter() - t
print(json.dumps({"steps_per_s": steps / dt, "torch": torch.__version__}))
"""


class SorlLoop:
    """One agent and its environment, stepped as the trainer does (act, step, observe, update)."""

    def __init__(self, algo: str, warm: int, fused: bool = True, **settings: object):
        import gymnasium as gym

        import sorl

        self.env = gym.make("InvertedPendulum-v5")
        self.agent = sorl.make_agent(algo, self.env, seed=0, warmup_steps=warm, gate="threshold",
                                     **settings)
        self.obs, _ = self.env.reset(seed=0)
        self.agent.begin_episode()
        self.rounds: list[tuple[int, float]] = []  # (steps, seconds) of each timed run
        self.fused = fused  # the trainer's step: the next action in the update's call
        self.prepared: Any = None  # that action, for the next explore

    def run(self, n: int, timed: bool = True) -> None:
        import jax
        import numpy as np

        agent, env, obs = self.agent, self.env, np.asarray(self.obs, np.float32)
        prepared = self.prepared
        t = time.perf_counter()
        for _ in range(n):
            act = agent.explore(obs, prepared)
            nxt, r, te, tr, _ = env.step(agent.to_env(act.action))
            agent.observe(obs, act, float(r), nxt, te, tr)
            nxt = np.asarray(nxt, np.float32)
            prepared = agent.train_step(nxt if self.fused and not (te or tr) else None)
            obs = nxt
            if te or tr:
                agent.end_episode(te, tr, {})
                agent.begin_episode()
                obs, _ = env.reset()
        jax.block_until_ready(agent.state)
        self.obs, self.prepared = obs, prepared
        if timed:
            self.rounds.append((n, time.perf_counter() - t))

    @property
    def steps(self) -> int:
        """Timed steps, all rounds."""
        return sum(n for n, _ in self.rounds)

    @property
    def seconds(self) -> float:
        """Their wall time."""
        return sum(dt for _, dt in self.rounds)

    def flops_per_update(self) -> float:
        from sorl.experiments.run.speed import flops_per_update

        return flops_per_update(self.agent)


def with_copies(make: Any) -> Any:
    """``make()`` with sorl's donating calls compiled as plain ``jax.jit`` would."""
    import sorl.xla

    kept, sorl.xla.IN_PLACE = sorl.xla.IN_PLACE, {}
    try:
        return make()
    finally:
        sorl.xla.IN_PLACE = kept


#: Candidates per step of the min-danger loops.
MIN_DANGER_CANDIDATES = (16, 256, 1024)


def sorl_rates(steps: int, warm: int, rounds: int = 6) -> tuple[dict[str, dict[str, float]],
                                                                dict[str, SorlLoop]]:
    """DDPG and SO-DDPG steps/s, measured in alternating rounds (the order rotating) so that
    machine load affects all of them; the loops too, for their per-round times."""
    loops = {algo: SorlLoop(algo, warm) for algo in ("ddpg", "so-ddpg")}
    # the two calls a step made before the fused step (issue 10), for the ratio
    loops["ddpg-unfused"] = SorlLoop("ddpg", warm, fused=False)
    # SO-DDPG whose gate never fires: DDPG's own trajectory step for step (common random
    # numbers), D still rating every step and trained on every early end, so the ratio is the
    # layer's cost alone, not that of the other episodes a firing gate makes
    loops["so-ddpg-same-path"] = SorlLoop("so-ddpg", warm, min_terminations=10**9)
    # DDPG again, the same seed: a null ratio. Two identical loops in one process differ by a
    # few percent (where their buffers landed in memory), which no resampling of rounds shows.
    loops["ddpg-twin"] = SorlLoop("ddpg", warm)
    # DDPG compiled with XLA's default copy insertion, which copies donated weights (sorl.xla)
    loops["ddpg-copies"] = with_copies(lambda: SorlLoop("ddpg", warm))
    # The recovery recipe's step (experiments/recipes/so-recovery.toml), gate shut as above:
    # the TD danger critic (its target following the layer) and the recovery actor learning
    # every step, failures oversampled, the recovery action computed every step
    loops["so-recovery-same-path"] = SorlLoop(
        "so-ddpg", warm, min_terminations=10**9, danger="td", danger_policy="gated",
        avoid="recovery", gate_on="proposed", failure_fraction=0.25, threshold=0.4)
    # min-danger rating k candidates in the step's one batched call of D, gate shut
    for k in MIN_DANGER_CANDIDATES:
        loops[f"so-min-danger-{k}"] = SorlLoop("so-ddpg", warm, min_terminations=10**9,
                                               avoid="min-danger", min_danger_candidates=k)
    for lp in loops.values():
        lp.run(warm + 300, timed=False)  # warm-up, first terminations, every compilation
    order = list(loops.values())
    for r in range(rounds):
        for lp in order[r % len(order):] + order[: r % len(order)]:
            lp.run(steps // rounds)
    rates = {algo: {"steps_per_s": lp.steps / lp.seconds,
                    "flops_per_update": lp.flops_per_update()} for algo, lp in loops.items()}
    return rates, loops


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=6000)
    p.add_argument("--warmup", type=int, default=500)
    p.add_argument("--rounds", type=int, default=12,
                   help="rounds of alternating timed runs (the steps split among them)")
    p.add_argument("--sb3-python", default=None,
                   help="python with stable-baselines3 (default: this one, if it has it)")
    p.add_argument("--out", default="benchmarks/out/train_throughput.json")
    ns = p.parse_args()
    from sorl.experiments.run.facts import machine
    from sorl.experiments.run.speed import matmul_rate, small_dot_rate

    threads = os.cpu_count() or 1
    rate = matmul_rate(reps=30)
    # The same products at the update's shapes (batch 32, 300/600 units): the best an update
    # built from them could do, whatever the rest of it costs.
    dot_rate = small_dot_rate(32, (300, 600), 5)
    print(f"float32 matmul rate: {rate / 1e9:.1f} GFLOP/s (1024x1024); at the update's "
          f"batch-32 shapes {dot_rate / 1e9:.1f} GFLOP/s = {100 * dot_rate / rate:.0f}% of it")
    res: dict[str, object] = {"machine": machine()["cpu"],
                              "cores": threads, "matmul_flops": rate, "batch32_dot_flops": dot_rate,
                              "steps": ns.steps}
    rates, loops = sorl_rates(ns.steps, ns.warmup, ns.rounds)
    for algo, r in rates.items():
        limit = rate / r["flops_per_update"] if r["flops_per_update"] else float("nan")
        r["compute_limit_updates_per_s"] = limit
        r["fraction_of_limit"] = r["steps_per_s"] / limit
        r["fraction_of_batch32_dot_limit"] = r["steps_per_s"] * r["flops_per_update"] / dot_rate
        res[f"sorl_{algo}"] = r
        print(f"sorl {algo:8s} {r['steps_per_s']:8.1f} steps/s  "
              f"({r['flops_per_update'] / 1e6:.1f} MFLOP/update, limit {limit:.0f}/s, "
              f"{100 * r['fraction_of_limit']:.0f}% of it; "
              f"{100 * r['fraction_of_batch32_dot_limit']:.0f}% of the batch-32 dot limit)")
    py = ns.sb3_python or sys.executable
    proc = subprocess.run([py, "-c", SB3_SNIPPET, str(ns.steps), str(ns.warmup), str(threads)],
                          capture_output=True, text=True)
    if proc.returncode == 0:
        sb3 = json.loads(proc.stdout.strip().splitlines()[-1])
        res["sb3_ddpg"] = sb3
        res["ratio_sorl_ddpg_vs_sb3"] = res["sorl_ddpg"]["steps_per_s"] / sb3["steps_per_s"]
        print(f"SB3 ddpg      {sb3['steps_per_s']:8.1f} steps/s (torch {sb3['torch']})")
        print(f"sorl DDPG / SB3 DDPG: {res['ratio_sorl_ddpg_vs_sb3']:.2f}x")
    else:
        res["sb3_ddpg"] = None
        last = (proc.stderr.strip().splitlines() or ["?"])[-1]
        print(f"SB3 baseline skipped ({last}); install with pip install -e .[bench]")
    ratios = {"fused_over_unfused": ("ddpg", "ddpg-unfused"), "so_over_ddpg": ("so-ddpg", "ddpg"),
              "so_over_ddpg_same_path": ("so-ddpg-same-path", "ddpg"),
              "ddpg_twin_over_ddpg": ("ddpg-twin", "ddpg"),
              "in_place_over_copies": ("ddpg", "ddpg-copies"),
              "recovery_over_ddpg_same_path": ("so-recovery-same-path", "ddpg"),
              **{f"min_danger_{k}_over_ddpg": (f"so-min-danger-{k}", "ddpg")
                 for k in MIN_DANGER_CANDIDATES}}
    res["rounds"] = ns.rounds
    for key, (num, den) in ratios.items():
        t = paired_time_ratio(loops[num].rounds, loops[den].rounds)
        res[key] = t["ratio"]  # time per step, all rounds: the figure
        res[f"{key}_rounds"] = t
    lo, hi = res["fused_over_unfused_rounds"]["ci95"]
    print(f"DDPG time per step, fused step / two calls: {res['fused_over_unfused']:.3f}x "
          f"(95% interval over rounds {lo:.3f}-{hi:.3f})")
    # wall time per step of SO-DDPG over DDPG's (issue 10's bar: at most 1.05)
    t = res["so_over_ddpg_rounds"]
    print(f"SO-DDPG time per step / DDPG's: {res['so_over_ddpg']:.3f}x (median of {ns.rounds} "
          f"rounds {t['median']:.3f}; 95% interval {t['ci95'][0]:.3f}-{t['ci95'][1]:.3f})")
    t = res["so_over_ddpg_same_path_rounds"]
    print(f"same, the gate never firing (DDPG's own episodes, D trained as usual): "
          f"{res['so_over_ddpg_same_path']:.3f}x (median {t['median']:.3f}; 95% interval "
          f"{t['ci95'][0]:.3f}-{t['ci95'][1]:.3f})")
    t = res["recovery_over_ddpg_same_path_rounds"]
    print(f"the recovery recipe (TD danger critic, recovery actor), gate shut, / DDPG: "
          f"{res['recovery_over_ddpg_same_path']:.3f}x (median {t['median']:.3f}; 95% interval "
          f"{t['ci95'][0]:.3f}-{t['ci95'][1]:.3f}); the paper's layer, gate shut: "
          f"{res['so_over_ddpg_same_path']:.3f}x")
    for k in MIN_DANGER_CANDIDATES:
        t = res[f"min_danger_{k}_over_ddpg_rounds"]
        print(f"min-danger rating {k} candidates a step, gate shut, / DDPG: "
              f"{res[f'min_danger_{k}_over_ddpg']:.3f}x (95% interval "
              f"{t['ci95'][0]:.3f}-{t['ci95'][1]:.3f})")
    t = res["ddpg_twin_over_ddpg_rounds"]
    print(f"null ratio, a second DDPG loop of the same seed / the first: "
          f"{res['ddpg_twin_over_ddpg']:.3f}x (95% interval {t['ci95'][0]:.3f}-{t['ci95'][1]:.3f}):"
          " how far two identical loops part")
    t = res["in_place_over_copies_rounds"]
    print(f"DDPG time per step, donated state updated in place / copied first (XLA's default): "
          f"{res['in_place_over_copies']:.3f}x (95% interval "
          f"{t['ci95'][0]:.3f}-{t['ci95'][1]:.3f})")
    write_json(ns.out, res)


if __name__ == "__main__":
    main()
