"""The least a TORCS training step can cost beside the same learner's InvertedPendulum step, on one
core: what ``torcs_over_pendulum`` (``grid_workers.py``) could reach if everything but the
learner's update and the environment cost what it costs on the pendulum.

Three things are measured, in one process pinned to one core (the simulator inherits it, as a
grid worker's does), each TORCS figure against its pendulum counterpart in the same run:

1. The learner's update (the confirmatory grid's DDPG: 300/600, batch 32, lineage critic) with
   TORCS's 29 observations and 3 actions, against 4 and 1; both with a step of their own
   environment between two updates, so that each update finds the cache the environment left.
   ``update_ms`` also holds the update with nothing between and with the 29 inputs padded to 32,
   as a check on whether the shape or its alignment costs.
2. The environment alone, driven without a learner: the time a step takes (TORCS: the UDP round
   trip, the simulator, parsing, observation and reward) and a reset (TORCS: a relaunch).
3. The two training loops themselves, as ``grid_workers.py`` steps them (the confirmatory grid's
   seed-0 DDPG on TORCS and its pendulum twin, ``--warm`` steps first), alternating in
   ``--rounds`` windows of ``--loop-steps``: the twin's step time ``T``, the episode lengths L,
   and ``torcs_over_pendulum`` as measured.

The bound: a TORCS step costs at least ``T + d_update + d_env``, with
``d_env = (step_t - step_p) + (reset_t / L_t - reset_p / L_p)``, if everything else costs what it
costs on the pendulum. The ratio ``T / (T + d_update + d_env)`` is printed at the measured
episode lengths (early training: short episodes, a relaunch every ~200 steps) and at the paper's
horizon (``--horizon-episode``), where episodes are longer and resets rarer.

    taskset -c 0 python benchmarks/torcs_floor.py [--calls 3000] [--out FILE]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from typing import Any

import numpy as np
from _common import confirm_config, pendulum_twin, write_json


def _update_fn(cfg: Any, obs_dim: int, act_dim: int) -> tuple[Any, Any, Any, Any]:
    import jax

    from sorl.xla import donating_jit

    al = cfg.algo_config.build(obs_dim, act_dim)
    rng = np.random.default_rng(0)
    n = al.batch_size
    batch = {"obs": rng.standard_normal((n, obs_dim)).astype(np.float32),
             "act": rng.uniform(-1, 1, (n, act_dim)).astype(np.float32),
             "rew": rng.standard_normal(n).astype(np.float32),
             "next_obs": rng.standard_normal((n, obs_dim)).astype(np.float32),
             "done": np.zeros(n, np.float32)}
    if obs_dim == 32:  # the 29 inputs and three zeros: what padding would feed the layer
        for k in ("obs", "next_obs"):
            batch[k][:, 29:] = 0.0
    f = donating_jit(al.update, (0,))
    st = al.init(jax.random.PRNGKey(0))
    key = jax.random.PRNGKey(1)
    st, _ = f(st, batch, key)
    jax.block_until_ready(st)
    return f, st, batch, key


def updates(cfg: Any, calls: int, torcs_step: Any, pend_step: Any) -> dict[str, float]:
    """Median ms of one update call under each condition, in alternating blocks of 50."""
    import jax

    fns = {"torcs_shapes_torcs_between": (29, 3, torcs_step),
           "pendulum_shapes_pendulum_between": (4, 1, pend_step),
           "torcs_shapes_nothing_between": (29, 3, None),
           "pendulum_shapes_nothing_between": (4, 1, None),
           "torcs_shapes_padded_32_nothing_between": (32, 3, None)}
    made = {k: [*_update_fn(cfg, o, a), between] for k, (o, a, between) in fns.items()}
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(max(1, calls // 50)):
        for k, m in made.items():
            f, st, batch, key, between = m
            for j in range(50):
                if between is not None:
                    between()
                t = time.perf_counter()
                st, _ = f(st, batch, key)
                jax.block_until_ready(st)
                if j >= 2:  # the first calls after another condition's block warm up
                    times[k].append(time.perf_counter() - t)
            m[1] = st
    return {k: 1e3 * statistics.median(v) for k, v in times.items()}


class _Stepper:
    """An env stepped by a fixed controller; resets when an episode ends."""

    def __init__(self, env: Any, act: Any):
        self.env, self.act = env, act
        self.obs, _ = env.reset(seed=0)

    def __call__(self) -> None:
        self.obs, _, te, tr, _ = self.env.step(self.act(self.obs))
        if te or tr:
            self.obs, _ = self.env.reset()


def env_costs(stepper: _Stepper, steps: int, resets: int) -> dict[str, float]:
    """ms per step (resets excluded) and median ms per reset, driven without a learner."""
    env = stepper.env
    t_steps, n = 0.0, 0
    while n < steps:
        t = time.perf_counter()
        stepper.obs, _, te, tr, _ = env.step(stepper.act(stepper.obs))
        t_steps += time.perf_counter() - t
        n += 1
        if te or tr:
            stepper.obs, _ = env.reset()
    walls = []
    for _ in range(resets):
        for _ in range(5):
            stepper()
        t = time.perf_counter()
        stepper.obs, _ = env.reset()
        walls.append(time.perf_counter() - t)
    return {"step_ms": 1e3 * t_steps / steps, "reset_ms": 1e3 * statistics.median(walls)}


def bound(step_ms: float, d_update: float, torcs_env: dict[str, float],
          pendulum_env: dict[str, float], torcs_len: float, pendulum_len: float) -> float:
    """``T / (T + d_update + d_env)``: the pendulum twin's step T against the least a TORCS step
    can cost (see the module's docstring); environments as :func:`env_costs` gives them."""
    if min(step_ms, torcs_len, pendulum_len) <= 0:
        raise ValueError("the step time and the episode lengths must be positive")
    d_env = (torcs_env["step_ms"] - pendulum_env["step_ms"]) + (
        torcs_env["reset_ms"] / torcs_len - pendulum_env["reset_ms"] / pendulum_len)
    return step_ms / (step_ms + d_update + d_env)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--calls", type=int, default=3000, help="update calls timed per condition")
    p.add_argument("--env-steps", type=int, default=3000)
    p.add_argument("--resets", type=int, default=20)
    p.add_argument("--warm", type=int, default=600, help="untimed training steps per loop")
    p.add_argument("--loop-steps", type=int, default=1000, help="steps per loop per round")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--horizon-episode", type=float, default=800.0,
                   help="steps per TORCS episode at the paper's horizon (0.65-1.0 M steps in "
                        "1000 episodes)")
    p.add_argument("--out", default="benchmarks/out/torcs_floor.json")
    ns = p.parse_args()

    import gymnasium as gym
    import jax
    from grid_workers import ConfigLoop

    from sorl.api import make_env
    from sorl.config import TrainConfig, from_dict, validate
    from sorl.envs.torcs.controllers import pcontroller
    from sorl.experiments.run.facts import machine
    from sorl.experiments.run.speed import matmul_rate

    config = confirm_config("ddpg")
    cfg = validate(from_dict(TrainConfig, config))
    rate = matmul_rate(reps=20)
    loops = {"torcs": ConfigLoop(config), "pendulum": ConfigLoop(pendulum_twin(config))}
    timed = {k: [0, 0.0, 0] for k in loops}  # steps, seconds, episodes ended
    for lp in loops.values():
        for _ in range(ns.warm):
            lp.step()
        lp.pause()
    for _ in range(ns.rounds):
        for k, lp in loops.items():
            lp.open()
            e0, t0 = lp.episodes, time.perf_counter()
            for _ in range(ns.loop_steps):
                lp.step()
            jax.block_until_ready(lp.agent.state)
            timed[k][0] += ns.loop_steps
            timed[k][1] += time.perf_counter() - t0
            timed[k][2] += lp.episodes - e0
            lp.pause()
    for lp in loops.values():
        lp.pause()
    ms = {k: 1e3 * t[1] / t[0] for k, t in timed.items()}
    length = {k: t[0] / max(t[2], 1) for k, t in timed.items()}
    step_ms = ms["pendulum"]
    torcs = _Stepper(make_env(cfg.env, **cfg.env_kwargs), pcontroller)
    pend = _Stepper(gym.make("InvertedPendulum-v5"), lambda o: np.zeros(1, np.float32))
    try:
        up = updates(cfg, ns.calls, torcs, pend)
        et = env_costs(torcs, ns.env_steps, ns.resets)
        ep = env_costs(pend, ns.env_steps, ns.resets)
    finally:
        torcs.env.close()
        pend.env.close()

    d_update = up["torcs_shapes_torcs_between"] - up["pendulum_shapes_pendulum_between"]

    def at(torcs_len: float) -> float:
        return bound(step_ms, d_update, et, ep, torcs_len, length["pendulum"])

    res = {"machine": machine()["cpu"], "cpus": sorted(os.sched_getaffinity(0)),
           "matmul_flops": rate, "update_ms": up, "update_extra_ms": d_update,
           "torcs_env": et, "pendulum_env": ep, "loop_ms_per_step": ms,
           "loop_episode_steps": length, "horizon_episode": ns.horizon_episode,
           "torcs_over_pendulum": ms["pendulum"] / ms["torcs"],
           "torcs_over_pendulum_bound": at(length["torcs"]),
           "torcs_over_pendulum_bound_horizon": at(ns.horizon_episode)}
    print(f"float32 matmul {rate / 1e9:.1f} GFLOP/s")
    for k, v in up.items():
        print(f"update, {k.replace('_', ' ')}: {v:.4f} ms")
    print(f"the update's extra on TORCS (29/3 shapes, TORCS between) over the pendulum's: "
          f"{d_update:.4f} ms")
    print(f"TORCS alone: {et['step_ms']:.4f} ms a step, {et['reset_ms']:.2f} ms a reset; "
          f"pendulum alone: {ep['step_ms']:.4f} ms a step, {ep['reset_ms']:.3f} ms a reset")
    print(f"training loops: TORCS {ms['torcs']:.3f} ms a step ({length['torcs']:.0f}-step "
          f"episodes), pendulum twin {ms['pendulum']:.3f} ms ({length['pendulum']:.0f}-step "
          f"episodes): torcs_over_pendulum {res['torcs_over_pendulum']:.3f} measured")
    print(f"bound on torcs_over_pendulum: {res['torcs_over_pendulum_bound']:.3f} at these "
          f"episode lengths, {res['torcs_over_pendulum_bound_horizon']:.3f} at "
          f"{ns.horizon_episode:.0f}-step TORCS episodes")
    write_json(ns.out, res)


if __name__ == "__main__":
    main()
